//! The particles' cover on the device (cover.wgsl) against its CPU twins (bit for bit) and the
//! host's cover (fem::cover): the same covered elements and inside bodies, the same parts'
//! coefficients, the same moments to rounding, on the tests' 20 settling disks and on disks
//! across the ends of a periodic channel.

mod common;

use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::CpuFluid;
use pipeflow::gpu::bodies::DeviceBodies;
use pipeflow::gpu::bodies::RigidParts;
use pipeflow::gpu::bodies_twins::rigid_extract;
use pipeflow::gpu::contact::DeviceProjection;
use pipeflow::gpu::cover::{CoverParticles, CoverSetup, DeviceCover};
use pipeflow::gpu::cover_twins::{cover_classify, cover_moments, cover_slots, rigid_gather, rigid_lists, CoverInputs, CoverOutputs, NONE};
use pipeflow::gpu::{Gpu, Kernels};
use pipeflow::particles::contact::Method;
use pipeflow::scene::Scene;
use std::collections::BTreeMap;
use std::path::Path;

const PART: usize = 18;

/// The 20-disk scene at 50×20 cells after one step, its particles where f32 puts them (as the
/// device holds them), covered on the host.
fn settled(text: &str) -> CpuFluid {
    let mut f = CpuFluid::new(Scene::from_str(text, Path::new("cover.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    for p in &mut f.particles {
        p.x = p.x.map(|c| c as f32 as f64);
    }
    f.cover_particles();
    f
}

fn read_outputs(gpu: &Gpu, c: &DeviceCover) -> CoverOutputs {
    let (n, cap) = (c.params.n_elements as usize, c.params.capacity as usize);
    CoverOutputs {
        element_parts: gpu.read(&c.element_parts, n).unwrap(),
        element_inside: gpu.read(&c.element_inside, n).unwrap(),
        element_covered: gpu.read(&c.element_covered, n).unwrap(),
        slot_offset: gpu.read(&c.slot_offset, n + 1).unwrap(),
        part_offset: gpu.read(&c.part_offset, n + 1).unwrap(),
        slot_of: gpu.read(&c.slot_of, n).unwrap(),
        slot_elements: gpu.read(&c.slot_elements, n).unwrap(),
        part_start: gpu.read(&c.part_start, n + 1).unwrap(),
        parts: gpu.read(&c.parts, PART * cap).unwrap(),
        part_body: gpu.read(&c.part_body, cap).unwrap(),
        gradients: gpu.read(&c.gradients, 6 * n).unwrap(),
        slot_density: gpu.read(&c.slot_density, n).unwrap(),
        slot_particle: gpu.read(&c.slot_particle, n).unwrap(),
        overflow: gpu.read::<u32>(&c.overflow, 1).unwrap()[0],
        part_element: gpu.read(&c.part_element, cap).unwrap(),
        rigid_start: gpu.read(&c.rigid_start, c.params.n_particles as usize + 1).unwrap(),
        rigid_list: gpu.read(&c.rigid_list, cap).unwrap(),
        rigid_elem: gpu.read(&c.rigid_elem, cap).unwrap(),
        rigid_moments: gpu.read(&c.rigid_moments, 16 * cap).unwrap(),
        rigid_corners: gpu.read(&c.rigid_corners, 6 * cap).unwrap(),
    }
}

/// Covers `f`'s particles on the device and with the twins; checks them equal and against the
/// host's cover; returns (covered elements, cut elements, parts, largest moment difference
/// relative to the element's area).
fn check_cover(gpu: &Gpu, f: &mut CpuFluid) -> (usize, usize, usize, f64) {
    let k = Kernels::new(gpu).unwrap();
    // The host's export for the device's assembly: its parts' coefficients are the reference.
    (f.device_blocks, f.device_assembly) = (true, true);
    let ops = f.step_operators(2).unwrap();
    let host_parts = ops.penalized.as_ref().expect("exported for the device's assembly");
    let f = &*f;
    let mut bodies = DeviceBodies::new(gpu, &k, f, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6, max_iter: 200, check_every: 20 }).unwrap();
    // The projection builds the particle grid from the uploaded positions.
    bodies.project(gpu, &k).unwrap();
    let covered = f.cover.covered_elements().len();
    let mass_factor = ops.mass_factor;
    let setup = CoverSetup::new(f, &f.particles, &bodies.contact.layout.prm, mass_factor, 3 * covered).unwrap();
    let b = &bodies.contact.buffers;
    let mut cover = DeviceCover::new(gpu, &k, &setup, CoverParticles { shape: &b.shape, cell_start: &b.cell_start, sorted: &b.sorted }).unwrap();
    cover.run(gpu, &k, mass_factor);
    assert_eq!(cover.totals(gpu).unwrap().0, covered);
    let dev = read_outputs(gpu, &cover);

    let n_cells = bodies.contact.layout.n_cells();
    let (shape, cell_start, sorted): (Vec<[f32; 4]>, Vec<u32>, Vec<u32>) =
        (gpu.read(&b.shape, f.particles.len()).unwrap(), gpu.read(&b.cell_start, n_cells + 1).unwrap(), gpu.read(&b.sorted, f.particles.len()).unwrap());
    let inp = CoverInputs {
        params: setup.params,
        corners: &setup.corners,
        areas: &setup.areas,
        element_size: &setup.element_size,
        shape: &shape,
        bodies: &setup.bodies,
        cell_start: &cell_start,
        sorted: &sorted,
        leaves: &setup.leaves,
        physics: &setup.physics,
    };
    let mut twin = CoverOutputs::default();
    cover_classify(&inp, &mut twin);
    cover_slots(&inp, &mut twin);
    cover_moments(&inp, &mut twin);
    rigid_lists(&inp, &mut twin);
    rigid_gather(&inp, &mut twin);
    assert_eq!(dev.overflow, 0, "the device's cover overflowed");
    assert!(dev == twin, "the kernels differ from their twins");

    // The host's cover: the same covered elements, in the same slots, and inside bodies.
    let nt = f.space.mesh.triangles.len();
    let n_slots = dev.slot_offset[nt] as usize;
    assert_eq!(n_slots, covered, "covered elements");
    let (mut worst, mut cut_elements) = (0.0f64, 0);
    let mut host_moments = Vec::new();
    for (s, &t) in f.cover.covered_elements().iter().enumerate() {
        assert_eq!(dev.slot_of[t] as usize, s, "element {t}'s slot");
        assert_eq!(dev.slot_elements[s] as usize, t);
        f.cover.body_moments(t, &mut host_moments);
        let cut = f.cover.is_cut(t);
        cut_elements += usize::from(cut);
        assert_eq!(dev.element_inside[t] == NONE, cut, "element {t}: inside or cut");
        let area = f.space.mesh.area(t);
        let mut by_body: BTreeMap<u32, [f64; 15]> = BTreeMap::new();
        for p in dev.part_start[s] as usize..dev.part_start[s + 1] as usize {
            let m: [f64; 15] = dev.parts[PART * p..PART * p + 15].try_into().unwrap();
            assert!(by_body.insert(dev.part_body[p], m).is_none(), "element {t}: a body twice");
        }
        for (body, m) in &host_moments {
            let d = by_body.get(body).unwrap_or_else(|| panic!("element {t}: body {body} has χ > 0 on the host, no part on the device"));
            worst = worst.max(m.iter().zip(d).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / area);
        }
        for (body, d) in &by_body {
            if !host_moments.iter().any(|e| e.0 == *body) {
                // A body that cuts the element but owns none of its leaves' shares.
                worst = worst.max(d.iter().fold(0.0f64, |a, b| a.max(b.abs())) / area);
            }
        }
        // The coefficients of each body the host has.
        for hp in &host_parts.parts[host_parts.part_start[s] as usize..host_parts.part_start[s + 1] as usize] {
            let p = (dev.part_start[s]..dev.part_start[s + 1])
                .map(|p| p as usize)
                .find(|&p| dev.parts[PART * p..PART * p + 15].iter().zip(&hp.moments).all(|(a, b)| (a - b).abs() <= 1e-13 * area))
                .unwrap_or_else(|| panic!("element {t}: no device part with the host's moments"));
            assert_eq!(dev.parts[PART * p + 15..PART * p + 18], [hp.mass, hp.excess, hp.eta], "element {t}: the part's coefficients");
        }
        assert_eq!(dev.gradients[6 * s..6 * s + 6], host_parts.gradients[s], "element {t}: gradients");
        let want_density = if cut { 0.0 } else { f.particles[dev.element_inside[t] as usize].density };
        assert_eq!(dev.slot_density[s], want_density);
        assert_eq!(dev.slot_particle[s] == 1, f.cover.held(t, 0), "element {t}: held by a particle");
    }
    let parts = dev.part_offset[nt] as usize;
    // Rigid extraction over the device's lists gives the host's over its own parts.
    let n = f.particles.len();
    let host_rigid = RigidParts::from_host(f, &(0..n).collect::<Vec<_>>(), n);
    let dev_rigid = RigidParts {
        start: dev.rigid_start.clone(),
        elem: dev.rigid_elem[..parts].to_vec(),
        moments: dev.rigid_moments[..16 * parts].chunks(16).map(|c| c.try_into().unwrap()).collect(),
        corners: dev.rigid_corners[..6 * parts].chunks(6).map(|c| c.try_into().unwrap()).collect(),
    };
    let tri: Vec<u32> = f.space.elements.iter().flat_map(|e| e.map(|a| a as u32)).collect();
    let u: Vec<f32> = f.space.nodes.iter().map(|x| (0.01 + 0.3 * x[1]) as f32).chain(f.space.nodes.iter().map(|x| (-0.2 * x[0]) as f32)).collect();
    let (want, got) = (rigid_extract(&bodies.params, &host_rigid, &tri, &u), rigid_extract(&bodies.params, &dev_rigid, &tri, &u));
    for (i, (w, g)) in want.iter().zip(&got).enumerate() {
        let ((wv, wo), (gv, go)) = (w.unwrap(), g.unwrap());
        assert!(
            (0..2).all(|c| (wv[c] - gv[c]).abs() <= 1e-6 * wv[0].abs().max(wv[1].abs())) && (wo - go).abs() <= 1e-5 * wo.abs(),
            "particle {i}: V̂ {gv:?} ω {go} from the device's lists, {wv:?} {wo} from the host's"
        );
    }
    (covered, cut_elements, parts, worst)
}

#[test]
fn the_device_cover_matches_its_twins_and_the_host_cover() {
    let Some((gpu, _)) = common::f64_gpu_or_skip("cover_moments") else { return };
    let text = common::SETTLING_20.replace("region = [0.02,", "region = [0.0,").replace("nx = 25", "nx = 50").replace("ny = 10", "ny = 20");
    let mut f = settled(&text);
    let (covered, cut, parts, worst) = check_cover(&gpu, &mut f);
    eprintln!("20 disks: {covered} covered elements ({cut} cut), {parts} parts; kernels = twins (rigid lists included); moments within {worst:.1e} of the host's (relative to the element's area)");
    assert!(cut > 100 && worst < 1e-13, "{worst:.1e}");
    // A disk across the ends of a periodic channel: its image covers the elements at x ≈ 0.
    let mut f = settled(common::PERIODIC_2);
    let near_zero = f.cover.covered_elements().iter().filter(|&&t| f.space.mesh.triangles[t].iter().any(|&i| f.space.mesh.points[i][0] < 0.002)).count();
    let (covered, cut, parts, worst) = check_cover(&gpu, &mut f);
    eprintln!("periodic: {covered} covered elements ({cut} cut, {near_zero} at x ≈ 0), {parts} parts; moments within {worst:.1e}");
    assert!(near_zero > 0 && worst < 1e-13, "{worst:.1e}");
}

/// Nine small disks on one element are more than the device's cover holds: a clear error from
/// its one read-back of the totals, not a wrong cover.
#[test]
fn nine_disks_on_one_element_are_a_clear_error() {
    let Some((gpu, k)) = common::f64_gpu_or_skip("cover_moments") else { return };
    let mut text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 4\nny = 2\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.01\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 1\n".to_string();
    for (i, j) in (0..3).flat_map(|i| (0..3).map(move |j| (i, j))) {
        text += &format!("[[particles]]\ncenter = [{}, {}]\nradius = 0.002\ndensity = 1500.0\n", 0.03 + 0.006 * i as f64, 0.01 + 0.006 * j as f64);
    }
    let f = CpuFluid::new(Scene::from_str(&text, Path::new("crowded.toml")).unwrap().problem).unwrap();
    let mut parts = Vec::new();
    let busiest = f
        .cover
        .covered_elements()
        .iter()
        .map(|&t| {
            f.cover.body_moments(t, &mut parts);
            parts.len()
        })
        .max()
        .unwrap();
    assert!(busiest > 8, "one element holds {busiest} disks");
    let mut bodies = DeviceBodies::new(&gpu, &k, &f, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6, max_iter: 200, check_every: 20 }).unwrap();
    bodies.project(&gpu, &k).unwrap();
    let setup = CoverSetup::new(&f, &f.particles, &bodies.contact.layout.prm, 200.0, 64).unwrap();
    let b = &bodies.contact.buffers;
    let mut cover = DeviceCover::new(&gpu, &k, &setup, CoverParticles { shape: &b.shape, cell_start: &b.cell_start, sorted: &b.sorted }).unwrap();
    cover.run(&gpu, &k, 200.0);
    let e = cover.totals(&gpu).expect_err("nine disks on one element were accepted").to_string();
    assert!(e.contains("more than 8 disks") && e.contains("--backend cpu"), "{e}");
}
