//! Fixed-length number arrays that refuse extra or missing entries (serde's arrays read the
//! first N entries of a longer TOML array and drop the rest).

use serde::de::{Deserializer, Error};
use serde::Deserialize;

fn checked<E: Error, const N: usize>(v: Vec<f64>) -> Result<[f64; N], E> {
    let len = v.len();
    v.try_into().map_err(|_| E::invalid_length(len, &format!("exactly {N} numbers").as_str()))
}

/// `[f64; N]` from an array of exactly N numbers.
pub fn exact<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    checked(Vec::<f64>::deserialize(d)?)
}

/// An optional `[f64; N]`.
pub fn exact_option<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error> {
    Option::<Vec<f64>>::deserialize(d)?.map(checked).transpose()
}

/// An optional pair of points, `[[x, y], [x, y]]`.
pub fn point_pair<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[[f64; 2]; 2]>, D::Error> {
    let Some(v) = Option::<Vec<Vec<f64>>>::deserialize(d)? else { return Ok(None) };
    let len = v.len();
    let points = v.into_iter().map(checked::<D::Error, 2>).collect::<Result<Vec<_>, _>>()?;
    points.try_into().map(Some).map_err(|_| D::Error::invalid_length(len, &"exactly 2 points [x, y]"))
}
