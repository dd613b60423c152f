//! Device buffers: upload, zeroed storage, uniforms, and the bounded read-back used at output
//! steps and convergence checks (never inside a solver iteration).

use super::context::Gpu;
use anyhow::{anyhow, Result};
use wgpu::util::DeviceExt;

pub const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// f64 values that may outgrow one storage binding (the system matrix on large meshes:
/// pipe-10k's is 3.0 GB where wgpu caps a Vulkan binding at 2 GiB), in two buffers: values [0, split) in
/// `lo`, [split, len) in `hi`. Kernels pick the buffer by index; where the values fit one
/// binding `hi` is a 16-byte stand-in (never the same buffer: both may be written).
#[derive(Clone)]
pub struct SplitValues {
    pub lo: wgpu::Buffer,
    pub hi: wgpu::Buffer,
    pub split: u32,
    pub len: usize,
}

impl SplitValues {
    /// Whether `len` values fit the two buffers at `per_binding` values each.
    pub fn fits(len: usize, per_binding: usize) -> bool {
        len <= per_binding.max(1).saturating_mul(2) && len <= u32::MAX as usize
    }

    /// At most `per_binding` values in each buffer.
    pub fn upload(gpu: &Gpu, label: &str, values: &[f64], per_binding: usize) -> Result<SplitValues> {
        let per_binding = per_binding.max(1);
        if !Self::fits(values.len(), per_binding) {
            anyhow::bail!("GPU `{}`: {label} has {} f64 values, above two storage bindings of {per_binding}; use a smaller mesh or --backend cpu", gpu.adapter.name, values.len());
        }
        let split = values.len().min(per_binding);
        let (lo, hi) = values.split_at(split);
        Ok(SplitValues { lo: gpu.upload(label, lo)?, hi: gpu.upload(label, hi)?, split: split as u32, len: values.len() })
    }

    /// A copy made on the device.
    pub fn duplicate(&self, gpu: &Gpu, label: &str) -> Result<SplitValues> {
        Ok(SplitValues { lo: gpu.duplicate(label, &self.lo)?, hi: gpu.duplicate(label, &self.hi)?, split: self.split, len: self.len })
    }

    /// Overwrites these values with `source`'s (the same split), on the device.
    pub fn copy_from(&self, gpu: &Gpu, source: &SplitValues) {
        assert!(self.split == source.split && self.len == source.len, "copy between values of different splits");
        gpu.copy(&source.lo, &self.lo);
        gpu.copy(&source.hi, &self.hi);
    }

    /// All the values, read back (tests and checks; never inside a solve).
    pub fn read(&self, gpu: &Gpu) -> Result<Vec<f64>> {
        let split = self.split as usize;
        let mut out = gpu.read(&self.lo, split)?;
        out.extend(gpu.read::<f64>(&self.hi, self.len - split)?);
        Ok(out)
    }
}

/// How many f64 values one storage binding of `gpu` holds, or `cap` where it is smaller (tests
/// split small systems with it).
pub fn f64_per_binding(gpu: &Gpu, cap: Option<usize>) -> usize {
    let limit = (gpu.max_binding_bytes() / 8) as usize;
    cap.map_or(limit, |c| c.min(limit))
}

