//! The mosaic held sparsely: what a stage keeps of the mask and of the inpainted height and
//! color when it must not hold the scene's patches.
//!
//! The overlapping patches are folded once into the global lattice (each global pixel taken
//! from its owner patch, copied by [`mosaic::owned_rect`]), cut into blocks of
//! [`BLOCK`]² global pixels, and only the blocks a stage can read are kept:
//!
//! - [`MaskStore`]: the mask as one bit per pixel, for the blocks holding a masked pixel
//!   (all other blocks answer "not masked" without storage);
//! - [`Layer`]: height (`f32`) or color (`[u8; 3]`) for the blocks a stage asks for with
//!   [`Layer::ensure`] (e.g. [`MaskStore::reach`]: every block within one pixel of a
//!   masked pixel, which is what a bilinear sample at a masked position reads).
//!
//! Patches are read one at a time per thread and dropped once their owned pixels are
//! copied into the blocks, so the peak is the kept blocks plus one decoded patch per
//! thread. Lookups mirror [`mosaic`] (the same functions do the sampling: `*_by`), so a
//! store answers exactly what the patch slices would wherever it holds the block; a lookup
//! in a block that was never loaded is counted ([`Layer::misses`]) and answered as "no
//! value", and a stage that finds a miss after its run fails instead of writing an output
//! that would differ from the whole-patch result.

use crate::error::{Error, Result};
use crate::grid::Grid;
use crate::mosaic;
use image::{GrayImage, RgbImage};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

/// Side of a block in global pixels (a power of two: 64 mask rows are 64 `u64`s).
pub const BLOCK: u32 = 64;
const B: i64 = BLOCK as i64;

/// The block lattice over a grid's global pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blocks {
    /// Global lattice size in pixels.
    pub width: i64,
    pub height: i64,
    /// Blocks per row and per column.
    pub cols: u32,
    pub rows: u32,
}

impl Blocks {
    pub fn of(grid: &Grid) -> Self {
        let (w, h) = grid.global_size();
        Blocks {
            width: w as i64,
            height: h as i64,
            cols: w.div_ceil(BLOCK as u64) as u32,
            rows: h.div_ceil(BLOCK as u64) as u32,
        }
    }
    pub fn count(&self) -> usize {
        self.cols as usize * self.rows as usize
    }
    #[inline]
    pub fn inside(&self, gc: i64, gr: i64) -> bool {
        gc >= 0 && gr >= 0 && gc < self.width && gr < self.height
    }
    /// Block index and the pixel's offset inside the block, for a pixel of the lattice.
    #[inline]
    fn at(&self, gc: i64, gr: i64) -> (usize, usize) {
        let b = (gr / B) as usize * self.cols as usize + (gc / B) as usize;
        (b, ((gr % B) * B + gc % B) as usize)
    }
    /// Global pixel rectangle `[c0, c1) × [r0, r1)` of block `b`, clipped to the lattice.
    pub fn rect(&self, b: usize) -> (i64, i64, i64, i64) {
        let (bc, br) = (
            (b % self.cols as usize) as i64,
            (b / self.cols as usize) as i64,
        );
        (
            bc * B,
            ((bc + 1) * B).min(self.width),
            br * B,
            ((br + 1) * B).min(self.height),
        )
    }
}

/// A set of blocks (of one grid), e.g. those a stage will sample.
#[derive(Debug, Clone)]
pub struct BlockSet {
    blocks: Blocks,
    mark: Vec<bool>,
}

