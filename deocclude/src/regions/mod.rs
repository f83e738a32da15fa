//! Regions: a map's patch grid cut into rectangular blocks of patches that run the five
//! stages as independent jobs (issue 17, `docs/scale.md`).
//!
//! Each region owns a **core**: the global pixels its core patches own under the overlap
//! rule ([`Grid::owner`]), so the cores tile the whole lattice without gaps or overlaps.
//! It is rendered over a **halo** of whole patches around the core, on the whole map's
//! lattice: a region's patch `(r, c)` is the whole grid's patch `(r0 + r, c0 + c)` pixel for
//! pixel, so every stage sees in the halo exactly what a whole run sees there. The halo
//! must hold everything a core pixel's result depends on ([`HaloRule`]); the assembling
//! step then takes each region's core ([`assemble`]).

pub mod assemble;

use crate::error::{Error, Result};
use crate::grid::{Bounds, Grid};
use serde::{Deserialize, Serialize};

/// What a core pixel's result depends on, in metres unless named otherwise; the halo is
/// their sum. Derived from the stages' parameters in `docs/scale.md`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HaloRule {
    /// The largest connected masked area's extent along x and along y: the longest
    /// occluder together with its cast shadow and whatever masks touch it (a vessel with
    /// its shadow, a row of parked cars joined by their shadows). An object that reaches
    /// into the core must lie whole inside the region, because `segment` merges an
    /// object's views from every patch that sees it and `inpaint` fills each connected
    /// component as one. Per axis, because ports are not isotropic: quays, berths and rows
    /// run along the shore.
    pub largest_component_m: [f64; 2],
    /// `segment`'s dilation (`--dilate`, pixels of the square) and grow-to-ground reach
    /// (`--grow-max`, metres) around each object.
    pub dilate_px: u32,
    pub grow_m: f64,
    /// `inpaint`'s context around a component's box: the colour crop's margin (at most
    /// 160 px, `fill::color_margin`), which is wider than the height window (128 px).
    pub inpaint_context_px: u32,
}

impl Default for HaloRule {
    fn default() -> Self {
        HaloRule {
            largest_component_m: [60.0, 60.0],
            dilate_px: 5,
            grow_m: 1.0,
            inpaint_context_px: 160,
        }
    }
}

impl HaloRule {
    /// The halo in metres at `gsd` along x and y: how far outside the core a pixel's
    /// result can reach.
    pub fn halo_m(&self, gsd: f64) -> [f64; 2] {
        let rest =
            self.grow_m + (self.dilate_px / 2) as f64 * gsd + self.inpaint_context_px as f64 * gsd;
        self.largest_component_m.map(|l| l + rest)
    }

    /// Whole patches of halo on each side of a core. A patch that does not reach within
    /// `halo_m` of the core may be left out: patch `a − h − 1` ends at
    /// `(a − h − 1)·step + patch_size`, while the core of patch `a` starts at the middle of
    /// its overlap with patch `a − 1`, `a·step + (patch_size − step)/2`; so
    /// `h ≥ (halo + (patch_size + step)/2)/step − 1` (in pixels).
    pub fn halo_patches(&self, grid: &Grid) -> [u32; 2] {
        let (p, s) = (grid.patch_size as f64, grid.step as f64);
        self.halo_m(grid.gsd).map(|m| {
            let halo_px = m / grid.gsd;
            ((halo_px + 0.5 * (p + s)) / s - 1.0).ceil().max(0.0) as u32
        })
    }

    /// Parses `--largest-component`: `M` (both axes) or `X,Y`, metres.
    pub fn parse_largest(s: &str) -> Result<[f64; 2]> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::invalid(format!("largest component {s:?}: expected M or X,Y")))?;
        let v = match v[..] {
            [m] => [m, m],
            [x, y] => [x, y],
            _ => {
                return Err(Error::invalid(format!(
                    "largest component {s:?}: expected M or X,Y"
                )));
            }
        };
        if v.iter().any(|m| !(m.is_finite() && *m >= 0.0)) {
            return Err(Error::invalid(format!(
                "largest component {s:?}: metres must be finite and not negative"
            )));
        }
        Ok(v)
    }
}

/// A half-open range of patch indices along one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Span {
    pub start: u32,
    pub end: u32,
}

/// One region of a [`Plan`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// `r{row}c{col}` in the grid of regions.
    pub id: String,
    pub row: u32,
    pub col: u32,
    /// Patches of the whole grid the region renders (core and halo).
    pub rows: Span,
    pub cols: Span,
    /// Scene-frame rectangle for `bev-render --bounds`: the rendered patches' area, less a
    /// quarter pixel on the east and south sides so that the covering grid has exactly
    /// these patches (`Grid::covering` rounds the pixel count up).
    pub bounds: Bounds,
    /// Scene-frame rectangle of the core (`bev-render --core`): the pixels it owns. The
    /// outermost cores extend to the whole lattice's edge.
    pub core: Bounds,
    /// The core in global pixels of the whole lattice: `[col0, row0, col1, row1)`.
    pub core_px: [u64; 4],
}

