//! Bake settings: quality presets and the knobs they set (README, "Quality knobs").
//! Precedence, lowest first: preset < scene `extras.lumel` < command-line flags.

use crate::bvh::BuildQuality;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Quality {
    Draft,
    #[default]
    Normal,
    High,
    Reference,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    Auto,
    Cpu,
    Gpu,
}

/// The effective settings of one bake (recorded in the report).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Settings {
    pub quality: Quality,
    /// Texels per metre.
    pub texel_density: f32,
    /// Stratified sample points per texel.
    pub samples: u32,
    /// Shadow rays per sample point towards each sphere light.
    pub shadow_samples: u32,
    /// Adaptive shadow sampling: stop after this many rays if they agree (0 = off).
    pub adaptive_shadow_k: u32,
    pub page_size: u32,
    pub padding: u32,
    pub keep_uvs: bool,
    pub bvh_quality: BuildQuality,
    pub half_float: bool,
    /// Per-tile light culling (false: every light at every texel; for tests).
    pub cull_lights: bool,
}

/// Values given explicitly (command line, config file); `None` = take the preset's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    pub texel_density: Option<f32>,
    pub samples: Option<u32>,
    pub shadow_samples: Option<u32>,
    pub adaptive_shadow_k: Option<u32>,
    pub page_size: Option<u32>,
    pub keep_uvs: bool,
    pub bvh_quality: Option<BuildQuality>,
    pub half_float: bool,
    pub no_cull: bool,
}

impl Quality {
    /// (texel density, samples, shadow samples, adaptive k, BVH quality)
    pub fn preset(self) -> (f32, u32, u32, u32, BuildQuality) {
        match self {
            Quality::Draft => (8.0, 1, 4, 2, BuildQuality::Fast),
            Quality::Normal => (16.0, 4, 16, 4, BuildQuality::Medium),
            Quality::High => (32.0, 16, 32, 8, BuildQuality::Medium),
            Quality::Reference => (32.0, 64, 128, 0, BuildQuality::Slow),
        }
    }
}

impl Settings {
    pub fn resolve(quality: Quality, o: &Overrides, scene_density: Option<f32>) -> Settings {
        let (density, samples, shadow, k, bvh) = quality.preset();
        Settings {
            quality,
            texel_density: o.texel_density.or(scene_density).unwrap_or(density),
            samples: o.samples.unwrap_or(samples).max(1),
            shadow_samples: o.shadow_samples.unwrap_or(shadow).max(1),
            adaptive_shadow_k: o.adaptive_shadow_k.unwrap_or(k),
            page_size: o.page_size.unwrap_or(1024),
            padding: 2,
            keep_uvs: o.keep_uvs,
            bvh_quality: o.bvh_quality.unwrap_or(bvh),
            half_float: o.half_float,
            cull_lights: !o.no_cull,
        }
    }
}
