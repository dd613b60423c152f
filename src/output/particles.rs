//! Particles as VTK PolyData points (radius, velocity, angular velocity, angle, id).

use super::vtk_xml::VtkEncoding;
use super::write_atomic;
use crate::particles::Particle;
use std::fmt::Write as _;
use std::path::Path;

/// `loads`, where given: each particle's hydrodynamic force (x, y) and torque.
pub fn write_vtp(path: &Path, particles: &[Particle], loads: Option<&[[f64; 3]]>, encoding: VtkEncoding) -> std::io::Result<()> {
    let n = particles.len();
    let mut x = String::with_capacity(200 * (n + 1));
    x.push_str("<?xml version=\"1.0\"?>\n");
    x.push_str(&encoding.file_tag("PolyData"));
    x.push_str("<PolyData>\n");
    let _ = writeln!(x, "<Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">");
    x.push_str("<Points>\n");
    let points: Vec<f64> = particles.iter().flat_map(|p| [p.x[0], p.x[1], 0.0]).collect();
    encoding.f64_array(&mut x, None, 3, &points);
    x.push_str("</Points>\n<Verts>\n");
    encoding.i64_array(&mut x, "connectivity", &(0..n as i64).collect::<Vec<_>>());
    encoding.i64_array(&mut x, "offsets", &(1..=n as i64).collect::<Vec<_>>());
    x.push_str("</Verts>\n<PointData Scalars=\"radius\" Vectors=\"velocity\">\n");
    let scalar = |x: &mut String, name: &str, f: &dyn Fn(&Particle) -> f64| encoding.f64_array(x, Some(name), 1, &particles.iter().map(f).collect::<Vec<_>>());
    scalar(&mut x, "radius", &|p| p.radius);
    scalar(&mut x, "omega", &|p| p.omega);
    scalar(&mut x, "theta", &|p| p.theta);
    scalar(&mut x, "id", &|p| p.id as f64);
    let velocity: Vec<f64> = particles.iter().flat_map(|p| [p.v[0], p.v[1], 0.0]).collect();
    encoding.f64_array(&mut x, Some("velocity"), 3, &velocity);
    if let Some(loads) = loads {
        let force: Vec<f64> = loads.iter().flat_map(|l| [l[0], l[1], 0.0]).collect();
        encoding.f64_array(&mut x, Some("force"), 3, &force);
        encoding.f64_array(&mut x, Some("torque"), 1, &loads.iter().map(|l| l[2]).collect::<Vec<_>>());
    }
    x.push_str("</PointData>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    write_atomic(path, x.as_bytes())
}
