//! Lightmap UVs: xatlas charts packed into pages of `page_size`², one set of charts per mesh
//! instance (instances are lit differently, so they never share texels) — or, with
//! `--keep-uvs`, the asset's own TEXCOORD_1 on a single page.
//!
//! UVs here are in texels of their page: x to the right, y down from the first scan line, the
//! centre of texel (i, j) at (i + ½, j + ½) — glTF's convention once divided by the page size.

pub mod cache;
mod instanced;
mod xatlas_shim;

use crate::scene::Scene;
use anyhow::{Result, bail};
use glam::Vec2;

/// One vertex of an unwrapped instance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvVertex {
    /// Index of the source vertex (into `MeshInstance::positions`).
    pub xref: u32,
    pub page: u32,
    /// Texel coordinates on `page`.
    pub uv: Vec2,
}

/// The unwrap of one baked instance: vertices split where chart seams cut the mesh.
#[derive(Clone, Debug)]
pub struct InstanceUv {
    pub instance: usize,
    pub vertices: Vec<UvVertex>,
    pub triangles: Vec<[u32; 3]>,
    /// For each of `triangles`, its index in `MeshInstance::triangles` (xatlas keeps face
    /// order; triangles it could not place are left out, so the two can differ).
    pub faces: Vec<u32>,
}

#[derive(Clone, Debug)]
pub struct Atlas {
    pub page_size: u32,
    pub pages: u32,
    pub instances: Vec<InstanceUv>,
    /// Texels per metre actually used for the packing.
    pub texel_density: f32,
    /// Instances whose charts are one shared layout's, moved (`instanced.rs`).
    pub shared_charts: u32,
}

pub struct UnwrapOptions {
    pub texel_density: f32,
    pub page_size: u32,
    pub padding: u32,
    pub keep_uvs: bool,
}

/// Random placements xatlas tries per chart: [`PACK_ATTEMPTS`] for an atlas of a page of
/// texels or more, more for smaller ones (in proportion, up to [`MAX_PACK_ATTEMPTS`]), whose
/// packing is cheap. xatlas tries places only within the extents packed so far (plus one
/// texel), so with few tries a nearly full page turns charts away that would have fit:
/// metal_rough_spheres_notex at its default density (a quarter page of texels by area) needed
/// 1024 tries to stay on one 1024² page.
const PACK_ATTEMPTS: i32 = 256;
const MAX_PACK_ATTEMPTS: i32 = 4096;

/// Everything in the unwrap's policy that changes its result, for the cache key.
pub(crate) const POLICY: [u64; 6] = [
    PACK_ATTEMPTS as u64,
    MAX_PACK_ATTEMPTS as u64,
    instanced::RULES,
    GROUP_TRIANGLES as u64,
    GROUP_MIN_PAGES.to_bits(),
    instanced::MIN_TRIANGLES as u64,
];

/// What one xatlas mesh of an atlas stands for: an instance charted by xatlas, or a copy of a
/// shape whose charts are shared (`instanced.rs`), entering as the proxy rectangles of
/// `layouts[layout]`.
#[derive(Clone, Copy, Debug)]
enum Item {
    Charted(usize),
    Proxy { instance: usize, layout: usize },
}

impl Item {
    fn instance(self) -> usize {
        match self {
            Item::Charted(i) | Item::Proxy { instance: i, .. } => i,
        }
    }

    /// Triangles xatlas charts for it.
    fn weight(self, scene: &Scene, layouts: &[Option<instanced::Layout>]) -> usize {
        match self {
            Item::Charted(i) => scene.instances[i].triangles.len(),
            Item::Proxy { layout, .. } => proxy_layout(layouts, layout).proxy_triangles(),
        }
    }
}

/// The layout a proxy stands for: proxies are made only for shapes that have one.
fn proxy_layout(layouts: &[Option<instanced::Layout>], layout: usize) -> &instanced::Layout {
    layouts[layout]
        .as_ref()
        .expect("a proxy's shape has a layout")
}

/// Charts bigger than this (texels a side) are scaled down to fit a page rather than dropped.
fn max_chart_size(opts: &UnwrapOptions) -> u32 {
    opts.page_size.saturating_sub(2 * opts.padding + 4).max(8)
}

