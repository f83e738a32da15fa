//! Command line of `texture-bake`.

use crate::bake::{self, Params, Stats};
use crate::inputs;
use anyhow::{Context, Result, bail};
use clap::Parser;
use deocclude::mesh::compress::Compression;
use deocclude::mesh::{self, MeshLimits};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// File name of the report written next to the output GLB.
pub const REPORT_FILE: &str = "texture-bake.json";

pub use crate::args::Cli;

#[derive(Debug, Serialize)]
struct InputRecord {
    role: &'static str,
    path: String,
    sha256: String,
}

#[derive(Debug, Serialize)]
struct Report {
    tool: deocclude::manifest::ToolInfo,
    inputs: Vec<InputRecord>,
    output: String,
    params: serde_json::Value,
    #[serde(flatten)]
    stats: Stats,
    color_patches_read: usize,
    /// Blocks of inpainted color held (64² global pixels, 3 bytes each).
    color_blocks_held: usize,
    /// Blocks whose blend weights are kept (a masked pixel below weight 1).
    weight_blocks_held: usize,
    /// Mask bits, weights and color held.
    bev_bytes_held: usize,
    seconds: f64,
}

/// Parses the command line and runs.
pub fn run() -> Result<()> {
    run_with(Cli::parse())
}

/// Runs with parsed arguments.
pub fn run_with(cli: Cli) -> Result<()> {
    cli.output.compress.check().map_err(anyhow::Error::msg)?;
    if !(cli.feather.is_finite() && cli.feather >= 0.0) {
        bail!("--feather must be a number ≥ 0, got {}", cli.feather);
    }
    if !cli.assemble.is_empty() {
        return cli.run.pool()?.install(|| crate::assemble::run(&cli));
    }
    if let Some(ortho) = &cli.ortho {
        let pool = cli.run.pool()?;
        return pool.install(|| {
            crate::ortho::run(
                ortho,
                &cli.scene,
                &cli.masks,
                &cli.inpainted,
                &cli.out,
                cli.feather,
                cli.run.quiet,
            )
            .map(|_| ())
        });
    }
    if cli.gutter > 64 {
        bail!("--gutter {} is absurd (at most 64 texels)", cli.gutter);
    }
    if deocclude::tiles::is_tileset(&cli.mesh) {
        return cli
            .run
            .pool()?
            .install(|| crate::tiles::run(&cli).map(|_| ()));
    }
    crate::cli::check_glb_out(&cli.out)?;
    cli.run.pool()?.install(|| run_inner(&cli))
}

