//! Scene files (TOML). Parsing rejects unknown keys; validation rejects bad values before
//! anything runs, each error naming the file, the key and the problem.

use crate::fem::Disk;
use crate::mesh::{channel, read_gmsh, Mesh, Role};
use crate::problem::{CutPenalty, ForceScale, Inlet, Problem, Scheme, TimeMode};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{file}: cannot read the scene: {problem}")]
    Read { file: String, problem: String },
    #[error("{file}: {problem}")]
    Parse { file: String, problem: String },
    #[error("{file}: key `{key}`: {problem}")]
    Invalid { file: String, key: String, problem: String },
}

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
    #[serde(default = "default_gravity")]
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
    pub center: [f64; 2],
    pub radius: f64,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    pub center: [f64; 2],
    pub radius: f64,
    pub density: f64,
    #[serde(default)]
    pub velocity: [f64; 2],
    #[serde(default)]
    pub omega: f64,
}

/// A radius, or a [min, max] range drawn uniformly.
#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(untagged)]
pub enum RadiusSpec {
    One(f64),
    Range([f64; 2]),
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ParticleSetSpec {
    pub count: usize,
    pub radius: RadiusSpec,
    pub density: f64,
    /// [x0, y0, x1, y1]; default: the whole domain.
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
}

impl Default for ContactSpec {
    fn default() -> Self {
        ContactSpec { method: default_contact_method(), tolerance: default_contact_tol(), max_iter: default_contact_iter(), safety: default_contact_safety(), outlet: default_outlet_rule() }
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
}

impl Default for Solver {
    fn default() -> Self {
        Solver { newton_max_iter: default_newton_max(), max_steps: default_max_steps() }
    }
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
}

impl Default for Output {
    fn default() -> Self {
        Output { kinds: default_kinds(), interval: default_interval(), folder: default_folder() }
    }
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

/// A validated scene: the problem to solve and where its output goes.
pub struct Scene {
    pub path: PathBuf,
    pub file: SceneFile,
    pub problem: Problem,
    /// Accepted but doubtful settings, each naming the file and the key.
    pub warnings: Vec<String>,
}

impl Scene {
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SceneError::Read { file: name.clone(), problem: e.to_string() })?;
        Scene::from_str(&text, path)
    }

    /// Parses and validates `text` as if read from `path` (relative mesh paths resolve there).
    pub fn from_str(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let name = path.display().to_string();
        let file: SceneFile = toml::from_str(text).map_err(|e| SceneError::Parse { file: name.clone(), problem: parse_message(&e, text) })?;
        let problem = build(&file, path)?;
        let warnings = warnings(&problem, path);
        Ok(Scene { path: path.to_path_buf(), file, problem, warnings })
    }

    /// The same scene on another Gmsh file (a mesh level study), resolved like `mesh.file`.
    pub fn with_mesh_file(&self, mesh_file: &str) -> Result<Scene, SceneError> {
        let mut file = self.file.clone();
        file.mesh.file = Some(PathBuf::from(mesh_file));
        let problem = build(&file, &self.path)?;
        let warnings = warnings(&problem, &self.path);
        Ok(Scene { path: self.path.clone(), file, problem, warnings })
    }

    pub fn output_folder(&self) -> PathBuf {
        self.file.output.folder.clone()
    }
}

/// A mesh coarser than R/2 cannot resolve the particles (DESIGN.md §6).
fn warnings(p: &Problem, path: &Path) -> Vec<String> {
    let mut w = Vec::new();
    if let Some(r) = p.particles.iter().map(|q| q.radius).reduce(f64::min) {
        let h = p.mesh.max_element_size();
        if h > 0.5 * r {
            w.push(format!("{}: key `mesh`: the mesh is too coarse for the particles: h = {h:.3e} m > R/2 = {:.3e} m (R = {r:.3e} m); rigidity and contacts will be poorly resolved", path.display(), 0.5 * r));
        }
    }
    w
}

fn parse_message(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_string();
    let Some(span) = e.span() else { return msg };
    let start = span.start.min(text.len());
    let line = text[..start].matches('\n').count() + 1;
    // Name the key as `table.key` from the line and the last table header above it.
    let mut table = String::new();
    for l in text.lines().take(line) {
        let l = l.trim();
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
        }
    }
    let here = text.lines().nth(line - 1).unwrap_or("").trim();
    let key = match here.split_once('=') {
        Some((k, _)) if !here.starts_with('[') => if table.is_empty() { k.trim().to_string() } else { format!("{table}.{}", k.trim()) },
        _ => table,
    };
    if key.is_empty() {
        format!("line {line}: {msg}")
    } else {
        format!("line {line}, key `{key}`: {msg}")
    }
}

