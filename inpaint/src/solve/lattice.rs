//! The padded pixel lattice of the height solver ([`super::fill`]) and its matrix-free
//! operators: fine 5-point (bi-)Laplace passes, 25-point coarse stencil grids and their
//! smoothers.
//!
//! Grid multigrid for `fill` (heights): vectors and operators live on the padded pixel
//! lattice of each level, so the fine operator is applied matrix-free as two (bi-Laplace)
//! or one (Laplace) 5-point pass that the compiler vectorises, and coarse operators are
//! 25-point stencil grids (one coefficient array per offset). Every pass runs only over
//! each lattice row's span of unknowns (or of the bi-Laplacian's rows S). CG and its fine
//! operator are f64; the V-cycle that preconditions it is f32 (twice the SIMD lanes; it
//! only has to be a good approximate inverse), with its setup computed in f64.

use super::*;

/// Border of zeros around every level's lattice: every stencil reaches ±2 pixels, so no
/// stencil needs a bounds check.
pub(super) const PAD: usize = 2;
/// Offsets of a 5×5 stencil, (dy + 2)·5 + (dx + 2).
pub(super) const NOFF: usize = 25;
/// Chebyshev smoothing steps on the fine level before and after each coarse correction.
pub(super) const CHEB_DEGREE: usize = 2;

/// The float types the grid solver runs in: f64 for CG, f32 for the V-cycle.
pub(super) trait Real:
    Copy
    + Default
    + PartialEq
    + Send
    + Sync
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::AddAssign
    + std::ops::SubAssign
{
    const ZERO: Self;
    fn of(v: f64) -> Self;
    fn f64(self) -> f64;
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self
    }
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self as f64
    }
}

pub(super) fn to<U: Real, T: Real>(v: &[T]) -> Vec<U> {
    v.iter().map(|&x| U::of(x.f64())).collect()
}

/// How [`pcg_grid`] decides it is done.
#[derive(Debug, Clone, Copy)]
pub(super) enum Stop {
    /// Estimated max-norm error below this (see [`ERROR_TOLERANCE`]), or relative residual
    /// below [`TOLERANCE`], whichever comes first.
    Error(f64),
    /// Relative residual ‖b − Ax‖ / ‖b‖ below this.
    #[cfg(test)]
    Residual(f64),
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Lattice {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) stride: usize,
    pub(super) len: usize,
}

impl Lattice {
    pub(super) fn new(w: usize, h: usize) -> Self {
        let stride = w + 2 * PAD;
        Lattice {
            w,
            h,
            stride,
            len: (h + 2 * PAD) * stride,
        }
    }
    pub(super) fn at(&self, x: usize, y: usize) -> usize {
        (y + PAD) * self.stride + x + PAD
    }
    /// Index of (x, y) for x, y ≥ −PAD (the zero border).
    pub(super) fn at_i(&self, x: isize, y: isize) -> usize {
        ((y + PAD as isize) * self.stride as isize + x + PAD as isize) as usize
    }
    /// Every pixel of the lattice lies in this index range (with the border columns
    /// between rows, which are zero in every array).
    pub(super) fn span(&self) -> std::ops::Range<usize> {
        self.at(0, 0)..self.at(self.w - 1, self.h - 1) + 1
    }
    pub(super) fn off(&self, o: usize) -> isize {
        ((o / 5) as isize - 2) * self.stride as isize + (o % 5) as isize - 2
    }
    /// Per lattice row, the index range from the first to the last pixel where `on` is
    /// non-zero (rows without one are left out), in row order.
    pub(super) fn rows<T: Real>(&self, on: &[T]) -> Vec<std::ops::Range<usize>> {
        (0..self.h)
            .filter_map(|y| {
                let r = self.at(0, y)..self.at(0, y) + self.w;
                let first = r.clone().find(|&i| on[i] != T::ZERO)?;
                let last = r.rev().find(|&i| on[i] != T::ZERO)?;
                Some(first..last + 1)
            })
            .collect()
    }
}

