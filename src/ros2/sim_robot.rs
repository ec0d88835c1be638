//! The simulated world as a ROS 2 robot: it publishes the camera (rendered at the robot's true
//! pose) and the odometry in real time and drives under the `/cmd_vel` it receives, held until
//! the next one, as a robot's base does. A navigation node under test cannot tell it from a
//! robot, so the node is tested end to end, in closed loop, on one machine.
//!
//! Sensor dropouts are scripted (`camera_stops_after_s`, `odom_stops_after_s`) to test a node's
//! safety stops; every command received is logged with its time for the same reason.

use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use serde::Serialize;

use super::bridge::Topic;
use super::msgs::{
    Bool, CompressedImage, Header, Image, Message, Odometry, Quaternion, Time, Twist, Vector3,
};
use super::node::{CameraKind, Link, Ticker, Topics};
use crate::geometry::{distance, Point};
use crate::sim::{render, Camera, Pose, Robot, RobotParams, World};

/// Publisher slots of the robot's link.
pub const PUB_CAMERA: usize = 0;
pub const PUB_ODOM: usize = 1;
/// Subscriber slots of the robot's link.
pub const SUB_CMD_VEL: usize = 0;
pub const SUB_REACHED_GOAL: usize = 1;

/// The robot's side of the node's topics: what it publishes (camera, odometry), then what it
/// subscribes to (`/cmd_vel`, the goal flag), in slot order.
pub fn robot_topics(t: &Topics) -> (Vec<Topic>, Vec<Topic>) {
    (
        vec![t.camera_topic(), Topic::of::<Odometry>(&t.odom)],
        vec![
            Topic::of::<Twist>(&t.cmd_vel),
            Topic::of::<Bool>(&t.reached_goal),
        ],
    )
}

#[derive(Debug, Clone)]
pub struct SimRobotOptions {
    pub robot: RobotParams,
    pub camera: Camera,
    pub camera_kind: CameraKind,
    /// JPEG quality of a compressed camera.
    pub jpeg_quality: u8,
    pub camera_rate_hz: f64,
    /// Odometry rate, which is also the rate the kinematics are stepped in real time.
    pub odom_rate_hz: f64,
    pub goal: Point,
    /// Success: within this many metres of the goal when the run ends.
    pub success_radius_m: f64,
    /// The run ends after this many seconds.
    pub timeout_s: f64,
    /// Keep running this long after the node reports the goal (to log its final commands).
    pub linger_s: f64,
    /// The camera goes silent after this many seconds.
    pub camera_stops_after_s: Option<f64>,
    /// The odometry goes silent after this many seconds.
    pub odom_stops_after_s: Option<f64>,
    /// Drive this recording (poses at `rate` Hz) in real time instead of obeying `/cmd_vel`, as
    /// a person teleoperating the route while a map is recorded; the run ends with it.
    pub autodrive: Option<(Vec<Pose>, f64)>,
    /// The odometry jumps this far (m, along x) at this time (s): a reset, to test a node's
    /// error path.
    pub odom_jump: Option<(f64, f64)>,
    /// End the run once commands have arrived and then none for this many seconds (the node
    /// is gone).
    pub exit_when_idle_s: Option<f64>,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotStop {
    GoalReported,
    /// The autodrive recording ended.
    RecordingEnd,
    /// No command for `exit_when_idle_s`.
    Idle,
    Collision,
    Timeout,
}

/// A velocity command as received.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CommandRecord {
    /// Seconds since the robot started.
    pub t: f64,
    pub v: f64,
    pub omega: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SimRobotReport {
    pub stop: RobotStop,
    /// Ended within the success radius of the goal without a collision.
    pub success: bool,
    pub time_s: f64,
    /// True pose `[x, y, yaw]` at the end.
    pub final_pose: [f64; 3],
    pub distance_to_goal_m: f64,
    pub path_length_m: f64,
    pub goal_reported_at_s: Option<f64>,
    pub camera_frames: u64,
    pub odom_messages: u64,
    /// `/cmd_vel` messages that did not decode.
    pub bad_commands: u64,
    pub commands: Vec<CommandRecord>,
}

fn stamp(t: f64) -> Header {
    Header {
        stamp: Time::from_nanos((t * 1e9) as i64).unwrap_or_default(),
        frame_id: String::new(),
    }
}

fn camera_message(world: &World, pose: Pose, opts: &SimRobotOptions, t: f64) -> Result<Vec<u8>> {
    let img = render(world, pose, &opts.camera);
    let mut header = stamp(t);
    header.frame_id = "camera".into();
    let cdr = match opts.camera_kind {
        CameraKind::Raw => Image {
            header,
            height: img.height(),
            width: img.width(),
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: img.width() * 3,
            data: img.into_raw(),
        }
        .encode(),
        CameraKind::Compressed => {
            let mut data = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, opts.jpeg_quality)
                .encode_image(&img)
                .context("encoding a camera frame")?;
            CompressedImage {
                header,
                format: "jpeg".into(),
                data,
            }
            .encode()
        }
    };
    cdr.map_err(|e| anyhow::anyhow!("{e}"))
}

