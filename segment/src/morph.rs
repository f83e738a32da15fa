//! Grey-scale morphology and connected components on whole patches.
//!
//! The ground estimate is a grey-scale opening (erosion then dilation) with a flat square
//! window larger than the largest occluder: everything narrower than the window is cut
//! away, planes and large flat areas pass unchanged (the opening of a linear function is
//! exact; the patch is extended by reflection so this holds up to its border). Under
//! an object the estimate can exceed the true ground by at most the ground's rise across
//! the object. Min and max filters use van Herk
//! / Gil-Werman, three comparisons per pixel whatever the window, separably (rows, then
//! columns processed as whole rows so the inner loops vectorise).

use deocclude::raster::HeightMap;

#[derive(Clone, Copy)]
enum Op {
    Min,
    Max,
}

impl Op {
    #[inline(always)]
    fn f(self, a: f32, b: f32) -> f32 {
        match self {
            Op::Min => a.min(b),
            Op::Max => a.max(b),
        }
    }
    fn neutral(self) -> f32 {
        match self {
            Op::Min => f32::INFINITY,
            Op::Max => f32::NEG_INFINITY,
        }
    }
}

/// van Herk / Gil-Werman along one row: `out[i] = op(x[i−r ..= i+r])`, the window clipped
/// to the row (outside values are the operation's neutral element).
fn herk_1d(x: &[f32], r: usize, op: Op, g: &mut Vec<f32>, h: &mut Vec<f32>, out: &mut [f32]) {
    let n = x.len();
    let k = 2 * r + 1;
    let m = (n + 2 * r).div_ceil(k) * k;
    // g holds the extended row first, then its block-wise prefix; h the suffix.
    g.clear();
    g.resize(m, op.neutral());
    g[r..r + n].copy_from_slice(x);
    h.clear();
    h.extend_from_slice(g);
    for b in (0..m).step_by(k) {
        for i in b + 1..b + k {
            g[i] = op.f(g[i - 1], g[i]);
        }
        for i in (b..b + k - 1).rev() {
            h[i] = op.f(h[i + 1], h[i]);
        }
    }
    // Window of output i in the extended array is [i, i + 2r].
    for i in 0..n {
        out[i] = op.f(h[i], g[i + 2 * r]);
    }
}

fn filter_rows(data: &mut [f32], w: usize, r: usize, op: Op) {
    let (mut g, mut h) = (Vec::new(), Vec::new());
    let mut out = vec![0.0f32; w];
    for row in data.chunks_exact_mut(w) {
        herk_1d(row, r, op, &mut g, &mut h, &mut out);
        row.copy_from_slice(&out);
    }
}

/// The column pass works on whole rows at a time: the same recurrences as [`herk_1d`],
/// with each "element" a row vector.
fn filter_cols(data: &mut [f32], w: usize, hgt: usize, r: usize, op: Op) {
    let k = 2 * r + 1;
    let m = (hgt + 2 * r).div_ceil(k) * k;
    let neutral = op.neutral();
    let mut g = vec![neutral; m * w];
    let mut h = vec![neutral; m * w];
    let src = |i: usize| -> Option<&[f32]> {
        (i >= r && i - r < hgt).then(|| &data[(i - r) * w..(i - r + 1) * w])
    };
    for b in (0..m).step_by(k) {
        for i in b..b + k {
            let (prev, cur) = g.split_at_mut(i * w);
            let cur = &mut cur[..w];
            match (i == b, src(i)) {
                (true, Some(s)) => cur.copy_from_slice(s),
                (true, None) => cur.fill(neutral),
                (false, Some(s)) => {
                    let p = &prev[(i - 1) * w..];
                    for j in 0..w {
                        cur[j] = op.f(p[j], s[j]);
                    }
                }
                (false, None) => {
                    let p = &prev[(i - 1) * w..(i - 1) * w + w];
                    cur.copy_from_slice(p);
                }
            }
        }
        for i in (b..b + k).rev() {
            let (cur, next) = h.split_at_mut((i + 1) * w);
            let cur = &mut cur[i * w..];
            match (i == b + k - 1, src(i)) {
                (true, Some(s)) => cur.copy_from_slice(s),
                (true, None) => cur.fill(neutral),
                (false, Some(s)) => {
                    let nx = &next[..w];
                    for j in 0..w {
                        cur[j] = op.f(nx[j], s[j]);
                    }
                }
                (false, None) => cur.copy_from_slice(&next[..w]),
            }
        }
    }
    let mut out = vec![0.0f32; w];
    for i in 0..hgt {
        let hh = &h[i * w..(i + 1) * w];
        let gg = &g[(i + 2 * r) * w..(i + 2 * r + 1) * w];
        for j in 0..w {
            out[j] = op.f(hh[j], gg[j]);
        }
        data[i * w..(i + 1) * w].copy_from_slice(&out);
    }
}

