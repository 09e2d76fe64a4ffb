//! The unwrap cache: `STEM.unwrap.bin` beside the outputs, keyed by everything the unwrap reads
//! (baked geometry, per-node densities, density, page size, padding, kept UVs, lumel version),
//! so a lights- or samples-only change skips xatlas — as Godot commits its unwrap caches.
//!
//! Format (little-endian): magic `LUMELUV2`, 64-byte hex key, page_size, pages, texel_density,
//! instances with shared charts, instance count, then per instance: index, vertex count,
//! (xref, page, u, v) per vertex, triangle count, (a, b, c, face) per triangle.

use super::{Atlas, InstanceUv, UnwrapOptions, UvVertex};
use crate::scene::Scene;
use glam::Vec2;
use sha2::Digest;
use xxhash_rust::xxh3::xxh3_128;

const MAGIC: &[u8; 8] = b"LUMELUV2";

/// The key of an unwrap: changes whenever anything the unwrap reads changes.
pub fn key(scene: &Scene, opts: &UnwrapOptions) -> String {
    let mut h = sha2::Sha256::new();
    h.update(MAGIC);
    h.update(crate::VERSION.as_bytes());
    h.update(opts.texel_density.to_le_bytes());
    h.update(opts.page_size.to_le_bytes());
    h.update(opts.padding.to_le_bytes());
    h.update([opts.keep_uvs as u8]);
    // The unwrap's own policy: a build that packs or groups differently must not take an old
    // cache (version strings only change at releases).
    for v in super::POLICY {
        h.update(v.to_le_bytes());
    }
    for (i, inst) in scene.instances.iter().enumerate() {
        h.update((i as u64).to_le_bytes());
        h.update([inst.bake as u8]);
        if !inst.bake {
            continue;
        }
        h.update(inst.texel_density.unwrap_or(0.0).to_le_bytes());
        // The geometry through XXH3-128 first (≈ 6 GB/s a core against sha256's ≈ 1): the key
        // detects change, it guards against no adversary.
        let mut digest = |bytes: &[u8]| h.update(xxh3_128(bytes).to_le_bytes());
        digest(bytemuck::cast_slice(&inst.positions));
        digest(bytemuck::cast_slice(&inst.normals));
        digest(bytemuck::cast_slice(&inst.triangles));
        if opts.keep_uvs
            && let Some(uv) = &inst.uv1
        {
            digest(bytemuck::cast_slice(uv));
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

pub fn encode(atlas: &Atlas, key: &str) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(key.as_bytes());
    let u = |out: &mut Vec<u8>, v: u32| out.extend_from_slice(&v.to_le_bytes());
    u(&mut out, atlas.page_size);
    u(&mut out, atlas.pages);
    out.extend_from_slice(&atlas.texel_density.to_le_bytes());
    u(&mut out, atlas.shared_charts);
    u(&mut out, atlas.instances.len() as u32);
    for iu in &atlas.instances {
        u(&mut out, iu.instance as u32);
        u(&mut out, iu.vertices.len() as u32);
        for v in &iu.vertices {
            u(&mut out, v.xref);
            u(&mut out, v.page);
            out.extend_from_slice(&v.uv.x.to_le_bytes());
            out.extend_from_slice(&v.uv.y.to_le_bytes());
        }
        u(&mut out, iu.triangles.len() as u32);
        for (t, f) in iu.triangles.iter().zip(&iu.faces) {
            for k in t {
                u(&mut out, *k);
            }
            u(&mut out, *f);
        }
    }
    out
}

/// The cached atlas, if `bytes` holds one for `key` that is consistent with `scene`.
pub fn decode(bytes: &[u8], key: &str, scene: &Scene) -> Option<Atlas> {
    let mut r = Reader { b: bytes, at: 0 };
    if r.take(8)? != MAGIC || r.take(64)? != key.as_bytes() {
        return None;
    }
    let page_size = r.u32()?;
    let pages = r.u32()?;
    let texel_density = f32::from_bits(r.u32()?);
    let shared_charts = r.u32()?;
    let n = r.u32()? as usize;
    let mut instances = Vec::with_capacity(n.min(scene.instances.len()));
    for _ in 0..n {
        let instance = r.u32()? as usize;
        let inst = scene.instances.get(instance)?;
        let nv = r.u32()? as usize;
        let mut vertices = Vec::with_capacity(nv.min(bytes.len() / 16));
        for _ in 0..nv {
            let v = UvVertex {
                xref: r.u32()?,
                page: r.u32()?,
                uv: Vec2::new(f32::from_bits(r.u32()?), f32::from_bits(r.u32()?)),
            };
            // xatlas marks the vertices of a chart it could not place with page u32::MAX; the
            // unwrap keeps them (unreferenced), so the cache must too.
            let placed = v.page < pages.max(1) && (v.xref as usize) < inst.positions.len();
            if !placed && v.page != u32::MAX {
                return None;
            }
            vertices.push(v);
        }
        let nt = r.u32()? as usize;
        let mut triangles = Vec::with_capacity(nt.min(bytes.len() / 16));
        let mut faces = Vec::with_capacity(nt.min(bytes.len() / 16));
        for _ in 0..nt {
            let t = [r.u32()?, r.u32()?, r.u32()?];
            let f = r.u32()?;
            if t.iter().any(|&k| k as usize >= nv) || f as usize >= inst.triangles.len() {
                return None;
            }
            // A kept triangle lies on one placed page.
            let page = vertices[t[0] as usize].page;
            if page >= pages || t.iter().any(|&k| vertices[k as usize].page != page) {
                return None;
            }
            triangles.push(t);
            faces.push(f);
        }
        instances.push(InstanceUv {
            instance,
            vertices,
            triangles,
            faces,
        });
    }
    (r.at == bytes.len()).then_some(Atlas {
        page_size,
        pages,
        instances,
        texel_density,
        shared_charts,
    })
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
}