pub fn unwrap(scene: &Scene, opts: &UnwrapOptions, warnings: &mut Vec<String>) -> Result<Atlas> {
    unwrap_grouped(scene, opts, warnings, GROUP_TRIANGLES, GROUP_MIN_PAGES)
}

/// [`unwrap`] with the grouping thresholds given (tests use small ones).
fn unwrap_grouped(
    scene: &Scene,
    opts: &UnwrapOptions,
    warnings: &mut Vec<String>,
    group_triangles: usize,
    group_min_pages: f64,
) -> Result<Atlas> {
    if opts.keep_uvs {
        return keep_uvs(scene, opts);
    }
    let baked: Vec<usize> = (0..scene.instances.len())
        .filter(|&i| scene.instances[i].bake)
        .collect();
    if baked.is_empty() {
        return Ok(Atlas {
            page_size: opts.page_size,
            pages: 0,
            instances: Vec::new(),
            texel_density: opts.texel_density,
            shared_charts: 0,
        });
    }
    use rayon::prelude::*;
    // Shapes placed more than once are charted once, alone, each on its share of the threads
    // (`instanced.rs`); each copy's charts are laid out at its scale, and a copy whose charts
    // cannot be (one too large for a page) is charted itself.
    let classes = instanced::classes(scene, &baked, opts.texel_density);
    let class_threads = rayon::current_num_threads().div_ceil(classes.len().max(1));
    let sizes: Vec<Vec<f64>> = classes
        .iter()
        .map(instanced::Class::distinct_scales)
        .collect();
    let per_class: Vec<Vec<Option<instanced::Layout>>> = classes
        .par_iter()
        .zip(&sizes)
        .map(|(c, sizes)| {
            let one = [Item::Charted(c.members[0])];
            let mut u = unwrap_group(scene, &one, &[], opts, class_threads, true)?;
            let (uv, charts) = (u.uvs.pop(), u.charts.pop());
            let (uv, charts) = (uv.expect("one mesh in"), charts.expect("one mesh in"));
            let max = max_chart_size(opts);
            Ok(sizes
                .iter()
                .map(|&s| {
                    let scaled = instanced::scaled(&uv, s);
                    instanced::layout(scaled, &charts, u.unpacked, max)
                })
                .collect())
        })
        .collect::<Result<_>>()?;
    let mut layouts: Vec<Option<instanced::Layout>> = Vec::new();
    let mut shared = vec![None; scene.instances.len()];
    let mut shapes = 0;
    for ((c, scales), ls) in classes.iter().zip(&sizes).zip(per_class) {
        let base = layouts.len();
        shapes += usize::from(ls.iter().any(Option::is_some));
        layouts.extend(ls);
        for (&i, s) in c.members.iter().zip(&c.scales) {
            let l = base
                + scales
                    .iter()
                    .position(|x| x == s)
                    .expect("every scale laid out");
            if layouts[l].is_some() {
                shared[i] = Some(l);
            }
        }
    }
    let items: Vec<Item> = baked
        .iter()
        .map(|&i| match shared[i] {
            Some(layout) => Item::Proxy {
                instance: i,
                layout,
            },
            None => Item::Charted(i),
        })
        .collect();
    let copies = items
        .iter()
        .filter(|i| matches!(i, Item::Proxy { .. }))
        .count();
    if copies > 0 {
        log::debug!("unwrap: {copies} instances share the charts of {shapes} shapes");
    }
    // Big levels unwrap in groups of whole instances, one xatlas atlas per group on its own
    // thread; each group's pages follow the previous group's. Groups depend only on the level,
    // so the layout is the same on any number of threads. Small levels, and levels whose texels
    // fill only a few pages, are one group, as before. Within an atlas xatlas charts and
    // parameterises its chart groups on threads of its own (its mesh setup and packing stay
    // serial: third_party/xatlas-rs/PATCHES.md); the atlases share the cores.
    let groups = groups_of(
        scene,
        &items,
        &layouts,
        opts,
        group_triangles,
        group_min_pages,
    );
    let threads = rayon::current_num_threads().div_ceil(groups.len());
    let mut parts: Vec<Result<Unwrapped>> = groups
        .par_iter()
        .map(|g| unwrap_group(scene, g, &layouts, opts, threads, false))
        .collect();
    // Copies whose proxy xatlas did not place rigidly (not seen, but xatlas is not ours) are
    // charted themselves, in an atlas of their own after the others.
    let misplaced: Vec<Item> = parts
        .iter()
        .flatten()
        .flat_map(|p| p.misplaced.iter().map(|&i| Item::Charted(i)))
        .collect();
    let misplaced_count = misplaced.len();
    if !misplaced.is_empty() {
        log::debug!("unwrap: {} copies charted after all", misplaced.len());
        parts.push(unwrap_group(
            scene,
            &misplaced,
            &layouts,
            opts,
            rayon::current_num_threads(),
            false,
        ));
    }
    let mut out = Vec::new();
    let mut pages = 0u32;
    let mut unpacked = 0usize;
    for part in parts {
        let Unwrapped {
            uvs: mut inst,
            pages: p,
            unpacked: u,
            ..
        } = part?;
        for iu in &mut inst {
            for v in &mut iu.vertices {
                if v.page != u32::MAX {
                    v.page += pages;
                }
            }
        }
        out.extend(inst);
        pages += p;
        unpacked += u;
    }
    // In instance order, as the groups (runs of `baked`) gave them before any was charted late.
    out.sort_by_key(|iu| iu.instance);
    let placed: usize = out.iter().map(|i| i.triangles.len()).sum();
    if placed == 0 && unpacked > 0 {
        bail!(
            "xatlas placed none of the {unpacked} triangles in the atlas (charts smaller than a texel need a higher --texel-density; charts larger than a page, a larger --page-size)"
        );
    }
    if unpacked > 0 {
        warnings.push(format!(
            "{unpacked} triangles could not be placed in the atlas and get no lightmap"
        ));
    }
    Ok(Atlas {
        page_size: opts.page_size,
        pages,
        instances: out,
        texel_density: opts.texel_density,
        shared_charts: (copies - misplaced_count) as u32,
    })
}

