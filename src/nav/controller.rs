//! Waypoint → velocity command, the law the ViNT family deploys with (`pd_controller.py`):
//! reach the waypoint in one control period, v = dx/Δt and ω = atan2(dy, dx)/Δt, then clip.
//!
//! atan2 where the authors write `np.arctan(dy / dx)`: the two agree for every waypoint ahead of
//! the robot (dx > 0), which is all a forward-driving policy publishes. For a waypoint behind
//! (dx < 0) arctan folds the angle into (−π/2, π/2) and turns the robot away from it, and dx = 0
//! divides by zero; atan2 turns towards it (v is clipped to 0, so the robot turns in place).
//!
//! Conventions (ROS REP 103, the training data's robot frame): x forward, y left, ω > 0 turns
//! counter-clockwise (towards +y).

use super::NavConfig;

/// Below this many metres a coordinate counts as zero, as in the deployment code (`EPS = 1e-8`
/// there; looser here because waypoints arrive as f32).
const EPS: f32 = 1e-6;

/// A velocity command: linear (m/s, forward) and angular (rad/s, CCW positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Velocity {
    pub v: f32,
    pub omega: f32,
}

/// The command that drives the robot to `waypoint` = `[x, y, cos ψ, sin ψ]` (metres, robot frame)
/// within one control period Δt = 1/f_ctrl.
///
/// - v = dx/Δt clipped to `[0, v_max]`: the robot never reverses; a waypoint behind it is reached
///   by turning, as in the authors' controller;
/// - ω = atan2(dy, dx)/Δt clipped to `[−ω_max, ω_max]`;
/// - a waypoint at the robot's position turns it in place towards the waypoint's heading ψ.
///
/// Non-finite inputs give a zero command rather than propagating NaN to the motors.
pub fn velocity_command(waypoint: [f32; 4], config: &NavConfig) -> Velocity {
    let [dx, dy, hc, hs] = waypoint;
    if !waypoint.iter().all(|v| v.is_finite()) {
        return Velocity { v: 0.0, omega: 0.0 };
    }
    let dt = config.control_period();
    let (v, omega) = if dx.abs() < EPS && dy.abs() < EPS {
        (0.0, hs.atan2(hc) / dt)
    } else {
        (dx / dt, dy.atan2(dx) / dt)
    };
    let vmax = config.max_linear_velocity;
    let wmax = config.max_angular_velocity;
    Velocity {
        v: v.clamp(0.0, vmax),
        omega: omega.clamp(-wmax, wmax),
    }
}
