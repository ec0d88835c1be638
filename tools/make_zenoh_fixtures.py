#!/usr/bin/env python3
"""Write the Zenoh / rmw_zenoh fixtures of `vista-zenoh` (tests/ros2_bridge.rs) with outside
implementations: the Python `eclipse-zenoh` binding (its `zenoh.ext` serializer and a live
session), `rosbags` (CDR and RIHS01 hashes, Jazzy typestore) and `xxhash` (XXH3-128).

    pip install eclipse-zenoh==1.10.2 rosbags==0.11.9 xxhash
    python tools/make_zenoh_fixtures.py             # keys.json, attachments.json (no bridge)
    python tools/make_zenoh_fixtures.py live [EXE]  # live.json + *.cdr, against the built bridge

Generated with eclipse-zenoh 1.10.2, rosbags 0.11.9, xxhash 4.1.0 on Python 3.11.7 (the versions are
also written into each JSON file).

The rmw_zenoh naming is written here from rmw_zenoh_cpp's sources (Jazzy, Zenoh 1.x:
`liveliness_utils.cpp`, `attachment_helpers.cpp`, `qos.cpp`, `rmw_publisher_data.cpp`),
independently of the Rust code:
- data key: `<domain>/<topic without its end slashes>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`;
- liveliness token: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`, `/` mangled to `%`;
- QoS: `rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`, a field empty where it
  equals rmw_zenoh's default (reliable, volatile, keep-last 42, infinite, automatic);
- attachment: `z_serialize((Int64 seq, Int64 source timestamp ns, bytes gid))`, which is what
  zenoh-cpp's `ext::Serializer` writes for (int64_t, int64_t, std::array<uint8_t, 16>): an
  array is a sequence, so the GID has its length (0x10) in front;
- GID: XXH3-128 of the entity's liveliness token, low 64 bits then high 64, little-endian.

`keys.json`: for a fixed Zenoh id, node `vista` in `/`, publishers /cmd_vel (Twist), /waypoint
(Float32MultiArray), /topoplan/reached_goal (Bool) and subscriptions /camera/image_raw (Image),
/odom (Odometry), entity ids 0 (node), 1.. in that order: each key, token, QoS and GID.
`attachments.json`: attachments for a few (seq, timestamp, gid) values, as z_serialize gives
them, and what `z_deserialize` reads back.

`live` mode runs a Zenoh router in this process on 127.0.0.1 (a free port), then:
1. our bridge (client, `--sub /cmd_vel`) receives a rosbags Twist that Python puts on the
   rmw_zenoh key with a z_serialize attachment: the CDR bytes it writes on its stdout and
   anything it logs about the attachment are recorded (`from_python`);
2. our bridge (client, `--id` fixed, the three publishers) is fed rosbags CDR over its stdin;
   Python subscribes on the rmw_zenoh keys and on `@ros2_lv/**` liveliness, and records each
   sample's key, payload and attachment (decoded with z_deserialize) and the tokens it sees
   (`from_bridge`). Payloads also go to `*.cdr`.
Nothing listens or connects anywhere but 127.0.0.1; multicast and gossip scouting are off.
The static files are deterministic; `live.json` holds wall-clock timestamps, so a rerun differs
there (the tests do not compare them).
"""
import importlib.metadata as md
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_deserialize, z_serialize

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "tests", "fixtures", "zenoh")
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types

ZID = "5ab1e0f0c0ffee11"  # the Zenoh id of keys.json
LIVE_ZID = "7a11ce0b0b0b0b22"  # the id the live bridge is started with
DOMAIN = 0
NODE, NAMESPACE, ENCLAVE = "vista", "/", "/"
PUBS = [
    ("/cmd_vel", "geometry_msgs/msg/Twist"),
    ("/waypoint", "std_msgs/msg/Float32MultiArray"),
    ("/topoplan/reached_goal", "std_msgs/msg/Bool"),
]
SUBS = [
    ("/camera/image_raw", "sensor_msgs/msg/Image"),
    ("/odom", "nav_msgs/msg/Odometry"),
]
# rmw enum values: reliability 1 reliable / 2 best effort, durability 2 volatile, history 1 keep last.
PUB_QOS = dict(reliability=1, durability=2, history=1, depth=10)  # rclcpp QoS(10)
SUB_QOS = dict(reliability=2, durability=2, history=1, depth=5)  # rclcpp SensorDataQoS
DEFAULT_QOS = dict(reliability=1, durability=2, history=1, depth=42)  # rmw_zenoh qos.cpp


def versions():
    return {p: md.version(p) for p in ("eclipse-zenoh", "rosbags", "xxhash")} | {
        "python": sys.version.split()[0]
    }


