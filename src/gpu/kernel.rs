//! A small compute-kernel wrapper: a [`Shader`] declares its WGSL source and the list of its
//! bindings (group 0, binding = position in the list); [`GpuContext::kernel`] builds a [`Kernel`]
//! (pipeline, bind-group layout, workgroup size read from the shader) once per shader and entry
//! point and caches it. No other wgpu pipeline boilerplate is repeated across files.
//!
//! Use:
//! ```ignore
//! static MY: Shader = Shader { stem: "my", source: include_str!("../../shaders/my.wgsl"),
//!     bindings: &[Binding::uniform("params"), Binding::read("x"), Binding::read_write("y")] };
//! let k = ctx.kernel(&MY, "main")?;
//! let bg = k.bind_group(ctx, &[&params, &x, &y]);
//! let mut enc = ctx.device.create_command_encoder(&Default::default());
//! { let mut pass = enc.begin_compute_pass(&Default::default());
//!   k.dispatch(ctx, &mut pass, &bg, n_threads)?; }
//! ctx.queue.submit([enc.finish()]);
//! ```
//! Dispatches of more than `max_compute_workgroups_per_dimension` workgroups are folded into a
//! 2D grid; a shader recovers its linear thread index as
//! `gid.x + gid.y * nwg.x * WG` (`gid` = `global_invocation_id`, `nwg` = `num_workgroups`) and
//! returns when it is past the end.

use super::{GpuContext, GpuError};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// How a shader uses one buffer binding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// `var<uniform>`.
    Uniform,
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// One declared binding: the WGSL variable name and its access.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Binding {
    pub name: &'static str,
    pub access: Access,
}

impl Binding {
    pub const fn uniform(name: &'static str) -> Self {
        Self {
            name,
            access: Access::Uniform,
        }
    }
    pub const fn read(name: &'static str) -> Self {
        Self {
            name,
            access: Access::Read,
        }
    }
    pub const fn read_write(name: &'static str) -> Self {
        Self {
            name,
            access: Access::ReadWrite,
        }
    }
}

/// A WGSL module and its declared bindings (all in group 0, binding index = list position).
#[derive(Debug, Clone, Copy)]
pub struct Shader<'a> {
    /// File stem in `shaders/` (also the cache key and the label).
    pub stem: &'static str,
    pub source: &'a str,
    pub bindings: &'static [Binding],
}

/// The value `v` of `const NAME: u32 = <v>u;` in WGSL `src`, evaluated at compile time where
/// used in a `const` (a missing or malformed constant then fails the build): how the Rust side
/// takes the plane indices from `shaders/env_common.wgsl` instead of keeping a copy.
pub const fn wgsl_u32(src: &str, name: &str) -> usize {
    const fn at(s: &[u8], i: usize, p: &[u8]) -> bool {
        let mut k = 0;
        while k < p.len() {
            if i + k >= s.len() || s[i + k] != p[k] {
                return false;
            }
            k += 1;
        }
        true
    }
    let (s, n) = (src.as_bytes(), name.as_bytes());
    let (pre, post): (&[u8], &[u8]) = (b"const ", b": u32 = ");
    let mut i = 0;
    while i < s.len() {
        if at(s, i, pre) && at(s, i + pre.len(), n) && at(s, i + pre.len() + n.len(), post) {
            let mut j = i + pre.len() + n.len() + post.len();
            let (mut v, start) = (0usize, j);
            while j < s.len() && s[j].is_ascii_digit() {
                v = v * 10 + (s[j] - b'0') as usize;
                j += 1;
            }
            if j == start || j >= s.len() || s[j] != b'u' {
                panic!("WGSL constant is not of the form `const NAME: u32 = <digits>u;`");
            }
            return v;
        }
        i += 1;
    }
    panic!("WGSL constant not found");
}

/// Defines a `#[repr(C)]` uniform struct of 4-byte scalars and its `LAYOUT` (name, byte offset,
/// WGSL type of every field), which [`reflect`] compares with the WGSL struct of the same role
/// (see [`UNIFORM_TWINS`]): one declaration on the Rust side, checked field by field.
macro_rules! uniform_struct {
    ($(#[$m:meta])* pub struct $name:ident { $(pub $f:ident: $t:ident,)* }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name {
            $(pub $f: $t,)*
        }
        impl $name {
            /// `(field, byte offset, WGSL scalar type)` in declaration order.
            pub const LAYOUT: &'static [(&'static str, usize, &'static str)] =
                &[$((stringify!($f), std::mem::offset_of!($name, $f), stringify!($t)),)*];
        }
    };
}
pub(crate) use uniform_struct;

