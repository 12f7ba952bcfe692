//! The `ros2msg` schema text of an MCAP channel: the `.msg` definition of the channel's
//! type, then each type it depends on after a line of `=` signs and a line
//! `MSG: pkg/Type` (or `pkg/msg/Type`), as the MCAP format registry's `ros2msg` schema
//! encoding describes it (<https://mcap.dev/spec/registry#ros2msg>) and rosbag2 writes it.
//!
//! A definition line is `TYPE NAME [DEFAULT]` (a field) or `TYPE NAME=VALUE` (a constant,
//! which the wire does not carry), with `#` starting a comment
//! (<https://docs.ros.org/en/rolling/Concepts/Basic/About-Interfaces.html>, "Field types",
//! "Constants"). `TYPE` is a primitive (`bool byte char int8 … float64 string`), a
//! `string<=N`, or a message type `pkg/Type`, `pkg/msg/Type` or `Type` (same package), each
//! optionally `[]`, `[N]` or `[<=N]`. ROS 1's `time`/`duration` and a bare `Header` are
//! accepted for bags converted from ROS 1.

use std::collections::HashMap;

/// A primitive of the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prim {
    /// `bool` (one byte).
    Bool,
    /// `int8`.
    I8,
    /// `uint8`, `byte`, `char`.
    U8,
    /// `int16`.
    I16,
    /// `uint16`.
    U16,
    /// `int32`.
    I32,
    /// `uint32`.
    U32,
    /// `int64`.
    I64,
    /// `uint64`.
    U64,
    /// `float32`.
    F32,
    /// `float64`.
    F64,
}

impl Prim {
    /// Size on the wire, bytes (also its CDR alignment).
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    fn of(name: &str) -> Option<Self> {
        Some(match name {
            "bool" => Self::Bool,
            "int8" => Self::I8,
            "uint8" | "byte" | "char" => Self::U8,
            "int16" => Self::I16,
            "uint16" => Self::U16,
            "int32" => Self::I32,
            "uint32" => Self::U32,
            "int64" => Self::I64,
            "uint64" => Self::U64,
            "float32" => Self::F32,
            "float64" => Self::F64,
            _ => return None,
        })
    }
}

/// What one element of a field is.
#[derive(Clone, Debug, PartialEq)]
pub enum Base {
    /// A primitive.
    Prim(Prim),
    /// A string, with its bound if any.
    Str(Option<u32>),
    /// A message type, by index into [`Definitions::types`].
    Msg(usize),
}

/// How many elements a field has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// One.
    Single,
    /// A fixed array `[N]`.
    Array(u32),
    /// A sequence `[]` or `[<=N]` (its count on the wire).
    Seq(Option<u32>),
}

/// One field of a message type.
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    /// Its name.
    pub name: String,
    /// Its element type.
    pub base: Base,
    /// Its shape.
    pub shape: Shape,
}

/// One message type: its full name (`pkg/msg/Type`) and fields in wire order.
#[derive(Clone, Debug, PartialEq)]
pub struct MsgType {
    /// `pkg/msg/Type`.
    pub name: String,
    /// Fields, in wire order (an empty type still has one byte on the wire).
    pub fields: Vec<Field>,
}

/// The parsed schema of a channel: its type (index 0) and every type it depends on.
#[derive(Clone, Debug, PartialEq)]
pub struct Definitions {
    /// Index 0 is the channel's type.
    pub types: Vec<MsgType>,
}

/// Why a schema could not be used (the channel is then skipped, said in the summary).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DefError {
    /// A line that is neither a field, a constant, a comment nor a separator.
    #[error("line {line}: cannot parse {text:?}")]
    Syntax {
        /// 1-based line of the schema text.
        line: usize,
        /// The line (cut to 80 characters).
        text: String,
    },
    /// A field's type is neither a primitive nor a type the schema defines.
    #[error("type {0} is not defined in the schema")]
    Undefined(String),
    /// The schema text is not UTF-8.
    #[error("the schema is not UTF-8")]
    NotUtf8,
    /// Too many types or fields: the schema is not one a robot writes.
    #[error("the schema is too large")]
    TooLarge,
}

/// At most this many types in one schema and fields in one type: real ones have tens.
const MAX_TYPES: usize = 1024;
const MAX_FIELDS: usize = 4096;

/// `pkg/msg/Type` of `pkg/Type` or `pkg/msg/Type` (`None` for anything else).
pub fn normalise(name: &str) -> Option<String> {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, ty] if !pkg.is_empty() && !ty.is_empty() => Some(format!("{pkg}/msg/{ty}")),
        [pkg, "msg", ty] if !pkg.is_empty() && !ty.is_empty() => Some(format!("{pkg}/msg/{ty}")),
        _ => None,
    }
}

