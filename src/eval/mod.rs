//! Offline evaluation of exported checkpoints.
//!
//! - [`scale_consistency`]: the paper's Table 1 row (prediction losses at spacing 3, cross-track
//!   error between metric trajectories predicted under spacings 1–4) on the curved subset of a
//!   dataset's test split;
//! - [`plot`]: its Figure 2 (one sample's metric trajectories per spacing) as a PNG.
//!
//! Evaluation needs a checkpoint, the model and the data; never the trainer.

pub mod plot;
pub mod scale_consistency;

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result};
use burn::tensor::Device;

use crate::data::{DataConfig, SampleConfig, SampleIndex, Split};
use crate::model::vista::{Vista, VistaConfig};
use scale_consistency::{curved_subset, evaluate, Report, ScaleConfig};

/// Loads a checkpoint's model and config, naming the file on failure.
pub fn load_checkpoint(path: &Path, device: &Device) -> Result<(Vista, VistaConfig)> {
    Vista::from_safetensors(path, device)
        .with_context(|| format!("loading checkpoint {}", path.display()))
}

/// The whole scale-consistency evaluation of `dataset` (its test split under `root`):
/// selects the curved subset, runs the model, aggregates. `sample` gives the step-size rule
/// (its context and horizon are replaced by the checkpoint's); `progress(done, total)` after
/// each batch.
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
    let ds = data.dataset(dataset).map_err(anyhow::Error::msg)?.clone();
    let (spacings, refused) = cfg
        .usable_spacings(&ds)
        .with_context(|| format!("dataset '{dataset}'"))?;
    let one = DataConfig {
        datasets: BTreeMap::from([(dataset.to_owned(), ds.clone())]),
    };
    let sample = SampleConfig {
        context: model_cfg.context,
        horizon: model_cfg.horizon,
        ..sample.clone()
    };
    let (index, _skipped) = SampleIndex::build(root, &one, &sample, Split::Test)
        .with_context(|| format!("indexing the test split of '{dataset}'"))?;
    let subset = curved_subset(&index, &ds, &spacings, cfg)?;
    evaluate(
        model, model_cfg, &index, dataset, &spacings, refused, subset, cfg, device, progress,
    )
}
