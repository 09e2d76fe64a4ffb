//! What the re-export leaves out of the source: a mesh that every node using it now replaces
//! with its lightmapped copy (and no physics shape uses) is referenced by nothing, nor are the
//! accessors and buffer views only it used, nor their bytes. Keeping them doubled zdm2's
//! re-export (7.9 MB against the 4.4 MB of its copies and the rest of the level). What the
//! source held unused stays, as the re-export hands the engine back everything it gave.
//!
//! Dropping renumbers meshes, accessors and buffer views, so it is only done where every
//! reference to them is known: core glTF 2.0's and those of the extensions in [`KNOWN`]. A
//! level that uses any other extension keeps everything (the report says why): an unknown
//! extension may point at what would move.

use anyhow::{Result, anyhow};
use serde::Serialize;
use serde_json::{Value, json};

/// What was dropped, or why nothing was.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Pruned {
    pub meshes: u64,
    pub accessors: u64,
    pub buffer_views: u64,
    pub bytes: u64,
    /// Set where nothing could be dropped safely (an extension whose references are unknown).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kept_all_because: Option<String>,
}

/// Extensions whose JSON holds no mesh, accessor or buffer-view index but those [`prune`]
/// follows (`OMI_physics_shape`'s meshes, `EXT_mesh_gpu_instancing`'s accessors): lights,
/// materials, textures and images, physics bodies (shape indices), LODs (node and material
/// indices), metadata. Not here, so levels using them keep everything:
/// `KHR_draco_mesh_compression` and `EXT_meshopt_compression` (buffer views and buffers of their
/// own), `KHR_animation_pointer` (JSON pointers that name indices), and every vendor extension
/// not listed.
const KNOWN: &[&str] = &[
    "EXT_lights_image_based",
    "EXT_mesh_gpu_instancing",
    "EXT_texture_avif",
    "EXT_texture_webp",
    "KHR_lights_punctual",
    "KHR_materials_anisotropy",
    "KHR_materials_clearcoat",
    "KHR_materials_diffuse_transmission",
    "KHR_materials_dispersion",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_iridescence",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_sheen",
    "KHR_materials_specular",
    "KHR_materials_transmission",
    "KHR_materials_unlit",
    "KHR_materials_variants",
    "KHR_materials_volume",
    "KHR_mesh_quantization",
    "KHR_texture_basisu",
    "KHR_texture_transform",
    "KHR_xmp_json_ld",
    "MSFT_lod",
    "MSFT_texture_dds",
    "OMI_physics_body",
    "OMI_physics_shape",
];

/// The first extension named anywhere in the document (used, required, or as a key of any
/// `extensions` object) that is not in [`KNOWN`].
fn unknown_extension(v: &Value) -> Option<String> {
    let unknown = |name: &str| (!KNOWN.contains(&name)).then(|| name.to_string());
    match v {
        Value::Object(o) => {
            for key in ["extensionsUsed", "extensionsRequired"] {
                if let Some(Value::Array(names)) = o.get(key)
                    && let Some(name) = names.iter().filter_map(Value::as_str).find_map(unknown)
                {
                    return Some(name);
                }
            }
            if let Some(Value::Object(ext)) = o.get("extensions")
                && let Some(name) = ext.keys().find_map(|k| unknown(k))
            {
                return Some(name);
            }
            o.values().find_map(unknown_extension)
        }
        Value::Array(a) => a.iter().find_map(unknown_extension),
        _ => None,
    }
}

fn items_mut<'a>(root: &'a mut Value, key: &str) -> impl Iterator<Item = &'a mut Value> {
    root.get_mut(key)
        .and_then(Value::as_array_mut)
        .into_iter()
        .flatten()
}

fn len(root: &Value, key: &str) -> usize {
    root.get(key).and_then(Value::as_array).map_or(0, Vec::len)
}

/// Every mesh reference: nodes' `mesh` and physics shapes' (`{"trimesh": {"mesh": m}}`).
fn mesh_refs(root: &mut Value, f: &mut impl FnMut(&mut Value)) {
    for node in items_mut(root, "nodes") {
        if let Some(m) = node.get_mut("mesh") {
            f(m);
        }
    }
    let shapes = root
        .pointer_mut("/extensions/OMI_physics_shape/shapes")
        .and_then(Value::as_array_mut);
    for shape in shapes.into_iter().flatten() {
        for kind in shape
            .as_object_mut()
            .into_iter()
            .flat_map(|o| o.values_mut())
        {
            if let Some(m) = kind.get_mut("mesh") {
                f(m);
            }
        }
    }
}

