//! Watertight ray/triangle test (Woop, Benthin & Wald, "Watertight Ray/Triangle Intersection",
//! JCGT 2013). `shaders/occlusion.wgsl` mirrors `WatertightRay::new` and `intersect` line for line.
//!
//! obvhs's own `Triangle::intersect` is not watertight (rays can slip between two triangles
//! sharing an edge), which shows up as light leaking through closed geometry: this test is used
//! instead on both backends. The double-precision fallback of the paper (for edge functions that
//! are exactly zero) is left out on purpose so that CPU and GPU agree bit for bit in the sign
//! tests; a ray through a shared edge then counts as a hit on both triangles, which is the
//! conservative answer for an occlusion query.

use glam::{Vec3A, Vec4};

/// A ray transformed once into the shear space of the watertight test.
///
/// The paper permutes coordinates per ray (z = the direction's largest axis) and shears x and
/// y; here that permutation and shear are three row vectors, so each vertex is transformed with
/// three dot products instead of indexing coordinates by a runtime axis (which costs a store and
/// a load per access). Each row has one 1 (or `sz`) and at most one `-s`, so the dot product adds
/// exact zeros to the paper's `a[kx] - sx·a[kz]`: the same value, bit for bit, as the WGSL.
#[derive(Clone, Copy, Debug)]
pub struct WatertightRay {
    pub origin: Vec3A,
    /// v ↦ v[kx] − sx·v[kz]
    pub row_x: Vec3A,
    /// v ↦ v[ky] − sy·v[kz]
    pub row_y: Vec3A,
    /// v ↦ sz·v[kz]
    pub row_z: Vec3A,
    pub tmax: f32,
}

impl WatertightRay {
    #[inline]
    pub fn new(origin: Vec3A, dir: Vec3A, tmax: f32) -> Self {
        let a = dir.abs();
        // The dimension where the direction is largest becomes z; x and y follow cyclically,
        // swapped when dir[kz] < 0 to keep the sheared triangle's winding.
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let (dz, d1, d2) = match kz {
            0 => (dir.x, dir.y, dir.z),
            1 => (dir.y, dir.z, dir.x),
            _ => (dir.z, dir.x, dir.y),
        };
        // (dir[kx], dir[ky]) and the unit vectors of kx, ky, kz.
        let (e0, e1, e2) = (Vec3A::X, Vec3A::Y, Vec3A::Z);
        let (ez, e_1, e_2) = match kz {
            0 => (e0, e1, e2),
            1 => (e1, e2, e0),
            _ => (e2, e0, e1),
        };
        let (dx, dy, ex, ey) = if dz < 0.0 {
            (d2, d1, e_2, e_1)
        } else {
            (d1, d2, e_1, e_2)
        };
        let (sx, sy, sz) = (dx / dz, dy / dz, 1.0 / dz);
        WatertightRay {
            origin,
            row_x: ex - ez * sx,
            row_y: ey - ez * sy,
            row_z: ez * sz,
            tmax,
        }
    }

    /// Distance to the triangle along the ray, or `f32::INFINITY` for a miss. Hits are accepted
    /// in the open interval (0, tmax); both faces count (occluders have no back-face culling).
    #[inline]
    pub fn intersect(&self, v0: Vec3A, v1: Vec3A, v2: Vec3A) -> f32 {
        let a = v0 - self.origin;
        let b = v1 - self.origin;
        let c = v2 - self.origin;
        let (ax, ay) = (a.dot(self.row_x), a.dot(self.row_y));
        let (bx, by) = (b.dot(self.row_x), b.dot(self.row_y));
        let (cx, cy) = (c.dot(self.row_x), c.dot(self.row_y));
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return f32::INFINITY;
        }
        let mut det = u + v + w;
        if det == 0.0 {
            return f32::INFINITY;
        }
        let az = a.dot(self.row_z);
        let bz = b.dot(self.row_z);
        let cz = c.dot(self.row_z);
        let mut t = u * az + v * bz + w * cz;
        if det < 0.0 {
            det = -det;
            t = -t;
        }
        if t <= 0.0 || t >= self.tmax * det {
            return f32::INFINITY;
        }
        t / det
    }
}

