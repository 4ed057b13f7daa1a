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

/// u32 words per row of a bit-packed mask of `n` entities: `ceil(n / 32)`.
pub fn mask_words(n: usize) -> usize {
    n.div_ceil(32)
}

/// Packs rows of `n` values (`[rows, n]`) into bits, `[rows, mask_words(n)]`: bit `j % 32` of
/// word `j / 32` of a row is set where `set(value j)`. The layout of the device's bit planes:
/// the observation masks ([`pack_mask`]) and the active links (`gpu::env::pack_active`).
pub fn pack_rows<T>(vals: &[T], n: usize, set: impl Fn(&T) -> bool) -> Vec<u32> {
    let w = mask_words(n).max(1);
    let rows = vals.len().checked_div(n).unwrap_or(0);
    let mut out = vec![0u32; rows * w];
    for (row, bits) in vals.chunks_exact(n.max(1)).zip(out.chunks_exact_mut(w)) {
        for (j, v) in row.iter().enumerate() {
            if set(v) {
                bits[j / 32] |= 1 << (j % 32);
            }
        }
    }
    out
}

/// The inverse of [`pack_rows`]: `out` (`[rows, n]`) gets `one` where a bit is set, else `zero`.
pub fn unpack_rows<T: Copy>(bits: &[u32], n: usize, out: &mut [T], one: T, zero: T) {
    let w = mask_words(n).max(1);
    for (row, b) in out.chunks_exact_mut(n.max(1)).zip(bits.chunks_exact(w)) {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if b[j / 32] >> (j % 32) & 1 == 1 {
                one
            } else {
                zero
            };
        }
    }
}

/// Packs an f32 mask of rows of `n` entities (valid where `> 0.5`, the test the networks
/// apply) with [`pack_rows`]. The shaders store and read masks this way (32x fewer stores than
/// one f32 per entity, the cost that dominated `observe_env` on lavapipe).
pub fn pack_mask(mask: &[f32], n: usize) -> Vec<u32> {
    pack_rows(mask, n, |&m| m > 0.5)
}

/// The inverse of [`pack_mask`]: `out` (`[rows, n]`) gets 1.0 where a bit is set, else 0.0.
pub fn unpack_mask(bits: &[u32], n: usize, out: &mut [f32]) {
    unpack_rows(bits, n, out, 1.0, 0.0);
}

/// Interleaves two planes into pairs, `out[2 i + c] = planes[c][i]` (`c` = 0, 1): the layout of
/// the device's `vec2` arrays (`poi_f`, `poi_u`), whose components are `planes`' order.
pub fn interleave2<T: Copy>(planes: [&[T]; 2]) -> Vec<T> {
    debug_assert_eq!(planes[0].len(), planes[1].len());
    planes[0]
        .iter()
        .zip(planes[1])
        .flat_map(|(&a, &b)| [a, b])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_packed_mask_unpacks_to_the_same_mask_across_word_boundaries() {
        for n in [1, 5, 31, 32, 33, 100] {
            let rows = 3;
            let mask: Vec<f32> = (0..rows * n)
                .map(|i| if (i * 7 + i / 5) % 3 == 0 { 1.0 } else { 0.0 })
                .collect();
            let bits = pack_mask(&mask, n);
            assert_eq!(bits.len(), rows * mask_words(n));
            let mut back = vec![0.5; rows * n];
            unpack_mask(&bits, n, &mut back);
            assert_eq!(back, mask, "n = {n}");
        }
        // Entity 33 of a row of 40 is bit 1 of the row's second word.
        let mut m = vec![0.0; 40];
        m[33] = 1.0;
        assert_eq!(pack_mask(&m, 40), vec![0, 2]);
    }

    #[test]
    fn two_planes_interleave_into_pairs() {
        let (a, b) = ([1u32, 2, 3], [10u32, 20, 30]);
        assert_eq!(interleave2([&a, &b]), vec![1, 10, 2, 20, 3, 30]);
    }
}
