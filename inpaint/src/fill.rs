//! Seam-free inpainting of a mosaic: every connected masked component is filled once, on
//! a crop of the global raster around it, so every patch that sees the component later
//! receives the identical result.
//!
//! A [`Mosaic`] is the global raster of a scene (or a single image): colour, height and the
//! fill mask. [`inpaint_mosaic`] labels its 8-connected masked components, fills the
//! heights of each component (harmonic, biharmonic or a model) on a small crop, writes
//! them back, then fills the colours of each component (PatchMatch, optionally guided by
//! the inpainted heights, or a model) on a larger context crop. Components are
//! independent, so they run in parallel, and each writes only its own pixels: the result
//! does not depend on the thread count.
//!
//! Boundary rules of the height fill, per component: known heights 4-adjacent to the
//! component are its Dirichlet boundary. Pixels of *other* masked components inside the
//! crop are never used as boundary values (they are occluders). A NaN height (no surface)
//! on the boundary is left out of the stencil by default ([`NanBorder::Ignore`]: zero-flux
//! boundary) or refused with [`NanBorder::Error`]; ignored pixels
//! keep their NaN, since pixels outside the mask are never changed.

pub use crate::holes::{Component, Crop, Mosaic, Window, components, components_by};
use crate::onnx_fill::OnnxFiller;
use crate::patchmatch;
use crate::solve;
use std::sync::Mutex;

/// How heights are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HeightMethod {
    #[default]
    Harmonic,
    Biharmonic,
    Onnx,
}

/// How colours are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorMethod {
    PatchMatch,
    Onnx,
}

/// What a NaN height on a component's boundary means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NanBorder {
    Error,
    Ignore,
}

/// Options of [`inpaint_mosaic`].
#[derive(Debug)]
pub struct Options<'a> {
    pub height: HeightMethod,
    pub color: ColorMethod,
    pub patchmatch: patchmatch::Params,
    /// Weight of the inpainted height as a PatchMatch guide channel, in colour levels per
    /// metre; `None` = unguided.
    pub guide_height: Option<f32>,
    pub nan_border: NanBorder,
    /// Built steps: where a component's border heights form two levels at least this far
    /// apart (metres) that meet at a sharp wall, the hole is cut along the wall and each
    /// side filled from its own level, its colour copied from its own surface
    /// ([`crate::step`]); `None` = one smooth fill from every border height.
    pub step_split: Option<f64>,
    /// Region ids per mosaic pixel that split the mask into separately filled regions
    /// ([`components_by`]); `None` = connected components of the mask.
    pub regions: Option<&'a [u16]>,
    pub height_model: Option<&'a Mutex<OnnxFiller>>,
    pub color_model: Option<&'a Mutex<OnnxFiller>>,
    /// Fill colour (true) and height (true); a pass that is off leaves its layer unchanged.
    pub do_color: bool,
    pub do_height: bool,
    /// Advanced once per component and pass; its length is set here.
    pub progress: Option<indicatif::ProgressBar>,
    /// Global pixel (0, 0) of the mosaic on a lattice anchored at the scene frame's origin
    /// (`round(x0/gsd)`, `round(−y0/gsd)`): components are seeded from their position on
    /// it, so one region of a sharded run fills a component exactly as the whole run does
    /// (`deocclude::regions`).
    pub lattice_origin: (i64, i64),
    /// A region's core grown by [`CORE_REACH_M`], in global pixels `[x0, y0, x1, y1)` of
    /// the mosaic: only the components with a pixel in it are filled, the others keep the
    /// input (`docs/scale.md`). `None` fills every component.
    pub fill_rect: Option<[usize; 4]>,
}

/// How far outside a region's core (metres) the mesh stages read the inpainted rasters:
/// a triangle the core owns reaches past it by its own extent, a merge moves a vertex by
/// up to two merge distances, and the bake's feather and bilinear taps add a pixel or two.
/// Components within this of the core are filled; the rest are another region's.
pub const CORE_REACH_M: f64 = 5.0;

/// Does a component with these pixels (global indices `y·w + x`) reach `rect`?
pub(crate) fn reaches(rect: Option<[usize; 4]>, w: usize, pixels: &[usize]) -> bool {
    rect.is_none_or(|[x0, y0, x1, y1]| {
        pixels.iter().any(|&p| {
            let (x, y) = (p % w, p / w);
            x >= x0 && x < x1 && y >= y0 && y < y1
        })
    })
}

