//! The software rasterizer: a mesh drawn top-down (orthographic) into one patch of the
//! grid.
//!
//! Exactness comes from three choices:
//! - coverage is decided with integer edge functions on vertices snapped to a 1/256-pixel
//!   grid *in global lattice coordinates* (so overlapping patches agree pixel for pixel),
//!   sampled at pixel centres with a top-left fill rule: a pixel centre on an edge shared
//!   by two triangles belongs to exactly one of them;
//! - heights (and UVs, vertex colors) come from the triangle's plane through its unsnapped
//!   f64 vertices evaluated at the pixel centre, which an orthographic view makes exact;
//! - per pixel the highest surface wins (we look down on a 2.5D map), so winding and
//!   drawing order do not matter.
//!
//! Triangles are binned to patches by their XY bounding box ([`Bins`]) once per scene.

use crate::texture::{DECODE, ENCODE, LodChoice, MipChain, choose_lod, floor_i64, to_fixed};
use deocclude::error::{Error, Result};
use deocclude::grid::Grid;
use deocclude::mesh::{Mesh, Primitive, Wrap};
use deocclude::raster::HeightMap;
use image::{GrayImage, RgbImage};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

/// Sub-pixel precision of the coverage test: 1/256 pixel, as Direct3D's.
const SUB_BITS: u32 = 8;
const SUB: i64 = 1 << SUB_BITS;
/// Largest distance (pixels) of any vertex from the grid's north-west corner; keeps all
/// edge-function arithmetic inside i64 (see `Edge::new`).
pub const MAX_EXTENT_PX: f64 = (1u64 << 26) as f64;

/// How one primitive is shaded.
#[derive(Debug, Clone)]
struct Shade {
    tex: Option<TexBind>,
    /// Linear RGB of the material's baseColorFactor.
    factor: [f32; 3],
    vertex_colors: bool,
}

#[derive(Debug, Clone)]
struct TexBind {
    mip: Arc<MipChain>,
    uv_set: u32,
    wrap_s: Wrap,
    wrap_t: Wrap,
}

/// Primitives prepared for drawing: per-primitive shading and the textures' mip
/// pyramids (built once, shared by all patches). Either one whole mesh
/// ([`Renderer::new`]) or several [`Prepared`] meshes drawn as if concatenated in order
/// ([`Renderer::from_prepared`]), e.g. the tiles of a tileset under a few patches.
#[derive(Debug)]
pub struct Renderer<'a> {
    prims: Vec<&'a Primitive>,
    shades: Vec<Shade>,
    /// Global triangle id of each primitive's first triangle; one extra entry at the end.
    prim_start: Vec<u32>,
}

/// Triangle ids per patch (row-major), ascending within a patch.
#[derive(Debug, Clone)]
pub struct Bins {
    /// Index of the first patch binned (0 for a whole grid).
    first: usize,
    offsets: Vec<usize>,
    ids: Vec<u32>,
}

impl Bins {
    /// The triangles of patch `index` (row-major over the whole grid), which must be one
    /// of the patches binned.
    pub fn patch(&self, index: usize) -> &[u32] {
        let i = index - self.first;
        &self.ids[self.offsets[i]..self.offsets[i + 1]]
    }
    pub fn total_refs(&self) -> usize {
        self.ids.len()
    }
}

/// The rasters of one patch.
#[derive(Debug, Clone)]
pub struct PatchRaster {
    pub color: RgbImage,
    /// Scene-frame Z of the highest surface, NaN where none.
    pub height: HeightMap,
    /// 255 where a surface was hit.
    pub coverage: GrayImage,
    /// With [`DrawOptions::count_hits`]: how many triangles covered each pixel centre
    /// (before the height test), row-major. A watertight surface viewed from above has 1
    /// everywhere inside it.
    pub hits: Option<Vec<u16>>,
}

/// Test and debug switches of [`Renderer::render_patch`].
#[derive(Debug, Clone, Copy, Default)]
pub struct DrawOptions {
    pub count_hits: bool,
}

/// Every image some primitive of `mesh` samples (by [`Mesh::images`] index).
fn used_images(mesh: &Mesh) -> Vec<bool> {
    let mut used = vec![false; mesh.images.len()];
    for p in &mesh.primitives {
        if let Some(t) = p
            .material
            .and_then(|m| mesh.materials.get(m))
            .and_then(|m| m.base_color_texture.as_ref())
            && let Some(u) = used.get_mut(t.image)
        {
            *u = true;
        }
    }
    used
}

