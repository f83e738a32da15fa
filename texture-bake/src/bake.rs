//! The bake: inpainted BEV color into the original texture atlas.
//!
//! 1. [`fold`](crate::fold) `remesh` output back to `TEXCOORD_0` and original materials.
//! 2. Triangles touching the mask ([`MaskField::touches`], conservative) are selected.
//! 3. Cross-chart triangles among them are repaired ([`charts`]).
//! 4. Per texture, the selected triangles are rasterized in UV space at the texture's
//!    resolution ([`uvraster`], top-left rule at texel centres), in bands of rows in
//!    parallel. Each covered texel's 3D position (barycentric) is projected into the BEV;
//!    where the mask weight is positive the inpainted color ([`deocclude::mosaic::sample_rgb`], the
//!    overlap rule) is blended in. The color is pre-divided by the material's
//!    `baseColorFactor` and the vertex colors in linear light, so a renderer that
//!    multiplies them (glTF's rule) shows the inpainted color.
//! 5. Gutters: up to `gutter` rings of texels that no triangle covers, around the texels
//!    just baked, get the average of their covered or already padded neighbours, so
//!    bilinear filtering and mipmaps at the chart border read chart colors.
//!
//! Everything else stays bit for bit: texels whose BEV position is outside the mask,
//! texels of other triangles, every texture no baked triangle uses, and the geometry
//! (corner positions and triangle order; repaired cross-chart triangles point at appended
//! vertex copies).

use crate::charts;
use crate::fold;
use crate::maskfield::MaskField;
use crate::uvraster::{Setup, TexTri, wrap};
use deocclude::error::{Error, Result};
use deocclude::grid::{Bounds, Grid};
use deocclude::mesh::{Mesh, Wrap};
use deocclude::store::ColorLayer;
use image::RgbImage;
use rayon::prelude::*;
use serde::Serialize;

/// The BEV side of the bake: mask field and inpainted color of one scene.
#[derive(Debug)]
pub struct Bev {
    /// World position of the scene frame's origin (the scene manifest's `origin`).
    pub origin: [f64; 3],
    pub mask: MaskField,
    /// Inpainted color, held for the blocks within one pixel of the mask
    /// ([`deocclude::store::MaskStore::reach`]): every color the bake reads.
    pub colors: ColorLayer,
    /// A region's core (scene manifest `core`, this frame): only the triangles whose BEV
    /// centroid it owns are baked (`docs/scale.md`); `None` bakes every triangle.
    pub core: Option<Bounds>,
}

impl Bev {
    /// From in-memory color patches (row-major), keeping the blocks the bake reads.
    pub fn from_patches(origin: [f64; 3], mask: MaskField, colors: Vec<RgbImage>) -> Result<Self> {
        let colors = ColorLayer::from_images(mask.grid(), colors);
        colors.ensure(&mask.mask().reach())?;
        Ok(Bev {
            origin,
            mask,
            colors,
            core: None,
        })
    }

    pub fn grid(&self) -> &Grid {
        self.mask.grid()
    }

    /// Does the core own the triangle with BEV corners `xy` (its centroid,
    /// [`Bounds::owns`])? Always without a core.
    pub fn owns(&self, xy: [[f64; 2]; 3]) -> bool {
        self.core.is_none_or(|c| {
            c.owns(
                (xy[0][0] + xy[1][0] + xy[2][0]) / 3.0,
                (xy[0][1] + xy[1][1] + xy[2][1]) / 3.0,
            )
        })
    }

    /// Bytes held: mask bits, kept weights and color blocks.
    pub fn bytes(&self) -> usize {
        self.mask.bytes() + self.colors.bytes()
    }

    /// Fails when a color lookup fell outside the held blocks (the bake would differ
    /// from one sampled from the whole patches).
    pub fn check_complete(&self) -> Result<()> {
        match self.colors.misses() {
            0 => Ok(()),
            n => Err(Error::invalid(format!(
                "internal error: {n} color lookups outside the loaded blocks"
            ))),
        }
    }
}

/// Bake parameters.
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// Rings of gutter texels padded around baked texels.
    pub gutter: u32,
    pub quiet: bool,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            gutter: 4,
            quiet: true,
        }
    }
}

