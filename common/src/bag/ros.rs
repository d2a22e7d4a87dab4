//! The ROS 2 messages a bag of LiDAR flights holds, in CDR: `sensor_msgs/msg/PointCloud2`
//! (any field layout), `nav_msgs/msg/Odometry` and `geometry_msgs/msg/PoseStamped`, with the
//! `ros2msg` schema texts a writer stores beside them.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::cdr::{CdrError, CdrReader, CdrWriter};
use crate::cloud::Point;

/// Schema name of a point cloud.
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
/// Schema name of an odometry message.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Schema name of a stamped pose.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";

const SEPARATOR: &str = "================================================================================\n";
const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const POSE: &str = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n";
const POINT: &str = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

/// The `ros2msg` schema text of a message type with the definitions it depends on, as
/// `ros2 bag record` stores it; `None` for a type this module does not write.
pub fn schema_text(name: &str) -> Option<String> {
    let (top, deps): (&str, Vec<&str>) = match name {
        POINT_CLOUD2 => (
            "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
            vec![
                HEADER,
                TIME,
                "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
            ],
        ),
        ODOMETRY => (
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            vec![
                HEADER,
                TIME,
                "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n",
                POSE,
                POINT,
                QUATERNION,
                "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n",
                "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n",
                "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
            ],
        ),
        POSE_STAMPED => ("std_msgs/Header header\nPose pose\n", vec![HEADER, TIME, POSE, POINT, QUATERNION]),
        _ => return None,
    };
    Some(deps.iter().fold(top.to_string(), |mut s, d| {
        s.push_str(SEPARATOR);
        s.push_str(d);
        s
    }))
}

/// `std_msgs/Header`: the stamp in nanoseconds and the frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Header {
    /// Time stamp (nanoseconds since the epoch of the recording's clock).
    pub stamp_ns: i64,
    /// Coordinate frame.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        let frame_id = r.string("header.frame_id")?;
        Ok(Self { stamp_ns: sec as i64 * 1_000_000_000 + nanosec as i64, frame_id })
    }

    fn write(&self, w: &mut CdrWriter) {
        let sec = self.stamp_ns.div_euclid(1_000_000_000);
        w.i32(sec.clamp(i32::MIN as i64, i32::MAX as i64) as i32);
        w.u32(self.stamp_ns.rem_euclid(1_000_000_000) as u32);
        w.string(&self.frame_id);
    }
}

/// Only the header of a message that starts with one (every stamped message).
pub fn read_header(data: &[u8]) -> Result<Header, CdrError> {
    Header::read(&mut CdrReader::new(data)?)
}

/// `sensor_msgs/PointField` data types.
const FLOAT32: u8 = 7;
const FLOAT64: u8 = 8;

