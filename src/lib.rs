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
pub mod memory;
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

/// mimalloc for every allocation of the baker, its tests and its benchmarks. glibc's malloc
/// hands each large buffer (a 622k-triangle BVH build allocates ~100 MB of them) to `mmap` and
/// returns it to the system on free, so every build faults its pages in afresh — about half of
/// that build's time on this project's machines; mimalloc keeps freed memory for the next
/// allocation (a batch's next bake, the next stage). Built without transparent huge pages
/// (`no_thp`): with them a one-shot bake stalled in huge-page faults. Measured in
/// `docs/performance-history.md`, "Scaling". The bake's few bulk buffers ask for huge pages
/// themselves ([`memory`]).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// Version and the git commit it was built from (`lumel --version`).
pub const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("LUMEL_GIT_COMMIT"),
    ")"
);