/// Max filter over a `(2r+1)²` square of a row-major `w`×`h` raster, clipped at the
/// borders.
pub(crate) fn max_filter(data: &mut [f32], w: usize, h: usize, r: usize) {
    filter2d(data, w, h, r, Op::Max);
}

/// Min (`erode`) or max filter over a `(2r+1)²` square, clipped at the borders. The
/// column pass runs on strips of 128 columns so its block recurrences stay in cache.
fn filter2d(data: &mut [f32], w: usize, h: usize, r: usize, op: Op) {
    if r == 0 || w == 0 || h == 0 {
        return;
    }
    filter_rows(data, w, r, op);
    const STRIP: usize = 128;
    let mut strip = vec![0.0f32; STRIP * h];
    for x0 in (0..w).step_by(STRIP) {
        let sw = STRIP.min(w - x0);
        for y in 0..h {
            strip[y * sw..(y + 1) * sw].copy_from_slice(&data[y * w + x0..y * w + x0 + sw]);
        }
        filter_cols(&mut strip[..sw * h], sw, h, r, op);
        for y in 0..h {
            data[y * w + x0..y * w + x0 + sw].copy_from_slice(&strip[y * sw..(y + 1) * sw]);
        }
    }
}

/// The padding value `k` pixels beyond a border pixel `a`, whose mirror image inside is
/// `s`: the larger of the odd (`2a − s`) and the even (`s`) reflection. The odd reflection
/// alone continues linear ground exactly, so the clipped-window bias of the opening on
/// slopes (up to slope × radius on the uphill side) disappears, but it turns every object
/// near the border into a pit as deep as the object is high, and the erosion picks the
/// pits up (with a window as large as the patch the whole ground sinks by a car's
/// height). The maximum keeps objects as bumps, which the opening removes, and is never
/// below the linear continuation, so planes stay exact (the opening is monotone and never
/// above the surface).
#[inline(always)]
fn reflect(a: f32, s: f32) -> f32 {
    (2.0 * a - s).max(s)
}

/// Reflection padding ([`reflect`]) of a `w`×`h` raster by `px`/`py` pixels.
fn pad_reflect(d: &[f32], w: usize, h: usize, px: usize, py: usize) -> Vec<f32> {
    let (pw, ph) = (w + 2 * px, h + 2 * py);
    let mut out = vec![0.0f32; pw * ph];
    for y in 0..h {
        let src = &d[y * w..(y + 1) * w];
        let dst = &mut out[(y + py) * pw..(y + py + 1) * pw];
        dst[px..px + w].copy_from_slice(src);
        for k in 1..=px {
            dst[px - k] = reflect(src[0], src[k.min(w - 1)]);
            dst[px + w - 1 + k] = reflect(src[w - 1], src[(w - 1).saturating_sub(k)]);
        }
    }
    for k in 1..=py {
        let (a, b) = (py, py + k.min(h - 1));
        for x in 0..pw {
            out[(py - k) * pw + x] = reflect(out[a * pw + x], out[b * pw + x]);
        }
        let (a, b) = (py + h - 1, py + h - 1 - k.min(h - 1));
        for x in 0..pw {
            out[(py + h - 1 + k) * pw + x] = reflect(out[a * pw + x], out[b * pw + x]);
        }
    }
    out
}

/// Block side of the coarse erosion.
const COARSE: usize = 4;

