//! Oriented-box models in the `onnx` backend: Ultralytics' DOTA-trained YOLOv8 / YOLO11
//! `*-obb` exports (`yolo export model=yolo11n-obb.pt format=onnx imgsz=1024`).
//!
//! Model layout: input `[1, 3, S, S]` as for segmentation ([`crate::yolo`]: RGB 0..1,
//! letterbox 114); one output `[1, 4 + nc + 1, N]`: cx, cy, w, h in input pixels, nc class
//! scores (sigmoid applied), and the box angle in radians in the **last** row (row
//! `4 + nc`, not row 4). The box's `w` side runs along `(cos θ, sin θ)` in image axes (x
//! right, y down), as Ultralytics' `xywhr2xyxyxyxy` draws it.
//!
//! Candidates of all windows go through one class-aware greedy NMS on rotated boxes with
//! Ultralytics' probabilistic IoU ([`probiou`]: each box a 2-D Gaussian, `1 −` the
//! Hellinger distance from their Bhattacharyya distance). A surviving box becomes a mask
//! refined by the height ([`footprint`]): the pixels whose centres lie inside it and stand
//! more than `min_height` above the ground (the occluder, not the asphalt round it); the
//! refinement then grows it to the ground like every detection.

use crate::region::Region;
use crate::yolo::{DecodeParams, Letterbox};
use deocclude::raster::HeightMap;
use deocclude::{Error, Result};

/// An oriented box in patch pixels (edge coordinates: pixel `x` spans `[x, x + 1)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    pub cx: f64,
    pub cy: f64,
    pub w: f64,
    pub h: f64,
    /// Radians; the `w` side runs along `(cos, sin)` in image axes.
    pub angle: f64,
}

impl Obb {
    /// Whether the point `(x, y)` lies inside the box.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (s, c) = self.angle.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        let u = dx * c + dy * s;
        let v = -dx * s + dy * c;
        u.abs() <= self.w / 2.0 && v.abs() <= self.h / 2.0
    }

    /// Axis-aligned bounds `[x0, y0, x1, y1]` of the four corners.
    pub fn bounds(&self) -> [f64; 4] {
        let (s, c) = self.angle.sin_cos();
        let ex = (self.w / 2.0 * c).abs() + (self.h / 2.0 * s).abs();
        let ey = (self.w / 2.0 * s).abs() + (self.h / 2.0 * c).abs();
        [self.cx - ex, self.cy - ey, self.cx + ex, self.cy + ey]
    }

    /// The Gaussian's covariance `(a, b, c)` (Ultralytics' `_get_covariance_matrix`).
    fn covariance(&self) -> (f64, f64, f64) {
        let (a, b) = (self.w * self.w / 12.0, self.h * self.h / 12.0);
        let (s, c) = self.angle.sin_cos();
        (
            a * c * c + b * s * s,
            a * s * s + b * c * c,
            (a - b) * c * s,
        )
    }
}

/// Ultralytics' probabilistic IoU of two oriented boxes (`probiou`, eps 1e-7).
pub fn probiou(p: &Obb, q: &Obb) -> f64 {
    let eps = 1e-7;
    let (a1, b1, c1) = p.covariance();
    let (a2, b2, c2) = q.covariance();
    let (dx, dy) = (p.cx - q.cx, p.cy - q.cy);
    let den = (a1 + a2) * (b1 + b2) - (c1 + c2).powi(2) + eps;
    let t1 = ((a1 + a2) * dy * dy + (b1 + b2) * dx * dx) / den * 0.25;
    let t2 = ((c1 + c2) * (-dx) * dy) / den * 0.5;
    let t3 = (((a1 + a2) * (b1 + b2) - (c1 + c2).powi(2))
        / (4.0 * ((a1 * b1 - c1 * c1).max(0.0) * (a2 * b2 - c2 * c2).max(0.0)).sqrt() + eps)
        + eps)
        .ln()
        * 0.5;
    let bd = (t1 + t2 + t3).clamp(eps, 100.0);
    let hd = (1.0 - (-bd).exp() + eps).sqrt();
    1.0 - hd
}

