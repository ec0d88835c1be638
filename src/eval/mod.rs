//! Offline evaluation of exported checkpoints.
//!
//! - [`scale_consistency`]: the paper's Table 1 row (prediction losses at spacing 3, cross-track
//!   error between metric trajectories predicted under spacings 1–4) on the curved subset of a
//!   dataset's test split;
//! - [`plot`]: its Figure 2 (one sample's metric trajectories per spacing) as a PNG;
//! - [`closed_loop`]: the deployment experiments (step-size cells, rooms, loop, closed door) in
//!   the simulated world, with the paper's success / collision / path length / PTN metrics.
//!
//! Evaluation needs a checkpoint, the model and the data; never the trainer.

pub mod closed_loop;
pub mod plot;
pub mod scale_consistency;

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result};
use burn::tensor::Device;

use crate::data::frames::FrameSpec;
use crate::data::{DataConfig, SampleConfig, SampleIndex, Split};
use crate::model::vista::{Vista, VistaConfig};
use scale_consistency::{curved_subset, evaluate, Report, ScaleConfig, Subset};

/// Loads a checkpoint's model, config and input frames (size and crop as in training), naming
/// the file on failure; prints a warning when the file does not record its crop.
pub fn load_checkpoint(path: &Path, device: &Device) -> Result<(Vista, VistaConfig, FrameSpec)> {
    let (model, config, meta) = Vista::from_safetensors_with_meta(path, device)
        .with_context(|| format!("loading checkpoint {}", path.display()))?;
    let (frames, warning) = crate::nav::topomap::checkpoint_frames(&meta, config.image_size);
    if let Some(w) = warning {
        eprintln!("{}: {w}", path.display());
    }
    Ok((model, config, frames))
}

/// What an evaluation runs on: the test split's index, the spacings kept (and those refused,
/// with why) and the curved subset.
pub struct Prepared {
    pub index: SampleIndex,
    pub spacings: Vec<usize>,
    pub refused: Vec<String>,
    pub subset: Subset,
}

/// Indexes the test split of `dataset` under `root` with the sample rules `sample` (context and
/// horizon replaced by the model's) and selects the curved subset.
pub fn prepare(
    root: &Path,
    data: &DataConfig,
    dataset: &str,
    sample: &SampleConfig,
    context: usize,
    horizon: usize,
    cfg: &ScaleConfig,
) -> Result<Prepared> {
    let ds = data.dataset(dataset).map_err(anyhow::Error::msg)?.clone();
    let (spacings, refused) = cfg
        .usable_spacings(&ds)
        .with_context(|| format!("dataset '{dataset}'"))?;
    let one = DataConfig {
        datasets: BTreeMap::from([(dataset.to_owned(), ds.clone())]),
    };
    let sample = SampleConfig {
        context,
        horizon,
        ..sample.clone()
    };
    let (index, _skipped) = SampleIndex::build(root, &one, &sample, Split::Test)
        .with_context(|| format!("indexing the test split of '{dataset}'"))?;
    let subset = curved_subset(&index, &ds, &spacings, cfg)?;
    Ok(Prepared {
        index,
        spacings,
        refused,
        subset,
    })
}

/// The whole scale-consistency evaluation of `dataset` (its test split under `root`) with a
/// checkpoint's model: [`prepare`], run, aggregate. `progress(done, total)` after each batch.
#[allow(clippy::too_many_arguments)]
pub fn run_scale_consistency(
    model: &Vista,
    model_cfg: &VistaConfig,
    root: &Path,
    data: &DataConfig,
    dataset: &str,
    sample: &SampleConfig,
    cfg: &ScaleConfig,
    device: &Device,
    progress: impl FnMut(usize, usize),
) -> Result<Report> {
    let p = prepare(
        root,
        data,
        dataset,
        sample,
        model_cfg.context,
        model_cfg.horizon,
        cfg,
    )?;
    evaluate(
        model,
        model_cfg,
        &p.index,
        dataset,
        &p.spacings,
        p.refused,
        p.subset,
        cfg,
        device,
        progress,
    )
}
