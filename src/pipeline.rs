//! One level's bake, stage by stage: load → unwrap → plan → bvh → raster → bake → post → write.
//! Each stage is timed into the report. Nothing here computes lighting; it wires the stages.

use crate::bake::{self, Backend, BakeInput, MaterialData, cpu::CpuBackend, gpu::GpuBackend};
use crate::bvh::Occluders;
use crate::output::{self, Staging, report::*};
use crate::plan::{self, EffectPlan};
use crate::raster::{self, Samples};
use crate::scene::{self, Scene};
use crate::settings::{BackendChoice, Overrides, Quality, Settings};
use crate::unwrap::{self, Atlas};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What to bake and how.
#[derive(Clone, Debug)]
pub struct Job {
    pub input: PathBuf,
    pub out_dir: PathBuf,
    pub quality: Quality,
    pub overrides: Overrides,
    pub lights: Option<PathBuf>,
    pub backend: BackendChoice,
    pub png: bool,
    /// Progress bars on stderr (only honoured when stderr is a terminal).
    pub progress: bool,
}

/// A scene ready to bake: loaded, sidecar applied, settings resolved, unwrapped, planned.
pub struct Prepared {
    pub scene: Scene,
    pub settings: Settings,
    pub atlas: Atlas,
    pub plan: EffectPlan,
    pub input_sha256: String,
    pub timings: BTreeMap<String, f64>,
    /// Keep each sample's place on its mesh (`Samples::origins`; `lumel accuracy` needs it).
    pub trace_samples: bool,
    /// Everything the outputs depend on, hashed (the report records it; `--check` compares it).
    pub bake_key: String,
    /// The unwrap cache's key (`None` with `--keep-uvs`, which keeps no unwrap cache).
    pub unwrap_key: Option<String>,
    /// The atlas came from `STEM.unwrap.bin` rather than xatlas.
    pub unwrap_cached: bool,
    /// Where [`run`] keeps the validity cache (`STEM.validity.bin`): read if it is there, of
    /// the size these samples' verdicts take, and under their key ([`crate::validity::cache`]).
    /// Other callers (benchmarks, `lumel accuracy`) leave it unset, so their times always
    /// include validity.
    pub validity_cache: Option<PathBuf>,
}

