//! nsdp library.
pub mod handles;
