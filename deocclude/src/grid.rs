//! The patch grid and its orthographic bird's-eye camera.
//!
//! All patches of a scene share one global pixel lattice: global pixel `(gc, gr)` has its
//! centre at `x = x0 + (gc + 0.5)·gsd`, `y = y0 − (gr + 0.5)·gsd` (row 0 is north, columns
//! grow east). Patch `(row, col)` is the window of `patch_size²` global pixels starting at
//! `(col·step, row·step)`, so overlapping patches agree pixel for pixel and the overlap
//! rule ([`Grid::owner`]) picks one of them without resampling.
//!
//! Coordinates here are in the *scene frame*: world minus the manifest's f64 `origin`
//! (right-handed, metres, Z up).

use crate::error::{Error, Result};
use glam::{DMat4, DVec3, DVec4};
use serde::{Deserialize, Serialize};

/// The lattice and tiling shared by every patch of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// Scene-frame x of the west edge of global pixel column 0.
    pub x0: f64,
    /// Scene-frame y of the north edge of global pixel row 0.
    pub y0: f64,
    /// Ground sampling distance, metres per pixel.
    pub gsd: f64,
    /// Side of a (square) patch in pixels.
    pub patch_size: u32,
    /// Pixels between the starts of neighbouring patches: `round(patch_size·(1−overlap))`.
    pub step: u32,
    pub cols: u32,
    pub rows: u32,
}

/// Scene-frame axis-aligned rectangle `[min_x, min_y, max_x, max_y]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub min_x: f64,
    pub min_y: f64,
    pub max_x: f64,
    pub max_y: f64,
}

impl Bounds {
    pub fn width(&self) -> f64 {
        self.max_x - self.min_x
    }
    pub fn height(&self) -> f64 {
        self.max_y - self.min_y
    }
    pub fn intersects(&self, o: &Bounds) -> bool {
        self.min_x < o.max_x && o.min_x < self.max_x && self.min_y < o.max_y && o.min_y < self.max_y
    }
    /// Parses `MINX,MINY,MAXX,MAXY`.
    pub fn parse(s: &str) -> Result<Self> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::invalid(format!("bounds {s:?}: expected MINX,MINY,MAXX,MAXY")))?;
        if v.len() != 4 || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::invalid(format!(
                "bounds {s:?}: expected four finite numbers MINX,MINY,MAXX,MAXY"
            )));
        }
        let b = Bounds {
            min_x: v[0],
            min_y: v[1],
            max_x: v[2],
            max_y: v[3],
        };
        if b.width() <= 0.0 || b.height() <= 0.0 {
            return Err(Error::invalid(format!("bounds {s:?}: max must exceed min")));
        }
        Ok(b)
    }
}

impl Grid {
    /// The smallest grid of `patch_size` patches with `overlap` (fraction in `[0, 1)`) at
    /// `gsd` that covers `bounds`, anchored at the bounds' north-west corner.
    pub fn covering(bounds: &Bounds, gsd: f64, patch_size: u32, overlap: f64) -> Result<Self> {
        if !(gsd.is_finite() && gsd > 0.0) {
            return Err(Error::invalid(format!(
                "gsd must be a positive number, got {gsd}"
            )));
        }
        if patch_size == 0 {
            return Err(Error::invalid("patch size must be at least 1 pixel"));
        }
        if !(0.0..1.0).contains(&overlap) {
            return Err(Error::invalid(format!(
                "overlap must be in [0, 1), got {overlap}"
            )));
        }
        if !(bounds.width() > 0.0 && bounds.height() > 0.0) {
            return Err(Error::invalid("bounds are empty"));
        }
        let step = ((patch_size as f64) * (1.0 - overlap)).round().max(1.0) as u32;
        let w_px = (bounds.width() / gsd).ceil();
        let h_px = (bounds.height() / gsd).ceil();
        let count = |px: f64| -> Result<u32> {
            let n = if px <= patch_size as f64 {
                1.0
            } else {
                ((px - patch_size as f64) / step as f64).ceil() + 1.0
            };
            if n > 1e6 {
                return Err(Error::invalid(format!(
                    "{n} patches along one axis: gsd {gsd} m is far too fine for these bounds"
                )));
            }
            Ok(n as u32)
        };
        Ok(Grid {
            x0: bounds.min_x,
            y0: bounds.max_y,
            gsd,
            patch_size,
            step,
            cols: count(w_px)?,
            rows: count(h_px)?,
        })
    }

    /// Overlap as a fraction, as derived from `step`.
    pub fn overlap(&self) -> f64 {
        1.0 - self.step as f64 / self.patch_size as f64
    }