/// The operator of one level.
pub(super) enum GridOp<T> {
    /// −Δ on the unknowns, Dirichlet at known and zero flux at unavailable neighbours:
    /// y = deg·x − Σ₄x (x is zero off the unknowns). `avail` is kept for the setup only.
    Laplace { udeg: Vec<T>, avail: Vec<T> },
    /// Lᵀ L over the rows S (available pixels that are or touch an unknown), L the graph
    /// Laplacian of the available pixels: v = s·(Σ₄x − deg·x), y = Σ₄v − deg·v on the
    /// unknowns — the 13-point bi-Laplacian away from the boundary, applied as two
    /// 5-point passes. `avail` is kept for the setup only.
    BiLaplace {
        s: Vec<T>,
        sdeg: Vec<T>,
        udeg: Vec<T>,
        avail: Vec<T>,
    },
    /// A 25-point stencil by pixel (the f64 setup levels): `coef[25 i + o]` couples pixel
    /// i with i + off(o); only the rows of the unknowns are meaningful.
    Stencil { coef: Vec<T> },
    /// The same stencil by offset (the f32 cycle levels), `coef[o · len + i]`, zero in the
    /// rows of pixels that are not unknown, so whole row spans run as vector passes.
    Planes { coef: Vec<T> },
}

/// Smoothing parameters of a hierarchy (tuned on the bench, see docs/inpaint.md).
#[derive(Debug, Clone, Copy)]
pub(super) struct Smoothing {
    /// The fine level's Chebyshev smoother damps D⁻¹A's eigenvalues in
    /// [λmax / cheb_ratio, λmax].
    pub(super) cheb_ratio: f64,
    /// Gauss-Seidel sweeps on each coarse level, before and (reversed) after.
    pub(super) gs_sweeps: usize,
}

impl Smoothing {
    pub(super) fn of(order: Order) -> Self {
        match order {
            Order::Harmonic => Smoothing {
                cheb_ratio: 4.0,
                gs_sweeps: 1,
            },
            Order::Biharmonic => Smoothing {
                cheb_ratio: 8.0,
                gs_sweeps: 2,
            },
        }
    }
}

pub(super) struct GridLevel<T> {
    pub(super) smoothing: Smoothing,
    pub(super) lat: Lattice,
    /// 1 at the unknowns, 0 elsewhere.
    pub(super) unk: Vec<T>,
    pub(super) n: usize,
    pub(super) op: GridOp<T>,
    pub(super) inv_diag: Vec<T>,
    /// Upper bound of the spectrum of D⁻¹A (Gershgorin).
    pub(super) lmax: f64,
    /// The span of unknowns of every row that has one.
    pub(super) rows: Vec<std::ops::Range<usize>>,
    /// The span of the rows S of every row that has one (bi-Laplace only).
    pub(super) srows: Vec<std::ops::Range<usize>>,
    // Work arrays (empty on the f64 levels, which only apply their operator).
    pub(super) res: Vec<T>,
    pub(super) dir: Vec<T>,
    pub(super) tmp: Vec<T>,
    pub(super) scratch: Vec<T>,
    pub(super) rhs: Vec<T>,
    pub(super) sol: Vec<T>,
    /// Fine rows × coarse columns, for the separable transfers to the next level.
    pub(super) transfer: Vec<T>,
    /// The prolongation's folded weights to the next level ([`Fold`]): (fine pixel,
    /// coarse pixel, weight), added to the separable bilinear transfers.
    pub(super) folds: Vec<(u32, u32, T)>,
}

/// Sum of the four neighbours of every index of `span`, written densely from 0.
#[inline(always)]
pub(super) fn four<'a, T: Real>(
    x: &'a [T],
    span: &std::ops::Range<usize>,
    stride: usize,
) -> impl Iterator<Item = T> + 'a {
    let n = span.len();
    let a = span.start;
    let (l, r) = (&x[a - 1..a - 1 + n], &x[a + 1..a + 1 + n]);
    let (u, d) = (
        &x[a - stride..a - stride + n],
        &x[a + stride..a + stride + n],
    );
    l.iter()
        .zip(r)
        .zip(u.iter().zip(d))
        .map(|((&l, &r), (&u, &d))| (l + r) + (u + d))
}