/// Figures of one bake (also written to `texture-bake.json`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Stats {
    pub triangles: usize,
    /// Triangles touching the mask, rasterized.
    pub triangles_baked: usize,
    /// Texels that received inpainted color (mask weight > 0).
    pub texels_baked: u64,
    /// Texels covered by baked triangles (including weight 0 at the mask border).
    pub texels_rasterized: u64,
    /// Gutter texels padded.
    pub gutter_texels: u64,
    pub cross_chart_found: usize,
    pub cross_chart_fixed: usize,
    /// Cross-chart triangles without a usable chart map: not baked.
    pub cross_chart_unfixed: usize,
    /// Cross-chart triangles outside the mask: left as they are.
    pub cross_chart_outside_mask: usize,
    pub vertices_added: usize,
    /// Indices of the images that were rebaked.
    pub images_baked: Vec<usize>,
    /// `remesh` atlas primitives folded back to their original material.
    pub atlas_primitives_folded: usize,
    pub masked_bev_pixels: u64,
    /// Primitives colored by `COLOR_0` without a texture: the inpainted color is blended
    /// into their vertex colors instead.
    pub vertex_color_primitives: usize,
    /// Their vertices inside the mask that took (some of) the inpainted color.
    pub vertices_recolored: usize,
}

/// A triangle to bake into one image.
#[derive(Debug, Clone, Copy)]
struct BakeTri {
    tex: TexTri,
    /// Scene-frame (of the BEV) corner positions.
    pos: [[f64; 3]; 3],
    /// Linear RGB the renderer multiplies the texel by, per corner (`baseColorFactor`
    /// × vertex color); `None` when it is 1.
    shade: Option<[[f32; 3]; 3]>,
    ws: Wrap,
    wt: Wrap,
}

