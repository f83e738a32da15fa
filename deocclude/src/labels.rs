//! Connected components: one union-find and one mask labelling for every stage.
//!
//! Stages group pixels (segment's detections, inpaint's fill regions), runs, triangles
//! (remesh's atlas groups, texture-bake's charts) and points (remesh's merge). They all
//! use [`UnionFind`], whose root is always the smallest index of its set: a root is then
//! the set's first element in scan order, so numbering sets by their root numbers them in
//! scan order, on every run and whatever the order of the unions.
//!
//! Masks are labelled from their row runs ([`mask_runs`], [`run_components`]): a scan of
//! runs instead of a per-pixel flood, with the split by instance ids that inpaint fills by.
//! [`label_components`] is the same labelling written out per pixel (segment's objects).

/// Disjoint sets over `0..n` with the smallest index as each set's root.
#[derive(Debug, Clone)]
pub struct UnionFind(Vec<u32>);

impl UnionFind {
    /// `n` singletons.
    pub fn new(n: usize) -> Self {
        UnionFind((0..n as u32).collect())
    }

    /// Adds a singleton and returns its index.
    pub fn push(&mut self) -> u32 {
        let i = self.0.len() as u32;
        self.0.push(i);
        i
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The root (smallest member) of `a`'s set, halving the path on the way.
    #[inline]
    pub fn find(&mut self, mut a: u32) -> u32 {
        while self.0[a as usize] != a {
            let p = self.0[self.0[a as usize] as usize];
            self.0[a as usize] = p;
            a = p;
        }
        a
    }

    /// Joins the sets of `a` and `b`; returns the root of the joined set.
    #[inline]
    pub fn union(&mut self, a: u32, b: u32) -> u32 {
        let (a, b) = (self.find(a), self.find(b));
        let (lo, hi) = (a.min(b), a.max(b));
        self.0[hi as usize] = lo;
        lo
    }
}

/// 8-connected components of `fg` (row-major `w`×`h`): a label per pixel (0 = background,
/// components numbered 1.. in scan order of their first pixel) and the number of
/// components. The run labelling below, written out per pixel.
pub fn label_components(fg: &[bool], w: usize, h: usize) -> (Vec<u32>, u32) {
    assert_eq!(fg.len(), w * h, "mask of {} pixels for {w}×{h}", fg.len());
    let runs = mask_runs(fg, w, h, None);
    let comps = run_components(&runs, w, h, false);
    let mut labels = vec![0u32; w * h];
    for (r, &c) in runs.runs.iter().zip(&comps.run_comp) {
        let row = r.y as usize * w;
        labels[row + r.x0 as usize..row + r.x1 as usize].fill(c + 1);
    }
    (labels, comps.len() as u32)
}

/// The runs of `mask` (`w`×`h`, row-major); with `regions` a run also ends where the id
/// changes, and touching runs of different ids stay apart.
pub fn mask_runs(mask: &[bool], w: usize, h: usize, regions: Option<&[u16]>) -> Runs {
    let mut list = Vec::new();
    if w == 0 {
        return Runs::new(list, h, regions.is_none());
    }
    for (y, row) in mask.chunks_exact(w).take(h).enumerate() {
        let mut x = 0;
        while let Some(x0) = next_masked(row, x) {
            let id = regions.map_or(0, |r| r[y * w + x0]);
            let mut x1 = x0 + 1;
            while x1 < w && row[x1] && regions.is_none_or(|r| r[y * w + x1] == id) {
                x1 += 1;
            }
            list.push(Run {
                y: y as u32,
                x0: x0 as u32,
                x1: x1 as u32,
                id,
            });
            x = x1;
        }
    }
    Runs::new(list, h, regions.is_none())
}

/// The first masked pixel of `row` at or after `from`. Most of a mask is unmasked: those
/// stretches are skipped 32 pixels at a time by an OR over the block, which compiles to
/// a few vector instructions (a byte-by-byte search was 2.7 % of a biharmonic bench call,
/// run before the workers start).
fn next_masked(row: &[bool], from: usize) -> Option<usize> {
    let mut x = from;
    while let Some(block) = row.get(x..x + 32) {
        if block.iter().fold(false, |a, &b| a | b) {
            break;
        }
        x += 32;
    }
    row[x..].iter().position(|&m| m).map(|s| x + s)
}

/// One run of masked pixels of the global mask: row `y`, columns `[x0, x1)`, one
/// instance id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Run {
    pub y: u32,
    pub x0: u32,
    pub x1: u32,
    pub id: u16,
}

