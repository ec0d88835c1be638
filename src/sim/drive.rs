//! Robots that drive the world like the teleoperated and autonomous robots of the GNM
//! datasets: goal to goal along clearance-seeking paths, smoothed by pure pursuit, with
//! turns in place, stops and speed changes, simulated finely and recorded at a fixed rate.
//! The recorded poses are the ground truth the camera saw, in the world frame.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use anyhow::Context as _;

use super::render::Pose;
use super::robot::wrap_angle;
use super::world::World;
use crate::rng::SplitMix64;

/// How a robot drives and how it is recorded.
#[derive(Debug, Clone)]
pub struct DriveParams {
    /// Cruise speed (m/s); each leg and each speed change draws from `speed · [1 − jitter, 1 + jitter]`.
    pub speed: f64,
    pub speed_jitter: f64,
    /// Longitudinal acceleration limit (m/s²).
    pub accel: f64,
    /// Lateral acceleration limit (m/s²): slows the robot in turns.
    pub lat_accel: f64,
    /// Turn-rate limit (rad/s).
    pub yaw_rate: f64,
    /// Chance of stopping at the end of a leg, and stop length range (s).
    pub stop_prob: f64,
    pub stop_secs: (f64, f64),
    /// Mean seconds between cruise-speed changes within a leg.
    pub speed_change_secs: f64,
    /// Robot radius (m); never closer than this to a wall.
    pub radius: f64,
    /// Extra clearance kept by the planner (m), room for pure pursuit's corner cutting.
    pub margin: f64,
    /// Recording rate (Hz) and recorded frames per trajectory.
    pub rate_hz: f64,
    pub frames: usize,
    /// Standard deviation (rad/s, at cruise speed; scaled down with the speed, so a robot at
    /// rest is not turned) of a disturbance added to the pursuit's turn rate: an
    /// Ornstein–Uhlenbeck process with correlation time [`STEER_NOISE_TAU_S`]. Why: a clean
    /// pursuit records only the centre line, and a model trained on it has never seen the
    /// small drifts a deployed robot makes, nor the expert's way back from them, all along the
    /// route (DART, Laskey et al., 2017). The recorded poses are the disturbed ones, so the
    /// labels after a drift are the pursuit's correction. 0 (the presets) draws nothing, so
    /// their drives are the same as before this option existed.
    pub steer_noise: f64,
}

/// Correlation time (s) of [`DriveParams::steer_noise`]: drifts of about a second, the time a
/// deployed robot's heading error takes to build up.
pub const STEER_NOISE_TAU_S: f64 = 1.0;

impl DriveParams {
    pub fn validate(&self) -> anyhow::Result<()> {
        let pos = |v: f64| v > 0.0 && v.is_finite();
        anyhow::ensure!(
            pos(self.speed) && pos(self.accel) && pos(self.lat_accel) && pos(self.yaw_rate),
            "drive: speed, accel, lat_accel and yaw_rate must be positive"
        );
        anyhow::ensure!(
            (0.0..1.0).contains(&self.speed_jitter),
            "drive: speed_jitter must be in [0, 1)"
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.stop_prob)
                && self.stop_secs.0 >= 0.0
                && self.stop_secs.1 >= self.stop_secs.0,
            "drive: bad stop settings"
        );
        anyhow::ensure!(
            pos(self.radius) && self.margin >= 0.0 && pos(self.speed_change_secs),
            "drive: radius and speed_change_secs must be positive, margin ≥ 0"
        );
        anyhow::ensure!(
            pos(self.rate_hz) && self.rate_hz <= 1000.0,
            "drive: rate_hz must be in (0, 1000]"
        );
        anyhow::ensure!(self.frames >= 2, "drive: need at least 2 frames");
        anyhow::ensure!(
            self.steer_noise >= 0.0 && self.steer_noise.is_finite(),
            "drive: steer_noise must be finite and ≥ 0"
        );
        Ok(())
    }
}

/// Where a robot of a given clearance may plan: the largest connected set of cells whose
/// centres keep that clearance, with each cell's clearance for path costs.
pub struct Planner<'w> {
    world: &'w World,
    clear: Vec<f64>,
    free: Vec<usize>,
    ok: Vec<bool>,
    need: f64,
}

