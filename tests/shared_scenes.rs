//! Every third-party scene in ../shared/scenes bakes (with a generated light rig where it has no
//! lights) or fails with a clear message; the table of results and times is printed and written
//! to target/shared-scenes.md. Skipped with a notice where ../shared is absent (a bare clone).

mod common;
use lumel::settings::BackendChoice;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn scenes(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(dirs) = std::fs::read_dir(root) else {
        return out;
    };
    let mut dirs: Vec<_> = dirs
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for d in dirs {
        let mut files: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .collect();
        files.sort();
        out.extend(
            files
                .into_iter()
                .filter(|f| matches!(f.extension().and_then(|e| e.to_str()), Some("gltf" | "glb"))),
        );
    }
    out
}

#[test]
fn every_shared_scene_bakes_or_fails_clearly() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes");
    let list = scenes(&root);
    if list.is_empty() {
        eprintln!("notice: {} has no scenes; skipped", root.display());
        return;
    }
    let out = common::tmpdir("shared");
    let mut table = String::from(
        "| scene | result | triangles | texels | shadow rays | time (s) |\n|---|---|---:|---:|---:|---:|\n",
    );
    let mut baked = 0;
    for scene in &list {
        let name = scene.strip_prefix(&root).unwrap().display().to_string();
        let t = Instant::now();
        // Size the atlas to the level: about 256 texels across its bounding box.
        let loaded = lumel::scene::load(scene);
        let (density, lights) = match &loaded {
            Ok(s) => {
                let c = (s.bounds_min + s.bounds_max) * 0.5;
                let top = c + glam::Vec3::Y * (s.bounds_max.y - c.y) * 0.8;
                let side = out.join(format!("{}.lights.json", name.replace('/', "_")));
                let rig = json!({"ambient": [0.05, 0.05, 0.05], "lights": [
                    {"type": "directional", "direction": [0.3, -1.0, 0.2], "intensity": 2.0},
                    {"type": "point", "position": top.to_array(), "intensity": 10.0 * s.diagonal() * s.diagonal()}]});
                std::fs::write(&side, rig.to_string()).unwrap();
                (
                    256.0 / s.diagonal(),
                    if s.lights.is_empty() {
                        Some(side)
                    } else {
                        None
                    },
                )
            }
            Err(_) => (16.0, None),
        };
        let mut j = common::job(scene, &out.join(name.replace('/', "_")));
        j.overrides.texel_density = Some(density);
        j.overrides.page_size = Some(512);
        j.lights = lights;
        j.backend = BackendChoice::Cpu;
        let r = lumel::pipeline::run(&j);
        let secs = t.elapsed().as_secs_f64();
        match r {
            Ok(rep) => {
                baked += 1;
                assert!(rep.stats.texels > 0, "{name}: baked no texels");
                check_reexport(scene, &j.out_dir, &rep.reexport);
                table += &format!(
                    "| {name} | baked | {} | {} | {} | {secs:.1} |\n",
                    rep.stats.triangles, rep.stats.texels, rep.stats.shadow_rays
                );
            }
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(
                    msg.contains(&scene.file_name().unwrap().to_string_lossy().to_string()),
                    "{name}: error does not name the file: {msg}"
                );
                table += &format!(
                    "| {name} | error: {} | | | | {secs:.1} |\n",
                    msg.replace('|', "/")
                );
            }
        }
    }
    eprintln!("{table}");
    let _ = std::fs::write(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("target/shared-scenes.md"),
        &table,
    );
    assert!(
        baked == list.len(),
        "only {baked} of {} scenes baked:\n{table}",
        list.len()
    );
}

/// Each mesh's primitives' positions, read through the accessors by the gltf crate's reader
/// (independent of lumel's export).
fn mesh_positions(l: &Level) -> Vec<Vec<Vec<[f32; 3]>>> {
    (l.g.document.meshes())
        .map(|m| {
            (m.primitives())
                .map(|p| {
                    let r = p.reader(|b| Some(&l.buffers[b.index()]));
                    r.read_positions().map_or(Vec::new(), |it| it.collect())
                })
                .collect()
        })
        .collect()
}

/// A level read once: the gltf crate's document (validated where it validates) with its
/// buffers, and its JSON as written (gltf-json's typed root leaves out extensions it does not
/// know, such as `OMI_physics_shape`).
struct Level {
    g: gltf::Gltf,
    buffers: Vec<gltf::buffer::Data>,
    raw: serde_json::Value,
    /// Its indices passed the gltf crate's validation.
    valid: bool,
}

fn read_level(path: &Path) -> Level {
    let bytes = std::fs::read(path).unwrap();
    let json = if bytes.starts_with(b"glTF") {
        let n = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        &bytes[20..20 + n]
    } else {
        &bytes[..]
    };
    let raw = serde_json::from_slice(json).unwrap();
    let (g, valid) = match gltf::Gltf::from_slice(&bytes) {
        Ok(g) => (g, true),
        Err(_) => (
            gltf::Gltf::from_slice_without_validation(&bytes).unwrap(),
            false,
        ),
    };
    let buffers = gltf::import_buffers(&g.document, path.parent(), g.blob.clone()).unwrap();
    Level {
        g,
        buffers,
        raw,
        valid,
    }
}

