//! The loss-curve PNG of a run (`loss_curve.png` beside `metrics.jsonl`): training loss per
//! step (blue), action loss (green), and epoch-end evaluation losses (red dots).

use std::path::Path;

use image::{Rgb, RgbImage};

const W: u32 = 800;
const H: u32 = 480;
const PAD: u32 = 40;

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < W && (y as u32) < H {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

/// Draws the curves of `run_dir/metrics.jsonl` into `run_dir/loss_curve.png`. Losses are on a
/// log₁₀ axis (they fall over orders of magnitude). Does nothing without metrics.
pub fn loss_curve(run_dir: &Path) -> anyhow::Result<()> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.jsonl")) else {
        return Ok(());
    };
    let mut train: Vec<(f64, f64)> = vec![];
    let mut action: Vec<(f64, f64)> = vec![];
    let mut eval: Vec<(f64, f64)> = vec![];
    for l in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(l) else {
            continue;
        };
        let (Some(step), Some(loss)) = (v["step"].as_f64(), v["loss"].as_f64()) else {
            continue;
        };
        if v["kind"] == "eval" {
            eval.push((step, loss));
        } else {
            train.push((step, loss));
            if let Some(a) = v["action_loss"].as_f64() {
                action.push((step, a));
            }
        }
    }
    if train.is_empty() {
        return Ok(());
    }
    let all = train.iter().chain(&action).chain(&eval);
    let pos: Vec<f64> = all.clone().map(|p| p.1).filter(|v| *v > 0.0).collect();
    let (lo, hi) = pos.iter().fold((f64::MAX, f64::MIN), |(a, b), v| {
        (a.min(v.log10()), b.max(v.log10()))
    });
    let (lo, hi) = if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    };
    let smax = all.map(|p| p.0).fold(1.0, f64::max);
    let to_px = |(s, v): (f64, f64)| {
        let x = PAD as f64 + (s / smax) * (W - 2 * PAD) as f64;
        let y = (H - PAD) as f64 - ((v.max(1e-30).log10() - lo) / (hi - lo)) * (H - 2 * PAD) as f64;
        (x, y)
    };
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let axis = Rgb([0, 0, 0]);
    line(
        &mut img,
        (PAD as f64, PAD as f64),
        (PAD as f64, (H - PAD) as f64),
        axis,
    );
    line(
        &mut img,
        (PAD as f64, (H - PAD) as f64),
        ((W - PAD) as f64, (H - PAD) as f64),
        axis,
    );
    // Decade grid lines.
    for d in (lo.floor() as i32)..=(hi.ceil() as i32) {
        let (_, y) = to_px((0.0, 10f64.powi(d)));
        if y > PAD as f64 && y < (H - PAD) as f64 {
            line(
                &mut img,
                (PAD as f64, y),
                ((W - PAD) as f64, y),
                Rgb([220, 220, 220]),
            );
        }
    }
    for (pts, c) in [(&action, Rgb([40, 160, 60])), (&train, Rgb([30, 80, 220]))] {
        for w in pts.windows(2) {
            line(&mut img, to_px(w[0]), to_px(w[1]), c);
        }
    }
    for p in &eval {
        let (x, y) = to_px(*p);
        for dx in -3..=3 {
            line(
                &mut img,
                (x + dx as f64, y - 3.0),
                (x + dx as f64, y + 3.0),
                Rgb([220, 30, 30]),
            );
        }
    }
    let path = run_dir.join("loss_curve.png");
    let tmp = run_dir.join(".loss_curve.png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png)?;
    std::fs::rename(&tmp, &path)?;
    Ok(())
}
