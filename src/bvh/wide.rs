//! An 8-wide BVH for CPU traversal: obvhs's binary tree (PLOC and reinsertion) collapsed so that
//! each node holds its eight children's boxes side by side, in two halves of four that a ray
//! tests in two independent passes of 4-lane SIMD (Dammertz et al., "Shallow Bounding Volume
//! Hierarchies for Fast SIMD Ray Tracing of Incoherent Rays", EGSR 2008; Wald et al., "Getting
//! Rid of Packets", RT 2008). Eight lanes halve the levels a ray descends against four (the
//! loads and branches of a descent, not the box arithmetic, are what a shadow ray waits on), and
//! 4-lane SSE2 keeps one code path, the same on every x86-64 machine and in bit-identical
//! arithmetic, with no runtime dispatch. Lanes fill from 0, so a node of at most four children
//! skips its upper half.
//!
//! The collapse is one pass over the binary tree (after counting each subtree's triangles):
//! each node takes its two children, then opens
//! the inner child of largest surface area until it has eight; a subtree of at most
//! [`LEAF_MAX`] triangles becomes one leaf. Triangles are renumbered in the order the leaves are
//! made, so a leaf is a contiguous run. Boxes stay plain f32, so the test needs no
//! dequantisation. The slab test is Ize's robust one ("Robust BVH Ray Traversal", JCGT 2013):
//! exit distances are widened by 1 + 2γ₃ so rounding never culls a box the ray meets; the
//! watertight triangle test then decides.

use super::WatertightRay;
use super::triangle::intersect_lanes;
use glam::{Vec3A, Vec4};
use obvhs::{bvh2::Bvh2, triangle::Triangle};

/// An unused lane.
const NONE: u32 = u32::MAX;
/// Subtrees of at most this many triangles are one leaf.
const LEAF_MAX: u32 = 4;
/// Children per node: two halves of four lanes, each tested in one pass of 4-lane SIMD.
const W: usize = 8;

/// Eight children: their boxes (per half of four lanes, each axis's four minima, then maxima),
/// and per lane an inner node (`count` 0, `child` its index), a leaf (`count` triangles, `child`
/// its [`Leaf`]) or nothing (`count` [`NONE`]; its box is all +∞, which no ray meets). Used
/// lanes come first.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Node {
    /// `b[h][0]` the minima, `b[h][1]` the maxima, per axis, of lanes 4h..4h + 4.
    b: [[[Vec4; 3]; 2]; 2],
    child: [u32; W],
    count: [u32; W],
}

const EMPTY_NODE: Node = Node {
    b: [[[Vec4::INFINITY; 3]; 2]; 2],
    child: [NONE; W],
    count: [NONE; W],
};

impl Node {
    #[inline(always)]
    fn bound(&self, side: usize, axis: usize, lane: usize) -> f32 {
        self.b[lane / 4][side][axis][lane % 4]
    }
    #[inline(always)]
    fn set_bound(&mut self, side: usize, axis: usize, lane: usize, v: f32) {
        self.b[lane / 4][side][axis][lane % 4] = v;
    }
    /// The lanes whose box meets the box `[lo, hi]` (each axis's bound splatted), bit k for
    /// lane k. An unused lane's box is +∞ and meets nothing.
    #[inline(always)]
    fn meets(&self, lo: &[Vec4; 3], hi: &[Vec4; 3]) -> u32 {
        let mut m = 0xFF;
        for axis in 0..3 {
            for h in 0..2 {
                m &= (self.b[h][0][axis].cmple(hi[axis]).bitmask()
                    & self.b[h][1][axis].cmpge(lo[axis]).bitmask())
                    << (4 * h)
                    | 0xF << (4 - 4 * h);
            }
        }
        m
    }

    /// Lanes whose count is 0 (inner nodes), bit k for lane k: counts read as f32 bits, where 0
    /// is +0.0, 1..=4 are subnormals (not zero: nothing here flushes them) and NONE a NaN.
    #[inline(always)]
    fn inner_mask(&self) -> u32 {
        let c = self.count.map(f32::from_bits);
        let lo = Vec4::new(c[0], c[1], c[2], c[3])
            .cmpeq(Vec4::ZERO)
            .bitmask();
        let hi = Vec4::new(c[4], c[5], c[6], c[7])
            .cmpeq(Vec4::ZERO)
            .bitmask();
        lo | hi << 4
    }
}

/// 1 + 2γ₃, γₙ = nu / (1 − nu), u = 2⁻²⁴ (Ize 2013, with Pharr et al.'s γ bounds).
const ROBUST: f32 = 1.0 + 2.0 * (3.0 * f32::EPSILON * 0.5) / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// A node test's entry distances (two halves of four lanes) lane by lane.
#[inline(always)]
fn lane_distances(d: [Vec4; 2]) -> [f32; W] {
    let (d0, d1) = (d[0].to_array(), d[1].to_array());
    [d0[0], d0[1], d0[2], d0[3], d1[0], d1[1], d1[2], d1[3]]
}

/// The lanes of `mask` with their `key`, least key first (ties in lane order): the first
/// `k` entries of the array, `k` returned beside it.
#[inline(always)]
fn nearest_first(mut mask: u32, key: impl Fn(usize) -> f32) -> ([(f32, usize); W], usize) {
    let mut order = [(0f32, 0usize); W];
    let mut k = 0;
    while mask != 0 {
        let lane = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        let key = key(lane);
        let mut j = k;
        while j > 0 && order[j - 1].0 > key {
            order[j] = order[j - 1];
            j -= 1;
        }
        order[j] = (key, lane);
        k += 1;
    }
    (order, k)
}

/// A leaf's triangles side by side, so one ray tests all of them in one pass of SIMD
/// arithmetic ([`LeafRay`]): `v[k][axis]` holds, lane by lane, vertex k's coordinate along
/// `axis`. A leaf of fewer than four repeats its last triangle in the spare lanes: a repeat can
/// only tie with the lane it copies, and ties go to the lowest lane, so no lane mask is needed.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
struct Leaf {
    v: [[Vec4; 3]; 3],
    /// Its first triangle (they are a run of `count`).
    first: u32,
    count: u32,
}

