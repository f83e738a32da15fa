//! Quality figures of an inpainting, as defined in `docs/inpaint.md`.
//!
//! Without ground truth: the paper's mean Shannon entropy and histogram earth mover's
//! distance (EMD) of each patch against its source. With ground truth (a scene rendered
//! from the clean mesh): inside the mask, height RMSE / MAE (m), colour PSNR / SSIM, and
//! the texture-kept ratio (mean Sobel gradient magnitude of ours over the truth's), which
//! is the figure that catches blur: PSNR, SSIM, entropy and EMD all reward it.

use serde::Serialize;

/// Bins of every histogram.
pub const BINS: usize = 256;

fn entropy_of(hist: &[u64]) -> f64 {
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return 0.0;
    }
    hist.iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / n as f64;
            -p * p.log2()
        })
        .sum()
}

/// 1-D EMD between two histograms on the same bins, in bins: Σ_k |CDF_a(k) − CDF_b(k)| of
/// the normalized histograms.
fn emd_of(a: &[u64], b: &[u64]) -> f64 {
    let (na, nb) = (a.iter().sum::<u64>(), b.iter().sum::<u64>());
    if na == 0 || nb == 0 {
        return 0.0;
    }
    let (mut ca, mut cb, mut s) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        ca += *x as f64 / na as f64;
        cb += *y as f64 / nb as f64;
        s += (ca - cb).abs();
    }
    s
}

fn channel_hist(rgb: &[[u8; 3]], c: usize) -> Vec<u64> {
    let mut h = vec![0u64; BINS];
    for p in rgb {
        h[p[c] as usize] += 1;
    }
    h
}

/// Mean over R, G, B of the Shannon entropy (bits) of the 256-bin channel histogram.
pub fn color_entropy(rgb: &[[u8; 3]]) -> f64 {
    (0..3)
        .map(|c| entropy_of(&channel_hist(rgb, c)))
        .sum::<f64>()
        / 3.0
}

/// Mean over R, G, B of the histogram EMD, in 8-bit levels.
pub fn color_emd(a: &[[u8; 3]], b: &[[u8; 3]]) -> f64 {
    (0..3)
        .map(|c| emd_of(&channel_hist(a, c), &channel_hist(b, c)))
        .sum::<f64>()
        / 3.0
}

/// Histogram of finite heights on 256 equal bins over `[lo, hi]` (the scene's height
/// range; values outside are clamped into the end bins).
pub fn height_hist(h: &[f32], lo: f64, hi: f64) -> Vec<u64> {
    let mut out = vec![0u64; BINS];
    let span = (hi - lo).max(1e-9);
    for &v in h {
        if v.is_finite() {
            let k = (((v as f64 - lo) / span) * BINS as f64).floor();
            out[(k.max(0.0) as usize).min(BINS - 1)] += 1;
        }
    }
    out
}

/// Shannon entropy (bits) of [`height_hist`].
pub fn height_entropy(h: &[f32], lo: f64, hi: f64) -> f64 {
    entropy_of(&height_hist(h, lo, hi))
}

/// Histogram EMD of two height maps, in metres (bins × bin width).
pub fn height_emd(a: &[f32], b: &[f32], lo: f64, hi: f64) -> f64 {
    emd_of(&height_hist(a, lo, hi), &height_hist(b, lo, hi)) * (hi - lo).max(1e-9) / BINS as f64
}

fn gray(rgb: &[[u8; 3]]) -> Vec<f32> {
    rgb.iter()
        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
        .collect()
}

/// Sobel gradient magnitude of the luma (`0.299 R + 0.587 G + 0.114 B`), borders clamped.
pub fn sobel_magnitude(w: usize, h: usize, rgb: &[[u8; 3]]) -> Vec<f32> {
    let g = gray(rgb);
    let at = |x: i64, y: i64| {
        g[(y.clamp(0, h as i64 - 1) as usize) * w + x.clamp(0, w as i64 - 1) as usize]
    };
    let mut out = vec![0.0f32; w * h];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let gx = at(x + 1, y - 1) + 2.0 * at(x + 1, y) + at(x + 1, y + 1)
                - at(x - 1, y - 1)
                - 2.0 * at(x - 1, y)
                - at(x - 1, y + 1);
            let gy = at(x - 1, y + 1) + 2.0 * at(x, y + 1) + at(x + 1, y + 1)
                - at(x - 1, y - 1)
                - 2.0 * at(x, y - 1)
                - at(x + 1, y - 1);
            out[y as usize * w + x as usize] = (gx * gx + gy * gy).sqrt();
        }
    }
    out
}

