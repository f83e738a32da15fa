//! The model-free backend: anything raised and compact is an occluder.
//!
//! normalized height (nDSM) = height − ground, where the ground is the grey-scale opening
//! of the height patch with a window wider than the largest occluder (computed once per
//! patch by the pipeline, [`crate::morph::opening`]). Pixels more than `min_height` above
//! the ground form 8-connected components; those with a footprint between `min_area` and
//! `max_area` square metres are detections, each cut at half its local height (the middle
//! of the drape ramp, where the true edge lies). Geometry alone cannot tell a car from a
//! kiosk, a tree or a small building: all are raised and compact (see docs/segment.md).
//! `max_green` optionally drops components whose colour is vegetation-green.

use crate::backend::{Backend, Detection, PatchInput};
use crate::morph::label_components;
use crate::region::Region;
use deocclude::Result;

#[derive(Debug, Clone)]
pub struct HeightBackend {
    /// Metres above the ground estimate.
    pub min_height: f64,
    /// Footprint limits, square metres.
    pub min_area: f64,
    pub max_area: f64,
    /// Drop components whose mean excess green `(2G − R − B)/(R + G + B)` exceeds this.
    pub max_green: Option<f64>,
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
    let nd = |x: i32, y: i32| -> f32 {
        let i = y as usize * w + x as usize;
        p.height.data[i] - p.ground.data[i]
    };
    // Local top: separable max filter over the component's box (outside = −inf).
    let (bw, bh) = (comp.w as usize, comp.h as usize);
    let r = r as usize;
    let mut v = vec![f32::NEG_INFINITY; bw * bh];
    for (x, y) in comp.pixels() {
        v[(y - comp.y0) as usize * bw + (x - comp.x0) as usize] = nd(x, y);
    }
    let mut tmp = vec![f32::NEG_INFINITY; bw * bh];
    for j in 0..bh {
        let row = &v[j * bw..(j + 1) * bw];
        for i in 0..bw {
            let (a, b) = (i.saturating_sub(r), (i + r + 1).min(bw));
            tmp[j * bw + i] = row[a..b].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        }
    }
    let mut cut = Region::new(comp.x0, comp.y0, comp.w, comp.h);
    for i in 0..bw {
        for j in 0..bh {
            let k = j * bw + i;
            if !comp.bits[k] {
                continue;
            }
            let (a, b) = (j.saturating_sub(r), (j + r + 1).min(bh));
            let mut top = f32::NEG_INFINITY;
            for jj in a..b {
                top = top.max(tmp[jj * bw + i]);
            }
            cut.bits[k] = v[k] > 0.5 * top;
        }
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

impl Backend for HeightBackend {
    fn name(&self) -> &'static str {
        "height"
    }

    fn detect(&self, p: &PatchInput<'_>) -> Result<Vec<Detection>> {
        let (w, h) = (p.height.width as usize, p.height.height as usize);
        let thr = self.min_height as f32;
        let fg: Vec<bool> = p
            .height
            .data
            .iter()
            .zip(&p.ground.data)
            .map(|(&z, &g)| z - g > thr)
            .collect();
        let (labels, n) = label_components(&fg, w, h);
        // Boxes and areas of every component in one scan.
        let mut boxes = vec![[i32::MAX, i32::MAX, i32::MIN, i32::MIN]; n as usize + 1];
        let mut area = vec![0usize; n as usize + 1];
        let mut green = vec![0.0f64; n as usize + 1];
        for y in 0..h {
            for x in 0..w {
                let l = labels[y * w + x] as usize;
                if l == 0 {
                    continue;
                }
                let b = &mut boxes[l];
                b[0] = b[0].min(x as i32);
                b[1] = b[1].min(y as i32);
                b[2] = b[2].max(x as i32 + 1);
                b[3] = b[3].max(y as i32 + 1);
                area[l] += 1;
                if self.max_green.is_some() {
                    let [r, g, bl] = p.color.get_pixel(x as u32, y as u32).0;
                    let s = r as f64 + g as f64 + bl as f64;
                    if s > 0.0 {
                        green[l] += (2.0 * g as f64 - r as f64 - bl as f64) / s;
                    }
                }
            }
        }
        let px_area = p.gsd * p.gsd;
        let mut out = vec![];
        for l in 1..=n as usize {
            let a = area[l] as f64 * px_area;
            if a < self.min_area || a > self.max_area {
                continue;
            }
            if let Some(mg) = self.max_green
                && green[l] / area[l] as f64 > mg
            {
                continue;
            }
            let [x0, y0, x1, y1] = boxes[l];
            let comp = Region::from_fn(x0, y0, (x1 - x0) as u32, (y1 - y0) as u32, |x, y| {
                labels[y as usize * w + x as usize] as usize == l
            });
            let region = half_height_footprint(&comp, p, self.edge_px(p.gsd));
            out.push(Detection {
                class: "raised".into(),
                score: 1.0,
                region,
            });
        }
        Ok(out)
    }
}
