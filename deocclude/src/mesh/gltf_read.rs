//! glTF 2.0 reader (`.gltf` with external or data-URI buffers and images, `.glb`).

use super::{Mesh, MeshLimits, UpAxis};
use crate::error::{Error, Result};
use std::path::Path;

pub fn load(path: &Path, _up: UpAxis, _limits: &MeshLimits) -> Result<Mesh> {
    Err(Error::invalid(format!(
        "{}: glTF reading is not built yet",
        path.display()
    )))
}