/// Erosion with a `(2r+1)²` square. For large windows it runs on 4×4 block minima (16×
/// fewer pixels) and is expanded back by nearest neighbour: the window then snaps to block
/// edges, so the erosion is off by at most the ground's rise across one block (2 mm on a
/// 1 % slope at 5 cm/px). The dilation that follows runs at full resolution and restores
/// sharp plateau edges (a quay) exactly.
fn erode_coarse(d: &mut [f32], w: usize, h: usize, r: usize) {
    if r < 8 * COARSE {
        filter2d(d, w, h, r, Op::Min);
        return;
    }
    let (cw, ch) = (w.div_ceil(COARSE), h.div_ceil(COARSE));
    let mut c = vec![f32::INFINITY; cw * ch];
    for y in 0..h {
        let row = &d[y * w..(y + 1) * w];
        let crow = &mut c[(y / COARSE) * cw..(y / COARSE + 1) * cw];
        for (x, &v) in row.iter().enumerate() {
            let k = x / COARSE;
            crow[k] = crow[k].min(v);
        }
    }
    filter2d(&mut c, cw, ch, r / COARSE, Op::Min);
    for y in 0..h {
        let crow = &c[(y / COARSE) * cw..(y / COARSE + 1) * cw];
        for (x, v) in d[y * w..(y + 1) * w].iter_mut().enumerate() {
            *v = crow[x / COARSE];
        }
    }
}

/// Grey-scale opening of a height map with a `(2r+1)²` square: the ground estimate.
/// The raster is first extended by reflection ([`reflect`], up to `r`, at most its own size), so
/// planes are reproduced exactly up to the border. No-surface pixels (NaN) take no part:
/// they are neutral in both filters, and pixels whose whole window has no surface come out
/// NaN.
pub fn opening(hm: &HeightMap, r: usize) -> HeightMap {
    if r >= 8 * COARSE && hm.width > 0 && hm.height > 0 {
        opening_coarse(hm, r)
    } else {
        opening_full(hm, r)
    }
}

/// The opening with both filters on the padded full-resolution raster (the reference
/// the coarse path must reproduce bit for bit; used as is for small windows).
fn opening_full(hm: &HeightMap, r: usize) -> HeightMap {
    let (w, h) = (hm.width as usize, hm.height as usize);
    let (px, py) = (r.min(w.saturating_sub(1)), r.min(h.saturating_sub(1)));
    let mut d = pad_reflect(&hm.data, w, h, px, py);
    let (pw, ph) = (w + 2 * px, h + 2 * py);
    for v in d.iter_mut() {
        if v.is_nan() {
            *v = f32::INFINITY;
        }
    }
    erode_coarse(&mut d, pw, ph, r);
    // A window without surface eroded to +inf; it must not win the max that follows.
    for v in d.iter_mut() {
        if *v == f32::INFINITY {
            *v = f32::NEG_INFINITY;
        }
    }
    // The coarse erosion's window reaches up to COARSE − 1 px further on one side: the
    // dilation matches it, so plateaus wider than the window come back whole (their edges
    // may spread by up to 3 px onto lower ground, which only lowers the nDSM there).
    let rd = if r >= 8 * COARSE { r + COARSE - 1 } else { r };
    filter2d(&mut d, pw, ph, rd, Op::Max);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        data.extend(
            d[(y + py) * pw + px..(y + py) * pw + px + w]
                .iter()
                .map(|&v| if v.is_finite() { v } else { f32::NAN }),
        );
    }
    HeightMap {
        width: hm.width,
        height: hm.height,
        data,
    }
}

/// One row of the reflection padding (see [`pad_reflect`]): `dst` = `src` with `px`
/// reflected pixels on each side.
fn pad_row(src: &[f32], px: usize, dst: &mut [f32]) {
    let w = src.len();
    debug_assert!(px < w.max(1));
    dst[px..px + w].copy_from_slice(src);
    // px ≤ w − 1 (see `opening`), so the reflected index never clamps.
    let (a, b) = (src[0], src[w - 1]);
    for (d, &s) in dst[..px].iter_mut().rev().zip(&src[1..=px]) {
        *d = reflect(a, s);
    }
    for (d, &s) in dst[px + w..].iter_mut().zip(src[..w - 1].iter().rev()) {
        *d = reflect(b, s);
    }
}

