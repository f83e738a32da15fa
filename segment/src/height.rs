//! The model-free backend: raised objects above a terrain-following ground, each
//! classified and removed or kept.
//!
//! normalized height (nDSM) = height − ground, where the ground is the progressive
//! morphological filter's estimate (computed once per patch by the pipeline,
//! [`crate::ground::pmf_ground`]). Pixels more than `min_height` above the ground form
//! 8-connected components; each is split into objects at height steps and narrow necks
//! ([`crate::objects::split`]), each object cut at half its local height (the middle of
//! the drape ramp, where the true edge lies), measured and classified
//! ([`crate::objects::classify`]); a vehicle's footprint is then refitted down its drape
//! ramp ([`crate::footprint::fit_vehicles`]). Vehicles, containers and vessels are
//! removed by default; buildings, trees and terrain are kept (see docs/segment.md).

use crate::backend::{Backend, Detection, Found, PatchInput};
use crate::morph::run_components;
use crate::objects::{self, Class};
use crate::region::Region;
use deocclude::Result;

#[derive(Debug, Clone)]
pub struct HeightBackend {
    /// Metres above the ground estimate.
    pub min_height: f64,
    /// Footprint limits, square metres.
    pub min_area: f64,
    pub max_area: f64,
    /// Objects whose mean excess green `(2G − R − B)/(R + G + B)` exceeds this are trees.
    pub max_green: Option<f64>,
    /// Classes whose objects are removed (masked); the others are kept.
    pub remove: Vec<Class>,
}

impl HeightBackend {
    /// Radius of the local-maximum window of the half-height cut: about the width of a
    /// drape ramp (a mesh cell of ~0.2-0.3 m), at least 2 px.
    fn edge_px(&self, gsd: f64) -> i32 {
        ((0.3 / gsd).round() as i32).max(2)
    }
}

/// The footprint inside a raised component: pixels above half the *local* top (the
/// highest nDSM within `r` pixels). A mesh drapes an object with a ramp centred on its
/// true edge, so half the height of the nearest top marks the edge without bias, for the
/// low body of a car as for its cabin, for one container as for a stack. Interior holes
/// (the foot of a cabin on a car body) are filled.
fn half_height_footprint(comp: &Region, p: &PatchInput<'_>, r: i32) -> Region {
    let w = p.height.width as usize;
    // Local top: max filter over the component's box (outside = −inf).
    let (bw, bh) = (comp.w as usize, comp.h as usize);
    let mut v = vec![f32::NEG_INFINITY; bw * bh];
    for j in 0..bh {
        let y = comp.y0 as usize + j;
        let off = y * w + comp.x0 as usize;
        let (hr, gr) = (&p.height.data[off..off + bw], &p.ground.data[off..off + bw]);
        let bits = &comp.bits[j * bw..(j + 1) * bw];
        for (i, o) in v[j * bw..(j + 1) * bw].iter_mut().enumerate() {
            if bits[i] {
                *o = hr[i] - gr[i];
            }
        }
    }
    let mut top = v.clone();
    crate::morph::max_filter(&mut top, bw, bh, r as usize);
    let mut cut = Region::new(comp.x0, comp.y0, comp.w, comp.h);
    for (k, c) in cut.bits.iter_mut().enumerate() {
        *c = comp.bits[k] && v[k] > 0.5 * top[k];
    }
    // Fill holes: background of the box not reachable from the box border.
    let (bw, bh) = (cut.w as i32, cut.h as i32);
    let mut outside = vec![false; cut.bits.len()];
    let mut stack: Vec<(i32, i32)> = vec![];
    for i in 0..bw {
        stack.push((i, 0));
        stack.push((i, bh - 1));
    }
    for j in 0..bh {
        stack.push((0, j));
        stack.push((bw - 1, j));
    }
    while let Some((i, j)) = stack.pop() {
        if i < 0 || j < 0 || i >= bw || j >= bh {
            continue;
        }
        let k = (j * bw + i) as usize;
        if outside[k] || cut.bits[k] {
            continue;
        }
        outside[k] = true;
        stack.extend([(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)]);
    }
    for ((c, o), b) in cut.bits.iter_mut().zip(&outside).zip(&comp.bits) {
        if !*o && *b {
            *c = true;
        }
    }
    if cut.is_empty() {
        comp.clone()
    } else {
        cut.trimmed()
    }
}

