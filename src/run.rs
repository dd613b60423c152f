//! `pipeflow run`: drives a scene through its steps, writes the outputs, and summarizes.

use crate::backend::{step, Stages, StageTimes};
use crate::cpu::CpuFluid;
use crate::output::{write_frame, write_pvd, write_vtp, write_vtu, CsvTable, FieldSnapshot, FrameScene};
use crate::problem::TimeMode;
use crate::scene::{OutputKind, Scene};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub struct RunOptions {
    pub out: Option<PathBuf>,
    pub steps: Option<usize>,
    pub overwrite: bool,
    pub progress: bool,
}

#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub scene: String,
    pub backend: String,
    pub mesh: String,
    pub triangles: usize,
    pub dofs: usize,
    pub steps: usize,
    pub t: f64,
    pub wall_s: f64,
    pub solver: String,
    pub symbolic_factorizations: usize,
    pub symbolic_s: f64,
    pub numeric_factorizations: usize,
    pub solves: usize,
    pub last_relative_residual: f64,
    /// Largest CFL number |u| Δt / h seen (reported, not limited: characteristics are stable).
    pub max_cfl: f64,
    pub newton_iterations: Option<usize>,
    pub stage_seconds: std::collections::BTreeMap<String, f64>,
    /// Force coefficients [c_D, c_L] per obstacle at the end.
    pub force_coefficients: Vec<[f64; 2]>,
    pub pressure_drop: Option<f64>,
    pub cut_elements: usize,
    pub output_folder: String,
    pub files: Vec<String>,
    pub particles: usize,
    pub contact: ContactSummary,
    /// Particles that left through the outlet: (id, step, t).
    pub removed: Vec<(usize, usize, f64)>,
}

/// Contact projection over a run.
#[derive(Debug, Default, Serialize)]
pub struct ContactSummary {
    pub steps: usize,
    pub max_iterations: usize,
    pub mean_iterations: f64,
    pub max_violation_over_r: f64,
    pub max_active: usize,
    pub mean_reassembled_fraction: f64,
    /// Seconds per step of the partial matrix re-assembly, and of one full matrix assembly.
    pub partial_assembly_s: f64,
    pub full_assembly_s: f64,
}

impl ContactSummary {
    fn record(&mut self, f: &CpuFluid) {
        let r_min = f.particles.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
        let n = self.steps as f64;
        self.mean_iterations = (self.mean_iterations * n + f.last_contact.iterations as f64) / (n + 1.0);
        self.mean_reassembled_fraction = (self.mean_reassembled_fraction * n + f.last_reassembled_fraction) / (n + 1.0);
        self.steps += 1;
        self.max_iterations = self.max_iterations.max(f.last_contact.iterations);
        self.max_violation_over_r = self.max_violation_over_r.max(f.last_contact.max_violation / r_min);
        self.max_active = self.max_active.max(f.last_contact.active);
    }
}

/// Prepares the output folder: refuses a non-empty one unless `overwrite`.
pub fn prepare_output(folder: &Path, overwrite: bool) -> Result<()> {
    if folder.exists() {
        let non_empty = std::fs::read_dir(folder).with_context(|| format!("{}: cannot read the output folder", folder.display()))?.next().is_some();
        if non_empty && !overwrite {
            bail!("{}: the output folder exists and is not empty; pass --overwrite to replace its files", folder.display());
        }
    }
    std::fs::create_dir_all(folder).with_context(|| format!("{}: cannot create the output folder", folder.display()))?;
    let probe = folder.join(".pipeflow-write-test");
    std::fs::write(&probe, b"").with_context(|| format!("{}: the output folder is not writable", folder.display()))?;
    std::fs::remove_file(&probe)?;
    Ok(())
}

struct Writer {
    folder: PathBuf,
    stem: String,
    vtu: bool,
    frames: bool,
    pvd: Vec<(f64, u32, String)>,
    forces: Option<CsvTable>,
    particles: Option<CsvTable>,
    files: Vec<String>,
}

