//! The deocclude artefact contract.
//!
//! Every stage (`bev-render`, `segment`, `inpaint`, `remesh`, `texture-bake`) talks to the
//! others only through files; this crate is the one place that defines those files:
//! manifests ([`manifest`]), the patch grid and its camera ([`grid`]), the overlap sampling
//! rule ([`mosaic`]), what a masked pixel asks for ([`layers`]), raster encodings ([`raster`]), meshes in and out ([`mesh`]), atomic
//! writes and path safety ([`fsx`]), and the command-line flags every stage shares (`cli`,
//! behind the `cli` feature). `docs/artefacts.md` is the human-readable twin of this
//! crate; keep them in step.

#[cfg(feature = "cli")]
pub mod cli;
pub mod error;
pub mod fsx;
pub mod geotiff;
pub mod grid;
pub mod inputs;
pub mod labels;
pub mod layers;
pub mod manifest;
pub mod mesh;
pub mod mosaic;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod progress;
pub mod raster;
pub mod regions;
pub mod store;
pub mod testkit;
pub mod tiles;

pub use error::{Error, Result};

/// Version of the artefact contract written into every manifest. Readers refuse a
/// manifest whose major version differs.
pub const CONTRACT_VERSION: u32 = 1;
