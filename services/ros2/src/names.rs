//! rmw_zenoh's names: the data key expression of a topic, the liveliness tokens of a node
//! and of a publisher, the QoS string inside a token, and the GID of an entity.
//!
//! Every rule follows rmw_zenoh_cpp (Jazzy and later): `docs/design.md` at ros2/rmw_zenoh
//! commit `2feea92b2e423b74ae2a4c0171c56ac851db45af` ("Topic and Service name mapping to
//! Zenoh key expressions", "Graph Cache") and `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`
//! at commit `3411fdec149fe0c932f24d4d79ef908eb81d7482` (`TopicInfo::TopicInfo`,
//! `Entity::Entity`, `qos_to_keyexpr`, `mangle_name`), with the defaults of
//! `rmw_zenoh_cpp/src/detail/qos.cpp` (`QoS::QoS`).

use std::fmt::Write as _;

/// The hermetic admin space every rmw_zenoh liveliness token lives in.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// Why a name cannot be mapped.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// A ROS type name is not `<package>/msg/<Type>`.
    #[error("`{0}` is not a ROS message type name (<package>/msg/<Type>)")]
    NotAMessageType(String),
    /// A topic or node name is empty or holds a character zenoh reserves in key
    /// expressions.
    #[error("`{0}` cannot be part of a key expression")]
    BadName(String),
}

/// The DDS type name that rmw_zenoh puts in keys and tokens: `tf2_msgs/msg/TFMessage`
/// becomes `tf2_msgs::msg::dds_::TFMessage_` (rosidl's CDR type support name, which
/// rmw_zenoh's `MessageTypeSupport::get_name` returns).
pub fn dds_type_name(ros_type: &str) -> Result<String, NameError> {
    let mut parts = ros_type.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(package), Some("msg"), Some(name), None) if is_plain(package) && is_plain(name) => {
            Ok(format!("{package}::msg::dds_::{name}_"))
        }
        _ => Err(NameError::NotAMessageType(ros_type.to_owned())),
    }
}

fn is_plain(s: &str) -> bool {
    !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A name usable in a key expression: non-empty chunks, none of zenoh's reserved
/// characters (`*`, `$`, `?`, `#`) and no `%` (the token's replacement for `/`).
fn check_name(name: &str) -> Result<(), NameError> {
    let ok = !name.is_empty()
        && !name.contains("//")
        && name
            .chars()
            .all(|c| c.is_ascii_graphic() && !matches!(c, '*' | '$' | '?' | '#' | '%'));
    if ok {
        Ok(())
    } else {
        Err(NameError::BadName(name.to_owned()))
    }
}

/// The data key expression `<domain_id>/<topic>/<dds type>/<type hash>`, the topic's
/// leading and trailing `/` stripped (`TopicInfo::TopicInfo`, `strip_slashes`):
/// `/tf_static` in domain 0 is
/// `0/tf_static/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369…`.
pub fn topic_key_expr(
    domain_id: u32,
    topic: &str,
    dds_type: &str,
    type_hash: &str,
) -> Result<String, NameError> {
    check_name(topic)?;
    let stripped = topic.strip_prefix('/').unwrap_or(topic);
    let stripped = stripped.strip_suffix('/').unwrap_or(stripped);
    if stripped.is_empty() {
        return Err(NameError::BadName(topic.to_owned()));
    }
    Ok(format!("{domain_id}/{stripped}/{dds_type}/{type_hash}"))
}

/// Each `/` replaced by `%` (`mangle_name`): a name keeps one key-expression chunk.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// ROS 2 reliability (`rmw_qos_reliability_policy_e`; the numbers are the enum's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// `RMW_QOS_POLICY_RELIABILITY_RELIABLE` = 1, rmw_zenoh's default.
    Reliable = 1,
    /// `RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT` = 2.
    BestEffort = 2,
}

/// ROS 2 durability (`rmw_qos_durability_policy_e`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// `RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL` = 1: late joiners get the history.
    TransientLocal = 1,
    /// `RMW_QOS_POLICY_DURABILITY_VOLATILE` = 2, rmw_zenoh's default.
    Volatile = 2,
}

/// The QoS of a publisher, as far as boresight sets it: history KEEP_LAST (rmw_zenoh's
/// default) with a depth; deadline, lifespan and liveliness at rmw_zenoh's defaults
/// (infinite, infinite, AUTOMATIC with an infinite lease).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// Durability.
    pub durability: Durability,
    /// KEEP_LAST depth (also the publisher cache's size when TRANSIENT_LOCAL).
    pub depth: u32,
}

