//! Command-line interface: flags → [`Job`]s → the pipeline. Exit status: 0 baked, 1 the input or
//! the bake failed (message on stderr naming the file and the part at fault), 2 usage error.

use crate::bvh::BuildQuality;
use crate::pipeline::{self, Job};
use crate::settings::{BackendChoice, Overrides, Quality};
use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(name = "lumel", version = crate::LONG_VERSION, about = "Offline lightmap baker: glTF 2.0 in, EXR lightmaps and a glTF with lightmap UVs out")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Log each stage to stderr (-v: stages and timings, -vv: backend details).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Bake lightmaps for one or more levels.
    Bake(BakeArgs),
    /// Print the effect plan, counts and warnings of a level without baking.
    Inspect(InspectArgs),
    /// Measure error against a reference bake versus bake time, per quality knob: writes
    /// accuracy.md, accuracy.json and accuracy.png.
    Accuracy(AccuracyArgs),
    /// Render a baked level (OUT/STEM.gltf|glb and its pages) to a PNG: lightmap × base colour.
    Preview(PreviewArgs),
}

#[derive(Args, Debug)]
pub struct PreviewArgs {
    /// The baked level: the .gltf or .glb that `lumel bake` wrote.
    pub level: PathBuf,
    #[arg(short, long, default_value = "preview.png")]
    pub output: PathBuf,
    /// EYE:TARGET[:FOV_DEGREES], e.g. 0,5,10:0,0,0:60 [default: the level's first glTF camera,
    /// else one framing the level].
    #[arg(long)]
    pub camera: Option<String>,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "960x540", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Print what was rendered as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    #[arg(short, long)]
    pub quiet: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| format!("'{s}' is not WIDTHxHEIGHT"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| (16..=16384).contains(v))
    };
    match (p(w), p(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err(format!("'{s}': width and height must be 16 to 16384")),
    }
}

/// Settings every subcommand that bakes (or plans a bake) accepts.
#[derive(Args, Debug, Clone, Default)]
pub struct SettingsArgs {
    /// Quality preset (see README, "Quality presets") [default: normal].
    #[arg(long, value_enum)]
    pub quality: Option<Quality>,
    /// Texels per metre (overrides the preset and the scene's extras).
    #[arg(long, value_parser = positive_f32)]
    pub texel_density: Option<f32>,
    /// Sample points per texel (stratified).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub samples: Option<u32>,
    /// Shadow rays per sample towards each sphere light (extras.lumel.radius).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub shadow_samples: Option<u32>,
    /// Adaptive shadow sampling: stop after K rays that agree (0 turns it off).
    #[arg(long)]
    pub adaptive_shadows: Option<u32>,
    /// Atlas page size in texels (square).
    #[arg(long, value_parser = clap::value_parser!(u32).range(16..=16384))]
    pub page_size: Option<u32>,
    /// BVH build quality.
    #[arg(long, value_enum)]
    pub bvh: Option<BvhArg>,
    /// Bake into the asset's own TEXCOORD_1 instead of unwrapping.
    #[arg(long)]
    pub keep_uvs: bool,
    /// Lights and scene settings for a level that has none (JSON; see README).
    #[arg(long)]
    pub lights: Option<PathBuf>,
    /// Write half-float EXR pages (values above 65504 are clamped, with a warning).
    #[arg(long)]
    pub half: bool,
    /// Evaluate every light at every texel (no culling; for comparisons).
    #[arg(long, hide = true)]
    pub no_cull: bool,
}

impl SettingsArgs {
    pub fn overrides(&self) -> Overrides {
        Overrides {
            texel_density: self.texel_density,
            samples: self.samples,
            shadow_samples: self.shadow_samples,
            adaptive_shadow_k: self.adaptive_shadows,
            page_size: self.page_size,
            keep_uvs: self.keep_uvs,
            bvh_quality: self.bvh.map(|b| match b {
                BvhArg::Fastest => BuildQuality::Fastest,
                BvhArg::Fast => BuildQuality::Fast,
                BvhArg::Medium => BuildQuality::Medium,
                BvhArg::Slow => BuildQuality::Slow,
            }),
            half_float: self.half,
            no_cull: self.no_cull,
        }
    }
}

#[derive(Args, Debug, Clone)]
pub struct BakeArgs {
    /// Level(s): .gltf or .glb. Several levels bake into sub-folders of DIR.
    #[arg(required = true)]
    pub scenes: Vec<PathBuf>,
    /// Output folder [default: out, or the config's `output`].
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// auto: a hardware GPU if there is one, else the CPU [default: auto].
    #[arg(long, value_enum)]
    pub backend: Option<BackendChoice>,
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Also write a tonemapped PNG of each page.
    #[arg(long)]
    pub png: bool,
    /// Settings file [default: lumel.toml beside each scene, if there is one].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Bake even when the outputs are up to date.
    #[arg(long)]
    pub force: bool,
    /// Bake nothing; exit 1 if any level's outputs are missing or stale (a CI gate).
    #[arg(long, conflicts_with = "force")]
    pub check: bool,
    /// Levels baked at once (each bake uses every core; more helps when levels are small).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub jobs: u32,
    /// Print the bake report(s) as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// No progress bars, no summary lines.
    #[arg(short, long)]
    pub quiet: bool,
}