#[derive(PartialEq)]
struct Node(f64, usize);
impl Eq for Node {}
impl PartialOrd for Node {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Node {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

const NEIGHBOURS: [(i64, i64); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

impl<'w> Planner<'w> {
    pub fn new(world: &'w World, need: f64) -> anyhow::Result<Self> {
        let (nx, ny) = world.grid_size();
        let cap = need * 4.0 + world.cell();
        let mut clear = vec![0.0; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = world.centre(i as i64, j as i64);
                clear[j * nx + i] = world.clearance(x, y, cap);
            }
        }
        let usable: Vec<bool> = clear.iter().map(|&c| c >= need).collect();
        // Largest 8-connected component (diagonal moves need both side cells usable).
        let mut comp = vec![usize::MAX; nx * ny];
        let mut best: Vec<usize> = Vec::new();
        for start in 0..nx * ny {
            if !usable[start] || comp[start] != usize::MAX {
                continue;
            }
            let mut members = vec![start];
            comp[start] = start;
            let mut k = 0;
            while k < members.len() {
                let c = members[k];
                k += 1;
                for n in Self::moves(nx, ny, &usable, c) {
                    if comp[n.0] == usize::MAX {
                        comp[n.0] = start;
                        members.push(n.0);
                    }
                }
            }
            if members.len() > best.len() {
                best = members;
            }
        }
        anyhow::ensure!(
            best.len() >= 16,
            "drive: the world has no open area where a robot keeps {need:.2} m from the walls"
        );
        let mut ok = vec![false; nx * ny];
        for &c in &best {
            ok[c] = true;
        }
        best.sort_unstable();
        Ok(Self {
            world,
            clear,
            free: best,
            ok,
            need,
        })
    }

    fn moves(
        nx: usize,
        ny: usize,
        ok: &[bool],
        c: usize,
    ) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (i, j) = ((c % nx) as i64, (c / nx) as i64);
        let at = move |i: i64, j: i64| -> Option<usize> {
            (i >= 0 && j >= 0 && i < nx as i64 && j < ny as i64)
                .then(|| j as usize * nx + i as usize)
        };
        NEIGHBOURS.iter().filter_map(move |&(di, dj)| {
            let n = at(i + di, j + dj)?;
            if !ok[n] {
                return None;
            }
            if di != 0 && dj != 0 && !(ok[at(i + di, j)?] && ok[at(i, j + dj)?]) {
                return None;
            }
            Some((
                n,
                if di != 0 && dj != 0 {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                },
            ))
        })
    }

    /// Cells a robot may start from or drive to.
    pub fn free_cells(&self) -> &[usize] {
        &self.free
    }

    fn centre(&self, c: usize) -> (f64, f64) {
        let nx = self.world.grid_size().0;
        self.world.centre((c % nx) as i64, (c / nx) as i64)
    }

    /// Cheapest path between two cells (row-major indices), preferring corridor centres (cost
    /// grows near walls), as the cells visited; None when `to` cannot be reached.
    pub fn cell_path(&self, from: usize, to: usize) -> Option<Vec<usize>> {
        let (nx, ny) = self.world.grid_size();
        if from >= nx * ny || to >= nx * ny || !self.ok[from] || !self.ok[to] {
            return None;
        }
        let mut dist = vec![f64::INFINITY; nx * ny];
        let mut prev = vec![usize::MAX; nx * ny];
        let mut heap = BinaryHeap::new();
        dist[from] = 0.0;
        heap.push(Node(0.0, from));
        while let Some(Node(d, c)) = heap.pop() {
            if c == to {
                break;
            }
            if d > dist[c] {
                continue;
            }
            for (n, len) in Self::moves(nx, ny, &self.ok, c) {
                let penalty = 1.0 + 2.0 * self.need / self.clear[n].max(1e-6);
                let nd = d + len * penalty;
                if nd < dist[n] {
                    dist[n] = nd;
                    prev[n] = c;
                    heap.push(Node(nd, n));
                }
            }
        }
        if dist[to].is_infinite() {
            return None;
        }
        let mut cells = vec![to];
        while *cells.last()? != from {
            cells.push(prev[*cells.last()?]);
        }
        cells.reverse();
        Some(cells)
    }

