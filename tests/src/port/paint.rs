//! Procedural colors: the clean ground, the occluders' tops and their cast shadows,
//! painted texel by texel into the atlas pages.
//!
//! Every color is a function of the scene-frame position only (never of the texel index),
//! so charts, gutters and both textures agree wherever they show the same point.

use super::geom::{self, P2};
use super::{Atlas, Occluder, Part, PortModel, Role, Structure, StructureKind};
use crate::noise::{fbm, hash01, value};
use image::RgbaImage;
use rayon::prelude::*;

type Rgb = [f64; 3];

const BACKGROUND: [u8; 4] = [128, 128, 128, 255];

#[inline]
fn scale(c: Rgb, k: f64) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

#[inline]
fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn rgb(c: [u8; 3]) -> Rgb {
    [c[0] as f64, c[1] as f64, c[2] as f64]
}

#[inline]
fn to_u8(c: Rgb) -> [u8; 4] {
    let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    [q(c[0]), q(c[1]), q(c[2]), 255]
}

/// Fine per-position grain in `[0, 1)` (4 cm cells).
#[inline]
fn grain(seed: u64, x: f64, y: f64) -> f64 {
    hash01(seed, (x * 25.0).floor() as i64, (y * 25.0).floor() as i64)
}

/// Distance from `v` to the nearest multiple of `period`.
#[inline]
fn to_line(v: f64, period: f64) -> f64 {
    let r = v.rem_euclid(period);
    r.min(period - r)
}

const WHITE_PAINT: Rgb = [226.0, 226.0, 220.0];
const YELLOW_PAINT: Rgb = [222.0, 182.0, 42.0];

fn paint_line(base: Rgb, paint: Rgb, seed: u64, x: f64, y: f64) -> Rgb {
    let wear = 0.7 + 0.3 * value(seed ^ 0x77, x, y, 0.6);
    mix(base, paint, wear)
}

fn concrete(seed: u64, x: f64, y: f64, tone: Rgb, slab: f64) -> Rgb {
    let (si, sj) = ((x / slab).floor() as i64, (y / slab).floor() as i64);
    let slab_k = 0.93 + 0.12 * hash01(seed ^ 0x51AB, si, sj);
    let stain = 0.9 + 0.16 * fbm(seed ^ 0x57A1, x, y, 4.0, 3);
    let g = 0.95 + 0.1 * grain(seed ^ 0x6A, x, y);
    let mut c = scale(tone, slab_k * stain * g);
    if to_line(x, slab) < 0.035 || to_line(y, slab) < 0.035 {
        c = scale(c, 0.66);
    }
    c
}

fn asphalt(seed: u64, x: f64, y: f64, tone: Rgb) -> Rgb {
    let g = 0.86 + 0.28 * grain(seed ^ 0xA5, x, y);
    let patches = 0.92 + 0.14 * fbm(seed ^ 0xA6, x, y, 3.0, 3);
    scale(tone, g * patches)
}

/// The top of a pier, a loading dock or a warehouse roof.
fn structure(seed: u64, st: &Structure, x: f64, y: f64) -> Rgb {
    let r = &st.rect;
    let edge = (x - r[0]).min(r[2] - x).min(y - r[1]).min(r[3] - y);
    match st.kind {
        StructureKind::Pier => {
            // Deck boards across the pier (0.25 m) on two stringers, a dark kerb.
            let plank = (y / 0.25).floor() as i64;
            let k = 0.86 + 0.2 * hash01(seed ^ 0x91E, plank, 0) + 0.06 * grain(seed ^ 0x92, x, y);
            let c = scale([128.0, 100.0, 72.0], k);
            if edge < 0.15 {
                scale(c, 0.6)
            } else if to_line(y, 0.25) < 0.025 {
                scale(c, 0.55)
            } else {
                c
            }
        }
        StructureKind::Dock => {
            let c = concrete(seed ^ 0xD0C, x, y, [150.0, 146.0, 138.0], 4.0);
            // A yellow-black hazard stripe along the dock's front edge, bumpers at 3.5 m.
            if y - r[1] < 0.3 {
                let band = ((x + y) / 0.4).floor() as i64;
                return if band.rem_euclid(2) == 0 {
                    paint_line(c, YELLOW_PAINT, seed, x, y)
                } else {
                    scale(c, 0.25)
                };
            }
            if to_line(x - r[0], 3.5) < 0.2 && y - r[1] < 0.6 {
                return [22.0, 22.0, 24.0];
            }
            c
        }
        StructureKind::Building => {
            // A ribbed metal roof with a parapet and skylights.
            let rib = if to_line(x, 0.6) < 0.05 { 0.8 } else { 1.0 };
            let k = 0.94 + 0.08 * fbm(seed ^ 0xB1D, x, y, 6.0, 2) + 0.04 * grain(seed ^ 0xB2, x, y);
            if edge < 0.4 {
                return scale([170.0, 170.0, 166.0], k);
            }
            let sky = to_line(x - r[0], 8.0) < 1.0 && to_line(y - r[1], 5.0) < 1.4;
            if sky {
                return scale([120.0, 150.0, 170.0], k);
            }
            scale([104.0, 112.0, 118.0], rib * k)
        }
    }
}

