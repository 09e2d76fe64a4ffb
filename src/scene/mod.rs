//! The scene as the baker sees it: world-space triangle meshes (one per mesh-primitive instance),
//! materials, lights and scene-wide settings. Built by [`load`] from glTF 2.0 and optionally
//! extended by a `--lights` [`sidecar`]; nothing after this stage reads glTF.

pub mod accessor;
pub mod extras;
pub mod load;
pub mod sidecar;

use crate::lights::Light;
use glam::{Vec2, Vec3};
use std::path::PathBuf;

pub use load::load;

/// Phong material coefficients (DESIGN.md: material `extras.lumel`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Material {
    pub ka: Vec3,
    pub kd: Vec3,
    /// Emissive factor × strength (reported, not simulated: no area lights yet).
    pub emissive: Vec3,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            ka: Vec3::ONE,
            kd: Vec3::ONE,
            emissive: Vec3::ZERO,
        }
    }
}

/// One glTF primitive placed by one node: its own lightmap charts, its own export copy.
#[derive(Clone, Debug)]
pub struct MeshInstance {
    /// glTF node, mesh and primitive indices, for export and for error messages.
    pub node: usize,
    pub mesh: usize,
    pub primitive: usize,
    pub name: String,
    /// World-space positions and unit normals, one per vertex of the source primitive
    /// (same order, so an index here is an index into the source accessors).
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    /// Triangles after strip/fan expansion, winding fix-up and degenerate removal.
    pub triangles: Vec<[u32; 3]>,
    /// The asset's own TEXCOORD_1 (for `--keep-uvs`).
    pub uv1: Option<Vec<Vec2>>,
    pub material: u32,
    /// Receives a lightmap.
    pub bake: bool,
    /// Occludes light.
    pub cast_shadows: bool,
    pub texel_density: Option<f32>,
}

impl MeshInstance {
    /// Its texel density: its own where it names one (`extras.lumel`), else the level's.
    pub fn density_or(&self, level: f32) -> f32 {
        self.texel_density.unwrap_or(level)
    }

    /// World-space area of its triangles.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|k| self.positions[k as usize]);
                0.5 * (b - a).cross(c - a).length() as f64
            })
            .sum()
    }
}

/// Everything one bake reads.
#[derive(Debug)]
pub struct Scene {
    pub path: PathBuf,
    pub instances: Vec<MeshInstance>,
    /// Materials; the last one is the default material for primitives without one.
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    /// I_a; `None` means no ambient pass.
    pub ambient: Option<Vec3>,
    pub texel_density: Option<f32>,
    /// Where the scene's coordinates are measured from, in the file's world space (the centre of
    /// its geometry, in f64): every position here is world − origin.
    pub origin: glam::DVec3,
    /// Bounding box (relative to `origin`).
    pub bounds_min: Vec3,
    pub bounds_max: Vec3,
    pub degenerate_dropped: usize,
    pub warnings: Vec<String>,
    /// The parsed source document, kept for the re-export.
    pub source: load::Source,
}

impl Scene {
    /// Bounding-box diagonal: the scene's length scale for every relative tolerance.
    pub fn diagonal(&self) -> f32 {
        let d = (self.bounds_max - self.bounds_min).length();
        if d.is_finite() && d > 0.0 { d } else { 1.0 }
    }

    /// Largest coordinate magnitude (offsets and far-ray lengths scale with it).
    pub fn extent(&self) -> f32 {
        self.diagonal()
            .max(self.bounds_min.abs().max_element())
            .max(self.bounds_max.abs().max_element())
    }

    /// World-space area of the surfaces that get lightmap texels, each weighted by its node's
    /// texel-density factor squared (relative to `density`): area × density² is the texel count.
    pub fn baked_area(&self, density: f32) -> f64 {
        self.instances
            .iter()
            .filter(|i| i.bake)
            .map(|i| {
                let f = i.texel_density.map_or(1.0, |d| d / density) as f64;
                i.area() * f * f
            })
            .sum()
    }

    pub fn triangle_count(&self) -> usize {
        self.instances.iter().map(|i| i.triangles.len()).sum()
    }
}