impl HeightBackend {
    /// Every object of the patch, classified; `remove` by the class and the footprint
    /// limits.
    pub fn objects(&self, p: &PatchInput<'_>) -> Vec<Found> {
        let (w, h) = (p.height.width as usize, p.height.height as usize);
        let thr = self.min_height as f32;
        // Raised runs of every row, then their 8-connected components.
        let rows: Vec<Vec<(u32, u32)>> = p
            .height
            .data
            .chunks_exact(w.max(1))
            .zip(p.ground.data.chunks_exact(w.max(1)))
            .take(h)
            .map(|(hr, gr)| {
                let mut runs = vec![];
                let mut start: Option<u32> = None;
                for (x, (&z, &g)) in hr.iter().zip(gr).enumerate() {
                    match (z - g > thr, start) {
                        (true, None) => start = Some(x as u32),
                        (false, Some(a)) => {
                            runs.push((a, x as u32));
                            start = None;
                        }
                        _ => {}
                    }
                }
                if let Some(a) = start {
                    runs.push((a, w as u32));
                }
                runs
            })
            .collect();
        let px_area = p.gsd * p.gsd;
        let edge = self.edge_px(p.gsd);
        let mut out = vec![];
        // Vessels kept as roof wings by `stands_on_a_step`.
        let mut on_step: Vec<Region> = vec![];
        for comp in run_components(&rows) {
            if (comp.area as f64) * px_area < self.min_area {
                continue;
            }
            let comp = comp.region();
            let decide = |f: &objects::Features| {
                let class = objects::classify(f);
                match self.max_green {
                    Some(mg) if f.exg > mg && class.removed_by_default() => Class::Tree,
                    _ => class,
                }
            };
            let measure = |piece: &Region| {
                let region = half_height_footprint(piece, p, edge);
                let mut f = objects::features(&region, p);
                f.flush_m = objects::flush_m(piece, &comp, p);
                let class = decide(&f);
                (region, f, class)
            };
            let big = |r: &Region| (r.area() as f64) * px_area >= self.min_area;
            let mut pieces = vec![];
            // A plateau of the terrain (a pier) first: the component's pixels reached
            // over flat steps from where it is flush with the ground it leads onto. Found
            // per piece, it was lost wherever the split cut the pier across (at a level of
            // the normalised height, which climbs along a pier as the interpolated ground
            // under it falls towards the water).
            let flush = objects::flush_m(&comp, &comp, p);
            let plat = if flush >= objects::FLUSH_MIN_M {
                objects::plateau(&comp, p)
            } else {
                Region::empty()
            };
            if !big(&plat) {
                for piece in objects::split(&comp, p, edge) {
                    if big(&piece) {
                        pieces.push(measure(&piece));
                    }
                }
            } else {
                // What stands on the plateau or lies beside it with a step is measured
                // as objects of their own, one per connected part. Not split again at the
                // 2.6 m step: the boat moored at the generated pier is a 1.2 m deck round
                // a 2.6 m cabin, and split there the deck's ends, green and too thin for
                // a vehicle's rectangle, were kept as terrain beside the removed cabin.
                let rest = Region::from_fn(comp.x0, comp.y0, comp.w, comp.h, |x, y| {
                    comp.contains(x, y) && !plat.contains(x, y)
                });
                // Opened by 3 × 3 px: the plateau's side wall leaves a one-pixel strip
                // at its foot (the generated pier's east side, 0.5 m high along its whole
                // length), which joined the boat into a 10 × 5.6 m shape kept as a tree.
                let core = Region::from_fn(rest.x0, rest.y0, rest.w, rest.h, |x, y| {
                    (-1..=1).all(|dy| (-1..=1).all(|dx| rest.contains(x + dx, y + dy)))
                });
                let (pw, ph) = (p.height.width, p.height.height);
                let opened = core.dilate_square(1, pw, ph);
                let rest = Region::from_fn(rest.x0, rest.y0, rest.w, rest.h, |x, y| {
                    rest.contains(x, y) && opened.contains(x, y)
                })
                .trimmed();
                // Each part's footprint also floods its own flat top past the raised
                // pixels (never onto the plateau, at most 3 m): near the quay the ground
                // estimate, interpolated between the quay and the water, rises to the
                // boat's deck, and its stern (2 m of deck) read as ground.
                let pad = (3.0 / p.gsd).ceil() as i32;
                for sub in objects::components(&rest, &rest.bits) {
                    if !big(&sub) {
                        continue;
                    }
                    let (region, _, _) = measure(&sub);
                    let [x0, y0, x1, y1] = region.bbox().unwrap_or([0, 0, -1, -1]);
                    let top = objects::flood_flat(region.pixels().collect(), p, |x, y| {
                        !plat.contains(x, y)
                            && (x0 - pad..=x1 + pad).contains(&x)
                            && (y0 - pad..=y1 + pad).contains(&y)
                    });
                    let mut f = objects::features(&top, p);
                    f.flush_m = objects::flush_m(&sub, &comp, p);
                    let class = decide(&f);
                    pieces.push((top, f, class));
                }
                let mut fp = objects::features(&plat, p);
                fp.flush_m = flush;
                pieces.push((plat, fp, Class::Terrain));
            }
            // A flat block that is part of a raised complex with a building is a wing of
            // it, not a vessel or a container (those stand apart: water, aisles).
            if pieces.iter().any(|x| x.2 == Class::Building) {
                for x in &mut pieces {
                    if matches!(x.2, Class::Vessel | Class::Container) {
                        x.2 = Class::Building;
                    }
                }
            }
            for x in &mut pieces {
                if x.2 == Class::Vessel && stands_on_a_step(&x.0, x.1.height_m, p) {
                    x.2 = Class::Building;
                    on_step.push(x.0.clone());
                }
            }
            absorb_flat_slices(&mut pieces, p);
            crate::footprint::fit_vehicles(&mut pieces, p);
            for (region, f, class) in pieces {
                if region.is_empty() {
                    continue;
                }
                let remove = self.remove.contains(&class) && f.area_m2 <= self.max_area;
                out.push(Found {
                    det: Detection {
                        class: class.name().into(),
                        score: 1.0,
                        region,
                    },
                    features: Some(f),
                    remove,
                });
            }
        }
        vessel_pieces_stay_vessels(&mut out, &on_step, p, self);
        join_touching_vessels(&mut out, p);
        out
    }
}

