#!/usr/bin/env python3
"""Write the trajectory fixtures under tests/fixtures/ the way the GNM processing scripts do.

Each trajectory folder holds numbered images `0.jpg … (T-1).jpg` and `traj_data.pkl`, written with
`pickle.dump({"position": np.array(... [T, 2]), "yaw": np.array(... [T] or [T, 1])}, f)`.
The Rust tests read these files; they never run Python. Run twice, once per numpy major version,
because numpy 1.x and 2.x pickle arrays under different module names
(`numpy.core.multiarray` vs `numpy._core.multiarray`):

    python -m venv np2 && np2/bin/pip install "numpy>=2" pillow
    python -m venv np1 && np1/bin/pip install "numpy<2"
    np2/bin/python tools/make_traj_fixtures.py   # images, numpy-2 pickles, bad folders
    np1/bin/python tools/make_traj_fixtures.py   # numpy-1 pickles

Images are 8×8 solid JPEGs in three colours (frame i has colour i mod 3), so git stores three
small blobs however many frames there are, and a test can still tell frame 2 from frame 10.
"""
import math
import os
import pickle
import shutil
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures")
TRAJ = os.path.join(ROOT, "traj")
PICKLE = os.path.join(ROOT, "pickle")
NUMPY_MAJOR = int(np.__version__.split(".")[0])
COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]


def write_images(folder, n, skip=()):
    from PIL import Image  # only the numpy-2 run writes images

    for i in range(n):
        if i in skip:
            continue
        Image.new("RGB", (8, 8), COLOURS[i % 3]).save(os.path.join(folder, f"{i}.jpg"), quality=75)


def dump(path, obj, protocol):
    with open(path, "wb") as f:
        pickle.dump(obj, f, protocol=protocol)


def traj_folder(dataset, name, fresh=True):
    folder = os.path.join(TRAJ, dataset, name)
    if fresh:
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
    return folder


# ---- good trajectories (dataset "good", 4 Hz) -------------------------------------------------


def straight(step, n, heading):
    """A straight line at `step` metres per frame along `heading` (radians)."""
    i = np.arange(n, dtype=np.float64)
    pos = np.stack([i * step * math.cos(heading), i * step * math.sin(heading)], axis=1)
    yaw = np.full(n, heading)
    return pos, yaw


def turn90():
    """10 frames east at 0.2 m/frame (frames 0–9), then north at 0.2 m/frame (frames 10–19).

    Frame 9 is the corner (1.8, 0) with yaw 0; frames 10… have yaw π/2.
    """
    pos = [(0.2 * i, 0.0) for i in range(10)] + [(1.8, 0.2 * (i - 9)) for i in range(10, 20)]
    yaw = [0.0] * 10 + [math.pi / 2] * 10
    return np.array(pos, dtype=np.float64), np.array(yaw, dtype=np.float64)


def good_numpy2():
    # straight_slow: 0.1 m/frame east; float64; yaw [T]; protocol 2 (the GNM scripts' default
    # era used pickle's default protocol, which varies with Python version).
    pos, yaw = straight(0.1, 24, 0.0)
    folder = traj_folder("good", "straight_slow")
    write_images(folder, 24)
    dump(os.path.join(folder, "traj_data.pkl"), {"position": pos, "yaw": yaw}, 2)

    # straight_fast: 0.3 m/frame north (yaw π/2); float32; yaw [T, 1]; protocol 5.
    pos, yaw = straight(0.3, 24, math.pi / 2)
    folder = traj_folder("good", "straight_fast")
    write_images(folder, 24)
    data = {"position": pos.astype(np.float32), "yaw": yaw.astype(np.float32)[:, None]}
    dump(os.path.join(folder, "traj_data.pkl"), data, 5)

    # Image folders of the numpy-1 trajectories (their pickles come from the numpy-1 run).
    write_images(traj_folder("good", "turn90"), 20)
    write_images(traj_folder("good", "stopped"), 12)


