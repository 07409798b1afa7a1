//! Values of a binary PLY body (little- or big-endian).

use super::header::Scalar;
use super::values::{Fail, Values};

pub(super) struct BinaryValues<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) pos: usize,
    pub(super) big_endian: bool,
}

impl Values for BinaryValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail> {
        let raw = self.bytes.get(self.pos..self.pos + ty.size()).ok_or(Fail::End)?;
        self.pos += ty.size();
        Ok(ty.decode(raw, self.big_endian))
    }

    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail> {
        let len = n.checked_mul(ty.size() as u64).filter(|&len| len <= self.left() as u64).ok_or(Fail::End)?;
        self.pos += len as usize;
        Ok(())
    }

    fn pos(&self) -> usize {
        self.pos
    }

    fn left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn place(&self) -> String {
        String::new()
    }
}
