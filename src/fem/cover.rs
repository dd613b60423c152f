//! Which elements the bodies cover, and the quadrature that integrates their indicator.
//!
//! Elements wholly outside every body, or wholly inside one, use the plain 7-point rule with a
//! constant indicator. Elements cut by a body boundary are split recursively into four, only
//! where a sub-triangle is still cut, down to `levels`; at the last level a cut sub-triangle's
//! indicator is its exact clipped area fraction, so the indicator's integral over each element is
//! exact and the body has exactly its area πR².

use super::basis::{point, Tri};
use super::geometry::{classify, disk_triangle_area, Side};
use super::moments::{monomials, whole_element, MOMENTS};
use super::quadrature::RULE7;
use crate::mesh::Mesh;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disk {
    pub center: [f64; 2],
    pub radius: f64,
}

/// The least χ of a body that holds part of an element: below it, χ is the clipping's rounding
/// (a disk that only grazes the element: the host's and the device's covers put 2e-16 or 0
/// there), and the element is covered but held by no body.
pub const HELD_CHI: f64 = 1e-12;

/// One quadrature point: barycentric coordinates in the element, absolute weight, the
/// indicator value χ ∈ [0, 1] there and the body it belongs to (meaningful when χ > 0).
#[derive(Clone, Copy, Debug)]
pub struct QuadPoint {
    pub bary: [f64; 3],
    pub weight: f64,
    pub chi: f64,
    pub body: u32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum ElementClass {
    Fluid,
    Inside(u32),
    Cut,
}

/// Per-element quadrature for a set of disks on a mesh.
pub struct Cover {
    class: Vec<ElementClass>,
    /// Offsets of each element's points in the point-indexed arrays (characteristics feet).
    pub offsets: Vec<usize>,
    /// Cut elements' points, one chunk per range of elements the threads made (never joined
    /// into one: at 1,000 disks they are 4.5M), and each element's [chunk, start, end].
    cut_chunks: Vec<Vec<QuadPoint>>,
    cut_span: Vec<[u32; 3]>,
    areas: Vec<f64>,
    covered: Vec<usize>,
    pub cut_elements: usize,
}

impl Cover {
    pub fn new(mesh: &Mesh, grid: &crate::mesh::PointLocator, bodies: &[Disk], levels: usize) -> Self {
        // In a periodic channel a disk across x = 0 or x = L also covers the other end: its
        // image takes part under the same body number.
        let mut disks: Vec<Disk> = bodies.to_vec();
        let mut body_of: Vec<u32> = (0..bodies.len() as u32).collect();
        if let Some(l) = mesh.period {
            for (b, d) in bodies.iter().enumerate() {
                for shift in [l, -l] {
                    let x = d.center[0] + shift;
                    if x + d.radius > 0.0 && x - d.radius < l {
                        disks.push(Disk { center: [x, d.center[1]], radius: d.radius });
                        body_of.push(b as u32);
                    }
                }
            }
        }
        let disks = &disks[..];
        let nt = mesh.triangles.len();
        let areas: Vec<f64> = (0..nt).map(|t| mesh.area(t)).collect();
        let mut class = vec![ElementClass::Fluid; nt];
        // Candidate disks per element through the disks' bounding boxes (each disk's elements
        // found across threads), listed per element in increasing disk order.
        let mut in_box: Vec<Vec<u32>> = vec![Vec::new(); disks.len()];
        crate::parallel::for_each_shared(&mut in_box, |b, elements| {
            let d = &disks[b];
            *elements = grid.triangles_in_box([d.center[0] - d.radius, d.center[1] - d.radius], [d.center[0] + d.radius, d.center[1] + d.radius]).into_iter().map(|t| t as u32).collect();
        });
        let mut near_start = vec![0u32; nt + 1];
        in_box.iter().flatten().for_each(|&t| near_start[t as usize + 1] += 1);
        (0..nt).for_each(|t| near_start[t + 1] += near_start[t]);
        let mut near_disks = vec![0u32; near_start[nt] as usize];
        let mut filled = near_start.clone();
        for (b, elements) in in_box.iter().enumerate() {
            for &t in elements {
                near_disks[filled[t as usize] as usize] = b as u32;
                filled[t as usize] += 1;
            }
        }
        let near = |t: usize| &near_disks[near_start[t] as usize..near_start[t + 1] as usize];
        // Elements in consecutive ranges on all threads, their cut points joined in element
        // order: the same cover as one thread makes.
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let per_thread = nt.div_ceil(threads).max(1);
        let classify_range = |range: std::ops::Range<usize>, class: &mut [ElementClass]| {
            let (mut points, mut spans) = (Vec::new(), Vec::with_capacity(range.len()));
            for (t, c) in range.zip(class.iter_mut()) {
                let start = points.len() as u32;
                let v: Tri = mesh.triangles[t].map(|i| mesh.points[i]);
                let mut any_cut = false;
                for &b in near(t) {
                    match classify(disks[b as usize].center, disks[b as usize].radius, &v) {
                        Side::Inside => *c = ElementClass::Inside(b),
                        Side::Cut => any_cut = true,
                        Side::Outside => {}
                    }
                }
                if any_cut && !matches!(*c, ElementClass::Inside(_)) {
                    *c = ElementClass::Cut;
                    refine(&v, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], areas[t], levels, disks, near(t), &mut points);
                }
                spans.push([start, points.len() as u32]);
            }
            // Periodic images count as their body.
            points.iter_mut().for_each(|q| q.body = body_of[q.body as usize]);
            for c in class.iter_mut() {
                if let ElementClass::Inside(b) = c {
                    *b = body_of[*b as usize];
                }
            }
            (points, spans)
        };
        let parts: Vec<(Vec<QuadPoint>, Vec<[u32; 2]>)> = std::thread::scope(|s| {
            let handles: Vec<_> = class
                .chunks_mut(per_thread)
                .enumerate()
                .map(|(k, chunk)| {
                    let range = k * per_thread..(k * per_thread + chunk.len());
                    s.spawn(move || classify_range(range, chunk))
                })
                .collect();
            handles.into_iter().map(|h| h.join().expect("a cover thread")).collect()
        });
        let mut cut_span = Vec::with_capacity(nt);
        let mut cut_chunks = Vec::with_capacity(parts.len());
        for (k, (points, spans)) in parts.into_iter().enumerate() {
            cut_span.extend(spans.into_iter().map(|[a, b]| [k as u32, a, b]));
            cut_chunks.push(points);
        }
        let cut_elements = class.iter().filter(|c| **c == ElementClass::Cut).count();
        let mut offsets = vec![0; nt + 1];
        for t in 0..nt {
            let n = if class[t] == ElementClass::Cut { (cut_span[t][2] - cut_span[t][1]) as usize } else { RULE7.len() };
            offsets[t + 1] = offsets[t] + n;
        }
        let covered = (0..nt).filter(|&t| class[t] != ElementClass::Fluid).collect();
        Cover { class, offsets, cut_chunks, cut_span, areas, cut_elements, covered }
    }

