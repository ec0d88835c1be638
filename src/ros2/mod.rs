//! ROS 2 interoperability without a ROS install: the CDR wire encoding ([`cdr`]), the
//! messages a navigation node exchanges with a robot ([`msgs`], checked against an outside
//! implementation, the `rosbags` serializers, by committed fixtures), and their conversion to
//! and from the project's frames, poses and commands ([`robot`]).

pub mod bridge;
pub mod cdr;
pub mod msgs;
pub mod robot;

pub use cdr::{CdrError, CDR_LE};
pub use msgs::{
    Bool, CompressedImage, Float32MultiArray, Header, Image, Message, MultiArrayDimension,
    Odometry, Quaternion, Time, Twist, Vector3,
};