fn build(f: &SceneFile, path: &Path) -> Result<Problem, SceneError> {
    let file = path.display().to_string();
    let bad = |key: &str, problem: String| SceneError::Invalid { file: file.clone(), key: key.to_string(), problem };
    let positive = |key: &str, v: f64| if v > 0.0 && v.is_finite() { Ok(()) } else { Err(bad(key, format!("must be a positive number, got {v}"))) };
    positive("fluid.density", f.fluid.density)?;
    positive("fluid.viscosity", f.fluid.viscosity)?;
    positive("penalty.epsilon", f.penalty.epsilon)?;
    if f.penalty.cut_levels > 6 {
        return Err(bad("penalty.cut_levels", format!("at most 6 (4^6 sub-triangles per cut element), got {}", f.penalty.cut_levels)));
    }
    let mesh = build_mesh(&f.mesh, path, &bad)?;
    let (lo, hi) = mesh.bounds();

    let inlet = match (&f.inlet, mesh.has_role(Role::Inlet)) {
        (Some(i), true) => {
            if !i.u_max.is_finite() {
                return Err(bad("inlet.u_max", format!("must be a finite number, got {}", i.u_max)));
            }
            if !(i.ramp_time >= 0.0) {
                return Err(bad("inlet.ramp_time", format!("must be zero or positive, got {}", i.ramp_time)));
            }
            let (y0, y1) = Problem::inlet_span(&mesh).unwrap();
            Some(Inlet { u_max: i.u_max, ramp_time: i.ramp_time, y0, y1 })
        }
        (None, true) => return Err(bad("inlet", "the mesh has an inlet boundary but the scene has no [inlet] table".into())),
        (Some(_), false) => return Err(bad("inlet", "the mesh has no inlet boundary".into())),
        (None, false) => None,
    };

    let mut obstacles = Vec::new();
    for (k, o) in f.obstacles.iter().enumerate() {
        let key = format!("obstacles[{k}]");
        positive(&format!("{key}.radius"), o.radius)?;
        let (c, r) = (o.center, o.radius);
        if c[0] - r < lo[0] || c[0] + r > hi[0] || c[1] - r < lo[1] || c[1] + r > hi[1] {
            return Err(bad(&format!("{key}.center"), format!("the disk of radius {r} at ({}, {}) leaves the domain [{}, {}] x [{}, {}]", c[0], c[1], lo[0], hi[0], lo[1], hi[1])));
        }
        for (j, p) in f.obstacles[..k].iter().enumerate() {
            let d = ((p.center[0] - c[0]).powi(2) + (p.center[1] - c[1]).powi(2)).sqrt();
            if d < p.radius + r {
                return Err(bad(&format!("{key}.center"), format!("overlaps obstacles[{j}] (centre distance {d}, radii {} + {r})", p.radius)));
            }
        }
        obstacles.push(Disk { center: c, radius: r });
    }

    let particles = build_particles(f, &mesh, &obstacles, &bad)?;
    if f.fluid.pressure_gradient != 0.0 && mesh.period.is_none() {
        return Err(bad("fluid.pressure_gradient", "drives periodic channels only (mesh.kind = \"periodic\")".into()));
    }
    if !f.fluid.pressure_gradient.is_finite() {
        return Err(bad("fluid.pressure_gradient", format!("must be a finite number, got {}", f.fluid.pressure_gradient)));
    }
    let drive = f.fluid.pressure_gradient;
    let body_force: Option<crate::problem::VectorField> = (drive != 0.0).then(|| std::sync::Arc::new(move |_x: [f64; 2], _t: f64| [drive, 0.0]) as crate::problem::VectorField);
    let c = &f.contact;
    positive("contact.tolerance", c.tolerance)?;
    if !(c.safety >= 0.0) {
        return Err(bad("contact.safety", format!("must be zero or positive, got {}", c.safety)));
    }
    let contact = crate::problem::ContactSettings {
        method: if c.method == ContactMethod::Uzawa { crate::particles::contact::Method::Uzawa } else { crate::particles::contact::Method::Nesterov },
        tolerance: c.tolerance,
        max_iter: c.max_iter,
        safety: c.safety,
    };
    let t = &f.time;
    let (dt, mode) = match t.mode {
        Mode::Steady if t.steady_method == SteadyMethod::Newton => (t.dt.unwrap_or(1.0), TimeMode::SteadyNewton { tol: t.steady_tol, max_iter: f.solver.newton_max_iter }),
        _ => {
            let dt = t.dt.ok_or_else(|| bad("time.dt", "a transient or marching run needs a time step".into()))?;
            positive("time.dt", dt)?;
            if t.mode == Mode::Steady {
                (dt, TimeMode::SteadyMarch { tol: t.steady_tol, max_steps: f.solver.max_steps })
            } else {
                let steps = match (t.t_end, t.steps) {
                    (Some(_), Some(_)) => return Err(bad("time.steps", "give either time.t_end or time.steps, not both".into())),
                    (None, None) => return Err(bad("time.t_end", "a transient run needs time.t_end or time.steps".into())),
                    (Some(te), None) => {
                        positive("time.t_end", te)?;
                        ((te / dt) - 1e-9).ceil().max(1.0) as usize
                    }
                    (None, Some(0)) => return Err(bad("time.steps", "must be at least 1".into())),
                    (None, Some(s)) => s,
                };
                (dt, TimeMode::Transient { steps })
            }
        }
    };
    positive("time.steady_tol", t.steady_tol)?;
    if let Some(fs) = &f.forces {
        positive("forces.reference_velocity", fs.reference_velocity)?;
        positive("forces.reference_length", fs.reference_length)?;
        if let Some(probes) = fs.pressure_probes {
            for (k, p) in probes.iter().enumerate() {
                if p[0] < lo[0] || p[0] > hi[0] || p[1] < lo[1] || p[1] > hi[1] {
                    return Err(bad(&format!("forces.pressure_probes[{k}]"), format!("the point ({}, {}) is outside the domain", p[0], p[1])));
                }
            }
        }
    }
    if f.output.interval == 0 {
        return Err(bad("output.interval", "must be at least 1 (steps between outputs)".into()));
    }
    let name = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    Ok(Problem {
        name,
        mesh,
        density: f.fluid.density,
        viscosity: f.fluid.viscosity,
        inlet,
        exact_dirichlet: None,
        viscosity_field: None,
        body_force,
        obstacles,
        epsilon: f.penalty.epsilon,
        inertia: t.inertia,
        dt,
        scheme: if t.scheme == SchemeSpec::Bdf1 { Scheme::Bdf1 } else { Scheme::Bdf2 },
        mode,
        cut_levels: f.penalty.cut_levels,
        cut_penalty: if f.penalty.cut_form == CutForm::Pointwise { CutPenalty::Pointwise } else { CutPenalty::Mean },
        force_scale: f.forces.as_ref().map(|s| ForceScale { velocity: s.reference_velocity, length: s.reference_length }),
        pressure_probes: f.forces.as_ref().and_then(|s| s.pressure_probes),
        particles,
        gravity: f.fluid.gravity,
        contact,
        outlet: if c.outlet == OutletSpec::Reinject { crate::problem::OutletRule::Reinject } else { crate::problem::OutletRule::Remove },
    })
}

