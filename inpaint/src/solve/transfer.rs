//! Grid transfers between multigrid levels of the height solver: bilinear prolongation,
//! its transpose, and the folds that move weight off unavailable coarse parents.

use super::*;

/// Fine pixel → its coarse bilinear parents: (coarse x, weight) pairs in x (same in y).
/// A fine centre lies a quarter coarse pixel from its parent's centre, towards the
/// neighbour on its side.
#[inline(always)]
pub(super) fn parents(x: isize) -> [(isize, f64); 2] {
    let p = x.div_euclid(2);
    let nb = if x.rem_euclid(2) == 0 { p - 1 } else { p + 1 };
    [(p, 0.75), (nb, 0.25)]
}

/// The four bilinear parents of fine (x, y) as (coarse x, coarse y, weight), in the order
/// (own, x-neighbour, y-neighbour, diagonal) the transfers and Galerkin products add them.
#[inline(always)]
pub(super) fn parents_2d(x: isize, y: isize) -> [(isize, isize, f64); 4] {
    let [(px, wx0), (nx, wx1)] = parents(x);
    let [(py, wy0), (ny, wy1)] = parents(y);
    [
        (px, py, wx0 * wy0),
        (nx, py, wx1 * wy0),
        (px, ny, wx0 * wy1),
        (nx, ny, wx1 * wy1),
    ]
}

/// The prolongation onto one coarse lattice near pixels that are not available (NaN, off
/// the raster). The bilinear prolongation, masked to the coarse unknowns, drops the weight
/// of every parent that is not unknown. That is right at a known (Dirichlet) boundary,
/// where the correction is zero, but not at a zero-flux edge: there it cannot represent a
/// correction that is smooth along the edge, and the cycle stalled (a biharmonic hole
/// beside a NaN block: 125, 330 and 500+ CG iterations as the hole doubled, 11-26 for
/// harmonic; 8-11 and 3-4 for the same holes 3 pixels off the block; `examples/
/// edge_holes.rs`). So the weight of a
/// *free* parent — no child available — goes to a parent of the same fine pixel that is
/// not free: the correction is extended to the edge as the zero-flux condition extends
/// the solution. Targets stay among the pixel's own parents, so Pᵀ A P keeps its 5 × 5
/// stencil.
///
/// The border beyond the lattice counts as free on the sides (left, right, top, bottom)
/// where the finest level's unknowns reach the raster's edge, and as known elsewhere: a
/// hole inside its crop's known margin is clamped there on every level, and its cycle is
/// the plain masked one, bit for bit.
pub(super) struct Fold {
    pub(super) clat: Lattice,
    /// By coarse lattice index: no child is available (the border: see above).
    pub(super) free: Vec<bool>,
}

impl Fold {
    /// The coarse lattice `clat` whose pixels with an available child are `cavail`, with
    /// the free sides `edges` of the border; `None` when no coarse unknown (`cunk`) has a
    /// free neighbour, so nothing folds.
    pub(super) fn new(
        clat: Lattice,
        cavail: &[bool],
        cunk: &[f64],
        edges: [bool; 4],
    ) -> Option<Self> {
        let mut free = vec![false; clat.len];
        let (w, h) = (clat.w, clat.h);
        for (r, row) in free.chunks_exact_mut(clat.stride).enumerate() {
            if r < PAD || r >= h + PAD {
                let side = edges[if r < PAD { 2 } else { 3 }];
                for (c, f) in row.iter_mut().enumerate() {
                    *f = side || (c < PAD && edges[0]) || (c >= w + PAD && edges[1]);
                }
                continue;
            }
            row[..PAD].fill(edges[0]);
            row[w + PAD..].fill(edges[1]);
            let inner = &cavail[r * clat.stride + PAD..r * clat.stride + PAD + w];
            for (f, &a) in row[PAD..w + PAD].iter_mut().zip(inner) {
                *f = !a;
            }
        }
        let s = clat.stride as isize;
        let near = clat.span().any(|i| {
            cunk[i] != 0.0
                && [-s - 1, -s, -s + 1, -1, 1, s - 1, s, s + 1]
                    .iter()
                    .any(|&d| free[(i as isize + d) as usize])
        });
        near.then_some(Fold { clat, free })
    }