fn mean_in(v: &[f32], mask: &[bool]) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for (x, &m) in v.iter().zip(mask) {
        if m {
            s += *x as f64;
            n += 1;
        }
    }
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// Mean Sobel magnitude inside `mask` of `ours` over that of `truth`.
pub fn texture_ratio(
    w: usize,
    h: usize,
    ours: &[[u8; 3]],
    truth: &[[u8; 3]],
    mask: &[bool],
) -> f64 {
    let a = mean_in(&sobel_magnitude(w, h, ours), mask);
    let b = mean_in(&sobel_magnitude(w, h, truth), mask);
    a / b.max(1e-9)
}

/// PSNR (dB) over the RGB values of the masked pixels, peak 255.
pub fn psnr_in(ours: &[[u8; 3]], truth: &[[u8; 3]], mask: &[bool]) -> f64 {
    let (mut se, mut n) = (0.0f64, 0usize);
    for ((a, b), &m) in ours.iter().zip(truth).zip(mask) {
        if m {
            for c in 0..3 {
                let d = a[c] as f64 - b[c] as f64;
                se += d * d;
            }
            n += 3;
        }
    }
    if n == 0 {
        return f64::NAN;
    }
    10.0 * (255.0f64 * 255.0 / (se / n as f64).max(1e-12)).log10()
}

fn gauss_blur(w: usize, h: usize, v: &[f32]) -> Vec<f32> {
    // 11-tap Gaussian, σ = 1.5 (Wang et al. 2004), borders clamped.
    let k: Vec<f32> = (-5i32..=5)
        .map(|i| (-(i * i) as f32 / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|x| x / s).collect();
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (j, kk) in k.iter().enumerate() {
                let xx = (x as i64 + j as i64 - 5).clamp(0, w as i64 - 1) as usize;
                a += kk * v[y * w + xx];
            }
            tmp[y * w + x] = a;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (j, kk) in k.iter().enumerate() {
                let yy = (y as i64 + j as i64 - 5).clamp(0, h as i64 - 1) as usize;
                a += kk * tmp[yy * w + x];
            }
            out[y * w + x] = a;
        }
    }
    out
}

/// Mean SSIM of the luma over the masked pixels (Gaussian window 11, σ 1.5, K1 0.01,
/// K2 0.03, L 255), the SSIM map computed on the whole image.
pub fn ssim_in(w: usize, h: usize, ours: &[[u8; 3]], truth: &[[u8; 3]], mask: &[bool]) -> f64 {
    let (x, y) = (gray(ours), gray(truth));
    let xx: Vec<f32> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f32> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f32> = x.iter().zip(&y).map(|(a, b)| a * b).collect();
    let (mx, my) = (gauss_blur(w, h, &x), gauss_blur(w, h, &y));
    let (sxx, syy, sxy) = (
        gauss_blur(w, h, &xx),
        gauss_blur(w, h, &yy),
        gauss_blur(w, h, &xy),
    );
    let c1 = (0.01f32 * 255.0).powi(2);
    let c2 = (0.03f32 * 255.0).powi(2);
    let map: Vec<f32> = (0..w * h)
        .map(|i| {
            let (a, b) = (mx[i], my[i]);
            let vx = sxx[i] - a * a;
            let vy = syy[i] - b * b;
            let cxy = sxy[i] - a * b;
            ((2.0 * a * b + c1) * (2.0 * cxy + c2)) / ((a * a + b * b + c1) * (vx + vy + c2))
        })
        .collect();
    mean_in(&map, mask)
}

/// Height RMSE and MAE (m) over masked pixels where both are finite.
pub fn height_errors(ours: &[f32], truth: &[f32], mask: &[bool]) -> (f64, f64, usize) {
    let (mut se, mut ae, mut n) = (0.0f64, 0.0f64, 0usize);
    for ((a, b), &m) in ours.iter().zip(truth).zip(mask) {
        if m && a.is_finite() && b.is_finite() {
            let d = *a as f64 - *b as f64;
            se += d * d;
            ae += d.abs();
            n += 1;
        }
    }
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    ((se / n as f64).sqrt(), ae / n as f64, n)
}