/// The watertight test four lanes at once, from each lane's sheared vertex coordinates (`x[k]`,
/// `y[k]` for vertex k; `z` computed only if some lane may hit): [`WatertightRay::intersect`]'s
/// steps in its order, so each lane is that function's answer bit for bit (∞ for a miss). Used
/// for four triangles against one ray (the wide BVH's leaves) and one triangle against four
/// rays ([`WatertightRays4`]).
#[inline(always)]
pub(crate) fn intersect_lanes(
    x: [Vec4; 3],
    y: [Vec4; 3],
    z: impl FnOnce() -> [Vec4; 3],
    tmax: Vec4,
) -> Vec4 {
    let ([ax, bx, cx], [ay, by, cy]) = (x, y);
    let u = cx * by - cy * bx;
    let v = ax * cy - ay * cx;
    let w = bx * ay - by * ax;
    let zero = Vec4::ZERO;
    let mixed = (u.cmplt(zero) | v.cmplt(zero) | w.cmplt(zero))
        & (u.cmpgt(zero) | v.cmpgt(zero) | w.cmpgt(zero));
    if mixed.all() {
        // The common case: every lane passes outside its triangle.
        return Vec4::INFINITY;
    }
    let det = u + v + w;
    let [az, bz, cz] = z();
    let t = u * az + v * bz + w * cz;
    let flip = det.cmplt(zero);
    let (det, t) = (Vec4::select(flip, -det, det), Vec4::select(flip, -t, t));
    let miss = mixed | det.cmpeq(zero) | t.cmple(zero) | t.cmpge(tmax * det);
    Vec4::select(miss, Vec4::INFINITY, t / det)
}

/// Four rays from one origin (validity's probes), each sheared its own way, tested against one
/// triangle at a time: lane r is ray r.
pub struct WatertightRays4 {
    origin: Vec3A,
    /// `rows[r][axis]`, lane by lane: row_x, row_y, row_z of each ray.
    rows: [[Vec4; 3]; 3],
    tmax: Vec4,
}

impl WatertightRays4 {
    /// `rays` must share their origin.
    pub fn new(rays: &[WatertightRay; 4]) -> Self {
        let lanes = |f: &dyn Fn(&WatertightRay) -> Vec3A| {
            let r = rays.map(|r| f(&r));
            [
                Vec4::new(r[0].x, r[1].x, r[2].x, r[3].x),
                Vec4::new(r[0].y, r[1].y, r[2].y, r[3].y),
                Vec4::new(r[0].z, r[1].z, r[2].z, r[3].z),
            ]
        };
        debug_assert!(rays.iter().all(|r| r.origin == rays[0].origin));
        WatertightRays4 {
            origin: rays[0].origin,
            rows: [
                lanes(&|r| r.row_x),
                lanes(&|r| r.row_y),
                lanes(&|r| r.row_z),
            ],
            tmax: Vec4::new(rays[0].tmax, rays[1].tmax, rays[2].tmax, rays[3].tmax),
        }
    }

    /// Each ray's distance to the triangle (∞ for a miss), as [`WatertightRay::intersect`].
    #[inline]
    pub fn intersect(&self, v0: Vec3A, v1: Vec3A, v2: Vec3A) -> Vec4 {
        let p = [v0 - self.origin, v1 - self.origin, v2 - self.origin];
        let dot = |p: Vec3A, r: &[Vec4; 3]| {
            Vec4::splat(p.x) * r[0] + Vec4::splat(p.y) * r[1] + Vec4::splat(p.z) * r[2]
        };
        let [rx, ry, rz] = &self.rows;
        intersect_lanes(
            p.map(|p| dot(p, rx)),
            p.map(|p| dot(p, ry)),
            || p.map(|p| dot(p, rz)),
            self.tmax,
        )
    }
}

#[cfg(test)]
mod triangle_test {
    use super::*;
    use glam::vec3a;

    #[test]
    fn hits_inside_and_misses_outside() {
        let (v0, v1, v2) = (vec3a(0., 0., 0.), vec3a(1., 0., 0.), vec3a(0., 1., 0.));
        let r = WatertightRay::new(vec3a(0.2, 0.2, 1.0), vec3a(0., 0., -1.), 10.0);
        assert!((r.intersect(v0, v1, v2) - 1.0).abs() < 1e-6);
        let r = WatertightRay::new(vec3a(0.8, 0.8, 1.0), vec3a(0., 0., -1.), 10.0);
        assert_eq!(r.intersect(v0, v1, v2), f32::INFINITY);
        // Beyond tmax.
        let r = WatertightRay::new(vec3a(0.2, 0.2, 1.0), vec3a(0., 0., -1.), 0.5);
        assert_eq!(r.intersect(v0, v1, v2), f32::INFINITY);
        // Behind the origin.
        let r = WatertightRay::new(vec3a(0.2, 0.2, 1.0), vec3a(0., 0., 1.), 10.0);
        assert_eq!(r.intersect(v0, v1, v2), f32::INFINITY);
    }

