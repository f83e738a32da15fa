//! Relighting cast shadows: the colour-only pixels of a mask (`deocclude::layers`) keep
//! their ground, only darker, so they are brightened back instead of synthesised.
//!
//! Per shadow region (an 8-connected component of colour-only pixels) and per surface (its
//! pixels' heights split at gaps of more than [`Params::surface_tol`]: quay top and water
//! under one vessel's shadow are two surfaces), the illumination ratio is estimated per
//! channel from lit and shadowed pixels of that surface across the shadow's boundary, in
//! the spirit of the paired regions of Guo, Dai & Hoiem (CVPR 2011): the lit partners are
//! the unmasked pixels within [`Params::band`] px of the region at the surface's height,
//! the shadowed ones the region's pixels beyond its penumbra; the gain is the ratio of
//! their per-channel medians in linear RGB. In linear light a shadow scales every
//! material by the same per-channel factor (the sky's share of the illumination), so the
//! medians of a mixed lit band and a mixed shadow of the same surface give that factor;
//! a material that lies only on one side (a white line entering the shadow) moves the
//! medians little. A shadowed pixel is then divided by `1 − α(1 − g)`, which keeps its
//! texture (the ground's own contrast, only scaled).
//!
//! **Penumbra.** α is not 1 everywhere: near the lit boundary the shadow fades in. Its
//! profile is measured, not assumed: the median over each 1-px band of distance from the
//! nearest lit pixel of `log(luminance / lit luminance) / log(g)`, made monotone from the
//! boundary inwards; α of a pixel is its band's value (1 past the last band). The
//! penumbra width (bands with 0.1 < α < 0.9) is reported.
//!
//! **Fallback.** A surface with fewer than [`Params::min_partners`] lit partners, and a
//! pixel whose signal is gone (every channel at or below [`Params::clip`] in sRGB, where
//! the ratio amplifies only noise), are not relit: they stay in the fill mask and are
//! inpainted like an occluder's footprint (their heights are still kept).
//!
//! Each patch is relit from its own pixels; a scene pixel takes its owner patch's value.
//! With the default 50 % overlap a patch sees at least half a patch around each pixel it
//! owns, so only a shadow longer than that can be estimated from different pixels in two
//! patches.

use deocclude::layers::MaskLayers;

/// Tuning of the estimate.
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// Lit partners lie within this distance (px) of the region.
    pub band: f32,
    /// Heights more than this apart (m) are different surfaces.
    pub surface_tol: f32,
    /// Fewest lit partners of a surface for a gain estimate.
    pub min_partners: usize,
    /// sRGB value at or below which a channel carries no signal.
    pub clip: u8,
    /// Distance bands (px) of the measured penumbra profile.
    pub profile_bands: usize,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            band: 10.0,
            surface_tol: 0.3,
            min_partners: 20,
            clip: 2,
            profile_bands: 10,
        }
    }
}

/// What relighting one patch did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stats {
    /// Shadow regions × surfaces estimated.
    pub surfaces: usize,
    /// Colour-only pixels relit.
    pub relit: usize,
    /// Colour-only pixels left to the fill (no lit partner, or clipped).
    pub fallback: usize,
    /// Per surface estimated: per-channel gain (shadow / lit, linear), penumbra width (px)
    /// and the number of pixels.
    pub gains: Vec<([f32; 3], f32, usize)>,
}