fn run_inner(cli: &Cli) -> Result<()> {
    let t0 = Instant::now();
    let up = cli.mesh_input.up_axis();
    let mesh = mesh::load(&cli.mesh, up, &MeshLimits::default()).map_err(flat)?;
    let inp = inputs::open(&cli.scene, &cli.masks, &cli.inpainted, cli.feather).map_err(flat)?;
    let params = Params {
        gutter: cli.gutter,
        quiet: cli.run.quiet,
    };
    // Baked in place: the input mesh is not read past the bake.
    let (mut baked, stats) = bake::bake_owned(mesh, &inp.bev, &params)
        .map_err(flat)
        .with_context(|| format!("baking into {}", cli.mesh.display()))?;
    let params_json = serde_json::json!({
        "gutter": cli.gutter,
        "feather": cli.feather,
    });
    let mut root = match baked.extras.take() {
        Some(serde_json::Value::Object(m)) => m,
        Some(other) => {
            let mut m = serde_json::Map::new();
            m.insert("original".into(), other);
            m
        }
        None => serde_json::Map::new(),
    };
    root.insert(
        "deocclude_texture_bake".into(),
        serde_json::json!({
            "description": "Inpainted color baked into the original texture atlas by \
                deocclude texture-bake; only TEXCOORD_0 is used.",
            "params": params_json,
            "images_baked": stats.images_baked,
            "vertex_color_primitives": stats.vertex_color_primitives,
            "vertices_recolored": stats.vertices_recolored,
        }),
    );
    baked.extras = Some(serde_json::Value::Object(root));
    let color_blocks_held = inp.bev.colors.blocks_held();
    let weight_blocks_held = inp.bev.mask.ramp_blocks();
    let bev_bytes_held = inp.bev.bytes();
    let (scene_sha256, masks_sha256, inpainted_sha256, color_patches_read) = (
        inp.scene_sha256.clone(),
        inp.masks_sha256.clone(),
        inp.inpainted_sha256.clone(),
        inp.color_patches_read,
    );
    // Nor are the rasters: both go before the GLB is encoded, and the mesh once it is.
    drop(inp);
    let compression = cli.output.compress.for_input(&cli.mesh);
    let bytes = mesh::glb::to_bytes_with(&baked, compression).map_err(flat)?;
    drop(baked);
    let seconds = t0.elapsed().as_secs_f64();
    let report = Report {
        tool: deocclude::manifest::ToolInfo::new("texture-bake", env!("CARGO_PKG_VERSION")),
        inputs: vec![
            record("mesh", &cli.mesh)?,
            InputRecord {
                role: "scene",
                path: cli.scene.display().to_string(),
                sha256: scene_sha256,
            },
            InputRecord {
                role: "masks",
                path: cli.masks.display().to_string(),
                sha256: masks_sha256,
            },
            InputRecord {
                role: "inpainted",
                path: cli.inpainted.display().to_string(),
                sha256: inpainted_sha256,
            },
        ],
        output: cli.out.display().to_string(),
        params: params_json,
        stats: stats.clone(),
        color_patches_read,
        color_blocks_held,
        weight_blocks_held,
        bev_bytes_held,
        seconds,
    };
    write_with_report(&cli.out, &bytes, &report_path(&cli.out), &report)?;
    if !cli.run.quiet {
        eprintln!(
            "texture-bake: {} texels of {} triangles baked into {} texture(s), {} gutter texels, \
             cross-chart triangles {} found / {} fixed ({} outside the mask){}, {:.2} s → {}{}",
            stats.texels_baked,
            stats.triangles_baked,
            stats.images_baked.len(),
            stats.gutter_texels,
            stats.cross_chart_found,
            stats.cross_chart_fixed,
            stats.cross_chart_outside_mask,
            if stats.vertex_color_primitives > 0 {
                format!(
                    ", no texture in {} COLOR_0 primitive(s): {} vertex color(s) inpainted",
                    stats.vertex_color_primitives, stats.vertices_recolored
                )
            } else {
                String::new()
            },
            seconds,
            cli.out.display(),
            match compression {
                Compression::None => String::new(),
                c => format!(" ({})", c.as_str()),
            }
        );
    }
    Ok(())
}

/// `texture-bake.json` in the output GLB's folder.
/// Refuses an output path that is not a `.glb` file (the one form a single mesh goes out in).
pub fn check_glb_out(out: &Path) -> Result<()> {
    if !out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"))
    {
        bail!("{}: the output must be a .glb file", out.display());
    }
    Ok(())
}

pub fn report_path(out: &Path) -> PathBuf {
    beside(out, REPORT_FILE)
}

/// File `name` in the folder of `out`.
pub(crate) fn beside(out: &Path, name: &str) -> PathBuf {
    out.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join(name)
}

/// Writes the GLB `bytes` to `out` and `report` to `report_path`: both files or neither,
/// the GLB last, after its report was written.
pub(crate) fn write_with_report(
    out: &Path,
    bytes: &[u8],
    report_path: &Path,
    report: &impl Serialize,
) -> Result<()> {
    deocclude::fsx::write_json_atomic(report_path, report).map_err(flat)?;
    if let Err(e) = deocclude::fsx::write_bytes_atomic(out, bytes) {
        let _ = std::fs::remove_file(report_path);
        return Err(flat(e));
    }
    Ok(())
}

/// A library error as one message: its `Display` already names the file and the cause,
/// so the source chain `{:#}` would print would repeat the cause.
pub(crate) fn flat(e: deocclude::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn record(role: &'static str, path: &Path) -> Result<InputRecord> {
    Ok(InputRecord {
        role,
        path: path.display().to_string(),
        sha256: deocclude::fsx::sha256_file(path).map_err(flat)?,
    })
}
