//! Texel samples: for every texel a triangle touches, sample points inside that triangle with
//! world position and normals.
//!
//! Each texel gets `samples` stratified sub-texel positions (a (0,2) sequence: stratified in
//! both axes, rotated per texel by a hash of the texel's coordinates, so the result does not
//! depend on thread timing). A position belongs to the first triangle (in a fixed order) that
//! contains it. A texel only partly covered whose positions all miss still gets one sample: the
//! point of the nearest triangle closest to the texel centre (clamped barycentrics), so every
//! texel a chart touches has light and no sample lies outside its triangle.

use crate::lights::{hash_to_unit, pcg_hash};
use crate::scene::Scene;
use crate::unwrap::Atlas;
use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// One sample point, as both backends read it (48 bytes; `struct Sample` in the shaders).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct Sample {
    pub position: [f32; 3],
    pub material: u32,
    /// Interpolated shading normal (unit).
    pub normal: [f32; 3],
    /// Per-sample random seed (for area-light directions).
    pub seed: u32,
    /// Face normal (unit), on the same side as `normal`.
    pub geo_normal: [f32; 3],
    /// Index into [`Samples::texels`].
    pub texel: u32,
}

/// A covered texel and its run of samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Texel {
    pub page: u32,
    pub x: u32,
    pub y: u32,
    pub first: u32,
    pub count: u32,
}

pub struct Samples {
    pub samples: Vec<Sample>,
    pub texels: Vec<Texel>,
    /// Where each sample lies on the source mesh (only from [`rasterize_traced`]).
    pub origins: Vec<Origin>,
}

/// A sample's place on its source triangle: `accuracy` finds the same surface point in an
/// atlas of another density through it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Origin {
    /// Index into `Scene::instances`.
    pub instance: u32,
    /// Index into that instance's `triangles`.
    pub face: u32,
    pub bary: [f32; 3],
}

struct UvTri {
    uv: [Vec2; 3],
    p: [Vec3; 3],
    n: [Vec3; 3],
    material: u32,
    page: u32,
    instance: u32,
    face: u32,
}

/// Hash of a texel's coordinates: the seed of everything random about it.
pub fn texel_seed(page: u32, x: u32, y: u32) -> u32 {
    pcg_hash(x ^ pcg_hash(y ^ pcg_hash(page.wrapping_add(0x51ED_270B))))
}

