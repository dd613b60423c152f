//! From a parsed scene file to a validated problem: meshes, particles, time settings.

use super::schema::*;
use super::SceneError;
use crate::fem::Disk;
use crate::mesh::{channel, read_gmsh, Mesh, Role};
use crate::problem::{CutPenalty, ForceScale, Inlet, Problem, Scheme, TimeMode};
use std::collections::BTreeMap;
use std::path::Path;

pub(super) fn build(f: &SceneFile, path: &Path) -> Result<Problem, SceneError> {
    let file = path.display().to_string();
    let bad = |key: &str, problem: String| SceneError::Invalid { file: file.clone(), key: key.to_string(), problem };
    // Every numeric key against its range first: the checks below are the relations between keys.
    super::ranges::check_ranges(f, &bad)?;
    if f.output.folder.as_os_str().is_empty() {
        return Err(bad("output.folder", "must name a folder (it is empty)".into()));
    }
    let mesh = build_mesh(&f.mesh, path, &bad)?;
    let (lo, hi) = mesh.bounds();

    let inlet = match (&f.inlet, mesh.has_role(Role::Inlet)) {
        (Some(i), true) => {
            let (y0, y1) = Problem::inlet_span(&mesh).unwrap();
            Some(Inlet { u_max: i.u_max, ramp_time: i.ramp_time, y0, y1 })
        }
        (None, true) => return Err(bad("inlet", "the mesh has an inlet boundary but the scene has no [inlet] table".into())),
        (Some(_), false) if mesh.period.is_some() => {
            return Err(bad("inlet", "an x-periodic channel has no inlet: its sides x = 0 and x = L are periodic; drive it with fluid.pressure_gradient".into()))
        }
        (Some(_), false) => return Err(bad("inlet", "the mesh has no inlet boundary".into())),
        (None, false) => None,
    };

    let mut obstacles = Vec::new();
    for (k, o) in f.obstacles.iter().enumerate() {
        let key = format!("obstacles[{k}]");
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
    let drive = f.fluid.pressure_gradient;
    let body_force: Option<crate::problem::VectorField> = (drive != 0.0).then(|| std::sync::Arc::new(move |_x: [f64; 2], _t: f64| [drive, 0.0]) as crate::problem::VectorField);
    let c = &f.contact;
    let contact = crate::problem::ContactSettings {
        method: if c.method == ContactMethod::Uzawa { crate::particles::contact::Method::Uzawa } else { crate::particles::contact::Method::Nesterov },
        tolerance: c.tolerance,
        max_iter: c.max_iter,
        safety: c.safety,
        implicit: c.coupling == CouplingSpec::Implicit,
    };
    if c.coupling == CouplingSpec::Implicit && !f.time.inertia {
        return Err(bad("contact.coupling", "\"implicit\" needs time.inertia = true (it turns the projection's velocity change into a force through the particles' inertia)".into()));
    }
    let t = &f.time;
    let (dt, mode) = match t.mode {
        Mode::Steady if t.steady_method == SteadyMethod::Newton => (t.dt.unwrap_or(1.0), TimeMode::SteadyNewton { tol: t.steady_tol, max_iter: f.solver.newton_max_iter }),
        _ => {
            let dt = t.dt.ok_or_else(|| bad("time.dt", "a transient or marching run needs a time step".into()))?;
            // The clock t_start + nΔt must advance in f64 (a relative step of 1e-9 keeps 7 digits).
            if dt < 1e-9 * t.t_start.abs() {
                return Err(bad("time.dt", format!("{} s is too small against time.t_start = {} s for the clock to advance (need dt ≥ 1e-9 |t_start|)", super::short(dt), super::short(t.t_start))));
            }
            if t.mode == Mode::Steady {
                (dt, TimeMode::SteadyMarch { tol: t.steady_tol, max_steps: f.solver.max_steps })
            } else {
                let steps = match (t.t_end, t.steps) {
                    (Some(_), Some(_)) => return Err(bad("time.steps", "give either time.t_end or time.steps, not both".into())),
                    (None, None) => return Err(bad("time.t_end", "a transient run needs time.t_end or time.steps".into())),
                    (Some(te), None) => {
                        if !(te > t.t_start) || !te.is_finite() {
                            return Err(bad("time.t_end", format!("must be after time.t_start = {} s, got {} s", super::short(t.t_start), super::short(te))));
                        }
                        let steps = (((te - t.t_start) / dt) - 1e-9).ceil().max(1.0);
                        let most = super::key_range("time.steps").max;
                        if steps > most {
                            return Err(bad(
                                "time.t_end",
                                format!("(t_end − t_start)/dt = {} steps, more than the {} a run takes; raise time.dt or lower time.t_end", super::short(steps), super::short(most)),
                            ));
                        }
                        steps as usize
                    }
                    (None, Some(s)) => s,
                };
                (dt, TimeMode::Transient { steps })
            }
        }
    };
    if let Some(fs) = &f.forces {
        if let Some(probes) = fs.pressure_probes {
            for (k, p) in probes.iter().enumerate() {
                if p[0] < lo[0] || p[0] > hi[0] || p[1] < lo[1] || p[1] > hi[1] {
                    return Err(bad(&format!("forces.pressure_probes[{k}]"), format!("the point ({}, {}) is outside the domain", p[0], p[1])));
                }
            }
        }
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
        t_start: t.t_start,
        guard: crate::problem::GuardLimits {
            max_residual: f.solver.max_residual,
            energy_limit: f.solver.energy_limit,
            energy_budget: match f.solver.energy_budget {
                BudgetSpec::Stop => crate::problem::BudgetAction::Stop,
                BudgetSpec::Warn => crate::problem::BudgetAction::Warn,
                BudgetSpec::Off => crate::problem::BudgetAction::Off,
            },
            energy_slack: f.solver.energy_slack,
        },
        gpu_table_drift: f.solver.gpu_table_drift,
        gpu_band_factors: f.solver.gpu_band_factors,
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
    // In an x-periodic channel a disk may lie across the ends: its centre must be in [0, L).
    let fits_x = |c: [f64; 2], r: f64| match mesh.period {
        Some(l) => c[0] >= 0.0 && c[0] < l,
        None => c[0] - r >= lo[0] && c[0] + r <= hi[0],
    };
    let fits = |c: [f64; 2], r: f64| fits_x(c, r) && c[1] - r >= lo[1] && c[1] + r <= hi[1];
    let clear_of_obstacles = |c: [f64; 2], r: f64| {
        obstacles.iter().position(|o| {
            let d = mesh.offset(o.center, c);
            d[0].hypot(d[1]) < o.radius + r
        })
    };
    for (k, p) in f.particles.iter().enumerate() {
        let key = format!("particles[{k}]");
        if 2.0 * p.radius >= hi[1] - lo[1] {
            return Err(bad(&format!("{key}.radius"), format!("a disk of diameter {} does not fit in a channel of height {}", 2.0 * p.radius, hi[1] - lo[1])));
        }
        if !fits(p.center, p.radius) {
            let what = if mesh.period.is_some() { "lies outside the periodic channel (centre x in [0, L), clear of the walls)" } else { "crosses the domain boundary" };
            return Err(bad(&format!("{key}.center"), format!("the disk of radius {} at ({}, {}) {what}", p.radius, p.center[0], p.center[1])));
        }
        if let Some(o) = clear_of_obstacles(p.center, p.radius) {
            return Err(bad(&format!("{key}.center"), format!("overlaps obstacles[{o}]")));
        }
        if let Some(j) = out.iter().position(|q| {
            let d = mesh.offset(q.x, p.center);
            d[0].hypot(d[1]) < q.radius + p.radius
        }) {
            return Err(bad(&format!("{key}.center"), format!("overlaps particles[{j}]")));
        }
        out.push(Particle { id: out.len(), x: p.center, theta: 0.0, v: p.velocity, omega: p.omega, radius: p.radius, density: p.density });
    }
    for (k, s) in f.particle_sets.iter().enumerate() {
        let key = format!("particle_sets[{k}]");
        let radius = match &s.radius {
            RadiusSpec::One(r) => [*r, *r],
            RadiusSpec::Range(r) if r.len() == 2 => [r[0], r[1]],
            RadiusSpec::Range(r) => return Err(bad(&format!("{key}.radius"), format!("must be one radius or [min, max], got an array of {} numbers", r.len()))),
        };
        // Each radius is in its range (ranges.rs); the pair must be ordered.
        if !(radius[1] >= radius[0]) {
            return Err(bad(&format!("{key}.radius"), format!("must be [min, max] with min ≤ max, got {radius:?}")));
        }
        if 2.0 * radius[1] >= hi[1] - lo[1] {
            return Err(bad(&format!("{key}.radius"), format!("a disk of diameter {} does not fit in a channel of height {}", 2.0 * radius[1], hi[1] - lo[1])));
        }
        let region = s.region.unwrap_or([lo[0], lo[1], hi[0], hi[1]]);
        if !(region[0] >= lo[0] && region[1] >= lo[1] && region[2] <= hi[0] && region[3] <= hi[1] && region[0] < region[2] && region[1] < region[3]) {
            return Err(bad(&format!("{key}.region"), format!("must be [x0, y0, x1, y1] inside the domain [{}, {}] x [{}, {}]", lo[0], hi[0], lo[1], hi[1])));
        }
        // Disks of the smallest radius covering more than the region cannot be placed at all.
        let cover = s.count as f64 * std::f64::consts::PI * radius[0] * radius[0];
        let area = (region[2] - region[0]) * (region[3] - region[1]);
        if cover > area {
            return Err(bad(&format!("{key}.count"), format!("{} disks of radius at least {} cover {cover:.3e} m², more than the region's {area:.3e} m²", s.count, radius[0])));
        }
        let set = RandomSet { count: s.count, radius, density: s.density, region, seed: s.seed, min_gap: s.min_gap };
        // Obstacles take part in the placement as immovable disks.
        let mut placed = out.clone();
        placed.extend(obstacles.iter().map(|o| Particle { id: usize::MAX, x: o.center, theta: 0.0, v: [0.0; 2], omega: 0.0, radius: o.radius, density: 1.0 }));
        // Across the ends of a periodic channel the disks already there also stand at x ± L.
        if let Some(l) = mesh.period {
            let images: Vec<Particle> = placed.iter().flat_map(|p| [-l, l].map(|s| Particle { x: [p.x[0] + s, p.x[1]], ..*p })).collect();
            placed.extend(images);
        }
        let new = place(&set, &placed, out.len(), s.max_attempts).map_err(|e| bad(&key, e))?;
        out.extend(new);
    }
    Ok(out)
}

/// The most cells of a structured mesh (pipe-10k has 1.4M).
const MAX_CELLS: usize = 20_000_000;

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
            let nx = m.nx.ok_or_else(|| bad("mesh.nx", "a channel needs nx (cells along x)".into()))?;
            let ny = m.ny.ok_or_else(|| bad("mesh.ny", "a channel needs ny (cells along y)".into()))?;
            if nx.saturating_mul(ny) > MAX_CELLS {
                return Err(bad("mesh.nx", format!("nx·ny = {nx}·{ny} cells is above the {:.0e} this program builds (about {:.0e} velocity unknowns)", MAX_CELLS as f64, MAX_CELLS as f64 * 8.0)));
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
