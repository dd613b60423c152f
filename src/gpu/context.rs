//! The wgpu device: adapter choice (honouring WGPU_BACKEND and WGPU_ADAPTER_NAME), the adapter's
//! own limits, bounded waits, read-back, and errors that say what to do instead.

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Longest wait on the device before the run stops with an error.
pub const DEVICE_TIMEOUT: Duration = Duration::from_secs(60);

/// Which adapters qualify.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// A hardware GPU only (`--backend auto`): never the software adapter silently.
    Hardware,
    /// A hardware GPU if present, else a software adapter (`--backend gpu`, the tests).
    Any,
}

#[derive(Clone, Debug, Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub hardware: bool,
    pub shader_f64: bool,
    pub timestamp_query: bool,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroup_size_x: u32,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_storage_buffers_per_shader_stage: u32,
}

fn summarize(a: &wgpu::Adapter) -> AdapterSummary {
    let info = a.get_info();
    let limits = a.limits();
    let features = a.features();
    AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        hardware: is_hardware(&info),
        shader_f64: features.contains(wgpu::Features::SHADER_F64),
        timestamp_query: features.contains(wgpu::Features::TIMESTAMP_QUERY),
        max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
        max_buffer_size: limits.max_buffer_size,
        max_compute_workgroup_size_x: limits.max_compute_workgroup_size_x,
        max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
        max_storage_buffers_per_shader_stage: limits.max_storage_buffers_per_shader_stage,
    }
}

fn is_hardware(info: &wgpu::AdapterInfo) -> bool {
    matches!(info.device_type, wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu | wgpu::DeviceType::VirtualGpu)
}

fn instance() -> wgpu::Instance {
    // wgpu checks every indirect dispatch's counts with a dispatch of its own; the only ones
    // here are the PCG gate's (pcg.rs), which are Kernels::groups' counts or zeros, so that
    // check would double each gated dispatch for nothing. `with_env` then applies WGPU_BACKEND
    // and the debug flags (WGPU_VALIDATION_INDIRECT_CALL=1 turns the check back on).
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.flags.remove(wgpu::InstanceFlags::VALIDATION_INDIRECT_CALL);
    wgpu::Instance::new(desc.with_env())
}

/// Runs a driver call that takes no timeout of its own (instance and device creation, error
/// scopes) on a thread of its own and waits for it at most DEVICE_TIMEOUT: a hung driver becomes
/// an error.
pub(super) fn bounded<T: Send + 'static>(what: &str, call: impl FnOnce() -> T + Send + 'static) -> Result<T> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(call());
    });
    rx.recv_timeout(DEVICE_TIMEOUT).map_err(|e| match e {
        std::sync::mpsc::RecvTimeoutError::Timeout => anyhow!("{what} did not return in {} s (a hung GPU driver?); use --backend cpu", DEVICE_TIMEOUT.as_secs()),
        std::sync::mpsc::RecvTimeoutError::Disconnected => anyhow!("{what} panicked in the GPU driver; use --backend cpu"),
    })
}

fn enumerate_adapters() -> Result<Vec<wgpu::Adapter>> {
    bounded("listing the GPU adapters", || pollster::block_on(instance().enumerate_adapters(wgpu::Backends::all())))
}

/// Every adapter this build can see, in the order wgpu reports them.
pub fn list_adapters() -> Result<Vec<AdapterSummary>> {
    Ok(enumerate_adapters()?.iter().map(summarize).collect())
}

/// An open device and what the kernels need to know about it.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: AdapterSummary,
    pub limits: wgpu::Limits,
    /// Errors the device raised outside an error scope, and a lost device's reason.
    failures: Arc<Mutex<Vec<String>>>,
    /// The most buffer memory allocated at once so far (bytes; wgpu's counters).
    peak_buffer_bytes: std::sync::atomic::AtomicU64,
    /// Read-backs so far: each one waits for the queue to drain.
    read_backs: std::sync::atomic::AtomicU64,
    /// Bytes of the storage and read-back buffers made so far (what a step allocates).
    made_buffer_bytes: std::sync::atomic::AtomicU64,
    /// The device step's buffers, handed out again to the next (pool.rs).
    pub(super) step_pool: Mutex<super::pool::StepPool>,
}

