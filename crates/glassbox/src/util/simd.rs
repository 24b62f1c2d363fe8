//! Run-time dispatch of hot numeric loops to AVX2.

/// Runs `f` compiled for AVX2 when the CPU has it (detected once at run time); `f` and what it
/// inlines get the wider vectors. Only the vector width changes, never multiply-add contraction,
/// so both paths give the same bits.
#[inline(always)]
pub(crate) fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if sx::function::uses_fma() {
            // SAFETY: the CPU supports AVX2 (checked at run time).
            return unsafe { avx2(f) };
        }
    }
    f()
}
