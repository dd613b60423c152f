//! The binary under signals: SIGINT and SIGTERM finish the step, checkpoint and exit with a
//! distinct code, and the resumed run ends bit-for-bit where an uninterrupted one does; SIGKILL at
//! any moment leaves only complete files. On the GPU an interrupt in a step that stays on the
//! device reads that step back and checks it before its checkpoint.

mod common;

use common::{scratch, CONTACTS};
use pipeflow::checkpoint::Checkpoint;
use pipeflow::run::EXIT_INTERRUPTED;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

/// The contact scene writing every output kind at every step.
fn busy_scene(dir: &Path) -> PathBuf {
    let text = CONTACTS.replace("kinds = [\"vtu\", \"particles\"]\ninterval = 3", "kinds = [\"vtu\", \"particles\", \"frames\"]\ninterval = 1");
    let p = dir.join("busy.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn(args: &[&str]) -> Child {
    Command::new(BIN).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill").args([sig, &child.id().to_string()]).status().unwrap().success();
    assert!(ok, "kill {sig} failed");
}

/// Waits for a file to appear (the run has started writing), at most 60 s.
fn wait_for(path: &Path) {
    wait_until(&format!("{} appeared", path.display()), || path.exists());
}

/// Waits until `done`, at most 60 s.
fn wait_until(what: &str, done: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < Duration::from_secs(60), "never {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn finish(child: Child) -> Output {
    child.wait_with_output().unwrap()
}

fn run_ok(args: &[&str]) -> Output {
    let out = Command::new(BIN).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn newest_checkpoint(folder: &Path) -> Option<PathBuf> {
    // None before the run has made the folder.
    let mut ck: Vec<PathBuf> = std::fs::read_dir(folder).ok()?.map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|x| x == "ckpt")).collect();
    ck.sort();
    ck.pop()
}

#[test]
fn sigint_and_sigterm_checkpoint_and_the_resume_matches_an_uninterrupted_run() {
    let dir = scratch("signals");
    let scene = busy_scene(&dir);
    let s = scene.to_str().unwrap();
    for sig in ["-INT", "-TERM"] {
        let out = dir.join(format!("out{sig}"));
        let o = out.to_str().unwrap();
        let child = spawn(&["run", s, "--backend", "cpu", "--out", o, "--steps", "100000"]);
        wait_for(&out.join("busy_000002.vtu"));
        signal(&child, sig);
        let res = finish(child);
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert_eq!(res.status.code(), Some(EXIT_INTERRUPTED as i32), "{stderr}");
        assert!(stderr.contains("interrupted after step") && stderr.contains("resume with: pipeflow run"), "{stderr}");
        let ck = newest_checkpoint(&out).expect("a checkpoint");
        assert!(stderr.contains(&ck.display().to_string()), "{stderr}");
        // The printed command continues this run: same folder, backend and step count.
        let hint = stderr.split("resume with: ").nth(1).unwrap().lines().next().unwrap().trim();
        assert_eq!(hint, format!("pipeflow run {s} --backend cpu --out {o} --steps 100000 --resume {}", ck.display()), "{stderr}");
        let k = Checkpoint::read(&ck).unwrap().fluid.step;
        // Resume to k + 3 steps, and compare with a straight run of k + 3 steps.
        let n = (k + 3).to_string();
        run_ok(&["run", s, "--backend", "cpu", "--out", o, "--steps", &n, "--resume", ck.to_str().unwrap(), "--checkpoint-every", "1000000"]);
        let straight = dir.join(format!("straight{sig}"));
        run_ok(&["run", s, "--backend", "cpu", "--out", straight.to_str().unwrap(), "--steps", &n, "--checkpoint-every", "1000000"]);
        let (a, b) = (Checkpoint::read(&newest_checkpoint(&out).unwrap()).unwrap(), Checkpoint::read(&newest_checkpoint(&straight).unwrap()).unwrap());
        assert_eq!(a.fluid.step, k + 3);
        assert!(a.fluid == b.fluid, "the resumed state differs from the uninterrupted one");
        assert_eq!(a.output.particles_csv, b.output.particles_csv);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every file that is not a temporary (`output::is_temporary_name`) must be complete and parse.
fn check_complete(folder: &Path) -> usize {
    let mut checked = 0;
    for e in std::fs::read_dir(folder).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if pipeflow::output::is_temporary_name(&name) {
            continue;
        }
        let ext = p.extension().map(|x| x.to_string_lossy().to_string()).unwrap_or_default();
        match ext.as_str() {
            "vtu" | "vtp" | "pvd" => {
                let text = std::fs::read_to_string(&p).unwrap();
                let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
                assert_eq!(doc.root_element().tag_name().name(), "VTKFile", "{name}");
                if ext == "pvd" {
                    for ds in doc.descendants().filter(|n| n.has_tag_name("DataSet")) {
                        assert!(folder.join(ds.attribute("file").unwrap()).exists(), "{name} names a missing file");
                    }
                } else {
                    let arrays = doc.descendants().filter(|n| n.has_tag_name("DataArray")).count();
                    assert!(arrays >= 3, "{name}: {arrays} data arrays");
                }
            }
            "csv" => {
                let text = std::fs::read_to_string(&p).unwrap();
                assert!(text.ends_with('\n'), "{name} ends mid-line");
                let mut lines = text.lines();
                let columns = lines.next().unwrap().split(',').count();
                for l in lines {
                    assert_eq!(l.split(',').count(), columns, "{name}: {l}");
                    assert!(l.split(',').all(|v| v.parse::<f64>().is_ok()), "{name}: {l}");
                }
            }
            "png" => {
                let mut reader = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap())).read_info().unwrap_or_else(|e| panic!("{name}: {e}"));
                let mut buf = vec![0; reader.output_buffer_size()];
                reader.next_frame(&mut buf).unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            "ckpt" => {
                Checkpoint::read(&p).unwrap_or_else(|e| panic!("{e}"));
            }
            _ => panic!("unexpected file {name}"),
        }
        checked += 1;
    }
    checked
}

