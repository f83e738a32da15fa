//! `remesh` on a 3D Tiles tileset (`remesh --mesh IN/tileset.json --out DIR`): every
//! tile's content goes through [`crate::remesh_mesh`] at its own level of detail and the
//! cleaned tileset, with the same tree, is written to the folder `DIR` (`docs/3d-tiles.md`).
//!
//! Each content is read into the scene frame ([`deocclude::tiles`]), so the masks and
//! inpainted heights and colours of the one scene apply to every level: a coarse tile
//! samples them at its own vertices, i.e. at its resolution. The merge distance grows
//! with the tile's geometric error ([`merge_distance_for`]): a tile that may be off by
//! `e` metres can merge changed vertices up to `e/2` apart without being worse than
//! it already is. Bounding volumes are grown where the new content needs it and
//! geometric errors are kept (`Tileset::write`).
//!
//! # Bounded memory
//! A level is remeshed as one mesh when it fits `--chunk-triangles`; a larger level is
//! cut into *chunks* of neighbouring tiles ([`plan_chunks`]), each remeshed together with
//! a *halo* of the tiles around it, and only the chunk's own tiles are kept. The halo is
//! what makes every kept triangle come out as in the whole-level run:
//!
//! - a merged point moves less than twice the merge distance `d` (onto a member of its
//!   cluster, all within `d` of the seed), so a triangle that ends up in a chunk tile
//!   (centroid rule of [`split`]) started within `4d` of it: the halo holds every tile
//!   within `4d` (plus 1 cm), and then the owner among the loaded tiles is the owner
//!   among all of them;
//! - merging is greedy and order-dependent (seeds in point order, collapses in seed
//!   order with a topology guard), so its outcome can chain across a whole masked
//!   region, not within a fixed distance. What it cannot do is leave a *region*:
//!   changed points connected by a pair closer than `d` or by a shared triangle. A
//!   region whose points are all farther than `d` from every tile not loaded is merged
//!   exactly as in the whole level (same points, same relative order, same triangles);
//!   [`missing_tiles`] finds the regions the kept triangles touch and the tiles that
//!   could still reach them, and those are loaded too, until none is left.
//!
//! Contents are merged in the whole level's order, with its origin and with images and
//! materials in the whole level's order ([`Catalogue`]), so the chunk mesh is the whole
//! level's mesh restricted to the loaded tiles. Each finished tile is written at once
//! ([`deocclude::tiles::TilesetWriter`]); what stays in memory is the tileset's JSON, the
//! tiles' boxes and figures, and the scene's rasters.
//!
//! What still differs from the whole-level run: the `TEXCOORD_1` atlas (crops packed per
//! chunk instead of per level, so the atlas pages, their size and the `TEXCOORD_1` values
//! differ; every texel shows the same inpainted pixel) and the level figures of
//! `remesh.json`, summed over chunks (halo points are counted by every chunk that loads
//! them).

use crate::topology::Welded;
use crate::{
    AtlasParams, GeometryParams, InputInfo, Inputs, Params, Sampler, remesh_mesh_owned,
    triangles_in_mask,
};
use anyhow::{Context, bail};
use deocclude::fsx;
use deocclude::labels::UnionFind;
use deocclude::mesh::MeshLimits;
use deocclude::mesh::blend::{self, BlendMask};
use deocclude::mesh::{Material, Mesh, Primitive, Texture};
use deocclude::tiles::{ContentRef, Tileset, WriteStats};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Name of the report written into the output tileset folder.
pub const REPORT_FILE: &str = "remesh.json";

/// Default of `--chunk-triangles`: about 0.7 GB of remesh working memory (~330 bytes per
/// triangle, `docs/reliability.md`).
pub const DEFAULT_CHUNK_TRIANGLES: usize = 2_000_000;

/// Merge distance of a tile with geometric error `geometric_error`: the base distance,
/// or half the tile's error when that is larger.
pub fn merge_distance_for(base: f64, geometric_error: f64) -> f64 {
    base.max(0.5 * geometric_error)
}

/// One content's figures.
#[derive(Debug, Clone, Serialize)]
pub struct TileReport {
    pub tile: usize,
    pub depth: usize,
    pub content: String,
    pub geometric_error: f64,
    pub merge_distance: f64,
    pub vertices_in: usize,
    pub vertices_out: usize,
    pub triangles_in: usize,
    pub triangles_out: usize,
    /// Triangles with a corner in the mask's geometry part, before and after.
    pub triangles_in_mask_before: usize,
    pub triangles_in_mask_after: usize,
}

