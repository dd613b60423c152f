//! Bad input, one test per class, through the `pipeflow run` binary: each asserts that the
//! message names the file and the key (or line), that the exit code is 2, and that no output
//! folder content is created.

mod common;

use common::scratch;
use pipeflow::scene::Scene;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

const GOOD: &str = r#"
[mesh]
kind = "channel"
length = 1.0
height = 0.2
nx = 10
ny = 4

[fluid]
density = 1000.0
viscosity = 1.0e-3

[inlet]
u_max = 0.04

[time]
mode = "transient"
dt = 0.01
steps = 3
"#;

/// The good scene with a particle table added (h = R/3 for R = 0.02 m: fine enough).
fn with_particles(extra: &str) -> String {
    GOOD.replace("nx = 10\nny = 4", "nx = 200\nny = 40") + "\n" + extra
}

const CHANNEL: &str = "kind = \"channel\"\nlength = 1.0\nheight = 0.2\nnx = 10\nny = 4";

fn gmsh_mesh(file: &str, groups: &str) -> String {
    GOOD.replace(CHANNEL, &format!("kind = \"gmsh\"\nfile = \"{file}\"\n[mesh.groups]\n{groups}"))
}

fn dfg_mesh() -> String {
    format!("{}/cases/meshes/dfg-L1.msh", env!("CARGO_MANIFEST_DIR"))
}

struct Outcome {
    code: Option<i32>,
    stderr: String,
    scene: PathBuf,
    out: PathBuf,
    dir: PathBuf,
}

/// Writes `text` as `bad.toml` in a fresh folder and runs it into `<folder>/out`.
fn run_scene(name: &str, text: &str, extra: &[&str]) -> Outcome {
    run_scene_with(name, text, &[], extra)
}