/// Block minima (`COARSE`², NaN = +inf) of the reflection padding of `hm` by
/// `px`/`py`, generated row by row without materialising the padded raster.
fn padded_block_min(hm: &HeightMap, px: usize, py: usize) -> (Vec<f32>, usize, usize) {
    let (w, h) = (hm.width as usize, hm.height as usize);
    let (pw, ph) = (w + 2 * px, h + 2 * py);
    let (cw, ch) = (pw.div_ceil(COARSE), ph.div_ceil(COARSE));
    let mut c = vec![f32::INFINITY; cw * ch];
    let src = |y: usize| &hm.data[y * w..(y + 1) * w];
    let (mut first, mut last) = (vec![0.0f32; pw], vec![0.0f32; pw]);
    pad_row(src(0), px, &mut first);
    pad_row(src(h - 1), px, &mut last);
    let mut row = vec![0.0f32; pw];
    let mut refl = vec![0.0f32; pw];
    // Column-wise minimum of the rows of one block row, reduced across blocks at its end.
    let mut acc = vec![f32::INFINITY; pw];
    for y in 0..ph {
        if y < py {
            pad_row(src((py - y).min(h - 1)), px, &mut refl);
            for ((o, &a), &b) in row.iter_mut().zip(&first).zip(&refl) {
                *o = reflect(a, b);
            }
        } else if y >= py + h {
            let k = (y - (py + h - 1)).min(h - 1);
            pad_row(src(h - 1 - k), px, &mut refl);
            for ((o, &a), &b) in row.iter_mut().zip(&last).zip(&refl) {
                *o = reflect(a, b);
            }
        } else {
            pad_row(src(y - py), px, &mut row);
        }
        // f32::min ignores NaN: no surface is +inf, neutral for the erosion.
        for (a, &v) in acc.iter_mut().zip(&row) {
            *a = a.min(v);
        }
        if y % COARSE == COARSE - 1 || y + 1 == ph {
            let crow = &mut c[(y / COARSE) * cw..(y / COARSE + 1) * cw];
            for (cv, blk) in crow.iter_mut().zip(acc.chunks(COARSE)) {
                *cv = blk.iter().fold(f32::INFINITY, |m, &v| m.min(v));
            }
            acc.fill(f32::INFINITY);
        }
    }
    (c, cw, ch)
}

/// Index pairs of the dilation of a block-constant line. Output pixel `i` (padded
/// coordinate `i + off`) maxes the blocks
/// `[lo, hi]` hit by its window `[i + off − rd, i + off + rd]`; unclipped, that is `m` or
/// `m + 1` blocks. In an extended block array (`e0` neutral blocks in front) the result is
/// `max(S[lo], E[hi])` with `S` the `m`-block sliding maximum (`hi = lo` when the window
/// hits only `m` blocks).
fn dilation_index(out: usize, off: usize, rd: usize, e0: usize) -> (Vec<usize>, Vec<usize>) {
    let m = 2 * rd / COARSE + 1;
    let (mut lo, mut hi) = (Vec::with_capacity(out), Vec::with_capacity(out));
    for i in 0..out {
        let x = (i + off) as i64;
        let l = (x - rd as i64).div_euclid(COARSE as i64) + e0 as i64;
        let u = (x + rd as i64).div_euclid(COARSE as i64) + e0 as i64;
        lo.push(l as usize);
        hi.push(if u - l + 1 > m as i64 {
            u as usize
        } else {
            l as usize
        });
    }
    (lo, hi)
}

/// Neutral blocks in front of an extended block line and its padded length (a multiple of
/// `m` for the van Herk blocks) for `n` real blocks.
fn extension(n: usize, rd: usize) -> (usize, usize, usize) {
    let m = 2 * rd / COARSE + 1;
    let e0 = rd.div_ceil(COARSE) + 1;
    let len = (e0 + n + e0 + m).div_ceil(m) * m;
    (m, e0, len)
}

/// van Herk prefix (`g`) and suffix (`h`) maxima over blocks of `m` elements, each
/// element a vector of `w` values: `max(x[i..i+m]) = max(h[i], g[i+m−1])`.
fn herk_max_vec(x: &[f32], w: usize, m: usize, g: &mut [f32], h: &mut [f32]) {
    let n = x.len() / w;
    g.copy_from_slice(x);
    h.copy_from_slice(x);
    if w == 1 {
        for (gb, hb) in g.chunks_exact_mut(m).zip(h.chunks_exact_mut(m)) {
            for i in 1..m {
                gb[i] = gb[i].max(gb[i - 1]);
            }
            for i in (0..m - 1).rev() {
                hb[i] = hb[i].max(hb[i + 1]);
            }
        }
        return;
    }
    for b in (0..n).step_by(m) {
        for i in b + 1..b + m {
            let (p, c) = g.split_at_mut(i * w);
            for (c, &p) in c[..w].iter_mut().zip(&p[(i - 1) * w..]) {
                *c = c.max(p);
            }
        }
        for i in (b..b + m - 1).rev() {
            let (c, nx) = h.split_at_mut((i + 1) * w);
            for (c, &nv) in c[i * w..].iter_mut().zip(&nx[..w]) {
                *c = c.max(nv);
            }
        }
    }
}

