//! The inner PCG's block-Jacobi inverses and the Cahouet–Chabard tables' ŝ, computed on the
//! device from the step's A and B (cluster.wgsl, schur.wgsl), so the host only lists each
//! block's unknowns and band: the dense inverses (pipe-100: 19M entries) are neither computed
//! nor uploaded by the host. Needs SHADER_F64 (the factorization runs in f64); elsewhere the
//! host inverts the blocks and builds the Schur blocks from them (cpu/schur_blocks.rs), which
//! the layout uploads as they are. Where the inner PCG applies the blocks through their band
//! factors, the setup makes no inverses, and ŝ and the Schur blocks come from the factors'
//! columns (gpu::schur_columns).
//!
//! With the Schur blocks, the same estimate B Â⁻¹ Bᵀ is also assembled dense over each
//! cluster's particle vertices and inverted there, in place of 1/ŝ: the diagonal misses how
//! a cluster's pressures couple, and the outer count grew with h and 1/ε for it (`pipeflow
//! bench saddle`).

use super::cluster_tables::DeviceClusterTables;
use super::cluster_twins::{DIRICHLET, NO_GROUP};
use super::kernels::{Dispatch, Kernels};
use super::ops::run;
use super::pcg::{group_sweeps, DeviceBand, DeviceBlocks, DeviceCsr};
use super::schur_columns::{read_rows, DeviceColumns};
use super::twins::BlockTables;
use super::Gpu;
use crate::cpu::SchurPatch;
use anyhow::{bail, Context, Result};

/// Columns of the factorization per cluster_factor dispatch, and rows of the solves per
/// cluster_forward / cluster_back dispatch: few enough that no invocation loops past llvmpipe's
/// limit (a half band of 400: 8 × 7 × 400 and 32 × 400 iterations), many enough to keep the
/// dispatches near 38 per hundred unknowns of a group's largest block (580 for 1,536).
const FACTOR_STEPS: u32 = 8;
const SOLVE_STEPS: u32 = 32;
/// Pivots per schur_pair_invert dispatch (schur.wgsl's INVERT_STEPS): a 1,024-row block's
/// invocation loops 8 × 4 × 1,024 times per dispatch.
const INVERT_STEPS: u32 = 8;

/// Uniform of cluster.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Factor {
    blocks: u32,
    rows: u32,
    group: u32,
    steps: u32,
}

/// Uniform of schur.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Rows {
    n: u32,
    which: u32,
    pad: [u32; 2],
}

/// Per velocity unknown: its group of blocks (or NO_GROUP, DIRICHLET) and its row in the group.
pub fn dof_tables(groups: &[BlockTables], dirichlet: &[bool]) -> (Vec<u32>, Vec<u32>) {
    let mut group: Vec<u32> = dirichlet.iter().map(|&d| if d { DIRICHLET } else { NO_GROUP }).collect();
    let mut row = vec![0u32; dirichlet.len()];
    for (g, t) in groups.iter().enumerate() {
        for (q, &d) in t.block_dofs.iter().enumerate() {
            group[d as usize] = g as u32;
            row[d as usize] = q as u32;
        }
    }
    (group, row)
}

/// Largest Schur block (vertices of one cluster): its inversion is one workgroup's
/// Gauss–Jordan. Larger clusters keep the diagonal ŝ.
pub const MAX_SCHUR_BLOCK: usize = 1024;

/// The block-Jacobi groups and the Schur blocks of one export, on the device with all the
/// setup reads from them (the unknowns' group and row, each group's bands and f64 work space,
/// the Cahouet–Chabard entries ŝ goes into). Made once per host export and kept with it
/// (`solver.gpu_table_drift`): a step that keeps the host's tables neither recomputes nor
/// uploads them (10,000 disks: the listing's 0.16 s on 2 cores, `bench scale`, and an estimated
/// 9 GB of buffers made again). Every buffer the setup writes is rewritten in full at each run.
pub struct ClusterLayout {
    pub groups: Vec<BlockTables>,
    pub blocks: Vec<DeviceBlocks>,
    /// The Schur blocks' pressure blocks (inverses written by the setup).
    pub pressure: Option<(BlockTables, DeviceBlocks)>,
    /// Where the device computes the inverses and ŝ (None: the host inverted the blocks).
    setup: Option<SetupTables>,
}

