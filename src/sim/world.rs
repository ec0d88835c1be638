//! A seeded grid world: rooms made by recursive division (every dividing wall gets a door, so
//! the rooms stay connected), boxes and pillars inside the rooms, and per-wall materials and
//! per-room floors, so that the camera sees where it is. Geometry is a boolean grid because the
//! renderer casts rays through it cell by cell (DDA) and the driver plans on it.
//!
//! Coordinates: cell `(i, j)` covers `x ∈ [i·cell, (i+1)·cell)`, `y ∈ [j·cell, (j+1)·cell)`
//! (metres); everything outside the grid is wall.

use crate::rng::{mix64, SplitMix64};

/// How a wall surface is patterned; each is band-limited in the renderer (see `render.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Staggered bricks with mortar lines.
    Bricks,
    /// Vertical stripes of varying colour.
    Stripes,
    /// Wide panels with a rail at mid height.
    Panels,
    /// Large colour blotches (value noise).
    Blotches,
}

/// The look of one wall segment.
#[derive(Debug, Clone)]
pub struct Material {
    pub pattern: Pattern,
    pub base: [f64; 3],
    pub accent: [f64; 3],
    /// Characteristic size of the pattern in metres (brick length, stripe period, panel width).
    pub scale: f64,
    /// Seed for the per-element colour variation.
    pub seed: u64,
}

/// Parameters of [`World::generate`].
#[derive(Debug, Clone)]
pub struct WorldParams {
    /// Grid size in cells.
    pub nx: usize,
    pub ny: usize,
    /// Cell size in metres.
    pub cell: f64,
    /// Smallest room side in cells; a region is split only if both halves keep this size.
    pub min_room: usize,
    /// Door width in cells.
    pub door: usize,
    /// Obstacles (boxes, pillars) per 100 m² of room floor.
    pub obstacles_per_100m2: f64,
    /// Largest obstacle side in cells.
    pub max_obstacle: usize,
    pub wall_height: f64,
    /// Camera height above the floor.
    pub eye_height: f64,
    /// Distance (m) over which the view fades to the fog colour; hides far-field aliasing.
    pub fog: f64,
    /// Floor tile size (m).
    pub floor_tile: f64,
}

impl WorldParams {
    /// An indoor building: 20 m × 20 m, 0.5 m cells, rooms ≥ 4 m, 1.5 m doors.
    pub fn indoor() -> Self {
        Self {
            nx: 40,
            ny: 40,
            cell: 0.5,
            min_room: 8,
            door: 3,
            obstacles_per_100m2: 2.0,
            max_obstacle: 2,
            wall_height: 2.5,
            eye_height: 0.5,
            fog: 14.0,
            floor_tile: 0.5,
        }
    }

    /// A large yard for fast driving: 64 m × 64 m, 1 m cells, rooms ≥ 20 m, 6 m openings.
    pub fn yard() -> Self {
        Self {
            nx: 64,
            ny: 64,
            cell: 1.0,
            min_room: 20,
            door: 6,
            obstacles_per_100m2: 0.6,
            max_obstacle: 3,
            wall_height: 4.0,
            eye_height: 0.8,
            fog: 40.0,
            floor_tile: 1.0,
        }
    }

    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.nx >= 3 && self.ny >= 3,
            "world: grid must be at least 3×3 cells"
        );
        anyhow::ensure!(
            self.nx * self.ny <= 1 << 22,
            "world: grid of {}×{} cells is too large",
            self.nx,
            self.ny
        );
        anyhow::ensure!(
            self.cell > 0.0 && self.cell.is_finite(),
            "world: cell size must be positive"
        );
        anyhow::ensure!(
            self.min_room >= 1 && self.door >= 1,
            "world: min_room and door must be ≥ 1"
        );
        anyhow::ensure!(
            self.wall_height > self.eye_height && self.eye_height > 0.0,
            "world: need 0 < eye_height < wall_height"
        );
        anyhow::ensure!(
            self.fog > 0.0 && self.floor_tile > 0.0,
            "world: fog and floor_tile must be positive"
        );
        Ok(())
    }
}

