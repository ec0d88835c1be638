#!/usr/bin/env python3
"""Writes the golden pickles that tests/synth_pickle.rs compares the Rust writer against.

Each file is exactly what `pickle.dump({"position": ..., "yaw": ...}, f)` writes with numpy and
the default protocol (4), for arrays whose values both sides compute with the same correctly
rounded IEEE operations (so no libm differences):
    position[i] = [i / 7, i * i / 1000 - 3.5],  yaw[i] = (i % 13) / 13 * 3 - 1.5

    golden_small.pkl  T = 3     (short byte strings)
    golden.pkl        T = 200   (one frame, BINBYTES payloads)
    golden_large.pkl  T = 4500  (position >= 64 KiB: written outside the frames)

Run from the repository root: python3 tools/make_golden_pickle.py
"""
import pickle
import sys

import numpy as np

OUT = "tests/fixtures/synth"


def arrays(t):
    i = np.arange(t, dtype=np.float64)
    position = np.stack([i / 7, i * i / 1000 - 3.5], axis=1)
    yaw = (np.arange(t) % 13) / 13 * 3 - 1.5
    return position.astype(np.float64), yaw.astype(np.float64)


def main():
    for name, t in [("golden_small", 3), ("golden", 200), ("golden_large", 4500)]:
        position, yaw = arrays(t)
        with open(f"{OUT}/{name}.pkl", "wb") as f:
            pickle.dump({"position": position, "yaw": yaw}, f)
        print(f"{OUT}/{name}.pkl  T={t}  numpy {np.__version__}  python {sys.version.split()[0]}")


if __name__ == "__main__":
    main()