def good_numpy1():
    # turn90: float64; yaw [T]; protocol 3; numpy 1.x module names.
    pos, yaw = turn90()
    folder = traj_folder("good", "turn90", fresh=False)
    dump(os.path.join(folder, "traj_data.pkl"), {"position": pos, "yaw": yaw}, 3)

    # stopped: the robot never moves; float32 position, float64 yaw [T, 1]; protocol 4.
    pos = np.tile(np.array([[1.0, 2.0]], dtype=np.float32), (12, 1))
    yaw = np.full((12, 1), 0.3)
    folder = traj_folder("good", "stopped", fresh=False)
    dump(os.path.join(folder, "traj_data.pkl"), {"position": pos, "yaw": yaw}, 4)


# ---- bad trajectories (dataset "bad"): one defect each, named after it -----------------------


def bad_numpy2():
    shutil.rmtree(os.path.join(TRAJ, "bad"), ignore_errors=True)
    pos, yaw = straight(0.1, 12, 0.0)
    ok = {"position": pos, "yaw": yaw}

    def make(name, data=ok, images=12, skip=(), protocol=4):
        folder = traj_folder("bad", name)
        write_images(folder, images, skip)
        if data is not None:
            dump(os.path.join(folder, "traj_data.pkl"), data, protocol)
        return folder

    make("missing_image", skip=(5,))
    make("count_mismatch", images=10)
    folder = make("gapped_names", skip=(11,))
    shutil.copy(os.path.join(folder, "0.jpg"), os.path.join(folder, "12.jpg"))
    folder = make("non_numeric_name")
    shutil.copy(os.path.join(folder, "0.jpg"), os.path.join(folder, "frame_a.jpg"))
    folder = make("unreadable_image")
    with open(os.path.join(folder, "3.jpg"), "wb") as f:
        f.write(b"this is not a jpeg\n")
    nan_pos = pos.copy()
    nan_pos[4, 1] = np.nan
    make("nan_pose", data={"position": nan_pos, "yaw": yaw})
    inf_yaw = yaw.copy()
    inf_yaw[7] = np.inf
    make("inf_yaw", data={"position": pos, "yaw": inf_yaw})
    short_pos, short_yaw = straight(0.1, 6, 0.0)
    make("too_short", data={"position": short_pos, "yaw": short_yaw}, images=6)
    folder = make("corrupt_pickle")
    path = os.path.join(folder, "traj_data.pkl")
    with open(path, "rb") as f:
        raw = f.read()
    with open(path, "wb") as f:
        f.write(raw[: len(raw) // 2])
    make("missing_pickle", data=None)
    make("missing_yaw_key", data={"position": pos})
    make("bad_position_shape", data={"position": np.zeros((12, 3)), "yaw": yaw})
    make("yaw_length_mismatch", data={"position": pos, "yaw": yaw[:11]})


# ---- pickle-decoder fixtures: unusual but legal layouts ---------------------------------------


def pickles(tag):
    os.makedirs(PICKLE, exist_ok=True)
    a = (np.arange(6, dtype=np.float64) * 0.5).reshape(3, 2)  # [[0, .5], [1, 1.5], [2, 2.5]]
    cases = {
        "fortran": {"position": np.asfortranarray(a), "yaw": np.array([0.1, 0.2, 0.3])},
        "big_endian": {"position": a.astype(">f8"), "yaw": np.array([0.1, 0.2, 0.3], dtype=">f4")},
        "int64": {"position": a.astype(np.int64), "yaw": np.array([1, 2, 3], dtype=np.int64)},
        # A non-contiguous view pickles through the copying path even at protocol 5.
        "strided": {"position": np.repeat(a, 2, axis=1)[:, ::2], "yaw": np.array([0.1, 0.2, 0.3])},
        "list_yaw": {"position": a, "yaw": [0.1, 0.2, 0.3]},
        "scalar": {"position": a, "yaw": np.array([0.1, 0.2, 0.3]), "rate": np.float64(4.0)},
    }
    for name, obj in cases.items():
        for protocol in (2, 3, 4, 5):
            dump(os.path.join(PICKLE, f"{name}_np{tag}_p{protocol}.pkl"), obj, protocol)


def main():
    if NUMPY_MAJOR >= 2:
        good_numpy2()
        bad_numpy2()
        pickles("2")
    else:
        good_numpy1()
        pickles("1")
    print(f"numpy {np.__version__} (python {sys.version.split()[0]}): fixtures written under {ROOT}")


if __name__ == "__main__":
    main()
