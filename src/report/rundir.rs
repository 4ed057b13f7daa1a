//! Run directories: one writer at a time, and results that become visible whole or not at all.
//!
//! - [`lock`]: an advisory lock (`flock`) on `DIR/.lock`, held for the whole command. A second
//!   `train`, `eval`, `sweep` or `nn dump` into the same directory gets [`ReportError::Locked`]
//!   (exit 2) instead of interleaving its files with the first one's. The lock file stays (it is
//!   empty); removing it could let two processes lock two different files of the same name.
//! - [`Staged`]: a result of several files (`eval`: `trajectory.jsonl` + `metrics.json`;
//!   `nn dump`: three safetensors files) is written into a sibling directory
//!   `PARENT/.NAME.stage-PID/`, which also gets hard links to the files already in `DIR` that
//!   the result does not replace (the `.lock` among them, so the lock carries over), and is then
//!   swapped with `DIR` by one `renameat2(RENAME_EXCHANGE)`: a reader, a crash or a full disk
//!   sees the old result or the new one, never a mix.
//! - Where the exchange is not available (not Linux/glibc, a file system without it, a
//!   read-only parent, a `DIR` holding directories) the commit goes through `DIR/MANIFEST.json`
//!   ([`MANIFEST`]): a manifest naming the result's files as pending replaces the old one (or
//!   is added), the files are renamed into place one by one, then the manifest listing each
//!   file's size and SHA-256 replaces it, last. Every reader of a result ([`Vouched`]:
//!   `render`, `view`, the attention figure, a sweep's tables) refuses a file the manifest
//!   names as pending (its commit was killed or failed mid-way) and trusts a file it lists only
//!   as listed; a file it does not name was committed by the exchange (which drops the entries
//!   of the files it swaps in). A destination that is a directory, or a manifest that is not
//!   one, is refused before anything is written.
//!   Test hook: `ACP_FORCE_NO_EXCHANGE=1` takes the per-file path (as a read-only parent
//!   does), `ACP_FORCE_NO_EXCHANGE=einval` stages and then fails the exchange with `EINVAL`
//!   (as a file system without it does); `tests/rundir.rs` kills and fails both at each rename.
//! - [`remove_temporaries`]: what a killed writer left behind (`.NAME.tmp-PID` files, stage
//!   directories) is removed by the next writer, under the lock.

use super::{io_err, ReportError};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The name of the lock file of a run directory.
pub const LOCK_FILE: &str = ".lock";

/// The manifest of the results committed without the exchange (see the module docs).
pub const MANIFEST: &str = "MANIFEST.json";

/// The manifest's `format`.
const MANIFEST_FORMAT: &str = "acp-gpu run directory manifest 1";

/// A manifest is a few lines; anything larger is not one.
const MANIFEST_BYTES: u64 = 1 << 20;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format: String,
    /// The files of the results committed through the manifest, as they were written.
    files: Vec<ManifestEntry>,
    /// The files of a commit that began and did not finish (killed or failed mid-way): no
    /// reader trusts them until a later commit of the same files finishes.
    pending: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestEntry {
    name: String,
    bytes: u64,
    sha256: String,
}

impl Manifest {
    /// What stays of it when the files `names` are committed again.
    fn without(&self, names: &[String]) -> Manifest {
        Manifest {
            format: MANIFEST_FORMAT.into(),
            files: (self.files.iter())
                .filter(|f| !names.contains(&f.name))
                .cloned()
                .collect(),
            pending: (self.pending.iter())
                .filter(|n| !names.contains(n))
                .cloned()
                .collect(),
        }
    }

    fn is_empty(&self) -> bool {
        self.files.is_empty() && self.pending.is_empty()
    }
}