impl Default for Options<'_> {
    fn default() -> Self {
        Options {
            height: HeightMethod::default(),
            color: ColorMethod::PatchMatch,
            patchmatch: patchmatch::Params::default(),
            guide_height: None,
            nan_border: NanBorder::Ignore,
            step_split: Some(crate::step::MIN_STEP_M),
            regions: None,
            height_model: None,
            color_model: None,
            do_color: true,
            do_height: true,
            progress: None,
            lattice_origin: (0, 0),
            fill_rect: None,
        }
    }
}

/// A failure at one component, located by its first global pixel.
#[derive(Debug, Clone)]
pub struct FillError {
    pub gx: usize,
    pub gy: usize,
    pub what: &'static str,
    pub msg: String,
}

impl std::fmt::Display for FillError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} fill of the masked region at global pixel ({}, {}): {}",
            self.what, self.gx, self.gy, self.msg
        )
    }
}

impl std::error::Error for FillError {}

/// Context margin of the colour crop: about the hole's size, within limits, and never
/// less than the step analysis reads ([`step_partition`]).
pub(crate) fn color_margin(c: &Component, patch: usize) -> usize {
    c.side().clamp((4 * patch).max(crate::step::CONTEXT), 160)
}

/// Guide-channel difference between two surfaces, in colour levels: a pixel whose
/// surface differs costs as much as ~58 levels in each channel.
const LABEL_GUIDE: f32 = 100.0;

/// Counts of what [`inpaint_mosaic`] did.
#[derive(Debug, Clone, Copy, Default)]
pub struct FillStats {
    /// Components filled, and those left as they were because they do not reach a
    /// region's core ([`Options::fill_rect`]).
    pub components: usize,
    pub components_outside_core: usize,
    pub pixels: usize,
    pub solver_iterations_max: usize,
}

/// Fills every masked pixel of `m` in place (see the module doc).
pub fn inpaint_mosaic(m: &mut Mosaic, opts: &Options) -> Result<FillStats, FillError> {
    let mut comps = components_by(m.w, m.h, &m.mask, opts.regions);
    let all = comps.len();
    comps.retain(|c| reaches(opts.fill_rect, m.w, &c.pixels));
    let mut stats = FillStats {
        components: comps.len(),
        components_outside_core: all - comps.len(),
        pixels: comps.iter().map(|c| c.pixels.len()).sum(),
        ..Default::default()
    };
    if comps.is_empty() {
        return Ok(stats);
    }
    let tick = || {
        if let Some(pb) = &opts.progress {
            pb.inc(1);
        }
    };
    if let Some(pb) = &opts.progress {
        pb.set_length((comps.len() * (opts.do_height as usize + opts.do_color as usize)) as u64);
    }
    if opts.do_height {
        let crop = Crop::whole(m);
        let order = largest_first(&comps, |c| height_window(c, opts, m.w, m.h).area());
        let results = in_order_of(
            &order,
            claim_in_order(&order, |i| {
                let r = fill_height(&crop, &comps[i], opts);
                tick();
                r
            }),
        );
        for (c, r) in comps.iter().zip(results) {
            let (vals, iters) = r?;
            stats.solver_iterations_max = stats.solver_iterations_max.max(iters);
            for (&p, v) in c.pixels.iter().zip(vals) {
                m.height[p] = v;
            }
        }
    }
    if opts.do_color {
        let crop = Crop::whole(m);
        let order = largest_first(&comps, |c| color_window(c, opts, m.w, m.h).area());
        let results = in_order_of(
            &order,
            claim_in_order(&order, |i| {
                let c = &comps[i];
                fill_color(&crop, c, opts, color_margin(c, opts.patchmatch.patch))
            }),
        );
        for (c, r) in comps.iter().zip(results) {
            let ColorFill::Filled(vals) = r? else {
                unreachable!("the whole mosaic holds every window");
            };
            for (&p, v) in c.pixels.iter().zip(vals) {
                m.rgb[p] = v;
            }
        }
    }
    Ok(stats)
}

/// Indices of `items`, largest `size` first (ties in item order).
pub(crate) fn largest_first<T>(items: &[T], size: impl Fn(&T) -> usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(size(&items[i])), i));
    order
}