/// A mask as runs, sorted in scan order, indexed by row (inpaint's streamed driver builds
/// them patch by patch under the owner rule).
pub struct Runs {
    pub runs: Vec<Run>,
    pub row_start: Vec<usize>,
}

impl Runs {
    pub fn new(mut runs: Vec<Run>, gh: usize, merge_ids: bool) -> Runs {
        runs.sort_unstable();
        let mut out: Vec<Run> = Vec::with_capacity(runs.len());
        for r in runs {
            match out.last_mut() {
                Some(l) if l.y == r.y && l.x1 >= r.x0 && (merge_ids || l.id == r.id) => {
                    l.x1 = l.x1.max(r.x1)
                }
                _ => out.push(r),
            }
        }
        let mut row_start = vec![0; gh + 1];
        for r in &out {
            row_start[r.y as usize + 1] += 1;
        }
        for y in 0..gh {
            row_start[y + 1] += row_start[y];
        }
        Runs {
            runs: out,
            row_start,
        }
    }
    pub fn row(&self, y: usize) -> &[Run] {
        &self.runs[self.row_start[y]..self.row_start[y + 1]]
    }
    /// Index of the first run of row `y` ending after column `x`.
    pub fn first_after(&self, y: usize, x: u32) -> usize {
        let row = self.row(y);
        self.row_start[y] + row.partition_point(|r| r.x1 <= x)
    }
    /// The run holding `(x, y)`.
    pub fn find(&self, x: u32, y: usize) -> Option<usize> {
        let k = self.first_after(y, x);
        (k < self.row_start[y + 1] && self.runs[k].x0 <= x).then_some(k)
    }
    /// Whether some pixel of row `y` in `[x0, x1)` is not masked.
    pub fn gap_in(&self, y: usize, x0: u32, x1: u32) -> bool {
        let mut pos = x0;
        for r in &self.runs[self.first_after(y, x0)..self.row_start[y + 1]] {
            if r.x0 > pos {
                return true;
            }
            pos = r.x1;
            if pos >= x1 {
                return false;
            }
        }
        pos < x1
    }
}

/// The components: each a list of runs (CSR), with its bounding box.
pub struct Comps {
    /// Component of every run, and the run's offset in its component's pixel order.
    pub run_comp: Vec<u32>,
    pub run_off: Vec<u32>,
    pub start: Vec<usize>,
    pub runs: Vec<u32>,
    pub bbox: Vec<[u32; 4]>,
}

impl Comps {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.bbox.len()
    }
    pub fn is_empty(&self) -> bool {
        self.bbox.is_empty()
    }
    /// The runs (indices into [`Runs::runs`]) of component `k`.
    pub fn runs_of(&self, k: usize) -> &[u32] {
        &self.runs[self.start[k]..self.start[k + 1]]
    }
    /// The global pixel indices (`y·gw + x`) of component `k`, in scan order.
    pub fn pixels(&self, k: usize, runs: &Runs, gw: usize) -> Vec<usize> {
        let mut pixels = Vec::new();
        for &r in self.runs_of(k) {
            let r = runs.runs[r as usize];
            let row = r.y as usize * gw;
            pixels.extend((r.x0 as usize..r.x1 as usize).map(|x| row + x));
        }
        pixels
    }
}

