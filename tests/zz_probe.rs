use pipeflow::backend::Stages;
#[test]
fn probe() {
    let count: usize = std::env::var("COUNT").unwrap().parse().unwrap();
    let t = std::time::Instant::now();
    let gpu = pipeflow::gpu::Gpu::open(pipeflow::gpu::AdapterChoice::Any).unwrap();
    let mut g = pipeflow::gpu::fluid::GpuFluid::new(scene(count).problem, gpu).unwrap();
    let setup = t.elapsed().as_secs_f64();
    g.begin_step().unwrap();
    g.advect().unwrap();
    g.assemble().unwrap();
    eprintln!("PROBE count {count}: unknowns {}, setup {setup:.1} s, begin+assemble {:.1} s, device peak {} B, host peak {} B, {}", g.host().n_dofs(), t.elapsed().as_secs_f64() - setup, g.peak_buffer_bytes(), pipeflow::memory::host_peak_bytes().unwrap(), g.solver_description());
}
fn scene(count: usize) -> pipeflow::scene::Scene {
    let length = 1.4 * count as f64 / 100.0;
    let nx = (280.0 * count as f64 / 100.0).round() as usize;
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = {length}\nheight = 0.24\nnx = {nx}\nny = 48\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n[[particle_sets]]\ncount = {count}\nradius = 0.015\ndensity = 2250.0\nregion = [0.0, 0.0, {x1}, 0.24]\nseed = 2024\nmin_gap = 0.006\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n", x1 = length * (1.0 - 1e-9)
    );
    pipeflow::scene::Scene::from_str(&text, std::path::Path::new("bench-scale.toml")).unwrap()
}
