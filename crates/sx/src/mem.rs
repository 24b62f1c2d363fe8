//! Large work arrays backed by transparent huge pages where the system offers them.
//!
//! Building and compiling a graph of a million nodes touches ~80 MB of fresh memory in per-node
//! arrays; at one page fault per 4 KiB first touched (~1.8 us each on a virtual machine) that is
//! a quarter of the build time. On Linux with transparent huge pages in `madvise` mode, asking for
//! them on the large arrays makes it one fault per 2 MiB. Elsewhere (or when the kernel declines)
//! the advice is a no-op: results never depend on it.

/// Arrays from this size on get the advice (smaller ones cannot contain an aligned huge page).
const HUGE_FROM: usize = 2 << 20;
const HUGE_PAGE: usize = 2 << 20;

/// `vec![value; n]`, with huge pages advised before the memory is first touched.
pub(crate) fn filled<T: Clone>(n: usize, value: T) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    advise_huge(&v);
    v.resize(n, value);
    v
}

/// `Vec::with_capacity(n)`, with huge pages advised for the capacity (filled by pushes later).
pub(crate) fn with_capacity<T>(n: usize) -> Vec<T> {
    let v = Vec::with_capacity(n);
    advise_huge(&v);
    v
}

/// Advises huge pages for the (not yet touched) capacity of `v` when it is large.
pub(crate) fn advise_huge<T>(v: &Vec<T>) {
    advise_huge_range(v.as_ptr().cast(), v.capacity() * std::mem::size_of::<T>());
}

/// Advises huge pages for the whole 2 MiB pages within `bytes` bytes from `begin` (an array of
/// 2-4 MiB contains one or none, depending on where it starts).
fn advise_huge_range(begin: *const u8, bytes: usize) {
    if bytes < HUGE_FROM || begin.is_null() {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        use std::ffi::{c_int, c_void};
        extern "C" {
            fn madvise(addr: *mut c_void, len: usize, advice: c_int) -> c_int;
        }
        const MADV_HUGEPAGE: c_int = 14;
        let begin = begin as usize;
        let (start, end) = ((begin + HUGE_PAGE - 1) & !(HUGE_PAGE - 1), (begin + bytes) & !(HUGE_PAGE - 1));
        if end > start {
            // SAFETY: madvise only reads the range's address; MADV_HUGEPAGE changes how the
            // kernel backs mapped pages, never their contents (an error, e.g. THP disabled or an
            // unmapped range, leaves everything as it was).
            unsafe { madvise(start as *mut c_void, end - start, MADV_HUGEPAGE) };
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn filled_equals_vec_macro() {
        for n in [0, 1, 1000, (4 << 20) / 4 + 17] {
            assert_eq!(super::filled(n, 7u32), vec![7u32; n]);
        }
    }
}
