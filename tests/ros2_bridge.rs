//! `vista-zenoh` and its client `vista::ros2::bridge`: loopback publish/subscribe through a
//! router (three sessions, 127.0.0.1 only), the bridge's refusals and death, SIGINT, its
//! sockets, and interop with an outside implementation through committed fixtures
//! (`tools/make_zenoh_fixtures.py`: Python `eclipse-zenoh` 1.10.2, `rosbags`, `xxhash`): the
//! rmw_zenoh key expressions, liveliness tokens and GIDs, the attachment layout of zenoh's
//! serializer, and what a Python subscriber captured of our bridge's publications.
//!
//! The bridge must be built first (these tests fail, saying how, when it is not):
//! `cargo build --release --manifest-path src/ros2/zenoh-bridge/Cargo.toml --target-dir target`.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use vista::ros2::bridge::{self, Bridge, BridgeConfig, Mode, Received, Topic};
use vista::ros2::{
    Bool, Float32MultiArray, Header, Image, Message, Odometry, Time, Twist, Vector3,
};

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/zenoh");
const T: Duration = Duration::from_secs(5);

fn exe() -> PathBuf {
    bridge::default_exe().unwrap_or_else(|e| panic!("{e:#}"))
}

fn fixture(name: &str) -> Value {
    let p = format!("{FIXTURES}/{name}");
    let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"));
    serde_json::from_str(&s).unwrap()
}

fn config(mode: Mode, ep: &str, node: &str, pubs: Vec<Topic>, subs: Vec<Topic>) -> BridgeConfig {
    let (connect, listen) = match mode {
        Mode::Router => (vec![], vec![ep.to_owned()]),
        _ => (vec![ep.to_owned()], vec![]),
    };
    BridgeConfig {
        exe: exe(),
        mode,
        connect,
        listen,
        domain: 0,
        node: node.to_owned(),
        publishers: pubs,
        subscribers: subs,
    }
}

/// A router on a free 127.0.0.1 port, and its endpoint.
fn router() -> (Bridge, String) {
    bridge::spawn_on_free_port(3, |ep| config(Mode::Router, ep, "router", vec![], vec![]))
        .expect("router")
}

fn client(ep: &str, node: &str, pubs: Vec<Topic>, subs: Vec<Topic>) -> Bridge {
    Bridge::spawn(config(Mode::Client, ep, node, pubs, subs)).expect("client bridge")
}

fn twist(x: f64, yaw_rate: f64) -> Twist {
    Twist {
        linear: Vector3 { x, y: 0.0, z: 0.0 },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: yaw_rate,
        },
    }
}

/// Publishes until `rx` gets a sample on `sub`: a new subscription takes a moment to reach the
/// publisher through the router.
fn publish_until_received(
    tx: &mut Bridge,
    publisher: usize,
    cdr: &[u8],
    rx: &Bridge,
    sub: usize,
) -> Received {
    let end = Instant::now() + T;
    while Instant::now() < end {
        tx.publish(publisher, cdr).unwrap();
        if let Some(r) = rx.recv_timeout(Duration::from_millis(50)).unwrap() {
            assert_eq!(r.subscriber, sub);
            return r;
        }
    }
    panic!(
        "nothing received within {T:?}; stderr:\n{}",
        rx.stderr_tail()
    );
}

/// Samples until none comes for `quiet`.
fn drain(b: &Bridge, quiet: Duration) -> Vec<Received> {
    let mut v = vec![];
    while let Some(r) = b.recv_timeout(quiet).unwrap() {
        v.push(r);
    }
    v
}

