//! Command-line flags shared by the node (`vista-ros2`) and the simulated robot
//! (`vista-sim robot`): how to reach the Zenoh network, and the topic names.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;

use super::bridge::{default_exe, BridgeConfig, Mode, Topic};
use super::node::{CameraKind, Topics};

#[derive(Debug, Clone, clap::Args)]
pub struct ZenohArgs {
    /// The `vista-zenoh` bridge executable (default: $VISTA_ZENOH, or next to this program).
    #[arg(long)]
    pub zenoh_bridge: Option<PathBuf>,
    /// Zenoh session mode: client (everything through the router, rmw_zenohd on a robot:
    /// reliable with scouting off) or peer.
    #[arg(long, default_value = "client")]
    pub zenoh_mode: String,
    /// Endpoints to connect to; rmw_zenoh's router (`rmw_zenohd`) listens on tcp/127.0.0.1:7447.
    #[arg(long, default_values_t = ["tcp/127.0.0.1:7447".to_string()])]
    pub connect: Vec<String>,
    /// Endpoints to listen on (none by default).
    #[arg(long)]
    pub listen: Vec<String>,
    /// ROS domain id (the key expressions' first element); default $ROS_DOMAIN_ID or 0.
    #[arg(long)]
    pub domain: Option<u32>,
}

impl ZenohArgs {
    /// The bridge for a node named `node` with these publishers and subscribers.
    pub fn bridge_config(
        &self,
        node: &str,
        publishers: Vec<Topic>,
        subscribers: Vec<Topic>,
    ) -> Result<BridgeConfig> {
        let mode = match self.zenoh_mode.as_str() {
            "peer" => Mode::Peer,
            "client" => Mode::Client,
            other => anyhow::bail!("--zenoh-mode {other:?}: expected peer or client"),
        };
        let domain = match self.domain {
            Some(d) => d,
            None => match std::env::var("ROS_DOMAIN_ID") {
                Ok(v) if !v.trim().is_empty() => v.trim().parse().map_err(|_| {
                    anyhow::anyhow!("ROS_DOMAIN_ID={v:?} is not a domain id (0–232)")
                })?,
                _ => 0,
            },
        };
        let exe = match &self.zenoh_bridge {
            Some(p) => p.clone(),
            None => default_exe()?,
        };
        Ok(BridgeConfig {
            exe,
            mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            domain,
            node: node.to_string(),
            publishers,
            subscribers,
        })
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct TopicArgs {
    #[arg(long, default_value = "/camera/image_raw")]
    pub camera_topic: String,
    /// raw: sensor_msgs/Image; compressed: sensor_msgs/CompressedImage (JPEG/PNG).
    #[arg(long, value_enum, default_value = "raw")]
    pub camera_kind: CameraKind,
    #[arg(long, default_value = "/odom")]
    pub odom_topic: String,
    #[arg(long, default_value = "/cmd_vel")]
    pub cmd_vel_topic: String,
    #[arg(long, default_value = "/waypoint")]
    pub waypoint_topic: String,
    #[arg(long, default_value = "/topoplan/reached_goal")]
    pub reached_goal_topic: String,
}

impl TopicArgs {
    pub fn topics(&self) -> Topics {
        Topics {
            camera: self.camera_topic.clone(),
            camera_kind: self.camera_kind,
            odom: self.odom_topic.clone(),
            cmd_vel: self.cmd_vel_topic.clone(),
            waypoint: self.waypoint_topic.clone(),
            reached_goal: self.reached_goal_topic.clone(),
        }
    }
}

/// Seconds from the command line as a duration, refusing what is not a positive number.
pub fn seconds(flag: &str, s: f64) -> Result<Duration> {
    anyhow::ensure!(
        s.is_finite() && s > 0.0 && s <= 1e6,
        "{flag} must be a positive number of seconds (at most 1e6), got {s}"
    );
    Duration::try_from_secs_f64(s).map_err(|e| anyhow::anyhow!("{flag} {s}: {e}"))
}
