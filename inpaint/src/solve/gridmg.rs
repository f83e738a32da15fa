//! The height solver's V-cycle (f32) and the f64 conjugate gradients it preconditions.

use super::*;

/// Dense Cholesky factor of a level's operator, with the lattice index of each unknown.
pub(super) struct Coarsest {
    pub(super) idx: Vec<usize>,
    pub(super) chol: Vec<f64>,
}

impl Coarsest {
    pub(super) fn new(lev: &GridLevel<f64>) -> Self {
        let owned;
        let coef = match &lev.op {
            GridOp::Stencil { coef } => coef,
            _ => {
                owned = fine_square_sum(lev, lev.lat, &lev.unk, false, None, None);
                &owned
            }
        };
        let idx: Vec<usize> = lev.lat.span().filter(|&i| lev.unk[i] != 0.0).collect();
        let n = idx.len();
        let mut pos = vec![u32::MAX; lev.lat.len];
        for (k, &i) in idx.iter().enumerate() {
            pos[i] = k as u32;
        }
        let mut m = vec![0.0; n * n];
        for (k, &i) in idx.iter().enumerate() {
            for (o, &c) in coef[NOFF * i..NOFF * i + NOFF].iter().enumerate() {
                let j = (i as isize + lev.lat.off(o)) as usize;
                if pos[j] != u32::MAX {
                    m[k * n + pos[j] as usize] += c;
                }
            }
        }
        Coarsest {
            idx,
            chol: cholesky_dense(m, n),
        }
    }

    pub(super) fn solve<T: Real>(&self, r: &[T], z: &mut [T]) {
        let n = self.idx.len();
        let b: Vec<f64> = self.idx.iter().map(|&i| r[i].f64()).collect();
        let mut x = vec![0.0; n];
        cholesky_solve(&self.chol, n, &b, &mut x);
        z.fill(T::ZERO);
        for (&i, &v) in self.idx.iter().zip(&x) {
            z[i] = T::of(v);
        }
    }
}

/// The V-cycle preconditioner (f32), built from the fine level in f64.
pub(super) struct GridMg {
    pub(super) levels: Vec<GridLevel<f32>>,
    pub(super) coarsest: Coarsest,
}

impl GridMg {
    pub(super) fn build(fine: &GridLevel<f64>) -> Self {
        Self::build_with(fine, true)
    }

    /// `interior`: rows deep inside the hole from the precomputed templates (the same
    /// values; false only to test that).
    pub(super) fn build_with(fine: &GridLevel<f64>, interior: bool) -> Self {
        let mut levels = vec![fine.to_f32()];
        // The last level in f64, for the next Galerkin product and the dense solve, and its
        // interior rows.
        let mut last: Option<GridLevel<f64>> = None;
        let mut deep: Option<Vec<bool>> = None;
        let order = match fine.op {
            GridOp::Laplace { .. } => Order::Harmonic,
            _ => Order::Biharmonic,
        };
        let templates = templates(order);
        // The raster edges the unknowns reach (left, right, top, bottom), and which pixels
        // of the current fine level are available (for the folds).
        let fl = fine.lat;
        let on = |x: usize, y: usize| fine.unk[fl.at(x, y)] != 0.0;
        let edges = [
            (0..fl.h).any(|y| on(0, y)),
            (0..fl.h).any(|y| on(fl.w - 1, y)),
            (0..fl.w).any(|x| on(x, 0)),
            (0..fl.w).any(|x| on(x, fl.h - 1)),
        ];
        let favail = match &fine.op {
            GridOp::Laplace { avail, .. } | GridOp::BiLaplace { avail, .. } => Some(avail),
            // A stencil given as the fine level (tests): everything in the raster.
            _ => None,
        };
        let row = |y: usize| fl.at(0, y)..fl.at(0, y) + fl.w;
        let foldable = edges.iter().any(|&e| e)
            || favail.is_some_and(|a| (0..fl.h).any(|y| a[row(y)].contains(&0.0)));
        let mut avail = vec![false; if foldable { fl.len } else { 0 }];
        if foldable {
            for y in 0..fl.h {
                for i in row(y) {
                    avail[i] = favail.is_none_or(|a| a[i] != 0.0);
                }
            }
        }
        loop {
            let f = last.as_ref().unwrap_or(fine);
            if f.n <= COARSEST || (f.lat.w == 1 && f.lat.h == 1) {
                break;
            }
            let lat = Lattice::new(f.lat.w.div_ceil(2), f.lat.h.div_ceil(2));
            let mut unk = vec![0.0; lat.len];
            for span in &f.rows {
                for i in span.clone().filter(|&i| f.unk[i] != 0.0) {
                    let (x, y) = (i % f.lat.stride - PAD, i / f.lat.stride - PAD);
                    unk[lat.at(x / 2, y / 2)] = 1.0;
                }
            }
            let cdeep = interior_rows(f, deep.as_deref(), lat);
            let template = &templates[(levels.len() - 1).min(templates.len() - 1)];
            let interior =
                (interior && levels.len() <= templates.len()).then_some((&cdeep[..], template));
            // Coarse availability (some child available) and the folds: none at all when
            // every pixel is available and no unknown reaches the raster's edge.
            let fold = if foldable {
                let mut next = vec![false; lat.len];
                for y in 0..f.lat.h {
                    for x in 0..f.lat.w {
                        if avail[f.lat.at(x, y)] {
                            next[lat.at(x / 2, y / 2)] = true;
                        }
                    }
                }
                avail = next;
                Fold::new(lat, &avail, &unk, edges)
            } else {
                None
            };
            let coef = if matches!(f.op, GridOp::Stencil { .. }) {
                galerkin_stencil(f, lat, &unk, interior, fold.as_ref())
            } else {
                fine_square_sum(f, lat, &unk, true, interior, fold.as_ref())
            };
            if let Some(fold) = &fold {
                levels.last_mut().expect("one level").folds = fold.transfer_folds(f, &unk);
            }
            deep = Some(cdeep);
            let fh = f.lat.h;
            let c = GridLevel::new(lat, unk, GridOp::Stencil { coef }, f.smoothing);
            levels.last_mut().expect("one level").transfer = vec![0.0; fh * lat.stride];
            levels.push(c.to_f32());
            last = Some(c);
        }
        let coarsest = Coarsest::new(last.as_ref().unwrap_or(fine));
        GridMg { levels, coarsest }
    }

