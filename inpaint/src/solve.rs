//! Harmonic and biharmonic hole filling: the masked values of a raster solved as a Laplace
//! (or bi-Laplace) problem with the known values as Dirichlet boundary.
//!
//! The linear system lives on the unknown pixels only. It is solved by conjugate
//! gradients preconditioned with multigrid whose coarse operators are Galerkin products
//! `Pᵀ A P` (so any mask shape, Neumann edges and the 13-point bi-Laplacian are handled
//! exactly, with no rediscretisation), symmetric Gauss-Seidel smoothing and a dense solve
//! on the coarsest level. The Laplacian uses a W-cycle over 2×2 aggregates; the
//! bi-Laplacian a V-cycle with bilinear prolongation (see [`BiHierarchy`]). Work per
//! iteration is O(unknowns) and the iteration count grows only slowly with the hole
//! size, so a fill costs O(N) in practice. Everything is f64.
//!
//! Pixels whose value is NaN and that are not unknown are *not available*: they are left
//! out of the stencil (a natural, zero-flux boundary). A connected group of unknowns with
//! no available known neighbour has no solution and is an error.

use std::fmt;

/// Which equation the hole satisfies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Δu = 0: the smoothest membrane through the boundary; no over- or undershoot.
    Harmonic,
    /// Δ²u = 0 (minimum of Σ(Δu)²): a thin plate that also continues boundary slopes.
    Biharmonic,
}

/// Why a fill failed.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveError {
    /// A connected group of unknowns touches no known value (first pixel given).
    NoBoundary { x: usize, y: usize },
    /// The iteration did not reach the tolerance (should not happen for valid input).
    NotConverged { iterations: usize, residual: f64 },
}

impl fmt::Display for SolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SolveError::NoBoundary { x, y } => write!(
                f,
                "masked region at ({x}, {y}) has no known value next to it: nothing to fill from"
            ),
            SolveError::NotConverged {
                iterations,
                residual,
            } => write!(
                f,
                "solver stopped after {iterations} iterations at relative residual {residual:.2e}"
            ),
        }
    }
}

impl std::error::Error for SolveError {}

/// Figures about one solve.
#[derive(Debug, Clone, Copy, Default)]
pub struct SolveStats {
    pub unknowns: usize,
    pub iterations: usize,
    pub levels: usize,
    pub residual: f64,
}

/// Relative residual the solver drives to (‖b − Ax‖ / ‖b‖).
pub const TOLERANCE: f64 = 1e-8;

/// Fills `values[i]` for every `unknown[i]` of a `w × h` raster (row-major) in place.
/// Known values that are NaN are unavailable (see the module doc).
pub fn fill(
    w: usize,
    h: usize,
    values: &mut [f64],
    unknown: &[bool],
    order: Order,
) -> Result<SolveStats, SolveError> {
    fill_with(w, h, values, unknown, order, TOLERANCE)
}

/// Harmonic fill of several channels that share the unknowns and the unavailable (NaN)
/// pixels — the colour channels of an image — to relative residual `tol`: the multigrid
/// hierarchy is built once for all of them. The NaN pattern is taken from `chans[0]`.
pub fn fill_harmonic_channels(
    w: usize,
    h: usize,
    chans: &mut [Vec<f64>],
    unknown: &[bool],
    tol: f64,
) -> Result<SolveStats, SolveError> {
    let Some(first) = chans.first() else {
        return Ok(SolveStats::default());
    };
    assert_eq!(unknown.len(), w * h);
    let mut index = vec![u32::MAX; w * h];
    let mut coords = Vec::new();
    for (p, &u) in unknown.iter().enumerate() {
        if u {
            index[p] = coords.len() as u32;
            coords.push(((p % w) as u32, (p / w) as u32));
        }
    }
    let n = coords.len();
    if n == 0 {
        return Ok(SolveStats::default());
    }
    check_boundary(w, h, first, unknown)?;
    let avail: Vec<bool> = first.iter().map(|v| v.is_finite()).collect();
    let mut hier: Option<Hierarchy> = None;
    let mut stats = SolveStats::default();
    for values in chans.iter_mut() {
        assert_eq!(values.len(), w * h);
        let (mut sum, mut cnt) = (0.0, 0usize);
        for p in 0..w * h {
            if !unknown[p] && avail[p] && touches_unknown(w, h, unknown, p) {
                sum += values[p];
                cnt += 1;
            }
        }
        let offset = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
        let known = |p: usize| -> Option<f64> {
            (!unknown[p] && avail[p]).then(|| {
                let v = values[p];
                if v.is_finite() { v - offset } else { 0.0 }
            })
        };
        let (a, b) = harmonic_system(w, h, &index, &coords, &known);
        let hier = hier.get_or_insert_with(|| Hierarchy::build(a, &coords, w, h));
        let mut x = vec![0.0; n];
        let s = pcg(
            &hier.levels[0].a,
            &|r, z| hier.cycle(0, r, z),
            &b,
            &mut x,
            tol,
        )?;
        stats.iterations = stats.iterations.max(s.iterations);
        stats.residual = stats.residual.max(s.residual);
        for (i, &(cx, cy)) in coords.iter().enumerate() {
            values[cy as usize * w + cx as usize] = x[i] + offset;
        }
    }
    stats.unknowns = n;
    stats.levels = hier.map_or(0, |h| h.levels.len());
    Ok(stats)
}