/// The shading of every primitive of `mesh`, with `mips[i]` the pyramid of image `i`
/// (present for every image a primitive samples).
fn shades_of(mesh: &Mesh, mips: &[Option<Arc<MipChain>>]) -> Result<Vec<Shade>> {
    let clamp0 = |c: f32| c.clamp(0.0, f32::MAX);
    let mut shades = Vec::with_capacity(mesh.primitives.len());
    for (pi, p) in mesh.primitives.iter().enumerate() {
        let mat = p.material.and_then(|m| mesh.materials.get(m));
        let factor = mat.map_or([1.0; 4], |m| m.base_color_factor);
        let tex = match mat.and_then(|m| m.base_color_texture.as_ref()) {
            Some(t) => {
                let has = match t.tex_coord {
                    0 => p.uv0.is_some(),
                    1 => p.uv1.is_some(),
                    _ => false,
                };
                if !has {
                    return Err(Error::invalid(format!(
                        "primitive {pi}: its material samples TEXCOORD_{}, which the \
                         primitive does not have",
                        t.tex_coord
                    )));
                }
                let mip = mips
                    .get(t.image)
                    .cloned()
                    .flatten()
                    .ok_or_else(|| Error::invalid(format!("image {} missing", t.image)))?;
                Some(TexBind {
                    mip,
                    uv_set: t.tex_coord,
                    wrap_s: t.wrap_s,
                    wrap_t: t.wrap_t,
                })
            }
            None => None,
        };
        shades.push(Shade {
            tex,
            factor: [clamp0(factor[0]), clamp0(factor[1]), clamp0(factor[2])],
            vertex_colors: p.colors.is_some(),
        });
    }
    Ok(shades)
}

/// Mip pyramids shared between meshes that carry the same image (tiles of a tileset
/// often do): an image equal, texel for texel, to the level 0 of a pyramid still in use
/// gets that pyramid instead of a new one. Only weak references are kept, so a pyramid
/// goes with the last mesh that uses it.
#[derive(Debug, Default)]
pub struct MipCache {
    chains: Vec<std::sync::Weak<MipChain>>,
}

impl MipCache {
    /// The pyramid of `img`: an existing one when a live one has the same texels. The
    /// lock is not held while a pyramid is built (the build runs on the rayon pool, whose
    /// threads may be waiting for the lock); two threads building the same image at once
    /// keep the first one registered.
    pub fn pyramid(cache: &Mutex<MipCache>, img: &image::RgbaImage) -> Arc<MipChain> {
        let lock = || cache.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(m) = lock().find(img) {
            return m;
        }
        let built = Arc::new(MipChain::build(img));
        let mut c = lock();
        if let Some(m) = c.find(img) {
            return m;
        }
        c.chains.push(Arc::downgrade(&built));
        built
    }

    fn find(&mut self, img: &image::RgbaImage) -> Option<Arc<MipChain>> {
        self.chains.retain(|w| w.strong_count() > 0);
        self.chains.iter().filter_map(|w| w.upgrade()).find(|m| {
            let l0 = &m.levels[0];
            l0.w == img.width()
                && l0.h == img.height()
                && l0.texels.iter().flatten().eq(img.as_raw().iter())
        })
    }

    /// Pyramids alive (held by some mesh).
    pub fn live(&self) -> usize {
        self.chains.iter().filter(|w| w.strong_count() > 0).count()
    }
}

/// One mesh ready to be drawn as part of a [`Renderer::from_prepared`]: its primitives
/// (normals dropped: a top-down render does not use them) and their shading, with its
/// images decoded into (shared) mip pyramids and dropped.
#[derive(Debug)]
pub struct Prepared {
    primitives: Vec<Primitive>,
    shades: Vec<Shade>,
    triangles: usize,
}

impl Prepared {
    /// Prepares `mesh` (which must have passed `Mesh::validate`), taking the pyramids of
    /// its textures from `cache`.
    pub fn new(mut mesh: Mesh, cache: &Mutex<MipCache>) -> Result<Prepared> {
        let used = used_images(&mesh);
        let mips: Vec<Option<Arc<MipChain>>> = mesh
            .images
            .iter()
            .zip(&used)
            .map(|(img, &u)| u.then(|| MipCache::pyramid(cache, &img.image)))
            .collect();
        let shades = shades_of(&mesh, &mips)?;
        mesh.images.clear();
        for p in &mut mesh.primitives {
            p.normals = None;
        }
        Ok(Prepared {
            triangles: mesh.triangle_count(),
            primitives: mesh.primitives,
            shades,
        })
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles
    }

    /// The mip pyramids its primitives sample.
    pub fn pyramids(&self) -> impl Iterator<Item = Arc<MipChain>> + '_ {
        self.shades
            .iter()
            .filter_map(|s| s.tex.as_ref().map(|t| t.mip.clone()))
    }
}

impl<'a> Renderer<'a> {
    /// Prepares `mesh` (which must have passed `Mesh::validate`): resolves materials and
    /// builds a mip pyramid for every texture a primitive samples.
    pub fn new(mesh: &'a Mesh) -> Result<Self> {
        let used = used_images(mesh);
        let mips: Vec<Option<Arc<MipChain>>> = mesh
            .images
            .par_iter()
            .zip(used.par_iter())
            .map(|(img, &u)| u.then(|| Arc::new(MipChain::build(&img.image))))
            .collect();
        let shades = shades_of(mesh, &mips)?;
        Self::assemble(mesh.primitives.iter().collect(), shades)
    }

