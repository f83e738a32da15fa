//! Coarse operators of the height solver: the Galerkin products `Pᵀ A P` as 25-point
//! stencil grids, exact for any mask, NaN pixel or crop edge.

use super::*;
/// The row and the x range of a lattice row span.
pub(super) fn row_span(lat: &Lattice, span: &std::ops::Range<usize>) -> (usize, usize, usize) {
    let y = span.start / lat.stride - PAD;
    let x0 = span.start % lat.stride - PAD;
    (y, x0, x0 + span.len())
}

/// Accumulates Σ_rows (Pᵀ r)(Pᵀ r)ᵀ into a 25-point stencil grid, for a fine operator
/// given as a sum of squares of sparse rows r (P bilinear, or the identity).
pub(super) struct SquareSum<'a> {
    pub(super) lat: Lattice,
    pub(super) bilinear: bool,
    pub(super) coef: Vec<f64>,
    /// Coarse rows that get the interior template afterwards: nothing is added to them.
    pub(super) deep: &'a [bool],
    /// The prolongation's folds near unavailable pixels (bilinear only).
    pub(super) fold: Option<&'a Fold>,
}

impl SquareSum<'_> {
    /// One row anchored at fine pixel (ax, ay), entries (fine x, fine y, coefficient):
    /// every entry lies within ±1 of the anchor.
    pub(super) fn add(&mut self, ax: isize, ay: isize, entries: &[(isize, isize, f64)]) {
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
pub(super) fn fine_square_sum(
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
pub(super) fn set_template(coef: &mut [f64], lat: Lattice, deep: &[bool], template: &[f64; NOFF]) {
    for i in lat.span().filter(|&i| deep[i]) {
        coef[NOFF * i..NOFF * i + NOFF].copy_from_slice(template);
    }
}

/// Pᵀ A P for a stencil level A and bilinear P onto (`lat`, `unk`). A couples pixels at
/// most 2 apart, so Pᵀ A P does too (a coarse pixel's bilinear support spans fine pixels
/// 2c − 1 ..= 2c + 2); rows of A P are gathered in a 5×5 window around the parent.
/// Rows of `interior` (coarse) get `template`; fine rows whose four bilinear parents are
/// all such rows are skipped.
pub(super) fn galerkin_stencil(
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
pub(super) fn interior_rows(
    f: &GridLevel<f64>,
    fine_deep: Option<&[bool]>,
    lat: Lattice,
) -> Vec<bool> {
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
pub(super) fn templates(order: Order) -> &'static [[f64; NOFF]] {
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
pub(super) fn mask_columns(coef: &mut [f64], lat: Lattice, unk: &[f64], interior: Option<&[bool]>) {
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
