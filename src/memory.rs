//! Fresh memory for the few big per-facet arrays, backed by transparent huge
//! pages where the kernel offers them on request (`madvise` mode, the common
//! default): a 7 MB array then takes about 500 page faults instead of ~1,800
//! (its first 2 MB stay small pages: the allocator writes its header there
//! before the advice). Benchy's `layers`: 4,807 → 3,291 faults.

/// An empty vector with room for `n` items; when that is one huge page to
/// [`LARGEST`], the kernel is asked to back it with huge pages before it is
/// touched.
pub(crate) fn with_capacity<T>(n: usize) -> Vec<T> {
    let size = std::mem::size_of::<T>().max(1);
    let bytes = n * size;
    if !(HUGE..=LARGEST).contains(&bytes) {
        return Vec::with_capacity(n);
    }
    let v = Vec::with_capacity(n);
    advise_huge_pages(v.as_ptr() as usize, n * size);
    v
}

/// [`with_capacity`] rounded up to whole huge pages, for an array written
/// all over at once by several threads: the program's allocator then gives
/// it huge pages only, which the writers fault in side by side, where the
/// part after the last whole huge page of an exact-size block is populated
/// in small pages by the allocating thread alone (1.2 MB of Benchy's 7.2 MB
/// sorted facets: 0.4 ms before the sort could start).
pub(crate) fn with_capacity_in_huge_pages<T>(n: usize) -> Vec<T> {
    let size = std::mem::size_of::<T>().max(1);
    if !(HUGE..=LARGEST).contains(&(n * size)) || !HUGE.is_multiple_of(size) {
        return with_capacity(n);
    }
    with_capacity((n * size).next_multiple_of(HUGE) / size)
}

/// Asks the CPU to start loading `r`'s cache line, for a read a few steps
/// later in a loop whose reads jump about memory (a gather through a
/// permutation), so the loads overlap instead of waiting one by one.
#[inline(always)]
pub(crate) fn prefetch<T>(r: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint: it never faults and changes nothing
    // visible, whatever the address (here a valid reference). SSE, which
    // has it, is part of every x86-64.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            (r as *const T).cast::<i8>(),
        );
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = r;
}

/// One huge page (x86-64 and arm64 with 4 KiB pages).
const HUGE: usize = 2 << 20;

/// The largest array advised (64 MiB). With the 320 MB sorted array of a
/// 10M-facet surface advised too, 7 of 18 stacks took 620–645 ms instead of
/// 325–375 ms (`cargo bench --bench slicing sphere_10m`, same session),
/// with no compaction stall counted; unadvised they never did.
const LARGEST: usize = 64 << 20;

/// Asks for huge pages over the 4 KiB pages that `[addr, addr + len)` touches.
/// Only advice: where the kernel says no, nothing changes.
fn advise_huge_pages(addr: usize, len: usize) {
    #[cfg(target_os = "linux")]
    {
        const PAGE: usize = 4096;
        // From the page that holds the allocator's header: a huge page must
        // lie wholly inside the advised range, and the first one starts there.
        let (start, end) = (addr & !(PAGE - 1), (addr + len).next_multiple_of(PAGE));
        // SAFETY: madvise reads no memory and writes none; MADV_HUGEPAGE
        // only changes how the kernel backs these pages (of our own
        // allocation and its header), never their contents, and its result
        // is ignored.
        unsafe {
            libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (addr, len);
}