/// Figures against ground truth, inside the mask.
#[derive(Debug, Clone, Serialize)]
pub struct TruthMetrics {
    pub height_rmse_m: f64,
    pub height_mae_m: f64,
    pub color_psnr_db: f64,
    pub color_ssim: f64,
    /// Mean Sobel magnitude inside the mask, ours / truth.
    pub texture_ratio: f64,
}

/// The figures of one patch.
#[derive(Debug, Clone, Serialize)]
pub struct PatchMetrics {
    pub id: String,
    pub masked_pixels: usize,
    pub color_entropy_source: f64,
    pub color_entropy: f64,
    pub color_emd: f64,
    pub height_entropy_source: f64,
    pub height_entropy: f64,
    pub height_emd_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<TruthMetrics>,
}

/// Inputs of [`patch_metrics`]: one patch before and after, and optionally the truth.
#[derive(Debug)]
pub struct PatchData<'a> {
    pub w: usize,
    pub h: usize,
    pub src_rgb: &'a [[u8; 3]],
    pub out_rgb: &'a [[u8; 3]],
    pub src_h: &'a [f32],
    pub out_h: &'a [f32],
    pub mask: &'a [bool],
    pub truth: Option<(&'a [[u8; 3]], &'a [f32])>,
    /// Height range of the histograms (the scene's).
    pub lo: f64,
    pub hi: f64,
}

pub fn patch_metrics(id: &str, d: &PatchData) -> PatchMetrics {
    let masked = d.mask.iter().filter(|&&m| m).count();
    let truth = d.truth.filter(|_| masked > 0).map(|(trgb, th)| {
        let (rmse, mae, _) = height_errors(d.out_h, th, d.mask);
        TruthMetrics {
            height_rmse_m: rmse,
            height_mae_m: mae,
            color_psnr_db: psnr_in(d.out_rgb, trgb, d.mask),
            color_ssim: ssim_in(d.w, d.h, d.out_rgb, trgb, d.mask),
            texture_ratio: texture_ratio(d.w, d.h, d.out_rgb, trgb, d.mask),
        }
    });
    PatchMetrics {
        id: id.to_string(),
        masked_pixels: masked,
        color_entropy_source: color_entropy(d.src_rgb),
        color_entropy: color_entropy(d.out_rgb),
        color_emd: color_emd(d.out_rgb, d.src_rgb),
        height_entropy_source: height_entropy(d.src_h, d.lo, d.hi),
        height_entropy: height_entropy(d.out_h, d.lo, d.hi),
        height_emd_m: height_emd(d.out_h, d.src_h, d.lo, d.hi),
        truth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_on_known_cases() {
        // Two equally likely levels: 1 bit per channel.
        let img: Vec<[u8; 3]> = (0..100)
            .map(|i| [if i % 2 == 0 { 0 } else { 255 }; 3])
            .collect();
        assert!((color_entropy(&img) - 1.0).abs() < 1e-12);
        // Shifting every value by 10 levels costs 10.
        let a: Vec<[u8; 3]> = (0..50).map(|i| [i as u8; 3]).collect();
        let b: Vec<[u8; 3]> = (0..50).map(|i| [i as u8 + 10; 3]).collect();
        assert!((color_emd(&a, &b) - 10.0).abs() < 1e-9);
        let mask = vec![true; 50];
        let p = psnr_in(&a, &b, &mask);
        assert!((p - 10.0 * (255.0f64 * 255.0 / 100.0).log10()).abs() < 1e-9);
        // Heights: 1 m shift on a 256 m range is one bin, EMD 1 m.
        let ha: Vec<f32> = (0..64).map(|i| i as f32 + 0.5).collect();
        let hb: Vec<f32> = ha.iter().map(|v| v + 1.0).collect();
        assert!((height_emd(&ha, &hb, 0.0, 256.0) - 1.0).abs() < 1e-9);
        let (rmse, mae, n) = height_errors(&ha, &hb, &[true; 64]);
        assert!((rmse - 1.0).abs() < 1e-9 && (mae - 1.0).abs() < 1e-9 && n == 64);
        // SSIM of an image with itself is 1; a flat image has no texture.
        let (w, h) = (32, 32);
        let tex: Vec<[u8; 3]> = (0..w * h).map(|i| [((i * 37) % 251) as u8; 3]).collect();
        let m = vec![true; w * h];
        assert!((ssim_in(w, h, &tex, &tex, &m) - 1.0).abs() < 1e-4);
        let flat = vec![[128u8; 3]; w * h];
        assert!(texture_ratio(w, h, &flat, &tex, &m) < 1e-6);
    }
}
