//! nsdp library.