    pub(super) fn is_free(&self, x: isize, y: isize) -> bool {
        self.free[self.clat.at_i(x, y)]
    }

    /// The four bilinear parents of fine (x, y), as (coarse x, coarse y, weight) in the
    /// order (own, x-neighbour, y-neighbour, diagonal), each free one moved onto a parent
    /// that is not free (the own parent of an available pixel never is). Without a free
    /// parent: the bilinear weights, computed as the separable transfers do.
    #[inline]
    pub(super) fn parents(&self, x: isize, y: isize) -> [(isize, isize, f64); 4] {
        let mut out = parents_2d(x, y);
        let [(px, py, _), (nx, _, _), (_, ny, _), _] = out;
        if self.is_free(nx, py) {
            (out[1].0, out[1].1) = (px, py);
        }
        if self.is_free(px, ny) {
            (out[2].0, out[2].1) = (px, py);
        }
        if self.is_free(nx, ny) {
            (out[3].0, out[3].1) = if !self.is_free(px, ny) {
                (px, ny)
            } else if !self.is_free(nx, py) {
                (nx, py)
            } else {
                (px, py)
            };
        }
        out
    }

    /// Whether fine (x, y) has a free parent.
    pub(super) fn touches(&self, x: isize, y: isize) -> bool {
        let [(px, _), (nx, _)] = parents(x);
        let [(py, _), (ny, _)] = parents(y);
        self.is_free(nx, py) || self.is_free(px, ny) || self.is_free(nx, ny)
    }

    /// The weights moved off free parents, for the separable transfers of `f` (which
    /// put them on the free parents, where the coarse mask drops them): (fine pixel, coarse
    /// pixel, weight) for every fine unknown, and target that is unknown (`cunk`).
    pub(super) fn transfer_folds<T: Real>(
        &self,
        f: &GridLevel<f64>,
        cunk: &[f64],
    ) -> Vec<(u32, u32, T)> {
        let fl = f.lat;
        let mut out = Vec::new();
        for span in &f.rows {
            for i in span.clone().filter(|&i| f.unk[i] != 0.0) {
                let (x, y) = (
                    (i % fl.stride - PAD) as isize,
                    (i / fl.stride - PAD) as isize,
                );
                if !self.touches(x, y) {
                    continue;
                }
                let plain = parents_2d(x, y);
                for (k, (cx, cy, w)) in self.parents(x, y).into_iter().enumerate() {
                    let t = self.clat.at_i(cx, cy);
                    if (cx, cy) != (plain[k].0, plain[k].1) && cunk[t] != 0.0 {
                        out.push((i as u32, t as u32, T::of(w)));
                    }
                }
            }
        }
        out
    }
}