impl BlockSet {
    pub fn new(grid: &Grid) -> Self {
        let blocks = Blocks::of(grid);
        BlockSet {
            blocks,
            mark: vec![false; blocks.count()],
        }
    }
    /// Adds the block of global pixel `(gc, gr)` (ignored outside the lattice).
    #[inline]
    pub fn insert_px(&mut self, gc: i64, gr: i64) {
        if self.blocks.inside(gc, gr) {
            self.mark[self.blocks.at(gc, gr).0] = true;
        }
    }
    /// Adds every block meeting the global pixel rectangle `[c0, c1] × [r0, r1]`
    /// (inclusive; clipped to the lattice).
    pub fn insert_rect(&mut self, c0: i64, r0: i64, c1: i64, r1: i64) {
        let c0 = c0.max(0);
        let r0 = r0.max(0);
        let c1 = c1.min(self.blocks.width - 1);
        let r1 = r1.min(self.blocks.height - 1);
        if c0 > c1 || r0 > r1 {
            return;
        }
        for br in r0 / B..=r1 / B {
            for bc in c0 / B..=c1 / B {
                self.mark[br as usize * self.blocks.cols as usize + bc as usize] = true;
            }
        }
    }
    /// Adds the blocks a bilinear sample ([`mosaic::sample_height`],
    /// [`mosaic::sample_rgb`]) at scene-frame `(x, y)` reads.
    pub fn insert_bilinear(&mut self, grid: &Grid, x: f64, y: f64) {
        let (u, v) = grid.world_to_pixel(x, y);
        if !(u.is_finite() && v.is_finite()) {
            return;
        }
        // The sampled pixels are floor(·) and floor(·) + 1 of the (possibly clamped)
        // coordinate; clamping only moves them inside the lattice.
        let (c, r) = (
            u.floor().clamp(-1.0, 1e15) as i64,
            v.floor().clamp(-1.0, 1e15) as i64,
        );
        let (w, h) = (self.blocks.width, self.blocks.height);
        self.insert_rect(c.min(w - 1), r.min(h - 1), (c + 1).max(0), (r + 1).max(0));
    }
    pub fn contains(&self, b: usize) -> bool {
        self.mark[b]
    }
    pub fn len(&self) -> usize {
        self.mark.iter().filter(|&&m| m).count()
    }
    pub fn is_empty(&self) -> bool {
        !self.mark.contains(&true)
    }
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.mark
            .iter()
            .enumerate()
            .filter(|(_, m)| **m)
            .map(|(b, _)| b)
    }
    pub fn union(&mut self, o: &BlockSet) {
        for (a, &b) in self.mark.iter_mut().zip(&o.mark) {
            *a |= b;
        }
    }
}

/// Mask rows of one block: bit `x` of word `y` is pixel `(x, y)` of the block.
type Bits = [u64; BLOCK as usize];

/// The masked blocks one patch contributes to a store: block index and its bits.
type Pieces = Vec<(usize, Box<Bits>)>;

/// The global mask (owner rule, value ≥ 128 = masked), one bit per pixel of the blocks
/// that hold a masked pixel.
#[derive(Debug, Clone)]
pub struct MaskStore {
    grid: Grid,
    blocks: Blocks,
    /// Per block: index into `bits`, or `u32::MAX` where the block has no masked pixel.
    index: Vec<u32>,
    bits: Vec<Bits>,
    masked: u64,
}

impl MaskStore {
    /// Builds the store from the scene's patches, `read(i)` returning the mask of patch `i`
    /// (row-major); patches are read in parallel, one per thread at a time, and every
    /// patch only contributes the pixels it owns.
    pub fn build<F>(grid: &Grid, read: F) -> Result<Self>
    where
        F: Fn(usize) -> Result<GrayImage> + Sync,
    {
        let [store] = Self::build_layers(grid, |i| Ok([read(i)?]))?;
        Ok(store)
    }

    /// `N` stores from one read of each patch, `read(i)` returning patch `i`'s `N` masks:
    /// for layers derived from the same files (a mask and its geometry part), so no patch
    /// is decoded twice.
    pub fn build_layers<const N: usize, F>(grid: &Grid, read: F) -> Result<[Self; N]>
    where
        F: Fn(usize) -> Result<[GrayImage; N]> + Sync,
    {
        let blocks = Blocks::of(grid);
        let pieces: Vec<[Pieces; N]> = (0..grid.patch_count())
            .into_par_iter()
            .map(|i| -> Result<_> {
                Ok(read(i)?.map(|m| {
                    owned_pieces(grid, &blocks, i, &|x, y| {
                        m.get_pixel_checked(x, y).is_some_and(|p| p.0[0] >= 128)
                    })
                }))
            })
            .collect::<Result<_>>()?;
        let mut layers: [Pieces; N] = std::array::from_fn(|_| vec![]);
        for patch in pieces {
            for (layer, p) in layers.iter_mut().zip(patch) {
                layer.extend(p);
            }
        }
        Ok(layers.map(|l| Self::assemble(grid, blocks, l.into_iter())))
    }

