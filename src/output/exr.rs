//! EXR atlas pages: linear RGBA, ZIP-compressed, 32-bit float (or half on request, clamped at
//! 65504 with a warning — never Inf). A = 1 on covered texels, 0 on padding.
//!
//! Pages are encoded here rather than by the `exr` crate's writer (which still reads them back)
//! because deflate is nearly all of writing a page and `exr` fixes its level at 4; here it is
//! [`LEVEL`]. Each scan-line block is packed straight into ZIP's layout and deflated on the rayon
//! pool. At `exr`'s level the file is the one `exr` writes, byte for byte
//! (`pages_are_byte_for_byte_what_the_exr_crate_writes`): same attributes in the same order, same
//! ZIP preprocessing (OpenEXR's `ImfZip.cpp`: bytes split into even and odd halves, then
//! differences + 128), miniz_oxide's zlib stream, raw where that is no smaller.

use anyhow::{Result, anyhow};
use half::f16;
use rayon::prelude::*;
use std::path::Path;

/// One page of the atlas.
pub struct Page {
    pub width: usize,
    pub height: usize,
    /// Row-major RGBA, row 0 = the first scan line (glTF UV v = 0).
    pub rgba: Vec<[f32; 4]>,
}

pub const HALF_MAX: f32 = 65504.0;

/// Scan lines per block: OpenEXR's ZIP compression (ZIPS is one line).
const LINES: usize = 16;
/// OpenEXR's compression code for ZIP.
const ZIP_COMPRESSION: u8 = 3;
/// Deflate level: miniz's fast greedy path. On zdm2's two 1024² pages it halves deflate's
/// time against level 4 (the `exr` crate's; the bake's write stage 0.135 → 0.085 s) for files
/// 14–20 % larger — pages are an engine's import input, written every bake.
const LEVEL: u8 = 1;
/// The `exr` crate's level, at which the encoding matches its writer byte for byte.
#[cfg(test)]
const EXR_CRATE_LEVEL: u8 = 4;
/// Channels in the order the file stores them (alphabetical), as indices into a pixel.
const CHANNELS: [(&str, usize); 4] = [("A", 3), ("B", 2), ("G", 1), ("R", 0)];

/// A page as the bytes of an EXR file, and how many values had to be clamped for half precision.
pub fn encode_page(page: &Page, half: bool) -> Result<(Vec<u8>, usize)> {
    encode_page_at(page, half, LEVEL)
}

fn encode_page_at(page: &Page, half: bool, level: u8) -> Result<(Vec<u8>, usize)> {
    let (w, h) = (page.width, page.height);
    if w == 0 || h == 0 || w > i32::MAX as usize || h > i32::MAX as usize {
        return Err(anyhow!("cannot encode a {w}×{h} page"));
    }
    if page.rgba.len() != w * h {
        return Err(anyhow!(
            "a {w}×{h} page holds {} pixels, not {}",
            page.rgba.len(),
            w * h
        ));
    }
    let clamped = if half {
        page.rgba
            .par_iter()
            .map(|p| p.iter().filter(|v| v.abs() > HALF_MAX).count())
            .sum()
    } else {
        0
    };
    let blocks: Vec<Vec<u8>> = (0..h.div_ceil(LINES))
        .into_par_iter()
        .map(|b| block(page, b * LINES, LINES.min(h - b * LINES), half, level))
        .collect();
    let head = header(w, h, half, blocks.len());
    let table = blocks.len() * 8;
    let size = head.len() + table + blocks.iter().map(|b| 8 + b.len()).sum::<usize>();
    let mut out = Vec::with_capacity(size);
    out.extend_from_slice(&head);
    let mut at = (head.len() + table) as u64;
    for b in &blocks {
        out.extend_from_slice(&at.to_le_bytes());
        at += 8 + b.len() as u64;
    }
    for (i, b) in blocks.iter().enumerate() {
        out.extend_from_slice(&((i * LINES) as i32).to_le_bytes());
        out.extend_from_slice(&(b.len() as i32).to_le_bytes());
        out.extend_from_slice(b);
    }
    Ok((out, clamped))
}

