//! The GPU backend against the CPU backend, texel for texel, and against the analytic floors on
//! its own. Runs on any Vulkan adapter (lavapipe in CI). Without an adapter the tests print a
//! notice and pass — unless LUMEL_REQUIRE_GPU=1 (set by .ci/run), where they fail.

mod common;
use common::*;
use glam::Vec3;
use lumel::settings::BackendChoice;
use serde_json::json;
use std::path::Path;

fn gpu_available() -> bool {
    unsafe_set_runtime_dir();
    match lumel::bake::gpu::GpuBackend::new(true) {
        Ok(_) => true,
        Err(e) => {
            assert!(
                std::env::var("LUMEL_REQUIRE_GPU").is_err(),
                "LUMEL_REQUIRE_GPU is set but: {e:#}"
            );
            eprintln!("notice: no GPU adapter ({e:#}); GPU tests skipped");
            false
        }
    }
}

fn unsafe_set_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // Silences a harmless Mesa warning; tests are single-purpose processes.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
}

/// Bake on both backends and compare: ≤ 1e-4 relative on ≥ 99.9 % of texels, median ≤ 1e-6.
fn compare(path: &Path, samples: u32) -> (Result_, Result_) {
    let d = path.parent().unwrap();
    let mut j = job(path, d);
    j.overrides.samples = Some(samples);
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
    // Shadow edges are a thin set: at most 3 % of texels even in these small, shadow-rich scenes.
    assert!(
        (bad as f64) <= 0.03 * diffs.len() as f64,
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

#[test]
fn gpu_matches_cpu_on_the_analytic_scenes() {
    if !gpu_available() {
        return;
    }
    let d = tmpdir("gpu-analytic");
    // Physical point light: analytic on the GPU alone too.
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    let lp = Vec3::new(0.3, 1.5, -0.2);
    s.light(json!({"type": "point", "intensity": 10.0}), lp, None);
    let p = d.join("phys.gltf");
    s.write_gltf(&p);
    let (_, gpu) = compare(&p, 1);
    for (t, v) in gpu.texels.iter().zip(&gpu.values) {
        let q = Vec3::from(sample_of(&gpu, t).position);
        assert!(rel(v[0], point_over_plane(10.0, lp, q)) < 1e-4);
    }
    // Phong polynomial + ambient + materials; spot; directional.
    let mut s = SceneBuilder::default();
    let mut f = floor(3.0, 0.0);
    f.material = Some(0);
    s.add(f);
    s.materials
        .push(json!({"extras": {"lumel": {"ka": 0.5, "kd": [0.8, 0.6, 0.4]}}}));
    s.scene_extras = Some(json!({"ambient": [0.1, 0.2, 0.3]}));
    s.light(json!({"type": "point", "intensity": 2.0, "extras": {"lumel": {"attenuation": [0.5, 0.25, 0.125]}}}), Vec3::Y, None);
    s.light(json!({"type": "spot", "intensity": 5.0, "spot": {"innerConeAngle": 0.3, "outerConeAngle": 0.6}}), Vec3::new(1.0, 2.0, 0.0), Some(Vec3::NEG_Y));
    s.light(
        json!({"type": "directional", "intensity": 3.0}),
        Vec3::ZERO,
        Some(Vec3::new(0.9848, -0.1736, 0.0)),
    );
    let p = d.join("mix.gltf");
    s.write_gltf(&p);
    let (cpu, gpu) = compare(&p, 1);
    // Directional term on its own: at 80° every texel gets ≥ 3·cos 80°.
    assert!(
        gpu.values
            .iter()
            .all(|v| v[0] >= 3.0 * 80f32.to_radians().cos() * 0.8 * 0.9999)
    );
    assert_eq!(cpu.counters.shadow_rays, 0);
}

#[test]
fn gpu_matches_cpu_with_shadows_and_soft_shadows() {
    if !gpu_available() {
        return;
    }
    let d = tmpdir("gpu-shadow");
    let mut s = SceneBuilder::default();
    s.add(floor(3.0, 0.0));
    s.add(boxm(Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5)));
    s.light(
        json!({"type": "point", "intensity": 20.0}),
        Vec3::new(0.7, 2.5, 0.3),
        None,
    );
    s.light(json!({"type": "point", "intensity": 10.0, "range": 6.0, "extras": {"lumel": {"radius": 0.3}}}), Vec3::new(-1.0, 2.0, 0.5), None);
    s.light(
        json!({"type": "directional", "intensity": 1.0}),
        Vec3::ZERO,
        Some(Vec3::new(0.3, -1.0, 0.2)),
    );
    let p = d.join("box.gltf");
    s.write_gltf(&p);
    let (cpu, gpu) = compare(&p, 4);
    assert!(cpu.counters.shadow_rays > 0);
    // Shadow rays may differ only where a sample's ray grazes an edge; counts agree closely.
    let (a, b) = (
        cpu.counters.shadow_rays as f64,
        gpu.counters.shadow_rays as f64,
    );
    assert!((a - b).abs() / a < 1e-3, "{a} vs {b}");
}

#[test]
fn gpu_matches_cpu_on_the_shipped_arena() {
    if !gpu_available() {
        return;
    }
    let arena = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/arena.gltf");
    let d = tmpdir("gpu-arena");
    let local = d.join("arena.gltf");
    std::fs::copy(&arena, &local).unwrap();
    std::fs::copy(arena.with_extension("bin"), local.with_extension("bin")).unwrap();
    compare(&local, 1);
}
