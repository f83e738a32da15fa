//! Rasterizing triangles in texture space.
//!
//! Texel coordinates: `X = u·W`, `Y = v·H` (glTF UVs, v down), so texel `(i, j)` has its
//! centre at `(i + 0.5, j + 0.5)`. A texel belongs to a triangle when its centre is inside,
//! with the top-left rule on edges, so triangles sharing an edge never both claim a texel
//! and never both miss one. Edge functions are evaluated with the edge's endpoints in a
//! canonical order, so the two triangles of a shared edge see exactly opposite values.
//!
//! UVs outside `[0, 1]` are wrapped the way the sampler will read them ([`Wrap`]).

use deocclude::mesh::Wrap;

/// A triangle in texel coordinates.
#[derive(Debug, Clone, Copy)]
pub struct TexTri {
    pub p: [[f64; 2]; 3],
}

impl TexTri {
    pub fn from_uv(uv: [[f32; 2]; 3], w: u32, h: u32) -> Self {
        TexTri {
            p: uv.map(|q| [q[0] as f64 * w as f64, q[1] as f64 * h as f64]),
        }
    }

    /// Twice the signed area (positive: counter-clockwise in a y-up reading, i.e.
    /// clockwise on screen).
    pub fn area2(&self) -> f64 {
        let [a, b, c] = self.p;
        (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    }

    /// Unwrapped texel rows whose centres may be covered: `floor(min − 0.5) + 1 ..=
    /// ceil(max − 0.5) − 1`, widened by one so the inside test decides.
    pub fn row_range(&self) -> (i64, i64) {
        let lo = self.p[0][1].min(self.p[1][1]).min(self.p[2][1]);
        let hi = self.p[0][1].max(self.p[1][1]).max(self.p[2][1]);
        ((lo - 0.5).floor() as i64, (hi - 0.5).ceil() as i64)
    }

    pub fn col_range(&self) -> (i64, i64) {
        let lo = self.p[0][0].min(self.p[1][0]).min(self.p[2][0]);
        let hi = self.p[0][0].max(self.p[1][0]).max(self.p[2][0]);
        ((lo - 0.5).floor() as i64, (hi - 0.5).ceil() as i64)
    }
}

#[inline]
fn raw_edge(a: [f64; 2], b: [f64; 2], px: f64, py: f64) -> f64 {
    (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
}

/// Edge function with canonically ordered endpoints: `edge(a, b) == −edge(b, a)` exactly.
#[inline]
fn edge(a: [f64; 2], b: [f64; 2], px: f64, py: f64) -> f64 {
    if (a[0], a[1]) <= (b[0], b[1]) {
        raw_edge(a, b, px, py)
    } else {
        -raw_edge(b, a, px, py)
    }
}

/// Top-left rule for a positively oriented triangle (y down): the top edge (horizontal,
/// going +x) and left edges (going −y) own the texel centres lying on them.
#[inline]
fn owns(a: [f64; 2], b: [f64; 2]) -> bool {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dy < 0.0 || (dy == 0.0 && dx > 0.0)
}

/// Maps an unwrapped texel index into `[0, n)` the way the sampler reads it, or `None`
/// where the sampler would never read that texel for this UV (clamp outside the image).
#[inline]
pub fn wrap(i: i64, n: u32, mode: Wrap) -> Option<u32> {
    let n = n as i64;
    match mode {
        Wrap::Repeat => Some(i.rem_euclid(n) as u32),
        Wrap::ClampToEdge => (0..n).contains(&i).then_some(i as u32),
        Wrap::MirroredRepeat => {
            let t = i.rem_euclid(2 * n);
            Some(if t < n { t } else { 2 * n - 1 - t } as u32)
        }
    }
}

/// A prepared triangle: oriented positively, with its barycentric mapping back to the
/// caller's corner order.
#[derive(Debug, Clone, Copy)]
pub struct Setup {
    p: [[f64; 2]; 3],
    /// Caller's corner index of each oriented corner.
    order: [usize; 3],
    inv_area: f64,
    bias: [bool; 3],
}

impl Setup {
    /// `None` for a triangle without area in texel space (it covers no texel centre).
    pub fn new(t: &TexTri) -> Option<Self> {
        let a2 = t.area2();
        if !(a2.is_finite() && a2 != 0.0) {
            return None;
        }
        let (p, order) = if a2 > 0.0 {
            (t.p, [0, 1, 2])
        } else {
            ([t.p[0], t.p[2], t.p[1]], [0, 2, 1])
        };
        Some(Setup {
            p,
            order,
            inv_area: 1.0 / a2.abs(),
            bias: [owns(p[1], p[2]), owns(p[2], p[0]), owns(p[0], p[1])],
        })
    }

    /// Barycentric weights (caller's corner order) of texel `(i, j)`'s centre, or `None`
    /// when the centre is outside.
    #[inline]
    pub fn sample(&self, i: i64, j: i64) -> Option<[f64; 3]> {
        let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
        let [a, b, c] = self.p;
        let e0 = edge(b, c, x, y);
        let e1 = edge(c, a, x, y);
        let e2 = edge(a, b, x, y);
        let inside = |e: f64, own: bool| e > 0.0 || (e == 0.0 && own);
        if !(inside(e0, self.bias[0]) && inside(e1, self.bias[1]) && inside(e2, self.bias[2])) {
            return None;
        }
        let l = [e0 * self.inv_area, e1 * self.inv_area, e2 * self.inv_area];
        let mut out = [0.0; 3];
        for k in 0..3 {
            out[self.order[k]] = l[k];
        }
        Some(out)
    }

    /// Columns of row `j` whose centres may be inside (a superset).
    #[inline]
    pub fn span(&self, j: i64) -> (i64, i64) {
        // Intersect the row's centre line with the three edges to narrow the scan.
        let y = j as f64 + 0.5;
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for k in 0..3 {
            let a = self.p[k];
            let b = self.p[(k + 1) % 3];
            let (ylo, yhi) = (a[1].min(b[1]), a[1].max(b[1]));
            if y < ylo || y > yhi {
                continue;
            }
            let x = if b[1] == a[1] {
                lo = lo.min(a[0].min(b[0]));
                hi = hi.max(a[0].max(b[0]));
                continue;
            } else {
                a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
            };
            lo = lo.min(x);
            hi = hi.max(x);
        }
        if lo > hi {
            return (0, -1);
        }
        // One texel of slack on each side: the inside test decides exactly.
        ((lo - 0.5).floor() as i64 - 1, (hi - 0.5).ceil() as i64 + 1)
    }
}

/// Calls `f(i, j, bary)` for every (unwrapped) texel whose centre the triangle covers.
pub fn for_each_texel(t: &TexTri, mut f: impl FnMut(i64, i64, [f64; 3])) {
    let Some(s) = Setup::new(t) else { return };
    let (r0, r1) = t.row_range();
    for j in r0..=r1 {
        let (c0, c1) = s.span(j);
        for i in c0..=c1 {
            if let Some(b) = s.sample(i, j) {
                f(i, j, b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_edges_cover_every_texel_once() {
        // A fan of triangles around an off-grid centre, with vertices on texel centres
        // and edges through texel centres, covering a 16×16 square exactly.
        let c = [8.5, 8.5];
        let ring = [
            [0.0, 0.0],
            [8.5, 0.0],
            [16.0, 0.0],
            [16.0, 8.5],
            [16.0, 16.0],
            [8.5, 16.0],
            [0.0, 16.0],
            [0.0, 8.5],
        ];
        let mut count = vec![0u32; 16 * 16];
        for k in 0..8 {
            // Alternate orientation to exercise both paths.
            let (a, b) = (ring[k], ring[(k + 1) % 8]);
            let t = if k % 2 == 0 {
                TexTri { p: [c, a, b] }
            } else {
                TexTri { p: [c, b, a] }
            };
            for_each_texel(&t, |i, j, bary| {
                assert!((bary.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                count[(j * 16 + i) as usize] += 1;
            });
        }
        assert!(count.iter().all(|&n| n == 1), "{count:?}");
    }

    #[test]
    fn barycentrics_interpolate_corners() {
        let t = TexTri {
            p: [[1.0, 1.0], [30.0, 4.0], [5.0, 25.0]],
        };
        let mut n = 0;
        for_each_texel(&t, |i, j, b| {
            let x = b[0] * 1.0 + b[1] * 30.0 + b[2] * 5.0;
            let y = b[0] * 1.0 + b[1] * 4.0 + b[2] * 25.0;
            assert!((x - (i as f64 + 0.5)).abs() < 1e-9 && (y - (j as f64 + 0.5)).abs() < 1e-9);
            n += 1;
        });
        // Area is 0.5·|29·24 − 3·4| = 342 texels.
        assert!((n as i64 - 342).abs() < 30, "{n}");
        assert!(
            Setup::new(&TexTri {
                p: [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]
            })
            .is_none()
        );
    }

    #[test]
    fn wrap_modes() {
        assert_eq!(wrap(-1, 8, Wrap::Repeat), Some(7));
        assert_eq!(wrap(9, 8, Wrap::Repeat), Some(1));
        assert_eq!(wrap(-1, 8, Wrap::ClampToEdge), None);
        assert_eq!(wrap(-1, 8, Wrap::MirroredRepeat), Some(0));
        assert_eq!(wrap(8, 8, Wrap::MirroredRepeat), Some(7));
        assert_eq!(wrap(16, 8, Wrap::MirroredRepeat), Some(0));
    }
}
