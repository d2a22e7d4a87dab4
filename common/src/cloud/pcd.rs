//! PCL `.pcd` files via the `pcd-rs` dynamic reader: `DATA ascii`, `binary` and
//! `binary_compressed` (LZF, column-major).
//!
//! Fields `x`, `y`, `z` are required; intensity is taken from the first present of
//! `intensity`, `i`, `reflectance`, `scalar_intensity` (missing: 0). Any numeric type is
//! converted to `f32`. The fields used must have `COUNT 1`; other fields are ignored.

use std::io::Cursor;
use std::path::Path;

use pcd_rs::{DataKind, DynRecord, Field, PcdMeta};

use super::{CloudError, CloudFormat, LoadedCloud, Point, read_bytes};

/// Field names accepted for intensity, in order of preference.
pub const PCD_INTENSITY_NAMES: [&str; 4] = ["intensity", "i", "reflectance", "scalar_intensity"];

/// Reads a `.pcd` file (non-finite points are dropped and counted).
pub fn read_pcd(path: &Path) -> Result<LoadedCloud, CloudError> {
    parse_pcd(&read_bytes(path)?, path)
}

/// Parses the bytes of a `.pcd` file; `path` is only used in error messages.
pub fn parse_pcd(bytes: &[u8], path: &Path) -> Result<LoadedCloud, CloudError> {
    let err = |message: String| CloudError::Pcd { path: path.to_path_buf(), message };
    let mut cursor = Cursor::new(bytes);
    let meta = PcdMeta::from_reader(&mut cursor).map_err(|e| err(format!("header: {e}")))?;
    let data = &bytes[cursor.position() as usize..];
    let n = usize::try_from(meta.num_points).map_err(|_| err("POINTS is too large".into()))?;
    check_data_size(&meta, n, data).map_err(err)?;

    // pcd-rs omits padding fields (`_`) from records, so index the non-padding fields.
    let names: Vec<&str> = meta.field_defs.iter().filter(|f| !f.is_padding()).map(|f| f.name.as_str()).collect();
    let index = |name: &str| -> Result<Option<usize>, CloudError> {
        let Some(i) = names.iter().position(|n| *n == name) else {
            return Ok(None);
        };
        let def = meta.field_defs.iter().find(|f| f.name == name);
        match def.map(|d| d.count) {
            Some(1) => Ok(Some(i)),
            Some(c) => Err(err(format!("field '{name}' has COUNT {c}, expected 1"))),
            None => Ok(None),
        }
    };
    let required = |name: &str| {
        index(name)?.ok_or_else(|| CloudError::MissingField { path: path.to_path_buf(), field: name.to_string() })
    };
    let (ix, iy, iz) = (required("x")?, required("y")?, required("z")?);
    let mut ii = None;
    for name in PCD_INTENSITY_NAMES {
        if let Some(i) = index(name)? {
            ii = Some(i);
            break;
        }
    }

    let reader = pcd_rs::Reader::<DynRecord, _>::from_bytes(bytes).map_err(|e| err(e.to_string()))?;
    let mut points = Vec::with_capacity(n.min(data.len()));
    for (k, record) in reader.enumerate() {
        let record = record.map_err(|e| err(format!("point {k} of {n}: {e}")))?;
        let value = |i: usize| record.0.get(i).and_then(scalar_f32);
        let (Some(x), Some(y), Some(z)) = (value(ix), value(iy), value(iz)) else {
            return Err(err(format!("point {k} of {n}: record does not match the header")));
        };
        let intensity = ii.and_then(value).unwrap_or(0.0);
        points.push(Point::new(x, y, z, intensity));
    }
    if points.len() != n {
        return Err(err(format!("header declares {n} points, read {}", points.len())));
    }
    Ok(LoadedCloud::from_raw(points, CloudFormat::Pcd))
}

/// Checks binary data sizes before handing the bytes to `pcd-rs`, which would otherwise
/// allocate what the header claims or index out of bounds on inconsistent compressed blocks.
fn check_data_size(meta: &PcdMeta, n: usize, data: &[u8]) -> Result<(), String> {
    let mut record = 0usize;
    for f in meta.field_defs.iter() {
        let count = usize::try_from(f.count).map_err(|_| "COUNT is too large".to_string())?;
        record =
            count.checked_mul(f.kind.byte_size()).and_then(|b| b.checked_add(record)).ok_or("record size overflows")?;
    }
    let need = n.checked_mul(record).ok_or("POINTS x record size overflows")?;
    match meta.data {
        DataKind::Ascii => Ok(()),
        DataKind::Binary if data.len() < need => Err(format!(
            "header declares {n} points of {record} bytes ({need} bytes) but only {} bytes of \
             binary data follow the header",
            data.len()
        )),
        DataKind::Binary => Ok(()),
        DataKind::BinaryCompressed => {
            let [c0, c1, c2, c3, u0, u1, u2, u3, ..] = *data else {
                return Err("binary_compressed data is missing its 8-byte size header".into());
            };
            let compressed = u32::from_le_bytes([c0, c1, c2, c3]) as usize;
            let uncompressed = u32::from_le_bytes([u0, u1, u2, u3]) as usize;
            if compressed > data.len() - 8 {
                return Err(format!("compressed block is {compressed} bytes but only {} bytes follow", data.len() - 8));
            }
            if uncompressed != need {
                return Err(format!(
                    "uncompressed size {uncompressed} does not match {n} points of {record} \
                     bytes ({need} bytes)"
                ));
            }
            // One LZF back-reference (3 bytes) expands to at most 264 bytes.
            if uncompressed > compressed.saturating_mul(88) {
                return Err(format!("{compressed} compressed bytes cannot hold {uncompressed} bytes of LZF data"));
            }
            Ok(())
        }
    }
}

/// The first value of a field, converted to `f32`.
fn scalar_f32(field: &Field) -> Option<f32> {
    Some(match field {
        Field::I8(v) => f32::from(*v.first()?),
        Field::I16(v) => f32::from(*v.first()?),
        Field::I32(v) => *v.first()? as f32,
        Field::I64(v) => *v.first()? as f32,
        Field::U8(v) => f32::from(*v.first()?),
        Field::U16(v) => f32::from(*v.first()?),
        Field::U32(v) => *v.first()? as f32,
        Field::U64(v) => *v.first()? as f32,
        Field::F32(v) => *v.first()?,
        Field::F64(v) => *v.first()? as f32,
    })
}

#[cfg(test)]
mod tests;