/// Explicit particles and random sets, checked against the domain, the obstacles and each other.
fn build_particles(f: &SceneFile, mesh: &Mesh, obstacles: &[Disk], bad: &dyn Fn(&str, String) -> SceneError) -> Result<Vec<crate::particles::Particle>, SceneError> {
    use crate::particles::placement::{place, RandomSet};
    use crate::particles::Particle;
    let (lo, hi) = mesh.bounds();
    let mut out: Vec<Particle> = Vec::new();
    let fits = |c: [f64; 2], r: f64| c[0] - r >= lo[0] && c[0] + r <= hi[0] && c[1] - r >= lo[1] && c[1] + r <= hi[1];
    let clear_of_obstacles = |c: [f64; 2], r: f64| obstacles.iter().position(|o| (o.center[0] - c[0]).hypot(o.center[1] - c[1]) < o.radius + r);
    for (k, p) in f.particles.iter().enumerate() {
        let key = format!("particles[{k}]");
        for (name, v) in [("radius", p.radius), ("density", p.density)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(&format!("{key}.{name}"), format!("must be a positive number, got {v}")));
            }
        }
        if 2.0 * p.radius >= hi[1] - lo[1] {
            return Err(bad(&format!("{key}.radius"), format!("a disk of diameter {} does not fit in a channel of height {}", 2.0 * p.radius, hi[1] - lo[1])));
        }
        if !fits(p.center, p.radius) {
            return Err(bad(&format!("{key}.center"), format!("the disk of radius {} at ({}, {}) crosses the domain boundary", p.radius, p.center[0], p.center[1])));
        }
        if let Some(o) = clear_of_obstacles(p.center, p.radius) {
            return Err(bad(&format!("{key}.center"), format!("overlaps obstacles[{o}]")));
        }
        if let Some(j) = out.iter().position(|q| (q.x[0] - p.center[0]).hypot(q.x[1] - p.center[1]) < q.radius + p.radius) {
            return Err(bad(&format!("{key}.center"), format!("overlaps particles[{j}]")));
        }
        out.push(Particle { id: out.len(), x: p.center, theta: 0.0, v: p.velocity, omega: p.omega, radius: p.radius, density: p.density });
    }
    for (k, s) in f.particle_sets.iter().enumerate() {
        let key = format!("particle_sets[{k}]");
        let radius = match s.radius {
            RadiusSpec::One(r) => [r, r],
            RadiusSpec::Range(r) => r,
        };
        if !(radius[0] > 0.0 && radius[1] >= radius[0] && radius[1].is_finite()) {
            return Err(bad(&format!("{key}.radius"), format!("must be positive (and min ≤ max), got {radius:?}")));
        }
        if !(s.density > 0.0 && s.density.is_finite()) {
            return Err(bad(&format!("{key}.density"), format!("must be a positive number, got {}", s.density)));
        }
        if 2.0 * radius[1] >= hi[1] - lo[1] {
            return Err(bad(&format!("{key}.radius"), format!("a disk of diameter {} does not fit in a channel of height {}", 2.0 * radius[1], hi[1] - lo[1])));
        }
        let region = s.region.unwrap_or([lo[0], lo[1], hi[0], hi[1]]);
        if region[0] < lo[0] || region[1] < lo[1] || region[2] > hi[0] || region[3] > hi[1] || region[0] >= region[2] || region[1] >= region[3] {
            return Err(bad(&format!("{key}.region"), format!("must be [x0, y0, x1, y1] inside the domain [{}, {}] x [{}, {}]", lo[0], hi[0], lo[1], hi[1])));
        }
        let set = RandomSet { count: s.count, radius, density: s.density, region, seed: s.seed, min_gap: s.min_gap };
        // Obstacles take part in the placement as immovable disks.
        let mut placed = out.clone();
        placed.extend(obstacles.iter().map(|o| Particle { id: usize::MAX, x: o.center, theta: 0.0, v: [0.0; 2], omega: 0.0, radius: o.radius, density: 1.0 }));
        let new = place(&set, &placed, out.len(), s.max_attempts).map_err(|e| bad(&key, e))?;
        out.extend(new);
    }
    Ok(out)
}

