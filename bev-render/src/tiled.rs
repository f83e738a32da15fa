//! A 3D Tiles tileset rendered tile by tile, patch block by patch block (issue 9), so
//! that memory follows the tiles under the patches being drawn, not the whole map.
//!
//! The finest level of detail of a tileset is what `bev-render` draws: the contents of
//! leaf tiles and of tiles whose children refine by `ADD`, which the whole-mesh path
//! (`deocclude::tiles::load_finest`) merges into one mesh. Here:
//!
//! 1. **Statistics pass** ([`TiledScene::open`]): each finest content is read once (a
//!    few at a time, one per worker), re-expressed relative to the first content's
//!    origin exactly as the merge does, validated, and reduced to its bounding box and
//!    triangle count, plus, when the GSD is to be derived, a histogram of its GSD votes
//!    ([`crate::scene::gsd_samples`]). Then the mesh is dropped.
//! 2. **Plan** ([`TiledScene::plan`]): the bounding box of all contents is the merged
//!    mesh's, so the grid and camera are the same. The derived GSD is the median of the
//!    votes: the histogram (2^20 buckets of the votes' bit patterns, which order like the
//!    values) finds the median's bucket; when two-significant-digit rounding is the same
//!    at both ends of the bucket, that is the answer, otherwise the contents holding
//!    votes in it are read again to narrow it down or to collect its votes (at most
//!    [`COLLECT_CAP`]) and select exactly.
//! 3. **Render** ([`TiledScene::render`]): patches go in blocks of a few adjacent patches
//!    of one row (one per worker). A block needs every content whose bounding box reaches
//!    one of its patches (by the binning rule, which is monotonic in the box); those not
//!    in memory are read and prepared (textures into mip pyramids shared by equal
//!    images, normals dropped), the block is binned and drawn from them in content order,
//!    and afterwards contents no later block needs are dropped; those the next block
//!    needs are kept (it holds them anyway), and of the rest those needed soonest up to
//!    `cache_triangles`.
//!
//! A patch then gets the triangles of the merged mesh that reach it, in the merged
//! mesh's order (contents in order, their primitives in order), with the same positions,
//! shading and pyramids: every file of the scene is byte-identical to the whole-mesh
//! render's (`--whole-mesh`; tested).

use crate::raster::{DrawOptions, MipCache, PatchSpan, Prepared, Renderer};
use crate::scene::{
    self, Emit, GsdSample, GsdSource, Plan, RenderOptions, RenderStats, gsd_samples_sized,
    round_gsd,
};
use crate::texture::MipChain;
use deocclude::error::{Error, Result};
use deocclude::manifest::{SceneManifest, SourceInfo};
use deocclude::mesh::{self, Mesh, MeshLimits, UpAxis};
use deocclude::tiles::{self, ContentRef, Tileset};
use rayon::prelude::*;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Most GSD votes collected for an exact selection; a median bucket with more is split
/// by another histogram pass instead (8 MB of f64).
pub const COLLECT_CAP: u64 = 1 << 20;
/// Histogram buckets of a pass: 2^20 (4 MB of counts).
const HIST_BITS: u32 = 20;

/// How the render streams.
#[derive(Debug, Clone, Copy)]
pub struct StreamOptions {
    /// Triangles of read contents kept for later blocks beyond those the next block
    /// needs (which are always kept), those needed soonest first.
    pub cache_triangles: usize,
    /// Patches per block; 0: one per worker thread.
    pub block_patches: usize,
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            cache_triangles: 1_000_000,
            block_patches: 0,
        }
    }
}

/// What streaming cost: reads and the most held at once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Finest contents of the tileset.
    pub contents: usize,
    /// Content reads by the statistics pass (geometry only), ...
    pub stats_loads: usize,
    /// ... by the GSD refinement passes (geometry only), ...
    pub gsd_loads: usize,
    /// ... and by the render (in full).
    pub render_loads: usize,
    /// GSD refinement passes (0 when the first histogram settled it or no GSD was
    /// derived).
    pub gsd_passes: usize,
    /// Blocks of patches drawn.
    pub blocks: usize,
    /// Most contents and most of their triangles held prepared at once while rendering.
    pub tiles_held_max: usize,
    pub triangles_held_max: usize,
    /// Most distinct mip pyramids alive at once.
    pub pyramids_max: usize,
}

