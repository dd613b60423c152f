//! The `pipeflow` command line.

use anyhow::{bail, Result};
use clap::{Parser, Subcommand, ValueEnum};
use pipeflow::bench::scale::ScaleSeries;
use pipeflow::gpu::{list_adapters, AdapterChoice, Gpu};
use pipeflow::run::{run_scene_on, CheckpointPolicy, RunOptions, Stopped, EXIT_DIVERGED, EXIT_INTERRUPTED, STOP_REQUESTED};
use pipeflow::scene::Scene;
use pipeflow::validate::{case_names, run_case, CaseResult};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

#[derive(Parser)]
#[command(name = "pipeflow", version, about = "Rigid particles in a 2D pipe flow: penalized P2/P1 finite elements")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Backend {
    /// A hardware GPU if present, else the CPU reference.
    Auto,
    Gpu,
    Cpu,
}

#[derive(Subcommand)]
enum BenchMode {
    /// Run time against error for dfg-2d1-penalized, free-rotation (settling: not swept), or all.
    Accuracy {
        case: String,
        #[arg(long)]
        small: bool,
        /// Also run the DFG and settling points on the GPU (any adapter, the software one included).
        #[arg(long)]
        gpu: bool,
        /// Folder for accuracy.csv and accuracy.png.
        #[arg(long, default_value = "out/bench-accuracy")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// The numerical stability stress suite (CPU; with --gpu also on the device).
    Stability {
        #[arg(long)]
        small: bool,
        /// Also run every setting on the GPU step (any adapter, the software one included).
        #[arg(long)]
        gpu: bool,
        #[arg(long)]
        json: bool,
        /// Also write the table, stamped, into PAGE's
        /// `<!-- generated: pipeflow bench stability --markdown -->` block (docs/performance.md).
        #[arg(long, value_name = "PAGE")]
        markdown: Option<PathBuf>,
    },
    /// What each shortcut saves: time ratio without and with it (CPU).
    Skips {
        #[arg(long)]
        small: bool,
        #[arg(long)]
        json: bool,
    },
    /// Time per stage against particle count, with fitted log-log slopes (CPU; with --gpu also on
    /// the device).
    Scale {
        #[arg(long)]
        small: bool,
        /// Also time the contact stages and full steps on the device (any adapter, the software one
        /// included).
        #[arg(long)]
        gpu: bool,
        /// Which series to run (comma-separated; all by default).
        #[arg(long, value_enum, value_delimiter = ',', default_values_t = [ScaleSeries::Contact, ScaleSeries::FullStep, ScaleSeries::HostShare])]
        series: Vec<ScaleSeries>,
        #[arg(long)]
        json: bool,
    },
    /// Inner PCG iterations (Jacobi vs block Jacobi) against ε and h on the GPU.
    Solver {
        #[arg(long)]
        small: bool,
        #[arg(long)]
        json: bool,
    },
    /// The saddle point's outer iteration against ε and h (CPU, f64, exact inner solves):
    /// Uzawa-CG with Cahouet–Chabard, with a grad-div term, and block-preconditioned MINRES.
    Saddle {
        #[arg(long)]
        small: bool,
        #[arg(long)]
        json: bool,
    },
    /// Kernel throughput at three sizes: median time, bytes, GB/s, fraction of copy bandwidth.
    Kernels {
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        /// Tiny meshes (for tests).
        #[arg(long)]
        small: bool,
        #[arg(long, default_value_t = 7)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Runs a scene file and writes its outputs.
    Run {
        scene: PathBuf,
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        /// Output folder (default: the scene's output.folder).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Number of steps (overrides the scene's t_end/steps).
        #[arg(long)]
        steps: Option<usize>,
        /// Replace the files of an existing, non-empty output folder.
        #[arg(long)]
        overwrite: bool,
        /// Write a checkpoint every N steps.
        #[arg(long, value_name = "N")]
        checkpoint_every: Option<usize>,
        /// Write a checkpoint every S seconds of wall time.
        #[arg(long, value_name = "S")]
        checkpoint_every_s: Option<f64>,
        /// Checkpoints kept (older ones are deleted).
        #[arg(long, value_name = "K", default_value_t = 2)]
        checkpoint_keep: usize,
        /// Continue from a checkpoint of this scene (bit-for-bit on the CPU backend).
        #[arg(long, value_name = "FILE")]
        resume: Option<PathBuf>,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Runs validation cases (all when none is named) and prints their table.
    Validate {
        names: Vec<String>,
        #[arg(long)]
        json: bool,
        /// Also write the table, stamped with commit, date and machine, into PAGE's
        /// `<!-- generated: pipeflow validate --markdown -->` block (docs/validation.md).
        #[arg(long, value_name = "PAGE")]
        markdown: Option<PathBuf>,
    },
    /// Runs the CPU reference and the GPU step side by side and prints their differences.
    Compare {
        scene: PathBuf,
        #[arg(long, default_value_t = 5)]
        steps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks: accuracy against run time, stability, shortcuts, scaling, solvers and kernels.
    Bench {
        #[command(subcommand)]
        what: BenchMode,
    },
    /// Lists the backends this build has.
    Info {
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so printing into a closed pipe panics; a CLI ends quietly instead.
    #[cfg(unix)]
    // SAFETY: called first, before any thread starts; SIG_DFL is a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Mesa's Vulkan device-select layer connects to a display to order the adapters (pipeflow
    // orders them itself) and, on a machine without one, prints two "error: XDG_RUNTIME_DIR"
    // lines. Set before any thread or the Vulkan loader starts; a user's own choice stands.
    if std::env::var_os("NODEVICE_SELECT").is_none() && std::env::var_os("MESA_VK_DEVICE_SELECT").is_none() {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
    match run() {
        Ok(code) => code,
        Err(e) => {
            let code = match e.downcast_ref::<Stopped>() {
                Some(Stopped::Diverged { .. }) => EXIT_DIVERGED,
                Some(Stopped::Interrupted { .. }) => EXIT_INTERRUPTED,
                None if e.downcast_ref::<pipeflow::backend::NumericalFailure>().is_some() => EXIT_DIVERGED,
                None => 2,
            };
            eprintln!("error: {e:#}");
            ExitCode::from(code)
        }
    }
}

/// The device a run uses: `gpu` takes any adapter (the software one included) and fails for a
/// scene the GPU step cannot run; `auto` takes a hardware GPU for particle-free scenes it can
/// run and the CPU reference otherwise, and says which and why.
fn choose_backend(b: Backend, scene: &Scene) -> Result<Option<Gpu>> {
    match b {
        Backend::Cpu => Ok(None),
        Backend::Gpu => {
            pipeflow::gpu::fluid::supports(&scene.problem).map_err(|e| anyhow::anyhow!("--backend gpu: {}: {e:#}", scene.path.display()))?;
            let g = Gpu::open(AdapterChoice::Any)?;
            if !g.adapter.hardware {
                eprintln!("backend gpu: software adapter `{}` (correctness only, slower than the CPU reference)", g.adapter.name);
            }
            Ok(Some(g))
        }
        Backend::Auto => {
            let hardware = Gpu::open(AdapterChoice::Hardware);
            let pb = &scene.problem;
            let fits = pipeflow::gpu::fluid::supports(pb).and_then(|()| match (pb.particles.is_empty(), &hardware) {
                (true, _) => Ok(()),
                // The device assembles the particles' share and factorizes the blocks: the host
                // keeps about 0.05 s per pipe-100 step (cover and export, 2 cores).
                (false, Ok(g)) if g.has_f64() && pb.obstacles.is_empty() && pb.viscosity_field.is_none() => Ok(()),
                (false, _) => Err(anyhow::anyhow!("without SHADER_F64 (or with fixed obstacles beside the particles) the GPU particle step assembles its penalized operators on the host every step (for pipe-100 0.16 s of host work with the device's blocks, 0.83 s without (the host inverts the blocks and builds the Schur blocks), against 0.75 s for a whole CPU step), so the CPU reference is the faster choice (--backend gpu runs it anyway)")),
            });
            match (hardware, fits) {
                (Ok(g), Ok(())) => {
                    eprintln!("backend auto: GPU `{}`", g.adapter.name);
                    Ok(Some(g))
                }
                (Ok(g), Err(e)) => {
                    eprintln!("backend auto: found GPU `{}`, but {e:#}; using the CPU reference", g.adapter.name);
                    Ok(None)
                }
                (Err(e), _) => {
                    eprintln!("backend auto: no hardware GPU ({e:#}); using the CPU reference");
                    Ok(None)
                }
            }
        }
    }
}

fn run() -> Result<ExitCode> {
    match Cli::parse().command {
        Command::Run { scene, backend, out, steps, overwrite, checkpoint_every, checkpoint_every_s, checkpoint_keep, resume, json } => {
            if checkpoint_every == Some(0) {
                bail!("--checkpoint-every: must be at least 1 step");
            }
            if checkpoint_every_s.is_some_and(|s| !(s > 0.0)) {
                bail!("--checkpoint-every-s: must be a positive number of seconds");
            }
            let scene = Scene::load(&scene)?;
            for w in &scene.warnings {
                eprintln!("warning: {w}");
            }
            let gpu = choose_backend(backend, &scene)?;
            ctrlc::set_handler(|| STOP_REQUESTED.store(true, Ordering::SeqCst))?;
            let checkpoints = CheckpointPolicy { every_steps: checkpoint_every, every_seconds: checkpoint_every_s, keep: checkpoint_keep };
            let s = run_scene_on(&scene, &RunOptions { out, steps, overwrite, progress: !json, checkpoints, resume }, gpu)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print_summary(&s);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Validate { names, json, markdown } => {
            let names: Vec<String> = if names.is_empty() { case_names().iter().map(|s| s.to_string()).collect() } else { names };
            for n in &names {
                if !case_names().contains(&n.as_str()) {
                    bail!("unknown validation case `{n}`; known: {}", case_names().join(", "));
                }
            }
            let mut results = Vec::new();
            for n in &names {
                if !json {
                    eprintln!("running {n} ...");
                }
                results.push(run_case(n)?);
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "cases": results }))?);
            } else {
                print_table(&results);
            }
            if let Some(page) = &markdown {
                pipeflow::report::write_block(page, "pipeflow validate --markdown", &pipeflow::report::validation::table(&results))?;
            }
            Ok(if results.iter().all(|r| r.passed) { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
        Command::Compare { scene, steps, json } => {
            let scene = Scene::load(&scene)?;
            let gpu = Gpu::open(AdapterChoice::Any)?;
            if !gpu.adapter.hardware {
                eprintln!("compare: using the software adapter `{}` (correctness only; its times are no speed reference)", gpu.adapter.name);
            }
            let r = pipeflow::compare::compare(&scene, steps, gpu)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("scene {}  GPU {}", r.scene, r.gpu_adapter);
                println!(
                    "{:>5} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>7} {:>8} {:>8} {:>6} {:>7} {:>10} {:>9} {:>9} {:>8} {:>8} {:>6} {:>8}",
                    "step",
                    "t",
                    "u rel L2",
                    "u rel max",
                    "p rel L2",
                    "p rel max",
                    "pos / R",
                    "outer",
                    "inner",
                    "lap",
                    "reads",
                    "refine",
                    "gpu resid",
                    "refine s",
                    "correct s",
                    "blocks",
                    "dev asm",
                    "cover",
                    "tables s"
                );
                for s in &r.steps {
                    let refine = format!("{} {}", s.gpu_refinements, s.gpu_refinement_place);
                    let lap = match s.gpu_laplacian_cycles {
                        0 => format!("{} it", s.gpu_laplacian_iterations),
                        c => format!("{c} V"),
                    };
                    let blocks = match s.gpu_block_fallbacks {
                        0 => s.gpu_blocks_place.to_string(),
                        n => format!("{} ({n} diag)", s.gpu_blocks_place),
                    };
                    println!(
                        "{:>5} {:>10.4e} {:>10.2e} {:>10.2e} {:>10.2e} {:>10.2e} {:>10.2e} {:>7} {:>8} {:>8} {:>6} {:>7} {:>10.2e} {:>9.3} {:>9.3} {:>8} {:>8} {:>6} {:>8.3}",
                        s.step,
                        s.t,
                        s.u_rel_l2,
                        s.u_rel_max,
                        s.p_rel_l2,
                        s.p_rel_max,
                        s.pos_max_over_r,
                        s.gpu_outer_iterations,
                        s.gpu_inner_iterations,
                        lap,
                        s.gpu_read_backs,
                        refine,
                        s.gpu_relative_residual,
                        s.gpu_refinement_seconds,
                        s.gpu_correction_seconds,
                        blocks,
                        s.gpu_assembled_elements,
                        s.gpu_cover_place,
                        s.gpu_host_table_seconds
                    );
                }
                for (backend, stages) in &r.stage_seconds {
                    let list: Vec<String> = stages.iter().map(|(k, v)| format!("{k} {v:.3} s")).collect();
                    println!("{backend} stages: {}", list.join(", "));
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Accuracy { case, small, gpu, out, json } } => {
            let r = pipeflow::bench::accuracy::bench_accuracy(&case, small, gpu, &out)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("{:<18} {:<40} {:>8} {:>10} {:>9} {:>6}", "case", "setting", "DOFs", "error", "wall s", "pareto");
                for p in &r.points {
                    println!("{:<18} {:<40} {:>8} {:>10.2e} {:>9.2} {:>6}", p.case, p.setting, p.dofs, p.error, p.wall_s, if p.pareto { "*" } else { "" });
                }
                for c in &r.cheapest {
                    match (&c.setting, c.wall_s) {
                        (Some(s), Some(t)) => println!("{}: cheapest setting reaching {:.1}%: {s} ({t:.2} s)", c.case, 100.0 * c.target),
                        _ => println!("{}: no swept setting reaches {:.1}%", c.case, 100.0 * c.target),
                    }
                }
                println!("wrote {}", r.files.join(", "));
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Stability { small, gpu, json, markdown } } => {
            let rows = pipeflow::bench::stability::bench_stability(small, gpu)?;
            if let Some(page) = &markdown {
                pipeflow::report::write_block(page, "pipeflow bench stability --markdown", &pipeflow::report::stability::table(&rows))?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "runs": rows }))?);
            } else {
                println!(
                    "{:<58} {:<8} {:>3} {:>5} {:>9} {:>9} {:>7} {:>9} {:>6} {:>9} {:>7} {:>8} {:>6} {:>8}",
                    "setting", "backend", "N", "steps", "overlap/R", "KE/ref", "bounded", "resid", "cont.it", "rigidity", "CFL", "Re_p", "stable", "accurate"
                );
                for r in &rows {
                    println!(
                        "{:<58} {:<8} {:>3} {:>5} {:>9.1e} {:>9.2e} {:>7} {:>9.1e} {:>6} {:>9.1e} {:>7.2} {:>8.1} {:>6} {:>8}",
                        r.setting,
                        r.backend.split(' ').next().unwrap_or(""),
                        r.particles,
                        r.steps_done,
                        r.max_overlap_over_r,
                        r.max_kinetic_energy_over_ref,
                        r.energy_bounded,
                        r.max_relative_residual,
                        r.max_contact_iterations,
                        r.rigidity_residual,
                        r.max_cfl,
                        r.max_particle_reynolds,
                        r.stable,
                        r.accurate
                    );
                    if let Some(e) = &r.error {
                        println!("    stopped: {e}");
                    }
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Skips { small, json } } => {
            let r = pipeflow::bench::skips::bench_skips(small)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "skips": r }))?);
            } else {
                println!("{:<62} {:>11} {:>11} {:>8}", "skip", "with s", "without s", "ratio");
                for s in &r {
                    println!("{:<62} {:>11.3e} {:>11.3e} {:>7.1}x  ({})", s.name, s.with_s, s.without_s, s.ratio, s.how);
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Scale { small, gpu, series, json } } => {
            let device = if gpu { Some(Gpu::open(AdapterChoice::Any)?) } else { None };
            let r = pipeflow::bench::scale::bench_scale(small, device.as_ref(), &series)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("{}", r.note);
                let gpu_title = format!("contact stages on the device ({})", r.gpu_adapter.as_deref().unwrap_or_default());
                for (title, points, slopes) in [
                    ("contact stages (CPU)", &r.contact, &r.contact_slopes),
                    (gpu_title.as_str(), &r.gpu_contact, &r.gpu_contact_slopes),
                    ("full steps (CPU)", &r.full_step, &r.full_step_slopes),
                    ("full steps on the device", &r.gpu_full_step, &r.gpu_full_step_slopes),
                    ("the host's share of a GPU step that makes the tables", &r.host_share, &r.host_share_slopes),
                ] {
                    if points.is_empty() {
                        continue;
                    }
                    println!("{title}:");
                    for p in points.iter() {
                        let mut list: Vec<String> = p.seconds.iter().map(|(k, v)| format!("{k} {v:.3e}")).collect();
                        list.extend(p.device_peak_bytes.map(|b| format!("device buffers peak {}", pipeflow::memory::gigabytes(b))));
                        println!("  {:>7} particles {:>9} unknowns: {}", p.particles, p.unknowns, list.join(", "));
                    }
                    let list: Vec<String> = slopes.iter().map(|(k, v)| format!("{k} {v:.2}")).collect();
                    println!("  log-log slopes: {}", list.join(", "));
                }
                for (title, slopes) in [("CPU", &r.contact_slopes_from_1000), ("device", &r.gpu_contact_slopes_from_1000)] {
                    let list: Vec<String> = slopes.iter().map(|(k, v)| format!("{k} {v:.2}")).collect();
                    if !list.is_empty() {
                        println!("contact stages ({title}) from 1,000 disks on, log-log slopes: {}", list.join(", "));
                    }
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Solver { small, json } } => {
            let gpu = Gpu::open(AdapterChoice::Any)?;
            let r = pipeflow::bench::solver::bench_solver(&gpu, small)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("device {}; {}; tolerance {:.0e} (true residual)", r.device, r.scene, r.tolerance);
                println!("{:>8} {:>6} {:>9} {:>7} {:>9} {:<28} {:>10} {:>7} {:>12} {:>5}", "epsilon", "h/R", "unknowns", "blocks", "largest", "precond", "iterations", "refine", "true resid", "conv");
                for row in &r.rows {
                    println!(
                        "{:>8.0e} {:>6.3} {:>9} {:>7} {:>9} {:<28} {:>10} {:>7} {:>12.2e} {:>5}",
                        row.epsilon,
                        row.h_over_r,
                        row.unknowns,
                        row.blocks,
                        row.largest_block,
                        row.preconditioner,
                        row.iterations,
                        row.refinements,
                        row.true_relative_residual,
                        if row.converged { "yes" } else { "NO" }
                    );
                }
                for (scene, rows) in [(&r.uzawa_scene, &r.uzawa), (&r.particle_uzawa_scene, &r.particle_uzawa)] {
                    println!("GPU step (f64 refinement of Uzawa-CG corrections, Cahouet–Chabard, block-Jacobi PCG) on {scene}:");
                    println!("{:>8} {:>8} {:>9} {:>7} {:>8} {:>7} {:>12} {:>12} {:>12}", "epsilon", "cells", "unknowns", "outer", "inner", "refine", "gpu resid", "u vs cpu", "p vs cpu");
                    for u in rows {
                        let cells = format!("{}x{}", u.cells[0], u.cells[1]);
                        match &u.failure {
                            None => println!(
                                "{:>8.0e} {:>8} {:>9} {:>7} {:>8} {:>7} {:>12.2e} {:>12.2e} {:>12.2e}",
                                u.epsilon, cells, u.unknowns, u.outer_iterations, u.inner_iterations, u.refinements, u.gpu_relative_residual, u.u_rel_l2_vs_cpu, u.p_rel_l2_vs_cpu
                            ),
                            Some(f) => println!("{:>8.0e} {:>8} {:>9}   stopped: {f}", u.epsilon, cells, u.unknowns),
                        }
                    }
                }
                println!("Cahouet–Chabard pressure Laplacian, first step, device PCG to {:.0e} (true residual), random right-hand side:", r.laplacian_tolerance);
                println!(
                    "{:<28} {:>8} {:>6} {:>9} {:>6} {:>8} {:>11} {:>8} {:>11} {:>8} {:>11}",
                    "mesh", "rows", "levels", "coarsest", "op cx", "V(1,1)", "resid", "V(2,2)", "resid", "Jacobi", "resid"
                );
                for l in &r.laplacian {
                    println!(
                        "{:<28} {:>8} {:>6} {:>9} {:>6.2} {:>8} {:>11.2e} {:>8} {:>11.2e} {:>8} {:>11.2e}",
                        l.mesh,
                        l.rows,
                        l.levels,
                        l.coarsest_rows,
                        l.operator_complexity,
                        l.vcycle_iterations,
                        l.vcycle_relative_residual,
                        l.vcycle2_iterations,
                        l.vcycle2_relative_residual,
                        l.jacobi_iterations,
                        l.jacobi_relative_residual
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Saddle { small, json } } => {
            let r = pipeflow::bench::saddle::bench_saddle(small)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                let count = |n: Option<usize>| n.map_or("-".to_string(), |n| n.to_string());
                println!(
                    "saddle point of the first step, CPU f64, random right-hand side, to {:.0e}; Uzawa: exact A_gamma solves; inner: block-Jacobi PCG on A_gamma to {:.0e} / {:.0e}",
                    r.tolerance, r.inner_tolerances[0], r.inner_tolerances[1]
                );
                println!("MINRES: block-diagonal (block Jacobi, Cahouet-Chabard), gamma = 0; iterations until its preconditioned residual / each block's true residual fell by the tolerance (/ the latter with the cluster Schur blocks), and the two block residuals at the end");
                println!("uzawa: with Cahouet-Chabard's diagonal 1/s at the particle vertices / with the cluster Schur blocks there (gamma = 0); \"no cylinder\": the cylinder's channel with nothing penalized (its epsilon unused)");
                println!("{:<20} {:>8} {:>8} {:>7} {:>8} {:>10} {:>11} {:>13} {:>17} {:>20}", "scene", "epsilon", "nu", "np", "gamma/g0", "gamma", "uzawa", "inner", "minres", "u / p resid");
                for row in &r.rows {
                    let inner = format!("{} / {}", count(row.inner_iterations[0]), count(row.inner_iterations[1]));
                    let minres = match row.schur_blocks {
                        0 => format!("{} / {}", count(row.minres_preconditioned_iterations), count(row.minres_iterations)),
                        _ => format!("{} / {} / {}", count(row.minres_preconditioned_iterations), count(row.minres_iterations), count(row.minres_schur_block_iterations)),
                    };
                    let resid = if row.minres_block_residuals[0].is_nan() { "-".to_string() } else { format!("{:.1e} / {:.1e}", row.minres_block_residuals[0], row.minres_block_residuals[1]) };
                    let uzawa = match row.schur_blocks {
                        0 => count(row.uzawa_iterations),
                        _ => format!("{} / {}", count(row.uzawa_iterations), count(row.uzawa_schur_block_iterations)),
                    };
                    println!(
                        "{:<20} {:>8.0e} {:>8} {:>7} {:>8} {:>10.3e} {:>11} {:>13} {:>17} {:>20}",
                        row.scene, row.epsilon, row.velocity_unknowns, row.pressure_unknowns, row.gamma_over_gamma0, row.gamma, uzawa, inner, minres, resid
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchMode::Kernels { backend, small, repeats, json } } => {
            let sizes = pipeflow::bench::kernel_sizes(small);
            let reps = repeats.max(1);
            let report = match backend {
                Backend::Cpu => pipeflow::bench::kernels::bench_cpu(&sizes, reps)?,
                Backend::Gpu => pipeflow::bench::kernels::bench_gpu(&Gpu::open(AdapterChoice::Any)?, &sizes, reps)?,
                Backend::Auto => match Gpu::open(AdapterChoice::Hardware) {
                    Ok(g) => pipeflow::bench::kernels::bench_gpu(&g, &sizes, reps)?,
                    Err(_) => {
                        eprintln!("bench: no hardware GPU; benchmarking the CPU reference (--backend gpu takes the software adapter)");
                        pipeflow::bench::kernels::bench_cpu(&sizes, reps)?
                    }
                },
            };
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!("device {} ({}): copy bandwidth {:.2} GB/s; {}", report.device, report.backend, report.copy_gbps, report.timing);
                println!("{:<26} {:>10} {:<18} {:>12} {:>12} {:>8} {:>9}", "kernel", "size", "unit", "median s", "bytes", "GB/s", "of copy");
                for t in &report.kernels {
                    println!("{:<26} {:>10} {:<18} {:>12.3e} {:>12.3e} {:>8.2} {:>8.1}%", t.name, t.size, t.unit, t.median_s, t.bytes, t.gbps, 100.0 * t.fraction_of_copy);
                }
                for n in &report.not_measured {
                    println!("not measured: {n}");
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Info { json } => {
            let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
            let adapters = list_adapters()?;
            let info = serde_json::json!({
                "version": env!("CARGO_PKG_VERSION"),
                "backends": [{"name": "cpu", "precision": "f64", "solver": "faer sparse LU (steady Newton), LDLT with refinement (transient)", "threads": threads}],
                "gpu_step": "all stages for transient scenes (a do-nothing outlet, or a pinned pressure vertex in a closed box or periodic channel): fluid (advect, right-hand side, solve) and particles (rigid, contact, correct, move) on the device; with particles the host exports the preconditioners' tables each step (or once the particles moved [solver] gpu_table_drift smallest elements), covering them itself; with SHADER_F64 the device covers them (cover.wgsl) and assembles their share of the operators and the history load from its own cover, and without a drift makes the block-Jacobi blocks and marks the Cahouet–Chabard tables' particle vertices from it (cluster_tables.wgsl: clusters, order along x, bands, vertex bits and the blocks their Schur blocks join, then each unknown's group and row, dof_tables.wgsl; the host groups the blocks and covers the particles only for the first export, or for a cluster beyond the device's limits), and factorizes them and builds the Cahouet–Chabard Schur blocks from them (else the host assembles and inverts, and builds the Schur blocks from its inverses); steady scenes without particles by Anderson-accelerated defect correction (convection load on the device, f32 corrections with ρ/Δτ M + S)",
                "adapters": adapters,
            });
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print_info(threads, &adapters);
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn print_summary(s: &pipeflow::run::RunSummary) {
    println!("scene {}  backend {}  mesh {} ({} triangles, {} DOFs)", s.scene, s.backend, s.mesh, s.triangles, s.dofs);
    println!("steps {}  t = {:.6e} s  wall {:.2} s  max CFL {:.2}", s.steps, s.t, s.wall_s, s.max_cfl);
    // The first two steps make the matrices (BDF1, then BDF2's coefficient).
    let setup = s.step_wall_s.len().min(2);
    if setup > 0 {
        let first: Vec<String> = s.step_wall_s[..setup].iter().map(|t| format!("{t:.3}")).collect();
        let rest = match s.step_time_spread(setup) {
            Some([median, least, most]) => format!("; then median {median:.4} s (least {least:.4}, most {most:.4}) over {} steps", s.step_wall_s.len() - setup),
            None => String::new(),
        };
        println!("per step: the first {setup} {} s{rest}", first.join(", "));
    }
    if let Some(n) = s.newton_iterations {
        let method = if s.backend.starts_with("gpu") { "Picard–Anderson (convection lagged, pseudo-time preconditioner)" } else { "Newton" };
        println!("steady {method}: {n} iterations");
    }
    if s.backend.starts_with("gpu") {
        println!("linear algebra: {}, last true relative residual {:.2e}", s.solver, s.last_relative_residual);
    } else {
        println!(
            "linear algebra: {}, symbolic factorization once ({:.2} s), {} numeric factorizations for {} solves ({} reused), last relative residual {:.2e}",
            s.solver,
            s.symbolic_s,
            s.numeric_factorizations,
            s.solves,
            s.solves.saturating_sub(s.numeric_factorizations),
            s.last_relative_residual
        );
    }
    let stages: Vec<String> = s.stage_seconds.iter().map(|(k, v)| format!("{k} {v:.2} s")).collect();
    println!("stages: {}", stages.join(", "));
    for (k, c) in s.force_coefficients.iter().enumerate() {
        println!("obstacle {k}: c_D = {:.6}  c_L = {:.6}", c[0], c[1]);
    }
    if let Some(dp) = s.pressure_drop {
        println!("dp = {dp:.6} Pa");
    }
    if s.particles > 0 || !s.removed.is_empty() {
        let c = &s.contact;
        println!(
            "particles: {} at the end, {} removed at the outlet; contact projection: mean {:.1} / max {} iterations, largest violation {:.2e} R_min, up to {} active constraints; re-assembled {:.1}% of the elements per step ({:.3} s per step, against {:.3} s for a full matrix assembly with the particles)",
            s.particles,
            s.removed.len(),
            c.mean_iterations,
            c.max_iterations,
            c.max_violation_over_r,
            c.max_active,
            100.0 * c.mean_reassembled_fraction,
            c.partial_assembly_s,
            c.full_assembly_s
        );
    }
    if let Some(b) = &s.energy_budget {
        println!(
            "energy budget: kinetic {:.3e} + dissipated {:.3e} J/m against start {:.3e} + gravity's work {:.3e} + inflow's work {:.3e} J/m: excess {:.3e} of {:.3e} allowed",
            b.kinetic,
            b.dissipated,
            b.start,
            b.gravity_work,
            b.input_work,
            b.excess(),
            b.allowed
        );
    }
    let memory: Vec<String> = [("host peak (resident)", s.host_peak_bytes), ("device buffers peak", s.device_peak_bytes)]
        .iter()
        .filter_map(|(what, b)| b.map(|b| format!("{what} {}", pipeflow::memory::gigabytes(b))))
        .collect();
    if !memory.is_empty() {
        println!("memory: {}", memory.join(", "));
    }
    println!("output in {}: {} files", s.output_folder, s.files.len());
    if let Some(c) = &s.last_checkpoint {
        println!("last checkpoint: {c}");
    }
}

fn print_table(results: &[CaseResult]) {
    println!("{:<18} {:<32} {:>14} {:>14} {:>10} {:>9} {:>5} {:>8}", "case", "quantity", "value", "reference", "rel.error", "tolerance", "pass", "wall s");
    for r in results {
        for q in &r.quantities {
            let fmt = |v: f64| if v.is_finite() { format!("{v:.6e}") } else { "-".to_string() };
            let short = |v: f64| if v.is_nan() || v.is_infinite() { "-".to_string() } else { format!("{v:.2e}") };
            println!(
                "{:<18} {:<32} {:>14} {:>14} {:>10} {:>9} {:>5} {:>8.1}",
                r.name,
                q.name,
                fmt(q.value),
                fmt(q.reference),
                short(q.rel_error),
                short(q.tolerance),
                if q.passed { "yes" } else { "NO" },
                r.wall_s
            );
        }
        for n in &r.notes {
            println!("{:<18}   {n}", "");
        }
    }
    let failed: Vec<&str> = results.iter().filter(|r| !r.passed).map(|r| r.name.as_str()).collect();
    if failed.is_empty() {
        println!("all {} cases passed", results.len());
    } else {
        println!("FAILED: {}", failed.join(", "));
    }
}

/// `info` as a short table; `--json` holds the details (what runs where, every limit).
fn print_info(threads: usize, adapters: &[pipeflow::gpu::AdapterSummary]) {
    println!("pipeflow {}\n", env!("CARGO_PKG_VERSION"));
    let row = |backend: &str, precision: &str, runs: &str| println!("{backend:<8} {precision:<34} {runs}");
    row("backend", "precision", "runs");
    row("cpu", &format!("f64, faer LDLT / LU, {threads} threads"), "every scene (the reference)");
    row("gpu", "f32 with f64 refinement", "transient scenes; steady ones without particles");
    println!();
    if adapters.is_empty() {
        println!("adapters: none found (WGPU_BACKEND={})", std::env::var("WGPU_BACKEND").unwrap_or_default());
    } else {
        println!("{:<36} {:<9} {:<8} {:<10} {:<10} {:>12} {:>11}", "adapter", "kind", "api", "SHADER_F64", "timestamps", "max binding", "max buffer");
        for a in adapters {
            let kind = if a.hardware { "hardware" } else { "software" };
            let yes = |b: bool| if b { "yes" } else { "no" };
            println!(
                "{:<36} {:<9} {:<8} {:<10} {:<10} {:>8} MiB {:>7} MiB",
                a.name,
                kind,
                a.backend,
                yes(a.shader_f64),
                yes(a.timestamp_query),
                a.max_storage_buffer_binding_size >> 20,
                a.max_buffer_size >> 20
            );
        }
        if adapters.iter().any(|a| !a.hardware) {
            println!("(a software adapter checks correctness only: never a speed reference)");
        }
    }
    println!("\ndetails: pipeflow info --json; docs/gpu.md");
}
