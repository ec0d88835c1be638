//! The benchmark `vista-sim` runs: every contender (checkpoints, and optionally the ground-truth
//! predictors) over a scenario's cells and trials, summarized per cell.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use burn::tensor::Device;
use serde::Serialize;

use super::ablation::{Ablated, Ablation};
use super::metrics::CellSummary;
use super::oracle::RoutePredictor;
use super::ticks::GoalFollowing;
use super::{run_cells, Cell, SimMap, TrialOptions, TrialResult};
use crate::eval::load_checkpoint;
use crate::nav::{Averaged, Ensemble, Navigator, VistaPredictor};
use crate::sim::{Scenario, DEFAULT_HFOV_DEG};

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
    /// Checkpoints driving as one, their answers (or only their distances) averaged
    /// ([`Ensemble`]).
    Ensemble(Vec<PathBuf>, Averaged),
}

impl ContenderKind {
    /// The checkpoint files this contender loads (none for the ground-truth predictors).
    pub fn checkpoints(&self) -> Vec<&Path> {
        match self {
            ContenderKind::Checkpoint(p) | ContenderKind::Ablated(p, _) => vec![p.as_path()],
            ContenderKind::Ensemble(ps, _) => ps.iter().map(PathBuf::as_path).collect(),
            ContenderKind::Oracle | ContenderKind::Misjudged(_) => vec![],
        }
    }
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

    /// `NAME=PATH,PATH,…`: checkpoints that drive as one ensemble, averaging what `averaged`
    /// names.
    pub fn ensemble(arg: &str, averaged: Averaged) -> Result<Self> {
        let Some((name, list)) = arg
            .split_once('=')
            .filter(|(n, l)| !n.is_empty() && !l.is_empty())
        else {
            bail!("--ensemble {arg:?}: expected NAME=PATH,PATH,...");
        };
        let paths: Vec<PathBuf> = list.split(',').map(PathBuf::from).collect();
        for p in &paths {
            if !p.is_file() {
                bail!("--ensemble {name}: {}: no such file", p.display());
            }
        }
        Ok(Self {
            name: name.to_owned(),
            kind: ContenderKind::Ensemble(paths, averaged),
        })
    }
}

/// The camera field of view a checkpoint was trained on, in degrees: `data.synth_hfov_deg` of
/// the training config its metadata carries. `None` when the file records no training config
/// or the config kept the preset's camera.
pub fn trained_hfov_deg(path: &Path) -> Result<Option<f64>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let Some(text) = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(crate::train::checkpoint::META_TRAIN_CONFIG))
    else {
        return Ok(None);
    };
    let config: toml::Value = toml::from_str(text)
        .with_context(|| format!("{}: the training config in its metadata", path.display()))?;
    match config.get("data").and_then(|d| d.get("synth_hfov_deg")) {
        None => Ok(None),
        Some(v) => v.as_float().map(Some).with_context(|| {
            format!(
                "{}: data.synth_hfov_deg in its training config is not a number",
                path.display()
            )
        }),
    }
}

