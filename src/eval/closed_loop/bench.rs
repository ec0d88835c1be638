//! The benchmark `vista-sim` runs: every contender (checkpoints, and optionally the ground-truth
//! predictors) over a scenario's cells and trials, summarized per cell.

use std::path::PathBuf;

use anyhow::{bail, Context as _, Result};
use burn::tensor::Device;
use serde::Serialize;

use super::ablation::{Ablated, Ablation};
use super::metrics::CellSummary;
use super::oracle::RoutePredictor;
use super::{run_cells, Cell, SimMap, TrialOptions, TrialResult};
use crate::eval::load_checkpoint;
use crate::nav::{Navigator, VistaPredictor};
use crate::sim::Scenario;

/// Who drives.
#[derive(Debug, Clone, PartialEq)]
pub enum ContenderKind {
    /// An exported `model.safetensors`.
    Checkpoint(PathBuf),
    /// The ground-truth predictor (harness check).
    Oracle,
    /// The ground-truth route at `factor` × the deploy step (the misjudged-step failure).
    Misjudged(f64),
    /// A checkpoint with half of its answer from the ground truth ([`Ablation`]).
    Ablated(PathBuf, Ablation),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Contender {
    pub name: String,
    pub kind: ContenderKind,
}

impl Contender {
    /// `NAME=PATH`, or `PATH` named by its file stem (its parent folder's name for a file
    /// called `model.safetensors`, as `vista-export` writes into a run folder).
    pub fn checkpoint(arg: &str) -> Result<Self> {
        let (name, path) = match arg.split_once('=') {
            Some((n, p)) if !n.is_empty() && !p.is_empty() => (n.to_owned(), PathBuf::from(p)),
            Some(_) => bail!("--checkpoint {arg:?}: expected NAME=PATH or PATH"),
            None => {
                let p = PathBuf::from(arg);
                let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("model");
                let name = if stem == "model" {
                    p.parent()
                        .and_then(|d| d.file_name())
                        .and_then(|s| s.to_str())
                        .unwrap_or(stem)
                } else {
                    stem
                };
                (name.to_owned(), p)
            }
        };
        if !path.is_file() {
            bail!("--checkpoint {}: no such file", path.display());
        }
        Ok(Self {
            name,
            kind: ContenderKind::Checkpoint(path),
        })
    }
}

/// The ground-truth predictor's context and horizon: the paper model's k = 5, ℓ = 5.
const ORACLE_CONTEXT: usize = 5;
const ORACLE_HORIZON: usize = 5;

/// Every cell × trial of `scenario` for one contender. Checkpoints load on `device`, their map
/// images at the model's input size, encoded once for all trials.
#[allow(clippy::too_many_arguments)]
pub fn run_contender(
    contender: &Contender,
    scenario: &Scenario,
    map: &SimMap,
    cells: &[Cell],
    trials: usize,
    opts: &TrialOptions,
    device: &Device,
    on_trial: impl FnMut(&TrialResult),
) -> Result<Vec<TrialResult>> {
    let first = cells.first().context("no cells to run")?;
    let ground_truth = |factor: f64, horizon: usize| {
        RoutePredictor::misjudged(
            scenario.reference(),
            scenario.world.clone(),
            map.node_positions(),
            opts.robot.radius,
            ORACLE_CONTEXT,
            horizon,
            factor,
        )
    };
    let results = match &contender.kind {
        ContenderKind::Checkpoint(path) | ContenderKind::Ablated(path, _) => {
            let (model, cfg, frames) = load_checkpoint(path, device)?;
            let horizon = model.horizon();
            let images = map.topomap()?.load_images(&frames)?;
            let mut predictor =
                VistaPredictor::new(model, &cfg, images, device.clone())?.with_int8(opts.int8);
            predictor.precompute_map()?;
            let opts = TrialOptions {
                frames,
                ..opts.clone()
            };
            let nav_cfg = first.nav_config(&opts.nav);
            match &contender.kind {
                ContenderKind::Ablated(_, part) => {
                    let oracle = ground_truth(1.0, horizon)?;
                    let mut nav = Navigator::new(Ablated::new(predictor, oracle, *part)?, nav_cfg)?;
                    run_cells(&mut nav, scenario, map, cells, trials, &opts, on_trial)
                }
                _ => {
                    let mut nav = Navigator::new(predictor, nav_cfg)?;
                    run_cells(&mut nav, scenario, map, cells, trials, &opts, on_trial)
                }
            }
        }
        ContenderKind::Oracle => {
            let mut nav = Navigator::new(
                ground_truth(1.0, ORACLE_HORIZON)?,
                first.nav_config(&opts.nav),
            )?;
            run_cells(&mut nav, scenario, map, cells, trials, opts, on_trial)
        }
        ContenderKind::Misjudged(f) => {
            let mut nav = Navigator::new(
                ground_truth(*f, ORACLE_HORIZON)?,
                first.nav_config(&opts.nav),
            )?;
            run_cells(&mut nav, scenario, map, cells, trials, opts, on_trial)
        }
    };
    results.with_context(|| format!("{} on {}", contender.name, scenario.kind))
}

/// One contender's trials on one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct ContenderRun {
    pub predictor: String,
    pub results: Vec<TrialResult>,
}

/// Everything measured on one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioReport {
    pub scenario: String,
    pub seed: u64,
    /// Reference length (all laps) and laps.
    pub reference_length_m: f64,
    pub laps: usize,
    pub map_nodes: usize,
    pub map_dir: PathBuf,
    pub cells: Vec<Cell>,
    pub summaries: Vec<CellSummary>,
    pub runs: Vec<ContenderRun>,
}

impl ScenarioReport {
    pub fn new(
        scenario: &Scenario,
        map: &SimMap,
        cells: &[Cell],
        radii: &[f64],
        runs: Vec<ContenderRun>,
    ) -> Self {
        let mut summaries = vec![];
        for run in &runs {
            for cell in cells {
                let trials: Vec<&TrialResult> =
                    run.results.iter().filter(|t| t.cell == cell.name).collect();
                summaries.push(CellSummary::new(
                    &run.predictor,
                    scenario.kind.name(),
                    cell,
                    radii,
                    &trials,
                ));
            }
        }
        Self {
            scenario: scenario.kind.name().to_owned(),
            seed: scenario.seed,
            reference_length_m: scenario.reference_length(),
            laps: scenario.laps,
            map_nodes: map.len(),
            map_dir: map.dir.clone(),
            cells: cells.to_vec(),
            summaries,
            runs,
        }
    }

    /// The text tables (see [`super::metrics::tables`]).
    pub fn tables(&self) -> String {
        super::metrics::tables(&self.scenario, &self.summaries)
    }
}