/// The clean ground color at scene `(x, y)` (sRGB 0-255).
pub(super) fn ground(m: &PortModel, x: f64, y: f64) -> Rgb {
    let s = m.params.seed;
    let l = &m.layout;
    let qe = m.ground.quay_edge_y;
    if let Some(st) = m.ground.structure_at(x, y) {
        return structure(s, st, x, y);
    }
    if y < qe {
        let r1 = (0.9 * x + 2.1 * y + 6.0 * value(s ^ 2, x, y, 7.0)).sin();
        let r2 = (2.9 * x - 1.2 * y + 3.0 * value(s ^ 3, x, y, 2.5)).sin();
        let f = fbm(s ^ 4, x, y, 9.0, 3);
        let k = 0.8 + 0.3 * f + 0.05 * r1 + 0.03 * r2 + 0.04 * (grain(s ^ 5, x, y) - 0.5);
        let mut c = scale([30.0, 57.0, 68.0], k);
        if qe - y < 0.5 {
            c = scale(c, 0.8);
        }
        return c;
    }
    if y < qe + l.coping {
        let c = scale([180.0, 176.0, 168.0], 0.94 + 0.1 * grain(s ^ 6, x, y));
        return if to_line(x, 2.0) < 0.03 {
            scale(c, 0.7)
        } else {
            c
        };
    }
    if y < l.apron[1] {
        let c = concrete(s, x, y, [152.0, 149.0, 142.0], 5.0);
        if (y - l.safety_line_y).abs() < 0.075 && x.rem_euclid(3.0) < 2.0 {
            return paint_line(c, YELLOW_PAINT, s, x, y);
        }
        // Crane rails: a dark groove with the polished head in the middle.
        for &ry in &l.rails {
            let d = (y - ry).abs();
            if d < 0.04 {
                return [182.0, 184.0, 188.0];
            }
            if d < 0.11 {
                return scale([52.0, 48.0, 44.0], 0.9 + 0.2 * grain(s ^ 0x4A, x, y));
            }
        }
        return c;
    }
    if y < l.road[1] {
        let [r0, r1] = l.road;
        let mut c = asphalt(s, x, y, [76.0, 78.0, 81.0]);
        // Tyre polish in the middle of each lane.
        for lane in [r0 + 1.75, r0 + 5.25] {
            let d = (y - lane).abs();
            if (0.55..1.0).contains(&d) {
                c = scale(c, 0.93);
            }
        }
        let mid = 0.5 * (r0 + r1);
        let edge = (y - (r0 + 0.3)).abs().min((y - (r1 - 0.3)).abs());
        if edge < 0.075 || ((y - mid).abs() < 0.06 && x.rem_euclid(6.0) < 3.0) {
            return paint_line(c, WHITE_PAINT, s, x, y);
        }
        return c;
    }
    if y >= l.grass_y {
        let k = 0.8 + 0.35 * fbm(s ^ 8, x, y, 1.5, 3) + 0.1 * grain(s ^ 9, x, y);
        return scale([70.0, 98.0, 50.0], k);
    }
    let pa = l.parking_area;
    if x >= pa[0] && x < pa[2] && y >= pa[1] && y < pa[3] {
        let c = asphalt(s, x, y, [88.0, 88.0, 87.0]);
        for row in &l.bay_rows {
            if y >= row.y0 && y < row.y1 && x > row.x0 - 0.06 && x < row.x1 + 0.06 {
                let divider = to_line(x - row.x0, row.bay) < 0.06;
                let back = (y - row.y1).abs() < 0.12 || (y - row.y0).abs() < 0.06;
                if divider || back {
                    return paint_line(c, WHITE_PAINT, s, x, y);
                }
            }
        }
        return c;
    }
    let yd = l.yard;
    if x >= yd[0] && x < yd[2] && y >= yd[1] && y < yd[3] {
        let mut c = concrete(s ^ 0x9A, x, y, [138.0, 133.0, 124.0], 6.0);
        if fbm(s ^ 0x9B, x, y, 2.0, 2) > 0.72 {
            c = scale(c, 0.8);
        }
        // Aisle lanes: a dashed yellow centre line and white edge lines 2 m either side.
        for &ly in &l.yard_lanes {
            let d = (y - ly).abs();
            if d < 0.07 && x.rem_euclid(4.0) < 2.5 {
                return paint_line(c, YELLOW_PAINT, s, x, y);
            }
            if (d - 2.0).abs() < 0.06 {
                return paint_line(c, WHITE_PAINT, s, x, y);
            }
        }
        return c;
    }
    concrete(s ^ 0xC0, x, y, [160.0, 157.0, 150.0], 3.0)
}

