//! The effect plan: skipped work is not done (the backends' own counters prove it), culled
//! lights give the brute-force answer, and `lumel inspect` reports the plan the bake uses.

mod common;
use common::*;
use glam::Vec3;
use serde_json::{Value, json};

fn skipped<'a>(r: &'a Result_, effect: &str) -> Option<&'a str> {
    r.plan
        .skipped
        .iter()
        .find(|e| e.effect == effect)
        .map(|e| e.why.as_str())
}

/// One floor with a point and a directional light: nothing can occlude, so not one ray.
#[test]
fn lone_plane_traces_no_shadow_rays() {
    let d = tmpdir("plan-plane");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    let lp = Vec3::new(0.2, 1.0, 0.1);
    s.light(json!({"type": "point", "intensity": 3.0}), lp, None);
    s.light(
        json!({"type": "directional", "intensity": 1.5}),
        Vec3::ZERO,
        Some(Vec3::NEG_Y),
    );
    let p = d.join("plane.gltf");
    s.write_gltf(&p);
    for r in bake_each(&job(&p, &d)) {
        assert_eq!(r.counters.shadow_rays, 0, "{}", r.backend);
        assert!(!r.plan.variant.shadows);
        let why = skipped(&r, "shadows").expect("shadows reported skipped");
        assert!(why.contains("one plane"), "{why}");
        // Every (sample, light) pair is evaluated once: 2 lights, no range.
        assert_eq!(r.counters.light_evaluations, 2 * r.samples.len() as u64);
        for (t, v) in r.texels.iter().zip(&r.values) {
            let q = Vec3::from(sample_of(&r, t).position);
            assert!(rel(v[0], point_over_plane(3.0, lp, q) + 1.5) < 1e-4);
        }
        // Directional lights get no attenuation work: reported skipped for them.
        assert!(skipped(&r, "distance_attenuation").is_some());
    }
}

/// Ambient only: no light is evaluated, direct lighting is skipped, every texel is I_a·K_a.
#[test]
fn ambient_only_evaluates_no_lights() {
    let d = tmpdir("plan-ambient");
    let mut s = SceneBuilder::default();
    let mut f = floor(1.0, 0.0);
    f.material = Some(0);
    s.add(f);
    s.add(boxm(Vec3::splat(-0.2), Vec3::splat(0.2)));
    s.materials
        .push(json!({"extras": {"lumel": {"ka": [0.5, 0.25, 1.0]}}}));
    s.scene_extras = Some(json!({"ambient": [0.2, 0.4, 0.8]}));
    let p = d.join("ambient.gltf");
    s.write_gltf(&p);
    for r in bake_each(&job(&p, &d)) {
        assert_eq!(r.counters.light_evaluations, 0);
        assert_eq!(r.counters.shadow_rays, 0);
        assert!(skipped(&r, "direct_diffuse").is_some());
        assert!(r.plan.variant.ambient);
        let mut floor_texels = 0;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let sm = sample_of(&r, t);
            // The default material's K_a is 1 (DESIGN.md); the floor's is (0.5, 0.25, 1).
            let ka = if sm.material == 0 {
                floor_texels += 1;
                [0.5, 0.25, 1.0]
            } else {
                [1.0; 3]
            };
            for c in 0..3 {
                assert!(rel(v[c], [0.2, 0.4, 0.8][c] * ka[c]) < 1e-6, "{v:?}");
            }
        }
        assert!(floor_texels > 100);
    }
}

/// No lights and no ambient: nothing is simulated, every texel is black, and the bake says so
/// (a warning in the report, not an error: the atlas and the level's UVs are still made). The
/// same level with ambient gets no such warning.
#[test]
fn an_unlit_level_bakes_black_and_says_so() {
    let d = tmpdir("plan-unlit");
    let mut s = SceneBuilder::default();
    s.add(floor(1.0, 0.0));
    s.add(boxm(Vec3::splat(-0.2), Vec3::splat(0.2)));
    let p = d.join("unlit.gltf");
    s.write_gltf(&p);
    let warned = |p: &std::path::Path| {
        let prepared = lumel::pipeline::prepare(&job(p, &d)).unwrap();
        prepared
            .scene
            .warnings
            .iter()
            .any(|w| w.starts_with("nothing lights") && w.contains("unlit.gltf"))
    };
    assert!(warned(&p));
    for r in bake_each(&job(&p, &d)) {
        assert!(r.plan.simulated.is_empty(), "{}", r.backend);
        assert_eq!(r.counters.light_evaluations, 0);
        assert_eq!(r.counters.shadow_rays, 0);
        assert!(r.texels.len() > 100);
        assert!(r.values.iter().all(|v| *v == [0.0; 3]), "{}", r.backend);
    }
    s.scene_extras = Some(json!({"ambient": [0.1, 0.1, 0.1]}));
    s.write_gltf(&p);
    assert!(!warned(&p));
}

