//! The navigation node: paper Algorithm 1 at f_ctrl over a topological map, fed by a robot's
//! camera and odometry and commanding its velocity, over any [`Link`] (the Zenoh bridge on a
//! robot, anything else in tests).
//!
//! Safety comes first because these values steer a robot. The node publishes a zero Twist:
//! - at start, before anything else;
//! - whenever the camera or the odometry is older than its timeout (received time, so a robot
//!   whose clock differs from ours is still judged right), and then waits for a fresh warm-up;
//! - during the warm-up (fewer than k frames);
//! - at the goal;
//! - on any error, before returning it;
//! - on shutdown (SIGINT / SIGTERM through [`install_shutdown_handler`]).
//!
//! A step that overruns 1/f_ctrl never queues the ticks it missed: [`Ticker`] skips them and
//! counts them, and the status line reports the count.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};

use super::bridge::{Bridge, Received, Topic};
use super::msgs::{Bool, CompressedImage, Float32MultiArray, Image, Message, Odometry, Twist};
use super::robot::{compressed_rgb, image_rgb, odometry_pose, reached_goal, stop, twist, waypoint};
use crate::data::frames::FrameSpec;
use crate::nav::{Navigator, Pose2, Predictor, StepOutcome, VistaPredictor};

/// Publisher slots of a node's link, in this order.
pub const PUB_CMD_VEL: usize = 0;
pub const PUB_WAYPOINT: usize = 1;
pub const PUB_REACHED_GOAL: usize = 2;
/// Subscriber slots of a node's link, in this order.
pub const SUB_CAMERA: usize = 0;
pub const SUB_ODOM: usize = 1;

/// Where the node's messages go: publish CDR on a slot, receive samples until a deadline.
pub trait Link {
    fn publish(&mut self, publisher: usize, cdr: &[u8]) -> Result<()>;
    /// The next sample received before `deadline`, or None once it has passed.
    fn recv_until(&mut self, deadline: Instant) -> Result<Option<Received>>;
    /// Returns once everything published so far has left this process.
    fn flush(&mut self) -> Result<()>;
}

impl Link for Bridge {
    fn publish(&mut self, publisher: usize, cdr: &[u8]) -> Result<()> {
        Bridge::publish(self, publisher, cdr)
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<Received>> {
        let left = deadline.saturating_duration_since(Instant::now());
        self.recv_timeout(left)
    }

    fn flush(&mut self) -> Result<()> {
        Bridge::flush(self, Duration::from_secs(2))
    }
}

/// Which message type the camera topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraKind {
    /// sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8).
    Raw,
    /// sensor_msgs/CompressedImage (JPEG or PNG).
    Compressed,
}

/// Topic names; the defaults are the authors' stack's.
#[derive(Debug, Clone, PartialEq)]
pub struct Topics {
    pub camera: String,
    pub camera_kind: CameraKind,
    pub odom: String,
    pub cmd_vel: String,
    pub waypoint: String,
    pub reached_goal: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            camera: "/camera/image_raw".into(),
            camera_kind: CameraKind::Raw,
            odom: "/odom".into(),
            cmd_vel: "/cmd_vel".into(),
            waypoint: "/waypoint".into(),
            reached_goal: "/topoplan/reached_goal".into(),
        }
    }
}

impl Topics {
    /// The node's publishers, in the `PUB_*` slot order.
    pub fn publishers(&self) -> Vec<Topic> {
        vec![
            Topic::of::<Twist>(&self.cmd_vel),
            Topic::of::<Float32MultiArray>(&self.waypoint),
            Topic::of::<Bool>(&self.reached_goal),
        ]
    }

    /// The node's subscriptions, in the `SUB_*` slot order.
    pub fn subscribers(&self) -> Vec<Topic> {
        vec![self.camera_topic(), Topic::of::<Odometry>(&self.odom)]
    }

    /// The camera topic with the message type `camera_kind` says.
    pub fn camera_topic(&self) -> Topic {
        match self.camera_kind {
            CameraKind::Raw => Topic::of::<Image>(&self.camera),
            CameraKind::Compressed => Topic::of::<CompressedImage>(&self.camera),
        }
    }
}

