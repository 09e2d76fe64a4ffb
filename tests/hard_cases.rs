//! Hard cases stay numerically stable (README, "Hard cases"). Every case bakes on the CPU and,
//! where an adapter exists, the GPU (`each`: the two compared texel for texel), and checks that
//! the CPU bake is bit-identical with one thread and with the full pool.

mod common;
use common::*;
use glam::Vec3;
use lumel::pipeline::Job;
use serde_json::{Value, json};

/// Bake on every backend; also re-bake on one CPU thread and demand the same bits.
fn each(job: &Job) -> Vec<Result_> {
    let results = bake_each(job);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut j = job.clone();
    j.backend = lumel::settings::BackendChoice::Cpu;
    let one = pool.install(|| bake_in_memory(&j));
    assert_eq!(one.values, results[0].values, "1 thread vs pool");
    for r in &results {
        assert!(
            r.values
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0),
            "{}: a non-finite or negative texel",
            r.backend
        );
    }
    results
}

/// Add `t` to every root node's translation and scale root meshes by `s` (lights move, they
/// do not scale).
fn transform_roots(sc: &mut SceneBuilder, t: [f64; 3], s: f64) {
    for &r in &sc.roots.clone() {
        let n = &mut sc.nodes[r];
        let old: Vec<f64> = n
            .get("translation")
            .and_then(Value::as_array)
            .map(|a| a.iter().map(|v| v.as_f64().unwrap()).collect())
            .unwrap_or(vec![0.0; 3]);
        // In f64, as a level file states it: the test must not round the placement itself.
        n["translation"] = json!([old[0] * s + t[0], old[1] * s + t[1], old[2] * s + t[2]]);
        if n.get("mesh").is_some() {
            n["scale"] = json!([s, s, s]);
        }
    }
}

fn box_on_floor(intensity: f32) -> SceneBuilder {
    let mut sc = SceneBuilder::default();
    sc.add(floor(3.0, 0.0));
    sc.add(boxm(Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5)));
    sc.light(
        json!({"type": "point", "intensity": intensity}),
        Vec3::new(0.7, 2.5, 0.3),
        None,
    );
    sc
}

/// 1. A light touching the surface: physical falloff is clamped at DESIGN.md's minimum distance
///    (1e-4 of the scene's diagonal), Phong's polynomial is capped at 1 — finite everywhere.
#[test]
fn light_touching_the_surface_stays_finite() {
    let d = tmpdir("hard-touch");
    for (name, light, cap) in [
        ("phys", json!({"type": "point", "intensity": 2.0}), None),
        (
            "phong",
            json!({"type": "point", "intensity": 2.0, "extras": {"lumel": {"attenuation": [0.0, 0.0, 1.0]}}}),
            Some(2.0f32),
        ),
    ] {
        let mut sc = SceneBuilder::default();
        sc.add(floor(1.0, 0.0));
        // 1 µm above the floor, straight over a texel centre.
        sc.light(light, Vec3::new(0.0625, 1e-6, 0.0625), None);
        let p = d.join(format!("{name}.gltf"));
        sc.write_gltf(&p);
        let mut j = job(&p, &d);
        j.overrides.texel_density = Some(8.0);
        for r in each(&j) {
            let max = r.values.iter().map(|v| v[0]).fold(0.0, f32::max);
            assert!(max.is_finite() && max > 0.0, "{name}: {max}");
            if let Some(c) = cap {
                // f_att ≤ 1 and N·L ≤ 1: never above I·K_d.
                assert!(max <= c * 1.000_001, "{name}: {max} above the cap {c}");
            } else {
                let diag = (2.0f32 * 2.0 + 2.0 * 2.0 + 1e-6 * 1e-6).sqrt();
                let dmin = 1e-4 * diag;
                assert!(max <= 2.0 / (dmin * dmin) * 1.001, "{name}: {max}");
            }
        }
    }
}

