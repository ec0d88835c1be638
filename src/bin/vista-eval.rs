//! `vista-eval`: offline evaluation of an exported checkpoint.
//!
//! `vista-eval scale-consistency --checkpoint model.safetensors --data ROOT --dataset NAME`
//! prints the paper's Table 1 row (losses at spacing 3, cross-track error of spacings 1, 2, 4
//! against 3) on the curved subset of the dataset's test split; `--json` and `--png` write the
//! full report and a Figure-2-style plot. See `vista::eval::scale_consistency` for the method.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use vista::backend::Backend;
use vista::data::{DataConfig, SampleConfig, DEFAULT_CONFIG_NAME};
use vista::eval::scale_consistency::{table, ScaleConfig};
use vista::eval::{load_checkpoint, plot, run_scale_consistency};

#[derive(Parser)]
#[command(name = "vista-eval", about = "Offline evaluation of VISTA checkpoints")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The paper's offline scale-consistency evaluation (Table 1, Figure 2).
    ScaleConsistency(ScaleArgs),
}

#[derive(clap::Args)]
struct ScaleArgs {
    /// An exported `model.safetensors` (its config travels in the metadata).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Data root (GNM layout).
    #[arg(long)]
    data: PathBuf,
    /// Dataset to evaluate (its test split).
    #[arg(long)]
    dataset: String,
    /// Data config; default <data>/data_config.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Sample rules (TOML, fields of SampleConfig) for the step size φ; default the paper's.
    #[arg(long)]
    sample_config: Option<PathBuf>,
    #[arg(long, default_value = "flex")]
    backend: Backend,
    /// Evaluate at most N curved samples, spread evenly over the subset.
    #[arg(long)]
    max_samples: Option<usize>,
    /// Observation spacings to compare (comma-separated; those the dataset's rate allows).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    spacings: Vec<usize>,
    /// The spacing the others are compared with; its losses are reported.
    #[arg(long, default_value_t = 3)]
    reference: usize,
    /// The goal image is this many frames ahead of the current frame, for every spacing.
    #[arg(long, default_value_t = 20)]
    goal_frames: usize,
    /// Samples per model call.
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Which evaluated sample the PNG shows (0-based; default: the one of median curvature).
    #[arg(long)]
    plot_index: Option<usize>,
    /// Label of the table row.
    #[arg(long, default_value = "VISTA")]
    label: String,
    /// Write the full report (with per-sample errors) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the Figure-2-style plot.
    #[arg(long)]
    png: Option<PathBuf>,
}

fn scale(args: ScaleArgs) -> Result<()> {
    let config_path = args
        .config
        .clone()
        .unwrap_or_else(|| args.data.join(DEFAULT_CONFIG_NAME));
    let data = DataConfig::from_file(&config_path)?;
    let sample = match &args.sample_config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<SampleConfig>(&text).with_context(|| format!("{}", p.display()))?
        }
        None => SampleConfig::default(),
    };
    let device = args.backend.device().map_err(anyhow::Error::msg)?;
    let (model, model_cfg, frames) = load_checkpoint(&args.checkpoint, &device)?;
    let cfg = ScaleConfig {
        crop_aspect: frames.crop_aspect,
        spacings: args.spacings.clone(),
        reference: args.reference,
        goal_frames: args.goal_frames,
        max_samples: args.max_samples,
        batch: args.batch,
        plot_index: args.plot_index,
        ..ScaleConfig::default()
    };
    let report = run_scale_consistency(
        &model,
        &model_cfg,
        &args.data,
        &data,
        &args.dataset,
        &sample,
        &cfg,
        &device,
        |done, total| eprint!("\rsamples {done}/{total}"),
    )?;
    eprintln!();
    for r in &report.refused_spacings {
        eprintln!("left out {r}");
    }
    print!("{}", table(&report, &args.label));
    if let Some(p) = &args.json {
        let mut v = serde_json::to_value(&report)?;
        v["checkpoint"] = serde_json::Value::String(args.checkpoint.display().to_string());
        let text = serde_json::to_string_pretty(&v)?;
        std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &args.png {
        let ex = report
            .example
            .as_ref()
            .context("no example sample to plot")?;
        let title = format!(
            "{} on {} ({} split): paths per spacing",
            args.label, report.dataset, report.split
        );
        plot::write_figure(ex, &title, p)?;
    }
    Ok(())
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::ScaleConsistency(a) => scale(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
