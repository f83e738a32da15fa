//! Manifests: the JSON files that say what a stage wrote.
//!
//! `bev-render` writes a [`SceneManifest`] (`scene/manifest.json`): the grid, the camera
//! of every patch and the relative paths of its rasters. Every later stage writes a
//! [`StageManifest`] into its own folder (`masks/manifest.json`,
//! `inpainted/manifest.json`, …): its parameters, the hashes of the manifests it read, and
//! per patch the files it produced under well-known keys ([`keys`]). External tools that
//! replace a stage write the same small file.
//!
//! Reading a manifest validates it: contract version, patch ids, grid consistency, and
//! every file path relative and inside the manifest's folder.

use crate::CONTRACT_VERSION;
use crate::error::{Error, Result};
use crate::fsx;
use crate::grid::{Bounds, Grid};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

/// Name of the manifest file inside every stage folder.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Well-known keys of [`StagePatch::files`] and of the scene's layers.
pub mod keys {
    pub const COLOR: &str = "color";
    pub const HEIGHT: &str = "height";
    pub const HEIGHT16: &str = "height16";
    pub const COVERAGE: &str = "coverage";
    /// 8-bit mask, 255 = remove (the union of all refinement layers).
    pub const MASK: &str = "mask";
    /// 16-bit instance ids, 0 = background.
    pub const INSTANCES: &str = "instances";
    /// JSON list of detections.
    pub const DETECTIONS: &str = "detections";
    /// 8-bit colour-only layer (a part of the mask: the cast shadows outside every
    /// footprint; see [`crate::layers`]).
    pub const SHADOW: &str = "shadow";
    /// RGB picture for people.
    pub const OVERLAY: &str = "overlay";
}

/// Which program wrote a manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolInfo {
    pub name: String,
    pub version: String,
}

impl ToolInfo {
    pub fn new(name: &str, version: &str) -> Self {
        ToolInfo {
            name: name.into(),
            version: version.into(),
        }
    }
}

/// The mesh a scene was rendered from. `path` is informational (as the user gave it) and is
/// never opened by a later stage; stages that need the mesh take it on their command line
/// and may compare its hash.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceInfo {
    pub path: String,
    pub sha256: String,
    /// `gltf`, `glb`, `obj`, `ply`, `geotiff`.
    pub format: String,
    /// Up axis of the source file as read: `y` or `z`.
    pub up_axis: String,
}

/// Relative paths of one patch's rasters inside the scene folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchFiles {
    pub color: String,
    pub height: String,
    /// For people and image tools (no stage reads it): an external renderer may leave it
    /// out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height16: Option<String>,
    /// Where a triangle covers the pixel centre; the same as a finite height, so no stage
    /// reads it and an external renderer may leave it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<String>,
}

/// One patch of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchEntry {
    pub id: String,
    pub row: u32,
    pub col: u32,
    /// Scene-frame coordinates of the patch's north-west corner.
    pub x0: f64,
    pub y0: f64,
    pub width: u32,
    pub height: u32,
    /// Column-major 4×4 view matrix (scene frame → camera).
    pub view: [f64; 16],
    /// Column-major 4×4 orthographic projection (camera → NDC, OpenGL convention).
    pub projection: [f64; 16],
    pub files: PatchFiles,
}

/// `scene/manifest.json`, written by `bev-render`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneManifest {
    pub version: u32,
    pub tool: ToolInfo,
    pub source: SourceInfo,
    /// World position of the scene frame's origin (f64: UTM-sized coordinates keep
    /// sub-millimetre precision). World = origin + scene-frame coordinates.
    pub origin: [f64; 3],
    /// Coordinate reference system of the world frame (WKT or `EPSG:n`), when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crs: Option<String>,
    /// Set when the scene was rendered from a GeoTIFF DSM: its transform, size, units and
    /// nodata ([`crate::geotiff::SceneGeoRef`]), so results can be written back in place.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub georef: Option<crate::geotiff::SceneGeoRef>,
    /// Scene-frame rectangle the user asked for (or the mesh's extent).
    pub bounds: Bounds,
    pub grid: Grid,
    /// Set for one region of a sharded run (`deocclude::regions`, `bev-render --core`): the
    /// scene-frame rectangle whose results this scene is for; the rest of `bounds` is halo,
    /// context for the stages only. `remesh`/`texture-bake` change nothing outside it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub core: Option<Bounds>,
    /// Range of the 16-bit height encoding: `h = height_min + v/65535·(height_max −
    /// height_min)` (scene-frame Z, metres).
    pub height_min: f64,
    pub height_max: f64,
    /// Height of the BEV camera, and its near and far planes.
    pub eye_z: f64,
    pub near: f64,
    pub far: f64,
    pub patches: Vec<PatchEntry>,
}