impl Writer {
    /// Everything written at an output step: fields, particles, frame.
    fn output(&mut self, f: &CpuFluid) -> Result<()> {
        if self.vtu {
            self.fields(f, &f.cover.element_fractions())?;
        }
        if let Some(csv) = self.particles.as_mut() {
            for p in &f.particles {
                csv.row_text(&[f.step.to_string(), format!("{:.10e}", f.t), p.id.to_string(), format!("{:.10e}", p.x[0]), format!("{:.10e}", p.x[1]), format!("{:.10e}", p.theta), format!("{:.10e}", p.v[0]), format!("{:.10e}", p.v[1]), format!("{:.10e}", p.omega)]);
            }
            let name = format!("{}_particles_{:06}.vtp", self.stem, f.step);
            write_vtp(&self.folder.join(&name), &f.particles)?;
            self.pvd.push((f.t, 1, name.clone()));
            self.write_index()?;
            self.files.push(name);
        }
        if self.frames {
            let (lo, hi) = f.space.mesh.bounds();
            let speed = |p: [f64; 2]| {
                let u = f.velocity_at_point(p);
                u[0].hypot(u[1])
            };
            let scene = FrameScene { lo, hi, speed: &speed, particles: &f.particles, obstacles: &f.problem.obstacles, time: f.t };
            let name = format!("{}_frame_{:06}.png", self.stem, f.step);
            write_frame(&self.folder.join(&name), &scene, 1400.0 / (hi[0] - lo[0]))?;
            self.files.push(name);
        }
        self.flush()
    }

    fn write_index(&mut self) -> Result<()> {
        let index = format!("{}.pvd", self.stem);
        write_pvd(&self.folder.join(&index), &self.pvd)?;
        if !self.files.contains(&index) {
            self.files.push(index);
        }
        Ok(())
    }

    fn fields(&mut self, f: &CpuFluid, fractions: &[f64]) -> Result<()> {
        let name = format!("{}_{:06}.vtu", self.stem, f.step);
        let (velocity, p1) = f.fields();
        let sp = &f.space;
        let nn = sp.n_velocity_nodes();
        // Output nodes are the elements' own (a periodic channel's x = L nodes are distinct).
        let mut pressure_dof = vec![0.0; nn];
        pressure_dof[..p1.len()].copy_from_slice(&p1);
        for el in &sp.elements {
            for k in 0..3 {
                pressure_dof[el[3 + k]] = 0.5 * (p1[el[k]] + p1[el[(k + 1) % 3]]);
            }
        }
        let m = sp.output_nodes.len();
        let mut out_velocity = vec![0.0; 2 * m];
        let mut pressure = vec![0.0; m];
        for (a, &d) in sp.output_dof.iter().enumerate() {
            out_velocity[a] = velocity[d];
            out_velocity[m + a] = velocity[nn + d];
            pressure[a] = pressure_dof[d];
        }
        let snap = FieldSnapshot { nodes: &sp.output_nodes, elements: &sp.output_elements, velocity: &out_velocity, pressure: &pressure, indicator: fractions };
        write_vtu(&self.folder.join(&name), &snap)?;
        self.pvd.push((f.t, 0, name.clone()));
        self.write_index()?;
        self.files.push(name);
        Ok(())
    }

    fn forces(&mut self, f: &CpuFluid) {
        if let Some(csv) = self.forces.as_mut() {
            let mut row = vec![f.step as f64, f.t];
            for c in f.force_coefficients() {
                row.extend_from_slice(&c);
            }
            row.push(f.pressure_drop().unwrap_or(f64::NAN));
            csv.row(&row);
        }
    }

    fn flush(&mut self) -> Result<()> {
        for (csv, name) in [(&self.forces, format!("{}_forces.csv", self.stem)), (&self.particles, format!("{}_particles.csv", self.stem))] {
            if let Some(csv) = csv {
                csv.flush()?;
                if !self.files.contains(&name) {
                    self.files.push(name);
                }
            }
        }
        Ok(())
    }
}

