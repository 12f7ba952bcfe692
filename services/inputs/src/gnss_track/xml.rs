//! The XML tokenizer of the GPX reader: the markup of XML 1.0 (<https://www.w3.org/TR/xml/>,
//! section 2) cut into tokens — start, end and empty-element tags, character data,
//! CDATA sections, and the markup a GPX reader skips (comments, processing instructions,
//! the XML declaration, a document type declaration with its internal subset) — from a
//! fixed buffer, every token a slice of it.
//!
//! It is not an XML processor: it does not match end tags to start tags (the reader keeps
//! a depth counter, which hostile nesting cannot grow), expand entities (a reference is
//! left in the text: GPX's numbers and times never need one), or check names beyond where
//! they end. It exists because a general event reader was the GPX reader's floor:
//! `quick-xml` alone took 0.76 s for the 11 M events of 10⁶ track points
//! (docs/PERFORMANCE.md), more than the 1 M points/s the reader is held to.
//!
//! Memory is the buffer, `2 ×` [`MAX_TOKEN_BYTES`]: a token longer than that limit (a tag
//! that never closes, a run of binary junk without a `<`) is an error at its first byte.

use std::io::{self, Read};

/// Longest XML token (a tag with its attributes, a text run, a comment) read, bytes.
pub const MAX_TOKEN_BYTES: usize = 64 * 1024;

