//! 3D Tiles 1.0 / 1.1 tilesets in and out (`docs/3d-tiles.md`).
//!
//! A tileset is read into a flat list of [`Tile`]s (root first, parents before children)
//! with their bounding volumes, geometric errors, refinement and the transform of each tile
//! composed down the tree. Content is GLB, glTF or legacy `b3dm` (its header, feature and
//! batch tables are unwrapped to the GLB and `RTC_CENTER` applied); a content that is
//! itself a tileset JSON (an external tileset) is spliced into the tree. Every URI goes
//! through [`fsx::safe_join`], so a tileset cannot make us read outside its folder.
//!
//! # Frames
//! 3D Tiles content is glTF, Y-up; a tile frame is Z-up (3D Tiles rotates glTF content by
//! +90° about X), which is exactly [`crate::mesh::to_scene`]. Tile frames are usually ECEF
//! through the root tile's `transform`. The *scene frame* every stage works in is a local
//! east-north-up frame: the root tile's own frame when the root transform already is an
//! ENU frame (the usual way a tileset is placed), else ENU at the centre of the root
//! bounding volume on the WGS84 ellipsoid. [`Frame::ecef_from_scene`] takes it back.
//! When the root tile frame is the scene frame and a tile has no transform of its own,
//! content is passed through untouched, so vertices a stage does not move are written
//! back bit for bit.
//!
//! # Writing
//! [`Tileset::write`] writes a tileset with the same tree, the same geometric errors and
//! the same JSON (unknown fields and extensions kept): each content becomes a GLB at the
//! same place (`.b3dm` → `.glb`), each tile's bounding volume (and content bounding
//! volume) is grown where the new content pokes out of it, and then every parent's volume
//! is grown to enclose its children's, bottom up. The result is 3D Tiles 1.1.
//! [`Tileset::writer`] does the same content by content, so a stage that makes one tile
//! at a time writes it at once and holds only the JSON and the volumes until the end.
//!
//! # Modules
//! The model (this file), `reader` (JSON → tiles, contents → scene frame), `writer`
//! (tiles → JSON and GLBs), `implicit` (implicit tiling: subtree files, availability,
//! subdivision), `geodesy` (WGS84, ENU frames, volume arithmetic) and `content` (what a
//! content file holds, by its bytes).

use crate::error::{Error, Result};
use crate::fsx;
use crate::mesh::compress::{Compress, Compression};
use crate::mesh::{Mesh, MeshLimits, UpAxis, glb, gltf_read};
use glam::{DMat3, DMat4, DVec3, DVec4};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

mod content;
mod geodesy;
pub mod implicit;
mod reader;
mod writer;
pub use content::{ImageSizes, unwrap_b3dm};
use content::{Sniffed, has_triangles, placeholder_images, sniff, strip_root_translation};
use geodesy::*;
pub use geodesy::{ecef_to_geodetic, enu_frame, geodetic_to_ecef, grow_box};
pub use implicit::{ImplicitCoord, ImplicitRoot, Scheme};
use reader::*;
pub use reader::{load_finest, merge, reorigin};
pub use writer::{TilesetWriter, WriteStats};

/// Name of a tileset's JSON file inside its folder.
pub const TILESET_FILE: &str = "tileset.json";

const MAX_TILES: usize = 200_000;
const MAX_DEPTH: usize = 64;
const MAX_EXTERNAL: usize = 8;
const MAX_JSON_BYTES: u64 = 64 << 20;

/// Is `path` a tileset: a `.json` file, or a folder holding `tileset.json`?
pub fn is_tileset(path: &Path) -> bool {
    let json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    json || (path.is_dir() && path.join(TILESET_FILE).is_file())
}

/// The tileset JSON named by `path` (a file, or a folder's `tileset.json`).
pub fn tileset_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join(TILESET_FILE)
    } else {
        path.to_path_buf()
    }
}

/// How a tile's children refine it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refine {
    Add,
    Replace,
}

/// A bounding volume as in the JSON: `box` (centre, three half-axes) and `sphere` in the
/// tile frame, `region` (west, south, east, north in radians, heights in metres) in
/// EPSG:4979.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Volume {
    Box([f64; 12]),
    Region([f64; 6]),
    Sphere([f64; 4]),
}

/// The format of a content file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContentKind {
    Glb,
    Gltf,
    B3dm,
}

/// One mesh content of a tile.
#[derive(Debug, Clone)]
pub struct Content {
    /// The URI as written in the JSON.
    pub uri: String,
    /// The file.
    pub path: PathBuf,
    /// Path of the file relative to the tileset folder (`/`-separated).
    pub rel: String,
    pub kind: ContentKind,
    /// JSON pointer of the content object inside its tileset file.
    pub pointer: String,
    /// How its geometry came compressed (what `--compress auto` writes it back as).
    pub compression: Compression,
    /// In an implicit tile: which of the tree's content templates it is.
    pub template: Option<usize>,
}

