//! Test scenes built in code: glTF JSON with an embedded base64 buffer, so every test states its
//! geometry and lights next to the analytic answer it checks.
#![allow(dead_code)]

use glam::Vec3;
use lumel::bake::Counters;
use lumel::pipeline::{self, Job};
use lumel::raster::{Sample, Texel};
use lumel::settings::{BackendChoice, Overrides, Quality};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Option<Vec<Vec3>>,
    pub indices: Option<Vec<u32>>,
    pub mode: u32,
    pub material: Option<usize>,
}

#[derive(Default)]
pub struct SceneBuilder {
    pub meshes: Vec<Mesh>,
    pub nodes: Vec<Value>,
    pub roots: Vec<usize>,
    pub materials: Vec<Value>,
    pub lights: Vec<Value>,
    pub scene_extras: Option<Value>,
}

/// A floor quad of half-size `h` at height y, facing +Y (counter-clockwise seen from above).
pub fn floor(h: f32, y: f32) -> Mesh {
    Mesh {
        positions: vec![
            Vec3::new(-h, y, -h),
            Vec3::new(-h, y, h),
            Vec3::new(h, y, h),
            Vec3::new(h, y, -h),
        ],
        normals: Some(vec![Vec3::Y; 4]),
        indices: Some(vec![0, 1, 2, 0, 2, 3]),
        mode: 4,
        material: None,
    }
}

/// An axis-aligned closed box, outward-facing, flat normals.
pub fn boxm(lo: Vec3, hi: Vec3) -> Mesh {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut indices = Vec::new();
    let c = |x: usize, y: usize, z: usize| {
        Vec3::new(
            if x == 1 { hi.x } else { lo.x },
            if y == 1 { hi.y } else { lo.y },
            if z == 1 { hi.z } else { lo.z },
        )
    };
    // (normal, 4 corners counter-clockwise seen from outside)
    let faces = [
        (Vec3::X, [c(1, 0, 0), c(1, 1, 0), c(1, 1, 1), c(1, 0, 1)]),
        (
            Vec3::NEG_X,
            [c(0, 0, 0), c(0, 0, 1), c(0, 1, 1), c(0, 1, 0)],
        ),
        (Vec3::Y, [c(0, 1, 0), c(0, 1, 1), c(1, 1, 1), c(1, 1, 0)]),
        (
            Vec3::NEG_Y,
            [c(0, 0, 0), c(1, 0, 0), c(1, 0, 1), c(0, 0, 1)],
        ),
        (Vec3::Z, [c(0, 0, 1), c(1, 0, 1), c(1, 1, 1), c(0, 1, 1)]),
        (
            Vec3::NEG_Z,
            [c(0, 0, 0), c(0, 1, 0), c(1, 1, 0), c(1, 0, 0)],
        ),
    ];
    for (n, q) in faces {
        let b = positions.len() as u32;
        positions.extend(q);
        normals.extend([n; 4]);
        indices.extend([b, b + 1, b + 2, b, b + 2, b + 3]);
    }
    Mesh {
        positions,
        normals: Some(normals),
        indices: Some(indices),
        mode: 4,
        material: None,
    }
}

/// `m` with every triangle cut into n² (positions and normals interpolated, vertices not
/// shared): the same surface, finely tessellated.
pub fn subdivide(m: Mesh, n: u32) -> Mesh {
    let idx = m
        .indices
        .clone()
        .unwrap_or_else(|| (0..m.positions.len() as u32).collect());
    let (mut positions, mut normals, mut indices) = (Vec::new(), Vec::new(), Vec::new());
    let f = n as f32;
    for t in idx.chunks(3) {
        let at = |a: f32, b: f32| {
            let w = [1.0 - a - b, a, b];
            let mix = |v: &[Vec3]| (0..3).map(|k| v[t[k] as usize] * w[k]).sum::<Vec3>();
            (
                mix(&m.positions),
                m.normals.as_ref().map(|ns| mix(ns).normalize()),
            )
        };
        let mut push = |a: f32, b: f32| {
            let (p, nrm) = at(a / f, b / f);
            positions.push(p);
            normals.extend(nrm);
            indices.push(positions.len() as u32 - 1);
        };
        for i in 0..n {
            for j in 0..n - i {
                let (i, j) = (i as f32, j as f32);
                push(i, j);
                push(i + 1.0, j);
                push(i, j + 1.0);
                if j + i + 1.0 < f {
                    push(i + 1.0, j);
                    push(i + 1.0, j + 1.0);
                    push(i, j + 1.0);
                }
            }
        }
    }
    Mesh {
        normals: m.normals.as_ref().map(|_| normals),
        positions,
        indices: Some(indices),
        mode: 4,
        material: m.material,
    }
}

