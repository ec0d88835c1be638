//! The paper's closed-loop metrics (its "Metrics" paragraph) and their tables.
//!
//! - Success: the terminal position is within 2 m (configurable) of the goal. The goal of a loop
//!   is also its start, so success also asks that the robot's progress along the reference got
//!   within twice that radius of the end — a robot that stops near the start after two of five
//!   laps has not succeeded.
//! - Collision: a collision occurred (it ends the trial).
//! - Incomplete: neither; this includes a false-positive goal-reached far from the goal.
//! - Path length: metres driven from start to termination.
//! - PTN: checkpoints every 0.5 m along the reference (all laps of a loop); one is passed if the
//!   robot came within the radius (2 m, and 0.5 m for these small rooms) of it. Passing is
//!   tracked along the route: a checkpoint only counts while the robot's progress along the
//!   reference is within radius + 2 m of it, so a loop's later laps are not "passed" by driving
//!   the first one.

use std::fmt::Write as _;

use serde::Serialize;

use super::TrialOptions;
use crate::geometry::{distance, point_to_segment, Point};
use crate::sim::Route;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Incomplete,
    Collision,
}

/// Why the trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The navigator reported the goal node (n = g on the last lap).
    GoalReported,
    Collision,
    Timeout,
}

/// PTN at one radius, percent of checkpoints passed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ptn {
    pub radius_m: f64,
    pub percent: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialMetrics {
    pub outcome: Outcome,
    pub stop: StopReason,
    /// The navigator reported the goal away from it (counted as incomplete).
    pub false_goal: bool,
    /// Terminal distance to the goal.
    pub goal_error_m: f64,
    pub path_length_m: f64,
    /// The reference drive's length (all laps).
    pub reference_length_m: f64,
    /// Furthest progress along the reference, metres.
    pub progress_m: f64,
    pub ptn: Vec<Ptn>,
    /// Where the robot touched an obstacle.
    pub collision_at: Option<[f64; 2]>,
}

/// How far along `reference` (driven `laps` times) the robot got at each point of `path`:
/// each point is projected onto the reference within 0.5 m back and 3 m (plus the distance
/// moved since the previous point) ahead of the progress so far, and progress never decreases.
pub fn progress(reference: &Route, laps: usize, path: &[Point]) -> Vec<f64> {
    let total = reference.length() * laps.max(1) as f64;
    let mut out = Vec::with_capacity(path.len());
    let mut s = 0.0f64;
    for (k, &p) in path.iter().enumerate() {
        let (lo, hi) = if k == 0 {
            (0.0, 3.0)
        } else {
            (s - 0.5, s + 3.0 + distance(path[k - 1], p))
        };
        let (proj, _) = reference.project_between(p, lo.max(0.0), hi.min(total));
        s = s.max(proj).min(total);
        out.push(s);
    }
    out
}

/// PTN in percent at each radius: checkpoints every `spacing` m along the reference, passed
/// when a segment of `path` comes within the radius while the progress over that segment is
/// within radius + 2 m of the checkpoint's arc (see the module doc).
pub fn ptn(
    reference: &Route,
    laps: usize,
    path: &[Point],
    spacing: f64,
    radii: &[f64],
) -> Vec<Ptn> {
    let checkpoints = reference.checkpoints(spacing, laps);
    let prog = progress(reference, laps, path);
    radii
        .iter()
        .map(|&r| {
            let window = r + 2.0;
            let passed = checkpoints
                .iter()
                .filter(|&&(s, c)| {
                    (0..path.len()).any(|k| {
                        let n = (k + 1).min(path.len() - 1);
                        // Progress never decreases: prog[k] ≤ prog[n].
                        s >= prog[k] - window
                            && s <= prog[n] + window
                            && point_to_segment(c, path[k], path[n]) <= r
                    })
                })
                .count();
            Ptn {
                radius_m: r,
                percent: 100.0 * passed as f64 / checkpoints.len() as f64,
            }
        })
        .collect()
}

/// Metres along a polyline.
pub fn path_length(path: &[Point]) -> f64 {
    path.windows(2).map(|w| distance(w[0], w[1])).sum()
}

