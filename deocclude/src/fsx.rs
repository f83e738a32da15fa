//! File-system rules of the contract: atomic writes, all-or-nothing stage outputs, and
//! path safety for paths read from manifests and glTF files.
//!
//! A stage never leaves a half-written artefact behind: single files are written to a
//! temporary sibling and renamed into place; a whole output folder is assembled in a
//! staging folder beside it and swapped in by [`StagingDir::commit`]. Dropping a
//! `StagingDir` without committing (an error, a panic) removes the staging folder.

use crate::error::{Error, Result};
use sha2::{Digest, Sha256};
use std::fs;
use std::io::{BufWriter, Read, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

fn unique_suffix() -> String {
    format!(
        "{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

fn tmp_sibling(path: &Path, tag: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.{tag}-{}", unique_suffix()))
}

/// Removes the hidden siblings `.{name}.{tmp,partial,old}-{pid}-{n}` of `path` that a
/// process which no longer runs left behind (one killed with SIGKILL cannot clean up:
/// each kill of a stage would otherwise leak a whole copy of its output). Only where
/// `/proc` tells which processes run; elsewhere leftovers stay (they are hidden, never
/// read as artefacts).
fn remove_stale_siblings(path: &Path) {
    let proc_ = Path::new("/proc");
    if !proc_.join("self").exists() {
        return;
    }
    let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let Ok(rd) = fs::read_dir(parent) else {
        return;
    };
    let prefix = format!(".{name}.");
    for e in rd.filter_map(|e| e.ok()) {
        let n = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = n.strip_prefix(&prefix) else {
            continue;
        };
        let Some((_, ids)) = ["tmp-", "partial-", "old-"]
            .iter()
            .find_map(|t| rest.strip_prefix(t).map(|ids| (t, ids)))
        else {
            continue;
        };
        let Some((pid, counter)) = ids.split_once('-') else {
            continue;
        };
        let numeric = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        if !numeric(pid) || !numeric(counter) || proc_.join(pid).exists() {
            continue;
        }
        let p = e.path();
        let _ = if p.is_dir() {
            fs::remove_dir_all(&p)
        } else {
            fs::remove_file(&p)
        };
    }
}

/// Writes `path` atomically: `write` fills a buffered temporary sibling, which is fsynced
/// and renamed over `path` only if `write` succeeds. Parent folders are created; temporary
/// siblings of `path` left by killed processes are removed.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    remove_stale_siblings(path);
    let tmp = tmp_sibling(path, "tmp");
    let result = (|| -> std::io::Result<()> {
        let file = fs::File::create(&tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_data()?;
        Ok(())
    })();
    match result {
        Ok(()) => fs::rename(&tmp, path).map_err(|e| {
            let _ = fs::remove_file(&tmp);
            Error::io(path, e)
        }),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(Error::io(path, e))
        }
    }
}

/// Writes bytes atomically (see [`write_atomic`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

/// Serializes `value` as pretty JSON and writes it atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::format(path, e))?;
    bytes.push(b'\n');
    write_bytes_atomic(path, &bytes)
}

/// Reads a whole file, refusing one larger than `limit` bytes (`what` names the limit in
/// the error) before allocating for it; the read itself is capped too, in case the file
/// grows meanwhile.
pub fn read_limited(path: &Path, limit: u64, what: &'static str) -> Result<Vec<u8>> {
    let f = fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let too_big = |value| Error::Limit {
        path: path.to_path_buf(),
        what,
        value,
        limit,
    };
    if len > limit {
        return Err(too_big(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_limited`] for a file that `ctx` refers to (a texture of a PLY, an OBJ's
/// material library): an unreadable one is a format error of `ctx` saying which
/// reference (`what`) failed, since fixing `ctx` is what the user can do.
pub fn read_referenced(path: &Path, limit: u64, ctx: &Path, what: &str) -> Result<Vec<u8>> {
    read_limited(path, limit, "file size").map_err(|e| match e {
        Error::Io { cause, .. } if path != ctx => Error::format(
            ctx,
            format!("{what}: cannot read {}: {cause}", path.display()),
        ),
        e => e,
    })
}

/// Reads and parses a JSON file; every failure names the file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::format(path, format!("bad JSON: {e}")))
}

/// An output folder assembled out of sight and swapped in whole.
///
/// Files go under [`StagingDir::path`] (a hidden sibling of the final folder). `commit`
/// moves an existing final folder aside, renames the staging folder into its place and
/// deletes the old one, so readers see either the old complete output or the new one.
#[derive(Debug)]
pub struct StagingDir {
    staging: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl StagingDir {
    pub fn new(target: &Path) -> Result<Self> {
        let target = if target.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            target.to_path_buf()
        };
        let staging = tmp_sibling(&target, "partial");
        if let Some(parent) = staging.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        remove_stale_siblings(&target);
        fs::create_dir(&staging).map_err(|e| Error::io(&staging, e))?;
        Ok(StagingDir {
            staging,
            target,
            committed: false,
        })
    }

    /// The folder to write into.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// `rel` inside the staging folder, with its parent folders created.
    pub fn file(&self, rel: &str) -> Result<PathBuf> {
        let p = self.staging.join(rel);
        if let Some(parent) = p.parent() {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        Ok(p)
    }

    /// Swaps the staging folder in as the final output folder.
    pub fn commit(mut self) -> Result<PathBuf> {
        let old = tmp_sibling(&self.target, "old");
        let had_old = match fs::symlink_metadata(&self.target) {
            Ok(m) if m.is_dir() => {
                // One atomic exchange where the file system has it: a kill at any moment
                // leaves either the previous output or the new one under the target name,
                // never neither (the two renames below have a window between them).
                #[cfg(target_os = "linux")]
                if rustix::fs::renameat_with(
                    rustix::fs::CWD,
                    &self.staging,
                    rustix::fs::CWD,
                    &self.target,
                    rustix::fs::RenameFlags::EXCHANGE,
                )
                .is_ok()
                {
                    // The staging path now holds the previous output; a leftover after a
                    // kill here is a stale sibling, swept like any other.
                    self.committed = true;
                    let _ = fs::remove_dir_all(&self.staging);
                    return Ok(self.target.clone());
                }
                fs::rename(&self.target, &old).map_err(|e| Error::io(&self.target, e))?;
                true
            }
            Ok(_) => {
                return Err(Error::invalid(format!(
                    "{}: exists and is not a folder",
                    self.target.display()
                )));
            }
            Err(_) => false,
        };
        if let Err(e) = fs::rename(&self.staging, &self.target) {
            if had_old {
                let _ = fs::rename(&old, &self.target);
            }
            return Err(Error::io(&self.target, e));
        }
        self.committed = true;
        if had_old {
            let _ = fs::remove_dir_all(&old);
        }
        Ok(self.target.clone())
    }
}

impl Drop for StagingDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Checks that `rel`, a path read from a manifest or a glTF URI, is relative and stays
/// inside its folder (no absolute path, no `..`, no drive prefix), and joins it to `base`.
/// `context` is the file the path was read from, for the error message.
pub fn safe_join(base: &Path, rel: &str, context: &Path) -> Result<PathBuf> {
    let unsafe_path = |why| Error::UnsafePath {
        path: context.to_path_buf(),
        found: rel.to_string(),
        why,
    };
    if rel.is_empty() {
        return Err(unsafe_path("empty path"));
    }
    if rel.contains('\\') || rel.contains('\0') {
        return Err(unsafe_path("backslashes and NUL are not allowed"));
    }
    let p = Path::new(rel);
    for c in p.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => return Err(unsafe_path("`..` escapes the folder")),
            Component::RootDir | Component::Prefix(_) => {
                return Err(unsafe_path("absolute paths are not allowed"));
            }
        }
    }
    let joined = base.join(p);
    // A symlink inside the folder could still point outside it: resolve what exists.
    if let (Ok(real_base), Ok(real)) = (base.canonicalize(), joined.canonicalize())
        && !real.starts_with(&real_base)
    {
        return Err(unsafe_path(
            "resolves (through a symlink) outside the folder",
        ));
    }
    Ok(joined)
}

/// Hex SHA-256 of a file's content, for manifests that record their inputs.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safe_join_refuses_escapes() {
        let base = Path::new("/tmp");
        let ctx = Path::new("manifest.json");
        assert!(safe_join(base, "color/a.png", ctx).is_ok());
        assert!(safe_join(base, "./color/a.png", ctx).is_ok());
        for bad in ["/etc/passwd", "../x.png", "color/../../x", "", "a\\b"] {
            assert!(safe_join(base, bad, ctx).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn safe_join_refuses_symlink_escape() {
        let dir = tempfile::tempdir().unwrap();
        let outside = tempfile::tempdir().unwrap();
        std::fs::write(outside.path().join("secret"), b"x").unwrap();
        std::os::unix::fs::symlink(outside.path(), dir.path().join("link")).unwrap();
        let err = safe_join(dir.path(), "link/secret", Path::new("m.json")).unwrap_err();
        assert!(err.to_string().contains("symlink"), "{err}");
    }

    #[test]
    fn atomic_write_leaves_nothing_on_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        let r = write_atomic(&p, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        write_bytes_atomic(&p, b"whole").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"whole");
    }

    #[test]
    fn leftovers_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scene");
        // pid 0 never names a process in /proc; our own pid is alive.
        let dead = dir.path().join(".scene.partial-0-3");
        let alive = dir
            .path()
            .join(format!(".scene.partial-{}-99", std::process::id()));
        let file = dir.path().join(".a.bin.tmp-0-1");
        let other = dir.path().join(".scene.notes");
        for d in [&dead, &alive, &other] {
            std::fs::create_dir_all(d.join("color")).unwrap();
        }
        std::fs::write(&file, b"half").unwrap();
        let s = StagingDir::new(&out).unwrap();
        s.commit().unwrap();
        write_bytes_atomic(&dir.path().join("a.bin"), b"x").unwrap();
        let gone = !Path::new("/proc/self").exists() || (!dead.exists() && !file.exists());
        assert!(gone, "stale leftovers kept");
        assert!(
            alive.exists() && other.exists(),
            "a live or foreign entry removed"
        );
    }

    #[test]
    fn staging_dir_swaps_whole_or_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scene");
        {
            let s = StagingDir::new(&out).unwrap();
            std::fs::write(s.file("color/a.png").unwrap(), b"1").unwrap();
            // dropped without commit
        }
        assert!(!out.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let s = StagingDir::new(&out).unwrap();
        std::fs::write(s.file("color/a.png").unwrap(), b"1").unwrap();
        s.commit().unwrap();
        let s = StagingDir::new(&out).unwrap();
        std::fs::write(s.file("color/b.png").unwrap(), b"2").unwrap();
        s.commit().unwrap();
        assert!(!out.join("color/a.png").exists());
        assert!(out.join("color/b.png").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