/// Where the closest-hit walk of short rays in one small region starts ([`Wide::entry`]): up to
/// [`ENTRY_LANES`] lanes from deep in the tree, so the rays skip the levels above the region,
/// which every one of them would otherwise test its way down. About half a node (144 bytes):
/// validity keeps one per group of samples, up to one per triangle of a level, and eight lanes'
/// worth peaked 0.05–0.09 GB higher at 1 M triangles (measured).
#[derive(Clone, Copy, Debug)]
pub struct Entry {
    b: [[Vec4; 3]; 2],
    child: [u32; ENTRY_LANES],
    count: [u32; ENTRY_LANES],
    /// More of the root's lanes meet the box than an entry holds: walk from the root.
    root: bool,
}

/// Lanes of an [`Entry`].
const ENTRY_LANES: usize = 4;

impl Entry {
    /// The entry as a node to start a walk from: its lanes in the lower half, the upper half
    /// empty (and so skipped).
    #[inline(always)]
    fn as_node(&self) -> Node {
        let mut n = EMPTY_NODE;
        n.b[0] = self.b;
        n.child[..ENTRY_LANES].copy_from_slice(&self.child);
        n.count[..ENTRY_LANES].copy_from_slice(&self.count);
        n
    }
}

/// The 8-wide tree; node 0 is the root.
pub struct Wide {
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
}

/// A ray prepared for box tests: origin and inverse direction splatted per axis, and per axis
/// which bound it enters by (the minimum where the direction is positive).
struct BoxRay {
    o: [Vec4; 3],
    inv: [Vec4; 3],
    near: [usize; 3],
}

impl BoxRay {
    /// `dir` must have no negative zeros. A zero component's inverse is +∞: the slab distances
    /// are then ±∞, and 0·∞ (NaN) happens only for an origin exactly on a box face along that
    /// axis — which the boxes' widening ([`Wide::fill`]) puts where no triangle is, so whatever
    /// the lane answers is right.
    #[inline(always)]
    fn new(o: Vec3A, dir: Vec3A) -> Self {
        let inv = [1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z];
        BoxRay {
            o: [Vec4::splat(o.x), Vec4::splat(o.y), Vec4::splat(o.z)],
            inv: inv.map(Vec4::splat),
            near: inv.map(|i| (i < 0.0) as usize),
        }
    }

    /// Which of the node's boxes the segment (0, tmax) meets (bit k for lane k), and each lane's
    /// entry distance (per half; the upper half's +∞ when it is empty).
    #[inline(always)]
    fn test(&self, n: &Node, tmax: f32) -> (u32, [Vec4; 2]) {
        let (m0, n0) = self.test4(&n.b[0], tmax);
        // Lanes fill in order: an empty lane 4 means an empty upper half.
        if n.count[4] == NONE {
            return (m0, [n0, Vec4::INFINITY]);
        }
        let (m1, n1) = self.test4(&n.b[1], tmax);
        (m0 | m1 << 4, [n0, n1])
    }

    /// One half of [`test`](Self::test): four lanes.
    #[inline(always)]
    fn test4(&self, n: &[[Vec4; 3]; 2], tmax: f32) -> (u32, Vec4) {
        let [nx, ny, nz] = self.near;
        let t0x = (n[nx][0] - self.o[0]) * self.inv[0];
        let t1x = (n[1 - nx][0] - self.o[0]) * self.inv[0];
        let t0y = (n[ny][1] - self.o[1]) * self.inv[1];
        let t1y = (n[1 - ny][1] - self.o[1]) * self.inv[1];
        let t0z = (n[nz][2] - self.o[2]) * self.inv[2];
        let t1z = (n[1 - nz][2] - self.o[2]) * self.inv[2];
        let near = t0x.max(t0y).max(t0z).max(Vec4::ZERO);
        let far = (t1x.min(t1y).min(t1z) * ROBUST).min(Vec4::splat(tmax));
        (near.cmple(far).bitmask(), near)
    }
}

/// A ray prepared for leaf tests: the watertight test's origin, shear rows and `tmax`, each
/// component splatted over four lanes.
struct LeafRay {
    o: [Vec4; 3],
    /// `rows[r][axis]`: row_x, row_y, row_z of [`WatertightRay`].
    rows: [[Vec4; 3]; 3],
    tmax: Vec4,
}

impl LeafRay {
    #[inline(always)]
    fn new(wr: &WatertightRay) -> Self {
        let splat = |v: Vec3A| [Vec4::splat(v.x), Vec4::splat(v.y), Vec4::splat(v.z)];
        LeafRay {
            o: splat(wr.origin),
            rows: [splat(wr.row_x), splat(wr.row_y), splat(wr.row_z)],
            tmax: Vec4::splat(wr.tmax),
        }
    }

    /// Each lane's distance along the ray, ∞ for a miss: [`WatertightRay::intersect`] step for
    /// step, four triangles at once — the same operations in the same order (glam's `dot` adds
    /// x and y, then z), so every lane is that function's answer bit for bit.
    #[inline(always)]
    fn distances(&self, l: &Leaf) -> Vec4 {
        let rel = |k: usize| {
            let v = &l.v[k];
            [v[0] - self.o[0], v[1] - self.o[1], v[2] - self.o[2]]
        };
        let p = [rel(0), rel(1), rel(2)];
        let dot = |p: &[Vec4; 3], r: &[Vec4; 3]| p[0] * r[0] + p[1] * r[1] + p[2] * r[2];
        let [rx, ry, rz] = &self.rows;
        intersect_lanes(
            p.each_ref().map(|p| dot(p, rx)),
            p.each_ref().map(|p| dot(p, ry)),
            || p.each_ref().map(|p| dot(p, rz)),
            self.tmax,
        )
    }

