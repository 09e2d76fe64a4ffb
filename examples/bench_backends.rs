//! Benchmark (not a test): bake one level on the CPU and the GPU backend in the same run and
//! print shadow rays per second for each and their ratio. Only the bake stage is timed; both
//! backends bake the same samples.
//!
//!     cargo run --release --example bench_backends -- LEVEL.glb [--lights FILE] [--samples N]
use lumel::pipeline::{self, Job};
use lumel::settings::{BackendChoice, Overrides, Quality};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let input = args
        .first()
        .expect("usage: bench_backends LEVEL [--lights FILE] [--samples N]");
    let flag = |f: &str| {
        args.iter()
            .position(|a| a == f)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let job = Job {
        input: input.into(),
        out_dir: std::env::temp_dir(),
        quality: Quality::Normal,
        overrides: Overrides {
            samples: flag("--samples").map(|s| s.parse().unwrap()),
            ..Default::default()
        },
        lights: flag("--lights").map(Into::into),
        backend: BackendChoice::Cpu,
        png: false,
        progress: false,
    };
    let mut rates = Vec::new();
    for backend in [BackendChoice::Cpu, BackendChoice::Gpu] {
        let mut p = pipeline::prepare(&job)?;
        let t = Instant::now();
        let b = pipeline::bake_prepared(&mut p, backend, false)?;
        let wall = t.elapsed().as_secs_f64();
        let bake = p.timings["bake"];
        let rate = b.counters.shadow_rays as f64 / bake;
        println!(
            "{:>4} {:<60} samples {:>10} shadow rays {:>11} bake {:>8.3} s ({:>8.3} s with BVH+raster)  {:>8.2} M rays/s",
            b.backend_name,
            b.adapter,
            b.samples.samples.len(),
            b.counters.shadow_rays,
            bake,
            wall,
            rate / 1e6
        );
        rates.push(rate);
    }
    println!("gpu/cpu shadow-ray rate ratio: {:.2}", rates[1] / rates[0]);
    Ok(())
}
