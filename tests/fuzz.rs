//! Hard case 14, fuzzing: mutated glTF/GLB bytes and random meshes through load → unwrap →
//! bake → re-export on a tiny atlas never panic and never produce a non-finite texel.
//! Deterministic (seeded xorshift), bounded in time by LUMEL_FUZZ_SECONDS (default 15; .ci/run
//! sets 60), and prints the executions it reached.

mod common;
use common::*;
use glam::Vec3;
use lumel::settings::BackendChoice;
use serde_json::json;
use std::time::{Duration, Instant};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn f32(&mut self) -> f32 {
        const SPECIAL: [f32; 8] = [
            0.0,
            -0.0,
            1e-30,
            -1e30,
            1e38,
            f32::MIN_POSITIVE,
            1e-7,
            65504.0,
        ];
        match self.below(4) {
            0 => SPECIAL[self.below(SPECIAL.len())],
            _ => (self.next() % 2_000_000) as f32 / 1000.0 - 1000.0,
        }
    }
}

fn seeds() -> Vec<(String, Vec<u8>)> {
    let d = tmpdir("fuzz-seeds");
    let mut sc = SceneBuilder::default();
    sc.add(floor(1.0, 0.0));
    sc.add(boxm(Vec3::new(-0.3, 0.0, -0.3), Vec3::new(0.3, 0.5, 0.3)));
    sc.light(
        json!({"type": "point", "intensity": 5.0, "range": 3.0}),
        Vec3::new(0.2, 1.0, 0.1),
        None,
    );
    sc.light(
        json!({"type": "spot", "intensity": 5.0, "spot": {"outerConeAngle": 0.5}, "extras": {"lumel": {"radius": 0.1}}}),
        Vec3::new(0.0, 2.0, 0.0),
        Some(Vec3::NEG_Y),
    );
    sc.scene_extras = Some(json!({"ambient": [0.1, 0.1, 0.1]}));
    let (g, b) = (d.join("s.gltf"), d.join("s.glb"));
    sc.write_gltf(&g);
    sc.write_glb(&b);
    vec![
        ("gltf".into(), std::fs::read(g).unwrap()),
        ("glb".into(), std::fs::read(b).unwrap()),
    ]
}

/// A random mesh: wild coordinates, random (sometimes out-of-range) indices, odd modes.
fn random_mesh(r: &mut Rng) -> SceneBuilder {
    let mut sc = SceneBuilder::default();
    let n = 3 + r.below(30);
    let positions: Vec<Vec3> = (0..n)
        .map(|_| Vec3::new(r.f32(), r.f32(), r.f32()))
        .collect();
    let m = 3 * (1 + r.below(20));
    let indices: Vec<u32> = (0..m).map(|_| r.below(n + 2) as u32).collect();
    sc.add(Mesh {
        positions,
        normals: None,
        indices: Some(indices),
        mode: [4, 4, 4, 5, 6, 0, 1][r.below(7)],
        material: None,
    });
    sc.light(
        json!({"type": "point", "intensity": r.f32().abs()}),
        Vec3::new(r.f32(), r.f32(), r.f32()),
        None,
    );
    sc
}

fn mutate(r: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + r.below(8) {
        if b.is_empty() {
            break;
        }
        let i = r.below(b.len());
        match r.below(6) {
            0 => b[i] ^= 1 << r.below(8),
            1 => b[i] = r.next() as u8,
            2 => {
                b.remove(i);
            }
            3 => b.insert(i, b"0123456789-.e,[]{}\":"[r.below(20)]),
            4 => b.truncate(i),
            _ => {
                // Replace a run of digits (a JSON number) with something extreme.
                let w = ["NaN", "1e39", "-1", "4294967296", "0", "1e-45", "99999999"][r.below(7)];
                let mut j = i;
                while j < b.len() && b[j].is_ascii_digit() {
                    j += 1;
                }
                if j > i {
                    b.splice(i..j, w.bytes());
                }
            }
        }
    }
    b
}

