//! The ROS 2 messages the navigation node exchanges, with their CDR encodings: the camera
//! (`sensor_msgs/Image`, `sensor_msgs/CompressedImage`) and odometry (`nav_msgs/Odometry`) it
//! reads, and what it publishes: `std_msgs/Bool` on `/topoplan/reached_goal`,
//! `std_msgs/Float32MultiArray` on `/waypoint` and `geometry_msgs/Twist` on `/cmd_vel`.
//!
//! Field names and order are the ROS 2 (Jazzy) definitions. The encodings are checked byte for
//! byte against the `rosbags` serializers (`tools/make_ros2_fixtures.py`, `tests/ros2_msgs.rs`),
//! as are the RIHS01 type hashes that name a topic's type in rmw_zenoh's key expressions.

use super::cdr::{CdrError, Reader, Writer};

/// A ROS 2 message type with its CDR encoding.
pub trait Message: Sized {
    /// The ROS 2 name, `package/msg/Type`.
    const TYPE: &'static str;
    /// The DDS name (`package::msg::dds_::Type_`): rmw_zenoh's key expressions and DDS topics.
    const DDS_TYPE: &'static str;
    /// `RIHS01_<sha256>` of the type description (REP 2011), from Jazzy on part of every
    /// rmw_zenoh topic key; a subscriber with another hash never matches.
    const TYPE_HASH: &'static str;

    fn write(&self, w: &mut Writer) -> Result<(), CdrError>;
    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError>;

    /// Plain little-endian CDR with its encapsulation header.
    fn encode(&self) -> Result<Vec<u8>, CdrError> {
        let mut w = Writer::new(Self::TYPE);
        self.write(&mut w)?;
        Ok(w.finish())
    }

    /// Decodes a whole message (either byte order); bytes left over beyond alignment padding
    /// are an error, as they mean another type.
    fn decode(data: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(Self::TYPE, data)?;
        let m = Self::read(&mut r)?;
        r.finish()?;
        Ok(m)
    }
}

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch of the clock that stamped it.
    pub fn as_nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// From nanoseconds; None outside `int32` seconds (before 1901 or after 2038).
    pub fn from_nanos(ns: i64) -> Option<Self> {
        Some(Self {
            sec: i32::try_from(ns.div_euclid(1_000_000_000)).ok()?,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        })
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

fn write_header(w: &mut Writer, h: &Header) -> Result<(), CdrError> {
    w.i32(h.stamp.sec);
    w.u32(h.stamp.nanosec);
    w.string(&h.frame_id, "header.frame_id")
}

fn read_header(r: &mut Reader<'_>) -> Result<Header, CdrError> {
    Ok(Header {
        stamp: Time {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        },
        frame_id: r.string("header.frame_id")?,
    })
}

/// `sensor_msgs/Image`: `height` rows of `step` bytes, pixels in `encoding` (`rgb8`, `bgr8`, …).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: Vec<u8>,
}

impl Message for Image {
    const TYPE: &'static str = "sensor_msgs/msg/Image";
    const DDS_TYPE: &'static str = "sensor_msgs::msg::dds_::Image_";
    const TYPE_HASH: &'static str =
        "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        write_header(w, &self.header)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding, "encoding")?;
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(&self.data, "data")
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: read_header(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?,
        })
    }
}

/// `sensor_msgs/CompressedImage`: `format` is `jpeg`, `png`, or image_transport's
/// `<encoding>; jpeg compressed <encoding>`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

impl Message for CompressedImage {
    const TYPE: &'static str = "sensor_msgs/msg/CompressedImage";
    const DDS_TYPE: &'static str = "sensor_msgs::msg::dds_::CompressedImage_";
    const TYPE_HASH: &'static str =
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        write_header(w, &self.header)?;
        w.string(&self.format, "format")?;
        w.bytes(&self.data, "data")
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: read_header(r)?,
            format: r.string("format")?,
            data: r.bytes("data")?,
        })
    }
}

