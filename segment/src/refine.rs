//! Mask refinement after any backend: grow to ground, shadow extension, dilation.
//!
//! **Grow to ground.** A photogrammetry mesh drapes every occluder with a slope about one
//! mesh cell wide; a mask tight to the footprint leaves that ramp on the hole border and
//! every filler then interpolates from it. The mask is grown (8-connected region growing)
//! over every neighbouring pixel that still stands more than `tol` above the ground
//! estimate, at most `max_px` pixels beyond the original mask, so its outer border lies on
//! the ground.
//!
//! **Shadows.** A cast shadow is a dark region attached to the object on the side away
//! from the sun, at most `h / tan(elevation)` long. The sun, when not given, is the one
//! whose shadows cast from the heights best match the dark ground ([`crate::sun`]). Each
//! mask is then extended over the dark pixels attached to it inside its swept shadow
//! volume ([`extend_shadow`]): the part of the ground that a sun ray grazing one of its
//! columns' tops still reaches, where the search may step over lit strips up to 0.25 m
//! wide (painted lines stay brighter than the threshold even in shadow).

use crate::region::Region;
use deocclude::raster::HeightMap;
use image::RgbImage;
use std::collections::VecDeque;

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

#[inline]
fn ndsm(height: &HeightMap, ground: &HeightMap, x: i32, y: i32) -> f32 {
    let i = y as usize * height.width as usize + x as usize;
    height.data[i] - ground.data[i]
}

/// Grows `r` over connected pixels more than `tol` metres above the ground, at most
/// `max_px` pixels (Chebyshev) beyond the original mask, never into `blocked` pixels
/// (row-major over the patch: the kept objects, a building wall beside a car).
pub fn grow_to_ground(
    r: &Region,
    height: &HeightMap,
    ground: &HeightMap,
    tol: f32,
    max_px: u32,
    blocked: Option<&[bool]>,
) -> Region {
    if max_px == 0 {
        return r.clone();
    }
    let (w, h) = (height.width, height.height);
    let mut out = r.padded(max_px, w, h);
    let mut dist: Vec<u32> = out
        .bits
        .iter()
        .map(|&b| if b { 0 } else { u32::MAX })
        .collect();
    let mut q: VecDeque<(i32, i32)> = out.pixels().collect();
    while let Some((x, y)) = q.pop_front() {
        let d = dist[((y - out.y0) as u32 * out.w + (x - out.x0) as u32) as usize];
        if d >= max_px {
            continue;
        }
        for (dx, dy) in N8 {
            let (nx, ny) = (x + dx, y + dy);
            if nx < out.x0
                || ny < out.y0
                || nx >= out.x0 + out.w as i32
                || ny >= out.y0 + out.h as i32
            {
                continue;
            }
            let k = ((ny - out.y0) as u32 * out.w + (nx - out.x0) as u32) as usize;
            if dist[k] != u32::MAX {
                continue;
            }
            let v = ndsm(height, ground, nx, ny);
            if blocked.is_some_and(|b| b[ny as usize * w as usize + nx as usize]) {
                continue;
            }
            if v > tol {
                dist[k] = d + 1;
                out.bits[k] = true;
                q.push_back((nx, ny));
            }
        }
    }
    out.trimmed()
}

/// Height of an object above the ground: the 98th percentile of the nDSM over its mask
/// (robust to a few spikes), 0 when unknown.
pub fn object_height(r: &Region, height: &HeightMap, ground: &HeightMap) -> f32 {
    let mut v: Vec<f32> = r
        .pixels()
        .map(|(x, y)| ndsm(height, ground, x, y))
        .filter(|v| v.is_finite())
        .collect();
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * 0.98).round() as usize;
    let (_, kth, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    kth.max(0.0)
}

/// Rec. 601 luma of a colour patch, one f32 per pixel.
pub fn luminance(img: &RgbImage) -> Vec<f32> {
    img.pixels()
        .map(|p| 0.299 * p.0[0] as f32 + 0.587 * p.0[1] as f32 + 0.114 * p.0[2] as f32)
        .collect()
}

