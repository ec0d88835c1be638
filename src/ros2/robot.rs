//! The messages in the project's own terms: camera messages to RGB frames, odometry to the
//! navigator's planar pose, and the navigator's outputs (velocity, waypoint, goal flag) to the
//! messages a node publishes. Bad input is an error that names the field, never a panic or a
//! silent zero, since these values steer a robot.

use image::RgbImage;

use super::msgs::{Bool, CompressedImage, Float32MultiArray, Image, Odometry, Twist, Vector3};
use crate::data::convert::imaging;
use crate::data::convert::msgs::ImageMsg;
use crate::nav::{Pose2, Velocity};

/// A `sensor_msgs/Image` as RGB. Decodes the converter's raw encodings (`rgb8`, `bgr8`,
/// `rgba8`, `bgra8`, `mono8`), honouring `step` (rows may be padded).
pub fn image_rgb(msg: &Image) -> Result<RgbImage, String> {
    if msg.width == 0 || msg.height == 0 {
        return Err(format!(
            "image is {}×{} (`width` × `height`): empty",
            msg.width, msg.height
        ));
    }
    let rows = msg.step as u64 * msg.height as u64;
    if msg.data.len() as u64 != rows {
        return Err(format!(
            "`data` has {} bytes, `step` × `height` = {} × {} = {rows}",
            msg.data.len(),
            msg.step,
            msg.height
        ));
    }
    imaging::decode(&ImageMsg::Raw {
        width: msg.width,
        height: msg.height,
        encoding: msg.encoding.clone(),
        big_endian: msg.is_bigendian != 0,
        step: msg.step,
        data: &msg.data,
    })
    .map_err(|e| format!("`encoding` {:?}: {e}", msg.encoding))
}

/// A `sensor_msgs/CompressedImage` (JPEG or PNG, whatever `format` says, as image_transport's
/// `bgr8; jpeg compressed bgr8` decodes to the same RGB) as RGB.
pub fn compressed_rgb(msg: &CompressedImage) -> Result<RgbImage, String> {
    imaging::decode(&ImageMsg::Compressed {
        format: msg.format.clone(),
        data: &msg.data,
    })
    .map_err(|e| format!("`data` ({} bytes): {e}", msg.data.len()))
}

/// The planar pose of an odometry message: position x, y and the yaw of its orientation.
/// Non-finite values and a quaternion far from unit length (a zeroed one, a driver that fills
/// only some fields) are refused.
pub fn odometry_pose(msg: &Odometry) -> Result<Pose2, String> {
    let (p, q) = (msg.position, msg.orientation);
    // Checked as the f32 the navigator gets: 1e39 is a finite f64 but an infinite f32.
    if !((p.x as f32).is_finite() && (p.y as f32).is_finite()) {
        return Err(format!(
            "`pose.pose.position` is not finite ({}, {})",
            p.x, p.y
        ));
    }
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() < 0.1) {
        return Err(format!(
            "`pose.pose.orientation` ({}, {}, {}, {}) is not a unit quaternion (norm {norm})",
            q.x, q.y, q.z, q.w
        ));
    }
    Ok(Pose2 {
        x: p.x as f32,
        y: p.y as f32,
        yaw: q.yaw() as f32,
    })
}

/// The `/cmd_vel` command of a velocity: forward `linear.x`, counter-clockwise `angular.z`
/// (REP 103), everything else zero.
pub fn twist(v: Velocity) -> Twist {
    Twist {
        linear: Vector3 {
            x: v.v as f64,
            ..Vector3::default()
        },
        angular: Vector3 {
            z: v.omega as f64,
            ..Vector3::default()
        },
    }
}

/// The zero command, what a node publishes whenever it must not move the robot.
pub fn stop() -> Twist {
    Twist::default()
}

/// `/waypoint` as the authors' stack publishes it: an empty layout and `[dx, dy, cos ψ, sin ψ]`
/// in metres, robot frame.
pub fn waypoint(w: [f32; 4]) -> Float32MultiArray {
    Float32MultiArray {
        data: w.to_vec(),
        ..Float32MultiArray::default()
    }
}

/// `/topoplan/reached_goal`.
pub fn reached_goal(reached: bool) -> Bool {
    Bool { data: reached }
}