/// One level of detail (tiles of one depth and geometric error), remeshed as one mesh or
/// chunk by chunk.
#[derive(Debug, Clone, Serialize)]
pub struct LevelReport {
    pub depth: usize,
    pub geometric_error: f64,
    pub tiles: usize,
    pub merge_distance: f64,
    pub points_moved: usize,
    pub points_merged: usize,
    /// Open edges of the whole level before and after (the topology guard keeps them).
    pub boundary_edges_before: usize,
    pub boundary_edges_after: usize,
    pub atlas_crops: usize,
    /// Chunks the level was remeshed in (1: as one mesh).
    pub chunks: usize,
    /// Input triangles of the level, and the most held at once (one chunk with its halo).
    pub triangles: usize,
    pub triangles_held_max: usize,
    /// Tiles loaded over all chunks (own tiles + halos), and those of them the region
    /// rule added beyond the `4d` halo.
    pub tiles_loaded: usize,
    pub tiles_added_for_regions: usize,
    /// Every chunk, in the order it was remeshed.
    pub chunk_list: Vec<ChunkReport>,
}

/// One chunk of a level: its own tiles, the `4d` halo and the tiles the region rule
/// added ([`missing_tiles`]), and the input triangles held (all of them together).
#[derive(Debug, Clone, Serialize)]
pub struct ChunkReport {
    pub own_tiles: usize,
    pub halo_tiles: usize,
    pub region_tiles: usize,
    /// Triangles of the own tiles and of the own tiles with the halo.
    pub own_triangles: usize,
    pub planned_triangles: usize,
    pub triangles_held: usize,
}

/// `remesh.json` of a tileset run.
#[derive(Debug, Clone, Serialize)]
pub struct TilesetReport {
    pub tool: String,
    pub version: String,
    pub inputs: Vec<InputInfo>,
    pub chunk_triangles: usize,
    pub levels: Vec<LevelReport>,
    pub tiles: Vec<TileReport>,
    pub written: WriteStats,
    pub seconds: f64,
}

/// Checks the output folder: a folder name, not the input's folder.
pub fn check_out(ts: &Tileset, out: &Path) -> anyhow::Result<()> {
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("json"))
    {
        bail!(
            "{}: with a tileset as --mesh, --out is the output tileset's folder",
            out.display()
        );
    }
    let same = match (ts.dir.canonicalize(), out.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        bail!(
            "{}: the output folder would replace the input tileset",
            out.display()
        );
    }
    Ok(())
}

/// Runs the stage on a tileset; `args.mesh` is its JSON, `args.out` the output folder.
pub fn run(args: &Args) -> anyhow::Result<TilesetReport> {
    if !(args.merge_distance.is_finite() && args.merge_distance > 0.0) {
        bail!(
            "--merge-distance must be a positive number of metres, got {}",
            args.merge_distance
        );
    }
    if args.merge_tolerance.is_nan() || args.merge_tolerance < 0.0 {
        bail!("--merge-tolerance must be a non-negative number of metres");
    }
    if !(16..=16384).contains(&args.atlas_max) || args.atlas_margin * 4 >= args.atlas_max {
        bail!("--atlas-max must be in 16..=16384 and larger than 4 × --atlas-margin");
    }
    if args.chunk_triangles == 0 {
        bail!("--chunk-triangles must be at least 1");
    }
    let pool = args.run.pool()?;
    pool.install(|| run_inner(args))
}

use crate::Args;

/// XY box `[x0, y0, x1, y1]` in the scene frame.
pub type Box2 = [f64; 4];

/// Distance between two XY boxes (0 when they touch or overlap).
pub fn box_distance(a: &Box2, b: &Box2) -> f64 {
    let dx = (a[0] - b[2]).max(b[0] - a[2]).max(0.0);
    let dy = (a[1] - b[3]).max(b[1] - a[3]).max(0.0);
    dx.hypot(dy)
}

/// The XY footprint of a mesh's vertices in the scene frame, as [`split`] uses it.
pub fn footprint(m: &Mesh) -> Box2 {
    let (lo, hi) = deocclude::mesh::bounding_box(m).unwrap_or(([0.0; 3], [0.0; 3]));
    let o = m.origin;
    [
        o[0] + lo[0] as f64,
        o[1] + lo[1] as f64,
        o[0] + hi[0] as f64,
        o[1] + hi[1] as f64,
    ]
}

/// Slack on every distance rule (f32 positions against f64 boxes).
const SLACK: f64 = 0.01;

/// Halo width around a chunk for merge distance `d`: a kept triangle started within `4d`.
pub fn halo_width(d: f64) -> f64 {
    4.0 * d + SLACK
}

/// Tiles (indices into `boxes`) not in `set` within `width` of one of its tiles.
pub fn halo(set: &[usize], boxes: &[Box2], width: f64) -> Vec<usize> {
    let mut inside = vec![false; boxes.len()];
    for &i in set {
        inside[i] = true;
    }
    (0..boxes.len())
        .filter(|&j| {
            !inside[j]
                && set
                    .iter()
                    .any(|&i| box_distance(&boxes[i], &boxes[j]) <= width)
        })
        .collect()
}

