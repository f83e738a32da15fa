//! A detection's pixels: a bounding box in patch pixels plus a bitmap inside it.
//!
//! Masks of single objects are small compared to a 2048² patch, so every refinement step
//! (grow, shadow, dilation) and the cross-patch merge work on these boxes, never on whole
//! patch rasters per object.

/// A set of pixels of one patch, stored as a box `[x0, x0+w) × [y0, y0+h)` and a bitmap.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Region {
    pub x0: i32,
    pub y0: i32,
    pub w: u32,
    pub h: u32,
    pub bits: Vec<bool>,
}

impl Region {
    pub fn empty() -> Self {
        Region {
            x0: 0,
            y0: 0,
            w: 0,
            h: 0,
            bits: vec![],
        }
    }

    /// An all-false region covering the box.
    pub fn new(x0: i32, y0: i32, w: u32, h: u32) -> Self {
        Region {
            x0,
            y0,
            w,
            h,
            bits: vec![false; w as usize * h as usize],
        }
    }

    /// The region of pixels `(x, y)` for which `f` holds, inside the box.
    pub fn from_fn(x0: i32, y0: i32, w: u32, h: u32, mut f: impl FnMut(i32, i32) -> bool) -> Self {
        let mut r = Region::new(x0, y0, w, h);
        for j in 0..h as i32 {
            for i in 0..w as i32 {
                r.bits[(j as u32 * w + i as u32) as usize] = f(x0 + i, y0 + j);
            }
        }
        r
    }

    #[inline]
    pub fn contains(&self, x: i32, y: i32) -> bool {
        let (i, j) = (x - self.x0, y - self.y0);
        i >= 0
            && j >= 0
            && (i as u32) < self.w
            && (j as u32) < self.h
            && self.bits[(j as u32 * self.w + i as u32) as usize]
    }

    #[inline]
    pub fn set(&mut self, x: i32, y: i32, v: bool) {
        let (i, j) = ((x - self.x0) as u32, (y - self.y0) as u32);
        debug_assert!(i < self.w && j < self.h);
        self.bits[(j * self.w + i) as usize] = v;
    }

    pub fn area(&self) -> usize {
        self.bits.iter().filter(|&&b| b).count()
    }

    pub fn is_empty(&self) -> bool {
        !self.bits.iter().any(|&b| b)
    }

