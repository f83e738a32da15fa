//! `remesh` on a 3D Tiles tileset (`remesh --mesh IN/tileset.json --out DIR`): every
//! tile's content goes through [`remesh_mesh`] at its own level of detail and the cleaned
//! tileset, with the same tree, is written to the folder `DIR` (`docs/3d-tiles.md`).
//!
//! Each content is read into the scene frame ([`deocclude::tiles`]), so the masks and
//! inpainted heights and colours of the one scene apply to every level: a coarse tile
//! samples them at its own vertices, i.e. at its resolution. The merge distance grows
//! with the tile's geometric error ([`merge_distance_for`]): a tile that may be off by
//! `e` metres can merge changed vertices up to `e/2` apart without being worse than
//! it already is. Bounding volumes are grown where the new content needs it and
//! geometric errors are kept (`Tileset::write`). The whole folder is written at once.

use crate::{
    AtlasParams, GeometryParams, InputInfo, Inputs, Params, Up, remesh_mesh, triangles_in_mask,
};
use anyhow::{Context, bail};
use deocclude::fsx;
use deocclude::mesh::{Mesh, Primitive};
use deocclude::mesh::{MeshLimits, UpAxis};
use deocclude::tiles::{ContentRef, Tileset, WriteStats};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Name of the report written into the output tileset folder.
pub const REPORT_FILE: &str = "remesh.json";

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
    pub triangles_in_mask_before: usize,
    pub triangles_in_mask_after: usize,
}

/// One level of detail (tiles of one depth and geometric error), remeshed as one mesh.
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
}

/// `remesh.json` of a tileset run.
#[derive(Debug, Clone, Serialize)]
pub struct TilesetReport {
    pub tool: String,
    pub version: String,
    pub inputs: Vec<InputInfo>,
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
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(j) = args.jobs {
        if j == 0 {
            bail!("--jobs must be at least 1");
        }
        builder = builder.num_threads(j);
    }
    let pool = builder.build().context("cannot start the worker threads")?;
    pool.install(|| run_inner(args))
}