    /// [`Planner::cell_path`] as cell centres in metres.
    fn path(&self, from: usize, to: usize) -> Option<Vec<(f64, f64)>> {
        Some(
            self.cell_path(from, to)?
                .into_iter()
                .map(|c| self.centre(c))
                .collect(),
        )
    }
}

/// Resamples a polyline at spacing `ds` and smooths it with a moving average of half-width
/// `win` samples (endpoints kept), turning grid zig-zags into drivable curves.
fn smooth_path(pts: &[(f64, f64)], ds: f64, win: usize) -> Vec<(f64, f64)> {
    let mut out = vec![pts[0]];
    let mut carry = 0.0;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let mut s = ds - carry;
        while s <= len {
            let t = s / len;
            out.push((a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t));
            s += ds;
        }
        carry = len - (s - ds);
    }
    if out.last() != pts.last() {
        out.push(*pts.last().unwrap());
    }
    let n = out.len();
    (0..n)
        .map(|k| {
            let h = win.min(k).min(n - 1 - k);
            let (mut sx, mut sy) = (0.0, 0.0);
            for p in &out[k - h..=k + h] {
                sx += p.0;
                sy += p.1;
            }
            let m = (2 * h + 1) as f64;
            (sx / m, sy / m)
        })
        .collect()
}

/// Drives one robot and records `params.frames` poses at `params.rate_hz`.
///
/// Tries a few independent drives (from sub-streams of `rng`) and returns the first that
/// stays collision-free; errors only if the world is too tight for these settings.
pub fn drive(
    planner: &Planner,
    params: &DriveParams,
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    params.validate()?;
    let base = rng.next_u64();
    let mut last_err = None;
    for attempt in 0..8u64 {
        let mut r = SplitMix64::derive(base, &[attempt]);
        match drive_once(planner, params, &mut r) {
            Ok(p) => return Ok(p),
            Err(e) => last_err = Some(e),
        }
    }
    Err(last_err
        .unwrap()
        .context("drive: no collision-free drive in 8 attempts"))
}

/// A robot being driven and recorded: the state that persists across legs.
struct Recorder<'p> {
    params: &'p DriveParams,
    pose: Pose,
    v: f64,
    frames: Vec<Pose>,
    /// Simulation steps so far, and the cap that declares the robot stuck.
    step: usize,
    max_steps: usize,
    /// Frames to record before stopping (`usize::MAX`: until the route ends).
    max_frames: usize,
}

/// Simulation steps per recorded frame.
const SUB: usize = 10;

impl<'p> Recorder<'p> {
    /// At rest at `start`, which is the first frame.
    fn new(params: &'p DriveParams, start: Pose, max_steps: usize, max_frames: usize) -> Self {
        Recorder {
            params,
            pose: start,
            v: 0.0,
            frames: vec![start],
            step: 0,
            max_steps,
            max_frames,
        }
    }

    fn full(&self) -> bool {
        self.frames.len() >= self.max_frames
    }

