//! The paper's closed-loop metrics on scripted paths: PTN (counted by hand), path length, and
//! the outcome classes, including the loop, whose goal is its start.

use vista::eval::closed_loop::metrics::{
    classify, mean_sd, path_length, progress, ptn, tables, CellSummary, Outcome, StopReason,
};
use vista::eval::closed_loop::{Cell, TrialOptions};
use vista::geometry::Point;
use vista::sim::Route;

fn straight() -> Route {
    Route::new(&[[0.0, 0.0], [10.0, 0.0]], false).unwrap()
}

/// Points every 0.1 m along the x axis from `a` to `b`, at height `y`.
fn along_x(a: f64, b: f64, y: f64) -> Vec<Point> {
    let n = ((b - a) / 0.1).round() as usize;
    (0..=n)
        .map(|i| [a + (b - a) * i as f64 / n as f64, y])
        .collect()
}

/// A 4 m square, counter-clockwise from the origin.
fn square() -> Route {
    Route::new(&[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]], true).unwrap()
}

/// `laps` laps around [`square`], a point every 0.1 m, ending at the start.
fn laps_of_square(laps: usize) -> Vec<Point> {
    let r = square();
    let n = (16.0 * laps as f64 / 0.1).round() as usize;
    (0..=n).map(|i| r.at(i as f64 * 0.1).0).collect()
}

#[test]
fn ptn_counts_checkpoints_within_the_radius() {
    let r = straight();
    // 21 checkpoints at 0, 0.5, …, 10 m. Driving 0 → 5.2 m passes those up to 7.2 m within 2 m
    // (0 … 7 m: 15 of 21) and up to 5.7 m within 0.5 m (0 … 5.5 m: 12 of 21).
    let p = ptn(&r, 1, &along_x(0.0, 5.2, 0.0), 0.5, &[2.0, 0.5]);
    assert!((p[0].percent - 100.0 * 15.0 / 21.0).abs() < 1e-9, "{p:?}");
    assert!((p[1].percent - 100.0 * 12.0 / 21.0).abs() < 1e-9, "{p:?}");
    assert_eq!((p[0].radius_m, p[1].radius_m), (2.0, 0.5));
    // A parallel path 1 m to the side: every checkpoint within 2 m, none within 0.5 m.
    let p = ptn(&r, 1, &along_x(0.0, 10.0, 1.0), 0.5, &[2.0, 0.5]);
    assert_eq!((p[0].percent, p[1].percent), (100.0, 0.0));
    // Two ticks far apart still pass the checkpoints between them (segments, not points).
    let p = ptn(&r, 1, &[[0.0, 0.0], [10.0, 0.0]], 0.5, &[0.5]);
    assert_eq!(p[0].percent, 100.0);
    assert!((path_length(&along_x(0.0, 5.0, 0.0)) - 5.0).abs() < 1e-9);
}

#[test]
fn ptn_on_a_loop_counts_each_lap_once() {
    let r = square();
    // Five laps of 16 m: checkpoints at 0, 0.5, …, 80 m (161). One lap passes lap 1's 33 (0 to
    // 16 m) plus 16.5 m, 0.5 m from where it ends; a purely spatial count would give 100 %.
    let one = ptn(&r, 5, &laps_of_square(1), 0.5, &[0.5]);
    assert!(
        (one[0].percent - 100.0 * 34.0 / 161.0).abs() < 1e-9,
        "{one:?}"
    );
    let all = ptn(&r, 5, &laps_of_square(5), 0.5, &[2.0, 0.5]);
    assert_eq!((all[0].percent, all[1].percent), (100.0, 100.0));
    let prog = progress(&r, 5, &laps_of_square(3));
    assert!(
        (prog.last().unwrap() - 48.0).abs() < 1e-6,
        "{:?}",
        prog.last()
    );
    assert!(prog.windows(2).all(|w| w[1] >= w[0]));
}

#[test]
fn outcomes_follow_the_paper() {
    let r = straight();
    let opts = TrialOptions::default();
    let goal = [10.0, 0.0];
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 10.0, 0.0),
        StopReason::GoalReported,
        10.2,
        &opts,
    );
    assert_eq!((m.outcome, m.false_goal), (Outcome::Success, false));
    assert_eq!((m.path_length_m, m.reference_length_m), (10.2, 10.0));
    assert!(m.goal_error_m < 1e-9 && m.collision_at.is_none());
    // A goal reported 5 m short: a false positive, incomplete.
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 5.0, 0.0),
        StopReason::GoalReported,
        5.0,
        &opts,
    );
    assert_eq!((m.outcome, m.false_goal), (Outcome::Incomplete, true));
    assert!((m.goal_error_m - 5.0).abs() < 1e-9);
    // Timed out 1.5 m from the goal: within 2 m, so a success (the paper's terminal-position
    // rule); 2.5 m away: incomplete; a success radius of 1 m makes the first incomplete too.
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 8.5, 0.0),
        StopReason::Timeout,
        8.5,
        &opts,
    );
    assert_eq!(m.outcome, Outcome::Success);
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 7.5, 0.0),
        StopReason::Timeout,
        7.5,
        &opts,
    );
    assert_eq!((m.outcome, m.false_goal), (Outcome::Incomplete, false));
    let strict = TrialOptions {
        success_radius_m: 1.0,
        ..TrialOptions::default()
    };
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 8.5, 0.0),
        StopReason::Timeout,
        8.5,
        &strict,
    );
    assert_eq!(m.outcome, Outcome::Incomplete);
    // A collision is a collision even at the goal.
    let m = classify(
        &r,
        1,
        goal,
        &along_x(0.0, 9.5, 0.0),
        StopReason::Collision,
        9.5,
        &opts,
    );
    assert_eq!(m.outcome, Outcome::Collision);
    assert_eq!(m.collision_at, Some([9.5, 0.0]));
    // On the loop the goal is the start: stopping there after 2 of 5 laps is not a success.
    let sq = square();
    let m = classify(
        &sq,
        5,
        [0.0, 0.0],
        &laps_of_square(2),
        StopReason::Timeout,
        32.0,
        &opts,
    );
    assert_eq!(m.outcome, Outcome::Incomplete);
    assert!(m.goal_error_m < 1e-9 && (m.progress_m - 32.0).abs() < 1e-6);
    let m = classify(
        &sq,
        5,
        [0.0, 0.0],
        &laps_of_square(5),
        StopReason::GoalReported,
        80.0,
        &opts,
    );
    assert_eq!(m.outcome, Outcome::Success);
    assert_eq!(m.reference_length_m, 80.0);
}

#[test]
fn tables_say_na_without_trials() {
    let cell = Cell::new("A", 0.4, 4.0);
    let empty = CellSummary::new("vista", "sharp_turn", &cell, &[2.0, 0.5], &[]);
    assert_eq!((empty.path_length_m, empty.path_length_sd_m), (None, None));
    assert_eq!(empty.ptn_percent, vec![None, None]);
    let text = tables("sharp_turn", &[empty]);
    assert!(text.contains("n/a"), "{text}");
    assert!(text.contains("0/0 ok"), "{text}");
    assert!(!text.contains("0.0 ± 0.0"), "{text}");
    assert!(text.contains("A 0.4m/s 4Hz"), "{text}");
    // One trial has a mean but no spread.
    assert_eq!(mean_sd(&[]), (None, None));
    assert_eq!(mean_sd(&[3.0]), (Some(3.0), None));
    let (m, sd) = mean_sd(&[1.0, 3.0]);
    assert_eq!(m, Some(2.0));
    assert!((sd.unwrap() - 2f64.sqrt()).abs() < 1e-12);
}
