//! The ROS 2 node end to end, in closed loop: a Zenoh router (the `vista-zenoh` bridge in router
//! mode, standing in for `rmw_zenohd`), the simulated robot (`vista-sim robot`) and the node
//! (`vista-ros2 navigate`), three processes talking over 127.0.0.1 only. The robot logs every
//! `/cmd_vel` it receives, on its own clock, which is what these tests judge.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use vista::ros2::bridge::{default_exe, free_local_port, Bridge, BridgeConfig, Mode};

/// A child process that is killed if the test ends early.
struct Proc(Option<Child>);

impl Proc {
    fn spawn(cmd: &mut Command) -> Self {
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawning a test process");
        Self(Some(child))
    }

    fn pid(&self) -> i32 {
        self.0.as_ref().unwrap().id() as i32
    }

    /// Waits up to `limit`, then kills; returns the output and whether it exited by itself.
    fn finish(mut self, limit: Duration) -> (Output, bool) {
        let mut child = self.0.take().unwrap();
        let t = Instant::now();
        let mut exited = false;
        while t.elapsed() < limit {
            if child.try_wait().unwrap().is_some() {
                exited = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if !exited {
            let _ = child.kill();
        }
        (child.wait_with_output().unwrap(), exited)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The router every participant of one test connects to, on a free loopback port.
fn router() -> (Bridge, String) {
    let exe = default_exe().expect("the vista-zenoh bridge must be built (see the README)");
    let endpoint = format!("tcp/127.0.0.1:{}", free_local_port());
    let router = Bridge::spawn(BridgeConfig {
        exe,
        mode: Mode::Router,
        connect: vec![],
        listen: vec![endpoint.clone()],
        domain: 0,
        node: "test_router".into(),
        publishers: vec![],
        subscribers: vec![],
    })
    .expect("starting the router");
    (router, endpoint)
}

const SCENARIO: &str = "sharp_turn";
const SEED: &str = "7";
/// About 5 m along the route: a short run.
const GOAL_NODE: &str = "10";

/// The scenario's map, written once per test binary by `vista-sim map`.
fn map_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("vista-ros2-node-{}", std::process::id()));
        let out = Command::new(env!("CARGO_BIN_EXE_vista-sim"))
            .args(["map", "--scenario", SCENARIO, "--seed", SEED, "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "vista-sim map: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir.join("topomap")
    })
}

fn robot(endpoint: &str, extra: &[&str]) -> Proc {
    robot_on(map_dir(), GOAL_NODE, endpoint, extra)
}

fn robot_on(map: &Path, goal: &str, endpoint: &str, extra: &[&str]) -> Proc {
    Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_vista-sim"))
            .args([
                "robot",
                "--scenario",
                SCENARIO,
                "--seed",
                SEED,
                "--goal-node",
                goal,
            ])
            .arg("--topomap")
            .arg(map)
            .args(["--zenoh-mode", "client", "--connect", endpoint])
            .args(extra),
    )
}

fn node(endpoint: &str, extra: &[&str]) -> Proc {
    node_on(map_dir(), GOAL_NODE, endpoint, extra)
}

fn node_on(map: &Path, goal: &str, endpoint: &str, extra: &[&str]) -> Proc {
    Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_vista-ros2"))
            .arg("navigate")
            .arg("--topomap")
            .arg(map)
            .args([
                "--goal-node",
                goal,
                "--zenoh-mode",
                "client",
                "--connect",
                endpoint,
            ])
            .args(extra),
    )
}

/// The robot's report: its last stdout line.
fn report(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or_else(|| {
        panic!(
            "the robot printed no report; stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(line).unwrap()
}

/// (t, v, ω) of every command the robot received.
fn commands(r: &serde_json::Value) -> Vec<(f64, f64, f64)> {
    r["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["t"].as_f64().unwrap(),
                c["v"].as_f64().unwrap(),
                c["omega"].as_f64().unwrap(),
            )
        })
        .collect()
}

fn is_zero(c: &(f64, f64, f64)) -> bool {
    c.1 == 0.0 && c.2 == 0.0
}

fn text(out: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn scripted_node_drives_the_simulated_robot_to_the_goal() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "45"]);
    let node = node(
        &ep,
        &[
            "--scripted",
            "--max-linear-velocity",
            "0.8",
            "--control-rate",
            "8",
        ],
    );
    let (node_out, node_exited) = node.finish(Duration::from_secs(50));
    let (robot_out, _) = robot.finish(Duration::from_secs(10));
    assert!(
        node_exited && node_out.status.success(),
        "node: {}",
        text(&node_out)
    );
    let summary: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&node_out.stdout)
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(summary["stop"], "goal", "{}", text(&node_out));
    let r = report(&robot_out);
    assert_eq!(r["stop"], "goal_reported", "robot: {}", text(&robot_out));
    assert_eq!(r["success"], true, "robot: {}", text(&robot_out));
    assert!(r["path_length_m"].as_f64().unwrap() > 3.0, "{r}");
    let cmds = commands(&r);
    assert!(
        is_zero(cmds.first().unwrap()),
        "the first command is not zero"
    );
    assert!(cmds.iter().any(|c| c.1 > 0.3), "the robot was never driven");
    assert!(
        is_zero(cmds.last().unwrap()),
        "the last command is not zero: {cmds:?}"
    );
}

