//! Post-process: texel values into page images, then dilation into the padding so that
//! bilinear filtering at chart borders never pulls in black. Covered texels keep A = 1; dilated
//! padding texels carry colour with A = 0.

use crate::output::exr::Page;
use crate::raster::Texel;
use rayon::prelude::*;

/// Pages with every covered texel set, one page per thread. Texels come in page order (raster
/// emits them by page, row and column), so each page's are one run.
pub fn build_pages(pages: u32, size: u32, texels: &[Texel], values: &[[f32; 3]]) -> Vec<Page> {
    let n = size as usize;
    let in_order = texels.is_sorted_by_key(|t| t.page);
    (0..pages)
        .into_par_iter()
        .map(|p| {
            let mut page = Page {
                width: n,
                height: n,
                rgba: vec![[0.0; 4]; n * n],
            };
            let run = if in_order {
                texels.partition_point(|t| t.page < p)..texels.partition_point(|t| t.page <= p)
            } else {
                0..texels.len()
            };
            for (t, v) in texels[run.clone()].iter().zip(&values[run]) {
                if t.page == p {
                    let clean = v.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 });
                    page.rgba[t.y as usize * n + t.x as usize] =
                        [clean[0], clean[1], clean[2], 1.0];
                }
            }
            page
        })
        .collect()
}

/// Grow covered texels outwards by `passes` rings: each empty texel next to filled ones takes
/// their average (8-neighbourhood). Deterministic: each pass reads only the previous one.
///
/// Each pass visits only the empty neighbours of the texels the previous pass filled (the
/// frontier), not the whole page: a sparse 2048² page dilates in milliseconds, not a third of a
/// second. Neighbours are summed in the same fixed order whatever the frontier's order, so the
/// result is the same as a full scan's, bit for bit.
pub fn dilate(page: &mut Page, passes: u32) {
    let (w, h) = (page.width, page.height);
    let mut filled: Vec<bool> = page.rgba.iter().map(|p| p[3] > 0.0).collect();
    let mut frontier: Vec<usize> = (0..filled.len()).filter(|&i| filled[i]).collect();
    let mut queued = vec![false; filled.len()];
    let mut candidates = Vec::new();
    let mut updates: Vec<(usize, [f32; 3])> = Vec::new();
    for _ in 0..passes {
        candidates.clear();
        for &f in &frontier {
            each_neighbour(f, w, h, |j| {
                if !filled[j] && !queued[j] {
                    queued[j] = true;
                    candidates.push(j);
                }
            });
        }
        if candidates.is_empty() {
            break;
        }
        updates.clear();
        updates.extend(candidates.iter().map(|&i| {
            let (mut acc, mut k) = ([0.0f32; 3], 0);
            each_neighbour(i, w, h, |j| {
                if filled[j] {
                    let v = page.rgba[j];
                    acc = [acc[0] + v[0], acc[1] + v[1], acc[2] + v[2]];
                    k += 1;
                }
            });
            (i, acc.map(|a| a / k as f32))
        }));
        for &(i, c) in &updates {
            page.rgba[i] = [c[0], c[1], c[2], 0.0];
            filled[i] = true;
            queued[i] = false;
        }
        std::mem::swap(&mut frontier, &mut candidates);
    }
}

/// Calls `f` with each of texel `i`'s 8 neighbours on a `w`×`h` page, row by row from the one
/// above (the order the sums are taken in, so the result never depends on the frontier's).
/// Interior texels — nearly all — skip the bounds checks.
#[inline(always)]
fn each_neighbour(i: usize, w: usize, h: usize, mut f: impl FnMut(usize)) {
    let (x, y) = (i % w, i / w);
    if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
        let (up, down) = (i - w, i + w);
        for j in [up - 1, up, up + 1, i - 1, i + 1, down - 1, down, down + 1] {
            f(j);
        }
        return;
    }
    for ny in y.saturating_sub(1)..(y + 2).min(h) {
        for nx in x.saturating_sub(1)..(x + 2).min(w) {
            if (nx, ny) != (x, y) {
                f(ny * w + nx);
            }
        }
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

    #[test]
    fn frontier_dilation_equals_a_full_scan() {
        // A sparse page of scattered texels and a few blocks, with irregular values.
        let n = 97u32;
        let mut texels = Vec::new();
        let mut values = Vec::new();
        let mut h = 12345u32;
        for y in 0..n {
            for x in 0..n {
                h = crate::lights::pcg_hash(h);
                let block = (10..30).contains(&x) && (40..47).contains(&y);
                if block || h.is_multiple_of(53) {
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
        for passes in [1, 3, 6, 200] {
            let mut a = build_pages(1, n, &texels, &values);
            let mut b = build_pages(1, n, &texels, &values);
            dilate(&mut a[0], passes);
            dilate_full_scan(&mut b[0], passes);
            let bits =
                |p: &Page| -> Vec<u32> { p.rgba.iter().flatten().map(|v| v.to_bits()).collect() };
            assert_eq!(bits(&a[0]), bits(&b[0]), "{passes} passes");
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
        // Out of page order (never from raster, but still right).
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