/// One finest content, as the statistics pass left it.
#[derive(Debug, Clone)]
struct Entry {
    r: ContentRef,
    /// Bounding box of the vertices its triangles use (scene frame, merged origin).
    lo: [f32; 3],
    hi: [f32; 3],
    triangles: usize,
    /// Smallest and largest bit pattern of its GSD votes (texel, spacing).
    texel_bits: Option<(u64, u64)>,
    spacing_bits: Option<(u64, u64)>,
}

/// A histogram of vote bit patterns within `[lo, lo + 2^(shift + HIST_BITS))`.
#[derive(Debug, Clone)]
struct Hist {
    lo: u64,
    shift: u32,
    counts: Vec<u32>,
    n: u64,
}

impl Hist {
    fn new(lo: u64, shift: u32) -> Hist {
        Hist {
            lo,
            shift,
            counts: vec![0; 1 << HIST_BITS],
            n: 0,
        }
    }

    fn add_keys(&mut self, keys: &mut [u32]) {
        keys.sort_unstable();
        for run in keys.chunk_by(|a, b| a == b) {
            self.counts[run[0] as usize] += run.len() as u32;
        }
        self.n += keys.len() as u64;
    }

    fn key(&self, bits: u64) -> u32 {
        ((bits - self.lo) >> self.shift) as u32
    }

    /// The bucket holding the `rank`-th smallest vote: its bit range (inclusive), the
    /// rank within it and its count.
    fn select(&self, rank: u64) -> Select {
        let mut below = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            if below + c as u64 > rank {
                let lo = self.lo + ((b as u64) << self.shift);
                let hi = lo + ((1u64 << self.shift) - 1);
                return Select {
                    lo,
                    hi,
                    rank: rank - below,
                    count: c as u64,
                    shift: self.shift,
                };
            }
            below += c as u64;
        }
        unreachable!("rank {rank} beyond the {} votes", self.n)
    }
}

/// Votes with bit patterns in `[lo, hi]`, of which the `rank`-th smallest is wanted.
#[derive(Debug, Clone, Copy)]
struct Select {
    lo: u64,
    hi: u64,
    rank: u64,
    count: u64,
    shift: u32,
}

impl Select {
    /// The rounded GSD when every value of the range rounds the same: within one decade
    /// the rounding is monotonic, so equal ends decide it.
    fn decided(&self) -> Option<f64> {
        let (a, b) = (f64::from_bits(self.lo), f64::from_bits(self.hi));
        if self.lo == self.hi {
            return Some(round_gsd(a));
        }
        let ok = a > 0.0
            && b.is_finite()
            && a.log10().floor() == b.log10().floor()
            && round_gsd(a) == round_gsd(b);
        ok.then(|| round_gsd(a))
    }

    fn contains(&self, bits: u64) -> bool {
        (self.lo..=self.hi).contains(&bits)
    }
}

/// The rounded median of votes streamed by `pass`, given the first histogram (full
/// range) `first`. `pass(range, f)` must call `f` with every vote whose bits lie in the
/// range (it may call it with others too). Returns the value and the passes made.
fn streamed_median(
    first: &Hist,
    cap: u64,
    mut pass: impl FnMut(Select, &mut (dyn FnMut(u64) + Send)) -> Result<()>,
) -> Result<(f64, usize)> {
    let mut sel = first.select(first.n / 2);
    let mut passes = 0;
    loop {
        if let Some(g) = sel.decided() {
            return Ok((g, passes));
        }
        passes += 1;
        if sel.count <= cap {
            let mut v = Vec::with_capacity(sel.count as usize);
            pass(sel, &mut |b| {
                if sel.contains(b) {
                    v.push(b)
                }
            })?;
            if v.len() as u64 != sel.count {
                return Err(Error::invalid(format!(
                    "the tileset changed while it was read: {} GSD votes instead of {}",
                    v.len(),
                    sel.count
                )));
            }
            let (_, m, _) = v.select_nth_unstable(sel.rank as usize);
            return Ok((round_gsd(f64::from_bits(*m)), passes));
        }
        let mut h = Hist::new(sel.lo, sel.shift.saturating_sub(HIST_BITS));
        let mut keys = vec![];
        pass(sel, &mut |b| {
            if sel.contains(b) {
                keys.push(h.key(b))
            }
        })?;
        h.add_keys(&mut keys);
        if h.n != sel.count {
            return Err(Error::invalid(format!(
                "the tileset changed while it was read: {} GSD votes instead of {}",
                h.n, sel.count
            )));
        }
        sel = h.select(sel.rank);
    }
}

