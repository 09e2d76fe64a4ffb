//! Benchmark (not a test): lumel's CPU occlusion rate on a level's real shadow rays.
//!
//! Rays are the ones a bake traces: from a level's texel samples (raster + validity, in texel
//! order), offset off the surface, towards each of the first `--lights` point lights of its
//! rig. Writes `mesh.bin` (the occluder triangles, 9 × f32 LE each, scene units), `rays.bin`
//! (origin, direction, tmax: 7 × f32 LE each) and `lumel.bin` (1 byte per ray: occluded), then
//! traces them on 1 thread and on every thread — with the bake's 8-wide BVH, and, for a ratio
//! in the same run, with obvhs's CWBVH (the layout before it) — and prints the rates as JSON.
//! `tools/bench_embree.py` runs this, traces the same files with Embree and prints the ratio.
//!
//!     cargo run --release --example bench_occlusion -- SCENE --lights RIG.json -o DIR
//!         [--rays 2000000] [--point-lights 8] [--density 8] [--repeat 3] [--bvh QUALITY]
use anyhow::{Context, Result, bail};
use glam::Vec3;
use lumel::bvh::{BuildQuality, Layout, NO_OCCLUDER, Occluders, offset_ray_origin};
use lumel::lights::KIND_POINT;
use lumel::pipeline::{self, Job};
use lumel::settings::{BackendChoice, Overrides, Quality};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

struct Args {
    scene: PathBuf,
    lights: Option<PathBuf>,
    out: PathBuf,
    rays: usize,
    point_lights: usize,
    density: f32,
    repeat: usize,
    bvh: Option<BuildQuality>,
}

fn parse() -> Result<Args> {
    let mut a = Args {
        scene: PathBuf::new(),
        lights: None,
        out: PathBuf::from("target/bench_occlusion"),
        rays: 2_000_000,
        point_lights: 8,
        density: 8.0,
        repeat: 3,
        bvh: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        let mut val = || it.next().with_context(|| format!("{x} needs a value"));
        match x.as_str() {
            "--lights" => a.lights = Some(val()?.into()),
            "-o" | "--out" => a.out = val()?.into(),
            "--rays" => a.rays = val()?.parse()?,
            "--point-lights" => a.point_lights = val()?.parse()?,
            "--density" => a.density = val()?.parse()?,
            "--repeat" => a.repeat = val()?.parse()?,
            "--bvh" => {
                a.bvh = Some(match val()?.as_str() {
                    "fastest" => BuildQuality::Fastest,
                    "fast" => BuildQuality::Fast,
                    "medium" => BuildQuality::Medium,
                    "slow" => BuildQuality::Slow,
                    q => bail!("--bvh: unknown quality {q}"),
                })
            }
            s if !s.starts_with('-') => a.scene = s.into(),
            s => bail!("unknown flag {s}"),
        }
    }
    if a.scene.as_os_str().is_empty() {
        bail!("usage: bench_occlusion SCENE [--lights RIG] [-o DIR] [--rays N]");
    }
    Ok(a)
}

/// (origin, direction, tmax) per ray, in scene units.
type RayRec = [f32; 7];

/// Trace every ray; with `lights` > 0, keep a shadow cache per light as the bake does (ray i
/// goes to light i mod `lights`: the rays are written sample by sample).
fn trace(occ: &Occluders, rays: &[RayRec], lights: usize) -> Vec<u8> {
    let chunk = 4096 * lights.max(1);
    rays.par_chunks(chunk)
        .flat_map_iter(|c| {
            let mut cache = vec![NO_OCCLUDER; lights];
            c.iter().enumerate().map(move |(i, r)| {
                let o = Vec3::new(r[0], r[1], r[2]);
                let d = Vec3::new(r[3], r[4], r[5]);
                let hit = if lights == 0 {
                    occ.occluded(o, d, r[6])
                } else {
                    occ.occluded_cached(o, d, r[6], &mut cache[i % lights])
                };
                hit as u8
            })
        })
        .collect()
}

