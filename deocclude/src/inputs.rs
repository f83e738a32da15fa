//! Reading a stage's inputs: the scene and the stage folders before it, patch by patch.
//!
//! Every stage after `bev-render` reads the same way: open the manifests (kind, version,
//! ids, paths, and that they name exactly the scene's patches), map a patch to its file by
//! key, read it, and check it has the scene's patch size. This module is that one way, so a
//! missing entry or a raster of the wrong size gives the same one-line error, naming the
//! file, in every stage.
//!
//! Patches are addressed by the grid's row-major index `i` (what [`crate::mosaic::locate`]
//! and [`crate::store`] use), not by their position in the manifest's list.

use crate::error::{Error, Result};
use crate::fsx;
use crate::layers::MaskLayers;
use crate::manifest::{MANIFEST_FILE, PatchEntry, Scene, StageManifest, keys, patch_id};
use crate::mesh::{Mesh, MeshLimits, UpAxis};
use crate::raster::{self, Gray16Image, HeightMap};
use image::{GrayImage, RgbImage};
use std::path::{Path, PathBuf};

/// Reads what a stage's `--mesh` names: a mesh file ([`crate::mesh::load`]) or a 3D Tiles
/// tileset (`tileset.json` or its folder), whose finest level of detail comes back as one
/// scene-frame mesh ([`crate::tiles::load_finest`]), validated like a file's. Here, not in
/// `mesh`, because the tileset reader is built on `mesh`.
pub fn load_mesh(path: &Path, up: Option<UpAxis>, limits: &MeshLimits) -> Result<Mesh> {
    if !crate::tiles::is_tileset(path) {
        return crate::mesh::load(path, up, limits);
    }
    let mesh = crate::tiles::load_finest(path, up, limits)?;
    mesh.validate(path)?;
    Ok(mesh)
}

/// Fails unless a raster read from `path` has the scene's patch size `n`.
pub fn check_patch_size(
    what: &str,
    path: &Path,
    id: &str,
    (w, h): (u32, u32),
    n: u32,
) -> Result<()> {
    if (w, h) != (n, n) {
        return Err(Error::format(
            path,
            format!("{what} of patch {id} is {w}×{h}, the scene's patches are {n}×{n}"),
        ));
    }
    Ok(())
}

impl Scene {
    /// The scene's patch of grid row-major index `i`.
    pub fn entry(&self, i: usize) -> Result<&PatchEntry> {
        let g = self.manifest.grid;
        let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
        self.manifest
            .patch_index(row, col)
            .map(|k| &self.manifest.patches[k])
            .ok_or_else(|| {
                Error::format(
                    self.dir.join(MANIFEST_FILE),
                    format!("no patch {} (row {row}, column {col})", patch_id(row, col)),
                )
            })
    }

    /// Every patch in grid row-major order.
    pub fn entries(&self) -> Result<Vec<&PatchEntry>> {
        (0..self.manifest.grid.patch_count())
            .map(|i| self.entry(i))
            .collect()
    }

    /// The BEV colour of patch `p`, size-checked.
    pub fn read_color(&self, p: &PatchEntry) -> Result<RgbImage> {
        let path = self.path(&p.files.color)?;
        let img = raster::read_rgb(&path)?;
        check_patch_size("color", &path, &p.id, img.dimensions(), self.patch_size())?;
        Ok(img)
    }

    /// The BEV height of patch `p`, size-checked.
    pub fn read_height(&self, p: &PatchEntry) -> Result<HeightMap> {
        let path = self.path(&p.files.height)?;
        let h = raster::read_exr(&path)?;
        check_patch_size(
            "height",
            &path,
            &p.id,
            (h.width, h.height),
            self.patch_size(),
        )?;
        Ok(h)
    }

    fn patch_size(&self) -> u32 {
        self.manifest.grid.patch_size
    }
}

/// A stage's output folder opened as the input of a later stage.
#[derive(Debug, Clone)]
pub struct StageDir {
    pub dir: PathBuf,
    pub manifest: StageManifest,
    /// SHA-256 of its `manifest.json`, for the reading stage to record.
    pub sha256: String,
    /// The scene's patch size, which every raster must have.
    size: u32,
}

impl StageDir {
    /// Opens `dir` as a stage folder of `kind` (`masks`, `inpainted`) for `scene`.
    pub fn open(dir: &Path, kind: &str, scene: &Scene) -> Result<Self> {
        let manifest = StageManifest::open(dir, kind, Some(&scene.manifest))?;
        Ok(StageDir {
            dir: dir.to_path_buf(),
            sha256: fsx::sha256_file(&dir.join(MANIFEST_FILE))?,
            manifest,
            size: scene.manifest.grid.patch_size,
        })
    }

    /// The path of patch `id`'s file `key`, or an error naming both.
    pub fn file(&self, id: &str, key: &str) -> Result<PathBuf> {
        self.manifest.file(&self.dir, id, key)
    }

