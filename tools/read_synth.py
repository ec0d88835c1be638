#!/usr/bin/env python3
"""Loads a folder written by `vista-data synth` the way the GNM/ViNT Python code does
(numpy + pickle + PIL) and checks it: every dataset in data_config.toml, every trajectory in its
splits, numbered JPEGs 0..T-1 matching the pickle's T, float64 shapes [T, 2] and [T], disjoint
train/test splits, and the measured step size against metric_waypoint_spacing.

Usage: python3 tools/read_synth.py <root>      (CI never runs this; it is a cross-check)
"""
import os
import pickle
import sys
import tomllib

import numpy as np
from PIL import Image


def main(root):
    with open(os.path.join(root, "data_config.toml"), "rb") as f:
        config = tomllib.load(f)
    failures = 0
    total = 0
    for name, ds in config["datasets"].items():
        splits = {}
        for part in ("train", "test"):
            with open(os.path.join(root, ds["split_folder"], part, "traj_names.txt")) as f:
                splits[part] = [l.strip() for l in f if l.strip()]
        overlap = set(splits["train"]) & set(splits["test"])
        if overlap:
            print(f"FAIL {name}: train/test overlap {sorted(overlap)}")
            failures += 1
        folder = os.path.join(root, ds["data_folder"])
        on_disk = sorted(d for d in os.listdir(folder) if os.path.isdir(os.path.join(folder, d)))
        if sorted(splits["train"] + splits["test"]) != on_disk:
            print(f"FAIL {name}: splits do not list exactly the trajectory folders")
            failures += 1
        steps, frames, sizes = [], 0, set()
        for traj in on_disk:
            tdir = os.path.join(folder, traj)
            with open(os.path.join(tdir, "traj_data.pkl"), "rb") as f:
                data = pickle.load(f)
            pos, yaw = data["position"], data["yaw"]
            t = len(pos)
            ok = (
                isinstance(pos, np.ndarray) and pos.dtype == np.float64 and pos.shape == (t, 2)
                and isinstance(yaw, np.ndarray) and yaw.dtype == np.float64 and yaw.shape == (t,)
                and set(data) == {"position", "yaw"}
                and np.isfinite(pos).all() and np.isfinite(yaw).all()
            )
            jpgs = sorted(int(n[:-4]) for n in os.listdir(tdir) if n.endswith(".jpg"))
            if not ok or jpgs != list(range(t)):
                print(f"FAIL {name}/{traj}: shapes {pos.shape} {yaw.shape}, {len(jpgs)} jpgs")
                failures += 1
            for i in (0, t - 1):
                with Image.open(os.path.join(tdir, f"{i}.jpg")) as im:
                    im.load()
                    sizes.add((im.size, im.mode))
            steps.append(np.linalg.norm(np.diff(pos, axis=0), axis=1))
            frames += t
        step = np.concatenate(steps)
        spacing = ds["metric_waypoint_spacing"]
        if abs(step.mean() - spacing) > 1e-3:
            print(f"FAIL {name}: mean step {step.mean():.4f} vs spacing {spacing}")
            failures += 1
        total += frames
        print(
            f"{name}: {len(on_disk)} trajectories ({len(splits['train'])} train / "
            f"{len(splits['test'])} test), {frames} frames, images {sorted(sizes)}, "
            f"{ds['processed_rate_hz']} Hz, step mean {step.mean():.3f} m "
            f"(median {np.median(step):.3f}, p90 {np.percentile(step, 90):.3f}, "
            f"stopped {np.mean(step < 1e-6) * 100:.0f}%), spacing {spacing}"
        )
    print(f"{total} frames; {'OK' if failures == 0 else f'{failures} FAILURES'}")
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1]))
