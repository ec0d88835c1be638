//! The client of `vista-zenoh`, the node's ROS 2 transport: a child process holding a Zenoh
//! session in rmw_zenoh's format, built from its own Cargo package
//! (`src/ros2/zenoh-bridge/`, own `Cargo.lock`) so that zenoh never joins this crate's
//! dependency graph (it changes features of crates Burn uses).
//!
//! The pipe: frames `[u32 little-endian len][u8 index][payload]`, `len = 1 + payload length`.
//! To the bridge: index `i < 250` publishes CDR bytes on the `i`-th publisher, 254 asks for a
//! flush. From it: `i < 250` is a sample of the `i`-th subscription, 255 "ready" (payload: the
//! Zenoh id), 254 the flush ack. The bridge ignores SIGINT and runs in its own process group,
//! so a Ctrl-C on the node leaves it able to send a final zero Twist; it exits on EOF on its
//! stdin (this process closing it or dying).
//!
//! Build it with
//! `cargo build --release --manifest-path src/ros2/zenoh-bridge/Cargo.toml --target-dir target`.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};

use crate::ros2::Message;

/// Frame index of the bridge's "ready" frame.
pub const READY: u8 = 255;
/// Frame index of a flush request and of its ack.
pub const FLUSH: u8 = 254;
/// Most publishers (and subscriptions): indices from 250 on are control frames.
pub const MAX_TOPICS: usize = 250;
/// How long [`Bridge::spawn`] waits for the ready frame.
pub const READY_TIMEOUT: Duration = Duration::from_secs(15);
/// The command that builds the bridge, from the repository root.
pub const BUILD_COMMAND: &str =
    "cargo build --release --manifest-path src/ros2/zenoh-bridge/Cargo.toml --target-dir target";

/// Kept of the bridge's stderr, for error messages.
const STDERR_TAIL: usize = 16 << 10;

/// Zenoh session mode. Client is what reliably routes through a router with scouting off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// A ROS topic and its type: the name (relative names are put in the node's namespace), the
/// type `pkg/msg/Type` and its RIHS01 hash.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    pub name: String,
    pub type_name: String,
    pub hash: String,
}

impl Topic {
    /// The topic `name` of message type `M`.
    pub fn of<M: Message>(name: &str) -> Topic {
        Topic {
            name: name.to_owned(),
            type_name: M::TYPE.to_owned(),
            hash: M::TYPE_HASH.to_owned(),
        }
    }
}

/// How to start the bridge. `node` is a node name, or a fully qualified one
/// (`/robot1/vista`) whose namespace is then the node's namespace (default `/`).
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    pub exe: PathBuf,
    pub mode: Mode,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub domain: u32,
    pub node: String,
    pub publishers: Vec<Topic>,
    pub subscribers: Vec<Topic>,
}

impl BridgeConfig {
    /// The bridge's command-line arguments.
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["--mode".to_owned(), self.mode.as_str().to_owned()];
        for ep in &self.connect {
            a.extend(["--connect".to_owned(), ep.clone()]);
        }
        for ep in &self.listen {
            a.extend(["--listen".to_owned(), ep.clone()]);
        }
        a.extend(["--domain".to_owned(), self.domain.to_string()]);
        if self.mode != Mode::Router {
            let (ns, name) = match self.node.rsplit_once('/') {
                Some((ns, name)) => (if ns.is_empty() { "/" } else { ns }, name),
                None => ("/", self.node.as_str()),
            };
            a.extend([
                "--node".into(),
                name.into(),
                "--namespace".into(),
                ns.into(),
            ]);
        }
        for (flag, topics) in [("--pub", &self.publishers), ("--sub", &self.subscribers)] {
            for t in topics {
                a.extend([
                    flag.to_owned(),
                    t.name.clone(),
                    t.type_name.clone(),
                    t.hash.clone(),
                ]);
            }
        }
        a
    }
}

