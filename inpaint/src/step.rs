//! Built steps under an occluder: which surface each hole pixel belongs to.
//!
//! A vessel berthed at a quay hides part of the quay wall: the hole is bounded by the
//! water on three sides and by the quay top on one. A harmonic fill between both levels
//! builds a ramp where the truth is a step, and a colour fill that copies from anywhere
//! paints quay coping into the water. [`analyse`] finds such a step and partitions the
//! hole by it, so the height fill solves each side from its own level's boundary (zero
//! flux at the cut) and the colour fill copies each side from its own surface.
//!
//! The rule, in order (each test failing means "terrain": one smooth fill, as before):
//!
//! 1. **Two levels.** The border heights (known pixels 4-adjacent to the hole) split at
//!    the largest between-class variance (Otsu) into two clusters whose means are at
//!    least `min_step` apart (default 0.5 m: above curbs and kerbs, 10-20 cm, which a
//!    smooth fill continues well; below quays, docks and walls, ≥ 1 m) and more than 2.5 ×
//!    the sum of their standard deviations apart (a slope spread evenly over the border
//!    splits with its means only ~1.7 σ-sums apart), the smaller ≥ 5 % of the border.
//! 2. **A built wall.** Outside the hole, within [`CONTEXT`] pixels of it, the two levels
//!    meet sharply: a pixel of one level has a pixel of the other within [`WALL_PX`]
//!    pixels (a vertical wall on a mesh of 0.2 m cells rendered at 5 cm is a one-cell
//!    ramp, 4 px). A natural slope or berm between the same levels takes many pixels and
//!    has no such pairs. The wall's trace is the sub-pixel crossing of the mid-level
//!    between 4-adjacent known pixels of that zone.
//! 3. **Wall ends.** Where the trace reaches the hole (within 3 px) it enters it: each
//!    cluster of such points is a wall end, its anchor and inward tangent fitted (principal
//!    axis) to the trace within [`FIT_PX`] pixels. Two ends whose tangents point at each
//!    other and keep the same level on the same hand are joined by a cubic Hermite curve
//!    (a straight line when the tangents are aligned); an end left alone continues along
//!    its tangent, across the whole hole (a hull along a quay whose far end is not seen).
//!    No end at all: terrain (nothing says where the hidden wall runs).
//! 4. **Partition.** Each hole pixel's centre lies on one side of each curve; pixels with
//!    the same sides form 4-connected regions, and each region takes the level most of its
//!    border pixels are on (a region with no border takes its neighbours').

/// Pixels of known context read around a component's bounding box.
pub const CONTEXT: usize = 16;
/// Two levels at most this far apart (pixels, Chebyshev) meet at a built wall.
pub const WALL_PX: usize = 4;
/// Radius (pixels) of wall trace a wall end's tangent is fitted to.
pub const FIT_PX: f64 = 12.0;
/// Default least step height (metres) that is a built step, not terrain.
pub const MIN_STEP_M: f64 = 0.5;

/// Two ends whose tangents are within this angle (radians, ~8°) of the chord between
/// them are joined by the chord: the tangents of a straight wall's short traces are that
/// noisy, and a Hermite curve would bend by their error.
const STRAIGHT_RAD: f64 = 0.14;

/// Two levels are at least this many times the sum of their standard deviations apart:
/// water and a quay top are flat; natural banks and slopes are not (autzen-trim).
const TIGHT: f64 = 5.0;
/// Least share of the border pixels of the cut regions that lie on their region's level.
const PURITY: f64 = 0.95;

/// Label of a pixel on neither level.
pub const NONE: u8 = u8::MAX;

/// The two levels of a step and the side each hole pixel lies on.
#[derive(Debug, Clone, PartialEq)]
pub struct Partition {
    /// Mean heights of the low and the high level.
    pub lo: f64,
    pub hi: f64,
    /// Per window pixel: 0 (low) or 1 (high) on the hole's pixels, [`NONE`] elsewhere.
    pub side: Vec<u8>,
}

impl Partition {
    /// Half-width of a level's height band: a quarter of the step. It drops the wall's
    /// ramp cells from both levels.
    pub fn tol(&self) -> f64 {
        0.25 * (self.hi - self.lo)
    }
    /// The level of a known height: 0, 1 or [`NONE`] (the wall's ramp, other objects).
    pub fn level_of(&self, h: f64) -> u8 {
        let t = self.tol();
        if (h - self.lo).abs() <= t {
            0
        } else if (h - self.hi).abs() <= t {
            1
        } else {
            NONE
        }
    }
}

