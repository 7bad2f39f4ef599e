//! A global allocator that keeps freed large blocks for the next allocation of the same size.
//!
//! The Python extension installs it (only there: a library must not choose the allocator of a
//! Rust program that links it). `skeletonize` and `thin` hand numpy a fresh full-size array per
//! call, and medial clearance builds full-size distance maps per frame; when those are freed,
//! the system allocator returns their pages to the kernel, and the next call faults every page
//! in again, which costs more than filling them. Keeping a few such blocks makes a frame loop
//! reuse the same memory. (The filter's own layers go back to its image cache instead, see
//! `LayerBuffer` in the bindings.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, Ordering};

/// Blocks at least this large are kept; smaller ones go straight back to the system.
const MIN_BLOCK: usize = 256 << 10;
/// At most this many blocks are kept.
const SLOTS: usize = 32;
/// At most this many bytes are kept.
const MAX_KEPT: usize = 128 << 20;

/// The system allocator, with a small cache of freed large blocks.
pub struct Recycling {
    // A try-lock rather than a `Mutex`: an allocator must never allocate, and when the cache is
    // busy (or was left locked by a thread that did not survive a `fork`) the system allocator
    // serves the call instead of anyone waiting.
    locked: AtomicBool,
    cache: UnsafeCell<Cache>,
}

// SAFETY: `cache` is only touched while `locked` is held (see `with_cache`).
unsafe impl Sync for Recycling {}

struct Cache {
    blocks: [Option<(usize, usize)>; SLOTS],
    kept: usize,
}

impl Recycling {
    pub const fn new() -> Self {
        Self {
            locked: AtomicBool::new(false),
            cache: UnsafeCell::new(Cache {
                blocks: [None; SLOTS],
                kept: 0,
            }),
        }
    }

    /// Runs `f` on the cache, or returns None without waiting if another thread holds it.
    fn with_cache<R>(&self, f: impl FnOnce(&mut Cache) -> R) -> Option<R> {
        self.locked
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .ok()?;
        // SAFETY: the lock is held, so this is the only reference to the cache.
        let result = f(unsafe { &mut *self.cache.get() });
        self.locked.store(false, Ordering::Release);
        Some(result)
    }

    /// A kept block of exactly this size, if any.
    fn reuse(&self, layout: Layout) -> Option<*mut u8> {
        if layout.size() < MIN_BLOCK {
            return None;
        }
        self.with_cache(|cache| {
            let slot = cache
                .blocks
                .iter()
                .position(|b| matches!(b, Some((_, size)) if *size == layout.size()))?;
            let (addr, size) = cache.blocks[slot].take()?;
            cache.kept -= size;
            Some(addr as *mut u8)
        })
        .flatten()
    }

    /// Keeps `ptr` if there is room; returns whether it did.
    fn keep(&self, ptr: *mut u8, layout: Layout) -> bool {
        if layout.size() < MIN_BLOCK || layout.align() > MIN_ALIGN {
            return false;
        }
        self.with_cache(|cache| {
            if cache.kept + layout.size() > MAX_KEPT {
                return false;
            }
            let Some(slot) = cache.blocks.iter().position(Option::is_none) else {
                return false;
            };
            cache.blocks[slot] = Some((ptr as usize, layout.size()));
            cache.kept += layout.size();
            true
        })
        .unwrap_or(false)
    }
}

impl Default for Recycling {
    fn default() -> Self {
        Self::new()
    }
}

/// Kept blocks are only handed out for requests of this alignment or less, which every block
/// of the system allocator satisfies.
const MIN_ALIGN: usize = 16;

// SAFETY: blocks come from `System` and are handed out again only for a layout of the same size
// and an alignment the block has; a kept block is owned by the cache alone until then.
unsafe impl GlobalAlloc for Recycling {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.align() <= MIN_ALIGN {
            if let Some(ptr) = self.reuse(layout) {
                return ptr;
            }
        }
        System.alloc(layout)
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.align() <= MIN_ALIGN {
            if let Some(ptr) = self.reuse(layout) {
                std::ptr::write_bytes(ptr, 0, layout.size());
                return ptr;
            }
        }
        System.alloc_zeroed(layout)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if !self.keep(ptr, layout) {
            System.dealloc(ptr, layout);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_freed_large_block_is_reused_zeroed_for_the_same_size() {
        let a = Recycling::new();
        let big = Layout::from_size_align(1 << 20, 1).unwrap();
        unsafe {
            let p = a.alloc(big);
            p.write_bytes(7, big.size());
            a.dealloc(p, big);
            let q = a.alloc_zeroed(big);
            assert_eq!(p, q, "the kept block comes back");
            assert!(std::slice::from_raw_parts(q, big.size())
                .iter()
                .all(|&b| b == 0));
            // Another size does not get it.
            let other = Layout::from_size_align((1 << 20) + 1, 1).unwrap();
            a.dealloc(q, big);
            let r = a.alloc(other);
            assert_ne!(r, q);
            a.dealloc(r, other);
        }
    }

    #[test]
    fn a_busy_cache_is_bypassed_rather_than_waited_for() {
        let a = Recycling::new();
        let big = Layout::from_size_align(1 << 20, 1).unwrap();
        a.locked.store(true, Ordering::Relaxed);
        unsafe {
            let p = a.alloc(big);
            a.dealloc(p, big);
        }
        a.locked.store(false, Ordering::Relaxed);
        assert_eq!(a.with_cache(|c| c.kept), Some(0));
    }

    #[test]
    fn small_and_overaligned_blocks_are_not_kept() {
        let a = Recycling::new();
        for layout in [
            Layout::from_size_align(64, 8).unwrap(),
            Layout::from_size_align(1 << 20, 4096).unwrap(),
        ] {
            unsafe {
                let p = a.alloc(layout);
                a.dealloc(p, layout);
            }
            assert_eq!(a.with_cache(|c| c.kept), Some(0));
        }
    }
}
