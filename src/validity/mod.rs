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

pub mod cache;

use crate::bvh::{NO_OCCLUDER, Occluders, Reach, offset_ray_origin, wide::Entry};
use crate::lights::{hash_to_unit, orthonormal_basis, sin_cos_turns};
use crate::raster::{Sample, Samples, Texel};
use glam::Vec3;
use rayon::prelude::*;

/// Probes per sample: along the face normal and three at 70° from it, 120° apart.
pub const PROBES: u32 = 4;
/// Probe length in texels.
const REACH_TEXELS: f32 = 2.0;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Dropped {
    pub samples: u64,
    pub texels: u64,
}

/// Reach of the screening probes, in texels: probe reach plus a texel's width.
const SCREEN_TEXELS: f32 = REACH_TEXELS + 1.5;

/// The probe directions from a sample: along the face normal, then three at 70° from it,
/// 120° apart around it from a per-sample random turn. The frame and the turn's sine and cosine
/// are computed once; the other two directions rotate them by ±120° (exact constants).
fn probe_dirs(s: &Sample) -> [Vec3; PROBES as usize] {
    let ng = Vec3::from(s.geo_normal);
    let (t, b) = orthonormal_basis(ng);
    let (sin70, cos70) = (0.939_692_6f32, 0.342_020_1f32);
    let (sp, cp) = sin_cos_turns(hash_to_unit(s.seed ^ 0x5EED_u32));
    // cos/sin of 120°.
    let (c3, s3) = (-0.5f32, 0.866_025_4f32);
    let dir = |cp: f32, sp: f32| (t * (cp * sin70) + b * (sp * sin70) + ng * cos70).normalize();
    [
        ng,
        dir(cp, sp),
        dir(cp * c3 - sp * s3, sp * c3 + cp * s3),
        dir(cp * c3 + sp * s3, sp * c3 - cp * s3),
    ]
}

/// A run of neighbouring samples' probing: where each sample's probes look for their nearest
/// hit — among the triangles near its own ([`Neighbourhoods`]), or (no neighbourhood known, or a
/// crowded one) down the BVH with a hit cache slot per probe ([`Occluders::closest_cached`]: a
/// neighbouring sample's probe mostly meets the same triangle, which then bounds the search).
struct Prober<'a> {
    all: &'a Occluders,
    texel_size: f32,
    scene_scale: f32,
    /// Scratch: the neighbours a sample's probes can reach, and those of them its group could
    /// not be certain show it no back face ([`Chunk::reach`]).
    reachable: Vec<u32>,
    suspects: Vec<u32>,
    cache: Cache,
}

impl<'a> Prober<'a> {
    fn new(all: &'a Occluders, texel_size: f32, scene_scale: f32) -> Self {
        Prober {
            all,
            texel_size,
            scene_scale,
            reachable: Vec::with_capacity(NEAR_LIMIT),
            suspects: Vec::with_capacity(NEAR_LIMIT),
            cache: EMPTY,
        }
    }

    /// The nearest hit of each probe within `reach` (world units): its distance, and whether
    /// it is a back face (the triangle's winding faces away from the probe). `near` is the
    /// sample's neighbourhood, if it has one. With `backs_only` the caller asks only whether a
    /// back face is nearest: where no triangle its probes can reach can show the sample a back
    /// face ([`Occluders::faces_all_of`]), none is, and no probe is traced (every answer None).
    fn hits(
        &mut self,
        s: &Sample,
        local: Local,
        reach: f32,
        backs_only: bool,
    ) -> [Option<(f32, bool)>; PROBES as usize] {
        let all = self.all;
        let ng = Vec3::from(s.geo_normal);
        let origin = offset_ray_origin(Vec3::from(s.position), ng, self.scene_scale);
        // Every probe leaves into the half-space above the face (70° from its normal at most),
        // so only triangles with a vertex above it and within reach can be met.
        let among = local.near.and_then(|(near, data)| {
            let reach = reach * REACH_MARGIN;
            all.reachable_in(
                origin,
                ng,
                reach,
                near,
                data,
                &mut self.reachable,
                &mut self.suspects,
            );
            (self.reachable.len() <= AMONG_LIMIT).then_some(&self.reachable[..])
        });
        if among.is_some_and(|a| a.is_empty()) {
            return [None; PROBES as usize];
        }
        if backs_only
            && local.near.is_some()
            && (self.suspects.iter()).all(|&t| all.faces_all_of(t, origin, origin, reach))
        {
            return [None; PROBES as usize];
        }
        let dirs = probe_dirs(s);
        let hits = match among {
            Some(tris) => all.closest_among4(origin, &dirs, reach, tris),
            None => all.closest_cached4(origin, &dirs, reach, &mut self.cache, local.entry),
        };
        std::array::from_fn(|k| {
            hits[k].map(|(t, i)| {
                let [a, b, c] = all.tris[i];
                (t, Vec3::from((b - a).cross(c - a)).dot(dirs[k]) > 0.0)
            })
        })
    }

    /// Is the sample inside closed geometry (does a probe's nearest hit show a back face)?
    fn inside(&mut self, s: &Sample, local: Local) -> bool {
        if local.clear {
            return false;
        }
        self.hits(s, local, REACH_TEXELS * self.texel_size, true)
            .iter()
            .any(|h| h.is_some_and(|(_, back)| back))
    }

    /// A texel's screening from its first sample: (does any probe meet a surface within
    /// SCREEN_TEXELS, is the first sample inside). The nearest hit within SCREEN_TEXELS, when it
    /// is closer than REACH_TEXELS, is the nearest within REACH_TEXELS too: one set of probes
    /// answers both, so a texel with one sample costs PROBES rays, not twice that.
    fn screen(&mut self, s: &Sample, local: Local) -> (bool, bool) {
        if local.clear {
            // Not inside; "near" so that the texel's other samples decide for themselves (those
            // of this group at once: it is clear).
            return (true, false);
        }
        let hits = self.hits(s, local, SCREEN_TEXELS * self.texel_size, false);
        let reach = REACH_TEXELS * self.texel_size;
        let near = hits.iter().any(Option::is_some);
        let inside = (hits.iter()).any(|h| h.is_some_and(|(t, back)| back && t < reach));
        (near, inside)
    }
}