    /// Follows `path` (smoothed, spacing `ds`) by pure pursuit to its end; returns early once
    /// `max_frames` frames are recorded.
    fn follow(
        &mut self,
        world: &World,
        path: &[(f64, f64)],
        ds: f64,
        rng: &mut SplitMix64,
    ) -> anyhow::Result<()> {
        let params = self.params;
        let dt = 1.0 / (params.rate_hz * SUB as f64);
        let pose = &mut self.pose;
        let v = &mut self.v;
        let mut near = 0usize;
        let mut cruise =
            params.speed * rng.uniform(1.0 - params.speed_jitter, 1.0 + params.speed_jitter);
        let mut turning_in_place = false;
        // The steering disturbance (rad/s): its decay and innovation per simulation step.
        let mut noise = 0.0;
        let decay = (-dt / STEER_NOISE_TAU_S).exp();
        let innovation = params.steer_noise * (1.0 - decay * decay).sqrt();
        loop {
            // Closest path point, searched forward only (the path does not revisit itself).
            let d2 = |k: usize| (path[k].0 - pose.x).powi(2) + (path[k].1 - pose.y).powi(2);
            let mut k = near;
            while k + 1 < path.len() && k < near + 40 {
                k += 1;
                if d2(k) < d2(near) {
                    near = k;
                }
            }
            let remaining = (path.len() - 1 - near) as f64 * ds;
            if remaining < ds * 1.5 && *v < 0.05 {
                return Ok(());
            }
            let look = (0.8 * *v + 2.0 * world.cell()).max(0.5);
            let ahead = (near + (look / ds).ceil() as usize).min(path.len() - 1);
            let (tx, ty) = path[ahead];
            let alpha = wrap_angle((ty - pose.y).atan2(tx - pose.x) - pose.yaw);
            let dist = ((tx - pose.x).powi(2) + (ty - pose.y).powi(2))
                .sqrt()
                .max(1e-6);
            if rng.next_f64() < dt / params.speed_change_secs {
                cruise = params.speed
                    * rng.uniform(1.0 - params.speed_jitter, 1.0 + params.speed_jitter);
            }
            // Turn in place when facing well away from the path (as at the start of a leg).
            if alpha.abs() > 1.2 {
                turning_in_place = true;
            } else if alpha.abs() < 0.2 {
                turning_in_place = false;
            }
            let kappa = 2.0 * alpha.sin() / dist;
            let mut v_target = if turning_in_place { 0.0 } else { cruise };
            v_target = v_target
                .min((params.lat_accel / kappa.abs().max(1e-9)).sqrt())
                .min((params.yaw_rate / kappa.abs().max(1e-9)).max(0.0))
                .min((2.0 * params.accel * remaining).sqrt());
            *v += (v_target - *v).clamp(-params.accel * dt, params.accel * dt);
            if params.steer_noise > 0.0 {
                noise = decay * noise + innovation * rng.normal();
            }
            let omega = if turning_in_place && *v < 0.05 {
                params.yaw_rate * alpha.signum()
            } else {
                (*v * kappa + noise * (*v / params.speed).min(1.0))
                    .clamp(-params.yaw_rate, params.yaw_rate)
            };
            // Exact unicycle integration over dt (arc of constant v, ω).
            let yaw1 = pose.yaw + omega * dt;
            if omega.abs() > 1e-9 {
                pose.x += *v / omega * (yaw1.sin() - pose.yaw.sin());
                pose.y -= *v / omega * (yaw1.cos() - pose.yaw.cos());
            } else {
                pose.x += *v * dt * pose.yaw.cos();
                pose.y += *v * dt * pose.yaw.sin();
            }
            pose.yaw = wrap_angle(yaw1);
            let c = world.clearance(pose.x, pose.y, params.radius * 2.0);
            anyhow::ensure!(
                c >= params.radius,
                "drive: robot came within {c:.3} m of a wall at ({:.2}, {:.2})",
                pose.x,
                pose.y
            );
            self.step += 1;
            anyhow::ensure!(self.step < self.max_steps, "drive: robot is stuck");
            if self.step.is_multiple_of(SUB) {
                self.frames.push(*pose);
                if self.frames.len() >= self.max_frames {
                    return Ok(());
                }
            }
        }
    }
}

/// The smoothing window (in path samples of `ds`) a robot with this margin drives on.
fn smoothing(world: &World, params: &DriveParams) -> (f64, usize) {
    let ds = world.cell() / 4.0;
    (ds, ((params.margin.max(0.1) * 2.0) / ds).round() as usize)
}

fn drive_once(
    planner: &Planner,
    params: &DriveParams,
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    let world = planner.world;
    let free = planner.free_cells();
    let mut cell = free[rng.below(free.len() as u64) as usize];
    let (x0, y0) = planner.centre(cell);
    let pose = Pose {
        x: x0,
        y: y0,
        yaw: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
    };
    let mut rec = Recorder::new(params, pose, params.frames * SUB * 50, params.frames);
    let (ds, win) = smoothing(world, params);
    while !rec.full() {
        // Next leg: a goal at least a few metres away.
        let (gx, gy) = planner.centre(cell);
        let goal = (0..32)
            .map(|_| free[rng.below(free.len() as u64) as usize])
            .find(|&g| {
                let (x, y) = planner.centre(g);
                ((x - gx).powi(2) + (y - gy).powi(2)).sqrt() > 3.0 * params.speed.max(1.0)
            })
            .unwrap_or(free[rng.below(free.len() as u64) as usize]);
        let Some(raw) = planner.path(cell, goal) else {
            anyhow::bail!("drive: no path between free cells");
        };
        let mut raw = raw;
        raw[0] = (rec.pose.x, rec.pose.y);
        if raw.len() < 2 {
            cell = goal;
            continue;
        }
        let path = smooth_path(&raw, ds, win);
        rec.follow(world, &path, ds, rng)?;
        if rec.full() {
            return Ok(rec.frames);
        }
        cell = goal;
        // A stop at the goal: hold the pose for some recorded frames.
        if rng.next_f64() < params.stop_prob {
            let secs = rng.uniform(params.stop_secs.0, params.stop_secs.1);
            let n = (secs * params.rate_hz).round() as usize;
            for _ in 0..n {
                rec.step += SUB;
                rec.frames.push(rec.pose);
                if rec.full() {
                    return Ok(rec.frames);
                }
            }
        }
    }
    Ok(rec.frames)
}

