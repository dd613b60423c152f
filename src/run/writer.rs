//! What a run writes: VTU fields and VTP particles indexed by one PVD, the forces and particle
//! CSV tables, PNG frames. Every file is written whole and atomically; the writer's state
//! (index entries, table rows) travels in checkpoints so a resumed run continues the series.

use crate::backend::Stages;
use crate::checkpoint::OutputState;
use crate::cpu::CpuFluid;
use crate::output::{write_frame, write_pvd, write_vtp, write_vtu, CsvTable, FieldSnapshot, FrameScene, VtkEncoding};
use crate::scene::OutputKind;
use anyhow::Result;
use std::path::PathBuf;

pub(super) struct Writer {
    pub folder: PathBuf,
    pub stem: String,
    pub vtu: bool,
    pub frames: bool,
    pub pvd: Vec<(f64, u32, String)>,
    pub forces: Option<CsvTable>,
    pub particles: Option<CsvTable>,
    /// The scene asks for forces: each particle's hydrodynamic force and torque go into the
    /// particle table and VTP files.
    pub loads: bool,
    pub encoding: VtkEncoding,
    pub files: Vec<String>,
}

const PARTICLE_COLUMNS: [&str; 9] = ["step", "t", "id", "x", "y", "theta", "Vx", "Vy", "omega"];
/// With forces: Fx, Fy (N/m) and torque (N) per unit depth, the fluid's on the particle.
const PARTICLE_COLUMNS_WITH_LOADS: [&str; 12] = ["step", "t", "id", "x", "y", "theta", "Vx", "Vy", "omega", "Fx", "Fy", "torque"];

impl Writer {
    pub fn new(folder: PathBuf, f: &CpuFluid, kinds: &[OutputKind], encoding: VtkEncoding) -> Writer {
        let stem = f.problem.name.clone();
        let loads = f.problem.force_scale.is_some();
        let n_obstacles = f.force_coefficients().len();
        let mut header = vec!["step".to_string(), "t".to_string()];
        for k in 0..n_obstacles {
            header.push(format!("c_D[{k}]"));
            header.push(format!("c_L[{k}]"));
        }
        header.push("dp".to_string());
        let header_refs: Vec<&str> = header.iter().map(|s| s.as_str()).collect();
        Writer {
            vtu: kinds.contains(&OutputKind::Vtu),
            frames: kinds.contains(&OutputKind::Frames),
            particles: (kinds.contains(&OutputKind::Particles) && !f.particles.is_empty())
                .then(|| CsvTable::new(folder.join(format!("{stem}_particles.csv")), if loads { &PARTICLE_COLUMNS_WITH_LOADS[..] } else { &PARTICLE_COLUMNS[..] })),
            loads,
            encoding,
            pvd: Vec::new(),
            forces: (kinds.contains(&OutputKind::Forces) && (n_obstacles > 0 || f.problem.pressure_probes.is_some())).then(|| CsvTable::new(folder.join(format!("{stem}_forces.csv")), &header_refs)),
            files: Vec::new(),
            folder,
            stem,
        }
    }

    /// The series and tables as a checkpoint holds them (run totals are filled in by the run).
    pub fn state(&self) -> OutputState {
        OutputState {
            pvd: self.pvd.clone(),
            forces_csv: self.forces.as_ref().map(|c| c.text().to_string()),
            particles_csv: self.particles.as_ref().map(|c| c.text().to_string()),
            files: self.files.clone(),
            ..Default::default()
        }
    }

    /// Continues from a checkpoint: rows and index entries written after it are dropped.
    pub fn restore(&mut self, s: &OutputState) -> Result<()> {
        self.pvd.clone_from(&s.pvd);
        self.files.clone_from(&s.files);
        for (table, text) in [(&mut self.forces, &s.forces_csv), (&mut self.particles, &s.particles_csv)] {
            if let (Some(table), Some(text)) = (table.as_mut(), text) {
                table.set_text(text.clone());
            }
        }
        if !self.pvd.is_empty() {
            self.write_index()?;
        }
        self.flush()
    }

