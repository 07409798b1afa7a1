//! Which kernels run: the AVX-512 ones where the CPU has AVX-512F, the portable ones elsewhere, or everywhere
//! when the environment variable `NSDP_PORTABLE` is set (to anything but empty or `0`), e.g. to compare the
//! two paths on one machine or to rule the fast one out.

use std::ffi::OsStr;
use std::sync::OnceLock;

/// Whether this process runs the AVX-512 kernels (decided once, on first use).
pub fn avx512() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| avx512_detected() && !portable_requested(std::env::var_os("NSDP_PORTABLE").as_deref()))
}

/// Whether the CPU has AVX-512F, whatever `NSDP_PORTABLE` says.
pub fn avx512_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `NSDP_PORTABLE`'s value asks for the portable kernels: set, not empty, not `0`.
fn portable_requested(value: Option<&OsStr>) -> bool {
    value.is_some_and(|v| !v.is_empty() && v != "0")
}

/// Why a test that compares the AVX-512 path with the portable one did not compare (`None`: it can).
#[cfg(test)]
pub(crate) fn no_comparison() -> Option<&'static str> {
    if !avx512_detected() {
        Some("this CPU has no AVX-512F, so there is only the portable path")
    } else if !avx512() {
        Some("NSDP_PORTABLE is set, so only the portable path runs")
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
    fn avx512_only_where_detected() {
        assert!(!avx512() || avx512_detected());
        println!("kernels: {}", if avx512() { "AVX-512" } else { "portable" });
    }
}
