//! Wavefront OBJ + MTL reader (through `tobj`).

use super::{Mesh, MeshLimits, UpAxis};
use crate::error::{Error, Result};
use std::path::Path;

pub fn load(path: &Path, _up: UpAxis, _limits: &MeshLimits) -> Result<Mesh> {
    Err(Error::invalid(format!(
        "{}: OBJ reading is not built yet",
        path.display()
    )))
}