/// `dir`'s manifest, `None` where it has none, or why it is not one.
fn read_manifest(dir: &Path) -> Result<Option<Manifest>, String> {
    let path = dir.join(MANIFEST);
    if let Err(e) = std::fs::symlink_metadata(&path) {
        if e.kind() == std::io::ErrorKind::NotFound {
            return Ok(None);
        }
    }
    let text = crate::bounded::read_to_string(&path, MANIFEST_BYTES).map_err(|e| e.to_string())?;
    let m: Manifest =
        serde_json::from_str(&text).map_err(|e| format!("not a manifest of acp-gpu: {e}"))?;
    if m.format != MANIFEST_FORMAT {
        return Err(format!(
            "the format `{}`, not `{MANIFEST_FORMAT}`",
            m.format
        ));
    }
    Ok(Some(m))
}

/// What a run directory vouches for, read once by a reader of its result.
#[derive(Debug)]
pub struct Vouched {
    dir: PathBuf,
    /// `None`: no manifest (every file committed by the exchange, or by an older acp-gpu).
    manifest: Option<Manifest>,
}

/// Reads `dir`'s manifest, where it has one. The error is the reason, for the reader to prefix
/// with the file it was reading.
pub fn vouched(dir: &Path) -> Result<Vouched, String> {
    Ok(Vouched {
        dir: dir.to_path_buf(),
        manifest: read_manifest(dir)?,
    })
}

impl Vouched {
    /// The manifest's entry of result file `name`; `None` where no commit through the manifest
    /// wrote it; an error where such a commit began and did not finish.
    fn entry(&self, name: &str) -> Result<Option<&ManifestEntry>, String> {
        let Some(m) = &self.manifest else {
            return Ok(None);
        };
        if m.pending.iter().any(|n| n == name) {
            return Err(format!(
                "not trusted: the directory's {MANIFEST} says the commit that wrote it did not \
                 finish (the writer was killed or failed mid-way); run the command that wrote \
                 it again"
            ));
        }
        Ok(m.files.iter().find(|f| f.name == name))
    }

    fn compare(f: &ManifestEntry, bytes: u64, sha256: &str) -> Result<(), String> {
        if (bytes, sha256) == (f.bytes, f.sha256.as_str()) {
            return Ok(());
        }
        Err(format!(
            "not trusted: it is not the file the directory's {MANIFEST} lists ({} B, sha256 \
             {}; found {bytes} B, sha256 {sha256}): it was changed since its commit; run the \
             command that wrote it again",
            f.bytes, f.sha256
        ))
    }

    /// Checks `bytes`, read whole from result file `name`, against the manifest.
    pub fn check_bytes(&self, name: &str, bytes: &[u8]) -> Result<(), String> {
        match self.entry(name)? {
            None => Ok(()),
            Some(f) => Self::compare(f, bytes.len() as u64, &super::sha256::sha256_hex(bytes)),
        }
    }

    /// Checks result file `name` as it is on disk (for a file read piece by piece). A missing
    /// file passes unless a commit of it did not finish: its reader says that it is missing.
    pub fn check_file(&self, name: &str) -> Result<(), String> {
        let Some(f) = self.entry(name)? else {
            return Ok(());
        };
        let path = self.dir.join(name);
        if !path.exists() {
            return Ok(());
        }
        // At most one byte more than listed is read: a longer file differs already.
        let (n, sha) = super::sha256::file_sha256_hex(&path, f.bytes.saturating_add(1))
            .map_err(|e| e.to_string())?;
        Self::compare(f, n, &sha)
    }
}

/// A held lock on a run directory; released when dropped (or when the process dies).
#[derive(Debug)]
pub struct DirLock {
    _file: File,
}

/// Creates `dir` if needed and locks it for this process, or says which directory is in use.
pub fn lock(dir: &Path) -> Result<DirLock, ReportError> {
    super::ensure_dir(dir)?;
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| io_err(dir, e))?;
    match file.try_lock() {
        Ok(()) => Ok(DirLock { _file: file }),
        Err(std::fs::TryLockError::WouldBlock) => Err(ReportError::Locked {
            dir: dir.display().to_string(),
        }),
        Err(std::fs::TryLockError::Error(e)) => Err(io_err(dir, e)),
    }
}

