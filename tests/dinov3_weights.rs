//! Loading and saving encoder weights: strict listing errors, the `model.` prefix, round trip,
//! and the hf-hub path against a pre-populated offline cache.

use crate::common::*;
use std::collections::BTreeMap;
use vista::model::dinov3::Dinov3Config;
use vista::model::pretrained::{load_dinov3, save_dinov3, WeightSource};
use vista::model::weights::{write_safetensors, HostTensor, Precision, WeightsError};

fn tiny() -> (Dinov3Config, BTreeMap<String, HostTensor>) {
    let cfg = tiny_encoder_config();
    (cfg, load_fixture("dinov3/tiny/model.safetensors"))
}

#[test]
fn incomplete_weights_list_every_problem_by_name_and_shape() {
    let _rng = crate::common::burn_rng();
    let (cfg, mut t) = tiny();
    t.remove("layer.1.mlp.up_proj.bias");
    t.remove("norm.weight");
    t.insert(
        "layer.0.attention.k_proj.bias".into(),
        HostTensor::new(vec![64], vec![0.0; 64]),
    );
    t.insert(
        "embeddings.register_tokens".into(),
        HostTensor::new(vec![1, 3, 64], vec![0.0; 192]),
    );
    let err = cfg
        .init(&burn::tensor::Device::flex())
        .load_tensors(&t, true, "broken.safetensors")
        .unwrap_err();
    let msg = err.to_string();
    match &err {
        WeightsError::Mismatch(m) => {
            assert_eq!(m.missing.len(), 2, "{msg}");
            assert_eq!(m.unexpected.len(), 1, "{msg}");
            assert_eq!(m.mis_shaped.len(), 1, "{msg}");
        }
        other => panic!("wrong error {other}"),
    }
    for needle in [
        "broken.safetensors",
        "missing     layer.1.mlp.up_proj.bias [256]",
        "missing     norm.weight [64]",
        "unexpected  layer.0.attention.k_proj.bias [64]",
        "mis-shaped  embeddings.register_tokens: model [1, 4, 64], file [1, 3, 64]",
    ] {
        assert!(msg.contains(needle), "{needle:?} not in:\n{msg}");
    }
}

#[test]
fn corrupted_file_is_an_error_naming_it() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("dinov3/tiny/model.safetensors")).unwrap();
    std::fs::copy(
        fixture("dinov3/tiny/config.json"),
        dir.path().join("config.json"),
    )
    .unwrap();
    let st = dir.path().join("model.safetensors");
    for broken in [
        &bytes[..bytes.len() / 2],
        &bytes[..5],
        b"not a safetensors file at all",
    ] {
        std::fs::write(&st, broken).unwrap();
        let err = load_dinov3(
            &WeightSource::Folder(dir.path().into()),
            &burn::tensor::Device::flex(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("model.safetensors"), "{err}");
    }
    std::fs::remove_file(&st).unwrap();
    let err = load_dinov3(
        &WeightSource::Folder(dir.path().into()),
        &burn::tensor::Device::flex(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("not found"),
        "{err}"
    );
}

#[test]
fn model_prefixed_keys_load_and_save_round_trips() {
    let _rng = crate::common::burn_rng();
    let (cfg, t) = tiny();
    let prefixed: BTreeMap<String, HostTensor> = t
        .iter()
        .map(|(k, v)| (format!("model.{k}"), v.clone()))
        .collect();
    let device = burn::tensor::Device::flex();
    let model = cfg
        .init(&device)
        .load_tensors(&prefixed, true, "prefixed")
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    save_dinov3(&model, &cfg, dir.path()).unwrap();
    let again = load_dinov3(&WeightSource::Folder(dir.path().into()), &device).unwrap();
    assert_eq!(
        again.to_tensors(),
        t,
        "save → load reproduces the Hugging Face tensors"
    );
    // The written file has exactly the Hugging Face names.
    let (written, _) =
        vista::model::weights::read_safetensors(&dir.path().join("model.safetensors")).unwrap();
    assert_eq!(
        written.keys().collect::<Vec<_>>(),
        t.keys().collect::<Vec<_>>()
    );
}

#[test]
fn f16_files_load() {
    let _rng = crate::common::burn_rng();
    let (cfg, t) = tiny();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("half.safetensors");
    write_safetensors(&p, &t, &BTreeMap::new(), Precision::F16).unwrap();
    let (half, _) = vista::model::weights::read_safetensors(&p).unwrap();
    let d = max_abs_diff(
        &half["layer.0.mlp.up_proj.weight"].data,
        &t["layer.0.mlp.up_proj.weight"].data,
    );
    assert!(d < 1e-3, "{d}");
    cfg.init(&burn::tensor::Device::flex())
        .load_tensors(&half, true, "half")
        .unwrap();
}
