//! The command line.

use crate::dsm::{self, DsmOptions};
use crate::scene::{self, GsdSource, RenderOptions};
use crate::tiled::{StreamOptions, TiledScene};
use anyhow::{Context, Result};
use clap::{ArgGroup, Parser, ValueEnum};
use deocclude::geotiff::Unit;
use deocclude::grid::Bounds;
use deocclude::manifest::SourceInfo;
use deocclude::mesh::{self, MeshLimits};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A length unit of a GeoTIFF's CRS axes or values.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum UnitArg {
    /// Metre.
    M,
    /// International foot (0.3048 m).
    Ft,
    /// US survey foot (1200/3937 m).
    UsFt,
}

impl From<UnitArg> for Unit {
    fn from(u: UnitArg) -> Unit {
        match u {
            UnitArg::M => Unit::M,
            UnitArg::Ft => Unit::Ft,
            UnitArg::UsFt => Unit::UsFt,
        }
    }
}

/// Render a textured mesh top-down (orthographic) into overlapping BEV patches: color,
/// exact height (EXR f32 and 16-bit TIFF) and coverage per patch, plus manifest.json.
/// Or, with --dsm, a GeoTIFF DSM (and --ortho orthophoto) on a grid aligned with the DSM's
/// pixels, so the height patches are the DSM's values in metres (docs/geotiff.md).
#[derive(Debug, Parser)]
#[command(
    name = "bev-render",
    version,
    group(ArgGroup::new("input").required(true).args(["mesh", "dsm"])),
    after_help = "Examples:
  bev-render --mesh port.glb --out scene
  bev-render --mesh lot.glb --out scene --gsd 0.25 --patch-size 1024 --overlap 0.5
  bev-render --mesh tile.obj --out scene --bounds 0,0,500,300 --up z --jobs 2 --quiet
  bev-render --mesh cleaned.glb --like scene --out after   # same grid as scene/
  bev-render --mesh tiles/tileset.json --out scene --patch-size 512   # tile by tile
  bev-render --dsm dsm.tif --ortho ortho.tif --out scene --patch-size 512
  bev-render --dsm dsm.tif --out scene --z-unit ft --crs-wkt dsm-srs.wkt