/// Triangles per unwrap group: below this a level is one xatlas atlas.
const GROUP_TRIANGLES: usize = 150_000;
/// Texels per group, in pages: each group packs its own pages, so a group that fills less
/// than a few pages would leave a mostly empty page behind (texture memory in the game).
const GROUP_MIN_PAGES: f64 = 2.0;

/// Consecutive runs of `items` with about equal triangle counts (those xatlas charts): one run,
/// unless the level has more than `group_triangles` of them *and* texels for `min_pages` pages
/// per run (an instance larger than a run is a run of its own).
fn groups_of(
    scene: &Scene,
    items: &[Item],
    layouts: &[Option<instanced::Layout>],
    opts: &UnwrapOptions,
    group_triangles: usize,
    min_pages: f64,
) -> Vec<Vec<Item>> {
    let total: usize = items.iter().map(|i| i.weight(scene, layouts)).sum();
    // `baked` is every instance that gets a lightmap, as `baked_area` counts them.
    let d = opts.texel_density as f64;
    let texels = scene.baked_area(opts.texel_density) * d * d;
    let by_pages = (texels / (min_pages * (opts.page_size as f64).powi(2))).floor();
    let n = total
        .div_ceil(group_triangles)
        .min(by_pages.clamp(1.0, 1e9) as usize);
    if n <= 1 {
        return vec![items.to_vec()];
    }
    let per = total.div_ceil(n);
    let mut groups = vec![Vec::new()];
    let mut size = 0;
    for &i in items {
        let t = i.weight(scene, layouts);
        if size > 0 && size + t > per {
            groups.push(Vec::new());
            size = 0;
        }
        groups.last_mut().unwrap().push(i);
        size += t;
    }
    groups
}

/// One atlas's result.
struct Unwrapped {
    uvs: Vec<InstanceUv>,
    /// With the charts asked for: for each of `uvs`, xatlas's chart of each vertex (`u32::MAX`:
    /// none). Only a shape's own unwrap needs them (`instanced::layout`).
    charts: Vec<Vec<u32>>,
    pages: u32,
    /// Triangles xatlas could not place.
    unpacked: usize,
    /// Copies whose proxy xatlas did not place rigidly (left out of `uvs`).
    misplaced: Vec<usize>,
}

