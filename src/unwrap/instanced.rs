//! Similar instances share one chart layout. A level that places the same shape many times
//! (props; the 98 identical spheres of metal_rough_spheres_notex) pays xatlas's charting once per
//! shape instead of once per copy — charting is xatlas's slow part (one 10.6 k-triangle sphere:
//! 2.8 s on this machine's two cores). Every copy still gets texels of its own: the shape is
//! unwrapped alone (its largest copy, in texels), and for each size its copies come in, each of
//! its charts is scaled to that size, boxed in a rectangle of whole texels and given an
//! *outline* (the rectangle with its corners cut where the chart leaves them empty: an octagon
//! for a round chart); each copy enters the level's atlas as a *proxy*, one flat polygon per
//! chart, which xatlas packs like any other charts, and each chart is then moved the way xatlas
//! moved its outline (rigidly; see [`place`]). An outline holds its chart, so xatlas's padding
//! between charts holds for the moved charts too.
//!
//! Two instances are similar when their triangles join the same vertices (in either winding:
//! the loader turns a mirrored instance's) and every vertex sits, in texel units (their own
//! texel density) and relative to the copy's size, at the same place in a frame both define the
//! same way: a copy under any rotation, reflection, translation or uniform scale. The shared
//! layout then maps each of the copy's triangles with the distortion it has on the original's;
//! a copy stretched or sheared would get other distortion, and is charted itself.

use super::{InstanceUv, UvVertex};
use crate::scene::{MeshInstance, Scene};
use glam::{DMat2, DVec2, Vec2};
use std::collections::BTreeMap;

/// Shapes smaller than this are charted per copy: xatlas charts them in milliseconds, and its
/// packing of their charts one by one is tighter than outlines around the charts.
pub(super) const MIN_TRIANGLES: usize = 256;

/// Which copies share charts and how they are packed, numbered for the unwrap cache's key:
/// 2 = similar copies (scaled ones too), packed as outlines.
pub(super) const RULES: u64 = 2;

/// Tolerance on similarity, relative to the shape's size and absolute (texels): a vertex may sit
/// 0.01 % of the shape's length from where the shared layout's original has it.
const REL: f64 = 1e-4;
const ABS: f64 = 1e-3;

/// Width of a row of a proxy's rectangles, in texels.
const PROXY_ROW: u32 = 2048;

/// One shape's charts, unwrapped alone, each in a rectangle of whole texels: every vertex in
/// its chart's rectangle's coordinates (the corner at the origin, within `[0, w] × [0, h]`).
#[derive(Debug)]
pub(super) struct Layout {
    /// Each chart's rectangle, `[w, h]` in texels.
    pub rects: Vec<[u32; 2]>,
    /// Each chart's outline ([`outline`]): the flat polygon its proxy covers.
    pub outlines: Vec<Vec<Vec2>>,
    /// For each of `uv.vertices`, its chart (an index into `rects`).
    pub chart: Vec<u32>,
    pub uv: InstanceUv,
}

impl Layout {
    /// Corners of one copy's proxy (every chart's outline's).
    pub fn proxy_corners(&self) -> usize {
        self.outlines.iter().map(Vec::len).sum()
    }

    /// Triangles of one copy's proxy (a fan per chart's outline).
    pub fn proxy_triangles(&self) -> usize {
        self.outlines.iter().map(|o| o.len() - 2).sum()
    }

    /// For each vertex of a copy's proxy, its chart.
    pub fn proxy_charts(&self) -> Vec<u32> {
        let each = self.outlines.iter().enumerate();
        each.flat_map(|(c, o)| std::iter::repeat_n(c as u32, o.len()))
            .collect()
    }
}

/// Instances that share one shape: `members[0]` is the one whose unwrap they share (the
/// largest in texels, so its charts are resolved best), and `scales[k]` is how many of its
/// texels one of `members[0]`'s is to `members[k]` (1 for a copy at its size and density).
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Class {
    pub members: Vec<usize>,
    pub scales: Vec<f64>,
}

impl Class {
    /// The scales its members come in, each once, in the order they first appear (1 first).
    pub fn distinct_scales(&self) -> Vec<f64> {
        let mut out: Vec<f64> = Vec::new();
        for &s in &self.scales {
            if !out.contains(&s) {
                out.push(s);
            }
        }
        out
    }
}

/// `uv` at `scale` times its size (a shape's unwrap for a copy that many times as large, in
/// texels).
pub(super) fn scaled(uv: &InstanceUv, scale: f64) -> InstanceUv {
    let mut out = uv.clone();
    if scale != 1.0 {
        for v in &mut out.vertices {
            v.uv = (v.uv.as_dvec2() * scale).as_vec2();
        }
    }
    out
}

/// The baked instances that share their shape with another, in classes of similar copies (the
/// classes in the order of their first member in instance order). Shapes under
/// [`MIN_TRIANGLES`] triangles are left out.
pub(super) fn classes(scene: &Scene, baked: &[usize], density: f32) -> Vec<Class> {
    // Candidates by exact topology first (a hash of each triangle's vertices and the vertex
    // count), so the geometric comparison runs only between copies that may match.
    let mut buckets: BTreeMap<(u128, usize), Vec<usize>> = BTreeMap::new();
    for &i in baked {
        let inst = &scene.instances[i];
        if inst.triangles.len() < MIN_TRIANGLES {
            continue;
        }
        let sorted: Vec<[u32; 3]> = inst.triangles.iter().map(|&t| sorted(t)).collect();
        let h = xxhash_rust::xxh3::xxh3_128(bytemuck::cast_slice(&sorted));
        buckets
            .entry((h, inst.positions.len()))
            .or_default()
            .push(i);
    }
    let texels = |i: usize| scene.instances[i].density_or(density) as f64;
    let mut out: Vec<(usize, Class)> = Vec::new();
    for members in buckets.values() {
        // Each class as found: its first member and every member's scale relative to it.
        let mut split: Vec<Vec<(usize, f64)>> = Vec::new();
        for &i in members {
            let inst = &scene.instances[i];
            let found = split.iter_mut().find_map(|c| {
                let first = c[0].0;
                similar(&scene.instances[first], inst, texels(first), texels(i)).map(|s| (c, s))
            });
            match found {
                Some((c, s)) => c.push((i, s)),
                None => split.push(vec![(i, 1.0)]),
            }
        }
        for c in split.into_iter().filter(|c| c.len() >= 2) {
            // The largest member first (the earliest among equals), the scales relative to it.
            let top = c
                .iter()
                .enumerate()
                .fold(0, |t, (k, m)| if m.1 > c[t].1 { k } else { t });
            let (rep, s0) = c[top];
            let mut members = vec![rep];
            let mut scales = vec![1.0];
            for &(i, s) in c.iter().filter(|m| m.0 != rep) {
                members.push(i);
                scales.push(s / s0);
            }
            let first = c[0].0;
            out.push((first, Class { members, scales }));
        }
    }
    out.sort_by_key(|c| c.0);
    out.into_iter().map(|c| c.1).collect()
}

