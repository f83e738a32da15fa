//! `texture-bake --assemble`: a sharded run's regions into one GLB (`docs/scale.md`).
//!
//! The assembling is the shared crate's ([`deocclude::regions::assemble`]); this reads
//! each region's scene (for its core) and baked GLB, and writes the result and its report
//! all or nothing. It is a flag of the last stage rather than a sixth binary because it
//! reads what that stage writes and writes what it writes: one GLB of the input's kind.

use crate::args::Cli;
use crate::cli::flat;
use anyhow::{Context, Result, bail};
use deocclude::manifest::Scene;
use deocclude::mesh::{self, MeshLimits};
use deocclude::regions::assemble::{Assembler, Stats};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// File name of the report written next to the assembled GLB.
pub const REPORT_FILE: &str = "assemble.json";

/// The baked GLB inside a region's folder.
pub const REGION_GLB: &str = "baked.glb";

#[derive(Debug, Serialize)]
struct Report {
    tool: deocclude::manifest::ToolInfo,
    mesh: String,
    regions: Vec<String>,
    output: String,
    #[serde(flatten)]
    stats: Stats,
    seconds: f64,
}

/// Runs `--assemble`.
pub fn run(cli: &Cli) -> Result<()> {
    let t0 = Instant::now();
    crate::cli::check_glb_out(&cli.out)?;
    let mesh_sha = deocclude::fsx::sha256_file(&cli.mesh).map_err(flat)?;
    let mut cores = vec![];
    let mut origin = None;
    for d in &cli.assemble {
        let sc = Scene::open(&d.join("scene")).map_err(flat)?;
        let m = &sc.manifest;
        let Some(core) = m.core else {
            bail!(
                "{}: the scene has no core: not a region of a sharded run (bev-render --core)",
                d.join("scene").display()
            );
        };
        if !m.source.sha256.eq_ignore_ascii_case(&mesh_sha) {
            bail!(
                "{}: rendered from another mesh than {} (sha256 differs)",
                d.join("scene").display(),
                cli.mesh.display()
            );
        }
        if *origin.get_or_insert(m.origin) != m.origin {
            bail!(
                "{}: its scene frame's origin differs from the first region's",
                d.join("scene").display()
            );
        }
        cores.push(core);
    }
    let up = cli.mesh_input.up_axis();
    let base = mesh::load(&cli.mesh, up, &MeshLimits::default()).map_err(flat)?;
    let mut asm = Assembler::new(base, cores, origin.expect("at least one region"))
        .map_err(flat)
        .context("--assemble")?;
    for (i, d) in cli.assemble.iter().enumerate() {
        let glb = d.join(REGION_GLB);
        // A baked GLB is glTF, Y up, whatever the input's axis was (as a bake reads it).
        let part = mesh::load(&glb, None, &MeshLimits::default()).map_err(flat)?;
        asm.add(i, &part)
            .map_err(flat)
            .with_context(|| glb.display().to_string())?;
    }
    let (out, stats) = asm.finish();
    let compression = cli.output.compress.for_input(&cli.mesh);
    let bytes = mesh::glb::to_bytes_with(&out, compression).map_err(flat)?;
    drop(out);
    let report = Report {
        tool: deocclude::manifest::ToolInfo::new("texture-bake", env!("CARGO_PKG_VERSION")),
        mesh: cli.mesh.display().to_string(),
        regions: cli
            .assemble
            .iter()
            .map(|d| d.display().to_string())
            .collect(),
        output: cli.out.display().to_string(),
        stats,
        seconds: t0.elapsed().as_secs_f64(),
    };
    crate::cli::write_with_report(&cli.out, &bytes, &report_path(&cli.out), &report)?;
    if !cli.run.quiet {
        let s = &report.stats;
        eprintln!(
            "texture-bake --assemble: {} regions, {} triangles ({} per region, {} outside every \
             core), {} texels changed, {} seam texels, {:.2} s → {}",
            s.triangles_per_region.len(),
            s.triangles,
            s.triangles_per_region
                .iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join("/"),
            s.triangles_unowned,
            s.texels_changed,
            s.seam_texels,
            report.seconds,
            cli.out.display()
        );
    }
    Ok(())
}

/// `assemble.json` in the output GLB's folder.
pub fn report_path(out: &Path) -> PathBuf {
    crate::cli::beside(out, REPORT_FILE)
}