/// The node's own settings (the deployment parameters live in the navigator's `NavConfig`).
#[derive(Debug, Clone)]
pub struct NodeOptions {
    pub camera_kind: CameraKind,
    /// The model's input frames (size, crop), as its checkpoint records them.
    pub frames: FrameSpec,
    /// A camera frame older than this stops the robot.
    pub camera_timeout: Duration,
    /// An odometry message older than this stops the robot.
    pub odom_timeout: Duration,
    /// Stop after this many control ticks (None: until the goal or shutdown).
    pub max_ticks: Option<u64>,
}

/// A navigation predictor the node can drive: the model, or a scripted stand-in that reads the
/// odometry the node receives (the model ignores it).
pub trait NodePredictor: Predictor {
    fn observe_odometry(&mut self, _pose: Pose2) {}
}

impl NodePredictor for VistaPredictor {}

/// A fixed-rate schedule that never queues missed ticks.
#[derive(Debug, Clone)]
pub struct Ticker {
    period: Duration,
    next: Instant,
    skipped: u64,
}

impl Ticker {
    /// The first tick is at `start`.
    pub fn new(period: Duration, start: Instant) -> Self {
        Self {
            period,
            next: start,
            skipped: 0,
        }
    }

    /// When the next tick is due.
    pub fn deadline(&self) -> Instant {
        self.next
    }

    /// Ticks skipped so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// After a tick's work ended at `now`: the next tick is the first one on the grid that is
    /// still ahead, and the ones that already passed are skipped. Returns how many were.
    pub fn advance(&mut self, now: Instant) -> u64 {
        let after = self.next + self.period;
        if now < after {
            self.next = after;
            return 0;
        }
        let p = self.period.as_nanos().max(1);
        let missed = now.duration_since(after).as_nanos() / p + 1;
        // The first grid point after `now`; past any representable instant, one period on.
        self.next = u64::try_from(missed * p)
            .ok()
            .and_then(|ns| after.checked_add(Duration::from_nanos(ns)))
            .unwrap_or(now + self.period);
        let missed = u64::try_from(missed).unwrap_or(u64::MAX);
        self.skipped = self.skipped.saturating_add(missed);
        missed
    }
}

/// Why [`run_node`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeStop {
    Goal,
    Shutdown,
    MaxTicks,
}

/// What a run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeSummary {
    pub stop: NodeStop,
    pub ticks: u64,
    pub navigate_steps: u64,
    /// Ticks lost to overrunning steps.
    pub skipped_ticks: u64,
    /// Ticks spent stopped because a sensor was stale or missing.
    pub stale_ticks: u64,
    /// Camera or odometry messages that did not decode.
    pub bad_messages: u64,
    pub final_closest_node: usize,
    pub goal_node: usize,
    pub step_ms_mean: f64,
    pub step_ms_max: f64,
}

/// One status line per tick, for the terminal.
#[derive(Debug, Clone)]
pub struct Status {
    pub tick: u64,
    /// What the tick did: "navigate", "warm-up 2/5", "hold: camera stale 1.2 s", "goal".
    pub state: String,
    pub closest_node: usize,
    pub goal_node: usize,
    /// The chosen subgoal's predicted distance (normalized units) on a navigate tick.
    pub distance: Option<f32>,
    pub v: f32,
    pub omega: f32,
    pub latency_ms: f64,
    pub skipped: u64,
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "tick {:>5}  node {:>3}/{:<3}  dist {:>6}  v {:+.2} m/s  ω {:+.2} rad/s  latency {:>6.1} ms  skipped {:>3}  {}",
            self.tick,
            self.closest_node,
            self.goal_node,
            self.distance.map_or("n/a".to_string(), |d| format!("{d:.2}")),
            self.v,
            self.omega,
            self.latency_ms,
            self.skipped,
            self.state
        )
    }
}

