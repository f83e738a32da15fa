//! Command line of `texture-bake`.

use crate::bake::{self, Params, Stats};
use crate::inputs;
use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use deocclude::mesh::compress::{COMPRESS_VALUES, Compress, Compression};
use deocclude::mesh::{self, MeshLimits, UpAxis};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// File name of the report written next to the output GLB.
pub const REPORT_FILE: &str = "texture-bake.json";

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Up {
    Y,
    Z,
}

/// Bake the inpainted bird's-eye-view color into the mesh's original texture atlas.
///
/// Every triangle touching the removal mask is rasterized in its own UV space at the
/// texture's resolution; each texel's 3D position is projected into the BEV and the
/// inpainted color blended in with a feathered mask. Chart borders are padded (gutters)
/// so mipmaps do not bleed. The output GLB uses only TEXCOORD_0 and the original
/// materials; texels outside the mask stay bit for bit. `remesh` output (with its
/// TEXCOORD_1 atlas primitives) is folded back first; triangles whose UVs a vertex merge
/// pulled across atlas charts are repaired and counted.
#[derive(Debug, Parser)]
#[command(
    name = "texture-bake",
    version,
    after_help = "\
Examples:
  # Bake into the remeshed mesh (geometry fixed by remesh, TEXCOORD_1 folded back):
  texture-bake --mesh out/remeshed.glb --scene scene --masks masks \\
      --inpainted inpainted --out out/baked.glb

  # Bake into the original mesh, wider gutters and a softer mask edge:
  texture-bake --mesh port.glb --scene scene --masks masks --inpainted inpainted \\
      --out baked.glb --gutter 8 --feather 4 --jobs 4

The report (texels and triangles baked, cross-chart triangles, time) goes to stderr and
to texture-bake.json beside the output GLB."
)]
pub struct Cli {
    /// Mesh to bake into (.glb, .gltf, .obj, .ply): the original or remesh's output. A
    /// primitive colored by COLOR_0 without a texture gets the inpainted color in the
    /// vertex colors of its vertices inside the mask (feathered like the texels). A 3D
    /// Tiles tileset.json: every tile baked, --out is then a folder (docs/3d-tiles.md).
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "ortho",
        default_value = "-",
        hide_default_value = true
    )]
    pub mesh: PathBuf,
    /// Instead of a mesh: the orthophoto GeoTIFF of a `bev-render --dsm --ortho` scene.
    /// Writes the cleaned orthophoto to --out (.tif): inpainted color inside the mask
    /// (feathered), the input's pixels bit for bit outside, same georeferencing.
    #[arg(long, value_name = "FILE", conflicts_with = "mesh")]
    pub ortho: Option<PathBuf>,
    /// Scene folder written by bev-render (manifest.json).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Masks folder (stage manifest of kind "masks", key "mask").
    #[arg(long, value_name = "DIR")]
    pub masks: PathBuf,
    /// Inpainted folder (stage manifest of kind "inpainted", key "color").
    #[arg(long, value_name = "DIR")]
    pub inpainted: PathBuf,
    /// Output GLB.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Rings of gutter texels padded around baked texels at chart borders.
    #[arg(long, default_value_t = 4, value_name = "PX")]
    pub gutter: u32,
    /// Width of the mask's soft edge in BEV pixels: the inpainted color fades in over
    /// this distance inside the mask (≤ 1: hard edge).
    #[arg(long, default_value_t = 2.0, value_name = "PX")]
    pub feather: f64,
    /// Up axis of the mesh file (default: y for glTF, z for OBJ and PLY).
    #[arg(long, value_enum)]
    pub up: Option<Up>,
    /// Geometry compression of the output GLB (of every tile with a tileset). auto: as
    /// the input came (meshopt in, meshopt out; Draco in, meshopt out with a warning, as
    /// Draco is not written yet; plain in, plain out); none: plain glTF; meshopt: lossless
    /// EXT_meshopt_compression (docs/3d-tiles.md).
    #[arg(long, default_value = "auto", value_name = COMPRESS_VALUES)]
    pub compress: Compress,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// No progress bar and no summary line.
    #[arg(long)]
    pub quiet: bool,
}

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
    cli.compress.check().map_err(anyhow::Error::msg)?;
    if !(cli.feather.is_finite() && cli.feather >= 0.0) {
        bail!("--feather must be a number ≥ 0, got {}", cli.feather);
    }
    if let Some(ortho) = &cli.ortho {
        let pool = pool(cli.jobs)?;
        return pool.install(|| {
            crate::ortho::run(
                ortho,
                &cli.scene,
                &cli.masks,
                &cli.inpainted,
                &cli.out,
                cli.feather,
                cli.quiet,
            )
            .map(|_| ())
        });
    }
    if cli.gutter > 64 {
        bail!("--gutter {} is absurd (at most 64 texels)", cli.gutter);
    }
    if deocclude::tiles::is_tileset(&cli.mesh) {
        return pool(cli.jobs)?.install(|| crate::tiles::run(&cli).map(|_| ()));
    }
    let ext_ok = cli
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    if !ext_ok {
        bail!("{}: the output must be a .glb file", cli.out.display());
    }
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(j) = cli.jobs {
        if j == 0 {
            bail!("--jobs must be at least 1");
        }
        pool = pool.num_threads(j);
    }
    let pool = pool.build().context("cannot start the worker threads")?;
    pool.install(|| run_inner(&cli))
}

fn run_inner(cli: &Cli) -> Result<()> {
    let t0 = Instant::now();
    let up = cli.up.map(|u| match u {
        Up::Y => UpAxis::Y,
        Up::Z => UpAxis::Z,
    });
    let mesh = mesh::load(&cli.mesh, up, &MeshLimits::default()).map_err(flat)?;
    let inp = inputs::open(&cli.scene, &cli.masks, &cli.inpainted, cli.feather).map_err(flat)?;
    let params = Params {
        gutter: cli.gutter,
        quiet: cli.quiet,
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
    let compression = cli.compress.for_input(&cli.mesh);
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
    let report_path = report_path(&cli.out);
    // Both files or neither: the GLB goes in last, after its report was written.
    deocclude::fsx::write_json_atomic(&report_path, &report).map_err(flat)?;
    if let Err(e) = deocclude::fsx::write_bytes_atomic(&cli.out, &bytes) {
        let _ = std::fs::remove_file(&report_path);
        return Err(flat(e));
    }
    if !cli.quiet {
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
pub fn report_path(out: &Path) -> PathBuf {
    out.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join(REPORT_FILE)
}

/// A library error as one message: its `Display` already names the file and the cause,
/// so the source chain `{:#}` would print would repeat the cause.
fn flat(e: deocclude::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn record(role: &'static str, path: &Path) -> Result<InputRecord> {
    Ok(InputRecord {
        role,
        path: path.display().to_string(),
        sha256: deocclude::fsx::sha256_file(path).map_err(flat)?,
    })
}

fn pool(jobs: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(j) = jobs {
        if j == 0 {
            bail!("--jobs must be at least 1");
        }
        pool = pool.num_threads(j);
    }
    pool.build().context("cannot start the worker threads")
}