/// Cuts a level (tile footprints `boxes`, triangle counts `tris`) into chunks of
/// neighbouring tiles: the level is bisected across the longer side of its tile centres
/// until a chunk with its halo holds at most `budget` triangles, or is one tile. Every
/// tile is in exactly one chunk; each chunk is sorted.
pub fn plan_chunks(boxes: &[Box2], tris: &[usize], budget: usize, width: f64) -> Vec<Vec<usize>> {
    fn rec(
        set: Vec<usize>,
        boxes: &[Box2],
        tris: &[usize],
        budget: usize,
        width: f64,
        out: &mut Vec<Vec<usize>>,
    ) {
        let held: usize = set
            .iter()
            .chain(&halo(&set, boxes, width))
            .map(|&i| tris[i])
            .sum();
        if held <= budget || set.len() == 1 {
            out.push(set);
            return;
        }
        let centre = |i: usize, k: usize| (boxes[i][k] + boxes[i][k + 2]) / 2.0;
        let span = |k: usize| {
            let v = set.iter().map(|&i| centre(i, k));
            v.clone().fold(f64::NEG_INFINITY, f64::max) - v.fold(f64::INFINITY, f64::min)
        };
        let k = if span(0) >= span(1) { 0 } else { 1 };
        let mut by = set;
        by.sort_by(|&a, &b| centre(a, k).total_cmp(&centre(b, k)).then(a.cmp(&b)));
        let right = by.split_off(by.len() / 2);
        let mut left = by;
        left.sort_unstable();
        let mut right = right;
        right.sort_unstable();
        rec(left, boxes, tris, budget, width, out);
        rec(right, boxes, tris, budget, width, out);
    }
    let mut out = vec![];
    if !boxes.is_empty() {
        rec(
            (0..boxes.len()).collect(),
            boxes,
            tris,
            budget,
            width,
            &mut out,
        );
    }
    out
}

/// The region rule: tiles (indices into `others`, the level's tiles not loaded) that must
/// be loaded before `mesh` (the loaded tiles merged) can be remeshed exactly as the
/// whole level for the tiles with footprints `own`.
///
/// Changed points are those inside the mask with an inpainted height (the rule of
/// [`crate::geometry::process`]); regions are their connected sets under "closer than
/// `d` in XY" (a superset of the merge's 3D pairs) and "corners of one triangle". A
/// region matters when it holds a corner of a triangle that starts within `4d` of an own
/// tile; it is complete when its XY box, grown by `d`, meets no tile that is not loaded
/// (a point of such a tile, shared or within `d`, lies in its footprint).
pub fn missing_tiles(
    mesh: &Mesh,
    s: &Sampler<'_>,
    d: f64,
    own: &[Box2],
    others: &[Box2],
) -> Vec<usize> {
    if others.is_empty() {
        return vec![];
    }
    let w = Welded::new(mesh);
    let np = w.points.len();
    let changed: Vec<bool> = w
        .points
        .par_iter()
        .map(|p| {
            let (x, y) = (p[0] as f64, p[1] as f64);
            s.in_geometry(x, y) && s.height(x, y).is_some_and(|h| h.is_finite())
        })
        .collect();
    let mut uf = UnionFind::new(np);
    let tris = w.triangles(mesh);
    for t in &tris {
        let c: Vec<u32> = t.iter().copied().filter(|&p| changed[p as usize]).collect();
        for k in 1..c.len() {
            uf.union(c[0], c[k]);
        }
    }
    // XY pairs closer than d: cells of side d, each point against the 3 × 3 cells.
    let mut cells: crate::fxhash::FxHashMap<(i64, i64), Vec<u32>> =
        crate::fxhash::map_with_capacity(64);
    let key = |p: &[f32; 3]| {
        (
            (p[0] as f64 / d).floor() as i64,
            (p[1] as f64 / d).floor() as i64,
        )
    };
    for (i, p) in w.points.iter().enumerate() {
        if changed[i] {
            cells.entry(key(p)).or_default().push(i as u32);
        }
    }
    let d2 = d * d;
    for (i, p) in w.points.iter().enumerate() {
        if !changed[i] {
            continue;
        }
        let (cx, cy) = key(p);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let Some(list) = cells.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &j in list {
                    if j as usize <= i {
                        continue;
                    }
                    let q = w.points[j as usize];
                    let (ex, ey) = (p[0] as f64 - q[0] as f64, p[1] as f64 - q[1] as f64);
                    if ex * ex + ey * ey < d2 {
                        uf.union(i as u32, j);
                    }
                }
            }
        }
    }
    let o = mesh.origin;
    let reach = halo_width(d);
    let mut needed = vec![false; np];
    for t in &tris {
        if !t.iter().any(|&p| changed[p as usize]) {
            continue;
        }
        let (mut x, mut y) = (0.0, 0.0);
        for &p in t {
            x += w.points[p as usize][0] as f64 / 3.0;
            y += w.points[p as usize][1] as f64 / 3.0;
        }
        let c = [o[0] + x, o[1] + y, o[0] + x, o[1] + y];
        if own.iter().any(|b| box_distance(b, &c) <= reach) {
            for &p in t {
                if changed[p as usize] {
                    let r = uf.find(p);
                    needed[r as usize] = true;
                }
            }
        }
    }
    let mut boxes: BTreeMap<u32, Box2> = BTreeMap::new();
    for (i, p) in w.points.iter().enumerate() {
        if !changed[i] {
            continue;
        }
        let r = uf.find(i as u32);
        if !needed[r as usize] {
            continue;
        }
        let (x, y) = (o[0] + p[0] as f64, o[1] + p[1] as f64);
        let b = boxes.entry(r).or_insert([x, y, x, y]);
        *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
    }
    (0..others.len())
        .filter(|&j| {
            boxes
                .values()
                .any(|b| box_distance(b, &others[j]) <= d + SLACK)
        })
        .collect()
}