impl SceneBuilder {
    pub fn mesh(&mut self, m: Mesh) -> usize {
        self.meshes.push(m);
        self.meshes.len() - 1
    }

    /// A root node placing mesh `m` with an optional transform.
    pub fn node(&mut self, m: usize, extra: Value) -> usize {
        let mut n = json!({"mesh": m});
        if let Value::Object(o) = extra {
            for (k, v) in o {
                n[k] = v;
            }
        }
        self.nodes.push(n);
        self.roots.push(self.nodes.len() - 1);
        self.nodes.len() - 1
    }

    pub fn add(&mut self, m: Mesh) -> usize {
        let i = self.mesh(m);
        self.node(i, json!({}))
    }

    /// A light on its own node. `pos`, and `dir` (the way it shines, for spot/directional).
    pub fn light(&mut self, light: Value, pos: Vec3, dir: Option<Vec3>) {
        self.lights.push(light);
        let mut n = json!({"translation": pos.to_array(), "extensions": {"KHR_lights_punctual": {"light": self.lights.len() - 1}}});
        if let Some(d) = dir {
            // Rotation taking local -Z to d.
            let q = glam::Quat::from_rotation_arc(Vec3::NEG_Z, d.normalize());
            n["rotation"] = json!(q.to_array());
        }
        self.nodes.push(n);
        self.roots.push(self.nodes.len() - 1);
    }