The output folder is written only when complete: on error it is left as it was."
)]
pub struct Cli {
    /// Input mesh: .glb, .gltf (external or embedded buffers/images), .obj (+ .mtl), .ply
    /// (ASCII or binary, vertex colours or OpenMVS texture) or a 3D Tiles tileset.json.
    #[arg(long, value_name = "FILE")]
    pub mesh: Option<PathBuf>,
    /// Input DSM instead of a mesh: a one-band GeoTIFF (int or float; none, LZW, Deflate
    /// or PackBits; strips or tiles). The grid follows its pixels; --gsd resamples.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["like", "up"])]
    pub dsm: Option<PathBuf>,
    /// Orthophoto GeoTIFF (RGB, 8/16-bit) for the color patches of a --dsm scene, resampled
    /// bilinearly in its own georeferencing; default: a hillshade of the DSM.
    #[arg(long, value_name = "FILE", requires = "dsm")]
    pub ortho: Option<PathBuf>,
    /// Horizontal unit of the DSM's CRS, when its GeoKeys do not say (or say wrong).
    #[arg(long, value_enum, requires = "dsm")]
    pub xy_unit: Option<UnitArg>,
    /// Unit of the DSM's values; default VerticalUnitsGeoKey, else the horizontal unit.
    #[arg(long, value_enum, requires = "dsm")]
    pub z_unit: Option<UnitArg>,
    /// The DSM's CRS as WKT (.wkt/.prj file) for the manifest, when the GeoKeys name no
    /// EPSG code; `<dsm>.prj`/`<dsm>.wkt` beside the DSM are read by default.
    #[arg(long, value_name = "FILE", requires = "dsm")]
    pub crs_wkt: Option<PathBuf>,
    /// Output scene folder (replaced as a whole when the render succeeds).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Ground sampling distance in metres per pixel. Default: about one texel per pixel
    /// (median texel size on the ground), or the mesh's vertex spacing without textures.
    #[arg(long, value_name = "M", allow_hyphen_values = true)]
    pub gsd: Option<f64>,
    /// Side of the square patches in pixels.
    #[arg(long, value_name = "PX", default_value_t = 2048)]
    pub patch_size: u32,
    /// Fraction of a patch shared with each neighbour, in [0, 1).
    #[arg(
        long,
        value_name = "F",
        default_value_t = 0.5,
        allow_hyphen_values = true
    )]
    pub overlap: f64,
    /// Area to render, scene frame (world minus the mesh origin), metres. Default: the
    /// mesh's XY extent.
    #[arg(long, value_name = "MINX,MINY,MAXX,MAXY", allow_hyphen_values = true)]
    pub bounds: Option<String>,
    /// Render on the grid of an existing scene folder (its GSD, patch size, overlap and
    /// bounds), e.g. a cleaned mesh exactly like the original for a before/after
    /// comparison. The mesh must have the same origin.
    #[arg(
        long,
        value_name = "SCENE_DIR",
        conflicts_with_all = ["gsd", "patch_size", "overlap", "bounds"]
    )]
    pub like: Option<PathBuf>,
    /// Render one region of a sharded run: the scene-frame rectangle this scene's results
    /// are for, inside --bounds (the rest is halo); recorded as `core` in the manifest, and
    /// remesh/texture-bake then change nothing outside it (docs/scale.md).
    #[arg(
        long,
        value_name = "MINX,MINY,MAXX,MAXY",
        allow_hyphen_values = true,
        conflicts_with = "dsm"
    )]
    pub core: Option<String>,
    /// Plan a sharded run instead of rendering: cut the grid these flags give into
    /// ROWSxCOLS regions with their halos and write OUT/regions.json (docs/scale.md).
    #[arg(long, value_name = "ROWSxCOLS", conflicts_with_all = ["dsm", "core", "like"])]
    pub regions: Option<String>,
    /// With --regions: the extent of the largest connected masked area (an occluder with
    /// its shadow and the masks touching it) along x and y, or one value for both, metres;
    /// sets the halo.
    #[arg(long, value_name = "M|X,Y", default_value = "60", requires = "regions")]
    pub largest_component: String,
    #[command(flatten)]
    pub mesh_input: deocclude::cli::MeshInput,
    /// Tileset input: triangles of read tiles kept in memory, beyond those the patches
    /// being drawn and the next ones need, for later patches (more: fewer re-reads, more
    /// memory).
    #[arg(long, value_name = "N", default_value_t = 1_000_000)]
    pub tile_cache_triangles: usize,
    /// Tileset input: adjacent patches of a row drawn together (default: one per
    /// worker thread).
    #[arg(long, value_name = "N", hide = true)]
    pub block_patches: Option<usize>,
    /// Tileset input: merge the whole finest level into one mesh first (the previous
    /// path; same output, memory of the whole tileset). For comparisons.
    #[arg(long, hide = true)]
    pub whole_mesh: bool,
    #[command(flatten)]
    pub run: deocclude::cli::Run,
}

/// Runs the stage with the process's arguments.
pub fn run() -> Result<()> {
    run_with(Cli::parse())
}