/// Every accessor reference of one mesh: its primitives' attributes, indices and morph targets.
fn mesh_accessor_refs(mesh: &mut Value, f: &mut impl FnMut(&mut Value)) {
    for prim in items_mut(mesh, "primitives") {
        for a in (prim.get_mut("attributes").and_then(Value::as_object_mut)).into_iter() {
            a.values_mut().for_each(&mut *f);
        }
        if let Some(i) = prim.get_mut("indices") {
            f(i);
        }
        for t in items_mut(prim, "targets") {
            t.as_object_mut()
                .into_iter()
                .for_each(|t| t.values_mut().for_each(&mut *f));
        }
    }
}

/// Every accessor reference outside meshes: skins, animations, GPU instancing.
fn other_accessor_refs(root: &mut Value, f: &mut impl FnMut(&mut Value)) {
    for skin in items_mut(root, "skins") {
        if let Some(a) = skin.get_mut("inverseBindMatrices") {
            f(a);
        }
    }
    for anim in items_mut(root, "animations") {
        for s in items_mut(anim, "samplers") {
            for key in ["input", "output"] {
                if let Some(a) = s.get_mut(key) {
                    f(a);
                }
            }
        }
    }
    for node in items_mut(root, "nodes") {
        let attrs = node
            .pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes")
            .and_then(Value::as_object_mut);
        attrs
            .into_iter()
            .for_each(|a| a.values_mut().for_each(&mut *f));
    }
}

/// Every buffer-view reference of one accessor (its own and its sparse parts').
fn accessor_view_refs(acc: &mut Value, f: &mut impl FnMut(&mut Value)) {
    for p in [
        "/bufferView",
        "/sparse/indices/bufferView",
        "/sparse/values/bufferView",
    ] {
        if let Some(v) = acc.pointer_mut(p) {
            f(v);
        }
    }
}

fn index(v: &Value) -> Option<usize> {
    v.as_u64().map(|i| i as usize)
}

/// Marks the indices a set of references names (`mark[i] = true`); out-of-range ones are left
/// for the renumbering to report.
fn marker(mark: &mut [bool]) -> impl FnMut(&mut Value) + '_ {
    |v| {
        if let Some(m) = index(v).and_then(|i| mark.get_mut(i)) {
            *m = true;
        }
    }
}

/// Of `n` items that `referrers` name (each's references visited by `refs`): those a dropped
/// referrer (`dropped[k]`) names, and those a kept one names.
fn marks<'a>(
    referrers: impl Iterator<Item = &'a mut Value>,
    dropped: &[bool],
    n: usize,
    mut refs: impl FnMut(&mut Value, &mut dyn FnMut(&mut Value)),
) -> (Vec<bool>, Vec<bool>) {
    let (mut by_dropped, mut by_kept) = (vec![false; n], vec![false; n]);
    for (r, &d) in referrers.zip(dropped) {
        let mark = if d { &mut by_dropped } else { &mut by_kept };
        refs(r, &mut marker(mark));
    }
    (by_dropped, by_kept)
}

/// The items only dropped referrers name: to be dropped too.
fn only(by_dropped: &[bool], by_kept: &[bool]) -> Vec<bool> {
    (by_dropped.iter().zip(by_kept))
        .map(|(&d, &k)| d && !k)
        .collect()
}

/// New index of each kept item, None for a dropped one.
fn renumbering(drop: &[bool]) -> Vec<Option<usize>> {
    let mut next = 0;
    drop.iter()
        .map(|&d| {
            (!d).then(|| {
                next += 1;
                next - 1
            })
        })
        .collect()
}

/// Rewrites a reference through `map`; a reference to a dropped or missing item is an error.
fn rewrite<'a>(
    map: &'a [Option<usize>],
    what: &'static str,
    err: &'a mut Option<anyhow::Error>,
) -> impl FnMut(&mut Value) + 'a {
    move |v| match index(v).and_then(|i| map.get(i).copied().flatten()) {
        Some(n) => *v = json!(n),
        None => {
            err.get_or_insert_with(|| {
                anyhow!("re-export: the {what} reference {v} lost its target")
            });
        }
    }
}

