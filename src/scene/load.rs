//! glTF 2.0 → [`Scene`]: node transforms, primitives (triangles, strips, fans), normals,
//! materials, `KHR_lights_punctual` lights and every `extras.lumel` parameter.
//!
//! Bad input is an error naming the file and the mesh/primitive/attribute at fault; things that
//! do not stop a bake (missing images, extensions the bake does not need, points and lines) are
//! warnings carried into the report.

use super::accessor;
use super::extras::{self, bool_of, f32_of, rgb_of};
use super::{Material, MeshInstance, Scene};
use crate::lights::{Falloff, Light, LightKind};
use anyhow::{Context, Result, anyhow, bail};
use glam::{DMat4, DVec3, Mat3, Vec2, Vec3};
use gltf::json::validation::Validate;
use rayon::prelude::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The parsed source file, kept for the re-export.
#[derive(Debug)]
pub struct Source {
    pub document: gltf::Document,
    pub buffers: Vec<Vec<u8>>,
    /// The raw JSON (extras are read from here).
    pub raw: Value,
    pub is_glb: bool,
    pub base_dir: PathBuf,
}

/// Extensions that change geometry in ways the baker cannot read: these stop a bake.
const GEOMETRY_EXTENSIONS: &[&str] = &[
    "KHR_draco_mesh_compression",
    "EXT_meshopt_compression",
    "KHR_mesh_quantization",
];

pub fn load(path: &Path) -> Result<Scene> {
    load_from(path, &read(path)?)
}

/// A level file's bytes, for [`load_from`].
pub fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{}: cannot read file", path.display()))
}

/// [`load`] from the file's bytes, already read (the pipeline hashes the same bytes).
pub fn load_from(path: &Path, bytes: &[u8]) -> Result<Scene> {
    load_bytes(path, bytes).map_err(|e| anyhow!("{}: {e:#}", path.display()))
}

