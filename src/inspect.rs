//! `lumel inspect`: the effect plan, counts and warnings of a level — the same plan object the
//! bake uses — without baking.

use crate::cli::InspectArgs;
use crate::pipeline::{self, Job};
use crate::settings::BackendChoice;
use anyhow::Result;
use serde_json::json;

pub fn run(args: &InspectArgs) -> Result<()> {
    let job = Job {
        input: args.scene.clone(),
        out_dir: std::env::temp_dir(),
        quality: args.settings.quality.unwrap_or_default(),
        overrides: args.settings.overrides(),
        lights: args.settings.lights.clone(),
        backend: BackendChoice::Cpu,
        png: false,
        progress: false,
    };
    let p = pipeline::prepare(&job)?;
    let (samples, dropped) = pipeline::texel_samples(&p);
    let tiles =
        crate::plan::light_tiles(&samples.samples, &p.plan.light_data, p.settings.cull_lights);
    // Expected work: every (sample, light) pair in the tile lists, minus none (range culling in
    // the backend only removes pairs beyond range, so this is an upper bound).
    let mut pairs = 0u64;
    let mut rays = 0u64;
    for t in 0..tiles.offsets.len() - 1 {
        let n = (samples.samples.len() - t * crate::plan::TILE).min(crate::plan::TILE) as u64;
        for &l in &tiles.lights[tiles.offsets[t] as usize..tiles.offsets[t + 1] as usize] {
            pairs += n;
            let ld = &p.plan.light_data[l as usize];
            if ld.casts_shadows() {
                rays += n * if ld.radius > 0.0 {
                    p.settings.shadow_samples as u64
                } else {
                    1
                };
            }
        }
    }
    let out = json!({
        "scene": args.scene.display().to_string(),
        "settings": p.settings,
        "plan": p.plan,
        "counts": {
            "triangles": p.scene.triangle_count(),
            "lights": p.scene.lights.len(),
            "pages": p.atlas.pages,
            "texels": samples.texels.len(),
            "samples": samples.samples.len(),
            "invalid_texels": dropped.texels,
            "light_evaluations_max": pairs,
            "shadow_rays_max": rays,
        },
        "warnings": p.scene.warnings,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!("{}", args.scene.display());
        println!(
            "  {} triangles, {} lights, {} pages, {} texels, {} samples",
            p.scene.triangle_count(),
            p.scene.lights.len(),
            p.atlas.pages,
            samples.texels.len(),
            samples.samples.len()
        );
        println!("  at most {pairs} light evaluations and {rays} shadow rays");
        println!("  simulated:");
        for e in &p.plan.simulated {
            println!(
                "    {:<22} {}{}",
                e.effect,
                e.why,
                if e.lights.is_empty() {
                    String::new()
                } else {
                    format!(" (lights {:?})", e.lights)
                }
            );
        }
        println!("  skipped:");
        for e in &p.plan.skipped {
            println!(
                "    {:<22} {}{}",
                e.effect,
                e.why,
                if e.lights.is_empty() {
                    String::new()
                } else {
                    format!(" (lights {:?})", e.lights)
                }
            );
        }
        for w in &p.scene.warnings {
            println!("  warning: {w}");
        }
    }
    Ok(())
}