fn retain_indexed(root: &mut Value, key: &str, drop: &[bool]) {
    if let Some(Value::Array(a)) = root.get_mut(key) {
        let mut k = 0;
        a.retain(|_| {
            k += 1;
            !drop[k - 1]
        });
    }
}

/// Which meshes something in `root` references (a node or a physics shape): taken of the
/// source document, before the export points its nodes at their copies, for [`prune`].
pub fn referenced_meshes(root: &mut Value) -> Vec<bool> {
    let mut used = vec![false; len(root, "meshes")];
    mesh_refs(root, &mut marker(&mut used));
    used
}

/// Drop from `root` (the re-export, its one buffer `data`) the meshes the source referenced
/// (`before`: [`referenced_meshes`] of the source document) and `root` no longer does, and the
/// accessors, buffer views and bytes only they used (see the module's note).
pub fn prune(root: &mut Value, data: &mut Vec<u8>, before: &[bool]) -> Result<Pruned> {
    if let Some(name) = unknown_extension(root) {
        return Ok(Pruned {
            kept_all_because: Some(format!(
                "the level uses {name}, whose references lumel does not know, so every source \
                 mesh is kept"
            )),
            ..Pruned::default()
        });
    }
    let after = referenced_meshes(root);
    let drop_mesh: Vec<bool> = (after.iter().enumerate())
        .map(|(i, &used)| !used && before.get(i) == Some(&true))
        .collect();
    if !drop_mesh.contains(&true) {
        return Ok(Pruned::default());
    }

    // Accessors: dropped where only dropped meshes name them; then buffer views, where only
    // dropped accessors do (images, always kept, name views too).
    let n_acc = len(root, "accessors");
    let (cand, mut used) = marks(items_mut(root, "meshes"), &drop_mesh, n_acc, |m, f| {
        mesh_accessor_refs(m, &mut |v| f(v))
    });
    other_accessor_refs(root, &mut marker(&mut used));
    let drop_acc = only(&cand, &used);
    let n_view = len(root, "bufferViews");
    let (cand, mut used) = marks(items_mut(root, "accessors"), &drop_acc, n_view, |a, f| {
        accessor_view_refs(a, &mut |v| f(v))
    });
    for image in items_mut(root, "images") {
        if let Some(v) = image.get_mut("bufferView") {
            marker(&mut used)(v);
        }
    }
    let drop_view = only(&cand, &used);

    // Renumber every reference, then drop the items.
    let (mesh_map, acc_map, view_map) = (
        renumbering(&drop_mesh),
        renumbering(&drop_acc),
        renumbering(&drop_view),
    );
    let mut err = None;
    mesh_refs(root, &mut rewrite(&mesh_map, "mesh", &mut err));
    for (mesh, &dropped) in items_mut(root, "meshes").zip(&drop_mesh) {
        if !dropped {
            mesh_accessor_refs(mesh, &mut rewrite(&acc_map, "accessor", &mut err));
        }
    }
    other_accessor_refs(root, &mut rewrite(&acc_map, "accessor", &mut err));
    for (acc, &dropped) in items_mut(root, "accessors").zip(&drop_acc) {
        if !dropped {
            accessor_view_refs(acc, &mut rewrite(&view_map, "buffer view", &mut err));
        }
    }
    for image in items_mut(root, "images") {
        if let Some(v) = image.get_mut("bufferView") {
            rewrite(&view_map, "buffer view", &mut err)(v);
        }
    }
    if let Some(e) = err {
        return Err(e);
    }
    retain_indexed(root, "meshes", &drop_mesh);
    retain_indexed(root, "accessors", &drop_acc);
    retain_indexed(root, "bufferViews", &drop_view);

    // The buffer: the kept views' bytes back to back, each at a multiple of 4 (every
    // component and vertex-attribute alignment glTF asks for divides it).
    let mut packed = Vec::with_capacity(data.len());
    for view in items_mut(root, "bufferViews") {
        let off = view.get("byteOffset").and_then(index).unwrap_or(0);
        let n = view.get("byteLength").and_then(index).unwrap_or(0);
        let bytes = data
            .get(off..off.saturating_add(n))
            .ok_or_else(|| anyhow!("re-export: a buffer view runs past the buffer's end"))?;
        packed.resize(packed.len().next_multiple_of(4), 0);
        view["byteOffset"] = json!(packed.len());
        packed.extend_from_slice(bytes);
    }
    packed.resize(packed.len().next_multiple_of(4), 0);
    let bytes = data.len().saturating_sub(packed.len()) as u64;
    *data = packed;
    if let Some(b) = root.pointer_mut("/buffers/0") {
        b["byteLength"] = json!(data.len());
    }
    let count = |d: &[bool]| d.iter().filter(|&&d| d).count() as u64;
    Ok(Pruned {
        meshes: count(&drop_mesh),
        accessors: count(&drop_acc),
        buffer_views: count(&drop_view),
        bytes,
        kept_all_because: None,
    })
}