fn load_bytes(path: &Path, bytes: &[u8]) -> Result<Scene> {
    let is_glb = bytes.starts_with(b"glTF");
    let invalid = |e: &dyn std::fmt::Display| anyhow!("not a valid glTF 2.0 file: {e}");
    // The GLB's chunks are borrowed from `bytes`, and the BIN chunk copied once, into the
    // buffer the scene keeps (gltf's own `Gltf::from_slice` copies it, and its blob was then
    // cloned: two copies of a level's geometry to fault in and fill).
    let glb = is_glb
        .then(|| gltf::binary::Glb::from_slice(bytes))
        .transpose()
        .map_err(|e| invalid(&e))?;
    let json = glb.as_ref().map_or(bytes, |g| &g.json);
    let document = gltf::Document::from_json_without_validation(
        gltf::json::deserialize::from_slice(json).map_err(|e| invalid(&e))?,
    );
    let raw: Value = serde_json::from_slice(json)?;
    let bin = glb.as_ref().and_then(|g| g.bin.as_deref());
    let mut warnings = Vec::new();

    // Validate, tolerating required extensions the bake does not need (they change shading,
    // not geometry): a strict loader would refuse truck_town for EXT_texture_webp.
    let root = document.as_json();
    let mut errors = Vec::new();
    // gltf-json's own primitive check indexes `accessors[POSITION]` unchecked (found by
    // tests/fuzz.rs): refuse an out-of-range attribute or index accessor before it runs.
    for (mi, m) in root.meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            let refs = p
                .attributes
                .iter()
                .map(|(k, v)| {
                    let name = match k {
                        gltf::json::validation::Checked::Valid(s) => s.to_string(),
                        _ => "an attribute".to_string(),
                    };
                    (name, v.value())
                })
                .chain(p.indices.iter().map(|i| ("indices".to_string(), i.value())));
            for (what, i) in refs {
                if i >= root.accessors.len() {
                    bail!(
                        "mesh {mi} primitive {pi}: {what} names accessor {i}, but the file has {}",
                        root.accessors.len()
                    );
                }
            }
        }
    }
    root.validate(root, gltf::json::Path::new, &mut |p, e| {
        let p = p().to_string();
        // Texture and image references only matter to shading: a broken one (EXT_texture_webp
        // moves `source` into its extension) is a warning, not a reason to refuse the level.
        if p.starts_with("textures") || p.starts_with("images") {
            warnings.push(format!(
                "{p}: {e} (textures are not needed for baking; ignored)"
            ));
        } else if !p.starts_with("extensionsRequired") {
            errors.push(format!("{p}: {e}"));
        }
    });
    if !errors.is_empty() {
        let n = errors.len();
        errors.truncate(5);
        bail!("invalid glTF ({n} problems): {}", errors.join("; "));
    }
    for ext in &root.extensions_required {
        if GEOMETRY_EXTENSIONS.contains(&ext.as_str()) {
            bail!("required extension {ext} compresses geometry and is not supported");
        }
        if !gltf::json::extensions::ENABLED_EXTENSIONS.contains(&ext.as_str()) {
            warnings.push(format!(
                "required extension {ext} is not needed for baking and was ignored"
            ));
        }
    }

    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let buffers = load_buffers(&document, &base_dir, bin.map(<[u8]>::to_vec))?;
    for img in document.images() {
        if let gltf::image::Source::Uri { uri, .. } = img.source()
            && !uri.starts_with("data:")
            && !base_dir.join(uri_path(uri)).exists()
        {
            warnings.push(format!(
                "image {} ('{uri}') is missing; the bake does not need it",
                img.index()
            ));
        }
    }

    let doc = &document;
    let materials = load_materials(doc, &raw, &mut warnings)?;
    let default_material = materials.len() as u32 - 1;

    let scene = doc
        .default_scene()
        .or_else(|| doc.scenes().next())
        .ok_or_else(|| anyhow!("the file has no scene"))?;
    let scene_raw = raw.get("scenes").and_then(|s| s.get(scene.index()));
    let mut ambient = None;
    let mut texel_density = None;
    if let Some(m) = extras::lumel(scene_raw) {
        let what = format!("scene {}", scene.index());
        extras::check_keys(m, &["ambient", "texel_density"], &what, &mut warnings);
        if let Some(v) = m.get("ambient") {
            ambient = Some(rgb_of(v, &what, "ambient")?);
        }
        if let Some(v) = m.get("texel_density") {
            texel_density = Some(positive(
                f32_of(v, &what, "texel_density")?,
                &what,
                "texel_density",
            )?);
        }
    }

    let mut ctx = Walk {
        doc,
        raw: &raw,
        buffers: &buffers,
        instances: Vec::new(),
        world_positions: Vec::new(),
        lights: Vec::new(),
        light_positions: Vec::new(),
        warnings: &mut warnings,
        default_material,
    };
    for node in scene.nodes() {
        ctx.node(&node, DMat4::IDENTITY, Inherit::default(), 0)?;
    }
    let mut instances = ctx.instances;
    let mut lights = ctx.lights;

    // Work relative to the centre of the geometry, computed in f64: a level placed 100 km from
    // its file's origin keeps the precision it has at the origin (f32 spacing at 1e5 m is 8 mm),
    // and bakes bit-identically to the same level at the origin.
    // Over the vertices triangles use: an unused vertex at 1e38 must not move the origin.
    // (Minima and maxima are exact, so the parallel split does not change them.)
    let none = || (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    let (wlo, whi) = (instances.iter().zip(&ctx.world_positions))
        .map(|(inst, world)| {
            (inst.triangles.par_iter())
                .fold(none, |(mut lo, mut hi), t| {
                    for p in t.iter().filter_map(|&k| world.get(k as usize)) {
                        (lo, hi) = (lo.min(*p), hi.max(*p));
                    }
                    (lo, hi)
                })
                .reduce(none, |(l0, h0), (l1, h1)| (l0.min(l1), h0.max(h1)))
        })
        .fold(none(), |(l0, h0), (l1, h1)| (l0.min(l1), h0.max(h1)));
    let origin = if wlo.is_finite() && whi.is_finite() {
        (wlo + whi) * 0.5
    } else {
        DVec3::ZERO
    };
    for (inst, world) in instances.iter_mut().zip(&ctx.world_positions) {
        inst.positions = world.par_iter().map(|p| (*p - origin).as_vec3()).collect();
    }
    for (l, p) in lights.iter_mut().zip(&ctx.light_positions) {
        l.position = (*p - origin).as_vec3();
    }

    // Bounds over everything, then drop triangles below f32 resolution at this scale.
    let none = || (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    let (mut lo, mut hi) = (instances.iter())
        .map(|inst| {
            (inst.triangles.par_iter())
                .fold(none, |(mut lo, mut hi), t| {
                    for &i in t {
                        let p = inst.positions[i as usize];
                        (lo, hi) = (lo.min(p), hi.max(p));
                    }
                    (lo, hi)
                })
                .reduce(none, |(l0, h0), (l1, h1)| (l0.min(l1), h0.max(h1)))
        })
        .fold(none(), |(l0, h0), (l1, h1)| (l0.min(l1), h0.max(h1)));
    if !lo.is_finite() {
        lo = Vec3::ZERO;
        hi = Vec3::ZERO;
    }
    let diag = (hi - lo).length().max(f32::MIN_POSITIVE);
    let mut dropped = 0;
    for inst in &mut instances {
        let before = inst.triangles.len();
        let pos = &inst.positions;
        inst.triangles.retain(|t| {
            !is_degenerate(
                pos[t[0] as usize],
                pos[t[1] as usize],
                pos[t[2] as usize],
                diag,
            )
        });
        dropped += before - inst.triangles.len();
        fix_normals(inst, &mut warnings);
    }
    if dropped > 0 {
        warnings.push(format!(
            "{dropped} degenerate triangles (zero area or thinner than 1e-7 of the scene's size) were dropped"
        ));
    }
    instances.retain(|i| !i.triangles.is_empty());

    Ok(Scene {
        path: path.to_path_buf(),
        instances,
        materials,
        lights,
        ambient,
        texel_density,
        origin,
        bounds_min: lo,
        bounds_max: hi,
        degenerate_dropped: dropped,
        warnings,
        source: Source {
            document,
            buffers,
            raw,
            is_glb,
            base_dir,
        },
    })
}

fn positive(v: f32, what: &str, key: &str) -> Result<f32> {
    if v > 0.0 {
        Ok(v)
    } else {
        bail!("{what}: extras.lumel.{key} must be positive, got {v}")
    }
}

fn uri_path(uri: &str) -> String {
    // Percent-decoding of the common case (spaces); full URIs are rare in levels.
    uri.replace("%20", " ")
}

fn load_buffers(
    doc: &gltf::Document,
    base: &Path,
    mut blob: Option<Vec<u8>>,
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for b in doc.buffers() {
        let data = match b.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or_else(|| {
                anyhow!(
                    "buffer {} refers to a GLB BIN chunk that is absent",
                    b.index()
                )
            })?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                let comma = uri
                    .find(',')
                    .ok_or_else(|| anyhow!("buffer {}: malformed data URI", b.index()))?;
                if !uri[..comma].ends_with(";base64") {
                    bail!("buffer {}: only base64 data URIs are supported", b.index());
                }
                decode_base64(&uri[comma + 1..])
                    .ok_or_else(|| anyhow!("buffer {}: data URI is not valid base64", b.index()))?
            }
            gltf::buffer::Source::Uri(uri) => {
                let p = base.join(uri_path(uri));
                std::fs::read(&p).with_context(|| {
                    format!("buffer {}: cannot read '{}'", b.index(), p.display())
                })?
            }
        };
        if data.len() < b.length() {
            bail!(
                "buffer {} has {} bytes but declares byteLength {}",
                b.index(),
                data.len(),
                b.length()
            );
        }
        out.push(data);
    }
    Ok(out)
}

