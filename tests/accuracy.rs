//! Accuracy knobs and `lumel accuracy`: soft-shadow error falls along the shadow-samples
//! ladder, the penumbra has the width geometry predicts, hard shadows do not depend on shadow
//! samples, and the command writes its table, JSON and plot.

mod common;
use common::*;
use glam::Vec3;
use lumel::accuracy::{Request, sweep};
use lumel::settings::{BackendChoice, Overrides, Quality};
use serde_json::{Value, json};

const H: f32 = 2.0; // light height
const PLATE: f32 = 1.0; // occluder height
const R: f32 = 0.3; // light radius

/// A thin plate over x < 0 at height 1 and a sphere light of radius 0.3 above its edge.
fn penumbra_scene(d: &std::path::Path) -> std::path::PathBuf {
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    let plate = boxm(
        Vec3::new(-3.0, PLATE, -3.0),
        Vec3::new(0.0, PLATE + 1e-3, 3.0),
    );
    let m = s.mesh(plate);
    s.node(m, json!({"extras": {"lumel": {"bake": false}}}));
    s.light(
        json!({"type": "point", "intensity": 10.0, "extras": {"lumel": {"radius": R}}}),
        Vec3::new(0.0, H, 0.0),
        None,
    );
    let p = d.join("penumbra.gltf");
    s.write_gltf(&p);
    p
}

/// The penumbra's edges on the floor: where the plane through a floor point and the plate's
/// edge is tangent to the light sphere, x = ±R·h / √((H−h)² − R²).
#[test]
fn penumbra_width_matches_geometry_within_a_texel() {
    let d = tmpdir("acc-penumbra");
    let p = penumbra_scene(&d);
    let mut j = job(&p, &d);
    j.overrides.texel_density = Some(16.0);
    j.overrides.shadow_samples = Some(256);
    j.overrides.adaptive_shadow_k = Some(0);
    let texel = 1.0 / 16.0;
    let edge = R * PLATE / ((H - PLATE).powi(2) - R * R).sqrt();
    for r in bake_each(&j) {
        // Visibility: the bake over the same bake without shadows.
        let mut prep = lumel::pipeline::prepare(&j).unwrap();
        for l in &mut prep.plan.light_data {
            l.flags &= !lumel::lights::FLAG_CASTS_SHADOWS;
        }
        prep.plan.variant.shadows = false;
        let open = lumel::pipeline::bake_prepared(&mut prep, BackendChoice::Cpu, false)
            .unwrap()
            .texel_values;
        // First fully lit x (from the plate's side) and last x in umbra.
        let (mut lit_from, mut umbra_to) = (f32::INFINITY, f32::NEG_INFINITY);
        let mut penumbra = 0;
        for (i, t) in r.texels.iter().enumerate() {
            let q = Vec3::from(sample_of(&r, t).position);
            if q.y.abs() > 1e-6 || q.z.abs() > 0.5 || open[i][0] <= 0.0 {
                continue;
            }
            let v = r.values[i][0] / open[i][0];
            assert!((-1e-6..=1.0 + 1e-5).contains(&v), "visibility {v} at {q}");
            if v >= 1.0 - 1e-5 {
                lit_from = lit_from.min(q.x);
            } else if v <= 1e-6 {
                umbra_to = umbra_to.max(q.x);
            } else {
                penumbra += 1;
            }
        }
        eprintln!(
            "{}: fully lit from x = {lit_from}, umbra to x = {umbra_to}, predicted ±{edge}",
            r.backend
        );
        assert!(
            (lit_from - edge).abs() <= texel,
            "{}: fully lit from x = {lit_from}, predicted {edge}",
            r.backend
        );
        assert!(
            (umbra_to + edge).abs() <= texel,
            "{}: umbra up to x = {umbra_to}, predicted -{edge}",
            r.backend
        );
        assert!(penumbra > 50, "{penumbra} penumbra texels");
    }
}

/// RMSE against the reference falls at every step of the shadow-samples ladder.
#[test]
fn soft_shadow_error_falls_along_the_shadow_samples_ladder() {
    let d = tmpdir("acc-ladder");
    let p = penumbra_scene(&d);
    let req = Request {
        scene: p,
        lights: None,
        backend: BackendChoice::Cpu,
        reference_quality: Quality::Reference,
        reference: Overrides {
            samples: Some(4),
            texel_density: Some(16.0),
            ..Default::default()
        },
        shared: Overrides::default(),
        series: vec!["shadow_samples".into()],
    };
    let s = sweep(&req, &|_| {}).unwrap();
    let rmse: Vec<f64> = s.runs.iter().map(|r| r.rmse).collect();
    assert_eq!(s.runs.len(), 6, "{:?}", s.runs);
    assert!(rmse.iter().all(|e| e.is_finite() && *e > 0.0), "{rmse:?}");
    for w in rmse.windows(2) {
        assert!(w[1] < w[0], "not monotone: {rmse:?}");
    }
    // 1 → 64 rays: the error of a stratified estimate falls by well over √64 / 2.
    assert!(rmse[0] / rmse[5] > 4.0, "{rmse:?}");
}