/// What DeviceSchur reads besides the step's matrices.
struct SetupTables {
    dof_group: wgpu::Buffer,
    dof_row: wgpu::Buffer,
    factor: Vec<Option<FactorTables>>,
    /// Per group its columns where its blocks are swept (gpu::schur_columns), and their
    /// entries in all.
    columns: Vec<Option<DeviceColumns>>,
    column_entries: usize,
    pressure_failed: Option<wgpu::Buffer>,
    /// Of the patch: (pressure index, 1/ŝ there), with its count.
    mass_inverse: Option<(wgpu::Buffer, u32)>,
}

/// One group's band layout for the factorization: each block's half band and first band entry,
/// its failure flags and the f64 band storage (shared by all groups); its block count and
/// largest block.
struct FactorTables {
    band: wgpu::Buffer,
    offsets: wgpu::Buffer,
    failed: wgpu::Buffer,
    work: wgpu::Buffer,
    n_blocks: u32,
    largest: u32,
    /// Entries of the band storage.
    entries: usize,
}

/// The host's part of a ClusterLayout: the groups of blocks within one storage binding each,
/// and with a patch the Schur blocks and, unless the device makes them, the unknowns' group
/// and row.
pub struct BlockListing {
    pub groups: Vec<BlockTables>,
    pub pressure: Option<BlockTables>,
    /// Per velocity unknown its group (or NO_GROUP, DIRICHLET) and row (with a patch, unless
    /// the device makes them from its blocks).
    pub dofs: Option<(Vec<u32>, Vec<u32>)>,
    /// Where the groups are the device's blocks listed by their shape alone
    /// (`BlockListing::of_device`): each group's first block and first row on the device, whose
    /// per-row tables the groups' come from.
    pub device_rows: Option<Vec<[u32; 2]>>,
}

/// What a layout whose inner PCG applies its blocks through their band factors reads to make
/// the factors' columns on the device: the kernels and B there (the step's, whose structure
/// the columns follow).
#[derive(Clone, Copy)]
pub struct BandColumns<'a> {
    pub kernels: &'a Kernels,
    pub b: &'a DeviceCsr,
}

/// The device's blocks a layout lists, in its cluster order: its tables give each unknown's
/// group and row (DeviceClusterTables::dof_tables), so the host neither makes nor uploads
/// them (pipe-10k: 11M unknowns, 90 MB).
pub struct DeviceListed<'a> {
    pub tables: &'a DeviceClusterTables,
    pub kernels: &'a Kernels,
    /// The tables' run summary.
    pub summary: [u32; 5],
}

impl BlockListing {
    /// From an export's blocks: with `patch` (the device computes the inverses) and
    /// `schur_blocks`, the Schur blocks over its particle and obstacle vertices too; without a
    /// patch, the host's Schur blocks (`host_pressure`, inverted) where `schur_blocks`. With
    /// `device_dofs` (the blocks are the device's) the unknowns' group and row are made only
    /// where the Schur blocks need them.
    pub fn new(
        blocks: &[crate::cpu::Block],
        b: &crate::cpu::Csr32,
        patch: Option<&SchurPatch>,
        schur_blocks: bool,
        host_pressure: &[crate::cpu::Block],
        max_bytes: u64,
        device_dofs: bool,
    ) -> BlockListing {
        let groups = BlockTables::groups(blocks, max_bytes);
        // The device's owners cover the particle vertices (there are no obstacles where it
        // makes the blocks).
        let owners = patch.and_then(|p| p.vertex_blocks.as_ref().filter(|_| p.obstacle_vertices.is_empty() && !groups.is_empty()));
        let dofs = patch.filter(|_| !device_dofs || (schur_blocks && owners.is_none())).map(|p| dof_tables(&groups, &p.dirichlet));
        let pressure = match patch {
            Some(patch) if schur_blocks => Some(match (owners, &dofs) {
                (Some(owners), _) => owned_pressure_blocks(patch, owners, max_bytes),
                (None, dofs) => {
                    let (dof_group, dof_row) = dofs.as_ref().expect("made above where the owners are not the device's");
                    super::cluster_twins::pressure_blocks(b, &schur_vertices(patch), &groups, dof_group, dof_row, MAX_SCHUR_BLOCK, (max_bytes / 4) as usize)
                }
            }),
            None if schur_blocks && !host_pressure.is_empty() => Some(host_pressure_tables(host_pressure, max_bytes)),
            _ => None,
        };
        BlockListing { groups, pressure, dofs, device_rows: None }
    }