/// A tileset's finest level of detail, known by its statistics, read content by content.
#[derive(Debug)]
pub struct TiledScene {
    ts: Tileset,
    up: Option<UpAxis>,
    limits: MeshLimits,
    /// The merged mesh's origin (the first finest content's).
    pub origin: [f64; 3],
    /// The scene frame as a PROJ string, when on the Earth.
    pub crs: Option<String>,
    entries: Vec<Entry>,
    lo: [f32; 3],
    hi: [f32; 3],
    triangles: usize,
    /// First-pass GSD histograms (texel, spacing), when asked for.
    hists: Option<(Hist, Hist)>,
    pub stats: StreamStats,
}

impl TiledScene {
    /// Opens the tileset at `path` and makes the statistics pass; `derive_gsd`: also
    /// gather the GSD votes (needed when no GSD is given).
    pub fn open(
        path: &Path,
        up: Option<UpAxis>,
        limits: &MeshLimits,
        derive_gsd: bool,
    ) -> Result<TiledScene> {
        let ts = Tileset::open(path)?;
        let refs = ts.finest_contents();
        let Some(&r0) = refs.first() else {
            return Err(Error::format(&ts.path, "the tileset has no mesh content"));
        };
        let (first, first_sizes) = ts.load_content_geometry(r0, up, limits)?;
        let origin = first.origin;
        let hists = Mutex::new(
            derive_gsd.then(|| (Hist::new(0, 63 - HIST_BITS), Hist::new(0, 63 - HIST_BITS))),
        );
        let mut scene = TiledScene {
            crs: ts.frame.crs(),
            ts,
            up,
            limits: *limits,
            origin,
            entries: vec![],
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            triangles: 0,
            hists: None,
            stats: StreamStats {
                contents: refs.len(),
                stats_loads: refs.len(),
                ..Default::default()
            },
        };
        let entry = |r: ContentRef, (m, sizes): (Mesh, Vec<(u32, u32)>)| -> Result<Entry> {
            let (lo, hi) = mesh::bounding_box(&m).unwrap_or(([0.0; 3], [0.0; 3]));
            let mut e = Entry {
                r,
                lo,
                hi,
                triangles: m.triangle_count(),
                texel_bits: None,
                spacing_bits: None,
            };
            if derive_gsd {
                let (mut tk, mut sk) = (vec![], vec![]);
                let grow = |b: &mut Option<(u64, u64)>, v: u64| {
                    *b = Some(b.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
                };
                let shift = 63 - HIST_BITS;
                gsd_samples_sized(&m, &sizes, |s| match s {
                    GsdSample::Texel(v) => {
                        tk.push((v.to_bits() >> shift) as u32);
                        grow(&mut e.texel_bits, v.to_bits());
                    }
                    GsdSample::Spacing(v) => {
                        sk.push((v.to_bits() >> shift) as u32);
                        grow(&mut e.spacing_bits, v.to_bits());
                    }
                });
                if let Some((ht, hs)) = hists.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
                    ht.add_keys(&mut tk);
                    hs.add_keys(&mut sk);
                }
            }
            Ok(e)
        };
        let mut entries = vec![entry(r0, (scene.checked(r0, first)?, first_sizes))?];
        entries.extend(
            refs[1..]
                .par_iter()
                .map(|&r| entry(r, scene.read_geometry(r)?))
                .collect::<Result<Vec<_>>>()?,
        );
        for e in &entries {
            if e.triangles == 0 {
                continue;
            }
            for k in 0..3 {
                scene.lo[k] = scene.lo[k].min(e.lo[k]);
                scene.hi[k] = scene.hi[k].max(e.hi[k]);
            }
            scene.triangles += e.triangles;
        }
        if scene.triangles as u64 > limits.max_triangles {
            return Err(Error::Limit {
                path: scene.ts.path.clone(),
                what: "triangles",
                value: scene.triangles as u64,
                limit: limits.max_triangles,
            });
        }
        if scene.triangles == 0 {
            return Err(Error::format(&scene.ts.path, "the mesh has no triangles"));
        }
        scene.entries = entries;
        scene.hists = hists.into_inner().unwrap_or_else(|e| e.into_inner());
        Ok(scene)
    }