    /// The nearest of the leaf's triangles this ray meets short of `bound`: distance and index.
    /// Lanes at or beyond the bound (and NaNs) drop out; the lowest lane at the least distance
    /// is the one a triangle-by-triangle loop would keep.
    #[inline(always)]
    fn nearest(&self, l: &Leaf, bound: f32) -> Option<(f32, u32)> {
        let d = self.distances(l);
        let d = Vec4::select(d.cmplt(Vec4::splat(bound)), d, Vec4::INFINITY);
        let least = d.min_element();
        (least < bound).then(|| {
            let lane = d.cmpeq(Vec4::splat(least)).bitmask().trailing_zeros();
            (least, l.first + lane)
        })
    }
}

/// The traversal stack: on the call stack while the tree is shallow enough, spilling to the
/// heap for a degenerate tree that is not. Left uninitialised: no slot is read before `push`
/// writes it, and zeroing 64 entries per ray is work the walk does not need.
struct Stack<T: Copy> {
    inline: [std::mem::MaybeUninit<T>; 64],
    len: usize,
    spill: Vec<T>,
}

impl<T: Copy> Stack<T> {
    #[inline(always)]
    fn new() -> Self {
        Stack {
            inline: [const { std::mem::MaybeUninit::uninit() }; 64],
            len: 0,
            spill: Vec::new(),
        }
    }

    #[inline(always)]
    fn push(&mut self, v: T) {
        if self.len < 64 {
            self.inline[self.len].write(v);
            self.len += 1;
        } else {
            self.spill.push(v);
        }
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<T> {
        if !self.spill.is_empty() {
            return self.spill.pop();
        }
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        // SAFETY: slots below `len` were written by `push`.
        Some(unsafe { self.inline[self.len].assume_init() })
    }
}

impl Wide {
    /// Inner nodes plus leaves.
    pub fn node_count(&self) -> usize {
        self.nodes.len() + self.leaves.len()
    }

    /// Collapse `bvh`, built over `tris`; also returns the new triangle order: entry k is the
    /// binary tree's primitive slot that becomes triangle k (the leaves hold their copies).
    pub fn collapse(bvh: &Bvh2, tris: &[Triangle]) -> (Self, Vec<u32>) {
        let (mut wide, order) = Self::collapse_nodes(bvh);
        wide.pack(|k| {
            let t = &tris[bvh.primitive_indices[order[k] as usize] as usize];
            [t.v0, t.v1, t.v2]
        });
        (wide, order)
    }

    /// The nodes and leaf runs of [`collapse`](Self::collapse); the leaves' triangles unset.
    fn collapse_nodes(bvh: &Bvh2) -> (Self, Vec<u32>) {
        let src = &bvh.nodes;
        // Reserved once (grown, they were copied over and over): each 8-wide node stands for at
        // least one inner binary node, each leaf for at least one binary leaf, and a binary
        // tree of n nodes has (n − 1) / 2 inner ones.
        let mut nodes = Vec::with_capacity(src.len() / 2 + 1);
        nodes.push(EMPTY_NODE);
        let mut leaves = Vec::with_capacity(src.len() / 2 + 1);
        let mut order = Vec::with_capacity(bvh.primitive_indices.len());
        if src.is_empty() {
            return (Wide { nodes, leaves }, order);
        }
        // Triangles under each binary node: children before parents, in a reversed preorder
        // (reinsertion leaves no index order to rely on).
        let mut pre = Vec::with_capacity(src.len());
        let mut todo = vec![0u32];
        while let Some(n) = todo.pop() {
            pre.push(n);
            let s = &src[n as usize];
            if s.prim_count == 0 {
                todo.push(s.first_index);
                todo.push(s.first_index + 1);
            }
        }
        let mut under = vec![0u32; src.len()];
        for &n in pre.iter().rev() {
            let s = &src[n as usize];
            under[n as usize] = if s.prim_count > 0 {
                s.prim_count
            } else {
                under[s.first_index as usize] + under[s.first_index as usize + 1]
            };
        }
        // A leaf lane for binary subtree `c` (at most LEAF_MAX triangles, or one binary leaf):
        // its triangles appended to `order`, left to right; (its Leaf, their count).
        let leaf = |c: u32, order: &mut Vec<u32>, leaves: &mut Vec<Leaf>| -> (u32, u32) {
            let start = order.len() as u32;
            // Never more entries than the subtree has leaves.
            let mut todo = [c; LEAF_MAX as usize];
            let mut top = 1;
            while top > 0 {
                top -= 1;
                let s = &src[todo[top] as usize];
                if s.prim_count > 0 {
                    order.extend(s.first_index..s.first_index + s.prim_count);
                } else {
                    todo[top] = s.first_index + 1;
                    todo[top + 1] = s.first_index;
                    top += 2;
                }
            }
            let count = order.len() as u32 - start;
            leaves.push(Leaf {
                v: [[Vec4::ZERO; 3]; 3],
                first: start,
                count,
            });
            (leaves.len() as u32 - 1, count)
        };
        let opens = |c: u32| under[c as usize] > LEAF_MAX && src[c as usize].prim_count == 0;
        if !opens(0) {
            let (at, count) = leaf(0, &mut order, &mut leaves);
            Self::fill(&mut nodes[0], 0, src[0].aabb, count, at);
            return (Wide { nodes, leaves }, order);
        }
        // (binary node, the 8-wide node its children fill), depth first.
        let mut work = vec![(0u32, 0u32)];
        while let Some((at, dst)) = work.pop() {
            let first = src[at as usize].first_index;
            let mut kids = [NONE; W];
            kids[0] = first;
            kids[1] = first + 1;
            let mut n = 2;
            while n < W {
                // Open the inner child of largest area (the first of equals).
                let mut best: Option<usize> = None;
                for (k, &c) in kids[..n].iter().enumerate() {
                    if opens(c)
                        && best.is_none_or(|b| {
                            src[c as usize].aabb.half_area()
                                > src[kids[b] as usize].aabb.half_area()
                        })
                    {
                        best = Some(k);
                    }
                }
                let Some(b) = best else { break };
                let f = src[kids[b] as usize].first_index;
                kids[b] = f;
                kids[n] = f + 1;
                n += 1;
            }
            // Inner children are pushed in reverse so they are numbered and filled in order.
            let mut inner = [(0u32, 0u32); W];
            let mut m = 0;
            for (lane, &c) in kids[..n].iter().enumerate() {
                if opens(c) {
                    let idx = nodes.len() as u32;
                    nodes.push(EMPTY_NODE);
                    Self::fill(&mut nodes[dst as usize], lane, src[c as usize].aabb, 0, idx);
                    inner[m] = (c, idx);
                    m += 1;
                } else {
                    let (at, count) = leaf(c, &mut order, &mut leaves);
                    Self::fill(
                        &mut nodes[dst as usize],
                        lane,
                        src[c as usize].aabb,
                        count,
                        at,
                    );
                }
            }
            work.extend(inner[..m].iter().rev());
        }
        (Wide { nodes, leaves }, order)
    }