/// The meshes a physics shape names (`OMI_physics_shape`), in shape order.
fn shape_meshes(raw: &serde_json::Value) -> Vec<Option<usize>> {
    let shapes = raw.pointer("/extensions/OMI_physics_shape/shapes");
    (shapes.and_then(|s| s.as_array()).into_iter().flatten())
        .map(|s| {
            (s.as_object().unwrap().values())
                .find_map(|k| k.get("mesh")?.as_u64())
                .map(|m| m as usize)
        })
        .collect()
}

/// The re-exported level against its source: it loads with every index in range (the gltf
/// crate validates them); a mesh the source's physics shapes or unbaked nodes use is still
/// there with the same positions; and no mesh is left unreferenced but those the source had
/// unreferenced (the replaced ones were dropped: `output::prune`).
fn check_reexport(source: &Path, out_dir: &Path, pruned: &lumel::output::prune::Pruned) {
    let name = source.file_name().unwrap().to_string_lossy().to_string();
    let (src, out) = (read_level(source), read_level(&out_dir.join(&name)));
    // Valid where the source is (a source with a bad index, which lumel warns about and
    // keeps, keeps it in the re-export too).
    assert!(
        out.valid || !src.valid,
        "{name}: the re-export does not validate"
    );
    let (src_pos, out_pos) = (mesh_positions(&src), mesh_positions(&out));
    // Physics shapes: the same shapes, each naming a mesh with its source mesh's positions.
    let (a, b) = (shape_meshes(&src.raw), shape_meshes(&out.raw));
    assert_eq!(a.len(), b.len(), "{name}: physics shapes");
    for (m, n) in a.iter().zip(&b) {
        if let (Some(m), Some(n)) = (m, n) {
            assert!(
                src_pos[*m] == out_pos[*n],
                "{name}: physics shape mesh {m} is now mesh {n}, with other positions"
            );
        }
    }
    // Unbaked nodes (no lightmap in the output) keep their source mesh's positions.
    for (sn, on) in src.g.document.nodes().zip(out.g.document.nodes()) {
        let baked = (on.extras().as_ref()).is_some_and(|e| e.get().contains("lightmap"));
        if let (false, Some(sm), Some(om)) = (baked, sn.mesh(), on.mesh()) {
            assert!(
                src_pos[sm.index()] == out_pos[om.index()],
                "{name}: unbaked node {}'s mesh has other positions",
                sn.index()
            );
        }
    }
    let unreferenced = |l: &Level| {
        let mut used = vec![false; l.g.document.meshes().count()];
        for n in l.g.document.nodes() {
            if let Some(m) = n.mesh() {
                used[m.index()] = true;
            }
        }
        for m in shape_meshes(&l.raw).into_iter().flatten() {
            used[m] = true;
        }
        used.iter().filter(|u| !**u).count()
    };
    if pruned.kept_all_because.is_none() {
        assert_eq!(
            unreferenced(&out),
            unreferenced(&src),
            "{name}: meshes left unreferenced ({pruned:?})"
        );
    }
}

/// zdm2 at 4.1 texels/m on 1024² pages leaves some tiny charts unplaced (xatlas marks their
/// vertices with page u32::MAX); the unwrap cache must still be taken on the next bake, and give
/// the same atlas as the cold bake.
#[test]
fn unwrap_cache_holds_unplaced_charts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/zdm2");
    let scene = root.join("zdm2.glb");
    if !scene.exists() {
        eprintln!("notice: {} is absent; skipped", scene.display());
        return;
    }
    let out = common::tmpdir("unplaced");
    let mut j = common::job(&scene, &out);
    j.lights = Some(root.join("zdm2_lights.json"));
    j.overrides.texel_density = Some(4.1);
    j.overrides.page_size = Some(1024);
    let cold = lumel::pipeline::run(&j).unwrap();
    assert!(!cold.unwrap_cached);
    assert!(
        cold.warnings
            .iter()
            .any(|w| w.contains("could not be placed")),
        "the case needs unplaced charts: {:?}",
        cold.warnings
    );
    let glb = std::fs::read(out.join("zdm2.glb")).unwrap();
    // A samples-only change re-bakes from the cached unwrap.
    j.overrides.samples = Some(2);
    let warm = lumel::pipeline::run(&j).unwrap();
    assert!(warm.unwrap_cached, "the unwrap cache was not taken");
    // Same layout: the re-exported level (positions and TEXCOORD_1) is byte-identical.
    assert_eq!(std::fs::read(out.join("zdm2.glb")).unwrap(), glb);
    // And the same outputs, byte for byte, as a cold bake of the same settings.
    let fresh = common::tmpdir("unplaced-fresh");
    let mut k = j.clone();
    k.out_dir = fresh.clone();
    let cold2 = lumel::pipeline::run(&k).unwrap();
    assert!(!cold2.unwrap_cached);
    assert_eq!(warm.output_sha256, cold2.output_sha256);
}
