//! Name-driven access to the tensors of a model file, with shape checks at load time.

use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::fmt;

use safetensors::{Dtype, SafeTensors};

/// Why a model file could not be loaded.
#[derive(Debug, Clone, PartialEq)]
pub enum LoadError {
    /// The bytes are not a safetensors file.
    NotSafetensors(String),
    /// `__metadata__` lacks a key or holds a bad value.
    Metadata(String),
    /// A tensor the configuration needs is absent.
    Missing { name: String, expected: Vec<usize> },
    /// A tensor has another shape than the configuration implies.
    Shape { name: String, expected: Vec<usize>, found: Vec<usize> },
    /// A tensor is stored in a type nsdp cannot widen to float32.
    Dtype { name: String, dtype: String },
    /// The file holds tensors the configuration does not use.
    Unexpected(Vec<String>),
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LoadError::NotSafetensors(why) => write!(f, "not a safetensors model file: {why}"),
            LoadError::Metadata(why) => write!(f, "model metadata: {why}"),
            LoadError::Missing { name, expected } => {
                write!(f, "model lacks tensor `{name}` (expected shape {expected:?})")
            }
            LoadError::Shape { name, expected, found } => {
                write!(f, "tensor `{name}`: expected shape {expected:?}, found {found:?}")
            }
            LoadError::Dtype { name, dtype } => {
                write!(f, "tensor `{name}`: dtype {dtype} is not supported (F32, F16, BF16 are)")
            }
            LoadError::Unexpected(names) => {
                let shown: Vec<&str> = names.iter().take(3).map(String::as_str).collect();
                write!(
                    f,
                    "model holds {} tensor(s) its nsdp.config does not use, e.g. `{}`",
                    names.len(),
                    shown.join("`, `")
                )
            }
        }
    }
}

impl std::error::Error for LoadError {}

/// A tensor's shape and float32 values.
type Tensor = (Vec<usize>, Vec<f32>);

/// The tensors of one safetensors file, widened to float32, with a record of which were read.
pub struct TensorStore {
    tensors: RefCell<HashMap<String, Tensor>>,
    metadata: HashMap<String, String>,
    used: RefCell<BTreeSet<String>>,
    /// Scalars in the file (or invented so far).
    parameters: usize,
    /// Set for a store that invents every requested tensor from `(name, seed)` (see [`crate::portable`]).
    portable_seed: Option<u64>,
}

