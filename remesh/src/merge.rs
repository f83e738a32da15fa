//! Distance-based vertex merge: a spatial hash with cell = merge distance finds every pair
//! of points closer than the distance, union-find groups the pairs into connected
//! components, and inside each component points are claimed greedily in index order by
//! the first unclaimed point (the seed) within the distance.
//!
//! Why not the union-find components themselves as clusters: single linkage chains.
//! On a mesh whose vertex spacing is below the merge distance every masked vertex is
//! connected to every other one, and collapsing a component would turn a whole vessel
//! footprint into one fan. The greedy seed rule bounds a cluster to the ball of radius
//! `distance` around its seed, which is also what Open3D's `merge_close_vertices` does
//! (seed in index order, claim the unclaimed neighbours of the seed), so both give the
//! same clusters on the same points. Components are independent, so they are claimed in
//! parallel.

use crate::fxhash::{FxHashMap, map_with_capacity};
use deocclude::labels::UnionFind;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Clusters of points to merge.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Clusters {
    /// Every cluster with at least two members: the seed first, then the points it
    /// claimed in ascending index order. Clusters are sorted by seed.
    pub clusters: Vec<Vec<u32>>,
    /// Pairs of points found closer than the distance.
    pub pairs: usize,
    /// Connected components of the pair graph with at least two points.
    pub components: usize,
}

impl Clusters {
    /// Points that disappear when every cluster collapses to one point.
    pub fn merged_count(&self) -> usize {
        self.clusters.iter().map(|c| c.len() - 1).sum()
    }
}

/// Why the merge cannot run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MergeError {
    #[error("merge distance must be a positive finite number of metres, got {0}")]
    BadDistance(f64),
    #[error("point {index} at {pos:?} is too far from the origin for merge distance {distance} m")]
    OutOfRange {
        index: u32,
        pos: [f32; 3],
        distance: f64,
    },
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

/// The spatial hash: points bucketed by XY cell of side = distance. Changed points lie on
/// the inpainted height field, so Z adds no selectivity worth a third hash axis; it is
/// checked by the exact distance. Small extents use a dense cell table (a counting sort,
/// no hashing at all); sparse points over a huge extent fall back to a hash map of cells.
struct Buckets {
    /// Points (original indices) in cell order ("slots"), and their positions.
    order: Vec<u32>,
    pos: Vec<[f32; 3]>,
    /// Slot of the `j`-th active point.
    slot_of: Vec<u32>,
    /// Cells: key and first slot (one past the end at the end). Dense: every cell of the
    /// `nx × ny` table, row-major, empty ones included; hash: occupied cells only.
    cells: Vec<u32>,
    keys: Vec<[i64; 2]>,
    lookup: Lookup,
}

enum Lookup {
    Dense { x0: i64, y0: i64, nx: i64, ny: i64 },
    Hash(FxHashMap<[i64; 2], u32>),
}

impl Buckets {
    fn new(points: &[[f32; 3]], active: &[u32], distance: f64) -> Result<Self, MergeError> {
        let inv = 1.0 / distance;
        let limit = (1i64 << 40) as f64;
        let keys: Vec<[i64; 2]> = active
            .par_iter()
            .map(|&i| {
                let p = points[i as usize];
                let cx = (p[0] as f64 * inv).floor();
                let cy = (p[1] as f64 * inv).floor();
                if !(cx.abs() < limit && cy.abs() < limit && p[2].is_finite()) {
                    return Err(MergeError::OutOfRange {
                        index: i,
                        pos: p,
                        distance,
                    });
                }
                Ok([cx as i64, cy as i64])
            })
            .collect::<Result<_, _>>()?;
        let n = active.len();
        let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for k in &keys {
            x0 = x0.min(k[0]);
            y0 = y0.min(k[1]);
            x1 = x1.max(k[0]);
            y1 = y1.max(k[1]);
        }
        let (nx, ny) = (x1 - x0 + 1, y1 - y0 + 1);
        let dense = (nx as i128 * ny as i128) <= (4 * n as i128 + (1 << 20));
        if dense {
            // Counting sort by dense cell index.
            let ncell = (nx * ny) as usize;
            let idx: Vec<u32> = keys
                .par_iter()
                .map(|k| ((k[1] - y0) * nx + (k[0] - x0)) as u32)
                .collect();
            let mut start = vec![0u32; ncell + 1];
            for &c in &idx {
                start[c as usize + 1] += 1;
            }
            for c in 0..ncell {
                start[c + 1] += start[c];
            }
            let mut fill = start.clone();
            let mut order = vec![0u32; n];
            let mut slot_of = vec![0u32; n];
            for (j, &c) in idx.iter().enumerate() {
                let s = fill[c as usize];
                order[s as usize] = active[j];
                slot_of[j] = s;
                fill[c as usize] += 1;
            }
            let pos = order.par_iter().map(|&i| points[i as usize]).collect();
            return Ok(Buckets {
                order,
                pos,
                slot_of,
                cells: start,
                keys: vec![],
                lookup: Lookup::Dense { x0, y0, nx, ny },
            });
        }
        let mut slots: Vec<(u64, u32)> = keys
            .iter()
            .enumerate()
            .map(|(j, k)| ((((k[1] - y0) as u64) << 32) | (k[0] - x0) as u64, j as u32))
            .collect();
        slots.par_sort_unstable();
        let order: Vec<u32> = slots.iter().map(|s| active[s.1 as usize]).collect();
        let mut slot_of = vec![0u32; n];
        let mut cells = Vec::new();
        let mut cell_keys = Vec::new();
        let mut map: FxHashMap<[i64; 2], u32> = map_with_capacity(n / 2 + 1);
        for (s, &(k, j)) in slots.iter().enumerate() {
            slot_of[j as usize] = s as u32;
            if s == 0 || slots[s - 1].0 != k {
                let key = [x0 + (k & 0xffff_ffff) as i64, y0 + (k >> 32) as i64];
                map.insert(key, cells.len() as u32);
                cells.push(s as u32);
                cell_keys.push(key);
            }
        }
        cells.push(n as u32);
        let pos = order.iter().map(|&i| points[i as usize]).collect();
        Ok(Buckets {
            order,
            pos,
            slot_of,
            cells,
            keys: cell_keys,
            lookup: Lookup::Hash(map),
        })
    }

