//! `texture-bake` on a 3D Tiles tileset (`texture-bake --mesh IN/tileset.json --out DIR`):
//! the inpainted color is baked into every tile's own texture, at that tile's texture
//! resolution, and the tileset is written to the folder `DIR` with the same tree
//! (`docs/3d-tiles.md`). Given `remesh`'s tileset, each content's `TEXCOORD_1` atlas
//! primitives are folded back first, as for a single GLB, so the result uses only
//! `TEXCOORD_0` and the original materials: what every 3D Tiles viewer shows.
//!
//! Tiles are baked one at a time and each is written into the staging folder as soon as
//! it is baked ([`deocclude::tiles::TilesetWriter`]), so the memory held is one tile's
//! input and output plus the scene's rasters, not the tileset.

use crate::args::Cli;
use crate::bake::{self, Params, Stats};
use crate::inputs;
use anyhow::{Context, Result, bail};
use deocclude::fsx;
use deocclude::mesh::MeshLimits;
use deocclude::tiles::{Tileset, WriteStats};
use serde::Serialize;
use std::time::Instant;

/// Name of the report written into the output tileset folder.
pub const REPORT_FILE: &str = "texture-bake.json";

/// One content's figures.
#[derive(Debug, Clone, Serialize)]
pub struct TileReport {
    pub tile: usize,
    pub depth: usize,
    pub content: String,
    pub geometric_error: f64,
    #[serde(flatten)]
    pub stats: Stats,
}

/// `texture-bake.json` of a tileset run.
#[derive(Debug, Clone, Serialize)]
pub struct TilesetReport {
    pub tool: deocclude::manifest::ToolInfo,
    pub tileset: String,
    pub tileset_sha256: String,
    pub scene_sha256: String,
    pub masks_sha256: String,
    pub inpainted_sha256: String,
    pub tiles: Vec<TileReport>,
    pub written: WriteStats,
    pub seconds: f64,
}

/// Runs the bake on a tileset; `cli.mesh` is its JSON, `cli.out` the output folder.
pub fn run(cli: &Cli) -> Result<TilesetReport> {
    let t0 = Instant::now();
    let json = deocclude::tiles::tileset_file(&cli.mesh);
    let ts = Tileset::open(&json).map_err(flat)?;
    if cli
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("json"))
    {
        bail!(
            "{}: with a tileset as --mesh, --out is the output tileset's folder",
            cli.out.display()
        );
    }
    if let (Ok(a), Ok(b)) = (ts.dir.canonicalize(), cli.out.canonicalize())
        && a == b
    {
        bail!(
            "{}: the output folder would replace the input tileset",
            cli.out.display()
        );
    }
    let up = cli.mesh_input.up_axis();
    let inp = inputs::open(&cli.scene, &cli.masks, &cli.inpainted, cli.feather).map_err(flat)?;
    let params = Params {
        gutter: cli.gutter,
        quiet: true,
    };
    let limits = MeshLimits::default();
    let refs = ts.contents();
    let pb = deocclude::progress::bar(refs.len() as u64, "texture-bake tiles", cli.run.quiet);
    // Each baked content is written into the staging folder at once: only one tile's
    // input and output are held at a time, whatever the size of the tileset.
    let stage = fsx::StagingDir::new(&cli.out).map_err(flat)?;
    let mut writer = ts.writer(stage.path()).compress(cli.output.compress);
    let mut tiles = Vec::with_capacity(refs.len());
    for &r in &refs {
        let tile = &ts.tiles[r.0];
        let content = &tile.contents[r.1];
        let ctx = || format!("tile {} ({})", r.0, content.rel);
        let mesh = ts
            .load_content(r, up, &limits)
            .map_err(flat)
            .with_context(ctx)?;
        let (mut baked, stats) = bake::bake_owned(mesh, &inp.bev, &params)
            .map_err(flat)
            .with_context(ctx)?;
        // remesh's blend-mask description no longer applies once folded back.
        baked.extras = Some(serde_json::json!({
            "deocclude_texture_bake": {
                "images_baked": stats.images_baked,
                "gutter": cli.gutter,
                "feather": cli.feather,
            }
        }));
        tiles.push(TileReport {
            tile: r.0,
            depth: tile.depth,
            content: content.rel.clone(),
            geometric_error: tile.geometric_error,
            stats,
        });
        writer.add(r, &baked).map_err(flat).with_context(ctx)?;
        pb.inc(1);
    }
    let extras = serde_json::json!({
        "deocclude_texture_bake": {
            "description": "Inpainted color baked into each tile's texture by deocclude \
                texture-bake; only TEXCOORD_0 is used.",
        }
    });
    let written = writer.finish(Some(extras)).map_err(flat)?;
    let report = TilesetReport {
        tool: deocclude::manifest::ToolInfo::new("texture-bake", env!("CARGO_PKG_VERSION")),
        tileset: json.display().to_string(),
        tileset_sha256: fsx::sha256_file(&json).map_err(flat)?,
        scene_sha256: inp.scene_sha256.clone(),
        masks_sha256: inp.masks_sha256.clone(),
        inpainted_sha256: inp.inpainted_sha256.clone(),
        tiles,
        written,
        seconds: t0.elapsed().as_secs_f64(),
    };
    fsx::write_json_atomic(&stage.path().join(REPORT_FILE), &report).map_err(flat)?;
    stage.commit().map_err(flat)?;
    pb.finish_and_clear();
    if !cli.run.quiet {
        let texels: u64 = report.tiles.iter().map(|t| t.stats.texels_baked).sum();
        eprintln!(
            "texture-bake: tileset of {} tiles, {} contents: {texels} texels baked, {} bounding \
             volumes grown, {:.2} s → {}",
            report.written.tiles,
            report.written.contents,
            report.written.volumes_grown,
            report.seconds,
            cli.out.join(deocclude::tiles::TILESET_FILE).display()
        );
    }
    Ok(report)
}

fn flat(e: deocclude::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}