/// `geometry_msgs/Vector3` (and `Point`, which has the same layout).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity rotation (the ROS 2 default has w = 1).
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// A rotation of `yaw` radians about z.
    pub fn from_yaw(yaw: f64) -> Self {
        let (s, c) = (yaw / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }

    /// The yaw of its z-y-x Euler angles (what the GNM deployment code's `quat_to_yaw` gives).
    pub fn yaw(&self) -> f64 {
        crate::data::convert::msgs::quat_to_yaw(self.x, self.y, self.z, self.w)
    }
}

/// `geometry_msgs/Twist`: linear (m/s) and angular (rad/s) velocity in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

fn write_vec3(w: &mut Writer, v: &Vector3) {
    w.f64(v.x);
    w.f64(v.y);
    w.f64(v.z);
}

fn read_vec3(r: &mut Reader<'_>, field: &str) -> Result<Vector3, CdrError> {
    Ok(Vector3 {
        x: r.f64(&format!("{field}.x"))?,
        y: r.f64(&format!("{field}.y"))?,
        z: r.f64(&format!("{field}.z"))?,
    })
}

fn read_twist(r: &mut Reader<'_>, field: &str) -> Result<Twist, CdrError> {
    Ok(Twist {
        linear: read_vec3(r, &format!("{field}linear"))?,
        angular: read_vec3(r, &format!("{field}angular"))?,
    })
}

impl Message for Twist {
    const TYPE: &'static str = "geometry_msgs/msg/Twist";
    const DDS_TYPE: &'static str = "geometry_msgs::msg::dds_::Twist_";
    const TYPE_HASH: &'static str =
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        write_vec3(w, &self.linear);
        write_vec3(w, &self.angular);
        Ok(())
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        read_twist(r, "")
    }
}

/// `nav_msgs/Odometry`: the pose in `header.frame_id` (the odometry frame), the twist in
/// `child_frame_id` (the robot), each with a row-major 6 × 6 covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub position: Vector3,
    pub orientation: Quaternion,
    pub pose_covariance: [f64; 36],
    pub twist: Twist,
    pub twist_covariance: [f64; 36],
}

impl Default for Odometry {
    fn default() -> Self {
        Self {
            header: Header::default(),
            child_frame_id: String::new(),
            position: Vector3::default(),
            orientation: Quaternion::default(),
            pose_covariance: [0.0; 36],
            twist: Twist::default(),
            twist_covariance: [0.0; 36],
        }
    }
}

fn read_cov(r: &mut Reader<'_>, field: &str) -> Result<[f64; 36], CdrError> {
    let mut c = [0.0; 36];
    for v in &mut c {
        *v = r.f64(field)?;
    }
    Ok(c)
}

impl Message for Odometry {
    const TYPE: &'static str = "nav_msgs/msg/Odometry";
    const DDS_TYPE: &'static str = "nav_msgs::msg::dds_::Odometry_";
    const TYPE_HASH: &'static str =
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        write_header(w, &self.header)?;
        w.string(&self.child_frame_id, "child_frame_id")?;
        write_vec3(w, &self.position);
        let q = &self.orientation;
        for v in [q.x, q.y, q.z, q.w] {
            w.f64(v);
        }
        for &v in &self.pose_covariance {
            w.f64(v);
        }
        self.twist.write(w)?;
        for &v in &self.twist_covariance {
            w.f64(v);
        }
        Ok(())
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: read_header(r)?,
            child_frame_id: r.string("child_frame_id")?,
            position: read_vec3(r, "pose.pose.position")?,
            orientation: Quaternion {
                x: r.f64("pose.pose.orientation.x")?,
                y: r.f64("pose.pose.orientation.y")?,
                z: r.f64("pose.pose.orientation.z")?,
                w: r.f64("pose.pose.orientation.w")?,
            },
            pose_covariance: read_cov(r, "pose.covariance")?,
            twist: read_twist(r, "twist.twist.")?,
            twist_covariance: read_cov(r, "twist.covariance")?,
        })
    }
}

/// `std_msgs/Bool`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Bool {
    pub data: bool,
}