/// A "roof wing" that touches a removed vessel is part of that vessel: a deck strip along
/// the quay, its own raised component with the quay beside it (the demo port's, 2.2 m
/// above a ground estimate that climbs onto the quay), passes the roof-wing test alone,
/// and kept it cut the hull's hole in two: the hull's height fill then ran the quay's
/// level out over the water (the demo's vessel height RMSE 0.34 → 1.25 m).
fn vessel_pieces_stay_vessels(
    out: &mut [Found],
    on_step: &[Region],
    p: &PatchInput<'_>,
    b: &HeightBackend,
) {
    if on_step.is_empty() {
        return;
    }
    let (w, h) = (p.height.width, p.height.height);
    let vessels: Vec<Region> = out
        .iter()
        .filter(|f| f.remove && f.det.class == Class::Vessel.name())
        .map(|f| f.det.region.dilate_square(1, w, h))
        .collect();
    for f in out.iter_mut() {
        if f.det.class == Class::Building.name()
            && on_step.contains(&f.det.region)
            && vessels.iter().any(|v| v.intersection(&f.det.region) > 0)
        {
            f.det.class = Class::Vessel.name().into();
            f.remove = b.remove.contains(&Class::Vessel)
                && f.features.as_ref().is_some_and(|x| x.area_m2 <= b.max_area);
        }
    }
}