/// A patch id from its grid position: `r{row:03}c{col:03}`.
pub fn patch_id(row: u32, col: u32) -> String {
    format!("r{row:03}c{col:03}")
}

fn check_id(id: &str, ctx: &Path) -> Result<()> {
    if id.is_empty()
        || id.len() > 64
        || !id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(Error::format(
            ctx,
            format!("patch id {id:?} must be 1-64 characters of [A-Za-z0-9_-]"),
        ));
    }
    Ok(())
}

fn check_version(v: u32, ctx: &Path) -> Result<()> {
    if v != CONTRACT_VERSION {
        return Err(Error::format(
            ctx,
            format!("contract version {v}, this tool reads version {CONTRACT_VERSION}"),
        ));
    }
    Ok(())
}

impl SceneManifest {
    /// Checks everything a reader relies on; `ctx` names the file in errors.
    pub fn validate(&self, dir: &Path, ctx: &Path) -> Result<()> {
        check_version(self.version, ctx)?;
        let g = &self.grid;
        if !(g.gsd.is_finite() && g.gsd > 0.0) || g.patch_size == 0 || g.step == 0 {
            return Err(Error::format(
                ctx,
                "grid: gsd, patch_size and step must be positive",
            ));
        }
        if g.step > g.patch_size {
            return Err(Error::format(
                ctx,
                "grid: step larger than patch_size leaves gaps",
            ));
        }
        if g.patch_size > 1 << 15 || g.rows == 0 || g.cols == 0 {
            return Err(Error::format(ctx, "grid: absurd patch_size or empty grid"));
        }
        if !(self.height_min.is_finite()
            && self.height_max.is_finite()
            && self.height_max >= self.height_min)
        {
            return Err(Error::format(
                ctx,
                "height_min/height_max must be finite, min ≤ max",
            ));
        }
        if self.origin.iter().any(|v| !v.is_finite()) {
            return Err(Error::format(ctx, "origin must be finite"));
        }
        if self.patches.len() != g.patch_count() {
            return Err(Error::format(
                ctx,
                format!(
                    "{} patches listed, the {}×{} grid has {}",
                    self.patches.len(),
                    g.rows,
                    g.cols,
                    g.patch_count()
                ),
            ));
        }
        let mut seen = HashSet::new();
        for p in &self.patches {
            check_id(&p.id, ctx)?;
            if !seen.insert((p.row, p.col)) || p.row >= g.rows || p.col >= g.cols {
                return Err(Error::format(
                    ctx,
                    format!(
                        "patch {}: grid position ({}, {}) duplicated or outside the grid",
                        p.id, p.row, p.col
                    ),
                ));
            }
            if p.width != g.patch_size || p.height != g.patch_size {
                return Err(Error::format(
                    ctx,
                    format!("patch {}: size differs from the grid", p.id),
                ));
            }
            let optional = [&p.files.height16, &p.files.coverage];
            let files = [&p.files.color, &p.files.height]
                .into_iter()
                .chain(optional.into_iter().flatten());
            for f in files {
                fsx::safe_join(dir, f, ctx)?;
            }
        }
        let ids: HashSet<&str> = self.patches.iter().map(|p| p.id.as_str()).collect();
        if ids.len() != self.patches.len() {
            return Err(Error::format(ctx, "duplicate patch ids"));
        }
        Ok(())
    }

    /// Index into `patches` of the patch at grid position `(row, col)`.
    pub fn patch_index(&self, row: u32, col: u32) -> Option<usize> {
        // bev-render writes patches in row-major order; fall back to a search otherwise.
        let i = (row * self.grid.cols + col) as usize;
        match self.patches.get(i) {
            Some(p) if p.row == row && p.col == col => Some(i),
            _ => self
                .patches
                .iter()
                .position(|p| p.row == row && p.col == col),
        }
    }
}

/// An opened scene folder: its manifest and where it lives.
#[derive(Debug, Clone)]
pub struct Scene {
    pub dir: PathBuf,
    pub manifest: SceneManifest,
    /// SHA-256 of `manifest.json`, for later stages to record.
    pub manifest_sha256: String,
}

impl Scene {
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        if !path.is_file() {
            return Err(Error::invalid(format!(
                "{}: no scene manifest (is this a bev-render output folder?)",
                path.display()
            )));
        }
        let manifest: SceneManifest = fsx::read_json(&path)?;
        manifest.validate(dir, &path)?;
        Ok(Scene {
            dir: dir.to_path_buf(),
            manifest_sha256: fsx::sha256_file(&path)?,
            manifest,
        })
    }

    /// Absolute path of a scene file named by a (validated) manifest entry.
    pub fn path(&self, rel: &str) -> Result<PathBuf> {
        fsx::safe_join(&self.dir, rel, &self.dir.join(MANIFEST_FILE))
    }
}

