//! Bounded reads of input files (issue 39, family 2): every file the program reads (a config,
//! a sweep file, a trainer's log, an eval's metrics and trajectory, a tensor file) is read
//! through here, up to a limit of its kind, so `--config /dev/zero` or `plot /dev/zero` is an
//! error past the limit instead of a hang or an aborted allocation. The limits are far above
//! what the program writes (docs/RELIABILITY.md gives each).

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// A config or sweep file (the largest shipped one is a few KiB).
pub const CONFIG_BYTES: u64 = 4 << 20;
/// A JSON or CSV result read whole: `metrics.json` (a million episodes' rows), `results.csv`,
/// `run.json`, a run's `config.toml`.
pub const RESULT_BYTES: u64 = 1 << 30;
/// A JSON-lines file read line by line (`log.jsonl`, `trajectory.jsonl`), in all.
pub const LINES_BYTES: u64 = 16 << 30;
/// One line of a JSON-lines file (a trajectory line of 65 536 UAVs is ~5 MiB).
pub const LINE_BYTES: u64 = 64 << 20;
/// A safetensors file (actor, checkpoint, dump): the largest network the config allows.
pub const TENSOR_FILE_BYTES: u64 = 4 << 30;

/// Why a bounded read failed.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("larger than {limit} bytes, the most a file of this kind may have")]
    TooLarge { limit: u64 },
    #[error("line {line} is longer than {limit} bytes")]
    LongLine { line: usize, limit: u64 },
    #[error("not UTF-8 text")]
    Utf8,
}

/// The most read whole from a stream (a pipe, `/dev/stdin`, a device): its length is not
/// known before reading, so the bound of its kind would be allocated as it is read.
pub const STREAM_BYTES: u64 = 64 << 20;

/// The bytes of `path`, at most `limit` of them ([`STREAM_BYTES`] where it is not a regular file).
pub fn read(path: &Path, limit: u64) -> Result<Vec<u8>, ReadError> {
    let f = File::open(path)?;
    let meta = f.metadata()?;
    let limit = if meta.is_file() {
        limit
    } else {
        limit.min(STREAM_BYTES)
    };
    if meta.len() > limit {
        return Err(ReadError::TooLarge { limit });
    }
    // The length hint avoids reallocations; it is not trusted (the file may grow).
    let hint = meta.len();
    let mut buf = Vec::with_capacity(hint as usize);
    f.take(limit + 1).read_to_end(&mut buf)?;
    if buf.len() as u64 > limit {
        return Err(ReadError::TooLarge { limit });
    }
    Ok(buf)
}

/// The text of `path`, at most `limit` bytes of it.
pub fn read_to_string(path: &Path, limit: u64) -> Result<String, ReadError> {
    String::from_utf8(read(path, limit)?).map_err(|_| ReadError::Utf8)
}

/// The lines of a text file (as [`BufRead::lines`]: without `\n` or `\r\n`), each at most
/// [`LINE_BYTES`] and all together at most `limit` bytes.
pub fn lines(path: &Path, limit: u64) -> Result<Lines, ReadError> {
    Ok(Lines {
        r: BufReader::new(File::open(path)?),
        left: limit,
        limit,
        line: 0,
        done: false,
    })
}

/// The iterator of [`lines`]; it ends after the first error.
pub struct Lines {
    r: BufReader<File>,
    left: u64,
    limit: u64,
    line: usize,
    done: bool,
}

impl Iterator for Lines {
    type Item = Result<String, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let r = self.next_line();
        self.done = !matches!(r, Some(Ok(_)));
        r
    }
}

impl Lines {
    fn next_line(&mut self) -> Option<Result<String, ReadError>> {
        self.line += 1;
        let mut buf = Vec::new();
        let cap = LINE_BYTES.min(self.left) + 1;
        let n = match self.r.by_ref().take(cap).read_until(b'\n', &mut buf) {
            Ok(0) => return None,
            Ok(n) => n as u64,
            Err(e) => return Some(Err(e.into())),
        };
        if buf.last() == Some(&b'\n') {
            buf.pop();
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
        } else if n == cap {
            // No end of line within the bound: which bound was hit decides the message.
            return Some(Err(if cap <= LINE_BYTES {
                ReadError::TooLarge { limit: self.limit }
            } else {
                ReadError::LongLine {
                    line: self.line,
                    limit: LINE_BYTES,
                }
            }));
        }
        if n > self.left {
            return Some(Err(ReadError::TooLarge { limit: self.limit }));
        }
        self.left -= n;
        Some(String::from_utf8(buf).map_err(|_| ReadError::Utf8))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("acp-bounded-{}-{name}", std::process::id()));
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn a_read_stops_one_byte_past_the_limit() {
        let p = tmp("r", b"0123456789");
        assert_eq!(read(&p, 10).unwrap().len(), 10);
        assert!(matches!(read(&p, 9), Err(ReadError::TooLarge { limit: 9 })));
        assert!(matches!(
            read_to_string(&tmp("u", b"\xff"), 9),
            Err(ReadError::Utf8)
        ));
        #[cfg(target_os = "linux")]
        assert!(matches!(
            read(Path::new("/dev/zero"), 1 << 20),
            Err(ReadError::TooLarge { .. })
        ));
        let _ = std::fs::remove_file(p);
    }

    #[test]
    fn lines_are_split_as_bufread_does_and_bounded() {
        let p = tmp("l", b"a\r\nb\n\nc");
        let v: Vec<String> = lines(&p, 100).unwrap().map(Result::unwrap).collect();
        assert_eq!(v, ["a", "b", "", "c"]);
        // The total bound: 7 bytes, 6 allowed; the third line passes it.
        let r: Vec<_> = lines(&p, 6).unwrap().collect();
        assert!(matches!(
            r.last(),
            Some(Err(ReadError::TooLarge { limit: 6 }))
        ));
        assert_eq!(r.len(), 4);
        #[cfg(target_os = "linux")]
        {
            let mut z = lines(Path::new("/dev/zero"), 1 << 40).unwrap();
            assert!(matches!(
                z.next(),
                Some(Err(ReadError::LongLine { line: 1, .. }))
            ));
            assert!(z.next().is_none());
        }
        let _ = std::fs::remove_file(p);
    }
}