/// `(field, byte offset, WGSL scalar type)` of every field of a uniform struct.
pub type Layout = &'static [(&'static str, usize, &'static str)];

/// WGSL uniform structs and their Rust twins: `(WGSL struct name, Rust layout, Rust size)`.
/// Any shader declaring a struct of that name must match its twin exactly.
pub const UNIFORM_TWINS: &[(&str, Layout, usize)] = &[
    (
        "Params",
        super::env::GpuParams::LAYOUT,
        std::mem::size_of::<super::env::GpuParams>(),
    ),
    (
        "ObsTile",
        super::observe_env::ObsTile::LAYOUT,
        std::mem::size_of::<super::observe_env::ObsTile>(),
    ),
    (
        "LossParams",
        super::nn_loss::LossParams::LAYOUT,
        std::mem::size_of::<super::nn_loss::LossParams>(),
    ),
    (
        "AdamParams",
        super::nn_adam::AdamParams::LAYOUT,
        std::mem::size_of::<super::nn_adam::AdamParams>(),
    ),
    (
        "PpoParams",
        super::ppo_loss::PpoParams::LAYOUT,
        std::mem::size_of::<super::ppo_loss::PpoParams>(),
    ),
    (
        "KlParams",
        super::trpo_kl::KlParams::LAYOUT,
        std::mem::size_of::<super::trpo_kl::KlParams>(),
    ),
    (
        "CgParams",
        super::trpo_cg::CgParams::LAYOUT,
        std::mem::size_of::<super::trpo_cg::CgParams>(),
    ),
    (
        "AdvParams",
        super::trpo_adv::AdvParams::LAYOUT,
        std::mem::size_of::<super::trpo_adv::AdvParams>(),
    ),
];

/// Checks the WGSL struct `name` of `module` against a Rust layout: the same fields in the same
/// order, at the same byte offsets, of the same scalar types, and the same size. `Ok(false)` when
/// the module has no such struct.
pub fn check_uniform_layout(
    module: &naga::Module,
    name: &str,
    layout: &[(&str, usize, &str)],
    size: usize,
) -> Result<bool, String> {
    let Some((_, ty)) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
    else {
        return Ok(false);
    };
    let naga::TypeInner::Struct { members, span } = &ty.inner else {
        return Err(format!("`{name}` is not a struct"));
    };
    for (i, m) in members.iter().enumerate() {
        let wname = m.name.as_deref().unwrap_or("?");
        let wty = match module.types[m.ty].inner {
            naga::TypeInner::Scalar(naga::Scalar::U32) => "u32",
            naga::TypeInner::Scalar(naga::Scalar::F32) => "f32",
            naga::TypeInner::Scalar(naga::Scalar::I32) => "i32",
            _ => "non-scalar",
        };
        let Some(&(rname, roff, rty)) = layout.get(i) else {
            return Err(format!(
                "`{name}` field {i} `{wname}` has no Rust twin (Rust has {} fields)",
                layout.len()
            ));
        };
        if (wname, m.offset as usize, wty) != (rname, roff, rty) {
            return Err(format!(
                "`{name}` field {i}: WGSL `{wname}: {wty}` at byte {}, Rust `{rname}: {rty}` at byte {roff}",
                m.offset
            ));
        }
    }
    if members.len() != layout.len() || *span as usize != size {
        return Err(format!(
            "`{name}`: WGSL has {} fields in {span} bytes, Rust {} fields in {size} bytes",
            members.len(),
            layout.len()
        ));
    }
    Ok(true)
}