    /// Pixels of the region, row by row.
    pub fn pixels(&self) -> impl Iterator<Item = (i32, i32)> + '_ {
        self.bits
            .iter()
            .enumerate()
            .filter(|(_, b)| **b)
            .map(|(k, _)| {
                let k = k as u32;
                (self.x0 + (k % self.w) as i32, self.y0 + (k / self.w) as i32)
            })
    }

    /// Tight box `[x0, y0, x1, y1)` of the set pixels, `None` when empty.
    pub fn bbox(&self) -> Option<[i32; 4]> {
        let w = self.w as usize;
        if w == 0 {
            return None;
        }
        let mut b: Option<[i32; 4]> = None;
        for (j, row) in self.bits.chunks_exact(w).enumerate() {
            let Some(first) = row.iter().position(|&v| v) else {
                continue;
            };
            let last = row.iter().rposition(|&v| v).unwrap_or(first);
            let (x, y) = (self.x0 + first as i32, self.y0 + j as i32);
            let x1 = self.x0 + last as i32 + 1;
            b = Some(match b {
                None => [x, y, x1, y + 1],
                Some([a, c, d, _]) => [a.min(x), c, d.max(x1), y + 1],
            });
        }
        b
    }

    /// Mean pixel position `(x, y)` of the set pixels (pixel centres on integers).
    pub fn centroid(&self) -> Option<(f64, f64)> {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (x, y) in self.pixels() {
            sx += x as f64;
            sy += y as f64;
            n += 1;
        }
        (n > 0).then(|| (sx / n as f64, sy / n as f64))
    }

    /// The same pixels in a box enlarged by `pad` on every side and clipped to
    /// `[0, width) × [0, height)`.
    pub fn padded(&self, pad: u32, width: u32, height: u32) -> Region {
        let p = pad as i32;
        let x0 = (self.x0 - p).max(0);
        let y0 = (self.y0 - p).max(0);
        let x1 = (self.x0 + self.w as i32 + p).min(width as i32);
        let y1 = (self.y0 + self.h as i32 + p).min(height as i32);
        let (w, h) = ((x1 - x0).max(0) as u32, (y1 - y0).max(0) as u32);
        let mut r = Region::new(x0, y0, w, h);
        for (x, y) in self.pixels() {
            if x >= x0 && y >= y0 && x < x1 && y < y1 {
                r.set(x, y, true);
            }
        }
        r
    }

    /// Shrinks the box to the set pixels.
    pub fn trimmed(&self) -> Region {
        match self.bbox() {
            None => Region::empty(),
            Some([x0, y0, x1, y1]) => {
                let (w, sw) = ((x1 - x0) as usize, self.w as usize);
                let mut r = Region::new(x0, y0, w as u32, (y1 - y0) as u32);
                let dx = (x0 - self.x0) as usize;
                for (j, row) in r.bits.chunks_exact_mut(w).enumerate() {
                    let src = (y0 - self.y0) as usize + j;
                    row.copy_from_slice(&self.bits[src * sw + dx..src * sw + dx + w]);
                }
                r
            }
        }
    }

    /// Union with `o`, in a box covering both.
    pub fn union(&self, o: &Region) -> Region {
        if self.w == 0 || self.h == 0 {
            return o.clone();
        }
        if o.w == 0 || o.h == 0 {
            return self.clone();
        }
        let x0 = self.x0.min(o.x0);
        let y0 = self.y0.min(o.y0);
        let x1 = (self.x0 + self.w as i32).max(o.x0 + o.w as i32);
        let y1 = (self.y0 + self.h as i32).max(o.y0 + o.h as i32);
        Region::from_fn(x0, y0, (x1 - x0) as u32, (y1 - y0) as u32, |x, y| {
            self.contains(x, y) || o.contains(x, y)
        })
    }

    /// Number of pixels set in both.
    pub fn intersection(&self, o: &Region) -> usize {
        let x0 = self.x0.max(o.x0);
        let y0 = self.y0.max(o.y0);
        let x1 = (self.x0 + self.w as i32).min(o.x0 + o.w as i32);
        let y1 = (self.y0 + self.h as i32).min(o.y0 + o.h as i32);
        let mut n = 0;
        for y in y0..y1 {
            for x in x0..x1 {
                n += (self.contains(x, y) && o.contains(x, y)) as usize;
            }
        }
        n
    }

    /// Dilation by a `(2r+1)²` square, clipped to the patch. Separable: a row pass then a
    /// column pass of running "any set within r" counts.
    pub fn dilate_square(&self, r: u32, width: u32, height: u32) -> Region {
        if r == 0 {
            return self.clone();
        }
        let src = self.padded(r, width, height);
        let (w, h) = (src.w as usize, src.h as usize);
        let r = r as usize;
        let mut tmp = vec![false; w * h];
        for y in 0..h {
            let row = &src.bits[y * w..(y + 1) * w];
            // Prefix sums make each output O(1).
            let mut pre = vec![0u32; w + 1];
            for x in 0..w {
                pre[x + 1] = pre[x] + row[x] as u32;
            }
            for x in 0..w {
                let a = x.saturating_sub(r);
                let b = (x + r + 1).min(w);
                tmp[y * w + x] = pre[b] > pre[a];
            }
        }
        let mut out = Region::new(src.x0, src.y0, src.w, src.h);
        let mut pre = vec![0u32; h + 1];
        for x in 0..w {
            for y in 0..h {
                pre[y + 1] = pre[y] + tmp[y * w + x] as u32;
            }
            for y in 0..h {
                let a = y.saturating_sub(r);
                let b = (y + r + 1).min(h);
                out.bits[y * w + x] = pre[b] > pre[a];
            }
        }
        out
    }

    /// This region moved by `(dx, dy)` (e.g. from one patch's pixels to another's).
    pub fn shifted(&self, dx: i32, dy: i32) -> Region {
        let mut r = self.clone();
        r.x0 += dx;
        r.y0 += dy;
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_union_and_intersection() {
        let r = Region::from_fn(10, 10, 5, 5, |x, y| x == 12 && y == 12);
        let d = r.dilate_square(2, 100, 100);
        assert_eq!(d.area(), 25);
        assert_eq!(d.bbox(), Some([10, 10, 15, 15]));
        // Clipped at the patch border.
        let e = Region::from_fn(0, 0, 1, 1, |_, _| true).dilate_square(2, 100, 100);
        assert_eq!(e.area(), 9);
        let u = r.union(&Region::from_fn(40, 40, 1, 1, |_, _| true));
        assert_eq!(u.area(), 2);
        assert_eq!(d.intersection(&u), 1);
        assert_eq!(u.trimmed().bbox(), Some([12, 12, 41, 41]));
        assert_eq!(d.centroid(), Some((12.0, 12.0)));
    }
}
