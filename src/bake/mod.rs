//! The bake: per sample point, the Phong sum over the lights the plan kept. Two backends behind
//! one interface — [`cpu`] (the reference: rayon + an 8-wide BVH) and [`gpu`] (a wgpu compute
//! shader over an obvhs BVH2) — read the same [`BakeInput`] and return per-sample irradiance;
//! [`reduce_to_texels`] then averages samples into texels in a fixed order, so the texel values do
//! not depend on the backend's scheduling.

pub mod cpu;
pub mod gpu;

use crate::bvh::{Layout, Occluders};
use crate::lights::LightData;
use crate::plan::{LightTiles, Variant};
use crate::raster::{Sample, Texel};
use anyhow::Result;
use bytemuck::{Pod, Zeroable};

/// Material coefficients as the backends read them (`struct MaterialData` in the shader).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct MaterialData {
    pub ka: [f32; 3],
    pub _pad0: f32,
    pub kd: [f32; 3],
    pub _pad1: f32,
}

/// Everything a backend reads. Both backends get exactly this.
pub struct BakeInput<'a> {
    pub samples: &'a [Sample],
    pub tiles: &'a LightTiles,
    pub lights: &'a [LightData],
    pub materials: &'a [MaterialData],
    /// I_a (zero when the plan has no ambient pass).
    pub ambient: [f32; 3],
    pub variant: Variant,
    /// Shadow rays per sample for sphere lights.
    pub shadow_samples: u32,
    /// Adaptive shadow sampling: stop after this many rays if they all agree (0 = off).
    pub adaptive_k: u32,
    /// Scene extent (ray-origin offsets).
    pub scene_scale: f32,
    /// Length of rays towards directional lights (beyond the scene's bounds).
    pub far: f32,
    pub occluders: &'a Occluders,
}

/// What the backends count themselves (DESIGN.md: `stats`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    pub light_evaluations: u64,
    pub shadow_rays: u64,
}

pub struct BakeOutput {
    /// Irradiance per sample (RGB), in sample order.
    pub irradiance: Vec<[f32; 3]>,
    pub counters: Counters,
}

/// A bake backend.
pub trait Backend {
    fn name(&self) -> &'static str;
    /// Adapter, API and driver (GPU) or thread count (CPU), for the report.
    fn adapter(&self) -> String;
    /// The BVH node layout this backend traverses.
    fn layout(&self) -> Layout;
    /// Bake every sample; `progress(done, total)` is called as work completes.
    fn bake(
        &mut self,
        input: &BakeInput,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<BakeOutput>;
}

/// Average each texel's samples, in sample order.
pub fn reduce_to_texels(texels: &[Texel], irradiance: &[[f32; 3]]) -> Vec<[f32; 3]> {
    use rayon::prelude::*;
    texels
        .par_iter()
        .map(|t| {
            let s = &irradiance[t.first as usize..(t.first + t.count) as usize];
            let mut acc = [0.0f32; 3];
            for v in s {
                for c in 0..3 {
                    acc[c] += v[c];
                }
            }
            let n = t.count.max(1) as f32;
            acc.map(|a| a / n)
        })
        .collect()
}