/// Hash of everything a bake's outputs depend on: lumel's version, the level file and its
/// buffers, the lights sidecar, the effective settings and the output options.
pub fn bake_key(job: &Job, scene: &Scene, settings: &Settings, input_sha: &str) -> Result<String> {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(crate::VERSION.as_bytes());
    h.update(input_sha.as_bytes());
    // Buffers through XXH3-128 first (≈ 6 GB/s a core against sha256's ≈ 1; a level's
    // buffers run to 100 MB): the key detects change, it guards against no adversary.
    for b in &scene.source.buffers {
        h.update((b.len() as u64).to_le_bytes());
        h.update(xxhash_rust::xxh3::xxh3_128(b).to_le_bytes());
    }
    if let Some(l) = &job.lights {
        let bytes = std::fs::read(l).with_context(|| format!("{}: cannot read", l.display()))?;
        h.update(b"lights");
        h.update(&bytes);
    }
    h.update(serde_json::to_vec(settings)?);
    h.update([job.png as u8]);
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

fn unwrap_cache_path(job: &Job) -> PathBuf {
    job.out_dir
        .join(format!("{}.unwrap.bin", stem_of(&job.input)))
}

fn validity_cache_path(job: &Job) -> PathBuf {
    job.out_dir
        .join(format!("{}.validity.bin", stem_of(&job.input)))
}

fn lap(t: &mut Instant) -> f64 {
    let s = t.elapsed().as_secs_f64();
    *t = Instant::now();
    s
}

/// Load, apply the lights sidecar and resolve settings.
pub fn load_scene(job: &Job) -> Result<(Scene, Settings, String)> {
    // The input is read once, then hashed beside the load (each is one core's work).
    let bytes = scene::load::read(&job.input)?;
    let (sha, scene) = rayon::join(
        || sha256_hex(&bytes),
        || scene::load::load_from(&job.input, &bytes),
    );
    let mut scene = scene?;
    drop(bytes);
    if let Some(l) = &job.lights {
        scene::sidecar::apply(&mut scene, l)?;
    }
    let mut settings = Settings::resolve(job.quality, &job.overrides, scene.texel_density);
    if job.overrides.texel_density.is_none() && scene.texel_density.is_none() {
        fit_density(&mut scene, &mut settings);
    }
    if job.overrides.bvh_quality.is_none() {
        let rays = rays_estimate(&scene, &settings, scene.lights.len());
        settings.bvh_quality =
            crate::bvh::build_quality(rays, scene.triangle_count(), settings.bvh_quality);
    }
    Ok((scene, settings, sha))
}

/// Texels a level gets at least, and at most, when nobody chose its texel density.
const AUTO_MIN_PAGES: f64 = 0.25;
const AUTO_MAX_PAGES: f64 = 64.0;
/// The most pages a bake may need (estimated from area × density²) before it is refused.
pub const MAX_PAGES: f64 = 1024.0;

/// The presets' densities are texels per metre, right for levels in metres. A 7 mm CAD part
/// would get under one texel (xatlas then places nothing), a 50 km terrain thousands of pages:
/// without an explicit density, keep the level between a quarter page and 64 pages of texels,
/// and say so.
fn fit_density(scene: &mut Scene, settings: &mut Settings) {
    let d = settings.texel_density;
    let area = scene.baked_area(d);
    if !(area.is_finite() && area > 0.0) {
        return;
    }
    let page = (settings.page_size as f64).powi(2);
    let texels = area * (d as f64).powi(2);
    let target = if texels < AUTO_MIN_PAGES * page {
        AUTO_MIN_PAGES * page
    } else if texels > AUTO_MAX_PAGES * page {
        AUTO_MAX_PAGES * page
    } else {
        return;
    };
    let fitted = (target / area).sqrt() as f32;
    scene.warnings.push(format!(
        "{} m² of baked surface would get {texels:.0} texels at the preset's {d} texels/m; \
         texel density set to {fitted:.4} texels/m ({target:.0} texels). Set --texel-density \
         to choose",
        area as f32
    ));
    settings.texel_density = fitted;
}

pub fn prepare(job: &Job) -> Result<Prepared> {
    let mut timings = BTreeMap::new();
    let mut t = Instant::now();
    let (mut scene, settings, sha) = load_scene(job)?;
    let bake_key = bake_key(job, &scene, &settings, &sha)?;
    timings.insert("load".into(), lap(&mut t));
    let opts = unwrap::UnwrapOptions {
        texel_density: settings.texel_density,
        page_size: settings.page_size,
        padding: settings.padding,
        keep_uvs: settings.keep_uvs,
    };
    // A density far too high for the level (or a level far larger than its author meant)
    // would have xatlas pack thousands of pages for minutes: refuse it up front.
    let texels = scene.baked_area(settings.texel_density) * (settings.texel_density as f64).powi(2);
    let pages = texels / (settings.page_size as f64).powi(2);
    if pages > MAX_PAGES {
        bail!(
            "{}: {:.0} m² of baked surface at {} texels/m needs about {pages:.0} pages of {}² (more than {MAX_PAGES}); lower --texel-density or raise --page-size",
            job.input.display(),
            scene.baked_area(settings.texel_density),
            settings.texel_density,
            settings.page_size
        );
    }
    // Texel coordinates must stay well inside f32's exact-integer range (2²⁴), or xatlas's
    // rasteriser (and our UVs) lose whole texels — and at inf, xatlas never returns.
    let span = scene.diagonal() as f64 * settings.texel_density as f64;
    if !span.is_finite() || span > 1e7 {
        bail!(
            "{}: the level spans {:.3e} m; at {} texels/m that is {span:.3e} texels, beyond what f32 lightmap coordinates resolve (1e7); lower --texel-density or split the level",
            job.input.display(),
            scene.diagonal(),
            settings.texel_density
        );
    }
    // With --keep-uvs the "unwrap" only reads the asset's TEXCOORD_1, which is faster than
    // hashing the geometry for a cache key and decoding the cache (622k triangles: 0.085 s
    // against 0.11 s, and a 40 MB file written every bake): no cache.
    let unwrap_key = (!settings.keep_uvs).then(|| unwrap::cache::key(&scene, &opts));
    let cached = unwrap_key.as_ref().and_then(|key| {
        let b = std::fs::read(unwrap_cache_path(job)).ok()?;
        unwrap::cache::decode(&b, key, &scene)
    });
    let unwrap_cached = cached.is_some();
    let atlas = match cached {
        Some(a) => a,
        None => {
            let mut warnings = std::mem::take(&mut scene.warnings);
            let a = unwrap::unwrap(&scene, &opts, &mut warnings)
                .map_err(|e| anyhow!("{}: unwrap: {e:#}", job.input.display()))?;
            scene.warnings = warnings;
            a
        }
    };
    timings.insert("unwrap".into(), lap(&mut t));
    log::info!(
        "{}: loaded {} triangles, {} lights; unwrap {:.2} s → {} pages{} at {} texels/m",
        job.input.display(),
        scene.triangle_count(),
        scene.lights.len(),
        timings["unwrap"],
        atlas.pages,
        if unwrap_cached {
            " (from the unwrap cache)"
        } else {
            ""
        },
        settings.texel_density
    );
    let plan = plan::plan(&scene);
    if plan.simulated.is_empty() {
        // Not an error (the atlas and the level's UVs are still wanted), but rarely meant: a
        // level exported without its lights, or a `--lights` file forgotten.
        scene.warnings.push(format!(
            "nothing lights {}: it has no lights and no ambient, so every lightmap texel is \
             black (add KHR_lights_punctual lights, extras.lumel.ambient, or --lights FILE)",
            job.input.display()
        ));
    }
    timings.insert("plan".into(), lap(&mut t));
    Ok(Prepared {
        scene,
        settings,
        atlas,
        plan,
        input_sha256: sha,
        timings,
        trace_samples: false,
        bake_key,
        unwrap_key,
        unwrap_cached,
        validity_cache: None,
    })
}

/// Pick the backend: `auto` takes a hardware GPU when one exists, else the CPU.
pub fn choose_backend(
    choice: BackendChoice,
    warnings: &mut Vec<String>,
) -> Result<Box<dyn Backend>> {
    match choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend)),
        BackendChoice::Gpu => Ok(Box::new(GpuBackend::new(true)?)),
        BackendChoice::Auto => {
            if GpuBackend::hardware_available() {
                match GpuBackend::new(false) {
                    Ok(g) => return Ok(Box::new(g)),
                    Err(e) => warnings.push(format!(
                        "GPU backend unavailable ({e:#}); baking on the CPU"
                    )),
                }
            }
            Ok(Box::new(CpuBackend))
        }
    }
}