    /// Elements a body covers, wholly or in part, in increasing order.
    pub fn covered_elements(&self) -> &[usize] {
        &self.covered
    }

    pub fn is_cut(&self, t: usize) -> bool {
        self.class[t] == ElementClass::Cut
    }

    pub fn is_covered(&self, t: usize) -> bool {
        self.class[t] != ElementClass::Fluid
    }

    /// Whether a body holds part of element `t` (χ above HELD_CHI at one of its points; bodies
    /// numbered from `first_body`).
    pub fn held(&self, t: usize, first_body: u32) -> bool {
        let mut held = false;
        self.for_each_point(t, |q| held |= q.chi > HELD_CHI && q.body >= first_body);
        held
    }

    /// Calls `f` for every quadrature point of element `t`.
    pub fn for_each_point(&self, t: usize, mut f: impl FnMut(&QuadPoint)) {
        match self.class[t] {
            ElementClass::Cut => {
                let [chunk, start, end] = self.cut_span[t];
                self.cut_chunks[chunk as usize][start as usize..end as usize].iter().for_each(f)
            }
            c => {
                let (chi, body) = match c {
                    ElementClass::Inside(b) => (1.0, b),
                    _ => (0.0, 0),
                };
                for (l, w) in RULE7 {
                    f(&QuadPoint { bary: l, weight: w * self.areas[t], chi, body });
                }
            }
        }
    }

