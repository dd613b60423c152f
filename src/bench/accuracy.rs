//! `pipeflow bench accuracy`: run time against error. Each case is swept over mesh size and ε,
//! and over the solver tolerance (DFG) or Δt (settling); each point gives its error against the
//! reference and its wall time on the CPU reference and, with `--gpu`, the DFG and settling
//! points on the GPU too (free rotation, a Stokes shear solve with a particle, is CPU only). The
//! sweep is written as CSV and as a log–log PNG with the Pareto front ringed, and the cheapest
//! setting reaching 10%, 1% and 0.1% is printed.

use crate::gpu::{AdapterChoice, Gpu};
use crate::output::{write_atomic, write_loglog_plot, PlotPoint};
use crate::scene::Scene;
use crate::validate::{cases_dir, dfg, rotation, settling};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct AccuracyPoint {
    pub case: String,
    pub setting: String,
    /// "cpu", or "gpu" (the adapter is in the report).
    pub backend: String,
    pub dofs: usize,
    pub error: f64,
    pub wall_s: f64,
    pub pareto: bool,
}

#[derive(Debug, Serialize)]
pub struct Cheapest {
    pub case: String,
    pub target: f64,
    /// The fastest setting with error ≤ target, if any reached it.
    pub setting: Option<String>,
    pub wall_s: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct AccuracyReport {
    /// The adapter of the GPU points (with `--gpu`).
    pub gpu_adapter: Option<String>,
    pub points: Vec<AccuracyPoint>,
    pub cheapest: Vec<Cheapest>,
    pub files: Vec<String>,
}

pub const CASES: [&str; 3] = ["dfg-2d1-penalized", "free-rotation", "settling"];

/// The penalized DFG 2D-1 cylinder: band-refined meshes × ε, and the Newton tolerance on L2;
/// with `gpu` each point's steady solve on the GPU too (Picard–Anderson to the same tolerance
/// or its f32 floor).
fn dfg_points(small: bool, gpu: bool) -> Result<Vec<AccuracyPoint>> {
    let scene = Scene::load(&cases_dir().join("dfg-2d1-penalized.toml"))?;
    let levels: &[usize] = if small { &[1] } else { &[1, 2, 3] };
    let epsilons: &[f64] = if small { &[1e-2, 1e-4] } else { &[1e-2, 1e-4, 1e-6] };
    let mut out = Vec::new();
    for &level in levels {
        let mesh = scene.with_mesh_file(&format!("meshes/dfg-box-L{level}.msh"))?.problem.mesh;
        for &eps in epsilons {
            let tols: &[f64] = if level == 2 { &[1e-10, 1e-5] } else { &[1e-10] };
            for &tol in tols {
                let mut p = scene.problem.clone();
                p.mesh = mesh.clone();
                p.epsilon = eps;
                let t0 = std::time::Instant::now();
                let mut f = crate::cpu::CpuFluid::new(p)?;
                f.solve_steady_newton(tol, 30)?;
                let cd = f.force_coefficients()[0][0];
                out.push(AccuracyPoint {
                    case: "dfg-2d1-penalized".into(),
                    backend: "cpu".into(),
                    setting: format!("mesh L{level}, eps {eps:.0e}, Newton tol {tol:.0e}"),
                    dofs: f.n_dofs(),
                    error: (cd / dfg::CD - 1.0).abs(),
                    wall_s: t0.elapsed().as_secs_f64(),
                    pareto: false,
                });
                if gpu {
                    let t0 = std::time::Instant::now();
                    let mut g = crate::gpu::fluid::GpuFluid::new(f.problem.clone(), Gpu::open(AdapterChoice::Any)?)?;
                    let tol = tol.max(g.settings.steady_floor);
                    g.solve_steady(tol, 30)?;
                    let cd = g.host().force_coefficients()[0][0];
                    out.push(AccuracyPoint {
                        case: "dfg-2d1-penalized".into(),
                        backend: "gpu".into(),
                        setting: format!("mesh L{level}, eps {eps:.0e}, residual tol {tol:.0e}, gpu"),
                        dofs: f.n_dofs(),
                        error: (cd / dfg::CD - 1.0).abs(),
                        wall_s: t0.elapsed().as_secs_f64(),
                        pareto: false,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The freely rotating disk in shear: cells per radius × ε.
fn rotation_points(small: bool) -> Result<Vec<AccuracyPoint>> {
    let cells: &[usize] = if small { &[4] } else { &[4, 8, 12] };
    let epsilons: &[f64] = if small { &[1e-4] } else { &[1e-2, 1e-4, 1e-6] };
    let mut out = Vec::new();
    for &c in cells {
        for &eps in epsilons {
            let (ratio, _, dofs, secs) = rotation::rotation(c, eps)?;
            out.push(AccuracyPoint {
                case: "free-rotation".into(),
                backend: "cpu".into(),
                setting: format!("h = R/{c}, eps {eps:.0e}"),
                dofs,
                error: (ratio / rotation::OMEGA_RATIO - 1.0).abs(),
                wall_s: secs,
                pareto: false,
            });
        }
    }
    Ok(out)
}

/// The confined settling disk: cells per diameter, ε and Δt (error: the larger of Re's and
/// C_D's relative errors against REFERENCES.md), on the CPU and, with `gpu`, on the GPU step.
/// Small: one short run, for the tests.
fn settling_points(small: bool, gpu: bool) -> Result<Vec<AccuracyPoint>> {
    let runs: Vec<(usize, f64, f64, Option<f64>)> = if small {
        vec![(4, 1e-4, 0.2, Some(2.0))]
    } else {
        // Δt and ε at h = d/8, Δt at d/12, and the coarse step at d/16 (the shipped d/16,
        // Δt = 0.04 run is `validate settling`'s, 9 minutes on 2 cores).
        [(8, 1e-4, 0.08), (8, 1e-4, 0.04), (8, 1e-2, 0.04), (12, 1e-4, 0.08), (12, 1e-4, 0.04), (16, 1e-4, 0.08)].into_iter().map(|(c, e, dt)| (c, e, dt, None)).collect()
    };
    let mut out = Vec::new();
    let backends: &[bool] = if gpu { &[false, true] } else { &[false] };
    for (cells, eps, dt, t_end) in runs {
        for &on_gpu in backends {
            let s = settling::settle_on(settling::settling_problem(cells, eps, dt, t_end)?, on_gpu)?;
            let backend = if on_gpu { "gpu" } else { "cpu" };
            out.push(AccuracyPoint {
                case: "settling".into(),
                backend: backend.into(),
                setting: format!("h = d/{cells}, eps {eps:.0e}, dt {dt}, {backend}"),
                dofs: s.dofs,
                error: s.error(),
                wall_s: s.seconds,
                pareto: false,
            });
        }
    }
    Ok(out)
}

/// Marks each case's points that no other point beats in both time and error.
fn mark_pareto(points: &mut [AccuracyPoint]) {
    let snapshot: Vec<(String, f64, f64)> = points.iter().map(|p| (p.case.clone(), p.wall_s, p.error)).collect();
    for p in points.iter_mut() {
        p.pareto = !snapshot.iter().any(|(c, t, e)| *c == p.case && *t <= p.wall_s && *e <= p.error && (*t < p.wall_s || *e < p.error));
    }
}

pub fn bench_accuracy(case: &str, small: bool, gpu: bool, out_dir: &Path) -> Result<AccuracyReport> {
    let wanted: Vec<&str> = if case == "all" {
        CASES.to_vec()
    } else if CASES.contains(&case) {
        vec![case]
    } else {
        bail!("unknown accuracy case `{case}`; known: {}, all", CASES.join(", "))
    };
    // The adapter first: without one a --gpu sweep fails before its CPU runs.
    let gpu_adapter = match gpu && (wanted.contains(&"settling") || wanted.contains(&"dfg-2d1-penalized")) {
        true => Some(Gpu::open(AdapterChoice::Any)?.adapter.name),
        false => None,
    };
    let mut points = Vec::new();
    for c in &wanted {
        match *c {
            "dfg-2d1-penalized" => points.extend(dfg_points(small, gpu)?),
            "free-rotation" => points.extend(rotation_points(small)?),
            _ => points.extend(settling_points(small, gpu)?),
        }
    }
    mark_pareto(&mut points);
    let mut cheapest = Vec::new();
    for c in wanted.iter().filter(|c| points.iter().any(|p| p.case == **c)) {
        for target in [0.1, 0.01, 0.001] {
            let best = points.iter().filter(|p| p.case == *c && p.error <= target).min_by(|a, b| a.wall_s.total_cmp(&b.wall_s));
            cheapest.push(Cheapest { case: c.to_string(), target, setting: best.map(|p| p.setting.clone()), wall_s: best.map(|p| p.wall_s) });
        }
    }
    std::fs::create_dir_all(out_dir).with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let mut csv = String::from("case,backend,setting,dofs,error,wall_s,pareto\n");
    for p in &points {
        csv.push_str(&format!("{},{},\"{}\",{},{:.6e},{:.6e},{}\n", p.case, p.backend, p.setting, p.dofs, p.error, p.wall_s, p.pareto));
    }
    let csv_path = out_dir.join("accuracy.csv");
    write_atomic(&csv_path, csv.as_bytes())?;
    let series: Vec<&str> = wanted.iter().copied().filter(|c| points.iter().any(|p| p.case == *c)).collect();
    let plot: Vec<PlotPoint> = points.iter().map(|p| PlotPoint { x: p.wall_s, y: p.error, series: series.iter().position(|s| *s == p.case).unwrap_or(0), highlighted: p.pareto }).collect();
    let png_path = out_dir.join("accuracy.png");
    write_loglog_plot(&png_path, &plot, "wall time s (cpu, 2 cores)", "relative error", &series)?;
    Ok(AccuracyReport { gpu_adapter, points, cheapest, files: vec![csv_path.display().to_string(), png_path.display().to_string()] })
}
