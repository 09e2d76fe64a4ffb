//! The baker against analytic answers (DESIGN.md, "References for tests"), on the CPU backend and,
//! where a Vulkan adapter exists (lavapipe in CI), on the GPU backend too: `bake_each` bakes on
//! both, compares them texel for texel, and every analytic check below runs on each result.

mod common;
use common::*;
use glam::Vec3;
use serde_json::json;

/// Point light at height h over a plane, physical falloff: E = I·cosθ/d² at every texel.
#[test]
fn point_light_physical_falloff_is_inverse_square_cosine() {
    let d = tmpdir("phys");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    let (lp, i) = (Vec3::new(0.3, 1.5, -0.2), 10.0);
    s.light(
        json!({"type": "point", "intensity": i, "color": [1.0, 0.5, 0.25]}),
        lp,
        None,
    );
    let path = d.join("floor.gltf");
    s.write_gltf(&path);
    for r in bake_each(&job(&path, &d)) {
        assert!(r.texels.len() > 900, "{} texels", r.texels.len());
        let mut worst = 0.0f32;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            let e = point_over_plane(i, lp, p);
            worst = worst
                .max(rel(v[0], e))
                .max(rel(v[1], 0.5 * e))
                .max(rel(v[2], 0.25 * e));
        }
        assert!(worst < 1e-4, "{}: worst relative error {worst}", r.backend);
        // One plane: nothing can occlude, so no rays.
        assert_eq!(r.counters.shadow_rays, 0);
    }
}

/// The Phong polynomial, ambient, K_a and K_d together.
#[test]
fn phong_polynomial_with_ambient_and_material_coefficients() {
    let d = tmpdir("phong");
    let mut s = SceneBuilder::default();
    let mut f = floor(2.0, 0.0);
    f.material = Some(0);
    s.add(f);
    s.materials
        .push(json!({"extras": {"lumel": {"ka": 0.5, "kd": [0.8, 0.6, 0.4]}}}));
    s.scene_extras = Some(json!({"ambient": [0.1, 0.2, 0.3]}));
    let c = [0.5, 0.25, 0.125];
    let lp = Vec3::new(0.0, 1.0, 0.0);
    s.light(
        json!({"type": "point", "intensity": 2.0, "extras": {"lumel": {"attenuation": c}}}),
        lp,
        None,
    );
    let path = d.join("phong.gltf");
    s.write_gltf(&path);
    for r in bake_each(&job(&path, &d)) {
        let mut worst = 0.0f32;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            let dist = (lp - p).length();
            let fatt = (1.0 / (c[0] + c[1] * dist + c[2] * dist * dist)).min(1.0);
            let ndotl = (lp - p).normalize().y;
            let kd = [0.8, 0.6, 0.4];
            let amb = [0.1, 0.2, 0.3];
            for ch in 0..3 {
                let e = amb[ch] * 0.5 + fatt * 2.0 * kd[ch] * ndotl;
                worst = worst.max(rel(v[ch], e));
            }
        }
        assert!(worst < 1e-4, "{}: worst relative error {worst}", r.backend);
    }
}

/// A spot light across its cone edge: a² ramp between inner and outer angle, zero outside.
#[test]
fn spot_light_across_its_cone_edge() {
    let d = tmpdir("spot");
    let mut s = SceneBuilder::default();
    s.add(floor(3.0, 0.0));
    let lp = Vec3::new(0.0, 2.0, 0.0);
    let (inner, outer) = (0.3f32, 0.6f32);
    s.light(
        json!({"type": "spot", "intensity": 5.0, "spot": {"innerConeAngle": inner, "outerConeAngle": outer}}),
        lp,
        Some(Vec3::NEG_Y),
    );
    let path = d.join("spot.gltf");
    s.write_gltf(&path);
    for r in bake_each(&job(&path, &d)) {
        let (mut inside, mut ramp, mut outside) = (0, 0, 0);
        let mut worst = 0.0f32;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            let dv = lp - p;
            let d2 = dv.length_squared();
            let l = dv / d2.sqrt();
            let cos_axis = l.y; // angle between -L and the axis (down)
            let a = ((cos_axis - outer.cos()) / (inner.cos() - outer.cos())).clamp(0.0, 1.0);
            let e = 5.0 * a * a * l.y / d2;
            if a == 1.0 {
                inside += 1;
            } else if a > 0.0 {
                ramp += 1;
            } else {
                outside += 1;
                assert_eq!(v[0], 0.0, "{}: light outside the cone at {p}", r.backend);
                continue;
            }
            worst = worst.max(rel(v[0], e));
        }
        assert!(
            inside > 50 && ramp > 50 && outside > 50,
            "{inside} {ramp} {outside}"
        );
        assert!(worst < 1e-4, "{}: worst relative error {worst}", r.backend);
    }
}

