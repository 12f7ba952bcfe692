//! A CDR decoder driven by a channel's parsed definitions ([`super::msgdef`]).
//!
//! ROS 2 serialises a message as an RTPS serialized payload: a 4-byte encapsulation
//! header (`00 01` = CDR little endian, then two option bytes), then the fields in
//! definition order as plain (XCDR1) CDR: each primitive aligned to its size (8-byte types
//! to 8) counted from the byte after the header; a string is a `u32` length that counts its
//! terminating NUL, then its bytes; a sequence a `u32` count, then its elements; a fixed
//! array its elements alone; a nested type its fields inline (DDS-XTypes 1.3 §7.4.3
//! "Data Representation", DDSI-RTPS 2.5 §10 "Serialized Payload Representation"; the
//! MCAP registry's `cdr` message encoding, <https://mcap.dev/spec/registry#cdr>). A type
//! with no field is one `uint8` on the wire, as rosidl generates it.
//!
//! A definition is compiled once per channel into a flat [`Program`] in which only the
//! fields a mapping asks for by name ([`Program::compile`]'s paths, dot-separated, through
//! nested types and sequences of them) produce a value; everything else is skipped by its
//! size. Every count and length read from the message is checked against the bytes left
//! (times the element's smallest size on the wire) before it is used, so a lying length
//! costs nothing; the nesting depth and the program's size are bounded when compiling.
//! Nothing is allocated per message except the caller's reused value buffer.

use super::msgdef::{Base, Definitions, Prim, Shape};

/// No value is wanted from this field.
const NONE: u16 = u16::MAX;
/// Deepest nesting of types accepted (real messages nest 4 or 5 deep).
pub const MAX_DEPTH: usize = 32;
/// Most operations in a compiled program (a nested type is inlined each time it occurs).
pub const MAX_OPS: usize = 1 << 16;

/// One step of a program.
#[derive(Clone, Debug, PartialEq)]
enum Op {
    /// One primitive.
    Prim { prim: Prim, slot: u16 },
    /// A fixed array of primitives.
    PrimArray { prim: Prim, len: u32, slot: u16 },
    /// A sequence of primitives.
    PrimSeq { prim: Prim, bound: u32, slot: u16 },
    /// A string (bound `u32::MAX` = none).
    Str { bound: u32, slot: u16 },
    /// A fixed array of strings.
    StrArray { len: u32, bound: u32, slot: u16 },
    /// A sequence of strings.
    StrSeq {
        seq_bound: u32,
        bound: u32,
        slot: u16,
    },
    /// A fixed array of a message type: the next `body` ops, `len` times.
    Repeat { len: u32, body: u32 },
    /// A sequence of a message type: the next `body` ops, as many times as the count
    /// says; each element's values carry its index.
    Seq {
        bound: u32,
        body: u32,
        min_elem: u64,
    },
}

/// The compiled decoder of one channel.
#[derive(Clone, Debug, PartialEq)]
pub struct Program {
    ops: Vec<Op>,
    /// Which of the asked-for paths exist in the definition.
    found: Vec<bool>,
}

/// A decoded value (strings as a byte range of the message, without the NUL).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// A float.
    Float(f64),
    /// A signed integer.
    Int(i64),
    /// An unsigned integer (or a bool as 0/1).
    UInt(u64),
    /// A string: start and end in the message bytes.
    Str(u32, u32),
}

impl Value {
    /// As a float (integers converted).
    pub fn f64(self) -> Option<f64> {
        match self {
            Self::Float(v) => Some(v),
            Self::Int(v) => Some(v as f64),
            Self::UInt(v) => Some(v as f64),
            Self::Str(..) => None,
        }
    }

    /// As a signed integer (a float or string is `None`; u64 past i64 is `None`).
    pub fn i64(self) -> Option<i64> {
        match self {
            Self::Int(v) => Some(v),
            Self::UInt(v) => i64::try_from(v).ok(),
            _ => None,
        }
    }

    /// As an unsigned integer (negative or float is `None`).
    pub fn u64(self) -> Option<u64> {
        match self {
            Self::UInt(v) => Some(v),
            Self::Int(v) => u64::try_from(v).ok(),
            _ => None,
        }
    }

