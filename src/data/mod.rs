//! GNM trajectories → VISTA training samples.
//!
//! - [`pickle`]: the numpy-pickle reader for `traj_data.pkl`;
//! - [`trajectory`]: one trajectory folder (poses + numbered images) and its defects;
//! - [`config`]: the data config (`[datasets.<name>]`) and the sample rules ([`SampleConfig`]);
//! - [`sample`]: labels, step size φ, and the seeded sample index the loader iterates;
//! - [`split`], [`check`], [`stats`], [`strip`]: the `vista-data` subcommands' library side;
//! - [`convert`]: raw recordings (ROS 1 bags, RECON HDF5) → this format at any rate;
//! - [`synth`]: datasets of the simulated world ([`crate::sim`]) in this same on-disk format.
//!
//! Plain data only: nothing here knows about tensors, the model or the trainer.

pub mod augment;
pub mod check;
pub mod config;
pub mod convert;
pub mod frames;
pub mod loader;
pub mod pickle;
pub mod sample;
pub mod split;
pub mod stats;
pub mod strip;
pub mod synth;
pub mod trajectory;

pub use config::{DataConfig, DatasetConfig, SampleConfig, StepSizeMode};
pub use sample::{Sample, SampleIndex, SampleKey};
pub use split::Split;
pub use trajectory::{Problem, ProblemKind, Trajectory};

/// The data config a root carries when none is given on the command line.
pub const DEFAULT_CONFIG_NAME: &str = "data_config.toml";
