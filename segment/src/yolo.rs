//! The `onnx` backend: YOLOv8 / YOLO11 instance segmentation as exported by Ultralytics
//! (`nms=False`), through ONNX Runtime ([`deocclude::onnx`]); a model with one output is
//! an oriented-box (`*-obb`) model, decoded by [`crate::obb`].
//!
//! Model layout: input `[1, 3, S, S]` f32 RGB in 0..1; `output0` `[1, 4 + nc + nm, N]`
//! (cx, cy, w, h in input pixels; nc class scores, already sigmoid; nm mask
//! coefficients); `output1` `[1, nm, S/4, S/4]` prototypes.
//!
//! A 2048² patch is cut into windows of `window` patch pixels (default S) overlapping by
//! `overlap`; each window is letterboxed into S×S (scaled by `S / window`, centred, padded
//! with 114). Per window, every anchor whose best class score exceeds `min_score` (and is
//! among the chosen classes) becomes a candidate; its mask is `sigmoid(coef · protos)`,
//! bilinearly upsampled to input pixels (pixel centres), thresholded at 0.5 and cropped
//! to the box; box and mask are mapped back through the letterbox into patch pixels.
//! Candidates of all windows then go through one class-aware greedy NMS (IoU ≥ `iou`
//! suppresses), so duplicates from overlapping windows collapse. Only then (SAHI's order:
//! suppress by score first, then merge) is a surviving candidate cut by an interior
//! window edge, whose box lies at least half inside a higher-scored survivor of its
//! class, merged into it (mask union), so objects larger than the window overlap come out
//! whole.

use crate::backend::{Backend, Detection, PatchInput};
use crate::region::Region;
use deocclude::onnx::{Model, SessionOptions, TensorInfo};
use deocclude::{Error, Result};
use image::RgbImage;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Mutex;

/// Decoding parameters.
#[derive(Debug, Clone)]
pub struct DecodeParams {
    pub min_score: f32,
    pub iou: f32,
    /// Class ids to keep; `None` = all.
    pub classes: Option<BTreeSet<usize>>,
}

/// How one window was placed into the model input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Window's top-left in patch pixels and the size of its crop (≤ window).
    pub wx0: i32,
    pub wy0: i32,
    pub cw: u32,
    pub ch: u32,
    /// Input pixels per patch pixel.
    pub gain: f64,
    /// Padding left and top, input pixels.
    pub pad_x: u32,
    pub pad_y: u32,
    /// Model input side.
    pub size: u32,
    /// Which crop edges are interior to the patch (left, top, right, bottom): a box
    /// touching one is cut by the window, not by the patch.
    pub interior: [bool; 4],
}

