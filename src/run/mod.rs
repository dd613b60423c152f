//! `pipeflow run`: drives a scene through its steps, writes the outputs and checkpoints,
//! guards against divergence, stops cleanly on SIGINT/SIGTERM, and summarizes.

pub mod budget;
pub(crate) mod engine;
mod guard;
mod progress;
mod writer;

use crate::backend::{step, StageTimes};
use crate::checkpoint::{checkpoint_path, mesh_hash, prune, Checkpoint, Identity};
use crate::cpu::CpuFluid;
use crate::gpu::Gpu;
use crate::output::CsvTable;
use crate::problem::TimeMode;
use crate::scene::Scene;
use anyhow::{bail, Context, Result};
use engine::Engine;
use guard::Guard;
use progress::Progress;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use writer::Writer;

/// Set by the SIGINT/SIGTERM handler; the run finishes its step, checkpoints and stops.
pub static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

/// Exit codes of `pipeflow run` besides 0 (success) and 2 (bad input or other errors).
pub const EXIT_DIVERGED: u8 = 3;
pub const EXIT_INTERRUPTED: u8 = 4;

#[derive(Default)]
pub struct RunOptions {
    pub out: Option<PathBuf>,
    /// Total number of steps (counted from step 0, also when resuming).
    pub steps: Option<usize>,
    pub overwrite: bool,
    pub progress: bool,
    pub checkpoints: CheckpointPolicy,
    pub resume: Option<PathBuf>,
}

/// When checkpoints are written, and how many are kept.
#[derive(Clone, Debug)]
pub struct CheckpointPolicy {
    pub every_steps: Option<usize>,
    pub every_seconds: Option<f64>,
    pub keep: usize,
}

impl Default for CheckpointPolicy {
    fn default() -> Self {
        CheckpointPolicy { every_steps: None, every_seconds: None, keep: 2 }
    }
}

impl CheckpointPolicy {
    fn enabled(&self) -> bool {
        self.every_steps.is_some() || self.every_seconds.is_some()
    }
}

/// Why a run stopped before its end. Outputs written so far stay complete and indexed.
#[derive(Debug, thiserror::Error)]
pub enum Stopped {
    #[error("{message}; the outputs up to the last good step are complete; last good checkpoint: {}", .checkpoint.as_ref().map_or("none written (use --checkpoint-every)".to_string(), |p| p.display().to_string()))]
    Diverged { message: String, checkpoint: Option<PathBuf> },
    #[error("interrupted after step {step} (t = {t:.6e} s): checkpoint written to {}; resume with: {resume}", .checkpoint.display())]
    Interrupted { step: usize, t: f64, resume: String, checkpoint: PathBuf },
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
    /// Each step's wall seconds in this run (its stages and, where its fields were read, the
    /// read-back and the checks; not the outputs): the first ones hold the matrices' setup.
    pub step_wall_s: Vec<f64>,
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
    /// The newest checkpoint of this run, if any was written.
    pub last_checkpoint: Option<String>,
    /// Peak resident memory of this process and, on the GPU backend, the most device memory
    /// its buffers held at once (bytes; None where not known).
    pub host_peak_bytes: Option<u64>,
    pub device_peak_bytes: Option<u64>,
    /// The energy budget's last account (transient and marching runs whose budget is on).
    pub energy_budget: Option<budget::Account>,
}

/// Contact projection over a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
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
    pub(crate) fn record(&mut self, f: &CpuFluid) {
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
    remove_stale_temporaries(folder)?;
    let probe = folder.join(".pipeflow-write-test");
    std::fs::write(&probe, b"").with_context(|| format!("{}: the output folder is not writable", folder.display()))?;
    std::fs::remove_file(&probe)?;
    Ok(())
}

/// A resume must continue past its checkpoint, into the folder that holds the run's outputs.
fn check_resume(path: &Path, ck: &Checkpoint, folder: &Path, mode: TimeMode) -> Result<()> {
    let last = match mode {
        TimeMode::Transient { steps } => steps,
        TimeMode::SteadyMarch { max_steps, .. } => max_steps,
        TimeMode::SteadyNewton { .. } => 0,
    };
    if ck.fluid.step >= last {
        bail!("{}: the checkpoint is at step {}, and the run ends at step {last}: nothing is left to run; pass --steps above {}", path.display(), ck.fluid.step, ck.fluid.step);
    }
    let missing: Vec<&String> = ck.output.files.iter().filter(|f| !folder.join(f).is_file()).collect();
    if let Some(first) = missing.first() {
        bail!(
            "{}: --resume into {}: {} of the run's earlier outputs are not there ({first} first); resume into the folder the run wrote (--out) so that its index and tables stay whole",
            path.display(),
            folder.display(),
            missing.len()
        );
    }
    Ok(())
}

