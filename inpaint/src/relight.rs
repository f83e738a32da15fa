//! Relighting cast shadows: the colour-only pixels of a mask (`deocclude::layers`) keep
//! their ground, only darker, so they are brightened back instead of synthesised.
//!
//! Per shadow region (an 8-connected component of colour-only pixels) and per surface (its
//! pixels' heights split at gaps of more than [`Params::surface_tol`]: quay top and water
//! under one vessel's shadow are two surfaces), the illumination ratio is estimated per
//! channel from lit and shadowed pixels of that surface across the shadow's boundary, in
//! the spirit of the paired regions of Guo, Dai & Hoiem (CVPR 2011): each shadowed pixel
//! of the umbra is paired with its nearest lit pixel of the same surface (the unmasked
//! pixels within [`Params::band`] px of the region are the region's lit partners), and the
//! gain is the per-channel median of the pairs' ratios (3×3 means) in linear RGB. In linear
//! light a shadow scales every material by the same per-channel factor (the sky's share
//! of the illumination); a pair a few pixels apart lies on one material, so a material
//! that lies only on one side (a white line entering the shadow) moves the median little.
//! A shadowed pixel is then divided by `1 − α(1 − g)`, which keeps its texture (the
//! ground's own contrast, only scaled).
//!
//! **Penumbra.** α is not 1 everywhere: near the lit boundary the shadow fades in. Its
//! profile is measured, not assumed: the median over each 1-px band of distance from the
//! nearest lit pixel of `(1 − luminance / lit luminance) / (1 − g)` (the α the relighting
//! below undoes, in linear light), made monotone from the boundary inwards; α of a pixel is
//! its band's value (1 past the last band). The penumbra width (bands with 0.1 < α < 0.9)
//! is reported.
//!
//! **Borrowing and fallback.** A surface with fewer than [`Params::min_partners`] lit
//! partners borrows the best-supported estimate of its region, else of its patch (the
//! gain belongs to the light, not the material). Only where the patch has no estimate at
//! all, and where a pixel's signal is gone (every channel at or below [`Params::clip`] in
//! sRGB, where the ratio amplifies only noise), are colour-only pixels not relit: they stay
//! in the fill mask and are inpainted like an occluder's footprint (their heights are still
//! kept). The layer's lit ring (it reached past the shadow's edge) is left as it is: the
//! pixels reached from the lit side without a step of a shadow's depth ([`lit_ring`]); a
//! white line inside the shadow, as bright as the lit asphalt, is not reached and is
//! relit. A partner that itself lies in a shadow the layer missed is no reference
//! (`alpha_at`).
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
    /// Colour-only pixels left to the fill (no estimate in the patch, or clipped).
    pub fallback: usize,
    /// Colour-only pixels relit with another surface's estimate (no lit partner of their own).
    pub borrowed: usize,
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

/// 8-connected components of the colour-only pixels (the fill's own labelling,
/// [`crate::holes::components`]): label per pixel (u32::MAX elsewhere) and the pixels of
/// each, in scan order.
fn components(w: usize, h: usize, colour: &[bool]) -> (Vec<u32>, Vec<Vec<u32>>) {
    let mut lab = vec![u32::MAX; w * h];
    let comps: Vec<Vec<u32>> = crate::holes::components(w, h, colour)
        .into_iter()
        .enumerate()
        .map(|(k, c)| {
            for &i in &c.pixels {
                lab[i] = k as u32;
            }
            c.pixels.into_iter().map(|i| i as u32).collect()
        })
        .collect();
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

/// One surface's estimate: the gain and the penumbra profile.
#[derive(Debug, Clone)]
struct Estimate {
    /// Per-channel gain (shadow / lit, linear).
    gain: [f32; 3],
    /// α per 1-px band of distance from the lit side, from the first shadowed band on.
    prof: Vec<f32>,
    /// Penumbra width (px): bands with 0.1 < α < 0.9.
    pen: f32,
    /// Same-surface pairs the gain came from (how much to trust it as a donor).
    support: usize,
    /// Median luminance (linear) of the surface's lit partners.
    lit_lum: f32,
}

impl Estimate {
    /// α at distance `d` from the lit side, for a surface whose shadow starts at `base`.
    fn alpha(&self, d: f32, base: f32) -> f32 {
        let b = (d - base).floor();
        if b < 0.0 {
            self.prof.first().copied().unwrap_or(1.0)
        } else {
            self.prof.get(b as usize).copied().unwrap_or(1.0)
        }
    }
}

/// What the estimate of a surface reads: the patch's linear colour, heights, and per pixel
/// the distance from (and index of) the nearest lit pixel.
struct Ctx<'a> {
    w: usize,
    h: usize,
    lin: Vec<[f32; 3]>,
    height: &'a [f32],
    roles: &'a [u8],
    d_lit: Vec<f32>,
    near_lit: Vec<u32>,
    /// Per pixel the distance from (and region of) the nearest colour-only pixel.
    d_colour: Vec<f32>,
    near_region: Vec<u32>,
    /// The patch's dominant log pair ratio (see [`dominant_log_ratio`]), if any.
    mode: Option<[f32; 3]>,
}

