//! The arguments of `texture-bake`, apart from what runs them ([`crate::cli`]), so the
//! single-mesh and the tileset paths ([`crate::tiles`]) both read them without importing
//! each other.

use clap::Parser;
use std::path::PathBuf;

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

  # Assemble a sharded run's regions (each DIR holds scene/ and baked.glb):
  texture-bake --mesh port.glb --assemble out/regions/r0c0 out/regions/r1c0 \\
      --out out/assembled.glb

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
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "assemble",
        default_value = "-",
        hide_default_value = true
    )]
    pub scene: PathBuf,
    /// Masks folder (stage manifest of kind "masks", key "mask").
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "assemble",
        default_value = "-",
        hide_default_value = true
    )]
    pub masks: PathBuf,
    /// Inpainted folder (stage manifest of kind "inpainted", key "color").
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "assemble",
        default_value = "-",
        hide_default_value = true
    )]
    pub inpainted: PathBuf,
    /// Instead of baking: assembles the regions of a sharded run (docs/scale.md) into one
    /// GLB at --out, every triangle from the region whose core owns its centroid. Each DIR
    /// is a region's folder: DIR/scene (its scene, with the region's core) and
    /// DIR/baked.glb (its texture-bake output); --mesh is the input mesh they were
    /// rendered from. assemble.json beside --out gets the figures.
    #[arg(long, value_name = "DIR", num_args = 1.., conflicts_with = "ortho")]
    pub assemble: Vec<PathBuf>,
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
    #[command(flatten)]
    pub mesh_input: deocclude::cli::MeshInput,
    #[command(flatten)]
    pub output: deocclude::cli::Output,
    #[command(flatten)]
    pub run: deocclude::cli::Run,
}