/// The images and materials of a level in the order the whole-level merge
/// ([`deocclude::tiles::merge`]) gives them (first seen, identical ones once), built one
/// tile at a time; images are told apart by a SHA-256 of their name and pixels.
#[derive(Debug, Default)]
pub struct Catalogue {
    images: Vec<[u8; 32]>,
    /// With `base_color_texture.image` an index into `images`.
    materials: Vec<Material>,
}

fn texture_digest(t: &Texture) -> [u8; 32] {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    match &t.name {
        Some(n) => {
            h.update([1u8]);
            h.update((n.len() as u64).to_le_bytes());
            h.update(n.as_bytes());
        }
        None => h.update([0u8]),
    }
    h.update(t.image.width().to_le_bytes());
    h.update(t.image.height().to_le_bytes());
    h.update(t.image.as_raw());
    h.finalize().into()
}

impl Catalogue {
    /// Adds a tile's images and materials; returns their catalogue indices.
    pub fn add(&mut self, m: &Mesh) -> (Vec<usize>, Vec<usize>) {
        let images: Vec<usize> = m
            .images
            .iter()
            .map(|t| {
                let h = texture_digest(t);
                self.images.iter().position(|o| *o == h).unwrap_or_else(|| {
                    self.images.push(h);
                    self.images.len() - 1
                })
            })
            .collect();
        let materials = m
            .materials
            .iter()
            .map(|mat| {
                let mut mat = mat.clone();
                if let Some(t) = &mut mat.base_color_texture {
                    t.image = images[t.image];
                }
                self.materials
                    .iter()
                    .position(|o| *o == mat)
                    .unwrap_or_else(|| {
                        self.materials.push(mat);
                        self.materials.len() - 1
                    })
            })
            .collect();
        (images, materials)
    }
}

/// What the first pass keeps of one content.
#[derive(Debug, Clone)]
struct TileInfo {
    r: ContentRef,
    footprint: Box2,
    triangles: usize,
    origin: [f64; 3],
    images: Vec<usize>,
    materials: Vec<usize>,
}

/// Merges loaded tiles `(info, mesh)` (in level order) as the whole-level merge would
/// have them: relative to `origin`, images and materials in catalogue order. The tiles'
/// images have been moved into `store` (catalogue index → image, one copy however many
/// tiles share it); they are moved out of it with `take`, else copied.
fn merge_in_level_order(
    tiles: Vec<(&TileInfo, Mesh)>,
    store: &mut BTreeMap<usize, Texture>,
    take: bool,
    cat: &Catalogue,
    origin: [f64; 3],
) -> Mesh {
    let mut used_i = vec![false; cat.images.len()];
    let mut used_m = vec![false; cat.materials.len()];
    for (info, _) in &tiles {
        info.images.iter().for_each(|&i| used_i[i] = true);
        info.materials.iter().for_each(|&m| used_m[m] = true);
    }
    let index = |used: &[bool]| -> Vec<usize> {
        let mut n = 0;
        used.iter()
            .map(|&u| {
                n += usize::from(u);
                n.wrapping_sub(1)
            })
            .collect()
    };
    let (ii, mi) = (index(&used_i), index(&used_m));
    let mut out = Mesh {
        origin,
        ..Default::default()
    };
    out.materials = cat
        .materials
        .iter()
        .zip(&used_m)
        .filter(|(_, u)| **u)
        .map(|(m, _)| {
            let mut m = m.clone();
            if let Some(t) = &mut m.base_color_texture {
                t.image = ii[t.image];
            }
            m
        })
        .collect();
    out.images = (0..cat.images.len())
        .filter(|&i| used_i[i])
        .map(|i| {
            let t = if take {
                store.remove(&i)
            } else {
                store.get(&i).cloned()
            };
            t.expect("every used image is in the store")
        })
        .collect();
    for (info, m) in tiles {
        let m = deocclude::tiles::reorigin(m, origin);
        for mut p in m.primitives {
            p.material = p.material.map(|i| mi[info.materials[i]]);
            out.primitives.push(p);
        }
    }
    out
}

