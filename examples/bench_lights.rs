//! Benchmark (not a test): bake time against the number of range-limited point lights at
//! constant overlap — 10, 100 and 1,000 lights over the same 40 × 40 m floor, each light's
//! range shrinking with the spacing so every texel sees about the same number of lights —
//! culled (per-tile light lists) and brute force, in one run. Prints a table and the ratios.
//!
//!     cargo run --release --example bench_lights [-- --density TEXELS_PER_M]
use lumel::pipeline::{self, Job};
use lumel::settings::{BackendChoice, Overrides, Quality};
use std::io::Write;
use std::time::Instant;

/// A 40 × 40 m floor quad as .gltf + .bin.
fn write_floor(dir: &std::path::Path) -> std::path::PathBuf {
    let h = 20.0f32;
    let pos = [[-h, 0.0, -h], [-h, 0.0, h], [h, 0.0, h], [h, 0.0, -h]];
    let mut bin = Vec::new();
    for p in pos {
        for c in p {
            bin.extend_from_slice(&f32::to_le_bytes(c));
        }
    }
    for _ in 0..4 {
        for c in [0.0f32, 1.0, 0.0] {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in [0u32, 1, 2, 0, 2, 3] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    std::fs::write(dir.join("floor.bin"), &bin).unwrap();
    let gltf = serde_json::json!({
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-h, 0.0, -h], "max": [h, 0.0, h]},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": 6, "type": "SCALAR"}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 48},
            {"buffer": 0, "byteOffset": 48, "byteLength": 48},
            {"buffer": 0, "byteOffset": 96, "byteLength": 24}],
        "buffers": [{"byteLength": bin.len(), "uri": "floor.bin"}]
    });
    let path = dir.join("floor.gltf");
    std::fs::write(&path, serde_json::to_vec(&gltf).unwrap()).unwrap();
    path
}

/// N lights on a grid over the floor; range = 1.5 × spacing (≈ 7 lights reach each texel).
fn write_lights(dir: &std::path::Path, n: usize) -> std::path::PathBuf {
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let (sx, sz) = (40.0 / cols as f32, 40.0 / rows as f32);
    let spacing = sx.max(sz);
    let lights: Vec<_> = (0..n)
        .map(|i| {
            let (c, r) = ((i % cols) as f32, (i / cols) as f32);
            serde_json::json!({"type": "point", "intensity": 5.0,
                "position": [-20.0 + (c + 0.5) * sx, 0.25 * spacing, -20.0 + (r + 0.5) * sz],
                "range": 1.5 * spacing})
        })
        .collect();
    let path = dir.join(format!("lights{n}.json"));
    std::fs::write(
        &path,
        serde_json::to_vec(&serde_json::json!({"lights": lights})).unwrap(),
    )
    .unwrap();
    path
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let density: f32 = args
        .iter()
        .position(|a| a == "--density")
        .and_then(|i| args.get(i + 1))
        .map_or(16.0, |s| s.parse().expect("--density takes a number"));
    let dir = std::env::temp_dir().join(format!("lumel-bench-lights-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let floor = write_floor(&dir);
    println!(
        "| lights | culled: bake s | light evals / sample | tiles+bake s | brute force: bake s | evals / sample | culled speed-up |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    let mut base = None;
    for n in [10usize, 100, 1000] {
        let lights = write_lights(&dir, n);
        let mut row = Vec::new();
        for cull in [true, false] {
            let job = Job {
                input: floor.clone(),
                out_dir: dir.clone(),
                quality: Quality::Normal,
                overrides: Overrides {
                    texel_density: Some(density),
                    samples: Some(4),
                    page_size: Some(1024),
                    no_cull: !cull,
                    ..Default::default()
                },
                lights: Some(lights.clone()),
                backend: BackendChoice::Cpu,
                png: false,
                progress: false,
            };
            let mut p = pipeline::prepare(&job)?;
            let t = Instant::now();
            let b = pipeline::bake_prepared(&mut p, BackendChoice::Cpu, false)?;
            let wall = t.elapsed().as_secs_f64();
            let per = b.counters.light_evaluations as f64 / b.samples.samples.len() as f64;
            row.push((p.timings["bake"], per, wall));
        }
        let (c, f) = (row[0], row[1]);
        println!(
            "| {n} | {:.3} | {:.1} | {:.3} | {:.3} | {:.1} | {:.1}× |",
            c.0,
            c.1,
            c.2,
            f.0,
            f.1,
            f.0 / c.0
        );
        std::io::stdout().flush()?;
        base.get_or_insert(c.2);
        if n == 1000 {
            println!(
                "\nculled bake (tiles + bake) at 1,000 lights / at 10 lights: {:.2}×",
                c.2 / base.unwrap()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
