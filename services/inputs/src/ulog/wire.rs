//! The ULog container: the header, the stream of messages (`message_header_s` + body,
//! with appended data), the format definitions and the byte layout of a field found by
//! name in them. Nothing here knows a PX4 topic.

use std::collections::HashMap;
use std::io::{self, Read};

/// The file magic: "ULog" then 0x01 0x12 0x35 (spec, "Header Section").
pub const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];

/// Length of the header section: magic, version, timestamp.
pub const HEADER_LEN: usize = 16;

/// Length of `message_header_s` (`msg_size` u16, `msg_type` u8).
const MSG_HEADER_LEN: usize = 3;

/// Largest total size of the format definitions kept, bytes: PX4's whole set is about
/// 100 kB, so this only stops a file that defines formats without end.
const MAX_FORMAT_BYTES: usize = 16 << 20;

/// Deepest nesting of format definitions followed (PX4 nests two or three deep); deeper
/// is taken for a cycle, which the spec forbids.
const MAX_NESTING: usize = 16;

/// A basic type of the spec's table ("Data types").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prim {
    /// `int8_t`.
    I8,
    /// `uint8_t`.
    U8,
    /// `int16_t`.
    I16,
    /// `uint16_t`.
    U16,
    /// `int32_t`.
    I32,
    /// `uint32_t`.
    U32,
    /// `int64_t`.
    I64,
    /// `uint64_t`.
    U64,
    /// `float`.
    F32,
    /// `double`.
    F64,
    /// `bool`.
    Bool,
    /// `char`.
    Char,
}

impl Prim {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "int8_t" => Self::I8,
            "uint8_t" => Self::U8,
            "int16_t" => Self::I16,
            "uint16_t" => Self::U16,
            "int32_t" => Self::I32,
            "uint32_t" => Self::U32,
            "int64_t" => Self::I64,
            "uint64_t" => Self::U64,
            "float" => Self::F32,
            "double" => Self::F64,
            "bool" => Self::Bool,
            "char" => Self::Char,
            _ => return None,
        })
    }

    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 | Self::Bool | Self::Char => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }
}

/// Where a basic-typed field lies in a data message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Byte offset from the start of the message's data (after `msg_id`).
    pub offset: usize,
    /// Element type.
    pub prim: Prim,
    /// Elements (1 for a scalar).
    pub len: usize,
}

impl Field {
    fn bytes<const N: usize>(&self, data: &[u8], index: usize) -> Option<[u8; N]> {
        if index >= self.len {
            return None;
        }
        let start = self.offset.checked_add(index.checked_mul(N)?)?;
        data.get(start..start.checked_add(N)?)?.try_into().ok()
    }

    /// Element `index` as f64 (any numeric type); `None` when the data is too short.
    pub fn f64_at(&self, data: &[u8], index: usize) -> Option<f64> {
        Some(match self.prim {
            Prim::I8 => f64::from(i8::from_le_bytes(self.bytes::<1>(data, index)?)),
            Prim::U8 | Prim::Bool | Prim::Char => f64::from(self.bytes::<1>(data, index)?[0]),
            Prim::I16 => f64::from(i16::from_le_bytes(self.bytes(data, index)?)),
            Prim::U16 => f64::from(u16::from_le_bytes(self.bytes(data, index)?)),
            Prim::I32 => f64::from(i32::from_le_bytes(self.bytes(data, index)?)),
            Prim::U32 => f64::from(u32::from_le_bytes(self.bytes(data, index)?)),
            Prim::I64 => i64::from_le_bytes(self.bytes(data, index)?) as f64,
            Prim::U64 => u64::from_le_bytes(self.bytes(data, index)?) as f64,
            Prim::F32 => f64::from(f32::from_le_bytes(self.bytes(data, index)?)),
            Prim::F64 => f64::from_le_bytes(self.bytes(data, index)?),
        })
    }

    /// Element `index` as f32 (a `float` field read exactly, others converted).
    pub fn f32_at(&self, data: &[u8], index: usize) -> Option<f32> {
        match self.prim {
            Prim::F32 => Some(f32::from_le_bytes(self.bytes(data, index)?)),
            _ => self.f64_at(data, index).map(|v| v as f32),
        }
    }

