//! The paper's deployment experiments as seeded scenarios: a world, a start pose, a goal, and the
//! reference drive a user would record the topological map from.
//!
//! - `sharp_turn`: a closed hallway with a 90° corner (the step-size experiment);
//! - `rooms`: 15–40 m through at least two doors of a generated building (zero-shot deployment);
//! - `loop`: a ring corridor; the map is one lap and the robot drives it five times;
//! - `door_closed`: a route through a door that is open in the map, closed at deployment, and
//!   reopens a fixed time after the robot comes near it (the paper's "dynamic perturbation").
//!
//! The reference drive is [`drive_route`]: the dataset robots' planner and pure pursuit at a
//! recording speed, recorded at a fixed rate, exactly as a person teleoperating the route once.

use std::fmt;
use std::str::FromStr;

use super::drive::{drive_route, DriveParams, Planner};
use super::render::Pose;
use super::robot::overlaps;
use super::route::Route;
use super::world::{Material, Pattern, World, WorldParams};
use crate::geometry::{distance, Point};
use crate::rng::SplitMix64;

/// Which experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ScenarioKind {
    SharpTurn,
    Rooms,
    Loop,
    DoorClosed,
}

impl ScenarioKind {
    pub const ALL: [ScenarioKind; 4] = [
        ScenarioKind::SharpTurn,
        ScenarioKind::Rooms,
        ScenarioKind::Loop,
        ScenarioKind::DoorClosed,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::SharpTurn => "sharp_turn",
            ScenarioKind::Rooms => "rooms",
            ScenarioKind::Loop => "loop",
            ScenarioKind::DoorClosed => "door_closed",
        }
    }
}

impl fmt::Display for ScenarioKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ScenarioKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ScenarioKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown scenario {s:?} (known: {})",
                    ScenarioKind::ALL.map(|k| k.name()).join(", ")
                )
            })
    }
}

/// A door that is open when the map is recorded and closed at deployment until `reopen_after_s`
/// seconds after the robot first comes within `trigger_m` of it. Triggered by the robot rather
/// than at a fixed time so that it is still closed when a slow robot arrives.
#[derive(Debug, Clone, PartialEq)]
pub struct Door {
    /// Grid cells the door fills when closed.
    pub cells: Vec<(usize, usize)>,
    /// Its wall material in [`Scenario::world`] (a material no other cell uses).
    pub material: u16,
    pub centre: Point,
    pub trigger_m: f64,
    pub reopen_after_s: f64,
}

impl Door {
    /// Sets the door's cells in `world` (a copy of the scenario's world) closed or open.
    pub fn apply(&self, world: &mut World, closed: bool) -> anyhow::Result<()> {
        for &(i, j) in &self.cells {
            world.set_cell(i, j, closed.then_some(self.material))?;
        }
        Ok(())
    }
}

/// Settings of the reference drive and the robot that scenarios are made for.
#[derive(Debug, Clone)]
pub struct ScenarioConfig {
    /// The recording drive (speed, rate, clearance); `frames` is unused.
    pub drive: DriveParams,
    /// Laps of the `loop` scenario.
    pub loop_laps: usize,
    /// The `door_closed` door's timer.
    pub door_trigger_m: f64,
    pub door_reopen_after_s: f64,
}

impl Default for ScenarioConfig {
    /// Recorded at 0.4 m/s and 4 Hz (the paper's default cell: 0.1 m a frame) by a 0.2 m robot
    /// keeping 0.15 m extra from walls, without stops or speed changes; five laps; the door
    /// reopens 10 s after the robot comes within 1.5 m.
    fn default() -> Self {
        Self {
            drive: DriveParams {
                speed: 0.4,
                speed_jitter: 0.0,
                accel: 0.8,
                lat_accel: 0.5,
                yaw_rate: 1.0,
                stop_prob: 0.0,
                stop_secs: (0.0, 0.0),
                speed_change_secs: 1e12,
                radius: 0.2,
                margin: 0.15,
                rate_hz: 4.0,
                frames: 2,
                steer_noise: 0.0,
            },
            loop_laps: 5,
            door_trigger_m: 1.5,
            door_reopen_after_s: 10.0,
        }
    }
}

/// One seeded experiment.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub kind: ScenarioKind,
    pub seed: u64,
    /// The world as it was when the map was recorded (every door open).
    pub world: World,
    pub start: Pose,
    pub goal: Point,
    /// The recorded reference drive, one pose per `1 / drive.rate_hz` s (one lap of a loop).
    pub recording: Vec<Pose>,
    pub drive: DriveParams,
    /// Times the route is driven (5 for `loop`, else 1).
    pub laps: usize,
    /// The door closed at deployment (`door_closed` only).
    pub door: Option<Door>,
}

