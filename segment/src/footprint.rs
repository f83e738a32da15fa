//! Vehicle footprints that reach down the drape ramp instead of stopping at half height.
//!
//! A mesh that keeps every second DSM cell drapes a car with a tent: at 0.46 m cells the
//! half-height cut of a 1.8 × 4.5 m car keeps about 3.7 × 1.8 m (autzen-lot-north, the
//! objects matched to the hand labels: median length 3.68 m against 4.57 m labelled,
//! widths alike). The cut is taken against the local top, the cabin, so the lower bonnet
//! and boot fall below it; a lower cut over the whole component lets neighbours join. So
//! every object of a raised component floods its own ramp at once, highest pixels first
//! and only downhill (a watershed from the objects' half-height footprints: neighbours
//! split where their floods meet), down to [`RAMP_CUT`] of its own height and at most
//! [`REACH_M`] past its footprint. A vehicle's footprint becomes the rectangle as long as its ramp (its
//! minimum-area rectangle's length, direction and centre) and as wide as its half-height
//! footprint (the ramp adds a cell on either side across a car, where the half-height
//! width already matched the labels), less what another object owns.
//!
//! Tried and not kept (docs/segment.md): the ramp's own rectangle (the width then
//! exceeds the car's: recall 0.405), and the area from the ramp's volume over its height
//! (the hat-function interpolant keeps a sampled box's volume, but the rendered tents
//! are lower: 3.5 m² for 8 m² cars, recall 0.25).

use crate::backend::PatchInput;
use crate::objects::{self, Class, Features};
use crate::region::Region;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// How far down its own height (95th percentile) an object's ramp is followed.
pub const RAMP_CUT: f32 = 0.25;
/// How far past its half-height footprint an object's ramp may reach, metres: a car's
/// bonnet or boot below the cut (about two 0.91 m mesh cells).
pub const REACH_M: f64 = 2.0;

/// How much a flood step may rise, metres (render and lidar noise): a ramp runs
/// downhill, and a flood that may climb crosses the dip between two cars into the
/// neighbour's unclaimed ramp (autzen-lot-north: recall 0.431 downhill-only, 0.414 not).
pub const RISE_M: f32 = 0.05;

/// How much longer than its half-height footprint a vehicle's ramp must be before the
/// footprint is refitted, metres: about a bonnet's or a boot's length missed.
pub const MIN_GAIN_M: f64 = 0.5;

/// A flood front pixel: its normalised height, index in the box, steps from its seed.
#[derive(PartialEq)]
struct Front {
    z: f32,
    k: usize,
    d: u16,
}

impl Eq for Front {}