fn srgb_to_linear(v: u8) -> f32 {
    let c = v as f32 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(l: f32) -> u8 {
    let l = l.clamp(0.0, 1.0);
    let c = if l <= 0.003_130_8 {
        l * 12.92
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (c * 255.0).round().clamp(0.0, 255.0) as u8
}

fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

fn median(v: &mut [f32]) -> f32 {
    let n = v.len();
    let (_, m, _) = v.select_nth_unstable_by(n / 2, f32::total_cmp);
    *m
}

/// Two-pass 3-4 chamfer distance (px) from the pixels where `seed` holds, with the seed's
/// label carried along; `pass` says which pixels the distance may cross.
fn chamfer(
    w: usize,
    h: usize,
    seed: impl Fn(usize) -> Option<u32>,
    pass: impl Fn(usize) -> bool,
) -> (Vec<f32>, Vec<u32>) {
    const INF: u32 = u32::MAX / 2;
    let mut d = vec![INF; w * h];
    let mut lab = vec![u32::MAX; w * h];
    for i in 0..w * h {
        if let Some(l) = seed(i) {
            d[i] = 0;
            lab[i] = l;
        }
    }
    let relax = |d: &mut [u32], lab: &mut [u32], i: usize, j: usize, c: u32| {
        if d[j] + c < d[i] {
            d[i] = d[j] + c;
            lab[i] = lab[j];
        }
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if d[i] == 0 || !pass(i) {
                continue;
            }
            if x > 0 {
                relax(&mut d, &mut lab, i, i - 1, 3);
            }
            if y > 0 {
                relax(&mut d, &mut lab, i, i - w, 3);
                if x > 0 {
                    relax(&mut d, &mut lab, i, i - w - 1, 4);
                }
                if x + 1 < w {
                    relax(&mut d, &mut lab, i, i - w + 1, 4);
                }
            }
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            if d[i] == 0 || !pass(i) {
                continue;
            }
            if x + 1 < w {
                relax(&mut d, &mut lab, i, i + 1, 3);
            }
            if y + 1 < h {
                relax(&mut d, &mut lab, i, i + w, 3);
                if x + 1 < w {
                    relax(&mut d, &mut lab, i, i + w + 1, 4);
                }
                if x > 0 {
                    relax(&mut d, &mut lab, i, i + w - 1, 4);
                }
            }
        }
    }
    let df = d
        .iter()
        .map(|&v| {
            if v >= INF {
                f32::INFINITY
            } else {
                v as f32 / 3.0
            }
        })
        .collect();
    (df, lab)
}

/// 8-connected components of the colour-only pixels: label per pixel (u32::MAX
/// elsewhere) and the pixels of each.
fn components(w: usize, h: usize, colour: &[bool]) -> (Vec<u32>, Vec<Vec<u32>>) {
    let mut lab = vec![u32::MAX; w * h];
    let mut comps: Vec<Vec<u32>> = vec![];
    let mut stack = vec![];
    for s in 0..w * h {
        if !colour[s] || lab[s] != u32::MAX {
            continue;
        }
        let k = comps.len() as u32;
        let mut px = vec![];
        lab[s] = k;
        stack.push(s);
        while let Some(i) = stack.pop() {
            px.push(i as u32);
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if colour[j] && lab[j] == u32::MAX {
                        lab[j] = k;
                        stack.push(j);
                    }
                }
            }
        }
        comps.push(px);
    }
    (lab, comps)
}

/// Surfaces of one region: its heights split at gaps wider than `tol`, as `[lo, hi]`.
fn surfaces(heights: &mut [f32], tol: f32) -> Vec<[f32; 2]> {
    heights.sort_by(f32::total_cmp);
    let mut out: Vec<[f32; 2]> = vec![];
    for &h in heights.iter().filter(|h| h.is_finite()) {
        match out.last_mut() {
            Some(s) if h - s[1] <= tol => s[1] = h,
            _ => out.push([h, h]),
        }
    }
    out
}