/// `shader.source` with each `const NAME: u32 = <v>u;` set to the given value. A constant marked
/// `// @specialise` in the source must be among `consts`: its placeholder value is not meant to
/// run (e.g. `MAXN = 0`, which no array accepts), so leaving it is an error, not a silent default.
pub fn specialise(shader: &Shader, consts: &[(&str, u32)]) -> Result<String, GpuError> {
    for line in shader.source.lines() {
        let Some(decl) = line.strip_suffix("// @specialise") else {
            continue;
        };
        let name = decl
            .trim()
            .strip_prefix("const ")
            .and_then(|d| d.split(':').next())
            .unwrap_or("");
        if !consts.iter().any(|(n, _)| *n == name) {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: format!(
                    "`{name}` must be specialised (GpuContext::kernel_specialised with (\"{name}\", value)); \
                     its placeholder is not meant to run"
                ),
            });
        }
    }
    let mut src = shader.source.to_string();
    for (name, v) in consts {
        let pat = format!("const {name}: u32 = ");
        let Some(at) = src.find(&pat) else {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: format!("no `{pat}...u;` to specialise"),
            });
        };
        let start = at + pat.len();
        let Some(len) = src[start..].find("u;") else {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: format!("`{pat}` is not followed by `<value>u;`"),
            });
        };
        src.replace_range(start..start + len, &v.to_string());
    }
    Ok(src)
}

/// What naga reads from a shader: its bindings and compute entry points.
#[derive(Debug, Clone)]
pub struct Reflection {
    /// `(group, binding, name, access)` of every resource variable.
    pub bindings: Vec<(u32, u32, String, Access)>,
    /// `(name, workgroup_size)` of every compute entry point.
    pub entry_points: Vec<(String, [u32; 3])>,
}

/// Parses and validates `shader` with naga and checks its bindings against the declaration.
pub fn reflect(shader: &Shader) -> Result<Reflection, GpuError> {
    let err = |reason: String| GpuError::Shader {
        shader: shader.stem.to_string(),
        reason,
    };
    let module = naga::front::wgsl::parse_str(shader.source)
        .map_err(|e| err(e.emit_to_string(shader.source)))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .map_err(|e| err(e.emit_to_string(shader.source)))?;
    for (name, layout, size) in UNIFORM_TWINS {
        check_uniform_layout(&module, name, layout, *size).map_err(err)?;
    }
    let mut bindings = Vec::new();
    for (_, g) in module.global_variables.iter() {
        let Some(rb) = &g.binding else { continue };
        let access = match g.space {
            naga::AddressSpace::Uniform => Access::Uniform,
            naga::AddressSpace::Storage { access } => {
                if access.contains(naga::StorageAccess::STORE) {
                    Access::ReadWrite
                } else {
                    Access::Read
                }
            }
            other => return Err(err(format!("unsupported binding space {other:?}"))),
        };
        bindings.push((
            rb.group,
            rb.binding,
            g.name.clone().unwrap_or_default(),
            access,
        ));
    }
    bindings.sort_by_key(|b| (b.0, b.1));
    let entry_points = module
        .entry_points
        .iter()
        .filter(|e| e.stage == naga::ShaderStage::Compute)
        .map(|e| (e.name.clone(), e.workgroup_size))
        .collect();
    let r = Reflection {
        bindings,
        entry_points,
    };
    check_bindings(shader, &r).map_err(err)?;
    Ok(r)
}

/// The shader's bindings must be exactly the declared list, in order, with the same access.
fn check_bindings(shader: &Shader, r: &Reflection) -> Result<(), String> {
    if r.bindings.len() != shader.bindings.len() {
        return Err(format!(
            "declares {} bindings in Rust but the WGSL has {}",
            shader.bindings.len(),
            r.bindings.len()
        ));
    }
    for (i, (decl, (group, binding, name, access))) in
        shader.bindings.iter().zip(&r.bindings).enumerate()
    {
        if *group != 0 || *binding != i as u32 {
            return Err(format!(
                "`{name}` is @group({group}) @binding({binding}); expected @group(0) @binding({i})"
            ));
        }
        if decl.name != name || decl.access != *access {
            return Err(format!(
                "binding {i}: Rust declares `{}` {:?}, WGSL has `{name}` {access:?}",
                decl.name, decl.access
            ));
        }
    }
    Ok(())
}

/// A compute pipeline ready to dispatch.
#[derive(Debug)]
pub struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    /// Invocations per workgroup (`x * y * z` of `@workgroup_size`).
    pub workgroup_size: u32,
    pub label: String,
}