/// The hallway look of the hand-built scenarios: the indoor building's textures at 0.25 m cells.
fn fine_indoor() -> WorldParams {
    WorldParams {
        cell: 0.25,
        ..WorldParams::indoor()
    }
}

/// A free/wall grid being carved, turned into a [`World`] with one material per 1.5 m block of
/// wall (so a corridor's walls change look every metre or two, like a building's).
struct Carve {
    nx: usize,
    ny: usize,
    free: Vec<bool>,
}

impl Carve {
    fn new(nx: usize, ny: usize) -> Self {
        Self {
            nx,
            ny,
            free: vec![false; nx * ny],
        }
    }

    /// Frees cells `[i0, i1) × [j0, j1)`.
    fn open(&mut self, i0: usize, j0: usize, i1: usize, j1: usize) {
        for j in j0..j1.min(self.ny) {
            for i in i0..i1.min(self.nx) {
                self.free[j * self.nx + i] = true;
            }
        }
    }

    fn into_world(self, params: &WorldParams, seed: u64) -> anyhow::Result<World> {
        let block = ((1.5 / params.cell).round() as usize).max(1);
        let bx = self.nx.div_ceil(block) as u32;
        let walls: Vec<Option<u32>> = (0..self.nx * self.ny)
            .map(|k| {
                let (i, j) = (k % self.nx, k / self.nx);
                (!self.free[k]).then_some((j / block) as u32 * bx + (i / block) as u32)
            })
            .collect();
        World::from_walls(
            self.nx,
            self.ny,
            &walls,
            &vec![0; self.nx * self.ny],
            params,
            seed,
        )
    }
}

/// Heading from `a` towards the first point of `path` at least `ahead` metres away.
fn heading_along(a: Point, path: &[Point], ahead: f64) -> f64 {
    let p = path
        .iter()
        .find(|&&p| distance(a, p) >= ahead)
        .or(path.last())
        .copied()
        .unwrap_or(a);
    (p[1] - a[1]).atan2(p[0] - a[0])
}

impl Scenario {
    /// The scenario `kind` under `seed` with the default recording settings.
    pub fn new(kind: ScenarioKind, seed: u64) -> anyhow::Result<Self> {
        Self::with_config(kind, seed, &ScenarioConfig::default())
    }

    pub fn with_config(
        kind: ScenarioKind,
        seed: u64,
        cfg: &ScenarioConfig,
    ) -> anyhow::Result<Self> {
        cfg.drive.validate()?;
        anyhow::ensure!(cfg.loop_laps >= 1, "scenario: loop_laps must be ≥ 1");
        let mut rng = SplitMix64::named(seed, &format!("sim/scenario/{}", kind.name()));
        let s = match kind {
            ScenarioKind::SharpTurn => Self::sharp_turn(&mut rng, seed, cfg),
            ScenarioKind::Rooms => Self::rooms(&mut rng, seed, cfg, false),
            ScenarioKind::Loop => Self::ring(&mut rng, seed, cfg),
            ScenarioKind::DoorClosed => Self::rooms(&mut rng, seed, cfg, true),
        };
        s.map_err(|e| e.context(format!("building scenario {} (seed {seed})", kind.name())))
    }

    /// A hallway 1.5 m wide: 5–7 m straight, a 90° corner (left or right), 4–6 m on.
    fn sharp_turn(rng: &mut SplitMix64, seed: u64, cfg: &ScenarioConfig) -> anyhow::Result<Self> {
        let p = fine_indoor();
        let c = p.cell;
        let w = (1.5 / c).round() as usize;
        let a = (rng.uniform(5.0, 7.0) / c).round() as usize;
        let b = (rng.uniform(4.0, 6.0) / c).round() as usize;
        let right = rng.below(2) == 1;
        let (nx, ny) = (a + 2, w + b + 2);
        let mut g = Carve::new(nx, ny);
        g.open(1, 1, 1 + a, 1 + w);
        g.open(1 + a - w, 1, 1 + a, 1 + w + b);
        let flip = |y: f64| if right { ny as f64 * c - y } else { y };
        if right {
            // Mirror the rows so the corner turns right.
            let mut f = vec![false; nx * ny];
            for j in 0..ny {
                for i in 0..nx {
                    f[(ny - 1 - j) * nx + i] = g.free[j * nx + i];
                }
            }
            g.free = f;
        }
        let world = g.into_world(&p, seed)?;
        let mid = (1.0 + w as f64 / 2.0) * c;
        let start = Pose {
            x: 1.0 * c + 1.0,
            y: flip(mid),
            yaw: 0.0,
        };
        let goal = [
            (1 + a) as f64 * c - w as f64 / 2.0 * c,
            flip((1 + w + b) as f64 * c - 1.0),
        ];
        Self::recorded(
            ScenarioKind::SharpTurn,
            seed,
            world,
            start,
            &[goal],
            cfg,
            1,
            None,
            rng,
        )
    }