/// The metrics of one trial: `path` is the robot's true positions (start, every tick, and the
/// collision point last if it collided), `driven_m` the length the simulator integrated.
pub fn classify(
    reference: &Route,
    laps: usize,
    goal: Point,
    path: &[Point],
    stop: StopReason,
    driven_m: f64,
    opts: &TrialOptions,
) -> TrialMetrics {
    let end = *path.last().expect("a trial path has its start");
    let goal_error_m = distance(end, goal);
    let total = reference.length() * laps.max(1) as f64;
    let progress_m = progress(reference, laps, path)
        .last()
        .copied()
        .unwrap_or(0.0);
    let arrived =
        goal_error_m <= opts.success_radius_m && progress_m >= total - 2.0 * opts.success_radius_m;
    let outcome = match stop {
        StopReason::Collision => Outcome::Collision,
        _ if arrived => Outcome::Success,
        _ => Outcome::Incomplete,
    };
    TrialMetrics {
        outcome,
        stop,
        false_goal: stop == StopReason::GoalReported && !arrived,
        goal_error_m,
        path_length_m: driven_m,
        reference_length_m: total,
        progress_m,
        ptn: ptn(reference, laps, path, opts.ptn_spacing_m, &opts.ptn_radii_m),
        collision_at: (stop == StopReason::Collision).then_some(end),
    }
}

