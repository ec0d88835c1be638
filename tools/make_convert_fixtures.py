#!/usr/bin/env python3
"""Write the raw-recording fixtures of `vista-data convert` (tests/convert.rs) with outside writers.

    pip install rosbags h5py numpy pillow
    python tools/make_convert_fixtures.py            # the committed fixtures
    python tools/make_convert_fixtures.py bench DIR  # a 60 s SCAND-like bag for throughput

ROS 1 bags come from the pure-Python `rosbags` writer (messages serialized by its ROS 1 Noetic
typestore), HDF5 files from h5py in RECON's layout. Each image is a solid colour that encodes
the index k of the message on its topic (R = 40 + 8·(k mod 24), G = 40 + 20·⌊k / 24⌋), so a test
can tell which source image became which frame even after resizing and JPEG re-encoding.

Besides the recordings, `expected.json` holds, per conversion the tests run, the trajectories
the GNM rules give (name, source image indices, positions, yaws). They are computed here from
the generated messages, independently of the Rust code:
- header stamps order and space everything; odometry is held (the latest with stamp ≤ the
  image's stamp); images before the first odometry are dropped;
- at the native rate every image is kept; below it, an image is kept once 1/rate (less a
  quarter of a native frame, for stamp jitter) has passed since the last kept one;
- a trajectory splits where kept images are more than 3/rate apart, or where the held
  odometry is older than that;
- it is cut at backward steps (forward component along the previous heading < -1e-5 m);
- pieces with fewer frames than one training sample needs at every spacing
  ((4 + 5)·s_max + end_slack + 1) are dropped, and so are pieces standing still.

Everything is deterministic: a rerun with the same library versions rewrites the same bytes
(bz2 and lz4 are deterministic; h5py files carry no timestamps with track_times=False).
"""
import io
import json
import math
import os
import shutil
import sys

import h5py
import numpy as np
from PIL import Image
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures", "convert")
TS = get_typestore(Stores.ROS1_NOETIC)
T = TS.types
NS = 1_000_000_000
T0 = 1_600_000_000 * NS  # a realistic epoch for header stamps
JITTER_MS = [0, 2, -2]
IMAGE_LATENCY = 40_000_000  # ns from an image's stamp to its record (receive) time
ODOM_LATENCY = 3_000_000