    /// A renderer over several prepared meshes, drawn as one mesh that concatenates them
    /// in the order given: triangle ids run through `parts` in that order, so a patch
    /// drawn from the meshes that reach it is the patch drawn from the concatenation of
    /// all of them (same triangles, same order).
    pub fn from_prepared(parts: &[&'a Prepared]) -> Result<Self> {
        let prims = parts.iter().flat_map(|p| p.primitives.iter()).collect();
        let shades = parts
            .iter()
            .flat_map(|p| p.shades.iter().cloned())
            .collect();
        Self::assemble(prims, shades)
    }

    fn assemble(prims: Vec<&'a Primitive>, shades: Vec<Shade>) -> Result<Self> {
        let mut prim_start = Vec::with_capacity(prims.len() + 1);
        let mut start = 0u64;
        for p in &prims {
            prim_start.push(start as u32);
            start += p.indices.len() as u64;
        }
        if start > u32::MAX as u64 {
            return Err(Error::invalid("more than 2^32 triangles"));
        }
        prim_start.push(start as u32);
        Ok(Renderer {
            prims,
            shades,
            prim_start,
        })
    }

    /// Bins every triangle to the patches whose pixel centres its XY bounding box (plus
    /// one pixel for snapping) can reach.
    pub fn bin(&self, grid: &Grid) -> Bins {
        self.bin_patches(grid, 0, grid.cols, 0, grid.rows)
    }

    /// [`Renderer::bin`] for the patches of rows `r0..r1` and columns `c0..c1` only (by
    /// the same rule, so each of them gets the triangles [`Renderer::bin`] gives it).
    /// Binned are those patches of the row-major range from `(r0, c0)` to `(r1 − 1,
    /// c1 − 1)`; patches of that range outside the columns get nothing.
    pub fn bin_patches(&self, grid: &Grid, c0: u32, c1: u32, r0: u32, r1: u32) -> Bins {
        let cols = grid.cols as i64;
        let (first, last) = if r0 < r1 && c0 < c1 {
            (
                (r0 as i64 * cols + c0 as i64) as usize,
                ((r1 as i64 - 1) * cols + c1 as i64) as usize,
            )
        } else {
            (0, 0)
        };
        let n = last - first;
        let clip = |(a, b): (i64, i64), lo: u32, hi: u32| {
            let (a, b) = (a.max(lo as i64), b.min(hi as i64 - 1));
            (a <= b).then_some((a, b))
        };
        let tri_patches = |prim: &Primitive, t: &[u32; 3]| {
            let (pc, pr) = triangle_patches(grid, t.map(|i| prim.positions[i as usize]))?;
            Some((clip(pc, c0, c1)?, clip(pr, r0, r1)?))
        };
        let mut counts = vec![0usize; n + 1];
        for prim in &self.prims {
            for t in &prim.indices {
                if let Some(((c0, c1), (r0, r1))) = tri_patches(prim, t) {
                    for r in r0..=r1 {
                        for c in c0..=c1 {
                            counts[(r * cols + c) as usize - first] += 1;
                        }
                    }
                }
            }
        }
        let mut offsets = vec![0usize; n + 1];
        for i in 0..n {
            offsets[i + 1] = offsets[i] + counts[i];
        }
        let mut fill = offsets.clone();
        let mut ids = vec![0u32; offsets[n]];
        for (pi, prim) in self.prims.iter().enumerate() {
            for (ti, t) in prim.indices.iter().enumerate() {
                if let Some(((c0, c1), (r0, r1))) = tri_patches(prim, t) {
                    let id = self.prim_start[pi] + ti as u32;
                    for r in r0..=r1 {
                        for c in c0..=c1 {
                            let k = (r * cols + c) as usize - first;
                            ids[fill[k]] = id;
                            fill[k] += 1;
                        }
                    }
                }
            }
        }
        Bins {
            first,
            offsets,
            ids,
        }
    }

    /// Every triangle id, for drawing a patch without binning (tests, small scenes).
    pub fn all_triangles(&self) -> Vec<u32> {
        (0..*self.prim_start.last().unwrap_or(&0)).collect()
    }

    /// Draws triangles `tris` (ascending global ids, e.g. [`Bins::patch`]) into patch
    /// `(row, col)` of `grid`.
    pub fn render_patch(
        &self,
        grid: &Grid,
        row: u32,
        col: u32,
        tris: &[u32],
        opts: DrawOptions,
    ) -> PatchRaster {
        let size = grid.patch_size;
        let n = size as usize * size as usize;
        let (gc, gr) = grid.patch_origin_px(row, col);
        let mut t = Target {
            grid: *grid,
            size: size as i64,
            origin_px: (gc as f64, gr as f64),
            origin_sub: (gc as i64 * SUB, gr as i64 * SUB),
            origin_col: gc as i64,
            origin_row: gr as i64,
            height: vec![f32::NEG_INFINITY; n],
            color: vec![0u8; n * 3],
            hits: opts.count_hits.then(|| vec![0u16; n]),
            // Dereferenced once per patch, not per triangle (each is a lazy static).
            dec: &DECODE,
            enc: &ENCODE,
        };
        let mut prim = 0usize;
        for &id in tris {
            while id >= self.prim_start[prim + 1] {
                prim += 1;
            }
            let p = self.prims[prim];
            let tri = p.indices[(id - self.prim_start[prim]) as usize];
            draw_triangle(&mut t, p, &self.shades[prim], tri);
        }
        let mut coverage = vec![0u8; n];
        for (h, c) in t.height.iter_mut().zip(coverage.iter_mut()) {
            if *h == f32::NEG_INFINITY {
                *h = f32::NAN;
            } else {
                *c = 255;
            }
        }
        PatchRaster {
            color: RgbImage::from_raw(size, size, t.color).expect("size matches"),
            height: HeightMap {
                width: size,
                height: size,
                data: t.height,
            },
            coverage: GrayImage::from_raw(size, size, coverage).expect("size matches"),
            hits: t.hits,
        }
    }
}

/// Patch columns `(c0, c1)` and rows `(r0, r1)` (inclusive, within the grid) whose
/// pixel centres the XY box of `points` (plus one pixel for snapping) can reach; `None`
/// when it reaches none. Monotonic in the box: the patches of a box hold those of every
/// box inside it, so the box of a whole tile reaches every patch one of its triangles
/// reaches.
pub fn triangle_patches(
    grid: &Grid,
    points: impl IntoIterator<Item = [f32; 3]>,
) -> Option<PatchSpan> {
    let (p, s) = (grid.patch_size as i64, grid.step as i64);
    let range = |lo: f64, hi: f64, count: i64| -> Option<(i64, i64)> {
        // Pixel centres k + 0.5 inside [lo, hi], widened by a pixel.
        let k0 = (lo - 0.5).ceil() as i64 - 1;
        let k1 = (hi - 0.5).floor() as i64 + 1;
        // Patches c with c·s ≤ k1 and c·s + p − 1 ≥ k0.
        let c0 = if k0 < p { 0 } else { (k0 - p + 1 + s - 1) / s };
        let c1 = if k1 < 0 { -1 } else { (k1 / s).min(count - 1) };
        (c0 <= c1).then_some((c0, c1))
    };
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for v in points {
        let (gx, gy) = (
            (v[0] as f64 - grid.x0) / grid.gsd,
            (grid.y0 - v[1] as f64) / grid.gsd,
        );
        lo[0] = lo[0].min(gx);
        hi[0] = hi[0].max(gx);
        lo[1] = lo[1].min(gy);
        hi[1] = hi[1].max(gy);
    }
    Some((
        range(lo[0], hi[0], grid.cols as i64)?,
        range(lo[1], hi[1], grid.rows as i64)?,
    ))
}

/// Inclusive patch column range and row range.
pub type PatchSpan = ((i64, i64), (i64, i64));

struct Target {
    grid: Grid,
    size: i64,
    /// Global pixel of the patch's top-left pixel, as f64 and in sub-pixel units.
    origin_px: (f64, f64),
    origin_sub: (i64, i64),
    origin_col: i64,
    origin_row: i64,
    /// −∞ = not hit yet.
    height: Vec<f32>,
    color: Vec<u8>,
    hits: Option<Vec<u16>>,
    dec: &'static [f32; 256],
    enc: &'static crate::texture::Encoder,
}

/// `f(x, y) = c + a·(x − x0) + b·(y − y0)` over *global* pixel coordinates (pixel edges on
/// integers), anchored at a vertex: every patch evaluates the same expression, so
/// overlapping patches agree bit for bit.
#[derive(Debug, Clone, Copy, Default)]
struct Plane {
    a: f64,
    b: f64,
    c: f64,
    x0: f64,
    y0: f64,
}

impl Plane {
    #[inline]
    fn through(p: &[[f64; 2]; 3], f: [f64; 3], inv_det: f64) -> Plane {
        let (x10, y10) = (p[1][0] - p[0][0], p[1][1] - p[0][1]);
        let (x20, y20) = (p[2][0] - p[0][0], p[2][1] - p[0][1]);
        let (f10, f20) = (f[1] - f[0], f[2] - f[0]);
        Plane {
            a: (f10 * y20 - f20 * y10) * inv_det,
            b: (x10 * f20 - x20 * f10) * inv_det,
            c: f[0],
            x0: p[0][0],
            y0: p[0][1],
        }
    }
}

/// One edge function stepped per pixel: `e` at the current pixel, `dx`/`dy` per pixel.
/// Already biased by the fill rule, so "inside" is `e ≥ 0`.
#[derive(Debug, Clone, Copy)]
struct Edge {
    e_row: i64,
    dx: i64,
    dy: i64,
}

impl Edge {
    /// Edge `a → b` of a positively oriented triangle (y down), evaluated at sample
    /// `s` (sub-pixel units). `None` when the whole region lies outside it.
    fn new(a: [i64; 2], b: [i64; 2], s: [i64; 2], span_px: i64) -> Option<Edge> {
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        // Top edge: horizontal with the triangle below; left edge: going up. Only those own
        // the samples lying exactly on them.
        let top_left = (ey == 0 && ex > 0) || ey < 0;
        let e = ex as i128 * (s[1] - a[1]) as i128
            - ey as i128 * (s[0] - a[0]) as i128
            - if top_left { 0 } else { 1 };
        let (dx, dy) = (-ey * SUB, ex * SUB);
        // With vertices within MAX_EXTENT_PX, |dx| + |dy| < 2^44 and the region spans
        // < 2^16 pixels, so stepping changes e by less than 2^60: an e beyond 2^61 keeps
        // its sign, anything smaller stays inside i64.
        debug_assert!(
            (dx.unsigned_abs() as i128 + dy.unsigned_abs() as i128) * (span_px as i128)
                < 1i128 << 61
        );
        if e.abs() > 1i128 << 61 {
            // Too far to change sign inside the region: either always in or always out.
            return (e >= 0).then_some(Edge {
                e_row: 0,
                dx: 0,
                dy: 0,
            });
        }
        Some(Edge {
            e_row: e as i64,
            dx,
            dy,
        })
    }

