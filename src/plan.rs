//! The effect plan: which terms of the model each light needs, which can be skipped, and why.
//!
//! Everything the backends skip is decided here, once, and reported: a light whose plan says
//! "no shadows" reaches the backends without its shadow flag, so no backend can trace rays for
//! it; the shader variant is specialised from the same plan. `lumel inspect` prints this object.

use crate::lights::{self, Falloff, LightData, LightKind};
use crate::raster::Sample;
use crate::scene::{MeshInstance, Scene};
use glam::Vec3;
use obvhs::{BvhBuildParams, aabb::Aabb};
use rayon::prelude::*;
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct Effect {
    pub effect: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<usize>,
    pub why: String,
}

/// What the plan decided for one light.
#[derive(Clone, Debug, Serialize)]
pub struct LightPlan {
    pub index: usize,
    pub name: String,
    pub kind: LightKind,
    pub attenuation: &'static str,
    pub shadows: bool,
    pub shadow_reason: String,
    /// Range sphere (centre, radius), if the light has one.
    pub influence_radius: Option<f32>,
    pub soft: bool,
}

/// Which code paths the bake needs: the GPU shader is compiled with exactly these switched on
/// (WGSL override constants), and the CPU loop never enters the others.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Variant {
    pub ambient: bool,
    pub point: bool,
    pub spot: bool,
    pub directional: bool,
    pub physical: bool,
    pub polynomial: bool,
    pub sphere: bool,
    pub shadows: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct EffectPlan {
    pub ambient: Option<[f32; 3]>,
    pub lights: Vec<LightPlan>,
    pub simulated: Vec<Effect>,
    pub skipped: Vec<Effect>,
    pub variant: Variant,
    #[serde(skip)]
    pub light_data: Vec<LightData>,
}

/// Occluding triangles in world space (nodes with `cast_shadows: false` excluded).
pub fn occluder_triangles(scene: &Scene) -> Vec<[Vec3; 3]> {
    triangles(scene, |i| i.cast_shadows)
}

/// The triangles of the instances `keep` accepts, in world space (instance, then triangle order).
pub fn triangles(scene: &Scene, keep: impl Fn(&MeshInstance) -> bool + Sync) -> Vec<[Vec3; 3]> {
    let kept: Vec<&MeshInstance> = scene.instances.iter().filter(|i| keep(i)).collect();
    let mut out = Vec::with_capacity(kept.iter().map(|i| i.triangles.len()).sum());
    // Parallel within an instance: a level may be one primitive of a million triangles.
    for i in kept {
        crate::parallel::extend_mapped(&mut out, &i.triangles, |_, t| {
            t.map(|k| i.positions[k as usize])
        });
    }
    out
}

/// An obvhs BVH over boxes, asked which boxes meet a query box: per-light "occluders in range"
/// and per-tile "lights in range" cost O(log n + hits), not O(n), so a level with 1,000 lights
/// and 1M triangles plans and culls in moments.
struct BoxIndex {
    tree: Option<obvhs::bvh2::Bvh2>,
}

impl BoxIndex {
    fn new(boxes: &[Aabb]) -> Self {
        let tree = (!boxes.is_empty()).then(|| {
            let mut d = std::time::Duration::ZERO;
            obvhs::bvh2::builder::build_bvh2(boxes, BvhBuildParams::fast_build(), &mut d)
        });
        BoxIndex { tree }
    }

    /// Indices (into the boxes it was built from) of the boxes that meet `query`, ascending.
    fn overlapping(&self, query: Aabb) -> Vec<usize> {
        let mut out = Vec::new();
        if let Some(tree) = &self.tree {
            tree.aabb_traverse(query, |b, node| {
                let n = &b.nodes[node as usize];
                for k in n.first_index..n.first_index + n.prim_count {
                    out.push(b.primitive_indices[k as usize] as usize);
                }
                true
            });
        }
        out.sort_unstable();
        out
    }
}

fn tri_box(t: &[Vec3; 3]) -> Aabb {
    Aabb::new(
        t[0].min(t[1]).min(t[2]).into(),
        t[0].max(t[1]).max(t[2]).into(),
    )
}