/// A directional light 80° from the normal: E = I·cos 80° everywhere, no attenuation.
#[test]
fn directional_light_at_eighty_degrees() {
    let d = tmpdir("dir");
    let mut s = SceneBuilder::default();
    s.add(floor(1.0, 0.0));
    let theta = 80f32.to_radians();
    let dir = Vec3::new(theta.sin(), -theta.cos(), 0.0);
    s.light(
        json!({"type": "directional", "intensity": 3.0}),
        Vec3::new(0.0, 10.0, 0.0),
        Some(dir),
    );
    let path = d.join("dir.gltf");
    s.write_gltf(&path);
    for r in bake_each(&job(&path, &d)) {
        let e = 3.0 * theta.cos();
        for v in &r.values {
            assert!(rel(v[0], e) < 1e-4, "{}: {} vs {e}", r.backend, v[0]);
        }
        let skipped: Vec<_> = r.plan.skipped.iter().map(|e| e.effect.as_str()).collect();
        assert!(skipped.contains(&"distance_attenuation"));
    }
}

/// A sun exactly straight down (a sidecar direction of (0, -1, 0): shadow rays (-0, 1, -0),
/// with zero components of both signs) over a floor with a slab hovering above it: the slab's
/// footprint is dark, the rest lit at full intensity. (obvhs's CWBVH test once missed every
/// node for a -0 component, and the shader's inverse of a zero component was 0.)
#[test]
fn sun_straight_down_casts_the_exact_footprint() {
    let d = tmpdir("sun_down");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.5, 1.0, -0.5), Vec3::new(0.5, 1.2, 0.5)));
    let path = d.join("sun_down.gltf");
    s.write_gltf(&path);
    let rig = d.join("sun.json");
    std::fs::write(
        &rig,
        r#"{"lights": [{"type": "directional", "direction": [0, -1, 0], "intensity": 3}]}"#,
    )
    .unwrap();
    let mut j = job(&path, &d);
    j.lights = Some(rig);
    for r in bake_each(&j) {
        let (mut dark, mut lit) = (0, 0);
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            if p.y.abs() > 1e-5 {
                continue; // the slab
            }
            let m = p.x.abs().max(p.z.abs());
            if m < 0.49 {
                assert_eq!(v[0], 0.0, "{}: lit under the slab at {p}", r.backend);
                dark += 1;
            } else if m > 0.51 {
                assert!(rel(v[0], 3.0) < 1e-5, "{}: {} at {p}", r.backend, v[0]);
                lit += 1;
            }
        }
        assert!(dark > 40 && lit > 500, "{dark} dark, {lit} lit");
    }
}

/// A floor texel's value `e` at `p` beside the box [lo, hi] under a point light of intensity
/// 20 at `lp`: (in the umbra, is `e` right — 0 in the umbra, E = I·cosθ/d² outside), or `None`
/// within a hair (0.01) of the exact shadow boundary, where no verdict is fair.
fn umbra_verdict(p: Vec3, e: f32, lp: Vec3, lo: Vec3, hi: Vec3) -> Option<(bool, bool)> {
    if segment_hits_box(p, lp, lo + 0.01, hi - 0.01) {
        Some((true, e == 0.0))
    } else if !segment_hits_box(p, lp, lo - 0.01, hi + 0.01) {
        Some((false, rel(e, point_over_plane(20.0, lp, p)) <= 1e-4))
    } else {
        None
    }
}

