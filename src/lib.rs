//! vista-rs: VISTA (scale-aware visual navigation via action history conditioning) on Burn.
//!
//! Data flows one way: files → samples → batches → model → loss → optimizer → checkpoint, and
//! checkpoint → model → navigation. `rng` and `preprocess` are shared leaves.

pub mod data;
pub mod model;
pub mod rng;