/// A procedural world; render it with [`super::render::render`].
#[derive(Debug, Clone)]
pub struct World {
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    pub(crate) cell: f64,
    /// 0 = free, m + 1 = wall of material m.
    pub(crate) grid: Vec<u16>,
    /// Room id of each cell (floor palette index).
    pub(crate) room: Vec<u16>,
    pub(crate) materials: Vec<Material>,
    pub(crate) floors: Vec<[f64; 3]>,
    pub(crate) wall_height: f64,
    pub(crate) eye_height: f64,
    pub(crate) fog: f64,
    pub(crate) floor_tile: f64,
    pub(crate) seed: u64,
    /// The doorway cells of each dividing wall (free cells), in generation order.
    pub(crate) doors: Vec<Vec<(usize, usize)>>,
}

fn random_colour(rng: &mut SplitMix64, lo: f64, hi: f64) -> [f64; 3] {
    // Saturated but not garish: a random hue mixed with grey.
    let h = rng.uniform(0.0, 6.0);
    let sat = rng.uniform(0.25, 0.7);
    let val = rng.uniform(lo, hi);
    let f = h - h.floor();
    let (r, g, b) = match h as u32 {
        0 => (1.0, f, 0.0),
        1 => (1.0 - f, 1.0, 0.0),
        2 => (0.0, 1.0, f),
        3 => (0.0, 1.0 - f, 1.0),
        4 => (f, 0.0, 1.0),
        _ => (1.0, 0.0, 1.0 - f),
    };
    [r, g, b].map(|c| val * (1.0 - sat + sat * c))
}

fn random_material(rng: &mut SplitMix64) -> Material {
    let pattern = match rng.below(4) {
        0 => Pattern::Bricks,
        1 => Pattern::Stripes,
        2 => Pattern::Panels,
        _ => Pattern::Blotches,
    };
    let base = random_colour(rng, 0.35, 0.85);
    let mut accent = random_colour(rng, 0.15, 0.95);
    // Keep contrast: push the accent away from the base brightness.
    let lum = |c: &[f64; 3]| (c[0] + c[1] + c[2]) / 3.0;
    if (lum(&accent) - lum(&base)).abs() < 0.2 {
        accent = accent.map(|c| {
            if lum(&base) > 0.5 {
                c * 0.4
            } else {
                (c + 0.6).min(1.0)
            }
        });
    }
    let scale = match pattern {
        Pattern::Bricks => rng.uniform(0.3, 0.5),
        Pattern::Stripes => rng.uniform(0.15, 0.4),
        Pattern::Panels => rng.uniform(0.8, 1.4),
        Pattern::Blotches => rng.uniform(0.5, 1.0),
    };
    Material {
        pattern,
        base,
        accent,
        scale,
        seed: rng.next_u64(),
    }
}

struct Builder<'a> {
    p: &'a WorldParams,
    grid: Vec<u16>,
    room: Vec<u16>,
    materials: Vec<Material>,
    rooms: Vec<(usize, usize, usize, usize)>,
    doors: Vec<Vec<(usize, usize)>>,
}

