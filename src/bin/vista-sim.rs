//! `vista-sim`: the paper's deployment experiments in closed loop in the simulated world.
//!
//! `vista-sim --checkpoint vista=runs/sim_vista/model.safetensors --scenario sharp_turn --trials 3`
//! builds the scenario's world and its topological map (one recorded drive, a node every 0.5 m,
//! written as `vista-navigate --topomap-from` writes it) under `--out`, drives every contender in
//! the paper's cells A–E (`--grid` for all of {4, 2, 1} Hz × {0.4, 0.2, 0.1} m/s), prints the
//! tables (success / collision per cell, outcomes, path length, PTN), and writes
//! `<out>/results.json` and one `<out>/<scenario>.png` per scenario. `--oracle` (and
//! `--misjudged F`) add the ground-truth predictors that check the harness itself.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

use vista::backend::Backend;
use vista::eval::closed_loop::ablation::Ablation;
use vista::eval::closed_loop::bench::{
    camera_hfov_deg, run_contender, trained_hfov_deg, Contender, ContenderKind, ContenderRun,
    ScenarioReport,
};
use vista::eval::closed_loop::figure::{write_figure, Series};
use vista::eval::closed_loop::{build_map, Cell, TrialOptions};
use vista::nav::{Averaged, NavConfig};
use vista::sim::{Camera, Noise, RobotParams, Scenario, ScenarioKind, DEFAULT_HFOV_DEG};

#[derive(Parser)]
#[command(
    name = "vista-sim",
    about = "Closed-loop navigation benchmark in the simulated world (the paper's deployment experiments)",
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<SimCmd>,

    /// A model to drive: NAME=PATH or PATH (an exported model.safetensors); repeatable.
    #[arg(long)]
    checkpoint: Vec<String>,
    /// Models that drive as one, their distances and waypoints averaged:
    /// NAME=PATH,PATH,… (e.g. one recipe's training seeds); repeatable.
    #[arg(long)]
    ensemble: Vec<String>,
    /// The same, averaging only the distances: all members localize, the first one steers.
    #[arg(long)]
    ensemble_distance: Vec<String>,
    /// Also drive the ground-truth predictor (checks the harness; needs no model).
    #[arg(long)]
    oracle: bool,
    /// Also drive the ground-truth route at F × the deploy step (e.g. 3 or 0.333); repeatable.
    #[arg(long)]
    misjudged: Vec<f64>,
    /// Also drive each checkpoint with half of its answer from the ground truth:
    /// oracle-distance (localization) or oracle-waypoints (steering); repeatable. Tells which
    /// half a failing model gets wrong.
    #[arg(long)]
    ablate: Vec<Ablation>,
    /// sharp_turn, rooms, loop, door_closed, or all; repeatable.
    #[arg(long, required = true)]
    scenario: Vec<String>,
    /// World seed of the scenarios (evaluation worlds: keep them out of training).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Trials per cell; each starts from a seeded jitter of the start pose.
    #[arg(long, default_value_t = 3)]
    trials: usize,
    /// Cells to run by name (A–E, or grid names like v0.2f2); default the paper's A–E.
    #[arg(long, value_delimiter = ',')]
    cells: Vec<String>,
    /// Run the full 3 × 3 grid of rates {4, 2, 1} Hz and speeds {0.4, 0.2, 0.1} m/s.
    #[arg(long, conflicts_with = "cells")]
    grid: bool,
    /// Output folder: maps, results.json, one PNG per scenario.
    #[arg(long, default_value = "sim_out")]
    out: PathBuf,
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// Deployment parameters (TOML, fields of NavConfig: radius, close_threshold, waypoint_index,
    /// max_angular_velocity, one_step_waypoint); v_max and f_ctrl come from the cells.
    #[arg(long)]
    nav_config: Option<PathBuf>,
    /// Camera image size (the training data's: 160×120).
    #[arg(long, default_value_t = 160)]
    width: u32,
    #[arg(long, default_value_t = 120)]
    height: u32,
    /// Camera horizontal field of view, degrees; default the one the checkpoints were trained
    /// on (`data.synth_hfov_deg` in their training config), else 90.
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// A map node every M metres of the recorded drive.
    #[arg(long, default_value_t = 0.5)]
    every_meters: f64,
    /// Success radius around the goal, metres (the paper's 2 m).
    #[arg(long, default_value_t = 2.0)]
    success_radius: f64,
    /// Timeout = F × reference length / v_max.
    #[arg(long, default_value_t = 3.0)]
    timeout_factor: f64,
    /// Robot radius, metres.
    #[arg(long, default_value_t = 0.2)]
    robot_radius: f64,
    /// Relative odometry error per control period (linear and angular), e.g. 0.05.
    #[arg(long, default_value_t = 0.0)]
    odometry_noise: f64,
    /// Relative actuation error per control period (linear and angular).
    #[arg(long, default_value_t = 0.0)]
    actuation_noise: f64,
    /// Actuation latency, seconds.
    #[arg(long, default_value_t = 0.0)]
    latency: f64,
    /// Feed rendered pixels instead of JPEG-compressed frames (the map and training data are JPEG).
    #[arg(long)]
    raw_frames: bool,
    /// Run the checkpoints' decoder linear layers in int8 (AVX-512 VNNI).
    #[arg(long)]
    int8: bool,
    /// Classifier-free guidance of the checkpoints' waypoints: u + s·(w − u), u the goal-free
    /// waypoints (needs checkpoints trained with model.goal_mask_prob > 0); 1 = none.
    #[arg(long, default_value_t = 1.0)]
    guidance: f64,
    /// Also write every navigator step into results.json (`tick_log` per trial: true pose,
    /// nearest node, belief, each candidate's distance and waypoint, command), to see where
    /// and why a model goes wrong.
    #[arg(long)]
    tick_log: bool,
}