/// 2. Grazing light: N·L → 0⁺ gives I·cos θ, N·L = 0 and below give exactly 0, never negative.
#[test]
fn grazing_light_never_goes_negative() {
    let d = tmpdir("hard-graze");
    for (deg, expect) in [(89.9f32, Some(89.9f32)), (90.0, None), (90.1, None)] {
        let t = deg.to_radians();
        let mut sc = SceneBuilder::default();
        sc.add(floor(1.0, 0.0));
        sc.light(
            json!({"type": "directional", "intensity": 3.0}),
            Vec3::ZERO,
            Some(Vec3::new(t.sin(), -t.cos(), 0.0)),
        );
        // And a point light in the floor's plane.
        sc.light(
            json!({"type": "point", "intensity": 3.0}),
            Vec3::new(2.0, 0.0, 0.0),
            None,
        );
        let p = d.join(format!("graze{deg}.gltf"));
        sc.write_gltf(&p);
        for r in each(&job(&p, &d)) {
            for v in &r.values {
                match expect {
                    Some(e) => {
                        let want = 3.0 * e.to_radians().cos();
                        assert!(rel(v[0], want) < 2e-3, "{deg}°: {} vs {want}", v[0]);
                    }
                    None => assert_eq!(v[0], 0.0, "{deg}°"),
                }
            }
        }
    }
}

/// 3. 100 km from the origin: the same lightmap as at the origin. Positions are taken relative
///    to the geometry's centre in f64, so the two bakes are identical, not merely close.
#[test]
fn far_from_the_origin_bakes_like_the_origin() {
    let d = tmpdir("hard-far");
    let near = d.join("near.gltf");
    box_on_floor(20.0).write_gltf(&near);
    let mut sc = box_on_floor(20.0);
    transform_roots(&mut sc, [1e5, 0.0, -7e4], 1.0);
    let far = d.join("far.gltf");
    sc.write_gltf(&far);
    let a = each(&job(&near, &d));
    let b = each(&job(&far, &d));
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.texels, y.texels);
        let (mut same_class, mut n) = (0, 0);
        for (u, v) in x.values.iter().zip(&y.values) {
            n += 1;
            if (u[0] == 0.0) == (v[0] == 0.0) {
                same_class += 1;
            }
            if u[0] > 0.0 && v[0] > 0.0 {
                assert!(rel(u[0], v[0]) <= 1e-3, "{} vs {}", u[0], v[0]);
            }
        }
        assert!(same_class as f64 >= 0.995 * n as f64, "{same_class} of {n}");
        assert_eq!(x.values, y.values, "{}: not bit-identical", x.backend);
        assert!(x.counters.shadow_rays > 0);
    }
}

/// 4. Millimetre and kilometre scale (intensity × s² keeps E) give the unit-scale lightmap.
#[test]
fn millimetre_and_kilometre_scales_match_unit_scale() {
    let d = tmpdir("hard-scale");
    let unit = d.join("unit.gltf");
    box_on_floor(20.0).write_gltf(&unit);
    let mut j = job(&unit, &d);
    j.overrides.texel_density = Some(8.0);
    let base = each(&j);
    for s in [1e-3f32, 1e3] {
        let mut sc = box_on_floor(20.0 * s * s);
        transform_roots(&mut sc, [0.0; 3], s as f64);
        let p = d.join(format!("scale{s}.gltf"));
        sc.write_gltf(&p);
        let mut js = job(&p, &d);
        js.overrides.texel_density = Some(8.0 / s);
        let r = each(&js);
        for (x, y) in base.iter().zip(&r) {
            assert_eq!(x.texels.len(), y.texels.len(), "scale {s}: atlas differs");
            let mut worst = 0.0f32;
            let mut flipped = 0;
            for (u, v) in x.values.iter().zip(&y.values) {
                if (u[0] == 0.0) != (v[0] == 0.0) {
                    flipped += 1;
                } else if u[0] > 0.0 {
                    worst = worst.max(rel(u[0], v[0]));
                }
            }
            assert!(worst <= 1e-3, "scale {s} {}: {worst}", x.backend);
            assert!(
                flipped as f64 <= 0.005 * x.values.len() as f64,
                "scale {s} {}: {flipped} texels changed lit/shadow",
                x.backend
            );
        }
    }
}

