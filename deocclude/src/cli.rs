//! The command-line flags every stage shares, declared once and `#[command(flatten)]`ed
//! into each stage's clap struct, so they are spelled, documented and checked the same
//! way everywhere: `--jobs` and `--quiet` ([`Run`], which also builds the worker pool),
//! `--up` for the stages that read a mesh ([`MeshInput`]), and `--compress` for the two
//! that write one ([`Output`]). Behind the `cli` feature, so a crate that only reads the
//! artefacts does not pull clap.

use crate::error::{Error, Result};
use crate::mesh::UpAxis;
use crate::mesh::compress::{COMPRESS_VALUES, Compress};

/// `--jobs` and `--quiet` (serialized flat, as segment records its arguments).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args, serde::Serialize)]
pub struct Run {
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// No progress bar and no summary line.
    #[arg(long, short)]
    pub quiet: bool,
}

impl Run {
    /// The same flags with `--quiet`.
    pub fn quiet() -> Run {
        Run {
            jobs: None,
            quiet: true,
        }
    }

    /// The worker pool `--jobs` asks for (all cores by default); `--jobs 0` is refused.
    pub fn pool(&self) -> Result<rayon::ThreadPool> {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(j) = self.jobs {
            if j == 0 {
                return Err(Error::invalid("--jobs must be at least 1"));
            }
            b = b.num_threads(j);
        }
        b.build()
            .map_err(|e| Error::invalid(format!("cannot start the worker pool: {e}")))
    }
}

/// Which axis of a mesh file points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Up {
    /// Y is up (glTF's convention; the default for .glb/.gltf).
    Y,
    /// Z is up (the default for .obj and .ply, usual for geospatial data).
    Z,
}

impl From<Up> for UpAxis {
    fn from(u: Up) -> UpAxis {
        match u {
            Up::Y => UpAxis::Y,
            Up::Z => UpAxis::Z,
        }
    }
}

/// `--up`, for the stages that read the mesh (bev-render, remesh, texture-bake).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::Args)]
pub struct MeshInput {
    /// Up axis of the mesh file (default: y for glTF, z for OBJ and PLY; a tileset's
    /// asset.gltfUpAxis), the same for every stage of a run.
    #[arg(long, value_enum)]
    pub up: Option<Up>,
}

impl MeshInput {
    /// The up axis asked for, if any (else the format's default applies).
    pub fn up_axis(&self) -> Option<UpAxis> {
        self.up.map(UpAxis::from)
    }
}

/// `--compress`, for the stages that write the mesh (remesh, texture-bake).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::Args)]
pub struct Output {
    /// Geometry compression of the output GLB (of every tile with a tileset). auto: as
    /// the input came (meshopt in, meshopt out; Draco in, meshopt out with a warning, as
    /// Draco is not written yet; plain in, plain out); none: plain glTF; meshopt: lossless
    /// EXT_meshopt_compression (docs/3d-tiles.md).
    #[arg(long, default_value = "auto", value_name = COMPRESS_VALUES)]
    pub compress: Compress,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Stage {
        #[command(flatten)]
        run: Run,
        #[command(flatten)]
        mesh_input: MeshInput,
        #[command(flatten)]
        output: Output,
    }

    #[test]
    fn shared_flags_parse_and_build_the_pool() {
        let s = Stage::try_parse_from(["stage", "--jobs", "3", "-q", "--up", "z"]).unwrap();
        assert_eq!(
            s.run,
            Run {
                jobs: Some(3),
                quiet: true
            }
        );
        assert_eq!(s.run.pool().unwrap().current_num_threads(), 3);
        assert_eq!(s.mesh_input.up_axis(), Some(UpAxis::Z));
        assert_eq!(s.output.compress, Compress::Auto);
        let d = Stage::try_parse_from(["stage"]).unwrap();
        assert_eq!(
            (d.run.jobs, d.run.quiet, d.mesh_input.up),
            (None, false, None)
        );
        assert_eq!(
            d.run.pool().unwrap().current_num_threads(),
            rayon::current_num_threads()
        );
        let zero = Run {
            jobs: Some(0),
            quiet: false,
        }
        .pool()
        .unwrap_err();
        assert_eq!(zero.to_string(), "--jobs must be at least 1");
        assert!(Stage::try_parse_from(["stage", "--up", "x"]).is_err());
        assert!(Stage::try_parse_from(["stage", "--compress", "zip"]).is_err());
    }
}
