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

use crate::bvh::{Occluders, offset_ray_origin};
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

/// The probe directions from a sample: along the face normal, then three at 70° from it.
fn probe_dir(s: &Sample, k: u32) -> Vec3 {
    let ng = Vec3::from(s.geo_normal);
    if k == 0 {
        return ng;
    }
    let (t, b) = orthonormal_basis(ng);
    let (sin70, cos70) = (0.939_692_6f32, 0.342_020_1f32);
    let turn = hash_to_unit(s.seed ^ 0x5EED_u32);
    let (sp, cp) = sin_cos_turns((turn + (k - 1) as f32 / 3.0).fract());
    (t * (cp * sin70) + b * (sp * sin70) + ng * cos70).normalize()
}

/// Does any probe from the sample meet any surface within SCREEN_TEXELS?
fn near_geometry(s: &Sample, all: &Occluders, texel_size: f32, scene_scale: f32) -> bool {
    let ng = Vec3::from(s.geo_normal);
    let origin = offset_ray_origin(Vec3::from(s.position), ng, scene_scale);
    (0..PROBES).any(|k| all.occluded(origin, probe_dir(s, k), SCREEN_TEXELS * texel_size))
}

/// Is the sample inside closed geometry (does a probe's nearest hit show a back face)?
pub fn inside(s: &Sample, all: &Occluders, texel_size: f32, scene_scale: f32) -> bool {
    let ng = Vec3::from(s.geo_normal);
    let reach = REACH_TEXELS * texel_size;
    let origin = offset_ray_origin(Vec3::from(s.position), ng, scene_scale);
    (0..PROBES).any(|k| {
        let dir = probe_dir(s, k);
        match all.closest(origin, dir, reach) {
            Some((_, i)) => {
                let [a, b, c] = all.tris[i];
                Vec3::from((b - a).cross(c - a)).dot(dir) > 0.0
            }
            None => false,
        }
    })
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
    // here, at PROBES short any-hit rays each.
    let near: Vec<bool> = samples
        .texels
        .par_iter()
        .map(|t| {
            near_geometry(
                &samples.samples[t.first as usize],
                all,
                texel_size,
                scene_scale,
            )
        })
        .collect();
    let bad: Vec<bool> = samples
        .samples
        .par_iter()
        .map(|s| near[s.texel as usize] && inside(s, all, texel_size, scene_scale))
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