    /// Pixels `x0 + t` (t ≥ 0) of the current row inside this edge, as `[lo, hi]` in `t`.
    #[inline]
    fn span(&self) -> (i64, i64) {
        let e = self.e_row;
        match self.dx.signum() {
            0 => {
                if e >= 0 {
                    (0, i64::MAX)
                } else {
                    (1, 0)
                }
            }
            1 => (
                // t ≥ ceil(−e / dx)
                (-((e).div_euclid(self.dx))).max(0),
                i64::MAX,
            ),
            _ => (0, e.div_euclid(-self.dx)),
        }
    }
}

fn draw_triangle(t: &mut Target, prim: &Primitive, shade: &Shade, tri: [u32; 3]) {
    let g = &t.grid;
    let mut fp = [[0f64; 2]; 3];
    let mut sp = [[0i64; 2]; 3];
    let mut z = [0f64; 3];
    let mut idx = tri;
    for k in 0..3 {
        let v = prim.positions[tri[k] as usize];
        let gx = (v[0] as f64 - g.x0) / g.gsd;
        let gy = (g.y0 - v[1] as f64) / g.gsd;
        fp[k] = [gx, gy];
        // Round to the sub-pixel grid (half up; any fixed rule will do, as long as every
        // patch applies the same one to the same global coordinate).
        sp[k] = [
            floor_i64(gx * SUB as f64 + 0.5) - t.origin_sub.0,
            floor_i64(gy * SUB as f64 + 0.5) - t.origin_sub.1,
        ];
        z[k] = v[2] as f64;
    }
    let orient = |sp: &[[i64; 2]; 3]| {
        (sp[1][0] - sp[0][0]) as i128 * (sp[2][1] - sp[0][1]) as i128
            - (sp[1][1] - sp[0][1]) as i128 * (sp[2][0] - sp[0][0]) as i128
    };
    let area = orient(&sp);
    if area == 0 {
        // Degenerate, or vertical: nothing to see from above.
        return;
    }
    if area < 0 {
        // Seen from above both windings are front faces: make it positive (y down).
        sp.swap(1, 2);
        fp.swap(1, 2);
        z.swap(1, 2);
        idx.swap(1, 2);
    }
    let size = t.size;
    // Pixel centres (x + 0.5) within the snapped bounding box, clipped to the patch.
    let min_x = sp.iter().map(|p| p[0]).min().unwrap_or(0);
    let max_x = sp.iter().map(|p| p[0]).max().unwrap_or(0);
    let min_y = sp.iter().map(|p| p[1]).min().unwrap_or(0);
    let max_y = sp.iter().map(|p| p[1]).max().unwrap_or(0);
    let first = |lo: i64| (lo - SUB / 2 + SUB - 1).div_euclid(SUB).max(0);
    let last = |hi: i64| (hi - SUB / 2).div_euclid(SUB).min(size - 1);
    let (x0, x1, y0, y1) = (first(min_x), last(max_x), first(min_y), last(max_y));
    if x0 > x1 || y0 > y1 {
        return;
    }
    let s = [x0 * SUB + SUB / 2, y0 * SUB + SUB / 2];
    let span_px = (x1 - x0 + 1) + (y1 - y0 + 1);
    let (Some(mut e0), Some(mut e1), Some(mut e2)) = (
        Edge::new(sp[1], sp[2], s, span_px),
        Edge::new(sp[2], sp[0], s, span_px),
        Edge::new(sp[0], sp[1], s, span_px),
    ) else {
        return;
    };

    // Attribute planes from the exact (unsnapped) vertices.
    let det = (fp[1][0] - fp[0][0]) * (fp[2][1] - fp[0][1])
        - (fp[2][0] - fp[0][0]) * (fp[1][1] - fp[0][1]);
    if det == 0.0 || !det.is_finite() {
        return;
    }
    let inv_det = 1.0 / det;
    let zp = Plane::through(&fp, z, inv_det);
    // Near-vertical triangles: a centre covered by the snapped triangle but just outside
    // the exact one would extrapolate a steep plane; stay within the vertices' range.
    let zmin = z[0].min(z[1]).min(z[2]);
    let zmax = z[0].max(z[1]).max(z[2]);

    let sampler = Sampler::new(prim, shade, &fp, idx, inv_det, (t.dec, t.enc));

    let w = size as usize;
    let width = x1 - x0;
    // Narrow triangles (most of a dense mesh) test every pixel of their bounding box row;
    // wide ones get each row's span by division, exactly the same integer condition.
    let narrow = width < 24;
    // No early exit on an empty row: a thin triangle can miss every pixel centre of a row
    // and cover some in the next.
    for y in y0..y1 + 1 {
        let (lo, hi) = if narrow {
            let (mut lo, mut hi) = (1i64, 0i64);
            let (mut a, mut b, mut c) = (e0.e_row, e1.e_row, e2.e_row);
            for t in 0..width + 1 {
                if (a | b | c) >= 0 {
                    if lo > hi {
                        lo = t;
                    }
                    hi = t;
                } else if lo <= hi {
                    break;
                }
                a += e0.dx;
                b += e1.dx;
                c += e2.dx;
            }
            (lo, hi)
        } else {
            let (a0, b0) = e0.span();
            let (a1, b1) = e1.span();
            let (a2, b2) = e2.span();
            (a0.max(a1).max(a2), b0.min(b1).min(b2).min(width))
        };
        if lo <= hi {
            let cy = t.origin_px.1 + y as f64 + 0.5;
            let row = y as usize * w;
            let (xa, xb) = (row + (x0 + lo) as usize, row + (x0 + hi) as usize + 1);
            if let Some(h) = t.hits.as_mut() {
                for v in &mut h[xa..xb] {
                    *v = v.saturating_add(1);
                }
            }
            let z = ZRow {
                c: zp.c + zp.b * (cy - zp.y0),
                a: zp.a,
                x0: zp.x0,
                min: zmin,
                max: zmax,
            };
            let cx = t.origin_px.0 + (x0 + lo) as f64 + 0.5;
            let (gx, gy) = (t.origin_col + x0 + lo, t.origin_row + y);
            sampler.row(
                gx,
                gy,
                cx,
                cy,
                &z,
                &mut t.height[xa..xb],
                &mut t.color[3 * xa..3 * xb],
            );
        }
        for e in [&mut e0, &mut e1, &mut e2] {
            e.e_row += e.dy;
        }
    }
}

/// The height plane along one pixel row: `c + a·(cx − x0)`, kept within the triangle's
/// vertex range.
struct ZRow {
    c: f64,
    a: f64,
    x0: f64,
    min: f64,
    max: f64,
}

/// Height test and shading along one span of a row, starting at pixel centre `cx`;
/// `shade` gets `cx − x0` (the offset every attribute plane of the triangle shares) and
/// the pixel's index in the span. Generic so that each shading case compiles to its own
/// tight loop.
#[inline(always)]
fn fill_row(
    z: &ZRow,
    mut cx: f64,
    hrow: &mut [f32],
    crow: &mut [u8],
    mut shade: impl FnMut(f64, i64) -> [u8; 3],
) {
    for (k, (h, c)) in hrow.iter_mut().zip(crow.chunks_exact_mut(3)).enumerate() {
        let dx = cx - z.x0;
        let zz = (z.c + z.a * dx).clamp(z.min, z.max) as f32;
        if zz > *h {
            *h = zz;
            c.copy_from_slice(&shade(dx, k as i64));
        }
        // Pixel centres are integers + ½, far below 2^52: stepping is exact.
        cx += 1.0;
    }
}

/// A texture level with the triangle's texel coordinates on it (texel centres on
/// integers: `u·w − ½`) in the fixed point of [`Level::sample_fixed`]: their value at the
/// triangle's anchor pixel and their steps per pixel east and south. Every pixel's
/// coordinates follow by integer arithmetic, exact, so overlapping patches agree.
#[derive(Clone, Copy)]
struct LevelPlanes<'s> {
    level: crate::texture::LevelView<'s>,
    at: [i64; 2],
    dx: [i64; 2],
    dy: [i64; 2],
}

