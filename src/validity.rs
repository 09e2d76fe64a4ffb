//! Invalid samples: sample points that lie inside closed geometry — a floor under a box that
//! stands on it, the strip of floor inside a wall's foot — are dropped before the bake, and a
//! texel left with no valid sample is left uncovered for dilation to fill from its valid
//! neighbours. Otherwise a texel straddling a wall's foot averages the lit and the unlit side,
//! and the lightmap's bilinear filter leaks light under the wall.
//!
//! The test is the one lightmappers use (Unity's "backface tolerance", Bakery's texel
//! validity): short probe rays from the sample; if the nearest surface any probe meets is a
//! back face (its winding faces away from the probe), the sample is inside something. Probes
//! reach two texels, so only geometry that matters at the lightmap's resolution counts.
//! Cost on zdm2 (28.5 M samples): see README, "Performance".

use crate::bvh::{NO_OCCLUDER, Occluders, offset_ray_origin};
use crate::lights::{hash_to_unit, orthonormal_basis, sin_cos_turns};
use crate::raster::{Origin, Sample, Samples, Texel};
use glam::Vec3;
use rayon::prelude::*;

/// Probes per sample: along the face normal and three at 70° from it, 120° apart.
const PROBES: u32 = 4;
/// Probe length in texels.
const REACH_TEXELS: f32 = 2.0;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Dropped {
    pub samples: u64,
    pub texels: u64,
}

/// Reach of the screening probes, in texels: probe reach plus a texel's width.
const SCREEN_TEXELS: f32 = REACH_TEXELS + 1.5;

/// The probe directions from a sample: along the face normal, then three at 70° from it,
/// 120° apart around it from a per-sample random turn. The frame and the turn's sine and cosine
/// are computed once; the other two directions rotate them by ±120° (exact constants).
fn probe_dirs(s: &Sample) -> [Vec3; PROBES as usize] {
    let ng = Vec3::from(s.geo_normal);
    let (t, b) = orthonormal_basis(ng);
    let (sin70, cos70) = (0.939_692_6f32, 0.342_020_1f32);
    let (sp, cp) = sin_cos_turns(hash_to_unit(s.seed ^ 0x5EED_u32));
    // cos/sin of 120°.
    let (c3, s3) = (-0.5f32, 0.866_025_4f32);
    let dir = |cp: f32, sp: f32| (t * (cp * sin70) + b * (sp * sin70) + ng * cos70).normalize();
    [
        ng,
        dir(cp, sp),
        dir(cp * c3 - sp * s3, sp * c3 + cp * s3),
        dir(cp * c3 + sp * s3, sp * c3 - cp * s3),
    ]
}

/// The nearest hit of each probe within `reach` (world units): its distance, and whether it is
/// a back face (the triangle's winding faces away from the probe).
/// `cache` holds one hit-cache slot per probe ([`Occluders::closest_cached`]): a neighbouring
/// sample's probe mostly meets the same triangle, which then bounds the search.
fn probe_hits(
    s: &Sample,
    all: &Occluders,
    reach: f32,
    scene_scale: f32,
    cache: &mut Cache,
) -> [Option<(f32, bool)>; PROBES as usize] {
    let ng = Vec3::from(s.geo_normal);
    let origin = offset_ray_origin(Vec3::from(s.position), ng, scene_scale);
    let dirs = probe_dirs(s);
    std::array::from_fn(|k| {
        let dir = dirs[k];
        all.closest_cached(origin, dir, reach, &mut cache[k])
            .map(|(t, i)| {
                let [a, b, c] = all.tris[i];
                (t, Vec3::from((b - a).cross(c - a)).dot(dir) > 0.0)
            })
    })
}

/// Hit-cache slots, one per probe, for a run of neighbouring samples.
type Cache = [u32; PROBES as usize];
const EMPTY: Cache = [NO_OCCLUDER; PROBES as usize];
/// Samples or texels per run: fixed, so the caches (and so the rare tie between two
/// triangles at exactly one distance) do not depend on how rayon splits the work.
const RUN: usize = 4096;

/// Is the sample inside closed geometry (does a probe's nearest hit show a back face)?
pub fn inside(
    s: &Sample,
    all: &Occluders,
    texel_size: f32,
    scene_scale: f32,
    cache: &mut Cache,
) -> bool {
    probe_hits(s, all, REACH_TEXELS * texel_size, scene_scale, cache)
        .iter()
        .any(|h| h.is_some_and(|(_, back)| back))
}

