//! The lighting model, defined once.
//!
//! `shaders/lighting.wgsl` mirrors every function in this file, in the same order and with the
//! same names, so the two can be read side by side. DESIGN.md ("Lighting model") is the source of
//! every formula:
//!
//! ```text
//! E = I_a·K_a + Σ_i f_att,i(d_i) · cone_i · V_i · I_i · colour_i · K_d · max(N·L_i, 0)
//! ```
//!
//! Specular (R·V)^n and atmospheric depth-cueing depend on the viewer: they are the run-time
//! shader's terms and are never baked (the plan reports them as skipped).

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

/// What kind of punctual light (KHR_lights_punctual).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightKind {
    Point,
    Spot,
    Directional,
}

/// How a point or spot light falls off with distance.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum Falloff {
    /// KHR_lights_punctual's recommendation: clamp(1 − (d/range)⁴, 0, 1) / d² (1/d² without range).
    Physical,
    /// The Phong polynomial f_att = min(1 / (c1 + c2·d + c3·d²), 1).
    Polynomial([f32; 3]),
}

/// A light as the scene describes it, in world space.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Light {
    pub name: String,
    pub kind: LightKind,
    pub position: Vec3,
    /// The direction the light shines (unit; spot and directional lights).
    pub direction: Vec3,
    pub color: Vec3,
    pub intensity: f32,
    pub range: Option<f32>,
    pub inner_cone: f32,
    pub outer_cone: f32,
    pub falloff: Falloff,
    /// Sphere-light radius in metres (0 = a point: hard shadows).
    pub radius: f32,
    pub cast_shadows: bool,
}

pub const KIND_POINT: u32 = 0;
pub const KIND_SPOT: u32 = 1;
pub const KIND_DIRECTIONAL: u32 = 2;
pub const FALLOFF_PHYSICAL: u32 = 0;
pub const FALLOFF_POLYNOMIAL: u32 = 1;
pub const FLAG_CASTS_SHADOWS: u32 = 1;

/// The light as both backends consume it: 80 bytes, `repr(C)`, uploaded as-is to the GPU
/// (`struct LightData` in `shaders/lighting.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct LightData {
    pub position: [f32; 3],
    pub kind: u32,
    /// Unit vector the light shines along (spot, directional).
    pub direction: [f32; 3],
    pub radius: f32,
    /// colour × intensity.
    pub radiant: [f32; 3],
    /// 0 = no range window.
    pub range: f32,
    pub atten: [f32; 3],
    pub falloff: u32,
    /// Spot factor a = clamp(cos·scale + offset, 0, 1), glTF sample-viewer form.
    pub cone_scale: f32,
    pub cone_offset: f32,
    pub flags: u32,
    /// Distances below this are clamped before 1/d² (physical falloff only).
    pub min_dist: f32,
}

impl LightData {
    /// Flatten a scene light. `min_dist` is the physical-falloff clamp (see [`min_distance`]).
    pub fn from_light(l: &Light, min_dist: f32) -> Self {
        let (cone_scale, cone_offset) = cone_scale_offset(l.inner_cone, l.outer_cone);
        let (falloff, atten) = match l.falloff {
            Falloff::Physical => (FALLOFF_PHYSICAL, [0.0; 3]),
            Falloff::Polynomial(c) => (FALLOFF_POLYNOMIAL, c),
        };
        LightData {
            position: l.position.to_array(),
            kind: match l.kind {
                LightKind::Point => KIND_POINT,
                LightKind::Spot => KIND_SPOT,
                LightKind::Directional => KIND_DIRECTIONAL,
            },
            direction: l.direction.normalize_or(Vec3::NEG_Z).to_array(),
            radius: if l.kind == LightKind::Directional {
                0.0
            } else {
                l.radius.max(0.0)
            },
            radiant: (l.color * l.intensity).to_array(),
            range: l.range.filter(|r| *r > 0.0).unwrap_or(0.0),
            atten,
            falloff,
            cone_scale,
            cone_offset,
            flags: if l.cast_shadows {
                FLAG_CASTS_SHADOWS
            } else {
                0
            },
            min_dist: min_dist.max(l.radius),
        }
    }

