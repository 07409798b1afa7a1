//! Geometry for nsdp.