pub fn materials(scene: &Scene) -> Vec<MaterialData> {
    scene
        .materials
        .iter()
        .map(|m| MaterialData {
            ka: m.ka.to_array(),
            _pad0: 0.0,
            kd: m.kd.to_array(),
            _pad1: 0.0,
        })
        .collect()
}

/// The result of the lighting stages, before anything is written.
pub struct Baked {
    pub samples: Samples,
    pub texel_values: Vec<[f32; 3]>,
    pub pages: Vec<output::exr::Page>,
    pub counters: bake::Counters,
    pub backend_name: String,
    pub adapter: String,
    /// Samples and texels dropped as inside geometry (`validity`).
    pub dropped: crate::validity::Dropped,
    /// The verdicts came from the validity cache ([`Prepared::validity_cache`]).
    pub validity_cached: bool,
    /// The validity cache to write for the next bake (`None` where it was taken as it was, or
    /// where the bake keeps none).
    pub validity_cache: Option<Vec<u8>>,
}

/// Texel samples with those inside closed geometry dropped (raster, then validity) — what
/// the bake evaluates, and what `lumel inspect` counts. The probe BVH is built while raster
/// runs, as in the bake.
pub fn texel_samples(p: &Prepared) -> (Samples, crate::validity::Dropped) {
    let (mut probe, mut samples) = rayon::join(|| probe_bvh(p), || rasterize(p));
    let dropped = drop_invalid(p, &mut samples, &mut probe).dropped;
    (samples, dropped)
}

/// The BVH validity probes: every triangle, not only shadow casters, as a CPU layout at the
/// level's BVH quality — whatever the backend, so both drop the same samples — with box
/// queries for validity's neighbourhoods (dropped after validity). Where every triangle casts
/// shadows it is also the CPU backend's occluder BVH (built once).
pub fn probe_bvh(p: &Prepared) -> Occluders {
    let all_tris = plan::triangles(&p.scene, |_| true);
    Occluders::build_with_box_queries(&all_tris, cpu_layout(p), p.settings.bvh_quality)
}