fn decode_base64(s: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let mut acc = 0u32;
    let mut bits = 0;
    for c in s.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => break,
            b'\r' | b'\n' | b' ' => continue,
            _ => return None,
        } as u32;
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Some(out)
}

fn load_materials(
    doc: &gltf::Document,
    raw: &Value,
    warnings: &mut Vec<String>,
) -> Result<Vec<Material>> {
    let mut out = Vec::new();
    for m in doc.materials() {
        let Some(i) = m.index() else { continue };
        let what = format!("material {i} ({})", m.name().unwrap_or("unnamed"));
        let mut mat = Material::default();
        let e = m.emissive_factor();
        mat.emissive = Vec3::from(e);
        let mraw = raw.get("materials").and_then(|a| a.get(i));
        if let Some(x) = extras::lumel(mraw) {
            extras::check_keys(x, &["ka", "kd"], &what, warnings);
            if let Some(v) = x.get("ka") {
                mat.ka = rgb_of(v, &what, "ka")?;
            }
            if let Some(v) = x.get("kd") {
                mat.kd = rgb_of(v, &what, "kd")?;
            }
        }
        out.push(mat);
    }
    out.push(Material::default());
    Ok(out)
}

#[derive(Clone, Copy)]
struct Inherit {
    bake: bool,
    cast_shadows: bool,
    texel_density: Option<f32>,
}