fn radical_inverse2(mut i: u32) -> f32 {
    i = i.reverse_bits();
    (i >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Sub-texel position `i` of `n` in [0,1)², stratified; the texel centre when n = 1.
pub fn subsample(i: u32, n: u32, seed: u32) -> Vec2 {
    if n <= 1 {
        return Vec2::splat(0.5);
    }
    let r1 = hash_to_unit(pcg_hash(seed));
    let r2 = hash_to_unit(pcg_hash(seed ^ 0x68E3_1DA4));
    let u = ((i as f32 + 0.5) / n as f32 + r1).fract();
    let v = (radical_inverse2(i) + r2).fract();
    Vec2::new(u, v)
}

fn cross2(a: Vec2, b: Vec2) -> f32 {
    a.x * b.y - a.y * b.x
}

/// Barycentrics of `q` in a UV triangle (None for a degenerate UV triangle).
fn barycentric(t: &[Vec2; 3], q: Vec2) -> Option<[f32; 3]> {
    let d = cross2(t[1] - t[0], t[2] - t[0]);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let b1 = cross2(q - t[0], t[2] - t[0]) / d;
    let b2 = cross2(t[1] - t[0], q - t[0]) / d;
    Some([1.0 - b1 - b2, b1, b2])
}

fn closest_on_segment(a: Vec2, b: Vec2, q: Vec2) -> Vec2 {
    let ab = b - a;
    let l2 = ab.length_squared();
    if l2 <= 0.0 {
        return a;
    }
    a + ab * ((q - a).dot(ab) / l2).clamp(0.0, 1.0)
}

/// Clamped barycentrics of the point of the triangle closest to `q`, and its distance.
fn closest_point(t: &[Vec2; 3], q: Vec2) -> ([f32; 3], f32) {
    if let Some(b) = barycentric(t, q)
        && b.iter().all(|&x| x >= 0.0)
    {
        return (b, 0.0);
    }
    let mut best = (t[0], f32::INFINITY);
    for k in 0..3 {
        let c = closest_on_segment(t[k], t[(k + 1) % 3], q);
        let d = (c - q).length();
        if d < best.1 {
            best = (c, d);
        }
    }
    let b = barycentric(t, best.0).unwrap_or([1.0 / 3.0; 3]);
    let b = b.map(|x| x.clamp(0.0, 1.0));
    let s = b[0] + b[1] + b[2];
    let b = if s > 0.0 {
        b.map(|x| x / s)
    } else {
        [1.0 / 3.0; 3]
    };
    (b, best.1)
}

/// Does the unit texel square at (x, y) overlap the triangle? (Separating-axis test.)
fn overlaps(t: &[Vec2; 3], x: f32, y: f32) -> bool {
    let lo = Vec2::new(x, y);
    let hi = lo + Vec2::ONE;
    let corners = [lo, Vec2::new(hi.x, lo.y), hi, Vec2::new(lo.x, hi.y)];
    for k in 0..3 {
        let e = t[(k + 1) % 3] - t[k];
        let axis = Vec2::new(-e.y, e.x);
        let d = [t[0].dot(axis), t[1].dot(axis), t[2].dot(axis)];
        let (tmin, tmax) = (d[0].min(d[1]).min(d[2]), d[0].max(d[1]).max(d[2]));
        let (mut bmin, mut bmax) = (f32::INFINITY, f32::NEG_INFINITY);
        for c in &corners {
            let v = c.dot(axis);
            bmin = bmin.min(v);
            bmax = bmax.max(v);
        }
        if bmax < tmin || bmin > tmax {
            return false;
        }
    }
    true
}

/// Generate the samples of every covered texel of the atlas.
pub fn rasterize(scene: &Scene, atlas: &Atlas, samples_per_texel: u32) -> Samples {
    rasterize_with(scene, atlas, samples_per_texel, false)
}

/// [`rasterize`], also recording each sample's [`Origin`].
pub fn rasterize_traced(scene: &Scene, atlas: &Atlas, samples_per_texel: u32) -> Samples {
    rasterize_with(scene, atlas, samples_per_texel, true)
}

fn rasterize_with(scene: &Scene, atlas: &Atlas, samples_per_texel: u32, traced: bool) -> Samples {
    let size = atlas.page_size;
    // Gather triangles in a fixed order (instance, triangle).
    let mut tris = Vec::new();
    for iu in &atlas.instances {
        let inst = &scene.instances[iu.instance];
        for (t, &face) in iu.triangles.iter().zip(&iu.faces) {
            let v = t.map(|k| iu.vertices[k as usize]);
            tris.push(UvTri {
                uv: v.map(|v| v.uv),
                p: v.map(|v| inst.positions[v.xref as usize]),
                n: v.map(|v| inst.normals[v.xref as usize]),
                material: inst.material,
                page: v[0].page,
                instance: iu.instance as u32,
                face,
            });
        }
    }
    // (texel key, triangle) pairs, sorted: texels in page/row/column order, candidates in
    // triangle order.
    let mut pairs: Vec<(u64, u32)> = tris
        .par_iter()
        .enumerate()
        .flat_map_iter(|(ti, t)| {
            let lo = t.uv[0].min(t.uv[1]).min(t.uv[2]);
            let hi = t.uv[0].max(t.uv[1]).max(t.uv[2]);
            let x0 = (lo.x.floor().max(0.0)) as u32;
            let y0 = (lo.y.floor().max(0.0)) as u32;
            let x1 = (hi.x.ceil() as u32).min(size);
            let y1 = (hi.y.ceil() as u32).min(size);
            let mut out = Vec::new();
            for y in y0..y1.max(y0 + 1).min(size) {
                for x in x0..x1.max(x0 + 1).min(size) {
                    if overlaps(&t.uv, x as f32, y as f32) {
                        out.push((key(t.page, x, y), ti as u32));
                    }
                }
            }
            out.into_iter()
        })
        .collect();
    pairs.par_sort_unstable();

    // Group runs of equal texel keys.
    let mut groups = Vec::new();
    let mut s = 0;
    while s < pairs.len() {
        let mut e = s + 1;
        while e < pairs.len() && pairs[e].0 == pairs[s].0 {
            e += 1;
        }
        groups.push((s, e));
        s = e;
    }

    // Texels in chunks (one allocation per chunk, not per texel), concatenated in order.
    let spt = samples_per_texel.max(1);
    let parts: Vec<(Vec<Sample>, Vec<Origin>, Vec<Texel>)> = groups
        .par_chunks(4096)
        .map(|chunk| {
            let mut samples = Vec::with_capacity(chunk.len() * spt as usize);
            let mut origins = Vec::new();
            let mut texels = Vec::with_capacity(chunk.len());
            for &(s, e) in chunk {
                let (page, x, y) = unkey(pairs[s].0);
                let seed = texel_seed(page, x, y);
                let cands = &pairs[s..e];
                let first = samples.len();
                let push = |samples: &mut Vec<Sample>,
                            origins: &mut Vec<Origin>,
                            t: &UvTri,
                            b: [f32; 3],
                            seed: u32| {
                    let (sm, b) = make_sample(t, b, seed);
                    samples.push(sm);
                    if traced {
                        origins.push(Origin {
                            instance: t.instance,
                            face: t.face,
                            bary: b,
                        });
                    }
                };
                for i in 0..spt {
                    let q = Vec2::new(x as f32, y as f32) + subsample(i, samples_per_texel, seed);
                    for &(_, ti) in cands {
                        let t = &tris[ti as usize];
                        if let Some(b) = barycentric(&t.uv, q)
                            && b.iter().all(|&w| w >= 0.0)
                        {
                            push(
                                &mut samples,
                                &mut origins,
                                t,
                                b,
                                pcg_hash(seed.wrapping_add(i)),
                            );
                            break;
                        }
                    }
                }
                if samples.len() == first {
                    let c = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let mut best: Option<([f32; 3], f32, u32)> = None;
                    for &(_, ti) in cands {
                        let (b, d) = closest_point(&tris[ti as usize].uv, c);
                        if best.is_none_or(|(_, bd, _)| d < bd) {
                            best = Some((b, d, ti));
                        }
                    }
                    if let Some((b, _, ti)) = best {
                        push(
                            &mut samples,
                            &mut origins,
                            &tris[ti as usize],
                            b,
                            pcg_hash(seed),
                        );
                    }
                }
                texels.push(Texel {
                    page,
                    x,
                    y,
                    first: first as u32,
                    count: (samples.len() - first) as u32,
                });
            }
            (samples, origins, texels)
        })
        .collect();

    let total: usize = parts.iter().map(|p| p.0.len()).sum();
    let mut samples = Vec::with_capacity(total);
    let mut origins = Vec::with_capacity(if traced { total } else { 0 });
    let mut texels = Vec::with_capacity(groups.len());
    for (s, o, t) in parts {
        let base_s = samples.len() as u32;
        samples.extend(s);
        origins.extend(o);
        texels.extend(t.into_iter().map(|mut x| {
            x.first += base_s;
            x
        }));
    }
    // Each sample's texel index, now that texels are numbered globally.
    for (ti, t) in texels.iter().enumerate() {
        for s in &mut samples[t.first as usize..(t.first + t.count) as usize] {
            s.texel = ti as u32;
        }
    }
    Samples {
        samples,
        texels,
        origins,
    }
}

fn key(page: u32, x: u32, y: u32) -> u64 {
    ((page as u64) << 40) | ((y as u64) << 20) | x as u64
}

/// (page, x, y) of a [`key`].
fn unkey(k: u64) -> (u32, u32, u32) {
    (
        (k >> 40) as u32,
        (k & 0xFFFFF) as u32,
        ((k >> 20) & 0xFFFFF) as u32,
    )
}

/// How far (in texels) every sample stays inside its triangle's edges.
///
/// A sample exactly on an edge — a texel centre on a chart border, or a clamped fallback point —
/// starts its shadow rays in the plane of the neighbouring face (a wall's foot, a box's rim),
/// where "hit at t = 0" is decided by rounding and the two backends may round differently.
/// 1/128 texel inside, the same in world units at every scene scale, the answer is geometric.
pub const EDGE_INSET_TEXELS: f32 = 1.0 / 128.0;

/// Barycentrics moved at least [`EDGE_INSET_TEXELS`] inside every edge of the UV triangle.
fn inset(t: &[Vec2; 3], b: [f32; 3]) -> [f32; 3] {
    let area2 = cross2(t[1] - t[0], t[2] - t[0]).abs();
    let mut out = [0.0; 3];
    for i in 0..3 {
        // Height over the edge opposite vertex i, in texels.
        let edge = (t[(i + 2) % 3] - t[(i + 1) % 3]).length();
        let h = if edge > 0.0 { area2 / edge } else { 0.0 };
        let floor = if h > 0.0 {
            (EDGE_INSET_TEXELS / h).min(0.25)
        } else {
            1.0 / 3.0
        };
        out[i] = b[i].max(floor);
    }
    let s = out[0] + out[1] + out[2];
    out.map(|x| x / s)
}

/// The point on the triangle at `b`, lifted towards the smooth surface the vertex normals
/// describe (Hanika, "Hacking the Shadow Terminator", Ray Tracing Gems II ch. 4, 2021): each
/// vertex's tangent plane is projected onto, below-plane offsets only, then blended by `b`. On
/// a flat triangle (normals = face normal) the point does not move; on a coarse sphere it sits
/// where the smooth sphere would be, so shadow rays towards a light the shading normal faces
/// leave the faceted mesh instead of striking the neighbouring facet (dark terminator bands).
fn shading_point(t: &UvTri, b: [f32; 3]) -> Vec3 {
    let p = t.p[0] * b[0] + t.p[1] * b[1] + t.p[2] * b[2];
    let mut out = Vec3::ZERO;
    for ((v, n), w) in t.p.iter().zip(&t.n).zip(b) {
        let mut d = p - *v;
        let below = d.dot(*n).min(0.0);
        d -= below * *n;
        out += (*v + d) * w;
    }
    if out.is_finite() { out } else { p }
}

/// The sample at barycentrics `b` (moved inside the edges), and the barycentrics used.
fn make_sample(t: &UvTri, b: [f32; 3], seed: u32) -> (Sample, [f32; 3]) {
    let b = inset(&t.uv, b);
    let p = shading_point(t, b);
    let ng = (t.p[1] - t.p[0])
        .cross(t.p[2] - t.p[0])
        .normalize_or(Vec3::Y);
    let n = (t.n[0] * b[0] + t.n[1] * b[1] + t.n[2] * b[2]).normalize_or(ng);
    let ng = if ng.dot(n) < 0.0 { -ng } else { ng };
    (
        Sample {
            position: p.to_array(),
            material: t.material,
            normal: n.to_array(),
            seed,
            geo_normal: ng.to_array(),
            texel: 0,
        },
        b,
    )
}

#[cfg(test)]
mod raster_test {
    use super::*;

    #[test]
    fn key_round_trips() {
        assert_eq!(unkey(key(3, 17, 1000)), (3, 17, 1000));
    }

    #[test]
    fn subsamples_are_stratified_and_inside_the_texel() {
        let n = 16;
        let pts: Vec<Vec2> = (0..n).map(|i| subsample(i, n, 77)).collect();
        assert!(
            pts.iter()
                .all(|p| p.min_element() >= 0.0 && p.max_element() < 1.0)
        );
        // One point per column stratum.
        let mut cols = vec![0; n as usize];
        for p in &pts {
            cols[(p.x * n as f32) as usize] += 1;
        }
        assert!(cols.iter().all(|&c| c == 1), "{cols:?}");
        assert_eq!(subsample(0, 1, 5), Vec2::splat(0.5));
    }

    #[test]
    fn overlap_is_conservative() {
        let t = [
            Vec2::new(0.9, 0.9),
            Vec2::new(2.9, 0.9),
            Vec2::new(0.9, 2.9),
        ];
        assert!(overlaps(&t, 0.0, 0.0));
        assert!(overlaps(&t, 1.0, 1.0));
        assert!(!overlaps(&t, 2.0, 2.0));
        assert!(!overlaps(&t, 5.0, 0.0));
    }

    #[test]
    fn closest_point_is_inside_with_clamped_barycentrics() {
        let t = [Vec2::ZERO, Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
        let (b, d) = closest_point(&t, Vec2::new(2.0, -1.0));
        assert!(b.iter().all(|&x| (0.0..=1.0).contains(&x)));
        assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((d - 2f32.sqrt()).abs() < 1e-5);
    }
}