def dds_type(ros_type):
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def data_key(topic, ros_type):
    return f"{DOMAIN}/{topic.strip('/')}/{dds_type(ros_type)}/{TS.hash_rihs01(ros_type)}"


def qos_str(q):
    f = lambda k: "" if q[k] == DEFAULT_QOS[k] else str(q[k])  # noqa: E731
    return f"{f('reliability')}:{f('durability')}:{f('history')},{f('depth')}:,:,:,,"


def mangle(s):
    return s.replace("/", "%")


def token(zid, entity_id, kind, topic=None, ros_type=None, qos=None):
    parts = ["@ros2_lv", str(DOMAIN), zid, "0", str(entity_id), kind, mangle(ENCLAVE), mangle(NAMESPACE), mangle(NODE)]
    if topic is not None:
        parts += [mangle(topic), mangle(dds_type(ros_type)), TS.hash_rihs01(ros_type), qos_str(qos)]
    return "/".join(parts)


def gid(tok):
    h = xxhash.xxh3_128_intdigest(tok.encode())
    return struct.pack("<QQ", h & (2**64 - 1), h >> 64)


def attachment(seq, ts, g):
    return z_serialize((Int64(seq), Int64(ts), bytes(g))).to_bytes()


def graph(zid):
    entities = []
    for i, (topic, typ) in enumerate(PUBS):
        entities.append(("pub", 1 + i, topic, typ, PUB_QOS, "MP"))
    for i, (topic, typ) in enumerate(SUBS):
        entities.append(("sub", 1 + len(PUBS) + i, topic, typ, SUB_QOS, "MS"))
    out = []
    for role, eid, topic, typ, qos, kind in entities:
        tok = token(zid, eid, kind, topic, typ, qos)
        out.append(
            dict(role=role, entity_id=eid, topic=topic, type=typ, hash=TS.hash_rihs01(typ), key=data_key(topic, typ),
                 qos=qos_str(qos), token=tok, gid=gid(tok).hex())
        )
    return {"zid": zid, "domain": DOMAIN, "node": NODE, "namespace": NAMESPACE,
            "node_token": token(zid, 0, "NN"), "entities": out}


def write_json(name, obj):
    with open(os.path.join(OUT, name), "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
        f.write("\n")


def static():
    g = graph(ZID)
    write_json("keys.json", {"generator": "tools/make_zenoh_fixtures.py", "versions": versions(), **g})
    cases = []
    for seq, ts, gd in [
        (1, 1_700_000_000_123_456_789, bytes(range(16))),
        (42, 0, bytes.fromhex(g["entities"][0]["gid"])),
        (9_223_372_036_854_775_807, -1, bytes([0xFF] * 16)),
    ]:
        b = attachment(seq, ts, gd)
        back = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(b))
        assert back == (seq, ts, gd), back
        cases.append({"sequence_number": seq, "source_timestamp": ts, "source_gid": gd.hex(), "bytes": b.hex()})
    write_json("attachments.json", {"generator": "tools/make_zenoh_fixtures.py", "versions": versions(), "cases": cases})


def twist(lx, az):
    v = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](linear=v(x=lx, y=0.0, z=0.0), angular=v(x=0.0, y=0.0, z=az))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(mode, connect=(), listen=()):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


