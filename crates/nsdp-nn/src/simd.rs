//! Which kernels run: the AVX-512 ones where the CPU has AVX-512F, the AVX2+FMA ones where it has those but
//! not AVX-512F (AMD before Zen 4, most laptops), the portable ones elsewhere, or everywhere when the
//! environment variable `NSDP_PORTABLE` is set (to anything but empty or `0`), e.g. to compare the paths on
//! one machine or to rule the fast ones out.

use std::ffi::OsStr;
use std::sync::OnceLock;

/// A set of kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// AVX-512F matrix product and softmax.
    Avx512,
    /// AVX2+FMA matrix product and softmax (the same bits as the AVX-512 ones).
    Avx2,
    /// `ndarray`/`matrixmultiply` matrix product, scalar softmax.
    Portable,
}

impl Kernels {
    /// A short name for logs and benchmark output.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Avx512 => "AVX-512",
            Kernels::Avx2 => "AVX2+FMA",
            Kernels::Portable => "portable",
        }
    }
}

/// The kernels this process runs (decided once, on first use).
pub fn kernels() -> Kernels {
    static ON: OnceLock<Kernels> = OnceLock::new();
    *ON.get_or_init(|| {
        if portable_requested(std::env::var_os("NSDP_PORTABLE").as_deref()) {
            Kernels::Portable
        } else {
            detected()
        }
    })
}

/// The fastest kernels the CPU supports, whatever `NSDP_PORTABLE` says.
pub(crate) fn detected() -> Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Kernels::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return Kernels::Avx2;
        }
    }
    Kernels::Portable
}

/// Whether this process runs the AVX-512 kernels.
pub(crate) fn avx512() -> bool {
    kernels() == Kernels::Avx512
}

/// Whether this process runs the AVX2+FMA matrix product.
pub(crate) fn avx2() -> bool {
    kernels() == Kernels::Avx2
}

/// Whether the CPU has AVX-512F, whatever `NSDP_PORTABLE` says.
#[cfg(test)]
pub(crate) fn avx512_detected() -> bool {
    detected() == Kernels::Avx512
}

/// `NSDP_PORTABLE`'s value asks for the portable kernels: set, not empty, not `0`.
fn portable_requested(value: Option<&OsStr>) -> bool {
    value.is_some_and(|v| !v.is_empty() && v != "0")
}

/// Why a test that compares the `fast` kernels with the portable ones did not compare (`None`: it can).
#[cfg(test)]
pub(crate) fn no_comparison(fast: Kernels) -> Option<String> {
    if detected() != fast {
        Some(format!("this CPU does not run the {} kernels (it runs {})", fast.name(), detected().name()))
    } else if kernels() != fast {
        Some("NSDP_PORTABLE is set, so only the portable path runs".to_string())
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nsdp_portable_is_on_unless_empty_or_zero() {
        assert!(!portable_requested(None));
        assert!(!portable_requested(Some(OsStr::new(""))));
        assert!(!portable_requested(Some(OsStr::new("0"))));
        assert!(portable_requested(Some(OsStr::new("1"))));
        assert!(portable_requested(Some(OsStr::new("yes"))));
    }

    #[test]
    fn fast_kernels_only_where_detected() {
        assert!(kernels() == detected() || kernels() == Kernels::Portable);
        println!("kernels: {} (CPU supports {})", kernels().name(), detected().name());
    }
}
