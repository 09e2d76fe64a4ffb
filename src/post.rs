//! Post-process: texel values into page images, then dilation into the padding so that
//! bilinear filtering at chart borders never pulls in black. Covered texels keep A = 1; dilated
//! padding texels carry colour with A = 0.

use crate::output::exr::Page;
use crate::raster::Texel;
use glam::{BVec4A, Vec4};
use rayon::prelude::*;

/// Page rows a thread fills or scans as one piece of work.
const BAND_ROWS: usize = 32;

/// Pages with every covered texel set. Texels come in any order (raster emits them patch by
/// patch of the level, not row by row): each is tagged with its band of [`BAND_ROWS`] page
/// rows, the bands are dealt out in runs to pieces of work in parallel, and each piece scans
/// the tags for its own bands' texels — in list order, so the last one at a texel wins. Texels
/// off the pages (never from raster) are left out.
pub fn build_pages(pages: u32, size: u32, texels: &[Texel], values: &[[f32; 3]]) -> Vec<Page> {
    let n = size as usize;
    let per_page = n.div_ceil(BAND_ROWS);
    let bands = pages as usize * per_page;
    let tags: Vec<u32> = texels
        .par_iter()
        .map(|t| {
            if t.page < pages && (t.x as usize) < n && (t.y as usize) < n {
                (t.page as usize * per_page + t.y as usize / BAND_ROWS) as u32
            } else {
                u32::MAX
            }
        })
        .collect();
    // Allocated side by side: a reused allocation is zeroed by hand, 16 MB a 1024² page.
    let mut rgba: Vec<Vec<[f32; 4]>> = (0..pages)
        .into_par_iter()
        .map(|_| {
            let mut rgba = vec![[0.0f32; 4]; n * n];
            crate::memory::advise(&mut rgba);
            rgba
        })
        .collect();
    // Band b of the whole list is page b / per_page's rows from (b % per_page)·BAND_ROWS.
    let mut rows: Vec<&mut [[f32; 4]]> = rgba
        .iter_mut()
        .flat_map(|p| p.chunks_mut((n * BAND_ROWS).max(1)))
        .collect();
    // A few pieces per thread: every piece reads all the tags (a sequential scan), so few.
    let piece = bands.div_ceil(4 * rayon::current_num_threads()).max(1);
    rows.par_chunks_mut(piece)
        .enumerate()
        .for_each(|(k, mine)| {
            let lo = k * piece;
            for (i, &b) in tags.iter().enumerate() {
                let Some(band) = (b as usize).checked_sub(lo).and_then(|j| mine.get_mut(j)) else {
                    continue;
                };
                let (t, v) = (&texels[i], &values[i]);
                let row0 = (b as usize % per_page) * BAND_ROWS;
                let clean = v.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 });
                band[(t.y as usize - row0) * n + t.x as usize] =
                    [clean[0], clean[1], clean[2], 1.0];
            }
        });
    rgba.into_iter()
        .map(|rgba| Page {
            width: n,
            height: n,
            rgba,
        })
        .collect()
}

