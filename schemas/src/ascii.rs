//! ASCII in bulk, eight bytes at a time, for the text readers (log format v1's scanner, GPX
//! and NMEA).

/// The value of the first eight bytes of `b` when all are ASCII digits, in a few word
/// operations (the SWAR conversion simdjson uses: pairs, then fours, then the eight),
/// instead of eight dependent multiply-adds. `m·10⁸ + this` equals eight steps of
/// `m·10 + digit`, wrapping or checked alike.
#[inline]
pub fn eight_digits(b: Option<&[u8]>) -> Option<u64> {
    let word = first_word(b)?;
    const HIGH_NIBBLES: u64 = 0xf0f0_f0f0_f0f0_f0f0;
    // Every byte 0x30–0x39: its high nibble is 3, and adding 6 does not carry into it.
    let digits =
        (word & HIGH_NIBBLES) | ((word.wrapping_add(0x0606_0606_0606_0606) & HIGH_NIBBLES) >> 4);
    if digits != 0x3333_3333_3333_3333 {
        return None;
    }
    let v = word - 0x3030_3030_3030_3030;
    let v = v.wrapping_mul(10).wrapping_add(v >> 8);
    let v = ((v & 0x0000_00ff_0000_00ff)
        .wrapping_mul(100 + (1_000_000 << 32))
        .wrapping_add(((v >> 16) & 0x0000_00ff_0000_00ff).wrapping_mul(1 + (10_000 << 32))))
        >> 32;
    Some(v)
}

/// How many of the first eight bytes of `b` a JSON string holds as they are: printable
/// ASCII (0x20–0x7e) other than `"` and `\`. 8 when all are; `None` when fewer than eight
/// bytes remain. Together the tests below flag exactly those bytes up to the first of them:
/// a borrow or carry runs only towards later bytes, and only out of a byte the tests flag
/// (0xff carries in the `+ 1` test, which `word`'s own high bit flags), so the first flag
/// is exact.
#[inline]
pub fn plain_string_bytes(b: Option<&[u8]>) -> Option<usize> {
    let word = first_word(b)?;
    const ONES: u64 = 0x0101_0101_0101_0101;
    const HIGH: u64 = 0x8080_8080_8080_8080;
    let zero = |x: u64| x.wrapping_sub(ONES) & !x;
    let flags = zero(word ^ (ONES * u64::from(b'"')))
        | zero(word ^ (ONES * u64::from(b'\\')))
        // below 0x20
        | (word.wrapping_sub(ONES * 0x20) & !word)
        // 0x7f and above
        | word
        | word.wrapping_add(ONES);
    Some(((flags & HIGH).trailing_zeros() / 8) as usize)
}

/// The first eight bytes of `b` as one little-endian word (the first byte lowest).
#[inline]
fn first_word(b: Option<&[u8]>) -> Option<u64> {
    let mut word = [0; 8];
    word.copy_from_slice(b?.get(..8)?);
    Some(u64::from_le_bytes(word))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_digits_are_their_value_and_anything_else_is_refused() {
        for k in (0..=1_000).chain((0..100_000_000u64).step_by(9_973)) {
            let text = format!("{k:08}");
            assert_eq!(eight_digits(Some(text.as_bytes())), Some(k), "{text}");
        }
        for bad in [
            &b"1234567"[..],
            b"1234567/",
            b"123:5678",
            b"1234 678",
            b"\xb1234567",
        ] {
            assert_eq!(eight_digits(Some(bad)), None, "{bad:?}");
        }
        // Every single byte that is not a digit, in every place.
        for place in 0..8 {
            for byte in (0..=255u8).filter(|b| !b.is_ascii_digit()) {
                let mut text = *b"12345678";
                text[place] = byte;
                assert_eq!(eight_digits(Some(&text)), None, "{text:?}");
            }
        }
    }

    /// The byte-by-byte rule `plain_string_bytes` must agree with.
    fn plain_prefix(b: &[u8]) -> usize {
        b.iter()
            .take_while(|&&c| matches!(c, b' '..=b'~') && c != b'"' && c != b'\\')
            .count()
    }

    #[test]
    fn plain_string_bytes_stop_at_the_first_byte_a_string_cannot_hold_as_it_is() {
        assert_eq!(plain_string_bytes(Some(b"stamp_ns")), Some(8));
        assert_eq!(plain_string_bytes(Some(b"vehicle\"")), Some(7));
        assert_eq!(plain_string_bytes(Some(b"uav-1\":1")), Some(5));
        assert_eq!(plain_string_bytes(Some(b"1234567")), None);
        // Every byte value in every place, after plain bytes.
        for place in 0..8 {
            for byte in 0..=255u8 {
                let mut text = *b"abcdefgh";
                text[place] = byte;
                assert_eq!(
                    plain_string_bytes(Some(&text)),
                    Some(plain_prefix(&text)),
                    "{text:?}"
                );
            }
        }
        // Words with several special bytes (the borrows and carries of one must not hide
        // or invent another before it), from a fixed-seed generator.
        let specials = [0u8, 0x1f, 0x20, b'"', b'\\', 0x7e, 0x7f, 0x80, 0xff, b'a'];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..200_000 {
            let mut text = [0u8; 8];
            for byte in &mut text {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *byte = if state.is_multiple_of(3) {
                    (state >> 8) as u8
                } else {
                    specials[(state >> 8) as usize % specials.len()]
                };
            }
            assert_eq!(
                plain_string_bytes(Some(&text)),
                Some(plain_prefix(&text)),
                "{text:?}"
            );
        }
    }
}
