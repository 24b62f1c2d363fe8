//! A global allocator that counts this thread's allocations (and reallocations), for the tests
//! that assert a hot loop allocates nothing. Shared by `sx/tests/no_alloc.rs` and
//! `glassbox/tests/alloc_rti.rs` (`#[path]`-included; each installs it with
//! `#[global_allocator] static GLOBAL: Counting = Counting;`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

pub struct Counting;

thread_local! {
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a thread-local cell (`try_with`, so
// allocations during thread teardown are simply not counted).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations counted on this thread so far.
pub fn allocations() -> usize {
    COUNT.with(Cell::get)
}

/// Takes `n` allocations back off this thread's count (to count some apart).
#[allow(dead_code)]
pub fn uncount(n: usize) {
    COUNT.with(|c| c.set(c.get() - n));
}