class Bridge:
    """Our bridge as a child process, spoken to over its pipes."""

    def __init__(self, exe, args):
        self.p = subprocess.Popen([exe, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.frames, self.err = [], []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=lambda: self.err.extend(l.decode() for l in self.p.stderr), daemon=True).start()
        self.zid = self.wait(lambda f: f[0] == 255, 15)[1].decode()

    def _read(self):
        while True:
            head = self.p.stdout.read(4)
            if len(head) < 4:
                return
            (n,) = struct.unpack("<I", head)
            body = self.p.stdout.read(n)
            self.frames.append((body[0], body[1:]))

    def wait(self, pred, timeout):
        end = time.time() + timeout
        while time.time() < end:
            for f in self.frames:
                if pred(f):
                    return f
            time.sleep(0.01)
        raise RuntimeError(f"bridge: no such frame in {timeout} s; stderr:\n{''.join(self.err)}")

    def send(self, index, payload):
        self.p.stdin.write(struct.pack("<IB", len(payload) + 1, index) + payload)
        self.p.stdin.flush()

    def close(self):
        self.p.stdin.close()
        assert self.p.wait(10) == 0, "".join(self.err)


def live(exe):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(config("router", listen=[ep]))
    py = zenoh.open(config("client", connect=[ep]))
    hashes = {t: TS.hash_rihs01(t) for _, t in PUBS + SUBS}
    out = {"generator": "tools/make_zenoh_fixtures.py live", "versions": versions()}

    # 1. Python publishes, our bridge receives.
    twist_key = data_key("/cmd_vel", "geometry_msgs/msg/Twist")
    b = Bridge(exe, ["--mode", "client", "--connect", ep, "--sub", "/cmd_vel", "geometry_msgs/msg/Twist",
                     hashes["geometry_msgs/msg/Twist"]])
    cdr = bytes(TS.serialize_cdr(twist(0.3, -0.25), "geometry_msgs/msg/Twist"))
    py_gid = bytes(range(0x40, 0x50))
    pub = py.declare_publisher(twist_key)
    sent = []
    for seq in range(1, 100):
        att = attachment(seq, time.time_ns(), py_gid)
        pub.put(cdr, attachment=att)
        sent.append(att)
        time.sleep(0.05)
        if any(f[0] == 0 for f in b.frames):
            break
    got = b.wait(lambda f: f[0] == 0, 5)[1]
    b.close()
    assert got == cdr
    assert not any("malformed" in l for l in b.err), b.err
    with open(os.path.join(OUT, "twist_from_python.cdr"), "wb") as f:
        f.write(cdr)
    out["from_python"] = {"key": twist_key, "twist": {"linear_x": 0.3, "angular_z": -0.25},
                          "payload_file": "twist_from_python.cdr", "received_payload": got.hex(),
                          "attachment": sent[0].hex(), "bridge_stderr": b.err}
    pub.undeclare()

    # 2. Our bridge publishes, Python subscribes (data and liveliness).
    args = ["--mode", "client", "--connect", ep, "--id", LIVE_ZID]
    for topic, typ in PUBS:
        args += ["--pub", topic, typ, hashes[typ]]
    captured = []
    subs = [py.declare_subscriber(data_key(t, ty), lambda s: captured.append(s)) for t, ty in PUBS]
    b = Bridge(exe, args)
    payloads = [
        ("twist_from_bridge.cdr", TS.serialize_cdr(twist(0.5, 0.125), "geometry_msgs/msg/Twist")),
        ("waypoint_from_bridge.cdr", TS.serialize_cdr(T["std_msgs/msg/Float32MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
            data=__import__("numpy").array([1.5, -0.25], dtype="float32")), "std_msgs/msg/Float32MultiArray")),
        ("reached_goal_from_bridge.cdr", TS.serialize_cdr(T["std_msgs/msg/Bool"](data=True), "std_msgs/msg/Bool")),
    ]
    time.sleep(1.0)  # the router tells the bridge of our subscriptions
    for i, (_, p) in enumerate(payloads):
        b.send(i, bytes(p))
    b.send(254, b"")
    b.wait(lambda f: f[0] == 254, 5)
    end = time.time() + 5
    while len(captured) < 3 and time.time() < end:
        time.sleep(0.02)
    tokens = sorted(str(r.ok.key_expr) for r in py.liveliness().get("@ros2_lv/**", timeout=3) if r.ok)
    b.close()
    assert len(captured) == 3, captured
    samples = []
    for s in sorted(captured, key=lambda s: str(s.key_expr)):
        att = s.attachment.to_bytes()
        seq, ts, g = z_deserialize(tuple[Int64, Int64, bytes], s.attachment)
        samples.append({"key": str(s.key_expr), "payload": s.payload.to_bytes().hex(), "attachment": att.hex(),
                        "sequence_number": seq, "source_timestamp": ts, "source_gid": g.hex(),
                        "reserialized_equal": attachment(seq, ts, g) == att})
    for name, p in payloads:
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(bytes(p))
    expected = graph(LIVE_ZID)
    out["from_bridge"] = {"zid": b.zid, "samples": samples, "payload_files": [n for n, _ in payloads],
                          "tokens_seen": tokens, "expected": expected,
                          "twist": {"linear_x": 0.5, "angular_z": 0.125}}
    for s in subs:
        s.undeclare()
    py.close()
    router.close()
    write_json("live.json", out)
    # What we expect of our own bridge, checked here too (the Rust tests check it again).
    exp = {e["key"]: e for e in expected["entities"] if e["role"] == "pub"}
    for s in samples:
        e = exp[s["key"]]
        assert s["source_gid"] == e["gid"] and s["reserialized_equal"], (s, e)
    want = sorted([expected["node_token"]] + [e["token"] for e in expected["entities"] if e["role"] == "pub"])
    assert tokens == want, (tokens, want)
    print("live: ok", json.dumps({"zid": b.zid, "tokens": len(tokens), "samples": len(samples)}))


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    if len(sys.argv) > 1 and sys.argv[1] == "live":
        live(sys.argv[2] if len(sys.argv) > 2 else os.path.join(ROOT, "target", "release", "vista-zenoh"))
    else:
        static()
        print("wrote", OUT)
