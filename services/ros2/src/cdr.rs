//! CDR (little endian, classic/XCDR1 as Fast CDR writes it for rmw_zenoh's `DDS_CDR`
//! mode) of the two messages boresight publishes. A payload starts with the
//! encapsulation header `00 01 00 00` (CDR_LE); each primitive is aligned to its own
//! size counted from the end of that header; a string is its u32 length including the
//! terminating NUL, its bytes, then the NUL; a sequence is its u32 element count then the
//! elements.

/// The encapsulation header of little-endian CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A value that CDR (or a C reader) cannot carry.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// A string holds a NUL, which C readers would cut it at.
    #[error("string {0:?} holds a NUL")]
    Nul(String),
    /// A string or sequence is longer than u32 counts.
    #[error("a string or sequence longer than 2^32 - 1")]
    TooLong,
}

/// ROS time: seconds and nanoseconds since the Unix epoch, UTC (`builtin_interfaces/msg/Time`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second, < 10⁹.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Header {
    /// When the data was valid, UTC.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child's origin in the parent, metres.
    pub translation_m: [f64; 3],
    /// The child's orientation in the parent, quaternion `[x, y, z, w]` (ROS order).
    pub rotation_xyzw: [f64; 4],
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// The value.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DiagnosticStatus {
    /// OK 0, WARN 1, ERROR 2, STALE 3.
    pub level: u8,
    /// What is reported on.
    pub name: String,
    /// A human-readable summary.
    pub message: String,
    /// The hardware it is about.
    pub hardware_id: String,
    /// Named values.
    pub values: Vec<KeyValue>,
}

/// The CDR writer, aligned relative to the end of the encapsulation header.
struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    fn new() -> Self {
        Self {
            buf: CDR_LE_HEADER.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - CDR_LE_HEADER.len();
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn len(&mut self, n: usize) -> Result<(), CdrError> {
        self.u32(u32::try_from(n).map_err(|_| CdrError::TooLong)?);
        Ok(())
    }

    fn string(&mut self, s: &str) -> Result<(), CdrError> {
        if s.contains('\0') {
            return Err(CdrError::Nul(s.to_owned()));
        }
        self.len(s.len() + 1)?;
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }

    fn header(&mut self, h: &Header) -> Result<(), CdrError> {
        self.i32(h.stamp.sec);
        self.u32(h.stamp.nanosec);
        self.string(&h.frame_id)
    }
}

/// A `tf2_msgs/msg/TFMessage` payload.
pub fn tf_message(transforms: &[TransformStamped]) -> Result<Vec<u8>, CdrError> {
    let mut w = Writer::new();
    w.len(transforms.len())?;
    for t in transforms {
        w.header(&t.header)?;
        w.string(&t.child_frame_id)?;
        for v in t.translation_m {
            w.f64(v);
        }
        for v in t.rotation_xyzw {
            w.f64(v);
        }
    }
    Ok(w.buf)
}

/// A `diagnostic_msgs/msg/DiagnosticArray` payload.
pub fn diagnostic_array(header: &Header, status: &[DiagnosticStatus]) -> Result<Vec<u8>, CdrError> {
    let mut w = Writer::new();
    w.header(header)?;
    w.len(status.len())?;
    for s in status {
        w.u8(s.level);
        w.string(&s.name)?;
        w.string(&s.message)?;
        w.string(&s.hardware_id)?;
        w.len(s.values.len())?;
        for kv in &s.values {
            w.string(&kv.key)?;
            w.string(&kv.value)?;
        }
    }
    Ok(w.buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Byte by byte, from the CDR rules: one transform, frame ids "a" and "bc".
    #[test]
    fn tf_message_layout() {
        let t = TransformStamped {
            header: Header {
                stamp: Time { sec: 2, nanosec: 3 },
                frame_id: "a".into(),
            },
            child_frame_id: "bc".into(),
            translation_m: [1.0, 2.0, 3.0],
            rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        };
        let b = tf_message(&[t]).unwrap();
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1u32.to_le_bytes()); // count, offset 0
        want.extend_from_slice(&2i32.to_le_bytes()); // sec, 4
        want.extend_from_slice(&3u32.to_le_bytes()); // nanosec, 8
        want.extend_from_slice(&2u32.to_le_bytes()); // "a\0" length, 12
        want.extend_from_slice(b"a\0"); // 16..18
        want.extend_from_slice(&[0, 0]); // pad to 20
        want.extend_from_slice(&3u32.to_le_bytes()); // "bc\0", 20
        want.extend_from_slice(b"bc\0"); // 24..27
        want.extend_from_slice(&[0; 5]); // pad to 32 for f64
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(b, want);
        assert_eq!(b.len(), 4 + 32 + 56);
    }

    #[test]
    fn diagnostic_array_layout() {
        let h = Header {
            stamp: Time { sec: 1, nanosec: 0 },
            frame_id: String::new(),
        };
        let s = DiagnosticStatus {
            level: 2,
            name: "n".into(),
            message: "m".into(),
            hardware_id: "h".into(),
            values: vec![KeyValue {
                key: "k".into(),
                value: "v".into(),
            }],
        };
        let b = diagnostic_array(&h, &[s]).unwrap();
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1i32.to_le_bytes());
        want.extend_from_slice(&0u32.to_le_bytes());
        want.extend_from_slice(&1u32.to_le_bytes()); // "" is its NUL
        want.push(0);
        want.extend_from_slice(&[0; 3]); // pad to 16
        want.extend_from_slice(&1u32.to_le_bytes()); // one status, 16
        want.push(2); // level, 20
        want.extend_from_slice(&[0; 3]); // pad to 24
        for s in ["n", "m", "h"] {
            want.extend_from_slice(&2u32.to_le_bytes());
            want.extend_from_slice(s.as_bytes());
            want.extend_from_slice(&[0, 0, 0]); // NUL + pad
        }
        want.extend_from_slice(&1u32.to_le_bytes()); // one value
        for s in ["k", "v"] {
            want.extend_from_slice(&2u32.to_le_bytes());
            want.extend_from_slice(s.as_bytes());
            want.extend_from_slice(&[0, 0, 0]);
        }
        want.truncate(want.len() - 2); // no padding after the last byte
        assert_eq!(b, want);
    }

    #[test]
    fn nul_in_a_string_is_refused() {
        let h = Header {
            stamp: Time::default(),
            frame_id: "a\0b".into(),
        };
        assert!(matches!(diagnostic_array(&h, &[]), Err(CdrError::Nul(_))));
    }
}
