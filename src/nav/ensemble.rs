//! Several trained models driving as one: each answer is the members' mean. Models of one recipe
//! trained with different seeds fail on different junctions of the closed-loop benchmark (whole
//! worlds flip between all and nothing with the seed), so averaging them asks whether those
//! failures are the members' own noise rather than the recipe's.

use anyhow::{bail, Result};

use super::navigator::{Context, Prediction, Predictor};

/// Which part of the answer the members average.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Averaged {
    /// Distances and waypoints.
    Both,
    /// Distances only: every member localizes, the first one steers. Tells whether a failing
    /// ensemble loses its way in the localization or in the mean of disagreeing waypoints.
    Distances,
}

/// Members that share the map and the context length; their predictions are averaged.
pub struct Ensemble<P> {
    members: Vec<P>,
    averaged: Averaged,
}

impl<P: Predictor> Ensemble<P> {
    /// At least one member; all must see the same number of frames and the same map.
    pub fn new(members: Vec<P>) -> Result<Self> {
        let Some(first) = members.first() else {
            bail!("an ensemble needs at least one member");
        };
        let (k, n) = (first.context_len(), first.num_nodes());
        for (i, m) in members.iter().enumerate().skip(1) {
            if m.context_len() != k || m.num_nodes() != n {
                bail!(
                    "ensemble member {i} sees {} frames over {} map nodes, member 0 {k} over {n}",
                    m.context_len(),
                    m.num_nodes()
                );
            }
        }
        Ok(Self {
            members,
            averaged: Averaged::Both,
        })
    }

    /// Average only what `averaged` names (see [`Averaged`]).
    pub fn averaging(mut self, averaged: Averaged) -> Self {
        self.averaged = averaged;
        self
    }

    pub fn members_mut(&mut self) -> &mut [P] {
        &mut self.members
    }
}

impl<P: Predictor> Predictor for Ensemble<P> {
    fn context_len(&self) -> usize {
        self.members[0].context_len()
    }

    fn num_nodes(&self) -> usize {
        self.members[0].num_nodes()
    }

    /// Distance and every waypoint coordinate are the members' means, the heading's (cos, sin)
    /// renormalized so it stays a unit vector when members disagree; with
    /// [`Averaged::Distances`] the waypoints are the first member's as it gave them.
    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let answers = self
            .members
            .iter_mut()
            .map(|m| m.predict(context, candidates))
            .collect::<Result<Vec<_>>>()?;
        let scale = 1.0 / answers.len() as f32;
        (0..candidates.len())
            .map(|c| {
                let mut preds = Vec::with_capacity(answers.len());
                for (i, answer) in answers.iter().enumerate() {
                    let Some(p) = answer.get(c) else {
                        bail!(
                            "ensemble member {i} answered fewer than {} candidates",
                            candidates.len()
                        );
                    };
                    preds.push(p);
                }
                let horizon = preds[0].waypoints.len();
                if let Some((i, p)) = preds
                    .iter()
                    .enumerate()
                    .find(|(_, p)| p.waypoints.len() != horizon)
                {
                    bail!(
                        "ensemble member {i} predicts {} waypoints, member 0 {horizon}",
                        p.waypoints.len()
                    );
                }
                let distance = preds.iter().map(|p| p.distance * scale).sum();
                let waypoints = match self.averaged {
                    Averaged::Distances => preds[0].waypoints.clone(),
                    Averaged::Both => mean_waypoints(&preds, horizon, scale),
                };
                Ok(Prediction {
                    distance,
                    waypoints,
                })
            })
            .collect()
    }
}

