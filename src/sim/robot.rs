//! A simulated robot under velocity commands: a disc of `radius` with unicycle kinematics,
//! integrated finely (100 Hz by default) while a commanded (v, ω) is held for one control period,
//! as a robot's motor controller does between navigation steps.
//!
//! Collision is any overlap of the disc with a wall or box cell, checked at every integration
//! step; it freezes the robot where it first touched, and a trial ends there. Odometry is the
//! executed motion integrated with optional seeded errors, so the navigator's action history can
//! drift from the truth; actuation can be noisy and late. All noise is off by default.

use std::collections::VecDeque;

use super::render::Pose;
use super::world::World;
use crate::rng::SplitMix64;

/// Relative errors, drawn once per control period from N(0, σ²).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Noise {
    /// On the linear velocity (0.05 = 5 % standard deviation).
    pub linear: f64,
    /// On the angular velocity.
    pub angular: f64,
}

/// How the simulated robot moves and senses its motion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotParams {
    /// Disc radius (m): the footprint checked against walls.
    pub radius: f64,
    /// Integration rate (Hz) of the kinematics and of the collision check.
    pub sim_rate_hz: f64,
    /// Error of the executed velocity against the command.
    pub actuation_noise: Noise,
    /// Seconds between a command and its effect; the previous command runs meanwhile.
    pub latency_s: f64,
    /// Error of the odometry against the executed motion (accumulates as drift).
    pub odometry_noise: Noise,
}

impl Default for RobotParams {
    /// A small indoor robot (0.2 m radius, like the `synth_slow` dataset's), noise-free.
    fn default() -> Self {
        Self {
            radius: 0.2,
            sim_rate_hz: 100.0,
            actuation_noise: Noise::default(),
            latency_s: 0.0,
            odometry_noise: Noise::default(),
        }
    }
}

impl RobotParams {
    pub fn validate(&self) -> anyhow::Result<()> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        anyhow::ensure!(
            self.radius.is_finite() && self.radius > 0.0,
            "robot: radius must be positive, got {}",
            self.radius
        );
        anyhow::ensure!(
            self.sim_rate_hz.is_finite() && (1.0..=10_000.0).contains(&self.sim_rate_hz),
            "robot: sim_rate_hz must be in 1..=10000, got {}",
            self.sim_rate_hz
        );
        anyhow::ensure!(
            ok(self.latency_s) && self.latency_s <= 10.0,
            "robot: latency_s must be in [0, 10], got {}",
            self.latency_s
        );
        for (name, n) in [
            ("actuation_noise", self.actuation_noise),
            ("odometry_noise", self.odometry_noise),
        ] {
            anyhow::ensure!(
                ok(n.linear) && ok(n.angular) && n.linear < 1.0 && n.angular < 1.0,
                "robot: {name} must be in [0, 1), got {n:?}"
            );
        }
        Ok(())
    }
}

/// Where and when the robot first overlapped an obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collision {
    /// Seconds since the robot was created.
    pub time: f64,
    pub pose: Pose,
}

/// Whether a disc of `radius` at (x, y) overlaps any wall cell of `world`.
pub fn overlaps(world: &World, x: f64, y: f64, radius: f64) -> bool {
    world.clearance(x, y, radius) < radius
}

/// Exact unicycle motion over `dt` at constant (v, ω): an arc, or a segment when ω ≈ 0.
pub fn integrate(p: Pose, v: f64, omega: f64, dt: f64) -> Pose {
    let yaw1 = p.yaw + omega * dt;
    let (x, y) = if omega.abs() > 1e-9 {
        (
            p.x + v / omega * (yaw1.sin() - p.yaw.sin()),
            p.y - v / omega * (yaw1.cos() - p.yaw.cos()),
        )
    } else {
        (p.x + v * dt * p.yaw.cos(), p.y + v * dt * p.yaw.sin())
    };
    Pose {
        x,
        y,
        yaw: wrap_angle(yaw1),
    }
}

/// An angle in [−π, π).
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    a - t * ((a + std::f64::consts::PI) / t).floor()
}