/// rc = Pᵀ r (bilinear restriction), zero off the coarse unknowns. P is a tensor product
/// (weights 3/4 and 1/4 in x and in y), so the restriction runs in x into `t` (fine rows,
/// coarse columns) and then in y, row by row.
pub(super) fn restrict<T: Real>(
    f: &GridLevel<T>,
    r: &[T],
    c: &GridLevel<T>,
    rc: &mut [T],
    t: &mut [T],
) {
    let (fl, cl) = (f.lat, c.lat);
    let cs = cl.stride;
    let (q, tq) = (T::of(0.25), T::of(0.75));
    // r is zero off the fine unknowns: only the rows' spans of unknowns contribute.
    for span in &f.rows {
        let (y, x0, x1) = row_span(&fl, span);
        let row = &r[fl.at(0, y)..fl.at(0, y) + fl.w];
        let tr = &mut t[y * cs..y * cs + cs];
        tr.fill(T::ZERO);
        // Fine pixels 2X and 2X + 1 share the parent X; 2X also feeds X − 1, 2X + 1 feeds
        // X + 1.
        // Pairs k0..kf are whole; a last pixel without its pair (odd width) follows.
        let (k0, k1) = (x0 / 2, x1.div_ceil(2));
        let kf = k1.min(fl.w / 2);
        let ts = &mut tr[k0 + PAD - 1..kf + PAD + 1];
        for (j, pair) in row[2 * k0..2 * kf].chunks_exact(2).enumerate() {
            let (v0, v1) = (pair[0], pair[1]);
            ts[j] += q * v0;
            ts[j + 1] += tq * (v0 + v1);
            ts[j + 2] += q * v1;
        }
        if kf < k1 {
            let (cx, v0) = (kf + PAD, row[2 * kf]);
            tr[cx - 1] += q * v0;
            tr[cx] += tq * (v0 + T::ZERO);
            tr[cx + 1] += q * T::ZERO;
        }
    }
    rc.fill(T::ZERO);
    for span in &f.rows {
        let y = span.start / fl.stride - PAD;
        let cy = y / 2 + PAD;
        let nb = if y.is_multiple_of(2) { cy - 1 } else { cy + 1 };
        let tr = &t[y * cs..y * cs + cs];
        for (a, &v) in rc[cy * cs..cy * cs + cs].iter_mut().zip(tr) {
            *a += tq * v;
        }
        for (a, &v) in rc[nb * cs..nb * cs + cs].iter_mut().zip(tr) {
            *a += q * v;
        }
    }
    for (a, &u) in rc.iter_mut().zip(&c.unk) {
        *a = *a * u;
    }
    for &(i, t, w) in &f.folds {
        rc[t as usize] += w * r[i as usize];
    }
}

/// z += P zc on the fine unknowns (zc is zero off the coarse unknowns): in y into `t`,
/// then in x.
pub(super) fn prolong_add<T: Real>(
    f: &GridLevel<T>,
    c: &GridLevel<T>,
    zc: &[T],
    z: &mut [T],
    t: &mut [T],
) {
    let (fl, cl) = (f.lat, c.lat);
    let cs = cl.stride;
    let (q, tq) = (T::of(0.25), T::of(0.75));
    // Only the fine unknowns change: the rows' spans of unknowns.
    for span in &f.rows {
        let y = span.start / fl.stride - PAD;
        let cy = y / 2 + PAD;
        let nb = if y.is_multiple_of(2) { cy - 1 } else { cy + 1 };
        let (a, b) = (&zc[cy * cs..cy * cs + cs], &zc[nb * cs..nb * cs + cs]);
        for ((ti, &a), &b) in t[y * cs..y * cs + cs].iter_mut().zip(a).zip(b) {
            *ti = tq * a + q * b;
        }
    }
    for span in &f.rows {
        let (y, x0, x1) = row_span(&fl, span);
        let tr = &t[y * cs..y * cs + cs];
        let i0 = fl.at(0, y);
        let (zr, ur) = (&mut z[i0..i0 + fl.w], &f.unk[i0..i0 + fl.w]);
        // Whole pairs 2k, 2k + 1 (parent k, neighbours k − 1 and k + 1), then a last
        // pixel without its pair (odd width). Pixels of a pair outside the span are not
        // unknown (u = 0).
        let (k0, k1) = (x0 / 2, x1.div_ceil(2));
        let kf = k1.min(fl.w / 2);
        let ts = &tr[k0 + PAD - 1..kf + PAD + 1];
        for ((zp, up), tw) in zr[2 * k0..2 * kf]
            .chunks_exact_mut(2)
            .zip(ur[2 * k0..2 * kf].chunks_exact(2))
            .zip(ts.windows(3))
        {
            zp[0] += up[0] * (tq * tw[1] + q * tw[0]);
            zp[1] += up[1] * (tq * tw[1] + q * tw[2]);
        }
        if kf < k1 {
            let cx = kf + PAD;
            zr[2 * kf] += ur[2 * kf] * (tq * tr[cx] + q * tr[cx - 1]);
        }
    }
    for &(i, t, w) in &f.folds {
        z[i as usize] += w * zc[t as usize];
    }
}
