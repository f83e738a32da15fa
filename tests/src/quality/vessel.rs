//! Per-object figures, and the two that only a hull has: the wrong-surface fraction and
//! the error of the quay edge hidden under it.
//!
//! Both split the hull's surroundings into water and quay as `quality-metrics.md` says: a
//! ring around the hull (dilated by 2 m) minus every occluder and shadow (dilated by 5 px),
//! split by height at the midpoint of its 5th and 95th percentiles. A hull pixel is
//! "wrong" when its colour is nearer (RGB) to the mean clean colour of the other part than
//! to its own part's (its own part: its clean height against the same midpoint; for a hull
//! over water this is the note's "closer to the quay than to the water"; where the hull
//! overhangs the quay, quay colour is right there). The quay edge is where the height
//! crosses that midpoint; its error is the distance from each truth edge pixel under the
//! hull to the nearest edge pixel of the result.

use super::load::Truth;
use super::{Ctx, Figures, Instance, Scored};

/// Height RMSE and colour PSNR of one object's footprint (`bb` its inclusive box).
pub(crate) fn instance_figures(
    ctx: &Ctx,
    r: &Scored,
    tm: &Truth,
    id: u16,
    bb: [usize; 4],
) -> Figures {
    let w = ctx.frame.w;
    let pixels = (bb[1]..=bb[3])
        .flat_map(|y| (bb[0]..=bb[2]).map(move |x| y * w + x))
        .filter(|&i| tm.instances[i] == id);
    super::errors(ctx, r, pixels)
}

/// The window around a hull and its water/quay split.
pub(crate) struct Split {
    /// `[c0, r0, c1, r1)` global pixels.
    win: [usize; 4],
    mid: f32,
    water: [f64; 3],
    quay: [f64; 3],
}

/// Distance cap (px) when the result has no edge near a truth edge pixel.
const EDGE_CAP_PX: f64 = 50.0;

/// The water/quay split around hull `id` (`bb` its inclusive box); `None` when its
/// surroundings are one level (a vessel off any quay).
pub(crate) fn split(
    ctx: &Ctx,
    tm: &Truth,
    blocked: &[bool],
    id: u16,
    bb: [usize; 4],
) -> Option<Split> {
    let (w, h) = (ctx.frame.w, ctx.frame.h);
    let reach = (2.0 / ctx.gsd).round() as usize;
    let m = reach + 2;
    let win = [
        bb[0].saturating_sub(m),
        bb[1].saturating_sub(m),
        (bb[2] + m + 1).min(w),
        (bb[3] + m + 1).min(h),
    ];
    let (ww, wh) = (win[2] - win[0], win[3] - win[1]);
    let hull: Vec<bool> = (0..ww * wh)
        .map(|k| tm.instances[(win[1] + k / ww) * w + win[0] + k % ww] == id)
        .collect();
    let near = super::morph::dilate_disc(&hull, ww, wh, reach);
    let th = ctx.truth.height.as_ref()?;
    let mut ring: Vec<usize> = vec![];
    for k in 0..ww * wh {
        let i = (win[1] + k / ww) * w + win[0] + k % ww;
        if near[k] && !hull[k] && !blocked[i] && th[i].is_finite() {
            ring.push(i);
        }
    }
    if ring.len() < 20 {
        return None;
    }
    let mut hs: Vec<f32> = ring.iter().map(|&i| th[i]).collect();
    hs.sort_by(f32::total_cmp);
    let q = |p: f64| hs[((hs.len() - 1) as f64 * p).round() as usize];
    let (lo, hi) = (q(0.05), q(0.95));
    if hi - lo < 0.5 {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let (mut water, mut quay, mut nw, mut nq) = ([0f64; 3], [0f64; 3], 0f64, 0f64);
    for &i in &ring {
        let c = ctx.truth.color[i];
        let (acc, n) = if th[i] < mid {
            (&mut water, &mut nw)
        } else {
            (&mut quay, &mut nq)
        };
        for k in 0..3 {
            acc[k] += c[k] as f64;
        }
        *n += 1.0;
    }
    if nw == 0.0 || nq == 0.0 {
        return None;
    }
    Some(Split {
        win,
        mid,
        water: water.map(|v| v / nw),
        quay: quay.map(|v| v / nq),
    })
}

fn dist2(a: [u8; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k]).powi(2)).sum()
}