/// The same, with other files (name, content) written beside the scene first.
fn run_scene_with(name: &str, text: &str, files: &[(&str, &str)], extra: &[&str]) -> Outcome {
    let dir = scratch(&format!("bad-{name}"));
    for (f, content) in files {
        std::fs::write(dir.join(f), content).unwrap();
    }
    let scene = dir.join("bad.toml");
    std::fs::write(&scene, text).unwrap();
    let out = dir.join("out");
    let mut args = vec!["run".to_string(), scene.display().to_string(), "--out".into(), out.display().to_string()];
    // The CPU reference unless `extra` names a backend.
    if !extra.contains(&"--backend") {
        args.extend(["--backend".into(), "cpu".into()]);
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = Command::new(BIN).args(&args).output().unwrap();
    Outcome { code: o.status.code(), stderr: String::from_utf8_lossy(&o.stderr).to_string(), scene, out, dir }
}

impl Outcome {
    /// Refused with exit code 2, the message naming `named` (file) and `key` and `problem`, and
    /// no output folder.
    fn refused(self, named: &Path, key: &str, problem: &str) {
        let e = &self.stderr;
        assert_eq!(self.code, Some(2), "accepted or wrong exit code: {e}");
        assert!(e.contains(&named.display().to_string()), "no file {} in: {e}", named.display());
        assert!(e.contains(key), "no `{key}` in: {e}");
        assert!(e.contains(problem), "no `{problem}` in: {e}");
        assert!(!self.out.exists(), "the refused run created {}", self.out.display());
        std::fs::remove_dir_all(&self.dir).unwrap();
    }

    fn refused_scene(self, key: &str, problem: &str) {
        let scene = self.scene.clone();
        self.refused(&scene, key, problem)
    }
}

fn expect_error(name: &str, text: &str, key: &str, problem: &str) {
    run_scene(name, text, &[]).refused_scene(key, problem);
}

#[test]
fn the_good_scene_runs() {
    let o = run_scene("good", GOOD, &[]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert!(o.out.join("bad.pvd").exists());
    std::fs::remove_dir_all(&o.dir).unwrap();
}

#[test]
fn malformed_toml_names_the_line() {
    expect_error("toml", &GOOD.replace("nx = 10", "nx = = 10"), "line 6, key `mesh.nx`", "");
}

#[test]
fn unknown_key() {
    expect_error("unknown", &GOOD.replace("viscosity = 1.0e-3", "viscosity = 1.0e-3\nviscosty = 2.0"), "key `fluid.viscosty`", "unknown field");
}

#[test]
fn missing_key() {
    expect_error("missing", &GOOD.replace("density = 1000.0\n", ""), "key `fluid`", "missing field `density`");
}

#[test]
fn wrong_type() {
    expect_error("type", &GOOD.replace("nx = 10", "nx = \"ten\""), "key `mesh.nx`", "invalid type");
}

#[test]
fn unknown_choice() {
    expect_error("choice", &GOOD.replace("dt = 0.01", "dt = 0.01\nscheme = \"bdf3\""), "key `time.scheme`", "unknown variant");
}

#[test]
fn zero_density() {
    expect_error("density", &GOOD.replace("density = 1000.0", "density = 0.0"), "fluid.density", "positive");
}

#[test]
fn negative_viscosity() {
    expect_error("viscosity", &GOOD.replace("viscosity = 1.0e-3", "viscosity = -1.0"), "fluid.viscosity", "positive");
}

#[test]
fn negative_dt() {
    expect_error("dt", &GOOD.replace("dt = 0.01", "dt = -0.01"), "time.dt", "positive");
}

#[test]
fn zero_epsilon() {
    expect_error("epsilon", &format!("{GOOD}\n[penalty]\nepsilon = 0.0\n"), "penalty.epsilon", "positive");
}

#[test]
fn negative_table_drift() {
    expect_error("drift", &format!("{GOOD}\n[solver]\ngpu_table_drift = -0.5\n"), "solver.gpu_table_drift", "≥ 0");
}

#[test]
fn zero_particle_radius() {
    expect_error("radius", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.0\ndensity = 2000.0\n"), "particles[0].radius", "positive");
}

#[test]
fn negative_particle_density() {
    expect_error("pdensity", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = -2000.0\n"), "particles[0].density", "positive");
}

#[test]
fn t_end_before_the_start() {
    expect_error("tend", &GOOD.replace("steps = 3", "t_start = 2.0\nt_end = 1.0"), "time.t_end", "after time.t_start");
}

#[test]
fn transient_without_an_end() {
    expect_error("noend", &GOOD.replace("steps = 3", ""), "time.t_end", "needs");
}

#[test]
fn zero_obstacle_radius() {
    expect_error("obstacle-radius", &format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.1]\nradius = 0.0\n"), "obstacles[0].radius", "positive");
}

#[test]
fn zero_cell_count() {
    expect_error("nx0", &GOOD.replace("nx = 10", "nx = 0"), "mesh.nx", "at least 1");
}

#[test]
fn both_steps_and_t_end() {
    expect_error("ends", &GOOD.replace("steps = 3", "steps = 3\nt_end = 1.0"), "time.steps", "not both");
}

#[test]
fn overlapping_particles() {
    expect_error(
        "overlap",
        &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = 2000.0\n[[particles]]\ncenter = [0.52, 0.1]\nradius = 0.02\ndensity = 2000.0\n"),
        "particles[1].center",
        "overlaps particles[0]",
    );
}

#[test]
fn particle_outside_the_domain() {
    expect_error("outside", &with_particles("[[particles]]\ncenter = [1.5, 0.1]\nradius = 0.02\ndensity = 2000.0\n"), "particles[0].center", "crosses the domain boundary");
}

#[test]
fn periodic_particles_may_lie_across_the_ends_but_not_outside() {
    let periodic =
        with_particles("").replace("kind = \"channel\"", "kind = \"periodic\"").replace("[inlet]\nu_max = 0.04\n", "") + "[[particles]]\ncenter = [0.99, 0.1]\nradius = 0.02\ndensity = 2000.0\n";
    pipeflow::scene::Scene::from_str(&periodic, std::path::Path::new("across.toml")).expect("a disk across x = L is valid in a periodic channel");
    // Disk 1 overlaps disk 0 through the ends (0.03 apart across x = 0 ≡ L).
    let overlap = periodic.clone() + "[[particles]]\ncenter = [0.02, 0.1]\nradius = 0.02\ndensity = 2000.0\n";
    expect_error("periodic-overlap", &overlap, "particles[1].center", "overlaps particles[0]");
    let outside = periodic.replace("center = [0.99, 0.1]", "center = [1.01, 0.1]");
    expect_error("periodic-outside", &outside, "particles[0].center", "outside the periodic channel");
    // An obstacle 0.04 from disk 0 through the ends, closer than their radii.
    let obstacle = periodic.clone() + "[[obstacles]]\ncenter = [0.03, 0.1]\nradius = 0.025\n";
    expect_error("periodic-obstacle", &obstacle, "particles[0].center", "overlaps obstacles[0]");
    // A random set keeps clear of disk 0 through the ends too.
    let set = periodic + "[[particle_sets]]\ncount = 30\nradius = 0.02\ndensity = 2000.0\nseed = 4\nmin_gap = 0.001\n";
    let ps = pipeflow::scene::Scene::from_str(&set, std::path::Path::new("set.toml")).unwrap().problem.particles;
    for (i, p) in ps.iter().enumerate() {
        for q in &ps[i + 1..] {
            let dx = (q.x[0] - p.x[0]) - (q.x[0] - p.x[0]).round();
            assert!(dx.hypot(q.x[1] - p.x[1]) >= p.radius + q.radius, "disks {} and {} overlap through the ends", p.id, q.id);
        }
    }
}

#[test]
fn particle_crossing_a_wall() {
    expect_error("wall", &with_particles("[[particles]]\ncenter = [0.5, 0.01]\nradius = 0.02\ndensity = 2000.0\n"), "particles[0].center", "crosses the domain boundary");
}

#[test]
fn particle_wider_than_the_channel() {
    expect_error("wide", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.15\ndensity = 2000.0\n"), "particles[0].radius", "does not fit");
}

#[test]
fn infeasible_random_packing() {
    // An area fraction of 0.94: below the region's area, far above random packing's 0.55.
    expect_error("packing", &with_particles("[[particle_sets]]\ncount = 150\nradius = 0.02\ndensity = 2000.0\nseed = 1\nmax_attempts = 20000\n"), "particle_sets[0]", "infeasible");
}

#[test]
fn more_disks_than_the_region_holds() {
    expect_error("cover", &with_particles("[[particle_sets]]\ncount = 500\nradius = 0.02\ndensity = 2000.0\nseed = 1\n"), "particle_sets[0].count", "more than the region");
}

#[test]
fn nan_in_a_random_sets_region() {
    expect_error(
        "region-nan",
        &with_particles("[[particle_sets]]\ncount = 5\nradius = 0.02\ndensity = 2000.0\nseed = 1\nregion = [nan, 0.0, 1.0, 0.2]\n"),
        "particle_sets[0].region",
        "inside the domain",
    );
}

#[test]
fn negative_min_gap() {
    expect_error("gap", &with_particles("[[particle_sets]]\ncount = 5\nradius = 0.02\ndensity = 2000.0\nseed = 1\nmin_gap = -0.01\n"), "particle_sets[0].min_gap", "zero or positive");
}

#[test]
fn infinite_gravity() {
    expect_error("gravity", &GOOD.replace("viscosity = 1.0e-3", "viscosity = 1.0e-3\ngravity = [0.0, -inf]"), "fluid.gravity", "finite");
}

#[test]
fn nan_particle_velocity() {
    expect_error("velocity", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = 2000.0\nvelocity = [nan, 0.0]\n"), "particles[0].velocity", "finite");
}

#[test]
fn nan_obstacle_centre() {
    expect_error("obstacle-nan", &format!("{GOOD}\n[[obstacles]]\ncenter = [nan, 0.1]\nradius = 0.05\n"), "obstacles[0].center", "finite");
}

#[test]
fn zero_dt_for_steady_newton() {
    expect_error("newton-dt", &GOOD.replace("mode = \"transient\"\ndt = 0.01\nsteps = 3", "mode = \"steady\"\nsteady_method = \"newton\"\ndt = 0.0"), "time.dt", "positive");
}

#[test]
fn zero_contact_iterations() {
    expect_error("contact-iter", &format!("{GOOD}\n[contact]\nmax_iter = 0\n"), "contact.max_iter", "at least 1");
}

#[test]
fn nan_start_time() {
    expect_error("tstart", &GOOD.replace("steps = 3", "t_start = nan\nt_end = 1.0"), "time.t_start", "finite");
}

#[test]
fn mesh_too_large_to_build() {
    expect_error("huge-mesh", &GOOD.replace("nx = 10\nny = 4", "nx = 100000\nny = 100000"), "mesh.nx", "above");
}

#[test]
fn overlapping_obstacles() {
    expect_error(
        "obstacles",
        &format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.1]\nradius = 0.05\n[[obstacles]]\ncenter = [0.55, 0.1]\nradius = 0.05\n"),
        "obstacles[1].center",
        "overlaps obstacles[0]",
    );
}

#[test]
fn obstacle_leaving_the_domain() {
    expect_error("obstacle-out", &format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.18]\nradius = 0.05\n"), "obstacles[0].center", "leaves the domain");
}

#[test]
fn missing_inlet_table() {
    expect_error("inlet", &GOOD.replace("[inlet]\nu_max = 0.04\n", ""), "inlet", "no [inlet] table");
}

#[test]
fn inlet_on_a_periodic_side() {
    expect_error("periodic", &GOOD.replace("kind = \"channel\"", "kind = \"periodic\""), "key `inlet`", "x-periodic channel has no inlet");
}

#[test]
fn unknown_boundary_role() {
    expect_error("role", &gmsh_mesh(&dfg_mesh(), "inlet = [\"inlet\"]\nside = [\"wall\"]"), "mesh.groups.side", "unknown field");
}

#[test]
fn missing_gmsh_file() {
    expect_error("nomesh", &gmsh_mesh("meshes/none.msh", "inlet = [\"inlet\"]"), "mesh.file", "no such file");
}

#[test]
fn corrupt_gmsh_file() {
    let truncated = "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 2 1 2\n2 1 0 2\n1\n";
    run_scene_with("corrupt", &gmsh_mesh("bad.msh", "inlet = [\"inlet\"]"), &[("bad.msh", truncated)], &[]).refused_scene("mesh.file", "bad.msh");
}

#[test]
fn gmsh_group_the_mesh_lacks() {
    expect_error("group", &gmsh_mesh(&dfg_mesh(), "inlet = [\"inlet\"]\noutlet = [\"outlet\"]\nwall = [\"wall\"]\nobstacle = [\"cylindre\"]"), "mesh.file", "`cylindre`");
}

#[test]
fn channel_without_its_cell_count() {
    expect_error("nx", &GOOD.replace("nx = 10\n", ""), "mesh.nx", "needs nx");
}

#[test]
fn zero_output_interval() {
    expect_error("interval", &format!("{GOOD}\n[output]\ninterval = 0\n"), "output.interval", "at least 1");
}

#[test]
fn missing_scene_file() {
    let dir = scratch("bad-noscene");
    let scene = dir.join("absent.toml");
    let out = dir.join("out");
    let o = Command::new(BIN).args(["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap()]).output().unwrap();
    Outcome { code: o.status.code(), stderr: String::from_utf8_lossy(&o.stderr).to_string(), scene: scene.clone(), out, dir }.refused(&scene, "cannot read the scene", "No such file");
}

#[test]
fn unwritable_output_folder() {
    let o = run_scene("unwritable", GOOD, &[]);
    std::fs::remove_dir_all(&o.out).unwrap();
    // A regular file where a parent folder should be: no user, root included, can create it.
    let blocker = o.dir.join("blocker");
    std::fs::write(&blocker, "").unwrap();
    let target = blocker.join("out");
    let r = Command::new(BIN).args(["run", o.scene.to_str().unwrap(), "--backend", "cpu", "--out", target.to_str().unwrap()]).output().unwrap();
    Outcome { code: r.status.code(), stderr: String::from_utf8_lossy(&r.stderr).to_string(), out: target.clone(), ..o }.refused(&target, "cannot create the output folder", "");
}

#[test]
fn existing_output_folder_without_overwrite() {
    let o = run_scene("exists", GOOD, &[]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let before: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&o.out).unwrap().map(|e| e.unwrap().path()).map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect();
    let r = Command::new(BIN).args(["run", o.scene.to_str().unwrap(), "--backend", "cpu", "--out", o.out.to_str().unwrap(), "--steps", "5"]).output().unwrap();
    let e = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{e}");
    assert!(e.contains(&o.out.display().to_string()) && e.contains("--overwrite"), "{e}");
    let after: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&o.out).unwrap().map(|e| e.unwrap().path()).map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect();
    assert_eq!(before, after, "the refused run changed the folder");
    std::fs::remove_dir_all(&o.dir).unwrap();
}

#[test]
fn resume_file_of_another_scene() {
    let o = run_scene("resume", GOOD, &["--checkpoint-every", "1"]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let ck = o.out.join("bad_step000000003.ckpt");
    assert!(ck.exists());
    let other = o.dir.join("other.toml");
    std::fs::write(&other, GOOD.replace("u_max = 0.04", "u_max = 0.05")).unwrap();
    let target = o.dir.join("out2");
    let r = Command::new(BIN).args(["run", other.to_str().unwrap(), "--backend", "cpu", "--out", target.to_str().unwrap(), "--resume", ck.to_str().unwrap()]).output().unwrap();
    Outcome { code: r.status.code(), stderr: String::from_utf8_lossy(&r.stderr).to_string(), out: target, ..o }.refused(&ck, "belongs to the scene", "other.toml");
}

#[test]
fn resume_file_that_is_not_a_checkpoint() {
    let o = run_scene("notckpt", GOOD, &[]);
    std::fs::remove_dir_all(&o.out).unwrap();
    let fake = o.dir.join("fake.ckpt");
    std::fs::write(&fake, "not a checkpoint").unwrap();
    let r = Command::new(BIN).args(["run", o.scene.to_str().unwrap(), "--backend", "cpu", "--out", o.out.to_str().unwrap(), "--resume", fake.to_str().unwrap()]).output().unwrap();
    Outcome { code: r.status.code(), stderr: String::from_utf8_lossy(&r.stderr).to_string(), ..o }.refused(&fake, "not a pipeflow checkpoint", "");
}

#[test]
fn a_mesh_too_coarse_for_the_particles_is_warned_about_naming_h_and_r() {
    let coarse = GOOD.to_string() + "\n[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = 2000.0\n";
    let o = run_scene("coarse", &coarse, &["--steps", "1"]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let w = &o.stderr;
    assert!(
        w.contains("warning:")
            && w.contains(&o.scene.display().to_string())
            && w.contains("key `mesh`")
            && w.contains("too coarse")
            && w.contains("R/2")
            && w.contains("h = 7.071e-2 m")
            && w.contains("R = 2.000e-2 m"),
        "{w}"
    );
    let fine = run_scene("fine", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = 2000.0\n"), &["--steps", "1"]);
    assert!(!fine.stderr.contains("warning:"), "{}", fine.stderr);
    std::fs::remove_dir_all(&o.dir).unwrap();
    std::fs::remove_dir_all(&fine.dir).unwrap();
}

#[test]
fn every_shipped_scene_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let scene = Scene::load(&p).unwrap_or_else(|e| panic!("{e}"));
            // Shipped defaults lie inside the measured stable, accurate region: no warnings.
            assert!(scene.warnings.is_empty(), "{}: {:?}", p.display(), scene.warnings);
            if p.ends_with("pipe-10k.toml") {
                // Issue 5's scale case: 10,000 disks at an area fraction of 0.2, h = R/3.
                let ps = &scene.problem.particles;
                let (lo, hi) = scene.problem.mesh.bounds();
                let fraction = ps.iter().map(|q| std::f64::consts::PI * q.radius * q.radius).sum::<f64>() / ((hi[0] - lo[0]) * (hi[1] - lo[1]));
                assert_eq!(ps.len(), 10_000);
                assert!((fraction - 0.2).abs() < 0.01, "area fraction {fraction}");
                assert_eq!(scene.problem.mesh.triangles.len(), 2 * 2940 * 480);
            }
            n += 1;
        }
    }
    assert!(n >= 3);
}

#[test]
fn a_penalty_outside_the_accurate_region_is_warned_about() {
    let obstacle = "\n[[obstacles]]\ncenter = [0.5, 0.1]\nradius = 0.05\n";
    for (eps, says) in [("1.0e-2", "not rigid to 1%"), ("1.0e-9", "round-off dominates")] {
        let o = run_scene("eps-warning", &format!("{GOOD}{obstacle}\n[penalty]\nepsilon = {eps}\n"), &["--steps", "1"]);
        assert_eq!(o.code, Some(0), "{}", o.stderr);
        assert!(o.stderr.contains("warning:") && o.stderr.contains("key `penalty.epsilon`") && o.stderr.contains(says), "{}", o.stderr);
        std::fs::remove_dir_all(&o.dir).unwrap();
    }
}

/// Steady marching below the f32 change floor can never end on the GPU: `--backend gpu` refuses
/// it before opening an adapter (so this needs none), naming the key.
#[test]
fn gpu_steady_march_below_the_f32_change_floor() {
    let text = GOOD.replace("mode = \"transient\"\ndt = 0.01\nsteps = 3", "mode = \"steady\"\nsteady_method = \"march\"\nsteady_tol = 1.0e-10\ndt = 0.5");
    run_scene("march-floor", &text, &["--backend", "gpu"]).refused_scene("time.steady_tol", "f32");
}

#[test]
fn arrays_longer_or_shorter_than_their_meaning() {
    expect_error("long-centre", &format!("{GOOD}\n[[obstacles]]\ncenter = [0.3, 0.1, 5.0]\nradius = 0.05\n"), "obstacles.center", "exactly 2 numbers");
    expect_error("long-gravity", &GOOD.replace("viscosity = 1.0e-3", "viscosity = 1.0e-3\ngravity = [0.0, -9.81, nan]"), "fluid.gravity", "exactly 2 numbers");
    expect_error("short-velocity", &with_particles("[[particles]]\ncenter = [0.5, 0.1]\nradius = 0.02\ndensity = 2000.0\nvelocity = [1.0]\n"), "particles.velocity", "exactly 2 numbers");
    expect_error(
        "long-region",
        &with_particles("[[particle_sets]]\ncount = 5\nradius = 0.02\ndensity = 2000.0\nseed = 1\nregion = [0.0, 0.0, 1.0, 0.2, 3.0]\n"),
        "particle_sets.region",
        "exactly 4 numbers",
    );
    expect_error("long-radius", &with_particles("[[particle_sets]]\ncount = 5\nradius = [0.01, 0.02, 0.03]\ndensity = 2000.0\nseed = 1\n"), "particle_sets[0].radius", "[min, max]");
    expect_error("short-probes", &format!("{GOOD}\n[forces]\nreference_velocity = 1.0\nreference_length = 0.1\npressure_probes = [[0.1, 0.1]]\n"), "forces.pressure_probes", "exactly 2 points");
}

#[test]
fn values_outside_their_documented_range() {
    expect_error("ramp-inf", &GOOD.replace("u_max = 0.04", "u_max = 0.04\nramp_time = inf"), "inlet.ramp_time", "zero or positive");
    expect_error("safety-inf", &format!("{GOOD}\n[contact]\nsafety = inf\n"), "contact.safety", "at most 10");
    expect_error("count-0", &with_particles("[[particle_sets]]\ncount = 0\nradius = 0.02\ndensity = 2000.0\nseed = 1\n"), "particle_sets[0].count", "at least 1");
    expect_error("tstart-huge", &GOOD.replace("steps = 3", "t_start = 1e300\nsteps = 3"), "time.t_start", "got 1e300");
    expect_error("dt-against-tstart", &GOOD.replace("steps = 3", "t_start = 1e8\nsteps = 3"), "time.dt", "clock to advance");
    expect_error("density-huge", &GOOD.replace("density = 1000.0", "density = 1e300"), "fluid.density", "[1e-6, 1e6]");
    expect_error("viscosity-huge", &GOOD.replace("viscosity = 1.0e-3", "viscosity = 1e300"), "fluid.viscosity", "got 1e300");
    expect_error("dt-tiny", &GOOD.replace("dt = 0.01", "dt = 1e-300"), "time.dt", "got 1e-300");
    expect_error("epsilon-tiny", &format!("{GOOD}\n[penalty]\nepsilon = 1e-300\n"), "penalty.epsilon", "got 1e-300");
    expect_error("steps-from-t-end", &GOOD.replace("dt = 0.01\nsteps = 3", "dt = 1e-8\nt_end = 1e3"), "time.t_end", "steps");
}

#[test]
fn an_empty_folder_name_and_a_missing_time_table_name_their_key() {
    expect_error("folder", &format!("{GOOD}\n[output]\nfolder = \"\"\n"), "output.folder", "empty");
    let no_time = GOOD.split("[time]").next().unwrap().to_string();
    let o = run_scene("no-time", &no_time, &[]);
    assert!(o.stderr.contains("no [time] table") && !o.stderr.contains("key `mesh`"), "{}", o.stderr);
    o.refused_scene("[time]", "required");
}