impl Default for Inherit {
    fn default() -> Self {
        Inherit {
            bake: true,
            cast_shadows: true,
            texel_density: None,
        }
    }
}

struct Walk<'a> {
    doc: &'a gltf::Document,
    raw: &'a Value,
    buffers: &'a [Vec<u8>],
    instances: Vec<MeshInstance>,
    /// World positions in f64, per instance, until the scene's origin is known.
    world_positions: Vec<Vec<DVec3>>,
    lights: Vec<Light>,
    light_positions: Vec<DVec3>,
    warnings: &'a mut Vec<String>,
    default_material: u32,
}

impl Walk<'_> {
    fn node(
        &mut self,
        node: &gltf::Node,
        parent: DMat4,
        inherit: Inherit,
        depth: usize,
    ) -> Result<()> {
        if depth > 256 {
            bail!(
                "node {}: hierarchy deeper than 256 (a cycle?)",
                node.index()
            );
        }
        let nraw = self.raw.get("nodes").and_then(|n| n.get(node.index()));
        let local = local_transform_f64(nraw).unwrap_or_else(|| {
            DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)))
        });
        let world = parent * local;
        let what = format!(
            "node {} ({})",
            node.index(),
            node.name().unwrap_or("unnamed")
        );
        if !world.is_finite() {
            bail!("{what}: transform is not finite");
        }
        let mut inh = inherit;
        if let Some(x) = extras::lumel(nraw) {
            extras::check_keys(
                x,
                &["bake", "cast_shadows", "texel_density"],
                &what,
                self.warnings,
            );
            if let Some(v) = x.get("bake") {
                inh.bake = bool_of(v, &what, "bake")?;
            }
            if let Some(v) = x.get("cast_shadows") {
                inh.cast_shadows = bool_of(v, &what, "cast_shadows")?;
            }
            if let Some(v) = x.get("texel_density") {
                inh.texel_density = Some(positive(
                    f32_of(v, &what, "texel_density")?,
                    &what,
                    "texel_density",
                )?);
            }
        }
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                self.primitive(node, &mesh, &prim, world, inh)?;
            }
        }
        if let Some(light) = node.light() {
            let lraw = self
                .raw
                .pointer("/extensions/KHR_lights_punctual/lights")
                .and_then(|l| l.get(light.index()))
                .ok_or_else(|| anyhow!("{what}: light {} does not exist", light.index()))?;
            let position = world.transform_point3(DVec3::ZERO);
            let direction = world
                .transform_vector3(DVec3::NEG_Z)
                .as_vec3()
                .normalize_or(Vec3::NEG_Z);
            let lname = format!(
                "light {} ({})",
                light.index(),
                light.name().unwrap_or("unnamed")
            );
            self.lights.push(parse_light(
                lraw,
                &lname,
                position.as_vec3(),
                direction,
                self.warnings,
            )?);
            self.light_positions.push(position);
        }
        for child in node.children() {
            self.node(&child, world, inh, depth + 1)?;
        }
        Ok(())
    }

    fn primitive(
        &mut self,
        node: &gltf::Node,
        mesh: &gltf::Mesh,
        prim: &gltf::Primitive,
        world: DMat4,
        inh: Inherit,
    ) -> Result<()> {
        use gltf::mesh::Mode;
        let what = format!(
            "mesh {} ({}) primitive {}",
            mesh.index(),
            mesh.name().unwrap_or("unnamed"),
            prim.index()
        );
        let mode = prim.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            self.warnings.push(format!(
                "{what}: mode {mode:?} has no surface to bake; skipped"
            ));
            return Ok(());
        }
        let pos_acc = prim
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| anyhow!("{what}: has no POSITION"))?;
        let (p, dims) = accessor::read_f32(&pos_acc, self.buffers)
            .map_err(|e| anyhow!("{what}: POSITION: {e}"))?;
        if dims != 3 {
            bail!("{what}: POSITION is not VEC3");
        }
        let bad = p.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            bail!("{what}: POSITION has {bad} non-finite values");
        }
        let n_verts = p.len() / 3;
        let indices: Vec<u32> = match prim.indices() {
            Some(acc) => accessor::read_u32(&acc, self.buffers)
                .map_err(|e| anyhow!("{what}: indices: {e}"))?,
            None => (0..n_verts as u32).collect(),
        };
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n_verts) {
            bail!("{what}: index {bad} is past the end of POSITION ({n_verts} vertices)");
        }
        let mut tris: Vec<[u32; 3]> = match mode {
            Mode::Triangles => indices
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            Mode::TriangleStrip => (0..indices.len().saturating_sub(2))
                .map(|i| {
                    if i % 2 == 0 {
                        [indices[i], indices[i + 1], indices[i + 2]]
                    } else {
                        [indices[i + 1], indices[i], indices[i + 2]]
                    }
                })
                .collect(),
            _ => (1..indices.len().saturating_sub(1))
                .map(|i| [indices[0], indices[i], indices[i + 1]])
                .collect(),
        };
        let m3 = Mat3::from_mat4(world.as_mat4());
        if m3.determinant() < 0.0 {
            // A mirroring transform turns counter-clockwise faces clockwise.
            for t in &mut tris {
                t.swap(1, 2);
            }
        }
        let world_positions: Vec<DVec3> = p
            .par_chunks_exact(3)
            .map(|c| world.transform_point3(DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)))
            .collect();
        // Rebased onto the scene's origin once every instance is known (see `load_bytes`).
        let positions: Vec<Vec3> = Vec::new();
        let normal_m = m3.inverse().transpose();
        let normals: Vec<Vec3> = match prim.get(&gltf::Semantic::Normals) {
            Some(acc) => {
                let (n, d) = accessor::read_f32(&acc, self.buffers)
                    .map_err(|e| anyhow!("{what}: NORMAL: {e}"))?;
                if d != 3 || n.len() != p.len() {
                    bail!(
                        "{what}: NORMAL does not match POSITION ({} vs {} values)",
                        n.len(),
                        p.len()
                    );
                }
                // Non-finite or zero normals are repaired later (fix_normals), not rejected.
                n.par_chunks_exact(3)
                    .map(|c| normal_m * Vec3::new(c[0], c[1], c[2]))
                    .collect()
            }
            None => Vec::new(),
        };
        let uv1 = match prim.get(&gltf::Semantic::TexCoords(1)) {
            Some(acc) => {
                let (uv, d) = accessor::read_f32(&acc, self.buffers)
                    .map_err(|e| anyhow!("{what}: TEXCOORD_1: {e}"))?;
                if d != 2 || uv.len() / 2 != n_verts {
                    bail!("{what}: TEXCOORD_1 does not match POSITION");
                }
                if uv.iter().any(|v| !v.is_finite()) {
                    bail!("{what}: TEXCOORD_1 has non-finite values");
                }
                Some(uv.chunks_exact(2).map(|c| Vec2::new(c[0], c[1])).collect())
            }
            None => None,
        };
        let material = prim
            .material()
            .index()
            .map(|i| i as u32)
            .unwrap_or(self.default_material);
        let _ = self.doc;
        self.instances.push(MeshInstance {
            node: node.index(),
            mesh: mesh.index(),
            primitive: prim.index(),
            name: format!(
                "node {} ({}) {what}",
                node.index(),
                node.name().unwrap_or("unnamed")
            ),
            positions,
            normals,
            triangles: tris,
            uv1,
            material,
            bake: inh.bake,
            cast_shadows: inh.cast_shadows,
            texel_density: inh.texel_density,
        });
        self.world_positions.push(world_positions);
        Ok(())
    }
}