    /// Whether every patch lists a `key` file (e.g. segment's instance ids).
    pub fn all_have(&self, key: &str) -> bool {
        self.manifest
            .patches
            .iter()
            .all(|p| p.files.contains_key(key))
    }

    /// Whether any patch lists a `key` file (e.g. a shadow layer).
    pub fn any_has(&self, key: &str) -> bool {
        self.manifest
            .patches
            .iter()
            .any(|p| p.files.contains_key(key))
    }

    /// Fails before any work when a file listed for one of `ids` under one of `keys` is
    /// missing on disk.
    pub fn check_present(&self, ids: &[&str], keys: &[&str]) -> Result<()> {
        for id in ids {
            for key in keys {
                let p = self.file(id, key)?;
                if !p.is_file() {
                    return Err(Error::invalid(format!(
                        "{}: missing (listed for patch {id})",
                        p.display()
                    )));
                }
            }
        }
        Ok(())
    }

    /// Patch `id`'s 8-bit raster `key`, size-checked.
    pub fn read_gray8(&self, id: &str, key: &str) -> Result<GrayImage> {
        let path = self.file(id, key)?;
        let img = raster::read_gray8(&path)?;
        check_patch_size(key, &path, id, img.dimensions(), self.size)?;
        Ok(img)
    }

    /// Patch `id`'s 16-bit raster `key` (instance ids), size-checked.
    pub fn read_gray16(&self, id: &str, key: &str) -> Result<Gray16Image> {
        let path = self.file(id, key)?;
        let img = raster::read_gray16(&path)?;
        check_patch_size(key, &path, id, img.dimensions(), self.size)?;
        Ok(img)
    }

    /// Patch `id`'s colour raster `key`, size-checked.
    pub fn read_rgb(&self, id: &str, key: &str) -> Result<RgbImage> {
        let path = self.file(id, key)?;
        let img = raster::read_rgb(&path)?;
        check_patch_size(key, &path, id, img.dimensions(), self.size)?;
        Ok(img)
    }

    /// Patch `id`'s height raster `key`, size-checked.
    pub fn read_height(&self, id: &str, key: &str) -> Result<HeightMap> {
        let path = self.file(id, key)?;
        let h = raster::read_exr(&path)?;
        check_patch_size(key, &path, id, (h.width, h.height), self.size)?;
        Ok(h)
    }

    /// Patch `id`'s mask with its shadow layer when listed (see [`crate::layers`]),
    /// size-checked.
    pub fn read_mask_layers(&self, id: &str) -> Result<MaskLayers> {
        let l = MaskLayers::read(&self.manifest, &self.dir, id)?;
        if (l.width, l.height) != (self.size, self.size) {
            let path = self.file(id, keys::MASK)?;
            check_patch_size(keys::MASK, &path, id, (l.width, l.height), self.size)?;
        }
        Ok(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::{StagePatch, ToolInfo};

    fn stage(dir: &Path, size: u32, listed: &str) -> StageDir {
        let mut m = StageManifest::new("masks", ToolInfo::new("t", "0"));
        m.patches.push(StagePatch {
            id: "r000c000".into(),
            files: [(keys::MASK.to_string(), listed.to_string())].into(),
        });
        StageDir {
            dir: dir.to_path_buf(),
            manifest: m,
            sha256: String::new(),
            size,
        }
    }

    #[test]
    fn a_raster_of_the_wrong_size_is_named_with_both_sizes() {
        let dir = tempfile::tempdir().unwrap();
        raster::write_png(&dir.path().join("m.png"), &GrayImage::new(4, 3)).unwrap();
        let s = stage(dir.path(), 4, "m.png");
        let e = s
            .read_gray8("r000c000", keys::MASK)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("m.png") && e.contains("4×3") && e.contains("4×4"),
            "{e}"
        );
        let ok = stage(dir.path(), 4, "m.png");
        assert!(ok.read_mask_layers("r000c000").is_err());
        raster::write_png(&dir.path().join("m.png"), &GrayImage::new(4, 4)).unwrap();
        assert_eq!(
            ok.read_gray8("r000c000", keys::MASK).unwrap().dimensions(),
            (4, 4)
        );
        assert_eq!(ok.read_mask_layers("r000c000").unwrap().width, 4);
    }

    #[test]
    fn a_listed_file_missing_on_disk_fails_up_front() {
        let dir = tempfile::tempdir().unwrap();
        let s = stage(dir.path(), 4, "gone.png");
        let e = s
            .check_present(&["r000c000"], &[keys::MASK])
            .unwrap_err()
            .to_string();
        assert!(e.contains("gone.png") && e.contains("r000c000"), "{e}");
        let e = s.file("r000c001", keys::MASK).unwrap_err().to_string();
        assert!(e.contains("r000c001"), "{e}");
    }
}