/// One tile.
#[derive(Debug, Clone)]
pub struct Tile {
    /// Index into [`Tileset::files`] of the JSON file the tile is written in.
    pub file: usize,
    /// JSON pointer of the tile object inside that file (`/root/children/0`).
    pub pointer: String,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    pub depth: usize,
    pub geometric_error: f64,
    /// Refinement in force for this tile (inherited from the parent when absent).
    pub refine: Refine,
    pub volume: Volume,
    /// The content's own bounding volume (`content.boundingVolume`), when there is one.
    pub content_volumes: Vec<Option<Volume>>,
    /// Root tile frame ← this tile's frame (every transform below the root composed).
    pub local: DMat4,
    pub contents: Vec<Content>,
    /// Where the tile sits in an implicit tree (`None` for an explicit tile). Implicit
    /// tiles below level 0 have no JSON of their own: `pointer` is their root's.
    pub implicit: Option<ImplicitCoord>,
}

/// One JSON file of the tileset (the main one first, then external tilesets).
#[derive(Debug, Clone)]
pub struct TilesetFile {
    /// Path relative to the tileset folder.
    pub rel: String,
    pub json: Value,
}

/// Where the scene frame is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// ECEF ← scene frame, or `None` for a tileset that is not on the Earth (its root
    /// transform leaves it near the ECEF origin): then the scene frame is the tileset's.
    pub ecef_from_scene: Option<DMat4>,
    /// Scene frame ← root tile frame.
    pub scene_from_root: DMat4,
}

impl Frame {
    /// WGS84 latitude and longitude (degrees) and height of the scene origin.
    pub fn origin_geodetic(&self) -> Option<[f64; 3]> {
        let m = self.ecef_from_scene?;
        let (lat, lon, h) = ecef_to_geodetic(m.w_axis.truncate());
        Some([lat.to_degrees(), lon.to_degrees(), h])
    }

    /// A PROJ definition of the scene frame as a conversion from ECEF (EPSG:4978), when
    /// the frame is a true ENU frame.
    pub fn crs(&self) -> Option<String> {
        let m = self.ecef_from_scene?;
        let t = m.w_axis;
        Some(format!(
            "+proj=topocentric +ellps=WGS84 +X_0={:.4} +Y_0={:.4} +Z_0={:.4}",
            t.x, t.y, t.z
        ))
    }

    /// JSON description (stored in a merged mesh's `extras`).
    pub fn to_json(&self) -> Value {
        json!({
            "ecef_from_scene": self.ecef_from_scene.map(|m| m.to_cols_array().to_vec()),
            "origin_lat_lon_h": self.origin_geodetic().map(|v| v.to_vec()),
            "crs": self.crs(),
        })
    }
}

/// A tileset read from disk.
#[derive(Debug, Clone)]
pub struct Tileset {
    /// The main tileset JSON.
    pub path: PathBuf,
    /// Its folder, which every content lies in.
    pub dir: PathBuf,
    pub files: Vec<TilesetFile>,
    pub tiles: Vec<Tile>,
    /// ECEF ← root tile frame (the root tile's `transform`, identity when absent).
    pub root_transform: DMat4,
    pub frame: Frame,
    /// Up axis of the content (`asset.gltfUpAxis`, default Y).
    pub up: UpAxis,
    /// Contents without triangles, carried through unchanged ([`CarriedContent`]).
    pub carried: Vec<CarriedContent>,
    /// The implicit trees (`implicitTiling`), whose tiles are in `tiles` too.
    pub implicit: Vec<ImplicitRoot>,
}

/// A content without triangles (a `pnts`, `i3dm`, `cmpt`, `vctr` or `geom` file, or a glTF
/// of points or lines only): not rendered or cleaned, copied to the output unchanged with
/// its entry in the tileset JSON.
#[derive(Debug, Clone)]
pub struct CarriedContent {
    /// The tile it belongs to.
    pub tile: usize,
    /// The file, and its path relative to the tileset folder.
    pub path: PathBuf,
    pub rel: String,
    /// What it holds (`pnts`, `i3dm`, ..., or `glTF without triangles`).
    pub what: String,
    /// In an implicit tile: which of the tree's content templates it is.
    pub template: Option<usize>,
}

/// 3D Tiles extensions a tileset may require: glTF content (read as any glTF), metadata
/// (which neither places nor shapes geometry) and implicit tiling (`implicit`).
pub const TILESET_EXTENSIONS: &[&str] = &[
    "3DTILES_content_gltf",
    "3DTILES_metadata",
    "3DTILES_batch_table_hierarchy",
    "3DTILES_draco_point_compression",
    "3DTILES_implicit_tiling",
];

/// A content of a tile: `(tile index, index in the tile's contents)`.
pub type ContentRef = (usize, usize);

#[cfg(test)]
mod tests;
