//! Textures for the rasterizer: sRGB ↔ linear conversion, mip pyramids and filtered
//! sampling.
//!
//! Filtering happens in linear light (as GPUs do for sRGB textures): averaging sRGB codes
//! directly darkens every edge between a bright and a dark texel. Texels stay stored as
//! sRGB RGBA8 (a quarter of the memory of linear f32) and are decoded through a 256-entry
//! table on fetch. The encoder rounds in sRGB space exactly, so a sample that lands on a
//! texel centre comes back as that texel's byte unchanged.

use deocclude::mesh::Wrap;
use image::RgbaImage;
use rayon::prelude::*;
use std::sync::LazyLock;

fn eotf(s: f64) -> f64 {
    if s <= 0.04045 {
        s / 12.92
    } else {
        ((s + 0.055) / 1.055).powf(2.4)
    }
}

/// sRGB byte → linear value.
pub static DECODE: LazyLock<[f32; 256]> = LazyLock::new(|| {
    let mut t = [0f32; 256];
    for (k, v) in t.iter_mut().enumerate() {
        *v = eotf(k as f64 / 255.0) as f32;
    }
    t
});

const GUESS_BITS: usize = 12;

/// Exact linear → sRGB byte encoder: `thresholds[k]` is the linear value halfway (in sRGB
/// space) between codes `k` and `k + 1`; a coarse table gives the start of the search.
pub struct Encoder {
    thresholds: [f32; 255],
    guess: Vec<u8>,
}

pub static ENCODE: LazyLock<Encoder> = LazyLock::new(|| {
    let mut thresholds = [0f32; 255];
    for (k, t) in thresholds.iter_mut().enumerate() {
        *t = eotf((k as f64 + 0.5) / 255.0) as f32;
    }
    let n = 1usize << GUESS_BITS;
    let guess = (0..n)
        .map(|i| {
            let l = i as f32 / (n - 1) as f32;
            thresholds.iter().take_while(|&&t| l >= t).count() as u8
        })
        .collect();
    Encoder { thresholds, guess }
});

impl Encoder {
    #[inline]
    pub fn encode(&self, l: f32) -> u8 {
        // NaN fails both comparisons and ends up as 0.
        let l = if l > 0.0 { l.min(1.0) } else { 0.0 };
        let mut k = self.guess[(l * ((1 << GUESS_BITS) - 1) as f32) as usize] as usize;
        while k < 255 && l >= self.thresholds[k] {
            k += 1;
        }
        while k > 0 && l < self.thresholds[k - 1] {
            k -= 1;
        }
        k as u8
    }
}