    /// z = B r, one V-cycle (symmetric: the same Chebyshev polynomial before and after).
    pub(super) fn cycle(
        levels: &mut [GridLevel<f32>],
        coarsest: &Coarsest,
        r: &[f32],
        z: &mut [f32],
    ) {
        let (lev, rest) = levels.split_first_mut().expect("one level");
        if rest.is_empty() {
            coarsest.solve(r, z);
            return;
        }
        z.fill(0.0);
        lev.smooth(r, z, true, true);
        let c = &mut rest[0];
        let mut rc = std::mem::take(&mut c.rhs);
        let mut zc = std::mem::take(&mut c.sol);
        let mut t = std::mem::take(&mut lev.transfer);
        restrict(lev, &lev.res, c, &mut rc, &mut t);
        Self::cycle(rest, coarsest, &rc, &mut zc);
        prolong_add(lev, &rest[0], &zc, z, &mut t);
        lev.transfer = t;
        rest[0].rhs = rc;
        rest[0].sol = zc;
        lev.smooth(r, z, false, false);
    }
}

/// The largest |v| (0 for none; the values are finite), in four lanes.
pub(super) fn abs_max(v: &[f64]) -> f64 {
    let mut m = [0.0f64; 4];
    let c = v.chunks_exact(4);
    let tail = c.remainder().iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    for q in c {
        for k in 0..4 {
            let a = q[k].abs();
            m[k] = if a > m[k] { a } else { m[k] };
        }
    }
    m.iter().fold(tail, |a, &b| a.max(b))
}

