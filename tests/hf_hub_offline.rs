//! The Hub path resolves from a pre-populated Hugging Face cache without touching the network.
//! (Its own test binary: it sets HF_HOME for the process.)

mod common;

use common::*;
use vista::model::pretrained::{load_dinov3, WeightSource, DINOV3_VITS16};

#[test]
fn hub_repo_id_loads_from_offline_cache() {
    let home = tempfile::tempdir().unwrap();
    let commit = "0123456789abcdef0123456789abcdef01234567";
    let repo = home
        .path()
        .join("hub/models--facebook--dinov3-vits16-pretrain-lvd1689m");
    let snap = repo.join("snapshots").join(commit);
    std::fs::create_dir_all(&snap).unwrap();
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs/main"), commit).unwrap();
    for f in ["config.json", "model.safetensors"] {
        std::fs::copy(fixture(&format!("dinov3/tiny/{f}")), snap.join(f)).unwrap();
    }
    // No network: an unreachable endpoint makes any download attempt fail loudly.
    std::env::set_var("HF_HOME", home.path());
    std::env::set_var("HF_ENDPOINT", "http://127.0.0.1:9");
    let src = WeightSource::parse(DINOV3_VITS16);
    assert_eq!(
        src,
        WeightSource::Hub {
            repo_id: DINOV3_VITS16.into(),
            revision: "main".into()
        }
    );
    let device = burn::tensor::Device::flex();
    let model = load_dinov3(&src, &device).expect("loads from the cache");
    assert_eq!(model.layer.len(), 2);

    // A revision that is not cached goes to the (unreachable) Hub and says how to fix it.
    let err = load_dinov3(
        &WeightSource::parse(&format!("{DINOV3_VITS16}@v2")),
        &device,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("HF_TOKEN") && err.contains("@v2"), "{err}");
}
