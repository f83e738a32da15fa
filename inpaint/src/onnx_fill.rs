//! LaMa-style inpainting models through ONNX Runtime (`deocclude::onnx`).
//!
//! Two export layouts are recognised from the model's input shapes:
//! - **two inputs**: an image `[1,3,H,W]` (RGB in 0..1) and a mask `[1,1,H,W]` (1 = fill),
//!   one output `[1,3,H,W]` in **0..255** (the common big-lama export, fixed 512×512);
//! - **one input** `[1,4,H,W]` (masked RGB in 0..1 followed by the mask), output in 0..1.
//!
//! Fixed spatial sizes are used as they are; dynamic ones (−1) take the crop size rounded
//! up to a multiple of 32. Each masked component is cropped with context, resized
//! (bilinear) to the model size, run, resized back, and pasted **only** into the
//! component's own pixels. Pixels under the mask are zeroed in the model input, as LaMa
//! was trained. Heights are normalized to [0, 1] by the known heights of the crop,
//! replicated to three channels, and the mean of the three output channels is
//! de-normalized.

use crate::holes::{Component, Mosaic, Window};
use anyhow::{Context, Result, bail};
use deocclude::onnx::{Device, Model, SessionOptions, TensorInfo};
use std::path::Path;
use std::sync::Mutex;

/// The recognised model layout.
#[derive(Debug, Clone, PartialEq)]
pub enum Layout {
    /// `image` and `mask` inputs (names as in the model), output 0..255.
    ImageMask {
        image: String,
        mask: String,
        size: Option<(usize, usize)>,
    },
    /// One 4-channel input, output 0..1.
    Stacked {
        input: String,
        size: Option<(usize, usize)>,
    },
}

/// A loaded model and its layout.
#[derive(Debug)]
pub struct OnnxFiller {
    model: Model,
    pub layout: Layout,
}

fn spatial(t: &TensorInfo) -> Option<(usize, usize)> {
    match (t.shape[2], t.shape[3]) {
        (h, w) if h > 0 && w > 0 => Some((w as usize, h as usize)),
        _ => None,
    }
}

/// Decides the layout from input descriptions; an error lists what was found.
pub fn recognise(inputs: &[TensorInfo]) -> std::result::Result<Layout, String> {
    let describe = || {
        inputs
            .iter()
            .map(|t| format!("{} {:?}", t.name, t.shape))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let nchw = |t: &TensorInfo, c: i64| {
        t.shape.len() == 4 && (t.shape[0] == 1 || t.shape[0] == -1) && t.shape[1] == c
    };
    let bad = || {
        format!(
            "unexpected model inputs ({}): expected `image` [1,3,H,W] + `mask` [1,1,H,W], or \
             one input [1,4,H,W]",
            describe()
        )
    };
    if inputs.iter().any(|t| !t.is_f32()) {
        return Err(format!("{}; all inputs must be float32", bad()));
    }
    match inputs {
        [a, b] => {
            let (img, msk) = if nchw(a, 3) && nchw(b, 1) {
                (a, b)
            } else if nchw(b, 3) && nchw(a, 1) {
                (b, a)
            } else {
                return Err(bad());
            };
            if spatial(img) != spatial(msk) {
                return Err(format!("{}: image and mask sizes differ", bad()));
            }
            Ok(Layout::ImageMask {
                image: img.name.clone(),
                mask: msk.name.clone(),
                size: spatial(img),
            })
        }
        [a] if nchw(a, 4) => Ok(Layout::Stacked {
            input: a.name.clone(),
            size: spatial(a),
        }),
        _ => Err(bad()),
    }
}

impl OnnxFiller {
    pub fn open(path: &Path, device: Device) -> Result<Self> {
        let model = Model::open(
            path,
            SessionOptions {
                device,
                ..Default::default()
            },
        )?;
        let layout =
            recognise(&model.inputs()).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(OnnxFiller { model, layout })
    }

    /// Runs the model on a planar RGB crop (`3·w·h`, 0..1) with `hole` (1 = fill) and
    /// returns planar RGB in 0..1 at the crop size.
    fn infer(&mut self, w: usize, h: usize, rgb: &[f32], hole: &[f32]) -> Result<Vec<f32>> {
        let round32 = |v: usize| v.div_ceil(32).max(1) * 32;
        let size = match &self.layout {
            Layout::ImageMask { size, .. } | Layout::Stacked { size, .. } => *size,
        };
        let (mw, mh) = size.unwrap_or((round32(w), round32(h)));
        let img = resize(rgb, w, h, 3, mw, mh);
        let msk: Vec<f32> = resize(hole, w, h, 1, mw, mh)
            .into_iter()
            .map(|v| if v > 1e-3 { 1.0 } else { 0.0 })
            .collect();
        let n = mw * mh;
        let mut masked = img;
        for c in 0..3 {
            for i in 0..n {
                masked[c * n + i] *= 1.0 - msk[i];
            }
        }
        let (outs, scale) = match &self.layout {
            Layout::ImageMask { image, mask, .. } => {
                let (image, mask) = (image.clone(), mask.clone());
                (
                    self.model.run_f32(&[
                        (&image, &[1, 3, mh, mw], &masked),
                        (&mask, &[1, 1, mh, mw], &msk),
                    ])?,
                    1.0 / 255.0,
                )
            }
            Layout::Stacked { input, .. } => {
                let input = input.clone();
                let mut x = masked;
                x.extend_from_slice(&msk);
                (self.model.run_f32(&[(&input, &[1, 4, mh, mw], &x)])?, 1.0)
            }
        };
        let out = outs
            .into_iter()
            .next()
            .context("the model returned no output")?;
        if out.shape.len() != 4 || out.shape[1] != 3 || out.shape[2] != mh || out.shape[3] != mw {
            bail!(
                "{}: output {} has shape {:?}, expected [1,3,{mh},{mw}]",
                self.model.path().display(),
                out.name,
                out.shape
            );
        }
        let back: Vec<f32> = out.data.iter().map(|v| v * scale).collect();
        Ok(resize(&back, mw, mh, 3, w, h))
    }
}

/// Bilinear resize of a planar image with pixel centres aligned (`align_corners = false`).
pub fn resize(src: &[f32], sw: usize, sh: usize, ch: usize, dw: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; ch * dw * dh];
    let sx = sw as f32 / dw as f32;
    let sy = sh as f32 / dh as f32;
    for y in 0..dh {
        let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (sh - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(sh - 1);
        let ty = fy - y0 as f32;
        for x in 0..dw {
            let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (sw - 1) as f32);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(sw - 1);
            let tx = fx - x0 as f32;
            for c in 0..ch {
                let p = &src[c * sw * sh..(c + 1) * sw * sh];
                let a = p[y0 * sw + x0] * (1.0 - tx) + p[y0 * sw + x1] * tx;
                let b = p[y1 * sw + x0] * (1.0 - tx) + p[y1 * sw + x1] * tx;
                out[c * dw * dh + y * dw + x] = a * (1.0 - ty) + b * ty;
            }
        }
    }
    out
}

