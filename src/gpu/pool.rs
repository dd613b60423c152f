//! The buffers of one device step, handed out again to the next. A particle step rebuilds its
//! device step (the cover and the operators move with the particles), but most of its buffers
//! keep their sizes: the vectors, the refinement's, the assembly's. Each step made about 240
//! bytes per unknown of new buffers (0.57 MB on the 20-disk test scene, an estimated 3 GB at
//! pipe-10k); from the pool they are cleared or rewritten instead of allocated.
//!
//! While a step is built (`begin_step_buffers` .. `end_step_buffers`) every storage buffer
//! `zeros` and `upload` make is recorded; the next build may hand each out again, cleared (for
//! `zeros`) or overwritten (for `upload`), and releases those it did not. The builder
//! guarantees that the step before is dropped, or never runs again, when the next build begins,
//! and makes whatever outlives a step inside `outside_step`.

use std::collections::HashMap;

#[derive(Default)]
pub struct StepPool {
    /// The buffers of the build before, by size, not yet handed out again.
    free: HashMap<u64, Vec<wgpu::Buffer>>,
    /// The buffers of the build under way.
    handed: Vec<wgpu::Buffer>,
    building: bool,
    /// Nested `outside_step` calls under way.
    paused: u32,
}

impl StepPool {
    fn recording(&self) -> bool {
        self.building && self.paused == 0
    }

    /// A free buffer of exactly `size` bytes, now the build's (None: make one).
    pub(super) fn take(&mut self, size: u64) -> Option<wgpu::Buffer> {
        if !self.recording() {
            return None;
        }
        let buffer = self.free.get_mut(&size)?.pop()?;
        self.handed.push(buffer.clone());
        Some(buffer)
    }

    /// Records a buffer just made as the build's.
    pub(super) fn keep(&mut self, buffer: &wgpu::Buffer) {
        if self.recording() {
            self.handed.push(buffer.clone());
        }
    }

    pub(super) fn begin(&mut self) {
        self.free.clear();
        for buffer in std::mem::take(&mut self.handed) {
            self.free.entry(buffer.size()).or_default().push(buffer);
        }
        self.building = true;
    }

    pub(super) fn end(&mut self) {
        self.free.clear();
        self.building = false;
    }

    pub(super) fn pause(&mut self, on: bool) {
        match on {
            true => self.paused += 1,
            false => self.paused -= 1,
        }
    }
}