/// A decoded oriented candidate in patch pixels.
#[derive(Debug, Clone)]
pub struct ObbCandidate {
    pub class: usize,
    pub score: f32,
    pub obb: Obb,
    /// Window index and anchor index, for deterministic ordering.
    pub order: (usize, usize),
}

/// Decodes one window's `output0` (`[1, 4+nc+1, n]`) into patch-pixel oriented boxes.
pub fn decode_window(
    out0: &[f32],
    shape0: &[usize],
    lb: &Letterbox,
    p: &DecodeParams,
    window_index: usize,
) -> Result<Vec<ObbCandidate>> {
    if shape0.len() != 3 || shape0[0] != 1 || shape0[1] < 6 {
        return Err(Error::invalid(format!(
            "model output has shape {shape0:?}; YOLO-OBB gives [1, 4+nc+1, N] with nc ≥ 1"
        )));
    }
    let (rows, n) = (shape0[1], shape0[2]);
    if out0.len() != rows * n {
        return Err(Error::invalid(format!(
            "model output holds {} values for shape {shape0:?}",
            out0.len()
        )));
    }
    let nc = rows - 5;
    let at = |row: usize, j: usize| out0[row * n + j];
    let mut out = vec![];
    for j in 0..n {
        let (mut best, mut bc) = (f32::NEG_INFINITY, 0usize);
        for k in 0..nc {
            let v = at(4 + k, j);
            if v > best {
                best = v;
                bc = k;
            }
        }
        if best.is_nan() || best <= p.min_score {
            continue;
        }
        if let Some(cl) = &p.classes
            && !cl.contains(&bc)
        {
            continue;
        }
        let v: [f64; 5] = [0, 1, 2, 3, 4 + nc].map(|r| at(r, j) as f64);
        if !v.iter().all(|x| x.is_finite()) || v[2] <= 0.0 || v[3] <= 0.0 {
            continue;
        }
        out.push(ObbCandidate {
            class: bc,
            score: best,
            obb: Obb {
                cx: lb.patch_x(v[0]),
                cy: lb.patch_y(v[1]),
                w: v[2] / lb.gain,
                h: v[3] / lb.gain,
                angle: v[4],
            },
            order: (window_index, j),
        });
    }
    Ok(out)
}

/// Class-aware greedy NMS: a candidate whose probiou with a kept box of its class reaches
/// `iou` is suppressed (Ultralytics' rotated NMS; duplicates from overlapping windows).
pub fn nms(mut cands: Vec<ObbCandidate>, iou: f32) -> Vec<ObbCandidate> {
    cands.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.order.cmp(&b.order)));
    let mut kept: Vec<ObbCandidate> = vec![];
    for c in cands {
        if !kept
            .iter()
            .any(|k| k.class == c.class && probiou(&k.obb, &c.obb) >= iou as f64)
        {
            kept.push(c);
        }
    }
    kept
}