    /// Copy the triangles into the leaves: `tri(k)` is triangle k of the new order (a leaf's
    /// `first` counts in it).
    fn pack(&mut self, tri: impl Fn(usize) -> [Vec3A; 3] + Sync) {
        use rayon::prelude::*;
        self.leaves.par_iter_mut().for_each(|l| {
            let first = l.first as usize;
            for lane in 0..4 {
                let t = tri(first + lane.min(l.count as usize - 1));
                for (k, v) in t.iter().enumerate() {
                    for axis in 0..3 {
                        l.v[k][axis][lane] = v[axis];
                    }
                }
            }
        });
    }

    /// Lane `lane` of `n`: box `b` widened each way by an ULP (at least 2⁻¹⁰⁰), so a ray with
    /// a zero direction component starting exactly in the plane of one of the box's faces (along
    /// an axis-aligned wall) is strictly inside that slab: its distance to the face is then
    /// (gap)·∞ = ∞, not 0·∞. A subnormal component (inverse ∞ too) drifts less than 2⁻¹⁰⁰
    /// over any ray in occlusion space. Nothing the widening adds can be met.
    fn fill(n: &mut Node, lane: usize, b: obvhs::aabb::Aabb, count: u32, child: u32) {
        const TINY: f32 = 7.888_609e-31; // 2^-100
        for axis in 0..3 {
            let (lo, hi) = (b.min[axis], b.max[axis]);
            n.set_bound(0, axis, lane, lo.next_down().min(lo - TINY));
            n.set_bound(1, axis, lane, hi.next_up().max(hi + TINY));
        }
        n.count[lane] = count;
        n.child[lane] = child;
    }

    /// A triangle that blocks `wr`'s segment (0, tmax), if any; `dir` is its direction with no
    /// negative zeros (the box test picks planes by sign). Any blocker ends the walk, so the
    /// order is for speed alone: a node's leaves first (the lowest triangle of a leaf that
    /// blocks), then its highest inner lane directly, the others onto the stack (measured on
    /// zdm2's shadow rays against a walk that pushed every inner lane: 5.8 → 6.0 M rays/s on one
    /// thread at four lanes; sorting lanes by entry distance, near or far first, lost 10 %).
    #[inline]
    pub fn occluded(&self, wr: &WatertightRay, dir: Vec3A) -> Option<u32> {
        let ray = BoxRay::new(wr.origin, dir);
        let leaf_ray = LeafRay::new(wr);
        let mut stack: Stack<u32> = Stack::new();
        let mut at = 0u32;
        loop {
            let n = &self.nodes[at as usize];
            let (mask, _) = ray.test(n, wr.tmax);
            let inner = n.inner_mask();
            let mut leaves = mask & !inner;
            while leaves != 0 {
                let lane = leaves.trailing_zeros() as usize;
                leaves &= leaves - 1;
                let l = &self.leaves[n.child[lane] as usize];
                let hits = leaf_ray.distances(l).cmplt(leaf_ray.tmax).bitmask();
                if hits != 0 {
                    return Some(l.first + hits.trailing_zeros());
                }
            }
            let mut down = mask & inner;
            if down != 0 {
                let last = 31 - down.leading_zeros();
                at = n.child[last as usize];
                down &= !(1 << last);
                while down != 0 {
                    stack.push(n.child[down.trailing_zeros() as usize]);
                    down &= down - 1;
                }
                continue;
            }
            match stack.pop() {
                Some(next) => at = next,
                None => return None,
            }
        }
    }

    /// The nearest triangle in (0, bound) along `wr` (`bound` at most its tmax; `dir` as for
    /// [`occluded`](Self::occluded)): distance and index. Children are walked nearest box first;
    /// between triangles at exactly one distance the first met wins.
    #[inline]
    pub fn closest(&self, wr: &WatertightRay, dir: Vec3A, bound: f32) -> Option<(f32, u32)> {
        self.closest_from(&self.nodes[0], wr, dir, bound)
    }

