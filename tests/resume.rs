//! Checkpoints and resume on the CPU backend: "run N steps" and "run k steps, checkpoint,
//! resume, run N − k" end in bit-for-bit identical states and outputs; checkpoints of another
//! scene or a damaged one are refused; the divergence guard stops a run with the step, stage,
//! field and residual and leaves complete outputs.

use pipeflow::checkpoint::Checkpoint;
use pipeflow::run::{run_scene, CheckpointPolicy, RunOptions, RunSummary, Stopped};
use pipeflow::scene::Scene;
use std::path::{Path, PathBuf};

mod common;

use common::{scratch, CONTACTS, OBSTACLE};

fn scene_in(dir: &Path, name: &str, text: &str) -> Scene {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    Scene::load(&p).unwrap()
}

fn options(out: &Path, steps: usize, every: Option<usize>, resume: Option<PathBuf>) -> RunOptions {
    RunOptions { out: Some(out.to_path_buf()), steps: Some(steps), overwrite: false, progress: false, checkpoints: CheckpointPolicy { every_steps: every, every_seconds: None, keep: 3 }, resume }
}

fn final_checkpoint(s: &RunSummary) -> Checkpoint {
    Checkpoint::read(Path::new(s.last_checkpoint.as_ref().expect("a final checkpoint"))).unwrap()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Runs N steps in one go and k + (N − k) with a resume; returns both final checkpoints and the
/// two output folders.
fn straight_and_resumed(name: &str, text: &str, n: usize, k: usize) -> (Checkpoint, Checkpoint, Checkpoint, PathBuf, PathBuf) {
    let dir = scratch(name);
    let scene = scene_in(&dir, name, text);
    let (a, b) = (dir.join("straight"), dir.join("resumed"));
    let straight = run_scene(&scene, &options(&a, n, Some(n), None)).unwrap();
    let first = run_scene(&scene, &options(&b, k, Some(k), None)).unwrap();
    let at_k = final_checkpoint(&first);
    assert_eq!(at_k.fluid.step, k);
    let ck = PathBuf::from(first.last_checkpoint.unwrap());
    let resumed = run_scene(&scene, &options(&b, n, Some(n), Some(ck))).unwrap();
    (final_checkpoint(&straight), final_checkpoint(&resumed), at_k, a, b)
}

fn assert_identical(x: &Checkpoint, y: &Checkpoint) {
    assert_eq!(x.fluid.step, y.fluid.step);
    assert_eq!(x.fluid.t.to_bits(), y.fluid.t.to_bits());
    assert!(bits(&x.fluid.x) == bits(&y.fluid.x), "u, p differ");
    assert!(bits(&x.fluid.x_prev) == bits(&y.fluid.x_prev), "u, p at n − 1 differ");
    assert_eq!(x.fluid.particles.len(), y.fluid.particles.len());
    for (p, q) in x.fluid.particles.iter().zip(&y.fluid.particles) {
        assert_eq!(bits(&[p.x[0], p.x[1], p.theta, p.v[0], p.v[1], p.omega]), bits(&[q.x[0], q.x[1], q.theta, q.v[0], q.v[1], q.omega]), "particle {} differs", p.id);
    }
    assert_eq!(x.fluid.multipliers.len(), y.fluid.multipliers.len());
    for (a, b) in x.fluid.multipliers.iter().zip(&y.fluid.multipliers) {
        assert_eq!(a.0, b.0);
        assert_eq!(a.1.to_bits(), b.1.to_bits());
    }
    assert_eq!(x.output.forces_csv, y.output.forces_csv);
    assert_eq!(x.output.particles_csv, y.output.particles_csv);
    assert_eq!(x.output.pvd, y.output.pvd);
}

#[test]
fn resume_of_a_fixed_obstacle_scene_is_bit_for_bit() {
    let (straight, resumed, _, a, b) = straight_and_resumed("resume-obstacle", OBSTACLE, 12, 5);
    assert_identical(&straight, &resumed);
    assert!(straight.fluid.x.iter().any(|v| *v != 0.0));
    for name in ["resume-obstacle_forces.csv", "resume-obstacle.pvd", "resume-obstacle_000012.vtu"] {
        assert_eq!(std::fs::read(a.join(name)).unwrap(), std::fs::read(b.join(name)).unwrap(), "{name} differs");
    }
    std::fs::remove_dir_all(a.parent().unwrap()).unwrap();
}

#[test]
fn resume_of_a_particle_scene_with_active_contacts_is_bit_for_bit() {
    let (straight, resumed, at_k, a, b) = straight_and_resumed("resume-contacts", CONTACTS, 12, 6);
    assert!(!at_k.fluid.multipliers.is_empty(), "no contact was active at the checkpoint step");
    assert_identical(&straight, &resumed);
    for name in ["resume-contacts_particles.csv", "resume-contacts.pvd"] {
        assert_eq!(std::fs::read(a.join(name)).unwrap(), std::fs::read(b.join(name)).unwrap(), "{name} differs");
    }
    std::fs::remove_dir_all(a.parent().unwrap()).unwrap();
}

#[test]
fn checkpoints_of_another_scene_or_damaged_ones_are_refused() {
    let dir = scratch("resume-refused");
    let scene = scene_in(&dir, "one", OBSTACLE);
    let first = run_scene(&scene, &options(&dir.join("one"), 2, Some(2), None)).unwrap();
    let ck = PathBuf::from(first.last_checkpoint.unwrap());
    let other = scene_in(&dir, "two", &OBSTACLE.replace("viscosity = 1.0e-3", "viscosity = 2.0e-3"));
    let e = run_scene(&other, &options(&dir.join("two"), 4, None, Some(ck.clone()))).unwrap_err().to_string();
    assert!(e.contains(&ck.display().to_string()) && e.contains("belongs to the scene"), "{e}");
    assert!(!dir.join("two").exists(), "a refused resume created its output folder");
    let mut bytes = std::fs::read(&ck).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0x40;
    let bad = dir.join("damaged.ckpt");
    std::fs::write(&bad, &bytes).unwrap();
    let e = run_scene(&scene, &options(&dir.join("three"), 4, None, Some(bad))).unwrap_err().to_string();
    assert!(e.contains("damaged.ckpt") && e.contains("corrupt"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpoints_are_kept_to_the_newest_k() {
    let dir = scratch("resume-keep");
    let scene = scene_in(&dir, "keep", OBSTACLE);
    run_scene(&scene, &options(&dir.join("out"), 7, Some(1), None)).unwrap();
    let mut ck: Vec<String> = std::fs::read_dir(dir.join("out")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).filter(|n| n.ends_with(".ckpt")).collect();
    ck.sort();
    assert_eq!(ck, ["keep_step000000005.ckpt", "keep_step000000006.ckpt", "keep_step000000007.ckpt"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_divergence_guard_names_step_stage_field_and_residual() {
    let dir = scratch("guard");
    // The least residual limit accepted, which no f64 solve meets (they end near 1e-13): the
    // guard must stop at the first step.
    let scene = scene_in(&dir, "strict", &format!("{OBSTACLE}\n[solver]\nmax_residual = 1.0e-16\n"));
    let e = run_scene(&scene, &options(&dir.join("strict"), 6, Some(1), None)).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e.downcast_ref::<Stopped>(), Some(Stopped::Diverged { .. })), "{msg}");
    assert!(msg.contains("step 1,") && msg.contains("stage solve") && msg.contains("relative residual") && msg.contains("solver.max_residual"), "{msg}");
    // An energy bound below the developed inflow's energy: the ramping inflow crosses it.
    let scene = scene_in(&dir, "energy", &format!("{OBSTACLE}\n[solver]\nenergy_limit = 0.05\n"));
    let opts = options(&dir.join("energy"), 12, Some(1), None);
    let e = run_scene(&scene, &opts).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("kinetic energy") && msg.contains("exceeds its bound") && msg.contains("last good checkpoint: ") && msg.contains(".ckpt"), "{msg}");
    let ck = msg.split("last good checkpoint: ").nth(1).unwrap().trim();
    assert!(Checkpoint::read(Path::new(ck)).is_ok(), "the named checkpoint {ck} is not readable");
    // What was written stays well formed: the PVD index parses and names existing files.
    let pvd = std::fs::read_to_string(dir.join("energy/energy.pvd")).unwrap();
    let doc = roxmltree::Document::parse(&pvd).unwrap();
    for ds in doc.descendants().filter(|n| n.has_tag_name("DataSet")) {
        assert!(dir.join("energy").join(ds.attribute("file").unwrap()).exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
