//! Particle tests on the CPU reference: contact projection against an exact QP solver, a disk
//! settling onto a wall, a disk crossing periodic ends, and a disk's initial motion (bad particle
//! input: scene_errors.rs).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::CpuFluid;
use pipeflow::particles::contact::{constraints, project, Method};
use pipeflow::scene::Scene;
use pipeflow::validate::contact::{dense_configuration, exact_projection, velocities};
use std::path::Path;

/// min ½ Σ m|V − V̂|² s.t. D + Δt G V ≥ 0, by clarabel's interior-point method.
fn clarabel_projection(cs: &[pipeflow::particles::contact::Constraint], masses: &[f64], dt: f64, v_hat: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let n = 2 * masses.len();
    let p = CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), (0..n).map(|k| masses[k / 2]).collect());
    let q: Vec<f64> = (0..n).map(|k| -masses[k / 2] * v_hat[k / 2][k % 2]).collect();
    // Columns of A = −Δt G, one row per constraint.
    let mut cols: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for (r, c) in cs.iter().enumerate() {
        match c.j {
            Some(j) => {
                cols[2 * c.i].push((r, dt * c.n[0]));
                cols[2 * c.i + 1].push((r, dt * c.n[1]));
                cols[2 * j].push((r, -dt * c.n[0]));
                cols[2 * j + 1].push((r, -dt * c.n[1]));
            }
            None => {
                cols[2 * c.i].push((r, -dt * c.n[0]));
                cols[2 * c.i + 1].push((r, -dt * c.n[1]));
            }
        }
    }
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for col in &mut cols {
        col.sort_by_key(|e| e.0);
        for &(r, v) in col.iter() {
            rowval.push(r);
            nzval.push(v);
        }
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(cs.len(), n, colptr, rowval, nzval);
    let b: Vec<f64> = cs.iter().map(|c| c.gap).collect();
    let settings = DefaultSettingsBuilder::default().verbose(false).tol_gap_abs(1e-13).tol_gap_rel(1e-13).tol_feas(1e-13).max_iter(200).build().unwrap();
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &[NonnegativeConeT(cs.len())], settings).unwrap();
    solver.solve();
    assert!(matches!(solver.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved), "{:?}", solver.solution.status);
    (0..masses.len()).map(|i| [solver.solution.x[2 * i], solver.solution.x[2 * i + 1]]).collect()
}

#[test]
fn projection_equals_the_exact_qp_solution() {
    let dt = 0.1;
    let (ps, v_hat) = dense_configuration(20, 15, 5);
    let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let cs = constraints(&ps, &[], &[], 2.0 * dt * 1.5 + 0.1 * r_min);
    let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
    let reference = clarabel_projection(&cs, &masses, dt, &v_hat);
    let norm = reference.iter().map(|v| v[0] * v[0] + v[1] * v[1]).sum::<f64>().sqrt();
    let diff = |v: &[[f64; 2]]| v.iter().zip(&reference).map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sum::<f64>().sqrt() / norm;
    let mut iterations = Vec::new();
    for method in [Method::Uzawa, Method::Nesterov] {
        let mut v = v_hat.clone();
        let mut lambda = vec![0.0; cs.len()];
        let r = project(&cs, &masses, dt, &mut v, &mut lambda, 1e-10 * r_min, 1_000_000, method);
        assert!(r.converged && r.active > 50, "{method:?}: {r:?}");
        assert!(diff(&v) < 1e-6, "{method:?}: relative difference {}", diff(&v));
        assert!(r.max_violation <= 1e-9 * r_min);
        iterations.push(r.iterations);
        if method == Method::Nesterov {
            let (lambda_exact, _) = exact_projection(&cs, &masses, dt, &v_hat, &lambda).unwrap();
            let v_exact = velocities(&cs, &masses, dt, &v_hat, &lambda_exact);
            assert!(diff(&v_exact) < 1e-8, "active-set solution off by {}", diff(&v_exact));
        }
    }
    assert!(iterations[1] < iterations[0], "Nesterov {} vs Uzawa {} iterations", iterations[1], iterations[0]);
}

const SETTLING: &str = r#"
[mesh]
kind = "box"
length = 0.06
height = 0.06
nx = 24
ny = 24
[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, -9.81]
[[particles]]
center = [0.03, 0.03]
radius = 0.006
density = 2000.0
[time]
mode = "transient"
dt = 0.005
steps = 60
"#;

