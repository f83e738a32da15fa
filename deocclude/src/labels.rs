//! Connected components: one union-find and one mask labelling for every stage.
//!
//! Stages group pixels (segment's detections, inpaint's fill regions), runs, triangles
//! (remesh's atlas groups, texture-bake's charts) and points (remesh's merge). They all
//! use [`UnionFind`], whose root is always the smallest index of its set: a root is then
//! the set's first element in scan order, so numbering sets by their root numbers them in
//! scan order, on every run and whatever the order of the unions.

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
/// components.
pub fn label_components(fg: &[bool], w: usize, h: usize) -> (Vec<u32>, u32) {
    assert_eq!(fg.len(), w * h, "mask of {} pixels for {w}×{h}", fg.len());
    let mut labels = vec![0u32; w * h];
    // Element 0 stands for the background, so provisional labels are 1..
    let mut uf = UnionFind::new(1);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !fg[i] {
                continue;
            }
            // The neighbours already labelled: left, and the three above.
            let mut neigh = [0u32; 4];
            let mut nn = 0;
            let mut see = |l: u32| {
                if l != 0 {
                    neigh[nn] = l;
                    nn += 1;
                }
            };
            if x > 0 {
                see(labels[i - 1]);
            }
            if y > 0 {
                let up = i - w;
                if x > 0 {
                    see(labels[up - 1]);
                }
                see(labels[up]);
                if x + 1 < w {
                    see(labels[up + 1]);
                }
            }
            labels[i] = match neigh[..nn].split_first() {
                None => uf.push(),
                Some((&first, rest)) => rest.iter().fold(first, |r, &l| uf.union(r, l)),
            };
        }
    }
    // Roots are the smallest provisional label of their set, hence first in scan order.
    let mut map = vec![0u32; uf.len()];
    let mut n = 0u32;
    for l in labels.iter_mut().filter(|l| **l != 0) {
        let root = uf.find(*l) as usize;
        if map[root] == 0 {
            n += 1;
            map[root] = n;
        }
        *l = map[root];
    }
    (labels, n)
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
