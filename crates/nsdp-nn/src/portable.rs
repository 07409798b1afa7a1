//! Portable random weights: every tensor filled from `(name, seed)` alone, bit-identical to
//! `tools/nsdp_ref/portable_init.py`, so large test models (the released configuration is 36 MB) are rebuilt
//! rather than stored.

use nsdp_geom::splitmix64;

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// 64-bit FNV-1a of the UTF-8 bytes of `name`.
pub fn fnv1a64(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// `u(name, seed, i)` for `i in 0..count`: values in `[0, 1)` with 24 significant bits.
pub fn uniforms(name: &str, seed: u64, count: usize) -> impl Iterator<Item = f64> {
    let base = fnv1a64(name) ^ seed.wrapping_mul(GOLDEN);
    (0..count as u64).map(move |i| (splitmix64(base.wrapping_add(i)) >> 40) as f64 / (1u64 << 24) as f64)
}

/// Which formula fills a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Linear/Conv weight: `(2u − 1) / sqrt(fan_in)`.
    LinearWeight,
    /// Linear/Conv bias: `0.1 (2u − 1)`.
    LinearBias,
    /// BatchNorm weight: `0.75 + 0.5u`.
    BnWeight,
    /// BatchNorm bias or running mean: `0.2 (2u − 1)`.
    BnShift,
    /// BatchNorm running variance: `0.5 + u`.
    RunningVar,
}

/// The float32 values of tensor `name` of `shape` (row-major).
pub fn values(name: &str, shape: &[usize], kind: Kind, seed: u64) -> Vec<f32> {
    let count = shape.iter().product();
    let fan_in = shape.iter().skip(1).product::<usize>().max(1) as f64;
    uniforms(name, seed, count)
        .map(|u| {
            let v = match kind {
                Kind::LinearWeight => (2.0 * u - 1.0) / fan_in.sqrt(),
                Kind::LinearBias => (2.0 * u - 1.0) * 0.1,
                Kind::BnWeight => 0.75 + 0.5 * u,
                Kind::BnShift => 0.2 * (2.0 * u - 1.0),
                Kind::RunningVar => 0.5 + u,
            };
            v as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `u("a.weight", 1, i) * 2^24`, pinned by `tools/tests/test_portable_init.py` from integer arithmetic.
    #[test]
    fn uniforms_match_the_python_pins() {
        let got: Vec<f64> = uniforms("a.weight", 1, 4).map(|u| u * (1u64 << 24) as f64).collect();
        assert_eq!(got, vec![12560029.0, 16756289.0, 5492158.0, 6649020.0]);
    }

    #[test]
    fn fnv1a64_matches_the_published_vector() {
        assert_eq!(fnv1a64("a"), 0xAF63DC4C8601EC8C);
    }

    #[test]
    fn kinds_follow_their_formulas() {
        assert!(values("x.running_var", &[100], Kind::RunningVar, 3).iter().all(|&v| (0.5..1.5).contains(&v)));
        let w = values("x.weight", &[8, 16], Kind::LinearWeight, 3);
        assert!(w.iter().all(|&v| v.abs() <= 0.25));
    }
}