/// The surface whose range (widened by `tol`) holds `h`, the nearest one.
fn surface_of(s: &[[f32; 2]], h: f32, tol: f32) -> Option<usize> {
    if !h.is_finite() {
        return None;
    }
    s.iter()
        .enumerate()
        .map(|(k, r)| (k, (r[0] - h).max(h - r[1]).max(0.0)))
        .filter(|&(_, d)| d <= tol)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

/// Relights the colour-only pixels of one `w × h` raster. Returns, per relit pixel, its
/// index and new colour; colour-only pixels not listed are left to the fill.
pub fn relight(
    w: usize,
    h: usize,
    rgb: &[[u8; 3]],
    height: &[f32],
    layers: &MaskLayers,
    p: &Params,
) -> (Vec<(u32, [u8; 3])>, Stats) {
    let roles = layers.raw();
    let colour: Vec<bool> = roles.iter().map(|&r| r == 1).collect();
    let mut stats = Stats::default();
    if !colour.iter().any(|&c| c) {
        return (vec![], stats);
    }
    let lut: Vec<f32> = (0..=255u8).map(srgb_to_linear).collect();
    let lin = |i: usize| rgb[i].map(|v| lut[v as usize]);
    let lit = |i: usize| roles[i] == 0 && height[i].is_finite();
    let (clab, comps) = components(w, h, &colour);
    // Distance of every colour-only pixel from the nearest lit one (through anything),
    // and of every lit pixel from the nearest region, with that region's label.
    let (d_lit, _) = chamfer(w, h, |i| lit(i).then_some(0), |_| true);
    let (d_reg, reg) = chamfer(w, h, |i| colour[i].then_some(clab[i]), |_| true);
    // Lit partners per region.
    let mut partners: Vec<Vec<u32>> = vec![vec![]; comps.len()];
    for i in 0..w * h {
        if lit(i) && d_reg[i] <= p.band && reg[i] != u32::MAX {
            partners[reg[i] as usize].push(i as u32);
        }
    }
    let mut out = vec![];
    for (k, px) in comps.iter().enumerate() {
        let mut hs: Vec<f32> = px.iter().map(|&i| height[i as usize]).collect();
        let surf = surfaces(&mut hs, p.surface_tol);
        let mut by_surf: Vec<(Vec<u32>, Vec<u32>)> = vec![(vec![], vec![]); surf.len()];
        for &i in px {
            match surface_of(&surf, height[i as usize], 0.0) {
                Some(s) => by_surf[s].0.push(i),
                None => stats.fallback += 1,
            }
        }
        for &q in &partners[k] {
            if let Some(s) = surface_of(&surf, height[q as usize], p.surface_tol) {
                by_surf[s].1.push(q);
            }
        }
        for (shadow, lits) in &by_surf {
            if shadow.is_empty() {
                continue;
            }
            match relight_surface(shadow, lits, &lin, &d_lit, p) {
                Some((gain, alpha, pen)) => {
                    stats.surfaces += 1;
                    stats.gains.push((gain, pen, shadow.len()));
                    for &i in shadow {
                        let i = i as usize;
                        if rgb[i].iter().all(|&v| v <= p.clip) {
                            stats.fallback += 1;
                            continue;
                        }
                        let a = alpha(d_lit[i]);
                        let c = lin(i);
                        let v = std::array::from_fn(|ch| {
                            linear_to_srgb(c[ch] / (1.0 - a * (1.0 - gain[ch])))
                        });
                        out.push((i as u32, v));
                        stats.relit += 1;
                    }
                }
                None => stats.fallback += shadow.len(),
            }
        }
    }
    out.sort_unstable_by_key(|e| e.0);
    (out, stats)
}

/// Per-channel gain, α as a function of the distance from the lit side, and the penumbra
/// width (px) of one region's surface; `None` without enough lit partners.
#[allow(clippy::type_complexity)]
fn relight_surface(
    shadow: &[u32],
    lits: &[u32],
    lin: &dyn Fn(usize) -> [f32; 3],
    d_lit: &[f32],
    p: &Params,
) -> Option<([f32; 3], Box<dyn Fn(f32) -> f32>, f32)> {
    if lits.len() < p.min_partners {
        return None;
    }
    let chan_median = |set: &mut dyn Iterator<Item = [f32; 3]>| -> [f32; 3] {
        let v: Vec<[f32; 3]> = set.collect();
        std::array::from_fn(|c| median(&mut v.iter().map(|x| x[c]).collect::<Vec<_>>()))
    };
    let lit_med = chan_median(&mut lits.iter().map(|&i| lin(i as usize)));
    let lit_lum = luminance(lit_med).max(1e-6);
    // First gain: the pixels beyond the first few bands, where the penumbra has ended.
    let dmin = shadow
        .iter()
        .map(|&i| d_lit[i as usize])
        .fold(f32::INFINITY, f32::min);
    let deep = move |depth: f32| {
        shadow
            .iter()
            .filter(move |&&i| d_lit[i as usize] >= depth)
            .map(move |&i| lin(i as usize))
    };
    let gain_from = |it: &mut dyn Iterator<Item = [f32; 3]>| -> Option<[f32; 3]> {
        let v: Vec<[f32; 3]> = it.collect();
        if v.is_empty() {
            return None;
        }
        let m = chan_median(&mut v.into_iter());
        Some(std::array::from_fn(|c| {
            (m[c] / lit_med[c].max(1e-6)).clamp(0.02, 1.0)
        }))
    };
    let g0 = gain_from(&mut deep(dmin + 3.0))
        .or_else(|| gain_from(&mut deep(dmin)))
        .unwrap_or([1.0; 3]);
    let lg = luminance(g0).max(1e-6).ln();
    if lg > -0.05 {
        // No darkening worth undoing.
        return Some(([1.0; 3], Box::new(|_| 0.0), 0.0));
    }
    // The measured profile: median raw α per 1-px band from the lit side.
    let nb = p.profile_bands;
    let base = dmin.floor();
    let mut bands: Vec<Vec<f32>> = vec![vec![]; nb];
    for &i in shadow {
        let b = (d_lit[i as usize] - base).floor() as usize;
        if b < nb {
            let l = luminance(lin(i as usize)).max(1e-6);
            bands[b].push(((l / lit_lum).ln() / lg).clamp(0.0, 1.0));
        }
    }
    let mut prof = vec![1.0f32; nb];
    for (b, v) in bands.iter_mut().enumerate() {
        if v.len() >= 8 {
            prof[b] = median(v);
        }
    }
    // Monotone from the boundary inwards: α never falls deeper into the shadow.
    let mut run = 0.0f32;
    for v in prof.iter_mut() {
        run = run.max(*v);
        *v = run;
    }
    // Past the point where the profile reaches (nearly) 1 it is 1: the umbra.
    if let Some(b) = prof.iter().position(|&a| a >= 0.9) {
        for v in &mut prof[b..] {
            *v = 1.0;
        }
    }
    let pen = prof.iter().filter(|&&a| a > 0.1 && a < 0.9).count() as f32;
    // The gain again from the umbra alone.
    let umbra = prof.iter().position(|&a| a >= 1.0).unwrap_or(nb) as f32 + base;
    let gain = gain_from(&mut deep(umbra)).unwrap_or(g0);
    let alpha = move |d: f32| {
        let b = (d - base).floor();
        if b < 0.0 {
            prof[0]
        } else if (b as usize) < nb {
            prof[b as usize]
        } else {
            1.0
        }
    };
    Some((gain, Box::new(alpha), pen))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};

    /// Textured ground, a shadow rectangle with a known per-channel gain (applied in
    /// linear light) and a penumbra ramp of `pen` px on its edges, the shadow layer a
    /// little larger than the shadow as a segmenter would give it, a 2 px geometry ring
    /// around it (the mask's dilation).
    fn scene(gain: [f32; 3], pen: f32) -> (usize, Vec<[u8; 3]>, Vec<[u8; 3]>, MaskLayers) {
        let n = 160usize;
        let (x0, x1, y0, y1) = (40.0f32, 120.0, 50.0, 110.0);
        let mut clean = vec![[0u8; 3]; n * n];
        let mut shaded = vec![[0u8; 3]; n * n];
        let mut mask = GrayImage::new(n as u32, n as u32);
        let mut sh = GrayImage::new(n as u32, n as u32);
        for y in 0..n {
            for x in 0..n {
                // Deterministic texture: two sine waves and a hash.
                let hsh = ((x * 73856093) ^ (y * 19349663)) % 97;
                let t = 0.5
                    + 0.15 * ((x as f32) * 0.7).sin()
                    + 0.1 * ((y as f32) * 0.45).cos()
                    + 0.1 * (hsh as f32 / 97.0 - 0.5);
                let base = [0.55 * t, 0.5 * t, 0.42 * t];
                let c: [u8; 3] = base.map(linear_to_srgb);
                clean[y * n + x] = c;
                // Distance inside the shadow rectangle (negative outside).
                let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
                let d = (fx - x0).min(x1 - fx).min(fy - y0).min(y1 - fy);
                let a = if pen <= 0.0 {
                    (d > 0.0) as u8 as f32
                } else {
                    (d / pen + 0.5).clamp(0.0, 1.0)
                };
                let lin = c.map(srgb_to_linear);
                shaded[y * n + x] =
                    std::array::from_fn(|k| linear_to_srgb(lin[k] * (1.0 - a * (1.0 - gain[k]))));
                let margin = pen * 0.5 + 2.0;
                if d > -margin {
                    sh.put_pixel(x as u32, y as u32, Luma([255]));
                }
                if d > -margin - 2.0 {
                    mask.put_pixel(x as u32, y as u32, Luma([255]));
                }
            }
        }
        let l = MaskLayers::new(&mask, Some((&sh, std::path::Path::new("s.png")))).unwrap();
        (n, clean, shaded, l)
    }

    fn psnr(a: &[[u8; 3]], b: &[[u8; 3]], sel: &[bool]) -> f64 {
        crate::metrics::psnr_in(a, b, sel)
    }

    #[test]
    fn recovers_a_known_gain_and_the_ground() {
        for (gain, pen) in [([0.20f32, 0.24, 0.32], 0.0f32), ([0.3, 0.35, 0.45], 6.0)] {
            let (n, clean, shaded, l) = scene(gain, pen);
            let h = vec![0.0f32; n * n];
            let (relit, st) = relight(n, n, &shaded, &h, &l, &Params::default());
            assert_eq!(st.surfaces, 1, "{st:?}");
            let (g, pw, _) = st.gains[0];
            for (a, b) in g.iter().zip(&gain) {
                let e = (a / b - 1.0).abs();
                assert!(e < 0.04, "gain {g:?} vs {gain:?} (pen {pen})");
            }
            assert_eq!(st.fallback, 0);
            assert_eq!(st.relit, l.colour_only_pixels());
            let mut out = shaded.clone();
            for &(i, c) in &relit {
                out[i as usize] = c;
            }
            let sel: Vec<bool> = l.raw().iter().map(|&r| r == 1).collect();
            let before = psnr(&shaded, &clean, &sel);
            let after = psnr(&out, &clean, &sel);
            let tr = crate::metrics::texture_ratio(n, n, &out, &clean, &sel);
            eprintln!(
                "gain {g:?} (true {gain:?}), penumbra {pw} px (true {pen}), PSNR {before:.1} → {after:.1} dB, texture ratio {tr:.3}"
            );
            assert!(after > 30.0, "PSNR {after}");
            assert!((0.9..1.1).contains(&tr), "texture ratio {tr}");
            if pen > 0.0 {
                assert!(pw >= 2.0, "penumbra {pw} px for {pen}");
            }
        }
    }

    #[test]
    fn two_surfaces_get_their_own_gain_and_clipped_pixels_fall_back() {
        let (n, _, mut shaded, l) = scene([0.25, 0.3, 0.4], 0.0);
        // The right half is 3 m higher and more shaded (another surface).
        let h: Vec<f32> = (0..n * n)
            .map(|i| if i % n >= 80 { 3.0 } else { 0.0 })
            .collect();
        for i in 0..n * n {
            if i % n >= 80 && l.raw()[i] == 1 {
                let (x, y) = (i % n, i / n);
                if (52..108).contains(&y) && (82..118).contains(&x) {
                    shaded[i] = shaded[i].map(|v| (v as f32 * 0.6) as u8);
                }
            }
        }
        shaded[80 * n + 60] = [1, 0, 2];
        let (_, st) = relight(n, n, &shaded, &h, &l, &Params::default());
        assert_eq!(st.surfaces, 2, "{st:?}");
        assert!(st.gains[0].0[1] > st.gains[1].0[1] * 1.2, "{st:?}");
        assert_eq!(st.fallback, 1);
    }

    #[test]
    fn a_shadow_without_lit_partners_is_left_to_the_fill() {
        let n = 20usize;
        let mut m = GrayImage::new(n as u32, n as u32);
        let s = GrayImage::from_pixel(n as u32, n as u32, Luma([255]));
        for p in m.pixels_mut() {
            p.0[0] = 255;
        }
        let l = MaskLayers::new(&m, Some((&s, std::path::Path::new("s.png")))).unwrap();
        let (r, st) = relight(
            n,
            n,
            &vec![[50; 3]; n * n],
            &vec![0.0; n * n],
            &l,
            &Params::default(),
        );
        assert!(r.is_empty());
        assert_eq!(st.fallback, n * n);
    }
}