/// A sample's neighbourhood: the triangles, and what the per-sample filter needs of each.
type Near<'a> = (&'a [u32], &'a [Reach]);

/// What a sample's probes know of its group: its neighbourhood (where gathered and not
/// crowded), where its probes' BVH walks start (where they may take one), and whether the
/// group is clear: no triangle within its reach can show any of its samples a back face, so
/// none is inside.
#[derive(Clone, Copy, Default)]
struct Local<'a> {
    near: Option<Near<'a>>,
    entry: Option<&'a Entry>,
    clear: bool,
}

/// Hit-cache slots, one per probe, for a run of neighbouring samples.
type Cache = [u32; PROBES as usize];
const EMPTY: Cache = [NO_OCCLUDER; PROBES as usize];
/// Texels per run: fixed, so the caches (and so the rare tie between two triangles at exactly
/// one distance) do not depend on how rayon splits the work.
const RUN: usize = 4096;
/// The most triangles a sample's probes test one by one; with more within reach (dense
/// detail) they go down the BVH.
const AMONG_LIMIT: usize = 24;

/// The most triangles a neighbourhood holds; a triangle with more near it (a floor under a
/// whole level's furniture) has its samples probe the BVH.
const NEAR_LIMIT: usize = 128;
/// The most triangles a box query may return where the plane filter then thins them (most of
/// a box round a floor triangle lies below the floor).
const QUERY_LIMIT: usize = 4 * NEAR_LIMIT;
/// Fewest samples a triangle must have for its neighbourhood to be gathered: one box query
/// costs about as much as a few samples' probes, so finely tessellated geometry (more
/// triangles than texels) probes the BVH instead.
const MIN_SAMPLES: u32 = 8;
/// Samples a triangle must have for them to be grouped by tiles of 2^TILE_SHIFT texels square,
/// each tile with its own neighbourhood: a large triangle's box reaches everything along its
/// length (a floor under a room's furniture: crowded, or long lists every sample filters), a
/// tile's only what is near that part of it.
const SPLIT_SAMPLES: u32 = 64;
const TILE_SHIFT: u32 = 4;
/// Reach is widened this much (and by a few ULPs of the coordinates) where triangles are
/// gathered, so rounding never loses one the probes would meet.
const REACH_MARGIN: f32 = 1.01;

/// For each group of samples ([`Groups`]: a rasterised triangle's, or one tile's of a large
/// one), every triangle of the level a probe from one of its samples can reach — unless there
/// are more than [`NEAR_LIMIT`] (the group is crowded) or its triangle has fewer than
/// [`MIN_SAMPLES`] samples. A hit within reach lies within reach of its probe's origin, so its
/// triangle's box meets the box of the group's probe origins grown by the reach; and every
/// probe leaves into the half-space above its face, so where the samples share one face
/// normal, a triangle wholly below the lowest origin is out of reach too
/// ([`Occluders::retain_above`]).
struct Neighbourhoods {
    /// Groups `CHUNK·c ..` are chunk `c`'s: each chunk is gathered on its own, and kept as
    /// it was built (joining the lists into one would be a serial copy of all of them).
    chunks: Vec<Chunk>,
}

/// Groups gathered together ([`Neighbourhoods`]).
const CHUNK: usize = 1024;

/// One chunk's neighbourhoods; `f` counts from the chunk's first group.
#[derive(Clone, Default)]
struct Chunk {
    /// Group `f`'s neighbours are `list[start[f]..start[f + 1]]`.
    list: Vec<u32>,
    /// For each entry of `list`, its box and its top along the face normal its group's samples
    /// share ([`Occluders::reach_of`]): each sample's filter then costs a box test and a
    /// comparison per neighbour. It also says whether the triangle may show one of the
    /// group's samples a back face (not certain otherwise: [`Occluders::faces_all_of`] over the
    /// box of the group's probe origins); only those are looked at again, sample by sample.
    reach: Vec<Reach>,
    start: Vec<u32>,
    crowded: Vec<bool>,
    /// No triangle of the list can show a sample of the group a back face, or be reached at
    /// all ([`Occluders::below_all_of`]): every sample of the group is valid.
    clear: Vec<bool>,
    /// Group `f`'s BVH entry is `entries[entry_of[f]]` (none: `u32::MAX`). Groups whose
    /// samples may probe the BVH (crowded, too small to gather, or long lists) have one.
    entries: Vec<Entry>,
    entry_of: Vec<u32>,
}

impl Chunk {
    /// Empty every list, keeping its capacity. Destructured, so a field added later cannot be
    /// left holding the previous chunk's entries.
    fn clear_all(&mut self) {
        let Chunk {
            list,
            reach,
            start,
            crowded,
            clear,
            entries,
            entry_of,
        } = self;
        list.clear();
        reach.clear();
        start.clear();
        crowded.clear();
        clear.clear();
        entries.clear();
        entry_of.clear();
    }
}

/// What gathering made of one group: a list (in the caller's buffer, with each triangle's
/// "may show a back face" in the second) and whether the group is clear, or none (crowded, or
/// too small to be worth a query); either way perhaps an entry for its BVH probes.
enum Gather {
    List { entry: Option<Entry>, clear: bool },
    Crowded(Option<Entry>),
}

/// Which neighbourhood each sample's probes use: its triangle's, or on a triangle with at least
/// [`SPLIT_SAMPLES`] samples its tile's (tiles of the triangle's texel box, from its corner).
struct Groups {
    of: Vec<u32>,
    /// Per group, how many samples its triangle has: what [`MIN_SAMPLES`] is weighed against
    /// (a tile on a large triangle's edge may hold a single sample, but its query is cheap).
    weight: Vec<u32>,
}

impl Groups {
    /// One group per triangle (`triangles[k]` is sample k's).
    #[cfg(test)]
    fn per_triangle(triangles: &[u32]) -> Self {
        let groups = triangles.iter().max().map_or(0, |&m| m as usize + 1);
        let mut weight = vec![0u32; groups];
        for &t in triangles {
            weight[t as usize] += 1;
        }
        Groups {
            of: triangles.to_vec(),
            weight,
        }
    }