/// A node's local transform read from the file's JSON in f64 (the gltf crate parses them as
/// f32, which rounds a translation of 1e5 m to 8 mm). `None` if the JSON is not as expected.
fn local_transform_f64(node: Option<&Value>) -> Option<DMat4> {
    let node = node?;
    let nums = |key: &str, n: usize| -> Option<Option<Vec<f64>>> {
        match node.get(key) {
            None => Some(None),
            Some(Value::Array(a)) if a.len() == n => a
                .iter()
                .map(Value::as_f64)
                .collect::<Option<Vec<f64>>>()
                .map(Some),
            Some(_) => None,
        }
    };
    if let Some(m) = nums("matrix", 16)? {
        let mut a = [0.0; 16];
        a.copy_from_slice(&m);
        return Some(DMat4::from_cols_array(&a));
    }
    let t = nums("translation", 3)?.unwrap_or(vec![0.0; 3]);
    let r = nums("rotation", 4)?.unwrap_or(vec![0.0, 0.0, 0.0, 1.0]);
    let s = nums("scale", 3)?.unwrap_or(vec![1.0; 3]);
    let q = glam::DQuat::from_xyzw(r[0], r[1], r[2], r[3]);
    // glTF requires unit quaternions; normalise what a writer rounded.
    let q = if q.length() > 0.0 {
        q.normalize()
    } else {
        glam::DQuat::IDENTITY
    };
    Some(DMat4::from_scale_rotation_translation(
        DVec3::new(s[0], s[1], s[2]),
        q,
        DVec3::new(t[0], t[1], t[2]),
    ))
}