    /// From the device's blocks by their shape alone (where each block's rows start, one more
    /// entry than blocks, and its half band: DeviceClusterTables::block_shape), in `new`'s
    /// groups: the device keeps their rows and gives each unknown its group and row, and with
    /// `schur_blocks` the patch's particle vertices join the blocks the device chose for them
    /// (its `vertex_blocks`; no obstacles).
    pub fn of_device(block_start: &[u32], block_band: &[u32], patch: &SchurPatch, schur_blocks: bool, max_bytes: u64) -> Result<BlockListing> {
        let (groups, first): (Vec<BlockTables>, Vec<[u32; 2]>) = BlockTables::shape_groups(block_start, block_band, max_bytes).into_iter().unzip();
        let pressure = match (schur_blocks, &patch.vertex_blocks) {
            (false, _) => None,
            (true, Some(owners)) if patch.obstacle_vertices.is_empty() => Some(owned_pressure_blocks(patch, owners, max_bytes)),
            (true, _) => bail!("the Schur blocks of the device's blocks need its vertices' blocks and no obstacle vertices (their blocks are the host's)"),
        };
        Ok(BlockListing { groups, pressure, dofs: None, device_rows: Some(first) })
    }
}

/// The pressure vertices the Schur blocks are made over: the patch's particle vertices, then
/// its obstacle vertices.
fn schur_vertices(patch: &SchurPatch) -> Vec<u32> {
    patch.mass_inverse.iter().map(|p| p[0]).chain(patch.obstacle_vertices.iter().copied()).collect()
}

/// The Schur blocks over the patch's vertices, each vertex in the block `owners` gives it.
fn owned_pressure_blocks(patch: &SchurPatch, owners: &[u32], max_bytes: u64) -> BlockTables {
    let vertices = schur_vertices(patch);
    let owners: Vec<u32> = vertices.iter().map(|&v| owners[v as usize]).collect();
    super::cluster_twins::pressure_blocks_of(&vertices, &owners, MAX_SCHUR_BLOCK, (max_bytes / 4) as usize)
}

/// The host's inverted Schur blocks in one group, as many as one storage binding holds (the
/// rest keep the diagonal ŝ, as on the device).
fn host_pressure_tables(blocks: &[crate::cpu::Block], max_bytes: u64) -> BlockTables {
    let mut entries = 0u64;
    let kept: Vec<crate::cpu::Block> = blocks
        .iter()
        .filter(|blk| {
            let n = blk.inverse.len() as u64;
            let fits = 4 * (entries + n) <= max_bytes;
            entries += if fits { n } else { 0 };
            fits
        })
        .cloned()
        .collect();
    BlockTables::new(&kept)
}

