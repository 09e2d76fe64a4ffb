// Occlusion in WGSL: mirrors src/bvh/triangle.rs (watertight test, Woop et al. 2013),
// src/bvh/offset.rs (Wächter & Binder 2019) and a stack traversal of obvhs's BVH2 nodes as
// uploaded (48 bytes: aabb min, aabb max as vec3 + pad, prim_count, first_index, 2 meta words).

struct Bvh2Node {
    mn: vec4f,
    mx: vec4f,
    prim_count: u32,
    first_index: u32,
    meta1: u32,
    meta2: u32,
}

struct Tri {
    v0: vec4f,
    v1: vec4f,
    v2: vec4f,
}

const INT_SCALE: f32 = 16.0;
const STACK_SIZE: u32 = 64u;

fn offset_ray_origin(p: vec3f, n: vec3f, scale: f32) -> vec3f {
    let origin = scale * (1.0 / 32.0);
    let float_scale = scale * (1.0 / 16777216.0);
    var out = p;
    for (var i = 0u; i < 3u; i++) {
        let of_i = i32(INT_SCALE * n[i]);
        let bits = bitcast<i32>(p[i]);
        var step = of_i;
        if p[i] < 0.0 { step = -of_i; }
        let moved = bitcast<f32>(bits + step);
        if abs(p[i]) < origin {
            out[i] = p[i] + float_scale * n[i];
        } else {
            out[i] = moved;
        }
    }
    return out;
}

struct WatertightRay {
    origin: vec3f,
    kx: u32,
    ky: u32,
    kz: u32,
    sx: f32,
    sy: f32,
    sz: f32,
    tmax: f32,
}

fn watertight_ray(origin: vec3f, dir: vec3f, tmax: f32) -> WatertightRay {
    let a = abs(dir);
    var kz = 2u;
    if a.x > a.y {
        if a.x > a.z { kz = 0u; } else { kz = 2u; }
    } else if a.y > a.z {
        kz = 1u;
    }
    var kx = (kz + 1u) % 3u;
    var ky = (kx + 1u) % 3u;
    if dir[kz] < 0.0 {
        let t = kx;
        kx = ky;
        ky = t;
    }
    return WatertightRay(origin, kx, ky, kz, dir[kx] / dir[kz], dir[ky] / dir[kz], 1.0 / dir[kz], tmax);
}

fn intersect(r: WatertightRay, v0: vec3f, v1: vec3f, v2: vec3f) -> bool {
    let a = v0 - r.origin;
    let b = v1 - r.origin;
    let c = v2 - r.origin;
    let ax = a[r.kx] - r.sx * a[r.kz];
    let ay = a[r.ky] - r.sy * a[r.kz];
    let bx = b[r.kx] - r.sx * b[r.kz];
    let by = b[r.ky] - r.sy * b[r.kz];
    let cx = c[r.kx] - r.sx * c[r.kz];
    let cy = c[r.ky] - r.sy * c[r.kz];
    let u = cx * by - cy * bx;
    let v = ax * cy - ay * cx;
    let w = bx * ay - by * ax;
    if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
        return false;
    }
    var det = u + v + w;
    if det == 0.0 {
        return false;
    }
    let az = r.sz * a[r.kz];
    let bz = r.sz * b[r.kz];
    let cz = r.sz * c[r.kz];
    var t = u * az + v * bz + w * cz;
    if det < 0.0 {
        det = -det;
        t = -t;
    }
    return t > 0.0 && t < r.tmax * det;
}

// obvhs's safe_inverse as the CPU traversal sees it (bvh::traversal_dir makes -0.0 +0.0): a zero
// component inverts to +1/eps. (WGSL's sign(0) is 0, which made every slab of that axis empty
// at t = 0: a ray along an axis missed every node it did not start in.)
fn safe_inverse(x: f32) -> f32 {
    let eps = 1.1920929e-7;
    if abs(x) <= eps {
        return select(1.0, -1.0, x < 0.0) / eps;
    }
    return 1.0 / x;
}

fn hits_aabb(n: Bvh2Node, o: vec3f, inv: vec3f, tmax: f32) -> bool {
    let t1 = (n.mn.xyz - o) * inv;
    let t2 = (n.mx.xyz - o) * inv;
    let tn = max(max(min(t1.x, t2.x), min(t1.y, t2.y)), max(min(t1.z, t2.z), 0.0));
    let tf = min(min(max(t1.x, t2.x), max(t1.y, t2.y)), min(max(t1.z, t2.z), tmax));
    return tn <= tf;
}

// Is anything in (0, tmax) along dir from origin? Any hit ends the walk.
// World units in; the walk runs in occlusion space (Occluders::occluded: exact power-of-two scale).
fn occluded(origin_world: vec3f, dir: vec3f, tmax_world: f32) -> bool {
    let origin = origin_world * params.space;
    let tmax = tmax_world * params.space;
    let r = watertight_ray(origin, dir, tmax);
    let inv = vec3f(safe_inverse(dir.x), safe_inverse(dir.y), safe_inverse(dir.z));
    var stack: array<u32, STACK_SIZE>;
    var sp = 0u;
    var idx = 0u;
    loop {
        let n = nodes[idx];
        if n.prim_count > 0u {
            for (var i = n.first_index; i < n.first_index + n.prim_count; i++) {
                let t = tris[i];
                if intersect(r, t.v0.xyz, t.v1.xyz, t.v2.xyz) {
                    return true;
                }
            }
        } else {
            let l = n.first_index;
            let hl = hits_aabb(nodes[l], origin, inv, tmax);
            let hr = hits_aabb(nodes[l + 1u], origin, inv, tmax);
            if hl && hr {
                // Depth is checked on the host (GpuBackend refuses deeper trees).
                stack[sp] = l + 1u;
                sp++;
                idx = l;
                continue;
            } else if hl {
                idx = l;
                continue;
            } else if hr {
                idx = l + 1u;
                continue;
            }
        }
        if sp == 0u {
            return false;
        }
        sp--;
        idx = stack[sp];
    }
    return false;
}
