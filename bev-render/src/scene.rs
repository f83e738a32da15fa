//! A whole scene: choosing the grid, rendering every patch in parallel, encoding the
//! four layers and the manifest into a staging folder that replaces `out` only once
//! complete. Encoded files are written by I/O threads beside the rayon workers, so the
//! fsync of one patch overlaps the rendering of the next.

use crate::raster::{Bins, DrawOptions, MAX_EXTENT_PX, PatchRaster, Renderer};
use deocclude::error::{Error, Result};
use deocclude::fsx::StagingDir;
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{
    self, MANIFEST_FILE, PatchEntry, PatchFiles, SceneManifest, SourceInfo, ToolInfo,
};
use deocclude::mesh::{self, Mesh};
use deocclude::raster;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// Largest number of patches a scene may have; beyond it the GSD is surely a mistake.
pub const MAX_PATCHES: usize = 100_000;

/// What to render.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Metres per pixel; derived from the mesh when `None` ([`derive_gsd`]).
    pub gsd: Option<f64>,
    pub patch_size: u32,
    /// Fraction of a patch shared with its neighbour, in `[0, 1)`.
    pub overlap: f64,
    /// Scene-frame rectangle; the mesh's XY extent when `None`.
    pub bounds: Option<Bounds>,
    /// Hides the progress bar.
    pub quiet: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        // The paper's patches: 2048 px with 50 % overlap.
        RenderOptions {
            gsd: None,
            patch_size: 2048,
            overlap: 0.5,
            bounds: None,
            quiet: true,
        }
    }
}

/// Where a derived GSD came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GsdSource {
    Given,
    Texture,
    VertexSpacing,
}

/// The grid and camera of a scene, decided before anything is drawn.
#[derive(Debug, Clone)]
pub struct Plan {
    pub grid: Grid,
    pub bounds: Bounds,
    pub gsd_source: GsdSource,
    pub height_min: f64,
    pub height_max: f64,
    pub eye_z: f64,
    pub near: f64,
    pub far: f64,
    /// The core of a region (`bev-render --core`), recorded in the manifest.
    pub core: Option<Bounds>,
}

/// Rounds to two significant digits (0.457 → 0.46, 0.1249 → 0.12).
fn round_sensible(x: f64) -> f64 {
    let e = x.log10().floor() - 1.0;
    let g = 10f64.powf(e);
    let r = (x / g).round() * g;
    // Print-friendly: drop the binary noise of the multiplication.
    format!("{r:.12}").parse().unwrap_or(r)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    Some(*m)
}

fn xy_area(p: &[[f32; 3]], t: &[u32; 3]) -> f64 {
    let [a, b, c] = t.map(|i| p[i as usize]);
    let (x1, y1) = (b[0] as f64 - a[0] as f64, b[1] as f64 - a[1] as f64);
    let (x2, y2) = (c[0] as f64 - a[0] as f64, c[1] as f64 - a[1] as f64);
    0.5 * (x1 * y2 - x2 * y1).abs()
}

/// One triangle's vote for the GSD ([`derive_gsd`]).
#[derive(Debug, Clone, Copy)]
pub enum GsdSample {
    /// The ground size of one texel, `sqrt(XY area / texel area)` (textured triangles).
    Texel(f64),
    /// The vertex spacing `sqrt(2 · XY area)` (every triangle facing up).
    Spacing(f64),
}

/// Every [`GsdSample`] of `mesh`'s triangles, in order.
pub fn gsd_samples(mesh: &Mesh, f: impl FnMut(GsdSample)) {
    let sizes: Vec<(u32, u32)> = mesh
        .images
        .iter()
        .map(|i| (i.image.width(), i.image.height()))
        .collect();
    gsd_samples_sized(mesh, &sizes, f)
}