    /// Element `index` of an unsigned or non-negative integer field as u64; `None` for a
    /// float field, a negative value or short data.
    pub fn u64_at(&self, data: &[u8], index: usize) -> Option<u64> {
        match self.prim {
            Prim::U8 | Prim::Bool | Prim::Char => Some(u64::from(self.bytes::<1>(data, index)?[0])),
            Prim::U16 => Some(u64::from(u16::from_le_bytes(self.bytes(data, index)?))),
            Prim::U32 => Some(u64::from(u32::from_le_bytes(self.bytes(data, index)?))),
            Prim::U64 => Some(u64::from_le_bytes(self.bytes(data, index)?)),
            Prim::I8 => u64::try_from(i8::from_le_bytes(self.bytes::<1>(data, index)?)).ok(),
            Prim::I16 => u64::try_from(i16::from_le_bytes(self.bytes(data, index)?)).ok(),
            Prim::I32 => u64::try_from(i32::from_le_bytes(self.bytes(data, index)?)).ok(),
            Prim::I64 => u64::try_from(i64::from_le_bytes(self.bytes(data, index)?)).ok(),
            Prim::F32 | Prim::F64 => None,
        }
    }
}

/// One field of a format definition: `type[array_length] name`.
#[derive(Clone, Debug)]
struct FieldDef {
    ty: String,
    array: Option<usize>,
    name: String,
}

/// Why a field's layout could not be found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LayoutError {
    /// The format has no such field (absent from this PX4 version): not an error of the
    /// file.
    Absent,
    /// The definitions are unusable (an undefined type, a cycle, a size past any message).
    Bad(String),
}

/// The format definitions ('F' messages) seen so far, by message name.
#[derive(Debug, Default)]
pub struct Formats {
    defs: HashMap<String, Vec<FieldDef>>,
    bytes: usize,
}

impl Formats {
    /// Adds one 'F' message body (`message_name:field0;field1;`). `Err` names what is wrong.
    pub fn add(&mut self, body: &[u8]) -> Result<(), String> {
        let text =
            std::str::from_utf8(body).map_err(|_| "the definition is not UTF-8".to_string())?;
        let (name, fields) = text
            .split_once(':')
            .ok_or_else(|| format!("no ':' in {:?}", clip(text)))?;
        if name.is_empty() {
            return Err("an empty message name".into());
        }
        if self.bytes.saturating_add(body.len()) > MAX_FORMAT_BYTES {
            return Err(format!(
                "more than {MAX_FORMAT_BYTES} bytes of format definitions: {name} is not kept"
            ));
        }
        let mut defs = Vec::new();
        for field in fields.split(';').filter(|f| !f.trim().is_empty()) {
            let (ty, fname) = field
                .trim()
                .rsplit_once(' ')
                .ok_or_else(|| format!("{name}: field {:?} has no type", clip(field)))?;
            let (ty, array) = match ty.split_once('[') {
                None => (ty.trim(), None),
                Some((base, rest)) => {
                    let n = rest
                        .strip_suffix(']')
                        .and_then(|n| n.parse::<usize>().ok())
                        .ok_or_else(|| format!("{name}: bad array length in {:?}", clip(field)))?;
                    (base.trim(), Some(n))
                }
            };
            defs.push(FieldDef {
                ty: ty.to_string(),
                array,
                name: fname.to_string(),
            });
        }
        if defs.is_empty() {
            return Err(format!("{name} has no field"));
        }
        self.bytes += body.len();
        self.defs.insert(name.to_string(), defs);
        Ok(())
    }