/// A point light's shadow is exact at any shadow-sample count; with a sphere light, raising
/// shadow samples changes only texels that see part of the light.
#[test]
fn shadow_samples_change_only_penumbra_texels() {
    let d = tmpdir("acc-hard");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.4, 0.0, -0.4), Vec3::new(0.4, 0.8, 0.4)));
    s.light(
        json!({"type": "point", "intensity": 8.0}),
        Vec3::new(0.3, 2.0, 0.1),
        None,
    );
    let hard = d.join("hard.gltf");
    s.write_gltf(&hard);
    let bake = |p: &std::path::Path, n: u32| {
        let mut j = job(p, &d);
        j.overrides.samples = Some(4);
        j.overrides.shadow_samples = Some(n);
        j.overrides.adaptive_shadow_k = Some(0);
        bake_in_memory(&j)
    };
    let (a, b) = (bake(&hard, 1), bake(&hard, 64));
    assert_eq!(a.values, b.values);
    assert_eq!(a.counters.shadow_rays, b.counters.shadow_rays);

    let soft = penumbra_scene(&d);
    let (a, b) = (bake(&soft, 4), bake(&soft, 64));
    let mut unchanged = 0;
    for (i, (x, y)) in a.values.iter().zip(&b.values).enumerate() {
        // Every ray agreed on both bakes (fully lit or umbra): the texel must not move.
        let q = Vec3::from(a.samples[a.texels[i].first as usize].position);
        let edge = R * PLATE / ((H - PLATE).powi(2) - R * R).sqrt();
        if q.y.abs() < 1e-6 && (q.x.abs() > edge + 0.1) {
            assert!(rel(x[0], y[0]) <= 1e-6, "{q}: {} vs {}", x[0], y[0]);
            unchanged += 1;
        }
    }
    assert!(unchanged > 500, "{unchanged}");
}

/// The command writes accuracy.md, accuracy.json (one run per ladder step, with time and RMSE)
/// and a PNG that decodes.
#[test]
fn accuracy_command_writes_table_json_and_plot() {
    let d = tmpdir("acc-cli");
    let p = penumbra_scene(&d);
    let out = d.join("acc");
    let o = std::process::Command::new(lumel_bin())
        .args([
            "accuracy",
            p.to_str().unwrap(),
            "--backend",
            "cpu",
            "-q",
            "-o",
        ])
        .arg(&out)
        .args([
            "--samples",
            "4",
            "--shadow-samples",
            "32",
            "--texel-density",
            "8",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("| series |"), "{stdout}");
    let md = std::fs::read_to_string(out.join("accuracy.md")).unwrap();
    assert_eq!(md, stdout);
    let j: Value =
        serde_json::from_slice(&std::fs::read(out.join("accuracy.json")).unwrap()).unwrap();
    assert!(j["reference"]["time_s"].as_f64().unwrap() > 0.0);
    let runs = j["runs"].as_array().unwrap();
    // presets 3, samples 1/2 (< 4), shadow rays 1..16 (< 32), adaptive 2/4/8, densities 3.
    let mut want = std::collections::BTreeMap::new();
    for (k, n) in [
        ("preset", 3),
        ("samples", 2),
        ("shadow_samples", 5),
        ("adaptive", 3),
        ("texel_density", 3),
    ] {
        want.insert(k.to_string(), n);
    }
    let mut got = std::collections::BTreeMap::new();
    for r in runs {
        *got.entry(r["series"].as_str().unwrap().to_string())
            .or_insert(0) += 1;
        assert!(r["time_s"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["rmse"].as_f64().unwrap().is_finite(), "{r}");
        assert!(r["settings"].is_object());
    }
    assert_eq!(got, want);
    let png = image::open(out.join("accuracy.png")).unwrap().to_rgb8();
    assert!(png.width() >= 800 && png.height() >= 600);
    // Not blank: lines and text in more than one colour.
    let distinct: std::collections::HashSet<_> = png.pixels().map(|p| p.0).collect();
    assert!(distinct.len() > 20, "{} colours", distinct.len());
}
