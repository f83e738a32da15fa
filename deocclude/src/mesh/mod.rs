//! Meshes in and out.
//!
//! Every reader turns its format into one [`Mesh`]: triangles in the *scene frame*
//! (right-handed, metres, Z up, relative to the f64 [`Mesh::origin`]), node transforms
//! applied, materials with their base color factor and base color texture, images decoded
//! to RGBA8. glTF is Y-up: a glTF point `(x, y, z)` is scene point `(x, −z, y)`; `--up z`
//! ([`UpAxis::Z`]) reads a file as Z-up instead. The writer ([`glb`]) does the inverse, so
//! `read(write(mesh)) == mesh` bit for bit.
//!
//! The origin rule (documented in `docs/artefacts.md`): for glTF, the horizontal part of
//! the root node's translation when every scene root node has the same translation, else
//! zero; for OBJ/PLY (which have no nodes and are often written in UTM), the bounding
//! box's minimum, floored to whole metres. The vertical part of the origin is always 0, so
//! scene-frame Z is world Z.

pub mod blend;
pub mod compress;
pub mod decode;
pub mod glb;
pub mod gltf_read;
pub mod obj_read;
pub mod ply_read;
pub mod ply_write;

use crate::error::{Error, Result};
use image::RgbaImage;
use std::path::Path;

/// Which axis of the file points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpAxis {
    Y,
    Z,
}

impl UpAxis {
    pub fn as_str(self) -> &'static str {
        match self {
            UpAxis::Y => "y",
            UpAxis::Z => "z",
        }
    }
}

/// Texture wrap mode (glTF sampler semantics).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Wrap {
    #[default]
    Repeat,
    ClampToEdge,
    MirroredRepeat,
}

/// A material's base color texture.
#[derive(Debug, Clone, PartialEq)]
pub struct TextureRef {
    /// Index into [`Mesh::images`].
    pub image: usize,
    /// Which UV set: 0 = `TEXCOORD_0`, 1 = `TEXCOORD_1`.
    pub tex_coord: u32,
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub name: Option<String>,
    /// Linear RGBA multiplier (glTF `baseColorFactor`).
    pub base_color_factor: [f32; 4],
    pub base_color_texture: Option<TextureRef>,
    pub double_sided: bool,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: None,
            base_color_factor: [1.0; 4],
            base_color_texture: None,
            double_sided: false,
        }
    }
}

/// A decoded texture image (sRGB RGBA8).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    pub name: Option<String>,
    pub image: RgbaImage,
}

/// A triangle list with one material.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Primitive {
    /// Scene-frame positions (Z up, relative to [`Mesh::origin`]).
    pub positions: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    /// glTF convention: `(0, 0)` is the texture's top-left corner, v grows downwards.
    pub uv0: Option<Vec<[f32; 2]>>,
    pub uv1: Option<Vec<[f32; 2]>>,
    /// Linear RGBA vertex colors (`COLOR_0`).
    pub colors: Option<Vec<[f32; 4]>>,
    /// Counter-clockwise triangles seen from outside (glTF winding).
    pub indices: Vec<[u32; 3]>,
    /// Index into [`Mesh::materials`]; `None` is glTF's default material (white).
    pub material: Option<usize>,
}

/// A whole mesh in the scene frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// World position of the scene frame's origin; `origin[2]` is always 0.
    pub origin: [f64; 3],
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    pub images: Vec<Texture>,
    /// Free-form JSON stored in the GLB's root `extras` (e.g. blend mask description).
    pub extras: Option<serde_json::Value>,
}

impl Default for Mesh {
    fn default() -> Self {
        Mesh {
            origin: [0.0; 3],
            primitives: vec![],
            materials: vec![],
            images: vec![],
            extras: None,
        }
    }
}

/// Limits that protect the machine from hostile or broken files.
#[derive(Debug, Clone, Copy)]
pub struct MeshLimits {
    /// Largest buffer (bytes) a glTF may declare or reference.
    pub max_buffer_bytes: u64,
    /// Most triangles in the whole mesh.
    pub max_triangles: u64,
}

impl Default for MeshLimits {
    fn default() -> Self {
        MeshLimits {
            max_buffer_bytes: 4 << 30,
            max_triangles: 200_000_000,
        }
    }
}

/// Scene-frame axis-aligned bounding box `(min, max)` of all vertices referenced by a
/// triangle, or `None` for a mesh without triangles.
pub fn bounding_box(mesh: &Mesh) -> Option<([f32; 3], [f32; 3])> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    let mut any = false;
    for p in &mesh.primitives {
        for t in &p.indices {
            for &i in t {
                let v = p.positions[i as usize];
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
                any = true;
            }
        }
    }
    any.then_some((lo, hi))
}