/// One xatlas atlas over `group`, on `threads` threads (proxies stand for the shared charts in
/// `layouts`), with each charted instance's chart arrays if `with_charts`.
fn unwrap_group(
    scene: &Scene,
    group: &[Item],
    layouts: &[Option<instanced::Layout>],
    opts: &UnwrapOptions,
    threads: usize,
    with_charts: bool,
) -> Result<Unwrapped> {
    xatlas_shim::prepare();
    let mut atlas = xatlas_rs::Xatlas::new();
    // Keep the per-mesh buffers alive until Generate has copied them: `keep[mesh[k]]` is the
    // k-th item's. The copies of one layout share its proxy's buffers.
    let mut keep = Vec::new();
    let mut mesh = Vec::with_capacity(group.len());
    let mut proxies: std::collections::BTreeMap<usize, usize> = Default::default();
    let mut used_vertices: Vec<Vec<u32>> = Vec::new();
    for &item in group {
        let i = match item {
            Item::Charted(i) => i,
            Item::Proxy { layout, .. } => {
                let k = *proxies.entry(layout).or_insert_with(|| {
                    keep.push(instanced::proxy(proxy_layout(layouts, layout)));
                    keep.len() - 1
                });
                mesh.push(k);
                used_vertices.push(Vec::new());
                continue;
            }
        };
        let inst = &scene.instances[i];
        // xatlas sees geometry in texel units (1 unit = 1 texel, a node's own density
        // included): its fixed epsilons (1e-4 for welding colocal vertices, FLT_EPSILON for
        // areas) then mean the same at every scene scale instead of collapsing a 7 mm part.
        let s = inst.density_or(opts.texel_density);
        // Rounded to 1/1024 texel (and normals to 2⁻²⁰): the same level at another scale
        // then gives xatlas the same numbers, not ones that differ in the last bit and pack
        // differently.
        // Only the vertices triangles use: an unreferenced vertex far away (1e38) would
        // become inf in texel units and stall xatlas's rasteriser. `used[k]` is the scene
        // vertex behind xatlas's vertex k.
        let mut remap = vec![u32::MAX; inst.positions.len()];
        let mut used: Vec<u32> = Vec::new();
        let idx: Vec<u32> = inst
            .triangles
            .iter()
            .flatten()
            .map(|&k| {
                if remap[k as usize] == u32::MAX {
                    remap[k as usize] = used.len() as u32;
                    used.push(k);
                }
                remap[k as usize]
            })
            .collect();
        let pos: Vec<f32> = used
            .iter()
            .flat_map(|&k| (inst.positions[k as usize] * s).to_array())
            .map(|x| (x * 1024.0).round() / 1024.0)
            .collect();
        let nrm: Vec<f32> = used
            .iter()
            .flat_map(|&k| inst.normals[k as usize].to_array())
            .map(|x| (x * 1_048_576.0).round() / 1_048_576.0)
            .collect();
        used_vertices.push(used);
        mesh.push(keep.len());
        keep.push((pos, nrm, idx));
    }
    // Before the meshes: adding one builds its chart groups as jobs on these threads.
    xatlas_shim::set_threads(threads);
    let adding = std::time::Instant::now();
    for &k in &mesh {
        let (pos, nrm, idx) = &keep[k];
        let decl = xatlas_rs::MeshDecl {
            vertex_count: (pos.len() / 3) as u32,
            vertex_position_data: bytemuck::cast_slice(pos),
            vertex_position_stride: 12,
            vertex_normal_data: bytemuck::cast_slice(nrm),
            vertex_normal_stride: 12,
            index_count: idx.len() as u32,
            index_data: bytemuck::cast_slice(idx),
            index_format: xatlas_rs::IndexFormat::Uint32,
            ..Default::default()
        };
        atlas.add_mesh(&decl);
    }
    // xatlas prepares each mesh (welding, face groups: serial; its chart groups: on the threads)
    // as it is added, one after another.
    log::debug!(
        "xatlas ({} instances): meshes added in {:.2} s",
        group.len(),
        adding.elapsed().as_secs_f64()
    );
    let attempts = pack_attempts(scene, group, opts);
    log::debug!(
        "xatlas ({} instances): {attempts} tries per chart in packing",
        group.len()
    );
    let pack = xatlas_rs::PackOptions {
        texels_per_unit: 1.0,
        resolution: opts.page_size,
        max_chart_size: max_chart_size(opts),
        conservative: true,
        padding: opts.padding,
        // xatlas's default 4096 tries per chart made packing 3/4 of zdm2's unwrap (15.7 s);
        // 256 packs the same 10 pages in 4.0 s (64: 3.5 s but 11 pages).
        attempts,
        block_align: false,
    };
    // Stage times at -vv: which of xatlas's stages a slow unwrap spends its time in. (xatlas-rs
    // reports every stage as ComputeCharts; they come in Generate's order.)
    let started = std::time::Instant::now();
    let mut stage = 0;
    atlas.generate(xatlas_rs::ChartOptions::default(), pack, |_, pct| {
        if pct == 100 {
            const STAGES: [&str; 4] = ["charts", "parameterize", "pack", "output"];
            log::debug!(
                "xatlas ({} instances): {} done at {:.2} s",
                group.len(),
                STAGES.get(stage).unwrap_or(&"stage"),
                started.elapsed().as_secs_f64()
            );
            stage += 1;
        }
    });
    let meshes = atlas.meshes();
    if meshes.len() != group.len() {
        bail!(
            "xatlas returned {} meshes for {} inputs (a mesh it could not chart)",
            meshes.len(),
            group.len()
        );
    }
    let mut out = Vec::new();
    let mut charts = Vec::new();
    let mut pages = 0u32;
    let mut unpacked = 0usize;
    let mut misplaced = Vec::new();
    for ((m, &item), used) in meshes.iter().zip(group).zip(&used_vertices) {
        if let Item::Proxy { instance, layout } = item {
            let l = proxy_layout(layouts, layout);
            let triangles = &scene.instances[instance].triangles;
            match place_proxy(m, l, instance, triangles, opts) {
                Some(iu) => {
                    pages = iu.vertices.iter().fold(pages, |p, v| p.max(v.page + 1));
                    out.push(iu);
                }
                None => misplaced.push(instance),
            }
            continue;
        }
        let i = item.instance();
        let inst = &scene.instances[i];
        if m.indices.len() != inst.triangles.len() * 3 {
            bail!(
                "{}: xatlas returned {} triangles for {}",
                inst.name,
                m.indices.len() / 3,
                inst.triangles.len()
            );
        }
        let vertices: Vec<UvVertex> = m
            .vertices
            .iter()
            .map(|v| UvVertex {
                xref: used.get(v.xref as usize).copied().unwrap_or(u32::MAX),
                page: v.atlas_index,
                uv: Vec2::new(v.uv[0], v.uv[1]),
            })
            .collect();
        let mut triangles = Vec::with_capacity(m.indices.len() / 3);
        let mut faces = Vec::with_capacity(m.indices.len() / 3);
        for (f, t) in m.indices.chunks_exact(3).enumerate() {
            let tri = [t[0], t[1], t[2]];
            let ok = tri.iter().all(|&k| {
                let v = vertices.get(k as usize);
                v.is_some_and(|v| {
                    v.page != u32::MAX
                        && (v.xref as usize) < inst.positions.len()
                        && v.uv.is_finite()
                        && v.uv.min_element() >= 0.0
                        && v.uv.max_element() <= opts.page_size as f32
                })
            }) && vertices[tri[0] as usize].page == vertices[tri[1] as usize].page
                && vertices[tri[0] as usize].page == vertices[tri[2] as usize].page;
            if ok {
                pages = pages.max(vertices[tri[0] as usize].page + 1);
                triangles.push(tri);
                faces.push(f as u32);
            } else {
                unpacked += 1;
            }
        }
        if with_charts {
            let mut chart = vec![u32::MAX; vertices.len()];
            for (c, ch) in m.charts.iter().enumerate() {
                for &k in ch.indices {
                    if let Some(x) = chart.get_mut(k as usize) {
                        *x = c as u32;
                    }
                }
            }
            charts.push(chart);
        }
        out.push(InstanceUv {
            instance: i,
            vertices,
            triangles,
            faces,
        });
    }
    Ok(Unwrapped {
        uvs: out,
        charts,
        pages,
        unpacked,
        misplaced,
    })
}

