//! Checkpoints: everything the next step depends on, written atomically, read back bit-for-bit
//! (DESIGN.md §6). A checkpoint names the scene and the mesh it belongs to and is refused for
//! any other, or for another format version.
//!
//! What the next step depends on: u and p at steps n and n − 1 (BDF2 and the characteristics
//! read both), the particle states, the contact multipliers of the last projection (the warm
//! start), the list of particles removed at the outlet, step and time. The matrices, covers and
//! factorizations are functions of these and are rebuilt; runs draw no random numbers after
//! the scene is built (random placement happens from the scene's seed), so there is no RNG state.
//! The outputs written so far (PVD index entries, CSV rows, run totals) travel too, so a resumed
//! run continues its series exactly where the checkpoint left it.

mod codec;

pub use codec::fnv1a;
use codec::{Decoder, Encoder, Truncated};

use crate::mesh::Mesh;
use crate::particles::Particle;
use crate::run::ContactSummary;
use std::path::{Path, PathBuf};

pub const FORMAT_VERSION: u64 = 1;
const MAGIC: &[u8; 8] = b"PFLOWCKP";

/// Which run a checkpoint belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct Identity {
    pub scene_path: String,
    /// FNV-1a of the scene file's text.
    pub scene_hash: u64,
    pub mesh_origin: String,
    /// FNV-1a of the mesh's vertices, triangles, boundary roles and period.
    pub mesh_hash: u64,
    pub backend: String,
    pub dofs: usize,
}

/// The solver state the next step depends on.
#[derive(Clone, Debug, PartialEq)]
pub struct FluidState {
    pub step: usize,
    pub t: f64,
    pub x: Vec<f64>,
    pub x_prev: Vec<f64>,
    pub particles: Vec<Particle>,
    /// (constraint key, λ), sorted by key.
    pub multipliers: Vec<((usize, usize), f64)>,
    /// (id, step, t) of particles removed at the outlet.
    pub removed: Vec<(usize, usize, f64)>,
    pub last_residual: f64,
}

/// What the run has written and summed so far.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputState {
    pub pvd: Vec<(f64, u32, String)>,
    pub forces_csv: Option<String>,
    pub particles_csv: Option<String>,
    pub files: Vec<String>,
    pub max_cfl: f64,
    pub contact: ContactSummary,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub identity: Identity,
    pub fluid: FluidState,
    pub output: OutputState,
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: cannot read the checkpoint: {problem}")]
    Read { path: String, problem: String },
    #[error("{path}: not a pipeflow checkpoint (bad magic bytes)")]
    NotACheckpoint { path: String },
    #[error("{path}: checkpoint format version {found}, this build reads version {FORMAT_VERSION}")]
    Version { path: String, found: u64 },
    #[error("{path}: the checkpoint is truncated or corrupt (checksum or length mismatch)")]
    Corrupt { path: String },
    #[error("{path}: the checkpoint belongs to {what} `{theirs}`, not to `{ours}`; resume it with the scene and mesh it was written for")]
    Mismatch { path: String, what: &'static str, theirs: String, ours: String },
}

/// Identity hash of a mesh: every vertex bit pattern, triangle, boundary edge and the period.
pub fn mesh_hash(m: &Mesh) -> u64 {
    let mut e = Encoder::default();
    m.points.iter().for_each(|p| p.iter().for_each(|&c| e.f64(c)));
    m.triangles.iter().for_each(|t| t.iter().for_each(|&v| e.usize(v)));
    m.boundary.iter().for_each(|b| {
        e.usize(b.v[0]);
        e.usize(b.v[1]);
        e.str(b.role.name());
    });
    e.f64(m.period.unwrap_or(-1.0));
    fnv1a(&e.0)
}