/// A box on a floor under a point light: umbra texels dark, lit texels exact. Texels whose
/// sample is within a hair of the exact shadow boundary are not judged.
#[test]
fn box_on_floor_umbra_is_exact_geometry() {
    let d = tmpdir("box");
    let mut s = SceneBuilder::default();
    s.add(floor(3.0, 0.0));
    let (lo, hi) = (Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5));
    s.add(boxm(lo, hi));
    let lp = Vec3::new(0.7, 2.5, 0.3);
    s.light(json!({"type": "point", "intensity": 20.0}), lp, None);
    let path = d.join("box.gltf");
    s.write_gltf(&path);
    let p = lumel::pipeline::prepare(&job(&path, &d)).unwrap();
    assert_eq!(lumel::pipeline::cpu_layout(&p), lumel::bvh::Layout::Wide);
    assert_eq!(p.settings.bvh_quality, lumel::bvh::BuildQuality::Medium);
    for r in bake_each(&job(&path, &d)) {
        assert!(r.counters.shadow_rays > 0);
        let (mut dark, mut lit, mut wrong) = (0, 0, 0);
        for (t, v) in r.texels.iter().zip(&r.values) {
            let sm = sample_of(&r, t);
            let p = Vec3::from(sm.position);
            if p.y.abs() > 1e-6 || (p.x.abs() <= 0.5 && p.z.abs() <= 0.5) {
                continue; // box faces, or floor under the box
            }
            match umbra_verdict(p, v[0], lp, lo, hi) {
                Some((true, right)) => (dark, wrong) = (dark + 1, wrong + !right as u32),
                Some((false, right)) => (lit, wrong) = (lit + 1, wrong + !right as u32),
                None => {}
            }
        }
        assert!(dark > 20 && lit > 500, "{dark} dark, {lit} lit");
        assert_eq!(wrong, 0, "{}: {wrong} texels off", r.backend);
    }
}

/// The same box on the floor, both finely tessellated (5,600 triangles for ≈ 3,000 texels):
/// too few rays per triangle for the 4-wide tree's collapse to pay, so validity and shadows run
/// on the binary tree, built with the fastest preset (a named `--bvh` is kept) — with the same
/// exact umbra (the coarse box above runs on the 4-wide tree, medium build).
#[test]
fn finely_tessellated_box_on_floor_uses_the_binary_tree_and_stays_exact() {
    let d = tmpdir("box_fine");
    let mut s = SceneBuilder::default();
    s.add(subdivide(floor(3.0, 0.0), 20));
    let (lo, hi) = (Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5));
    s.add(subdivide(boxm(lo, hi), 20));
    let lp = Vec3::new(0.7, 2.5, 0.3);
    s.light(json!({"type": "point", "intensity": 20.0}), lp, None);
    let path = d.join("box_fine.gltf");
    s.write_gltf(&path);
    let j = job(&path, &d);
    let p = lumel::pipeline::prepare(&j).unwrap();
    assert_eq!(p.scene.triangle_count(), 2 * 400 + 12 * 400);
    assert_eq!(lumel::pipeline::cpu_layout(&p), lumel::bvh::Layout::Binary);
    assert_eq!(p.settings.bvh_quality, lumel::bvh::BuildQuality::Fastest);
    let mut named = job(&path, &d);
    named.overrides.bvh_quality = Some(lumel::bvh::BuildQuality::Medium);
    let q = lumel::pipeline::prepare(&named)
        .unwrap()
        .settings
        .bvh_quality;
    assert_eq!(q, lumel::bvh::BuildQuality::Medium);
    for r in bake_each(&j) {
        let (mut dark, mut lit, mut wrong, mut under, mut deep) = (0, 0, 0, 0, 0);
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            if p.y.abs() > 1e-5 {
                continue; // box faces
            }
            let inset = p.x.abs().max(p.z.abs());
            if inset < 0.49 {
                // Inside the box, within a texel of its walls: one of validity's probes (2 texels
                // long, 120° apart around the normal) always meets a wall from inside, so these
                // are dropped (deeper inside nothing is in reach, and nothing can leak).
                if inset > 0.4 {
                    under += 1;
                } else if inset < 0.3 {
                    deep += 1;
                }
                continue;
            }
            if p.x.abs() <= 0.5 && p.z.abs() <= 0.5 {
                continue;
            }
            match umbra_verdict(p, v[0], lp, lo, hi) {
                Some((true, right)) => (dark, wrong) = (dark + 1, wrong + !right as u32),
                Some((false, right)) => (lit, wrong) = (lit + 1, wrong + !right as u32),
                None => {}
            }
        }
        assert!(dark > 20 && lit > 500, "{dark} dark, {lit} lit");
        assert_eq!(
            under, 0,
            "{}: floor samples inside the box's walls kept",
            r.backend
        );
        assert!(
            deep > 10,
            "the floor under the box is baked ({deep} texels deep inside)"
        );
        assert_eq!(wrong, 0, "{}: {wrong} texels off", r.backend);
    }
}