/// Removed vessels that touch are one vessel: its pieces (hull, deck strip,
/// superstructure) split at height steps and ramps become one object, so the fill sees
/// one hole with the quay and the water round it, not a strip filled from the quay alone.
fn join_touching_vessels(out: &mut Vec<Found>, p: &PatchInput<'_>) {
    let (w, h) = (p.height.width, p.height.height);
    let is_vessel = |f: &Found| f.remove && f.det.class == Class::Vessel.name();
    let idx: Vec<usize> = (0..out.len()).filter(|&i| is_vessel(&out[i])).collect();
    if idx.len() < 2 {
        return;
    }
    // Union-find over the vessels, by 8-neighbour contact.
    let mut parent: Vec<usize> = (0..idx.len()).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let grown: Vec<Region> = idx
        .iter()
        .map(|&i| out[i].det.region.dilate_square(1, w, h))
        .collect();
    for (a, ga) in grown.iter().enumerate() {
        for b in a + 1..idx.len() {
            if ga.intersection(&out[idx[b]].det.region) > 0 {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                parent[ra] = rb;
            }
        }
    }
    let (mut gone, mut hosts) = (vec![], vec![]);
    for a in 0..idx.len() {
        let r = root(&mut parent, a);
        // Join into the group's largest member, kept in place.
        let group: Vec<usize> = (0..idx.len())
            .filter(|&k| root(&mut parent, k) == r)
            .collect();
        let host = *group
            .iter()
            .max_by_key(|&&k| out[idx[k]].det.region.area())
            .expect("non-empty");
        if host == a {
            continue;
        }
        let joined = out[idx[host]].det.region.union(&out[idx[a]].det.region);
        out[idx[host]].det.region = joined;
        hosts.push(idx[host]);
        gone.push(idx[a]);
    }
    // Only a vessel that took in another is measured again.
    hosts.sort_unstable();
    hosts.dedup();
    for &i in &hosts {
        out[i].features = Some(objects::features(&out[i].det.region, p));
    }
    gone.sort_unstable();
    for i in gone.into_iter().rev() {
        out.remove(i);
    }
}

/// Whether the ground beside an object steps by more than half the object's height (the
/// spread between the 10th and 90th percentiles of the ground estimate within
/// [`STEP_RING_M`] of its footprint). A vessel lies in water, beside at most a quay lower
/// than half its height (the generated ports: a 2.5 m quay, decks 4-9 m above the water);
/// a flat roof wing stands on its building's lower roof, which a terrain filter keeps as
/// ground: autzen-lot-north's 25 × 5.5 m wing, 6 m high, has a roof 4.5 m above the lot
/// on its west side and was removed as a vessel (3 % of the building area masked).
fn stands_on_a_step(r: &Region, height_m: f64, p: &PatchInput<'_>) -> bool {
    let (w, h) = (p.height.width, p.height.height);
    let ring_px = (STEP_RING_M / p.gsd).ceil().max(1.0) as u32;
    let ring = r.dilate_square(ring_px, w, h);
    let mut g: Vec<f32> = ring
        .pixels()
        .filter(|&(x, y)| !r.contains(x, y))
        .map(|(x, y)| p.ground.data[y as usize * w as usize + x as usize])
        .filter(|v| v.is_finite())
        .collect();
    if g.len() < 10 {
        return false;
    }
    g.sort_by(|a, b| a.total_cmp(b));
    let q = |f: usize| g[(g.len() - 1) * f / 100];
    (q(90) - q(10)) as f64 > 0.5 * height_m
}

/// How far beside an object [`stands_on_a_step`] looks at the ground, metres.
const STEP_RING_M: f64 = 2.0;

/// Largest flat slice that joins a removed neighbour, square metres: a vessel's
/// superstructure block split off at the 2.6 m step (13.7 m² on the demo port, kept as a
/// "tree" and left standing in the hull's hole) is one.
const SLICE_M2: f64 = 20.0;