/// Tries per chart for packing `group` ([`PACK_ATTEMPTS`]): from its texels by area (a copy
/// counts its shape's), so the same for the same level on any machine.
fn pack_attempts(scene: &Scene, group: &[Item], opts: &UnwrapOptions) -> i32 {
    let texels: f64 = group
        .iter()
        .map(|item| {
            let inst = &scene.instances[item.instance()];
            let d = inst.density_or(opts.texel_density) as f64;
            inst.area() * d * d
        })
        .sum();
    let page = (opts.page_size as f64).powi(2);
    let scaled = PACK_ATTEMPTS as f64 * page / texels.max(1.0);
    scaled.clamp(PACK_ATTEMPTS as f64, MAX_PACK_ATTEMPTS as f64) as i32
}

/// A copy's unwrap from xatlas's output for its proxy: each outline's corners all placed, on
/// one page, each outline moved by one map; the charts clamped to the page (rounding in the
/// move is ~1e-5 texel).
fn place_proxy(
    m: &xatlas_rs::Mesh,
    l: &instanced::Layout,
    instance: usize,
    triangles: &[[u32; 3]],
    opts: &UnwrapOptions,
) -> Option<InstanceUv> {
    let chart_of = l.proxy_charts();
    let mut placed = vec![None; chart_of.len()];
    let mut pages = vec![None; l.rects.len()];
    for &k in m.indices {
        let v = m.vertices.get(k as usize)?;
        let page = pages.get_mut(*chart_of.get(v.xref as usize)? as usize)?;
        if v.atlas_index == u32::MAX || *page.get_or_insert(v.atlas_index) != v.atlas_index {
            return None;
        }
        placed[v.xref as usize] = Some(Vec2::new(v.uv[0], v.uv[1]));
    }
    let placed: Vec<Vec2> = placed.into_iter().collect::<Option<_>>()?;
    let pages: Vec<u32> = pages.into_iter().collect::<Option<_>>()?;
    let mut iu = instanced::place(l, instance, triangles, &placed, &pages)?;
    for v in &mut iu.vertices {
        v.uv = v.uv.clamp(Vec2::ZERO, Vec2::splat(opts.page_size as f32));
    }
    Some(iu)
}