    pub fn patch_count(&self) -> usize {
        self.rows as usize * self.cols as usize
    }

    /// Width and height of the global lattice in pixels.
    pub fn global_size(&self) -> (u64, u64) {
        let span = |n: u32| (n as u64 - 1) * self.step as u64 + self.patch_size as u64;
        (span(self.cols), span(self.rows))
    }

    /// Global pixel of the top-left pixel of patch `(row, col)`.
    pub fn patch_origin_px(&self, row: u32, col: u32) -> (u64, u64) {
        (col as u64 * self.step as u64, row as u64 * self.step as u64)
    }

    /// Scene-frame north-west corner of patch `(row, col)`.
    pub fn patch_nw(&self, row: u32, col: u32) -> (f64, f64) {
        let (gc, gr) = self.patch_origin_px(row, col);
        (
            self.x0 + gc as f64 * self.gsd,
            self.y0 - gr as f64 * self.gsd,
        )
    }

    /// Scene-frame rectangle covered by patch `(row, col)`.
    pub fn patch_bounds(&self, row: u32, col: u32) -> Bounds {
        let (x, y) = self.patch_nw(row, col);
        let s = self.patch_size as f64 * self.gsd;
        Bounds {
            min_x: x,
            min_y: y - s,
            max_x: x + s,
            max_y: y,
        }
    }

    /// Scene-frame centre of global pixel `(gc, gr)` (may be fractional or negative).
    pub fn pixel_center(&self, gc: f64, gr: f64) -> (f64, f64) {
        (
            self.x0 + (gc + 0.5) * self.gsd,
            self.y0 - (gr + 0.5) * self.gsd,
        )
    }

