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
use rayon::prelude::*;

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

/// Offsets of the 13 neighbour cells that come after a cell in lexicographic order: with
/// the cell itself they visit every unordered pair of neighbouring cells exactly once.
fn forward_neighbours() -> Vec<[i32; 3]> {
    let mut v = vec![];
    for dx in -1..=1 {
        for dy in -1..=1 {
            for dz in -1..=1 {
                if [dx, dy, dz] > [0, 0, 0] {
                    v.push([dx, dy, dz]);
                }
            }
        }
    }
    v
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

struct UnionFind {
    parent: Vec<u32>,
    rank: Vec<u8>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n as u32).collect(),
            rank: vec![0; n],
        }
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            // Path halving.
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        let (ka, kb) = (self.rank[ra as usize], self.rank[rb as usize]);
        if ka < kb {
            self.parent[ra as usize] = rb;
        } else {
            self.parent[rb as usize] = ra;
            if ka == kb {
                self.rank[ra as usize] += 1;
            }
        }
    }
}

/// Clusters the points `active` (indices into `points`, each at most once) that lie
/// closer than `distance` (strictly, Euclidean, in 3D).
pub fn cluster(points: &[[f32; 3]], active: &[u32], distance: f64) -> Result<Clusters, MergeError> {
    if !(distance.is_finite() && distance > 0.0) {
        return Err(MergeError::BadDistance(distance));
    }
    let n = active.len();
    if n < 2 {
        return Ok(Clusters::default());
    }
    let inv = 1.0 / distance;
    let limit = (1i64 << 30) as f64;
    // 1. Hash: sort points by cell so a cell is a contiguous run.
    let mut keyed: Vec<([i32; 3], u32)> = active
        .par_iter()
        .map(|&i| {
            let p = points[i as usize];
            let mut k = [0i32; 3];
            for a in 0..3 {
                let c = (p[a] as f64 * inv).floor();
                if !(c.abs() < limit) {
                    return Err(MergeError::OutOfRange {
                        index: i,
                        pos: p,
                        distance,
                    });
                }
                k[a] = c as i32;
            }
            Ok((k, i))
        })
        .collect::<Result<_, _>>()?;
    keyed.par_sort_unstable();
    let mut cell_start: Vec<u32> = Vec::with_capacity(n / 2 + 1);
    let mut cell_of: FxHashMap<[i32; 3], u32> = map_with_capacity(n / 2 + 1);
    for (s, (k, _)) in keyed.iter().enumerate() {
        if s == 0 || keyed[s - 1].0 != *k {
            cell_of.insert(*k, cell_start.len() as u32);
            cell_start.push(s as u32);
        }
    }
    cell_start.push(n as u32);
    let pos: Vec<[f32; 3]> = keyed.iter().map(|&(_, i)| points[i as usize]).collect();

    // 2. Pairs closer than the distance, in sorted-position indices.
    let d2 = distance * distance;
    let offsets = forward_neighbours();
    let ncells = cell_start.len() - 1;
    let pairs: Vec<(u32, u32)> = (0..ncells)
        .into_par_iter()
        .fold(Vec::new, |mut out, c| {
            let (a0, a1) = (cell_start[c] as usize, cell_start[c + 1] as usize);
            for s in a0..a1 {
                for t in s + 1..a1 {
                    if dist2(pos[s], pos[t]) < d2 {
                        out.push((s as u32, t as u32));
                    }
                }
            }
            let k = keyed[a0].0;
            for o in &offsets {
                let nk = [k[0] + o[0], k[1] + o[1], k[2] + o[2]];
                if let Some(&nc) = cell_of.get(&nk) {
                    let (b0, b1) = (
                        cell_start[nc as usize] as usize,
                        cell_start[nc as usize + 1] as usize,
                    );
                    for s in a0..a1 {
                        for t in b0..b1 {
                            if dist2(pos[s], pos[t]) < d2 {
                                out.push((s as u32, t as u32));
                            }
                        }
                    }
                }
            }
            out
        })
        .reduce(Vec::new, |mut a, mut b| {
            if a.len() < b.len() {
                std::mem::swap(&mut a, &mut b);
            }
            a.extend_from_slice(&b);
            a
        });
    if pairs.is_empty() {
        return Ok(Clusters::default());
    }

    // 3. Union-find: connected components of the pair graph.
    let mut uf = UnionFind::new(n);
    for &(s, t) in &pairs {
        uf.union(s, t);
    }
    // Adjacency (CSR) of the pair graph, both directions.
    let mut deg = vec![0u32; n + 1];
    for &(s, t) in &pairs {
        deg[s as usize] += 1;
        deg[t as usize] += 1;
    }
    let mut adj_start = vec![0u32; n + 1];
    for s in 0..n {
        adj_start[s + 1] = adj_start[s] + deg[s];
    }
    let mut fill = adj_start.clone();
    let mut adj = vec![0u32; pairs.len() * 2];
    for &(s, t) in &pairs {
        adj[fill[s as usize] as usize] = t;
        fill[s as usize] += 1;
        adj[fill[t as usize] as usize] = s;
        fill[t as usize] += 1;
    }
    let mut members: FxHashMap<u32, Vec<u32>> = map_with_capacity(pairs.len().min(n));
    for s in 0..n as u32 {
        if deg[s as usize] > 0 {
            let r = uf.find(s);
            members.entry(r).or_default().push(s);
        }
    }
    let mut comps: Vec<Vec<u32>> = members.into_values().collect();
    // Claim order is point index order, as Open3D's loop over vertices.
    let point_of = |s: u32| keyed[s as usize].1;
    comps
        .par_iter_mut()
        .for_each(|c| c.sort_unstable_by_key(|&s| point_of(s)));
    let components = comps.len();

    // 4. Greedy seeds inside each component.
    let mut local = vec![u32::MAX; n];
    for c in &comps {
        for (j, &s) in c.iter().enumerate() {
            local[s as usize] = j as u32;
        }
    }
    let mut clusters: Vec<Vec<u32>> = comps
        .par_iter()
        .flat_map_iter(|c| {
            let mut claimed = vec![false; c.len()];
            let mut out: Vec<Vec<u32>> = vec![];
            for (j, &s) in c.iter().enumerate() {
                if claimed[j] {
                    continue;
                }
                claimed[j] = true;
                let mut cl = vec![point_of(s)];
                let nb = &adj[adj_start[s as usize] as usize..adj_start[s as usize + 1] as usize];
                for &t in nb {
                    let lt = local[t as usize] as usize;
                    if !claimed[lt] {
                        claimed[lt] = true;
                        cl.push(point_of(t));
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
        pairs: pairs.len(),
        components,
    })
}

/// Clusters all points (what Open3D's `merge_close_vertices` does).
pub fn cluster_all(points: &[[f32; 3]], distance: f64) -> Result<Clusters, MergeError> {
    let all: Vec<u32> = (0..points.len() as u32).collect();
    cluster(points, &all, distance)
}

#[cfg(test)]
mod tests {
    use super::*;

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
