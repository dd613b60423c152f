//! A small little-endian binary codec: floats travel as their bit patterns, so a restored state
//! is bit-for-bit the saved one. A checksum over the payload catches truncated or corrupt files.

/// FNV-1a, 64 bit: identity hashes of scenes and meshes, and the payload checksum.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[derive(Default)]
pub struct Encoder(pub Vec<u8>);

impl Encoder {
    pub fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    pub fn f64s(&mut self, v: &[f64]) {
        self.usize(v.len());
        v.iter().for_each(|&x| self.f64(x));
    }
    pub fn str(&mut self, s: &str) {
        self.usize(s.len());
        self.0.extend_from_slice(s.as_bytes());
    }
    pub fn opt_str(&mut self, s: Option<&str>) {
        self.u64(s.is_some() as u64);
        if let Some(s) = s {
            self.str(s);
        }
    }
}

pub struct Decoder<'a> {
    bytes: &'a [u8],
    at: usize,
}

/// The payload ended early or held an impossible length.
#[derive(Debug)]
pub struct Truncated;

impl<'a> Decoder<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Decoder { bytes, at: 0 }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], Truncated> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or(Truncated)?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    pub fn u64(&mut self) -> Result<u64, Truncated> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub fn usize(&mut self) -> Result<usize, Truncated> {
        usize::try_from(self.u64()?).map_err(|_| Truncated)
    }
    /// A length that must fit in what is left, `item` bytes per element.
    fn len(&mut self, item: usize) -> Result<usize, Truncated> {
        let n = self.usize()?;
        if n.saturating_mul(item) > self.bytes.len() - self.at {
            return Err(Truncated);
        }
        Ok(n)
    }
    pub fn f64(&mut self) -> Result<f64, Truncated> {
        Ok(f64::from_bits(self.u64()?))
    }
    pub fn f64s(&mut self) -> Result<Vec<f64>, Truncated> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    pub fn str(&mut self) -> Result<String, Truncated> {
        let n = self.len(1)?;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| Truncated)
    }
    pub fn opt_str(&mut self) -> Result<Option<String>, Truncated> {
        Ok(if self.u64()? != 0 { Some(self.str()?) } else { None })
    }
    pub fn finished(&self) -> bool {
        self.at == self.bytes.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_round_trip_bit_for_bit_and_truncation_is_caught() {
        let mut e = Encoder::default();
        let xs = [0.1, -0.0, f64::MIN_POSITIVE / 3.0, 1e300, std::f64::consts::PI];
        e.f64s(&xs);
        e.str("pipe-100");
        e.opt_str(None);
        let mut d = Decoder::new(&e.0);
        let back = d.f64s().unwrap();
        assert_eq!(back.len(), xs.len());
        assert!(back.iter().zip(&xs).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(d.str().unwrap(), "pipe-100");
        assert_eq!(d.opt_str().unwrap(), None);
        assert!(d.finished());
        let cut = &e.0[..e.0.len() - 3];
        let mut d = Decoder::new(cut);
        d.f64s().unwrap();
        d.str().unwrap();
        assert!(d.opt_str().is_err());
        let mut d = Decoder::new(&e.0[..20]);
        assert!(d.f64s().is_err(), "a length beyond the data is refused");
    }
}
