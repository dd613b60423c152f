//! The accepted range of every numeric scene key, checked before anything is built. Bounds are
//! wide enough for any physical scene in SI units (or a nondimensional one) and keep the step's
//! matrix within f64: beyond them the factorization meets overflowing or vanishing pivots.

use super::schema::*;
use super::SceneError;

/// A numeric key and its closed range [min, max], in `unit`.
pub struct KeyRange {
    pub key: &'static str,
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
}

const fn range(key: &'static str, min: f64, max: f64, unit: &'static str) -> KeyRange {
    KeyRange { key, min, max, unit }
}

/// Every numeric key; an indexed table's keys are named without the index (`particles.radius`).
pub const KEY_RANGES: &[KeyRange] = &[
    range("mesh.length", 1e-6, 1e6, "m"),
    range("mesh.height", 1e-6, 1e6, "m"),
    range("mesh.nx", 1.0, 1e7, "cells"),
    range("mesh.ny", 1.0, 1e7, "cells"),
    range("fluid.density", 1e-6, 1e6, "kg/m³"),
    range("fluid.viscosity", 1e-9, 1e6, "Pa·s"),
    range("fluid.gravity", -1e4, 1e4, "m/s² (each component)"),
    range("fluid.pressure_gradient", -1e9, 1e9, "Pa/m"),
    range("inlet.u_max", -1e4, 1e4, "m/s"),
    range("inlet.ramp_time", 0.0, 1e9, "s"),
    range("obstacles.center", -1e6, 1e6, "m (each coordinate)"),
    range("obstacles.radius", 1e-9, 1e6, "m"),
    range("particles.center", -1e6, 1e6, "m (each coordinate)"),
    range("particles.radius", 1e-9, 1e6, "m"),
    range("particles.density", 1e-6, 1e6, "kg/m³"),
    range("particles.velocity", -1e4, 1e4, "m/s (each component)"),
    range("particles.omega", -1e6, 1e6, "rad/s"),
    range("particle_sets.count", 1.0, 1e7, "disks"),
    range("particle_sets.radius", 1e-9, 1e6, "m (one radius, or each of [min, max])"),
    range("particle_sets.density", 1e-6, 1e6, "kg/m³"),
    range("particle_sets.region", -1e6, 1e6, "m, each of [x0, y0, x1, y1], inside the domain"),
    range("particle_sets.min_gap", 0.0, 1e6, "m"),
    range("particle_sets.max_attempts", 1.0, 1e10, "tries"),
    range("contact.tolerance", 1e-14, 1.0, "× R_min"),
    range("contact.max_iter", 1.0, 1e8, "iterations"),
    range("contact.safety", 0.0, 10.0, "× R_min"),
    range("time.dt", 1e-9, 1e6, "s"),
    range("time.t_start", -1e9, 1e9, "s"),
    range("time.t_end", -1e9, 1e9, "s"),
    range("time.steps", 1.0, 1e9, "steps"),
    range("time.steady_tol", 1e-15, 1.0, "relative"),
    range("penalty.epsilon", 1e-12, 1.0, "step-scaled (DESIGN §3)"),
    range("penalty.cut_levels", 0.0, 6.0, "subdivisions"),
    range("solver.newton_max_iter", 1.0, 1e4, "iterations"),
    range("solver.max_steps", 1.0, 1e9, "steps"),
    range("solver.max_residual", 1e-16, 1.0, "relative"),
    range("solver.energy_limit", 1e-3, 1e12, "× ½ ρ_f area U²"),
    range("solver.energy_slack", 0.0, 1e3, "× the energy put in"),
    range("solver.gpu_table_drift", 0.0, 1e3, "smallest element sizes"),
    range("forces.reference_velocity", 1e-9, 1e9, "m/s"),
    range("forces.reference_length", 1e-9, 1e9, "m"),
    range("forces.pressure_probes", -1e6, 1e6, "m (each coordinate)"),
    range("output.interval", 1.0, 1e9, "steps"),
];

