//! Command-line arguments: parsed by hand (no clap: the binary's build stays zenoh plus two
//! small crates), every error naming the flag and the value.

use crate::rmw;

pub const USAGE: &str = "\
usage: vista-zenoh [--mode peer|client|router] [--connect EP]... [--listen EP]... [--domain N]
                   [--pub NAME TYPE HASH]... [--sub NAME TYPE HASH]... [--node NAME]
                   [--namespace NS] [--id HEX] [--print-keys] [--attachment HEX]

A Zenoh session in rmw_zenoh's format (ROS 2 Jazzy), driven over stdin/stdout by the vista
crate (src/ros2/bridge.rs). EP is a TCP locator such as tcp/127.0.0.1:7447; nothing else is
ever bound or contacted (multicast and gossip scouting are off). NAME is a ROS topic (relative
names are put in --namespace), TYPE like geometry_msgs/msg/Twist, HASH its RIHS01 hash.

stdin:  frames [u32 LE len][u8 index][payload], len = 1 + payload length;
        index < 250: publish the CDR payload on the index-th --pub; 254: flush request.
stdout: same framing; index < 250: a sample of the index-th --sub; 255: ready (payload: the
        Zenoh id); 254: flush ack. EOF on stdin closes the session and exits 0.
--print-keys prints the key expressions and liveliness tokens as JSON and exits (needs --id).
--attachment HEX decodes an rmw_zenoh attachment, prints it and its re-encoding as JSON, exits.
";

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

/// One `--pub` or `--sub`, resolved and checked.
#[derive(Debug, Clone)]
pub struct Topic {
    /// Fully qualified ROS name.
    pub name: String,
    /// `pkg::msg::dds_::Type_`.
    pub dds_type: String,
    pub hash: String,
}

#[derive(Debug)]
pub struct Args {
    pub mode: Mode,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub domain: u32,
    pub pubs: Vec<Topic>,
    pub subs: Vec<Topic>,
    pub node: String,
    pub namespace: String,
    pub id: Option<String>,
    pub print_keys: bool,
    /// `--attachment HEX`: bytes to decode and print.
    pub attachment: Option<Vec<u8>>,
}

/// Most `--pub` / `--sub`: indices 250..=255 are control frames.
pub const MAX_TOPICS: usize = 250;

/// Accepts `tcp/<host>:<port>` only.
pub fn check_endpoint(flag: &str, ep: &str) -> Result<(), String> {
    let bad = |why: &str| Err(format!("{flag} {ep:?}: {why}"));
    let Some(addr) = ep.strip_prefix("tcp/") else {
        return bad("only TCP endpoints are supported (`tcp/<host>:<port>`)");
    };
    if addr.contains(['?', '#', '/']) {
        return bad("endpoint options are not supported, give `tcp/<host>:<port>`");
    }
    let Some((host, port)) = addr.rsplit_once(':') else {
        return bad("no port (`tcp/<host>:<port>`)");
    };
    if host.is_empty() || port.parse::<u16>().is_err() {
        return bad("not `tcp/<host>:<port>` with a port number 0..65535");
    }
    if let Err(e) = ep.parse::<zenoh::config::EndPoint>() {
        return bad(&e.to_string());
    }
    Ok(())
}

fn value<'a>(it: &mut impl Iterator<Item = &'a String>, flag: &str) -> Result<&'a str, String> {
    match it.next() {
        Some(v) if !v.starts_with("--") => Ok(v),
        _ => Err(format!("{flag} needs a value (see --help)")),
    }
}