    /// A ring corridor 1.5–2 m wide around a solid block, 6–7.5 m × 4.5–5.5 m outside; driven
    /// counter-clockwise from the middle of the bottom corridor.
    fn ring(rng: &mut SplitMix64, seed: u64, cfg: &ScenarioConfig) -> anyhow::Result<Self> {
        let p = fine_indoor();
        let c = p.cell;
        let cells = |m: f64| (m / c).round() as usize;
        let (ox, oy) = (cells(rng.uniform(6.0, 7.5)), cells(rng.uniform(4.5, 5.5)));
        let w = cells([1.5, 1.75, 2.0][rng.below(3) as usize]);
        let (nx, ny) = (ox + 2, oy + 2);
        let mut g = Carve::new(nx, ny);
        g.open(1, 1, 1 + ox, 1 + w);
        g.open(1, 1 + oy - w, 1 + ox, 1 + oy);
        g.open(1, 1, 1 + w, 1 + oy);
        g.open(1 + ox - w, 1, 1 + ox, 1 + oy);
        let world = g.into_world(&p, seed)?;
        let (x0, y0) = (c + w as f64 * c / 2.0, c + w as f64 * c / 2.0);
        let (x1, y1) = (
            (1 + ox) as f64 * c - w as f64 * c / 2.0,
            (1 + oy) as f64 * c - w as f64 * c / 2.0,
        );
        let xm = (x0 + x1) / 2.0;
        let start = Pose {
            x: xm,
            y: y0,
            yaw: 0.0,
        };
        // Corner points a little inside each corner, so the planner keeps the loop's direction;
        // the end is 0.5 m short of the start, closing the loop.
        let via = [
            [x1, y0 + 0.5],
            [x1 - 0.5, y1],
            [x0, y1 - 0.5],
            [x0 + 0.5, y0],
            [xm - 0.5, y0],
        ];
        Self::recorded(
            ScenarioKind::Loop,
            seed,
            world,
            start,
            &via,
            cfg,
            cfg.loop_laps,
            None,
            rng,
        )
    }

    /// A generated building (the `synth_slow` dataset's kind of world) and a route of 15–40 m
    /// through at least two doors; with `close_door`, 10–40 m through at least one door that is
    /// at least 3 m from both ends, which is closed at deployment.
    fn rooms(
        rng: &mut SplitMix64,
        seed: u64,
        cfg: &ScenarioConfig,
        close_door: bool,
    ) -> anyhow::Result<Self> {
        let (min_len, max_len, min_doors) = if close_door {
            (10.0, 40.0, 1)
        } else {
            (15.0, 40.0, 2)
        };
        let kind = if close_door {
            ScenarioKind::DoorClosed
        } else {
            ScenarioKind::Rooms
        };
        let mut last_err = None;
        for attempt in 0..8u64 {
            let world_seed = SplitMix64::derive(seed, &[attempt]).next_u64();
            let world = World::generate(&WorldParams::indoor(), world_seed)?;
            let planner = Planner::new(&world, cfg.drive.radius + cfg.drive.margin)?;
            let free = planner.free_cells().to_vec();
            let (nx, _) = world.grid_size();
            let centre = |c: usize| {
                let (x, y) = world.centre((c % nx) as i64, (c / nx) as i64);
                [x, y]
            };
            for _ in 0..200 {
                let a = free[rng.below(free.len() as u64) as usize];
                let b = free[rng.below(free.len() as u64) as usize];
                let Some(path) = planner.cell_path(a, b) else {
                    continue;
                };
                let pts: Vec<Point> = path.iter().map(|&c| centre(c)).collect();
                let len: f64 = pts.windows(2).map(|w| distance(w[0], w[1])).sum();
                if len < min_len + 1.0 || len > max_len - 1.0 {
                    continue;
                }
                // Doors the path goes through, with the arc at which it does.
                let mut crossed: Vec<(usize, f64)> = vec![];
                let mut arc = 0.0;
                for (k, &cell) in path.iter().enumerate() {
                    if k > 0 {
                        arc += distance(pts[k - 1], pts[k]);
                    }
                    let (i, j) = (cell % nx, cell / nx);
                    if let Some(d) = world.doors().iter().position(|d| d.contains(&(i, j))) {
                        if crossed.last().map(|c| c.0) != Some(d) {
                            crossed.push((d, arc));
                        }
                    }
                }
                if crossed.len() < min_doors {
                    continue;
                }
                let door = if close_door {
                    match crossed.iter().find(|c| c.1 >= 3.0 && len - c.1 >= 3.0) {
                        Some(&(d, _)) => Some(d),
                        None => continue,
                    }
                } else {
                    None
                };
                let start_pt = centre(a);
                let start = Pose {
                    x: start_pt[0],
                    y: start_pt[1],
                    yaw: heading_along(start_pt, &pts, 1.0),
                };
                let mut world = world.clone();
                let door = match door {
                    Some(d) => Some(Self::door(&mut world, d, cfg)?),
                    None => None,
                };
                match Self::recorded(kind, seed, world, start, &[centre(b)], cfg, 1, door, rng) {
                    Ok(s) => {
                        let l = s.reference().length();
                        if (min_len..=max_len).contains(&l) {
                            return Ok(s);
                        }
                        last_err = Some(anyhow::anyhow!("route of {l:.1} m"));
                    }
                    Err(e) => last_err = Some(e),
                }
            }
        }
        Err(last_err
            .unwrap_or_else(|| anyhow::anyhow!("no start and goal fit"))
            .context(format!(
                "no route of {min_len}–{max_len} m through {min_doors} door(s) in 8 worlds"
            )))
    }

