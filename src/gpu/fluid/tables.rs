//! Where a step's operators and the preconditioners' tables come from: the host's export when
//! the BDF coefficient changes and at particle steps (or once the particles moved
//! `table_drift`), the host's cover where it still covers, and what the device makes from its
//! own cover (the blocks, the particle vertices, each unknown's group and row).

use super::GpuFluid;
use crate::gpu::bodies::DeviceBodies;
use crate::gpu::buffers::{f64_per_binding, SplitValues};
use crate::gpu::cluster::{BandColumns, ClusterLayout, DeviceListed};
use crate::gpu::cluster_tables::{fits, DeviceClusterTables, Structures, TablesMesh};
use crate::gpu::cover::{CoverParticles, CoverSetup, DeviceCover};
use crate::gpu::{Gpu, Kernels};
use crate::problem::TimeMode;
use anyhow::{bail, Context, Result};
/// A host export and its blocks on the device, for the steps that keep them.
pub(super) struct KeptTables {
    ops: crate::cpu::StepOperators,
    layout: ClusterLayout,
}

impl GpuFluid {
    /// The BDF coefficient over Δt of the step about to be solved (as the CPU's).
    fn mass_factor(&self) -> f64 {
        let p = &self.host.problem;
        if !p.inertia || matches!(p.mode, TimeMode::SteadyNewton { .. }) {
            0.0
        } else if p.scheme == crate::problem::Scheme::Bdf2 && self.step >= 2 {
            1.5 / p.dt
        } else {
            1.0 / p.dt
        }
    }

    /// Builds the device operators when the step's BDF coefficient changes.
    pub(in crate::gpu) fn prepare(&mut self) -> Result<()> {
        if self.device_step.as_ref().is_some_and(|d| d.mass_factor == self.mass_factor()) {
            return Ok(());
        }
        // begin_step dropped the host's tables where they no longer hold.
        let kept = self.host_tables.take();
        let fresh = kept.is_none();
        let KeptTables { ops, layout } = match kept {
            Some(t) => t,
            None => {
                let clock = std::time::Instant::now();
                let ops = self.host.step_operators(self.step)?;
                let (ops, step_seconds, device_summary) = self.with_device_blocks(ops)?;
                let layout = self.cluster_layout(&ops, device_summary)?;
                if self.bodies.is_some() {
                    self.table_exports += 1;
                    self.host_table_seconds += clock.elapsed().as_secs_f64() - step_seconds;
                }
                KeptTables { ops, layout }
            }
        };
        // The device's cover is checked against the host's where both cover the same disks.
        self.build_device_step(&ops, &layout, &ops, fresh && self.table_margin() == 0.0)?;
        if self.bodies.is_some() && self.table_margin() > 0.0 {
            self.host_tables = Some(KeptTables { ops, layout });
        }
        Ok(())
    }

    /// The particles read back and covered on the host, grown by `margin` (the drift its
    /// tables hold for), so that every element a particle covers until then is in a cluster (a
    /// block that holds part of a penalized element fails: 20 disks at h ≈ R took 16 times the
    /// inner iterations).
    pub(super) fn cover_on_host(&mut self, margin: f64) -> Result<()> {
        self.pull_particles()?;
        self.host.cover_particles_grown(margin);
        self.host_covers += 1;
        Ok(())
    }