/// The terms of a stencil pass: (start of the coefficient plane, lattice offset) of each
/// offset in `sel`.
pub(super) fn terms<const K: usize>(lat: &Lattice, sel: &[usize; K]) -> [(usize, isize); K] {
    sel.map(|o| (o * lat.len, lat.off(o)))
}

/// out[k] = Σ_{(p, d) ∈ terms} coef[p + a + k] · x[a + k + d] for k < out.len(), added in
/// the order of `terms`, the same for every pixel: in blocks of 32, 16, 8 or 4 pixels
/// kept in registers (the last block of a span overlaps the one before and recomputes
/// the same values), one by one in spans shorter than 4.
#[inline(always)]
pub(super) fn stencil_sum<T: Real>(
    coef: &[T],
    terms: &[(usize, isize)],
    x: &[T],
    a: usize,
    out: &mut [T],
) {
    match out.len() {
        n if n >= 32 => stencil_blocks::<T, 32>(coef, terms, x, a, out),
        n if n >= 16 => stencil_blocks::<T, 16>(coef, terms, x, a, out),
        n if n >= 8 => stencil_blocks::<T, 8>(coef, terms, x, a, out),
        n if n >= 4 => stencil_blocks::<T, 4>(coef, terms, x, a, out),
        _ => {
            for (k, v) in out.iter_mut().enumerate() {
                let i = a + k;
                let mut acc = T::ZERO;
                for &(p, d) in terms {
                    acc += coef[p + i] * x[i.wrapping_add_signed(d)];
                }
                *v = acc;
            }
        }
    }
}

#[inline(always)]
pub(super) fn stencil_blocks<T: Real, const B: usize>(
    coef: &[T],
    terms: &[(usize, isize)],
    x: &[T],
    a: usize,
    out: &mut [T],
) {
    let n = out.len();
    let mut k = 0;
    loop {
        let i0 = a + k.min(n - B);
        let mut acc = [T::ZERO; B];
        for &(p, d) in terms {
            let c: &[T; B] = coef[p + i0..][..B].try_into().expect("block");
            let xs: &[T; B] = x[i0.wrapping_add_signed(d)..][..B]
                .try_into()
                .expect("block");
            for j in 0..B {
                acc[j] += c[j] * xs[j];
            }
        }
        out[i0 - a..i0 - a + B].copy_from_slice(&acc);
        k = i0 - a + B;
        if k >= n {
            break;
        }
    }
}