fn package_of(full: &str) -> &str {
    full.split('/').next().unwrap_or("")
}

/// A field before its type name is resolved.
struct RawField {
    name: String,
    ty: String,
    shape: Shape,
    line: usize,
}

/// Parses the schema text of a channel whose type is `root` (`pkg/msg/Type` or
/// `pkg/Type`).
pub fn parse(root: &str, text: &[u8]) -> Result<Definitions, DefError> {
    let text = std::str::from_utf8(text).map_err(|_| DefError::NotUtf8)?;
    let root = normalise(root).unwrap_or_else(|| root.to_string());
    // Split into sections: (name, [(line number, line)]).
    let mut sections: Vec<(String, Vec<RawField>)> = vec![(root, Vec::new())];
    let mut expect_name = false;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if line.len() >= 3 && line.bytes().all(|b| b == b'=') {
            expect_name = true;
            continue;
        }
        if let Some(name) = line.strip_prefix("MSG:") {
            if sections.len() >= MAX_TYPES {
                return Err(DefError::TooLarge);
            }
            let name = name.trim();
            let full = normalise(name).ok_or_else(|| syntax(line_no, raw))?;
            sections.push((full, Vec::new()));
            expect_name = false;
            continue;
        }
        if expect_name {
            // A separator must be followed by the next type's name.
            return Err(syntax(line_no, raw));
        }
        if let Some(field) = parse_line(line).ok_or_else(|| syntax(line_no, raw))? {
            let fields = &mut sections.last_mut().ok_or(DefError::TooLarge)?.1;
            if fields.len() >= MAX_FIELDS {
                return Err(DefError::TooLarge);
            }
            fields.push(RawField {
                line: line_no,
                ..field
            });
        }
    }
    resolve(sections)
}

fn syntax(line: usize, raw: &str) -> DefError {
    DefError::Syntax {
        line,
        text: raw.chars().take(80).collect(),
    }
}

/// One line: `Ok(Some(field))`, `Ok(None)` for a constant, `None` for junk.
fn parse_line(line: &str) -> Option<Option<RawField>> {
    let (ty, rest) = line.split_once(char::is_whitespace)?;
    let rest = rest.trim_start();
    let name_end = rest
        .find(|c: char| c.is_whitespace() || c == '=')
        .unwrap_or(rest.len());
    let (name, after) = rest.split_at(name_end);
    if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
        return None;
    }
    if after.trim_start().starts_with('=') {
        return Some(None);
    }
    let (ty, shape) = match ty.find('[') {
        None => (ty, Shape::Single),
        Some(open) => {
            let inner = ty.get(open + 1..)?.strip_suffix(']')?;
            let shape = if inner.is_empty() {
                Shape::Seq(None)
            } else if let Some(n) = inner.strip_prefix("<=") {
                Shape::Seq(Some(n.parse().ok()?))
            } else {
                Shape::Array(inner.parse().ok()?)
            };
            (ty.get(..open)?, shape)
        }
    };
    if ty.is_empty() {
        return None;
    }
    Some(Some(RawField {
        name: name.to_string(),
        ty: ty.to_string(),
        shape,
        line: 0,
    }))
}

/// Builtin types a ROS 1 definition names without defining them.
fn builtin_time(name: &str) -> MsgType {
    MsgType {
        name: name.to_string(),
        fields: vec![
            Field {
                name: "sec".into(),
                base: Base::Prim(Prim::I32),
                shape: Shape::Single,
            },
            Field {
                name: "nanosec".into(),
                base: Base::Prim(Prim::U32),
                shape: Shape::Single,
            },
        ],
    }
}