/// The shutdown flag SIGINT, SIGTERM and SIGHUP (a closed terminal or SSH session) set. Handlers only store to an atomic, which is
/// async-signal-safe; the loop sees it within one control period.
pub fn install_shutdown_handler() -> &'static AtomicBool {
    static STOP: AtomicBool = AtomicBool::new(false);
    extern "C" fn on_signal(_: libc::c_int) {
        STOP.store(true, Ordering::SeqCst);
    }
    let handler: extern "C" fn(libc::c_int) = on_signal;
    // SAFETY: installing a handler that only stores to a static atomic.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
        libc::signal(libc::SIGHUP, handler as libc::sighandler_t);
    }
    &STOP
}

/// The latest sample of a sensor and when it arrived.
struct Latest<T> {
    value: Option<(T, Instant)>,
}

impl<T> Latest<T> {
    fn age(&self, now: Instant) -> Option<Duration> {
        self.value
            .as_ref()
            .map(|(_, at)| now.saturating_duration_since(*at))
    }
}

/// A diagnostic line on stderr. A closed stderr (a pipe whose reader died on Ctrl-C) must not
/// panic the loop before its final zero, so write errors are ignored.
pub fn log(line: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Odometry that moves faster than this between two messages has jumped (a reset, a
/// relocalization, a broken driver): the history it would give the model is not motion.
const MAX_ODOM_SPEED: f32 = 5.0;
/// Slack on the jump test for messages very close in time, metres.
const ODOM_JUMP_SLACK: f32 = 0.5;

fn publish<L: Link, M: Message>(link: &mut L, slot: usize, msg: &M) -> Result<()> {
    let cdr = msg
        .encode()
        .with_context(|| format!("encoding {}", M::TYPE))?;
    link.publish(slot, &cdr)
}

fn decode_camera(kind: CameraKind, cdr: &[u8]) -> Result<image::RgbImage> {
    match kind {
        CameraKind::Raw => {
            let msg = Image::decode(cdr).map_err(|e| anyhow::anyhow!("{e}"))?;
            image_rgb(&msg).map_err(anyhow::Error::msg)
        }
        CameraKind::Compressed => {
            let msg = CompressedImage::decode(cdr).map_err(|e| anyhow::anyhow!("{e}"))?;
            compressed_rgb(&msg).map_err(anyhow::Error::msg)
        }
    }
}

fn decode_odometry(cdr: &[u8]) -> Result<Pose2> {
    let msg = Odometry::decode(cdr).map_err(|e| anyhow::anyhow!("{e}"))?;
    odometry_pose(&msg).map_err(anyhow::Error::msg)
}

/// Runs the node until the goal, shutdown or `max_ticks`, calling `on_status` once per tick.
/// Every way out publishes a zero Twist first; an error is returned after it.
pub fn run_node<L: Link, P: NodePredictor>(
    link: &mut L,
    nav: &mut Navigator<P>,
    opts: &NodeOptions,
    shutdown: &AtomicBool,
    mut on_status: impl FnMut(&Status),
) -> Result<NodeSummary> {
    publish(link, PUB_CMD_VEL, &stop())?;
    link.flush()?;
    // A panic (in the model, say) must not unwind past the final zero either.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        node_loop(link, nav, opts, shutdown, &mut on_status)
    }));
    // Whatever happened, the robot is told to stand still before we return.
    let zero = publish(link, PUB_CMD_VEL, &stop()).and_then(|_| link.flush());
    match (result, zero) {
        (Err(panic), _) => std::panic::resume_unwind(panic),
        (Ok(Ok(s)), Ok(())) => Ok(s),
        (Ok(Ok(_)), Err(e)) => Err(e.context("publishing the final zero velocity")),
        (Ok(Err(e)), _) => Err(e),
    }
}

