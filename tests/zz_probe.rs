use pipeflow::cpu::CpuFluid;
fn pipe_scene(count: usize) -> pipeflow::scene::Scene {
    let length = 1.4 * count as f64 / 100.0;
    let nx = (280.0 * count as f64 / 100.0).round() as usize;
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = {length}\nheight = 0.24\nnx = {nx}\nny = 48\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n[[particle_sets]]\ncount = {count}\nradius = 0.015\ndensity = 2250.0\nregion = [0.0, 0.0, {x1}, 0.24]\nseed = 2024\nmin_gap = 0.006\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n", x1 = length * (1.0 - 1e-9)
    );
    pipeflow::scene::Scene::from_str(&text, std::path::Path::new("bench-scale.toml")).unwrap()
}
#[test]
fn probe() {
    for count in [100usize, 400, 1000] {
        let scene = pipe_scene(count);
        let mut f = CpuFluid::new(scene.problem.clone()).unwrap();
        f.device_blocks = true;
        f.device_assembly = true;
        let mut best = (f64::INFINITY, f64::INFINITY);
        let mut pts = 0;
        for _ in 0..4 {
            let t = std::time::Instant::now();
            f.cover_particles();
            let c = t.elapsed().as_secs_f64();
            let t = std::time::Instant::now();
            let ops = f.step_operators(2).unwrap();
            let e = t.elapsed().as_secs_f64();
            pts = ops.penalized.as_ref().map_or(0, |p| p.points.len());
            if c + e < best.0 + best.1 { best = (c, e); }
        }
        eprintln!("PROBE {count} disks {} unknowns: cover {:.4} export {:.4} total {:.4} points {pts}", f.n_dofs(), best.0, best.1, best.0 + best.1);
    }
}
