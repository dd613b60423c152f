//! VTK XML unstructured grids of quadratic triangles (VTK type 22) and the PVD time index.

use super::write_atomic;
use std::fmt::Write as _;
use std::path::Path;

/// What one VTU file holds: P2 node coordinates, six nodes per element, fields.
pub struct FieldSnapshot<'a> {
    pub nodes: &'a [[f64; 2]],
    pub elements: &'a [[usize; 6]],
    /// u_x then u_y on the nodes.
    pub velocity: &'a [f64],
    /// Pressure on all nodes (P1 interpolated to the edge midpoints).
    pub pressure: &'a [f64],
    /// Covered fraction of each element by bodies (the η indicator).
    pub indicator: &'a [f64],
}

pub fn write_vtu(path: &Path, s: &FieldSnapshot) -> std::io::Result<()> {
    let nn = s.nodes.len();
    let ne = s.elements.len();
    let mut x = String::with_capacity(64 * (nn + ne));
    x.push_str("<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n<UnstructuredGrid>\n");
    let _ = writeln!(x, "<Piece NumberOfPoints=\"{nn}\" NumberOfCells=\"{ne}\">");
    x.push_str("<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for p in s.nodes {
        let _ = writeln!(x, "{:.10e} {:.10e} 0", p[0], p[1]);
    }
    x.push_str("</DataArray>\n</Points>\n<Cells>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for e in s.elements {
        let _ = writeln!(x, "{} {} {} {} {} {}", e[0], e[1], e[2], e[3], e[4], e[5]);
    }
    x.push_str("</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for k in 0..ne {
        let _ = write!(x, "{} ", 6 * (k + 1));
    }
    x.push_str("\n</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n");
    for _ in 0..ne {
        x.push_str("22 ");
    }
    x.push_str("\n</DataArray>\n</Cells>\n<PointData Vectors=\"u\" Scalars=\"p\">\n<DataArray type=\"Float64\" Name=\"u\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for a in 0..nn {
        let _ = writeln!(x, "{:.10e} {:.10e} 0", s.velocity[a], s.velocity[nn + a]);
    }
    x.push_str("</DataArray>\n<DataArray type=\"Float64\" Name=\"p\" format=\"ascii\">\n");
    for v in s.pressure {
        let _ = writeln!(x, "{v:.10e}");
    }
    x.push_str("</DataArray>\n</PointData>\n<CellData Scalars=\"eta_indicator\">\n<DataArray type=\"Float64\" Name=\"eta_indicator\" format=\"ascii\">\n");
    for v in s.indicator {
        let _ = writeln!(x, "{v:.6e}");
    }
    x.push_str("</DataArray>\n</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
    write_atomic(path, x.as_bytes())
}

/// The PVD index: one entry (time, part, file name relative to the index) per output file;
/// part 0 is the fluid, part 1 the particles.
pub fn write_pvd(path: &Path, entries: &[(f64, u32, String)]) -> std::io::Result<()> {
    let mut x = String::from("<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n<Collection>\n");
    for (t, part, file) in entries {
        let _ = writeln!(x, "<DataSet timestep=\"{t:.10e}\" group=\"\" part=\"{part}\" file=\"{file}\"/>");
    }
    x.push_str("</Collection>\n</VTKFile>\n");
    write_atomic(path, x.as_bytes())
}