    /// An [`Entry`] for segments that lie in the box `[lo, hi]`: starting from the root's lanes
    /// that meet the box, a lane holding an inner node is replaced by that node's lanes that
    /// meet it — largest box first — while at most [`ENTRY_LANES`] lanes remain. Every
    /// triangle whose box meets `[lo, hi]` lies under one of them (a node's box holds its
    /// subtree's), so a segment inside the box meets nothing the entry's lanes do not lead to.
    /// A lane whose node has no lane meeting the box is dropped when opened; a box that meets
    /// nothing gets an empty entry.
    pub fn entry(&self, lo: Vec3A, hi: Vec3A) -> Entry {
        let (lo4, hi4) = (
            lo.to_array().map(Vec4::splat),
            hi.to_array().map(Vec4::splat),
        );
        let meets = |n: &Node| n.meets(&lo4, &hi4);
        // The frontier: (node, lane) pairs, with each inner lane's area and its node's lanes
        // that meet the box (none: the lane goes when opened).
        #[derive(Clone, Copy, Default)]
        struct Lane {
            node: u32,
            lane: u32,
            opens: bool,
            area: f32,
            inner: u32,
        }
        let lane_at = |node: u32, lane: u32| {
            let n = &self.nodes[node as usize];
            let l = lane as usize;
            if n.count[l] != 0 {
                return Lane {
                    node,
                    lane,
                    ..Default::default()
                };
            }
            let e = [0, 1, 2].map(|a| n.bound(1, a, l) - n.bound(0, a, l));
            Lane {
                node,
                lane,
                opens: true,
                area: e[0] * e[1] + e[1] * e[2] + e[2] * e[0],
                inner: meets(&self.nodes[n.child[l] as usize]),
            }
        };
        let mut front = [Lane::default(); W];
        let mut len = 0;
        let mut m = meets(&self.nodes[0]);
        let mut e = Entry {
            b: [[Vec4::INFINITY; 3]; 2],
            child: [NONE; ENTRY_LANES],
            count: [NONE; ENTRY_LANES],
            root: m.count_ones() as usize > ENTRY_LANES,
        };
        if e.root {
            return e;
        }
        while m != 0 {
            front[len] = lane_at(0, m.trailing_zeros());
            m &= m - 1;
            len += 1;
        }
        loop {
            // The inner lane of largest box whose meeting lanes fit in place of it.
            let mut best: Option<usize> = None;
            for (k, f) in front[..len].iter().enumerate() {
                if f.opens
                    && len - 1 + f.inner.count_ones() as usize <= ENTRY_LANES
                    && best.is_none_or(|b| f.area > front[b].area)
                {
                    best = Some(k);
                }
            }
            let Some(k) = best else { break };
            let open = front[k];
            let child = self.nodes[open.node as usize].child[open.lane as usize];
            front[k] = front[len - 1];
            len -= 1;
            let mut inner = open.inner;
            while inner != 0 {
                front[len] = lane_at(child, inner.trailing_zeros());
                inner &= inner - 1;
                len += 1;
            }
        }
        for (lane, f) in front[..len].iter().enumerate() {
            let (src, l) = (&self.nodes[f.node as usize], f.lane as usize);
            for side in 0..2 {
                for axis in 0..3 {
                    e.b[side][axis][lane] = src.bound(side, axis, l);
                }
            }
            e.child[lane] = src.child[l];
            e.count[lane] = src.count[l];
        }
        e
    }

    /// Every triangle whose own bounding box meets the box `[lo, hi]`, pushed onto `out`; false
    /// as soon as more than `limit` do (`out` then holds some of them). Node boxes hold their
    /// subtrees' triangles' boxes (widened, never narrowed), so no triangle is missed; a leaf
    /// tests its triangles' boxes four lanes at once, with the comparisons a one-by-one test
    /// makes. Each triangle is in one leaf, so none comes twice; the order is the walk's.
    pub fn triangles_in_box(&self, lo: Vec3A, hi: Vec3A, limit: usize, out: &mut Vec<u32>) -> bool {
        let (lo4, hi4) = (
            lo.to_array().map(Vec4::splat),
            hi.to_array().map(Vec4::splat),
        );
        let mut stack: Stack<u32> = Stack::new();
        let mut at = 0u32;
        loop {
            let n = &self.nodes[at as usize];
            let mask = n.meets(&lo4, &hi4);
            let inner = n.inner_mask();
            let mut leaves = mask & !inner;
            while leaves != 0 {
                let lane = leaves.trailing_zeros() as usize;
                leaves &= leaves - 1;
                let l = &self.leaves[n.child[lane] as usize];
                let mut hit = 0xF >> (4 - l.count.min(4));
                for axis in 0..3 {
                    let v = [l.v[0][axis], l.v[1][axis], l.v[2][axis]];
                    let (tlo, thi) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
                    hit &= tlo.cmple(hi4[axis]).bitmask() & thi.cmpge(lo4[axis]).bitmask();
                }
                while hit != 0 {
                    out.push(l.first + hit.trailing_zeros());
                    hit &= hit - 1;
                }
                if out.len() > limit {
                    return false;
                }
            }
            // The inner lanes highest first, so the lowest is walked next.
            let mut down = mask & inner;
            while down != 0 {
                let last = 31 - down.leading_zeros();
                stack.push(n.child[last as usize]);
                down &= !(1 << last);
            }
            match stack.pop() {
                Some(next) => at = next,
                None => return true,
            }
        }
    }

    /// [`closest`](Self::closest) for a segment inside the box `entry` was made for, walked from
    /// it instead of the root.
    #[inline]
    pub fn closest_in(
        &self,
        entry: &Entry,
        wr: &WatertightRay,
        dir: Vec3A,
        bound: f32,
    ) -> Option<(f32, u32)> {
        if entry.root {
            return self.closest(wr, dir, bound);
        }
        self.closest_from(&entry.as_node(), wr, dir, bound)
    }

    /// [`closest`](Self::closest) for four rays from one origin (validity's probes), each
    /// with its own bound, in one walk: a node is opened once for the rays whose segments meet
    /// it, not once per ray, and a ray drops out of a subtree its bound has passed. Each ray's
    /// nearest distance is what its own walk finds, bit for bit (the same box and leaf tests);
    /// between triangles at exactly one distance the first met wins, and the walk's order
    /// (children by the least entry distance of their rays) may meet another first. Walked from
    /// `entry` where it is given, as [`closest_in`](Self::closest_in).
    #[inline]
    pub fn closest4(
        &self,
        entry: Option<&Entry>,
        wr: &[WatertightRay; 4],
        dirs: &[Vec3A; 4],
        bound: [f32; 4],
    ) -> [Option<(f32, u32)>; 4] {
        match entry {
            Some(e) if !e.root => self.closest4_from(&e.as_node(), wr, dirs, bound),
            _ => self.closest4_from(&self.nodes[0], wr, dirs, bound),
        }
    }