/// The command line that continues exactly the interrupted run.
fn resume_command(scene: &Scene, opts: &RunOptions, folder: &Path, backend: &str, checkpoint: &Path) -> String {
    let mut args = vec!["pipeflow".to_string(), "run".into(), quoted(&scene.path), "--backend".into(), backend.into(), "--out".into(), quoted(folder)];
    if let Some(n) = opts.steps {
        args.extend(["--steps".into(), n.to_string()]);
    }
    let c = &opts.checkpoints;
    if let Some(n) = c.every_steps {
        args.extend(["--checkpoint-every".into(), n.to_string()]);
    }
    if let Some(s) = c.every_seconds {
        args.extend(["--checkpoint-every-s".into(), s.to_string()]);
    }
    if c.keep != CheckpointPolicy::default().keep {
        args.extend(["--checkpoint-keep".into(), c.keep.to_string()]);
    }
    args.extend(["--resume".into(), quoted(checkpoint)]);
    args.join(" ")
}

/// A path as a POSIX shell reads it back.
fn quoted(p: &Path) -> String {
    let s = p.display().to_string();
    if !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,".contains(&b)) {
        s
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// Temporary files a killed run left behind (`output::is_temporary_name`, never complete
/// outputs); a user's own files, hidden or not, stay.
fn remove_stale_temporaries(folder: &Path) -> Result<()> {
    for e in std::fs::read_dir(folder)?.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if crate::output::is_temporary_name(&name) {
            std::fs::remove_file(e.path()).with_context(|| format!("{}: cannot remove a stale temporary file", e.path().display()))?;
        }
    }
    Ok(())
}

/// The identity a checkpoint of this run carries.
pub fn run_identity(scene: &Scene, f: &CpuFluid) -> Identity {
    Identity {
        scene_path: scene.path.display().to_string(),
        scene_hash: scene.text_hash,
        mesh_origin: f.space.mesh.origin.clone(),
        mesh_hash: mesh_hash(&f.space.mesh),
        backend: "cpu".into(),
        dofs: f.n_dofs(),
    }
}

/// Checkpoints of one run: where they go, when they are due, the last one written.
struct Checkpointer {
    policy: CheckpointPolicy,
    identity: Identity,
    folder: PathBuf,
    stem: String,
    last_written: Option<PathBuf>,
    last_at: Instant,
}

impl Checkpointer {
    fn due(&self, step: usize) -> bool {
        self.policy.every_steps.is_some_and(|n| step.is_multiple_of(n)) || self.policy.every_seconds.is_some_and(|s| self.last_at.elapsed().as_secs_f64() >= s)
    }

    fn write(&mut self, f: &CpuFluid, w: &Writer, max_cfl: f64, contact: &ContactSummary) -> Result<PathBuf> {
        let mut output = w.state();
        output.max_cfl = max_cfl;
        output.contact = contact.clone();
        let ck = Checkpoint { identity: self.identity.clone(), fluid: f.snapshot(), output };
        let path = checkpoint_path(&self.folder, &self.stem, f.step);
        ck.write(&path).with_context(|| format!("{}: cannot write the checkpoint", path.display()))?;
        prune(&self.folder, &self.stem, self.policy.keep.max(1)).with_context(|| format!("{}: cannot remove old checkpoints", self.folder.display()))?;
        self.last_written = Some(path.clone());
        self.last_at = Instant::now();
        Ok(path)
    }
}

pub fn run_scene(scene: &Scene, opts: &RunOptions) -> Result<RunSummary> {
    run_scene_on(scene, opts, None)
}

