//! Cross-chart triangles: finding and repairing the UVs a vertex merge garbled.
//!
//! A texture atlas cuts the surface into charts; along a chart seam every vertex exists
//! twice, same position, one UV per chart. When `remesh` merges vertices it keeps one of
//! the copies, so the triangles of the other chart that used the dropped copy now reach
//! into the first chart's UV island: their UV triangle spans the atlas (huge) or is
//! mirrored. Baking them as they are would paint a streak across other charts.
//!
//! Detection, per primitive:
//! 1. *Suspicious* triangles: an edge whose UV length (texels) per metre exceeds
//!    [`STRETCH_LIMIT`] × the primitive's median, or a UV winding opposite to the one
//!    that holds ≥ 90 % of the primitive's UV area (the charts are not mirrored then).
//! 2. Charts: connected components of the vertices of the trusted (not suspicious)
//!    triangles. Each vertex a trusted triangle uses belongs to one chart.
//! 3. A suspicious triangle whose corners lie in different charts (or partly in none) is
//!    cross-chart. A suspicious triangle with all corners in one chart is only stretched
//!    (e.g. a wall flattened by remesh) and is baked as it is.
//!
//! Repair: each cross-chart triangle is assigned the chart most of its edge neighbours
//! belong to (label propagation, starting from its corners' majority), because its
//! neighbours, not its garbled corners, say on which side of the seam it lies. Every
//! corner outside that chart gets a copy of its vertex (same position, normal, color)
//! whose UV is the chart's local affine map (least squares over the chart's vertices
//! nearby, in the tangent plane) evaluated at the vertex: the UV the dropped copy had,
//! up to the chart's local distortion. All triangles that need the same vertex in the same
//! chart share one copy, so the repaired chart stays watertight. Triangle corner
//! positions do not change; only vertices are appended and indices of repaired
//! triangles point at the copies. A triangle whose map cannot be fitted is not baked and
//! is reported as unfixed.

use deocclude::labels::UnionFind;
use std::collections::HashMap;

/// An edge longer in UV than this many times the median texels per metre is suspicious.
pub const STRETCH_LIMIT: f64 = 6.0;
/// UV edges shorter than this many texels are never suspicious by stretch alone.
const MIN_TEXELS: f64 = 3.0;

/// The outcome of [`repair`] for one primitive.
#[derive(Debug, Clone, Default)]
pub struct Repair {
    /// Cross-chart triangles among those asked for.
    pub found: usize,
    /// Repaired by vertex copies.
    pub fixed: usize,
    /// Cross-chart triangles not asked for (outside the mask), left as they are.
    pub found_elsewhere: usize,
    /// Triangles that must not be baked (cross-chart, no map could be fitted).
    pub skip: Vec<bool>,
    /// Vertices to append: `(source vertex, new UV)`.
    pub copies: Vec<(u32, [f32; 2])>,
    /// Triangles whose indices change: `(triangle, new corner indices)`.
    pub reindexed: Vec<(usize, [u32; 3])>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Finds cross-chart triangles of one primitive and plans their repair. `wanted[t]` says
/// which triangles will be baked (only those are repaired); `tex_size` is the texture's
/// size in texels, which makes UV lengths comparable across axes.
pub fn repair(
    positions: &[[f32; 3]],
    uv: &[[f32; 2]],
    indices: &[[u32; 3]],
    wanted: &[bool],
    tex_size: (u32, u32),
) -> Repair {
    let nt = indices.len();
    let nv = positions.len();
    let (tw, th) = (tex_size.0 as f64, tex_size.1 as f64);
    let pos = |i: u32| positions[i as usize].map(|c| c as f64);
    let tex = |i: u32| {
        let q = uv[i as usize];
        [q[0] as f64 * tw, q[1] as f64 * th]
    };
    let uv_area2 = |t: &[u32; 3]| {
        let (a, b, c) = (tex(t[0]), tex(t[1]), tex(t[2]));
        (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    };

    // 1. Suspicious triangles.
    let mut ratios: Vec<f64> = Vec::with_capacity(nt * 3);
    for t in indices {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let l = norm(sub(pos(a), pos(b)));
            let (ta, tb) = (tex(a), tex(b));
            let tl = ((ta[0] - tb[0]).powi(2) + (ta[1] - tb[1]).powi(2)).sqrt();
            if l > 1e-9 && tl > 1e-9 {
                ratios.push(tl / l);
            }
        }
    }
    let mut out = Repair {
        skip: vec![false; nt],
        ..Default::default()
    };
    if ratios.is_empty() {
        return out;
    }
    let mid = ratios.len() / 2;
    let median = *ratios.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
    let (mut pos_area, mut neg_area) = (0.0, 0.0);
    for t in indices {
        let a = uv_area2(t);
        if a > 0.0 {
            pos_area += a;
        } else {
            neg_area -= a;
        }
    }
    let total = pos_area + neg_area;
    let dominant = if pos_area >= 0.9 * total {
        1.0
    } else if neg_area >= 0.9 * total {
        -1.0
    } else {
        0.0
    };
    let suspicious: Vec<bool> = indices
        .iter()
        .map(|t| {
            let stretched = (0..3).any(|k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let l = norm(sub(pos(a), pos(b)));
                let (ta, tb) = (tex(a), tex(b));
                let tl = ((ta[0] - tb[0]).powi(2) + (ta[1] - tb[1]).powi(2)).sqrt();
                tl > MIN_TEXELS && tl > STRETCH_LIMIT * median * l
            });
            let a = uv_area2(t);
            let inverted = dominant != 0.0 && a * dominant < 0.0 && a.abs() > 0.5;
            stretched || inverted
        })
        .collect();
    if !suspicious.iter().any(|&s| s) {
        return out;
    }

