//! `vista-ros2`: VISTA as a ROS 2 node, in pure Rust, over Zenoh in rmw_zenoh's format.
//!
//! - `navigate --topomap DIR --checkpoint model.safetensors`: subscribes to the camera and the
//!   odometry, runs Algorithm 1 at f_ctrl over the map, and publishes `/cmd_vel`, `/waypoint`
//!   and `/topoplan/reached_goal`, with a status line per tick; zero velocity at start, on stale
//!   sensors, at the goal, on an error and on Ctrl-C. `--scripted` drives along the map's
//!   recorded node poses instead of a model, to check a robot's wiring.
//! - `record --out DIR --every-meters M`: records a map from the live camera and odometry while
//!   the robot is driven (like the authors' `create_topomap`).
//!
//! The Zenoh session lives in the `vista-zenoh` bridge process (see the README's ROS 2 section);
//! by default it connects to the rmw_zenoh router on tcp/127.0.0.1:7447.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use vista::backend::Backend;
use vista::data::frames::FrameSpec;
use vista::eval::load_checkpoint;
use vista::nav::topomap::{Topomap, TopomapMeta, TOPOMAP_META};
use vista::nav::{NavArgs, NavConfig, Navigator, VistaPredictor};
use vista::ros2::args::{seconds, TopicArgs, ZenohArgs};
use vista::ros2::bridge::Bridge;
use vista::ros2::node::{install_shutdown_handler, run_node, NodeOptions, NodePredictor};
use vista::ros2::record::{record_topomap, RecordOptions};
use vista::ros2::scripted::PathPredictor;

#[derive(Parser)]
#[command(
    name = "vista-ros2",
    about = "VISTA navigation node for ROS 2 robots (Zenoh, rmw_zenoh format)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Navigate a topological map (Algorithm 1) and command the robot.
    Navigate(NavigateArgs),
    /// Record a topological map while the robot is driven.
    Record(RecordArgs),
}

#[derive(clap::Args)]
struct NavigateArgs {
    /// Topological map folder (0.jpg, 1.jpg, …).
    #[arg(long)]
    topomap: PathBuf,
    /// Exported model.safetensors.
    #[arg(
        long,
        required_unless_present = "scripted",
        conflicts_with = "scripted"
    )]
    checkpoint: Option<PathBuf>,
    /// No model: follow the map's recorded node poses (topomap.json) by odometry. For checking
    /// a robot's topics and the node's safety stops, not for deployment.
    #[arg(long)]
    scripted: bool,
    #[arg(long, default_value = "flex")]
    backend: Backend,
    #[command(flatten)]
    nav: NavArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    topics: TopicArgs,
    /// Stop the robot when the newest camera frame is older than this, seconds (also how long
    /// a command may stand on a tick without a new frame).
    #[arg(long, default_value_t = 0.5)]
    camera_timeout: f64,
    /// Stop the robot when the newest odometry is older than this, seconds.
    #[arg(long, default_value_t = 0.5)]
    odom_timeout: f64,
    /// Stop after this many control ticks.
    #[arg(long)]
    max_ticks: Option<u64>,
    /// ROS node name.
    #[arg(long, default_value = "vista_navigate")]
    node_name: String,
    /// Run the decoder's linear layers in int8 (AVX-512 VNNI).
    #[arg(long)]
    int8: bool,
}

#[derive(clap::Args)]
struct RecordArgs {
    /// Map folder to write.
    #[arg(long)]
    out: PathBuf,
    /// A node every M metres of odometry path.
    #[arg(long, default_value_t = 0.5)]
    every_meters: f64,
    /// Replace an existing map in --out.
    #[arg(long)]
    overwrite: bool,
    /// Stop after this many seconds (default: Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    topics: TopicArgs,
    #[arg(long, default_value = "vista_record")]
    node_name: String,
}

/// The paper model's k and ℓ, for the scripted predictor.
const SCRIPTED_CONTEXT: usize = 5;
const SCRIPTED_HORIZON: usize = 5;

