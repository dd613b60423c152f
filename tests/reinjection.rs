//! Re-injection at the inlet of the particles that leave through the outlet: the CPU reference,
//! the device kernel against its twin, and GPU steps against the CPU reference.

mod common;

use common::gpu_or_skip;
use pipeflow::backend::{step, StageTimes, Stages};
use pipeflow::cpu::CpuFluid;
use pipeflow::gpu::bodies::DeviceBodies;
use pipeflow::gpu::bodies_twins as twin;
use pipeflow::gpu::contact::{shape_of, DeviceProjection};
use pipeflow::gpu::contact_twins;
use pipeflow::gpu::fluid::GpuFluid;
use pipeflow::gpu::Kernels;
use pipeflow::particles::contact::Method;
use pipeflow::scene::Scene;
use std::path::Path;

const R: f64 = 0.004;

/// Disks 0, 1 and 3 leave through the outlet; where 1 would come back, disk 2 sits.
const SCENE: &str = r#"
[mesh]
kind = "channel"
length = 0.1
height = 0.05
nx = 20
ny = 10

[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, 0.0]

[inlet]
u_max = 0.3

[[particles]]
center = [0.0955, 0.015]
radius = 0.004
density = 1000.0
velocity = [0.3, 0.0]

[[particles]]
center = [0.0955, 0.033]
radius = 0.004
density = 1000.0
velocity = [0.3, 0.0]

# Heavy, so it is still at the inlet when disk 1 would come back.
[[particles]]
center = [0.0045, 0.033]
radius = 0.004
density = 20000.0

# Leaves a step later and comes back beside disk 0, which has moved on by then.
[[particles]]
center = [0.0895, 0.009]
radius = 0.004
density = 1000.0
velocity = [0.3, 0.0]

[penalty]
epsilon = 1.0e-2

[contact]
outlet = "reinject"

[time]
mode = "transient"
dt = 0.025
steps = 3
"#;

fn problem() -> pipeflow::problem::Problem {
    Scene::from_str(SCENE, Path::new("reinjection.toml")).unwrap().problem
}

fn ids(f: &CpuFluid) -> Vec<usize> {
    f.particles.iter().map(|p| p.id).collect()
}

#[test]
fn the_cpu_reference_reinjects_where_there_is_room_and_removes_otherwise() {
    let mut f = CpuFluid::new(problem()).unwrap();
    // The first step by stages, to know where disk 0 leaves: it comes back at the same height.
    f.begin_step().unwrap();
    f.advect().unwrap();
    f.assemble().unwrap();
    f.solve().unwrap();
    f.rigid().unwrap();
    f.contact().unwrap();
    f.correct().unwrap();
    let y_left = f.particles[0].x[1] + f.problem.dt * f.particles[0].v[1];
    f.move_bodies().unwrap();
    assert_eq!(ids(&f), [0, 2, 3], "disk 1 has no room at the inlet");
    let back = f.particles[0];
    assert!((back.x[0] - 1.05 * R).abs() < 1e-15 && (back.x[1] - y_left).abs() < 1e-15, "disk 0 back at {:?}, left at y = {y_left}", back.x);
    assert_eq!((back.v, back.omega), ([0.0; 2], 0.0));
    assert_eq!(f.removed.iter().map(|r| (r.0, r.1)).collect::<Vec<_>>(), [(0, 1), (1, 1)]);
    step(&mut f, &mut StageTimes::default()).unwrap();
    assert_eq!(f.removed.last().map(|r| (r.0, r.1)), Some((3, 2)), "disk 3 leaves at step 2: {:?}", f.removed);
    assert_eq!(ids(&f), [0, 2, 3], "and comes back: disk 0 has moved on");
}

#[test]
fn reinject_bodies_matches_its_twin() {
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let mut f = CpuFluid::new(problem()).unwrap();
    // Prescribed velocities: 0, 1 and 3 leave in one step, side by side (no contact acts).
    let v = [[0.5, 0.0], [0.5, 0.0], [0.0, 0.0], [0.5, 0.0]];
    for (p, vi) in f.particles.iter_mut().zip(v) {
        p.v = vi;
    }
    let mut b = DeviceBodies::new(&gpu, &k, &f, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6 * R, max_iter: 10_000, check_every: 20 }).unwrap();
    let u = gpu.zeros("u", 8 * f.space.n_velocity_nodes() as u64).unwrap();
    b.bind_fluid(&gpu, &k, &u);
    let report = b.project(&gpu, &k).unwrap();
    assert!(report.converged && report.active == 0, "{report:?}");
    let d = b.read(&gpu).unwrap();
    let n = f.particles.len();
    let grid = contact_twins::Grid {
        cell_of: gpu.read(&b.contact.buffers.cell_of, n).unwrap(),
        cell_start: gpu.read(&b.contact.buffers.cell_start, b.contact.layout.n_cells() + 1).unwrap(),
        sorted: gpu.read(&b.contact.buffers.sorted, n).unwrap(),
    };
    b.advance(&gpu, &k, 1);
    let moved = b.read(&gpu).unwrap();
    let (mut shape, mut theta, mut removed, mut vt, mut omega) = (shape_of(&f.particles), d.theta.clone(), d.removed.clone(), d.v.clone(), d.omega.clone());
    twin::move_bodies(&b.params, &mut shape, &d.v, &d.omega, &mut theta, &mut removed);
    let vmax = gpu.read::<f32>(&b.contact.buffers.scalars, 1).unwrap()[0];
    twin::reinject_bodies(&b.params, &mut shape, &grid, vmax, &mut vt, &mut omega);
    assert_eq!(moved.shape, shape, "positions and radii");
    assert_eq!((moved.v, moved.omega, moved.removed.clone()), (vt, omega, removed), "velocities and removal steps");
    // Disk 0 comes back; 1 finds disk 2 there, 3 finds disk 0 there: both removed.
    assert_eq!(moved.removed, [1, 1, 0, 1]);
    assert_eq!(moved.shape.iter().map(|s| s[2] > 0.0).collect::<Vec<_>>(), [true, false, true, false]);
    assert!((moved.shape[0][0] as f64 - 1.05 * R).abs() < 1e-9, "disk 0 at {:?}", moved.shape[0]);
}

#[test]
fn gpu_steps_reinject_as_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let mut cpu = CpuFluid::new(problem()).unwrap();
    let mut g = GpuFluid::new(problem(), gpu).unwrap();
    let (mut tc, mut tg) = (StageTimes::default(), StageTimes::default());
    let mut worst: f64 = 0.0;
    for n in 1..=3 {
        step(&mut cpu, &mut tc).unwrap();
        step(&mut g, &mut tg).unwrap();
        g.sync_host().unwrap();
        let h = g.host();
        assert_eq!(ids(h), ids(&cpu), "step {n}: the particles present");
        for (a, b) in h.particles.iter().zip(&cpu.particles) {
            worst = pipeflow::compare::nan_max(worst, (a.x[0] - b.x[0]).hypot(a.x[1] - b.x[1]) / R);
        }
        let log = |f: &CpuFluid| f.removed.iter().map(|r| (r.0, r.1)).collect::<Vec<_>>();
        assert_eq!(log(h), log(&cpu), "step {n}: the removal log");
    }
    eprintln!("3 steps with re-injection: positions within {worst:.2e} R of the CPU; removals {:?}", cpu.removed);
    assert_eq!(cpu.removed.len(), 3);
    // Measured on lavapipe: 2.15e-6 R.
    assert!(worst <= 3e-5, "positions differ by {worst:.2e} R");
}