/// A map cut into regions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The whole map's grid; every region is rendered on its lattice.
    pub grid: Grid,
    pub halo: HaloRule,
    /// The halo along x and y, metres and whole patches.
    pub halo_m: [f64; 2],
    pub halo_patches: [u32; 2],
    pub region_rows: u32,
    pub region_cols: u32,
    pub regions: Vec<Region>,
}

/// Parses `RxC` (e.g. `2x2`): rows and columns of regions.
pub fn parse_layout(s: &str) -> Result<(u32, u32)> {
    let bad = || Error::invalid(format!("regions {s:?}: expected ROWSxCOLS, e.g. 2x2"));
    let (r, c) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let r: u32 = r.trim().parse().map_err(|_| bad())?;
    let c: u32 = c.trim().parse().map_err(|_| bad())?;
    if r == 0 || c == 0 {
        return Err(bad());
    }
    Ok((r, c))
}

/// Splits `n` patches into `k` core spans as evenly as possible.
fn split(n: u32, k: u32) -> Vec<Span> {
    (0..k)
        .map(|i| Span {
            start: (i as u64 * n as u64 / k as u64) as u32,
            end: ((i as u64 + 1) * n as u64 / k as u64) as u32,
        })
        .collect()
}

/// First global pixel owned by patch `k` along one axis (the axis' owner rule, probed
/// through [`Grid::owner`] so that it cannot drift from the contract).
fn owned_start(grid: &Grid, k: u32, cols: bool) -> u64 {
    if k == 0 {
        return 0;
    }
    let s = grid.step as u64;
    let (lo, hi) = (k as u64 * s, (k as u64 - 1) * s + grid.patch_size as u64);
    (lo..hi.max(lo + 1))
        .find(|&g| {
            let o = if cols {
                grid.owner(g as i64, 0).map(|o| o.1)
            } else {
                grid.owner(0, g as i64).map(|o| o.0)
            };
            o == Some(k)
        })
        .unwrap_or(lo)
}

/// Cuts `grid` into `rows × cols` regions with the halo `rule` asks for.
pub fn plan(grid: &Grid, rows: u32, cols: u32, rule: HaloRule) -> Result<Plan> {
    if rows > grid.rows || cols > grid.cols {
        return Err(Error::invalid(format!(
            "{rows}x{cols} regions on a grid of {}x{} patches: at most one region per patch",
            grid.rows, grid.cols
        )));
    }
    let [hx, hy] = rule.halo_patches(grid);
    let (gw, gh) = grid.global_size();
    let g = grid.gsd;
    let q = 0.25 * g;
    let mut regions = Vec::new();
    for (ri, rs) in split(grid.rows, rows).into_iter().enumerate() {
        for (ci, cs) in split(grid.cols, cols).into_iter().enumerate() {
            let hr = Span {
                start: rs.start.saturating_sub(hy),
                end: (rs.end + hy).min(grid.rows),
            };
            let hc = Span {
                start: cs.start.saturating_sub(hx),
                end: (cs.end + hx).min(grid.cols),
            };
            let nw = grid.patch_bounds(hr.start, hc.start);
            let se = grid.patch_bounds(hr.end - 1, hc.end - 1);
            let c0 = owned_start(grid, cs.start, true);
            let c1 = if cs.end == grid.cols {
                gw
            } else {
                owned_start(grid, cs.end, true)
            };
            let r0 = owned_start(grid, rs.start, false);
            let r1 = if rs.end == grid.rows {
                gh
            } else {
                owned_start(grid, rs.end, false)
            };
            regions.push(Region {
                id: format!("r{ri}c{ci}"),
                row: ri as u32,
                col: ci as u32,
                rows: hr,
                cols: hc,
                bounds: Bounds {
                    min_x: nw.min_x,
                    min_y: se.min_y + q,
                    max_x: se.max_x - q,
                    max_y: nw.max_y,
                },
                core: Bounds {
                    min_x: grid.x0 + c0 as f64 * g,
                    min_y: grid.y0 - r1 as f64 * g,
                    max_x: grid.x0 + c1 as f64 * g,
                    max_y: grid.y0 - r0 as f64 * g,
                },
                core_px: [c0, r0, c1, r1],
            });
        }
    }
    Ok(Plan {
        grid: *grid,
        halo: rule,
        halo_m: rule.halo_m(g),
        halo_patches: [hx, hy],
        region_rows: rows,
        region_cols: cols,
        regions,
    })
}