#[cfg(test)]
mod prune_test {
    use super::*;

    /// Each accessor's bytes, read through its view (the independent reading the pruned
    /// document must give back for every accessor it keeps).
    fn accessor_bytes(doc: &Value, data: &[u8], a: usize) -> Vec<u8> {
        let v = &doc["bufferViews"][index(&doc["accessors"][a]["bufferView"]).unwrap()];
        let off = index(&v["byteOffset"]).unwrap();
        data[off..off + index(&v["byteLength"]).unwrap()].to_vec()
    }

    /// A re-export as `gltf::export` leaves it, before pruning: mesh 0 (accessors 0 and 1) was
    /// node 0's and is replaced by its copy, mesh 3 (accessor 5); mesh 1 (accessor 2) is node
    /// 1's and a physics shape's; mesh 2 (accessor 3) and accessor 4 were unused in the source
    /// already; accessor 1 is also a skin's; an image has view 6. View k holds accessor k's
    /// bytes, eight of them, all k + 1 (view 6: 0xEE).
    fn level() -> (Value, Value, Vec<u8>) {
        let prim = |a: &[usize]| {
            let mut p = json!({"attributes": {"POSITION": a[0]}});
            if let Some(&i) = a.get(1) {
                p["indices"] = json!(i);
            }
            json!({"primitives": [p]})
        };
        let mut source = json!({
            "asset": {"version": "2.0"},
            "extensionsUsed": ["OMI_physics_shape", "KHR_lights_punctual"],
            "extensions": {"OMI_physics_shape": {"shapes": [{"type": "trimesh",
                "trimesh": {"mesh": 1}}]}},
            "nodes": [{"mesh": 0}, {"mesh": 1, "skin": 0}],
            "skins": [{"joints": [1], "inverseBindMatrices": 1}],
            "meshes": [prim(&[0, 1]), prim(&[2]), prim(&[3])],
            "images": [{"bufferView": 6, "mimeType": "image/png"}],
        });
        let mut data = Vec::new();
        let (mut views, mut accessors) = (Vec::new(), Vec::new());
        for k in 0..7u8 {
            views.push(json!({"buffer": 0, "byteOffset": data.len(), "byteLength": 8}));
            data.extend([if k == 6 { 0xEE } else { k + 1 }; 8]);
            if k < 6 {
                accessors.push(json!({"bufferView": k, "componentType": 5126, "count": 2,
                    "type": "SCALAR"}));
            }
        }
        source["bufferViews"] = json!(views);
        source["accessors"] = json!(accessors[..5]);
        let mut out = source.clone();
        out["accessors"] = json!(accessors);
        out["meshes"].as_array_mut().unwrap().push(prim(&[5]));
        out["nodes"][0]["mesh"] = json!(3);
        out["buffers"] = json!([{"byteLength": data.len()}]);
        (source, out, data)
    }

