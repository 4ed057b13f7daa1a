//! Checkpoint methods: the sweep file's `[checkpoint]` actors, read and hashed (SHA-256) when the
//! file is loaded so that every run can check it evaluates the very same bytes.

use crate::policy::learned::ActorPolicy;
use crate::report;
use std::path::{Path, PathBuf};

/// A checkpoint method's file, as the sweep file names it and as it was read at load time.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointRef {
    /// The path as written in the sweep file.
    pub spec: String,
    /// The path the runs use: `spec` joined to the sweep file's directory.
    pub path: PathBuf,
    /// SHA-256 of the file's bytes (hex).
    pub sha256: String,
    /// Size of the file in bytes.
    pub bytes: u64,
}

/// Reads the checkpoint of method `label`, hashes it and checks that it loads as an actor.
pub(super) fn read_checkpoint(
    label: &str,
    spec: &str,
    dir: &Path,
) -> Result<(CheckpointRef, ActorPolicy), String> {
    let path = dir.join(spec);
    if !spec.ends_with(".safetensors") {
        return Err(format!(
            "checkpoint `{label}` = `{spec}`: a trained actor is a `.safetensors` file"
        ));
    }
    let bytes = crate::bounded::read(&path, crate::bounded::TENSOR_FILE_BYTES).map_err(|e| {
        format!(
            "checkpoint `{label}`: cannot read `{}`: {e}",
            path.display()
        )
    })?;
    let actor = ActorPolicy::load(&path)
        .map_err(|e| format!("checkpoint `{label}`: not a loadable actor: {e}"))?;
    Ok((
        CheckpointRef {
            spec: spec.to_string(),
            sha256: report::sha256::sha256_hex(&bytes),
            bytes: bytes.len() as u64,
            path,
        },
        actor,
    ))
}
