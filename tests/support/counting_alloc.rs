//! A counting global allocator for the no-allocation tests of the agents and the world
//! (`agents/tests/no_alloc.rs`, `sim-world/tests/no_alloc.rs` include this file with
//! `#[path]`) and for the fuzz tests' bound on memory (`protocol/tests/fuzz_*.rs`,
//! `launch/tests/fuzz_cli.rs`): it wraps `System` and counts per thread, because the test
//! harness runs the tests of one binary on parallel threads and a global count would see the
//! other tests' allocations.
//!
//! Besides the number of calls it tracks the bytes live on the thread, their peak and the
//! largest single request ([`memory`]). A request above [`REFUSED_ABOVE`] is refused (the
//! process then aborts with "memory allocation failed"): a decoder that believes a forged
//! length must fail the test, not take the machine's memory.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

struct Counting;

/// The largest single request served, bytes (4 GiB); larger ones are refused.
pub const REFUSED_ABOVE: usize = 1 << 32;

thread_local! {
    // `const` and no destructor: reading it never allocates, so the allocator may use it.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
    /// Bytes allocated minus bytes freed on this thread (negative when it frees what another
    /// thread allocated).
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: a thread being torn down may still free (and allocate) after its locals die.
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

/// Notes a request of `size` bytes that changes the live bytes by `delta`.
fn note(size: usize, delta: isize) {
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
    let _ = LIVE.try_with(|live| {
        let now = live.get().saturating_add(delta);
        live.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

fn live_delta(size: usize) -> isize {
    isize::try_from(size).unwrap_or(isize::MAX)
}

// SAFETY: every method forwards to `System` with the caller's arguments unchanged; the counter
// neither allocates nor unwinds.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        note(layout.size(), live_delta(layout.size()));
        if layout.size() > REFUSED_ABOVE {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract of `GlobalAlloc::alloc`.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        note(layout.size(), live_delta(layout.size()));
        if layout.size() > REFUSED_ABOVE {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract of `GlobalAlloc::alloc_zeroed`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        note(new_size, live_delta(new_size) - live_delta(layout.size()));
        if new_size > REFUSED_ABOVE {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract of `GlobalAlloc::realloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(0, -live_delta(layout.size()));
        // SAFETY: forwarded contract of `GlobalAlloc::dealloc`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// `f()` and the number of allocations (alloc, alloc_zeroed, realloc) it made on this thread.
pub fn allocations<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCS.with(Cell::get);
    let r = f();
    (r, ALLOCS.with(Cell::get) - before)
}

/// What [`memory`] saw of a call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(dead_code)] // each including test binary reads what it needs
pub struct Memory {
    /// The largest single request (alloc, alloc_zeroed or realloc's new size), bytes.
    pub largest: usize,
    /// The most bytes live at once on this thread beyond those live at the call, bytes.
    pub peak: usize,
}

/// `f()` and what it asked of the allocator on this thread ([`Memory`]).
#[allow(dead_code)] // the no-allocation tests count calls only
pub fn memory<R>(f: impl FnOnce() -> R) -> (R, Memory) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    LARGEST.with(|c| c.set(0));
    let r = f();
    let m = Memory {
        largest: LARGEST.with(Cell::get),
        peak: usize::try_from(PEAK.with(Cell::get) - start).unwrap_or(0),
    };
    (r, m)
}

#[test]
fn the_counter_sees_allocations() {
    // Otherwise every zero below would prove nothing.
    let (v, n) = allocations(|| black_box(Vec::<u64>::with_capacity(8)));
    assert_eq!(n, 1);
    let (_, n) = allocations(|| {
        let mut v = black_box(v);
        v.extend(0..64);
        black_box(v)
    });
    assert!(n >= 1);
}

#[test]
fn the_meter_sees_the_largest_request_and_the_peak() {
    let ((), m) = memory(|| {
        let a = black_box(vec![0u8; 1000]);
        let b = black_box(vec![0u8; 3000]);
        drop((a, b));
        drop(black_box(vec![0u8; 2000]));
    });
    assert_eq!(m.largest, 3000);
    assert_eq!(m.peak, 4000);
}
