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

const BUCKET_BITS: u32 = 16;
const BUCKET_MASK: u32 = (1 << BUCKET_BITS) - 1;

/// The bucket of `l` in `[0, 1]`: `l·(2^16 − 1)` rounded to the nearest integer by
/// adding 1.5·2^23, which leaves that integer in the low mantissa bits (cheaper than a
/// saturating float-to-int cast). Monotonic in `l`, so every bucket is an interval; up
/// to 1 + 2^-17 still lands in the last bucket.
#[inline(always)]
fn bucket(l: f32) -> usize {
    ((l * BUCKET_MASK as f32 + 12_582_912.0).to_bits() & BUCKET_MASK) as usize
}

/// Exact linear → sRGB byte encoder: `thresholds[k]` is the linear value halfway (in sRGB
/// space) between codes `k` and `k + 1`. A 2^16-bucket table gives the code at each
/// bucket's start; buckets are narrower than the smallest gap between thresholds (1.2e-4
/// near black), so at most one threshold lies inside a bucket and one comparison settles
/// it.
pub struct Encoder {
    thresholds: [f32; 256],
    base: Box<[u8; 1 << BUCKET_BITS]>,
}

pub static ENCODE: LazyLock<Encoder> = LazyLock::new(|| {
    let mut thresholds = [f32::INFINITY; 256];
    for (k, t) in thresholds.iter_mut().take(255).enumerate() {
        *t = eotf((k as f64 + 0.5) / 255.0) as f32;
    }
    let base: Vec<u8> = (0..1usize << BUCKET_BITS)
        .map(|i| {
            // The smallest l ≥ 0 in bucket i: non-negative floats order like their bits.
            let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if bucket(f32::from_bits(mid)) >= i {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            let l = f32::from_bits(lo);
            thresholds[..255].partition_point(|&t| l >= t) as u8
        })
        .collect();
    let base = base.into_boxed_slice().try_into().expect("table size");
    Encoder { thresholds, base }
});

impl Encoder {
    #[inline]
    pub fn encode(&self, l: f32) -> u8 {
        // NaN fails the comparison and ends up as 0.
        let l = if l > 0.0 { l.min(1.0) } else { 0.0 };
        self.encode_unit(l)
    }

    /// [`Encoder::encode`] for a value known to lie in `[0, 1]` up to rounding, such as
    /// a bilinear mix of decoded texels: the same byte, without the clamp.
    #[inline(always)]
    pub fn encode_unit(&self, l: f32) -> u8 {
        let b = self.base[bucket(l)];
        b + (l >= self.thresholds[b as usize]) as u8
    }
}

/// `f64::floor` without the libm call (no SSE4.1 `roundsd` in the baseline target).
#[inline]
pub fn floor(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4.0e15 {
        return x.floor();
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// `floor(x) as i64`, exactly (NaN gives 0, beyond ±2^63 saturates), in a few
/// instructions: truncate, then step down where truncation went up.
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    // Saturating: below −2^63 truncation already gave i64::MIN.
    t.saturating_sub(((t as f64) > x) as i64)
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
    pub fn bilinear(&self, level: usize, u: f64, v: f64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        let l = &self.levels[level];
        l.sample(u * l.w as f64 - 0.5, v * l.h as f64 - 0.5, ws, wt)
    }
}

/// Fractional bits of the fixed-point texel coordinates of [`Level::sample_fixed`]: finer
/// than an f32 weight resolves, so filtering is as precise as in floating point, while a
/// shift and a mask give the texel and the weight, and a row of pixels steps the
/// coordinates by integer addition (exact: every patch gets the same values).
pub const FRAC_BITS: u32 = 32;

/// A texel coordinate (texel centres on integers) to [`FRAC_BITS`] fixed point, rounded
/// to nearest; absurd values saturate (and wrap like any coordinate outside the texture).
#[inline]
pub fn to_fixed(x: f64) -> i64 {
    floor_i64(x * (1u64 << FRAC_BITS) as f64 + 0.5)
}

#[inline]
fn wrap_pair(i: i64, n: u32, mode: Wrap) -> (usize, usize) {
    (wrap(i, n, mode), wrap(i.saturating_add(1), n, mode))
}

impl Level {
    /// Bilinear sample at texel coordinates `(x, y)` (texel centres on integers), linear
    /// RGB.
    pub fn sample(&self, x: f64, y: f64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        self.sample_fixed(&DECODE, to_fixed(x), to_fixed(y), ws, wt)
    }

    /// [`LevelView::sample_fixed`] on this level.
    #[inline(always)]
    pub fn sample_fixed(&self, dec: &[f32; 256], x: i64, y: i64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        self.view().sample_fixed(dec, x, y, ws, wt)
    }

    /// The level's fields as one `Copy` value for a hot loop: the compiler keeps it in
    /// registers instead of reloading through a reference at every pixel.
    #[inline]
    pub fn view(&self) -> LevelView<'_> {
        LevelView {
            texels: &self.texels,
            w: self.w,
            h: self.h,
            stride: self.w as usize,
            last_x: (self.w as u64).saturating_sub(1),
            last_y: (self.h as u64).saturating_sub(1),
        }
    }
}

/// See [`Level::view`].
#[derive(Debug, Clone, Copy)]
pub struct LevelView<'a> {
    texels: &'a [[u8; 4]],
    w: u32,
    h: u32,
    stride: usize,
    /// `w − 1`, `h − 1`: the largest first texel of a bilinear pair without wrapping.
    last_x: u64,
    last_y: u64,
}

