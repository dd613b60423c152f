//! The scene file's tables and keys, with their defaults (serde, unknown keys rejected).

use super::exact::{exact, exact_option, point_pair};
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub mesh: MeshSpec,
    pub fluid: Fluid,
    pub inlet: Option<InletSpec>,
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    #[serde(default)]
    pub particles: Vec<ParticleSpec>,
    #[serde(default)]
    pub particle_sets: Vec<ParticleSetSpec>,
    #[serde(default)]
    pub contact: ContactSpec,
    pub time: Time,
    #[serde(default)]
    pub penalty: Penalty,
    #[serde(default)]
    pub solver: Solver,
    pub forces: Option<Forces>,
    #[serde(default)]
    pub output: Output,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields, rename_all = "lowercase")]
pub enum MeshKind {
    Channel,
    /// A closed box: walls on all four sides.
    Box,
    /// An x-periodic channel [0, L] × [0, H], walls at y = 0 and H, driven by
    /// `fluid.pressure_gradient`.
    Periodic,
    Gmsh,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    pub kind: MeshKind,
    pub length: Option<f64>,
    pub height: Option<f64>,
    pub nx: Option<usize>,
    pub ny: Option<usize>,
    pub file: Option<PathBuf>,
    pub groups: Option<Groups>,
}