    /// The string's bytes in `message`.
    pub fn str(self, message: &[u8]) -> Option<&str> {
        match self {
            Self::Str(a, b) => std::str::from_utf8(message.get(a as usize..b as usize)?).ok(),
            _ => None,
        }
    }
}

/// One wanted value: which path (`slot`, its index in the compile list), which element of
/// the innermost sequence of a message type it is in (`elem`), which element of a
/// primitive array or sequence it is (`index`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Item {
    /// Index of the path in [`Program::compile`]'s list.
    pub slot: u16,
    /// Element of the innermost enclosing sequence of a message type (0 outside one).
    pub elem: u32,
    /// Element of a primitive array or sequence (0 for a single value).
    pub index: u32,
    /// The value.
    pub value: Value,
}

/// Why a definition could not be compiled.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CompileError {
    /// Types nest deeper than [`MAX_DEPTH`] (or contain themselves).
    #[error("types nest deeper than {MAX_DEPTH}")]
    TooDeep,
    /// The program would exceed [`MAX_OPS`].
    #[error("the definition is too large to decode")]
    TooLarge,
    /// An array or sequence of a type that takes no bytes on the wire.
    #[error("an array of a type of no size")]
    ZeroSize,
    /// Too many paths asked for.
    #[error("too many fields asked for")]
    TooManyPaths,
}

/// Why a message could not be decoded: a stable reason key and the byte offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodeError {
    /// `cdr_header`, `cdr_truncated`, `cdr_length`, `cdr_bound`.
    pub reason: &'static str,
    /// Offset in the message where it was found.
    pub offset: usize,
}

fn min_size(defs: &Definitions, ty: usize, depth: usize) -> Result<u64, CompileError> {
    if depth > MAX_DEPTH {
        return Err(CompileError::TooDeep);
    }
    let Some(t) = defs.types.get(ty) else {
        return Err(CompileError::TooLarge);
    };
    if t.fields.is_empty() {
        return Ok(1);
    }
    let mut total: u64 = 0;
    for f in &t.fields {
        let elem = match &f.base {
            Base::Prim(p) => p.size() as u64,
            Base::Str(_) => 4,
            Base::Msg(m) => min_size(defs, *m, depth + 1)?,
        };
        let size = match f.shape {
            Shape::Single => elem,
            Shape::Array(n) => elem.saturating_mul(u64::from(n)),
            Shape::Seq(_) => 4,
        };
        total = total.saturating_add(size);
    }
    Ok(total)
}

impl Program {
    /// Compiles the decoder of `defs`' type 0, producing values for `paths` (field names
    /// joined by `.`, e.g. `header.stamp.sec`, `detections.bbox.center.position.x`).
    pub fn compile(defs: &Definitions, paths: &[&str]) -> Result<Self, CompileError> {
        if paths.len() >= usize::from(NONE) {
            return Err(CompileError::TooManyPaths);
        }
        let mut p = Self {
            ops: Vec::new(),
            found: vec![false; paths.len()],
        };
        let mut prefix = String::new();
        p.emit_type(defs, 0, paths, &mut prefix, 0)?;
        Ok(p)
    }

    /// Whether path number `slot` exists in the definition.
    pub fn has(&self, slot: usize) -> bool {
        self.found.get(slot).copied().unwrap_or(false)
    }

    fn push(&mut self, op: Op) -> Result<(), CompileError> {
        if self.ops.len() >= MAX_OPS {
            return Err(CompileError::TooLarge);
        }
        self.ops.push(op);
        Ok(())
    }

    fn slot(&mut self, paths: &[&str], path: &str) -> u16 {
        match paths.iter().position(|p| *p == path) {
            Some(i) => {
                if let Some(f) = self.found.get_mut(i) {
                    *f = true;
                }
                i as u16
            }
            None => NONE,
        }
    }