impl Qos {
    /// `/tf_static` as tf2_ros's `StaticBroadcasterQoS` sets it: RELIABLE,
    /// TRANSIENT_LOCAL, KEEP_LAST 1.
    pub const TF_STATIC: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::TransientLocal,
        depth: 1,
    };
    /// `/diagnostics`: RELIABLE, VOLATILE, KEEP_LAST 1 (diagnostic_updater's depth).
    pub const DIAGNOSTICS: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::Volatile,
        depth: 1,
    };
}

/// rmw_zenoh's default depth (`RMW_ZENOH_DEFAULT_HISTORY_DEPTH`).
const DEFAULT_DEPTH: u32 = 42;

/// The compact QoS chunk of a token (`qos_to_keyexpr`): each policy equal to rmw_zenoh's
/// default is left empty, fields separated as
/// `reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns`.
/// `/tf_static`'s is `:1:,1:,:,:,,`; the design document's talker (depth 7) has
/// `::,7:,:,:,,`.
pub fn qos_key(qos: &Qos) -> String {
    let mut s = String::new();
    if qos.reliability != Reliability::Reliable {
        let _ = write!(s, "{}", qos.reliability as u8);
    }
    s.push(':');
    if qos.durability != Durability::Volatile {
        let _ = write!(s, "{}", qos.durability as u8);
    }
    // History is KEEP_LAST, the default: empty, then the depth.
    s.push(':');
    s.push(',');
    if qos.depth != DEFAULT_DEPTH {
        let _ = write!(s, "{}", qos.depth);
    }
    // Deadline, lifespan, liveliness (kind, lease s, lease ns) at their defaults.
    s.push_str(":,:,:,,");
    s
}

/// Who a node is in the ROS graph, and the zenoh session it lives on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeIdentity {
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u32,
    /// The zenoh session id as zenoh prints it (`ZenohId`'s `Display`, which zenoh-c's
    /// `z_id_to_string` and so rmw_zenoh use).
    pub zid: String,
    /// The node's id within the session's context.
    pub node_id: u64,
    /// The SROS enclave; rcl's default is `/`.
    pub enclave: String,
    /// The node's namespace, `/` for none.
    pub namespace: String,
    /// The node's name.
    pub name: String,
}

/// A publisher's topic, type and QoS.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicIdentity {
    /// Fully qualified topic name, e.g. `/tf_static`.
    pub topic: String,
    /// The DDS type name ([`dds_type_name`]).
    pub dds_type: String,
    /// The RIHS01 type hash (`RIHS01_<64 hex>`).
    pub type_hash: String,
    /// Its QoS.
    pub qos: Qos,
}

fn check_identity(node: &NodeIdentity) -> Result<(), NameError> {
    for part in [&node.zid, &node.name] {
        if part.is_empty() || part.contains('/') {
            return Err(NameError::BadName(part.clone()));
        }
        check_name(part)?;
    }
    check_name(&node.namespace)?;
    check_name(&node.enclave)
}

/// The node's token
/// `@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<name>`, enclave
/// and namespace mangled (`/` is `%`).
pub fn node_token(node: &NodeIdentity) -> Result<String, NameError> {
    check_identity(node)?;
    Ok(format!(
        "{ADMIN_SPACE}/{}/{}/{}/{}/NN/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        node.node_id,
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name),
    ))
}

/// A publisher's token
/// `@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/MP/<enclave>/<namespace>/<node>/<topic>/<dds type>/<hash>/<qos>`,
/// names mangled, the QoS as [`qos_key`].
pub fn publisher_token(
    node: &NodeIdentity,
    entity_id: u64,
    topic: &TopicIdentity,
) -> Result<String, NameError> {
    check_identity(node)?;
    check_name(&topic.topic)?;
    if !is_plain(&topic.dds_type.replace("::", "_")) || !is_plain(&topic.type_hash) {
        return Err(NameError::BadName(format!(
            "{}/{}",
            topic.dds_type, topic.type_hash
        )));
    }
    Ok(format!(
        "{ADMIN_SPACE}/{}/{}/{}/{}/MP/{}/{}/{}/{}/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        entity_id,
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name),
        mangle(&topic.topic),
        mangle(&topic.dds_type),
        mangle(&topic.type_hash),
        qos_key(&topic.qos),
    ))
}