    pub fn casts_shadows(&self) -> bool {
        self.flags & FLAG_CASTS_SHADOWS != 0
    }
}

/// The documented clamp for physical falloff: distances below 1e-4 × the scene's bounding-box
/// diagonal count as that distance. Relative to the scene, so a millimetre level and a kilometre
/// level behave alike; it only matters for a light touching a surface (d → 0), where 1/d² would
/// otherwise be infinite.
pub fn min_distance(scene_diagonal: f32) -> f32 {
    (scene_diagonal * 1e-4).max(f32::MIN_POSITIVE)
}

/// glTF's smooth spot edge in scale/offset form: a = clamp(cos·scale + offset, 0, 1).
/// A hard edge (inner == outer) becomes a very steep ramp instead of a division by zero.
pub fn cone_scale_offset(inner: f32, outer: f32) -> (f32, f32) {
    let cos_outer = outer.cos();
    let cos_inner = inner.min(outer).cos();
    let scale = 1.0 / (cos_inner - cos_outer).max(1e-4);
    (scale, -cos_outer * scale)
}

// ---- Everything below is mirrored in shaders/lighting.wgsl. ----

/// glTF range window: clamp(1 − (d/range)⁴, 0, 1); 1 without a range.
#[inline]
pub fn range_window(d: f32, range: f32) -> f32 {
    if range <= 0.0 {
        return 1.0;
    }
    let r = d / range;
    let r2 = r * r;
    (1.0 - r2 * r2).clamp(0.0, 1.0)
}

/// Physical falloff: window / max(d, min_dist)².
#[inline]
pub fn attenuation_physical(d: f32, range: f32, min_dist: f32) -> f32 {
    let dc = d.max(min_dist);
    range_window(d, range) / (dc * dc)
}

/// Phong's polynomial: min(1 / (c1 + c2·d + c3·d²), 1). Written as a comparison so that a zero
/// denominator (a light touching the surface with c1 = 0) gives 1, never Inf or NaN.
#[inline]
pub fn attenuation_polynomial(d: f32, c: [f32; 3]) -> f32 {
    let denom = c[0] + c[1] * d + c[2] * d * d;
    if denom <= 1.0 { 1.0 } else { 1.0 / denom }
}

/// Spot factor a², with a = clamp(cos(angle from axis)·scale + offset, 0, 1).
#[inline]
pub fn spot_cone(light: &LightData, to_light: Vec3) -> f32 {
    let cd = -Vec3::from(light.direction).dot(to_light);
    let a = (cd * light.cone_scale + light.cone_offset).clamp(0.0, 1.0);
    a * a
}

// ---- Portable transcendentals ---------------------------------------------------------------
// Written in +, −, ×, ÷ and √ only, mirrored in `shaders/lighting.wgsl`, so both backends compute
// the same values. WGSL's built-in atan/acos promise 4096 ULP and sin/cos only 2⁻¹¹ absolute
// (WGSL spec, "Floating Point Accuracy"); the horizon-clipped sphere term below cancels ~40× at
// a light in the receiver's plane, which turned that slack into 3e-4 CPU/GPU differences.

const TAN_PI_12: f32 = 0.267_949_2;
const SQRT_3: f32 = 1.732_050_8;