/// Can no triangle of the set shadow another? True when every vertex lies behind or on every
/// triangle's plane (the set is one convex surface, wound outwards; a single plane is the flat
/// case). Larger sets are not examined: proving it would cost more than the rays.
fn is_convex_set(tris: &[[Vec3; 3]], tol: f32) -> bool {
    const MAX: usize = 4096;
    if tris.len() > MAX {
        return false;
    }
    tris.par_iter().all(|t| {
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let len = n.length();
        if len <= 0.0 {
            return true;
        }
        let n = n / len;
        tris.iter()
            .all(|u| u.iter().all(|v| n.dot(*v - t[0]) <= tol))
    })
}

/// The plane (unit normal, offset) every occluding triangle lies in, if they share one.
fn occluder_plane(tris: &[[Vec3; 3]], tol: f32) -> Option<(Vec3, f32)> {
    let n = tris.iter().find_map(|t| {
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        (n.length() > 0.0).then(|| n.normalize())
    })?;
    let d0 = n.dot(tris[0][0]);
    tris.iter()
        .flatten()
        .all(|p| (n.dot(*p) - d0).abs() <= tol)
        .then_some((n, d0))
}

fn tri_in_sphere(t: &[Vec3; 3], c: Vec3, r: f32) -> bool {
    // Conservative: the triangle's bounding box against the sphere.
    let lo = t[0].min(t[1]).min(t[2]);
    let hi = t[0].max(t[1]).max(t[2]);
    let q = c.clamp(lo, hi);
    (q - c).length_squared() <= r * r
}