/// Zero area, or so thin that its height is below f32 resolution at the scene's scale.
pub fn is_degenerate(a: Vec3, b: Vec3, c: Vec3, diag: f32) -> bool {
    let cross = (b - a).cross(c - a);
    let twice_area = cross.length();
    let longest = (b - a).length().max((c - b).length()).max((a - c).length());
    if twice_area.is_nan() || twice_area <= 0.0 || longest <= 0.0 {
        return true;
    }
    twice_area / longest < 1e-7 * diag
}

/// Gouraud's rule where normals are missing (normalised average of the unit normals of the faces
/// around each vertex), and repair of zero, non-finite or non-unit normals.
fn fix_normals(inst: &mut MeshInstance, warnings: &mut Vec<String>) {
    let n = inst.positions.len();
    let unusable = |v: Vec3| {
        let len = v.length();
        !len.is_finite() || len < 1e-12
    };
    if !inst.normals.is_empty() && !inst.normals.iter().any(|&v| unusable(v)) {
        // Every normal usable (nearly every asset): no face averages needed.
        for v in &mut inst.normals {
            *v /= v.length();
        }
        return;
    }
    let mut gouraud = vec![Vec3::ZERO; n];
    for t in &inst.triangles {
        let [a, b, c] = t.map(|i| inst.positions[i as usize]);
        let f = (b - a).cross(c - a).normalize_or_zero();
        for &i in t {
            gouraud[i as usize] += f;
        }
    }
    let face_avg = |i: usize| gouraud[i].normalize_or(Vec3::Y);
    if inst.normals.is_empty() {
        inst.normals = (0..n).map(face_avg).collect();
        return;
    }
    let (mut repaired, mut renormalised) = (0, 0);
    for i in 0..n {
        let v = inst.normals[i];
        let len = v.length();
        if !len.is_finite() || len < 1e-12 {
            inst.normals[i] = face_avg(i);
            repaired += 1;
        } else {
            if (len - 1.0).abs() > 1e-3 {
                renormalised += 1;
            }
            inst.normals[i] = v / len;
        }
    }
    // A transform's scale alone makes normals non-unit: only count what the file got wrong.
    if repaired > 0 {
        warnings.push(format!(
            "{}: {repaired} zero-length or non-finite normals replaced by face averages",
            inst.name
        ));
    }
    let _ = renormalised;
}

