//! The tensors the loader asks for under the released configuration are exactly the release checkpoint's
//! state-dict names and shapes (`shared/reference/official-state-dict.txt`), `num_batches_tracked` dropped
//! (SPEC 3).

use std::collections::BTreeMap;
use std::path::PathBuf;

use nsdp_nn::store::TensorStore;
use nsdp_nn::{Config, Network, TdNet};

/// `shared/` sits beside the repository root (the crate is `crates/nsdp-nn`).
fn reference() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/reference/official-state-dict.txt")
}

/// `name (d0, d1, ...)` lines into a map name → shape.
fn parse(text: &str) -> BTreeMap<String, Vec<usize>> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let (name, shape) = line.split_once(' ').unwrap_or_else(|| panic!("line `{line}`"));
            let dims = shape.trim().trim_start_matches('(').trim_end_matches(')');
            let dims = dims.split(',').map(str::trim).filter(|d| !d.is_empty()).map(|d| d.parse().unwrap()).collect();
            (name.to_string(), dims)
        })
        .filter(|(name, _)| !name.ends_with("num_batches_tracked"))
        .collect()
}

#[test]
fn the_loader_asks_for_the_release_checkpoints_names_and_shapes() {
    let path = reference();
    let Ok(text) = std::fs::read_to_string(&path) else {
        println!("skipped: {} is absent (shared/ is not beside this checkout)", path.display());
        return;
    };
    let release = parse(&text);
    assert!(release.len() > 600, "{} names in {}", release.len(), path.display());

    let store = TensorStore::portable(0);
    let root = store.root();
    let config = Config::released();
    for network in [Network::Backward, Network::Forward] {
        TdNet::load(&root.pp(network.tensor_prefix()), &config, network).expect("portable store invents every tensor");
    }
    let asked: BTreeMap<String, Vec<usize>> = store.tensors().into_iter().map(|(n, s, _)| (n, s)).collect();

    let missing: Vec<&String> = release.keys().filter(|n| !asked.contains_key(*n)).collect();
    let extra: Vec<&String> = asked.keys().filter(|n| !release.contains_key(*n)).collect();
    assert!(missing.is_empty(), "{} release tensors the loader never reads, e.g. {:?}", missing.len(), &missing);
    assert!(extra.is_empty(), "{} tensors the loader wants that the release lacks: {:?}", extra.len(), &extra);
    for (name, shape) in &release {
        // Conv1d weights are `[out, in, 1]` in the release and read as linears `[out, in]` (SPEC 2).
        let wanted = &asked[name];
        let same = shape == wanted || (shape.len() == 3 && shape[2] == 1 && shape[..2] == wanted[..]);
        assert!(same, "{name}: release {shape:?}, loader {wanted:?}");
    }
    println!("{} tensors: names and shapes agree with {}", release.len(), path.display());
}
