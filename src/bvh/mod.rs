//! Occlusion queries: an obvhs BVH over every triangle that casts shadows.
//!
//! The CPU backend traverses obvhs's CWBVH (compressed 8-wide, the faster of the two on the CPU:
//! STACK.md); the GPU backend uploads a BVH2 as-is (`Bvh2Node` is 48 bytes, `repr(C)`) and walks it
//! with a stack in WGSL. Either way the triangles are stored in the BVH's own primitive order, so
//! a leaf's primitive range indexes the triangle array directly, and every leaf test is the
//! watertight test of [`triangle`].

pub mod offset;
pub mod triangle;

use glam::{Vec3, Vec3A};
use obvhs::{BvhBuildParams, bvh2::Bvh2, cwbvh::CwBvh, ray::Ray, triangle::Triangle};
use std::time::Duration;

pub use offset::offset_ray_origin;
pub use triangle::WatertightRay;

/// Which node layout to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Compressed wide BVH8, for CPU traversal.
    CwBvh,
    /// Binary BVH, uploaded to the GPU.
    Bvh2,
}

/// obvhs build presets, from fastest to build to fastest to trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BuildQuality {
    Fastest,
    Fast,
    Medium,
    Slow,
}

impl BuildQuality {
    fn params(self) -> BvhBuildParams {
        match self {
            BuildQuality::Fastest => BvhBuildParams::very_fast_build(),
            BuildQuality::Fast => BvhBuildParams::fast_build(),
            BuildQuality::Medium => BvhBuildParams::medium_build(),
            BuildQuality::Slow => BvhBuildParams::slow_build(),
        }
    }
}

enum Tree {
    Empty,
    Cw(CwBvh),
    Binary(Bvh2),
}

/// The occluders of one bake.
pub struct Occluders {
    tree: Tree,
    /// Triangles in the BVH's primitive order.
    pub tris: Vec<[Vec3A; 3]>,
}

impl Occluders {
    pub fn build(tris: &[[Vec3; 3]], layout: Layout, quality: BuildQuality) -> Self {
        if tris.is_empty() {
            return Occluders {
                tree: Tree::Empty,
                tris: Vec::new(),
            };
        }
        let input: Vec<Triangle> = tris
            .iter()
            .map(|t| Triangle {
                v0: t[0].into(),
                v1: t[1].into(),
                v2: t[2].into(),
            })
            .collect();
        let mut params = quality.params();
        if layout == Layout::Bvh2 {
            // The WGSL traversal keeps a small fixed stack; tiny leaves keep it shallow and simple.
            params.max_prims_per_leaf = params.max_prims_per_leaf.min(4);
        }
        let mut t = Duration::ZERO;
        let (tree, order) = match layout {
            Layout::CwBvh => {
                let b = obvhs::cwbvh::builder::build_cwbvh_from_tris(&input, params, &mut t);
                let order = b.primitive_indices.clone();
                (Tree::Cw(b), order)
            }
            Layout::Bvh2 => {
                let b = obvhs::bvh2::builder::build_bvh2_from_tris(&input, params, &mut t);
                let order = b.primitive_indices.clone();
                (Tree::Binary(b), order)
            }
        };
        let tris = order
            .iter()
            .map(|&i| {
                let t = &input[i as usize];
                [t.v0, t.v1, t.v2]
            })
            .collect();
        Occluders { tree, tris }
    }

    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// The BVH2's nodes (GPU upload); `None` for another layout.
    pub fn bvh2(&self) -> Option<&Bvh2> {
        match &self.tree {
            Tree::Binary(b) => Some(b),
            _ => None,
        }
    }

    /// Is anything in the open segment (0, tmax) along `dir` from `origin`?
    #[inline]
    pub fn occluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        let wr = WatertightRay::new(origin.into(), dir.into(), tmax);
        let ray = Ray::new(origin.into(), dir.into(), 0.0, tmax);
        let tris = &self.tris;
        let test = |_: &Ray, i: usize| {
            let t = &tris[i];
            wr.intersect(t[0], t[1], t[2])
        };
        match &self.tree {
            Tree::Empty => false,
            Tree::Cw(b) => !b.ray_traverse_miss(ray, test),
            Tree::Binary(b) => !b.ray_traverse_miss(ray, test),
        }
    }
}

#[cfg(test)]
mod bvh_test {
    use super::*;

    fn quad(y: f32, half: f32) -> Vec<[Vec3; 3]> {
        let a = Vec3::new(-half, y, -half);
        let b = Vec3::new(half, y, -half);
        let c = Vec3::new(half, y, half);
        let d = Vec3::new(-half, y, half);
        vec![[a, b, c], [a, c, d]]
    }

    #[test]
    fn both_layouts_agree_with_brute_force() {
        let mut tris = quad(1.0, 0.5);
        tris.extend(quad(2.0, 0.25));
        for layout in [Layout::CwBvh, Layout::Bvh2] {
            let occ = Occluders::build(&tris, layout, BuildQuality::Medium);
            for i in 0..400 {
                // Off the quads' edges: a ray through an edge counts as a hit (conservative).
                let x = (i % 20) as f32 / 10.0 - 0.95;
                let z = (i / 20) as f32 / 10.0 - 0.95;
                let o = Vec3::new(x, 0.0, z);
                let expect = x.abs() < 0.5 && z.abs() < 0.5;
                assert_eq!(occ.occluded(o, Vec3::Y, 10.0), expect, "{layout:?} {x} {z}");
                // Segment ending before the first quad.
                assert!(!occ.occluded(o, Vec3::Y, 0.9));
            }
        }
    }

    #[test]
    fn empty_scene_never_occludes() {
        let occ = Occluders::build(&[], Layout::CwBvh, BuildQuality::Medium);
        assert!(!occ.occluded(Vec3::ZERO, Vec3::Y, 1.0));
    }
}
