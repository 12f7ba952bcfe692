//! ASCII digits in bulk, for the text readers (log format v1's scanner, GPX and NMEA).

/// The value of the first eight bytes of `b` when all are ASCII digits, in a few word
/// operations (the SWAR conversion simdjson uses: pairs, then fours, then the eight),
/// instead of eight dependent multiply-adds. `m·10⁸ + this` equals eight steps of
/// `m·10 + digit`, wrapping or checked alike.
#[inline]
pub fn eight_digits(b: Option<&[u8]>) -> Option<u64> {
    let mut word = [0; 8];
    word.copy_from_slice(b?.get(..8)?);
    let word = u64::from_le_bytes(word);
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
}
