//! The GPU backend against the CPU backend, texel for texel, and against the analytic floors on
//! its own. Runs on any Vulkan adapter (lavapipe in CI). Without an adapter the tests print a
//! notice and pass — unless LUMEL_REQUIRE_GPU=1 (set by .ci/run), where they fail.

mod common;
use common::*;
use glam::Vec3;
use serde_json::json;
use std::path::Path;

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
    let (_, gpu) = compare(&job(&p, &d));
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
    let (cpu, gpu) = compare(&job(&p, &d));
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
    let mut j = job(&p, &d);
    j.overrides.samples = Some(4);
    let (cpu, gpu) = compare(&j);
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
    compare(&job(&local, &d));
}

/// Each GPU failure is a clear error on `--backend gpu`, and under `auto` a warning and a CPU
/// re-bake with the CPU's answer — never a panic or a hang.
#[test]
fn gpu_failures_are_errors_or_cpu_rebakes() {
    use lumel::bake::gpu::{Fault, GpuBackend};
    if !gpu_available() {
        return;
    }
    let d = tmpdir("gpu-fault");
    let mut s = SceneBuilder::default();
    s.add(floor(2.0, 0.0));
    s.add(boxm(Vec3::new(-0.5, 0.0, -0.5), Vec3::new(0.5, 1.0, 0.5)));
    s.light(
        json!({"type": "point", "intensity": 10.0}),
        Vec3::new(0.3, 2.0, 0.2),
        None,
    );
    let p = d.join("fault.gltf");
    s.write_gltf(&p);
    let j = job(&p, &d);
    let cpu = bake_in_memory(&j);
    for (fault, says) in [
        (Fault::InvalidShader, "pipeline failed to build"),
        (Fault::OversizedBuffer, "buffer allocation failed"),
        (Fault::DeviceLost, "device lost"),
    ] {
        let mut prep = lumel::pipeline::prepare(&j).unwrap();
        let mut g = GpuBackend::new(true).unwrap();
        g.inject_fault(fault);
        let e = lumel::pipeline::bake_prepared_on(&mut prep, Box::new(g), false, false)
            .err()
            .unwrap_or_else(|| panic!("{fault:?}: the bake should fail"));
        let msg = format!("{e:#}");
        assert!(msg.contains(says), "{fault:?}: {msg}");

        let mut prep = lumel::pipeline::prepare(&j).unwrap();
        let mut g = GpuBackend::new(true).unwrap();
        g.inject_fault(fault);
        let b = lumel::pipeline::bake_prepared_on(&mut prep, Box::new(g), true, false)
            .unwrap_or_else(|e| panic!("{fault:?}: no CPU re-bake: {e:#}"));
        assert_eq!(b.backend_name, "cpu", "{fault:?}");
        assert!(
            prep.scene
                .warnings
                .iter()
                .any(|w| w.contains("re-baked on the CPU") && w.contains(says)),
            "{fault:?}: {:?}",
            prep.scene.warnings
        );
        assert_eq!(b.texel_values, cpu.values, "{fault:?}");
    }
}

/// A 4096² page whose samples need more than one storage binding (128 MiB on lavapipe): the
/// dispatch is chunked within the adapter's limits and every texel is still exact.
#[test]
fn gpu_bakes_a_4096_page_beyond_one_binding() {
    if !gpu_available() {
        return;
    }
    let d = tmpdir("gpu-4096");
    let mut s = SceneBuilder::default();
    s.add(floor(16.5, 0.0));
    let dir = Vec3::new(0.0, -1.0, -1.0).normalize();
    s.light(
        json!({"type": "directional", "intensity": 2.0}),
        Vec3::ZERO,
        Some(dir),
    );
    let p = d.join("big.gltf");
    s.write_gltf(&p);
    let mut j = job(&p, &d);
    j.overrides.page_size = Some(4096);
    j.overrides.texel_density = Some(64.0);
    j.backend = lumel::settings::BackendChoice::Gpu;
    let g = lumel::bake::gpu::GpuBackend::new(true).unwrap();
    let binding = g.limits().max_storage_buffer_binding_size as usize;
    let mut prep = lumel::pipeline::prepare(&j).unwrap();
    assert_eq!(prep.atlas.page_size, 4096);
    let b = lumel::pipeline::bake_prepared_on(&mut prep, Box::new(g), false, false).unwrap();
    let bytes = b.samples.samples.len() * std::mem::size_of::<lumel::raster::Sample>();
    assert!(
        bytes > binding,
        "{bytes} bytes of samples fit one {binding}-byte binding: not a chunking test"
    );
    let e = 2.0 * std::f32::consts::FRAC_1_SQRT_2;
    let worst = b
        .texel_values
        .iter()
        .map(|v| rel(v[0], e))
        .fold(0.0, f32::max);
    assert!(worst < 1e-5, "worst relative error {worst}");
    assert_eq!(b.pages.len(), 1);
}
