//! The scene's colour-only pixels, relit before the fill ([`crate::relight`] per patch).
//!
//! Every patch's mask and shadow layer are read through `deocclude::layers` (so a bad
//! shadow layer fails here, before anything is written), each patch with colour-only
//! pixels is relit from its own rasters, and each global pixel keeps its owner patch's
//! value. The fill then sees the relit pixels as known ground (they are no longer in its
//! mask, their relit colour is its input), so an occluder's footprint next to its shadow is
//! filled from relit ground, and the write pass gives colour-only pixels their input
//! height back, bit for bit.

use crate::relight;
use anyhow::Result;
use deocclude::grid::Grid;
use deocclude::inputs::StageDir;
use deocclude::layers::MaskLayers;
use deocclude::manifest::Scene;
use deocclude::{mosaic, raster};
use image::{GrayImage, RgbImage};
use rayon::prelude::*;

/// Relit colours by global pixel index (`gy · global width + gx`), sorted.
#[derive(Debug, Default)]
pub struct Relit {
    gw: u64,
    entries: Vec<(u64, [u8; 3])>,
    /// Colour-only pixels (owner rule) and those left to the fill.
    pub colour_only: usize,
    pub fallback: usize,
    /// Per patch and surface: gain, penumbra width, pixels (for the log and manifest).
    pub gains: Vec<([f32; 3], f32, usize)>,
    /// The scene's dominant pair log ratio every patch started from (given or estimated).
    pub prior: Option<[f32; 3]>,
}

impl Relit {
    /// The relit colour of global pixel `(gx, gy)`, if it was relit.
    pub fn get(&self, gx: u64, gy: u64) -> Option<[u8; 3]> {
        let g = gy * self.gw + gx;
        self.entries
            .binary_search_by_key(&g, |e| e.0)
            .ok()
            .map(|k| self.entries[k].1)
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Every relit pixel of the `n × n` patch at global `(ox, oy)`: `(x, y, colour)`.
    pub fn in_patch(&self, ox: u64, oy: u64, n: u64) -> impl Iterator<Item = (u32, u32, [u8; 3])> {
        (0..n).flat_map(move |y| {
            let a = (oy + y) * self.gw + ox;
            let lo = self.entries.partition_point(|e| e.0 < a);
            let hi = self.entries.partition_point(|e| e.0 < a + n);
            self.entries[lo..hi]
                .iter()
                .map(move |e| ((e.0 - a) as u32, y as u32, e.1))
        })
    }

    /// Takes the relit pixels out of a patch's fill mask.
    pub fn unmask(&self, grid: &Grid, i: usize, mask: &mut GrayImage) {
        let (ox, oy) = origin(grid, i);
        for (x, y, _) in self.in_patch(ox, oy, grid.patch_size as u64) {
            mask.put_pixel(x, y, image::Luma([0]));
        }
    }

    /// Pastes the relit colours into a patch's colour.
    pub fn paste(&self, grid: &Grid, i: usize, rgb: &mut RgbImage) {
        let (ox, oy) = origin(grid, i);
        for (x, y, c) in self.in_patch(ox, oy, grid.patch_size as u64) {
            rgb.put_pixel(x, y, image::Rgb(c));
        }
    }
}

/// A patch's layers, colour and height.
type Loaded = (MaskLayers, RgbImage, raster::HeightMap);

fn origin(grid: &Grid, i: usize) -> (u64, u64) {
    grid.patch_origin_px(i as u32 / grid.cols, i as u32 % grid.cols)
}

/// Reads every patch's layers and relights its colour-only pixels. `scene`'s patches must
/// be in grid row-major order (as `mosaic::locate` indexes them). `prior` replaces the
/// scene's estimate ([`relight::scene_prior`]): one value per map, so that the regions of a
/// sharded run relight as the whole run does (`docs/scale.md`).
pub fn relight_scene(
    scene: &Scene,
    masks: &StageDir,
    params: &relight::Params,
    prior: Option<[f32; 3]>,
) -> Result<Relit> {
    let grid = scene.manifest.grid;
    let n = grid.patch_size;
    let (gw, _) = grid.global_size();
    let entries = &scene.manifest.patches;
    let batch = rayon::current_num_threads().max(1);
    let mut out = Relit {
        gw,
        ..Default::default()
    };
    let load = |p: &deocclude::manifest::PatchEntry| -> Result<Option<Loaded>> {
        let layers = masks.read_mask_layers(&p.id)?;
        if layers.colour_only_pixels() == 0 {
            return Ok(None);
        }
        let rgb = scene.read_color(p)?;
        let height = scene.read_height(p)?;
        Ok(Some((layers, rgb, height)))
    };
    // Pass 1: the scene's dominant pair ratio, the prior of every patch's estimate.
    let mut samples = vec![];
    for chunk in entries.chunks(batch).filter(|_| prior.is_none()) {
        let got = chunk
            .par_iter()
            .map(|p| -> Result<Vec<[f32; 3]>> {
                Ok(match load(p)? {
                    Some((layers, rgb, height)) => {
                        let px: &[[u8; 3]] = rgb.as_raw().as_chunks::<3>().0;
                        relight::pair_log_ratios(
                            n as usize,
                            n as usize,
                            px,
                            &height.data,
                            &layers,
                            params,
                        )
                    }
                    None => vec![],
                })
            })
            .collect::<Result<Vec<_>>>()?;
        samples.extend(got.into_iter().flatten());
    }
    let prior = prior.or_else(|| relight::scene_prior(&samples, params));
    out.prior = prior;
    // Pass 2: relight each patch.
    for (b, chunk) in entries.chunks(batch).enumerate() {
        let got = chunk
            .par_iter()
            .enumerate()
            .map(|(k, p)| -> Result<_> {
                let i = b * batch + k;
                let Some((layers, rgb, height)) = load(p)? else {
                    return Ok((vec![], 0, 0, vec![]));
                };
                let px: &[[u8; 3]] = rgb.as_raw().as_chunks::<3>().0;
                let (relit, st) = relight::relight(
                    n as usize,
                    n as usize,
                    px,
                    &height.data,
                    &layers,
                    prior,
                    params,
                );
                let (ox, oy) = grid.patch_origin_px(p.row, p.col);
                let owned = |x: u32, y: u32| {
                    mosaic::locate(&grid, (ox + x as u64) as i64, (oy + y as u64) as i64)
                        == Some((i, x, y))
                };
                let mut keep = Vec::with_capacity(relit.len());
                let mut lookup = relit.iter().peekable();
                let (mut colour, mut fallback) = (0usize, 0usize);
                for (j, &r) in layers.raw().iter().enumerate() {
                    if r != 1 {
                        continue;
                    }
                    let (x, y) = ((j % n as usize) as u32, (j / n as usize) as u32);
                    while lookup.peek().is_some_and(|e| (e.0 as usize) < j) {
                        lookup.next();
                    }
                    let hit = lookup.peek().filter(|e| e.0 as usize == j).map(|e| e.1);
                    if !owned(x, y) {
                        continue;
                    }
                    colour += 1;
                    match hit {
                        Some(c) => keep.push(((oy + y as u64) * gw + ox + x as u64, c)),
                        None => fallback += 1,
                    }
                }
                Ok((keep, colour, fallback, st.gains))
            })
            .collect::<Result<Vec<_>>>()?;
        for (keep, c, f, g) in got {
            out.entries.extend(keep);
            out.colour_only += c;
            out.fallback += f;
            out.gains.extend(g);
        }
    }
    out.entries.sort_unstable_by_key(|e| e.0);
    Ok(out)
}