    /// Triangles' samples, large triangles' split by tiles.
    fn tiled(samples: &[Sample], texels: &[Texel], triangles: &[u32]) -> Self {
        #[derive(Clone, Copy)]
        struct Extent {
            n: u32,
            lo: (u32, u32),
            hi: (u32, u32),
        }
        let faces = triangles.par_iter().max().map_or(0, |&m| m as usize + 1);
        let empty = Extent {
            n: 0,
            lo: (u32::MAX, u32::MAX),
            hi: (0, 0),
        };
        let ext = per_group(
            samples.len().min(triangles.len()),
            faces,
            empty,
            |ext, k| {
                let t = &texels[samples[k].texel as usize];
                let e = &mut ext[triangles[k] as usize];
                e.n += 1;
                e.lo = (e.lo.0.min(t.x), e.lo.1.min(t.y));
                e.hi = (e.hi.0.max(t.x), e.hi.1.max(t.y));
            },
            |e, o| {
                e.n += o.n;
                e.lo = (e.lo.0.min(o.lo.0), e.lo.1.min(o.lo.1));
                e.hi = (e.hi.0.max(o.hi.0), e.hi.1.max(o.hi.1));
            },
        );
        // Tile columns per triangle (0: not split) and its first group.
        let mut cols = vec![0u32; faces];
        let mut base = Vec::with_capacity(faces);
        let mut weight = Vec::with_capacity(faces);
        for (f, e) in ext.iter().enumerate() {
            base.push(weight.len() as u32);
            let tiles = if e.n >= SPLIT_SAMPLES {
                let c = ((e.hi.0 - e.lo.0) >> TILE_SHIFT) + 1;
                cols[f] = c;
                c * (((e.hi.1 - e.lo.1) >> TILE_SHIFT) + 1)
            } else {
                1
            };
            weight.extend(std::iter::repeat_n(e.n, tiles as usize));
        }
        let of = samples
            .par_iter()
            .zip(triangles)
            .map(|(s, &f)| {
                let (f, c) = (f as usize, cols[f as usize]);
                if c == 0 {
                    return base[f];
                }
                let t = &texels[s.texel as usize];
                let (tx, ty) = (
                    (t.x - ext[f].lo.0) >> TILE_SHIFT,
                    (t.y - ext[f].lo.1) >> TILE_SHIFT,
                );
                base[f] + ty * c + tx
            })
            .collect();
        Groups { of, weight }
    }
}

/// A per-group summary of `items` samples: `add(summaries, k)` adds sample k to its group's,
/// over contiguous parts of the samples in parallel (one array of `groups` summaries per
/// thread), then `merge` folds the parts together, group by group. `merge` must give what adding
/// the samples one by one gives, so the result does not depend on the split.
fn per_group<T: Copy + Send + Sync>(
    items: usize,
    groups: usize,
    empty: T,
    add: impl Fn(&mut [T], usize) + Sync,
    merge: impl Fn(&mut T, &T) + Sync,
) -> Vec<T> {
    let parts = rayon::current_num_threads().clamp(1, items.max(1));
    let per = items.div_ceil(parts).max(1);
    (0..parts)
        .into_par_iter()
        .map(|p| {
            let mut out = vec![empty; groups];
            for k in p * per..((p + 1) * per).min(items) {
                add(&mut out, k);
            }
            out
        })
        .reduce_with(|mut a, b| {
            a.par_iter_mut().zip(&b).for_each(|(x, y)| merge(x, y));
            a
        })
        .unwrap_or_else(|| vec![empty; groups])
}

/// What gathering knows of one group's samples: the box of their probe origins, how many,
/// and — where they all share one face normal `up` — the lowest origin along it: a probe can
/// only meet triangles with a vertex above that level.
#[derive(Clone, Copy)]
struct Gathered {
    lo: Vec3,
    hi: Vec3,
    n: u32,
    up: Option<Vec3>,
    level: f32,
    /// Does one of the samples screen its texel (probes of [`SCREEN_TEXELS`], not
    /// [`REACH_TEXELS`])? Only the first sample of a texel with several does.
    screens: bool,
}

impl Gathered {
    const EMPTY: Self = Gathered {
        lo: Vec3::INFINITY,
        hi: Vec3::NEG_INFINITY,
        n: 0,
        up: None,
        level: f32::INFINITY,
        screens: false,
    };

    /// `other`'s samples added: what adding them one by one gives (each field a minimum,
    /// maximum, sum or "or"; one shared normal only where both parts share it).
    fn merge(&mut self, other: &Self) {
        if other.n == 0 {
            return;
        }
        if self.n == 0 {
            *self = *other;
            return;
        }
        self.lo = self.lo.min(other.lo);
        self.hi = self.hi.max(other.hi);
        self.up = match (self.up, other.up) {
            (Some(a), Some(b)) if a == b => Some(a),
            _ => None,
        };
        self.level = self.level.min(other.level);
        self.screens |= other.screens;
        self.n += other.n;
    }

    fn add(&mut self, o: Vec3, ng: Vec3, screens: bool) {
        self.screens |= screens;
        self.lo = self.lo.min(o);
        self.hi = self.hi.max(o);
        self.up = match (self.n, self.up) {
            (0, _) => Some(ng),
            (_, Some(u)) if u == ng => Some(u),
            _ => None,
        };
        self.level = self.level.min(o.dot(ng));
        self.n += 1;
    }
}