#[test]
fn node_stops_the_robot_when_the_camera_goes_silent() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "9", "--camera-stops-after", "4"]);
    let node = node(
        &ep,
        &["--scripted", "--camera-timeout", "0.5", "--max-ticks", "40"],
    );
    let (robot_out, _) = robot.finish(Duration::from_secs(20));
    let (node_out, _) = node.finish(Duration::from_secs(10));
    let r = report(&robot_out);
    let cmds = commands(&r);
    assert!(
        cmds.iter().any(|c| c.0 < 4.0 && c.1 > 0.1),
        "never driven before the camera stopped: {cmds:?}\n{}",
        text(&node_out)
    );
    // After the timeout (0.5 s) and a control period or two, only zeros, and some arrive.
    let after: Vec<_> = cmds.iter().filter(|c| c.0 > 4.0 + 0.5 + 0.6).collect();
    assert!(!after.is_empty(), "no command after the camera stopped");
    assert!(
        after.iter().all(|c| is_zero(c)),
        "moving on a stale camera: {after:?}"
    );
    assert!(
        String::from_utf8_lossy(&node_out.stderr).contains("camera stale"),
        "{}",
        text(&node_out)
    );
}

#[test]
fn node_stops_the_robot_when_odometry_goes_silent() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "9", "--odom-stops-after", "4"]);
    let node = node(
        &ep,
        &["--scripted", "--odom-timeout", "0.5", "--max-ticks", "40"],
    );
    let (robot_out, _) = robot.finish(Duration::from_secs(20));
    let (node_out, _) = node.finish(Duration::from_secs(10));
    let cmds = commands(&report(&robot_out));
    assert!(cmds.iter().any(|c| c.0 < 4.0 && c.1 > 0.1), "{cmds:?}");
    let after: Vec<_> = cmds.iter().filter(|c| c.0 > 4.0 + 0.5 + 0.6).collect();
    assert!(!after.is_empty(), "no command after the odometry stopped");
    assert!(
        after.iter().all(|c| is_zero(c)),
        "moving on stale odometry: {after:?}"
    );
    assert!(
        String::from_utf8_lossy(&node_out.stderr).contains("odometry stale"),
        "{}",
        text(&node_out)
    );
}

#[test]
fn sigint_ends_the_node_with_a_zero_twist() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "10"]);
    let node = node(&ep, &["--scripted"]);
    // Let it drive for a while, then Ctrl-C.
    std::thread::sleep(Duration::from_secs(6));
    // SAFETY: sending a signal to our own child.
    assert_eq!(unsafe { libc::kill(node.pid(), libc::SIGINT) }, 0);
    let (node_out, exited) = node.finish(Duration::from_secs(5));
    let (robot_out, _) = robot.finish(Duration::from_secs(15));
    assert!(
        exited && node_out.status.success(),
        "node after SIGINT: {}",
        text(&node_out)
    );
    let summary: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&node_out.stdout)
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(summary["stop"], "shutdown");
    let cmds = commands(&report(&robot_out));
    assert!(cmds.iter().any(|c| c.1 > 0.1), "never driven: {cmds:?}");
    assert!(
        is_zero(cmds.last().unwrap()),
        "the last command is not zero: {cmds:?}"
    );
}

