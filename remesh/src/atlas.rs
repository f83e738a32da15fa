//! The inpainted orthophoto atlas: crops of the inpainted color mosaic around the groups
//! of triangles that touch the mask, packed into pages of at most `max_side`² texels, and
//! a blend mask of the same layout (the merged mask, 1 = inpainted).
//!
//! Crops are aligned to the global pixel lattice, one texel per BEV pixel, so a texel is
//! the inpainted pixel itself (no resampling) and a renderer's bilinear lookup through
//! `TEXCOORD_1` reproduces the mosaic's bilinear interpolation. A group wider than a page
//! is cut into chunks by triangle centroid; only a chunk that still does not fit (a single
//! triangle spanning more than a page) is sampled at a coarser texel size.

use crate::inputs::Sampler;
use image::{Rgba, RgbaImage};
use rayon::prelude::*;
use serde::Serialize;

/// One crop: a rectangle of the global lattice at `scale` BEV pixels per texel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Crop {
    /// First texel column/row in lattice units divided by `scale`.
    pub c0: i64,
    pub r0: i64,
    pub w: u32,
    pub h: u32,
    /// BEV pixels per texel (1 unless a single triangle is larger than a page).
    pub scale: u32,
    /// Where it lies in its page.
    pub page: usize,
    pub x: u32,
    pub y: u32,
}

