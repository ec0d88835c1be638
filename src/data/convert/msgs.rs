//! The three ROS 1 message types the converter reads, decoded from their serialized form
//! (little-endian, strings and arrays prefixed by a u32 length). Only the leading fields are
//! decoded; what follows them (covariances, twist) is never touched.

/// Message types an image topic may carry.
pub const IMAGE: &str = "sensor_msgs/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/CompressedImage";
/// The one odometry type.
pub const ODOMETRY: &str = "nav_msgs/Odometry";

/// `std_msgs/Header`'s stamp, nanoseconds.
pub type StampNs = i64;

struct Cursor<'a> {
    d: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn bytes(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if self.d.len() - self.pos < n {
            return Err(format!(
                "message ends inside {what} (needs {n} bytes at byte {}, has {})",
                self.pos,
                self.d.len() - self.pos
            ));
        }
        let s = &self.d[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.bytes(4, what)?.try_into().expect("4"),
        ))
    }

    fn f64(&mut self, what: &str) -> Result<f64, String> {
        Ok(f64::from_le_bytes(
            self.bytes(8, what)?.try_into().expect("8"),
        ))
    }

    fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)? as usize;
        Ok(String::from_utf8_lossy(self.bytes(n, what)?).into_owned())
    }

    /// `std_msgs/Header`: seq, stamp (sec, nsec), frame_id; returns the stamp.
    fn header(&mut self) -> Result<StampNs, String> {
        self.u32("header.seq")?;
        let sec = self.u32("header.stamp")? as i64;
        let nsec = self.u32("header.stamp")? as i64;
        self.string("header.frame_id")?;
        Ok(sec * 1_000_000_000 + nsec)
    }
}

/// The header stamp of any message that starts with a `std_msgs/Header`.
pub fn header_stamp(data: &[u8]) -> Result<StampNs, String> {
    Cursor { d: data, pos: 0 }.header()
}

/// An image message's pixels or compressed bytes, as stored.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageMsg<'a> {
    /// `sensor_msgs/Image`: rows of `step` bytes in `encoding` (e.g. `rgb8`, `bgr8`).
    Raw {
        width: u32,
        height: u32,
        encoding: String,
        big_endian: bool,
        step: u32,
        data: &'a [u8],
    },
    /// `sensor_msgs/CompressedImage`: `format` is e.g. `jpeg` or `bgr8; jpeg compressed bgr8`.
    Compressed { format: String, data: &'a [u8] },
}

impl ImageMsg<'_> {
    /// The encoding (raw) or format (compressed) string, for messages about it.
    pub fn encoding(&self) -> &str {
        match self {
            ImageMsg::Raw { encoding, .. } => encoding,
            ImageMsg::Compressed { format, .. } => format,
        }
    }
}

/// Decode an image message of type `msg_type` ([`IMAGE`] or [`COMPRESSED_IMAGE`]).
pub fn image<'a>(msg_type: &str, data: &'a [u8]) -> Result<(StampNs, ImageMsg<'a>), String> {
    let mut c = Cursor { d: data, pos: 0 };
    let stamp = c.header()?;
    let msg = match msg_type {
        IMAGE => {
            let height = c.u32("height")?;
            let width = c.u32("width")?;
            let encoding = c.string("encoding")?;
            let big_endian = c.bytes(1, "is_bigendian")?[0] != 0;
            let step = c.u32("step")?;
            let n = c.u32("data")? as usize;
            ImageMsg::Raw {
                width,
                height,
                encoding,
                big_endian,
                step,
                data: c.bytes(n, "data")?,
            }
        }
        COMPRESSED_IMAGE => {
            let format = c.string("format")?;
            let n = c.u32("data")? as usize;
            ImageMsg::Compressed {
                format,
                data: c.bytes(n, "data")?,
            }
        }
        other => return Err(format!("not an image message type: {other}")),
    };
    Ok((stamp, msg))
}

/// A planar pose: position (m) and yaw (rad) from an odometry message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub stamp: StampNs,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// `nav_msgs/Odometry`: header, child_frame_id, then `pose.pose` (position, orientation).
pub fn odometry(data: &[u8]) -> Result<Pose2, String> {
    let mut c = Cursor { d: data, pos: 0 };
    let stamp = c.header()?;
    c.string("child_frame_id")?;
    let x = c.f64("pose.position.x")?;
    let y = c.f64("pose.position.y")?;
    c.f64("pose.position.z")?;
    let mut q = [0.0; 4];
    for v in &mut q {
        *v = c.f64("pose.orientation")?;
    }
    let [qx, qy, qz, qw] = q;
    Ok(Pose2 {
        stamp,
        x,
        y,
        yaw: quat_to_yaw(qx, qy, qz, qw),
    })
}

/// Rotation about z of a quaternion (x, y, z, w), the yaw of its z-y-x Euler angles: what the
/// GNM scripts' `quat_to_yaw` computes.
pub fn quat_to_yaw(x: f64, y: f64, z: f64, w: f64) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_of_rotations_about_z() {
        for yaw in [-3.0f64, -1.0, 0.0, 0.5, 2.9] {
            let (s, c) = (yaw / 2.0).sin_cos();
            assert!((quat_to_yaw(0.0, 0.0, s, c) - yaw).abs() < 1e-12);
        }
    }

    #[test]
    fn short_messages_name_the_field() {
        let mut d = vec![0u8; 12];
        d.extend(5u32.to_le_bytes());
        d.extend(b"ab");
        assert!(header_stamp(&d).unwrap_err().contains("header.frame_id"));
        let mut ok = vec![0u8; 4];
        ok.extend(7u32.to_le_bytes());
        ok.extend(9u32.to_le_bytes());
        ok.extend(0u32.to_le_bytes());
        assert_eq!(header_stamp(&ok).unwrap(), 7_000_000_009);
        assert!(odometry(&ok).unwrap_err().contains("child_frame_id"));
    }
}
