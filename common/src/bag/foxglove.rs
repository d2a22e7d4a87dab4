//! Results as an MCAP file that Foxglove shows without any code of ours: messages in JSON
//! with Foxglove's well-known schema names (`foxglove.PoseInFrame`, `foxglove.PosesInFrame`,
//! `foxglove.SceneUpdate` for lines, `foxglove.RawImage`), each channel carrying its JSON
//! Schema.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use nalgebra::{Isometry3, Point3};
use serde_json::{Value, json};

use super::BagError;

const TIME: &str =
    r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}}"#;
const VECTOR: &str =
    r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUATERNION: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;
const COLOR: &str = r#"{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}"#;

/// The JSON Schema of a Foxglove message type this module writes.
fn schema(name: &str) -> Value {
    let p = |s: &str| -> Value { serde_json::from_str(s).expect("a schema literal") };
    let pose = json!({"type": "object", "properties": {"position": p(VECTOR), "orientation": p(QUATERNION)}});
    let props = match name {
        "foxglove.PoseInFrame" => json!({"timestamp": p(TIME), "frame_id": {"type": "string"}, "pose": pose}),
        "foxglove.PosesInFrame" => {
            json!({"timestamp": p(TIME), "frame_id": {"type": "string"}, "poses": {"type": "array", "items": pose}})
        }
        "foxglove.RawImage" => json!({
            "timestamp": p(TIME), "frame_id": {"type": "string"}, "width": {"type": "integer"},
            "height": {"type": "integer"}, "encoding": {"type": "string"}, "step": {"type": "integer"},
            "data": {"type": "string", "contentEncoding": "base64"}
        }),
        "foxglove.SceneUpdate" => {
            let line = json!({"type": "object", "properties": {
                "type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"},
                "pose": pose, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
                "points": {"type": "array", "items": p(VECTOR)}, "color": p(COLOR),
                "colors": {"type": "array", "items": p(COLOR)}, "indices": {"type": "array", "items": {"type": "integer"}}
            }});
            let any = json!({"type": "array", "items": {"type": "object"}});
            let entity = json!({"type": "object", "properties": {
                "timestamp": p(TIME), "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": p(TIME),
                "frame_locked": {"type": "boolean"}, "metadata": any, "arrows": any, "cubes": any, "spheres": any,
                "cylinders": any, "lines": {"type": "array", "items": line}, "triangles": any, "texts": any, "models": any
            }});
            json!({"deletions": {"type": "array", "items": {"type": "object"}}, "entities": {"type": "array", "items": entity}})
        }
        other => unreachable!("no schema for {other}"),
    };
    json!({"title": name, "type": "object", "properties": props})
}

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn pose_json(p: &Isometry3<f64>) -> Value {
    let (t, q) = (p.translation.vector, p.rotation.quaternion());
    json!({"position": {"x": t.x, "y": t.y, "z": t.z}, "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w}})
}

/// Writes Foxglove messages to an MCAP file, one channel per topic.
pub struct FoxgloveWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

impl<W: Write + Seek> FoxgloveWriter<W> {
    /// Start the file.
    pub fn new(w: W) -> Result<Self, BagError> {
        let writer = mcap::WriteOptions::new()
            .library(concat!("findernet ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(BagError::write)?;
        Ok(Self { writer, schemas: HashMap::new(), channels: BTreeMap::new(), sequence: 0 })
    }

    fn write(&mut self, topic: &str, kind: &'static str, log_ns: u64, message: &Value) -> Result<(), BagError> {
        let schema = match self.schemas.get(kind) {
            Some(&id) => id,
            None => {
                let text = schema(kind).to_string();
                let id = self.writer.add_schema(kind, "jsonschema", text.as_bytes()).map_err(BagError::write)?;
                *self.schemas.entry(kind).or_insert(id)
            }
        };
        let channel = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let id = self.writer.add_channel(schema, topic, "json", &BTreeMap::new()).map_err(BagError::write)?;
                *self.channels.entry(topic.to_string()).or_insert(id)
            }
        };
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.writer.write_to_known_channel(&header, message.to_string().as_bytes()).map_err(BagError::write)
    }

    /// A pose at `log_ns` in `frame` (`foxglove.PoseInFrame`).
    pub fn pose(&mut self, topic: &str, log_ns: u64, frame: &str, pose: &Isometry3<f64>) -> Result<(), BagError> {
        let m = json!({"timestamp": time(log_ns), "frame_id": frame, "pose": pose_json(pose)});
        self.write(topic, "foxglove.PoseInFrame", log_ns, &m)
    }

    /// A path of poses in `frame` (`foxglove.PosesInFrame`).
    pub fn path(&mut self, topic: &str, log_ns: u64, frame: &str, poses: &[Isometry3<f64>]) -> Result<(), BagError> {
        let poses: Vec<Value> = poses.iter().map(pose_json).collect();
        let m = json!({"timestamp": time(log_ns), "frame_id": frame, "poses": poses});
        self.write(topic, "foxglove.PosesInFrame", log_ns, &m)
    }

    /// Line segments in `frame` as one scene entity (`foxglove.SceneUpdate`, a line list)
    /// of colour `rgba`.
    pub fn segments(
        &mut self,
        topic: &str,
        log_ns: u64,
        frame: &str,
        segments: &[(Point3<f64>, Point3<f64>)],
        rgba: [f64; 4],
    ) -> Result<(), BagError> {
        let points: Vec<Value> =
            segments.iter().flat_map(|(a, b)| [a, b]).map(|p| json!({"x": p.x, "y": p.y, "z": p.z})).collect();
        let color = json!({"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]});
        let line = json!({
            "type": 2, "pose": pose_json(&Isometry3::identity()), "thickness": 3.0, "scale_invariant": true,
            "points": points, "color": color, "colors": [], "indices": []
        });
        let empty: [Value; 0] = [];
        let entity = json!({
            "timestamp": time(log_ns), "frame_id": frame, "id": topic, "lifetime": time(0), "frame_locked": false,
            "metadata": empty, "arrows": empty, "cubes": empty, "spheres": empty, "cylinders": empty,
            "lines": [line], "triangles": empty, "texts": empty, "models": empty
        });
        self.write(topic, "foxglove.SceneUpdate", log_ns, &json!({"deletions": empty, "entities": [entity]}))
    }

    /// A grey image (`foxglove.RawImage`, mono8), row-major.
    pub fn mono8(&mut self, topic: &str, log_ns: u64, frame: &str, width: u32, pixels: &[u8]) -> Result<(), BagError> {
        let height = pixels.len() as u32 / width.max(1);
        let m = json!({
            "timestamp": time(log_ns), "frame_id": frame, "width": width, "height": height,
            "encoding": "mono8", "step": width, "data": base64(pixels)
        });
        self.write(topic, "foxglove.RawImage", log_ns, &m)
    }

    /// Write the summary and hand the output back.
    pub fn finish(mut self) -> Result<W, BagError> {
        self.writer.finish().map_err(BagError::write)?;
        Ok(self.writer.into_inner())
    }
}

/// Standard base64 with padding (RFC 4648), as JSON Schema's `contentEncoding: base64`.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            out.push(if k <= c.len() { ABC[(n >> (18 - 6 * k)) as usize & 63] as char } else { '=' });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::BagReader;

    /// base64 of the RFC 4648 test vectors.
    #[test]
    fn base64_matches_the_rfc() {
        for (raw, enc) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foobar", "Zm9vYmFy")] {
            assert_eq!(base64(raw.as_bytes()), enc);
        }
    }

    /// Every message written reads back as JSON on its topic, with its Foxglove schema
    /// name, JSON encoding and the values given.
    #[test]
    fn messages_read_back_with_their_schemas() {
        let mut w = FoxgloveWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
        let p = Isometry3::translation(1.0, 2.0, 3.0);
        w.pose("/a/pose", 5, "map", &p).unwrap();
        w.path("/a/path", 6, "map", &[p, p]).unwrap();
        w.segments("/loops", 7, "map", &[(Point3::origin(), Point3::new(1.0, 1.0, 0.0))], [1.0, 0.0, 0.0, 1.0])
            .unwrap();
        w.mono8("/dem", 8, "lidar", 2, &[0, 255, 7, 9]).unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let got: Vec<(String, String, Value)> = BagReader::new(std::io::Cursor::new(bytes), "test")
            .map(|m| m.unwrap())
            .map(|m| (m.channel.topic.clone(), m.channel.schema.clone(), serde_json::from_slice(&m.data).unwrap()))
            .collect();
        assert_eq!(got.len(), 4);
        assert_eq!(got[0].1, "foxglove.PoseInFrame");
        assert_eq!(got[0].2["pose"]["position"]["z"], 3.0);
        assert_eq!(got[1].2["poses"].as_array().unwrap().len(), 2);
        assert_eq!(got[2].2["entities"][0]["lines"][0]["points"][1]["y"], 1.0);
        assert_eq!((got[3].1.as_str(), &got[3].2["data"]), ("foxglove.RawImage", &json!("AP8HCQ==")));
    }
}