    // 2. Charts of the trusted triangles.
    let mut dsu = UnionFind::new(nv);
    let mut trusted_vertex = vec![false; nv];
    for (t, &s) in indices.iter().zip(&suspicious) {
        if !s {
            dsu.union(t[0], t[1]);
            dsu.union(t[1], t[2]);
            for &i in t {
                trusted_vertex[i as usize] = true;
            }
        }
    }
    let chart: Vec<Option<u32>> = (0..nv as u32)
        .map(|v| trusted_vertex[v as usize].then(|| dsu.find(v)))
        .collect();

    // 3. Cross-chart triangles.
    let is_cross = |t: &[u32; 3]| {
        let c = t.map(|i| chart[i as usize]);
        let known: Vec<u32> = c.iter().flatten().copied().collect();
        !known.is_empty() && (known.len() < 3 || known.iter().any(|&k| k != known[0]))
    };
    let mut cross: Vec<usize> = vec![];
    for (ti, t) in indices.iter().enumerate() {
        if suspicious[ti] && is_cross(t) {
            if wanted[ti] {
                cross.push(ti);
            } else {
                out.found_elsewhere += 1;
            }
        }
    }
    out.found = cross.len();
    if cross.is_empty() {
        return out;
    }

    // Labels: the chart most triangles around the corners belong to (trusted ones by
    // their chart, cross-chart ones by their current label). Neighbours through any
    // corner, not just edges: at a seam the edge neighbours can tie one to one, while
    // the corner away from the seam is surrounded by its own chart.
    let mut incident: Vec<Vec<u32>> = vec![vec![]; nv];
    for (ti, t) in indices.iter().enumerate() {
        for &i in t {
            incident[i as usize].push(ti as u32);
        }
    }
    let mut label: HashMap<usize, u32> = HashMap::new();
    for pass in 0..16 {
        let mut changed = false;
        for &ti in &cross {
            let t = indices[ti];
            let candidates: Vec<u32> = t.iter().filter_map(|&i| chart[i as usize]).collect();
            let mut votes: Vec<u32> = vec![];
            for &i in &t {
                for &n in &incident[i as usize] {
                    let n = n as usize;
                    if n == ti {
                        continue;
                    }
                    let l = if suspicious[n] {
                        if pass == 0 {
                            None
                        } else {
                            label.get(&n).copied()
                        }
                    } else {
                        chart[indices[n][0] as usize]
                    };
                    if let Some(l) = l.filter(|l| candidates.contains(l)) {
                        votes.push(l);
                    }
                }
            }
            let cur = label.get(&ti).copied();
            let best = if votes.is_empty() {
                cur.unwrap_or_else(|| majority(candidates.iter().copied()))
            } else {
                majority_or(votes.iter().copied(), cur)
            };
            if cur != Some(best) {
                label.insert(ti, best);
                changed = true;
            }
        }
        if !changed && pass > 0 {
            break;
        }
    }

