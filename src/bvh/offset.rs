//! Shadow-ray origins offset off the surface without a fixed epsilon (Wächter & Binder,
//! "A Fast and Robust Method for Avoiding Self-Intersection", Ray Tracing Gems, 2019, ch. 6).
//! Mirrored in `shaders/occlusion.wgsl` (`offset_ray_origin`).
//!
//! Far from the origin the offset is a number of ULPs of each coordinate (so it grows with the
//! coordinate's magnitude, as the rounding error does); near the origin it is a fixed fraction
//! of the scene's extent, so a millimetre-scale scene and a kilometre-scale scene get the same
//! relative offset. The paper's constants assume a unit-sized scene hit by rays; sample points
//! here come from barycentric interpolation (a few ULPs of error), so 16 ULPs suffice.

use glam::Vec3;

/// ULPs added along the normal, per unit of normal component.
pub const INT_SCALE: f32 = 16.0;

/// Offset `p` along the unit normal `n` (pointing to the side the ray leaves from).
/// `scale` is the scene's extent (bounding-box diagonal).
#[inline]
pub fn offset_ray_origin(p: Vec3, n: Vec3, scale: f32) -> Vec3 {
    let origin = scale * (1.0 / 32.0);
    let float_scale = scale * (1.0 / 16_777_216.0);
    let mut out = p;
    for i in 0..3 {
        let of_i = (INT_SCALE * n[i]) as i32;
        let bits = p[i].to_bits() as i32;
        let moved = f32::from_bits(bits.wrapping_add(if p[i] < 0.0 { -of_i } else { of_i }) as u32);
        out[i] = if p[i].abs() < origin {
            p[i] + float_scale * n[i]
        } else {
            moved
        };
    }
    out
}

#[cfg(test)]
mod offset_test {
    use super::*;

    #[test]
    fn moves_to_the_normal_side_at_every_magnitude() {
        for base in [0.0f32, 1e-3, 1.0, 1e3, 1e5, -1e5] {
            let p = Vec3::new(base, base, base);
            let n = Vec3::new(1.0, 1.0, 1.0).normalize();
            let q = offset_ray_origin(p, n, 10.0);
            assert!((q - p).dot(n) > 0.0, "base {base}");
            let q = offset_ray_origin(p, -n, 10.0);
            assert!((q - p).dot(n) < 0.0, "base {base}");
        }
    }

    #[test]
    fn scale_invariant_near_origin() {
        let n = Vec3::Y;
        let a = offset_ray_origin(Vec3::ZERO, n, 1.0).y;
        let b = offset_ray_origin(Vec3::ZERO, n, 1000.0).y;
        assert!((b / a - 1000.0).abs() < 1e-2);
    }
}
