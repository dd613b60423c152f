//! Characteristics: the foot X^n(x) of the trajectory through each quadrature point, traced back
//! with the midpoint rule (RK2), located in the mesh and interpolated with the P2 basis. A foot
//! outside the domain takes the value at the nearest boundary point.

use super::fluid::CpuFluid;
use crate::fem::basis::{p2_eval, point};
use crate::mesh::Located;
use crate::problem::Scheme;

impl CpuFluid {
    /// Fills `history` with u^n∘X¹ (BDF1) or (4 u^n∘X¹ − u^{n−1}∘X²)/2 (BDF2), element blocks
    /// in parallel (each block owns its points' slice: no shared writes).
    pub(super) fn characteristics(&mut self) {
        let nt = self.space.mesh.triangles.len();
        let mut history = std::mem::take(&mut self.history);
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16);
        let blocks = (4 * threads).min(nt.max(1));
        let mut rest: &mut [[f64; 2]] = &mut history;
        let mut jobs = Vec::with_capacity(blocks);
        let mut consumed = 0;
        for b in 0..blocks {
            let (t0, t1) = (b * nt / blocks, (b + 1) * nt / blocks);
            let len = self.cover.offsets[t1] - self.cover.offsets[t0];
            let (mine, tail) = rest.split_at_mut(len);
            rest = tail;
            consumed += len;
            jobs.push((t0, t1, mine));
        }
        debug_assert_eq!(consumed, self.cover.total_points());
        let this = &*self;
        std::thread::scope(|s| {
            #[allow(clippy::type_complexity)] // a one-off tuple, named where it is used
            let mut chunks: Vec<Vec<(usize, usize, &mut [[f64; 2]])>> = (0..threads).map(|_| Vec::new()).collect();
            for (k, job) in jobs.into_iter().enumerate() {
                chunks[k % threads].push(job);
            }
            for chunk in chunks {
                s.spawn(move || {
                    for (t0, t1, out) in chunk {
                        this.characteristics_block(t0, t1, out);
                    }
                });
            }
        });
        self.history = history;
    }

    /// Cut elements carry hundreds of sub-triangle points: there the history is traced from
    /// the element's six P2 nodes and interpolated (exact for quadratic fields, O(h³) else).
    fn characteristics_block(&self, t0: usize, t1: usize, out: &mut [[f64; 2]]) {
        let base = self.cover.offsets[t0];
        for t in t0..t1 {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let mut q = self.cover.offsets[t] - base;
            if self.cover.is_cut(t) {
                const NODES: [[f64; 3]; 6] = [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.], [0.5, 0.5, 0.], [0., 0.5, 0.5], [0.5, 0., 0.5]];
                let h = NODES.map(|l| self.history_at(t, &v, l));
                let (hx, hy) = (h.map(|a| a[0]), h.map(|a| a[1]));
                self.cover.for_each_point(t, |qp| {
                    out[q] = [p2_eval(qp.bary, &hx), p2_eval(qp.bary, &hy)];
                    q += 1;
                });
                continue;
            }
            self.cover.for_each_point(t, |qp| {
                out[q] = self.history_at(t, &v, qp.bary);
                q += 1;
            });
        }
    }

    /// The history velocity at arbitrary points, flattened [x, y, x, y, ...] (the reference the
    /// GPU characteristics are held against).
    pub fn history_at_trace_points(&self, points: &[[f32; 2]]) -> Vec<f64> {
        points
            .iter()
            .flat_map(|p| {
                let at = self.locate([p[0] as f64, p[1] as f64]);
                let v = self.space.mesh.triangles[at.triangle].map(|i| self.space.mesh.points[i]);
                self.history_at(at.triangle, &v, at.bary)
            })
            .collect()
    }

    /// The history velocity at the point of element `t` with barycentric coordinates `l`.
    fn history_at(&self, t: usize, v: &[[f64; 2]; 3], l: [f64; 3]) -> [f64; 2] {
        let dt = self.problem.dt;
        let bdf2 = self.problem.scheme == Scheme::Bdf2 && self.step >= 2;
        let here = Located { triangle: t, bary: l, clamped: false };
        let x = point(v, l);
        if bdf2 {
            // Velocity at t_{n+1/2} ≈ 1.5 u^n − 0.5 u^{n−1}, at t_{n−1/2} ≈ (u^n + u^{n−1})/2.
            let late = |at: &Located| self.blend(at, 1.5, -0.5);
            let early = |at: &Located| self.blend(at, 0.5, 0.5);
            let x1 = self.trace(x, &here, dt, &late);
            let l1 = self.locate(x1);
            let x2 = self.trace(x1, &l1, dt, &early);
            let l2 = self.locate(x2);
            let a = self.velocity_at(&self.x, &l1);
            let b = self.velocity_at(&self.x_prev, &l2);
            [0.5 * (4.0 * a[0] - b[0]), 0.5 * (4.0 * a[1] - b[1])]
        } else {
            let now = |at: &Located| self.velocity_at(&self.x, at);
            let x1 = self.trace(x, &here, dt, &now);
            self.velocity_at(&self.x, &self.locate(x1))
        }
    }

    fn blend(&self, at: &Located, a: f64, b: f64) -> [f64; 2] {
        let u = self.velocity_at(&self.x, at);
        let w = self.velocity_at(&self.x_prev, at);
        [a * u[0] + b * w[0], a * u[1] + b * w[1]]
    }

    /// Midpoint rule backwards over dt from x (located at `here`) in the field `vel`.
    fn trace(&self, x: [f64; 2], here: &Located, dt: f64, vel: &dyn Fn(&Located) -> [f64; 2]) -> [f64; 2] {
        let u0 = vel(here);
        let xm = [x[0] - 0.5 * dt * u0[0], x[1] - 0.5 * dt * u0[1]];
        let um = vel(&self.locate(xm));
        [x[0] - dt * um[0], x[1] - dt * um[1]]
    }

    /// Largest CFL number |u| Δt / h over the P2 nodes' elements.
    pub fn cfl(&self) -> f64 {
        let nn = self.space.n_velocity_nodes();
        let mut c: f64 = 0.0;
        for (t, el) in self.space.elements.iter().enumerate() {
            let umax = el.iter().map(|&a| (self.x[a].powi(2) + self.x[nn + a].powi(2)).sqrt()).fold(0.0, f64::max);
            c = c.max(umax * self.problem.dt / self.element_size[t]);
        }
        c
    }
}
