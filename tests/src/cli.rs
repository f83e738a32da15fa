//! The `gen-scene` command line: the procedural demo port (occluded and clean GLB,
//! `port.json`), and truth masks for the patches of a rendered scene.

use crate::port::{self, Kind, PortModel, PortParams, Preset};
use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::time::Instant;

/// Generates a procedural port (quay, water, road, parking, parked cars, containers, a
/// berthed vessel) as a photogrammetry-like textured 2.5D mesh, with its ground truth.
///
/// Writes DIR/port.glb (the occluded scene), DIR/port-clean.glb (same grid and atlas, no
/// occluders, no shadows) and DIR/port.json (parameters, sun, occluder footprints and
/// heights, shadow polygons, atlas layout). Same flags, same bytes.
#[derive(Parser, Debug)]
#[command(
    name = "gen-scene",
    version,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true,
    after_help = "Examples:\n  \
      gen-scene --out out/port                          # the demo preset (150×100 m)\n  \
      gen-scene --out /tmp/t --preset test --seed 7     # small and fast\n  \
      gen-scene --out big --preset bench --size 600x400 --texel 0.06\n  \
      gen-scene truth-masks --port out/port/port.json --scene out/scene --out out/truth-masks\n\n\
      Sun azimuth: degrees clockwise from north of the direction TO the sun; shadows fall\n\
      the opposite way, height / tan(elevation) long."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    generation: GenArgs,
}

#[derive(Args, Debug)]
struct GenArgs {
    /// Output folder (created; port.glb, port-clean.glb and port.json are replaced).
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Parameter set: test ~60×40 m, demo ~150×100 m, bench 400×300 m, port2 ~160×110 m
    /// (another layout and sun), quality ~76×60 m (every hard case, small).
    #[arg(long, value_enum, default_value_t = PresetArg::Demo)]
    preset: PresetArg,
    /// Random seed of the layout and the textures (default 1; port2: 2).
    #[arg(long)]
    seed: Option<u64>,
    /// Mesh grid cell in metres (default 0.2).
    #[arg(long)]
    cell: Option<f64>,
    /// Texture resolution in metres per texel (default 0.05).
    #[arg(long)]
    texel: Option<f64>,
    /// Scene size WxH in metres, e.g. 400x300 (default: the preset's).
    #[arg(long, value_parser = parse_size)]
    size: Option<[f64; 2]>,
    /// Sun as AZIMUTH,ELEVATION in degrees (default 135,35).
    #[arg(long, value_parser = parse_sun)]
    sun: Option<[f64; 2]>,
    /// Number of threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// No progress output; the one-line summary is still printed.
    #[arg(long)]
    quiet: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Writes truth masks for every patch of a bev-render scene: TRUTH/occluders/<id>.png
    /// (255 inside an occluder footprint), TRUTH/shadow/<id>.png (255 in cast shadow on the
    /// ground, outside footprints) and TRUTH/manifest.json (kind "truth").
    TruthMasks {
        /// The port.json written by gen-scene.
        #[arg(long)]
        port: PathBuf,
        /// A bev-render output folder (its manifest.json gives the patches).
        #[arg(long)]
        scene: PathBuf,
        /// Output folder (replaced as a whole).
        #[arg(long)]
        out: PathBuf,
        /// Number of threads (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Writes the port as a 3D Tiles 1.1 tileset in OUT (replaced as a whole): a coarse
    /// root tile over four full-resolution quadrant tiles, GLB content (or --b3dm), an ENU
    /// root transform at --at. Example: gen-scene tileset --preset test --out out/tiles
    Tileset {
        /// Output folder (tileset.json, content/*.glb).
        #[arg(long)]
        out: PathBuf,
        /// Parameter set, as for the meshes.
        #[arg(long, value_enum, default_value_t = PresetArg::Demo)]
        preset: PresetArg,
        /// Random seed of the layout and the textures.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene centre as LAT,LON,HEIGHT (degrees, degrees, metres above the WGS84
        /// ellipsoid; default 53.5407,9.9190,40: the port of Hamburg).
        #[arg(long, value_parser = parse_at)]
        at: Option<[f64; 3]>,
        /// Grid posts skipped by the coarse root tile.
        #[arg(long, default_value_t = 4)]
        coarse_step: usize,
        /// Write legacy b3dm content (with RTC_CENTER) instead of GLB.
        #[arg(long)]
        b3dm: bool,
        /// Leaf tiles per side (default 2: four quadrants).
        #[arg(long, default_value_t = 2)]
        leaves: usize,
        /// Scene size WxH in metres (default: the preset's).
        #[arg(long, value_parser = parse_size)]
        size: Option<[f64; 2]>,
        /// Write 3D Tiles 1.1 implicit tiling: `quadtree` or `octree`.
        #[arg(long)]
        implicit: Option<String>,
        /// Levels per subtree file (implicit tiling).
        #[arg(long, default_value_t = 2)]
        subtree_levels: u32,
        /// JSON subtrees (with a .bin buffer) instead of binary .subtree files.
        #[arg(long)]
        json_subtrees: bool,
        /// A region root volume instead of a box (implicit tiling).
        #[arg(long)]
        region: bool,
    },
}

fn parse_at(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?}: expected LAT,LON,HEIGHT"))?;
    <[f64; 3]>::try_from(v).map_err(|_| format!("{s:?}: expected LAT,LON,HEIGHT"))
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PresetArg {
    Test,
    Demo,
    Bench,
    Port2,
    Quality,
}

impl PresetArg {
    fn preset(self) -> Preset {
        match self {
            PresetArg::Test => Preset::Test,
            PresetArg::Demo => Preset::Demo,
            PresetArg::Bench => Preset::Bench,
            PresetArg::Port2 => Preset::Port2,
            PresetArg::Quality => Preset::Quality,
        }
    }
}

fn parse_size(s: &str) -> Result<[f64; 2], String> {
    let (w, h) = s
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| format!("{s:?}: expected WxH in metres, e.g. 400x300"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("{s:?}: expected WxH in metres"))
    };
    Ok([p(w)?, p(h)?])
}