impl KeyRange {
    /// What the key accepts, as an error message says it.
    pub fn accepted(&self) -> String {
        let (lo, hi, unit) = (short(self.min), short(self.max), self.unit);
        if self.min == 1.0 {
            format!("must be at least 1 and at most {hi} ({unit})")
        } else if self.min > 0.0 {
            format!("must be a positive number in [{lo}, {hi}] ({unit})")
        } else if self.min == 0.0 {
            format!("must be zero or positive (≥ 0) and at most {hi} ({unit})")
        } else {
            format!("must be a finite number in [{lo}, {hi}] ({unit})")
        }
    }
}

/// The range of `key` (a key of `KEY_RANGES`).
pub fn key_range(key: &str) -> &'static KeyRange {
    KEY_RANGES.iter().find(|r| r.key == key).unwrap_or_else(|| panic!("no range for scene key {key}"))
}

/// A number as a message shows it: plain where that is short, else in scientific notation.
pub fn short(v: f64) -> String {
    let plain = format!("{v}");
    let ordinary = v == 0.0 || !v.is_finite() || (1e-3..1e6).contains(&v.abs());
    if ordinary && plain.len() <= 12 {
        return plain;
    }
    let sci = format!("{v:.6e}");
    match sci.split_once('e') {
        Some((mantissa, exponent)) if mantissa.contains('.') => format!("{}e{exponent}", mantissa.trim_end_matches('0').trim_end_matches('.')),
        _ => sci,
    }
}

/// Checks every numeric key of `f` against its range. `bad` makes the error for a key.
pub(super) fn check_ranges(f: &SceneFile, bad: &dyn Fn(&str, String) -> SceneError) -> Result<(), SceneError> {
    let mut c = Checker { bad, error: None };
    let m = &f.mesh;
    c.opt("mesh.length", "mesh.length", m.length);
    c.opt("mesh.height", "mesh.height", m.height);
    c.opt("mesh.nx", "mesh.nx", m.nx.map(|v| v as f64));
    c.opt("mesh.ny", "mesh.ny", m.ny.map(|v| v as f64));
    c.one("fluid.density", "fluid.density", f.fluid.density);
    c.one("fluid.viscosity", "fluid.viscosity", f.fluid.viscosity);
    c.all("fluid.gravity", "fluid.gravity", &f.fluid.gravity);
    c.one("fluid.pressure_gradient", "fluid.pressure_gradient", f.fluid.pressure_gradient);
    if let Some(i) = &f.inlet {
        c.one("inlet.u_max", "inlet.u_max", i.u_max);
        c.one("inlet.ramp_time", "inlet.ramp_time", i.ramp_time);
    }
    for (k, o) in f.obstacles.iter().enumerate() {
        c.all(&format!("obstacles[{k}].center"), "obstacles.center", &o.center);
        c.one(&format!("obstacles[{k}].radius"), "obstacles.radius", o.radius);
    }
    for (k, p) in f.particles.iter().enumerate() {
        c.all(&format!("particles[{k}].center"), "particles.center", &p.center);
        c.one(&format!("particles[{k}].radius"), "particles.radius", p.radius);
        c.one(&format!("particles[{k}].density"), "particles.density", p.density);
        c.all(&format!("particles[{k}].velocity"), "particles.velocity", &p.velocity);
        c.one(&format!("particles[{k}].omega"), "particles.omega", p.omega);
    }
    for (k, s) in f.particle_sets.iter().enumerate() {
        c.one(&format!("particle_sets[{k}].count"), "particle_sets.count", s.count as f64);
        let radius = match &s.radius {
            RadiusSpec::One(r) => vec![*r],
            RadiusSpec::Range(r) => r.clone(),
        };
        c.all(&format!("particle_sets[{k}].radius"), "particle_sets.radius", &radius);
        c.one(&format!("particle_sets[{k}].density"), "particle_sets.density", s.density);
        if let Some(r) = &s.region {
            c.all(&format!("particle_sets[{k}].region"), "particle_sets.region", r);
        }
        c.one(&format!("particle_sets[{k}].min_gap"), "particle_sets.min_gap", s.min_gap);
        c.one(&format!("particle_sets[{k}].max_attempts"), "particle_sets.max_attempts", s.max_attempts as f64);
    }
    let ct = &f.contact;
    c.one("contact.tolerance", "contact.tolerance", ct.tolerance);
    c.one("contact.max_iter", "contact.max_iter", ct.max_iter as f64);
    c.one("contact.safety", "contact.safety", ct.safety);
    let t = &f.time;
    c.opt("time.dt", "time.dt", t.dt);
    c.one("time.t_start", "time.t_start", t.t_start);
    c.opt("time.t_end", "time.t_end", t.t_end);
    c.opt("time.steps", "time.steps", t.steps.map(|v| v as f64));
    c.one("time.steady_tol", "time.steady_tol", t.steady_tol);
    c.one("penalty.epsilon", "penalty.epsilon", f.penalty.epsilon);
    c.one("penalty.cut_levels", "penalty.cut_levels", f.penalty.cut_levels as f64);
    let s = &f.solver;
    c.one("solver.newton_max_iter", "solver.newton_max_iter", s.newton_max_iter as f64);
    c.one("solver.max_steps", "solver.max_steps", s.max_steps as f64);
    c.one("solver.max_residual", "solver.max_residual", s.max_residual);
    c.one("solver.energy_limit", "solver.energy_limit", s.energy_limit);
    c.one("solver.energy_slack", "solver.energy_slack", s.energy_slack);
    c.one("solver.gpu_table_drift", "solver.gpu_table_drift", s.gpu_table_drift);
    if let Some(fs) = &f.forces {
        c.one("forces.reference_velocity", "forces.reference_velocity", fs.reference_velocity);
        c.one("forces.reference_length", "forces.reference_length", fs.reference_length);
        if let Some(p) = &fs.pressure_probes {
            c.all("forces.pressure_probes", "forces.pressure_probes", &[p[0][0], p[0][1], p[1][0], p[1][1]]);
        }
    }
    c.one("output.interval", "output.interval", f.output.interval as f64);
    match c.error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Keeps the first error.
struct Checker<'a> {
    bad: &'a dyn Fn(&str, String) -> SceneError,
    error: Option<SceneError>,
}

