//! A ray caster: one ray per image column through the wall grid (DDA), floor and ceiling cast
//! per pixel. It is a pure function of `(world, pose, camera)`, so a closed-loop simulator can
//! render whatever pose a policy drives to, and the recorded datasets are reproducible.
//!
//! Textures are procedural functions of world coordinates and are band-limited by the pixel's
//! footprint (features smaller than a pixel fade to their mean, lines are box-filtered), so the
//! change between nearby poses is real parallax and texture motion, not aliasing flicker.

use image::RgbImage;

use super::world::{Pattern, World};
use crate::rng::mix64;

/// A robot pose in the world (odometry) frame: metres, yaw counter-clockwise from +x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Pose {
    /// The point `left` metres to this pose's left (negative: right), same heading: where a
    /// robot drifted sideways off a recorded pose stands.
    pub fn beside(self, left: f64) -> Pose {
        Pose {
            x: self.x - left * self.yaw.sin(),
            y: self.y + left * self.yaw.cos(),
            yaw: self.yaw,
        }
    }
}

/// The demo camera's horizontal field of view in degrees, which every synthetic preset uses:
/// the default wherever a checkpoint or a data root records no camera of its own.
pub const DEFAULT_HFOV_DEG: f64 = 90.0;

/// A pinhole camera looking along the robot's heading, with square pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view in radians.
    pub hfov: f64,
}

impl Camera {
    /// The demo camera: 160×120, 90° horizontal field of view.
    pub fn demo() -> Self {
        Self {
            width: 160,
            height: 120,
            hfov: std::f64::consts::FRAC_PI_2,
        }
    }

    /// Focal length in pixels.
    pub fn focal(&self) -> f64 {
        self.width as f64 / 2.0 / (self.hfov / 2.0).tan()
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            (8..=4096).contains(&self.width) && (8..=4096).contains(&self.height),
            "camera: image size {}×{} must be within 8..=4096 pixels",
            self.width,
            self.height
        );
        anyhow::ensure!(
            self.hfov > 0.05 && self.hfov < 3.0,
            "camera: hfov {} rad must be in (0.05, 3.0)",
            self.hfov
        );
        Ok(())
    }
}

const FOG: [f64; 3] = [0.62, 0.64, 0.68];

