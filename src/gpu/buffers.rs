//! Buffer helpers: storage buffers, explicit uploads and blocking readbacks through a staging
//! buffer, and the transfer counters every host <-> device copy of [`crate::gpu::GpuEnv`] goes
//! through (so "nothing is read back per step" is a checked number, not a promise).

use super::{GpuContext, GpuError};

/// Host <-> device traffic and submissions so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Transfers {
    pub uploads: u64,
    pub upload_bytes: u64,
    pub readbacks: u64,
    pub readback_bytes: u64,
    pub submissions: u64,
}

impl std::ops::AddAssign for Transfers {
    fn add_assign(&mut self, o: Self) {
        self.uploads += o.uploads;
        self.upload_bytes += o.upload_bytes;
        self.readbacks += o.readbacks;
        self.readback_bytes += o.readback_bytes;
        self.submissions += o.submissions;
    }
}

/// A zeroed storage buffer that can be copied to and from.
pub fn storage(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        // wgpu rejects zero-sized bindings; a 4-byte floor keeps empty planes bindable.
        size: bytes.max(4).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A uniform buffer of `bytes` (written by [`upload`] or a queue write before its submission).
pub fn uniform(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Writes `data` at byte `offset` of `buf` (queued; executes before the next submission).
pub fn upload<T: bytemuck::Pod>(
    ctx: &GpuContext,
    buf: &wgpu::Buffer,
    offset: u64,
    data: &[T],
    t: &mut Transfers,
) {
    let bytes: &[u8] = bytemuck::cast_slice(data);
    if bytes.is_empty() {
        return;
    }
    ctx.queue.write_buffer(buf, offset, bytes);
    t.uploads += 1;
    t.upload_bytes += bytes.len() as u64;
}

/// Copies `out.len()` elements from byte `offset` of `buf` into `out`, blocking until done.
pub fn read_into<T: bytemuck::Pod>(
    ctx: &GpuContext,
    buf: &wgpu::Buffer,
    offset: u64,
    out: &mut [T],
) -> Result<(), GpuError> {
    read_many(ctx, &mut [(buf, offset, bytemuck::cast_slice_mut(out))])
}

/// Several readbacks in one submission and one map: `(buffer, byte offset, destination)`.
pub fn read_many(
    ctx: &GpuContext,
    parts: &mut [(&wgpu::Buffer, u64, &mut [u8])],
) -> Result<(), GpuError> {
    let enc = ctx.device.create_command_encoder(&Default::default());
    submit_and_read(ctx, enc, parts)
}

/// Submits `enc` (work recorded by the caller) with the copies of `parts` into one staging
/// buffer appended, and reads them back with one map: the work and its readback in one
/// submission.
pub fn submit_and_read(
    ctx: &GpuContext,
    mut enc: wgpu::CommandEncoder,
    parts: &mut [(&wgpu::Buffer, u64, &mut [u8])],
) -> Result<(), GpuError> {
    let total: u64 = parts.iter().map(|p| p.2.len() as u64).sum();
    if total == 0 {
        ctx.queue.submit([enc.finish()]);
        return Ok(());
    }
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: total,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut at = 0u64;
    for (buf, off, dst) in parts.iter() {
        let n = dst.len() as u64;
        if n > 0 {
            enc.copy_buffer_to_buffer(buf, *off, &staging, at, n);
        }
        at += n;
    }
    ctx.queue.submit([enc.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    staging.map_async(wgpu::MapMode::Read, .., move |r| {
        // The receiver outlives the poll below; a send error cannot happen.
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv()
        .map_err(|e| GpuError::Wgpu(format!("readback callback dropped: {e}")))?
        .map_err(|e| GpuError::Wgpu(format!("readback map failed: {e}")))?;
    {
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| GpuError::Wgpu(format!("readback view: {e}")))?;
        let mut at = 0usize;
        for (_, _, dst) in parts.iter_mut() {
            let n = dst.len();
            dst.copy_from_slice(&view[at..at + n]);
            at += n;
        }
    }
    staging.unmap();
    Ok(())
}