    /// Everything written at an output step: fields, particles, frame.
    pub fn output(&mut self, f: &CpuFluid) -> Result<()> {
        if self.vtu {
            self.fields(f, &f.cover.element_fractions())?;
        }
        if let Some(csv) = self.particles.as_mut() {
            let loads: Option<Vec<[f64; 3]>> = self.loads.then(|| f.particles.iter().map(|p| particle_load(f, p.id)).collect());
            for (k, p) in f.particles.iter().enumerate() {
                let mut row = vec![f.step.to_string(), format!("{:.10e}", f.t), p.id.to_string()];
                row.extend([p.x[0], p.x[1], p.theta, p.v[0], p.v[1], p.omega].iter().map(|v| format!("{v:.10e}")));
                if let Some(l) = &loads {
                    row.extend(l[k].iter().map(|v| format!("{v:.10e}")));
                }
                csv.row_text(&row);
            }
            let name = format!("{}_particles_{:06}.vtp", self.stem, f.step);
            write_vtp(&self.folder.join(&name), &f.particles, loads.as_deref(), self.encoding)?;
            self.pvd.push((f.t, 1, name.clone()));
            self.write_index()?;
            self.files.push(name);
        }
        if self.frames {
            let (lo, hi) = f.space.mesh.bounds();
            let speed = |p: [f64; 2]| {
                let u = f.velocity_at_point(p);
                u[0].hypot(u[1])
            };
            let scene = FrameScene { lo, hi, speed: &speed, particles: &f.particles, obstacles: &f.problem.obstacles, time: f.t };
            let name = format!("{}_frame_{:06}.png", self.stem, f.step);
            write_frame(&self.folder.join(&name), &scene, 1400.0 / (hi[0] - lo[0]))?;
            self.files.push(name);
        }
        self.flush()
    }

    pub fn write_index(&mut self) -> Result<()> {
        let index = format!("{}.pvd", self.stem);
        write_pvd(&self.folder.join(&index), &self.pvd)?;
        if !self.files.contains(&index) {
            self.files.push(index);
        }
        Ok(())
    }

    pub fn fields(&mut self, f: &CpuFluid, fractions: &[f64]) -> Result<()> {
        let name = format!("{}_{:06}.vtu", self.stem, f.step);
        let (velocity, p1) = f.fields()?;
        let sp = &f.space;
        let nn = sp.n_velocity_nodes();
        // Output nodes are the elements' own (a periodic channel's x = L nodes are distinct).
        let mut pressure_dof = vec![0.0; nn];
        pressure_dof[..p1.len()].copy_from_slice(&p1);
        for el in &sp.elements {
            for k in 0..3 {
                pressure_dof[el[3 + k]] = 0.5 * (p1[el[k]] + p1[el[(k + 1) % 3]]);
            }
        }
        let m = sp.output_nodes.len();
        let mut out_velocity = vec![0.0; 2 * m];
        let mut pressure = vec![0.0; m];
        for (a, &d) in sp.output_dof.iter().enumerate() {
            out_velocity[a] = velocity[d];
            out_velocity[m + a] = velocity[nn + d];
            pressure[a] = pressure_dof[d];
        }
        let snap = FieldSnapshot { nodes: &sp.output_nodes, elements: &sp.output_elements, velocity: &out_velocity, pressure: &pressure, indicator: fractions };
        write_vtu(&self.folder.join(&name), &snap, self.encoding)?;
        self.pvd.push((f.t, 0, name.clone()));
        self.write_index()?;
        self.files.push(name);
        Ok(())
    }

    pub fn forces(&mut self, f: &CpuFluid) {
        if let Some(csv) = self.forces.as_mut() {
            let mut values = vec![f.t];
            for c in f.force_coefficients() {
                values.extend_from_slice(&c);
            }
            values.push(f.pressure_drop().unwrap_or(f64::NAN));
            // The step as an integer, as in the particles' table.
            let row: Vec<String> = std::iter::once(f.step.to_string()).chain(values.iter().map(|v| format!("{v:.12e}"))).collect();
            csv.row_text(&row);
        }
    }

    pub fn flush(&mut self) -> Result<()> {
        for (csv, name) in [(&self.forces, format!("{}_forces.csv", self.stem)), (&self.particles, format!("{}_particles.csv", self.stem))] {
            if let Some(csv) = csv {
                csv.flush()?;
                if !self.files.contains(&name) {
                    self.files.push(name);
                }
            }
        }
        Ok(())
    }
}

/// A particle's last hydrodynamic force and torque; NaN before its first step (step 0 has none).
fn particle_load(f: &CpuFluid, id: usize) -> [f64; 3] {
    f.last_hydrodynamic.get(&id).copied().unwrap_or([f64::NAN; 3])
}
