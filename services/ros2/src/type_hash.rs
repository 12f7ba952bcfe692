//! RIHS01 type hashes (REP-2011, rosidl's `rosidl_generator_type_description`): SHA-256
//! over the JSON of a message's type description — its fields (name, type id, capacity,
//! string capacity, nested type name), followed by every type it refers to, sorted by
//! name; default values and comments are not part of it. The JSON is Python's
//! `json.dumps` with its default separators (`", "`, `": "`), keys in declaration order.
//!
//! The descriptions below are those of ROS 2 Jazzy (and Humble: the messages did not
//! change); the resulting hashes equal the ones real rmw_zenoh nodes put in their keys
//! (see the tests).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use sha2::{Digest, Sha256};

/// A field's type in a type description.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldType {
    /// Another message, by its full name (`geometry_msgs/msg/Vector3`).
    Nested(&'static str),
    /// `byte`.
    Byte,
    /// `int32`.
    Int32,
    /// `uint32`.
    Uint32,
    /// `float64`.
    Float64,
    /// Unbounded `string`.
    String,
}

impl FieldType {
    /// `type_description_interfaces/msg/FieldType`'s id of the plain type.
    fn id(self) -> u8 {
        match self {
            FieldType::Nested(_) => 1,
            FieldType::Int32 => 6,
            FieldType::Uint32 => 7,
            FieldType::Float64 => 11,
            FieldType::Byte => 16,
            FieldType::String => 17,
        }
    }
}

/// One field.
#[derive(Clone, Copy, Debug)]
pub struct Field {
    /// Its name.
    pub name: &'static str,
    /// Its element type.
    pub ty: FieldType,
    /// An unbounded sequence (`T[]`) of `ty`.
    pub sequence: bool,
}

/// One message type's description.
#[derive(Clone, Copy, Debug)]
pub struct TypeDescription {
    /// Full name, `<package>/msg/<Type>`.
    pub name: &'static str,
    /// Its fields in declaration order.
    pub fields: &'static [Field],
}

const fn f(name: &'static str, ty: FieldType) -> Field {
    Field {
        name,
        ty,
        sequence: false,
    }
}

const fn seq(name: &'static str, ty: FieldType) -> Field {
    Field {
        name,
        ty,
        sequence: true,
    }
}

/// The descriptions this crate publishes, and every type they refer to.
pub const DESCRIPTIONS: &[TypeDescription] = &[
    TypeDescription {
        name: "builtin_interfaces/msg/Time",
        fields: &[f("sec", FieldType::Int32), f("nanosec", FieldType::Uint32)],
    },
    TypeDescription {
        name: "std_msgs/msg/Header",
        fields: &[
            f("stamp", FieldType::Nested("builtin_interfaces/msg/Time")),
            f("frame_id", FieldType::String),
        ],
    },
    TypeDescription {
        name: "std_msgs/msg/String",
        fields: &[f("data", FieldType::String)],
    },
    TypeDescription {
        name: "geometry_msgs/msg/Vector3",
        fields: &[
            f("x", FieldType::Float64),
            f("y", FieldType::Float64),
            f("z", FieldType::Float64),
        ],
    },
    TypeDescription {
        name: "geometry_msgs/msg/Quaternion",
        fields: &[
            f("x", FieldType::Float64),
            f("y", FieldType::Float64),
            f("z", FieldType::Float64),
            f("w", FieldType::Float64),
        ],
    },
    TypeDescription {
        name: "geometry_msgs/msg/Transform",
        fields: &[
            f(
                "translation",
                FieldType::Nested("geometry_msgs/msg/Vector3"),
            ),
            f(
                "rotation",
                FieldType::Nested("geometry_msgs/msg/Quaternion"),
            ),
        ],
    },
    TypeDescription {
        name: "geometry_msgs/msg/TransformStamped",
        fields: &[
            f("header", FieldType::Nested("std_msgs/msg/Header")),
            f("child_frame_id", FieldType::String),
            f(
                "transform",
                FieldType::Nested("geometry_msgs/msg/Transform"),
            ),
        ],
    },
    TypeDescription {
        name: "tf2_msgs/msg/TFMessage",
        fields: &[seq(
            "transforms",
            FieldType::Nested("geometry_msgs/msg/TransformStamped"),
        )],
    },
    TypeDescription {
        name: "diagnostic_msgs/msg/KeyValue",
        fields: &[f("key", FieldType::String), f("value", FieldType::String)],
    },
    TypeDescription {
        name: "diagnostic_msgs/msg/DiagnosticStatus",
        fields: &[
            f("level", FieldType::Byte),
            f("name", FieldType::String),
            f("message", FieldType::String),
            f("hardware_id", FieldType::String),
            seq("values", FieldType::Nested("diagnostic_msgs/msg/KeyValue")),
        ],
    },
    TypeDescription {
        name: "diagnostic_msgs/msg/DiagnosticArray",
        fields: &[
            f("header", FieldType::Nested("std_msgs/msg/Header")),
            seq(
                "status",
                FieldType::Nested("diagnostic_msgs/msg/DiagnosticStatus"),
            ),
        ],
    },
];