pub fn plan(scene: &Scene) -> EffectPlan {
    let diag = scene.diagonal();
    let tol = 1e-6 * diag;
    let min_dist = lights::min_distance(diag);
    let occluders = occluder_triangles(scene);
    let needs_index = !occluders.is_empty()
        && scene
            .lights
            .iter()
            .any(|l| l.range.is_some() && l.kind != LightKind::Directional && l.cast_shadows);
    let index = if needs_index {
        BoxIndex::new(&occluders.iter().map(tri_box).collect::<Vec<_>>())
    } else {
        BoxIndex { tree: None }
    };
    let all_receivers_occlude = scene.instances.iter().all(|i| !i.bake || i.cast_shadows);
    let whole_scene_convex = all_receivers_occlude && is_convex_set(&occluders, tol);
    // Occluders that are all one plane can only shadow a receiver on the far side of it from
    // the light: [min, max] signed distance of every receiver vertex to that plane.
    let plane = occluder_plane(&occluders, tol).map(|(n, d0)| {
        let (lo, hi) = scene
            .instances
            .iter()
            .filter(|i| i.bake)
            .flat_map(|i| i.positions.iter())
            .map(|p| n.dot(*p) - d0)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        (n, d0, lo, hi)
    });

    let mut light_plans = Vec::new();
    let mut light_data = Vec::new();
    let mut variant = Variant::default();
    for (i, l) in scene.lights.iter().enumerate() {
        let mut d = LightData::from_light(l, min_dist);
        let influence = match (l.kind, l.range) {
            (LightKind::Directional, _) => None,
            (_, Some(r)) => Some(r),
            _ => None,
        };
        let (shadows, reason) = if !l.cast_shadows {
            (false, "the light has cast_shadows: false".to_string())
        } else if occluders.is_empty() {
            (false, "no geometry casts shadows".to_string())
        } else if whole_scene_convex {
            (
                false,
                "the only geometry is one plane or one convex surface: nothing can lie between the light and a lit point"
                    .to_string(),
            )
        } else if let Some((n, d0, lo, hi)) = plane
            && {
                let side = if l.kind == LightKind::Directional {
                    -n.dot(l.direction)
                } else {
                    n.dot(l.position) - d0
                };
                (side >= 0.0 && lo >= -tol) || (side <= 0.0 && hi <= tol)
            }
        {
            (
                false,
                "the occluders are one plane, with the light and every receiver on the same side of it"
                    .to_string(),
            )
        } else if let Some(r) = influence {
            let c = l.position;
            let query = Aabb::new((c - Vec3::splat(r)).into(), (c + Vec3::splat(r)).into());
            let occ_in: Vec<[Vec3; 3]> = index
                .overlapping(query)
                .into_iter()
                .map(|i| occluders[i])
                .filter(|t| tri_in_sphere(t, c, r))
                .collect();
            if occ_in.is_empty() {
                (
                    false,
                    "no occluding triangle lies within the light's range".to_string(),
                )
            } else if all_receivers_occlude && is_convex_set(&occ_in, tol) {
                // Every receiver in range is one of these triangles (receivers all occlude).
                (
                    false,
                    "the geometry within the light's range is one plane or convex surface"
                        .to_string(),
                )
            } else {
                (
                    true,
                    format!("{} occluding triangles within range", occ_in.len()),
                )
            }
        } else {
            (true, format!("{} occluding triangles", occluders.len()))
        };
        if !shadows {
            d.flags &= !lights::FLAG_CASTS_SHADOWS;
        }
        match l.kind {
            LightKind::Point => variant.point = true,
            LightKind::Spot => {
                variant.point = true;
                variant.spot = true
            }
            LightKind::Directional => variant.directional = true,
        }
        if l.kind != LightKind::Directional {
            match l.falloff {
                Falloff::Physical => variant.physical = true,
                Falloff::Polynomial(_) => variant.polynomial = true,
            }
        }
        let soft = d.radius > 0.0;
        variant.sphere |= soft;
        variant.shadows |= shadows;
        light_plans.push(LightPlan {
            index: i,
            name: l.name.clone(),
            kind: l.kind,
            attenuation: match (l.kind, l.falloff) {
                (LightKind::Directional, _) => "none (directional: intensity is irradiance)",
                (_, Falloff::Physical) if l.range.is_some() => "physical 1/d² with range window",
                (_, Falloff::Physical) => "physical 1/d²",
                (_, Falloff::Polynomial(_)) => "Phong polynomial min(1/(c1+c2·d+c3·d²), 1)",
            },
            shadows,
            shadow_reason: reason,
            influence_radius: influence,
            soft,
        });
        light_data.push(d);
    }

    let ambient = scene.ambient.filter(|a| a.max_element() > 0.0);
    variant.ambient = ambient.is_some();
    let mut simulated = Vec::new();
    let mut skipped = Vec::new();
    let eff = |e: &str, lights: Vec<usize>, why: String| Effect {
        effect: e.to_string(),
        lights,
        why,
    };
    let ids = |f: &dyn Fn(&LightPlan) -> bool| -> Vec<usize> {
        light_plans
            .iter()
            .filter(|p| f(p))
            .map(|p| p.index)
            .collect()
    };
    match ambient {
        Some(a) => simulated.push(eff(
            "ambient",
            vec![],
            format!("I_a = {:?}: I_a·K_a on every texel", a.to_array()),
        )),
        None => skipped.push(eff(
            "ambient",
            vec![],
            "the scene sets no ambient (I_a = 0): no ambient pass".into(),
        )),
    }
    if light_plans.is_empty() {
        skipped.push(eff(
            "direct_diffuse",
            vec![],
            "the scene has no lights".into(),
        ));
    } else {
        simulated.push(eff(
            "direct_diffuse",
            ids(&|_| true),
            "K_d·I_p·max(N·L, 0) for each light".into(),
        ));
    }
    let att = ids(&|p| p.kind != LightKind::Directional);
    if !att.is_empty() {
        simulated.push(eff(
            "distance_attenuation",
            att,
            "point and spot lights fall off with distance".into(),
        ));
    }
    let dir = ids(&|p| p.kind == LightKind::Directional);
    if !dir.is_empty() {
        skipped.push(eff(
            "distance_attenuation",
            vec![],
            format!(
                "directional lights {dir:?}: infinitely far, their intensity is already irradiance"
            ),
        ));
    }
    let spots = ids(&|p| p.kind == LightKind::Spot);
    if !spots.is_empty() {
        simulated.push(eff("spot_cone", spots, "smooth glTF cone edge a²".into()));
    }
    let ranged = ids(&|p| p.influence_radius.is_some());
    if !ranged.is_empty() {
        simulated.push(eff(
            "light_culling",
            ranged,
            "range-limited lights are evaluated only for texel tiles their range sphere reaches"
                .into(),
        ));
    }
    let sh = ids(&|p| p.shadows);
    if !sh.is_empty() {
        simulated.push(eff("shadows", sh, "occlusion rays through the BVH".into()));
    }
    for p in light_plans.iter().filter(|p| !p.shadows) {
        skipped.push(eff("shadows", vec![p.index], p.shadow_reason.clone()));
    }
    let soft = ids(&|p| p.soft);
    if !soft.is_empty() {
        simulated.push(eff(
            "soft_shadows",
            soft,
            "sphere lights: stratified shadow rays over the solid angle".into(),
        ));
    }
    skipped.push(eff(
        "specular",
        vec![],
        "(R·V)^n depends on the viewer: the run-time shader's term".into(),
    ));
    skipped.push(eff(
        "depth_cueing",
        vec![],
        "atmospheric attenuation depends on the viewer: the run-time shader's term".into(),
    ));
    let emissive: Vec<usize> = scene
        .materials
        .iter()
        .enumerate()
        .filter(|(_, m)| m.emissive.max_element() > 0.0)
        .map(|(i, _)| i)
        .collect();
    if !emissive.is_empty() {
        skipped.push(eff(
            "emissive",
            vec![],
            format!("materials {emissive:?} are emissive; area lights are not simulated yet (give the level punctual lights)"),
        ));
    }
    skipped.push(eff(
        "indirect",
        vec![],
        "light bounces are outside the Phong model this baker implements".into(),
    ));

    EffectPlan {
        ambient: ambient.map(|a| a.to_array()),
        lights: light_plans,
        simulated,
        skipped,
        variant,
        light_data,
    }
}

