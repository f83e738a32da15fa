//! Streamed inpainting: the scene's masked components filled patch by patch, in memory
//! bounded by a work-window budget plus what the mask itself needs, whatever the scene's
//! area (issue 9).
//!
//! [`fill::inpaint_mosaic`] needs the whole mosaic (colour, height, mask and a label for
//! every global pixel). This driver gives byte-identical results without it:
//!
//! 1. **Masks** are read patch by patch (a few at a time) and kept as runs of the owner
//!    rule's global mask ([`mosaic::owned_rect`], the rectangle of pixels [`mosaic::locate`]
//!    names a patch for), each run with its instance id. Connected components (split by
//!    instance ids as [`crate::holes::components_by`] does) are found by union-find on the runs.
//!    Masked pixels a patch marks but does not own are kept as runs too (they are written
//!    from the owner's input, as the mosaic did).
//! 2. **Heights**: components are grouped into batches whose windows
//!    ([`fill::height_window`]) together span at most `window_px` global pixels; each
//!    batch gets one crop of the mosaic (its windows' bounding box), assembled from the
//!    owned rectangles of the patches it meets through a small LRU cache of decoded
//!    patches, with every masked pixel marked as in the global mosaic. The fill code is
//!    the same ([`fill::fill_height`] on a [`Crop`]); the results are kept per component.
//! 3. **Colours** the same way ([`fill::color_window`]), the crop's masked heights taken
//!    from step 2, so a guided PatchMatch sees exactly what it saw on the mosaic. A
//!    context that must widen past its crop (a hole with no fully known patch near it) is
//!    filled again on a crop of its widened window.
//! 4. [`Filled::value`] answers the write pass: the filled value of a masked pixel.
//!
//! A component whose window alone exceeds the budget gets a crop of its own: the budget
//! is exceeded by that one component (counted in [`StreamStats::over_budget`]).

use crate::fill::{self, ColorFill, FillError, FillStats, Options};
use crate::holes::{self, Component, Crop, Mosaic, Window};
use deocclude::grid::Grid;
use deocclude::labels::{Comps, Run, Runs, run_components};
use deocclude::mosaic;
use deocclude::raster::{Gray16Image, HeightMap};
use image::{GrayImage, RgbImage};
use rayon::prelude::*;
use std::sync::Arc;

/// Where the streamed driver reads patches from (patch index = `row·cols + col`).
pub trait Source: Sync {
    fn grid(&self) -> Grid;
    /// The fill mask (>= 128 = fill) of a patch and, when regions are used, its instance
    /// ids; both patch-sized.
    fn masks(&self, i: usize) -> anyhow::Result<(GrayImage, Option<Gray16Image>)>;
    /// Colour and height of a patch, patch-sized.
    fn layers(&self, i: usize) -> anyhow::Result<(RgbImage, HeightMap)>;
}

/// Limits of a streamed run.
#[derive(Debug, Clone, Copy)]
pub struct Budget {
    /// Most global pixels in one batch's crop (12 bytes each while it is held).
    pub window_px: usize,
    /// Most decoded patches (colour + height) held at once, in the cache or being read.
    pub cache_patches: usize,
}

impl Default for Budget {
    fn default() -> Self {
        Budget {
            window_px: 2048 * 2048,
            cache_patches: 4,
        }
    }
}

/// What the streamed driver did, for tests and the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub runs: usize,
    pub height_batches: usize,
    pub color_batches: usize,
    /// Components whose window alone exceeded the budget (each got its own crop).
    pub over_budget: usize,
    /// Colour fills whose context widened past their batch's crop.
    pub widened: usize,
    pub largest_crop_px: usize,
    /// The most window pixels filled at once (a wave of [`in_waves`]).
    pub max_fill_px: usize,
    /// Patches decoded (colour + height), cache hits, and the most held at once.
    pub decodes: usize,
    pub cache_hits: usize,
    pub max_held: usize,
}

/// A failure of the streamed run.
#[derive(Debug)]
pub enum StreamError {
    Read(anyhow::Error),
    Fill(FillError),
}

/// Row `y`, columns `[x0, x1)` of the global lattice.
type Span = (usize, usize, usize);