/// A type (or one it refers to) is not among [`DESCRIPTIONS`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("no type description for `{0}`")]
pub struct UnknownType(pub String);

fn description(name: &str) -> Result<&'static TypeDescription, UnknownType> {
    DESCRIPTIONS
        .iter()
        .find(|d| d.name == name)
        .ok_or_else(|| UnknownType(name.to_owned()))
}

fn write_description(out: &mut String, d: &TypeDescription) {
    let _ = write!(out, "{{\"type_name\": \"{}\", \"fields\": [", d.name);
    for (i, field) in d.fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        // Unbounded sequences add 144 to the element's id (FieldType.msg).
        let id = u32::from(field.ty.id()) + if field.sequence { 144 } else { 0 };
        let nested = match field.ty {
            FieldType::Nested(n) => n,
            _ => "",
        };
        let _ = write!(
            out,
            "{{\"name\": \"{}\", \"type\": {{\"type_id\": {id}, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}",
            field.name
        );
    }
    out.push_str("]}");
}

/// The hashed JSON of a type: `{"type_description": …, "referenced_type_descriptions": […]}`.
pub fn hashable_json(name: &str) -> Result<String, UnknownType> {
    let top = description(name)?;
    let mut referenced: BTreeMap<&'static str, &'static TypeDescription> = BTreeMap::new();
    let mut pending = vec![top];
    while let Some(d) = pending.pop() {
        for field in d.fields {
            if let FieldType::Nested(n) = field.ty
                && !referenced.contains_key(n)
            {
                let nested = description(n)?;
                referenced.insert(n, nested);
                pending.push(nested);
            }
        }
    }
    let mut out = String::from("{\"type_description\": ");
    write_description(&mut out, top);
    out.push_str(", \"referenced_type_descriptions\": [");
    for (i, d) in referenced.values().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        write_description(&mut out, d);
    }
    out.push_str("]}");
    Ok(out)
}

/// `RIHS01_<sha256 hex>` of a type.
pub fn rihs01(name: &str) -> Result<String, UnknownType> {
    let digest = Sha256::digest(hashable_json(name)?.as_bytes());
    let mut out = String::with_capacity(7 + 64);
    out.push_str("RIHS01_");
    for byte in digest {
        let _ = write!(out, "{byte:02x}");
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Published in rmw_zenoh's design document (commit 2feea92b) for `chatter`.
    #[test]
    fn string_hash_equals_the_design_document() {
        assert_eq!(
            rihs01("std_msgs/msg/String").unwrap(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }

    /// As real Jazzy rmw_zenoh publishers put it in their keys and tokens (`/tf` and
    /// `/tf_static` captures quoted in several public repositories, among them a
    /// `static_transform_publisher` token ending
    /// `%tf_static/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369…/:1:,1:,:,:,,`); rosbags'
    /// own RIHS01 of its Jazzy and Humble typestores gives the same (tests/ros2_peer.rs).
    #[test]
    fn tf_message_hash_equals_the_published_one() {
        assert_eq!(
            rihs01("tf2_msgs/msg/TFMessage").unwrap(),
            "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
        );
    }

    /// As captured from a Jazzy `/diagnostics` publisher (`ros2 topic info -v`, quoted
    /// in public rmw_zenoh clients' type tables), and rosbags' RIHS01.
    #[test]
    fn diagnostic_array_hash_equals_the_published_one() {
        assert_eq!(
            rihs01("diagnostic_msgs/msg/DiagnosticArray").unwrap(),
            "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
        );
        assert_eq!(
            rihs01("diagnostic_msgs/msg/DiagnosticStatus").unwrap(),
            "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4"
        );
        assert_eq!(
            rihs01("builtin_interfaces/msg/Time").unwrap(),
            "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"
        );
    }

    #[test]
    fn unknown_types_are_an_error() {
        assert_eq!(
            rihs01("nav_msgs/msg/Odometry"),
            Err(UnknownType("nav_msgs/msg/Odometry".into()))
        );
    }
}