/// Per-tile light lists: tile `t` covers samples `t·TILE .. (t+1)·TILE` (raster emits samples
/// triangle by triangle along a Morton curve, so a tile is a small patch of surface) and lists
/// the lights that can reach it.
pub const TILE: usize = 64;

#[derive(Clone, Debug)]
pub struct LightTiles {
    /// `offsets[t]..offsets[t+1]` indexes `lights` for tile t.
    pub offsets: Vec<u32>,
    pub lights: Vec<u32>,
}

/// Cull range-limited lights per tile (`cull = false`: every light in every tile, the
/// brute-force path the tests compare against).
///
/// Lights with a range go into an obvhs BVH over their range boxes; a tile asks it for the
/// lights whose box overlaps its own, so building the lists costs O(tiles · log lights + pairs)
/// rather than O(tiles · lights). Lights without a range (directional, physical falloff with
/// no `range`) reach every tile. Each list is in ascending light order — the order the
/// brute-force path sums in, so culling never changes a result's bits.
pub fn light_tiles(samples: &[Sample], lights: &[LightData], cull: bool) -> LightTiles {
    let ntiles = samples.len().div_ceil(TILE);
    let all: Vec<u32> = (0..lights.len() as u32).collect();
    let unbounded: Vec<u32> = all
        .iter()
        .copied()
        .filter(|&i| range_box(&lights[i as usize]).is_none())
        .collect();
    let bounded: Vec<(u32, Aabb)> = all
        .iter()
        .filter_map(|&i| range_box(&lights[i as usize]).map(|b| (i, b)))
        .collect();
    let boxes: Vec<Aabb> = bounded.iter().map(|(_, b)| *b).collect();
    let index = BoxIndex::new(&boxes);
    let lists: Vec<Vec<u32>> = (0..ntiles)
        .into_par_iter()
        .map(|t| {
            if !cull {
                return all.clone();
            }
            let chunk = &samples[t * TILE..((t + 1) * TILE).min(samples.len())];
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            let (mut nlo, mut nhi) = (lo, hi);
            for s in chunk {
                lo = lo.min(Vec3::from(s.position));
                hi = hi.max(Vec3::from(s.position));
                nlo = nlo.min(Vec3::from(s.normal));
                nhi = nhi.max(Vec3::from(s.normal));
            }
            let centre = (lo + hi) * 0.5;
            let half = (hi - lo).length() * 0.5;
            let mut list: Vec<u32> = unbounded.clone();
            list.extend(
                index
                    .overlapping(Aabb::new(lo.into(), hi.into()))
                    .into_iter()
                    .map(|k| bounded[k].0),
            );
            list.retain(|&i| {
                let l = &lights[i as usize];
                reaches(l, lo, hi, centre, half) && above_horizon(l, (lo, hi), (nlo, nhi))
            });
            list.sort_unstable();
            list
        })
        .collect();
    let mut offsets = Vec::with_capacity(ntiles + 1);
    let mut flat = Vec::new();
    offsets.push(0);
    for l in lists {
        flat.extend(l);
        offsets.push(flat.len() as u32);
    }
    LightTiles {
        offsets,
        lights: flat,
    }
}

