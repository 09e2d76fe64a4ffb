//! The bake report, `STEM.bake.json` (DESIGN.md gives the schema). Also what `--json` prints.

use crate::plan::Effect;
use crate::settings::Settings;
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Clone, Debug, Serialize)]
pub struct Input {
    pub path: String,
    pub sha256: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct BackendInfo {
    pub name: String,
    pub adapter: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct PageInfo {
    pub file: String,
    pub width: u32,
    pub height: u32,
    pub texels_covered: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Effects {
    pub simulated: Vec<Effect>,
    pub skipped: Vec<Effect>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Stats {
    pub triangles: u64,
    pub lights: u64,
    pub texels: u64,
    pub samples: u64,
    pub light_evaluations: u64,
    pub shadow_rays: u64,
    pub degenerate_triangles_dropped: u64,
    /// Instances whose lightmap charts are copies of a similar instance's (moved, turned,
    /// mirrored or scaled; the shape charted once).
    pub instances_sharing_charts: u64,
    /// Samples inside closed geometry, dropped before the bake.
    pub invalid_samples: u64,
    /// Texels left with no valid sample (filled by dilation).
    pub invalid_texels: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub lumel_version: String,
    pub input: Input,
    pub settings: Settings,
    pub backend: BackendInfo,
    pub pages: Vec<PageInfo>,
    pub effects: Effects,
    pub stats: Stats,
    pub timings_s: BTreeMap<String, f64>,
    pub warnings: Vec<String>,
    /// What the re-exported level left out of the source: the meshes its lightmapped copies
    /// replace everywhere, and the accessors, buffer views and bytes only they used
    /// (`output::prune`).
    pub reexport: crate::output::prune::Pruned,
    /// The files this bake wrote (names inside the output folder).
    pub outputs: Vec<String>,
    /// Hash of everything the outputs depend on (`lumel bake` skips a level whose key matches).
    pub bake_key: String,
    /// The atlas was read from `STEM.unwrap.bin` (geometry and unwrap settings unchanged).
    pub unwrap_cached: bool,
    /// The samples' validity was read from `STEM.validity.bin` (the same samples and triangles
    /// as the bake that wrote it).
    pub validity_cached: bool,
    /// sha256 of every output but this report.
    pub output_sha256: BTreeMap<String, String>,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}
