//! The numpy-pickle reader against pickles written by real numpy 1.x and 2.x at protocols 2–5
//! (tools/make_traj_fixtures.py).

use std::path::{Path, PathBuf};

use vista::data::pickle::{loads, Value};
use vista::data::trajectory::{read_traj_data, ProblemKind};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn load(name: &str) -> Value {
    let bytes = std::fs::read(fixture(name)).unwrap();
    loads(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn array(v: &Value, key: &str) -> (Vec<usize>, Vec<f64>) {
    match v.get(key) {
        Some(Value::Array(a)) => (a.shape.clone(), a.data.clone()),
        other => panic!("{key}: {other:?}"),
    }
}

// a = np.arange(6) * 0.5 reshaped [3, 2], in C order.
const A: [f64; 6] = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5];
const YAW: [f64; 3] = [0.1, 0.2, 0.3];

#[test]
fn every_protocol_and_numpy_version() {
    for np in [1, 2] {
        for p in 2..=5 {
            let tag = format!("np{np}_p{p}");
            // Fortran-ordered position: still read in C order.
            let v = load(&format!("pickle/fortran_{tag}.pkl"));
            assert_eq!(array(&v, "position"), (vec![3, 2], A.to_vec()), "{tag}");
            assert_eq!(array(&v, "yaw"), (vec![3], YAW.to_vec()), "{tag}");
            // A strided view: np.repeat(a, 2, axis=1)[:, ::2] is a again.
            let v = load(&format!("pickle/strided_{tag}.pkl"));
            assert_eq!(array(&v, "position"), (vec![3, 2], A.to_vec()), "{tag}");
            // Big-endian float64 positions and float32 yaw.
            let v = load(&format!("pickle/big_endian_{tag}.pkl"));
            assert_eq!(array(&v, "position").1, A.to_vec(), "{tag}");
            let want: Vec<f64> = YAW.iter().map(|&y| y as f32 as f64).collect();
            assert_eq!(array(&v, "yaw").1, want, "{tag}");
            // int64 arrays: a.astype(int64) truncates 0.5 → 0 etc.
            let v = load(&format!("pickle/int64_{tag}.pkl"));
            assert_eq!(
                array(&v, "position").1,
                vec![0.0, 0.0, 1.0, 1.0, 2.0, 2.0],
                "{tag}"
            );
            assert_eq!(array(&v, "yaw").1, vec![1.0, 2.0, 3.0], "{tag}");
            // yaw as a plain Python list of floats.
            let v = load(&format!("pickle/list_yaw_{tag}.pkl"));
            assert_eq!(
                v.get("yaw"),
                Some(&Value::List(YAW.iter().map(|&y| Value::Float(y)).collect())),
                "{tag}"
            );
            // A numpy float64 scalar next to the arrays.
            let v = load(&format!("pickle/scalar_{tag}.pkl"));
            assert_eq!(v.get("rate"), Some(&Value::Float(4.0)), "{tag}");
            assert_eq!(v.keys(), vec!["position", "yaw", "rate"], "{tag}");
        }
    }
}

#[test]
fn trajectory_pickles_through_read_traj_data() {
    let (p, y) = read_traj_data(&fixture("pickle/list_yaw_np2_p4.pkl")).unwrap();
    assert_eq!(p, vec![[0.0, 0.5], [1.0, 1.5], [2.0, 2.5]]);
    assert_eq!(y, YAW.to_vec());
    // The turn90 fixture: numpy 1.x, protocol 3, float64; frame 12 = (1.8, 0.6).
    let (p, y) = read_traj_data(&fixture("traj/good/turn90/traj_data.pkl")).unwrap();
    assert_eq!(p.len(), 20);
    assert_eq!(p[12], [1.8, 0.2 * 3.0]);
    assert_eq!(y[9..11], [0.0, std::f64::consts::FRAC_PI_2]);
}

#[test]
fn every_truncation_is_an_error_never_a_panic() {
    let bytes = std::fs::read(fixture("traj/good/straight_slow/traj_data.pkl")).unwrap();
    for n in 0..bytes.len() {
        assert!(loads(&bytes[..n]).is_err(), "prefix of {n} bytes decoded");
    }
    // Flipped bytes may decode to something else, but must never panic.
    for i in 0..bytes.len() {
        let mut b = bytes.clone();
        b[i] ^= 0x5a;
        let _ = loads(&b);
    }
}

#[test]
fn errors_name_the_file() {
    let path = fixture("traj/bad/corrupt_pickle/traj_data.pkl");
    let e = read_traj_data(&path).unwrap_err();
    assert_eq!(e.kind, ProblemKind::CorruptPickle);
    assert!(
        e.to_string().contains("corrupt_pickle/traj_data.pkl"),
        "{e}"
    );
    assert!(e.detail.contains("truncated"), "{e}");
    let e = read_traj_data(&fixture("traj/bad/missing_pickle/traj_data.pkl")).unwrap_err();
    assert_eq!(e.kind, ProblemKind::MissingPickle);
}