    pub fn to_json(&self) -> (Value, Vec<u8>) {
        let mut buf: Vec<u8> = Vec::new();
        let mut views = Vec::new();
        let mut accessors = Vec::new();
        let mut meshes = Vec::new();
        let mut push = |buf: &mut Vec<u8>, bytes: &[u8], acc: Value, target: u32| -> usize {
            while !buf.len().is_multiple_of(4) {
                buf.push(0);
            }
            views.push(json!({"buffer": 0, "byteOffset": buf.len(), "byteLength": bytes.len(), "target": target}));
            buf.extend_from_slice(bytes);
            let mut a = acc;
            a["bufferView"] = json!(views.len() - 1);
            accessors.push(a);
            accessors.len() - 1
        };
        for m in &self.meshes {
            let pb: Vec<u8> = m
                .positions
                .iter()
                .flat_map(|p| p.to_array())
                .flat_map(f32::to_le_bytes)
                .collect();
            let lo = m
                .positions
                .iter()
                .fold(Vec3::splat(f32::INFINITY), |a, p| a.min(*p));
            let hi = m
                .positions
                .iter()
                .fold(Vec3::splat(f32::NEG_INFINITY), |a, p| a.max(*p));
            let (lo, hi) = if lo.is_finite() && hi.is_finite() {
                (lo, hi)
            } else {
                (Vec3::ZERO, Vec3::ZERO)
            };
            let pa = push(
                &mut buf,
                &pb,
                json!({"componentType": 5126, "count": m.positions.len(), "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()}),
                34962,
            );
            let mut attrs = json!({"POSITION": pa});
            if let Some(n) = &m.normals {
                let nb: Vec<u8> = n
                    .iter()
                    .flat_map(|p| p.to_array())
                    .flat_map(f32::to_le_bytes)
                    .collect();
                attrs["NORMAL"] = json!(push(
                    &mut buf,
                    &nb,
                    json!({"componentType": 5126, "count": n.len(), "type": "VEC3"}),
                    34962
                ));
            }
            let mut prim = json!({"attributes": attrs, "mode": m.mode});
            if let Some(ix) = &m.indices {
                let ib: Vec<u8> = ix.iter().flat_map(|i| i.to_le_bytes()).collect();
                prim["indices"] = json!(push(
                    &mut buf,
                    &ib,
                    json!({"componentType": 5125, "count": ix.len(), "type": "SCALAR"}),
                    34963
                ));
            }
            if let Some(mat) = m.material {
                prim["material"] = json!(mat);
            }
            meshes.push(json!({"primitives": [prim]}));
        }
        let mut scene = json!({"nodes": self.roots});
        if let Some(e) = &self.scene_extras {
            scene["extras"] = json!({"lumel": e});
        }
        let mut root = json!({
            "asset": {"version": "2.0", "generator": "lumel tests"},
            "scene": 0,
            "scenes": [scene],
            "nodes": self.nodes,
            "meshes": meshes,
            "accessors": accessors,
            "bufferViews": views,
            "buffers": [{"byteLength": buf.len()}],
        });
        if !self.materials.is_empty() {
            root["materials"] = json!(self.materials);
        }
        if !self.lights.is_empty() {
            root["extensionsUsed"] = json!(["KHR_lights_punctual"]);
            root["extensions"] = json!({"KHR_lights_punctual": {"lights": self.lights}});
        }
        (root, buf)
    }

    /// Write as `.gltf` with the buffer in a data: URI.
    pub fn write_gltf(&self, path: &Path) {
        let (mut root, buf) = self.to_json();
        root["buffers"][0]["uri"] = json!(format!(
            "data:application/octet-stream;base64,{}",
            base64(&buf)
        ));
        std::fs::write(path, serde_json::to_vec_pretty(&root).unwrap()).unwrap();
    }

    /// Write as `.gltf` + external `.bin`.
    pub fn write_gltf_bin(&self, path: &Path) {
        let (mut root, buf) = self.to_json();
        let bin = path.with_extension("bin");
        root["buffers"][0]["uri"] = json!(bin.file_name().unwrap().to_string_lossy());
        std::fs::write(&bin, &buf).unwrap();
        std::fs::write(path, serde_json::to_vec_pretty(&root).unwrap()).unwrap();
    }

    /// Write as `.glb`.
    pub fn write_glb(&self, path: &Path) {
        let (root, mut buf) = self.to_json();
        while buf.len() % 4 != 0 {
            buf.push(0);
        }
        let mut json = serde_json::to_vec(&root).unwrap();
        while json.len() % 4 != 0 {
            json.push(b' ');
        }
        let total = 12 + 8 + json.len() + 8 + buf.len();
        let mut out = Vec::new();
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&json);
        out.extend_from_slice(&(buf.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&buf);
        std::fs::write(path, out).unwrap();
    }
}

pub fn base64(b: &[u8]) -> String {
    const T: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in b.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

pub fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lumel-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn job(input: &Path, out: &Path) -> Job {
    Job {
        input: input.to_path_buf(),
        out_dir: out.to_path_buf(),
        quality: Quality::Normal,
        overrides: Overrides {
            samples: Some(1),
            texel_density: Some(8.0),
            page_size: Some(256),
            ..Default::default()
        },
        lights: None,
        backend: BackendChoice::Cpu,
        png: false,
        progress: false,
    }
}

/// Texel values with their sample positions, without writing anything.
pub struct Result_ {
    /// "cpu" or "gpu", for messages.
    pub backend: &'static str,
    pub samples: Vec<Sample>,
    pub texels: Vec<Texel>,
    pub values: Vec<[f32; 3]>,
    pub counters: Counters,
    pub plan: lumel::plan::EffectPlan,
}

/// Bake without writing. Sample positions come back in the file's world space (the bake works
/// relative to `Scene::origin`), so tests state geometry as they built it.
pub fn bake_in_memory(job: &Job) -> Result_ {
    let mut p = pipeline::prepare(job).unwrap();
    let mut b = pipeline::bake_prepared(&mut p, job.backend, false).unwrap();
    let o = p.scene.origin;
    for s in &mut b.samples.samples {
        let w = Vec3::from(s.position).as_dvec3() + o;
        s.position = w.as_vec3().to_array();
    }
    Result_ {
        backend: if job.backend == BackendChoice::Gpu {
            "gpu"
        } else {
            "cpu"
        },
        samples: b.samples.samples,
        texels: b.samples.texels,
        values: b.texel_values,
        counters: b.counters,
        plan: p.plan,
    }
}

/// The single sample of texel `t` (tests bake with one sample per texel).
pub fn sample_of<'a>(r: &'a Result_, t: &Texel) -> &'a Sample {
    &r.samples[t.first as usize]
}

/// The reference for a point light of intensity `i` at `light` over a +Y-facing plane, physical
/// falloff: E = I·cosθ/d² (DESIGN.md, "References for tests").
pub fn point_over_plane(i: f32, light: Vec3, p: Vec3) -> f32 {
    let dv = light - p;
    let d2 = dv.length_squared();
    i * (dv.y / d2.sqrt()) / d2
}

/// Segment p→q against an axis-aligned box (slab test), for the umbra reference.
pub fn segment_hits_box(p: Vec3, q: Vec3, lo: Vec3, hi: Vec3) -> bool {
    let d = q - p;
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if p[a] < lo[a] || p[a] > hi[a] {
                return false;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo[a] - p[a]) / d[a], (hi[a] - p[a]) / d[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
        if t0 > t1 {
            return false;
        }
    }
    true
}

pub fn rel(a: f32, b: f32) -> f32 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs())
    }
}

/// The largest [`rel`] difference between two lightmaps' texel values, over every channel.
pub fn worst_rel(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    (a.iter().zip(b))
        .flat_map(|(a, b)| (0..3).map(move |c| rel(a[c], b[c])))
        .fold(0.0, f32::max)
}

pub fn lumel_bin() -> &'static str {
    env!("CARGO_BIN_EXE_lumel")
}