/// Whether a file name is one of our temporaries (`.NAME.tmp-PID`, `.NAME.tmpPID`).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp")
}

/// Removes temporaries left in `dir` by a killed writer, and stage directories of `dir` left in
/// its parent. Call it holding [`lock`] on `dir`: only then are they certainly nobody's. Returns
/// how many it removed.
pub fn remove_temporaries(dir: &Path) -> usize {
    let mut n = 0;
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let is_file = e.file_type().is_ok_and(|t| t.is_file());
            if is_file && is_temporary(&name) && std::fs::remove_file(e.path()).is_ok() {
                n += 1;
            }
        }
    }
    if let Some((parent, name)) = parent_and_name(dir) {
        let prefix = format!(".{name}.stage-");
        if let Ok(rd) = std::fs::read_dir(&parent) {
            for e in rd.flatten() {
                let f = e.file_name().to_string_lossy().to_string();
                if f.starts_with(&prefix) && std::fs::remove_dir_all(e.path()).is_ok() {
                    n += 1;
                }
            }
        }
    }
    n
}

/// The parent directory and the final name of `dir`, resolved (`.`, `..`, symlinks).
fn parent_and_name(dir: &Path) -> Option<(PathBuf, String)> {
    let c = std::fs::canonicalize(dir).ok()?;
    let name = c.file_name()?.to_string_lossy().to_string();
    Some((c.parent()?.to_path_buf(), name))
}

/// A multi-file result being written; [`Staged::commit`] makes it visible at once.
pub struct Staged {
    dir: PathBuf,
    /// The stage directory (exchange) or `None` (one rename per file into `dir`).
    stage: Option<PathBuf>,
    /// The result's file names, in commit order.
    names: Vec<String>,
    /// `dir`'s manifest when the result began (`dir` is locked: it stays so).
    old: Option<Manifest>,
    committed: bool,
}

/// One file of a [`Staged`] result.
pub struct StagedFile {
    path: PathBuf,
    file: BufWriter<File>,
}

impl StagedFile {
    pub fn writer(&mut self) -> &mut impl Write {
        &mut self.file
    }
}

impl Staged {
    /// Starts a result of the files `names` in `dir` (which exists and is locked by the caller).
    /// What cannot be committed is refused here, before anything is written: a destination
    /// that is a directory, a manifest that is not one.
    pub fn begin(dir: &Path, names: &[&str]) -> Result<Self, ReportError> {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        refuse_directories(dir, &names)?;
        let old = read_manifest(dir).map_err(|r| {
            let why = format!("{r}; remove it to write a new result (its readers refuse it)");
            io_err(&dir.join(MANIFEST), std::io::Error::other(why))
        })?;
        let stage = Self::make_stage(dir, &names, old.as_ref());
        Ok(Self {
            dir: dir.to_path_buf(),
            stage,
            names,
            old,
            committed: false,
        })
    }

