//! The level re-exported with its lightmap UVs (DESIGN.md, "Output contract").
//!
//! Works on the source's raw JSON rather than gltf-json's typed structs: the typed round trip
//! drops extensions it does not know (OMI_physics_*, vendor material extensions), and the
//! re-export must hand the engine back everything it gave. Every baked mesh instance gets its
//! own mesh copy whose vertices are split where the unwrap split them (all attributes gathered
//! by the unwrap's vertex references), TEXCOORD_1 into its page (and TEXCOORD_0 where the
//! primitive had none: glTF needs TEXCOORD sets continuous from 0), and `extras.lumel.lightmap`.
//! All binary data goes into one buffer: `STEM.bin`, or the BIN chunk of `STEM.glb`. A source
//! mesh no node uses any more, and the data only it used, is left out ([`super::prune`]).

use super::prune::{Pruned, prune, referenced_meshes};
use crate::scene::Scene;
use crate::scene::accessor::{component_size, read_raw};
use crate::unwrap::Atlas;
use anyhow::{Result, anyhow};
use gltf::accessor::DataType;
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;
use std::path::Path;

struct Bin {
    data: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    first_view: usize,
    first_accessor: usize,
}

impl Bin {
    fn align(&mut self) {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
    }

    /// Append a view holding `count` elements of `size` bytes (padded to a 4-byte stride for
    /// vertex attributes, as glTF requires).
    fn push_view(&mut self, elems: &[u8], size: usize, count: usize, vertex: bool) -> usize {
        self.align();
        let stride = if vertex { size.div_ceil(4) * 4 } else { size };
        let off = self.data.len();
        if stride == size {
            self.data.extend_from_slice(&elems[..size * count]);
        } else {
            for e in elems[..size * count].chunks_exact(size) {
                self.data.extend_from_slice(e);
                self.data.extend(std::iter::repeat_n(0u8, stride - size));
            }
        }
        let mut v = json!({"buffer": 0, "byteOffset": off, "byteLength": stride * count});
        if vertex {
            v["target"] = json!(34962);
            if stride != size {
                v["byteStride"] = json!(stride);
            }
        } else {
            v["target"] = json!(34963);
        }
        self.views.push(v);
        self.first_view + self.views.len() - 1
    }

    fn push_accessor(&mut self, a: Value) -> usize {
        self.accessors.push(a);
        self.first_accessor + self.accessors.len() - 1
    }
}

/// Component `c` (of [`component_size`] bytes) as f64.
fn component_value(c: &[u8], t: DataType) -> f64 {
    match t {
        DataType::I8 => c[0] as i8 as f64,
        DataType::U8 => c[0] as f64,
        DataType::I16 => i16::from_le_bytes([c[0], c[1]]) as f64,
        DataType::U16 => u16::from_le_bytes([c[0], c[1]]) as f64,
        DataType::U32 => u32::from_le_bytes(c.try_into().unwrap()) as f64,
        DataType::F32 => f32::from_le_bytes(c.try_into().unwrap()) as f64,
    }
}

fn min_max(raw: &[u8], t: DataType, dims: usize) -> (Value, Value) {
    let size = component_size(t);
    let mut lo = vec![f64::INFINITY; dims];
    let mut hi = vec![f64::NEG_INFINITY; dims];
    for (i, c) in raw.chunks_exact(size).enumerate() {
        let x = component_value(c, t);
        lo[i % dims] = lo[i % dims].min(x);
        hi[i % dims] = hi[i % dims].max(x);
    }
    let fix = |a: Vec<f64>| -> Value {
        Value::Array(
            a.into_iter()
                .map(|x| if x.is_finite() { json!(x) } else { json!(0) })
                .collect(),
        )
    };
    (fix(lo), fix(hi))
}