/// An entity's GID as rmw_zenoh computes it (`Entity::Entity`): XXH3-128 of the
/// liveliness token, its low 64 bits then its high 64 bits, each in the host's (little
/// endian) byte order.
pub fn gid(token: &str) -> [u8; 16] {
    let hash = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let low = hash as u64;
    let high = (hash >> 64) as u64;
    let mut gid = [0u8; 16];
    gid[..8].copy_from_slice(&low.to_le_bytes());
    gid[8..].copy_from_slice(&high.to_le_bytes());
    gid
}

#[cfg(test)]
mod tests {
    use super::*;

    const STRING_HASH: &str =
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

    fn talker() -> NodeIdentity {
        NodeIdentity {
            domain_id: 2,
            zid: "8b20917502ee955ac4476e0266340d5c".into(),
            node_id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: "talker".into(),
        }
    }

    /// Golden: the key expressions printed in rmw_zenoh's design document (commit
    /// 2feea92b, "Topic and Service name mapping"), from `demo_nodes_cpp`.
    #[test]
    fn key_expressions_of_the_design_document() {
        let dds = dds_type_name("std_msgs/msg/String").unwrap();
        assert_eq!(dds, "std_msgs::msg::dds_::String_");
        assert_eq!(
            topic_key_expr(0, "/chatter", &dds, STRING_HASH).unwrap(),
            format!("0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key_expr(0, "/robot1/chatter", &dds, STRING_HASH).unwrap(),
            format!("0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
    }

    /// Golden: the talker's publisher token and a listener's node token printed in the
    /// design document ("Graph Cache" examples), captured from real rmw_zenoh nodes.
    #[test]
    fn tokens_of_the_design_document() {
        let pub_token = publisher_token(
            &talker(),
            10,
            &TopicIdentity {
                topic: "/chatter".into(),
                dds_type: "std_msgs::msg::dds_::String_".into(),
                type_hash: STRING_HASH.into(),
                qos: Qos {
                    reliability: Reliability::Reliable,
                    durability: Durability::Volatile,
                    depth: 7,
                },
            },
        )
        .unwrap();
        assert_eq!(
            pub_token,
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
        let listener = NodeIdentity {
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            name: "listener".into(),
            ..talker()
        };
        assert_eq!(
            node_token(&listener).unwrap(),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
    }

    #[test]
    fn qos_chunk_of_tf_static_and_diagnostics() {
        // tf2_ros's static broadcaster as seen in rmw_zenoh captures: `:1:,1:,:,:,,`.
        assert_eq!(qos_key(&Qos::TF_STATIC), ":1:,1:,:,:,,");
        assert_eq!(qos_key(&Qos::DIAGNOSTICS), "::,1:,:,:,,");
        let best_effort_default_depth = Qos {
            reliability: Reliability::BestEffort,
            durability: Durability::Volatile,
            depth: 42,
        };
        assert_eq!(qos_key(&best_effort_default_depth), "2::,:,:,:,,");
    }

    #[test]
    fn bad_names_are_refused() {
        assert!(dds_type_name("tf2_msgs/TFMessage").is_err());
        assert!(dds_type_name("tf2_msgs/srv/X").is_err());
        assert!(dds_type_name("a/msg/B/c").is_err());
        assert!(topic_key_expr(0, "/", "t", "h").is_err());
        assert!(topic_key_expr(0, "/a/*", "t", "h").is_err());
        assert!(topic_key_expr(0, "/a//b", "t", "h").is_err());
        let mut n = talker();
        n.name = "ta/lker".into();
        assert!(node_token(&n).is_err());
        n.name = String::new();
        assert!(node_token(&n).is_err());
    }

    /// The GID layout against XXH3-128's published test vector for the empty input
    /// (xxHash's `XXH3_128bits("")` = 0x99aa06d3014798d86001c324468d497f).
    #[test]
    fn gid_is_xxh3_128_low_then_high_little_endian() {
        let g = gid("");
        let low: u64 = 0x6001_c324_468d_497f;
        let high: u64 = 0x99aa_06d3_0147_98d8;
        assert_eq!(&g[..8], &low.to_le_bytes());
        assert_eq!(&g[8..], &high.to_le_bytes());
        assert_ne!(gid("a"), gid("b"));
    }
}