/// One block's chunk data: lines `y0..y0 + lines`, every channel's samples of a line in turn
/// (little-endian), in ZIP's byte-split, differenced layout, deflated — or raw if that is no
/// smaller. The split is made straight from the samples: a sample's little-endian bytes sit at
/// even then odd offsets (every sample is 2 or 4 bytes, so it starts at an even one), so bytes
/// 0 and 2 of each go to the first half and 1 and 3 to the second, in order.
fn block(page: &Page, y0: usize, lines: usize, half: bool, level: u8) -> Vec<u8> {
    let w = page.width;
    let bytes = if half { 2 } else { 4 };
    let n = lines * CHANNELS.len() * w * bytes;
    // The split written in place, a run of one channel of one line at a time into each half.
    let mut split = vec![0u8; n];
    let (evens, odds) = split.split_at_mut(n / 2);
    let run = w * bytes / 2;
    let runs = evens.chunks_exact_mut(run).zip(odds.chunks_exact_mut(run));
    let rows = (y0..y0 + lines).flat_map(|y| CHANNELS.map(|(_, k)| (y, k)));
    for ((e, o), (y, k)) in runs.zip(rows) {
        let row = &page.rgba[y * w..(y + 1) * w];
        if half {
            for ((p, e), o) in row.iter().zip(e.iter_mut()).zip(o.iter_mut()) {
                [*e, *o] = half_sample(p[k]).to_le_bytes();
            }
        } else {
            for ((p, e), o) in row
                .iter()
                .zip(e.chunks_exact_mut(2))
                .zip(o.chunks_exact_mut(2))
            {
                let [a, b, c, d] = p[k].to_le_bytes();
                e.copy_from_slice(&[a, c]);
                o.copy_from_slice(&[b, d]);
            }
        }
    }
    // Each byte minus its predecessor, plus 128 (the first byte as it is).
    let mut diff = Vec::with_capacity(n);
    diff.push(split[0]);
    diff.extend(
        split
            .windows(2)
            .map(|p| p[1].wrapping_sub(p[0]).wrapping_add(128)),
    );
    let packed = miniz_oxide::deflate::compress_to_vec_zlib(&diff, level);
    if packed.len() < n {
        packed
    } else {
        // Raw: the samples as they are, line by line and channel by channel — the two halves
        // of the split interleaved back (every sample has an even number of bytes).
        let (evens, odds) = split.split_at(n / 2);
        evens.iter().zip(odds).flat_map(|(&a, &b)| [a, b]).collect()
    }
}

fn half_sample(v: f32) -> f16 {
    f16::from_f32(v.clamp(-HALF_MAX, HALF_MAX))
}

