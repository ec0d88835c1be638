//! Plain CDR (XCDR version 1), the serialization every ROS 2 middleware puts on the wire and in
//! rosbag2 files: a 4-byte encapsulation header, then the fields in declaration order, each
//! primitive aligned to its own size (8 for `float64`, unlike XCDR2's 4) counted from the end of
//! the header. Strings are a `u32` length that includes the terminating NUL, then the bytes and
//! the NUL; sequences are a `u32` count then the elements; fixed arrays have no count.
//!
//! We always write little-endian (`00 01 00 00`); we read both byte orders, because the header
//! says which one the sender used. The header's two option bytes are ignored: writers may put
//! the count of padding bytes at the end there, and up to 3 trailing bytes are accepted anyway.

use std::fmt;

/// Encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a message could not be decoded or encoded: the message type, the field (a dotted path
/// such as `pose.covariance`) and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CdrError {
    pub type_name: &'static str,
    pub field: String,
    pub problem: String,
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.type_name, self.problem)
        } else {
            write!(
                f,
                "{}: field `{}`: {}",
                self.type_name, self.field, self.problem
            )
        }
    }
}

impl std::error::Error for CdrError {}

/// Builds one message's bytes. Alignment is relative to the end of the header.
pub struct Writer {
    type_name: &'static str,
    buf: Vec<u8>,
}

impl Writer {
    pub fn new(type_name: &'static str) -> Self {
        Self {
            type_name,
            buf: CDR_LE.to_vec(),
        }
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }

    /// A sequence or string length, refused past `u32::MAX`.
    fn len(&mut self, n: usize, field: &str) -> Result<(), CdrError> {
        let n = u32::try_from(n).map_err(|_| CdrError {
            type_name: self.type_name,
            field: field.to_owned(),
            problem: format!("{n} elements do not fit CDR's 32-bit length"),
        })?;
        self.u32(n);
        Ok(())
    }

    /// A string; one with a NUL inside is refused, since a reader would stop at it.
    pub fn string(&mut self, s: &str, field: &str) -> Result<(), CdrError> {
        if s.contains('\0') {
            return Err(CdrError {
                type_name: self.type_name,
                field: field.to_owned(),
                problem: "the string contains a NUL character".into(),
            });
        }
        self.len(s.len() + 1, field)?;
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }

    /// `uint8[]`.
    pub fn bytes(&mut self, b: &[u8], field: &str) -> Result<(), CdrError> {
        self.len(b.len(), field)?;
        self.buf.extend(b);
        Ok(())
    }

    /// `float32[]`.
    pub fn f32_seq(&mut self, v: &[f32], field: &str) -> Result<(), CdrError> {
        self.len(v.len(), field)?;
        for &x in v {
            self.f32(x);
        }
        Ok(())
    }

    /// The count of a sequence of structures, whose elements the caller then writes.
    pub fn seq_len(&mut self, n: usize, field: &str) -> Result<(), CdrError> {
        self.len(n, field)
    }
}

/// Reads one message. Every read names its field, so a short or malformed message says which
/// field it broke in.
pub struct Reader<'a> {
    type_name: &'static str,
    data: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// Checks the encapsulation header: plain CDR in either byte order, nothing else (XCDR2 and
    /// parameter-list encodings are refused by name).
    pub fn new(type_name: &'static str, data: &'a [u8]) -> Result<Self, CdrError> {
        let err = |problem: String| CdrError {
            type_name,
            field: String::new(),
            problem,
        };
        if data.len() < 4 {
            return Err(err(format!(
                "{} bytes is shorter than the 4-byte CDR encapsulation header",
                data.len()
            )));
        }
        let little = match [data[0], data[1]] {
            [0x00, 0x01] => true,
            [0x00, 0x00] => false,
            [0x00, 0x02] | [0x00, 0x03] => {
                return Err(err(
                    "parameter-list CDR (PL_CDR) is not supported, only plain CDR".into(),
                ))
            }
            [0x00, 0x06..=0x0b] => {
                return Err(err(
                    "XCDR2 encapsulation is not supported, only plain CDR (XCDR1)".into(),
                ))
            }
            [a, b] => {
                return Err(err(format!(
                    "unknown CDR encapsulation {a:02x} {b:02x} (expected 00 01, little-endian plain CDR)"
                )))
            }
        };
        Ok(Self {
            type_name,
            data,
            pos: 4,
            little,
        })
    }

    fn error(&self, field: &str, problem: String) -> CdrError {
        CdrError {
            type_name: self.type_name,
            field: field.to_owned(),
            problem,
        }
    }

    fn align(&mut self, n: usize) {
        let off = (self.pos - 4) % n;
        if off != 0 {
            // Past the end is caught by the read that follows.
            self.pos = (self.pos + n - off).min(self.data.len());
        }
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], CdrError> {
        let left = self.data.len() - self.pos;
        if left < n {
            return Err(self.error(
                field,
                format!(
                    "message ends inside it (needs {n} bytes at byte {}, {left} left)",
                    self.pos
                ),
            ));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], CdrError> {
        self.align(N);
        let mut a: [u8; N] = self.take(N, field)?.try_into().expect("took N bytes");
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u8(&mut self, field: &str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }

    pub fn bool(&mut self, field: &str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(self.error(field, format!("boolean byte is {b}, not 0 or 1"))),
        }
    }

    pub fn u32(&mut self, field: &str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub fn i32(&mut self, field: &str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }

    pub fn f32(&mut self, field: &str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }

    pub fn f64(&mut self, field: &str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.array(field)?))
    }

    /// A sequence count, checked against the bytes left (each element takes at least
    /// `min_size` bytes), so a corrupt count fails here instead of allocating gigabytes.
    pub fn seq_len(&mut self, field: &str, min_size: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        let left = self.data.len() - self.pos;
        if n.saturating_mul(min_size) > left {
            return Err(self.error(
                field,
                format!("sequence of {n} elements does not fit the {left} bytes left"),
            ));
        }
        Ok(n)
    }

    pub fn string(&mut self, field: &str) -> Result<String, CdrError> {
        let n = self.seq_len(field, 1)?;
        if n == 0 {
            // Some writers send an empty string without its NUL.
            return Ok(String::new());
        }
        let b = self.take(n, field)?;
        let (body, nul) = b.split_at(n - 1);
        if nul != [0] {
            return Err(self.error(field, "string is not NUL-terminated".into()));
        }
        String::from_utf8(body.to_vec())
            .map_err(|e| self.error(field, format!("string is not UTF-8 ({e})")))
    }

    pub fn bytes(&mut self, field: &str) -> Result<Vec<u8>, CdrError> {
        let n = self.seq_len(field, 1)?;
        Ok(self.take(n, field)?.to_vec())
    }

    pub fn f32_seq(&mut self, field: &str) -> Result<Vec<f32>, CdrError> {
        let n = self.seq_len(field, 4)?;
        (0..n).map(|_| self.f32(field)).collect()
    }

    /// The end of the message: at most 3 bytes of padding may follow the last field (writers
    /// may round the payload up to 4 bytes); more means the type does not match.
    pub fn finish(self) -> Result<(), CdrError> {
        let left = self.data.len() - self.pos;
        if left > 3 {
            return Err(self.error(
                "",
                format!("{left} bytes follow the last field: is this the right message type?"),
            ));
        }
        Ok(())
    }
}