fn resolve(sections: Vec<(String, Vec<RawField>)>) -> Result<Definitions, DefError> {
    let mut index: HashMap<String, usize> = HashMap::new();
    for (i, (name, _)) in sections.iter().enumerate() {
        index.entry(name.clone()).or_insert(i);
    }
    // Short names (`Type`) for the fallback of a bare name from another package.
    let mut short: HashMap<String, Vec<usize>> = HashMap::new();
    for (i, (name, _)) in sections.iter().enumerate() {
        let s = name.rsplit('/').next().unwrap_or("").to_string();
        short.entry(s).or_default().push(i);
    }
    let mut types: Vec<MsgType> = sections
        .iter()
        .map(|(name, _)| MsgType {
            name: name.clone(),
            fields: Vec::new(),
        })
        .collect();
    let mut extra: Vec<MsgType> = Vec::new();
    for (i, (name, raw)) in sections.iter().enumerate() {
        let pkg = package_of(name);
        let mut fields = Vec::with_capacity(raw.len());
        for f in raw {
            let base = if let Some(p) = Prim::of(&f.ty) {
                Base::Prim(p)
            } else if f.ty == "string" {
                Base::Str(None)
            } else if let Some(bound) = f.ty.strip_prefix("string<=") {
                Base::Str(Some(
                    bound
                        .parse()
                        .map_err(|_| DefError::Undefined(f.ty.clone()))?,
                ))
            } else {
                let full = match f.ty.as_str() {
                    "time" => "builtin_interfaces/msg/Time".to_string(),
                    "duration" => "builtin_interfaces/msg/Duration".to_string(),
                    "Header" if !index.contains_key(&format!("{pkg}/msg/Header")) => {
                        "std_msgs/msg/Header".to_string()
                    }
                    t if t.contains('/') => normalise(t).ok_or_else(|| DefError::Syntax {
                        line: f.line,
                        text: t.chars().take(80).collect(),
                    })?,
                    t => format!("{pkg}/msg/{t}"),
                };
                let found = index.get(&full).copied().or_else(|| {
                    // A bare name of another package's type, where only one has it.
                    if f.ty.contains('/') {
                        return None;
                    }
                    match short.get(&f.ty).map(Vec::as_slice) {
                        Some([only]) => Some(*only),
                        _ => None,
                    }
                });
                match found {
                    Some(t) => Base::Msg(t),
                    None if full == "builtin_interfaces/msg/Time"
                        || full == "builtin_interfaces/msg/Duration" =>
                    {
                        let at = types.len() + extra.len();
                        extra.push(builtin_time(&full));
                        index.insert(full, at);
                        Base::Msg(at)
                    }
                    None => return Err(DefError::Undefined(f.ty.clone())),
                }
            };
            fields.push(Field {
                name: f.name.clone(),
                base,
                shape: f.shape,
            });
        }
        if let Some(t) = types.get_mut(i) {
            t.fields = fields;
        }
    }
    types.extend(extra);
    Ok(Definitions { types })
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE: &str = "# a pose\ngeometry_msgs/Point position\ngeometry_msgs/msg/Quaternion orientation\n\
        ================================================================================\n\
        MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z 0.0\n\
        ================================================================================\n\
        MSG: geometry_msgs/msg/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

    #[test]
    fn dependencies_resolve_in_both_name_forms() {
        let d = parse("geometry_msgs/msg/Pose", POSE.as_bytes()).unwrap();
        assert_eq!(d.types.len(), 3);
        assert_eq!(d.types[0].name, "geometry_msgs/msg/Pose");
        assert_eq!(d.types[0].fields[0].base, Base::Msg(1));
        assert_eq!(d.types[0].fields[1].base, Base::Msg(2));
        assert_eq!(d.types[2].fields[3].name, "w");
    }

    #[test]
    fn shapes_constants_bounds_and_comments() {
        let text = "uint8 A=3\nstring B = \"x # y\"\nfloat32[4] q # quaternion\nuint8[] data\n\
                    int16[<=5] small\nstring<=10 name\nstring[2] pair\nbuiltin_interfaces/Time t\n";
        let d = parse("p/msg/T", text.as_bytes()).unwrap();
        let f = &d.types[0].fields;
        assert_eq!(f.len(), 6, "constants carry nothing: {f:?}");
        assert_eq!(f[0].shape, Shape::Array(4));
        assert_eq!(f[1].shape, Shape::Seq(None));
        assert_eq!(f[2].shape, Shape::Seq(Some(5)));
        assert_eq!(f[3].base, Base::Str(Some(10)));
        assert_eq!(f[4].shape, Shape::Array(2));
        // Time is builtin when the text does not define it.
        let Base::Msg(t) = f[5].base else { panic!() };
        assert_eq!(d.types[t].name, "builtin_interfaces/msg/Time");
    }

    #[test]
    fn junk_and_undefined_types_are_errors_not_panics() {
        assert!(matches!(
            parse("p/T", b"Foo bar\n"),
            Err(DefError::Undefined(_))
        ));
        assert!(matches!(
            parse("p/T", b"justoneword\n"),
            Err(DefError::Syntax { .. })
        ));
        assert!(parse("p/T", b"float32[x] a\n").is_err());
        assert!(parse("p/T", b"float32[99999999999] a\n").is_err());
        assert!(parse("p/T", b"\xff\xfe").is_err());
        assert!(parse("p/T", b"=====\nfloat32 a\n").is_err());
        assert!(parse("p/T", b"=====\nMSG: nonsense\n").is_err());
        // A bare name of the same package.
        let d = parse("p/T", b"U u\n===\nMSG: p/U\nint8 x\n").unwrap();
        assert_eq!(d.types[0].fields[0].base, Base::Msg(1));
    }
}
