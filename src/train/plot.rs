//! The loss-curve PNG of a run (`loss_curve.png` beside `metrics.jsonl`): training loss and
//! action loss per optimizer step, and each dataset's epoch-end evaluation loss, on a log₁₀
//! loss axis with tick values, axis labels, a legend and the run's name as title. Drawn with
//! the shared [`crate::plot`] canvas.

use std::collections::BTreeMap;
use std::path::Path;

use image::{Rgb, RgbImage};

use crate::plot::{
    legend, legend_height, text_height, Axes, Axis, Canvas, LegendEntry, Rect, Swatch,
};

const W: u32 = 800;
const H: u32 = 480;
const PAD: i64 = 12;
pub const TRAIN: Rgb<u8> = Rgb([30, 80, 220]);
pub const ACTION: Rgb<u8> = Rgb([40, 160, 60]);
/// Evaluated datasets' colours, in name order (none blue or green, the per-step series').
pub const EVAL: [Rgb<u8>; 6] = [
    Rgb([220, 30, 30]),
    Rgb([255, 127, 14]),
    Rgb([148, 103, 189]),
    Rgb([140, 86, 75]),
    Rgb([227, 119, 194]),
    Rgb([23, 190, 207]),
];

/// The series of a `metrics.jsonl`: (step, value) per training step, and per evaluated
/// dataset (in name order) its epoch-end losses.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Curves {
    pub train: Vec<(f64, f64)>,
    pub action: Vec<(f64, f64)>,
    pub eval: BTreeMap<String, Vec<(f64, f64)>>,
}

impl Curves {
    /// Reads the lines it understands; others (a partly written last line) are skipped.
    pub fn parse(text: &str) -> Self {
        let mut c = Curves::default();
        for l in text.lines() {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(l) else {
                continue;
            };
            let (Some(step), Some(loss)) = (v["step"].as_f64(), v["loss"].as_f64()) else {
                continue;
            };
            if v["kind"] == "eval" {
                let ds = v["dataset"].as_str().unwrap_or("eval").to_owned();
                c.eval.entry(ds).or_default().push((step, loss));
            } else {
                c.train.push((step, loss));
                if let Some(a) = v["action_loss"].as_f64() {
                    c.action.push((step, a));
                }
            }
        }
        c
    }

    fn points(&self) -> impl Iterator<Item = &(f64, f64)> {
        self.train
            .iter()
            .chain(&self.action)
            .chain(self.eval.values().flatten())
    }

    /// The axes over every positive loss, padded by 5 % of the log range (half a decade each
    /// way when all are equal); None when there is none.
    pub fn axes(&self, outer: Rect) -> Option<Axes> {
        let logs: Vec<f64> = self
            .points()
            .map(|p| p.1)
            .filter(|v| *v > 0.0 && v.is_finite())
            .map(f64::log10)
            .collect();
        let lo = logs.iter().copied().reduce(f64::min)?;
        let hi = logs.iter().copied().reduce(f64::max)?;
        let pad = if hi - lo < 1e-9 {
            0.5
        } else {
            0.05 * (hi - lo)
        };
        let smax = self.points().map(|p| p.0).fold(1.0, f64::max);
        Some(Axes::within(
            outer,
            // 2 % beyond the last step: its evaluation marker is not cut by the frame.
            Axis::linear_min_step("optimizer step", 0.0, smax * 1.02, 1.0),
            Axis::log10(
                "loss (log scale)",
                10f64.powf(lo - pad),
                10f64.powf(hi + pad),
            ),
            2,
        ))
    }

    fn legend(&self) -> Vec<LegendEntry> {
        let mut e = vec![
            LegendEntry::new(Swatch::Line(TRAIN, 3), "training loss (per step)"),
            LegendEntry::new(Swatch::Line(ACTION, 3), "action loss (per step)"),
        ];
        for (i, ds) in self.eval.keys().enumerate() {
            e.push(LegendEntry::new(
                Swatch::Marker(eval_color(i), 3),
                format!("eval loss, {ds} (epoch end)"),
            ));
        }
        e
    }
}

fn eval_color(i: usize) -> Rgb<u8> {
    EVAL[i % EVAL.len()]
}

/// The figure of `curves` titled with the run's name; None without a positive loss.
pub fn render(curves: &Curves, run_name: &str) -> Option<RgbImage> {
    let inner = W as i64 - 2 * PAD;
    let entries = curves.legend();
    let leg_h = legend_height(inner, &entries, 2);
    let last = curves.train.last().map_or(String::new(), |&(s, l)| {
        format!("{s} optimizer steps, last training loss {l:.4}")
    });
    let top = PAD + text_height(3) + 6 + text_height(2) + 6;
    let legend_y = H as i64 - PAD - leg_h;
    let axes = curves.axes(Rect::new(PAD, top, W as i64 - PAD, legend_y - 8))?;
    let mut c = Canvas::new(W, H);
    c.heading(PAD, PAD, inner, &format!("loss curve: {run_name}"), &last);
    axes.draw(&mut c, false);
    axes.polyline(&mut c, &curves.action, 1, ACTION);
    axes.polyline(&mut c, &curves.train, 1, TRAIN);
    for (i, pts) in curves.eval.values().enumerate() {
        axes.markers(&mut c, pts, 3, eval_color(i));
    }
    legend(&mut c, PAD, legend_y, inner, &entries, 2);
    Some(c.img)
}

/// The run's name for the title: its folder's name.
fn run_name(run_dir: &Path) -> String {
    let dir = run_dir
        .canonicalize()
        .unwrap_or_else(|_| run_dir.to_owned());
    dir.file_name()
        .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into())
}