/// atan(x), |error| < 1e-7 rad: reduced to |w| ≤ tan(π/12) (atan x = π/2 − atan(1/x),
/// atan z = π/6 + atan((√3 z − 1)/(z + √3))), then its Taylor series to w¹³.
#[inline]
pub fn atan_p(x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_6};
    let ax = x.abs();
    let inv = ax > 1.0;
    let z = if inv { 1.0 / ax } else { ax };
    let red = z > TAN_PI_12;
    let w = if red {
        (z * SQRT_3 - 1.0) / (z + SQRT_3)
    } else {
        z
    };
    let w2 = w * w;
    let poly = 1.0
        + w2 * (-1.0 / 3.0
            + w2 * (1.0 / 5.0
                + w2 * (-1.0 / 7.0 + w2 * (1.0 / 9.0 + w2 * (-1.0 / 11.0 + w2 * (1.0 / 13.0))))));
    let mut r = w * poly;
    if red {
        r += FRAC_PI_6;
    }
    if inv {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 { -r } else { r }
}

/// acos(y) for y in [−1, 1] as 2·atan(√(1−y)/√(1+y)).
#[inline]
pub fn acos_p(y: f32) -> f32 {
    let y = y.clamp(-1.0, 1.0);
    if y <= -1.0 {
        return std::f32::consts::PI;
    }
    2.0 * atan_p((1.0 - y).sqrt() / (1.0 + y).sqrt())
}