    /// The stage directory with links to every other file of `dir`, or `None` where the
    /// exchange cannot be used.
    fn make_stage(dir: &Path, names: &[String], old: Option<&Manifest>) -> Option<PathBuf> {
        let linux = cfg!(all(target_os = "linux", target_env = "gnu"));
        if !linux || forced() == Some(Forced::NoStage) {
            return None;
        }
        let (parent, name) = parent_and_name(dir)?;
        let stage = parent.join(format!(".{name}.stage-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&stage);
        std::fs::create_dir(&stage).ok()?;
        let link_all = || -> Option<()> {
            for e in std::fs::read_dir(dir).ok()?.flatten() {
                let f = e.file_name().to_string_lossy().to_string();
                // A directory cannot be hard-linked (and one named like a result file is not
                // ours to drop): fall back to per-file renames.
                if !e.file_type().ok()?.is_file() {
                    return None;
                }
                // The old manifest is not linked: the stage gets what stays of it.
                if names.contains(&f) || is_temporary(&f) || f == MANIFEST {
                    continue;
                }
                std::fs::hard_link(e.path(), stage.join(&f)).ok()?;
            }
            // The exchanged files are vouched for by the exchange: the manifest keeps only
            // the other files' entries (of results committed through it), if any.
            if let Some(kept) = old.map(|m| m.without(names)).filter(|m| !m.is_empty()) {
                let json = manifest_json(&kept).ok()?;
                let mut f = File::create(stage.join(MANIFEST)).ok()?;
                f.write_all(&json).ok()?;
                f.sync_all().ok()?;
            }
            Some(())
        };
        match link_all() {
            Some(()) => Some(stage),
            None => {
                let _ = std::fs::remove_dir_all(&stage);
                None
            }
        }
    }

    /// Where the result file `name` is written before the commit (for writers that create
    /// the file themselves, atomically: it must exist whole or not at all at the commit).
    pub fn path(&self, name: &str) -> PathBuf {
        self.tmp_path(name)
    }

    fn tmp_path(&self, name: &str) -> PathBuf {
        match &self.stage {
            Some(s) => s.join(name),
            None => self.dir.join(format!(".{name}.tmp-{}", std::process::id())),
        }
    }

    /// Opens result file `name` for writing (it must be one of the names of [`Staged::begin`]).
    pub fn create(&self, name: &str) -> Result<StagedFile, ReportError> {
        debug_assert!(self.names.iter().any(|n| n == name));
        let path = self.tmp_path(name);
        let f = File::create(&path).map_err(|e| io_err(&self.dir.join(name), e))?;
        Ok(StagedFile {
            path,
            file: BufWriter::new(f),
        })
    }

    /// Flushes and syncs a file of the result.
    pub fn finish(&self, f: StagedFile) -> Result<(), ReportError> {
        let name = f.path.file_name().map(|s| s.to_os_string());
        let shown = self.dir.join(name.unwrap_or_default());
        let file = f
            .file
            .into_inner()
            .map_err(|e| io_err(&shown, e.into_error()))?;
        file.sync_all().map_err(|e| io_err(&shown, e))
    }

    /// Writes result file `name` whole.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<(), ReportError> {
        let mut f = self.create(name)?;
        f.file
            .write_all(bytes)
            .map_err(|e| io_err(&self.dir.join(name), e))?;
        self.finish(f)
    }

    /// Makes every file of the result visible together (see the module docs). A name of
    /// [`Staged::begin`] that was not written is absent afterwards: the result is exactly the
    /// files written.
    pub fn commit(mut self) -> Result<(), ReportError> {
        match self.stage.clone() {
            Some(stage) => {
                let swapped = match forced() {
                    Some(Forced::Einval) => Err(std::io::Error::from_raw_os_error(libc::EINVAL)),
                    _ => exchange(&stage, &self.dir),
                };
                match swapped {
                    Ok(()) => {}
                    // The file system cannot exchange: one rename per file, from the stage.
                    Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) => {
                        self.commit_by_manifest(|n| stage.join(n))?
                    }
                    Err(e) => return Err(io_err(&self.dir, e)),
                }
                self.committed = true;
                // After an exchange `stage` holds the old result.
                let _ = std::fs::remove_dir_all(&stage);
                sync_parent(&self.dir);
            }
            None => {
                self.commit_by_manifest(|n| self.tmp_path(n))?;
                self.committed = true;
            }
        }
        sync_dir(&self.dir);
        Ok(())
    }

    /// The commit without the exchange: a manifest naming the result's files as pending
    /// replaces the old one (or is added), the files are renamed into place (the unwritten ones
    /// removed), then the manifest listing each file's size and SHA-256 replaces it, last.
    fn commit_by_manifest(&self, from: impl Fn(&str) -> PathBuf) -> Result<(), ReportError> {
        // What would fail for certain mid-way is refused before the old result is touched.
        refuse_directories(&self.dir, &self.names)?;
        // The new result as it is on disk (each file written and synced).
        let mut new = Vec::new();
        for name in &self.names {
            let src = from(name);
            if src.exists() {
                let (bytes, sha256) = super::sha256::file_sha256_hex(&src, u64::MAX)
                    .map_err(|e| io_err(&self.dir.join(name), e))?;
                new.push(ManifestEntry {
                    name: name.clone(),
                    bytes,
                    sha256,
                });
            }
        }
        let kept = self.old.clone().unwrap_or_default().without(&self.names);
        let mut during = kept.clone();
        during.pending.extend(self.names.iter().cloned());
        self.write_manifest(&during)?;
        self.rename_each(from)?;
        sync_dir(&self.dir);
        let mut done = kept;
        done.files.extend(new);
        self.write_manifest(&done)
    }