    fn emit_type(
        &mut self,
        defs: &Definitions,
        ty: usize,
        paths: &[&str],
        prefix: &mut String,
        depth: usize,
    ) -> Result<(), CompileError> {
        if depth > MAX_DEPTH {
            return Err(CompileError::TooDeep);
        }
        let Some(t) = defs.types.get(ty) else {
            return Err(CompileError::TooLarge);
        };
        if t.fields.is_empty() {
            return self.push(Op::Prim {
                prim: Prim::U8,
                slot: NONE,
            });
        }
        for f in &t.fields {
            let len_before = prefix.len();
            if !prefix.is_empty() {
                prefix.push('.');
            }
            prefix.push_str(&f.name);
            match &f.base {
                Base::Prim(prim) => {
                    let slot = self.slot(paths, prefix);
                    let prim = *prim;
                    self.push(match f.shape {
                        Shape::Single => Op::Prim { prim, slot },
                        Shape::Array(len) => Op::PrimArray { prim, len, slot },
                        Shape::Seq(b) => Op::PrimSeq {
                            prim,
                            bound: b.unwrap_or(u32::MAX),
                            slot,
                        },
                    })?;
                }
                Base::Str(b) => {
                    let slot = self.slot(paths, prefix);
                    let bound = b.unwrap_or(u32::MAX);
                    self.push(match f.shape {
                        Shape::Single => Op::Str { bound, slot },
                        Shape::Array(len) => Op::StrArray { len, bound, slot },
                        Shape::Seq(s) => Op::StrSeq {
                            seq_bound: s.unwrap_or(u32::MAX),
                            bound,
                            slot,
                        },
                    })?;
                }
                Base::Msg(m) if f.shape == Shape::Single => {
                    self.emit_type(defs, *m, paths, prefix, depth + 1)?;
                }
                Base::Msg(m) => {
                    let at = self.ops.len();
                    self.push(Op::Repeat { len: 0, body: 0 })?;
                    self.emit_type(defs, *m, paths, prefix, depth + 1)?;
                    // After the body: its size bounds this walk of the same tree.
                    let min_elem = min_size(defs, *m, depth + 1)?;
                    if min_elem == 0 {
                        // Elements of no bytes (only `[0]` arrays) would loop on nothing.
                        return Err(CompileError::ZeroSize);
                    }
                    let body = u32::try_from(self.ops.len() - at - 1)
                        .map_err(|_| CompileError::TooLarge)?;
                    let op = match f.shape {
                        Shape::Seq(b) => Op::Seq {
                            bound: b.unwrap_or(u32::MAX),
                            body,
                            min_elem,
                        },
                        Shape::Array(len) => Op::Repeat { len, body },
                        Shape::Single => Op::Repeat { len: 1, body },
                    };
                    if let Some(slot) = self.ops.get_mut(at) {
                        *slot = op;
                    }
                }
            }
            prefix.truncate(len_before);
        }
        Ok(())
    }

    /// Decodes `message` (with its encapsulation header), appending the wanted values to
    /// `out` (cleared first).
    pub fn decode(&self, message: &[u8], out: &mut Vec<Item>) -> Result<(), DecodeError> {
        out.clear();
        match message.get(..4) {
            Some([0x00, 0x01, _, _]) => {}
            _ => {
                return Err(DecodeError {
                    reason: "cdr_header",
                    offset: 0,
                });
            }
        }
        let mut c = Cursor {
            data: message,
            pos: 4,
        };
        run(&self.ops, &mut c, out, 0)
    }
}

struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn err(&self, reason: &'static str) -> DecodeError {
        DecodeError {
            reason,
            offset: self.pos,
        }
    }

    /// Aligns to `n` counted from the byte after the encapsulation header.
    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        let pad = (n - rel % n) % n;
        self.pos = self.pos.saturating_add(pad);
    }

    fn left(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn take(&mut self, n: usize) -> Result<&[u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .ok_or_else(|| self.err("cdr_truncated"))?;
        let bytes = self
            .data
            .get(self.pos..end)
            .ok_or_else(|| self.err("cdr_truncated"))?;
        self.pos = end;
        Ok(bytes)
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        self.align(4);
        let b = self.take(4)?;
        let mut a = [0u8; 4];
        a.copy_from_slice(b);
        Ok(u32::from_le_bytes(a))
    }

    fn prim(&mut self, prim: Prim) -> Result<Value, DecodeError> {
        let n = prim.size();
        self.align(n);
        let b = self.take(n)?;
        let mut a = [0u8; 8];
        if let Some(dst) = a.get_mut(..n) {
            dst.copy_from_slice(b);
        }
        Ok(match prim {
            Prim::Bool | Prim::U8 => Value::UInt(u64::from(a[0])),
            Prim::I8 => Value::Int(i64::from(a[0] as i8)),
            Prim::U16 => Value::UInt(u64::from(u16::from_le_bytes([a[0], a[1]]))),
            Prim::I16 => Value::Int(i64::from(i16::from_le_bytes([a[0], a[1]]))),
            Prim::U32 => Value::UInt(u64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]]))),
            Prim::I32 => Value::Int(i64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]]))),
            Prim::F32 => Value::Float(f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]]))),
            Prim::U64 => Value::UInt(u64::from_le_bytes(a)),
            Prim::I64 => Value::Int(i64::from_le_bytes(a)),
            Prim::F64 => Value::Float(f64::from_le_bytes(a)),
        })
    }

    /// Skips `count` primitives (count already checked against what is left).
    fn skip_prims(&mut self, prim: Prim, count: u32) -> Result<(), DecodeError> {
        if count == 0 {
            return Ok(());
        }
        let n = prim.size();
        self.align(n);
        let total = n
            .checked_mul(count as usize)
            .ok_or_else(|| self.err("cdr_length"))?;
        self.take(total).map(|_| ())
    }

    /// A sequence count, checked against what is left times the element's smallest size.
    fn count(&mut self, bound: u32, min_elem: u64) -> Result<u32, DecodeError> {
        let at = self.pos;
        let n = self.u32()?;
        if n > bound {
            return Err(DecodeError {
                reason: "cdr_bound",
                offset: at,
            });
        }
        if u64::from(n).saturating_mul(min_elem) > self.left() as u64 {
            return Err(DecodeError {
                reason: "cdr_length",
                offset: at,
            });
        }
        Ok(n)
    }

    fn string(&mut self, bound: u32) -> Result<Value, DecodeError> {
        let at = self.pos;
        let n = self.u32()?;
        if n as usize > self.left() {
            return Err(DecodeError {
                reason: "cdr_length",
                offset: at,
            });
        }
        let start = self.pos;
        self.take(n as usize)?;
        // The length counts the terminating NUL (0 is taken as the empty string).
        let end = if n > 0 && self.data.get(self.pos - 1) == Some(&0) {
            self.pos - 1
        } else {
            self.pos
        };
        if (end - start) as u64 > u64::from(bound) {
            return Err(DecodeError {
                reason: "cdr_bound",
                offset: at,
            });
        }
        Ok(Value::Str(start as u32, end as u32))
    }
}

fn run(ops: &[Op], c: &mut Cursor, out: &mut Vec<Item>, elem: u32) -> Result<(), DecodeError> {
    let mut i = 0;
    while let Some(op) = ops.get(i) {
        i += 1;
        match *op {
            Op::Prim { prim, slot } => {
                let value = c.prim(prim)?;
                if slot != NONE {
                    out.push(Item {
                        slot,
                        elem,
                        index: 0,
                        value,
                    });
                }
            }
            Op::PrimArray { prim, len, slot } => prims(c, out, elem, prim, len, slot)?,
            Op::PrimSeq { prim, bound, slot } => {
                let n = c.count(bound, prim.size() as u64)?;
                prims(c, out, elem, prim, n, slot)?;
            }
            Op::Str { bound, slot } => {
                let value = c.string(bound)?;
                if slot != NONE {
                    out.push(Item {
                        slot,
                        elem,
                        index: 0,
                        value,
                    });
                }
            }
            Op::StrArray { len, bound, slot } => strings(c, out, elem, len, bound, slot)?,
            Op::StrSeq {
                seq_bound,
                bound,
                slot,
            } => {
                let n = c.count(seq_bound, 4)?;
                strings(c, out, elem, n, bound, slot)?;
            }
            Op::Repeat { len, body } => {
                let body_ops = ops.get(i..i + body as usize).unwrap_or(&[]);
                for _ in 0..len {
                    run(body_ops, c, out, elem)?;
                }
                i += body as usize;
            }
            Op::Seq {
                bound,
                body,
                min_elem,
            } => {
                let n = c.count(bound, min_elem)?;
                let body_ops = ops.get(i..i + body as usize).unwrap_or(&[]);
                for k in 0..n {
                    run(body_ops, c, out, k)?;
                }
                i += body as usize;
            }
        }
    }
    Ok(())
}