fn run_inner(args: &Args) -> anyhow::Result<TilesetReport> {
    let t0 = Instant::now();
    let json = deocclude::tiles::tileset_file(&args.mesh);
    let ts = Tileset::open(&json)?;
    check_out(&ts, &args.out)?;
    let inputs = Inputs::load(&args.scene, &args.masks, &args.inpainted)?;
    let sha = fsx::sha256_file(&json)?;
    let src = &inputs.scene.manifest.source;
    if !args.force && !src.sha256.eq_ignore_ascii_case(&sha) {
        bail!(
            "{}: not the tileset the scene was rendered from (the scene records {}); pass \
             --force to use it anyway",
            json.display(),
            src.path
        );
    }
    let up = args.mesh_input.up_axis();
    let limits = MeshLimits::default();
    let refs = ts.contents();
    let pb = deocclude::progress::bar(refs.len() as u64, "remesh tiles", args.run.quiet);
    let mut levels = vec![];
    // One level of detail is remeshed as one mesh (or chunk by chunk with the same
    // result, module docs) and cut back into its tiles, so vertex merges near a tile
    // border are the same on both sides (no cracks between tiles).
    let mut groups: BTreeMap<(usize, u64), Vec<ContentRef>> = BTreeMap::new();
    for &r in &refs {
        let t = &ts.tiles[r.0];
        groups
            .entry((t.depth, t.geometric_error.to_bits()))
            .or_default()
            .push(r);
    }
    let stage = fsx::StagingDir::new(&args.out)?;
    let mut writer = ts.writer(stage.path()).compress(args.output.compress);
    let mut tiles = Vec::with_capacity(refs.len());
    let ctx = |r: ContentRef| format!("tile {} ({})", r.0, ts.tiles[r.0].contents[r.1].rel);
    let load = |r: ContentRef| ts.load_content(r, up, &limits).with_context(|| ctx(r));
    for group in groups.values() {
        let tile = &ts.tiles[group[0].0];
        let merge_distance = merge_distance_for(args.merge_distance, tile.geometric_error);
        let params = Params {
            geometry: GeometryParams {
                merge_distance,
                merge_tolerance: args.merge_tolerance,
            },
            atlas: AtlasParams {
                max_side: args.atlas_max,
                margin: args.atlas_margin,
            },
        };
        // First pass, one content at a time: footprints, sizes, images and materials.
        let mut cat = Catalogue::default();
        let mut infos = Vec::with_capacity(group.len());
        for &r in group {
            let m = load(r)?;
            let (images, materials) = cat.add(&m);
            infos.push(TileInfo {
                r,
                footprint: footprint(&m),
                triangles: m.triangle_count(),
                origin: m.origin,
                images,
                materials,
            });
        }
        let boxes: Vec<Box2> = infos.iter().map(|i| i.footprint).collect();
        let tris: Vec<usize> = infos.iter().map(|i| i.triangles).collect();
        let width = halo_width(merge_distance);
        let chunks = plan_chunks(&boxes, &tris, args.chunk_triangles, width);
        let mut lr = LevelReport {
            depth: tile.depth,
            geometric_error: tile.geometric_error,
            tiles: group.len(),
            merge_distance,
            points_moved: 0,
            points_merged: 0,
            boundary_edges_before: 0,
            boundary_edges_after: 0,
            atlas_crops: 0,
            chunks: chunks.len(),
            triangles: tris.iter().sum(),
            triangles_held_max: 0,
            tiles_loaded: 0,
            tiles_added_for_regions: 0,
            chunk_list: Vec::with_capacity(chunks.len()),
        };
        let mut level_tiles: Vec<(usize, TileReport)> = Vec::with_capacity(group.len());
        for own in &chunks {
            let mut loaded: Vec<usize> = own.clone();
            loaded.extend(halo(own, &boxes, width));
            loaded.sort_unstable();
            let planned = loaded.len();
            let planned_triangles: usize = loaded.iter().map(|&i| tris[i]).sum();
            let own_boxes: Vec<Box2> = own.iter().map(|&i| boxes[i]).collect();
            // Loaded meshes (level index → mesh) and the own tiles' input figures.
            // Loaded meshes (level index → mesh, images moved to `store`).
            let mut meshes: BTreeMap<usize, Mesh> = BTreeMap::new();
            let mut store: BTreeMap<usize, Texture> = BTreeMap::new();
            let mut before: BTreeMap<usize, (usize, usize, usize)> = BTreeMap::new();
            let mesh = loop {
                for &i in &loaded {
                    if meshes.contains_key(&i) {
                        continue;
                    }
                    let mut m = load(infos[i].r)?;
                    if own.binary_search(&i).is_ok() {
                        let s = inputs.sampler(m.origin);
                        before.insert(
                            i,
                            (
                                m.vertex_count(),
                                m.triangle_count(),
                                triangles_in_mask(&m, &s),
                            ),
                        );
                    }
                    // Tiles often carry the same textures: keep one copy.
                    for (k, t) in std::mem::take(&mut m.images).into_iter().enumerate() {
                        store.entry(infos[i].images[k]).or_insert(t);
                    }
                    meshes.insert(i, m);
                }
                let others: Vec<usize> = (0..infos.len())
                    .filter(|i| loaded.binary_search(i).is_err())
                    .collect();
                if others.is_empty() {
                    // The whole level: nothing can be missing.
                    let all = std::mem::take(&mut meshes);
                    break merge_in_level_order(
                        all.into_iter().map(|(i, m)| (&infos[i], m)).collect(),
                        &mut store,
                        true,
                        &cat,
                        infos[0].origin,
                    );
                }
                let merged = merge_in_level_order(
                    meshes
                        .iter()
                        .map(|(&i, m)| (&infos[i], m.clone()))
                        .collect(),
                    &mut store,
                    false,
                    &cat,
                    infos[0].origin,
                );
                let other_boxes: Vec<Box2> = others.iter().map(|&i| boxes[i]).collect();
                let s = inputs.sampler(merged.origin);
                let add = missing_tiles(&merged, &s, merge_distance, &own_boxes, &other_boxes);
                if add.is_empty() {
                    break merged;
                }
                lr.tiles_added_for_regions += add.len();
                loaded.extend(add.into_iter().map(|j| others[j]));
                loaded.sort_unstable();
            };
            drop((meshes, store));
            lr.tiles_loaded += loaded.len();
            lr.triangles_held_max = lr.triangles_held_max.max(mesh.triangle_count());
            lr.chunk_list.push(ChunkReport {
                own_tiles: own.len(),
                halo_tiles: planned - own.len(),
                region_tiles: loaded.len() - planned,
                own_triangles: own.iter().map(|&i| tris[i]).sum(),
                planned_triangles,
                triangles_held: mesh.triangle_count(),
            });
            let (out, rep) = remesh_mesh_owned(mesh, &inputs, &params).with_context(|| {
                format!(
                    "level {} ({} tiles, chunk of {})",
                    tile.depth,
                    group.len(),
                    own.len()
                )
            })?;
            let lb: Vec<Box2> = loaded.iter().map(|&i| boxes[i]).collect();
            let assigned = (loaded.len() > 1).then(|| assign(&out, &lb));
            let mut whole = Some(out);
            for (k, &i) in loaded.iter().enumerate() {
                let Some(&(vertices_in, triangles_in, in_mask_before)) = before.get(&i) else {
                    continue;
                };
                let cut = match &assigned {
                    Some(a) => part(whole.as_ref().expect("the chunk's mesh"), &a[k]),
                    None => whole.take().expect("one tile, one part"),
                };
                let r = infos[i].r;
                let t = &ts.tiles[r.0];
                let s = inputs.sampler(cut.origin);
                level_tiles.push((
                    i,
                    TileReport {
                        tile: r.0,
                        depth: t.depth,
                        content: t.contents[r.1].rel.clone(),
                        geometric_error: t.geometric_error,
                        merge_distance,
                        vertices_in,
                        vertices_out: cut.vertex_count(),
                        triangles_in,
                        triangles_out: cut.triangle_count(),
                        triangles_in_mask_before: in_mask_before,
                        triangles_in_mask_after: triangles_in_mask(&cut, &s),
                    },
                ));
                writer.add(r, &cut).with_context(|| ctx(r))?;
                pb.inc(1);
            }
            lr.points_moved += rep.geometry.points_moved;
            lr.points_merged += rep.geometry.points_merged;
            lr.boundary_edges_before += rep.geometry.boundary_edges_before;
            lr.boundary_edges_after += rep.geometry.boundary_edges_after;
            lr.atlas_crops += rep.output.atlas_crops;
        }
        levels.push(lr);
        // Tiles in level order, whatever order the chunks wrote them in.
        level_tiles.sort_by_key(|t| t.0);
        tiles.extend(level_tiles.into_iter().map(|t| t.1));
    }
    let extras = serde_json::json!({
        "deocclude_remesh": {
            "description": "Occluders removed by deocclude remesh: inpainted heights, \
                distance-merged vertices, inpainted color through TEXCOORD_1 atlases.",
            "merge_distance": args.merge_distance,
        }
    });
    let written = writer.finish(Some(extras))?;
    let report = TilesetReport {
        tool: "remesh".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        inputs: inputs.report_inputs("tileset", &json, sha),
        chunk_triangles: args.chunk_triangles,
        levels,
        tiles,
        written,
        seconds: t0.elapsed().as_secs_f64(),
    };
    fsx::write_json_atomic(&stage.path().join(REPORT_FILE), &report)?;
    stage.commit()?;
    pb.finish_and_clear();
    if !args.run.quiet {
        let moved: usize = report.levels.iter().map(|t| t.points_moved).sum();
        let merged: usize = report.levels.iter().map(|t| t.points_merged).sum();
        let before: usize = report
            .tiles
            .iter()
            .map(|t| t.triangles_in_mask_before)
            .sum();
        let after: usize = report.tiles.iter().map(|t| t.triangles_in_mask_after).sum();
        let chunks: usize = report.levels.iter().map(|l| l.chunks).sum();
        let held = report
            .levels
            .iter()
            .map(|l| l.triangles_held_max)
            .max()
            .unwrap_or(0);
        eprintln!(
            "remesh: tileset of {} tiles, {} contents: {moved} vertices moved, {merged} merged, \
             {before} → {after} triangles touching the mask, {} bounding volumes grown, \
             {chunks} chunk(s), at most {held} triangles held, {:.2} s → {}",
            report.written.tiles,
            report.written.contents,
            report.written.volumes_grown,
            report.seconds,
            args.out.join(deocclude::tiles::TILESET_FILE).display()
        );
    }
    Ok(report)
}

