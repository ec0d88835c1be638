//! The deployment parameters as command-line flags, shared by every binary that drives a
//! navigator (`vista-navigate`, `vista-ros2`): a TOML file of [`NavConfig`] fields, then
//! per-field overrides, validated once.

use std::path::PathBuf;

use anyhow::{Context as _, Result};

use super::NavConfig;

#[derive(Debug, Clone, Default, clap::Args)]
pub struct NavArgs {
    /// Deployment parameters (TOML, fields of NavConfig); flags below override it.
    #[arg(long)]
    pub nav_config: Option<PathBuf>,
    /// r: search radius around the closest node.
    #[arg(long)]
    pub radius: Option<usize>,
    /// τ: normalized distance at or below which a node counts as reached.
    #[arg(long)]
    pub close_threshold: Option<f32>,
    /// w: 0-based index of the published waypoint.
    #[arg(long)]
    pub waypoint_index: Option<usize>,
    /// Goal node (−1 = last).
    #[arg(long, allow_hyphen_values = true)]
    pub goal_node: Option<i64>,
    /// v_max, m/s.
    #[arg(long)]
    pub max_linear_velocity: Option<f32>,
    /// ω_max, rad/s.
    #[arg(long)]
    pub max_angular_velocity: Option<f32>,
    /// f_ctrl, Hz (with v_max gives φ_deploy = v_max / f_ctrl).
    #[arg(long)]
    pub control_rate: Option<f32>,
}

impl NavArgs {
    /// The file's config (or the paper's defaults) with the flags applied, validated.
    pub fn resolve(&self) -> Result<NavConfig> {
        let mut cfg = match &self.nav_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str::<NavConfig>(&text).with_context(|| format!("{}", p.display()))?
            }
            None => NavConfig::default(),
        };
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { cfg.$f = v; } )* };
        }
        set!(
            radius,
            close_threshold,
            waypoint_index,
            goal_node,
            max_linear_velocity,
            max_angular_velocity,
            control_rate
        );
        cfg.validate()?;
        Ok(cfg)
    }
}