fn fill_with(
    w: usize,
    h: usize,
    values: &mut [f64],
    unknown: &[bool],
    order: Order,
    tol: f64,
) -> Result<SolveStats, SolveError> {
    assert_eq!(values.len(), w * h);
    assert_eq!(unknown.len(), w * h);
    let mut index = vec![u32::MAX; w * h];
    let mut coords = Vec::new();
    for (p, &u) in unknown.iter().enumerate() {
        if u {
            index[p] = coords.len() as u32;
            coords.push(((p % w) as u32, (p / w) as u32));
        }
    }
    let n = coords.len();
    if n == 0 {
        return Ok(SolveStats::default());
    }
    check_boundary(w, h, values, unknown)?;
    // Solve for the offset from the mean boundary value: keeps f64 cancellation away from
    // heights of a few hundred metres.
    let (mut sum, mut cnt) = (0.0, 0usize);
    for p in 0..w * h {
        if !unknown[p] && values[p].is_finite() && touches_unknown(w, h, unknown, p) {
            sum += values[p];
            cnt += 1;
        }
    }
    let offset = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
    let known = |p: usize| -> Option<f64> {
        let v = values[p];
        (!unknown[p] && v.is_finite()).then_some(v - offset)
    };
    let mut x = vec![0.0; n];
    let (stats, levels) = match order {
        Order::Harmonic => {
            let (lap, lap_b) = harmonic_system(w, h, &index, &coords, &known);
            let hier = Hierarchy::build(lap, &coords, w, h);
            (
                pcg(
                    &hier.levels[0].a,
                    &|r, z| hier.cycle(0, r, z),
                    &lap_b,
                    &mut x,
                    tol,
                )?,
                hier.levels.len(),
            )
        }
        Order::Biharmonic => {
            let (a, b) = biharmonic_system(w, h, &index, &coords, &known);
            let hier = BiHierarchy::build(a, &coords, w, h);
            (
                pcg(
                    &hier.levels[0].a,
                    &|r, z| hier.cycle(0, r, z),
                    &b,
                    &mut x,
                    tol,
                )?,
                hier.levels.len(),
            )
        }
    };
    for (i, &(cx, cy)) in coords.iter().enumerate() {
        values[cy as usize * w + cx as usize] = x[i] + offset;
    }
    Ok(SolveStats {
        unknowns: n,
        levels,
        ..stats
    })
}

fn touches_unknown(w: usize, h: usize, unknown: &[bool], p: usize) -> bool {
    let (x, y) = (p % w, p / w);
    (x > 0 && unknown[p - 1])
        || (x + 1 < w && unknown[p + 1])
        || (y > 0 && unknown[p - w])
        || (y + 1 < h && unknown[p + w])
}

fn neighbours4(w: usize, h: usize, p: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (p % w, p / w);
    [
        (x > 0).then(|| p - 1),
        (x + 1 < w).then(|| p + 1),
        (y > 0).then(|| p - w),
        (y + 1 < h).then(|| p + w),
    ]
    .into_iter()
    .flatten()
}

