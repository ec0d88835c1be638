//! `vista-zenoh`: the ROS 2 transport of the vista navigation node, a Zenoh session that speaks
//! rmw_zenoh's key expressions, attachments and liveliness tokens ([`rmw`]), driven over its
//! stdin and stdout by `vista::ros2::bridge` (framing in [`pipe`], flags in [`cli`]).
//!
//! It is a separate Cargo package with its own `Cargo.lock` because zenoh turns on features of
//! crates that Burn also uses; the main crate never links it.
//!
//! Network: only the `--connect` and `--listen` endpoints (TCP) are used. Multicast and gossip
//! scouting are off, so a session learns of no other address. Client mode is the default: with
//! scouting off, peers that only reach each other through a router received nothing in our
//! trials (zenoh 1.10.2), while clients are always routed by the router they connect to
//! (`rmw_zenohd` on a robot, or `vista-zenoh --mode router`).
//!
//! SIGINT, SIGTERM and SIGHUP are ignored, so that on Ctrl-C (or a group-wide signal) the parent node can still publish a final zero Twist;
//! the bridge ends on EOF on stdin, which also comes when the parent dies.

mod cli;
mod pipe;
mod rmw;

use std::io::{self, BufReader};
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use zenoh::qos::CongestionControl;
use zenoh::Wait;

use cli::{Args, Mode};
use pipe::{FLUSH, READY};

/// Samples waiting for the parent to read stdout; past this, new ones are dropped (the
/// subscriptions are keep-last, best effort: a slow reader wants the newest image, not a
/// backlog).
const OUT_QUEUE: usize = 64;

/// How long a client or peer tries its `--connect` endpoints before giving up.
const CONNECT_TIMEOUT_MS: u64 = 5000;

fn main() -> ExitCode {
    // SAFETY: setting signal dispositions to SIG_IGN before any thread exists. SIGTERM and
    // SIGHUP too: a service manager or a closed terminal signals the whole group, and the parent
    // must still get its final zero Twist out; the bridge ends when its stdin closes.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::signal(libc::SIGTERM, libc::SIG_IGN);
        libc::signal(libc::SIGHUP, libc::SIG_IGN);
    }
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let args = match cli::parse(&argv) {
        Ok(Some(a)) => a,
        Ok(None) => {
            print!("{}", cli::USAGE);
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("vista-zenoh: {e}");
            return ExitCode::from(2);
        }
    };
    let result = if let Some(bytes) = &args.attachment {
        print_attachment(bytes)
    } else if args.print_keys {
        let zid: zenoh::config::ZenohId = args.id.as_deref().unwrap().parse().unwrap();
        println!("{}", Graph::new(&args, &zid.to_string()).json(&args));
        Ok(())
    } else {
        run(&args)
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vista-zenoh: {e}");
            ExitCode::from(1)
        }
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|b| format!("{b:02x}")).collect()
}

/// `--attachment HEX`: the decoded fields and our encoding of them, as JSON.
fn print_attachment(bytes: &[u8]) -> Result<(), String> {
    let a = rmw::Attachment::decode(bytes).map_err(|e| format!("--attachment: {e}"))?;
    println!(
        r#"{{"sequence_number":{},"source_timestamp":{},"source_gid":"{}","encoded":"{}"}}"#,
        a.sequence_number,
        a.source_timestamp,
        hex(&a.source_gid),
        hex(&a.encode())
    );
    Ok(())
}

/// One publisher or subscription as rmw_zenoh names it.
struct Entity {
    topic: cli::Topic,
    key: String,
    token: String,
    gid: [u8; 16],
}

/// The node and its entities. Entity ids: the node is 0, publishers 1.., then subscriptions.
struct Graph {
    zid: String,
    node_token: String,
    pubs: Vec<Entity>,
    subs: Vec<Entity>,
}

