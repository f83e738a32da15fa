//! Objects out of raised regions, and what each object is.
//!
//! A raised region of the normalised height (nDSM) is rarely one object on a real map:
//! cars touch building walls and tree crowns, a row of cars joins through the kerb of its
//! island, a car stands on a berm. [`split`] cuts a region into objects:
//! - **height steps**: pixels higher than [`TALL_M`] form tall cores (buildings, trees,
//!   stacks, vessels, trucks); each core takes the pixels above half its local height
//!   (its walls down to the middle of the drape ramp) and the steeply descending rest of
//!   its ramp; what remains is low (cars, kerbs) and is split apart from the cores, so a
//!   car against a wall or under the edge of a crown is its own object;
//! - **narrow necks and dips**: a low piece too large for one vehicle is thresholded at
//!   rising heights; the level that yields the most pieces of at least
//!   [`MIN_PIECE_M2`] decides, and every piece grows back over its own ramp; the kerb or
//!   island that joined them stays a low remainder.
//!
//! [`features`] measures each object (footprint area, minimum-area rectangle and
//! rectangularity, height, roughness of the top, slope of the sides, excess green,
//! luminance texture) and [`classify`] decides vehicle / container / vessel (removed by
//! default) against building / tree / terrain (kept). The rules and their thresholds are
//! in docs/segment.md with the figures they were set from.

use crate::backend::PatchInput;
use crate::morph::label_components;
use crate::region::Region;
use std::collections::VecDeque;

/// Height above the ground that makes a pixel part of a tall core, metres.
pub const TALL_M: f32 = 2.6;
/// Smallest footprint (at half height) of a vehicle, square metres. At 0.46 m cells the
/// cars of autzen-lot-north read 3.5 m² or more (10th percentile of those matched to the
/// labels), while kerb pieces, fence posts and hedge stubs that matched no car read
/// 1.7 m² (25th percentile, median 2.3 m²): a 1.2 m² floor removed 67 such objects,
/// 2.5 m² leaves 30; with the same footprint fit, recall 0.431 → 0.414 and precision
/// 0.312 → 0.417 (docs/segment.md). The generated ports' cars are 7 m² and more.
pub const VEHICLE_MIN_M2: f64 = 2.5;
/// Smallest piece a neck split may produce, square metres.
pub const MIN_PIECE_M2: f64 = 1.2;

/// What an object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Class {
    Vehicle,
    Container,
    Vessel,
    Building,
    Tree,
    Terrain,
}

impl Class {
    pub const ALL: [Class; 6] = [
        Class::Vehicle,
        Class::Container,
        Class::Vessel,
        Class::Building,
        Class::Tree,
        Class::Terrain,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Class::Vehicle => "vehicle",
            Class::Container => "container",
            Class::Vessel => "vessel",
            Class::Building => "building",
            Class::Tree => "tree",
            Class::Terrain => "terrain",
        }
    }

    /// Parses a class name, singular or plural (`trees`, `vehicles`).
    pub fn parse(s: &str) -> Option<Class> {
        let s = s.trim().to_ascii_lowercase();
        let s = s.strip_suffix('s').unwrap_or(&s);
        Class::ALL.into_iter().find(|c| c.name() == s)
    }

    /// Removed unless the user says otherwise: the dynamic occluders of the paper.
    pub fn removed_by_default(self) -> bool {
        matches!(self, Class::Vehicle | Class::Container | Class::Vessel)
    }
}

/// Measured features of one object (footprint at half height).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Features {
    pub area_m2: f64,
    /// Minimum-area rectangle: long side, short side (metres), long side's direction
    /// (degrees, counter-clockwise from the patch's +x, in [0, 180)), centre (patch px).
    pub length_m: f64,
    pub width_m: f64,
    pub angle_deg: f64,
    pub center_px: [f64; 2],
    /// Footprint area over the rectangle's.
    pub rectangularity: f64,
    /// 95th percentile of the nDSM over the footprint, metres.
    pub height_m: f64,
    /// Median absolute difference between a top pixel and the mean of its neighbours,
    /// metres: smooth roofs and car bodies are low, crowns high.
    pub roughness_m: f64,
    /// Median height gradient on the footprint's edge, metres per metre.
    pub edge_slope: f64,
    /// Mean excess green (2G − R − B)/(R + G + B).
    pub exg: f64,
    /// Standard deviation of the luminance, 0..255.
    pub texture: f64,
    /// Touches a pixel without surface: the data ends there and the shape may be cut.
    pub cut: bool,
    /// Length of the outline, metres, along which the ground just outside continues the
    /// object's top ([`flush_m`]): a pier off its quay, not a vehicle or a vessel.
    #[serde(default)]
    pub flush_m: f64,
}