#[derive(clap::Subcommand)]
enum SimCmd {
    /// Write a scenario's recorded drive and its topological map (for a node under test).
    Map(MapArgs),
    /// Be a ROS 2 robot: publish camera and odometry in real time, drive under /cmd_vel.
    Robot(Box<RobotArgs>),
    /// Pretrain a VISTA config's encoder on views of the training worlds (the stand-in for
    /// DINOv3's weights) and write it as a Hugging Face folder for `--init-encoder`.
    PretrainEncoder(PretrainArgs),
    /// DAgger: drive a checkpoint once in each training route world of a preset and write the
    /// expert's way back onto the route from poses it reached, as one more dataset.
    Dagger(DaggerArgs),
}

#[derive(clap::Args)]
struct DaggerArgs {
    /// The model to drive (an exported model.safetensors).
    #[arg(long)]
    checkpoint: PathBuf,
    /// The synthetic preset whose route worlds are driven (its training worlds).
    #[arg(long, default_value = "sim")]
    preset: vista::data::synth::Preset,
    /// Data root the dataset goes into (its data_config.toml gains the entry).
    #[arg(long)]
    root: PathBuf,
    /// Dataset name.
    #[arg(long, default_value = "sim_dagger")]
    name: String,
    /// The cell the model drives in, and the expert's speed and rate (A–E or a grid name).
    #[arg(long, default_value = "A")]
    cell: String,
    /// Expert drives per world.
    #[arg(long, default_value_t = 4)]
    starts: usize,
    /// The model's poses kept before each expert drive.
    #[arg(long, default_value_t = 8)]
    prefix: usize,
    /// Start only in the last T ticks of trials that failed (none from successes).
    #[arg(long)]
    tail_ticks: Option<usize>,
    /// At most this many expert frames per drive.
    #[arg(long, default_value_t = 120)]
    frames: usize,
    /// Only the first N worlds (all by default).
    #[arg(long)]
    worlds: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "flex")]
    backend: Backend,
}

#[derive(clap::Args)]
struct PretrainArgs {
    /// The VISTA training config whose `model.encoder`, image size, crop and data preset are used.
    #[arg(long)]
    config: PathBuf,
    /// Output folder (config.json, model.safetensors, pretrain.json).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 24576)]
    images: usize,
    #[arg(long, default_value_t = 1024)]
    val_images: usize,
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Depth labels per view.
    #[arg(long, default_value_t = 16)]
    columns: usize,
    /// Weight of the colour-layout loss against the depth loss; 0 = depth alone (the committed
    /// encoder's recipe). 10 balances the two (README "Closed-loop benchmark": not better).
    #[arg(long, default_value_t = 0.0)]
    colour_weight: f64,
    /// Weight of the view-pair loss (where a second view's camera stands and looks, from both
    /// views); 0 = single views. With pairs, `--images` counts pairs and a step encodes
    /// 2 × `--batch` views.
    #[arg(long, default_value_t = 0.0)]
    pair_weight: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "flex")]
    backend: Backend,
}