/// Grow covered texels outwards by `passes` rings: each empty texel next to filled ones takes
/// their average (8-neighbourhood, summed row by row from the one above). Deterministic: each
/// pass reads only the previous one.
///
/// A pass scans rows in parallel, each against the rows above and below it as the last pass
/// left them, and only rows next to one that changed in the last pass (at first, next to one
/// with a covered texel): a sparse 2048² page dilates in milliseconds. Per row, which texels
/// have a filled neighbour is one vectorisable OR of the three rows shifted, so only those are
/// averaged; they are found eight at a time (a word of the row's flags), and each one's sum
/// takes its neighbours' colours four channels per SIMD add, with no branch on which are filled.
pub fn dilate(page: &mut Page, passes: u32) {
    let (w, h) = (page.width, page.height);
    if w == 0 || h == 0 {
        return;
    }
    let mut filled: Vec<u8> = page.rgba.par_iter().map(|p| (p[3] > 0.0) as u8).collect();
    let mut changed: Vec<bool> = filled.par_chunks(w).map(|r| r.contains(&1)).collect();
    for _ in 0..passes {
        let (rgba, known, last) = (&page.rgba, &filled, &changed);
        let updates: Vec<Vec<(u32, [f32; 4])>> = (0..h)
            .into_par_iter()
            .map_init(
                // Padded to whole words of eight flags (the padding stays 0) for the scan below.
                || vec![0u8; w.next_multiple_of(8)],
                |near, y| {
                    let lo = y.saturating_sub(1);
                    let hi = (y + 1).min(h - 1);
                    if !last[lo..=hi].contains(&true) {
                        return Vec::new();
                    }
                    let row = |r: usize| &known[r * w..(r + 1) * w];
                    // near[x]: does texel x of row y have a filled neighbour?
                    near.fill(0);
                    for r in lo..=hi {
                        let f = row(r);
                        // Left, right, and (other rows) straight above or below: three
                        // separate passes, each a plain OR of two slices.
                        for (n, &v) in near[..w - 1].iter_mut().zip(&f[1..]) {
                            *n |= v;
                        }
                        for (n, &v) in near[1..].iter_mut().zip(&f[..w - 1]) {
                            *n |= v;
                        }
                        if r != y {
                            for (n, &v) in near.iter_mut().zip(f) {
                                *n |= v;
                            }
                        }
                    }
                    let here = row(y);
                    // Candidates: empty texels with a filled neighbour, found a word of eight
                    // texels at a time (most words of a row have none).
                    for (n, &f) in near.iter_mut().zip(here) {
                        *n &= !f & 1;
                    }
                    let mut out = Vec::with_capacity(near.iter().map(|&n| n as usize).sum());
                    let interior_row = y > 0 && y + 1 < h;
                    let mut at = |x: usize| {
                        let (mut acc, mut k) = (Vec4::ZERO, 0u32);
                        // A neighbour's colour where it is filled and +0.0 where not, selected
                        // rather than branched on, all four channels in one SIMD add. A sum
                        // that starts at +0.0 is never -0.0, so adding +0.0 changes none of its
                        // bits: each channel's sum is the filled neighbours' alone, in order.
                        let mut add = |j: usize| {
                            let filled = BVec4A::splat(known[j] != 0);
                            acc += Vec4::select(filled, Vec4::from_array(rgba[j]), Vec4::ZERO);
                            k += known[j] as u32;
                        };
                        let i = y * w + x;
                        if interior_row && x > 0 && x + 1 < w {
                            // Interior (nearly all): the same order, unrolled.
                            let (up, down) = (i - w, i + w);
                            for j in [up - 1, up, up + 1, i - 1, i + 1, down - 1, down, down + 1] {
                                add(j);
                            }
                        } else {
                            for r in lo..=hi {
                                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                                    if (r, nx) != (y, x) {
                                        add(r * w + nx);
                                    }
                                }
                            }
                        }
                        out.push((x as u32, (acc / k as f32).truncate().extend(0.0).to_array()));
                    };
                    for (wi, word) in near.chunks_exact(8).enumerate() {
                        let mut bits = u64::from_le_bytes(word.try_into().unwrap());
                        while bits != 0 {
                            at(wi * 8 + bits.trailing_zeros() as usize / 8);
                            bits &= bits - 1;
                        }
                    }
                    out
                },
            )
            .collect();
        if updates.iter().all(Vec::is_empty) {
            break;
        }
        (page.rgba.par_chunks_mut(w))
            .zip(filled.par_chunks_mut(w))
            .zip(changed.par_iter_mut())
            .zip(&updates)
            .for_each(|(((px, f), c), u)| {
                *c = !u.is_empty();
                for &(x, v) in u {
                    px[x as usize] = v;
                    f[x as usize] = 1;
                }
            });
    }
}

#[cfg(test)]
mod post_test {
    use super::*;

    #[test]
    fn dilation_fills_padding_without_touching_covered_texels() {
        let texels = [Texel {
            page: 0,
            x: 2,
            y: 2,
            first: 0,
            count: 1,
        }];
        let mut pages = build_pages(1, 6, &texels, &[[1.0, 2.0, 3.0]]);
        dilate(&mut pages[0], 2);
        let p = &pages[0];
        assert_eq!(p.rgba[2 * 6 + 2], [1.0, 2.0, 3.0, 1.0]);
        assert_eq!(p.rgba[6 + 1], [1.0, 2.0, 3.0, 0.0]);
        assert_eq!(p.rgba[0], [1.0, 2.0, 3.0, 0.0]);
        assert_eq!(p.rgba[5 * 6 + 5], [0.0; 4]);
    }

