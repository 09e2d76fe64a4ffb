//! Texel samples: for every texel a triangle touches, sample points inside that triangle with
//! world position and normals.
//!
//! Each texel gets `samples` stratified sub-texel positions (a (0,2) sequence: stratified in
//! both axes, rotated per texel by a hash of the texel's coordinates, so the result does not
//! depend on thread timing). A position belongs to the first triangle (in a fixed order) that
//! contains it. A texel only partly covered whose positions all miss still gets one sample: the
//! point of the nearest triangle closest to the texel centre (clamped barycentrics), so every
//! texel a chart touches has light and no sample lies outside its triangle.
//!
//! Texels are emitted patch by patch of the level, not row by row ([`locality_order`]): the
//! samples every later stage walks in runs lie side by side in the world.

use crate::lights::{hash_to_unit, pcg_hash};
use crate::parallel::split_lengths;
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
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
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
    /// Each sample's triangle, numbered in rasterisation order (instance, triangle): samples
    /// of one triangle share `validity`'s neighbourhood. Emptied by `validity`.
    pub triangles: Vec<u32>,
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

/// A triangle in the atlas: what coverage needs. Most of a finely tessellated level's
/// triangles get no sample at all, so their surface ([`Surface`]) is looked up only for a sample.
struct UvTri {
    uv: [Vec2; 3],
    page: u32,
    /// Index into `Atlas::instances`, and into that instance's `triangles`.
    atlas_instance: u32,
    tri: u32,
}

/// A triangle's world-space corners, normals and material.
struct Surface {
    p: [Vec3; 3],
    n: [Vec3; 3],
    /// The face normal (of the winding; +Y for a degenerate face).
    ng: Vec3,
    material: u32,
    /// Index into `Scene::instances`, and into that instance's `triangles`.
    instance: u32,
    face: u32,
    /// The least barycentric a sample may take per vertex ([`inset_floors`] of its UV triangle).
    floors: [f32; 3],
}

impl Surface {
    fn of(scene: &Scene, atlas: &Atlas, t: &UvTri) -> Self {
        let iu = &atlas.instances[t.atlas_instance as usize];
        let inst = &scene.instances[iu.instance];
        let v = iu.triangles[t.tri as usize].map(|k| iu.vertices[k as usize].xref as usize);
        let p = v.map(|x| inst.positions[x]);
        Surface {
            p,
            n: v.map(|x| inst.normals[x]),
            ng: (p[1] - p[0]).cross(p[2] - p[0]).normalize_or(Vec3::Y),
            material: inst.material,
            instance: iu.instance as u32,
            face: iu.faces[t.tri as usize],
            floors: inset_floors(&t.uv),
        }
    }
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
    Subsamples::of(n, seed).at(i)
}

/// A texel's `n` sub-texel positions ([`subsample`]), its random shift hashed once for all of
/// them rather than once per sample.
struct Subsamples {
    n: u32,
    shift: Vec2,
}

impl Subsamples {
    fn of(n: u32, seed: u32) -> Self {
        let shift = if n <= 1 {
            Vec2::ZERO
        } else {
            Vec2::new(
                hash_to_unit(pcg_hash(seed)),
                hash_to_unit(pcg_hash(seed ^ 0x68E3_1DA4)),
            )
        };
        Subsamples { n, shift }
    }

    fn at(&self, i: u32) -> Vec2 {
        if self.n <= 1 {
            return Vec2::splat(0.5);
        }
        let u = fract((i as f32 + 0.5) / self.n as f32 + self.shift.x);
        let v = fract(radical_inverse2(i) + self.shift.y);
        Vec2::new(u, v)
    }
}