#[derive(clap::Args)]
struct MapArgs {
    /// sharp_turn, rooms, loop or door_closed.
    #[arg(long)]
    scenario: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder: `run/` (the drive) and `topomap/` (the map).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0.5)]
    every_meters: f64,
    #[arg(long, default_value_t = 160)]
    width: u32,
    #[arg(long, default_value_t = 120)]
    height: u32,
    /// Camera horizontal field of view, degrees (the model's training camera).
    #[arg(long, default_value_t = DEFAULT_HFOV_DEG)]
    hfov_deg: f64,
}

#[derive(clap::Args)]
struct RobotArgs {
    /// sharp_turn, rooms, loop or door_closed (doors stay open).
    #[arg(long)]
    scenario: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start-pose jitter of this trial index (0: the route's start).
    #[arg(long, default_value_t = 0)]
    trial: usize,
    /// The map the node navigates (`vista-sim map`'s `topomap/`): its goal node's pose is the
    /// goal the run is judged against (with --autodrive: the route's end).
    #[arg(long, required_unless_present = "autodrive")]
    topomap: Option<PathBuf>,
    /// Goal node (−1 = last), as the node is told.
    #[arg(long, default_value_t = -1, allow_hyphen_values = true)]
    goal_node: i64,
    #[arg(long, default_value_t = 160)]
    width: u32,
    #[arg(long, default_value_t = 120)]
    height: u32,
    /// Camera horizontal field of view, degrees (the model's training camera).
    #[arg(long, default_value_t = DEFAULT_HFOV_DEG)]
    hfov_deg: f64,
    /// JPEG quality of a compressed camera.
    #[arg(long, default_value_t = 90)]
    jpeg_quality: u8,
    #[arg(long, default_value_t = 10.0)]
    camera_rate: f64,
    /// Odometry rate, also the real-time step of the kinematics.
    #[arg(long, default_value_t = 50.0)]
    odom_rate: f64,
    /// End the run after this many seconds.
    #[arg(long, default_value_t = 120.0)]
    timeout: f64,
    /// Success radius around the goal, metres.
    #[arg(long, default_value_t = 2.0)]
    success_radius: f64,
    /// Keep running this long after the node reports the goal.
    #[arg(long, default_value_t = 1.0)]
    linger: f64,
    /// Silence the camera after this many seconds (to test a node's safety stop).
    #[arg(long)]
    camera_stops_after: Option<f64>,
    /// Silence the odometry after this many seconds.
    #[arg(long)]
    odom_stops_after: Option<f64>,
    #[arg(long, default_value_t = 0.2)]
    robot_radius: f64,
    /// Make the odometry jump: `AT_S,DX_M` adds DX metres to x from AT seconds on (a reset,
    /// to test a node's error path).
    #[arg(long, value_delimiter = ',')]
    odom_jump: Vec<f64>,
    /// End the run once commands have arrived and then none for this many seconds.
    #[arg(long)]
    exit_when_idle: Option<f64>,
    /// Drive the scenario's recorded route in real time, ignoring /cmd_vel (a teleoperated
    /// drive, for recording a map with `vista-ros2 record`); no map or goal node needed.
    #[arg(long)]
    autodrive: bool,
    /// Write the run's report (outcome, pose, every command received) as JSON here too.
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(flatten)]
    zenoh: vista::ros2::args::ZenohArgs,
    #[command(flatten)]
    topics: vista::ros2::args::TopicArgs,
}

fn scenario_kind(name: &str) -> Result<ScenarioKind> {
    name.parse()
        .map_err(|e: String| anyhow::anyhow!("--scenario: {e}"))
}

