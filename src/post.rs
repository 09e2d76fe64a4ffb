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
pub fn dilate(page: &mut Page, passes: u32) {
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
        if updates.is_empty() {
            break;
        }
        for (i, c) in updates {
            page.rgba[i] = [c[0], c[1], c[2], 0.0];
            filled[i] = true;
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