impl ClusterLayout {
    /// BlockListing::new's tables, on the device; `device`: the blocks are the device's, whose
    /// tables give the unknowns' group and row; `band`: the inner PCG applies the velocity
    /// blocks through their band factors (`upload`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        gpu: &Gpu,
        blocks: &[crate::cpu::Block],
        b: &crate::cpu::Csr32,
        patch: Option<&SchurPatch>,
        schur_blocks: bool,
        host_pressure: &[crate::cpu::Block],
        device: Option<DeviceListed>,
        band: Option<BandColumns>,
    ) -> Result<ClusterLayout> {
        let listing = BlockListing::new(blocks, b, patch, schur_blocks, host_pressure, gpu.max_binding_bytes(), device.is_some());
        Self::upload(gpu, listing, patch, device, band)
    }

    /// The device's blocks (`device`) listed without reading their rows back
    /// (BlockListing::of_device): the host reads two integers per block, and each group's
    /// per-row tables are copied on the device from the device's.
    pub fn of_device(gpu: &Gpu, patch: &SchurPatch, schur_blocks: bool, device: DeviceListed, band: Option<BandColumns>) -> Result<ClusterLayout> {
        let (block_start, block_band) = device.tables.block_shape(gpu, &device.summary)?;
        let listing = BlockListing::of_device(&block_start, &block_band, patch, schur_blocks, gpu.max_binding_bytes())?;
        Self::upload(gpu, listing, Some(patch), Some(device), band)
    }

    /// From tables made elsewhere (the kernels' tests): `patch` where the device computes the
    /// inverses.
    pub fn from_tables(gpu: &Gpu, groups: Vec<BlockTables>, pressure: Option<BlockTables>, patch: Option<&SchurPatch>, band: Option<BandColumns>) -> Result<ClusterLayout> {
        let dofs = patch.map(|p| dof_tables(&groups, &p.dirichlet));
        Self::upload(gpu, BlockListing { groups, pressure, dofs, device_rows: None }, patch, None, band)
    }

    /// The tables on the device. The setup runs one group after the other, and every group
    /// factorizes in one shared f64 band storage (pipe-10k: several groups of up to one 2 GiB
    /// storage binding each). With `band` the inner PCG applies each group's blocks
    /// through their f32 band factors (band_solve.wgsl, which cluster_band writes), and such a
    /// group's setup makes no inverses: ŝ and its Schur-block shares come from its columns
    /// (gpu::schur_columns), whose W all swept groups share. A group with a block beyond the
    /// sweeps' limits (pcg::group_sweeps) keeps its inverses. The columns' table is made on
    /// the device (DeviceColumns::make) once the unknowns' group and row are there.
    fn upload(gpu: &Gpu, listing: BlockListing, patch: Option<&SchurPatch>, device: Option<DeviceListed>, band: Option<BandColumns>) -> Result<ClusterLayout> {
        let BlockListing { groups, pressure, dofs, device_rows } = listing;
        if band.is_some() && patch.is_none() {
            bail!("the band factors are the device's: a layout made with the export's patch");
        }
        let factor = match patch {
            Some(_) => FactorTables::upload(gpu, &groups)?,
            None => Vec::new(),
        };
        let swept: Vec<bool> = groups.iter().enumerate().map(|(g, t)| band.is_some() && factor.get(g).is_some_and(Option::is_some) && group_sweeps(t)).collect();
        // Each group's per-row tables: copied on the device where its blocks are the device's
        // and listed by their shape, else uploaded.
        let mut listed = match (&device_rows, &device) {
            (Some(first), Some(d)) => d.tables.group_blocks(gpu, d.kernels, &groups, first)?,
            (Some(_), None) => bail!("blocks listed by their shape need the device's tables their rows are on"),
            (None, _) => Vec::new(),
        }
        .into_iter();
        let mut blocks = Vec::with_capacity(groups.len());
        for (g, t) in groups.iter().enumerate() {
            let mut d = match listed.next() {
                Some(d) => d,
                None => DeviceBlocks::upload_with(gpu, t, None)?,
            };
            match factor.get(g).and_then(Option::as_ref).filter(|_| swept[g]) {
                Some(f) => {
                    let bytes = 4 * f.entries as u64;
                    d.band = Some(DeviceBand {
                        block_band: f.band.clone(),
                        band_offset: f.offsets.clone(),
                        by_column: gpu.zeros("band factor by column", bytes)?,
                        by_row: gpu.zeros("band factor by row", bytes)?,
                        n_blocks: f.n_blocks,
                    });
                }
                None => d.inverses = Some(DeviceBlocks::inverses(gpu, t)?),
            }
            blocks.push(d);
        }
        let pressure = pressure.map(|t| DeviceBlocks::upload(gpu, &t).map(|d| (t, d))).transpose()?;
        let setup = match patch {
            Some(patch) => {
                let (dof_group, dof_row) = match (device, dofs) {
                    (Some(d), _) => d.tables.dof_tables(gpu, d.kernels, &d.summary, &groups)?,
                    (None, Some((dof_group, dof_row))) => (gpu.upload("dof group", &dof_group)?, gpu.upload("dof row", &dof_row)?),
                    (None, None) => bail!("a layout made with a patch lists the unknowns' groups on the host or the device"),
                };
                let (columns, column_entries) = match band.filter(|_| swept.contains(&true)) {
                    Some(BandColumns { kernels, b }) => {
                        let rows = read_rows(patch, pressure.as_ref().map(|(t, _)| t));
                        DeviceColumns::make(gpu, kernels, (&b.row_ptr, &b.col_idx, b.n), &rows, &blocks, &swept, (&dof_group, &dof_row))?
                    }
                    None => (groups.iter().map(|_| None).collect(), 0),
                };
                let pressure_failed = match &pressure {
                    Some((t, _)) if t.rows() > 0 => Some(gpu.zeros("schur block failed", 4 * t.block_band.len() as u64)?),
                    _ => None,
                };
                let pairs = |name: &str, pairs: &[[u32; 2]]| -> Result<Option<(wgpu::Buffer, u32)>> {
                    Ok(match pairs.is_empty() {
                        true => None,
                        false => Some((gpu.upload(name, pairs)?, pairs.len() as u32)),
                    })
                };
                Some(SetupTables { dof_group, dof_row, factor, columns, column_entries, pressure_failed, mass_inverse: pairs("schur patch mass inverse", &patch.mass_inverse)? })
            }
            None => None,
        };
        Ok(ClusterLayout { groups, blocks, pressure, setup })
    }

    /// Entries of the swept groups' columns W, all groups together (the bench's bytes).
    pub fn column_entries(&self) -> usize {
        self.setup.as_ref().map_or(0, |s| s.column_entries)
    }

    /// Per group its column table where it is swept (None for the others, and for all groups
    /// without a device setup), read back for the twins (`np` pressure rows).
    pub fn read_columns(&self, gpu: &Gpu, np: usize) -> Result<Vec<Option<super::schur_columns::ColumnTables>>> {
        match &self.setup {
            Some(s) => s.columns.iter().map(|c| c.as_ref().map(|c| c.read(gpu, np)).transpose()).collect(),
            None => Ok(self.groups.iter().map(|_| None).collect()),
        }
    }
}