    /// Each body's χ-weighted moments ∫_T χ_b λ^β on element `t` (fem::moments), bodies in
    /// increasing order, into `out` (cleared): summed over the leaves' points on a cut element,
    /// in closed form on an element inside one body, none on a fluid element.
    pub fn body_moments(&self, t: usize, out: &mut Vec<(u32, [f64; MOMENTS])>) {
        out.clear();
        match self.class[t] {
            ElementClass::Fluid => {}
            ElementClass::Inside(b) => out.push((b, whole_element(self.areas[t]))),
            ElementClass::Cut => {
                self.for_each_point(t, |q| {
                    if q.chi <= 0.0 {
                        return;
                    }
                    let at = match out.iter().position(|e| e.0 == q.body) {
                        Some(at) => at,
                        None => {
                            out.push((q.body, [0.0; MOMENTS]));
                            out.len() - 1
                        }
                    };
                    let w = q.weight * q.chi;
                    out[at].1.iter_mut().zip(monomials(q.bary)).for_each(|(m, x)| *m += w * x);
                });
                out.sort_by_key(|e| e.0);
            }
        }
    }

    pub fn total_points(&self) -> usize {
        *self.offsets.last().unwrap()
    }

    /// ∫ χ_b over the mesh for each body.
    pub fn body_areas(&self, nbodies: usize) -> Vec<f64> {
        let mut a = vec![0.0; nbodies];
        for t in 0..self.class.len() {
            self.for_each_point(t, |q| {
                if q.chi > 0.0 {
                    a[q.body as usize] += q.chi * q.weight;
                }
            });
        }
        a
    }
}

fn refine(parent: &Tri, sub: [[f64; 3]; 3], area: f64, level: usize, disks: &[Disk], bodies: &[u32], out: &mut Vec<QuadPoint>) {
    let v: Tri = sub.map(|l| point(parent, l));
    let mut cut = Vec::new();
    let mut inside: Option<u32> = None;
    for &b in bodies {
        match classify(disks[b as usize].center, disks[b as usize].radius, &v) {
            Side::Inside => inside = Some(b),
            Side::Cut => cut.push(b),
            Side::Outside => {}
        }
    }
    let emit = |chi: f64, body: u32, out: &mut Vec<QuadPoint>| {
        for (l, w) in RULE7 {
            let bary = [0, 1, 2].map(|k| l[0] * sub[0][k] + l[1] * sub[1][k] + l[2] * sub[2][k]);
            out.push(QuadPoint { bary, weight: w * area, chi, body });
        }
    };
    if let Some(b) = inside {
        emit(1.0, b, out);
    } else if cut.is_empty() {
        emit(0.0, 0, out);
    } else if level == 0 {
        let mut chi = 0.0;
        let mut best = (0.0, cut[0]);
        for &b in &cut {
            let d = disks[b as usize];
            let f = (disk_triangle_area(d.center, d.radius, &v) / area).min(1.0);
            chi += f;
            if f > best.0 {
                best = (f, b);
            }
        }
        emit(chi.min(1.0), best.1, out);
    } else {
        let mid = |a: [f64; 3], b: [f64; 3]| [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])];
        let (m01, m12, m20) = (mid(sub[0], sub[1]), mid(sub[1], sub[2]), mid(sub[2], sub[0]));
        for s in [[sub[0], m01, m20], [m01, sub[1], m12], [m20, m12, sub[2]], [m01, m12, m20]] {
            refine(parent, s, 0.25 * area, level - 1, disks, &cut, out);
        }
    }
}

impl Cover {
    /// Covered fraction of each element, ∫_T χ / |T| (the η indicator written to VTU).
    pub fn element_fractions(&self) -> Vec<f64> {
        (0..self.class.len())
            .map(|t| {
                let mut s = 0.0;
                self.for_each_point(t, |q| s += q.chi * q.weight);
                s / self.areas[t]
            })
            .collect()
    }
}