/// Coarse path of [`opening`]: the erosion on `COARSE`² block minima of the padded
/// raster; its result is constant on blocks, so the full-resolution dilation that follows
/// (window `r + COARSE − 1`, clipped to the padded raster) is computed exactly from the
/// blocks: per row a sliding maximum over `m` blocks plus at most one more block, and
/// only for the pixels of the patch itself, never for the padding.
fn opening_coarse(hm: &HeightMap, r: usize) -> HeightMap {
    let (w, h) = (hm.width as usize, hm.height as usize);
    let (px, py) = (r.min(w - 1), r.min(h - 1));
    let (mut c, cw, ch) = padded_block_min(hm, px, py);
    filter2d(&mut c, cw, ch, r / COARSE, Op::Min);
    for v in c.iter_mut() {
        if *v == f32::INFINITY {
            *v = f32::NEG_INFINITY;
        }
    }
    let rd = r + COARSE - 1;
    // Rows: every block row, output columns of the patch only.
    let (m, e0, len) = extension(cw, rd);
    let (lo, hi) = dilation_index(w, px, rd, e0);
    let mut t = vec![0.0f32; ch * w];
    let mut e = vec![f32::NEG_INFINITY; len];
    let (mut g, mut hh) = (vec![0.0f32; len], vec![0.0f32; len]);
    for j in 0..ch {
        e[e0..e0 + cw].copy_from_slice(&c[j * cw..(j + 1) * cw]);
        herk_max_vec(&e, 1, m, &mut g, &mut hh);
        for ((o, &l), &u) in t[j * w..(j + 1) * w].iter_mut().zip(&lo).zip(&hi) {
            *o = hh[l].max(g[l + m - 1]).max(e[u]);
        }
    }
    // Columns: on strips of block rows × 128 columns, output rows of the patch only.
    let (m, e0, len) = extension(ch, rd);
    let (lo, hi) = dilation_index(h, py, rd, e0);
    const STRIP: usize = 128;
    let mut data = vec![0.0f32; w * h];
    let mut e = vec![f32::NEG_INFINITY; len * STRIP];
    let (mut g, mut hh) = (vec![0.0f32; len * STRIP], vec![0.0f32; len * STRIP]);
    for x0 in (0..w).step_by(STRIP) {
        let sw = STRIP.min(w - x0);
        let (e, g, hh) = (&mut e[..len * sw], &mut g[..len * sw], &mut hh[..len * sw]);
        e.fill(f32::NEG_INFINITY);
        for j in 0..ch {
            e[(e0 + j) * sw..(e0 + j + 1) * sw].copy_from_slice(&t[j * w + x0..j * w + x0 + sw]);
        }
        herk_max_vec(e, sw, m, g, hh);
        for y in 0..h {
            let (l, u) = (lo[y], hi[y]);
            let a = &hh[l * sw..(l + 1) * sw];
            let b = &g[(l + m - 1) * sw..(l + m) * sw];
            let c = &e[u * sw..(u + 1) * sw];
            let out = &mut data[y * w + x0..y * w + x0 + sw];
            for i in 0..sw {
                let v = a[i].max(b[i]).max(c[i]);
                out[i] = if v.is_finite() { v } else { f32::NAN };
            }
        }
    }
    HeightMap {
        width: hm.width,
        height: hm.height,
        data,
    }
}

use deocclude::labels::UnionFind;
pub use deocclude::labels::label_components;

/// One 8-connected component as horizontal runs `(y, x0, x1)` (`x1` exclusive), in scan
/// order, with its box `[x0, y0, x1, y1)` and pixel count.
#[derive(Debug, Clone)]
pub struct Component {
    pub runs: Vec<(u32, u32, u32)>,
    pub bbox: [i32; 4],
    pub area: usize,
}

impl Component {
    /// The component's pixels as a region over its box.
    pub fn region(&self) -> crate::region::Region {
        let [x0, y0, x1, y1] = self.bbox;
        let bw = (x1 - x0) as usize;
        let mut r = crate::region::Region::new(x0, y0, bw as u32, (y1 - y0) as u32);
        for &(y, a, b) in &self.runs {
            let row = (y as i32 - y0) as usize * bw;
            r.bits[row + (a as i32 - x0) as usize..row + (b as i32 - x0) as usize].fill(true);
        }
        r
    }
}

