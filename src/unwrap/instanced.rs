//! Congruent instances share one chart layout. A level that places the same shape many times
//! (props; the 98 identical spheres of metal_rough_spheres_notex) pays xatlas's charting once per
//! shape instead of once per copy — charting is xatlas's slow part (one 10.6 k-triangle sphere:
//! 2.8 s on this machine's two cores). Every copy still gets texels of its own: the shape is
//! unwrapped alone, each of its charts boxed in a rectangle of whole texels, and each copy
//! enters the level's atlas as a *proxy*, one flat rectangle per chart, which xatlas packs like
//! any other charts; each chart is then moved rigidly to where xatlas put its rectangle. A
//! rectangle covers every texel its chart touches, so xatlas's padding between charts holds for
//! the moved charts too.
//!
//! Two instances are congruent when their triangles join the same vertices (in either winding:
//! the loader turns a mirrored instance's) and every vertex sits, in texel units (their own
//! texel density), at the same place in a frame both define the same way: a copy under any
//! rotation, reflection or translation. The shared layout then maps each of the copy's triangles
//! with the distortion it has on the original's.

use super::{InstanceUv, UvVertex};
use crate::scene::{MeshInstance, Scene};
use glam::{DVec2, Vec2};
use std::collections::BTreeMap;

/// Shapes smaller than this are charted per copy: xatlas charts them in milliseconds, and its
/// packing of their charts one by one is tighter than rectangles around the charts.
pub(super) const MIN_TRIANGLES: usize = 256;

/// Tolerance on congruence, relative to the shape's size and absolute (texels): a vertex may sit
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
    /// For each of `uv.vertices`, its chart (an index into `rects`).
    pub chart: Vec<u32>,
    pub uv: InstanceUv,
}

/// The baked instances that share their shape with another, in classes of congruent copies
/// (each class in instance order, the classes in the order of their first member). Shapes under
/// [`MIN_TRIANGLES`] triangles are left out.
pub(super) fn classes(scene: &Scene, baked: &[usize], density: f32) -> Vec<Vec<usize>> {
    // Candidates by exact topology first (a hash of each triangle's vertices and the vertex
    // count), so the geometric comparison runs only between copies that may match.
    let mut buckets: BTreeMap<(u128, usize, u32), Vec<usize>> = BTreeMap::new();
    for &i in baked {
        let inst = &scene.instances[i];
        if inst.triangles.len() < MIN_TRIANGLES {
            continue;
        }
        let sorted: Vec<[u32; 3]> = inst.triangles.iter().map(|&t| sorted(t)).collect();
        let h = xxhash_rust::xxh3::xxh3_128(bytemuck::cast_slice(&sorted));
        let s = inst.texel_density.unwrap_or(density);
        buckets
            .entry((h, inst.positions.len(), s.to_bits()))
            .or_default()
            .push(i);
    }
    let mut out: Vec<Vec<usize>> = Vec::new();
    for (&(_, _, s), members) in &buckets {
        let s = f32::from_bits(s) as f64;
        let mut split: Vec<Vec<usize>> = Vec::new();
        for &i in members {
            let inst = &scene.instances[i];
            match split
                .iter_mut()
                .find(|c| congruent(&scene.instances[c[0]], inst, s))
            {
                Some(c) => c.push(i),
                None => split.push(vec![i]),
            }
        }
        out.extend(split.into_iter().filter(|c| c.len() >= 2));
    }
    out.sort_by_key(|c| c[0]);
    out
}

