//! The data arrays of VTK XML files: inline binary (each array zlib-compressed in one block,
//! base64 with a UInt64 header, as `vtkZLibDataCompressor` reads it) or ASCII text.

use base64::engine::general_purpose::STANDARD;
use base64::Engine as _;
use std::fmt::Write as _;
use std::io::Write as _;

/// How a file's arrays are written (`output.vtk_encoding`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VtkEncoding {
    Binary,
    Ascii,
}

impl VtkEncoding {
    /// The `<VTKFile …>` opening tag of a file of `kind`.
    pub fn file_tag(self, kind: &str) -> String {
        match self {
            VtkEncoding::Binary => format!("<VTKFile type=\"{kind}\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\">\n"),
            VtkEncoding::Ascii => format!("<VTKFile type=\"{kind}\" version=\"0.1\" byte_order=\"LittleEndian\">\n"),
        }
    }

    /// A Float64 array of `components` per tuple, appended to `x`.
    pub fn f64_array(self, x: &mut String, name: Option<&str>, components: usize, values: &[f64]) {
        self.array(x, "Float64", name, components, values.iter().flat_map(|v| v.to_le_bytes()).collect(), &|t| {
            values.iter().fold(String::with_capacity(18 * values.len()), |mut s, v| {
                let _ = write!(s, "{v:.10e}{}", t);
                s
            })
        });
    }

    pub fn i64_array(self, x: &mut String, name: &str, values: &[i64]) {
        self.array(x, "Int64", Some(name), 1, values.iter().flat_map(|v| v.to_le_bytes()).collect(), &|t| {
            values.iter().fold(String::new(), |mut s, v| {
                let _ = write!(s, "{v}{t}");
                s
            })
        });
    }

    pub fn u8_array(self, x: &mut String, name: &str, values: &[u8]) {
        self.array(x, "UInt8", Some(name), 1, values.to_vec(), &|t| {
            values.iter().fold(String::new(), |mut s, v| {
                let _ = write!(s, "{v}{t}");
                s
            })
        });
    }

    /// `text(separator)` gives the ASCII form.
    fn array(self, x: &mut String, ty: &str, name: Option<&str>, components: usize, bytes: Vec<u8>, text: &dyn Fn(&str) -> String) {
        let name = name.map(|n| format!(" Name=\"{n}\"")).unwrap_or_default();
        let comps = if components > 1 { format!(" NumberOfComponents=\"{components}\"") } else { String::new() };
        match self {
            VtkEncoding::Binary => {
                let _ = write!(x, "<DataArray type=\"{ty}\"{name}{comps} format=\"binary\">");
                x.push_str(&compressed_block(&bytes));
                x.push_str("</DataArray>\n");
            }
            VtkEncoding::Ascii => {
                let _ = writeln!(x, "<DataArray type=\"{ty}\"{name}{comps} format=\"ascii\">");
                x.push_str(text(" ").trim_end());
                x.push_str("\n</DataArray>\n");
            }
        }
    }
}

/// One zlib block: base64 of the header [blocks = 1, block size, last block size, compressed
/// size] (UInt64), then base64 of the compressed bytes.
fn compressed_block(bytes: &[u8]) -> String {
    let mut z = flate2::write::ZlibEncoder::new(Vec::with_capacity(bytes.len() / 2), flate2::Compression::fast());
    z.write_all(bytes).expect("writing to memory");
    let packed = z.finish().expect("writing to memory");
    let n = bytes.len() as u64;
    let header: Vec<u8> = [1, n, n, packed.len() as u64].iter().flat_map(|v| v.to_le_bytes()).collect();
    STANDARD.encode(header) + &STANDARD.encode(packed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read as _;

    #[test]
    fn a_binary_array_decodes_back_to_its_values() {
        let values = [1.5, -2.25, 1e-300, 3.0];
        let mut x = String::new();
        VtkEncoding::Binary.f64_array(&mut x, Some("v"), 2, &values);
        assert!(x.starts_with("<DataArray type=\"Float64\" Name=\"v\" NumberOfComponents=\"2\" format=\"binary\">"));
        let body = x.split('>').nth(1).unwrap().split('<').next().unwrap();
        // The header is 32 bytes: 44 base64 characters with padding.
        let header = STANDARD.decode(&body[..44]).unwrap();
        let words: Vec<u64> = header.chunks(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(&words[..3], &[1, 32, 32]);
        let packed = STANDARD.decode(&body[44..]).unwrap();
        assert_eq!(packed.len() as u64, words[3]);
        let mut raw = Vec::new();
        flate2::read::ZlibDecoder::new(&packed[..]).read_to_end(&mut raw).unwrap();
        let back: Vec<f64> = raw.chunks(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(back, values);
    }

    #[test]
    fn an_ascii_array_lists_its_values() {
        let mut x = String::new();
        VtkEncoding::Ascii.i64_array(&mut x, "offsets", &[6, 12]);
        assert_eq!(x, "<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n6 12\n</DataArray>\n");
    }
}