/// A manifest a stage read, recorded by the stage that read it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputRef {
    /// What the input was (`scene`, `masks`, `inpainted`, `mesh`).
    pub role: String,
    /// As given on the command line; informational only.
    pub path: String,
    pub sha256: String,
}

/// One patch's files written by a stage, by key ([`keys`]), relative to the stage folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StagePatch {
    pub id: String,
    pub files: BTreeMap<String, String>,
}

/// `manifest.json` of every stage after `bev-render`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageManifest {
    pub version: u32,
    /// `masks`, `inpainted`, ….
    pub kind: String,
    pub tool: ToolInfo,
    #[serde(default)]
    pub inputs: Vec<InputRef>,
    /// The flags the stage ran with.
    #[serde(default)]
    pub params: serde_json::Value,
    pub patches: Vec<StagePatch>,
    /// Stage-specific figures (counts, metrics).
    #[serde(default)]
    pub summary: serde_json::Value,
}

impl StageManifest {
    pub fn new(kind: &str, tool: ToolInfo) -> Self {
        StageManifest {
            version: CONTRACT_VERSION,
            kind: kind.into(),
            tool,
            inputs: vec![],
            params: serde_json::Value::Null,
            patches: vec![],
            summary: serde_json::Value::Null,
        }
    }

    /// Reads `dir/manifest.json`, checks its kind, version, ids and paths, and, given the
    /// scene, that it names exactly the scene's patches.
    pub fn open(dir: &Path, kind: &str, scene: Option<&SceneManifest>) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        if !path.is_file() {
            return Err(Error::invalid(format!(
                "{}: no {kind} manifest",
                path.display()
            )));
        }
        let m: StageManifest = fsx::read_json(&path)?;
        check_version(m.version, &path)?;
        if m.kind != kind {
            return Err(Error::format(
                &path,
                format!("kind {:?}, expected {kind:?}", m.kind),
            ));
        }
        let mut ids = HashSet::new();
        for p in &m.patches {
            check_id(&p.id, &path)?;
            if !ids.insert(p.id.as_str()) {
                return Err(Error::format(&path, format!("patch {} listed twice", p.id)));
            }
            for rel in p.files.values() {
                fsx::safe_join(dir, rel, &path)?;
            }
        }
        if let Some(scene) = scene {
            for sp in &scene.patches {
                if !ids.contains(sp.id.as_str()) {
                    return Err(Error::format(
                        &path,
                        format!("scene patch {} has no entry", sp.id),
                    ));
                }
            }
            if ids.len() != scene.patches.len() {
                return Err(Error::format(
                    &path,
                    "lists patches the scene does not have",
                ));
            }
        }
        Ok(m)
    }

    /// The entry of patch `id`.
    pub fn patch(&self, id: &str) -> Option<&StagePatch> {
        self.patches.iter().find(|p| p.id == id)
    }

    /// Absolute path of file `key` of patch `id` inside `dir`, or an error naming both.
    pub fn file(&self, dir: &Path, id: &str, key: &str) -> Result<PathBuf> {
        let ctx = dir.join(MANIFEST_FILE);
        let rel = self
            .patch(id)
            .and_then(|p| p.files.get(key))
            .ok_or_else(|| Error::format(&ctx, format!("patch {id} has no {key:?} file")))?;
        fsx::safe_join(dir, rel, &ctx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_manifest_refuses_escaping_paths() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = StageManifest::new("masks", ToolInfo::new("t", "0"));
        m.patches.push(StagePatch {
            id: "r000c000".into(),
            files: [(keys::MASK.to_string(), "../evil.png".to_string())].into(),
        });
        fsx::write_json_atomic(&dir.path().join(MANIFEST_FILE), &m).unwrap();
        let e = StageManifest::open(dir.path(), "masks", None).unwrap_err();
        assert!(e.to_string().contains(".."), "{e}");

        m.patches[0]
            .files
            .insert(keys::MASK.into(), "r000c000.png".into());
        fsx::write_json_atomic(&dir.path().join(MANIFEST_FILE), &m).unwrap();
        assert!(StageManifest::open(dir.path(), "masks", None).is_ok());
        assert!(StageManifest::open(dir.path(), "inpainted", None).is_err());

        m.version = 99;
        fsx::write_json_atomic(&dir.path().join(MANIFEST_FILE), &m).unwrap();
        assert!(StageManifest::open(dir.path(), "masks", None).is_err());
    }

    #[test]
    fn bad_json_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(MANIFEST_FILE),
            b"{\"version\": 1, \"grid\": ",
        )
        .unwrap();
        let e = Scene::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("manifest.json") && e.contains("JSON"), "{e}");
        let e = Scene::open(&dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no scene manifest"), "{e}");
    }
}
