//! Deterministic work sharing across the host's threads: contiguous runs of items, each
//! item computed as on one thread, so the results do not depend on the thread count.

/// Runs `work(index, item)` on every item, the items shared out in runs across the threads.
pub fn for_each_shared<T: Send>(items: &mut [T], work: impl Fn(usize, &mut T) + Sync) {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(items.len()).max(1);
    // At least one per thread: a scene with nothing penalized has no blocks.
    let per_thread = items.len().div_ceil(threads).max(1);
    std::thread::scope(|s| {
        for (t, run) in items.chunks_mut(per_thread).enumerate() {
            let work = &work;
            s.spawn(move || run.iter_mut().enumerate().for_each(|(k, item)| work(t * per_thread + k, item)));
        }
    });
}
