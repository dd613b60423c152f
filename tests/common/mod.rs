//! Scenes and helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// A channel past a fixed penalized cylinder, with outlet backflow and BDF2.
pub const OBSTACLE: &str = include_str!("../scenes/obstacle-channel.toml");

/// Two heavy disks stacked just above the floor of a box: contacts are active within a few steps.
pub const CONTACTS: &str = include_str!("../scenes/resting-pair.toml");

/// Twenty heavy disks settling in a channel with a slow inflow (h ≈ R; none reaches the floor in
/// its 50 steps: a gap under one element ties a disk to the no-slip wall).
pub const SETTLING_20: &str = include_str!("../scenes/settling-20.toml");

pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pipeflow-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Whether the tests run on CI, where GPU tests must not skip: CI set to anything but empty,
/// `false` or `0` (CI services set `true`; some set `1`).
pub fn on_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !matches!(v.trim().to_ascii_lowercase().as_str(), "" | "false" | "0"))
}

/// The GPU adapter, or None off CI with a loud message; on CI a missing adapter fails.
/// The adapter must be Vulkan: without the Vulkan driver wgpu would fall back to GL.
pub fn gpu_or_skip() -> Option<pipeflow::gpu::Gpu> {
    match pipeflow::gpu::Gpu::open(pipeflow::gpu::AdapterChoice::Any) {
        Ok(g) => {
            assert_eq!(g.adapter.backend, "Vulkan", "wgpu picked {} ({}): the Vulkan driver is missing", g.adapter.name, g.adapter.backend);
            Some(g)
        }
        Err(e) => {
            if on_ci() {
                panic!("on CI (CI={:?}) but no GPU adapter: {e:#}", std::env::var("CI").unwrap_or_default());
            }
            eprintln!("\n!!!!! SKIPPING GPU TEST: no adapter ({e:#}); install mesa-vulkan-drivers for lavapipe !!!!!\n");
            None
        }
    }
}

/// The GPU adapter and its kernels where they include `entry`, an f64 kernel (SHADER_F64):
/// CI's software adapter has it, so there its absence fails; elsewhere the test skips, loudly.
pub fn f64_gpu_or_skip(entry: &str) -> Option<(pipeflow::gpu::Gpu, pipeflow::gpu::Kernels)> {
    let gpu = gpu_or_skip()?;
    let k = pipeflow::gpu::Kernels::new(&gpu).unwrap();
    if !k.has(entry) {
        assert!(!on_ci(), "CI's software adapter has SHADER_F64: `{entry}` must compile there");
        eprintln!("\n!!!!! SKIPPED: `{}` has no SHADER_F64, so `{entry}` runs on the host !!!!!\n", gpu.adapter.name);
        return None;
    }
    Some((gpu, k))
}

/// Two disks in an x-periodic channel, one across the ends.
pub const PERIODIC_2: &str = include_str!("../scenes/periodic-2.toml");

/// The larger of two differences, and NaN from the first NaN on (`f32::max` drops NaN: a NaN
/// from the device would pass a bound). `pipeflow::compare::nan_max` is the f64 one.
pub fn nan_max32(m: f32, v: f32) -> f32 {
    if m.is_nan() || v.is_nan() {
        f32::NAN
    } else {
        m.max(v)
    }
}
