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
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Bake lightmaps for one or more levels.
    Bake(BakeArgs),
    /// Print the effect plan, counts and warnings of a level without baking.
    Inspect(InspectArgs),
}

#[derive(Args, Debug, Clone)]
pub struct BakeArgs {
    /// Level(s): .gltf or .glb. Several levels bake into sub-folders of DIR.
    #[arg(required = true)]
    pub scenes: Vec<PathBuf>,
    /// Output folder.
    #[arg(short, long, default_value = "out")]
    pub output: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    #[arg(long, value_enum, default_value = "normal")]
    pub quality: Quality,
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
    /// Also write a tonemapped PNG of each page.
    #[arg(long)]
    pub png: bool,
    /// Evaluate every light at every texel (no culling; for comparisons).
    #[arg(long, hide = true)]
    pub no_cull: bool,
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
    #[arg(long)]
    pub lights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "normal")]
    pub quality: Quality,
    #[arg(long, value_parser = positive_f32)]
    pub texel_density: Option<f32>,
    #[arg(long)]
    pub json: bool,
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

    pub fn jobs(&self) -> Vec<Job> {
        let batch = self.scenes.len() > 1;
        self.scenes
            .iter()
            .map(|s| Job {
                input: s.clone(),
                out_dir: if batch {
                    self.output.join(pipeline::stem_of(s))
                } else {
                    self.output.clone()
                },
                quality: self.quality,
                overrides: self.overrides(),
                lights: self.lights.clone(),
                backend: self.backend,
                png: self.png,
                progress: !self.quiet && !self.json,
            })
            .collect()
    }
}

/// Run a parsed command; returns the process exit code.
pub fn run(cli: Cli) -> i32 {
    match cli.command {
        Command::Bake(args) => bake(&args),
        Command::Inspect(args) => match crate::inspect::run(&args) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("lumel: error: {e:#}");
                1
            }
        },
    }
}

fn bake(args: &BakeArgs) -> i32 {
    let jobs = args.jobs();
    let mut reports = Vec::new();
    let mut failed = 0;
    let color = std::env::var_os("NO_COLOR").is_none() && std::io::stderr().is_terminal();
    let (red, green, reset) = if color {
        ("\x1b[31m", "\x1b[32m", "\x1b[0m")
    } else {
        ("", "", "")
    };
    for job in &jobs {
        match pipeline::run(job) {
            Ok(r) => {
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
                reports.push(serde_json::to_value(&r).unwrap_or_default());
            }
            Err(e) => {
                failed += 1;
                eprintln!("{red}lumel: error:{reset} {e:#}");
                reports.push(serde_json::json!({"input": {"path": job.input.display().to_string()}, "error": format!("{e:#}")}));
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
        eprintln!("{} of {} levels baked", jobs.len() - failed, jobs.len());
    }
    if failed > 0 { 1 } else { 0 }
}