    /// Size in bytes of a type (basic or defined), with `sizes` memoising defined ones so
    /// that wide nesting costs one walk per type.
    fn size_of(
        &self,
        ty: &str,
        depth: usize,
        sizes: &mut HashMap<String, usize>,
    ) -> Result<usize, LayoutError> {
        if let Some(p) = Prim::from_name(ty) {
            return Ok(p.size());
        }
        if let Some(&s) = sizes.get(ty) {
            return Ok(s);
        }
        if depth > MAX_NESTING {
            return Err(LayoutError::Bad(format!(
                "nesting deeper than {MAX_NESTING} at {ty} (a cycle?)"
            )));
        }
        let defs = self
            .defs
            .get(ty)
            .ok_or_else(|| LayoutError::Bad(format!("type {ty} is not defined")))?;
        let mut total: usize = 0;
        for f in defs {
            let one = self.size_of(&f.ty, depth + 1, sizes)?;
            total = one
                .checked_mul(f.array.unwrap_or(1))
                .and_then(|s| total.checked_add(s))
                .filter(|&s| s <= usize::from(u16::MAX))
                .ok_or_else(|| {
                    LayoutError::Bad(format!("{ty} is larger than any message can hold"))
                })?;
        }
        sizes.insert(ty.to_string(), total);
        Ok(total)
    }

    /// The layout of field `path` (`name` or `nested.name`, padding fields never matched)
    /// in message `message`. Array elements of a nested type are not addressed (no PX4
    /// topic this reader maps needs them).
    pub fn field(&self, message: &str, path: &str) -> Result<Field, LayoutError> {
        let mut sizes = HashMap::new();
        let mut ty = message;
        let mut offset = 0usize;
        let mut parts = path.split('.').peekable();
        while let Some(part) = parts.next() {
            let defs = self
                .defs
                .get(ty)
                .ok_or_else(|| LayoutError::Bad(format!("type {ty} is not defined")))?;
            let mut found = None;
            for f in defs {
                if f.name == part && !f.name.starts_with("_padding") {
                    found = Some(f);
                    break;
                }
                let size = self.size_of(&f.ty, 1, &mut sizes)?;
                offset = size
                    .checked_mul(f.array.unwrap_or(1))
                    .and_then(|s| offset.checked_add(s))
                    .ok_or_else(|| LayoutError::Bad(format!("{ty} overflows")))?;
            }
            let f = found.ok_or(LayoutError::Absent)?;
            if parts.peek().is_none() {
                let prim = Prim::from_name(&f.ty).ok_or(LayoutError::Absent)?;
                let len = f.array.unwrap_or(1);
                prim.size()
                    .checked_mul(len)
                    .and_then(|s| s.checked_add(offset))
                    .filter(|&e| e <= usize::from(u16::MAX))
                    .ok_or_else(|| {
                        LayoutError::Bad(format!("{message}.{path} lies past any message"))
                    })?;
                return Ok(Field { offset, prim, len });
            }
            if f.array.is_some() {
                return Err(LayoutError::Absent);
            }
            ty = &f.ty;
        }
        Err(LayoutError::Absent)
    }
}

fn clip(text: &str) -> &str {
    match text.char_indices().nth(60) {
        Some((i, _)) => &text[..i],
        None => text,
    }
}

/// One step of the message stream.
#[derive(Debug)]
pub enum Next<'a> {
    /// A whole message: its byte offset, `msg_type` and body.
    Message {
        /// Offset of its `message_header_s`.
        offset: u64,
        /// `msg_type`.
        kind: u8,
        /// The `msg_size` bytes after the header.
        body: &'a [u8],
    },
    /// A message cut off where appended data begins (the logger stopped mid-message).
    Cut {
        /// Offset of the cut message.
        offset: u64,
        /// Where the appended data begins.
        appended_at: u64,
    },
    /// The end of the file, or where reading stopped (`Some(why)`).
    End(Option<String>),
}

/// The messages of a ULog after its header, in file order, through one reused buffer of
/// at most 64 KiB (a `msg_size` is a u16: no length the file claims can ask for more).
#[derive(Debug)]
pub struct Stream<R> {
    reader: R,
    offset: u64,
    buf: Vec<u8>,
    /// Offsets where appended data begins (spec, 'B'), ascending, not yet reached.
    appended: Vec<u64>,
    ended: bool,
}

/// The header section.
#[derive(Clone, Copy, Debug)]
pub struct Header {
    /// File format version (1 today; later ones are read too, as the spec asks).
    pub version: u8,
}