#[test]
fn loopback_twist_image_and_flush_through_a_router() {
    let (router, ep) = router();
    let mut a = client(
        &ep,
        "vista_a",
        vec![
            Topic::of::<Twist>("/cmd_vel"),
            Topic::of::<Image>("camera/image_raw"),
        ],
        vec![],
    );
    let subs = vec![
        Topic::of::<Twist>("cmd_vel"),
        Topic::of::<Image>("/camera/image_raw"),
    ];
    let b = client(&ep, "vista_b", vec![], subs.clone());
    let c = client(
        &ep,
        "/robot/vista_c",
        vec![],
        vec![Topic::of::<Twist>("/cmd_vel")],
    );
    assert_ne!(a.zenoh_id(), b.zenoh_id());

    let first = twist(0.25, -0.5);
    let got = publish_until_received(&mut a, 0, &first.encode().unwrap(), &b, 0);
    assert_eq!(Twist::decode(&got.payload).unwrap(), first);
    // c's subscription reaches the router on its own schedule: b matching says nothing of c.
    let got = publish_until_received(&mut a, 0, &first.encode().unwrap(), &c, 0);
    assert_eq!(Twist::decode(&got.payload).unwrap(), first);

    // Once matched, a burst arrives whole and in order (reliable, keep-last 10 is per sample).
    for i in 0..20 {
        a.publish_msg(0, &twist(100.0 + i as f64, 0.0)).unwrap();
    }
    a.flush(T).unwrap();
    let mut seen = vec![];
    let end = Instant::now() + T;
    while seen.len() < 20 && Instant::now() < end {
        if let Some(r) = b.recv_timeout(Duration::from_millis(100)).unwrap() {
            let x = Twist::decode(&r.payload).unwrap().linear.x;
            if x >= 100.0 {
                seen.push(x);
            }
        }
    }
    assert_eq!(seen, (0..20).map(|i| 100.0 + i as f64).collect::<Vec<_>>());

    // A ~60 KB camera image.
    let (w, h) = (160u32, 120u32);
    let image = Image {
        header: Header {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 5,
            },
            frame_id: "camera".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 3 * w,
        data: (0..3 * w * h).map(|i| (i * 7 % 251) as u8).collect(),
    };
    let cdr = image.encode().unwrap();
    assert!(cdr.len() > 57_000);
    drain(&b, Duration::from_millis(200));
    // Sensor topics drop under congestion (as ROS 2's sensor QoS may): publish until it lands.
    let got = publish_until_received(&mut a, 1, &cdr, &b, 1);
    assert_eq!(got.payload, cdr);
    assert_eq!(Image::decode(&got.payload).unwrap(), image);

    for x in [&a, &b, &c] {
        assert!(
            !x.stderr_tail().contains("malformed"),
            "{}",
            x.stderr_tail()
        );
    }
    assert!(a
        .publish(2, &cdr)
        .unwrap_err()
        .to_string()
        .contains("out of range"));
    for x in [a, b, c, router] {
        x.close(T).unwrap();
    }
}

#[test]
fn refuses_endpoints_that_are_not_tcp() {
    for (ep, expect) in [
        ("udp/127.0.0.1:7447", "only TCP"),
        ("tcp/127.0.0.1", "no port"),
        ("quic/127.0.0.1:7447", "only TCP"),
    ] {
        let e = Bridge::spawn(config(Mode::Client, ep, "v", vec![], vec![]))
            .err()
            .unwrap();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("--connect") && msg.contains(ep) && msg.contains(expect),
            "{msg}"
        );
    }
    let e = Bridge::spawn(config(
        Mode::Router,
        "udp/127.0.0.1:7447",
        "r",
        vec![],
        vec![],
    ))
    .err()
    .unwrap();
    assert!(
        format!("{e:#}").contains("--listen \"udp/127.0.0.1:7447\""),
        "{e:#}"
    );
}

#[test]
fn nobody_listening_is_an_error_within_the_ready_timeout() {
    let ep = format!("tcp/127.0.0.1:{}", bridge::free_local_port());
    let t0 = Instant::now();
    let e = Bridge::spawn(config(Mode::Client, &ep, "v", vec![], vec![]))
        .err()
        .unwrap();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("cannot open a zenoh client session") && msg.contains(&ep),
        "{msg}"
    );
    assert!(t0.elapsed() < bridge::READY_TIMEOUT, "{:?}", t0.elapsed());
}