impl Ctx<'_> {
    /// Log of the per-channel ratio of shadowed pixel `i` to its same-surface lit partner.
    fn log_ratio(&self, i: usize, tol: f32) -> Option<[f32; 3]> {
        let q = self.partner(i, tol)?;
        let (s, l) = (self.local(i), self.local(q));
        Some(std::array::from_fn(|c| {
            (s[c].max(1e-5) / l[c].max(1e-5)).ln()
        }))
    }

    /// The pixels of the `(2r + 1)²` window around `i` that lie inside the raster.
    fn window(&self, i: usize, r: i64) -> impl Iterator<Item = usize> + '_ {
        let (x, y) = ((i % self.w) as i64, (i / self.w) as i64);
        let (w, h) = (self.w as i64, self.h as i64);
        (y - r..=y + r)
            .filter(move |&ny| ny >= 0 && ny < h)
            .flat_map(move |ny| {
                (x - r..=x + r)
                    .filter(move |&nx| nx >= 0 && nx < w)
                    .map(move |nx| (ny * w + nx) as usize)
            })
    }

    /// Mean linear colour of the 3×3 neighbours of `i` that share its role: one pixel's
    /// ratio is noise, a 3×3 ratio is the illumination.
    fn local(&self, i: usize) -> [f32; 3] {
        let mut acc = [0.0f32; 3];
        let mut n = 0.0f32;
        for j in self
            .window(i, 1)
            .filter(|&j| self.roles[j] == self.roles[i])
        {
            for (a, v) in acc.iter_mut().zip(self.lin[j]) {
                *a += v;
            }
            n += 1.0;
        }
        acc.map(|v| v / n.max(1.0))
    }

    /// Median luminance of the lit pixels within [`REF_RADIUS`] of lit pixel `q` on its
    /// surface (heights within `tol`), at least [`REF_GAP`] px from the colour-only pixels
    /// where there are such: the layer's edge may lie inside the shadow's penumbra, and a
    /// half-shadowed reference makes a half-shadowed pixel look lit.
    fn lit_reference(&self, q: usize, tol: f32) -> Option<f32> {
        let lit: Vec<usize> = self
            .window(q, REF_RADIUS)
            .filter(|&j| self.roles[j] == 0 && (self.height[j] - self.height[q]).abs() <= tol)
            .collect();
        let far: Vec<usize> = lit
            .iter()
            .copied()
            .filter(|&j| self.d_colour[j] >= REF_GAP)
            .collect();
        let mut v: Vec<f32> = if far.is_empty() { lit } else { far }
            .into_iter()
            .map(|j| luminance(self.lin[j]))
            .collect();
        (!v.is_empty()).then(|| median(&mut v).max(1e-6))
    }

    /// The nearest lit pixel of shadowed pixel `i` when it lies on the same surface.
    fn partner(&self, i: usize, tol: f32) -> Option<usize> {
        let q = self.near_lit[i];
        if q == u32::MAX {
            return None;
        }
        let q = q as usize;
        ((self.height[q] - self.height[i]).abs() <= tol).then_some(q)
    }
}

/// What relighting reads of one raster: the context, the colour-only pixels, their region
/// labels and regions; `None` without colour-only pixels.
#[allow(clippy::type_complexity)]
fn context<'a>(
    w: usize,
    h: usize,
    rgb: &[[u8; 3]],
    height: &'a [f32],
    layers: &'a MaskLayers,
) -> Option<(Ctx<'a>, Vec<bool>, Vec<u32>, Vec<Vec<u32>>)> {
    let roles = layers.raw();
    let colour: Vec<bool> = roles.iter().map(|&r| r == 1).collect();
    if !colour.iter().any(|&c| c) {
        return None;
    }
    let lut: Vec<f32> = (0..=255u8).map(srgb_to_linear).collect();
    let lit = |i: usize| roles[i] == 0 && height[i].is_finite();
    let (clab, comps) = components(w, h, &colour);
    // Distance of every pixel from the nearest lit one (through anything), with that lit
    // pixel's index.
    let (d_lit, near_lit) = chamfer(w, h, |i| lit(i).then_some(i as u32), |_| true);
    let (d_colour, near_region) = chamfer(w, h, |i| colour[i].then_some(clab[i]), |_| true);
    let ctx = Ctx {
        w,
        h,
        lin: rgb.iter().map(|c| c.map(|v| lut[v as usize])).collect(),
        height,
        roles,
        d_lit,
        near_lit,
        d_colour,
        near_region,
        mode: None,
    };
    Some((ctx, colour, clab, comps))
}

/// The umbra's same-surface pair log ratios of one raster (subsampled to at most a few
/// thousand), for the scene-wide dominant ratio ([`scene_prior`]).
pub fn pair_log_ratios(
    w: usize,
    h: usize,
    rgb: &[[u8; 3]],
    height: &[f32],
    layers: &MaskLayers,
    p: &Params,
) -> Vec<[f32; 3]> {
    let Some((ctx, _, _, comps)) = context(w, h, rgb, height, layers) else {
        return vec![];
    };
    let all = umbra_log_ratios(&ctx, &comps, p);
    let stride = all.len().div_ceil(2000).max(1);
    all.into_iter().step_by(stride).collect()
}