/// 150 range-limited point lights over a 20 × 20 m floor: each texel evaluates only the few
/// lights that reach it, and the lightmap is the brute-force one.
#[test]
fn range_lights_are_culled_and_match_brute_force() {
    let d = tmpdir("plan-150");
    let mut s = SceneBuilder::default();
    s.add(floor(10.0, 0.0));
    for i in 0..150 {
        let (x, z) = ((i % 15) as f32, (i / 15) as f32);
        let pos = Vec3::new(-9.5 + x * 19.0 / 14.0, 0.6, -9.5 + z * 19.0 / 9.0);
        let c = [1.0, 0.5 + 0.5 * (i % 3) as f32 / 2.0, 0.25];
        s.light(
            json!({"type": "point", "intensity": 2.0, "range": 1.5, "color": c}),
            pos,
            None,
        );
    }
    let p = d.join("many.gltf");
    s.write_gltf(&p);
    let culled = bake_each(&job(&p, &d));
    let mut brute_job = job(&p, &d);
    brute_job.overrides.no_cull = true;
    let brute = bake_in_memory(&brute_job);
    let all_pairs = brute.samples.len() as u64 * 150;
    for r in &culled {
        assert!(
            r.counters.light_evaluations * 10 <= all_pairs,
            "{}: {} of {all_pairs} pairs evaluated",
            r.backend,
            r.counters.light_evaluations
        );
        assert_eq!(r.values.len(), brute.values.len());
        let worst = worst_rel(&r.values, &brute.values);
        assert!(
            worst <= 1e-6,
            "{}: culled vs brute force {worst}",
            r.backend
        );
    }
    // The tile lists themselves are culled, not just the per-sample range test.
    let prep = lumel::pipeline::prepare(&job(&p, &d)).unwrap();
    let samples = lumel::raster::rasterize(&prep.scene, &prep.atlas, 1);
    let tiles = lumel::plan::light_tiles(&samples.samples, &prep.plan.light_data, true);
    let listed = tiles.lights.len() as u64 * lumel::plan::TILE as u64;
    assert!(
        listed * 4 <= all_pairs,
        "tile lists hold {listed} of {all_pairs} pairs"
    );
    // No occluders but the floor: no rays for any of the 150.
    assert!(culled.iter().all(|r| r.counters.shadow_rays == 0));
}

/// Raster emits samples patch by patch of the level, not row by row of the atlas: every
/// texel once, runs of samples far tighter in the world than in page and row
/// order, and the light tiles (runs of samples) that much tighter — fewer lights listed.
#[test]
fn samples_come_in_patches_of_surface() {
    let d = tmpdir("plan-patches");
    let mut s = SceneBuilder::default();
    s.add(floor(10.0, 0.0));
    // Boxes spread over the floor: their charts share the atlas's rows with the floor's.
    for i in 0..16 {
        let c = Vec3::new(
            -7.5 + (i % 4) as f32 * 5.0,
            0.5,
            -7.5 + (i / 4) as f32 * 5.0,
        );
        s.add(boxm(c - Vec3::splat(0.5), c + Vec3::splat(0.5)));
    }
    for i in 0..36 {
        let (x, z) = ((i % 6) as f32, (i / 6) as f32);
        let pos = Vec3::new(-8.0 + x * 3.2, 1.2, -8.0 + z * 3.2);
        s.light(
            json!({"type": "point", "intensity": 2.0, "range": 2.0}),
            pos,
            None,
        );
    }
    let p = d.join("patches.gltf");
    s.write_gltf(&p);
    let mut j = job(&p, &d);
    j.overrides.texel_density = Some(8.0);
    let prep = lumel::pipeline::prepare(&j).unwrap();
    let samples = lumel::raster::rasterize(&prep.scene, &prep.atlas, 1);
    let texels = &samples.texels;
    assert!(texels.len() > 10_000, "{} texels", texels.len());
    let mut keys: Vec<(u32, u32, u32)> = texels.iter().map(|t| (t.page, t.y, t.x)).collect();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), texels.len(), "a texel emitted twice");
    // Each texel's samples follow the last texel's, in the texels' order.
    let mut next = 0;
    for t in texels {
        assert_eq!(t.first, next);
        next += t.count;
    }
    assert_eq!(next as usize, samples.samples.len());

    // The mean extent (bounding-box diagonal) of a tile's run of samples.
    let pos = |i: usize| Vec3::from(samples.samples[i].position);
    let mean_extent = |order: &[usize]| {
        let tiles = order.chunks(lumel::plan::TILE);
        let n = tiles.len() as f32;
        let sum: f32 = tiles
            .map(|t| {
                let lo = t.iter().map(|&i| pos(i)).fold(Vec3::INFINITY, Vec3::min);
                let hi = t
                    .iter()
                    .map(|&i| pos(i))
                    .fold(Vec3::NEG_INFINITY, Vec3::max);
                lo.distance(hi)
            })
            .sum();
        sum / n
    };
    let emitted: Vec<usize> = (0..samples.samples.len()).collect();
    let mut rows = emitted.clone();
    rows.sort_by_key(|&i| {
        let t = &texels[samples.samples[i].texel as usize];
        (t.page, t.y, t.x)
    });
    let (patch, row) = (mean_extent(&emitted), mean_extent(&rows));
    assert!(
        patch * 3.0 < row,
        "tiles span {patch} m emitted, {row} m in row order"
    );

    // The light tiles over the emitted order list far fewer lights than over row order.
    let listed = |order: &[usize]| {
        let ordered: Vec<_> = order.iter().map(|&i| samples.samples[i]).collect();
        lumel::plan::light_tiles(&ordered, &prep.plan.light_data, true)
            .lights
            .len()
    };
    let (patch, row) = (listed(&emitted), listed(&rows));
    assert!(
        patch * 3 < row * 2,
        "tile lists hold {patch} lights emitted, {row} in row order"
    );
}

