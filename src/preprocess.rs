//! Image preprocessing shared by the data pipeline, deployment and the encoder: one resize and
//! one normalization, as the Hugging Face DINOv3 image processor does them (rescale to [0, 1],
//! antialiased bilinear resize straight to the target size, ImageNet mean/std).
//!
//! Images here are planar `[3, H, W]` f32 buffers, the layout the encoder takes.

use image::DynamicImage;

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Resampling taps of one output position: first input index and normalized weights.
#[derive(Debug, Clone)]
struct Taps {
    start: usize,
    weights: Vec<f32>,
}

/// Antialiased bilinear (triangle filter widened by the downscale factor) taps, as PyTorch's
/// `interpolate(..., mode="bilinear", antialias=True, align_corners=False)` and PIL compute them.
fn taps(input: usize, output: usize) -> Vec<Taps> {
    let scale = input as f64 / output as f64;
    let (support, inv) = if scale >= 1.0 {
        (scale, 1.0 / scale)
    } else {
        (1.0, 1.0)
    };
    (0..output)
        .map(|i| {
            let center = scale * (i as f64 + 0.5);
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(input as i64) as usize;
            let raw: Vec<f64> = (xmin..xmax)
                .map(|j| {
                    let x = ((j as f64 - center + 0.5) * inv).abs();
                    if x < 1.0 {
                        1.0 - x
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = raw.iter().sum();
            let weights = raw
                .iter()
                .map(|w| if total != 0.0 { w / total } else { 0.0 } as f32)
                .collect();
            Taps {
                start: xmin,
                weights,
            }
        })
        .collect()
}

/// Resizes a planar `[c, h, w]` image to `[c, out_h, out_w]` (antialiased bilinear), horizontal
/// pass first.
pub fn resize_planar(
    src: &[f32],
    c: usize,
    h: usize,
    w: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    assert_eq!(src.len(), c * h * w, "planar buffer size");
    let tx = taps(w, out_w);
    let ty = taps(h, out_h);
    let mut tmp = vec![0f32; c * h * out_w];
    for ch in 0..c {
        for y in 0..h {
            let row = &src[(ch * h + y) * w..(ch * h + y + 1) * w];
            let out = &mut tmp[(ch * h + y) * out_w..(ch * h + y + 1) * out_w];
            for (o, t) in out.iter_mut().zip(&tx) {
                *o = t
                    .weights
                    .iter()
                    .zip(&row[t.start..])
                    .map(|(w, v)| w * v)
                    .sum();
            }
        }
    }
    let mut dst = vec![0f32; c * out_h * out_w];
    for ch in 0..c {
        let plane = &tmp[ch * h * out_w..(ch + 1) * h * out_w];
        for (oy, t) in ty.iter().enumerate() {
            let out = &mut dst[(ch * out_h + oy) * out_w..(ch * out_h + oy + 1) * out_w];
            for (k, wgt) in t.weights.iter().enumerate() {
                let row = &plane[(t.start + k) * out_w..(t.start + k + 1) * out_w];
                for (o, v) in out.iter_mut().zip(row) {
                    *o += wgt * v;
                }
            }
        }
    }
    dst
}

/// Interleaved RGB bytes (`h·w·3`) → planar `[3, h, w]` in [0, 1].
pub fn rgb_to_planar(rgb: &[u8], w: usize, h: usize) -> Vec<f32> {
    assert_eq!(rgb.len(), w * h * 3, "RGB buffer size");
    let n = w * h;
    let mut out = vec![0f32; 3 * n];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * n + i] = px[c] as f32 / 255.0;
        }
    }
    out
}

/// In-place ImageNet normalization of a planar `[3, h, w]` buffer.
pub fn normalize(planar: &mut [f32]) {
    let n = planar.len() / 3;
    for c in 0..3 {
        let (m, s) = (IMAGENET_MEAN[c], IMAGENET_STD[c]);
        for v in &mut planar[c * n..(c + 1) * n] {
            *v = (*v - m) / s;
        }
    }
}

/// The encoder's input from raw interleaved RGB bytes: `[3, out_h, out_w]`, normalized.
pub fn preprocess_rgb(rgb: &[u8], w: usize, h: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    let planar = rgb_to_planar(rgb, w, h);
    let mut out = resize_planar(&planar, 3, h, w, out_h, out_w);
    normalize(&mut out);
    out
}

/// The encoder's input from a decoded image (any colour type is converted to RGB8).
pub fn preprocess_image(img: &DynamicImage, out_h: usize, out_w: usize) -> Vec<f32> {
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    preprocess_rgb(rgb.as_raw(), w as usize, h as usize, out_h, out_w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_resize_keeps_pixels() {
        let src: Vec<f32> = (0..2 * 3 * 4).map(|v| v as f32).collect();
        assert_eq!(resize_planar(&src, 2, 3, 4, 3, 4), src);
    }

    #[test]
    fn halving_averages_pairs() {
        // Downscale ×2: the widened triangle covers 4 inputs with weights 1/8, 3/8, 3/8, 1/8
        // (clipped and renormalized at the borders).
        let src = [0.0, 8.0, 16.0, 24.0];
        let out = resize_planar(&src, 1, 1, 4, 1, 2);
        // Left output centre 1.0: taps j=0,1,2 with raw weights 0.75, 0.75, 0.25 → /1.75.
        let left = (0.0 * 0.75 + 8.0 * 0.75 + 16.0 * 0.25) / 1.75;
        let right = (8.0 * 0.25 + 16.0 * 0.75 + 24.0 * 0.75) / 1.75;
        assert!(
            (out[0] - left).abs() < 1e-5 && (out[1] - right).abs() < 1e-5,
            "{out:?}"
        );
    }

    #[test]
    fn constant_image_stays_constant_and_normalizes() {
        let rgb = vec![128u8; 7 * 5 * 3];
        let out = preprocess_rgb(&rgb, 7, 5, 16, 32);
        for c in 0..3 {
            let want = (128.0 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            for v in &out[c * 512..(c + 1) * 512] {
                assert!((v - want).abs() < 1e-5);
            }
        }
    }
}