impl Builder<'_> {
    fn idx(&self, i: usize, j: usize) -> usize {
        j * self.p.nx + i
    }

    fn free(&self, i: usize, j: usize) -> bool {
        self.grid[self.idx(i, j)] == 0
    }

    /// Splits the open region `[x0, x1) × [y0, y1)` with a wall that has one door, unless the
    /// halves would be smaller than `min_room`. A wall may not end at an opening of the
    /// region's border, or it would block the door there.
    fn divide(&mut self, rng: &mut SplitMix64, x0: usize, y0: usize, x1: usize, y1: usize) {
        let (w, h) = (x1 - x0, y1 - y0);
        let m = self.p.min_room;
        let can_v = w > 2 * m;
        let can_h = h > 2 * m;
        if !can_v && !can_h {
            self.rooms.push((x0, y0, x1, y1));
            return;
        }
        let vertical = if can_v && can_h {
            if w as f64 > 1.25 * h as f64 {
                true
            } else if h as f64 > 1.25 * w as f64 {
                false
            } else {
                rng.below(2) == 0
            }
        } else {
            can_v
        };
        let (lo, hi) = if vertical { (x0, x1) } else { (y0, y1) };
        let (len_lo, len_hi) = if vertical { (y0, y1) } else { (x0, x1) };
        // A wall at c must leave ≥ m cells on both sides and meet solid border at both ends.
        let mut candidates: Vec<usize> = (lo + m..hi - m)
            .filter(|&c| {
                let ends = if vertical {
                    [(c, len_lo.wrapping_sub(1)), (c, len_hi)]
                } else {
                    [(len_lo.wrapping_sub(1), c), (len_hi, c)]
                };
                ends.iter()
                    .all(|&(i, j)| i >= self.p.nx || j >= self.p.ny || !self.free(i, j))
            })
            .collect();
        if candidates.is_empty() {
            self.rooms.push((x0, y0, x1, y1));
            return;
        }
        rng.shuffle(&mut candidates);
        let c = candidates[0];
        let len = len_hi - len_lo;
        let door = self.p.door.min(len);
        let door_at = len_lo + rng.below((len - door + 1) as u64) as usize;
        let mat = self.materials.len() as u16 + 1;
        self.materials.push(random_material(rng));
        self.doors.push(
            (door_at..door_at + door)
                .map(|t| if vertical { (c, t) } else { (t, c) })
                .collect(),
        );
        for t in len_lo..len_hi {
            if t >= door_at && t < door_at + door {
                continue;
            }
            let k = if vertical {
                self.idx(c, t)
            } else {
                self.idx(t, c)
            };
            self.grid[k] = mat;
        }
        if vertical {
            self.divide(rng, x0, y0, c, y1);
            self.divide(rng, c + 1, y0, x1, y1);
        } else {
            self.divide(rng, x0, y0, x1, c);
            self.divide(rng, x0, c + 1, x1, y1);
        }
    }

    /// Boxes and pillars inside each room, kept a door's width away from the room's walls so
    /// they never close a doorway.
    fn furnish(&mut self, rng: &mut SplitMix64) {
        let rooms = self.rooms.clone();
        let cell_area = self.p.cell * self.p.cell;
        for (r, &(x0, y0, x1, y1)) in rooms.iter().enumerate() {
            for j in y0..y1 {
                for i in x0..x1 {
                    let k = self.idx(i, j);
                    self.room[k] = r as u16;
                }
            }
            let gap = self.p.door;
            let area = ((x1 - x0) * (y1 - y0)) as f64 * cell_area;
            let n = (area / 100.0 * self.p.obstacles_per_100m2 + rng.next_f64()) as usize;
            for _ in 0..n {
                let sw = 1 + rng.below(self.p.max_obstacle as u64) as usize;
                let sh = 1 + rng.below(self.p.max_obstacle as u64) as usize;
                if x1 < x0 + 2 * gap + sw || y1 < y0 + 2 * gap + sh {
                    continue;
                }
                let bx = x0 + gap + rng.below((x1 - x0 - 2 * gap - sw + 1) as u64) as usize;
                let by = y0 + gap + rng.below((y1 - y0 - 2 * gap - sh + 1) as u64) as usize;
                let mat = self.materials.len() as u16 + 1;
                self.materials.push(random_material(rng));
                for j in by..by + sh {
                    for i in bx..bx + sw {
                        let k = self.idx(i, j);
                        self.grid[k] = mat;
                    }
                }
            }
        }
    }
}

impl World {
    /// A seeded world of rooms; the same `(params, seed)` always gives the same world.
    pub fn generate(params: &WorldParams, seed: u64) -> anyhow::Result<World> {
        params.validate()?;
        let mut rng = SplitMix64::named(seed, "synth/world");
        let (nx, ny) = (params.nx, params.ny);
        let mut b = Builder {
            p: params,
            grid: vec![0; nx * ny],
            room: vec![0; nx * ny],
            materials: vec![random_material(&mut rng)],
            rooms: Vec::new(),
            doors: Vec::new(),
        };
        // Outer wall (material 0).
        for i in 0..nx {
            b.grid[i] = 1;
            b.grid[(ny - 1) * nx + i] = 1;
        }
        for j in 0..ny {
            b.grid[j * nx] = 1;
            b.grid[j * nx + nx - 1] = 1;
        }
        b.divide(&mut rng, 1, 1, nx - 1, ny - 1);
        b.furnish(&mut rng);
        let floors = (0..b.rooms.len().max(1))
            .map(|_| random_colour(&mut rng, 0.35, 0.75))
            .collect();
        Ok(World {
            nx,
            ny,
            cell: params.cell,
            grid: b.grid,
            room: b.room,
            materials: b.materials,
            floors,
            wall_height: params.wall_height,
            eye_height: params.eye_height,
            fog: params.fog,
            floor_tile: params.floor_tile,
            seed: mix64(seed ^ 0x5EED),
            doors: b.doors,
        })
    }