/// Splits `heights` into two tight, separated levels (rule 1 of the module doc):
/// `(low mean, high mean)`, or `None` for one level.
pub fn two_levels(heights: &[f64], min_step: f64) -> Option<(f64, f64)> {
    let n = heights.len();
    if n < 8 || min_step.is_nan() || min_step <= 0.0 {
        return None;
    }
    let mut v = heights.to_vec();
    v.sort_by(f64::total_cmp);
    let total: f64 = v.iter().sum();
    let (mut best, mut split) = (0.0f64, 0usize);
    let mut lo_sum = 0.0;
    for k in 1..n {
        lo_sum += v[k - 1];
        let (w0, w1) = (k as f64, (n - k) as f64);
        let (m0, m1) = (lo_sum / w0, (total - lo_sum) / w1);
        let between = w0 * w1 * (m1 - m0) * (m1 - m0);
        if between > best {
            best = between;
            split = k;
        }
    }
    if split == 0 {
        return None;
    }
    let stats = |s: &[f64]| {
        let m = s.iter().sum::<f64>() / s.len() as f64;
        let var = s.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / s.len() as f64;
        (m, var.sqrt())
    };
    let ((lo, s_lo), (hi, s_hi)) = (stats(&v[..split]), stats(&v[split..]));
    let minority = split.min(n - split);
    (hi - lo >= TIGHT * (s_lo + s_hi) && hi - lo >= min_step && minority * 20 >= n)
        .then_some((lo, hi))
}

