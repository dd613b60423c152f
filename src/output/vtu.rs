//! VTK XML unstructured grids of quadratic triangles (VTK type 22) and the PVD time index.

use super::vtk_xml::VtkEncoding;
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

pub fn write_vtu(path: &Path, s: &FieldSnapshot, encoding: VtkEncoding) -> std::io::Result<()> {
    let nn = s.nodes.len();
    let ne = s.elements.len();
    let mut x = String::with_capacity(if encoding == VtkEncoding::Ascii { 64 * (nn + ne) } else { 16 * (nn + ne) });
    x.push_str("<?xml version=\"1.0\"?>\n");
    x.push_str(&encoding.file_tag("UnstructuredGrid"));
    x.push_str("<UnstructuredGrid>\n");
    let _ = writeln!(x, "<Piece NumberOfPoints=\"{nn}\" NumberOfCells=\"{ne}\">");
    x.push_str("<Points>\n");
    let points: Vec<f64> = s.nodes.iter().flat_map(|p| [p[0], p[1], 0.0]).collect();
    encoding.f64_array(&mut x, None, 3, &points);
    x.push_str("</Points>\n<Cells>\n");
    let connectivity: Vec<i64> = s.elements.iter().flat_map(|e| e.map(|v| v as i64)).collect();
    encoding.i64_array(&mut x, "connectivity", &connectivity);
    let offsets: Vec<i64> = (1..=ne as i64).map(|k| 6 * k).collect();
    encoding.i64_array(&mut x, "offsets", &offsets);
    encoding.u8_array(&mut x, "types", &vec![22u8; ne]);
    x.push_str("</Cells>\n<PointData Vectors=\"u\" Scalars=\"p\">\n");
    let velocity: Vec<f64> = (0..nn).flat_map(|a| [s.velocity[a], s.velocity[nn + a], 0.0]).collect();
    encoding.f64_array(&mut x, Some("u"), 3, &velocity);
    encoding.f64_array(&mut x, Some("p"), 1, s.pressure);
    x.push_str("</PointData>\n<CellData Scalars=\"eta_indicator\">\n");
    encoding.f64_array(&mut x, Some("eta_indicator"), 1, s.indicator);
    x.push_str("</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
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