/// 5. A 1 mm wall splits a floor into a lit and an unlit half: nothing leaks, for a point and
///    a directional light.
#[test]
fn thin_wall_does_not_leak() {
    let d = tmpdir("hard-wall");
    for (name, light, pos, dir) in [
        (
            "point",
            json!({"type": "point", "intensity": 5.0}),
            Vec3::new(-1.0, 0.5, 0.0),
            None,
        ),
        (
            "sun",
            json!({"type": "directional", "intensity": 3.0}),
            Vec3::ZERO,
            Some(Vec3::new(1.0, -0.3, 0.0)),
        ),
    ] {
        let mut sc = SceneBuilder::default();
        sc.add(floor(2.0, 0.0));
        sc.add(boxm(
            Vec3::new(-0.0005, 0.0, -2.0),
            Vec3::new(0.0005, 1.0, 2.0),
        ));
        sc.light(light, pos, dir);
        let p = d.join(format!("{name}.gltf"));
        sc.write_gltf(&p);
        let mut j = job(&p, &d);
        j.overrides.samples = Some(4);
        j.overrides.texel_density = Some(16.0);
        for r in each(&j) {
            let (mut lit, mut dark, mut n_dark) = (0.0f32, 0.0f32, 0);
            for (t, v) in r.texels.iter().zip(&r.values) {
                let ss = &r.samples[t.first as usize..(t.first + t.count) as usize];
                if ss.iter().any(|s| s.position[1].abs() > 1e-6) {
                    continue; // the wall's own faces
                }
                if ss.iter().all(|s| s.position[0] < -0.0005) {
                    lit = lit.max(v[0]);
                } else if ss.iter().all(|s| s.position[0] > 0.0005) {
                    dark = dark.max(v[0]);
                    n_dark += 1;
                }
            }
            assert!(lit > 0.0 && n_dark > 500, "{name}");
            assert!(
                dark <= 1e-3 * lit,
                "{name} {}: unlit side reaches {dark} (lit {lit})",
                r.backend
            );
        }
    }
}

/// 6. Zero-area, collinear, duplicated-vertex and 1e-9 sliver triangles inside a valid mesh are
///    dropped and counted; the valid triangles beside them bake exactly.
#[test]
fn degenerate_triangles_are_dropped_and_counted() {
    let d = tmpdir("hard-degen");
    let mut f = floor(1.0, 0.0);
    let base = f.positions.len() as u32;
    f.positions.extend([
        Vec3::new(0.2, 0.0, 0.2),
        Vec3::new(0.4, 0.0, 0.4),
        Vec3::new(0.6, 0.0, 0.6), // collinear with the two before
        Vec3::new(0.3, 0.0, -0.3),
        Vec3::new(0.3 + 1e-9, 0.0, -0.3),
        Vec3::new(0.8, 0.0, -0.3), // a 1e-9-high sliver with the two before
    ]);
    f.normals = Some(vec![Vec3::Y; f.positions.len()]);
    let ix = f.indices.as_mut().unwrap();
    ix.extend([
        base,
        base + 1,
        base + 2, // collinear
        base,
        base,
        base + 1, // duplicated vertex
        0,
        0,
        0, // zero area
        base + 3,
        base + 5,
        base + 4, // sliver
    ]);
    let mut sc = SceneBuilder::default();
    sc.add(f);
    let lp = Vec3::new(0.1, 1.2, -0.2);
    sc.light(json!({"type": "point", "intensity": 4.0}), lp, None);
    let p = d.join("degen.gltf");
    sc.write_gltf(&p);
    let prep = lumel::pipeline::prepare(&job(&p, &d)).unwrap();
    assert_eq!(prep.scene.degenerate_dropped, 4);
    assert!(
        prep.scene
            .warnings
            .iter()
            .any(|w| w.contains("4 degenerate triangles"))
    );
    for r in each(&job(&p, &d)) {
        for (t, v) in r.texels.iter().zip(&r.values) {
            let q = Vec3::from(sample_of(&r, t).position);
            assert!(rel(v[0], point_over_plane(4.0, lp, q)) < 1e-4, "{q}");
        }
    }
}