/// The members' mean waypoints, each heading's (cos, sin) renormalized.
fn mean_waypoints(preds: &[&Prediction], horizon: usize, scale: f32) -> Vec<[f32; 4]> {
    let mut waypoints = vec![[0.0f32; 4]; horizon];
    for p in preds {
        for (acc, w) in waypoints.iter_mut().zip(&p.waypoints) {
            for (a, v) in acc.iter_mut().zip(w) {
                *a += v * scale;
            }
        }
    }
    for w in &mut waypoints {
        let norm = w[2].hypot(w[3]);
        if norm > 1e-6 {
            w[2] /= norm;
            w[3] /= norm;
        } else {
            (w[2], w[3]) = (1.0, 0.0);
        }
    }
    waypoints
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Answers every candidate with its own distance and a fixed waypoint set.
    struct Fixed {
        k: usize,
        nodes: usize,
        distance: f32,
        waypoints: Vec<[f32; 4]>,
    }

    impl Predictor for Fixed {
        fn context_len(&self) -> usize {
            self.k
        }
        fn num_nodes(&self) -> usize {
            self.nodes
        }
        fn predict(&mut self, _: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
            Ok(candidates
                .iter()
                .map(|&c| Prediction {
                    distance: self.distance + c as f32,
                    waypoints: self.waypoints.clone(),
                })
                .collect())
        }
    }

    fn fixed(distance: f32, waypoints: Vec<[f32; 4]>) -> Fixed {
        Fixed {
            k: 5,
            nodes: 4,
            distance,
            waypoints,
        }
    }

    fn context() -> Context {
        Context {
            frames: Vec::new(),
            history: Vec::new(),
        }
    }

    #[test]
    fn averages_distances_and_waypoints_and_renormalizes_the_heading() {
        // A left turn and straight on: the mean heads half-way, its heading at 45°.
        let left = fixed(2.0, vec![[1.0, 1.0, 0.0, 1.0]]);
        let ahead = fixed(6.0, vec![[3.0, 0.0, 1.0, 0.0]]);
        let mut e = Ensemble::new(vec![left, ahead]).unwrap();
        let out = e.predict(&context(), &[0, 2]).unwrap();
        assert_eq!(out.len(), 2);
        assert!((out[0].distance - 4.0).abs() < 1e-6);
        assert!((out[1].distance - 6.0).abs() < 1e-6, "node 2: (4 + 8) / 2");
        let w = out[1].waypoints[0];
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (got, want) in w.iter().zip([2.0, 0.5, h, h]) {
            assert!((got - want).abs() < 1e-6, "{w:?}");
        }
    }

    #[test]
    fn averaging_distances_only_keeps_the_first_members_waypoints() {
        let left = fixed(2.0, vec![[1.0, 1.0, 0.0, 1.0]]);
        let ahead = fixed(6.0, vec![[3.0, 0.0, 1.0, 0.0]]);
        let mut e = Ensemble::new(vec![left, ahead])
            .unwrap()
            .averaging(Averaged::Distances);
        let out = e.predict(&context(), &[1]).unwrap();
        assert!((out[0].distance - 5.0).abs() < 1e-6, "(3 + 7) / 2");
        assert_eq!(out[0].waypoints, vec![[1.0, 1.0, 0.0, 1.0]]);
    }

    #[test]
    fn one_member_answers_as_itself() {
        let wps = vec![[1.0, -0.5, 0.6, -0.8], [2.0, -1.0, 0.6, -0.8]];
        let mut e = Ensemble::new(vec![fixed(3.0, wps.clone())]).unwrap();
        let out = e.predict(&context(), &[1]).unwrap();
        assert!((out[0].distance - 4.0).abs() < 1e-6);
        for (a, b) in out[0].waypoints.iter().zip(&wps) {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn members_must_agree_on_the_map_context_and_horizon() {
        assert!(Ensemble::<Fixed>::new(Vec::new()).is_err());
        let mut other = fixed(1.0, vec![[1.0, 0.0, 1.0, 0.0]]);
        other.nodes = 5;
        let e = Ensemble::new(vec![fixed(1.0, vec![[1.0, 0.0, 1.0, 0.0]]), other]);
        let msg = format!("{:#}", e.err().unwrap());
        assert!(
            msg.contains("member 1") && msg.contains("5 map nodes"),
            "{msg}"
        );
        let two = fixed(1.0, vec![[1.0, 0.0, 1.0, 0.0]; 2]);
        let mut e = Ensemble::new(vec![fixed(1.0, vec![[1.0, 0.0, 1.0, 0.0]]), two]).unwrap();
        let msg = format!("{:#}", e.predict(&context(), &[0]).unwrap_err());
        assert!(msg.contains("member 1 predicts 2 waypoints"), "{msg}");
    }
}