    #[inline(always)]
    fn closest4_from(
        &self,
        start: &Node,
        wr: &[WatertightRay; 4],
        dirs: &[Vec3A; 4],
        bound: [f32; 4],
    ) -> [Option<(f32, u32)>; 4] {
        let rays: [BoxRay; 4] = std::array::from_fn(|r| BoxRay::new(wr[r].origin, dirs[r]));
        let leaf_rays = wr.each_ref().map(LeafRay::new);
        // Each entry: a node and its rays' entry distances (∞ for a ray that misses its box).
        let mut stack: Stack<(u32, Vec4)> = Stack::new();
        let mut best: [Option<(f32, u32)>; 4] = [None; 4];
        let mut bound = Vec4::from_array(bound);
        let mut n = start;
        let mut active = 0xFu32;
        loop {
            // Per ray, the lanes its segment meets and their entry distances.
            let mut masks = [0u32; 4];
            let mut near = [Vec4::INFINITY; W];
            let mut any = 0u32;
            for r in 0..4 {
                if active & (1 << r) == 0 {
                    continue;
                }
                let (m, d) = rays[r].test(n, bound[r]);
                masks[r] = m;
                any |= m;
                let d = lane_distances(d);
                let mut m = m;
                while m != 0 {
                    let lane = m.trailing_zeros() as usize;
                    m &= m - 1;
                    near[lane][r] = d[lane];
                }
            }
            // Lanes by their least entry distance, nearest first.
            let (order, k) = nearest_first(any, |lane| near[lane].min_element());
            for &(_, lane) in &order[..k] {
                let (child, count) = (n.child[lane], n.count[lane]);
                if count == 0 {
                    continue;
                }
                let l = &self.leaves[child as usize];
                for r in 0..4 {
                    if masks[r] & (1 << lane) == 0 {
                        continue;
                    }
                    if let Some(hit) = leaf_rays[r].nearest(l, bound[r]) {
                        bound[r] = hit.0;
                        best[r] = Some(hit);
                    }
                }
            }
            for &(_, lane) in order[..k].iter().rev() {
                if n.count[lane] == 0 {
                    stack.push((n.child[lane], near[lane]));
                }
            }
            loop {
                match stack.pop() {
                    Some((next, t)) => {
                        // Entry distances are not widened: leave room for their rounding.
                        active = t.cmple(bound * ROBUST).bitmask();
                        if active != 0 {
                            n = &self.nodes[next as usize];
                            break;
                        }
                    }
                    None => return best,
                }
            }
        }
    }

    #[inline(always)]
    fn closest_from(
        &self,
        start: &Node,
        wr: &WatertightRay,
        dir: Vec3A,
        bound: f32,
    ) -> Option<(f32, u32)> {
        let ray = BoxRay::new(wr.origin, dir);
        let leaf_ray = LeafRay::new(wr);
        let mut stack: Stack<(u32, f32)> = Stack::new();
        let mut best: Option<(f32, u32)> = None;
        let mut bound = bound;
        let mut n = start;
        loop {
            let (mask, near) = ray.test(n, bound);
            let near = lane_distances(near);
            let (order, k) = nearest_first(mask, |lane| near[lane]);
            for &(_, lane) in &order[..k] {
                let (child, count) = (n.child[lane], n.count[lane]);
                if count != 0
                    && let Some(hit) = leaf_ray.nearest(&self.leaves[child as usize], bound)
                {
                    bound = hit.0;
                    best = Some(hit);
                }
            }
            for &(t, lane) in order[..k].iter().rev() {
                if n.count[lane] == 0 {
                    stack.push((n.child[lane], t));
                }
            }
            loop {
                match stack.pop() {
                    // Entry distances are not widened: leave room for their rounding.
                    Some((_, t)) if t > bound * ROBUST => continue,
                    Some((next, _)) => {
                        n = &self.nodes[next as usize];
                        break;
                    }
                    None => return best,
                }
            }
        }
    }
}

#[cfg(test)]
mod wide_test {
    use super::*;
    use crate::bvh::WatertightRay;
    use obvhs::BvhBuildParams;

    /// `bvh_test`'s random soup (triangles of size 2 over a 20-wide cube) as obvhs triangles.
    fn soup(n: usize, seed: u32) -> Vec<Triangle> {
        let mut r = crate::lights::unit_stream(seed);
        super::super::bvh_test::soup(n, 20.0, 2.0, &mut r)
            .into_iter()
            .map(|[v0, v1, v2]| Triangle {
                v0: v0.into(),
                v1: v1.into(),
                v2: v2.into(),
            })
            .collect()
    }

    /// The binary tree lumel collapses (one triangle per leaf).
    fn bvh2(tris: &[Triangle]) -> Bvh2 {
        super::super::ploc_bvh2(tris, BvhBuildParams::medium_build())
    }

    /// The 8-wide tree over `tris`, and the triangles in the order it numbers them.
    fn wide_in_order(tris: &[Triangle]) -> (Wide, Vec<Triangle>) {
        let b = bvh2(tris);
        let (w, order) = Wide::collapse(&b, tris);
        let ordered = (order.iter())
            .map(|&s| tris[b.primitive_indices[s as usize] as usize])
            .collect();
        (w, ordered)
    }

    /// Every lane's box holds what is under it, and the leaves hold every primitive slot once,
    /// at most LEAF_MAX each.
    #[test]
    fn the_collapse_keeps_every_triangle_once_under_boxes_that_hold_it() {
        for n in [1, 2, 3, 4, 5, 17, 1000] {
            let tris = soup(n, n as u32);
            let b = bvh2(&tris);
            let (w, order) = Wide::collapse(&b, &tris);
            let mut sorted = order.clone();
            sorted.sort_unstable();
            assert_eq!(
                sorted,
                (0..b.primitive_indices.len() as u32).collect::<Vec<_>>()
            );
            let tri = |k: u32| tris[b.primitive_indices[order[k as usize] as usize] as usize];
            let mut seen = vec![0u32; order.len()];
            let mut todo = vec![0usize];
            let mut upper = 0;
            while let Some(at) = todo.pop() {
                let node = &w.nodes[at];
                // Used lanes first: the traversal skips an upper half whose lane 4 is empty.
                let used = node.count.iter().take_while(|&&c| c != NONE).count();
                assert!(
                    node.count[used..].iter().all(|&c| c == NONE),
                    "{n}: lanes {:?}",
                    node.count
                );
                upper += (used > 4) as u32;
                for lane in 0..W {
                    let (child, count) = (node.child[lane], node.count[lane]);
                    let corner =
                        |side| Vec3A::from_array([0, 1, 2].map(|a| node.bound(side, a, lane)));
                    let (lo, hi) = (corner(0), corner(1));
                    if count == NONE {
                        assert!(!lo.is_finite() && hi.x == f32::INFINITY);
                        continue;
                    }
                    if count == 0 {
                        let c = &w.nodes[child as usize];
                        for l in (0..W).filter(|&l| c.count[l] != NONE) {
                            for axis in 0..3 {
                                assert!(
                                    c.bound(0, axis, l) >= lo[axis]
                                        && c.bound(1, axis, l) <= hi[axis]
                                );
                            }
                        }
                        todo.push(child as usize);
                    } else {
                        assert!(count <= LEAF_MAX, "{count}");
                        let l = &w.leaves[child as usize];
                        assert_eq!(l.count, count);
                        for k in l.first..l.first + count {
                            seen[k as usize] += 1;
                            let t = tri(k);
                            for v in [t.v0, t.v1, t.v2] {
                                assert!(v.cmpge(lo).all() && v.cmple(hi).all());
                            }
                        }
                    }
                }
            }
            assert!(seen.iter().all(|&s| s == 1), "{n}");
            if n == 1000 {
                assert!(upper > 10, "{upper} nodes use their upper half");
            }
        }
    }

