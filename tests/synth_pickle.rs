//! The pickle writer against pickles written by numpy itself (`tools/make_golden_pickle.py`).

use vista::data::synth::npy_pickle::traj_data_pickle;

/// The arrays of `tools/make_golden_pickle.py`, computed with the same IEEE operations.
fn arrays(t: usize) -> (Vec<[f64; 2]>, Vec<f64>) {
    let pos = (0..t)
        .map(|i| {
            let f = i as f64;
            [f / 7.0, f * f / 1000.0 - 3.5]
        })
        .collect();
    let yaw = (0..t).map(|i| (i % 13) as f64 / 13.0 * 3.0 - 1.5).collect();
    (pos, yaw)
}

fn check(name: &str, t: usize) {
    let path = format!(
        "{}/tests/fixtures/synth/{name}.pkl",
        env!("CARGO_MANIFEST_DIR")
    );
    let want = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let (pos, yaw) = arrays(t);
    let got = traj_data_pickle(&pos, &yaw).unwrap();
    assert_eq!(got.len(), want.len(), "{name}: length");
    if let Some(i) = got.iter().zip(&want).position(|(a, b)| a != b) {
        panic!("{name}: first difference at byte {i}");
    }
}

#[test]
fn golden_small_short_binbytes() {
    check("golden_small", 3);
}

#[test]
fn golden_one_frame() {
    check("golden", 200);
}

#[test]
fn golden_large_out_of_frame_payload() {
    check("golden_large", 4500);
}