/// One token, borrowed from the tokenizer's buffer until the next is asked for.
#[derive(Debug, PartialEq, Eq)]
pub enum Token<'a> {
    /// `<name attributes>` (`empty`: `<name attributes/>`). `name` is the qualified
    /// name as written, `attributes` the raw bytes between it and the tag's end.
    Start {
        /// The element's name, with its prefix if it has one.
        name: &'a [u8],
        /// What follows the name inside the tag.
        attributes: &'a [u8],
        /// An empty-element tag.
        empty: bool,
    },
    /// `</name>`.
    End,
    /// Character data between tags, raw (entity references unexpanded).
    Text(&'a [u8]),
    /// The content of `<![CDATA[…]]>`.
    CData(&'a [u8]),
    /// A comment, processing instruction, XML or document type declaration.
    Skipped,
}

/// Why tokenizing stopped.
#[derive(Debug, thiserror::Error)]
pub enum XmlError {
    /// The source failed.
    #[error("cannot read: {0}")]
    Io(#[from] io::Error),
    /// A token longer than [`MAX_TOKEN_BYTES`].
    #[error("an XML token longer than {MAX_TOKEN_BYTES} bytes")]
    TooLong,
    /// Markup that is not XML.
    #[error("{0}")]
    Malformed(&'static str),
    /// The input ends inside a tag, comment or section.
    #[error("the file ends inside markup")]
    Truncated,
}

/// The local part of a qualified name (`gpx:trkpt` → `trkpt`).
#[inline]
pub fn local_name(name: &[u8]) -> &[u8] {
    // Names are short: a byte loop beats a vectorised search's set-up.
    match name.iter().rposition(|&c| c == b':') {
        Some(at) => name.get(at + 1..).unwrap_or(&[]),
        None => name,
    }
}

/// The attributes of a tag, as (qualified name, raw value) pairs, or what is wrong.
pub fn attributes(mut rest: &[u8]) -> impl Iterator<Item = Result<(&[u8], &[u8]), &'static str>> {
    std::iter::from_fn(move || {
        rest = trim_start(rest);
        if rest.is_empty() {
            return None;
        }
        let Some(eq) = find(rest, 0, [b'='; 3]) else {
            rest = &[];
            return Some(Err("an attribute without a value"));
        };
        let name = trim_end(rest.get(..eq).unwrap_or(&[]));
        let after = trim_start(rest.get(eq + 1..).unwrap_or(&[]));
        let quote = match after.first() {
            Some(&q @ (b'"' | b'\'')) => q,
            _ => {
                rest = &[];
                return Some(Err("an attribute value without quotes"));
            }
        };
        let body = after.get(1..).unwrap_or(&[]);
        let Some(close) = find(body, 0, [quote; 3]) else {
            rest = &[];
            return Some(Err("an attribute value that is not closed"));
        };
        if name.is_empty() || name.iter().any(|b| b.is_ascii_whitespace()) {
            rest = &[];
            return Some(Err("an attribute without a name"));
        }
        rest = body.get(close + 1..).unwrap_or(&[]);
        Some(Ok((name, body.get(..close).unwrap_or(&[]))))
    })
}

#[inline]
fn trim_start(b: &[u8]) -> &[u8] {
    let n = b.iter().take_while(|c| c.is_ascii_whitespace()).count();
    b.get(n..).unwrap_or(&[])
}

#[inline]
fn trim_end(b: &[u8]) -> &[u8] {
    let n = b
        .iter()
        .rev()
        .take_while(|c| c.is_ascii_whitespace())
        .count();
    b.get(..b.len() - n).unwrap_or(&[])
}

/// `b` without leading and trailing XML white space.
#[inline]
pub fn trim(b: &[u8]) -> &[u8] {
    trim_end(trim_start(b))
}

/// [`token_end`] for the tokens of a track point, when they end within `b`: a text run, a
/// start, end or empty-element tag. `None` leaves the token to [`token_end`] (markup
/// starting `<!` or `<?`, a token cut by the buffer's end). It looks at eight bytes at a
/// time ([`find`]) where [`token_end`]'s loops branch on every byte.
#[inline(always)]
fn fast_token_end(b: &[u8]) -> Option<usize> {
    match b.first()? {
        b'<' => {
            if matches!(b.get(1)?, b'!' | b'?') {
                return None;
            }
            // The first `>` outside quoted attribute values, as in [`tag_end`].
            let mut from = 1;
            loop {
                let at = find(b, from, [b'>', b'"', b'\''])?;
                let c = *b.get(at)?;
                if c == b'>' {
                    return Some(at + 1);
                }
                from = find(b, at + 1, [c; 3])? + 1;
            }
        }
        _ => find(b, 0, [b'<'; 3]),
    }
}

/// The first index from `from` on of a byte of `set` in `b`, eight bytes a step: a byte
/// equal to `c` is a zero byte of `word ^ c·0x0101…`, and `(v − 0x0101…) & !v & 0x8080…`
/// marks a word's zero bytes with its lowest mark exact (a borrow moves up, never down),
/// so the lowest mark of the three sets is the first byte of the set.
#[inline(always)]
pub(crate) fn find(b: &[u8], mut from: usize, set: [u8; 3]) -> Option<usize> {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const HIGHS: u64 = 0x8080_8080_8080_8080;
    let zeros = |v: u64| v.wrapping_sub(ONES) & !v & HIGHS;
    let [x, y, z] = set.map(|c| u64::from(c) * ONES);
    while let Some(chunk) = b.get(from..from + 8) {
        let mut word = [0; 8];
        word.copy_from_slice(chunk);
        let word = u64::from_le_bytes(word);
        let marks = zeros(word ^ x) | zeros(word ^ y) | zeros(word ^ z);
        if marks != 0 {
            return Some(from + (marks.trailing_zeros() / 8) as usize);
        }
        from += 8;
    }
    let tail = b.get(from..)?;
    tail.iter()
        .position(|c| set.contains(c))
        .map(|at| from + at)
}

/// Where a token that starts at the buffer's first byte ends (one past its last byte), if
/// it ends within `b`; `at_eof`: nothing follows `b`.
#[inline(never)]
fn token_end(b: &[u8], at_eof: bool) -> Result<Option<usize>, XmlError> {
    let Some(&first) = b.first() else {
        return Ok(None);
    };
    // Tokens are short (a tag, a number): byte loops beat a vectorised search's set-up.
    if first != b'<' {
        // Character data runs to the next `<` or the end of the input.
        return Ok(match b.iter().position(|&c| c == b'<') {
            Some(at) => Some(at),
            None => at_eof.then_some(b.len()),
        });
    }
    if !matches!(b.get(1), Some(b'!' | b'?') | None) {
        return Ok(tag_end(b));
    }
    let find = |from: usize, needle: &[u8]| -> Option<usize> {
        memchr::memmem::find(b.get(from..)?, needle).map(|at| from + at + needle.len())
    };
    let need = |prefix: &[u8]| b.len() < prefix.len() && prefix.starts_with(b);
    if b.starts_with(b"<!--") {
        return Ok(find(4, b"-->"));
    }
    if b.starts_with(b"<![CDATA[") {
        return Ok(find(9, b"]]>"));
    }
    if b.starts_with(b"<?") {
        return Ok(find(2, b"?>"));
    }
    if need(b"<!--") || need(b"<![CDATA[") {
        return Ok(None);
    }
    if b.starts_with(b"<!") {
        // A declaration (`<!DOCTYPE gpx [ … ]>`): its `>` is the first outside quotes and
        // outside the internal subset's brackets.
        let (mut quote, mut depth) = (None, 0u32);
        for (i, &c) in b.iter().enumerate().skip(2) {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), _) => {}
                (None, b'"' | b'\'') => quote = Some(c),
                (None, b'[') => depth += 1,
                (None, b']') => depth = depth.saturating_sub(1),
                (None, b'>') if depth == 0 => return Ok(Some(i + 1)),
                _ => {}
            }
        }
        return Ok(None);
    }
    Ok(tag_end(b))
}