/// A decoded patch.
struct Decoded {
    rgb: RgbImage,
    height: HeightMap,
}

/// A least-recently-used cache of decoded patches, capped by count.
struct Cache<'s, S: Source + ?Sized> {
    src: &'s S,
    cap: usize,
    /// Least recently used first.
    held: Vec<(usize, Arc<Decoded>)>,
    stats: StreamStats,
}

impl<S: Source + ?Sized> Cache<'_, S> {
    /// Calls `f` with every patch of `list`: cached ones first, the rest decoded a few at
    /// a time (evicting the least recently used so that at most `cap` are ever held).
    fn visit(
        &mut self,
        list: &[usize],
        mut f: impl FnMut(usize, &Decoded),
    ) -> Result<(), StreamError> {
        let mut missing = vec![];
        for &i in list {
            match self.held.iter().position(|(j, _)| *j == i) {
                Some(k) => {
                    let e = self.held.remove(k);
                    f(i, &e.1);
                    self.held.push(e);
                    self.stats.cache_hits += 1;
                }
                None => missing.push(i),
            }
        }
        let chunk = rayon::current_num_threads().clamp(1, self.cap);
        for part in missing.chunks(chunk) {
            let room = self.cap.saturating_sub(part.len());
            if self.held.len() > room {
                self.held.drain(..self.held.len() - room);
            }
            let src = self.src;
            let got = part
                .par_iter()
                .map(|&i| {
                    let (rgb, height) = src.layers(i).map_err(StreamError::Read)?;
                    Ok((i, Arc::new(Decoded { rgb, height })))
                })
                .collect::<Result<Vec<_>, StreamError>>()?;
            self.stats.decodes += got.len();
            self.stats.max_held = self.stats.max_held.max(self.held.len() + got.len());
            for (i, d) in got {
                f(i, &d);
                self.held.push((i, d));
            }
        }
        Ok(())
    }
}

/// The fill results, kept per masked pixel: what the write pass pastes.
pub struct Filled {
    gw: usize,
    runs: Runs,
    comps: Comps,
    height: Vec<Vec<f32>>,
    rgb: Vec<Vec<[u8; 3]>>,
    /// Pixels some patch masks whose owner does not: global index, the owner's input.
    foreign: Vec<(u64, [u8; 3], f32)>,
}

impl Filled {
    /// The filled mosaic's colour and height at global `(x, y)`, for a pixel that some
    /// patch's mask marks: the fill where the owner-rule mask holds it, else the
    /// owner's input (as the mosaic held it).
    pub fn value(&self, x: usize, y: usize) -> ([u8; 3], f32) {
        if let Some(r) = self.runs.find(x as u32, y) {
            let k = self.comps.run_comp[r] as usize;
            let o = self.comps.run_off[r] as usize + x - self.runs.runs[r].x0 as usize;
            // An unfilled component (outside a region's core) is among `foreign`.
            if !self.rgb[k].is_empty() {
                return (self.rgb[k][o], self.height[k][o]);
            }
        }
        let g = (y * self.gw + x) as u64;
        match self.foreign.binary_search_by_key(&g, |f| f.0) {
            Ok(k) => (self.foreign[k].1, self.foreign[k].2),
            Err(_) => ([0; 3], f32::NAN),
        }
    }
    /// Masked pixels of the owner-rule mask.
    pub fn masked(&self) -> usize {
        self.runs.runs.iter().map(|r| (r.x1 - r.x0) as usize).sum()
    }
}

/// Groups components (in an order that keeps neighbours together) into batches whose
/// windows' bounding box spans at most `budget` pixels; a component over the budget on
/// its own is a batch of its own.
fn batches(
    items: &[(u32, Window)],
    budget: usize,
    stats: &mut StreamStats,
) -> Vec<(Window, Vec<(u32, Window)>)> {
    let tile = ((budget as f64).sqrt() as usize / 2).max(16);
    let mut order: Vec<&(u32, Window)> = items.iter().collect();
    order.sort_by_key(|(k, w)| ((w.y0 + w.y1) / 2 / tile, (w.x0 + w.x1) / 2 / tile, *k));
    let mut out: Vec<(Window, Vec<(u32, Window)>)> = vec![];
    for &&(k, w) in &order {
        if w.area() > budget {
            stats.over_budget += 1;
        }
        match out.last_mut() {
            Some((u, list)) if u.union(&w).area() <= budget => {
                *u = u.union(&w);
                list.push((k, w));
            }
            _ => out.push((w, vec![(k, w)])),
        }
    }
    out
}