    /// Content `r` as the merge would hold it: relative to the merged origin, validated.
    fn read(&self, r: ContentRef) -> Result<Mesh> {
        let m = self.ts.load_content(r, self.up, &self.limits)?;
        self.checked(r, tiles::reorigin(m, self.origin))
    }

    /// [`TiledScene::read`] without decoding embedded images (placeholders), with the
    /// images' sizes: all the statistics need.
    fn read_geometry(&self, r: ContentRef) -> Result<(Mesh, Vec<(u32, u32)>)> {
        let (m, sizes) = self.ts.load_content_geometry(r, self.up, &self.limits)?;
        Ok((self.checked(r, tiles::reorigin(m, self.origin))?, sizes))
    }

    fn checked(&self, r: ContentRef, m: Mesh) -> Result<Mesh> {
        // A content without triangles adds nothing to the merged mesh (whose own
        // validation only needs one triangle in all).
        if m.triangle_count() > 0 {
            m.validate(&self.ts.tiles[r.0].contents[r.1].path)?;
        }
        Ok(m)
    }

    /// Triangles of the finest level.
    pub fn triangle_count(&self) -> usize {
        self.triangles
    }

    /// The scene's grid and camera, as [`scene::plan`] makes them for the merged mesh.
    pub fn plan(&mut self, opts: &RenderOptions) -> Result<Plan> {
        let (lo, hi) = (self.lo, self.hi);
        scene::plan_extent(lo, hi, || self.derive_gsd(), opts)
    }

    /// The merged mesh's [`scene::derive_gsd`], from the histograms and, where they do
    /// not settle it, further passes over the contents holding votes near the median.
    fn derive_gsd(&mut self) -> Result<Option<(f64, GsdSource)>> {
        let Some((ht, hs)) = self.hists.take() else {
            return Err(Error::invalid(
                "internal: the tileset was opened without GSD statistics",
            ));
        };
        let (hist, source, texel) = if ht.n > 0 {
            (ht, GsdSource::Texture, true)
        } else if hs.n > 0 {
            (hs, GsdSource::VertexSpacing, false)
        } else {
            return Ok(None);
        };
        let mut loads = 0;
        let this = &*self;
        let (g, passes) = streamed_median(&hist, COLLECT_CAP, |sel, f| {
            let wanted: Vec<ContentRef> = this
                .entries
                .iter()
                .filter(|e| {
                    let b = if texel { e.texel_bits } else { e.spacing_bits };
                    b.is_some_and(|(lo, hi)| lo <= sel.hi && sel.lo <= hi)
                })
                .map(|e| e.r)
                .collect();
            loads += wanted.len();
            let votes = Mutex::new(f);
            wanted.par_iter().try_for_each(|&r| -> Result<()> {
                let (m, sizes) = this.read_geometry(r)?;
                let mut mine = vec![];
                gsd_samples_sized(&m, &sizes, |s| match (s, texel) {
                    (GsdSample::Texel(v), true) | (GsdSample::Spacing(v), false) => {
                        let b = v.to_bits();
                        if sel.contains(b) {
                            mine.push(b);
                        }
                    }
                    _ => {}
                });
                let mut f = votes.lock().unwrap_or_else(|e| e.into_inner());
                for b in mine {
                    f(b);
                }
                Ok(())
            })
        })?;
        self.stats.gsd_loads += loads;
        self.stats.gsd_passes += passes;
        Ok(Some((g, source)))
    }