/// The dominant pair log ratio over every raster's [`pair_log_ratios`]: the prior each
/// patch's relighting starts from. One patch may see a shadow only beside another material
/// (a container yard's shadow against a grass verge), where its own pairs would all be
/// mixed; the scene's pairs are mostly of one material each.
pub fn scene_prior(samples: &[[f32; 3]], p: &Params) -> Option<[f32; 3]> {
    if samples.len() < p.min_partners {
        return None;
    }
    mode_of(samples).map(|m| m.0)
}

/// Relights the colour-only pixels of one `w × h` raster. Returns, per relit pixel, its
/// index and new colour; colour-only pixels not listed are left to the fill.
///
/// A surface without enough lit partners of its own (a strip of water between a quay and
/// a hull, whose lit water lies in another patch) borrows the estimate of the best-supported
/// surface of the same shadow region, else of the patch: a cast shadow takes away the same
/// share of the sun from every horizontal surface under one sky, whatever its material, so
/// the gain is the light's, not the ground's. Only a patch with no estimate at all, and
/// clipped pixels, are left to the fill.
pub fn relight(
    w: usize,
    h: usize,
    rgb: &[[u8; 3]],
    height: &[f32],
    layers: &MaskLayers,
    prior: Option<[f32; 3]>,
    p: &Params,
) -> (Vec<(u32, [u8; 3])>, Stats) {
    let roles = layers.raw();
    let mut stats = Stats::default();
    let Some((mut ctx, _, _, comps)) = context(w, h, rgb, height, layers) else {
        return (vec![], stats);
    };
    ctx.mode = prior.or_else(|| dominant_log_ratio(&ctx, &comps, p));
    let lit = |i: usize| roles[i] == 0 && height[i].is_finite();
    // Lit partners per region.
    let mut partners: Vec<Vec<u32>> = vec![vec![]; comps.len()];
    for i in 0..w * h {
        let reg = ctx.near_region[i];
        if lit(i) && ctx.d_colour[i] <= p.band && reg != u32::MAX {
            partners[reg as usize].push(i as u32);
        }
    }
    // Every region's surfaces with their own estimate, where they have one.
    let mut work: Vec<Vec<(Vec<u32>, Option<Estimate>)>> = vec![];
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
        work.push(
            by_surf
                .into_iter()
                .filter(|(shadow, _)| !shadow.is_empty())
                .map(|(shadow, lits)| {
                    let e = estimate(&shadow, &lits, &ctx, p);
                    (shadow, e)
                })
                .collect(),
        );
    }
    let best = |it: &mut dyn Iterator<Item = &Estimate>| -> Option<Estimate> {
        it.max_by_key(|e| e.support).cloned()
    };
    // The patch's donor; without any estimate in the patch, the scene's prior gain (no
    // measured penumbra: α 1).
    let patch_donor = best(&mut work.iter().flatten().filter_map(|(_, e)| e.as_ref())).or(prior
        .map(|m| Estimate {
            gain: m.map(|v| v.exp().clamp(0.02, 1.0)),
            prof: vec![1.0; p.profile_bands],
            pen: 0.0,
            support: 0,
            // No lit reference: every partner counts.
            lit_lum: 0.0,
        }));
    // Each colour-only pixel's estimate and its surface's first shadowed band.
    let region_donors: Vec<Option<Estimate>> = work
        .iter()
        .map(|region| best(&mut region.iter().filter_map(|(_, e)| e.as_ref())))
        .collect();
    let mut assigned: Vec<(usize, &Estimate, f32)> = vec![];
    for (region, region_donor) in work.iter().zip(&region_donors) {
        for (shadow, own) in region {
            let Some(e) = own
                .as_ref()
                .or(region_donor.as_ref())
                .or(patch_donor.as_ref())
            else {
                stats.fallback += shadow.len();
                continue;
            };
            if own.is_some() {
                stats.surfaces += 1;
                stats.gains.push((e.gain, e.pen, shadow.len()));
            } else {
                stats.borrowed += shadow.len();
            }
            let base = shadow
                .iter()
                .map(|&i| ctx.d_lit[i as usize])
                .fold(f32::INFINITY, f32::min)
                .floor();
            for &i in shadow {
                let i = i as usize;
                if rgb[i].iter().all(|&v| v <= p.clip) {
                    stats.fallback += 1;
                    continue;
                }
                assigned.push((i, e, base));
            }
        }
    }
    let ring = lit_ring(&ctx, &assigned, p);
    let mut out = Vec::with_capacity(assigned.len());
    for &(i, e, base) in &assigned {
        let a = if ring[i] {
            0.0
        } else {
            alpha_at(&ctx, i, e, base, p)
        };
        let c = ctx.lin[i];
        let v = std::array::from_fn(|ch| linear_to_srgb(c[ch] / (1.0 - a * (1.0 - e.gain[ch]))));
        out.push((i as u32, v));
        stats.relit += 1;
    }
    out.sort_unstable_by_key(|e| e.0);
    (out, stats)
}