    /// Against testing every triangle: the same blocked/unblocked answer and the same nearest
    /// distance, on trees whose root is a leaf (1–4 triangles) and on real ones — with rays
    /// along axes (zero direction components) starting on box faces, where slab tests round.
    #[test]
    fn traversal_answers_what_testing_every_triangle_answers() {
        let mut r = crate::lights::unit_stream(41);
        for n in [1, 2, 4, 5, 300] {
            // An axis-aligned quad grid (boxes with faces in the planes rays start in), then a
            // soup; the smallest trees keep the first 1–4 grid triangles.
            let mut tris = Vec::new();
            for i in 0..6 {
                for j in 0..6 {
                    let (x, z) = (i as f32 * 2.0, j as f32 * 2.0);
                    let p = |dx: f32, dz: f32| Vec3A::new(x + dx, 10.0, z + dz);
                    tris.push(Triangle {
                        v0: p(0.0, 0.0),
                        v1: p(2.0, 0.0),
                        v2: p(2.0, 2.0),
                    });
                    tris.push(Triangle {
                        v0: p(0.0, 0.0),
                        v1: p(2.0, 2.0),
                        v2: p(0.0, 2.0),
                    });
                }
            }
            tris.extend(soup(n, 100 + n as u32));
            if n < 5 {
                tris.truncate(n);
            }
            let (w, ordered) = wide_in_order(&tris);
            let (mut hits, mut misses) = (0, 0);
            for k in 0..4000 {
                let (o, dir) = if k % 2 == 0 {
                    let o = Vec3A::new(r(), r(), r()) * 20.0;
                    (o, (Vec3A::new(r(), r(), r()) - 0.5).normalize())
                } else {
                    // On a grid line (x or z a multiple of 2), straight up or along an axis.
                    let o = Vec3A::new((r() * 6.0).floor() * 2.0, 5.0 + r() * 4.0, r() * 12.0);
                    let dir = [Vec3A::Y, Vec3A::X, Vec3A::Z][k % 3];
                    (o, dir)
                };
                let tmax = r() * 30.0;
                let wr = WatertightRay::new(o, dir, tmax);
                let dist = |i: usize| {
                    let t = &ordered[i];
                    wr.intersect(t.v0, t.v1, t.v2)
                };
                let brute = (0..ordered.len())
                    .map(dist)
                    .filter(|&d| d < tmax)
                    .min_by(f32::total_cmp);
                let blocker = w.occluded(&wr, dir);
                let blocked = blocker.is_some();
                assert_eq!(blocked, brute.is_some(), "ray {k} from {o} along {dir}");
                if let Some(i) = blocker {
                    assert!(dist(i as usize) < tmax, "ray {k}: {i} does not block");
                }
                let near = w.closest(&wr, dir, tmax);
                assert_eq!(
                    near.map(|h| h.0.to_bits()),
                    brute.map(f32::to_bits),
                    "ray {k}"
                );
                if let Some((d, i)) = near {
                    assert_eq!(dist(i as usize).to_bits(), d.to_bits(), "ray {k}: {i}");
                }
                if blocked {
                    hits += 1;
                } else {
                    misses += 1;
                }
            }
            let few = if n < 5 { 5 } else { 100 };
            assert!(hits > few && misses > 100, "{n}: {hits} {misses}");
        }
    }

    /// Walks from an entry answer what walks from the root answer, for segments inside the
    /// entry's box: the nearest distance bit for bit and its triangle, on boxes from a tenth of
    /// a triangle to the whole soup (and boxes that meet nothing), on trees of 1 to 3000
    /// triangles. Small boxes must actually start below the root.
    #[test]
    fn walks_from_an_entry_meet_what_walks_from_the_root_meet() {
        let mut r = crate::lights::unit_stream(43);
        for n in [1, 3, 40, 3000] {
            let tris = soup(n, 200 + n as u32);
            let (w, _) = Wide::collapse(&bvh2(&tris), &tris);
            let (mut hits, mut deep) = (0, 0);
            for k in 0..3000 {
                // Every other box round a triangle's corner, so small trees are met too.
                let c = if k % 2 == 0 {
                    tris[(r() * n as f32) as usize % n].v0 + Vec3A::new(r(), r(), r()) - 0.5
                } else {
                    Vec3A::new(r(), r(), r()) * 22.0 - 1.0
                };
                let half = Vec3A::new(r(), r(), r()) * [0.2, 2.0, 20.0][k % 3];
                let (lo, hi) = (c - half, c + half);
                let entry = w.entry(lo, hi);
                if !entry.root && (0..ENTRY_LANES).any(|l| entry.child[l] != w.nodes[0].child[l]) {
                    deep += 1;
                }
                for _ in 0..4 {
                    // A segment from a point in the box to another.
                    let p = |r: &mut dyn FnMut() -> f32| lo + (hi - lo) * Vec3A::new(r(), r(), r());
                    let (o, e) = (p(&mut r), p(&mut r));
                    let len = (e - o).length();
                    if len == 0.0 {
                        continue;
                    }
                    let dir = super::super::traversal_dir(((e - o) / len).into());
                    let wr = WatertightRay::new(o, dir, len);
                    let from_root = w.closest(&wr, dir, len);
                    let from_entry = w.closest_in(&entry, &wr, dir, len);
                    assert_eq!(
                        from_entry.map(|(t, i)| (t.to_bits(), i)),
                        from_root.map(|(t, i)| (t.to_bits(), i)),
                        "{n} triangles, box {lo}..{hi}, ray {o} → {e}"
                    );
                    hits += from_root.is_some() as u32;
                }
            }
            assert!(hits > 50, "{n}: {hits} hits");
            if n == 3000 {
                assert!(deep > 1000, "{deep} entries below the root");
            }
        }
    }