/// How many times the size of `a` (in its texels, at `sa` texels per unit) `b` is (at `sb`),
/// if `b` is a similar copy of `a`: the same triangles, and every vertex at the same place,
/// relative to the copy's size, in a frame both define the same way (from their first vertex,
/// the vertex farthest from it, and the vertex farthest from the line through those two; the
/// third axis's sign free, for a mirror image). A copy moved, turned, mirrored and scaled
/// uniformly is one; one stretched, sheared or bent is not.
fn similar(a: &MeshInstance, b: &MeshInstance, sa: f64, sb: f64) -> Option<f64> {
    let same_faces = a.triangles.len() == b.triangles.len()
        && a.triangles
            .iter()
            .zip(&b.triangles)
            .all(|(&x, &y)| sorted(x) == sorted(y));
    if !same_faces || a.positions.len() != b.positions.len() {
        return None;
    }
    let used = || a.triangles.iter().flatten().map(|&k| k as usize);
    let pa = |k: usize| a.positions[k].as_dvec3() * sa;
    let pb = |k: usize| b.positions[k].as_dvec3() * sb;
    let o = a.triangles[0][0] as usize;
    let far = used().max_by(|&i, &j| pa(o).distance(pa(i)).total_cmp(&pa(o).distance(pa(j))))?;
    let e1 = (pa(far) - pa(o)).normalize_or_zero();
    let off = |k: usize| {
        let d = pa(k) - pa(o);
        (d - e1 * d.dot(e1)).length()
    };
    let side = used().max_by(|&i, &j| off(i).total_cmp(&off(j)))?;
    let frame = |p: &dyn Fn(usize) -> glam::DVec3| {
        let x = (p(far) - p(o)).normalize_or_zero();
        let d = p(side) - p(o);
        let y = (d - x * d.dot(x)).normalize_or_zero();
        (x, y, x.cross(y))
    };
    let ((ax, ay, az), (bx, by, bz)) = (frame(&pa), frame(&pb));
    let size = pa(o).distance(pa(far));
    // A copy within the tolerance of the same size is at the same size (one layout for all of
    // them, whatever the rounding of their transforms).
    let scale = pb(o).distance(pb(far)) / size;
    let scale = if (scale - 1.0).abs() <= REL {
        1.0
    } else {
        scale
    };
    if ax == glam::DVec3::ZERO || ay == glam::DVec3::ZERO || !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    // Compared in `a`'s texels: 0.01 % of its size, and 0.001 texel of the larger copy.
    let tol = REL * size + ABS / scale.max(1.0);
    let (mut same, mut mirrored) = (true, true);
    for k in used() {
        let (da, db) = (pa(k) - pa(o), (pb(k) - pb(o)) / scale);
        let plane = (da.dot(ax) - db.dot(bx)).hypot(da.dot(ay) - db.dot(by));
        let (za, zb) = (da.dot(az), db.dot(bz));
        same &= plane.hypot(za - zb) <= tol;
        mirrored &= plane.hypot(za + zb) <= tol;
        if !same && !mirrored {
            return None;
        }
    }
    Some(scale)
}

fn sorted(mut t: [u32; 3]) -> [u32; 3] {
    t.sort_unstable();
    t
}

/// A shape's unwrap (from an atlas of its own) as charts in rectangles, or `None` where it
/// cannot be: some triangles unplaced, or a chart larger than `max` texels a side (xatlas would
/// scale a proxy that large down). `chart_of` is xatlas's chart of each vertex (`u32::MAX` for
/// none).
pub(super) fn layout(
    mut uv: InstanceUv,
    chart_of: &[u32],
    unpacked: usize,
    max: u32,
) -> Option<Layout> {
    if unpacked > 0 || uv.triangles.is_empty() || chart_of.len() != uv.vertices.len() {
        return None;
    }
    // Charts renumbered in the order their triangles first use them; each chart's box.
    let mut number: BTreeMap<u32, u32> = BTreeMap::new();
    let mut chart = vec![u32::MAX; uv.vertices.len()];
    let mut lo: Vec<Vec2> = Vec::new();
    let mut hi: Vec<Vec2> = Vec::new();
    for t in &uv.triangles {
        let c = *number.entry(chart_of[t[0] as usize]).or_insert_with(|| {
            lo.push(Vec2::splat(f32::INFINITY));
            hi.push(Vec2::splat(f32::NEG_INFINITY));
            lo.len() as u32 - 1
        });
        for &k in t {
            // xatlas gives a triangle's three vertices one chart; a triangle that says
            // otherwise is not one this layout can move as a piece.
            if chart_of[k as usize] != chart_of[t[0] as usize] {
                return None;
            }
            chart[k as usize] = c;
            let p = uv.vertices[k as usize].uv;
            lo[c as usize] = lo[c as usize].min(p);
            hi[c as usize] = hi[c as usize].max(p);
        }
    }
    let mut rects = Vec::with_capacity(lo.len());
    for (l, h) in lo.iter_mut().zip(&hi) {
        *l = l.floor();
        let size = (h.ceil() - *l).max(Vec2::ONE);
        if !size.is_finite() || size.max_element() > max as f32 {
            return None;
        }
        rects.push([size.x as u32, size.y as u32]);
    }
    // A vertex no triangle uses stays in chart 0's frame; nothing reads it.
    for c in &mut chart {
        if *c == u32::MAX {
            *c = 0;
        }
    }
    for (v, &c) in uv.vertices.iter_mut().zip(&chart) {
        v.uv -= lo[c as usize];
        v.page = 0;
    }
    // Each chart's least value of the four diagonal directions, over the vertices its
    // triangles use (a chart is the convex hull of its vertices at most).
    let mut least = vec![[f32::INFINITY; 4]; rects.len()];
    for k in uv.triangles.iter().flatten() {
        let (p, c) = (uv.vertices[*k as usize].uv, chart[*k as usize] as usize);
        for (m, d) in least[c].iter_mut().zip(DIAGONALS) {
            *m = m.min(d.dot(p));
        }
    }
    let outlines = rects
        .iter()
        .zip(&least)
        .map(|(&[w, h], m)| outline(w, h, *m))
        .collect();
    Some(Layout {
        rects,
        outlines,
        chart,
        uv,
    })
}

