//! `bench kernels` runs at tiny sizes and writes well-formed JSON with the documented keys.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_pipeflow");

fn bench_json(backend: &str) -> Option<serde_json::Value> {
    let out = Command::new(BIN).args(["bench", "kernels", "--backend", backend, "--small", "--repeats", "1", "--json"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        if backend == "gpu" && !std::env::var("CI").is_ok_and(|v| v == "true") && stderr.contains("no adapter fits") {
            eprintln!("\n!!!!! SKIPPING GPU BENCH TEST: {stderr} !!!!!\n");
            return None;
        }
        panic!("bench kernels --backend {backend} failed: {stderr}");
    }
    Some(serde_json::from_slice(&out.stdout).expect("well-formed JSON"))
}

fn check(v: &serde_json::Value, expected: &[&str]) {
    assert!(v["device"].is_string());
    let copy = v["copy_gbps"].as_f64().unwrap();
    assert!(copy > 0.0 && copy.is_finite());
    let kernels = v["kernels"].as_array().unwrap();
    for name in expected {
        let rows: Vec<_> = kernels.iter().filter(|k| k["name"] == *name).collect();
        assert_eq!(rows.len(), 3, "{name}: {} sizes", rows.len());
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
    check(&v, &["spmv", "dot", "axpy", "assembly", "characteristics", "broad_phase", "contact_iteration"]);
}

#[test]
fn gpu_kernel_bench_writes_its_json() {
    let Some(v) = bench_json("gpu") else { return };
    assert_eq!(v["backend"], "gpu");
    check(&v, &["spmv", "dot", "axpy", "assembly", "pcg_iteration", "characteristics"]);
}