fn keep_uvs(scene: &Scene, opts: &UnwrapOptions) -> Result<Atlas> {
    let mut out = Vec::new();
    let s = opts.page_size as f32;
    for (i, inst) in scene.instances.iter().enumerate() {
        if !inst.bake {
            continue;
        }
        let Some(uv1) = &inst.uv1 else {
            bail!(
                "{}: --keep-uvs needs TEXCOORD_1, and this primitive has none",
                inst.name
            );
        };
        let vertices = uv1
            .iter()
            .enumerate()
            .map(|(k, uv)| UvVertex {
                xref: k as u32,
                page: 0,
                uv: *uv * s,
            })
            .collect();
        out.push(InstanceUv {
            instance: i,
            vertices,
            triangles: inst.triangles.clone(),
            faces: (0..inst.triangles.len() as u32).collect(),
        });
    }
    Ok(Atlas {
        page_size: opts.page_size,
        pages: if out.is_empty() { 0 } else { 1 },
        instances: out,
        texel_density: opts.texel_density,
        shared_charts: 0,
    })
}

#[cfg(test)]
mod unwrap_test {
    use super::*;

    fn arena() -> Scene {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/arena.gltf");
        crate::scene::load(&path).unwrap()
    }

    fn opts() -> UnwrapOptions {
        UnwrapOptions {
            texel_density: 8.0,
            page_size: 256,
            padding: 2,
            keep_uvs: false,
        }
    }

    #[test]
    fn packing_tries_more_places_for_atlases_under_a_page() {
        let scene = arena();
        let all: Vec<Item> = (0..scene.instances.len()).map(Item::Charted).collect();
        // The arena's baked area, by an independent sum over its triangles.
        let area: f64 = scene
            .instances
            .iter()
            .filter(|i| i.bake)
            .flat_map(|i| {
                i.triangles.iter().map(|t| {
                    let [a, b, c] = t.map(|k| i.positions[k as usize].as_dvec3());
                    0.5 * (b - a).cross(c - a).length()
                })
            })
            .sum();
        let page = 256.0f64 * 256.0;
        let at = |pages: f64| {
            let o = UnwrapOptions {
                texel_density: (pages * page / area).sqrt() as f32,
                ..opts()
            };
            pack_attempts(&scene, &all, &o)
        };
        assert_eq!(at(3.0), PACK_ATTEMPTS);
        assert_eq!(at(1.0001), PACK_ATTEMPTS);
        // A quarter page: four times the tries (to rounding of the density).
        assert!((at(0.25) - 4 * PACK_ATTEMPTS).abs() <= 2, "{}", at(0.25));
        assert_eq!(at(0.001), MAX_PACK_ATTEMPTS);
    }

