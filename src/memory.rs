//! Transparent huge pages for the few buffers that are a bake's bulk (the samples, the texel
//! list, the pages), and for nothing else.
//!
//! A one-shot bake touches every page it allocates for the first time: on zdm2 at 1024² about
//! 54k faults of 4 KiB, ≈ 2.2 µs each on this project's machines — a tenth of the bake's CPU
//! time. A 2 MiB page costs one fault for 512 of them. mimalloc is built without huge pages
//! (`no_thp`, see `lib.rs`: with them everywhere a bake stalled in huge-page faults over
//! allocator memory it barely used), which it enforces with `PR_SET_THP_DISABLE` for the whole
//! process; [`allow_advised`] narrows that to "except where advised" (Linux 6.18+), and
//! [`advise`] advises one freshly allocated buffer. Elsewhere (older kernels, other systems,
//! THP off) both do nothing and every buffer keeps 4 KiB pages.

use std::sync::atomic::{AtomicBool, Ordering};

/// Did [`allow_advised`] take effect?
static ALLOWED: AtomicBool = AtomicBool::new(false);

/// Buffers smaller than this are not advised (a huge page would round them up by more than
/// the faults they save).
const MIN_BYTES: usize = 4 << 20;

/// Let advised ranges use transparent huge pages while the rest of the process keeps 4 KiB
/// pages. Returns whether advised buffers can now get huge pages: false where the kernel
/// lacks the "except advised" mode of `PR_SET_THP_DISABLE` or has THP turned off.
pub fn allow_advised() -> bool {
    #[cfg(target_os = "linux")]
    {
        // PR_THP_DISABLE_EXCEPT_ADVISED (linux/prctl.h, 6.18): disabled unless MADV_HUGEPAGE.
        const EXCEPT_ADVISED: libc::c_ulong = 1 << 1;
        let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .is_ok_and(|s| !s.contains("[never]"));
        // SAFETY: prctl with integer arguments only; it changes this process's THP policy.
        let set = thp
            && unsafe {
                libc::prctl(
                    libc::PR_SET_THP_DISABLE,
                    1 as libc::c_ulong,
                    EXCEPT_ADVISED,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                )
            } == 0;
        ALLOWED.store(set, Ordering::Relaxed);
        set
    }
    #[cfg(not(target_os = "linux"))]
    false
}

/// Advise huge pages for the 2 MiB-aligned interior of `v`'s buffer. Only a buffer not yet
/// touched gains (a zeroed allocation fresh from the system: `vec![0; n]`,
/// `bytemuck::zeroed_vec`, `Vec::with_capacity`); on memory the allocator hands back after an
/// earlier stage freed it, already faulted in, the advice changes nothing now. A hint: the
/// contents are whatever they were either way.
pub fn advise<T>(v: &mut Vec<T>) {
    advise_range(
        v.as_mut_ptr() as usize,
        v.capacity() * std::mem::size_of::<T>(),
    );
}

/// [`advise`] for the `bytes` bytes at `start`, which the caller owns.
fn advise_range(start: usize, bytes: usize) {
    #[cfg(target_os = "linux")]
    {
        if !ALLOWED.load(Ordering::Relaxed) || bytes < MIN_BYTES {
            return;
        }
        const HUGE: usize = 2 << 20;
        let (lo, hi) = (start.div_ceil(HUGE) * HUGE, (start + bytes) / HUGE * HUGE);
        if hi > lo {
            // SAFETY: [lo, hi) lies inside the caller's memory; MADV_HUGEPAGE changes no
            // contents.
            unsafe { libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (start, bytes);
}

#[cfg(test)]
mod memory_test {
    use super::*;

    /// Kilobytes of anonymous huge pages in the mapping that holds `addr` (so other tests'
    /// buffers, allocated and freed meanwhile, do not count).
    fn huge_kb_at(addr: usize) -> u64 {
        let s = std::fs::read_to_string("/proc/self/smaps").unwrap_or_default();
        let mut inside = false;
        for l in s.lines() {
            let range = l.split_whitespace().next().and_then(|r| r.split_once('-'));
            if let Some((a, b)) = range
                && let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16))
            {
                inside = (a..b).contains(&addr);
            } else if inside && let Some(v) = l.strip_prefix("AnonHugePages:") {
                return v.trim().trim_end_matches("kB").trim().parse().unwrap_or(0);
            }
        }
        0
    }

    /// Where huge pages are allowed for advised buffers, advised memory fresh from the system
    /// gets them once touched, and keeps what was written; whether they are allowed is what
    /// the kernel supports. (A fresh mapping of its own, not a `Vec`: other tests running
    /// beside this one free memory the allocator would hand back already faulted in.)
    #[test]
    fn advised_memory_gets_huge_pages_where_the_kernel_allows() {
        let allowed = allow_advised();
        let on_linux_6_18 = cfg!(target_os = "linux")
            && std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
                .is_ok_and(|s| s.contains("[madvise]") || s.contains("[always]"))
            && kernel_at_least(6, 18);
        assert_eq!(allowed, on_linux_6_18, "allowed {allowed}");
        #[cfg(target_os = "linux")]
        {
            const LEN: usize = 16 << 20;
            // SAFETY: a private anonymous mapping of our own, unmapped below.
            let p = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    LEN,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                    -1,
                    0,
                )
            };
            assert_ne!(p, libc::MAP_FAILED);
            advise_range(p as usize, LEN);
            // SAFETY: the mapping is LEN bytes, readable and writable, and ours alone.
            let words = unsafe { std::slice::from_raw_parts_mut(p as *mut u64, LEN / 8) };
            for (k, x) in words.iter_mut().enumerate() {
                *x = k as u64;
            }
            assert!(words.iter().enumerate().all(|(k, &x)| x == k as u64));
            let gained = huge_kb_at(p as usize + LEN / 2);
            // SAFETY: unmapping what was mapped above; `words` is not used after.
            unsafe { libc::munmap(p, LEN) };
            if allowed {
                // Seven aligned 2 MiB pages fit; a system short of free huge pages may give
                // fewer, but a working advice gives some.
                assert!(gained >= 2048, "{gained} kB of huge pages");
            } else {
                assert_eq!(
                    gained, 0,
                    "{gained} kB of huge pages without the advice allowed"
                );
            }
        }
    }

    fn kernel_at_least(major: u32, minor: u32) -> bool {
        let r = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
        let mut it = r
            .trim()
            .split(['.', '-'])
            .map(|p| p.parse::<u32>().unwrap_or(0));
        let (a, b) = (it.next().unwrap_or(0), it.next().unwrap_or(0));
        (a, b) >= (major, minor)
    }
}