#[test]
fn sigkill_at_any_moment_leaves_only_complete_files() {
    let dir = scratch("sigkill");
    let scene = busy_scene(&dir);
    let s = scene.to_str().unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let mut total = 0;
    // Kill at spread-out moments; each later run resumes from the newest checkpoint left.
    let mut resumed = 0;
    for (round, delay_ms) in [0u64, 150, 420, 700, 1100, 1600, 2300].into_iter().enumerate() {
        let mut args = vec!["run", s, "--backend", "cpu", "--out", o, "--steps", "100000", "--checkpoint-every", "1"];
        let ck = if round > 0 { newest_checkpoint(&out) } else { None };
        match &ck {
            Some(ck) => args.extend(["--resume", ck.to_str().unwrap()]),
            None => args.push("--overwrite"),
        }
        let mut child = spawn(&args);
        // The moment counts from this run's first checkpoint, so every later round resumes
        // however slowly this machine starts a run (under load two rounds once left none).
        wait_until("a checkpoint newer than the one resumed from", || newest_checkpoint(&out).is_some_and(|n| Some(&n) != ck.as_ref()));
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap();
        child.wait().unwrap();
        total += check_complete(&out);
        resumed += ck.is_some() as usize;
    }
    assert!(total > 30, "only {total} files checked");
    assert_eq!(resumed, 6, "every round after the first resumed from a checkpoint a killed run left");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_interrupted_gpu_run_checkpoints_a_step_it_did_not_read_back_and_resumes() {
    if common::gpu_or_skip().is_none() {
        return;
    }
    let dir = scratch("signals-gpu");
    // With outputs 1000 steps apart the steps in between stay on the device: the interrupt
    // comes in one of them, which must be read back and checked before its checkpoint.
    let scene = dir.join("quiet.toml");
    std::fs::write(&scene, CONTACTS.replace("interval = 3", "interval = 1000")).unwrap();
    let s = scene.to_str().unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let child = spawn(&["run", s, "--backend", "gpu", "--out", o, "--steps", "100000"]);
    wait_for(&out.join("quiet_000000.vtu"));
    std::thread::sleep(Duration::from_secs(3));
    signal(&child, "-INT");
    let res = finish(child);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(EXIT_INTERRUPTED as i32), "{stderr}");
    let ck_path = newest_checkpoint(&out).expect("a checkpoint");
    let ck = Checkpoint::read(&ck_path).unwrap().fluid;
    assert!(ck.step >= 1 && !ck.step.is_multiple_of(1000), "interrupted at step {}: before the first step or at an output step", ck.step);
    assert!(ck.x.iter().chain(&ck.x_prev).all(|v| v.is_finite()), "the checkpoint holds non-finite values");
    // Resumed to k + 3 steps against a straight run: the device's warm starts (the inner
    // solves' batch length, the contact multipliers kept in f32) start afresh at a resume.
    let n = (ck.step + 3).to_string();
    run_ok(&["run", s, "--backend", "gpu", "--out", o, "--steps", &n, "--resume", ck_path.to_str().unwrap(), "--checkpoint-every", "1000000"]);
    let straight = dir.join("straight");
    run_ok(&["run", s, "--backend", "gpu", "--out", straight.to_str().unwrap(), "--steps", &n, "--checkpoint-every", "1000000"]);
    let (a, b) = (Checkpoint::read(&newest_checkpoint(&out).unwrap()).unwrap().fluid, Checkpoint::read(&newest_checkpoint(&straight).unwrap()).unwrap().fluid);
    assert_eq!((a.step, b.step), (ck.step + 3, ck.step + 3));
    let u = pipeflow::compare::relative_differences(&a.x, &b.x).1;
    let positions = pipeflow::compare::position_difference(&a.particles, &b.particles);
    eprintln!("resumed against straight after {} steps: [u; p] within {u:.3e} (max, relative), positions within {positions:.3e} R", ck.step + 3);
    // The cold restart moves the answer within the solvers' tolerances, by how much depends on
    // the step the interrupt landed on (lavapipe, resumed after step 1: 4.6e-10; after steps
    // 2 to 5: 3.2e-8 to 6.7e-8; positions equal), so the bound holds for any of them.
    assert!(u < 3e-7 && positions < 1e-8, "the resumed GPU run drifted: [u; p] {u:.3e}, positions {positions:.3e} R");
    std::fs::remove_dir_all(&dir).unwrap();
}