/// The bridge executable: `$VISTA_ZENOH`, else `vista-zenoh` next to the current executable
/// or in its parent directory (tests run from `target/release/deps`).
pub fn default_exe() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("VISTA_ZENOH") {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!(
                "VISTA_ZENOH={} is not a file; build the bridge with `{BUILD_COMMAND}`",
                p.display()
            );
        }
        return Ok(p);
    }
    let me = std::env::current_exe().context("locating the current executable")?;
    let dir = me.parent().unwrap_or(Path::new("."));
    let candidates: Vec<PathBuf> = [Some(dir), dir.parent()]
        .into_iter()
        .flatten()
        .map(|d| d.join("vista-zenoh"))
        .collect();
    if let Some(p) = candidates.iter().find(|p| p.is_file()) {
        return Ok(p.clone());
    }
    let looked: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
    bail!(
        "the ROS 2 bridge `vista-zenoh` is not built (looked for {}); build it from the \
         repository root with `{BUILD_COMMAND}`, or point VISTA_ZENOH at it",
        looked.join(" and ")
    )
}

/// A free TCP port on 127.0.0.1 (bound, then released), for tests.
pub fn free_local_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("binding 127.0.0.1:0");
    l.local_addr().expect("local address").port()
}

/// Spawns the bridge `config` builds for a `tcp/127.0.0.1:PORT` endpoint on a free port, and
/// returns it with that endpoint. The port is free when probed but may be taken before the
/// bridge binds it (another process, a parallel test), so a failed start is retried on a new
/// port, up to `tries` times; the last error is returned.
pub fn spawn_on_free_port(
    tries: usize,
    config: impl Fn(&str) -> BridgeConfig,
) -> Result<(Bridge, String)> {
    let mut last = None;
    for _ in 0..tries.max(1) {
        let endpoint = format!("tcp/127.0.0.1:{}", free_local_port());
        match Bridge::spawn(config(&endpoint)) {
            Ok(b) => return Ok((b, endpoint)),
            Err(e) => last = Some(e),
        }
    }
    Err(last.expect("at least one try"))
}

/// A sample of the `subscriber`-th subscription: its CDR bytes, and when it was read.
#[derive(Debug, Clone)]
pub struct Received {
    pub subscriber: usize,
    pub payload: Vec<u8>,
    pub at: Instant,
}

enum Event {
    Sample(Received),
    Ready(String),
    FlushAck,
    /// stdout ended: None at EOF, or what was wrong with a frame.
    Closed(Option<String>),
}

/// A running `vista-zenoh`.
pub struct Bridge {
    child: Option<Child>,
    stdin: Option<BufWriter<ChildStdin>>,
    rx: Receiver<Event>,
    pending: RefCell<VecDeque<Received>>,
    dead: RefCell<Option<String>>,
    stderr: Arc<Mutex<String>>,
    /// Set when the bridge's stderr reached EOF.
    stderr_done: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    zid: String,
    publishers: usize,
    exe: PathBuf,
}

fn read_frames(mut out: impl Read, subscribers: usize, tx: mpsc::Sender<Event>) {
    let mut head = [0u8; 5];
    loop {
        let event = match out.read_exact(&mut head[..4]) {
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Event::Closed(None),
            Err(e) => Event::Closed(Some(format!("reading its stdout: {e}"))),
            Ok(()) => {
                let len = u32::from_le_bytes(head[..4].try_into().unwrap()) as usize;
                let mut buf = vec![0u8; len];
                if len == 0 {
                    Event::Closed(Some("a frame of length 0 on its stdout".into()))
                } else if let Err(e) = out.read_exact(&mut buf) {
                    Event::Closed(Some(format!("a frame of {len} bytes cut short: {e}")))
                } else {
                    let index = buf.remove(0);
                    match index {
                        READY => Event::Ready(String::from_utf8_lossy(&buf).into_owned()),
                        FLUSH => Event::FlushAck,
                        i if (i as usize) < subscribers => Event::Sample(Received {
                            subscriber: i as usize,
                            payload: buf,
                            at: Instant::now(),
                        }),
                        i => Event::Closed(Some(format!(
                            "frame index {i} on its stdout, with {subscribers} subscriptions"
                        ))),
                    }
                }
            }
        };
        let last = matches!(event, Event::Closed(_));
        if tx.send(event).is_err() || last {
            return;
        }
    }
}