    /// `ops` with the tables the device makes from its cover, where the export left them out
    /// (`host.device_clusters`): the blocks, and with `host.device_vertices` the particle
    /// vertices (else they are checked against the export's). The cover runs here, before the
    /// layout lists the blocks, and the step's assembly reads that cover. The host covers the
    /// particles and makes the blocks where a cluster is beyond the device's limits. Also
    /// returns the seconds of that cover and of the particle-free matrices' upload (the step's
    /// own work, run early, not the tables'), and the tables' summary where the blocks are the
    /// device's.
    fn with_device_blocks(&mut self, mut ops: crate::cpu::StepOperators) -> Result<(crate::cpu::StepOperators, f64, Option<[u32; 5]>)> {
        let Some(pen) = ops.penalized.as_ref().filter(|_| self.host.device_clusters) else { return Ok((ops, 0.0, None)) };
        let from_device = self.host.device_vertices;
        let clock = std::time::Instant::now();
        self.upload_base(&ops)?;
        let (gpu, k) = (&self.gpu, &self.kernels);
        let bodies = self.bodies.as_ref().context("a particle scene has device bodies")?;
        // No drift margin here. Where the host covered, it did so where the device holds the
        // particles (the counts must agree); elsewhere its last count only sizes the cover.
        let covered = cover_on_device(&mut self.cover, gpu, k, &self.host, &self.initial, bodies, (pen.covered, !from_device), ops.mass_factor)?;
        let step_seconds = clock.elapsed().as_secs_f64();
        self.covered_now = Some(covered);
        if covered == 0 {
            return Ok((ops, step_seconds, None));
        }
        let patch = ops.schur_patch.as_ref().context("the device's blocks go with the device's factorization")?;
        if !self.cluster_tables.as_ref().is_some_and(|t| t.holds(&patch.dirichlet)) {
            let (place_node, node_place) = self.host.nodes_along_x();
            self.cluster_tables = None;
            let mesh = TablesMesh { tri_nodes: &self.mesh.tri_nodes, n_vertices: self.np, dirichlet: &patch.dirichlet, place_node, node_place };
            self.cluster_tables = Some(DeviceClusterTables::new(gpu, &mesh)?);
        }
        let (tables, cover, a) = (self.cluster_tables.as_mut().expect("made above"), self.cover.as_ref().expect("covered above"), &self.base.as_ref().expect("uploaded above").a);
        let max_rows = self.settings.device_block_rows.min(crate::cpu::MAX_BLOCK);
        let b = &self.base.as_ref().expect("uploaded above").b;
        let summary = tables.run(gpu, k, (&cover.slot_elements, &cover.slot_particle), covered, Structures { a: (&a.row_ptr, &a.col_idx), b: (&b.row_ptr, &b.col_idx) }, max_rows)?;
        self.last_cluster_summary = Some((summary, tables.rounds));
        let vertices = tables.particle_vertices(gpu)?;
        match from_device {
            true => ops.mark_particle_vertices(&vertices)?,
            false => {
                let listed: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).collect();
                let device: Vec<u32> = vertices.iter().copied().filter(|&i| Some(i) != patch.pinned).collect();
                if device != listed {
                    bail!("the device marked {} particle vertices where the host's cover gives {} (step positions in f32 on both)", device.len(), listed.len());
                }
            }
        }
        if !fits(&summary, max_rows) {
            if from_device {
                self.cover_on_host(0.0)?;
            }
            let dirichlet = &ops.schur_patch.as_ref().expect("checked above").dirichlet;
            ops.blocks = self.host.cluster_blocks(dirichlet, &ops.a);
            return Ok((ops, step_seconds, None));
        }
        self.device_cluster_steps += 1;
        let patch = ops.schur_patch.as_mut().expect("checked above");
        patch.vertex_blocks = Some(tables.vertex_blocks(gpu)?);
        // The blocks stay on the device (the layout lists them by their shape), except where
        // the obstacles' Schur blocks are listed from them on the host.
        if self.settings.schur_blocks && !patch.obstacle_vertices.is_empty() {
            ops.blocks = tables.blocks(gpu, &summary)?;
        }
        Ok((ops, step_seconds, Some(summary)))
    }

    /// The block-Jacobi groups and Schur blocks of `ops`, on the device; `device_summary`: the
    /// blocks are the device's cluster tables' (of that run), which then give the unknowns'
    /// group and row, and which the layout lists by their shape where the export holds none of
    /// them. With the band factors the factors' columns follow the structure of B on the
    /// device, uploaded here where the step has not yet (its particle-free matrices).
    pub(in crate::gpu) fn cluster_layout(&mut self, ops: &crate::cpu::StepOperators, device_summary: Option<[u32; 5]>) -> Result<ClusterLayout> {
        let blocks = match self.settings.block_jacobi {
            true => &ops.blocks[..],
            false => &[],
        };
        let device_summary = device_summary.filter(|s| self.settings.block_jacobi && s[0] > 0);
        let band_factors = self.settings.band_factors && self.host.device_blocks && (!blocks.is_empty() || device_summary.is_some());
        if band_factors {
            self.upload_base(ops)?;
        }
        let device = match (device_summary, &self.cluster_tables) {
            (Some(summary), Some(tables)) => Some(DeviceListed { tables, kernels: &self.kernels, summary }),
            _ => None,
        };
        let band = band_factors.then(|| BandColumns { kernels: &self.kernels, b: &self.base.as_ref().expect("uploaded above").b });
        match (device, ops.schur_patch.as_ref()) {
            (Some(device), Some(patch)) if blocks.is_empty() => ClusterLayout::of_device(&self.gpu, patch, self.settings.schur_blocks, device, band),
            (device, _) => ClusterLayout::new(&self.gpu, blocks, &ops.b, ops.schur_patch.as_ref(), self.settings.schur_blocks, &ops.pressure_blocks, device, band),
        }
    }

    /// How far the host's tables let a particle move before they are made again (m).
    pub(super) fn table_margin(&self) -> f64 {
        match self.host.device_cover {
            true => self.settings.table_drift * self.h_min,
            false => 0.0,
        }
    }

    /// Whether the host's tables (kept only with a margin) still serve this particle step:
    /// made for this BDF coefficient, and no particle has moved further than the margin since
    /// (one scalar read back).
    pub(super) fn host_tables_hold(&self) -> Result<bool> {
        let (Some(t), Some(b)) = (&self.host_tables, &self.bodies) else { return Ok(false) };
        if t.ops.mass_factor != self.mass_factor() || self.table_margin() <= 0.0 {
            return Ok(false);
        }
        Ok(b.drift(&self.gpu, &self.kernels)? <= self.table_margin())
    }

    /// Whether the host leaves the blocks' inverses and ŝ to the device, and the particles'
    /// share of the matrix (which needs the device's f64 copy of K, and its blocks: the host
    /// no longer sees that matrix).
    pub(in crate::gpu) fn choose_block_export(&mut self) {
        let s = &self.settings;
        self.host.device_blocks = s.device_blocks && s.block_jacobi && self.kernels.has("cluster_factor");
        self.host.host_schur_blocks = s.schur_blocks && s.block_jacobi && !self.host.device_blocks;
        // The f64 system may take two storage bindings, not more (its pattern bounds it).
        let k_fits = SplitValues::fits(self.host.pattern.col_idx.len(), f64_per_binding(&self.gpu, s.system_binding_values));
        self.host.device_assembly = self.host.device_blocks && s.device_assembly && s.device_refinement && k_fits && self.kernels.has("penalized_local");
        // With a body force the host keeps the history load, on its own (subdivided) cover.
        let pb = &self.host.problem;
        self.host.device_laplacian = self.host.device_assembly && s.device_laplacian && s.laplacian_multigrid && self.kernels.has("laplacian_rows");
        self.host.device_cover =
            self.host.device_assembly && s.device_cover && self.bodies.is_some() && pb.body_force.is_none() && self.kernels.has("cover_moments") && pb.cut_levels <= crate::gpu::cover::MAX_LEVELS;
        self.host.device_clusters = self.host.device_cover && s.device_clusters && s.table_drift == 0.0;
    }
}