/// The occluder inside a box: pixels whose centres lie in it and stand more than
/// `min_height` above the ground; the whole box where none does (a flat or unknown
/// surface: the model's word is all there is).
pub fn footprint(b: &Obb, height: &HeightMap, ground: &HeightMap, min_height: f64) -> Region {
    let (w, h) = (height.width as i32, height.height as i32);
    let bb = b.bounds();
    let x0 = ((bb[0] - 0.5).ceil() as i32).clamp(0, w);
    let y0 = ((bb[1] - 0.5).ceil() as i32).clamp(0, h);
    let x1 = ((bb[2] - 0.5).floor() as i32 + 1).clamp(0, w);
    let y1 = ((bb[3] - 0.5).floor() as i32 + 1).clamp(0, h);
    if x1 <= x0 || y1 <= y0 {
        return Region::empty();
    }
    let (rw, rh) = ((x1 - x0) as u32, (y1 - y0) as u32);
    let inside = Region::from_fn(x0, y0, rw, rh, |x, y| {
        b.contains(x as f64 + 0.5, y as f64 + 0.5)
    });
    let raised = Region::from_fn(x0, y0, rw, rh, |x, y| {
        let i = y as usize * height.width as usize + x as usize;
        inside.contains(x, y) && (height.data[i] - ground.data[i]) as f64 > min_height
    });
    if raised.is_empty() {
        inside.trimmed()
    } else {
        raised.trimmed()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obb(cx: f64, cy: f64, w: f64, h: f64, angle: f64) -> Obb {
        Obb {
            cx,
            cy,
            w,
            h,
            angle,
        }
    }

    #[test]
    fn probiou_matches_ultralytics() {
        let a = obb(10.0, 10.0, 20.0, 8.0, 0.3);
        assert!((probiou(&a, &a) - 1.0).abs() < 2e-3, "{}", probiou(&a, &a));
        // A box is its own quarter turn with w and h swapped.
        let b = obb(10.0, 10.0, 8.0, 20.0, 0.3 + std::f64::consts::FRAC_PI_2);
        assert!((probiou(&a, &b) - 1.0).abs() < 2e-3);
        // Far apart: 0 to the precision of the clamp.
        assert!(probiou(&a, &obb(200.0, 10.0, 20.0, 8.0, 0.3)) < 1e-3);
        // Ultralytics' value for these two, computed by hand from its formula: the same
        // 20 × 8 box shifted 4 px along its own long axis.
        let c = obb(
            10.0 + 4.0 * 0.3f64.cos(),
            10.0 + 4.0 * 0.3f64.sin(),
            20.0,
            8.0,
            0.3,
        );
        // t1 = (a1+a2)·dy² + (b1+b2)·dx² over the determinant ×¼ in the box frame:
        // Σ = 2·diag(400, 64)/12, d = (4, 0): t1 = 16 / (2·400/12) / 4 = 0.06, t2 = 0,
        // t3 = 0, hd = sqrt(1 − e^−0.06) = 0.2417.
        let want = 1.0 - (1.0 - (-0.06f64).exp() + 1e-7).sqrt();
        assert!((probiou(&a, &c) - want).abs() < 1e-6, "{}", probiou(&a, &c));
    }

    #[test]
    fn rotated_boxes_contain_their_own_corners() {
        let b = obb(50.0, 40.0, 30.0, 10.0, 0.5);
        let (s, c) = b.angle.sin_cos();
        // Just inside the end of the long axis and the side of the short one.
        assert!(b.contains(50.0 + 14.9 * c, 40.0 + 14.9 * s));
        assert!(!b.contains(50.0 + 15.1 * c, 40.0 + 15.1 * s));
        assert!(b.contains(50.0 - 4.9 * s, 40.0 + 4.9 * c));
        assert!(!b.contains(50.0 - 5.1 * s, 40.0 + 5.1 * c));
        let bb = b.bounds();
        assert!((bb[2] - bb[0] - 2.0 * (15.0 * c + 5.0 * s)).abs() < 1e-9);
    }

    #[test]
    fn nms_is_per_class_and_keeps_the_best() {
        let cand = |class, score, o: Obb, k| ObbCandidate {
            class,
            score,
            obb: o,
            order: (0, k),
        };
        let a = obb(10.0, 10.0, 20.0, 8.0, 0.3);
        let kept = nms(
            vec![
                cand(0, 0.6, obb(10.5, 10.0, 20.0, 8.0, 0.32), 0),
                cand(0, 0.9, a, 1),
                cand(1, 0.5, a, 2),
                cand(0, 0.4, obb(100.0, 10.0, 20.0, 8.0, 0.3), 3),
            ],
            0.7,
        );
        let got: Vec<(usize, f32)> = kept.iter().map(|k| (k.class, k.score)).collect();
        assert_eq!(got, vec![(0, 0.9), (1, 0.5), (0, 0.4)]);
    }
}