/// Parameters of the shadow search.
#[derive(Debug, Clone, Copy)]
pub struct ShadowParams {
    /// A pixel is dark if its luma is below `dark` × the reference ground luma around the
    /// object (the 75th percentile of the ground ring, robust to the shadow itself).
    pub dark: f32,
    /// Lowest sun elevation considered while searching (degrees): bounds the search box.
    pub min_elevation_deg: f64,
    /// Longest shadow searched, metres.
    pub max_length_m: f64,
    /// nDSM tolerance that separates ground from raised pixels.
    pub tol: f32,
}

/// Scene context of one patch the shadow functions read.
#[derive(Debug)]
pub struct ShadowCtx<'a> {
    pub lum: &'a [f32],
    pub height: &'a HeightMap,
    pub ground: &'a HeightMap,
    /// Pixels belonging to any detection of the patch: never shadow, never reference.
    pub objects: &'a [bool],
    pub gsd: f64,
}

impl ShadowCtx<'_> {
    fn w(&self) -> u32 {
        self.height.width
    }
    fn h(&self) -> u32 {
        self.height.height
    }
    fn idx(&self, x: i32, y: i32) -> usize {
        y as usize * self.w() as usize + x as usize
    }
    fn is_ground(&self, x: i32, y: i32, tol: f32) -> bool {
        let v = ndsm(self.height, self.ground, x, y);
        !self.objects[self.idx(x, y)] && (v <= tol || v.is_nan())
    }
}

/// Reference luma: the 80th percentile of the ground pixels in `search` outside `r`.
fn reference_luma(r: &Region, search: &Region, ctx: &ShadowCtx<'_>, tol: f32) -> Option<f32> {
    let mut v = vec![];
    for j in 0..search.h as i32 {
        for i in 0..search.w as i32 {
            let (x, y) = (search.x0 + i, search.y0 + j);
            if !r.contains(x, y) && ctx.is_ground(x, y, tol) {
                v.push(ctx.lum[ctx.idx(x, y)]);
            }
        }
    }
    if v.len() < 16 {
        return None;
    }
    // Around dense objects most of the ground is in shadow: the unshadowed level is a
    // high percentile, not the median.
    let k = (v.len() - 1) * 4 / 5;
    let (_, kth, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    Some(*kth)
}

/// Widest lit strip inside a cast shadow that is still taken as part of it, metres.
const SHADOW_GAP_M: f64 = 0.25;

/// Dark ground pixels inside `swept` reachable from `r` through 8-neighbours, where up to
/// `gap` consecutive steps may cross pixels that are not dark (but still inside `swept`
/// and on no detected object); only the dark ground pixels are returned.
fn attached_dark_bridged(
    r: &Region,
    search: &Region,
    ctx: &ShadowCtx<'_>,
    thr: f32,
    tol: f32,
    swept: &Region,
    gap: i32,
) -> Region {
    let mut out = Region::new(search.x0, search.y0, search.w, search.h);
    // Most bridge steps left on arrival at each pixel of the search box (-1 = not reached).
    let mut best = vec![-1i32; search.w as usize * search.h as usize];
    let at =
        |x: i32, y: i32| (y - search.y0) as usize * search.w as usize + (x - search.x0) as usize;
    let mut q: VecDeque<(i32, i32, i32)> = r.pixels().map(|(x, y)| (x, y, gap)).collect();
    let (bx0, by0) = (search.x0, search.y0);
    let (bx1, by1) = (bx0 + search.w as i32, by0 + search.h as i32);
    while let Some((x, y, g)) = q.pop_front() {
        for (dx, dy) in N8 {
            let (nx, ny) = (x + dx, y + dy);
            if nx < bx0 || ny < by0 || nx >= bx1 || ny >= by1 {
                continue;
            }
            if r.contains(nx, ny) || !swept.contains(nx, ny) || ctx.objects[ctx.idx(nx, ny)] {
                continue;
            }
            let dark = ctx.lum[ctx.idx(nx, ny)] < thr && ctx.is_ground(nx, ny, tol);
            let ng = if dark { gap } else { g - 1 };
            if ng < 0 || ng <= best[at(nx, ny)] {
                continue;
            }
            best[at(nx, ny)] = ng;
            if dark {
                out.set(nx, ny, true);
            }
            q.push_back((nx, ny, ng));
        }
    }
    out
}

/// Adds to `sh` the pixels of `swept` (off `r` and every detected object) that have shadow
/// on both sides within `gap` pixels along its row or column: the shadowed parts of lit
/// strips that [`attached_dark_bridged`] stepped over. (Diagonals too added false area on
/// the test port for no coverage.)
fn close_strips(sh: &mut Region, r: &Region, swept: &Region, ctx: &ShadowCtx<'_>, gap: i32) {
    let mut add = vec![];
    for (x, y) in swept.pixels() {
        if sh.contains(x, y) || r.contains(x, y) || ctx.objects[ctx.idx(x, y)] {
            continue;
        }
        let side = |dx: i32, dy: i32| (1..=gap).any(|k| sh.contains(x + k * dx, y + k * dy));
        if [(1, 0), (0, 1)]
            .iter()
            .any(|&(dx, dy)| side(dx, dy) && side(-dx, -dy))
        {
            add.push((x, y));
        }
    }
    for (x, y) in add {
        sh.set(x, y, true);
    }
}

/// Sun position: azimuth clockwise from north and elevation above the horizon, degrees.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Sun {
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
}

