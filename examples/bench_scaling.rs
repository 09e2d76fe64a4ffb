//! Benchmark (not a test): how bake time grows with texels, lights, samples per texel and
//! triangles, one knob at a time, with the exponent of a least-squares fit of log(time) against
//! log(knob), for the whole bake and for the shading stage alone (the per-sample, per-light
//! work). Prints a Markdown table per sweep, with every stage's time, and a summary.
//!
//! The level is scenes/room.gltf (its own lights stripped). Time is the bake proper — BVH build,
//! raster, validity, light tiles, shading, post — measured in-process on prepared (loaded and
//! unwrapped) input; the unwrap and file writing are reported apart by `lumel bake`.
//! - texels: density d/2 … 4d with page sizes 256² … 2048² (the same level at ×2 resolution
//!   per step: ×4 texels), 4 lights, 1 sample;
//! - lights: 1, 4, 16, 64 range-less point lights (no culling possible);
//! - samples per texel: 1, 4, 16, 64;
//! - triangles: the room's unwrapped mesh subdivided m² times per triangle (≈ 10k → 600k
//!   triangles) with the same TEXCOORD_1, baked with --keep-uvs so texels stay fixed.
//!
//! ```text
//! cargo run --release --example bench_scaling [-- --density 16] [--quick]
//!     [--only texels|lights|samples|triangles] [--bvh fastest|fast|medium|slow] [--keep]
//!     [--repeat N]
//! ```
//!
//! `--keep` leaves the generated levels (the subdivided rooms, the light rigs) in the folder it
//! names at the end, to bake or profile one step on its own.
use anyhow::Result;
use glam::Vec3;
use lumel::pipeline::{self, Job};
use lumel::settings::{BackendChoice, Overrides, Quality};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

const ROOM: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/room.gltf");

/// The room without its lights (the sweeps add their own through a lights file).
fn lightless_room(dir: &Path) -> Result<PathBuf> {
    let mut g: serde_json::Value = serde_json::from_slice(&std::fs::read(ROOM)?)?;
    g.as_object_mut().unwrap().remove("extensions");
    g.as_object_mut().unwrap().remove("extensionsUsed");
    g["nodes"] = json!([g["nodes"][0].clone()]);
    g["scenes"][0]["nodes"] = json!([0]);
    g["buffers"][0]["uri"] = json!(
        Path::new(ROOM)
            .with_file_name("room.bin")
            .display()
            .to_string()
    );
    let path = dir.join("room_bare.gltf");
    std::fs::write(&path, serde_json::to_vec(&g)?)?;
    Ok(path)
}

/// N point lights on a grid under the ceiling, total intensity fixed.
fn lights_file(dir: &Path, n: usize) -> Result<PathBuf> {
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let lights: Vec<_> = (0..n)
        .map(|i| {
            let (c, r) = ((i % cols) as f32, (i / cols) as f32);
            json!({"type": "point", "intensity": 80.0 / n as f32,
                "position": [-4.5 + 9.0 * (c + 0.5) / cols as f32, 2.9,
                             -3.5 + 7.0 * (r + 0.5) / rows as f32 + 0.1]})
        })
        .collect();
    let path = dir.join(format!("lights{n}.json"));
    std::fs::write(&path, serde_json::to_vec(&json!({"lights": lights}))?)?;
    Ok(path)
}

/// `--bvh`: the BVH build quality for every bake (default: the preset's).
static BVH: std::sync::OnceLock<Option<lumel::bvh::BuildQuality>> = std::sync::OnceLock::new();

fn job(input: &Path, dir: &Path, lights: &Path, density: f32, samples: u32, keep: bool) -> Job {
    job_paged(input, dir, lights, density, samples, keep, 2048)
}

fn job_paged(
    input: &Path,
    dir: &Path,
    lights: &Path,
    density: f32,
    samples: u32,
    keep: bool,
    page: u32,
) -> Job {
    Job {
        input: input.to_path_buf(),
        out_dir: dir.to_path_buf(),
        quality: Quality::Normal,
        overrides: Overrides {
            texel_density: Some(density),
            samples: Some(samples),
            page_size: Some(page),
            keep_uvs: keep,
            bvh_quality: BVH.get().copied().flatten(),
            ..Default::default()
        },
        lights: Some(lights.to_path_buf()),
        backend: BackendChoice::Cpu,
        png: false,
        progress: false,
    }
}

struct Run {
    bake_s: f64,
    shade_s: f64,
    /// (bvh, raster, validity, post) seconds.
    stages: [f64; 4],
    pages: u32,
    texels: usize,
    samples: usize,
    triangles: usize,
}

