//! Every WGSL kernel parses and validates with naga, as the device compiles it (with the
//! snippets it is compiled after): a shader error fails here without a GPU.

use pipeflow::gpu::kernels::{F64_SHADERS, SHADERS};
use std::path::Path;

/// Files compiled in front of others rather than on their own.
const SNIPPETS: [&str; 4] = ["contact_common.wgsl", "grid_common.wgsl", "moments_common.wgsl", "p2_common.wgsl"];

#[test]
fn every_shader_validates_with_naga() {
    let plain = SHADERS.iter().map(|s| (s, naga::valid::Capabilities::default()));
    for (&(file, src, entries), caps) in plain.chain(F64_SHADERS.iter().map(|s| (s, naga::valid::Capabilities::FLOAT64))) {
        let module = naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{file}.wgsl: {}", e.emit_to_string(src)));
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps);
        v.validate(&module).unwrap_or_else(|e| panic!("{file}.wgsl: {}", e.emit_to_string(src)));
        let found: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
        for entry in entries {
            assert!(found.contains(entry), "{file}.wgsl has no entry point `{entry}` (found {found:?})");
        }
        assert_eq!(found.len(), entries.len(), "{file}.wgsl: entry points {found:?}, the pipelines {entries:?}");
    }
}

#[test]
fn every_file_in_shaders_is_compiled() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).filter(|n| n.ends_with(".wgsl")).collect();
    on_disk.sort();
    let mut known: Vec<String> = SHADERS.iter().chain(&F64_SHADERS).map(|(f, _, _)| format!("{f}.wgsl")).chain(SNIPPETS.iter().map(|s| s.to_string())).collect();
    known.sort();
    assert_eq!(on_disk, known);
}