impl<'s> LevelPlanes<'s> {
    fn new(mip: &'s MipChain, level: usize, up: &Plane, vp: &Plane, anchor: (i64, i64)) -> Self {
        let l = &mip.levels[level];
        let (ax, ay) = (anchor.0 as f64 + 0.5, anchor.1 as f64 + 0.5);
        let texel = |p: &Plane, n: u32| {
            let n = n as f64;
            let v = (p.c + p.a * (ax - p.x0) + p.b * (ay - p.y0)) * n - 0.5;
            (to_fixed(v), to_fixed(p.a * n), to_fixed(p.b * n))
        };
        let (x, y) = (texel(up, l.w), texel(vp, l.h));
        LevelPlanes {
            level: l.view(),
            at: [x.0, y.0],
            dx: [x.1, y.1],
            dy: [x.2, y.2],
        }
    }

    /// Coordinates `kx` pixels east and `ky` south of the anchor. Wrapping: absurd
    /// coordinates stay absurd (and wrap in `sample_fixed`'s slow path) instead of
    /// overflowing.
    #[inline(always)]
    fn at(&self, kx: i64, ky: i64) -> [i64; 2] {
        [0, 1].map(|i| {
            self.at[i]
                .wrapping_add(self.dx[i].wrapping_mul(kx))
                .wrapping_add(self.dy[i].wrapping_mul(ky))
        })
    }

