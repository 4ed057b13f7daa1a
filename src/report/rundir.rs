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
//!   sees the old result or the new one, never a mix. Where the exchange is not available (not
//!   Linux/glibc, a file system without it, a read-only parent, a `DIR` holding directories) the
//!   files are renamed into place one by one, the file named last in [`Staged::begin`] last.
//! - [`remove_temporaries`]: what a killed writer left behind (`.NAME.tmp-PID` files, stage
//!   directories) is removed by the next writer, under the lock.

use super::{io_err, ReportError};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The name of the lock file of a run directory.
pub const LOCK_FILE: &str = ".lock";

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
    pub fn begin(dir: &Path, names: &[&str]) -> Result<Self, ReportError> {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let stage = Self::make_stage(dir, &names);
        Ok(Self {
            dir: dir.to_path_buf(),
            stage,
            names,
            committed: false,
        })
    }

    /// The stage directory with links to every other file of `dir`, or `None` where the
    /// exchange cannot be used.
    fn make_stage(dir: &Path, names: &[String]) -> Option<PathBuf> {
        if !cfg!(all(target_os = "linux", target_env = "gnu")) {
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
                if names.contains(&f) || is_temporary(&f) {
                    continue;
                }
                std::fs::hard_link(e.path(), stage.join(&f)).ok()?;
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
                match exchange(&stage, &self.dir) {
                    Ok(()) => {}
                    // The file system cannot exchange: one rename per file, from the stage.
                    Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) => {
                        self.rename_each(|n| stage.join(n))?
                    }
                    Err(e) => return Err(io_err(&self.dir, e)),
                }
                self.committed = true;
                // After an exchange `stage` holds the old result.
                let _ = std::fs::remove_dir_all(&stage);
                sync_parent(&self.dir);
            }
            None => {
                self.rename_each(|n| self.tmp_path(n))?;
                self.committed = true;
            }
        }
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
