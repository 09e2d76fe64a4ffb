//! Writing results: EXR atlas pages ([`exr`]), the re-exported level with TEXCOORD_1
//! ([`gltf`]), PNG previews of pages ([`png`]) and the bake report ([`report`]).
//!
//! Every file is first written under a temporary name in the output folder; only when all of a
//! bake's files are written are they renamed into place ([`Staging::commit`]), so a bake that
//! fails leaves the previous outputs exactly as they were.

pub mod exr;
pub mod gltf;
pub mod png;
pub mod report;

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Files written under temporary names, renamed together on commit, removed on drop otherwise.
pub struct Staging {
    files: Vec<Staged>,
    committed: bool,
}

/// One staged file: where it is, where it goes, the sha256 of its bytes (taken while they
/// are in memory, so the report's hashes need no read-back).
struct Staged {
    tmp: PathBuf,
    dest: PathBuf,
    sha256: String,
}

impl Staging {
    pub fn new() -> Self {
        Staging {
            files: Vec::new(),
            committed: false,
        }
    }

    /// Write `bytes` to a temporary file that becomes `dest` on commit.
    pub fn write(&mut self, dest: &Path, bytes: &[u8]) -> Result<()> {
        let tmp = tmp_name(dest);
        std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
        self.files.push(Staged {
            tmp,
            dest: dest.to_path_buf(),
            sha256: report::sha256_hex(bytes),
        });
        Ok(())
    }

    /// sha256 of every file staged so far, by destination file name.
    pub fn hashes(&self) -> std::collections::BTreeMap<String, String> {
        self.files
            .iter()
            .map(|f| {
                let name = f.dest.file_name().map(|n| n.to_string_lossy().into_owned());
                (name.unwrap_or_default(), f.sha256.clone())
            })
            .collect()
    }

    pub fn commit(mut self) -> Result<()> {
        for Staged { tmp, dest, .. } in &self.files {
            std::fs::rename(tmp, dest)
                .with_context(|| format!("cannot move {} to {}", tmp.display(), dest.display()))?;
        }
        self.committed = true;
        Ok(())
    }
}

impl Default for Staging {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            for f in &self.files {
                let _ = std::fs::remove_file(&f.tmp);
            }
        }
    }
}

fn tmp_name(dest: &Path) -> PathBuf {
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    dest.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}