    /// Renders the scene folder `out` for `plan`: the same files as
    /// [`scene::render_plan`] on the merged mesh. Uses the current rayon pool.
    pub fn render(
        &mut self,
        source: SourceInfo,
        plan: &Plan,
        quiet: bool,
        out: &Path,
        so: &StreamOptions,
    ) -> Result<(SceneManifest, RenderStats)> {
        let manifest = scene::manifest_with(plan, self.origin, self.crs.clone(), source);
        let g = plan.grid;
        let spans: Vec<Option<PatchSpan>> = self
            .entries
            .iter()
            .map(|e| {
                if e.triangles == 0 {
                    return None;
                }
                crate::raster::triangle_patches(&g, [e.lo, e.hi])
            })
            .collect();
        let per_block = match so.block_patches {
            0 => rayon::current_num_threads(),
            n => n,
        }
        .clamp(1, g.cols.max(1) as usize) as u32;
        // Blocks: `per_block` adjacent patches of one row, rows north to south.
        let mut blocks = vec![];
        for r in 0..g.rows {
            let mut c = 0;
            while c < g.cols {
                blocks.push((r, c, (c + per_block).min(g.cols)));
                c += per_block;
            }
        }
        // The blocks each content reaches (ascending) and the contents each block needs
        // (ascending: content order), from the spans rather than by testing every pair.
        let per_row = g.cols.div_ceil(per_block) as usize;
        let mut uses: Vec<Vec<usize>> = vec![vec![]; self.entries.len()];
        let mut needs: Vec<Vec<usize>> = vec![vec![]; blocks.len()];
        for (i, s) in spans.iter().enumerate() {
            let Some(((c0, c1), (r0, r1))) = *s else {
                continue;
            };
            for r in r0..=r1 {
                for cb in c0 / per_block as i64..=c1 / per_block as i64 {
                    let bi = r as usize * per_row + cb as usize;
                    uses[i].push(bi);
                    needs[bi].push(i);
                }
            }
        }
        let mut cursor = vec![0usize; self.entries.len()];
        let mips = Mutex::new(MipCache::default());
        let mut held: Vec<Option<Prepared>> = (0..self.entries.len()).map(|_| None).collect();
        let mut st = self.stats;
        let this = &*self;
        let draw = |emit: &Emit<'_>| -> Result<usize> {
            let mut binned = 0usize;
            // The pyramids of the previous block, kept until this block has its own: the
            // next block usually samples the same textures.
            let mut pinned: Vec<Arc<MipChain>> = vec![];
            for (bi, &(r, c0, c1)) in blocks.iter().enumerate() {
                let need = &needs[bi];
                let missing: Vec<usize> = need
                    .iter()
                    .copied()
                    .filter(|&i| held[i].is_none())
                    .collect();
                let loaded = missing
                    .par_iter()
                    .map(|&i| Ok((i, Prepared::new(this.read(this.entries[i].r)?, &mips)?)))
                    .collect::<Result<Vec<_>>>()?;
                st.render_loads += loaded.len();
                for (i, p) in loaded {
                    held[i] = Some(p);
                }
                pinned.clear();
                let (tiles, tris) = held
                    .iter()
                    .flatten()
                    .fold((0, 0), |(n, t), p| (n + 1, t + p.triangle_count()));
                st.tiles_held_max = st.tiles_held_max.max(tiles);
                st.triangles_held_max = st.triangles_held_max.max(tris);
                st.pyramids_max = st
                    .pyramids_max
                    .max(mips.lock().unwrap_or_else(|e| e.into_inner()).live());
                let parts: Vec<&Prepared> = need.iter().filter_map(|&i| held[i].as_ref()).collect();
                let renderer = Renderer::from_prepared(&parts)?;
                let bins = renderer.bin_patches(&g, c0, c1, r, r + 1);
                binned += bins.total_refs();
                (c0..c1).into_par_iter().try_for_each(|c| {
                    let i = (r * g.cols + c) as usize;
                    let raster =
                        renderer.render_patch(&g, r, c, bins.patch(i), DrawOptions::default());
                    emit(i, &raster)
                })?;
                drop(renderer);
                for p in &parts {
                    for m in p.pyramids() {
                        if !pinned.iter().any(|q| Arc::ptr_eq(q, &m)) {
                            pinned.push(m);
                        }
                    }
                }
                // Keep what the next block needs (it would be read again at once, and
                // held then anyway), and of what later blocks need the soonest needed,
                // within the budget.
                let mut keep: Vec<(usize, usize)> = vec![];
                for (i, h) in held.iter_mut().enumerate() {
                    if h.is_none() {
                        continue;
                    }
                    let u = &uses[i];
                    while cursor[i] < u.len() && u[cursor[i]] <= bi {
                        cursor[i] += 1;
                    }
                    match u.get(cursor[i]) {
                        Some(&next) => keep.push((next, i)),
                        None => *h = None,
                    }
                }
                keep.sort_unstable();
                let mut budget = so.cache_triangles;
                for (next, i) in keep {
                    let n = held[i].as_ref().map_or(0, |p| p.triangle_count());
                    if next == bi + 1 {
                        continue;
                    }
                    if n <= budget {
                        budget -= n;
                    } else {
                        held[i] = None;
                        // Later (farther) ones may still fit: keep going.
                    }
                }
            }
            st.blocks = blocks.len();
            Ok(binned)
        };
        let (binned, bytes) = scene::write_scene(&manifest, plan, quiet, out, draw)?;
        self.stats = st;
        let stats = RenderStats {
            triangles: self.triangles,
            binned,
            pixels: manifest.patches.len() as u64 * (g.patch_size as u64).pow(2),
            bytes_written: bytes,
        };
        Ok((manifest, stats))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact rounded median by sorting, as `derive_gsd` takes it.
    fn exact(v: &[f64]) -> f64 {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        round_gsd(s[s.len() / 2])
    }