fn write_map(a: MapArgs) -> Result<()> {
    let scenario = Scenario::new(scenario_kind(&a.scenario)?, a.seed)?;
    let camera = Camera {
        width: a.width,
        height: a.height,
        hfov: a.hfov_deg.to_radians(),
    };
    let map = build_map(&scenario, &camera, &a.out, a.every_meters, 90)?;
    println!(
        "wrote {} nodes to {} (reference {:.1} m)",
        map.len(),
        map.dir.display(),
        scenario.reference_length()
    );
    Ok(())
}

fn robot(a: RobotArgs) -> Result<()> {
    use vista::nav::topomap::{TopomapMeta, TOPOMAP_META};
    use vista::ros2::sim_robot::{robot_topics, run_sim_robot, SimRobotOptions};
    let scenario = Scenario::new(scenario_kind(&a.scenario)?, a.seed)?;
    let (g, goal_index) = match &a.topomap {
        Some(dir) => {
            let meta_path = dir.join(TOPOMAP_META);
            let text = std::fs::read_to_string(&meta_path)
                .with_context(|| format!("reading {}", meta_path.display()))?;
            let meta: TopomapMeta =
                serde_json::from_str(&text).with_context(|| format!("{}", meta_path.display()))?;
            let goal_index = vista::nav::NavConfig {
                goal_node: a.goal_node,
                ..Default::default()
            }
            .resolve_goal(meta.poses.len())?;
            (meta.poses[goal_index], goal_index as i64)
        }
        None => {
            let end = scenario
                .recording
                .last()
                .context("the scenario has no recording")?;
            ([end.x, end.y, end.yaw], -1)
        }
    };
    let t = a.topics.topics();
    let (pubs, subs) = robot_topics(&t);
    let cfg = a.zenoh.bridge_config("vista_sim_robot", pubs, subs)?;
    let opts = SimRobotOptions {
        robot: RobotParams {
            radius: a.robot_radius,
            ..RobotParams::default()
        },
        camera: Camera {
            width: a.width,
            height: a.height,
            hfov: a.hfov_deg.to_radians(),
        },
        camera_kind: t.camera_kind,
        jpeg_quality: a.jpeg_quality,
        camera_rate_hz: a.camera_rate,
        odom_rate_hz: a.odom_rate,
        goal: [g[0], g[1]],
        success_radius_m: a.success_radius,
        timeout_s: a.timeout,
        linger_s: a.linger,
        camera_stops_after_s: a.camera_stops_after,
        odom_stops_after_s: a.odom_stops_after,
        odom_jump: match a.odom_jump[..] {
            [] => None,
            [at, dx] => Some((at, dx)),
            _ => bail!("--odom-jump takes AT_S,DX_M"),
        },
        exit_when_idle_s: a.exit_when_idle,
        autodrive: a
            .autodrive
            .then(|| (scenario.recording.clone(), scenario.drive.rate_hz)),
    };
    opts.robot.validate()?;
    opts.camera.validate()?;
    let mut bridge = vista::ros2::bridge::Bridge::spawn(cfg)?;
    eprintln!(
        "sim robot: {} (seed {}), goal node {goal_index} at ({:.2}, {:.2}); zenoh id {}",
        scenario.kind,
        a.seed,
        g[0],
        g[1],
        bridge.zenoh_id()
    );
    let start = scenario.start_for_trial(a.trial, a.robot_radius);
    let seed = vista::rng::mix64(scenario.seed ^ ((a.trial as u64) << 32));
    let report = run_sim_robot(&mut bridge, &scenario.world, start, seed, &opts)?;
    bridge.close(std::time::Duration::from_secs(3))?;
    let json = serde_json::to_string(&report)?;
    if let Some(p) = &a.report {
        std::fs::write(p, &json).with_context(|| format!("writing {}", p.display()))?;
    }
    eprintln!(
        "sim robot: {:?} after {:.1} s, {:.2} m from the goal, {:.1} m driven, {} commands",
        report.stop,
        report.time_s,
        report.distance_to_goal_m,
        report.path_length_m,
        report.commands.len()
    );
    println!("{json}");
    Ok(())
}