/// [`gsd_samples`] with the images' (width, height) given by image index instead of
/// taken from the decoded images (which may be placeholders,
/// `deocclude::tiles::Tileset::load_content_geometry`).
pub fn gsd_samples_sized(mesh: &Mesh, sizes: &[(u32, u32)], mut f: impl FnMut(GsdSample)) {
    for p in &mesh.primitives {
        let tex = p
            .material
            .and_then(|m| mesh.materials.get(m))
            .and_then(|m| m.base_color_texture.as_ref());
        let uvs = tex.and_then(|t| {
            if t.tex_coord == 0 {
                p.uv0.as_ref()
            } else {
                p.uv1.as_ref()
            }
        });
        let size = tex
            .and_then(|t| sizes.get(t.image))
            .map(|&(w, h)| (w as f64, h as f64));
        for t in &p.indices {
            let a = xy_area(&p.positions, t);
            if a.is_nan() || a <= 0.0 {
                continue;
            }
            f(GsdSample::Spacing((2.0 * a).sqrt()));
            if let (Some(uvs), Some((w, h))) = (uvs, size) {
                let [u0, u1, u2] = t.map(|i| uvs[i as usize]);
                let ta = 0.5
                    * (((u1[0] - u0[0]) as f64) * ((u2[1] - u0[1]) as f64)
                        - ((u2[0] - u0[0]) as f64) * ((u1[1] - u0[1]) as f64))
                        .abs()
                    * w
                    * h;
                if ta > 0.0 {
                    f(GsdSample::Texel((a / ta).sqrt()));
                }
            }
        }
    }
}

/// The GSD a mesh deserves: the median over textured triangles of the ground size of one
/// texel, `sqrt(XY area / texel area)`, so a pixel is about a texel; without textures the
/// median vertex spacing `sqrt(2 · XY area)` (the cell size of a gridded mesh). Rounded
/// to two significant digits ([`round_gsd`]). `None` when no triangle faces up.
pub fn derive_gsd(mesh: &Mesh) -> Option<(f64, GsdSource)> {
    let mut texel = vec![];
    let mut spacing = vec![];
    gsd_samples(mesh, |s| match s {
        GsdSample::Texel(v) => texel.push(v),
        GsdSample::Spacing(v) => spacing.push(v),
    });
    if let Some(m) = median(texel) {
        return Some((round_gsd(m), GsdSource::Texture));
    }
    median(spacing).map(|m| (round_gsd(m), GsdSource::VertexSpacing))
}

/// A median GSD rounded as [`derive_gsd`] does: to two significant digits.
pub fn round_gsd(x: f64) -> f64 {
    round_sensible(x)
}

/// Decides the grid: bounds (default: the mesh's XY extent, which must be met by any
/// bounds given), GSD, patches, and the camera above the mesh's top.
pub fn plan(mesh: &Mesh, opts: &RenderOptions) -> Result<Plan> {
    let (lo, hi) =
        mesh::bounding_box(mesh).ok_or_else(|| Error::invalid("the mesh has no triangles"))?;
    plan_extent(lo, hi, || Ok(derive_gsd(mesh)), opts)
}