/// The CPU BVH layout for this bake, from about how many rays it traces (each sample's
/// validity probes and a shadow ray per light; samples from the lightmapped area) per triangle:
/// a level with several times more triangles than its lightmap has samples skips the 8-wide
/// collapse.
pub fn cpu_layout(p: &Prepared) -> crate::bvh::Layout {
    let rays = rays_estimate(&p.scene, &p.settings, p.plan.light_data.len());
    crate::bvh::cpu_layout(rays, p.scene.triangle_count())
}

/// About how many rays a bake traces: each sample's validity probes and a shadow ray per light
/// (samples from the lightmapped area and the settings).
fn rays_estimate(scene: &Scene, settings: &Settings, lights: usize) -> f64 {
    let d = settings.texel_density as f64;
    let samples = scene.baked_area(settings.texel_density) * d * d * settings.samples as f64;
    samples * (crate::validity::PROBES as f64 + lights as f64)
}

/// The backend's occluder BVH, or `None` where the probe BVH ([`probe_bvh`]) is it: the same
/// triangles (every instance casts shadows) for a CPU backend — one build, not two. A CPU
/// backend's own BVH takes the probe BVH's layout ([`cpu_layout`]).
fn own_occluders(
    scene: &Scene,
    needs_bvh: bool,
    layout: crate::bvh::Layout,
    probe: &Occluders,
    quality: crate::bvh::BuildQuality,
) -> Option<Occluders> {
    let layout = match layout {
        crate::bvh::Layout::Bvh2 => layout,
        _ => probe.layout(),
    };
    if !needs_bvh {
        return Some(Occluders::build(&[], layout, quality));
    }
    if layout == probe.layout() && scene.instances.iter().all(|i| i.cast_shadows) {
        return None;
    }
    Some(Occluders::build(
        &plan::occluder_triangles(scene),
        layout,
        quality,
    ))
}

/// The level's texel samples (with their origins where `accuracy` traces them).
fn rasterize(p: &Prepared) -> Samples {
    if p.trace_samples {
        raster::rasterize_traced(&p.scene, &p.atlas, p.settings.samples)
    } else {
        raster::rasterize(&p.scene, &p.atlas, p.settings.samples)
    }
}

/// What validity made of a bake's samples.
struct Validity {
    dropped: crate::validity::Dropped,
    /// The verdicts came from the cache file.
    cached: bool,
    /// The cache file to write (computed verdicts, where the bake keeps a cache).
    file: Option<Vec<u8>>,
}

/// Validity on `samples` with the probe BVH, whose box queries are then dropped: where the
/// bake keeps a validity cache ([`Prepared::validity_cache`]), the verdicts from it if its key
/// is these samples', else computed and encoded for it; elsewhere simply computed.
fn drop_invalid(p: &Prepared, samples: &mut Samples, probe: &mut Occluders) -> Validity {
    use crate::validity::{cache, close_up, invalid};
    let (texel_size, scale) = (1.0 / p.settings.texel_density, p.scene.extent());
    let n = samples.samples.len();
    let key = (p.validity_cache.as_ref()).map(|_| cache::key(samples, probe, texel_size, scale));
    let cached = (p.validity_cache.as_deref().zip(key))
        .filter(|(f, _)| std::fs::metadata(f).is_ok_and(|m| m.len() == cache::file_size(n)))
        .and_then(|(f, key)| cache::decode(&std::fs::read(f).ok()?, key, n));
    let v = match cached {
        Some(bad) => {
            samples.triangles = Vec::new(); // as `invalid` leaves them
            Validity {
                dropped: close_up(samples, &bad),
                cached: true,
                file: None,
            }
        }
        None => {
            let bad = invalid(samples, probe, texel_size, scale);
            Validity {
                file: key.map(|k| cache::encode(k, &bad)),
                dropped: close_up(samples, &bad),
                cached: false,
            }
        }
    };
    probe.drop_box_queries();
    v
}

/// bvh → raster → bake → post, on the backend `choice` names (`auto` re-bakes on the CPU when
/// the GPU fails).
pub fn bake_prepared(p: &mut Prepared, choice: BackendChoice, progress: bool) -> Result<Baked> {
    let backend = choose_backend(choice, &mut p.scene.warnings)?;
    bake_prepared_on(p, backend, choice == BackendChoice::Auto, progress)
}