    /// Door `d` of a generated world as a closable door with its own panelled material.
    fn door(world: &mut World, d: usize, cfg: &ScenarioConfig) -> anyhow::Result<Door> {
        let cells = world.doors()[d].clone();
        let material = world.add_material(Material {
            pattern: Pattern::Panels,
            base: [0.45, 0.3, 0.18],
            accent: [0.2, 0.12, 0.07],
            scale: 0.75,
            seed: 0xD00B,
        });
        let n = cells.len() as f64;
        let (sx, sy) = cells.iter().fold((0.0, 0.0), |(sx, sy), &(i, j)| {
            let (x, y) = world.centre(i as i64, j as i64);
            (sx + x, sy + y)
        });
        Ok(Door {
            cells,
            material,
            centre: [sx / n, sy / n],
            trigger_m: cfg.door_trigger_m,
            reopen_after_s: cfg.door_reopen_after_s,
        })
    }

    /// Records the reference drive from `start` through `via` and assembles the scenario.
    #[allow(clippy::too_many_arguments)]
    fn recorded(
        kind: ScenarioKind,
        seed: u64,
        world: World,
        start: Pose,
        via: &[Point],
        cfg: &ScenarioConfig,
        laps: usize,
        door: Option<Door>,
        rng: &mut SplitMix64,
    ) -> anyhow::Result<Self> {
        let planner = Planner::new(&world, cfg.drive.radius + cfg.drive.margin)?;
        let via: Vec<(f64, f64)> = via.iter().map(|p| (p[0], p[1])).collect();
        let recording = drive_route(&planner, &cfg.drive, start, &via, rng)?;
        let end = recording.last().unwrap();
        Ok(Self {
            kind,
            seed,
            goal: [end.x, end.y],
            world,
            start,
            recording,
            drive: cfg.drive.clone(),
            laps,
            door,
        })
    }

    /// The reference path for the metrics: the recorded drive, closed for a loop. Its
    /// [`Route::length`] is one lap.
    pub fn reference(&self) -> Route {
        let pts: Vec<Point> = self.recording.iter().map(|p| [p.x, p.y]).collect();
        Route::new(&pts, self.kind == ScenarioKind::Loop).expect("a recorded drive has length")
    }

    /// Metres of reference to drive: the route times its laps.
    pub fn reference_length(&self) -> f64 {
        self.reference().length() * self.laps as f64
    }

    /// The world at the start of a deployment: the map's world with the door closed.
    pub fn deployed_world(&self) -> anyhow::Result<World> {
        let mut w = self.world.clone();
        if let Some(d) = &self.door {
            d.apply(&mut w, true)?;
        }
        Ok(w)
    }

    /// The start of trial `trial`: the recorded start moved by up to ±0.15 m along and ±0.1 m
    /// across its heading and turned by up to ±0.1 rad, seeded by (scenario seed, trial), kept
    /// 5 cm clear of walls for a robot of `radius` (the exact start if no draw fits).
    pub fn start_for_trial(&self, trial: usize, radius: f64) -> Pose {
        let mut rng = SplitMix64::derive(self.seed, &[0x57A2, trial as u64]);
        let s = self.start;
        let (sn, cs) = s.yaw.sin_cos();
        for _ in 0..32 {
            let (along, across) = (rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1));
            let p = Pose {
                x: s.x + along * cs - across * sn,
                y: s.y + along * sn + across * cs,
                yaw: s.yaw + rng.uniform(-0.1, 0.1),
            };
            if !overlaps(&self.world, p.x, p.y, radius + 0.05) {
                return p;
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in ScenarioKind::ALL {
            assert_eq!(k.name().parse::<ScenarioKind>().unwrap(), k);
        }
        let e = "hallway".parse::<ScenarioKind>().unwrap_err();
        assert!(e.contains("sharp_turn") && e.contains("hallway"), "{e}");
    }
}
