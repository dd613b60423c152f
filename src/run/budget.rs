//! The energy budget (cpu::energy gives its terms): at every checked step, the kinetic energy
//! of fluid and particles plus the viscous dissipation so far may not exceed the start's kinetic
//! energy plus the work gravity did on the particles' actual displacements plus the power the
//! inflow (or a periodic channel's drive) put in, by more than `solver.energy_slack` of those
//! inputs. A step that creates energy from nothing (a solve that drives flow no force explains)
//! fails it; the kinetic energy bound of `Guard` alone scales with the settling speed and lets
//! such flow grow for many steps.

use crate::cpu::CpuFluid;
use crate::particles::Particle;
use crate::problem::BudgetAction;
use anyhow::{bail, Result};

pub struct EnergyBudget {
    action: BudgetAction,
    slack: f64,
    /// Excesses below this (J/m) are round-off: 1e-9 of the guard's energy scale.
    floor: f64,
    start: f64,
    gravity_work: f64,
    input_work: f64,
    dissipated: f64,
    /// The state of the last check: its time, input and dissipation rates, particles.
    last_t: f64,
    last_rates: [f64; 2],
    last_particles: Vec<Particle>,
    warned: bool,
    /// The newest account.
    pub last: Option<Account>,
}

/// One check's account (J/m).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Account {
    pub kinetic: f64,
    pub dissipated: f64,
    pub start: f64,
    pub gravity_work: f64,
    pub input_work: f64,
    /// The excess the slack allows.
    pub allowed: f64,
}

impl Account {
    /// What the state holds and lost, less what was put in.
    pub fn excess(&self) -> f64 {
        self.kinetic + self.dissipated - (self.start + self.gravity_work + self.input_work)
    }

    /// The start's energy and the works' magnitudes: what the slack is a fraction of.
    pub fn inputs(&self) -> f64 {
        self.start + self.gravity_work.abs() + self.input_work.abs()
    }
}

impl EnergyBudget {
    pub fn new(f: &CpuFluid, energy_scale: f64) -> EnergyBudget {
        let g = &f.problem.guard;
        EnergyBudget {
            action: g.energy_budget,
            slack: g.energy_slack,
            floor: 1e-9 * energy_scale,
            start: f.total_kinetic_energy(),
            gravity_work: 0.0,
            input_work: 0.0,
            dissipated: 0.0,
            last_t: f.t,
            last_rates: [f.input_power(), f.dissipation_rate()],
            last_particles: f.particles.clone(),
            warned: false,
            last: None,
        }
    }

    /// Brings the account up to `f` (the trapezoidal rule in time between checks) and returns it.
    pub fn update(&mut self, f: &CpuFluid) -> Account {
        let dt = f.t - self.last_t;
        let rates = [f.input_power(), f.dissipation_rate()];
        self.input_work += 0.5 * dt * (rates[0] + self.last_rates[0]);
        self.dissipated += 0.5 * dt * (rates[1] + self.last_rates[1]);
        self.gravity_work += f.gravity_work_since(&self.last_particles);
        self.last_t = f.t;
        self.last_rates = rates;
        self.last_particles.clone_from(&f.particles);
        let mut a = Account { kinetic: f.total_kinetic_energy(), dissipated: self.dissipated, start: self.start, gravity_work: self.gravity_work, input_work: self.input_work, allowed: 0.0 };
        a.allowed = self.slack * a.inputs() + self.floor;
        self.last = Some(a);
        a
    }

    /// Updates the account and stops (or warns) where it exceeds its slack.
    pub fn check(&mut self, f: &CpuFluid) -> Result<()> {
        if self.action == BudgetAction::Off {
            return Ok(());
        }
        let a = self.update(f);
        let allowed = a.allowed;
        if a.excess() <= allowed {
            return Ok(());
        }
        let message = format!(
            "step {}, t = {:.6e} s, stage move, field velocity: the energy budget is exceeded by {:.3e} J/m: kinetic energy {:.3e} + dissipated {:.3e}, against the start's {:.3e} + gravity's work on the particles {:.3e} + the inflow's work {:.3e} (solver.energy_slack = {} allows {:.3e}); the flow holds energy no force put in",
            f.step, f.t, a.excess(), a.kinetic, a.dissipated, a.start, a.gravity_work, a.input_work, self.slack, allowed
        );
        match self.action {
            BudgetAction::Stop => bail!("{message} (solver.energy_budget = \"stop\")"),
            _ => {
                if !self.warned {
                    eprintln!("warning: {message} (solver.energy_budget = \"warn\": later excesses are not reported; \"stop\" ends the run)");
                    self.warned = true;
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    const BOX: &str = "[mesh]\nkind = \"box\"\nlength = 1.0\nheight = 1.0\nnx = 4\nny = 4\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[time]\nmode = \"transient\"\ndt = 0.01\nsteps = 1\n";

    fn closed_box(extra: &str) -> CpuFluid {
        CpuFluid::new(Scene::from_str(&format!("{BOX}{extra}"), std::path::Path::new("box.toml")).unwrap().problem).unwrap()
    }

    #[test]
    fn flow_that_nothing_drives_exceeds_the_budget_and_rest_does_not() {
        let mut f = closed_box("[solver]\nenergy_budget = \"stop\"\n");
        let mut budget = EnergyBudget::new(&f, 1.0);
        assert!(budget.check(&f).is_ok());
        // 1 m/s everywhere, out of nothing: ½ ρ |Ω| = 500 J/m with no input at all.
        let nn = f.space.n_velocity_nodes();
        f.x[..nn].iter_mut().for_each(|v| *v = 1.0);
        f.t += 0.01;
        let e = budget.check(&f).unwrap_err().to_string();
        assert!(e.contains("energy budget is exceeded by 5.000e2 J/m") && e.contains("solver.energy_budget = \"stop\""), "{e}");
    }

    #[test]
    fn a_warning_budget_goes_on_and_an_off_one_does_not_look() {
        for (setting, action) in [("warn", BudgetAction::Warn), ("off", BudgetAction::Off)] {
            let mut f = closed_box(&format!("[solver]\nenergy_budget = \"{setting}\"\n"));
            assert_eq!(f.problem.guard.energy_budget, action);
            let mut budget = EnergyBudget::new(&f, 1.0);
            let nn = f.space.n_velocity_nodes();
            f.x[..nn].iter_mut().for_each(|v| *v = 1.0);
            assert!(budget.check(&f).is_ok());
            assert_eq!(budget.last.is_some(), action == BudgetAction::Warn);
        }
    }
}