/// α of shadowed pixel `i` (not in the lit ring): the surface's profile, except within the
/// profile's reach of a hard edge, where a pixel as dark against the lit ground around its
/// partner as [`PARTIAL_OWN`] takes its own α where the profile says "mostly lit": where
/// most of a region's first bands are lit ring, the profile alone leaves a stretch of edge
/// that is shadow dark (a layer's edge inside the penumbra).
///
/// The reference is the median luminance of the lit same-surface pixels within
/// [`REF_RADIUS`] of the partner, [`REF_GAP`] px off the layer where it can: one partner
/// pixel may be a white line beside dark asphalt, which would make lit asphalt look
/// shadowed. A reference as dark against its surface's lit pixels as a shadow is dark is
/// no reference (it lies in a shadow the layer missed): then the profile. (A per-pixel α
/// everywhere was tried: on textured ground a partner a few pixels off is another spot of
/// the texture, and the noise cost 12 dB on the unit scene; the decision lit / shadowed is
/// more robust than the value.)
fn alpha_at(ctx: &Ctx<'_>, i: usize, e: &Estimate, base: f32, p: &Params) -> f32 {
    let a = e.alpha(ctx.d_lit[i], base);
    if ctx.d_lit[i] - base >= e.prof.len() as f32 {
        return a;
    }
    let lg = luminance(e.gain).max(1e-6).ln();
    if lg > -0.05 {
        return a;
    }
    let Some(q) = ctx.partner(i, p.surface_tol) else {
        return a;
    };
    let Some(lr) = ctx.lit_reference(q, p.surface_tol) else {
        return a;
    };
    let dark = |l: f32, reference: f32| (l / reference).ln() < 0.5 * lg;
    if e.lit_lum > 0.0 && dark(lr, e.lit_lum) {
        return a;
    }
    // A pixel of a hard edge (a step profile) that the profile calls mostly lit but that is
    // partly shadowed (the layer's edge cuts the penumbra) takes its own α.
    let own = linear_alpha(luminance(ctx.lin[i]), lr, e.gain);
    if e.pen <= STEP_PENUMBRA && a < 0.5 && own >= PARTIAL_OWN {
        own
    } else {
        a
    }
}

/// The colour-only pixels that are lit: those reached from the lit side through pixels as
/// bright as their neighbour on the way and as the lit ground around their partner (no
/// step of a shadow's depth on the way), within the profile's reach. The layer reaches
/// past a shadow's edge (segment's dilation), and that ring must not be brightened; a
/// bright material inside the shadow (a white line in a car's shadow, as bright as the lit
/// asphalt beside it) is not reached, because where it enters the shadow it drops by the
/// shadow's depth.
fn lit_ring(ctx: &Ctx<'_>, assigned: &[(usize, &Estimate, f32)], p: &Params) -> Vec<bool> {
    let n = ctx.w * ctx.h;
    let mut ring = vec![false; n];
    // Per candidate pixel: the least ratio to its neighbour and to its lit reference.
    let mut floor = vec![f32::NAN; n];
    for &(i, e, base) in assigned {
        let g = luminance(e.gain);
        if g > 0.95 || ctx.d_lit[i] - base >= e.prof.len() as f32 {
            continue;
        }
        let Some(q) = ctx.partner(i, p.surface_tol) else {
            continue;
        };
        let Some(lr) = ctx.lit_reference(q, p.surface_tol) else {
            continue;
        };
        let min_ratio = g.powf(RING_DEPTH);
        if e.lit_lum > 0.0 && lr < e.lit_lum * min_ratio {
            // The reference lies in a shadow the layer missed.
            continue;
        }
        if luminance(ctx.lin[i]) >= min_ratio * lr {
            floor[i] = min_ratio;
        }
    }
    // Seeds: the lit pixels beside candidates, and the candidates of each surface's first
    // band (the layer's outermost pixels, which a geometry ring may part from the lit
    // ones: the mask's dilation around the shadow). The walk goes at most RING_STEPS
    // from a seed: shadowed white paint is as bright as lit asphalt, and a line entering
    // the shadow beside the ring would otherwise carry the ring along its whole length.
    let mut steps = vec![u8::MAX; n];
    let mut queue: std::collections::VecDeque<usize> = (0..n)
        .filter(|&j| ctx.roles[j] == 0 && ctx.height[j].is_finite())
        .filter(|&j| ctx.window(j, 1).any(|i| !floor[i].is_nan()))
        .collect();
    for &j in &queue {
        steps[j] = 0;
    }
    for &(i, _, base) in assigned {
        if !floor[i].is_nan() && ctx.d_lit[i] - base < 1.0 {
            ring[i] = true;
            steps[i] = 1;
            queue.push_back(i);
        }
    }
    while let Some(j) = queue.pop_front() {
        if steps[j] >= RING_STEPS {
            continue;
        }
        let lj = luminance(ctx.lin[j]);
        for i in ctx.window(j, 1) {
            if ring[i] || floor[i].is_nan() {
                continue;
            }
            if luminance(ctx.lin[i]) >= floor[i] * lj {
                ring[i] = true;
                steps[i] = steps[j] + 1;
                queue.push_back(i);
            }
        }
    }
    ring
}

/// Widest lit ring (px) a layer may have past a shadow's edge: segment's layer reaches one
/// pixel past the shadow it found, and its shadow may reach a pixel or two past the true one.
const RING_STEPS: u8 = 3;