/// `x.fract()` for 0 ≤ x < 2²⁴ (here below 2): `f32::fract` is a libm call (`truncf`) on the
/// baseline x86-64 target, and truncation of a non-negative float is the conversion's.
fn fract(x: f32) -> f32 {
    x - (x as u32 as f32)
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

/// The x-extent of the triangle's part inside the row strip y0 ≤ y ≤ y0 + 1 (`None` where it
/// misses the strip). The part is convex, so the texels of the row it overlaps are exactly the
/// unit squares whose x-range meets this extent: the texel coverage costs one clip per row
/// instead of a separating-axis test per texel.
fn row_span(t: &[Vec2; 3], y0: f32) -> Option<(f32, f32)> {
    let y1 = y0 + 1.0;
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    let mut take = |x: f32| {
        lo = lo.min(x);
        hi = hi.max(x);
    };
    for k in 0..3 {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        if a.y >= y0 && a.y <= y1 {
            take(a.x);
        }
        // Where the edge crosses the strip's two boundaries.
        if a.y != b.y {
            for yb in [y0, y1] {
                if (a.y - yb) * (b.y - yb) < 0.0 {
                    take(a.x + (yb - a.y) * ((b.x - a.x) / (b.y - a.y)));
                }
            }
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// The texel columns and rows of the triangle's bounding box on a `size`² page (at least one of
/// each; a box edge on a texel boundary does not take the texel beyond it).
fn texel_box(t: &[Vec2; 3], size: u32) -> (std::ops::Range<u32>, std::ops::Range<u32>) {
    let (lo, hi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
    let range = |lo: f32, hi: f32| {
        let a = floor_index(lo);
        a..ceil_index(hi).min(size).max(a + 1).min(size)
    };
    (range(lo.x, hi.x), range(lo.y, hi.y))
}

// Texel indices from coordinates without `f32::floor`/`ceil`: the baseline x86-64 target has
// no rounding instruction (SSE4.1), so those are libm calls, several per triangle and row.
// `as` truncates toward zero and saturates (NaN → 0): the same integers as the float forms.

/// ⌊x⌋ as an index, 0 below 0.
fn floor_index(x: f32) -> u32 {
    x.max(0.0) as u32
}

/// ⌈x⌉ as an index, 0 below 0.
fn ceil_index(x: f32) -> u32 {
    let t = x.max(0.0) as u32;
    if (t as f32) < x {
        t.saturating_add(1)
    } else {
        t
    }
}

/// Every texel of the triangle's box, in `rows`, that the triangle overlaps (touching counts),
/// row by row, left to right.
fn covered_texels(
    t: &[Vec2; 3],
    size: u32,
    rows: std::ops::Range<u32>,
    mut emit: impl FnMut(u32, u32),
) {
    let (cols, box_rows) = texel_box(t, size);
    for y in rows.start.max(box_rows.start)..rows.end.min(box_rows.end) {
        let Some((lo, hi)) = row_span(t, y as f32) else {
            continue;
        };
        // Texels [x, x + 1] meeting [lo, hi]: x + 1 ≥ lo and x ≤ hi.
        let x0 = ceil_index(lo).saturating_sub(1).max(cols.start);
        let x1 = if hi >= 0.0 {
            floor_index(hi).saturating_add(1).min(cols.end)
        } else {
            0
        };
        for x in x0..x1 {
            emit(x, y);
        }
    }
}

/// Rows of a page rasterised as one piece of work ([`texel_pairs`]).
const BAND_ROWS: u32 = 16;
/// Triangles whose bands [`texel_pairs`] counts and lists as one piece of work.
const TRI_CHUNK: usize = 1 << 14;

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
    // Gather triangles in a fixed order (instance, triangle), each instance's in parallel
    // straight into place (a flattening collect was a fifth of a 622k-triangle raster).
    let mut tris: Vec<UvTri> =
        Vec::with_capacity(atlas.instances.iter().map(|iu| iu.triangles.len()).sum());
    for (ai, iu) in atlas.instances.iter().enumerate() {
        crate::parallel::extend_mapped(&mut tris, &iu.triangles, |k, t| {
            let v = t.map(|k| &iu.vertices[k as usize]);
            UvTri {
                uv: v.map(|v| v.uv),
                page: v[0].page,
                atlas_instance: ai as u32,
                tri: k as u32,
            }
        });
    }
    let pairs = texel_pairs(&tris, size);

    // Runs of equal texel keys, one per covered texel: where each starts, and the end of the
    // last; texel g's pairs are `starts[g]..starts[g + 1]`. Counted per piece of the pairs, then
    // written by each piece into its own slice, both in parallel (a filtered parallel collect
    // took 12–19 ms on zdm2's 710k texels, a serial scan 5–7 ms).
    let starts = run_starts(&pairs);
    let covered = starts.len() - 1;

    // Texels in `order` in chunks of CHUNK, each written straight into its slot of the result:
    // a texel has at most `spt` samples (one where every sub-sample misses), so chunk c's
    // samples fit in [c·CHUNK·spt, (c + 1)·CHUNK·spt); the slots are closed up afterwards (no
    // move at all at one sample per texel). Writing in place, not concatenating, spreads a
    // fresh allocation's page faults over the cores and copies nothing.
    let spt = samples_per_texel.max(1) as usize;
    const CHUNK: usize = 4096;
    let mut samples: Vec<Sample> = bytemuck::zeroed_vec(covered * spt);
    let mut triangles: Vec<u32> = bytemuck::zeroed_vec(covered * spt);
    let mut texels: Vec<Texel> = bytemuck::zeroed_vec(covered);
    // Untouched yet (zeroed, fresh from the system): huge pages save most of their faults.
    crate::memory::advise(&mut samples);
    crate::memory::advise(&mut triangles);
    crate::memory::advise(&mut texels);
    let order = locality_order(scene, atlas, &tris, &pairs, &starts);
    let written: Vec<(usize, Vec<Origin>)> = order
        .par_chunks(CHUNK)
        .zip(samples.par_chunks_mut(CHUNK * spt))
        .zip(triangles.par_chunks_mut(CHUNK * spt))
        .zip(texels.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(c, (((chunk, out_s), out_f), out_t))| {
            let mut n = 0;
            let mut origins = Vec::new();
            // Neighbouring texels mostly sample one triangle: its surface is looked up once.
            let mut last: Option<(u32, Surface)> = None;
            for (k, &(s, e)) in chunk.iter().enumerate() {
                let (s, e) = (s as usize, e as usize);
                let (page, x, y) = unkey(pairs[s].0);
                let seed = texel_seed(page, x, y);
                let cands = &pairs[s..e];
                let first = n;
                let texel = (c * CHUNK + k) as u32;
                let mut push = |ti: u32, b: [f32; 3], seed: u32| {
                    let t = &tris[ti as usize];
                    let surface = match &last {
                        Some((at, s)) if *at == ti => s,
                        _ => &last.insert((ti, Surface::of(scene, atlas, t))).1,
                    };
                    let (sm, b) = make_sample(surface, b, seed);
                    out_s[n] = Sample { texel, ..sm };
                    out_f[n] = ti;
                    n += 1;
                    if traced {
                        origins.push(Origin {
                            instance: surface.instance,
                            face: surface.face,
                            bary: b,
                        });
                    }
                };
                let mut placed = false;
                let subsamples = Subsamples::of(samples_per_texel, seed);
                for i in 0..spt as u32 {
                    let q = Vec2::new(x as f32, y as f32) + subsamples.at(i);
                    for &(_, ti) in cands {
                        let t = &tris[ti as usize];
                        if let Some(b) = barycentric(&t.uv, q)
                            && b.iter().all(|&w| w >= 0.0)
                        {
                            push(ti, b, pcg_hash(seed.wrapping_add(i)));
                            placed = true;
                            break;
                        }
                    }
                }
                if !placed {
                    let c = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let mut best: Option<([f32; 3], f32, u32)> = None;
                    for &(_, ti) in cands {
                        let (b, d) = closest_point(&tris[ti as usize].uv, c);
                        if best.is_none_or(|(_, bd, _)| d < bd) {
                            best = Some((b, d, ti));
                        }
                    }
                    if let Some((b, _, ti)) = best {
                        push(ti, b, pcg_hash(seed));
                    }
                }
                out_t[k] = Texel {
                    page,
                    x,
                    y,
                    first: first as u32,
                    count: (n - first) as u32,
                };
            }
            (n, origins)
        })
        .collect();
    // Close up the slots, in order; texels' `first` becomes global.
    let mut at = 0;
    let mut origins = Vec::new();
    for (c, (n, o)) in written.into_iter().enumerate() {
        let from = c * CHUNK * spt;
        samples.copy_within(from..from + n, at);
        triangles.copy_within(from..from + n, at);
        let end = ((c + 1) * CHUNK).min(texels.len());
        for t in &mut texels[c * CHUNK..end] {
            t.first += at as u32;
        }
        origins.extend(o);
        at += n;
    }
    samples.truncate(at);
    triangles.truncate(at);
    Samples {
        samples,
        texels,
        origins,
        triangles,
    }
}

/// The covered texels (indices into `starts`, the runs of `pairs`) in the order they are
/// emitted: grouped by their first candidate triangle, the triangles along a Morton curve
/// through their world-space centroids (a 1024³ grid over the scene's bounds, ties in
/// triangle order), a triangle's texels in page, row and column order — along a Morton curve
/// of their page coordinates where they are more than a light tile's worth.
///
/// Every later stage walks the texels in runs — validity's probes and the bake's shadow rays
/// with a cache per run, the bake's light lists per tile of samples, a GPU workgroup's threads.
/// In page and row order a run strings together strips of every chart a row crosses, far apart
/// in the level; in this order it is one patch of surface, where neighbouring rays mostly
/// meet the same triangles and see the same lights: on zdm2 at one sample per texel, light
/// evaluations 2.83 → 1.94 M, validity and bake together ≈ 45 ms faster for ≈ 20 ms more
/// raster, measured side by side (docs/performance-history.md, session 22). A counting sort by
/// triangle, not a sort of the texels themselves: sorting a per-texel Morton key (710k on zdm2)
/// cost the raster more than it saved the bake. The order depends on the atlas alone, not on
/// the samples, so two bakes of one atlas list their texels alike whatever their samples per
/// texel.
fn locality_order(
    scene: &Scene,
    atlas: &Atlas,
    tris: &[UvTri],
    pairs: &[(u64, u32)],
    starts: &[usize],
) -> Vec<(u32, u32)> {
    let covered = starts.len() - 1;
    let lo = scene.bounds_min;
    let extent = (scene.bounds_max - lo).max_element();
    let scale = if extent.is_finite() && extent > 0.0 {
        1023.0 / extent
    } else {
        0.0
    };
    // Each texel's first candidate triangle and the Morton code of its page coordinates.
    let mut texel_rank: Vec<(u32, u32)> = (0..covered)
        .into_par_iter()
        .map(|g| {
            let (k, ti) = pairs[starts[g]];
            let (_, x, y) = unkey(k);
            (ti, morton2(x, y))
        })
        .collect();
    // Only the triangles that are some texel's first candidate are ranked: on a finely
    // tessellated level most triangles are not (622k triangles for 175k texels in the
    // scaling benchmark), and ranking all of them cost more than the rest of the order.
    let mut is_used = vec![false; tris.len()];
    for &(ti, _) in &texel_rank {
        is_used[ti as usize] = true;
    }
    let used: Vec<u32> = (0..tris.len() as u32)
        .filter(|&ti| is_used[ti as usize])
        .collect();
    let mut keys: Vec<u64> = used
        .par_iter()
        .enumerate()
        .map(|(i, &ti)| {
            let t = &tris[ti as usize];
            let iu = &atlas.instances[t.atlas_instance as usize];
            let inst = &scene.instances[iu.instance];
            let v = iu.triangles[t.tri as usize];
            let c = v
                .map(|k| inst.positions[iu.vertices[k as usize].xref as usize])
                .into_iter()
                .sum::<Vec3>()
                / 3.0;
            // Saturating casts: below the grid (or NaN) is 0, beyond it 1023.
            let cell = ((c - lo) * scale)
                .to_array()
                .map(|v| (v.max(0.0) as u32).min(1023));
            (morton3(cell) << 32) | i as u64
        })
        .collect();
    keys.par_sort_unstable();
    // Ranks of the used triangles (the others' entries are never read).
    let mut rank = vec![0u32; tris.len()];
    for (r, &k) in keys.iter().enumerate() {
        rank[used[k as u32 as usize] as usize] = r as u32;
    }
    texel_rank
        .par_iter_mut()
        .for_each(|(r, _)| *r = rank[*r as usize]);
    // Counting sort of the texels by their triangle's rank: stable, so row order within one.
    // The ranks are split into pieces of about equal texel counts, each piece filling its own
    // slice of the order from one scan of every texel's rank (in parallel, no scatter shared).
    let mut first = vec![0u32; used.len() + 1];
    for &(r, _) in &texel_rank {
        first[r as usize + 1] += 1;
    }
    for r in 1..first.len() {
        first[r] += first[r - 1];
    }
    let pieces = (rayon::current_num_threads() * 2)
        .min(covered.div_ceil(1 << 14))
        .max(1);
    // Piece p holds ranks cuts[p]..cuts[p + 1], its texels from first[cuts[p]] on.
    let cuts: Vec<usize> = (0..=pieces)
        .map(|p| first.partition_point(|&f| (f as usize) < covered * p / pieces))
        .map(|r| r.min(used.len()))
        .collect();
    let mut order = vec![(0u32, 0u32); covered];
    let lengths = cuts
        .windows(2)
        .map(|w| (first[w[1]] - first[w[0]]) as usize);
    split_lengths(&mut order, lengths)
        .into_par_iter()
        .zip(cuts.par_windows(2))
        .for_each(|(out, w)| {
            let (lo, hi) = (w[0] as u32, w[1] as u32);
            let mut next = first[w[0]..w[1]].to_vec();
            let base = first[w[0]];
            let mut keyed = vec![(0u32, 0u32, 0u32); out.len()];
            for (g, &(r, m)) in texel_rank.iter().enumerate() {
                if (lo..hi).contains(&r) {
                    let at = &mut next[(r - lo) as usize];
                    keyed[(*at - base) as usize] = (m, starts[g] as u32, starts[g + 1] as u32);
                    *at += 1;
                }
            }
            // A triangle of more than a tile of texels would step its width at each row's
            // end: its texels go along a Morton curve of their page coordinates instead, block
            // by block (unique keys: one triangle lies on one page).
            for r in w[0]..w[1] {
                let group = &mut keyed[(first[r] - base) as usize..(first[r + 1] - base) as usize];
                if group.len() > crate::plan::TILE {
                    group.sort_unstable_by_key(|k| k.0);
                }
            }
            for (slot, &(_, s, e)) in out.iter_mut().zip(&keyed) {
                *slot = (s, e);
            }
        });
    order
}

/// The Morton code of two 16-bit coordinates (x in the lowest bit).
fn morton2(x: u32, y: u32) -> u32 {
    let spread = |v: u32| {
        let mut v = v & 0xffff;
        v = (v | v << 8) & 0x00ff_00ff;
        v = (v | v << 4) & 0x0f0f_0f0f;
        v = (v | v << 2) & 0x3333_3333;
        (v | v << 1) & 0x5555_5555
    };
    spread(x) | spread(y) << 1
}

/// The 30-bit Morton code of three 10-bit coordinates (x in the lowest bit).
fn morton3(c: [u32; 3]) -> u64 {
    let spread = |v: u32| {
        let mut x = u64::from(v & 0x3ff);
        x = (x | x << 16) & 0x0300_00ff;
        x = (x | x << 8) & 0x0300_f00f;
        x = (x | x << 4) & 0x030c_30c3;
        (x | x << 2) & 0x0924_9249
    };
    spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2
}

/// Where each run of equal keys in `pairs` starts, in order, then `pairs.len()`.
fn run_starts(pairs: &[(u64, u32)]) -> Vec<usize> {
    const PIECE: usize = 1 << 16;
    let starts_in = |p: usize| {
        let end = ((p + 1) * PIECE).min(pairs.len());
        (p * PIECE..end).filter(|&i| i == 0 || pairs[i].0 != pairs[i - 1].0)
    };
    let pieces = pairs.len().div_ceil(PIECE);
    let counts: Vec<usize> = (0..pieces)
        .into_par_iter()
        .map(|p| starts_in(p).count())
        .collect();
    let mut starts = vec![0; counts.iter().sum::<usize>() + 1];
    *starts.last_mut().expect("one past the runs") = pairs.len();
    let slices = split_lengths(&mut starts, counts);
    slices.into_par_iter().enumerate().for_each(|(p, out)| {
        for (o, i) in out.iter_mut().zip(starts_in(p)) {
            *o = i;
        }
    });
    starts
}

/// Every (texel key, triangle) pair where the triangle overlaps the texel, sorted by key and
/// then triangle: texels in page/row/column order, each texel's candidates in triangle order.
/// The pages are cut into bands of [`BAND_ROWS`] rows (the unit of work: large triangles span
/// many, so both cores share them); each band lists its triangles in order, makes its pairs,
/// and orders them with one counting sort on the texel within the band (stable, so a texel's
/// candidates keep the triangles' order). The bands, in order, are then the whole sorted list —
/// no comparison sort (which was 40 % of a 622k-triangle raster).
fn texel_pairs(tris: &[UvTri], size: u32) -> Vec<(u64, u32)> {
    let per_page = size.div_ceil(BAND_ROWS) as usize;
    let bands_of = |t: &UvTri| {
        let (_, rows) = texel_box(&t.uv, size);
        let base = t.page as usize * per_page;
        base + (rows.start / BAND_ROWS) as usize..base + rows.end.div_ceil(BAND_ROWS) as usize
    };
    // Each triangle's bands, found once (in parallel).
    let ranges: Vec<std::ops::Range<usize>> = tris.par_iter().map(bands_of).collect();
    let bands = ranges.iter().map(|r| r.end).max().unwrap_or(0);
    // Each band's triangles, in triangle order: counted per chunk of triangles, then every
    // chunk fills its share of each band's list — the chunks side by side, the lists as a
    // serial pass would fill them.
    let counts: Vec<Vec<u32>> = ranges
        .par_chunks(TRI_CHUNK)
        .map(|rs| {
            let mut c = vec![0u32; bands];
            for r in rs {
                for b in r.clone() {
                    c[b] += 1;
                }
            }
            c
        })
        .collect();
    let mut start = vec![0u32; bands + 1];
    for b in 0..bands {
        start[b + 1] = start[b] + counts.iter().map(|c| c[b]).sum::<u32>();
    }
    let mut members = vec![0u32; start[bands] as usize];
    {
        // Band by band, chunk by chunk: chunk c's slice of every band.
        let chunks = counts.len();
        let lengths = (0..bands).flat_map(|b| counts.iter().map(move |c| c[b] as usize));
        let mut shares: Vec<Vec<&mut [u32]>> =
            (0..chunks).map(|_| Vec::with_capacity(bands)).collect();
        for (k, part) in split_lengths(&mut members, lengths).into_iter().enumerate() {
            shares[k % chunks].push(part);
        }
        shares
            .into_par_iter()
            .zip(ranges.par_chunks(TRI_CHUNK))
            .enumerate()
            .for_each(|(c, (mut share, rs))| {
                let mut at = vec![0usize; bands];
                for (k, r) in rs.iter().enumerate() {
                    for b in r.clone() {
                        share[b][at[b]] = (c * TRI_CHUNK + k) as u32;
                        at[b] += 1;
                    }
                }
            });
    }
    let band_texels = (BAND_ROWS * size) as usize;
    let band_of = |b: usize| ((b / per_page) as u32, (b % per_page) as u32 * BAND_ROWS);
    // Each band's pairs as its triangles cover it (the texel's key within the band, as if the
    // band were page 0 from row 0 — below 2^32, BAND_ROWS rows — and the triangle)...
    let local: Vec<Vec<(u32, u32)>> = (0..bands)
        .into_par_iter()
        .map(|b| {
            let (_, y0) = band_of(b);
            let members = &members[start[b] as usize..start[b + 1] as usize];
            // Room for every texel of each triangle's box in the band (a bound on its pairs)
            // up to one pair per texel of the band: a list seldom grows by copying, capacity
            // it does not fill is never touched, and slivers' boxes reserve no more than that.
            // Measured alone on zdm2 (four ABBA runs): raster's own time within noise, the
            // later validity stage 5–11 ms faster and the whole bake's CPU 20 ms less, through
            // where the later allocations land (docs/performance-history.md, session 25).
            let bound: usize = members
                .iter()
                .map(|&ti| {
                    let (cols, rows) = texel_box(&tris[ti as usize].uv, size);
                    cols.len() * (rows.start.max(y0)..rows.end.min(y0 + BAND_ROWS)).len()
                })
                .sum();
            let mut local = Vec::with_capacity(bound.min(band_texels));
            for &ti in members {
                covered_texels(&tris[ti as usize].uv, size, y0..y0 + BAND_ROWS, |x, y| {
                    local.push((key(0, x, y - y0) as u32, ti))
                });
            }
            local
        })
        .collect();
    // ...then counting-sorted straight into its place in the whole list (sizes now known).
    let mut out = vec![(0u64, 0u32); local.iter().map(Vec::len).sum()];
    crate::memory::advise(&mut out);
    let parts = split_lengths(&mut out, local.iter().map(Vec::len));
    (parts.into_par_iter().zip(&local).enumerate()).for_each_init(
        || vec![0u32; band_texels + 1],
        |count, (b, (part, local))| {
            let (page, y0) = band_of(b);
            // A pair's key is the band's first key plus its key within the band, and its place
            // in the band a multiply (not a division per pair).
            let base = key(page, 0, y0);
            let at = |p: u32| {
                let (_, x, row) = unkey(u64::from(p));
                (row * size + x) as usize
            };
            count.fill(0);
            for &(p, _) in local {
                count[at(p) + 1] += 1;
            }
            for k in 0..band_texels {
                count[k + 1] += count[k];
            }
            for &(p, ti) in local {
                let slot = &mut count[at(p)];
                part[*slot as usize] = (base + u64::from(p), ti);
                *slot += 1;
            }
        },
    );
    out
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

/// Per vertex of the UV triangle, the barycentric at which a point lies [`EDGE_INSET_TEXELS`]
/// inside the opposite edge (at most ¼; ⅓ where the triangle has no height over it): a
/// triangle's own, so found once per triangle, not per sample.
fn inset_floors(t: &[Vec2; 3]) -> [f32; 3] {
    let area2 = cross2(t[1] - t[0], t[2] - t[0]).abs();
    std::array::from_fn(|i| {
        // Height over the edge opposite vertex i, in texels.
        let edge = (t[(i + 2) % 3] - t[(i + 1) % 3]).length();
        let h = if edge > 0.0 { area2 / edge } else { 0.0 };
        if h > 0.0 {
            (EDGE_INSET_TEXELS / h).min(0.25)
        } else {
            1.0 / 3.0
        }
    })
}

/// Barycentrics moved at least [`EDGE_INSET_TEXELS`] inside every edge of the UV triangle
/// whose [`inset_floors`] are `floors`.
fn inset(floors: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    let out: [f32; 3] = std::array::from_fn(|i| b[i].max(floors[i]));
    let s = out[0] + out[1] + out[2];
    out.map(|x| x / s)
}

/// The point on the triangle at `b`, lifted towards the smooth surface the vertex normals
/// describe (Hanika, "Hacking the Shadow Terminator", Ray Tracing Gems II ch. 4, 2021): each
/// vertex's tangent plane is projected onto, below-plane offsets only, then blended by `b`. On
/// a flat triangle (normals = face normal) the point does not move; on a coarse sphere it sits
/// where the smooth sphere would be, so shadow rays towards a light the shading normal faces
/// leave the faceted mesh instead of striking the neighbouring facet (dark terminator bands).
fn shading_point(t: &Surface, b: [f32; 3]) -> Vec3 {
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
fn make_sample(t: &Surface, b: [f32; 3], seed: u32) -> (Sample, [f32; 3]) {
    let b = inset(t.floors, b);
    let p = shading_point(t, b);
    let n = (t.n[0] * b[0] + t.n[1] * b[1] + t.n[2] * b[2]).normalize_or(t.ng);
    let ng = if t.ng.dot(n) < 0.0 { -t.ng } else { t.ng };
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
    fn run_starts_are_where_each_key_first_appears() {
        // Runs of 1–9 equal keys over several pieces, so runs cross the pieces' boundaries.
        let mut r = crate::lights::unit_stream(5);
        let mut pairs = Vec::new();
        let mut key = 0u64;
        while pairs.len() < 3 * (1 << 16) + 17 {
            key += 1 + (r() * 3.0) as u64;
            for _ in 0..1 + (r() * 9.0) as usize {
                pairs.push((key, 0u32));
            }
        }
        let mut want: Vec<usize> = (0..pairs.len())
            .filter(|&i| i == 0 || pairs[i].0 != pairs[i - 1].0)
            .collect();
        want.push(pairs.len());
        assert_eq!(run_starts(&pairs), want);
        assert_eq!(run_starts(&[]), vec![0]);
        assert_eq!(run_starts(&[(7, 1), (7, 2)]), vec![0, 2]);
    }

    /// Does the unit texel square at (x, y) overlap the triangle? (Separating-axis test.)
    /// The reference [`row_span`] is checked against.
    fn overlaps(t: &[Vec2; 3], x: f32, y: f32) -> bool {
        let lo = Vec2::new(x, y);
        let hi = lo + Vec2::ONE;
        // The texel's own axes, then the triangle's edge normals.
        let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
        if thi.x < lo.x || tlo.x > hi.x || thi.y < lo.y || tlo.y > hi.y {
            return false;
        }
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

    #[test]
    fn row_spans_cover_the_texels_a_separating_axis_test_finds() {
        let mut r = crate::lights::unit_stream(21);
        for k in 0..2000 {
            // Triangles from slivers to several texels wide, some with a horizontal edge.
            let scale = [0.3, 2.0, 9.0][k % 3];
            // Every fifth straddles the page's corner (some wholly off it).
            let at = if k % 5 == 0 { -0.5 * scale } else { 3.0 };
            let mut v = || Vec2::new(r(), r()) * scale + Vec2::splat(at);
            let mut t = [v(), v(), v()];
            if k % 7 == 0 {
                t[1].y = t[0].y;
            }
            // The definition: every texel of the box that no triangle edge separates.
            let (cols, rows) = texel_box(&t, 16);
            let mut want = Vec::new();
            for y in rows {
                for x in cols.clone() {
                    if overlaps(&t, x as f32, y as f32) {
                        want.push((x, y));
                    }
                }
            }
            let mut got = Vec::new();
            covered_texels(&t, 16, 0..16, |x, y| got.push((x, y)));
            assert_eq!(got, want, "{t:?}");
            assert!(!got.is_empty() || k % 5 == 0);
        }
    }

    /// The banded, counting-sorted pairs are every triangle's covered texels (whole rows at
    /// once), sorted by texel and then triangle — across pages, bands and band edges.
    #[test]
    fn texel_pairs_are_the_covered_texels_sorted() {
        let mut r = crate::lights::unit_stream(5);
        let size = 100; // not a multiple of BAND_ROWS: the last band is short
        // More than two chunks of triangles: the first 400 of every size, the rest small.
        let tris: Vec<UvTri> = (0..2 * TRI_CHUNK + 400)
            .map(|k| {
                let c = Vec2::new(r(), r()) * size as f32;
                let span = if k < 400 {
                    [0.3, 3.0, 20.0, 120.0][k % 4]
                } else {
                    [0.3, 3.0][k % 2]
                };
                let mut v = || c + (Vec2::new(r(), r()) - 0.5) * span;
                UvTri {
                    uv: [v(), v(), v()],
                    page: (k % 3) as u32,
                    atlas_instance: 0,
                    tri: k as u32,
                }
            })
            .collect();
        let mut want = Vec::new();
        for (ti, t) in tris.iter().enumerate() {
            covered_texels(&t.uv, size, 0..size, |x, y| {
                want.push((key(t.page, x, y), ti as u32))
            });
        }
        want.sort_unstable();
        assert!(want.len() > 10_000, "{}", want.len());
        assert_eq!(texel_pairs(&tris, size), want);
        assert!(texel_pairs(&[], size).is_empty());
    }

    #[test]
    fn index_rounding_is_floor_and_ceil() {
        let mut xs = vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            16_777_216.0,
            5.0e9,
            -5.0e9,
        ];
        let mut r = crate::lights::unit_stream(9);
        for k in -300..300 {
            xs.push(k as f32 * 0.25);
            xs.push((r() - 0.5) * 5000.0);
            let x = k as f32 + 1000.0;
            xs.extend([
                x,
                f32::from_bits(x.to_bits() + 1),
                f32::from_bits(x.to_bits() - 1),
            ]);
        }
        for x in xs {
            assert_eq!(floor_index(x), x.floor().max(0.0) as u32, "{x}");
            assert_eq!(ceil_index(x), x.ceil() as u32, "{x}");
        }
    }

    #[test]
    fn fract_is_the_float_fraction_below_two() {
        let mut r = crate::lights::unit_stream(13);
        let mut xs: Vec<f32> = (0..2000).map(|_| r() * 2.0).collect();
        xs.extend([0.0, 0.5, 1.0, 1.5, f32::EPSILON, 1.0 - f32::EPSILON / 2.0]);
        xs.extend([1.0f32, 2.0].map(|x| f32::from_bits(x.to_bits() - 1)));
        for x in xs {
            assert_eq!(fract(x).to_bits(), x.fract().to_bits(), "{x}");
        }
    }

    /// Morton codes interleave the coordinates' bits, x lowest (checked bit by bit).
    #[test]
    fn morton_codes_interleave_bits() {
        let naive = |c: &[u32], bits: u32| {
            let mut m = 0u64;
            for b in 0..bits {
                for (axis, &v) in c.iter().enumerate() {
                    m |= u64::from(v >> b & 1) << (b as usize * c.len() + axis);
                }
            }
            m
        };
        let mut r = crate::lights::unit_stream(3);
        for _ in 0..1000 {
            let c = [0; 3].map(|_| (r() * 1024.0) as u32);
            assert_eq!(morton3(c), naive(&c, 10), "{c:?}");
            let (x, y) = ((r() * 65536.0) as u32, (r() * 65536.0) as u32);
            assert_eq!(u64::from(morton2(x, y)), naive(&[x, y], 16), "{x} {y}");
        }
        assert_eq!(morton3([1023; 3]), (1 << 30) - 1);
        assert_eq!(morton2(0xffff, 0xffff), u32::MAX);
    }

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
    fn the_reference_overlap_is_conservative() {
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