/// The header of a single-part scan-line file: the attributes `exr` writes, in its order.
fn header(w: usize, h: usize, half: bool, chunks: usize) -> Vec<u8> {
    fn attribute(out: &mut Vec<u8>, name: &str, kind: &str, value: &[u8]) {
        for s in [name, kind] {
            out.extend_from_slice(s.as_bytes());
            out.push(0);
        }
        out.extend_from_slice(&(value.len() as i32).to_le_bytes());
        out.extend_from_slice(value);
    }
    let i32s = |v: &[i32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let f32s = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let window = i32s(&[0, 0, w as i32 - 1, h as i32 - 1]);
    let mut channels = Vec::new();
    for (name, _) in CHANNELS {
        channels.extend_from_slice(name.as_bytes());
        channels.push(0);
        // Pixel type (1 half, 2 float); pLinear (a hint to lossy codecs: alpha is linear, as
        // `exr` marks it) and three reserved bytes; x and y sampling.
        let linear = i32::from(name == "A");
        channels.extend_from_slice(&i32s(&[if half { 1 } else { 2 }, linear, 1, 1]));
    }
    channels.push(0);

    let mut out = vec![0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0];
    attribute(&mut out, "chunkCount", "int", &i32s(&[chunks as i32]));
    attribute(&mut out, "channels", "chlist", &channels);
    attribute(&mut out, "compression", "compression", &[ZIP_COMPRESSION]);
    attribute(&mut out, "lineOrder", "lineOrder", &[0]);
    attribute(&mut out, "displayWindow", "box2i", &window);
    attribute(&mut out, "pixelAspectRatio", "float", &f32s(&[1.0]));
    attribute(&mut out, "screenWindowCenter", "v2f", &f32s(&[0.0, 0.0]));
    attribute(&mut out, "screenWindowWidth", "float", &f32s(&[1.0]));
    attribute(&mut out, "dataWindow", "box2i", &window);
    attribute(&mut out, "type", "string", b"scanlineimage");
    attribute(&mut out, "name", "string", b"lightmap");
    out.push(0);
    out
}

/// Read a page back (tests, `lumel preview`, the accuracy sweep).
pub fn read_page(path: &Path) -> Result<Page> {
    use exr::prelude::*;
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

#[cfg(test)]
mod exr_test {
    use super::*;
    use exr::prelude::{
        AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer,
        LayerAttributes, LineOrder, WritableImage,
    };

    /// The `exr` crate's own writer: the independent encoding the hand-written one must match.
    fn exr_crate_bytes(page: &Page, half: bool) -> Vec<u8> {
        let (w, px) = (page.width, &page.rgba);
        let encoding = Encoding {
            compression: Compression::ZIP16,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        // One plane per channel, in either precision: one layer, whichever `half` is.
        let plane = |k: usize| -> FlatSamples {
            if half {
                FlatSamples::F16(px.iter().map(|p| half_sample(p[k])).collect())
            } else {
                FlatSamples::F32(px.iter().map(|p| p[k]).collect())
            }
        };
        let list = CHANNELS
            .into_iter()
            .map(|(name, k)| AnyChannel::new(name, plane(k)))
            .collect();
        let layer = Layer::new(
            (w, page.height),
            LayerAttributes::named("lightmap"),
            encoding,
            AnyChannels::sort(list),
        );
        let mut out = std::io::Cursor::new(Vec::new());
        Image::from_layer(layer)
            .write()
            .to_buffered(&mut out)
            .unwrap();
        out.into_inner()
    }

    /// A page like a bake's: smooth lit charts (compressible), noise (raw blocks), zero
    /// padding, a partial last block (height not a multiple of 16), values past half's range.
    fn test_page(w: usize, h: usize) -> Page {
        let mut s = 7u32;
        let rgba = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                s = crate::lights::pcg_hash(s);
                if y < 20.0 {
                    // Random mantissas and exponents: blocks that do not compress.
                    let m = |k: u32| f32::from_bits(crate::lights::pcg_hash(s ^ k) & 0xBF7F_FFFF);
                    [m(1), m(2), m(3), m(4)]
                } else if x < w as f32 * 0.6 {
                    [(x * 0.25 + y) * 3e3, (x * y).sqrt(), 1.0 / (1.0 + x), 1.0]
                } else {
                    [0.0; 4]
                }
            })
            .collect();
        Page {
            width: w,
            height: h,
            rgba,
        }
    }

    /// Each chunk's data size, read through the file's offset table (the header ends after
    /// the `name` attribute's value and the terminating zero).
    fn chunk_sizes(file: &[u8], chunks: usize) -> Vec<usize> {
        let header = file.windows(8).position(|w| w == b"lightmap").unwrap() + 9;
        (0..chunks)
            .map(|i| {
                let at = header + 8 * i;
                let offset = u64::from_le_bytes(file[at..at + 8].try_into().unwrap()) as usize;
                i32::from_le_bytes(file[offset + 4..offset + 8].try_into().unwrap()) as usize
            })
            .collect()
    }

    #[test]
    fn pages_are_byte_for_byte_what_the_exr_crate_writes() {
        for (w, h) in [(67, 53), (128, 128), (1, 1), (300, 17)] {
            let page = test_page(w, h);
            for half in [false, true] {
                let (ours, _) = encode_page_at(&page, half, EXR_CRATE_LEVEL).unwrap();
                let theirs = exr_crate_bytes(&page, half);
                // Both kinds of chunk occur: deflated, and raw where deflate would not shrink.
                let blocks = h.div_ceil(LINES);
                let raw = |b: usize| LINES.min(h - b * LINES) * 4 * w * if half { 2 } else { 4 };
                let sizes = chunk_sizes(&ours, blocks);
                if (w, h) == (67, 53) && !half {
                    assert!((0..blocks).any(|b| sizes[b] == raw(b)), "{sizes:?}");
                    assert!((0..blocks).any(|b| sizes[b] < raw(b)), "{sizes:?}");
                }
                let first = ours.iter().zip(&theirs).position(|(a, b)| a != b);
                assert!(
                    first.is_none() && ours.len() == theirs.len(),
                    "{w}×{h}, half {half}: {} vs {} bytes, first difference at {first:?}",
                    ours.len(),
                    theirs.len()
                );
            }
        }
    }

    #[test]
    fn pages_read_back_bit_for_bit_and_half_clamps_are_counted() {
        let page = test_page(67, 53);
        let dir = std::env::temp_dir().join(format!("lumel_exr_test_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.exr");
        let write = |half: bool| {
            let (bytes, clamped) = encode_page(&page, half).unwrap();
            std::fs::write(&path, bytes).unwrap();
            clamped
        };
        assert_eq!(write(false), 0);
        let back = read_page(&path).unwrap();
        assert_eq!((back.width, back.height), (67, 53));
        let bits =
            |p: &Page| -> Vec<u32> { p.rgba.iter().flatten().map(|v| v.to_bits()).collect() };
        assert_eq!(bits(&back), bits(&page));

        let over = page
            .rgba
            .iter()
            .flatten()
            .filter(|v| v.abs() > HALF_MAX)
            .count();
        assert!(over > 0, "the test page must reach past half's range");
        assert_eq!(write(true), over);
        let back = read_page(&path).unwrap();
        for (b, p) in back.rgba.iter().flatten().zip(page.rgba.iter().flatten()) {
            assert_eq!(*b, half_sample(*p).to_f32());
            assert!(b.is_finite());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_page_whose_size_does_not_match_its_pixels_is_an_error() {
        let mut page = test_page(4, 4);
        page.rgba.pop();
        assert!(encode_page(&page, false).is_err());
    }
}