/// A lit-ring pixel is at least `gain^RING_DEPTH` as bright as its neighbour towards the
/// lit side and as its lit reference: a quarter of the shadow's depth (in log), which
/// lit texture stays within and a pixel more than about 40 % in shadow does not.
const RING_DEPTH: f32 = 0.25;

/// Own α (linear) from which a pixel beside a hard edge that the profile calls mostly lit
/// counts as partly shadowed. Lower, dark spots of lit texture in the layer's ring pass for
/// shadow and are brightened: 0.4 cost the unit scene's hard edge 7.5 dB (42.8 → 35.3) and
/// the quality port's vehicles 1.7 dB, whose fills copy the relit ring.
const PARTIAL_OWN: f32 = 0.8;

/// α of a pixel of luminance `l` whose lit reference is `reference`, under `gain`: the
/// share of the shadow the relighting `c / (1 − α(1 − g))` undoes, solved for α on the
/// luminance (linear light).
fn linear_alpha(l: f32, reference: f32, gain: [f32; 3]) -> f32 {
    let g = luminance(gain).min(0.999);
    ((1.0 - l / reference.max(1e-6)) / (1.0 - g)).clamp(0.0, 1.0)
}

/// Widest measured penumbra (px) whose profile is a step (lit ring, then umbra), where a
/// pixel may take its own α: a soft penumbra's profile is the better value.
const STEP_PENUMBRA: f32 = 2.0;

/// Radius (px) of the lit neighbourhood whose median is a pixel's lit reference.
const REF_RADIUS: i64 = 3;

/// Distance (px) from the colour-only pixels of the lit pixels a reference prefers: past
/// the penumbra a layer's edge can cut through.
const REF_GAP: f32 = 2.0;

/// Pair log ratios farther than this (Euclidean, natural log per channel) from the
/// patch's dominant one are pairs of two materials.
const MODE_RADIUS: f32 = 0.25;

/// Largest difference in tint (log ratio less its channel mean) between a surface's mode
/// and the prior that is still the same light.
const CHROMA_TOL: f32 = 0.2;

/// Distance between two log ratios once their strength (channel mean) is taken out.
fn chroma_dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let (ma, mb) = (a.iter().sum::<f32>() / 3.0, b.iter().sum::<f32>() / 3.0);
    (0..3)
        .map(|c| ((a[c] - ma) - (b[c] - mb)).powi(2))
        .sum::<f32>()
        .sqrt()
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (0..3).map(|c| (a[c] - b[c]).powi(2)).sum()
}

/// The dominant per-channel log ratio of shadowed to lit over the patch's same-surface
/// pairs in the umbra (at least 4 px deeper than each region's first shadowed pixel).
///
/// A pair across a material boundary (shadowed concrete beside lit grass, at one height)
/// gives the two materials' ratio times the gain; pairs on one material all give the gain
/// itself, whatever the material, since under one sun and sky a shadow takes the same share
/// of light from every horizontal surface. So the pairs of one material, and of all the
/// other materials too, pile up at one point while the mixed pairs scatter: that point is
/// the mode, found by mean shift from a spread of starts, and pairs far from it are left
/// out of every surface's estimate.
fn dominant_log_ratio(ctx: &Ctx<'_>, comps: &[Vec<u32>], p: &Params) -> Option<[f32; 3]> {
    scene_prior(&umbra_log_ratios(ctx, comps, p), p)
}

/// Same-surface pair log ratios of the umbra: pixels at least 8 px deeper than their
/// region's first shadowed pixel (past any penumbra and the layer's reach over the edge).
fn umbra_log_ratios(ctx: &Ctx<'_>, comps: &[Vec<u32>], p: &Params) -> Vec<[f32; 3]> {
    let mut all: Vec<[f32; 3]> = vec![];
    for px in comps {
        let dmin = px
            .iter()
            .map(|&i| ctx.d_lit[i as usize])
            .fold(f32::INFINITY, f32::min);
        all.extend(
            px.iter()
                .map(|&i| i as usize)
                .filter(|&i| ctx.d_lit[i] >= dmin + 8.0)
                .filter_map(|i| ctx.log_ratio(i, p.surface_tol)),
        );
    }
    all
}

/// Mean shift (flat kernel of [`MODE_RADIUS`]) from `start`: the mode it climbs to and the
/// points within reach of it; `None` when no point lies within reach of `start`.
fn mean_shift(pts: &[[f32; 3]], start: [f32; 3]) -> Option<([f32; 3], usize)> {
    let r2 = MODE_RADIUS * MODE_RADIUS;
    let mut m = start;
    let mut n = 0usize;
    for _ in 0..30 {
        let (mut acc, mut k) = ([0.0f32; 3], 0usize);
        for q in pts.iter().filter(|q| dist2(q, &m) <= r2) {
            for (a, v) in acc.iter_mut().zip(q) {
                *a += v;
            }
            k += 1;
        }
        if k == 0 {
            return None;
        }
        let next = acc.map(|v| v / k as f32);
        let moved = dist2(&next, &m);
        (m, n) = (next, k);
        if moved < 1e-6 {
            break;
        }
    }
    Some((m, n))
}

