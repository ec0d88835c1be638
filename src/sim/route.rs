//! A route as an arc-length parametrized polyline: where a scenario's reference drive went, for
//! the metrics (checkpoints every 0.5 m, progress along it) and for predictors that know the
//! ground truth. A closed route (a loop) wraps: arc s and s + length are the same place.

use crate::geometry::{distance, Point};

#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pts: Vec<Point>,
    /// Arc length at each point (`arc[0] = 0`); for a closed route the closing segment from the
    /// last point back to the first is included in `length` but not listed.
    arc: Vec<f64>,
    length: f64,
    closed: bool,
}

impl Route {
    /// A route through `points` (consecutive duplicates dropped). A closed route joins the last
    /// point back to the first.
    pub fn new(points: &[Point], closed: bool) -> anyhow::Result<Self> {
        let mut pts: Vec<Point> = Vec::with_capacity(points.len());
        for &p in points {
            anyhow::ensure!(
                p[0].is_finite() && p[1].is_finite(),
                "route: point {p:?} is not finite"
            );
            if pts.last().is_none_or(|&q| distance(p, q) > 1e-9) {
                pts.push(p);
            }
        }
        if closed && pts.len() > 1 && distance(pts[0], *pts.last().unwrap()) <= 1e-9 {
            pts.pop();
        }
        anyhow::ensure!(pts.len() >= 2, "route: needs at least two distinct points");
        let mut arc = vec![0.0];
        for w in pts.windows(2) {
            arc.push(arc.last().unwrap() + distance(w[0], w[1]));
        }
        let mut length = *arc.last().unwrap();
        if closed {
            length += distance(*pts.last().unwrap(), pts[0]);
        }
        Ok(Self {
            pts,
            arc,
            length,
            closed,
        })
    }

    pub fn length(&self) -> f64 {
        self.length
    }

    pub fn is_closed(&self) -> bool {
        self.closed
    }

    pub fn points(&self) -> &[Point] {
        &self.pts
    }

    /// Arc length of each listed point.
    pub fn arcs(&self) -> &[f64] {
        &self.arc
    }

    /// Segment `k` (from point k to k + 1, or the closing one) as (start, end, start arc).
    fn segment(&self, k: usize) -> (Point, Point, f64) {
        let n = self.pts.len();
        (self.pts[k], self.pts[(k + 1) % n], self.arc[k])
    }

    fn segments(&self) -> usize {
        if self.closed {
            self.pts.len()
        } else {
            self.pts.len() - 1
        }
    }

    /// Wraps a closed route's arc into [0, length); clamps an open route's into [0, length].
    pub fn normalize(&self, s: f64) -> f64 {
        if self.closed {
            s.rem_euclid(self.length)
        } else {
            s.clamp(0.0, self.length)
        }
    }

    /// The point at arc `s` and the heading of the route there (radians, CCW from +x).
    pub fn at(&self, s: f64) -> (Point, f64) {
        let s = self.normalize(s);
        let k = match self.arc.binary_search_by(|a| a.total_cmp(&s)) {
            Ok(k) => k,
            Err(k) => k.saturating_sub(1),
        }
        .min(self.segments() - 1);
        let (a, b, s0) = self.segment(k);
        let len = distance(a, b).max(1e-12);
        let t = ((s - s0) / len).clamp(0.0, 1.0);
        (
            [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])],
            (b[1] - a[1]).atan2(b[0] - a[0]),
        )
    }

    /// The arc of the route point nearest to `p` among arcs in `[lo, hi]` (unwrapped: on a closed
    /// route `hi` may exceed the length, and the answer is then unwrapped too), with its
    /// distance. The whole route when `lo..hi` spans it.
    pub fn project_between(&self, p: Point, lo: f64, hi: f64) -> (f64, f64) {
        let mut best = (lo, f64::INFINITY);
        let n = self.segments();
        let laps: Vec<f64> = if self.closed {
            let first = (lo / self.length).floor() as i64;
            let last = (hi / self.length).floor() as i64;
            (first..=last).map(|l| l as f64 * self.length).collect()
        } else {
            vec![0.0]
        };
        for base in laps {
            for k in 0..n {
                let (a, b, s0) = self.segment(k);
                let len = distance(a, b);
                let (sa, sb) = (base + s0, base + s0 + len);
                if sb < lo || sa > hi || len <= 0.0 {
                    continue;
                }
                let d = [b[0] - a[0], b[1] - a[1]];
                let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / (len * len))
                    .clamp((lo - sa) / len, (hi - sa) / len)
                    .clamp(0.0, 1.0);
                let q = [a[0] + t * d[0], a[1] + t * d[1]];
                let dist = distance(p, q);
                if dist < best.1 {
                    best = (sa + t * len, dist);
                }
            }
        }
        best
    }

    /// Points every `spacing` metres from arc 0 (inclusive) to the end (inclusive for an open
    /// route; a closed one stops before coming back to arc 0), repeated over `laps` laps of a
    /// closed route. The paper's PTN checkpoints are these at 0.5 m.
    pub fn checkpoints(&self, spacing: f64, laps: usize) -> Vec<(f64, Point)> {
        let total = self.length * laps.max(1) as f64;
        let n = (total / spacing + 1e-9).floor() as usize;
        let mut out: Vec<(f64, Point)> = (0..=n)
            .map(|i| i as f64 * spacing)
            .filter(|&s| !self.closed || s < total - 1e-9)
            .map(|s| (s, self.at(s).0))
            .collect();
        if !self.closed && out.last().is_none_or(|c| self.length - c.0 > 1e-9) {
            out.push((self.length, self.at(self.length).0));
        }
        if self.closed {
            // The end of the last lap is the goal, the same place as arc 0.
            out.push((total, self.at(0.0).0));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arcs_points_and_projection() {
        let r = Route::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 0.0], [2.0, 1.0]], false).unwrap();
        assert_eq!(r.length(), 3.0);
        assert_eq!(r.at(1.0).0, [1.0, 0.0]);
        assert_eq!(r.at(2.5).0, [2.0, 0.5]);
        assert!((r.at(2.5).1 - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let (s, d) = r.project_between([1.5, 0.3], 0.0, 3.0);
        assert!((s - 1.5).abs() < 1e-12 && (d - 0.3).abs() < 1e-12);
        // Restricted to the second segment.
        let (s, _) = r.project_between([1.5, 0.3], 2.0, 3.0);
        assert!((s - 2.3).abs() < 1e-12, "{s}");
        let c = r.checkpoints(0.5, 1);
        assert_eq!(c.len(), 7);
        assert_eq!(c[6], (3.0, [2.0, 1.0]));
    }

    #[test]
    fn closed_routes_wrap() {
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let r = Route::new(&sq, true).unwrap();
        assert_eq!(r.length(), 4.0);
        assert_eq!(r.at(3.5).0, [0.0, 0.5]);
        assert_eq!(r.at(4.25).0, [0.25, 0.0]);
        // Projection across the seam, unwrapped beyond one lap.
        let (s, d) = r.project_between([0.25, 0.05], 3.5, 4.5);
        assert!((s - 4.25).abs() < 1e-12 && (d - 0.05).abs() < 1e-12, "{s}");
        // Two laps at 1 m: arcs 0..=8, the last one the start again.
        let c = r.checkpoints(1.0, 2);
        assert_eq!(c.len(), 9);
        assert_eq!(c[8], (8.0, [0.0, 0.0]));
    }
}