/// Mean (None when empty) and sample standard deviation (None under two values): shown as
/// "n/a", never as a made-up 0.
pub fn mean_sd(v: &[f64]) -> (Option<f64>, Option<f64>) {
    if v.is_empty() {
        return (None, None);
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd =
        (v.len() > 1).then(|| (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    (Some(m), sd)
}

/// One (predictor, scenario, cell) over its trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellSummary {
    pub predictor: String,
    pub scenario: String,
    pub cell: String,
    pub max_linear_velocity: f32,
    pub control_rate: f32,
    pub step_size_m: f32,
    pub trials: usize,
    pub success: usize,
    pub incomplete: usize,
    pub collision: usize,
    /// Of the incomplete trials, those where the navigator reported the goal far from it.
    pub false_goal: usize,
    /// The reference's length (all laps), None without trials.
    pub reference_length_m: Option<f64>,
    /// Mean over all trials (None without trials) and sample sd (None under two trials).
    pub path_length_m: Option<f64>,
    pub path_length_sd_m: Option<f64>,
    /// Mean PTN per radius over all trials, in `ptn_radii_m` order.
    pub ptn_radii_m: Vec<f64>,
    pub ptn_percent: Vec<Option<f64>>,
    /// Mean wall seconds per trial.
    pub wall_s_mean: Option<f64>,
}

impl CellSummary {
    pub fn new(
        predictor: &str,
        scenario: &str,
        cell: &super::Cell,
        radii: &[f64],
        trials: &[&super::TrialResult],
    ) -> Self {
        let count = |o: Outcome| trials.iter().filter(|t| t.metrics.outcome == o).count();
        let lengths: Vec<f64> = trials.iter().map(|t| t.metrics.path_length_m).collect();
        Self {
            predictor: predictor.to_owned(),
            scenario: scenario.to_owned(),
            cell: cell.name.clone(),
            max_linear_velocity: cell.max_linear_velocity,
            control_rate: cell.control_rate,
            step_size_m: cell.step_size(),
            trials: trials.len(),
            success: count(Outcome::Success),
            incomplete: count(Outcome::Incomplete),
            collision: count(Outcome::Collision),
            false_goal: trials
                .iter()
                .filter(|t| t.metrics.outcome == Outcome::Incomplete && t.metrics.false_goal)
                .count(),
            reference_length_m: trials.first().map(|t| t.metrics.reference_length_m),
            path_length_m: mean_sd(&lengths).0,
            path_length_sd_m: mean_sd(&lengths).1,
            ptn_radii_m: radii.to_vec(),
            ptn_percent: (0..radii.len())
                .map(|i| {
                    let v: Vec<f64> = trials
                        .iter()
                        .filter_map(|t| t.metrics.ptn.get(i).map(|p| p.percent))
                        .collect();
                    mean_sd(&v).0
                })
                .collect(),
            wall_s_mean: mean_sd(&trials.iter().map(|t| t.wall_s).collect::<Vec<_>>()).0,
        }
    }
}

fn pad(s: &str, w: usize) -> String {
    format!("{s:<w$}")
}

/// The tables of one scenario as text: success/collision per cell (the paper's step-size
/// table), outcome counts, path length against the reference, and PTN. Missing values print as
/// "n/a".
pub fn tables(scenario: &str, summaries: &[CellSummary]) -> String {
    let mut predictors: Vec<&str> = vec![];
    let mut cells: Vec<(&str, f32, f32, f32)> = vec![];
    for s in summaries.iter().filter(|s| s.scenario == scenario) {
        if !predictors.contains(&s.predictor.as_str()) {
            predictors.push(&s.predictor);
        }
        if !cells.iter().any(|c| c.0 == s.cell) {
            cells.push((
                &s.cell,
                s.max_linear_velocity,
                s.control_rate,
                s.step_size_m,
            ));
        }
    }
    let get = |p: &str, c: &str| {
        summaries
            .iter()
            .find(|s| s.scenario == scenario && s.predictor == p && s.cell == c)
    };
    let pw = predictors.iter().map(|p| p.len()).max().unwrap_or(0).max(9) + 2;
    // Column width: the widest cell header, at least "0/10 ok, 10 coll" wide.
    let cw = cells
        .iter()
        .map(|c| format!("{} {}m/s {}Hz", c.0, c.1, c.2).len())
        .max()
        .unwrap_or(0)
        .max(16)
        - 2;
    let mut out = String::new();
    let header = |out: &mut String, title: &str| {
        let _ = writeln!(out, "{title}");
        let mut h = pad("", pw);
        let mut sub = pad("", pw);
        for c in &cells {
            h.push_str(&pad(&format!("{} {}m/s {}Hz", c.0, c.1, c.2), cw + 4));
            sub.push_str(&pad(&format!("  φ {:.3} m", c.3), cw + 4));
        }
        let _ = writeln!(out, "{}", h.trim_end());
        let _ = writeln!(out, "{}", sub.trim_end());
    };
    let na = || "n/a".to_string();

    header(
        &mut out,
        &format!("{scenario}: success / collision per cell (of trials)"),
    );
    for p in &predictors {
        let mut line = pad(p, pw);
        for c in &cells {
            let v = get(p, c.0).map_or_else(na, |s| {
                format!("{}/{} ok, {} coll", s.success, s.trials, s.collision)
            });
            line.push_str(&pad(&v, cw + 4));
        }
        let _ = writeln!(out, "{}", line.trim_end());
    }
    let _ = writeln!(out);
    header(
        &mut out,
        &format!("{scenario}: outcomes success / incomplete (false goal) / collision"),
    );
    for p in &predictors {
        let mut line = pad(p, pw);
        for c in &cells {
            let v = get(p, c.0).map_or_else(na, |s| {
                format!(
                    "{} / {} ({}) / {}",
                    s.success, s.incomplete, s.false_goal, s.collision
                )
            });
            line.push_str(&pad(&v, cw + 4));
        }
        let _ = writeln!(out, "{}", line.trim_end());
    }
    let _ = writeln!(out);
    let reference = summaries
        .iter()
        .find_map(|s| {
            (s.scenario == scenario)
                .then_some(s.reference_length_m)
                .flatten()
        })
        .map_or_else(na, |l| format!("{l:.1} m"));
    header(
        &mut out,
        &format!("{scenario}: path length mean ± sd (reference {reference})"),
    );
    for p in &predictors {
        let mut line = pad(p, pw);
        for c in &cells {
            let v = get(p, c.0).map_or_else(na, |s| match (s.path_length_m, s.path_length_sd_m) {
                (Some(m), Some(sd)) => format!("{m:.1} ± {sd:.1} m"),
                (Some(m), None) => format!("{m:.1} ± n/a m"),
                _ => na(),
            });
            line.push_str(&pad(&v, cw + 4));
        }
        let _ = writeln!(out, "{}", line.trim_end());
    }
    let radii: Vec<f64> = summaries
        .iter()
        .find(|s| s.scenario == scenario)
        .map(|s| s.ptn_radii_m.clone())
        .unwrap_or_default();
    for (i, r) in radii.iter().enumerate() {
        let _ = writeln!(out);
        header(
            &mut out,
            &format!("{scenario}: PTN, % of 0.5 m checkpoints passed within {r} m (mean)"),
        );
        for p in &predictors {
            let mut line = pad(p, pw);
            for c in &cells {
                let v = get(p, c.0)
                    .and_then(|s| s.ptn_percent.get(i).copied().flatten())
                    .map_or_else(na, |m| format!("{m:.0} %"));
                line.push_str(&pad(&v, cw + 4));
            }
            let _ = writeln!(out, "{}", line.trim_end());
        }
    }
    out
}