fn datatype_size(t: u8) -> Option<usize> {
    match t {
        1 | 2 => Some(1),
        3 | 4 => Some(2),
        5 | 6 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

/// One field of a point record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `intensity`, ...).
    pub name: String,
    /// Byte offset in the record.
    pub offset: u32,
    /// `sensor_msgs/PointField` data type (1-8).
    pub datatype: u8,
    /// Elements (the first is read).
    pub count: u32,
}

/// A decoded `sensor_msgs/msg/PointCloud2`: its header, layout, and the points.
#[derive(Clone, Debug)]
pub struct PointCloud2 {
    /// Stamp and frame.
    pub header: Header,
    /// Rows (1 for an unorganised cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The record layout.
    pub fields: Vec<PointField>,
    /// Points with every coordinate finite, in record order; intensity from an
    /// `intensity` or `reflectivity` field (0 without one).
    pub points: Vec<Point>,
    /// Records dropped for a non-finite coordinate or intensity.
    pub dropped_non_finite: usize,
}

/// A field's value reader at its offset: its size checked against the record.
#[derive(Clone, Copy)]
struct FieldAt {
    offset: usize,
    datatype: u8,
}

impl FieldAt {
    fn of(fields: &[PointField], names: &[&str], point_step: usize) -> Result<Option<Self>, CdrError> {
        let Some(f) = fields.iter().find(|f| names.contains(&f.name.as_str())) else { return Ok(None) };
        let size = datatype_size(f.datatype)
            .ok_or_else(|| CdrError::Invalid(format!("field '{}' has unknown datatype {}", f.name, f.datatype)))?;
        if f.count == 0 || f.offset as usize + size > point_step {
            return Err(CdrError::Invalid(format!(
                "field '{}' (offset {}, {} bytes, count {}) does not fit a point_step of {point_step}",
                f.name, f.offset, size, f.count
            )));
        }
        Ok(Some(Self { offset: f.offset as usize, datatype: f.datatype }))
    }

    fn read(&self, record: &[u8]) -> f64 {
        let b = &record[self.offset..];
        match self.datatype {
            1 => b[0] as i8 as f64,
            2 => b[0] as f64,
            3 => i16::from_le_bytes([b[0], b[1]]) as f64,
            4 => u16::from_le_bytes([b[0], b[1]]) as f64,
            5 => i32::from_le_bytes(b[..4].try_into().expect("4 bytes")) as f64,
            6 => u32::from_le_bytes(b[..4].try_into().expect("4 bytes")) as f64,
            FLOAT32 => f32::from_le_bytes(b[..4].try_into().expect("4 bytes")) as f64,
            _ => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
        }
    }
}

impl PointCloud2 {
    /// Decode a CDR `PointCloud2`. Refused with a reason: big-endian point data, a missing
    /// x, y or z, a field outside its record, and a `row_step` or `point_step` that
    /// disagrees with the data's length.
    pub fn decode(data: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(data)?;
        let header = Header::read(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let nfields = r.count("fields", 13)?;
        let fields = (0..nfields)
            .map(|_| {
                Ok(PointField {
                    name: r.string("fields.name")?,
                    offset: r.u32("fields.offset")?,
                    datatype: r.u8("fields.datatype")?,
                    count: r.u32("fields.count")?,
                })
            })
            .collect::<Result<Vec<_>, CdrError>>()?;
        let big_endian = r.bool("is_bigendian")?;
        let point_step = r.u32("point_step")? as usize;
        let row_step = r.u32("row_step")? as usize;
        let bytes = r.bytes("data")?;
        if big_endian {
            return Err(CdrError::Invalid("big-endian point data (is_bigendian) is not supported".into()));
        }
        let (w, h) = (width as usize, height as usize);
        if point_step == 0 || row_step < w.saturating_mul(point_step) || bytes.len() != row_step.saturating_mul(h) {
            return Err(CdrError::Invalid(format!(
                "layout disagrees with the data: {h} rows x {w} points, point_step {point_step}, row_step {row_step}, {} data bytes",
                bytes.len()
            )));
        }
        let field = |names: &[&str]| FieldAt::of(&fields, names, point_step);
        let need = |name: &'static str| {
            field(&[name])?
                .ok_or_else(|| CdrError::Invalid(format!("no '{name}' field (the cloud has {:?})", names(&fields))))
        };
        let (fx, fy, fz) = (need("x")?, need("y")?, need("z")?);
        let fi = field(&["intensity", "reflectivity", "i"])?;
        let mut points = Vec::with_capacity(w * h);
        let mut dropped = 0;
        for row in bytes.chunks_exact(row_step.max(1)).take(h) {
            for rec in row[..w * point_step].chunks_exact(point_step) {
                let p = Point {
                    x: fx.read(rec) as f32,
                    y: fy.read(rec) as f32,
                    z: fz.read(rec) as f32,
                    intensity: fi.map_or(0.0, |f| f.read(rec) as f32),
                };
                if p.is_finite() {
                    points.push(p);
                } else {
                    dropped += 1;
                }
            }
        }
        Ok(Self { header, height, width, fields, points, dropped_non_finite: dropped })
    }

    /// Encode points as an unorganised, dense cloud of float32 x, y, z, intensity.
    pub fn encode(header: &Header, points: &[Point]) -> Vec<u8> {
        let mut w = CdrWriter::new();
        header.write(&mut w);
        w.u32(1);
        w.u32(points.len() as u32);
        w.u32(4);
        for (k, name) in ["x", "y", "z", "intensity"].into_iter().enumerate() {
            w.string(name);
            w.u32(4 * k as u32);
            w.u8(FLOAT32);
            w.u32(1);
        }
        w.u8(0);
        w.u32(16);
        w.u32(16 * points.len() as u32);
        let data: Vec<u8> =
            points.iter().flat_map(|p| [p.x, p.y, p.z, p.intensity]).flat_map(f32::to_le_bytes).collect();
        w.bytes(&data);
        w.u8(1);
        w.finish()
    }
}

fn names(fields: &[PointField]) -> Vec<&str> {
    fields.iter().map(|f| f.name.as_str()).collect()
}

fn read_pose(r: &mut CdrReader) -> Result<Isometry3<f64>, CdrError> {
    let mut v = [0.0; 7];
    for (k, x) in v.iter_mut().enumerate() {
        *x = r.f64(if k < 3 { "pose.position" } else { "pose.orientation" })?;
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    if !v.iter().all(|x| x.is_finite()) || q.norm() < 1e-6 {
        return Err(CdrError::Invalid(format!("pose is not finite or its quaternion is zero: {v:?}")));
    }
    Ok(Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), UnitQuaternion::from_quaternion(q)))
}

fn write_pose(w: &mut CdrWriter, pose: &Isometry3<f64>) {
    let (t, q) = (pose.translation.vector, pose.rotation.quaternion());
    for x in [t.x, t.y, t.z, q.i, q.j, q.k, q.w] {
        w.f64(x);
    }
}

/// A stamped pose, from a `nav_msgs/msg/Odometry` or a `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, PartialEq)]
pub struct StampedPose {
    /// Stamp and frame.
    pub header: Header,
    /// The pose of the child frame (the robot) in the header's frame.
    pub pose: Isometry3<f64>,
}

