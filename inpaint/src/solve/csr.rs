//! The colour solver of [`super::fill_harmonic_channels`]: a compressed-row 5-point Laplacian
//! over the unknowns, preconditioned by an aggregation (2×2) multigrid W-cycle, plus the dense
//! Cholesky both hierarchies end on.

use super::*;

/// 5-point graph Laplacian on the unknowns; unavailable neighbours drop out (Neumann).
pub(super) fn harmonic_system(
    w: usize,
    h: usize,
    index: &[u32],
    coords: &[(u32, u32)],
    known: &dyn Fn(usize) -> Option<f64>,
) -> (Csr, Vec<f64>) {
    let n = coords.len();
    let mut ptr = Vec::with_capacity(n + 1);
    let mut col = Vec::with_capacity(5 * n);
    let mut val = Vec::with_capacity(5 * n);
    let mut b = vec![0.0; n];
    ptr.push(0);
    for (i, &(cx, cy)) in coords.iter().enumerate() {
        let p = cy as usize * w + cx as usize;
        let mut diag = 0.0;
        let mut row = [(0u32, 0.0f64); 5];
        let mut nr = 0;
        for q in neighbours4(w, h, p) {
            if index[q] != u32::MAX {
                diag += 1.0;
                row[nr] = (index[q], -1.0);
                nr += 1;
            } else if let Some(v) = known(q) {
                diag += 1.0;
                b[i] += v;
            }
        }
        row[nr] = (i as u32, diag);
        nr += 1;
        let row = &mut row[..nr];
        row.sort_unstable_by_key(|e| e.0);
        for &(c, v) in row.iter() {
            col.push(c);
            val.push(v);
        }
        ptr.push(col.len());
    }
    (Csr::new(n, ptr, col, val), b)
}

/// Compressed sparse rows of a symmetric matrix, with its inverse diagonal kept aside.
#[derive(Debug, Clone)]
pub(super) struct Csr {
    pub(super) n: usize,
    pub(super) ptr: Vec<usize>,
    pub(super) col: Vec<u32>,
    pub(super) val: Vec<f64>,
    /// 1 / diagonal, 0 where the diagonal is not positive.
    pub(super) inv_diag: Vec<f64>,
}

impl Csr {
    pub(super) fn new(n: usize, ptr: Vec<usize>, col: Vec<u32>, val: Vec<f64>) -> Self {
        let mut diag = vec![0.0; n];
        for (i, d) in diag.iter_mut().enumerate() {
            for k in ptr[i]..ptr[i + 1] {
                if col[k] as usize == i {
                    *d = val[k];
                }
            }
        }
        let inv_diag = diag
            .iter()
            .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
            .collect();
        Csr {
            n,
            ptr,
            col,
            val,
            inv_diag,
        }
    }

    pub(super) fn matvec(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate().take(self.n) {
            let (s, e) = (self.ptr[i], self.ptr[i + 1]);
            *yi = self.col[s..e]
                .iter()
                .zip(&self.val[s..e])
                .map(|(&j, &a)| a * x[j as usize])
                .sum();
        }
    }

    /// One Gauss-Seidel sweep on `A x = b`, forward or backward.
    pub(super) fn gauss_seidel(&self, b: &[f64], x: &mut [f64], forward: bool) {
        let mut step = |i: usize| {
            let (s, e) = (self.ptr[i], self.ptr[i + 1]);
            // The residual of row i over the whole row, diagonal included, then the
            // update that zeroes it (rows with a non-positive diagonal stay).
            let mut r = b[i];
            for (&j, &a) in self.col[s..e].iter().zip(&self.val[s..e]) {
                r -= a * x[j as usize];
            }
            x[i] += r * self.inv_diag[i];
        };
        if forward {
            (0..self.n).for_each(&mut step);
        } else {
            (0..self.n).rev().for_each(&mut step);
        }
    }
}

pub(super) struct Level {
    pub(super) a: Csr,
    /// Fine unknown → coarse unknown of the next level (empty on the coarsest).
    pub(super) agg: Vec<u32>,
}

pub(super) struct Hierarchy {
    pub(super) levels: Vec<Level>,
    /// Cholesky factor (row-major lower triangle) of the coarsest operator.
    pub(super) chol: Vec<f64>,
}

/// Coarsest size solved densely.
pub(super) const COARSEST: usize = 96;
/// Scale of the coarse-grid correction: piecewise-constant aggregation makes the Galerkin
/// operator about twice too stiff, so the correction is stretched (Braess, Notay).
pub(super) const OVERCORRECT: f64 = 1.8;

impl Hierarchy {
    pub(super) fn build(a: Csr, coords: &[(u32, u32)], w: usize, h: usize) -> Self {
        let mut levels = Vec::new();
        let mut a = a;
        let mut coords = coords.to_vec();
        let (mut w, mut h) = (w, h);
        while a.n > COARSEST && (w > 1 || h > 1) {
            let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
            let mut cmap = vec![u32::MAX; cw * ch];
            let mut ccoords = Vec::new();
            let mut agg = Vec::with_capacity(a.n);
            for &(x, y) in &coords {
                let (cx, cy) = (x / 2, y / 2);
                let c = &mut cmap[cy as usize * cw + cx as usize];
                if *c == u32::MAX {
                    *c = ccoords.len() as u32;
                    ccoords.push((cx, cy));
                }
                agg.push(*c);
            }
            let coarse = galerkin(&a, &agg, ccoords.len());
            levels.push(Level { a, agg });
            a = coarse;
            coords = ccoords;
            w = cw;
            h = ch;
        }
        let chol = cholesky(&a);
        levels.push(Level { a, agg: vec![] });
        Hierarchy { levels, chol }
    }