#[test]
fn mutated_and_random_inputs_never_panic_or_bake_nan() {
    let secs: u64 = std::env::var("LUMEL_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let d = tmpdir("fuzz");
    let seeds = seeds();
    let mut r = Rng(0x9E37_79B9_7F4A_7C15);
    let start = Instant::now();
    let (mut execs, mut baked, mut rejected, mut unexported) = (0u64, 0u64, 0u64, 0u64);
    // A panic hook that stays quiet: a panic is reported below, with its input saved.
    std::panic::set_hook(Box::new(|_| {}));
    while start.elapsed() < Duration::from_secs(secs) {
        let (ext, bytes) = if r.below(4) == 0 {
            let sc = random_mesh(&mut r);
            let p = d.join("rand.gltf");
            sc.write_gltf(&p);
            ("gltf".to_string(), std::fs::read(&p).unwrap())
        } else {
            let (e, s) = &seeds[r.below(seeds.len())];
            (e.clone(), mutate(&mut r, s))
        };
        let input = d.join(format!("case.{ext}"));
        std::fs::write(&input, &bytes).unwrap();
        let mut j = job(&input, &d);
        j.overrides.page_size = Some(64);
        j.overrides.texel_density = Some(4.0);
        j.overrides.shadow_samples = Some(2);
        j.backend = BackendChoice::Cpu;
        let t0 = Instant::now();
        let out = std::panic::catch_unwind(|| {
            let mut p = lumel::pipeline::prepare(&j)?;
            let b = lumel::pipeline::bake_prepared(&mut p, BackendChoice::Cpu, false)?;
            // The re-export too (its pruning renumbers whatever the mutated JSON holds); a
            // level that bakes but does not re-export fails the test below.
            let exported = lumel::output::gltf::export(&p.scene, &p.atlas, &d, None)
                .and_then(|(json, bin, _)| lumel::output::gltf::encode(&json, &bin, true));
            anyhow::Ok((b, exported.is_ok()))
        });
        execs += 1;
        if t0.elapsed() > Duration::from_secs(5) {
            let keep = d.join(format!("slow-{execs}.{ext}"));
            std::fs::write(&keep, &bytes).unwrap();
            eprintln!(
                "slow case ({:.1} s) saved as {}",
                t0.elapsed().as_secs_f64(),
                keep.display()
            );
        }
        match out {
            Err(_) => {
                let keep = d.join(format!("panic-{execs}.{ext}"));
                std::fs::write(&keep, &bytes).unwrap();
                let _ = std::panic::take_hook();
                panic!("input {} panicked (saved)", keep.display());
            }
            Ok(Ok((b, exported))) => {
                baked += 1;
                unexported += u64::from(!exported);
                if !exported && unexported <= 10 {
                    // A level that bakes must re-export: its bake would otherwise be lost.
                    let keep = d.join(format!("unexported-{execs}.{ext}"));
                    std::fs::write(&keep, &bytes).unwrap();
                    eprintln!("baked but not re-exported: {} (saved)", keep.display());
                }
                assert!(
                    b.texel_values.iter().flatten().all(|v| v.is_finite()),
                    "non-finite texel from {}",
                    input.display()
                );
                assert!(
                    b.pages
                        .iter()
                        .all(|p| p.rgba.iter().flatten().all(|v| v.is_finite()))
                );
            }
            Ok(Err(_)) => rejected += 1,
        }
    }
    let _ = std::panic::take_hook();
    eprintln!(
        "fuzz: {execs} executions in {secs} s ({baked} baked, {unexported} of them not \
         re-exported, {rejected} rejected with an error)"
    );
    assert!(
        execs > 50 && baked > 0 && rejected > 0,
        "{execs} {baked} {rejected}"
    );
    assert_eq!(
        unexported,
        0,
        "baked levels that did not re-export (saved in {})",
        d.display()
    );
}