    #[test]
    fn a_replaced_mesh_and_what_only_it_used_are_dropped() {
        let (mut source, before, data) = level();
        let (mut out, mut packed) = (before.clone(), data.clone());
        let pruned = prune(&mut out, &mut packed, &referenced_meshes(&mut source)).unwrap();
        // Mesh 0 and accessor 0 (view 0) go; accessor 1 is the skin's and stays.
        assert_eq!(
            pruned,
            Pruned {
                meshes: 1,
                accessors: 1,
                buffer_views: 1,
                bytes: 8,
                kept_all_because: None,
            }
        );
        assert_eq!(out["meshes"].as_array().unwrap().len(), 3);
        assert_eq!(out["accessors"].as_array().unwrap().len(), 5);
        assert_eq!(out["bufferViews"].as_array().unwrap().len(), 6);
        assert_eq!(out["buffers"][0]["byteLength"], json!(packed.len()));
        // Every reference still names what it named: the same mesh (by its position
        // accessor's bytes), the same accessor bytes.
        let mesh_bytes = |doc: &Value, data: &[u8], m: &Value| {
            let a =
                index(&doc["meshes"][index(m).unwrap()]["primitives"][0]["attributes"]["POSITION"]);
            accessor_bytes(doc, data, a.unwrap())
        };
        for (old, new) in [
            ("/nodes/0/mesh", "/nodes/0/mesh"),
            ("/nodes/1/mesh", "/nodes/1/mesh"),
            (
                "/extensions/OMI_physics_shape/shapes/0/trimesh/mesh",
                "/extensions/OMI_physics_shape/shapes/0/trimesh/mesh",
            ),
        ] {
            assert_eq!(
                mesh_bytes(&before, &data, before.pointer(old).unwrap()),
                mesh_bytes(&out, &packed, out.pointer(new).unwrap()),
                "{old}"
            );
        }
        let ibm = |doc: &Value, data: &[u8]| {
            accessor_bytes(
                doc,
                data,
                index(&doc["skins"][0]["inverseBindMatrices"]).unwrap(),
            )
        };
        assert_eq!(ibm(&before, &data), ibm(&out, &packed));
        // The source's unused mesh and accessor are still there, bytes and all.
        for bytes in [[4u8; 8], [5; 8]] {
            assert!(
                (0..5).any(|a| accessor_bytes(&out, &packed, a) == bytes),
                "{bytes:?} lost"
            );
        }
        assert!((0..5).all(|a| accessor_bytes(&out, &packed, a) != [1; 8]));
        let img = &out["bufferViews"][index(&out["images"][0]["bufferView"]).unwrap()];
        let off = index(&img["byteOffset"]).unwrap();
        assert_eq!(packed[off..off + 8], [0xEE; 8]);
        assert!(
            (out["bufferViews"].as_array().unwrap().iter())
                .all(|v| index(&v["byteOffset"]).unwrap().is_multiple_of(4))
        );
    }

    #[test]
    fn nothing_is_dropped_under_an_unknown_extension_or_where_nothing_was_replaced() {
        let (mut source, before, data) = level();
        // Declared, or only present as a key of some object's extensions.
        let mut used = before.clone();
        used["extensionsUsed"]
            .as_array_mut()
            .unwrap()
            .push(json!("VENDOR_refs"));
        let mut hidden = before.clone();
        hidden["meshes"][1]["primitives"][0]["extensions"] = json!({"VENDOR_refs": {"a": 2}});
        for mut doc in [used, hidden] {
            let (copy, mut packed) = (doc.clone(), data.clone());
            let pruned = prune(&mut doc, &mut packed, &referenced_meshes(&mut source)).unwrap();
            assert!(pruned.kept_all_because.unwrap().contains("VENDOR_refs"));
            assert_eq!((pruned.meshes, pruned.bytes), (0, 0));
            assert_eq!((doc, packed), (copy, data.clone()));
        }
        // The source itself, re-exported unchanged: nothing it references went unreferenced.
        let (mut doc, mut packed) = (source.clone(), data.clone());
        assert_eq!(
            prune(&mut doc, &mut packed, &referenced_meshes(&mut source)).unwrap(),
            Pruned::default()
        );
        assert_eq!((doc, packed), (source, data));
    }

    #[test]
    fn a_dangling_reference_is_an_error_not_a_broken_file() {
        let (mut source, mut out, mut data) = level();
        // The source's unused accessor points at a view that does not exist: the
        // renumbering cannot keep the reference, and says so.
        out["accessors"][4]["bufferView"] = json!(99);
        assert!(prune(&mut out, &mut data, &referenced_meshes(&mut source)).is_err());
    }
}