#[test]
fn a_heavy_disk_settles_onto_the_wall_without_overlap() {
    let scene = Scene::from_str(SETTLING, Path::new("settling.toml")).unwrap();
    let mut f = CpuFluid::new(scene.problem).unwrap();
    let mut times = StageTimes::default();
    let r = f.particles[0].radius;
    let mut lowest_gap = f64::INFINITY;
    let mut fell = false;
    for _ in 0..60 {
        step(&mut f, &mut times).unwrap();
        let p = f.particles[0];
        lowest_gap = lowest_gap.min(p.x[1] - r);
        fell |= p.v[1] < -0.01;
        assert!(p.x[0] > 0.029 && p.x[0] < 0.031, "a symmetric fall stays on the axis: x = {}", p.x[0]);
    }
    assert!(fell, "the disk never fell");
    assert!(lowest_gap >= -1e-6 * r, "overlap with the wall: gap {lowest_gap}");
    assert!(f.particles[0].x[1] < 0.015, "the disk did not reach the bottom: y = {}", f.particles[0].x[1]);
    assert!(f.last_reassembled_fraction > 0.0 && f.last_reassembled_fraction < 0.2);
}

/// A disk carried across the ends of a periodic channel moves like the same disk half a period
/// away (the mesh repeats every two cells, so both runs see the same discretization; they differ
/// by round-off amplified by the penalty's conditioning, about 1e-7 relative).
#[test]
fn a_disk_crosses_the_periodic_ends_as_if_they_were_not_there() {
    let text = r#"
[mesh]
kind = "periodic"
length = 0.2
height = 0.1
nx = 40
ny = 20
[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, 0.0]
pressure_gradient = 0.04
[[particles]]
center = [0.085, 0.05]
radius = 0.01
density = 1000.0
[time]
mode = "transient"
dt = 0.02
steps = 20
"#;
    let run = |x0: f64| {
        let mut p = Scene::from_str(text, Path::new("periodic.toml")).unwrap().problem;
        p.particles[0].x[0] = x0;
        let mut f = CpuFluid::new(p).unwrap();
        f.set_velocity(|x| [0.04 / (2.0 * 1e-3) * x[1] * (0.1 - x[1]), 0.0]);
        let mut times = StageTimes::default();
        let mut track = Vec::new();
        for _ in 0..20 {
            step(&mut f, &mut times).unwrap();
            track.push(f.particles[0]);
        }
        track
    };
    let (inside, across) = (run(0.085), run(0.185));
    assert!(across.last().unwrap().x[0] < 0.1, "the disk did not wrap: x = {}", across.last().unwrap().x[0]);
    let u = inside.iter().map(|p| p.v[0]).fold(0.0, f64::max);
    assert!(u > 0.03, "the disk is carried by the flow: V = {u}");
    for (a, b) in inside.iter().zip(&across) {
        let dx = (b.x[0] - a.x[0] - 0.1).rem_euclid(0.2);
        assert!(dx.min(0.2 - dx) < 1e-6, "positions differ: {:?} vs {:?}", a.x, b.x);
        // The streamwise motion must agree; lateral motion and rotation only grow from round-off
        // (the centreline is an unstable equilibrium at finite Reynolds number), so both runs
        // are held to staying on it.
        assert!((a.v[0] - b.v[0]).abs() < 1e-4 * u, "velocities differ: {a:?} vs {b:?}");
        assert!((a.x[1] - 0.05).abs().max((b.x[1] - 0.05).abs()) < 1e-5, "left the centreline: {a:?} vs {b:?}");
    }
}

#[test]
fn a_particles_initial_velocity_is_the_fluids_motion_inside_it() {
    let text = r#"
[mesh]
kind = "box"
length = 0.1
height = 0.1
nx = 20
ny = 20
[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, 0.0]
[[particles]]
center = [0.05, 0.05]
radius = 0.0155
density = 2000.0
velocity = [0.1, 0.0]
omega = 2.0
[time]
mode = "transient"
dt = 0.01
steps = 1
"#;
    let mut f = CpuFluid::new(Scene::from_str(text, Path::new("initial-velocity.toml")).unwrap().problem).unwrap();
    let nn = f.space.n_velocity_nodes();
    let p = f.particles[0];
    let inside: Vec<usize> = (0..nn).filter(|&a| (f.space.nodes[a][0] - 0.05).hypot(f.space.nodes[a][1] - 0.05) < p.radius).collect();
    assert!(inside.len() > 20, "{} nodes inside", inside.len());
    for &a in &inside {
        let want = p.rigid_velocity(f.space.nodes[a]);
        assert!((f.x[a] - want[0]).abs() < 1e-15 && (f.x[nn + a] - want[1]).abs() < 1e-15, "node {a}");
    }
    step(&mut f, &mut StageTimes::default()).unwrap();
    // A heavy disk in still water keeps most of its motion over one step.
    let q = f.particles[0];
    assert!(q.v[0] > 0.05 && q.omega > 0.5, "V = {:?}, ω = {}", q.v, q.omega);
}