/// [`plan`] from the mesh's bounding box (`mesh::bounding_box`) and, called only when
/// no GSD is given, its derived GSD ([`derive_gsd`]): what a mesh that is not in memory
/// as a whole (a tileset read tile by tile) provides.
pub fn plan_extent(
    lo: [f32; 3],
    hi: [f32; 3],
    derive: impl FnOnce() -> Result<Option<(f64, GsdSource)>>,
    opts: &RenderOptions,
) -> Result<Plan> {
    let mesh_xy = Bounds {
        min_x: lo[0] as f64,
        min_y: lo[1] as f64,
        max_x: hi[0] as f64,
        max_y: hi[1] as f64,
    };
    if opts.patch_size == 0 {
        return Err(Error::invalid("--patch-size must be at least 1 pixel"));
    }
    if opts.patch_size > 16384 {
        return Err(Error::invalid(format!(
            "--patch-size {} is above the largest raster the contract allows (16384)",
            opts.patch_size
        )));
    }
    let bounds = match opts.bounds {
        Some(b) => {
            // A mesh that is a line or a point along one axis still "meets" bounds
            // containing it.
            let meets = b.min_x <= mesh_xy.max_x
                && mesh_xy.min_x <= b.max_x
                && b.min_y <= mesh_xy.max_y
                && mesh_xy.min_y <= b.max_y;
            if !meets {
                return Err(Error::invalid(format!(
                    "bounds {},{},{},{} miss the mesh, whose XY extent is {},{},{},{} (scene frame)",
                    b.min_x,
                    b.min_y,
                    b.max_x,
                    b.max_y,
                    mesh_xy.min_x,
                    mesh_xy.min_y,
                    mesh_xy.max_x,
                    mesh_xy.max_y
                )));
            }
            b
        }
        None => {
            if !(mesh_xy.width() > 0.0 && mesh_xy.height() > 0.0) {
                return Err(Error::invalid(
                    "the mesh has no extent in X or Y: nothing to see from above",
                ));
            }
            mesh_xy
        }
    };
    let (gsd, gsd_source) = match opts.gsd {
        Some(g) => (g, GsdSource::Given),
        None => derive()?.ok_or_else(|| {
            Error::invalid("cannot derive a GSD: no triangle faces up; pass --gsd")
        })?,
    };
    let grid = Grid::covering(&bounds, gsd, opts.patch_size, opts.overlap)?;
    if grid.patch_count() > MAX_PATCHES {
        return Err(Error::invalid(format!(
            "{}×{} = {} patches of {} px at {gsd} m/px: more than {MAX_PATCHES}; choose a \
             coarser --gsd or smaller --bounds",
            grid.cols,
            grid.rows,
            grid.patch_count(),
            opts.patch_size
        )));
    }
    let far_px = [
        (mesh_xy.min_x - grid.x0).abs(),
        (mesh_xy.max_x - grid.x0).abs(),
        (grid.y0 - mesh_xy.min_y).abs(),
        (grid.y0 - mesh_xy.max_y).abs(),
    ]
    .into_iter()
    .fold(0.0f64, f64::max)
        / gsd;
    if far_px.is_nan() || far_px >= MAX_EXTENT_PX {
        return Err(Error::invalid(format!(
            "the mesh reaches {far_px:.0} px from the grid corner at {gsd} m/px (limit \
             {MAX_EXTENT_PX}): choose a coarser --gsd"
        )));
    }
    let (zmin, zmax) = (lo[2] as f64, hi[2] as f64);
    let margin = (0.01 * (zmax - zmin)).max(1.0);
    let eye_z = zmax + margin;
    Ok(Plan {
        grid,
        bounds,
        gsd_source,
        height_min: zmin,
        height_max: zmax,
        eye_z,
        near: 0.0,
        far: eye_z - zmin + margin,
        core: None,
    })
}

fn to_array(m: glam::DMat4) -> [f64; 16] {
    m.to_cols_array()
}

/// Figures of a finished render.
#[derive(Debug, Clone)]
pub struct RenderStats {
    pub triangles: usize,
    /// Triangle references after binning (a triangle counts once per patch it reaches).
    pub binned: usize,
    pub pixels: u64,
    pub bytes_written: u64,
}

/// A file of the contract's optional ones that [`patch_entries`] always names: our renderer
/// writes every raster, external ones may leave these out.
pub(crate) fn written(f: &Option<String>) -> &str {
    f.as_deref().expect("patch_entries names every file")
}

/// Every patch of `g` as a manifest entry: files under the standard layout, its north-west
/// corner and its camera (shared by mesh and DSM scenes).
pub fn patch_entries(g: &Grid, eye_z: f64, near: f64, far: f64) -> Vec<PatchEntry> {
    let proj = to_array(g.projection_matrix(near, far));
    let mut patches = Vec::with_capacity(g.patch_count());
    for row in 0..g.rows {
        for col in 0..g.cols {
            let id = manifest::patch_id(row, col);
            let (x0, y0) = g.patch_nw(row, col);
            patches.push(PatchEntry {
                files: PatchFiles {
                    color: format!("color/{id}.png"),
                    height: format!("height/{id}.exr"),
                    height16: Some(format!("height16/{id}.tif")),
                    coverage: Some(format!("coverage/{id}.png")),
                },
                id,
                row,
                col,
                x0,
                y0,
                width: g.patch_size,
                height: g.patch_size,
                view: to_array(g.view_matrix(row, col, eye_z)),
                projection: proj,
            });
        }
    }
    patches
}

