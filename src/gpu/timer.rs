//! Device time of recorded dispatch lists for `bench`: GPU timestamps written at the start and
//! end of one compute pass where the device has TIMESTAMP_QUERY (requested whenever the adapter
//! offers it), else wall time between two device waits.

use super::kernels::{Dispatch, Kernels};
use super::ops::run_repeated;
use super::Gpu;
use anyhow::Result;
use std::time::Instant;

pub struct Timer {
    queries: Option<(wgpu::QuerySet, wgpu::Buffer)>,
}

impl Timer {
    pub fn new(gpu: &Gpu) -> Timer {
        let queries = gpu.device.features().contains(wgpu::Features::TIMESTAMP_QUERY).then(|| {
            let set = gpu.device.create_query_set(&wgpu::QuerySetDescriptor { label: Some("bench timestamps"), ty: wgpu::QueryType::Timestamp, count: 2 });
            let resolved = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: wgpu::QUERY_RESOLVE_BUFFER_ALIGNMENT,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            (set, resolved)
        });
        Timer { queries }
    }

    /// How `seconds` measures, for reports.
    pub fn method(&self) -> &'static str {
        match self.queries {
            Some(_) => "GPU timestamp queries around one compute pass",
            None => "wall time between device waits (no TIMESTAMP_QUERY)",
        }
    }

    /// Seconds the lists take, recorded `times` over into one compute pass.
    pub fn seconds(&self, gpu: &Gpu, k: &Kernels, lists: &[&[Dispatch]], times: usize) -> Result<f64> {
        gpu.wait()?;
        let Some((set, resolved)) = &self.queries else {
            let t0 = Instant::now();
            run_repeated(gpu, k, lists, times);
            gpu.wait()?;
            return Ok(t0.elapsed().as_secs_f64());
        };
        gpu.submit(|enc| {
            let writes = wgpu::ComputePassTimestampWrites { query_set: set, beginning_of_pass_write_index: Some(0), end_of_pass_write_index: Some(1) };
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("timed"), timestamp_writes: Some(writes) });
            for _ in 0..times {
                for list in lists {
                    list.iter().for_each(|d| d.record(k, &mut pass));
                }
            }
            drop(pass);
            enc.resolve_query_set(set, 0..2, resolved, 0);
        });
        let ticks: Vec<u64> = gpu.read(resolved, 2)?;
        let period_ns = gpu.queue.get_timestamp_period() as f64;
        Ok(ticks[1].saturating_sub(ticks[0]) as f64 * period_ns * 1e-9)
    }
}