fn parse_sun(s: &str) -> Result<[f64; 2], String> {
    let (a, e) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected AZIMUTH,ELEVATION in degrees"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("{s:?}: expected AZIMUTH,ELEVATION"))
    };
    Ok([p(a)?, p(e)?])
}

fn pool(jobs: Option<usize>) -> Result<()> {
    if let Some(n) = jobs {
        if n == 0 {
            bail!("--jobs must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the thread pool")?;
    }
    Ok(())
}

fn generate(a: GenArgs) -> Result<()> {
    pool(a.jobs)?;
    let out = a.out.context("--out is required")?;
    let preset = a.preset.preset();
    let seed = a
        .seed
        .unwrap_or(if preset == Preset::Port2 { 2 } else { 1 });
    let mut params = PortParams::preset(preset, seed);
    if let Some(c) = a.cell {
        params.cell = c;
    }
    if let Some(t) = a.texel {
        params.texel = t;
    }
    if let Some(s) = a.size {
        params.size = s;
    }
    if let Some([az, el]) = a.sun {
        params.sun.azimuth_deg = az;
        params.sun.elevation_deg = el;
    }
    let t0 = Instant::now();
    let scene = port::generate(&params)?;
    let t_gen = t0.elapsed().as_secs_f64();
    scene.write(&out)?;
    let n = |k: Kind| scene.occluders().iter().filter(|o| o.kind == k).count();
    let [w, h] = params.extent();
    let pages: Vec<String> = scene
        .atlas
        .pages
        .iter()
        .map(|p| format!("{}×{}", p[0], p[1]))
        .collect();
    eprintln!(
        "gen-scene: {} seed {}: {w}×{h} m, {} triangles, {} cars, {} trucks, {} container stacks, \
         {} vessels, {} charts on atlas {} → {} (generated in {t_gen:.2} s, written in {:.2} s)",
        preset.as_str(),
        params.seed,
        scene.mesh.triangle_count(),
        n(Kind::Car),
        n(Kind::Truck),
        n(Kind::Container),
        n(Kind::Vessel),
        scene.atlas.charts.len(),
        pages.join(" + "),
        out.display(),
        t0.elapsed().as_secs_f64() - t_gen,
    );
    Ok(())
}

/// Parses the command line and runs it.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => generate(cli.generation),
        Some(Command::Tileset {
            out,
            preset,
            seed,
            at,
            coarse_step,
            b3dm,
            leaves,
            size,
            implicit,
            subtree_levels,
            json_subtrees,
            region,
        }) => {
            let implicit = match implicit.as_deref() {
                None => None,
                Some(s @ ("quadtree" | "octree")) => Some(crate::tiles::ImplicitParams {
                    octree: s == "octree",
                    subtree_levels,
                    json_subtrees,
                    region,
                }),
                Some(s) => bail!("--implicit {s:?}: expected quadtree or octree"),
            };
            let preset = preset.preset();
            let t0 = Instant::now();
            let mut params = PortParams::preset(preset, seed);
            if let Some(s) = size {
                params.size = s;
            }
            let scene = port::generate(&params)?;
            let mut p = crate::tiles::TilesetParams {
                coarse_step,
                b3dm,
                leaves,
                implicit,
                ..Default::default()
            };
            if let Some([lat, lon, h]) = at {
                (p.lat_deg, p.lon_deg, p.height) = (lat, lon, h);
            }
            let s = crate::tiles::write_tileset(&scene, &out, &p)?;
            eprintln!(
                "gen-scene tileset: {} seed {seed}: {} tiles on {} levels, vertices {:?}, \
                 root geometric error {:.2} m → {} ({:.2} s)",
                preset.as_str(),
                s.tiles,
                s.levels,
                s.vertices,
                s.root_geometric_error,
                out.join("tileset.json").display(),
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Some(Command::TruthMasks {
            port,
            scene,
            out,
            jobs,
            quiet,
        }) => {
            pool(jobs)?;
            let t0 = Instant::now();
            let model = PortModel::from_json(&port)?;
            let sc = deocclude::manifest::Scene::open(&scene)?;
            let s = port::write_truth_masks(&model, Some(&port), &sc, &out, quiet)?;
            eprintln!(
                "gen-scene truth-masks: {} patches, {} occluder px, {} shadow px → {} ({:.2} s)",
                s.patches,
                s.occluder_pixels,
                s.shadow_pixels,
                out.display(),
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
    }
}