/// Runs on the GPU step when a device is given (particle-free transient scenes with an outlet).
pub fn run_scene_on(scene: &Scene, opts: &RunOptions, gpu: Option<Gpu>) -> Result<RunSummary> {
    let t0 = Instant::now();
    let folder = opts.out.clone().unwrap_or_else(|| scene.output_folder());
    let mut problem = scene.problem.clone();
    if let (Some(n), TimeMode::Transient { .. }) = (opts.steps, problem.mode) {
        problem.mode = TimeMode::Transient { steps: n };
    }
    if let (Some(n), TimeMode::SteadyMarch { tol, .. }) = (opts.steps, problem.mode) {
        problem.mode = TimeMode::SteadyMarch { tol, max_steps: n };
    }
    let steady_newton = matches!(problem.mode, TimeMode::SteadyNewton { .. });
    if steady_newton && (opts.resume.is_some() || opts.checkpoints.enabled() || opts.steps.is_some()) {
        bail!("{}: key `time.mode`: a steady Newton solve is one solve; --steps, checkpoints and --resume are for transient and marching runs", scene.path.display());
    }
    // Read the checkpoint before anything is written, so a bad one costs nothing.
    let resumed = opts.resume.as_ref().map(|p| Checkpoint::read(p).map(|c| (p.clone(), c))).transpose()?;
    let mut engine = Engine::new(problem, gpu).with_context(|| scene.path.display().to_string())?;
    let mut identity = run_identity(scene, engine.host());
    if engine.is_gpu() {
        identity.backend = "gpu".into();
    }
    if let Some((path, ck)) = &resumed {
        identity.check_matches(&ck.identity, path)?;
        check_resume(path, ck, &folder, engine.host().problem.mode)?;
    }
    prepare_output(&folder, opts.overwrite || resumed.is_some())?;
    let mut w = Writer::new(folder.clone(), engine.host(), &scene.file.output.kinds, scene.file.output.vtk_encoding.encoding());
    let stem = w.stem.clone();
    let mut times = StageTimes::default();
    let interval = scene.file.output.interval;
    let mut newton_iterations = None;
    let mut contact = ContactSummary::default();
    let mut energy_budget = None;
    let mut max_cfl: f64 = 0.0;
    let mut step_wall_s = Vec::new();
    let mut checkpointer = Checkpointer { policy: opts.checkpoints.clone(), identity, folder: folder.clone(), stem: stem.clone(), last_written: None, last_at: Instant::now() };
    let mode = engine.host().problem.mode;
    match mode {
        TimeMode::SteadyNewton { tol, max_iter } => {
            let mut spinner = Progress::iterations(opts.progress && engine.is_gpu());
            // A GPU steady solve takes minutes: an interrupt (Ctrl-C, SIGTERM) ends it.
            let mut show = |it: usize, residual: f64| {
                spinner.advance(format!("steady iteration {it}, relative nonlinear residual {residual:.2e}"));
                !STOP_REQUESTED.load(Ordering::SeqCst)
            };
            let solved = times.time("solve", || engine.solve_steady(tol, max_iter, &mut show));
            spinner.finish();
            newton_iterations = Some(solved?);
            let f = engine.host();
            w.forces(f);
            w.output(f)?;
        }
        TimeMode::SteadyMarch { .. } | TimeMode::Transient { .. } => {
            let (steps, tol) = match mode {
                TimeMode::SteadyMarch { tol, max_steps } => (max_steps, Some(tol)),
                TimeMode::Transient { steps } => (steps, None),
                _ => unreachable!(),
            };
            match resumed {
                Some((path, ck)) => {
                    engine.restore(ck.fluid).with_context(|| format!("{}: cannot resume", path.display()))?;
                    w.restore(&ck.output)?;
                    max_cfl = ck.output.max_cfl;
                    contact = ck.output.contact;
                    checkpointer.last_written = Some(path);
                }
                None => w.output(engine.host())?,
            }
            let mut guard = Guard::new(engine.host());
            let mut bar = Progress::steps(steps as u64, opts.progress);
            let first_step = engine.step();
            bar.set_position(first_step as u64);
            let loop_start = Instant::now();
            let mut converged = false;
            while engine.step() < steps {
                // The GPU's fields come back only when something reads them.
                let next = engine.step() + 1;
                let mut read = !engine.is_gpu() || tol.is_some() || w.forces.is_some() || next % interval == 0 || checkpointer.due(next) || next == steps;
                let mut stopping = false;
                let clock = Instant::now();
                let checked = step(engine.stages(), &mut times).and_then(|info| {
                    guard.check_solve(engine.host(), engine.step(), &info)?;
                    // An interrupt is answered with a checkpoint of this step: read and check it first.
                    stopping = STOP_REQUESTED.load(Ordering::SeqCst);
                    read |= stopping;
                    if read {
                        engine.sync()?;
                        guard.check(engine.host(), &info)?;
                    }
                    Ok(())
                });
                step_wall_s.push(clock.elapsed().as_secs_f64());
                if let Err(e) = checked {
                    bar.finish();
                    w.flush()?;
                    return Err(Stopped::Diverged { message: format!("{e:#}"), checkpoint: checkpointer.last_written.clone() }.into());
                }
                let f = engine.host();
                if read {
                    max_cfl = max_cfl.max(f.cfl());
                }
                w.forces(f);
                let change = if read { f.relative_change() } else { f64::NAN };
                if !f.particles.is_empty() {
                    contact.record(f);
                }
                if f.step % interval == 0 {
                    w.output(f)?;
                }
                if read && checkpointer.due(f.step) {
                    w.flush()?;
                    checkpointer.write(f, &w, max_cfl, &contact)?;
                }
                if stopping {
                    bar.finish();
                    w.flush()?;
                    let path = checkpointer.write(f, &w, max_cfl, &contact)?;
                    let resume = resume_command(scene, opts, &folder, &checkpointer.identity.backend, &path);
                    return Err(Stopped::Interrupted { step: f.step, t: f.t, resume, checkpoint: path }.into());
                }
                let rate = (f.step - first_step) as f64 / loop_start.elapsed().as_secs_f64();
                let extra = if f.particles.is_empty() { String::new() } else { format!(", contact {} it", f.last_contact.iterations) };
                bar.advance(format!("t = {:.4e} s, {:.2} steps/s, change {:.2e}{extra}", f.t, rate, change));
                if let Some(tol) = tol {
                    if change < tol {
                        converged = true;
                        break;
                    }
                }
            }
            bar.finish();
            energy_budget = guard.budget.last;
            engine.sync()?;
            let f = engine.host();
            if f.step % interval != 0 {
                w.output(f)?;
            }
            if let Some(tol) = tol {
                if !converged {
                    return Err(crate::backend::NumericalFailure(format!("steady marching did not reach a relative change of {tol:.1e} in {} steps (last {:.3e})", f.step, f.relative_change())).into());
                }
            }
            w.flush()?;
            if checkpointer.policy.enabled() && checkpointer.last_written.as_ref() != Some(&checkpoint_path(&folder, &stem, f.step)) {
                checkpointer.write(f, &w, max_cfl, &contact)?;
            }
        }
    }
    let backend = engine.name();
    let f = engine.host();
    w.flush()?;
    if w.particles.is_some() && !f.removed.is_empty() {
        let name = format!("{stem}_removed.csv");
        let mut log = CsvTable::new(folder.join(&name), &["id", "step", "t"]);
        for (id, step, t) in &f.removed {
            log.row_text(&[id.to_string(), step.to_string(), format!("{t:.10e}")]);
        }
        log.flush()?;
        if !w.files.contains(&name) {
            w.files.push(name);
        }
    }
    Ok(RunSummary {
        scene: scene.path.display().to_string(),
        backend,
        mesh: f.space.mesh.origin.clone(),
        triangles: f.space.mesh.triangles.len(),
        dofs: f.n_dofs(),
        steps: f.step,
        t: f.t,
        wall_s: t0.elapsed().as_secs_f64(),
        step_wall_s,
        solver: if let Engine::Gpu(g) = &engine { g.solver_description() } else { f.solver_description() },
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
        last_checkpoint: checkpointer.last_written.map(|p| p.display().to_string()),
        host_peak_bytes: crate::memory::host_peak_bytes(),
        device_peak_bytes: if let Engine::Gpu(g) = &engine { Some(g.peak_buffer_bytes()) } else { None },
        energy_budget,
    })
}

impl RunSummary {
    /// The median, least and most step time after the first `skip` steps (None where no step
    /// is left).
    pub fn step_time_spread(&self, skip: usize) -> Option<[f64; 3]> {
        let mut rest: Vec<f64> = self.step_wall_s.iter().skip(skip).copied().collect();
        if rest.is_empty() {
            return None;
        }
        rest.sort_by(f64::total_cmp);
        let n = rest.len();
        let median = if n % 2 == 1 { rest[n / 2] } else { 0.5 * (rest[n / 2 - 1] + rest[n / 2]) };
        Some([median, rest[0], rest[n - 1]])
    }
}