/// The camera every contender sees, in degrees: `flag` when given, else the one field of view
/// the checkpoints were trained on (an error when they disagree), else the preset's 90°.
pub fn camera_hfov_deg(contenders: &[Contender], flag: Option<f64>) -> Result<f64> {
    if let Some(deg) = flag {
        return Ok(deg);
    }
    let mut found: Option<(f64, &Path)> = None;
    for p in contenders.iter().flat_map(|c| c.kind.checkpoints()) {
        let deg = trained_hfov_deg(p)?.unwrap_or(DEFAULT_HFOV_DEG);
        match found {
            Some((d, q)) if d != deg => bail!(
                "{} was trained with a {d}° camera and {} with {deg}°: drive them in separate \
                 runs, or pass --hfov-deg",
                q.display(),
                p.display()
            ),
            _ => found = Some((deg, p)),
        }
    }
    Ok(found.map_or(DEFAULT_HFOV_DEG, |(d, _)| d))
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
    let predictor = |model, cfg: &_, images| -> Result<VistaPredictor> {
        let mut p = VistaPredictor::new(model, cfg, images, device.clone())?
            .with_int8(opts.int8)
            .with_guidance(opts.guidance)?;
        p.precompute_map()?;
        Ok(p)
    };
    let with_frames = |frames| TrialOptions {
        frames,
        ..opts.clone()
    };
    let load = |path: &Path| -> Result<(VistaPredictor, usize, TrialOptions)> {
        let (model, cfg, frames) = load_checkpoint(path, device)?;
        let horizon = model.horizon();
        let images = map.topomap()?.load_images(&frames)?;
        Ok((
            predictor(model, &cfg, images)?,
            horizon,
            with_frames(frames),
        ))
    };
    let nav_cfg = first.nav_config(&opts.nav);
    let results = match &contender.kind {
        ContenderKind::Checkpoint(path) => {
            let (predictor, _, opts) = load(path)?;
            let mut nav = Navigator::new(predictor, nav_cfg)?;
            run_cells(&mut nav, scenario, map, cells, trials, &opts, on_trial)
        }
        ContenderKind::Ablated(path, part) => {
            let (predictor, horizon, opts) = load(path)?;
            let oracle = ground_truth(1.0, horizon)?;
            let mut nav = Navigator::new(Ablated::new(predictor, oracle, *part)?, nav_cfg)?;
            run_cells(&mut nav, scenario, map, cells, trials, &opts, on_trial)
        }
        ContenderKind::Ensemble(paths, averaged) => {
            let mut loaded = vec![];
            for path in paths {
                let (model, cfg, frames) = load_checkpoint(path, device)?;
                if let Some((_, _, first)) = loaded.first() {
                    if *first != frames {
                        bail!(
                            "{}: its input frames ({frames:?}) differ from {}'s ({first:?})",
                            path.display(),
                            paths[0].display(),
                        );
                    }
                }
                loaded.push((model, cfg, frames));
            }
            let frames = loaded
                .first()
                .map(|(_, _, f)| *f)
                .context("an ensemble needs at least one checkpoint")?;
            // Every member sees the same frames, so the map's images are read once.
            let images = map.topomap()?.load_images(&frames)?;
            let members = loaded
                .into_iter()
                .map(|(model, cfg, _)| predictor(model, &cfg, images.clone()))
                .collect::<Result<Vec<_>>>()?;
            let opts = with_frames(frames);
            let mut nav = Navigator::new(Ensemble::new(members)?.averaging(*averaged), nav_cfg)?;
            run_cells(&mut nav, scenario, map, cells, trials, &opts, on_trial)
        }
        ContenderKind::Oracle => {
            let mut nav = Navigator::new(ground_truth(1.0, ORACLE_HORIZON)?, nav_cfg)?;
            run_cells(&mut nav, scenario, map, cells, trials, opts, on_trial)
        }
        ContenderKind::Misjudged(f) => {
            let mut nav = Navigator::new(ground_truth(*f, ORACLE_HORIZON)?, nav_cfg)?;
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

    /// The text tables (see [`super::metrics::tables`]), and with tick logs how far each
    /// contender's waypoints follow the goal ([`super::ticks::GoalFollowing`]).
    pub fn tables(&self) -> String {
        let mut out = super::metrics::tables(&self.scenario, &self.summaries);
        let logged: Vec<&ContenderRun> = self
            .runs
            .iter()
            .filter(|r| r.results.iter().any(|t| !t.tick_log.is_empty()))
            .collect();
        if !logged.is_empty() {
            out.push_str(&format!(
                "\n{}: goal following, from the tick logs\n",
                self.scenario
            ));
            for run in logged {
                let g = GoalFollowing::new(run.results.iter().flat_map(|t| &t.tick_log));
                out.push_str(&format!("  {}\n", g.line(&run.predictor)));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::model::weights::{write_safetensors, Metadata, Precision};
    use crate::train::checkpoint::META_TRAIN_CONFIG;

    /// A weightless checkpoint whose metadata holds `train_config` (none when `None`).
    fn file(dir: &Path, name: &str, train_config: Option<&str>) -> PathBuf {
        let path = dir.join(name);
        let mut meta = Metadata::new();
        if let Some(t) = train_config {
            meta.insert(META_TRAIN_CONFIG.into(), t.into());
        }
        write_safetensors(&path, &BTreeMap::new(), &meta, Precision::F32).unwrap();
        path
    }

    fn contender(path: &Path) -> Contender {
        Contender {
            name: "m".into(),
            kind: ContenderKind::Checkpoint(path.to_path_buf()),
        }
    }

    #[test]
    fn the_trained_field_of_view_is_read_from_the_training_config() {
        let dir = tempfile::tempdir().unwrap();
        let wide = file(
            dir.path(),
            "wide.safetensors",
            Some("run_name = \"x\"\n[data]\nsynth_hfov_deg = 120.0\n"),
        );
        let plain = file(
            dir.path(),
            "plain.safetensors",
            Some("[data]\nroot = \"d\"\n"),
        );
        let bare = file(dir.path(), "bare.safetensors", None);
        let bad = file(
            dir.path(),
            "bad.safetensors",
            Some("[data]\nsynth_hfov_deg = \"wide\"\n"),
        );
        assert_eq!(trained_hfov_deg(&wide).unwrap(), Some(120.0));
        assert_eq!(trained_hfov_deg(&plain).unwrap(), None);
        assert_eq!(trained_hfov_deg(&bare).unwrap(), None);
        let e = format!("{:#}", trained_hfov_deg(&bad).unwrap_err());
        assert!(
            e.contains("bad.safetensors") && e.contains("synth_hfov_deg"),
            "{e}"
        );

        // The camera of a run: the checkpoints' one field of view, the flag over it, 90° for
        // a file that records none, and an error naming both files when two disagree.
        let (w, p) = (contender(&wide), contender(&plain));
        assert_eq!(
            camera_hfov_deg(std::slice::from_ref(&w), None).unwrap(),
            120.0
        );
        assert_eq!(
            camera_hfov_deg(std::slice::from_ref(&w), Some(70.0)).unwrap(),
            70.0
        );
        assert_eq!(
            camera_hfov_deg(std::slice::from_ref(&p), None).unwrap(),
            90.0
        );
        let oracle = Contender {
            name: "oracle".into(),
            kind: ContenderKind::Oracle,
        };
        assert_eq!(camera_hfov_deg(&[oracle], None).unwrap(), DEFAULT_HFOV_DEG);
        let e = camera_hfov_deg(&[w, p], None).unwrap_err().to_string();
        assert!(
            e.contains("wide.safetensors") && e.contains("plain.safetensors"),
            "{e}"
        );
    }
}
