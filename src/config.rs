//! `lumel.toml`: bake settings a build pipeline states once.
//!
//! Found beside each scene (`SCENE_DIR/lumel.toml`) or given with `--config`. Top-level keys are
//! defaults for every level; `[levels.STEM]` tables override them for one level (STEM is the
//! scene's file name without extension). Paths (`lights`, `output`) are relative to the config
//! file. Command-line flags override both. Unknown keys are an error naming the key and the file.
//!
//! ```toml
//! quality = "high"
//! page_size = 2048
//! lights = "rigs/default.json"
//!
//! [levels.zdm2]
//! texel_density = 8
//! lights = "rigs/zdm2.json"
//! ```

use crate::bvh::BuildQuality;
use crate::settings::{BackendChoice, Overrides, Quality};
use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const FILE_NAME: &str = "lumel.toml";

/// One table of settings (the defaults, or one level's).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Table {
    pub quality: Option<Quality>,
    pub backend: Option<BackendChoice>,
    pub texel_density: Option<f32>,
    pub samples: Option<u32>,
    pub shadow_samples: Option<u32>,
    pub adaptive_shadows: Option<u32>,
    pub page_size: Option<u32>,
    pub bvh: Option<BuildQuality>,
    pub keep_uvs: Option<bool>,
    pub half: Option<bool>,
    pub png: Option<bool>,
    pub lights: Option<PathBuf>,
    pub output: Option<PathBuf>,
}

/// A parsed config file.
#[derive(Clone, Debug)]
pub struct Config {
    pub path: PathBuf,
    defaults: Table,
    levels: BTreeMap<String, Table>,
}

impl Config {
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read config", path.display()))?;
        let bad =
            |e: toml::de::Error| anyhow::anyhow!("{}: {}", path.display(), e.message().trim_end());
        let mut root: toml::Table = toml::from_str(&text).map_err(bad)?;
        // `levels` apart, so every other key is checked against `Table`'s fields.
        let levels_value = root.remove("levels");
        let mut defaults: Table = Table::deserialize(root).map_err(bad)?;
        let mut levels = BTreeMap::new();
        match levels_value {
            None => {}
            Some(toml::Value::Table(t)) => {
                for (k, v) in t {
                    let table = Table::deserialize(v).map_err(|e| {
                        anyhow::anyhow!(
                            "{}: [levels.{k}]: {}",
                            path.display(),
                            e.message().trim_end()
                        )
                    })?;
                    levels.insert(k, table);
                }
            }
            Some(_) => bail!("{}: `levels` must be a table of tables", path.display()),
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let fix = |t: &mut Table, what: &str| -> Result<()> {
            for v in [t.texel_density].into_iter().flatten() {
                if !(v.is_finite() && v > 0.0) {
                    bail!("{}: {what}texel_density must be positive", path.display());
                }
            }
            for (k, v) in [("samples", t.samples), ("shadow_samples", t.shadow_samples)] {
                if v.is_some_and(|v| !(1..=4096).contains(&v)) {
                    bail!("{}: {what}{k} must be 1 to 4096", path.display());
                }
            }
            if t.page_size.is_some_and(|v| !(16..=16384).contains(&v)) {
                bail!("{}: {what}page_size must be 16 to 16384", path.display());
            }
            t.lights = t.lights.take().map(|l| dir.join(l));
            t.output = t.output.take().map(|o| dir.join(o));
            Ok(())
        };
        fix(&mut defaults, "")?;
        for (k, t) in &mut levels {
            fix(t, &format!("[levels.{k}] "))?;
        }
        Ok(Config {
            path: path.to_path_buf(),
            defaults,
            levels,
        })
    }

    /// The config for `scene`: `explicit` if given, else `lumel.toml` beside the scene if any.
    pub fn find(scene: &Path, explicit: Option<&Path>) -> Result<Option<Config>> {
        if let Some(p) = explicit {
            return Config::load(p).map(Some);
        }
        let beside = scene.parent().unwrap_or(Path::new(".")).join(FILE_NAME);
        if beside.is_file() {
            return Config::load(&beside).map(Some);
        }
        Ok(None)
    }

    /// The defaults with the level's own table on top.
    pub fn for_level(&self, stem: &str) -> Table {
        let d = &self.defaults;
        match self.levels.get(stem) {
            None => d.clone(),
            Some(l) => Table {
                quality: l.quality.or(d.quality),
                backend: l.backend.or(d.backend),
                texel_density: l.texel_density.or(d.texel_density),
                samples: l.samples.or(d.samples),
                shadow_samples: l.shadow_samples.or(d.shadow_samples),
                adaptive_shadows: l.adaptive_shadows.or(d.adaptive_shadows),
                page_size: l.page_size.or(d.page_size),
                bvh: l.bvh.or(d.bvh),
                keep_uvs: l.keep_uvs.or(d.keep_uvs),
                half: l.half.or(d.half),
                png: l.png.or(d.png),
                lights: l.lights.clone().or(d.lights.clone()),
                output: l.output.clone().or(d.output.clone()),
            },
        }
    }
}

impl Table {
    /// Command-line overrides on top of this table (flags win).
    pub fn under(&self, cli: &Overrides) -> Overrides {
        Overrides {
            texel_density: cli.texel_density.or(self.texel_density),
            samples: cli.samples.or(self.samples),
            shadow_samples: cli.shadow_samples.or(self.shadow_samples),
            adaptive_shadow_k: cli.adaptive_shadow_k.or(self.adaptive_shadows),
            page_size: cli.page_size.or(self.page_size),
            keep_uvs: cli.keep_uvs || self.keep_uvs.unwrap_or(false),
            bvh_quality: cli.bvh_quality.or(self.bvh),
            half_float: cli.half_float || self.half.unwrap_or(false),
            no_cull: cli.no_cull,
        }
    }
}

#[cfg(test)]
mod config_test {
    use super::*;

    fn write(name: &str, text: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lumel-config-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(FILE_NAME);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn level_tables_override_defaults_and_flags_override_both() {
        let p = write(
            "prec",
            "quality = \"high\"\nsamples = 8\npage_size = 512\nlights = \"rig.json\"\n\n[levels.zdm2]\nsamples = 2\ntexel_density = 4.0\n",
        );
        let c = Config::load(&p).unwrap();
        let t = c.for_level("zdm2");
        assert_eq!(t.quality, Some(Quality::High));
        assert_eq!(t.samples, Some(2));
        assert_eq!(t.lights, Some(p.parent().unwrap().join("rig.json")));
        let o = t.under(&Overrides {
            samples: Some(16),
            ..Default::default()
        });
        assert_eq!(o.samples, Some(16));
        assert_eq!(o.texel_density, Some(4.0));
        assert_eq!(o.page_size, Some(512));
        assert_eq!(c.for_level("other").samples, Some(8));
    }

    #[test]
    fn unknown_keys_name_the_key_and_the_file() {
        let p = write("unknown", "quality = \"high\"\ntexel_densty = 8\n");
        let e = format!("{:#}", Config::load(&p).unwrap_err());
        assert!(
            e.contains("texel_densty") && e.contains("lumel.toml"),
            "{e}"
        );
        let p = write("unknown2", "[levels.a]\nsampels = 3\n");
        let e = format!("{:#}", Config::load(&p).unwrap_err());
        assert!(e.contains("sampels") && e.contains("lumel.toml"), "{e}");
        let p = write("bad", "samples = 0\n");
        let e = format!("{:#}", Config::load(&p).unwrap_err());
        assert!(e.contains("samples must be"), "{e}");
    }
}