/// Runs `f` on every item of a batch, in parallel but in waves whose windows together
/// span at most `budget` pixels (an item over it alone), largest first: the fills'
/// working sets (PatchMatch's ~250 bytes per window pixel) in flight at once are then
/// bounded by the budget too. Results in item order.
fn in_waves<T: Send>(
    items: &[(u32, Window)],
    budget: usize,
    stats: &mut StreamStats,
    f: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let order = fill::largest_first(items, |it| it.1.area());
    let mut out: Vec<Option<T>> = (0..items.len()).map(|_| None).collect();
    let mut at = 0;
    while at < order.len() {
        let mut end = at + 1;
        let mut sum = items[order[at]].1.area();
        while end < order.len() && sum + items[order[end]].1.area() <= budget {
            sum += items[order[end]].1.area();
            end += 1;
        }
        stats.max_fill_px = stats.max_fill_px.max(sum);
        let wave = &order[at..end];
        let got: Vec<T> = fill::claim_in_order(wave, &f);
        for (&i, r) in wave.iter().zip(got) {
            out[i] = Some(r);
        }
        at = end;
    }
    out.into_iter()
        .map(|r| r.expect("every item ran"))
        .collect()
}

/// The driver's state between passes.
struct Driver<'s, S: Source + ?Sized> {
    grid: Grid,
    /// Every patch's owned rectangle ([`mosaic::owned_rect`]), row-major.
    owned: Vec<(u64, u64, u64, u64)>,
    runs: Runs,
    comps: Comps,
    cache: Cache<'s, S>,
}

impl<S: Source + ?Sized> Driver<'_, S> {
    /// The mosaic on `u`: inputs through the owner rule, the mask from the runs, and (for
    /// the colour pass) the masked heights from `heights`.
    fn crop(&mut self, u: &Window, heights: Option<&[Vec<f32>]>) -> Result<Mosaic, StreamError> {
        let (w, h) = (u.w(), u.h());
        self.cache.stats.largest_crop_px = self.cache.stats.largest_crop_px.max(w * h);
        let mut m = Mosaic {
            w,
            h,
            rgb: vec![[0; 3]; w * h],
            height: vec![f32::NAN; w * h],
            mask: vec![false; w * h],
        };
        let g = self.grid;
        let mut rects = vec![];
        for (i, &(c0, c1, r0, r1)) in self.owned.iter().enumerate() {
            let (c0, c1) = ((c0 as usize).max(u.x0), (c1 as usize).min(u.x1));
            let (r0, r1) = ((r0 as usize).max(u.y0), (r1 as usize).min(u.y1));
            if c0 < c1 && r0 < r1 {
                rects.push((i, (c0, c1, r0, r1)));
            }
        }
        let list: Vec<usize> = rects.iter().map(|r| r.0).collect();
        self.cache.visit(&list, |i, d| {
            let &(_, (c0, c1, r0, r1)) = rects.iter().find(|r| r.0 == i).unwrap();
            let (ox, oy) = g.patch_origin_px(i as u32 / g.cols, i as u32 % g.cols);
            let (ox, oy) = (ox as usize, oy as usize);
            let n = g.patch_size as usize;
            for gy in r0..r1 {
                let at = (gy - u.y0) * w + c0 - u.x0;
                let src = (gy - oy) * n + c0 - ox;
                let len = c1 - c0;
                m.height[at..at + len].copy_from_slice(&d.height.data[src..src + len]);
                let rgb = &d.rgb.as_raw()[3 * src..3 * (src + len)];
                for (dst, px) in m.rgb[at..at + len].iter_mut().zip(rgb.chunks_exact(3)) {
                    *dst = [px[0], px[1], px[2]];
                }
            }
        })?;
        for gy in u.y0..u.y1 {
            let (from, to) = (
                self.runs.first_after(gy, u.x0 as u32),
                self.runs.row_start[gy + 1],
            );
            for r in from..to {
                let run = self.runs.runs[r];
                if run.x0 as usize >= u.x1 {
                    break;
                }
                let (x0, x1) = ((run.x0 as usize).max(u.x0), (run.x1 as usize).min(u.x1));
                let at = (gy - u.y0) * w;
                m.mask[at + x0 - u.x0..at + x1 - u.x0].fill(true);
                // An unfilled component (outside a region's core) keeps its input height.
                if let Some(hs) = heights
                    && !hs[self.comps.run_comp[r] as usize].is_empty()
                {
                    let k = self.comps.run_comp[r] as usize;
                    let o = self.comps.run_off[r] as usize + x0 - run.x0 as usize;
                    m.height[at + x0 - u.x0..at + x1 - u.x0]
                        .copy_from_slice(&hs[k][o..o + x1 - x0]);
                }
            }
        }
        Ok(m)
    }
}