fn prims(
    c: &mut Cursor,
    out: &mut Vec<Item>,
    elem: u32,
    prim: Prim,
    n: u32,
    slot: u16,
) -> Result<(), DecodeError> {
    if slot == NONE {
        return c.skip_prims(prim, n);
    }
    if (n as usize).saturating_mul(prim.size()) > c.left() {
        return Err(c.err("cdr_truncated"));
    }
    for index in 0..n {
        let value = c.prim(prim)?;
        out.push(Item {
            slot,
            elem,
            index,
            value,
        });
    }
    Ok(())
}

fn strings(
    c: &mut Cursor,
    out: &mut Vec<Item>,
    elem: u32,
    n: u32,
    bound: u32,
    slot: u16,
) -> Result<(), DecodeError> {
    for index in 0..n {
        let value = c.string(bound)?;
        if slot != NONE {
            out.push(Item {
                slot,
                elem,
                index,
                value,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::msgdef::parse;
    use super::*;

    /// A little-endian CDR writer for the tests (independent of the decoder's code paths).
    struct W(Vec<u8>);
    impl W {
        fn new() -> Self {
            Self(vec![0, 1, 0, 0])
        }
        fn pad(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        fn u8(&mut self, v: u8) -> &mut Self {
            self.0.push(v);
            self
        }
        fn u32(&mut self, v: u32) -> &mut Self {
            self.pad(4);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn i32(&mut self, v: i32) -> &mut Self {
            self.pad(4);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn f32(&mut self, v: f32) -> &mut Self {
            self.pad(4);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn f64(&mut self, v: f64) -> &mut Self {
            self.pad(8);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn u64(&mut self, v: u64) -> &mut Self {
            self.pad(8);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn str(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.0.extend_from_slice(s.as_bytes());
            self.0.push(0);
            self
        }
    }

    const DETS: &str = "std_msgs/Header header\nDetection2D[] detections\n\
        ================================================================================\n\
        MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
        ================================================================================\n\
        MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
        ================================================================================\n\
        MSG: vision_msgs/Detection2D\nstd_msgs/Header header\nfloat32[] scores\nBoundingBox2D bbox\nstring id\n\
        ================================================================================\n\
        MSG: vision_msgs/BoundingBox2D\nPose2D center\nfloat64 size_x\nfloat64 size_y\n\
        ================================================================================\n\
        MSG: vision_msgs/Pose2D\nPoint2D position\nfloat64 theta\n\
        ================================================================================\n\
        MSG: vision_msgs/Point2D\nfloat64 x\nfloat64 y\n";

    const PATHS: [&str; 5] = [
        "header.stamp.sec",
        "header.stamp.nanosec",
        "detections.bbox.center.position.x",
        "detections.id",
        "detections.bbox.center.x",
    ];

    fn detections(n: usize) -> Vec<u8> {
        let mut w = W::new();
        w.i32(1_780_000_000).u32(5).str("cam");
        w.u32(n as u32);
        for k in 0..n {
            w.i32(7).u32(8).str("cam");
            w.u32(2).f32(0.5).f32(0.25);
            w.f64(100.0 + k as f64)
                .f64(200.0)
                .f64(0.0)
                .f64(10.0)
                .f64(12.0);
            w.str(&format!("car-{k}"));
        }
        w.0
    }

    fn program() -> Program {
        let d = parse("vision_msgs/msg/Detection2DArray", DETS.as_bytes()).unwrap();
        Program::compile(&d, &PATHS).unwrap()
    }

    #[test]
    fn nested_sequences_strings_and_alignment_decode_by_name() {
        let p = program();
        assert!(p.has(0) && p.has(2) && p.has(3) && !p.has(4));
        let msg = detections(2);
        let mut out = Vec::new();
        p.decode(&msg, &mut out).unwrap();
        let get = |slot: u16, elem: u32| {
            out.iter()
                .find(|i| i.slot == slot && i.elem == elem)
                .map(|i| i.value)
        };
        assert_eq!(get(0, 0), Some(Value::Int(1_780_000_000)));
        assert_eq!(get(1, 0), Some(Value::UInt(5)));
        assert_eq!(get(2, 1), Some(Value::Float(101.0)));
        assert_eq!(get(3, 1).unwrap().str(&msg), Some("car-1"));
        assert_eq!(out.len(), 2 + 2 * 2);
    }

    #[test]
    fn arrays_of_primitives_and_8_byte_alignment() {
        let d = parse("px4_msgs/msg/VehicleAttitude", b"uint64 timestamp\nuint8 c\nuint64 timestamp_sample\nfloat32[4] q\nuint8 k\nfloat64[2] v\n").unwrap();
        let p = Program::compile(&d, &["timestamp_sample", "q", "v"]).unwrap();
        let mut w = W::new();
        w.u64(1).u8(9).u64(2);
        for v in [1.0, 0.0, 0.5, 0.0] {
            w.f32(v);
        }
        w.u8(3).f64(4.5).f64(-1.0);
        let mut out = Vec::new();
        p.decode(&w.0, &mut out).unwrap();
        let values: Vec<_> = out.iter().map(|i| (i.slot, i.index, i.value)).collect();
        assert_eq!(values[0], (0, 0, Value::UInt(2)));
        assert_eq!(values[3], (1, 2, Value::Float(0.5)));
        assert_eq!(values[6], (2, 1, Value::Float(-1.0)));
        // Cut anywhere: an error, never a panic.
        for cut in 0..w.0.len() {
            assert!(p.decode(&w.0[..cut], &mut out).is_err(), "cut {cut}");
        }
    }

    #[test]
    fn lying_lengths_and_bad_headers_are_refused_before_use() {
        let p = program();
        let mut msg = detections(1);
        // The sequence count claims 2^32-1 detections.
        let at = 4 + 4 + 4 + 4 + 4; // sec, nanosec, frame_id len, "cam\0"
        msg[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let mut out = Vec::new();
        assert_eq!(p.decode(&msg, &mut out).unwrap_err().reason, "cdr_length");
        // The frame_id's length lies.
        let mut msg = detections(1);
        msg[12..16].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
        assert_eq!(p.decode(&msg, &mut out).unwrap_err().reason, "cdr_length");
        // Big endian or garbage header.
        let mut msg = detections(1);
        msg[1] = 0;
        assert_eq!(p.decode(&msg, &mut out).unwrap_err().reason, "cdr_header");
        assert!(p.decode(&[], &mut out).is_err());
    }

    #[test]
    fn bounds_recursion_and_empty_types() {
        let d = parse("p/T", b"int16[<=2] a\nstring<=3 s\n").unwrap();
        let p = Program::compile(&d, &["a", "s"]).unwrap();
        let mut w = W::new();
        w.u32(3);
        let mut out = Vec::new();
        w.0.extend_from_slice(&[0; 6]);
        assert_eq!(p.decode(&w.0, &mut out).unwrap_err().reason, "cdr_bound");
        let mut w = W::new();
        w.u32(0).str("abcd");
        assert_eq!(p.decode(&w.0, &mut out).unwrap_err().reason, "cdr_bound");
        // A type that contains itself.
        let d = parse("p/T", b"T t\n").unwrap();
        assert_eq!(Program::compile(&d, &[]), Err(CompileError::TooDeep));
        // Exponential inlining is bounded.
        let mut text = String::from("A0 a\nA0 b\n");
        for k in 0..20 {
            text.push_str(&format!("===\nMSG: p/A{k}\nA{} a\nA{} b\n", k + 1, k + 1));
        }
        text.push_str("===\nMSG: p/A20\nuint8 x\n");
        let d = parse("p/T", text.as_bytes()).unwrap();
        assert_eq!(Program::compile(&d, &[]), Err(CompileError::TooLarge));
        // An empty type is one byte.
        let d = parse("p/T", b"E e\nuint8 x\n===\nMSG: p/E\n").unwrap();
        let p = Program::compile(&d, &["x"]).unwrap();
        p.decode(&[0, 1, 0, 0, 0, 42], &mut out).unwrap();
        assert_eq!(out[0].value, Value::UInt(42));
    }
}
