//! Stanford `.ply` files via `ply-rs-bw`: ascii, binary little- and big-endian.
//!
//! Points come from the `vertex` element: `x`, `y`, `z` are required (any scalar type,
//! converted to `f32`); intensity is the first present of `intensity`, `scalar_intensity`,
//! `reflectance`, `i` (missing: 0). Other properties and elements are ignored.

use std::io::Cursor;
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyDef, PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;

use super::{CloudError, CloudFormat, LoadedCloud, Point, PointCloud, io_error, read_bytes};

/// Property names accepted for intensity, in order of preference.
pub const PLY_INTENSITY_NAMES: [&str; 4] = ["intensity", "scalar_intensity", "reflectance", "i"];

/// The payload encoding of a written PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Text, one vertex per line.
    Ascii,
    /// Binary, little-endian.
    BinaryLittleEndian,
    /// Binary, big-endian.
    BinaryBigEndian,
}

/// Reads a `.ply` file (non-finite points are dropped and counted).
pub fn read_ply(path: &Path) -> Result<LoadedCloud, CloudError> {
    parse_ply(&read_bytes(path)?, path)
}

/// Parses the bytes of a `.ply` file; `path` is only used in error messages.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<LoadedCloud, CloudError> {
    let err = |message: String| CloudError::Ply { path: path.to_path_buf(), message };
    let mut reader = Reader::new(Cursor::new(bytes));
    let parser = Parser::<Vertex>::new();
    let header = parser.read_header(&mut reader).map_err(|e| err(format!("header: {e}")))?;
    let Some(vertex_def) = header.elements.get("vertex") else {
        return Err(CloudError::MissingField { path: path.to_path_buf(), field: "vertex element".into() });
    };
    for name in ["x", "y", "z"] {
        if !vertex_def.properties.contains_key(name) {
            return Err(CloudError::MissingField { path: path.to_path_buf(), field: name.into() });
        }
    }
    for (name, def) in &vertex_def.properties {
        if slot(name).is_some() && matches!(def.data_type, PropertyType::List(..)) {
            return Err(err(format!("vertex property '{name}' is a list, expected a scalar")));
        }
    }
    let intensity = PLY_INTENSITY_NAMES.iter().position(|n| vertex_def.properties.contains_key(*n));

    // Elements are stored in header order: skip the ones before `vertex`.
    let skipper = Parser::<Ignored>::new();
    for (name, def) in &header.elements {
        if name == "vertex" {
            break;
        }
        skipper
            .read_payload_for_element(&mut reader, def, &header)
            .map_err(|e| err(format!("element '{name}': {e}")))?;
    }
    let vertices = parser
        .read_payload_for_element(&mut reader, vertex_def, &header)
        .map_err(|e| err(format!("vertex data: {e}")))?;
    let points = vertices
        .iter()
        .map(|v| {
            let i = intensity.map_or(0.0, |k| v.0[3 + k]);
            Point::new(v.0[0], v.0[1], v.0[2], i)
        })
        .collect();
    Ok(LoadedCloud::from_raw(points, CloudFormat::Ply))
}

/// The PLY encoding of `cloud`: a `vertex` element with float `x y z intensity`.
///
/// Non-finite values are written as Rust prints them (`NaN`, `inf`); in ascii these cannot be
/// read back, since the `ply-rs-bw` grammar only accepts numeric tokens.
pub fn ply_bytes(cloud: &PointCloud, encoding: PlyEncoding) -> Vec<u8> {
    let mut out = Vec::new();
    write_ply_to(&mut out, cloud, encoding).expect("writing a PLY file to memory cannot fail");
    out
}

/// Writes `cloud` as an ascii PLY file.
///
/// Fails with [`CloudError::Invalid`] (writing nothing) when a point is non-finite, because
/// ascii PLY readers, including ours, reject `NaN` / `inf` tokens.
pub fn write_ply_ascii(path: &Path, cloud: &PointCloud) -> Result<(), CloudError> {
    let bad = cloud.iter().filter(|p| !p.is_finite()).count();
    if bad > 0 {
        return Err(CloudError::Invalid {
            path: path.to_path_buf(),
            message: format!("{bad} non-finite points cannot be written to an ascii PLY file"),
        });
    }
    write_ply_file(path, cloud, PlyEncoding::Ascii)
}

/// Writes `cloud` as a binary little-endian PLY file.
pub fn write_ply_binary(path: &Path, cloud: &PointCloud) -> Result<(), CloudError> {
    write_ply_file(path, cloud, PlyEncoding::BinaryLittleEndian)
}

fn write_ply_file(path: &Path, cloud: &PointCloud, encoding: PlyEncoding) -> Result<(), CloudError> {
    let file = std::fs::File::create(path).map_err(|e| io_error(path, e))?;
    let mut out = std::io::BufWriter::new(file);
    write_ply_to(&mut out, cloud, encoding).map_err(|e| io_error(path, e))
}

fn write_ply_to<W: std::io::Write>(out: &mut W, cloud: &PointCloud, encoding: PlyEncoding) -> std::io::Result<()> {
    let mut header = Header::new();
    header.encoding = match encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian => Encoding::BinaryBigEndian,
    };
    header.comments.push("written by findernet".into());
    let mut def = ElementDef::new("vertex".into());
    def.count = cloud.len();
    for name in ["x", "y", "z", "intensity"] {
        let data_type = PropertyType::Scalar(ScalarType::Float);
        def.properties.add(PropertyDef::new(name.into(), data_type));
    }
    header.elements.add(def.clone());
    let writer = Writer::<Vertex>::new();
    writer.write_header(out, &header)?;
    for p in cloud {
        let v = Vertex([p.x, p.y, p.z, p.intensity, 0.0, 0.0, 0.0]);
        match encoding {
            PlyEncoding::Ascii => writer.write_ascii_element(out, &v, &def)?,
            PlyEncoding::BinaryLittleEndian => writer.write_little_endian_element(out, &v, &def)?,
            PlyEncoding::BinaryBigEndian => writer.write_big_endian_element(out, &v, &def)?,
        };
    }
    out.flush()
}

/// Slot of a vertex property in [`Vertex`]: x, y, z, then the intensity aliases.
fn slot(name: &str) -> Option<usize> {
    match name {
        "x" => Some(0),
        "y" => Some(1),
        "z" => Some(2),
        _ => PLY_INTENSITY_NAMES.iter().position(|n| *n == name).map(|k| 3 + k),
    }
}

/// A parsed vertex: x, y, z and one value per intensity alias (written: x, y, z, intensity).
struct Vertex([f32; 7]);

macro_rules! set_scalar {
    ($($fn:ident: $ty:ty),*) => {$(
        fn $fn(&mut self, name: &str, value: $ty) -> PropertyAccessResult {
            self.set(name, value as f32)
        }
    )*};
}

impl Vertex {
    fn set(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        match slot(name) {
            Some(k) => {
                self.0[k] = value;
                PropertyAccessResult::Set
            }
            None => PropertyAccessResult::Ignored,
        }
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex([0.0; 7])
    }

    set_scalar!(set_char: i8, set_uchar: u8, set_short: i16, set_ushort: u16, set_int: i32,
        set_uint: u32, set_double: f64);

    fn set_float(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        self.set(name, value)
    }

    fn get_float(&self, name: &str) -> Option<f32> {
        slot(name).map(|k| self.0[k])
    }
}

/// An element whose properties are all ignored (used to skip non-vertex elements).
struct Ignored;

impl PropertyAccess for Ignored {
    fn new() -> Self {
        Ignored
    }
}

#[cfg(test)]
mod tests;
