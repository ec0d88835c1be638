//! ROS 2 interoperability without a ROS install: the CDR wire encoding ([`cdr`]), the
//! messages a navigation node exchanges with a robot ([`msgs`], checked against an outside
//! implementation, the `rosbags` serializers, by committed fixtures), and their conversion to
//! and from the project's frames, poses and commands ([`robot`]).
//!
//! On top of them: the navigation node ([`node`], Algorithm 1 at f_ctrl with its safety stops),
//! the live map recorder ([`record`]), a model-free predictor for wiring checks ([`scripted`]),
//! and the simulator as a robot ([`sim_robot`]), all over a [`node::Link`]; on a robot that is
//! the [`bridge`] to the `vista-zenoh` process (`src/ros2/zenoh-bridge/`), which speaks Zenoh in
//! rmw_zenoh's format in a package of its own so Burn's feature set never sees it.

pub mod args;
pub mod bridge;
pub mod cdr;
pub mod msgs;
pub mod node;
pub mod record;
pub mod robot;
pub mod scripted;
pub mod sim_robot;

pub use cdr::{CdrError, CDR_LE};
pub use msgs::{
    Bool, CompressedImage, Float32MultiArray, Header, Image, Message, MultiArrayDimension,
    Odometry, Quaternion, Time, Twist, Vector3,
};
