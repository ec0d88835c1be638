//! TEMPORARY (replaced by the loader branch before merge): only the config type the trainer's
//! config embeds.
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoaderConfig {
    pub image_size: [usize; 2],
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            image_size: [192, 192],
        }
    }
}
