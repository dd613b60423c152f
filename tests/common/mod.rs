//! Scenes and helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// A channel past a fixed penalized cylinder, with outlet backflow and BDF2.
pub const OBSTACLE: &str = r#"
[mesh]
kind = "channel"
length = 0.6
height = 0.2
nx = 24
ny = 8

[fluid]
density = 1.0
viscosity = 1.0e-3

[inlet]
u_max = 1.5
ramp_time = 0.05

[[obstacles]]
center = [0.2, 0.1]
radius = 0.05

[forces]
reference_velocity = 1.0
reference_length = 0.1

[time]
mode = "transient"
dt = 0.01
steps = 12

[output]
kinds = ["vtu", "forces"]
interval = 4
"#;

/// Two heavy disks stacked just above the floor of a box: contacts are active within a few steps.
pub const CONTACTS: &str = r#"
[mesh]
kind = "box"
length = 0.1
height = 0.1
nx = 20
ny = 20

[fluid]
density = 1000.0
viscosity = 1.0e-3

[[particles]]
center = [0.05, 0.01502]
radius = 0.015
density = 2500.0

[[particles]]
center = [0.0505, 0.045025]
radius = 0.015
density = 2500.0

[contact]
tolerance = 1.0e-8

[time]
mode = "transient"
dt = 0.005
steps = 12

[output]
kinds = ["vtu", "particles"]
interval = 3
"#;

/// Twenty heavy disks settling in a channel with a slow inflow (h ≈ R; none reaches the floor in
/// its 50 steps: a gap under one element ties a disk to the no-slip wall).
pub const SETTLING_20: &str = r#"
[mesh]
kind = "channel"
length = 0.3
height = 0.12
nx = 25
ny = 10

[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, -9.81]

[inlet]
u_max = 0.01

[[particle_sets]]
count = 20
radius = 0.011
density = 2500.0
region = [0.02, 0.0, 0.28, 0.12]
seed = 5
min_gap = 0.002

[penalty]
epsilon = 1.0e-2

[contact]
tolerance = 1.0e-6

[time]
mode = "transient"
dt = 0.005
steps = 50

[output]
kinds = []
interval = 50
"#;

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
pub const PERIODIC_2: &str = r#"
[mesh]
kind = "periodic"
length = 0.1
height = 0.05
nx = 20
ny = 10

[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, -9.81]
pressure_gradient = 0.08

# Across the ends from the start, and carried over them by the flow. (R is not a multiple of h:
# a circle through mesh vertices would make the cover flip with the f32 rounding of the
# positions, the mean cut form's discontinuity, README.)
[[particles]]
center = [0.0985, 0.025]
radius = 0.0045
density = 1200.0

[[particles]]
center = [0.05, 0.03]
radius = 0.0045
density = 1200.0

[penalty]
epsilon = 1.0e-2

[time]
mode = "transient"
dt = 0.02
steps = 4
"#;

/// The larger of two differences, and NaN from the first NaN on (`f32::max` drops NaN: a NaN
/// from the device would pass a bound). `pipeflow::compare::nan_max` is the f64 one.
pub fn nan_max32(m: f32, v: f32) -> f32 {
    if m.is_nan() || v.is_nan() {
        f32::NAN
    } else {
        m.max(v)
    }
}