impl Graph {
    fn new(a: &Args, zid: &str) -> Graph {
        let token = |id: u64, kind, t: Option<(&cli::Topic, &rmw::Qos)>| {
            rmw::liveliness_token(
                a.domain,
                zid,
                0,
                id,
                kind,
                &a.namespace,
                &a.node,
                t.map(|(t, q)| (t.name.as_str(), t.dds_type.as_str(), t.hash.as_str(), q)),
            )
        };
        let entity = |id: usize, kind, t: &cli::Topic, q| {
            let token = token(id as u64, kind, Some((t, q)));
            Entity {
                topic: t.clone(),
                key: rmw::data_key(a.domain, &t.name, &t.dds_type, &t.hash),
                gid: rmw::gid(&token),
                token,
            }
        };
        let np = a.pubs.len();
        Graph {
            zid: zid.to_owned(),
            node_token: token(0, rmw::Kind::Node, None),
            pubs: (a.pubs.iter().enumerate())
                .map(|(i, t)| entity(1 + i, rmw::Kind::Publisher, t, &rmw::PUBLISHER_QOS))
                .collect(),
            subs: (a.subs.iter().enumerate())
                .map(|(i, t)| {
                    entity(
                        1 + np + i,
                        rmw::Kind::Subscription,
                        t,
                        &rmw::SUBSCRIPTION_QOS,
                    )
                })
                .collect(),
        }
    }

    /// `--print-keys`: what would be declared, as one JSON object.
    fn json(&self, a: &Args) -> String {
        let list = |es: &[Entity]| {
            es.iter()
                .map(|e| {
                    format!(
                        r#"{{"topic":"{}","type":"{}","hash":"{}","key":"{}","token":"{}","gid":"{}"}}"#,
                        e.topic.name,
                        e.topic.dds_type,
                        e.topic.hash,
                        e.key,
                        e.token,
                        hex(&e.gid)
                    )
                })
                .collect::<Vec<_>>()
                .join(",")
        };
        // Every string here was checked to hold only [A-Za-z0-9_/%:,@.] characters.
        format!(
            r#"{{"zid":"{}","domain":{},"namespace":"{}","node":"{}","node_token":"{}","publishers":[{}],"subscribers":[{}]}}"#,
            self.zid,
            a.domain,
            a.namespace,
            a.node,
            self.node_token,
            list(&self.pubs),
            list(&self.subs)
        )
    }
}

