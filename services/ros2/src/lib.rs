//! The calibration for a ROS 2 graph, spoken as rmw_zenoh_cpp (Jazzy and later) speaks
//! it, over the host's own zenoh session: a ROS 2 node `boresight` in namespace `/` that
//! publishes
//!
//! * `/tf_static` (`tf2_msgs/msg/TFMessage`, RELIABLE, TRANSIENT_LOCAL, depth 1): for
//!   each converged vehicle the transform `<vehicle>/base_link` (REP-103 FLU, origin at
//!   the GNSS antenna) → `<vehicle>/pod_mount` (the pod's zero-angle frame, FLU), all in
//!   one message, since a late joiner gets only the last one;
//! * `/diagnostics` (`diagnostic_msgs/msg/DiagnosticArray`, VOLATILE) at 1 Hz: one status
//!   per vehicle.
//!
//! Pieces, each following rmw_zenoh's `docs/design.md` (ros2/rmw_zenoh commit
//! `2feea92b2e423b74ae2a4c0171c56ac851db45af`) and its sources, cited where used:
//! [`names`] (key expressions, liveliness tokens, QoS chunk, GID), [`type_hash`]
//! (RIHS01), [`attachment`], [`cdr`], [`frames`] (FRD ↔ FLU, GNSS ↔ UTC), [`tf`] and
//! [`diagnostics`] (the messages' contents), and with the default feature `live` the
//! zenoh side, `Ros2Publisher`.
//!
//! # Examples
//!
//! The key and the tf of a pod mounted 2° to the right, without zenoh:
//!
//! ```
//! use boresight_ros2::{cdr, names, tf, type_hash};
//! use boresight_schemas::VehicleId;
//! use nalgebra::{UnitQuaternion, Vector3};
//!
//! let hash = type_hash::rihs01("tf2_msgs/msg/TFMessage").unwrap();
//! let dds = names::dds_type_name("tf2_msgs/msg/TFMessage").unwrap();
//! let key = names::topic_key_expr(0, "/tf_static", &dds, &hash).unwrap();
//! assert_eq!(
//!     key,
//!     "0/tf_static/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
//! );
//!
//! let mount = tf::VehicleMount {
//!     vehicle: VehicleId::new("uav-1").unwrap(),
//!     // R_pod_body of e_yaw = +2° (MODEL.md: a frame rotation about body z down).
//!     pod_from_body: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -2f64.to_radians()),
//!     lever_arm_body_m: Vector3::new(0.1, 0.0, 0.2),
//!     stamp_gnss_ns: 1_704_067_218_000_000_000,
//! };
//! let t = tf::transform("", &mount).unwrap();
//! assert_eq!(t.child_frame_id, "uav-1/pod_mount");
//! // In FLU the pod mount is base_link turned −2° about z up.
//! assert!((t.rotation_xyzw[2] + 1f64.to_radians().sin()).abs() < 1e-12);
//! let payload = cdr::tf_message(&[t]).unwrap();
//! assert_eq!(&payload[..4], &cdr::CDR_LE_HEADER);
//! ```
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod attachment;
pub mod cdr;
pub mod diagnostics;
pub mod frames;
pub mod names;
#[cfg(feature = "live")]
mod publisher;
pub mod tf;
pub mod type_hash;

#[cfg(feature = "live")]
pub use publisher::{Ros2Counters, Ros2Error, Ros2Publisher, TfOutcome};

use serde::{Deserialize, Serialize};

/// The ROS 2 type of `/tf_static`.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
/// The ROS 2 type of `/diagnostics`.
pub const DIAGNOSTIC_ARRAY: &str = "diagnostic_msgs/msg/DiagnosticArray";

/// The config file's `[ros2]` table.
///
/// Every key is optional: `enabled = false`, `domain_id = 0`, `frame_prefix = ""`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Settings {
    /// Publish to ROS 2 at all (off by default).
    pub enabled: bool,
    /// `ROS_DOMAIN_ID` of the graph (0).
    pub domain_id: u32,
    /// Put before every frame name, e.g. `"swarm/"` for `swarm/uav-1/base_link` (empty).
    pub frame_prefix: String,
}

/// What the publisher is in the ROS graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ros2Config {
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u32,
    /// Put before every frame name.
    pub frame_prefix: String,
    /// The node's name (`boresight`).
    pub node: String,
    /// The node's namespace (`/`).
    pub namespace: String,
}

impl From<&Ros2Settings> for Ros2Config {
    fn from(s: &Ros2Settings) -> Self {
        Self {
            domain_id: s.domain_id,
            frame_prefix: s.frame_prefix.clone(),
            node: "boresight".to_owned(),
            namespace: "/".to_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_default_to_off_domain_0_no_prefix() {
        let s: Ros2Settings = toml::from_str("").unwrap();
        assert_eq!(
            s,
            Ros2Settings {
                enabled: false,
                domain_id: 0,
                frame_prefix: String::new()
            }
        );
        let s: Ros2Settings = toml::from_str("enabled = true\ndomain_id = 7").unwrap();
        assert!(s.enabled);
        assert_eq!(s.domain_id, 7);
        assert!(toml::from_str::<Ros2Settings>("domian_id = 7").is_err());
        let c = Ros2Config::from(&s);
        assert_eq!((c.node.as_str(), c.namespace.as_str()), ("boresight", "/"));
    }
}
