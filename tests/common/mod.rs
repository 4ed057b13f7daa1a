//! Shared test helpers: GPU gating and seeded random states.
//!
//! [`gpu`] returns a context on any adapter (lavapipe included). With no adapter it prints why
//! and returns `None` (the test then skips), unless `ACP_REQUIRE_GPU=1`, where it panics so CI
//! cannot pass without running the shaders.
#![allow(dead_code)]

use acp_gpu::gpu::{AdapterPref, GpuContext};
use std::sync::OnceLock;

/// One context per test binary (tests in a binary run on threads; the device is shared).
pub fn gpu(test: &str) -> Option<GpuContext> {
    static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    let r =
        CTX.get_or_init(|| GpuContext::new(AdapterPref::AllowSoftware).map_err(|e| e.to_string()));
    match r {
        Ok(c) => Some(c.clone()),
        Err(e) => {
            if std::env::var("ACP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: ACP_REQUIRE_GPU=1 but no GPU adapter: {e}");
            }
            eprintln!(
                "SKIPPED {test}: no GPU adapter ({e}); set ACP_REQUIRE_GPU=1 to fail instead"
            );
            None
        }
    }
}

/// `|a - b| <= abs + rel * max(|a|, |b|)`; NaN and infinities must match exactly.
pub fn close(a: f32, b: f32, rel: f32, abs: f32) -> bool {
    if a == b {
        return true;
    }
    if !a.is_finite() || !b.is_finite() {
        return false;
    }
    (a - b).abs() <= abs + rel * a.abs().max(b.abs())
}