/// Drives one recorded route from `start` through the points `via` (metres) in order, the last
/// being the destination, along the planner's clearance-seeking path smoothed into one curve
/// (no stop at intermediate points). Records a frame every `1 / rate_hz` s until the robot has
/// stopped at the end; `params.frames` is ignored. This is how a user records a topological map:
/// one teleoperated drive along the route. Uses `rng` only through the speed jitter and changes
/// of `params` (none when `speed_jitter` is 0).
pub fn drive_route(
    planner: &Planner,
    params: &DriveParams,
    start: Pose,
    via: &[(f64, f64)],
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    params.validate()?;
    anyhow::ensure!(
        !via.is_empty(),
        "drive: a route needs at least one point to drive to"
    );
    let world = planner.world;
    let cell_at = |x: f64, y: f64, what: &str| -> anyhow::Result<usize> {
        let (i, j) = world.cell_of(x, y);
        let (nx, ny) = world.grid_size();
        anyhow::ensure!(
            i >= 0 && j >= 0 && (i as usize) < nx && (j as usize) < ny,
            "drive: {what} ({x:.2}, {y:.2}) is outside the world"
        );
        let c = j as usize * nx + i as usize;
        anyhow::ensure!(
            planner.ok[c],
            "drive: {what} ({x:.2}, {y:.2}) is not in the open area where the robot keeps {:.2} m from walls",
            planner.need
        );
        Ok(c)
    };
    let mut cell = cell_at(start.x, start.y, "route start")?;
    let mut raw: Vec<(f64, f64)> = vec![(start.x, start.y)];
    for (k, &(x, y)) in via.iter().enumerate() {
        let goal = cell_at(x, y, &format!("route point {k}"))?;
        let leg = planner
            .path(cell, goal)
            .ok_or_else(|| anyhow::anyhow!("drive: no path to route point {k} ({x:.2}, {y:.2})"))?;
        // The leg's first cell centre is where the previous leg ended; the exact points replace
        // the last cell centre.
        raw.extend(leg.into_iter().skip(1));
        if raw.len() > 1 {
            raw.pop();
        }
        raw.push((x, y));
        cell = goal;
    }
    raw.dedup();
    anyhow::ensure!(raw.len() >= 2, "drive: the route has no length");
    let (ds, win) = smoothing(world, params);
    let path = smooth_path(&raw, ds, win);
    let length = path.len() as f64 * ds;
    // Generous: ten times the cruise time plus a minute of turning.
    let max_steps = ((10.0 * length / params.speed + 60.0) * params.rate_hz * SUB as f64) as usize;
    let mut rec = Recorder::new(params, start, max_steps, usize::MAX);
    rec.follow(world, &path, ds, rng)?;
    // The final pose, if the robot moved since the last recorded frame.
    if rec.frames.last() != Some(&rec.pose) {
        rec.frames.push(rec.pose);
    }
    Ok(rec.frames)
}