fn h01(seed: u64, a: i64, b: i64) -> f64 {
    let h = mix64(seed ^ mix64((a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ mix64(b as u64)));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Bilinear value noise in [0, 1].
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (i, j) = (xf as i64, yf as i64);
    let (u, v) = (smooth(x - xf), smooth(y - yf));
    let a = h01(seed, i, j);
    let b = h01(seed, i + 1, j);
    let c = h01(seed, i, j + 1);
    let d = h01(seed, i + 1, j + 1);
    a + (b - a) * u + (c - a) * v + (a - b - c + d) * u * v
}

/// 1 while a feature of size `period` is well resolved by a pixel of size `fp`, fading to 0
/// as the pixel grows to the feature's size.
fn resolve(period: f64, fp: f64) -> f64 {
    let r = fp / period;
    if r <= 0.25 {
        1.0
    } else if r >= 1.0 {
        0.0
    } else {
        1.0 - smooth((r - 0.25) / 0.75)
    }
}

/// Zero-mean fractal noise with octaves from `freq` up, each faded by the footprint.
fn fbm(seed: u64, x: f64, y: f64, freq: f64, octaves: u32, fp: f64) -> f64 {
    fbm_gain(seed, x, y, freq, octaves, 0.5, fp)
}

/// [`fbm`] with amplitude ratio `gain` between octaves; a gain near 1 spreads contrast
/// evenly over scales, so image change keeps growing with distance over many octaves.
fn fbm_gain(seed: u64, x: f64, y: f64, freq: f64, octaves: u32, gain: f64, fp: f64) -> f64 {
    let (mut f, mut amp, mut sum) = (freq, 0.5, 0.0);
    for o in 0..octaves {
        let w = resolve(1.0 / f, fp);
        if w == 0.0 {
            break;
        }
        sum += amp * w * (value_noise(seed.wrapping_add(o as u64), x * f, y * f) - 0.5);
        f *= 2.0;
        amp *= gain;
    }
    sum
}

/// Fraction of the interval `[u - fp/2, u + fp/2]` covered by lines `[kP, kP + w]`
/// (an exact box filter, so thin lines neither vanish nor flicker).
fn line_cover(u: f64, period: f64, width: f64, fp: f64) -> f64 {
    let prim = |x: f64| {
        let k = (x / period).floor();
        k * width + (x - k * period).clamp(0.0, width)
    };
    if fp < 1e-9 {
        let r = u - (u / period).floor() * period;
        return if r < width { 1.0 } else { 0.0 };
    }
    ((prim(u + fp / 2.0) - prim(u - fp / 2.0)) / fp).clamp(0.0, 1.0)
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(c: [f64; 3], s: f64) -> [f64; 3] {
    c.map(|v| v * s)
}

/// A per-element brightness factor that fades to 1 (the mean) when the element is unresolved.
fn element(seed: u64, a: i64, b: i64, amount: f64, period: f64, fp: f64) -> f64 {
    1.0 + amount * (2.0 * h01(seed, a, b) - 1.0) * resolve(period, fp)
}

/// Wall colour at `u` metres along the face, `v` metres above the floor.
fn wall_colour(world: &World, mat_id: usize, u: f64, v: f64, fp: f64) -> [f64; 3] {
    let m = &world.materials[mat_id];
    let s = m.scale;
    let mut c = match m.pattern {
        Pattern::Bricks => {
            let bh = s * 0.45;
            let row = (v / bh).floor();
            let uo = u + if (row as i64) % 2 == 0 { 0.0 } else { s * 0.5 };
            let col = (uo / s).floor();
            let brick = scale(m.base, element(m.seed, col as i64, row as i64, 0.25, s, fp));
            let mortar = line_cover(uo, s, 0.03, fp).max(line_cover(v, bh, 0.03, fp));
            mix(brick, m.accent, mortar)
        }
        Pattern::Stripes => {
            let k = (u / s).floor() as i64;
            let t = h01(m.seed, k, 7);
            let stripe = mix(m.base, m.accent, t);
            let mean = mix(m.base, m.accent, 0.5);
            mix(mean, stripe, resolve(s, fp))
        }
        Pattern::Panels => {
            let k = (u / s).floor() as i64;
            let panel = scale(m.base, element(m.seed, k, 3, 0.3, s, fp));
            let edge = line_cover(u, s, 0.05, fp);
            let rail = line_cover(v - 0.9, 100.0, 0.08, fp);
            mix(panel, m.accent, edge.max(rail))
        }
        Pattern::Blotches => {
            let n = value_noise(m.seed, u / s, v / s);
            let n = 0.5 + (n - 0.5) * resolve(s * 0.5, fp);
            mix(m.base, m.accent, smooth(n))
        }
    };
    // Fine grain on every wall, and a dark skirting board whose edge shows distance.
    let grain = fbm(m.seed ^ 0xA5, u, v, 0.5, 6, fp);
    c = scale(c, 1.0 + 0.8 * grain);
    let skirting = line_cover(v, 100.0, 0.12, fp);
    mix(c, [0.12, 0.1, 0.09], skirting)
}

fn floor_colour(world: &World, x: f64, y: f64, fp: f64) -> [f64; 3] {
    let (ci, cj) = world.cell_of(x, y);
    let base = if ci >= 0 && cj >= 0 && (ci as usize) < world.nx && (cj as usize) < world.ny {
        let r = world.room[cj as usize * world.nx + ci as usize] as usize;
        world.floors[r % world.floors.len()]
    } else {
        world.floors[0]
    };
    let t = world.floor_tile;
    let tile = element(
        world.seed,
        (x / t).floor() as i64,
        (y / t).floor() as i64,
        0.08,
        t,
        fp,
    );
    // Patches of a second colour and brightness noise spread over scales from 25 m down
    // (like natural images), so the view decorrelates gradually with distance travelled
    // instead of saturating once the fine texture has moved on.
    // Bigger worlds (larger tiles) get proportionally larger features.
    let k = 0.5 / world.floor_tile;
    let patch = value_noise(world.seed ^ 0xB7, x * 0.08 * k, y * 0.08 * k);
    let tint = [base[1], base[2], base[0]];
    let c = scale(mix(base, tint, smooth(patch)), tile);
    let mut c = scale(
        c,
        (2.5 * fbm_gain(world.seed ^ 0xF1, x, y, 0.04 * k, 10, 0.8, fp)).exp(),
    );
    let grout = line_cover(x, t, 0.025, fp).max(line_cover(y, t, 0.025, fp));
    c = mix(c, scale(base, 0.6), 0.4 * grout);
    c
}

fn ceiling_colour(world: &World, x: f64, y: f64, fp: f64) -> [f64; 3] {
    let base = [0.78, 0.77, 0.74];
    let c = scale(
        base,
        (2.0 * fbm_gain(world.seed ^ 0xC3, x, y, 0.04, 8, 0.8, fp)).exp(),
    );
    // Lights in about half of the cells of a 2 m grid, each placed at random in its cell
    // (a regular lattice would make the view repeat every 2 m).
    let (gi, gj) = ((x / 2.0).floor() as i64, (y / 2.0).floor() as i64);
    if h01(world.seed ^ 0x77, gi, gj) < 0.5 {
        return c;
    }
    let ox = gi as f64 * 2.0 + 0.2 + 1.0 * h01(world.seed ^ 0x78, gi, gj);
    let oy = gj as f64 * 2.0 + 0.2 + 1.0 * h01(world.seed ^ 0x79, gi, gj);
    let lx = line_cover(x - ox, 2.0, 0.6, fp);
    let ly = line_cover(y - oy, 2.0, 0.6, fp);
    mix(c, [1.0, 0.98, 0.9], lx * ly)
}

/// Slowly varying illumination over the world (pools of light, shadowed corners): structure
/// at metre scales, so image change keeps growing over metres of motion instead of
/// saturating once the fine texture has decorrelated.
fn light(world: &World, x: f64, y: f64, z: f64, fp: f64) -> f64 {
    let f = 0.06 / world.floor_tile;
    let n = fbm(world.seed ^ 0x11, x + 0.37 * z, y - 0.21 * z, f, 3, fp);
    (3.0 * n).exp()
}

fn fogged(c: [f64; 3], dist: f64, fog: f64) -> [f64; 3] {
    mix(c, FOG, 1.0 - (-dist / fog).exp())
}

/// The first wall hit along a ray: perpendicular distance, material, position along the
/// face (m), and whether the face is normal to x (for shading).
struct Hit {
    perp: f64,
    mat: usize,
    u: f64,
    x_face: bool,
    cos_incidence: f64,
}

fn cast(world: &World, px: f64, py: f64, dx: f64, dy: f64) -> Hit {
    // DDA in cell units (Amanatides & Woo).
    let (gx, gy) = (px / world.cell, py / world.cell);
    let (mut i, mut j) = (gx.floor() as i64, gy.floor() as i64);
    let ddx = if dx == 0.0 {
        f64::INFINITY
    } else {
        (1.0 / dx).abs()
    };
    let ddy = if dy == 0.0 {
        f64::INFINITY
    } else {
        (1.0 / dy).abs()
    };
    let (step_i, mut side_x) = if dx < 0.0 {
        (-1, (gx - i as f64) * ddx)
    } else {
        (1, (i as f64 + 1.0 - gx) * ddx)
    };
    let (step_j, mut side_y) = if dy < 0.0 {
        (-1, (gy - j as f64) * ddy)
    } else {
        (1, (j as f64 + 1.0 - gy) * ddy)
    };
    let limit = 4 * (world.nx + world.ny) + 8;
    let mut x_face = false;
    if world.is_wall(i, j) {
        // Inside a wall (only if a caller renders an invalid pose): show that wall up close.
        return Hit {
            perp: 1e-3,
            mat: mat_at(world, i, j),
            u: 0.0,
            x_face: false,
            cos_incidence: 1.0,
        };
    }
    for _ in 0..limit {
        if side_x < side_y {
            side_x += ddx;
            i += step_i;
            x_face = true;
        } else {
            side_y += ddy;
            j += step_j;
            x_face = false;
        }
        if world.is_wall(i, j) {
            break;
        }
    }
    let t = if x_face { side_x - ddx } else { side_y - ddy };
    let perp = (t * world.cell).max(1e-3);
    let norm = (dx * dx + dy * dy).sqrt();
    let (u, cos_incidence) = if x_face {
        (py + perp * dy, dx.abs() / norm)
    } else {
        (px + perp * dx, dy.abs() / norm)
    };
    Hit {
        perp,
        mat: mat_at(world, i, j),
        u,
        x_face,
        cos_incidence,
    }
}

fn mat_at(world: &World, i: i64, j: i64) -> usize {
    if i < 0 || j < 0 || i >= world.nx as i64 || j >= world.ny as i64 {
        0
    } else {
        (world.grid[j as usize * world.nx + i as usize].max(1) - 1) as usize
    }
}

/// Renders the view from `pose`. Pure: the same arguments always give the same image.
///
/// Image conventions: column 0 is the left of the view (+y side of the robot), row 0 the top;
/// the horizon is the middle row. Turning left (yaw increasing) moves content to the right.
pub fn render(world: &World, pose: Pose, cam: &Camera) -> RgbImage {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let f = cam.focal();
    let (fx, fy) = (pose.yaw.cos(), pose.yaw.sin());
    let (rx, ry) = (fy, -fx); // right of the heading
    let eye = world.eye_height;
    let above = world.wall_height - eye;
    let mut img = RgbImage::new(cam.width, cam.height);
    let buf: &mut [u8] = &mut img;
    for c in 0..w {
        let xc = (c as f64 + 0.5 - w as f64 / 2.0) / f;
        let (dx, dy) = (fx + xc * rx, fy + xc * ry);
        let ray_len = (1.0 + xc * xc).sqrt();
        let hit = cast(world, pose.x, pose.y, dx, dy);
        let wall_fp = hit.perp * ray_len / f / hit.cos_incidence.max(0.15);
        let shade = if hit.x_face { 0.82 } else { 1.0 };
        for r in 0..h {
            let yr = (r as f64 + 0.5 - h as f64 / 2.0) / f; // + is below the horizon
            let z = eye - yr * hit.perp; // wall height seen at this row
            let col = if (0.0..=world.wall_height).contains(&z) {
                let c = wall_colour(world, hit.mat, hit.u, z, wall_fp);
                let (wx, wy) = (pose.x + hit.perp * dx, pose.y + hit.perp * dy);
                let l = shade * light(world, wx, wy, z, wall_fp);
                fogged(scale(c, l), hit.perp * ray_len, world.fog)
            } else if yr > 0.0 {
                let d = eye / yr;
                let fp = d * ray_len / f * (d / eye).max(1.0);
                let (wx, wy) = (pose.x + d * dx, pose.y + d * dy);
                let c = scale(
                    floor_colour(world, wx, wy, fp),
                    light(world, wx, wy, 0.0, fp),
                );
                fogged(c, d * ray_len, world.fog)
            } else {
                let d = above / -yr;
                let fp = d * ray_len / f * (d / above).max(1.0);
                let (wx, wy) = (pose.x + d * dx, pose.y + d * dy);
                let c = ceiling_colour(world, wx, wy, fp);
                let c = scale(c, light(world, wx, wy, world.wall_height, fp));
                fogged(c, d * ray_len, world.fog)
            };
            let k = (r * w + c) * 3;
            for ch in 0..3 {
                buf[k + ch] = (col[ch].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
        }
    }
    img
}

/// The depth along the optical axis (metres) of the wall each of `n` evenly spaced image
/// columns sees, left to right: the geometry a rendered frame shows, as a label for
/// pretraining an encoder on this world (`train::pretrain`).
pub fn column_depths(world: &World, pose: Pose, cam: &Camera, n: usize) -> Vec<f64> {
    let f = cam.focal();
    let w = cam.width as f64;
    let (fx, fy) = (pose.yaw.cos(), pose.yaw.sin());
    let (rx, ry) = (fy, -fx);
    (0..n)
        .map(|k| {
            let xc = ((k as f64 + 0.5) / n as f64 * w - w / 2.0) / f;
            cast(world, pose.x, pose.y, fx + xc * rx, fy + xc * ry).perp
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_field_of_view_is_the_demo_cameras_to_the_bit() {
        assert_eq!(Camera::demo().hfov, DEFAULT_HFOV_DEG.to_radians());
        assert_eq!(Camera::demo().hfov.to_degrees(), DEFAULT_HFOV_DEG);
    }

    #[test]
    fn line_cover_is_a_box_filter() {
        // A pixel much wider than the period sees the duty cycle.
        assert!((line_cover(0.37, 0.5, 0.05, 10.0) - 0.1).abs() < 0.01);
        assert_eq!(line_cover(0.01, 0.5, 0.05, 0.0), 1.0);
        assert_eq!(line_cover(0.2, 0.5, 0.05, 0.0), 0.0);
        assert!((line_cover(0.05, 0.5, 0.05, 0.02) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn column_depths_are_the_distance_to_the_wall_ahead() {
        // 0.5 m cells: free x ∈ [0.5, 4.5), y ∈ [0.5, 1.0); the east wall face is at x = 4.5.
        let world = World::from_ascii(
            &["##########", "#........#", "##########"],
            &crate::sim::WorldParams::indoor(),
            1,
        )
        .unwrap();
        let pose = Pose {
            x: 1.5,
            y: 0.75,
            yaw: 0.0,
        };
        let cam = Camera::demo();
        // The demo camera spans ±45° (w = 2f): a column centred within atan(0.25 / 3) of the
        // axis reaches the end wall, so 16 columns put the middle two there.
        let d = column_depths(&world, pose, &cam, 16);
        assert_eq!(d.len(), 16);
        // The two middle columns look along the 0.5 m corridor to the end wall 3 m ahead (the
        // perpendicular depth); the outer ones hit the side walls 0.25 m away within a metre.
        for k in [7, 8] {
            assert!((d[k] - 3.0).abs() < 1e-9, "column {k}: {d:?}");
        }
        // Columns 6 and 9 (centre 3/32 w off axis) hit the side walls at 0.25 / 0.1875 m.
        assert!((d[6] - 0.25 / 0.1875).abs() < 1e-9, "{d:?}");
        assert!(d[0] < 1.0 && d[15] < 1.0, "{d:?}");
        // Symmetric: the robot is on the corridor's centre line.
        assert!(
            (d[0] - d[15]).abs() < 1e-9 && (d[2] - d[13]).abs() < 1e-9,
            "{d:?}"
        );
    }

    #[test]
    fn resolve_fades() {
        assert_eq!(resolve(1.0, 0.1), 1.0);
        assert_eq!(resolve(1.0, 2.0), 0.0);
        let m = resolve(1.0, 0.6);
        assert!(m > 0.0 && m < 1.0);
    }
}