/// The corners of a chart's rectangle, counter-clockwise from the origin, and the directions
/// their cuts face (each corner's own: the inward diagonal).
const DIAGONALS: [Vec2; 4] = [
    Vec2::new(1.0, 1.0),
    Vec2::new(-1.0, 1.0),
    Vec2::new(-1.0, -1.0),
    Vec2::new(1.0, -1.0),
];

/// Corner cuts shallower than this (texels along the rectangle's edges) are not made; they
/// would gain under two texels and leave short edges.
const MIN_CUT: f32 = 2.0;

/// The polygon a chart's proxy covers: its `w` × `h` rectangle with each corner cut off along
/// a diagonal x ± y = whole number, as deep as the chart's least value `least[i]` of
/// `DIAGONALS[i]` · p allows — every cut keeps the whole chart, so the polygon holds it (and
/// every texel it touches, as the rectangle does); a round chart's polygon is an octagon, about
/// a sixth smaller than its rectangle. Two limits keep xatlas moving it rigidly: the cuts leave
/// some of every edge (its box stays the rectangle, of whole texels), and the box xatlas would
/// turn it to — the diagonal one — stays larger than the rectangle (xatlas turns a chart to its
/// smallest box and then stretches it to whole texels across). Counter-clockwise, strictly
/// convex, corners on whole texels (xatlas's areas and extents of it are exact in f32).
fn outline(w: u32, h: u32, least: [f32; 4]) -> Vec<Vec2> {
    let (w, h) = (w as f32, h as f32);
    let corner = [0.0, -w, -w - h, -h];
    let mut d = [0.0f32; 4];
    for i in 0..4 {
        let depth = least[i].floor() - corner[i];
        if depth.is_finite() && depth >= MIN_CUT {
            d[i] = depth;
        }
    }
    // Shallower cuts until both limits hold: the deeper cut of an edge's two, or the deepest,
    // one texel at a time (each cut only ever gives the chart more room).
    loop {
        let edges = [(0, 1, w), (1, 2, h), (2, 3, w), (3, 0, h)];
        if let Some(&(i, j, _)) = edges.iter().find(|&&(i, j, len)| d[i] + d[j] > len) {
            let k = if d[i] >= d[j] { i } else { j };
            d[k] -= 1.0;
            continue;
        }
        let s = w + h;
        let turned = (s - d[0] - d[2]) * (s - d[1] - d[3]);
        if turned < 2.0 * w * h * (1.0 + 1e-4) + 1.0 {
            let k = (0..4).max_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
            d[k] -= 1.0;
            continue;
        }
        break;
    }
    let rect = vec![
        Vec2::ZERO,
        Vec2::new(w, 0.0),
        Vec2::new(w, h),
        Vec2::new(0.0, h),
    ];
    if d == [0.0; 4] {
        return rect;
    }
    let mut poly = vec![
        Vec2::new(d[0], 0.0),
        Vec2::new(w - d[1], 0.0),
        Vec2::new(w, d[1]),
        Vec2::new(w, h - d[2]),
        Vec2::new(w - d[2], h),
        Vec2::new(d[3], h),
        Vec2::new(0.0, h - d[3]),
        Vec2::new(0.0, d[0]),
    ];
    poly.dedup();
    while poly.len() > 1 && poly.first() == poly.last() {
        poly.pop();
    }
    // Drop corners on a straight edge (exact: whole-texel coordinates).
    let mut k = 0;
    while poly.len() >= 3 && k < poly.len() {
        let n = poly.len();
        let (a, b, c) = (poly[(k + n - 1) % n], poly[k], poly[(k + 1) % n]);
        if (b - a).perp_dot(c - b) == 0.0 {
            poly.remove(k);
        } else {
            k += 1;
        }
    }
    if poly.len() < 3 || min_width(&poly) < 1.0 {
        return rect;
    }
    poly
}

/// How far a proxy's corners sit inside its chart's outline, in x and in y (texels).
const INSET: f32 = 1e-3;

/// The corners xatlas is given for an outline: each moved [`INSET`] toward the middle in x and
/// in y. xatlas projects a flat chart onto its principal axes and turns it back to its box,
/// which leaves its extents a few ULPs off; it then stretches each chart to whole texels
/// across, and an outline 11 texels wide that came out 11.000001 would be stretched to 12.
/// Inset, the extents come out just under the whole number and the map stays rigid. The
/// chart may then stand out of its proxy by the inset, well inside the padding xatlas keeps
/// around the proxy.
fn inset(outline: &[Vec2]) -> Vec<Vec2> {
    let (lo, hi) = outline
        .iter()
        .fold((Vec2::INFINITY, Vec2::NEG_INFINITY), |(l, h), &p| {
            (l.min(p), h.max(p))
        });
    let mid = (lo + hi) * 0.5;
    outline
        .iter()
        .map(|&p| {
            p - (p - mid).signum()
                * Vec2::select((p - mid).cmpeq(Vec2::ZERO), Vec2::ZERO, Vec2::splat(INSET))
        })
        .collect()
}

/// The least width of a convex polygon (across one of its edges, where a convex polygon's
/// least width lies).
fn min_width(poly: &[Vec2]) -> f32 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let e = (b - a).normalize_or_zero();
            poly.iter().map(|&p| e.perp_dot(p - a)).fold(0.0, f32::max)
        })
        .fold(f32::INFINITY, f32::min)
}

