//! TD-Net layers for nsdp.