/// The manifest entries of a plan, without touching the disk.
pub fn manifest_for(plan: &Plan, mesh: &Mesh, source: SourceInfo) -> SceneManifest {
    // A tileset's scene frame is a local east-north-up frame: record it (as a PROJ
    // topocentric string) so the manifest says where the scene is.
    let crs = mesh
        .extras
        .as_ref()
        .and_then(|e| e.pointer("/deocclude_tileset/frame/crs"))
        .and_then(|v| v.as_str())
        .map(String::from);
    manifest_with(plan, mesh.origin, crs, source)
}

/// [`manifest_for`] given the mesh's origin and CRS rather than the mesh.
pub fn manifest_with(
    plan: &Plan,
    origin: [f64; 3],
    crs: Option<String>,
    source: SourceInfo,
) -> SceneManifest {
    let g = &plan.grid;
    let patches = patch_entries(g, plan.eye_z, plan.near, plan.far);
    SceneManifest {
        version: deocclude::CONTRACT_VERSION,
        tool: ToolInfo::new("bev-render", env!("CARGO_PKG_VERSION")),
        source,
        origin,
        crs,
        georef: None,
        bounds: plan.bounds,
        grid: *g,
        core: plan.core,
        height_min: plan.height_min,
        height_max: plan.height_max,
        eye_z: plan.eye_z,
        near: plan.near,
        far: plan.far,
        patches,
    }
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

/// A file encoded by a worker, for an I/O thread to write.
type Encoded = (PathBuf, Vec<u8>);

/// Threads that write (and fsync) the encoded files, so that waiting for the disk does
/// not hold up the rendering workers.
const IO_THREADS: usize = 2;
/// Encoded files waiting for an I/O thread (one patch): bounds the memory (~30 MB a
/// patch at 2048²).
const IO_QUEUE: usize = 4;

/// Encodes one patch's four layers (in parallel) and queues them for writing into the
/// staging folder.
fn encode_patch(
    staging: &StagingDir,
    entry: &PatchEntry,
    r: &PatchRaster,
    hmin: f64,
    hmax: f64,
    tx: &SyncSender<Encoded>,
) -> Result<()> {
    let f = &entry.files;
    let (pc, ph, p16, pcov) = (
        staging.file(&f.color)?,
        staging.file(&f.height)?,
        staging.file(written(&f.height16))?,
        staging.file(written(&f.coverage))?,
    );
    let ((a, b), (c, d)) = rayon::join(
        || {
            rayon::join(
                || raster::png_bytes(&pc, &r.color),
                || raster::exr_bytes(&ph, &r.height),
            )
        },
        || {
            rayon::join(
                || raster::tiff16_bytes(&p16, &raster::normalize16(&r.height, hmin, hmax)),
                || raster::png_bytes(&pcov, &r.coverage),
            )
        },
    );
    for (path, bytes) in [(pc, a?), (ph, b?), (p16, c?), (pcov, d?)] {
        tx.send((path, bytes))
            .map_err(|_| Error::invalid("the file writers stopped"))?;
    }
    Ok(())
}

/// One I/O thread: writes files until the queue closes. After a failure it keeps
/// draining the queue (so no worker blocks on it) and reports the first error.
fn write_files(rx: &Mutex<Receiver<Encoded>>, failed: &AtomicBool) -> Result<u64> {
    let mut written = 0u64;
    let mut first_error = None;
    loop {
        // The lock is held only while waiting for the next file.
        let next = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok((path, bytes)) = next else { break };
        if first_error.is_some() {
            continue;
        }
        match deocclude::fsx::write_bytes_atomic(&path, &bytes) {
            Ok(()) => written += bytes.len() as u64,
            Err(e) => {
                failed.store(true, Ordering::Relaxed);
                first_error = Some(e);
            }
        }
    }
    first_error.map_or(Ok(written), Err)
}

/// Renders `mesh` into the scene folder `out` (see the crate docs for the layout) and
/// returns the manifest written. Uses the current rayon pool. `out` is replaced only when
/// everything is written; on error it is left as it was.
pub fn render_scene(
    mesh: &Mesh,
    source: SourceInfo,
    opts: &RenderOptions,
    out: &Path,
) -> Result<(SceneManifest, RenderStats)> {
    let plan = plan(mesh, opts)?;
    render_plan(mesh, source, &plan, opts.quiet, out)
}

/// [`render_scene`] with a plan already made (e.g. to print it first).
pub fn render_plan(
    mesh: &Mesh,
    source: SourceInfo,
    plan: &Plan,
    quiet: bool,
    out: &Path,
) -> Result<(SceneManifest, RenderStats)> {
    let manifest = manifest_for(plan, mesh, source);
    let draw = |emit: &Emit<'_>| -> Result<usize> {
        let renderer = Renderer::new(mesh)?;
        let bins: Bins = renderer.bin(&plan.grid);
        manifest
            .patches
            .par_iter()
            .enumerate()
            .try_for_each(|(i, entry)| -> Result<()> {
                let r = renderer.render_patch(
                    &plan.grid,
                    entry.row,
                    entry.col,
                    bins.patch(i),
                    DrawOptions::default(),
                );
                emit(i, &r)
            })?;
        Ok(bins.total_refs())
    };
    let (binned, bytes) = write_scene(&manifest, plan, quiet, out, draw)?;
    let stats = RenderStats {
        triangles: mesh.triangle_count(),
        binned,
        pixels: manifest.patches.len() as u64 * (plan.grid.patch_size as u64).pow(2),
        bytes_written: bytes,
    };
    Ok((manifest, stats))
}

