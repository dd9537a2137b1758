//! The accounting allocator itself: what the loop thread allocates is counted, small
//! blocks come from the pool, and the pool hands out each slot once at a time.

use servod::alloc::{rt_allocations, set_real_time_thread, ServodAllocator};

#[global_allocator]
static A: ServodAllocator = ServodAllocator;

#[test]
fn the_loop_threads_allocations_are_counted_and_small_ones_pooled() {
    // Run on a thread of its own so the test harness's allocations are not marked.
    std::thread::spawn(|| {
        let before = rt_allocations();
        assert!(before.accounting);
        set_real_time_thread(true);
        let small = std::hint::black_box(Box::new(7u64));
        let large = std::hint::black_box(vec![0u8; 4096]);
        let after = rt_allocations();
        // 65 live small blocks: the 64 slots, then the heap (minus the one `small` holds).
        let many: Vec<Box<u64>> = (0..64).map(Box::new).collect();
        let exhausted = rt_allocations();
        set_real_time_thread(false);
        assert_eq!(after.pool - before.pool, 1);
        assert_eq!(after.heap - before.heap, 1);
        // The Vec of 64 boxes itself is large (heap); 63 boxes fit the pool, 1 does not.
        assert_eq!(exhausted.pool - after.pool, 63);
        assert_eq!(exhausted.heap - after.heap, 2);
        assert_eq!(*small, 7);
        assert_eq!(large.len(), 4096);
        assert_eq!(many.iter().map(|b| **b).sum::<u64>(), (0..64u64).sum::<u64>());
        drop(many);
        // Freed slots are reusable.
        set_real_time_thread(true);
        let again: Vec<Box<u64>> = (0..10).map(Box::new).collect();
        set_real_time_thread(false);
        assert_eq!(again.len(), 10);
        // ten boxes and the Vec's own 80-byte buffer
        assert_eq!(rt_allocations().pool - exhausted.pool, 11);
    })
    .join()
    .unwrap();
}
