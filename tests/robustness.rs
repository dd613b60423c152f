//! Hostile but fair input through the `pipeflow run` binary: every numeric key of every
//! shipped scene pushed out of its range, arrays of the wrong length, wrong types; loads on
//! particles; the resume hint; `--overwrite` and a user's hidden files; `--steps` misuse; and
//! memory refused before allocating. Each refusal exits with 2, names the key, writes nothing.

mod common;

use common::scratch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use toml::Value;

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

fn pipeflow(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// A numeric leaf of a scene: its path of table keys and array indices.
#[derive(Clone, Debug)]
enum Step {
    Key(String),
    Index(usize),
}

fn leaves(v: &Value, path: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    match v {
        Value::Table(t) => {
            for (k, v) in t {
                path.push(Step::Key(k.clone()));
                leaves(v, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            if a.iter().all(|x| x.is_float() || x.is_integer()) && !a.is_empty() {
                out.push(path.clone());
            }
            for (i, v) in a.iter().enumerate() {
                if v.is_table() || v.is_array() || i == 0 {
                    path.push(Step::Index(i));
                    leaves(v, path, out);
                    path.pop();
                }
            }
        }
        Value::Integer(_) | Value::Float(_) => out.push(path.clone()),
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[Step]) -> &'a mut Value {
    path.iter().fold(v, |v, s| match s {
        Step::Key(k) => v.get_mut(k.as_str()).unwrap(),
        Step::Index(i) => v.get_mut(*i).unwrap(),
    })
}

/// `fluid.gravity` from [fluid, gravity, 0]: table keys only, as the range table names them.
fn range_key(path: &[Step]) -> String {
    path.iter().filter_map(|s| if let Step::Key(k) = s { Some(k.as_str()) } else { None }).collect::<Vec<_>>().join(".")
}

/// The bad values to try at a leaf, and whether each must be refused.
fn candidates(leaf: &Value, key: &str) -> Vec<(Value, bool)> {
    let range = pipeflow::scene::KEY_RANGES.iter().find(|r| r.key == key);
    let outside = |v: f64| range.is_none_or(|r| !(v >= r.min && v <= r.max));
    let mut c = Vec::new();
    match leaf {
        Value::Array(a) => {
            let mut short = a.clone();
            short.pop();
            let mut long = a.clone();
            long.push(Value::Float(0.0));
            c.push((Value::Array(short), true));
            c.push((Value::Array(long), true));
        }
        Value::Integer(_) => {
            // Integer keys take integers only: a float is the wrong type, a negative no count.
            for v in [f64::NAN, f64::INFINITY, 1e300, 1e-300] {
                c.push((Value::Float(v), true));
            }
            c.push((Value::Integer(0), range.is_some_and(|r| r.min > 0.0)));
            c.push((Value::Integer(-1), true));
        }
        _ => {
            for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -1.0, 1e300, -1e300, 1e-300] {
                c.push((Value::Float(v), outside(v)));
            }
        }
    }
    c.push((Value::String("x".into()), true));
    c
}

fn shipped_scenes() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/cases")).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|x| x == "toml")).collect();
    v.sort();
    v
}

/// Every numeric key of every shipped scene, through NaN, ±inf, 0, −1, ±1e300, 1e-300, a
/// string, and (arrays) one entry short or long: each value outside the key's range is
/// refused with exit code 2, a message naming the key, and no output folder.
#[test]
fn every_key_of_every_shipped_scene_refuses_its_bad_values() {
    let dir = scratch("robust-keys");
    let (mut tried, mut refused) = (0, 0);
    for scene in shipped_scenes() {
        let original: Value = toml::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
        let mut paths = Vec::new();
        leaves(&original, &mut Vec::new(), &mut paths);
        assert!(paths.len() >= 8, "{}: only {} numeric keys found", scene.display(), paths.len());
        for path in paths {
            let key = range_key(&path);
            let leaf = at(&mut original.clone(), &path).clone();
            for (value, must_refuse) in candidates(&leaf, &key) {
                tried += 1;
                if !must_refuse {
                    continue;
                }
                let mut mutated = original.clone();
                *at(&mut mutated, &path) = value.clone();
                // Beside the original, so that relative mesh paths resolve.
                let file = scene.with_file_name(format!(".robust-{}.toml", std::process::id()));
                std::fs::write(&file, toml::to_string(&mutated).unwrap()).unwrap();
                let out = dir.join("out");
                let o = pipeflow(&["run", file.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap()]);
                let e = stderr(&o);
                std::fs::remove_file(&file).unwrap();
                let what = format!("{}: {key} = {value}", scene.display());
                assert_eq!(o.status.code(), Some(2), "{what}: exit {:?}: {e}", o.status.code());
                assert!(!e.contains("panicked"), "{what}: {e}");
                let leaf_name = key.rsplit('.').next().unwrap();
                let table = key.split('.').next().unwrap();
                assert!(e.contains(leaf_name) && e.contains(table), "{what}: the message names no key: {e}");
                assert!(!out.exists(), "{what}: a refused run wrote {}", out.display());
                refused += 1;
            }
        }
    }
    eprintln!("{tried} values tried, {refused} refused as they must be");
    // 8 shipped scenes with 20-50 numeric keys each (measured: see the message above).
    assert!(refused > 500, "only {refused} bad values tried");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn write_scene(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

const FALLING: &str = include_str!("scenes/falling-disk-forces.toml");

/// A disk of ρ = 1100 in water-like fluid, from rest: the fluid's force on it is upward and
/// less than its net weight (it accelerates downward), and by symmetry it has no x-force or
/// torque. Before, [forces] with particles panicked (the obstacle array was indexed by body).
#[test]
fn a_particle_scene_with_forces_reports_each_particles_force_and_torque() {
    let dir = scratch("robust-loads");
    let scene = write_scene(&dir, "falling", FALLING);
    let out = dir.join("out");
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("falling_particles.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "step,t,id,x,y,theta,Vx,Vy,omega,Fx,Fy,torque");
    let last: Vec<f64> = lines.last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    let net_weight = (1100.0 - 1000.0) * std::f64::consts::PI * 0.06 * 0.06 * 9.81;
    let (fx, fy, torque) = (last[9], last[10], last[11]);
    // Measured at step 4: Fy = 6.30 N/m of 11.09, Fx = −1.0e-11, torque −6.5e-13.
    assert!(fy > 0.3 * net_weight && fy < net_weight, "Fy = {fy} against a net weight of {net_weight}");
    assert!(fx.abs() < 1e-9 && torque.abs() < 1e-10, "Fx = {fx}, torque = {torque}");
    let vtp = std::fs::read_to_string(out.join("falling_particles_000004.vtp")).unwrap();
    assert!(vtp.contains("Name=\"force\"") && vtp.contains("Name=\"torque\""));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A user's hidden file whose name holds `.tmp-` survives `--overwrite`; a temporary this
/// program left (`.<name>.pipeflow-tmp-<pid>`) does not.
#[test]
fn overwrite_removes_only_this_programs_temporaries() {
    let dir = scratch("robust-overwrite");
    let scene = write_scene(&dir, "falling", FALLING);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join(".notes.tmp-backup"), "mine").unwrap();
    std::fs::write(out.join(".falling.pvd.pipeflow-tmp-99999"), "stale").unwrap();
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap(), "--overwrite", "--steps", "1"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(out.join(".notes.tmp-backup")).unwrap(), "mine");
    assert!(!out.join(".falling.pvd.pipeflow-tmp-99999").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--steps` for a steady Newton scene, and a resume with nothing left to run, are refused
/// (both exited 0 silently before); a resume into a folder without the run's outputs says so.
#[test]
fn steps_and_resumes_that_cannot_mean_anything_are_refused() {
    let dir = scratch("robust-steps");
    let steady = write_scene(
        &dir,
        "steady",
        &FALLING.replace("[[particles]]\ncenter = [0.5, 0.2]\nradius = 0.06\ndensity = 1100.0\n", "").replace("mode = \"transient\"\ndt = 0.01\nsteps = 4", "mode = \"steady\""),
    );
    let o = pipeflow(&["run", steady.to_str().unwrap(), "--backend", "cpu", "--out", dir.join("s").to_str().unwrap(), "--steps", "3"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--steps") && !dir.join("s").exists(), "{}", stderr(&o));
    let scene = write_scene(&dir, "falling", FALLING);
    let out = dir.join("out");
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap(), "--steps", "2", "--checkpoint-every", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let ck = out.join("falling_step000000002.ckpt");
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap(), "--steps", "1", "--resume", ck.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing is left to run"), "{}", stderr(&o));
    let elsewhere = dir.join("elsewhere");
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", elsewhere.to_str().unwrap(), "--steps", "4", "--resume", ck.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("earlier outputs are not there") && !elsewhere.exists(), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A channel too large for this machine is refused from its cell count, before its numbering
/// is allocated. Before, a 2e6-cell channel took 4.7 s and 1.9 GB to be refused.
#[test]
fn a_mesh_too_large_for_memory_is_refused_before_it_is_numbered() {
    let dir = scratch("robust-memory");
    // 4,000 × 4,000 cells: about 1.4e8 unknowns, 300 GB at the CPU reference's 2.2 kB each.
    let scene = write_scene(&dir, "huge", &FALLING.replace("[[particles]]\ncenter = [0.5, 0.2]\nradius = 0.06\ndensity = 1100.0\n", "").replace("nx = 20\nny = 8", "nx = 4000\nny = 4000"));
    let t0 = std::time::Instant::now();
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", dir.join("o").to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("needs about") && e.contains("unknowns") && !dir.join("o").exists(), "{e}");
    eprintln!("refused in {:.2} s", t0.elapsed().as_secs_f64());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// docs/scenes.md gives every numeric key's range as the checks hold it.
#[test]
fn the_scene_documentation_lists_every_keys_range() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/scenes.md")).unwrap();
    for r in pipeflow::scene::KEY_RANGES {
        let (table, key) = r.key.split_once('.').unwrap();
        let section = doc.split("\n## ").find(|s| s.trim_start_matches('[').starts_with(&format!("{table}]"))).unwrap_or_else(|| panic!("docs/scenes.md has no [{table}] section"));
        let row = section.lines().find(|l| l.starts_with(&format!("| `{key}` |"))).unwrap_or_else(|| panic!("docs/scenes.md has no row for {}", r.key));
        let range = format!("range [{}, {}] ({})", pipeflow::scene::short(r.min), pipeflow::scene::short(r.max), r.unit);
        assert!(row.contains(&range), "docs/scenes.md: {} should say `{range}`: {row}", r.key);
    }
}

const STACK: &str = include_str!("scenes/resting-stack.toml");

/// A heavy stack resting on the floor: its fluid flow grows from nothing (measured at step 10:
/// kinetic energy 196 J/m and 1,100 J/m dissipated against 752 J/m of gravity's work, the
/// fluid at 93 m/s beside disks at 0.1 m/s). Before the energy budget the run ended with exit
/// code 0 and said nothing; it now stops with 3 naming step, time and the excess (`"stop"`),
/// or warns once and goes on (the default).
#[test]
fn spurious_flow_of_a_resting_stack_fails_the_energy_budget() {
    let dir = scratch("robust-stack");
    let scene = write_scene(&dir, "stack", &format!("{STACK}\n[solver]\nenergy_budget = \"stop\"\n"));
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", dir.join("stop").to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "{e}");
    assert!(e.contains("stage move, field velocity: the energy budget is exceeded by") && e.contains("gravity's work"), "{e}");
    let warned = write_scene(&dir, "warned", STACK);
    let o = pipeflow(&["run", warned.to_str().unwrap(), "--backend", "cpu", "--out", dir.join("warn").to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{e}");
    assert_eq!(e.matches("warning: step").count(), 1, "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Output into a pipe that closes early (`pipeflow info --json | head -1`) ends quietly; it
/// panicked in println! before.
#[test]
fn a_closed_output_pipe_ends_the_program_without_a_panic() {
    use std::process::Stdio;
    let mut child = Command::new(BIN).args(["info", "--json"]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let e = stderr(&o);
    assert!(!e.contains("panicked"), "{e}");
}

const COLUMN: &str = include_str!("scenes/resting-column.toml");

/// Two heavy disks resting in a column on the floor. With the contact force only after the
/// solve (`explicit`), the flow runs away (measured: 734 m/s by step 9, the upper disk thrown
/// 0.5 m sideways, budget excess 2.0e4 J/m); with it in the solve (`implicit`, CPU) they stay
/// put: measured 7e-7 m of drift, the fluid below 3e-4 m/s, budget excess −8e-3 J/m.
#[test]
fn an_implicit_contact_coupling_keeps_a_resting_column_still() {
    let dir = scratch("robust-column");
    let mut finals = Vec::new();
    for coupling in ["explicit", "implicit"] {
        let scene = write_scene(&dir, coupling, &format!("{COLUMN}\n[contact]\ncoupling = \"{coupling}\"\n"));
        let out = dir.join(coupling);
        let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap(), "--json"]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let csv = std::fs::read_to_string(out.join(format!("{coupling}_particles.csv"))).unwrap();
        let last: Vec<Vec<f64>> = csv.lines().rev().take(2).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
        let drift = last.iter().map(|r| (r[3] - 2.0).hypot(r[4] - if r[2] == 0.0 { 0.5 } else { 1.5 })).fold(0.0, pipeflow::compare::nan_max);
        finals.push((drift, summary["max_cfl"].as_f64().unwrap(), summary["energy_budget"]["kinetic"].as_f64().unwrap()));
    }
    let ((d_ex, cfl_ex, _), (d_im, cfl_im, ke_im)) = (finals[0], finals[1]);
    assert!(d_ex > 0.1 && cfl_ex > 100.0, "the explicit coupling no longer runs away (drift {d_ex:.2e} m, CFL {cfl_ex:.1}): check what changed");
    // Within 10x of the measured 7e-7 m, 3e-4 m/s (CFL 3e-4 · 0.2 / 0.25) and 2.6e-8 J/m.
    assert!(d_im < 1e-5 && cfl_im < 3e-3 && ke_im < 1e-6, "implicit: drift {d_im:.2e} m, CFL {cfl_im:.2e}, kinetic energy {ke_im:.2e} J/m");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The GPU step refuses the implicit coupling by name.
#[test]
fn the_gpu_backend_names_the_implicit_coupling_it_lacks() {
    let dir = scratch("robust-column-gpu");
    let scene = write_scene(&dir, "column", &format!("{COLUMN}\n[contact]\ncoupling = \"implicit\"\n"));
    let o = pipeflow(&["run", scene.to_str().unwrap(), "--backend", "gpu", "--out", dir.join("o").to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("contact.coupling") && e.contains("CPU reference only") && !dir.join("o").exists(), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
