//! The ROS 2 transport and node end to end: real-time processes on 127.0.0.1, in a binary of
//! their own so that the numeric tests of `integration` never run beside them.

mod ros2_bridge;
mod ros2_node;