/// Pipelines by `(shader stem, entry point)`, layouts by stem.
#[derive(Default)]
pub(crate) struct KernelCache {
    kernels: Mutex<HashMap<(&'static str, String), Arc<Kernel>>>,
    layouts: Mutex<HashMap<&'static str, wgpu::BindGroupLayout>>,
}

/// The shader runtime checks every pipeline is built with: bounds and integer-division checks
/// on, naga's loop bounding off (see the SAFETY note where modules are created).
pub fn runtime_checks() -> wgpu::ShaderRuntimeChecks {
    let mut c = wgpu::ShaderRuntimeChecks::checked();
    c.force_loop_bounding = false;
    c
}

fn layout_entries(shader: &Shader) -> Vec<wgpu::BindGroupLayoutEntry> {
    shader
        .bindings
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match b.access {
                    Access::Uniform => wgpu::BufferBindingType::Uniform,
                    Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
                    Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect()
}

impl GpuContext {
    /// The cached kernel of `entry` in `shader`, built on first use. Errors (WGSL, bindings, a
    /// pipeline the device rejects) are returned, never a wgpu panic.
    pub fn kernel(&self, shader: &Shader, entry: &str) -> Result<Arc<Kernel>, GpuError> {
        self.kernel_specialised(shader, entry, &[])
    }

    /// As [`GpuContext::kernel`], with module constants `const NAME: u32 = ...u;` replaced by
    /// the given values (e.g. sizing per-thread arrays to the batch's N, which WGSL `override`
    /// constants cannot do outside workgroup memory). Cached per distinct value set.
    pub fn kernel_specialised(
        &self,
        shader: &Shader,
        entry: &str,
        consts: &[(&str, u32)],
    ) -> Result<Arc<Kernel>, GpuError> {
        let mut key_entry = entry.to_string();
        for (name, v) in consts {
            key_entry.push_str(&format!(" {name}={v}"));
        }
        let key = (shader.stem, key_entry);
        if let Some(k) = self.lock_kernels().get(&key) {
            return Ok(k.clone());
        }
        let source = specialise(shader, consts)?;
        let shader = &Shader {
            stem: shader.stem,
            source: &source,
            bindings: shader.bindings,
        };
        let refl = reflect(shader)?;
        let Some((_, wg)) = refl.entry_points.iter().find(|(n, _)| n == entry) else {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: format!("no compute entry point `{entry}`"),
            });
        };
        let workgroup_size = wg[0] * wg[1] * wg[2];
        let label = format!("{}::{entry}", shader.stem);
        let ((pipeline, layout), err) = self.with_error_scope(|| {
            let layout = {
                let mut layouts = self
                    .kernels
                    .layouts
                    .lock()
                    .unwrap_or_else(|p| p.into_inner());
                layouts
                    .entry(shader.stem)
                    .or_insert_with(|| {
                        self.device
                            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                                label: Some(shader.stem),
                                entries: &layout_entries(shader),
                            })
                    })
                    .clone()
            };
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(shader.stem),
                source: wgpu::ShaderSource::Wgsl(shader.source.into()),
            };
            // SAFETY: `runtime_checks` keeps every bounds and integer-division check and drops
            // only the loop bounding that naga would add to each loop (a counter that stops an
            // infinite loop: it kept `poi_links`' loops from unrolling, 11 ms of its 38 ms a
            // slot at 4 096 envs on lavapipe,
            // docs/lab/2026-12-17-bit-packed-masks-in-range-link-maths.md). That is sound when
            // no shader can loop forever: ours have no `loop` or `while`, only `for` loops over
            // a counter up to a bound below 2^31 (buffer indices), which `shaders_validate`
            // checks in the sources.
            let module = unsafe {
                self.device
                    .create_shader_module_trusted(desc, runtime_checks())
            };
            let pl = self
                .device
                .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(shader.stem),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
            let pipeline = self
                .device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&label),
                    layout: Some(&pl),
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                });
            (pipeline, layout)
        });
        if let Some(e) = err {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: format!("pipeline `{entry}`: {e}"),
            });
        }
        let k = Arc::new(Kernel {
            pipeline,
            layout,
            workgroup_size,
            label,
        });
        self.lock_kernels().insert(key, k.clone());
        Ok(k)
    }

    fn lock_kernels(
        &self,
    ) -> std::sync::MutexGuard<'_, HashMap<(&'static str, String), Arc<Kernel>>> {
        // A panic while holding the lock leaves the map consistent (inserts are atomic).
        self.kernels
            .kernels
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }
}

