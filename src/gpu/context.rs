//! The wgpu device, made once and passed by reference (`&GpuContext`) to every kernel and to
//! [`crate::gpu::GpuEnv`], so tests and the CLI bring their own.
//!
//! Adapter choice (DESIGN.md section 5):
//! - [`AdapterPref::AllowSoftware`] (`--backend gpu`): the best hardware adapter, else a software
//!   one (Mesa lavapipe) with a notice on stderr.
//! - [`AdapterPref::HardwareOnly`] (`--backend auto`): a hardware adapter or
//!   [`GpuError::NoHardwareAdapter`], on which the caller falls back to the CPU path.
//!
//! `WGPU_BACKEND` (e.g. `vulkan`) restricts the backends enumerated; `WGPU_ADAPTER_NAME` keeps only
//! adapters whose name contains it (case-insensitive). The device is requested with the adapter's
//! own limits, so large batches can use everything the hardware offers; sizes are checked against
//! them up front ([`GpuContext::check_binding`]) instead of failing wgpu validation later.

use super::kernel::KernelCache;
use super::GpuError;
use std::sync::Arc;

/// Which adapters a backend choice accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterPref {
    /// Hardware only (`--backend auto`): no adapter is an error the caller turns into the CPU path.
    HardwareOnly,
    /// Hardware first, else software with a notice (`--backend gpu`).
    AllowSoftware,
}

