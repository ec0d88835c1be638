//! `vista-data`: look at GNM-format trajectory data the way training will see it.
//!
//! The data config is `<root>/data_config.toml` unless `--config` names one (the repository's
//! `datasets/gnm.toml` describes the five GNM datasets).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use vista::data::check::{self, CheckOptions};
use vista::data::config::{DataConfig, SampleConfig};
use vista::data::sample::{Sample, SampleIndex};
use vista::data::{split, stats, Trajectory, DEFAULT_CONFIG_NAME};

#[derive(Parser)]
#[command(
    name = "vista-data",
    about = "Check, summarize, split and sample GNM trajectory data"
)]
struct Cli {
    /// Data config (TOML with [datasets.<name>] tables); default <root>/data_config.toml.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Sample rules (TOML, fields of SampleConfig); default the paper's.
    #[arg(long, global = true)]
    sample_config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List every bad trajectory with its reasons; exits 1 if any.
    Check {
        root: PathBuf,
        /// Decode every image fully (default: read headers only).
        #[arg(long)]
        decode: bool,
        #[arg(long)]
        json: bool,
    },
    /// Per dataset: trajectories, hours, rate, step size per spacing, straight/curved speeds.
    Stats {
        root: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// One sample's labels, and optionally a PNG strip of its observations and goal.
    Sample {
        root: PathBuf,
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        traj: String,
        /// Current frame t.
        #[arg(long)]
        time: usize,
        /// Frames between consecutive observations/waypoints.
        #[arg(long)]
        spacing: usize,
        /// Goal offset g in steps of the spacing (default: the farthest goal whose action
        /// counts, max_action_goal − 1, or the farthest inside the trajectory if nearer).
        #[arg(long)]
        goal: Option<usize>,
        #[arg(long)]
        json: bool,
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Generate the synthetic navigation world in this same layout (with its data config).
    Synth(vista::data::synth::SynthArgs),
    /// Convert raw recordings (ROS 1 bags, RECON HDF5) to this layout at any rate.
    #[command(subcommand)]
    Convert(ConvertCommand),
    /// Write seeded train/test splits (80/20) for a dataset.
    Split {
        root: PathBuf,
        #[arg(long)]
        dataset: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 0.8)]
        train_fraction: f64,
        /// Replace existing split files.
        #[arg(long)]
        force: bool,
    },
}

#[derive(Subcommand)]
enum ConvertCommand {
    /// ROS 1 bags (v2.0; uncompressed, bz2 or lz4 chunks): image and odometry topics per
    /// dataset as visualnav-transformer's process_bags.py.
    Rosbag(vista::data::convert::bags::RosbagArgs),
    /// RECON's HDF5 files, every row at RECON's rate, as process_recon.py.
    Recon(vista::data::convert::recon::ReconArgs),
}

/// Print to stdout, returning write errors (a closed pipe, as in `| head`) instead of panicking.
macro_rules! out {
    ($($arg:tt)*) => {
        writeln!(std::io::stdout().lock(), $($arg)*)?
    };
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e)
            if e.downcast_ref::<std::io::Error>().map(|e| e.kind())
                == Some(std::io::ErrorKind::BrokenPipe) =>
        {
            ExitCode::SUCCESS // the reader stopped listening; nothing left to say
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn load_configs(
    cli_config: &Option<PathBuf>,
    sample: &Option<PathBuf>,
    root: &Path,
) -> Result<(DataConfig, SampleConfig)> {
    let path = cli_config
        .clone()
        .unwrap_or_else(|| root.join(DEFAULT_CONFIG_NAME));
    if !path.exists() {
        anyhow::bail!(
            "no data config at {} (pass --config, e.g. datasets/gnm.toml)",
            path.display()
        );
    }
    let data = DataConfig::from_file(&path)?;
    let sample = match sample {
        None => SampleConfig::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| p.display().to_string())?;
            let c: SampleConfig = toml::from_str(&text).with_context(|| p.display().to_string())?;
            c.validate()
                .map_err(|m| anyhow::anyhow!("{}: {m}", p.display()))?;
            c
        }
    };
    Ok((data, sample))
}

