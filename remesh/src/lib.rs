//! `remesh`: writes the inpainted heights back into the mesh and the inpainted color onto
//! it (paper, Section III, last paragraphs, and IV-C).
//!
//! 1. [`inputs`]: the scene, the merged masks and the inpainted patches, checked against
//!    each other and against the mesh.
//! 2. [`geometry`]: every vertex inside the mask gets the inpainted height; changed
//!    vertices closer than the merge distance merge ([`merge`]); degenerate and duplicate
//!    triangles go; a topology guard keeps holes from opening and triangles from flipping.
//! 3. [`output`] and [`atlas`]: triangles touching the mask move to primitives that show an
//!    inpainted orthophoto atlas through `TEXCOORD_1`, with a blend mask texture described
//!    in the root `extras` (`docs/remesh.md`).

pub mod atlas;
pub mod dsm;
pub mod fxhash;
pub mod geometry;
pub mod inputs;
pub mod merge;
pub mod output;
pub mod tiles;
pub mod topology;

use anyhow::{Context, bail};
use clap::Parser;
use deocclude::fsx;
use deocclude::mesh::compress::Compression;
use deocclude::mesh::{self, Mesh, MeshLimits};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use geometry::{GeometryParams, GeometryStats};
pub use inputs::{Inputs, RasterStats, Rasters, Sampler};
pub use output::{AtlasParams, OutputStats};

const EXAMPLES: &str = "\
Examples:
  remesh --mesh port.glb --scene scene --masks masks --inpainted inpainted --out out/remeshed.glb
  remesh --mesh city.obj --up z --scene scene --masks masks --inpainted inpainted \\
         --out out/remeshed.glb --merge-distance 0.25 --jobs 8
  remesh --mesh tiles/tileset.json --scene scene --masks masks --inpainted inpainted \\
         --out out/remeshed-tiles --chunk-triangles 1000000

Writes the GLB and, next to it, remesh.json (the full report; stderr gets one summary
line). Nothing is written when an input is inconsistent: a mesh that is not the one the
scene was rendered from (unless --force), missing or wrongly sized mask/inpainted
patches, a merge distance ≤ 0.";

/// Write inpainted heights into a mesh (elevation replacement + distance merge) and show
/// the inpainted color through a second UV set into an orthophoto atlas.
#[derive(Debug, Clone, Parser)]
#[command(name = "remesh", version, after_help = EXAMPLES)]
pub struct Args {
    /// The mesh the scene was rendered from (.glb, .gltf, .obj or .ply). Vertex-colored
    /// meshes without a texture keep COLOR_0: vertices inside the mask take the
    /// inpainted color. A 3D Tiles tileset.json: every tile remeshed, --out is then a
    /// folder for the cleaned tileset (docs/3d-tiles.md).
    #[arg(
        long,
        required_unless_present = "dsm",
        default_value = "-",
        hide_default_value = true
    )]
    pub mesh: PathBuf,
    /// Instead of a mesh: the GeoTIFF DSM the scene was rendered from (bev-render --dsm).
    /// Writes the cleaned DSM to --out (.tif): inpainted heights inside the mask, the
    /// input's samples bit for bit outside, same georeferencing (docs/geotiff.md).
    #[arg(long, value_name = "FILE", conflicts_with = "mesh")]
    pub dsm: Option<PathBuf>,
    #[command(flatten)]
    pub mesh_input: deocclude::cli::MeshInput,
    /// Scene folder written by bev-render (manifest.json, color/, height/ …).
    #[arg(long)]
    pub scene: PathBuf,
    /// Masks folder (stage manifest of kind "masks", key "mask": 255 = remove).
    #[arg(long)]
    pub masks: PathBuf,
    /// Inpainted folder (stage manifest of kind "inpainted", keys "color" and "height").
    #[arg(long)]
    pub inpainted: PathBuf,
    /// Output GLB; remesh.json is written beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Changed vertices closer than this many metres merge (the paper used 0.4 m).
    #[arg(long, default_value_t = 0.4)]
    pub merge_distance: f64,
    /// A merge is refused where the merged surface would miss the inpainted height of a
    /// merged vertex by more than this many metres (keeps edges such as a quay wall).
    #[arg(long, default_value_t = 0.05)]
    pub merge_tolerance: f64,
    /// Largest atlas page side in texels.
    #[arg(long, default_value_t = 8192)]
    pub atlas_max: u32,
    /// Texels of context around each atlas crop.
    #[arg(long, default_value_t = 4)]
    pub atlas_margin: u32,
    /// With a tileset: the most input triangles of one level remeshed at once. A larger
    /// level is remeshed in chunks of neighbouring tiles, each with the halo of tiles
    /// its merges can reach, so the geometry is the whole level's (docs/3d-tiles.md).
    #[arg(long, default_value_t = tiles::DEFAULT_CHUNK_TRIANGLES)]
    pub chunk_triangles: usize,
    #[command(flatten)]
    pub output: deocclude::cli::Output,
    /// Use the mesh even if its hash differs from the one recorded in the scene.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub run: deocclude::cli::Run,
}

