//! Merging detections of overlapping patches in world space.
//!
//! Every detection lives in the pixels of the patch that found it; patches share one
//! global lattice, so a detection moves to another patch by a pure pixel offset. Detections
//! of different patches that cover the same object (intersection ≥ half of the smaller
//! one) are grouped. Each group is decided by the overlap rule of the contract
//! ([`deocclude::mosaic::locate`]): the patch that owns the centre of the group's largest
//! member — where the object lies farthest from a patch border — supplies the object's
//! mask; when that patch did not see it, the group is dropped as a border artefact (an
//! object cut by one patch's edge is central, and whole, in a neighbour that owns it).
//! The object's mask is the union of all its views (an object longer than a patch is
//! only ever seen in pieces), painted into every
//! patch it overlaps, so a car cut by one patch's edge is the same whole mask, with the
//! same id, in every patch that sees it.

use crate::region::Region;
use deocclude::grid::Grid;
use deocclude::labels::UnionFind;
use deocclude::mosaic;

/// A refined detection of one patch, ready to merge.
#[derive(Debug, Clone)]
pub struct Refined {
    pub class: String,
    pub score: f32,
    /// Final object mask (grown, dilated), patch pixels.
    pub mask: Region,
    /// Shadow extension alone (not dilated), patch pixels; may be empty.
    pub shadow: Region,
    /// The grown footprint, dilated like the mask, patch pixels: the part of the mask that
    /// gets new geometry (the rest of the mask is colour-only, the shadow layer).
    pub footprint: Region,
    /// Object height above the ground estimate, metres.
    pub height_m: f32,
    /// Measured features (backend height).
    pub features: Option<crate::objects::Features>,
    /// False for kept objects (listed, never masked).
    pub remove: bool,
}

/// One merged object, in global pixels.
#[derive(Debug, Clone)]
pub struct Object {
    /// 1-based id, the same in every patch.
    pub id: u32,
    pub class: String,
    pub score: f32,
    pub height_m: f32,
    /// Patch index whose detection was chosen.
    pub source: usize,
    pub mask: Region,
    pub shadow: Region,
    /// Dilated footprint (see [`Refined::footprint`]), global pixels.
    pub footprint: Region,
    /// Number of detections (over all patches) merged into this object.
    pub members: usize,
    pub features: Option<crate::objects::Features>,
    pub remove: bool,
}

/// Merges the detections of all patches (`per_patch[i]` = patch index `i`, row-major).
pub fn merge(grid: &Grid, per_patch: &[Vec<Refined>]) -> Vec<Object> {
    // Flatten into global coordinates.
    struct Item<'a> {
        patch: usize,
        det: &'a Refined,
        mask: Region,
        bbox: [i32; 4],
        area: usize,
    }
    let mut items: Vec<Item<'_>> = vec![];
    for (pi, dets) in per_patch.iter().enumerate() {
        let (row, col) = (pi as u32 / grid.cols, pi as u32 % grid.cols);
        let (ox, oy) = grid.patch_origin_px(row, col);
        for d in dets {
            let mask = d.mask.shifted(ox as i32, oy as i32);
            let Some(bbox) = mask.bbox() else { continue };
            let area = mask.area();
            items.push(Item {
                patch: pi,
                det: d,
                mask,
                bbox,
                area,
            });
        }
    }
    // Group by overlap; sort by x0 so only boxes whose x-ranges overlap are compared.
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by_key(|&i| items[i].bbox[0]);
    let mut uf = UnionFind::new(items.len());
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if items[j].bbox[0] >= items[i].bbox[2] {
                break;
            }
            let (a, b) = (&items[i], &items[j]);
            if a.patch == b.patch
                || a.det.remove != b.det.remove
                || b.bbox[1] >= a.bbox[3]
                || a.bbox[1] >= b.bbox[3]
            {
                continue;
            }
            let inter = a.mask.intersection(&b.mask);
            if inter * 2 >= a.area.min(b.area) && inter > 0 {
                uf.union(i as u32, j as u32);
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for i in 0..items.len() {
        let r = uf.find(i as u32) as usize;
        groups.entry(r).or_default().push(i);
    }
    let mut out = vec![];
    for (_, members) in groups {
        let largest = *members
            .iter()
            .max_by_key(|&&i| (items[i].area, std::cmp::Reverse(i)))
            .expect("groups are non-empty");
        let (cx, cy) = items[largest].mask.centroid().expect("non-empty mask");
        let owner = mosaic::locate(grid, cx.round() as i64, cy.round() as i64).map(|o| o.0);
        // The owner patch decides: if it saw nothing there, the detections of other
        // patches are border artefacts (a plateau cut by their edge looks raised, a model
        // sees half an object) and the group is dropped.
        let chosen: Vec<usize> = match owner {
            Some(o) => members
                .iter()
                .copied()
                .filter(|&i| items[i].patch == o)
                .collect(),
            None => vec![largest],
        };
        if chosen.is_empty() {
            continue;
        }
        // The object is the union of all views of it: an object longer than a patch (a
        // vessel) is only seen in pieces, each cut by some patch edge.
        let mut chosen = chosen;
        for &i in &members {
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
        let first = &items[chosen[0]];
        let (row, col) = (
            first.patch as u32 / grid.cols,
            first.patch as u32 % grid.cols,
        );
        let (ox, oy) = grid.patch_origin_px(row, col);
        let mut mask = first.mask.clone();
        let mut shadow = first.det.shadow.shifted(ox as i32, oy as i32);
        let mut footprint = first.det.footprint.shifted(ox as i32, oy as i32);
        let mut score = first.det.score;
        let mut height = first.det.height_m;
        for &c in &chosen[1..] {
            let it = &items[c];
            let (r, c) = (it.patch as u32 / grid.cols, it.patch as u32 % grid.cols);
            let (px, py) = grid.patch_origin_px(r, c);
            mask = mask.union(&it.mask);
            shadow = shadow.union(&it.det.shadow.shifted(px as i32, py as i32));
            footprint = footprint.union(&it.det.footprint.shifted(px as i32, py as i32));
            score = score.max(it.det.score);
            height = height.max(it.det.height_m);
        }
        out.push(Object {
            id: 0,
            class: first.det.class.clone(),
            score,
            height_m: height,
            source: first.patch,
            mask,
            shadow,
            footprint,
            members: members.len(),
            features: first.det.features,
            remove: first.det.remove,
        });
    }
    // Ids in a stable, geometric order: by the top-left of the mask.
    out.sort_by_key(|o| {
        let b = o.mask.bbox().unwrap_or([0; 4]);
        (b[1], b[0])
    });
    for (k, o) in out.iter_mut().enumerate() {
        o.id = k as u32 + 1;
    }
    out
}

/// The objects visible in patch `pi`, as indices into `objects`, by bounding box.
pub fn objects_in_patch(grid: &Grid, objects: &[Object], pi: usize) -> Vec<usize> {
    let (row, col) = (pi as u32 / grid.cols, pi as u32 % grid.cols);
    let (ox, oy) = grid.patch_origin_px(row, col);
    let (x0, y0) = (ox as i32, oy as i32);
    let s = grid.patch_size as i32;
    objects
        .iter()
        .enumerate()
        .filter(|(_, o)| {
            [&o.mask, &o.shadow].iter().any(|r| {
                r.w > 0
                    && r.x0 < x0 + s
                    && r.x0 + r.w as i32 > x0
                    && r.y0 < y0 + s
                    && r.y0 + r.h as i32 > y0
            })
        })
        .map(|(i, _)| i)
        .collect()
}