    /// The store of in-memory patch masks (row-major, as the scene lists patches).
    pub fn from_masks(grid: &Grid, masks: &[GrayImage]) -> Self {
        Self::build(grid, |i| Ok(masks[i].clone())).expect("in-memory masks cannot fail")
    }

    /// The store of a list of masked global pixels (outside the lattice: ignored).
    pub fn from_pixels(grid: &Grid, px: &[(i64, i64)]) -> Self {
        let blocks = Blocks::of(grid);
        let pieces = px
            .iter()
            .filter(|p| blocks.inside(p.0, p.1))
            .map(|&(c, r)| {
                let (b, _) = blocks.at(c, r);
                let mut bits: Box<Bits> = Box::new([0; BLOCK as usize]);
                bits[(r % B) as usize] |= 1 << (c % B);
                (b, bits)
            });
        Self::assemble(grid, blocks, pieces)
    }

    fn assemble(
        grid: &Grid,
        blocks: Blocks,
        pieces: impl Iterator<Item = (usize, Box<Bits>)>,
    ) -> Self {
        let mut index = vec![u32::MAX; blocks.count()];
        let mut bits: Vec<Bits> = vec![];
        for (b, p) in pieces {
            if index[b] == u32::MAX {
                index[b] = bits.len() as u32;
                bits.push([0; BLOCK as usize]);
            }
            let dst = &mut bits[index[b] as usize];
            for (d, s) in dst.iter_mut().zip(p.iter()) {
                *d |= s;
            }
        }
        // Blocks in index order, so the layout does not depend on the reading order.
        let mut order: Vec<usize> = (0..blocks.count())
            .filter(|&b| index[b] != u32::MAX)
            .collect();
        order.sort_unstable();
        let mut sorted = Vec::with_capacity(order.len());
        for b in order {
            sorted.push(bits[index[b] as usize]);
            index[b] = sorted.len() as u32 - 1;
        }
        let masked = sorted
            .iter()
            .map(|w| w.iter().map(|r| r.count_ones() as u64).sum::<u64>())
            .sum();
        MaskStore {
            grid: *grid,
            blocks,
            index,
            bits: sorted,
            masked,
        }
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn blocks(&self) -> &Blocks {
        &self.blocks
    }
    /// Number of masked global pixels.
    pub fn masked_pixels(&self) -> u64 {
        self.masked
    }
    /// Blocks holding at least one masked pixel.
    pub fn masked_blocks(&self) -> usize {
        self.bits.len()
    }
    /// Bytes held (bit rows and block index).
    pub fn bytes(&self) -> usize {
        self.bits.len() * std::mem::size_of::<Bits>() + self.index.len() * 4
    }
    /// Does block `b` hold a masked pixel?
    #[inline]
    pub fn block_masked(&self, b: usize) -> bool {
        self.index[b] != u32::MAX
    }
    /// Is global pixel `(gc, gr)` masked (false outside the lattice)? The value
    /// [`mosaic::locate`] would read from the owner patch.
    #[inline]
    pub fn get(&self, gc: i64, gr: i64) -> bool {
        if !self.blocks.inside(gc, gr) {
            return false;
        }
        let b = (gr / B) as usize * self.blocks.cols as usize + (gc / B) as usize;
        let k = self.index[b];
        k != u32::MAX && (self.bits[k as usize][(gr % B) as usize] >> (gc % B)) & 1 == 1
    }
    /// [`mosaic::sample_mask`] at scene-frame `(x, y)`.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> bool {
        mosaic::sample_mask_by(&self.grid, |gc, gr| self.get(gc, gr), x, y)
    }
    /// Every block holding a pixel within Chebyshev distance 1 of a masked pixel: what a
    /// bilinear sample at a masked position (nearest pixel masked) can read.
    pub fn reach(&self) -> BlockSet {
        let mut s = BlockSet::new(&self.grid);
        let cols = self.blocks.cols as i64;
        for b in 0..self.blocks.count() {
            let k = self.index[b];
            if k == u32::MAX {
                continue;
            }
            let w = &self.bits[k as usize];
            let (bc, br) = (b as i64 % cols, b as i64 / cols);
            let (c0, r0) = (bc * B, br * B);
            s.insert_px(c0, r0);
            let top = w[0];
            let bottom = w[BLOCK as usize - 1];
            let any = w.iter().fold(0, |a, r| a | r);
            let left = any & 1 != 0;
            let right = any >> (B - 1) != 0;
            let mut n = |dc: i64, dr: i64| s.insert_px(c0 + dc * B, r0 + dr * B);
            if top != 0 {
                n(0, -1);
            }
            if bottom != 0 {
                n(0, 1);
            }
            if left {
                n(-1, 0);
            }
            if right {
                n(1, 0);
            }
            if top & 1 != 0 {
                n(-1, -1);
            }
            if top >> (B - 1) != 0 {
                n(1, -1);
            }
            if bottom & 1 != 0 {
                n(-1, 1);
            }
            if bottom >> (B - 1) != 0 {
                n(1, 1);
            }
        }
        s
    }
}