/// Covers the particles on the device where they are now (the contact's grid rebuilt first),
/// in `slot` (made, or remade larger, as the parts need), and returns how many elements it
/// covered. `(host_covered, check)`: the host's count, and whether its cover is of the same
/// disks at the same positions (then the counts must agree).
#[allow(clippy::too_many_arguments)]
pub(super) fn cover_on_device(
    slot: &mut Option<DeviceCover>,
    gpu: &Gpu,
    k: &Kernels,
    host: &crate::cpu::CpuFluid,
    initial: &[crate::particles::Particle],
    bodies: &DeviceBodies,
    (host_covered, check): (usize, bool),
    mass_factor: f64,
) -> Result<usize> {
    bodies.contact.build_grid(gpu, k);
    let mut needed = 2 * host_covered + 64;
    loop {
        if slot.as_ref().is_none_or(|c| (c.params.capacity as usize) < needed) {
            let setup = CoverSetup::new(host, initial, &bodies.contact.layout.prm, mass_factor, needed)?;
            let b = &bodies.contact.buffers;
            // Kept from step to step, outside the step's pool.
            *slot = Some(gpu.outside_step(|| DeviceCover::new(gpu, k, &setup, CoverParticles { shape: &b.shape, cell_start: &b.cell_start, sorted: &b.sorted }))?);
        }
        let cover = slot.as_mut().expect("made");
        cover.run(gpu, k, mass_factor);
        let (covered, parts) = cover.totals(gpu)?;
        if parts > cover.params.capacity as usize {
            needed = 2 * parts;
            continue;
        }
        if check && covered != host_covered {
            bail!("the device's cover found {covered} covered elements where the host's found {host_covered} (step positions in f32 on both)");
        }
        return Ok(covered);
    }
}