/// Cuts `out` (one remeshed level) into one mesh per tile of `sources` (that level's input
/// tiles): each triangle goes to the tile whose input footprint (XY bounding box) holds its
/// centroid, the nearest one where none does. Every triangle goes to exactly one tile, so
/// the tiles together are `out`, crack-free. Unused materials and images are dropped and
/// remesh's blend-mask description (root extras) renumbered.
pub fn split(out: &Mesh, sources: &[Mesh]) -> Vec<Mesh> {
    let boxes: Vec<Box2> = sources.iter().map(footprint).collect();
    split_boxes(out, &boxes)
}

/// [`split`] with the tiles' footprints given ([`footprint`] of each input tile).
pub fn split_boxes(out: &Mesh, boxes: &[Box2]) -> Vec<Mesh> {
    let assigned = assign(out, boxes);
    (0..boxes.len()).map(|s| part(out, &assigned[s])).collect()
}

/// The triangles of `out` each tile of [`split`] gets: per tile, `(primitive, triangle)`
/// in primitive and triangle order.
pub fn assign(out: &Mesh, boxes: &[Box2]) -> Vec<Vec<(u32, u32)>> {
    let owner = |x: f64, y: f64| -> usize {
        let d = |b: &[f64; 4]| {
            let dx = (b[0] - x).max(x - b[2]).max(0.0);
            let dy = (b[1] - y).max(y - b[3]).max(0.0);
            // Inside: prefer the box whose centre is nearest (shared borders).
            let c = ((b[0] + b[2]) / 2.0 - x).hypot((b[1] + b[3]) / 2.0 - y);
            (dx.hypot(dy), c)
        };
        (0..boxes.len())
            .min_by(|&a, &b| d(&boxes[a]).partial_cmp(&d(&boxes[b])).expect("finite"))
            .unwrap_or(0)
    };
    let o = out.origin;
    let mut parts: Vec<Vec<(u32, u32)>> = vec![vec![]; boxes.len()];
    for (pi, p) in out.primitives.iter().enumerate() {
        for (ti, t) in p.indices.iter().enumerate() {
            let (mut x, mut y) = (0.0, 0.0);
            for &i in t {
                x += p.positions[i as usize][0] as f64 / 3.0;
                y += p.positions[i as usize][1] as f64 / 3.0;
            }
            parts[owner(o[0] + x, o[1] + y)].push((pi as u32, ti as u32));
        }
    }
    parts
}

