// The lighting model in WGSL: a line-for-line mirror of src/lights.rs (same names, same order).
// Specialisation: the bake shader's override constants (HAS_*) gate each term, so a pipeline
// built for a scene without spots, polynomial lights or sphere lights contains none of that code.

const KIND_POINT: u32 = 0u;
const KIND_SPOT: u32 = 1u;
const KIND_DIRECTIONAL: u32 = 2u;
const FALLOFF_PHYSICAL: u32 = 0u;
const FALLOFF_POLYNOMIAL: u32 = 1u;
const FLAG_CASTS_SHADOWS: u32 = 1u;
const PI: f32 = 3.14159265358979;
const F32_MAX: f32 = 3.40282347e38;

struct LightData {
    position: vec3f,
    kind: u32,
    direction: vec3f,
    radius: f32,
    radiant: vec3f,
    range: f32,
    atten: vec3f,
    falloff: u32,
    cone_scale: f32,
    cone_offset: f32,
    flags: u32,
    min_dist: f32,
}

fn range_window(d: f32, range: f32) -> f32 {
    if range <= 0.0 {
        return 1.0;
    }
    let r = d / range;
    let r2 = r * r;
    return clamp(1.0 - r2 * r2, 0.0, 1.0);
}

fn attenuation_physical(d: f32, range: f32, min_dist: f32) -> f32 {
    let dc = max(d, min_dist);
    return range_window(d, range) / (dc * dc);
}

fn attenuation_polynomial(d: f32, c: vec3f) -> f32 {
    let denom = c.x + c.y * d + c.z * d * d;
    if denom <= 1.0 { return 1.0; } else { return 1.0 / denom; }
}

fn spot_cone(light: LightData, to_light: vec3f) -> f32 {
    let cd = -dot(light.direction, to_light);
    let a = clamp(cd * light.cone_scale + light.cone_offset, 0.0, 1.0);
    return a * a;
}

// ---- Portable transcendentals (lights.rs: atan_p, acos_p, sin_cos_turns) ----

const TAN_PI_12: f32 = 0.2679492;
const SQRT_3: f32 = 1.7320508;

fn atan_p(x: f32) -> f32 {
    let ax = abs(x);
    let inv = ax > 1.0;
    var z = ax;
    if inv { z = 1.0 / ax; }
    let red = z > TAN_PI_12;
    var w = z;
    if red { w = (z * SQRT_3 - 1.0) / (z + SQRT_3); }
    let w2 = w * w;
    let poly = 1.0
        + w2 * (-1.0 / 3.0
            + w2 * (1.0 / 5.0
                + w2 * (-1.0 / 7.0 + w2 * (1.0 / 9.0 + w2 * (-1.0 / 11.0 + w2 * (1.0 / 13.0))))));
    var r = w * poly;
    if red { r += PI / 6.0; }
    if inv { r = PI / 2.0 - r; }
    if x < 0.0 { return -r; }
    return r;
}

fn acos_p(y_in: f32) -> f32 {
    let y = clamp(y_in, -1.0, 1.0);
    if y <= -1.0 { return PI; }
    return 2.0 * atan_p(sqrt(1.0 - y) / sqrt(1.0 + y));
}

fn sin_cos_turns(u: f32) -> vec2f {
    let q4 = u * 4.0;
    let q = floor(q4);
    let a = (q4 - q) * (PI / 2.0);
    let a2 = a * a;
    let s = a
        * (1.0
            + a2 * (-1.0 / 6.0
                + a2 * (1.0 / 120.0
                    + a2 * (-1.0 / 5040.0
                        + a2 * (1.0 / 362880.0
                            + a2 * (-1.0 / 39916800.0 + a2 * (1.0 / 6227020800.0)))))));
    let c = 1.0
        + a2 * (-0.5
            + a2 * (1.0 / 24.0
                + a2 * (-1.0 / 720.0
                    + a2 * (1.0 / 40320.0
                        + a2 * (-1.0 / 3628800.0
                            + a2 * (1.0 / 479001600.0 + a2 * (-1.0 / 87178291200.0)))))));
    switch (i32(q) & 3) {
        case 0: { return vec2f(s, c); }
        case 1: { return vec2f(c, -s); }
        case 2: { return vec2f(-s, -c); }
        default: { return vec2f(-c, s); }
    }
}