/// A wall end: where the trace enters the hole, and the direction it enters in.
#[derive(Debug, Clone, Copy)]
struct End {
    p: [f64; 2],
    d: [f64; 2],
    /// +1 when the low level is on the left of `d`, −1 on the right.
    hand: f64,
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

/// Box dilation (Chebyshev radius `r`) of `m` on a `w × h` raster.
fn dilate(w: usize, h: usize, m: &[bool], r: usize) -> Vec<bool> {
    let mut rows = vec![false; w * h];
    for y in 0..h {
        let row = &m[y * w..(y + 1) * w];
        let mut last: Option<usize> = None;
        // Distance to the nearest set pixel to the left, then to the right.
        let mut left = vec![usize::MAX; w];
        for x in 0..w {
            if row[x] {
                last = Some(x);
            }
            if let Some(l) = last {
                left[x] = x - l;
            }
        }
        last = None;
        for x in (0..w).rev() {
            if row[x] {
                last = Some(x);
            }
            let right = last.map_or(usize::MAX, |l| l - x);
            rows[y * w + x] = left[x].min(right) <= r;
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut last: Option<usize> = None;
        let mut up = vec![usize::MAX; h];
        for y in 0..h {
            if rows[y * w + x] {
                last = Some(y);
            }
            if let Some(l) = last {
                up[y] = y - l;
            }
        }
        last = None;
        for y in (0..h).rev() {
            if rows[y * w + x] {
                last = Some(y);
            }
            let down = last.map_or(usize::MAX, |l| l - y);
            out[y * w + x] = up[y].min(down) <= r;
        }
    }
    out
}

/// Finds a built step under the hole and partitions the hole by it (see the module doc).
///
/// `known` holds the window's known heights (NaN where masked or without surface),
/// `hole` the pixels of the component being filled, both `w × h`, row-major. Returns
/// `None` where the hole lies on one surface (or the step cannot be placed).
pub fn analyse(
    w: usize,
    h: usize,
    known: &[f64],
    hole: &[bool],
    min_step: f64,
) -> Option<Partition> {
    let at = |x: usize, y: usize| y * w + x;
    let neighbours4 = |p: usize| {
        let (x, y) = (p % w, p / w);
        [
            (x > 0).then(|| p - 1),
            (x + 1 < w).then(|| p + 1),
            (y > 0).then(|| p - w),
            (y + 1 < h).then(|| p + w),
        ]
    };
    // Rule 1: the border's two levels.
    let mut is_border = vec![false; w * h];
    let mut border = Vec::new();
    for p in 0..w * h {
        if hole[p] {
            for q in neighbours4(p).into_iter().flatten() {
                if !hole[q] && known[q].is_finite() && !is_border[q] {
                    is_border[q] = true;
                    border.push(q);
                }
            }
        }
    }
    let heights: Vec<f64> = border.iter().map(|&q| known[q]).collect();
    let (lo, hi) = two_levels(&heights, min_step)?;
    let mut part = Partition {
        lo,
        hi,
        side: vec![NONE; w * h],
    };
    let level: Vec<u8> = known
        .iter()
        .map(|&v| {
            if v.is_finite() {
                part.level_of(v)
            } else {
                NONE
            }
        })
        .collect();
    // Rule 2: the wall zone, where the two levels lie within WALL_PX of each other.
    let of = |l: u8| level.iter().map(|&v| v == l).collect::<Vec<bool>>();
    // A pixel within WALL_PX / 2 of both levels lies on a jump of at most WALL_PX.
    let r = WALL_PX / 2;
    let (near_lo, near_hi) = (dilate(w, h, &of(0), r), dilate(w, h, &of(1), r));
    let cut = 0.5 * (lo + hi);
    let near_hole = dilate(w, h, hole, 3);
    let mut trace: Vec<[f64; 2]> = Vec::new();
    let mut entry: Vec<bool> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let a = at(x, y);
            if !(known[a].is_finite() && near_lo[a] && near_hi[a]) {
                continue;
            }
            for (bx, by) in [(x + 1, y), (x, y + 1)] {
                if bx >= w || by >= h {
                    continue;
                }
                let b = at(bx, by);
                let (ha, hb) = (known[a], known[b]);
                if !(hb.is_finite() && near_lo[b] && near_hi[b]) {
                    continue;
                }
                if (ha < cut) == (hb < cut) {
                    continue;
                }
                let t = (cut - ha) / (hb - ha);
                let pt = [
                    x as f64 + t * (bx as f64 - x as f64),
                    y as f64 + t * (by as f64 - y as f64),
                ];
                trace.push(pt);
                entry.push(near_hole[a] || near_hole[b]);
            }
        }
    }
    // Rule 3: wall ends, clusters of trace points at the hole (single linkage ≤ 3 px).
    let mut cluster = vec![usize::MAX; trace.len()];
    let mut ends_pts: Vec<Vec<usize>> = Vec::new();
    for s in 0..trace.len() {
        if !entry[s] || cluster[s] != usize::MAX {
            continue;
        }
        let id = ends_pts.len();
        let mut members = vec![s];
        cluster[s] = id;
        let mut k = 0;
        while k < members.len() {
            let a = trace[members[k]];
            for t in 0..trace.len() {
                if entry[t] && cluster[t] == usize::MAX {
                    let d = sub(trace[t], a);
                    if dot(d, d) <= 9.0 {
                        cluster[t] = id;
                        members.push(t);
                    }
                }
            }
            k += 1;
        }
        ends_pts.push(members);
    }
    if ends_pts.is_empty() {
        // No wall reaches the hole: terrain (or a step nothing says where to put).
        return None;
    }
    let hole_pts: Vec<usize> = (0..w * h).filter(|&p| hole[p]).collect();
    let hole_at = |p: [f64; 2]| {
        let (x, y) = (p[0].round(), p[1].round());
        x >= 0.0
            && y >= 0.0
            && (x as usize) < w
            && (y as usize) < h
            && hole[at(x as usize, y as usize)]
    };
    let far = 4.0 * (w + h) as f64;
    let mut ends: Vec<End> = Vec::new();
    // Curves of walls that run beside the hole rather than into it.
    let mut curves: Vec<Vec<[f64; 2]>> = Vec::new();
    for members in &ends_pts {
        let pts: Vec<[f64; 2]> = members.iter().map(|&s| trace[s]).collect();
        let Some((c, d, flat)) = principal_axis(&pts) else {
            continue;
        };
        let (t_min, t_max) = pts
            .iter()
            .map(|&p| dot(sub(p, c), d))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
                (a.min(t), b.max(t))
            });
        if t_max - t_min > 2.0 * FIT_PX {
            // A wall along the hole's side: its own trace, binned every 2 px along the
            // axis, is the curve (the hole lies on one side of it, or crosses it where the
            // mask reaches over the wall).
            if let Some(poly) = binned_curve(&pts, c, d, t_min, t_max, far) {
                curves.push(poly);
            }
            continue;
        }
        let _ = flat;
        let n = pts.len() as f64;
        let e = pts
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
        let near: Vec<[f64; 2]> = trace
            .iter()
            .copied()
            .filter(|&p| {
                let d = sub(p, e);
                dot(d, d) <= FIT_PX * FIT_PX
            })
            .collect();
        // A trace that is no line (a corner, a ragged edge) gives no end.
        let Some((c, mut d, flat)) = principal_axis(&near) else {
            continue;
        };
        if near.len() < 4 || !flat {
            continue;
        }
        // Anchor: the entry centroid projected on the fitted axis.
        let (p, dd) = anchor(c, d, dot(sub(e, c), d));
        d = dd;
        // Inward: towards the hole from the visible trace.
        let count = |sg: f64| {
            (1..=6)
                .filter(|&k| hole_at([p[0] + sg * k as f64 * d[0], p[1] + sg * k as f64 * d[1]]))
                .count() as i64
        };
        let into = count(1.0) - count(-1.0);
        if into == 0 {
            continue;
        }
        if into < 0 {
            d = [-d[0], -d[1]];
        }
        // Which hand the low level is on: the mean offset of nearby low pixels.
        let mut side = 0.0;
        let r = FIT_PX as i64;
        let (px, py) = (p[0].round() as i64, p[1].round() as i64);
        for yy in (py - r).max(0)..=(py + r).min(h as i64 - 1) {
            for xx in (px - r).max(0)..=(px + r).min(w as i64 - 1) {
                let l = level[at(xx as usize, yy as usize)];
                if l != NONE {
                    let s = cross(d, [xx as f64 - p[0], yy as f64 - p[1]]);
                    side += if l == 0 { s.signum() } else { -s.signum() };
                }
            }
        }
        if side == 0.0 {
            continue;
        }
        ends.push(End {
            p,
            d,
            hand: side.signum(),
        });
    }
    // Pair ends whose tangents point at each other, best pairs first.
    let cos_max = 0.5;
    let mut pairs = Vec::new();
    for i in 0..ends.len() {
        for j in i + 1..ends.len() {
            let v = sub(ends[j].p, ends[i].p);
            let l = dot(v, v).sqrt();
            if l < 1.0 {
                continue;
            }
            let u = [v[0] / l, v[1] / l];
            let (ci, cj) = (dot(ends[i].d, u), -dot(ends[j].d, u));
            // Walking from i to j the low level stays on the same hand: each hand is
            // taken along its own inward tangent, and j's points the other way.
            if ci > cos_max && cj > cos_max && ends[i].hand == -ends[j].hand {
                pairs.push((ci + cj, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    let mut used = vec![false; ends.len()];
    for &(_, i, j) in &pairs {
        if used[i] || used[j] {
            continue;
        }
        used[i] = true;
        used[j] = true;
        let (a, b) = (ends[i], ends[j]);
        let l = dot(sub(b.p, a.p), sub(b.p, a.p)).sqrt();
        let u = [(b.p[0] - a.p[0]) / l, (b.p[1] - a.p[1]) / l];
        let straight = dot(a.d, u) > STRAIGHT_RAD.cos() && -dot(b.d, u) > STRAIGHT_RAD.cos();
        let (ta, tb) = if straight {
            (u, [-u[0], -u[1]])
        } else {
            (a.d, b.d)
        };
        let (t0, t1) = ([ta[0] * l, ta[1] * l], [-tb[0] * l, -tb[1] * l]);
        let n = ((l / 2.0).ceil() as usize).clamp(4, 256);
        let mut poly = vec![[a.p[0] - far * ta[0], a.p[1] - far * ta[1]]];
        for k in 0..=n {
            let s = k as f64 / n as f64;
            let (s2, s3) = (s * s, s * s * s);
            let (h00, h10, h01, h11) = (
                2.0 * s3 - 3.0 * s2 + 1.0,
                s3 - 2.0 * s2 + s,
                -2.0 * s3 + 3.0 * s2,
                s3 - s2,
            );
            poly.push([
                h00 * a.p[0] + h10 * t0[0] + h01 * b.p[0] + h11 * t1[0],
                h00 * a.p[1] + h10 * t0[1] + h01 * b.p[1] + h11 * t1[1],
            ]);
        }
        poly.push([b.p[0] - far * tb[0], b.p[1] - far * tb[1]]);
        curves.push(poly);
    }
    for (k, e) in ends.iter().enumerate() {
        if !used[k] {
            curves.push(vec![
                [e.p[0] - far * e.d[0], e.p[1] - far * e.d[1]],
                [e.p[0] + far * e.d[0], e.p[1] + far * e.d[1]],
            ]);
        }
    }
    // Rule 4: sides of every hole pixel, regions, their levels by the border's vote.
    let ncurves = curves.len().min(32);
    let mut sides = vec![0u32; w * h];
    for &p in &hole_pts {
        let q = [(p % w) as f64, (p / w) as f64];
        let mut bits = 0u32;
        for (k, poly) in curves.iter().take(ncurves).enumerate() {
            let (mut best, mut s) = (f64::INFINITY, 0.0);
            for seg in poly.windows(2) {
                let (a, b) = (seg[0], seg[1]);
                let ab = sub(b, a);
                let t = (dot(sub(q, a), ab) / dot(ab, ab)).clamp(0.0, 1.0);
                let c = [a[0] + t * ab[0], a[1] + t * ab[1]];
                let d = dot(sub(q, c), sub(q, c));
                if d < best {
                    best = d;
                    s = cross(ab, sub(q, a));
                }
            }
            if s > 0.0 {
                bits |= 1 << k;
            }
        }
        sides[p] = bits;
    }
    let mut region = vec![usize::MAX; w * h];
    let mut votes: Vec<[u32; 2]> = Vec::new();
    for &p in &hole_pts {
        if region[p] != usize::MAX {
            continue;
        }
        let id = votes.len();
        votes.push([0, 0]);
        region[p] = id;
        let mut stack = vec![p];
        while let Some(a) = stack.pop() {
            for q in neighbours4(a).into_iter().flatten() {
                if hole[q] {
                    if region[q] == usize::MAX && sides[q] == sides[a] {
                        region[q] = id;
                        stack.push(q);
                    }
                } else if level[q] != NONE {
                    votes[id][level[q] as usize] += 1;
                }
            }
        }
    }
    // The cut must explain the border: each region's border nearly all on its level.
    // Natural terrain that passed the tests above (a bank beside a river, tree rows on a
    // slope) gives regions whose borders mix the levels.
    let (agree, total) = votes.iter().fold((0u32, 0u32), |(a, t), v| {
        (a + v[0].max(v[1]), t + v[0] + v[1])
    });
    if (agree as f64) < PURITY * total as f64 {
        return None;
    }
    let mut label: Vec<u8> = votes
        .iter()
        .map(|v| match v[0].cmp(&v[1]) {
            std::cmp::Ordering::Greater => 0,
            std::cmp::Ordering::Less => 1,
            std::cmp::Ordering::Equal => NONE,
        })
        .collect();
    if label.iter().all(|&l| l == NONE) {
        // No region has a vote (the border is all ramp): the level most of it is on.
        let n_lo = border.iter().filter(|&&q| level[q] == 0).count();
        let n_hi = border.iter().filter(|&&q| level[q] == 1).count();
        label[0] = (n_hi > n_lo) as u8;
    }
    // Regions without a vote take a neighbouring region's level (breadth first, in pixel
    // order, so deterministic).
    let mut queue: std::collections::VecDeque<usize> = hole_pts
        .iter()
        .copied()
        .filter(|&p| label[region[p]] != NONE)
        .collect();
    let mut px_label: Vec<u8> = vec![NONE; w * h];
    for &p in &hole_pts {
        px_label[p] = label[region[p]];
    }
    while let Some(a) = queue.pop_front() {
        for q in neighbours4(a).into_iter().flatten() {
            if hole[q] && px_label[q] == NONE {
                px_label[q] = px_label[a];
                queue.push_back(q);
            }
        }
    }
    // Pixels only diagonally attached to the rest (8-connected components): the level
    // of their first labelled 8-neighbour, else the border's majority.
    let n_lo = border.iter().filter(|&&q| level[q] == 0).count();
    let n_hi = border.iter().filter(|&&q| level[q] == 1).count();
    for &p in &hole_pts {
        if px_label[p] == NONE {
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            let mut l = (n_hi > n_lo) as u8;
            'n: for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                        let q = at(nx as usize, ny as usize);
                        if hole[q] && px_label[q] != NONE {
                            l = px_label[q];
                            break 'n;
                        }
                    }
                }
            }
            px_label[p] = l;
        }
    }
    part.side = px_label;
    Some(part)
}

/// Centroid, unit principal direction and whether the points lie on a line (the minor
/// axis's variance under a tenth of the major's) of `pts`; `None` for fewer than 2.
fn principal_axis(pts: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2], bool)> {
    if pts.len() < 2 {
        return None;
    }
    let m = pts.len() as f64;
    let c = pts
        .iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0] / m, a[1] + p[1] / m]);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let d = sub(*p, c);
        sxx += d[0] * d[0];
        sxy += d[0] * d[1];
        syy += d[1] * d[1];
    }
    let tr = sxx + syy;
    let disc = ((sxx - syy) * (sxx - syy) + 4.0 * sxy * sxy).sqrt();
    let (l1, l2) = (0.5 * (tr + disc), 0.5 * (tr - disc));
    if l1 <= 0.0 {
        return None;
    }
    let ang = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some((c, [ang.cos(), ang.sin()], l2 <= 0.1 * l1))
}