/// 7. Zero-length and non-unit normals are repaired (with a warning), not baked as NaN.
#[test]
fn bad_normals_are_repaired_with_a_warning() {
    let d = tmpdir("hard-normals");
    let mut f = floor(1.0, 0.0);
    f.normals = Some(vec![
        Vec3::ZERO,
        Vec3::new(0.0, 3.0, 0.0),
        Vec3::new(f32::NAN, 0.0, 0.0),
        Vec3::Y,
    ]);
    let mut sc = SceneBuilder::default();
    sc.add(f);
    let lp = Vec3::new(0.0, 1.0, 0.0);
    sc.light(json!({"type": "point", "intensity": 1.0}), lp, None);
    let p = d.join("normals.gltf");
    sc.write_gltf(&p);
    let prep = lumel::pipeline::prepare(&job(&p, &d)).unwrap();
    let w = prep.scene.warnings.join("\n");
    assert!(w.contains("zero-length or non-finite normals"), "{w}");
    for r in each(&job(&p, &d)) {
        for (t, v) in r.texels.iter().zip(&r.values) {
            let s = sample_of(&r, t);
            assert!((Vec3::from(s.normal).length() - 1.0).abs() < 1e-5);
            let q = Vec3::from(s.position);
            assert!(rel(v[0], point_over_plane(1.0, lp, q)) < 1e-4);
        }
    }
}

/// 8. Mirrored and non-uniformly scaled instances: every normal points out of its box.
#[test]
fn mirrored_and_non_uniform_instances_keep_outward_normals() {
    let d = tmpdir("hard-mirror");
    let mut sc = SceneBuilder::default();
    let mut b = boxm(Vec3::splat(-0.5), Vec3::splat(0.5));
    b.normals = None; // Gouraud normals from the (possibly flipped) winding
    let m = sc.mesh(b);
    let placements = [
        (Vec3::new(-2.0, 1.0, 0.0), [1.0, 1.0, 1.0]),
        (Vec3::new(0.0, 1.0, 0.0), [-1.0, 2.0, 1.0]),
        (Vec3::new(2.0, 1.0, 0.0), [0.5, -1.0, -3.0]),
    ];
    for (t, s) in placements {
        sc.node(m, json!({"translation": t.to_array(), "scale": s}));
    }
    sc.light(
        json!({"type": "directional", "intensity": 1.0}),
        Vec3::ZERO,
        Some(Vec3::new(0.2, -1.0, 0.3)),
    );
    let p = d.join("mirror.gltf");
    sc.write_gltf(&p);
    for r in each(&job(&p, &d)) {
        for s in &r.samples {
            let q = Vec3::from(s.position);
            let c = placements
                .iter()
                .map(|(t, _)| *t)
                .min_by(|a, b| (q - *a).length().total_cmp(&(q - *b).length()))
                .unwrap();
            // Outward: the shading normal points away from the box centre.
            assert!(
                Vec3::from(s.normal).dot(q - c) > 0.0,
                "inward normal at {q} (box {c})"
            );
        }
    }
    // The shared asset with negative scales, where present: face winding agrees with the file's
    // vertex normals on (almost) every triangle.
    let shared = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/scenes/negative_scale_test/NegativeScaleTest.gltf");
    if shared.exists() {
        let sc = lumel::scene::load(&shared).unwrap();
        let (mut agree, mut n) = (0, 0);
        for i in &sc.instances {
            for t in &i.triangles {
                let [a, b, c] = t.map(|k| i.positions[k as usize]);
                let face = (b - a).cross(c - a);
                let vn: Vec3 = t.iter().map(|&k| i.normals[k as usize]).sum();
                n += 1;
                if face.dot(vn) > 0.0 {
                    agree += 1;
                }
            }
        }
        assert!(agree as f64 >= 0.99 * n as f64, "{agree} of {n}");
    }
}

