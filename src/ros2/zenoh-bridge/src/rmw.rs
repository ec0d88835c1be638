//! rmw_zenoh's naming and metadata, as rmw_zenoh_cpp of ROS 2 Jazzy (0.2.x, on Zenoh 1.x) writes
//! them, so that a real ROS 2 graph on rmw_zenoh sees this process as a node:
//!
//! - the **data key** of a topic: `<domain>/<topic without its leading and trailing slash>/
//!   <pkg>::msg::dds_::<Type>_/<RIHS01 hash>`; slashes inside a nested topic stay slashes
//!   (`0/topoplan/reached_goal/std_msgs::msg::dds_::Bool_/RIHS01_…`);
//! - the **liveliness token** of each entity, which `ros2 node list` / `ros2 topic list` read:
//!   `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>`,
//!   then for a publisher or subscription `/<topic>/<type>/<hash>/<qos>`, every name with its
//!   `/` replaced by `%` (so the root namespace and the default enclave are both `%`);
//! - the **QoS string**: `rel:dur:hist,depth:deadline s,ns:lifespan s,ns:liveliness,lease s,ns`,
//!   each field the number of the rmw enum, left empty where it equals rmw_zenoh's default
//!   (reliable, volatile, keep-last 42, infinite durations, automatic liveliness);
//! - the **attachment** every publication carries (a subscriber drops samples without one):
//!   Zenoh's `ext` serialization of `(i64 sequence number, i64 source timestamp in ns,
//!   [u8; 16] source GID)`: two little-endian `i64`, then the array as a sequence, i.e. its
//!   LEB128 length (`0x10`) and the 16 bytes; 33 bytes in all;
//! - the **GID** of an entity: XXH3-128 of its liveliness token, low 64 bits then high 64
//!   bits, each little-endian.
//!
//! Read from rmw_zenoh_cpp's `liveliness_utils.cpp`, `attachment_helpers.cpp`, `qos.cpp`,
//! `rmw_publisher_data.cpp` and `rmw_subscription_data.cpp`. Older formats differ: before
//! Zenoh 1.0 (early 2024 snapshots), the attachment was a string map (`sequence_number`, …)
//! and tokens had neither node/entity ids, enclave nor type hash; rolling (2025) may append an
//! optional 4th attachment field, which Jazzy's reader ignores and ours skips.

use std::fmt::Write as _;

/// Entity kinds and their token tags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Node,
    Publisher,
    Subscription,
}

impl Kind {
    fn tag(self) -> &'static str {
        match self {
            Kind::Node => "NN",
            Kind::Publisher => "MP",
            Kind::Subscription => "MS",
        }
    }
}

/// A QoS profile, in rmw's enum numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// 1 reliable, 2 best effort.
    pub reliability: u8,
    /// 1 transient local, 2 volatile.
    pub durability: u8,
    /// 1 keep last, 2 keep all.
    pub history: u8,
    pub depth: u32,
}

/// What we declare for publishers: rclcpp's default `QoS(10)` (reliable, volatile, keep last 10).
pub const PUBLISHER_QOS: Qos = Qos {
    reliability: 1,
    durability: 2,
    history: 1,
    depth: 10,
};

/// What we declare for subscriptions: rclcpp's `SensorDataQoS` (best effort, volatile, keep
/// last 5), the profile of camera and odometry drivers.
pub const SUBSCRIPTION_QOS: Qos = Qos {
    reliability: 2,
    durability: 2,
    history: 1,
    depth: 5,
};

/// rmw_zenoh's defaults (`qos.cpp`): fields equal to these are written empty.
const DEFAULT_QOS: Qos = Qos {
    reliability: 1,
    durability: 2,
    history: 1,
    depth: 42,
};

