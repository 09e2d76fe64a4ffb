//! The reference backend: every sample on a rayon worker, occlusion through the 8-wide BVH
//! (`bvh::wide`; the binary tree for very fine meshes) with the watertight test.
//! `shaders/bake.wgsl` is this file's `shade_sample` in WGSL — except the shadow cache
//! (`Occluders::occluded_cached`, one slot per light per run of neighbouring samples), which
//! changes which triangle answers a query, never the answer, and so has no twin in the shader
//! (one GPU thread shades one sample).

use super::{Backend, BakeInput, BakeOutput, Counters};
use crate::bvh::{Layout, NO_OCCLUDER, offset_ray_origin};
use crate::lights::{self, LightData};
use crate::plan::TILE;
use crate::raster::Sample;
use anyhow::Result;
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        format!("rayon, {} threads", rayon::current_num_threads())
    }

    fn layout(&self) -> Layout {
        // A CPU layout; the bake uses the probe BVH's (`pipeline::cpu_layout`).
        Layout::Wide
    }

    fn bake(
        &mut self,
        input: &BakeInput,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<BakeOutput> {
        let n = input.samples.len();
        let done = AtomicU64::new(0);
        // Chunks of whole tiles, each written into its place: results land in sample order
        // whatever the scheduling.
        let chunk = TILE * 16;
        let mut irradiance = vec![[0.0f32; 3]; n];
        crate::memory::advise(&mut irradiance);
        let counters = (input.samples.par_chunks(chunk))
            .zip(irradiance.par_chunks_mut(chunk))
            .enumerate()
            .map(|(c, (samples, out))| {
                let mut counters = Counters::default();
                // One shadow cache slot per light, for this run of neighbouring samples.
                let mut cache = vec![NO_OCCLUDER; input.lights.len()];
                for (k, (s, e)) in samples.iter().zip(out).enumerate() {
                    *e = shade_sample(input, c * chunk + k, s, &mut cache, &mut counters);
                }
                let d =
                    done.fetch_add(samples.len() as u64, Ordering::Relaxed) + samples.len() as u64;
                progress(d, n as u64);
                counters
            })
            .reduce(Counters::default, |a, b| Counters {
                light_evaluations: a.light_evaluations + b.light_evaluations,
                shadow_rays: a.shadow_rays + b.shadow_rays,
            });
        Ok(BakeOutput {
            irradiance,
            counters,
        })
    }
}

/// Ray origin on the side of the surface the ray leaves towards.
#[inline]
fn origin_towards(p: Vec3, ng: Vec3, dir: Vec3, scale: f32) -> Vec3 {
    let side = if ng.dot(dir) >= 0.0 { ng } else { -ng };
    offset_ray_origin(p, side, scale)
}

/// Fraction of the light visible from the sample (1 = unshadowed).
#[inline]
fn visibility(
    input: &BakeInput,
    l: &LightData,
    li: u32,
    s: &Sample,
    (to_light, d): (Vec3, f32),
    cache: &mut u32,
    counters: &mut Counters,
) -> f32 {
    let p = Vec3::from(s.position);
    let ng = Vec3::from(s.geo_normal);
    let occ = input.occluders;
    if l.radius <= 0.0 {
        let tmax = if l.kind == lights::KIND_DIRECTIONAL {
            input.far
        } else {
            d * (1.0 - 1e-5)
        };
        counters.shadow_rays += 1;
        let o = origin_towards(p, ng, to_light, input.scene_scale);
        return if occ.occluded_cached(o, to_light, tmax, cache) {
            0.0
        } else {
            1.0
        };
    }
    // Sphere light: share of ∫max(N·ω,0)dω that is visible, estimated with stratified rays.
    let n = Vec3::from(s.normal);
    let count = input.shadow_samples.max(1);
    let seed = lights::pcg_hash(s.seed ^ lights::pcg_hash(li));
    let (mut seen, mut total) = (0.0f32, 0.0f32);
    let (mut hits, mut traced) = (0u32, 0u32);
    for j in 0..count {
        let (w, t) = lights::sphere_sample(to_light, d, l.radius, j, count, seed);
        let weight = n.dot(w).max(0.0);
        if weight <= 0.0 {
            continue;
        }
        counters.shadow_rays += 1;
        traced += 1;
        let o = origin_towards(p, ng, w, input.scene_scale);
        let blocked = occ.occluded_cached(o, w, t * (1.0 - 1e-5), cache);
        total += weight;
        if !blocked {
            seen += weight;
        } else {
            hits += 1;
        }
        if input.adaptive_k > 0 && traced == input.adaptive_k && j + 1 < count {
            if hits == 0 {
                return 1.0;
            }
            if hits == traced {
                return 0.0;
            }
        }
    }
    if total > 0.0 { seen / total } else { 0.0 }
}

/// E = I_a·K_a + Σ_i f_att·cone·V·I·colour·K_d·max(N·L, 0) at one sample.
#[inline]
pub fn shade_sample(
    input: &BakeInput,
    index: usize,
    s: &Sample,
    cache: &mut [u32],
    counters: &mut Counters,
) -> [f32; 3] {
    let m = &input.materials[s.material as usize];
    let mut e = Vec3::ZERO;
    if input.variant.ambient {
        e += Vec3::from(input.ambient) * Vec3::from(m.ka);
    }
    let p = Vec3::from(s.position);
    let n = Vec3::from(s.normal);
    let kd = Vec3::from(m.kd);
    let tile = index / TILE;
    let t = input.tiles;
    for &li in &t.lights[t.offsets[tile] as usize..t.offsets[tile + 1] as usize] {
        let l = &input.lights[li as usize];
        let (to_light, d) = lights::light_vector(l, p);
        if lights::out_of_range(l, d) {
            continue;
        }
        counters.light_evaluations += 1;
        let base = lights::unshadowed(l, n, to_light, d);
        if base.max_element() <= 0.0 {
            continue;
        }
        let v = if l.casts_shadows() {
            visibility(
                input,
                l,
                li,
                s,
                (to_light, d),
                &mut cache[li as usize],
                counters,
            )
        } else {
            1.0
        };
        e += base * kd * v;
    }
    // Nothing non-finite leaves the backend.
    let e = if e.is_finite() { e } else { Vec3::ZERO };
    e.to_array()
}
