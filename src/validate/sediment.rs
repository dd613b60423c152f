//! `sediment-bed`: 1000 disks settling into a packed bed (cases/sediment-bed.toml). At every
//! step no overlap beyond 1e-6·R between particles or with the walls; the projection must
//! really act (constraints ending with λ > 0), or the case fails.

use super::{cases_dir, Quantity};
use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::particles::broad_phase::candidate_pairs;
use crate::problem::TimeMode;
use crate::scene::Scene;
use anyhow::Result;
use std::time::Instant;

/// The smallest gap between particles and with the box walls, relative to R_min.
pub fn smallest_gap_over_r(f: &CpuFluid) -> f64 {
    let (lo, hi) = f.space.mesh.bounds();
    let ps = &f.particles;
    let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut gap = f64::INFINITY;
    for p in ps {
        gap = gap.min((p.x[0] - lo[0]).min(hi[0] - p.x[0]).min(p.x[1] - lo[1]).min(hi[1] - p.x[1]) - p.radius);
    }
    for (i, j) in candidate_pairs(ps, 0.1 * r_min) {
        gap = gap.min((ps[i].x[0] - ps[j].x[0]).hypot(ps[i].x[1] - ps[j].x[1]) - ps[i].radius - ps[j].radius);
    }
    gap / r_min
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let scene = Scene::load(&cases_dir().join("sediment-bed.toml"))?;
    let TimeMode::Transient { steps } = scene.problem.mode else { anyhow::bail!("sediment-bed.toml must be transient") };
    let t0 = Instant::now();
    let mut f = CpuFluid::new(scene.problem)?;
    let mut times = StageTimes::default();
    let (mut worst_gap, mut max_active, mut steps_active, mut max_it, mut sum_it) = (f64::INFINITY, 0usize, 0usize, 0usize, 0usize);
    for _ in 0..steps {
        step(&mut f, &mut times)?;
        worst_gap = worst_gap.min(smallest_gap_over_r(&f));
        let c = &f.last_contact;
        max_active = max_active.max(c.active);
        steps_active += (c.active > 0) as usize;
        max_it = max_it.max(c.iterations);
        sum_it += c.iterations;
    }
    let secs = t0.elapsed().as_secs_f64();
    let mean_y = f.particles.iter().map(|p| p.x[1]).sum::<f64>() / f.particles.len() as f64;
    notes.push(format!("{} particles, {} DOFs, {steps} steps in {secs:.0} s ({:.2} s/step), mean height at the end {mean_y:.4} m", f.particles.len(), f.n_dofs(), secs / steps as f64));
    notes.push(format!("projection: {steps_active} steps with active constraints, up to {max_active} active, iterations mean {:.1} / max {max_it}", sum_it as f64 / steps as f64));
    let stages: Vec<String> = times.0.iter().map(|(k, v)| format!("{k} {:.1} s", v)).collect();
    notes.push(format!("stages: {}", stages.join(", ")));
    let overlap = (-worst_gap).max(0.0);
    q.push(Quantity { name: "max overlap / R".into(), value: overlap, reference: 0.0, rel_error: overlap, tolerance: 1e-6, passed: overlap <= 1e-6 });
    q.push(Quantity { name: "max active constraints".into(), value: max_active as f64, reference: 1.0, rel_error: f64::NAN, tolerance: f64::NAN, passed: max_active > 0 });
    Ok(())
}