/// Where the tag at `b`'s start ends: its `>` is the first outside quoted attribute values.
fn tag_end(b: &[u8]) -> Option<usize> {
    let mut quote = 0u8;
    for (i, &c) in b.iter().enumerate().skip(1) {
        if quote != 0 {
            if c == quote {
                quote = 0;
            }
        } else if c == b'>' {
            return Some(i + 1);
        } else if c == b'"' || c == b'\'' {
            quote = c;
        }
    }
    None
}

/// The token of `b` (a whole token, as [`token_end`] found it).
#[inline(always)]
fn token(b: &[u8]) -> Result<Token<'_>, XmlError> {
    if b.first() != Some(&b'<') {
        return Ok(Token::Text(b));
    }
    if matches!(b.get(1), Some(b'!' | b'?')) {
        if let Some(content) = b.strip_prefix(b"<![CDATA[") {
            return Ok(Token::CData(
                content.get(..content.len() - 3).unwrap_or(&[]),
            ));
        }
        return Ok(Token::Skipped);
    }
    let inner = b.get(1..b.len() - 1).unwrap_or(&[]);
    if inner.first() == Some(&b'/') {
        return Ok(Token::End);
    }
    let (inner, empty) = match inner.strip_suffix(b"/") {
        Some(inner) => (inner, true),
        None => (inner, false),
    };
    let name_len = inner
        .iter()
        .position(|c| c.is_ascii_whitespace())
        .unwrap_or(inner.len());
    let name = inner.get(..name_len).unwrap_or(&[]);
    match name.first() {
        None => Err(XmlError::Malformed("a tag without a name")),
        Some(c) if c.is_ascii_digit() || matches!(c, b'-' | b'.' | b'<' | b'=') => Err(
            XmlError::Malformed("a tag whose name does not start with a letter"),
        ),
        Some(_) => Ok(Token::Start {
            name,
            attributes: inner.get(name_len..).unwrap_or(&[]),
            empty,
        }),
    }
}

/// A pull tokenizer over `R`.
pub struct Tokenizer<R> {
    read: R,
    buf: Box<[u8]>,
    /// The unread bytes are `buf[start..end]`.
    start: usize,
    end: usize,
    /// Input offset of `buf[0]`.
    base: u64,
    eof: bool,
}

impl<R: Read> Tokenizer<R> {
    /// Tokenizes `read`.
    pub fn new(read: R) -> Self {
        Self {
            read,
            buf: vec![0; 2 * MAX_TOKEN_BYTES].into_boxed_slice(),
            start: 0,
            end: 0,
            base: 0,
            eof: false,
        }
    }

    /// The buffer's size in bytes (all the tokenizer holds).
    pub fn buffer_bytes(&self) -> usize {
        self.buf.len()
    }

    /// Input offset of the next unread byte.
    pub fn position(&self) -> u64 {
        self.base + self.start as u64
    }