impl Message for Bool {
    const TYPE: &'static str = "std_msgs/msg/Bool";
    const DDS_TYPE: &'static str = "std_msgs::msg::dds_::Bool_";
    const TYPE_HASH: &'static str =
        "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        w.bool(self.data);
        Ok(())
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            data: r.bool("data")?,
        })
    }
}

/// `std_msgs/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/Float32MultiArray` (its `layout` flattened: `dim` and `data_offset`). The
/// authors' stack publishes `/waypoint` as one with an empty layout and `data` =
/// `[dx, dy, cos ψ, sin ψ]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Float32MultiArray {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
    pub data: Vec<f32>,
}

impl Message for Float32MultiArray {
    const TYPE: &'static str = "std_msgs/msg/Float32MultiArray";
    const DDS_TYPE: &'static str = "std_msgs::msg::dds_::Float32MultiArray_";
    const TYPE_HASH: &'static str =
        "RIHS01_0599f6f85b4bfca379873a0b4375a0aca022156bd2d7021275d116ed1fa8bfe0";

    fn write(&self, w: &mut Writer) -> Result<(), CdrError> {
        w.seq_len(self.dim.len(), "layout.dim")?;
        for d in &self.dim {
            w.string(&d.label, "layout.dim.label")?;
            w.u32(d.size);
            w.u32(d.stride);
        }
        w.u32(self.data_offset);
        w.f32_seq(&self.data, "data")
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        // An element is at least a 4-byte string length and two u32s.
        let n = r.seq_len("layout.dim", 12)?;
        let mut dim = Vec::with_capacity(n);
        for _ in 0..n {
            dim.push(MultiArrayDimension {
                label: r.string("layout.dim.label")?,
                size: r.u32("layout.dim.size")?,
                stride: r.u32("layout.dim.stride")?,
            });
        }
        Ok(Self {
            dim,
            data_offset: r.u32("layout.data_offset")?,
            data: r.f32_seq("data")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_and_foreign_messages_name_the_problem() {
        let e = Odometry::decode(&[0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0]).unwrap_err();
        assert_eq!(e.field, "header.frame_id", "{e}");
        let e = Twist::decode(&[0, 7, 0, 0]).unwrap_err();
        assert!(e.to_string().contains("XCDR2"), "{e}");
        let e = Bool::decode(&[0, 1, 0, 0, 2]).unwrap_err();
        assert!(e.to_string().contains("`data`: boolean byte is 2"), "{e}");
        let e = Bool::decode(&[0, 1, 0, 0, 1, 0, 0, 0, 0]).unwrap_err();
        assert!(e.to_string().contains("right message type"), "{e}");
        // A count that cannot fit fails before allocating.
        let mut d = vec![0, 1, 0, 0];
        d.extend(u32::MAX.to_le_bytes());
        let e = Float32MultiArray::decode(&d).unwrap_err();
        assert_eq!(e.field, "layout.dim", "{e}");
        assert!(Image::decode(&[1, 2])
            .unwrap_err()
            .to_string()
            .contains("4-byte"));
    }

    #[test]
    fn padding_after_the_last_field_is_accepted() {
        assert_eq!(
            Bool::decode(&[0, 1, 0, 0, 1, 0, 0, 0]).unwrap(),
            Bool { data: true }
        );
    }

    #[test]
    fn strings_with_a_nul_are_refused_when_encoding() {
        let img = CompressedImage {
            format: "jp\0eg".into(),
            ..Default::default()
        };
        assert_eq!(img.encode().unwrap_err().field, "format");
    }

    #[test]
    fn time_and_yaw_conversions() {
        let t = Time::from_nanos(-1).unwrap();
        assert_eq!((t.sec, t.nanosec), (-1, 999_999_999));
        assert_eq!(t.as_nanos(), -1);
        assert!(Time::from_nanos(i64::MAX).is_none());
        for yaw in [-3.0, -0.5, 0.0, 1.0, 3.1] {
            assert!((Quaternion::from_yaw(yaw).yaw() - yaw).abs() < 1e-12);
        }
    }
}
