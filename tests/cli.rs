//! The `lumel` binary as a build pipeline uses it: outputs, exit codes, bad input, determinism.

mod common;
use common::*;
use glam::Vec3;
use serde_json::json;
use std::path::Path;
use std::process::Command;

fn lit_box_scene() -> SceneBuilder {
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.4, 0.0, -0.4), Vec3::new(0.4, 0.8, 0.4)));
    s.light(
        json!({"type": "point", "intensity": 10.0, "color": [1.0, 0.9, 0.8]}),
        Vec3::new(0.5, 2.0, 0.2),
        None,
    );
    s.scene_extras = Some(json!({"ambient": [0.05, 0.05, 0.05]}));
    s
}

fn bake(args: &[&str], envs: &[(&str, &str)]) -> std::process::Output {
    let mut c = Command::new(lumel_bin());
    c.arg("bake")
        .args(args)
        .args(["--texel-density", "16", "--page-size", "256", "--quiet"]);
    for (k, v) in envs {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn bake_writes_the_output_contract() {
    let d = tmpdir("contract");
    let input = d.join("level.gltf");
    lit_box_scene().write_gltf_bin(&input);
    let out = d.join("out");
    let o = bake(
        &[
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--json",
        ],
        &[],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // --json prints the report, and only the report, on stdout.
    let report: serde_json::Value =
        serde_json::from_slice(&o.stdout).expect("stdout is the JSON report");
    for k in [
        "lumel_version",
        "input",
        "settings",
        "backend",
        "pages",
        "effects",
        "stats",
        "timings_s",
        "warnings",
    ] {
        assert!(report.get(k).is_some(), "report lacks {k}");
    }
    for k in [
        "load", "unwrap", "bvh", "raster", "bake", "post", "write", "total",
    ] {
        assert!(report["timings_s"][k].as_f64().is_some(), "no timing {k}");
    }
    assert_eq!(report["input"]["sha256"].as_str().unwrap().len(), 64);
    let skipped: Vec<&str> = report["effects"]["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["effect"].as_str().unwrap())
        .collect();
    assert!(skipped.contains(&"specular") && skipped.contains(&"depth_cueing"));
    let names = files(&out);
    assert!(
        names.contains(&"level.gltf".into())
            && names.contains(&"level.bin".into())
            && names.contains(&"level.bake.json".into()),
        "{names:?}"
    );
    assert!(
        !names.iter().any(|n| n.ends_with(".tmp")),
        "temporary files left: {names:?}"
    );

    // EXR pages re-read; alpha is coverage; the count matches the report.
    let pages = report["pages"].as_array().unwrap();
    assert!(!pages.is_empty());
    let mut covered = 0;
    for p in pages {
        let page = lumel::output::exr::read_page(&out.join(p["file"].as_str().unwrap())).unwrap();
        let c = page.rgba.iter().filter(|px| px[3] == 1.0).count() as u64;
        assert_eq!(c, p["texels_covered"].as_u64().unwrap());
        assert!(page.rgba.iter().all(|px| px.iter().all(|v| v.is_finite())));
        covered += c;
    }
    assert_eq!(covered, report["stats"]["texels"].as_u64().unwrap());

    // The re-exported level loads, and every primitive has TEXCOORD_1 inside [0,1] and
    // TEXCOORD_0 (sets continuous from 0), and its node names its page.
    let (doc, buffers, _) = gltf::import(out.join("level.gltf")).unwrap();
    let mut prims = 0;
    for node in doc.nodes() {
        let Some(mesh) = node.mesh() else { continue };
        let extras: serde_json::Value =
            serde_json::from_str(node.extras().as_ref().unwrap().get()).unwrap();
        let page = extras["lumel"]["lightmap"]["page"].as_u64().unwrap() as usize;
        assert!(page < pages.len());
        for prim in mesh.primitives() {
            prims += 1;
            let r = prim.reader(|b| Some(&buffers[b.index()]));
            let uv: Vec<[f32; 2]> = r
                .read_tex_coords(1)
                .expect("TEXCOORD_1")
                .into_f32()
                .collect();
            assert!(r.read_tex_coords(0).is_some());
            assert!(
                uv.iter()
                    .all(|t| t.iter().all(|&c| (0.0..=1.0).contains(&c)))
            );
            assert_eq!(r.read_positions().unwrap().count(), uv.len());
        }
    }
    assert_eq!(prims, 2);
    // Both source meshes were replaced by their copies and are left out, with their data:
    // the level holds only the copies, and its buffer only what they use.
    assert_eq!(doc.meshes().count(), 2);
    assert_eq!(report["reexport"]["meshes"], 2);
    let used: usize = doc.views().map(|v| v.length()).sum();
    let buffer = doc.buffers().next().unwrap().length();
    assert!(
        buffer < used + 4 * doc.views().count(),
        "{buffer} bytes for {used}"
    );
    assert_eq!(
        report["reexport"]["bytes"].as_u64().unwrap(),
        std::fs::metadata(d.join("level.bin")).unwrap().len(),
        "the source's buffer, no more, is what was dropped"
    );
    validate(&out.join("level.gltf"));
}

/// Run the Khronos glTF validator when it is installed (.ci/run installs it and sets
/// LUMEL_REQUIRE_VALIDATOR=1, so in CI its absence is a failure, not a skip).
fn validate(path: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/validate.mjs");
    let o = Command::new("node")
        .arg(&script)
        .arg(path)
        .arg("--unused")
        .output();
    match o {
        Ok(o) if o.status.code() == Some(3) || o.status.success() => {
            if o.status.code() == Some(3) {
                assert!(
                    std::env::var("LUMEL_REQUIRE_VALIDATOR").is_err(),
                    "gltf-validator is not installed"
                );
                eprintln!("notice: gltf-validator not installed; validation skipped");
                return;
            }
            let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert_eq!(
                r["issues"]["numErrors"],
                0,
                "validator: {}",
                serde_json::to_string_pretty(&r["issues"]).unwrap()
            );
            // No mesh, accessor or buffer view is left unused (the tests' levels have none
            // unused to begin with).
            let unused: Vec<&str> = (r["issues"]["messages"].as_array().unwrap().iter())
                .filter(|m| m["code"] == "UNUSED_OBJECT")
                .filter_map(|m| m["pointer"].as_str())
                .filter(|p| {
                    let parts: Vec<&str> = p.split('/').collect();
                    parts.len() == 3 && ["meshes", "accessors", "bufferViews"].contains(&parts[1])
                })
                .collect();
            assert!(
                unused.is_empty(),
                "unused in {}: {unused:?}",
                path.display()
            );
        }
        Ok(o) => panic!("validator failed: {}", String::from_utf8_lossy(&o.stderr)),
        Err(_) => assert!(
            std::env::var("LUMEL_REQUIRE_VALIDATOR").is_err(),
            "node is not installed"
        ),
    }
}

#[test]
fn glb_in_glb_out() {
    let d = tmpdir("glb");
    let input = d.join("level.glb");
    lit_box_scene().write_glb(&input);
    let out = d.join("out");
    let o = bake(&[input.to_str().unwrap(), "-o", out.to_str().unwrap()], &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let names = files(&out);
    assert!(
        names.contains(&"level.glb".into()) && !names.contains(&"level.bin".into()),
        "{names:?}"
    );
    let (doc, buffers, _) = gltf::import(out.join("level.glb")).unwrap();
    assert_eq!(
        doc.meshes().count(),
        2,
        "the source's meshes, replaced, are left out"
    );
    for mesh in doc.meshes() {
        for prim in mesh.primitives() {
            assert!(
                prim.reader(|b| Some(&buffers[b.index()]))
                    .read_tex_coords(1)
                    .is_some()
            );
        }
    }
    validate(&out.join("level.glb"));
}

#[test]
fn bakes_are_bit_identical_across_runs_and_thread_counts() {
    let d = tmpdir("determinism");
    let input = d.join("level.gltf");
    let mut s = lit_box_scene();
    s.lights[0]["extras"] = json!({"lumel": {"radius": 0.2}});
    s.write_gltf(&input);
    let mut outs = Vec::new();
    for (i, threads) in ["1", "2", "2"].iter().enumerate() {
        let out = d.join(format!("out{i}"));
        let o = bake(
            &[
                input.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--samples",
                "4",
            ],
            &[("RAYON_NUM_THREADS", threads)],
        );
        assert!(o.status.success());
        outs.push(out);
    }
    for name in files(&outs[0])
        .iter()
        .filter(|n| n.ends_with(".exr") || n.ends_with(".gltf"))
    {
        let a = std::fs::read(outs[0].join(name)).unwrap();
        for o in &outs[1..] {
            assert!(a == std::fs::read(o.join(name)).unwrap(), "{name} differs");
        }
    }
}

fn expect_failure(input: &Path, out: &Path, needle: &str) {
    let o = bake(&[input.to_str().unwrap(), "-o", out.to_str().unwrap()], &[]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
    assert!(
        err.contains(&input.file_name().unwrap().to_string_lossy().to_string()),
        "file not named: {err}"
    );
}

#[test]
fn bad_input_exits_1_names_the_cause_and_keeps_earlier_outputs() {
    let d = tmpdir("bad");
    let out = d.join("out");
    // A good bake first: its files must survive every failed bake below.
    let good = d.join("level.gltf");
    lit_box_scene().write_gltf_bin(&good);
    assert!(
        bake(&[good.to_str().unwrap(), "-o", out.to_str().unwrap()], &[])
            .status
            .success()
    );
    let before: Vec<(String, Vec<u8>)> = files(&out)
        .into_iter()
        .map(|n| (n.clone(), std::fs::read(out.join(&n)).unwrap()))
        .collect();

    // NaN position.
    let mut s = lit_box_scene();
    s.meshes[0].positions[2].x = f32::NAN;
    let nan = d.join("nan").join("level.gltf");
    std::fs::create_dir_all(nan.parent().unwrap()).unwrap();
    s.write_gltf(&nan);
    expect_failure(&nan, &out, "POSITION has 1 non-finite values");

    // Index past the end of the accessor.
    let mut s = lit_box_scene();
    s.meshes[0].indices.as_mut().unwrap()[4] = 99;
    let idx = d.join("idx").join("level.gltf");
    std::fs::create_dir_all(idx.parent().unwrap()).unwrap();
    s.write_gltf(&idx);
    expect_failure(&idx, &out, "index 99 is past the end of POSITION");

    // Missing .bin.
    let nobin = d.join("nobin").join("level.gltf");
    std::fs::create_dir_all(nobin.parent().unwrap()).unwrap();
    lit_box_scene().write_gltf_bin(&nobin);
    std::fs::remove_file(nobin.with_extension("bin")).unwrap();
    expect_failure(&nobin, &out, "level.bin");

    // Not glTF at all.
    let junk = d.join("junk").join("level.gltf");
    std::fs::create_dir_all(junk.parent().unwrap()).unwrap();
    std::fs::write(&junk, b"solid cube\nfacet normal 0 0 1\n").unwrap();
    expect_failure(&junk, &out, "not a valid glTF");

    // An accessor that overruns its buffer view.
    let (mut root, buf) = lit_box_scene().to_json();
    root["accessors"][0]["count"] = json!(1000);
    root["buffers"][0]["uri"] = json!(format!(
        "data:application/octet-stream;base64,{}",
        base64(&buf)
    ));
    let over = d.join("over").join("level.gltf");
    std::fs::create_dir_all(over.parent().unwrap()).unwrap();
    std::fs::write(&over, serde_json::to_vec(&root).unwrap()).unwrap();
    expect_failure(&over, &out, "overruns its buffer view");

    let after: Vec<(String, Vec<u8>)> = files(&out)
        .into_iter()
        .map(|n| (n.clone(), std::fs::read(out.join(&n)).unwrap()))
        .collect();
    assert!(before == after, "a failed bake changed the earlier outputs");
}

#[test]
fn usage_errors_exit_2() {
    let o = Command::new(lumel_bin())
        .args(["bake", "x.gltf", "--quality", "ultra"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let o = Command::new(lumel_bin()).args(["bake"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn batch_bakes_every_level_and_reports_the_broken_one() {
    let d = tmpdir("batch");
    let a = d.join("a.gltf");
    let b = d.join("b.glb");
    let c = d.join("c.gltf");
    lit_box_scene().write_gltf(&a);
    lit_box_scene().write_glb(&b);
    std::fs::write(&c, b"{ not json").unwrap();
    let out = d.join("out");
    let o = bake(
        &[
            a.to_str().unwrap(),
            c.to_str().unwrap(),
            b.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("c.gltf"));
    assert!(out.join("a").join("a.gltf").exists() && out.join("b").join("b.glb").exists());
    assert!(!out.join("c").join("c.gltf").exists());
}

#[test]
fn version_names_the_commit() {
    let o = Command::new(lumel_bin()).arg("--version").output().unwrap();
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.starts_with("lumel ") && s.contains('('), "{s}");
}

/// `--keep-uvs` bakes into the asset's own TEXCOORD_1: the exported UVs are the source's.
#[test]
fn keep_uvs_bakes_into_the_assets_own_lightmap_uvs() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes/mixed_lighting_bevy/MixedLightingExample.gltf");
    if !src.exists() {
        eprintln!("notice: {} absent; skipped", src.display());
        return;
    }
    let d = tmpdir("keepuvs");
    let out = d.join("out");
    let o = bake(
        &[
            src.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--keep-uvs",
        ],
        &[],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let a = lumel::scene::load(&src).unwrap();
    let b = lumel::scene::load(&out.join("MixedLightingExample.gltf")).unwrap();
    assert_eq!(a.instances.len(), b.instances.len());
    let pairs = |i: &lumel::scene::MeshInstance| {
        let uv = i.uv1.as_ref().unwrap();
        let mut v: Vec<[u32; 5]> = i
            .triangles
            .iter()
            .flatten()
            .map(|&k| {
                let (p, t) = (i.positions[k as usize], uv[k as usize]);
                [
                    p.x.to_bits(),
                    p.y.to_bits(),
                    p.z.to_bits(),
                    t.x.to_bits(),
                    t.y.to_bits(),
                ]
            })
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    for (x, y) in a.instances.iter().zip(&b.instances) {
        assert!(pairs(x) == pairs(y), "{}: lightmap UVs changed", x.name);
    }
    // Nothing to cache: the asset's UVs are read again each bake, and no unwrap cache is kept.
    assert!(!out.join("MixedLightingExample.unwrap.bin").exists());
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("MixedLightingExample.bake.json")).unwrap())
            .unwrap();
    assert_eq!(report["unwrap_cached"], false);
    // A level without TEXCOORD_1 is an error naming the primitive.
    let bare = d.join("bare.gltf");
    lit_box_scene().write_gltf(&bare);
    let o = bake(
        &[
            bare.to_str().unwrap(),
            "-o",
            d.join("out2").to_str().unwrap(),
            "--keep-uvs",
        ],
        &[],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--keep-uvs needs TEXCOORD_1"));
}
