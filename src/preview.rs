//! `lumel preview`: a picture of a baked level — lightmap × base colour, tonemapped — so an
//! artist sees the bake without an engine.
//!
//! Reads the re-exported level (`OUT/STEM.gltf|glb`, TEXCOORD_1 and `extras.lumel.lightmap`)
//! and its pages (`OUT/STEM_lmN.exr`), and draws it with a small CPU rasteriser (z-buffer,
//! perspective-correct UVs, bilinear lightmap reads): it runs the same on a build server with no
//! GPU as on a workstation. The camera is the level's first glTF camera, or `--camera`, or one
//! that frames the whole level from above a corner.

use crate::output::exr::{Page, read_page};
use anyhow::{Context, Result, anyhow, bail};
use glam::{Mat4, Vec2, Vec3, Vec4};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A view: eye, target, vertical field of view (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub yfov: f32,
}

impl Camera {
    /// `x,y,z:tx,ty,tz[:fov_degrees]`
    pub fn parse(s: &str) -> Result<Camera> {
        let parts: Vec<&str> = s.split(':').collect();
        let v = |t: &str| -> Result<Vec3> {
            let c: Vec<f32> = t
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|_| anyhow!("--camera: '{t}' is not x,y,z"))?;
            match c[..] {
                [x, y, z] if x.is_finite() && y.is_finite() && z.is_finite() => {
                    Ok(Vec3::new(x, y, z))
                }
                _ => bail!("--camera: '{t}' is not x,y,z"),
            }
        };
        if !(2..=3).contains(&parts.len()) {
            bail!("--camera takes EYE:TARGET[:FOV], e.g. 0,5,10:0,0,0:60");
        }
        let yfov = match parts.get(2) {
            Some(f) => f
                .parse::<f32>()
                .ok()
                .filter(|f| *f > 1.0 && *f < 179.0)
                .ok_or_else(|| anyhow!("--camera: field of view '{f}' must be 1 to 179 degrees"))?
                .to_radians(),
            None => 55f32.to_radians(),
        };
        let (eye, target) = (v(parts[0])?, v(parts[1])?);
        if (eye - target).length() <= 0.0 {
            bail!("--camera: eye and target are the same point");
        }
        Ok(Camera { eye, target, yfov })
    }

    fn view(&self) -> Mat4 {
        let f = (self.target - self.eye).normalize();
        let up = if f.cross(Vec3::Y).length() < 1e-3 {
            Vec3::NEG_Z
        } else {
            Vec3::Y
        };
        look_at(self.eye, self.target, up)
    }
}

/// Right-handed view matrix: the camera at `eye` looks down −Z towards `target`.
fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Mat4 {
    let f = (target - eye).normalize();
    let s = f.cross(up).normalize();
    let u = s.cross(f);
    Mat4::from_cols(
        Vec4::new(s.x, u.x, -f.x, 0.0),
        Vec4::new(s.y, u.y, -f.y, 0.0),
        Vec4::new(s.z, u.z, -f.z, 0.0),
        Vec4::new(-s.dot(eye), -u.dot(eye), f.dot(eye), 1.0),
    )
}

/// Right-handed perspective projection, depth 0 (near) to 1 (far), w = view-space distance.
fn perspective(yfov: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    let h = 1.0 / (0.5 * yfov).tan();
    let r = far / (near - far);
    Mat4::from_cols(
        Vec4::new(h / aspect, 0.0, 0.0, 0.0),
        Vec4::new(0.0, h, 0.0, 0.0),
        Vec4::new(0.0, 0.0, r, -1.0),
        Vec4::new(0.0, 0.0, r * near, 0.0),
    )
}

struct Tri {
    p: [Vec3; 3],
    uv: [Vec2; 3],
    page: Option<usize>,
    colour: Vec3,
}