    fn cell_count(&self) -> usize {
        self.cells.len() - 1
    }

    #[inline]
    fn key(&self, c: usize) -> [i64; 2] {
        match &self.lookup {
            Lookup::Dense { x0, y0, nx, .. } => [x0 + c as i64 % nx, y0 + c as i64 / nx],
            Lookup::Hash(_) => self.keys[c],
        }
    }

    #[inline]
    fn cell(&self, k: [i64; 2]) -> Option<usize> {
        match &self.lookup {
            Lookup::Dense { x0, y0, nx, ny } => {
                let (x, y) = (k[0] - x0, k[1] - y0);
                (x >= 0 && y >= 0 && x < *nx && y < *ny).then_some((y * nx + x) as usize)
            }
            Lookup::Hash(m) => m.get(&k).map(|&c| c as usize),
        }
    }

    #[inline]
    fn range(&self, c: usize) -> std::ops::Range<usize> {
        self.cells[c] as usize..self.cells[c + 1] as usize
    }
}

/// Clusters the points `active` (indices into `points`, each at most once) that lie
/// closer than `distance` (strictly, Euclidean, in 3D).
pub fn cluster(points: &[[f32; 3]], active: &[u32], distance: f64) -> Result<Clusters, MergeError> {
    if !(distance.is_finite() && distance > 0.0) {
        return Err(MergeError::BadDistance(distance));
    }
    if active.len() < 2 {
        return Ok(Clusters::default());
    }
    // 1. Hash.
    // Components come out in point order when `active` is ascending (as every caller
    // passes it); sort a copy otherwise.
    let sorted_copy;
    let active = if active.windows(2).all(|w| w[0] < w[1]) {
        active
    } else {
        let mut a = active.to_vec();
        a.sort_unstable();
        a.dedup();
        sorted_copy = a;
        &sorted_copy[..]
    };
    let n = active.len();
    let b = Buckets::new(points, active, distance)?;
    let ncells = b.cell_count();

    // 2. Pairs closer than the distance, in slot indices ([`join_pairs`]).
    let d2 = distance * distance;
    let (mut uf, paired, npairs) = join_pairs(&b, d2);
    if npairs == 0 {
        return Ok(Clusters::default());
    }

    // 3. Connected components of the pair graph as runs, by a counting sort on the root
    // visiting points in ascending index order: the claim order inside a component is
    // point index order, as in Open3D's loop over vertices.
    let roots: Vec<u32> = (0..n as u32)
        .map(|s| {
            if paired[s as usize] {
                uf.find(s)
            } else {
                u32::MAX
            }
        })
        .collect();
    drop(uf);
    drop(paired);
    let mut comp_start = vec![0u32; n + 1];
    for &r in &roots {
        if r != u32::MAX {
            comp_start[r as usize + 1] += 1;
        }
    }
    for r in 0..n {
        comp_start[r + 1] += comp_start[r];
    }
    let mut fill = comp_start.clone();
    let mut by_comp = vec![0u32; comp_start[n] as usize];
    for j in 0..n {
        let s = b.slot_of[j];
        let r = roots[s as usize];
        if r != u32::MAX {
            by_comp[fill[r as usize] as usize] = s;
            fill[r as usize] += 1;
        }
    }
    drop(fill);
    drop(roots);
    let mut cell_of = vec![0u32; n];
    for c in 0..ncells {
        for s in b.range(c) {
            cell_of[s] = c as u32;
        }
    }
    let runs: Vec<std::ops::Range<usize>> = (0..n)
        .filter(|&r| comp_start[r + 1] > comp_start[r])
        .map(|r| comp_start[r] as usize..comp_start[r + 1] as usize)
        .collect();
    let components = runs.len();

    // 4. Greedy seeds, components in parallel (they share no point).
    let claimed: Vec<AtomicBool> = (0..n).map(|_| AtomicBool::new(false)).collect();
    let mut clusters: Vec<Vec<u32>> = runs
        .par_iter()
        .flat_map_iter(|r| {
            let mut out: Vec<Vec<u32>> = vec![];
            for &s in &by_comp[r.clone()] {
                if claimed[s as usize].swap(true, Ordering::Relaxed) {
                    continue;
                }
                let mut cl = vec![b.order[s as usize]];
                // The pairs of s: the points closer than the distance in the 3 × 3 cells
                // around its own (the cells step 2 paired its cell with).
                let ps = b.pos[s as usize];
                let k = b.key(cell_of[s as usize] as usize);
                for oy in -1..=1 {
                    for ox in -1..=1 {
                        let Some(nc) = b.cell([k[0] + ox, k[1] + oy]) else {
                            continue;
                        };
                        for t in b.range(nc) {
                            if t != s as usize
                                && dist2(ps, b.pos[t]) < d2
                                && !claimed[t].swap(true, Ordering::Relaxed)
                            {
                                cl.push(b.order[t]);
                            }
                        }
                    }
                }
                if cl.len() > 1 {
                    cl[1..].sort_unstable();
                    out.push(cl);
                }
            }
            out
        })
        .collect();
    clusters.par_sort_unstable_by_key(|c| c[0]);
    Ok(Clusters {
        clusters,
        pairs: npairs,
        components,
    })
}