/// The owned pixels of patch `i` that `is_set(x, y)` (patch pixel coordinates) marks, as
/// bit rows per block.
fn owned_pieces(
    grid: &Grid,
    blocks: &Blocks,
    i: usize,
    is_set: &dyn Fn(u32, u32) -> bool,
) -> Pieces {
    let (row, col) = (i as u32 / grid.cols, i as u32 % grid.cols);
    let (ox, oy) = grid.patch_origin_px(row, col);
    let (c0, c1, r0, r1) = mosaic::owned_rect(grid, row, col);
    let mut out: Vec<(usize, Box<Bits>)> = vec![];
    if c0 == c1 {
        return out;
    }
    let (c0, c1, r0, r1) = (c0 as i64, c1 as i64, r0 as i64, r1 as i64);
    for br in r0 / B..=(r1 - 1) / B {
        for bc in c0 / B..=(c1 - 1) / B {
            let mut bits: Box<Bits> = Box::new([0; BLOCK as usize]);
            let mut any = false;
            for gr in (br * B).max(r0)..((br + 1) * B).min(r1) {
                for gc in (bc * B).max(c0)..((bc + 1) * B).min(c1) {
                    if is_set((gc - ox as i64) as u32, (gr - oy as i64) as u32) {
                        bits[(gr % B) as usize] |= 1 << (gc % B);
                        any = true;
                    }
                }
            }
            if any {
                out.push((br as usize * blocks.cols as usize + bc as usize, bits));
            }
        }
    }
    out
}

type Reader<T> = Box<dyn Fn(usize) -> Result<Vec<T>> + Send + Sync>;

/// One inpainted layer (height or color) of the mosaic, held for the blocks asked for.
pub struct Layer<T> {
    grid: Grid,
    blocks: Blocks,
    slots: Vec<OnceLock<Box<[T]>>>,
    /// Patch `i` (row-major) as `patch_size²` values, row by row.
    read: Reader<T>,
    held: AtomicUsize,
    patches_read: AtomicUsize,
    misses: AtomicU64,
}

impl<T> std::fmt::Debug for Layer<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Layer")
            .field("blocks_held", &self.held.load(Ordering::Relaxed))
            .field("patches_read", &self.patches_read.load(Ordering::Relaxed))
            .field("misses", &self.misses.load(Ordering::Relaxed))
            .finish()
    }
}

