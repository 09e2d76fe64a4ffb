//! Occlusion queries: an obvhs BVH over every triangle that casts shadows.
//!
//! obvhs builds every tree (PLOC, reinsertion). The CPU backend and the validity probes traverse
//! it collapsed into an 8-wide tree of plain f32 boxes ([`wide`]: measured faster than obvhs's
//! CWBVH, which STACK.md found the faster of obvhs's two CPU layouts) — or, where a bake traces
//! too few rays per triangle to repay the collapse, the binary tree as built ([`cpu_layout`]);
//! the GPU backend uploads a BVH2 as-is (`Bvh2Node` is 48 bytes, `repr(C)`) and walks it
//! with a stack in WGSL. Either way the triangles are stored in the BVH's own primitive order, so
//! a leaf's primitive range indexes the triangle array directly, and every leaf test is the
//! watertight test of [`triangle`].

pub mod offset;
pub mod triangle;
pub mod wide;

use glam::{Vec3, Vec3A, Vec4};
use obvhs::{
    BvhBuildParams, aabb::Aabb, bvh2::Bvh2, bvh2::reinsertion::ReinsertionOptimizer, cwbvh::CwBvh,
    ploc::PlocBuilder, ray::Ray, triangle::Triangle,
};
use rayon::prelude::*;
use std::time::Duration;

pub use offset::offset_ray_origin;
pub use triangle::{WatertightRay, WatertightRays4};

/// Which node layout to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// 8-wide BVH collapsed from PLOC's binary tree ([`wide`]): the CPU backend's and the
    /// validity probes' layout where a bake traces enough rays per triangle ([`cpu_layout`]).
    Wide,
    /// obvhs's compressed wide BVH8. Not used by bakes since lumel's own wide tree: kept as the
    /// reference the benchmarks and tests compare with.
    CwBvh,
    /// Binary BVH straight from PLOC and reinsertion (one triangle per leaf), traversed by
    /// obvhs: for bakes that trace too few rays per triangle to repay the collapse.
    Binary,
    /// Binary BVH with small leaves, uploaded to the GPU.
    Bvh2,
}

/// Rays per triangle from which the wide tree pays for its collapse on the CPU. Measured (at four
/// lanes; eight collapse as fast: zdm2's BVH stage 0.035–0.036 s either way) on
/// this project's 2-core machine: collapsing PLOC's binary tree takes ≈ 0.1 µs of wall time per
/// triangle (60 ms at 622k; single-threaded) and saves ≈ 22 ns of wall time per ray on two
/// threads against obvhs's traversal of the binary tree (the room subdivided to 622k
/// triangles: validity and shading 0.02 s faster for ≈ 0.9 M rays). Fixed, not scaled by the
/// thread count: the layout decides ties between triangles at one distance, and output must not
/// depend on the machine.
pub const WIDE_RAYS_PER_TRIANGLE: f64 = 4.0;

/// The CPU layout for a bake that traces about `rays` rays through `triangles` triangles.
pub fn cpu_layout(rays: f64, triangles: usize) -> Layout {
    if rays >= WIDE_RAYS_PER_TRIANGLE * triangles as f64 {
        Layout::Wide
    } else {
        Layout::Binary
    }
}

/// Rays per triangle below which a bake builds its BVH with the fastest preset, whatever its
/// quality preset says (a BVH quality named with `--bvh` or in `lumel.toml` is kept): the tree's
/// quality changes how fast rays find their answer and, like the layout, which of two triangles
/// at exactly one distance a probe meets first (a few samples on the room's wall joins: 5 of
/// 678k at 155k triangles and 4 spp), and with few rays per triangle the build is most of the
/// BVH's cost. `rays` is [`crate::pipeline`]'s estimate
/// (every sample's validity probes and a ray per light: about four times what the room below
/// traces). Measured (`bench_scaling --only triangles --bvh fastest|medium`, the layout held
/// fixed, three interleaved runs, medians; mimalloc): on the 8-wide layout the medium build
/// costs ≈ 0.1–0.2 µs more per triangle (155k triangles: 0.061 against 0.029 s) and saves
/// ≈ 1.4 ns per estimated ray (9.7k triangles, 140 rays per triangle: shading 0.016 against
/// 0.018 s), so it pays from ≈ 70–140 rays per triangle. Whole bakes: 39k triangles (36 rays
/// per triangle) 0.062 s fastest against 0.073 s medium, 155k (9) 0.105 against 0.141 s.
pub const QUICK_BUILD_RAYS_PER_TRIANGLE: f64 = 64.0;

/// The build preset for a bake that traces about `rays` rays through `triangles` triangles
/// and asks for `preset` without naming it.
pub fn build_quality(rays: f64, triangles: usize, preset: BuildQuality) -> BuildQuality {
    if rays < QUICK_BUILD_RAYS_PER_TRIANGLE * triangles as f64 {
        BuildQuality::Fastest
    } else {
        preset
    }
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
    Wide(wide::Wide),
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
    layout: Layout,
    /// Box queries ([`Occluders::triangles_in_box`]), where built.
    boxes: Option<BoxIndex>,
    /// Triangles in the BVH's primitive order, in occlusion space.
    pub tris: Vec<[Vec3A; 3]>,
    /// World → occlusion space factor (a power of two).
    pub space: f32,
}

/// A triangle's box and (for one face normal `up`) its highest vertex along it, occlusion
/// space, with the magnitude of its coordinates: [`Occluders::reachable_in`]'s input.
#[derive(Clone, Copy, Debug)]
pub struct Reach {
    lo: Vec3A,
    hi: Vec3A,
    /// max over the vertices of v · up; NaN where there is no one normal.
    top: f32,
    scale: f32,
    /// May it show one of the neighbourhood's samples a back face (the caller's judgement)?
    back: bool,
}

/// How far in front of its plane a point must lie, as a fraction of the coordinates'
/// magnitude, for [`Occluders::faces_all_of`] to be certain a ray from it cannot meet the
/// triangle from behind: 2^-14, 2^10 times f32's ε (the rounding it must outweigh is a few ε).
pub const FACING_MARGIN: f32 = 1.0 / 16384.0;