    fn streamed(v: &[f64], cap: u64) -> (f64, usize) {
        let mut h = Hist::new(0, 63 - HIST_BITS);
        let mut keys: Vec<u32> = v.iter().map(|x| h.key(x.to_bits())).collect();
        h.add_keys(&mut keys);
        streamed_median(&h, cap, |_, f| {
            for x in v {
                f(x.to_bits());
            }
            Ok(())
        })
        .unwrap()
    }

    #[test]
    fn streamed_median_equals_the_sorted_median() {
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        // Spread values (settled by the first histogram), values straddling a rounding
        // boundary (0.0455 → 0.045 | 0.046: more passes), many equal values, and a cluster
        // tighter than one bucket.
        let spread: Vec<f64> = (0..5001).map(|_| 0.01 + rnd()).collect();
        let straddle: Vec<f64> = (0..4001).map(|_| 0.0455 + (rnd() - 0.5) * 1e-9).collect();
        let equal: Vec<f64> = (0..3000)
            .map(|k| if k % 3 == 0 { 0.0455 } else { 0.0454999 })
            .collect();
        let tight: Vec<f64> = (0..2001).map(|k| 0.0555 + k as f64 * 1e-15).collect();
        for (name, v) in [
            ("spread", &spread),
            ("straddle", &straddle),
            ("equal", &equal),
            ("tight", &tight),
        ] {
            for cap in [0, 10, 1 << 20] {
                let (g, passes) = streamed(v, cap);
                assert_eq!(g, exact(v), "{name} cap {cap}");
                if name == "spread" {
                    assert_eq!(passes, 0, "{name}");
                }
                if name == "straddle" {
                    assert!(passes >= 1, "{name} cap {cap}");
                }
            }
        }
    }
}