impl PartialOrd for Front {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl Ord for Front {
    fn cmp(&self, o: &Self) -> Ordering {
        // Highest first; ties by index so the flood order is deterministic.
        self.z.total_cmp(&o.z).then_with(|| o.k.cmp(&self.k))
    }
}

/// Refits the footprint of every vehicle among `pieces` (the objects of one raised
/// component) and re-measures it; classes stay as they are.
pub fn fit_vehicles(pieces: &mut [(Region, Features, Class)], p: &PatchInput<'_>) {
    if !pieces.iter().any(|x| x.2 == Class::Vehicle) {
        return;
    }
    let (pw, ph) = (p.height.width as i32, p.height.height as i32);
    let reach = (REACH_M / p.gsd).ceil().max(2.0) as i32;
    let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
    for [a, b, c, d] in pieces.iter().filter_map(|x| x.0.bbox()) {
        x0 = x0.min(a);
        y0 = y0.min(b);
        x1 = x1.max(c);
        y1 = y1.max(d);
    }
    if x0 > x1 {
        return;
    }
    let (x0, y0) = ((x0 - reach).max(0), (y0 - reach).max(0));
    let (x1, y1) = ((x1 + reach).min(pw - 1), (y1 + reach).min(ph - 1));
    let (bw, bh) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let nd: Vec<f32> = (0..bw * bh)
        .map(|k| {
            let i = (y0 as usize + k / bw) * pw as usize + x0 as usize + k % bw;
            let v = p.height.data[i] - p.ground.data[i];
            if v.is_nan() { 0.0 } else { v }
        })
        .collect();
    // The flood: every object from its whole half-height footprint.
    let mut lab = vec![u32::MAX; bw * bh];
    let mut heap = BinaryHeap::new();
    for (i, (r, _, _)) in pieces.iter().enumerate() {
        for (x, y) in r.pixels() {
            let k = (y - y0) as usize * bw + (x - x0) as usize;
            if lab[k] == u32::MAX {
                lab[k] = i as u32;
                heap.push(Front { z: nd[k], k, d: 0 });
            }
        }
    }
    let cut: Vec<f32> = pieces
        .iter()
        .map(|x| RAMP_CUT * x.1.height_m as f32)
        .collect();
    while let Some(Front { z, k, d }) = heap.pop() {
        if d as i32 >= reach {
            continue;
        }
        let o = lab[k];
        let (x, y) = ((k % bw) as i32, (k / bw) as i32);
        for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= bw as i32 || ny >= bh as i32 {
                continue;
            }
            let j = ny as usize * bw + nx as usize;
            if lab[j] == u32::MAX && nd[j] > cut[o as usize] && nd[j] <= z + RISE_M {
                lab[j] = o;
                heap.push(Front {
                    z: nd[j],
                    k: j,
                    d: d + 1,
                });
            }
        }
    }
    for (i, piece) in pieces.iter_mut().enumerate() {
        if piece.2 != Class::Vehicle {
            continue;
        }
        let me = i as u32;
        let ramp = Region::from_fn(x0, y0, bw as u32, bh as u32, |x, y| {
            lab[(y - y0) as usize * bw + (x - x0) as usize] == me
        })
        .trimmed();
        if ramp.is_empty() {
            continue;
        }
        let (l, _, ang, cx, cy) = objects::min_area_rect(&ramp);
        // Only where the cut missed a part of the car: a well-resolved car's ramp is a
        // cell or two longer than its half-height footprint, and its own outline is the
        // better footprint (the quality port at 10 cm: vehicle edge F1 0.47 with it,
        // 0.38 with every car refitted).
        if (l * p.gsd - piece.1.length_m) < MIN_GAIN_M {
            continue;
        }
        let (hl, hs) = (0.5 * l, 0.5 * piece.1.width_m / p.gsd);
        let a = ang.to_radians();
        // The long side's direction in image axes (y down: counter-clockwise is −y).
        let (ux, uy) = (a.cos(), -a.sin());
        let ext = hl.max(hs).ceil() as i32 + 1;
        let (ix, iy) = (cx.floor() as i32, cy.floor() as i32);
        let side = 2 * ext as u32 + 1;
        let rect = Region::from_fn(ix - ext, iy - ext, side, side, |x, y| {
            if x < 0 || y < 0 || x >= pw || y >= ph {
                return false;
            }
            let (i2, j2) = (x - x0, y - y0);
            if i2 >= 0 && j2 >= 0 && (i2 as usize) < bw && (j2 as usize) < bh {
                let o = lab[j2 as usize * bw + i2 as usize];
                if o != u32::MAX && o != me {
                    return false;
                }
            }
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            (dx * ux + dy * uy).abs() <= hl && (-dx * uy + dy * ux).abs() <= hs
        })
        .trimmed();
        if rect.is_empty() {
            continue;
        }
        piece.1 = objects::features(&rect, p);
        piece.0 = rect;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::raster::HeightMap;
    use image::RgbImage;

    /// A car at 0.46 m cells whose bonnet and boot (0.6 m) lie below half its cabin
    /// (1.5 m): the half-height cut keeps the cabin, 5 of its 11 rows; the fit gives the
    /// whole car back, as wide as the cabin, and stops at the car beside it.
    #[test]
    fn a_car_gets_its_bonnet_and_boot_back() {
        let (w, h, gsd) = (40u32, 30u32, 0.46);
        let mut hm = HeightMap::new(w, h, 0.0);
        for y in 10..21 {
            for x in 10..14 {
                hm.set(x, y, if (13..18).contains(&y) { 1.5 } else { 0.6 });
            }
            // A neighbour one pixel away, all cabin.
            for x in 15..19 {
                hm.set(x, y, 1.5);
            }
        }
        let ground = HeightMap::new(w, h, 0.0);
        let color = RgbImage::new(w, h);
        let p = PatchInput {
            id: "t",
            index: 0,
            gsd,
            color: &color,
            height: &hm,
            ground: &ground,
        };
        let cabin = Region::from_fn(10, 13, 4, 5, |_, _| true);
        let other = Region::from_fn(15, 10, 4, 11, |_, _| true);
        let mut pieces: Vec<(Region, Features, Class)> = [cabin, other]
            .into_iter()
            .map(|r| {
                let f = objects::features(&r, &p);
                (r, f, Class::Vehicle)
            })
            .collect();
        assert!((pieces[0].1.length_m - 5.0 * gsd).abs() < 1e-9);
        fit_vehicles(&mut pieces, &p);
        let (r, f, _) = &pieces[0];
        assert_eq!(r.bbox(), Some([10, 10, 14, 21]), "{r:?}");
        assert_eq!(r.area(), 44);
        assert!((f.length_m - 11.0 * gsd).abs() < 1e-9, "{}", f.length_m);
        assert!((f.width_m - 4.0 * gsd).abs() < 1e-9, "{}", f.width_m);
        // The neighbour was whole already (its ramp is no longer): left as it was.
        assert_eq!(pieces[1].0.area(), 44);
    }
}
