//! Particles as VTK PolyData points (radius, velocity, angular velocity, angle, id).

use super::write_atomic;
use crate::particles::Particle;
use std::fmt::Write as _;
use std::path::Path;

/// `loads`, where given: each particle's hydrodynamic force (x, y) and torque.
pub fn write_vtp(path: &Path, particles: &[Particle], loads: Option<&[[f64; 3]]>) -> std::io::Result<()> {
    let n = particles.len();
    let mut x = String::with_capacity(200 * (n + 1));
    x.push_str("<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n<PolyData>\n");
    let _ = writeln!(x, "<Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">");
    x.push_str("<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for p in particles {
        let _ = writeln!(x, "{:.10e} {:.10e} 0", p.x[0], p.x[1]);
    }
    x.push_str("</DataArray>\n</Points>\n<Verts>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for k in 0..n {
        let _ = write!(x, "{k} ");
    }
    x.push_str("\n</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for k in 0..n {
        let _ = write!(x, "{} ", k + 1);
    }
    x.push_str("\n</DataArray>\n</Verts>\n<PointData Scalars=\"radius\" Vectors=\"velocity\">\n");
    let scalar = |x: &mut String, name: &str, f: &dyn Fn(&Particle) -> f64| {
        let _ = writeln!(x, "<DataArray type=\"Float64\" Name=\"{name}\" format=\"ascii\">");
        for p in particles {
            let _ = writeln!(x, "{:.10e}", f(p));
        }
        x.push_str("</DataArray>\n");
    };
    scalar(&mut x, "radius", &|p| p.radius);
    scalar(&mut x, "omega", &|p| p.omega);
    scalar(&mut x, "theta", &|p| p.theta);
    scalar(&mut x, "id", &|p| p.id as f64);
    x.push_str("<DataArray type=\"Float64\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for p in particles {
        let _ = writeln!(x, "{:.10e} {:.10e} 0", p.v[0], p.v[1]);
    }
    x.push_str("</DataArray>\n");
    if let Some(loads) = loads {
        x.push_str("<DataArray type=\"Float64\" Name=\"force\" NumberOfComponents=\"3\" format=\"ascii\">\n");
        for l in loads {
            let _ = writeln!(x, "{:.10e} {:.10e} 0", l[0], l[1]);
        }
        x.push_str("</DataArray>\n<DataArray type=\"Float64\" Name=\"torque\" format=\"ascii\">\n");
        for l in loads {
            let _ = writeln!(x, "{:.10e}", l[2]);
        }
        x.push_str("</DataArray>\n");
    }
    x.push_str("</PointData>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    write_atomic(path, x.as_bytes())
}