pub fn parse(argv: &[String]) -> Result<Option<Args>, String> {
    let mut mode = Mode::Client;
    let (mut connect, mut listen) = (vec![], vec![]);
    let mut domain = 0u32;
    let (mut pubs_raw, mut subs_raw) = (vec![], vec![]);
    let mut node = "vista".to_owned();
    let mut ns = "/".to_owned();
    let mut id = None;
    let mut print_keys = false;
    let mut attachment = None;
    let mut it = argv.iter();
    while let Some(flag) = it.next() {
        match flag.as_str() {
            "-h" | "--help" => return Ok(None),
            "--mode" => {
                mode = match value(&mut it, flag)? {
                    "peer" => Mode::Peer,
                    "client" => Mode::Client,
                    "router" => Mode::Router,
                    m => return Err(format!("--mode {m:?}: expected peer, client or router")),
                }
            }
            "--connect" | "--listen" => {
                let ep = value(&mut it, flag)?;
                check_endpoint(flag, ep)?;
                if flag == "--connect" {
                    &mut connect
                } else {
                    &mut listen
                }
                .push(ep.to_owned());
            }
            "--domain" => {
                let v = value(&mut it, flag)?;
                domain =
                    v.parse().ok().filter(|d| *d <= 232).ok_or_else(|| {
                        format!("--domain {v:?}: expected a ROS domain id 0..232")
                    })?;
            }
            "--pub" | "--sub" => {
                let t = (
                    value(&mut it, flag)?,
                    value(&mut it, flag)?,
                    value(&mut it, flag)?,
                );
                if flag == "--pub" {
                    &mut pubs_raw
                } else {
                    &mut subs_raw
                }
                .push(t);
            }
            "--node" => node = value(&mut it, flag)?.to_owned(),
            "--namespace" => ns = value(&mut it, flag)?.to_owned(),
            "--id" => {
                let v = value(&mut it, flag)?;
                v.parse::<zenoh::config::ZenohId>().map_err(|e| {
                    format!("--id {v:?}: not a Zenoh id (1 to 16 bytes in hex): {e}")
                })?;
                id = Some(v.to_owned());
            }
            "--print-keys" => print_keys = true,
            "--attachment" => {
                let v = value(&mut it, flag)?;
                let bytes = (0..v.len() / 2)
                    .map(|i| {
                        v.get(2 * i..2 * i + 2)
                            .and_then(|h| u8::from_str_radix(h, 16).ok())
                    })
                    .collect::<Option<Vec<u8>>>()
                    .filter(|_| v.len() % 2 == 0)
                    .ok_or_else(|| format!("--attachment {v:?}: not hex bytes"))?;
                attachment = Some(bytes);
            }
            f => return Err(format!("unknown argument {f:?} (see --help)")),
        }
    }
    rmw::node_name(&node).map_err(|e| format!("--node: {e}"))?;
    let namespace = rmw::namespace(&ns).map_err(|e| format!("--namespace: {e}"))?;
    let resolve = |flag: &str, raw: Vec<(&str, &str, &str)>| -> Result<Vec<Topic>, String> {
        if raw.len() > MAX_TOPICS {
            return Err(format!("at most {MAX_TOPICS} {flag} are supported"));
        }
        raw.into_iter()
            .map(|(name, ty, hash)| {
                let err = |e: String| format!("{flag} {name} {ty} {hash}: {e}");
                rmw::check_hash(hash).map_err(err)?;
                Ok(Topic {
                    name: rmw::resolve_topic(name, &namespace, &node).map_err(err)?,
                    dds_type: rmw::dds_type(ty).map_err(err)?,
                    hash: hash.to_owned(),
                })
            })
            .collect()
    };
    let pubs = resolve("--pub", pubs_raw)?;
    let subs = resolve("--sub", subs_raw)?;
    if attachment.is_some() || print_keys {
        // Offline commands: no session, so no endpoint is needed.
    } else {
        check_mode(mode, &connect, &listen, pubs.len() + subs.len())?;
    }
    if print_keys && id.is_none() {
        return Err("--print-keys needs --id (the Zenoh id the tokens contain)".into());
    }
    Ok(Some(Args {
        mode,
        connect,
        listen,
        domain,
        pubs,
        subs,
        node,
        namespace,
        id,
        print_keys,
        attachment,
    }))
}

fn check_mode(
    mode: Mode,
    connect: &[String],
    listen: &[String],
    topics: usize,
) -> Result<(), String> {
    match mode {
        Mode::Router if topics > 0 => Err("--mode router takes no --pub or --sub".into()),
        Mode::Router if listen.is_empty() => Err("--mode router needs --listen".into()),
        Mode::Client if connect.is_empty() => {
            Err("--mode client needs --connect (e.g. tcp/127.0.0.1:7447)".into())
        }
        Mode::Peer if connect.is_empty() && listen.is_empty() => {
            Err("--mode peer needs --connect or --listen".into())
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Result<Option<Args>, String> {
        parse(&s.split_whitespace().map(String::from).collect::<Vec<_>>())
    }

    #[test]
    fn endpoints() {
        assert!(check_endpoint("--connect", "tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("--connect", "tcp/[::1]:7447").is_ok());
        assert!(check_endpoint("--connect", "tcp/localhost:7447").is_ok());
        let e = check_endpoint("--connect", "udp/127.0.0.1:7447").unwrap_err();
        assert!(
            e.contains("--connect") && e.contains("udp/127.0.0.1:7447"),
            "{e}"
        );
        assert!(check_endpoint("--listen", "tcp/127.0.0.1").is_err());
        assert!(check_endpoint("--listen", "tcp/127.0.0.1:99999").is_err());
        assert!(check_endpoint("--listen", "tcp/127.0.0.1:1#iface=lo").is_err());
    }

    #[test]
    fn flags() {
        let h = "RIHS01_".to_owned() + &"a".repeat(64);
        let a = args(&format!(
            "--connect tcp/127.0.0.1:1 --namespace r1 --pub cmd_vel geometry_msgs/msg/Twist {h}"
        ))
        .unwrap()
        .unwrap();
        assert_eq!(a.pubs[0].name, "/r1/cmd_vel");
        assert_eq!(a.pubs[0].dds_type, "geometry_msgs::msg::dds_::Twist_");
        assert!(args("--mode router").unwrap_err().contains("--listen"));
        assert!(args("--mode client").unwrap_err().contains("--connect"));
        assert!(args("--domain 300 --connect tcp/a:1")
            .unwrap_err()
            .contains("--domain"));
        assert!(
            args("--pub /x std_msgs/msg/Bool RIHS01_00 --connect tcp/a:1")
                .unwrap_err()
                .contains("--pub /x")
        );
    }
}
