//! vista-rs: VISTA (scale-aware visual navigation via action history conditioning) on Burn.
//!
//! Data flows one way: files → samples → batches → model → loss → optimizer → checkpoint, and
//! checkpoint → model → navigation. `rng` and `preprocess` are shared leaves.

pub mod backend;
pub mod model;
pub mod nav;
pub mod preprocess;
pub mod rng;
pub mod train;
