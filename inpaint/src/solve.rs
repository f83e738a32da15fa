//! Harmonic and biharmonic hole filling: the masked values of a raster solved as a Laplace
//! (or bi-Laplace) problem with the known values as Dirichlet boundary.
//!
//! [`fill`] (heights) solves on the pixel lattice itself: conjugate gradients
//! preconditioned by a geometric V-cycle whose fine operator is applied matrix-free (one
//! 5-point pass for −Δ, two for the bi-Laplacian Lᵀ L), smoothed by a Chebyshev
//! polynomial; coarse lattices are 2×2-coarsened, the prolongation bilinear and the coarse
//! operators the Galerkin products `Pᵀ A P` as 25-point stencil grids (exact for any mask,
//! NaN pixel or crop edge), smoothed by symmetric Gauss-Seidel, with a dense solve on the
//! coarsest level. It stops when the estimated remaining error of every unknown is below
//! [`ERROR_TOLERANCE`] (metres for heights). [`fill_harmonic_channels`] (colour) keeps the
//! compressed-row hierarchy over 2×2 aggregates with a W-cycle and a relative-residual
//! stop. Work per iteration is O(unknowns) and the iteration count grows only slowly with
//! the hole size, so a fill costs O(N) in practice. CG runs in f64; [`fill`]'s V-cycle
//! runs in f32 (its operators set up in f64), everything else is f64.
//!
//! Pixels whose value is NaN and that are not unknown are *not available*: they are left
//! out of the stencil (a natural, zero-flux boundary). A connected group of unknowns with
//! no available known neighbour has no solution and is an error. Next to such pixels the
//! prolongation moves the weight of coarse parents without an available child onto the
//! pixel's other parents (`Fold`), so the cycle corrects along zero-flux edges too.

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

/// Relative residual ‖b − Ax‖ / ‖b‖ at which [`fill`] stops at the latest (it usually
/// stops earlier, on [`ERROR_TOLERANCE`]).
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
    fill_with(w, h, values, unknown, order, Stop::Error(ERROR_TOLERANCE))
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
    let groups = unbounded_groups(w, h, first, unknown);
    if let Some(orphan) = orphans(w, h, unknown, &groups) {
        let rest = without(unknown, &orphan);
        for c in chans.iter_mut() {
            for (v, _) in c.iter_mut().zip(&orphan).filter(|(_, o)| **o) {
                *v = f64::NAN;
            }
        }
        let stats = fill_harmonic_channels(w, h, chans, &rest, tol)?;
        for c in chans.iter_mut() {
            spread(w, h, c, &orphan)?;
        }
        return Ok(stats);
    }
    check_boundary(w, &groups)?;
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
    stop: Stop,
) -> Result<SolveStats, SolveError> {
    assert_eq!(values.len(), w * h);
    assert_eq!(unknown.len(), w * h);
    let n = unknown.iter().filter(|&&u| u).count();
    if n == 0 {
        return Ok(SolveStats::default());
    }
    let groups = unbounded_groups(w, h, values, unknown);
    if let Some(orphan) = orphans(w, h, unknown, &groups) {
        let rest = without(unknown, &orphan);
        for (v, _) in values.iter_mut().zip(&orphan).filter(|(_, o)| **o) {
            *v = f64::NAN;
        }
        let stats = fill_with(w, h, values, &rest, order, stop)?;
        spread(w, h, values, &orphan)?;
        return Ok(stats);
    }
    check_boundary(w, &groups)?;
    // Solve for the offset from the mean boundary value: keeps f64 cancellation away from
    // heights of a few hundred metres.
    let offset = boundary_mean(w, h, values, unknown);
    let (fine, b) = grid_system(w, h, values, unknown, order, offset);
    let lat = fine.lat;
    let mut x = Vec::new();
    let mut mg = GridMg::build(&fine);
    let stats = pcg_grid(&fine, &mut mg, &b, &mut x, stop)?;
    let levels = mg.levels.len();
    for y in 0..h {
        for xx in 0..w {
            if unknown[y * w + xx] {
                values[y * w + xx] = x[lat.at(xx, y)] + offset;
            }
        }
    }
    Ok(SolveStats {
        unknowns: n,
        levels,
        ..stats
    })
}

/// The end of a CG run that used all `max_iter` iterations at relative residual `rel`.
fn out_of_iterations(max_iter: usize, rel: f64) -> Result<SolveStats, SolveError> {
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

/// The unknowns of the [`unbounded_groups`] that touch another unknown diagonally (`None`
/// when there are none). The 5-point operators cannot reach them, but an 8-connected
/// masked component has them wherever it narrows to a diagonal step between pixels masked
/// for other reasons (another instance, a kept level).
fn orphans(w: usize, h: usize, unknown: &[bool], groups: &[Vec<usize>]) -> Option<Vec<bool>> {
    let mut orphan = vec![false; w * h];
    let mut any = false;
    for g in groups {
        if g.iter().any(|&p| diagonal_unknown(w, h, unknown, p)) {
            any = true;
            for &p in g {
                orphan[p] = true;
            }
        }
    }
    any.then_some(orphan)
}

fn diagonal_unknown(w: usize, h: usize, unknown: &[bool], p: usize) -> bool {
    let (x, y) = ((p % w) as i64, (p / w) as i64);
    [(-1, -1), (1, -1), (-1, 1), (1, 1)]
        .iter()
        .any(|&(dx, dy)| {
            let (nx, ny) = (x + dx, y + dy);
            nx >= 0
                && ny >= 0
                && nx < w as i64
                && ny < h as i64
                && unknown[ny as usize * w + nx as usize]
        })
}

fn without(unknown: &[bool], orphan: &[bool]) -> Vec<bool> {
    unknown.iter().zip(orphan).map(|(&u, &o)| u && !o).collect()
}

/// Gives every `orphan` pixel the mean of its available 8-neighbours, in waves from the
/// solved region inwards (all of a wave from the previous wave's values, so the result
/// does not depend on scan order).
fn spread(w: usize, h: usize, values: &mut [f64], orphan: &[bool]) -> Result<(), SolveError> {
    let mut left: Vec<usize> = (0..w * h).filter(|&p| orphan[p]).collect();
    while !left.is_empty() {
        let wave: Vec<(usize, f64)> = left
            .iter()
            .filter_map(|&p| {
                let (x, y) = ((p % w) as i64, (p / w) as i64);
                let (mut sum, mut n) = (0.0, 0);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if (dx, dy) == (0, 0)
                            || nx < 0
                            || ny < 0
                            || nx >= w as i64
                            || ny >= h as i64
                        {
                            continue;
                        }
                        let v = values[ny as usize * w + nx as usize];
                        if v.is_finite() {
                            sum += v;
                            n += 1;
                        }
                    }
                }
                (n > 0).then(|| (p, sum / n as f64))
            })
            .collect();
        if wave.is_empty() {
            let p = left[0];
            return Err(SolveError::NoBoundary { x: p % w, y: p / w });
        }
        for &(p, v) in &wave {
            values[p] = v;
        }
        left.retain(|&p| !values[p].is_finite());
    }
    Ok(())
}