#[test]
fn an_internal_error_ends_the_node_with_a_zero_twist() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "6"]);
    // The scripted model predicts 5 waypoints; index 9 fails in the navigator's first step.
    let node = node(&ep, &["--scripted", "--waypoint-index", "9"]);
    let (node_out, exited) = node.finish(Duration::from_secs(15));
    let (robot_out, _) = robot.finish(Duration::from_secs(15));
    assert!(exited && !node_out.status.success(), "{}", text(&node_out));
    assert!(
        String::from_utf8_lossy(&node_out.stderr).contains("waypoint_index 9 is out of range"),
        "{}",
        text(&node_out)
    );
    let cmds = commands(&report(&robot_out));
    assert!(
        cmds.len() >= 2,
        "expected the start and the error zeros: {cmds:?}"
    );
    assert!(cmds.iter().all(is_zero), "{cmds:?}");
}

#[test]
fn a_map_recorded_live_from_the_robot_is_navigable() {
    let (_router, ep) = router();
    let dir = std::env::temp_dir().join(format!("vista-ros2-record-{}", std::process::id()));
    let recorder = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_vista-ros2"))
            .args([
                "record",
                "--every-meters",
                "0.5",
                "--duration",
                "9",
                "--overwrite",
            ])
            .arg("--out")
            .arg(&dir)
            .args(["--connect", &ep, "--camera-kind", "compressed"]),
    );
    std::thread::sleep(Duration::from_millis(500));
    // The robot drives the first 8 s of the recorded route (0.4 m/s) by itself.
    let robot = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_vista-sim"))
            .args([
                "robot",
                "--autodrive",
                "--scenario",
                SCENARIO,
                "--seed",
                SEED,
            ])
            .args([
                "--timeout",
                "8",
                "--camera-kind",
                "compressed",
                "--connect",
                &ep,
            ]),
    );
    let (robot_out, _) = robot.finish(Duration::from_secs(20));
    let (rec_out, exited) = recorder.finish(Duration::from_secs(20));
    assert!(
        exited && rec_out.status.success(),
        "recorder: {}",
        text(&rec_out)
    );
    assert_eq!(
        report(&robot_out)["stop"],
        "timeout",
        "{}",
        text(&robot_out)
    );
    let map = vista::nav::topomap::Topomap::open(&dir).unwrap();
    let meta: vista::nav::topomap::TopomapMeta = serde_json::from_str(
        &std::fs::read_to_string(dir.join(vista::nav::topomap::TOPOMAP_META)).unwrap(),
    )
    .unwrap();
    // About 3 m of route in 8 s: 5–8 nodes, each 0.5 m of path (plus under one camera period
    // at 0.4 m/s and 10 Hz) after the last, as JPEG bytes.
    assert!(
        (5..=8).contains(&map.len()),
        "{} nodes: {}",
        map.len(),
        text(&rec_out)
    );
    assert_eq!(meta.poses.len(), map.len());
    for w in meta.poses.windows(2) {
        let d = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        assert!((0.45..=0.56).contains(&d), "node spacing {d} m");
    }
    assert!(map.nodes.iter().all(|p| p.extension().unwrap() == "jpg"));
    let img = image::open(&map.nodes[0]).unwrap();
    assert_eq!((img.width(), img.height()), (160, 120));

    // The node follows the live map to its last node.
    let robot = robot_on(&dir, "-1", &ep, &["--timeout", "30"]);
    let node = node_on(&dir, "-1", &ep, &["--scripted"]);
    let (node_out, exited) = node.finish(Duration::from_secs(35));
    let (robot_out, _) = robot.finish(Duration::from_secs(10));
    assert!(
        exited && node_out.status.success(),
        "node: {}",
        text(&node_out)
    );
    let r = report(&robot_out);
    assert_eq!(r["stop"], "goal_reported", "robot: {}", text(&robot_out));
    assert_eq!(r["success"], true, "{r}");
}

#[test]
fn trained_checkpoint_drives_the_simulated_robot_over_ros2() {
    let ckpt = Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/sim/sim_no_ah.safetensors");
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "14", "--camera-kind", "compressed"]);
    let node = node(
        &ep,
        &[
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "--camera-kind",
            "compressed",
            "--max-ticks",
            "32",
        ],
    );
    let (node_out, exited) = node.finish(Duration::from_secs(40));
    let (robot_out, _) = robot.finish(Duration::from_secs(30));
    assert!(
        exited && node_out.status.success(),
        "node: {}",
        text(&node_out)
    );
    let summary: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&node_out.stdout)
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert!(
        summary["navigate_steps"].as_u64().unwrap() >= 10,
        "{summary}"
    );
    let r = report(&robot_out);
    assert!(
        r["path_length_m"].as_f64().unwrap() > 0.5,
        "the model never moved the robot: {r}"
    );
    assert!(is_zero(commands(&r).last().unwrap()));
}