impl Neighbourhoods {
    /// `None` where `all` has no box queries. A group's reach is `texel_size` times
    /// [`SCREEN_TEXELS`] where one of its samples screens its texel, else [`REACH_TEXELS`] (one
    /// sample per texel: no sample screens, and the queries are a third the size).
    fn gather(
        samples: &[Sample],
        texels: &[Texel],
        groups: &Groups,
        all: &Occluders,
        texel_size: f32,
        scene_scale: f32,
    ) -> Option<Self> {
        // (A group's weight is its triangle's sample count.)
        let heavy = || groups.weight.iter().any(|&w| w >= MIN_SAMPLES);
        if groups.of.len() != samples.len() || !may_gather(all, heavy) {
            return None;
        }
        let faces = groups.weight.len();
        let boxes = per_group(
            samples.len(),
            faces,
            Gathered::EMPTY,
            |boxes, k| {
                let s = &samples[k];
                let ng = Vec3::from(s.geo_normal);
                let o = offset_ray_origin(Vec3::from(s.position), ng, scene_scale);
                let t = &texels[s.texel as usize];
                boxes[groups.of[k] as usize].add(o, ng, t.count > 1 && t.first as usize == k);
            },
            Gathered::merge,
        );
        let chunks = boxes
            .par_chunks(CHUNK)
            .zip(groups.weight.par_chunks(CHUNK))
            // Each thread builds its chunks in one scratch chunk and keeps exact copies: the
            // lists grow by doubling only in the scratch, whose memory is reused chunk after
            // chunk, not in every chunk's fresh memory.
            .map_init(Default::default, |(out, backs, c), (boxes, weights)| {
                let c: &mut Chunk = c;
                c.clear_all();
                for (g, &weight) in boxes.iter().zip(weights) {
                    c.start.push(c.list.len() as u32);
                    let entry = match Self::group(g, weight, all, texel_size, out, backs) {
                        Gather::List { entry, clear } => {
                            c.list.extend_from_slice(out);
                            c.reach.extend(
                                (out.iter().zip(backs.iter()))
                                    .map(|(&t, &back)| all.reach_of(t, g.up, back)),
                            );
                            c.crowded.push(false);
                            c.clear.push(clear);
                            entry
                        }
                        Gather::Crowded(entry) => {
                            c.crowded.push(true);
                            c.clear.push(false);
                            entry
                        }
                    };
                    c.entry_of.push(match entry {
                        Some(e) => {
                            c.entries.push(e);
                            c.entries.len() as u32 - 1
                        }
                        None => u32::MAX,
                    });
                }
                c.start.push(c.list.len() as u32);
                c.clone() // each buffer allocated at its length
            })
            .collect();
        Some(Neighbourhoods { chunks })
    }

    /// One group's neighbours, left in `out`, unless it is crowded or too small to gather;
    /// with an entry for its BVH probes where some may take the BVH. `backs[k]`: may `out[k]`
    /// show one of the group's samples a back face?
    fn group(
        g: &Gathered,
        weight: u32,
        all: &Occluders,
        texel_size: f32,
        out: &mut Vec<u32>,
        backs: &mut Vec<bool>,
    ) -> Gather {
        let Gathered {
            lo,
            hi,
            n,
            up,
            level,
            screens,
        } = *g;
        out.clear();
        backs.clear();
        if n == 0 {
            return Gather::List {
                entry: None,
                clear: true,
            };
        }
        let ulps = lo.abs().max(hi.abs()).max_element() * (8.0 * f32::EPSILON);
        let reach = texel_size * if screens { SCREEN_TEXELS } else { REACH_TEXELS };
        let grow = Vec3::splat(reach * REACH_MARGIN + ulps);
        let (lo, hi) = (lo - grow, hi + grow);
        // Where the group's BVH probes start: far cheaper than a box query.
        let entry = || all.entry(lo, hi);
        if weight < MIN_SAMPLES {
            return Gather::Crowded(entry()); // a query would cost more than it saves
        }
        let limit = if up.is_some() {
            QUERY_LIMIT
        } else {
            NEAR_LIMIT
        };
        let fits = lo.is_finite() && hi.is_finite() && all.triangles_in_box(lo, hi, limit, out);
        if !fits {
            return Gather::Crowded(entry());
        }
        if let Some(up) = up {
            all.retain_above(up, level, out);
        }
        if out.len() > NEAR_LIMIT {
            return Gather::Crowded(entry());
        }
        // Which of them may show a sample a back face (the probe origins' own box, not grown).
        let (olo, ohi) = (g.lo, g.hi);
        backs.extend(out.iter().map(|&t| !all.faces_all_of(t, olo, ohi, reach)));
        let clear = (out.iter().zip(backs.iter())).all(|(&t, &back)| {
            !back || up.is_some_and(|u| all.below_all_of(t, u, olo, ohi, level))
        });
        // A sample may still find more than AMONG_LIMIT of them within its reach.
        let entry = if out.len() > AMONG_LIMIT {
            entry()
        } else {
            None
        };
        Gather::List { entry, clear }
    }

    fn of(&self, group: u32) -> Local<'_> {
        let c = &self.chunks[group as usize / CHUNK];
        let f = group as usize % CHUNK;
        let run = c.start[f] as usize..c.start[f + 1] as usize;
        Local {
            near: (!c.crowded[f]).then(|| (&c.list[run.clone()], &c.reach[run])),
            entry: c.entries.get(c.entry_of[f] as usize),
            clear: c.clear[f],
        }
    }
}

/// Drop invalid samples and the texels left without one; `all` holds every triangle of the
/// scene (a CPU layout; built with box queries it is faster), `texel_size` is a texel's width
/// in world units.
pub fn drop_invalid(
    samples: &mut Samples,
    all: &Occluders,
    texel_size: f32,
    scene_scale: f32,
) -> Dropped {
    let bad = invalid(samples, all, texel_size, scene_scale);
    close_up(samples, &bad)
}