/// Tuning of the whole stage.
#[derive(Debug, Clone, Copy, Default)]
pub struct Params {
    pub geometry: GeometryParams,
    pub atlas: AtlasParams,
}

#[derive(Debug, Clone, Serialize)]
pub struct InputInfo {
    pub role: String,
    pub path: String,
    pub sha256: String,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Timing {
    pub load_s: f64,
    pub geometry_s: f64,
    pub atlas_s: f64,
    pub write_s: f64,
    pub total_s: f64,
}

/// `remesh.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub tool: String,
    pub version: String,
    pub inputs: Vec<InputInfo>,
    pub merge_distance: f64,
    pub geometry: GeometryStats,
    pub output: OutputStats,
    /// Triangles with a corner inside the mask, in the input and in the output.
    pub triangles_in_mask_before: usize,
    pub triangles_in_mask_after: usize,
    pub triangles_removed: usize,
    /// The mask and inpainted rasters held at the end.
    pub rasters: RasterStats,
    pub timing: Timing,
}

/// Triangles of `mesh` with at least one corner inside the mask's geometry part: what the
/// merge can simplify (colour-only shadow pixels keep their triangles by design).
pub fn triangles_in_mask(mesh: &Mesh, s: &Sampler<'_>) -> usize {
    use rayon::prelude::*;
    mesh.primitives
        .iter()
        .map(|p| {
            let inm: Vec<bool> = p
                .positions
                .par_iter()
                .map(|v| s.in_geometry(v[0] as f64, v[1] as f64))
                .collect();
            p.indices
                .iter()
                .filter(|t| t.iter().any(|&i| inm[i as usize]))
                .count()
        })
        .sum()
}

/// Checks that `mesh` (read from a file whose hash is `mesh_sha256`) is the one the scene
/// was rendered from, or at least lies inside it when `force` is set.
pub fn check_mesh_matches(
    mesh: &Mesh,
    mesh_path: &Path,
    mesh_sha256: &str,
    inputs: &Inputs,
    force: bool,
) -> anyhow::Result<()> {
    let src = &inputs.scene.manifest.source;
    if !force && !src.sha256.eq_ignore_ascii_case(mesh_sha256) {
        bail!(
            "{}: not the mesh the scene was rendered from (sha256 {}…, the scene records {}… for {}); \
             pass --force to use it anyway",
            mesh_path.display(),
            mesh_sha256.chars().take(12).collect::<String>(),
            src.sha256.chars().take(12).collect::<String>(),
            src.path
        );
    }
    let (lo, hi) = mesh::bounding_box(mesh)
        .with_context(|| format!("{}: the mesh has no triangles", mesh_path.display()))?;
    let s = inputs.sampler(mesh.origin);
    let b = &inputs.scene.manifest.bounds;
    let (x0, x1) = (lo[0] as f64 + s.offset[0], hi[0] as f64 + s.offset[0]);
    let (y0, y1) = (lo[1] as f64 + s.offset[1], hi[1] as f64 + s.offset[1]);
    if x1 < b.min_x || x0 > b.max_x || y1 < b.min_y || y0 > b.max_y {
        bail!(
            "{}: the mesh (x {x0:.1}..{x1:.1}, y {y0:.1}..{y1:.1} in the scene frame) lies outside \
             the scene bounds (x {:.1}..{:.1}, y {:.1}..{:.1}): wrong scene or wrong --up?",
            mesh_path.display(),
            b.min_x,
            b.max_x,
            b.min_y,
            b.max_y
        );
    }
    Ok(())
}

