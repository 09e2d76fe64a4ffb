//! `lumel accuracy`: what accuracy costs in time, measured on the user's own level.
//!
//! Bakes a reference (the `reference` preset, overridden by whatever settings the user names),
//! then a ladder of cheaper settings — the presets, and one series per knob with the other knobs
//! at the reference's values — and measures every run against the reference on the same
//! surface points. A run on the reference's atlas (same texel density and
//! page size: the unwrap is deterministic) is compared texel for texel; a run at another density
//! is read through its own UVs at the reference samples' surface points, bilinearly, the way a
//! GPU samples the lightmap. Writes `accuracy.md`, `accuracy.json` (DESIGN.md) and
//! `accuracy.png` (log-log error against time), atomically.

use crate::output::Staging;
use crate::output::exr::Page;
use crate::pipeline::{self, Baked, Job, Prepared};
use crate::raster::Origin;
use crate::settings::{BackendChoice, Overrides, Quality, Settings};
use anyhow::{Context, Result};
use glam::Vec2;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One rung of a ladder: a knob's name, its value, and the settings it bakes with.
#[derive(Clone, Debug)]
pub struct Step {
    pub series: &'static str,
    pub label: String,
    pub quality: Quality,
    pub overrides: Overrides,
}

#[derive(Clone, Debug, Serialize)]
pub struct Run {
    pub series: String,
    pub label: String,
    pub settings: Option<Settings>,
    pub time_s: f64,
    pub rmse: f64,
    pub rel_rmse: f64,
    pub max_abs: f64,
    pub p99_abs: f64,
    pub texels: usize,
    pub shadow_rays: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Reference {
    pub settings: Settings,
    pub time_s: f64,
    pub texels: usize,
    pub samples: usize,
    pub shadow_rays: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Sweep {
    pub scene: String,
    pub backend: String,
    pub reference: Reference,
    pub runs: Vec<Run>,
    /// Series left out, and why (e.g. no sphere lights: shadow samples change nothing).
    pub notes: Vec<String>,
}

/// What the user asks for.
pub struct Request {
    pub scene: PathBuf,
    pub lights: Option<PathBuf>,
    pub backend: BackendChoice,
    /// The reference's preset (`reference` unless the user names another) and its settings.
    pub reference_quality: Quality,
    pub reference: Overrides,
    /// Shared by every run (page size, kept UVs).
    pub shared: Overrides,
    /// Series to run (empty: all that apply).
    pub series: Vec<String>,
}

pub const SERIES: [&str; 5] = [
    "preset",
    "samples",
    "shadow_samples",
    "adaptive",
    "texel_density",
];

/// The ladders. `preset` bakes the presets as they are; every other series varies one knob
/// with the rest held at the reference's values, so its error is that knob's alone.
pub fn ladder(reference: &Settings, has_sphere_lights: bool, notes: &mut Vec<String>) -> Vec<Step> {
    let base = Overrides {
        texel_density: Some(reference.texel_density),
        samples: Some(reference.samples),
        shadow_samples: Some(reference.shadow_samples),
        adaptive_shadow_k: Some(reference.adaptive_shadow_k),
        bvh_quality: Some(reference.bvh_quality),
        ..Default::default()
    };
    let q = reference.quality;
    let mut steps = Vec::new();
    for p in [Quality::Draft, Quality::Normal, Quality::High] {
        steps.push(Step {
            series: "preset",
            label: format!("{p:?}").to_lowercase(),
            quality: p,
            overrides: Overrides::default(),
        });
    }
    let mut push = |series, label: String, o: Overrides| {
        steps.push(Step {
            series,
            label,
            quality: q,
            overrides: o,
        })
    };
    for n in [1, 2, 4, 8, 16]
        .into_iter()
        .filter(|&n| n < reference.samples)
    {
        push(
            "samples",
            format!("{n} samples/texel"),
            Overrides {
                samples: Some(n),
                ..base.clone()
            },
        );
    }
    if has_sphere_lights {
        for n in [1, 2, 4, 8, 16, 64]
            .into_iter()
            .filter(|&n| n < reference.shadow_samples)
        {
            push(
                "shadow_samples",
                format!("{n} shadow rays"),
                Overrides {
                    shadow_samples: Some(n),
                    adaptive_shadow_k: Some(0),
                    ..base.clone()
                },
            );
        }
        for k in [2, 4, 8]
            .into_iter()
            .filter(|&k| k < reference.shadow_samples && k != reference.adaptive_shadow_k)
        {
            push(
                "adaptive",
                format!("adaptive k={k}"),
                Overrides {
                    adaptive_shadow_k: Some(k),
                    ..base.clone()
                },
            );
        }
    } else {
        notes.push(
            "shadow_samples, adaptive: the level has no sphere lights (extras.lumel.radius), so \
             shadow rays per sample change nothing"
                .into(),
        );
    }
    for f in [0.125f32, 0.25, 0.5] {
        let d = reference.texel_density * f;
        push(
            "texel_density",
            format!("{d} texels/m"),
            Overrides {
                texel_density: Some(d),
                ..base.clone()
            },
        );
    }
    steps
}

fn job(req: &Request, quality: Quality, overrides: Overrides) -> Job {
    Job {
        input: req.scene.clone(),
        out_dir: std::env::temp_dir(),
        quality,
        overrides,
        lights: req.lights.clone(),
        backend: req.backend,
        png: false,
        progress: false,
    }
}

fn merge(step: &Overrides, shared: &Overrides) -> Overrides {
    Overrides {
        page_size: step.page_size.or(shared.page_size),
        keep_uvs: step.keep_uvs || shared.keep_uvs,
        ..step.clone()
    }
}

/// Bake to values in memory; the time covers load to post (everything but writing files).
fn bake(job: &Job, traced: bool) -> Result<(Prepared, Baked, f64)> {
    let t = Instant::now();
    let mut p = pipeline::prepare(job)?;
    p.trace_samples = traced;
    let b = pipeline::bake_prepared(&mut p, job.backend, false)?;
    Ok((p, b, t.elapsed().as_secs_f64()))
}

/// Bilinear read of a page at texel coordinates `uv` (texel centres at i + ½, edges clamped).
pub fn bilinear(page: &Page, uv: Vec2) -> [f32; 3] {
    let (w, h) = (page.width as i64, page.height as i64);
    let x = uv.x - 0.5;
    let y = uv.y - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |i: i64, j: i64| {
        let p = page.rgba[(j.clamp(0, h - 1) * w + i.clamp(0, w - 1)) as usize];
        [p[0], p[1], p[2]]
    };
    let (i, j) = (x0 as i64, y0 as i64);
    let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1));
    let mut out = [0.0; 3];
    for k in 0..3 {
        let top = a[k] + (b[k] - a[k]) * fx;
        let bot = c[k] + (d[k] - c[k]) * fx;
        out[k] = top + (bot - top) * fy;
    }
    out
}

