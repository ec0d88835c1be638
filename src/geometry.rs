//! Planar geometry shared by data, evaluation and navigation: robot-frame transforms,
//! Savitzky–Golay smoothing, curvature, and point-to-polyline distance (cross-track error).
//! Everything is f64 on `[x, y]` points; nothing here knows about files or tensors.

pub type Point = [f64; 2];

/// `p` expressed in the frame of a robot at `origin` heading `yaw`: R(−yaw)·(p − origin).
/// x is forward, y is to the left.
pub fn to_local(origin: Point, yaw: f64, p: Point) -> Point {
    let (s, c) = yaw.sin_cos();
    let dx = p[0] - origin[0];
    let dy = p[1] - origin[1];
    [c * dx + s * dy, -s * dx + c * dy]
}

pub fn distance(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Savitzky–Golay smoothing of one coordinate sequence, as SciPy's `savgol_filter(x, window,
/// order)` with its default `mode="interp"`: interior points take the centred least-squares
/// polynomial's value; the first and last `window/2` points take the value of the polynomial
/// fitted to the first (last) `window` samples. Returns `None` when the sequence is shorter than
/// the window, the window is even, or `order ≥ window` (SciPy refuses those too).
pub fn savgol(x: &[f64], window: usize, order: usize) -> Option<Vec<f64>> {
    if window.is_multiple_of(2) || order >= window || x.len() < window {
        return None;
    }
    let half = window / 2;
    let weights: Vec<Vec<f64>> = (0..window)
        .map(|at| savgol_weights(window, order, at))
        .collect();
    let n = x.len();
    let out = (0..n)
        .map(|i| {
            let (start, at) = if i < half {
                (0, i)
            } else if i + half >= n {
                (n - window, i - (n - window))
            } else {
                (i - half, half)
            };
            weights[at]
                .iter()
                .zip(&x[start..start + window])
                .map(|(w, v)| w * v)
                .sum()
        })
        .collect();
    Some(out)
}

/// Weights w such that Σ w_j x_j is the value at sample `at` of the least-squares polynomial of
/// degree `order` through samples 0..window: row `at` of V (VᵀV)⁻¹ Vᵀ.
pub fn savgol_weights(window: usize, order: usize, at: usize) -> Vec<f64> {
    let m = order + 1;
    // Centre the abscissa for conditioning.
    let c = (window as f64 - 1.0) / 2.0;
    let v = |j: usize, p: usize| (j as f64 - c).powi(p as i32);
    // Normal matrix A = VᵀV (m×m) and right-hand side b = v(at) (the evaluation row).
    let mut a = vec![vec![0.0; m]; m];
    for (p, row) in a.iter_mut().enumerate() {
        for (q, cell) in row.iter_mut().enumerate() {
            *cell = (0..window).map(|j| v(j, p) * v(j, q)).sum();
        }
    }
    let b: Vec<f64> = (0..m).map(|p| v(at, p)).collect();
    let y = solve(a, b);
    // w_j = Σ_p v(j, p) y_p
    (0..window)
        .map(|j| (0..m).map(|p| v(j, p) * y[p]).sum())
        .collect()
}

/// Gaussian elimination with partial pivoting for the small symmetric positive systems above.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        b.swap(col, piv);
        let (top, rest) = a.split_at_mut(col + 1);
        let (btop, brest) = b.split_at_mut(col + 1);
        let prow = &top[col];
        for (row, br) in rest.iter_mut().zip(brest.iter_mut()) {
            let f = row[col] / prow[col];
            for (x, p) in row.iter_mut().zip(prow).skip(col) {
                *x -= f * p;
            }
            *br -= f * btop[col];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = a[r].iter().zip(&x).skip(r + 1).map(|(a, x)| a * x).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x
}

/// Smooth both coordinates of a path (window 11, order 3 in the paper's analysis).
pub fn savgol_path(points: &[Point], window: usize, order: usize) -> Option<Vec<Point>> {
    let xs: Vec<f64> = points.iter().map(|p| p[0]).collect();
    let ys: Vec<f64> = points.iter().map(|p| p[1]).collect();
    let xs = savgol(&xs, window, order)?;
    let ys = savgol(&ys, window, order)?;
    Some(xs.into_iter().zip(ys).map(|(x, y)| [x, y]).collect())
}

/// Signed curvature (1/m, left turns positive) at each point: the Menger curvature of the point
/// and its two neighbours, 4·area / (|ab|·|bc|·|ca|) — exact for points on a circle whatever the
/// sampling. End points copy their neighbour. A point with a coincident neighbour (a stopped
/// robot) has no direction and gets NaN. Fewer than 3 points: all NaN.
pub fn curvature(points: &[Point]) -> Vec<f64> {
    let n = points.len();
    if n < 3 {
        return vec![f64::NAN; n];
    }
    let mut k = vec![f64::NAN; n];
    for (i, w) in points.windows(3).enumerate() {
        let (a, b, c) = (w[0], w[1], w[2]);
        let ab = distance(a, b);
        let bc = distance(b, c);
        let ca = distance(c, a);
        if ab < 1e-12 || bc < 1e-12 {
            continue;
        }
        let cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        k[i + 1] = 2.0 * cross / (ab * bc * ca.max(1e-300));
    }
    k[0] = k[1];
    k[n - 1] = k[n - 2];
    k
}

/// Distance from `p` to the segment a–b.
pub fn point_to_segment(p: Point, a: Point, b: Point) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    if len2 == 0.0 {
        return distance(p, a);
    }
    let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0);
    distance(p, [a[0] + t * d[0], a[1] + t * d[1]])
}