/// Pixels of the high side of the `mid` crossing of `z` in the window: `(x, y)` global.
fn edge_pixels(
    ctx: &Ctx,
    s: &Split,
    z: &[f32],
    keep: impl Fn(usize) -> bool,
) -> Vec<(usize, usize)> {
    let w = ctx.frame.w;
    let high = |i: usize| z[i] >= s.mid; // NaN is low
    let mut out = vec![];
    for y in s.win[1]..s.win[3] {
        for x in s.win[0]..s.win[2] {
            let i = y * w + x;
            if !keep(i) || !high(i) {
                continue;
            }
            let low_nb = (x > s.win[0] && !high(i - 1))
                || (x + 1 < s.win[2] && !high(i + 1))
                || (y > s.win[1] && !high(i - w))
                || (y + 1 < s.win[3] && !high(i + w));
            if low_nb {
                out.push((x, y));
            }
        }
    }
    out
}

fn nearest(p: (usize, usize), set: &[(usize, usize)]) -> f64 {
    set.iter()
        .map(|q| {
            let (dx, dy) = (p.0 as f64 - q.0 as f64, p.1 as f64 - q.1 as f64);
            (dx * dx + dy * dy).sqrt()
        })
        .fold(EDGE_CAP_PX, f64::min)
}

/// Truth quay-edge pixels under the hull.
pub(crate) fn hidden_edge_px(ctx: &Ctx, tm: &Truth, s: &Split, id: u16) -> u64 {
    let th = ctx.truth.height.as_ref().expect("the truth is a scene");
    edge_pixels(ctx, s, th, |i| tm.instances[i] == id).len() as u64
}

/// Adds the wrong-surface fraction and the quay-edge error of hull `id` to `f`.
pub(crate) fn surface_figures(
    ctx: &Ctx,
    r: &Scored,
    tm: &Truth,
    s: &Split,
    id: u16,
    bb: [usize; 4],
    f: &mut Figures,
) {
    let w = ctx.frame.w;
    let th = ctx.truth.height.as_ref().expect("the truth is a scene");
    let (mut n, mut wrong) = (0u64, 0u64);
    for y in bb[1]..=bb[3] {
        for x in bb[0]..=bb[2] {
            let i = y * w + x;
            if tm.instances[i] != id || th[i].is_nan() {
                continue;
            }
            n += 1;
            let c = r.surface.color[i];
            let (dw, dq) = (dist2(c, s.water), dist2(c, s.quay));
            let on_quay = th[i] >= s.mid;
            wrong += if on_quay { dw < dq } else { dq < dw } as u64;
        }
    }
    if n > 0 {
        f.wrong_surface_frac = Some(wrong as f64 / n as f64);
    }
    let Some(z) = &r.surface.height else {
        return;
    };
    let in_hull = |i: usize| tm.instances[i] == id;
    let truth_hidden = edge_pixels(ctx, s, th, in_hull);
    if truth_hidden.is_empty() {
        return;
    }
    let truth_all = edge_pixels(ctx, s, th, |_| true);
    let ours_all = edge_pixels(ctx, s, z, |_| true);
    let ours_hidden: Vec<(usize, usize)> = ours_all
        .iter()
        .copied()
        .filter(|&(x, y)| in_hull(y * w + x))
        .collect();
    let d: Vec<f64> = truth_hidden
        .iter()
        .map(|&p| nearest(p, &ours_all))
        .collect();
    f.quay_edge_mean_px = Some(d.iter().sum::<f64>() / d.len() as f64);
    f.quay_edge_max_px = Some(d.iter().copied().fold(0.0, f64::max));
    f.quay_edge_spurious_max_px = Some(
        ours_hidden
            .iter()
            .map(|&p| nearest(p, &truth_all))
            .fold(0.0, f64::max),
    );
}

/// The vessel class's figures from its hulls: pixel-weighted wrong-surface fraction,
/// edge-length-weighted mean edge error, the largest errors.
pub(crate) fn aggregate(hulls: &[&Instance], method: &str, f: &mut Figures) {
    let (mut wn, mut wsum) = (0f64, 0f64);
    let (mut en, mut esum, mut emax, mut smax) = (0f64, 0f64, None::<f64>, None::<f64>);
    for h in hulls {
        let Some(x) = h.results.get(method) else {
            continue;
        };
        if let Some(v) = x.wrong_surface_frac {
            wn += h.pixels as f64;
            wsum += v * h.pixels as f64;
        }
        if let (Some(m), Some(k)) = (x.quay_edge_mean_px, h.hidden_quay_edge_px) {
            en += k as f64;
            esum += m * k as f64;
            emax = Some(emax.unwrap_or(0.0).max(x.quay_edge_max_px.unwrap_or(0.0)));
            smax = Some(
                smax.unwrap_or(0.0)
                    .max(x.quay_edge_spurious_max_px.unwrap_or(0.0)),
            );
        }
    }
    if wn > 0.0 {
        f.wrong_surface_frac = Some(wsum / wn);
    }
    if en > 0.0 {
        f.quay_edge_mean_px = Some(esum / en);
        f.quay_edge_max_px = emax;
        f.quay_edge_spurious_max_px = smax;
    }
}