/// Best of `repeat` bakes of a prepared job (the machines are noisy).
fn bake(j: &Job, repeat: usize) -> Result<Run> {
    let mut p = pipeline::prepare(j)?;
    let mut best: Option<Run> = None;
    for _ in 0..repeat {
        let t = Instant::now();
        let b = pipeline::bake_prepared(&mut p, BackendChoice::Cpu, false)?;
        let r = Run {
            bake_s: t.elapsed().as_secs_f64(),
            shade_s: p.timings["bake"],
            stages: ["bvh", "raster", "validity", "post"].map(|k| p.timings[k]),
            pages: p.atlas.pages,
            texels: b.samples.texels.len(),
            samples: b.samples.samples.len(),
            triangles: p.scene.triangle_count(),
        };
        if best.as_ref().is_none_or(|b| r.bake_s < b.bake_s) {
            best = Some(r);
        }
    }
    Ok(best.unwrap())
}

/// Least-squares slope of log(y) against log(x).
fn exponent(xs: &[f64], ys: &[f64]) -> f64 {
    let lx: Vec<f64> = xs.iter().map(|x| x.ln()).collect();
    let ly: Vec<f64> = ys.iter().map(|y| y.ln()).collect();
    let n = lx.len() as f64;
    let (mx, my) = (lx.iter().sum::<f64>() / n, ly.iter().sum::<f64>() / n);
    let sxy: f64 = lx.iter().zip(&ly).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = lx.iter().map(|x| (x - mx).powi(2)).sum();
    sxy / sxx
}

/// The room's unwrapped mesh with every triangle cut into m² (UVs interpolated), as a glTF
/// with TEXCOORD_1 in [0, 1]; `p` is a prepared bake of the bare room (one page).
fn subdivided(dir: &Path, p: &pipeline::Prepared, m: usize) -> Result<PathBuf> {
    let (mut pos, mut nrm, mut uv) = (Vec::new(), Vec::new(), Vec::new());
    let origin = p.scene.origin.as_vec3();
    let size = p.atlas.page_size as f32;
    for iu in &p.atlas.instances {
        let inst = &p.scene.instances[iu.instance];
        for t in &iu.triangles {
            let v = t.map(|k| iu.vertices[k as usize]);
            let at = |a: f32, b: f32| {
                let c = 1.0 - a - b;
                let q = |f: &dyn Fn(usize) -> Vec3| f(0) * c + f(1) * a + f(2) * b;
                let pp = q(&|i| inst.positions[v[i].xref as usize]) + origin;
                let nn = q(&|i| inst.normals[v[i].xref as usize]).normalize();
                let uu = v[0].uv * c + v[1].uv * a + v[2].uv * b;
                (pp, nn, uu / size)
            };
            let f = m as f32;
            for i in 0..m {
                for j in 0..m - i {
                    let (a, b) = (i as f32 / f, j as f32 / f);
                    let mut tri = |pts: [(f32, f32); 3]| {
                        for (a, b) in pts {
                            let (pp, nn, uu) = at(a, b);
                            pos.push(pp);
                            nrm.push(nn);
                            uv.push(uu);
                        }
                    };
                    let d = 1.0 / f;
                    tri([(a, b), (a + d, b), (a, b + d)]);
                    if i + j + 1 < m {
                        tri([(a + d, b), (a + d, b + d), (a, b + d)]);
                    }
                }
            }
        }
    }
    let n = pos.len();
    let mut bin: Vec<u8> = Vec::with_capacity(n * 32);
    for p in &pos {
        bin.extend(bytemuck::cast_slice(&p.to_array()));
    }
    for v in &nrm {
        bin.extend(bytemuck::cast_slice(&v.to_array()));
    }
    for u in &uv {
        bin.extend(bytemuck::cast_slice(&u.to_array()));
    }
    let (lo, hi) = pos.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let name = format!("room_x{m}");
    std::fs::write(dir.join(format!("{name}.bin")), &bin)?;
    let g = json!({
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2, "TEXCOORD_1": 2}}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3", "min": lo.to_array(), "max": hi.to_array()},
            {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC2"}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 12 * n},
            {"buffer": 0, "byteOffset": 12 * n, "byteLength": 12 * n},
            {"buffer": 0, "byteOffset": 24 * n, "byteLength": 8 * n}],
        "buffers": [{"byteLength": bin.len(), "uri": format!("{name}.bin")}]
    });
    let path = dir.join(format!("{name}.gltf"));
    std::fs::write(&path, serde_json::to_vec(&g)?)?;
    Ok(path)
}

struct Sweep {
    name: &'static str,
    knob: &'static str,
    xs: Vec<f64>,
    runs: Vec<Run>,
}

impl Sweep {
    fn new(name: &'static str, knob: &'static str) -> Self {
        Sweep {
            name,
            knob,
            xs: Vec::new(),
            runs: Vec::new(),
        }
    }
}