fn build_mesh(m: &MeshSpec, scene: &Path, bad: &dyn Fn(&str, String) -> SceneError) -> Result<Mesh, SceneError> {
    match m.kind {
        MeshKind::Channel | MeshKind::Box | MeshKind::Periodic => {
            for key in ["file", "groups"] {
                if (key == "file" && m.file.is_some()) || (key == "groups" && m.groups.is_some()) {
                    return Err(bad(&format!("mesh.{key}"), "only for kind = \"gmsh\"".into()));
                }
            }
            let length = m.length.ok_or_else(|| bad("mesh.length", "a channel needs its length (m)".into()))?;
            let height = m.height.ok_or_else(|| bad("mesh.height", "a channel needs its height (m)".into()))?;
            for (key, v) in [("mesh.length", length), ("mesh.height", height)] {
                if !(v > 0.0 && v.is_finite()) {
                    return Err(bad(key, format!("must be a positive number, got {v}")));
                }
            }
            let nx = m.nx.ok_or_else(|| bad("mesh.nx", "a channel needs nx (cells along x)".into()))?;
            let ny = m.ny.ok_or_else(|| bad("mesh.ny", "a channel needs ny (cells along y)".into()))?;
            if nx == 0 || ny == 0 {
                return Err(bad(if nx == 0 { "mesh.nx" } else { "mesh.ny" }, "must be at least 1".into()));
            }
            Ok(match m.kind {
                MeshKind::Box => crate::mesh::closed_box(length, height, nx, ny),
                MeshKind::Periodic => crate::mesh::periodic_channel(length, height, nx, ny),
                _ => channel(length, height, nx, ny),
            })
        }
        MeshKind::Gmsh => {
            for (key, set) in [("length", m.length.is_some()), ("height", m.height.is_some()), ("nx", m.nx.is_some()), ("ny", m.ny.is_some())] {
                if set {
                    return Err(bad(&format!("mesh.{key}"), "only for kind = \"channel\" or \"box\"".into()));
                }
            }
            let rel = m.file.as_ref().ok_or_else(|| bad("mesh.file", "a Gmsh mesh needs its file".into()))?;
            let file = scene.parent().unwrap_or(Path::new(".")).join(rel);
            let g = m.groups.clone().ok_or_else(|| bad("mesh.groups", "a Gmsh mesh needs the physical groups of inlet/outlet/wall/obstacle".into()))?;
            let mut groups = BTreeMap::new();
            for (role, names) in [(Role::Inlet, g.inlet), (Role::Outlet, g.outlet), (Role::Wall, g.wall), (Role::Obstacle, g.obstacle)] {
                if !names.is_empty() {
                    groups.insert(role, names);
                }
            }
            if !file.is_file() {
                return Err(bad("mesh.file", format!("no such file: {}", file.display())));
            }
            read_gmsh(&file, &groups).map_err(|e| bad("mesh.file", format!("{e:#}")))
        }
    }
}