impl Gpu {
    pub fn upload<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        self.check_size(label, bytes.len() as u64)?;
        // Zero-length bindings are invalid: pad to one element.
        let padded;
        let contents = if bytes.is_empty() {
            padded = vec![0u8; 16];
            &padded[..]
        } else {
            bytes
        };
        if contents.len() % 4 == 0 {
            if let Some(buffer) = self.step_pool.lock().unwrap().take(contents.len() as u64) {
                self.queue.write_buffer(&buffer, 0, contents);
                return Ok(buffer);
            }
        }
        let buffer = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage: STORAGE });
        self.note_allocation(buffer.size());
        self.step_pool.lock().unwrap().keep(&buffer);
        Ok(buffer)
    }

    /// A buffer of dispatch counts the device may rewrite and dispatch_workgroups_indirect reads
    /// (STORAGE | INDIRECT; never from the step pool, whose buffers lack INDIRECT).
    pub fn upload_indirect(&self, label: &str, counts: &[u32]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(counts);
        self.check_size(label, bytes.len() as u64)?;
        let buffer = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: bytes, usage: STORAGE | wgpu::BufferUsages::INDIRECT });
        self.note_allocation(buffer.size());
        Ok(buffer)
    }

    /// A new buffer with `source`'s contents, copied on the device.
    pub fn duplicate(&self, label: &str, source: &wgpu::Buffer) -> Result<wgpu::Buffer> {
        let copy = self.zeros(label, source.size())?;
        self.copy(source, &copy);
        Ok(copy)
    }

    /// Starts building a device step: the buffers the last build made may be handed out again
    /// (the caller guarantees that step is dropped, or never runs again).
    pub fn begin_step_buffers(&self) {
        self.step_pool.lock().unwrap().begin();
    }

    /// Ends the build: the last build's buffers not handed out again are released.
    pub fn end_step_buffers(&self) {
        self.step_pool.lock().unwrap().end();
    }

    /// Runs `f`, whose buffers outlive the step being built, outside the pool.
    pub fn outside_step<R>(&self, f: impl FnOnce() -> R) -> R {
        self.step_pool.lock().unwrap().pause(true);
        let r = f();
        self.step_pool.lock().unwrap().pause(false);
        r
    }

    /// Overwrites `target` with `source` (of the same size), on the device, in queue order.
    pub fn copy(&self, source: &wgpu::Buffer, target: &wgpu::Buffer) {
        assert_eq!(source.size(), target.size(), "a copy between buffers of different sizes");
        self.submit(|enc| enc.copy_buffer_to_buffer(source, 0, target, 0, source.size()));
    }

    pub fn zeros(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
        self.check_size(label, bytes)?;
        if let Some(buffer) = self.step_pool.lock().unwrap().take(bytes.max(16)) {
            self.submit(|enc| enc.clear_buffer(&buffer, 0, None));
            return Ok(buffer);
        }
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size: bytes.max(16), usage: STORAGE, mapped_at_creation: false });
        self.note_allocation(buffer.size());
        self.step_pool.lock().unwrap().keep(&buffer);
        Ok(buffer)
    }

    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: bytemuck::bytes_of(value), usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST })
    }

    /// A host-mappable buffer for repeated read-backs of up to `bytes` (convergence scalars).
    pub fn staging(&self, bytes: u64) -> wgpu::Buffer {
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: bytes.max(16),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.note_allocation(buffer.size());
        buffer
    }

    /// Copies `count` elements of `buffer` back to the host, waiting at most DEVICE_TIMEOUT.
    pub fn read<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
        let bytes = (count * std::mem::size_of::<T>()) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        self.read_via(&self.staging(bytes), buffer, count)
    }

    /// The same through a caller's staging buffer (at least as large), so checks repeated every
    /// few iterations allocate nothing.
    pub fn read_via<T: bytemuck::Pod>(&self, staging: &wgpu::Buffer, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
        self.read_range(staging, buffer, 0, count)
    }

    /// `count` values from value `first` on (its byte offset a multiple of 4).
    pub fn read_at<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, first: usize, count: usize) -> Result<Vec<T>> {
        let bytes = (count * std::mem::size_of::<T>()) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        self.read_range(&self.staging(bytes), buffer, (first * std::mem::size_of::<T>()) as u64, count)
    }

    fn read_range<T: bytemuck::Pod>(&self, staging: &wgpu::Buffer, buffer: &wgpu::Buffer, offset: u64, count: usize) -> Result<Vec<T>> {
        let bytes = (count * std::mem::size_of::<T>()) as u64;
        self.count_read_back();
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buffer, offset, staging, 0, bytes);
        self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, ..bytes, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        rx.recv_timeout(super::context::DEVICE_TIMEOUT)
            .map_err(|_| anyhow!("GPU `{}`: a read-back did not finish", self.adapter.name))?
            .map_err(|e| anyhow!("GPU `{}`: read-back failed: {e}", self.adapter.name))?;
        let view = staging.get_mapped_range(..bytes).map_err(|e| anyhow!("GPU `{}`: read-back failed: {e}", self.adapter.name))?;
        let out = bytemuck::cast_slice(&view).to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }

    /// Records `f` into one command buffer and submits it.
    pub fn submit(&self, f: impl FnOnce(&mut wgpu::CommandEncoder)) {
        let mut enc = self.device.create_command_encoder(&Default::default());
        f(&mut enc);
        self.queue.submit([enc.finish()]);
    }
}
