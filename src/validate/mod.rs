//! Validation cases: each runs a problem with a known answer and reports every quantity with its
//! reference, relative error and tolerance.

pub mod contact;
pub mod dfg;
mod mms;
pub mod multigrid;
mod particles;
mod penalty;
pub(crate) mod poiseuille;
pub mod rotation;
pub mod sediment;
pub mod settling;

use serde::Serialize;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct Quantity {
    pub name: String,
    pub value: f64,
    pub reference: f64,
    pub rel_error: f64,
    pub tolerance: f64,
    pub passed: bool,
}

impl Quantity {
    /// A value held against a reference with a relative tolerance.
    pub fn relative(name: impl Into<String>, value: f64, reference: f64, tolerance: f64) -> Self {
        let rel_error = ((value - reference) / reference).abs();
        Quantity { name: name.into(), value, reference, rel_error, tolerance, passed: rel_error <= tolerance }
    }

    /// A value that must lie in [lo, hi]; reported against the interval's midpoint.
    pub fn within(name: impl Into<String>, value: f64, lo: f64, hi: f64) -> Self {
        let mid = 0.5 * (lo + hi);
        let rel_error = ((value - mid) / mid).abs();
        Quantity { name: name.into(), value, reference: mid, rel_error, tolerance: (hi - mid) / mid.abs(), passed: value >= lo && value <= hi }
    }

    /// A value that must be at least `min` (observed convergence rates).
    pub fn at_least(name: impl Into<String>, value: f64, min: f64) -> Self {
        Quantity { name: name.into(), value, reference: min, rel_error: ((value - min) / min).abs(), tolerance: f64::INFINITY, passed: value >= min }
    }

    /// A measurement reported beside the others, with nothing to pass (DOFs, iterations).
    pub fn info(name: impl Into<String>, value: f64) -> Self {
        Quantity { name: name.into(), value, reference: f64::NAN, rel_error: f64::NAN, tolerance: f64::NAN, passed: true }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub passed: bool,
    pub wall_s: f64,
    pub quantities: Vec<Quantity>,
    /// Free-form lines: meshes, DOFs, iteration counts.
    pub notes: Vec<String>,
}

type CaseFn = fn(&mut Vec<Quantity>, &mut Vec<String>) -> anyhow::Result<()>;

/// Every validation case, by name.
pub const CASES: [(&str, CaseFn); 12] = [
    ("poiseuille", poiseuille::run),
    ("mms-stokes", mms::run),
    ("dfg-2d1", dfg::steady_body_fitted),
    ("dfg-2d1-penalized", dfg::steady_penalized),
    ("dfg-2d2", dfg::periodic_body_fitted),
    ("contact-projection", contact::run),
    ("particle-area", particles::run),
    ("free-rotation", rotation::run),
    ("sediment-bed", sediment::run),
    ("settling", settling::run),
    ("penalty-convergence", penalty::run),
    ("laplacian-multigrid", multigrid::run),
];

pub fn case_names() -> Vec<&'static str> {
    CASES.iter().map(|(n, _)| *n).collect()
}

pub fn run_case(name: &str) -> anyhow::Result<CaseResult> {
    let (_, f) = CASES.iter().find(|(n, _)| *n == name).ok_or_else(|| anyhow::anyhow!("unknown validation case `{name}`; known: {}", case_names().join(", ")))?;
    let t0 = Instant::now();
    let mut q = Vec::new();
    let mut notes = Vec::new();
    f(&mut q, &mut notes)?;
    let passed = q.iter().all(|x| x.passed);
    Ok(CaseResult { name: name.to_string(), passed, wall_s: t0.elapsed().as_secs_f64(), quantities: q, notes })
}

/// Least-squares slope of log(err) against log(h).
pub fn fitted_rate(h: &[f64], err: &[f64]) -> f64 {
    let xs: Vec<f64> = h.iter().map(|v| v.ln()).collect();
    let ys: Vec<f64> = err.iter().map(|v| v.ln()).collect();
    let n = xs.len() as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    sxy / sxx
}

/// The crate's `cases/` folder (scene files and meshes).
pub fn cases_dir() -> std::path::PathBuf {
    let here = std::path::PathBuf::from("cases");
    if here.join("meshes").is_dir() {
        return here;
    }
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("cases")
}