/// All 25 offsets.
pub(super) const ALL: [usize; 25] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A forward Gauss-Seidel row: everything but the two left neighbours in the row, which
/// are updated one by one.
pub(super) const FORWARD: [usize; 23] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A backward row: everything but the two right neighbours.
pub(super) const BACKWARD: [usize; 23] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A forward row from zero: only the rows above contribute (the two left neighbours are
/// updated one by one, the rest is still zero).
pub(super) const ABOVE: [usize; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9];

impl GridLevel<f64> {
    /// A level in f64 with its diagonal and spectral bound; no work arrays (see
    /// [`GridLevel::to_f32`]).
    pub(super) fn new(lat: Lattice, unk: Vec<f64>, op: GridOp<f64>, smoothing: Smoothing) -> Self {
        let n = unk.iter().filter(|&&u| u != 0.0).count();
        let len = lat.len;
        let span = lat.span();
        let s = lat.stride;
        // 1 / diagonal and the Gershgorin bound of D⁻¹A from each row's diagonal d and
        // absolute sum r.
        let mut inv_diag = vec![0.0; len];
        let mut lmax: f64 = 0.0;
        let mut set = |i: usize, d: f64, r: f64| {
            if d > 0.0 {
                lmax = lmax.max(r / d);
                inv_diag[i] = 1.0 / d;
            }
        };
        let mut srows = Vec::new();
        match &op {
            GridOp::Laplace { udeg, avail: _ } => {
                for i in span.clone() {
                    let nu = unk[i - 1] + unk[i + 1] + unk[i - s] + unk[i + s];
                    set(i, udeg[i], unk[i] * (udeg[i] + nu));
                }
            }
            GridOp::BiLaplace {
                s: sm, sdeg, udeg, ..
            } => {
                // |L| applied to the indicator of the unknowns bounds each row's absolute
                // sum: Σⱼ|aᵢⱼ| ≤ (|L|ᵀ|L| 1)ᵢ.
                let mut t = vec![0.0; len];
                for i in span.clone() {
                    let nu = unk[i - 1] + unk[i + 1] + unk[i - s] + unk[i + s];
                    t[i] = sm[i] * nu + sdeg[i] * unk[i];
                }
                for i in span.clone() {
                    let d = udeg[i];
                    set(
                        i,
                        unk[i] * (d * d + sm[i - 1] + sm[i + 1] + sm[i - s] + sm[i + s]),
                        unk[i] * (t[i - 1] + t[i + 1] + t[i - s] + t[i + s] + d * t[i]),
                    );
                }
                srows = lat.rows(sm);
            }
            GridOp::Stencil { coef } => {
                for i in span.clone().filter(|&i| unk[i] != 0.0) {
                    let row = &coef[NOFF * i..NOFF * i + NOFF];
                    set(i, row[12], row.iter().map(|c| c.abs()).sum());
                }
            }
            GridOp::Planes { .. } => unreachable!("f64 levels hold stencils by pixel"),
        }
        let rows = lat.rows(&unk);
        GridLevel {
            smoothing,
            lat,
            unk,
            n,
            op,
            inv_diag,
            lmax: lmax.max(1e-300),
            rows,
            srows,
            res: Vec::new(),
            dir: Vec::new(),
            tmp: Vec::new(),
            scratch: Vec::new(),
            rhs: Vec::new(),
            sol: Vec::new(),
            transfer: Vec::new(),
            folds: Vec::new(),
        }
    }

    /// The same level in f32, with its work arrays (the setup-only `avail` dropped).
    pub(super) fn to_f32(&self) -> GridLevel<f32> {
        let op = match &self.op {
            GridOp::Laplace { udeg, .. } => GridOp::Laplace {
                udeg: to(udeg),
                avail: Vec::new(),
            },
            GridOp::BiLaplace { s, sdeg, udeg, .. } => GridOp::BiLaplace {
                s: to(s),
                sdeg: to(sdeg),
                udeg: to(udeg),
                avail: Vec::new(),
            },
            GridOp::Stencil { coef } => {
                // Plane by plane, zero in the rows of pixels that are not unknown: only the
                // rows' spans of unknowns are written.
                let len = self.lat.len;
                let mut planes = vec![0.0f32; NOFF * len];
                for span in &self.rows {
                    for i in span.clone().filter(|&i| self.unk[i] != 0.0) {
                        for (o, &c) in coef[NOFF * i..NOFF * i + NOFF].iter().enumerate() {
                            planes[o * len + i] = c as f32;
                        }
                    }
                }
                GridOp::Planes { coef: planes }
            }
            GridOp::Planes { .. } => unreachable!("f64 levels hold stencils by pixel"),
        };
        let len = self.lat.len;
        // The work arrays each kind of level uses (Chebyshev: res, dir, tmp, scratch;
        // Gauss-Seidel: res, tmp and the coarse right-hand side and solution).
        let stencil = matches!(op, GridOp::Planes { .. });
        let work = |used: bool| if used { vec![0.0; len] } else { Vec::new() };
        GridLevel {
            smoothing: self.smoothing,
            lat: self.lat,
            unk: to(&self.unk),
            n: self.n,
            op,
            inv_diag: to(&self.inv_diag),
            lmax: self.lmax,
            rows: self.rows.clone(),
            srows: self.srows.clone(),
            res: work(true),
            dir: work(!stencil),
            tmp: work(true),
            scratch: work(!stencil),
            rhs: work(stencil),
            sol: work(stencil),
            transfer: Vec::new(),
            folds: Vec::new(),
        }
    }
}

impl<T: Real> GridLevel<T> {
    /// y = A x on the rows (x must be zero off the unknowns, except for the right-hand
    /// side, where x holds the known values). `scratch` must be zero off `srows`.
    pub(super) fn apply(&self, x: &[T], y: &mut [T], scratch: &mut [T]) {
        let s = self.lat.stride;
        match &self.op {
            GridOp::Laplace { udeg, .. } => {
                for span in &self.rows {
                    let (a, n) = (span.start, span.len());
                    let (yv, xc) = (&mut y[a..a + n], &x[a..a + n]);
                    let (ud, un) = (&udeg[a..a + n], &self.unk[a..a + n]);
                    for ((((yi, f), &xi), &d), &u) in
                        yv.iter_mut().zip(four(x, span, s)).zip(xc).zip(ud).zip(un)
                    {
                        *yi = d * xi - u * f;
                    }
                }
            }
            GridOp::BiLaplace {
                s: sm, sdeg, udeg, ..
            } => {
                for span in &self.srows {
                    let (a, n) = (span.start, span.len());
                    let (v, xc) = (&mut scratch[a..a + n], &x[a..a + n]);
                    let (sv, sd) = (&sm[a..a + n], &sdeg[a..a + n]);
                    for ((((vi, f), &xi), &si), &di) in
                        v.iter_mut().zip(four(x, span, s)).zip(xc).zip(sv).zip(sd)
                    {
                        *vi = si * f - di * xi;
                    }
                }
                for span in &self.rows {
                    let (a, n) = (span.start, span.len());
                    let (yv, vc) = (&mut y[a..a + n], &scratch[a..a + n]);
                    let (ud, un) = (&udeg[a..a + n], &self.unk[a..a + n]);
                    for ((((yi, f), &vi), &d), &u) in yv
                        .iter_mut()
                        .zip(four(scratch, span, s))
                        .zip(vc)
                        .zip(ud)
                        .zip(un)
                    {
                        *yi = u * f - d * vi;
                    }
                }
            }
            GridOp::Stencil { .. } => unreachable!("setup levels are not applied"),
            GridOp::Planes { coef } => {
                let all = terms(&self.lat, &ALL);
                for span in &self.rows {
                    stencil_sum(coef, &all, x, span.start, &mut y[span.clone()]);
                }
            }
        }
    }

    /// Smooths A z = r from zero when `zero` (coarse levels: Gauss-Seidel, forward when
    /// `zero`, else backward; fine level: `CHEB_DEGREE` Jacobi-scaled Chebyshev steps);
    /// leaves r − A z in `self.res` when `want_res`.
    pub(super) fn smooth(&mut self, r: &[T], z: &mut [T], zero: bool, want_res: bool) {
        if let GridOp::Planes { coef } = &self.op {
            // Coarse levels: symmetric Gauss-Seidel (forward before, backward after the
            // coarse correction). Jacobi-type smoothing is weak on the Galerkin stencils
            // of coarse pixels with few unknown children (tiny diagonal, large rows).
            // Row by row: the terms of pixels not updated in this row in one vector pass,
            // then the two same-row neighbours already updated, pixel by pixel.
            let len = self.lat.len;
            let (above, forward, backward) = (
                terms(&self.lat, &ABOVE),
                terms(&self.lat, &FORWARD),
                terms(&self.lat, &BACKWARD),
            );
            let inv = &self.inv_diag;
            let t = &mut self.tmp;
            for sweep in 0..self.smoothing.gs_sweeps {
                if zero {
                    let sel: &[(usize, isize)] = if sweep == 0 { &above } else { &forward };
                    for span in &self.rows {
                        stencil_sum(coef, sel, z, span.start, &mut t[span.clone()]);
                        let (a, b) = (span.start, span.end);
                        let (c10, c11) = (
                            &coef[10 * len + a..10 * len + b],
                            &coef[11 * len + a..11 * len + b],
                        );
                        // The two left neighbours just updated, carried in registers.
                        let (mut z2, mut z1) = (z[a - 2], z[a - 1]);
                        for ((((zi, &ri), &ti), (&ca, &cb)), &d) in z[a..b]
                            .iter_mut()
                            .zip(&r[a..b])
                            .zip(&t[a..b])
                            .zip(c10.iter().zip(c11))
                            .zip(&inv[a..b])
                        {
                            let u = ri - ti - ca * z2 - cb * z1;
                            *zi += u * d;
                            (z2, z1) = (z1, *zi);
                        }
                    }
                } else {
                    for span in self.rows.iter().rev() {
                        stencil_sum(coef, &backward, z, span.start, &mut t[span.clone()]);
                        let (a, b) = (span.start, span.end);
                        let (c13, c14) = (
                            &coef[13 * len + a..13 * len + b],
                            &coef[14 * len + a..14 * len + b],
                        );
                        let (mut z2, mut z1) = (z[b + 1], z[b]);
                        for ((((zi, &ri), &ti), (&ca, &cb)), &d) in z[a..b]
                            .iter_mut()
                            .zip(&r[a..b])
                            .zip(&t[a..b])
                            .zip(c13.iter().zip(c14))
                            .zip(&inv[a..b])
                            .rev()
                        {
                            let u = ri - ti - ca * z1 - cb * z2;
                            *zi += u * d;
                            (z2, z1) = (z1, *zi);
                        }
                    }
                }
            }
            if want_res {
                let mut res = std::mem::take(&mut self.res);
                let mut scratch = std::mem::take(&mut self.scratch);
                self.apply(z, &mut res, &mut scratch);
                for span in &self.rows {
                    for (a, &b) in res[span.clone()].iter_mut().zip(&r[span.clone()]) {
                        *a = b - *a;
                    }
                }
                self.res = res;
                self.scratch = scratch;
            }
            return;
        }
        let (lmax, lmin) = (self.lmax, self.lmax / self.smoothing.cheb_ratio);
        let degree = CHEB_DEGREE;
        let theta = 0.5 * (lmax + lmin);
        let delta = 0.5 * (lmax - lmin);
        let sigma = theta / delta;
        let inv_theta = T::of(1.0 / theta);
        let mut rho = 1.0 / sigma;
        let mut res = std::mem::take(&mut self.res);
        let mut dir = std::mem::take(&mut self.dir);
        let mut tmp = std::mem::take(&mut self.tmp);
        let mut scratch = std::mem::take(&mut self.scratch);
        if zero {
            for span in &self.rows {
                res[span.clone()].copy_from_slice(&r[span.clone()]);
            }
        } else {
            self.apply(z, &mut tmp, &mut scratch);
            for span in &self.rows {
                let (rs, ts) = (&r[span.clone()], &tmp[span.clone()]);
                for (a, (&b, &c)) in res[span.clone()].iter_mut().zip(rs.iter().zip(ts)) {
                    *a = b - c;
                }
            }
        }
        for span in &self.rows {
            let (ds, rs) = (&self.inv_diag[span.clone()], &res[span.clone()]);
            for (a, (&d, &q)) in dir[span.clone()].iter_mut().zip(ds.iter().zip(rs)) {
                *a = d * q * inv_theta;
            }
        }
        for k in 0..degree {
            let last = k + 1 == degree;
            if last && !want_res {
                for span in &self.rows {
                    let (a, n) = (span.start, span.len());
                    for (zi, &di) in z[a..a + n].iter_mut().zip(&dir[a..a + n]) {
                        *zi += di;
                    }
                }
                break;
            }
            self.apply(&dir, &mut tmp, &mut scratch);
            // z += dir, res −= A dir and the next direction in one pass.
            let (c1, c2) = if last {
                (T::of(1.0), T::ZERO)
            } else {
                let rho_new = 1.0 / (2.0 * sigma - rho);
                let c = (T::of(rho_new * rho), T::of(2.0 * rho_new / delta));
                rho = rho_new;
                c
            };
            for span in &self.rows {
                let (a, n) = (span.start, span.len());
                for ((((zi, di), ri), &ti), &inv) in z[a..a + n]
                    .iter_mut()
                    .zip(&mut dir[a..a + n])
                    .zip(&mut res[a..a + n])
                    .zip(&tmp[a..a + n])
                    .zip(&self.inv_diag[a..a + n])
                {
                    *zi += *di;
                    *ri -= ti;
                    if !last {
                        *di = c1 * *di + c2 * inv * *ri;
                    }
                }
            }
        }
        self.res = res;
        self.dir = dir;
        self.tmp = tmp;
        self.scratch = scratch;
    }
}