/// The simulated robot: true pose, odometry, and the commands in flight.
#[derive(Debug, Clone)]
pub struct Robot {
    params: RobotParams,
    pose: Pose,
    odometry: Pose,
    time: f64,
    path_length: f64,
    /// Executed (v, ω) and, for the odometry, its own erroneous reading of it.
    active: (f64, f64),
    /// Commands not yet in effect: (time they take effect, v, ω).
    pending: VecDeque<(f64, f64, f64)>,
    collision: Option<Collision>,
    rng: SplitMix64,
}

impl Robot {
    /// A robot at `start`, its odometry frame equal to the world frame at start. `seed` drives
    /// the noise (unused when all noise is zero). Refuses a start that already overlaps a wall.
    pub fn new(params: RobotParams, world: &World, start: Pose, seed: u64) -> anyhow::Result<Self> {
        params.validate()?;
        anyhow::ensure!(
            start.x.is_finite() && start.y.is_finite() && start.yaw.is_finite(),
            "robot: start pose is not finite: {start:?}"
        );
        anyhow::ensure!(
            !overlaps(world, start.x, start.y, params.radius),
            "robot: start ({:.2}, {:.2}) overlaps a wall at radius {} m",
            start.x,
            start.y,
            params.radius
        );
        Ok(Self {
            params,
            pose: start,
            odometry: start,
            time: 0.0,
            path_length: 0.0,
            active: (0.0, 0.0),
            pending: VecDeque::new(),
            collision: None,
            rng: SplitMix64::named(seed, "sim/robot"),
        })
    }

    pub fn params(&self) -> &RobotParams {
        &self.params
    }

    /// The true pose (what the camera sees from).
    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// The odometry estimate (what the navigator is told).
    pub fn odometry(&self) -> Pose {
        self.odometry
    }

    /// Seconds simulated so far.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Metres driven (true path, integrated at the simulation rate).
    pub fn path_length(&self) -> f64 {
        self.path_length
    }

    pub fn collision(&self) -> Option<Collision> {
        self.collision
    }

    /// Commands (v, ω) and holds it for `period` seconds in `world`, integrating at
    /// `sim_rate_hz`. Returns the collision if the disc touched an obstacle (the robot then stays
    /// where it touched; later calls do nothing and return it again).
    pub fn drive(&mut self, world: &World, v: f64, omega: f64, period: f64) -> Option<Collision> {
        if self.collision.is_some() {
            return self.collision;
        }
        let (v, omega) = if v.is_finite() && omega.is_finite() {
            (v, omega)
        } else {
            (0.0, 0.0)
        };
        let n = self.params.actuation_noise;
        let (gv, gw) = (
            1.0 + n.linear * self.rng.normal(),
            1.0 + n.angular * self.rng.normal(),
        );
        let o = self.params.odometry_noise;
        let (ov, ow) = (
            1.0 + o.linear * self.rng.normal(),
            1.0 + o.angular * self.rng.normal(),
        );
        self.pending
            .push_back((self.time + self.params.latency_s, v * gv, omega * gw));
        let steps = (period * self.params.sim_rate_hz).round().max(1.0) as usize;
        let dt = period / steps as f64;
        for _ in 0..steps {
            // A command takes effect at the first step that starts at or after its time.
            while let Some(&(at, pv, pw)) = self.pending.front() {
                if at > self.time + 1e-9 {
                    break;
                }
                self.active = (pv, pw);
                self.pending.pop_front();
            }
            let (av, aw) = self.active;
            let next = integrate(self.pose, av, aw, dt);
            self.odometry = integrate(self.odometry, av * ov, aw * ow, dt);
            self.path_length += (next.x - self.pose.x).hypot(next.y - self.pose.y);
            self.pose = next;
            self.time += dt;
            if overlaps(world, next.x, next.y, self.params.radius) {
                let c = Collision {
                    time: self.time,
                    pose: next,
                };
                self.collision = Some(c);
                return Some(c);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integration_follows_arcs() {
        let p = Pose {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        };
        // Quarter circle of radius 1: v = 1, ω = 1 for π/2 s ends at (1, 1) heading +y.
        let q = integrate(p, 1.0, 1.0, std::f64::consts::FRAC_PI_2);
        assert!((q.x - 1.0).abs() < 1e-12 && (q.y - 1.0).abs() < 1e-12);
        assert!((q.yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let s = integrate(p, 2.0, 0.0, 0.5);
        assert_eq!((s.x, s.y, s.yaw), (1.0, 0.0, 0.0));
        assert!((wrap_angle(3.0 * std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12);
    }
}
