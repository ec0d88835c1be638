//! `vista-navigate`: topological navigation (paper Algorithm 1) offline, on a recorded run.
//!
//! - `--topomap DIR --replay RUN --checkpoint model.safetensors`: feeds the run's frames and
//!   odometry, one per control step, to the navigator over the map in DIR and writes one JSON
//!   line per replayed frame (closest node, window, distances, chosen waypoint in metres,
//!   commanded v and ω, latency) to `--out` or stdout; a summary goes to stderr.
//! - `--topomap-from RUN --every-meters M` (or `--every-seconds S --rate HZ`) first builds the
//!   map in `--topomap DIR` from a recorded run; without `--replay` that is all it does.
//!
//! A map is a folder of node images `0.jpg … (N−1).jpg` (see `vista::nav::topomap`); a run is a
//! GNM trajectory folder (`0.jpg …` + `traj_data.pkl`), recorded at the control rate or brought
//! to it with `--frame-step`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Parser;

use vista::backend::Backend;
use vista::eval::load_checkpoint;
use vista::nav::replay::{load_run, replay, ReplayOptions};
use vista::nav::topomap::{build_topomap, NodeRule, Topomap};
use vista::nav::{NavArgs, Navigator, VistaPredictor};

#[derive(Parser)]
#[command(
    name = "vista-navigate",
    about = "Replay a recorded run against a topological map with VISTA (Algorithm 1)"
)]
struct Cli {
    /// Topological map folder (node images 0.jpg, 1.jpg, …); written by --topomap-from.
    #[arg(long)]
    topomap: PathBuf,
    /// Recorded run to replay (GNM trajectory folder).
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Exported model.safetensors; needed with --replay.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// JSONL output (default stdout).
    #[arg(long)]
    out: Option<PathBuf>,

    /// Build the map from this recorded run first.
    #[arg(long)]
    topomap_from: Option<PathBuf>,
    /// A node every M metres travelled (odometry path length).
    #[arg(long, conflicts_with = "every_seconds")]
    every_meters: Option<f64>,
    /// A node every S seconds (needs --rate).
    #[arg(long, requires = "rate")]
    every_seconds: Option<f64>,
    /// Frame rate of the run --topomap-from reads, Hz.
    #[arg(long)]
    rate: Option<f64>,
    /// Replace an existing map in --topomap.
    #[arg(long)]
    overwrite: bool,

    #[command(flatten)]
    nav: NavArgs,

    /// Replay every n-th frame of the run (to match the control rate).
    #[arg(long, default_value_t = 1)]
    frame_step: usize,
    /// Replay at most this many frames.
    #[arg(long)]
    max_frames: Option<usize>,
    /// Stop when the goal is reached (default: keep logging `arrived` lines).
    #[arg(long)]
    stop_at_goal: bool,
    /// Encode map nodes on first use instead of all at start-up.
    #[arg(long)]
    lazy_map: bool,
    /// Run the decoder's linear layers in int8 (AVX-512 VNNI; about 0.7× the f32 step time
    /// of the paper-size model, at the error the navigate bench measures).
    #[arg(long)]
    int8: bool,
    /// Classifier-free guidance of the waypoints, u + s·(w − u) with u the goal-free ones
    /// (a checkpoint trained with model.goal_mask_prob > 0); 1 = none.
    #[arg(long, default_value_t = 1.0)]
    guidance: f64,
}

fn run(cli: Cli) -> Result<()> {
    if let Some(src) = &cli.topomap_from {
        let rule = match (cli.every_meters, cli.every_seconds, cli.rate) {
            (Some(m), None, _) => NodeRule::EveryMeters(m),
            (None, Some(seconds), Some(rate_hz)) => NodeRule::EverySeconds { seconds, rate_hz },
            _ => bail!("--topomap-from needs --every-meters M or --every-seconds S --rate HZ"),
        };
        let meta = build_topomap(src, &cli.topomap, rule, cli.overwrite)?;
        eprintln!(
            "wrote {} nodes to {} from {} (frames {:?})",
            meta.frames.len(),
            cli.topomap.display(),
            src.display(),
            meta.frames
        );
    } else if cli.every_meters.is_some() || cli.every_seconds.is_some() {
        bail!("--every-meters / --every-seconds need --topomap-from RUN_DIR");
    }
    let Some(run_dir) = &cli.replay else {
        if cli.topomap_from.is_none() {
            bail!("nothing to do: give --replay RUN_DIR (and --checkpoint), or --topomap-from");
        }
        return Ok(());
    };
    let checkpoint = cli
        .checkpoint
        .as_ref()
        .context("--replay needs --checkpoint model.safetensors")?;
    let config = cli.nav.resolve()?;
    let device = cli.backend.device().map_err(anyhow::Error::msg)?;
    let (model, model_cfg, frames) = load_checkpoint(checkpoint, &device)?;
    let map = Topomap::open(&cli.topomap)?;
    let images = map.load_images(&frames)?;
    let run = load_run(run_dir)?;
    let mut predictor = VistaPredictor::new(model, &model_cfg, images, device)?
        .with_int8(cli.int8)
        .with_guidance(cli.guidance)?;
    if !cli.lazy_map {
        let t = Instant::now();
        predictor.precompute_map()?;
        eprintln!(
            "encoded {} map nodes in {:.2} s",
            map.len(),
            t.elapsed().as_secs_f64()
        );
    }
    let mut nav = Navigator::new(predictor, config)?;
    let mut out: Box<dyn Write> = match &cli.out {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => Box::new(std::io::stdout().lock()),
    };
    let opts = ReplayOptions {
        frame_step: cli.frame_step,
        stop_at_goal: cli.stop_at_goal,
        max_frames: cli.max_frames,
    };
    let summary = replay(&mut nav, &run, frames, opts, |rec| {
        serde_json::to_writer(&mut out, rec)?;
        out.write_all(b"\n")?;
        Ok(())
    })?;
    out.flush()?;
    let stats = nav.predictor().stats();
    eprintln!(
        "replayed {} frames ({} navigation steps) of {}: closest node {} of goal {}{}; step latency mean {:.1} ms, median {:.1} ms, max {:.1} ms ({:.1} Hz at the median; control rate {} Hz); encoder: {} frames, {} nodes",
        summary.frames,
        summary.navigate_steps,
        run_dir.display(),
        summary.final_closest_node,
        summary.goal_node,
        match summary.reached_goal_at_step {
            Some(s) => format!(", goal reached at step {s}"),
            None => String::new(),
        },
        summary.latency_mean_ms,
        summary.latency_median_ms,
        summary.latency_max_ms,
        if summary.latency_median_ms > 0.0 { 1e3 / summary.latency_median_ms } else { 0.0 },
        nav.config().control_rate,
        stats.frames_encoded,
        stats.nodes_encoded,
    );
    Ok(())
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