/// One tile's mesh cut from `out`: the triangles `tris` ([`assign`]), only the vertices,
/// materials and images they use. Built one tile at a time, so a chunk never holds
/// more than one cut tile (each may carry a copy of an atlas page).
pub fn part(out: &Mesh, tris: &[(u32, u32)]) -> Mesh {
    let mut prims: Vec<Primitive> = vec![];
    // Output primitive index → part primitive index.
    let mut pmap: Vec<Option<usize>> = vec![None; out.primitives.len()];
    for run in tris.chunk_by(|a, b| a.0 == b.0) {
        let pi = run[0].0 as usize;
        let p = &out.primitives[pi];
        pmap[pi] = Some(prims.len());
        prims.push(compact(
            p,
            run.iter().map(|&(_, t)| p.indices[t as usize]).collect(),
        ));
    }
    prune(out, prims, &pmap)
}

/// The primitive of `tris` (indices into `p`'s vertices) with only its vertices.
fn compact(p: &Primitive, tris: Vec<[u32; 3]>) -> Primitive {
    let mut remap = vec![u32::MAX; p.positions.len()];
    let mut keep: Vec<u32> = vec![];
    let indices = tris
        .into_iter()
        .map(|t| {
            t.map(|i| {
                if remap[i as usize] == u32::MAX {
                    remap[i as usize] = keep.len() as u32;
                    keep.push(i);
                }
                remap[i as usize]
            })
        })
        .collect();
    fn pick<T: Copy>(v: &Option<Vec<T>>, keep: &[u32]) -> Option<Vec<T>> {
        v.as_ref()
            .map(|v| keep.iter().map(|&i| v[i as usize]).collect())
    }
    Primitive {
        positions: keep.iter().map(|&i| p.positions[i as usize]).collect(),
        normals: pick(&p.normals, &keep),
        uv0: pick(&p.uv0, &keep),
        uv1: pick(&p.uv1, &keep),
        colors: pick(&p.colors, &keep),
        indices,
        material: p.material,
    }
}