/// Is a GPU adapter (lavapipe counts) present? Without one a notice is printed and GPU checks
/// pass — unless LUMEL_REQUIRE_GPU=1 (set by .ci/run), where a missing adapter fails the test.
pub fn gpu_available() -> bool {
    static FOUND: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    let found = FOUND.get_or_init(|| {
        unsafe_set_runtime_dir();
        lumel::bake::gpu::GpuBackend::new(true)
            .map(|_| ())
            .map_err(|e| format!("{e:#}"))
    });
    match found {
        Ok(()) => true,
        Err(e) => {
            assert!(
                std::env::var("LUMEL_REQUIRE_GPU").is_err(),
                "LUMEL_REQUIRE_GPU is set but: {e}"
            );
            eprintln!("notice: no GPU adapter ({e}); GPU checks skipped");
            false
        }
    }
}

pub fn unsafe_set_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // Silences a harmless Mesa warning; tests are single-purpose processes.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
}

/// Bake `job` on both backends and compare texel for texel: ≤ 1e-4 relative on ≥ 99.9 % of
/// texels, every other texel beside a shadow edge, median ≤ 1e-6. Needs an adapter.
pub fn compare(job: &Job) -> (Result_, Result_) {
    let path = &job.input;
    let mut j = job.clone();
    j.backend = BackendChoice::Cpu;
    let cpu = bake_in_memory(&j);
    j.backend = BackendChoice::Gpu;
    let gpu = bake_in_memory(&j);
    assert_eq!(cpu.texels.len(), gpu.texels.len());
    let mut diffs: Vec<f32> = cpu
        .values
        .iter()
        .zip(&gpu.values)
        .map(|(a, b)| {
            (0..3)
                .map(|c| {
                    let scale = a[c].abs().max(b[c].abs()).max(1e-30);
                    if a[c] == b[c] {
                        0.0
                    } else {
                        (a[c] - b[c]).abs() / scale
                    }
                })
                .fold(0.0, f32::max)
        })
        .collect();
    // Texels where some light is (partly) blocked, on either backend, judged against an
    // unshadowed CPU bake of the same samples.
    let mut p = lumel::pipeline::prepare(&j).unwrap();
    for l in &mut p.plan.light_data {
        l.flags &= !lumel::lights::FLAG_CASTS_SHADOWS;
    }
    p.plan.variant.shadows = false;
    let unsh = lumel::pipeline::bake_prepared(&mut p, BackendChoice::Cpu, false)
        .unwrap()
        .texel_values;
    let at: std::collections::HashMap<(u32, u32, u32), usize> = cpu
        .texels
        .iter()
        .enumerate()
        .map(|(i, t)| ((t.page, t.x, t.y), i))
        .collect();
    let shadowed = |i: usize| {
        (0..3).any(|c| unsh[i][c] - cpu.values[i][c].min(gpu.values[i][c]) > 1e-4 * unsh[i][c])
    };
    let mut off_edge = 0;
    for (i, &dv) in diffs.iter().enumerate() {
        if dv <= 1e-4 {
            continue;
        }
        let t = &cpu.texels[i];
        let near_shadow = (-1i64..=1).any(|dy| {
            (-1i64..=1).any(|dx| {
                let key = (t.page, (t.x as i64 + dx) as u32, (t.y as i64 + dy) as u32);
                at.get(&key).is_some_and(|&k| shadowed(k))
            })
        });
        if !near_shadow {
            off_edge += 1;
        }
    }
    assert_eq!(
        off_edge,
        0,
        "{}: {off_edge} texels differ by more than 1e-4 away from any shadow edge",
        path.display()
    );
    diffs.sort_by(f32::total_cmp);
    let bad = diffs.iter().filter(|&&x| x > 1e-4).count();
    let median = diffs[diffs.len() / 2];
    // Shadow edges are a thin set: at most 0.1 % of texels (the bound).
    assert!(
        (bad as f64) <= 1e-3 * diffs.len() as f64,
        "{}: {bad} of {} texels differ by more than 1e-4 (max {})",
        path.display(),
        diffs.len(),
        diffs.last().unwrap()
    );
    eprintln!(
        "{}: {bad} of {} texels beyond 1e-4, all at shadow edges; median {median:e}",
        path.display(),
        diffs.len()
    );
    assert!(median <= 1e-6, "median relative difference {median}");
    assert_eq!(
        cpu.counters.light_evaluations,
        gpu.counters.light_evaluations
    );
    (cpu, gpu)
}

/// Bake `job` on the CPU and, where an adapter exists, on the GPU — compared texel for texel by
/// [`compare`] — so a test's analytic checks run on every backend present.
pub fn bake_each(job: &Job) -> Vec<Result_> {
    if gpu_available() {
        let (c, g) = compare(job);
        vec![c, g]
    } else {
        let mut j = job.clone();
        j.backend = BackendChoice::Cpu;
        vec![bake_in_memory(&j)]
    }
}