/// The level's triangles in world space, with lightmap UVs, pages and base colours; and the
/// first camera, if any.
fn load_level(path: &Path) -> Result<(Vec<Tri>, Option<Camera>)> {
    let name = path.display().to_string();
    let g = gltf::Gltf::open(path).map_err(|e| anyhow!("{name}: {e}"))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf::import_buffers(&g.document, Some(base), g.blob.clone())
        .map_err(|e| anyhow!("{name}: buffers: {e}"))?;
    let mut tris = Vec::new();
    let mut camera = None;
    let page_of = |extras: &Option<Box<serde_json::value::RawValue>>| -> Option<usize> {
        let v: serde_json::Value = serde_json::from_str(extras.as_ref()?.get()).ok()?;
        v["lumel"]["lightmap"]["page"].as_u64().map(|p| p as usize)
    };
    let scene = g
        .document
        .default_scene()
        .or_else(|| g.document.scenes().next())
        .ok_or_else(|| anyhow!("{name}: no scene"))?;
    let mut stack: Vec<(gltf::Node, Mat4)> = scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
    while let Some((node, parent)) = stack.pop() {
        let m = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if camera.is_none()
            && let Some(c) = node.camera()
            && let gltf::camera::Projection::Perspective(p) = c.projection()
        {
            let eye = m.transform_point3(Vec3::ZERO);
            let fwd = m.transform_vector3(Vec3::NEG_Z);
            camera = Some(Camera {
                eye,
                target: eye + fwd,
                yfov: p.yfov(),
            });
        }
        if let Some(mesh) = node.mesh() {
            for (pi, prim) in mesh.primitives().enumerate() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let what = format!("{name}: mesh {} primitive {pi}", mesh.index());
                let r = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let pos: Vec<Vec3> = r
                    .read_positions()
                    .ok_or_else(|| anyhow!("{what}: no POSITION"))?
                    .map(|p| m.transform_point3(Vec3::from(p)))
                    .collect();
                let uv: Option<Vec<Vec2>> = r
                    .read_tex_coords(1)
                    .map(|t| t.into_f32().map(Vec2::from).collect());
                let idx: Vec<u32> = match r.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..pos.len() as u32).collect(),
                };
                let page = page_of(prim.extras()).or_else(|| page_of(node.extras()));
                let c = prim.material().pbr_metallic_roughness().base_color_factor();
                let colour = Vec3::new(c[0], c[1], c[2]);
                for t in idx.chunks_exact(3) {
                    let k = [t[0] as usize, t[1] as usize, t[2] as usize];
                    if k.iter().any(|&k| k >= pos.len()) {
                        bail!("{what}: index past the end of POSITION");
                    }
                    let uvs = match &uv {
                        Some(u) if k.iter().all(|&k| k < u.len()) => k.map(|k| u[k]),
                        _ => [Vec2::ZERO; 3],
                    };
                    tris.push(Tri {
                        p: k.map(|k| pos[k]),
                        uv: uvs,
                        page: if uv.is_some() { page } else { None },
                        colour,
                    });
                }
            }
        }
        for c in node.children() {
            stack.push((c, m));
        }
    }
    Ok((tris, camera))
}

/// A camera framing every triangle, from above the (+x, +z) corner.
pub fn default_camera(lo: Vec3, hi: Vec3, aspect: f32) -> Camera {
    let c = (lo + hi) * 0.5;
    let r = ((hi - lo).length() * 0.5).max(1e-6);
    let yfov = 55f32.to_radians();
    let fov = yfov.min(2.0 * ((yfov * 0.5).tan() * aspect).atan());
    let dist = r / (fov * 0.5).sin();
    Camera {
        eye: c + Vec3::new(0.6, 0.7, 0.8).normalize() * dist,
        target: c,
        yfov,
    }
}

pub struct Image {
    pub width: u32,
    pub height: u32,
    /// Linear RGB before tonemapping.
    pub rgb: Vec<Vec3>,
    /// Which pixels show geometry.
    pub covered: Vec<bool>,
}