/// Which samples are invalid (inside closed geometry), one flag per sample; takes (and drops)
/// `samples.triangles`, which only validity reads. Arguments as for [`drop_invalid`].
pub fn invalid(
    samples: &mut Samples,
    all: &Occluders,
    texel_size: f32,
    scene_scale: f32,
) -> Vec<bool> {
    let triangles = std::mem::take(&mut samples.triangles);
    if all.is_empty() || samples.samples.is_empty() {
        return vec![false; samples.samples.len()];
    }
    debug_assert!(
        samples
            .texels
            .windows(2)
            .all(|w| w[0].first + w[0].count == w[1].first),
        "a texel's samples follow the previous texel's"
    );
    // Groups only where neighbourhoods may be gathered ([`may_gather`], asked of the
    // triangles before the groups are built): on a finely tessellated level the groups' passes
    // over per-triangle arrays were a sixth of validity's time (622k triangles: 0.044–0.049 →
    // 0.039–0.041 s).
    let near = may_gather(all, || any_reaches(&triangles, MIN_SAMPLES))
        .then(|| {
            let groups = Groups::tiled(&samples.samples, &samples.texels, &triangles);
            let near = Neighbourhoods::gather(
                &samples.samples,
                &samples.texels,
                &groups,
                all,
                texel_size,
                scene_scale,
            );
            near.map(|n| (n, groups))
        })
        .flatten();
    drop(triangles);
    let near_of = |k: usize| {
        near.as_ref()
            .map_or(Local::default(), |(n, groups)| n.of(groups.of[k]))
    };
    // Each texel is screened from its first sample: if no probe meets anything within
    // SCREEN_TEXELS, no sample of the texel (all within a texel of it) can be within reach of
    // a back face, and its other samples need no closer look. Most of a level's samples stop
    // before any probe: nothing near their triangle rises above their face within reach.
    // Each run of texels writes its samples' flags straight into its slice of the answer (the
    // texels' samples follow one another), not into a list joined afterwards.
    let mut bad = vec![false; samples.samples.len()];
    let runs = (samples.texels.chunks(RUN)).map(|run| run.iter().map(|t| t.count as usize).sum());
    let slices = crate::parallel::split_lengths(&mut bad, runs);
    (samples.texels.par_chunks(RUN))
        .zip(slices)
        .for_each(|(run, out)| {
            let mut prober = Prober::new(all, texel_size, scene_scale);
            let mut out = out.iter_mut();
            let mut push = |b: bool| *out.next().expect("a flag per sample") = b;
            for t in run {
                let (first, count) = (t.first as usize, t.count as usize);
                let s0 = &samples.samples[first];
                if count == 1 {
                    // Nothing to screen for: the one sample's own probes (shorter) decide.
                    push(prober.inside(s0, near_of(first)));
                    continue;
                }
                let (near, first_inside) = prober.screen(s0, near_of(first));
                push(first_inside);
                for k in first + 1..first + count {
                    push(near && prober.inside(&samples.samples[k], near_of(k)));
                }
            }
        });
    bad
}

/// Can any neighbourhood be gathered? Only with box queries, and only with BVH entries to make
/// or some triangle of at least [`MIN_SAMPLES`] samples (`heavy`, asked only without entries):
/// otherwise every group would be "too small to gather, probe from the root"
/// ([`Neighbourhoods::group`]), which is what no neighbourhoods at all say. The one rule for
/// [`invalid`] (on the samples' triangles, before it builds groups) and for
/// [`Neighbourhoods::gather`] (on the groups' weights).
fn may_gather(all: &Occluders, heavy: impl FnOnce() -> bool) -> bool {
    all.has_box_queries() && (all.has_entries() || heavy())
}

/// Does some value occur at least `n` times (1 ≤ n ≤ 255) in `of`?
fn any_reaches(of: &[u32], n: u32) -> bool {
    let Some(&max) = of.iter().max() else {
        return false;
    };
    let mut count = vec![0u8; max as usize + 1];
    of.iter().any(|&t| {
        let c = &mut count[t as usize];
        *c += 1;
        u32::from(*c) >= n
    })
}

/// Drop the samples `bad` flags and the texels left without one, closing up in order (each
/// texel's `first` and each sample's `texel` renumbered).
pub fn close_up(samples: &mut Samples, bad: &[bool]) -> Dropped {
    debug_assert_eq!(bad.len(), samples.samples.len());
    let n_bad = bad.iter().filter(|b| **b).count();
    if n_bad == 0 {
        return Dropped::default();
    }
    // Close up in place: every sample and texel moves down or stays, so no second copy of
    // the samples (at 28 M samples a fresh one was 1.4 GB of pages to fault in and zero).
    let Samples {
        samples: ss,
        texels: ts,
        origins: os,
        ..
    } = samples;
    let traced = !os.is_empty();
    let texels = ts.len();
    let (mut ws, mut wt) = (0, 0);
    for i in 0..texels {
        let t = ts[i];
        let first = ws;
        for k in t.first as usize..(t.first + t.count) as usize {
            if !bad[k] {
                ss[ws] = Sample {
                    texel: wt as u32,
                    ..ss[k]
                };
                if traced {
                    os[ws] = os[k];
                }
                ws += 1;
            }
        }
        if ws > first {
            ts[wt] = Texel {
                first: first as u32,
                count: (ws - first) as u32,
                ..t
            };
            wt += 1;
        }
    }
    ss.truncate(ws);
    ts.truncate(wt);
    os.truncate(if traced { ws } else { 0 });
    Dropped {
        samples: n_bad as u64,
        texels: (texels - wt) as u64,
    }
}

#[cfg(test)]
mod validity_test {
    use super::*;

    #[test]
    fn probes_are_the_normal_and_three_at_70_degrees_120_apart() {
        for seed in [0u32, 1, 77, 123_456, u32::MAX] {
            let n = Vec3::new(0.3, -0.8, 0.52).normalize();
            let s = Sample {
                geo_normal: n.to_array(),
                normal: n.to_array(),
                seed,
                ..bytemuck::Zeroable::zeroed()
            };
            let d = probe_dirs(&s);
            assert_eq!(d[0], n);
            for k in 1..4 {
                assert!((d[k].length() - 1.0).abs() < 1e-6);
                assert!((d[k].dot(n) - 70f32.to_radians().cos()).abs() < 1e-5);
                let (a, b) = (
                    d[k] - n * d[k].dot(n),
                    d[k % 3 + 1] - n * d[k % 3 + 1].dot(n),
                );
                let cos = a.normalize().dot(b.normalize());
                assert!((cos - (-0.5)).abs() < 1e-5, "seed {seed}: {cos}");
            }
            // The first of the three starts at the sample's random turn.
            let (t, b) = orthonormal_basis(n);
            let (sp, cp) = sin_cos_turns(hash_to_unit(seed ^ 0x5EED_u32));
            let want = (t * cp + b * sp).normalize();
            let got = (d[1] - n * d[1].dot(n)).normalize();
            assert!(got.dot(want) > 1.0 - 1e-6, "seed {seed}");
        }
    }

    /// The probe BVH over [`cluttered_floor`]'s triangles, as a bake with many rays per
    /// triangle builds it (the wide layout, with box queries).
    fn floor_occluders(tris: &[[Vec3; 3]]) -> Occluders {
        Occluders::build_with_box_queries(
            tris,
            crate::bvh::Layout::Wide,
            crate::bvh::BuildQuality::Medium,
        )
    }