impl Sun {
    /// Unit direction in which shadows fall, in pixel axes (x east, y south).
    pub fn shadow_dir(&self) -> (f64, f64) {
        let a = self.azimuth_deg.to_radians();
        (-a.sin(), a.cos())
    }

    /// Parses `AZ,EL` in degrees.
    pub fn parse(s: &str) -> Result<Sun, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("--sun {s:?}: expected AZ,EL in degrees"))?;
        if v.len() != 2 || !v.iter().all(|x| x.is_finite()) {
            return Err(format!("--sun {s:?}: expected AZ,EL in degrees"));
        }
        if !(v[1] > 0.0 && v[1] < 90.0) {
            return Err(format!("--sun {s:?}: elevation must be in (0, 90) degrees"));
        }
        Ok(Sun {
            azimuth_deg: v[0].rem_euclid(360.0),
            elevation_deg: v[1],
        })
    }
}

/// The shadow of one object: dark ground pixels attached to its grown mask `r` inside the
/// volume its columns sweep along the shadow direction (each `z / tan(elevation)` long
/// +5 %, +1 px), plus the dark part of the grown rim outside the detected `core`.
pub fn extend_shadow(
    r: &Region,
    core: &Region,
    obj_height: f32,
    sun: &Sun,
    ctx: &ShadowCtx<'_>,
    p: &ShadowParams,
) -> Region {
    if obj_height <= p.tol || r.is_empty() {
        return Region::empty();
    }
    let len_m = (obj_height as f64 / sun.elevation_deg.to_radians().tan()).min(p.max_length_m);
    let len = len_m / ctx.gsd * 1.1 + 2.0;
    let pad = len.ceil() as u32 + 1;
    let search = r.padded(pad, ctx.w(), ctx.h());
    let Some(refl) = reference_luma(r, &search, ctx, p.tol) else {
        return Region::empty();
    };
    // The swept volume: every mask pixel casts its own column's shadow, as long as its
    // height above the ground / tan(elevation) (+5 % for the uncertainty of an estimated elevation (±1.5° at 35°), +1 px), so a low hull and a tall
    // superstructure of one vessel each get their own reach.
    let (sx, sy) = sun.shadow_dir();
    let tan = sun.elevation_deg.to_radians().tan();
    let mut swept = Region::new(search.x0, search.y0, search.w, search.h);
    let w = ctx.w() as usize;
    for (x, y) in core.pixels() {
        let i = y as usize * w + x as usize;
        let z = (ctx.height.data[i] - ctx.ground.data[i]) as f64;
        if z.is_nan() || z <= p.tol as f64 {
            continue;
        }
        let reach = (z / tan).min(p.max_length_m) / ctx.gsd * 1.05 + 1.0;
        let steps = (reach * 2.0).ceil() as i32;
        let top = ctx.height.data[i] as f64;
        for k in 1..=steps {
            let t = k as f64 * 0.5;
            let px = (x as f64 + sx * t).round() as i32;
            let py = (y as f64 + sy * t).round() as i32;
            if px < swept.x0
                || py < swept.y0
                || px >= swept.x0 + swept.w as i32
                || py >= swept.y0 + swept.h as i32
            {
                break;
            }
            // The sun ray grazing this column's top is `t · gsd · tan` lower here; a
            // surface above it is lit by it. A vessel measured from the water casts a
            // shorter shadow on a quay 2 m up than `z / tan`: without this test its sweep
            // ran across the road behind the quay, whose dark asphalt then read as shadow.
            let ray = top - (t - 1.0).max(0.0) * ctx.gsd * tan / 1.05;
            let s = ctx.height.data[py as usize * w + px as usize];
            if s.is_finite() && s as f64 > ray + p.tol as f64 {
                continue;
            }
            if !core.contains(px, py) {
                swept.set(px, py, true);
            }
        }
    }
    // Lit strips narrower than `gap` (a painted line, a kerb's bright edge) cross many
    // shadows and stay above the darkness threshold even when shadowed: the search steps
    // over them, and they are closed afterwards. Without this the shadow ended at the
    // first parking line, and an inpainter then copied the rest into every hole.
    let gap = ((SHADOW_GAP_M / ctx.gsd).round() as i32).max(1);
    let mut sh = attached_dark_bridged(r, &search, ctx, p.dark * refl, p.tol, &swept, gap);
    close_strips(&mut sh, r, &swept, ctx, gap);
    // The grown rim (drape ramp) is not ground, but its shadowed part belongs to the shadow
    // layer too: dark rim pixels inside the sweep.
    for (x, y) in r.pixels() {
        if !core.contains(x, y) && swept.contains(x, y) && ctx.lum[ctx.idx(x, y)] < p.dark * refl {
            sh.set(x, y, true);
        }
    }
    // Close pin-holes left by bright texture speckles inside the shadow.
    for _ in 0..2 {
        let mut add = vec![];
        for (x, y) in swept.pixels() {
            if sh.contains(x, y) || r.contains(x, y) || ctx.objects[ctx.idx(x, y)] {
                continue;
            }
            let n = N8
                .iter()
                .filter(|(dx, dy)| sh.contains(x + dx, y + dy) || r.contains(x + dx, y + dy))
                .count();
            if n >= 5 {
                add.push((x, y));
            }
        }
        for (x, y) in add {
            sh.set(x, y, true);
        }
    }
    sh.trimmed()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn azimuth_of_shadow(d: (f64, f64)) -> f64 {
        // Shadow (dx, dy) in pixel axes; the sun lies opposite: east = −dx, north = +dy.
        (-d.0).atan2(d.1).to_degrees().rem_euclid(360.0)
    }

    #[test]
    fn sun_direction_conventions() {
        // Sun in the south casts shadows north (up in the image, −y).
        let s = Sun {
            azimuth_deg: 180.0,
            elevation_deg: 45.0,
        };
        let (dx, dy) = s.shadow_dir();
        assert!(dx.abs() < 1e-12 && (dy + 1.0).abs() < 1e-12);
        for az in [0.0, 37.0, 135.0, 290.0] {
            let s = Sun {
                azimuth_deg: az,
                elevation_deg: 30.0,
            };
            assert!((azimuth_of_shadow(s.shadow_dir()) - az).abs() < 1e-9);
        }
        assert!(Sun::parse("120,40").is_ok());
        assert!(Sun::parse("120").is_err());
        assert!(Sun::parse("120,95").is_err());
    }

    #[test]
    fn grow_reaches_the_ground() {
        // A 10×10 box of height 2 with a 3 px ramp around it on flat ground.
        let n = 40u32;
        let mut hm = HeightMap::new(n, n, 0.0);
        for y in 0..n as i32 {
            for x in 0..n as i32 {
                let d = (15 - x).max(x - 24).max(15 - y).max(y - 24).max(0);
                hm.set(x as u32, y as u32, (2.0 - d as f32 * 0.6).max(0.0));
            }
        }
        let ground = HeightMap::new(n, n, 0.0);
        let core = Region::from_fn(15, 15, 10, 10, |_, _| true);
        let g = grow_to_ground(&core, &hm, &ground, 0.05, 10, None);
        assert_eq!(g.bbox(), Some([12, 12, 28, 28]));
        let capped = grow_to_ground(&core, &hm, &ground, 0.05, 1, None);
        assert_eq!(capped.bbox(), Some([14, 14, 26, 26]));
        assert!((object_height(&core, &hm, &ground) - 2.0).abs() < 1e-6);
    }
}
