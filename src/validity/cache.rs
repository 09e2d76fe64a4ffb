//! The validity cache: `STEM.validity.bin` beside the outputs, the verdict of every texel
//! sample (inside geometry or not), so a re-bake of an unchanged level — new lights, their
//! colours, ambient, shadow settings — skips the probes. Validity reads only the samples, the
//! level's triangles and two scales, never the lights, and the key is a hash of exactly what it
//! reads (not of the settings that produced it): a cached verdict is used only for the very
//! samples and BVH it was computed for, whatever changed upstream.
//!
//! Format (little-endian): magic `LUMELVD1`, the 16-byte key, the sample count (u64), then one
//! bit per sample (bit k % 8 of byte k / 8: sample k is invalid).

use super::{
    AMONG_LIMIT, MIN_SAMPLES, NEAR_LIMIT, PROBES, QUERY_LIMIT, REACH_MARGIN, REACH_TEXELS, RUN,
    SCREEN_TEXELS, SPLIT_SAMPLES, TILE_SHIFT,
};
use crate::bvh::Occluders;
use crate::raster::Samples;
use rayon::prelude::*;
use xxhash_rust::xxh3::{Xxh3, xxh3_128};

const MAGIC: &[u8; 8] = b"LUMELVD1";
/// Bytes hashed as one piece: fixed, so the key does not depend on how rayon splits the work.
const PIECE: usize = 1 << 20;
/// Triangles hashed as one piece.
const TRIANGLE_PIECE: usize = 1 << 14;

/// The key of a validity verdict: a 128-bit hash (XXH3; a cache key, not a signature) of
/// lumel's build, validity's constants, the scales, the BVH (layout, scale, node count and its
/// triangles in its own order — which triangle a probe meets first at a tie follows the tree)
/// and every byte of the samples, their texels and their triangles. Sample data is hashed in
/// parallel pieces (≈ 6 GB/s a core here: 36 MB for zdm2 at one sample per texel).
pub fn key(samples: &Samples, all: &Occluders, texel_size: f32, scene_scale: f32) -> u128 {
    let bytes: [&[u8]; 3] = [
        bytemuck::cast_slice(&samples.samples),
        bytemuck::cast_slice(&samples.texels),
        bytemuck::cast_slice(&samples.triangles),
    ];
    let pieces: Vec<u128> = bytes
        .iter()
        .flat_map(|b| b.chunks(PIECE))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(xxh3_128)
        .collect();
    let triangles: Vec<u128> = all
        .tris
        .par_chunks(TRIANGLE_PIECE)
        .map(|c| {
            let flat: Vec<f32> = (c.iter().flatten()).flat_map(|v| [v.x, v.y, v.z]).collect();
            xxh3_128(bytemuck::cast_slice(&flat))
        })
        .collect();
    let mut h = Xxh3::new();
    h.update(MAGIC);
    h.update(crate::LONG_VERSION.as_bytes());
    for c in [
        PROBES,
        AMONG_LIMIT as u32,
        NEAR_LIMIT as u32,
        QUERY_LIMIT as u32,
        MIN_SAMPLES,
        SPLIT_SAMPLES,
        TILE_SHIFT,
        RUN as u32,
    ] {
        h.update(&c.to_le_bytes());
    }
    for f in [
        REACH_TEXELS,
        SCREEN_TEXELS,
        REACH_MARGIN,
        texel_size,
        scene_scale,
        all.space,
    ] {
        h.update(&f.to_bits().to_le_bytes());
    }
    h.update(&[all.layout() as u8]);
    h.update(&(all.node_count() as u64).to_le_bytes());
    for b in bytes {
        h.update(&(b.len() as u64).to_le_bytes());
    }
    h.update(&(all.tris.len() as u64).to_le_bytes());
    for p in pieces.iter().chain(&triangles) {
        h.update(&p.to_le_bytes());
    }
    h.digest128()
}

/// The size of the file for `samples` samples' verdicts.
pub fn file_size(samples: usize) -> u64 {
    (MAGIC.len() + 16 + 8 + samples.div_ceil(8)) as u64
}

/// The file for `invalid` (one flag per sample) under `key`.
pub fn encode(key: u128, invalid: &[bool]) -> Vec<u8> {
    let mut out = Vec::with_capacity(file_size(invalid.len()) as usize);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&key.to_le_bytes());
    out.extend_from_slice(&(invalid.len() as u64).to_le_bytes());
    out.extend(
        invalid
            .chunks(8)
            .map(|c| (c.iter().enumerate()).fold(0u8, |b, (k, &bad)| b | ((bad as u8) << k))),
    );
    out
}

/// The verdicts in `bytes`, if it is a validity cache for `key` and `samples` samples.
pub fn decode(bytes: &[u8], key: u128, samples: usize) -> Option<Vec<bool>> {
    let rest = bytes.strip_prefix(MAGIC)?;
    let (k, rest) = rest.split_first_chunk::<16>()?;
    let (n, bits) = rest.split_first_chunk::<8>()?;
    if u128::from_le_bytes(*k) != key
        || u64::from_le_bytes(*n) != samples as u64
        || bits.len() != samples.div_ceil(8)
    {
        return None;
    }
    // Bits past the last sample must be clear, as `encode` leaves them.
    if !samples.is_multiple_of(8) && bits.last().is_some_and(|&b| b >> (samples % 8) != 0) {
        return None;
    }
    Some(
        (0..samples)
            .map(|k| bits[k / 8] >> (k % 8) & 1 == 1)
            .collect(),
    )
}