impl Crop {
    /// Crop-local texel coordinates (edges on integers) of lattice point `(u, v)`.
    #[inline]
    pub fn local(&self, u: f64, v: f64) -> (f64, f64) {
        let s = self.scale as f64;
        (u / s - self.c0 as f64, v / s - self.r0 as f64)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PageInfo {
    pub width: u32,
    pub height: u32,
}

/// A packed atlas.
#[derive(Debug, Clone)]
pub struct Atlas {
    pub crops: Vec<Crop>,
    pub pages: Vec<PageInfo>,
}

impl Atlas {
    /// glTF UV (origin top-left, v down) of lattice point `(u, v)` in crop `ci`.
    #[inline]
    pub fn uv(&self, ci: usize, u: f64, v: f64) -> [f32; 2] {
        let c = &self.crops[ci];
        let (lx, ly) = c.local(u, v);
        let p = &self.pages[c.page];
        [
            ((c.x as f64 + lx) / p.width as f64) as f32,
            ((c.y as f64 + ly) / p.height as f64) as f32,
        ]
    }
}

/// Lattice bounding box `[umin, vmin, umax, vmax]` → a crop with `margin` texels around,
/// at the finest scale that fits `max_side`.
pub fn crop_for(bbox: [f64; 4], margin: u32, max_side: u32) -> Crop {
    let mut scale = 1u32;
    loop {
        let s = scale as f64;
        let c0 = (bbox[0] / s).floor() as i64 - margin as i64;
        let r0 = (bbox[1] / s).floor() as i64 - margin as i64;
        let c1 = (bbox[2] / s).ceil() as i64 + margin as i64;
        let r1 = (bbox[3] / s).ceil() as i64 + margin as i64;
        let (w, h) = ((c1 - c0).max(1) as u64, (r1 - r0).max(1) as u64);
        if (w <= max_side as u64 && h <= max_side as u64) || scale >= 1 << 20 {
            return Crop {
                c0,
                r0,
                w: w.min(max_side as u64) as u32,
                h: h.min(max_side as u64) as u32,
                scale,
                page: 0,
                x: 0,
                y: 0,
            };
        }
        scale *= 2;
    }
}

/// Shelf-packs crops (tallest first) into pages no larger than `max_side`, each page as
/// small as its content allows (width and height multiples of 4).
pub fn pack(mut crops: Vec<Crop>, max_side: u32) -> Atlas {
    let area: u64 = crops.iter().map(|c| c.w as u64 * c.h as u64).sum();
    let widest = crops.iter().map(|c| c.w).max().unwrap_or(1);
    let target = ((area as f64 * 1.15).sqrt().ceil() as u32).max(widest);
    let page_w = target.min(max_side);
    let mut order: Vec<usize> = (0..crops.len()).collect();
    order.sort_by_key(|&i| {
        (
            std::cmp::Reverse(crops[i].h),
            std::cmp::Reverse(crops[i].w),
            i,
        )
    });
    let mut pages: Vec<PageInfo> = vec![];
    let (mut x, mut y, mut shelf_h) = (0u32, 0u32, 0u32);
    let mut used_w = 0u32;
    let round4 = |v: u32| v.div_ceil(4) * 4;
    for i in order {
        let c = &mut crops[i];
        if x + c.w > page_w {
            x = 0;
            y += shelf_h;
            shelf_h = 0;
        }
        if pages.is_empty() || y + c.h > max_side {
            if let Some(p) = pages.last_mut() {
                p.width = round4(used_w).min(max_side);
                p.height = round4(y).min(max_side);
            }
            pages.push(PageInfo {
                width: 0,
                height: 0,
            });
            x = 0;
            y = 0;
            shelf_h = 0;
            used_w = 0;
        }
        c.page = pages.len() - 1;
        c.x = x;
        c.y = y;
        x += c.w;
        used_w = used_w.max(x);
        shelf_h = shelf_h.max(c.h);
    }
    if let Some(p) = pages.last_mut() {
        p.width = round4(used_w).min(max_side).max(4);
        p.height = round4(y + shelf_h).min(max_side).max(4);
    }
    Atlas { crops, pages }
}

/// The global pixels [`render`] samples for crop `c`, as `[c0, r0, c1, r1]` (inclusive): the
/// bilinear neighbours of every texel centre.
pub fn sampled_rect(c: &Crop) -> [i64; 4] {
    let sc = c.scale as f64;
    let at = |t: i64| ((t as f64 + 0.5) * sc - 0.5).floor() as i64;
    [
        at(c.c0),
        at(c.r0),
        at(c.c0 + c.w as i64 - 1) + 1,
        at(c.r0 + c.h as i64 - 1) + 1,
    ]
}

/// Renders every page: inpainted color (alpha 255) and the blend mask (gray, alpha 255).
pub fn render(atlas: &Atlas, s: &Sampler<'_>) -> Vec<(RgbaImage, RgbaImage)> {
    let mut pages: Vec<(RgbaImage, RgbaImage)> = atlas
        .pages
        .iter()
        .map(|p| {
            (
                RgbaImage::from_pixel(p.width, p.height, Rgba([128, 128, 128, 255])),
                RgbaImage::from_pixel(p.width, p.height, Rgba([0, 0, 0, 255])),
            )
        })
        .collect();
    for (pi, (color, blend)) in pages.iter_mut().enumerate() {
        let crops: Vec<&Crop> = atlas.crops.iter().filter(|c| c.page == pi).collect();
        let w = color.width() as usize;
        let cbuf: &mut [u8] = color.as_mut();
        let bbuf: &mut [u8] = blend.as_mut();
        cbuf.par_chunks_mut(w * 4)
            .zip(bbuf.par_chunks_mut(w * 4))
            .enumerate()
            .for_each(|(y, (crow, brow))| {
                for c in &crops {
                    if (y as u32) < c.y || y as u32 >= c.y + c.h {
                        continue;
                    }
                    let ty = (y as u32 - c.y) as f64;
                    let sc = c.scale as f64;
                    for tx in 0..c.w {
                        // Texel centre in lattice edge coordinates, then pixel-centre
                        // coordinates for the sampler.
                        let u = (c.c0 as f64 + tx as f64 + 0.5) * sc - 0.5;
                        let v = (c.r0 as f64 + ty + 0.5) * sc - 0.5;
                        let (xw, yw) = s.lattice_center(u, v);
                        let px = (c.x + tx) as usize * 4;
                        if let Some(rgb) = s.rgb(xw, yw) {
                            for k in 0..3 {
                                crow[px + k] = rgb[k].round().clamp(0.0, 255.0) as u8;
                            }
                        }
                        let m = if s.in_mask(xw, yw) { 255 } else { 0 };
                        brow[px..px + 3].copy_from_slice(&[m, m, m]);
                    }
                }
            });
    }
    pages
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_keeps_crops_apart_and_inside() {
        let mut crops = vec![];
        for i in 0..120u32 {
            let b = [
                0.0,
                0.0,
                10.0 + (i * 37 % 300) as f64,
                5.0 + (i * 91 % 200) as f64,
            ];
            crops.push(crop_for(b, 2, 1024));
        }
        crops.push(crop_for([0.0, 0.0, 3000.0, 10.0], 2, 1024));
        let a = pack(crops, 1024);
        assert!(a.pages.len() >= 2);
        for (i, c) in a.crops.iter().enumerate() {
            let p = &a.pages[c.page];
            assert!(c.x + c.w <= p.width && c.y + c.h <= p.height, "crop {i}");
            assert!(p.width <= 1024 && p.height <= 1024);
            for d in &a.crops[i + 1..] {
                let apart = d.page != c.page
                    || d.x >= c.x + c.w
                    || c.x >= d.x + d.w
                    || d.y >= c.y + c.h
                    || c.y >= d.y + d.h;
                assert!(apart);
            }
        }
        // The 3000-pixel crop was coarsened to fit.
        assert!(a.crops.iter().any(|c| c.scale == 4));
    }
}