/// The stage on in-memory data: returns the output mesh and the report (inputs and
/// timing left for the caller to fill).
pub fn remesh_mesh(
    mesh: &Mesh,
    inputs: &Inputs,
    params: &Params,
) -> deocclude::Result<(Mesh, Report)> {
    remesh_cow(std::borrow::Cow::Borrowed(mesh), inputs, params)
}

/// [`remesh_mesh`] consuming the input: its images move into the output instead of being
/// copied, and the rest of it is freed as soon as the output is assembled. Same output.
pub fn remesh_mesh_owned(
    mesh: Mesh,
    inputs: &Inputs,
    params: &Params,
) -> deocclude::Result<(Mesh, Report)> {
    remesh_cow(std::borrow::Cow::Owned(mesh), inputs, params)
}

fn remesh_cow(
    mut mesh: std::borrow::Cow<'_, Mesh>,
    inputs: &Inputs,
    params: &Params,
) -> deocclude::Result<(Mesh, Report)> {
    let s = inputs.sampler(mesh.origin);
    let t = Instant::now();
    let before = triangles_in_mask(&mesh, &s);
    let g = geometry::process(&mesh, &s, &params.geometry)?;
    let geometry_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let images = match &mut mesh {
        std::borrow::Cow::Borrowed(m) => m.images.clone(),
        std::borrow::Cow::Owned(m) => std::mem::take(&mut m.images),
    };
    let (out, ostats) = output::assemble_with_images(&mesh, images, &g, &s, &params.atlas)?;
    let triangles_in = mesh.triangle_count();
    let gstats = g.stats.clone();
    drop(g);
    drop(mesh);
    let atlas_s = t.elapsed().as_secs_f64();
    let after = triangles_in_mask(&out, &s);
    inputs.rasters.check_complete()?;
    let report = Report {
        tool: "remesh".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        inputs: vec![],
        merge_distance: params.geometry.merge_distance,
        triangles_removed: triangles_in - out.triangle_count(),
        geometry: gstats,
        output: ostats,
        triangles_in_mask_before: before,
        triangles_in_mask_after: after,
        rasters: inputs.rasters.stats(),
        timing: Timing {
            geometry_s,
            atlas_s,
            ..Default::default()
        },
    };
    Ok((out, report))
}

fn summary(r: &Report, out: &Path) -> String {
    let g = &r.geometry;
    let pages: Vec<String> = r
        .output
        .atlas_pages
        .iter()
        .map(|p| format!("{}×{}", p[0], p[1]))
        .collect();
    format!(
        "remesh: {} vertices moved, {} merged, {} triangles removed ({} → {} touching the mask), \
         boundary edges {} → {}, atlas {} crop(s) on [{}]{}, {:.2} s → {}",
        g.points_moved,
        g.points_merged,
        r.triangles_removed,
        r.triangles_in_mask_before,
        r.triangles_in_mask_after,
        g.boundary_edges_before,
        g.boundary_edges_after,
        r.output.atlas_crops,
        pages.join(", "),
        if r.output.vertex_color_primitives > 0 {
            format!(
                ", {} vertex color(s) inpainted in {} COLOR_0 primitive(s)",
                r.output.vertices_recolored, r.output.vertex_color_primitives
            )
        } else {
            String::new()
        },
        r.timing.total_s,
        out.display()
    )
}