fn crop_hole(m: &Mosaic, win: &Window) -> Vec<f32> {
    let (w, h) = (win.w(), win.h());
    (0..w * h)
        .map(|i| {
            let p = (win.y0 + i / w) * m.w + win.x0 + i % w;
            m.mask[p] as u8 as f32
        })
        .collect()
}

fn own_pixels(m: &Mosaic, c: &Component, win: &Window) -> Vec<usize> {
    c.pixels
        .iter()
        .map(|&p| (p / m.w - win.y0) * win.w() + (p % m.w - win.x0))
        .collect()
}

/// Colours of the component's pixels from the model.
pub fn fill_color(
    f: &Mutex<OnnxFiller>,
    m: &Mosaic,
    c: &Component,
    win: &Window,
) -> Result<Vec<[u8; 3]>> {
    let (w, h) = (win.w(), win.h());
    let n = w * h;
    let mut rgb = vec![0.0f32; 3 * n];
    for i in 0..n {
        let p = (win.y0 + i / w) * m.w + win.x0 + i % w;
        for k in 0..3 {
            rgb[k * n + i] = m.rgb[p][k] as f32 / 255.0;
        }
    }
    let hole = crop_hole(m, win);
    let out = f
        .lock()
        .map_err(|_| anyhow::anyhow!("model lock poisoned"))?
        .infer(w, h, &rgb, &hole)?;
    Ok(own_pixels(m, c, win)
        .into_iter()
        .map(|i| [0, 1, 2].map(|k| (out[k * n + i] * 255.0).round().clamp(0.0, 255.0) as u8))
        .collect())
}

/// Heights of the component's pixels from the model (normalized locally).
pub fn fill_height(
    f: &Mutex<OnnxFiller>,
    m: &Mosaic,
    c: &Component,
    win: &Window,
) -> Result<Vec<f32>> {
    let (w, h) = (win.w(), win.h());
    let n = w * h;
    let hole = crop_hole(m, win);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for (i, &hv) in hole.iter().enumerate() {
        let p = (win.y0 + i / w) * m.w + win.x0 + i % w;
        let v = m.height[p];
        if hv == 0.0 && v.is_finite() {
            lo = lo.min(v as f64);
            hi = hi.max(v as f64);
        }
    }
    if !lo.is_finite() {
        bail!("no known height in the context window");
    }
    let range = (hi - lo).max(1e-6);
    let mut rgb = vec![0.0f32; 3 * n];
    for i in 0..n {
        let p = (win.y0 + i / w) * m.w + win.x0 + i % w;
        let v = m.height[p];
        let t = if hole[i] == 0.0 && v.is_finite() {
            ((v as f64 - lo) / range) as f32
        } else {
            0.0
        };
        for k in 0..3 {
            rgb[k * n + i] = t;
        }
    }
    let out = f
        .lock()
        .map_err(|_| anyhow::anyhow!("model lock poisoned"))?
        .infer(w, h, &rgb, &hole)?;
    Ok(own_pixels(m, c, win)
        .into_iter()
        .map(|i| {
            let t = (out[i] + out[n + i] + out[2 * n + i]) as f64 / 3.0;
            (lo + t.clamp(0.0, 1.0) * range) as f32
        })
        .collect())
}