/// Distance from `p` to the nearest point of a polyline (one point: distance to it; none: None).
pub fn point_to_polyline(p: Point, line: &[Point]) -> Option<f64> {
    match line {
        [] => None,
        [a] => Some(distance(p, *a)),
        _ => line
            .windows(2)
            .map(|w| point_to_segment(p, w[0], w[1]))
            .min_by(f64::total_cmp),
    }
}

/// Cross-track error of `points` against `line`: (mean, max) point-to-polyline distance.
pub fn cross_track_error(points: &[Point], line: &[Point]) -> Option<(f64, f64)> {
    if points.is_empty() {
        return None;
    }
    let d: Vec<f64> = points
        .iter()
        .map(|&p| point_to_polyline(p, line))
        .collect::<Option<_>>()?;
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let max = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((mean, max))
}

/// Linear-interpolation percentile (NumPy's default), `q` in [0, 100]; None when empty.
pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 100.0) / 100.0 * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    Some(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn local_frame() {
        // Robot at (1, 1) facing +y (yaw π/2): the world point (1, 3) is 2 m straight ahead,
        // (0, 1) is 1 m to its left.
        let f = to_local([1.0, 1.0], PI / 2.0, [1.0, 3.0]);
        assert!(close(f[0], 2.0, 1e-12) && close(f[1], 0.0, 1e-12));
        let l = to_local([1.0, 1.0], PI / 2.0, [0.0, 1.0]);
        assert!(close(l[0], 0.0, 1e-12) && close(l[1], 1.0, 1e-12));
    }

    #[test]
    fn savgol_known_coefficients() {
        // The classic tables: window 5 order 2 = [-3, 12, 17, 12, -3]/35;
        // window 11 order 3 (same as order 2 at the centre) = [-36, 9, 44, 69, 84, 89, …]/429.
        let w = savgol_weights(5, 2, 2);
        for (a, b) in w.iter().zip([-3.0, 12.0, 17.0, 12.0, -3.0]) {
            assert!(close(*a, b / 35.0, 1e-12), "{w:?}");
        }
        let w = savgol_weights(11, 3, 5);
        let want = [
            -36.0, 9.0, 44.0, 69.0, 84.0, 89.0, 84.0, 69.0, 44.0, 9.0, -36.0,
        ];
        for (a, b) in w.iter().zip(want) {
            assert!(close(*a, b / 429.0, 1e-12), "{w:?}");
        }
    }

    #[test]
    fn savgol_keeps_cubics_exactly_even_at_the_edges() {
        let x: Vec<f64> = (0..20)
            .map(|i| {
                let t = i as f64;
                0.5 * t * t * t - 2.0 * t * t + t - 7.0
            })
            .collect();
        let y = savgol(&x, 11, 3).unwrap();
        for (a, b) in x.iter().zip(&y) {
            assert!(close(*a, *b, 1e-7 * a.abs().max(1.0)), "{a} vs {b}");
        }
        // A spike is spread out: the centre keeps 89/429 of it.
        let mut spike = vec![0.0; 21];
        spike[10] = 429.0;
        let s = savgol(&spike, 11, 3).unwrap();
        assert!(close(s[10], 89.0, 1e-9) && close(s[5], -36.0, 1e-9));
        assert!(savgol(&x[..10], 11, 3).is_none());
        assert!(savgol(&x, 10, 3).is_none());
    }

    #[test]
    fn circle_curvature_is_one_over_r() {
        for (r, n, dir) in [(2.0, 40, 1.0), (0.5, 7, -1.0)] {
            let pts: Vec<Point> = (0..n)
                .map(|i| {
                    let a = dir * i as f64 * 0.3;
                    [r * a.cos(), r * a.sin()]
                })
                .collect();
            for k in curvature(&pts) {
                assert!(close(k, dir / r, 1e-9), "{k} vs {}", dir / r);
            }
        }
        let line: Vec<Point> = (0..5).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert!(curvature(&line).iter().all(|k| close(*k, 0.0, 1e-12)));
        let stopped = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]];
        assert!(curvature(&stopped).iter().all(|k| k.is_nan()));
    }

    #[test]
    fn smoothed_circle_keeps_its_curvature() {
        // A cubic fit over 11 points of a 10°-per-sample arc barely changes it.
        let pts: Vec<Point> = (0..30)
            .map(|i| {
                let a = i as f64 * 10f64.to_radians();
                [3.0 * a.cos(), 3.0 * a.sin()]
            })
            .collect();
        let s = savgol_path(&pts, 11, 3).unwrap();
        for k in &curvature(&s)[6..24] {
            assert!(close(*k, 1.0 / 3.0, 2e-3), "{k}");
        }
    }

    #[test]
    fn polyline_distances() {
        let l = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]];
        // Above the first segment: perpendicular distance.
        assert!(close(
            point_to_polyline([2.0, 1.5], &l).unwrap(),
            1.5,
            1e-12
        ));
        // Beyond the start: distance to the end point (3-4-5 triangle).
        assert!(close(
            point_to_polyline([-3.0, -4.0], &l).unwrap(),
            5.0,
            1e-12
        ));
        // Inside the corner, nearer the second segment.
        assert!(close(
            point_to_polyline([3.5, 2.0], &l).unwrap(),
            0.5,
            1e-12
        ));
        assert!(close(
            point_to_polyline([1.0, 1.0], &[[1.0, 4.0]]).unwrap(),
            3.0,
            1e-12
        ));
        assert!(point_to_polyline([0.0, 0.0], &[]).is_none());
        let (mean, max) = cross_track_error(&[[2.0, 1.0], [4.0, 0.0], [5.0, 1.0]], &l).unwrap();
        assert!(close(mean, 2.0 / 3.0, 1e-12) && close(max, 1.0, 1e-12));
    }

    #[test]
    fn numpy_percentile() {
        // np.percentile([1, 2, 3, 4], 75) = 3.25
        assert_eq!(percentile(&[4.0, 1.0, 3.0, 2.0], 75.0), Some(3.25));
        assert_eq!(percentile(&[], 50.0), None);
    }
}
