//! vista-rs: VISTA (scale-aware visual navigation via action history conditioning) on Burn.
//!
//! Data flows one way: files → samples → batches → model → loss → optimizer → checkpoint, and
//! checkpoint → model → navigation. `rng`, `preprocess`, `geometry` and `sim` (the synthetic
//! world, its renderer and a simulated robot) are shared leaves.

pub mod backend;
pub mod data;
pub mod eval;
pub mod geometry;
pub mod model;
pub mod nav;
pub mod preprocess;
pub mod rng;
pub mod sim;
pub mod train;