impl Letterbox {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        wx0: i32,
        wy0: i32,
        cw: u32,
        ch: u32,
        window: u32,
        size: u32,
        pw: u32,
        ph: u32,
    ) -> Self {
        let gain = size as f64 / window as f64;
        let nw = ((cw as f64 * gain).round() as u32).min(size);
        let nh = ((ch as f64 * gain).round() as u32).min(size);
        Letterbox {
            wx0,
            wy0,
            cw,
            ch,
            gain,
            pad_x: (size - nw) / 2,
            pad_y: (size - nh) / 2,
            size,
            interior: [
                wx0 > 0,
                wy0 > 0,
                (wx0 as u32 + cw) < pw,
                (wy0 as u32 + ch) < ph,
            ],
        }
    }

    /// Input-pixel x of a patch-pixel edge coordinate, and back.
    pub(crate) fn patch_x(&self, u: f64) -> f64 {
        (u - self.pad_x as f64) / self.gain + self.wx0 as f64
    }
    pub(crate) fn patch_y(&self, v: f64) -> f64 {
        (v - self.pad_y as f64) / self.gain + self.wy0 as f64
    }

    /// The model input for this window: letterboxed, bilinear when scaled, NCHW 0..1.
    pub fn input(&self, img: &RgbImage) -> Vec<f32> {
        let s = self.size as usize;
        let mut out = vec![114.0f32 / 255.0; 3 * s * s];
        let nw = ((self.cw as f64 * self.gain).round() as usize).min(s);
        let nh = ((self.ch as f64 * self.gain).round() as usize).min(s);
        let (px, py) = (self.pad_x as usize, self.pad_y as usize);
        let exact = (self.gain - 1.0).abs() < 1e-12;
        for j in 0..nh {
            for i in 0..nw {
                let rgb = if exact {
                    img.get_pixel(self.wx0 as u32 + i as u32, self.wy0 as u32 + j as u32)
                        .0
                        .map(|v| v as f32)
                } else {
                    // Source position of the input pixel centre, clamped to the crop.
                    let sx = ((i as f64 + 0.5) / self.gain - 0.5).clamp(0.0, self.cw as f64 - 1.0);
                    let sy = ((j as f64 + 0.5) / self.gain - 0.5).clamp(0.0, self.ch as f64 - 1.0);
                    let (x0, y0) = (sx.floor() as u32, sy.floor() as u32);
                    let (x1, y1) = ((x0 + 1).min(self.cw - 1), (y0 + 1).min(self.ch - 1));
                    let (fx, fy) = ((sx - x0 as f64) as f32, (sy - y0 as f64) as f32);
                    let p =
                        |x: u32, y: u32| img.get_pixel(self.wx0 as u32 + x, self.wy0 as u32 + y).0;
                    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
                    let mut o = [0.0f32; 3];
                    for k in 0..3 {
                        o[k] = (a[k] as f32 * (1.0 - fx) + b[k] as f32 * fx) * (1.0 - fy)
                            + (c[k] as f32 * (1.0 - fx) + d[k] as f32 * fx) * fy;
                    }
                    o
                };
                for k in 0..3 {
                    out[k * s * s + (py + j) * s + px + i] = rgb[k] / 255.0;
                }
            }
        }
        out
    }
}

/// Window origins along one axis of length `n`: `window` wide, `overlap` shared, the last
/// one flush with the end.
pub fn window_starts(n: u32, window: u32, overlap: f64) -> Vec<u32> {
    if n <= window {
        return vec![0];
    }
    let step = ((window as f64 * (1.0 - overlap)).round() as u32).max(1);
    let mut v = vec![];
    let mut s = 0;
    while s + window < n {
        v.push(s);
        s += step;
    }
    v.push(n - window);
    v.dedup();
    v
}

