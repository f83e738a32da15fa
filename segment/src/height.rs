//! The model-free backend: anything raised and compact is an occluder.
//!
//! normalized height (nDSM) = height − ground, where the ground is the grey-scale opening
//! of the height patch with a window wider than the largest occluder (computed once per
//! patch by the pipeline, [`crate::morph::opening`]). Pixels more than `min_height` above
//! the ground form 8-connected components; those with a footprint between `min_area` and
//! `max_area` square metres are detections, each cut at half its own height (the middle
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
            // The half-height contour: a mesh drapes the object with a ramp centred on
            // its true edge, so half the object's height marks the footprint without bias.
            let half = 0.5 * crate::refine::object_height(&comp, p.height, p.ground);
            let region = if half > thr {
                let r = Region::from_fn(comp.x0, comp.y0, comp.w, comp.h, |x, y| {
                    let i = y as usize * w + x as usize;
                    comp.contains(x, y) && p.height.data[i] - p.ground.data[i] > half
                });
                if r.is_empty() { comp } else { r.trimmed() }
            } else {
                comp
            };
            out.push(Detection {
                class: "raised".into(),
                score: 1.0,
                region,
            });
        }
        Ok(out)
    }
}