/// A mirrored instance (negative scale) of a mesh without normals is lit like its mirror image:
/// the winding flip keeps Gouraud normals pointing up.
#[test]
fn mirrored_instance_is_lit_like_its_mirror_image() {
    let d = tmpdir("mirror");
    let mut s = SceneBuilder::default();
    let mut f = floor(1.0, 0.0);
    f.normals = None;
    let m = s.mesh(f);
    s.node(m, json!({"translation": [2.0, 0.0, 0.0]}));
    s.node(
        m,
        json!({"translation": [-2.0, 0.0, 0.0], "scale": [-1.0, 1.0, 1.0]}),
    );
    let lp = Vec3::new(0.0, 1.0, 0.0);
    s.light(json!({"type": "point", "intensity": 4.0}), lp, None);
    let path = d.join("mirror.gltf");
    s.write_gltf(&path);
    for r in bake_each(&job(&path, &d)) {
        let (mut left, mut right) = ((0.0f64, 0), (0.0f64, 0));
        for (t, v) in r.texels.iter().zip(&r.values) {
            let sm = sample_of(&r, t);
            let p = Vec3::from(sm.position);
            assert!(
                Vec3::from(sm.normal).y > 0.999,
                "normal {:?} at {p}",
                sm.normal
            );
            let e = point_over_plane(4.0, lp, p);
            assert!(rel(v[0], e) < 1e-4);
            let side = if p.x < 0.0 { &mut left } else { &mut right };
            side.0 += v[0] as f64;
            side.1 += 1;
        }
        // Same mean irradiance over each instance's texels.
        let (l, r) = (left.0 / left.1 as f64, right.0 / right.1 as f64);
        assert!(
            left.1 > 50 && right.1 > 50 && (l - r).abs() / r < 0.05,
            "{left:?} vs {right:?}"
        );
    }
}

/// One mesh placed four times — moved, turned a quarter turn, mirrored, and turned at half the
/// size — is charted once and its charts copied (the report counts them; the small copy's at
/// half their size); every copy still gets texels of its own, each lit exactly, and the three
/// of full size, placed symmetrically about the light, get the same light.
#[test]
fn copies_of_one_mesh_share_charts_and_are_each_lit_exactly() {
    let d = tmpdir("copies");
    let mut s = SceneBuilder::default();
    let m = s.mesh(subdivide(floor(1.0, 0.0), 12));
    s.node(m, json!({"translation": [-3.0, 0.0, 0.0]}));
    let quarter = glam::Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
    s.node(
        m,
        json!({"translation": [0.0, 0.0, 3.0], "rotation": quarter.to_array()}),
    );
    s.node(
        m,
        json!({"translation": [3.0, 0.0, 0.0], "scale": [-1.0, 1.0, 1.0]}),
    );
    // Half the size, turned a quarter: shares the others' charts at half their size.
    s.node(
        m,
        json!({"translation": [0.0, 0.0, -2.5], "rotation": quarter.to_array(), "scale": [0.5, 0.5, 0.5]}),
    );
    let lp = Vec3::new(0.0, 1.5, 0.0);
    s.light(json!({"type": "point", "intensity": 10.0}), lp, None);
    let path = d.join("copies.gltf");
    s.write_gltf(&path);
    let mut j = job(&path, &d);
    j.overrides.texel_density = Some(24.0);
    for r in bake_each(&j) {
        let mut sum = [(0.0f64, 0usize); 4];
        for (t, v) in r.texels.iter().zip(&r.values) {
            let p = Vec3::from(sample_of(&r, t).position);
            let e = point_over_plane(10.0, lp, p);
            assert!(
                rel(v[0], e) < 1e-4,
                "{}: {} against {e} at {p}",
                r.backend,
                v[0]
            );
            let copy = if p.x < -1.5 {
                0
            } else if p.x > 1.5 {
                2
            } else if p.z > 1.5 {
                1
            } else {
                3
            };
            sum[copy].0 += v[0] as f64;
            sum[copy].1 += 1;
        }
        // 48 × 48 texels of floor each (a copy's charts cover a few more at their edges); the
        // small copy 24 × 24, and lit unlike the others.
        let (small, n) = sum[3];
        assert!((576..576 * 3 / 2).contains(&n), "{}: {sum:?}", r.backend);
        assert!(small > 0.0);
        for (total, n) in sum.into_iter().take(3) {
            assert!((2304..2304 * 5 / 4).contains(&n), "{}: {sum:?}", r.backend);
            let (mean, first) = (total / n as f64, sum[0].0 / sum[0].1 as f64);
            assert!(
                (mean - first).abs() / first < 0.02,
                "{}: {sum:?}",
                r.backend
            );
        }
    }
    // The bake's report says the four share one shape's charts.
    j.out_dir = d.join("out");
    let report = lumel::pipeline::run(&j).unwrap();
    assert_eq!(report.stats.instances_sharing_charts, 4);
}

