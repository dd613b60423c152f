//! The GPU fluid step against the CPU reference on the software adapter: a channel past a
//! penalized cylinder, BDF1 then BDF2 steps, u and p compared after every step.

mod common;

use common::OBSTACLE;
use pipeflow::compare::compare;
use pipeflow::gpu::{AdapterChoice, Gpu};
use pipeflow::scene::Scene;
use std::path::Path;

fn device() -> Option<Gpu> {
    match Gpu::open(AdapterChoice::Any) {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true but no GPU adapter: {e:#}");
            }
            eprintln!("\n!!!!! SKIPPING GPU TEST: no adapter ({e:#}) !!!!!\n");
            None
        }
    }
}

#[test]
fn gpu_steps_match_the_cpu_reference() {
    let Some(gpu) = device() else { return };
    let scene = Scene::from_str(OBSTACLE, Path::new("obstacle.toml")).unwrap();
    let report = compare(&scene, 3, gpu).unwrap();
    for s in &report.steps {
        eprintln!("step {} t {:.3}: u {:.2e} (max {:.2e}), p {:.2e} (max {:.2e}); Uzawa {} outer / {} inner, residual {:.2e}", s.step, s.t, s.u_rel_l2, s.u_rel_max, s.p_rel_l2, s.p_rel_max, s.gpu_outer_iterations, s.gpu_inner_iterations, s.gpu_relative_residual);
    }
    assert_eq!(report.steps.len(), 3);
    for s in &report.steps {
        assert!(s.gpu_outer_iterations > 0 && s.gpu_relative_residual < 1e-4, "step {}: {s:?}", s.step);
        assert!(s.u_rel_l2 < 1e-4, "step {}: u differs by {:.2e} (relative L2)", s.step, s.u_rel_l2);
        assert!(s.p_rel_l2 < 1e-3, "step {}: p differs by {:.2e} (relative L2)", s.step, s.p_rel_l2);
    }
}