impl Gpu {
    pub fn open(choice: AdapterChoice) -> Result<Gpu> {
        let adapters = enumerate_adapters()?;
        let wanted_name = std::env::var("WGPU_ADAPTER_NAME").ok().map(|s| s.to_lowercase());
        let found: Vec<AdapterSummary> = adapters.iter().map(summarize).collect();
        let mut candidates: Vec<&wgpu::Adapter> = adapters
            .iter()
            .filter(|a| wanted_name.as_ref().is_none_or(|n| a.get_info().name.to_lowercase().contains(n)))
            .filter(|a| choice == AdapterChoice::Any || is_hardware(&a.get_info()))
            .collect();
        // Hardware first, then the order wgpu gave.
        candidates.sort_by_key(|a| !is_hardware(&a.get_info()));
        let Some(adapter) = candidates.first() else {
            let list = if found.is_empty() { "none".to_string() } else { found.iter().map(|a| format!("`{}` ({}, {})", a.name, a.backend, a.device_type)).collect::<Vec<_>>().join(", ") };
            let wanted = match (&wanted_name, choice) {
                (Some(n), AdapterChoice::Hardware) => format!("a hardware GPU whose name contains `{n}` (WGPU_ADAPTER_NAME)"),
                (Some(n), AdapterChoice::Any) => format!("an adapter whose name contains `{n}` (WGPU_ADAPTER_NAME)"),
                (None, AdapterChoice::Hardware) => "a hardware GPU".to_string(),
                (None, AdapterChoice::Any) => "a GPU or the software Vulkan adapter (Debian: mesa-vulkan-drivers)".to_string(),
            };
            bail!("no adapter fits: wanted {wanted}; found {list}. Use --backend cpu, or unset WGPU_BACKEND/WGPU_ADAPTER_NAME");
        };
        let summary = summarize(adapter);
        if !adapter.get_downlevel_capabilities().flags.contains(wgpu::DownlevelFlags::INDIRECT_EXECUTION) {
            bail!(
                "`{}` ({}) cannot dispatch from counts the device wrote (INDIRECT_EXECUTION), which the device PCG's stop needs; use another adapter (WGPU_BACKEND=vulkan) or --backend cpu",
                summary.name,
                summary.backend
            );
        }
        let limits = adapter.limits();
        let desc = wgpu::DeviceDescriptor {
            label: Some("pipeflow"),
            // Only where the adapter has them: f64 (else the refinement runs on the host) and
            // timestamps (else `bench` times by wall clock).
            required_features: adapter.features() & (wgpu::Features::SHADER_F64 | wgpu::Features::TIMESTAMP_QUERY),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let opening = (*adapter).clone();
        let (device, queue) = bounded("opening the GPU device", move || pollster::block_on(opening.request_device(&desc)))?.with_context(|| format!("cannot open a device on `{}`", summary.name))?;
        let failures = Arc::new(Mutex::new(Vec::new()));
        let f = failures.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| f.lock().unwrap().push(e.to_string())));
        let f = failures.clone();
        device.set_device_lost_callback(move |reason, msg| f.lock().unwrap().push(format!("device lost ({reason:?}): {msg}")));
        Ok(Gpu {
            device,
            queue,
            adapter: summary,
            limits,
            failures,
            peak_buffer_bytes: Default::default(),
            read_backs: Default::default(),
            made_buffer_bytes: Default::default(),
            step_pool: Default::default(),
        })
    }

    /// Whether the device runs f64 in WGSL (SHADER_F64, requested whenever the adapter has it).
    pub fn has_f64(&self) -> bool {
        self.device.features().contains(wgpu::Features::SHADER_F64)
    }

    /// Waits for submitted work, at most DEVICE_TIMEOUT, and surfaces device errors.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::Wait { submission_index: None, timeout: Some(DEVICE_TIMEOUT) })
            .map_err(|e| anyhow!("GPU `{}`: waiting for the device failed after at most {} s ({e}); try a smaller mesh or --backend cpu", self.adapter.name, DEVICE_TIMEOUT.as_secs()))?;
        self.check()
    }

    /// The first error the device reported, if any.
    pub fn check(&self) -> Result<()> {
        if let Some(e) = self.failures.lock().unwrap().first() {
            bail!("GPU `{}`: {e}; try a smaller mesh or --backend cpu", self.adapter.name);
        }
        Ok(())
    }

    /// Device memory allocated to buffers now (bytes), as wgpu's backend counts its allocations.
    pub fn buffer_bytes(&self) -> u64 {
        self.device.get_internal_counters().hal.buffer_memory.read().max(0) as u64
    }

    /// Notes an allocation of `bytes` and the memory after it: the peak is always at one.
    pub(super) fn note_allocation(&self, bytes: u64) {
        self.made_buffer_bytes.fetch_add(bytes, std::sync::atomic::Ordering::Relaxed);
        self.peak_buffer_bytes.fetch_max(self.buffer_bytes(), std::sync::atomic::Ordering::Relaxed);
    }

    /// Bytes of the storage and read-back buffers made since the device was opened.
    pub fn made_buffer_bytes(&self) -> u64 {
        self.made_buffer_bytes.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The most device memory allocated to buffers at once since the device was opened.
    pub fn peak_buffer_bytes(&self) -> u64 {
        self.peak_buffer_bytes.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Read-backs since the device was opened.
    pub fn read_backs(&self) -> u64 {
        self.read_backs.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub(super) fn count_read_back(&self) {
        self.read_backs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// The largest buffer one storage binding may hold on this adapter.
    pub fn max_binding_bytes(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// Refuses a buffer beyond the adapter's limits before wgpu would fail on it.
    pub fn check_size(&self, what: &str, bytes: u64) -> Result<()> {
        let max = self.max_binding_bytes();
        if bytes > max {
            bail!("GPU `{}`: {what} needs {bytes} bytes, above the adapter's storage-buffer limit of {max} bytes; use a smaller mesh or --backend cpu", self.adapter.name);
        }
        Ok(())
    }
}
