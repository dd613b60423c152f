//! Rigid disks: their state, reproducible random placement, the cell-list broad phase and the
//! contact projection (DESIGN.md §4).

pub mod broad_phase;
pub mod contact;
pub mod placement;

/// One rigid disk. Angles in radians, SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Particle {
    pub id: usize,
    pub x: [f64; 2],
    pub theta: f64,
    pub v: [f64; 2],
    pub omega: f64,
    pub radius: f64,
    pub density: f64,
}

impl Particle {
    pub fn mass(&self) -> f64 {
        self.density * std::f64::consts::PI * self.radius * self.radius
    }

    /// The mass beyond that of the fluid it displaces (density `rho_f`): what gravity and
    /// inertia act on in the buoyancy form of the momentum equation.
    pub fn excess_mass(&self, rho_f: f64) -> f64 {
        (self.density - rho_f) * std::f64::consts::PI * self.radius * self.radius
    }

    /// Rigid velocity V + ω (x − x_i)^⊥ at a point.
    pub fn rigid_velocity(&self, p: [f64; 2]) -> [f64; 2] {
        [self.v[0] - self.omega * (p[1] - self.x[1]), self.v[1] + self.omega * (p[0] - self.x[0])]
    }

    pub fn contains(&self, p: [f64; 2]) -> bool {
        (p[0] - self.x[0]).powi(2) + (p[1] - self.x[1]).powi(2) < self.radius * self.radius
    }
}