/// The polyline of a trace along axis `d` through `c`: the mean perpendicular offset in
/// 2 px bins of the projection `[t_min, t_max]`, extended `far` along its end tangents.
fn binned_curve(
    pts: &[[f64; 2]],
    c: [f64; 2],
    d: [f64; 2],
    t_min: f64,
    t_max: f64,
    far: f64,
) -> Option<Vec<[f64; 2]>> {
    let nb = (((t_max - t_min) / 2.0).ceil() as usize).max(1);
    let mut acc = vec![(0.0f64, 0.0f64, 0usize); nb];
    let nrm = [-d[1], d[0]];
    for &p in pts {
        let t = dot(sub(p, c), d);
        let k = (((t - t_min) / 2.0) as usize).min(nb - 1);
        acc[k].0 += t;
        acc[k].1 += dot(sub(p, c), nrm);
        acc[k].2 += 1;
    }
    let mut poly: Vec<[f64; 2]> = acc
        .iter()
        .filter(|a| a.2 > 0)
        .map(|a| {
            let (t, o) = (a.0 / a.2 as f64, a.1 / a.2 as f64);
            [c[0] + t * d[0] + o * nrm[0], c[1] + t * d[1] + o * nrm[1]]
        })
        .collect();
    if poly.len() < 2 {
        return None;
    }
    let ext = |a: [f64; 2], b: [f64; 2]| {
        let v = sub(a, b);
        let l = dot(v, v).sqrt().max(1e-9);
        [a[0] + far * v[0] / l, a[1] + far * v[1] / l]
    };
    let first = ext(poly[0], poly[1]);
    let last = ext(poly[poly.len() - 1], poly[poly.len() - 2]);
    poly.insert(0, first);
    poly.push(last);
    Some(poly)
}

