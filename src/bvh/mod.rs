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
///
/// They live in *occlusion space*: world coordinates times a power of two, `space`, chosen so
/// the occluders' extent is near 2^16. Scaling by a power of two is exact in f32 (it commutes
/// with rounding), so every test gives the answer it would in world space — except that obvhs's
/// CWBVH node test clamps entry distances to a fixed 1e-4 (`cwbvh::node::EPSILON`), which in world
/// units would cull occluders within 0.1 mm of a ray origin (at millimetre scale: everything).
/// In occlusion space that clamp is ~1.5e-9 of the scene, far below the origin offset.
pub struct Occluders {
    tree: Tree,
    /// Triangles in the BVH's primitive order, in occlusion space.
    pub tris: Vec<[Vec3A; 3]>,
    /// World → occlusion space factor (a power of two).
    pub space: f32,
}

/// The power of two that brings `extent` near 2^16 while keeping `magnitude` (the largest
/// coordinate) far from f32 overflow.
pub fn occlusion_space(extent: f32, magnitude: f32) -> f32 {
    let e = if extent.is_finite() && extent > 0.0 {
        extent
    } else {
        1.0
    };
    let mut k = 16 - e.log2().ceil() as i32;
    if magnitude.is_finite() && magnitude > 0.0 {
        k = k.min((1e30f32 / magnitude).log2().floor() as i32);
    }
    let k = k.clamp(-126, 127);
    f32::from_bits(((k + 127) as u32) << 23)
}

impl Occluders {
    pub fn build(tris: &[[Vec3; 3]], layout: Layout, quality: BuildQuality) -> Self {
        if tris.is_empty() {
            return Occluders {
                tree: Tree::Empty,
                tris: Vec::new(),
                space: 1.0,
            };
        }
        let (lo, hi) = tris.iter().flatten().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        );
        let space = occlusion_space(
            (hi - lo).max_element(),
            lo.abs().max(hi.abs()).max_element(),
        );
        let input: Vec<Triangle> = tris
            .iter()
            .map(|t| Triangle {
                v0: (t[0] * space).into(),
                v1: (t[1] * space).into(),
                v2: (t[2] * space).into(),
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
        Occluders { tree, tris, space }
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

    /// Is anything in the open segment (0, tmax) along `dir` from `origin`? World units; the
    /// query runs in occlusion space (exact scaling).
    #[inline]
    pub fn occluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        let mut none = NO_OCCLUDER;
        self.occluded_cached(origin, dir, tmax, &mut none)
    }

    /// [`occluded`](Self::occluded) with a shadow cache (Haines & Greenberg, "The Light
    /// Buffer", IEEE CG&A 1986; Pharr et al., *Physically Based Rendering*, on shadow caching):
    /// `cache` holds the triangle that blocked the previous ray of the same light, which is tested
    /// before any traversal and updated on every hit. Neighbouring texels mostly share their
    /// occluder, so an occluded ray usually costs one triangle test instead of a descent.
    /// The answer is the same whatever the cache holds: the cached triangle is tested with the
    /// same watertight test the traversal would apply to it.
    #[inline]
    pub fn occluded_cached(&self, origin: Vec3, dir: Vec3, tmax: f32, cache: &mut u32) -> bool {
        let (origin, tmax) = (origin * self.space, tmax * self.space);
        let wr = WatertightRay::new(origin.into(), dir.into(), tmax);
        let tris = &self.tris;
        if let Some(t) = tris.get(*cache as usize)
            && wr.intersect(t[0], t[1], t[2]) < tmax
        {
            return true;
        }
        let ray = Ray::new(origin.into(), dir.into(), 0.0, tmax);
        let mut blocker = *cache;
        let test = |_: &Ray, i: usize| {
            let t = &tris[i];
            let d = wr.intersect(t[0], t[1], t[2]);
            if d < tmax {
                blocker = i as u32;
            }
            d
        };
        let hit = match &self.tree {
            Tree::Empty => false,
            Tree::Cw(b) => !b.ray_traverse_miss(ray, test),
            Tree::Binary(b) => !b.ray_traverse_miss(ray, test),
        };
        *cache = blocker;
        hit
    }
}

/// An empty shadow cache.
pub const NO_OCCLUDER: u32 = u32::MAX;

impl Occluders {
    /// The nearest triangle hit in (0, tmax) and its distance, world units (CPU layouts).
    pub fn closest(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<(f32, usize)> {
        let mut none = NO_OCCLUDER;
        self.closest_cached(origin, dir, tmax, &mut none)
    }

    /// [`closest`](Self::closest) with a hit cache: the triangle `cache` names (the previous
    /// neighbouring ray's nearest hit) is tested first, and when it is hit the traversal only
    /// looks for something nearer, a much shorter segment. The answer is the nearest hit either
    /// way; only between triangles at exactly the same distance may it name the cached one.
    /// `cache` is updated to the answer.
    pub fn closest_cached(
        &self,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
        cache: &mut u32,
    ) -> Option<(f32, usize)> {
        let (o, tm) = (origin * self.space, tmax * self.space);
        let wr = WatertightRay::new(o.into(), dir.into(), tm);
        let mut bound = tm;
        let mut cached = None;
        if let Some(t) = self.tris.get(*cache as usize) {
            let d = wr.intersect(t[0], t[1], t[2]);
            if d < tm {
                bound = d;
                cached = Some((d, *cache as usize));
            }
        }
        let nearer = self.nearest_within(&wr, o, dir, bound);
        let best = nearer.or(cached);
        if let Some((_, i)) = best {
            *cache = i as u32;
        }
        best.map(|(t, i)| (t / self.space, i))
    }

    /// The nearest hit in (0, bound), occlusion space.
    fn nearest_within(
        &self,
        wr: &WatertightRay,
        o: Vec3,
        dir: Vec3,
        bound: f32,
    ) -> Option<(f32, usize)> {
        let ray = Ray::new(o.into(), dir.into(), 0.0, bound);
        let tris = &self.tris;
        let test = |_: &Ray, i: usize| {
            let t = &tris[i];
            wr.intersect(t[0], t[1], t[2])
        };
        let mut hit = obvhs::ray::RayHit::none();
        let found = match &self.tree {
            Tree::Empty => false,
            Tree::Cw(b) => b.ray_traverse(ray, &mut hit, test),
            Tree::Binary(b) => b.ray_traverse(ray, &mut hit, test),
        };
        (found && hit.t < bound).then_some((hit.t, hit.primitive_id as usize))
    }
}

#[cfg(test)]
mod bvh_test {
    use super::*;