/// The proxy xatlas packs for one copy: each chart's outline, a fan of triangles from its
/// first corner, in the plane z = 0 with gaps between them (so xatlas neither welds nor joins
/// them), as (positions, normals, indices) in texel units. The charts' corners come one
/// chart after another, in outline order ([`Layout::proxy_charts`]); the outlines are laid
/// at their rectangles' places in rows of at most [`PROXY_ROW`] texels, so the coordinates
/// stay small (xatlas computes in f32).
pub(super) fn proxy(l: &Layout) -> (Vec<f32>, Vec<f32>, Vec<u32>) {
    let corners = l.proxy_corners();
    let mut pos = Vec::with_capacity(corners * 3);
    let mut idx = Vec::with_capacity(l.proxy_triangles() * 3);
    let (mut x, mut y, mut row_h) = (0u32, 0u32, 0u32);
    for (&[w, h], o) in l.rects.iter().zip(&l.outlines) {
        if x > 0 && x + w > PROXY_ROW {
            (x, y, row_h) = (0, y + row_h + 2, 0);
        }
        let b = (pos.len() / 3) as u32;
        for p in inset(o) {
            pos.extend_from_slice(&[p.x + x as f32, p.y + y as f32, 0.0]);
        }
        for k in 1..o.len() as u32 - 1 {
            idx.extend_from_slice(&[b, b + k, b + k + 1]);
        }
        x += w + 2;
        row_h = row_h.max(h);
    }
    let nrm = [0.0, 0.0, 1.0].repeat(corners);
    (pos, nrm, idx)
}

/// The copy `instance`'s unwrap: each chart of `layout` moved the way xatlas moved its
/// outline, whose corners (in [`proxy`]'s order) came out at `placed` on `pages[chart]`, and
/// each UV triangle's corners in the order of the copy's own `triangles` (a mirrored copy's
/// winding is the original's reversed; raster takes the face normal from it). `None` unless
/// xatlas moved every outline by one affine map (fitted to its corners within 0.01 texel) that
/// is rigid — rotated, reflected, translated — or stretched no more than xatlas stretches
/// any chart whose box it turned: to whole texels across, so by at most one texel over the
/// outline's least width. Never shrunk or sheared.
pub(super) fn place(
    layout: &Layout,
    instance: usize,
    triangles: &[[u32; 3]],
    placed: &[Vec2],
    pages: &[u32],
) -> Option<InstanceUv> {
    if placed.len() != layout.proxy_corners() || pages.len() != layout.rects.len() {
        return None;
    }
    let xref = |k: u32| layout.uv.vertices[k as usize].xref;
    let mut uv_triangles = Vec::with_capacity(layout.uv.triangles.len());
    for (t, &f) in layout.uv.triangles.iter().zip(&layout.uv.faces) {
        let want = triangles.get(f as usize)?;
        let mut out = [0; 3];
        for (o, w) in out.iter_mut().zip(want) {
            *o = *t.iter().find(|&&k| xref(k) == *w)?;
        }
        uv_triangles.push(out);
    }
    let mut maps = Vec::with_capacity(layout.rects.len());
    let mut at = 0;
    for o in &layout.outlines {
        let to = &placed[at..at + o.len()];
        at += o.len();
        maps.push(fit(&inset(o), to)?);
    }
    Some(InstanceUv {
        instance,
        vertices: layout
            .uv
            .vertices
            .iter()
            .zip(&layout.chart)
            .map(|(v, &c)| UvVertex {
                xref: v.xref,
                page: pages[c as usize],
                uv: maps[c as usize].apply(v.uv),
            })
            .collect(),
        triangles: uv_triangles,
        faces: layout.uv.faces.clone(),
    })
}

/// q = m · (p − from) + to.
#[derive(Clone, Copy, Debug)]
struct Affine {
    m: DMat2,
    from: DVec2,
    to: DVec2,
}

impl Affine {
    fn apply(&self, p: Vec2) -> Vec2 {
        (self.m * (p.as_dvec2() - self.from) + self.to).as_vec2()
    }
}

/// The affine map taking `outline` to `placed` (least squares), if it takes every corner there
/// within 0.01 texel and neither shrinks, shears nor stretches by more than one texel across the
/// outline's least width (see [`place`]).
fn fit(outline: &[Vec2], placed: &[Vec2]) -> Option<Affine> {
    let n = outline.len() as f64;
    let mean = |v: &[Vec2]| v.iter().map(|p| p.as_dvec2()).sum::<DVec2>() / n;
    let (from, to) = (mean(outline), mean(placed));
    let (mut pp, mut qp) = (DMat2::ZERO, DMat2::ZERO);
    for (p, q) in outline.iter().zip(placed) {
        let (p, q) = (p.as_dvec2() - from, q.as_dvec2() - to);
        pp += DMat2::from_cols(p * p.x, p * p.y);
        qp += DMat2::from_cols(q * p.x, q * p.y);
    }
    if pp.determinant().abs() < 1e-9 {
        return None;
    }
    let map = Affine {
        m: qp * pp.inverse(),
        from,
        to,
    };
    let exact = outline
        .iter()
        .zip(placed)
        .all(|(p, q)| map.apply(*p).as_dvec2().distance(q.as_dvec2()) < 1e-2);
    // Singular values of m, from the eigenvalues of mᵀm.
    let g = map.m.transpose() * map.m;
    let (mid, dev) = (
        0.5 * (g.x_axis.x + g.y_axis.y),
        (0.25 * (g.x_axis.x - g.y_axis.y).powi(2) + g.y_axis.x.powi(2)).sqrt(),
    );
    let (lo, hi) = ((mid - dev).max(0.0).sqrt(), (mid + dev).sqrt());
    let most = 1.0 + 1.0 / min_width(outline) as f64;
    if !(exact && lo > 1.0 - 1e-3 && hi < most + 1e-3) {
        return None;
    }
    // xatlas turns a chart whose box is its own by quarter turns and places it on half texels.
    // Where the fit is such a move (to within the inset and xatlas's rounding), the move
    // itself is used: the chart keeps the texel phase it had in the shape's own unwrap, where
    // the inset would shift its edges off texel boundaries and into a row of texels more.
    let m = DMat2::from_cols_array(&map.m.to_cols_array().map(f64::round));
    let origin = map.m * -from + to;
    let snapped = Affine {
        m,
        from: DVec2::ZERO,
        to: (origin * 2.0).round() * 0.5,
    };
    let near = (map.m - m).to_cols_array().iter().all(|e| e.abs() < 2e-3)
        && m.determinant().abs() == 1.0
        && outline
            .iter()
            .zip(placed)
            .all(|(p, q)| snapped.apply(*p).distance(*q) < 1e-2);
    Some(if near { snapped } else { map })
}