/// Dot product in eight interleaved partial sums (vectorisable; a fixed order, so the
/// same on every run).
pub(super) fn dot8(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Preconditioned conjugate gradients on `fine` (f64), preconditioned by `mg`, from x = 0
/// (`x` is resized to the lattice).
pub(super) fn pcg_grid(
    fine: &GridLevel<f64>,
    mg: &mut GridMg,
    b: &[f64],
    x: &mut Vec<f64>,
    stop: Stop,
) -> Result<SolveStats, SolveError> {
    let lat = fine.lat;
    let rows = &fine.rows;
    // Everything is zero off the rows' spans.
    let dotg = |a: &[f64], b: &[f64]| -> f64 {
        rows.iter()
            .map(|s| dot8(&a[s.clone()], &b[s.clone()]))
            .sum()
    };
    let bnorm = dotg(b, b).sqrt();
    x.clear();
    x.resize(lat.len, 0.0);
    if bnorm == 0.0 {
        return Ok(SolveStats::default());
    }
    let (err_tol, res_tol) = match stop {
        Stop::Error(e) => (e, TOLERANCE),
        #[cfg(test)]
        Stop::Residual(t) => (0.0, t),
    };
    let len = lat.len;
    let mut r = b.to_vec();
    let mut z = vec![0.0; len];
    let mut ap = vec![0.0; len];
    let mut scratch = vec![0.0; len];
    let (mut r32, mut z32) = (vec![0.0f32; len], vec![0.0f32; len]);
    let (levels, coarsest) = (&mut mg.levels, &mg.coarsest);
    let mut precond = |r: &[f64], z: &mut [f64]| {
        for s in rows {
            for (a, &b) in r32[s.clone()].iter_mut().zip(&r[s.clone()]) {
                *a = b as f32;
            }
        }
        GridMg::cycle(levels, coarsest, &r32, &mut z32);
        for s in rows {
            for (a, &b) in z[s.clone()].iter_mut().zip(&z32[s.clone()]) {
                *a = b as f64;
            }
        }
    };
    precond(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dotg(&r, &z);
    let mut last_upd = f64::INFINITY;
    let mut worst = 0.0f64;
    let max_iter = 500;
    let mut rel = 1.0;
    for it in 1..=max_iter {
        fine.apply(&p, &mut ap, &mut scratch);
        let pap = dotg(&p, &ap);
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        let mut pmax: f64 = 0.0;
        for s in rows {
            let (ps, aps) = (&p[s.clone()], &ap[s.clone()]);
            for ((xi, ri), (&pi, &ai)) in x[s.clone()]
                .iter_mut()
                .zip(&mut r[s.clone()])
                .zip(ps.iter().zip(aps))
            {
                *xi += alpha * pi;
                *ri -= alpha * ai;
            }
            pmax = pmax.max(abs_max(ps));
        }
        rel = dotg(&r, &r).sqrt() / bnorm;
        // The largest change of any unknown in this step, and the geometric tail of the
        // steps still to come at the slowest contraction seen so far (CG's steps do not
        // shrink evenly: 0.05 to 0.4 per step on the tests).
        let upd = alpha.abs() * pmax;
        if it > 1 {
            worst = worst.max((upd / last_upd).min(0.9));
        }
        last_upd = upd;
        if rel < res_tol || (it > 2 && upd * worst / (1.0 - worst) < err_tol) {
            return Ok(SolveStats {
                iterations: it,
                residual: rel,
                ..Default::default()
            });
        }
        precond(&r, &mut z);
        let rz_new = dotg(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for s in rows {
            for (pi, &zi) in p[s.clone()].iter_mut().zip(&z[s.clone()]) {
                *pi = zi + beta * *pi;
            }
        }
    }
    out_of_iterations(max_iter, rel)
}

/// The fine level of `order` on a w × h raster and its right-hand side: the known values
/// (relative to `offset`) enter as A applied to them, moved to the right.
pub(super) fn grid_system(
    w: usize,
    h: usize,
    values: &[f64],
    unknown: &[bool],
    order: Order,
    offset: f64,
) -> (GridLevel<f64>, Vec<f64>) {
    let lat = Lattice::new(w, h);
    let len = lat.len;
    let s = lat.stride;
    let mut unk = vec![0.0; len];
    let mut avail = vec![0.0; len];
    let mut known = vec![0.0; len];
    for y in 0..h {
        for x in 0..w {
            let (p, i) = (y * w + x, lat.at(x, y));
            if unknown[p] {
                unk[i] = 1.0;
                avail[i] = 1.0;
            } else if values[p].is_finite() {
                avail[i] = 1.0;
                known[i] = values[p] - offset;
            }
        }
    }
    let span = lat.span();
    let mut deg = vec![0.0; len];
    for i in span.clone() {
        deg[i] = avail[i] * (avail[i - 1] + avail[i + 1] + avail[i - s] + avail[i + s]);
    }
    let udeg: Vec<f64> = deg.iter().zip(&unk).map(|(d, u)| d * u).collect();
    let op = match order {
        Order::Harmonic => GridOp::Laplace { udeg, avail },
        Order::Biharmonic => {
            let mut sm = vec![0.0; len];
            for i in span.clone() {
                let touches = unk[i] + unk[i - 1] + unk[i + 1] + unk[i - s] + unk[i + s];
                sm[i] = if avail[i] != 0.0 && touches != 0.0 {
                    1.0
                } else {
                    0.0
                };
            }
            let sdeg = sm.iter().zip(&deg).map(|(a, d)| a * d).collect();
            GridOp::BiLaplace {
                s: sm,
                sdeg,
                udeg,
                avail,
            }
        }
    };
    let lev = GridLevel::new(lat, unk, op, Smoothing::of(order));
    let mut b = vec![0.0; len];
    let mut scratch = vec![0.0; len];
    lev.apply(&known, &mut b, &mut scratch);
    for v in &mut b {
        *v = -*v;
    }
    (lev, b)
}