fn format_of(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Runs the stage with parsed arguments.
pub fn run_with(cli: Cli) -> Result<()> {
    let t0 = Instant::now();
    let bounds = cli.bounds.as_deref().map(Bounds::parse).transpose()?;
    let core = cli.core.as_deref().map(Bounds::parse).transpose()?;
    let layout = cli
        .regions
        .as_deref()
        .map(deocclude::regions::parse_layout)
        .transpose()?;
    if cli.patch_size == 0 {
        anyhow::bail!("--patch-size must be at least 1 pixel");
    }
    let pool = cli.run.pool()?;
    if let Some(dsm) = &cli.dsm {
        return pool.install(|| run_dsm(&cli, dsm, bounds, t0));
    }
    let Some(mesh_path) = cli.mesh.clone() else {
        anyhow::bail!("pass --mesh FILE or --dsm FILE");
    };
    let up = cli.mesh_input.up_axis();
    let format = format_of(&mesh_path);
    let streamed = deocclude::tiles::is_tileset(&mesh_path) && !cli.whole_mesh;
    let mut opts = RenderOptions {
        gsd: cli.gsd,
        patch_size: cli.patch_size,
        overlap: cli.overlap,
        bounds,
        quiet: cli.run.quiet,
    };
    let like = cli
        .like
        .as_deref()
        .map(|l| deocclude::manifest::Scene::open(l).map(|s| (l, s.manifest)))
        .transpose()?;
    let limits = MeshLimits::default();
    // A tileset is read tile by tile (`tiled`); anything else as one mesh.
    let mut input = if streamed {
        let derive = opts.gsd.is_none() && like.is_none();
        Input::Tiled(Box::new(
            pool.install(|| TiledScene::open(&mesh_path, up, &limits, derive))?,
        ))
    } else {
        Input::Whole(pool.install(|| deocclude::inputs::load_mesh(&mesh_path, up, &limits))?)
    };
    let origin = match &input {
        Input::Whole(m) => m.origin,
        Input::Tiled(t) => t.origin,
    };
    let up_used = up.unwrap_or_else(|| mesh::default_up(&mesh_path));
    let source = SourceInfo {
        path: mesh_path.display().to_string(),
        // A tileset may be named by its folder: hash the tileset.json itself.
        sha256: deocclude::fsx::sha256_file(&deocclude::tiles::tileset_file(&mesh_path))?,
        format,
        up_axis: up_used.as_str().into(),
    };
    if let Some((like, m)) = &like {
        if m.origin != origin {
            anyhow::bail!(
                "{}: origin {:?} differs from the scene's {:?} in {}: --like needs the same frame",
                mesh_path.display(),
                origin,
                m.origin,
                like.display()
            );
        }
        opts.gsd = Some(m.grid.gsd);
        opts.patch_size = m.grid.patch_size;
        opts.overlap = m.grid.overlap();
        opts.bounds = Some(m.bounds);
    }
    let mut plan = match &mut input {
        Input::Whole(m) => {
            scene::plan(m, &opts).with_context(|| mesh_path.display().to_string())?
        }
        Input::Tiled(t) => pool
            .install(|| t.plan(&opts))
            .with_context(|| mesh_path.display().to_string())?,
    };
    plan.core = core;
    let g = plan.grid;
    if let Some(c) = core {
        // The outermost cores run to the whole lattice's edge, past the bounds asked for.
        let (w, h) = g.global_size();
        let (e, s) = (g.x0 + w as f64 * g.gsd, g.y0 - h as f64 * g.gsd);
        let tol = 1e-6 * g.gsd;
        let inside = c.min_x >= g.x0 - tol
            && c.max_y <= g.y0 + tol
            && c.max_x <= e + tol
            && c.min_y >= s - tol;
        anyhow::ensure!(
            inside,
            "--core {} lies outside the rendered grid {},{},{},{}",
            c.to_arg(),
            g.x0,
            s,
            e,
            g.y0
        );
    }
    if let Some((rows, cols)) = layout {
        let rule = deocclude::regions::HaloRule {
            largest_component_m: deocclude::regions::HaloRule::parse_largest(
                &cli.largest_component,
            )?,
            ..Default::default()
        };
        let p = deocclude::regions::plan(&g, rows, cols, rule)?;
        let file = cli.out.join("regions.json");
        std::fs::create_dir_all(&cli.out)
            .with_context(|| format!("{}: cannot create the folder", cli.out.display()))?;
        deocclude::fsx::write_json_atomic(&file, &p)?;
        if !cli.run.quiet {
            eprintln!(
                "bev-render: {rows}x{cols} regions of a {}x{} patch grid, halo {:.1} × {:.1} m \
                 = {} × {} patches → {}",
                g.cols,
                g.rows,
                p.halo_m[0],
                p.halo_m[1],
                p.halo_patches[0],
                p.halo_patches[1],
                file.display()
            );
        }
        return Ok(());
    }
    if let Some((like, m)) = &like {
        let want = m.grid;
        anyhow::ensure!(
            g == want,
            "the grid derived from {} does not reproduce it ({g:?} vs {want:?})",
            like.display()
        );
    }
    // Errors stay one line: nothing is printed before the render has succeeded.
    let why = match plan.gsd_source {
        GsdSource::Given => "",
        GsdSource::Texture => " (derived: about one texel per pixel; set with --gsd)",
        GsdSource::VertexSpacing => {
            " (derived from the vertex spacing, no texture; set with --gsd)"
        }
    };
    let (manifest, stats) = match &mut input {
        Input::Whole(m) => {
            pool.install(|| scene::render_plan(m, source, &plan, cli.run.quiet, &cli.out))?
        }
        Input::Tiled(t) => {
            let so = StreamOptions {
                cache_triangles: cli.tile_cache_triangles,
                block_patches: cli.block_patches.unwrap_or(0),
            };
            pool.install(|| t.render(source, &plan, cli.run.quiet, &cli.out, &so))?
        }
    };
    if !cli.run.quiet {
        let secs = t0.elapsed().as_secs_f64();
        eprintln!(
            "bev-render: {} patches ({}×{}) of {}² px at {} m/px{why} from {} triangles, \
             height {:.3}..{:.3} m → {} ({:.1} MB) in {:.2} s, {:.1} Mpx/s",
            manifest.patches.len(),
            g.cols,
            g.rows,
            g.patch_size,
            g.gsd,
            stats.triangles,
            manifest.height_min,
            manifest.height_max,
            cli.out.display(),
            stats.bytes_written as f64 / 1e6,
            secs,
            stats.pixels as f64 / 1e6 / secs
        );
        if let Input::Tiled(t) = &input {
            let s = &t.stats;
            eprintln!(
                "bev-render: tileset read tile by tile: {} contents, {} blocks of patches, \
                 {} tile reads (statistics {}, GSD {} in {} passes, render {}), at most {} \
                 tiles / {} triangles held",
                s.contents,
                s.blocks,
                s.stats_loads + s.gsd_loads + s.render_loads,
                s.stats_loads,
                s.gsd_loads,
                s.gsd_passes,
                s.render_loads,
                s.tiles_held_max,
                s.triangles_held_max
            );
        }
    }
    Ok(())
}

/// The mesh input: one mesh in memory, or a tileset read tile by tile.
enum Input {
    Whole(deocclude::mesh::Mesh),
    Tiled(Box<TiledScene>),
}

fn run_dsm(cli: &Cli, dsm: &Path, bounds: Option<Bounds>, t0: Instant) -> Result<()> {
    let crs_wkt = cli
        .crs_wkt
        .as_deref()
        .map(|p| {
            std::fs::read_to_string(p)
                .map(|s| s.trim().to_string())
                .with_context(|| format!("{}: cannot read the WKT", p.display()))
        })
        .transpose()?;
    let opts = DsmOptions {
        dsm: dsm.to_path_buf(),
        ortho: cli.ortho.clone(),
        gsd: cli.gsd,
        patch_size: cli.patch_size,
        overlap: cli.overlap,
        bounds,
        xy_unit: cli.xy_unit.map(Unit::from),
        z_unit: cli.z_unit.map(Unit::from),
        crs_wkt,
        quiet: cli.run.quiet,
    };
    let (m, st) = dsm::render_dsm(&opts, &cli.out)?;
    if !cli.run.quiet {
        let g = &m.grid;
        let r = m.georef.as_ref().expect("a DSM scene has a georef");
        eprintln!(
            "bev-render: DSM {}×{} ({} nodata px; units xy {} [{}], z {} [{}]{}) → {} patches \
             ({}×{}) of {}² px at {} m/px ({}), height {:.3}..{:.3} m → {} ({:.1} MB) in {:.2} s",
            st.dsm_size.0,
            st.dsm_size.1,
            st.nodata_pixels,
            r.xy_unit.as_str(),
            r.xy_unit_source,
            r.z_unit.as_str(),
            r.z_unit_source,
            st.ortho_size
                .map(|(w, h)| format!("; ortho {w}×{h}"))
                .unwrap_or_else(|| "; hillshade color".into()),
            m.patches.len(),
            g.cols,
            g.rows,
            g.patch_size,
            g.gsd,
            if st.aligned {
                "aligned with the DSM pixels"
            } else {
                "resampled"
            },
            m.height_min,
            m.height_max,
            cli.out.display(),
            st.bytes_written as f64 / 1e6,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