/// bvh → raster → bake → post on `backend`; with `cpu_fallback`, a failed GPU bake becomes a
/// warning and a CPU re-bake.
pub fn bake_prepared_on(
    p: &mut Prepared,
    mut backend: Box<dyn Backend>,
    cpu_fallback: bool,
    progress: bool,
) -> Result<Baked> {
    let needs_bvh = p.plan.variant.shadows;
    let layout = backend.layout();
    // BVH and raster need only the scene and its atlas: they are built side by side (the BVH
    // build's serial parts leave a core free). Each keeps its own time.
    let ((mut probe, own, bvh_s), (mut samples, raster_s)) = rayon::join(
        || {
            let t = Instant::now();
            let probe = probe_bvh(p);
            let own = own_occluders(&p.scene, needs_bvh, layout, &probe, p.settings.bvh_quality);
            (probe, own, t.elapsed().as_secs_f64())
        },
        || {
            let t = Instant::now();
            (rasterize(p), t.elapsed().as_secs_f64())
        },
    );
    p.timings.insert("bvh".into(), bvh_s);
    let mut t = Instant::now();
    let validity = drop_invalid(p, &mut samples, &mut probe);
    let occluders = own.as_ref().unwrap_or(&probe);
    p.timings.insert("validity".into(), lap(&mut t));
    p.timings.insert("raster".into(), raster_s);

    let tiles = plan::light_tiles(&samples.samples, &p.plan.light_data, p.settings.cull_lights);
    p.timings
        .insert("raster".into(), p.timings["raster"] + lap(&mut t));

    let mats = materials(&p.scene);
    let diag = p.scene.diagonal();
    let input = BakeInput {
        samples: &samples.samples,
        tiles: &tiles,
        lights: &p.plan.light_data,
        materials: &mats,
        ambient: p.plan.ambient.unwrap_or([0.0; 3]),
        variant: p.plan.variant,
        shadow_samples: p.settings.shadow_samples,
        adaptive_k: p.settings.adaptive_shadow_k,
        scene_scale: p.scene.extent(),
        far: 2.0 * diag + p.scene.extent(),
        occluders,
    };
    let bar = progress_bar(progress, samples.samples.len() as u64, "baking");
    let report = |done: u64, _total: u64| {
        if let Some(b) = &bar {
            b.set_position(done);
        }
    };
    let mut result = backend.bake(&input, &report);
    if result.is_err() && cpu_fallback && backend.name() == "gpu" {
        let e = result.err().unwrap();
        p.scene
            .warnings
            .push(format!("GPU bake failed ({e:#}); re-baked on the CPU"));
        backend = Box::new(CpuBackend);
        let own = own_occluders(
            &p.scene,
            needs_bvh,
            backend.layout(),
            &probe,
            p.settings.bvh_quality,
        );
        let input = BakeInput {
            occluders: own.as_ref().unwrap_or(&probe),
            ..input
        };
        result = backend.bake(&input, &report);
    }
    let out = result?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let texel_values = bake::reduce_to_texels(&samples.texels, &out.irradiance);
    p.timings.insert("bake".into(), lap(&mut t));
    let mut pages = crate::post::build_pages(
        p.atlas.pages,
        p.atlas.page_size,
        &samples.texels,
        &texel_values,
    );
    {
        use rayon::prelude::*;
        let passes = p.settings.padding + 2;
        pages
            .par_iter_mut()
            .for_each(|page| crate::post::dilate(page, passes));
    }
    p.timings.insert("post".into(), lap(&mut t));
    log::info!(
        "bake on {} ({}): {} samples, {} light evaluations, {} shadow rays; bvh {:.2} s, raster {:.2} s, bake {:.2} s, post {:.2} s",
        backend.name(),
        backend.adapter(),
        samples.samples.len(),
        out.counters.light_evaluations,
        out.counters.shadow_rays,
        p.timings["bvh"],
        p.timings["raster"],
        p.timings["bake"],
        p.timings["post"]
    );
    Ok(Baked {
        samples,
        texel_values,
        pages,
        counters: out.counters,
        backend_name: backend.name().to_string(),
        adapter: backend.adapter(),
        dropped: validity.dropped,
        validity_cached: validity.cached,
        validity_cache: validity.file,
    })
}

fn progress_bar(enabled: bool, len: u64, what: &str) -> Option<indicatif::ProgressBar> {
    if !enabled || !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template("{msg:>8} [{bar:40}] {percent:>3}% eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    b.set_message(what.to_string());
    Some(b)
}

pub fn stem_of(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "level".into())
}

