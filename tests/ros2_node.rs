//! The ROS 2 node end to end, in closed loop: a Zenoh router (the `vista-zenoh` bridge in router
//! mode, standing in for `rmw_zenohd`), the simulated robot (`vista-sim robot`) and the node
//! (`vista-ros2 navigate`), three processes talking over 127.0.0.1 only. The robot logs every
//! `/cmd_vel` it receives, on its own clock, which is what these tests judge.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use vista::ros2::bridge::{default_exe, spawn_on_free_port, Bridge, BridgeConfig, Mode};

/// A child process that is killed if the test ends early. Its stdout and stderr are drained
/// by threads as it runs, so a chatty child never blocks on a full pipe.
struct Proc {
    child: Option<Child>,
    out: Vec<std::thread::JoinHandle<Vec<u8>>>,
}

impl Proc {
    fn spawn(cmd: &mut Command) -> Self {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawning a test process");
        let drain = |mut r: Box<dyn std::io::Read + Send>| {
            std::thread::spawn(move || {
                let mut buf = Vec::new();
                let _ = r.read_to_end(&mut buf);
                buf
            })
        };
        let out = vec![
            drain(Box::new(child.stdout.take().unwrap())),
            drain(Box::new(child.stderr.take().unwrap())),
        ];
        Self {
            child: Some(child),
            out,
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }

    /// Waits up to `limit`, then kills; returns the output and whether it exited by itself.
    fn finish(mut self, limit: Duration) -> (Output, bool) {
        let mut child = self.child.take().unwrap();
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
        let status = child.wait().unwrap();
        let mut out = std::mem::take(&mut self.out)
            .into_iter()
            .map(|h| h.join().unwrap());
        let (stdout, stderr) = (out.next().unwrap(), out.next().unwrap());
        (
            Output {
                status,
                stdout,
                stderr,
            },
            exited,
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The router every participant of one test connects to, on a free loopback port.
fn router() -> (Bridge, String) {
    let exe = default_exe().expect("the vista-zenoh bridge must be built (see the README)");
    spawn_on_free_port(3, |endpoint| BridgeConfig {
        exe: exe.clone(),
        mode: Mode::Router,
        connect: vec![],
        listen: vec![endpoint.to_owned()],
        domain: 0,
        node: "test_router".into(),
        publishers: vec![],
        subscribers: vec![],
    })
    .expect("starting the router")
}

const SCENARIO: &str = "sharp_turn";
const SEED: &str = "7";
/// About 5 m along the route: a short run.
const GOAL_NODE: &str = "10";

/// The scenario's map, written once per test binary by `vista-sim map` into Cargo's scratch
/// directory for integration tests (replaced on every run, never left in /tmp).
fn map_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ros2_node_map");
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

/// The node's summary: its last stdout line.
fn summary(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .last()
        .unwrap_or_else(|| panic!("the node printed no summary: {}", text(out)));
    serde_json::from_str(line).unwrap()
}

/// The robot exits 2 s after the node's last command, so no test waits out a timeout.
const IDLE: [&str; 2] = ["--exit-when-idle", "2"];

#[test]
fn scripted_node_drives_the_simulated_robot_to_the_goal() {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "45", "--success-radius", "1.2"]);
    let fast = ["--max-linear-velocity", "0.8", "--control-rate", "8"];
    let node = node(&ep, &[&["--scripted"][..], &fast].concat());
    let (node_out, node_exited) = node.finish(Duration::from_secs(50));
    let (robot_out, _) = robot.finish(Duration::from_secs(10));
    assert!(
        node_exited && node_out.status.success(),
        "node: {}",
        text(&node_out)
    );
    assert_eq!(summary(&node_out)["stop"], "goal", "{}", text(&node_out));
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

/// A sensor stops at 8 s of the robot's clock: the robot was driven before, and after the
/// node's timeout (0.5 s) plus slack for a loaded machine only zeros arrive, and some do. The
/// 8 s leave a slow machine time to start the node and warm it up (the robot's clock starts
/// when its own bridge is ready, whatever the node is doing).
fn stale_sensor(robot_flag: &str, node_flag: &str, words: &str) {
    let (_router, ep) = router();
    let robot = robot(&ep, &["--timeout", "14", robot_flag, "8"]);
    let node = node(&ep, &["--scripted", node_flag, "0.5", "--max-ticks", "80"]);
    let (robot_out, _) = robot.finish(Duration::from_secs(30));
    let (node_out, _) = node.finish(Duration::from_secs(20));
    let cmds = commands(&report(&robot_out));
    assert!(
        cmds.iter().any(|c| c.0 < 8.0 && c.1 > 0.1),
        "never driven before the sensor stopped: {cmds:?}\n{}",
        text(&node_out)
    );
    let after: Vec<_> = cmds.iter().filter(|c| c.0 > 8.0 + 0.5 + 1.5).collect();
    assert!(!after.is_empty(), "no command after the sensor stopped");
    assert!(
        after.iter().all(|c| is_zero(c)),
        "moving on a stale sensor: {after:?}"
    );
    assert!(
        String::from_utf8_lossy(&node_out.stderr).contains(words),
        "{}",
        text(&node_out)
    );
}

#[test]
fn node_stops_the_robot_when_the_camera_goes_silent() {
    stale_sensor("--camera-stops-after", "--camera-timeout", "camera stale");
}

#[test]
fn node_stops_the_robot_when_odometry_goes_silent() {
    stale_sensor("--odom-stops-after", "--odom-timeout", "odometry stale");
}

#[test]
fn sigint_ends_the_node_with_a_zero_twist() {
    let (_router, ep) = router();
    let robot = robot(&ep, &[&["--timeout", "30"][..], &IDLE].concat());
    let node = node(&ep, &["--scripted"]);
    // Let it drive for a while (the goal is ~13 s away at 0.4 m/s), then Ctrl-C.
    std::thread::sleep(Duration::from_secs(8));
    // SAFETY: sending a signal to our own child.
    assert_eq!(unsafe { libc::kill(node.pid(), libc::SIGINT) }, 0);
    let (node_out, exited) = node.finish(Duration::from_secs(5));
    let (robot_out, _) = robot.finish(Duration::from_secs(15));
    assert!(
        exited && node_out.status.success(),
        "node after SIGINT: {}",
        text(&node_out)
    );
    // It was navigating when the signal came, so the zero that ends the log came after it.
    assert_eq!(summary(&node_out)["stop"], "shutdown");
    let cmds = commands(&report(&robot_out));
    let last_moving = cmds.iter().rposition(|c| c.1 > 0.1).expect("never driven");
    assert!(
        last_moving + 1 < cmds.len() && cmds[last_moving + 1..].iter().all(is_zero),
        "{cmds:?}"
    );
}

#[test]
fn an_internal_error_while_driving_ends_the_node_with_a_zero_twist() {
    let (_router, ep) = router();
    // The odometry jumps 5 m at 8 s (a reset): the node must stop, not navigate on it.
    let robot = robot(
        &ep,
        &[&["--timeout", "30", "--odom-jump", "8,5"][..], &IDLE].concat(),
    );
    let node = node(&ep, &["--scripted"]);
    let (node_out, exited) = node.finish(Duration::from_secs(20));
    let (robot_out, _) = robot.finish(Duration::from_secs(15));
    assert!(exited && !node_out.status.success(), "{}", text(&node_out));
    assert!(
        String::from_utf8_lossy(&node_out.stderr).contains("odometry jumped 5."),
        "{}",
        text(&node_out)
    );
    let cmds = commands(&report(&robot_out));
    let last_moving = cmds.iter().rposition(|c| c.1 > 0.1).expect("never driven");
    // The jump's round trip (robot → router → node → router → robot), with slack for a loaded
    // machine; only zeros after it is checked next.
    assert!(
        cmds[last_moving].0 < 8.0 + 2.0,
        "moving after the jump: {cmds:?}"
    );
    assert!(
        last_moving + 1 < cmds.len() && cmds[last_moving + 1..].iter().all(is_zero),
        "{cmds:?}"
    );
}

#[test]
fn a_map_recorded_live_from_the_robot_is_navigable() {
    let (_router, ep) = router();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("live_map");
    let recorder = Proc::spawn(
        Command::new(env!("CARGO_BIN_EXE_vista-ros2"))
            .args(["record", "--every-meters", "0.5", "--duration", "9"])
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
    // About 3 m of route in 8 s: 4–8 nodes (4 when the recorder subscribes late), each 0.5 m
    // of path after the last plus what a late camera frame adds (0.04 m per 0.1 s at
    // 0.4 m/s), as JPEG bytes.
    assert!(
        (4..=8).contains(&map.len()),
        "{} nodes: {}",
        map.len(),
        text(&rec_out)
    );
    assert_eq!(meta.poses.len(), map.len());
    for w in meta.poses.windows(2) {
        let d = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        // 0.5 m, plus what a camera frame that comes late on a loaded machine adds.
        assert!((0.45..=0.7).contains(&d), "node spacing {d} m");
    }
    assert!(map.nodes.iter().all(|p| p.extension().unwrap() == "jpg"));
    let img = image::open(&map.nodes[0]).unwrap();
    assert_eq!((img.width(), img.height()), (160, 120));

    // The node follows the live map to its last node.
    let robot = robot_on(
        &dir,
        "-1",
        &ep,
        &["--timeout", "30", "--success-radius", "1.2"],
    );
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
    let cam = ["--camera-kind", "compressed"];
    let robot = robot(&ep, &[&["--timeout", "60"][..], &IDLE, &cam].concat());
    let node = node(
        &ep,
        &[
            &["--checkpoint", ckpt.to_str().unwrap(), "--max-ticks", "48"][..],
            &cam,
        ]
        .concat(),
    );
    let (node_out, exited) = node.finish(Duration::from_secs(60));
    let (robot_out, _) = robot.finish(Duration::from_secs(15));
    assert!(
        exited && node_out.status.success(),
        "node: {}",
        text(&node_out)
    );
    let s = summary(&node_out);
    assert!(s["navigate_steps"].as_u64().unwrap() >= 10, "{s}");
    let r = report(&robot_out);
    assert!(
        r["path_length_m"].as_f64().unwrap() > 0.5,
        "the model never moved the robot: {r}"
    );
    assert!(is_zero(commands(&r).last().unwrap()));
}