    /// Continuous global pixel coordinates of a scene-frame point, such that pixel centres
    /// land on integers: `(x − x0)/gsd − 0.5`, `(y0 − y)/gsd − 0.5`.
    pub fn world_to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x - self.x0) / self.gsd - 0.5,
            (self.y0 - y) / self.gsd - 0.5,
        )
    }

    /// The overlap rule: among the patches containing global pixel `(gc, gr)`, the one in
    /// which the pixel lies farthest from the patch border (Chebyshev distance, i.e. the
    /// minimum over both axes); ties go to the lower row, then the lower column. Returns
    /// `(row, col, pc, pr)` with the pixel's position inside that patch, or `None` outside
    /// the lattice.
    pub fn owner(&self, gc: i64, gr: i64) -> Option<(u32, u32, u32, u32)> {
        let (col, pc) = self.owner_1d(gc, self.cols)?;
        let (row, pr) = self.owner_1d(gr, self.rows)?;
        Some((row, col, pc, pr))
    }

    /// Along one axis the best patch is independent of the other axis, because the
    /// distance is a min over axes and max(min(a, b)) separates.
    fn owner_1d(&self, g: i64, n: u32) -> Option<(u32, u32)> {
        let (p, s) = (self.patch_size as i64, self.step as i64);
        if g < 0 || n == 0 {
            return None;
        }
        // Patches k with k·s ≤ g < k·s + p.
        let hi = (g / s).min(n as i64 - 1);
        let lo = if g >= p { (g - p) / s + 1 } else { 0 };
        let mut best: Option<(i64, i64)> = None;
        for k in lo..=hi {
            let local = g - k * s;
            if local < 0 || local >= p {
                continue;
            }
            // Twice the distance of the pixel centre to the nearer patch edge.
            let d = (2 * local + 1).min(2 * (p - local) - 1);
            if best.is_none_or(|(_, bd)| d > bd) {
                best = Some((k, d));
            }
        }
        best.map(|(k, _)| (k as u32, (g - k * s) as u32))
    }

    /// Column-major 4×4 view matrix of patch `(row, col)`: a camera above the patch centre
    /// at height `eye_z`, looking down −Z with +Y (north) up. It is a pure translation
    /// because the camera axes coincide with the world axes.
    pub fn view_matrix(&self, row: u32, col: u32, eye_z: f64) -> DMat4 {
        let b = self.patch_bounds(row, col);
        let c = DVec3::new(0.5 * (b.min_x + b.max_x), 0.5 * (b.min_y + b.max_y), eye_z);
        DMat4::from_translation(-c)
    }

    /// Column-major 4×4 orthographic projection (OpenGL convention, NDC in `[−1, 1]³`) of
    /// a patch: x and y span the patch, depth spans `[near, far]` in front of the camera.
    pub fn projection_matrix(&self, near: f64, far: f64) -> DMat4 {
        let h = 0.5 * self.patch_size as f64 * self.gsd;
        DMat4::orthographic_rh_gl(-h, h, -h, h, near, far)
    }

    /// Maps NDC `(x, y)` of a patch to pixel coordinates inside it (pixel centres on
    /// integers): the inverse of the projection's viewport step.
    pub fn ndc_to_pixel(&self, ndc_x: f64, ndc_y: f64) -> (f64, f64) {
        let p = self.patch_size as f64;
        ((ndc_x + 1.0) * 0.5 * p - 0.5, (1.0 - ndc_y) * 0.5 * p - 0.5)
    }

    /// Projects a scene-frame point through `proj · view` and the viewport to pixel
    /// coordinates in the patch (as a reprojecting stage would, from the manifest alone).
    pub fn project(view: &DMat4, proj: &DMat4, patch_size: u32, p: DVec3) -> (f64, f64, f64) {
        let clip = *proj * *view * DVec4::new(p.x, p.y, p.z, 1.0);
        let n = clip / clip.w;
        let s = patch_size as f64;
        (
            (n.x + 1.0) * 0.5 * s - 0.5,
            (1.0 - n.y) * 0.5 * s - 0.5,
            n.z,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        let b = Bounds {
            min_x: 10.0,
            min_y: -5.0,
            max_x: 60.0,
            max_y: 20.0,
        };
        Grid::covering(&b, 0.1, 256, 0.5).unwrap()
    }

    #[test]
    fn covering_covers_bounds_with_overlap() {
        let g = grid();
        assert_eq!(g.step, 128);
        let (w, h) = g.global_size();
        assert!(w as f64 * g.gsd >= 50.0 && h as f64 * g.gsd >= 25.0);
        // One patch fewer would not cover.
        assert!(((g.cols - 2) * g.step + g.patch_size) as f64 * g.gsd < 50.0);
        // Neighbouring patches overlap by exactly the requested fraction.
        let a = g.patch_bounds(0, 0);
        let b = g.patch_bounds(0, 1);
        assert!(((a.max_x - b.min_x) / a.width() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn owner_is_the_most_central_patch() {
        let g = grid();
        // Pixel 10: only patch 0 contains it.
        assert_eq!(g.owner(10, 10), Some((0, 0, 10, 10)));
        // Pixel 200 is in patch 0 (local 200, 56 from the edge) and patch 1 (local 72).
        assert_eq!(g.owner(200, 0).map(|o| (o.1, o.2)), Some((1, 72)));
        // Pixel 191 lies at local 191 (64.5 from edge) and 63 (63.5 from edge): patch 0.
        assert_eq!(g.owner(191, 0).map(|o| (o.1, o.2)), Some((0, 191)));
        assert_eq!(g.owner(-1, 0), None);
        let (w, _) = g.global_size();
        assert_eq!(g.owner(w as i64, 0), None);
        assert!(g.owner(w as i64 - 1, 0).is_some());
    }

    #[test]
    fn matrices_agree_with_pixel_centre_rule() {
        let g = grid();
        for (row, col) in [(0, 0), (1, 2), (g.rows - 1, g.cols - 1)] {
            let view = g.view_matrix(row, col, 100.0);
            let proj = g.projection_matrix(0.0, 200.0);
            let (px0, py0) = g.patch_nw(row, col);
            for (c, r) in [(0u32, 0u32), (17, 201), (255, 255)] {
                let x = px0 + (c as f64 + 0.5) * g.gsd;
                let y = py0 - (r as f64 + 0.5) * g.gsd;
                let (u, v, _) = Grid::project(&view, &proj, g.patch_size, DVec3::new(x, y, 3.0));
                assert!((u - c as f64).abs() < 1e-9 && (v - r as f64).abs() < 1e-9);
                // And back: inverse(proj·view) maps the pixel centre to the same point.
                let p = g.patch_size as f64;
                let ndc = DVec4::new(
                    (c as f64 + 0.5) / p * 2.0 - 1.0,
                    1.0 - (r as f64 + 0.5) / p * 2.0,
                    0.0,
                    1.0,
                );
                let w = (proj * view).inverse() * ndc;
                assert!((w.x / w.w - x).abs() < 1e-9 && (w.y / w.w - y).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        let b = Bounds::parse("0,0,10,10").unwrap();
        assert!(Grid::covering(&b, 0.1, 0, 0.5).is_err());
        assert!(Grid::covering(&b, 0.0, 64, 0.5).is_err());
        assert!(Grid::covering(&b, 0.1, 64, 1.0).is_err());
        assert!(Bounds::parse("0,0,10").is_err());
        assert!(Bounds::parse("0,0,-1,10").is_err());
        assert!(Bounds::parse("0,0,nan,10").is_err());
    }
}
