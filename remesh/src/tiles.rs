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
use deocclude::mesh::{MeshLimits, UpAxis};
use deocclude::tiles::{Tileset, WriteStats};
use serde::Serialize;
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
    pub points_moved: usize,
    pub points_merged: usize,
    pub triangles_in_mask_before: usize,
    pub triangles_in_mask_after: usize,
    pub atlas_crops: usize,
}

/// `remesh.json` of a tileset run.
#[derive(Debug, Clone, Serialize)]
pub struct TilesetReport {
    pub tool: String,
    pub version: String,
    pub inputs: Vec<InputInfo>,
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
    let pb = deocclude::progress::bar(refs.len() as u64 + 1, "remesh tiles", args.quiet);
    let mut meshes = Vec::with_capacity(refs.len());
    let mut tiles = Vec::with_capacity(refs.len());
    for &r in &refs {
        let tile = &ts.tiles[r.0];
        let content = &tile.contents[r.1];
        let mesh = ts
            .load_content(r, up, &limits)
            .with_context(|| format!("tile {} ({})", r.0, content.rel))?;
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
        let (out, rep) = remesh_mesh(&mesh, &inputs, &params)
            .with_context(|| format!("tile {} ({})", r.0, content.rel))?;
        let s = inputs.sampler(out.origin);
        tiles.push(TileReport {
            tile: r.0,
            depth: tile.depth,
            content: content.rel.clone(),
            geometric_error: tile.geometric_error,
            merge_distance,
            vertices_in: mesh.vertex_count(),
            vertices_out: out.vertex_count(),
            triangles_in: mesh.triangle_count(),
            triangles_out: out.triangle_count(),
            points_moved: rep.geometry.points_moved,
            points_merged: rep.geometry.points_merged,
            triangles_in_mask_before: rep.triangles_in_mask_before,
            triangles_in_mask_after: triangles_in_mask(&out, &s),
            atlas_crops: rep.output.atlas_crops,
        });
        meshes.push((r, out));
        pb.inc(1);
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
        tiles,
        written,
        seconds: t0.elapsed().as_secs_f64(),
    };
    fsx::write_json_atomic(&stage.path().join(REPORT_FILE), &report)?;
    stage.commit()?;
    pb.finish_and_clear();
    if !args.quiet {
        let moved: usize = report.tiles.iter().map(|t| t.points_moved).sum();
        let merged: usize = report.tiles.iter().map(|t| t.points_merged).sum();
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