/// Lights under the floor are below every floor sample's horizon: the tiles leave them out (far
/// fewer evaluations), and the lightmap is the brute-force one, bit for bit on the CPU.
#[test]
fn lights_below_the_horizon_are_culled_and_match_brute_force() {
    let d = tmpdir("plan-horizon");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.3, 0.0, -0.3), Vec3::new(0.3, 0.5, 0.3)));
    for (k, y) in [1.5f32, 2.0, 2.5, -0.5, -1.0, -1.5].into_iter().enumerate() {
        let x = k as f32 * 0.3 - 0.75;
        s.light(
            json!({"type": "point", "intensity": 3.0}),
            Vec3::new(x, y, 0.2),
            None,
        );
    }
    s.light(
        json!({"type": "directional", "intensity": 2.0}),
        Vec3::ZERO,
        // Shining upwards: below every floor sample's horizon.
        Some(Vec3::new(0.2, 1.0, 0.1)),
    );
    let p = d.join("horizon.gltf");
    s.write_gltf(&p);
    let culled = bake_each(&job(&p, &d));
    let mut brute_job = job(&p, &d);
    brute_job.overrides.no_cull = true;
    let brute = bake_in_memory(&brute_job);
    for r in &culled {
        assert!(
            r.counters.light_evaluations * 4 < brute.counters.light_evaluations * 3,
            "{}: {} of {} evaluations",
            r.backend,
            r.counters.light_evaluations,
            brute.counters.light_evaluations
        );
        assert_eq!(r.values.len(), brute.values.len());
        if r.backend == "cpu" {
            assert_eq!(r.values, brute.values, "culled and brute force differ");
        } else {
            let worst = worst_rel(&r.values, &brute.values);
            assert!(
                worst <= 1e-6,
                "{}: culled vs brute force {worst}",
                r.backend
            );
        }
    }
    // Something is lit, and the lights below are what the tiles dropped.
    assert!(brute.values.iter().any(|v| v[0] > 0.0));
    assert!(brute.counters.light_evaluations > 0);
}

