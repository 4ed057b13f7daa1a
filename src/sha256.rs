//! SHA-256 (FIPS 180-4) of a file's bytes, so run directories can name the exact file they used
//! (a sweep's checkpoint methods record the digest of the `.safetensors` they evaluated). The
//! digest comes from the `sha2` crate; the tests keep the standard's examples.

use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::Path;

/// The SHA-256 digest of `data` as 64 lowercase hex digits.
pub fn sha256_hex(data: &[u8]) -> String {
    hex(&Sha256::digest(data))
}

/// The length and SHA-256 (hex) of the first `limit` bytes of the file at `path`, read in
/// pieces (a result file can be larger than the memory).
pub fn file_sha256_hex(path: &Path, limit: u64) -> std::io::Result<(u64, String)> {
    let mut f = std::fs::File::open(path)?.take(limit);
    let (mut h, mut buf, mut n) = (Sha256::new(), vec![0u8; 1 << 20], 0u64);
    loop {
        match f.read(&mut buf) {
            Ok(0) => return Ok((n, hex(&h.finalize()))),
            Ok(k) => {
                h.update(&buf[..k]);
                n += k as u64;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::sha256_hex;

    #[test]
    fn matches_the_fips_180_examples() {
        // FIPS 180-4 / NIST CAVP example values.
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        // 56 bytes: the length no longer fits in the first padding block.
        assert_eq!(
            sha256_hex(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
        );
        // One million 'a': many whole blocks.
        assert_eq!(
            sha256_hex(&vec![b'a'; 1_000_000]),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
        );
    }

    #[test]
    fn a_file_read_in_pieces_has_the_digest_of_its_bytes() {
        let p = std::env::temp_dir().join(format!("acp-sha256-{}", std::process::id()));
        // More than one 1 MiB piece.
        std::fs::write(&p, vec![b'a'; 1_000_000 + (1 << 20)]).unwrap();
        let (n, d) = super::file_sha256_hex(&p, u64::MAX).unwrap();
        assert_eq!(
            (n, d),
            (1_000_000 + (1 << 20), sha256_hex(&vec![b'a'; n as usize]))
        );
        assert_eq!(
            super::file_sha256_hex(&p, 1_000_000).unwrap().1,
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
        );
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn block_boundaries() {
        // Lengths around 55/56/64 bytes take the padding's different paths; checked against
        // `sha256sum` of the same bytes (`head -c N /dev/zero | tr '\0' a | sha256sum`).
        assert_eq!(
            sha256_hex(&[b'a'; 55]),
            "9f4390f8d30c2dd92ec9f095b65e2b9ae9b0a925a5258e241c9f1e910f734318"
        );
        assert_eq!(
            sha256_hex(&[b'a'; 64]),
            "ffe054fe7ae0cb6dc65c3af9b61d5209f439851db43d0ba5997337df154668eb"
        );
    }
}
