//! A fully specified flow problem: what a scene file becomes after validation, and what the
//! validation cases build directly.

use crate::fem::Disk;
use crate::mesh::{Mesh, Role};
use std::sync::Arc;

pub type VectorField = Arc<dyn Fn([f64; 2], f64) -> [f64; 2] + Send + Sync>;
pub type ScalarField = Arc<dyn Fn([f64; 2]) -> f64 + Send + Sync>;

/// Poiseuille inflow u = 4 U_max (y − y0)(y1 − y)/(y1 − y0)², ramped as sin²(πt/2T) over T.
#[derive(Clone, Copy, Debug)]
pub struct Inlet {
    pub u_max: f64,
    pub ramp_time: f64,
    pub y0: f64,
    pub y1: f64,
}

impl Inlet {
    pub fn velocity(&self, y: f64, t: f64) -> [f64; 2] {
        let h = self.y1 - self.y0;
        [self.ramp(t) * 4.0 * self.u_max * (y - self.y0) * (self.y1 - y) / (h * h), 0.0]
    }

    /// The sin² start-up factor of the inflow at time t (1 after `ramp_time`).
    pub fn ramp(&self, t: f64) -> f64 {
        if self.ramp_time > 0.0 && t < self.ramp_time {
            (0.5 * std::f64::consts::PI * t / self.ramp_time).sin().powi(2)
        } else {
            1.0
        }
    }
}

/// How the velocity penalty acts on elements that a body boundary cuts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CutPenalty {
    /// κ ∫_{B∩T} u·v: pointwise; as ε → 0 it locks the whole cut element (a fatter body).
    Pointwise,
    /// κ/|B∩T| (∫_{B∩T} u)·(∫_{B∩T} v): only the mean velocity over the covered part vanishes.
    Mean,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scheme {
    /// First-order characteristics (backward Euler along the trajectories).
    Bdf1,
    /// Second-order characteristics: BDF2 with two feet.
    Bdf2,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeMode {
    /// Steady solve by Newton's method on the (Navier–)Stokes equations.
    SteadyNewton { tol: f64, max_iter: usize },
    /// Steady state by marching until the relative change per step is below `tol`.
    SteadyMarch { tol: f64, max_steps: usize },
    /// A transient run of `steps` steps.
    Transient { steps: usize },
}

/// How the contact projection is solved and stopped.
#[derive(Clone, Copy, Debug)]
pub struct ContactSettings {
    pub method: crate::particles::contact::Method,
    /// Largest allowed violation, relative to the smallest radius.
    pub tolerance: f64,
    pub max_iter: usize,
    /// Extra width of the candidate margin beyond 2Δt max|V̂|, relative to the smallest radius.
    pub safety: f64,
    /// The contact force in the fluid solve (`implicit`, CPU) or only after it (`explicit`).
    pub implicit: bool,
}

impl Default for ContactSettings {
    fn default() -> Self {
        ContactSettings { method: crate::particles::contact::Method::Nesterov, tolerance: 1e-6, max_iter: 20_000, safety: 0.1, implicit: false }
    }
}

/// What happens to a particle whose centre crosses the outlet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutletRule {
    Remove,
    Reinject,
}

/// Forces on obstacles are reported as coefficients 2F/(ρ U² D).
#[derive(Clone, Copy, Debug)]
pub struct ForceScale {
    pub velocity: f64,
    pub length: f64,
}