#[derive(Args, Debug)]
pub struct InspectArgs {
    pub scene: PathBuf,
    #[command(flatten)]
    pub settings: SettingsArgs,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct AccuracyArgs {
    pub scene: PathBuf,
    /// Output folder for accuracy.md, accuracy.json and accuracy.png.
    #[arg(short, long, default_value = "accuracy")]
    pub output: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    /// The reference's settings: --quality (default: reference) and any flag on top of it.
    /// --page-size and --keep-uvs apply to every run.
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Only these series (comma-separated): preset, samples, shadow_samples, adaptive,
    /// texel_density.
    #[arg(long, value_delimiter = ',')]
    pub series: Vec<String>,
    /// Print the results as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// No progress lines.
    #[arg(short, long)]
    pub quiet: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum BvhArg {
    Fastest,
    Fast,
    Medium,
    Slow,
}

fn positive_f32(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
        _ => Err(format!("'{s}' is not a positive number")),
    }
}

impl BakeArgs {
    /// One job per scene: built-in defaults < lumel.toml (defaults, then `[levels.STEM]`) <
    /// flags. A broken config fails only the levels that use it.
    pub fn jobs(&self) -> Vec<Result<Job>> {
        let batch = self.scenes.len() > 1;
        self.scenes
            .iter()
            .map(|s| {
                let stem = pipeline::stem_of(s);
                let table = crate::config::Config::find(s, self.config.as_deref())?
                    .map(|c| c.for_level(&stem))
                    .unwrap_or_default();
                let output = self
                    .output
                    .clone()
                    .or(table.output.clone())
                    .unwrap_or_else(|| PathBuf::from("out"));
                Ok(Job {
                    input: s.clone(),
                    out_dir: if batch { output.join(&stem) } else { output },
                    quality: self.settings.quality.or(table.quality).unwrap_or_default(),
                    overrides: table.under(&self.settings.overrides()),
                    lights: self.settings.lights.clone().or(table.lights.clone()),
                    backend: self
                        .backend
                        .or(table.backend)
                        .unwrap_or(BackendChoice::Auto),
                    png: self.png || table.png.unwrap_or(false),
                    progress: !self.quiet && !self.json && self.jobs == 1,
                })
            })
            .collect()
    }
}

/// Run a parsed command; returns the process exit code.
pub fn run(cli: Cli) -> i32 {
    let level = match cli.verbose {
        0 => log::LevelFilter::Warn,
        1 => log::LevelFilter::Info,
        _ => log::LevelFilter::Debug,
    };
    // NO_COLOR and non-terminals are honoured by env_logger's auto colour choice.
    let _ = env_logger::Builder::new()
        .filter_module("lumel", level)
        .format_timestamp(None)
        .format_target(false)
        .try_init();
    match cli.command {
        Command::Bake(args) => bake(&args),
        Command::Inspect(args) => match crate::inspect::run(&args) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("lumel: error: {e:#}");
                1
            }
        },
        Command::Preview(args) => match preview(&args) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("lumel: error: {e:#}");
                1
            }
        },
        Command::Accuracy(args) => match accuracy(&args) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("lumel: error: {e:#}");
                1
            }
        },
    }
}

fn preview(args: &PreviewArgs) -> Result<()> {
    let cam = args
        .camera
        .as_deref()
        .map(crate::preview::Camera::parse)
        .transpose()?;
    let p = crate::preview::run(&args.level, &args.output, cam, args.size)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&p)?);
    } else if !args.quiet {
        eprintln!(
            "wrote {} ({}×{}, {} triangles, {} pages)",
            p.output.display(),
            p.width,
            p.height,
            p.triangles,
            p.pages
        );
    }
    Ok(())
}

fn accuracy(args: &AccuracyArgs) -> Result<()> {
    use crate::accuracy::{self, Request, SERIES};
    for s in &args.series {
        if !SERIES.contains(&s.as_str()) {
            anyhow::bail!(
                "--series: unknown series '{s}' (one of {})",
                SERIES.join(", ")
            );
        }
    }
    let all = args.settings.overrides();
    let req = Request {
        scene: args.scene.clone(),
        lights: args.settings.lights.clone(),
        backend: args.backend,
        shared: Overrides {
            page_size: all.page_size,
            keep_uvs: all.keep_uvs,
            ..Default::default()
        },
        reference_quality: args
            .settings
            .quality
            .unwrap_or(crate::settings::Quality::Reference),
        reference: all,
        series: args.series.clone(),
    };
    let quiet = args.quiet || args.json;
    let sweep = accuracy::sweep(&req, &|what| {
        if !quiet {
            eprintln!("baking {what}");
        }
    })?;
    accuracy::write(&sweep, &args.output)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&sweep)?);
    } else {
        print!("{}", accuracy::markdown(&sweep));
        if !args.quiet {
            eprintln!(
                "wrote {}/accuracy.md, accuracy.json, accuracy.png",
                args.output.display()
            );
        }
    }
    Ok(())
}