    /// Replaces `dir`'s manifest atomically, durably before whatever follows.
    fn write_manifest(&self, m: &Manifest) -> Result<(), ReportError> {
        let path = self.dir.join(MANIFEST);
        let json = manifest_json(m).map_err(|e| io_err(&path, e))?;
        super::write_atomic(&path, &json)?;
        sync_dir(&self.dir);
        Ok(())
    }

    /// Moves each written file of the result into `dir` in order, removing the unwritten ones.
    fn rename_each(&self, from: impl Fn(&str) -> PathBuf) -> Result<(), ReportError> {
        for name in &self.names {
            let (src, dst) = (from(name), self.dir.join(name));
            if src.exists() {
                std::fs::rename(&src, &dst).map_err(|e| io_err(&dst, e))?;
            } else {
                let _ = std::fs::remove_file(&dst);
            }
        }
        Ok(())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // Not committed: the old result stays as it was; the new files go.
        match &self.stage {
            Some(s) => {
                let _ = std::fs::remove_dir_all(s);
            }
            None if !self.committed => {
                for name in &self.names {
                    let _ = std::fs::remove_file(self.tmp_path(name));
                }
            }
            None => {}
        }
    }
}

fn manifest_json(m: &Manifest) -> std::io::Result<Vec<u8>> {
    let mut json = serde_json::to_vec_pretty(m).map_err(std::io::Error::other)?;
    json.push(b'\n');
    Ok(json)
}

/// Refuses a result whose file (or manifest) would replace a directory in `dir`: its rename
/// would fail after the files before it had been replaced.
fn refuse_directories(dir: &Path, names: &[String]) -> Result<(), ReportError> {
    for name in names.iter().map(String::as_str).chain([MANIFEST]) {
        let dst = dir.join(name);
        if std::fs::symlink_metadata(&dst).is_ok_and(|m| m.is_dir()) {
            let why = "it is a directory, which a result file cannot replace; the old result \
                       is left as it was";
            return Err(io_err(&dst, std::io::Error::other(why)));
        }
    }
    Ok(())
}

/// The commit path the test hook `ACP_FORCE_NO_EXCHANGE` forces (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Forced {
    /// No stage: the files are written beside the old ones and renamed one by one.
    NoStage,
    /// A stage, then an exchange that fails with `EINVAL`.
    Einval,
}

fn forced() -> Option<Forced> {
    match std::env::var("ACP_FORCE_NO_EXCHANGE").ok()?.as_str() {
        "" | "0" => None,
        "einval" => Some(Forced::Einval),
        _ => Some(Forced::NoStage),
    }
}

/// Swaps two directory entries atomically.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))
    };
    let (ca, cb) = (c(a)?, c(b)?);
    // SAFETY: two valid NUL-terminated paths; renameat2 reads them and touches no memory of ours.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn exchange(_: &Path, _: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

/// Makes a rename inside `dir` durable (best effort: not every platform can sync a directory).
pub fn sync_dir(dir: &Path) {
    if let Ok(f) = File::open(dir) {
        let _ = f.sync_all();
    }
}

