//! The terms of the kinetic energy balance of the penalized system (buoyancy form):
//! d/dt [½ ρ_f ∫|u|² + Σ ½ (m_i − m_f,i)|V_i|² + ½ (I_i − I_f,i) ω_i²]
//!   = Σ (m_i − m_f,i) g·V_i + (inflow power) + (pressure-drive power) − ∫ 2μ |D(u)|² − …,
//! the dots being losses (penalty, outflow, the scheme's numerical dissipation) that only lower
//! the left side. `run::budget` holds a run to it.

use super::fluid::CpuFluid;
use crate::fem::basis::{bary_gradients, p2_gradients, p2_values};
use crate::fem::quadrature::RULE7;
use crate::mesh::Role;

impl CpuFluid {
    /// Kinetic energy of fluid and particles (J/m): ½ ρ_f ∫ |u|² over the domain plus each
    /// particle's excess over the fluid it displaces.
    pub fn total_kinetic_energy(&self) -> f64 {
        let rho_f = self.problem.density;
        let particles: f64 = self
            .particles
            .iter()
            .map(|p| {
                let excess = p.excess_mass(rho_f);
                0.5 * excess * (p.v[0] * p.v[0] + p.v[1] * p.v[1]) + 0.25 * excess * p.radius * p.radius * p.omega * p.omega
            })
            .sum();
        self.kinetic_energy() + particles
    }

    /// Viscous dissipation rate ∫ 2μ D(u):D(u) (W/m), 7-point rule (exact for P2 velocities).
    pub fn dissipation_rate(&self) -> f64 {
        let nn = self.space.n_velocity_nodes();
        let mu = self.problem.viscosity;
        let mesh = &self.space.mesh;
        let mut total = 0.0;
        for (t, el) in self.space.elements.iter().enumerate() {
            let v = mesh.triangles[t].map(|i| mesh.points[i]);
            let (g, area) = bary_gradients(&v);
            let (ux, uy) = (el.map(|a| self.x[a]), el.map(|a| self.x[nn + a]));
            for (l, w) in RULE7 {
                let d = p2_gradients(l, &g);
                let grad = |u: &[f64; 6], k: usize| (0..6).map(|a| d[a][k] * u[a]).sum::<f64>();
                let (dxx, dyy, dxy) = (grad(&ux, 0), grad(&uy, 1), 0.5 * (grad(&ux, 1) + grad(&uy, 0)));
                total += w * area * 2.0 * mu * (dxx * dxx + dyy * dyy + 2.0 * dxy * dxy);
            }
        }
        total
    }

    /// Power the boundary and the drive put into the fluid (W/m): at inflow edges
    /// ∫ (p + ½ ρ |u|²) u·n_in (two-point Gauss on each edge), and a periodic channel's mean
    /// pressure gradient G ∫ u_x. Outflow terms, which carry energy out, are left out.
    pub fn input_power(&self) -> f64 {
        let mesh = &self.space.mesh;
        let (lo, hi) = mesh.bounds();
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let rho = self.problem.density;
        let mut power = 0.0;
        for e in mesh.boundary.iter().filter(|e| e.role == Role::Inlet) {
            let (a, b) = (mesh.points[e.v[0]], mesh.points[e.v[1]]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let mut n = [(b[1] - a[1]) / len, (a[0] - b[0]) / len];
            let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
            if n[0] * (centre[0] - mid[0]) + n[1] * (centre[1] - mid[1]) < 0.0 {
                n = [-n[0], -n[1]];
            }
            for s in [0.5 - 0.5 / 3f64.sqrt(), 0.5 + 0.5 / 3f64.sqrt()] {
                let x = [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])];
                let u = self.velocity_at_point(x);
                let flux = u[0] * n[0] + u[1] * n[1];
                power += 0.5 * len * (self.pressure_at(x) + 0.5 * rho * (u[0] * u[0] + u[1] * u[1])) * flux;
            }
        }
        if let Some(force) = &self.problem.body_force {
            let nn = self.space.n_velocity_nodes();
            for (t, el) in self.space.elements.iter().enumerate() {
                let v = mesh.triangles[t].map(|i| mesh.points[i]);
                let area = mesh.area(t);
                for (l, w) in RULE7 {
                    let phi = p2_values(l);
                    let f = force(crate::fem::basis::point(&v, l), self.t);
                    let u = [(0..6).map(|a| phi[a] * self.x[el[a]]).sum::<f64>(), (0..6).map(|a| phi[a] * self.x[nn + el[a]]).sum::<f64>()];
                    power += w * area * (f[0] * u[0] + f[1] * u[1]);
                }
            }
        }
        power
    }

    /// Σ (m_i − m_f,i) g·(x_i − x_i⁰) over the particles in both lists (by id; the shortest
    /// periodic offset): the work gravity did on them between two states. A particle that
    /// moved more than half the domain's length was re-injected at the inlet: no work on that.
    pub fn gravity_work_since(&self, before: &[crate::particles::Particle]) -> f64 {
        let (g, rho_f) = (self.problem.gravity, self.problem.density);
        let (lo, hi) = self.space.mesh.bounds();
        let earlier: std::collections::HashMap<usize, [f64; 2]> = before.iter().map(|p| (p.id, p.x)).collect();
        self.particles
            .iter()
            .filter_map(|p| {
                let d = self.space.mesh.offset(p.x, *earlier.get(&p.id)?);
                (d[0].abs() < 0.5 * (hi[0] - lo[0])).then(|| p.excess_mass(rho_f) * (g[0] * d[0] + g[1] * d[1]))
            })
            .sum()
    }
}
