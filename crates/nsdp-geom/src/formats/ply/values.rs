//! The values of a PLY body one after another, whatever its encoding: the interface the record reader uses.

use super::header::Scalar;

/// Why a value could not be read.
pub(super) enum Fail {
    /// The data ended.
    End,
    /// The value is malformed; the message says how.
    Bad(String),
}

/// The values of a body, one after another, ascii or binary.
pub(super) trait Values {
    /// The next value, read as `ty`.
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail>;
    /// Skips `n` values of type `ty`.
    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail>;
    /// Byte offset of the next unread byte.
    fn pos(&self) -> usize;
    /// Bytes left.
    fn left(&self) -> usize;
    /// Where the last value was, for messages: ` (line N)` for ascii.
    fn place(&self) -> String;

    /// A list's length, read as `ty`.
    fn list_len(&mut self, ty: Scalar) -> Result<u64, Fail> {
        let n = self.next(ty)?;
        if n < 0.0 {
            return Err(Fail::Bad(format!("list length {n} is negative")));
        }
        Ok(n as u64)
    }
}