/// Step 2 of [`cluster`]: every pair of slots closer than `sqrt(d2)`, each cell with itself
/// and with its 4 forward neighbours (+x; −x+y, y, +x+y), so every pair is seen once. Pairs
/// are counted and joined by union-find as they are found, not stored: [`cluster`] finds
/// a seed's neighbours again in the 3 × 3 cells around it, which are the same points (the
/// pair list and its adjacency took 16 B per pair, 27.6 M pairs on a 0.05 m mesh).
/// Returns the union-find over slots, which slots have a pair, and the pair count.
fn join_pairs(b: &Buckets, d2: f64) -> (UnionFind, Vec<bool>, usize) {
    let n = b.pos.len();
    let mut uf = UnionFind::new(n);
    let mut paired = vec![false; n];
    let mut npairs = 0usize;
    let mut found = |s: usize, t: usize, uf: &mut UnionFind| {
        npairs += 1;
        uf.union(s as u32, t as u32);
        paired[s] = true;
        paired[t] = true;
    };
    let pos = &b.pos;
    for c in 0..b.cell_count() {
        let ra = b.range(c);
        if ra.is_empty() {
            continue;
        }
        for s in ra.clone() {
            for t in s + 1..ra.end {
                if dist2(pos[s], pos[t]) < d2 {
                    found(s, t, &mut uf);
                }
            }
        }
        let k = b.key(c);
        for o in [[1, 0], [-1, 1], [0, 1], [1, 1]] {
            if let Some(nc) = b.cell([k[0] + o[0], k[1] + o[1]]) {
                let rb = b.range(nc);
                for s in ra.clone() {
                    for t in rb.clone() {
                        if dist2(pos[s], pos[t]) < d2 {
                            found(s, t, &mut uf);
                        }
                    }
                }
            }
        }
    }
    (uf, paired, npairs)
}

/// Which of the points `active` lie in a connected component of the pair graph (points
/// closer than `distance`, as [`cluster`] joins them) that holds at least one point
/// `seed` accepts; one flag per entry of `active`, in its order. A region's `remesh`
/// keeps exactly the components that reach its core (`docs/scale.md`): [`cluster`]
/// claims points component by component, so the clusters of a kept component are the
/// ones a run over every point finds there.
pub fn reaching(
    points: &[[f32; 3]],
    active: &[u32],
    distance: f64,
    seed: impl Fn(u32) -> bool,
) -> Result<Vec<bool>, MergeError> {
    if !(distance.is_finite() && distance > 0.0) {
        return Err(MergeError::BadDistance(distance));
    }
    if active.is_empty() {
        return Ok(vec![]);
    }
    let b = Buckets::new(points, active, distance)?;
    let (mut uf, _, _) = join_pairs(&b, distance * distance);
    let n = active.len();
    let mut root_reaches = vec![false; n];
    let roots: Vec<u32> = (0..n).map(|j| uf.find(b.slot_of[j])).collect();
    for (j, &p) in active.iter().enumerate() {
        if seed(p) {
            root_reaches[roots[j] as usize] = true;
        }
    }
    Ok(roots.iter().map(|&r| root_reaches[r as usize]).collect())
}