/// What answers box queries (validity's neighbourhoods): the 8-wide or binary tree itself, or
/// for a CWBVH the binary BVH it was collapsed from (kept).
enum BoxIndex {
    /// The tree's own walk: the 8-wide tree's SIMD box tests, or a binary tree's, whose
    /// primitive slots are the triangles' order.
    Tree,
    /// A CWBVH's binary BVH, and for each of its primitive slots the triangle's index in
    /// [`Occluders::tris`].
    Kept { bvh: Bvh2, slot_to_tri: Vec<u32> },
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
        Self::build_with(tris, layout, quality, false)
    }

    /// A CPU layout that also answers box queries
    /// ([`triangles_in_box`](Self::triangles_in_box)): the 8-wide and binary trees walk
    /// themselves; a CWBVH keeps the binary BVH it is collapsed from (about 64 bytes per
    /// triangle more) until [`drop_box_queries`](Self::drop_box_queries).
    pub fn build_with_box_queries(
        tris: &[[Vec3; 3]],
        layout: Layout,
        quality: BuildQuality,
    ) -> Self {
        Self::build_with(tris, layout, quality, layout != Layout::Bvh2)
    }

    /// Was it built with box queries (and are they still there)?
    pub fn has_box_queries(&self) -> bool {
        self.boxes.is_some()
    }

    /// Free what box queries need (the queries then report "too many" and callers fall back
    /// to ray traversal).
    pub fn drop_box_queries(&mut self) {
        self.boxes = None;
    }

    fn build_with(
        tris: &[[Vec3; 3]],
        layout: Layout,
        quality: BuildQuality,
        box_queries: bool,
    ) -> Self {
        if tris.is_empty() {
            return Occluders {
                tree: Tree::Empty,
                layout,
                boxes: None,
                tris: Vec::new(),
                space: 1.0,
            };
        }
        let empty = || (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        // Minima and maxima are exact, so the parallel split does not change them.
        let (lo, hi) = tris
            .par_iter()
            .fold(empty, |(lo, hi), t| {
                let (a, b) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                (lo.min(a), hi.max(b))
            })
            .reduce(empty, |(l0, h0), (l1, h1)| (l0.min(l1), h0.max(h1)));
        let space = occlusion_space(
            (hi - lo).max_element(),
            lo.abs().max(hi.abs()).max_element(),
        );
        let input: Vec<Triangle> = tris
            .par_iter()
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
        let mut kept = None;
        let (tree, order) = match layout {
            Layout::Wide => {
                let b = ploc_bvh2(&input, params);
                let (w, slots) = wide::Wide::collapse(&b, &input);
                let order = slots
                    .iter()
                    .map(|&s| b.primitive_indices[s as usize])
                    .collect();
                (Tree::Wide(w), order)
            }
            Layout::CwBvh => {
                let bvh2 = ploc_bvh2(&input, params);
                let b = obvhs::cwbvh::bvh2_to_cwbvh::bvh2_to_cwbvh(
                    &bvh2,
                    params.max_prims_per_leaf.clamp(1, 3),
                    true,
                    false,
                );
                if box_queries {
                    kept = Some(bvh2);
                }
                let order = b.primitive_indices.clone();
                (Tree::Cw(b), order)
            }
            Layout::Binary => {
                let b = ploc_bvh2(&input, params);
                let order = b.primitive_indices.clone();
                (Tree::Binary(b), order)
            }
            Layout::Bvh2 => {
                let mut t = Duration::ZERO;
                let b = obvhs::bvh2::builder::build_bvh2_from_tris(&input, params, &mut t);
                let order = b.primitive_indices.clone();
                (Tree::Binary(b), order)
            }
        };
        let tris = order
            .par_iter()
            .map(|&i| {
                let t = &input[i as usize];
                [t.v0, t.v1, t.v2]
            })
            .collect();
        let boxes = match (&tree, kept) {
            _ if !box_queries => None,
            (Tree::Cw(_), Some(bvh)) => {
                // Spatial splits may list a triangle more than once; any of its copies will do.
                let mut tri_of = vec![u32::MAX; input.len()];
                for (k, &i) in order.iter().enumerate().rev() {
                    tri_of[i as usize] = k as u32;
                }
                let slot_to_tri = bvh
                    .primitive_indices
                    .iter()
                    .map(|&i| tri_of[i as usize])
                    .collect();
                Some(BoxIndex::Kept { bvh, slot_to_tri })
            }
            (Tree::Wide(_) | Tree::Binary(_), _) => Some(BoxIndex::Tree),
            _ => None,
        };
        Occluders {
            tree,
            layout,
            boxes,
            tris,
            space,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// The BVH2's nodes (GPU upload); `None` for another layout.
    pub fn bvh2(&self) -> Option<&Bvh2> {
        match &self.tree {
            Tree::Binary(b) if self.layout == Layout::Bvh2 => Some(b),
            _ => None,
        }
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Nodes in the tree as built (leaves included where the layout stores them apart): a
    /// summary of its shape for cache keys.
    pub fn node_count(&self) -> usize {
        match &self.tree {
            Tree::Empty => 0,
            Tree::Cw(b) => b.nodes.len(),
            Tree::Binary(b) => b.nodes.len(),
            Tree::Wide(w) => w.node_count(),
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
        let mut blocker = *cache;
        let test = |_: &Ray, i: usize| {
            let t = &tris[i];
            let d = wr.intersect(t[0], t[1], t[2]);
            if d < tmax {
                blocker = i as u32;
            }
            d
        };
        // obvhs's ray (with its inverse direction) only for obvhs's trees.
        let ray = || Ray::new(origin.into(), traversal_dir(dir), 0.0, tmax);
        let hit = match &self.tree {
            Tree::Empty => false,
            Tree::Cw(b) => !b.ray_traverse_miss(ray(), test),
            Tree::Binary(b) => !b.ray_traverse_miss(ray(), test),
            Tree::Wide(w) => match w.occluded(&wr, traversal_dir(dir)) {
                Some(i) => {
                    blocker = i;
                    true
                }
                None => false,
            },
        };
        *cache = blocker;
        hit
    }
}

/// An empty shadow cache.
pub const NO_OCCLUDER: u32 = u32::MAX;

/// The direction obvhs traverses with: negative zeros made positive. obvhs's CWBVH node test
/// picks each axis's near and far planes from `direction < 0` but inverts -0.0 to a negative
/// number (`safe_inverse`), so a ray with a -0.0 component (a probe along an axis-aligned
/// wall's normal, a sun straight down) swaps that axis's planes and misses every node. The
/// triangle test keeps the direction as given (bit-identical to the WGSL).
#[inline]
fn traversal_dir(dir: Vec3) -> Vec3A {
    Vec3A::from(dir) + Vec3A::ZERO
}

/// The binary BVH obvhs's `build_cwbvh_from_tris` collapses into a CWBVH, built step for step
/// as it builds it (PLOC over the triangles, or over their pre-split boxes; then reinsertion):
/// the helper drops it, and the box queries and [`Layout::Binary`] want it, so every CPU layout
/// is built from this.
fn ploc_bvh2(input: &[Triangle], config: BvhBuildParams) -> Bvh2 {
    let mut bvh2 = if config.pre_split {
        let mut largest_half_area = 0.0f32;
        let mut avg_area = 0.0;
        let mut aabbs: Vec<Aabb> = input
            .iter()
            .map(|tri| {
                let aabb = obvhs::Boundable::aabb(tri);
                let half_area = aabb.half_area();
                largest_half_area = half_area.max(largest_half_area);
                avg_area += half_area;
                aabb
            })
            .collect();
        let mut indices: Vec<u32> = (0..input.len() as u32).collect();
        avg_area /= input.len() as f32;
        obvhs::splits::split_aabbs_preset(
            &mut aabbs,
            &mut indices,
            input,
            avg_area,
            largest_half_area,
        );
        PlocBuilder::with_capacity(aabbs.len()).build(
            config.ploc_search_distance,
            &aabbs,
            indices,
            config.sort_precision,
            config.search_depth_threshold,
        )
    } else {
        PlocBuilder::with_capacity(input.len()).build(
            config.ploc_search_distance,
            input,
            (0..input.len() as u32).collect(),
            config.sort_precision,
            config.search_depth_threshold,
        )
    };
    bvh2.uses_spatial_splits = config.pre_split;
    ReinsertionOptimizer::default().run(&mut bvh2, config.reinsertion_batch_ratio, None);
    bvh2
}

impl Occluders {
    /// Every triangle whose bounding box meets the box [lo, hi] (world units), as indices into
    /// [`tris`](Self::tris), into `out` (cleared first, sorted, no repeats). `false` — with `out`
    /// unspecified — when more than `limit` qualify or the BVH was built without box queries
    /// ([`build_with_box_queries`](Self::build_with_box_queries)).
    pub fn triangles_in_box(&self, lo: Vec3, hi: Vec3, limit: usize, out: &mut Vec<u32>) -> bool {
        out.clear();
        let Some(index) = &self.boxes else {
            return false;
        };
        let (lo, hi) = (lo * self.space, hi * self.space);
        let (bvh, slot_to_tri) = match (index, &self.tree) {
            (BoxIndex::Kept { bvh, slot_to_tri }, _) => (bvh, Some(slot_to_tri)),
            (BoxIndex::Tree, Tree::Binary(b)) => (b, None),
            (BoxIndex::Tree, Tree::Wide(w)) => {
                let fits = w.triangles_in_box(lo.into(), hi.into(), limit, out);
                if fits {
                    out.sort_unstable();
                }
                return fits;
            }
            _ => return false,
        };
        let query = Aabb::new(lo.into(), hi.into());
        let mut fits = true;
        bvh.aabb_traverse(query, |bvh, node| {
            let node = &bvh.nodes[node as usize];
            let slots = node.first_index..node.first_index + node.prim_count;
            for slot in slots {
                let tri = slot_to_tri.map_or(slot, |s| s[slot as usize]);
                let t = &self.tris[tri as usize];
                let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                if tlo.cmple(query.max).all() && thi.cmpge(query.min).all() {
                    out.push(tri);
                }
            }
            fits = out.len() <= limit;
            fits
        });
        if fits {
            out.sort_unstable();
            out.dedup();
        }
        fits && out.len() <= limit
    }

    /// The triangles of `among` that a ray from `origin` into the open half-space above the
    /// plane with normal `up` can meet within `reach` (world units), into `out` (cleared
    /// first): those with a vertex above the plane and a bounding box within `reach`. The
    /// definition; validity runs [`reachable_in`](Self::reachable_in), which keeps the same
    /// triangles from data computed once per neighbourhood.
    pub fn reachable(&self, origin: Vec3, up: Vec3, reach: f32, among: &[u32], out: &mut Vec<u32>) {
        out.clear();
        let o = Vec3A::from(origin * self.space);
        let up = Vec3A::from(up);
        let r = reach * self.space;
        for &i in among {
            let [a, b, c] = self.tris[i as usize];
            let (a, b, c) = (a - o, b - o, c - o);
            if a.dot(up).max(b.dot(up)).max(c.dot(up)) <= 0.0 {
                continue;
            }
            // Distance from the origin (now 0) to the box [lo, hi].
            let (lo, hi) = (a.min(b).min(c), a.max(b).max(c));
            let gap = lo.max(-hi).max(Vec3A::ZERO);
            if gap.length_squared() <= r * r {
                out.push(i);
            }
        }
    }

    /// What [`reachable_in`](Self::reachable_in) needs of triangle `i`, computed once for a
    /// neighbourhood whose probes all leave faces with normal `up` (or any normal, `None`);
    /// `back`: may it show one of the neighbourhood's samples a back face?
    pub fn reach_of(&self, i: u32, up: Option<Vec3>, back: bool) -> Reach {
        let [a, b, c] = self.tris[i as usize];
        let top = up.map_or(f32::NAN, |u| {
            let u = Vec3A::from(u);
            a.dot(u).max(b.dot(u)).max(c.dot(u))
        });
        Reach {
            lo: a.min(b).min(c),
            hi: a.max(b).max(c),
            top,
            scale: a.abs().max(b.abs()).max(c.abs()).max_element(),
            back,
        }
    }

    /// Certain that no ray from a point of the box `[lo, hi]` (world units) meets triangle `i`
    /// from behind within `reach` — from behind as validity's back test computes it: the
    /// rounded normal `(b − a) × (c − a)` has a positive dot product with the ray. A ray can
    /// only meet a plane it starts in front of heading against the normal; this holds where
    /// every point of the box lies in front of the triangle's plane by more than
    /// [`FACING_MARGIN`] of the coordinates' magnitude (times the edges' lengths, so slivers,
    /// whose rounded normal may point anywhere, need more), far beyond the rounding of the
    /// normal, of the hit and of this test. False (not certain) near the plane and for NaN.
    pub fn faces_all_of(&self, i: u32, lo: Vec3, hi: Vec3, reach: f32) -> bool {
        let (lo, hi) = (Vec3A::from(lo * self.space), Vec3A::from(hi * self.space));
        let [a, b, c] = self.tris[i as usize];
        let (e1, e2) = (b - a, c - a);
        let n = e1.cross(e2);
        let (mid, half) = ((lo + hi) * 0.5, (hi - lo) * 0.5);
        // The least of n · (p − a) over the box's points p.
        let nearest = n.dot(mid - a) - n.abs().dot(half);
        let magnitude = a
            .abs()
            .max(b.abs())
            .max(c.abs())
            .max(lo.abs())
            .max(hi.abs());
        let magnitude = magnitude.max_element() + reach * self.space;
        nearest > FACING_MARGIN * magnitude * (e1.length() * e2.length())
    }

    /// Certain that [`reachable`](Self::reachable)'s vertex test (and so
    /// [`reachable_in`](Self::reachable_in)) rejects triangle `i` for every origin `o` in the
    /// box `[lo, hi]` (world units) whose level `o · up`, rounded as validity computes it
    /// (`Vec3::dot`, world units), is at least `level`: every vertex lies below each such
    /// origin's plane by more than the rounding of the test's `(v − o) · up` and of the level.
    /// Worked in f64 against those f32 error bounds (2ε and 3ε per term: γ₃ and the
    /// subtraction's rounding), so it holds whatever the rounding. Where `up` is an axis,
    /// nothing rounds but the level, and a triangle in the plane the origins were offset off
    /// ([`offset_ray_origin`]: a floor's neighbouring triangles) is rejected.
    pub fn below_all_of(&self, i: u32, up: Vec3, lo: Vec3, hi: Vec3, level: f32) -> bool {
        let eps = f32::EPSILON as f64;
        let s = self.space as f64;
        let u = up.as_dvec3();
        let (lo, hi) = (lo.as_dvec3() * s, hi.as_dvec3() * s);
        let far = lo.abs().max(hi.abs());
        let least = level as f64 * s - 2.0 * eps * u.abs().dot(far);
        let highest = self.tris[i as usize]
            .iter()
            .map(|v| {
                let v = Vec3::from(*v).as_dvec3();
                let spread = (v - lo).abs().max((v - hi).abs());
                v.dot(u) + 3.0 * eps * u.abs().dot(spread)
            })
            .fold(f64::NEG_INFINITY, f64::max);
        // f64's own rounding, far below f32's.
        let slack = 1e-12 * (far.max_element() + highest.abs());
        highest + slack < least
    }

    /// [`reachable`](Self::reachable) with each triangle's box and highest vertex along `up`
    /// computed beforehand (`data[k]` is [`reach_of`](Self::reach_of)`(among[k], …)`): the same
    /// triangles, bit for bit. The box gap is the same arithmetic (subtracting the origin is
    /// monotonic, so the box of the shifted vertices is the shifted box, exactly); the plane test
    /// compares the precomputed top with the origin's level and, only where the two are within
    /// rounding of each other, redoes the per-vertex test. Those of them whose data says they
    /// may show a back face also go to `suspects` (cleared first).
    #[allow(clippy::too_many_arguments)]
    pub fn reachable_in(
        &self,
        origin: Vec3,
        up: Vec3,
        reach: f32,
        among: &[u32],
        data: &[Reach],
        out: &mut Vec<u32>,
        suspects: &mut Vec<u32>,
    ) {
        out.clear();
        suspects.clear();
        let o = Vec3A::from(origin * self.space);
        let up = Vec3A::from(up);
        let r = reach * self.space;
        let level = o.dot(up);
        let slack = 64.0 * f32::EPSILON * o.abs().max_element();
        for (&i, d) in among.iter().zip(data) {
            let gap = (d.lo - o).max(o - d.hi).max(Vec3A::ZERO);
            if gap.length_squared() > r * r {
                continue;
            }
            let margin = d.top - level;
            let tol = slack + 64.0 * f32::EPSILON * d.scale;
            let above = if margin > tol {
                true
            } else if margin < -tol {
                false
            } else {
                // Within rounding of the plane, or no shared normal (NaN): the exact test.
                let [a, b, c] = self.tris[i as usize];
                let (a, b, c) = (a - o, b - o, c - o);
                a.dot(up).max(b.dot(up)).max(c.dot(up)) > 0.0
            };
            if above {
                out.push(i);
                if d.back {
                    suspects.push(i);
                }
            }
        }
    }

    /// Keep in `among` the triangles with a vertex above the plane of points p with
    /// p · `up` = `level` (world units; a few ULPs of the coordinates below counts as above, so
    /// rounding never drops one that [`reachable`](Self::reachable) would keep for an origin
    /// at or above that plane).
    pub fn retain_above(&self, up: Vec3, level: f32, among: &mut Vec<u32>) {
        let up = Vec3A::from(up);
        let level = level * self.space;
        among.retain(|&i| {
            let [a, b, c] = self.tris[i as usize];
            let top = a.dot(up).max(b.dot(up)).max(c.dot(up));
            let scale = a.abs().max(b.abs()).max(c.abs()).max_element() + level.abs();
            top > level - scale * (16.0 * f32::EPSILON)
        });
    }

    /// The nearest of the triangles `among` hit in (0, tmax), and its distance (world units):
    /// [`closest`](Self::closest) where the caller knows which triangles can be within reach
    /// ([`triangles_in_box`](Self::triangles_in_box)). Between triangles at exactly one
    /// distance it names the first in `among`. The one-ray definition the tests hold
    /// [`closest_among4`](Self::closest_among4), validity's search, to.
    #[cfg(test)]
    pub fn closest_among(
        &self,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
        among: &[u32],
    ) -> Option<(f32, usize)> {
        let (o, tm) = (origin * self.space, tmax * self.space);
        let wr = WatertightRay::new(o.into(), dir.into(), tm);
        let mut best: Option<(f32, usize)> = None;
        for &i in among {
            let t = &self.tris[i as usize];
            let d = wr.intersect(t[0], t[1], t[2]);
            if d < best.map_or(tm, |b| b.0) {
                best = Some((d, i as usize));
            }
        }
        best.map(|(t, i)| (t / self.space, i))
    }

    /// The nearest of the triangles `among` hit in (0, tmax) along each of four rays from one
    /// origin (validity's probes), and its distance (world units), each triangle tested against
    /// all four at once; between triangles at exactly one distance it names the first in
    /// `among` (as the one-ray `closest_among` the tests compare it with).
    pub fn closest_among4(
        &self,
        origin: Vec3,
        dirs: &[Vec3; 4],
        tmax: f32,
        among: &[u32],
    ) -> [Option<(f32, usize)>; 4] {
        let (o, tm) = (origin * self.space, tmax * self.space);
        let rays = dirs.map(|d| WatertightRay::new(o.into(), d.into(), tm));
        let four = WatertightRays4::new(&rays);
        let mut bound = Vec4::splat(tm);
        let mut best = [u32::MAX; 4];
        for &i in among {
            let t = &self.tris[i as usize];
            let d = four.intersect(t[0], t[1], t[2]);
            let nearer = d.cmplt(bound);
            if nearer.any() {
                bound = Vec4::select(nearer, d, bound);
                let m = nearer.bitmask();
                for (k, b) in best.iter_mut().enumerate() {
                    if m & (1 << k) != 0 {
                        *b = i;
                    }
                }
            }
        }
        std::array::from_fn(|k| {
            (best[k] != u32::MAX).then(|| (bound[k] / self.space, best[k] as usize))
        })
    }
}

impl Occluders {
    /// The nearest triangle hit in (0, tmax) and its distance, world units (CPU layouts).
    pub fn closest(&self, origin: Vec3, dir: Vec3, tmax: f32) -> Option<(f32, usize)> {
        let mut none = NO_OCCLUDER;
        self.closest_cached(origin, dir, tmax, &mut none, None)
    }

    /// Can [`entry`](Self::entry) make entries (the 8-wide layout)?
    pub fn has_entries(&self) -> bool {
        matches!(self.tree, Tree::Wide(_))
    }

    /// Where the closest-hit walks of rays whose segments stay inside the box `[lo, hi]`
    /// (world units) may start instead of the root ([`wide::Wide::entry`]): the 8-wide layout
    /// only (`None` for the others, and for a box that is not finite).
    pub fn entry(&self, lo: Vec3, hi: Vec3) -> Option<wide::Entry> {
        let Tree::Wide(w) = &self.tree else {
            return None;
        };
        let (lo, hi) = (lo * self.space, hi * self.space);
        (lo.is_finite() && hi.is_finite()).then(|| w.entry(lo.into(), hi.into()))
    }

    /// [`closest`](Self::closest) with a hit cache: the triangle `cache` names (the previous
    /// neighbouring ray's nearest hit) is tested first, and when it is hit the traversal only
    /// looks for something nearer, a much shorter segment. The answer is the nearest hit either
    /// way; only between triangles at exactly the same distance may it name the cached one.
    /// `cache` is updated to the answer. With an `entry` made ([`entry`](Self::entry)) for a box
    /// that holds the segment, the walk starts there: the same nearest hit.
    pub fn closest_cached(
        &self,
        origin: Vec3,
        dir: Vec3,
        tmax: f32,
        cache: &mut u32,
        entry: Option<&wide::Entry>,
    ) -> Option<(f32, usize)> {
        let (o, tm) = (origin * self.space, tmax * self.space);
        let wr = WatertightRay::new(o.into(), dir.into(), tm);
        let cached = self.cached_hit(&wr, *cache);
        let bound = cached.map_or(tm, |c| c.0);
        let nearer = self.nearest_within(&wr, o, dir, bound, entry);
        self.settle(nearer, cached, cache)
    }

    /// The hit cache's triangle, where `wr` meets it within its tmax: distance (occlusion
    /// space) and index.
    #[inline]
    fn cached_hit(&self, wr: &WatertightRay, slot: u32) -> Option<(f32, usize)> {
        let t = self.tris.get(slot as usize)?;
        let d = wr.intersect(t[0], t[1], t[2]);
        (d < wr.tmax).then_some((d, slot as usize))
    }

    /// A cached search's answer: anything nearer than the cached hit, else the cached hit; the
    /// slot set to it, the distance in world units.
    #[inline]
    fn settle(
        &self,
        nearer: Option<(f32, usize)>,
        cached: Option<(f32, usize)>,
        slot: &mut u32,
    ) -> Option<(f32, usize)> {
        let best = nearer.or(cached);
        if let Some((_, i)) = best {
            *slot = i as u32;
        }
        best.map(|(t, i)| (t / self.space, i))
    }

    /// [`closest_cached`](Self::closest_cached) for four rays from one origin (validity's
    /// probes), a cache slot each: on the 8-wide tree one walk for all four
    /// ([`wide::Wide::closest4`]); the same nearest distances, and between triangles at exactly
    /// one distance perhaps another of them.
    pub fn closest_cached4(
        &self,
        origin: Vec3,
        dirs: &[Vec3; 4],
        tmax: f32,
        cache: &mut [u32; 4],
        entry: Option<&wide::Entry>,
    ) -> [Option<(f32, usize)>; 4] {
        let Tree::Wide(w) = &self.tree else {
            return std::array::from_fn(|k| {
                self.closest_cached(origin, dirs[k], tmax, &mut cache[k], entry)
            });
        };
        let (o, tm) = (origin * self.space, tmax * self.space);
        let wr = dirs.map(|d| WatertightRay::new(o.into(), d.into(), tm));
        let cached: [_; 4] = std::array::from_fn(|k| self.cached_hit(&wr[k], cache[k]));
        let bound = cached.map(|c| c.map_or(tm, |c| c.0));
        let nearer = w.closest4(entry, &wr, &dirs.map(traversal_dir), bound);
        std::array::from_fn(|k| {
            let nearer = nearer[k].map(|(t, i)| (t, i as usize));
            self.settle(nearer, cached[k], &mut cache[k])
        })
    }

    /// The nearest hit in (0, bound), occlusion space.
    fn nearest_within(
        &self,
        wr: &WatertightRay,
        o: Vec3,
        dir: Vec3,
        bound: f32,
        entry: Option<&wide::Entry>,
    ) -> Option<(f32, usize)> {
        let tris = &self.tris;
        let test = |_: &Ray, i: usize| {
            let t = &tris[i];
            wr.intersect(t[0], t[1], t[2])
        };
        // obvhs's ray (with its inverse direction) only for obvhs's trees.
        let ray = || Ray::new(o.into(), traversal_dir(dir), 0.0, bound);
        let mut hit = obvhs::ray::RayHit::none();
        let found = match &self.tree {
            Tree::Empty => false,
            Tree::Wide(w) => {
                let d = traversal_dir(dir);
                let hit = match entry {
                    Some(e) => w.closest_in(e, wr, d, bound),
                    None => w.closest(wr, d, bound),
                };
                return hit.map(|(t, i)| (t, i as usize));
            }
            Tree::Cw(b) => b.ray_traverse(ray(), &mut hit, test),
            Tree::Binary(b) => b.ray_traverse(ray(), &mut hit, test),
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

    /// `n` quads 0.6 wide over [-1, 1]² at heights 0.2–2.2, every third tilted up at a corner.
    fn stacked_quads(n: usize, r: &mut impl FnMut() -> f32) -> Vec<[Vec3; 3]> {
        (0..n)
            .flat_map(|k| {
                let (x, z, y) = (r() * 2.0 - 1.0, r() * 2.0 - 1.0, 0.2 + 2.0 * r());
                quad_at(Vec3::new(x, y, z), 0.3, 0.1 * (k % 3) as f32)
            })
            .collect()
    }

    /// `n` random triangles about `size` across, in the cube [0, extent]³.
    pub(super) fn soup(
        n: usize,
        extent: f32,
        size: f32,
        r: &mut impl FnMut() -> f32,
    ) -> Vec<[Vec3; 3]> {
        (0..n)
            .map(|_| {
                let c = Vec3::new(r(), r(), r()) * extent;
                let mut v = || c + (Vec3::new(r(), r(), r()) - 0.5) * size;
                [v(), v(), v()]
            })
            .collect()
    }

    #[test]
    fn both_layouts_agree_with_brute_force() {
        let mut tris = quad(1.0, 0.5);
        tris.extend(quad(2.0, 0.25));
        for layout in [Layout::Wide, Layout::CwBvh, Layout::Binary, Layout::Bvh2] {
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
        for layout in [Layout::Wide, Layout::CwBvh] {
            let occ = Occluders::build(&tris, layout, BuildQuality::Medium);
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
    }

    #[test]
    fn the_hit_cache_finds_the_nearest_hit() {
        // Stacked quads at random heights: rays upwards meet several; the cached search must
        // return the same nearest distance as the plain one, whatever the cache holds.
        let mut r = crate::lights::unit_stream(5);
        let tris = stacked_quads(300, &mut r);
        for layout in [Layout::Wide, Layout::CwBvh] {
            let occ = Occluders::build(&tris, layout, BuildQuality::Medium);
            let mut cache = NO_OCCLUDER;
            let mut hits = 0;
            for k in 0..20_000 {
                let o = Vec3::new(r() * 2.0 - 1.0, 0.0, r() * 2.0 - 1.0);
                let dir = Vec3::new(r() - 0.5, 2.0, r() - 0.5).normalize();
                if k % 89 == 0 {
                    cache = (r() * occ.tris.len() as f32) as u32;
                }
                let plain = occ.closest(o, dir, 3.0);
                let cached = occ.closest_cached(o, dir, 3.0, &mut cache, None);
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
    }

    #[test]
    fn empty_scene_never_occludes() {
        for layout in [Layout::Wide, Layout::CwBvh, Layout::Binary] {
            let occ = Occluders::build(&[], layout, BuildQuality::Medium);
            assert!(!occ.occluded(Vec3::ZERO, Vec3::Y, 1.0));
            assert!(occ.closest(Vec3::ZERO, Vec3::Y, 1.0).is_none());
        }
    }

    #[test]
    fn box_queries_find_every_triangle_whose_box_meets() {
        // Each layout answers them its own way (the 8-wide tree's SIMD walk, the binary tree's,
        // a CWBVH's kept binary BVH), on a tree of one leaf, one of a few, and a deep one.
        for layout in [Layout::Wide, Layout::Binary, Layout::CwBvh] {
            for n in [1, 7, 2000] {
                box_queries_in(layout, n);
            }
        }
    }

    fn box_queries_in(layout: Layout, n: usize) {
        let mut r = crate::lights::unit_stream(3);
        let size = if n < 100 { 4.0 } else { 0.4 };
        let tris = soup(n, 10.0, size, &mut r);
        let occ = Occluders::build_with_box_queries(&tris, layout, BuildQuality::Medium);
        assert!(occ.has_box_queries());
        let mut out = Vec::new();
        // Boxes from thin slabs to a tenth of the soup, and one holding all of it.
        for k in 0..301 {
            let lo = Vec3::new(r(), r(), r()) * 10.0;
            let hi = lo + Vec3::new(r(), r(), r()) * 1.5;
            let (lo, hi) = if k == 300 {
                (Vec3::splat(-1.0), Vec3::splat(12.0))
            } else {
                (lo, hi)
            };
            // Brute force over the BVH-ordered triangles (world units).
            let mut want: Vec<u32> = (0..occ.tris.len() as u32)
                .filter(|&i| {
                    let t = occ.tris[i as usize].map(|v| Vec3::from(v) / occ.space);
                    let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                    tlo.cmple(hi).all() && thi.cmpge(lo).all()
                })
                .collect();
            want.sort_unstable();
            assert!(occ.triangles_in_box(lo, hi, usize::MAX, &mut out));
            assert_eq!(out, want, "{layout:?}");
            assert!(occ.triangles_in_box(lo, hi, want.len(), &mut out));
            if !want.is_empty() {
                assert!(!occ.triangles_in_box(lo, hi, want.len() - 1, &mut out));
            }
        }
        let mut occ = occ;
        occ.drop_box_queries();
        assert!(!occ.triangles_in_box(Vec3::ZERO, Vec3::splat(10.0), usize::MAX, &mut out));
    }

    #[test]
    fn the_plane_filter_keeps_every_triangle_an_origin_above_can_reach() {
        let mut r = crate::lights::unit_stream(11);
        // Far from the origin, so the filter's rounding allowance is what keeps the edge cases.
        let base = Vec3::splat(4000.0);
        let mut tris: Vec<[Vec3; 3]> = soup(3000, 10.0, 0.6, &mut r)
            .into_iter()
            .map(|t| t.map(|v| v + base))
            .collect();
        let up = Vec3::new(0.3, 0.9, -0.2).normalize();
        let level = (base + Vec3::splat(5.0)).dot(up);
        // Triangles lying in the plane, and with one vertex on it.
        let (t, b) = crate::lights::orthonormal_basis(up);
        for k in 0..50 {
            let c = base + Vec3::splat(5.0) + t * (k as f32 * 0.1);
            tris.push([c, c + t * 0.3, c + b * 0.3]);
            tris.push([c, c + t * 0.3 - up * 0.2, c + b * 0.3 - up * 0.1]);
        }
        let occ = Occluders::build(&tris, Layout::Binary, BuildQuality::Medium);
        let all: Vec<u32> = (0..occ.tris.len() as u32).collect();
        let (mut kept, mut reached) = (all.clone(), Vec::new());
        occ.retain_above(up, level, &mut kept);
        let mut out = Vec::new();
        for _ in 0..200 {
            // Origins on the plane or above it, spread over the soup.
            let p = base + Vec3::new(r(), r(), r()) * 10.0;
            let o = p - up * (p.dot(up) - level) + up * (r() * 0.01).max(0.0);
            occ.reachable(o, up, 100.0, &all, &mut out);
            reached.extend(&out);
        }
        reached.sort_unstable();
        reached.dedup();
        assert!(reached.len() > 500, "{}", reached.len());
        for i in &reached {
            assert!(kept.binary_search(i).is_ok(), "triangle {i} dropped");
        }
        // And it filters: the triangles wholly below the plane go.
        let below = all.len() - kept.len();
        assert!(below > 1000, "{below} dropped of {}", all.len());
    }

    #[test]
    fn precomputed_reach_keeps_exactly_what_the_per_vertex_test_keeps() {
        let mut r = crate::lights::unit_stream(12);
        let base = Vec3::new(-3000.0, 700.0, 2500.0);
        let up = Vec3::new(-0.2, 0.95, 0.1).normalize();
        let (t, b) = crate::lights::orthonormal_basis(up);
        let mut tris: Vec<[Vec3; 3]> = soup(2000, 4.0, 0.5, &mut r)
            .into_iter()
            .map(|t| t.map(|v| v + base))
            .collect();
        // Origins lie on one plane; triangles in it, touching it, a hair above and below it.
        let on = |p: Vec3| p - up * (p - base).dot(up);
        for k in 0..300 {
            let c = on(base + Vec3::new(r(), r(), r()) * 4.0);
            let lift = [0.0, 1e-4, -1e-4, 1e-6, -1e-6][k % 5];
            tris.push([
                c + up * lift,
                c + t * 0.2 + up * lift,
                c + b * 0.2 + up * lift,
            ]);
            tris.push([c, c + t * 0.2 - up * 0.1, c + b * 0.2 - up * 0.05]);
        }
        let occ = Occluders::build(&tris, Layout::Binary, BuildQuality::Medium);
        let all: Vec<u32> = (0..occ.tris.len() as u32).collect();
        // Every third triangle flagged as one that may show a back face.
        let flag = |i: u32| i.is_multiple_of(3);
        let shared: Vec<Reach> = (all.iter())
            .map(|&i| occ.reach_of(i, Some(up), flag(i)))
            .collect();
        let none: Vec<Reach> = all
            .iter()
            .map(|&i| occ.reach_of(i, None, flag(i)))
            .collect();
        let (mut want, mut got, mut got_none) = (Vec::new(), Vec::new(), Vec::new());
        let (mut sus, mut sus_none) = (Vec::new(), Vec::new());
        let mut kept = 0;
        for _ in 0..300 {
            let o = on(base + Vec3::new(r(), r(), r()) * 4.0);
            occ.reachable(o, up, 0.8, &all, &mut want);
            occ.reachable_in(o, up, 0.8, &all, &shared, &mut got, &mut sus);
            occ.reachable_in(o, up, 0.8, &all, &none, &mut got_none, &mut sus_none);
            assert_eq!(got, want);
            assert_eq!(got_none, want);
            // The suspects are the kept triangles flagged, in order.
            let flagged: Vec<u32> = want.iter().copied().filter(|&i| flag(i)).collect();
            assert_eq!(sus, flagged);
            assert_eq!(sus_none, flagged);
            kept += want.len();
        }
        assert!(kept > 1000, "{kept}");
    }

    /// Where `faces_all_of` is certain, no ray from the box that meets the triangle meets it
    /// from behind (validity's back test, on the normal as it rounds) — tried at every scale,
    /// on slivers, from origins a hair in front of the plane and along it, and with grazing
    /// rays; and it is certain often, and never for a point behind the plane.
    #[test]
    fn a_triangle_certain_to_face_a_box_is_never_met_from_behind() {
        let mut r = crate::lights::unit_stream(41);
        let (mut certain, mut met) = (0, 0);
        for (scale, base) in [
            (1e-3f32, Vec3::ZERO),
            (1.0, Vec3::new(0.3, -0.2, 0.1)),
            (1.0, Vec3::new(-3000.0, 700.0, 2500.0)),
            (1e4, Vec3::new(2e5, -1e5, 3e4)),
        ] {
            let mut tris: Vec<[Vec3; 3]> = bvh_test::soup(60, scale, scale, &mut r)
                .into_iter()
                .map(|t| t.map(|v| v + base))
                .collect();
            // Slivers: the third vertex a hair off the first edge.
            for _ in 0..20 {
                let a = base + Vec3::new(r(), r(), r()) * scale;
                let e = (Vec3::new(r(), r(), r()) - 0.5) * scale;
                let off = Vec3::new(r(), r(), r()) * scale * 1e-6;
                tris.push([a, a + e, a + e * 0.5 + off]);
            }
            let occ = Occluders::build(&tris, Layout::Binary, BuildQuality::Medium);
            let reach = 0.3 * scale;
            for i in 0..occ.tris.len() as u32 {
                let [a, b, c] = tris[i as usize];
                let n = (b - a).cross(c - a);
                if n.length() == 0.0 {
                    continue;
                }
                let n = n.normalize();
                for k in 0..24 {
                    // A box round a point of the triangle's plane, lifted in front of it or
                    // behind it by 10^-9 to 10^-1 of the scale.
                    let (u, v) = (r(), r() * (1.0 - r()));
                    let p = a + (b - a) * u * (1.0 - v) + (c - a) * v;
                    let lift = scale * 10f32.powf(-9.0 + 8.0 * r());
                    let side = if k % 4 == 3 { -1.0 } else { 1.0 };
                    let centre = p + n * (lift * side);
                    // Points, boxes in front, and boxes that may cross the plane.
                    let size = [0.5, 0.0, 3.0, 0.5][k % 4];
                    let half = Vec3::new(r(), r(), r()) * lift * size;
                    let (lo, hi) = (centre - half, centre + half);
                    let sure = occ.faces_all_of(i, lo, hi, reach);
                    // A corner behind the plane (in f64): never certain.
                    let behind = (0..8).any(|m| {
                        let q = Vec3::select(
                            glam::BVec3::new(m & 1 != 0, m & 2 != 0, m & 4 != 0),
                            hi,
                            lo,
                        );
                        let (q, a64) = (q.as_dvec3(), a.as_dvec3());
                        (b.as_dvec3() - a64).cross(c.as_dvec3() - a64).dot(q - a64) <= 0.0
                    });
                    if side < 0.0 || behind {
                        assert!(!sure, "certain of a box behind triangle {i}");
                        continue;
                    }
                    if !sure {
                        continue;
                    }
                    certain += 1;
                    for j in 0..16 {
                        let o = lo + (hi - lo) * Vec3::new(r(), r(), r());
                        // Random directions, and grazing ones: at the plane a hair towards it.
                        let d = if j % 2 == 0 {
                            (Vec3::new(r(), r(), r()) - 0.5).normalize()
                        } else {
                            let q = a + (b - a) * r() * 0.5 + (c - a) * r() * 0.5;
                            ((q - o).normalize() - n * 1e-7).normalize()
                        };
                        if occ.closest_among(o, d, reach, &[i]).is_some() {
                            met += 1;
                            let [ta, tb, tc] = occ.tris[i as usize];
                            let back = Vec3::from((tb - ta).cross(tc - ta)).dot(d) > 0.0;
                            assert!(!back, "triangle {i} met from behind from {o:?}");
                        }
                    }
                }
            }
        }
        assert!(certain > 500 && met > 2000, "{certain} certain, {met} met");
    }

    /// Where `below_all_of` is certain, `reachable` (the vertex test) keeps the triangle for
    /// no origin in the box at or above the level; it is certain of a floor's neighbouring
    /// triangles from origins offset off the floor (an axis as the normal), and never of a
    /// triangle with a vertex above the origins.
    #[test]
    fn a_triangle_certain_to_lie_below_is_never_reachable() {
        let mut r = crate::lights::unit_stream(42);
        let mut certain = 0;
        for (up, base, scale) in [
            (Vec3::Y, Vec3::new(0.25, 0.0, -0.5), 1.0f32),
            (Vec3::Y, Vec3::new(-3000.0, 700.0, 2500.0), 10.0),
            (Vec3::NEG_Z, Vec3::new(1e-3, 2e-3, 5e-4), 1e-3),
            (
                Vec3::new(-0.2, 0.95, 0.1).normalize(),
                Vec3::new(40.0, 7.0, -12.0),
                1.0,
            ),
        ] {
            let (t, b) = crate::lights::orthonormal_basis(up);
            let on = |x: f32, y: f32| base + (t * x + b * y) * scale;
            // Triangles of the plane, a hair and well below it, and a hair above it.
            let mut tris = Vec::new();
            let mut lifts = Vec::new();
            for k in 0..200 {
                let (x, y) = (r() * 4.0 - 2.0, r() * 4.0 - 2.0);
                let lift = [0.0, -1e-6, -1e-2, 1e-6, 1e-3][k % 5] * scale;
                tris.push([on(x, y), on(x + 0.3, y), on(x, y + 0.3)].map(|v| v + up * lift));
                lifts.push(lift);
            }
            let occ = Occluders::build(&tris, Layout::Binary, BuildQuality::Medium);
            let world = 8.0 * scale + base.abs().max_element();
            for g in 0..40 {
                // A group's probe origins: points of the plane offset off it, as validity's.
                let (cx, cy) = (r() * 3.0 - 1.5, r() * 3.0 - 1.5);
                // Or lifted a hair off it, 10^-8 to 10^-5 of the coordinates: the rounding
                // of the vertex test is then what decides.
                let hair = |h: f32| h * world * 10f32.powf(-8.0 + 3.0 * h);
                let origins: Vec<Vec3> = (0..8)
                    .map(|_| {
                        let p = on(cx + r() * 0.4, cy + r() * 0.4);
                        if g % 2 == 0 {
                            offset_ray_origin(p, up, world)
                        } else {
                            p + up * hair(r())
                        }
                    })
                    .collect();
                let lo = origins.iter().fold(Vec3::INFINITY, |m, &o| m.min(o));
                let hi = origins.iter().fold(Vec3::NEG_INFINITY, |m, &o| m.max(o));
                let level = origins
                    .iter()
                    .map(|o| o.dot(up))
                    .fold(f32::INFINITY, f32::min);
                let mut out = Vec::new();
                for (i, &lift) in lifts.iter().enumerate() {
                    let sure = occ.below_all_of(i as u32, up, lo, hi, level);
                    // (A lift of 10^-6 may still lie below the offset origins.)
                    if lift >= 1e-3 * scale {
                        assert!(!sure, "certain of a triangle above the origins");
                    }
                    if g % 2 == 0 && lift == 0.0 && up.abs().max_element() == 1.0 {
                        assert!(sure, "a triangle of the floor, from origins offset off it");
                    }
                    if !sure {
                        continue;
                    }
                    certain += 1;
                    for &o in &origins {
                        occ.reachable(o, up, 1e3 * scale, &[i as u32], &mut out);
                        assert!(out.is_empty(), "triangle {i} reachable from {o:?}");
                    }
                }
            }
        }
        assert!(certain > 5000, "{certain}");
    }

    #[test]
    fn the_search_among_every_triangle_is_the_closest_hit() {
        let mut r = crate::lights::unit_stream(8);
        let tris = stacked_quads(200, &mut r);
        let occ = Occluders::build_with_box_queries(&tris, Layout::Wide, BuildQuality::Medium);
        let every: Vec<u32> = (0..occ.tris.len() as u32).collect();
        let mut reach = Vec::new();
        let mut hits = 0;
        for _ in 0..5000 {
            let o = Vec3::new(r() * 2.0 - 1.0, 0.0, r() * 2.0 - 1.0);
            let dir = Vec3::new(r() - 0.5, 2.0, r() - 0.5).normalize();
            let plain = occ.closest(o, dir, 1.5);
            let among = occ.closest_among(o, dir, 1.5, &every);
            assert_eq!(plain.map(|p| p.0.to_bits()), among.map(|a| a.0.to_bits()));
            // The reachable filter keeps whatever the ray meets.
            occ.reachable(o, Vec3::Y, 1.5, &every, &mut reach);
            if let Some((_, i)) = among {
                assert!(reach.contains(&(i as u32)));
                hits += 1;
            }
        }
        assert!(hits > 1000, "{hits}");
    }

    /// Four rays from one origin searched together name what each searched alone names.
    #[test]
    fn the_four_ray_search_is_four_searches() {
        let mut r = crate::lights::unit_stream(18);
        let tris = stacked_quads(200, &mut r);
        let occ = Occluders::build(&tris, Layout::Wide, BuildQuality::Medium);
        let every: Vec<u32> = (0..occ.tris.len() as u32).collect();
        let mut hits = 0;
        for k in 0..3000 {
            let o = Vec3::new(r() * 2.0 - 1.0, 0.0, r() * 2.0 - 1.0);
            let dirs = [0; 4].map(|_| Vec3::new(r() - 0.5, 2.0, r() - 0.5).normalize());
            // Every third case on a subset, so the list's order and gaps matter.
            let among: Vec<u32> = every
                .iter()
                .copied()
                .filter(|i| k % 3 != 0 || i % 2 == 0)
                .collect();
            let four = occ.closest_among4(o, &dirs, 1.5, &among);
            for j in 0..4 {
                let one = occ.closest_among(o, dirs[j], 1.5, &among);
                assert_eq!(
                    four[j].map(|h| (h.0.to_bits(), h.1)),
                    one.map(|h| (h.0.to_bits(), h.1))
                );
                hits += one.is_some() as u32;
            }
        }
        assert!(hits > 3000, "{hits}");
    }

    /// Four probes from one origin with their cache slots: the nearest distances bit for bit
    /// what one probe at a time finds, a triangle at that distance named and left in its slot,
    /// on every CPU layout (the 8-wide one walks all four together), with entries or without.
    #[test]
    fn four_cached_probes_are_four_cached_probes() {
        let mut r = crate::lights::unit_stream(19);
        let tris = stacked_quads(200, &mut r);
        for layout in [Layout::Wide, Layout::CwBvh, Layout::Binary] {
            let occ = Occluders::build(&tris, layout, BuildQuality::Medium);
            let (mut four_cache, mut one_cache) = ([NO_OCCLUDER; 4], [NO_OCCLUDER; 4]);
            let mut hits = 0;
            for k in 0..3000 {
                // Neighbouring origins, so the cache slots often name the nearest hit.
                let o = Vec3::new((k / 10) as f32 * 0.006 - 0.9, 0.0, r() * 0.02);
                let dirs = [0; 4].map(|_| Vec3::new(r() - 0.5, 2.0, r() - 0.5).normalize());
                let entry = occ.entry(o - Vec3::splat(1.5), o + Vec3::splat(1.5));
                let four = occ.closest_cached4(o, &dirs, 1.5, &mut four_cache, entry.as_ref());
                for j in 0..4 {
                    let one = occ.closest_cached(o, dirs[j], 1.5, &mut one_cache[j], None);
                    assert_eq!(
                        four[j].map(|h| h.0.to_bits()),
                        one.map(|h| h.0.to_bits()),
                        "{layout:?}, case {k}, probe {j}"
                    );
                    if let Some((d, i)) = four[j] {
                        assert_eq!(four_cache[j], i as u32);
                        let t = &occ.tris[i];
                        let o = o * occ.space;
                        let wr = WatertightRay::new(o.into(), dirs[j].into(), 1.5 * occ.space);
                        assert_eq!(
                            (wr.intersect(t[0], t[1], t[2]) / occ.space).to_bits(),
                            d.to_bits()
                        );
                        hits += 1;
                    }
                }
            }
            assert!(hits > 3000, "{layout:?}: {hits}");
        }
    }

    #[test]
    fn every_cpu_layout_answers_alike() {
        let mut r = crate::lights::unit_stream(13);
        let tris = soup(3000, 4.0, 0.5, &mut r);
        let [wide, cw, bin] = [Layout::Wide, Layout::CwBvh, Layout::Binary]
            .map(|l| Occluders::build_with_box_queries(&tris, l, BuildQuality::Medium));
        assert_eq!(
            [wide.layout(), cw.layout(), bin.layout()],
            [Layout::Wide, Layout::CwBvh, Layout::Binary]
        );
        assert!(
            wide.bvh2().is_none() && bin.bvh2().is_none(),
            "only the GPU layout is uploaded"
        );
        let mut hits = 0;
        let mut found = [Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..5000 {
            let o = Vec3::new(r(), r(), r()) * 4.0;
            let dir = (Vec3::new(r(), r(), r()) - 0.5).normalize();
            let t = r() * 3.0;
            let blocked = wide.occluded(o, dir, t);
            let nearest = wide.closest(o, dir, t).map(|h| h.0.to_bits());
            for other in [&cw, &bin] {
                assert_eq!(other.occluded(o, dir, t), blocked);
                assert_eq!(other.closest(o, dir, t).map(|h| h.0.to_bits()), nearest);
            }
            hits += nearest.is_some() as u32;
            // Box queries name the same triangles (each layout numbers them its own way).
            let hi = o + Vec3::new(r(), r(), r()) * 0.5;
            let geometry = |occ: &Occluders, out: &mut Vec<u32>| {
                assert!(occ.triangles_in_box(o, hi, usize::MAX, out));
                let mut g: Vec<[u32; 9]> = out
                    .iter()
                    .map(|&i| {
                        let t = occ.tris[i as usize];
                        std::array::from_fn(|k| t[k / 3][k % 3].to_bits())
                    })
                    .collect();
                g.sort_unstable();
                g
            };
            let [a, b, c] = &mut found;
            let g = geometry(&wide, a);
            assert_eq!(geometry(&cw, b), g);
            assert_eq!(geometry(&bin, c), g);
        }
        assert!(hits > 1000, "{hits}");
    }

    #[test]
    fn a_bake_with_few_rays_per_triangle_builds_fast() {
        let m = BuildQuality::Medium;
        let q = QUICK_BUILD_RAYS_PER_TRIANGLE;
        assert_eq!(
            build_quality((q - 0.1) * 1000.0, 1000, m),
            BuildQuality::Fastest
        );
        assert_eq!(build_quality(q * 1000.0, 1000, m), m);
        // The room at 16 texels per metre (≈ 1.4 M estimated rays): 155k triangles build
        // fast, 9.7k at the preset's quality.
        assert_eq!(build_quality(1.4e6, 155_520, m), BuildQuality::Fastest);
        assert_eq!(build_quality(1.4e6, 9_720, m), m);
        assert_eq!(
            build_quality(0.0, 0, BuildQuality::Slow),
            BuildQuality::Slow
        );
    }

    #[test]
    fn the_wide_tree_is_built_where_rays_repay_it() {
        assert_eq!(cpu_layout(4.0 * 1000.0, 1000), Layout::Wide);
        assert_eq!(cpu_layout(4.0 * 1000.0 - 1.0, 1000), Layout::Binary);
        assert_eq!(cpu_layout(0.0, 0), Layout::Wide);
    }

    #[test]
    fn negative_zero_directions_find_what_positive_zeros_find() {
        // A floor of many small quads (a real tree of nodes) and rays straight up from under
        // it, with every sign of zero in their other components.
        let mut tris = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let c = Vec3::new(i as f32 * 0.1 - 2.0, 1.0, j as f32 * 0.1 - 2.0);
                tris.extend(quad_at(c, 0.05, 0.0));
            }
        }
        let mut r = crate::lights::unit_stream(17);
        for layout in [Layout::Wide, Layout::CwBvh, Layout::Binary] {
            let occ = Occluders::build(&tris, layout, BuildQuality::Medium);
            for k in 0..2000 {
                let o = Vec3::new(r() * 3.6 - 1.8, 0.0, r() * 3.6 - 1.8);
                let zx = if k % 2 == 0 { -0.0 } else { 0.0 };
                let zz = if k % 4 < 2 { -0.0 } else { 0.0 };
                let dir = Vec3::new(zx, 1.0, zz);
                assert!(occ.occluded(o, dir, 2.0), "{layout:?} {o} {dir:?}");
                let hit = occ.closest(o, dir, 2.0).map(|h| h.0);
                assert!(
                    hit.is_some_and(|t| (t - 1.0).abs() < 1e-5),
                    "{layout:?} {o}"
                );
            }
        }
    }
}
