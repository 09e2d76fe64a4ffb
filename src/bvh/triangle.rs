//! Watertight ray/triangle test (Woop, Benthin & Wald, "Watertight Ray/Triangle Intersection",
//! JCGT 2013). `shaders/occlusion.wgsl` mirrors `WatertightRay::new` and `intersect` line for line.
//!
//! obvhs's own `Triangle::intersect` is not watertight (rays can slip between two triangles
//! sharing an edge), which shows up as light leaking through closed geometry: this test is used
//! instead on both backends. The double-precision fallback of the paper (for edge functions that
//! are exactly zero) is left out on purpose so that CPU and GPU agree bit for bit in the sign
//! tests; a ray through a shared edge then counts as a hit on both triangles, which is the
//! conservative answer for an occlusion query.

use glam::Vec3A;

/// A ray transformed once into the shear space of the watertight test.
#[derive(Clone, Copy, Debug)]
pub struct WatertightRay {
    pub origin: Vec3A,
    pub kx: usize,
    pub ky: usize,
    pub kz: usize,
    pub sx: f32,
    pub sy: f32,
    pub sz: f32,
    pub tmax: f32,
}

impl WatertightRay {
    pub fn new(origin: Vec3A, dir: Vec3A, tmax: f32) -> Self {
        let a = dir.abs();
        // The dimension where the direction is largest becomes z.
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        // Keep the winding of the sheared triangle.
        if dir[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        WatertightRay {
            origin,
            kx,
            ky,
            kz,
            sx: dir[kx] / dir[kz],
            sy: dir[ky] / dir[kz],
            sz: 1.0 / dir[kz],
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
        let ax = a[self.kx] - self.sx * a[self.kz];
        let ay = a[self.ky] - self.sy * a[self.kz];
        let bx = b[self.kx] - self.sx * b[self.kz];
        let by = b[self.ky] - self.sy * b[self.kz];
        let cx = c[self.kx] - self.sx * c[self.kz];
        let cy = c[self.ky] - self.sy * c[self.kz];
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
        let az = self.sz * a[self.kz];
        let bz = self.sz * b[self.kz];
        let cz = self.sz * c[self.kz];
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
