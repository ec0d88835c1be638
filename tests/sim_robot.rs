//! The simulated robot on hand-made worlds: unicycle motion under held commands, collisions with
//! walls and boxes at the robot's radius, latency, and seeded odometry drift.

use vista::sim::robot::{integrate, overlaps};
use vista::sim::{Noise, Pose, Robot, RobotParams, World, WorldParams};

/// 0.5 m cells: a 7 m × 3 m room (inside x ∈ [0.5, 7.5], y ∈ [0.5, 2.5]) with a box cell at
/// x ∈ [4, 4.5], y ∈ [1.5, 2].
fn room() -> World {
    World::from_ascii(
        &[
            "################",
            "#..............#",
            "#.......#......#",
            "#..............#",
            "#..............#",
            "################",
        ],
        &WorldParams::indoor(),
        3,
    )
    .unwrap()
}

fn pose(x: f64, y: f64, yaw: f64) -> Pose {
    Pose { x, y, yaw }
}

#[test]
fn held_commands_follow_exact_arcs() {
    let w = room();
    let mut r = Robot::new(RobotParams::default(), &w, pose(1.0, 1.0, 0.0), 1).unwrap();
    assert!(r.drive(&w, 0.4, 0.0, 1.0).is_none());
    let p = r.pose();
    assert!((p.x - 1.4).abs() < 1e-12 && (p.y - 1.0).abs() < 1e-12 && p.yaw == 0.0);
    assert!((r.path_length() - 0.4).abs() < 1e-12);
    assert!((r.time() - 1.0).abs() < 1e-9);
    // v = 0.4, ω = 0.8 held for 0.5 s: an arc of radius 0.5 turning 0.4 rad.
    assert!(r.drive(&w, 0.4, 0.8, 0.5).is_none());
    let q = r.pose();
    let want = integrate(pose(1.4, 1.0, 0.0), 0.4, 0.8, 0.5);
    assert!(
        (q.x - want.x).abs() < 1e-9 && (q.y - want.y).abs() < 1e-9,
        "{q:?} vs {want:?}"
    );
    assert!((q.x - (1.4 + 0.5 * 0.4f64.sin())).abs() < 1e-9);
    assert!((q.y - (1.0 + 0.5 * (1.0 - 0.4f64.cos()))).abs() < 1e-9);
    assert!((q.yaw - 0.4).abs() < 1e-9);
    assert!((r.path_length() - 0.6).abs() < 1e-6, "{}", r.path_length());
    // Turning in place moves nothing; odometry without noise is the truth.
    assert!(r.drive(&w, 0.0, 1.2, 0.25).is_none());
    assert!((r.pose().x - q.x).abs() < 1e-12 && (r.pose().yaw - 0.7).abs() < 1e-9);
    assert_eq!(r.odometry(), r.pose());
}

#[test]
fn collision_with_a_wall_stops_at_first_contact() {
    let w = room();
    // Facing +x from x = 6.5: the inner face of the east wall is at x = 7.5, so the disc of
    // 0.2 m touches it after 0.8 m, i.e. 2.0 s at 0.4 m/s.
    let mut r = Robot::new(RobotParams::default(), &w, pose(6.5, 1.25, 0.0), 1).unwrap();
    assert!(r.drive(&w, 0.4, 0.0, 1.0).is_none());
    let c = r.drive(&w, 0.4, 0.0, 2.0).expect("hits the east wall");
    assert!(
        c.pose.x > 7.3 - 1e-9 && c.pose.x <= 7.3 + 0.004 + 1e-9,
        "{c:?}"
    );
    assert!((c.time - 2.0).abs() <= 0.011, "{c:?}");
    assert!(overlaps(&w, c.pose.x, c.pose.y, 0.2));
    // Frozen where it touched; further commands do nothing.
    let again = r.drive(&w, 0.4, 0.0, 1.0).unwrap();
    assert_eq!(again, c);
    assert_eq!(r.pose(), c.pose);
}