/// The best-supported mode of `pts`, from a spread of starts (a deterministic subsample
/// bounds the cost on a large shadow).
fn mode_of(pts: &[[f32; 3]]) -> Option<([f32; 3], usize)> {
    let stride = pts.len().div_ceil(4000).max(1);
    let pts: Vec<[f32; 3]> = pts.iter().copied().step_by(stride).collect();
    let mut best: Option<([f32; 3], usize)> = None;
    for &s in pts.iter().step_by(pts.len().div_ceil(24).max(1)) {
        if let Some((m, n)) = mean_shift(&pts, s)
            && best.is_none_or(|b| n > b.1)
        {
            best = Some((m, n));
        }
    }
    best.map(|(m, n)| (m, n * stride))
}

/// Per-channel gain and penumbra profile of one region's surface; `None` without enough
/// lit partners.
///
/// The gain is the median, per channel, of the ratios of same-surface pairs across the
/// shadow's boundary: each shadowed pixel of the umbra with its nearest lit pixel (3×3
/// means of each). A pair lies a few pixels apart, mostly on one material, so a mixed
/// boundary (a white line entering the shadow, a dark patch on the lit side) moves the
/// median little, where the ratio of the two sides' medians follows whichever material
/// dominates each side. With too few pairs the ratio of the medians is used.
fn estimate(shadow: &[u32], lits: &[u32], ctx: &Ctx<'_>, p: &Params) -> Option<Estimate> {
    if lits.len() < p.min_partners {
        return None;
    }
    let chan_median = |v: &[[f32; 3]]| -> [f32; 3] {
        std::array::from_fn(|c| median(&mut v.iter().map(|x| x[c]).collect::<Vec<_>>()))
    };
    let lit_med = chan_median(
        &lits
            .iter()
            .map(|&i| ctx.lin[i as usize])
            .collect::<Vec<_>>(),
    );
    let dmin = shadow
        .iter()
        .map(|&i| ctx.d_lit[i as usize])
        .fold(f32::INFINITY, f32::min);
    // Gain from the pixels at least `depth` from the lit side: pairs if enough, else medians.
    let gain_from = |depth: f32| -> Option<([f32; 3], usize)> {
        let deep: Vec<usize> = shadow
            .iter()
            .map(|&i| i as usize)
            .filter(|&i| ctx.d_lit[i] >= depth)
            .collect();
        if deep.is_empty() {
            return None;
        }
        // This surface's own mode: the one climbed from the patch's where that holds at
        // least half the support of the surface's best (so a region beside another
        // material keeps the patch's kind of pair), else its best-supported one (a
        // surface lit differently, e.g. a slope).
        let logs: Vec<[f32; 3]> = deep
            .iter()
            .filter_map(|&i| ctx.log_ratio(i, p.surface_tol))
            .collect();
        let best = mode_of(&logs);
        let own = match (ctx.mode.and_then(|m| mean_shift(&logs, m)), best) {
            (Some(a), Some(b)) if 2 * a.1 >= b.1 => Some(a.0),
            (a, b) => b.or(a).map(|m| m.0),
        };
        // A mode whose colour differs from the prior's is a mode of mixed pairs (shadowed
        // concrete over lit grass turns the gain green): the light under one sky changes
        // the gain's strength from surface to surface, not its tint. Then the prior.
        let own = match (own, ctx.mode) {
            (Some(o), Some(m)) if chroma_dist(&o, &m) > CHROMA_TOL => Some(m),
            (o, m) => o.or(m),
        };
        let r2 = MODE_RADIUS * MODE_RADIUS;
        let ratios: Vec<[f32; 3]> = logs
            .iter()
            .filter(|r| own.is_none_or(|m| dist2(r, &m) <= r2))
            .map(|r| r.map(f32::exp))
            .collect();
        let g = if ratios.len() >= p.min_partners {
            chan_median(&ratios)
        } else if let Some(m) = ctx.mode {
            m.map(f32::exp)
        } else {
            let m = chan_median(&deep.iter().map(|&i| ctx.lin[i]).collect::<Vec<_>>());
            std::array::from_fn(|c| m[c] / lit_med[c].max(1e-6))
        };
        Some((g.map(|v| v.clamp(0.02, 1.0)), ratios.len().max(lits.len())))
    };
    let (g0, _) = gain_from(dmin + 3.0)
        .or_else(|| gain_from(dmin))
        .unwrap_or(([1.0; 3], 0));
    let lg = luminance(g0).max(1e-6).ln();
    if lg > -0.05 {
        // No darkening worth undoing.
        return Some(Estimate {
            gain: [1.0; 3],
            prof: vec![0.0; p.profile_bands],
            pen: 0.0,
            support: lits.len(),
            lit_lum: luminance(lit_med),
        });
    }
    // The measured profile: median raw α per 1-px band from the lit side, each pixel
    // against its own lit partner where it has one on this surface.
    let lit_lum = luminance(lit_med).max(1e-6);
    let nb = p.profile_bands;
    let base = dmin.floor();
    let mut bands: Vec<Vec<f32>> = vec![vec![]; nb];
    for &i in shadow {
        let i = i as usize;
        let b = (ctx.d_lit[i] - base).floor() as usize;
        if b < nb {
            // The pixel itself: a 3×3 mean would blur the profile across a hard edge.
            let l = luminance(ctx.lin[i]).max(1e-6);
            let ref_l = ctx
                .partner(i, p.surface_tol)
                .map(|q| luminance(ctx.local(q)).max(1e-6))
                .unwrap_or(lit_lum);
            bands[b].push(linear_alpha(l, ref_l, g0));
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
    let (gain, support) = gain_from(umbra).unwrap_or((g0, lits.len()));
    Some(Estimate {
        gain,
        prof,
        pen,
        support,
        lit_lum,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};

    /// The unit scenes' lit ground at pixel `(x, y)`: deterministic texture, two sine
    /// waves and a hash.
    fn ground(x: usize, y: usize) -> [u8; 3] {
        let hsh = ((x * 73856093) ^ (y * 19349663)) % 97;
        let t = 0.5
            + 0.15 * ((x as f32) * 0.7).sin()
            + 0.1 * ((y as f32) * 0.45).cos()
            + 0.1 * (hsh as f32 / 97.0 - 0.5);
        [0.55 * t, 0.5 * t, 0.42 * t].map(linear_to_srgb)
    }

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
                let c = ground(x, y);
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

    /// `shaded` (an `n × n` flat surface) relit through the layers of `mask` and `sh`.
    fn relit_flat(
        n: usize,
        shaded: &[[u8; 3]],
        mask: &GrayImage,
        sh: &GrayImage,
    ) -> (MaskLayers, Vec<[u8; 3]>) {
        let l = MaskLayers::new(mask, Some((sh, std::path::Path::new("s.png")))).unwrap();
        let h = vec![0.0f32; n * n];
        let (relit, _) = relight(n, n, shaded, &h, &l, None, &Params::default());
        let mut out = shaded.to_vec();
        for &(i, c) in &relit {
            out[i as usize] = c;
        }
        (l, out)
    }

    fn psnr(a: &[[u8; 3]], b: &[[u8; 3]], sel: &[bool]) -> f64 {
        crate::metrics::psnr_in(a, b, sel)
    }

    #[test]
    fn recovers_a_known_gain_and_the_ground() {
        for (gain, pen) in [([0.20f32, 0.24, 0.32], 0.0f32), ([0.3, 0.35, 0.45], 6.0)] {
            let (n, clean, shaded, l) = scene(gain, pen);
            let h = vec![0.0f32; n * n];
            let (relit, st) = relight(n, n, &shaded, &h, &l, None, &Params::default());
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
    fn a_white_line_inside_a_narrow_shadow_is_relit() {
        // A white line (3 px) across a hard shadow (as a car's across a bay marking): in
        // the shadow it is about as bright as the lit asphalt beside it, which once passed
        // for the layer's lit ring and was left dark. The ring may reach RING_STEPS px
        // along the line from the shadow's edges; past them the line is relit.
        let gain = [0.2f32, 0.22, 0.3];
        let n = 120usize;
        let (x0, x1, y0, y1) = (30usize, 90, 45, 75);
        let mut clean = vec![[0u8; 3]; n * n];
        let mut shaded = clean.clone();
        let mut mask = GrayImage::new(n as u32, n as u32);
        let mut sh = GrayImage::new(n as u32, n as u32);
        for y in 0..n {
            for x in 0..n {
                let hsh = ((x * 73856093) ^ (y * 19349663)) % 97;
                let t = 0.16 + 0.04 * (hsh as f32 / 97.0 - 0.5);
                let base = if (58..61).contains(&x) {
                    [0.8f32, 0.8, 0.78]
                } else {
                    [t, t, 0.95 * t]
                };
                let c: [u8; 3] = base.map(linear_to_srgb);
                clean[y * n + x] = c;
                let inside = (x0..x1).contains(&x) && (y0..y1).contains(&y);
                let lin = c.map(srgb_to_linear);
                shaded[y * n + x] = std::array::from_fn(|k| {
                    linear_to_srgb(lin[k] * if inside { gain[k] } else { 1.0 })
                });
                // The layer 1 px past the shadow, and a 2 px geometry ring (the dilation).
                let near = |a: usize, lo: usize, hi: usize, m: usize| a + m >= lo && a < hi + m;
                if near(x, x0, x1, 1) && near(y, y0, y1, 1) {
                    sh.put_pixel(x as u32, y as u32, Luma([255]));
                }
                if near(x, x0, x1, 3) && near(y, y0, y1, 3) {
                    mask.put_pixel(x as u32, y as u32, Luma([255]));
                }
            }
        }
        let (l, out) = relit_flat(n, &shaded, &mask, &sh);
        let reach = RING_STEPS as usize;
        let line: Vec<bool> = (0..n * n)
            .map(|i| (58..61).contains(&(i % n)) && (y0 + reach..y1 - reach).contains(&(i / n)))
            .collect();
        let (before, after) = (psnr(&shaded, &clean, &line), psnr(&out, &clean, &line));
        eprintln!("white line in the shadow: PSNR {before:.1} → {after:.1} dB");
        assert!(after > 30.0, "the line in the shadow: {after:.1} dB");
        // The lit ring stays as it was.
        let ring: Vec<bool> = (0..n * n)
            .map(|i| l.raw()[i] == 1 && shaded[i] == clean[i])
            .collect();
        assert!(ring.iter().any(|&b| b));
        let ring_after = psnr(&out, &clean, &ring);
        assert!(ring_after > 40.0, "the lit ring: {ring_after:.1} dB");
    }

    #[test]
    fn two_surfaces_get_their_own_gain_and_clipped_pixels_fall_back() {
        let (n, _, mut shaded, l) = scene([0.25, 0.3, 0.4], 0.0);
        // The right half is 3 m higher and more shaded (another surface).
        let h: Vec<f32> = (0..n * n)
            .map(|i| if i % n >= 80 { 3.0 } else { 0.0 })
            .collect();
        for (i, px) in shaded.iter_mut().enumerate() {
            if i % n >= 80 && l.raw()[i] == 1 {
                let (x, y) = (i % n, i / n);
                if (52..108).contains(&y) && (82..118).contains(&x) {
                    *px = px.map(|v| (v as f32 * 0.6) as u8);
                }
            }
        }
        shaded[80 * n + 60] = [1, 0, 2];
        let (_, st) = relight(n, n, &shaded, &h, &l, None, &Params::default());
        assert_eq!(st.surfaces, 2, "{st:?}");
        assert!(st.gains[0].0[1] > st.gains[1].0[1] * 1.2, "{st:?}");
        assert_eq!(st.fallback, 1);
    }

    #[test]
    fn a_surface_without_lit_partners_borrows_its_regions_gain() {
        // The shadow's right half is a raised surface (3 m) with no lit ground of its own
        // height: a strip of water between quay and hull. It takes the left half's gain.
        let gain = [0.25f32, 0.3, 0.4];
        let (n, clean, shaded, l) = scene(gain, 0.0);
        let h: Vec<f32> = (0..n * n)
            .map(|i| {
                if i % n >= 80 && l.raw()[i] == 1 {
                    3.0
                } else {
                    0.0
                }
            })
            .collect();
        let (relit, st) = relight(n, n, &shaded, &h, &l, None, &Params::default());
        assert_eq!(st.surfaces, 1, "{st:?}");
        assert!(st.borrowed > 2000, "{st:?}");
        assert_eq!(st.fallback, 0, "{st:?}");
        let mut out = shaded.clone();
        for &(i, c) in &relit {
            out[i as usize] = c;
        }
        let sel: Vec<bool> = (0..n * n).map(|i| i % n >= 80 && l.raw()[i] == 1).collect();
        let after = psnr(&out, &clean, &sel);
        eprintln!("borrowed {} px, PSNR {after:.1} dB", st.borrowed);
        assert!(after > 30.0, "PSNR {after}");
    }

    /// A shadow whose right end the layer missed (unmasked, still dark): the layer's pixels
    /// beside it have dark partners, and must not pass for lit.
    #[test]
    fn pixels_beside_a_missed_shadow_are_still_relit() {
        let n = 160usize;
        let gain = [0.2f32, 0.24, 0.32];
        let (x0, x1, y0, y1) = (40usize, 120usize, 50usize, 110usize);
        let missed = 100usize;
        let mut clean = vec![[0u8; 3]; n * n];
        let mut shaded = vec![[0u8; 3]; n * n];
        let mut mask = GrayImage::new(n as u32, n as u32);
        let mut sh = GrayImage::new(n as u32, n as u32);
        for y in 0..n {
            for x in 0..n {
                let c = ground(x, y);
                clean[y * n + x] = c;
                let inside = (x0..x1).contains(&x) && (y0..y1).contains(&y);
                let lin = c.map(srgb_to_linear);
                shaded[y * n + x] = if inside {
                    std::array::from_fn(|k| linear_to_srgb(lin[k] * gain[k]))
                } else {
                    c
                };
                // The layer: the shadow and 1 px, the mask 2 px more; neither reaches the
                // missed part.
                let near =
                    |r: usize| x + r >= x0 && x < x1 + r && y + r >= y0 && y < y1 + r && x < missed;
                if near(1) {
                    sh.put_pixel(x as u32, y as u32, Luma([255]));
                }
                if near(3) {
                    mask.put_pixel(x as u32, y as u32, Luma([255]));
                }
            }
        }
        let (_, out) = relit_flat(n, &shaded, &mask, &sh);
        // Layer pixels 4 to 10 px from the missed part, inside the true shadow: all within
        // the profile's reach, where a dark partner made them pass for lit (input level,
        // 11.7 dB). The 3 px nearest the missed part still follow the profile, whose first
        // bands are the lit ring of the other edges, and stay dark: a known limit.
        let sel: Vec<bool> = (0..n * n)
            .map(|i| {
                let (x, y) = (i % n, i / n);
                (missed - 10..missed - 3).contains(&x) && (y0 + 12..y1 - 12).contains(&y)
            })
            .collect();
        let before = psnr(&shaded, &clean, &sel);
        let after = psnr(&out, &clean, &sel);
        eprintln!("beside the missed shadow: PSNR {before:.1} → {after:.1} dB");
        assert!(after > 30.0, "PSNR {after} dB (input {before} dB)");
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
            None,
            &Params::default(),
        );
        assert!(r.is_empty());
        assert_eq!(st.fallback, n * n);
    }
}
