//! Bad scene input: one test per class, each asserting that the error names the file, the key
//! and the problem, and that nothing runs.

use pipeflow::scene::Scene;
use std::path::Path;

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

fn load(text: &str) -> Result<Scene, String> {
    Scene::from_str(text, Path::new("cases/bad.toml")).map_err(|e| e.to_string())
}

fn expect_error(text: &str, key: &str, problem: &str) {
    let e = load(text).err().unwrap_or_else(|| panic!("scene with bad `{key}` was accepted"));
    assert!(e.starts_with("cases/bad.toml:"), "no file in: {e}");
    assert!(e.contains(key), "no key `{key}` in: {e}");
    assert!(e.contains(problem), "no `{problem}` in: {e}");
}

#[test]
fn the_good_scene_loads() {
    let s = load(GOOD).unwrap();
    assert_eq!(s.problem.mesh.triangles.len(), 80);
}

#[test]
fn malformed_toml_names_the_line() {
    expect_error(&GOOD.replace("nx = 10", "nx = = 10"), "line 6, key `mesh.nx`", "");
}

#[test]
fn unknown_key_is_rejected() {
    expect_error(&GOOD.replace("viscosity = 1.0e-3", "viscosity = 1.0e-3\nviscosty = 2.0"), "key `fluid.viscosty`", "unknown field");
}

#[test]
fn missing_key_is_rejected() {
    expect_error(&GOOD.replace("density = 1000.0\n", ""), "key `fluid`", "missing field `density`");
}

#[test]
fn wrong_type_is_rejected() {
    expect_error(&GOOD.replace("nx = 10", "nx = \"ten\""), "key `mesh.nx`", "invalid type");
}

#[test]
fn non_positive_values_are_rejected() {
    expect_error(&GOOD.replace("density = 1000.0", "density = 0.0"), "fluid.density", "positive");
    expect_error(&GOOD.replace("viscosity = 1.0e-3", "viscosity = -1.0"), "fluid.viscosity", "positive");
    expect_error(&GOOD.replace("dt = 0.01", "dt = -0.01"), "time.dt", "positive");
    expect_error(&format!("{GOOD}\n[penalty]\nepsilon = 0.0\n"), "penalty.epsilon", "positive");
}

#[test]
fn obstacle_with_bad_radius_or_outside_is_rejected() {
    expect_error(&format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.1]\nradius = 0.0\n"), "obstacles[0].radius", "positive");
    expect_error(&format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.18]\nradius = 0.05\n"), "obstacles[0].center", "leaves the domain");
}

#[test]
fn overlapping_obstacles_are_rejected() {
    expect_error(&format!("{GOOD}\n[[obstacles]]\ncenter = [0.5, 0.1]\nradius = 0.05\n[[obstacles]]\ncenter = [0.55, 0.1]\nradius = 0.05\n"), "obstacles[1].center", "overlaps obstacles[0]");
}

#[test]
fn transient_needs_one_end() {
    expect_error(&GOOD.replace("steps = 3", ""), "time.t_end", "needs");
    expect_error(&GOOD.replace("steps = 3", "steps = 3\nt_end = 1.0"), "time.steps", "not both");
}

#[test]
fn channel_needs_its_sizes() {
    expect_error(&GOOD.replace("nx = 10\n", ""), "mesh.nx", "needs nx");
    expect_error(&GOOD.replace("nx = 10", "nx = 0"), "mesh.nx", "at least 1");
}

#[test]
fn inlet_must_match_the_mesh() {
    expect_error(&GOOD.replace("[inlet]\nu_max = 0.04\n", ""), "inlet", "no [inlet] table");
}

#[test]
fn missing_gmsh_file_is_rejected() {
    let text = GOOD.replace("kind = \"channel\"\nlength = 1.0\nheight = 0.2\nnx = 10\nny = 4", "kind = \"gmsh\"\nfile = \"meshes/none.msh\"\n[mesh.groups]\ninlet = [\"inlet\"]");
    expect_error(&text, "mesh.file", "no such file");
}

#[test]
fn gmsh_group_the_mesh_lacks_is_rejected() {
    let dir = env!("CARGO_MANIFEST_DIR");
    let text = GOOD.replace(
        "kind = \"channel\"\nlength = 1.0\nheight = 0.2\nnx = 10\nny = 4",
        "kind = \"gmsh\"\nfile = \"meshes/dfg-L1.msh\"\n[mesh.groups]\ninlet = [\"inlet\"]\noutlet = [\"outlet\"]\nwall = [\"wall\"]\nobstacle = [\"cylindre\"]",
    );
    let e = Scene::from_str(&text, &Path::new(dir).join("cases/bad.toml")).err().unwrap().to_string();
    assert!(e.contains("mesh.file") && e.contains("`cylindre`") && e.contains("not in the mesh"), "{e}");
}

#[test]
fn corrupt_gmsh_file_is_rejected() {
    let dir = std::env::temp_dir().join(format!("pipeflow-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("bad.msh"), "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 2 1 2\n2 1 0 2\n1\n").unwrap();
    let text = GOOD.replace("kind = \"channel\"\nlength = 1.0\nheight = 0.2\nnx = 10\nny = 4", "kind = \"gmsh\"\nfile = \"bad.msh\"\n[mesh.groups]\ninlet = [\"inlet\"]");
    let e = Scene::from_str(&text, &dir.join("scene.toml")).err().unwrap().to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(e.contains("mesh.file") && e.contains("bad.msh"), "{e}");
}

#[test]
fn zero_output_interval_is_rejected() {
    expect_error(&format!("{GOOD}\n[output]\ninterval = 0\n"), "output.interval", "at least 1");
}

#[test]
fn every_shipped_scene_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            Scene::load(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3);
}
