//! The stage interface of one time step, shared by every backend (DESIGN.md §5), and the
//! per-stage timing every backend reports.

use anyhow::Result;
use std::collections::BTreeMap;
use std::time::Instant;

/// What a solve reports: the relative residual reached, and whether a factorization was reused.
#[derive(Clone, Copy, Debug, Default)]
pub struct SolveInfo {
    pub relative_residual: f64,
    pub factorized: bool,
}

/// A solve that failed numerically (diverged, stalled, not finite, not converged), apart from
/// bad input: `pipeflow run` exits with 3 for it, as for the transient guards.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct NumericalFailure(pub String);

/// The stages of a step. Scenes without particles have nothing to do in the last four.
pub trait Stages {
    fn backend_name(&self) -> &'static str;
    /// Advances the clock to the step about to be solved.
    fn begin_step(&mut self) -> Result<()>;
    /// Characteristics: the history term u^n ∘ X^n at every quadrature point.
    fn advect(&mut self) -> Result<()>;
    /// Matrix (only where it changed) and right-hand side.
    fn assemble(&mut self) -> Result<()>;
    fn solve(&mut self) -> Result<SolveInfo>;
    /// V̂ and ω of each particle: volume averages of the fluid velocity over it.
    fn rigid(&mut self) -> Result<()>;
    /// Projection of V̂ onto the non-overlapping velocities.
    fn contact(&mut self) -> Result<()>;
    /// The fluid velocity inside each particle reset to its projected rigid motion.
    fn correct(&mut self) -> Result<()>;
    /// x += Δt V, θ += Δt ω; particles leaving through the outlet are removed.
    fn move_bodies(&mut self) -> Result<()>;
    /// Waits for the work the stages queued (a device runs them asynchronously), so that each
    /// stage's time is its own and not the next blocking stage's.
    fn settle(&self) -> Result<()> {
        Ok(())
    }
    fn time(&self) -> f64;
    fn step_index(&self) -> usize;
    /// Current velocity (u_x then u_y on the P2 nodes) and pressure (on the vertices).
    fn fields(&self) -> Result<(Vec<f64>, Vec<f64>)>;
}

/// Seconds spent per stage, accumulated over a run.
#[derive(Clone, Debug, Default)]
pub struct StageTimes(pub BTreeMap<String, f64>);

impl StageTimes {
    pub fn time<T>(&mut self, stage: &str, f: impl FnOnce() -> T) -> T {
        let t0 = Instant::now();
        let r = f();
        *self.0.entry(stage.to_string()).or_default() += t0.elapsed().as_secs_f64();
        r
    }
}

/// One time step through the stages in order, each timed to the end of its own work.
pub fn step(b: &mut dyn Stages, times: &mut StageTimes) -> Result<SolveInfo> {
    timed(times, "assemble", b, |b| b.begin_step())?;
    timed(times, "advect", b, |b| b.advect())?;
    timed(times, "assemble", b, |b| b.assemble())?;
    let info = timed(times, "solve", b, |b| b.solve())?;
    timed(times, "rigid", b, |b| b.rigid())?;
    timed(times, "contact", b, |b| b.contact())?;
    timed(times, "correct", b, |b| b.correct())?;
    timed(times, "move", b, |b| b.move_bodies())?;
    Ok(info)
}

fn timed<T>(times: &mut StageTimes, stage: &str, b: &mut dyn Stages, run: impl FnOnce(&mut dyn Stages) -> Result<T>) -> Result<T> {
    times.time(stage, || {
        let out = run(b)?;
        b.settle()?;
        Ok(out)
    })
}