/// Render `tris` (bounded by `lo`, `hi`) lit by `pages`.
fn render(
    tris: &[Tri],
    (lo, hi): (Vec3, Vec3),
    pages: &BTreeMap<usize, Page>,
    cam: &Camera,
    (w, h): (u32, u32),
) -> Image {
    let far = (hi - lo).length() + (cam.eye - (lo + hi) * 0.5).length() * 2.0 + 1.0;
    let near = (far * 1e-5).max(1e-6);
    let proj = perspective(cam.yfov, w as f32 / h as f32, near, far);
    let vp = proj * cam.view();
    let n = (w * h) as usize;
    let mut depth = vec![f32::INFINITY; n];
    let mut rgb = vec![Vec3::ZERO; n];
    let mut covered = vec![false; n];
    for t in tris {
        // Clip against the near plane (w > near), as a polygon of (clip position, uv).
        let mut poly: Vec<(Vec4, Vec2)> = Vec::with_capacity(4);
        let clip: Vec<(Vec4, Vec2)> = (0..3).map(|k| (vp * t.p[k].extend(1.0), t.uv[k])).collect();
        for k in 0..3 {
            let (a, b) = (clip[k], clip[(k + 1) % 3]);
            let (ia, ib) = (a.0.w > near, b.0.w > near);
            if ia {
                poly.push(a);
            }
            if ia != ib {
                let s = (near - a.0.w) / (b.0.w - a.0.w);
                poly.push((a.0 + (b.0 - a.0) * s, a.1 + (b.1 - a.1) * s));
            }
        }
        if poly.len() < 3 {
            continue;
        }
        // Screen positions, 1/w and uv/w for perspective-correct interpolation.
        let sv: Vec<(Vec2, f32, f32, Vec2)> = poly
            .iter()
            .map(|(c, uv)| {
                let iw = 1.0 / c.w;
                let ndc = c.truncate() * iw;
                let s = Vec2::new(
                    (ndc.x + 1.0) * 0.5 * w as f32,
                    (1.0 - ndc.y) * 0.5 * h as f32,
                );
                (s, ndc.z, iw, *uv * iw)
            })
            .collect();
        for k in 1..sv.len() - 1 {
            let v = [sv[0], sv[k], sv[k + 1]];
            let area = (v[1].0 - v[0].0).perp_dot(v[2].0 - v[0].0);
            if area.abs() < 1e-12 {
                continue;
            }
            let bmin = v.iter().fold(Vec2::splat(f32::INFINITY), |a, x| a.min(x.0));
            let bmax = v
                .iter()
                .fold(Vec2::splat(f32::NEG_INFINITY), |a, x| a.max(x.0));
            let x0 = bmin.x.floor().max(0.0) as u32;
            let y0 = bmin.y.floor().max(0.0) as u32;
            let x1 = (bmax.x.ceil().max(0.0) as u32).min(w);
            let y1 = (bmax.y.ceil().max(0.0) as u32).min(h);
            for y in y0..y1 {
                for x in x0..x1 {
                    let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let b0 = (v[1].0 - q).perp_dot(v[2].0 - q) / area;
                    let b1 = (v[2].0 - q).perp_dot(v[0].0 - q) / area;
                    let b2 = 1.0 - b0 - b1;
                    if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                        continue;
                    }
                    let z = b0 * v[0].1 + b1 * v[1].1 + b2 * v[2].1;
                    let i = (y * w + x) as usize;
                    if z >= depth[i] || z < 0.0 {
                        continue;
                    }
                    depth[i] = z;
                    covered[i] = true;
                    let iw = b0 * v[0].2 + b1 * v[1].2 + b2 * v[2].2;
                    let uv = (v[0].3 * b0 + v[1].3 * b1 + v[2].3 * b2) / iw;
                    let light = match t.page.and_then(|p| pages.get(&p)) {
                        Some(pg) => {
                            let s = Vec2::new(pg.width as f32, pg.height as f32);
                            Vec3::from(crate::accuracy::bilinear(pg, uv * s))
                        }
                        None => Vec3::ZERO,
                    };
                    rgb[i] = light * t.colour;
                }
            }
        }
    }
    Image {
        width: w,
        height: h,
        rgb,
        covered,
    }
}