impl Checker<'_> {
    fn one(&mut self, key: &str, range_key: &str, v: f64) {
        self.all(key, range_key, &[v]);
    }

    fn opt(&mut self, key: &str, range_key: &str, v: Option<f64>) {
        if let Some(v) = v {
            self.one(key, range_key, v);
        }
    }

    fn all(&mut self, key: &str, range_key: &str, values: &[f64]) {
        if self.error.is_some() {
            return;
        }
        let r = key_range(range_key);
        if let Some(v) = values.iter().find(|v| !(**v >= r.min && **v <= r.max)) {
            let got = if values.len() == 1 { short(*v) } else { format!("[{}]", values.iter().map(|x| short(*x)).collect::<Vec<_>>().join(", ")) };
            self.error = Some((self.bad)(key, format!("{}, got {got}", r.accepted())));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_numbers_stay_plain_and_long_ones_turn_scientific() {
        assert_eq!(short(0.1), "0.1");
        assert_eq!(short(-9.81), "-9.81");
        assert_eq!(short(1e300), "1e300");
        assert_eq!(short(1e-300), "1e-300");
        assert_eq!(short(0.1 + 0.2), "3e-1");
        assert_eq!(short(123456789.123), "1.234568e8");
        assert_eq!(short(1e-6), "1e-6");
        assert_eq!(short(1e6), "1e6");
        assert_eq!(short(0.0), "0");
        assert_eq!(short(f64::NAN), "NaN");
        assert_eq!(short(f64::NEG_INFINITY), "-inf");
    }
}
