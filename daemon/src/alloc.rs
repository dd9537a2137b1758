//! The global allocator of the `servod` binary: the system allocator, with an account of
//! every allocation the real-time thread makes in the loop, and a small preallocated pool
//! that serves them.
//!
//! Why a pool: iceoryx2 0.10's `Publisher::loan_uninit` allocates one small `Arc` per sample
//! (`port/details/chunk_mut_shared_state.rs`) and frees it when the sample is sent. The pool
//! (64 slots of 256 bytes, claimed and released with one atomic operation on a bitmap) keeps
//! that off malloc, so the loop makes no heap allocation at all; whatever does reach malloc
//! from the loop thread is counted and reported in `Status`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Bytes per pool slot.
const SLOT: usize = 256;
/// Number of slots (one bit each in [`USED`]).
const SLOTS: usize = 64;

#[repr(C, align(64))]
struct Pool(UnsafeCell<[[u8; SLOT]; SLOTS]>);

// SAFETY: slots are handed out exclusively through the atomic bitmap `USED`.
unsafe impl Sync for Pool {}

static POOL: Pool = Pool(UnsafeCell::new([[0; SLOT]; SLOTS]));
static USED: AtomicU64 = AtomicU64::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);
static HEAP_ON_RT: AtomicU64 = AtomicU64::new(0);
static POOL_ON_RT: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static REAL_TIME: Cell<bool> = const { Cell::new(false) };
}

/// Allocations made by the real-time thread since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtAllocations {
    /// Whether this allocator is the global one (otherwise nothing is counted).
    pub accounting: bool,
    /// Allocations that reached the system allocator.
    pub heap: u64,
    /// Allocations served by the preallocated pool.
    pub pool: u64,
}

/// Marks the calling thread as the real-time loop (or not any more).
pub fn set_real_time_thread(on: bool) {
    REAL_TIME.with(|c| c.set(on));
}

/// The counters so far.
pub fn rt_allocations() -> RtAllocations {
    RtAllocations {
        accounting: INSTALLED.load(Ordering::Relaxed),
        heap: HEAP_ON_RT.load(Ordering::Relaxed),
        pool: POOL_ON_RT.load(Ordering::Relaxed),
    }
}

fn base() -> usize {
    POOL.0.get() as usize
}

fn in_pool(p: *mut u8) -> bool {
    let a = p as usize;
    a >= base() && a < base() + SLOT * SLOTS
}

fn pool_take() -> Option<*mut u8> {
    let mut used = USED.load(Ordering::Relaxed);
    loop {
        let free = !used;
        if free == 0 {
            return None;
        }
        let i = free.trailing_zeros() as usize;
        match USED.compare_exchange_weak(used, used | 1 << i, Ordering::Acquire, Ordering::Relaxed) {
            Ok(_) => return Some((base() + i * SLOT) as *mut u8),
            Err(now) => used = now,
        }
    }
}

fn pool_put(p: *mut u8) {
    let i = (p as usize - base()) / SLOT;
    USED.fetch_and(!(1u64 << i), Ordering::Release);
}

/// System allocator plus real-time accounting and pool.
pub struct ServodAllocator;

// SAFETY: every pointer handed out is either System's (and returned to System) or a pool
// slot of SLOT bytes aligned to 64, used only for layouts that fit, and returned to the pool.
unsafe impl GlobalAlloc for ServodAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        INSTALLED.store(true, Ordering::Relaxed);
        if REAL_TIME.with(|c| c.get()) {
            if layout.size() <= SLOT && layout.align() <= 64 {
                if let Some(p) = pool_take() {
                    POOL_ON_RT.fetch_add(1, Ordering::Relaxed);
                    return p;
                }
            }
            HEAP_ON_RT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if in_pool(ptr) {
            pool_put(ptr);
        } else {
            // SAFETY: not a pool pointer, so System allocated it with this layout.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if in_pool(ptr) {
            // SAFETY: the new layout is valid (same align, size from the caller).
            let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            // SAFETY: as for `alloc`.
            let new = unsafe { self.alloc(new_layout) };
            if !new.is_null() {
                // SAFETY: both blocks hold at least min(old, new) bytes and do not overlap.
                unsafe { std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size)) };
                pool_put(ptr);
            }
            return new;
        }
        if REAL_TIME.with(|c| c.get()) {
            HEAP_ON_RT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: System allocated `ptr` with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