fn config(a: &Args) -> Result<zenoh::Config, String> {
    let list = |v: &[String]| {
        let q: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", q.join(","))
    };
    let connect_opts = match a.mode {
        Mode::Router => String::new(),
        _ => format!(", timeout_ms: {CONNECT_TIMEOUT_MS}, exit_on_failure: true"),
    };
    let id = match &a.id {
        Some(id) => format!("id: {id:?},"),
        None => String::new(),
    };
    let json = format!(
        "{{ {id} mode: {:?}, connect: {{ endpoints: {}{connect_opts} }}, \
         listen: {{ endpoints: {} }}, \
         scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}",
        a.mode.as_str(),
        list(&a.connect),
        list(&a.listen)
    );
    zenoh::Config::from_json5(&json).map_err(|e| format!("zenoh configuration {json}: {e}"))
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

fn run(a: &Args) -> Result<(), String> {
    let eps = [a.connect.as_slice(), a.listen.as_slice()]
        .concat()
        .join(", ");
    let session = zenoh::open(config(a)?).wait().map_err(|e| {
        format!(
            "cannot open a zenoh {} session on {eps}: {e}",
            a.mode.as_str()
        )
    })?;
    let zid = session.zid().to_string();
    let graph = Graph::new(a, &zid);
    let declare_err =
        |what: &str, key: &str, e: zenoh::Error| format!("declaring {what} {key}: {e}");

    let (tx, rx) = sync_channel::<(u8, Vec<u8>)>(OUT_QUEUE);
    let writer = std::thread::spawn(move || pipe::write_frames(rx));

    let mut tokens = Vec::new();
    if a.mode != Mode::Router {
        let lv = session.liveliness();
        let t = &graph.node_token;
        tokens.push(
            lv.declare_token(t)
                .wait()
                .map_err(|e| declare_err("token", t, e))?,
        );
    }
    let mut publishers = Vec::new();
    for e in &graph.pubs {
        // Sensor streams may drop under congestion (the next frame replaces them); commands
        // block instead, so a final zero Twist is never the sample that gets dropped.
        let congestion = if e.topic.dds_type.starts_with("sensor_msgs::") {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        };
        let p = session
            .declare_publisher(e.key.clone())
            .congestion_control(congestion)
            .wait()
            .map_err(|err| declare_err("publisher", &e.key, err))?;
        publishers.push((p, 1i64));
        let t = session.liveliness().declare_token(&e.token).wait();
        tokens.push(t.map_err(|err| declare_err("token", &e.token, err))?);
    }
    let mut subscribers = Vec::new();
    for (i, e) in graph.subs.iter().enumerate() {
        let cb = on_sample(i as u8, e.topic.name.clone(), tx.clone());
        let s = session
            .declare_subscriber(e.key.clone())
            .callback(cb)
            .wait()
            .map_err(|err| declare_err("subscriber", &e.key, err))?;
        subscribers.push(s);
        let t = session.liveliness().declare_token(&e.token).wait();
        tokens.push(t.map_err(|err| declare_err("token", &e.token, err))?);
    }
    for e in graph.pubs.iter().chain(&graph.subs) {
        eprintln!("vista-zenoh: {} on {}", e.topic.name, e.key);
    }
    eprintln!(
        "vista-zenoh: {} session {zid} on {eps}, ready",
        a.mode.as_str()
    );
    let _ = tx.send((READY, zid.into_bytes()));

    let result = serve(&mut publishers, &graph, &tx);

    for t in tokens {
        let _ = t.undeclare().wait();
    }
    for s in subscribers {
        let _ = s.undeclare().wait();
    }
    for (p, _) in publishers {
        let _ = p.undeclare().wait();
    }
    let _ = session.close().wait();
    drop(tx);
    let _ = writer.join();
    result
}

/// Reads stdin frames until EOF: publications and flush requests.
fn serve(
    publishers: &mut [(zenoh::pubsub::Publisher<'static>, i64)],
    graph: &Graph,
    tx: &SyncSender<(u8, Vec<u8>)>,
) -> Result<(), String> {
    let mut stdin = BufReader::with_capacity(1 << 16, io::stdin().lock());
    while let Some((index, payload)) = pipe::read_frame(&mut stdin)? {
        match index {
            FLUSH => {
                if !payload.is_empty() {
                    return Err(format!(
                        "stdin: flush frame (index 254) with a {}-byte payload",
                        payload.len()
                    ));
                }
                // Every earlier put has returned, i.e. was handed to zenoh.
                if tx.send((FLUSH, Vec::new())).is_err() {
                    return Err("stdout closed".into());
                }
            }
            i if (i as usize) < publishers.len() => {
                let (p, seq) = &mut publishers[i as usize];
                let att = rmw::Attachment {
                    sequence_number: *seq,
                    source_timestamp: now_ns(),
                    source_gid: graph.pubs[i as usize].gid,
                };
                *seq += 1;
                if let Err(e) = p.put(payload).attachment(att.encode()).wait() {
                    eprintln!(
                        "vista-zenoh: publishing on {}: {e}",
                        graph.pubs[i as usize].key
                    );
                }
            }
            i => {
                return Err(format!(
                    "stdin: frame index {i} out of range: {} --pub given (0..{}), 254 = flush",
                    publishers.len(),
                    publishers.len()
                ))
            }
        }
    }
    Ok(())
}

/// The callback of subscription `index`: checks the attachment (a malformed one is logged, the
/// sample still delivered) and queues the payload for stdout.
fn on_sample(
    index: u8,
    topic: String,
    tx: SyncSender<(u8, Vec<u8>)>,
) -> impl Fn(zenoh::sample::Sample) + Send + Sync + 'static {
    let bad = Arc::new(AtomicU64::new(0));
    let dropped = Arc::new(AtomicU64::new(0));
    let sometimes = |n: u64| n < 3 || n.is_power_of_two();
    move |sample| {
        let problem = match sample.attachment() {
            None => Some("no attachment".to_owned()),
            Some(b) => rmw::Attachment::decode(&b.to_bytes()).err(),
        };
        if let Some(p) = problem {
            let n = bad.fetch_add(1, Ordering::Relaxed);
            if sometimes(n) {
                eprintln!(
                    "vista-zenoh: {topic}: malformed rmw_zenoh attachment ({p}); {} so far",
                    n + 1
                );
            }
        }
        match tx.try_send((index, sample.payload().to_bytes().into_owned())) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                let n = dropped.fetch_add(1, Ordering::Relaxed);
                if sometimes(n) {
                    eprintln!(
                        "vista-zenoh: {topic}: reader is behind, dropped {} samples so far",
                        n + 1
                    );
                }
            }
        }
    }
}