/// Clusters all points (what Open3D's `merge_close_vertices` does).
pub fn cluster_all(points: &[[f32; 3]], distance: f64) -> Result<Clusters, MergeError> {
    let all: Vec<u32> = (0..points.len() as u32).collect();
    cluster(points, &all, distance)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reaching_keeps_whole_chains_that_touch_a_seed() {
        // Two chains 0.3 m apart point to point (merge distance 0.4 m), 5 m from each
        // other, and a lone point: only the chain holding the seed (its far end) is kept,
        // every point of it, and the clusters of the kept points are the ones found over
        // all points there.
        let mut pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.3, 0.0, 0.0]).collect();
        pts.extend((0..10).map(|i| [i as f32 * 0.3, 5.0, 0.0]));
        pts.push([20.0, 20.0, 0.0]);
        let active: Vec<u32> = (0..pts.len() as u32).collect();
        let keep = reaching(&pts, &active, 0.4, |p| p == 9).unwrap();
        assert_eq!(keep.iter().filter(|&&k| k).count(), 10);
        assert!(keep[..10].iter().all(|&k| k) && !keep[10..].iter().any(|&k| k));
        let kept: Vec<u32> = (0..10).collect();
        let all = cluster(&pts, &active, 0.4).unwrap();
        let part = cluster(&pts, &kept, 0.4).unwrap();
        let mine: Vec<Vec<u32>> = all.clusters.into_iter().filter(|c| c[0] < 10).collect();
        assert_eq!(part.clusters, mine);
        assert!(reaching(&pts, &active, 0.0, |_| true).is_err());
    }

    /// Open3D's loop, written out naively: O(n²), for checking.
    fn brute(points: &[[f32; 3]], d: f64) -> Vec<Vec<u32>> {
        let mut claimed = vec![false; points.len()];
        let mut out = vec![];
        for i in 0..points.len() {
            if claimed[i] {
                continue;
            }
            claimed[i] = true;
            let mut c = vec![i as u32];
            for j in 0..points.len() {
                if !claimed[j] && dist2(points[i], points[j]) < d * d {
                    claimed[j] = true;
                    c.push(j as u32);
                }
            }
            if c.len() > 1 {
                out.push(c);
            }
        }
        out
    }

    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn matches_the_greedy_rule_on_random_points() {
        let mut seed = 7;
        // Dense enough for chains across cells and negative coordinates.
        let pts: Vec<[f32; 3]> = (0..1500)
            .map(|_| {
                [
                    lcg(&mut seed) * 8.0 - 4.0,
                    lcg(&mut seed) * 8.0 - 4.0,
                    lcg(&mut seed) * 2.0,
                ]
            })
            .collect();
        for d in [0.05, 0.2, 0.4] {
            let got = cluster_all(&pts, d).unwrap();
            let want = brute(&pts, d);
            assert_eq!(got.clusters, want, "distance {d}");
            assert!(got.merged_count() > 0);
            for c in &got.clusters {
                for &m in &c[1..] {
                    assert!(dist2(pts[c[0] as usize], pts[m as usize]) < d * d);
                }
            }
        }
    }

    #[test]
    fn only_active_points_merge() {
        let pts = vec![
            [0.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.2, 0.0, 0.0],
            [5.0, 5.0, 5.0],
        ];
        let c = cluster(&pts, &[0, 2, 3], 0.4).unwrap();
        assert_eq!(c.clusters, vec![vec![0, 2]]);
        assert_eq!(c.merged_count(), 1);
        // A chain longer than the distance splits into seed balls.
        let chain: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.3, 0.0, 0.0]).collect();
        let c = cluster_all(&chain, 0.4).unwrap();
        assert_eq!(c.components, 1);
        assert_eq!(c.clusters.len(), 5);
        assert!(c.clusters.iter().all(|c| c.len() == 2));
    }

    #[test]
    fn rejects_bad_distance_and_far_points() {
        assert_eq!(
            cluster_all(&[[0.0; 3]], 0.0),
            Err(MergeError::BadDistance(0.0))
        );
        assert!(cluster_all(&[[0.0; 3]; 2], f64::NAN).is_err());
        assert!(matches!(
            cluster_all(&[[1e30, 0.0, 0.0], [0.0; 3]], 0.4),
            Err(MergeError::OutOfRange { .. })
        ));
    }
}