/// Runs the stage with parsed arguments; returns the report it wrote.
pub fn run_args(args: &Args) -> anyhow::Result<Report> {
    if let Some(d) = &args.dsm {
        bail!(
            "--dsm {}: a DSM remesh has no mesh report; call remesh::dsm::run",
            d.display()
        );
    }
    let t_all = Instant::now();
    if !(args.merge_distance.is_finite() && args.merge_distance > 0.0) {
        bail!(
            "--merge-distance must be a positive number of metres, got {}",
            args.merge_distance
        );
    }
    if args.merge_tolerance.is_nan() || args.merge_tolerance < 0.0 {
        bail!(
            "--merge-tolerance must be a non-negative number of metres, got {}",
            args.merge_tolerance
        );
    }
    if !(16..=16384).contains(&args.atlas_max) || args.atlas_margin * 4 >= args.atlas_max {
        bail!("--atlas-max must be in 16..=16384 and larger than 4 × --atlas-margin");
    }
    let ext = args
        .out
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    if ext.as_deref() != Some("glb") {
        bail!("{}: the output must be a .glb file", args.out.display());
    }
    let pool = args.run.pool()?;
    pool.install(|| {
        let pb = deocclude::progress::bar(4, "remesh", args.run.quiet);
        let t = Instant::now();
        let up = args.mesh_input.up_axis();
        let inputs = Inputs::load(&args.scene, &args.masks, &args.inpainted)?;
        pb.inc(1);
        let mesh = mesh::load(&args.mesh, up, &MeshLimits::default())?;
        let mesh_sha = fsx::sha256_file(&args.mesh)?;
        check_mesh_matches(&mesh, &args.mesh, &mesh_sha, &inputs, args.force)?;
        pb.inc(1);
        let load_s = t.elapsed().as_secs_f64();
        let params = Params {
            geometry: GeometryParams {
                merge_distance: args.merge_distance,
                merge_tolerance: args.merge_tolerance,
            },
            atlas: AtlasParams {
                max_side: args.atlas_max,
                margin: args.atlas_margin,
            },
        };
        let (out, mut report) = remesh_mesh_owned(mesh, &inputs, &params)?;
        pb.inc(1);
        let t = Instant::now();
        report.inputs = inputs.report_inputs("mesh", &args.mesh, mesh_sha);
        // The rasters are not read past this point: free them before the GLB is encoded.
        drop(inputs);
        report.timing.load_s = load_s;
        let json_path = args
            .out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .join("remesh.json");
        // Written as encoded, so the file's bytes are not held twice.
        let compression = args.output.compress.for_input(&args.mesh);
        mesh::glb::write_streamed_with(&args.out, &out, compression)
            .with_context(|| format!("{}: cannot write the GLB", args.out.display()))?;
        drop(out);
        report.timing.write_s = t.elapsed().as_secs_f64();
        report.timing.total_s = t_all.elapsed().as_secs_f64();
        if let Err(e) = fsx::write_json_atomic(&json_path, &report) {
            // All or nothing: a GLB without its report is a partial output.
            let _ = std::fs::remove_file(&args.out);
            return Err(e.into());
        }
        pb.inc(1);
        pb.finish_and_clear();
        let mut line = summary(&report, &args.out);
        if compression != Compression::None {
            line.push_str(&format!(" ({})", compression.as_str()));
        }
        // One line, like every stage; the full report is remesh.json.
        if !args.run.quiet {
            eprintln!("{line}");
        }
        Ok(report)
    })
}

/// Entry point of the binary.
pub fn run() -> anyhow::Result<()> {
    let args = Args::parse();
    args.output.compress.check().map_err(anyhow::Error::msg)?;
    if deocclude::tiles::is_tileset(&args.mesh) {
        return tiles::run(&args).map(|_| ());
    }
    if let Some(d) = &args.dsm {
        let pool = args.run.pool()?;
        return pool.install(|| {
            dsm::run(
                d,
                &args.scene,
                &args.masks,
                &args.inpainted,
                &args.out,
                args.force,
                args.run.quiet,
            )
            .map(|_| ())
        });
    }
    run_args(&args).map(|_| ())
}