/// Fills every masked component of the scene `src` (see the module doc). `opts.regions`
/// is ignored: with `regions`, the instance ids of [`Source::masks`] split components.
pub fn inpaint_streamed<S: Source + ?Sized>(
    src: &S,
    opts: &Options,
    budget: Budget,
    regions: bool,
    reading: Option<&indicatif::ProgressBar>,
) -> Result<(Filled, FillStats, StreamStats), StreamError> {
    let grid = src.grid();
    let (gw, gh) = grid.global_size();
    let (gw, gh) = (gw as usize, gh as usize);
    let n = grid.patch_size as usize;
    let count = grid.patch_count();
    // Pass 1: the masks, a few patches at a time.
    let mut owned: Vec<Run> = vec![];
    let mut claims: Vec<Run> = vec![];
    let chunk = rayon::current_num_threads().max(1);
    let idx: Vec<usize> = (0..count).collect();
    for part in idx.chunks(chunk) {
        let got = part
            .par_iter()
            .map(|&i| -> Result<(Vec<Run>, Vec<Run>), StreamError> {
                let (mask, ids) = src.masks(i).map_err(StreamError::Read)?;
                let (row, col) = (i as u32 / grid.cols, i as u32 % grid.cols);
                let (ox, oy) = grid.patch_origin_px(row, col);
                let (c0, c1, r0, r1) = mosaic::owned_rect(&grid, row, col);
                let (mut own, mut claim) = (vec![], vec![]);
                for y in 0..n {
                    let gy = oy + y as u64;
                    let row_owned = (r0..r1).contains(&gy);
                    for x in 0..n {
                        if mask.get_pixel(x as u32, y as u32).0[0] < 128 {
                            continue;
                        }
                        let gx = ox + x as u64;
                        let is_own = row_owned && (c0..c1).contains(&gx);
                        let id = match (&ids, regions && is_own) {
                            (Some(ids), true) => ids.get_pixel(x as u32, y as u32).0[0],
                            _ => 0,
                        };
                        let list = if is_own { &mut own } else { &mut claim };
                        let (gx, gy) = (gx as u32, gy as u32);
                        match list.last_mut() {
                            Some(Run { y, x1, id: lid, .. })
                                if *y == gy && *x1 == gx && *lid == id =>
                            {
                                *x1 += 1
                            }
                            _ => list.push(Run {
                                y: gy,
                                x0: gx,
                                x1: gx + 1,
                                id,
                            }),
                        }
                    }
                }
                Ok((own, claim))
            })
            .collect::<Result<Vec<_>, StreamError>>()?;
        for (o, c) in got {
            owned.extend(o);
            claims.extend(c);
        }
        if let Some(pb) = reading {
            pb.inc(part.len() as u64);
        }
    }
    let runs = Runs::new(owned, gh, !regions);
    let claims = Runs::new(claims, gh, true);
    let comps = run_components(&runs, gw, gh, regions);
    let nc = comps.len();
    // A region fills only the components that reach its core (`Options::fill_rect`); the
    // others keep their input, read below like the pixels only a neighbour masks.
    let mut reach = vec![opts.fill_rect.is_none(); nc];
    if let Some([x0, y0, x1, y1]) = opts.fill_rect {
        for (r, run) in runs.runs.iter().enumerate() {
            let (y, a, b) = (run.y as usize, run.x0 as usize, run.x1 as usize);
            if y >= y0 && y < y1 && a < x1 && b > x0 {
                reach[comps.run_comp[r] as usize] = true;
            }
        }
    }
    let mut stats = FillStats {
        components: reach.iter().filter(|&&k| k).count(),
        components_outside_core: reach.iter().filter(|&&k| !k).count(),
        pixels: runs
            .runs
            .iter()
            .zip(&comps.run_comp)
            .filter(|(_, k)| reach[**k as usize])
            .map(|(r, _)| (r.x1 - r.x0) as usize)
            .sum(),
        ..Default::default()
    };
    let mut d = Driver {
        grid,
        owned: (0..count as u32)
            .map(|i| mosaic::owned_rect(&grid, i / grid.cols, i % grid.cols))
            .collect(),
        runs,
        comps,
        cache: Cache {
            src,
            cap: budget.cache_patches.max(1),
            held: vec![],
            stats: StreamStats::default(),
        },
    };
    d.cache.stats.runs = d.runs.runs.len();
    let tick = || {
        if let Some(pb) = &opts.progress {
            pb.inc(1);
        }
    };
    if let Some(pb) = &opts.progress {
        pb.set_length((nc * 2) as u64);
    }
    let mut heights: Vec<Vec<f32>> = vec![vec![]; nc];
    let mut rgbs: Vec<Vec<[u8; 3]>> = vec![vec![]; nc];
    if nc > 0 {
        // Heights.
        let items: Vec<(u32, Window)> = (0..nc)
            .filter(|&k| reach[k])
            .map(|k| {
                let c = holes::component(&d.comps, k, &d.runs, gw);
                (k as u32, fill::height_window(&c, opts, gw, gh))
            })
            .collect();
        let mut sst = d.cache.stats;
        let plan = batches(&items, budget.window_px, &mut sst);
        d.cache.stats = sst;
        d.cache.stats.height_batches = plan.len();
        let mut first_err: Option<(u32, FillError)> = None;
        for (u, list) in plan {
            let m = d.crop(&u, None)?;
            let comps: Vec<(u32, Component)> = list
                .iter()
                .map(|&(k, _)| (k, holes::component(&d.comps, k as usize, &d.runs, gw)))
                .collect();
            let crop = Crop {
                m: &m,
                x0: u.x0,
                y0: u.y0,
                gw,
                gh,
            };
            let res = in_waves(&list, budget.window_px, &mut d.cache.stats, |i| {
                let (_, c) = &comps[i];
                let r = fill::fill_height(&crop, c, opts);
                tick();
                r
            });
            for ((k, _), r) in comps.iter().zip(res) {
                match r {
                    Ok((v, it)) => {
                        stats.solver_iterations_max = stats.solver_iterations_max.max(it);
                        heights[*k as usize] = v;
                    }
                    Err(e) => {
                        if first_err.as_ref().is_none_or(|(j, _)| k < j) {
                            first_err = Some((*k, e));
                        }
                    }
                }
            }
        }
        if let Some((_, e)) = first_err {
            return Err(StreamError::Fill(e));
        }
        // Colours: a context that widened past its crop is done again on a wider one.
        let mut todo: Vec<(u32, usize, Window)> = (0..nc)
            .filter(|&k| reach[k])
            .map(|k| {
                let c = holes::component(&d.comps, k, &d.runs, gw);
                let margin = fill::color_margin(&c, opts.patchmatch.patch);
                (k as u32, margin, fill::color_window(&c, opts, gw, gh))
            })
            .collect();
        let mut first = true;
        while !todo.is_empty() {
            let margin_of: std::collections::HashMap<u32, usize> =
                todo.iter().map(|&(k, m, _)| (k, m)).collect();
            let items: Vec<(u32, Window)> = todo.iter().map(|&(k, _, w)| (k, w)).collect();
            let mut sst = d.cache.stats;
            let plan = batches(&items, budget.window_px, &mut sst);
            d.cache.stats = sst;
            d.cache.stats.color_batches += plan.len();
            let mut next = vec![];
            for (u, list) in plan {
                let m = d.crop(&u, Some(&heights))?;
                let crop = Crop {
                    m: &m,
                    x0: u.x0,
                    y0: u.y0,
                    gw,
                    gh,
                };
                let (runs, comps) = (&d.runs, &d.comps);
                let res = in_waves(&list, budget.window_px, &mut d.cache.stats, |i| {
                    let k = list[i].0;
                    let c = holes::component(comps, k as usize, runs, gw);
                    let r = fill::fill_color(&crop, &c, opts, margin_of[&k]);
                    if first {
                        tick();
                    }
                    r
                });
                for ((k, _), r) in list.iter().zip(res) {
                    match r {
                        Ok(ColorFill::Filled(v)) => rgbs[*k as usize] = v,
                        Ok(ColorFill::Wider { margin, win }) => {
                            d.cache.stats.widened += 1;
                            next.push((*k, margin, win));
                        }
                        Err(e) => {
                            if first_err.as_ref().is_none_or(|(j, _)| k < j) {
                                first_err = Some((*k, e));
                            }
                        }
                    }
                }
            }
            todo = next;
            first = false;
        }
        if let Some((_, e)) = first_err {
            return Err(StreamError::Fill(e));
        }
    }
    // Pixels a patch masks but their owner does not keep the owner's input, and so do the
    // components left unfilled.
    let mut want: Vec<Span> = d
        .runs
        .runs
        .iter()
        .zip(&d.comps.run_comp)
        .filter(|(_, k)| !reach[**k as usize])
        .map(|(r, _)| (r.y as usize, r.x0 as usize, r.x1 as usize))
        .collect();
    for y in 0..gh {
        for r in claims.row(y) {
            let mut x = r.x0;
            while x < r.x1 {
                if let Some(k) = d.runs.find(x, y) {
                    x = d.runs.runs[k].x1;
                    continue;
                }
                let end = d.runs.runs[d.runs.first_after(y, x)..d.runs.row_start[y + 1]]
                    .first()
                    .map_or(r.x1, |n| n.x0.min(r.x1));
                want.push((y, x as usize, end as usize));
                x = end;
            }
        }
    }
    let mut foreign = vec![];
    if !want.is_empty() {
        let mut by_patch: Vec<(usize, Vec<Span>)> = vec![];
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                let (c0, c1, r0, r1) = mosaic::owned_rect(&grid, row, col);
                let (c0, c1, r0, r1) = (c0 as usize, c1 as usize, r0 as usize, r1 as usize);
                let mine: Vec<_> = want
                    .iter()
                    .filter(|&&(y, x0, x1)| (r0..r1).contains(&y) && x0 < c1 && x1 > c0)
                    .map(|&(y, x0, x1)| (y, x0.max(c0), x1.min(c1)))
                    .collect();
                if !mine.is_empty() {
                    by_patch.push(((row * grid.cols + col) as usize, mine));
                }
            }
        }
        let list: Vec<usize> = by_patch.iter().map(|p| p.0).collect();
        d.cache.visit(&list, |i, p| {
            let (ox, oy) = grid.patch_origin_px(i as u32 / grid.cols, i as u32 % grid.cols);
            let (ox, oy) = (ox as usize, oy as usize);
            let spans = &by_patch.iter().find(|b| b.0 == i).unwrap().1;
            for &(y, x0, x1) in spans {
                for x in x0..x1 {
                    let (px, py) = ((x - ox) as u32, (y - oy) as u32);
                    foreign.push((
                        (y * gw + x) as u64,
                        p.rgb.get_pixel(px, py).0,
                        p.height.get(px, py),
                    ));
                }
            }
        })?;
        foreign.sort_unstable_by_key(|f| f.0);
    }
    let sstats = d.cache.stats;
    Ok((
        Filled {
            gw,
            runs: d.runs,
            comps: d.comps,
            height: heights,
            rgb: rgbs,
            foreign,
        },
        stats,
        sstats,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::grid::Bounds;
    use image::{Luma, Rgb};

    /// A scene in memory: patches cut from functions of the global pixel, with masks
    /// that disagree in the overlaps (a patch marks a few pixels its neighbour owns).
    struct Mem {
        grid: Grid,
        patches: Vec<(RgbImage, HeightMap, GrayImage, Gray16Image)>,
    }

    impl Source for Mem {
        fn grid(&self) -> Grid {
            self.grid
        }
        fn masks(&self, i: usize) -> anyhow::Result<(GrayImage, Option<Gray16Image>)> {
            Ok((self.patches[i].2.clone(), Some(self.patches[i].3.clone())))
        }
        fn layers(&self, i: usize) -> anyhow::Result<(RgbImage, HeightMap)> {
            Ok((self.patches[i].0.clone(), self.patches[i].1.clone()))
        }
    }

    fn hash(x: u32, y: u32) -> u32 {
        let mut h = x.wrapping_mul(0x9e37_79b1) ^ y.wrapping_mul(0x85eb_ca77);
        h ^= h >> 15;
        h.wrapping_mul(0xc2b2_ae3d) >> 7
    }

    fn scene() -> Mem {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 15.0,
            max_y: 11.0,
        };
        let grid = Grid::covering(&b, 0.1, 32, 0.5).unwrap();
        let disc = |x: u32, y: u32, cx: i64, cy: i64, r: i64| {
            (x as i64 - cx).pow(2) + (y as i64 - cy).pow(2) <= r * r
        };
        let cheb = |x: u32, y: u32| (x as i64 - 75).abs().max((y as i64 - 55).abs());
        // Id 0 = no instance; touching blobs of ids 1 and 2 split at x = 20; a blob of id
        // 3 enclosed by one of id 1 (nothing to fill it from on its own: kept whole); a
        // hole inside a wide masked ring (its colour context must widen).
        let id = |x: u32, y: u32| -> Option<u16> {
            let d = cheb(x, y);
            if d <= 3 || (7..=40).contains(&d) {
                Some(4)
            } else if disc(x, y, 20, 15, 9) {
                Some(if x < 20 { 1 } else { 2 })
            } else if disc(x, y, 20, 90, 3) {
                Some(3)
            } else if disc(x, y, 20, 90, 8) || disc(x, y, 140, 12, 5) {
                Some(1)
            } else if (y as i64 - 100).abs() <= 2 && (40..130).contains(&x) {
                Some(5)
            } else {
                None
            }
        };
        let rgb = |x: u32, y: u32| {
            let n = (hash(x, y) % 40) as u8;
            if (x / 3 + y / 5).is_multiple_of(2) {
                [150 + n, 120 + n / 2, 90]
            } else {
                [60 + n, 80, 100 + n]
            }
        };
        let z = |x: u32, y: u32| {
            if x > 135 && y > 95 {
                f32::NAN
            } else {
                1.0 + 0.01 * x as f32 - 0.02 * y as f32 + 0.3 * ((x as f32) * 0.2).sin()
            }
        };
        let n = grid.patch_size;
        let mut patches = vec![];
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                let (ox, oy) = grid.patch_origin_px(row, col);
                let (ox, oy) = (ox as u32, oy as u32);
                let extra = (row + col) % 2 == 1;
                let c = RgbImage::from_fn(n, n, |x, y| Rgb(rgb(ox + x, oy + y)));
                let mut h = HeightMap::new(n, n, 0.0);
                for y in 0..n {
                    for x in 0..n {
                        h.set(x, y, z(ox + x, oy + y));
                    }
                }
                let m = GrayImage::from_fn(n, n, |x, y| {
                    let own = id(ox + x, oy + y).is_some();
                    let claim = extra && (2..5).contains(&x) && (3..7).contains(&y);
                    Luma([if own || claim { 255 } else { 0 }])
                });
                let ids =
                    Gray16Image::from_fn(n, n, |x, y| Luma([id(ox + x, oy + y).unwrap_or(0)]));
                patches.push((c, h, m, ids));
            }
        }
        Mem { grid, patches }
    }

    #[test]
    fn streamed_fill_equals_the_whole_mosaic_fill_under_any_budget() {
        let s = scene();
        let g = s.grid;
        let (gw, gh) = g.global_size();
        let (gw, gh) = (gw as usize, gh as usize);
        let mut m = Mosaic {
            w: gw,
            h: gh,
            rgb: vec![[0; 3]; gw * gh],
            height: vec![f32::NAN; gw * gh],
            mask: vec![false; gw * gh],
        };
        let mut regions = vec![0u16; gw * gh];
        for y in 0..gh {
            for x in 0..gw {
                let (i, px, py) = mosaic::locate(&g, x as i64, y as i64).unwrap();
                let p = &s.patches[i];
                m.rgb[y * gw + x] = p.0.get_pixel(px, py).0;
                m.height[y * gw + x] = p.1.get(px, py);
                m.mask[y * gw + x] = p.2.get_pixel(px, py).0[0] >= 128;
                regions[y * gw + x] = p.3.get_pixel(px, py).0[0];
            }
        }
        let opts = Options {
            guide_height: Some(20.0),
            step_split: Some(0.2),
            regions: Some(&regions),
            ..Default::default()
        };
        let reference = fill::inpaint_mosaic(&mut m, &opts).unwrap();
        assert_eq!(reference.components, 7, "{reference:?}");
        let opts = Options {
            regions: None,
            ..opts
        };
        let mut batches_seen = vec![];
        for (window_px, cache_patches) in [(400, 1), (2500, 2), (1 << 22, 4)] {
            let budget = Budget {
                window_px,
                cache_patches,
            };
            let (f, st, ss) = match inpaint_streamed(&s, &opts, budget, true, None) {
                Ok(r) => r,
                Err(StreamError::Fill(e)) => panic!("{e}"),
                Err(StreamError::Read(e)) => panic!("{e:#}"),
            };
            eprintln!("budget {budget:?}: {ss:?}");
            assert_eq!(
                (st.components, st.pixels, st.solver_iterations_max),
                (
                    reference.components,
                    reference.pixels,
                    reference.solver_iterations_max
                )
            );
            // Every pixel any patch masks: the value the mosaic's write pass pasted.
            let mut foreign = 0;
            for (i, p) in s.patches.iter().enumerate() {
                let (ox, oy) = g.patch_origin_px(i as u32 / g.cols, i as u32 % g.cols);
                for (x, y, v) in p.2.enumerate_pixels() {
                    if v.0[0] < 128 {
                        continue;
                    }
                    let (gx, gy) = (ox as usize + x as usize, oy as usize + y as usize);
                    let k = gy * gw + gx;
                    foreign += !m.mask[k] as usize;
                    let (c, h) = f.value(gx, gy);
                    assert_eq!(
                        (c, h.to_bits()),
                        (m.rgb[k], m.height[k].to_bits()),
                        "({gx}, {gy}) with {budget:?}"
                    );
                }
            }
            assert!(foreign > 20, "{foreign}");
            assert!(ss.max_held <= cache_patches, "{ss:?}");
            // Windows filled at once: within the budget, or one component over it alone.
            assert!(
                ss.max_fill_px <= window_px.max(ss.largest_crop_px),
                "{ss:?}"
            );
            batches_seen.push(ss);
        }
        let (tiny, all) = (batches_seen[0], batches_seen[2]);
        // The tiny budget: many batches, components over it, patches read again after
        // eviction, a context widened past its crop.
        assert!(tiny.height_batches >= 5 && tiny.color_batches > tiny.height_batches);
        assert!(tiny.over_budget > 0 && tiny.widened > 0, "{tiny:?}");
        assert!(tiny.decodes > all.decodes, "{tiny:?}");
        // The default budget holds this scene in one batch per pass, each pass (heights,
        // colours, the owners' inputs under other patches' masks) reading a patch once.
        assert_eq!((all.height_batches, all.color_batches), (1, 1), "{all:?}");
        assert!(all.decodes <= 3 * g.patch_count(), "{all:?}");
    }
}
