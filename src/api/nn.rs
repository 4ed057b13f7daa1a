//! The `nn dump` job: a random network, a batch and its outputs and gradients as safetensors,
//! to check a port of the network to another framework.

use super::ApiError;
use crate::config::Config;
use std::path::PathBuf;

/// What `acp-gpu nn dump` takes.
pub struct NnDumpOptions {
    pub cfg: Config,
    pub out: PathBuf,
    /// `transformer | mlp`.
    pub arch: String,
    /// Agents (a multiple of `env.num_uavs`).
    pub batch: usize,
    pub seed: u64,
}

/// What it wrote.
pub struct NnDumpReport {
    /// The directory holding `model`, `batch` and `outputs.safetensors`.
    pub dir: PathBuf,
}

/// Writes the three dump files into `o.out`.
pub fn nn_dump(o: &NnDumpOptions) -> Result<NnDumpReport, ApiError> {
    let arch: crate::nn::Arch = o.arch.parse()?;
    let (n, k) = (o.cfg.env.num_uavs as usize, o.cfg.env.num_pois as usize);
    crate::nn::dump::dump(&o.out, arch, o.batch, o.seed, n, k)?;
    Ok(NnDumpReport { dir: o.out.clone() })
}