/// `cast_shadows: false` on a light and on a node: no rays for them, and the texels they would
/// have shadowed are lit.
#[test]
fn cast_shadows_false_on_light_and_node() {
    let d = tmpdir("plan-noshadow");
    let lp = Vec3::new(0.1, 2.0, 0.2);
    let (lo, hi) = (Vec3::new(-0.4, 0.0, -0.4), Vec3::new(0.4, 0.8, 0.4));
    // (a) The light says no shadows.
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(lo, hi));
    s.light(
        json!({"type": "point", "intensity": 5.0, "extras": {"lumel": {"cast_shadows": false}}}),
        lp,
        None,
    );
    let pa = d.join("light.gltf");
    s.write_gltf(&pa);
    // (b) The box's node says no shadows.
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    let b = s.mesh(boxm(lo, hi));
    s.node(b, json!({"extras": {"lumel": {"cast_shadows": false}}}));
    s.light(json!({"type": "point", "intensity": 5.0}), lp, None);
    let pb = d.join("node.gltf");
    s.write_gltf(&pb);
    for p in [&pa, &pb] {
        for r in bake_each(&job(p, &d)) {
            assert_eq!(r.counters.shadow_rays, 0, "{} {}", p.display(), r.backend);
            // Floor texels behind the box (as seen from the light) are lit exactly.
            let mut behind = 0;
            for (t, v) in r.texels.iter().zip(&r.values) {
                let q = Vec3::from(sample_of(&r, t).position);
                if q.y.abs() > 1e-6 || (q.x.abs() < 0.45 && q.z.abs() < 0.45) {
                    continue;
                }
                if segment_hits_box(q, lp, lo + 0.01, hi - 0.01) {
                    behind += 1;
                }
                assert!(rel(v[0], point_over_plane(5.0, lp, q)) < 1e-4);
            }
            assert!(
                behind > 10,
                "{}: {behind} texels behind the box",
                p.display()
            );
        }
    }
    // A non-occluding box *under* the floor is still shadowed by it: the plane rule only skips
    // rays when light and receivers share a side.
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    // (1 m below: further than validity's two-texel probes, which would call a surface facing
    // the floor's back side from closer "inside").
    let b = s.mesh(boxm(Vec3::new(-0.4, -2.0, -0.4), Vec3::new(0.4, -1.0, 0.4)));
    s.node(b, json!({"extras": {"lumel": {"cast_shadows": false}}}));
    s.light(json!({"type": "point", "intensity": 5.0}), lp, None);
    let pc = d.join("under.gltf");
    s.write_gltf(&pc);
    for r in bake_each(&job(&pc, &d)) {
        assert!(r.counters.shadow_rays > 0);
        let top: Vec<_> = r
            .texels
            .iter()
            .zip(&r.values)
            .filter(|(t, _)| (sample_of(&r, t).position[1] + 1.0).abs() < 1e-4)
            .collect();
        assert!(top.len() > 10 && top.iter().all(|(_, v)| v[0] == 0.0));
    }
    // (a)'s plan names the light's own flag.
    let r = bake_in_memory(&job(&pa, &d));
    assert!(skipped(&r, "shadows").unwrap().contains("cast_shadows"));
}

/// `lumel inspect --json` reports the bake's plan and counts: the same object, not a second
/// implementation.
#[test]
fn inspect_reports_what_the_bake_does() {
    let d = tmpdir("plan-inspect");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.3, 0.0, -0.3), Vec3::new(0.3, 0.6, 0.3)));
    s.light(
        json!({"type": "point", "intensity": 5.0}),
        Vec3::new(0.5, 1.5, 0.2),
        None,
    );
    s.light(
        json!({"type": "point", "intensity": 1.0, "range": 1.0}),
        Vec3::new(-1.5, 0.3, -1.5),
        None,
    );
    let p = d.join("inspect.gltf");
    s.write_gltf(&p);
    let flags = [
        "--samples",
        "1",
        "--texel-density",
        "8",
        "--page-size",
        "256",
    ];
    let out = std::process::Command::new(lumel_bin())
        .args(["inspect", p.to_str().unwrap(), "--json"])
        .args(flags)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ins: Value = serde_json::from_slice(&out.stdout).unwrap();
    let out = std::process::Command::new(lumel_bin())
        .args([
            "bake",
            p.to_str().unwrap(),
            "--json",
            "--backend",
            "cpu",
            "-o",
        ])
        .arg(d.join("out"))
        .args(flags)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(ins["plan"]["simulated"], rep["effects"]["simulated"]);
    assert_eq!(ins["plan"]["skipped"], rep["effects"]["skipped"]);
    let (c, st) = (&ins["counts"], &rep["stats"]);
    assert_eq!(c["texels"], st["texels"]);
    assert_eq!(c["samples"], st["samples"]);
    assert_eq!(c["triangles"], st["triangles"]);
    let u = |v: &Value| v.as_u64().unwrap();
    assert!(u(&st["light_evaluations"]) <= u(&c["light_evaluations_max"]));
    assert!(u(&st["shadow_rays"]) <= u(&c["shadow_rays_max"]));
    // The unranged light reaches every sample, so at least that many evaluations happen.
    assert!(u(&st["light_evaluations"]) >= u(&st["samples"]));
    assert!(u(&st["shadow_rays"]) > 0);
}