    // Vertex adjacency, for the local fits.
    let mut adj: Vec<Vec<u32>> = vec![vec![]; nv];
    for t in indices {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            adj[a as usize].push(b);
            adj[b as usize].push(a);
        }
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }

    // 4. One copy per (vertex, chart).
    let mut copy_of: HashMap<(u32, u32), Option<u32>> = HashMap::new();
    for &ti in &cross {
        let x = label[&ti];
        let t = indices[ti];
        let mut new_t = t;
        let mut ok = true;
        for k in 0..3 {
            if chart[t[k] as usize] == Some(x) {
                continue;
            }
            let slot = *copy_of.entry((t[k], x)).or_insert_with(|| {
                fit_uv(t[k], x, positions, uv, &chart, &adj).map(|q| {
                    out.copies.push((t[k], q));
                    (nv + out.copies.len() - 1) as u32
                })
            });
            match slot {
                Some(v) => new_t[k] = v,
                None => ok = false,
            }
        }
        if ok {
            out.reindexed.push((ti, new_t));
            out.fixed += 1;
        } else {
            out.skip[ti] = true;
        }
    }
    out
}

fn majority(it: impl Iterator<Item = u32>) -> u32 {
    let mut v: Vec<u32> = it.collect();
    v.sort_unstable();
    let Some(&first) = v.first() else { return 0 };
    let mut best = (0usize, first);
    let mut i = 0;
    while i < v.len() {
        let j = v[i..].iter().take_while(|&&x| x == v[i]).count();
        if j > best.0 {
            best = (j, v[i]);
        }
        i += j;
    }
    best.1
}

/// Majority, keeping `cur` on a tie with it.
fn majority_or(it: impl Iterator<Item = u32>, cur: Option<u32>) -> u32 {
    let mut counts: HashMap<u32, usize> = HashMap::new();
    for x in it {
        *counts.entry(x).or_default() += 1;
    }
    let top = counts.values().copied().max().unwrap_or(0);
    if let Some(c) = cur
        && counts.get(&c).copied().unwrap_or(0) == top
    {
        return c;
    }
    counts
        .into_iter()
        .filter(|&(_, n)| n == top)
        .map(|(k, _)| k)
        .min()
        .or(cur)
        .unwrap_or(0)
}

/// UV of vertex `v` under chart `x`'s local affine map: weighted least squares over the
/// chart's vertices within a few rings of `v`, in the plane that best fits them.
fn fit_uv(
    v: u32,
    x: u32,
    positions: &[[f32; 3]],
    uv: &[[f32; 2]],
    chart: &[Option<u32>],
    adj: &[Vec<u32>],
) -> Option<[f32; 2]> {
    let pos = |i: u32| positions[i as usize].map(|c| c as f64);
    let origin = pos(v);
    // Rings of growing radius until the fit is well-posed.
    let mut seen: HashMap<u32, ()> = HashMap::from([(v, ())]);
    let mut frontier = vec![v];
    let mut samples: Vec<u32> = vec![];
    for _ring in 0..6 {
        let mut next = vec![];
        for &a in &frontier {
            for &b in &adj[a as usize] {
                if seen.insert(b, ()).is_none() {
                    next.push(b);
                    if chart[b as usize] == Some(x) {
                        samples.push(b);
                    }
                }
            }
        }
        frontier = next;
        if samples.len() >= 6
            && let Some(q) = solve(&samples, origin, &pos, uv)
        {
            return Some(q);
        }
        if frontier.is_empty() {
            break;
        }
    }
    if samples.len() >= 3 {
        solve(&samples, origin, &pos, uv)
    } else {
        None
    }
}