impl<R: Read> Stream<R> {
    /// Reads and checks the header. `Err` says why this is not a ULog.
    pub fn new(mut reader: R) -> Result<(Self, Header), String> {
        let mut head = [0u8; HEADER_LEN];
        let got = fill(&mut reader, &mut head).map_err(|e| format!("cannot read: {e}"))?;
        let seen = got.min(MAGIC.len());
        if head.get(..seen) != MAGIC.get(..seen) || got == 0 {
            return Err("no ULog magic (\"ULog\" 01 12 35) at its start".to_string());
        }
        if got < HEADER_LEN {
            return Err(format!(
                "the file ends inside the 16-byte header ({got} bytes)"
            ));
        }
        let header = Header { version: head[7] };
        Ok((
            Self {
                reader,
                offset: HEADER_LEN as u64,
                buf: Vec::with_capacity(usize::from(u16::MAX) + MSG_HEADER_LEN),
                appended: Vec::new(),
                ended: false,
            },
            header,
        ))
    }

    /// Takes the flag bits' appended-data offsets into account.
    pub fn set_appended(&mut self, offsets: impl IntoIterator<Item = u64>) {
        let here = self.offset;
        self.appended = offsets.into_iter().filter(|&o| o > here).collect();
        self.appended.sort_unstable();
        self.appended.dedup();
    }

    /// The next message.
    pub fn next(&mut self) -> Next<'_> {
        if self.ended {
            return Next::End(None);
        }
        let start = self.offset;
        let limit = self
            .appended
            .first()
            .map_or(u64::MAX, |&a| a.saturating_sub(start));
        let head_len = usize::try_from(limit.min(MSG_HEADER_LEN as u64)).unwrap_or(MSG_HEADER_LEN);
        let mut head = [0u8; MSG_HEADER_LEN];
        let got = match fill(&mut self.reader, &mut head[..head_len]) {
            Ok(n) => n,
            Err(e) => return self.stop(format!("read error at byte {start}: {e}")),
        };
        if got == 0 && head_len > 0 {
            self.ended = true;
            return Next::End(None);
        }
        if got < MSG_HEADER_LEN {
            if got == head_len {
                return self.cut(start);
            }
            return self.stop(format!(
                "the file ends inside a message header at byte {start} (a truncated log)"
            ));
        }
        let size = usize::from(u16::from_le_bytes([head[0], head[1]]));
        let kind = head[2];
        let room = limit.saturating_sub(MSG_HEADER_LEN as u64);
        if (size as u64) > room {
            // The body runs into appended data: what is left of it up to there is junk.
            let skip = usize::try_from(room).unwrap_or(0);
            self.buf.resize(skip, 0);
            if let Err(e) = fill(&mut self.reader, &mut self.buf) {
                return self.stop(format!("read error at byte {start}: {e}"));
            }
            return self.cut(start);
        }
        self.buf.resize(size, 0);
        match fill(&mut self.reader, &mut self.buf) {
            Ok(n) if n == size => {}
            Ok(n) => {
                return self.stop(format!(
                    "the file ends inside a '{}' message at byte {start} ({n} of its {size} bytes)",
                    printable(kind)
                ));
            }
            Err(e) => return self.stop(format!("read error at byte {start}: {e}")),
        }
        self.offset = start + (MSG_HEADER_LEN + size) as u64;
        while self.appended.first().is_some_and(|&a| a <= self.offset) {
            self.appended.remove(0);
        }
        Next::Message {
            offset: start,
            kind,
            body: &self.buf,
        }
    }

    fn cut(&mut self, start: u64) -> Next<'_> {
        let at = self.appended.first().copied().unwrap_or(start);
        if !self.appended.is_empty() {
            self.appended.remove(0);
        }
        self.offset = at;
        Next::Cut {
            offset: start,
            appended_at: at,
        }
    }

    fn stop(&mut self, why: String) -> Next<'_> {
        self.ended = true;
        Next::End(Some(why))
    }
}

/// The character of a `msg_type`, for messages.
pub fn printable(kind: u8) -> char {
    if kind.is_ascii_graphic() {
        char::from(kind)
    } else {
        '?'
    }
}

/// Reads until `buf` is full or the input ends; returns how many bytes were read.
fn fill(reader: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match reader.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}