    /// A floor of 200 triangles under 150 small triangles at random places and tilts (some
    /// crossing the floor) over seven tenths of it, and samples on the floor grouped by cell.
    fn cluttered_floor() -> (Vec<[Vec3; 3]>, Vec<Sample>, Vec<u32>) {
        let mut r = crate::lights::unit_stream(7);
        let mut tris = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                let (x, z) = (i as f32 * 0.2 - 1.0, j as f32 * 0.2 - 1.0);
                let [a, b, c, d] = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.2), (0.0, 0.2)]
                    .map(|(dx, dz)| Vec3::new(x + dx, 0.0, z + dz));
                tris.push([a, c, b]); // wound to face +y
                tris.push([a, d, c]);
            }
        }
        // The clutter leaves the strip x > 0.4 bare.
        for _ in 0..150 {
            let c = Vec3::new(r() * 1.4 - 1.0, r() * 0.15 - 0.03, r() * 2.0 - 1.0);
            let mut v = || c + (Vec3::new(r(), r(), r()) - 0.5) * 0.12;
            tris.push([v(), v(), v()]);
        }
        let mut samples = Vec::new();
        let mut groups = Vec::new();
        for k in 0..4000u32 {
            let (x, z) = (r() * 1.9 - 0.95, r() * 1.9 - 0.95);
            let n = Vec3::Y;
            samples.push(Sample {
                position: [x, 0.0, z],
                normal: n.to_array(),
                geo_normal: n.to_array(),
                seed: k,
                ..bytemuck::Zeroable::zeroed()
            });
            // Cells of 0.25: neighbourhoods of a few triangles each.
            groups.push(((x + 1.0) * 4.0) as u32 * 8 + ((z + 1.0) * 4.0) as u32);
        }
        (tris, samples, groups)
    }

    /// The floor's samples as if all on one triangle, each in a texel of 1/32: (texels, the
    /// samples pointing at them, their triangle numbers).
    fn on_one_triangle(samples: &[Sample]) -> (Vec<Texel>, Vec<Sample>, Vec<u32>) {
        let texel = |s: &Sample| {
            let [x, _, z] = s.position;
            (((x + 1.0) * 32.0) as u32, ((z + 1.0) * 32.0) as u32)
        };
        let texels = samples
            .iter()
            .map(|s| Texel {
                x: texel(s).0,
                y: texel(s).1,
                ..Default::default()
            })
            .collect();
        let samples = samples
            .iter()
            .enumerate()
            .map(|(k, s)| Sample {
                texel: k as u32,
                ..*s
            })
            .collect();
        (texels, samples, vec![0; 4000])
    }

    #[test]
    fn a_large_triangle_is_split_into_tiles() {
        let (_, samples, _) = cluttered_floor();
        let (texels, samples, mut tri) = on_one_triangle(&samples);
        // The first 30 samples go to three small triangles (10 each), which stay whole.
        for (k, t) in tri.iter_mut().take(30).enumerate() {
            *t = 1 + k as u32 % 3;
        }
        let g = Groups::tiled(&samples, &texels, &tri);
        let xy = |k: usize| {
            let t = &texels[samples[k].texel as usize];
            (t.x, t.y)
        };
        // Tiles run from the large triangle's texel box corner.
        let lo = (30..samples.len())
            .map(xy)
            .fold((u32::MAX, u32::MAX), |a, t| (a.0.min(t.0), a.1.min(t.1)));
        let mut owner = std::collections::HashMap::new();
        for (k, &t) in tri.iter().enumerate() {
            let (weight, key) = if k < 30 {
                (10, (t, 0, 0))
            } else {
                let (x, y) = xy(k);
                (
                    3970,
                    (0, (x - lo.0) >> TILE_SHIFT, (y - lo.1) >> TILE_SHIFT),
                )
            };
            assert_eq!(g.weight[g.of[k] as usize], weight, "sample {k}");
            let owns = *owner.entry(g.of[k]).or_insert(key);
            assert_eq!(owns, key, "sample {k}: its group spans triangles or tiles");
        }
        // A group per small triangle and per tile: no two groups share one.
        let keys: std::collections::HashSet<_> = owner.values().collect();
        assert_eq!(keys.len(), owner.len());
        assert!(owner.len() >= 3 + 16, "{} groups", owner.len());
    }

    /// Sample k in texel k alone, or (`pairs`) texels of two samples, 2j and 2j + 1: then
    /// the even samples screen their texels. Only `first` and `count` are set.
    fn texel_runs(n: usize, pairs: bool) -> Vec<Texel> {
        (0..n)
            .map(|k| Texel {
                first: if pairs { k & !1 } else { k } as u32,
                count: if pairs { 2 } else { 1 },
                ..Default::default()
            })
            .collect()
    }

    /// A group's summary merged from parts is the one made sample by sample, wherever the
    /// samples are split: boxes, count, lowest level, screening, and the shared normal (kept
    /// only where every sample has it).
    #[test]
    fn gathering_in_parts_is_gathering_in_one() {
        let mut r = crate::lights::unit_stream(17);
        let key = |g: &Gathered| {
            (
                g.lo.to_array().map(f32::to_bits),
                g.hi.to_array().map(f32::to_bits),
                g.n,
                g.up.map(|u| u.to_array().map(f32::to_bits)),
                g.level.to_bits(),
                g.screens,
            )
        };
        let (mut shared, mut mixed) = (0, 0);
        for case in 0..2000 {
            let n = 1 + case % 9;
            let up = Vec3::new(r(), r(), r()).normalize();
            let samples: Vec<(Vec3, Vec3, bool)> = (0..n)
                .map(|_| {
                    let ng = if case % 3 == 0 && r() < 0.3 {
                        Vec3::Y
                    } else {
                        up
                    };
                    (Vec3::new(r(), r(), r()) * 4.0 - 2.0, ng, r() < 0.2)
                })
                .collect();
            let mut whole = Gathered::EMPTY;
            for &(o, ng, sc) in &samples {
                whole.add(o, ng, sc);
            }
            for cut in 0..=n {
                let (mut a, mut b) = (Gathered::EMPTY, Gathered::EMPTY);
                for &(o, ng, sc) in &samples[..cut] {
                    a.add(o, ng, sc);
                }
                for &(o, ng, sc) in &samples[cut..] {
                    b.add(o, ng, sc);
                }
                a.merge(&b);
                assert_eq!(key(&a), key(&whole), "case {case}, cut {cut}");
            }
            if whole.up.is_some() {
                shared += 1;
            } else {
                mixed += 1;
            }
        }
        assert!(shared > 500 && mixed > 100, "{shared} {mixed}");
        // And per_group over any number of threads is the one-by-one sum.
        let items: Vec<u32> = (0..10_000).map(|k| (k * 7919) % 37).collect();
        let sums = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                per_group(
                    items.len(),
                    37,
                    (0u32, u32::MAX),
                    |s, k| {
                        let g = &mut s[items[k] as usize];
                        *g = (g.0 + 1, g.1.min(k as u32));
                    },
                    |a, b| *a = (a.0 + b.0, a.1.min(b.1)),
                )
            })
        };
        let one = sums(1);
        assert_eq!(one.iter().map(|g| g.0).sum::<u32>(), 10_000);
        assert_eq!(one[0].1, 0);
        for t in [2, 3, 7] {
            assert_eq!(sums(t), one, "{t} threads");
        }
    }

    #[test]
    fn neighbourhood_probes_meet_what_bvh_probes_meet() {
        let (tris, samples, cells) = cluttered_floor();
        let all = floor_occluders(&tris);
        let (texel_size, scale) = (0.05, 3.0);
        // Neighbourhoods by cell, and by tile of one large triangle.
        let (texels, on_one, one) = on_one_triangle(&samples);
        let tiled = Groups::tiled(&on_one, &texels, &one);
        let by_cell = Groups::per_triangle(&cells);
        let samples: Vec<Sample> = (samples.iter().enumerate())
            .map(|(k, s)| Sample {
                texel: k as u32,
                ..*s
            })
            .collect();
        // And a group per sample: too small to gather, every probe walks the BVH from its
        // group's entry.
        let alone = Groups::per_triangle(&(0..samples.len() as u32).collect::<Vec<_>>());
        let (mut insides, mut clear, mut skipped) = (0, 0, 0);
        for (samples, groups, gathered) in [
            (&samples, &by_cell, true),
            (&on_one, &tiled, true),
            (&samples, &alone, false),
        ] {
            // One sample per texel (every probe reaches REACH_TEXELS, and so do the
            // neighbourhoods), and texels of two whose first sample probes SCREEN_TEXELS.
            for pairs in [false, true] {
                let runs = texel_runs(samples.len(), pairs);
                let near = Neighbourhoods::gather(samples, &runs, groups, &all, texel_size, scale)
                    .unwrap();
                let (mut hits, mut among, mut none, mut entered) = (0, 0, 0, 0);
                let (mut local, mut bvh) = (
                    Prober::new(&all, texel_size, scale),
                    Prober::new(&all, texel_size, scale),
                );
                for (k, (s, &g)) in samples.iter().zip(&groups.of).enumerate() {
                    let screens = pairs && k % 2 == 0;
                    let reach = texel_size * if screens { SCREEN_TEXELS } else { REACH_TEXELS };
                    let here = near.of(g);
                    let got = local.hits(s, here, reach, false);
                    let want = bvh.hits(s, Local::default(), reach, false);
                    let bits =
                        |h: [Option<(f32, bool)>; 4]| h.map(|h| h.map(|(t, b)| (t.to_bits(), b)));
                    assert_eq!(bits(got), bits(want), "sample {k} at {:?}", s.position);
                    hits += want.iter().flatten().count();
                    // What validity asks gets the same answer, probes skipped or not: from a
                    // clear group, or where no reachable triangle can show a back face.
                    if screens {
                        let (g, w) = (local.screen(s, here), bvh.screen(s, Local::default()));
                        assert_eq!(g.1, w.1, "sample {k}");
                        assert!(g.0 || !w.0, "sample {k}: near only where unsure");
                    } else {
                        let inside = bvh.inside(s, Local::default());
                        assert_eq!(local.inside(s, here), inside, "sample {k}");
                        insides += inside as usize;
                    }
                    if here.clear {
                        clear += 1;
                    } else if here.near.is_some()
                        && want.iter().flatten().count() > 0
                        && local.hits(s, here, reach, true).iter().all(Option::is_none)
                    {
                        skipped += 1;
                    }
                    let walked = if here.near.is_some() {
                        if local.reachable.is_empty() {
                            none += 1;
                        } else if local.reachable.len() <= AMONG_LIMIT {
                            among += 1;
                        }
                        local.reachable.len() > AMONG_LIMIT
                    } else {
                        true
                    };
                    if walked && here.entry.is_some() {
                        entered += 1;
                    }
                }
                // Every path was taken, and probes met things.
                assert!(hits > 200, "pairs {pairs}: {hits} hits");
                if gathered {
                    assert!(among > 500 && none > 300, "pairs {pairs}: {among} {none}");
                } else {
                    assert_eq!(entered, samples.len(), "pairs {pairs}");
                }
            }
        }
        // Some samples are inside, some groups clear, some probes skipped.
        assert!(insides > 100, "{insides} inside");
        assert!(
            clear > 1000 && skipped > 50,
            "{clear} clear, {skipped} skipped"
        );
    }

    /// A closed cube of half-side `h` at the origin, wound to face outwards.
    fn cube(h: f32) -> Vec<[Vec3; 3]> {
        let mut tris = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let n = Vec3::AXES[axis] * sign;
                let (u, v) = (Vec3::AXES[(axis + 1) % 3], Vec3::AXES[(axis + 2) % 3]);
                let c = |a: f32, b: f32| (n + u * a + v * b) * h;
                let q = [c(-1.0, -1.0), c(1.0, -1.0), c(1.0, 1.0), c(-1.0, 1.0)];
                for t in [[q[0], q[1], q[2]], [q[0], q[2], q[3]]] {
                    let out = (t[1] - t[0]).cross(t[2] - t[0]).dot(n) > 0.0;
                    tris.push(if out { t } else { [t[0], t[2], t[1]] });
                }
            }
        }
        tris
    }

    #[test]
    fn dropping_closes_up_samples_texels_and_origins_in_order() {
        use crate::raster::Origin;
        // A floor row of texels, two samples each, through a cube of half-side 0.15 that
        // stands in it: samples with |x| < 0.15 are inside (every probe from them reaches a
        // wall within 0.2, the probe reach at texel size 0.1).
        let all = Occluders::build(
            &cube(0.15),
            crate::bvh::Layout::Binary,
            crate::bvh::BuildQuality::Medium,
        );
        let (mut samples, mut texels, mut origins) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..25u32 {
            let first = samples.len() as u32;
            for x in [
                -0.6 + 0.05 * k as f32 + 0.024,
                -0.6 + 0.05 * k as f32 + 0.054,
            ] {
                origins.push(Origin {
                    instance: 0,
                    face: samples.len() as u32,
                    bary: [x, 0.0, 0.0],
                });
                samples.push(Sample {
                    position: [x, 0.0, 0.0],
                    normal: [0.0, 1.0, 0.0],
                    geo_normal: [0.0, 1.0, 0.0],
                    seed: samples.len() as u32,
                    texel: k,
                    ..bytemuck::Zeroable::zeroed()
                });
            }
            texels.push(Texel {
                page: 0,
                x: k,
                y: 0,
                first,
                count: 2,
            });
        }
        let inside = |x: f32| x.abs() < 0.15;
        let want: Vec<u32> = (0..samples.len() as u32)
            .filter(|&i| !inside(samples[i as usize].position[0]))
            .collect();
        let before = samples.clone();
        let mut all_samples = Samples {
            samples,
            texels,
            origins,
            triangles: Vec::new(),
        };
        let dropped = drop_invalid(&mut all_samples, &all, 0.1, 1.0);
        let Samples {
            samples,
            texels,
            origins,
            ..
        } = &all_samples;
        // The kept samples are exactly the outside ones, in order, each with its own origin.
        let kept: Vec<u32> = origins.iter().map(|o| o.face).collect();
        assert_eq!(kept, want);
        assert_eq!(samples.len(), want.len());
        for (s, &i) in samples.iter().zip(&want) {
            let b = before[i as usize];
            assert_eq!((s.position, s.seed), (b.position, b.seed));
        }
        // Texels: consecutive runs, each sample naming its own texel; wholly inside ones gone,
        // the two straddling a wall (x -0.176 | -0.146 and 0.124 | 0.154) keep one sample.
        let mut next = 0;
        for (ti, t) in texels.iter().enumerate() {
            assert_eq!(t.first, next);
            assert!(t.count > 0);
            for s in &samples[t.first as usize..(t.first + t.count) as usize] {
                assert_eq!(s.texel as usize, ti);
            }
            next += t.count;
        }
        assert_eq!(next as usize, samples.len());
        assert_eq!(texels.iter().filter(|t| t.count == 1).count(), 2);
        let gone_texels = (0..25)
            .filter(|&k| {
                let x = -0.6 + 0.05 * k as f32;
                inside(x + 0.024) && inside(x + 0.054)
            })
            .count();
        assert!(gone_texels > 3);
        assert_eq!(texels.len(), 25 - gone_texels);
        assert_eq!(
            dropped,
            Dropped {
                samples: (50 - want.len()) as u64,
                texels: gone_texels as u64
            }
        );
    }

    #[test]
    fn a_crowded_neighbourhood_falls_back_to_the_bvh() {
        let (tris, samples, _) = cluttered_floor();
        let all = floor_occluders(&tris);
        // One group for the whole floor: more than NEAR_LIMIT triangles near it.
        let one = vec![0; samples.len()];
        let one = Groups::per_triangle(&one);
        let runs = texel_runs(samples.len(), false);
        let near = Neighbourhoods::gather(&samples, &runs, &one, &all, 0.05, 3.0).unwrap();
        assert!(near.of(0).near.is_none());
        // Its probes walk the BVH from an entry for the floor's box.
        assert!(near.of(0).entry.is_some());
        // Without box queries there are no neighbourhoods at all.
        let plain = Occluders::build(
            &tris,
            crate::bvh::Layout::Wide,
            crate::bvh::BuildQuality::Medium,
        );
        assert!(Neighbourhoods::gather(&samples, &runs, &one, &plain, 0.05, 3.0).is_none());
    }

    #[test]
    fn fine_geometry_without_entries_gathers_no_neighbourhoods() {
        let (tris, samples, _) = cluttered_floor();
        let runs = texel_runs(samples.len(), false);
        // A triangle per sample: every group lighter than MIN_SAMPLES.
        let fine = Groups::per_triangle(&(0..samples.len() as u32).collect::<Vec<_>>());
        let binary = Occluders::build_with_box_queries(
            &tris,
            crate::bvh::Layout::Binary,
            crate::bvh::BuildQuality::Medium,
        );
        assert!(Neighbourhoods::gather(&samples, &runs, &fine, &binary, 0.05, 3.0).is_none());
        // What the skipped pass would have said of each group: no neighbourhood, no entry —
        // the same as none gathered.
        let (mut out, mut backs) = (Vec::new(), Vec::new());
        for s in &samples {
            let mut g = Gathered::EMPTY;
            g.add(Vec3::from(s.position), Vec3::Y, false);
            let r = Neighbourhoods::group(&g, 1, &binary, 0.05, &mut out, &mut backs);
            assert!(matches!(r, Gather::Crowded(None)));
        }
        // The same groups on the wide layout still get their entries.
        let wide = floor_occluders(&tris);
        let near = Neighbourhoods::gather(&samples, &runs, &fine, &wide, 0.05, 3.0).unwrap();
        assert!((0..samples.len() as u32).all(|g| near.of(g).entry.is_some()));
        // And heavy groups on the binary layout still get their neighbourhoods.
        let one = Groups::per_triangle(&vec![0; samples.len()]);
        assert!(Neighbourhoods::gather(&samples, &runs, &one, &binary, 0.05, 3.0).is_some());
        // `invalid` skips the groups on the same test gather's shortcut makes.
        let per_sample: Vec<u32> = (0..samples.len() as u32).collect();
        assert!(!any_reaches(&per_sample, MIN_SAMPLES));
        assert!(any_reaches(&vec![0; samples.len()], MIN_SAMPLES));
    }

    #[test]
    fn any_reaches_counts_each_value() {
        assert!(!any_reaches(&[], 1));
        assert!(any_reaches(&[7], 1));
        assert!(any_reaches(&[3, 1, 3, 0, 3], 3));
        assert!(!any_reaches(&[3, 1, 3, 0, 1], 3));
        // Counts far past n do not wrap.
        assert!(any_reaches(&vec![2; 1000], 255));
        assert!(!any_reaches(&(0..1000).collect::<Vec<u32>>(), 2));
    }
}
