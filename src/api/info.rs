//! The `info` job: the platform, the adapters wgpu finds and the backend `auto` would choose.

use crate::gpu::{AdapterPref, AdapterReport, GpuContext};

/// What `acp-gpu info` reports.
pub struct InfoReport {
    pub version: &'static str,
    pub os: &'static str,
    pub arch: &'static str,
    /// Threads of rayon's global pool.
    pub threads: usize,
    pub adapters: Vec<AdapterReport>,
    /// `auto`'s choice: the hardware adapter's label, or why there is none.
    pub auto: Result<String, String>,
}

/// Probes the platform and the adapters.
pub fn info() -> InfoReport {
    InfoReport {
        version: env!("CARGO_PKG_VERSION"),
        os: std::env::consts::OS,
        arch: std::env::consts::ARCH,
        threads: rayon::current_num_threads(),
        adapters: crate::gpu::list_adapters(),
        auto: GpuContext::new(AdapterPref::HardwareOnly)
            .map(|c| c.adapter_label())
            .map_err(|e| e.to_string()),
    }
}