/// What became of one level.
enum Outcome {
    Baked(Box<crate::output::report::Report>),
    UpToDate(serde_json::Value),
    Checked(pipeline::Status),
}

fn bake_one(args: &BakeArgs, job: &Result<Job>) -> Result<Outcome> {
    let job = job.as_ref().map_err(|e| anyhow::anyhow!("{e:#}"))?;
    if args.check {
        return Ok(Outcome::Checked(pipeline::status(job)?));
    }
    if !args.force
        && let pipeline::Status::Fresh(r) = pipeline::status(job)?
    {
        return Ok(Outcome::UpToDate(r));
    }
    Ok(Outcome::Baked(Box::new(pipeline::run(job)?)))
}

fn bake(args: &BakeArgs) -> i32 {
    let jobs = args.jobs();
    let color = std::env::var_os("NO_COLOR").is_none() && std::io::stderr().is_terminal();
    let (red, green, yellow, reset) = if color {
        ("\x1b[31m", "\x1b[32m", "\x1b[33m", "\x1b[0m")
    } else {
        ("", "", "", "")
    };
    // Levels in parallel (`--jobs`), results reported in the order given.
    let results: Vec<std::sync::Mutex<Option<Result<Outcome>>>> =
        jobs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|sc| {
        for _ in 0..(args.jobs as usize).min(jobs.len()) {
            sc.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = bake_one(args, job);
                    *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                }
            });
        }
    });
    let mut reports = Vec::new();
    let mut failed = 0;
    for ((job, r), scene) in jobs.iter().zip(results).zip(&args.scenes) {
        let name = scene.display().to_string();
        let r = r
            .into_inner()
            .unwrap_or_else(|e| e.into_inner())
            .unwrap_or_else(|| Err(anyhow::anyhow!("not run")));
        match r {
            Ok(Outcome::Baked(r)) => {
                let job = job.as_ref().expect("a baked level had a job");
                if !args.quiet {
                    eprintln!(
                        "{green}baked{reset} {} → {} ({} pages, {} texels, {} shadow rays, {} on {}, {:.2} s){}",
                        job.input.display(),
                        job.out_dir.display(),
                        r.pages.len(),
                        r.stats.texels,
                        r.stats.shadow_rays,
                        r.backend.name,
                        r.backend.adapter,
                        r.timings_s.get("total").copied().unwrap_or(0.0),
                        if r.warnings.is_empty() {
                            String::new()
                        } else {
                            format!(", {} warnings", r.warnings.len())
                        }
                    );
                }
                reports.push(serde_json::to_value(&*r).unwrap_or_default());
            }
            Ok(Outcome::UpToDate(r)) => {
                if !args.quiet {
                    eprintln!("{green}up to date{reset} {name} (--force re-bakes)");
                }
                let mut r = r;
                r["skipped"] = serde_json::json!(true);
                reports.push(r);
            }
            Ok(Outcome::Checked(st)) => {
                let (state, why) = match &st {
                    pipeline::Status::Fresh(_) => ("fresh", String::new()),
                    pipeline::Status::Stale(w) => ("stale", w.clone()),
                    pipeline::Status::Missing => ("missing", "no bake report".into()),
                };
                if state != "fresh" {
                    failed += 1;
                }
                if !args.quiet {
                    let c = if state == "fresh" { green } else { yellow };
                    eprintln!(
                        "{c}{state}{reset} {name}{}",
                        if why.is_empty() {
                            String::new()
                        } else {
                            format!(": {why}")
                        }
                    );
                }
                reports.push(
                    serde_json::json!({"input": {"path": name}, "status": state, "reason": why}),
                );
            }
            Err(e) => {
                failed += 1;
                eprintln!("{red}lumel: error:{reset} {e:#}");
                reports
                    .push(serde_json::json!({"input": {"path": name}, "error": format!("{e:#}")}));
            }
        }
    }
    if args.json {
        let out = if reports.len() == 1 {
            reports.remove(0)
        } else {
            serde_json::Value::Array(reports)
        };
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    }
    if jobs.len() > 1 && !args.quiet {
        let what = if args.check { "up to date" } else { "baked" };
        eprintln!("{} of {} levels {what}", jobs.len() - failed, jobs.len());
    }
    if failed > 0 { 1 } else { 0 }
}