/// A decoded candidate in patch pixels.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub class: usize,
    pub score: f32,
    /// `[x0, y0, x1, y1]` edges in patch pixels.
    pub bbox: [f64; 4],
    pub mask: Region,
    /// Cut by an interior window edge.
    pub truncated: bool,
    /// Window index and anchor index, for deterministic ordering.
    pub order: (usize, usize),
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes one window's raw outputs (`out0` `[1, 4+nc+nm, n]`, `protos` `[1, nm, mh, mw]`).
pub fn decode_window(
    out0: &[f32],
    shape0: &[usize],
    protos: &[f32],
    shape1: &[usize],
    lb: &Letterbox,
    p: &DecodeParams,
    window_index: usize,
) -> Result<Vec<Candidate>> {
    if shape0.len() != 3 || shape0[0] != 1 || shape1.len() != 4 || shape1[0] != 1 {
        return Err(Error::invalid(format!(
            "model outputs have shapes {shape0:?} and {shape1:?}; YOLO-seg gives \
             [1, 4+nc+nm, N] and [1, nm, H/4, W/4]"
        )));
    }
    let (c, n) = (shape0[1], shape0[2]);
    let (nm, mh, mw) = (shape1[1], shape1[2], shape1[3]);
    if c < 4 + nm + 1 || nm == 0 || mh == 0 || mw == 0 {
        return Err(Error::invalid(format!(
            "model outputs have shapes {shape0:?} and {shape1:?}: {c} rows cannot hold a box, \
             at least one class and {nm} mask coefficients"
        )));
    }
    let nc = c - 4 - nm;
    let at = |row: usize, j: usize| out0[row * n + j];
    let s = lb.size as f64;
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
        let (cx, cy, bw, bh) = (
            at(0, j) as f64,
            at(1, j) as f64,
            at(2, j) as f64,
            at(3, j) as f64,
        );
        // Box in input pixels, clipped to the letterboxed image content.
        let cx0 = lb.pad_x as f64;
        let cy0 = lb.pad_y as f64;
        let cx1 = (cx0 + lb.cw as f64 * lb.gain).min(s);
        let cy1 = (cy0 + lb.ch as f64 * lb.gain).min(s);
        let bx0 = (cx - bw / 2.0).max(cx0);
        let by0 = (cy - bh / 2.0).max(cy0);
        let bx1 = (cx + bw / 2.0).min(cx1);
        let by1 = (cy + bh / 2.0).min(cy1);
        if !(bx1 > bx0 && by1 > by0) {
            continue;
        }
        let coef: Vec<f32> = (0..nm).map(|k| at(4 + nc + k, j)).collect();
        // Patch-pixel box and the pixels whose centres fall inside it.
        let pb = [
            lb.patch_x(bx0),
            lb.patch_y(by0),
            lb.patch_x(bx1),
            lb.patch_y(by1),
        ];
        let px0 = (pb[0] - 0.5).ceil() as i32;
        let py0 = (pb[1] - 0.5).ceil() as i32;
        let px1 = (pb[2] - 0.5).ceil() as i32;
        let py1 = (pb[3] - 0.5).ceil() as i32;
        if px1 <= px0 || py1 <= py0 {
            continue;
        }
        // Sigmoid of the prototype mix on the proto cells the box needs (+1 border).
        let fx = mw as f64 / s;
        let fy = mh as f64 / s;
        let gx0 = (((bx0 * fx) - 1.0).floor().max(0.0)) as usize;
        let gy0 = (((by0 * fy) - 1.0).floor().max(0.0)) as usize;
        let gx1 = ((bx1 * fx + 1.0).ceil() as usize).min(mw);
        let gy1 = ((by1 * fy + 1.0).ceil() as usize).min(mh);
        let gw = gx1 - gx0;
        let mut sig = vec![0.0f32; gw * (gy1 - gy0)];
        for gy in gy0..gy1 {
            for gx in gx0..gx1 {
                let mut acc = 0.0f32;
                for (k, cf) in coef.iter().enumerate() {
                    acc += cf * protos[k * mh * mw + gy * mw + gx];
                }
                sig[(gy - gy0) * gw + gx - gx0] = sigmoid(acc);
            }
        }
        let sample = |gx: i64, gy: i64| -> f32 {
            let gx = gx.clamp(0, mw as i64 - 1) as usize;
            let gy = gy.clamp(0, mh as i64 - 1) as usize;
            if gx < gx0 || gx >= gx1 || gy < gy0 || gy >= gy1 {
                return 0.0;
            }
            sig[(gy - gy0) * gw + gx - gx0]
        };
        let mask = Region::from_fn(px0, py0, (px1 - px0) as u32, (py1 - py0) as u32, |x, y| {
            // Input-pixel position of the patch pixel centre, then proto coordinates.
            let u = (x as f64 + 0.5 - lb.wx0 as f64) * lb.gain + lb.pad_x as f64;
            let v = (y as f64 + 0.5 - lb.wy0 as f64) * lb.gain + lb.pad_y as f64;
            let qx = u * fx - 0.5;
            let qy = v * fy - 0.5;
            let (ix, iy) = (qx.floor(), qy.floor());
            let (tx, ty) = ((qx - ix) as f32, (qy - iy) as f32);
            let (ix, iy) = (ix as i64, iy as i64);
            let val = (sample(ix, iy) * (1.0 - tx) + sample(ix + 1, iy) * tx) * (1.0 - ty)
                + (sample(ix, iy + 1) * (1.0 - tx) + sample(ix + 1, iy + 1) * tx) * ty;
            val > 0.5
        });
        let edge = 2.0 / lb.gain;
        let truncated = (lb.interior[0] && pb[0] <= lb.wx0 as f64 + edge)
            || (lb.interior[1] && pb[1] <= lb.wy0 as f64 + edge)
            || (lb.interior[2] && pb[2] >= (lb.wx0 + lb.cw as i32) as f64 - edge)
            || (lb.interior[3] && pb[3] >= (lb.wy0 + lb.ch as i32) as f64 - edge);
        out.push(Candidate {
            class: bc,
            score: best,
            bbox: pb,
            mask,
            truncated,
            order: (window_index, j),
        });
    }
    Ok(out)
}