impl<T: Copy + Default + Send + Sync + 'static> Layer<T> {
    /// An empty layer whose patches `read` returns (checked to be `patch_size²` values).
    pub fn new(
        grid: &Grid,
        read: impl Fn(usize) -> Result<Vec<T>> + Send + Sync + 'static,
    ) -> Self {
        let blocks = Blocks::of(grid);
        Layer {
            grid: *grid,
            blocks,
            slots: (0..blocks.count()).map(|_| OnceLock::new()).collect(),
            read: Box::new(read),
            held: AtomicUsize::new(0),
            patches_read: AtomicUsize::new(0),
            misses: AtomicU64::new(0),
        }
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// Loads every block of `set` not held yet, reading each patch that owns a pixel of
    /// them once (in parallel, one patch per thread at a time). Takes no lock: two calls
    /// at once may both read a block, and the first one stored is kept (the values are
    /// the same).
    pub fn ensure(&self, set: &BlockSet) -> Result<()> {
        let missing: Vec<usize> = set
            .iter()
            .filter(|&b| self.slots[b].get().is_none())
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let mut slot_of = vec![u32::MAX; self.blocks.count()];
        for (k, &b) in missing.iter().enumerate() {
            slot_of[b] = k as u32;
        }
        let bufs: Vec<Mutex<Box<[T]>>> = missing
            .iter()
            .map(|_| Mutex::new(vec![T::default(); (B * B) as usize].into_boxed_slice()))
            .collect();
        let g = &self.grid;
        let jobs: Vec<(usize, Vec<usize>)> = (0..g.patch_count())
            .filter_map(|i| {
                let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
                let (c0, c1, r0, r1) = mosaic::owned_rect(g, row, col);
                if c0 == c1 {
                    return None;
                }
                let (c0, c1, r0, r1) = (c0 as i64, c1 as i64, r0 as i64, r1 as i64);
                let mut ks = vec![];
                for br in r0 / B..=(r1 - 1) / B {
                    for bc in c0 / B..=(c1 - 1) / B {
                        let b = br as usize * self.blocks.cols as usize + bc as usize;
                        if slot_of[b] != u32::MAX {
                            ks.push(b);
                        }
                    }
                }
                (!ks.is_empty()).then_some((i, ks))
            })
            .collect();
        let ps = g.patch_size as usize;
        jobs.par_iter().try_for_each(|(i, ks)| -> Result<()> {
            let data = (self.read)(*i)?;
            if data.len() != ps * ps {
                return Err(Error::invalid(format!(
                    "patch {i}: {} values, the scene's patches have {}",
                    data.len(),
                    ps * ps
                )));
            }
            self.patches_read.fetch_add(1, Ordering::Relaxed);
            let (row, col) = (*i as u32 / g.cols, *i as u32 % g.cols);
            let (ox, oy) = g.patch_origin_px(row, col);
            let (oc0, oc1, or0, or1) = mosaic::owned_rect(g, row, col);
            for &b in ks {
                let (bc0, bc1, br0, br1) = self.blocks.rect(b);
                let (c0, c1) = (bc0.max(oc0 as i64), bc1.min(oc1 as i64));
                let (r0, r1) = (br0.max(or0 as i64), br1.min(or1 as i64));
                if c0 >= c1 || r0 >= r1 {
                    continue;
                }
                let mut buf = bufs[slot_of[b] as usize]
                    .lock()
                    .unwrap_or_else(|e| e.into_inner());
                for gr in r0..r1 {
                    let src = (gr - oy as i64) as usize * ps + (c0 - ox as i64) as usize;
                    let dst = ((gr % B) * B + c0 % B) as usize;
                    let n = (c1 - c0) as usize;
                    buf[dst..dst + n].copy_from_slice(&data[src..src + n]);
                }
            }
            Ok(())
        })?;
        for (b, buf) in missing.into_iter().zip(bufs) {
            let data = buf.into_inner().unwrap_or_else(|e| e.into_inner());
            if self.slots[b].set(data).is_ok() {
                self.held.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }

    /// Loads every block of the lattice (small scenes and tests).
    pub fn ensure_all(&self) -> Result<()> {
        let mut s = BlockSet::new(&self.grid);
        s.mark.iter_mut().for_each(|m| *m = true);
        self.ensure(&s)
    }

    /// Value of global pixel `(gc, gr)`; `None` outside the lattice and (counted as a
    /// miss) in a block that was not loaded.
    #[inline]
    pub fn px(&self, gc: i64, gr: i64) -> Option<T> {
        if !self.blocks.inside(gc, gr) {
            return None;
        }
        let (b, o) = self.blocks.at(gc, gr);
        match self.slots[b].get() {
            Some(d) => Some(d[o]),
            None => {
                self.misses.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    pub fn is_held(&self, b: usize) -> bool {
        self.slots[b].get().is_some()
    }
    pub fn blocks_held(&self) -> usize {
        self.held.load(Ordering::Relaxed)
    }
    /// Bytes of block data held.
    pub fn bytes(&self) -> usize {
        self.blocks_held() * (B * B) as usize * std::mem::size_of::<T>()
    }
    /// Patch reads so far (a patch read by two [`Layer::ensure`] calls counts twice).
    pub fn patches_read(&self) -> usize {
        self.patches_read.load(Ordering::Relaxed)
    }
    /// Lookups that fell into a block that was not loaded.
    pub fn misses(&self) -> u64 {
        self.misses.load(Ordering::Relaxed)
    }
}

/// Inpainted height, f32 (NaN = no surface).
pub type HeightLayer = Layer<f32>;
/// Inpainted color, RGB8.
pub type ColorLayer = Layer<[u8; 3]>;

impl Layer<f32> {
    /// [`mosaic::height_px`] from the held blocks.
    #[inline]
    pub fn height_px(&self, gc: i64, gr: i64) -> Option<f32> {
        self.px(gc, gr)
    }
    /// [`mosaic::sample_height`] from the held blocks.
    #[inline]
    pub fn sample_height(&self, x: f64, y: f64) -> Option<f32> {
        mosaic::sample_height_by(&self.grid, |gc, gr| self.px(gc, gr), x, y)
    }
    /// A layer over in-memory height patches (row-major), nothing loaded yet.
    pub fn from_height_maps(grid: &Grid, maps: Vec<crate::raster::HeightMap>) -> Self {
        Self::new(grid, move |i| Ok(maps[i].data.clone()))
    }
}

impl Layer<[u8; 3]> {
    /// [`mosaic::sample_rgb`] from the held blocks.
    #[inline]
    pub fn sample_rgb(&self, x: f64, y: f64) -> Option<[f32; 3]> {
        mosaic::sample_rgb_by(&self.grid, |gc, gr| self.px(gc, gr), x, y)
    }
    /// A layer over in-memory color patches (row-major), nothing loaded yet.
    pub fn from_images(grid: &Grid, imgs: Vec<RgbImage>) -> Self {
        Self::new(grid, move |i| Ok(rgb_values(&imgs[i])))
    }
}

/// An RGB8 image as pixel values, row by row.
pub fn rgb_values(img: &RgbImage) -> Vec<[u8; 3]> {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Bounds;
    use crate::raster::HeightMap;
    use image::{Luma, Rgb};

    fn grid(patch: u32, overlap: f64) -> Grid {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 61.3,
            max_y: 33.1,
        };
        Grid::covering(&b, 0.1, patch, overlap).unwrap()
    }

    /// Patches that disagree in their overlaps (each adds its own index), so a store that
    /// read a non-owner would show it.
    fn patches(
        g: &Grid,
        masked: &dyn Fn(i64, i64) -> bool,
    ) -> (Vec<GrayImage>, Vec<HeightMap>, Vec<RgbImage>) {
        let ps = g.patch_size;
        let mut m = vec![];
        let mut h = vec![];
        let mut c = vec![];
        for i in 0..g.patch_count() {
            let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
            let (ox, oy) = g.patch_origin_px(row, col);
            let at = |x: u32, y: u32| (ox as i64 + x as i64, oy as i64 + y as i64);
            m.push(GrayImage::from_fn(ps, ps, |x, y| {
                let (gc, gr) = at(x, y);
                Luma([if masked(gc, gr) {
                    200
                } else {
                    (i % 7) as u8 * 10
                }])
            }));
            let mut hm = HeightMap::new(ps, ps, 0.0);
            for y in 0..ps {
                for x in 0..ps {
                    let (gc, gr) = at(x, y);
                    let v = if (gc + gr) % 13 == 0 {
                        f32::NAN
                    } else {
                        0.01 * gc as f32 - 0.02 * gr as f32 + i as f32
                    };
                    hm.set(x, y, v);
                }
            }
            h.push(hm);
            c.push(RgbImage::from_fn(ps, ps, |x, y| {
                let (gc, gr) = at(x, y);
                Rgb([
                    (gc * 7 % 256) as u8,
                    (gr * 5 % 256) as u8,
                    (i * 31 % 256) as u8,
                ])
            }));
        }
        (m, h, c)
    }

    fn blob(gc: i64, gr: i64) -> bool {
        ((gc - 100).pow(2) + (gr - 60).pow(2) < 400)
            || (gc == 255 && gr == 127)
            || (gr == 3 && gc < 40)
    }

    #[test]
    fn store_answers_what_the_patches_answer_and_holds_only_the_reach() {
        for (patch, overlap) in [(64u32, 0.5), (50, 0.3), (96, 0.75)] {
            let g = grid(patch, overlap);
            let (m, h, c) = patches(&g, &blob);
            let ms = MaskStore::from_masks(&g, &m);
            let (gw, gh) = g.global_size();
            let mut masked = 0;
            for gr in -2..gh as i64 + 2 {
                for gc in -2..gw as i64 + 2 {
                    let want = mosaic::locate(&g, gc, gr)
                        .is_some_and(|(i, x, y)| m[i].get_pixel(x, y).0[0] >= 128);
                    assert_eq!(ms.get(gc, gr), want, "({gc}, {gr})");
                    masked += want as u64;
                }
            }
            assert_eq!(ms.masked_pixels(), masked);
            // The reach, brute force: blocks with a pixel next to (or on) a masked pixel.
            let mut reach = BlockSet::new(&g);
            for gr in 0..gh as i64 {
                for gc in 0..gw as i64 {
                    if ms.get(gc, gr) {
                        reach.insert_rect(gc - 1, gr - 1, gc + 1, gr + 1);
                    }
                }
            }
            let r = ms.reach();
            assert_eq!(
                r.iter().collect::<Vec<_>>(),
                reach.iter().collect::<Vec<_>>()
            );
            assert!(r.len() < Blocks::of(&g).count() / 2, "{} blocks", r.len());

            let hl = HeightLayer::from_height_maps(&g, h.clone());
            let cl = ColorLayer::from_images(&g, c.clone());
            hl.ensure(&r).unwrap();
            cl.ensure(&r).unwrap();
            assert_eq!(hl.blocks_held(), r.len());
            assert_eq!(cl.bytes(), r.len() * 64 * 64 * 3);
            // Every bilinear sample at a masked position: identical to the patch slices,
            // bit for bit, and never outside the held blocks.
            let mut tried = 0;
            for k in 0..100_000 {
                let x = 0.013 + (k as f64 * 0.00731) % 61.2;
                let y = 0.021 + (k as f64 * 0.01117) % 33.0;
                if !ms.sample(x, y) {
                    continue;
                }
                assert_eq!(ms.sample(x, y), mosaic::sample_mask(&g, &m, x, y));
                tried += 1;
                let (a, b) = (hl.sample_height(x, y), mosaic::sample_height(&g, &h, x, y));
                assert_eq!(
                    a.map(f32::to_bits),
                    b.map(f32::to_bits),
                    "height at {x},{y}"
                );
                let (a, b) = (cl.sample_rgb(x, y), mosaic::sample_rgb(&g, &c, x, y));
                assert_eq!(
                    a.map(|v| v.map(f32::to_bits)),
                    b.map(|v| v.map(f32::to_bits))
                );
            }
            assert!(tried > 300, "{tried} masked samples");
            assert_eq!((hl.misses(), cl.misses()), (0, 0));
            // Outside the reach: not held, and a lookup there is counted.
            let far = (0..Blocks::of(&g).count())
                .find(|&b| !r.contains(b))
                .unwrap();
            let (c0, _, r0, _) = Blocks::of(&g).rect(far);
            assert_eq!(hl.px(c0, r0), None);
            assert_eq!(hl.misses(), 1);
            // Everything loaded: the whole mosaic, still without reading a non-owner.
            cl.ensure_all().unwrap();
            for gr in 0..gh as i64 {
                for gc in 0..gw as i64 {
                    let (i, x, y) = mosaic::locate(&g, gc, gr).unwrap();
                    assert_eq!(cl.px(gc, gr), Some(c[i].get_pixel(x, y).0));
                }
            }
        }
    }

    #[test]
    fn pixels_and_bilinear_blocks() {
        let g = grid(64, 0.5);
        let s = MaskStore::from_pixels(&g, &[(0, 0), (63, 64), (-1, 5), (10_000, 2)]);
        assert_eq!(s.masked_pixels(), 2);
        assert!(s.get(0, 0) && s.get(63, 64) && !s.get(64, 64));
        assert_eq!(s.masked_blocks(), 2);
        let mut b = BlockSet::new(&g);
        let (x, y) = g.pixel_center(63.5, 63.5);
        b.insert_bilinear(&g, x, y);
        assert_eq!(b.len(), 4);
    }
}
