//! The VTU and VTP files as a real VTK reader sees them (the `vtk` Python package's XML
//! readers): binary (zlib, base64) and ASCII files of one run hold the same mesh and fields.
//! CI installs the package (.ci/run); elsewhere the test skips with a message where it is absent.

mod common;

use common::{on_ci, scratch};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

const READ: &str = r#"
import json, sys
from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader, vtkXMLPolyDataReader
from vtkmodules.util.numpy_support import vtk_to_numpy
out = {}
for kind, path in zip(sys.argv[1::2], sys.argv[2::2]):
    r = vtkXMLUnstructuredGridReader() if kind == "vtu" else vtkXMLPolyDataReader()
    r.SetFileName(path)
    r.Update()
    if r.GetErrorCode() != 0:
        sys.exit(f"{path}: VTK error {r.GetErrorCode()}")
    g = r.GetOutput()
    pd = g.GetPointData()
    arrays = {pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)).ravel().tolist() for i in range(pd.GetNumberOfArrays())}
    cells = [g.GetCellType(i) for i in range(g.GetNumberOfCells())] if kind == "vtu" else []
    out[path] = {"points": vtk_to_numpy(g.GetPoints().GetData()).ravel().tolist(), "cells": cells, "arrays": arrays}
print(json.dumps(out))
"#;

fn vtk_available() -> bool {
    Command::new("python3").args(["-c", "import vtkmodules.vtkIOXML, numpy"]).output().is_ok_and(|o| o.status.success())
}

fn run(scene: &Path, out: &Path) {
    let o = Command::new(BIN).args(["run", scene.to_str().unwrap(), "--backend", "cpu", "--out", out.to_str().unwrap(), "--steps", "2"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn vtk_reads_binary_and_ascii_outputs_alike() {
    if !vtk_available() {
        assert!(!on_ci(), "CI must have the vtk Python package (.ci/run installs it)");
        eprintln!("SKIPPED: the vtk Python package is not installed (python3 -m pip install vtk)");
        return;
    }
    let dir = scratch("vtk-reader");
    let text = include_str!("scenes/falling-disk-forces.toml").replace("kinds = [\"particles\", \"forces\"]", "kinds = [\"vtu\", \"particles\"]");
    let binary = dir.join("binary.toml");
    std::fs::write(&binary, &text).unwrap();
    let ascii = dir.join("ascii.toml");
    std::fs::write(&ascii, text.replace("interval = 2", "interval = 2\nvtk_encoding = \"ascii\"")).unwrap();
    run(&binary, &dir.join("b"));
    run(&ascii, &dir.join("a"));
    let files = [("vtu", "b/binary_000002.vtu"), ("vtu", "a/ascii_000002.vtu"), ("vtp", "b/binary_particles_000002.vtp"), ("vtp", "a/ascii_particles_000002.vtp")];
    let bin_text = std::fs::read_to_string(dir.join(files[0].1)).unwrap();
    assert!(bin_text.contains("format=\"binary\"") && bin_text.contains("vtkZLibDataCompressor"));
    let mut args = vec!["-c".to_string(), READ.to_string()];
    for (kind, f) in files {
        args.extend([kind.to_string(), dir.join(f).display().to_string()]);
    }
    let o = Command::new("python3").args(&args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let get = |f: &str| &v[dir.join(f).display().to_string()];
    for pair in [[files[0].1, files[1].1], [files[2].1, files[3].1]] {
        let (b, a) = (get(pair[0]), get(pair[1]));
        assert_eq!(b["cells"], a["cells"], "{pair:?}");
        let numbers = |x: &serde_json::Value| x.as_array().unwrap().iter().map(|n| n.as_f64().unwrap()).collect::<Vec<f64>>();
        let (pb, pa) = (numbers(&b["points"]), numbers(&a["points"]));
        assert!(!pb.is_empty() && pb.len() == pa.len(), "{pair:?}");
        let names: Vec<&String> = b["arrays"].as_object().unwrap().keys().collect();
        assert!(names.len() >= 2, "{pair:?}: arrays {names:?}");
        for name in names {
            let (xb, xa) = (numbers(&b["arrays"][name]), numbers(&a["arrays"][name]));
            assert_eq!(xb.len(), xa.len(), "{pair:?} {name}");
            // ASCII keeps 11 significant digits: the binary values agree to that.
            let worst = xb.iter().zip(&xa).map(|(x, y)| (x - y).abs() / x.abs().max(1e-300)).fold(0.0, pipeflow::compare::nan_max);
            assert!(worst <= 1e-9 || xb.iter().zip(&xa).all(|(x, y)| (x - y).abs() <= 1e-12), "{pair:?} {name}: {worst:.2e}");
        }
    }
    // VTK's quadratic triangle, type 22, for every cell.
    assert!(get(files[0].1)["cells"].as_array().unwrap().iter().all(|c| c == 22));
    std::fs::remove_dir_all(&dir).unwrap();
}