#[cfg(test)]
mod instanced_test {
    use super::*;
    use glam::{Mat3, Vec3};

    /// A bumpy n × n grid over the unit square: 2n² triangles, no two alike, several charts.
    fn grid(n: u32) -> MeshInstance {
        let mut positions = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, z) = (i as f32 / n as f32, j as f32 / n as f32);
                positions.push(Vec3::new(x, 0.15 * (5.0 * x).sin() * (4.0 * z).cos(), z));
            }
        }
        let mut triangles = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let k = j * (n + 1) + i;
                triangles.push([k, k + n + 1, k + 1]);
                triangles.push([k + 1, k + n + 1, k + n + 2]);
            }
        }
        MeshInstance {
            node: 0,
            mesh: 0,
            primitive: 0,
            name: "grid".into(),
            normals: vec![Vec3::Y; positions.len()],
            positions,
            triangles,
            uv1: None,
            material: 0,
            bake: true,
            cast_shadows: true,
            texel_density: None,
        }
    }

    fn moved(m: &MeshInstance, f: impl Fn(Vec3) -> Vec3) -> MeshInstance {
        MeshInstance {
            positions: m.positions.iter().map(|&p| f(p)).collect(),
            ..m.clone()
        }
    }

    #[test]
    fn copies_moved_turned_mirrored_or_scaled_are_similar() {
        let a = grid(12);
        let r = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
        let rotated = moved(&a, |p| r * p + Vec3::new(5.0, -3.0, 2.0));
        let mut mirrored = moved(&a, |p| Vec3::new(-p.x, p.y, p.z) + Vec3::X * 40.0);
        for t in &mut mirrored.triangles {
            t.swap(1, 2);
        }
        let near = |s: Option<f64>, want: f64| s.is_some_and(|s| (s - want).abs() < 1e-6);
        assert!(near(similar(&a, &rotated, 100.0, 100.0), 1.0));
        assert!(near(similar(&a, &mirrored, 100.0, 100.0), 1.0));
        assert!(near(
            similar(&a, &moved(&mirrored, |p| r * p), 100.0, 100.0),
            1.0
        ));
        // Scaled: by 1 %, turned and 2.5 times as large, or at twice the texel density, or half
        // the size at twice the density (the same texels).
        let big = moved(&a, |p| r * p * 2.5);
        assert!(near(
            similar(&a, &moved(&a, |p| p * 1.01), 100.0, 100.0),
            1.01
        ));
        assert!(near(similar(&a, &big, 100.0, 100.0), 2.5));
        assert!(near(similar(&big, &a, 100.0, 100.0), 0.4));
        assert!(near(similar(&a, &a, 100.0, 200.0), 2.0));
        assert!(near(
            similar(&a, &moved(&a, |p| p * 0.5), 100.0, 200.0),
            1.0
        ));
        // Within the tolerance of one size: exactly the same size (one layout for both).
        let rounded = moved(&a, |p| r * p * (1.0 + 5e-5));
        assert_eq!(similar(&a, &rounded, 100.0, 100.0), Some(1.0));
    }

    #[test]
    fn stretched_or_folded_copies_are_not() {
        let a = grid(12);
        let stretched = moved(&a, |p| Vec3::new(p.x * 1.002, p.y, p.z));
        let sheared = moved(&a, |p| Vec3::new(p.x + 0.01 * p.z, p.y, p.z));
        // Folded about the grid line z = 0.5 … not rigid as a whole, though every triangle on
        // either side keeps its shape; and a hinge through the first vertex (the frame's origin),
        // which keeps every distance from it.
        let fold = |p: Vec3| {
            if p.z > 0.5 {
                let d = p.z - 0.5;
                Vec3::new(p.x, p.y + d * 0.8, 0.5 + d * 0.6)
            } else {
                p
            }
        };
        let hinge = |p: Vec3| {
            if p.x > 0.5 {
                Mat3::from_rotation_z(0.3) * p
            } else {
                p
            }
        };
        assert_eq!(similar(&a, &stretched, 100.0, 100.0), None);
        assert_eq!(similar(&a, &sheared, 100.0, 100.0), None);
        assert_eq!(similar(&a, &moved(&a, fold), 100.0, 100.0), None);
        assert_eq!(similar(&a, &moved(&a, hinge), 100.0, 100.0), None);
        // Stretched and then scaled back to the same size: still not.
        let squashed = moved(&a, |p| Vec3::new(p.x * 1.01, p.y, p.z / 1.01));
        assert_eq!(similar(&a, &squashed, 100.0, 100.0), None);
        // Other triangles, same positions.
        let mut other = a.clone();
        other.triangles[0][2] = other.triangles[5][2];
        assert_eq!(similar(&a, &other, 100.0, 100.0), None);
    }

    /// Two charts: a triangle, and a quad of two triangles sharing an edge.
    fn block() -> Layout {
        let at = [
            (1.25, 2.5),
            (9.75, 2.5),
            (5.0, 7.5),
            (20.5, 30.0),
            (24.0, 30.0),
            (24.0, 31.5),
            (20.5, 31.5),
        ];
        let uv = InstanceUv {
            instance: 0,
            vertices: at
                .iter()
                .enumerate()
                .map(|(k, &(x, y))| UvVertex {
                    xref: 10 + k as u32,
                    page: 0,
                    uv: Vec2::new(x, y),
                })
                .collect(),
            triangles: vec![[0, 1, 2], [3, 4, 5], [3, 5, 6]],
            faces: vec![0, 1, 2],
        };
        layout(uv, &[5, 5, 5, 2, 2, 2, 2], 0, 64).unwrap()
    }

    #[test]
    fn charts_get_rectangles_of_whole_texels_and_outlines_that_hold_them() {
        let l = block();
        assert_eq!(l.rects, vec![[9, 6], [4, 2]]);
        assert_eq!(l.chart, vec![0, 0, 0, 1, 1, 1, 1]);
        // Moved by whole texels only: the charts keep their place within texels.
        assert_eq!(l.uv.vertices[0].uv, Vec2::new(0.25, 0.5));
        assert_eq!(l.uv.vertices[3].uv, Vec2::new(0.5, 0.0));
        // The triangle (0.25, 0.5), (8.75, 0.5), (4, 5.5) in its 9 × 6 box: its least −x − y
        // is −9.5, so x + y ≤ 10 cuts the top right corner 5 deep; its least x − y is −1.5, so
        // x − y ≥ −2 cuts the top left 4 deep; the bottom corners it reaches within a texel.
        // The quad fills its box.
        let v = |x: f32, y: f32| Vec2::new(x, y);
        assert_eq!(
            l.outlines[0],
            vec![
                v(0.0, 0.0),
                v(9.0, 0.0),
                v(9.0, 1.0),
                v(4.0, 6.0),
                v(0.0, 2.0)
            ]
        );
        assert_eq!(
            l.outlines[1],
            vec![v(0.0, 0.0), v(4.0, 0.0), v(4.0, 2.0), v(0.0, 2.0)]
        );
        assert_eq!(l.proxy_triangles(), 3 + 2);
        assert_eq!(l.proxy_charts(), vec![0, 0, 0, 0, 0, 1, 1, 1, 1]);
        // A chart too large, triangles unplaced, or a triangle across charts: no layout.
        let charts = [5, 5, 5, 2, 2, 2, 2];
        assert!(layout(block().uv, &charts, 0, 8).is_none());
        assert!(layout(block().uv, &charts, 1, 64).is_none());
        assert!(layout(block().uv, &[5, 5, 2, 2, 2, 2, 2], 0, 64).is_none());
        // The proxy: each outline a fan from its first corner, the corners just inside the
        // outline, the second chart 2 texels right of the first's box.
        let (pos, nrm, idx) = proxy(&l);
        assert_eq!(pos.len(), 9 * 3);
        assert_eq!(nrm.len(), pos.len());
        assert_eq!(idx, vec![0, 1, 2, 0, 2, 3, 0, 3, 4, 5, 6, 7, 5, 7, 8]);
        let want = l.outlines[0]
            .iter()
            .copied()
            .chain(l.outlines[1].iter().map(|&p| p + v(11.0, 0.0)));
        for (q, w) in pos.chunks_exact(3).zip(want) {
            let d = v(q[0], q[1]) - w;
            assert!(
                d.abs().max_element() <= 1.5e-3 && d != Vec2::ZERO,
                "{q:?} vs {w}"
            );
            assert_eq!(q[2], 0.0);
        }
        // Many charts: rows, every outline apart from every other and of its own size.
        let rects: Vec<[u32; 2]> = (0..500).map(|k| [7 + k % 13, 3 + k % 5]).collect();
        let many = Layout {
            outlines: rects
                .iter()
                .map(|&[w, h]| outline(w, h, [f32::NEG_INFINITY; 4]))
                .collect(),
            rects,
            chart: vec![],
            uv: l.uv.clone(),
        };
        let (pos, _, _) = proxy(&many);
        let boxes: Vec<[f32; 4]> = pos
            .chunks_exact(12)
            .map(|q| [q[0], q[1], q[6], q[7]])
            .collect();
        for (k, b) in boxes.iter().enumerate() {
            let size = [b[2] - b[0], b[3] - b[1]];
            let want = many.rects[k].map(|v| v as f32 - 2.0 * INSET);
            assert!((size[0] - want[0]).abs() < 5e-4 && (size[1] - want[1]).abs() < 5e-4);
            assert!(b[2] <= PROXY_ROW as f32 && b[3] < 200.0, "{b:?}");
            for c in &boxes[..k] {
                let apart = b[0] >= c[2] + 2.0
                    || c[0] >= b[2] + 2.0
                    || b[1] >= c[3] + 2.0
                    || c[1] >= b[3] + 2.0;
                assert!(apart, "{b:?} touches {c:?}");
            }
        }
    }

    /// A chart's outline for the points `pts` (in its box's frame, as `layout` leaves them).
    fn outline_of(pts: &[Vec2]) -> ([u32; 2], Vec<Vec2>) {
        let hi = pts.iter().fold(Vec2::ZERO, |h, &p| h.max(p));
        let [w, h] = [hi.x.ceil().max(1.0) as u32, hi.y.ceil().max(1.0) as u32];
        let mut least = [f32::INFINITY; 4];
        for p in pts {
            for (m, d) in least.iter_mut().zip(DIAGONALS) {
                *m = m.min(d.dot(*p));
            }
        }
        ([w, h], outline(w, h, least))
    }

    #[test]
    fn outlines_hold_their_charts_keep_their_box_and_cut_round_ones() {
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut round_saved = Vec::new();
        for case in 0..400 {
            // Blobs (a ring of points, squashed and turned), slivers and single triangles,
            // 1 to 60 texels across, offset within their first texel as xatlas leaves them.
            let n = 3 + (rnd() * 24.0) as usize;
            let (rx, ry) = (0.5 + rnd() * 30.0, 0.5 + rnd() * 30.0);
            let turn = rnd() * 6.3;
            let sliver = case % 7 == 0;
            let mut pts: Vec<Vec2> = (0..n)
                .map(|k| {
                    let a = k as f32 / n as f32 * std::f32::consts::TAU;
                    let r = if sliver { 0.02 } else { 1.0 };
                    let p = Vec2::new(a.cos() * rx, a.sin() * ry * r);
                    Vec2::from_angle(turn).rotate(p)
                })
                .collect();
            let lo = pts.iter().fold(Vec2::INFINITY, |l, &p| l.min(p));
            let off = Vec2::new(rnd(), rnd()) * 0.99;
            for p in &mut pts {
                *p = *p - lo + off;
            }
            let ([w, h], o) = outline_of(&pts);
            let m = o.len();
            assert!((3..=8).contains(&m), "{o:?}");
            // Whole texels, within the box and touching all four of its sides.
            let (wf, hf) = (w as f32, h as f32);
            for p in &o {
                assert_eq!(p.round(), *p);
                assert!(p.x >= 0.0 && p.y >= 0.0 && p.x <= wf && p.y <= hf);
            }
            for side in [|p: &Vec2| p.x, |p: &Vec2| p.y] {
                assert_eq!(o.iter().map(side).fold(f32::INFINITY, f32::min), 0.0);
            }
            assert_eq!(o.iter().map(|p| p.x).fold(0.0, f32::max), wf);
            assert_eq!(o.iter().map(|p| p.y).fold(0.0, f32::max), hf);
            // Counter-clockwise and strictly convex; every chart point inside or on it.
            for k in 0..m {
                let (a, b, c) = (o[k], o[(k + 1) % m], o[(k + 2) % m]);
                assert!((b - a).perp_dot(c - b) > 0.0, "not strictly convex: {o:?}");
                for p in &pts {
                    assert!((b - a).perp_dot(*p - a) >= -1e-4, "{p} outside {o:?}");
                }
            }
            // The diagonal box (the one xatlas would turn it to) is larger than the box.
            let span = |f: &dyn Fn(&Vec2) -> f32| {
                let v: Vec<f32> = o.iter().map(f).collect();
                v.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b))
                    - v.iter().fold(f32::INFINITY, |a, &b| a.min(b))
            };
            let turned = span(&|p| p.x + p.y) * span(&|p| p.y - p.x) / 2.0;
            assert!(turned > wf * hf, "{o:?}: diagonal box {turned}");
            assert!(min_width(&o) >= 1.0);
            if !sliver && n >= 12 && rx > 8.0 && ry > 8.0 && (rx / ry - 1.0).abs() < 0.2 {
                let area: f32 = (1..m - 1)
                    .map(|k| (o[k] - o[0]).perp_dot(o[k + 1] - o[0]) * 0.5)
                    .sum();
                round_saved.push(1.0 - area / (wf * hf));
            }
        }
        // Round charts of 16+ texels lose their corners: a disc's octagon is 17 % smaller than
        // its square, less the cuts' rounding to whole texels (31 cases here: 15.8 % at least).
        assert!(round_saved.len() >= 10, "{} round cases", round_saved.len());
        let least = round_saved.iter().fold(1.0f32, |a, &b| a.min(b));
        assert!(least > 0.12, "a round chart's outline saved only {least}");
        // A chart that reaches every corner keeps its box.
        let filled = [
            Vec2::ZERO,
            Vec2::new(6.0, 0.0),
            Vec2::new(6.0, 5.0),
            Vec2::new(0.0, 5.0),
        ];
        assert_eq!(outline_of(&filled).1, filled.to_vec());
    }

    #[test]
    fn a_placed_copy_follows_its_outlines() {
        let l = block();
        // Chart 0 turned a quarter turn and moved to (100.5, 40.5) (xatlas places charts on
        // half texels): (x, y) ↦ (100.5 + y, 49.5 − x); chart 1 mirrored onto page 2 at
        // (7.5, 3): (x, y) ↦ (7.5 + x, 5 − y).
        let a = |p: Vec2| Vec2::new(100.5 + p.y, 40.5 + 9.0 - p.x);
        let b = |p: Vec2| Vec2::new(7.5 + p.x, 3.0 + 2.0 - p.y);
        let moved = |fa: &dyn Fn(Vec2) -> Vec2, fb: &dyn Fn(Vec2) -> Vec2| -> Vec<Vec2> {
            let (i0, i1) = (inset(&l.outlines[0]), inset(&l.outlines[1]));
            i0.into_iter()
                .map(fa)
                .chain(i1.into_iter().map(fb))
                .collect()
        };
        let placed = moved(&a, &b);
        let own = [[10, 11, 12], [13, 14, 15], [13, 15, 16]];
        let c = place(&l, 7, &own, &placed, &[3, 2]).unwrap();
        assert_eq!(c.instance, 7);
        assert_eq!(c.triangles, l.uv.triangles);
        let check = |c: &InstanceUv, fa: &dyn Fn(Vec2) -> Vec2, fb: &dyn Fn(Vec2) -> Vec2| {
            for ((v, o), &k) in c.vertices.iter().zip(&l.uv.vertices).zip(&l.chart) {
                assert_eq!(v.xref, o.xref);
                let (want, page) = if k == 0 { (fa(o.uv), 3) } else { (fb(o.uv), 2) };
                assert_eq!(v.page, page);
                assert!(v.uv.distance(want) < 1e-4, "{v:?} vs {want}");
            }
        };
        // The move itself, not the fit to the inset corners: exact.
        check(&c, &a, &b);
        for (v, o) in c.vertices.iter().zip(&l.uv.vertices) {
            let want = if o.xref < 13 { a(o.uv) } else { b(o.uv) };
            assert_eq!(v.uv, want);
        }
        // Moved by a third of a texel (not xatlas's half): followed as placed.
        let third = |p: Vec2| a(p) + Vec2::new(0.3, -0.3);
        check(
            &place(&l, 7, &own, &moved(&third, &b), &[3, 2]).unwrap(),
            &third,
            &b,
        );
        // Stretched as xatlas stretches a turned chart to whole texels across (chart 0 by
        // 10/9 along its x): followed; stretched twice over: refused.
        let stretched = |p: Vec2| a(Vec2::new(p.x * 10.0 / 9.0, p.y));
        let s = place(&l, 7, &own, &moved(&stretched, &b), &[3, 2]).unwrap();
        check(&s, &stretched, &b);
        let twice = |p: Vec2| a(p * 2.0);
        assert!(place(&l, 7, &own, &moved(&twice, &b), &[3, 2]).is_none());
        // Shrunk or sheared by the packer, or corners missing: refused.
        let half = |p: Vec2| a(p * 0.5);
        assert!(place(&l, 7, &own, &moved(&half, &b), &[3, 2]).is_none());
        let mut sheared = placed.clone();
        sheared[6].x += 1.0;
        assert!(place(&l, 7, &own, &sheared, &[3, 2]).is_none());
        assert!(place(&l, 7, &own, &placed[..5], &[3]).is_none());
        // A mirrored copy's triangles wind the other way: its UV triangles follow them.
        let mirrored = [[10, 12, 11], [13, 15, 14], [13, 16, 15]];
        let m = place(&l, 7, &mirrored, &placed, &[3, 2]).unwrap();
        assert_eq!(m.triangles, vec![[0, 2, 1], [3, 5, 4], [3, 6, 5]]);
        // Triangles that join other vertices: refused.
        let other = [[10, 11, 13], [13, 14, 15], [13, 15, 16]];
        assert!(place(&l, 7, &other, &placed, &[3, 2]).is_none());
    }

    #[test]
    fn copies_share_one_chart_layout_and_never_a_texel() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/arena.gltf");
        let mut scene = crate::scene::load(&path).unwrap();
        let g = grid(12);
        assert!(g.triangles.len() >= MIN_TRIANGLES);
        let r = Mat3::from_rotation_y(0.9);
        scene.instances = vec![
            moved(&g, |p| p + Vec3::new(-3.0, 0.0, 0.0)),
            moved(&g, |p| r * p + Vec3::new(0.0, 0.0, 3.0)),
            // Mirrored, wound the other way as the loader leaves a mirrored instance.
            MeshInstance {
                triangles: g.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
                ..moved(&g, |p| Vec3::new(-p.x, p.y, p.z) + Vec3::new(3.0, 0.0, 0.0))
            },
            // A copy half as large again (the largest: the one the others share, at 2/3).
            moved(&g, |p| r * p * 1.5 + Vec3::new(0.0, 0.0, -3.0)),
            // Not a copy: stretched along x.
            moved(&g, |p| {
                Vec3::new(p.x * 1.5, p.y, p.z) + Vec3::new(4.0, 0.0, -4.0)
            }),
        ];
        let opts = super::super::UnwrapOptions {
            texel_density: 40.0,
            page_size: 256,
            padding: 2,
            keep_uvs: false,
        };
        let c = classes(&scene, &[0, 1, 2, 3, 4], 40.0);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].members, vec![3, 0, 1, 2]);
        for (s, want) in c[0]
            .scales
            .iter()
            .zip([1.0, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0])
        {
            assert!((s - want).abs() < 1e-6, "{:?}", c[0].scales);
        }
        // The shape's charts, as the unwrap lays them: some with corners cut, so the copies
        // below are packed as octagons and the like, not only rectangles.
        let one = [super::super::Item::Charted(0)];
        let mut own = super::super::unwrap_group(&scene, &one, &[], &opts, 1, true).unwrap();
        let (uv, charts) = (own.uvs.pop().unwrap(), own.charts.pop().unwrap());
        let shape = layout(uv, &charts, own.unpacked, 250).unwrap();
        let cut = shape.outlines.iter().filter(|o| o.len() > 4).count();
        assert!(
            cut > 0,
            "no chart of {} has a corner cut",
            shape.rects.len()
        );
        let atlas = super::super::unwrap(&scene, &opts, &mut Vec::new()).unwrap();
        assert_eq!(atlas.instances.len(), 5);
        assert_eq!(atlas.shared_charts, 4);
        for iu in &atlas.instances {
            assert_eq!(
                iu.triangles.len(),
                g.triangles.len(),
                "every triangle placed"
            );
            // Each UV triangle's corners are its face's vertices in the instance's winding.
            let own = &scene.instances[iu.instance].triangles;
            for (t, &f) in iu.triangles.iter().zip(&iu.faces) {
                assert_eq!(t.map(|k| iu.vertices[k as usize].xref), own[f as usize]);
            }
        }
        let edges = |iu: &InstanceUv| -> Vec<f32> {
            iu.triangles
                .iter()
                .flat_map(|t| {
                    let p = t.map(|k| iu.vertices[k as usize].uv);
                    let mut e = [
                        p[0].distance(p[1]),
                        p[1].distance(p[2]),
                        p[2].distance(p[0]),
                    ];
                    e.sort_by(f32::total_cmp);
                    e
                })
                .collect()
        };
        // The copies' charts are the largest one's at 2/3 its size, moved rigidly: every UV edge
        // the same length in the three, 2/3 of the largest's.
        let first = edges(&atlas.instances[0]);
        let largest = edges(&atlas.instances[3]);
        assert_eq!(atlas.instances[3].faces, atlas.instances[0].faces);
        for (a, b) in first.iter().zip(&largest) {
            assert!((a - b * 2.0 / 3.0).abs() < 1e-3, "{a} vs {b}");
        }
        for c in &atlas.instances[1..3] {
            assert_eq!(c.faces, atlas.instances[0].faces);
            for (a, b) in first.iter().zip(edges(c)) {
                assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            }
        }
        // Each at its own size: the larger copy 1.5² the texels.
        let area = |iu: &InstanceUv| -> f32 {
            iu.triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|k| iu.vertices[k as usize].uv);
                    (b - a).perp_dot(c - a).abs() * 0.5
                })
                .sum()
        };
        let ratio = area(&atlas.instances[3]) / area(&atlas.instances[0]);
        assert!((ratio - 2.25).abs() < 0.05, "area ratio {ratio}");
        // (Stretching flattens the bumps along x: its own surface's area ratio, not 1.5.)
        let surface = scene.instances[4].area() / scene.instances[0].area();
        let ratio = area(&atlas.instances[4]) / area(&atlas.instances[0]);
        assert!(
            (ratio as f64 / surface - 1.0).abs() < 0.05,
            "{ratio} vs {surface}"
        );
        // Every copy has texels of its own.
        let s = crate::raster::rasterize_traced(&scene, &atlas, 4);
        let mut per = [0usize; 5];
        for t in &s.texels {
            let o = &s.origins[t.first as usize..(t.first + t.count) as usize];
            assert!(o.iter().all(|x| x.instance == o[0].instance), "texel {t:?}");
            per[o[0].instance as usize] += 1;
        }
        // About 40 × 40 texels a copy (the bumps add area), 60 × 60 for the larger one, and for
        // the stretched one by its surface.
        for (i, &n) in per.iter().enumerate() {
            let want = [1600.0, 1600.0, 1600.0, 3600.0, 1600.0 * surface as f32][i];
            assert!(
                n as f32 > want && (n as f32) < want * 1.4,
                "instance {i}: {n} texels"
            );
        }
    }
}