#[derive(Clone)]
pub struct Problem {
    pub name: String,
    pub mesh: Mesh,
    pub density: f64,
    pub viscosity: f64,
    pub inlet: Option<Inlet>,
    /// Replaces every boundary's Dirichlet data (manufactured solutions).
    pub exact_dirichlet: Option<VectorField>,
    /// Variable fluid viscosity η(x) ≥ `viscosity` (manufactured solutions).
    pub viscosity_field: Option<ScalarField>,
    pub body_force: Option<VectorField>,
    /// Fixed penalized obstacles.
    pub obstacles: Vec<Disk>,
    /// Step-scaled penalty ε: κ = max(ρ/Δt, μ/h²)/ε (DESIGN.md §3).
    pub epsilon: f64,
    pub inertia: bool,
    pub dt: f64,
    pub scheme: Scheme,
    pub mode: TimeMode,
    pub cut_levels: usize,
    pub cut_penalty: CutPenalty,
    pub force_scale: Option<ForceScale>,
    /// Initial particle states.
    pub particles: Vec<crate::particles::Particle>,
    pub gravity: [f64; 2],
    pub contact: ContactSettings,
    pub outlet: OutletRule,
    pub pressure_probes: Option<[[f64; 2]; 2]>,
    /// Time of the initial state.
    pub t_start: f64,
    pub guard: GuardLimits,
    /// The GPU step's `table_drift` (gpu::fluid::GpuSolverSettings).
    pub gpu_table_drift: f64,
    /// The GPU step's `band_factors` (gpu::fluid::GpuSolverSettings).
    pub gpu_band_factors: bool,
}

/// When a transient run is stopped as diverging (besides NaN/Inf, which always stop it).
#[derive(Clone, Copy, Debug)]
pub struct GuardLimits {
    /// Largest relative residual a solve may end with.
    pub max_residual: f64,
    /// Largest kinetic energy, as a multiple of ½ ρ_f |Ω| U² (U: the scene's velocity scale).
    pub energy_limit: f64,
    /// What the energy budget (`run::budget`) does when the kinetic energy and the dissipation
    /// exceed what the start, gravity and the inflow put in, by more than `energy_slack` of it.
    pub energy_budget: BudgetAction,
    pub energy_slack: f64,
}

/// The energy budget's answer to an excess.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BudgetAction {
    Stop,
    Warn,
    Off,
}

impl Default for GuardLimits {
    fn default() -> Self {
        GuardLimits { max_residual: 1e-6, energy_limit: 100.0, energy_budget: BudgetAction::Warn, energy_slack: 0.25 }
    }
}

impl Problem {
    /// A do-nothing outlet fixes the pressure level; without one it is pinned at a vertex.
    pub fn pressure_is_pinned(&self) -> bool {
        self.exact_dirichlet.is_some() || !self.mesh.has_role(Role::Outlet)
    }

    /// Velocity prescribed at a boundary node with these roles, or None for a natural node.
    pub fn dirichlet(&self, roles: &[Role], x: [f64; 2], t: f64) -> Option<[f64; 2]> {
        if roles.is_empty() {
            return None;
        }
        if let Some(g) = &self.exact_dirichlet {
            return Some(g(x, t));
        }
        if roles.iter().any(|r| matches!(r, Role::Wall | Role::Obstacle)) {
            return Some([0.0, 0.0]);
        }
        if roles.contains(&Role::Inlet) {
            return Some(self.inlet.map_or([0.0, 0.0], |i| i.velocity(x[1], t)));
        }
        None
    }

    /// Inlet bounds from the mesh: the y-range of the inlet's vertices.
    pub fn inlet_span(mesh: &Mesh) -> Option<(f64, f64)> {
        let ys: Vec<f64> = mesh.boundary.iter().filter(|e| e.role == Role::Inlet).flat_map(|e| e.v.map(|i| mesh.points[i][1])).collect();
        if ys.is_empty() {
            return None;
        }
        Some((ys.iter().cloned().fold(f64::INFINITY, f64::min), ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max)))
    }

    /// The velocity penalty coefficient of an element of size h.
    pub fn penalty(&self, h: f64) -> f64 {
        let step = if self.inertia && !matches!(self.mode, TimeMode::SteadyNewton { .. }) { self.density / self.dt } else { 0.0 };
        step.max(self.viscosity / (h * h)) / self.epsilon
    }

    pub fn has_body_fitted_obstacle(&self) -> bool {
        self.mesh.has_role(Role::Obstacle)
    }
}