fn report(s: &Sweep) -> (f64, f64) {
    println!("\n### {}\n", s.name);
    println!(
        "| {} | pages | texels | samples | triangles | bvh | raster | validity | shading | post | bake (s) |",
        s.knob
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (x, r) in s.xs.iter().zip(&s.runs) {
        let [bvh, raster, validity, post] = r.stages;
        println!(
            "| {x} | {} | {} | {} | {} | {bvh:.3} | {raster:.3} | {validity:.3} | {:.3} | {post:.3} | {:.3} |",
            r.pages, r.texels, r.samples, r.triangles, r.shade_s, r.bake_s
        );
    }
    let bake: Vec<f64> = s.runs.iter().map(|r| r.bake_s).collect();
    let shade: Vec<f64> = s.runs.iter().map(|r| r.shade_s).collect();
    let (eb, es) = (exponent(&s.xs, &bake), exponent(&s.xs, &shade));
    println!(
        "\nexponent in {}: whole bake {eb:.2}, shading stage {es:.2}",
        s.knob
    );
    let _ = std::io::stdout().flush();
    (eb, es)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let density: f32 = args
        .iter()
        .position(|a| a == "--density")
        .and_then(|i| args.get(i + 1))
        .map_or(Ok(16.0), |s| s.parse())?;
    let quick = args.iter().any(|a| a == "--quick");
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    // `--only texels|lights|samples|triangles`: one sweep.
    let only = arg("--only").cloned();
    let runs = |name: &str| only.as_deref().is_none_or(|o| o == name);
    let bvh = arg("--bvh")
        .map(|q| serde_json::from_value(json!(q)))
        .transpose()?;
    BVH.set(bvh).ok();
    // `--repeat N`: best of N bakes per step (default 3; 1 with `--quick`). The minimum of more
    // bakes is less at the mercy of a noisy machine; every step takes the same N.
    let repeat = match arg("--repeat") {
        Some(n) => n.parse::<usize>()?.max(1),
        None if quick => 1,
        None => 3,
    };
    let dir = std::env::temp_dir().join(format!("lumel-bench-scaling-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let room = lightless_room(&dir)?;
    let four = lights_file(&dir, 4)?;
    println!(
        "lumel bench_scaling on {} threads, best of {repeat} bakes per step",
        rayon::current_num_threads()
    );
    let mut summary = Vec::new();

    if runs("texels") {
        let mut s = Sweep::new("Texels (density ×2 per step)", "texels/m");
        // The same level at ×2 resolution per step: density and page size double together.
        for k in 0..4 {
            let d = density / 2.0 * 2f32.powi(k);
            let page = 256 << k;
            s.xs.push(d as f64);
            s.runs.push(bake(
                &job_paged(&room, &dir, &four, d, 1, false, page),
                repeat,
            )?);
        }
        // Fit against texels themselves, not density.
        s.xs = s.runs.iter().map(|r| r.texels as f64).collect();
        s.knob = "texels";
        summary.push(("texels", report(&s), "1.0 ± 0.1"));
    }

    if runs("lights") {
        let mut s = Sweep::new("Lights (range-less point lights, unculled)", "lights");
        for n in [1usize, 4, 16, 64] {
            let l = lights_file(&dir, n)?;
            s.xs.push(n as f64);
            s.runs
                .push(bake(&job(&room, &dir, &l, density, 1, false), repeat)?);
        }
        summary.push(("lights", report(&s), "1.0 ± 0.1"));
    }

    if runs("samples") {
        let mut s = Sweep::new("Samples per texel", "samples/texel");
        for n in [1u32, 4, 16, 64] {
            s.xs.push(n as f64);
            s.runs
                .push(bake(&job(&room, &dir, &four, density, n, false), repeat)?);
        }
        summary.push(("samples", report(&s), "1.0 ± 0.1"));
    }

    if runs("triangles") {
        let mut s = Sweep::new(
            "Triangles (the room subdivided, same TEXCOORD_1, --keep-uvs)",
            "triangles",
        );
        let base = pipeline::prepare(&job(&room, &dir, &four, density, 1, false))?;
        if base.atlas.pages != 1 {
            anyhow::bail!(
                "the room needs one 2048² page at {density} texels/m for the triangle sweep"
            );
        }
        let steps: &[usize] = if quick {
            &[9, 18, 36]
        } else {
            &[9, 18, 36, 72]
        };
        for &m in steps {
            let level = subdivided(&dir, &base, m)?;
            let r = bake(&job(&level, &dir, &four, density, 1, true), repeat)?;
            s.xs.push(r.triangles as f64);
            s.runs.push(r);
        }
        summary.push(("triangles", report(&s), "≤ 0.3"));
    }

    println!(
        "\n### Summary\n\n| knob | exponent, whole bake | exponent, shading stage | goal |\n|---|---:|---:|---|"
    );
    for (k, (eb, es), goal) in summary {
        println!("| {k} | {eb:.2} | {es:.2} | {goal} |");
    }
    if args.iter().any(|a| a == "--keep") {
        println!("\nlevels kept in {}", dir.display());
    } else {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
