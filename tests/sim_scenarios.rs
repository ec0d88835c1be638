//! The scenarios are what their names promise: a hallway turn of at least 90°, 15–40 m through
//! two or more doors, a closed loop driven five times, a door that closes the route; seeded and
//! recorded without touching a wall.

use vista::sim::robot::overlaps;
use vista::sim::{Scenario, ScenarioKind};

fn recorded_clear(s: &Scenario) {
    for p in &s.recording {
        assert!(
            !overlaps(&s.world, p.x, p.y, s.drive.radius),
            "{}: recorded pose {p:?} touches a wall",
            s.kind
        );
    }
    assert!(!overlaps(&s.world, s.start.x, s.start.y, s.drive.radius));
}

/// Distinct doors of a generated world that the recorded drive passes through.
fn doors_crossed(s: &Scenario) -> Vec<usize> {
    let mut out = vec![];
    for p in &s.recording {
        let (i, j) = s.world.cell_of(p.x, p.y);
        if let Some(d) = s
            .world
            .doors()
            .iter()
            .position(|d| d.contains(&(i as usize, j as usize)))
        {
            if !out.contains(&d) {
                out.push(d);
            }
        }
    }
    out
}

#[test]
fn scenarios_are_seeded() {
    for kind in ScenarioKind::ALL {
        let a = Scenario::new(kind, 3).unwrap();
        let b = Scenario::new(kind, 3).unwrap();
        assert_eq!(a.recording, b.recording, "{kind}");
        let c = Scenario::new(kind, 4).unwrap();
        assert_ne!(a.recording, c.recording, "{kind}");
        // Trial starts are jittered, seeded, and clear of walls.
        let (s0, s1) = (a.start_for_trial(0, 0.2), a.start_for_trial(1, 0.2));
        assert_ne!(s0, s1);
        assert_eq!(s0, b.start_for_trial(0, 0.2));
        assert!((s0.x - a.start.x).hypot(s0.y - a.start.y) <= 0.19);
        assert!(!overlaps(&a.world, s1.x, s1.y, 0.2));
    }
}

#[test]
fn sharp_turn_is_a_hallway_corner_of_at_least_90_degrees() {
    for seed in 0..3 {
        let s = Scenario::new(ScenarioKind::SharpTurn, seed).unwrap();
        recorded_clear(&s);
        // Directions of the first and the last 2 m of the reference drive.
        let r = s.reference();
        let chord = |a: f64, b: f64| {
            let (p, q) = (r.at(a).0, r.at(b).0);
            (q[1] - p[1]).atan2(q[0] - p[0])
        };
        let l = r.length();
        let mut turn = chord(l - 2.5, l - 0.5) - chord(0.5, 2.5);
        turn =
            (turn + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        assert!(
            turn.abs() >= 85f64.to_radians(),
            "seed {seed}: turned {turn} rad"
        );
        let len = s.reference_length();
        assert!((7.0..=14.0).contains(&len), "seed {seed}: {len} m");
        // A hallway: from the middle of the first leg the walls are 0.75 m away on both sides.
        let (x, y) = (s.start.x + 1.0, s.start.y);
        let c = s.world.clearance(x, y, 5.0);
        assert!((c - 0.75).abs() < 1e-9, "seed {seed}: clearance {c}");
        assert_eq!(s.laps, 1);
    }
}

#[test]
fn rooms_route_is_15_to_40_m_through_two_doors() {
    for seed in 0..3 {
        let s = Scenario::new(ScenarioKind::Rooms, seed).unwrap();
        recorded_clear(&s);
        let len = s.reference_length();
        assert!((15.0..=40.0).contains(&len), "seed {seed}: {len} m");
        let doors = doors_crossed(&s);
        assert!(doors.len() >= 2, "seed {seed}: doors {doors:?}");
        assert!(s.door.is_none());
    }
}

#[test]
fn loop_is_closed_and_driven_five_times() {
    let s = Scenario::new(ScenarioKind::Loop, 0).unwrap();
    recorded_clear(&s);
    assert_eq!(s.laps, 5);
    let r = s.reference();
    assert!(r.is_closed());
    let (a, b) = (s.recording.first().unwrap(), s.recording.last().unwrap());
    let gap = (a.x - b.x).hypot(a.y - b.y);
    assert!(gap < 1.0, "the lap ends {gap} m from its start");
    assert!((s.reference_length() - 5.0 * r.length()).abs() < 1e-9);
    assert!(r.length() > 12.0, "lap of {} m", r.length());
}

#[test]
fn door_closed_blocks_the_recorded_route_until_opened() {
    let s = Scenario::new(ScenarioKind::DoorClosed, 0).unwrap();
    recorded_clear(&s);
    let door = s.door.as_ref().expect("a door");
    // The route goes through the door's cells, which are open in the map…
    let through = s.recording.iter().any(|p| {
        let (i, j) = s.world.cell_of(p.x, p.y);
        door.cells.contains(&(i as usize, j as usize))
    });
    assert!(through);
    for &(i, j) in &door.cells {
        assert!(!s.world.is_wall(i as i64, j as i64));
    }
    // …and walls at deployment; opening them restores the map's world.
    let mut w = s.deployed_world().unwrap();
    for &(i, j) in &door.cells {
        assert!(w.is_wall(i as i64, j as i64));
    }
    assert!(s
        .recording
        .iter()
        .any(|p| overlaps(&w, p.x, p.y, s.drive.radius)));
    door.apply(&mut w, false).unwrap();
    assert!(s
        .recording
        .iter()
        .all(|p| !overlaps(&w, p.x, p.y, s.drive.radius)));
    assert_eq!(door.reopen_after_s, 10.0);
    let len = s.reference_length();
    assert!((10.0..=40.0).contains(&len), "{len} m");
}