fn node_loop<L: Link, P: NodePredictor>(
    link: &mut L,
    nav: &mut Navigator<P>,
    opts: &NodeOptions,
    shutdown: &AtomicBool,
    on_status: &mut impl FnMut(&Status),
) -> Result<NodeSummary> {
    let period = Duration::from_secs_f32(nav.config().control_period());
    let mut ticker = Ticker::new(period, Instant::now());
    // Camera samples are decoded only when a tick uses them.
    let mut camera: Latest<Vec<u8>> = Latest { value: None };
    let mut odom: Latest<Pose2> = Latest { value: None };
    let mut frame: Option<(Instant, Arc<[f32]>)> = None;
    // Arrival time of the frame the navigator last stepped on: each step needs a new one.
    let mut stepped_on: Option<Instant> = None;
    let mut s = NodeSummary {
        stop: NodeStop::Shutdown,
        ticks: 0,
        navigate_steps: 0,
        skipped_ticks: 0,
        stale_ticks: 0,
        bad_messages: 0,
        final_closest_node: nav.closest_node(),
        goal_node: nav.goal_node(),
        step_ms_mean: 0.0,
        step_ms_max: 0.0,
    };
    let mut step_ms_sum = 0.0;
    loop {
        while !shutdown.load(Ordering::SeqCst) {
            let Some(r) = link.recv_until(ticker.deadline())? else {
                break;
            };
            match r.subscriber {
                SUB_CAMERA => camera.value = Some((r.payload, r.at)),
                SUB_ODOM => match decode_odometry(&r.payload) {
                    Ok(p) => {
                        if let Some((q, at)) = odom.value {
                            let dt = r.at.saturating_duration_since(at).as_secs_f32();
                            let jump = (p.x - q.x).hypot(p.y - q.y);
                            if jump > ODOM_JUMP_SLACK + MAX_ODOM_SPEED * dt {
                                anyhow::bail!(
                                    "odometry jumped {jump:.2} m in {dt:.3} s (from ({:.2}, {:.2}) to ({:.2}, {:.2})): a reset or a broken driver; the action history would be wrong, so the node stops",
                                    q.x, q.y, p.x, p.y
                                );
                            }
                        }
                        odom.value = Some((p, r.at));
                    }
                    Err(e) => {
                        s.bad_messages += 1;
                        log(format_args!("odometry message dropped: {e:#}"));
                    }
                },
                other => {
                    anyhow::bail!("the link delivered a sample for unknown subscriber {other}")
                }
            }
            // A flood of samples must not hold back the tick.
            if Instant::now() >= ticker.deadline() {
                break;
            }
        }
        if shutdown.load(Ordering::SeqCst) {
            s.stop = NodeStop::Shutdown;
            break;
        }
        if opts.max_ticks.is_some_and(|m| s.ticks >= m) {
            s.stop = NodeStop::MaxTicks;
            break;
        }
        let t0 = Instant::now();
        s.ticks += 1;
        let mut status = Status {
            tick: s.ticks,
            state: String::new(),
            closest_node: nav.closest_node(),
            goal_node: nav.goal_node(),
            distance: None,
            v: 0.0,
            omega: 0.0,
            latency_ms: 0.0,
            skipped: ticker.skipped(),
        };

        // Decode a camera sample the first time a tick sees it.
        if let Some((bytes, at)) = &camera.value {
            if frame.as_ref().is_none_or(|(used, _)| used != at) {
                let decoded = decode_camera(opts.camera_kind, bytes).and_then(|rgb| {
                    crate::nav::topomap::prepare_frame(
                        &image::DynamicImage::ImageRgb8(rgb),
                        &opts.frames,
                        std::path::Path::new("<camera>"),
                    )
                });
                match decoded {
                    Ok(f) => frame = Some((*at, f.into())),
                    Err(e) => {
                        s.bad_messages += 1;
                        log(format_args!("camera message dropped: {e:#}"));
                    }
                }
                camera.value = None;
            }
        }
        let stale = |age: Option<Duration>, timeout: Duration, what: &str| match age {
            None => Some(format!("hold: no {what} yet")),
            Some(a) if a > timeout => Some(format!("hold: {what} stale {:.1} s", a.as_secs_f64())),
            Some(_) => None,
        };
        let camera_age = frame
            .as_ref()
            .map(|(at, _)| t0.saturating_duration_since(*at));
        let hold = stale(camera_age, opts.camera_timeout, "camera")
            .or_else(|| stale(odom.age(t0), opts.odom_timeout, "odometry"));
        let new_frame = frame.as_ref().filter(|(at, _)| stepped_on != Some(*at));
        if let Some(why) = hold {
            s.stale_ticks += 1;
            if nav.context_frames() > 0 {
                nav.clear_context();
            }
            publish(link, PUB_CMD_VEL, &stop())?;
            status.state = why;
        } else if new_frame.is_none() {
            // The camera is slower than f_ctrl this once: the previous command stands (the
            // base holds it) rather than a step on a view the context already has; the stale
            // timeout bounds how long.
            status.state = "wait: no new camera frame".into();
        } else if let (Some((at, image)), Some((pose, _))) = (new_frame.cloned(), odom.value) {
            stepped_on = Some(at);
            nav.predictor_mut().observe_odometry(pose);
            let outcome = nav.step(image, pose).with_context(|| {
                format!(
                    "navigator step at tick {} (closest node {})",
                    s.ticks,
                    nav.closest_node()
                )
            })?;
            match outcome {
                StepOutcome::Warmup { frames, needed } => {
                    publish(link, PUB_CMD_VEL, &stop())?;
                    status.state = format!("warm-up {frames}/{needed}");
                }
                StepOutcome::Navigate(d) => {
                    s.navigate_steps += 1;
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    step_ms_sum += ms;
                    s.step_ms_max = s.step_ms_max.max(ms);
                    publish(link, PUB_WAYPOINT, &waypoint(d.waypoint))?;
                    publish(link, PUB_REACHED_GOAL, &reached_goal(d.reached_goal))?;
                    status.closest_node = nav.closest_node();
                    status.distance = Some(d.subgoal.min_distance);
                    if d.reached_goal {
                        publish(link, PUB_CMD_VEL, &stop())?;
                        status.state = "goal".into();
                        s.stop = NodeStop::Goal;
                    } else {
                        publish(link, PUB_CMD_VEL, &twist(d.velocity))?;
                        status.v = d.velocity.v;
                        status.omega = d.velocity.omega;
                        status.state = format!("navigate → node {}", d.subgoal.node);
                    }
                }
            }
        }
        status.latency_ms = t0.elapsed().as_secs_f64() * 1e3;
        on_status(&status);
        if s.stop == NodeStop::Goal {
            break;
        }
        ticker.advance(Instant::now());
    }
    s.skipped_ticks = ticker.skipped();
    s.final_closest_node = nav.closest_node();
    s.step_ms_mean = step_ms_sum / s.navigate_steps.max(1) as f64;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticker_skips_missed_ticks_instead_of_queueing_them() {
        let t0 = Instant::now();
        let p = Duration::from_millis(250);
        let mut t = Ticker::new(p, t0);
        assert_eq!(t.deadline(), t0);
        // On time: the next tick is one period later.
        assert_eq!(t.advance(t0 + Duration::from_millis(10)), 0);
        assert_eq!(t.deadline(), t0 + p);
        // The tick at 250 ms overran to 900 ms: 500 and 750 passed, the next is 1000.
        assert_eq!(t.advance(t0 + Duration::from_millis(900)), 2);
        assert_eq!(t.deadline(), t0 + Duration::from_millis(1000));
        // Ending exactly on a grid point skips it too (it is no longer ahead).
        assert_eq!(t.advance(t0 + Duration::from_millis(1250)), 1);
        assert_eq!(t.deadline(), t0 + Duration::from_millis(1500));
        assert_eq!(t.skipped(), 3);
    }

    #[test]
    fn status_line_says_n_a_without_a_distance() {
        let s = Status {
            tick: 3,
            state: "warm-up 3/5".into(),
            closest_node: 0,
            goal_node: 9,
            distance: None,
            v: 0.0,
            omega: 0.0,
            latency_ms: 1.5,
            skipped: 0,
        };
        let line = s.to_string();
        assert!(
            line.contains("dist    n/a") && line.contains("warm-up 3/5"),
            "{line}"
        );
    }
}
