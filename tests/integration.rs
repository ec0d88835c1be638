//! Every integration test in one binary: one link of Burn (with wgpu) instead of one per file,
//! which keeps a cold CI build within its disk. Each file is a module named after its concept.
//! Two stay apart: `hf_hub_offline` sets HF_HOME for its process, and `ros2` runs real-time
//! processes whose 0.5 s staleness rules must not share the cores with the heavy numeric tests.

mod common;

mod convert;
mod data_check;
mod data_pickle;
mod data_samples;
mod dinov3_parity;
mod dinov3_weights;
mod eval_scale_consistency;
mod init_encoder;
mod loader_batches;
mod loader_images;
mod nav_algorithm;
mod nav_vista;
mod navigate_cli;
mod preprocess_parity;
mod pretrain_encoder;
mod ros2_msgs;
mod sim_cli;
mod sim_closed_loop;
mod sim_dagger;
mod sim_metrics;
mod sim_robot;
mod sim_scenarios;
mod sim_trained;
mod synth_demo;
mod synth_layout;
mod synth_pickle;
mod synth_render;
mod train_cli;
mod train_config;
mod train_features;
mod train_resume;
mod vista_parity;
mod wgpu_parity;