/// A face's page and UV triangle in some atlas.
type PlacedFace = (u32, [Vec2; 3]);

/// Values of `run` at the reference's texels: texel for texel on the same atlas, else the
/// average over each reference texel's sample points, read bilinearly through `run`'s UVs.
fn values_at_reference(
    ref_b: &Baked,
    origins: &[Origin],
    p: &Prepared,
    b: &Baked,
) -> Vec<[f32; 3]> {
    let same = ref_b.samples.texels.len() == b.samples.texels.len()
        && ref_b
            .samples
            .texels
            .iter()
            .zip(&b.samples.texels)
            .all(|(r, t)| (r.page, r.x, r.y) == (t.page, t.x, t.y));
    if same {
        return b.texel_values.clone();
    }
    // (instance, face) → (page, UV triangle) in the run's atlas.
    let mut faces: Vec<Vec<Option<PlacedFace>>> = p
        .scene
        .instances
        .iter()
        .map(|i| vec![None; i.triangles.len()])
        .collect();
    for iu in &p.atlas.instances {
        for (t, &f) in iu.triangles.iter().zip(&iu.faces) {
            let v = t.map(|k| iu.vertices[k as usize]);
            faces[iu.instance][f as usize] = Some((v[0].page, v.map(|v| v.uv)));
        }
    }
    ref_b
        .samples
        .texels
        .iter()
        .map(|t| {
            let mut sum = [0.0f64; 3];
            let mut n = 0;
            for o in &origins[t.first as usize..(t.first + t.count) as usize] {
                if let Some((page, uv)) = faces[o.instance as usize][o.face as usize] {
                    let q = uv[0] * o.bary[0] + uv[1] * o.bary[1] + uv[2] * o.bary[2];
                    let v = bilinear(&b.pages[page as usize], q);
                    for k in 0..3 {
                        sum[k] += v[k] as f64;
                    }
                    n += 1;
                }
            }
            let n = n.max(1) as f64;
            sum.map(|s| (s / n) as f32)
        })
        .collect()
}