fn main() -> Result<()> {
    let a = parse()?;
    std::fs::create_dir_all(&a.out)?;
    let job = Job {
        input: a.scene.clone(),
        out_dir: a.out.clone(),
        quality: Quality::Normal,
        overrides: Overrides {
            texel_density: Some(a.density),
            samples: Some(1),
            ..Default::default()
        },
        lights: a.lights.clone(),
        backend: BackendChoice::Cpu,
        png: false,
        progress: false,
    };
    let p = pipeline::prepare(&job)?;
    let (samples, _) = pipeline::texel_samples(&p);
    let s = &samples.samples;
    if s.is_empty() {
        bail!("{}: no texel samples", a.scene.display());
    }
    // The rig's point lights, then (when it has fewer) lights 1 m off evenly spaced samples,
    // so the set is inside the level's playable space whatever the rig.
    let mut point: Vec<[f32; 3]> = p
        .plan
        .light_data
        .iter()
        .filter(|l| l.kind == KIND_POINT)
        .take(a.point_lights)
        .map(|l| l.position)
        .collect();
    let extra = a.point_lights.saturating_sub(point.len());
    for k in 0..extra {
        let smp = &s[(2 * k + 1) * s.len() / (2 * extra)];
        point.push((Vec3::from(smp.position) + Vec3::from(smp.normal)).to_array());
    }
    let per_sample = point.len();
    // Runs of BLOCK consecutive samples (the bake's own order and coherence), spread evenly
    // over the level.
    const BLOCK: usize = 1024;
    let want = a.rays.div_ceil(per_sample).min(s.len());
    let stride = (s.len() / want).max(1);
    let scale = p.scene.extent();
    let mut rays: Vec<RayRec> = Vec::with_capacity(want * per_sample);
    let picked = (0..s.len())
        .step_by(BLOCK * stride)
        .flat_map(|b| b..(b + BLOCK).min(s.len()));
    for smp in picked.map(|i| &s[i]) {
        let pos = Vec3::from(smp.position);
        let ng = Vec3::from(smp.geo_normal);
        for l in &point {
            let v = Vec3::from(*l) - pos;
            let d = v.length();
            let dir = v / d;
            let side = if ng.dot(dir) >= 0.0 { ng } else { -ng };
            let o = offset_ray_origin(pos, side, scale);
            rays.push([o.x, o.y, o.z, dir.x, dir.y, dir.z, d * (1.0 - 1e-5)]);
        }
        if rays.len() >= a.rays {
            break;
        }
    }
    rays.truncate(a.rays);
    let tris = lumel::plan::occluder_triangles(&p.scene);
    let t = Instant::now();
    let quality = a.bvh.unwrap_or(p.settings.bvh_quality);
    let occ = Occluders::build(&tris, Layout::Wide, quality);
    let build_s = t.elapsed().as_secs_f64();
    // obvhs's own CWBVH, traced the same way: the old layout, for a ratio measured in this run.
    let t = Instant::now();
    let cw = Occluders::build(&tris, Layout::CwBvh, quality);
    let cw_build_s = t.elapsed().as_secs_f64();

    let mut rates = Vec::new();
    let threads = rayon::current_num_threads();
    let mut hits = Vec::new();
    for n in [1, threads] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build()?;
        for (mode, lights) in [("traversal", 0), ("shadow_cache", per_sample)] {
            let mut best = f64::INFINITY;
            for _ in 0..a.repeat {
                let t = Instant::now();
                let h = pool.install(|| trace(&occ, &rays, lights));
                best = best.min(t.elapsed().as_secs_f64());
                if !hits.is_empty() && h != hits {
                    bail!("the shadow cache changed an answer");
                }
                hits = h;
            }
            rates.push(serde_json::json!({
                "threads": n, "mode": mode, "seconds": best,
                "mrays_per_s": rays.len() as f64 / best / 1e6
            }));
        }
        let mut best = f64::INFINITY;
        let mut differ = 0;
        for _ in 0..a.repeat {
            let t = Instant::now();
            let h = pool.install(|| trace(&cw, &rays, 0));
            best = best.min(t.elapsed().as_secs_f64());
            differ = h.iter().zip(&hits).filter(|(a, b)| a != b).count();
        }
        rates.push(serde_json::json!({
            "threads": n, "mode": "cwbvh_traversal", "seconds": best,
            "mrays_per_s": rays.len() as f64 / best / 1e6, "rays_differing": differ
        }));
    }
    let occluded = hits.iter().filter(|&&h| h != 0).count();
    std::fs::write(
        a.out.join("mesh.bin"),
        bytemuck::cast_slice::<[Vec3; 3], u8>(&tris),
    )?;
    std::fs::write(
        a.out.join("rays.bin"),
        bytemuck::cast_slice::<RayRec, u8>(&rays),
    )?;
    std::fs::write(a.out.join("lumel.bin"), &hits)?;
    let report = serde_json::json!({
        "scene": a.scene.display().to_string(),
        "triangles": tris.len(),
        "rays": rays.len(),
        "point_lights": point.len(),
        "occluded_fraction": occluded as f64 / rays.len() as f64,
        "bvh": format!("lumel 8-wide, from obvhs PLOC {quality:?}"),
        "bvh_build_s": build_s,
        "cwbvh_build_s": cw_build_s,
        "lumel": rates,
        "files": a.out.display().to_string(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