impl TensorStore {
    /// Parses safetensors bytes. Every tensor is widened to float32 now, so inference never converts.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LoadError> {
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| LoadError::NotSafetensors(e.to_string()))?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let file = SafeTensors::deserialize(bytes).map_err(|e| LoadError::NotSafetensors(e.to_string()))?;
        let mut tensors = HashMap::new();
        for (name, view) in file.iter() {
            // BatchNorm step counters (int64 in a PyTorch state dict) carry no weights (SPEC 3 drops them).
            if name.ends_with("num_batches_tracked") {
                continue;
            }
            let data = widen(name, view.dtype(), view.data())?;
            tensors.insert(name.to_string(), (view.shape().to_vec(), data));
        }
        let parameters = tensors.values().map(|(_, d): &(Vec<usize>, Vec<f32>)| d.len()).sum();
        Ok(TensorStore {
            tensors: RefCell::new(tensors),
            metadata,
            used: RefCell::new(BTreeSet::new()),
            parameters,
            portable_seed: None,
        })
    }

    /// A store that fills every tensor it is asked for with portable random weights of `seed`.
    pub fn portable(seed: u64) -> Self {
        TensorStore {
            tensors: RefCell::new(HashMap::new()),
            metadata: HashMap::new(),
            used: RefCell::new(BTreeSet::new()),
            parameters: 0,
            portable_seed: Some(seed),
        }
    }

    /// Every tensor, sorted by name (for writing a model file).
    pub fn tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut all: Vec<_> =
            self.tensors.borrow().iter().map(|(n, (s, d))| (n.clone(), s.clone(), d.clone())).collect();
        all.sort_by(|a, b| a.0.cmp(&b.0));
        all
    }

    /// The file's `__metadata__` (empty when it has none).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// A view of the tensors whose names start with `prefix.`.
    pub fn root(&self) -> Params<'_> {
        Params { store: self, prefix: String::new() }
    }

    /// Total number of scalars stored.
    pub fn parameter_count(&self) -> usize {
        self.parameters
    }

    /// Fails if some tensor was never read: the file and its configuration disagree.
    pub fn check_all_used(&self) -> Result<(), LoadError> {
        let used = self.used.borrow();
        let tensors = self.tensors.borrow();
        let mut left: Vec<String> = tensors.keys().filter(|n| !used.contains(*n)).cloned().collect();
        if left.is_empty() {
            return Ok(());
        }
        left.sort();
        Err(LoadError::Unexpected(left))
    }

    fn take(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, LoadError> {
        if let Some(seed) = self.portable_seed {
            self.invent(name, shape, seed);
        }
        let mut tensors = self.tensors.borrow_mut();
        let (found, _) =
            tensors.get(name).ok_or_else(|| LoadError::Missing { name: name.to_string(), expected: shape.to_vec() })?;
        // Conv1d weights `[out, in, 1]` are linears `[out, in]` (SPEC 2).
        let same = found == shape || (found.len() == 3 && found[2] == 1 && found[..2] == *shape);
        if !same {
            return Err(LoadError::Shape { name: name.to_string(), expected: shape.to_vec(), found: found.clone() });
        }
        self.used.borrow_mut().insert(name.to_string());
        // A file's tensors are moved out (each is read once); invented ones stay for `tensors()`.
        Ok(if self.portable_seed.is_some() {
            tensors[name].1.clone()
        } else {
            tensors.remove(name).expect("present").1
        })
    }

    /// Portable weights for `name`. A bias belongs to a BatchNorm when its module's weight (always requested
    /// first) is 1-D, as `portable_init.py` decides from the state dict.
    fn invent(&self, name: &str, shape: &[usize], seed: u64) {
        use crate::portable::{values, Kind};
        let (module, leaf) = name.rsplit_once('.').unwrap_or(("", name));
        let weight_ndim = || self.tensors.borrow().get(&format!("{module}.weight")).map(|(s, _)| s.len());
        let kind = match leaf {
            "weight" if shape.len() >= 2 => Kind::LinearWeight,
            "weight" => Kind::BnWeight,
            "bias" if weight_ndim().unwrap_or(2) >= 2 => Kind::LinearBias,
            "bias" | "running_mean" => Kind::BnShift,
            _ => Kind::RunningVar,
        };
        let data = values(name, shape, kind, seed);
        self.tensors.borrow_mut().insert(name.to_string(), (shape.to_vec(), data));
    }
}

/// A prefixed view into a [`TensorStore`], mirroring the PyTorch module tree (`p.pp("encoder").pp("fc1")`).
#[derive(Clone)]
pub struct Params<'a> {
    store: &'a TensorStore,
    prefix: String,
}

impl<'a> Params<'a> {
    /// The sub-module `name`.
    pub fn pp(&self, name: impl fmt::Display) -> Params<'a> {
        let prefix = if self.prefix.is_empty() { name.to_string() } else { format!("{}.{name}", self.prefix) };
        Params { store: self.store, prefix }
    }

    /// The tensor `name` of this module, which must have `shape`.
    pub fn tensor(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, LoadError> {
        self.store.take(&self.pp(name).prefix, shape)
    }
}

fn widen(name: &str, dtype: Dtype, bytes: &[u8]) -> Result<Vec<f32>, LoadError> {
    let words = |n: usize| bytes.chunks_exact(n);
    Ok(match dtype {
        Dtype::F32 => words(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        Dtype::BF16 => words(2).map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16)).collect(),
        Dtype::F16 => words(2).map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]]))).collect(),
        other => return Err(LoadError::Dtype { name: name.to_string(), dtype: format!("{other:?}") }),
    })
}

/// IEEE binary16 to binary32, exact (subnormals, infinities and NaN included).
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: value = frac * 2^-24.
            let v = frac as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, _) => sign | 0x7f80_0000 | (frac << 13),
        _ => sign | ((exp + 112) << 23) | (frac << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::f16_to_f32;

    #[test]
    fn f16_widening_is_exact() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert!(f16_to_f32(0x7c00).is_infinite());
    }
}
