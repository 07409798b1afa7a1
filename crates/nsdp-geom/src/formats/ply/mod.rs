//! PLY (ascii, binary little- and big-endian) in and out (SPEC 9).
//!
//! Hand-written rather than a crate: a PLY written back from a PLY must be the input byte for byte but for the
//! positions and normals, which a reader that decodes to values and encodes them again cannot promise. So
//! [`parse`] keeps the file and where its `vertex` records start; [`write_like`] copies the file and overwrites
//! `x y z` (and `nx ny nz`) in place, in their declared types and byte order, or for ascii token for token,
//! keeping a value's original bytes or text wherever the value did not change.
//!
//! Read: element `vertex` with scalar `x y z` (any numeric type), element `face` with the list `vertex_indices`
//! (or `vertex_index`) of any integer types, polygons fan-triangulated as (0, i, i + 1) in file order. Names and
//! keywords are case-exact, as in the PLY spec. Records are numbered from 0 in errors, as PLY indices are.
//!
//! After the last element, binary bytes are tolerated and written back as they were (padding cannot be told from
//! data), and so is ascii whitespace; an ascii value there is an error, since it means the header's counts do
//! not match the data. Integer-typed positions or normals are read as numbers and written back as `float` (a
//! deformed position is no integer); the header then says so in a comment.
//!
//! Normals are the vertex's scalar `nx ny nz` (all three, or none is taken). A written normal is recomputed as
//! [`super::normals`] says, but only where a face it averages over moved: an unchanged neighbourhood keeps the
//! file's normal as it was, so a file written with its own positions is the input byte for byte.

mod ascii;
mod binary;
mod header;
mod read;
#[cfg(test)]
mod tests;
mod values;
mod write;

pub(crate) use read::{parse, PlySource};
pub(crate) use write::{write_like, write_plain};