/// 9. Coincident faces — a box standing on the floor and two coplanar overlapping quads — show
///    no speckle: every lit texel of the visible faces is exact.
#[test]
fn coincident_faces_show_no_acne() {
    let d = tmpdir("hard-coplanar");
    let mut sc = box_on_floor(20.0);
    let mut q = floor(1.0, 0.0);
    q.positions
        .iter_mut()
        .for_each(|p| *p += Vec3::new(1.8, 0.0, 1.8));
    sc.add(q);
    let p = d.join("coplanar.gltf");
    sc.write_gltf(&p);
    let lp = Vec3::new(0.7, 2.5, 0.3);
    let (lo, hi) = (Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5));
    for r in each(&job(&p, &d)) {
        let mut judged = 0;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let s = sample_of(&r, t);
            let q = Vec3::from(s.position);
            let n = Vec3::from(s.normal);
            let on_floor = q.y.abs() < 1e-6 && (q.x.abs() > 0.52 || q.z.abs() > 0.52);
            let on_top = (q.y - 1.0).abs() < 1e-6;
            if !(on_floor || on_top) || segment_hits_box(q, lp, lo - 0.02, hi + 0.02) && on_floor {
                continue;
            }
            let dv = lp - q;
            let e = 20.0 * n.dot(dv.normalize()).max(0.0) / dv.length_squared();
            judged += 1;
            assert!(
                rel(v[0], e) < 1e-4,
                "{}: acne at {q}: {} vs {e}",
                r.backend,
                v[0]
            );
        }
        assert!(judged > 1500, "{judged}");
    }
}

