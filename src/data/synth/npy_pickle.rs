//! Writes `traj_data.pkl` exactly as
//! `pickle.dump({"position": np.float64 [T, 2], "yaw": np.float64 [T]}, f)` does with numpy ≥ 2
//! and pickle's default protocol 4, so a GNM loader cannot tell our files from processed real
//! data. The byte stream (including protocol-4 framing of 64 KiB, out-of-frame large payloads and
//! the memo indices) mirrors CPython's pickler opcode for opcode; `tests/synth_pickle.rs` checks
//! it against pickles written by numpy itself.

use std::io::Write;
use std::path::Path;

/// CPython's `_FRAME_SIZE_TARGET`: a frame is committed at the next `save()` once it holds
/// this many bytes, and byte strings at least this long are written outside any frame.
const FRAME_SIZE_TARGET: usize = 64 * 1024;
/// Frames shorter than this are written without a FRAME header (`_FRAME_SIZE_MIN`).
const FRAME_SIZE_MIN: usize = 4;

/// A protocol-4 byte stream under construction with CPython's framing rules.
struct Framer {
    out: Vec<u8>,
    frame: Vec<u8>,
}

impl Framer {
    fn new() -> Self {
        Self {
            out: vec![0x80, 4], // PROTO 4, written before framing starts
            frame: Vec::new(),
        }
    }

    fn commit(&mut self, force: bool) {
        if self.frame.len() >= FRAME_SIZE_TARGET || force {
            if self.frame.len() >= FRAME_SIZE_MIN {
                self.out.push(0x95); // FRAME
                self.out
                    .extend_from_slice(&(self.frame.len() as u64).to_le_bytes());
            }
            self.out.append(&mut self.frame);
        }
    }

    /// The start of `Pickler.save()`: where a full frame is committed.
    fn save(&mut self) {
        self.commit(false);
    }

    fn op(&mut self, bytes: &[u8]) {
        self.frame.extend_from_slice(bytes);
    }

    fn memoize(&mut self) {
        self.op(&[0x94]);
    }

    fn int(&mut self, v: i64) {
        self.save();
        match v {
            0..=255 => self.op(&[b'K', v as u8]),
            256..=65535 => {
                self.op(b"M");
                self.op(&(v as u16).to_le_bytes());
            }
            _ => {
                self.op(b"J");
                self.op(&(v as i32).to_le_bytes());
            }
        }
    }

    /// A short str, memoized (all of ours are under 256 bytes).
    fn str(&mut self, s: &str) {
        self.save();
        self.op(&[0x8c, s.len() as u8]);
        self.op(s.as_bytes());
        self.memoize();
    }

    fn get(&mut self, memo: u8) {
        self.save();
        self.op(&[b'h', memo]);
    }

    fn bytes(&mut self, payload: &[u8]) {
        self.save();
        if payload.len() < 256 {
            self.op(&[b'C', payload.len() as u8]);
            self.op(payload);
        } else {
            let mut header = vec![b'B'];
            header.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            if payload.len() >= FRAME_SIZE_TARGET {
                self.commit(true);
                self.out.extend_from_slice(&header);
                self.out.extend_from_slice(payload);
            } else {
                self.op(&header);
                self.op(payload);
            }
        }
        self.memoize();
    }

    /// The trailing `BUILD` of an ndarray: state tuple `(1, shape, dtype, False, data)`.
    fn array_state(&mut self, shape: &[usize], dtype: DtypeRef, data: &[u8]) {
        self.save();
        self.op(b"(");
        self.int(1);
        self.save();
        for &d in shape {
            self.int(d as i64);
        }
        self.op(if shape.len() == 1 { &[0x85] } else { &[0x86] });
        self.memoize();
        match dtype {
            DtypeRef::First => {
                // np.dtype("f8") reduces to dtype("f8", False, True) with state
                // (3, "<", None, None, None, -1, -1, 0); `numpy` is memo 5.
                self.save();
                self.get(5);
                self.str("dtype");
                self.op(&[0x93]); // STACK_GLOBAL
                self.memoize();
                self.save();
                self.str("f8");
                self.save();
                self.op(&[0x89]);
                self.save();
                self.op(&[0x88]);
                self.op(&[0x87]);
                self.memoize();
                self.op(b"R");
                self.memoize();
                self.save();
                self.op(b"(");
                self.int(3);
                self.str("<");
                for _ in 0..3 {
                    self.save();
                    self.op(b"N");
                }
                self.int(-1);
                self.int(-1);
                self.int(0);
                self.op(b"t");
                self.memoize();
                self.op(b"b");
            }
            DtypeRef::Memo(i) => self.get(i),
        }
        self.save();
        self.op(&[0x89]); // is_fortran = False
        self.bytes(data);
        self.op(b"t");
        self.memoize();
        self.op(b"b");
    }

    fn finish(mut self) -> Vec<u8> {
        self.op(b".");
        self.commit(true);
        self.out
    }
}