/// One KHR_lights_punctual light object (glTF or `--lights` sidecar) plus its placement.
pub fn parse_light(
    v: &Value,
    what: &str,
    position: Vec3,
    direction: Vec3,
    warnings: &mut Vec<String>,
) -> Result<Light> {
    let kind = match v.get("type").and_then(Value::as_str) {
        Some("point") => LightKind::Point,
        Some("spot") => LightKind::Spot,
        Some("directional") => LightKind::Directional,
        other => bail!("{what}: type must be point, spot or directional, got {other:?}"),
    };
    let num = |key: &str| -> Result<Option<f32>> {
        match v.get(key) {
            None => Ok(None),
            Some(x) => match x.as_f64() {
                Some(f) if f.is_finite() => Ok(Some(f as f32)),
                _ => bail!("{what}: {key} must be a finite number, got {x}"),
            },
        }
    };
    let color = match v.get("color") {
        Some(c) => Vec3::from(extras::vec3_of(c, what, "color")?),
        None => Vec3::ONE,
    };
    let intensity = num("intensity")?.unwrap_or(1.0);
    if intensity < 0.0 || color.min_element() < 0.0 {
        bail!("{what}: negative colour or intensity");
    }
    let range = num("range")?;
    if let Some(r) = range
        && r <= 0.0
    {
        bail!("{what}: range must be positive, got {r}");
    }
    let (mut inner, mut outer) = (0.0, std::f32::consts::FRAC_PI_4);
    if let Some(s) = v.get("spot") {
        if let Some(x) = s.get("innerConeAngle").and_then(Value::as_f64) {
            inner = x as f32;
        }
        if let Some(x) = s.get("outerConeAngle").and_then(Value::as_f64) {
            outer = x as f32;
        }
        if !(0.0..=std::f32::consts::FRAC_PI_2).contains(&outer) || inner < 0.0 || inner > outer {
            bail!("{what}: spot cone needs 0 ≤ inner ≤ outer ≤ π/2, got {inner}, {outer}");
        }
    }
    let mut falloff = Falloff::Physical;
    let mut radius = 0.0;
    let mut cast_shadows = true;
    if let Some(x) = extras::lumel(Some(v)) {
        extras::check_keys(
            x,
            &["attenuation", "radius", "cast_shadows"],
            what,
            warnings,
        );
        if let Some(a) = x.get("attenuation") {
            let c = extras::vec3_of(a, what, "extras.lumel.attenuation")?;
            if c.iter().any(|x| *x < 0.0) || c.iter().all(|x| *x == 0.0) {
                bail!(
                    "{what}: extras.lumel.attenuation [c1, c2, c3] must be non-negative and not all zero"
                );
            }
            falloff = Falloff::Polynomial(c);
        }
        if let Some(r) = x.get("radius") {
            radius = f32_of(r, what, "radius")?;
            if radius < 0.0 {
                bail!("{what}: extras.lumel.radius must not be negative");
            }
        }
        if let Some(c) = x.get("cast_shadows") {
            cast_shadows = bool_of(c, what, "cast_shadows")?;
        }
    }
    if kind == LightKind::Directional {
        if radius > 0.0 {
            warnings.push(format!(
                "{what}: radius has no meaning for a directional light; ignored"
            ));
            radius = 0.0;
        }
        if matches!(falloff, Falloff::Polynomial(_)) {
            warnings.push(format!(
                "{what}: a directional light does not attenuate; attenuation ignored"
            ));
            falloff = Falloff::Physical;
        }
    }
    Ok(Light {
        name: v
            .get("name")
            .and_then(Value::as_str)
            .map(str::to_owned)
            .unwrap_or_else(|| what.to_owned()),
        kind,
        position,
        direction,
        color,
        intensity,
        range,
        inner_cone: inner,
        outer_cone: outer,
        falloff,
        radius,
        cast_shadows,
    })
}

#[cfg(test)]
mod load_test {
    use super::*;

    #[test]
    fn base64_round_trip() {
        assert_eq!(decode_base64("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(decode_base64("AAEC").unwrap(), vec![0, 1, 2]);
        assert!(decode_base64("a$b").is_none());
    }

    #[test]
    fn degenerate_rules() {
        let d = 10.0;
        let a = Vec3::ZERO;
        assert!(is_degenerate(a, a, Vec3::X, d));
        assert!(is_degenerate(a, Vec3::X, Vec3::X * 2.0, d));
        assert!(is_degenerate(a, Vec3::X, Vec3::new(0.5, 1e-9, 0.0), d));
        assert!(!is_degenerate(a, Vec3::X, Vec3::Y, d));
        assert!(is_degenerate(a, Vec3::X, Vec3::new(f32::NAN, 0.0, 0.0), d));
    }
}