fn box_area(b: &[f64; 4]) -> f64 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

fn box_inter(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    w * h
}

/// Class-aware greedy NMS over the candidates of all windows, then the merge of
/// window-cut pieces (see the module docs). Suppression comes first and looks only at the
/// boxes as detected, as SAHI orders it: a piece merged first would grow its kept box and
/// shrink that box's IoU with later duplicates below the threshold, and a candidate that a
/// later kept box suppresses would already have been merged into an earlier one.
pub fn nms(mut cands: Vec<Candidate>, iou: f32) -> Vec<Candidate> {
    cands.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.order.cmp(&b.order)));
    let mut survivors: Vec<Candidate> = vec![];
    for c in cands {
        let suppressed = survivors.iter().any(|k| {
            let inter = box_inter(&k.bbox, &c.bbox);
            k.class == c.class
                && inter > 0.0
                && inter / (box_area(&k.bbox) + box_area(&c.bbox) - inter) >= iou as f64
        });
        if !suppressed {
            survivors.push(c);
        }
    }
    // Survivors in score order: a piece cut by a window edge (or a whole box with a cut
    // piece) joins the first higher-scored survivor of its class that covers at least half
    // of the smaller of the two.
    let mut kept: Vec<Candidate> = vec![];
    'next: for c in survivors {
        for k in kept.iter_mut().filter(|k| k.class == c.class) {
            let inter = box_inter(&k.bbox, &c.bbox);
            if inter > 0.0
                && (c.truncated || k.truncated)
                && inter >= 0.5 * box_area(&k.bbox).min(box_area(&c.bbox))
            {
                k.mask = k.mask.union(&c.mask).trimmed();
                k.bbox = [
                    k.bbox[0].min(c.bbox[0]),
                    k.bbox[1].min(c.bbox[1]),
                    k.bbox[2].max(c.bbox[2]),
                    k.bbox[3].max(c.bbox[3]),
                ];
                k.truncated &= c.truncated;
                continue 'next;
            }
        }
        kept.push(c);
    }
    kept
}

/// The backend: a model, its class table and the slicing/decoding parameters.
#[derive(Debug)]
pub struct OnnxBackend {
    model: Mutex<Model>,
    input: String,
    out_det: String,
    /// The prototypes' output (YOLO-seg); None for an oriented-box model ([`crate::obb`]).
    out_protos: Option<String>,
    /// Oriented boxes: least height above the ground of the box's pixels that are the
    /// occluder ([`crate::obb::footprint`]), metres.
    pub min_height: f64,
    /// Model input side.
    pub size: u32,
    pub names: BTreeMap<usize, String>,
    pub params: DecodeParams,
    /// Window side in patch pixels, and overlap fraction between windows.
    pub window: u32,
    pub overlap: f64,
}

fn shape_err(path: &Path, ins: &[TensorInfo], outs: &[TensorInfo], why: &str) -> Error {
    let list = |v: &[TensorInfo]| {
        v.iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join("; ")
    };
    Error::format(
        path,
        format!(
            "not a YOLO-seg model ({why}); inputs: {}; outputs: {}. Expected input \
             [1, 3, S, S] f32, outputs [1, 4+nc+32, N] and [1, 32, S/4, S/4]",
            list(ins),
            list(outs)
        ),
    )
}