/// A small, flat, steep-sided piece that the fallback rules kept (tree or terrain, not
/// green) and that touches a removed piece of the same raised component is a slice of it:
/// a single container standing right at the height-step level is cut into a core and a
/// remainder, and the remainder, 2.6 m high and 2 m², was kept as a "tree", leaving a wall
/// of container in every filled hole (tests/pipeline.rs: inpainted height RMSE 0.25 m).
/// Crowns are rough and green; a kerb or an island, low and wider than a ramp, stays
/// terrain.
fn absorb_flat_slices(pieces: &mut Vec<(Region, objects::Features, Class)>, p: &PatchInput<'_>) {
    // A sliver: a strip of a neighbour's drape ramp left over by the split, at most a
    // ramp wide or a thin outline (a removed object's foot along a quay: 11 × 0.1 m,
    // 0.65 m high, kept as terrain, stopped the containers' masks growing to the ground
    // and left a 0.6 m ridge in the cleaned tileset, tests/tiles.rs).
    let ramp_m = 2.0 * (0.3f64).max(2.0 * p.gsd);
    let is_slice = |f: &objects::Features, c: Class| {
        // A "tree" that is smooth and not green is no crown: a flat deck strip of a hull
        // whose border runs on flat into the hull (edge slope 0), kept as a tree beside
        // the removed vessel, left a hole round the superstructure on the quality port
        // (vessel height RMSE 2.0 m); it needs no steep sides to be a slice.
        let block = f.height_m >= 0.8 && (f.edge_slope >= 0.45 || c == Class::Tree);
        let sliver = f.width_m <= ramp_m || f.rectangularity < 0.3;
        matches!(c, Class::Tree | Class::Terrain)
            && f.flush_m < objects::FLUSH_MIN_M
            && f.roughness_m < 0.05
            && f.exg <= 0.08
            && (block || sliver)
            && f.area_m2 <= SLICE_M2
    };
    let (w, h) = (p.height.width, p.height.height);
    // Each slice joins the largest removed piece it touches (8-neighbours).
    let mut joins: Vec<(usize, usize)> = vec![];
    for (i, (r, f, c)) in pieces.iter().enumerate() {
        if !is_slice(f, *c) {
            continue;
        }
        let near = r.dilate_square(1, w, h);
        let host = (0..pieces.len())
            .filter(|&j| j != i && pieces[j].2.removed_by_default())
            .filter(|&j| near.intersection(&pieces[j].0) > 0)
            .max_by_key(|&j| pieces[j].0.area());
        if let Some(j) = host {
            joins.push((i, j));
        }
    }
    if joins.is_empty() {
        return;
    }
    let mut hosts: Vec<usize> = joins.iter().map(|x| x.1).collect();
    hosts.sort_unstable();
    hosts.dedup();
    for &j in &hosts {
        let mut joined = pieces[j].0.clone();
        for &(i, _) in joins.iter().filter(|x| x.1 == j) {
            joined = joined.union(&pieces[i].0);
        }
        let joined = joined.trimmed();
        pieces[j].1 = objects::features(&joined, p);
        pieces[j].0 = joined;
    }
    let mut gone: Vec<usize> = joins.iter().map(|x| x.0).collect();
    gone.sort_unstable();
    for i in gone.into_iter().rev() {
        pieces.remove(i);
    }
}