fn sphere_form_factor(cos_theta: f32, sin2_sigma: f32) -> f32 {
    if cos_theta * cos_theta > sin2_sigma {
        return PI * sin2_sigma * max(cos_theta, 0.0);
    }
    let sin_theta = sqrt(max(1.0 - cos_theta * cos_theta, 0.0));
    let x = sqrt(max(1.0 / sin2_sigma - 1.0, 0.0));
    let y = clamp(-x * cos_theta / max(sin_theta, 1e-7), -1.0, 1.0);
    let sin_theta_sqrt_y = sin_theta * sqrt(max(1.0 - y * y, 0.0));
    let v = (cos_theta * acos_p(y) - x * sin_theta_sqrt_y) * sin2_sigma
        + atan_p(sin_theta_sqrt_y / max(x, 1e-7));
    return max(v, 0.0);
}

struct LightVector {
    dir: vec3f,
    dist: f32,
}

fn light_vector(light: LightData, p: vec3f) -> LightVector {
    if HAS_DIRECTIONAL && light.kind == KIND_DIRECTIONAL {
        return LightVector(-light.direction, F32_MAX);
    }
    let v = light.position - p;
    let d = length(v);
    if d > 0.0 {
        return LightVector(v / d, d);
    }
    return LightVector(vec3f(0.0, 0.0, 1.0), 0.0);
}

fn unshadowed(light: LightData, n: vec3f, to_light: vec3f, d: f32) -> vec3f {
    let radiant = light.radiant;
    let ndotl = dot(n, to_light);
    // A point-like light behind the surface: every term below is a finite factor times
    // max(N·L, 0) = 0, so skip computing them.
    if ndotl <= 0.0 && (!HAS_SPHERE || light.radius <= 0.0) {
        return vec3f(0.0);
    }
    if HAS_DIRECTIONAL && light.kind == KIND_DIRECTIONAL {
        return radiant * max(ndotl, 0.0);
    }
    var cone = 1.0;
    if HAS_SPOT && light.kind == KIND_SPOT {
        cone = spot_cone(light, to_light);
    }
    if HAS_POLYNOMIAL && light.falloff == FALLOFF_POLYNOMIAL {
        return radiant * (attenuation_polynomial(d, light.atten) * cone * max(ndotl, 0.0));
    }
    if HAS_SPHERE && light.radius > 0.0 {
        let dc = max(d, light.radius * 1.0001);
        let sin2 = (light.radius * light.radius) / (dc * dc);
        let ff = sphere_form_factor(ndotl, sin2);
        return radiant * (range_window(d, light.range) * cone * ff / (PI * light.radius * light.radius));
    }
    return radiant * (attenuation_physical(d, light.range, light.min_dist) * cone * max(ndotl, 0.0));
}

fn out_of_range(light: LightData, d: f32) -> bool {
    return light.kind != KIND_DIRECTIONAL && light.range > 0.0 && d >= light.range;
}

fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn hash_to_unit(h: u32) -> f32 {
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

fn orthonormal_basis(n: vec3f) -> array<vec3f, 2> {
    var sign = -1.0;
    if n.z >= 0.0 { sign = 1.0; }
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    return array<vec3f, 2>(
        vec3f(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        vec3f(b, sign + n.y * n.y * a, -n.y),
    );
}

struct SphereSample {
    dir: vec3f,
    dist: f32,
}

fn stratum(j: u32, count: u32) -> u32 {
    if count <= 2u { return j; }
    var stride = max(u32(f32(count) * 0.618034), 1u);
    loop {
        var a = stride;
        var b = count;
        while b != 0u {
            let t = a % b;
            a = b;
            b = t;
        }
        if a == 1u { break; }
        stride += 1u;
    }
    return (j * stride) % count;
}

fn sphere_sample(to_light: vec3f, d: f32, radius: f32, j: u32, count: u32, seed: u32) -> SphereSample {
    let dc = max(d, radius * 1.0001);
    let sin2 = (radius * radius) / (dc * dc);
    let cos_max = sqrt(max(1.0 - sin2, 0.0));
    let h1 = pcg_hash(seed ^ (j * 0x9E3779B9u));
    let h2 = pcg_hash(h1);
    let u1 = (f32(stratum(j, count)) + hash_to_unit(h1)) / f32(count);
    let u2 = hash_to_unit(h2);
    let cos_t = 1.0 - u1 * (1.0 - cos_max);
    let sin_t = sqrt(max(1.0 - cos_t * cos_t, 0.0));
    let sc = sin_cos_turns(u2);
    let tb = orthonormal_basis(to_light);
    let w = normalize(tb[0] * (sc.y * sin_t) + tb[1] * (sc.x * sin_t) + to_light * cos_t);
    let disc = max(radius * radius - dc * dc * (1.0 - cos_t * cos_t), 0.0);
    return SphereSample(w, max(dc * cos_t - sqrt(disc), 0.0));
}
