//! GLB writer: a [`Mesh`] out as one binary glTF 2.0 file, Y-up, with the f64 origin as the
//! root node's translation and textures embedded as PNG.

use super::Mesh;
use crate::error::{Error, Result};
use std::path::Path;

/// Encodes `mesh` as GLB bytes.
pub fn to_bytes(_mesh: &Mesh) -> Result<Vec<u8>> {
    Err(Error::invalid("GLB writing is not built yet"))
}

/// Writes `mesh` to `path` atomically.
pub fn write(path: &Path, mesh: &Mesh) -> Result<()> {
    let bytes = to_bytes(mesh)?;
    crate::fsx::write_bytes_atomic(path, &bytes)
}