fn run(cli: Cli) -> Result<ExitCode> {
    if let Command::Synth(args) = &cli.command {
        out!("{}", vista::data::synth::run(args)?);
        return Ok(ExitCode::SUCCESS);
    }
    if let Command::Convert(c) = &cli.command {
        let summary = match c {
            ConvertCommand::Rosbag(a) => vista::data::convert::bags::convert(a)?,
            ConvertCommand::Recon(a) => vista::data::convert::recon::convert(a)?,
        };
        out!("{summary}");
        return Ok(ExitCode::SUCCESS);
    }
    let root = match &cli.command {
        Command::Synth(args) => args.out.clone(),
        Command::Convert(_) => unreachable!("handled before the data config is read"),
        Command::Check { root, .. }
        | Command::Stats { root, .. }
        | Command::Sample { root, .. }
        | Command::Split { root, .. } => root.clone(),
    };
    let (data, sample_cfg) = load_configs(&cli.config, &cli.sample_config, &root)?;
    match cli.command {
        Command::Check { decode, json, .. } => {
            let opts = CheckOptions {
                decode_images: decode,
            };
            let report = check::check_all(&root, &data, &sample_cfg, opts);
            if json {
                out!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                for d in &report {
                    for e in &d.errors {
                        out!("ERROR {}: {e}", d.dataset);
                    }
                    for w in &d.warnings {
                        out!("WARN {}: {w}", d.dataset);
                    }
                    for t in &d.bad {
                        for p in &t.problems {
                            out!(
                                "BAD {}/{}: {}: {} [{}]",
                                d.dataset,
                                t.name,
                                p.kind.as_str(),
                                p.detail,
                                p.path.display()
                            );
                        }
                    }
                    if !d.backward.is_empty() {
                        let steps: usize = d.backward.iter().map(|b| b.1).sum();
                        let first: Vec<&str> =
                            d.backward.iter().take(3).map(|b| b.0.as_str()).collect();
                        out!(
                            "NOTE {}: {} trajectories move backward ({steps} steps; first: {}{}); {}",
                            d.dataset,
                            d.backward.len(),
                            first.join(", "),
                            if d.backward.len() > 3 { ", …" } else { "" },
                            if sample_cfg.cut_backwards {
                                "samples never span a backward step (cut_backwards)"
                            } else {
                                "cut_backwards is off: samples may span them"
                            }
                        );
                    }
                    out!(
                        "{}: {} trajectories, {} ok ({} frames), {} bad",
                        d.dataset,
                        d.trajectories,
                        d.ok,
                        d.frames_ok,
                        d.bad.len()
                    );
                }
            }
            let clean = report.iter().all(|d| d.is_clean());
            Ok(if clean {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Stats { json, .. } => {
            let (s, notes) = stats::collect(&root, &data, &sample_cfg)?;
            for n in &notes {
                eprintln!("note: {n}");
            }
            for d in &s {
                for w in &d.warnings {
                    eprintln!("warning: {}: {w}", d.dataset);
                }
            }
            if json {
                out!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                write!(std::io::stdout().lock(), "{}", stats::table(&s))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sample {
            dataset,
            traj,
            time,
            spacing,
            goal,
            json,
            png,
            ..
        } => {
            let ds = data.dataset(&dataset).map_err(anyhow::Error::msg)?.clone();
            let dir = root.join(&ds.data_folder).join(&traj);
            let t = Trajectory::load(&dir)?;
            let n = t.len();
            let index = SampleIndex::new(
                sample_cfg.clone(),
                vec![(dataset.clone(), ds.clone(), vec![t])],
            )
            .map_err(anyhow::Error::msg)?;
            let goal = goal.unwrap_or_else(|| {
                (sample_cfg.max_action_goal - 1)
                    .min(index.max_goal_offset(0, time, spacing))
                    .max(1)
            });
            // The index's range: every spacing of the dataset fits (see data::sample).
            let (k, l, s_max) = (sample_cfg.context, sample_cfg.horizon, ds.max_spacing());
            let lo = (k - 1) * s_max;
            let hi = n as isize - ds.end_slack_frames() as isize - (l * s_max) as isize;
            if (time as isize) < lo as isize || time as isize >= hi {
                eprintln!(
                    "note: t = {time} is outside the training range {lo} ≤ t < {hi} (largest spacing {s_max}); frames past the ends are padded"
                );
            }
            let s = index.sample_at(&dataset, &traj, time, spacing, goal)?;
            if json {
                out!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                write!(std::io::stdout().lock(), "{}", describe(&s))?;
            }
            if let Some(path) = png {
                vista::data::strip::sample_strip(&s)?
                    .save(&path)
                    .with_context(|| path.display().to_string())?;
                eprintln!("wrote {}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Split {
            dataset,
            seed,
            train_fraction,
            force,
            ..
        } => {
            let ds = data.dataset(&dataset).map_err(anyhow::Error::msg)?;
            let (train, test) =
                split::write_split(&root, &dataset, ds, seed, train_fraction, force)?;
            out!(
                "{dataset}: {} train, {} test → {}",
                train.len(),
                test.len(),
                root.join(&ds.split_folder).display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Synth(_) | Command::Convert(_) => {
            unreachable!("handled before the data config is read")
        }
    }
}

fn describe(s: &Sample) -> String {
    let row = |v: &[f32; 4]| format!("[{:8.4} {:8.4} {:7.4} {:7.4}]", v[0], v[1], v[2], v[3]);
    let mut out = format!(
        "{}/{}  t={} spacing={} ({:.3} Hz)  goal: g={} frame {}\n",
        s.dataset, s.traj, s.time, s.spacing, s.rate_hz, s.goal_offset, s.goal_frame
    );
    out += &format!("obs frames: {:?}\n", s.obs_frames);
    out += &format!(
        "phi = {:.6} m{}{}\n",
        s.phi,
        if s.phi_guarded {
            "  (stopped-robot guard)"
        } else {
            ""
        },
        if s.padded { "  (padded at an end)" } else { "" }
    );
    out += "history (x/phi, y/phi, cos dyaw, sin dyaw), oldest first:\n";
    for h in &s.history {
        out += &format!("  {}\n", row(h));
    }
    out += "waypoints:\n";
    for w in &s.waypoints {
        out += &format!("  {}\n", row(w));
    }
    out += &format!(
        "goal position: [{:.4} {:.4}]  distance = {:.4}  action_mask = {}\n",
        s.goal_position[0], s.goal_position[1], s.distance, s.action_mask
    );
    out
}