use crate::Args;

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
    let up = args.up.map(|u| match u {
        Up::Y => UpAxis::Y,
        Up::Z => UpAxis::Z,
    });
    let limits = MeshLimits::default();
    let refs = ts.contents();
    let pb = deocclude::progress::bar(refs.len() as u64, "remesh tiles", args.quiet);
    let mut levels = vec![];
    // One level of detail is remeshed as one mesh and cut back into its tiles, so vertex
    // merges near a tile border are the same on both sides (no cracks between tiles).
    let mut groups: BTreeMap<(usize, u64), Vec<ContentRef>> = BTreeMap::new();
    for &r in &refs {
        let t = &ts.tiles[r.0];
        groups
            .entry((t.depth, t.geometric_error.to_bits()))
            .or_default()
            .push(r);
    }
    let mut meshes = Vec::with_capacity(refs.len());
    let mut tiles = Vec::with_capacity(refs.len());
    for group in groups.values() {
        let ctx = |r: ContentRef| format!("tile {} ({})", r.0, ts.tiles[r.0].contents[r.1].rel);
        let inputs_g = group
            .iter()
            .map(|&r| ts.load_content(r, up, &limits).with_context(|| ctx(r)))
            .collect::<anyhow::Result<Vec<_>>>()?;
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
        let level = deocclude::tiles::merge(inputs_g.clone());
        let (out, rep) = remesh_mesh(&level, &inputs, &params)
            .with_context(|| format!("level {} ({} tiles)", tile.depth, group.len()))?;
        let parts = if group.len() == 1 {
            vec![out]
        } else {
            split(&out, &inputs_g)
        };
        for ((&r, input), part) in group.iter().zip(&inputs_g).zip(parts) {
            let t = &ts.tiles[r.0];
            let s = inputs.sampler(part.origin);
            let si = inputs.sampler(input.origin);
            tiles.push(TileReport {
                tile: r.0,
                depth: t.depth,
                content: t.contents[r.1].rel.clone(),
                geometric_error: t.geometric_error,
                merge_distance,
                vertices_in: input.vertex_count(),
                vertices_out: part.vertex_count(),
                triangles_in: input.triangle_count(),
                triangles_out: part.triangle_count(),
                triangles_in_mask_before: triangles_in_mask(input, &si),
                triangles_in_mask_after: triangles_in_mask(&part, &s),
            });
            meshes.push((r, part));
        }
        levels.push(LevelReport {
            depth: tile.depth,
            geometric_error: tile.geometric_error,
            tiles: group.len(),
            merge_distance,
            points_moved: rep.geometry.points_moved,
            points_merged: rep.geometry.points_merged,
            boundary_edges_before: rep.geometry.boundary_edges_before,
            boundary_edges_after: rep.geometry.boundary_edges_after,
            atlas_crops: rep.output.atlas_crops,
        });
        pb.inc(group.len() as u64);
    }
    let stage = fsx::StagingDir::new(&args.out)?;
    let extras = serde_json::json!({
        "deocclude_remesh": {
            "description": "Occluders removed by deocclude remesh: inpainted heights, \
                distance-merged vertices, inpainted color through TEXCOORD_1 atlases.",
            "merge_distance": args.merge_distance,
        }
    });
    let written = ts.write(stage.path(), &meshes, Some(extras))?;
    let report = TilesetReport {
        tool: "remesh".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        inputs: vec![
            InputInfo {
                role: "tileset".into(),
                path: json.display().to_string(),
                sha256: sha,
            },
            InputInfo {
                role: "scene".into(),
                path: args.scene.display().to_string(),
                sha256: inputs.scene.manifest_sha256.clone(),
            },
            InputInfo {
                role: "masks".into(),
                path: args.masks.display().to_string(),
                sha256: inputs.masks_sha256.clone(),
            },
            InputInfo {
                role: "inpainted".into(),
                path: args.inpainted.display().to_string(),
                sha256: inputs.inpainted_sha256.clone(),
            },
        ],
        levels,
        tiles,
        written,
        seconds: t0.elapsed().as_secs_f64(),
    };
    fsx::write_json_atomic(&stage.path().join(REPORT_FILE), &report)?;
    stage.commit()?;
    pb.finish_and_clear();
    if !args.quiet {
        let moved: usize = report.levels.iter().map(|t| t.points_moved).sum();
        let merged: usize = report.levels.iter().map(|t| t.points_merged).sum();
        let before: usize = report
            .tiles
            .iter()
            .map(|t| t.triangles_in_mask_before)
            .sum();
        let after: usize = report.tiles.iter().map(|t| t.triangles_in_mask_after).sum();
        eprintln!(
            "remesh: tileset of {} tiles, {} contents: {moved} vertices moved, {merged} merged, \
             {before} → {after} triangles touching the mask, {} bounding volumes grown, \
             {:.2} s → {}",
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
    let boxes: Vec<[f64; 4]> = sources
        .iter()
        .map(|m| {
            let (lo, hi) = deocclude::mesh::bounding_box(m).unwrap_or(([0.0; 3], [0.0; 3]));
            let o = m.origin;
            [
                o[0] + lo[0] as f64,
                o[1] + lo[1] as f64,
                o[0] + hi[0] as f64,
                o[1] + hi[1] as f64,
            ]
        })
        .collect();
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
    let mut parts: Vec<Vec<Primitive>> = vec![vec![]; sources.len()];
    // Per part: output primitive index → part primitive index.
    let mut prim_map: Vec<Vec<Option<usize>>> =
        vec![vec![None; out.primitives.len()]; sources.len()];
    for (pi, p) in out.primitives.iter().enumerate() {
        let mut tris: Vec<Vec<[u32; 3]>> = vec![vec![]; sources.len()];
        for t in &p.indices {
            let (mut x, mut y) = (0.0, 0.0);
            for &i in t {
                x += p.positions[i as usize][0] as f64 / 3.0;
                y += p.positions[i as usize][1] as f64 / 3.0;
            }
            tris[owner(o[0] + x, o[1] + y)].push(*t);
        }
        for (s, tris) in tris.into_iter().enumerate() {
            if tris.is_empty() {
                continue;
            }
            prim_map[s][pi] = Some(parts[s].len());
            parts[s].push(compact(p, tris));
        }
    }
    parts
        .into_iter()
        .zip(prim_map)
        .map(|(prims, pmap)| prune(out, prims, &pmap))
        .collect()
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
    let desc = out
        .extras
        .as_ref()
        .and_then(|e| e.get("deocclude_blend_mask"))
        .cloned();
    let uints = |v: Option<&serde_json::Value>| -> Vec<Option<usize>> {
        v.and_then(|v| v.as_array())
            .map(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect())
            .unwrap_or_default()
    };
    let atlas_prims = uints(desc.as_ref().and_then(|d| d.get("atlas_primitives")));
    let source_mats = uints(desc.as_ref().and_then(|d| d.get("source_materials")));
    // Materials used, plus the original materials of kept atlas primitives (for folding).
    let mut used_m = vec![false; out.materials.len()];
    for p in &prims {
        if let Some(m) = p.material {
            used_m[m] = true;
        }
    }
    for (k, ap) in atlas_prims.iter().enumerate() {
        if ap.and_then(|ap| pmap.get(ap).copied().flatten()).is_some()
            && let Some(Some(m)) = source_mats.get(k)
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
    let pages: Vec<serde_json::Value> = desc
        .as_ref()
        .and_then(|d| d.get("pages"))
        .and_then(|p| p.as_array())
        .cloned()
        .unwrap_or_default();
    let page_img =
        |p: &serde_json::Value, k: &str| p.get(k).and_then(|v| v.as_u64()).map(|v| v as usize);
    let kept_pages: Vec<&serde_json::Value> = pages
        .iter()
        .filter(|p| page_img(p, "atlas_image").is_some_and(|i| used_i.get(i) == Some(&true)))
        .collect();
    for p in &kept_pages {
        if let Some(b) = page_img(p, "blend_image")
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
    if let (Some(mut d), Some(serde_json::Value::Object(root))) = (desc, mesh.extras.as_mut()) {
        let mut aps = vec![];
        let mut sms = vec![];
        for (k, ap) in atlas_prims.iter().enumerate() {
            if let Some(np) = ap.and_then(|ap| pmap.get(ap).copied().flatten()) {
                aps.push(np);
                sms.push(source_mats.get(k).copied().flatten().and_then(|m| mmap[m]));
            }
        }
        let ams: Vec<usize> = uints(d.get("atlas_materials"))
            .into_iter()
            .flatten()
            .filter_map(|m| mmap.get(m).copied().flatten())
            .collect();
        let pages: Vec<serde_json::Value> = kept_pages
            .iter()
            .map(|p| {
                let mut p = (*p).clone();
                for k in ["atlas_image", "blend_image"] {
                    if let Some(i) = page_img(&p, k).and_then(|i| imap.get(i).copied().flatten()) {
                        p[k] = serde_json::json!(i);
                    }
                }
                p
            })
            .collect();
        if aps.is_empty() {
            root.remove("deocclude_blend_mask");
        } else {
            d["atlas_primitives"] = serde_json::json!(aps);
            d["source_materials"] = serde_json::json!(sms);
            d["atlas_materials"] = serde_json::json!(ams);
            d["pages"] = serde_json::json!(pages);
            root.insert("deocclude_blend_mask".into(), d);
        }
    }
    mesh
}
