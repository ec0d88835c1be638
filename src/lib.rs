//! vista-rs: VISTA (scale-aware visual navigation via action history conditioning) on Burn.
//!
//! Data flows one way: files → samples → batches → model → loss → optimizer → checkpoint, and
//! checkpoint → model → navigation. `rng`, `preprocess`, `geometry`, `plot` (the one PNG
//! drawing module: canvas, font, axes, legends) and `sim` (the synthetic world, its renderer and
//! a simulated robot) are shared leaves.

pub mod backend;
pub mod data;
pub mod eval;
pub mod geometry;
pub mod model;
pub mod nav;
pub mod plot;
pub mod preprocess;
pub mod rng;
pub mod ros2;
pub mod sim;
pub mod train;