/// A texel's screening from its first sample: (does any probe meet a surface within
/// SCREEN_TEXELS, is the first sample inside). The nearest hit within SCREEN_TEXELS, when it is
/// closer than REACH_TEXELS, is the nearest within REACH_TEXELS too: one set of probes answers
/// both, so a texel with one sample costs PROBES rays, not twice that.
fn screen(
    s: &Sample,
    all: &Occluders,
    texel_size: f32,
    scene_scale: f32,
    cache: &mut Cache,
) -> (bool, bool) {
    let hits = probe_hits(s, all, SCREEN_TEXELS * texel_size, scene_scale, cache);
    let reach = REACH_TEXELS * texel_size;
    let near = hits.iter().any(Option::is_some);
    let inside = hits
        .iter()
        .any(|h| h.is_some_and(|(t, back)| back && t < reach));
    (near, inside)
}

/// Drop invalid samples and the texels left without one; `all` holds every triangle of the
/// scene (a CPU layout), `texel_size` is a texel's width in world units.
pub fn drop_invalid(
    samples: &mut Samples,
    all: &Occluders,
    texel_size: f32,
    scene_scale: f32,
) -> Dropped {
    if all.is_empty() || samples.samples.is_empty() {
        return Dropped::default();
    }
    // Screen each texel from its first sample: if no probe meets anything within
    // SCREEN_TEXELS, no sample of the texel (all within a texel of it) can be within reach of
    // a back face, and the texel's samples need no closer look. Most of a level's texels stop
    // here, at PROBES short rays each.
    let screened: Vec<(bool, bool)> = samples
        .texels
        .par_chunks(RUN)
        .flat_map_iter(|run| {
            let mut cache = EMPTY;
            run.iter()
                .map(|t| {
                    let s = &samples.samples[t.first as usize];
                    if t.count == 1 {
                        // Nothing to screen for: the one sample's own probes (shorter) decide.
                        (true, inside(s, all, texel_size, scene_scale, &mut cache))
                    } else {
                        screen(s, all, texel_size, scene_scale, &mut cache)
                    }
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let bad: Vec<bool> = samples
        .samples
        .par_chunks(RUN)
        .enumerate()
        .flat_map_iter(|(r, run)| {
            let mut cache = EMPTY;
            run.iter()
                .enumerate()
                .map(|(k, s)| {
                    let (near, first_inside) = screened[s.texel as usize];
                    if !near {
                        false
                    } else if (r * RUN + k) as u32 == samples.texels[s.texel as usize].first {
                        first_inside
                    } else {
                        inside(s, all, texel_size, scene_scale, &mut cache)
                    }
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let n_bad = bad.iter().filter(|b| **b).count();
    if n_bad == 0 {
        return Dropped::default();
    }
    let traced = !samples.origins.is_empty();
    let mut out_s: Vec<Sample> = Vec::with_capacity(samples.samples.len() - n_bad);
    let mut out_o: Vec<Origin> = Vec::new();
    let mut out_t: Vec<Texel> = Vec::with_capacity(samples.texels.len());
    let mut dropped_texels = 0;
    for t in &samples.texels {
        let first = out_s.len() as u32;
        for k in t.first..t.first + t.count {
            if !bad[k as usize] {
                let mut s = samples.samples[k as usize];
                s.texel = out_t.len() as u32;
                out_s.push(s);
                if traced {
                    out_o.push(samples.origins[k as usize]);
                }
            }
        }
        let count = out_s.len() as u32 - first;
        if count == 0 {
            dropped_texels += 1;
            continue;
        }
        out_t.push(Texel { first, count, ..*t });
    }
    samples.samples = out_s;
    samples.texels = out_t;
    samples.origins = out_o;
    Dropped {
        samples: n_bad as u64,
        texels: dropped_texels,
    }
}

#[cfg(test)]
mod validity_test {
    use super::*;

    #[test]
    fn probes_are_the_normal_and_three_at_70_degrees_120_apart() {
        for seed in [0u32, 1, 77, 123_456, u32::MAX] {
            let n = Vec3::new(0.3, -0.8, 0.52).normalize();
            let s = Sample {
                geo_normal: n.to_array(),
                normal: n.to_array(),
                seed,
                ..bytemuck::Zeroable::zeroed()
            };
            let d = probe_dirs(&s);
            assert_eq!(d[0], n);
            for k in 1..4 {
                assert!((d[k].length() - 1.0).abs() < 1e-6);
                assert!((d[k].dot(n) - 70f32.to_radians().cos()).abs() < 1e-5);
                let (a, b) = (
                    d[k] - n * d[k].dot(n),
                    d[k % 3 + 1] - n * d[k % 3 + 1].dot(n),
                );
                let cos = a.normalize().dot(b.normalize());
                assert!((cos - (-0.5)).abs() < 1e-5, "seed {seed}: {cos}");
            }
            // The first of the three starts at the sample's random turn.
            let (t, b) = orthonormal_basis(n);
            let (sp, cp) = sin_cos_turns(hash_to_unit(seed ^ 0x5EED_u32));
            let want = (t * cp + b * sp).normalize();
            let got = (d[1] - n * d[1].dot(n)).normalize();
            assert!(got.dot(want) > 1.0 - 1e-6, "seed {seed}");
        }
    }
}