/// Local coordinates of `p` along and across the occluder's heading.
#[inline]
fn local(o: &Occluder, p: P2) -> (f64, f64) {
    let (sn, cs) = o.yaw_deg.to_radians().sin_cos();
    let (dx, dy) = (p[0] - o.center[0], p[1] - o.center[1]);
    (dx * cs + dy * sn, -dx * sn + dy * cs)
}

const GLASS: Rgb = [34.0, 40.0, 48.0];

/// The color of the top of `part` at scene `(x, y)`.
fn part_color(seed: u64, o: &Occluder, part: &Part, x: f64, y: f64) -> Rgb {
    let p = [x, y];
    let edge = geom::inner_distance(&part.polygon, p);
    let col = rgb(o.color);
    let (u, v) = local(o, p);
    let g = 0.96 + 0.08 * grain(seed ^ o.id as u64, x, y);
    match part.role {
        Role::CarBody => {
            let highlight = 0.93 + 0.1 * (-(v / (0.25 * o.width)).powi(2)).exp();
            let k = if edge < 0.08 { 0.62 } else { highlight };
            scale(col, k * g)
        }
        Role::CarCabin => {
            let lc = 0.5 * o.length;
            let uu = u + 0.06 * o.length;
            if uu > 0.5 * lc - 0.32 * lc || uu < -0.5 * lc + 0.2 * lc || v.abs() > 0.36 * o.width {
                scale(GLASS, 0.9 + 0.25 * (0.5 + 0.5 * (uu * 3.0).sin()))
            } else if edge < 0.05 {
                scale(col, 0.8)
            } else {
                scale(col, 1.05 * g)
            }
        }
        Role::Container => {
            let ribs = 0.92 + 0.08 * (std::f64::consts::TAU * u / 0.28).sin();
            let dirt = 0.88 + 0.18 * fbm(seed ^ 0xC7 ^ o.id as u64, x, y, 1.5, 2);
            let k = if edge < 0.07 { 0.7 } else { ribs * dirt };
            scale(col, k * g)
        }
        Role::Deck => {
            if edge < 0.35 {
                scale([206.0, 206.0, 200.0], g)
            } else {
                let seam = if to_line(u, 2.0) < 0.03 { 0.85 } else { 1.0 };
                let wear = 0.85 + 0.25 * fbm(seed ^ 0xDE, x, y, 3.0, 3);
                scale(col, seam * wear * g)
            }
        }
        Role::Hatch => {
            let rib = if to_line(u, 1.1) < 0.05 { 0.82 } else { 1.0 };
            let k = if edge < 0.08 { 0.7 } else { rib };
            scale([44.0, 78.0, 112.0], k * g)
        }
        Role::Superstructure => {
            let vent = hash01(
                seed ^ 0x5E,
                (u / 1.5).floor() as i64,
                (v / 1.5).floor() as i64,
            ) > 0.9
                && to_line(u, 1.5) > 0.3
                && to_line(v, 1.5) > 0.3;
            let k = if edge < 0.2 {
                0.78
            } else if vent {
                0.55
            } else {
                1.0
            };
            scale([226.0, 226.0, 222.0], k * g)
        }
        Role::TruckCab => {
            let front = u > 0.5 * o.length - 0.5;
            if front && v.abs() < 0.42 * o.width {
                scale(GLASS, 0.95 + 0.2 * grain(seed ^ 0x7C, x, y))
            } else if edge < 0.06 {
                scale(col, 0.6)
            } else {
                scale(col, g)
            }
        }
        Role::TruckBox => {
            let ribs = if to_line(u, 0.9) < 0.04 { 0.82 } else { 1.0 };
            let dirt = 0.9 + 0.12 * fbm(seed ^ 0x7B ^ o.id as u64, x, y, 2.0, 2);
            let k = if edge < 0.06 { 0.65 } else { ribs * dirt };
            scale([214.0, 214.0, 210.0], k * g)
        }
        Role::Funnel => {
            if edge < 0.25 {
                scale([190.0, 52.0, 36.0], g)
            } else {
                scale([30.0, 30.0, 31.0], g)
            }
        }
    }
}