def colour(k):
    return (40 + 8 * (k % 24), 40 + 20 * (k // 24), 90)


def jpeg(k, size):
    b = io.BytesIO()
    Image.new("RGB", size, colour(k)).save(b, "JPEG", quality=90)
    return b.getvalue()


def header(seq, stamp):
    return T["std_msgs/msg/Header"](
        seq=seq, stamp=T["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS), frame_id="base"
    )


def quaternion(roll, pitch, yaw):
    """(x, y, z, w) of the z-y-x Euler angles (yaw about z, then pitch, then roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def odometry(seq, stamp, x, y, yaw):
    g = T
    roll, pitch = 0.02 * math.sin(seq), 0.03 * math.cos(seq)  # a bumpy ride: yaw must survive it
    qx, qy, qz, qw = quaternion(roll, pitch, yaw)
    pose = g["geometry_msgs/msg/Pose"](
        position=g["geometry_msgs/msg/Point"](x=x, y=y, z=0.1),
        orientation=g["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    zero3 = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return g["nav_msgs/msg/Odometry"](
        header=header(seq, stamp),
        child_frame_id="base_link",
        pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=zero3, angular=zero3), covariance=np.zeros(36)
        ),
    )


def arc(t, v=1.0, w=0.1):
    """Constant speed v along a circle of turn rate w: (x, y, yaw) at t seconds."""
    return (v / w * math.sin(w * t), v / w * (1 - math.cos(w * t)), w * t)


def write_bag(path, *, image_topic, odom_topic, image_kind, seconds, camera_hz, odom_hz, path_fn,
              image_gap=None, odom_gap=None, odom_start=0.0, compression=None, size=(24, 18)):
    """A bag with an image topic at camera_hz and an odometry topic at odom_hz.

    Returns the messages as the expectations need them: image (index, stamp) and odometry
    (stamp, x, y, yaw), in header-stamp terms.
    """
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if os.path.exists(path):
        os.remove(path)
    w = Writer(path)
    if compression:
        w.set_compression(compression)
    w.chunk_threshold = 16 * 1024  # several chunks per bag
    images, odom, records = [], [], []
    n = int(round(seconds * camera_hz))
    k = 0
    for i in range(n):
        t = i / camera_hz
        if image_gap and image_gap[0] <= t < image_gap[1]:
            continue
        stamp = T0 + int(round(t * NS)) + JITTER_MS[i % 3] * 1_000_000
        if image_kind == "compressed":
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(k, stamp), format="jpeg", data=np.frombuffer(jpeg(k, size), np.uint8))
            mtype = "sensor_msgs/msg/CompressedImage"
        else:
            r, g, b = colour(k)
            bgr = np.tile(np.array([b, g, r], np.uint8), size[0] * size[1])
            enc = "16UC1" if image_kind == "depth" else "bgr8"
            msg = T["sensor_msgs/msg/Image"](header=header(k, stamp), height=size[1], width=size[0], encoding=enc,
                                              is_bigendian=0, step=size[0] * 3, data=bgr)
            mtype = "sensor_msgs/msg/Image"
        records.append((stamp + IMAGE_LATENCY, "image", TS.serialize_ros1(msg, mtype)))
        images.append((k, stamp))
        k += 1
    for i in range(int(round(seconds * odom_hz))):
        t = odom_start + i / odom_hz
        if t >= seconds or (odom_gap and odom_gap[0] <= t < odom_gap[1]):
            continue
        stamp = T0 + int(round(t * NS)) - 1_000_000
        x, y, yaw = path_fn(t)
        records.append((stamp + ODOM_LATENCY, "odom", TS.serialize_ros1(odometry(i, stamp, x, y, yaw), "nav_msgs/msg/Odometry")))
        odom.append((stamp, x, y, yaw))
    w.open()
    itype = "sensor_msgs/msg/CompressedImage" if image_kind == "compressed" else "sensor_msgs/msg/Image"
    conns = {"image": w.add_connection(image_topic, itype, typestore=TS),
             "odom": w.add_connection(odom_topic, "nav_msgs/msg/Odometry", typestore=TS)}
    for rt, which, data in sorted(records, key=lambda r: r[0]):
        w.write(conns[which], rt, data)
    w.close()
    return images, odom


def min_frames(rate, min_rate, end_slack_s):
    s_max = max(1, int(math.floor(rate / min_rate * (1 + 1e-9))))
    end_slack = int(math.ceil(end_slack_s * rate - 1e-9)) if end_slack_s > 0 else 0
    return (5 - 1 + 5) * s_max + end_slack + 1


def gnm_plan(images, odom, rate, native, end_slack_s, filter_backwards=True):
    """The rules of the module docstring: lists of (image index, x, y, yaw) per piece."""
    images = sorted(images, key=lambda im: im[1])
    odom = sorted(odom)
    ostamps = [o[0] for o in odom]
    gap = int(3.0 / rate * NS)
    period, slack = int(NS / rate), int(0.25 * NS / native)
    is_native = rate >= native * 0.98
    pieces, cur, last = [], [], None
    for k, t in images:
        j = np.searchsorted(ostamps, t, side="right")
        if j == 0:
            continue
        if not is_native and last is not None and t - last < period - slack:
            continue
        last = t
        o = odom[j - 1]
        if t - o[0] > gap:
            if cur:
                pieces.append(cur)
                cur = []
            continue
        if cur and t - cur[-1][4] > gap:
            pieces.append(cur)
            cur = []
        cur.append((k, o[1], o[2], o[3], t))
    if cur:
        pieces.append(cur)
    if filter_backwards:
        cut = []
        for p in pieces:
            run = [p[0]]
            for a, b in zip(p, p[1:]):
                fwd = (b[1] - a[1]) * math.cos(a[3]) + (b[2] - a[2]) * math.sin(a[3])
                if fwd < -1e-5:
                    cut.append(run)
                    run = []
                run.append(b)
            cut.append(run)
        pieces = cut
    need = min_frames(rate, min(2.0, rate), end_slack_s)
    kept = []
    for p in pieces:
        steps = [math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(p, p[1:])]
        mean = sum(steps) / len(steps) if steps else 0.0
        if len(p) >= need and mean * rate / 4.0 >= 0.02:
            kept.append(p)
    return kept


def trajectories(prefix, pieces, single_name=False):
    out = []
    for i, p in enumerate(pieces):
        name = prefix if single_name and len(pieces) == 1 else f"{prefix}_{i}"
        out.append({"name": name, "images": [f[0] for f in p], "position": [[f[1], f[2]] for f in p], "yaw": [f[3] for f in p]})
    return out


def spacing(trajs):
    steps = [math.hypot(b[0] - a[0], b[1] - a[1]) for t in trajs for a, b in zip(t["position"], t["position"][1:])]
    return sum(steps) / len(steps)


def bags(expected):
    bags_dir = os.path.join(ROOT, "bags")
    shutil.rmtree(bags_dir, ignore_errors=True)
    scand = dict(image_topic="/camera/rgb/image_raw/compressed", odom_topic="/jackal_velocity_controller/odom", image_kind="compressed", size=(32, 18))
    fwd = write_bag(os.path.join(bags_dir, "scand", "forward_lz4.bag"), seconds=9.0, camera_hz=12.0, odom_hz=20.0,
                    path_fn=arc, odom_start=0.2, compression=Writer.CompressionFormat.LZ4, **scand)
    gap = write_bag(os.path.join(bags_dir, "scand", "gap_bz2.bag"), seconds=15.0, camera_hz=12.0, odom_hz=20.0,
                    path_fn=lambda t: arc(t, 0.8, -0.05), image_gap=(6.0, 7.0), odom_gap=(11.0, 11.6),
                    compression=Writer.CompressionFormat.BZ2, **scand)

    def reverse_path(t):
        x = t if t < 7.0 else (7.0 - (t - 7.0) if t < 8.5 else 5.5 + (t - 8.5))
        return (x, 0.5, 0.0)

    rev = write_bag(os.path.join(bags_dir, "sacson", "reverse_lz4.bag"), image_topic="/fisheye_image/compressed",
                    odom_topic="/odometry", image_kind="compressed", seconds=15.5, camera_hz=12.0, odom_hz=20.0,
                    path_fn=reverse_path, compression=Writer.CompressionFormat.LZ4)
    raw = write_bag(os.path.join(bags_dir, "tartan_drive", "raw_bz2.bag"), image_topic="/multisense/left/image_rect_color",
                    odom_topic="/odometry/filtered_odom", image_kind="raw", seconds=8.0, camera_hz=10.0, odom_hz=20.0,
                    path_fn=lambda t: arc(t, 2.0, 0.2), compression=Writer.CompressionFormat.BZ2)
    depth_path = os.path.join(bags_dir, "broken", "depth.bag")
    write_bag(depth_path, image_topic="/multisense/left/image_rect_color", odom_topic="/odometry/filtered_odom",
              image_kind="depth", seconds=0.5, camera_hz=10.0, odom_hz=10.0, path_fn=arc, size=(4, 3))

    # A short uncompressed bag, then cut inside a chunk and, separately, left unindexed (a
    # recording that was killed: index_pos = 0, no index section).
    short_path = os.path.join(bags_dir, "broken", "short.bag")
    short = write_bag(short_path, seconds=2.5, camera_hz=12.0, odom_hz=12.0, path_fn=arc,
                      image_topic="/usb_cam/image_raw/compressed", odom_topic="/odom", image_kind="compressed")
    with Reader(short_path) as r:
        infos = sorted(r.chunk_infos, key=lambda c: c.pos)
        image_conn = [c.id for c in r.connections if c.topic.startswith("/usb_cam")][0]
    data = open(short_path, "rb").read()
    keep_chunks = len(infos) - 2
    cut_at = infos[keep_chunks].pos + 200  # inside chunk `keep_chunks`
    open(os.path.join(bags_dir, "broken", "truncated.bag"), "wb").write(data[:cut_at])
    # Messages of the complete chunks: the writer fills chunks in record-time order.
    end_time = max(c.end_time for c in infos[:keep_chunks])
    kept_images = [im for im in short[0] if im[1] + IMAGE_LATENCY <= end_time]
    kept_odom = [o for o in short[1] if o[0] + ODOM_LATENCY <= end_time]
    assert sum(c.connection_counts.get(image_conn, 0) for c in infos[:keep_chunks]) == len(kept_images)
    unindexed = bytearray(data[: find_index_pos(data)])
    i = unindexed.index(b"index_pos=") + len(b"index_pos=")
    unindexed[i:i + 8] = bytes(8)
    open(os.path.join(bags_dir, "broken", "unindexed.bag"), "wb").write(bytes(unindexed))
    os.remove(short_path)

    def case(name, **kw):
        expected[name] = kw

    for rate in (12.0, 4.0):
        trajs = trajectories("scand_forward_lz4", gnm_plan(fwd[0], fwd[1], rate, 12.0, 0.0)) + \
            trajectories("scand_gap_bz2", gnm_plan(gap[0], gap[1], rate, 12.0, 0.0))
        case(f"scand_{int(rate)}hz", rate=rate, trajectories=trajs, spacing=spacing(trajs),
             images_before_odometry=sum(1 for im in fwd[0] if im[1] < fwd[1][0][0]))
    # --clock record: the bag's receive times (images 40 ms, odometry 3 ms after their stamps).
    rec_images = [(k, t + IMAGE_LATENCY) for k, t in fwd[0]]
    rec_odom = [(t + ODOM_LATENCY, x, y, yaw) for t, x, y, yaw in fwd[1]]
    trajs = trajectories("scand_forward_lz4", gnm_plan(rec_images, rec_odom, 12.0, 12.0, 0.0))
    case("scand_12hz_record_clock", rate=12.0, trajectories=trajs, spacing=spacing(trajs))
    for rate in (12.0, 4.0):
        trajs = trajectories("sacson_reverse_lz4", gnm_plan(rev[0], rev[1], rate, 12.0, 0.75))
        case(f"sacson_{int(rate)}hz", rate=rate, trajectories=trajs, spacing=spacing(trajs))
    trajs = trajectories("sacson_reverse_lz4", gnm_plan(rev[0], rev[1], 12.0, 12.0, 0.75, filter_backwards=False))
    case("sacson_12hz_keep_backwards", rate=12.0, trajectories=trajs, spacing=spacing(trajs))
    tartan = [(o[0], o[1], o[2], o[3] + math.pi / 2) for o in raw[1]]
    trajs = trajectories("tartan_drive_raw_bz2", gnm_plan(raw[0], tartan, 10.0, 10.0, 0.75))
    case("tartan_drive_10hz", rate=10.0, trajectories=trajs, spacing=spacing(trajs))
    # The truncated bag with --allow-truncated --min-frames 1: only the complete chunks' messages.
    case("truncated_allowed", rate=12.0, images_in_complete_chunks=len(kept_images), full_images=len(short[0]),
         frames=sum(len(p) for p in pieces_min1(kept_images, kept_odom)))
    case("unindexed_allowed", frames=sum(len(p) for p in pieces_min1(short[0], short[1])))


def pieces_min1(images, odom):
    """gnm_plan at 12 Hz with --min-frames 1 (stationary pieces still dropped)."""
    global min_frames
    saved = min_frames
    min_frames = lambda *a: 1  # noqa: E731
    try:
        return gnm_plan(images, odom, 12.0, 12.0, 0.0)
    finally:
        min_frames = saved


def find_index_pos(data):
    i = data.index(b"index_pos=") + len(b"index_pos=")
    return int.from_bytes(data[i:i + 8], "little")


def recon(expected):
    rdir = os.path.join(ROOT, "recon")
    shutil.rmtree(rdir, ignore_errors=True)
    os.makedirs(os.path.join(rdir, "recon_release"))
    os.makedirs(os.path.join(rdir, "opaque"))
    os.makedirs(os.path.join(rdir, "vlen"))
    os.makedirs(os.path.join(rdir, "decoded"))

    def write(path, xy, yaw, kind="S"):
        n = len(xy)
        imgs = [jpeg(k, (32, 24)) for k in range(n)]
        with h5py.File(path, "w", track_order=False) as f:
            if kind == "S":
                arr = np.array(imgs)  # fixed-length byte strings, NUL-padded: RECON's layout
            elif kind == "decoded":
                arr = np.array([np.full((6, 8, 3), colour(k), np.uint8) for k in range(n)])  # [T, H, W, 3]
            elif kind == "vlen":
                arr = np.empty(n, dtype=h5py.vlen_dtype(np.uint8))
                for k, b in enumerate(imgs):
                    arr[k] = np.frombuffer(b, np.uint8)
            else:
                width = max(len(b) for b in imgs)
                arr = np.array([b.ljust(width, b"\0") for b in imgs]).astype(f"V{width}")
            kw = dict(compression="gzip", compression_opts=4, track_times=False)
            chunks = (min(8, n),) + arr.shape[1:]
            f.create_dataset("images/rgb_left", data=arr, chunks=chunks, **kw)
            if kind == "S":  # the right camera, as in RECON (a reader must pick rgb_left)
                f.create_dataset("images/rgb_right", data=arr, chunks=(min(8, n),), **kw)
            pos = np.concatenate([np.asarray(xy, np.float64), np.zeros((n, 1))], axis=1)
            f.create_dataset("jackal/position", data=pos, chunks=(min(16, n), 3), **kw)
            f.create_dataset("jackal/yaw", data=np.asarray(yaw, np.float64), chunks=(min(16, n),), **kw)
            f.create_dataset("jackal/linear_velocity", data=np.full(n, 1.0), chunks=(min(16, n),), **kw)
            f.create_dataset("collision/any", data=np.zeros(n, bool), chunks=(min(16, n),), **kw)
            f.create_dataset("commands/angular_velocity", data=np.zeros(n, np.float32), chunks=(min(16, n),), **kw)
        return [(k, int(round(k * NS / 4.0))) for k in range(n)]

    a_xy = [arc(k / 4.0)[:2] for k in range(40)]
    a_yaw = [arc(k / 4.0)[2] for k in range(40)]
    a = write(os.path.join(rdir, "recon_release", "jackal_2019-08-02-16-23-30_0_r00.hdf5"), a_xy, a_yaw)
    b_x = [0.25 * k if k < 30 else (0.25 * 29 - 0.2 * (k - 29) if k < 36 else 0.25 * 29 - 1.2 + 0.25 * (k - 35)) for k in range(60)]
    b_xy, b_yaw = [(x, -1.0) for x in b_x], [0.0] * 60
    b = write(os.path.join(rdir, "recon_release", "jackal_2019-08-02-16-23-30_1_r00.hdf5"), b_xy, b_yaw)
    o_xy = [(0.0, 0.3 * k) for k in range(24)]
    write(os.path.join(rdir, "opaque", "opaque_0.hdf5"), o_xy, [math.pi / 2] * 24, kind="V")
    write(os.path.join(rdir, "vlen", "vlen_0.hdf5"), o_xy[:8], [math.pi / 2] * 8, kind="vlen")
    write(os.path.join(rdir, "decoded", "decoded_0.hdf5"), o_xy[:8], [math.pi / 2] * 8, kind="decoded")

    def odom(stamps, xy, yaw):
        return [(s[1], p[0], p[1], y) for s, p, y in zip(stamps, xy, yaw)]

    names = ("jackal_2019-08-02-16-23-30_0_r00", "jackal_2019-08-02-16-23-30_1_r00")
    for rate, fb in ((4.0, False), (2.0, False), (4.0, True)):
        trajs = []
        for name, st, xy, yaw in ((names[0], a, a_xy, a_yaw), (names[1], b, b_xy, b_yaw)):
            trajs += trajectories(name, gnm_plan(st, odom(st, xy, yaw), rate, 4.0, 0.75, filter_backwards=fb), single_name=True)
        key = f"recon_{int(rate)}hz" + ("_filter_backwards" if fb else "")
        expected[key] = dict(rate=rate, trajectories=trajs, spacing=spacing(trajs))


def round_floats(v):
    """Floats to 12 significant digits: far below the tests' tolerance, and a smaller file."""
    if isinstance(v, float):
        return float(f"{v:.12g}")
    if isinstance(v, list):
        return [round_floats(x) for x in v]
    if isinstance(v, dict):
        return {k: round_floats(x) for k, x in v.items()}
    return v


def bench(out, seconds=60.0):
    """A larger SCAND-like bag for throughput: 1280×720 textured JPEGs at 12 Hz, 20 Hz odometry."""
    rng = np.random.default_rng(0)
    base = (rng.random((90, 160, 3)) * 255).astype(np.uint8)
    big = np.asarray(Image.fromarray(base).resize((1280 + 64, 720), Image.BILINEAR))
    frames = []
    for k in range(8):  # eight distinct frames, reused: the bag stays compressible-free but fast to make
        b = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(big[:, 8 * k:8 * k + 1280])).save(b, "JPEG", quality=85)
        frames.append(b.getvalue())
    path = os.path.join(out, "scand", "bench.bag")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if os.path.exists(path):
        os.remove(path)
    w = Writer(path)
    w.open()
    ci = w.add_connection("/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=TS)
    co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TS)
    recs = []
    for i in range(int(seconds * 12)):
        stamp = T0 + int(round(i / 12.0 * NS))
        msg = T["sensor_msgs/msg/CompressedImage"](header=header(i, stamp), format="jpeg", data=np.frombuffer(frames[i % 8], np.uint8))
        recs.append((stamp + 15_000_000, ci, TS.serialize_ros1(msg, "sensor_msgs/msg/CompressedImage")))
    for i in range(int(seconds * 20)):
        stamp = T0 + int(round(i / 20.0 * NS)) - 1_000_000
        x, y, yaw = arc(i / 20.0)
        recs.append((stamp + 3_000_000, co, TS.serialize_ros1(odometry(i, stamp, x, y, yaw), "nav_msgs/msg/Odometry")))
    for rt, c, data in sorted(recs, key=lambda r: r[0]):
        w.write(c, rt, data)
    w.close()
    print(f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB, {int(seconds * 12)} images)")


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "bench":
        bench(sys.argv[2])
        return
    expected = {}
    bags(expected)
    recon(expected)
    with open(os.path.join(ROOT, "expected.json"), "w") as f:
        json.dump(round_floats(expected), f, sort_keys=True, separators=(",", ":"))
        f.write("\n")
    total = sum(os.path.getsize(os.path.join(d, x)) for d, _, fs in os.walk(ROOT) for x in fs)
    print(f"wrote {ROOT} ({total / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
