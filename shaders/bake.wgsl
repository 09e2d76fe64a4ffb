// The bake in WGSL: one invocation per sample, a mirror of src/bake/cpu.rs's `shade_sample` and
// `visibility`. Prepended by lighting.wgsl and occlusion.wgsl (see src/bake/gpu.rs).
// Override constants specialise the pipeline from the effect plan: terms the scene does not
// call for are compiled out, not branched over.

override HAS_AMBIENT: bool = true;
override HAS_SPOT: bool = true;
override HAS_DIRECTIONAL: bool = true;
override HAS_POLYNOMIAL: bool = true;
override HAS_SPHERE: bool = true;
override HAS_SHADOWS: bool = true;
override WG: u32 = 64u;

const TILE: u32 = 64u;

struct Sample {
    position: vec3f,
    material: u32,
    normal: vec3f,
    seed: u32,
    geo_normal: vec3f,
    texel: u32,
}

struct MaterialData {
    ka: vec3f,
    kd: vec3f,
}

struct Params {
    ambient: vec3f,
    sample_offset: u32,
    sample_count: u32,
    shadow_samples: u32,
    adaptive_k: u32,
    tile_count: u32,
    scene_scale: f32,
    far: f32,
    space: f32,
    _pad0: u32,
}

@group(0) @binding(0) var<storage, read> samples: array<Sample>;
@group(0) @binding(1) var<storage, read> lights: array<LightData>;
@group(0) @binding(2) var<storage, read> materials: array<MaterialData>;
// tile_count + 1 offsets, then the light indices.
@group(0) @binding(3) var<storage, read> tiles: array<u32>;
@group(0) @binding(4) var<storage, read> nodes: array<Bvh2Node>;
@group(0) @binding(5) var<storage, read> tris: array<Tri>;
@group(0) @binding(6) var<storage, read_write> result: array<vec4f>;
@group(0) @binding(7) var<storage, read_write> counters: array<atomic<u32>, 2>;
@group(0) @binding(8) var<uniform> params: Params;

var<private> evals: u32;
var<private> rays: u32;

fn origin_towards(p: vec3f, ng: vec3f, dir: vec3f, scale: f32) -> vec3f {
    var side = -ng;
    if dot(ng, dir) >= 0.0 { side = ng; }
    return offset_ray_origin(p, side, scale);
}

fn visibility(l: LightData, li: u32, s: Sample, to_light: vec3f, d: f32) -> f32 {
    let p = s.position;
    let ng = s.geo_normal;
    if !HAS_SPHERE || l.radius <= 0.0 {
        var tmax = d * (1.0 - 1e-5);
        if HAS_DIRECTIONAL && l.kind == KIND_DIRECTIONAL {
            tmax = params.far;
        }
        rays++;
        let o = origin_towards(p, ng, to_light, params.scene_scale);
        if occluded(o, to_light, tmax) { return 0.0; }
        return 1.0;
    }
    let n = s.normal;
    let count = max(params.shadow_samples, 1u);
    let seed = pcg_hash(s.seed ^ pcg_hash(li));
    var seen = 0.0;
    var total = 0.0;
    var hits = 0u;
    var traced = 0u;
    for (var j = 0u; j < count; j++) {
        let ss = sphere_sample(to_light, d, l.radius, j, count, seed);
        let weight = max(dot(n, ss.dir), 0.0);
        if weight <= 0.0 {
            continue;
        }
        rays++;
        traced++;
        let o = origin_towards(p, ng, ss.dir, params.scene_scale);
        let blocked = occluded(o, ss.dir, ss.dist * (1.0 - 1e-5));
        total += weight;
        if !blocked {
            seen += weight;
        } else {
            hits++;
        }
        if params.adaptive_k > 0u && traced == params.adaptive_k && j + 1u < count {
            if hits == 0u { return 1.0; }
            if hits == traced { return 0.0; }
        }
    }
    if total > 0.0 { return seen / total; }
    return 0.0;
}

fn shade_sample(index: u32, s: Sample) -> vec3f {
    let m = materials[s.material];
    var e = vec3f(0.0);
    if HAS_AMBIENT {
        e += params.ambient * m.ka;
    }
    let tile = index / TILE;
    let first = tiles[tile];
    let last = tiles[tile + 1u];
    let base_index = params.tile_count + 1u;
    for (var k = first; k < last; k++) {
        let li = tiles[base_index + k];
        let l = lights[li];
        let lv = light_vector(l, s.position);
        if out_of_range(l, lv.dist) {
            continue;
        }
        evals++;
        let base = unshadowed(l, s.normal, lv.dir, lv.dist);
        if max(base.x, max(base.y, base.z)) <= 0.0 {
            continue;
        }
        var v = 1.0;
        if HAS_SHADOWS && (l.flags & FLAG_CASTS_SHADOWS) != 0u {
            v = visibility(l, li, s, lv.dir, lv.dist);
        }
        e += base * m.kd * v;
    }
    // Nothing non-finite leaves the backend (x != x is NaN; Inf fails the bound).
    if any(e != e) || any(abs(e) > vec3f(F32_MAX)) {
        e = vec3f(0.0);
    }
    return e;
}

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3u) {
    let local = gid.x;
    evals = 0u;
    rays = 0u;
    if local < params.sample_count {
        let index = params.sample_offset + local;
        let e = shade_sample(index, samples[local]);
        result[local] = vec4f(e, 0.0);
    }
    if evals > 0u { atomicAdd(&counters[0], evals); }
    if rays > 0u { atomicAdd(&counters[1], rays); }
}