impl FactorTables {
    /// Each group's tables (None for a group without blocks), all factorizing in one f64 band
    /// storage of the largest group's size.
    fn upload(gpu: &Gpu, groups: &[BlockTables]) -> Result<Vec<Option<FactorTables>>> {
        let offsets: Vec<(Vec<u32>, usize)> = groups.iter().map(super::twins::band_offsets).collect();
        let most = offsets.iter().map(|(_, entries)| *entries).max().unwrap_or(0);
        let work = gpu.zeros("cluster band f64", 8 * most as u64)?;
        groups
            .iter()
            .zip(offsets)
            .map(|(t, (offsets, entries))| {
                let n_blocks = t.block_band.len();
                if n_blocks == 0 {
                    return Ok(None);
                }
                let largest = (0..n_blocks).map(|b| t.block_start[b + 1] - t.block_start[b]).max().unwrap_or(0);
                Ok(Some(FactorTables {
                    band: gpu.upload("block band", &t.block_band)?,
                    offsets: gpu.upload("band offset", &offsets)?,
                    failed: gpu.zeros("block failed", 4 * n_blocks as u64)?,
                    work: work.clone(),
                    n_blocks: n_blocks as u32,
                    largest,
                    entries,
                }))
            })
            .collect()
    }
}

/// The device setup of the block inverses and ŝ: recorded once per step's operators, run by
/// `run`, which also reports how many blocks were not positive definite.
pub struct DeviceSchur {
    dispatches: Vec<Dispatch>,
    failures: wgpu::Buffer,
}