/// Whether `b` is a rigid copy (reflections included) of `a` at `s` texels per unit: the same
/// triangles, and every vertex at the same place in a frame both copies define the same way
/// (from their first vertex, the vertex farthest from it, and the vertex farthest from the line
/// through those two; the third axis's sign free, for a mirror image).
fn congruent(a: &MeshInstance, b: &MeshInstance, s: f64) -> bool {
    let same_faces = a.triangles.len() == b.triangles.len()
        && a.triangles
            .iter()
            .zip(&b.triangles)
            .all(|(&x, &y)| sorted(x) == sorted(y));
    if !same_faces || a.positions.len() != b.positions.len() {
        return false;
    }
    let used = || a.triangles.iter().flatten().map(|&k| k as usize);
    let p = |m: &MeshInstance, k: usize| m.positions[k].as_dvec3() * s;
    let o = a.triangles[0][0] as usize;
    let far = used()
        .max_by(|&i, &j| {
            p(a, o)
                .distance(p(a, i))
                .total_cmp(&p(a, o).distance(p(a, j)))
        })
        .expect("triangles");
    let e1 = (p(a, far) - p(a, o)).normalize_or_zero();
    let off = |k: usize| {
        let d = p(a, k) - p(a, o);
        (d - e1 * d.dot(e1)).length()
    };
    let side = used()
        .max_by(|&i, &j| off(i).total_cmp(&off(j)))
        .expect("triangles");
    let frame = |m: &MeshInstance| {
        let x = (p(m, far) - p(m, o)).normalize_or_zero();
        let d = p(m, side) - p(m, o);
        let y = (d - x * d.dot(x)).normalize_or_zero();
        (x, y, x.cross(y))
    };
    let ((ax, ay, az), (bx, by, bz)) = (frame(a), frame(b));
    if ax == glam::DVec3::ZERO || ay == glam::DVec3::ZERO {
        return false;
    }
    let tol = REL * p(a, o).distance(p(a, far)) + ABS;
    let (mut same, mut mirrored) = (true, true);
    for k in used() {
        let (da, db) = (p(a, k) - p(a, o), p(b, k) - p(b, o));
        let plane = (da.dot(ax) - db.dot(bx)).hypot(da.dot(ay) - db.dot(by));
        let (za, zb) = (da.dot(az), db.dot(bz));
        same &= plane.hypot(za - zb) <= tol;
        mirrored &= plane.hypot(za + zb) <= tol;
        if !same && !mirrored {
            return false;
        }
    }
    true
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
    Some(Layout { rects, chart, uv })
}

/// The proxy xatlas packs for one copy: each chart's rectangle, in the plane z = 0 with gaps
/// between them (so xatlas neither welds nor joins them), as (positions, normals, indices) in
/// texel units. Rectangle r's corners are vertices 4r … 4r + 3 in the order (0, 0), (w, 0),
/// (w, h), (0, h) of its own frame; its triangles are 2r and 2r + 1. The rectangles are laid in
/// rows of at most [`PROXY_ROW`] texels, so the coordinates stay small (xatlas computes in f32).
pub(super) fn proxy(l: &Layout) -> (Vec<f32>, Vec<f32>, Vec<u32>) {
    let mut pos = Vec::with_capacity(l.rects.len() * 12);
    let mut idx = Vec::with_capacity(l.rects.len() * 6);
    let (mut x, mut y, mut row_h) = (0u32, 0u32, 0u32);
    for (r, &[w, h]) in l.rects.iter().enumerate() {
        if x > 0 && x + w > PROXY_ROW {
            (x, y, row_h) = (0, y + row_h + 2, 0);
        }
        let [x0, y0, x1, y1] = [x, y, x + w, y + h].map(|v| v as f32);
        pos.extend_from_slice(&[x0, y0, 0.0, x1, y0, 0.0, x1, y1, 0.0, x0, y1, 0.0]);
        let b = 4 * r as u32;
        idx.extend_from_slice(&[b, b + 1, b + 2, b, b + 2, b + 3]);
        x += w + 2;
        row_h = row_h.max(h);
    }
    let nrm = [0.0, 0.0, 1.0].repeat(4 * l.rects.len());
    (pos, nrm, idx)
}