/// Strip and fan primitives bake the same floor as a triangle list.
#[test]
fn strip_and_fan_primitives() {
    let d = tmpdir("modes");
    let lp = Vec3::new(0.0, 1.0, 0.0);
    for (mode, idx) in [(5u32, vec![1u32, 2, 0, 3]), (6, vec![0u32, 1, 2, 3])] {
        let mut s = SceneBuilder::default();
        let mut f = floor(1.0, 0.0);
        f.mode = mode;
        f.indices = Some(idx);
        s.add(f);
        s.light(json!({"type": "point", "intensity": 1.0}), lp, None);
        let path = d.join(format!("mode{mode}.gltf"));
        s.write_gltf(&path);
        for r in bake_each(&job(&path, &d)) {
            assert!(
                r.texels.len() > 200,
                "mode {mode}: {} texels",
                r.texels.len()
            );
            for (t, v) in r.texels.iter().zip(&r.values) {
                let p = Vec3::from(sample_of(&r, t).position);
                assert!(
                    rel(v[0], point_over_plane(1.0, lp, p)) < 1e-4,
                    "mode {mode}"
                );
            }
        }
    }
}

/// Points and lines are skipped with a warning, not an error.
#[test]
fn points_and_lines_are_skipped_with_a_warning() {
    let d = tmpdir("points");
    let mut s = SceneBuilder::default();
    s.add(floor(1.0, 0.0));
    let mut l = floor(1.0, 0.5);
    l.mode = 1;
    s.add(l);
    let path = d.join("points.gltf");
    s.write_gltf(&path);
    let p = lumel::pipeline::prepare(&job(&path, &d)).unwrap();
    assert_eq!(p.scene.instances.len(), 1);
    assert!(
        p.scene.warnings.iter().any(|w| w.contains("Lines")),
        "{:?}",
        p.scene.warnings
    );
}

/// Light and scene settings from a `--lights` sidecar.
#[test]
fn lights_sidecar_adds_lights_and_ambient() {
    let d = tmpdir("sidecar");
    let mut s = SceneBuilder::default();
    s.add(floor(1.0, 0.0));
    let path = d.join("bare.gltf");
    s.write_gltf(&path);
    let side = d.join("lights.json");
    std::fs::write(
        &side,
        r#"{"ambient": [0.5, 0.5, 0.5], "lights": [{"type": "directional", "direction": [0, -1, 0], "intensity": 2.0}]}"#,
    )
    .unwrap();
    let mut j = job(&path, &d);
    j.lights = Some(side.clone());
    for r in bake_each(&j) {
        for v in &r.values {
            assert!(rel(v[0], 2.5) < 1e-6, "{}: {}", r.backend, v[0]);
        }
    }
    std::fs::write(
        &side,
        r#"{"lights": [{"type": "spot", "position": [0, 1, 0]}]}"#,
    )
    .unwrap();
    let e = lumel::pipeline::prepare(&j)
        .err()
        .expect("a spot without direction is an error");
    assert!(format!("{e:#}").contains("lights[0]"), "{e:#}");
}