/// Draws the curves of `run_dir/metrics.jsonl` into `run_dir/loss_curve.png`. Losses are on a
/// log₁₀ axis (they fall over orders of magnitude). Does nothing without metrics.
pub fn loss_curve(run_dir: &Path) -> anyhow::Result<()> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.jsonl")) else {
        return Ok(());
    };
    let curves = Curves::parse(&text);
    if curves.train.is_empty() {
        return Ok(());
    }
    let Some(img) = render(&curves, &run_name(run_dir)) else {
        return Ok(());
    };
    let path = run_dir.join("loss_curve.png");
    let tmp = run_dir.join(".loss_curve.png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png)?;
    std::fs::rename(&tmp, &path)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{glyph, BLACK};

    fn metrics() -> String {
        let mut s = String::new();
        for step in 1..=40u64 {
            let loss = 2.0 * (-(step as f64) / 8.0).exp();
            s += &format!(
                "{{\"step\":{step},\"epoch\":0,\"loss\":{loss},\"action_loss\":{}}}\n",
                loss / 2.0
            );
            if step % 20 == 0 {
                for (ds, f) in [("synth_mid", 1.5), ("synth_fast", 3.0)] {
                    s += &format!(
                        "{{\"kind\":\"eval\",\"step\":{step},\"epoch\":0,\"dataset\":\"{ds}\",\"loss\":{}}}\n",
                        loss * f
                    );
                }
            }
        }
        s + "{\"step\": 41, \"lo"
    }

    #[test]
    fn parses_series_per_kind_and_dataset() {
        let c = Curves::parse(&metrics());
        assert_eq!((c.train.len(), c.action.len()), (40, 40));
        let names: Vec<&String> = c.eval.keys().collect();
        assert_eq!(names, ["synth_fast", "synth_mid"]);
        assert_eq!(c.eval["synth_mid"].len(), 2);
    }

    #[test]
    fn the_loss_axis_has_decade_ticks_and_the_step_axis_whole_steps() {
        let c = Curves::parse(&metrics());
        let a = c.axes(Rect::new(0, 0, 799, 399)).unwrap();
        let y: Vec<&str> = a.y.ticks.iter().map(|t| t.label.as_str()).collect();
        // Losses from 2·e^(-5)/2 ≈ 0.0067 to 2: decades 0.01, 0.1, 1 (with 2 and 5 between
        // when under two decades are shown).
        assert!(
            y.contains(&"0.01") && y.contains(&"0.1") && y.contains(&"1"),
            "{y:?}"
        );
        let x: Vec<&str> = a.x.ticks.iter().map(|t| t.label.as_str()).collect();
        assert_eq!(x, ["0", "10", "20", "30", "40"]);
        assert_eq!(a.y.label, "loss (log scale)");
        assert_eq!(a.x.label, "optimizer step");
    }

    #[test]
    fn the_png_has_a_titled_run_axes_and_a_legend_swatch_per_series() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("demo_run");
        std::fs::create_dir(&run).unwrap();
        std::fs::write(run.join("metrics.jsonl"), metrics()).unwrap();
        loss_curve(&run).unwrap();
        let img = image::open(run.join("loss_curve.png")).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (W, H));
        let dark_in = |r: Rect| {
            (r.y0..=r.y1)
                .flat_map(|y| (r.x0..=r.x1).map(move |x| (x, y)))
                .filter(|&(x, y)| *img.get_pixel(x as u32, y as u32) == BLACK)
                .count()
        };
        // Title: "loss curve: demo_run" at scale 3 fills the first text line.
        let title_w = crate::plot::text_width("loss curve: demo_run", 3);
        assert!(dark_in(Rect::new(PAD, PAD, PAD + title_w, PAD + 14)) > 150);
        assert_eq!(
            dark_in(Rect::new(PAD + title_w + 13, PAD, 780, PAD + 14)),
            0
        );
        // Tick values and axis labels left of and below the frame.
        let c = Curves::parse(&metrics());
        let top = PAD + text_height(3) + 6 + text_height(2) + 6;
        let leg_h = legend_height(W as i64 - 2 * PAD, &c.legend(), 2);
        let a = c
            .axes(Rect::new(
                PAD,
                top,
                W as i64 - PAD,
                H as i64 - PAD - leg_h - 8,
            ))
            .unwrap();
        let r = a.rect;
        assert!(dark_in(Rect::new(0, r.y0, r.x0 - 5, r.y1)) > 100);
        assert!(dark_in(Rect::new(r.x0, r.y1 + 5, r.x1, r.y1 + 40)) > 100);
        // Every series colour appears below the frame (legend swatches), not only in it.
        let below = |col: Rgb<u8>| {
            (r.y1 as u32 + 1..H)
                .flat_map(|y| (0..W).map(move |x| (x, y)))
                .any(|(x, y)| *img.get_pixel(x, y) == col)
        };
        for col in [TRAIN, ACTION, EVAL[0], EVAL[1]] {
            assert!(below(col), "{col:?}");
            assert!(
                img.enumerate_pixels()
                    .any(|(x, y, p)| *p == col && r.contains(x as i64, y as i64)),
                "{col:?} in the frame"
            );
        }
        for e in c.legend() {
            assert!(e.label.chars().all(|ch| glyph(ch).is_some()), "{}", e.label);
        }
    }

    #[test]
    fn no_positive_loss_draws_nothing() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("metrics.jsonl"),
            "{\"step\":1,\"loss\":0.0,\"action_loss\":0.0}\n",
        )
        .unwrap();
        loss_curve(dir.path()).unwrap();
        assert!(!dir.path().join("loss_curve.png").exists());
    }
}