/// Hands a finished patch (its index in the manifest, its rasters) to the encoders and
/// writers of [`write_scene`]; callable from any worker.
pub(crate) type Emit<'a> = dyn Fn(usize, &PatchRaster) -> Result<()> + Sync + 'a;

/// Writes the scene folder `out` of `manifest`: `draw` renders every patch once, in any
/// order and on any threads, handing each to the emitter it is given, and returns the
/// triangle references it binned; then the manifest is written and the folder committed.
/// Returns (binned references, bytes written). On error `out` is left as it was.
pub(crate) fn write_scene(
    manifest: &SceneManifest,
    plan: &Plan,
    quiet: bool,
    out: &Path,
    draw: impl FnOnce(&Emit<'_>) -> Result<usize>,
) -> Result<(usize, u64)> {
    // Refuse before the work, not at the final swap.
    if std::fs::symlink_metadata(out).is_ok_and(|m| !m.is_dir()) {
        return Err(Error::invalid(format!(
            "{}: exists and is not a folder",
            out.display()
        )));
    }
    let staging = StagingDir::new(out)?;
    let bar = deocclude::progress::bar(manifest.patches.len() as u64, "patches", quiet);
    let (tx, rx) = sync_channel::<Encoded>(IO_QUEUE);
    let rx = Mutex::new(rx);
    let failed = AtomicBool::new(false);
    let (rendered, written) = std::thread::scope(|s| {
        let writers: Vec<_> = (0..IO_THREADS)
            .map(|_| s.spawn(|| write_files(&rx, &failed)))
            .collect();
        let emit = |i: usize, r: &PatchRaster| -> Result<()> {
            if failed.load(Ordering::Relaxed) {
                // The writer's error is the one reported.
                return Err(Error::invalid("a file could not be written"));
            }
            let entry = &manifest.patches[i];
            encode_patch(&staging, entry, r, plan.height_min, plan.height_max, &tx)?;
            bar.inc(1);
            Ok(())
        };
        let rendered = draw(&emit);
        // The one sender goes: the writers finish the queue and stop.
        drop(tx);
        let mut written = Ok(0u64);
        for w in writers {
            let r = w.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            written = match (written, r) {
                (Ok(a), Ok(b)) => Ok(a + b),
                (Err(e), _) | (Ok(_), Err(e)) => Err(e),
            };
        }
        (rendered, written)
    });
    let written = written?;
    let binned = rendered?;
    bar.finish_and_clear();
    let mpath = staging.path().join(MANIFEST_FILE);
    deocclude::fsx::write_json_atomic(&mpath, manifest)?;
    let bytes = written + file_len(&mpath);
    staging.commit()?;
    Ok((binned, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensible_rounding() {
        assert_eq!(round_sensible(0.457), 0.46);
        assert_eq!(round_sensible(0.1249), 0.12);
        assert_eq!(round_sensible(0.1), 0.1);
        assert_eq!(round_sensible(12.7), 13.0);
    }
}
