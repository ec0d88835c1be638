//! Finding and loading Hugging Face weights for the encoder: a local folder, or a Hub repo id
//! resolved through the Hugging Face cache first (offline) and hf-hub second.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use hf_hub::{Cache, Repo, RepoType};

use super::dinov3::{Dinov3, Dinov3Config, EncoderError};
use super::weights;

/// The public ViT-S/16 checkpoint VISTA fine-tunes (gated on the Hub: needs a token).
pub const DINOV3_VITS16: &str = "facebook/dinov3-vits16-pretrain-lvd1689m";

/// Where the encoder's `config.json` and `model.safetensors` live.
#[derive(Debug, Clone, PartialEq)]
pub enum WeightSource {
    /// A folder holding `config.json` and `model.safetensors`.
    Folder(PathBuf),
    /// A Hub repository at a revision (branch, tag or commit).
    Hub { repo_id: String, revision: String },
}

impl WeightSource {
    /// An existing path is a folder; anything else is a repo id, optionally `id@revision`.
    pub fn parse(s: &str) -> Self {
        let p = Path::new(s);
        if p.exists() {
            return Self::Folder(p.to_path_buf());
        }
        match s.split_once('@') {
            Some((id, rev)) => Self::Hub {
                repo_id: id.into(),
                revision: rev.into(),
            },
            None => Self::Hub {
                repo_id: s.into(),
                revision: "main".into(),
            },
        }
    }

    /// Local paths of `config.json` and `model.safetensors`. Hub files come from the cache
    /// (`$HF_HOME/hub`, or `~/.cache/huggingface/hub`) when present, so a machine that has
    /// them never touches the network; otherwise they are downloaded with the token from
    /// `HF_TOKEN` or the cache's token file (the DINOv3 repos are gated).
    pub fn resolve(&self) -> Result<(PathBuf, PathBuf), EncoderError> {
        match self {
            Self::Folder(dir) => {
                let cfg = dir.join("config.json");
                let st = dir.join("model.safetensors");
                for f in [&cfg, &st] {
                    if !f.is_file() {
                        return Err(EncoderError::Config {
                            path: f.clone(),
                            message: "file not found (expected a Hugging Face model folder)".into(),
                        });
                    }
                }
                Ok((cfg, st))
            }
            Self::Hub { repo_id, revision } => {
                let repo = Repo::with_revision(repo_id.clone(), RepoType::Model, revision.clone());
                let cache = Cache::from_env();
                let cached = cache.repo(repo.clone());
                if let (Some(c), Some(s)) =
                    (cached.get("config.json"), cached.get("model.safetensors"))
                {
                    return Ok((c, s));
                }
                let token = std::env::var("HF_TOKEN").ok().or_else(|| cache.token());
                let api = hf_hub::api::sync::ApiBuilder::from_cache(cache)
                    .with_token(token)
                    .build()
                    .map_err(|e| EncoderError::Hub(e.to_string()))?;
                let r = api.repo(repo);
                let get = |f: &str| {
                    r.get(f).map_err(|e| {
                        EncoderError::Hub(format!(
                            "{repo_id}@{revision}/{f}: {e} (the repo is gated: set HF_TOKEN, \
                             or pass a local folder)"
                        ))
                    })
                };
                Ok((get("config.json")?, get("model.safetensors")?))
            }
        }
    }
}

/// The encoder config a source's `config.json` describes, and the path of its weights.
pub fn read_config(source: &WeightSource) -> Result<(Dinov3Config, PathBuf), EncoderError> {
    let (cfg_path, st_path) = source.resolve()?;
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| EncoderError::Config {
        path: cfg_path.clone(),
        message: e.to_string(),
    })?;
    Ok((Dinov3Config::from_hf_json(&text, &cfg_path)?, st_path))
}

/// Loads `source`'s weights strictly into `model`, an encoder built from `source`'s config.
pub fn load_weights(model: Dinov3, st_path: &Path) -> Result<Dinov3, EncoderError> {
    let (tensors, _) = weights::read_safetensors(st_path)?;
    Ok(model.load_tensors(&tensors, true, &st_path.display().to_string())?)
}

/// Builds the encoder from its `config.json` and loads `model.safetensors` strictly.
pub fn load_dinov3(source: &WeightSource, device: &Device) -> Result<Dinov3, EncoderError> {
    let (config, st_path) = read_config(source)?;
    load_weights(config.init(device), &st_path)
}

/// Writes the encoder back in the Hugging Face layout (`config.json` + `model.safetensors`).
pub fn save_dinov3(model: &Dinov3, config: &Dinov3Config, dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut cfg = serde_json::to_value(config).expect("config serializes");
    cfg["model_type"] = "dinov3_vit".into();
    cfg["architectures"] = serde_json::json!(["DINOv3ViTModel"]);
    weights::write_atomic(
        &dir.join("config.json"),
        serde_json::to_string_pretty(&cfg)?.as_bytes(),
    )?;
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("format".to_string(), "pt".to_string());
    weights::write_safetensors(
        &dir.join("model.safetensors"),
        &model.to_tensors(),
        &meta,
        weights::Precision::F32,
    )
}