    /// A world from a map drawn in text, for tests and hand-made scenes: `#` is wall, `.` is
    /// free; the first row is the top (largest y), columns run along +x. Textures come from
    /// `seed` and the look (heights, fog, tiles) from `params` (its grid fields are ignored).
    pub fn from_ascii(rows: &[&str], params: &WorldParams, seed: u64) -> anyhow::Result<World> {
        let ny = rows.len();
        anyhow::ensure!(ny >= 1, "world map: no rows");
        let nx = rows[0].chars().count();
        let mut walls = vec![None; nx * ny];
        let mut next = 0u32;
        for (r, row) in rows.iter().enumerate() {
            anyhow::ensure!(
                row.chars().count() == nx,
                "world map: row {r} has {} cells, row 0 has {nx}",
                row.chars().count()
            );
            let j = ny - 1 - r;
            for (i, ch) in row.chars().enumerate() {
                walls[j * nx + i] = match ch {
                    '#' => {
                        // One material per wall cell: every face looks different.
                        next += 1;
                        Some(next)
                    }
                    '.' => None,
                    other => anyhow::bail!("world map: unknown cell {other:?} at row {r}"),
                };
            }
        }
        World::from_walls(nx, ny, &walls, &vec![0; nx * ny], params, seed)
    }

    /// A world from a wall grid (row-major from `j = 0`, the bottom): `walls[k]` is the wall
    /// segment a cell belongs to (one material per distinct segment) or `None` for floor, and
    /// `rooms[k]` picks the floor colour. Materials are drawn in the order segments first appear
    /// scanning from the top row down, then one floor colour per room, so [`World::from_ascii`]
    /// (one segment per cell) keeps its textures. `params` gives the cell size and the look.
    pub fn from_walls(
        nx: usize,
        ny: usize,
        walls: &[Option<u32>],
        rooms: &[u16],
        params: &WorldParams,
        seed: u64,
    ) -> anyhow::Result<World> {
        let mut p = params.clone();
        p.nx = nx.max(3);
        p.ny = ny.max(3);
        p.validate()?;
        anyhow::ensure!(
            walls.len() == nx * ny && rooms.len() == nx * ny,
            "world grid: {} wall and {} room cells for {nx}×{ny}",
            walls.len(),
            rooms.len()
        );
        let mut rng = SplitMix64::named(seed, "synth/world");
        let mut grid = vec![0u16; nx * ny];
        let mut materials = Vec::new();
        let mut ids: std::collections::HashMap<u32, u16> = std::collections::HashMap::new();
        for j in (0..ny).rev() {
            for i in 0..nx {
                let k = j * nx + i;
                if let Some(seg) = walls[k] {
                    let id = match ids.get(&seg) {
                        Some(&id) => id,
                        None => {
                            anyhow::ensure!(
                                materials.len() < u16::MAX as usize - 1,
                                "world grid: too many wall segments"
                            );
                            materials.push(random_material(&mut rng));
                            let id = materials.len() as u16;
                            ids.insert(seg, id);
                            id
                        }
                    };
                    grid[k] = id;
                }
            }
        }
        let n_rooms = rooms.iter().copied().max().unwrap_or(0) as usize + 1;
        let floors = (0..n_rooms)
            .map(|_| random_colour(&mut rng, 0.35, 0.75))
            .collect();
        Ok(World {
            nx,
            ny,
            cell: p.cell,
            grid,
            room: rooms.to_vec(),
            materials,
            floors,
            wall_height: p.wall_height,
            eye_height: p.eye_height,
            fog: p.fog,
            floor_tile: p.floor_tile,
            seed: mix64(seed ^ 0x5EED),
            doors: Vec::new(),
        })
    }