/// The box around a light's range sphere; `None` for a light that reaches everywhere.
fn range_box(l: &LightData) -> Option<Aabb> {
    if l.kind == lights::KIND_DIRECTIONAL || l.range <= 0.0 || !l.range.is_finite() {
        return None;
    }
    let p = Vec3::from(l.position);
    Some(Aabb::new(
        (p - Vec3::splat(l.range)).into(),
        (p + Vec3::splat(l.range)).into(),
    ))
}

/// How far below every sample's horizon a light must be, relative to its distance, for
/// [`above_horizon`] to be sure: far above the rounding of N·L (a few ε).
const HORIZON_MARGIN: f64 = 1e-5;

/// Can a point-like light (point, spot or directional, radius 0) be above the horizon of any of
/// a tile's samples — positions in the box `pos`, shading normals (unit) componentwise within
/// `normals` — so that N·L > 0 for one of them? False only where interval arithmetic (f64) puts
/// n·(L − p) below −[`HORIZON_MARGIN`]·|L − p| for every such sample: then each sample's N·L,
/// as `lights::unshadowed` computes it, is ≤ 0 and the light's term is exactly 0 (its
/// attenuation and cone are finite: `min_dist` > 0), so leaving it out of the tile's list
/// changes no bit. A sphere light (radius > 0) lights samples it is partly below the horizon
/// of, and is always kept.
fn above_horizon(l: &LightData, pos: (Vec3, Vec3), normals: (Vec3, Vec3)) -> bool {
    // (NaN compares as neither: kept.)
    let clamp_sq = l.min_dist * l.min_dist;
    if l.radius > 0.0 || clamp_sq.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return true;
    }
    let (nlo, nhi) = (normals.0.as_dvec3(), normals.1.as_dvec3());
    // The largest product of an interval [a, b] of n_i with one [c, d] of (L − p)_i.
    let most = |a: f64, b: f64, c: f64, d: f64| (a * c).max(a * d).max(b * c).max(b * d);
    let (v_lo, v_hi, dist) = if l.kind == lights::KIND_DIRECTIONAL {
        let v = -Vec3::from(l.direction).as_dvec3();
        (v, v, 1.0)
    } else {
        let p = Vec3::from(l.position).as_dvec3();
        let (v_lo, v_hi) = (p - pos.1.as_dvec3(), p - pos.0.as_dvec3());
        (v_lo, v_hi, v_lo.abs().max(v_hi.abs()).length())
    };
    let upper = most(nlo.x, nhi.x, v_lo.x, v_hi.x)
        + most(nlo.y, nhi.y, v_lo.y, v_hi.y)
        + most(nlo.z, nhi.z, v_lo.z, v_hi.z);
    upper.partial_cmp(&(-HORIZON_MARGIN * dist)) != Some(std::cmp::Ordering::Less)
}