fn sync_parent(dir: &Path) {
    if let Some((parent, _)) = parent_and_name(dir) {
        sync_dir(&parent);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("acp-rundir-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A result of `files` committed into `dir` without the exchange.
    fn commit_by_manifest(dir: &Path, files: &[(&str, &[u8])]) -> Result<(), ReportError> {
        let names: Vec<&str> = files.iter().map(|f| f.0).collect();
        let mut st = Staged::begin(dir, &names)?;
        // As where the exchange is not available.
        if let Some(s) = st.stage.take() {
            let _ = std::fs::remove_dir_all(s);
        }
        for (n, b) in files {
            st.write(n, b)?;
        }
        st.commit()
    }

    fn write_manifest(dir: &Path, m: &Manifest) {
        std::fs::write(dir.join(MANIFEST), manifest_json(m).unwrap()).unwrap();
    }

    #[test]
    fn a_manifest_vouches_for_what_it_lists_as_written_and_refuses_what_is_pending() {
        let d = tmp("vouch");
        commit_by_manifest(&d, &[("a", b"one"), ("b", b"two")]).unwrap();
        let v = vouched(&d).unwrap();
        assert_eq!(v.check_bytes("a", b"one"), Ok(()));
        assert_eq!(v.check_file("b"), Ok(()));
        // A file that is not the one listed, and a file no manifest commit wrote.
        assert!(v
            .check_bytes("a", b"One")
            .unwrap_err()
            .contains("not the file"));
        std::fs::write(d.join("b"), b"twO").unwrap();
        assert!(v.check_file("b").unwrap_err().contains("not the file"));
        std::fs::write(d.join("b"), b"two!").unwrap();
        assert!(v.check_file("b").unwrap_err().contains("not the file"));
        assert_eq!(v.check_bytes("c", b"anything"), Ok(()));
        // A commit that did not finish: its files are refused, the others stay vouched for.
        let mut m = read_manifest(&d).unwrap().unwrap();
        m.pending.push("a".into());
        m.files.retain(|f| f.name != "a");
        write_manifest(&d, &m);
        let v = vouched(&d).unwrap();
        assert!(v
            .check_bytes("a", b"one")
            .unwrap_err()
            .contains("did not finish"));
        assert!(v.check_file("a").unwrap_err().contains("did not finish"));
        assert!(v.check_file("b").unwrap_err().contains("not the file"));
        // A later commit of the pending files finishes it; the other entries are kept.
        std::fs::write(d.join("b"), b"two").unwrap();
        commit_by_manifest(&d, &[("a", b"three")]).unwrap();
        let m = read_manifest(&d).unwrap().unwrap();
        assert!(m.pending.is_empty());
        let names: Vec<&str> = m.files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["b", "a"]);
        let v = vouched(&d).unwrap();
        assert_eq!(v.check_file("a"), Ok(()));
        assert_eq!(v.check_file("b"), Ok(()));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_manifest_that_is_not_one_is_refused_by_readers_and_writers() {
        let d = tmp("bad");
        for text in ["{", "{\"format\":\"other\",\"files\":[],\"pending\":[]}"] {
            std::fs::write(d.join(MANIFEST), text).unwrap();
            assert!(vouched(&d).is_err(), "{text}");
            let e = commit_by_manifest(&d, &[("a", b"x")])
                .unwrap_err()
                .to_string();
            assert!(e.contains(MANIFEST) && e.contains("remove it"), "{e}");
            assert!(!d.join("a").exists());
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn the_exchange_keeps_only_the_entries_of_the_files_it_does_not_swap_in() {
        let d = tmp("exchange");
        commit_by_manifest(&d, &[("a", b"one"), ("b", b"two")]).unwrap();
        let st = Staged::begin(&d, &["a"]).unwrap();
        if st.stage.is_none() {
            return; // no exchange on this platform
        }
        st.write("a", b"new").unwrap();
        st.commit().unwrap();
        let m = read_manifest(&d).unwrap().unwrap();
        let names: Vec<&str> = m.files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["b"]);
        assert_eq!(std::fs::read(d.join("a")).unwrap(), b"new");
        // Swapping in every listed file leaves no manifest.
        let st = Staged::begin(&d, &["b"]).unwrap();
        st.write("b", b"new").unwrap();
        st.commit().unwrap();
        assert!(!d.join(MANIFEST).exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