/// (sin, cos) of 2π·u for u in [0, 1): exact quadrant from 4u, then Taylor series on [0, π/2)
/// to a¹³ / a¹⁴ (|error| < 1e-9 before rounding).
#[inline]
pub fn sin_cos_turns(u: f32) -> (f32, f32) {
    let q4 = u * 4.0;
    let q = q4.floor();
    let a = (q4 - q) * std::f32::consts::FRAC_PI_2;
    let a2 = a * a;
    let s = a
        * (1.0
            + a2 * (-1.0 / 6.0
                + a2 * (1.0 / 120.0
                    + a2 * (-1.0 / 5040.0
                        + a2 * (1.0 / 362_880.0
                            + a2 * (-1.0 / 39_916_800.0 + a2 * (1.0 / 6_227_020_800.0)))))));
    let c = 1.0
        + a2 * (-0.5
            + a2 * (1.0 / 24.0
                + a2 * (-1.0 / 720.0
                    + a2 * (1.0 / 40_320.0
                        + a2 * (-1.0 / 3_628_800.0
                            + a2 * (1.0 / 479_001_600.0 + a2 * (-1.0 / 87_178_291_200.0)))))));
    match (q as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// ∫ max(N·ω, 0) dω over a sphere of angular radius σ whose centre is at angle θ from N
/// (Snyder 1996; the form of Lagarde & de Rousiers, "Moving Frostbite to PBR", 2014).
/// Exactly π·sin²σ·cosθ while the sphere is wholly above the horizon.
#[inline]
pub fn sphere_form_factor(cos_theta: f32, sin2_sigma: f32) -> f32 {
    let pi = std::f32::consts::PI;
    if cos_theta * cos_theta > sin2_sigma {
        return pi * sin2_sigma * cos_theta.max(0.0);
    }
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    let x = (1.0 / sin2_sigma - 1.0).max(0.0).sqrt();
    let y = (-x * cos_theta / sin_theta.max(1e-7)).clamp(-1.0, 1.0);
    let sin_theta_sqrt_y = sin_theta * (1.0 - y * y).max(0.0).sqrt();
    let v = (cos_theta * acos_p(y) - x * sin_theta_sqrt_y) * sin2_sigma
        + atan_p(sin_theta_sqrt_y / x.max(1e-7));
    v.max(0.0)
}

/// Direction towards the light (unit) and the distance to its centre (f32::MAX for directional
/// lights, which are infinitely far).
#[inline]
pub fn light_vector(light: &LightData, p: Vec3) -> (Vec3, f32) {
    if light.kind == KIND_DIRECTIONAL {
        return (-Vec3::from(light.direction), f32::MAX);
    }
    let v = Vec3::from(light.position) - p;
    let d = v.length();
    if d > 0.0 {
        (v / d, d)
    } else {
        // The light sits exactly on the point: any direction; N·L then decides.
        (Vec3::Z, 0.0)
    }
}

/// Irradiance from one light at a point with unit normal `n`, before visibility:
/// f_att · cone · I · colour · max(N·L, 0) for point-like lights; for sphere lights under
/// physical falloff, I/(π r²) · window · cone · ∫max(N·ω,0)dω (equal to the point term while the
/// sphere is above the horizon). Returns zero where the light cannot contribute.
#[inline]
pub fn unshadowed(light: &LightData, n: Vec3, to_light: Vec3, d: f32) -> Vec3 {
    let radiant = Vec3::from(light.radiant);
    let ndotl = n.dot(to_light);
    // A point-like light behind the surface: every term below is a finite factor times
    // max(N·L, 0) = 0, so skip computing them (most of a level's pairs that survive horizon
    // culling are these).
    if ndotl <= 0.0 && light.radius <= 0.0 {
        return Vec3::ZERO;
    }
    if light.kind == KIND_DIRECTIONAL {
        return radiant * ndotl.max(0.0);
    }
    let cone = if light.kind == KIND_SPOT {
        spot_cone(light, to_light)
    } else {
        1.0
    };
    if light.falloff == FALLOFF_POLYNOMIAL {
        return radiant * (attenuation_polynomial(d, light.atten) * cone * ndotl.max(0.0));
    }
    if light.radius > 0.0 {
        let dc = d.max(light.radius * 1.0001);
        let sin2 = (light.radius * light.radius) / (dc * dc);
        let ff = sphere_form_factor(ndotl, sin2);
        let pi = std::f32::consts::PI;
        return radiant
            * (range_window(d, light.range) * cone * ff / (pi * light.radius * light.radius));
    }
    radiant * (attenuation_physical(d, light.range, light.min_dist) * cone * ndotl.max(0.0))
}

/// Is `d` beyond the light's range (so it contributes exactly zero and is culled)?
#[inline]
pub fn out_of_range(light: &LightData, d: f32) -> bool {
    light.kind != KIND_DIRECTIONAL && light.range > 0.0 && d >= light.range
}

/// A deterministic integer hash (PCG, O'Neill 2014): the same bits on CPU and GPU.
#[inline]
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// A hash to [0, 1) with 24 bits: exact in f32 on both backends.
#[inline]
pub fn hash_to_unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Tests' deterministic stream of numbers in [0, 1): `pcg_hash` chained from `seed`.
#[cfg(test)]
pub(crate) fn unit_stream(seed: u32) -> impl FnMut() -> f32 {
    let mut h = seed;
    move || {
        h = pcg_hash(h);
        hash_to_unit(h)
    }
}

/// Orthonormal basis around unit `n` (Duff et al., "Building an Orthonormal Basis, Revisited",
/// JCGT 2017): branch-free, so both backends build the same frame.
#[inline]
pub fn orthonormal_basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = if n.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// The stratum ray `j` of `count` samples: j·stride mod count, with a stride near count/φ and
/// coprime to it. Every stratum once, but consecutive rays far apart across the light — so the
/// first k rays that adaptive sampling looks at span the whole disc, not its centre.
#[inline]
pub fn stratum(j: u32, count: u32) -> u32 {
    if count <= 2 {
        return j;
    }
    let mut stride = ((count as f32 * 0.618_034) as u32).max(1);
    loop {
        let (mut a, mut b) = (stride, count);
        while b != 0 {
            (a, b) = (b, a % b);
        }
        if a == 1 {
            break;
        }
        stride += 1;
    }
    (j * stride) % count
}

/// Shadow-ray direction `j` of `count` towards a sphere light seen at `to_light`, distance `d`:
/// uniform in the cone the sphere subtends, stratified in cos θ, rotated per sample by `seed`.
/// Returns the direction and the distance to the sphere's surface along it.
#[inline]
pub fn sphere_sample(
    to_light: Vec3,
    d: f32,
    radius: f32,
    j: u32,
    count: u32,
    seed: u32,
) -> (Vec3, f32) {
    let dc = d.max(radius * 1.0001);
    let sin2 = (radius * radius) / (dc * dc);
    let cos_max = (1.0 - sin2).max(0.0).sqrt();
    let h1 = pcg_hash(seed ^ j.wrapping_mul(0x9E37_79B9));
    let h2 = pcg_hash(h1);
    let u1 = (stratum(j, count) as f32 + hash_to_unit(h1)) / count as f32;
    let u2 = hash_to_unit(h2);
    let cos_t = 1.0 - u1 * (1.0 - cos_max);
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    let (sin_phi, cos_phi) = sin_cos_turns(u2);
    let (t, b) = orthonormal_basis(to_light);
    let w = (t * (cos_phi * sin_t) + b * (sin_phi * sin_t) + to_light * cos_t).normalize();
    let disc = (radius * radius - dc * dc * (1.0 - cos_t * cos_t)).max(0.0);
    (w, (dc * cos_t - disc.sqrt()).max(0.0))
}

#[cfg(test)]
mod lights_test {
    use super::*;

    fn point(falloff: Falloff, range: Option<f32>) -> LightData {
        LightData::from_light(
            &Light {
                name: "p".into(),
                kind: LightKind::Point,
                position: Vec3::new(0.0, 2.0, 0.0),
                direction: Vec3::NEG_Z,
                color: Vec3::ONE,
                intensity: 10.0,
                range,
                inner_cone: 0.0,
                outer_cone: std::f32::consts::FRAC_PI_4,
                falloff,
                radius: 0.0,
                cast_shadows: true,
            },
            1e-4,
        )
    }

    #[test]
    fn physical_is_inverse_square_times_cosine() {
        let l = point(Falloff::Physical, None);
        let p = Vec3::new(1.5, 0.0, 0.0);
        let (dir, d) = light_vector(&l, p);
        let e = unshadowed(&l, Vec3::Y, dir, d);
        let d2: f32 = 2.0 * 2.0 + 1.5 * 1.5;
        let expect = 10.0 * (2.0 / d2.sqrt()) / d2;
        assert!(
            (e.x - expect).abs() / expect < 1e-6,
            "{} vs {}",
            e.x,
            expect
        );
    }

    #[test]
    fn range_window_reaches_zero_at_range() {
        assert_eq!(range_window(5.0, 5.0), 0.0);
        assert_eq!(range_window(6.0, 5.0), 0.0);
        assert!((range_window(2.5, 5.0) - (1.0 - 0.0625)).abs() < 1e-7);
        assert_eq!(range_window(1e9, 0.0), 1.0);
    }

    #[test]
    fn polynomial_is_capped_at_one_and_finite_at_zero_distance() {
        assert_eq!(attenuation_polynomial(0.0, [0.0, 0.0, 1.0]), 1.0);
        assert_eq!(attenuation_polynomial(0.5, [0.0, 0.0, 1.0]), 1.0);
        assert!((attenuation_polynomial(4.0, [1.0, 0.5, 0.25]) - 1.0 / 7.0).abs() < 1e-7);
    }

    #[test]
    fn physical_clamp_keeps_touching_light_finite() {
        let e = attenuation_physical(0.0, 0.0, 1e-3);
        assert!(e.is_finite());
        assert!((e - 1e6).abs() / 1e6 < 1e-5);
    }

    #[test]
    fn sphere_form_factor_matches_point_light_above_horizon() {
        // Wholly above the horizon: exactly π sin²σ cosθ.
        let s2 = 0.01;
        let c = 0.8;
        assert!((sphere_form_factor(c, s2) - std::f32::consts::PI * s2 * c).abs() < 1e-7);
        // Straddling the horizon: between 0 and the unclipped value, continuous at cosθ = sinσ.
        let at = sphere_form_factor(0.1 + 1e-4, s2);
        let below = sphere_form_factor(0.1 - 1e-4, s2);
        assert!((at - below).abs() < 1e-4, "{at} {below}");
        assert!(sphere_form_factor(-0.05, s2) > 0.0);
        assert_eq!(sphere_form_factor(-0.2, s2), 0.0);
    }

    #[test]
    fn spot_cone_is_one_inside_zero_outside() {
        let mut l = point(Falloff::Physical, None);
        l.kind = KIND_SPOT;
        let (s, o) = cone_scale_offset(0.2, 0.4);
        l.cone_scale = s;
        l.cone_offset = o;
        l.direction = [0.0, -1.0, 0.0];
        assert_eq!(spot_cone(&l, Vec3::Y), 1.0);
        let outside = Vec3::new(0.5f32.sin(), 0.5f32.cos(), 0.0);
        assert_eq!(spot_cone(&l, outside), 0.0);
        let mid = Vec3::new(0.3f32.sin(), 0.3f32.cos(), 0.0);
        let a = (0.3f32.cos() - 0.4f32.cos()) / (0.2f32.cos() - 0.4f32.cos());
        assert!((spot_cone(&l, mid) - a * a).abs() < 1e-4);
    }

    #[test]
    fn basis_is_orthonormal() {
        for n in [
            Vec3::Z,
            Vec3::NEG_Z,
            Vec3::new(0.3, -0.4, 0.866).normalize(),
        ] {
            let (t, b) = orthonormal_basis(n);
            assert!(t.dot(b).abs() < 1e-6 && t.dot(n).abs() < 1e-6 && b.dot(n).abs() < 1e-6);
            assert!((t.length() - 1.0).abs() < 1e-6 && (b.length() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn sphere_samples_stay_inside_the_cone() {
        let l = Vec3::new(0.0, 1.0, 0.0);
        let cos_max = (1.0f32 - 0.25 / 9.0).sqrt();
        for j in 0..16 {
            let (w, t) = sphere_sample(l, 3.0, 0.5, j, 16, 1234);
            assert!(w.dot(l) >= cos_max - 1e-5);
            assert!((2.5 - 1e-4..=3.0).contains(&t));
        }
    }

    #[test]
    fn portable_transcendentals_match_libm() {
        let mut worst = [0.0f64; 4];
        for i in 0..=20_000 {
            let x = (i as f32 - 10_000.0) / 500.0; // [-20, 20]
            worst[0] = worst[0].max((atan_p(x) as f64 - (x as f64).atan()).abs());
            let y = (i as f32 - 10_000.0) / 10_000.0; // [-1, 1]
            worst[1] = worst[1].max((acos_p(y) as f64 - (y as f64).acos()).abs());
            let u = i as f32 / 20_001.0; // [0, 1)
            let (s, c) = sin_cos_turns(u);
            let phi = std::f64::consts::TAU * u as f64;
            worst[2] = worst[2].max((s as f64 - phi.sin()).abs());
            worst[3] = worst[3].max((c as f64 - phi.cos()).abs());
        }
        assert!(worst.iter().all(|&w| w < 1e-6), "{worst:?}");
        assert_eq!(acos_p(-1.0), std::f32::consts::PI);
        assert_eq!(acos_p(1.0), 0.0);
    }

    #[test]
    fn strata_are_a_permutation_spread_from_the_start() {
        for count in 1..200u32 {
            let mut seen = vec![false; count as usize];
            for j in 0..count {
                let s = stratum(j, count) as usize;
                assert!(!seen[s], "count {count}: stratum {s} twice");
                seen[s] = true;
            }
        }
        // The first 4 of 128 rays cover more than half the radial range.
        let first: Vec<u32> = (0..4).map(|j| stratum(j, 128)).collect();
        let span = first.iter().max().unwrap() - first.iter().min().unwrap();
        assert!(span > 64, "{first:?}");
    }
}