fn cells(cli: &Cli) -> Result<Vec<Cell>> {
    if cli.grid {
        return Ok(Cell::grid());
    }
    if cli.cells.is_empty() {
        return Ok(Cell::paper());
    }
    let known = Cell::grid();
    cli.cells
        .iter()
        .map(|n| {
            known
                .iter()
                .find(|c| c.name == *n)
                .cloned()
                .with_context(|| {
                    format!(
                        "--cells: unknown cell {n:?} (known: {})",
                        known
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
        })
        .collect()
}

fn scenarios(cli: &Cli) -> Result<Vec<ScenarioKind>> {
    let mut out = vec![];
    for s in &cli.scenario {
        if s == "all" {
            out.extend(ScenarioKind::ALL);
        } else {
            out.push(
                s.parse()
                    .map_err(|e: String| anyhow::anyhow!("--scenario: {e}"))?,
            );
        }
    }
    out.dedup();
    Ok(out)
}

fn options(cli: &Cli, hfov_deg: f64) -> Result<TrialOptions> {
    let nav = match &cli.nav_config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<NavConfig>(&text).with_context(|| format!("{}", p.display()))?
        }
        None => NavConfig::default(),
    };
    let noise = |v: f64| Noise {
        linear: v,
        angular: v,
    };
    let opts = TrialOptions {
        nav,
        robot: RobotParams {
            radius: cli.robot_radius,
            actuation_noise: noise(cli.actuation_noise),
            odometry_noise: noise(cli.odometry_noise),
            latency_s: cli.latency,
            ..RobotParams::default()
        },
        camera: Camera {
            width: cli.width,
            height: cli.height,
            hfov: hfov_deg.to_radians(),
        },
        jpeg_quality: (!cli.raw_frames).then_some(90),
        success_radius_m: cli.success_radius,
        timeout_factor: cli.timeout_factor,
        int8: cli.int8,
        guidance: cli.guidance,
        keep_ticks: cli.tick_log,
        ..TrialOptions::default()
    };
    opts.validate()?;
    Ok(opts)
}

fn run(cli: Cli) -> Result<()> {
    let mut contenders: Vec<Contender> = cli
        .checkpoint
        .iter()
        .map(|c| Contender::checkpoint(c))
        .collect::<Result<_>>()?;
    let ablated: Vec<Contender> = contenders
        .iter()
        .flat_map(|c| {
            cli.ablate.iter().filter_map(move |&a| match &c.kind {
                ContenderKind::Checkpoint(p) => Some(Contender {
                    name: format!("{}+{}", c.name, a.name()),
                    kind: ContenderKind::Ablated(p.clone(), a),
                }),
                _ => None,
            })
        })
        .collect();
    if !cli.ablate.is_empty() && ablated.is_empty() {
        bail!("--ablate needs a --checkpoint to ablate");
    }
    contenders.extend(ablated);
    for e in &cli.ensemble {
        contenders.push(Contender::ensemble(e, Averaged::Both)?);
    }
    for e in &cli.ensemble_distance {
        contenders.push(Contender::ensemble(e, Averaged::Distances)?);
    }
    if cli.oracle {
        contenders.push(Contender {
            name: "oracle".into(),
            kind: ContenderKind::Oracle,
        });
    }
    for &f in &cli.misjudged {
        if !(f.is_finite() && f > 0.0) {
            bail!("--misjudged {f}: the step factor must be positive");
        }
        contenders.push(Contender {
            name: format!("misjudged_x{f}"),
            kind: ContenderKind::Misjudged(f),
        });
    }
    if contenders.is_empty() {
        bail!(
            "nothing to drive: give --checkpoint NAME=PATH (repeatable), --ensemble, --oracle or \
             --misjudged F"
        );
    }
    if cli.trials == 0 {
        bail!("--trials must be ≥ 1");
    }
    let cells = cells(&cli)?;
    let kinds = scenarios(&cli)?;
    let opts = options(&cli, camera_hfov_deg(&contenders, cli.hfov_deg)?)?;
    let device = cli.backend.device().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&cli.out).with_context(|| format!("creating {}", cli.out.display()))?;

    let total = (kinds.len() * contenders.len() * cells.len() * cli.trials) as u64;
    let bar = if std::io::stderr().is_terminal() {
        let b = ProgressBar::new(total);
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{bar:30}] {pos}/{len} trials  {msg}  ETA {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let say = |s: &str| {
        if bar.is_hidden() {
            eprintln!("{s}");
        } else {
            bar.println(s);
        }
    };
    let mut reports = vec![];
    for kind in kinds {
        let scenario = Scenario::new(kind, cli.seed)?;
        let dir = cli.out.join(format!("{}_seed{}", kind.name(), cli.seed));
        let map = build_map(&scenario, &opts.camera, &dir, cli.every_meters, 90)?;
        say(&format!(
            "{kind} (seed {}): reference {:.1} m ({} lap(s)), map of {} nodes in {} ({:.0}° camera)",
            cli.seed,
            scenario.reference_length(),
            scenario.laps,
            map.len(),
            map.dir.display(),
            opts.camera.hfov.to_degrees()
        ));
        let mut runs = vec![];
        for c in &contenders {
            let results = run_contender(
                c,
                &scenario,
                &map,
                &cells,
                cli.trials,
                &opts,
                &device,
                |t| {
                    bar.inc(1);
                    bar.set_message(format!(
                        "{kind} {} cell {} trial {}",
                        c.name, t.cell, t.trial
                    ));
                    if bar.is_hidden() {
                        eprintln!(
                        "{kind} {} cell {} trial {}: {:?} ({:?}), {:.1} m driven, {:.0} s simulated, {:.1} s wall",
                        c.name,
                        t.cell,
                        t.trial,
                        t.metrics.outcome,
                        t.metrics.stop,
                        t.metrics.path_length_m,
                        t.sim_time_s,
                        t.wall_s
                    );
                    }
                },
            )?;
            runs.push(ContenderRun {
                predictor: c.name.clone(),
                results,
            });
        }
        let report = ScenarioReport::new(&scenario, &map, &cells, &opts.ptn_radii_m, runs);
        let series: Vec<Series> = report
            .runs
            .iter()
            .map(|r| Series {
                name: &r.predictor,
                trials: &r.results,
            })
            .collect();
        let png = cli.out.join(format!("{}.png", kind.name()));
        write_figure(&png, &scenario, &cells, &series)?;
        bar.suspend(|| println!("{}", report.tables()));
        say(&format!("wrote {}", png.display()));
        reports.push(report);
    }
    bar.finish_and_clear();
    let json = cli.out.join("results.json");
    let body = serde_json::json!({
        "seed": cli.seed,
        "trials": cli.trials,
        "success_radius_m": opts.success_radius_m,
        "timeout_factor": opts.timeout_factor,
        "robot": opts.robot,
        "nav": opts.nav,
        "camera_hfov_deg": opts.camera.hfov.to_degrees(),
        "scenarios": reports,
    });
    std::fs::write(&json, serde_json::to_string_pretty(&body)?)
        .with_context(|| format!("writing {}", json.display()))?;
    println!("wrote {}", json.display());
    Ok(())
}

fn dagger(a: DaggerArgs) -> Result<()> {
    use vista::eval::closed_loop::dagger::{collect, DaggerConfig};
    let cell = Cell::grid()
        .into_iter()
        .find(|c| c.name == a.cell)
        .with_context(|| format!("--cell {}: not a cell of the grid (A–E, v0.4f2, …)", a.cell))?;
    let synth_seed = vista::data::synth::SynthArgs::new(&a.root, a.preset).seed;
    let mut worlds = vista::data::synth::route_worlds(a.preset, synth_seed);
    if let Some(n) = a.worlds {
        worlds.truncate(n);
    }
    anyhow::ensure!(
        !worlds.is_empty(),
        "--preset {:?} has no route worlds",
        a.preset
    );
    let cfg = DaggerConfig {
        starts_per_world: a.starts,
        tail_ticks: a.tail_ticks,
        prefix: a.prefix,
        frames: a.frames,
        drive: vista::sim::ScenarioConfig::default().drive,
        jpeg_quality: 90,
        seed: a.seed,
    };
    let device = a.backend.device().map_err(anyhow::Error::msg)?;
    // The model's own camera, which the dataset's frames keep.
    let mut opts = TrialOptions::default();
    opts.camera.hfov = trained_hfov_deg(&a.checkpoint)?
        .unwrap_or(DEFAULT_HFOV_DEG)
        .to_radians();
    let start = std::time::Instant::now();
    let report = collect(
        &a.checkpoint,
        &worlds,
        &cell,
        &opts,
        &cfg,
        &a.root,
        &a.name,
        &device,
        &|l| eprintln!("{l}"),
    )?;
    println!(
        "{} worlds (model: {} successes, {} collisions): {} trajectories, {} frames in {}/{} ({} starts skipped), {:.0} s",
        report.worlds,
        report.successes,
        report.collisions,
        report.trajectories,
        report.frames,
        a.root.display(),
        a.name,
        report.skipped,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn pretrain_encoder(a: PretrainArgs) -> Result<()> {
    use vista::train::pretrain::{pretrain, save, PretrainConfig};
    let tc = vista::train::config::TrainConfig::from_file(&a.config)?;
    let name = tc.data.synth_preset.as_deref().with_context(|| {
        format!(
            "{}: data.synth_preset names the training worlds to render; it is not set",
            a.config.display()
        )
    })?;
    let preset = <vista::data::synth::Preset as clap::ValueEnum>::from_str(name, true)
        .map_err(|e| anyhow::anyhow!("{}: data.synth_preset: {e}", a.config.display()))?;
    // The seed `vista-train` generates the preset's datasets with: the same worlds.
    let synth_seed = vista::data::synth::SynthArgs::new(&tc.data.root, preset).seed;
    let cfg = PretrainConfig {
        encoder: tc.model.encoder.clone(),
        image_size: tc.model.image_size,
        crop_aspect: tc.data.loader.crop_aspect,
        images: a.images,
        val_images: a.val_images,
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        warmup_steps: (a.steps / 20).max(1),
        columns: a.columns,
        colour_weight: a.colour_weight,
        pair_weight: a.pair_weight,
        pair_d_model: tc.model.d_model,
        pair_max_shift: tc.model.goal_fusion_max_shift,
        seed: a.seed,
    };
    let (_, mut cam) = vista::data::synth::preset_specs(preset);
    if let Some(deg) = tc.data.synth_hfov_deg {
        cam.hfov = deg.to_radians();
    }
    let worlds = vista::data::synth::preset_worlds(preset, synth_seed)?;
    let device = a.backend.device().map_err(anyhow::Error::msg)?;
    let (encoder, pair, report) = pretrain(&cfg, &worlds, &cam, &device, &mut |l| println!("{l}"))?;
    save(&encoder, pair.as_ref(), &report, &a.out)?;
    let colour = match (
        report.val_colour_mse_start,
        report.val_colour_mse_end,
        report.val_colour_label_variance,
    ) {
        (Some(s), Some(e), Some(v)) => {
            format!("; colour-layout MSE {s:.5} → {e:.5}, label variance {v:.5}")
        }
        _ => String::new(),
    };
    let pair = match (
        report.val_pair_mse_start,
        report.val_pair_mse_end,
        report.val_pair_label_variance,
        report.val_bearing_error_deg_start,
        report.val_bearing_error_deg_end,
        report.val_bearing_error_deg_ahead,
    ) {
        (Some(s), Some(e), Some(v), Some(bs), Some(be), Some(ahead)) => format!(
            "; pair MSE {s:.4} → {e:.4}, label variance {v:.4}; bearing error {bs:.1}° → \
             {be:.1}° (straight ahead {ahead:.1}°)"
        ),
        _ => String::new(),
    };
    println!(
        "wrote {} ({:.0} s; held-out log-depth MSE {:.4} → {:.4}, label variance {:.4}{colour}{pair})",
        a.out.display(),
        report.seconds,
        report.val_mse_start,
        report.val_mse_end,
        report.val_label_variance
    );
    Ok(())
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    let cli = Cli::parse();
    let result = match cli.cmd {
        Some(SimCmd::Map(a)) => write_map(a),
        Some(SimCmd::Robot(a)) => robot(*a),
        Some(SimCmd::PretrainEncoder(a)) => pretrain_encoder(a),
        Some(SimCmd::Dagger(a)) => dagger(a),
        None => run(cli),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