/// 8-connected components of the runs, split by instance id as
/// split by instance id when `regions` (a part is split off only if every part of its
/// component touches an unmasked pixel), numbered by their first pixel.
pub fn run_components(runs: &Runs, gw: usize, gh: usize, regions: bool) -> Comps {
    let rs = &runs.runs;
    let n = rs.len();
    let mut plain = UnionFind::new(n);
    let mut parts = UnionFind::new(n);
    for y in 0..gh {
        let (a0, a1) = (runs.row_start[y], runs.row_start[y + 1]);
        for a in a0..a1 {
            // Touching runs of one row (different ids, or they would be one run).
            if a + 1 < a1 && rs[a].x1 == rs[a + 1].x0 {
                plain.union(a as u32, a as u32 + 1);
                if rs[a].id == rs[a + 1].id {
                    parts.union(a as u32, a as u32 + 1);
                }
            }
            if y + 1 >= gh {
                continue;
            }
            // Runs of the next row 8-adjacent to this one.
            let below_end = runs.row_start[y + 2];
            let from = runs.first_after(y + 1, rs[a].x0.saturating_sub(1));
            for b in from..below_end {
                if rs[b].x0 > rs[a].x1 {
                    break;
                }
                plain.union(a as u32, b as u32);
                if rs[a].id == rs[b].id {
                    parts.union(a as u32, b as u32);
                }
            }
        }
    }
    // A part is filled on its own only if every part of its plain component touches an
    // unmasked pixel (4-adjacent, inside the lattice).
    let key: Vec<u32> = if regions {
        let touches = |r: &Run| {
            let y = r.y as usize;
            (r.x0 > 0 && runs.find(r.x0 - 1, y).is_none())
                || ((r.x1 as usize) < gw && runs.find(r.x1, y).is_none())
                || (y > 0 && runs.gap_in(y - 1, r.x0, r.x1))
                || (y + 1 < gh && runs.gap_in(y + 1, r.x0, r.x1))
        };
        let mut part_ground = vec![false; n];
        for (k, r) in rs.iter().enumerate() {
            if touches(r) {
                let p = parts.find(k as u32);
                part_ground[p as usize] = true;
            }
        }
        let mut split_ok = vec![true; n];
        for (k, &ground) in part_ground.iter().enumerate() {
            if parts.find(k as u32) == k as u32 && !ground {
                let q = plain.find(k as u32);
                split_ok[q as usize] = false;
            }
        }
        (0..n as u32)
            .map(|k| {
                let q = plain.find(k);
                if split_ok[q as usize] {
                    parts.find(k)
                } else {
                    q
                }
            })
            .collect()
    } else {
        (0..n as u32).map(|k| plain.find(k)).collect()
    };
    // Numbered by first pixel: runs are in scan order and a root is its set's first run.
    let mut id_of = vec![u32::MAX; n];
    let mut run_comp = vec![0u32; n];
    let mut count = 0u32;
    for k in 0..n {
        let root = key[k] as usize;
        if id_of[root] == u32::MAX {
            id_of[root] = count;
            count += 1;
        }
        run_comp[k] = id_of[root];
    }
    drop(key);
    let nc = count as usize;
    let mut start = vec![0usize; nc + 1];
    for &c in &run_comp {
        start[c as usize + 1] += 1;
    }
    for c in 0..nc {
        start[c + 1] += start[c];
    }
    let mut fill_at = start.clone();
    let mut list = vec![0u32; n];
    let mut run_off = vec![0u32; n];
    let mut pix = vec![0u32; nc];
    let mut bbox = vec![[u32::MAX, u32::MAX, 0, 0]; nc];
    for (k, r) in rs.iter().enumerate() {
        let c = run_comp[k] as usize;
        list[fill_at[c]] = k as u32;
        fill_at[c] += 1;
        run_off[k] = pix[c];
        pix[c] += r.x1 - r.x0;
        let b = &mut bbox[c];
        b[0] = b[0].min(r.x0);
        b[1] = b[1].min(r.y);
        b[2] = b[2].max(r.x1 - 1);
        b[3] = b[3].max(r.y);
    }
    Comps {
        run_comp,
        run_off,
        start,
        runs: list,
        bbox,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_are_the_smallest_member_whatever_the_union_order() {
        let mut uf = UnionFind::new(6);
        assert_eq!(uf.union(5, 3), 3);
        assert_eq!(uf.union(4, 5), 3);
        assert_eq!(uf.union(1, 4), 1);
        assert_eq!(
            (uf.find(5), uf.find(3), uf.find(0), uf.find(2)),
            (1, 1, 0, 2)
        );
    }

    #[test]
    fn labels_8_connected_components_in_scan_order() {
        // A "U" whose arms meet only at the bottom, a diagonal pair, and a lone pixel.
        let rows = ["#.#..#", "#.#.#.", "###...", ".....#"];
        let (w, h) = (rows[0].len(), rows.len());
        let fg: Vec<bool> = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect();
        let (l, n) = label_components(&fg, w, h);
        assert_eq!(n, 3);
        let at = |x: usize, y: usize| l[y * w + x];
        assert_eq!((at(0, 0), at(2, 0), at(1, 2)), (1, 1, 1));
        assert_eq!((at(5, 0), at(4, 1)), (2, 2));
        assert_eq!(at(5, 3), 3);
        assert_eq!(at(1, 0), 0);
        assert_eq!(label_components(&[], 0, 0), (vec![], 0));
    }
}
