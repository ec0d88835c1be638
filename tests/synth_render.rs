//! The images carry the motion signal: distance moved shows as growing pixel change, turning
//! shifts the view the right way, and a pose always renders the same image.

use image::RgbImage;
use vista::rng::SplitMix64;
use vista::sim::{render, Camera, Planner, Pose, World, WorldParams};

fn mad(a: &RgbImage, b: &RgbImage) -> f64 {
    let s: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as i64 - y as i64).unsigned_abs())
        .sum();
    s as f64 / a.as_raw().len() as f64
}

fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut k = 0;
    while k < idx.len() {
        let mut e = k;
        while e + 1 < idx.len() && v[idx[e + 1]] == v[idx[k]] {
            e += 1;
        }
        for &i in &idx[k..=e] {
            r[i] = (k + e) as f64 / 2.0;
        }
        k = e + 1;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// ρ between d = 1..=20 and the mean absolute change from frame 0 to frame d.
fn straight_rho(world: &World, start: Pose, step: f64, cam: &Camera) -> (f64, Vec<f64>) {
    let f0 = render(world, start, cam);
    let ds: Vec<f64> = (1..=20).map(|d| d as f64).collect();
    let m: Vec<f64> = ds
        .iter()
        .map(|&d| {
            let p = Pose {
                x: start.x + d * step * start.yaw.cos(),
                y: start.y + d * step * start.yaw.sin(),
                yaw: start.yaw,
            };
            mad(&f0, &render(world, p, cam))
        })
        .collect();
    (spearman(&ds, &m), m)
}

fn room() -> World {
    World::from_ascii(
        &[
            "################################",
            "#..............................#",
            "#......##......................#",
            "#......##.........#............#",
            "#..............................#",
            "#..............................#",
            "#..............##..............#",
            "#..............................#",
            "#..............................#",
            "#...#..........................#",
            "#..............................#",
            "#..............................#",
            "#..............................#",
            "################################",
        ],
        &WorldParams::indoor(),
        11,
    )
    .unwrap()
}

/// Hand-placed straight paths in an open room: each one alone must show the trend.
#[test]
fn pixel_change_grows_with_distance_in_a_room() {
    let w = room();
    let cam = Camera::demo();
    for (start, step) in [
        (
            Pose {
                x: 1.0,
                y: 3.25,
                yaw: 0.0,
            },
            0.11,
        ),
        (
            Pose {
                x: 1.0,
                y: 4.25,
                yaw: -0.05,
            },
            0.05,
        ),
        (
            Pose {
                x: 15.0,
                y: 1.25,
                yaw: std::f64::consts::PI,
            },
            0.26,
        ),
    ] {
        let (rho, m) = straight_rho(&w, start, step, &cam);
        assert!(
            rho >= 0.9,
            "start {start:?} step {step}: rho {rho:.3}, mad {m:?}"
        );
    }
}

/// Random straight stretches (0.5 m clear of walls) in generated worlds at the three step
/// sizes: the mean change over stretches must grow with d (ρ ≥ 0.9). Single stretches may
/// level off or dip when they cross into a room with another floor, pass an obstacle or run
/// the length of a small room (5 m at 0.26 m/step), as real drives do; their median ρ is
/// printed, not asserted.
#[test]
fn pixel_change_grows_with_distance_in_generated_worlds() {
    let cam = Camera::demo();
    for (params, seed, step) in [
        (WorldParams::indoor(), 1u64, 0.11),
        (WorldParams::indoor(), 2, 0.26),
        (WorldParams::yard(), 3, 0.8),
    ] {
        let world = World::generate(&params, seed).unwrap();
        let planner = Planner::new(&world, 0.5).unwrap();
        let free = planner.free_cells();
        let mut rng = SplitMix64::new(seed);
        let mut rhos = vec![];
        let mut mean = vec![0.0; 20];
        for _ in 0..4000 {
            if rhos.len() == 16 {
                break;
            }
            let c = free[rng.below(free.len() as u64) as usize];
            let (i, j) = (
                (c % world.grid_size().0) as i64,
                (c / world.grid_size().0) as i64,
            );
            let (x, y) = world.centre(i, j);
            let yaw = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let clear = (0..=22).all(|d| {
                let t = d as f64 * step;
                world.clearance(x + t * yaw.cos(), y + t * yaw.sin(), 0.5) >= 0.5
            });
            if !clear {
                continue;
            }
            let (rho, m) = straight_rho(&world, Pose { x, y, yaw }, step, &cam);
            rhos.push(rho);
            mean.iter_mut().zip(&m).for_each(|(a, b)| *a += b / 16.0);
        }
        assert_eq!(rhos.len(), 16, "seed {seed}: too few straight stretches");
        let ds: Vec<f64> = (1..=20).map(|d| d as f64).collect();
        let rho_mean = spearman(&ds, &mean);
        let mut sorted = rhos.clone();
        sorted.sort_by(f64::total_cmp);
        let median = (sorted[7] + sorted[8]) / 2.0;
        println!("seed {seed} step {step}: rho of mean {rho_mean:.3}, median {median:.3}, all {rhos:.3?}");
        assert!(
            rho_mean >= 0.9,
            "seed {seed} step {step}: rho of mean curve {rho_mean:.3} ({mean:.1?})"
        );
    }
}

/// The horizontal shift s (pixels, + = right) that best aligns `b` with `a`: b(x) ≈ a(x − s).
fn best_shift(a: &RgbImage, b: &RgbImage, max: i64) -> i64 {
    let (w, h) = (a.width() as i64, a.height() as i64);
    let mut best = (f64::INFINITY, 0);
    for s in -max..=max {
        let mut sum = 0u64;
        let mut n = 0u64;
        for y in 0..h {
            for x in max..w - max {
                let pa = a.get_pixel((x - s) as u32, y as u32);
                let pb = b.get_pixel(x as u32, y as u32);
                for c in 0..3 {
                    sum += (pa[c] as i64 - pb[c] as i64).unsigned_abs();
                }
                n += 3;
            }
        }
        let m = sum as f64 / n as f64;
        if m < best.0 {
            best = (m, s);
        }
    }
    best.1
}

#[test]
fn turning_left_moves_content_right() {
    let w = room();
    let cam = Camera::demo();
    let f = cam.focal();
    for yaw0 in [0.0, 1.3, -2.0, 3.0] {
        let p = Pose {
            x: 5.0,
            y: 3.0,
            yaw: yaw0,
        };
        let a = render(&w, p, &cam);
        for delta in [0.08f64, -0.08, 0.15, -0.15] {
            let b = render(
                &w,
                Pose {
                    yaw: yaw0 + delta,
                    ..p
                },
                &cam,
            );
            let s = best_shift(&a, &b, 30);
            let want = (f * delta.tan()).round() as i64;
            assert!(
                s.signum() == delta.signum() as i64 && (s - want).abs() <= 2,
                "yaw {yaw0} turn {delta}: shift {s}, expected ≈ {want}"
            );
        }
    }
}

#[test]
fn same_pose_same_image_and_nearby_poses_differ() {
    let cam = Camera::demo();
    let w1 = World::generate(&WorldParams::indoor(), 9).unwrap();
    let w2 = World::generate(&WorldParams::indoor(), 9).unwrap();
    let planner = Planner::new(&w1, 0.4).unwrap();
    let c = planner.free_cells()[planner.free_cells().len() / 2];
    let (i, j) = ((c % w1.grid_size().0) as i64, (c / w1.grid_size().0) as i64);
    let (x, y) = w1.centre(i, j);
    let p = Pose { x, y, yaw: 0.7 };
    let a = render(&w1, p, &cam);
    assert_eq!(a, render(&w1, p, &cam));
    assert_eq!(a, render(&w2, p, &cam));
    let near = render(&w1, Pose { x: x + 0.02, ..p }, &cam);
    assert!(
        mad(&a, &near) > 0.2,
        "2 cm forward changed only {:.3}",
        mad(&a, &near)
    );
    let small = Camera {
        width: 64,
        height: 48,
        ..cam
    };
    assert_eq!(render(&w1, p, &small).dimensions(), (64, 48));
}

/// Writes sample frames and the MAD curves for eyeballing: `SYNTH_DUMP=dir cargo test ...`.
#[test]
fn dump_samples_when_asked() {
    let Ok(dir) = std::env::var("SYNTH_DUMP") else {
        return;
    };
    std::fs::create_dir_all(&dir).unwrap();
    let cam = Camera::demo();
    let w = room();
    for (k, p) in [
        Pose {
            x: 1.0,
            y: 2.2,
            yaw: 0.0,
        },
        Pose {
            x: 5.0,
            y: 3.0,
            yaw: 1.3,
        },
    ]
    .into_iter()
    .enumerate()
    {
        render(&w, p, &cam)
            .save(format!("{dir}/room_{k}.png"))
            .unwrap();
        let (rho, m) = straight_rho(&w, p, 0.11, &cam);
        println!("room {k}: rho {rho:.3} mad {m:.1?}");
    }
    for (params, seed) in [(WorldParams::indoor(), 1u64), (WorldParams::yard(), 3)] {
        let world = World::generate(&params, seed).unwrap();
        let planner = Planner::new(&world, 0.4).unwrap();
        let free = planner.free_cells();
        for k in 0..3 {
            let c = free[free.len() * (2 * k + 1) / 6];
            let (i, j) = (
                (c % world.grid_size().0) as i64,
                (c / world.grid_size().0) as i64,
            );
            let (x, y) = world.centre(i, j);
            let p = Pose {
                x,
                y,
                yaw: k as f64 * 2.0,
            };
            render(&world, p, &cam)
                .save(format!("{dir}/world{seed}_{k}.png"))
                .unwrap();
        }
    }
}

/// Per-band pixel change along a straight path, for diagnosing: `SYNTH_BANDS=x,y,yaw,step,seed`.
#[test]
fn bands_when_asked() {
    let Ok(spec) = std::env::var("SYNTH_BANDS") else {
        return;
    };
    let v: Vec<f64> = spec.split(',').map(|s| s.parse().unwrap()).collect();
    let world = if v[4] < 0.0 {
        room()
    } else {
        World::generate(&WorldParams::indoor(), v[4] as u64).unwrap()
    };
    let cam = Camera::demo();
    let p0 = Pose {
        x: v[0],
        y: v[1],
        yaw: v[2],
    };
    let f0 = render(&world, p0, &cam);
    for d in 1..=20 {
        let t = d as f64 * v[3];
        let p = Pose {
            x: p0.x + t * p0.yaw.cos(),
            y: p0.y + t * p0.yaw.sin(),
            ..p0
        };
        let f = render(&world, p, &cam);
        let band = |r0: u32, r1: u32| {
            let mut s = 0.0;
            for r in r0..r1 {
                for c in 0..cam.width {
                    for ch in 0..3 {
                        s += (f0.get_pixel(c, r)[ch] as f64 - f.get_pixel(c, r)[ch] as f64).abs();
                    }
                }
            }
            s / ((r1 - r0) * cam.width * 3) as f64
        };
        println!(
            "d {d:2}: top {:5.1} upper {:5.1} lower {:5.1} bottom {:5.1}",
            band(0, 30),
            band(30, 60),
            band(60, 90),
            band(90, 120)
        );
        if d == 10 {
            f.save("/tmp/band_d10.png").unwrap();
            f0.save("/tmp/band_d0.png").unwrap();
        }
    }
}