/// One group's setup (cluster.wgsl): gather its blocks' bands and factorize them; then either
/// solve for their inverses, mirror them and fall back where a pivot was not positive, or,
/// where the group is swept (`columns`), write the f32 band factors and the columns
/// W = L⁻¹ B_Pᵀ from them.
fn group_setup(
    gpu: &Gpu,
    k: &Kernels,
    (a, b): (&DeviceCsr, &DeviceCsr),
    (g, t, d, f): (usize, &BlockTables, &DeviceBlocks, &FactorTables),
    columns: Option<&DeviceColumns>,
    (dof_group, dof_row): (&wgpu::Buffer, &wgpu::Buffer),
    (counter, failures): (&wgpu::Buffer, &wgpu::Buffer),
) -> Vec<Dispatch> {
    let mut out = Vec::new();
    let (n_blocks, largest) = (f.n_blocks, f.largest);
    let bind = |entry: &str, steps: u32| {
        let rows = match entry {
            "column_scatter" | "column_solve" => columns.map_or(0, |c| c.count),
            _ => t.rows() as u32,
        };
        let prm = gpu.uniform("cluster", &Factor { blocks: n_blocks, rows, group: g as u32, steps });
        let mut all = vec![
            (0, &prm),
            (1, &a.row_ptr),
            (2, &a.col_idx),
            (3, &a.values),
            (4, &d.block_start),
            (5, &d.block_entries),
            (6, &d.block_dofs),
            (7, &f.band),
            (8, &f.offsets),
            (9, &f.failed),
            (10, dof_group),
            (11, dof_row),
            (12, &d.row_block),
            (13, &f.work),
            (15, counter),
            (16, failures),
        ];
        all.extend(d.inverses.iter().map(|inv| (14, inv)));
        if let Some(band) = &d.band {
            all.extend([(17, &band.by_column), (18, &band.by_row)]);
        }
        if let Some(c) = columns {
            all.extend([(19, &b.row_ptr), (20, &b.col_idx), (21, &b.values), (22, &c.columns), (23, &c.w)]);
        }
        // Each entry point's layout holds only the bindings it uses.
        let used: &[u32] = match entry {
            "cluster_reset" => &[15],
            "cluster_advance" => &[0, 15],
            "cluster_gather" => &[0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11, 13, 15],
            "cluster_factor" => &[0, 4, 7, 8, 9, 13, 15],
            "cluster_forward" | "cluster_back" => &[0, 4, 5, 7, 8, 12, 13, 14, 15],
            "cluster_mirror" => &[0, 4, 5, 7, 8, 12, 14],
            "cluster_band" => &[0, 1, 2, 3, 4, 6, 7, 8, 9, 12, 13, 16, 17, 18],
            "column_scatter" => &[0, 4, 10, 11, 12, 19, 20, 21, 22, 23],
            "column_solve" => &[0, 4, 7, 8, 15, 18, 22, 23],
            _ => &[0, 1, 2, 3, 4, 5, 6, 9, 12, 14, 16],
        };
        let chosen: Vec<(u32, &wgpu::Buffer)> = all.iter().filter(|(b, _)| used.contains(b)).map(|&(b, buf)| (b, buf)).collect();
        k.bind(gpu, entry, &chosen)
    };
    let per_block = k.groups(n_blocks, 1);
    let per_row = k.groups(t.rows() as u32, 64);
    let one = (1, 1);
    let (reset, advance_factor, advance_solve) = (bind("cluster_reset", 0), bind("cluster_advance", FACTOR_STEPS), bind("cluster_advance", SOLVE_STEPS));
    let step = |entry: &'static str, bind: &wgpu::BindGroup, groups| Dispatch { entry, bind: bind.clone(), groups };
    // Rows counter..counter+SOLVE_STEPS per dispatch, `rows` in all.
    let stepped = |out: &mut Vec<Dispatch>, entry: &'static str, groups, rows: u32| {
        out.push(step("cluster_reset", &reset, one));
        let solve = bind(entry, SOLVE_STEPS);
        for _ in 0..rows.div_ceil(SOLVE_STEPS) {
            out.push(step(entry, &solve, groups));
            out.push(step("cluster_advance", &advance_solve, one));
        }
    };
    out.push(step("cluster_reset", &reset, one));
    out.push(Dispatch { entry: "cluster_gather", bind: bind("cluster_gather", 0), groups: per_block });
    let factor = bind("cluster_factor", FACTOR_STEPS);
    for _ in 0..largest.div_ceil(FACTOR_STEPS) {
        out.push(step("cluster_factor", &factor, per_block));
        out.push(step("cluster_advance", &advance_factor, one));
    }
    match columns {
        Some(c) => {
            out.push(Dispatch { entry: "cluster_band", bind: bind("cluster_band", 0), groups: per_row });
            let per_column = k.groups(c.count, 64);
            out.push(Dispatch { entry: "column_scatter", bind: bind("column_scatter", 0), groups: per_column });
            stepped(&mut out, "column_solve", per_column, c.longest);
        }
        None => {
            for entry in ["cluster_forward", "cluster_back"] {
                stepped(&mut out, entry, per_row, largest);
            }
            out.push(Dispatch { entry: "cluster_mirror", bind: bind("cluster_mirror", 0), groups: per_row });
            out.push(Dispatch { entry: "cluster_fallback", bind: bind("cluster_fallback", 0), groups: per_row });
        }
    }
    out
}

