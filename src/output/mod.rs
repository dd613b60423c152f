//! Output files: VTU fields (zlib-compressed binary, or ASCII) with a PVD index for ParaView,
//! and CSV tables; all written
//! atomically (temp file + rename) so a killed run never leaves a half-written file.

mod atomic;
mod canvas;
mod frame;
mod particles;
mod plot;
mod vtk_xml;
mod vtu;

pub use atomic::{is_temporary_name, write_atomic};
pub use frame::{write_frame, FrameScene};
pub use particles::write_vtp;
pub use plot::{write_loglog_plot, PlotPoint};
pub use vtk_xml::VtkEncoding;
pub use vtu::{write_pvd, write_vtu, FieldSnapshot};

/// A CSV table kept in memory and rewritten whole (atomically) at each flush.
pub struct CsvTable {
    path: std::path::PathBuf,
    text: String,
}

impl CsvTable {
    pub fn new(path: std::path::PathBuf, header: &[&str]) -> Self {
        CsvTable { path, text: header.join(",") + "\n" }
    }

    pub fn row_text(&mut self, fields: &[String]) {
        self.text.push_str(&fields.join(","));
        self.text.push('\n');
    }

    pub fn text(&self) -> &str {
        &self.text
    }

    /// Replaces the table's content (header included), e.g. with a checkpoint's.
    pub fn set_text(&mut self, text: String) {
        self.text = text;
    }

    pub fn flush(&self) -> std::io::Result<()> {
        write_atomic(&self.path, self.text.as_bytes())
    }
}
