//! Post-process: texel values into page images, then dilation into the padding so that
//! bilinear filtering at chart borders never pulls in black. Covered texels keep A = 1; dilated
//! padding texels carry colour with A = 0.

use crate::output::exr::Page;
use crate::raster::Texel;

/// Pages with every covered texel set.
pub fn build_pages(pages: u32, size: u32, texels: &[Texel], values: &[[f32; 3]]) -> Vec<Page> {
    let n = size as usize;
    let mut out: Vec<Page> = (0..pages)
        .map(|_| Page {
            width: n,
            height: n,
            rgba: vec![[0.0; 4]; n * n],
        })
        .collect();
    for (t, v) in texels.iter().zip(values) {
        let clean = v.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 });
        out[t.page as usize].rgba[t.y as usize * n + t.x as usize] =
            [clean[0], clean[1], clean[2], 1.0];
    }
    out
}

/// Grow covered texels outwards by `passes` rings: each empty texel next to filled ones takes
/// their average (8-neighbourhood). Deterministic: each pass reads only the previous one.
///
/// Each pass visits only the empty neighbours of the texels the previous pass filled (the
/// frontier), not the whole page: a sparse 2048² page dilates in milliseconds, not a third of a
/// second. Neighbours are summed in the same fixed order whatever the frontier's order, so the
/// result is the same as a full scan's, bit for bit.
pub fn dilate(page: &mut Page, passes: u32) {
    let (w, h) = (page.width as i64, page.height as i64);
    let mut filled: Vec<bool> = page.rgba.iter().map(|p| p[3] > 0.0).collect();
    let mut frontier: Vec<usize> = (0..filled.len()).filter(|&i| filled[i]).collect();
    let mut queued = vec![false; filled.len()];
    let neighbours = |i: usize| {
        let (x, y) = (i as i64 % w, i as i64 / w);
        (-1..=1i64)
            .flat_map(move |dy| (-1..=1i64).map(move |dx| (x + dx, y + dy, dx, dy)))
            .filter(move |&(nx, ny, dx, dy)| {
                (dx, dy) != (0, 0) && nx >= 0 && ny >= 0 && nx < w && ny < h
            })
            .map(move |(nx, ny, _, _)| (ny * w + nx) as usize)
    };
    for _ in 0..passes {
        let mut candidates = Vec::new();
        for &f in &frontier {
            for j in neighbours(f) {
                if !filled[j] && !queued[j] {
                    queued[j] = true;
                    candidates.push(j);
                }
            }
        }
        if candidates.is_empty() {
            break;
        }
        let updates: Vec<(usize, [f32; 3])> = candidates
            .iter()
            .map(|&i| {
                let (mut acc, mut k) = ([0.0f32; 3], 0);
                for j in neighbours(i) {
                    if filled[j] {
                        for (a, v) in acc.iter_mut().zip(page.rgba[j]) {
                            *a += v;
                        }
                        k += 1;
                    }
                }
                (i, acc.map(|a| a / k as f32))
            })
            .collect();
        for &(i, c) in &updates {
            page.rgba[i] = [c[0], c[1], c[2], 0.0];
            filled[i] = true;
            queued[i] = false;
        }
        frontier = candidates;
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