#[test]
fn collision_is_any_overlap_with_a_box() {
    let w = room();
    // The box spans y ∈ [1.5, 2]; passing along y = 1.25 keeps 0.25 m > 0.2 m: no contact.
    let mut r = Robot::new(RobotParams::default(), &w, pose(2.0, 1.25, 0.0), 1).unwrap();
    for _ in 0..40 {
        assert!(r.drive(&w, 0.4, 0.0, 0.25).is_none(), "{:?}", r.pose());
    }
    assert!(r.pose().x > 5.5);
    // Along y = 1.35 the gap is 0.15 m < 0.2 m: contact at the box's west face (x = 4) minus the
    // chord √(0.2² − 0.15²) ≈ 0.132 m.
    let mut r = Robot::new(RobotParams::default(), &w, pose(2.0, 1.35, 0.0), 1).unwrap();
    let c = (0..20)
        .find_map(|_| r.drive(&w, 0.4, 0.0, 0.25))
        .expect("grazes the box");
    let touch = 4.0 - (0.2f64.powi(2) - 0.15f64.powi(2)).sqrt();
    assert!((c.pose.x - touch).abs() < 0.005, "{c:?} vs {touch}");
    // A bigger robot collides where a smaller one passes.
    let big = RobotParams {
        radius: 0.3,
        ..RobotParams::default()
    };
    let mut r = Robot::new(big, &w, pose(2.0, 1.25, 0.0), 1).unwrap();
    assert!((0..20).any(|_| r.drive(&w, 0.4, 0.0, 0.25).is_some()));
}

#[test]
fn starts_inside_walls_and_bad_params_are_refused() {
    let w = room();
    let e = Robot::new(RobotParams::default(), &w, pose(0.6, 1.0, 0.0), 1).unwrap_err();
    assert!(e.to_string().contains("overlaps a wall"), "{e}");
    let bad = RobotParams {
        radius: -1.0,
        ..RobotParams::default()
    };
    assert!(Robot::new(bad, &w, pose(2.0, 1.0, 0.0), 1)
        .unwrap_err()
        .to_string()
        .contains("radius"));
    let bad = RobotParams {
        latency_s: f64::NAN,
        ..RobotParams::default()
    };
    assert!(Robot::new(bad, &w, pose(2.0, 1.0, 0.0), 1).is_err());
}

#[test]
fn latency_delays_the_command() {
    let w = room();
    let p = RobotParams {
        latency_s: 0.1,
        ..RobotParams::default()
    };
    let mut r = Robot::new(p, &w, pose(1.0, 1.0, 0.0), 1).unwrap();
    // The first 0.1 s run the previous command (standing still).
    r.drive(&w, 0.4, 0.0, 0.5);
    assert!(
        (r.pose().x - (1.0 + 0.4 * 0.4)).abs() < 1e-9,
        "{:?}",
        r.pose()
    );
    // Then stop: the robot keeps going for another 0.1 s.
    r.drive(&w, 0.0, 0.0, 0.5);
    assert!(
        (r.pose().x - (1.0 + 0.4 * 0.5)).abs() < 1e-9,
        "{:?}",
        r.pose()
    );
}

#[test]
fn odometry_noise_drifts_reproducibly() {
    let w = room();
    let p = RobotParams {
        odometry_noise: Noise {
            linear: 0.1,
            angular: 0.1,
        },
        ..RobotParams::default()
    };
    let drive = |seed: u64| {
        let mut r = Robot::new(p, &w, pose(1.0, 1.25, 0.0), seed).unwrap();
        for _ in 0..8 {
            r.drive(&w, 0.4, 0.2, 0.5);
        }
        (r.pose(), r.odometry())
    };
    let (truth, odom) = drive(7);
    assert_eq!(drive(7), (truth, odom));
    assert_ne!(drive(8).1, odom);
    // The truth does not depend on the odometry's errors.
    assert_eq!(drive(8).0, truth);
    let err = (odom.x - truth.x).hypot(odom.y - truth.y);
    assert!(err > 1e-4 && err < 0.3, "odometry error {err}");
    // Actuation noise moves the truth itself.
    let noisy = RobotParams {
        actuation_noise: Noise {
            linear: 0.2,
            angular: 0.2,
        },
        ..RobotParams::default()
    };
    let mut r = Robot::new(noisy, &w, pose(1.0, 1.25, 0.0), 7).unwrap();
    r.drive(&w, 0.4, 0.0, 1.0);
    assert!((r.pose().x - 1.4).abs() > 1e-6);
    assert_eq!(r.odometry(), r.pose());
}