/// RMSE, relative RMSE, max and 99th-percentile absolute error over every channel of every
/// reference texel.
pub fn errors(reference: &[[f32; 3]], run: &[[f32; 3]]) -> (f64, f64, f64, f64) {
    let mut abs: Vec<f64> = Vec::with_capacity(reference.len() * 3);
    let (mut se, mut sr) = (0.0f64, 0.0f64);
    for (r, v) in reference.iter().zip(run) {
        for k in 0..3 {
            let e = v[k] as f64 - r[k] as f64;
            se += e * e;
            sr += (r[k] as f64).powi(2);
            abs.push(e.abs());
        }
    }
    let n = abs.len().max(1) as f64;
    let rmse = (se / n).sqrt();
    let rms_ref = (sr / n).sqrt();
    abs.sort_by(f64::total_cmp);
    let max = abs.last().copied().unwrap_or(0.0);
    let p99 = abs
        .get(((abs.len() as f64 * 0.99).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(0.0);
    let rel = if rms_ref > 0.0 { rmse / rms_ref } else { 0.0 };
    (rmse, rel, max, p99)
}

/// Run the sweep; `progress` hears about each run as it finishes.
pub fn sweep(req: &Request, progress: &dyn Fn(&str)) -> Result<Sweep> {
    let ref_job = job(
        req,
        req.reference_quality,
        merge(&req.reference, &req.shared),
    );
    progress("reference");
    let (ref_p, ref_b, ref_t) = bake(&ref_job, true).context("reference bake")?;
    let origins = ref_b.samples.origins.clone();
    let has_sphere = ref_p.scene.lights.iter().any(|l| l.radius > 0.0);
    let mut notes = Vec::new();
    let steps: Vec<Step> = ladder(&ref_p.settings, has_sphere, &mut notes)
        .into_iter()
        .filter(|s| req.series.is_empty() || req.series.iter().any(|x| x == s.series))
        .collect();
    let mut runs = Vec::new();
    for s in &steps {
        progress(&format!("{}: {}", s.series, s.label));
        let j = job(req, s.quality, merge(&s.overrides, &req.shared));
        let run = match bake(&j, false) {
            Ok((p, b, t)) => {
                let v = values_at_reference(&ref_b, &origins, &p, &b);
                let (rmse, rel_rmse, max_abs, p99_abs) = errors(&ref_b.texel_values, &v);
                Run {
                    series: s.series.into(),
                    label: s.label.clone(),
                    settings: Some(p.settings.clone()),
                    time_s: t,
                    rmse,
                    rel_rmse,
                    max_abs,
                    p99_abs,
                    texels: b.samples.texels.len(),
                    shadow_rays: b.counters.shadow_rays,
                    error: None,
                }
            }
            Err(e) => Run {
                series: s.series.into(),
                label: s.label.clone(),
                settings: None,
                time_s: 0.0,
                rmse: f64::NAN,
                rel_rmse: f64::NAN,
                max_abs: f64::NAN,
                p99_abs: f64::NAN,
                texels: 0,
                shadow_rays: 0,
                error: Some(format!("{e:#}")),
            },
        };
        runs.push(run);
    }
    Ok(Sweep {
        scene: req.scene.display().to_string(),
        backend: ref_b.backend_name.clone(),
        reference: Reference {
            settings: ref_p.settings.clone(),
            time_s: ref_t,
            texels: ref_b.samples.texels.len(),
            samples: ref_b.samples.samples.len(),
            shadow_rays: ref_b.counters.shadow_rays,
        },
        runs,
        notes,
    })
}

/// The Markdown table.
pub fn markdown(s: &Sweep) -> String {
    let mut out = format!(
        "# Accuracy against time: {}\n\nReference: `{:?}` preset settings (texel density {}, {} samples/texel, {} shadow rays, adaptive k={}), {} texels, {:.2} s on the {} backend.\nErrors are over every colour channel of every reference texel, in the lightmap's units.\n\n",
        s.scene,
        s.reference.settings.quality,
        s.reference.settings.texel_density,
        s.reference.settings.samples,
        s.reference.settings.shadow_samples,
        s.reference.settings.adaptive_shadow_k,
        s.reference.texels,
        s.reference.time_s,
        s.backend
    );
    out.push_str(
        "| series | setting | time s | × ref time | RMSE | rel. RMSE | p99 abs | max abs |\n",
    );
    out.push_str("|---|---|---:|---:|---:|---:|---:|---:|\n");
    for r in &s.runs {
        if let Some(e) = &r.error {
            out.push_str(&format!(
                "| {} | {} | failed: {e} | | | | | |\n",
                r.series, r.label
            ));
            continue;
        }
        out.push_str(&format!(
            "| {} | {} | {:.3} | {:.3} | {:.3e} | {:.2e} | {:.3e} | {:.3e} |\n",
            r.series,
            r.label,
            r.time_s,
            r.time_s / s.reference.time_s.max(1e-9),
            r.rmse,
            r.rel_rmse,
            r.p99_abs,
            r.max_abs
        ));
    }
    for n in &s.notes {
        out.push_str(&format!("\nNot run: {n}.\n"));
    }
    out
}

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Log-log plot of relative RMSE against time, one line per series, as PNG bytes.
pub fn plot(s: &Sweep) -> Result<Vec<u8>> {
    use plotters::prelude::*;
    // Registering twice is harmless (the map entry is kept).
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    let (w, h) = (1000u32, 680u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    // Errors of exactly 0 (a run equal to the reference) sit on the plot's floor.
    let floor = 1e-7;
    let pts: Vec<(&Run, f64, f64)> = s
        .runs
        .iter()
        .filter(|r| r.error.is_none() && r.time_s > 0.0)
        .map(|r| (r, r.time_s, r.rel_rmse.max(floor)))
        .collect();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let (mut tx0, mut tx1, mut ey0, mut ey1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(_, t, e) in &pts {
            tx0 = tx0.min(t);
            tx1 = tx1.max(t);
            ey0 = ey0.min(e);
            ey1 = ey1.max(e);
        }
        if pts.is_empty() {
            (tx0, tx1, ey0, ey1) = (0.1, 1.0, 1e-3, 1.0);
        }
        let (tx0, tx1) = (tx0 / 1.5, tx1 * 1.5);
        let (ey0, ey1) = (ey0 / 2.0, ey1 * 2.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "lumel accuracy: {}",
                    Path::new(&s.scene)
                        .file_name()
                        .map_or(s.scene.clone(), |f| f.to_string_lossy().into_owned())
                ),
                ("sans-serif", 26),
            )
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d((tx0..tx1).log_scale(), (ey0..ey1).log_scale())
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_labels(8)
            .y_labels(8)
            .x_label_formatter(&|v| format!("{v:.3}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .light_line_style(RGBColor(235, 235, 235))
            .x_desc("bake time, s (log)")
            .y_desc("relative RMSE vs reference (log)")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        let colours = [
            RGBColor(31, 119, 180),
            RGBColor(255, 127, 14),
            RGBColor(44, 160, 44),
            RGBColor(214, 39, 40),
            RGBColor(148, 103, 189),
        ];
        for (k, series) in SERIES.iter().enumerate() {
            let line: Vec<(f64, f64)> = pts
                .iter()
                .filter(|(r, _, _)| r.series == *series)
                .map(|&(_, t, e)| (t, e))
                .collect();
            if line.is_empty() {
                continue;
            }
            let c = colours[k % colours.len()];
            chart
                .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))
                .map_err(|e| anyhow::anyhow!("plot: {e}"))?
                .label(*series)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                });
            chart
                .draw_series(line.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).context("plot buffer")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    Ok(png)
}

/// Write the three files into `dir`, all or nothing.
pub fn write(s: &Sweep, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut st = Staging::new();
    st.write(&dir.join("accuracy.md"), markdown(s).as_bytes())?;
    st.write(&dir.join("accuracy.json"), &serde_json::to_vec_pretty(s)?)?;
    st.write(&dir.join("accuracy.png"), &plot(s)?)?;
    st.commit()
}