impl OnnxBackend {
    /// Loads and checks a model. `classes` are names (or numeric ids) to keep.
    pub fn open(
        path: &Path,
        classes: Option<&[String]>,
        min_score: f32,
        iou: f32,
        window: Option<u32>,
        overlap: f64,
        session: SessionOptions,
    ) -> Result<Self> {
        let model = Model::open(path, session)?;
        let ins = model.inputs();
        let outs = model.outputs();
        if ins.len() != 1 || !(outs.len() == 2 || (outs.len() == 1 && outs[0].shape.len() == 3)) {
            return Err(shape_err(
                path,
                &ins,
                &outs,
                "needs one input and two outputs (segmentation) or one (oriented boxes)",
            ));
        }
        let inp = &ins[0];
        if !inp.is_f32() || inp.shape.len() != 4 || (inp.shape[1] != 3 && inp.shape[1] >= 0) {
            return Err(shape_err(
                path,
                &ins,
                &outs,
                "input is not [1, 3, S, S] f32",
            ));
        }
        let (det, pro) = match outs.len() {
            1 => (&outs[0], None),
            _ => match (outs[0].shape.len(), outs[1].shape.len()) {
                (3, 4) => (&outs[0], Some(&outs[1])),
                (4, 3) => (&outs[1], Some(&outs[0])),
                _ => return Err(shape_err(path, &ins, &outs, "output ranks are not 3 and 4")),
            },
        };
        if !det.is_f32() || !pro.is_none_or(|p| p.is_f32()) {
            return Err(shape_err(path, &ins, &outs, "outputs are not f32"));
        }
        let size = match (inp.shape[2], inp.shape[3]) {
            (h, w) if h > 0 && w > 0 && h == w => h as u32,
            (h, w) if h > 0 && w > 0 => {
                return Err(shape_err(
                    path,
                    &ins,
                    &outs,
                    &format!("input is {w}×{h}, not square"),
                ));
            }
            _ => model
                .metadata("imgsz")?
                .and_then(|s| {
                    s.trim_matches(|c| c == '[' || c == ']')
                        .split(',')
                        .next()
                        .and_then(|t| t.trim().parse::<u32>().ok())
                })
                .unwrap_or(640),
        };
        // A dynamic input's size comes from metadata: bound it like a fixed input, or a
        // hostile `imgsz` would ask for an image of any size.
        if 3 * u64::from(size) * u64::from(size) > deocclude::onnx::MAX_INPUT_ELEMENTS {
            return Err(shape_err(
                path,
                &ins,
                &outs,
                &format!(
                    "input size {size}² is above the limit of {} elements",
                    deocclude::onnx::MAX_INPUT_ELEMENTS
                ),
            ));
        }
        if size == 0 || size % 32 != 0 {
            return Err(shape_err(
                path,
                &ins,
                &outs,
                &format!("input size {size} is not a multiple of 32"),
            ));
        }
        // An oriented-box model's one extra row is the angle.
        let nm = pro.map_or(1, |p| p.shape[1]);
        let rows = det.shape[1];
        if nm > 0 && rows > 0 && rows < 4 + nm + 1 {
            return Err(shape_err(
                path,
                &ins,
                &outs,
                if pro.is_some() {
                    "output0 has too few rows for boxes, classes and mask coefficients"
                } else {
                    "output0 has too few rows for boxes, classes and the angle"
                },
            ));
        }
        let names = model.class_names()?;
        let nc = if rows > 0 && nm > 0 {
            Some((rows - 4 - nm) as usize)
        } else {
            None
        };
        let names: BTreeMap<usize, String> = match (names, nc) {
            (Some(n), Some(nc)) if n.len() != nc => {
                return Err(Error::format(
                    path,
                    format!(
                        "metadata `names` lists {} classes, output0 holds {nc}",
                        n.len()
                    ),
                ));
            }
            (Some(n), _) => n,
            (None, Some(nc)) => (0..nc).map(|k| (k, format!("class{k}"))).collect(),
            (None, None) => BTreeMap::new(),
        };
        let classes = match classes {
            None => None,
            Some(list) => {
                let mut set = BTreeSet::new();
                for c in list {
                    let id = names
                        .iter()
                        .find(|(_, n)| n.eq_ignore_ascii_case(c))
                        .map(|(k, _)| *k)
                        .or_else(|| c.parse::<usize>().ok().filter(|k| names.contains_key(k)));
                    match id {
                        Some(k) => {
                            set.insert(k);
                        }
                        None => {
                            let avail: Vec<&str> = names.values().map(|s| s.as_str()).collect();
                            return Err(Error::invalid(format!(
                                "--classes: the model has no class {c:?}; it has: {}",
                                avail.join(", ")
                            )));
                        }
                    }
                }
                Some(set)
            }
        };
        Ok(OnnxBackend {
            input: inp.name.clone(),
            out_det: det.name.clone(),
            out_protos: pro.map(|p| p.name.clone()),
            min_height: 0.5,
            model: Mutex::new(model),
            size,
            names,
            params: DecodeParams {
                min_score,
                iou,
                classes,
            },
            window: window.unwrap_or(size),
            overlap,
        })
    }

