//! A model with one half of its answer replaced by the ground truth, to tell which half fails
//! in closed loop: Algorithm 1 localizes with the distances and steers with the waypoints, and
//! a trial that fails does not say which of the two was wrong.

use std::str::FromStr;

use anyhow::{bail, Result};

use super::oracle::RoutePredictor;
use super::{SimPredictor, Truth};
use crate::nav::{Context, Prediction, Predictor};

/// Which half of the model's answer the ground truth replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ablation {
    /// The oracle's distances (localization and goal detection), the model's waypoints.
    OracleDistance,
    /// The model's distances, the oracle's waypoints (steering).
    OracleWaypoints,
}

impl Ablation {
    pub fn name(self) -> &'static str {
        match self {
            Ablation::OracleDistance => "oracle_distance",
            Ablation::OracleWaypoints => "oracle_waypoints",
        }
    }
}

impl FromStr for Ablation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.replace('-', "_").as_str() {
            "oracle_distance" => Ok(Ablation::OracleDistance),
            "oracle_waypoints" => Ok(Ablation::OracleWaypoints),
            _ => Err(format!(
                "unknown ablation {s:?}: expected oracle-distance or oracle-waypoints"
            )),
        }
    }
}

/// `model` answering with the half `part` names taken from `oracle`.
pub struct Ablated<P> {
    model: P,
    oracle: RoutePredictor,
    part: Ablation,
}

impl<P: Predictor> Ablated<P> {
    /// The oracle must cover the model's map and predict as many waypoints as the model.
    pub fn new(model: P, oracle: RoutePredictor, part: Ablation) -> Result<Self> {
        if oracle.num_nodes() != model.num_nodes() {
            bail!(
                "ablation: the oracle's map has {} nodes, the model's {}",
                oracle.num_nodes(),
                model.num_nodes()
            );
        }
        Ok(Self {
            model,
            oracle,
            part,
        })
    }
}

impl<P: Predictor> Predictor for Ablated<P> {
    fn context_len(&self) -> usize {
        self.model.context_len()
    }

    fn num_nodes(&self) -> usize {
        self.model.num_nodes()
    }

    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let model = self.model.predict(context, candidates)?;
        let truth = self.oracle.predict(context, candidates)?;
        model
            .into_iter()
            .zip(truth)
            .map(|(m, t)| {
                if m.waypoints.len() != t.waypoints.len() {
                    bail!(
                        "ablation: the model predicts {} waypoints, the oracle {}",
                        m.waypoints.len(),
                        t.waypoints.len()
                    );
                }
                Ok(match self.part {
                    Ablation::OracleDistance => Prediction {
                        distance: t.distance,
                        waypoints: m.waypoints,
                    },
                    Ablation::OracleWaypoints => Prediction {
                        distance: m.distance,
                        waypoints: t.waypoints,
                    },
                })
            })
            .collect()
    }
}

impl<P: SimPredictor> SimPredictor for Ablated<P> {
    fn start_trial(&mut self) {
        self.model.start_trial();
        self.oracle.start_trial();
    }

    fn observe(&mut self, truth: &Truth<'_>) {
        self.model.observe(truth);
        self.oracle.observe(truth);
    }
}
