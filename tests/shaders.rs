//! Every WGSL kernel parses and validates with naga: a shader error fails here without a GPU.

use std::path::Path;

#[test]
fn every_shader_validates_with_naga() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut names = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "wgsl") {
            continue;
        }
        let src = std::fs::read_to_string(&p).unwrap();
        let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("{}: {}", p.display(), e.emit_to_string(&src)));
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::default());
        v.validate(&module).unwrap_or_else(|e| panic!("{}: {}", p.display(), e.emit_to_string(&src)));
        assert!(!module.entry_points.is_empty(), "{} has no entry point", p.display());
        names.push(p.file_name().unwrap().to_string_lossy().to_string());
    }
    names.sort();
    assert_eq!(names, ["assembly.wgsl", "blas.wgsl", "bodies.wgsl", "broad_phase.wgsl", "characteristics.wgsl", "contact.wgsl", "pcg.wgsl", "precond.wgsl", "reduce.wgsl", "scan.wgsl", "spmv.wgsl"]);
}