/// The copy `instance`'s unwrap: each chart of `layout` moved where xatlas put its rectangle,
/// whose corners (vertices 4r … 4r + 3 of [`proxy`]) came out at `corners[4r..4r + 4]` on
/// `pages[r]`, and each UV triangle's corners in the order of the copy's own `triangles` (a
/// mirrored copy's winding is the original's reversed; raster takes the face normal from it).
/// `None` unless xatlas moved every rectangle rigidly (rotated, reflected or translated, not
/// scaled or sheared).
pub(super) fn place(
    layout: &Layout,
    instance: usize,
    triangles: &[[u32; 3]],
    corners: &[Vec2],
    pages: &[u32],
) -> Option<InstanceUv> {
    if corners.len() != 4 * layout.rects.len() || pages.len() != layout.rects.len() {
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
    for (&[w, h], c) in layout.rects.iter().zip(corners.chunks_exact(4)) {
        let [p0, p1, p2, p3] = [c[0], c[1], c[2], c[3]].map(|c| c.as_dvec2());
        let (w, h) = (w as f64, h as f64);
        let ax = (p1 - p0) / w;
        let ay = (p3 - p0) / h;
        let rigid = (ax.length() - 1.0).abs() < 1e-3
            && (ay.length() - 1.0).abs() < 1e-3
            && ax.dot(ay).abs() < 1e-3
            && (p0 + ax * w + ay * h).distance(p2) < 1e-2;
        if !rigid {
            return None;
        }
        maps.push((p0, ax, ay));
    }
    Some(InstanceUv {
        instance,
        vertices: layout
            .uv
            .vertices
            .iter()
            .zip(&layout.chart)
            .map(|(v, &c)| {
                let (p0, ax, ay) = maps[c as usize];
                let q: DVec2 = p0 + ax * v.uv.x as f64 + ay * v.uv.y as f64;
                UvVertex {
                    xref: v.xref,
                    page: pages[c as usize],
                    uv: q.as_vec2(),
                }
            })
            .collect(),
        triangles: uv_triangles,
        faces: layout.uv.faces.clone(),
    })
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
    fn copies_under_rotation_reflection_and_translation_are_congruent() {
        let a = grid(12);
        let r = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
        let rotated = moved(&a, |p| r * p + Vec3::new(5.0, -3.0, 2.0));
        let mut mirrored = moved(&a, |p| Vec3::new(-p.x, p.y, p.z) + Vec3::X * 40.0);
        for t in &mut mirrored.triangles {
            t.swap(1, 2);
        }
        assert!(congruent(&a, &rotated, 100.0));
        assert!(congruent(&a, &mirrored, 100.0));
        assert!(congruent(&a, &moved(&mirrored, |p| r * p), 100.0));
    }

    #[test]
    fn scaled_stretched_or_folded_copies_are_not() {
        let a = grid(12);
        let scaled = moved(&a, |p| p * 1.01);
        let stretched = moved(&a, |p| Vec3::new(p.x * 1.002, p.y, p.z));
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
        assert!(!congruent(&a, &scaled, 100.0));
        assert!(!congruent(&a, &stretched, 100.0));
        assert!(!congruent(&a, &moved(&a, fold), 100.0));
        assert!(!congruent(&a, &moved(&a, hinge), 100.0));
        // Other triangles, same positions.
        let mut other = a.clone();
        other.triangles[0][2] = other.triangles[5][2];
        assert!(!congruent(&a, &other, 100.0));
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
    fn charts_are_rectangles_of_whole_texels() {
        let l = block();
        assert_eq!(l.rects, vec![[9, 6], [4, 2]]);
        assert_eq!(l.chart, vec![0, 0, 0, 1, 1, 1, 1]);
        // Moved by whole texels only: the charts keep their place within texels.
        assert_eq!(l.uv.vertices[0].uv, Vec2::new(0.25, 0.5));
        assert_eq!(l.uv.vertices[3].uv, Vec2::new(0.5, 0.0));
        // A chart too large, triangles unplaced, or a triangle across charts: no layout.
        let charts = [5, 5, 5, 2, 2, 2, 2];
        assert!(layout(block().uv, &charts, 0, 8).is_none());
        assert!(layout(block().uv, &charts, 1, 64).is_none());
        assert!(layout(block().uv, &[5, 5, 2, 2, 2, 2, 2], 0, 64).is_none());
        // The proxy: one rectangle per chart, apart, corners in order.
        let (pos, nrm, idx) = proxy(&l);
        assert_eq!(pos.len(), 8 * 3);
        assert_eq!(nrm.len(), pos.len());
        assert_eq!(idx, vec![0, 1, 2, 0, 2, 3, 4, 5, 6, 4, 6, 7]);
        assert_eq!(
            &pos[12..24],
            &[
                11.0, 0.0, 0.0, 15.0, 0.0, 0.0, 15.0, 2.0, 0.0, 11.0, 2.0, 0.0
            ]
        );
        // Many charts: rows, every rectangle apart from every other and of its own size.
        let many = Layout {
            rects: (0..500).map(|k| [7 + k % 13, 3 + k % 5]).collect(),
            chart: vec![],
            uv: l.uv.clone(),
        };
        let (pos, _, _) = proxy(&many);
        let boxes: Vec<[f32; 4]> = pos
            .chunks_exact(12)
            .map(|q| [q[0], q[1], q[6], q[7]])
            .collect();
        for (k, b) in boxes.iter().enumerate() {
            assert_eq!([b[2] - b[0], b[3] - b[1]], many.rects[k].map(|v| v as f32));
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

    #[test]
    fn a_placed_copy_follows_its_rectangles_rigidly() {
        let l = block();
        // Chart 0 turned a quarter turn and moved to (100, 40): (x, y) ↦ (100 + y, 40 + w − x);
        // chart 1 mirrored onto page 2 at (7, 3): (x, y) ↦ (7 + x, 3 + h − y).
        let a = |x: f32, y: f32| Vec2::new(100.0 + y, 40.0 + 9.0 - x);
        let b = |x: f32, y: f32| Vec2::new(7.0 + x, 3.0 + 2.0 - y);
        let corners = [
            a(0.0, 0.0),
            a(9.0, 0.0),
            a(9.0, 6.0),
            a(0.0, 6.0),
            b(0.0, 0.0),
            b(4.0, 0.0),
            b(4.0, 2.0),
            b(0.0, 2.0),
        ];
        let own = [[10, 11, 12], [13, 14, 15], [13, 15, 16]];
        let c = place(&l, 7, &own, &corners, &[3, 2]).unwrap();
        assert_eq!(c.instance, 7);
        assert_eq!(c.triangles, l.uv.triangles);
        for ((v, o), &k) in c.vertices.iter().zip(&l.uv.vertices).zip(&l.chart) {
            assert_eq!(v.xref, o.xref);
            let (want, page) = if k == 0 {
                (a(o.uv.x, o.uv.y), 3)
            } else {
                (b(o.uv.x, o.uv.y), 2)
            };
            assert_eq!(v.page, page);
            assert!(v.uv.distance(want) < 1e-4, "{v:?}");
        }
        // Scaled or sheared by the packer, or corners missing: refused.
        let half = corners.map(|c| c * 0.5);
        assert!(place(&l, 7, &own, &half, &[3, 2]).is_none());
        let mut sheared = corners;
        sheared[6].x += 1.0;
        assert!(place(&l, 7, &own, &sheared, &[3, 2]).is_none());
        assert!(place(&l, 7, &own, &corners[..4], &[3]).is_none());
        // A mirrored copy's triangles wind the other way: its UV triangles follow them.
        let mirrored = [[10, 12, 11], [13, 15, 14], [13, 16, 15]];
        let m = place(&l, 7, &mirrored, &corners, &[3, 2]).unwrap();
        assert_eq!(m.triangles, vec![[0, 2, 1], [3, 5, 4], [3, 6, 5]]);
        // Triangles that join other vertices: refused.
        let other = [[10, 11, 13], [13, 14, 15], [13, 15, 16]];
        assert!(place(&l, 7, &other, &corners, &[3, 2]).is_none());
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
            // Not a copy: another size.
            moved(&g, |p| p * 1.5 + Vec3::new(0.0, 0.0, -3.0)),
        ];
        let opts = super::super::UnwrapOptions {
            texel_density: 40.0,
            page_size: 256,
            padding: 2,
            keep_uvs: false,
        };
        assert_eq!(classes(&scene, &[0, 1, 2, 3], 40.0), vec![vec![0, 1, 2]]);
        let atlas = super::super::unwrap(&scene, &opts, &mut Vec::new()).unwrap();
        assert_eq!(atlas.instances.len(), 4);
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
        // The copies' charts are the first's, moved rigidly: every UV edge the same length.
        let first = edges(&atlas.instances[0]);
        for c in &atlas.instances[1..3] {
            assert_eq!(c.faces, atlas.instances[0].faces);
            for (a, b) in first.iter().zip(edges(c)) {
                assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            }
        }
        // The larger one is charted at its own size: 1.5² the texels.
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
        // Every copy has texels of its own.
        let s = crate::raster::rasterize_traced(&scene, &atlas, 4);
        let mut per = [0usize; 4];
        for t in &s.texels {
            let o = &s.origins[t.first as usize..(t.first + t.count) as usize];
            assert!(o.iter().all(|x| x.instance == o[0].instance), "texel {t:?}");
            per[o[0].instance as usize] += 1;
        }
        // About 40 × 40 texels a copy (the bumps add area), 60 × 60 for the larger one.
        for (i, &n) in per.iter().enumerate() {
            let want = if i == 3 { 3600.0 } else { 1600.0 };
            assert!(
                n as f32 > want && (n as f32) < want * 1.4,
                "instance {i}: {n} texels"
            );
        }
    }
}