/// The QoS part of a liveliness token. Deadline, lifespan and liveliness are always rmw_zenoh's
/// defaults here (infinite, automatic), so their fields are empty.
pub fn qos_string(q: &Qos) -> String {
    let field = |v: u32, d: u32| if v == d { String::new() } else { v.to_string() };
    format!(
        "{}:{}:{},{}:,:,:,,",
        field(q.reliability.into(), DEFAULT_QOS.reliability.into()),
        field(q.durability.into(), DEFAULT_QOS.durability.into()),
        field(q.history.into(), DEFAULT_QOS.history.into()),
        field(q.depth, DEFAULT_QOS.depth),
    )
}

/// `/` → `%`, as rmw_zenoh mangles names inside a token.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// `pkg/msg/Type` → `pkg::msg::dds_::Type_`.
pub fn dds_type(ros_type: &str) -> Result<String, String> {
    let parts: Vec<&str> = ros_type.split('/').collect();
    let ok = parts.len() == 3
        && parts[1] == "msg"
        && [parts[0], parts[2]]
            .iter()
            .all(|p| !p.is_empty() && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'));
    if !ok {
        return Err(format!(
            "type {ros_type:?} is not of the form `package/msg/Type`"
        ));
    }
    Ok(format!("{}::msg::dds_::{}_", parts[0], parts[2]))
}

/// Checks a `RIHS01_<64 hex digits>` type hash.
pub fn check_hash(hash: &str) -> Result<(), String> {
    match hash.strip_prefix("RIHS01_") {
        Some(h) if h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()) => Ok(()),
        _ => Err(format!(
            "type hash {hash:?} is not `RIHS01_` followed by 64 hex digits"
        )),
    }
}

fn check_tokens(name: &str, what: &str) -> Result<(), String> {
    let bad = |why: &str| Err(format!("{what} {name:?}: {why}"));
    for tok in name.split('/').filter(|t| !t.is_empty()) {
        if !tok.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("only letters, digits, `_` and `/` are allowed");
        }
        if tok.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("a name component may not start with a digit");
        }
    }
    if name.contains("//") {
        return bad("`//` is not allowed");
    }
    Ok(())
}

/// A node namespace made absolute (`robot1` → `/robot1`), checked, without a trailing slash
/// (the root namespace is `/`).
pub fn namespace(ns: &str) -> Result<String, String> {
    let ns = if ns.starts_with('/') {
        ns.to_owned()
    } else {
        format!("/{ns}")
    };
    let ns = if ns.len() > 1 {
        ns.trim_end_matches('/').to_owned()
    } else {
        ns
    };
    check_tokens(&ns, "namespace")?;
    Ok(ns)
}

/// A node name: letters, digits and `_`, not starting with a digit.
pub fn node_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.contains('/') {
        return Err(format!(
            "node name {name:?}: must be non-empty, without `/`"
        ));
    }
    check_tokens(name, "node name")
}

/// The fully qualified topic name, resolved the ROS way: `/x` stays, `x` becomes `<ns>/x`,
/// `~/x` (or `~`) becomes `<ns>/<node>/x`.
pub fn resolve_topic(name: &str, ns: &str, node: &str) -> Result<String, String> {
    let base = |ns: &str| {
        if ns == "/" {
            String::new()
        } else {
            ns.to_owned()
        }
    };
    let full = if name.starts_with('/') {
        name.to_owned()
    } else if name == "~" {
        format!("{}/{node}", base(ns))
    } else if let Some(rest) = name.strip_prefix("~/") {
        format!("{}/{node}/{rest}", base(ns))
    } else {
        format!("{}/{name}", base(ns))
    };
    if full == "/" || full.ends_with('/') || name.is_empty() {
        return Err(format!(
            "topic {name:?}: must be non-empty, without a trailing `/`"
        ));
    }
    check_tokens(&full, "topic")?;
    Ok(full)
}

/// The key a topic's samples are put on: `<domain>/<topic without slashes at its ends>/<dds
/// type>/<hash>`.
pub fn data_key(domain: u32, topic: &str, dds_type: &str, hash: &str) -> String {
    format!("{domain}/{}/{dds_type}/{hash}", topic.trim_matches('/'))
}