/// The Schur blocks' inverses (a pressure group always has them).
fn inverses_of(pd: &DeviceBlocks) -> &wgpu::Buffer {
    pd.inverses.as_ref().expect("the Schur blocks are inverted in place")
}

impl DeviceSchur {
    /// The setup of `layout`'s inverses (made with a patch) from this step's A and B, and of 1/ŝ
    /// into the Cahouet–Chabard mass term's inverse `mass_inverse` at the patch's rows.
    pub fn new(gpu: &Gpu, k: &Kernels, (a, a_inv_diag): (&DeviceCsr, &wgpu::Buffer), b: &DeviceCsr, layout: &ClusterLayout, mass_inverse: &wgpu::Buffer) -> Result<DeviceSchur> {
        let tables = layout.setup.as_ref().context("the device computes the inverses of a layout made with the export's patch")?;
        let (dof_group, dof_row) = (&tables.dof_group, &tables.dof_row);
        let failures = gpu.zeros("factorization failures", 4)?;
        let counter = gpu.zeros("cluster counter", 4)?;
        let mut dispatches = Vec::new();
        // ŝ and the Schur blocks: first their point-Jacobi part, then each group's share right
        // after its setup (the groups share one f64 band storage and the swept groups one W,
        // which the next group's setup overwrites: ClusterLayout::upload), in group order, so
        // each sum keeps one order.
        let np = b.n;
        let s_hat = gpu.zeros("schur diagonal", 4 * np as u64)?;
        let rows = |which: u32| gpu.uniform("schur rows", &Rows { n: np as u32, which, pad: [0; 2] });
        let u = rows(0);
        let bind = k.bind(gpu, "schur_jacobi", &[(0, &u), (1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (4, a_inv_diag), (5, dof_group), (11, &s_hat)]);
        dispatches.push(Dispatch { entry: "schur_jacobi", bind, groups: k.groups(np as u32, 64) });
        let schur = match (&layout.pressure, &tables.pressure_failed) {
            (Some((pt, pd)), Some(p_failed)) => Some((pt, pd, p_failed, pt.entries() as u32, pt.block_band.len() as u32)),
            _ => None,
        };
        let pair_rows = |which: u32| {
            let (entries, count) = schur.map(|(_, _, _, e, c)| (e, c)).unwrap_or((0, 0));
            gpu.uniform("schur pair rows", &Rows { n: entries, which, pad: [count, 0] })
        };
        let pair_u = pair_rows(0);
        if let Some((_, pd, p_failed, entries, _)) = schur {
            let binds = [
                (0, &pair_u),
                (1, &b.row_ptr),
                (2, &b.col_idx),
                (3, &b.values),
                (4, a_inv_diag),
                (5, dof_group),
                (18, p_failed),
                (14, &pd.block_start),
                (15, &pd.block_entries),
                (16, &pd.block_dofs),
                (17, inverses_of(pd)),
            ];
            dispatches.push(Dispatch { entry: "schur_pair_jacobi", bind: k.bind(gpu, "schur_pair_jacobi", &binds), groups: k.groups(entries, 64) });
        }
        for (g, ((t, d), f)) in layout.groups.iter().zip(&layout.blocks).zip(&tables.factor).enumerate() {
            let columns = tables.columns.get(g).and_then(Option::as_ref);
            if let Some(f) = f {
                dispatches.extend(group_setup(gpu, k, (a, b), (g, t, d, f), columns, (dof_group, dof_row), (&counter, &failures)));
            }
            let u = rows(g as u32);
            let group_pair_u = pair_rows(g as u32);
            let pressure = schur.map(|(_, pd, _, _, _)| [(14, &pd.block_start), (15, &pd.block_entries), (16, &pd.block_dofs), (17, inverses_of(pd))]);
            let pair_groups = schur.map_or((0, 0), |(_, _, _, entries, _)| k.groups(entries, 64));
            match (columns, &d.inverses) {
                (Some(c), _) => {
                    let own = [(8, &d.block_start), (20, &c.columns), (21, &c.row_columns), (22, &c.w)];
                    let bind = k.bind(gpu, "column_norms", &[[(0, &u), (11, &s_hat)].as_slice(), &own].concat());
                    dispatches.push(Dispatch { entry: "column_norms", bind, groups: k.groups(np as u32, 64) });
                    if let Some(pressure) = pressure {
                        let bind = k.bind(gpu, "column_pairs", &[[(0, &group_pair_u)].as_slice(), &own, &pressure].concat());
                        dispatches.push(Dispatch { entry: "column_pairs", bind, groups: pair_groups });
                    }
                }
                (None, Some(inverses)) => {
                    let own = [(1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (5, dof_group), (6, dof_row), (7, &d.row_block), (8, &d.block_start), (9, &d.block_entries), (10, inverses)];
                    let bind = k.bind(gpu, "schur_blocks", &[[(0, &u), (11, &s_hat)].as_slice(), &own].concat());
                    dispatches.push(Dispatch { entry: "schur_blocks", bind, groups: k.groups(np as u32, 64) });
                    if let Some(pressure) = pressure {
                        let bind = k.bind(gpu, "schur_pair_blocks", &[[(0, &group_pair_u)].as_slice(), &own, &pressure].concat());
                        dispatches.push(Dispatch { entry: "schur_pair_blocks", bind, groups: pair_groups });
                    }
                }
                (None, None) => bail!("group {g} has neither inverses nor columns"),
            }
        }
        if let Some((pt, pd, p_failed, entries, count)) = schur {
            let bind = k.bind(gpu, "schur_pair_mirror", &[(0, &pair_u), (14, &pd.block_start), (15, &pd.block_entries), (17, inverses_of(pd))]);
            dispatches.push(Dispatch { entry: "schur_pair_mirror", bind, groups: k.groups(entries, 64) });
            let largest = (0..count as usize).map(|b| pt.block_start[b + 1] - pt.block_start[b]).max().unwrap_or(0);
            for first_pivot in (0..largest).step_by(INVERT_STEPS as usize) {
                let u = pair_rows(first_pivot);
                let bind = k.bind(gpu, "schur_pair_invert", &[(0, &u), (14, &pd.block_start), (15, &pd.block_entries), (17, inverses_of(pd)), (18, p_failed)]);
                dispatches.push(Dispatch { entry: "schur_pair_invert", bind, groups: k.groups(count, 1) });
            }
            let bind = k.bind(
                gpu,
                "schur_pair_symmetrize",
                &[(0, &pair_u), (11, &s_hat), (14, &pd.block_start), (15, &pd.block_entries), (16, &pd.block_dofs), (17, inverses_of(pd)), (18, p_failed), (19, &failures)],
            );
            dispatches.push(Dispatch { entry: "schur_pair_symmetrize", bind, groups: k.groups(entries, 64) });
        }
        if let Some((p, n)) = &tables.mass_inverse {
            let u = gpu.uniform("schur patch", &Rows { n: *n, which: 1, pad: [0; 2] });
            let bind = k.bind(gpu, "schur_patch", &[(0, &u), (11, &s_hat), (12, p), (13, mass_inverse)]);
            dispatches.push(Dispatch { entry: "schur_patch", bind, groups: k.groups(*n, 64) });
        }
        Ok(DeviceSchur { dispatches, failures })
    }

    /// Runs the setup; returns the number of blocks that fell back to their diagonal (velocity
    /// blocks to point Jacobi, Schur blocks to 1/ŝ).
    pub fn run(&self, gpu: &Gpu, k: &Kernels) -> Result<u32> {
        run(gpu, k, &[&self.dispatches]);
        Ok(gpu.read::<u32>(&self.failures, 1)?[0])
    }
}