/// A mesh of `prims` (cut from `out`) with only the materials and images they use.
fn prune(out: &Mesh, mut prims: Vec<Primitive>, pmap: &[Option<usize>]) -> Mesh {
    // remesh wrote this description itself (output.rs drops any the input carried).
    let desc = BlendMask::from_extras(out.extras.as_ref())
        .expect("remesh's own blend-mask description follows its schema");
    let empty = BlendMask::default();
    let d = desc.as_ref().unwrap_or(&empty);
    // Materials used, plus the original materials of kept atlas primitives (for folding).
    let mut used_m = vec![false; out.materials.len()];
    for p in &prims {
        if let Some(m) = p.material {
            used_m[m] = true;
        }
    }
    for (k, &ap) in d.atlas_primitives.iter().enumerate() {
        if pmap.get(ap).copied().flatten().is_some()
            && let Some(Some(m)) = d.source_materials.get(k)
        {
            used_m[*m] = true;
        }
    }
    let mut used_i = vec![false; out.images.len()];
    for (m, mat) in out.materials.iter().enumerate() {
        if used_m[m]
            && let Some(t) = &mat.base_color_texture
        {
            used_i[t.image] = true;
        }
    }
    let kept_pages: Vec<&blend::Page> = d
        .pages
        .iter()
        .filter(|p| p.atlas_image.is_some_and(|i| used_i.get(i) == Some(&true)))
        .collect();
    for p in &kept_pages {
        if let Some(b) = p.blend_image
            && b < used_i.len()
        {
            used_i[b] = true;
        }
    }
    let renumber = |used: &[bool]| -> Vec<Option<usize>> {
        let mut n = 0;
        used.iter()
            .map(|&u| {
                u.then(|| {
                    n += 1;
                    n - 1
                })
            })
            .collect()
    };
    let (mmap, imap) = (renumber(&used_m), renumber(&used_i));
    let mut mesh = Mesh {
        origin: out.origin,
        primitives: vec![],
        materials: vec![],
        images: vec![],
        extras: out.extras.clone(),
    };
    for (m, mat) in out.materials.iter().enumerate() {
        if used_m[m] {
            let mut mat = mat.clone();
            if let Some(t) = &mut mat.base_color_texture {
                t.image = imap[t.image].expect("used image");
            }
            mesh.materials.push(mat);
        }
    }
    mesh.images = out
        .images
        .iter()
        .zip(&used_i)
        .filter(|(_, u)| **u)
        .map(|(i, _)| i.clone())
        .collect();
    for p in &mut prims {
        p.material = p.material.map(|m| mmap[m].expect("used material"));
    }
    mesh.primitives = prims;
    if desc.is_some() {
        let mut part = BlendMask {
            description: d.description.clone(),
            texcoord: d.texcoord,
            ..Default::default()
        };
        for (k, &ap) in d.atlas_primitives.iter().enumerate() {
            if let Some(np) = pmap.get(ap).copied().flatten() {
                part.atlas_primitives.push(np);
                part.source_materials.push(
                    d.source_materials
                        .get(k)
                        .copied()
                        .flatten()
                        .and_then(|m| mmap[m]),
                );
            }
        }
        part.atlas_materials = d
            .atlas_materials
            .iter()
            .filter_map(|&m| mmap.get(m).copied().flatten())
            .collect();
        let new_image = |i: Option<usize>| i.and_then(|i| imap.get(i).copied().flatten());
        part.pages = kept_pages
            .iter()
            .map(|p| blend::Page {
                atlas_image: new_image(p.atlas_image),
                blend_image: new_image(p.blend_image),
                ..(*p).clone()
            })
            .collect();
        if part.atlas_primitives.is_empty() {
            BlendMask::remove_from(&mut mesh.extras);
        } else {
            part.insert_into(&mut mesh.extras);
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4 × 4 grid of 10 × 10 m tile footprints sharing their borders.
    fn grid() -> Vec<Box2> {
        (0..16)
            .map(|i| {
                let (x, y) = ((i % 4) as f64 * 10.0, (i / 4) as f64 * 10.0);
                [x, y, x + 10.0, y + 10.0]
            })
            .collect()
    }

    #[test]
    fn chunks_cover_every_tile_once_within_the_budget() {
        let boxes = grid();
        let tris = vec![100; 16];
        let w = halo_width(0.4);
        // Touching tiles are neighbours; a corner has 3, an inner tile 8.
        assert_eq!(halo(&[0], &boxes, w), vec![1, 4, 5]);
        assert_eq!(halo(&[5], &boxes, w).len(), 8);
        assert_eq!(
            plan_chunks(&boxes, &tris, 10_000, w),
            vec![(0..16).collect::<Vec<_>>()]
        );
        assert_eq!(plan_chunks(&boxes, &tris, 1, w).len(), 16);
        for budget in [900, 1200, 1500] {
            let chunks = plan_chunks(&boxes, &tris, budget, w);
            let mut seen: Vec<usize> = chunks.iter().flatten().copied().collect();
            seen.sort_unstable();
            assert_eq!(seen, (0..16).collect::<Vec<_>>(), "budget {budget}");
            for c in &chunks {
                let held: usize = c.iter().chain(&halo(c, &boxes, w)).map(|&i| tris[i]).sum();
                assert!(held <= budget || c.len() == 1, "{c:?}: {held} > {budget}");
            }
            assert!(chunks.len() > 1 && chunks.len() < 16, "budget {budget}");
        }
        assert_eq!(box_distance(&boxes[0], &boxes[2]), 10.0);
        assert_eq!(box_distance(&boxes[0], &boxes[5]), 0.0);
    }
}