/// Bake one level and write its outputs atomically.
pub fn run(job: &Job) -> Result<Report> {
    let total = Instant::now();
    let _probe = (job.backend == BackendChoice::Auto).then(crate::bake::gpu::HardwareProbe::start);
    let mut p = prepare(job)?;
    p.validity_cache = Some(validity_cache_path(job));
    let baked = bake_prepared(&mut p, job.backend, job.progress)?;
    let mut t = Instant::now();
    let (mut report, mut st) = write_outputs(job, &mut p, &baked)?;
    // The report is staged last so it can carry the write and total timings; it is committed
    // with the pages and the level, all or nothing.
    report.timings_s.insert("write".into(), lap(&mut t));
    report
        .timings_s
        .insert("total".into(), total.elapsed().as_secs_f64());
    let dir = &job.out_dir;
    let stem = stem_of(&job.input);
    report.output_sha256 = st.hashes();
    if let (false, Some(key)) = (p.unwrap_cached, &p.unwrap_key) {
        st.write(
            &unwrap_cache_path(job),
            &unwrap::cache::encode(&p.atlas, key),
        )?;
    }
    if let (Some(path), Some(bytes)) = (&p.validity_cache, &baked.validity_cache) {
        st.write(path, bytes)?;
    }
    st.write(
        &dir.join(format!("{stem}.bake.json")),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    st.commit()?;
    // Pages left over from an earlier bake with more pages would be mistaken for this one's.
    for i in baked.pages.len().. {
        let stale = dir.join(format!("{stem}_lm{i}.exr"));
        if !stale.exists() {
            break;
        }
        let _ = std::fs::remove_file(&stale);
        let _ = std::fs::remove_file(dir.join(format!("{stem}_lm{i}.png")));
    }
    // Freeing a level's samples, pages and BVH (tens of ms of unmapping for a large one) is
    // left to a thread of its own: the caller has its report now.
    let _ = std::thread::Builder::new()
        .name("lumel-free".into())
        .spawn(move || drop((p, baked)));
    Ok(report)
}

/// Stage every output but the report; returns the report (without write timings) and the
/// uncommitted staging.
fn write_outputs(job: &Job, p: &mut Prepared, baked: &Baked) -> Result<(Report, Staging)> {
    use rayon::prelude::*;
    let dir = &job.out_dir;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let stem = stem_of(&job.input);
    let mut st = Staging::new();
    let mut pages = Vec::new();
    let mut outputs = Vec::new();
    // Only previews need an exposure (a sort of every covered texel's luminance).
    let exposure = job
        .png
        .then(|| output::png::auto_exposure(&baked.pages.iter().collect::<Vec<_>>()));
    // Every file's bytes are made side by side (the pages, each in parallel blocks, beside the
    // level's export, which is one thread's work), then written side by side.
    let glb = p.scene.source.is_glb;
    let bin_name = format!("{stem}.bin");
    // Per page its EXR (and clamped values) and PNG; the level's file(s) by name.
    type Encoded = Result<((Vec<u8>, usize), Option<Vec<u8>>)>;
    type Named = Result<(Vec<(String, Vec<u8>)>, output::prune::Pruned)>;
    let (encoded, level): (Vec<Encoded>, Named) = rayon::join(
        || {
            baked
                .pages
                .par_iter()
                .map(|page| {
                    let exr = output::exr::encode_page(page, p.settings.half_float)?;
                    let png = exposure
                        .map(|e| output::png::encode_page(page, e))
                        .transpose()?;
                    Ok((exr, png))
                })
                .collect()
        },
        || {
            let (json, bin, pruned) = output::gltf::export(
                &p.scene,
                &p.atlas,
                dir,
                if glb { None } else { Some(&bin_name) },
            )?;
            match &pruned.kept_all_because {
                Some(why) => log::info!("re-export: {why}"),
                None if pruned.meshes > 0 => log::info!(
                    "re-export: left out {} source mesh{} replaced by lightmapped copies \
                     ({} accessors, {:.1} MB)",
                    pruned.meshes,
                    if pruned.meshes == 1 { "" } else { "es" },
                    pruned.accessors,
                    pruned.bytes as f64 / 1e6
                ),
                None => {}
            }
            let bytes = output::gltf::encode(&json, &bin, glb)?;
            let files = if glb {
                vec![(format!("{stem}.glb"), bytes)]
            } else if bin.is_empty() {
                vec![(format!("{stem}.gltf"), bytes)]
            } else {
                vec![(format!("{stem}.gltf"), bytes), (bin_name.clone(), bin)]
            };
            Ok((files, pruned))
        },
    );
    let mut files: Vec<(PathBuf, Vec<u8>)> = Vec::new();
    let mut clamped = 0;
    for (i, (page, e)) in baked.pages.iter().zip(encoded).enumerate() {
        let ((bytes, c), png) = e?;
        let file = format!("{stem}_lm{i}.exr");
        files.push((dir.join(&file), bytes));
        clamped += c;
        pages.push(PageInfo {
            file: file.clone(),
            width: page.width as u32,
            height: page.height as u32,
            texels_covered: page.rgba.iter().filter(|px| px[3] > 0.0).count() as u64,
        });
        outputs.push(file);
        if let Some(png) = png {
            let f = format!("{stem}_lm{i}.png");
            files.push((dir.join(&f), png));
            outputs.push(f);
        }
    }
    if clamped > 0 {
        p.scene.warnings.push(format!(
            "{clamped} values above 65504 were clamped for half-float output"
        ));
    }
    let (level, reexport) = level?;
    for (f, bytes) in level {
        files.push((dir.join(&f), bytes));
        outputs.push(f);
    }
    st.write_all(&files)?;
    drop(files);
    let report = Report {
        lumel_version: crate::VERSION.to_string(),
        input: Input {
            path: job.input.display().to_string(),
            sha256: p.input_sha256.clone(),
        },
        settings: p.settings.clone(),
        backend: BackendInfo {
            name: baked.backend_name.clone(),
            adapter: baked.adapter.clone(),
        },
        pages,
        effects: Effects {
            simulated: p.plan.simulated.clone(),
            skipped: p.plan.skipped.clone(),
        },
        stats: Stats {
            triangles: p.scene.triangle_count() as u64,
            lights: p.scene.lights.len() as u64,
            texels: baked.samples.texels.len() as u64,
            samples: baked.samples.samples.len() as u64,
            light_evaluations: baked.counters.light_evaluations,
            shadow_rays: baked.counters.shadow_rays,
            degenerate_triangles_dropped: p.scene.degenerate_dropped as u64,
            instances_sharing_charts: p.atlas.shared_charts as u64,
            invalid_samples: baked.dropped.samples,
            invalid_texels: baked.dropped.texels,
        },
        timings_s: p.timings.clone(),
        warnings: p.scene.warnings.clone(),
        reexport,
        bake_key: p.bake_key.clone(),
        unwrap_cached: p.unwrap_cached,
        validity_cached: baked.validity_cached,
        output_sha256: BTreeMap::new(),
        outputs: {
            let mut o = outputs.clone();
            o.push(format!("{stem}.bake.json"));
            o
        },
    };
    Ok((report, st))
}

/// Whether a level's outputs are up to date.
#[derive(Debug)]
pub enum Status {
    /// The report's key matches and every output is there, unmodified: its report.
    Fresh(serde_json::Value),
    /// Outputs exist but would change (or were modified): why.
    Stale(String),
    /// No report.
    Missing,
}

/// Compare the outputs in `job.out_dir` with what a bake of `job` would write, without baking.
pub fn status(job: &Job) -> Result<Status> {
    let (scene, settings, sha) = load_scene(job)?;
    let key = bake_key(job, &scene, &settings, &sha)?;
    let stem = stem_of(&job.input);
    let path = job.out_dir.join(format!("{stem}.bake.json"));
    let Ok(bytes) = std::fs::read(&path) else {
        return Ok(Status::Missing);
    };
    let Ok(report) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
        return Ok(Status::Stale(format!(
            "{} is not a bake report",
            path.display()
        )));
    };
    if report["bake_key"].as_str() != Some(key.as_str()) {
        return Ok(Status::Stale(
            "the level, its lights, the settings or lumel's version changed".into(),
        ));
    }
    let Some(files) = report["output_sha256"].as_object() else {
        return Ok(Status::Stale("the report lists no output hashes".into()));
    };
    for (name, want) in files {
        let f = job.out_dir.join(name);
        match std::fs::read(&f) {
            Err(_) => return Ok(Status::Stale(format!("{} is missing", f.display()))),
            Ok(b) if Some(sha256_hex(&b).as_str()) != want.as_str() => {
                return Ok(Status::Stale(format!("{} was modified", f.display())));
            }
            Ok(_) => {}
        }
    }
    Ok(Status::Fresh(report))
}