impl Identity {
    /// Refuses a checkpoint written for another scene text, mesh or backend.
    pub fn check_matches(&self, theirs: &Identity, path: &Path) -> Result<(), CheckpointError> {
        let path = path.display().to_string();
        let mismatch = |what, t: String, o: String| Err(CheckpointError::Mismatch { path: path.clone(), what, theirs: t, ours: o });
        if theirs.scene_hash != self.scene_hash {
            return mismatch("the scene", format!("{} (hash {:016x})", theirs.scene_path, theirs.scene_hash), format!("{} (hash {:016x})", self.scene_path, self.scene_hash));
        }
        if theirs.mesh_hash != self.mesh_hash || theirs.dofs != self.dofs {
            return mismatch("the mesh", format!("{} ({} DOFs)", theirs.mesh_origin, theirs.dofs), format!("{} ({} DOFs)", self.mesh_origin, self.dofs));
        }
        if theirs.backend != self.backend {
            return mismatch("the backend", theirs.backend.clone(), self.backend.clone());
        }
        Ok(())
    }
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut e = Encoder::default();
        let id = &self.identity;
        e.str(&id.scene_path);
        e.u64(id.scene_hash);
        e.str(&id.mesh_origin);
        e.u64(id.mesh_hash);
        e.str(&id.backend);
        e.usize(id.dofs);
        let f = &self.fluid;
        e.usize(f.step);
        e.f64(f.t);
        e.f64s(&f.x);
        e.f64s(&f.x_prev);
        e.usize(f.particles.len());
        for p in &f.particles {
            e.usize(p.id);
            [p.x[0], p.x[1], p.theta, p.v[0], p.v[1], p.omega, p.radius, p.density].iter().for_each(|&v| e.f64(v));
        }
        e.usize(f.multipliers.len());
        for ((a, b), l) in &f.multipliers {
            e.usize(*a);
            e.usize(*b);
            e.f64(*l);
        }
        e.usize(f.removed.len());
        for (id, step, t) in &f.removed {
            e.usize(*id);
            e.usize(*step);
            e.f64(*t);
        }
        e.f64(f.last_residual);
        let o = &self.output;
        e.usize(o.pvd.len());
        for (t, part, name) in &o.pvd {
            e.f64(*t);
            e.u64(*part as u64);
            e.str(name);
        }
        e.opt_str(o.forces_csv.as_deref());
        e.opt_str(o.particles_csv.as_deref());
        e.usize(o.files.len());
        o.files.iter().for_each(|s| e.str(s));
        e.f64(o.max_cfl);
        let c = &o.contact;
        e.usize(c.steps);
        e.usize(c.max_iterations);
        e.f64(c.mean_iterations);
        e.f64(c.max_violation_over_r);
        e.usize(c.max_active);
        e.f64(c.mean_reassembled_fraction);
        let payload = e.0;
        let mut out = Vec::with_capacity(payload.len() + 32);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&payload);
        out.extend_from_slice(&fnv1a(&payload).to_le_bytes());
        out
    }

    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Checkpoint, CheckpointError> {
        let name = path.display().to_string();
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::NotACheckpoint { path: name });
        }
        let corrupt = || CheckpointError::Corrupt { path: name.clone() };
        let mut head = Decoder::new(&bytes[8..]);
        let version = head.u64().map_err(|_| corrupt())?;
        if version != FORMAT_VERSION {
            return Err(CheckpointError::Version { path: name, found: version });
        }
        let len = head.usize().map_err(|_| corrupt())?;
        let body = &bytes[24..];
        if body.len() != len.checked_add(8).ok_or_else(corrupt)? {
            return Err(corrupt());
        }
        let (payload, sum) = body.split_at(len);
        if fnv1a(payload).to_le_bytes() != sum {
            return Err(corrupt());
        }
        decode(payload).map_err(|_| corrupt())
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        crate::output::write_atomic(path, &self.to_bytes())
    }

    pub fn read(path: &Path) -> Result<Checkpoint, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|e| CheckpointError::Read { path: path.display().to_string(), problem: e.to_string() })?;
        Checkpoint::from_bytes(&bytes, path)
    }
}