#[derive(Clone, Copy)]
enum DtypeRef {
    First,
    Memo(u8),
}

fn le_bytes(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(f64::to_le_bytes).collect()
}

/// The pickle bytes of `{"position": float64 [T, 2], "yaw": float64 [T]}`.
///
/// Errors on an empty trajectory (numpy pickles empty arrays differently, and a trajectory
/// without frames is a bug upstream) or on more than `i32::MAX` rows.
pub fn traj_data_pickle(position: &[[f64; 2]], yaw: &[f64]) -> anyhow::Result<Vec<u8>> {
    let t = position.len();
    anyhow::ensure!(t > 0, "traj_data: a trajectory needs at least one frame");
    anyhow::ensure!(
        yaw.len() == t,
        "traj_data: {} positions but {} yaws",
        t,
        yaw.len()
    );
    anyhow::ensure!(t <= i32::MAX as usize, "traj_data: {t} frames is too many");
    let mut p = Framer::new();
    p.save();
    p.op(b"}"); // EMPTY_DICT
    p.memoize(); // 0
    p.op(b"(");

    p.str("position"); // 1
    p.save(); // the ndarray: reduce (_reconstruct, (ndarray, (0,), b"b"))
    p.save();
    p.str("numpy._core.multiarray"); // 2
    p.str("_reconstruct"); // 3
    p.op(&[0x93]);
    p.memoize(); // 4
    p.save();
    p.save();
    p.str("numpy"); // 5
    p.str("ndarray"); // 6
    p.op(&[0x93]);
    p.memoize(); // 7
    p.save();
    p.int(0);
    p.op(&[0x85]);
    p.memoize(); // 8
    p.bytes(b"b"); // 9
    p.op(&[0x87]);
    p.memoize(); // 10
    p.op(b"R");
    p.memoize(); // 11
    p.array_state(
        &[t, 2],
        DtypeRef::First, // 12 shape, 13 "dtype", 14 global, 15 "f8", 16 args, 17 dtype, 18 "<", 19 state
        &le_bytes(position.iter().flat_map(|xy| xy.iter().copied())),
    ); // 20 data, 21 state

    p.str("yaw"); // 22
    p.save();
    p.get(4);
    p.save();
    p.get(7);
    p.save();
    p.int(0);
    p.op(&[0x85]);
    p.memoize(); // 23
    p.get(9);
    p.op(&[0x87]);
    p.memoize(); // 24
    p.op(b"R");
    p.memoize(); // 25
    p.array_state(&[t], DtypeRef::Memo(17), &le_bytes(yaw.iter().copied()));

    p.op(b"u"); // SETITEMS
    Ok(p.finish())
}

/// Writes `traj_data.pkl` (see [`traj_data_pickle`]).
pub fn write_traj_data(path: &Path, position: &[[f64; 2]], yaw: &[f64]) -> anyhow::Result<()> {
    let bytes = traj_data_pickle(position, yaw)?;
    let mut f = std::fs::File::create(path)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?;
    f.write_all(&bytes)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pickle.dumps({"position": np.arange(6.).reshape(3, 2), "yaw": np.array([.5, 1., -2.])})`
    /// from numpy 2.4 / Python 3.11, pasted from `pickletools`-checked output.
    #[test]
    fn small_matches_numpy() {
        let pos = [[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]];
        let yaw = [0.5, 1.0, -2.0];
        let got = traj_data_pickle(&pos, &yaw).unwrap();
        let mut want: Vec<u8> = b"\x80\x04\x95\x06\x01\x00\x00\x00\x00\x00\x00}\x94(\x8c\x08position\x94\x8c\x16numpy._core.multiarray\x94\x8c\x0c_reconstruct\x94\x93\x94\x8c\x05numpy\x94\x8c\x07ndarray\x94\x93\x94K\x00\x85\x94C\x01b\x94\x87\x94R\x94(K\x01K\x03K\x02\x86\x94h\x05\x8c\x05dtype\x94\x93\x94\x8c\x02f8\x94\x89\x88\x87\x94R\x94(K\x03\x8c\x01<\x94NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00t\x94b\x89C0".to_vec();
        for v in [0.0f64, 1.0, 2.0, 3.0, 4.0, 5.0] {
            want.extend_from_slice(&v.to_le_bytes());
        }
        want.extend_from_slice(b"\x94t\x94b\x8c\x03yaw\x94h\x04h\x07K\x00\x85\x94h\t\x87\x94R\x94(K\x01K\x03\x85\x94h\x11\x89C\x18");
        for v in yaw {
            want.extend_from_slice(&v.to_le_bytes());
        }
        want.extend_from_slice(b"\x94t\x94bu.");
        assert_eq!(got, want);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(traj_data_pickle(&[], &[]).is_err());
        assert!(traj_data_pickle(&[[0.0, 0.0]], &[0.0, 1.0]).is_err());
    }
}