/// A recovery drive: the robot starts off a recorded route, displaced sideways and turned as a
/// deployed robot drifts, and drives back onto it and along it by the same pure pursuit,
/// recording at most `max_frames` frames. Recorded routes alone show only the centre line, so a
/// model trained on them has never seen the way back from a drift; these drives label it with
/// the expert's return. Starts at a random arc of `route` (its recorded poses); the offset is
/// up to `max_offset` metres (shrunk until the robot keeps `params.radius` from walls) and the
/// heading error up to `max_turn` radians. Tries 12 draws, halving the push every 4;
/// errors if none stays clear.
pub fn drive_recovery(
    world: &World,
    params: &DriveParams,
    route: &[Pose],
    (max_offset, max_turn): (f64, f64),
    max_frames: usize,
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    params.validate()?;
    anyhow::ensure!(
        route.len() >= 8,
        "drive: the route is too short to recover onto"
    );
    let (ds, _) = smoothing(world, params);
    let mut last_err = None;
    for attempt in 0..12 {
        // A fast robot cannot recover from every push: halve the push every 4 failures.
        let push = 0.5f64.powi(attempt / 4);
        // Leave room after the start to return and then follow for a while.
        let k = rng.below((route.len() * 3 / 4) as u64) as usize;
        let p = route[k];
        let side = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
        let mut off = side * rng.uniform(0.3, 1.0) * max_offset * push;
        let turn = rng.uniform(-max_turn, max_turn) * push;
        let mut start = None;
        for _ in 0..6 {
            let q = Pose {
                yaw: wrap_angle(p.yaw + turn),
                ..p.beside(off)
            };
            if world.clearance(q.x, q.y, 1.0) >= params.radius + 0.03 {
                start = Some(q);
                break;
            }
            off *= 0.6;
        }
        let Some(start) = start else { continue };
        match follow_from(
            world,
            params,
            ds,
            &route[k..],
            (start, 0.0),
            max_frames,
            rng,
        ) {
            Ok(frames) => return Ok(frames),
            Err(e) => last_err = Some(e),
        }
    }
    Err(last_err
        .unwrap_or_else(|| anyhow::anyhow!("no clear start off the route"))
        .context("drive: no collision-free recovery drive in 12 attempts"))
}

/// The expert's way back from a pose a model drove to (DAgger): from `start`, moving at
/// `speed` m/s as the model was (a start from rest would teach that a robot at rest turns
/// sharply, which is what a deployed robot is at its first step), the same pure pursuit as
/// [`drive_recovery`] onto `route[rejoin..]` and along it, at most `max_frames` frames. Errors
/// (naming the pose) when the start is inside a wall or the way back collides.
#[allow(clippy::too_many_arguments)]
pub fn drive_back(
    world: &World,
    params: &DriveParams,
    route: &[Pose],
    rejoin: usize,
    start: Pose,
    speed: f64,
    max_frames: usize,
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    params.validate()?;
    anyhow::ensure!(
        rejoin + 2 <= route.len(),
        "drive: rejoin index {rejoin} leaves less than 2 poses of a {}-pose route",
        route.len()
    );
    anyhow::ensure!(
        world.clearance(start.x, start.y, 1.0) >= params.radius,
        "drive: the start ({:.2}, {:.2}) is within the robot radius of a wall",
        start.x,
        start.y
    );
    let (ds, _) = smoothing(world, params);
    let speed = speed.clamp(0.0, params.speed * (1.0 + params.speed_jitter));
    let from = (start, speed);
    follow_from(world, params, ds, &route[rejoin..], from, max_frames, rng).with_context(|| {
        format!(
            "drive: no collision-free way back from ({:.2}, {:.2}, {:.2} rad)",
            start.x, start.y, start.yaw
        )
    })
}

/// Pure pursuit from `start` (pose, speed) along the recorded `route` (resampled every `ds`,
/// not smoothed again: the recording already is the smoothed, cornered path, and smoothing it
/// twice cuts corners closer to the walls).
fn follow_from(
    world: &World,
    params: &DriveParams,
    ds: f64,
    route: &[Pose],
    (start, speed): (Pose, f64),
    max_frames: usize,
    rng: &mut SplitMix64,
) -> anyhow::Result<Vec<Pose>> {
    let raw: Vec<(f64, f64)> = route.iter().map(|q| (q.x, q.y)).collect();
    let path = smooth_path(&raw, ds, 0);
    let mut rec = Recorder::new(params, start, max_frames * SUB * 20, max_frames);
    rec.v = speed;
    rec.follow(world, &path, ds, rng)?;
    Ok(rec.frames)
}

