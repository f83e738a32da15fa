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

mod csr;
mod galerkin;
mod gridmg;
mod lattice;
#[cfg(test)]
mod tests;
mod transfer;

use csr::*;
use galerkin::*;
use gridmg::*;
use lattice::*;
use transfer::*;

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
/// Default stopping rule of [`fill`]: the estimated remaining error of every unknown, in
/// the units of the values (metres for heights), a tenth of the 1e-4 m the fill must hold.
pub const ERROR_TOLERANCE: f64 = 1e-5;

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
