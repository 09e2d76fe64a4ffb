//! Writing results: EXR atlas pages ([`exr`]), the re-exported level with TEXCOORD_1
//! ([`gltf`], less the source meshes its copies replace: [`prune`]), PNG previews of pages ([`png`]) and the bake report ([`report`]).
//!
//! Every file is first written under a temporary name in the output folder; only when all of a
//! bake's files are written are they renamed into place ([`Staging::commit`]), so a bake that
//! fails leaves the previous outputs exactly as they were.

pub mod exr;
pub mod gltf;
pub mod png;
pub mod prune;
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
        self.files.push(stage(dest, bytes)?);
        Ok(())
    }

    /// [`write`](Self::write) for several files, written and hashed side by side: copying a
    /// file into the page cache and hashing it are one core's work each, and a bake writes
    /// several (its pages and the level). Every file is staged that can be; the first error
    /// (in `files`' order) is returned.
    pub fn write_all(&mut self, files: &[(PathBuf, Vec<u8>)]) -> Result<()> {
        use rayon::prelude::*;
        let staged: Vec<Result<Staged>> = files
            .par_iter()
            .map(|(dest, bytes)| stage(dest, bytes))
            .collect();
        let mut first = None;
        for s in staged {
            match s {
                Ok(s) => self.files.push(s),
                Err(e) => {
                    first.get_or_insert(e);
                }
            }
        }
        first.map_or(Ok(()), Err)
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

/// `bytes` written under `dest`'s temporary name (removed again if the write fails) and
/// hashed, side by side: a re-exported level of a million triangles is 100 MB or more, and
/// its copy into the page cache and its sha256 are about as long as each other.
fn stage(dest: &Path, bytes: &[u8]) -> Result<Staged> {
    let tmp = tmp_name(dest);
    let (written, sha256) =
        rayon::join(|| std::fs::write(&tmp, bytes), || report::sha256_hex(bytes));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("cannot write {}", tmp.display()));
    }
    Ok(Staged {
        tmp,
        dest: dest.to_path_buf(),
        sha256,
    })
}

fn tmp_name(dest: &Path) -> PathBuf {
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    dest.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}