/// Runs `f(i)` for every `i` of `order` on the current rayon pool, each worker taking the
/// next item of `order` as soon as it is free; results in the order of `order`. With the
/// largest items first this is longest-processing-time scheduling: a parallel iterator
/// splits the list into ranges up front, and a large component left at the end of one
/// range keeps that worker busy while the others idle (2 threads gave only ~1.6× on the
/// bench's 61 components). Each item's result does not depend on the worker that ran it.
pub(crate) fn claim_in_order<T: Send>(order: &[usize], f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<T>>> = order.iter().map(|_| Mutex::new(None)).collect();
    let workers = rayon::current_num_threads().min(order.len());
    rayon::scope(|s| {
        for _ in 0..workers {
            s.spawn(|_| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    let r = f(i);
                    *slots[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                }
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every item ran")
        })
        .collect()
}

/// `results[k]` belongs to item `order[k]`: back into item order.
fn in_order_of<T>(order: &[usize], results: Vec<T>) -> Vec<T> {
    let mut out: Vec<Option<T>> = (0..order.len()).map(|_| None).collect();
    for (&i, r) in order.iter().zip(results) {
        out[i] = Some(r);
    }
    out.into_iter().map(|r| r.expect("a permutation")).collect()
}

/// The window [`fill_height`] reads around `c` on a `gw × gh` mosaic.
pub fn height_window(c: &Component, opts: &Options, gw: usize, gh: usize) -> Window {
    if opts.height == HeightMethod::Onnx {
        Window::around(c, c.side().clamp(16, 128), gw, gh)
    } else if opts.step_split.is_some() {
        // The step analysis reads the walls around the hole.
        Window::around(c, crate::step::CONTEXT, gw, gh)
    } else {
        Window::around(c, 3, gw, gh)
    }
}

/// The built step under `c`, if any ([`crate::step::analyse`] on the known heights of
/// the window [`crate::step::CONTEXT`] px around it, which `cr` must hold), with that
/// window. Only unmasked pixels are read, so the height and the colour pass, which see
/// different masked heights, find the same partition.
pub(crate) fn step_partition(
    cr: &Crop,
    c: &Component,
    min_step: f64,
) -> Option<(Window, crate::step::Partition)> {
    let win = Window::around(c, crate::step::CONTEXT, cr.gw, cr.gh);
    let (w, h) = (win.w(), win.h());
    let mut known = vec![f64::NAN; w * h];
    for (y, row) in known.chunks_exact_mut(w).enumerate() {
        let p0 = cr.at(win.x0, win.y0 + y);
        let (hs, ms) = (&cr.m.height[p0..p0 + w], &cr.m.mask[p0..p0 + w]);
        for ((v, &hp), &mp) in row.iter_mut().zip(hs).zip(ms) {
            if !mp {
                *v = hp as f64;
            }
        }
    }
    let mut hole = vec![false; w * h];
    for &p in &c.pixels {
        hole[win.local(p, cr.gw)] = true;
    }
    crate::step::analyse(w, h, &known, &hole, min_step).map(|part| (win, part))
}

/// The window [`fill_color`] reads first around `c` on a `gw × gh` mosaic (it may widen).
pub fn color_window(c: &Component, opts: &Options, gw: usize, gh: usize) -> Window {
    Window::around(c, color_margin(c, opts.patchmatch.patch), gw, gh)
}

/// Fills the heights of component `c` (in global pixel indices) from `cr`, which must
/// hold [`height_window`]. The other masked pixels of the window are left out of the
/// boundary (they are occluders too).
pub fn fill_height(
    cr: &Crop,
    c: &Component,
    opts: &Options,
) -> Result<(Vec<f32>, usize), FillError> {
    let (gw, gh) = (cr.gw, cr.gh);
    let m = cr.m;
    let (gx, gy) = c.first(gw);
    let err = |msg: String| FillError {
        gx,
        gy,
        what: "height",
        msg,
    };
    // The mask border: known pixels 4-adjacent to the component.
    let mut border_ok = false;
    for &p in &c.pixels {
        let (x, y) = (p % gw, p / gw);
        for (nx, ny) in [
            (x.wrapping_sub(1), y),
            (x + 1, y),
            (x, y.wrapping_sub(1)),
            (x, y + 1),
        ] {
            if nx >= gw || ny >= gh {
                continue;
            }
            let q = cr.at(nx, ny);
            if m.mask[q] {
                continue;
            }
            if m.height[q].is_nan() {
                if opts.nan_border == NanBorder::Error {
                    return Err(err(format!(
                        "the height at global pixel ({nx}, {ny}) next to the mask is NaN (no \
                         surface); grow the mask over it or pass --nan-border ignore"
                    )));
                }
            } else {
                border_ok = true;
            }
        }
    }
    if !border_ok {
        return Err(err(
            "no known height around it (the whole neighbourhood is masked or has no surface): \
             nothing to fill from"
                .into(),
        ));
    }
    if opts.height == HeightMethod::Onnx {
        let model = opts
            .height_model
            .ok_or_else(|| err("--height-method onnx needs --height-model".into()))?;
        let win = height_window(c, opts, gw, gh);
        let (lm, lc, lw) = cr.localized(c, &win);
        return crate::onnx_fill::fill_height(model, &lm, &lc, &lw)
            .map(|v| (v, 0))
            .map_err(|e| err(format!("{e:#}")));
    }
    // The solve reads the component's box plus 3 px: with or without the wider context
    // of the step analysis, a fill without a step is the same as before.
    let win = Window::around(c, 3, gw, gh);
    let (cw, ch) = (win.w(), win.h());
    let order = match opts.height {
        HeightMethod::Biharmonic => solve::Order::Biharmonic,
        _ => solve::Order::Harmonic,
    };
    // `level`: fill only the component's pixels on that side of the step, from the known
    // pixels of that level (the other side and the wall's ramp drop out: zero flux).
    let solve_with = |level: Option<(u8, &Window, &crate::step::Partition)>| {
        let mut vals = vec![f64::NAN; cw * ch];
        let mut unknown = vec![false; cw * ch];
        for (y, row) in vals.chunks_exact_mut(cw).enumerate() {
            let p0 = cr.at(win.x0, win.y0 + y);
            let (hs, ms) = (&m.height[p0..p0 + cw], &m.mask[p0..p0 + cw]);
            for ((v, &hp), &mp) in row.iter_mut().zip(hs).zip(ms) {
                if !mp && level.is_none_or(|(l, _, pt)| pt.level_of(hp as f64) == l) {
                    *v = hp as f64;
                }
            }
        }
        let mut any = false;
        for &p in &c.pixels {
            if let Some((l, aw, pt)) = level
                && pt.side[aw.local(p, gw)] != l
            {
                continue;
            }
            let i = win.local(p, gw);
            unknown[i] = true;
            vals[i] = 0.0;
            any = true;
        }
        if !any {
            return Ok((vals, solve::SolveStats::default()));
        }
        solve::fill(cw, ch, &mut vals, &unknown, order).map(|s| (vals, s))
    };
    let stepped = opts.step_split.and_then(|d| {
        let (aw, part) = step_partition(cr, c, d)?;
        let (lo, lo_s) = solve_with(Some((0, &aw, &part))).ok()?;
        let (hi, hi_s) = solve_with(Some((1, &aw, &part))).ok()?;
        let vals: Vec<f64> = (0..cw * ch)
            .map(|i| if lo[i].is_nan() { hi[i] } else { lo[i] })
            .collect();
        let mut s = lo_s;
        s.iterations = s.iterations.max(hi_s.iterations);
        // A side whose pixels the solver left without a value (no boundary reached
        // them): the plain fill.
        c.pixels
            .iter()
            .all(|&p| vals[win.local(p, gw)].is_finite())
            .then_some((vals, s))
    });
    // A side with nothing to fill from (every border pixel of it on the other level, or
    // the ramp): then the plain boundary it is.
    let (vals, s) = match stepped {
        Some(r) => r,
        None => solve_with(None).map_err(|e| err(e.to_string()))?,
    };
    let out = c
        .pixels
        .iter()
        .map(|&p| vals[win.local(p, gw)] as f32)
        .collect();
    Ok((out, s.iterations))
}

/// What [`fill_color`] gave.
#[derive(Debug)]
pub enum ColorFill {
    /// The colours of the component's pixels, in its pixel order.
    Filled(Vec<[u8; 3]>),
    /// The context must widen to `margin` (window `win`), which the crop does not hold:
    /// call again with a crop holding `win`.
    Wider { margin: usize, win: Window },
}

/// Fills the colours of `c` (global pixel indices) from `cr`, starting with context
/// margin `margin` ([`color_margin`] the first time; the crop must hold that window).
pub fn fill_color(
    cr: &Crop,
    c: &Component,
    opts: &Options,
    margin: usize,
) -> Result<ColorFill, FillError> {
    let (gw, gh) = (cr.gw, cr.gh);
    let (gx, gy) = c.first(gw);
    let err = |msg: String| FillError {
        gx,
        gy,
        what: "color",
        msg,
    };
    let mut margin = margin;
    let held = cr.window();
    if opts.color == ColorMethod::Onnx {
        let win = Window::around(c, margin, gw, gh);
        if !held.contains(&win) {
            return Ok(ColorFill::Wider { margin, win });
        }
        let model = opts
            .color_model
            .ok_or_else(|| err("--color-method onnx needs --color-model".into()))?;
        let (lm, lc, lw) = cr.localized(c, &win);
        return crate::onnx_fill::fill_color(model, &lm, &lc, &lw)
            .map(ColorFill::Filled)
            .map_err(|e| err(format!("{e:#}")));
    }
    // A hole inside a wider masked area (a container yard with its shadows) can have no
    // fully known patch within the usual margin: widen the context until it has one, or
    // until it is the whole mosaic. Deterministic, so the result still does not depend on
    // the thread count.
    loop {
        let win = Window::around(c, margin, gw, gh);
        if !held.contains(&win) {
            return Ok(ColorFill::Wider { margin, win });
        }
        match complete_in(cr, c, opts, &win) {
            Ok(v) => return Ok(ColorFill::Filled(v)),
            Err(patchmatch::CompleteError::NoSource) if win.w() < gw || win.h() < gh => {
                margin *= 2;
            }
            Err(e) => return Err(err(e.to_string())),
        }
    }
}

/// PatchMatch completion of one component on the window `win` of `cr`.
fn complete_in(
    cr: &Crop,
    c: &Component,
    opts: &Options,
    win: &Window,
) -> Result<Vec<[u8; 3]>, patchmatch::CompleteError> {
    let m = cr.m;
    let (cw, ch) = (win.w(), win.h());
    let mut rgb = vec![0.0f32; 3 * cw * ch];
    let mut hole = vec![false; cw * ch];
    for i in 0..cw * ch {
        let (x, y) = win.xy(i);
        let p = cr.at(x, y);
        let v = m.rgb[p];
        rgb[3 * i] = v[0] as f32;
        rgb[3 * i + 1] = v[1] as f32;
        rgb[3 * i + 2] = v[2] as f32;
        // No surface (the black background around a mesh) is no source of texture: it is
        // completed along with the hole and never copied back.
        hole[i] = m.mask[p] || m.height[p].is_nan();
    }
    // A built step under the hole: every pixel's surface, hard constraints of the copy.
    let labels = opts.step_split.and_then(|d| {
        let (aw, part) = step_partition(cr, c, d)?;
        let mut lab: Vec<u8> = (0..cw * ch)
            .map(|i| {
                let (x, y) = win.xy(i);
                let p = cr.at(x, y);
                if m.mask[p] || m.height[p].is_nan() {
                    patchmatch::NO_LABEL
                } else {
                    part.level_of(m.height[p] as f64)
                }
            })
            .collect();
        for &p in &c.pixels {
            lab[win.local(p, cr.gw)] = part.side[aw.local(p, cr.gw)];
        }
        Some(lab)
    });
    let mut guide = opts.guide_height.map(|k| {
        let g: Vec<f32> = (0..cw * ch)
            .map(|i| {
                let (x, y) = win.xy(i);
                m.height[cr.at(x, y)]
            })
            .collect();
        let finite: Vec<f32> = g.iter().copied().filter(|v| v.is_finite()).collect();
        let mean = if finite.is_empty() {
            0.0
        } else {
            finite.iter().map(|&v| v as f64).sum::<f64>() / finite.len() as f64
        } as f32;
        g.into_iter()
            .map(|v| if v.is_finite() { (v - mean) * k } else { 0.0 })
            .collect::<Vec<f32>>()
    });
    if let Some(lab) = &labels {
        // The labels as a guide channel too: sources whose surfaces lie like the target's
        // (the wall's edge at the same place in the patch) match first.
        let g = guide.get_or_insert_with(|| vec![0.0; cw * ch]);
        for (v, &l) in g.iter_mut().zip(lab) {
            *v += LABEL_GUIDE
                * match l {
                    0 => 0.0,
                    1 => 1.0,
                    _ => 0.5,
                };
        }
    }
    let mut params = opts.patchmatch;
    let (gx, gy) = c.first(cr.gw);
    let (ax, ay) = (
        gx as i64 + opts.lattice_origin.0,
        gy as i64 + opts.lattice_origin.1,
    );
    params.seed ^=
        (((ay as u64) << 32) ^ (ax as u64 & 0xffff_ffff)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    patchmatch::complete_labelled(
        cw,
        ch,
        &mut rgb,
        &hole,
        guide.as_deref(),
        labels.as_deref(),
        &params,
    )?;
    Ok(c.pixels
        .iter()
        .map(|&p| {
            let i = win.local(p, cr.gw);
            [0, 1, 2].map(|k| rgb[3 * i + k].round().clamp(0.0, 255.0) as u8)
        })
        .collect())
}