#[test]
fn a_dead_bridge_makes_recv_and_publish_fail() {
    let (router, ep) = router();
    // A bad frame: the bridge names the index, exits non-zero, and recv says so.
    let mut a = client(
        &ep,
        "v",
        vec![Topic::of::<Bool>("/b")],
        vec![Topic::of::<Bool>("/b")],
    );
    a.send_raw(7, b"x").unwrap();
    let e = a.recv_timeout(T).unwrap_err();
    assert!(
        format!("{e:#}").contains("frame index 7 out of range"),
        "{e:#}"
    );
    assert!(a.try_recv().is_err());
    let end = Instant::now() + T;
    while a.publish_msg(0, &Bool { data: true }).is_ok() {
        assert!(
            Instant::now() < end,
            "publishing to a dead bridge kept succeeding"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(a.close(T).unwrap_err().to_string().contains("exited with"));

    // Killed from outside.
    let b = client(&ep, "v", vec![], vec![Topic::of::<Bool>("/b")]);
    let pid = b.pid().unwrap().to_string();
    assert!(Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .unwrap()
        .success());
    assert!(b.recv_timeout(T).is_err());
    drop(b);
    router.close(T).unwrap();
}

#[test]
fn sigint_does_not_stop_the_bridge() {
    let (router, ep) = router();
    let mut a = client(&ep, "v", vec![Topic::of::<Twist>("/cmd_vel")], vec![]);
    let pid = a.pid().unwrap().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    std::thread::sleep(Duration::from_millis(200));
    // Still there: the final zero Twist goes out, and EOF ends it cleanly.
    a.publish_msg(0, &Twist::default()).unwrap();
    a.flush(T).unwrap();
    a.close(T).unwrap();
    router.close(T).unwrap();
}

/// The socket inodes a process holds.
fn socket_inodes(pid: u32) -> BTreeSet<String> {
    let dir = std::fs::read_dir(format!("/proc/{pid}/fd")).unwrap();
    dir.filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
        .filter_map(|l| {
            let l = l.to_string_lossy().into_owned();
            Some(l.strip_prefix("socket:[")?.strip_suffix(']')?.to_owned())
        })
        .collect()
}

#[test]
fn sockets_are_loopback_tcp_only() {
    let (router, ep) = router();
    let port = ep.rsplit(':').next().unwrap();
    let port_hex = format!("{:04X}", port.parse::<u16>().unwrap());
    let a = client(
        &ep,
        "v",
        vec![Topic::of::<Twist>("/cmd_vel")],
        vec![Topic::of::<Odometry>("/odom")],
    );
    for (b, is_router) in [(&a, false), (&router, true)] {
        let inodes = socket_inodes(b.pid().unwrap());
        // inode → (table, local, remote), from /proc/net/{tcp,tcp6,udp,udp6}.
        let mut found = HashMap::new();
        for table in ["tcp", "tcp6", "udp", "udp6", "raw", "raw6"] {
            let Ok(text) = std::fs::read_to_string(format!("/proc/net/{table}")) else {
                continue;
            };
            for line in text.lines().skip(1) {
                let f: Vec<&str> = line.split_whitespace().collect();
                if f.len() > 9 && inodes.contains(f[9]) {
                    found.insert(f[9].to_owned(), (table, f[1].to_owned(), f[2].to_owned()));
                }
            }
        }
        assert!(
            !found.is_empty(),
            "no inet socket found for {}",
            b.pid().unwrap()
        );
        for (table, local, remote) in found.values() {
            // 0100007F is 127.0.0.1 in /proc's byte order.
            assert_eq!(*table, "tcp", "{table} {local} {remote}");
            assert!(local.starts_with("0100007F:"), "local {local}");
            assert!(
                remote.starts_with("0100007F:") || remote == "00000000:0000",
                "remote {remote}"
            );
            if !is_router {
                assert_eq!(
                    remote,
                    &format!("0100007F:{port_hex}"),
                    "the client talks to the router only"
                );
            } else if remote == "00000000:0000" {
                assert_eq!(
                    local,
                    &format!("0100007F:{port_hex}"),
                    "the router listens on --listen only"
                );
            }
        }
    }
    a.close(T).unwrap();
    router.close(T).unwrap();
}

/// `vista-zenoh --print-keys` for the fixture's node and topics.
fn print_keys(zid: &str) -> Value {
    let mut args = vec!["--print-keys".to_owned(), "--id".into(), zid.into()];
    let pubs = [
        Topic::of::<Twist>("/cmd_vel"),
        Topic::of::<Float32MultiArray>("/waypoint"),
        Topic::of::<Bool>("/topoplan/reached_goal"),
    ];
    let subs = [
        Topic::of::<Image>("/camera/image_raw"),
        Topic::of::<Odometry>("/odom"),
    ];
    for (flag, ts) in [("--pub", &pubs[..]), ("--sub", &subs[..])] {
        for t in ts {
            args.extend([
                flag.into(),
                t.name.clone(),
                t.type_name.clone(),
                t.hash.clone(),
            ]);
        }
    }
    let out = Command::new(exe()).args(&args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `vista-zenoh --attachment HEX`.
fn decode_attachment(hex: &str) -> Value {
    let out = Command::new(exe())
        .args(["--attachment", hex])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{hex}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn ours_by_key(keys: &Value) -> HashMap<String, Value> {
    let all = keys["publishers"].as_array().unwrap().iter();
    let all = all.chain(keys["subscribers"].as_array().unwrap());
    all.map(|e| (e["key"].as_str().unwrap().to_owned(), e.clone()))
        .collect()
}

#[test]
fn keys_tokens_and_gids_match_python() {
    let fx = fixture("keys.json");
    let ours = print_keys(fx["zid"].as_str().unwrap());
    assert_eq!(ours["zid"], fx["zid"]);
    assert_eq!(ours["node_token"], fx["node_token"]);
    let by_key = ours_by_key(&ours);
    let entities = fx["entities"].as_array().unwrap();
    assert_eq!(entities.len(), 5);
    for e in entities {
        let o = by_key
            .get(e["key"].as_str().unwrap())
            .unwrap_or_else(|| panic!("no key {} among ours: {:?}", e["key"], by_key.keys()));
        assert_eq!(o["topic"], e["topic"]);
        assert_eq!(o["token"], e["token"]);
        assert_eq!(o["gid"], e["gid"]);
    }
    // The nested topic keeps its slash in the key and is mangled in the token.
    let goal = &by_key[entities[2]["key"].as_str().unwrap()];
    assert!(goal["key"]
        .as_str()
        .unwrap()
        .starts_with("0/topoplan/reached_goal/std_msgs::msg::dds_::Bool_/RIHS01_"));
    assert!(goal["token"]
        .as_str()
        .unwrap()
        .contains("/%topoplan%reached_goal/"));
}

#[test]
fn attachment_layout_matches_zenohs_serializer() {
    let fx = fixture("attachments.json");
    for c in fx["cases"].as_array().unwrap() {
        let hex = c["bytes"].as_str().unwrap();
        assert_eq!(hex.len(), 2 * 33, "i64, i64, LEB128 16, 16 bytes");
        let d = decode_attachment(hex);
        assert_eq!(d["sequence_number"], c["sequence_number"]);
        assert_eq!(d["source_timestamp"], c["source_timestamp"]);
        assert_eq!(d["source_gid"], c["source_gid"]);
        assert_eq!(
            d["encoded"].as_str().unwrap(),
            hex,
            "our encoding of the same values"
        );
    }
    let out = Command::new(exe())
        .args(["--attachment", "0100"])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

#[test]
fn our_publications_match_what_python_captured() {
    let live = fixture("live.json");
    let fb = &live["from_bridge"];
    let ours = print_keys(fb["zid"].as_str().unwrap());
    let by_key = ours_by_key(&ours);
    let waypoint = Float32MultiArray {
        dim: vec![],
        data_offset: 0,
        data: vec![1.5, -0.25],
    };
    let expected: HashMap<&str, Vec<u8>> = [
        ("/cmd_vel", twist(0.5, 0.125).encode().unwrap()),
        ("/waypoint", waypoint.encode().unwrap()),
        (
            "/topoplan/reached_goal",
            Bool { data: true }.encode().unwrap(),
        ),
    ]
    .into();
    let samples = fb["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 3);
    for s in samples {
        let key = s["key"].as_str().unwrap();
        let o = by_key
            .get(key)
            .unwrap_or_else(|| panic!("Python got {key}, not one of our keys"));
        let payload = hex_bytes(s["payload"].as_str().unwrap());
        assert_eq!(payload, expected[o["topic"].as_str().unwrap()], "{key}");
        let d = decode_attachment(s["attachment"].as_str().unwrap());
        assert_eq!(d["sequence_number"], 1, "the first publication of {key}");
        assert_eq!(d["source_gid"], o["gid"]);
        assert_eq!(d["source_gid"], s["source_gid"], "as z_deserialize read it");
        assert_eq!(d["encoded"], s["attachment"]);
        assert_eq!(s["reserialized_equal"], true);
    }
    let mut tokens: Vec<&str> = vec![ours["node_token"].as_str().unwrap()];
    tokens.extend(
        ours["publishers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["token"].as_str().unwrap()),
    );
    tokens.sort();
    let seen: Vec<&str> = fb["tokens_seen"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(seen, tokens, "the liveliness tokens Python saw");
}

#[test]
fn a_python_publication_reaches_our_bridge() {
    let live = fixture("live.json");
    let fp = &live["from_python"];
    let cdr = std::fs::read(format!("{FIXTURES}/twist_from_python.cdr")).unwrap();
    assert_eq!(hex_bytes(fp["received_payload"].as_str().unwrap()), cdr);
    assert_eq!(Twist::decode(&cdr).unwrap(), twist(0.3, -0.25));
    let d = decode_attachment(fp["attachment"].as_str().unwrap());
    assert_eq!(d["sequence_number"], 1);
    let logged = fp["bridge_stderr"].as_array().unwrap();
    assert!(
        !logged
            .iter()
            .any(|l| l.as_str().unwrap().contains("malformed")),
        "{logged:?}"
    );
    let ours = print_keys("1");
    assert_eq!(ours["publishers"][0]["key"], fp["key"]);
}

fn hex_bytes(h: &str) -> Vec<u8> {
    (0..h.len() / 2)
        .map(|i| u8::from_str_radix(&h[2 * i..2 * i + 2], 16).unwrap())
        .collect()
}