/// Every 4-connected group of unknowns needs at least one available known neighbour: an
/// error naming the first of the [`unbounded_groups`] left.
fn check_boundary(w: usize, groups: &[Vec<usize>]) -> Result<(), SolveError> {
    match groups.first() {
        Some(g) => Err(SolveError::NoBoundary {
            x: g[0] % w,
            y: g[0] / w,
        }),
        None => Ok(()),
    }
}

/// States of the pixels of a raster on a lattice with a one-pixel border of
/// [`UNAVAILABLE`], so that 4-neighbours need no bounds check.
const UNAVAILABLE: u8 = 0;
const KNOWN: u8 = 1;
const UNKNOWN: u8 = 2;

fn states(w: usize, h: usize, values: &[f64], unknown: &[bool]) -> Vec<u8> {
    let s = w + 2;
    let mut st = vec![UNAVAILABLE; s * (h + 2)];
    for y in 0..h {
        let row = &mut st[(y + 1) * s + 1..(y + 1) * s + 1 + w];
        for ((t, &u), &v) in row.iter_mut().zip(&unknown[y * w..]).zip(&values[y * w..]) {
            *t = if u {
                UNKNOWN
            } else if v.is_finite() {
                KNOWN
            } else {
                UNAVAILABLE
            };
        }
    }
    st
}

/// The 4-connected groups of unknowns without an available known 4-neighbour, each
/// starting with its first pixel in scan order (raster indices).
fn unbounded_groups(w: usize, h: usize, values: &[f64], unknown: &[bool]) -> Vec<Vec<usize>> {
    let mut st = states(w, h, values, unknown);
    let s = w + 2;
    // Visited unknowns are marked in place; a group's pixels are collected (by a second
    // flood, marked again) only when it turns out to have no boundary, which is rare.
    const SEEN: u8 = 3;
    const TAKEN: u8 = 4;
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in s..s * (h + 1) {
        if st[start] != UNKNOWN {
            continue;
        }
        st[start] = SEEN;
        stack.push(start);
        let mut ok = false;
        while let Some(p) = stack.pop() {
            for q in [p - 1, p + 1, p - s, p + s] {
                match st[q] {
                    UNKNOWN => {
                        st[q] = SEEN;
                        stack.push(q);
                    }
                    KNOWN => ok = true,
                    _ => {}
                }
            }
        }
        if !ok {
            let mut group = Vec::new();
            st[start] = TAKEN;
            stack.push(start);
            while let Some(p) = stack.pop() {
                group.push((p / s - 1) * w + p % s - 1);
                for q in [p - 1, p + 1, p - s, p + s] {
                    if st[q] == SEEN {
                        st[q] = TAKEN;
                        stack.push(q);
                    }
                }
            }
            out.push(group);
        }
    }
    out
}

/// The mean of the available known values 4-adjacent to an unknown (0 without any).
fn boundary_mean(w: usize, h: usize, values: &[f64], unknown: &[bool]) -> f64 {
    let st = states(w, h, values, unknown);
    let s = w + 2;
    let (mut sum, mut cnt) = (0.0, 0usize);
    for y in 0..h {
        for x in 0..w {
            let i = (y + 1) * s + x + 1;
            if st[i] == KNOWN
                && (st[i - 1] == UNKNOWN
                    || st[i + 1] == UNKNOWN
                    || st[i - s] == UNKNOWN
                    || st[i + s] == UNKNOWN)
            {
                sum += values[y * w + x];
                cnt += 1;
            }
        }
    }
    if cnt > 0 { sum / cnt as f64 } else { 0.0 }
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
    cholesky_dense(m, n)
}

/// Lower Cholesky factor (row-major, in place) of the dense symmetric `m` (n × n).
fn cholesky_dense(mut m: Vec<f64>, n: usize) -> Vec<f64> {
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
    out_of_iterations(max_iter, rel)
}

// ---------------------------------------------------------------------------------------
// Grid multigrid for `fill` (heights): vectors and operators live on the padded pixel
// lattice of each level, so the fine operator is applied matrix-free as two (bi-Laplace)
// or one (Laplace) 5-point pass that the compiler vectorises, and coarse operators are
// 25-point stencil grids (one coefficient array per offset). Every pass runs only over
// each lattice row's span of unknowns (or of the bi-Laplacian's rows S). CG and its fine
// operator are f64; the V-cycle that preconditions it is f32 (twice the SIMD lanes; it
// only has to be a good approximate inverse), with its setup computed in f64.
// ---------------------------------------------------------------------------------------

/// Border of zeros around every level's lattice: every stencil reaches ±2 pixels, so no
/// stencil needs a bounds check.
const PAD: usize = 2;
/// Offsets of a 5×5 stencil, (dy + 2)·5 + (dx + 2).
const NOFF: usize = 25;
/// Default stopping rule of [`fill`]: the estimated remaining error of every unknown, in
/// the units of the values (metres for heights), a tenth of the 1e-4 m the fill must hold.
pub const ERROR_TOLERANCE: f64 = 1e-5;
/// Chebyshev smoothing steps on the fine level before and after each coarse correction.
const CHEB_DEGREE: usize = 2;

/// The float types the grid solver runs in: f64 for CG, f32 for the V-cycle.
trait Real:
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

fn to<U: Real, T: Real>(v: &[T]) -> Vec<U> {
    v.iter().map(|&x| U::of(x.f64())).collect()
}

/// How [`pcg_grid`] decides it is done.
#[derive(Debug, Clone, Copy)]
enum Stop {
    /// Estimated max-norm error below this (see [`ERROR_TOLERANCE`]), or relative residual
    /// below [`TOLERANCE`], whichever comes first.
    Error(f64),
    /// Relative residual ‖b − Ax‖ / ‖b‖ below this.
    #[cfg(test)]
    Residual(f64),
}