/// A liveliness token (see the module doc). `topic` is (fully qualified name, DDS type, hash,
/// QoS) for publishers and subscriptions, None for the node.
#[allow(clippy::too_many_arguments)]
pub fn liveliness_token(
    domain: u32,
    zid: &str,
    node_id: u64,
    entity_id: u64,
    kind: Kind,
    namespace: &str,
    node: &str,
    topic: Option<(&str, &str, &str, &Qos)>,
) -> String {
    // The default enclave, "/", as rcl gives it to a context without security.
    let mut s = format!(
        "@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{}/{}/{}/{}",
        kind.tag(),
        mangle("/"),
        mangle(namespace),
        mangle(node)
    );
    if let Some((name, ty, hash, qos)) = topic {
        let _ = write!(
            s,
            "/{}/{}/{}/{}",
            mangle(name),
            mangle(ty),
            mangle(hash),
            qos_string(qos)
        );
    }
    s
}

/// An entity's GID: XXH3-128 of its liveliness token, low then high half, little-endian.
pub fn gid(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// The metadata every rmw_zenoh publication carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    pub source_timestamp: i64,
    pub source_gid: [u8; 16],
}

impl Attachment {
    /// Zenoh `ext` serialization, as `zenoh::ext::Serializer` writes it for rmw_zenoh.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(33);
        b.extend(self.sequence_number.to_le_bytes());
        b.extend(self.source_timestamp.to_le_bytes());
        b.push(16); // LEB128 length of the GID sequence
        b.extend(self.source_gid);
        b
    }

    /// The inverse of [`Attachment::encode`]; trailing fields of newer rmw_zenoh versions are
    /// ignored.
    pub fn decode(b: &[u8]) -> Result<Attachment, String> {
        if b.len() < 33 {
            return Err(format!("{} bytes, rmw_zenoh's has at least 33", b.len()));
        }
        if b[16] != 16 {
            return Err(format!("source GID length byte is {}, expected 16", b[16]));
        }
        let i64_at = |i: usize| i64::from_le_bytes(b[i..i + 8].try_into().unwrap());
        Ok(Attachment {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            source_gid: b[17..33].try_into().unwrap(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(namespace("/").unwrap(), "/");
        assert_eq!(namespace("robot1/").unwrap(), "/robot1");
        assert_eq!(resolve_topic("cmd_vel", "/", "n").unwrap(), "/cmd_vel");
        assert_eq!(resolve_topic("cmd_vel", "/r1", "n").unwrap(), "/r1/cmd_vel");
        assert_eq!(resolve_topic("~/x", "/r1", "n").unwrap(), "/r1/n/x");
        assert_eq!(resolve_topic("/a/b", "/r1", "n").unwrap(), "/a/b");
        assert!(resolve_topic("/a//b", "/", "n").is_err());
        assert!(resolve_topic("/a/", "/", "n").is_err());
        assert!(resolve_topic("/1a", "/", "n").is_err());
        assert_eq!(
            dds_type("std_msgs/msg/Bool").unwrap(),
            "std_msgs::msg::dds_::Bool_"
        );
        assert!(dds_type("std_msgs/srv/Bool").is_err());
    }

    #[test]
    fn qos() {
        assert_eq!(qos_string(&PUBLISHER_QOS), "::,10:,:,:,,");
        assert_eq!(qos_string(&SUBSCRIPTION_QOS), "2::,5:,:,:,,");
        assert_eq!(qos_string(&DEFAULT_QOS), "::,:,:,:,,");
    }

    #[test]
    fn attachment_round_trip() {
        let a = Attachment {
            sequence_number: 7,
            source_timestamp: -3,
            source_gid: [9; 16],
        };
        let b = a.encode();
        assert_eq!(b.len(), 33);
        assert_eq!(Attachment::decode(&b).unwrap(), a);
        assert!(Attachment::decode(&b[..32]).is_err());
    }
}
