//! lumel — an offline lightmap baker. Data flows one way:
//! scene → unwrap → raster (texel samples) → plan → bake (CPU or GPU) → post → output.
//! See ARCHITECTURE.md for the codemap.

pub mod accuracy;
pub mod bake;
pub mod bvh;
pub mod cli;
pub mod config;
pub mod inspect;
pub mod lights;
pub mod output;
pub mod parallel;
pub mod pipeline;
pub mod plan;
pub mod post;
pub mod preview;
pub mod raster;
pub mod scene;
pub mod settings;
pub mod unwrap;
pub mod validity;

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// Version and the git commit it was built from (`lumel --version`).
pub const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("LUMEL_GIT_COMMIT"),
    ")"
);