impl Bounds {
    /// Whether `(x, y)` lies in the half-open rectangle `[min_x, max_x) × (min_y, max_y]`
    /// (west and north edges in, as pixel ownership along the lattice runs east and south),
    /// so that cores sharing an edge never both own a point.
    pub fn owns(&self, x: f64, y: f64) -> bool {
        x >= self.min_x && x < self.max_x && y > self.min_y && y <= self.max_y
    }

    /// `MINX,MINY,MAXX,MAXY` with every digit of the f64 (what `--bounds`/`--core` parse).
    pub fn to_arg(&self) -> String {
        format!(
            "{:?},{:?},{:?},{:?}",
            self.min_x, self.min_y, self.max_x, self.max_y
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        let b = Bounds {
            min_x: 3.0,
            min_y: -2.0,
            max_x: 133.0,
            max_y: 38.0,
        };
        Grid::covering(&b, 0.05, 512, 0.5).unwrap()
    }

    #[test]
    fn cores_tile_the_lattice_and_agree_with_the_owner_rule() {
        let g = grid();
        let rule = HaloRule {
            largest_component_m: [5.0, 5.0],
            ..Default::default()
        };
        let p = plan(&g, 2, 3, rule).unwrap();
        assert_eq!(p.regions.len(), 6);
        let (gw, gh) = g.global_size();
        // Every global pixel is in exactly one core, and its owner patch is a core patch of
        // that region.
        for gr in (0..gh).step_by(7) {
            for gc in (0..gw).step_by(5) {
                let inside: Vec<&Region> = p
                    .regions
                    .iter()
                    .filter(|r| {
                        let [c0, r0, c1, r1] = r.core_px;
                        gc >= c0 && gc < c1 && gr >= r0 && gr < r1
                    })
                    .collect();
                assert_eq!(inside.len(), 1, "pixel ({gc}, {gr})");
                let (row, col, _, _) = g.owner(gc as i64, gr as i64).unwrap();
                let r = inside[0];
                let (x, y) = g.pixel_center(gc as f64, gr as f64);
                assert!(r.core.owns(x, y), "pixel ({gc}, {gr}) centre");
                assert!(r.rows.start <= row && row < r.rows.end);
                assert!(r.cols.start <= col && col < r.cols.end);
            }
        }
    }

    #[test]
    fn a_region_grid_is_the_whole_lattice_shifted_by_whole_patches() {
        let g = grid();
        let rule = HaloRule {
            largest_component_m: [5.0, 2.0],
            ..Default::default()
        };
        let p = plan(&g, 2, 2, rule).unwrap();
        assert!(p.halo_patches[0] >= p.halo_patches[1] && p.halo_patches[1] >= 1);
        for r in &p.regions {
            let rg = Grid::covering(&r.bounds, g.gsd, g.patch_size, g.overlap()).unwrap();
            assert_eq!(rg.cols, r.cols.end - r.cols.start, "{}", r.id);
            assert_eq!(rg.rows, r.rows.end - r.rows.start, "{}", r.id);
            assert_eq!(rg.step, g.step);
            let (dc, dr) = g.patch_origin_px(r.rows.start, r.cols.start);
            let (a, b) = rg.pixel_center(10.0, 20.0);
            let (c, d) = g.pixel_center(10.0 + dc as f64, 20.0 + dr as f64);
            assert!((a - c).abs() < 1e-9 && (b - d).abs() < 1e-9, "{}", r.id);
        }
    }

    #[test]
    fn halo_patches_cover_the_halo() {
        let g = grid();
        let rule = HaloRule::default();
        let h = rule.halo_patches(&g)[0];
        let halo_px = rule.halo_m(g.gsd)[0] / g.gsd;
        // Patch a − h − 1 ends no later than halo_px before the core of patch a starts.
        let a = h + 1;
        let end = (a - h - 1) as f64 * g.step as f64 + g.patch_size as f64;
        let core = a as f64 * g.step as f64 + 0.5 * (g.patch_size - g.step) as f64;
        assert!(core - end >= halo_px, "{h} patches, {halo_px} px");
        // One patch fewer would not.
        let end = (a - h) as f64 * g.step as f64 + g.patch_size as f64;
        assert!(core - end < halo_px);
    }

    #[test]
    fn layouts_parse() {
        assert_eq!(parse_layout("2x3").unwrap(), (2, 3));
        assert!(parse_layout("0x2").is_err());
        assert!(parse_layout("2").is_err());
        assert!(plan(&grid(), 9, 1, HaloRule::default()).is_err());
        assert_eq!(HaloRule::parse_largest("40").unwrap(), [40.0, 40.0]);
        assert_eq!(HaloRule::parse_largest("56,22.5").unwrap(), [56.0, 22.5]);
        assert!(HaloRule::parse_largest("1,2,3").is_err());
        assert!(HaloRule::parse_largest("-1").is_err());
    }
}
