//! Every `bench` mode runs at tiny sizes and writes well-formed JSON with the documented keys.

mod common;

use common::on_ci;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

fn bench_json(backend: &str) -> Option<serde_json::Value> {
    let out = Command::new(BIN).args(["bench", "kernels", "--backend", backend, "--small", "--repeats", "1", "--json"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        if backend == "gpu" && !on_ci() && stderr.contains("no adapter fits") {
            eprintln!("\n!!!!! SKIPPING GPU BENCH TEST: {stderr} !!!!!\n");
            return None;
        }
        panic!("bench kernels --backend {backend} failed: {stderr}");
    }
    Some(serde_json::from_slice(&out.stdout).expect("well-formed JSON"))
}

/// A bench mode that needs an adapter, as JSON; None (loudly) where there is none off CI.
fn device_bench_json(args: &[&str]) -> Option<serde_json::Value> {
    let out = Command::new(BIN).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() && !on_ci() && stderr.contains("no adapter fits") {
        eprintln!("\n!!!!! SKIPPING GPU BENCH TEST ({}): {stderr} !!!!!\n", args.join(" "));
        return None;
    }
    assert!(out.status.success(), "{}: {stderr}", args.join(" "));
    Some(serde_json::from_slice(&out.stdout).expect("well-formed JSON"))
}

/// Each of `expected` at the bench's three sizes.
fn check(v: &serde_json::Value, expected: &[&str]) {
    check_sizes(v, expected, 3);
}

fn check_sizes(v: &serde_json::Value, expected: &[&str], sizes: usize) {
    assert!(v["device"].is_string());
    let copy = v["copy_gbps"].as_f64().unwrap();
    assert!(copy > 0.0 && copy.is_finite());
    let kernels = v["kernels"].as_array().unwrap();
    for name in expected {
        let rows: Vec<_> = kernels.iter().filter(|k| k["name"] == *name).collect();
        assert_eq!(rows.len(), sizes, "{name}: {} sizes", rows.len());
        for k in rows {
            for key in ["median_s", "bytes", "gbps", "fraction_of_copy"] {
                let x = k[key].as_f64().unwrap_or_else(|| panic!("{name}.{key} missing"));
                assert!(x > 0.0 && x.is_finite(), "{name}.{key} = {x}");
            }
            assert!(k["size"].as_u64().unwrap() > 0);
        }
    }
}

#[test]
fn cpu_kernel_bench_writes_its_json() {
    let v = bench_json("cpu").unwrap();
    assert_eq!(v["backend"], "cpu");
    check(&v, &["spmv", "dot", "axpy", "assembly", "characteristics", "rigid_extraction", "broad_phase", "contact_iteration"]);
}

#[test]
fn gpu_kernel_bench_writes_its_json() {
    let Some(v) = bench_json("gpu") else { return };
    assert_eq!(v["backend"], "gpu");
    check(&v, &["spmv", "dot", "axpy", "scan", "pcg_iteration", "laplacian_vcycle", "laplacian_setup", "characteristics", "rigid_extraction", "broad_phase"]);
    // The f64 kernels where the device has SHADER_F64 (CI's software adapter has).
    let kernels = v["kernels"].as_array().unwrap();
    let f64_rows = ["refine_residual (f64)", "penalized_assembly (f64)", "history_load (f64)", "cover (f64)"];
    match kernels.iter().any(|k| k["name"] == f64_rows[0]) {
        // The block setup (with the inverses and through the band factors), the band columns'
        // table and both applications of its blocks at one size (pipe-100's physics).
        true => {
            check(&v, &f64_rows);
            check_sizes(&v, &["cluster_setup (f64)", "cluster_setup_band (f64)", "column_tables", "block_jacobi", "block_band_sweeps"], 1);
        }
        false => assert!(!on_ci(), "CI's software adapter has SHADER_F64"),
    }
    assert!(v["timing"].as_str().unwrap().contains("time"), "{}", v["timing"]);
}

#[test]
fn scale_bench_writes_its_json_with_slopes() {
    let out = Command::new(BIN).args(["bench", "scale", "--small", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for series in ["contact", "full_step", "host_share"] {
        let points = v[series].as_array().unwrap();
        assert!(points.len() >= 2);
        let slopes = v[format!("{series}_slopes")].as_object().unwrap();
        assert!(!slopes.is_empty());
        assert!(slopes.values().all(|s| s.as_f64().is_some_and(f64::is_finite)), "{slopes:?}");
    }
    assert!(v["contact_slopes"]["broad_phase"].as_f64().is_some());
    // The device covers the particles: the host's share is its export, its listing and, through
    // the band factors, the sorted rows the device makes the columns for.
    for p in v["host_share"].as_array().unwrap() {
        let stages: Vec<&String> = p["seconds"].as_object().unwrap().keys().collect();
        assert_eq!(stages, ["band_rows", "block_listing", "export"], "host share stages: {}", v["host_share"]);
        assert!(stages.iter().all(|s| p["seconds"][s.as_str()].as_f64().is_some_and(|s| s > 0.0)), "host share: {p}");
    }
}

#[test]
fn scale_bench_runs_only_the_series_asked_for() {
    let out = Command::new(BIN).args(["bench", "scale", "--small", "--series", "contact", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["contact"].as_array().unwrap().len(), 3, "{}", v["contact"]);
    for series in ["full_step", "host_share", "gpu_contact", "gpu_full_step"] {
        assert!(v[series].as_array().unwrap().is_empty(), "{series}: {}", v[series]);
    }
    // The small series' counts (100, 400, 1,600) hold one point from 1,000 on: no slope there.
    assert!(v["contact_slopes_from_1000"].as_object().unwrap().is_empty());
    let bad = Command::new(BIN).args(["bench", "scale", "--series", "contacts"]).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("contacts"));
}

#[test]
fn scale_bench_times_full_steps_on_the_device_too() {
    let Some(v) = device_bench_json(&["bench", "scale", "--small", "--gpu", "--json"]) else { return };
    for series in ["gpu_contact", "gpu_full_step"] {
        let points = v[series].as_array().unwrap();
        assert!(points.len() >= 2, "{series}");
        assert!(v[format!("{series}_slopes")].as_object().unwrap().values().all(|s| s.as_f64().is_some_and(f64::is_finite)), "{series}");
    }
    let first = &v["gpu_full_step"][0];
    assert!(first["unknowns"].as_u64().unwrap() > 1000 && first["seconds"]["solve"].as_f64().unwrap() > 0.0, "{first}");
    // Device memory as wgpu counts its allocations: at least the f64 iterate, growing with the scene.
    let peak = |p: &serde_json::Value| p["device_peak_bytes"].as_u64().unwrap_or(0);
    let points = v["gpu_full_step"].as_array().unwrap();
    assert!(peak(first) > 8 * first["unknowns"].as_u64().unwrap(), "{first}");
    assert!(peak(&points[1]) > peak(first), "{points:?}");
}

#[test]
fn solver_bench_writes_its_json() {
    let Some(v) = device_bench_json(&["bench", "solver", "--small", "--json"]) else { return };
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        assert!(r["iterations"].as_u64().unwrap() > 0);
        assert!(r["true_relative_residual"].as_f64().unwrap().is_finite());
    }
    // With f64 refinement the block-Jacobi solve reaches the tolerance at eps = 1e-2.
    assert_eq!(rows[2]["converged"], true, "{rows:?}");
    let uzawa = v["uzawa"].as_array().unwrap();
    assert_eq!(uzawa.len(), 1);
    assert!(uzawa[0]["outer_iterations"].as_u64().unwrap() > 0 && uzawa[0]["u_rel_l2_vs_cpu"].as_f64().unwrap() < 1e-6, "{uzawa:?}");
    let particles = v["particle_uzawa"].as_array().unwrap();
    assert_eq!(particles.len(), 1);
    assert!(particles[0]["failure"].is_null() && particles[0]["u_rel_l2_vs_cpu"].as_f64().unwrap() < 1e-4 && particles[0]["gpu_relative_residual"].as_f64().unwrap() <= 1e-8, "{particles:?}");
    // The Laplacian table: a structured channel and a Gmsh mesh, each solved with the V-cycle
    // in fewer iterations than with Jacobi.
    let laplacian = v["laplacian"].as_array().unwrap();
    assert_eq!(laplacian.len(), 2);
    for l in laplacian {
        let tol = v["laplacian_tolerance"].as_f64().unwrap();
        assert!(l["levels"].as_u64().unwrap() >= 2 && l["vcycle_relative_residual"].as_f64().unwrap() <= tol, "{l}");
        assert!(l["vcycle2_relative_residual"].as_f64().unwrap() <= tol, "{l}");
        assert!(l["vcycle_iterations"].as_u64().unwrap() < l["jacobi_iterations"].as_u64().unwrap(), "{l}");
    }
}

#[test]
fn skips_bench_writes_its_json() {
    let out = Command::new(BIN).args(["bench", "skips", "--small", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let skips = v["skips"].as_array().unwrap();
    assert_eq!(skips.len(), 5);
    for s in skips {
        for key in ["with_s", "without_s", "ratio"] {
            let x = s[key].as_f64().unwrap();
            assert!(x > 0.0 && x.is_finite(), "{s}");
        }
    }
}

#[test]
fn stability_bench_writes_its_json() {
    let out = Command::new(BIN).args(["bench", "stability", "--small", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    for r in runs {
        assert!(r["completed"].is_boolean() && r["stable"].is_boolean() && r["accurate"].is_boolean());
        // Where it completed, the contact kept the disks apart (measured: 1.9e-7 R at most).
        let overlap = r["max_overlap_over_r"].as_f64().unwrap();
        assert!(overlap.is_finite() && (r["completed"] == false || overlap <= 1e-5), "{r}");
    }
    // The baseline (the shipped scenes' settings) is stable and accurate.
    assert_eq!(runs[0]["stable"], true);
    assert_eq!(runs[0]["accurate"], true);
}

#[test]
fn stability_bench_runs_each_setting_on_both_backends() {
    let Some(v) = device_bench_json(&["bench", "stability", "--small", "--gpu", "--json"]) else { return };
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 8);
    for pair in runs.chunks(2) {
        assert_eq!(pair[0]["setting"], pair[1]["setting"]);
        assert_eq!(pair[0]["backend"], "cpu");
        assert!(pair[1]["backend"].as_str().unwrap().starts_with("gpu ("), "{}", pair[1]["backend"]);
        for r in pair {
            // Each run completes or stops with a message; nothing non-finite is reported.
            assert!(r["completed"] == true || r["error"].as_str().is_some_and(|e| e.contains("step ")), "{r}");
            // Where it completed, the contact kept the disks apart (lavapipe: 8.4e-8 R at most).
            assert!(r["max_overlap_over_r"].as_f64().is_some_and(|o| o.is_finite() && (r["completed"] == false || o <= 1e-5)), "{r}");
        }
    }
    assert_eq!((&runs[1]["stable"], &runs[1]["accurate"]), (&serde_json::Value::Bool(true), &serde_json::Value::Bool(true)), "the baseline on the GPU: {}", runs[1]);
}

#[test]
fn accuracy_bench_runs_the_settling_points_on_both_backends() {
    let dir = std::env::temp_dir().join(format!("pipeflow-accuracy-gpu-{}", std::process::id()));
    let Some(v) = device_bench_json(&["bench", "accuracy", "settling", "--small", "--gpu", "--json", "--out", dir.to_str().unwrap()]) else { return };
    let points = v["points"].as_array().unwrap();
    let backends: Vec<&str> = points.iter().map(|p| p["backend"].as_str().unwrap()).collect();
    assert_eq!(backends, ["cpu", "gpu"]);
    assert!(points.iter().all(|p| p["error"].as_f64().is_some_and(f64::is_finite) && p["wall_s"].as_f64().unwrap() > 0.0), "{points:?}");
    assert!(v["gpu_adapter"].is_string());
    assert!(std::fs::read_to_string(dir.join("accuracy.csv")).unwrap().starts_with("case,backend,setting"));
}

#[test]
fn accuracy_bench_writes_csv_png_and_json() {
    for case in ["free-rotation", "settling"] {
        let dir = std::env::temp_dir().join(format!("pipeflow-accuracy-{case}-{}", std::process::id()));
        let out = Command::new(BIN).args(["bench", "accuracy", case, "--small", "--json", "--out", dir.to_str().unwrap()]).output().unwrap();
        assert!(out.status.success(), "{case}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let points = v["points"].as_array().unwrap();
        assert!(!points.is_empty() && points.iter().all(|p| p["case"] == case) && points.iter().any(|p| p["pareto"] == true), "{case}");
        assert!(points.iter().all(|p| p["error"].as_f64().is_some_and(|e| e.is_finite()) && p["wall_s"].as_f64().unwrap() > 0.0), "{case}: {points:?}");
        assert_eq!(v["cheapest"].as_array().unwrap().len(), 3);
        let csv = std::fs::read_to_string(dir.join("accuracy.csv")).unwrap();
        assert_eq!(csv.lines().count(), points.len() + 1);
        let png = std::fs::File::open(dir.join("accuracy.png")).unwrap();
        png::Decoder::new(std::io::BufReader::new(png)).read_info().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