/// 8-connected components of a raster given as the foreground runs `(x0, x1)` of each
/// row, numbered in scan order of their first pixel as [`label_components`] numbers them.
/// Union-find over runs, not pixels: a car is ~40 runs, not ~3000 pixels.
pub fn run_components(rows: &[Vec<(u32, u32)>]) -> Vec<Component> {
    let total: usize = rows.iter().map(|r| r.len()).sum();
    let mut uf = UnionFind::new(total);
    let mut start = 0usize;
    let mut prev_start = 0usize;
    for (y, row) in rows.iter().enumerate() {
        if y > 0 {
            let prev = &rows[y - 1];
            let mut j = 0usize;
            for (i, &(a, b)) in row.iter().enumerate() {
                // Runs of the row above touching [a − 1, b + 1) (8-connectivity).
                while j < prev.len() && prev[j].1 < a {
                    j += 1;
                }
                let mut k = j;
                while k < prev.len() && prev[k].0 <= b {
                    // The smaller index (earlier in scan order) stays the root.
                    uf.union((prev_start + k) as u32, (start + i) as u32);
                    k += 1;
                }
            }
        }
        prev_start = start;
        start += row.len();
    }
    let mut id = vec![u32::MAX; total];
    let mut out: Vec<Component> = vec![];
    let mut k = 0usize;
    for (y, row) in rows.iter().enumerate() {
        for &(a, b) in row {
            let root = uf.find(k as u32) as usize;
            if id[root] == u32::MAX {
                id[root] = out.len() as u32;
                out.push(Component {
                    runs: vec![],
                    bbox: [i32::MAX, y as i32, i32::MIN, y as i32 + 1],
                    area: 0,
                });
            }
            let c = &mut out[id[root] as usize];
            c.runs.push((y as u32, a, b));
            c.bbox[0] = c.bbox[0].min(a as i32);
            c.bbox[2] = c.bbox[2].max(b as i32);
            c.bbox[3] = y as i32 + 1;
            c.area += (b - a) as usize;
            k += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(data: &[f32], w: usize, h: usize, r: usize, min: bool) -> Vec<f32> {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = if min {
                    f32::INFINITY
                } else {
                    f32::NEG_INFINITY
                };
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        let v = data[yy * w + xx];
                        acc = if min { acc.min(v) } else { acc.max(v) };
                    }
                }
                out[y * w + x] = acc;
            }
        }
        out
    }

    #[test]
    fn van_herk_matches_brute_force() {
        let (w, h) = (37, 23);
        let data: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 101) as f32 * 0.37 - 10.0)
            .collect();
        for r in [1, 2, 5, 11, 30] {
            for min in [true, false] {
                let mut d = data.clone();
                filter2d(&mut d, w, h, r, if min { Op::Min } else { Op::Max });
                assert_eq!(d, brute(&data, w, h, r, min), "r={r} min={min}");
            }
        }
    }

    #[test]
    fn coarse_opening_equals_the_padded_full_resolution_one() {
        // Bit for bit, on rough terrain with holes, for sizes that are not multiples of
        // the block and windows larger than the raster.
        for (w, h, r) in [
            (150u32, 97u32, 32usize),
            (61, 203, 45),
            (40, 33, 70),
            (9, 130, 33),
        ] {
            let mut hm = HeightMap::new(w, h, 0.0);
            for y in 0..h {
                for x in 0..w {
                    let k = (x * 7919 + y * 104_729) % 1009;
                    let z = if k % 37 == 0 {
                        f32::NAN
                    } else {
                        0.01 * x as f32 - 0.02 * y as f32 + (k % 101) as f32 * 0.03
                    };
                    hm.set(x, y, z);
                }
            }
            for y in 0..h / 3 {
                for x in 0..w / 4 {
                    hm.set(x, y, f32::NAN);
                }
            }
            let a = opening_coarse(&hm, r);
            let b = opening_full(&hm, r);
            assert!(
                a.data
                    .iter()
                    .zip(&b.data)
                    .all(|(p, q)| p.to_bits() == q.to_bits()),
                "{w}×{h} r={r}"
            );
        }
    }

    #[test]
    fn opening_keeps_planes_and_removes_boxes() {
        let (w, h) = (120u32, 90u32);
        let plane = |x: u32, y: u32| 0.002 * x as f32 - 0.003 * y as f32 + 5.0;
        let mut hm = HeightMap::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let boxed = (30..45).contains(&x) && (20..28).contains(&y);
                hm.set(x, y, plane(x, y) + if boxed { 1.5 } else { 0.0 });
            }
        }
        hm.set(5, 5, f32::NAN);
        let g = opening(&hm, 10);
        // Exact up to the border thanks to the reflection padding.
        for y in 0..h {
            for x in 0..w {
                let boxed = (30..45).contains(&x) && (20..28).contains(&y);
                if boxed {
                    // Under an object the estimate can exceed the ground by at most the
                    // slope across the object: 0.002·15 + 0.003·8.
                    let e = g.get(x, y) - plane(x, y);
                    assert!((-1e-4..0.055).contains(&e), "{x},{y}: {e}");
                } else if (x, y) != (5, 5) {
                    assert!((g.get(x, y) - plane(x, y)).abs() < 1e-4, "{x},{y}");
                }
            }
        }
        // A NaN pixel gets the ground of its window.
        assert!(!g.get(5, 5).is_nan());
        let all_nan = HeightMap::new(8, 8, f32::NAN);
        assert!(opening(&all_nan, 2).data.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn coarse_opening_is_close_on_slopes_and_exact_at_steps() {
        let (w, h) = (300u32, 260u32);
        let mut hm = HeightMap::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                // A 1 %-per-pixel·0.05 slope, a quay step at y = 130, one 20×10 box.
                let mut z = 0.0005 * x as f32 + if y < 130 { 2.5 } else { 0.0 };
                if (100..120).contains(&x) && (60..70).contains(&y) {
                    z += 1.5;
                }
                hm.set(x, y, z);
            }
        }
        let g = opening(&hm, 60);
        for y in 0..h {
            for x in 0..w {
                let truth = 0.0005 * x as f32 + if y < 130 { 2.5 } else { 0.0 };
                let e = g.get(x, y) - truth;
                if (130..133).contains(&y) {
                    // The quay may spread up to 3 px onto the water: never lower.
                    assert!(e > -0.01, "{x},{y}: {e}");
                } else {
                    assert!(e.abs() < 0.01, "{x},{y}: {e}");
                }
            }
        }
    }

    #[test]
    fn run_components_match_pixel_labels() {
        let (w, h) = (83usize, 57usize);
        let fg: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                ((x * 31 + y * 17) % 11 < 4) || (x % 13 == 5 && y % 3 != 0) || (x + y) % 29 == 0
            })
            .collect();
        let (labels, n) = label_components(&fg, w, h);
        let rows: Vec<Vec<(u32, u32)>> = (0..h)
            .map(|y| {
                let mut v = vec![];
                let mut x = 0;
                while x < w {
                    if fg[y * w + x] {
                        let a = x;
                        while x < w && fg[y * w + x] {
                            x += 1;
                        }
                        v.push((a as u32, x as u32));
                    } else {
                        x += 1;
                    }
                }
                v
            })
            .collect();
        let comps = run_components(&rows);
        assert_eq!(comps.len(), n as usize);
        for (ci, c) in comps.iter().enumerate() {
            let mut area = 0;
            for &(y, a, b) in &c.runs {
                for x in a..b {
                    assert_eq!(labels[y as usize * w + x as usize], ci as u32 + 1);
                    area += 1;
                }
            }
            assert_eq!(area, c.area);
            assert_eq!(c.region().area(), c.area);
            assert_eq!(
                labels.iter().filter(|&&l| l == ci as u32 + 1).count(),
                c.area
            );
        }
    }

    #[test]
    fn components_are_8_connected() {
        #[rustfmt::skip]
        let img = [
            1, 0, 0, 1,
            0, 1, 0, 1,
            0, 0, 0, 0,
            1, 1, 0, 1,
        ];
        let fg: Vec<bool> = img.iter().map(|&v| v == 1).collect();
        let (l, n) = label_components(&fg, 4, 4);
        assert_eq!(n, 4);
        assert_eq!(l[0], l[5]);
        assert_eq!(l[3], l[7]);
        assert_ne!(l[12], l[15]);
    }
}
