//! Embeds `models/default.safetensors` when it exists (see `nsdp::EMBEDDED_MODEL`).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(nsdp_default_model)");
    println!("cargo:rerun-if-changed=models/default.safetensors");
    if std::path::Path::new("models/default.safetensors").exists() {
        println!("cargo:rustc-cfg=nsdp_default_model");
    }
}