/// Every 4-connected group of unknowns needs at least one available known neighbour.
fn check_boundary(w: usize, h: usize, values: &[f64], unknown: &[bool]) -> Result<(), SolveError> {
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !unknown[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut ok = false;
        while let Some(p) = stack.pop() {
            for q in neighbours4(w, h, p) {
                if unknown[q] {
                    if !seen[q] {
                        seen[q] = true;
                        stack.push(q);
                    }
                } else if values[q].is_finite() {
                    ok = true;
                }
            }
        }
        if !ok {
            return Err(SolveError::NoBoundary {
                x: start % w,
                y: start / w,
            });
        }
    }
    Ok(())
}

/// 5-point graph Laplacian on the unknowns; unavailable neighbours drop out (Neumann).
fn harmonic_system(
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

/// Normal equations of min Σ_p (L u)_p², L the graph Laplacian of the available pixels,
/// over every available pixel p whose row touches an unknown: the 13-point bi-Laplacian
/// away from the boundary, natural (zero-flux) conditions at unavailable pixels. The rows
/// at the unknowns themselves contain the Dirichlet Laplacian, so the system is definite.
fn biharmonic_system(
    w: usize,
    h: usize,
    index: &[u32],
    coords: &[(u32, u32)],
    known: &dyn Fn(usize) -> Option<f64>,
) -> (Csr, Vec<f64>) {
    let n = coords.len();
    let mut b = vec![0.0; n];
    let mut ptr = Vec::with_capacity(n + 1);
    let mut col = Vec::with_capacity(13 * n);
    let mut val = Vec::with_capacity(13 * n);
    ptr.push(0);
    // Row i gathers Σ_p L_pi L_p over the available p ∈ {i} ∪ N4(i) (the only rows of L
    // with a coefficient at i); its entries lie within a 5×5 window around i, kept
    // densely by offset. Unknowns are numbered row-major, so offsets in (dy, dx) order
    // are columns in increasing order.
    let mut acc = [0.0f64; 25];
    let mut hit = [false; 25];
    for (i, &(cx, cy)) in coords.iter().enumerate() {
        let (ix, iy) = (cx as usize, cy as usize);
        let q = iy * w + ix;
        acc.fill(0.0);
        hit.fill(false);
        for p in std::iter::once(q).chain(neighbours4(w, h, q)) {
            let p_unknown = index[p] != u32::MAX;
            let p_known = if p_unknown { None } else { known(p) };
            if !p_unknown && p_known.is_none() {
                continue;
            }
            // Row of the graph Laplacian at p: +1 at unknown neighbours, −deg at p when
            // unknown, constant c from the known ones.
            let mut unk: [(usize, f64); 5] = [(0, 0.0); 5];
            let mut nu = 0;
            let mut c = 0.0;
            let mut deg = 0.0;
            for s in neighbours4(w, h, p) {
                if index[s] != u32::MAX {
                    unk[nu] = (s, 1.0);
                    nu += 1;
                    deg += 1.0;
                } else if let Some(v) = known(s) {
                    c += v;
                    deg += 1.0;
                }
            }
            if p_unknown {
                unk[nu] = (p, -deg);
                nu += 1;
            } else if let Some(v) = p_known {
                c -= deg * v;
            }
            let lpi = if p == q { -deg } else { 1.0 };
            b[i] -= lpi * c;
            for &(s, cs) in &unk[..nu] {
                let (sx, sy) = (s % w, s / w);
                let o = (sy + 2 - iy) * 5 + (sx + 2 - ix);
                acc[o] += lpi * cs;
                hit[o] = true;
            }
        }
        for o in 0..25 {
            if hit[o] {
                let (dx, dy) = (o % 5, o / 5);
                let s = (iy + dy - 2) * w + (ix + dx - 2);
                col.push(index[s]);
                val.push(acc[o]);
            }
        }
        ptr.push(col.len());
    }
    (Csr::new(n, ptr, col, val), b)
}

/// Compressed sparse rows of a symmetric matrix, with its inverse diagonal kept aside.
#[derive(Debug, Clone)]
struct Csr {
    n: usize,
    ptr: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
    /// 1 / diagonal, 0 where the diagonal is not positive.
    inv_diag: Vec<f64>,
}

impl Csr {
    fn new(n: usize, ptr: Vec<usize>, col: Vec<u32>, val: Vec<f64>) -> Self {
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

    fn matvec(&self, x: &[f64], y: &mut [f64]) {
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
    fn gauss_seidel(&self, b: &[f64], x: &mut [f64], forward: bool) {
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

struct Level {
    a: Csr,
    /// Fine unknown → coarse unknown of the next level (empty on the coarsest).
    agg: Vec<u32>,
}

struct Hierarchy {
    levels: Vec<Level>,
    /// Cholesky factor (row-major lower triangle) of the coarsest operator.
    chol: Vec<f64>,
}

/// Coarsest size solved densely.
const COARSEST: usize = 96;
/// Scale of the coarse-grid correction: piecewise-constant aggregation makes the Galerkin
/// operator about twice too stiff, so the correction is stretched (Braess, Notay).
const OVERCORRECT: f64 = 1.8;

impl Hierarchy {
    fn build(a: Csr, coords: &[(u32, u32)], w: usize, h: usize) -> Self {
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
    fn cycle(&self, l: usize, r: &[f64], z: &mut [f64]) {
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

/// One level of the biharmonic hierarchy: its operator and the bilinear prolongation
/// from the next coarser level (fine unknown → up to four weighted coarse unknowns).
struct BiLevel {
    a: Csr,
    prolong: Vec<[(u32, f64); 4]>,
}

/// Multigrid for the bi-Laplacian. Piecewise-constant aggregation (as for the Laplacian)
/// is too crude for a fourth-order operator: its coarse corrections are not smooth enough
/// and CG needed ~85 iterations on the bench. Here the coarse grid is the 2×2-coarsened
/// pixel lattice (a coarse pixel is unknown when any of its four children is), the
/// prolongation is cell-centred bilinear interpolation (weights 9/16, 3/16, 3/16, 1/16;
/// coarse pixels that are not unknown contribute a zero correction), restriction its
/// transpose, and the coarse operators the Galerkin products Pᵀ A P — exact for any mask,
/// NaN pixel or crop edge, no rediscretisation. One V-cycle with symmetric Gauss-Seidel.
struct BiHierarchy {
    levels: Vec<BiLevel>,
    chol: Vec<f64>,
}

/// Gauss-Seidel sweeps before (and, mirrored, after) each coarse correction.
const BI_SWEEPS: usize = 1;

impl BiHierarchy {
    fn build(a: Csr, coords: &[(u32, u32)], w: usize, h: usize) -> Self {
        let mut levels = Vec::new();
        let mut a = a;
        let mut coords = coords.to_vec();
        let (mut w, mut h) = (w, h);
        while a.n > COARSEST && (w > 1 || h > 1) {
            let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
            let mut cmap = vec![u32::MAX; cw * ch];
            let mut ccoords = Vec::new();
            for &(x, y) in &coords {
                let c = &mut cmap[(y / 2) as usize * cw + (x / 2) as usize];
                if *c == u32::MAX {
                    *c = ccoords.len() as u32;
                    ccoords.push((x / 2, y / 2));
                }
            }
            let at = |cx: i64, cy: i64| -> u32 {
                if cx < 0 || cy < 0 || cx >= cw as i64 || cy >= ch as i64 {
                    u32::MAX
                } else {
                    cmap[cy as usize * cw + cx as usize]
                }
            };
            let prolong: Vec<[(u32, f64); 4]> = coords
                .iter()
                .map(|&(x, y)| {
                    let (ix, iy) = ((x / 2) as i64, (y / 2) as i64);
                    // A fine centre lies a quarter coarse pixel from its parent's centre,
                    // towards the neighbour on its side.
                    let nx = if x % 2 == 0 { ix - 1 } else { ix + 1 };
                    let ny = if y % 2 == 0 { iy - 1 } else { iy + 1 };
                    [
                        (at(ix, iy), 9.0 / 16.0),
                        (at(nx, iy), 3.0 / 16.0),
                        (at(ix, ny), 3.0 / 16.0),
                        (at(nx, ny), 1.0 / 16.0),
                    ]
                })
                .collect();
            let coarse = galerkin_bilinear(&a, &prolong, &coords, &ccoords, &cmap, cw);
            levels.push(BiLevel { a, prolong });
            a = coarse;
            coords = ccoords;
            w = cw;
            h = ch;
        }
        let chol = cholesky(&a);
        levels.push(BiLevel { a, prolong: vec![] });
        BiHierarchy { levels, chol }
    }

    /// z = B r, one V-cycle from level `l` (symmetric).
    fn cycle(&self, l: usize, r: &[f64], z: &mut [f64]) {
        let lev = &self.levels[l];
        if l + 1 == self.levels.len() {
            cholesky_solve(&self.chol, lev.a.n, r, z);
            return;
        }
        z.iter_mut().for_each(|v| *v = 0.0);
        for _ in 0..BI_SWEEPS {
            lev.a.gauss_seidel(r, z, true);
        }
        let nc = self.levels[l + 1].a.n;
        let mut res = vec![0.0; lev.a.n];
        lev.a.matvec(z, &mut res);
        let mut rc = vec![0.0; nc];
        for (i, row) in lev.prolong.iter().enumerate() {
            let ri = r[i] - res[i];
            for &(c, wt) in row {
                if c != u32::MAX {
                    rc[c as usize] += wt * ri;
                }
            }
        }
        let mut zc = vec![0.0; nc];
        self.cycle(l + 1, &rc, &mut zc);
        for (zi, row) in z.iter_mut().zip(&lev.prolong) {
            for &(c, wt) in row {
                if c != u32::MAX {
                    *zi += wt * zc[c as usize];
                }
            }
        }
        for _ in 0..BI_SWEEPS {
            lev.a.gauss_seidel(r, z, false);
        }
    }
}

/// `Pᵀ A P` for the bilinear prolongation `prolong` (fine unknown → up to four weighted
/// coarse unknowns). Every operator of the hierarchy couples pixels at most 2 apart in x
/// and in y (the 13-point stencil, then 5×5 coarse stencils: a coarse pixel's bilinear
/// support spans fine pixels 2c − 1 ..= 2c + 2), so the rows are accumulated densely in
/// 5×5 windows indexed by offset, which is much cheaper than a general sparse product.
fn galerkin_bilinear(
    a: &Csr,
    prolong: &[[(u32, f64); 4]],
    coords: &[(u32, u32)],
    ccoords: &[(u32, u32)],
    cmap: &[u32],
    cw: usize,
) -> Csr {
    let nc = ccoords.len();
    let mut dense = vec![0.0f64; nc * 25];
    let mut ap = [0.0f64; 25];
    for (i, &(x, y)) in coords.iter().enumerate() {
        // Row i of A P, by coarse offset from i's parent pixel (within ±2).
        let (px, py) = ((x / 2) as i64, (y / 2) as i64);
        ap.fill(0.0);
        for k in a.ptr[i]..a.ptr[i + 1] {
            let wa = a.val[k];
            for &(j, wj) in &prolong[a.col[k] as usize] {
                if j == u32::MAX {
                    continue;
                }
                let (jx, jy) = ccoords[j as usize];
                let o = (jy as i64 - py + 2) * 5 + (jx as i64 - px + 2);
                ap[o as usize] += wa * wj;
            }
        }
        // Scattered into the rows of the coarse unknowns i prolongs from.
        for &(c, wc) in &prolong[i] {
            if c == u32::MAX {
                continue;
            }
            let (cx, cy) = ccoords[c as usize];
            let (sx, sy) = (px - cx as i64, py - cy as i64);
            let row = &mut dense[c as usize * 25..c as usize * 25 + 25];
            for oy in 0..5i64 {
                let ty = oy + sy;
                if !(0..5).contains(&ty) {
                    continue;
                }
                for ox in 0..5i64 {
                    let tx = ox + sx;
                    let v = ap[(oy * 5 + ox) as usize];
                    if v != 0.0 && (0..5).contains(&tx) {
                        row[(ty * 5 + tx) as usize] += wc * v;
                    }
                }
            }
        }
    }
    let mut ptr = Vec::with_capacity(nc + 1);
    let mut col: Vec<u32> = Vec::with_capacity(nc * 25);
    let mut val: Vec<f64> = Vec::with_capacity(nc * 25);
    ptr.push(0);
    for (c, &(cx, cy)) in ccoords.iter().enumerate() {
        for o in 0..25 {
            let (dx, dy) = ((o % 5) as i64 - 2, (o / 5) as i64 - 2);
            let (tx, ty) = (cx as i64 + dx, cy as i64 + dy);
            if tx < 0 || ty < 0 || tx >= cw as i64 {
                continue;
            }
            let t = ty as usize * cw + tx as usize;
            if t < cmap.len() && cmap[t] != u32::MAX {
                col.push(cmap[t]);
                val.push(dense[c * 25 + o]);
            }
        }
        ptr.push(col.len());
    }
    Csr::new(nc, ptr, col, val)
}

/// `Pᵀ A P` for piecewise-constant aggregation `agg`.
fn galerkin(a: &Csr, agg: &[u32], nc: usize) -> Csr {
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

fn cholesky(a: &Csr) -> Vec<f64> {
    let n = a.n;
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        for k in a.ptr[i]..a.ptr[i + 1] {
            m[i * n + a.col[k] as usize] = a.val[k];
        }
    }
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

fn cholesky_solve(l: &[f64], n: usize, b: &[f64], x: &mut [f64]) {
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

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Preconditioned conjugate gradients from `x` (zero) to relative residual `tol`.
fn pcg(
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
    // Round-off floor: accept a residual that is tight in absolute terms too.
    if rel < 1e-8 {
        return Ok(SolveStats {
            iterations: max_iter,
            residual: rel,
            ..Default::default()
        });
    }
    Err(SolveError::NotConverged {
        iterations: max_iter,
        residual: rel,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
        (0..w * h)
            .map(|p| f((p % w) as f64, (p / w) as f64))
            .collect()
    }

    fn disc(w: usize, h: usize, cx: f64, cy: f64, r: f64) -> Vec<bool> {
        (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f64 - cx, (p / w) as f64 - cy);
                x * x + y * y <= r * r
            })
            .collect()
    }

    #[test]
    fn iterations_stay_low_on_a_large_hole() {
        let (w, h) = (300, 260);
        let truth = field(w, h, |x, y| {
            ((x - 150.0).powi(2) - (y - 130.0).powi(2)) * 1e-3
        });
        let unknown = disc(w, h, 150.0, 130.0, 120.0);
        let mut v: Vec<f64> = truth
            .iter()
            .zip(&unknown)
            .map(|(&t, &u)| if u { 0.0 } else { t })
            .collect();
        let s = fill(w, h, &mut v, &unknown, Order::Harmonic).unwrap();
        assert!(s.iterations < 40, "{s:?}");
        let err = v
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "max error {err}");
    }

    #[test]
    fn biharmonic_reproduces_a_cubic_free_bilaplacian_field() {
        // u = x³ − 3xy² (harmonic, hence biharmonic) and u = x² + y² (Δ²u = 0).
        let (w, h) = (90, 80);
        for f in [
            (|x: f64, y: f64| ((x - 45.0).powi(3) - 3.0 * (x - 45.0) * (y - 40.0).powi(2)) * 1e-4)
                as fn(f64, f64) -> f64,
            |x, y| ((x - 45.0).powi(2) + (y - 40.0).powi(2)) * 1e-2,
        ] {
            let truth = field(w, h, f);
            let unknown = disc(w, h, 45.0, 40.0, 30.0);
            let mut v = truth.clone();
            for (a, &u) in v.iter_mut().zip(&unknown) {
                if u {
                    *a = 0.0;
                }
            }
            let s = fill(w, h, &mut v, &unknown, Order::Biharmonic).unwrap();
            let err = v
                .iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-6, "max error {err} {s:?}");
        }
    }

    #[test]
    fn hole_without_boundary_is_an_error() {
        let (w, h) = (20, 20);
        let unknown = vec![true; w * h];
        let mut v = vec![0.0; w * h];
        assert!(matches!(
            fill(w, h, &mut v, &unknown, Order::Harmonic),
            Err(SolveError::NoBoundary { .. })
        ));
        // Surrounded by unavailable (NaN) pixels only.
        let unknown = disc(w, h, 10.0, 10.0, 4.0);
        let mut v: Vec<f64> = unknown
            .iter()
            .map(|&u| if u { 0.0 } else { f64::NAN })
            .collect();
        assert!(fill(w, h, &mut v, &unknown, Order::Biharmonic).is_err());
    }
}