    /// Runs the model on every window of a patch; `each` decodes one window's outputs
    /// (the letterbox, the outputs, the window index).
    fn windows(
        &self,
        color: &RgbImage,
        mut each: impl FnMut(&Letterbox, &[deocclude::onnx::OutputF32], usize) -> Result<()>,
    ) -> Result<()> {
        let (pw, ph) = color.dimensions();
        let xs = window_starts(pw, self.window, self.overlap);
        let ys = window_starts(ph, self.window, self.overlap);
        let mut wi = 0;
        for &y in &ys {
            for &x in &xs {
                let cw = self.window.min(pw - x);
                let ch = self.window.min(ph - y);
                let lb = Letterbox::new(x as i32, y as i32, cw, ch, self.window, self.size, pw, ph);
                let input = lb.input(color);
                let s = self.size as usize;
                let outs = {
                    let mut m = self.model.lock().unwrap_or_else(|p| p.into_inner());
                    m.run_f32(&[(&self.input, &[1, 3, s, s], &input)])?
                };
                each(&lb, &outs, wi)?;
                wi += 1;
            }
        }
        Ok(())
    }

    /// Oriented candidates of one patch after rotated NMS (oriented-box models only).
    pub fn obb_candidates(&self, color: &RgbImage) -> Result<Vec<crate::obb::ObbCandidate>> {
        let mut all = vec![];
        self.windows(color, |lb, outs, wi| {
            let d = output(outs, &self.out_det)?;
            if !self.names.is_empty() && d.shape.len() == 3 && d.shape[1] != 4 + self.names.len() + 1
            {
                return Err(Error::invalid(format!(
                    "model output {} has shape {:?}, expected [1, {}, N] for {} classes and the angle",
                    d.name,
                    d.shape,
                    4 + self.names.len() + 1,
                    self.names.len()
                )));
            }
            all.extend(crate::obb::decode_window(&d.data, &d.shape, lb, &self.params, wi)?);
            Ok(())
        })?;
        Ok(crate::obb::nms(all, self.params.iou))
    }

    /// Candidates of one patch after NMS (the backend's work without the class names);
    /// none for an oriented-box model ([`Self::obb_candidates`]).
    pub fn candidates(&self, color: &RgbImage) -> Result<Vec<Candidate>> {
        let Some(out_protos) = &self.out_protos else {
            return Ok(vec![]);
        };
        let mut all = vec![];
        self.windows(color, |lb, outs, wi| {
                let (d, pr) = (output(outs, &self.out_det)?, output(outs, out_protos)?);
                let nc = self.names.len();
                if !self.names.is_empty()
                    && d.shape.len() == 3
                    && pr.shape.len() == 4
                    && d.shape[1] != 4 + nc + pr.shape[1]
                {
                    return Err(Error::invalid(format!(
                        "model output {} has shape {:?}, expected [1, {}, N] for {nc} classes and {} mask coefficients",
                        d.name,
                        d.shape,
                        4 + nc + pr.shape[1],
                        pr.shape[1]
                    )));
                }
                all.extend(decode_window(
                    &d.data,
                    &d.shape,
                    &pr.data,
                    &pr.shape,
                    lb,
                    &self.params,
                    wi,
                )?);
                Ok(())
        })?;
        Ok(nms(all, self.params.iou))
    }

    fn class_name(&self, k: usize) -> String {
        self.names
            .get(&k)
            .cloned()
            .unwrap_or_else(|| format!("class{k}"))
    }
}

fn output<'a>(
    outs: &'a [deocclude::onnx::OutputF32],
    name: &str,
) -> Result<&'a deocclude::onnx::OutputF32> {
    outs.iter()
        .find(|o| o.name == name)
        .ok_or_else(|| Error::invalid(format!("model gave no output {name}")))
}