/// sRGB byte value (as f32, 0-255) → linear.
#[inline]
fn srgb_to_linear(c: f32) -> f32 {
    let c = c / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

#[inline]
fn linear_to_srgb(l: f32) -> f32 {
    let l = l.clamp(0.0, 1.0);
    255.0
        * if l <= 0.003_130_8 {
            12.92 * l
        } else {
            1.055 * l.powf(1.0 / 2.4) - 0.055
        }
}

const BAND_ROWS: usize = 32;

/// Calls `f(tri, bary, a, b)` for every texel centre covered by one of `tris`, with the
/// texel's slots in `a` and `b` (row-major `w × h`), in parallel over bands of rows.
/// Within a band triangles are visited in order, so the result is deterministic.
fn banded<A: Send, B: Send, F>(
    w: u32,
    h: u32,
    tris: &[(TexTri, Wrap, Wrap)],
    a: &mut [A],
    b: &mut [B],
    bar: &indicatif::ProgressBar,
    f: F,
) where
    F: Fn(usize, [f64; 3], &mut A, &mut B) + Sync,
{
    let (wu, hu) = (w as usize, h as usize);
    let nbands = hu.div_ceil(BAND_ROWS);
    let mut bins: Vec<Vec<u32>> = vec![vec![]; nbands];
    for (ti, (t, _, wt)) in tris.iter().enumerate() {
        let (r0, r1) = t.row_range();
        // Huge UV triangles (many wraps) visit each band once.
        let span = (r1 - r0 + 1).min(2 * h as i64 + 2);
        for r in r0..r0 + span {
            if let Some(wr) = wrap(r, h, *wt) {
                let band = wr as usize / BAND_ROWS;
                if bins[band].last() != Some(&(ti as u32)) {
                    bins[band].push(ti as u32);
                }
            }
        }
    }
    // A triangle wrapping around the texture can reach a band twice: once is enough
    // (blending is not idempotent).
    for bin in &mut bins {
        bin.sort_unstable();
        bin.dedup();
    }
    a.par_chunks_mut(BAND_ROWS * wu)
        .zip(b.par_chunks_mut(BAND_ROWS * wu))
        .enumerate()
        .for_each(|(bi, (ca, cb))| {
            let y0 = (bi * BAND_ROWS) as u32;
            let y1 = y0 + (ca.len() / wu) as u32;
            for &ti in &bins[bi] {
                let (t, ws, wt) = &tris[ti as usize];
                let Some(s) = Setup::new(t) else { continue };
                let (r0, r1) = t.row_range();
                for j in r0..=r1 {
                    let Some(wj) = wrap(j, h, *wt) else { continue };
                    if wj < y0 || wj >= y1 {
                        continue;
                    }
                    let (c0, c1) = s.span(j);
                    for i in c0..=c1 {
                        let Some(bary) = s.sample(i, j) else { continue };
                        let Some(wi) = wrap(i, w, *ws) else { continue };
                        let k = (wj - y0) as usize * wu + wi as usize;
                        f(ti as usize, bary, &mut ca[k], &mut cb[k]);
                    }
                }
            }
            bar.inc(1);
        });
}

/// Bakes `bev` into `mesh`'s textures; returns the new mesh and the figures.
pub fn bake(mesh: &Mesh, bev: &Bev, params: &Params) -> Result<(Mesh, Stats)> {
    bake_owned(mesh.clone(), bev, params)
}

/// [`bake`] into the given mesh itself (folded and baked in place, not copied first).
pub fn bake_owned(mesh: Mesh, bev: &Bev, params: &Params) -> Result<(Mesh, Stats)> {
    let mut out = mesh;
    let folded = fold::fold(&mut out)?;
    let mut stats = Stats {
        triangles: out.triangle_count(),
        atlas_primitives_folded: folded.atlas_primitives,
        masked_bev_pixels: bev.mask.masked_pixels(),
        ..Default::default()
    };
    // The texture a primitive bakes into: (image, factor, wraps), if any.
    let texture_of = |m: &Mesh, pi: usize| {
        let p = &m.primitives[pi];
        let mat = p.material.and_then(|mi| m.materials.get(mi))?;
        let t = mat.base_color_texture.as_ref()?;
        (t.tex_coord == 0 && p.uv0.is_some()).then_some((
            t.image,
            mat.base_color_factor,
            t.wrap_s,
            t.wrap_t,
        ))
    };
    // Colored by COLOR_0 alone: no texture to bake into, the vertex colors take the
    // inpainted color instead (what remesh writes too, so baking remesh output again
    // changes nothing).
    let vertex_colored = |m: &Mesh, pi: usize| {
        let p = &m.primitives[pi];
        p.colors.is_some()
            && p.material
                .and_then(|mi| m.materials.get(mi))
                .is_none_or(|mat| mat.base_color_texture.is_none())
    };
    let any_vertex_colored = (0..out.primitives.len()).any(|pi| vertex_colored(&out, pi));
    if !any_vertex_colored && out.primitives.iter().all(|p| p.uv0.is_none()) {
        return Err(Error::invalid(
            "the mesh has no texture coordinates (TEXCOORD_0): texture-bake needs a UV-mapped, \
             textured mesh",
        ));
    }
    if !any_vertex_colored && (0..out.primitives.len()).all(|pi| texture_of(&out, pi).is_none()) {
        return Err(Error::invalid(
            "the mesh has no base color texture on its UV-mapped primitives: there is no \
             texture to bake into",
        ));
    }
    let off = [
        out.origin[0] - bev.origin[0],
        out.origin[1] - bev.origin[1],
        out.origin[2] - bev.origin[2],
    ];
    let world = |p: [f32; 3]| {
        [
            p[0] as f64 + off[0],
            p[1] as f64 + off[1],
            p[2] as f64 + off[2],
        ]
    };

    // Triangles touching the mask.
    let touched: Vec<Vec<bool>> = out
        .primitives
        .iter()
        .map(|p| {
            p.indices
                .par_iter()
                .map(|t| {
                    let xy = t.map(|i| {
                        let q = world(p.positions[i as usize]);
                        [q[0], q[1]]
                    });
                    bev.owns(xy) && bev.mask.touches(xy)
                })
                .collect()
        })
        .collect();
    for (pi, t) in touched.iter().enumerate() {
        let n = t.iter().filter(|&&x| x).count();
        if n > 0 && texture_of(&out, pi).is_none() && !vertex_colored(&out, pi) {
            let p = &out.primitives[pi];
            let why = if p.uv0.is_none() {
                "has no TEXCOORD_0"
            } else {
                "has no base color texture (through TEXCOORD_0)"
            };
            return Err(Error::invalid(format!(
                "primitive {pi} {why}, but {n} of its triangles touch the mask: cannot bake \
                 the inpainted color into it"
            )));
        }
    }

    for pi in 0..out.primitives.len() {
        if vertex_colored(&out, pi) {
            stats.vertex_color_primitives += 1;
            let p = &mut out.primitives[pi];
            // In a region, the vertices of the triangles its core owns.
            let mut owned = vec![bev.core.is_none(); p.positions.len()];
            if bev.core.is_some() {
                for t in &p.indices {
                    if bev.owns(t.map(|i| {
                        let q = world(p.positions[i as usize]);
                        [q[0], q[1]]
                    })) {
                        for &i in t {
                            owned[i as usize] = true;
                        }
                    }
                }
            }
            let cs = p.colors.as_mut().expect("vertex-colored primitive");
            stats.vertices_recolored += cs
                .par_iter_mut()
                .zip(&p.positions)
                .zip(&owned)
                .map(|((c, &pos), &owned)| {
                    if !owned {
                        return 0;
                    }
                    let q = world(pos);
                    let w = bev.mask.weight(q[0], q[1]);
                    if w <= 0.0 {
                        return 0;
                    }
                    let Some(rgb) = bev.colors.sample_rgb(q[0], q[1]) else {
                        return 0;
                    };
                    for k in 0..3 {
                        let target = srgb_to_linear(rgb[k]);
                        c[k] = if w >= 1.0 {
                            target
                        } else {
                            c[k] + w * (target - c[k])
                        };
                    }
                    1
                })
                .sum::<usize>();
        }
    }

    // Cross-chart repair, primitive by primitive.
    let mut skip: Vec<Vec<bool>> = vec![];
    for (pi, want) in touched.iter().enumerate() {
        let Some((img, ..)) = texture_of(&out, pi) else {
            skip.push(vec![false; want.len()]);
            continue;
        };
        let size = out.images[img].image.dimensions();
        let p = &mut out.primitives[pi];
        let Some(uv) = p.uv0.as_ref() else {
            skip.push(vec![false; want.len()]);
            continue;
        };
        let r = charts::repair(&p.positions, uv, &p.indices, want, size);
        stats.cross_chart_found += r.found;
        stats.cross_chart_fixed += r.fixed;
        stats.cross_chart_unfixed += r.found - r.fixed;
        stats.cross_chart_outside_mask += r.found_elsewhere;
        stats.vertices_added += r.copies.len();
        for &(src, q) in &r.copies {
            let s = src as usize;
            p.positions.push(p.positions[s]);
            if let Some(n) = &mut p.normals {
                n.push(n[s]);
            }
            if let Some(c) = &mut p.colors {
                c.push(c[s]);
            }
            if let Some(u) = &mut p.uv0 {
                u.push(q);
            }
        }
        for &(t, idx) in &r.reindexed {
            p.indices[t] = idx;
        }
        skip.push(r.skip);
    }

    // Per image: the triangles to bake.
    let mut per_image: Vec<Vec<BakeTri>> = vec![vec![]; out.images.len()];
    for (pi, p) in out.primitives.iter().enumerate() {
        let Some((img, factor, ws, wt)) = texture_of(&out, pi) else {
            continue;
        };
        let Some(uv) = &p.uv0 else { continue };
        let (w, h) = out.images[img].image.dimensions();
        let f = [factor[0], factor[1], factor[2]];
        for (ti, t) in p.indices.iter().enumerate() {
            if !touched[pi][ti] || skip[pi][ti] {
                continue;
            }
            let shade = match &p.colors {
                Some(c) => Some(t.map(|i| {
                    let c = c[i as usize];
                    [c[0] * f[0], c[1] * f[1], c[2] * f[2]]
                })),
                None if f != [1.0; 3] => Some([f; 3]),
                None => None,
            };
            per_image[img].push(BakeTri {
                tex: TexTri::from_uv(t.map(|i| uv[i as usize]), w, h),
                pos: t.map(|i| world(p.positions[i as usize])),
                shade,
                ws,
                wt,
            });
        }
    }
    stats.triangles_baked = per_image.iter().map(|v| v.len()).sum();

    for (img, tris) in per_image.into_iter().enumerate() {
        if tris.is_empty() {
            continue;
        }
        // The other triangles drawing from this image, for the gutter's notion of
        // "covered" (the baked ones' texels are known from the bake itself). Listed only
        // once the bake is done (the image is taken out meanwhile, so `out` can be read).
        let (w, h) = out.images[img].image.dimensions();
        let mut image = std::mem::take(&mut out.images[img].image);
        let others = || {
            let mut all: Vec<(TexTri, Wrap, Wrap)> = vec![];
            for (pi, p) in out.primitives.iter().enumerate() {
                if let (Some((i, _, ws, wt)), Some(uv)) = (texture_of(&out, pi), &p.uv0)
                    && i == img
                {
                    for (ti, t) in p.indices.iter().enumerate() {
                        if touched[pi][ti] && !skip[pi][ti] {
                            continue;
                        }
                        all.push((TexTri::from_uv(t.map(|k| uv[k as usize]), w, h), ws, wt));
                    }
                }
            }
            all
        };
        let (n_baked, n_rast, n_gutter) = bake_image(&mut image, tris, others, bev, params);
        out.images[img].image = image;
        stats.texels_baked += n_baked;
        stats.texels_rasterized += n_rast;
        stats.gutter_texels += n_gutter;
        stats.images_baked.push(img);
    }
    bev.check_complete()?;
    Ok((out, stats))
}

/// Bakes one image in place; `others` lists the triangles drawing from it that are not
/// baked (called once the bake is done, for the gutter). Returns (texels baked, texels
/// rasterized, gutter texels).
fn bake_image(
    image: &mut image::RgbaImage,
    tris: Vec<BakeTri>,
    others: impl FnOnce() -> Vec<(TexTri, Wrap, Wrap)>,
    bev: &Bev,
    params: &Params,
) -> (u64, u64, u64) {
    let (w, h) = image.dimensions();
    let n = w as usize * h as usize;
    // The texels themselves, not a copy.
    let (px, _) = image.as_mut().as_chunks_mut::<4>();
    // 0 = untouched, 1 = rasterized (weight 0), 2 = baked.
    let mut flag = vec![0u8; n];
    let bar =
        deocclude::progress::bar((h as u64).div_ceil(BAND_ROWS as u64), "bands", params.quiet);
    let geo: Vec<(TexTri, Wrap, Wrap)> = tris.iter().map(|t| (t.tex, t.ws, t.wt)).collect();
    banded(w, h, &geo, px, &mut flag, &bar, |ti, b, texel, fl| {
        let t = &tris[ti];
        let p = |k: usize| b[0] * t.pos[0][k] + b[1] * t.pos[1][k] + b[2] * t.pos[2][k];
        let (x, y) = (p(0), p(1));
        if *fl == 0 {
            *fl = 1;
        }
        let wgt = bev.mask.weight(x, y);
        if wgt <= 0.0 {
            return;
        }
        let Some(c) = bev.colors.sample_rgb(x, y) else {
            return;
        };
        let target = match &t.shade {
            None => c,
            Some(s) => {
                let mut o = [0f32; 3];
                for k in 0..3 {
                    let m =
                        (b[0] as f32) * s[0][k] + (b[1] as f32) * s[1][k] + (b[2] as f32) * s[2][k];
                    o[k] = if m > 1e-6 {
                        linear_to_srgb(srgb_to_linear(c[k]) / m)
                    } else {
                        texel[k] as f32
                    };
                }
                o
            }
        };
        for k in 0..3 {
            let v = texel[k] as f32 + (target[k] - texel[k] as f32) * wgt;
            // `as u8` saturates; +0.5 rounds the non-negative value to nearest.
            texel[k] = (v + 0.5) as u8;
        }
        *fl = 2;
    });
    bar.finish_and_clear();
    // The gutter needs neither: free them before its buffers.
    drop((geo, tris));
    let baked = flag.iter().filter(|&&f| f == 2).count() as u64;
    let rast = flag.iter().filter(|&&f| f != 0).count() as u64;
    let gutter = if params.gutter > 0 && baked > 0 {
        pad_gutter(px, &flag, w, h, others(), params.gutter)
    } else {
        0
    };
    (baked, rast, gutter)
}

/// Pads up to `rings` rings of uncovered texels around baked texels (`flag == 2`).
/// Covered: rasterized by the bake (`flag != 0`) or by one of `all`.
fn pad_gutter(
    px: &mut [[u8; 4]],
    flag: &[u8],
    w: u32,
    h: u32,
    mut all: Vec<(TexTri, Wrap, Wrap)>,
    rings: u32,
) -> u64 {
    let (wu, hu) = (w as usize, h as usize);
    // Only the region around the baked texels matters.
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for (k, &f) in flag.iter().enumerate() {
        if f == 2 {
            let (x, y) = (k % wu, k / wu);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
    }
    let r = rings as usize + 1;
    let (bx0, by0) = (x0.saturating_sub(r) as f64, y0.saturating_sub(r) as f64);
    let (bx1, by1) = ((x1 + r + 1).min(wu) as f64, (y1 + r + 1).min(hu) as f64);
    // The triangles near that region, kept in place (in their order) rather than copied.
    all.retain(|(t, _, _)| {
        let (c0, c1) = t.col_range();
        let (r0, r1) = t.row_range();
        let wraps = c0 < 0 || r0 < 0 || c1 >= wu as i64 || r1 >= hu as i64;
        wraps
            || ((c1 as f64) >= bx0
                && (c0 as f64) <= bx1
                && (r1 as f64) >= by0
                && (r0 as f64) <= by1)
    });
    // 0 = empty, 1 = covered, 2 = padded, 3 = candidate of the current ring.
    let mut state = vec![0u8; wu * hu];
    let mut unit = vec![(); wu * hu];
    let hidden = indicatif::ProgressBar::hidden();
    banded(w, h, &all, &mut state, &mut unit, &hidden, |_, _, s, _| {
        *s = 1
    });
    for (st, &f) in state.iter_mut().zip(flag) {
        if f != 0 {
            *st = 1;
        }
    }
    let neighbours = |k: usize| {
        let (x, y) = ((k % wu) as i64, (k / wu) as i64);
        let mut out = [usize::MAX; 8];
        let mut n = 0;
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                if dx == 0 && dy == 0 {
                    continue;
                }
                let (nx, ny) = (x + dx, y + dy);
                if nx >= 0 && ny >= 0 && nx < wu as i64 && ny < hu as i64 {
                    out[n] = ny as usize * wu + nx as usize;
                    n += 1;
                }
            }
        }
        out
    };
    let mut padded = 0u64;
    // Ring 1 by a scan of the uncovered texels next to the baked ones: a frontier of all
    // baked texels would visit every texel of a fully baked atlas eight times.
    let mut frontier: Vec<usize> = vec![];
    for y in y0.saturating_sub(1)..(y1 + 2).min(hu) {
        for x in x0.saturating_sub(1)..(x1 + 2).min(wu) {
            let k = y * wu + x;
            if state[k] == 0
                && neighbours(k)
                    .iter()
                    .any(|&nb| nb != usize::MAX && flag[nb] == 2)
            {
                frontier.push(k);
            }
        }
    }
    for ring in 0..rings {
        let mut cand = vec![];
        if ring == 0 {
            for &k in &frontier {
                state[k] = 3;
            }
            cand = std::mem::take(&mut frontier);
        } else {
            for &k in &frontier {
                for nb in neighbours(k) {
                    if nb != usize::MAX && state[nb] == 0 {
                        state[nb] = 3;
                        cand.push(nb);
                    }
                }
            }
        }
        if cand.is_empty() {
            break;
        }
        let values: Vec<[u8; 4]> = cand
            .iter()
            .map(|&k| {
                let mut acc = [0u32; 4];
                let mut cnt = 0u32;
                for nb in neighbours(k) {
                    if nb != usize::MAX && (state[nb] == 1 || state[nb] == 2) {
                        for c in 0..4 {
                            acc[c] += px[nb][c] as u32;
                        }
                        cnt += 1;
                    }
                }
                acc.map(|a| ((a + cnt / 2) / cnt.max(1)) as u8)
            })
            .collect();
        for (&k, v) in cand.iter().zip(values) {
            px[k] = v;
            state[k] = 2;
        }
        padded += cand.len() as u64;
        frontier = cand;
    }
    padded
}