impl Bridge {
    /// Starts the bridge and waits (at most [`READY_TIMEOUT`]) for its ready frame; an error
    /// carries the bridge's stderr.
    pub fn spawn(cfg: BridgeConfig) -> Result<Bridge> {
        if cfg.publishers.len() > MAX_TOPICS || cfg.subscribers.len() > MAX_TOPICS {
            bail!("at most {MAX_TOPICS} publishers and {MAX_TOPICS} subscriptions");
        }
        if !cfg.exe.is_file() {
            bail!(
                "the ROS 2 bridge {} does not exist; build it with `{BUILD_COMMAND}`",
                cfg.exe.display()
            );
        }
        let mut child = Command::new(&cfg.exe)
            .args(cfg.args())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            // Its own process group: a Ctrl-C in the terminal does not reach it.
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {}", cfg.exe.display()))?;
        let (tx, rx) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        let stderr_pipe = child.stderr.take().unwrap();
        let subscribers = cfg.subscribers.len();
        let stderr = Arc::new(Mutex::new(String::new()));
        let tail = stderr.clone();
        let stderr_done = Arc::new(AtomicBool::new(false));
        let done = stderr_done.clone();
        let threads = vec![
            std::thread::spawn(move || read_frames(BufReader::new(stdout), subscribers, tx)),
            std::thread::spawn(move || {
                for line in BufReader::new(stderr_pipe).lines() {
                    let Ok(line) = line else { break };
                    eprintln!("{line}");
                    let mut t = tail.lock().unwrap();
                    t.push_str(&line);
                    t.push('\n');
                    if t.len() > STDERR_TAIL {
                        let cut = t.len() - STDERR_TAIL / 2;
                        let cut = (cut..t.len()).find(|&i| t.is_char_boundary(i)).unwrap();
                        t.drain(..cut);
                    }
                }
                done.store(true, Ordering::Release);
            }),
        ];
        let mut bridge = Bridge {
            stdin: child
                .stdin
                .take()
                .map(|s| BufWriter::with_capacity(1 << 16, s)),
            child: Some(child),
            rx,
            pending: RefCell::new(VecDeque::new()),
            dead: RefCell::new(None),
            stderr,
            stderr_done,
            threads,
            zid: String::new(),
            publishers: cfg.publishers.len(),
            exe: cfg.exe.clone(),
        };
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let why = match bridge.rx.recv_timeout(left) {
                Ok(Event::Ready(zid)) => {
                    bridge.zid = zid;
                    return Ok(bridge);
                }
                Ok(Event::Sample(s)) => {
                    bridge.pending.borrow_mut().push_back(s);
                    continue;
                }
                Ok(Event::FlushAck) => continue,
                Ok(Event::Closed(e)) => e.unwrap_or_else(|| "it exited before it was ready".into()),
                Err(RecvTimeoutError::Timeout) => {
                    format!("no ready frame within {} s", READY_TIMEOUT.as_secs())
                }
                Err(RecvTimeoutError::Disconnected) => "its stdout reader ended".into(),
            };
            let status = bridge.stop(Duration::from_millis(500));
            bail!(
                "{} {}: {why}{status}\n{}",
                cfg.exe.display(),
                cfg.args().join(" "),
                bridge.stderr_tail()
            );
        }
    }

    /// The Zenoh id the bridge's session reported when ready.
    pub fn zenoh_id(&self) -> &str {
        &self.zid
    }

    /// The bridge's process id.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    /// What the bridge has written on stderr (its last 8 to 16 KiB).
    pub fn stderr_tail(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Sends one raw frame (any index). [`Bridge::publish`] and [`Bridge::flush`] are the
    /// checked forms; this one exists to test the bridge's own checks.
    pub fn send_raw(&mut self, index: u8, payload: &[u8]) -> Result<()> {
        let len = u32::try_from(payload.len() + 1).context("a frame over 4 GiB")?;
        let Some(w) = self.stdin.as_mut() else {
            bail!("the bridge's stdin is closed");
        };
        let res = w
            .write_all(&len.to_le_bytes())
            .and_then(|()| w.write_all(&[index]))
            .and_then(|()| w.write_all(payload))
            .and_then(|()| w.flush());
        res.map_err(|e| self.died(&format!("writing to it: {e}")))
    }

    fn died(&self, what: &str) -> anyhow::Error {
        if let Some(d) = self.dead.borrow().as_ref() {
            return anyhow!("the ROS 2 bridge is gone ({what}): {d}");
        }
        anyhow!(
            "the ROS 2 bridge {} failed ({what})\n{}",
            self.exe.display(),
            self.stderr_tail()
        )
    }

    /// Publishes CDR bytes (with their encapsulation header) on the `publisher`-th publisher.
    pub fn publish(&mut self, publisher: usize, cdr: &[u8]) -> Result<()> {
        if publisher >= self.publishers {
            bail!(
                "publisher index {publisher} out of range: the bridge has {}",
                self.publishers
            );
        }
        self.send_raw(publisher as u8, cdr)
    }

    /// Encodes `msg` and publishes it on the `publisher`-th publisher.
    pub fn publish_msg<M: Message>(&mut self, publisher: usize, msg: &M) -> Result<()> {
        let cdr = msg
            .encode()
            .map_err(|e| anyhow!("encoding {}: {e}", M::TYPE))?;
        self.publish(publisher, &cdr)
    }

    /// Waits until every earlier publication has been handed to Zenoh.
    pub fn flush(&mut self, timeout: Duration) -> Result<()> {
        self.send_raw(FLUSH, &[])?;
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_event(left)? {
                Some(Event::FlushAck) => return Ok(()),
                Some(Event::Sample(s)) => self.pending.borrow_mut().push_back(s),
                Some(_) => {}
                None => bail!("no flush ack from the ROS 2 bridge within {timeout:?}"),
            }
        }
    }

    /// One event, None on timeout, Err once the bridge is gone.
    fn next_event(&self, timeout: Duration) -> Result<Option<Event>> {
        if let Some(d) = self.dead.borrow().as_ref() {
            bail!("the ROS 2 bridge is gone: {d}");
        }
        match self.rx.recv_timeout(timeout) {
            Ok(Event::Closed(why)) => {
                // Let the stderr reader collect the bridge's last words (it exits at once).
                let end = Instant::now() + Duration::from_secs(1);
                while !self.stderr_done.load(Ordering::Acquire) && Instant::now() < end {
                    std::thread::sleep(Duration::from_millis(5));
                }
                let msg = format!(
                    "{}\n{}",
                    why.unwrap_or_else(|| "it exited (its stdout closed)".into()),
                    self.stderr_tail()
                );
                *self.dead.borrow_mut() = Some(msg.clone());
                bail!("the ROS 2 bridge is gone: {msg}")
            }
            Ok(e) => Ok(Some(e)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => {
                *self.dead.borrow_mut() = Some("its stdout reader ended".into());
                bail!("the ROS 2 bridge is gone: its stdout reader ended")
            }
        }
    }

    /// The next sample, waiting at most `timeout`; Ok(None) on timeout, Err if the bridge died.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<Received>> {
        if let Some(s) = self.pending.borrow_mut().pop_front() {
            return Ok(Some(s));
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_event(left)? {
                Some(Event::Sample(s)) => return Ok(Some(s)),
                Some(_) => {}
                None => return Ok(None),
            }
            if left.is_zero() {
                return Ok(None);
            }
        }
    }

    /// A sample if one is waiting.
    pub fn try_recv(&self) -> Result<Option<Received>> {
        self.recv_timeout(Duration::ZERO)
    }

    /// Closes stdin, waits up to `timeout` for the bridge to exit (killing it after that) and
    /// reports a non-zero exit.
    pub fn close(mut self, timeout: Duration) -> Result<()> {
        let status = self.stop(timeout);
        if status.is_empty() {
            Ok(())
        } else {
            bail!("the ROS 2 bridge{status}\n{}", self.stderr_tail())
        }
    }

    /// EOF, wait, kill: "" for a clean exit, else what happened.
    fn stop(&mut self, timeout: Duration) -> String {
        drop(self.stdin.take());
        let Some(mut child) = self.child.take() else {
            return String::new();
        };
        let deadline = Instant::now() + timeout;
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => break None,
            }
        };
        let msg = match status {
            Some(s) if s.success() => String::new(),
            Some(s) => format!(" exited with {s}"),
            None => {
                let _ = child.kill();
                let _ = child.wait();
                format!(" did not exit within {timeout:?} of EOF and was killed")
            }
        };
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        msg
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(2));
    }
}
