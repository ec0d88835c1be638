//! The demo preset's budget: under a minute on 2 cores. Ignored by default (it takes ~30 s);
//! run with `cargo test --release --test synth_demo -- --ignored`.

use vista::data::synth::{run, Preset, SynthArgs};

#[test]
#[ignore = "generates the full demo (~4,000 frames, ~30 s on 2 cores)"]
fn demo_preset_under_a_minute() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(&SynthArgs::new(dir.path(), Preset::Demo)).unwrap();
    print!("{report}");
    assert!(report.frames >= 3000 && report.datasets.len() >= 3);
    assert!(report.seconds < 60.0, "demo took {:.1} s", report.seconds);
}
