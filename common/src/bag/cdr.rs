//! The plain CDR encoding of ROS 2 messages (XCDR1, as `rmw` serialises them into bags):
//! a 4-byte encapsulation header (`00 01` little-endian, `00 00` big-endian, two option
//! bytes), then each primitive aligned to its own size (at most 8) from the end of that
//! header; strings as a `u32` length that counts the closing NUL, then the bytes; sequences
//! as a `u32` count, then the elements; fixed arrays without a count.

/// Why CDR bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The bytes ended inside a value.
    #[error("CDR data ends at byte {len} while reading {what} (needs {needed} more bytes)")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes in the message.
        len: usize,
        /// Bytes missing.
        needed: usize,
    },
    /// The encapsulation header names a representation other than plain CDR.
    #[error("unsupported CDR encapsulation {0:#06x} (expected 0x0001 CDR_LE or 0x0000 CDR_BE)")]
    Encapsulation(u16),
    /// A string is not terminated or not UTF-8.
    #[error("bad string in {what}: {why}")]
    BadString {
        /// What was being read.
        what: &'static str,
        /// What was wrong.
        why: &'static str,
    },
    /// A value is out of the range the message allows.
    #[error("{0}")]
    Invalid(String),
}

/// Reads CDR values in order from one message.
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Start after the encapsulation header of `data`.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        let header = data.get(..4).ok_or_else(|| CdrError::Truncated {
            what: "encapsulation header",
            len: data.len(),
            needed: 4 - data.len(),
        })?;
        let little = match u16::from_be_bytes([header[0], header[1]]) {
            0x0001 => true,
            0x0000 => false,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(Self { data: &data[4..], pos: 0, little })
    }

    fn take(&mut self, n: usize, align: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let start = self.pos.next_multiple_of(align);
        let end = start.checked_add(n).filter(|&e| e <= self.data.len()).ok_or_else(|| CdrError::Truncated {
            what,
            len: self.data.len() + 4,
            needed: start.saturating_add(n).saturating_sub(self.data.len()),
        })?;
        self.pos = end;
        Ok(&self.data[start..end])
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        let mut b: [u8; N] = self.take(N, N, what)?.try_into().expect("N bytes");
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    /// One byte.
    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, 1, what)?[0])
    }

    /// A boolean (one byte, non-zero is true).
    pub fn bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        Ok(self.u8(what)? != 0)
    }

    /// A `u32`.
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    /// An `i32`.
    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }

    /// An `f64`.
    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }

    /// A string.
    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let len = self.u32(what)? as usize;
        if len == 0 {
            // Some writers send an empty string as a bare zero length.
            return Ok(String::new());
        }
        let bytes = self.take(len, 1, what)?;
        let (last, text) = bytes.split_last().expect("len > 0");
        if *last != 0 {
            return Err(CdrError::BadString { what, why: "no closing NUL" });
        }
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::BadString { what, why: "not UTF-8" })
    }

    /// A sequence's element count, checked against the bytes left (each element at least
    /// `min_size` bytes), so a damaged count cannot ask for a huge allocation.
    pub fn count(&mut self, what: &'static str, min_size: usize) -> Result<usize, CdrError> {
        let n = self.u32(what)? as usize;
        let left = self.data.len() - self.pos;
        if n.saturating_mul(min_size.max(1)) > left {
            let needed = n.saturating_mul(min_size.max(1)) - left;
            return Err(CdrError::Truncated { what, len: self.data.len() + 4, needed });
        }
        Ok(n)
    }

    /// A `uint8[]` sequence, borrowed.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.count(what, 1)?;
        self.take(n, 1, what)
    }
}

/// Writes CDR values (little-endian, `CDR_LE` header).
#[derive(Default)]
pub struct CdrWriter {
    out: Vec<u8>,
}

impl CdrWriter {
    /// A message with its encapsulation header.
    pub fn new() -> Self {
        Self { out: vec![0x00, 0x01, 0x00, 0x00] }
    }

    fn align(&mut self, n: usize) {
        let body = self.out.len() - 4;
        self.out.resize(4 + body.next_multiple_of(n), 0);
    }

    /// One byte.
    pub fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    /// A `u32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend(v.to_le_bytes());
    }

    /// An `i32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.out.extend(v.to_le_bytes());
    }

    /// An `f64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend(v.to_le_bytes());
    }

    /// A string (with its closing NUL).
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.out.extend(s.as_bytes());
        self.out.push(0);
    }

    /// A `uint8[]` sequence.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.out.extend(b);
    }

    /// The encoded message.
    pub fn finish(self) -> Vec<u8> {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values written come back in order, aligned as CDR wants: a u8 then an f64 puts the
    /// f64 at body offset 8; a big-endian header reads big-endian numbers.
    #[test]
    fn round_trip_and_alignment() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(-2.5);
        w.string("lidar");
        w.bytes(&[1, 2, 3]);
        w.i32(-4);
        let b = w.finish();
        assert_eq!(&b[4 + 8..4 + 16], &(-2.5f64).to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), -2.5);
        assert_eq!(r.string("c").unwrap(), "lidar");
        assert_eq!(r.bytes("d").unwrap(), &[1, 2, 3]);
        assert_eq!(r.i32("e").unwrap(), -4);
        assert!(matches!(r.u8("f"), Err(CdrError::Truncated { what: "f", .. })));
        let be = [0u8, 0, 0, 0, 0, 0, 0, 5];
        assert_eq!(CdrReader::new(&be).unwrap().u32("x").unwrap(), 5);
    }

    /// Damage is named: an unknown encapsulation, a string without NUL, a sequence count
    /// larger than the bytes left.
    #[test]
    fn damage_is_refused_by_name() {
        assert_eq!(CdrReader::new(&[0, 2, 0, 0]).err(), Some(CdrError::Encapsulation(2)));
        let mut w = CdrWriter::new();
        w.u32(3);
        w.u8(b'a');
        w.u8(b'b');
        w.u8(b'c');
        let b = w.finish();
        assert!(matches!(
            CdrReader::new(&b).unwrap().string("frame_id"),
            Err(CdrError::BadString { what: "frame_id", .. })
        ));
        let mut w = CdrWriter::new();
        w.u32(u32::MAX);
        let b = w.finish();
        let e = CdrReader::new(&b).unwrap().bytes("data").unwrap_err();
        assert!(e.to_string().contains("data"), "{e}");
    }
}