    /// The paper's form, indexing coordinates by the permuted axes (as shaders/occlusion.wgsl
    /// does), written out independently of `WatertightRay`.
    fn paper(o: Vec3A, d: Vec3A, tmax: f32, v: [Vec3A; 3]) -> f32 {
        let a = d.abs();
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let (sx, sy, sz) = (d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]);
        let p = v.map(|v| v - o);
        let x = p.map(|p| p[kx] - sx * p[kz]);
        let y = p.map(|p| p[ky] - sy * p[kz]);
        let u = x[2] * y[1] - y[2] * x[1];
        let vv = x[0] * y[2] - y[0] * x[2];
        let w = x[1] * y[0] - y[1] * x[0];
        if (u < 0.0 || vv < 0.0 || w < 0.0) && (u > 0.0 || vv > 0.0 || w > 0.0) {
            return f32::INFINITY;
        }
        let mut det = u + vv + w;
        if det == 0.0 {
            return f32::INFINITY;
        }
        let z = p.map(|p| sz * p[kz]);
        let mut t = u * z[0] + vv * z[1] + w * z[2];
        if det < 0.0 {
            det = -det;
            t = -t;
        }
        if t <= 0.0 || t >= tmax * det {
            return f32::INFINITY;
        }
        t / det
    }

    #[test]
    fn row_form_matches_the_papers_indexed_form_bit_for_bit() {
        let mut unit = crate::lights::unit_stream(7);
        let mut r = || unit() * 2.0 - 1.0;
        let mut hits = 0;
        for _ in 0..200_000 {
            let o = vec3a(r(), r(), r()) * 3.0;
            let mut d = vec3a(r(), r(), r());
            // Axis-aligned and sign-mixed directions too, where the permutation matters most.
            if r() > 0.8 {
                d = vec3a(0.0, d.y.signum(), 0.0);
            }
            let d = d.normalize();
            let v = [
                vec3a(r(), r(), r()),
                vec3a(r(), r(), r()),
                vec3a(r(), r(), r()),
            ];
            let a = WatertightRay::new(o, d, 5.0).intersect(v[0], v[1], v[2]);
            let b = paper(o, d, 5.0, v);
            assert_eq!(a.to_bits(), b.to_bits(), "o {o} d {d} v {v:?}");
            hits += a.is_finite() as u32;
        }
        assert!(hits > 500, "the case must exercise hits, got {hits}");
    }

    /// Four rays from one origin against one triangle: each lane is the one-ray test's answer
    /// bit for bit, with axis-aligned rays among them (their shear differs from their lane
    /// neighbours').
    #[test]
    fn four_rays_at_once_answer_what_each_alone_answers() {
        let mut unit = crate::lights::unit_stream(9);
        let mut r = || unit() * 2.0 - 1.0;
        let mut hits = 0;
        for k in 0..50_000 {
            let o = vec3a(r(), r(), r()) * 2.0;
            let v = [
                vec3a(r(), r(), r()),
                vec3a(r(), r(), r()),
                vec3a(r(), r(), r()),
            ];
            let rays: [WatertightRay; 4] = std::array::from_fn(|j| {
                let d = if (k + j) % 7 == 0 {
                    [Vec3A::X, Vec3A::NEG_Y, Vec3A::Z][j % 3]
                } else {
                    // Towards the triangle, jittered: most lanes hit or graze it.
                    (v[0] + v[1] + v[2]) / 3.0 - o + vec3a(r(), r(), r()) * 0.4
                };
                WatertightRay::new(o, d.normalize(), 1.0 + 4.0 * r().abs())
            });
            let four = WatertightRays4::new(&rays)
                .intersect(v[0], v[1], v[2])
                .to_array();
            for j in 0..4 {
                let one = rays[j].intersect(v[0], v[1], v[2]);
                assert_eq!(four[j].to_bits(), one.to_bits(), "case {k} lane {j}");
                hits += one.is_finite() as u32;
            }
        }
        assert!(hits > 20_000, "the case must exercise hits, got {hits}");
    }

    #[test]
    fn rays_through_a_shared_edge_never_slip_through() {
        // Two triangles sharing the diagonal of a unit quad, far from the origin; rays aimed
        // exactly at the diagonal must hit at least one of them.
        let o = vec3a(1.0e5, 3.0, -7.0e4);
        let q = [
            o,
            o + vec3a(1., 0., 0.),
            o + vec3a(1., 0., 1.),
            o + vec3a(0., 0., 1.),
        ];
        let mut misses = 0;
        for i in 0..=1000 {
            let s = i as f32 / 1000.0;
            let target = q[0] + (q[2] - q[0]) * s;
            let origin = target + vec3a(0.123, 2.0, 0.377);
            let dir = (target - origin).normalize();
            let r = WatertightRay::new(origin, dir, 100.0);
            let h1 = r.intersect(q[0], q[1], q[2]);
            let h2 = r.intersect(q[0], q[2], q[3]);
            if h1.is_infinite() && h2.is_infinite() {
                misses += 1;
            }
        }
        assert_eq!(misses, 0);
    }
}
