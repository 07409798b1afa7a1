//! Shared helpers of the integration tests: the binary, scratch folders, golden-file access and error measures.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Command, Output};

use safetensors::{Dtype, SafeTensors};

/// Runs the `nsdp` binary with `args`.
pub fn nsdp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nsdp")).args(args).output().expect("run nsdp")
}

/// An empty scratch folder of this test process named `name`.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("nsdp-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The small golden model's path (tests/golden/small.model.safetensors), as an argument.
pub fn small_model() -> String {
    golden_path("small.model.safetensors").display().to_string()
}

/// Path of a file under `tests/golden/`.
pub fn golden_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name)
}

/// One golden file: float tensors, index tensors and metadata.
pub struct Golden {
    pub floats: HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub ints: HashMap<String, (Vec<usize>, Vec<i64>)>,
    pub metadata: HashMap<String, String>,
}

impl Golden {
    pub fn load(name: &str) -> Golden {
        let bytes = std::fs::read(golden_path(name)).unwrap_or_else(|e| panic!("golden file {name}: {e}"));
        let (_, header) = SafeTensors::read_metadata(&bytes).expect("golden header");
        let metadata = header.metadata().clone().unwrap_or_default();
        let file = SafeTensors::deserialize(&bytes).expect("golden file");
        let (mut floats, mut ints) = (HashMap::new(), HashMap::new());
        for (n, v) in file.iter() {
            let shape = v.shape().to_vec();
            match v.dtype() {
                Dtype::F32 => {
                    let d = v.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
                    floats.insert(n.to_string(), (shape, d));
                }
                Dtype::I64 => {
                    let d = v.data().chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
                    ints.insert(n.to_string(), (shape, d));
                }
                other => panic!("golden tensor {n}: unexpected dtype {other:?}"),
            }
        }
        Golden { floats, ints, metadata }
    }

    pub fn f(&self, name: &str) -> &[f32] {
        &self.floats.get(name).unwrap_or_else(|| panic!("golden lacks {name}")).1
    }

    pub fn shape(&self, name: &str) -> &[usize] {
        &self.floats.get(name).unwrap_or_else(|| panic!("golden lacks {name}")).0
    }

    pub fn points(&self, name: &str) -> Vec<[f32; 3]> {
        self.f(name).chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }

    pub fn idx(&self, name: &str) -> Vec<u32> {
        self.ints.get(name).unwrap_or_else(|| panic!("golden lacks {name}")).1.iter().map(|&v| v as u32).collect()
    }

    pub fn has(&self, name: &str) -> bool {
        self.floats.contains_key(name) || self.ints.contains_key(name)
    }
}

/// ‖a − b‖ / ‖b‖.
pub fn relative_error(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

/// max |a − b|.
pub fn max_abs_error(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max)
}

pub fn flatten(points: &[[f32; 3]]) -> Vec<f32> {
    points.iter().flatten().copied().collect()
}
