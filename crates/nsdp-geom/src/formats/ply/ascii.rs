//! Values of an ascii PLY body: whitespace-separated numbers, lines counted for messages.

use super::header::Scalar;
use super::values::{Fail, Values};

pub(super) struct AsciiValues<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) pos: usize,
    /// 1-based line of the last token.
    pub(super) line: usize,
    /// 1-based line at `pos`.
    pub(super) line_at_pos: usize,
}

impl<'a> AsciiValues<'a> {
    pub(super) fn new(bytes: &'a [u8], pos: usize, line: usize) -> AsciiValues<'a> {
        AsciiValues { bytes, pos, line, line_at_pos: line }
    }

    /// The byte range of the next whitespace-separated token.
    pub(super) fn token(&mut self) -> Option<(usize, usize)> {
        let rest = self.bytes.get(self.pos..)?;
        let skip = rest.iter().position(|b| !b.is_ascii_whitespace())?;
        self.line_at_pos += rest[..skip].iter().filter(|&&b| b == b'\n').count();
        let start = self.pos + skip;
        let len = self.bytes[start..].iter().position(|b| b.is_ascii_whitespace()).unwrap_or(self.bytes.len() - start);
        self.pos = start + len;
        self.line = self.line_at_pos;
        Some((start, start + len))
    }

    pub(super) fn value(&mut self, ty: Scalar) -> Result<(f64, (usize, usize)), Fail> {
        let (start, end) = self.token().ok_or(Fail::End)?;
        let token = &self.bytes[start..end];
        match ty.parse(token) {
            Some(v) => Ok((v, (start, end))),
            None => Err(Fail::Bad(format!("`{}` is not a valid {}", String::from_utf8_lossy(token), ty.name()))),
        }
    }
}

impl Values for AsciiValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail> {
        self.value(ty).map(|(v, _)| v)
    }

    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail> {
        for _ in 0..n {
            self.next(ty)?;
        }
        Ok(())
    }

    fn pos(&self) -> usize {
        self.pos
    }

    fn left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn place(&self) -> String {
        format!(" (line {})", self.line)
    }
}