fn odometry_message(odom: Pose, v: f64, omega: f64, t: f64) -> Result<Vec<u8>> {
    let (s, c) = (odom.yaw / 2.0).sin_cos();
    let mut header = stamp(t);
    header.frame_id = "odom".into();
    Odometry {
        header,
        child_frame_id: "base_link".into(),
        position: Vector3 {
            x: odom.x,
            y: odom.y,
            z: 0.0,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        },
        twist: Twist {
            linear: Vector3 {
                x: v,
                ..Vector3::default()
            },
            angular: Vector3 {
                z: omega,
                ..Vector3::default()
            },
        },
        ..Odometry::default()
    }
    .encode()
    .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The recording's pose at `t` seconds (linear in position, shortest way in yaw), None after it.
fn replayed(poses: &[Pose], rate_hz: f64, t: f64) -> Option<Pose> {
    let f = t * rate_hz;
    let i = f.floor() as usize;
    if i + 1 >= poses.len() {
        return None;
    }
    let (a, b, u) = (poses[i], poses[i + 1], f - i as f64);
    let dyaw = crate::sim::robot::wrap_angle(b.yaw - a.yaw);
    Some(Pose {
        x: a.x + u * (b.x - a.x),
        y: a.y + u * (b.y - a.y),
        yaw: crate::sim::robot::wrap_angle(a.yaw + u * dyaw),
    })
}

/// Runs the robot in real time from `start` until the node reports the goal (plus
/// `linger_s`), a collision, or the timeout.
pub fn run_sim_robot<L: Link>(
    link: &mut L,
    world: &World,
    start: Pose,
    seed: u64,
    opts: &SimRobotOptions,
) -> Result<SimRobotReport> {
    anyhow::ensure!(
        opts.camera_rate_hz > 0.0 && opts.odom_rate_hz >= opts.camera_rate_hz,
        "sim robot: camera_rate_hz must be positive and at most odom_rate_hz"
    );
    let mut robot = Robot::new(opts.robot, world, start, seed)?;
    let period = Duration::from_secs_f64(1.0 / opts.odom_rate_hz);
    let t0 = Instant::now();
    let mut ticker = Ticker::new(period, t0);
    let (mut v, mut omega) = (0.0f64, 0.0f64);
    let mut report = SimRobotReport {
        stop: RobotStop::Timeout,
        success: false,
        time_s: 0.0,
        final_pose: [start.x, start.y, start.yaw],
        distance_to_goal_m: 0.0,
        path_length_m: 0.0,
        goal_reported_at_s: None,
        camera_frames: 0,
        odom_messages: 0,
        bad_commands: 0,
        commands: vec![],
    };
    let mut next_camera = 0.0f64;
    let mut autodriven = 0.0f64;
    let mut last = t0;
    loop {
        while let Some(r) = link.recv_until(ticker.deadline())? {
            let t = r.at.saturating_duration_since(t0).as_secs_f64();
            match r.subscriber {
                SUB_CMD_VEL => match Twist::decode(&r.payload) {
                    Ok(c) => {
                        (v, omega) = (c.linear.x, c.angular.z);
                        report.commands.push(CommandRecord { t, v, omega });
                    }
                    Err(e) => {
                        report.bad_commands += 1;
                        eprintln!("sim robot: /cmd_vel dropped: {e}");
                    }
                },
                SUB_REACHED_GOAL
                    if Bool::decode(&r.payload).is_ok_and(|b| b.data)
                        && report.goal_reported_at_s.is_none() =>
                {
                    report.goal_reported_at_s = Some(t);
                }
                _ => {}
            }
        }
        let now = Instant::now();
        let t = now.duration_since(t0).as_secs_f64();
        let dt = now.duration_since(last).as_secs_f64();
        last = now;
        let (pose, odom) = match &opts.autodrive {
            Some((poses, rate)) => match replayed(poses, *rate, t) {
                Some(p) => (p, p),
                None => {
                    report.stop = RobotStop::RecordingEnd;
                    break;
                }
            },
            None => {
                if dt > 0.0 {
                    if let Some(c) = robot.drive(world, v, omega, dt) {
                        report.final_pose = [c.pose.x, c.pose.y, c.pose.yaw];
                        report.stop = RobotStop::Collision;
                        break;
                    }
                }
                (robot.pose(), robot.odometry())
            }
        };
        let prev = report.final_pose;
        autodriven += distance([prev[0], prev[1]], [pose.x, pose.y]);
        report.final_pose = [pose.x, pose.y, pose.yaw];
        let mut odom = odom;
        if let Some((at, dx)) = opts.odom_jump {
            if t >= at {
                odom.x += dx;
            }
        }
        if let (Some(idle), Some(last_cmd)) = (opts.exit_when_idle_s, report.commands.last()) {
            if t >= last_cmd.t + idle {
                report.stop = RobotStop::Idle;
                break;
            }
        }
        if report
            .goal_reported_at_s
            .is_some_and(|g| t >= g + opts.linger_s)
        {
            report.stop = RobotStop::GoalReported;
            break;
        }
        if t >= opts.timeout_s {
            break;
        }
        if opts.odom_stops_after_s.is_none_or(|s| t < s) {
            link.publish(PUB_ODOM, &odometry_message(odom, v, omega, t)?)?;
            report.odom_messages += 1;
        }
        if t >= next_camera && opts.camera_stops_after_s.is_none_or(|s| t < s) {
            link.publish(PUB_CAMERA, &camera_message(world, pose, opts, t)?)?;
            report.camera_frames += 1;
            next_camera += 1.0 / opts.camera_rate_hz;
            if next_camera < t {
                next_camera = t + 1.0 / opts.camera_rate_hz;
            }
        }
        ticker.advance(Instant::now());
    }
    link.flush()?;
    let [x, y, _] = report.final_pose;
    report.time_s = t0.elapsed().as_secs_f64();
    report.distance_to_goal_m = distance([x, y], opts.goal);
    report.path_length_m = match &opts.autodrive {
        Some(_) => autodriven,
        None => robot.path_length(),
    };
    report.success =
        report.stop != RobotStop::Collision && report.distance_to_goal_m <= opts.success_radius_m;
    Ok(report)
}
