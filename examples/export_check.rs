//! Writes what `tools/vista_reference.py check-export` needs to verify an exported checkpoint
//! against the PyTorch reference: seeded inputs, the Rust outputs and losses on them, and the
//! reference's config.json.
//!
//! ```sh
//! cargo run --release --example export_check -- exported.safetensors out_dir/
//! python tools/vista_reference.py check-export exported.safetensors out_dir/io.safetensors out_dir/config.json
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use burn::tensor::Device;
use vista::model::vista::Vista;
use vista::model::weights::{write_safetensors, HostTensor, Metadata, Precision};
use vista::rng::SplitMix64;
use vista::train::loss::{vista_loss, Labels, LossConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() == 3,
        "usage: export_check <model.safetensors> <out_dir>"
    );
    let (model_path, out) = (PathBuf::from(&args[1]), PathBuf::from(&args[2]));
    std::fs::create_dir_all(&out)?;
    let device = Device::flex();
    let (model, cfg) = Vista::from_safetensors(&model_path, &device)?;
    let (b, k, l) = (2, cfg.context, cfg.horizon);
    let [h, w] = cfg.image_size;
    let mut g = SplitMix64::new(42);
    let mut t = |shape: Vec<usize>| {
        let n = shape.iter().product();
        HostTensor::new(shape, (0..n).map(|_| g.normal() as f32).collect())
    };
    let mut io = BTreeMap::new();
    io.insert("obs_images".to_string(), t(vec![b, k, 3, h, w]));
    io.insert("goal_image".into(), t(vec![b, 3, h, w]));
    io.insert("history".into(), t(vec![b, k - 1, 4]));
    io.insert("action_label".into(), t(vec![b, l, 4]));
    io.insert(
        "dist_label".into(),
        HostTensor::new(vec![b], vec![3.0, 7.5]),
    );
    io.insert(
        "action_mask".into(),
        HostTensor::new(vec![b], vec![1.0, 0.0]),
    );
    let out_m = model.forward(
        io["obs_images"].to_tensor(&device),
        io["goal_image"].to_tensor(&device),
        Some(io["history"].to_tensor(&device)),
        1.0,
    );
    let labels = Labels {
        action: io["action_label"].to_tensor(&device),
        distance: io["dist_label"].to_tensor(&device),
        mask: io["action_mask"].to_tensor(&device),
        goal_position: None,
        goal_shown: None,
    };
    let loss = vista_loss(&out_m, &labels, &LossConfig::default());
    io.insert("action_pred".into(), HostTensor::from_tensor(&out_m.action));
    io.insert("dist_pred".into(), HostTensor::from_tensor(&out_m.distance));
    io.insert("loss_total".into(), HostTensor::from_tensor(&loss.total));
    write_safetensors(
        &out.join("io.safetensors"),
        &io,
        &Metadata::new(),
        Precision::F32,
    )?;
    let mut enc = serde_json::to_value(&cfg.encoder)?;
    enc["model_type"] = "dinov3_vit".into();
    let ref_cfg = serde_json::json!({
        "action_hidden": cfg.action_hidden, "context_size": cfg.context, "d_model": cfg.d_model,
        "encoder": enc, "ff_mult": cfg.ff_mult, "head_hidden": cfg.head_hidden,
        "image_size": cfg.image_size, "layer_norm_eps": 1e-5, "len_traj_pred": cfg.horizon,
        "loss_lambda": 0.5, "loss_mu": 0.01, "num_heads": cfg.num_heads, "num_layers": cfg.num_layers,
        "rope_theta": cfg.decoder_rope_base, "use_action_history": cfg.use_action_history,
    });
    std::fs::write(
        out.join("config.json"),
        serde_json::to_string_pretty(&ref_cfg)?,
    )?;
    println!("wrote {}/io.safetensors and config.json", out.display());
    Ok(())
}