fn solve(
    samples: &[u32],
    origin: [f64; 3],
    pos: &impl Fn(u32) -> [f64; 3],
    uv: &[[f32; 2]],
) -> Option<[f32; 2]> {
    // Tangent plane: normal of the samples' covariance (smallest eigenvector via the
    // cross product of the two longest spread directions, robust enough for a patch).
    let d: Vec<[f64; 3]> = samples.iter().map(|&s| sub(pos(s), origin)).collect();
    let mut best_n = [0.0f64; 3];
    for i in 0..d.len() {
        for j in i + 1..d.len() {
            let n = cross(d[i], d[j]);
            let n = if dot(n, best_n) < 0.0 {
                [-n[0], -n[1], -n[2]]
            } else {
                n
            };
            best_n = [best_n[0] + n[0], best_n[1] + n[1], best_n[2] + n[2]];
        }
    }
    let ln = norm(best_n);
    let n = if ln > 1e-12 {
        best_n.map(|c| c / ln)
    } else {
        [0.0, 0.0, 1.0]
    };
    let seed = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = {
        let c = cross(n, seed);
        let l = norm(c);
        c.map(|x| x / l)
    };
    let e2 = cross(n, e1);
    // Normal equations of [1 s t]·[c a b]ᵀ = uv, weighted by inverse squared distance.
    let mut m = [[0.0f64; 3]; 3];
    let mut rhs = [[0.0f64; 2]; 3];
    let scale = d.iter().map(|q| norm(*q)).fold(0.0, f64::max).max(1e-9);
    for (k, &s) in samples.iter().enumerate() {
        let (a, b) = (dot(d[k], e1) / scale, dot(d[k], e2) / scale);
        let w = 1.0 / (a * a + b * b + 1e-3);
        let row = [1.0, a, b];
        let q = uv[s as usize];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += w * row[i] * row[j];
            }
            rhs[i][0] += w * row[i] * q[0] as f64;
            rhs[i][1] += w * row[i] * q[1] as f64;
        }
    }
    let det = det3(&m);
    // Collinear samples leave the map undetermined across the line.
    if det.is_nan() || det.abs() <= 1e-9 * m[0][0].powi(3) {
        return None;
    }
    let mut out = [0f32; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let mut mc = m;
        for i in 0..3 {
            mc[i][0] = rhs[i][c];
        }
        *o = (det3(&mc) / det) as f32;
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

fn det3(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A flat `n × n` grid of 1 m cells split at column `n/2` into two charts: chart A
    /// (west) maps to the atlas's left half as is, chart B (east) is rotated 90° and put
    /// in the right half. Seam vertices exist twice. Returns positions, UVs, triangles and
    /// the (A, B) copies of each seam vertex.
    /// Positions, UVs, triangles, seam pairs.
    pub type TwoCharts = (Vec<[f32; 3]>, Vec<[f32; 2]>, Vec<[u32; 3]>, Vec<(u32, u32)>);

    pub fn two_chart_grid(n: usize) -> TwoCharts {
        let half = n / 2;
        let mut pos = vec![];
        let mut uv = vec![];
        let mut ids = HashMap::new();
        let s = 0.4 / n as f32;
        for chart in 0..2 {
            let cols = if chart == 0 { 0..=half } else { half..=n };
            for c in cols {
                for r in 0..=n {
                    let (x, y) = (c as f32, r as f32);
                    let q = if chart == 0 {
                        [0.05 + x * s, 0.05 + y * s]
                    } else {
                        // Rotated by 90°: u from y, v from −x.
                        [0.55 + y * s, 0.05 + (n as f32 - x) * s]
                    };
                    ids.insert((chart, c, r), pos.len() as u32);
                    pos.push([x, y, 0.0]);
                    uv.push(q);
                }
            }
        }
        let mut tris = vec![];
        for c in 0..n {
            let chart = if c < half { 0 } else { 1 };
            for r in 0..n {
                let v = |dc: usize, dr: usize| ids[&(chart, c + dc, r + dr)];
                tris.push([v(0, 0), v(1, 0), v(1, 1)]);
                tris.push([v(0, 0), v(1, 1), v(0, 1)]);
            }
        }
        let seam = (0..=n)
            .map(|r| (ids[&(0, half, r)], ids[&(1, half, r)]))
            .collect();
        (pos, uv, tris, seam)
    }

    #[test]
    fn merged_seam_is_found_and_restored() {
        let n = 16;
        let (pos, uv, tris, seam) = two_chart_grid(n);
        let truth_uv = uv.clone();
        // What a vertex merge does: chart B's triangles now use chart A's seam copies.
        let remap: HashMap<u32, u32> = seam.iter().map(|&(a, b)| (b, a)).collect();
        let merged: Vec<[u32; 3]> = tris
            .iter()
            .map(|t| t.map(|i| *remap.get(&i).unwrap_or(&i)))
            .collect();
        let touched: Vec<bool> = merged.iter().zip(&tris).map(|(a, b)| a != b).collect();
        let n_touched = touched.iter().filter(|&&t| t).count();
        assert_eq!(n_touched, 2 * n);
        let wanted = vec![true; merged.len()];
        let r = repair(&pos, &uv, &merged, &wanted, (256, 256));
        assert_eq!(r.found, n_touched);
        assert_eq!(r.fixed, n_touched);
        // One copy per seam vertex, with chart B's original UV.
        assert_eq!(r.copies.len(), n + 1);
        // One copy per seam vertex, with chart B's original UV. The triangle at the
        // mesh border with two seam corners is ambiguous (extending chart A by one
        // triangle is as consistent as restoring chart B there): allow that one.
        let seam_copies: Vec<_> = r
            .copies
            .iter()
            .filter(|c| seam.iter().any(|s| s.0 == c.0))
            .collect();
        assert!(
            seam_copies.len() >= n && r.copies.len() <= n + 2,
            "{:?}",
            r.copies
        );
        for &&(src, q) in &seam_copies {
            let b = seam.iter().find(|s| s.0 == src).unwrap().1;
            let t = truth_uv[b as usize];
            assert!(
                (q[0] - t[0]).abs() < 1e-5 && (q[1] - t[1]).abs() < 1e-5,
                "{q:?} {t:?}"
            );
        }
        // Every repaired triangle is an undistorted piece of one chart again: its UV
        // triangle is its 3D triangle rotated and scaled by the atlas's texels per metre.
        let texels_per_m = 0.4 / n as f64 * 256.0;
        let mut restored = 0;
        for &(ti, new_t) in &r.reindexed {
            let uv_of = |i: u32| {
                if (i as usize) < pos.len() {
                    uv[i as usize]
                } else {
                    r.copies[i as usize - pos.len()].1
                }
            };
            for k in 0..3 {
                let (a, b) = (new_t[k], new_t[(k + 1) % 3]);
                let pos_of = |i: u32| {
                    if (i as usize) < pos.len() {
                        pos[i as usize]
                    } else {
                        pos[r.copies[i as usize - pos.len()].0 as usize]
                    }
                };
                let (pa, pb) = (pos_of(a), pos_of(b));
                let l3 = ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2)).sqrt() as f64;
                let (qa, qb) = (uv_of(a), uv_of(b));
                let lt = (((qa[0] - qb[0]) as f64 * 256.0).powi(2)
                    + ((qa[1] - qb[1]) as f64 * 256.0).powi(2))
                .sqrt();
                assert!((lt - l3 * texels_per_m).abs() < 1e-3, "{lt} vs {l3}");
            }
            if (0..3).all(|k| {
                let (g, w) = (uv_of(new_t[k]), truth_uv[tris[ti][k] as usize]);
                (g[0] - w[0]).abs() < 1e-5 && (g[1] - w[1]).abs() < 1e-5
            }) {
                restored += 1;
            }
        }
        assert!(
            restored >= n_touched - 1,
            "{restored} of {n_touched} restored"
        );
        // Not asked for: counted, not repaired.
        let r2 = repair(&pos, &uv, &merged, &vec![false; merged.len()], (256, 256));
        assert_eq!(
            (r2.found, r2.found_elsewhere, r2.copies.len()),
            (0, n_touched, 0)
        );
        // The unmerged mesh has none.
        let r3 = repair(&pos, &uv, &tris, &wanted, (256, 256));
        assert_eq!((r3.found, r3.found_elsewhere), (0, 0));
    }
}