/// `f64::floor` without the libm call (no SSE4.1 `roundsd` in the baseline target).
#[inline]
fn floor(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4.0e15 {
        return x.floor();
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// One level of a mip pyramid (sRGB RGBA8, row-major).
#[derive(Debug, Clone)]
pub struct Level {
    pub w: u32,
    pub h: u32,
    pub texels: Vec<[u8; 4]>,
}

/// A texture's mip pyramid, level 0 = the image itself, each level half the previous
/// (box filter in linear light), down to 1×1.
#[derive(Debug, Clone)]
pub struct MipChain {
    pub levels: Vec<Level>,
}

#[inline]
fn wrap(i: i64, n: u32, mode: Wrap) -> usize {
    let n = n as i64;
    if (0..n).contains(&i) {
        return i as usize;
    }
    (match mode {
        Wrap::Repeat => i.rem_euclid(n),
        Wrap::ClampToEdge => i.clamp(0, n - 1),
        Wrap::MirroredRepeat => {
            let m = i.rem_euclid(2 * n);
            if m >= n { 2 * n - 1 - m } else { m }
        }
    }) as usize
}

impl MipChain {
    pub fn build(img: &RgbaImage) -> MipChain {
        let mut levels = vec![Level {
            w: img.width(),
            h: img.height(),
            texels: img.pixels().map(|p| p.0).collect(),
        }];
        let dec = &*DECODE;
        let enc = &*ENCODE;
        loop {
            let prev = levels.last().expect("level 0 exists");
            if prev.w == 1 && prev.h == 1 {
                break;
            }
            let (w, h) = ((prev.w / 2).max(1), (prev.h / 2).max(1));
            let mut texels = vec![[0u8; 4]; w as usize * h as usize];
            texels
                .par_chunks_mut(w as usize)
                .enumerate()
                .for_each(|(y, row)| {
                    let ys = [
                        (2 * y).min(prev.h as usize - 1),
                        (2 * y + 1).min(prev.h as usize - 1),
                    ];
                    for (x, out) in row.iter_mut().enumerate() {
                        let xs = [
                            (2 * x).min(prev.w as usize - 1),
                            (2 * x + 1).min(prev.w as usize - 1),
                        ];
                        let mut acc = [0f32; 3];
                        let mut alpha = 0u32;
                        for &yy in &ys {
                            for &xx in &xs {
                                let t = prev.texels[yy * prev.w as usize + xx];
                                for c in 0..3 {
                                    acc[c] += dec[t[c] as usize];
                                }
                                alpha += t[3] as u32;
                            }
                        }
                        *out = [
                            enc.encode(acc[0] * 0.25),
                            enc.encode(acc[1] * 0.25),
                            enc.encode(acc[2] * 0.25),
                            ((alpha + 2) / 4) as u8,
                        ];
                    }
                });
            levels.push(Level { w, h, texels });
        }
        MipChain { levels }
    }

    /// Bilinear sample of `level` at normalized `(u, v)` (glTF: `(0, 0)` = top-left
    /// corner), linear RGB.
    #[inline]
    pub fn bilinear(&self, level: usize, u: f64, v: f64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        let l = &self.levels[level];
        let x = u * l.w as f64 - 0.5;
        let y = v * l.h as f64 - 0.5;
        let (xf, yf) = (floor(x), floor(y));
        let (fx, fy) = ((x - xf) as f32, (y - yf) as f32);
        let (xi, yi) = (xf as i64, yf as i64);
        let x0 = wrap(xi, l.w, ws);
        let x1 = wrap(xi + 1, l.w, ws);
        let y0 = wrap(yi, l.h, wt) * l.w as usize;
        let y1 = wrap(yi + 1, l.h, wt) * l.w as usize;
        let dec = &*DECODE;
        let t00 = l.texels[y0 + x0];
        let t10 = l.texels[y0 + x1];
        let t01 = l.texels[y1 + x0];
        let t11 = l.texels[y1 + x1];
        let w00 = (1.0 - fx) * (1.0 - fy);
        let w10 = fx * (1.0 - fy);
        let w01 = (1.0 - fx) * fy;
        let w11 = fx * fy;
        let mut out = [0f32; 3];
        for c in 0..3 {
            out[c] = w00 * dec[t00[c] as usize]
                + w10 * dec[t10[c] as usize]
                + w01 * dec[t01[c] as usize]
                + w11 * dec[t11[c] as usize];
        }
        out
    }
}

/// Which mip level(s) a triangle samples: `level` and, when `frac > 0`, a blend towards
/// `level + 1` (trilinear). Orthographic projection makes UV affine in screen space, so
/// this is exact and constant per triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LodChoice {
    pub level: usize,
    pub frac: f32,
}

/// Chooses the level from the UV/screen Jacobian (`du/dx, dv/dx, du/dy, dv/dy` in
/// level-0 texels per pixel): the larger of the two axes' footprints, as OpenGL does.
pub fn choose_lod(j: [f64; 4], levels: usize) -> LodChoice {
    let rho2 = (j[0] * j[0] + j[1] * j[1]).max(j[2] * j[2] + j[3] * j[3]);
    // Magnification (the common case at GSD ≈ texel size) needs no logarithm.
    if rho2.is_nan() || rho2 <= 1.0 || levels <= 1 {
        return LodChoice {
            level: 0,
            frac: 0.0,
        };
    }
    let lod = 0.5 * rho2.log2();
    let last = levels - 1;
    let base = lod.floor();
    let mut level = base as usize;
    let mut frac = lod - base;
    // log2 of an exact power of two may land a hair off: snap to the level.
    if frac > 1.0 - 1e-6 {
        level += 1;
        frac = 0.0;
    } else if frac < 1e-6 {
        frac = 0.0;
    }
    if level >= last {
        return LodChoice {
            level: last,
            frac: 0.0,
        };
    }
    LodChoice {
        level,
        frac: frac as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_inverts_decode_exactly() {
        let dec = &*DECODE;
        for k in 0..=255u8 {
            assert_eq!(ENCODE.encode(dec[k as usize]), k);
        }
        assert_eq!(ENCODE.encode(-1.0), 0);
        assert_eq!(ENCODE.encode(2.0), 255);
        assert_eq!(ENCODE.encode(f32::NAN), 0);
        // Halfway in linear light between black and white is sRGB 188, not 128.
        assert_eq!(ENCODE.encode(0.5), 188);
    }

    #[test]
    fn mips_average_in_linear_light() {
        let img = RgbaImage::from_fn(4, 2, |x, _| {
            if x % 2 == 0 {
                image::Rgba([0, 0, 0, 255])
            } else {
                image::Rgba([255, 255, 255, 255])
            }
        });
        let m = MipChain::build(&img);
        assert_eq!(m.levels.len(), 3);
        assert_eq!((m.levels[1].w, m.levels[1].h), (2, 1));
        assert_eq!(m.levels[1].texels[0], [188, 188, 188, 255]);
        assert_eq!((m.levels[2].w, m.levels[2].h), (1, 1));
    }

    #[test]
    fn wrap_modes() {
        assert_eq!(wrap(-1, 4, Wrap::Repeat), 3);
        assert_eq!(wrap(5, 4, Wrap::Repeat), 1);
        assert_eq!(wrap(-1, 4, Wrap::ClampToEdge), 0);
        assert_eq!(wrap(9, 4, Wrap::ClampToEdge), 3);
        assert_eq!(wrap(4, 4, Wrap::MirroredRepeat), 3);
        assert_eq!(wrap(-1, 4, Wrap::MirroredRepeat), 0);
        assert_eq!(wrap(8, 4, Wrap::MirroredRepeat), 0);
    }

    #[test]
    fn lod_choice() {
        assert_eq!(choose_lod([0.5, 0.0, 0.0, 0.5], 5).level, 0);
        let l = choose_lod([2.0, 0.0, 0.0, 2.0], 5);
        assert_eq!((l.level, l.frac), (1, 0.0));
        let l = choose_lod([3.0, 0.0, 0.0, 1.0], 5);
        assert_eq!(l.level, 1);
        assert!((l.frac - (3f64.log2() - 1.0) as f32).abs() < 1e-6);
        assert_eq!(choose_lod([1e6, 0.0, 0.0, 1.0], 5).level, 4);
    }
}
