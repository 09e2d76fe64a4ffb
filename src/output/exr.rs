//! EXR atlas pages: linear RGBA, ZIP-compressed, 32-bit float (or half on request, clamped at
//! 65504 with a warning — never Inf). A = 1 on covered texels, 0 on padding.

use anyhow::{Result, anyhow};
use exr::prelude::*;
use std::path::Path;

/// One page of the atlas.
pub struct Page {
    pub width: usize,
    pub height: usize,
    /// Row-major RGBA, row 0 = the first scan line (glTF UV v = 0).
    pub rgba: Vec<[f32; 4]>,
}

pub const HALF_MAX: f32 = 65504.0;

/// Write a page. Returns how many values had to be clamped for half precision.
pub fn write_page(path: &Path, page: &Page, half: bool) -> Result<usize> {
    let (w, h) = (page.width, page.height);
    let px = &page.rgba;
    let encoding = Encoding {
        compression: Compression::ZIP16,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let mut clamped = 0;
    let result = if half {
        clamped = px
            .iter()
            .flat_map(|p| p.iter())
            .filter(|v| v.abs() > HALF_MAX)
            .count();
        let channels = SpecificChannels::rgba(|pos: Vec2<usize>| {
            let p = px[pos.y() * w + pos.x()];
            let c = |v: f32| f16::from_f32(v.clamp(-HALF_MAX, HALF_MAX));
            (c(p[0]), c(p[1]), c(p[2]), c(p[3]))
        });
        let layer = Layer::new(
            (w, h),
            LayerAttributes::named("lightmap"),
            encoding,
            channels,
        );
        Image::from_layer(layer).write().to_file(path)
    } else {
        let channels = SpecificChannels::rgba(|pos: Vec2<usize>| {
            let p = px[pos.y() * w + pos.x()];
            (p[0], p[1], p[2], p[3])
        });
        let layer = Layer::new(
            (w, h),
            LayerAttributes::named("lightmap"),
            encoding,
            channels,
        );
        Image::from_layer(layer).write().to_file(path)
    };
    result.map_err(|e| anyhow!("cannot write {}: {e}", path.display()))?;
    Ok(clamped)
}

/// Read a page back (tests, `lumel preview`, the accuracy sweep).
pub fn read_page(path: &Path) -> Result<Page> {
    let image = read_first_rgba_layer_from_file(
        path,
        |res, _| Page {
            width: res.width(),
            height: res.height(),
            rgba: vec![[0.0; 4]; res.width() * res.height()],
        },
        |page: &mut Page, pos, (r, g, b, a): (f32, f32, f32, f32)| {
            let w = page.width;
            page.rgba[pos.y() * w + pos.x()] = [r, g, b, a];
        },
    )
    .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
    Ok(image.layer_data.channel_data.pixels)
}