#[derive(Debug, Clone, Copy)]
struct Lattice {
    w: usize,
    h: usize,
    stride: usize,
    len: usize,
}

impl Lattice {
    fn new(w: usize, h: usize) -> Self {
        let stride = w + 2 * PAD;
        Lattice {
            w,
            h,
            stride,
            len: (h + 2 * PAD) * stride,
        }
    }
    fn at(&self, x: usize, y: usize) -> usize {
        (y + PAD) * self.stride + x + PAD
    }
    /// Index of (x, y) for x, y ≥ −PAD (the zero border).
    fn at_i(&self, x: isize, y: isize) -> usize {
        ((y + PAD as isize) * self.stride as isize + x + PAD as isize) as usize
    }
    /// Every pixel of the lattice lies in this index range (with the border columns
    /// between rows, which are zero in every array).
    fn span(&self) -> std::ops::Range<usize> {
        self.at(0, 0)..self.at(self.w - 1, self.h - 1) + 1
    }
    fn off(&self, o: usize) -> isize {
        ((o / 5) as isize - 2) * self.stride as isize + (o % 5) as isize - 2
    }
    /// Per lattice row, the index range from the first to the last pixel where `on` is
    /// non-zero (rows without one are left out), in row order.
    fn rows<T: Real>(&self, on: &[T]) -> Vec<std::ops::Range<usize>> {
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
enum GridOp<T> {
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
struct Smoothing {
    /// The fine level's Chebyshev smoother damps D⁻¹A's eigenvalues in
    /// [λmax / cheb_ratio, λmax].
    cheb_ratio: f64,
    /// Gauss-Seidel sweeps on each coarse level, before and (reversed) after.
    gs_sweeps: usize,
}

impl Smoothing {
    fn of(order: Order) -> Self {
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

struct GridLevel<T> {
    smoothing: Smoothing,
    lat: Lattice,
    /// 1 at the unknowns, 0 elsewhere.
    unk: Vec<T>,
    n: usize,
    op: GridOp<T>,
    inv_diag: Vec<T>,
    /// Upper bound of the spectrum of D⁻¹A (Gershgorin).
    lmax: f64,
    /// The span of unknowns of every row that has one.
    rows: Vec<std::ops::Range<usize>>,
    /// The span of the rows S of every row that has one (bi-Laplace only).
    srows: Vec<std::ops::Range<usize>>,
    // Work arrays (empty on the f64 levels, which only apply their operator).
    res: Vec<T>,
    dir: Vec<T>,
    tmp: Vec<T>,
    scratch: Vec<T>,
    rhs: Vec<T>,
    sol: Vec<T>,
    /// Fine rows × coarse columns, for the separable transfers to the next level.
    transfer: Vec<T>,
    /// The prolongation's folded weights to the next level ([`Fold`]): (fine pixel,
    /// coarse pixel, weight), added to the separable bilinear transfers.
    folds: Vec<(u32, u32, T)>,
}

/// Sum of the four neighbours of every index of `span`, written densely from 0.
#[inline(always)]
fn four<'a, T: Real>(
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
fn terms<const K: usize>(lat: &Lattice, sel: &[usize; K]) -> [(usize, isize); K] {
    sel.map(|o| (o * lat.len, lat.off(o)))
}

/// out[k] = Σ_{(p, d) ∈ terms} coef[p + a + k] · x[a + k + d] for k < out.len(), added in
/// the order of `terms`, the same for every pixel: in blocks of 32, 16, 8 or 4 pixels
/// kept in registers (the last block of a span overlaps the one before and recomputes
/// the same values), one by one in spans shorter than 4.
#[inline(always)]
fn stencil_sum<T: Real>(coef: &[T], terms: &[(usize, isize)], x: &[T], a: usize, out: &mut [T]) {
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
fn stencil_blocks<T: Real, const B: usize>(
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
const ALL: [usize; 25] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A forward Gauss-Seidel row: everything but the two left neighbours in the row, which
/// are updated one by one.
const FORWARD: [usize; 23] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A backward row: everything but the two right neighbours.
const BACKWARD: [usize; 23] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
];
/// A forward row from zero: only the rows above contribute (the two left neighbours are
/// updated one by one, the rest is still zero).
const ABOVE: [usize; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9];

impl GridLevel<f64> {
    /// A level in f64 with its diagonal and spectral bound; no work arrays (see
    /// [`GridLevel::to_f32`]).
    fn new(lat: Lattice, unk: Vec<f64>, op: GridOp<f64>, smoothing: Smoothing) -> Self {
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
    fn to_f32(&self) -> GridLevel<f32> {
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
    fn apply(&self, x: &[T], y: &mut [T], scratch: &mut [T]) {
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
    fn smooth(&mut self, r: &[T], z: &mut [T], zero: bool, want_res: bool) {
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

/// Fine pixel → its coarse bilinear parents: (coarse x, weight) pairs in x (same in y).
/// A fine centre lies a quarter coarse pixel from its parent's centre, towards the
/// neighbour on its side.
#[inline(always)]
fn parents(x: isize) -> [(isize, f64); 2] {
    let p = x.div_euclid(2);
    let nb = if x.rem_euclid(2) == 0 { p - 1 } else { p + 1 };
    [(p, 0.75), (nb, 0.25)]
}

/// The four bilinear parents of fine (x, y) as (coarse x, coarse y, weight), in the order
/// (own, x-neighbour, y-neighbour, diagonal) the transfers and Galerkin products add them.
#[inline(always)]
fn parents_2d(x: isize, y: isize) -> [(isize, isize, f64); 4] {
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
struct Fold {
    clat: Lattice,
    /// By coarse lattice index: no child is available (the border: see above).
    free: Vec<bool>,
}

impl Fold {
    /// The coarse lattice `clat` whose pixels with an available child are `cavail`, with
    /// the free sides `edges` of the border; `None` when no coarse unknown (`cunk`) has a
    /// free neighbour, so nothing folds.
    fn new(clat: Lattice, cavail: &[bool], cunk: &[f64], edges: [bool; 4]) -> Option<Self> {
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

    fn is_free(&self, x: isize, y: isize) -> bool {
        self.free[self.clat.at_i(x, y)]
    }

    /// The four bilinear parents of fine (x, y), as (coarse x, coarse y, weight) in the
    /// order (own, x-neighbour, y-neighbour, diagonal), each free one moved onto a parent
    /// that is not free (the own parent of an available pixel never is). Without a free
    /// parent: the bilinear weights, computed as the separable transfers do.
    #[inline]
    fn parents(&self, x: isize, y: isize) -> [(isize, isize, f64); 4] {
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
    fn touches(&self, x: isize, y: isize) -> bool {
        let [(px, _), (nx, _)] = parents(x);
        let [(py, _), (ny, _)] = parents(y);
        self.is_free(nx, py) || self.is_free(px, ny) || self.is_free(nx, ny)
    }

    /// The weights moved off free parents, for the separable transfers of `f` (which
    /// put them on the free parents, where the coarse mask drops them): (fine pixel, coarse
    /// pixel, weight) for every fine unknown, and target that is unknown (`cunk`).
    fn transfer_folds<T: Real>(&self, f: &GridLevel<f64>, cunk: &[f64]) -> Vec<(u32, u32, T)> {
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
fn restrict<T: Real>(f: &GridLevel<T>, r: &[T], c: &GridLevel<T>, rc: &mut [T], t: &mut [T]) {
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
fn prolong_add<T: Real>(f: &GridLevel<T>, c: &GridLevel<T>, zc: &[T], z: &mut [T], t: &mut [T]) {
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

/// The row and the x range of a lattice row span.
fn row_span(lat: &Lattice, span: &std::ops::Range<usize>) -> (usize, usize, usize) {
    let y = span.start / lat.stride - PAD;
    let x0 = span.start % lat.stride - PAD;
    (y, x0, x0 + span.len())
}

/// Accumulates Σ_rows (Pᵀ r)(Pᵀ r)ᵀ into a 25-point stencil grid, for a fine operator
/// given as a sum of squares of sparse rows r (P bilinear, or the identity).
struct SquareSum<'a> {
    lat: Lattice,
    bilinear: bool,
    coef: Vec<f64>,
    /// Coarse rows that get the interior template afterwards: nothing is added to them.
    deep: &'a [bool],
    /// The prolongation's folds near unavailable pixels (bilinear only).
    fold: Option<&'a Fold>,
}

impl SquareSum<'_> {
    /// One row anchored at fine pixel (ax, ay), entries (fine x, fine y, coefficient):
    /// every entry lies within ±1 of the anchor.
    fn add(&mut self, ax: isize, ay: isize, entries: &[(isize, isize, f64)]) {
        let (cx0, cy0) = if self.bilinear {
            (ax.div_euclid(2), ay.div_euclid(2))
        } else {
            (ax, ay)
        };
        let mut b = [0.0f64; 9];
        for &(fx, fy, c) in entries {
            if let Some(fold) = self.fold.filter(|f| f.touches(fx, fy)) {
                for (qx, qy, w) in fold.parents(fx, fy) {
                    b[((qy - cy0 + 1) * 3 + qx - cx0 + 1) as usize] += w * c;
                }
            } else if self.bilinear {
                let [(y0, _), (y1, _)] = parents(fy);
                let [(x0, _), (x1, _)] = parents(fx);
                let (r0, r1) = ((y0 - cy0 + 1) * 3, (y1 - cy0 + 1) * 3);
                let (c0, c1) = (x0 - cx0 + 1, x1 - cx0 + 1);
                b[(r0 + c0) as usize] += 0.5625 * c;
                b[(r0 + c1) as usize] += 0.1875 * c;
                b[(r1 + c0) as usize] += 0.1875 * c;
                b[(r1 + c1) as usize] += 0.0625 * c;
            } else {
                b[((fy - cy0 + 1) * 3 + fx - cx0 + 1) as usize] += c;
            }
        }
        for a in 0..9 {
            if b[a] == 0.0 {
                continue;
            }
            let ti = self
                .lat
                .at_i(cx0 + (a % 3) as isize - 1, cy0 + (a / 3) as isize - 1);
            if self.deep[ti] {
                continue;
            }
            // Offsets of the window's pixels from pixel a: a 3×3 block of the 5×5 row.
            let row = &mut self.coef[NOFF * ti..NOFF * ti + NOFF];
            let base = (2 - a / 3) * 5 + 2 - a % 3;
            for ey in 0..3 {
                for ex in 0..3 {
                    row[base + ey * 5 + ex] += b[a] * b[ey * 3 + ex];
                }
            }
        }
    }
}

/// The fine operator as a sum of squares, projected by P (bilinear onto the coarse
/// lattice `lat` with unknowns `unk`) or, when `bilinear` is false, as is. Rows of
/// `interior` (coarse pixels, bilinear only) get `template` instead: the fine rows whose
/// every coarse target is such a row are skipped.
fn fine_square_sum(
    f: &GridLevel<f64>,
    lat: Lattice,
    unk: &[f64],
    bilinear: bool,
    interior: Option<(&[bool], &[f64; NOFF])>,
    fold: Option<&Fold>,
) -> Vec<f64> {
    let none = vec![false; if interior.is_some() { 0 } else { lat.len }];
    let deep = interior.map_or(&none[..], |(d, _)| d);
    // Coarse pixels whose 3 × 3 neighbourhood is all interior: a fine row anchored under
    // one of them adds nothing.
    let mut skip = vec![false; if interior.is_some() { lat.len } else { 0 }];
    if interior.is_some() {
        for i in lat.span() {
            skip[i] = (0..9).all(|a| {
                deep[(i as isize + (a / 3 - 1) as isize * lat.stride as isize + (a % 3) as isize
                    - 1) as usize]
            });
        }
    }
    let skipped = |x: usize, y: usize| !skip.is_empty() && skip[lat.at(x / 2, y / 2)];
    let mut acc = SquareSum {
        lat,
        bilinear,
        coef: vec![0.0; NOFF * lat.len],
        deep,
        fold,
    };
    let fl = f.lat;
    let s = fl.stride;
    let fu = &f.unk;
    match &f.op {
        GridOp::Laplace { avail, .. } => {
            // −Δ = Σ over edges of (eₚ − e_q)(eₚ − e_q)ᵀ, restricted to the unknowns.
            for y in 0..fl.h {
                for x in 0..fl.w {
                    let p = fl.at(x, y);
                    if avail[p] == 0.0 || skipped(x, y) {
                        continue;
                    }
                    let (xi, yi) = (x as isize, y as isize);
                    for (q, qx, qy) in [(p + 1, xi + 1, yi), (p + s, xi, yi + 1)] {
                        if avail[q] == 0.0 || fu[p] + fu[q] == 0.0 {
                            continue;
                        }
                        let mut e = [(0, 0, 0.0); 2];
                        let mut k = 0;
                        if fu[p] != 0.0 {
                            e[k] = (xi, yi, 1.0);
                            k += 1;
                        }
                        if fu[q] != 0.0 {
                            e[k] = (qx, qy, -1.0);
                            k += 1;
                        }
                        acc.add(xi, yi, &e[..k]);
                    }
                }
            }
        }
        GridOp::BiLaplace { s: sm, sdeg, .. } => {
            for y in 0..fl.h {
                for x in 0..fl.w {
                    let p = fl.at(x, y);
                    if sm[p] == 0.0 || skipped(x, y) {
                        continue;
                    }
                    let (xi, yi) = (x as isize, y as isize);
                    let mut e = [(0, 0, 0.0); 5];
                    let mut k = 0;
                    for (q, qx, qy) in [
                        (p - 1, xi - 1, yi),
                        (p + 1, xi + 1, yi),
                        (p - s, xi, yi - 1),
                        (p + s, xi, yi + 1),
                    ] {
                        if fu[q] != 0.0 {
                            e[k] = (qx, qy, 1.0);
                            k += 1;
                        }
                    }
                    if fu[p] != 0.0 {
                        e[k] = (xi, yi, -sdeg[p]);
                        k += 1;
                    }
                    acc.add(xi, yi, &e[..k]);
                }
            }
        }
        GridOp::Stencil { .. } | GridOp::Planes { .. } => {
            unreachable!("a stencil level is projected by galerkin_stencil")
        }
    }
    let mut coef = acc.coef;
    if let Some((deep, template)) = interior {
        set_template(&mut coef, lat, deep, template);
    }
    mask_columns(&mut coef, lat, unk, interior.map(|(d, _)| d));
    coef
}

/// Writes `template` into the rows of the `deep` pixels of a stencil grid.
fn set_template(coef: &mut [f64], lat: Lattice, deep: &[bool], template: &[f64; NOFF]) {
    for i in lat.span().filter(|&i| deep[i]) {
        coef[NOFF * i..NOFF * i + NOFF].copy_from_slice(template);
    }
}

/// Pᵀ A P for a stencil level A and bilinear P onto (`lat`, `unk`). A couples pixels at
/// most 2 apart, so Pᵀ A P does too (a coarse pixel's bilinear support spans fine pixels
/// 2c − 1 ..= 2c + 2); rows of A P are gathered in a 5×5 window around the parent.
/// Rows of `interior` (coarse) get `template`; fine rows whose four bilinear parents are
/// all such rows are skipped.
fn galerkin_stencil(
    f: &GridLevel<f64>,
    lat: Lattice,
    unk: &[f64],
    interior: Option<(&[bool], &[f64; NOFF])>,
    fold: Option<&Fold>,
) -> Vec<f64> {
    let GridOp::Stencil { coef } = &f.op else {
        unreachable!("fine operators are projected by fine_square_sum")
    };
    let mut out = vec![0.0; NOFF * lat.len];
    let fl = f.lat;
    // Fine rows within 2 pixels of a pixel with a folded parent take the general path.
    let near: Vec<bool> = match fold {
        None => Vec::new(),
        Some(fd) => {
            let mut t = vec![false; fl.len];
            for y in 0..fl.h {
                for x in 0..fl.w {
                    let i = fl.at(x, y);
                    t[i] = f.unk[i] != 0.0 && fd.touches(x as isize, y as isize);
                }
            }
            let s = fl.stride;
            let dilate = |t: &[bool], step: usize| -> Vec<bool> {
                let mut d = t.to_vec();
                for i in 2 * step..fl.len - 2 * step {
                    d[i] = (0..5).any(|k| t[i + k * step - 2 * step]);
                }
                d
            };
            dilate(&dilate(&t, 1), s)
        }
    };
    let deep = |c: usize| interior.is_some_and(|(d, _)| d[c]);
    // By the parity of a fine coordinate: for each stencil offset −2 ..= 2, its two
    // bilinear parents as offsets (0 ..= 4) from the pixel's own parent − 2.
    let targets: [[(usize, usize); 5]; 2] = std::array::from_fn(|par| {
        std::array::from_fn(|d| {
            let x = par as isize + d as isize - 2;
            let [(c0, _), (c1, _)] = parents(x);
            ((c0 + 2) as usize, (c1 + 2) as usize)
        })
    });
    for y in 0..fl.h {
        for x in 0..fl.w {
            let i = fl.at(x, y);
            if f.unk[i] == 0.0 {
                continue;
            }
            let (xi, yi) = (x as isize, y as isize);
            let (px, py) = (xi.div_euclid(2), yi.div_euclid(2));
            if interior.is_some() {
                let [(y0, _), (y1, _)] = parents(yi);
                let [(x0, _), (x1, _)] = parents(xi);
                if deep(lat.at_i(x0, y0))
                    && deep(lat.at_i(x1, y0))
                    && deep(lat.at_i(x0, y1))
                    && deep(lat.at_i(x1, y1))
                {
                    continue;
                }
            }
            // Row i of A P, by coarse offset from i's parent (folds keep every target among
            // the coupled pixel's own parents, so within ±2 of i's parent). Coarse pixels that are not
            // unknown are masked out of the result afterwards (`mask_columns`).
            let mut ap = [0.0f64; NOFF];
            let row = &coef[NOFF * i..NOFF * i + NOFF];
            let (tx, ty) = (&targets[(xi & 1) as usize], &targets[(yi & 1) as usize]);
            if let Some(fd) = fold.filter(|_| near[i]) {
                // A folded parent within reach: each coupled pixel's own parents.
                for (o, &a) in row.iter().enumerate() {
                    if a == 0.0 {
                        continue;
                    }
                    let (jx, jy) = (xi + (o % 5) as isize - 2, yi + (o / 5) as isize - 2);
                    for (qx, qy, w) in fd.parents(jx, jy) {
                        ap[((qy - py + 2) * 5 + qx - px + 2) as usize] += w * a;
                    }
                }
            } else {
                for (dy, &(oy0, oy1)) in ty.iter().enumerate() {
                    let (oy0, oy1) = (oy0 * 5, oy1 * 5);
                    for (dx, &(ox0, ox1)) in tx.iter().enumerate() {
                        let a = row[dy * 5 + dx];
                        if a == 0.0 {
                            continue;
                        }
                        ap[oy0 + ox0] += 0.5625 * a;
                        ap[oy0 + ox1] += 0.1875 * a;
                        ap[oy1 + ox0] += 0.1875 * a;
                        ap[oy1 + ox1] += 0.0625 * a;
                    }
                }
            }
            let own = match fold.filter(|fd| fd.touches(xi, yi)) {
                Some(fd) => fd.parents(xi, yi),
                None => parents_2d(xi, yi),
            };
            for (cx, cy, wc) in own {
                let ci = lat.at_i(cx, cy);
                if unk[ci] == 0.0 || deep(ci) {
                    continue;
                }
                let (sx, sy) = (px - cx, py - cy);
                let row = &mut out[NOFF * ci..NOFF * ci + NOFF];
                // Window offsets relative to c: shifted by (sx, sy) ∈ {−1, 0, 1}²; what
                // falls outside is zero (the support argument above; a fold target is one
                // of i's own parents, so i lies in its bilinear support too).
                for oy in 0..5isize {
                    let ty = oy + sy;
                    if !(0..5).contains(&ty) {
                        continue;
                    }
                    for ox in 0..5isize {
                        let tx = ox + sx;
                        let v = ap[(oy * 5 + ox) as usize];
                        if (0..5).contains(&tx) {
                            row[(ty * 5 + tx) as usize] += wc * v;
                        } else {
                            debug_assert!(v == 0.0);
                        }
                    }
                }
            }
        }
    }
    if let Some((deep, template)) = interior {
        set_template(&mut out, lat, deep, template);
    }
    mask_columns(&mut out, lat, unk, interior.map(|(d, _)| d));
    out
}

/// The coarse pixels of `lat` whose Galerkin row is the interior template, from the fine
/// level `f` and its own interior rows `fine_deep` (`None` on the finest level).
///
/// Finest level: the row of coarse pixel c sums the fine rows (Laplacian rows of S, or
/// edges) that reach c's bilinear support, fine pixels 2c − 1 ..= 2c + 2; each depends only
/// on which of its pixels and their neighbours are unknown. So when every fine pixel of
/// 2c − 3 ..= 2c + 4 (in x and y) is unknown, the row is the same as anywhere deep inside a
/// hole — and it couples only to unknowns, so no column is masked. Coarser: the row of c
/// depends only on the fine rows 2c − 1 ..= 2c + 2; when they are all interior, so is c's.
/// Either way the row equals the template bit for bit (same terms in the same order).
fn interior_rows(f: &GridLevel<f64>, fine_deep: Option<&[bool]>, lat: Lattice) -> Vec<bool> {
    let fl = f.lat;
    let mut deep = vec![false; lat.len];
    let (lo, hi) = if fine_deep.is_some() { (1, 2) } else { (3, 4) };
    // Fine pixels (lattice index) that qualify: unknown, or interior one level down.
    let ok = |i: usize| match fine_deep {
        Some(d) => d[i],
        None => f.unk[i] != 0.0,
    };
    // run[i]: how many qualifying pixels end at i along the row.
    let mut run = vec![0u32; fl.len];
    for y in 0..fl.h {
        let mut n = 0;
        for x in 0..fl.w {
            let i = fl.at(x, y);
            n = if ok(i) { n + 1 } else { 0 };
            run[i] = n;
        }
    }
    let need = (lo + hi + 1) as u32;
    for cy in 0..lat.h {
        for cx in 0..lat.w {
            let (x1, y0, y1) = (2 * cx + hi, (2 * cy) as isize - lo as isize, 2 * cy + hi);
            if x1 >= fl.w || y0 < 0 || y1 >= fl.h {
                continue;
            }
            deep[lat.at(cx, cy)] = (y0 as usize..=y1).all(|y| run[fl.at(x1, y)] >= need);
        }
    }
    deep
}

/// The Galerkin rows deep inside a hole, level by level (index 0: the first coarse
/// level), computed once per order on a small all-unknown raster by the same code.
fn templates(order: Order) -> &'static [[f64; NOFF]] {
    static HARMONIC: std::sync::OnceLock<Vec<[f64; NOFF]>> = std::sync::OnceLock::new();
    static BIHARMONIC: std::sync::OnceLock<Vec<[f64; NOFF]>> = std::sync::OnceLock::new();
    let cell = match order {
        Order::Harmonic => &HARMONIC,
        Order::Biharmonic => &BIHARMONIC,
    };
    cell.get_or_init(|| {
        // 16 × 16 with a known ring: coarse pixel (4, 4) of the 8 × 8 coarse lattice is
        // interior (fine 5 ..= 12 unknown).
        let n = 16;
        let unknown: Vec<bool> = (0..n * n)
            .map(|p| (1..n - 1).contains(&(p % n)) && (1..n - 1).contains(&(p / n)))
            .collect();
        let values = vec![0.0; n * n];
        let (fine, _) = grid_system(n, n, &values, &unknown, order, 0.0);
        let lat = Lattice::new(n / 2, n / 2);
        let mut unk = vec![0.0; lat.len];
        for y in 0..n / 2 {
            for x in 0..n / 2 {
                unk[lat.at(x, y)] = 1.0;
            }
        }
        let coef = fine_square_sum(&fine, lat, &unk, true, None, None);
        let at = lat.at(4, 4);
        let mut out =
            vec![<[f64; NOFF]>::try_from(&coef[NOFF * at..NOFF * at + NOFF]).expect("row")];
        // Deeper: a 12 × 12 stencil level whose rows are all the template above; the row of
        // coarse pixel (3, 3) sums fine rows 5 ..= 8 only.
        let (fl, cl) = (Lattice::new(12, 12), Lattice::new(6, 6));
        let mut funk = vec![0.0; fl.len];
        for i in fl
            .span()
            .filter(|i| (i % fl.stride) >= PAD && (i % fl.stride) < PAD + 12)
        {
            funk[i] = 1.0;
        }
        let mut cunk = vec![0.0; cl.len];
        for y in 0..6 {
            for x in 0..6 {
                cunk[cl.at(x, y)] = 1.0;
            }
        }
        let smoothing = Smoothing::of(order);
        for _ in 1..24 {
            let last = *out.last().expect("one template");
            let mut coef = vec![0.0; NOFF * fl.len];
            for i in fl.span().filter(|&i| funk[i] != 0.0) {
                coef[NOFF * i..NOFF * i + NOFF].copy_from_slice(&last);
            }
            let f = GridLevel::new(fl, funk.clone(), GridOp::Stencil { coef }, smoothing);
            let c = galerkin_stencil(&f, cl, &cunk, None, None);
            let at = cl.at(3, 3);
            out.push(c[NOFF * at..NOFF * at + NOFF].try_into().expect("row"));
        }
        out
    })
}

/// Zeroes the coefficients of a stencil grid that couple to pixels that are not unknown
/// (the masked prolongation, applied after accumulating with the plain one). Interior
/// rows couple to unknowns only (see [`interior_rows`]) and are skipped.
fn mask_columns(coef: &mut [f64], lat: Lattice, unk: &[f64], interior: Option<&[bool]>) {
    for i in lat.span() {
        if unk[i] == 0.0 || interior.is_some_and(|d| d[i]) {
            continue;
        }
        for (o, c) in coef[NOFF * i..NOFF * i + NOFF].iter_mut().enumerate() {
            if unk[(i as isize + lat.off(o)) as usize] == 0.0 {
                *c = 0.0;
            }
        }
    }
}

/// Dense Cholesky factor of a level's operator, with the lattice index of each unknown.
struct Coarsest {
    idx: Vec<usize>,
    chol: Vec<f64>,
}

impl Coarsest {
    fn new(lev: &GridLevel<f64>) -> Self {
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

    fn solve<T: Real>(&self, r: &[T], z: &mut [T]) {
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
struct GridMg {
    levels: Vec<GridLevel<f32>>,
    coarsest: Coarsest,
}

impl GridMg {
    fn build(fine: &GridLevel<f64>) -> Self {
        Self::build_with(fine, true)
    }

    /// `interior`: rows deep inside the hole from the precomputed templates (the same
    /// values; false only to test that).
    fn build_with(fine: &GridLevel<f64>, interior: bool) -> Self {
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
    fn cycle(levels: &mut [GridLevel<f32>], coarsest: &Coarsest, r: &[f32], z: &mut [f32]) {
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
fn abs_max(v: &[f64]) -> f64 {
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
fn dot8(a: &[f64], b: &[f64]) -> f64 {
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
fn pcg_grid(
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
fn grid_system(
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
        assert!(err < ERROR_TOLERANCE, "max error {err}");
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
            let tight = |v: &mut Vec<f64>| {
                fill_with(w, h, v, &unknown, Order::Biharmonic, Stop::Residual(1e-12))
            };
            let mut exact = v.clone();
            let s = fill(w, h, &mut v, &unknown, Order::Biharmonic).unwrap();
            tight(&mut exact).unwrap();
            let max_err = |v: &[f64]| {
                v.iter()
                    .zip(&truth)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            };
            // The default stop is within its error bound, the converged solve exact.
            assert!(
                max_err(&v) < ERROR_TOLERANCE,
                "max error {} {s:?}",
                max_err(&v)
            );
            assert!(max_err(&exact) < 1e-9, "max error {}", max_err(&exact));
        }
    }

    /// Holes along zero-flux edges — the raster's edge (one side, a corner, the full
    /// width) and a NaN block — converge in about as many iterations as enclosed holes
    /// (the prolongation folds, [`Fold`]), to the converged solution, and a cubic field
    /// symmetric about the raster edges it reaches (half a pixel beyond the edge pixel,
    /// where the zero-flux edge mirrors) comes back to the error tolerance. Without the
    /// folds: 32 biharmonic iterations on the top edge, 125 biharmonic and 11 harmonic
    /// beside the NaN block, 500+ on a NaN-side hole 4 times larger.
    #[test]
    fn holes_on_zero_flux_edges_converge_like_enclosed_ones() {
        let (w, h) = (120, 90);
        // Every polynomial of degree ≤ 3 is biharmonic, on the lattice too.
        type Field = fn(f64, f64) -> f64;
        type Hole = fn(usize, usize) -> bool;
        let cases: [(&str, Hole, Field, bool); 4] = [
            (
                "top edge",
                |x, y| (20..90).contains(&x) && y < 50,
                |x, y| {
                    let b = y + 0.5;
                    1e-2 * b * b + 2e-5 * (x - 50.0).powi(3) - 3e-4 * (x - 50.0) * b * b + 1.5
                },
                true,
            ),
            (
                "top-left corner",
                |x, y| x < 70 && y < 50,
                |x, y| 1e-2 * (y + 0.5).powi(2) + 2e-3 * (x + 0.5).powi(2) + 1.5,
                true,
            ),
            (
                "full width",
                |_, y| (10..40).contains(&y),
                |_, y| 1e-4 * (y - 25.0).powi(3) + 1.5,
                true,
            ),
            (
                // Rows 20..40 are NaN (no surface) over the hole's width.
                "beside a NaN block",
                |x, y| (10..110).contains(&x) && (40..80).contains(&y),
                |x, y| (x / 17.0).sin() + 0.5 * (y / 13.0).cos(),
                false,
            ),
        ];
        for (name, hole, f, symmetric) in cases {
            let truth: Vec<f64> = (0..w * h)
                .map(|p| f((p % w) as f64, (p / w) as f64))
                .collect();
            let unknown: Vec<bool> = (0..w * h).map(|p| hole(p % w, p / w)).collect();
            let v0: Vec<f64> = (0..w * h)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    if unknown[p] {
                        0.0
                    } else if !symmetric && (10..110).contains(&x) && (20..40).contains(&y) {
                        f64::NAN
                    } else {
                        truth[p]
                    }
                })
                .collect();
            for (order, max_iter) in [(Order::Biharmonic, 20), (Order::Harmonic, 10)] {
                let mut v = v0.clone();
                let s = fill(w, h, &mut v, &unknown, order).unwrap();
                assert!(s.iterations < max_iter, "{name} {order:?}: {s:?}");
                let mut exact = v0.clone();
                fill_with(w, h, &mut exact, &unknown, order, Stop::Residual(1e-12)).unwrap();
                let dev = |a: &[f64], b: &[f64]| {
                    (0..w * h)
                        .filter(|&p| unknown[p])
                        .map(|p| (a[p] - b[p]).abs())
                        .fold(0.0, f64::max)
                };
                let d = dev(&v, &exact);
                assert!(
                    d < 2.0 * ERROR_TOLERANCE,
                    "{name} {order:?}: {d} from converged"
                );
                if symmetric && order == Order::Biharmonic {
                    let e = dev(&v, &truth);
                    assert!(e < 2.0 * ERROR_TOLERANCE, "{name}: max error {e} {s:?}");
                }
            }
        }
    }

    /// A rough field (a bench-like terrain plus noise), several holes of different sizes,
    /// unavailable (NaN) pixels and a hole on the raster edge: the default error-based stop
    /// lands within ERROR_TOLERANCE of the converged solution of the same system.
    #[test]
    fn error_stop_is_within_its_tolerance_of_the_converged_solve() {
        let (w, h) = (260, 180);
        let mut seed = 1u64;
        let mut noise = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let field: Vec<f64> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f64, (p / w) as f64);
                300.0 + 2.0 * (x / 15.0).sin() * (y / 20.0).cos() + 0.002 * x + 0.05 * noise()
            })
            .collect();
        let mut unknown = disc(w, h, 80.0, 90.0, 50.0);
        for (p, u) in unknown.iter_mut().enumerate() {
            let (x, y) = (p % w, p / w);
            *u |= (150..250).contains(&x) && (20..60).contains(&y);
            *u |= x < 12 && (100..140).contains(&y);
            *u |= (180..200).contains(&x) && (120..175).contains(&y);
        }
        for order in [Order::Harmonic, Order::Biharmonic] {
            let mut v: Vec<f64> = field
                .iter()
                .zip(&unknown)
                .enumerate()
                .map(|(p, (&f, &u))| {
                    let (x, y) = (p % w, p / w);
                    if u {
                        0.0
                    } else if (60..70).contains(&x) && (135..150).contains(&y) {
                        f64::NAN
                    } else {
                        f
                    }
                })
                .collect();
            let mut exact = v.clone();
            let s = fill(w, h, &mut v, &unknown, order).unwrap();
            fill_with(w, h, &mut exact, &unknown, order, Stop::Residual(1e-13)).unwrap();
            let diff = v
                .iter()
                .zip(&exact)
                .zip(&unknown)
                .filter(|(_, u)| **u)
                .map(|((a, b), _)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(diff < ERROR_TOLERANCE, "{order:?}: {diff} {s:?}");
        }
    }

    /// The Galerkin rows deep inside a hole are written from templates instead of being
    /// summed: every coarse operator is bit-identical to the summed one (holes of several
    /// shapes, NaN pixels, a hole on the raster edge, both orders).
    #[test]
    fn interior_templates_match_the_summed_galerkin_rows() {
        let (w, h) = (150, 110);
        let mut unknown = disc(w, h, 60.0, 55.0, 40.0);
        for (p, u) in unknown.iter_mut().enumerate() {
            let (x, y) = (p % w, p / w);
            *u |= (90..148).contains(&x) && (10..40).contains(&y);
            *u |= (100..125).contains(&x) && (30..105).contains(&y);
            *u |= x < 20 && (80..110).contains(&y);
            *u &= !((50..54).contains(&x) && (50..70).contains(&y));
        }
        let v: Vec<f64> = (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                if unknown[p] {
                    0.0
                } else if (30..34).contains(&x) && (10..14).contains(&y) {
                    f64::NAN
                } else {
                    (x as f64 * 0.1).sin() + 0.01 * y as f64
                }
            })
            .collect();
        for order in [Order::Harmonic, Order::Biharmonic] {
            let (fine, _) = grid_system(w, h, &v, &unknown, order, 0.0);
            let (a, b) = (GridMg::build(&fine), GridMg::build_with(&fine, false));
            assert!(a.levels.len() >= 4, "{order:?}: {} levels", a.levels.len());
            let deep = interior_rows(&fine, None, a.levels[1].lat);
            let n = deep.iter().filter(|&&d| d).count();
            assert!(n > 500, "{order:?}: {n} interior rows on level 1");
            for (k, (la, lb)) in a.levels.iter().zip(&b.levels).enumerate().skip(1) {
                let (GridOp::Planes { coef: ca }, GridOp::Planes { coef: cb }) = (&la.op, &lb.op)
                else {
                    panic!("level {k} is not a stencil");
                };
                let same = ca.iter().zip(cb).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{order:?}: level {k} differs");
            }
            assert_eq!(a.coarsest.chol.len(), b.coarsest.chol.len());
            let same = a.coarsest.chol.iter().zip(&b.coarsest.chol);
            assert!(same.into_iter().all(|(x, y)| x.to_bits() == y.to_bits()));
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

    /// A group of unknowns linked to the rest of its component only diagonally, with
    /// unavailable (other-masked) pixels on its four sides: it used to fail the whole
    /// component ("no known value next to it", seen on a 240 × 160 m port); now it takes
    /// its solved 8-neighbours' mean, and the rest of the solve is unchanged.
    #[test]
    fn diagonally_attached_pixels_are_filled_from_their_neighbours() {
        let (w, h) = (24, 24);
        let plane = |x: usize, y: usize| 3.0 + 0.25 * x as f64 - 0.5 * y as f64;
        let block = |x: usize, y: usize| (6..13).contains(&x) && (6..13).contains(&y);
        // (13, 13) touches the block's corner (12, 12) diagonally; its 4-neighbours are
        // masked for another reason (NaN).
        let nan = |x: usize, y: usize| matches!((x, y), (12, 13) | (14, 13) | (13, 12) | (13, 14));
        for order in [Order::Harmonic, Order::Biharmonic] {
            let mut unknown = vec![false; w * h];
            let mut v = vec![0.0; w * h];
            for y in 0..h {
                for x in 0..w {
                    let p = y * w + x;
                    unknown[p] = block(x, y) || (x, y) == (13, 13);
                    v[p] = if unknown[p] {
                        0.0
                    } else if nan(x, y) {
                        f64::NAN
                    } else {
                        plane(x, y)
                    };
                }
            }
            let mut alone = v.clone();
            let block_only: Vec<bool> = (0..w * h).map(|p| block(p % w, p / w)).collect();
            alone[13 * w + 13] = f64::NAN;
            fill(w, h, &mut alone, &block_only, order).unwrap();
            fill(w, h, &mut v, &unknown, order).unwrap();
            for p in (0..w * h).filter(|&p| block_only[p]) {
                assert_eq!(
                    v[p].to_bits(),
                    alone[p].to_bits(),
                    "{order:?}: the block changed"
                );
            }
            // Its available 8-neighbours: (12, 12) (solved), (14, 12), (12, 14), (14, 14).
            let want = (v[12 * w + 12] + plane(14, 12) + plane(12, 14) + plane(14, 14)) / 4.0;
            assert!(
                (v[13 * w + 13] - want).abs() < 1e-4,
                "{order:?}: {}",
                v[13 * w + 13]
            );
        }
    }
}
