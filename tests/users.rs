//! lumel as its users drive it: config files, incremental bakes and the CI gate, batches in
//! parallel, preview images.

mod common;
use common::*;
use glam::Vec3;
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Command, Output};

fn scene(light_y: f32) -> SceneBuilder {
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.4, 0.0, -0.4), Vec3::new(0.4, 0.8, 0.4)));
    s.light(
        json!({"type": "point", "intensity": 10.0}),
        Vec3::new(0.5, light_y, 0.2),
        None,
    );
    s
}

fn lumel(args: &[&str]) -> Output {
    Command::new(lumel_bin()).args(args).output().unwrap()
}

fn ok(o: &Output) -> Value {
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap_or(Value::Null)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Built-in defaults < lumel.toml defaults < its [levels.STEM] table < command-line flags;
/// an unknown key fails naming the key and the file.
#[test]
fn config_file_precedence_and_unknown_keys() {
    let d = tmpdir("users-config");
    let level = d.join("level.gltf");
    scene(2.0).write_gltf(&level);
    let other = d.join("other.gltf");
    scene(2.0).write_gltf(&other);
    std::fs::write(
        d.join("lumel.toml"),
        "texel_density = 8\nsamples = 2\npage_size = 128\noutput = \"baked\"\nbackend = \"cpu\"\n\n[levels.level]\nsamples = 3\n",
    )
    .unwrap();
    // [levels.level] beats the defaults; the defaults hold elsewhere; output is relative to
    // the config file.
    let r = ok(&lumel(&["bake", s(&level), "--json", "-q"]));
    assert_eq!(r["settings"]["samples"], 3);
    assert_eq!(r["settings"]["page_size"], 128);
    assert_eq!(r["settings"]["texel_density"], 8.0);
    assert_eq!(r["backend"]["name"], "cpu");
    assert!(d.join("baked/level.bake.json").exists());
    let r = ok(&lumel(&["bake", s(&other), "--json", "-q"]));
    assert_eq!(r["settings"]["samples"], 2);
    // Flags beat the file.
    let r = ok(&lumel(&[
        "bake",
        s(&level),
        "--json",
        "-q",
        "--samples",
        "5",
        "--force",
    ]));
    assert_eq!(r["settings"]["samples"], 5);
    assert_eq!(r["settings"]["page_size"], 128);
    // --config names another file.
    let alt = d.join("alt.toml");
    std::fs::write(&alt, "samples = 7\ntexel_density = 8\n").unwrap();
    let r = ok(&lumel(&[
        "bake",
        s(&level),
        "--json",
        "-q",
        "--config",
        s(&alt),
        "-o",
        s(&d.join("alt")),
    ]));
    assert_eq!(r["settings"]["samples"], 7);
    // Unknown key.
    std::fs::write(d.join("lumel.toml"), "texel_densty = 8\n").unwrap();
    let o = lumel(&["bake", s(&level), "-q"]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("texel_densty") && e.contains("lumel.toml"),
        "{e}"
    );
}

fn mtime(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

/// A second identical bake is skipped and touches nothing; a lights change re-bakes without
/// re-unwrapping; `--check` fails on stale or missing outputs and passes on fresh ones.
#[test]
fn incremental_bakes_and_the_check_gate() {
    let d = tmpdir("users-incr");
    let level = d.join("level.gltf");
    let mut sc = scene(2.0);
    sc.lights.clear();
    sc.nodes.pop();
    sc.roots.pop();
    sc.write_gltf(&level);
    let rig = d.join("rig.json");
    let write_rig = |y: f32| {
        std::fs::write(
            &rig,
            json!({"lights": [{"type": "point", "position": [0.5, y, 0.2], "intensity": 10.0}]})
                .to_string(),
        )
        .unwrap()
    };
    write_rig(2.0);
    let out = d.join("out");
    let args = |extra: &[&str]| {
        let mut v = vec!["bake", s(&level), "-o", s(&out), "--lights", s(&rig)];
        v.extend_from_slice(&["--backend", "cpu", "--texel-density", "8", "--json", "-q"]);
        v.extend_from_slice(extra);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        Command::new(lumel_bin())
            .args(args(extra))
            .output()
            .unwrap()
    };
    // --check before any bake: missing.
    assert_eq!(run(&["--check"]).status.code(), Some(1));
    let first = ok(&run(&[]));
    assert_eq!(first["unwrap_cached"], false);
    assert_eq!(first["validity_cached"], false);
    // The floor under the box: samples inside it, so validity's verdicts matter.
    assert!(first["stats"]["invalid_samples"].as_u64().unwrap() > 0);
    let page = out.join("level_lm0.exr");
    let (bytes, t0) = (std::fs::read(&page).unwrap(), mtime(&page));
    ok(&run(&["--check"]));
    // Identical bake: skipped, nothing rewritten.
    let again = ok(&run(&[]));
    assert_eq!(again["skipped"], true);
    assert_eq!(again["bake_key"], first["bake_key"]);
    assert_eq!(mtime(&page), t0);
    assert_eq!(std::fs::read(&page).unwrap(), bytes);
    // --force re-bakes the same bytes.
    let forced = ok(&run(&["--force"]));
    assert!(forced.get("skipped").is_none());
    assert_eq!(forced["validity_cached"], true);
    assert_eq!(std::fs::read(&page).unwrap(), bytes);
    // The lights move: stale, then re-baked — without xatlas (same geometry).
    write_rig(1.5);
    let o = run(&["--check"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("stale"));
    let moved = ok(&run(&[]));
    assert!(moved.get("skipped").is_none());
    assert_eq!(moved["unwrap_cached"], true);
    assert_eq!(
        moved["validity_cached"], true,
        "validity never reads the lights"
    );
    assert_eq!(
        moved["stats"]["invalid_samples"],
        first["stats"]["invalid_samples"]
    );
    assert_ne!(std::fs::read(&page).unwrap(), bytes);
    ok(&run(&["--check"]));
    // A fresh bake in an empty folder gives the same bytes as the cached-unwrap bake.
    let out2 = d.join("out2");
    let o = Command::new(lumel_bin())
        .args(["bake", s(&level), "-o", s(&out2), "--lights", s(&rig)])
        .args(["--backend", "cpu", "--texel-density", "8", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(out2.join("level_lm0.exr")).unwrap(),
        std::fs::read(&page).unwrap()
    );
    // An output modified by hand is stale too.
    std::fs::write(&page, b"not an exr").unwrap();
    assert_eq!(run(&["--check"]).status.code(), Some(1));
}

/// The validity cache: taken only for the very samples and triangles it was made for, read
/// (its verdicts are the ones the bake uses), and a cached bake is byte for byte a fresh one.
#[test]
fn the_validity_cache_serves_only_its_own_samples() {
    let d = tmpdir("users-validity");
    let level = d.join("level.glb");
    scene(2.0).write_glb(&level);
    let out = d.join("out");
    let cache = out.join("level.validity.bin");
    let mut j = job(&level, &out);
    let first = lumel::pipeline::run(&j).unwrap();
    assert!(!first.validity_cached);
    assert!(first.stats.invalid_samples > 0, "the floor under the box");
    assert!(cache.exists());
    // Other samples per texel: other samples, recomputed (and the cache rewritten for them).
    j.overrides.samples = Some(2);
    let two = lumel::pipeline::run(&j).unwrap();
    assert!(!two.validity_cached);
    assert!(two.stats.invalid_samples > first.stats.invalid_samples);
    // Again, with another ambient and shadow setting: taken, and the outputs are a fresh bake's.
    j.overrides.shadow_samples = Some(3);
    let again = lumel::pipeline::run(&j).unwrap();
    assert!(again.validity_cached);
    assert_eq!(again.stats.invalid_samples, two.stats.invalid_samples);
    let mut fresh = j.clone();
    fresh.out_dir = d.join("fresh");
    let f = lumel::pipeline::run(&fresh).unwrap();
    assert!(!f.validity_cached);
    assert_eq!(f.output_sha256, again.output_sha256);
    // The bake uses the file's verdicts: with every flag cleared (the key kept), nothing is
    // dropped.
    let mut bytes = std::fs::read(&cache).unwrap();
    bytes[32..].fill(0);
    std::fs::write(&cache, &bytes).unwrap();
    let cleared = lumel::pipeline::run(&j).unwrap();
    assert!(cleared.validity_cached);
    assert_eq!(cleared.stats.invalid_samples, 0);
    // A damaged file is not taken: recomputed, the fresh bake's outputs.
    std::fs::write(&cache, &bytes[..bytes.len() - 1]).unwrap();
    let damaged = lumel::pipeline::run(&j).unwrap();
    assert!(!damaged.validity_cached);
    assert_eq!(damaged.output_sha256, f.output_sha256);
    // The box moves by a millimetre: other triangles, recomputed.
    let mut moved = SceneBuilder::default();
    moved.add(floor(2.0, 0.0));
    moved.add(boxm(
        Vec3::new(-0.4, 0.0, -0.399),
        Vec3::new(0.4, 0.8, 0.401),
    ));
    moved.write_glb(&level);
    let m = lumel::pipeline::run(&j).unwrap();
    assert!(!m.validity_cached);
    assert!(m.stats.invalid_samples > 0);
}

/// Three levels, one broken, two at a time: the good two bake, exit 1, the broken one named.
#[test]
fn parallel_batch_with_a_broken_level() {
    let d = tmpdir("users-batch");
    let (a, b, c) = (d.join("a.gltf"), d.join("b.glb"), d.join("c.gltf"));
    scene(2.0).write_gltf(&a);
    scene(1.5).write_glb(&b);
    std::fs::write(&c, b"{\"asset\": 5}").unwrap();
    let out = d.join("out");
    let o = Command::new(lumel_bin())
        .args(["bake", s(&a), s(&c), s(&b), "-o", s(&out), "--jobs", "2"])
        .args(["--backend", "cpu", "--texel-density", "8", "--json"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("c.gltf"), "{err}");
    assert!(err.contains("2 of 3 levels baked"), "{err}");
    let reports: Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = reports.as_array().unwrap();
    assert_eq!(r.len(), 3);
    assert!(r[0]["stats"]["texels"].as_u64().unwrap() > 0);
    assert!(r[1]["error"].as_str().unwrap().contains("c.gltf"));
    assert!(r[2]["stats"]["texels"].as_u64().unwrap() > 0);
    assert!(out.join("a/a.gltf").exists() && out.join("b/b.glb").exists());
}

/// The preview of a spotlit floor seen from above is bright inside the cone and dark outside.
#[test]
fn preview_shows_the_spot_where_the_light_is() {
    let d = tmpdir("users-preview");
    let mut sc = SceneBuilder::default();
    sc.add(floor(2.0, 0.0));
    sc.light(
        json!({"type": "spot", "intensity": 20.0, "spot": {"innerConeAngle": 0.3, "outerConeAngle": 0.5}}),
        Vec3::new(1.0, 2.0, 0.0),
        Some(Vec3::NEG_Y),
    );
    let level = d.join("spot.gltf");
    sc.write_gltf(&level);
    let out = d.join("out");
    ok(&lumel(&[
        "bake",
        s(&level),
        "-o",
        s(&out),
        "--backend",
        "cpu",
        "--texel-density",
        "16",
        "-q",
    ]));
    let png = d.join("preview.png");
    // Straight down from 6 m: image right = +x, image centre = the origin.
    let r = ok(&lumel(&[
        "preview",
        s(&out.join("spot.gltf")),
        "-o",
        s(&png),
        "--camera",
        "0,6,0:0,0,0:60",
        "--size",
        "400x400",
        "--json",
    ]));
    assert_eq!(r["pages"], 1);
    let img = image::open(&png).unwrap().to_luma8();
    assert_eq!(img.dimensions(), (400, 400));
    // The floor spans x ∈ [-2, 2]; at 6 m with a 60° view, 1 m is 400 / (2·6·tan 30°) px.
    let px_per_m = 400.0 / (2.0 * 6.0 * 30f32.to_radians().tan());
    let at = |x: f32, z: f32| {
        let (u, v) = (200.0 + x * px_per_m, 200.0 + z * px_per_m);
        img.get_pixel(u as u32, v as u32).0[0] as f32
    };
    let inside = at(1.0, 0.0);
    let outside = at(-1.5, 0.0);
    assert!(inside > 100.0, "spot centre {inside}");
    assert!(
        outside < 0.1 * inside,
        "outside the cone {outside} vs {inside}"
    );
    // Light falls off across the cone's edge, not in a step at the image's middle.
    assert!(at(1.0, 0.0) > at(1.0, 0.9) && at(1.0, 0.9) >= at(1.0, 1.5));
    let distinct: std::collections::HashSet<u8> = img.pixels().map(|p| p.0[0]).collect();
    assert!(distinct.len() > 30);
}
