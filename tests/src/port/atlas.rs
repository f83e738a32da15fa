//! The texture atlas: the scene cut into rectangular charts of grid cells, each placed in
//! an atlas page rotated by 0/90/180/270° with a painted gutter, as photogrammetry
//! texturing does.
//!
//! Chart texel `(a, b)` of an unrotated chart has its centre at scene
//! `x = x0 + (a + 0.5)·texel`, `y = y1 − (b + 0.5)·texel` (b grows southwards). A rotation
//! of `r` degrees turns the chart clockwise as it is placed in the page. UVs follow glTF:
//! `(0, 0)` is the page's top-left corner, v grows downwards.

use super::PortParams;
use crate::noise::Rng;
use serde::{Deserialize, Serialize};

/// One chart: a rectangle of grid cells and where its texels live.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Chart {
    pub id: usize,
    /// Cell range `[i0, j0, i1, j1)` (i east, j north).
    pub cells: [usize; 4],
    /// Scene-frame west edge and north edge of texel `(0, 0)`.
    pub x0: f64,
    pub y1: f64,
    /// Unrotated size in texels `[along x, along y]`.
    pub texels: [u32; 2],
    /// Clockwise rotation in the page, degrees: 0, 90, 180 or 270.
    pub rotation: u32,
    pub page: usize,
    /// Page pixel of the placed (rotated) chart's top-left texel; the gutter lies around.
    pub offset: [u32; 2],
}

impl Chart {
    /// Size of the placed chart in page pixels (rotated), without gutter.
    pub fn placed_size(&self) -> [u32; 2] {
        let [a, b] = self.texels;
        if self.rotation.is_multiple_of(180) {
            [a, b]
        } else {
            [b, a]
        }
    }

    /// Continuous page pixel coordinates (pixel centres at `k + 0.5`) of scene `(x, y)`.
    pub fn to_page(&self, texel: f64, x: f64, y: f64) -> [f64; 2] {
        let a = (x - self.x0) / texel;
        let b = (self.y1 - y) / texel;
        let (na, nb) = (self.texels[0] as f64, self.texels[1] as f64);
        let (du, dv) = match self.rotation {
            0 => (a, b),
            90 => (nb - b, a),
            180 => (na - a, nb - b),
            _ => (b, na - a),
        };
        [self.offset[0] as f64 + du, self.offset[1] as f64 + dv]
    }

    /// Scene `(x, y)` of continuous page pixel coordinates (inverse of [`Chart::to_page`]).
    pub fn from_page(&self, texel: f64, u: f64, v: f64) -> [f64; 2] {
        let (du, dv) = (u - self.offset[0] as f64, v - self.offset[1] as f64);
        let (na, nb) = (self.texels[0] as f64, self.texels[1] as f64);
        let (a, b) = match self.rotation {
            0 => (du, dv),
            90 => (dv, nb - du),
            180 => (na - du, nb - dv),
            _ => (na - dv, du),
        };
        [self.x0 + a * texel, self.y1 - b * texel]
    }

    /// The page pixel rectangle `[x0, y0, x1, y1)` including the gutter.
    pub fn slot(&self, gutter: u32) -> [u32; 4] {
        let [w, h] = self.placed_size();
        [
            self.offset[0] - gutter,
            self.offset[1] - gutter,
            self.offset[0] + w + gutter,
            self.offset[1] + h + gutter,
        ]
    }
}

/// All charts and the page sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Atlas {
    pub texel: f64,
    pub gutter: u32,
    /// `[width, height]` of each page (one image per page).
    pub pages: Vec<[u32; 2]>,
    pub charts: Vec<Chart>,
}

impl Atlas {
    /// Cuts the grid into charts (jittered split lines, at least 3 × 2, each at most
    /// ~2000 texels a side) and shelf-packs them into pages of at most `max_texture`.
    pub fn build(p: &PortParams) -> Atlas {
        let (nx, ny) = p.cells();
        let mut rng = Rng::new(p.seed).fork(100);
        let t = p.texel;
        let g = p.gutter;
        let max_side_cells = |n: usize| {
            let limit = (p.max_texture - 2 * g - 2) as f64 * t / p.cell;
            let want = (2000.0 * t / p.cell).min(limit).floor().max(1.0);
            (n as f64 / want).ceil() as usize
        };
        let kx = max_side_cells(nx).max(3).min(nx);
        let ky = max_side_cells(ny).max(2).min(ny);
        let splits = |n: usize, k: usize, rng: &mut Rng| -> Vec<usize> {
            let mut v = vec![0];
            for s in 1..k {
                let nominal = s as f64 * n as f64 / k as f64;
                let jitter = rng.range(-0.15, 0.15) * n as f64 / k as f64;
                v.push((nominal + jitter).round() as usize);
            }
            v.push(n);
            v
        };
        let xs = splits(nx, kx, &mut rng);
        let ys = splits(ny, ky, &mut rng);
        let mut charts = vec![];
        for cj in 0..ky {
            for ci in 0..kx {
                let cells = [xs[ci], ys[cj], xs[ci + 1], ys[cj + 1]];
                let size = |c: usize| ((c as f64 * p.cell) / t - 1e-9).ceil().max(1.0) as u32;
                charts.push(Chart {
                    id: charts.len(),
                    cells,
                    x0: cells[0] as f64 * p.cell,
                    y1: cells[3] as f64 * p.cell,
                    texels: [size(cells[2] - cells[0]), size(cells[3] - cells[1])],
                    rotation: 90 * rng.below(4) as u32,
                    page: 0,
                    offset: [0, 0],
                });
            }
        }
        // Shelf packing, tallest first.
        let slot = |c: &Chart| {
            let [w, h] = c.placed_size();
            (w + 2 * g, h + 2 * g)
        };
        let area: f64 = charts
            .iter()
            .map(|c| slot(c).0 as f64 * slot(c).1 as f64)
            .sum();
        let widest = charts.iter().map(|c| slot(c).0).max().unwrap_or(1);
        let width = ((area.sqrt() * 1.15).ceil() as u32).clamp(widest, p.max_texture);
        let mut order: Vec<usize> = (0..charts.len()).collect();
        order.sort_by_key(|&i| (std::cmp::Reverse(slot(&charts[i]).1), i));
        let mut pages: Vec<[u32; 2]> = vec![[0, 0]];
        let (mut x, mut y, mut shelf_h) = (0u32, 0u32, 0u32);
        for i in order {
            let (sw, sh) = slot(&charts[i]);
            if x + sw > width {
                y += shelf_h;
                x = 0;
                shelf_h = 0;
            }
            if y + sh > p.max_texture {
                pages.push([0, 0]);
                x = 0;
                y = 0;
                shelf_h = 0;
            }
            let page = pages.len() - 1;
            charts[i].page = page;
            charts[i].offset = [x + g, y + g];
            x += sw;
            shelf_h = shelf_h.max(sh);
            pages[page][0] = pages[page][0].max(x);
            pages[page][1] = pages[page][1].max(y + sh);
        }
        Atlas {
            texel: t,
            gutter: g,
            pages,
            charts,
        }
    }

    /// The glTF UV of scene `(x, y)` in chart `c`.
    pub fn uv(&self, c: &Chart, x: f64, y: f64) -> [f32; 2] {
        let [u, v] = c.to_page(self.texel, x, y);
        let [w, h] = self.pages[c.page];
        [(u / w as f64) as f32, (v / h as f64) as f32]
    }
}