#[cfg(test)]
mod cache_test {
    use super::*;
    use crate::bvh::{BuildQuality, Layout};
    use crate::raster::{Sample, Texel};
    use glam::Vec3;

    fn level() -> (Samples, Vec<[Vec3; 3]>, Occluders) {
        let tris: Vec<[Vec3; 3]> = (0..50)
            .map(|i| {
                let x = i as f32 * 0.1;
                [
                    Vec3::new(x, 0.0, 0.0),
                    Vec3::new(x + 0.1, 0.0, 0.0),
                    Vec3::new(x, 0.0, 0.1),
                ]
            })
            .collect();
        let occ = Occluders::build_with_box_queries(&tris, Layout::Wide, BuildQuality::Medium);
        let samples = (0..3000u32)
            .map(|k| Sample {
                position: [k as f32 * 1e-3, 0.0, 0.05],
                material: 0,
                normal: [0.0, 1.0, 0.0],
                seed: k.wrapping_mul(2654435761),
                geo_normal: [0.0, 1.0, 0.0],
                texel: k,
            })
            .collect::<Vec<_>>();
        let texels = (0..3000u32)
            .map(|k| Texel {
                page: 0,
                x: k % 64,
                y: k / 64,
                first: k,
                count: 1,
            })
            .collect();
        let triangles = (0..3000u32).map(|k| k % 50).collect();
        let s = Samples {
            samples,
            texels,
            origins: Vec::new(),
            triangles,
        };
        (s, tris, occ)
    }

    #[test]
    fn verdicts_round_trip_and_anything_else_is_refused() {
        for n in [0usize, 1, 7, 8, 9, 1000, 1003] {
            let invalid: Vec<bool> = (0..n).map(|k| (k * 7919) % 5 == 0).collect();
            let bytes = encode(42, &invalid);
            assert_eq!(bytes.len() as u64, file_size(n));
            assert_eq!(decode(&bytes, 42, n), Some(invalid.clone()));
            assert_eq!(decode(&bytes, 43, n), None, "another key");
            assert_eq!(decode(&bytes, 42, n + 1), None, "another sample count");
            for cut in [0, 8, 24, 31, bytes.len().saturating_sub(1)] {
                if cut < bytes.len() {
                    assert_eq!(decode(&bytes[..cut], 42, n), None, "cut at {cut}");
                }
            }
            let mut longer = bytes.clone();
            longer.push(0);
            assert_eq!(decode(&longer, 42, n), None, "trailing bytes");
            let mut magic = bytes.clone();
            magic[0] ^= 1;
            assert_eq!(decode(&magic, 42, n), None, "magic");
            if !n.is_multiple_of(8) {
                let mut stray = bytes.clone();
                *stray.last_mut().unwrap() |= 0x80;
                assert_eq!(decode(&stray, 42, n), None, "a bit past the last sample");
            }
        }
    }

    /// The key changes with any one bit of what validity reads, and not with the thread count.
    #[test]
    fn the_key_follows_every_input_and_not_the_threads() {
        let (s, mut tris, occ) = level();
        let base = key(&s, &occ, 0.25, 10.0);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        assert_eq!(one.install(|| key(&s, &occ, 0.25, 10.0)), base);
        assert_ne!(key(&s, &occ, 0.25f32.next_up(), 10.0), base, "texel size");
        assert_ne!(key(&s, &occ, 0.25, 10.0f32.next_up()), base, "scene scale");
        let flip = |f: &dyn Fn(&mut Samples)| {
            let mut t = Samples {
                samples: s.samples.clone(),
                texels: s.texels.clone(),
                origins: Vec::new(),
                triangles: s.triangles.clone(),
            };
            f(&mut t);
            key(&t, &occ, 0.25, 10.0)
        };
        // The last sample: past the first piece of a hashed array, in its own tail.
        assert_ne!(
            flip(&|t| t.samples[2999].position[0] = t.samples[2999].position[0].next_up()),
            base
        );
        assert_ne!(flip(&|t| t.samples[0].geo_normal[2] = 1e-30), base);
        assert_ne!(flip(&|t| t.samples[1500].seed ^= 1), base);
        assert_ne!(flip(&|t| t.texels[10].count = 2), base);
        assert_ne!(flip(&|t| t.triangles[2999] = 1), base);
        assert_ne!(
            flip(&|t| {
                t.samples.pop();
            }),
            base
        );
        // Moving one triangle by a ULP, or another layout of the same triangles.
        let same = Occluders::build_with_box_queries(&tris, Layout::Wide, BuildQuality::Medium);
        assert_eq!(
            key(&s, &same, 0.25, 10.0),
            base,
            "the same triangles, built again"
        );
        tris[49][1].x = tris[49][1].x.next_up();
        let moved = Occluders::build_with_box_queries(&tris, Layout::Wide, BuildQuality::Medium);
        assert_ne!(key(&s, &moved, 0.25, 10.0), base, "a triangle moved");
        let binary = Occluders::build_with_box_queries(&tris, Layout::Binary, BuildQuality::Medium);
        assert_ne!(
            key(&s, &binary, 0.25, 10.0),
            key(&s, &moved, 0.25, 10.0),
            "layout"
        );
    }
}