pub fn run_scene(scene: &Scene, opts: &RunOptions) -> Result<RunSummary> {
    let t0 = Instant::now();
    let folder = opts.out.clone().unwrap_or_else(|| scene.output_folder());
    let mut problem = scene.problem.clone();
    if let (Some(n), TimeMode::Transient { .. }) = (opts.steps, problem.mode) {
        problem.mode = TimeMode::Transient { steps: n };
    }
    if let (Some(n), TimeMode::SteadyMarch { tol, .. }) = (opts.steps, problem.mode) {
        problem.mode = TimeMode::SteadyMarch { tol, max_steps: n };
    }
    prepare_output(&folder, opts.overwrite)?;
    let mut f = CpuFluid::new(problem)?;
    let kinds = &scene.file.output.kinds;
    let n_obstacles = f.force_coefficients().len();
    let mut header = vec!["step".to_string(), "t".to_string()];
    for k in 0..n_obstacles {
        header.push(format!("c_D[{k}]"));
        header.push(format!("c_L[{k}]"));
    }
    header.push("dp".to_string());
    let header_refs: Vec<&str> = header.iter().map(|s| s.as_str()).collect();
    let stem = f.problem.name.clone();
    let mut w = Writer {
        folder: folder.clone(),
        stem: stem.clone(),
        vtu: kinds.contains(&OutputKind::Vtu),
        frames: kinds.contains(&OutputKind::Frames),
        particles: (kinds.contains(&OutputKind::Particles) && !f.particles.is_empty()).then(|| CsvTable::new(folder.join(format!("{stem}_particles.csv")), &["step", "t", "id", "x", "y", "theta", "Vx", "Vy", "omega"])),
        pvd: Vec::new(),
        forces: (kinds.contains(&OutputKind::Forces) && (n_obstacles > 0 || f.problem.pressure_probes.is_some())).then(|| CsvTable::new(folder.join(format!("{stem}_forces.csv")), &header_refs)),
        files: Vec::new(),
    };
    let mut times = StageTimes::default();
    let interval = scene.file.output.interval;
    let mut newton_iterations = None;
    let mut contact = ContactSummary::default();
    let mut max_cfl: f64 = 0.0;
    match f.problem.mode {
        TimeMode::SteadyNewton { tol, max_iter } => {
            let r = times.time("solve", || f.solve_steady_newton(tol, max_iter))?;
            newton_iterations = Some(r.iterations);
            w.forces(&f);
            w.output(&f)?;
        }
        TimeMode::SteadyMarch { .. } | TimeMode::Transient { .. } => {
            let (steps, tol) = match f.problem.mode {
                TimeMode::SteadyMarch { tol, max_steps } => (max_steps, Some(tol)),
                TimeMode::Transient { steps } => (steps, None),
                _ => unreachable!(),
            };
            let bar = progress_bar(steps as u64, opts.progress);
            w.output(&f)?;
            let mut converged = false;
            for _ in 0..steps {
                step(&mut f, &mut times)?;
                max_cfl = max_cfl.max(f.cfl());
                w.forces(&f);
                let change = f.relative_change();
                if !f.particles.is_empty() {
                    contact.record(&f);
                }
                if f.step % interval == 0 {
                    w.output(&f)?;
                }
                let rate = f.step as f64 / t0.elapsed().as_secs_f64();
                let extra = if f.particles.is_empty() { String::new() } else { format!(", contact {} it", f.last_contact.iterations) };
                bar.set_message(format!("t = {:.4e} s, {:.2} steps/s, change {:.2e}{extra}", f.t, rate, change));
                bar.inc(1);
                if let Some(tol) = tol {
                    if change < tol {
                        converged = true;
                        break;
                    }
                }
            }
            bar.finish_and_clear();
            if f.step % interval != 0 {
                w.output(&f)?;
            }
            if let Some(tol) = tol {
                if !converged {
                    bail!("steady marching did not reach a relative change of {tol:.1e} in {} steps (last {:.3e})", f.step, f.relative_change());
                }
            }
        }
    }
    w.flush()?;
    if w.particles.is_some() && !f.removed.is_empty() {
        let name = format!("{stem}_removed.csv");
        let mut log = CsvTable::new(folder.join(&name), &["id", "step", "t"]);
        for (id, step, t) in &f.removed {
            log.row_text(&[id.to_string(), step.to_string(), format!("{t:.10e}")]);
        }
        log.flush()?;
        w.files.push(name);
    }
    Ok(RunSummary {
        scene: scene.path.display().to_string(),
        backend: "cpu".into(),
        mesh: f.space.mesh.origin.clone(),
        triangles: f.space.mesh.triangles.len(),
        dofs: f.n_dofs(),
        steps: f.step,
        t: f.t,
        wall_s: t0.elapsed().as_secs_f64(),
        solver: f.solver_description(),
        symbolic_factorizations: 1,
        symbolic_s: f.symbolic_seconds(),
        numeric_factorizations: f.factorizations(),
        solves: f.solves(),
        last_relative_residual: f.last_residual,
        max_cfl,
        newton_iterations,
        stage_seconds: times.0,
        force_coefficients: f.force_coefficients(),
        pressure_drop: f.pressure_drop(),
        cut_elements: f.cover.cut_elements,
        output_folder: folder.display().to_string(),
        files: w.files,
        particles: f.particles.len(),
        contact: ContactSummary { partial_assembly_s: f.partial_assembly_seconds / f.partial_assemblies.max(1) as f64, full_assembly_s: f.full_assembly_seconds, ..contact },
        removed: f.removed.clone(),
    })
}

fn progress_bar(n: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(n);
    bar.set_style(ProgressStyle::with_template("{bar:30} step {pos}/{len} {msg} ETA {eta}").unwrap());
    bar
}
