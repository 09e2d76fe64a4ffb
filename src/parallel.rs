//! Parallel results written straight into place, in order: a flattening `collect` makes rayon
//! join per-thread lists and copy them (a fifth of a 622k-triangle raster once), where an
//! indexed write into a buffer of known layout copies nothing.

use rayon::prelude::*;

/// Items below which [`extend_mapped`] maps serially (rayon's split costs more than the work).
const SERIAL_BELOW: usize = 4096;

/// `out` extended by `f(k, &items[k])` for every k, in order — in parallel for long slices.
pub fn extend_mapped<S: Sync, T: Send>(
    out: &mut Vec<T>,
    items: &[S],
    f: impl Fn(usize, &S) -> T + Sync + Send,
) {
    if items.len() < SERIAL_BELOW {
        out.extend(items.iter().enumerate().map(|(k, s)| f(k, s)));
    } else {
        out.par_extend(items.par_iter().enumerate().map(|(k, s)| f(k, s)));
    }
}

/// `buf` cut into consecutive slices of the given lengths (for parallel writers, each its own);
/// whatever the lengths leave over is not returned.
pub fn split_lengths<T>(buf: &mut [T], lengths: impl IntoIterator<Item = usize>) -> Vec<&mut [T]> {
    let mut rest = buf;
    let mut out = Vec::new();
    for n in lengths {
        let (part, tail) = std::mem::take(&mut rest).split_at_mut(n);
        out.push(part);
        rest = tail;
    }
    out
}

#[cfg(test)]
mod parallel_test {
    use super::*;

    #[test]
    fn extend_mapped_keeps_the_order_serially_and_in_parallel() {
        for n in [10, 3 * SERIAL_BELOW + 7] {
            let items: Vec<u32> = (0..n as u32).map(|i| i * 7 % 101).collect();
            let mut out = vec![u64::MAX];
            extend_mapped(&mut out, &items, |k, &s| (k as u64) << 32 | s as u64);
            let want: Vec<u64> = std::iter::once(u64::MAX)
                .chain(
                    items
                        .iter()
                        .enumerate()
                        .map(|(k, &s)| (k as u64) << 32 | s as u64),
                )
                .collect();
            assert_eq!(out, want);
        }
    }

    #[test]
    fn split_lengths_cuts_consecutive_slices() {
        let mut buf: Vec<u32> = (0..10).collect();
        let parts = split_lengths(&mut buf, [3, 0, 4]);
        let got: Vec<Vec<u32>> = parts.iter().map(|p| p.to_vec()).collect();
        assert_eq!(got, vec![vec![0, 1, 2], vec![], vec![3, 4, 5, 6]]);
    }
}