    /// z = B r, one W-cycle from level `l` (symmetric, so usable as a CG preconditioner).
    pub(super) fn cycle(&self, l: usize, r: &[f64], z: &mut [f64]) {
        let lev = &self.levels[l];
        if l + 1 == self.levels.len() {
            cholesky_solve(&self.chol, lev.a.n, r, z);
            return;
        }
        z.iter_mut().for_each(|v| *v = 0.0);
        lev.a.gauss_seidel(r, z, true);
        let coarse = &self.levels[l + 1].a;
        let nc = coarse.n;
        let mut res = vec![0.0; lev.a.n];
        lev.a.matvec(z, &mut res);
        let mut rc = vec![0.0; nc];
        for i in 0..lev.a.n {
            rc[lev.agg[i] as usize] += r[i] - res[i];
        }
        let mut zc = vec![0.0; nc];
        self.cycle(l + 1, &rc, &mut zc);
        // W-cycle: a second coarse iteration on the coarse residual (not on the fine one,
        // which would cost another fine-level product).
        if l + 2 < self.levels.len() {
            let mut t = vec![0.0; nc];
            coarse.matvec(&zc, &mut t);
            for (ti, ri) in t.iter_mut().zip(&rc) {
                *ti = ri - *ti;
            }
            let mut dz = vec![0.0; nc];
            self.cycle(l + 1, &t, &mut dz);
            for (a, b) in zc.iter_mut().zip(&dz) {
                *a += b;
            }
        }
        for i in 0..lev.a.n {
            z[i] += OVERCORRECT * zc[lev.agg[i] as usize];
        }
        lev.a.gauss_seidel(r, z, false);
    }
}

/// `Pᵀ A P` for piecewise-constant aggregation `agg`.
pub(super) fn galerkin(a: &Csr, agg: &[u32], nc: usize) -> Csr {
    // Fine rows grouped by aggregate (counting sort).
    let mut start = vec![0usize; nc + 1];
    for &c in agg {
        start[c as usize + 1] += 1;
    }
    for i in 0..nc {
        start[i + 1] += start[i];
    }
    let mut members = vec![0u32; a.n];
    let mut fill = start.clone();
    for (i, &c) in agg.iter().enumerate() {
        members[fill[c as usize]] = i as u32;
        fill[c as usize] += 1;
    }
    let mut marker = vec![usize::MAX; nc];
    let mut ptr = Vec::with_capacity(nc + 1);
    let mut col: Vec<u32> = Vec::with_capacity(a.col.len() / 2);
    let mut val: Vec<f64> = Vec::with_capacity(a.col.len() / 2);
    ptr.push(0);
    for c in 0..nc {
        let row_start = col.len();
        for &i in &members[start[c]..start[c + 1]] {
            let i = i as usize;
            for k in a.ptr[i]..a.ptr[i + 1] {
                let cj = agg[a.col[k] as usize];
                let m = marker[cj as usize];
                if m != usize::MAX && m >= row_start {
                    val[m] += a.val[k];
                } else {
                    marker[cj as usize] = col.len();
                    col.push(cj);
                    val.push(a.val[k]);
                }
            }
        }
        ptr.push(col.len());
    }
    Csr::new(nc, ptr, col, val)
}

pub(super) fn cholesky(a: &Csr) -> Vec<f64> {
    let n = a.n;
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        for k in a.ptr[i]..a.ptr[i + 1] {
            m[i * n + a.col[k] as usize] = a.val[k];
        }
    }
    cholesky_dense(m, n)
}

/// Lower Cholesky factor (row-major, in place) of the dense symmetric `m` (n × n).
pub(super) fn cholesky_dense(mut m: Vec<f64>, n: usize) -> Vec<f64> {
    for j in 0..n {
        let mut d = m[j * n + j];
        for k in 0..j {
            d -= m[j * n + k] * m[j * n + k];
        }
        // A semi-definite coarse operator (cannot happen with a boundary) stays finite.
        let d = d.max(1e-300).sqrt();
        m[j * n + j] = d;
        for i in j + 1..n {
            let mut s = m[i * n + j];
            for k in 0..j {
                s -= m[i * n + k] * m[j * n + k];
            }
            m[i * n + j] = s / d;
        }
    }
    m
}

pub(super) fn cholesky_solve(l: &[f64], n: usize, b: &[f64], x: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Preconditioned conjugate gradients from `x` (zero) to relative residual `tol`.
pub(super) fn pcg(
    a: &Csr,
    precond: &dyn Fn(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    tol: f64,
) -> Result<SolveStats, SolveError> {
    let n = a.n;
    let bnorm = dot(b, b).sqrt();
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return Ok(SolveStats::default());
    }
    let mut r = b.to_vec();
    let mut z = vec![0.0; n];
    precond(&r, &mut z);
    let mut p = z.clone();
    let mut ap = vec![0.0; n];
    let mut rz = dot(&r, &z);
    let max_iter = 500;
    for it in 1..=max_iter {
        a.matvec(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        let rel = dot(&r, &r).sqrt() / bnorm;
        if rel < tol {
            return Ok(SolveStats {
                iterations: it,
                residual: rel,
                ..Default::default()
            });
        }
        precond(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    let rel = dot(&r, &r).sqrt() / bnorm;
    out_of_iterations(max_iter, rel)
}