    /// Four rays from one origin walked together: each ray's nearest distance bit for bit what
    /// its own walk finds, and a triangle at that distance named (at a tie perhaps another
    /// than its own walk's), from the root and from entries, each ray with its own bound —
    /// rays along axes and rays whose bound ends before anything among them.
    #[test]
    fn four_rays_walked_together_meet_what_each_meets_alone() {
        let mut r = crate::lights::unit_stream(47);
        for n in [1, 4, 40, 3000] {
            let tris = soup(n, 300 + n as u32);
            let (w, ordered) = wide_in_order(&tris);
            let (mut hits, mut deep) = (0, 0);
            for k in 0..3000 {
                let o = if k % 2 == 0 {
                    ordered[(r() * n as f32) as usize % n].v0 + Vec3A::new(r(), r(), r()) - 0.5
                } else {
                    Vec3A::new(r(), r(), r()) * 22.0 - 1.0
                };
                let dirs: [Vec3A; 4] = std::array::from_fn(|j| {
                    if k % 5 == 0 && j == 0 {
                        [Vec3A::X, Vec3A::Y, Vec3A::Z][k % 3]
                    } else {
                        (Vec3A::new(r(), r(), r()) - 0.5).normalize()
                    }
                });
                let reach = [0.3, 2.0, 25.0][k % 3];
                let bound: [f32; 4] = std::array::from_fn(|_| reach * (0.25 + r()));
                let wr = dirs.map(|d| WatertightRay::new(o, d, reach));
                let half = Vec3A::splat(reach);
                let entry = w.entry(o - half, o + half);
                deep += !entry.root as u32;
                for start in [None, Some(&entry)] {
                    let four = w.closest4(start, &wr, &dirs, bound);
                    for j in 0..4 {
                        let one = w.closest(&wr[j], dirs[j], bound[j]);
                        assert_eq!(
                            four[j].map(|h| h.0.to_bits()),
                            one.map(|h| h.0.to_bits()),
                            "{n} triangles, case {k}, ray {j}"
                        );
                        if let Some((d, i)) = four[j] {
                            let t = &ordered[i as usize];
                            assert_eq!(wr[j].intersect(t.v0, t.v1, t.v2).to_bits(), d.to_bits());
                            hits += 1;
                        }
                    }
                }
            }
            assert!(hits > 100, "{n}: {hits} hits");
            if n == 3000 {
                assert!(deep > 1000, "{deep} entries below the root");
            }
        }
    }

    /// The four-lane leaf test against the one-triangle test it transcribes: every lane's
    /// distance bit for bit (misses ∞ in both), on leaves of 1–4 triangles (spare lanes repeat
    /// the last), with axis-aligned directions and triangles seen edge-on among the random ones.
    #[test]
    fn the_leaf_test_is_the_triangle_test_lane_by_lane() {
        let mut r = crate::lights::unit_stream(77);
        let mut r = move || r() * 2.0 - 1.0;
        let mut hits = 0;
        for k in 0..50_000 {
            let o = Vec3A::new(r(), r(), r()) * 3.0;
            // Every other ray aims at the middle of the leaf's box (more hits); every fifth
            // runs along an axis.
            let mut dir = if k % 2 == 0 {
                -o
            } else {
                Vec3A::new(r(), r(), r())
            };
            if k % 5 == 0 {
                dir = [Vec3A::X, Vec3A::NEG_Y, Vec3A::Z][k % 3];
            }
            let dir = dir.normalize();
            let count = 1 + k % 4;
            let tris: Vec<[Vec3A; 3]> = (0..count)
                .map(|j| {
                    let a = Vec3A::new(r(), r(), r());
                    let mut b = Vec3A::new(r(), r(), r());
                    let c = Vec3A::new(r(), r(), r());
                    if j == 1 {
                        b.y = a.y; // a horizontal edge: edge-on to axis rays
                    }
                    [a, b, c]
                })
                .collect();
            let mut w = Wide {
                nodes: Vec::new(),
                leaves: vec![Leaf {
                    v: [[Vec4::ZERO; 3]; 3],
                    first: 0,
                    count: count as u32,
                }],
            };
            w.pack(|k| tris[k]);
            let wr = WatertightRay::new(o, dir, 6.0 * r().abs());
            let lanes = LeafRay::new(&wr).distances(&w.leaves[0]).to_array();
            for (lane, d) in lanes.iter().enumerate() {
                let t = &tris[lane.min(count - 1)];
                let one = wr.intersect(t[0], t[1], t[2]);
                assert_eq!(d.to_bits(), one.to_bits(), "case {k} lane {lane}");
                hits += one.is_finite() as u32;
            }
        }
        assert!(hits > 5000, "the case must exercise hits, got {hits}");
    }

    #[test]
    fn the_stack_spills_to_the_heap_and_pops_in_order() {
        let mut s: Stack<(u32, f32)> = Stack::new();
        for i in 0..200u32 {
            s.push((i, i as f32));
        }
        for i in (0..200u32).rev() {
            assert_eq!(s.pop(), Some((i, i as f32)));
        }
        assert_eq!(s.pop(), None);
    }

    #[test]
    fn an_empty_tree_meets_nothing() {
        let (w, order) = Wide::collapse(&Bvh2::default(), &[]);
        assert!(order.is_empty());
        let wr = WatertightRay::new(Vec3A::ZERO, Vec3A::Y, 1.0);
        assert!(w.occluded(&wr, Vec3A::Y).is_none());
        assert!(w.closest(&wr, Vec3A::Y, 1.0).is_none());
    }
}