impl StampedPose {
    /// Decode a message of type `schema` ([`ODOMETRY`] or [`POSE_STAMPED`]).
    pub fn decode(schema: &str, data: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(data)?;
        let header = Header::read(&mut r)?;
        match schema {
            ODOMETRY => {
                r.string("child_frame_id")?;
            }
            POSE_STAMPED => {}
            other => return Err(CdrError::Invalid(format!("{other} is not a pose message"))),
        }
        Ok(Self { header, pose: read_pose(&mut r)? })
    }

    /// Encode as a `geometry_msgs/msg/PoseStamped`.
    pub fn encode_pose_stamped(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        write_pose(&mut w, &self.pose);
        w.finish()
    }

    /// Encode as a `nav_msgs/msg/Odometry` of `child` with the pose's covariance diagonal
    /// (x, y, z, roll, pitch, yaw variances) and no twist.
    pub fn encode_odometry(&self, child: &str, variances: [f64; 6]) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.string(child);
        write_pose(&mut w, &self.pose);
        for k in 0..36 {
            w.f64(if k % 7 == 0 { variances[k / 7] } else { 0.0 });
        }
        for _ in 0..(6 + 36) {
            w.f64(0.0);
        }
        w.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header { stamp_ns: 1_700_000_000_123_456_789, frame_id: "os_lidar".into() }
    }

    /// Points encoded as float32 come back exactly, with the header; a NaN point is dropped
    /// and counted.
    #[test]
    fn point_cloud_round_trip() {
        let pts = vec![
            Point { x: 1.5, y: -2.0, z: 0.25, intensity: 0.5 },
            Point { x: f32::NAN, y: 0.0, z: 0.0, intensity: 0.0 },
            Point { x: 30.0, y: 4.0, z: -1.75, intensity: 99.0 },
        ];
        let c = PointCloud2::decode(&PointCloud2::encode(&header(), &pts)).unwrap();
        assert_eq!(c.header, header());
        assert_eq!(c.points, vec![pts[0], pts[2]]);
        assert_eq!(c.dropped_non_finite, 1);
    }

    /// An organised cloud of float64 coordinates and a u16 reflectivity, with padding at the
    /// end of each row, decodes to the right points.
    fn organised(row_pad: usize, big: bool, data_extra: usize) -> Vec<u8> {
        let mut w = CdrWriter::new();
        header().write(&mut w);
        w.u32(2);
        w.u32(3);
        w.u32(4);
        for (name, off, t) in [("x", 0, FLOAT64), ("y", 8, FLOAT64), ("z", 16, FLOAT64), ("reflectivity", 24, 4)] {
            w.string(name);
            w.u32(off);
            w.u8(t);
            w.u32(1);
        }
        w.u8(big as u8);
        let (step, row) = (32usize, 3 * 32 + row_pad);
        w.u32(step as u32);
        w.u32(row as u32);
        let mut data = vec![0u8; 2 * row + data_extra];
        for r in 0..2 {
            for c in 0..3 {
                let rec = &mut data[r * row + c * step..];
                let v = (r * 3 + c) as f64;
                rec[..8].copy_from_slice(&v.to_le_bytes());
                rec[8..16].copy_from_slice(&(-v).to_le_bytes());
                rec[16..24].copy_from_slice(&(v * 0.5).to_le_bytes());
                rec[24..26].copy_from_slice(&((r * 3 + c) as u16 * 100).to_le_bytes());
            }
        }
        w.bytes(&data);
        w.u8(0);
        w.finish()
    }

    #[test]
    fn organised_float64_cloud_with_reflectivity() {
        let c = PointCloud2::decode(&organised(8, false, 0)).unwrap();
        assert_eq!((c.height, c.width, c.points.len()), (2, 3, 6));
        assert_eq!(c.points[4], Point { x: 4.0, y: -4.0, z: 2.0, intensity: 400.0 });
    }

    /// Big-endian clouds and layouts that disagree with the data are refused by name.
    #[test]
    fn bad_layouts_are_refused_with_a_reason() {
        let e = PointCloud2::decode(&organised(0, true, 0)).unwrap_err().to_string();
        assert!(e.contains("big-endian"), "{e}");
        let e = PointCloud2::decode(&organised(0, false, 5)).unwrap_err().to_string();
        assert!(e.contains("row_step") && e.contains("197 data bytes"), "{e}");
    }

    /// A pose written as PoseStamped and as Odometry reads back to the same isometry.
    #[test]
    fn poses_round_trip() {
        let pose = Isometry3::new(nalgebra::Vector3::new(1.0, -2.0, 30.5), nalgebra::Vector3::new(0.1, -0.2, 2.0));
        let s = StampedPose { header: header(), pose };
        for (schema, bytes) in
            [(POSE_STAMPED, s.encode_pose_stamped()), (ODOMETRY, s.encode_odometry("base", [0.01; 6]))]
        {
            let back = StampedPose::decode(schema, &bytes).unwrap();
            assert_eq!(back.header, header());
            assert!((back.pose.translation.vector - pose.translation.vector).norm() < 1e-12);
            assert!(back.pose.rotation.angle_to(&pose.rotation) < 1e-12);
        }
        assert!(schema_text(POINT_CLOUD2).unwrap().contains("MSG: sensor_msgs/PointField"));
    }
}