/// `(occluded, clean)` colors of scene `(x, y)`.
#[inline]
fn texel(m: &PortModel, x: f64, y: f64) -> ([u8; 4], [u8; 4]) {
    let clean = ground(m, x, y);
    let g = m.ground.height(x, y);
    let (c, z) = match m.top_part(x, y) {
        Some((o, p)) if p.top_z > g => (part_color(m.params.seed, o, p, x, y), p.top_z),
        _ => (clean, g),
    };
    let c = if m.shadowed(x, y, z) {
        let f = m.params.shadow_factor;
        [c[0] * f[0], c[1] * f[1], c[2] * f[2]]
    } else {
        c
    };
    (to_u8(c), to_u8(clean))
}

/// Paints every atlas page: `(occluded pages, clean pages)`.
pub(super) fn paint(m: &PortModel, atlas: &Atlas) -> (Vec<RgbaImage>, Vec<RgbaImage>) {
    let t = atlas.texel;
    let mut occ_pages = vec![];
    let mut clean_pages = vec![];
    for (pi, &[w, h]) in atlas.pages.iter().enumerate() {
        let charts: Vec<_> = atlas.charts.iter().filter(|c| c.page == pi).collect();
        let mut occ = RgbaImage::from_pixel(w, h, image::Rgba(BACKGROUND));
        let mut clean = occ.clone();
        let row = 4 * w as usize;
        occ.par_chunks_mut(row)
            .zip(clean.par_chunks_mut(row))
            .enumerate()
            .for_each(|(py, (orow, crow))| {
                let py = py as u32;
                for c in &charts {
                    let [sx0, sy0, sx1, sy1] = c.slot(atlas.gutter);
                    if py < sy0 || py >= sy1 {
                        continue;
                    }
                    for px in sx0..sx1 {
                        let [x, y] = c.from_page(t, px as f64 + 0.5, py as f64 + 0.5);
                        let (a, b) = texel(m, x, y);
                        let k = 4 * px as usize;
                        orow[k..k + 4].copy_from_slice(&a);
                        crow[k..k + 4].copy_from_slice(&b);
                    }
                }
            });
        occ_pages.push(occ);
        clean_pages.push(clean);
    }
    (occ_pages, clean_pages)
}

/// The occluded and clean colors of scene `(x, y)` as painted into the textures (for
/// tests that compare rendered color with the truth).
pub fn texel_colors(m: &PortModel, x: f64, y: f64) -> ([u8; 3], [u8; 3]) {
    let (a, b) = texel(m, x, y);
    ([a[0], a[1], a[2]], [b[0], b[1], b[2]])
}