impl Mesh {
    pub fn triangle_count(&self) -> usize {
        self.primitives.iter().map(|p| p.indices.len()).sum()
    }
    pub fn vertex_count(&self) -> usize {
        self.primitives.iter().map(|p| p.positions.len()).sum()
    }

    /// Checks the invariants every stage relies on: indices in range, attribute arrays as
    /// long as `positions`, finite positions, material and image indices valid, at least
    /// one triangle. `ctx` names the file in errors.
    pub fn validate(&self, ctx: &Path) -> Result<()> {
        if self.triangle_count() == 0 {
            return Err(Error::format(ctx, "the mesh has no triangles"));
        }
        if self.origin.iter().any(|v| !v.is_finite()) {
            return Err(Error::format(ctx, "non-finite origin"));
        }
        for (pi, p) in self.primitives.iter().enumerate() {
            let n = p.positions.len();
            let bad_len = |what: &str| {
                Error::format(
                    ctx,
                    format!("primitive {pi}: {what} count differs from positions"),
                )
            };
            if p.normals.as_ref().is_some_and(|v| v.len() != n) {
                return Err(bad_len("normal"));
            }
            if p.uv0.as_ref().is_some_and(|v| v.len() != n) {
                return Err(bad_len("TEXCOORD_0"));
            }
            if p.uv1.as_ref().is_some_and(|v| v.len() != n) {
                return Err(bad_len("TEXCOORD_1"));
            }
            if p.colors.as_ref().is_some_and(|v| v.len() != n) {
                return Err(bad_len("color"));
            }
            if let Some(t) = p.indices.iter().flatten().find(|&&i| i as usize >= n) {
                return Err(Error::format(
                    ctx,
                    format!("primitive {pi}: vertex index {t} out of range ({n} vertices)"),
                ));
            }
            if let Some(v) = p
                .positions
                .iter()
                .find(|v| v.iter().any(|c| !c.is_finite()))
            {
                return Err(Error::format(
                    ctx,
                    format!("primitive {pi}: non-finite vertex position {v:?}"),
                ));
            }
            if let Some(m) = p.material
                && m >= self.materials.len()
            {
                return Err(Error::format(
                    ctx,
                    format!("primitive {pi}: material {m} does not exist"),
                ));
            }
        }
        for (mi, m) in self.materials.iter().enumerate() {
            if let Some(t) = &m.base_color_texture
                && t.image >= self.images.len()
            {
                return Err(Error::format(
                    ctx,
                    format!("material {mi}: image {} does not exist", t.image),
                ));
            }
        }
        Ok(())
    }
}

/// Reads a mesh by its extension (`.glb`, `.gltf`, `.obj`, `.ply`), applying `up`
/// instead of the format's default up axis ([`default_up`]) when given, and validates it.
/// A 3D Tiles tileset is not a mesh file: `deocclude::inputs::load_mesh` reads either
/// (this module does not know tilesets, which are built on it).
pub fn load(path: &Path, up: Option<UpAxis>, limits: &MeshLimits) -> Result<Mesh> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let mesh = match ext.as_str() {
        "glb" | "gltf" => gltf_read::load(path, up.unwrap_or(UpAxis::Y), limits)?,
        "obj" => obj_read::load(path, up.unwrap_or(UpAxis::Z), limits)?,
        "ply" => ply_read::load(path, up.unwrap_or(UpAxis::Z), limits)?,
        _ => {
            return Err(Error::invalid(format!(
                "{}: unknown mesh format (expected .glb, .gltf, .obj or .ply)",
                path.display()
            )));
        }
    };
    mesh.validate(path)?;
    Ok(mesh)
}

/// The up axis a mesh file is read with when none is given, by extension: Y for glTF,
/// Z for OBJ and PLY (and anything else).
pub fn default_up(path: &Path) -> UpAxis {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("glb" | "gltf") => UpAxis::Y,
        _ => UpAxis::Z,
    }
}

/// Converts a point from a file's axes to the scene frame (Z up).
#[inline]
pub fn to_scene(p: [f64; 3], up: UpAxis) -> [f64; 3] {
    match up {
        UpAxis::Y => [p[0], -p[2], p[1]],
        UpAxis::Z => p,
    }
}

/// Converts a scene-frame point back to a file's axes (inverse of [`to_scene`]).
#[inline]
pub fn from_scene(p: [f64; 3], up: UpAxis) -> [f64; 3] {
    match up {
        UpAxis::Y => [p[0], p[2], -p[1]],
        UpAxis::Z => p,
    }
}