    /// Moves the unread bytes to the buffer's start and reads more after them.
    #[inline(never)]
    fn refill(&mut self) -> io::Result<()> {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.base += self.start as u64;
            self.end -= self.start;
            self.start = 0;
        }
        while self.end < self.buf.len() {
            match self.read.read(&mut self.buf[self.end..]) {
                Ok(0) => {
                    self.eof = true;
                    return Ok(());
                }
                Ok(n) => {
                    self.end += n;
                    return Ok(());
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// The next token and the input offset of its first byte; `None` at the end.
    #[inline(always)]
    pub fn next_token(&mut self) -> Result<Option<(u64, Token<'_>)>, XmlError> {
        loop {
            let unread = &self.buf[self.start..self.end];
            let end = match fast_token_end(unread) {
                Some(len) => Some(len),
                None => token_end(unread, self.eof)?,
            };
            if let Some(len) = end {
                if len > MAX_TOKEN_BYTES {
                    return Err(XmlError::TooLong);
                }
                let at = self.position();
                let from = self.start;
                self.start += len;
                return token(&self.buf[from..from + len]).map(|t| Some((at, t)));
            }
            if self.eof {
                return if unread.is_empty() {
                    Ok(None)
                } else {
                    Err(XmlError::Truncated)
                };
            }
            if unread.len() > MAX_TOKEN_BYTES {
                return Err(XmlError::TooLong);
            }
            self.refill()?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tokens(text: &[u8]) -> Result<Vec<(u64, String)>, String> {
        let mut t = Tokenizer::new(text);
        let mut out = Vec::new();
        loop {
            match t.next_token() {
                Ok(None) => return Ok(out),
                Ok(Some((at, token))) => out.push((
                    at,
                    match token {
                        Token::Start {
                            name,
                            attributes,
                            empty,
                        } => format!(
                            "<{}|{}|{empty}>",
                            String::from_utf8_lossy(name),
                            String::from_utf8_lossy(attributes)
                        ),
                        Token::End => "end".to_string(),
                        Token::Text(t) => format!("text {}", String::from_utf8_lossy(t)),
                        Token::CData(t) => format!("cdata {}", String::from_utf8_lossy(t)),
                        Token::Skipped => "skipped".to_string(),
                    },
                )),
                Err(e) => return Err(format!("{e} at {}", t.position())),
            }
        }
    }

    #[test]
    fn markup_and_text_with_their_offsets() {
        let text = b"<?xml version=\"1.0\"?>\n<!DOCTYPE gpx [<!ENTITY a \"<b>\">]><!-- c > -->\
            <g:gpx a='1>2' b=\"x\"><trkpt lat=\"1\"/>te&amp;xt<![CDATA[<x>]]></g:gpx >";
        let got = tokens(text).unwrap();
        let names: Vec<&str> = got.iter().map(|(_, t)| t.as_str()).collect();
        assert_eq!(
            names,
            [
                "skipped",
                "text \n",
                "skipped",
                "skipped",
                "<g:gpx| a='1>2' b=\"x\"|false>",
                "<trkpt| lat=\"1\"|true>",
                "text te&amp;xt",
                "cdata <x>",
                "end"
            ]
        );
        for (at, token) in &got {
            let first = text[*at as usize];
            assert_eq!(first == b'<', !token.starts_with("text"), "{token} at {at}");
        }
        assert_eq!(local_name(b"g:gpx"), b"gpx");
        assert_eq!(local_name(b"trkpt"), b"trkpt");
    }

    #[test]
    fn attributes_with_either_quote_and_their_faults() {
        let all: Vec<_> = attributes(b" lat=\"1.5\"  lon = '2' g:x=\"a>b\" ").collect();
        assert_eq!(
            all,
            [
                Ok((&b"lat"[..], &b"1.5"[..])),
                Ok((&b"lon"[..], &b"2"[..])),
                Ok((&b"g:x"[..], &b"a>b"[..]))
            ]
        );
        for bad in [
            &b" lat"[..],
            b" lat=1",
            b" lat=\"1",
            b" =\"1\"",
            b" a b=\"1\"",
        ] {
            assert!(
                attributes(bad).any(|a| a.is_err()),
                "{}",
                String::from_utf8_lossy(bad)
            );
        }
    }

    /// Tricky markup, whole and cut at every byte, from every byte on: wherever the fast
    /// path finds a token's end, the general path finds the same; and `find` is a plain
    /// search.
    #[test]
    fn the_fast_path_ends_every_token_where_the_general_path_does() {
        let tricky: &[&[u8]] = &[
            b"<trkpt lat=\"31.5\" lon=\"104.5\"><ele>1</ele></trkpt>\n",
            b"<gpx:trkpt gpx:lon = '104.5'\tlat=\"3>1\"\r\n/><gpx:ele >  2.5 </gpx:ele\n>",
            b"<a b='x\"y>' c=\"'>'\"/></a  ><![CDATA[ <b>]]> ]]><!-- <c> --><?pi > ?>",
            b"<!DOCTYPE gpx [<!ENTITY e \"<x>\">]><e>&e;&amp;&#62;</e>< a><1a></>",
            b"<time>2026-05-28T20:26:40.125Z</time><a b=\"unclosed><c d='x>\"'>",
            b"text with > and ' and \" but no lt",
            b"<<<>>>''\"\"<a/ b><a b=c><a =\"1\">",
        ];
        let mut state: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut inputs: Vec<Vec<u8>> = tricky.iter().map(|t| t.to_vec()).collect();
        for _ in 0..200 {
            let mut m = tricky[(next() % tricky.len() as u64) as usize].to_vec();
            for _ in 0..(next() % 6) {
                let at = (next() % m.len() as u64) as usize;
                m[at] = b"<>/'\"=! ?[]-x1"[(next() % 14) as usize];
            }
            inputs.push(m);
        }
        let mut fast_found = 0;
        for input in &inputs {
            for from in 0..input.len() {
                for to in from..=input.len() {
                    let b = &input[from..to];
                    if let Some(n) = fast_token_end(b) {
                        fast_found += 1;
                        for at_eof in [false, true] {
                            assert_eq!(
                                token_end(b, at_eof).ok().flatten(),
                                Some(n),
                                "{:?}",
                                String::from_utf8_lossy(b)
                            );
                        }
                    }
                }
            }
            for set in [[b'<'; 3], [b'>', b'"', b'\''], [b'='; 3]] {
                for start in 0..=input.len() + 1 {
                    let plain = input
                        .get(start..)
                        .and_then(|rest| rest.iter().position(|c| set.contains(c)))
                        .map(|at| start + at);
                    assert_eq!(find(input, start, set), plain);
                }
            }
        }
        assert!(fast_found > 50_000, "{fast_found}");
    }

    #[test]
    fn tokens_across_refills_are_whole_and_the_limit_holds() {
        // Many points: tokens fall across the buffer's refills; the offsets stay exact.
        let point = b"<trkpt lat=\"31.5\" lon=\"104.5\"><ele>1</ele></trkpt>\n";
        let text: Vec<u8> = point.repeat(10_000);
        let got = tokens(&text).unwrap();
        // <trkpt>, <ele>, 1, </ele>, </trkpt>, the newline.
        assert_eq!(got.len(), 10_000 * 6);
        for (k, (at, _)) in got.iter().enumerate().step_by(6) {
            assert_eq!(*at as usize, k / 6 * point.len());
        }
        // A tag that never closes, a text run without `<`: refused, not buffered.
        let mut open = b"<gpx><trkpt lat=\"".to_vec();
        open.extend(std::iter::repeat_n(b'1', 3 * MAX_TOKEN_BYTES));
        assert!(tokens(&open).unwrap_err().contains("longer than"));
        let mut junk = b"<gpx>".to_vec();
        junk.extend(std::iter::repeat_n(b'x', 3 * MAX_TOKEN_BYTES));
        assert!(tokens(&junk).unwrap_err().contains("longer than"));
        // Truncated markup is said; truncated text is text.
        assert!(tokens(b"<gpx><trk").unwrap_err().contains("ends inside"));
        assert!(
            tokens(b"<gpx><!-- a -")
                .unwrap_err()
                .contains("ends inside")
        );
        assert_eq!(tokens(b"<gpx>12").unwrap().len(), 2);
        assert!(tokens(b"<gpx>< a>").unwrap_err().contains("without a name"));
        assert!(tokens(b"<1a>").unwrap_err().contains("start with a letter"));
    }
}
