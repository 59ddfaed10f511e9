//! The program's allocator: the system's, except that blocks of 2 MiB and
//! more get their own mapping, aligned to a huge page and advised as huge
//! pages before anything touches them; the part after the last whole huge
//! page is populated in one call instead of a fault per small page.
//!
//! Why: a fresh megabyte costs 256 page faults in small pages and half a
//! fault in huge ones, and `layers` on Benchy spent a quarter of its CPU
//! in page faults on its few 3.6–7.2 MB per-facet arrays. The C library's
//! own large blocks start with its header, which it writes before the
//! caller can advise the range, so their first 2 MiB always came in small
//! pages, and their last partial 2 MiB too: a 3.6 MB array got no huge
//! page at all. Measured on Benchy's `layers` (`perf stat -r 30`, then 200
//! interleaved runs, same minutes): 2,807 → 1,332 page faults, CPU 35.2 →
//! 23.2 ms, median wall 23.1 → 21.9 ms; peak memory 20.0 → 20.5 MB for the
//! 11.3 MB file. Rounding blocks up to whole huge pages saved a few more
//! faults but took the peak to 22.8 MB, over twice the file.

use std::alloc::{GlobalAlloc, Layout, System};

/// Allocations from this size on get their own huge-page mapping.
const BIG: usize = HUGE;

/// One huge page (x86-64 and arm64 with 4 KiB pages).
const HUGE: usize = 2 << 20;

/// The allocator (see the module's comment).
pub struct HugeBlocks;

/// Whether a block of this layout is one of ours.
fn ours(l: Layout) -> bool {
    cfg!(target_os = "linux") && l.size() >= BIG && l.align() <= PAGE
}

/// The length of a block's mapping.
fn span(size: usize) -> usize {
    size.next_multiple_of(PAGE)
}

/// A small page.
const PAGE: usize = 4096;

#[cfg(target_os = "linux")]
unsafe fn map(size: usize) -> *mut u8 {
    let len = span(size);
    // SAFETY (for the calls below): mmap asks for fresh memory and touches
    // none of ours; the two munmap calls give back only the parts of that
    // new mapping before the first huge-page boundary and after the block,
    // and madvise changes how the kernel backs the block, not its contents.
    unsafe {
        let p = libc::mmap(
            std::ptr::null_mut(),
            len + HUGE,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        );
        if p == libc::MAP_FAILED {
            return std::ptr::null_mut();
        }
        let at = p as usize;
        let start = at.next_multiple_of(HUGE);
        if start > at {
            libc::munmap(p, start - at);
        }
        let (end, mapped_end) = (start + len, at + len + HUGE);
        if mapped_end > end {
            libc::munmap(end as *mut libc::c_void, mapped_end - end);
        }
        libc::madvise(start as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
        let tail = start + len / HUGE * HUGE;
        if tail < end {
            libc::madvise(
                tail as *mut libc::c_void,
                end - tail,
                libc::MADV_POPULATE_WRITE,
            );
        }
        start as *mut u8
    }
}

#[cfg(not(target_os = "linux"))]
unsafe fn map(_size: usize) -> *mut u8 {
    unreachable!("`ours` is false off Linux")
}

// SAFETY: blocks that are not `ours` go to the system allocator with their
// layout unchanged, and a block is `ours` by its layout alone, so `dealloc`
// and `realloc` (given the layout the block was made with, as the trait
// requires) send every block back to where it came from; `realloc` of one
// of ours moves its mapping with `mremap`, which keeps its bytes. Our
// blocks are page-aligned (aligned to HUGE when fresh), which meets any
// alignment `ours` accepts, are at least `size` long, and a fresh
// anonymous mapping reads as zeros, as `alloc_zeroed` promises.
unsafe impl GlobalAlloc for HugeBlocks {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if ours(l) {
            unsafe { map(l.size()) }
        } else {
            unsafe { System.alloc(l) }
        }
    }

    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if ours(l) {
            unsafe { map(l.size()) }
        } else {
            unsafe { System.alloc_zeroed(l) }
        }
    }

    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        if ours(l) {
            #[cfg(target_os = "linux")]
            unsafe {
                libc::munmap(p as *mut libc::c_void, span(l.size()));
            }
        } else {
            unsafe { System.dealloc(p, l) }
        }
    }

    unsafe fn realloc(&self, p: *mut u8, l: Layout, new_size: usize) -> *mut u8 {
        let new = unsafe { Layout::from_size_align_unchecked(new_size, l.align()) };
        match (ours(l), ours(new)) {
            (false, false) => unsafe { System.realloc(p, l, new_size) },
            // A growing buffer (a file read to its end) moves its pages
            // instead of copying them, as the C library does for its own
            // large blocks. The result is page-aligned, all `ours` needs.
            #[cfg(target_os = "linux")]
            (true, true) => unsafe {
                let q = libc::mremap(
                    p as *mut libc::c_void,
                    span(l.size()),
                    span(new_size),
                    libc::MREMAP_MAYMOVE,
                );
                if q == libc::MAP_FAILED {
                    std::ptr::null_mut()
                } else {
                    q as *mut u8
                }
            },
            _ => {
                // SAFETY: the new block is at least as long as the bytes
                // copied (the smaller size), and distinct from the old one.
                let q = unsafe { self.alloc(new) };
                if !q.is_null() {
                    unsafe {
                        std::ptr::copy_nonoverlapping(p, q, l.size().min(new_size));
                        self.dealloc(p, l);
                    }
                }
                q
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn big_blocks_keep_their_bytes_through_growth_and_shrinking() {
        // Small → big → bigger → within the same huge pages → small.
        let mut v: Vec<u64> = Vec::new();
        for n in [1000usize, 300_000, 1_200_000, 1_200_100, 100] {
            v.extend(v.len() as u64..n as u64);
            v.truncate(n);
            v.shrink_to_fit();
            assert!(v.iter().enumerate().all(|(i, &x)| x == i as u64), "{n}");
        }
        // Zeroed big blocks read as zeros, and are aligned to a huge page.
        let z = vec![0u32; 3 << 20];
        assert!(z.iter().all(|&x| x == 0));
        if cfg!(target_os = "linux") {
            assert_eq!(z.as_ptr() as usize % super::HUGE, 0);
        }
    }
}