impl Backend for HeightBackend {
    fn name(&self) -> &'static str {
        "height"
    }

    fn detect(&self, p: &PatchInput<'_>) -> Result<Vec<Detection>> {
        Ok(self
            .objects(p)
            .into_iter()
            .filter(|f| f.remove)
            .map(|f| f.det)
            .collect())
    }

    fn find(&self, p: &PatchInput<'_>) -> Result<Vec<Found>> {
        Ok(self.objects(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::raster::HeightMap;
    use image::RgbImage;

    /// A 6 m high block, 24 × 8 px at 0.5 m, with ground `left` on its west side and
    /// `right` elsewhere.
    fn step_beside_block(left: f32, right: f32) -> bool {
        let (w, h) = (60u32, 30u32);
        let mut ground = HeightMap::new(w, h, right);
        for y in 0..h {
            for x in 0..20 {
                ground.set(x, y, left);
            }
        }
        let hm = ground.clone();
        let color = RgbImage::new(w, h);
        let p = PatchInput {
            id: "t",
            index: 0,
            gsd: 0.5,
            color: &color,
            height: &hm,
            ground: &ground,
        };
        let block = Region::from_fn(20, 11, 24, 8, |_, _| true);
        stands_on_a_step(&block, 6.0, &p)
    }

    #[test]
    fn a_roof_wing_stands_on_a_step_a_vessel_beside_a_quay_does_not() {
        // autzen-lot-north's wing: a lower roof 4.5 m above the lot on its west side.
        assert!(step_beside_block(6.0, 1.5));
        // A hull in the water (0 m) along a 2.5 m quay.
        assert!(!step_beside_block(2.5, 0.0));
        assert!(!step_beside_block(0.0, 0.0));
    }
}

#[cfg(test)]
mod pier_tests {
    use super::*;
    use crate::ground::{PmfParams, pmf_ground};
    use deocclude::raster::HeightMap;
    use image::RgbImage;

    /// 10 cm pixels, 300 × 240 px: a quay (2.5 m) across the north, water (0 m) south of
    /// it; a 3.5 × 12 m pier at 1.9 m off the quay (the generated port's); a boat moored
    /// along it (deck 1.2 m, cabin 2.6 m); a 4.5 × 1.8 m car (1.5 m) on the quay. The
    /// pier is kept as terrain, the boat and the car are removed.
    #[test]
    fn a_pier_off_its_quay_is_kept_the_boat_at_it_and_a_car_are_removed() {
        let (w, h) = (300u32, 240u32);
        let mut hm = HeightMap::new(w, h, 0.0);
        for y in 0..h as i32 {
            for x in 0..w as i32 {
                let quay = y < 60;
                let pier = (100..135).contains(&x) && (60..180).contains(&y);
                let boat = (135..161).contains(&x) && (80..155).contains(&y);
                let cabin = (138..158).contains(&x) && (100..124).contains(&y);
                let car = (40..85).contains(&x) && (20..38).contains(&y);
                let z = if car {
                    4.0
                } else if quay {
                    2.5
                } else if cabin {
                    2.6
                } else if pier {
                    1.9
                } else if boat {
                    1.2
                } else {
                    0.0
                };
                hm.set(x as u32, y as u32, z);
            }
        }
        let (ground, _) = pmf_ground(&hm, 0.1, &PmfParams::default());
        let color = RgbImage::from_pixel(w, h, image::Rgb([120, 110, 100]));
        let p = PatchInput {
            id: "t",
            index: 0,
            gsd: 0.1,
            color: &color,
            height: &hm,
            ground: &ground,
        };
        let b = HeightBackend {
            min_height: 0.5,
            min_area: 1.0,
            max_area: 3000.0,
            max_green: None,
            remove: Class::ALL
                .into_iter()
                .filter(|c| c.removed_by_default())
                .collect(),
        };
        let found = b.objects(&p);
        let at = |x: i32, y: i32| {
            found
                .iter()
                .find(|f| f.det.region.contains(x, y))
                .map(|f| (f.det.class.clone(), f.remove))
        };
        // The pier's far end and middle: kept terrain.
        for (x, y) in [(117, 170), (117, 100)] {
            assert_eq!(
                at(x, y),
                Some(("terrain".into(), false)),
                "pier at ({x}, {y})"
            );
        }
        // The boat's cabin, its bow and its stern (near the quay): removed.
        for (x, y) in [(148, 112), (148, 145), (148, 85)] {
            assert!(
                matches!(at(x, y), Some((_, true))),
                "boat at ({x}, {y}): {:?}",
                at(x, y)
            );
        }
        assert_eq!(at(62, 29), Some(("vehicle".into(), true)));
        let pier = found
            .iter()
            .find(|f| f.det.region.contains(117, 170))
            .unwrap();
        let fp = pier.features.unwrap();
        assert!(fp.flush_m >= objects::FLUSH_MIN_M, "{fp:?}");
        // The pier's plateau stops at the boat: none of the boat's deck is kept.
        assert!(!pier.det.region.contains(150, 90) && !pier.det.region.contains(150, 150));
    }
}