/// The point at axis coordinate `te` on the axis `(c, d)` and the axis direction. (A
/// quadratic fit of the trace's offsets, for a curved wall's tangent at the entry, was
/// tried: on the ~12 px of trace there is, it extrapolates the pixel staircase of a
/// slanted straight wall into slopes of the wrong sign.)
fn anchor(c: [f64; 2], d: [f64; 2], te: f64) -> ([f64; 2], [f64; 2]) {
    ([c[0] + te * d[0], c[1] + te * d[1]], d)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    //! Synthetic height fields with known truth: the whole height fill
    //! ([`crate::fill::inpaint_mosaic`] with its defaults) against the field it was cut from.
    use super::*;
    use crate::fill::{Mosaic, Options, inpaint_mosaic};

    /// Fills `hole` of the field `f` (known truth) with the default options; returns the
    /// filled heights and colours.
    fn fill(
        w: usize,
        h: usize,
        f: &dyn Fn(usize, usize) -> f64,
        rgb: &dyn Fn(usize, usize) -> [u8; 3],
        hole: &dyn Fn(usize, usize) -> bool,
    ) -> Mosaic {
        let mut m = Mosaic {
            w,
            h,
            rgb: (0..w * h).map(|p| rgb(p % w, p / w)).collect(),
            height: (0..w * h).map(|p| f(p % w, p / w) as f32).collect(),
            mask: (0..w * h).map(|p| hole(p % w, p / w)).collect(),
        };
        for p in 0..w * h {
            if m.mask[p] {
                // The occluder's top: what the fill must not see.
                m.height[p] = 9.0;
                m.rgb[p] = [255, 0, 255];
            }
        }
        let opts = Options {
            do_color: true,
            ..Default::default()
        };
        inpaint_mosaic(&mut m, &opts).unwrap();
        m
    }

    /// RMSE over the hole pixels farther than 1 px from the true edge (where `top` changes
    /// between 4-neighbours), and the largest distance (px) from a filled edge pixel to the
    /// nearest true one along the column, over the hole's columns.
    fn score(
        m: &Mosaic,
        f: &dyn Fn(usize, usize) -> f64,
        hole: &dyn Fn(usize, usize) -> bool,
        cut: f64,
    ) -> (f64, f64) {
        let (w, h) = (m.w, m.h);
        let high = |x: usize, y: usize| f(x, y) >= cut;
        let near_edge = |x: usize, y: usize| {
            let (x0, x1, y0, y1) = (
                x.saturating_sub(1),
                (x + 1).min(w - 1),
                y.saturating_sub(1),
                (y + 1).min(h - 1),
            );
            (y0..=y1).any(|yy| (x0..=x1).any(|xx| high(xx, yy) != high(x, y)))
        };
        let (mut se, mut n) = (0.0, 0usize);
        let mut worst: f64 = 0.0;
        for x in 0..w {
            let mut tr = vec![];
            let mut ours = vec![];
            for y in 0..h {
                if !hole(x, y) {
                    continue;
                }
                let v = m.height[y * w + x] as f64;
                if !near_edge(x, y) {
                    se += (v - f(x, y)).powi(2);
                    n += 1;
                }
                if y > 0 && hole(x, y - 1) {
                    if high(x, y) != high(x, y - 1) {
                        tr.push(y as f64);
                    }
                    if (v >= cut) != (m.height[(y - 1) * w + x] as f64 >= cut) {
                        ours.push(y as f64);
                    }
                }
            }
            for &o in &ours {
                let d = tr
                    .iter()
                    .map(|&t| (t - o).abs())
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(d);
            }
            for &t in &tr {
                let d = ours
                    .iter()
                    .map(|&o| (t - o).abs())
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(d);
            }
        }
        ((se / n.max(1) as f64).sqrt(), worst)
    }

    fn quay_rgb(x: usize, y: usize, edge: f64) -> [u8; 3] {
        // Quay: light concrete with slab joints; water: dark blue with ripples.
        if (y as f64) < edge {
            let j = if x.is_multiple_of(16) || y.is_multiple_of(16) {
                40
            } else {
                0
            };
            [200 - j, 195 - j, 185 - j]
        } else {
            let r = ((x as f64 * 0.7).sin() * 6.0 + (y as f64 * 0.5).cos() * 6.0) as i32;
            [(30 + r) as u8, (60 + r) as u8, (90 + r) as u8]
        }
    }

    #[test]
    fn a_straight_quay_wall_continues_straight_through_the_hole() {
        let (w, h) = (160, 110);
        // The quay edge at y = 40 + 0.1 x: a slanted straight wall, 3 m high.
        let edge = |x: usize| 40.0 + 0.1 * x as f64;
        let f = |x: usize, y: usize| {
            if (y as f64) < edge(x) {
                3.0
            } else {
                0.02 * (x % 3) as f64
            }
        };
        let hole = |x: usize, y: usize| (40..110).contains(&x) && (25..80).contains(&y);
        let m = fill(w, h, &f, &|x, y| quay_rgb(x, y, edge(x)), &hole);
        let (rmse, edge_err) = score(&m, &f, &hole, 1.5);
        assert!(rmse <= 0.05, "RMSE {rmse:.4} m");
        assert!(edge_err <= 1.0, "edge off by {edge_err} px");
        // Colour: each side from its own surface.
        let mut wrong = 0;
        let mut n = 0;
        for y in 0..h {
            for x in 0..w {
                if hole(x, y) && (y as f64 - edge(x)).abs() > 1.5 {
                    let c = m.rgb[y * w + x];
                    let quay_like = c[0] > 120;
                    wrong += (quay_like != ((y as f64) < edge(x))) as usize;
                    n += 1;
                }
            }
        }
        assert!(
            wrong * 100 <= 2 * n,
            "{wrong} of {n} hole pixels on the wrong surface"
        );
    }

    #[test]
    fn a_curved_wall_follows_the_curve_its_two_ends_imply() {
        let (w, h) = (180, 120);
        // A circular quay front of radius 150 px, centred far below.
        let edge = |x: usize| 175.0 - (150.0f64 * 150.0 - (x as f64 - 90.0).powi(2)).sqrt() + 10.0;
        let f = |x: usize, y: usize| if (y as f64) < edge(x) { 2.5 } else { 0.0 };
        let hole = |x: usize, y: usize| (55..125).contains(&x) && (15..70).contains(&y);
        let m = fill(w, h, &f, &|x, y| quay_rgb(x, y, edge(x)), &hole);
        let (rmse, edge_err) = score(&m, &f, &hole, 1.25);
        assert!(rmse <= 0.05, "RMSE {rmse:.4} m");
        assert!(edge_err <= 1.0, "edge off by {edge_err} px");
    }

    #[test]
    fn a_vessel_along_the_quay_is_filled_from_the_water() {
        let (w, h) = (200, 100);
        // Quay above y = 30 with a one-cell ramp (4 px) as bev-render draws a wall.
        let f = |_x: usize, y: usize| match y {
            0..=27 => 3.0,
            28..=31 => 3.0 - 0.75 * (y as f64 - 27.5),
            _ => 0.0,
        };
        // Over the wall's ramp (segment's masks are dilated) and once 5 px onto the quay,
        // running off the map's right edge: one wall end.
        for top in [28, 23] {
            let hole = |x: usize, y: usize| x >= 40 && (top..70).contains(&y);
            let m = fill(w, h, &f, &|x, y| quay_rgb(x, y, 30.0), &hole);
            // Away from the ramp the truth is a step.
            let (mut se, mut n) = (0.0, 0);
            for y in 0..h {
                for x in 0..w {
                    if hole(x, y) && !(27..=32).contains(&y) {
                        se += (m.height[y * w + x] as f64 - f(x, y)).powi(2);
                        n += 1;
                    }
                }
            }
            let rmse = (se / n as f64).sqrt();
            assert!(rmse <= 0.05, "top {top}: RMSE {rmse:.4} m");
            {
                let (_, edge_err) = score(&m, &f, &hole, 1.5);
                assert!(edge_err <= 1.0, "edge off by {edge_err} px");
            }
        }
    }

    #[test]
    fn a_car_on_a_15_cm_curb_gets_a_smooth_fill() {
        let (w, h) = (80, 60);
        let f = |x: usize, y: usize| {
            if y < 30 {
                0.15 + 0.001 * x as f64
            } else {
                0.001 * x as f64
            }
        };
        let hole = |x: usize, y: usize| (25..55).contains(&x) && (22..40).contains(&y);
        let mut known = vec![f64::NAN; w * h];
        let mut hm = vec![false; w * h];
        for p in 0..w * h {
            hm[p] = hole(p % w, p / w);
            if !hm[p] {
                known[p] = f(p % w, p / w);
            }
        }
        assert!(analyse(w, h, &known, &hm, MIN_STEP_M).is_none());
        let m = fill(w, h, &f, &|_, _| [90, 90, 90], &hole);
        let (mut se, mut n) = (0.0, 0);
        for p in 0..w * h {
            if hm[p] {
                se += (m.height[p] as f64 - f(p % w, p / w)).powi(2);
                n += 1;
            }
        }
        let rmse = (se / n as f64).sqrt();
        assert!(rmse <= 0.05, "RMSE {rmse:.4} m");
        // No ramp either way: the fill stays within the curb's two levels.
        assert!(m.height.iter().all(|&v| (-0.01..0.25).contains(&v)));
    }

    #[test]
    fn slopes_and_berms_are_terrain() {
        let (w, h) = (100, 80);
        let slope = |_x: usize, y: usize| 0.08 * y as f64;
        let berm = |_x: usize, y: usize| 2.0 / (1.0 + (-(y as f64 - 40.0) / 4.0).exp());
        let hole = |x: usize, y: usize| (30..70).contains(&x) && (25..55).contains(&y);
        for (name, f) in [
            ("slope", &slope as &dyn Fn(usize, usize) -> f64),
            ("berm", &berm),
        ] {
            let mut known = vec![f64::NAN; w * h];
            let mut hm = vec![false; w * h];
            for p in 0..w * h {
                hm[p] = hole(p % w, p / w);
                if !hm[p] {
                    known[p] = f(p % w, p / w);
                }
            }
            assert!(analyse(w, h, &known, &hm, MIN_STEP_M).is_none(), "{name}");
        }
    }

    #[test]
    fn two_levels_need_tight_separated_clusters() {
        let mut b: Vec<f64> = (0..70).map(|i| 0.01 * (i % 3) as f64).collect();
        b.extend((0..25).map(|_| 2.5));
        let (lo, hi) = two_levels(&b, 1.0).expect("two levels");
        assert!(lo < 0.05 && (hi - 2.5).abs() < 1e-9);
        for range in [0.8, 10.0] {
            let s: Vec<f64> = (0..100).map(|i| range * i as f64 / 100.0).collect();
            assert_eq!(two_levels(&s, 0.5), None, "{range}");
        }
        // A level of under 5 % (a few noisy pixels) is not a level.
        let mut n: Vec<f64> = (0..98).map(|_| 2.5).collect();
        n.extend([0.0, 0.0]);
        assert_eq!(two_levels(&n, 0.5), None);
        // Under the least step: terrain.
        let mut c: Vec<f64> = (0..50).map(|_| 0.15).collect();
        c.extend((0..50).map(|_| 0.0));
        assert_eq!(two_levels(&c, MIN_STEP_M), None);
    }
}