/// Tonemapped sRGB bytes: exposure puts the 99th percentile of covered pixels at 1.
pub fn tonemap(img: &Image) -> image::RgbImage {
    let exposure = crate::output::png::exposure_for(
        img.rgb
            .iter()
            .zip(&img.covered)
            .filter(|(_, c)| **c)
            .map(|(p, _)| p.to_array()),
    );
    let mut out = image::RgbImage::new(img.width, img.height);
    for (i, (p, c)) in img.rgb.iter().zip(&img.covered).enumerate() {
        let px = if *c {
            [p.x, p.y, p.z].map(|v| crate::output::png::tonemap(v, exposure))
        } else {
            [24, 24, 28]
        };
        out.put_pixel(i as u32 % img.width, i as u32 / img.width, image::Rgb(px));
    }
    out
}

/// What `lumel preview` did.
#[derive(serde::Serialize)]
pub struct Preview {
    pub output: PathBuf,
    pub width: u32,
    pub height: u32,
    pub camera: [f32; 7],
    pub triangles: usize,
    pub pages: usize,
}

/// Render `level` to `out` (PNG, written atomically).
pub fn run(level: &Path, out: &Path, camera: Option<Camera>, size: (u32, u32)) -> Result<Preview> {
    let (tris, gltf_cam) = load_level(level)?;
    if tris.is_empty() {
        bail!("{}: no triangles to draw", level.display());
    }
    let stem = level
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = level.parent().unwrap_or(Path::new("."));
    let mut pages = BTreeMap::new();
    for p in tris.iter().filter_map(|t| t.page) {
        if let std::collections::btree_map::Entry::Vacant(e) = pages.entry(p) {
            let f = dir.join(format!("{stem}_lm{p}.exr"));
            e.insert(read_page(&f).with_context(|| format!("{}: lightmap page", f.display()))?);
        }
    }
    if pages.is_empty() {
        bail!(
            "{}: no primitive has a lightmap (extras.lumel.lightmap and TEXCOORD_1): is this a level lumel baked?",
            level.display()
        );
    }
    let (lo, hi) = tris.iter().flat_map(|t| t.p).fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(a, b), p| (a.min(p), b.max(p)),
    );
    let cam = camera
        .or(gltf_cam)
        .unwrap_or_else(|| default_camera(lo, hi, size.0 as f32 / size.1 as f32));
    let img = tonemap(&render(&tris, (lo, hi), &pages, &cam, size));
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).with_context(|| format!("{}: cannot create", d.display()))?;
    }
    let mut st = crate::output::Staging::new();
    st.write(out, &png)?;
    st.commit()?;
    Ok(Preview {
        output: out.to_path_buf(),
        width: size.0,
        height: size.1,
        camera: [
            cam.eye.x,
            cam.eye.y,
            cam.eye.z,
            cam.target.x,
            cam.target.y,
            cam.target.z,
            cam.yfov.to_degrees(),
        ],
        triangles: tris.len(),
        pages: pages.len(),
    })
}

#[cfg(test)]
mod preview_test {
    use super::*;

    #[test]
    fn camera_flag_parses_and_rejects() {
        let c = Camera::parse("0,5,10:0,0,0:60").unwrap();
        assert_eq!(c.eye, Vec3::new(0.0, 5.0, 10.0));
        assert!((c.yfov - 60f32.to_radians()).abs() < 1e-6);
        assert!(Camera::parse("0,5:0,0,0").is_err());
        assert!(Camera::parse("1,1,1:1,1,1").is_err());
        assert!(Camera::parse("0,5,10:0,0,0:0").is_err());
    }

    #[test]
    fn default_camera_sees_every_corner() {
        let (lo, hi) = (Vec3::new(-3.0, 0.0, -1.0), Vec3::new(5.0, 2.0, 4.0));
        let cam = default_camera(lo, hi, 16.0 / 9.0);
        let vp = perspective(cam.yfov, 16.0 / 9.0, 0.01, 1e3) * cam.view();
        for i in 0..8 {
            let p = Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            );
            let c = vp * p.extend(1.0);
            let n = c.truncate() / c.w;
            assert!(
                c.w > 0.0 && n.x.abs() <= 1.0 && n.y.abs() <= 1.0,
                "{p} → {n}"
            );
        }
    }
}