/// Relative path from folder `from` to file `to` (both made absolute), with '/' separators.
fn relative_uri(from: &Path, to: &Path) -> Option<String> {
    let from = std::fs::canonicalize(from).ok()?;
    let to = std::fs::canonicalize(to).ok()?;
    let a: Vec<_> = from.components().collect();
    let b: Vec<_> = to.components().collect();
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut parts: Vec<String> = std::iter::repeat_n("..".to_string(), a.len() - common).collect();
    parts.extend(
        b[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    Some(parts.join("/").replace(' ', "%20"))
}

/// Build the output document. Returns the JSON, the binary buffer and what was left out.
pub fn export(
    scene: &Scene,
    atlas: &Atlas,
    out_dir: &Path,
    bin_name: Option<&str>,
) -> Result<(Value, Vec<u8>, Pruned)> {
    let src = &scene.source;
    let mut root = src.raw.clone();
    // What the source references, before its nodes are pointed at their copies (`prune`).
    let referenced = referenced_meshes(&mut root);
    let obj = root
        .as_object_mut()
        .ok_or_else(|| anyhow!("glTF root is not an object"))?;

    // 1. One buffer: the source buffers back to back, views rebased. Reserved for them and
    // what step 2 appends (each unwrapped vertex's attributes, typically under 64 bytes, and
    // its UV; 4 bytes an index), so it is not copied as it grows; unused capacity is never
    // touched.
    let appended: usize = (atlas.instances.iter())
        .map(|iu| iu.vertices.len() * 72 + iu.triangles.len() * 12)
        .sum();
    let mut data =
        Vec::with_capacity(src.buffers.iter().map(|b| b.len() + 3).sum::<usize>() + appended);
    crate::memory::advise(&mut data);
    let mut base = Vec::new();
    for b in &src.buffers {
        while data.len() % 4 != 0 {
            data.push(0);
        }
        base.push(data.len());
        data.extend_from_slice(b);
    }
    if let Some(Value::Array(views)) = obj.get_mut("bufferViews") {
        for v in views.iter_mut() {
            let b = v.get("buffer").and_then(Value::as_u64).unwrap_or(0) as usize;
            let off = v.get("byteOffset").and_then(Value::as_u64).unwrap_or(0) as usize;
            v["buffer"] = json!(0);
            v["byteOffset"] = json!(base.get(b).copied().unwrap_or(0) + off);
        }
    }
    let nviews = obj
        .get("bufferViews")
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    let naccessors = obj
        .get("accessors")
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    let mut bin = Bin {
        data,
        views: Vec::new(),
        accessors: Vec::new(),
        first_view: nviews,
        first_accessor: naccessors,
    };

    // 2. A mesh copy per baked node, primitives split per page.
    let doc = &src.document;
    let mut new_meshes: Vec<Value> = Vec::new();
    let nmeshes = obj
        .get("meshes")
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    // node -> (primitive index -> list of unwrapped instances)
    let mut by_node: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (k, iu) in atlas.instances.iter().enumerate() {
        by_node
            .entry(scene.instances[iu.instance].node)
            .or_default()
            .push(k);
    }
    let raw_meshes = obj.get("meshes").cloned().unwrap_or(Value::Array(vec![]));
    let mut node_pages: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
    let mut node_mesh: BTreeMap<usize, usize> = BTreeMap::new();
    for (&node, list) in &by_node {
        let mesh_idx = scene.instances[atlas.instances[list[0]].instance].mesh;
        let mesh = doc
            .meshes()
            .nth(mesh_idx)
            .ok_or_else(|| anyhow!("mesh {mesh_idx} vanished"))?;
        let mut mesh_json = raw_meshes.get(mesh_idx).cloned().unwrap_or(json!({}));
        let old_prims = mesh_json
            .get("primitives")
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default();
        let mut prims_out = Vec::new();
        let mut pages_used = Vec::new();
        for (pi, prim_json) in old_prims.iter().enumerate() {
            let Some(&k) = list
                .iter()
                .find(|&&k| scene.instances[atlas.instances[k].instance].primitive == pi)
            else {
                prims_out.push(prim_json.clone());
                continue;
            };
            let iu = &atlas.instances[k];
            let prim = mesh
                .primitives()
                .nth(pi)
                .ok_or_else(|| anyhow!("primitive {pi} vanished"))?;
            let mut pages: Vec<u32> = iu
                .triangles
                .iter()
                .map(|t| iu.vertices[t[0] as usize].page)
                .collect();
            pages.sort_unstable();
            pages.dedup();
            for page in pages {
                // Vertices of this page's triangles, renumbered densely.
                let mut remap = vec![u32::MAX; iu.vertices.len()];
                let mut order = Vec::new();
                let mut indices = Vec::new();
                for t in iu
                    .triangles
                    .iter()
                    .filter(|t| iu.vertices[t[0] as usize].page == page)
                {
                    for &v in t {
                        if remap[v as usize] == u32::MAX {
                            remap[v as usize] = order.len() as u32;
                            order.push(v);
                        }
                        indices.push(remap[v as usize]);
                    }
                }
                let xrefs: Vec<usize> = order
                    .iter()
                    .map(|&v| iu.vertices[v as usize].xref as usize)
                    .collect();
                let gather = |acc: &gltf::Accessor, bin: &mut Bin, what: &str| -> Result<usize> {
                    let raw = read_raw(acc, &src.buffers).map_err(|e| anyhow!("{what}: {e}"))?;
                    let size = acc.size();
                    let mut g = vec![0u8; size * xrefs.len()];
                    for (o, &x) in g.chunks_exact_mut(size).zip(&xrefs) {
                        o.copy_from_slice(&raw[x * size..(x + 1) * size]);
                    }
                    let view = bin.push_view(&g, size, xrefs.len(), true);
                    let dims = acc.dimensions().multiplicity();
                    let mut a = json!({
                        "bufferView": view,
                        "componentType": gl_enum(acc.data_type()),
                        "count": xrefs.len(),
                        "type": type_name(acc.dimensions()),
                    });
                    if acc.normalized() {
                        a["normalized"] = json!(true);
                    }
                    if acc.min().is_some() || acc.max().is_some() || what.ends_with("POSITION") {
                        let (lo, hi) = min_max(&g, acc.data_type(), dims);
                        a["min"] = lo;
                        a["max"] = hi;
                    }
                    Ok(bin.push_accessor(a))
                };
                let mut p = prim_json.clone();
                let mut attrs = Map::new();
                for (sem, acc) in prim.attributes() {
                    let name = sem.to_string();
                    if name == "TEXCOORD_1" {
                        continue;
                    }
                    let a = gather(
                        &acc,
                        &mut bin,
                        &format!("{} {name}", iu_name(scene, iu.instance)),
                    )?;
                    attrs.insert(name, json!(a));
                }
                let mut uv = Vec::with_capacity(order.len() * 8);
                let s = atlas.page_size as f32;
                for &v in &order {
                    let t = iu.vertices[v as usize].uv / s;
                    uv.extend_from_slice(&t.x.to_le_bytes());
                    uv.extend_from_slice(&t.y.to_le_bytes());
                }
                let view = bin.push_view(&uv, 8, order.len(), true);
                let uv_acc = bin.push_accessor(json!({
                    "bufferView": view, "componentType": 5126, "count": order.len(), "type": "VEC2",
                    "name": "lumel lightmap UV",
                }));
                attrs.insert("TEXCOORD_1".into(), json!(uv_acc));
                if !attrs.contains_key("TEXCOORD_0") {
                    attrs.insert("TEXCOORD_0".into(), json!(uv_acc));
                }
                p["attributes"] = Value::Object(attrs);
                if let Some(targets) = prim_json.get("targets").and_then(Value::as_array) {
                    let mut new_targets = Vec::new();
                    for (ti, t) in prim.morph_targets().enumerate() {
                        let mut m = Map::new();
                        for (name, acc) in [
                            ("POSITION", t.positions()),
                            ("NORMAL", t.normals()),
                            ("TANGENT", t.tangents()),
                        ] {
                            if let Some(acc) = acc {
                                m.insert(
                                    name.into(),
                                    json!(gather(
                                        &acc,
                                        &mut bin,
                                        &format!("morph target {ti} {name}")
                                    )?),
                                );
                            }
                        }
                        new_targets.push(Value::Object(m));
                    }
                    debug_assert_eq!(new_targets.len(), targets.len());
                    p["targets"] = Value::Array(new_targets);
                }
                let ib: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
                let view = bin.push_view(&ib, 4, indices.len(), false);
                p["indices"] = json!(bin.push_accessor(json!({
                    "bufferView": view, "componentType": 5125, "count": indices.len(), "type": "SCALAR",
                })));
                p["mode"] = json!(4);
                set_lumel_extra(&mut p, "lightmap", json!({"page": page}));
                prims_out.push(p);
                pages_used.push(page);
            }
        }
        mesh_json["primitives"] = Value::Array(prims_out);
        let name = mesh_json
            .get("name")
            .and_then(Value::as_str)
            .unwrap_or("mesh")
            .to_string();
        mesh_json["name"] = json!(format!("{name} (lightmapped, node {node})"));
        node_mesh.insert(node, nmeshes + new_meshes.len());
        new_meshes.push(mesh_json);
        pages_used.sort_unstable();
        pages_used.dedup();
        node_pages.insert(node, pages_used);
    }

    // 3. Point nodes at their copies and say which page they use.
    if let Some(Value::Array(nodes)) = obj.get_mut("nodes") {
        for (&n, &m) in &node_mesh {
            if let Some(node) = nodes.get_mut(n) {
                node["mesh"] = json!(m);
                let pages = &node_pages[&n];
                let mut lm = json!({"page": pages.first().copied().unwrap_or(0)});
                if pages.len() > 1 {
                    lm["pages"] = json!(pages);
                }
                set_lumel_extra(node, "lightmap", lm);
            }
        }
    }
    if !new_meshes.is_empty() {
        match obj.get_mut("meshes") {
            Some(Value::Array(m)) => m.extend(new_meshes),
            _ => {
                obj.insert("meshes".into(), Value::Array(new_meshes));
            }
        }
    }
    let Bin {
        mut data,
        views,
        accessors,
        ..
    } = bin;
    append(obj, "bufferViews", views);
    append(obj, "accessors", accessors);
    obj.insert("buffers".into(), json!([{"byteLength": data.len()}]));
    let pruned = prune(&mut root, &mut data, &referenced)?;
    let obj = root
        .as_object_mut()
        .ok_or_else(|| anyhow!("glTF root is not an object"))?;
    while data.len() % 4 != 0 {
        data.push(0);
    }
    let mut buffer = json!({"byteLength": data.len()});
    if let Some(name) = bin_name {
        buffer["uri"] = json!(name);
    }
    if data.is_empty() {
        obj.remove("buffers");
    } else {
        obj.insert("buffers".into(), json!([buffer]));
    }

    // 4. Images stay where they are: relative URIs now point back at the source folder.
    if let Some(Value::Array(images)) = obj.get_mut("images") {
        for img in images.iter_mut() {
            if let Some(uri) = img.get("uri").and_then(Value::as_str) {
                if uri.starts_with("data:") || uri.contains("://") {
                    continue;
                }
                let target = src.base_dir.join(uri.replace("%20", " "));
                if let Some(rel) = relative_uri(out_dir, &target) {
                    img["uri"] = json!(rel);
                }
            }
        }
    }
    let asset = obj.entry("asset").or_insert(json!({"version": "2.0"}));
    asset["generator"] = json!(format!("lumel {} (lightmaps)", env!("CARGO_PKG_VERSION")));
    Ok((root, data, pruned))
}

fn gl_enum(t: DataType) -> u32 {
    match t {
        DataType::I8 => 5120,
        DataType::U8 => 5121,
        DataType::I16 => 5122,
        DataType::U16 => 5123,
        DataType::U32 => 5125,
        DataType::F32 => 5126,
    }
}

fn type_name(d: gltf::accessor::Dimensions) -> &'static str {
    use gltf::accessor::Dimensions::*;
    match d {
        Scalar => "SCALAR",
        Vec2 => "VEC2",
        Vec3 => "VEC3",
        Vec4 => "VEC4",
        Mat2 => "MAT2",
        Mat3 => "MAT3",
        Mat4 => "MAT4",
    }
}

fn iu_name(scene: &Scene, i: usize) -> String {
    scene.instances[i].name.clone()
}

fn append(obj: &mut Map<String, Value>, key: &str, items: Vec<Value>) {
    if items.is_empty() {
        return;
    }
    match obj.get_mut(key) {
        Some(Value::Array(a)) => a.extend(items),
        _ => {
            obj.insert(key.into(), Value::Array(items));
        }
    }
}

/// Set `extras.lumel.<key>` on a JSON object, keeping whatever extras it already had.
fn set_lumel_extra(o: &mut Value, key: &str, v: Value) {
    if !o.get("extras").is_some_and(Value::is_object) {
        o["extras"] = json!({});
    }
    let extras = &mut o["extras"];
    if !extras.get("lumel").is_some_and(Value::is_object) {
        extras["lumel"] = json!({});
    }
    extras["lumel"][key] = v;
}

/// Encode as `.gltf` JSON text or `.glb` bytes.
pub fn encode(root: &Value, bin: &[u8], glb: bool) -> Result<Vec<u8>> {
    if !glb {
        return Ok(serde_json::to_vec_pretty(root)?);
    }
    let json = serde_json::to_vec(root)?;
    let mut json_padded = json;
    while json_padded.len() % 4 != 0 {
        json_padded.push(b' ');
    }
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: std::borrow::Cow::Owned(json_padded),
        bin: if bin.is_empty() {
            None
        } else {
            Some(std::borrow::Cow::Borrowed(bin))
        },
    };
    glb.to_vec().map_err(|e| anyhow!("cannot encode GLB: {e}"))
}