/// Mean distance between consecutive recorded positions (metres per frame).
pub fn mean_step(poses: &[Pose]) -> f64 {
    if poses.len() < 2 {
        return 0.0;
    }
    let total: f64 = poses
        .windows(2)
        .map(|w| ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt())
        .sum();
    total / (poses.len() - 1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::WorldParams;

    #[test]
    fn smoothing_keeps_endpoints_and_spacing() {
        let pts = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)];
        let s = smooth_path(&pts, 0.1, 3);
        assert_eq!(s[0], (0.0, 0.0));
        assert_eq!(*s.last().unwrap(), (1.0, 1.0));
        assert!((s.len() as i64 - 21).abs() <= 1, "{}", s.len());
    }

    #[test]
    fn drives_are_collision_free_and_seeded() {
        let world = World::generate(&WorldParams::indoor(), 3).unwrap();
        let p = DriveParams {
            speed: 0.5,
            speed_jitter: 0.3,
            accel: 1.0,
            lat_accel: 1.0,
            yaw_rate: 1.2,
            stop_prob: 0.3,
            stop_secs: (0.5, 1.5),
            speed_change_secs: 4.0,
            radius: 0.2,
            margin: 0.15,
            rate_hz: 4.0,
            frames: 120,
            steer_noise: 0.0,
        };
        let planner = Planner::new(&world, p.radius + p.margin).unwrap();
        let a = drive(&planner, &p, &mut SplitMix64::new(5)).unwrap();
        let b = drive(&planner, &p, &mut SplitMix64::new(5)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 120);
        for q in &a {
            assert!(world.clearance(q.x, q.y, 1.0) >= 0.2);
        }
        let m = mean_step(&a);
        assert!(m > 0.05 && m < 0.2, "mean step {m}");
    }

    /// Metres from (x, y) to the nearest recorded pose of `route`.
    fn off_route(route: &[Pose], x: f64, y: f64) -> f64 {
        route
            .iter()
            .map(|r| ((r.x - x).powi(2) + (r.y - y).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn recovery_drives_return_to_the_route() {
        use crate::sim::{Scenario, ScenarioKind};
        let sc = Scenario::new(ScenarioKind::SharpTurn, 3).unwrap();
        let off = |x: f64, y: f64| off_route(&sc.recording, x, y);
        let mut starts = Vec::new();
        for seed in 0..6 {
            let mut rng = SplitMix64::new(seed);
            let d = drive_recovery(
                &sc.world,
                &sc.drive,
                &sc.recording,
                (0.35, 0.6),
                120,
                &mut rng,
            )
            .unwrap();
            assert!(d.len() > 20 && d.len() <= 120, "{} frames", d.len());
            for q in &d {
                assert!(sc.world.clearance(q.x, q.y, 1.0) >= sc.drive.radius);
            }
            starts.push(off(d[0].x, d[0].y));
            // Back on the route (within 8 cm) by the last quarter of the drive.
            let tail = &d[d.len() * 3 / 4..];
            let worst = tail.iter().map(|q| off(q.x, q.y)).fold(0.0, f64::max);
            assert!(
                worst < 0.08,
                "seed {seed}: still {worst:.3} m off at the end"
            );
        }
        // The starts are off the route by decimetres, not all at the same distance.
        let max = starts.iter().cloned().fold(0.0, f64::max);
        assert!(max > 0.15, "starts {starts:?}");
    }

    #[test]
    fn steering_disturbance_keeps_drives_clear_and_drifting() {
        use crate::sim::{Scenario, ScenarioKind};
        let sc = Scenario::new(ScenarioKind::Rooms, 3).unwrap();
        let off = |q: &Pose| off_route(&sc.recording, q.x, q.y);
        let noisy = DriveParams {
            steer_noise: 0.3,
            ..sc.drive.clone()
        };
        let recover = |p: &DriveParams, seed: u64| {
            drive_recovery(
                &sc.world,
                p,
                &sc.recording,
                (0.35, 0.6),
                160,
                &mut SplitMix64::new(seed),
            )
            .unwrap()
        };
        let (mut clean_tail, mut noisy_tail) = (Vec::new(), Vec::new());
        for seed in 0..4 {
            let a = recover(&noisy, seed);
            assert_eq!(a, recover(&noisy, seed), "seeded");
            for q in &a {
                assert!(sc.world.clearance(q.x, q.y, 1.0) >= sc.drive.radius);
            }
            let b = recover(&sc.drive, seed);
            clean_tail.extend(b[b.len() / 2..].iter().map(off));
            noisy_tail.extend(a[a.len() / 2..].iter().map(off));
        }
        // Back on the route, the clean pursuit stays near its centre line (cutting corners by
        // centimetres); the disturbed one keeps drifting off it by decimetres and coming back.
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (c, n) = (mean(&clean_tail), mean(&noisy_tail));
        assert!(c < 0.1, "clean pursuit {c:.3} m off the route");
        assert!(
            n > 2.0 * c && n < 0.5,
            "disturbed pursuit {n:.3} m off the route, clean {c:.3}"
        );
        let bad = DriveParams {
            steer_noise: -1.0,
            ..sc.drive.clone()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("steer_noise"), "{err}");
    }
}