    #[test]
    fn grouped_unwraps_stack_pages_without_sharing_texels() {
        let scene = arena();
        let baked: Vec<Item> = (0..scene.instances.len()).map(Item::Charted).collect();
        let groups = groups_of(&scene, &baked, &[], &opts(), 100, 0.0);
        assert!(
            groups.len() >= 2,
            "the case needs several groups: {groups:?}"
        );
        let mut w = Vec::new();
        let one = unwrap_grouped(&scene, &opts(), &mut w, usize::MAX, 0.0).unwrap();
        let split = unwrap_grouped(&scene, &opts(), &mut w, 100, 0.0).unwrap();
        // Every group starts on a page of its own; every triangle is still placed.
        assert!(split.pages >= groups.len() as u32);
        let placed = |a: &Atlas| a.instances.iter().map(|i| i.triangles.len()).sum::<usize>();
        assert_eq!(placed(&split), placed(&one));
        // No texel holds samples of two instances (charts of different groups never overlap).
        let s = crate::raster::rasterize_traced(&scene, &split, 4);
        for t in &s.texels {
            let o = &s.origins[t.first as usize..(t.first + t.count) as usize];
            assert!(o.iter().all(|x| x.instance == o[0].instance), "texel {t:?}");
        }
        // Groups of different instances use disjoint pages.
        let pages_of = |g: &[Item]| -> std::collections::BTreeSet<u32> {
            split
                .instances
                .iter()
                .filter(|iu| g.iter().any(|i| i.instance() == iu.instance))
                .flat_map(|iu| iu.triangles.iter().map(|t| iu.vertices[t[0] as usize].page))
                .collect()
        };
        for (a, ga) in groups.iter().enumerate() {
            for gb in &groups[a + 1..] {
                assert!(pages_of(ga).is_disjoint(&pages_of(gb)));
            }
        }
        // Deterministic whatever the threads.
        let again = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| unwrap_grouped(&scene, &opts(), &mut w, 100, 0.0).unwrap());
        let flat = |a: &Atlas| -> Vec<(u32, u32, u32, u32)> {
            a.instances
                .iter()
                .flat_map(|iu| {
                    iu.vertices
                        .iter()
                        .map(|v| (v.xref, v.page, v.uv.x.to_bits(), v.uv.y.to_bits()))
                })
                .collect()
        };
        assert_eq!(flat(&again), flat(&split));
    }

    #[test]
    fn xatlas_threads_do_not_change_the_atlas() {
        let scene = arena();
        let all: Vec<Item> = (0..scene.instances.len()).map(Item::Charted).collect();
        let flat = |threads| -> Vec<(u32, u32, u32, u32)> {
            let u = unwrap_group(&scene, &all, &[], &opts(), threads, false).unwrap();
            u.uvs
                .iter()
                .flat_map(|iu| {
                    iu.vertices
                        .iter()
                        .map(|v| (v.xref, v.page, v.uv.x.to_bits(), v.uv.y.to_bits()))
                })
                .collect()
        };
        let one = flat(1);
        assert!(!one.is_empty());
        for threads in [2, 5] {
            assert!(
                one == flat(threads),
                "{threads} xatlas threads changed the atlas"
            );
        }
    }

    #[test]
    fn small_levels_and_sparse_levels_are_one_group() {
        let scene = arena();
        let baked: Vec<Item> = (0..scene.instances.len()).map(Item::Charted).collect();
        // Under the triangle threshold.
        assert_eq!(
            groups_of(&scene, &baked, &[], &opts(), 1_000_000, 0.0).len(),
            1
        );
        // Over it, but with texels for well under two pages per group.
        assert_eq!(groups_of(&scene, &baked, &[], &opts(), 100, 1e6).len(), 1);
    }
}