impl LevelView<'_> {
    /// The four texels around `(xi, yi)`–`(xi + 1, yi + 1)` with wrapping: texture
    /// borders and repeating UVs (not inlined: it would crowd the fast path).
    #[inline(never)]
    fn fetch_wrapped(self, xi: i64, yi: i64, ws: Wrap, wt: Wrap) -> [[u8; 4]; 4] {
        let (x0, x1) = wrap_pair(xi, self.w, ws);
        let (y0, y1) = wrap_pair(yi, self.h, wt);
        let (r0, r1) = (y0 * self.stride, y1 * self.stride);
        [
            self.texels[r0 + x0],
            self.texels[r0 + x1],
            self.texels[r1 + x0],
            self.texels[r1 + x1],
        ]
    }

    /// Bilinear sample at fixed-point texel coordinates (texel centres on multiples of
    /// 2^[`FRAC_BITS`]), linear RGB; `dec` is [`DECODE`] (hot loops hoist the lazy
    /// static's check out).
    #[inline(always)]
    pub fn sample_fixed(self, dec: &[f32; 256], x: i64, y: i64, ws: Wrap, wt: Wrap) -> [f32; 3] {
        const MASK: i64 = (1 << FRAC_BITS) - 1;
        let inv = 1.0 / (1u64 << FRAC_BITS) as f32;
        let (xi, yi) = (x >> FRAC_BITS, y >> FRAC_BITS);
        // Rounded to f32 once, then scaled by a power of two.
        let (fx, fy) = ((x & MASK) as f32 * inv, (y & MASK) as f32 * inv);
        let w = self.stride;
        // Inside the texture (the common case) no wrapping is needed; negative values
        // fail the unsigned comparison.
        let [t00, t10, t01, t11] = if (xi as u64) < self.last_x && (yi as u64) < self.last_y {
            let i = yi as usize * w + xi as usize;
            // One bounds check for the four texels.
            let q = &self.texels[i..i + w + 2];
            [q[0], q[1], q[w], q[w + 1]]
        } else {
            self.fetch_wrapped(xi, yi, ws, wt)
        };
        let d = |t: [u8; 4]| [dec[t[0] as usize], dec[t[1] as usize], dec[t[2] as usize]];
        let (t00, t10, t01, t11) = (d(t00), d(t10), d(t01), d(t11));
        let mut out = [0f32; 3];
        for c in 0..3 {
            let top = t00[c] + fx * (t10[c] - t00[c]);
            let bottom = t01[c] + fx * (t11[c] - t01[c]);
            out[c] = top + fy * (bottom - top);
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
        // Against the definition, densely (every threshold's neighbourhood included).
        let oetf = |l: f64| {
            if l <= 0.0031308 {
                12.92 * l
            } else {
                1.055 * l.powf(1.0 / 2.4) - 0.055
            }
        };
        for i in 0..=200_000 {
            let l = i as f32 / 200_000.0;
            let want = (oetf(l as f64) * 255.0).round() as u8;
            let got = ENCODE.encode(l);
            // Only values within float noise of a rounding boundary may differ.
            if got != want {
                let exact = oetf(l as f64) * 255.0;
                assert!(
                    (exact - exact.floor() - 0.5).abs() < 1e-4,
                    "{l}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn encode_unit_matches_encode() {
        for i in 0..=1_000_000u32 {
            let l = i as f32 / 1_000_000.0;
            assert_eq!(ENCODE.encode_unit(l), ENCODE.encode(l), "{l}");
        }
        for l in [1.0f32.next_up(), 1.0 + 1e-6, 0.0, -0.0, -1e-7] {
            assert_eq!(ENCODE.encode_unit(l), ENCODE.encode(l), "{l}");
        }
    }

    #[test]
    fn fixed_point_samples_hit_texels_and_wrap() {
        let img = RgbaImage::from_fn(4, 4, |x, y| {
            image::Rgba([(x * 60) as u8, (y * 60) as u8, 7, 255])
        });
        let m = MipChain::build(&img);
        let l = &m.levels[0];
        let dec = &*DECODE;
        // Texel centres come back exactly, also a hair off them and past the border.
        for (x, y) in [
            (0.0f64, 0.0f64),
            (2.0 - 1e-12, 1.0 + 1e-12),
            (3.0, 3.0),
            (-5.0, 9.0),
        ] {
            let t = img
                .get_pixel(
                    x.round().clamp(0.0, 3.0) as u32,
                    y.round().clamp(0.0, 3.0) as u32,
                )
                .0;
            let s = l.sample(x, y, Wrap::ClampToEdge, Wrap::ClampToEdge);
            assert_eq!(
                s,
                [dec[t[0] as usize], dec[t[1] as usize], dec[t[2] as usize]],
                "{x},{y}"
            );
        }
        // Halfway between two texels: the mean in linear light.
        let s = l.sample(0.5, 0.0, Wrap::Repeat, Wrap::Repeat);
        assert!((s[0] - 0.5 * (dec[0] + dec[60])).abs() < 1e-7);
        // Repeat: x = 3.5 mixes the last and the first column.
        let s = l.sample(3.5, 0.0, Wrap::Repeat, Wrap::Repeat);
        assert!((s[0] - 0.5 * (dec[180] + dec[0])).abs() < 1e-7);
        // NaN and absurd coordinates neither panic nor leave the texture.
        for v in [f64::NAN, 1e300, -1e300, f64::INFINITY] {
            for mode in [Wrap::Repeat, Wrap::ClampToEdge, Wrap::MirroredRepeat] {
                let s = l.sample(v, v, mode, mode);
                assert!(s.iter().all(|c| (0.0..=1.0).contains(c)));
            }
        }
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
    fn floor_i64_is_floor() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.5,
            -2.5,
            1e-300,
            -1e-300,
            4.5e15,
            -4.5e15,
            4.0e15 + 0.5,
            -4.0e15 - 0.5,
            1e19,
            -1e19,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            assert_eq!(floor_i64(x), floor(x) as i64, "{x}");
        }
        for i in -20_000..20_000 {
            let x = i as f64 * 0.013_7;
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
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