/// How far below an object's local top the surface outside may lie and still continue
/// it, metres: well under a car's or a container's height above its ground (1 m and more).
pub const FLUSH_TOL_M: f32 = 0.25;
/// Outline length flush with the surface outside that makes a plateau terrain, metres.
pub const FLUSH_MIN_M: f64 = 1.0;

/// One object of a patch: its footprint, its features and its class.
#[derive(Debug, Clone)]
pub struct Object {
    pub region: Region,
    pub features: Features,
    pub class: Class,
}

#[inline]
fn nd(p: &PatchInput<'_>, x: i32, y: i32) -> f32 {
    let i = y as usize * p.height.width as usize + x as usize;
    let v = p.height.data[i] - p.ground.data[i];
    if v.is_nan() { 0.0 } else { v }
}

const N8: [(i32, i32); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// Components of `bits` (8-connected) inside region `r`'s box, as regions.
pub(crate) fn components(r: &Region, bits: &[bool]) -> Vec<Region> {
    let (w, h) = (r.w as usize, r.h as usize);
    let (lab, n) = label_components(bits, w, h);
    let mut out: Vec<Region> = (0..n).map(|_| Region::new(r.x0, r.y0, r.w, r.h)).collect();
    for (k, &l) in lab.iter().enumerate() {
        if l > 0 {
            out[l as usize - 1].bits[k] = true;
        }
    }
    out.into_iter().map(|c| c.trimmed()).collect()
}

/// Splits one raised component (pixels above the raised threshold) into objects.
pub fn split(comp: &Region, p: &PatchInput<'_>, edge_px: i32) -> Vec<Region> {
    let (bw, bh) = (comp.w as usize, comp.h as usize);
    let px_area = p.gsd * p.gsd;
    let v: Vec<f32> = (0..bw * bh)
        .map(|k| {
            if comp.bits[k] {
                nd(p, comp.x0 + (k % bw) as i32, comp.y0 + (k / bw) as i32)
            } else {
                f32::NEG_INFINITY
            }
        })
        .collect();
    let tall: Vec<bool> = v.iter().map(|&z| z > TALL_M).collect();
    let mut owner = vec![u32::MAX; bw * bh];
    let mut out = vec![];
    if tall.iter().any(|&t| t) {
        let cores = components(comp, &tall);
        // A core's own pixels are its own, whatever stands beside them: the deck of a
        // vessel at the foot of its superstructure is below half the local top, and
        // taking it out of the core made it a ring-shaped "tree" inside the vessel that
        // then blocked the vessel's growth to the ground (port test, border 4 m high).
        let mut best = vec![f32::NEG_INFINITY; bw * bh];
        for (ci, c) in cores.iter().enumerate() {
            for (x, y) in c.pixels() {
                let k = (y - comp.y0) as usize * bw + (x - comp.x0) as usize;
                owner[k] = ci as u32;
                best[k] = f32::INFINITY;
            }
        }
        // Each core's local top; a raised pixel above half of it belongs to the core.
        for (ci, c) in cores.iter().enumerate() {
            let mut top = vec![f32::NEG_INFINITY; bw * bh];
            for (x, y) in c.pixels() {
                let k = (y - comp.y0) as usize * bw + (x - comp.x0) as usize;
                top[k] = v[k];
            }
            crate::morph::max_filter(&mut top, bw, bh, edge_px as usize);
            for k in 0..bw * bh {
                if comp.bits[k] && top[k] > best[k] && v[k] > 0.5 * top[k] {
                    best[k] = top[k];
                    owner[k] = ci as u32;
                }
            }
        }
        // The rest of a core's ramp: raised pixels reached by a steep descent from it,
        // within the ramp's width.
        let drop = (0.5 * p.gsd) as f32;
        let reach = (edge_px * 2).max(2);
        let mut dist = vec![i32::MAX; bw * bh];
        let mut q = VecDeque::new();
        for k in 0..bw * bh {
            if owner[k] != u32::MAX {
                dist[k] = 0;
                q.push_back(k);
            }
        }
        while let Some(k) = q.pop_front() {
            let (x, y) = ((k % bw) as i32, (k / bw) as i32);
            for (dx, dy) in N8 {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= bw as i32 || ny >= bh as i32 {
                    continue;
                }
                let j = ny as usize * bw + nx as usize;
                if !comp.bits[j] || owner[j] != u32::MAX || dist[k] + 1 > reach {
                    continue;
                }
                if v[j] < v[k] - drop {
                    owner[j] = owner[k];
                    dist[j] = dist[k] + 1;
                    q.push_back(j);
                }
            }
        }
        for ci in 0..cores.len() {
            let mut r = Region::new(comp.x0, comp.y0, comp.w, comp.h);
            for (b, &o) in r.bits.iter_mut().zip(&owner) {
                *b = o == ci as u32;
            }
            let r = r.trimmed();
            if !r.is_empty() {
                out.push(r);
            }
        }
    }
    let low: Vec<bool> = (0..bw * bh)
        .map(|k| comp.bits[k] && owner[k] == u32::MAX)
        .collect();
    for piece in components(comp, &low) {
        out.extend(split_necks(&piece, p, px_area));
    }
    out
}

/// Splits a low piece at dips and narrow necks when it is larger than one vehicle.
fn split_necks(piece: &Region, p: &PatchInput<'_>, px_area: f64) -> Vec<Region> {
    let area = piece.area() as f64 * px_area;
    let rect = min_area_rect(piece);
    let (l, w) = (rect.0 * p.gsd, rect.1 * p.gsd);
    if area < 14.0 && l < 7.0 && w < 3.0 {
        return vec![piece.clone()];
    }
    let (bw, bh) = (piece.w as usize, piece.h as usize);
    let v: Vec<f32> = (0..bw * bh)
        .map(|k| {
            if piece.bits[k] {
                nd(p, piece.x0 + (k % bw) as i32, piece.y0 + (k / bw) as i32)
            } else {
                f32::NEG_INFINITY
            }
        })
        .collect();
    let min_px = (MIN_PIECE_M2 / px_area).ceil() as usize;
    let mut best: Vec<Region> = vec![];
    for t in [0.7f32, 0.85, 1.0, 1.15, 1.3, 1.45, 1.6] {
        let bits: Vec<bool> = v.iter().map(|&z| z > t).collect();
        let seeds: Vec<Region> = components(piece, &bits)
            .into_iter()
            .filter(|c| c.area() >= min_px)
            .collect();
        if seeds.len() > best.len() {
            best = seeds;
        }
    }
    if best.len() < 2 {
        return vec![piece.clone()];
    }
    // Grow the seeds back over the piece together (breadth first), each only over pixels
    // above half its own height: the ramps return to their object, the kerb does not.
    let mut owner = vec![u32::MAX; bw * bh];
    let mut q = VecDeque::new();
    let mut half = vec![];
    for (si, s) in best.iter().enumerate() {
        let mut hs: Vec<f32> = s
            .pixels()
            .map(|(x, y)| v[(y - piece.y0) as usize * bw + (x - piece.x0) as usize])
            .collect();
        hs.sort_by(|a, b| a.total_cmp(b));
        half.push(0.5 * hs[(hs.len() - 1) * 95 / 100]);
        for (x, y) in s.pixels() {
            let k = (y - piece.y0) as usize * bw + (x - piece.x0) as usize;
            owner[k] = si as u32;
            q.push_back(k);
        }
    }
    while let Some(k) = q.pop_front() {
        let (x, y) = ((k % bw) as i32, (k / bw) as i32);
        let o = owner[k];
        for (dx, dy) in N8 {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= bw as i32 || ny >= bh as i32 {
                continue;
            }
            let j = ny as usize * bw + nx as usize;
            if piece.bits[j] && owner[j] == u32::MAX && v[j] > half[o as usize] {
                owner[j] = o;
                q.push_back(j);
            }
        }
    }
    let mut out = vec![];
    for si in 0..best.len() {
        let mut r = Region::new(piece.x0, piece.y0, piece.w, piece.h);
        for (b, &o) in r.bits.iter_mut().zip(&owner) {
            *b = o == si as u32;
        }
        out.push(r.trimmed());
    }
    let rest: Vec<bool> = (0..bw * bh)
        .map(|k| piece.bits[k] && owner[k] == u32::MAX)
        .collect();
    out.extend(components(piece, &rest));
    out
}

/// Minimum-area rectangle of a region's pixel squares: (long side, short side, angle of
/// the long side in degrees [0, 180), centre x, centre y), sides in pixels.
pub fn min_area_rect(r: &Region) -> (f64, f64, f64, f64, f64) {
    // The hull of the pixel squares needs only each row's first and last pixel.
    let mut pts: Vec<(f64, f64)> = vec![];
    let w = r.w as usize;
    for (j, row) in r.bits.chunks_exact(w.max(1)).enumerate() {
        let (Some(a), Some(b)) = (row.iter().position(|&v| v), row.iter().rposition(|&v| v)) else {
            continue;
        };
        let y = (r.y0 + j as i32) as f64;
        let (xa, xb) = ((r.x0 + a as i32) as f64, (r.x0 + b as i32) as f64 + 1.0);
        pts.extend([(xa, y), (xa, y + 1.0), (xb, y), (xb, y + 1.0)]);
    }
    if pts.is_empty() {
        return (0.0, 0.0, 0.0, 0.0, 0.0);
    }
    let hull = convex_hull(pts);
    let mut best = (f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0);
    let n = hull.len();
    for i in 0..n {
        let (a, b) = (hull[i], hull[(i + 1) % n]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = (dx * dx + dy * dy).sqrt();
        if len == 0.0 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let (mut u0, mut u1, mut v0, mut v1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in &hull {
            let u = x * ux + y * uy;
            let v = -x * uy + y * ux;
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let area = (u1 - u0) * (v1 - v0);
        if area < best.0 {
            let (cu, cv) = (0.5 * (u0 + u1), 0.5 * (v0 + v1));
            let (cx, cy) = (cu * ux - cv * uy, cu * uy + cv * ux);
            let (su, sv) = (u1 - u0, v1 - v0);
            // Image y points down: the angle counter-clockwise on the map is −atan2.
            let ang_u = (-uy).atan2(ux).to_degrees();
            let (l, s, ang) = if su >= sv {
                (su, sv, ang_u)
            } else {
                (sv, su, ang_u + 90.0)
            };
            best = (area, l, s, ang.rem_euclid(180.0), cx, cy);
        }
    }
    (best.1, best.2, best.3, best.4, best.5)
}

fn convex_hull(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.partial_cmp(b).expect("finite points"));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut lower: Vec<(f64, f64)> = vec![];
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<(f64, f64)> = vec![];
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Measures an object's footprint.
pub fn features(r: &Region, p: &PatchInput<'_>) -> Features {
    let (w, h) = (p.height.width as i32, p.height.height as i32);
    let gsd = p.gsd;
    let n = r.area().max(1);
    let (l, s, ang, cx, cy) = min_area_rect(r);
    let mut hs: Vec<f32> = r.pixels().map(|(x, y)| nd(p, x, y)).collect();
    hs.sort_by(|a, b| a.total_cmp(b));
    let height = hs
        .get((hs.len().max(1) - 1) * 95 / 100)
        .copied()
        .unwrap_or(0.0) as f64;
    let z = |x: i32, y: i32| p.height.data[y as usize * w as usize + x as usize];
    let inside = |x: i32, y: i32| x >= 0 && y >= 0 && x < w && y < h;
    let (mut rough, mut slopes) = (vec![], vec![]);
    let (mut exg, mut lum, mut lum2) = (0.0f64, 0.0f64, 0.0f64);
    let mut cut = false;
    for (x, y) in r.pixels() {
        let [cr, cg, cb] = p.color.get_pixel(x as u32, y as u32).0;
        let sum = cr as f64 + cg as f64 + cb as f64;
        if sum > 0.0 {
            exg += (2.0 * cg as f64 - cr as f64 - cb as f64) / sum;
        }
        let yl = 0.299 * cr as f64 + 0.587 * cg as f64 + 0.114 * cb as f64;
        lum += yl;
        lum2 += yl * yl;
        let mut edge = false;
        let mut nsum = 0.0f32;
        let mut nn = 0;
        for (dx, dy) in N8 {
            let (nx, ny) = (x + dx, y + dy);
            if !inside(nx, ny) {
                // A patch border does not cut: the merge joins the views of neighbours.
                edge = true;
                continue;
            }
            if z(nx, ny).is_nan() {
                cut = true;
                edge = true;
                continue;
            }
            if !r.contains(nx, ny) {
                edge = true;
            } else {
                nsum += z(nx, ny);
                nn += 1;
            }
        }
        if nn == 8 {
            rough.push((z(x, y) - nsum / 8.0).abs());
        }
        if edge && inside(x - 1, y) && inside(x + 1, y) && inside(x, y - 1) && inside(x, y + 1) {
            let gx = (z(x + 1, y) - z(x - 1, y)) as f64 / (2.0 * gsd);
            let gy = (z(x, y + 1) - z(x, y - 1)) as f64 / (2.0 * gsd);
            let g = (gx * gx + gy * gy).sqrt();
            if g.is_finite() {
                slopes.push(g);
            }
        }
    }
    let med = |v: &mut Vec<f64>| -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let mut rough: Vec<f64> = rough.into_iter().map(|v| v as f64).collect();
    let nf = n as f64;
    let mean_l = lum / nf;
    Features {
        area_m2: nf * gsd * gsd,
        length_m: l * gsd,
        width_m: s * gsd,
        angle_deg: ang,
        center_px: [cx, cy],
        rectangularity: if l * s > 0.0 { nf / (l * s) } else { 0.0 },
        height_m: height,
        roughness_m: med(&mut rough),
        edge_slope: med(&mut slopes),
        exg: exg / nf,
        texture: (lum2 / nf - mean_l * mean_l).max(0.0).sqrt(),
        cut,
        flush_m: 0.0,
    }
}

/// Length of a split piece's outline, metres, where a 4-neighbour on the ground (outside
/// the raised component `comp`) is no lower than the piece's local top less
/// [`FLUSH_TOL_M`] (its highest pixel within 0.6 m: the outline lies on the foot of the
/// drape ramp). Another object's body is never a neighbour here, so a car against a
/// building wall keeps its step. A vehicle, container or vessel steps down to its ground
/// all round; a plateau narrower than the ground filter's window that continues a ground
/// surface at its height, or hangs from a higher one (the generated port's pier, 0.6 m
/// below its quay), does not: the ground estimate under it, interpolated between the quay
/// and the water, meets its top near the quay, so its raised part ends on pixels of its
/// own height that read as ground.
pub fn flush_m(own: &Region, comp: &Region, p: &PatchInput<'_>) -> f64 {
    flush_outline(own, comp, p).len() as f64 * p.gsd
}

/// The outline pixels of `own` that [`flush_m`] counts. Where the ground estimate is
/// itself interpolated (under anything the ground filter flagged) it may meet an object's
/// top: near the quay it rose to the moored boat's deck, so the deck's stern end read as
/// flush. So the surface outside must also lead, never stepping down by more than
/// [`FLUSH_TOL_M`], over at least the piece's own area of non-raised pixels: the pier's
/// end leads up onto the quay, the boat's stern only over its own deck to the water.
fn flush_outline(own: &Region, comp: &Region, p: &PatchInput<'_>) -> Vec<(i32, i32)> {
    let (w, h) = (p.height.width as i32, p.height.height as i32);
    let z = |x: i32, y: i32| p.height.data[y as usize * w as usize + x as usize];
    let reach = ((0.6 / p.gsd).round() as i32).max(2);
    let (rx1, ry1) = (own.x0 + own.w as i32 - 1, own.y0 + own.h as i32 - 1);
    let local_top = |x: i32, y: i32| {
        let mut t = f32::NEG_INFINITY;
        for yy in (y - reach).max(own.y0)..=(y + reach).min(ry1) {
            for xx in (x - reach).max(own.x0)..=(x + reach).min(rx1) {
                if own.contains(xx, yy) {
                    t = t.max(z(xx, yy));
                }
            }
        }
        t
    };
    let need = own.area();
    // Per outside pixel: the flood it belongs to (0: none yet), and whether that flood
    // reached `need` pixels.
    let mut flood_of: std::collections::HashMap<(i32, i32), usize> = Default::default();
    let mut reached: Vec<bool> = vec![];
    let mut leads = |sx: i32, sy: i32| -> bool {
        if let Some(&id) = flood_of.get(&(sx, sy)) {
            return reached[id];
        }
        let id = reached.len();
        flood_of.insert((sx, sy), id);
        let mut q = VecDeque::from([(sx, sy)]);
        let mut n = 1usize;
        while let Some((x, y)) = q.pop_front() {
            if n >= need {
                break;
            }
            let zc = z(x, y);
            for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w || ny >= h || comp.contains(nx, ny) {
                    continue;
                }
                if flood_of.contains_key(&(nx, ny)) {
                    continue;
                }
                let zn = z(nx, ny);
                if zn.is_finite() && zn >= zc - FLUSH_TOL_M {
                    flood_of.insert((nx, ny), id);
                    n += 1;
                    q.push_back((nx, ny));
                }
            }
        }
        reached.push(n >= need);
        n >= need
    };
    let mut out = vec![];
    for (x, y) in own.pixels() {
        let mut top = None;
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w || ny >= h || comp.contains(nx, ny) {
                continue;
            }
            let zn = z(nx, ny);
            if !zn.is_finite() {
                continue;
            }
            let t = *top.get_or_insert_with(|| local_top(x, y));
            if zn >= t - FLUSH_TOL_M && leads(nx, ny) {
                out.push((x, y));
                break;
            }
        }
    }
    out
}

/// The plateau of a raised component `comp`: its pixels reached from its flush outline
/// ([`flush_outline`]) by steps of at most `0.05 m + 0.3 · gsd` between 4-neighbours (a
/// flat deck, or terrain up to the ground filter's slope). What stands on it or lies
/// beside it with a step (a boat moored at a pier: its deck 0.7 m below the pier's, its
/// cabin 0.7 m above) is left out, to be measured and classified as objects of their own.
pub fn plateau(comp: &Region, p: &PatchInput<'_>) -> Region {
    flood_flat(flush_outline(comp, comp, p), p, |x, y| comp.contains(x, y))
}

/// The pixels reached from `seeds` by steps of at most `0.05 m + 0.3 · gsd` between
/// 4-neighbours, only over pixels `allowed` says may be reached.
pub fn flood_flat(
    seeds: Vec<(i32, i32)>,
    p: &PatchInput<'_>,
    allowed: impl Fn(i32, i32) -> bool,
) -> Region {
    let (w, h) = (p.height.width as i32, p.height.height as i32);
    let z = |x: i32, y: i32| p.height.data[y as usize * w as usize + x as usize];
    let tol = (0.05 + 0.3 * p.gsd) as f32;
    let mut out = Region::new(0, 0, w as u32, h as u32);
    for &(x, y) in &seeds {
        out.set(x, y, true);
    }
    let mut q: VecDeque<(i32, i32)> = seeds.into();
    while let Some((x, y)) = q.pop_front() {
        let zc = z(x, y);
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w || ny >= h || out.contains(nx, ny) || !allowed(nx, ny) {
                continue;
            }
            let zn = z(nx, ny);
            if zn.is_finite() && (zn - zc).abs() <= tol {
                out.set(nx, ny, true);
                q.push_back((nx, ny));
            }
        }
    }
    out.trimmed()
}

/// Decides what an object is from its features. The thresholds were read off the
/// feature distributions of the hand-labelled objects of autzen-lot-north (cars: height
/// 1.0-1.7 m, width 1.4-2.5 m, roughness ≤ 0.23 m; crowns: height 2.6-7.8 m, roughness up
/// to 0.8 m; docs/segment.md) and the generated port's cars, containers and vessels.
///
/// A vehicle, container or vessel stands on its ground with a step down to it all round;
/// an object that the shape rules take for one but whose top continues the surface
/// outside along [`FLUSH_MIN_M`] of its outline ([`flush_m`]) is a plateau of the terrain.
pub fn classify(f: &Features) -> Class {
    let c = classify_shape(f);
    if is_flush_plateau(f, c) {
        return Class::Terrain;
    }
    c
}

/// Whether an object of shape class `c` is a plateau of the terrain ([`classify`]).
pub fn is_flush_plateau(f: &Features, c: Class) -> bool {
    c.removed_by_default() && f.flush_m >= FLUSH_MIN_M
}

/// The classes by shape alone, before the flush rule.
pub fn classify_shape(f: &Features) -> Class {
    // Low, or low with gentle sides: a kerb, an island, a hedge foot, a berm's shoulder.
    if f.height_m < 0.8 || (f.edge_slope < 0.45 && f.height_m < 2.0) {
        return Class::Terrain;
    }
    let flat = f.roughness_m < 0.05;
    // Green and not a flat box (a green container is still a container).
    if f.exg > 0.08 && f.height_m >= 1.5 && !(flat && f.rectangularity >= 0.8) {
        return Class::Tree;
    }
    let vehicle_shape = (1.8..=14.0).contains(&f.length_m)
        && (0.8..=3.6).contains(&f.width_m)
        && (VEHICLE_MIN_M2..=45.0).contains(&f.area_m2)
        && f.rectangularity >= 0.38;
    // Cars and vans; above 2.5 m only a flat, boxy and long one (a truck, a bus).
    if vehicle_shape
        && f.roughness_m <= 0.3
        && (f.height_m <= 2.5
            || (f.height_m <= 4.5 && flat && f.rectangularity >= 0.7 && f.length_m >= 5.0))
    {
        return Class::Vehicle;
    }
    let elongated = f.width_m > 0.0 && f.length_m / f.width_m >= 2.5;
    if f.roughness_m < 0.08
        && elongated
        && f.length_m >= 15.0
        && f.width_m >= 4.0
        && f.height_m >= 2.0
        && f.area_m2 < 3000.0
        && !f.cut
    {
        return Class::Vessel;
    }
    if flat
        && f.rectangularity >= 0.7
        && f.length_m >= 5.0
        && f.width_m >= 2.0
        && f.height_m >= 2.0
        && f.area_m2 < 300.0
        && !f.cut
    {
        return Class::Container;
    }
    if f.roughness_m < 0.15 && (f.area_m2 >= 40.0 || (f.cut && f.area_m2 >= 20.0)) {
        return Class::Building;
    }
    if f.height_m >= 2.0 || f.roughness_m >= 0.15 {
        return Class::Tree;
    }
    Class::Terrain
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_area_rect_of_a_rotated_bar() {
        // A 3 px wide bar along the diagonal.
        let r = Region::from_fn(0, 0, 40, 40, |x, y| (x - y).abs() <= 1 && x < 30);
        let (l, s, ang, _, _) = min_area_rect(&r);
        assert!(
            (ang - 135.0).abs() < 1.0 || (ang - 45.0).abs() < 1.0,
            "{ang}"
        );
        assert!(l > 40.0 && s < 4.0, "{l} {s}");
        let b = Region::from_fn(5, 7, 10, 4, |_, _| true);
        let (l, s, ang, cx, cy) = min_area_rect(&b);
        assert_eq!((l, s), (10.0, 4.0));
        assert!(ang.abs() < 1e-9 || (ang - 180.0).abs() < 1e-9, "{ang}");
        assert_eq!((cx, cy), (10.0, 9.0));
    }

    #[test]
    fn class_names_parse_singular_and_plural() {
        assert_eq!(Class::parse("trees"), Some(Class::Tree));
        assert_eq!(Class::parse("Vehicle"), Some(Class::Vehicle));
        assert_eq!(Class::parse("boat"), None);
    }
}