impl Backend for OnnxBackend {
    fn name(&self) -> &'static str {
        "onnx"
    }

    fn detect(&self, p: &PatchInput<'_>) -> Result<Vec<Detection>> {
        if self.out_protos.is_none() {
            return Ok(self
                .obb_candidates(p.color)?
                .into_iter()
                .map(|c| Detection {
                    class: self.class_name(c.class),
                    score: c.score,
                    region: crate::obb::footprint(&c.obb, p.height, p.ground, self.min_height),
                })
                .filter(|d| !d.region.is_empty())
                .collect());
        }
        Ok(self
            .candidates(p.color)?
            .into_iter()
            .filter(|c| !c.mask.is_empty())
            .map(|c| Detection {
                class: self.class_name(c.class),
                score: c.score,
                region: c.mask.trimmed(),
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(class: usize, score: f32, b: [i32; 4], truncated: bool, order: usize) -> Candidate {
        Candidate {
            class,
            score,
            bbox: b.map(|v| v as f64),
            mask: Region::from_fn(
                b[0],
                b[1],
                (b[2] - b[0]) as u32,
                (b[3] - b[1]) as u32,
                |_, _| true,
            ),
            truncated,
            order: (order, 0),
        }
    }

    #[test]
    fn nms_suppresses_duplicates_and_joins_window_cut_pieces() {
        let kept = nms(
            vec![
                cand(0, 0.9, [0, 0, 100, 20], false, 0),
                // Duplicate from another window: suppressed.
                cand(0, 0.8, [2, 0, 100, 20], false, 1),
                // Same place, other class: kept.
                cand(1, 0.7, [0, 0, 100, 20], false, 2),
                // A piece cut by a window edge, inside the first box: merged into it.
                cand(0, 0.6, [70, 0, 130, 20], true, 3),
                // Elsewhere.
                cand(0, 0.5, [300, 0, 320, 20], false, 4),
            ],
            0.5,
        );
        assert_eq!(kept.len(), 3);
        assert_eq!(kept[0].bbox, [0.0, 0.0, 130.0, 20.0]);
        assert_eq!(kept[0].mask.area(), 130 * 20);
        assert_eq!(kept[1].class, 1);
        assert_eq!(window_starts(128, 64, 0.5), vec![0, 32, 64]);
        assert_eq!(window_starts(48, 64, 0.5), vec![0]);
        assert_eq!(window_starts(2048, 640, 0.25), vec![0, 480, 960, 1408]);
    }

    /// The case from a real YOLO11n-seg export on a 1024² marina image (issue 18): a
    /// window-cut candidate (0.58) half-covers a small kept box (0.81) and overlaps a later
    /// kept box (0.74) at IoU 0.85. Merging before suppressing grew the 0.81 box eightfold
    /// with the 0.58 piece, after which a 0.53 duplicate of the 0.81 box no longer overlapped
    /// it enough to be suppressed. Suppressing first (SAHI's order) drops both and leaves
    /// the 0.81 box as detected.
    #[test]
    fn nms_suppresses_before_it_merges() {
        let a = [0, 0, 50, 50];
        let b = [40, 0, 200, 100];
        let c = [12, 0, 200, 100];
        let iou = |p: [i32; 4], q: [i32; 4]| {
            let (p, q) = (p.map(f64::from), q.map(f64::from));
            let i = box_inter(&p, &q);
            i / (box_area(&p) + box_area(&q) - i)
        };
        assert!((iou(c, b) - 0.85).abs() < 0.005, "{}", iou(c, b));
        assert!(iou(a, b) < 0.5 && iou(a, c) < 0.5);
        let kept = nms(
            vec![
                cand(0, 0.81, a, false, 0),
                cand(0, 0.74, b, false, 1),
                // Cut by a window edge; at least half of the 0.81 box's area lies in it.
                cand(0, 0.58, c, true, 2),
                // A duplicate of the 0.81 box from another window.
                cand(0, 0.53, [2, 0, 50, 50], false, 3),
            ],
            0.5,
        );
        let got: Vec<(f32, [f64; 4], usize)> = kept
            .iter()
            .map(|k| (k.score, k.bbox, k.mask.area()))
            .collect();
        assert_eq!(
            got,
            vec![
                (0.81, a.map(f64::from), 50 * 50),
                (0.74, b.map(f64::from), 160 * 100),
            ]
        );
    }
}