    /// Sample `k` pixels east of the pixel whose coordinates are `r`.
    #[inline(always)]
    fn sample(self, dec: &[f32; 256], r: [i64; 2], k: i64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        let tx = r[0].wrapping_add(self.dx[0].wrapping_mul(k));
        let ty = r[1].wrapping_add(self.dx[1].wrapping_mul(k));
        self.level.sample_fixed(dec, tx, ty, ws, wt)
    }
}

struct TexSampler<'s> {
    l0: LevelPlanes<'s>,
    /// Trilinear: the next level and the blend weight towards it.
    l1: Option<(LevelPlanes<'s>, f32)>,
    ws: Wrap,
    wt: Wrap,
}

/// Per-triangle color setup: affine texel-coordinate and vertex-color planes, the mip
/// level.
struct Sampler<'s> {
    dec: &'static [f32; 256],
    enc: &'static crate::texture::Encoder,
    tex: Option<TexSampler<'s>>,
    vc: Option<[Plane; 3]>,
    factor: [f32; 3],
    /// Global pixel (column, row) texture coordinates are stepped from.
    anchor: (i64, i64),
}

impl<'s> Sampler<'s> {
    fn new(
        prim: &Primitive,
        shade: &'s Shade,
        fp: &[[f64; 2]; 3],
        idx: [u32; 3],
        inv_det: f64,
        (dec, enc): (&'static [f32; 256], &'static crate::texture::Encoder),
    ) -> Self {
        // The pixel of the first vertex: every patch agrees on it.
        let anchor = (floor_i64(fp[0][0]), floor_i64(fp[0][1]));
        let tex = shade.tex.as_ref().and_then(|tb| {
            let uvs = if tb.uv_set == 0 {
                prim.uv0.as_ref()
            } else {
                prim.uv1.as_ref()
            }?;
            let uv = idx.map(|i| uvs[i as usize]);
            let up = Plane::through(fp, uv.map(|t| t[0] as f64), inv_det);
            let vp = Plane::through(fp, uv.map(|t| t[1] as f64), inv_det);
            let l0 = &tb.mip.levels[0];
            let (w, h) = (l0.w as f64, l0.h as f64);
            let lod: LodChoice = choose_lod(
                [up.a * w, vp.a * h, up.b * w, vp.b * h],
                tb.mip.levels.len(),
            );
            Some(TexSampler {
                l0: LevelPlanes::new(&tb.mip, lod.level, &up, &vp, anchor),
                l1: (lod.frac > 0.0).then(|| {
                    (
                        LevelPlanes::new(&tb.mip, lod.level + 1, &up, &vp, anchor),
                        lod.frac,
                    )
                }),
                ws: tb.wrap_s,
                wt: tb.wrap_t,
            })
        });
        let vc = if shade.vertex_colors {
            prim.colors.as_ref().map(|cols| {
                let c = idx.map(|i| cols[i as usize]);
                [0, 1, 2].map(|k| Plane::through(fp, c.map(|v| v[k] as f64), inv_det))
            })
        } else {
            None
        };
        Sampler {
            dec,
            enc,
            tex,
            vc,
            factor: shade.factor,
            anchor,
        }
    }

