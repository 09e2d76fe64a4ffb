//! Tonemapped PNG previews of atlas pages (`--png`): Reinhard on exposure-normalised values,
//! then sRGB, so a page is readable whatever the scene's light units.

use super::exr::Page;
use anyhow::Result;

/// The exposure that maps the 99th percentile of covered texels' luminance to 1.
pub fn auto_exposure(pages: &[&Page]) -> f32 {
    exposure_for(
        pages
            .iter()
            .flat_map(|p| p.rgba.iter())
            .filter(|p| p[3] > 0.0)
            .map(|p| [p[0], p[1], p[2]]),
    )
}

/// The exposure that maps the 99th percentile of these colours' luminance to 1 (1 if none is
/// positive): pages here, preview pixels in `preview.rs`.
pub fn exposure_for(rgb: impl Iterator<Item = [f32; 3]>) -> f32 {
    let mut lum: Vec<f32> = rgb
        .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
        .filter(|l| *l > 0.0 && l.is_finite())
        .collect();
    if lum.is_empty() {
        return 1.0;
    }
    lum.sort_by(f32::total_cmp);
    let p99 = lum[(lum.len() * 99 / 100).min(lum.len() - 1)];
    if p99 > 0.0 { 1.0 / p99 } else { 1.0 }
}

pub fn srgb(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

pub fn tonemap(v: f32, exposure: f32) -> u8 {
    let x = (v * exposure).max(0.0);
    srgb(2.0 * x / (1.0 + x))
}

pub fn encode_page(page: &Page, exposure: f32) -> Result<Vec<u8>> {
    let mut img = image::RgbImage::new(page.width as u32, page.height as u32);
    for (i, p) in page.rgba.iter().enumerate() {
        let (x, y) = ((i % page.width) as u32, (i / page.width) as u32);
        img.put_pixel(x, y, image::Rgb([0, 1, 2].map(|c| tonemap(p[c], exposure))));
    }
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}
