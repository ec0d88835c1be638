"""A manual interoperability run of the ROS 2 node against an outside implementation, on
127.0.0.1 only: Python eclipse-zenoh is the router and a fake robot (camera + odometry published
on rmw_zenoh keys with z_serialize attachments, CDR from rosbags; a unicycle that integrates the
/cmd_vel it receives), and our `vista-ros2 navigate --scripted` sits in between. Prints what
crossed as JSON. Not a fixture generator: the README and the closing note of issue 15 record its
output. Needs the same packages as make_zenoh_fixtures.py, the built binaries, and a map:

    target/release/vista-sim map --scenario sharp_turn --seed 7 --out /tmp/m1
    python tools/zenoh_node_interop.py /tmp/m1/topomap
"""
import json, math, os, signal, subprocess, sys, time, io
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_zenoh_fixtures as F
import zenoh
from zenoh.ext import Int64, z_deserialize
import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."); MAP = sys.argv[1]
meta = json.load(open(f"{MAP}/topomap.json"))
poses = meta["poses"][:11]
port = F.free_port(); ep = f"tcp/127.0.0.1:{port}"
router = zenoh.open(F.config("router", listen=[ep]))
py = zenoh.open(F.config("client", connect=[ep]))
odom_key = F.data_key("/odom", "nav_msgs/msg/Odometry")
cam_key = F.data_key("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
cmd_key = F.data_key("/cmd_vel", "geometry_msgs/msg/Twist")
got = []
def on_cmd(s):
    tw = F.TS.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist")
    seq, ts, g = z_deserialize(tuple[Int64, Int64, bytes], s.attachment)
    got.append((time.time(), str(s.key_expr), tw.linear.x, tw.angular.z, int(seq), len(s.attachment.to_bytes())))
sub = py.declare_subscriber(cmd_key, on_cmd)
odom_pub = py.declare_publisher(odom_key); cam_pub = py.declare_publisher(cam_key)
T = F.T
jpeg = open(f"{MAP}/0.jpg", "rb").read()
node = subprocess.Popen([f"{ROOT}/target/release/vista-ros2", "navigate", "--topomap", MAP, "--scripted",
    "--goal-node", "10", "--connect", ep, "--camera-topic", "/camera/image_raw/compressed",
    "--camera-kind", "compressed"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
t0 = time.time(); seq = 0
# A fake robot that integrates the commands it receives (unicycle), starting at node 0's pose.
x, y, yaw = poses[0]; last = t0
while time.time() - t0 < 12:
    now = time.time(); dt = now - last; last = now
    v, w = (got[-1][2], got[-1][3]) if got else (0.0, 0.0)
    x += v*math.cos(yaw)*dt; y += v*math.sin(yaw)*dt; yaw += w*dt
    seq += 1
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(now), nanosec=0), frame_id="odom")
    P = T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0); Q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw/2), w=math.cos(yaw/2))
    pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](position=P, orientation=Q), covariance=np.zeros(36))
    V = T["geometry_msgs/msg/Vector3"]
    tw = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=V(x=v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=w)), covariance=np.zeros(36))
    od = T["nav_msgs/msg/Odometry"](header=hdr, child_frame_id="base_link", pose=pose, twist=tw)
    odom_pub.put(F.TS.serialize_cdr(od, "nav_msgs/msg/Odometry").tobytes(), attachment=F.attachment(seq, time.time_ns(), b"\x01"*16))
    if seq % 4 == 0:
        ci = T["sensor_msgs/msg/CompressedImage"](header=hdr, format="jpeg", data=np.frombuffer(jpeg, dtype=np.uint8))
        cam_pub.put(F.TS.serialize_cdr(ci, "sensor_msgs/msg/CompressedImage").tobytes(), attachment=F.attachment(seq, time.time_ns(), b"\x02"*16))
    if node.poll() is not None: break
    time.sleep(0.05)
if node.poll() is None:
    node.send_signal(signal.SIGINT)
out, err = node.communicate(timeout=10)
time.sleep(0.5)
moving = [g for g in got if g[2] > 0]
print(json.dumps({"endpoint": ep, "zenoh": F.versions(), "cmd_key": cmd_key, "cmd_received": len(got),
  "moving_cmds": len(moving), "max_v": max([g[2] for g in got] or [0]), "first": got[0][2:4] if got else None,
  "last": got[-1][2:4] if got else None, "attachment_len": got[0][5] if got else None,
  "seqs_increasing": all(a[4] < b[4] for a, b in zip(got, got[1:])),
  "fake_robot_final": [x, y, yaw], "node_summary": out.strip().splitlines()[-1] if out.strip() else None,
  "node_rc": node.returncode, "node_stderr_tail": err.strip().splitlines()[-3:]}, indent=1))