    /// Draws one span of global pixel row `gy` (centre `cy`), from global column `gx`
    /// (centre `cx`) on.
    #[allow(clippy::too_many_arguments)]
    fn row(&self, gx: i64, gy: i64, cx: f64, cy: f64, z: &ZRow, hrow: &mut [f32], crow: &mut [u8]) {
        let (dec, enc, f) = (self.dec, self.enc, self.factor);
        let (kx, ky) = (gx - self.anchor.0, gy - self.anchor.1);
        match (&self.tex, &self.vc) {
            (None, None) => {
                let c = [enc.encode(f[0]), enc.encode(f[1]), enc.encode(f[2])];
                fill_row(z, cx, hrow, crow, |_, _| c);
            }
            // The common case: one texture level, nothing multiplied in.
            (
                Some(TexSampler {
                    l0,
                    l1: None,
                    ws,
                    wt,
                }),
                None,
            ) if f == [1.0; 3] => {
                let (l0, r, ws, wt) = (*l0, l0.at(kx, ky), *ws, *wt);
                fill_row(z, cx, hrow, crow, move |_, k| {
                    // A bilinear mix of decoded texels lies in [0, 1].
                    let c = l0.sample(dec, r, k, ws, wt);
                    [
                        enc.encode_unit(c[0]),
                        enc.encode_unit(c[1]),
                        enc.encode_unit(c[2]),
                    ]
                });
            }
            (tex, vc) => {
                let tr = tex
                    .as_ref()
                    .map(|t| (t.l0.at(kx, ky), t.l1.as_ref().map(|(l, _)| l.at(kx, ky))));
                let vr = vc.as_ref().map(|p| p.map(|p| p.c + p.b * (cy - p.y0)));
                fill_row(z, cx, hrow, crow, |dx, k| {
                    let mut c = match (tex, &tr) {
                        (Some(t), Some((r0, r1))) => {
                            let a = t.l0.sample(dec, *r0, k, t.ws, t.wt);
                            match (&t.l1, r1) {
                                (Some((l, fr)), Some(r1)) => {
                                    let b = l.sample(dec, *r1, k, t.ws, t.wt);
                                    [0, 1, 2].map(|i| a[i] + fr * (b[i] - a[i]))
                                }
                                _ => a,
                            }
                        }
                        _ => [1.0; 3],
                    };
                    if let (Some(vc), Some(vr)) = (vc, &vr) {
                        for i in 0..3 {
                            c[i] *= (vr[i] + vc[i].a * dx).max(0.0) as f32;
                        }
                    }
                    [
                        enc.encode(c[0] * f[0]),
                        enc.encode(c[1] * f[1]),
                        enc.encode(c[2] * f[2]),
                    ]
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::grid::Bounds;
    use deocclude::mesh::Material;

    fn grid(size: u32) -> Grid {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: size as f64,
            max_y: size as f64,
        };
        Grid::covering(&b, 1.0, size, 0.0).unwrap()
    }

    fn mesh(positions: Vec<[f32; 3]>, indices: Vec<[u32; 3]>) -> Mesh {
        Mesh {
            primitives: vec![Primitive {
                positions,
                indices,
                ..Default::default()
            }],
            ..Default::default()
        }
    }

    #[test]
    fn square_of_two_triangles_covers_each_centre_once() {
        // Square [2, 6]² in pixel units; the diagonal passes through pixel centres.
        let m = mesh(
            vec![
                [2.0, 14.0, 1.0],
                [6.0, 14.0, 1.0],
                [6.0, 10.0, 1.0],
                [2.0, 10.0, 1.0],
            ],
            vec![[0, 1, 2], [0, 3, 2]],
        );
        let r = Renderer::new(&m).unwrap();
        let g = grid(16);
        let out = r.render_patch(
            &g,
            0,
            0,
            &r.all_triangles(),
            DrawOptions { count_hits: true },
        );
        let hits = out.hits.unwrap();
        for y in 0..16 {
            for x in 0..16 {
                let inside = (2..6).contains(&x) && (2..6).contains(&y);
                assert_eq!(hits[y * 16 + x], inside as u16, "pixel {x},{y}");
                assert_eq!(
                    out.coverage.get_pixel(x as u32, y as u32).0[0] == 255,
                    inside
                );
            }
        }
    }

    #[test]
    fn highest_surface_wins_and_colors_follow() {
        let mut m = mesh(
            vec![
                [0.0, 8.0, 1.0],
                [8.0, 8.0, 1.0],
                [0.0, 0.0, 1.0],
                [0.0, 8.0, 5.0],
                [8.0, 8.0, 5.0],
                [0.0, 0.0, 5.0],
            ],
            vec![[0, 1, 2]],
        );
        let mut high = m.primitives[0].clone();
        high.indices = vec![[3, 4, 5]];
        high.material = Some(0);
        m.primitives.push(high);
        m.materials.push(Material {
            base_color_factor: [1.0, 0.0, 0.0, 1.0],
            ..Default::default()
        });
        // Draw in both orders: the result must not depend on it.
        for order in [[0usize, 1], [1, 0]] {
            let mut mm = m.clone();
            mm.primitives = order.iter().map(|&i| m.primitives[i].clone()).collect();
            let r = Renderer::new(&mm).unwrap();
            let out = r.render_patch(&grid(8), 0, 0, &r.all_triangles(), DrawOptions::default());
            assert_eq!(out.height.get(1, 1), 5.0);
            assert_eq!(out.color.get_pixel(1, 1).0, [255, 0, 0]);
            assert!(out.height.get(7, 7).is_nan());
            assert_eq!(out.color.get_pixel(7, 7).0, [0, 0, 0]);
        }
    }

    #[test]
    fn vertical_and_degenerate_triangles_are_skipped() {
        let m = mesh(
            vec![
                [1.0, 1.0, 0.0],
                [5.0, 5.0, 0.0],
                [5.0, 5.0, 9.0],
                [3.0, 3.0, 1.0],
            ],
            vec![[0, 1, 2], [0, 1, 3]],
        );
        let r = Renderer::new(&m).unwrap();
        let out = r.render_patch(&grid(8), 0, 0, &r.all_triangles(), DrawOptions::default());
        assert!(out.coverage.pixels().all(|p| p.0[0] == 0));
    }

    #[test]
    fn bins_contain_every_triangle_a_patch_draws() {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 40.0,
            max_y: 40.0,
        };
        let g = Grid::covering(&b, 1.0, 16, 0.5).unwrap();
        let mut pos = vec![];
        let mut idx = vec![];
        for k in 0..60u32 {
            let x = (k * 7 % 40) as f32 + 0.3;
            let y = (k * 13 % 40) as f32 + 0.6;
            pos.extend([[x, y, 0.0], [x + 3.0, y, 0.0], [x, y + 2.0, 0.0]]);
            idx.push([3 * k, 3 * k + 1, 3 * k + 2]);
        }
        let m = mesh(pos, idx);
        let r = Renderer::new(&m).unwrap();
        let bins = r.bin(&g);
        let all = r.all_triangles();
        for row in 0..g.rows {
            for col in 0..g.cols {
                let i = (row * g.cols + col) as usize;
                let a = r.render_patch(&g, row, col, bins.patch(i), DrawOptions::default());
                let b = r.render_patch(&g, row, col, &all, DrawOptions::default());
                assert_eq!(a.coverage, b.coverage);
                assert!(bins.patch(i).len() < all.len());
            }
        }
    }
}