    /// The doorway cells of each dividing wall of a generated world (empty for hand-made ones).
    pub fn doors(&self) -> &[Vec<(usize, usize)>] {
        &self.doors
    }

    /// Adds a wall material (e.g. for a door that closes) and returns its id for
    /// [`World::set_cell`].
    pub fn add_material(&mut self, m: Material) -> u16 {
        self.materials.push(m);
        self.materials.len() as u16
    }

    /// Makes cell (i, j) a wall of material `id` (from [`World::add_material`] or an existing
    /// one), or floor with `None`: how a door closes and reopens.
    pub fn set_cell(&mut self, i: usize, j: usize, id: Option<u16>) -> anyhow::Result<()> {
        anyhow::ensure!(
            i < self.nx && j < self.ny,
            "world: cell ({i}, {j}) is outside the {}×{} grid",
            self.nx,
            self.ny
        );
        if let Some(id) = id {
            anyhow::ensure!(
                id >= 1 && (id as usize) <= self.materials.len(),
                "world: no material {id}"
            );
        }
        self.grid[j * self.nx + i] = id.unwrap_or(0);
        Ok(())
    }

    /// Grid size in cells.
    pub fn grid_size(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    /// Cell size in metres.
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// Whether cell `(i, j)` is wall; outside the grid counts as wall.
    pub fn is_wall(&self, i: i64, j: i64) -> bool {
        i < 0
            || j < 0
            || i >= self.nx as i64
            || j >= self.ny as i64
            || self.grid[j as usize * self.nx + i as usize] != 0
    }

    /// The cell containing point `(x, y)`.
    pub fn cell_of(&self, x: f64, y: f64) -> (i64, i64) {
        (
            (x / self.cell).floor() as i64,
            (y / self.cell).floor() as i64,
        )
    }

    /// Centre of cell `(i, j)` in metres.
    pub fn centre(&self, i: i64, j: i64) -> (f64, f64) {
        ((i as f64 + 0.5) * self.cell, (j as f64 + 0.5) * self.cell)
    }

    /// Distance from `(x, y)` to the nearest wall, capped at `max` (searching only that far).
    pub fn clearance(&self, x: f64, y: f64, max: f64) -> f64 {
        let (ci, cj) = self.cell_of(x, y);
        if self.is_wall(ci, cj) {
            return 0.0;
        }
        let r = (max / self.cell).ceil() as i64 + 1;
        let mut best = max;
        for j in cj - r..=cj + r {
            for i in ci - r..=ci + r {
                if !self.is_wall(i, j) {
                    continue;
                }
                let (x0, y0) = (i as f64 * self.cell, j as f64 * self.cell);
                let dx = (x0 - x).max(0.0).max(x - (x0 + self.cell));
                let dy = (y0 - y).max(0.0).max(y - (y0 + self.cell));
                best = best.min((dx * dx + dy * dy).sqrt());
            }
        }
        best
    }

    pub fn eye_height(&self) -> f64 {
        self.eye_height
    }

    pub fn wall_height(&self) -> f64 {
        self.wall_height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_seeded() {
        let p = WorldParams::indoor();
        let a = World::generate(&p, 7).unwrap();
        let b = World::generate(&p, 7).unwrap();
        let c = World::generate(&p, 8).unwrap();
        assert_eq!(a.grid, b.grid);
        assert_ne!(a.grid, c.grid);
        let walls = a.grid.iter().filter(|&&g| g != 0).count();
        assert!(walls > 4 * 40 && walls < 40 * 40 / 2, "walls {walls}");
        assert!(a.materials.len() > 3);
    }

    #[test]
    fn ascii_and_clearance() {
        let w = World::from_ascii(&["#####", "#...#", "#####"], &WorldParams::indoor(), 1).unwrap();
        assert!(w.is_wall(0, 0) && !w.is_wall(1, 1) && w.is_wall(1, 2) && w.is_wall(-1, 1));
        let (x, y) = w.centre(2, 1);
        assert!((w.clearance(x, y, 5.0) - 0.25).abs() < 1e-12);
        assert!(World::from_ascii(&["#x#"], &WorldParams::indoor(), 1).is_err());
        assert!(World::from_ascii(&["###", "##"], &WorldParams::indoor(), 1).is_err());
    }
}