    /// The definition, scanned over the whole page each pass.
    fn dilate_full_scan(page: &mut Page, passes: u32) {
        let (w, h) = (page.width as i64, page.height as i64);
        let mut filled: Vec<bool> = page.rgba.iter().map(|p| p[3] > 0.0).collect();
        for _ in 0..passes {
            let mut updates = Vec::new();
            for y in 0..h {
                for x in 0..w {
                    let i = (y * w + x) as usize;
                    if filled[i] {
                        continue;
                    }
                    let (mut acc, mut k) = ([0.0f32; 3], 0);
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            let (nx, ny) = (x + dx, y + dy);
                            if (dx, dy) == (0, 0) || nx < 0 || ny < 0 || nx >= w || ny >= h {
                                continue;
                            }
                            let j = (ny * w + nx) as usize;
                            if filled[j] {
                                for (a, v) in acc.iter_mut().zip(page.rgba[j]) {
                                    *a += v;
                                }
                                k += 1;
                            }
                        }
                    }
                    if k > 0 {
                        updates.push((i, acc.map(|a| a / k as f32)));
                    }
                }
            }
            for (i, c) in updates {
                page.rgba[i] = [c[0], c[1], c[2], 0.0];
                filled[i] = true;
            }
        }
    }

    /// Scattered texels (one in `every`) and a block, with irregular values, on an n² page.
    fn scattered(n: u32, every: u32) -> (Vec<Texel>, Vec<[f32; 3]>) {
        let mut texels = Vec::new();
        let mut values = Vec::new();
        let mut h = 12345u32;
        for y in 0..n {
            for x in 0..n {
                h = crate::lights::pcg_hash(h);
                let block = (10..30).contains(&x) && (40..47).contains(&y);
                if block || h.is_multiple_of(every) {
                    texels.push(Texel {
                        page: 0,
                        x,
                        y,
                        first: 0,
                        count: 1,
                    });
                    values.push([
                        (h % 1000) as f32 * 0.37,
                        (h % 7) as f32,
                        1.0 / (1 + h % 13) as f32,
                    ]);
                }
            }
        }
        (texels, values)
    }

    fn bits(p: &Page) -> Vec<u32> {
        p.rgba.iter().flatten().map(|v| v.to_bits()).collect()
    }

    /// The row-parallel dilation, which skips rows nothing changed next to, against the
    /// definition, on sparse and dense pages, to a few rings and until the page is full.
    #[test]
    fn row_dilation_equals_a_full_scan() {
        for (n, every) in [(97, 53), (300, 5), (300, 997)] {
            let (texels, values) = scattered(n, every);
            let first = texels.len();
            for passes in [1, 3, 6, 200] {
                let mut a = build_pages(1, n, &texels, &values);
                let mut b = build_pages(1, n, &texels, &values);
                dilate(&mut a[0], passes);
                dilate_full_scan(&mut b[0], passes);
                assert_eq!(
                    bits(&a[0]),
                    bits(&b[0]),
                    "{n}² page, {first} texels, {passes} passes"
                );
            }
        }
    }

    /// Empty texels that already hold colour (NaN, ∞, a stale value: A = 0 marks them empty)
    /// give none of it to their neighbours: the selected sums are the filled neighbours' alone.
    #[test]
    fn colour_left_in_empty_texels_is_never_averaged_in() {
        let (w, h) = (9, 7);
        let mut rgba = vec![[0.0f32; 4]; w * h];
        for (i, px) in rgba.iter_mut().enumerate() {
            *px = match i % 4 {
                0 => [i as f32 * 0.25, 2.0, 1.0 / (i + 1) as f32, 1.0],
                1 => [f32::NAN, 1.0, 1.0, 0.0],
                2 => [f32::INFINITY, -3.0, 1e30, 0.0],
                _ => [0.0; 4],
            };
        }
        for passes in [1, 2, 5] {
            assert_dilates_as_a_full_scan(w, h, &rgba, passes);
        }
    }

    /// A `w`×`h` page of `rgba` dilated by `passes` row by row and by the definition: the
    /// same bits.
    fn assert_dilates_as_a_full_scan(w: usize, h: usize, rgba: &[[f32; 4]], passes: u32) {
        let page = || Page {
            width: w,
            height: h,
            rgba: rgba.to_vec(),
        };
        let (mut a, mut b) = (page(), page());
        dilate(&mut a, passes);
        dilate_full_scan(&mut b, passes);
        assert_eq!(bits(&a), bits(&b), "{w}×{h}, {passes} passes");
    }

    /// Pages one texel wide or tall: the shifted-row OR and the bounds of the unrolled
    /// neighbourhood at their edges.
    #[test]
    fn thin_pages_dilate_as_a_full_scan_does() {
        for (w, h) in [(1, 1), (1, 7), (7, 1), (2, 2), (3, 40)] {
            let mut rgba = vec![[0.0f32; 4]; w * h];
            for (i, px) in rgba.iter_mut().enumerate() {
                if i % 5 == 2 {
                    *px = [i as f32, 1.0 / (i + 1) as f32, 0.5, 1.0];
                }
            }
            for passes in [1, 2, 50] {
                assert_dilates_as_a_full_scan(w, h, &rgba, passes);
            }
        }
    }

    /// Pages built from texels in any order — shuffled, some listed twice with another value,
    /// some off the page — hold what placing them one by one in list order gives.
    #[test]
    fn pages_hold_the_texels_as_placed_one_by_one() {
        for (n, every) in [(97, 53), (300, 5)] {
            let (mut texels, mut values) = scattered(n, every);
            // Shuffle (a fixed hash order), then repeat every 7th texel with a new value and
            // add texels beyond the page's edge and on a page that does not exist.
            let mut h = 99u32;
            for i in (1..texels.len()).rev() {
                h = crate::lights::pcg_hash(h);
                let j = h as usize % (i + 1);
                texels.swap(i, j);
                values.swap(i, j);
            }
            for i in (0..texels.len()).step_by(7) {
                texels.push(texels[i]);
                values.push([i as f32, -1.0, f32::NAN]);
            }
            let off = |x, y, page| Texel {
                page,
                x,
                y,
                first: 0,
                count: 1,
            };
            texels.extend([off(n, 0, 0), off(0, n, 0), off(1, 1, 1)]);
            values.extend([[7.0; 3]; 3]);
            let mut want = vec![[0.0f32; 4]; (n * n) as usize];
            for (t, v) in texels.iter().zip(&values) {
                if t.page == 0 && t.x < n && t.y < n {
                    let c = v.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 });
                    want[(t.y * n + t.x) as usize] = [c[0], c[1], c[2], 1.0];
                }
            }
            let pages = build_pages(1, n, &texels, &values);
            let want = Page {
                width: n as usize,
                height: n as usize,
                rgba: want,
            };
            assert_eq!(bits(&pages[0]), bits(&want));
        }
    }

    #[test]
    fn every_texel_lands_on_its_own_page_in_order_or_not() {
        let texels: Vec<Texel> = (0..60u32)
            .map(|i| Texel {
                page: i / 20,
                x: i % 7,
                y: i % 5,
                first: i,
                count: 1,
            })
            .collect();
        let values: Vec<[f32; 3]> = (0..60).map(|i| [i as f32, 1.0, 2.0]).collect();
        let check = |pages: &[Page], texels: &[Texel], values: &[[f32; 3]]| {
            assert_eq!(pages.len(), 4, "the empty fourth page is there too");
            let mut covered = 0;
            for (p, page) in pages.iter().enumerate() {
                for (i, px) in page.rgba.iter().enumerate() {
                    let at = texels
                        .iter()
                        .zip(values)
                        .rfind(|(t, _)| t.page as usize == p && (t.y * 8 + t.x) as usize == i);
                    match at {
                        Some((_, v)) => {
                            assert_eq!(*px, [v[0], v[1], v[2], 1.0]);
                            covered += 1;
                        }
                        None => assert_eq!(*px, [0.0; 4]),
                    }
                }
            }
            assert_eq!(covered, 3 * 20);
        };
        check(&build_pages(4, 8, &texels, &values), &texels, &values);
        // Out of page order.
        let (mut t2, mut v2) = (texels.clone(), values.clone());
        t2.reverse();
        v2.reverse();
        check(&build_pages(4, 8, &t2, &v2), &t2, &v2);
    }

    #[test]
    fn non_finite_values_never_reach_a_page() {
        let texels = [Texel {
            page: 0,
            x: 0,
            y: 0,
            first: 0,
            count: 1,
        }];
        let pages = build_pages(1, 2, &texels, &[[f32::NAN, f32::INFINITY, -1.0]]);
        assert_eq!(pages[0].rgba[0], [0.0, 0.0, 0.0, 1.0]);
    }
}