fn decode(payload: &[u8]) -> Result<Checkpoint, Truncated> {
    let mut d = Decoder::new(payload);
    let identity = Identity { scene_path: d.str()?, scene_hash: d.u64()?, mesh_origin: d.str()?, mesh_hash: d.u64()?, backend: d.str()?, dofs: d.usize()? };
    let (step, t, x, x_prev) = (d.usize()?, d.f64()?, d.f64s()?, d.f64s()?);
    let particles = (0..d.usize()?)
        .map(|_| {
            let id = d.usize()?;
            let v: Vec<f64> = (0..8).map(|_| d.f64()).collect::<Result<_, _>>()?;
            Ok(Particle { id, x: [v[0], v[1]], theta: v[2], v: [v[3], v[4]], omega: v[5], radius: v[6], density: v[7] })
        })
        .collect::<Result<_, Truncated>>()?;
    let multipliers = (0..d.usize()?).map(|_| Ok(((d.usize()?, d.usize()?), d.f64()?))).collect::<Result<_, Truncated>>()?;
    let removed = (0..d.usize()?).map(|_| Ok((d.usize()?, d.usize()?, d.f64()?))).collect::<Result<_, Truncated>>()?;
    let fluid = FluidState { step, t, x, x_prev, particles, multipliers, removed, last_residual: d.f64()? };
    let pvd = (0..d.usize()?).map(|_| Ok((d.f64()?, d.u64()? as u32, d.str()?))).collect::<Result<_, Truncated>>()?;
    let forces_csv = d.opt_str()?;
    let particles_csv = d.opt_str()?;
    let files = (0..d.usize()?).map(|_| d.str()).collect::<Result<_, Truncated>>()?;
    let max_cfl = d.f64()?;
    let contact = ContactSummary {
        steps: d.usize()?,
        max_iterations: d.usize()?,
        mean_iterations: d.f64()?,
        max_violation_over_r: d.f64()?,
        max_active: d.usize()?,
        mean_reassembled_fraction: d.f64()?,
        ..Default::default()
    };
    if !d.finished() {
        return Err(Truncated);
    }
    Ok(Checkpoint { identity, fluid, output: OutputState { pvd, forces_csv, particles_csv, files, max_cfl, contact } })
}

/// The checkpoint file of a step: `<stem>_step<step>.ckpt`, zero-padded so names sort by step.
pub fn checkpoint_path(folder: &Path, stem: &str, step: usize) -> PathBuf {
    folder.join(format!("{stem}_step{step:09}.ckpt"))
}

/// Deletes all but the newest `keep` checkpoints of `stem` in `folder`.
pub fn prune(folder: &Path, stem: &str, keep: usize) -> std::io::Result<()> {
    let prefix = format!("{stem}_step");
    let mut found: Vec<PathBuf> = std::fs::read_dir(folder)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ckpt") && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&prefix)))
        .collect();
    found.sort();
    let n = found.len().saturating_sub(keep);
    for p in &found[..n] {
        std::fs::remove_file(p)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            identity: Identity { scene_path: "cases/a.toml".into(), scene_hash: 7, mesh_origin: "channel 4x2".into(), mesh_hash: 9, backend: "cpu".into(), dofs: 3 },
            fluid: FluidState {
                step: 12,
                t: 0.12,
                x: vec![0.1, 0.2, -0.3],
                x_prev: vec![0.0, 1e-300, 5.0],
                particles: vec![Particle { id: 4, x: [0.5, 0.1], theta: 0.3, v: [1e-3, -2e-3], omega: 0.7, radius: 0.015, density: 2250.0 }],
                multipliers: vec![((4, usize::MAX - 3), 2.5e-4)],
                removed: vec![(2, 10, 0.1)],
                last_residual: 1e-15,
            },
            output: OutputState {
                pvd: vec![(0.1, 0, "a_000010.vtu".into())],
                forces_csv: Some("step,t\n".into()),
                particles_csv: None,
                files: vec!["a.pvd".into()],
                max_cfl: 0.4,
                contact: ContactSummary { steps: 12, max_active: 3, ..Default::default() },
            },
        }
    }

    #[test]
    fn a_checkpoint_round_trips_and_damage_is_refused() {
        let c = sample();
        let bytes = c.to_bytes();
        let p = Path::new("x.ckpt");
        assert_eq!(Checkpoint::from_bytes(&bytes, p).unwrap(), c);
        let mut flipped = bytes.clone();
        flipped[40] ^= 1;
        assert!(matches!(Checkpoint::from_bytes(&flipped, p), Err(CheckpointError::Corrupt { .. })));
        assert!(matches!(Checkpoint::from_bytes(&bytes[..bytes.len() - 1], p), Err(CheckpointError::Corrupt { .. })));
        let mut version = bytes.clone();
        version[8] = 99;
        assert!(matches!(Checkpoint::from_bytes(&version, p), Err(CheckpointError::Version { found: 99, .. })));
        assert!(matches!(Checkpoint::from_bytes(b"hello world, not ours", p), Err(CheckpointError::NotACheckpoint { .. })));
    }
}