    fn quad(y: f32, half: f32) -> Vec<[Vec3; 3]> {
        quad_at(Vec3::new(0.0, y, 0.0), half, 0.0).to_vec()
    }

    /// A horizontal square around `c` (its +x−z corner raised by `lift`), as two triangles.
    fn quad_at(c: Vec3, half: f32, lift: f32) -> [[Vec3; 3]; 2] {
        let a = c + Vec3::new(-half, 0.0, -half);
        let b = c + Vec3::new(half, lift, -half);
        let cc = c + Vec3::new(half, 0.0, half);
        let d = c + Vec3::new(-half, 0.0, half);
        [[a, b, cc], [a, cc, d]]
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
    fn the_shadow_cache_never_changes_an_answer() {
        // A grid of small quads at random heights; rays from below towards random points above,
        // traced with a cache that carries over between rays (right, stale or wrong entries).
        let mut tris = Vec::new();
        let mut r = crate::lights::unit_stream(99);
        for i in 0..20 {
            for j in 0..20 {
                let (x, z, y) = (i as f32 * 0.1 - 1.0, j as f32 * 0.1 - 1.0, 0.5 + r());
                tris.extend(quad_at(Vec3::new(x, y, z), 0.04, 0.0));
            }
        }
        let occ = Occluders::build(&tris, Layout::CwBvh, BuildQuality::Medium);
        let mut cache = NO_OCCLUDER;
        let (mut hits, mut misses) = (0, 0);
        for k in 0..20_000 {
            let o = Vec3::new(r() * 2.0 - 1.0, 0.0, r() * 2.0 - 1.0);
            let target = Vec3::new(r() * 2.0 - 1.0, 2.0, r() * 2.0 - 1.0);
            let (dir, t) = ((target - o).normalize(), (target - o).length());
            if k % 97 == 0 {
                cache = (r() * tris.len() as f32) as u32; // an arbitrary entry
            }
            let plain = occ.occluded(o, dir, t);
            assert_eq!(occ.occluded_cached(o, dir, t, &mut cache), plain, "ray {k}");
            if plain {
                hits += 1;
            } else {
                misses += 1;
            }
        }
        assert!(hits > 1000 && misses > 1000, "{hits} hits, {misses} misses");
    }

    #[test]
    fn the_hit_cache_finds_the_nearest_hit() {
        // Stacked quads at random heights: rays upwards meet several; the cached search must
        // return the same nearest distance as the plain one, whatever the cache holds.
        let mut tris = Vec::new();
        let mut r = crate::lights::unit_stream(5);
        for k in 0..300 {
            let (x, z, y) = (r() * 2.0 - 1.0, r() * 2.0 - 1.0, 0.2 + 2.0 * r());
            tris.extend(quad_at(Vec3::new(x, y, z), 0.3, 0.1 * (k % 3) as f32));
        }
        let occ = Occluders::build(&tris, Layout::CwBvh, BuildQuality::Medium);
        let mut cache = NO_OCCLUDER;
        let mut hits = 0;
        for k in 0..20_000 {
            let o = Vec3::new(r() * 2.0 - 1.0, 0.0, r() * 2.0 - 1.0);
            let dir = Vec3::new(r() - 0.5, 2.0, r() - 0.5).normalize();
            if k % 89 == 0 {
                cache = (r() * occ.tris.len() as f32) as u32;
            }
            let plain = occ.closest(o, dir, 3.0);
            let cached = occ.closest_cached(o, dir, 3.0, &mut cache);
            assert_eq!(
                plain.map(|p| p.0.to_bits()),
                cached.map(|c| c.0.to_bits()),
                "ray {k}"
            );
            if let Some((_, i)) = cached {
                assert_eq!(cache, i as u32);
                hits += 1;
            }
        }
        assert!(hits > 5_000, "{hits} hits");
    }

    #[test]
    fn empty_scene_never_occludes() {
        let occ = Occluders::build(&[], Layout::CwBvh, BuildQuality::Medium);
        assert!(!occ.occluded(Vec3::ZERO, Vec3::Y, 1.0));
    }
}
