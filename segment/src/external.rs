//! The `external` backend: masks another tool wrote in the contract's layout.
//!
//! The folder is either a stage folder (`manifest.json` of kind `masks` listing every
//! scene patch under key `mask`, optionally `instances`) or a bare folder with one
//! `<id>.png` per scene patch. Every mask must be an 8-bit gray PNG of the patch's size
//! (instances: 16-bit); anything else is refused before a single file is written. Each
//! instance id (or, without instances, each 8-connected component of the mask) becomes a
//! detection that goes through the same refinement and merge as the other backends.

use crate::backend::{Backend, Detection, PatchInput};
use crate::morph::label_components;
use crate::region::Region;
use deocclude::inputs::check_patch_size;
use deocclude::manifest::{MANIFEST_FILE, SceneManifest, StageManifest, keys};
use deocclude::{Error, Result, raster};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug)]
pub struct ExternalBackend {
    /// Per patch id: mask file and optional instances file.
    files: HashMap<String, (PathBuf, Option<PathBuf>)>,
    size: u32,
}

impl ExternalBackend {
    /// Checks the folder against the scene: one mask per patch, right size and encoding.
    pub fn open(dir: &Path, scene: &SceneManifest) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::invalid(format!(
                "--masks-in {}: not a folder",
                dir.display()
            )));
        }
        let mut files = HashMap::new();
        if dir.join(MANIFEST_FILE).is_file() {
            let m = StageManifest::open(dir, "masks", Some(scene))?;
            for p in &scene.patches {
                let mask = m.file(dir, &p.id, keys::MASK)?;
                let inst = m
                    .patch(&p.id)
                    .and_then(|e| e.files.get(keys::INSTANCES))
                    .map(|_| m.file(dir, &p.id, keys::INSTANCES))
                    .transpose()?;
                files.insert(p.id.clone(), (mask, inst));
            }
        } else {
            for p in &scene.patches {
                let f = dir.join(format!("{}.png", p.id));
                if !f.is_file() {
                    return Err(Error::invalid(format!(
                        "{}: missing (external masks need one <id>.png per scene patch, \
                         or a masks manifest.json)",
                        f.display()
                    )));
                }
                files.insert(p.id.clone(), (f, None));
            }
        }
        let size = scene.grid.patch_size;
        let b = ExternalBackend { files, size };
        // Validate everything up front, so a bad file fails the run before any output.
        for p in &scene.patches {
            b.read(&p.id)?;
        }
        Ok(b)
    }

    fn read(&self, id: &str) -> Result<(image::GrayImage, Option<raster::Gray16Image>)> {
        let (mf, inf) = self
            .files
            .get(id)
            .ok_or_else(|| Error::invalid(format!("external masks: no entry for patch {id}")))?;
        let m = raster::read_gray8(mf)?;
        check_patch_size("mask", mf, id, m.dimensions(), self.size)?;
        let inst = match inf {
            None => None,
            Some(f) => {
                let i = raster::read_gray16(f)?;
                check_patch_size("instances", f, id, i.dimensions(), self.size)?;
                Some(i)
            }
        };
        Ok((m, inst))
    }
}

impl Backend for ExternalBackend {
    fn name(&self) -> &'static str {
        "external"
    }

    fn detect(&self, p: &PatchInput<'_>) -> Result<Vec<Detection>> {
        let (m, inst) = self.read(p.id)?;
        let (w, h) = (m.width() as usize, m.height() as usize);
        let fg: Vec<bool> = m.as_raw().iter().map(|&v| v >= 128).collect();
        let labels: Vec<u32> = match &inst {
            Some(i) => {
                let mut l: Vec<u32> = i
                    .as_raw()
                    .iter()
                    .zip(&fg)
                    .map(|(&l, &f)| if f { l as u32 } else { 0 })
                    .collect();
                // Masked pixels the instances left at 0 form components of their own.
                let rest: Vec<bool> = fg.iter().zip(&l).map(|(&f, &l)| f && l == 0).collect();
                if rest.iter().any(|&b| b) {
                    let (lab, _) = label_components(&rest, w, h);
                    for (v, r) in l.iter_mut().zip(lab) {
                        if r > 0 {
                            *v = 65536 + r;
                        }
                    }
                }
                l
            }
            None => label_components(&fg, w, h).0,
        };
        let mut boxes: std::collections::BTreeMap<u32, [i32; 4]> = Default::default();
        for y in 0..h {
            for x in 0..w {
                let l = labels[y * w + x];
                if l == 0 {
                    continue;
                }
                let b = boxes
                    .entry(l)
                    .or_insert([i32::MAX, i32::MAX, i32::MIN, i32::MIN]);
                b[0] = b[0].min(x as i32);
                b[1] = b[1].min(y as i32);
                b[2] = b[2].max(x as i32 + 1);
                b[3] = b[3].max(y as i32 + 1);
            }
        }
        Ok(boxes
            .iter()
            .map(|(&l, b)| Detection {
                class: "external".into(),
                score: 1.0,
                region: Region::from_fn(
                    b[0],
                    b[1],
                    (b[2] - b[0]) as u32,
                    (b[3] - b[1]) as u32,
                    |x, y| labels[y as usize * w + x as usize] == l,
                ),
            })
            .collect())
    }
}