fn drive<P: NodePredictor>(
    a: &NavigateArgs,
    config: NavConfig,
    predictor: P,
    frames: FrameSpec,
) -> Result<()> {
    let mut nav = Navigator::new(predictor, config)?;
    let topics = a.topics.topics();
    let opts = NodeOptions {
        camera_kind: topics.camera_kind,
        frames,
        camera_timeout: seconds("--camera-timeout", a.camera_timeout)?,
        odom_timeout: seconds("--odom-timeout", a.odom_timeout)?,
        max_ticks: a.max_ticks,
    };
    let shutdown = install_shutdown_handler();
    let cfg = a
        .zenoh
        .bridge_config(&a.node_name, topics.publishers(), topics.subscribers())?;
    let mut bridge = Bridge::spawn(cfg)?;
    eprintln!(
        "{}: navigating {} nodes to node {} at {} Hz, v_max {} m/s (φ = {:.3} m); zenoh id {}",
        a.node_name,
        nav.predictor().num_nodes(),
        nav.goal_node(),
        nav.config().control_rate,
        nav.config().max_linear_velocity,
        nav.config().step_size(),
        bridge.zenoh_id()
    );
    let summary = run_node(&mut bridge, &mut nav, &opts, shutdown, |s| {
        vista::ros2::node::log(format_args!("{s}"))
    })?;
    bridge.close(std::time::Duration::from_secs(3))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn navigate(a: NavigateArgs) -> Result<()> {
    let config = a.nav.resolve()?;
    let map = Topomap::open(&a.topomap)?;
    if a.scripted {
        let path = a.topomap.join(TOPOMAP_META);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("--scripted reads the node poses in {}", path.display()))?;
        let meta: TopomapMeta =
            serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
        anyhow::ensure!(
            meta.poses.len() == map.len(),
            "{}: {} poses for {} node images",
            path.display(),
            meta.poses.len(),
            map.len()
        );
        let step = config.step_size() as f64;
        let nodes = meta.poses.iter().map(|p| [p[0], p[1]]).collect();
        let predictor = PathPredictor::new(nodes, step, SCRIPTED_CONTEXT, SCRIPTED_HORIZON)?;
        let frames = FrameSpec {
            size: [96, 96],
            crop_aspect: None,
        };
        return drive(&a, config, predictor, frames);
    }
    let checkpoint = a.checkpoint.as_ref().expect("clap requires --checkpoint");
    let device = a.backend.device().map_err(anyhow::Error::msg)?;
    let (model, model_cfg, frames) = load_checkpoint(checkpoint, &device)?;
    let images = map.load_images(&frames)?;
    let mut predictor = VistaPredictor::new(model, &model_cfg, images, device)?.with_int8(a.int8);
    predictor.precompute_map()?;
    drive(&a, config, predictor, frames)
}

fn record(a: RecordArgs) -> Result<()> {
    let topics = a.topics.topics();
    let opts = RecordOptions {
        out: a.out.clone(),
        camera_kind: topics.camera_kind,
        every_m: a.every_meters,
        overwrite: a.overwrite,
        duration: a.duration.map(|d| seconds("--duration", d)).transpose()?,
        odom_timeout: std::time::Duration::from_millis(500),
    };
    let shutdown = install_shutdown_handler();
    // The recorder only listens: it never commands the robot.
    let cfg = a
        .zenoh
        .bridge_config(&a.node_name, vec![], topics.subscribers())?;
    let mut bridge = Bridge::spawn(cfg)?;
    let meta = record_topomap(&mut bridge, &opts, shutdown, |n, p| {
        eprintln!("node {n} at ({:.2}, {:.2}, yaw {:.2})", p.x, p.y, p.yaw)
    })?;
    bridge.close(std::time::Duration::from_secs(3))?;
    eprintln!("wrote {} nodes to {}", meta.frames.len(), a.out.display());
    Ok(())
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    let result = match Cli::parse().cmd {
        Cmd::Navigate(a) => navigate(a),
        Cmd::Record(a) => record(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