/// Can the light reach any point of the box? Conservative.
fn reaches(l: &LightData, lo: Vec3, hi: Vec3, centre: Vec3, half: f32) -> bool {
    if l.kind == lights::KIND_DIRECTIONAL {
        return true;
    }
    let p = Vec3::from(l.position);
    if l.range > 0.0 {
        let q = p.clamp(lo, hi);
        if (q - p).length() >= l.range {
            return false;
        }
    }
    if l.kind == lights::KIND_SPOT && l.radius == 0.0 {
        // Sphere (box's bounding sphere) against the outer cone.
        let axis = Vec3::from(l.direction);
        let v = centre - p;
        let dist = v.length();
        if dist > half {
            let cos_outer = -l.cone_offset / l.cone_scale;
            let outer = cos_outer.clamp(-1.0, 1.0).acos();
            let angle = (v.dot(axis) / dist).clamp(-1.0, 1.0).acos();
            let spread = (half / dist).clamp(-1.0, 1.0).asin();
            if angle - spread > outer + 1e-4 {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod plan_test {
    use super::*;

    /// Where `above_horizon` says no, every sample of the tile gets exactly zero from the light
    /// (`lights::unshadowed` as the backends call it); tiles of one normal and of curved patches,
    /// lights just below and far below their horizon, point, spot and directional; and it says
    /// no often, and never for a light some sample has above its horizon.
    #[test]
    fn a_light_below_every_samples_horizon_adds_exactly_nothing() {
        let mut r = crate::lights::unit_stream(77);
        let (mut culled, mut kept_up) = (0, 0);
        for tile in 0..3000 {
            let base = Vec3::new(r() - 0.5, r() - 0.5, r() - 0.5) * [1e-2, 10.0, 3e3][tile % 3];
            let size = base.abs().max_element().max(1e-3) * 0.05;
            let n0 = (Vec3::new(r(), r(), r()) - 0.5).normalize();
            let curved = tile % 2 == 0;
            let (tu, tv) = crate::lights::orthonormal_basis(n0);
            let samples: Vec<(Vec3, Vec3)> = (0..TILE)
                .map(|_| {
                    // On the plane through `base` with normal n0 (a face, or a patch of one).
                    let p = base + (tu * (r() - 0.5) + tv * (r() - 0.5)) * size;
                    let wobble = if curved { 0.3 } else { 0.0 };
                    let n = (n0 + (Vec3::new(r(), r(), r()) - 0.5) * wobble).normalize();
                    (p, n)
                })
                .collect();
            let fold = |f: fn(Vec3, Vec3) -> Vec3, init: f32, k: usize| {
                samples.iter().fold(Vec3::splat(init), |m, s| {
                    f(m, if k == 0 { s.0 } else { s.1 })
                })
            };
            let pos = (
                fold(Vec3::min, f32::INFINITY, 0),
                fold(Vec3::max, f32::NEG_INFINITY, 0),
            );
            let nrm = (
                fold(Vec3::min, f32::INFINITY, 1),
                fold(Vec3::max, f32::NEG_INFINITY, 1),
            );
            // A light on the tile's back side, from a hair to far below its plane; a hair
            // above it; or anywhere.
            let hair = 10f32.powf(-6.0 + 6.0 * r()) * size;
            let across = (Vec3::new(r(), r(), r()) - 0.5) * size * 10.0;
            let at = match tile % 5 {
                4 => base + (Vec3::new(r(), r(), r()) - 0.5) * size * 20.0,
                3 => base + n0 * hair + across,
                _ => base - n0 * hair + across,
            };
            let mut l: LightData = bytemuck::Zeroable::zeroed();
            l.kind = [
                lights::KIND_POINT,
                lights::KIND_SPOT,
                lights::KIND_DIRECTIONAL,
            ][tile % 3];
            l.position = at.to_array();
            l.direction = if l.kind == lights::KIND_DIRECTIONAL {
                // Towards the light: from below the plane, a hair above it, or anywhere.
                let towards = match tile % 5 {
                    4 => (Vec3::new(r(), r(), r()) - 0.5).normalize(),
                    3 => (n0 * hair / size + tu).normalize(),
                    _ => (-n0 * hair / size + tu).normalize(),
                };
                (-towards).to_array()
            } else {
                (-n0).to_array()
            };
            l.radiant = [1.0, 2.0, 3.0];
            l.cone_scale = 1.0;
            l.cone_offset = 1.0;
            l.min_dist = 1e-4 * size;
            let lit = samples.iter().any(|&(p, n)| {
                let (to_light, d) = lights::light_vector(&l, p);
                lights::unshadowed(&l, n, to_light, d) != Vec3::ZERO
            });
            if above_horizon(&l, pos, nrm) {
                kept_up += lit as usize;
                continue;
            }
            culled += 1;
            assert!(!lit, "tile {tile}: a culled light lights a sample");
        }
        assert!(
            culled > 1000 && kept_up > 100,
            "{culled} culled, {kept_up} kept and lit"
        );
        // A sphere light is always kept (it lights samples it is partly below the horizon of).
        let mut l: LightData = bytemuck::Zeroable::zeroed();
        (l.position, l.radius, l.min_dist) = ([0.0, -1.0, 0.0], 0.5, 1e-4);
        assert!(above_horizon(
            &l,
            (Vec3::ZERO, Vec3::ZERO),
            (Vec3::Y, Vec3::Y)
        ));
    }
}