impl Kernel {
    /// A bind group of `buffers`, in declaration order (whole buffers).
    pub fn bind_group(&self, ctx: &GpuContext, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&self.label),
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// A bind group of buffer windows `(buffer, byte offset, bytes)`, in declaration order
    /// (`None` bytes: to the end). Offsets must be multiples of
    /// `min_storage_buffer_offset_alignment`.
    pub fn bind_group_windows(
        &self,
        ctx: &GpuContext,
        windows: &[(&wgpu::Buffer, u64, Option<u64>)],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = windows
            .iter()
            .enumerate()
            .map(|(i, &(b, offset, size))| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b,
                    offset,
                    size: size.and_then(wgpu::BufferSize::new),
                }),
            })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&self.label),
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// The `(x, y)` workgroup grid covering `threads` invocations, folded into 2D past the
    /// per-dimension limit.
    pub fn grid(&self, ctx: &GpuContext, threads: u64) -> Result<(u32, u32), GpuError> {
        let max = ctx.limits.max_compute_workgroups_per_dimension.max(1) as u64;
        let groups = threads.div_ceil(self.workgroup_size as u64).max(1);
        let x = groups.min(max);
        let y = groups.div_ceil(x);
        if y > max {
            return Err(GpuError::Limit {
                what: format!("{} with {threads} invocations", self.label),
                limit: "max_compute_workgroups_per_dimension",
                max,
                fits: format!(
                    "at most {} invocations per dispatch",
                    max * max * self.workgroup_size as u64
                ),
            });
        }
        Ok((x as u32, y as u32))
    }

    /// Records a dispatch of `threads` invocations (rounded up to whole workgroups; the shader
    /// masks the tail).
    pub fn dispatch(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        bind_group: &wgpu::BindGroup,
        threads: u64,
    ) -> Result<(), GpuError> {
        let (x, y) = self.grid(ctx, threads)?;
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.dispatch_workgroups(x, y, 1);
        Ok(())
    }
}

/// Entry points of one shader bound to one uniform buffer (written whole, queued before the
/// next submission) and the same storage buffers, in one bind group: the wrappers of the
/// TRPO shaders (`trpo_cg`, `trpo_adv`) each hold one per uniform they need.
pub struct BoundEntries {
    stem: &'static str,
    names: Vec<&'static str>,
    params: wgpu::Buffer,
    kernels: Vec<Arc<Kernel>>,
    bind: wgpu::BindGroup,
}

impl BoundEntries {
    /// `names`' kernels of `shader` (each checked to fold `threads` invocations into its
    /// grid), a uniform of `uniform_bytes` at binding 0 and `storage` from binding 1 on.
    pub fn new(
        ctx: &GpuContext,
        shader: &'static Shader<'static>,
        names: &[&'static str],
        (uniform_bytes, storage): (u64, &[&wgpu::Buffer]),
        threads: u64,
    ) -> Result<Self, GpuError> {
        let params = super::buffers::uniform(ctx, shader.stem, uniform_bytes);
        let mut kernels = Vec::with_capacity(names.len());
        for e in names {
            let k = ctx.kernel(shader, e)?;
            k.grid(ctx, threads)?;
            kernels.push(k);
        }
        let Some(first) = kernels.first() else {
            return Err(GpuError::Shader {
                shader: shader.stem.to_string(),
                reason: "no entry points".into(),
            });
        };
        let mut all = vec![&params];
        all.extend_from_slice(storage);
        let bind = first.bind_group(ctx, &all);
        Ok(Self {
            stem: shader.stem,
            names: names.to_vec(),
            params,
            kernels,
            bind,
        })
    }

    /// Writes the uniform `p` (queued before the next submission).
    pub fn write<T: bytemuck::Pod>(&self, ctx: &GpuContext, p: &T, t: &mut super::Transfers) {
        super::buffers::upload(ctx, &self.params, 0, std::slice::from_ref(p), t);
    }

    /// The position of `entry` among the names given to [`BoundEntries::new`].
    pub fn position(&self, entry: &str) -> Result<usize, GpuError> {
        self.names
            .iter()
            .position(|e| *e == entry)
            .ok_or_else(|| GpuError::Shader {
                shader: self.stem.to_string(),
                reason: format!("no entry point `{entry}`"),
            })
    }

    /// Records a dispatch of `threads` invocations of entry point number `i` into `pass`.
    pub fn dispatch(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        i: usize,
        threads: u64,
    ) -> Result<(), GpuError> {
        let Some(k) = self.kernels.get(i) else {
            return Err(GpuError::Shader {
                shader: self.stem.to_string(),
                reason: format!("no entry point number {i}"),
            });
        };
        k.dispatch(ctx, pass, &self.bind, threads)
    }
}