#[derive(Debug, Deserialize, Clone, Default)]
#[serde(deny_unknown_fields)]
pub struct Groups {
    #[serde(default)]
    pub inlet: Vec<String>,
    #[serde(default)]
    pub outlet: Vec<String>,
    #[serde(default)]
    pub wall: Vec<String>,
    #[serde(default)]
    pub obstacle: Vec<String>,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Fluid {
    pub density: f64,
    pub viscosity: f64,
    #[serde(default = "default_gravity", deserialize_with = "exact")]
    pub gravity: [f64; 2],
    /// −dp/dx (Pa/m): the mean pressure gradient that drives a periodic channel.
    #[serde(default)]
    pub pressure_gradient: f64,
}

fn default_gravity() -> [f64; 2] {
    [0.0, -9.81]
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct InletSpec {
    pub u_max: f64,
    #[serde(default)]
    pub ramp_time: f64,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    #[serde(deserialize_with = "exact")]
    pub center: [f64; 2],
    pub radius: f64,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    #[serde(deserialize_with = "exact")]
    pub center: [f64; 2],
    pub radius: f64,
    pub density: f64,
    #[serde(default, deserialize_with = "exact")]
    pub velocity: [f64; 2],
    #[serde(default)]
    pub omega: f64,
}

/// A radius, or a [min, max] range drawn uniformly (its length is checked with the scene).
#[derive(Debug, Deserialize, Clone)]
#[serde(untagged)]
pub enum RadiusSpec {
    One(f64),
    Range(Vec<f64>),
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ParticleSetSpec {
    pub count: usize,
    pub radius: RadiusSpec,
    pub density: f64,
    /// [x0, y0, x1, y1]; default: the whole domain.
    #[serde(default, deserialize_with = "exact_option")]
    pub region: Option<[f64; 4]>,
    pub seed: u64,
    #[serde(default)]
    pub min_gap: f64,
    #[serde(default = "default_attempts")]
    pub max_attempts: usize,
}

fn default_attempts() -> usize {
    1_000_000
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    #[serde(default = "default_contact_method")]
    pub method: ContactMethod,
    #[serde(default = "default_contact_tol")]
    pub tolerance: f64,
    #[serde(default = "default_contact_iter")]
    pub max_iter: usize,
    #[serde(default = "default_contact_safety")]
    pub safety: f64,
    #[serde(default = "default_outlet_rule")]
    pub outlet: OutletSpec,
    /// `explicit`: the projection corrects the particles after the fluid solve; `implicit`:
    /// its force goes back into the solve until they agree (CPU reference only).
    #[serde(default = "default_coupling")]
    pub coupling: CouplingSpec,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum CouplingSpec {
    Explicit,
    Implicit,
}

fn default_coupling() -> CouplingSpec {
    CouplingSpec::Explicit
}

impl Default for ContactSpec {
    fn default() -> Self {
        ContactSpec {
            method: default_contact_method(),
            tolerance: default_contact_tol(),
            max_iter: default_contact_iter(),
            safety: default_contact_safety(),
            outlet: default_outlet_rule(),
            coupling: default_coupling(),
        }
    }
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum ContactMethod {
    Uzawa,
    Nesterov,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum OutletSpec {
    Remove,
    Reinject,
}

fn default_contact_method() -> ContactMethod {
    ContactMethod::Nesterov
}
fn default_contact_tol() -> f64 {
    1e-6
}
fn default_contact_iter() -> usize {
    20_000
}
fn default_contact_safety() -> f64 {
    0.1
}
fn default_outlet_rule() -> OutletSpec {
    OutletSpec::Remove
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Steady,
    Transient,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum SteadyMethod {
    Newton,
    March,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum SchemeSpec {
    Bdf1,
    Bdf2,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Time {
    pub mode: Mode,
    #[serde(default = "default_steady_method")]
    pub steady_method: SteadyMethod,
    pub dt: Option<f64>,
    /// Time of the initial state (s).
    #[serde(default)]
    pub t_start: f64,
    pub t_end: Option<f64>,
    pub steps: Option<usize>,
    #[serde(default = "yes")]
    pub inertia: bool,
    #[serde(default = "default_scheme")]
    pub scheme: SchemeSpec,
    #[serde(default = "default_steady_tol")]
    pub steady_tol: f64,
}

fn default_steady_method() -> SteadyMethod {
    SteadyMethod::Newton
}
fn default_scheme() -> SchemeSpec {
    SchemeSpec::Bdf2
}
fn default_steady_tol() -> f64 {
    1e-10
}
fn yes() -> bool {
    true
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Penalty {
    #[serde(default = "default_epsilon")]
    pub epsilon: f64,
    #[serde(default = "default_cut_levels")]
    pub cut_levels: usize,
    #[serde(default = "default_cut_form")]
    pub cut_form: CutForm,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum CutForm {
    Pointwise,
    Mean,
}

fn default_cut_form() -> CutForm {
    CutForm::Mean
}

impl Default for Penalty {
    fn default() -> Self {
        Penalty { epsilon: default_epsilon(), cut_levels: default_cut_levels(), cut_form: default_cut_form() }
    }
}

fn default_epsilon() -> f64 {
    1e-4
}
fn default_cut_levels() -> usize {
    3
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Solver {
    #[serde(default = "default_newton_max")]
    pub newton_max_iter: usize,
    #[serde(default = "default_max_steps")]
    pub max_steps: usize,
    /// A transient solve ending above this relative residual stops the run (divergence guard).
    #[serde(default = "default_max_residual")]
    pub max_residual: f64,
    /// The run stops when the kinetic energy exceeds this multiple of ½ ρ_f |Ω| U², U the
    /// scene's velocity scale (inlet, pressure drive, or settling speed).
    #[serde(default = "default_energy_limit")]
    pub energy_limit: f64,
    /// The energy budget: the kinetic energy plus the viscous dissipation may exceed the start's
    /// energy plus the work of gravity on the particles and of the inflow by `energy_slack` of
    /// those inputs; beyond, the run stops (or warns, or the check is off).
    #[serde(default = "default_budget")]
    pub energy_budget: BudgetSpec,
    #[serde(default = "default_energy_slack")]
    pub energy_slack: f64,
    /// GPU backend with particles: how far (in smallest element sizes) the particles may move
    /// before the host covers them again for the preconditioners' tables (0: every step).
    #[serde(default)]
    pub gpu_table_drift: f64,
    /// GPU backend with the device's blocks: the inner PCG applies them through their band
    /// factors (two triangular sweeps) instead of their dense inverses.
    #[serde(default)]
    pub gpu_band_factors: bool,
}

impl Default for Solver {
    fn default() -> Self {
        Solver {
            newton_max_iter: default_newton_max(),
            max_steps: default_max_steps(),
            max_residual: default_max_residual(),
            energy_limit: default_energy_limit(),
            energy_budget: default_budget(),
            energy_slack: default_energy_slack(),
            gpu_table_drift: 0.0,
            gpu_band_factors: false,
        }
    }
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum BudgetSpec {
    Stop,
    Warn,
    Off,
}

/// A warning: disks resting on each other or on a wall drive spurious flow (the contact force
/// reaches the fluid only through the correction, after the solve), and stopping would end
/// every such run; `"stop"` holds a scene to the budget.
fn default_budget() -> BudgetSpec {
    BudgetSpec::Warn
}
/// Measured excesses on the shipped scenes' first 20 steps are −0.1% (dfg-2d2) to −16% (pipe-100) of the inputs (the
/// scheme only dissipates); a heavy stack's spurious flow reaches +72% by its tenth step.
fn default_energy_slack() -> f64 {
    0.25
}

fn default_max_residual() -> f64 {
    1e-6
}
fn default_energy_limit() -> f64 {
    100.0
}

fn default_newton_max() -> usize {
    30
}
fn default_max_steps() -> usize {
    100_000
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Forces {
    pub reference_velocity: f64,
    pub reference_length: f64,
    #[serde(default, deserialize_with = "point_pair")]
    pub pressure_probes: Option<[[f64; 2]; 2]>,
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum OutputKind {
    Vtu,
    Forces,
    /// Particle CSV and VTP files.
    Particles,
    /// PNG frames.
    Frames,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Output {
    #[serde(default = "default_kinds")]
    pub kinds: Vec<OutputKind>,
    #[serde(default = "default_interval")]
    pub interval: usize,
    #[serde(default = "default_folder")]
    pub folder: PathBuf,
    /// VTU and VTP arrays: zlib-compressed binary (about a tenth of ASCII's size) or ASCII text.
    #[serde(default = "default_vtk_encoding")]
    pub vtk_encoding: VtkEncodingSpec,
}

impl Default for Output {
    fn default() -> Self {
        Output { kinds: default_kinds(), interval: default_interval(), folder: default_folder(), vtk_encoding: default_vtk_encoding() }
    }
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum VtkEncodingSpec {
    Binary,
    Ascii,
}

impl VtkEncodingSpec {
    pub fn encoding(self) -> crate::output::VtkEncoding {
        match self {
            VtkEncodingSpec::Binary => crate::output::VtkEncoding::Binary,
            VtkEncodingSpec::Ascii => crate::output::VtkEncoding::Ascii,
        }
    }
}

fn default_vtk_encoding() -> VtkEncodingSpec {
    VtkEncodingSpec::Binary
}

fn default_kinds() -> Vec<OutputKind> {
    vec![OutputKind::Vtu, OutputKind::Forces]
}
fn default_interval() -> usize {
    10
}
fn default_folder() -> PathBuf {
    PathBuf::from("out")
}