/// 10. Extreme intensities: 5e7 cd and 1e-6 cd are exact in f32 EXR; half-float output clamps
///     at 65504 with a warning, never Inf.
#[test]
fn extreme_intensities_stay_exact_and_half_clamps() {
    let d = tmpdir("hard-extreme");
    let lp = Vec3::new(0.0, 1.0, 0.0);
    for i in [5e7f32, 1e-6] {
        let mut sc = SceneBuilder::default();
        sc.add(floor(1.0, 0.0));
        sc.light(json!({"type": "point", "intensity": i}), lp, None);
        let p = d.join(format!("i{i}.gltf"));
        sc.write_gltf(&p);
        for r in each(&job(&p, &d)) {
            for (t, v) in r.texels.iter().zip(&r.values) {
                let q = Vec3::from(sample_of(&r, t).position);
                assert!(
                    rel(v[0], point_over_plane(i, lp, q)) < 1e-4,
                    "{i}: {}",
                    v[0]
                );
            }
        }
        let out = d.join(format!("out{i}"));
        let o = std::process::Command::new(lumel_bin())
            .args([
                "bake",
                p.to_str().unwrap(),
                "--half",
                "--json",
                "-q",
                "--backend",
                "cpu",
                "-o",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let rep: Value = serde_json::from_slice(&o.stdout).unwrap();
        let page =
            lumel::output::exr::read_page(&out.join("i").with_file_name(format!("i{i}_lm0.exr")))
                .unwrap();
        assert!(
            page.rgba
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v <= 65504.0)
        );
        let warned = rep["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("clamped for half-float"));
        assert_eq!(warned, i > 1.0, "{i}: {}", rep["warnings"]);
        if i > 1.0 {
            let top = page.rgba.iter().map(|p| p[0]).fold(0.0, f32::max);
            assert_eq!(top, 65504.0);
        }
    }
}

/// A UV sphere, `seg` × `rings`, radius r, smooth (per-vertex) normals, outward winding.
fn uv_sphere(c: Vec3, r: f32, seg: u32, rings: u32) -> Mesh {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    for j in 0..=rings {
        let th = std::f32::consts::PI * j as f32 / rings as f32;
        for i in 0..=seg {
            let ph = std::f32::consts::TAU * i as f32 / seg as f32;
            let n = Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin());
            positions.push(c + n * r);
            normals.push(n);
        }
    }
    let mut indices = Vec::new();
    let w = seg + 1;
    for j in 0..rings {
        for i in 0..seg {
            let (a, b, cc, d) = (
                j * w + i,
                j * w + i + 1,
                (j + 1) * w + i + 1,
                (j + 1) * w + i,
            );
            if j > 0 {
                indices.extend([a, b, cc]);
            }
            if j + 1 < rings {
                indices.extend([a, cc, d]);
            }
        }
    }
    Mesh {
        positions,
        normals: Some(normals),
        indices: Some(indices),
        mode: 4,
        material: None,
    }
}

/// 11. Shadow terminator: a 12 × 8 sphere with smooth normals under a grazing sun. A convex
///     sphere cannot shadow its own lit side, so every sample with N·L > 0.1 must get its
///     unshadowed value; flat facets without Hanika's offset leave dark bands there.
#[test]
fn smooth_low_poly_sphere_has_no_terminator_bands() {
    let d = tmpdir("hard-terminator");
    let mut sc = SceneBuilder::default();
    sc.add(uv_sphere(Vec3::new(0.0, 2.0, 0.0), 1.0, 12, 8));
    // A floor far below makes the scene non-convex, so shadow rays are traced.
    sc.add(floor(3.0, -3.0));
    let l = Vec3::new(1.0, -0.25, 0.35).normalize();
    sc.light(
        json!({"type": "directional", "intensity": 2.0}),
        Vec3::ZERO,
        Some(l),
    );
    let p = d.join("sphere.gltf");
    sc.write_gltf(&p);
    let mut j = job(&p, &d);
    j.overrides.texel_density = Some(32.0);
    for r in each(&j) {
        assert!(r.counters.shadow_rays > 0);
        let (mut banded, mut judged) = (0, 0);
        for (t, v) in r.texels.iter().zip(&r.values) {
            let s = sample_of(&r, t);
            if s.position[1] < -2.0 {
                continue; // floor
            }
            let ndl = Vec3::from(s.normal).dot(-l);
            if ndl > 0.1 {
                judged += 1;
                if v[0] < 0.9 * 2.0 * ndl {
                    banded += 1;
                }
            }
        }
        eprintln!(
            "{}: {banded} of {judged} lit sphere texels darkened",
            r.backend
        );
        assert!(judged > 1000, "{judged}");
        assert_eq!(
            banded, 0,
            "{}: {banded} of {judged} texels in terminator bands",
            r.backend
        );
    }
}

/// 12. Invalid texels: floor samples inside a 0.3 m wall standing on the floor are dropped
///     (texels left with none are filled from their neighbours), so no texel mixes the lit side
///     with what lies under the wall, and the filled texels under the wall's unlit edge are dark.
#[test]
fn samples_inside_a_wall_are_invalid_and_no_light_reaches_under_it() {
    let d = tmpdir("hard-invalid");
    let mut sc = SceneBuilder::default();
    sc.add(floor(2.0, 0.0));
    let (x0, x1) = (-0.15f32, 0.15f32);
    sc.add(boxm(Vec3::new(x0, 0.0, -2.0), Vec3::new(x1, 1.5, 2.0)));
    let lp = Vec3::new(-1.0, 0.8, 0.0);
    sc.light(json!({"type": "point", "intensity": 5.0}), lp, None);
    let p = d.join("wall.gltf");
    sc.write_gltf(&p);
    let mut j = job(&p, &d);
    j.overrides.samples = Some(4);
    j.overrides.texel_density = Some(16.0);
    for r in each(&j) {
        let mut lit_max = 0.0f32;
        for (t, v) in r.texels.iter().zip(&r.values) {
            let ss = &r.samples[t.first as usize..(t.first + t.count) as usize];
            // Floor texels (the wall's bottom face lies at y = 0 too, facing down).
            let on_floor = ss
                .iter()
                .all(|s| s.position[1].abs() < 1e-6 && s.geo_normal[1] > 0.5);
            if !on_floor {
                continue;
            }
            // No floor sample survives inside the wall's footprint within a texel of its faces
            // (deeper ones may: the probes reach two texels; they are dark either way).
            let texel = 1.0 / 16.0;
            for s in ss {
                let x = s.position[0];
                let inside = x > x0 + 1e-4 && x < x1 - 1e-4;
                assert!(
                    !(inside && (x - x0 < texel || x1 - x < texel)),
                    "{}: a sample inside the wall's foot survived at {:?}",
                    r.backend,
                    s.position
                );
                if inside {
                    assert_eq!(v[0], 0.0, "{}: light inside the wall", r.backend);
                }
            }
            if ss.iter().all(|s| s.position[0] <= x0) {
                lit_max = lit_max.max(v[0]);
                // Exact: the mean of the valid samples' analytic values.
                let e: f32 = ss
                    .iter()
                    .map(|s| point_over_plane(5.0, lp, Vec3::from(s.position)))
                    .sum::<f32>()
                    / ss.len() as f32;
                assert!(rel(v[0], e) < 1e-4, "{}: {} vs {e}", r.backend, v[0]);
            } else if ss.iter().all(|s| s.position[0] >= x1) {
                assert!(v[0] == 0.0, "{}: light past the wall: {}", r.backend, v[0]);
            }
        }
        assert!(lit_max > 0.0);
    }
    // The written page: texels under the wall next to its unlit face were filled from the
    // unlit side, so no light sits under the wall's dark edge.
    let mut prep = lumel::pipeline::prepare(&j).unwrap();
    let b = lumel::pipeline::bake_prepared(&mut prep, lumel::settings::BackendChoice::Cpu, false)
        .unwrap();
    assert!(
        b.dropped.texels > 0 && b.dropped.samples > 0,
        "{:?}",
        b.dropped
    );
    let o = prep.scene.origin.as_vec3();
    // Find the floor's UV mapping from two valid texels' samples: texels are axis-aligned with
    // the floor, so compare texels by their samples' x.
    let mut dark_edge = Vec::new();
    for t in &b.samples.texels {
        let s = &b.samples.samples[t.first as usize];
        let x = s.position[0] + o.x;
        if s.position[1] + o.y == 0.0 && s.geo_normal[1] > 0.5 && x >= x1 && x < x1 + 1.0 / 16.0 {
            dark_edge.push(*t);
        }
    }
    assert!(!dark_edge.is_empty());
    let page = &b.pages[0];
    // The neighbours of the dark edge texels (both directions in x and y) hold no light.
    for t in &dark_edge {
        for (dx, dy) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
            let (x, y) = (t.x as i32 + dx, t.y as i32 + dy);
            if x < 0 || y < 0 || x as usize >= page.width || y as usize >= page.height {
                continue;
            }
            let px = page.rgba[(y as usize) * page.width + x as usize];
            if px[3] > 0.0 {
                assert!(
                    px[0] <= 1e-3 * lit_max_of(&b),
                    "light {} beside the dark edge",
                    px[0]
                );
            }
        }
    }
}

fn lit_max_of(b: &lumel::pipeline::Baked) -> f32 {
    b.texel_values.iter().map(|v| v[0]).fold(0.0, f32::max)
}