/// One adapter as `acp-gpu info` reports it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AdapterReport {
    pub name: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` (software) or `Other`.
    pub device_type: String,
    pub backend: String,
    pub driver: String,
    /// True for software rasterisers (lavapipe, WARP, SwiftShader).
    pub software: bool,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_storage_buffers_per_shader_stage: u32,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_compute_invocations_per_workgroup: u32,
    pub max_compute_workgroup_storage_size: u32,
    /// Kept by `WGPU_ADAPTER_NAME` (always true when it is unset).
    pub matches_name_filter: bool,
}

/// The device and queue of the chosen adapter, its limits and the kernel cache.
/// Cheap to clone (wgpu handles are reference counted), so long-lived objects keep a clone.
#[derive(Clone)]
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    /// The limits the device was created with (the adapter's own).
    pub limits: wgpu::Limits,
    pub(crate) kernels: Arc<KernelCache>,
    /// Serialises error scopes: wgpu is built without its `std` feature here, so its scope
    /// stack is per device, not per thread, and concurrent scopes would interleave.
    scope_lock: Arc<std::sync::Mutex<()>>,
    /// Errors no scope caught (recorded by the handler instead of wgpu's default panic);
    /// [`GpuContext::wait`] returns the first.
    uncaptured: Arc<std::sync::Mutex<Option<String>>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuContext({})", self.adapter_label())
    }
}

fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
}

/// Higher is better: discrete > integrated > virtual > other > software.
fn rank(info: &wgpu::AdapterInfo) -> u8 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    }
}

fn name_filter() -> Option<String> {
    std::env::var("WGPU_ADAPTER_NAME")
        .ok()
        .map(|s| s.trim().to_lowercase())
        .filter(|s| !s.is_empty())
}

fn new_instance() -> wgpu::Instance {
    // Reads WGPU_BACKEND and the other wgpu instance variables.
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

/// `WGPU_BACKEND`, read here: wgpu's own `Backends::from_env` always returns `None` without its
/// `std` feature, which this build leaves off, so the variable used to be ignored.
fn backend_filter() -> Option<String> {
    std::env::var("WGPU_BACKEND")
        .ok()
        .filter(|s| !s.trim().is_empty())
}

fn enumerate() -> Vec<wgpu::Adapter> {
    let inst = new_instance();
    let backends = backend_filter()
        .map(|s| wgpu::Backends::from_comma_list(&s))
        .unwrap_or(wgpu::Backends::all());
    pollster::block_on(inst.enumerate_adapters(backends))
}

/// Every adapter wgpu finds (after `WGPU_BACKEND`), with the limits that matter here.
pub fn list_adapters() -> Vec<AdapterReport> {
    let filter = name_filter();
    enumerate()
        .iter()
        .map(|a| {
            let info = a.get_info();
            let l = a.limits();
            AdapterReport {
                matches_name_filter: filter
                    .as_ref()
                    .is_none_or(|f| info.name.to_lowercase().contains(f)),
                software: is_software(&info),
                name: info.name.clone(),
                device_type: format!("{:?}", info.device_type),
                backend: format!("{:?}", info.backend),
                driver: format!("{} {}", info.driver, info.driver_info)
                    .trim()
                    .to_string(),
                max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
                max_buffer_size: l.max_buffer_size,
                max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
                max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
                max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
                max_compute_workgroup_storage_size: l.max_compute_workgroup_storage_size,
            }
        })
        .collect()
}

impl GpuContext {
    /// Picks an adapter per `pref` (see the module doc) and opens a device on it.
    pub fn new(pref: AdapterPref) -> Result<Self, GpuError> {
        let filter = name_filter();
        let mut all: Vec<wgpu::Adapter> = enumerate();
        let found: Vec<String> = all
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
            })
            .collect();
        if let Some(f) = &filter {
            all.retain(|a| a.get_info().name.to_lowercase().contains(f));
        }
        // Stable sort: among equal ranks keep wgpu's enumeration order.
        all.sort_by_key(|a| std::cmp::Reverse(rank(&a.get_info())));
        let describe = || {
            let mut s = if found.is_empty() {
                "wgpu found no adapter".to_string()
            } else {
                format!("adapters found: {}", found.join("; "))
            };
            if let Some(f) = &filter {
                s.push_str(&format!(
                    "; WGPU_ADAPTER_NAME={f} keeps only names containing it"
                ));
            }
            if let Some(b) = backend_filter() {
                s.push_str(&format!("; WGPU_BACKEND={b} restricts the backends"));
            }
            s
        };
        let Some(best) = all.into_iter().next() else {
            return Err(GpuError::NoAdapter { reason: describe() });
        };
        let info = best.get_info();
        if is_software(&info) {
            match pref {
                AdapterPref::HardwareOnly => {
                    return Err(GpuError::NoHardwareAdapter { reason: describe() })
                }
                AdapterPref::AllowSoftware => crate::note!(
                    "notice: no hardware GPU adapter; using the software adapter `{}` ({:?}), \
                     which is slow (fine for tests)",
                    info.name,
                    info.backend
                ),
            }
        }
        let limits = best.limits();
        let (device, queue) = pollster::block_on(best.request_device(&wgpu::DeviceDescriptor {
            label: Some("acp-gpu"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device {
            adapter: info.name.clone(),
            reason: e.to_string(),
        })?;
        let uncaptured: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = sink.lock().unwrap_or_else(|p| p.into_inner());
            g.get_or_insert_with(|| e.to_string());
        }));
        Ok(Self {
            device,
            queue,
            info,
            limits,
            kernels: Arc::new(KernelCache::default()),
            scope_lock: Arc::default(),
            uncaptured,
        })
    }

    /// `name (type, backend)`, for logs and bench output.
    pub fn adapter_label(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.device_type, self.info.backend
        )
    }

    /// True on a software adapter (lavapipe).
    pub fn is_software(&self) -> bool {
        is_software(&self.info)
    }

    /// The binding-size limit that applies (the smaller of `max_storage_buffer_binding_size`
    /// and `max_buffer_size`), by name and value.
    pub fn binding_limit(&self) -> (&'static str, u64) {
        let l = &self.limits;
        if l.max_storage_buffer_binding_size <= l.max_buffer_size {
            (
                "max_storage_buffer_binding_size",
                l.max_storage_buffer_binding_size,
            )
        } else {
            ("max_buffer_size", l.max_buffer_size)
        }
    }

    /// Checks that a storage binding of `bytes` fits; `per_unit` bytes per unit of `unit` (e.g.
    /// per env) gives the largest size that fits in the error.
    pub fn check_binding(
        &self,
        what: &str,
        bytes: u64,
        per_unit: u64,
        unit: &str,
    ) -> Result<(), GpuError> {
        let (limit, max) = self.binding_limit();
        if bytes > max {
            return Err(GpuError::Limit {
                what: format!("{what} ({bytes} bytes)"),
                limit,
                max,
                fits: format!("at most {} {unit}", max / per_unit.max(1)),
            });
        }
        Ok(())
    }

    /// Records one compute pass with `record` and submits it alone (one submission; does not
    /// wait).
    pub fn submit_pass(
        &self,
        record: impl FnOnce(&mut wgpu::ComputePass<'_>) -> Result<(), GpuError>,
    ) -> Result<(), GpuError> {
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            record(&mut pass)?;
        }
        self.queue.submit([enc.finish()]);
        Ok(())
    }

    /// Blocks until all submitted work is done; reports the first wgpu error no scope caught.
    pub fn wait(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Wgpu(e.to_string()))?;
        let taken = self
            .uncaptured
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        match taken {
            Some(e) => Err(GpuError::Wgpu(e)),
            None => Ok(()),
        }
    }

    /// Runs `f` inside a validation error scope and returns the error it raised, if any.
    /// Scopes are serialised across threads (see the field doc); use this instead of
    /// `push_error_scope` directly.
    pub fn with_error_scope<T>(&self, f: impl FnOnce() -> T) -> (T, Option<wgpu::Error>) {
        let _g = self.scope_lock.lock().unwrap_or_else(|p| p.into_inner());
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let err = pollster::block_on(scope.pop());
        (out, err)
    }
}
