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

use crate::error::{Error, Result};
use crate::fsx;
use crate::mesh::compress::{Compress, Compression};
use crate::mesh::{Mesh, MeshLimits, UpAxis, glb, gltf_read};
use glam::{DMat3, DMat4, DVec3, DVec4};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

mod content;
pub use content::{ImageSizes, unwrap_b3dm};
use content::{Sniffed, has_triangles, placeholder_images, sniff, strip_root_translation};

/// Name of a tileset's JSON file inside its folder.
pub const TILESET_FILE: &str = "tileset.json";

const MAX_TILES: usize = 200_000;
const MAX_DEPTH: usize = 64;
const MAX_EXTERNAL: usize = 8;
const MAX_JSON_BYTES: u64 = 64 << 20;

// WGS84.
const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);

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

// ------------------------------------------------------------------------- geodesy

/// ECEF (EPSG:4978) of a WGS84 latitude, longitude (radians) and ellipsoidal height (m).
pub fn geodetic_to_ecef(lat: f64, lon: f64, h: f64) -> DVec3 {
    let (sl, cl) = lat.sin_cos();
    let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    DVec3::new(
        (n + h) * cl * lon.cos(),
        (n + h) * cl * lon.sin(),
        (n * (1.0 - WGS84_E2) + h) * sl,
    )
}

/// WGS84 latitude, longitude (radians) and ellipsoidal height of an ECEF point.
pub fn ecef_to_geodetic(p: DVec3) -> (f64, f64, f64) {
    let lon = p.y.atan2(p.x);
    let r = (p.x * p.x + p.y * p.y).sqrt();
    let b = WGS84_A * (1.0 - WGS84_F);
    if r < 1e-6 {
        let lat = if p.z >= 0.0 { 1.0 } else { -1.0 } * std::f64::consts::FRAC_PI_2;
        return (lat, lon, p.z.abs() - b);
    }
    let mut lat = p.z.atan2(r * (1.0 - WGS84_E2));
    let mut h = 0.0;
    for _ in 0..8 {
        let sl = lat.sin();
        let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
        h = r / lat.cos() - n;
        lat = p.z.atan2(r * (1.0 - WGS84_E2 * n / (n + h)));
    }
    (lat, lon, h)
}

/// The east-north-up frame at an ECEF point: columns east, north, up, the point.
pub fn enu_frame(origin: DVec3) -> DMat4 {
    let (lat, lon, _) = ecef_to_geodetic(origin);
    let (sa, ca) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    DMat4::from_cols(
        DVec4::new(-so, co, 0.0, 0.0),
        DVec4::new(-sa * co, -sa * so, ca, 0.0),
        DVec4::new(ca * co, ca * so, sa, 0.0),
        origin.extend(1.0),
    )
}

// ------------------------------------------------------------------------- model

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
}

/// 3D Tiles extensions a tileset may require: glTF content (read as any glTF) and metadata
/// (which neither places nor shapes geometry).
pub const TILESET_EXTENSIONS: &[&str] = &[
    "3DTILES_content_gltf",
    "3DTILES_metadata",
    "3DTILES_batch_table_hierarchy",
    "3DTILES_draco_point_compression",
];

/// A content of a tile: `(tile index, index in the tile's contents)`.
pub type ContentRef = (usize, usize);

fn fmt(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::format(path, msg)
}

fn numbers<const N: usize>(v: &Value, what: &str, ctx: &Path, ptr: &str) -> Result<[f64; N]> {
    let a = v.as_array().filter(|a| a.len() == N).ok_or_else(|| {
        fmt(
            ctx,
            format!("{ptr}: {what} must be an array of {N} numbers"),
        )
    })?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x
            .as_f64()
            .filter(|f| f.is_finite())
            .ok_or_else(|| fmt(ctx, format!("{ptr}: {what} has a non-number {x}")))?;
    }
    Ok(out)
}

fn parse_volume(v: Option<&Value>, ctx: &Path, ptr: &str) -> Result<Volume> {
    let v = v.and_then(|v| v.as_object()).ok_or_else(|| {
        fmt(
            ctx,
            format!("{ptr}: boundingVolume missing or not an object"),
        )
    })?;
    if let Some(b) = v.get("box") {
        return Ok(Volume::Box(numbers(b, "boundingVolume.box", ctx, ptr)?));
    }
    if let Some(r) = v.get("region") {
        let r: [f64; 6] = numbers(r, "boundingVolume.region", ctx, ptr)?;
        if r[1] > r[3] || r[4] > r[5] {
            return Err(fmt(
                ctx,
                format!("{ptr}: boundingVolume.region has south > north or min height > max"),
            ));
        }
        return Ok(Volume::Region(r));
    }
    if let Some(s) = v.get("sphere") {
        let s: [f64; 4] = numbers(s, "boundingVolume.sphere", ctx, ptr)?;
        if s[3] < 0.0 {
            return Err(fmt(ctx, format!("{ptr}: negative sphere radius")));
        }
        return Ok(Volume::Sphere(s));
    }
    Err(fmt(
        ctx,
        format!("{ptr}: boundingVolume has none of box, region, sphere"),
    ))
}

fn volume_json(v: &Volume) -> Value {
    match v {
        Volume::Box(b) => json!({ "box": b.to_vec() }),
        Volume::Region(r) => json!({ "region": r.to_vec() }),
        Volume::Sphere(s) => json!({ "sphere": s.to_vec() }),
    }
}

/// Builds the flat tile list while reading the JSON files.
struct Builder {
    files: Vec<TilesetFile>,
    tiles: Vec<Tile>,
    carried: Vec<CarriedContent>,
}

impl Builder {
    fn open_file(&mut self, rel: String, path: &Path) -> Result<usize> {
        if self.files.len() > MAX_EXTERNAL * 64 {
            return Err(fmt(path, "too many external tilesets"));
        }
        let bytes = fsx::read_limited(path, MAX_JSON_BYTES, "file size")?;
        let json: Value = serde_json::from_slice(&bytes)
            .map_err(|e| fmt(path, format!("not a tileset: bad JSON: {e}")))?;
        let asset = json
            .get("asset")
            .ok_or_else(|| fmt(path, "not a tileset: no \"asset\""))?;
        let version = asset.get("version").and_then(|v| v.as_str()).unwrap_or("");
        if !matches!(version, "1.0" | "1.1") {
            return Err(fmt(
                path,
                format!("asset.version {version:?}: only 3D Tiles 1.0 and 1.1 are read"),
            ));
        }
        if json.get("root").and_then(|r| r.as_object()).is_none() {
            return Err(fmt(path, "not a tileset: no \"root\" tile"));
        }
        let required: Vec<&str> = json
            .get("extensionsRequired")
            .and_then(|v| v.as_array())
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_str())
            .filter(|e| !TILESET_EXTENSIONS.contains(e))
            .collect();
        if !required.is_empty() {
            let implicit = if required.contains(&"3DTILES_implicit_tiling") {
                " (implicit tiling is not read yet: expand it to explicit tiles first)"
            } else {
                ""
            };
            return Err(fmt(
                path,
                format!(
                    "requires the 3D Tiles extension{} {} (extensionsRequired), which deocclude \
                     does not read{implicit}",
                    if required.len() > 1 { "s" } else { "" },
                    required.join(", ")
                ),
            ));
        }
        self.files.push(TilesetFile { rel, json });
        Ok(self.files.len() - 1)
    }

    /// Adds the tile at `ptr` of file `file` and its subtree.
    #[allow(clippy::too_many_arguments)]
    fn tile(
        &mut self,
        file: usize,
        file_path: &Path,
        ptr: String,
        parent: Option<usize>,
        parent_local: DMat4,
        parent_refine: Refine,
        depth: usize,
        ext_depth: usize,
        is_root: bool,
    ) -> Result<usize> {
        if depth > MAX_DEPTH {
            return Err(fmt(
                file_path,
                format!("{ptr}: tiles nested deeper than {MAX_DEPTH}"),
            ));
        }
        if self.tiles.len() >= MAX_TILES {
            return Err(fmt(file_path, format!("more than {MAX_TILES} tiles")));
        }
        let v = self.files[file]
            .json
            .pointer(&ptr)
            .cloned()
            .ok_or_else(|| fmt(file_path, format!("{ptr}: missing")))?;
        let obj = v
            .as_object()
            .ok_or_else(|| fmt(file_path, format!("{ptr}: a tile must be an object")))?;
        if obj.contains_key("implicitTiling")
            || obj
                .get("extensions")
                .is_some_and(|e| e.get("3DTILES_implicit_tiling").is_some())
        {
            return Err(fmt(
                file_path,
                format!(
                    "{ptr}: implicit tiling (subtrees, templated content URIs) is not read yet; \
                     expand it to explicit tiles first"
                ),
            ));
        }
        let volume = parse_volume(obj.get("boundingVolume"), file_path, &ptr)?;
        let geometric_error = obj
            .get("geometricError")
            .and_then(|g| g.as_f64())
            .filter(|g| g.is_finite() && *g >= 0.0)
            .ok_or_else(|| {
                fmt(
                    file_path,
                    format!("{ptr}: geometricError missing or not a number ≥ 0"),
                )
            })?;
        let refine = match obj.get("refine").and_then(|r| r.as_str()) {
            None => parent_refine,
            Some(r) if r.eq_ignore_ascii_case("ADD") => Refine::Add,
            Some(r) if r.eq_ignore_ascii_case("REPLACE") => Refine::Replace,
            Some(r) => {
                return Err(fmt(
                    file_path,
                    format!("{ptr}: refine {r:?} is neither ADD nor REPLACE"),
                ));
            }
        };
        // A root tile's transform is applied by the caller: the main root's places the
        // tileset (`root_transform`), an external root's is in `parent_local`.
        let local = match obj.get("transform") {
            Some(t) if !is_root => {
                let m: [f64; 16] = numbers(t, "transform", file_path, &ptr)?;
                parent_local * DMat4::from_cols_array(&m)
            }
            _ => parent_local,
        };
        let mut contents_json: Vec<(String, &Value)> = vec![];
        if let Some(c) = obj.get("content") {
            contents_json.push((format!("{ptr}/content"), c));
        }
        if let Some(cs) = obj.get("contents") {
            let cs = cs
                .as_array()
                .ok_or_else(|| fmt(file_path, format!("{ptr}: contents must be an array")))?;
            for (i, c) in cs.iter().enumerate() {
                contents_json.push((format!("{ptr}/contents/{i}"), c));
            }
        }
        let index = self.tiles.len();
        self.tiles.push(Tile {
            file,
            pointer: ptr.clone(),
            parent,
            children: vec![],
            depth,
            geometric_error,
            refine,
            volume,
            content_volumes: vec![],
            local,
            contents: vec![],
        });
        let file_dir = file_path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let file_rel_dir = match self.files[file].rel.rsplit_once('/') {
            Some((d, _)) => format!("{d}/"),
            None => String::new(),
        };
        let mut externals = vec![];
        for (cptr, c) in contents_json {
            let uri = c
                .get("uri")
                .or_else(|| c.get("url"))
                .and_then(|u| u.as_str())
                .ok_or_else(|| fmt(file_path, format!("{cptr}: content without a uri")))?;
            if uri.contains("://") || uri.starts_with("data:") {
                return Err(fmt(
                    file_path,
                    format!("{cptr}: content uri {uri:?}: only relative file URIs are supported"),
                ));
            }
            let uri_path = uri.split(['?', '#']).next().unwrap_or(uri);
            let path = fsx::safe_join(&file_dir, uri_path, file_path)?;
            let rel = format!("{file_rel_dir}{}", uri_path.trim_start_matches("./"));
            let cv = match c.get("boundingVolume") {
                Some(b) => Some(parse_volume(Some(b), file_path, &cptr)?),
                None => None,
            };
            let kind = sniff(&path)?;
            let json = match kind {
                Sniffed::Mesh(_) => crate::mesh::compress::gltf_json(&path),
                _ => None,
            };
            match kind {
                Sniffed::Tileset => externals.push((rel, path)),
                Sniffed::Carried(what) => {
                    eprintln!(
                        "warning: {}: {what} has no triangles: carried through unchanged (not \
                         rendered, not cleaned)",
                        path.display()
                    );
                    self.carried.push(CarriedContent {
                        tile: index,
                        path,
                        rel,
                        what,
                    });
                }
                Sniffed::Mesh(_) if !has_triangles(json.as_ref()) => {
                    let what = "glTF content without triangles".to_string();
                    eprintln!(
                        "warning: {}: {what}: carried through unchanged (not rendered, not cleaned)",
                        path.display()
                    );
                    self.carried.push(CarriedContent {
                        tile: index,
                        path,
                        rel,
                        what,
                    });
                }
                Sniffed::Mesh(kind) => {
                    self.tiles[index].contents.push(Content {
                        uri: uri.to_string(),
                        path,
                        rel,
                        kind,
                        pointer: cptr,
                        compression: json
                            .as_ref()
                            .map_or(Compression::None, Compression::of_json),
                    });
                    self.tiles[index].content_volumes.push(cv);
                }
            }
        }
        let nchildren = obj
            .get("children")
            .map(|c| {
                c.as_array()
                    .map(|a| a.len())
                    .ok_or_else(|| fmt(file_path, format!("{ptr}: children must be an array")))
            })
            .transpose()?
            .unwrap_or(0);
        for i in 0..nchildren {
            let child = self.tile(
                file,
                file_path,
                format!("{ptr}/children/{i}"),
                Some(index),
                local,
                refine,
                depth + 1,
                ext_depth,
                false,
            )?;
            self.tiles[index].children.push(child);
        }
        for (rel, path) in externals {
            if ext_depth >= MAX_EXTERNAL {
                return Err(fmt(
                    &path,
                    format!("external tilesets nested deeper than {MAX_EXTERNAL}"),
                ));
            }
            let f = self.open_file(rel, &path)?;
            // An external tileset's root transform applies below the referencing tile.
            let root = self.files[f].json["root"].clone();
            let ext_local = match root.get("transform") {
                Some(t) => {
                    let m: [f64; 16] = numbers(t, "transform", &path, "/root")?;
                    local * DMat4::from_cols_array(&m)
                }
                None => local,
            };
            let child = self.tile(
                f,
                &path,
                "/root".into(),
                Some(index),
                ext_local,
                refine,
                depth + 1,
                ext_depth + 1,
                true,
            )?;
            self.tiles[index].children.push(child);
        }
        Ok(index)
    }
}

fn is_identity(m: &DMat4) -> bool {
    *m == DMat4::IDENTITY
}

/// Is `m` a rigid ENU frame (the rotation of `enu_frame` at its translation)?
fn is_enu(m: &DMat4) -> bool {
    let t = m.w_axis.truncate();
    if t.length() < 1e5 || m.row(3) != DVec4::new(0.0, 0.0, 0.0, 1.0) {
        return false;
    }
    let e = enu_frame(t);
    (0..3).all(|k| (m.col(k) - e.col(k)).abs().max_element() < 1e-7)
}

/// The centre of a volume in the root tile frame (regions: on the ellipsoid).
fn volume_centre_ecef(v: &Volume, ecef_from_root: &DMat4) -> DVec3 {
    match v {
        Volume::Box(b) => ecef_from_root.transform_point3(DVec3::new(b[0], b[1], b[2])),
        Volume::Sphere(s) => ecef_from_root.transform_point3(DVec3::new(s[0], s[1], s[2])),
        Volume::Region(r) => geodetic_to_ecef((r[1] + r[3]) / 2.0, (r[0] + r[2]) / 2.0, 0.0),
    }
}

impl Tileset {
    /// Reads a tileset (`tileset.json`, any `.json`, or a folder holding `tileset.json`)
    /// and checks every content file's type; contents are read later.
    pub fn open(path: &Path) -> Result<Tileset> {
        let path = tileset_file(path);
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| Error::invalid(format!("{}: not a file", path.display())))?;
        let mut b = Builder {
            files: vec![],
            tiles: vec![],
            carried: vec![],
        };
        b.open_file(name, &path)?;
        let root_json = &b.files[0].json["root"];
        let root_transform = match root_json.get("transform") {
            Some(t) => DMat4::from_cols_array(&numbers(t, "transform", &path, "/root")?),
            None => DMat4::IDENTITY,
        };
        if root_transform.determinant().abs() < 1e-12 {
            return Err(fmt(&path, "/root: transform is singular"));
        }
        let up = match b.files[0]
            .json
            .pointer("/asset/gltfUpAxis")
            .and_then(|v| v.as_str())
        {
            None | Some("Y") | Some("y") => UpAxis::Y,
            Some("Z") | Some("z") => UpAxis::Z,
            Some(o) => {
                return Err(fmt(
                    &path,
                    format!("asset.gltfUpAxis {o:?} is not supported (Y or Z)"),
                ));
            }
        };
        b.tile(
            0,
            &path,
            "/root".into(),
            None,
            DMat4::IDENTITY,
            Refine::Replace,
            0,
            0,
            true,
        )?;
        let frame = if is_enu(&root_transform) {
            Frame {
                ecef_from_scene: Some(root_transform),
                scene_from_root: DMat4::IDENTITY,
            }
        } else {
            let c = volume_centre_ecef(&b.tiles[0].volume, &root_transform);
            if c.length() < 1e5 {
                // Not on the Earth: a local tileset, its own frame is the scene frame.
                Frame {
                    ecef_from_scene: None,
                    scene_from_root: root_transform,
                }
            } else {
                let (lat, lon, _) = ecef_to_geodetic(c);
                let enu = enu_frame(geodetic_to_ecef(lat, lon, 0.0));
                Frame {
                    ecef_from_scene: Some(enu),
                    scene_from_root: enu.inverse() * root_transform,
                }
            }
        };
        Ok(Tileset {
            path,
            dir,
            files: b.files,
            tiles: b.tiles,
            root_transform,
            frame,
            up,
            carried: b.carried,
        })
    }

    /// Every mesh content, in tile order.
    pub fn contents(&self) -> Vec<ContentRef> {
        self.tiles
            .iter()
            .enumerate()
            .flat_map(|(t, tile)| (0..tile.contents.len()).map(move |c| (t, c)))
            .collect()
    }

    /// The contents shown at the finest level of detail: those of leaf tiles and of tiles
    /// whose children add to them (`ADD`).
    pub fn finest_contents(&self) -> Vec<ContentRef> {
        self.contents()
            .into_iter()
            .filter(|&(t, _)| {
                let tile = &self.tiles[t];
                tile.children.is_empty() || tile.refine == Refine::Add
            })
            .collect()
    }

    /// Scene frame ← tile frame.
    pub fn scene_from_tile(&self, tile: usize) -> DMat4 {
        self.frame.scene_from_root * self.tiles[tile].local
    }

    /// ECEF (or the tileset's own frame when not georeferenced) ← tile frame.
    pub fn world_from_tile(&self, tile: usize) -> DMat4 {
        self.root_transform * self.tiles[tile].local
    }

    /// Reads one content into the scene frame.
    pub fn load_content(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
    ) -> Result<Mesh> {
        self.load_content_with(r, up, limits, false).map(|(m, _)| m)
    }

    /// [`Tileset::load_content`] without decoding the images embedded in a GLB (or
    /// b3dm): each becomes a 1 × 1 placeholder, and its width and height, read from the
    /// image header, are returned by image index. Geometry, materials and extras are
    /// exactly `load_content`'s. For what needs a content's extent and texel sizes but
    /// not its texels (e.g. planning a render of a whole tileset); content whose images
    /// are not all embedded is read in full (then the sizes are the decoded ones).
    pub fn load_content_geometry(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
    ) -> Result<(Mesh, ImageSizes)> {
        self.load_content_with(r, up, limits, true)
    }

    fn load_content_with(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
        geometry_only: bool,
    ) -> Result<(Mesh, ImageSizes)> {
        let c = &self.tiles[r.0].contents[r.1];
        let up = up.unwrap_or(self.up);
        let limit = limits.max_buffer_bytes.saturating_add(MAX_JSON_BYTES);
        let (bytes, rtc) = match c.kind {
            ContentKind::Glb | ContentKind::Gltf => {
                (fsx::read_limited(&c.path, limit, "file size")?, None)
            }
            ContentKind::B3dm => {
                let bytes = fsx::read_limited(&c.path, limit, "file size")?;
                let (glb, rtc) = unwrap_b3dm(&bytes, &c.path)?;
                (glb.to_vec(), rtc)
            }
        };
        let (bytes, sizes) = match geometry_only.then(|| placeholder_images(&bytes)).flatten() {
            Some((b, sizes)) => (b, Some(sizes)),
            None => (bytes, None),
        };
        // A GLB placed by a large root-node translation (content in ECEF without
        // RTC_CENTER) would put the vertical part into f32 positions (the mesh origin
        // takes only the horizontal part): take it out and apply it here, in f64.
        let (mesh, lift) = match strip_root_translation(&bytes, up) {
            Some((b, t)) => (
                gltf_read::load_from_bytes(&b, &c.path, up, limits)?,
                Some(t),
            ),
            None => (
                gltf_read::load_from_bytes(&bytes, &c.path, up, limits)?,
                None,
            ),
        };
        let mut m = self.scene_from_tile(r.0);
        if let Some(t) = rtc {
            m *= DMat4::from_translation(t);
        }
        if let Some(t) = lift {
            m *= DMat4::from_translation(t);
        }
        let sizes = sizes.unwrap_or_else(|| {
            mesh.images
                .iter()
                .map(|i| (i.image.width(), i.image.height()))
                .collect()
        });
        if is_identity(&m) {
            return Ok((mesh, sizes));
        }
        Ok((transform_mesh(&mesh, &m, [0.0; 3]), sizes))
    }

    /// A scene-frame mesh of content `r` expressed in its tile's frame, as written.
    pub fn to_tile_frame(&self, r: ContentRef, mesh: &Mesh) -> Mesh {
        let m = self.scene_from_tile(r.0);
        if is_identity(&m) {
            return mesh.clone();
        }
        let inv = m.inverse();
        // Keep positions small: the origin is the content's rounded centre in tile frame.
        let centre = crate::mesh::bounding_box(mesh)
            .map(|(lo, hi)| {
                let o = DVec3::from_array(mesh.origin);
                let c = (DVec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64)
                    + DVec3::new(hi[0] as f64, hi[1] as f64, hi[2] as f64))
                    / 2.0;
                inv.transform_point3(o + c).round()
            })
            .unwrap_or(DVec3::ZERO);
        transform_mesh(mesh, &inv, centre.to_array())
    }

    /// Writes the tileset with `meshes` (scene frame, one per content) as its contents
    /// into folder `out` (normally a [`fsx::StagingDir`]'s path). Contents not given are
    /// left out of the output, which is refused: every content must be given.
    pub fn write(
        &self,
        out: &Path,
        meshes: &[(ContentRef, Mesh)],
        extras: Option<Value>,
    ) -> Result<WriteStats> {
        let all = self.contents();
        if meshes.len() != all.len() || all.iter().any(|r| !meshes.iter().any(|(m, _)| m == r)) {
            return Err(self.missing_contents(meshes.len(), all.len()));
        }
        let mut w = self.writer(out);
        for (r, mesh) in meshes {
            w.add(*r, mesh)?;
        }
        w.finish(extras)
    }

    /// An incremental [`Tileset::write`]: each content is written as soon as it is given
    /// ([`TilesetWriter::add`]), and only what `tileset.json` needs (bounding volumes,
    /// URIs, figures) is kept until [`TilesetWriter::finish`] writes the JSON files. A
    /// stage that makes one content at a time then never holds more than one.
    pub fn writer(&self, out: &Path) -> TilesetWriter<'_> {
        TilesetWriter {
            ts: self,
            out: out.to_path_buf(),
            files: self.files.iter().map(|f| f.json.clone()).collect(),
            vols: self.tiles.iter().map(|t| t.volume).collect(),
            cvols: self
                .tiles
                .iter()
                .map(|t| t.content_volumes.clone())
                .collect(),
            stats: WriteStats::default(),
            written: std::collections::BTreeSet::new(),
            given: std::collections::BTreeSet::new(),
            compress: Compress::Auto,
        }
    }

    fn missing_contents(&self, given: usize, all: usize) -> Error {
        Error::invalid(format!(
            "{}: {given} contents given, the tileset has {all}",
            self.path.display()
        ))
    }

    /// Points that enclose volume `v` of tile `t`, in the root tile frame.
    fn sample_points(&self, t: usize, v: &Volume) -> Vec<DVec3> {
        let local = self.tiles[t].local;
        match v {
            Volume::Box(b) => box_corners(b)
                .into_iter()
                .map(|p| local.transform_point3(p))
                .collect(),
            Volume::Sphere(s) => {
                let b = [
                    s[0], s[1], s[2], s[3], 0.0, 0.0, 0.0, s[3], 0.0, 0.0, 0.0, s[3],
                ];
                box_corners(&b)
                    .into_iter()
                    .map(|p| local.transform_point3(p))
                    .collect()
            }
            Volume::Region(r) => {
                let inv = self.root_transform.inverse();
                let mut out = vec![];
                for i in 0..3 {
                    for j in 0..3 {
                        for h in [r[4], r[5]] {
                            let lon = r[0] + (r[2] - r[0]) * i as f64 / 2.0;
                            let lat = r[1] + (r[3] - r[1]) * j as f64 / 2.0;
                            out.push(inv.transform_point3(geodetic_to_ecef(lat, lon, h)));
                        }
                    }
                }
                out
            }
        }
    }

    /// Grows volume `v` of tile `t` to enclose `pts` (root tile frame); true if it grew.
    fn grow(&self, t: usize, v: &mut Volume, pts: &[DVec3]) -> bool {
        match v {
            Volume::Box(b) => {
                let inv = self.tiles[t].local.inverse();
                let p: Vec<DVec3> = pts.iter().map(|p| inv.transform_point3(*p)).collect();
                grow_box(b, &p)
            }
            Volume::Sphere(s) => {
                let inv = self.tiles[t].local.inverse();
                let c = DVec3::new(s[0], s[1], s[2]);
                let r = pts
                    .iter()
                    .map(|p| (inv.transform_point3(*p) - c).length())
                    .fold(0.0, f64::max);
                if r > s[3] + 1e-6 {
                    s[3] = r + 1e-3;
                    true
                } else {
                    false
                }
            }
            Volume::Region(r) => {
                let mut grew = false;
                for p in pts {
                    let (lat, lon, h) = ecef_to_geodetic(self.root_transform.transform_point3(*p));
                    let mut ext = |i: usize, v: f64, lo: bool, pad: f64| {
                        let tol = if i >= 4 { 1e-6 } else { 1e-12 };
                        if (lo && v < r[i] - tol) || (!lo && v > r[i] + tol) {
                            r[i] = if lo { v - pad } else { v + pad };
                            grew = true;
                        }
                    };
                    ext(0, lon, true, 1e-9);
                    ext(2, lon, false, 1e-9);
                    ext(1, lat, true, 1e-9);
                    ext(3, lat, false, 1e-9);
                    ext(4, h, true, 1e-3);
                    ext(5, h, false, 1e-3);
                }
                grew
            }
        }
    }
}

/// Figures of a written tileset.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct WriteStats {
    pub tiles: usize,
    pub contents: usize,
    pub vertices: usize,
    pub triangles: usize,
    /// Bounding volumes that had to grow (content poking out, or a child's volume).
    pub volumes_grown: usize,
    /// Contents written with `EXT_meshopt_compression` (the rest plain).
    pub meshopt_contents: usize,
    /// Of those, contents that came Draco-compressed (Draco is not written).
    pub draco_as_meshopt: usize,
}

/// Writes a tileset content by content ([`Tileset::writer`]).
pub struct TilesetWriter<'a> {
    ts: &'a Tileset,
    out: PathBuf,
    files: Vec<Value>,
    vols: Vec<Volume>,
    cvols: Vec<Vec<Option<Volume>>>,
    stats: WriteStats,
    written: std::collections::BTreeSet<String>,
    given: std::collections::BTreeSet<ContentRef>,
    compress: Compress,
}

impl TilesetWriter<'_> {
    /// How contents are compressed: [`Compress::Auto`] (the default) writes each content
    /// the way it came ([`Content::compression`]).
    pub fn compress(mut self, c: Compress) -> Self {
        self.compress = c;
        self
    }

    /// Writes content `r` (a scene-frame mesh) and grows its tile's volumes to it.
    pub fn add(&mut self, r: ContentRef, mesh: &Mesh) -> Result<()> {
        let ts = self.ts;
        let (t, ci) = r;
        let c = ts
            .tiles
            .get(t)
            .and_then(|tile| tile.contents.get(ci))
            .ok_or_else(|| Error::invalid(format!("{}: no content {r:?}", ts.path.display())))?;
        let tile_mesh = ts.to_tile_frame(r, mesh);
        let rel = match c.kind {
            ContentKind::B3dm | ContentKind::Gltf => with_ext(&c.rel, "glb"),
            ContentKind::Glb => c.rel.clone(),
        };
        if self.written.contains(&rel) {
            return Err(Error::invalid(format!(
                "{}: two contents would be written to {rel}",
                ts.path.display()
            )));
        }
        let path = fsx::safe_join(&self.out, &rel, &ts.path)?;
        let (compression, swapped) = self.compress.resolve(c.compression);
        glb::write_with(&path, &tile_mesh, compression)?;
        self.stats.meshopt_contents += usize::from(compression == Compression::Meshopt);
        self.stats.draco_as_meshopt += usize::from(swapped);
        self.written.insert(rel);
        self.given.insert(r);
        self.stats.contents += 1;
        self.stats.vertices += tile_mesh.vertex_count();
        self.stats.triangles += tile_mesh.triangle_count();
        let uri = match c.kind {
            ContentKind::Glb => c.uri.clone(),
            _ => with_ext(&c.uri, "glb"),
        };
        let obj = self.files[ts.tiles[t].file]
            .pointer_mut(&c.pointer)
            .and_then(|v| v.as_object_mut())
            .ok_or_else(|| Error::invalid(format!("{}: lost {}", ts.path.display(), c.pointer)))?;
        obj.remove("url");
        obj.insert("uri".into(), json!(uri));
        // Grow the volumes to the written content.
        let pts = tile_points(&tile_mesh);
        let local = ts.tiles[t].local;
        let root_pts: Vec<DVec3> = pts.iter().map(|p| local.transform_point3(*p)).collect();
        if ts.grow(t, &mut self.vols[t], &root_pts) {
            self.stats.volumes_grown += 1;
        }
        if let Some(cv) = self.cvols[t][ci].as_mut()
            && ts.grow(t, cv, &root_pts)
        {
            self.stats.volumes_grown += 1;
        }
        Ok(())
    }

    /// Contents written so far.
    pub fn written(&self) -> usize {
        self.given.len()
    }

    /// Grows every parent's volume around its children's and writes the JSON files
    /// (`extras` merged into the main file's); refused unless every content was added.
    pub fn finish(mut self, extras: Option<Value>) -> Result<WriteStats> {
        let ts = self.ts;
        let all = ts.contents();
        if self.given.len() != all.len() || all.iter().any(|r| !self.given.contains(r)) {
            return Err(ts.missing_contents(self.given.len(), all.len()));
        }
        let (vols, cvols, files, stats) = (
            &mut self.vols,
            &self.cvols,
            &mut self.files,
            &mut self.stats,
        );
        // Children inside parents, bottom up (children have larger indices).
        for t in (1..ts.tiles.len()).rev() {
            let p = ts.tiles[t].parent.expect("non-root tiles have parents");
            let pts = ts.sample_points(t, &vols[t]);
            let mut v = vols[p];
            if ts.grow(p, &mut v, &pts) {
                stats.volumes_grown += 1;
            }
            vols[p] = v;
        }
        for (t, tile) in ts.tiles.iter().enumerate() {
            let f = &mut files[tile.file];
            let obj = f
                .pointer_mut(&tile.pointer)
                .and_then(|v| v.as_object_mut())
                .ok_or_else(|| {
                    Error::invalid(format!("{}: lost {}", ts.path.display(), tile.pointer))
                })?;
            obj.insert("boundingVolume".into(), volume_json(&vols[t]));
            for (ci, c) in tile.contents.iter().enumerate() {
                if let Some(cv) = &cvols[t][ci]
                    && let Some(o) = f.pointer_mut(&c.pointer).and_then(|v| v.as_object_mut())
                {
                    o.insert("boundingVolume".into(), volume_json(cv));
                }
            }
        }
        for c in &ts.carried {
            let to = fsx::safe_join(&self.out, &c.rel, &ts.path)?;
            if let Some(dir) = to.parent() {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            std::fs::copy(&c.path, &to).map_err(|e| {
                Error::io(
                    &to,
                    std::io::Error::new(e.kind(), format!("copying {}: {e}", c.path.display())),
                )
            })?;
        }
        for (i, (file, json)) in ts.files.iter().zip(files.iter_mut()).enumerate() {
            if let Some(a) = json.get_mut("asset").and_then(|a| a.as_object_mut()) {
                // GLB content is core 3D Tiles 1.1; our GLBs are Y-up.
                a.insert("version".into(), json!("1.1"));
                a.remove("gltfUpAxis");
            }
            if i == 0
                && let Some(e) = &extras
                && let Some(o) = json.as_object_mut()
            {
                let mut ex = match o.remove("extras") {
                    Some(Value::Object(m)) => m,
                    _ => serde_json::Map::new(),
                };
                if let Value::Object(m) = e {
                    ex.extend(m.clone());
                }
                o.insert("extras".into(), Value::Object(ex));
            }
            let path = fsx::safe_join(&self.out, &file.rel, &ts.path)?;
            fsx::write_json_atomic(&path, json)?;
        }
        stats.tiles = ts.tiles.len();
        if stats.draco_as_meshopt > 0 {
            let what = ts.path.display().to_string();
            eprintln!(
                "{}",
                crate::mesh::compress::draco_warning(&what, stats.draco_as_meshopt)
            );
        }
        Ok(self.stats)
    }
}

fn with_ext(rel: &str, ext: &str) -> String {
    match rel.rsplit_once('.') {
        Some((stem, _)) if !stem.is_empty() && !stem.ends_with('/') => format!("{stem}.{ext}"),
        _ => format!("{rel}.{ext}"),
    }
}

fn box_corners(b: &[f64; 12]) -> Vec<DVec3> {
    let c = DVec3::new(b[0], b[1], b[2]);
    let u = DVec3::new(b[3], b[4], b[5]);
    let v = DVec3::new(b[6], b[7], b[8]);
    let w = DVec3::new(b[9], b[10], b[11]);
    let mut out = Vec::with_capacity(8);
    for su in [-1.0, 1.0] {
        for sv in [-1.0, 1.0] {
            for sw in [-1.0, 1.0] {
                out.push(c + u * su + v * sv + w * sw);
            }
        }
    }
    out
}

/// Grows box `b` (centre, half-axes) along its own axes to enclose `pts`, with 1 mm of
/// slack where it grows; true if it grew.
pub fn grow_box(b: &mut [f64; 12], pts: &[DVec3]) -> bool {
    let c = DVec3::new(b[0], b[1], b[2]);
    let u = DMat3::from_cols(
        DVec3::new(b[3], b[4], b[5]),
        DVec3::new(b[6], b[7], b[8]),
        DVec3::new(b[9], b[10], b[11]),
    );
    let lens = DVec3::new(u.x_axis.length(), u.y_axis.length(), u.z_axis.length());
    if u.determinant().abs() <= 1e-12 * lens.x.max(1e-3) * lens.y.max(1e-3) * lens.z.max(1e-3) {
        // A flat or degenerate box: replace it by an axis-aligned one around both.
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in box_corners(b).iter().chain(pts) {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let inside = pts
            .iter()
            .all(|p| box_corners(b).iter().any(|q| (*q - *p).length() < 1e-9));
        if inside {
            return false;
        }
        let (lo, hi) = (lo - 1e-3, hi + 1e-3);
        let m = (lo + hi) / 2.0;
        let h = (hi - lo) / 2.0;
        *b = [m.x, m.y, m.z, h.x, 0.0, 0.0, 0.0, h.y, 0.0, 0.0, 0.0, h.z];
        return true;
    }
    let inv = u.inverse();
    let mut lo = DVec3::splat(-1.0);
    let mut hi = DVec3::splat(1.0);
    for p in pts {
        let s = inv * (*p - c);
        lo = lo.min(s);
        hi = hi.max(s);
    }
    // Points on the surface (a child box equal to its parent's) count as inside.
    let tol = DVec3::new(1e-6 / lens.x, 1e-6 / lens.y, 1e-6 / lens.z);
    if lo.cmpge(DVec3::splat(-1.0) - tol).all() && hi.cmple(DVec3::splat(1.0) + tol).all() {
        return false;
    }
    // 1 mm of slack along each axis that grew.
    let slack = DVec3::new(1e-3 / lens.x, 1e-3 / lens.y, 1e-3 / lens.z);
    for k in 0..3 {
        if lo[k] < -1.0 - tol[k] {
            lo[k] -= slack[k];
        } else {
            lo[k] = -1.0;
        }
        if hi[k] > 1.0 + tol[k] {
            hi[k] += slack[k];
        } else {
            hi[k] = 1.0;
        }
    }
    let mid = (lo + hi) / 2.0;
    let half = (hi - lo) / 2.0;
    let nc = c + u * mid;
    let (a, bb, cc) = (u.x_axis * half.x, u.y_axis * half.y, u.z_axis * half.z);
    *b = [
        nc.x, nc.y, nc.z, a.x, a.y, a.z, bb.x, bb.y, bb.z, cc.x, cc.y, cc.z,
    ];
    true
}

/// Every vertex used by a triangle, in the mesh's frame (origin added), f64.
fn tile_points(mesh: &Mesh) -> Vec<DVec3> {
    let o = DVec3::from_array(mesh.origin);
    let mut out = vec![];
    for p in &mesh.primitives {
        let mut used = vec![false; p.positions.len()];
        for t in &p.indices {
            for &i in t {
                used[i as usize] = true;
            }
        }
        for (v, u) in p.positions.iter().zip(used) {
            if u {
                out.push(o + DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
            }
        }
    }
    out
}

/// `mesh` with every point mapped by `m` (f64) and re-expressed relative to `origin`.
fn transform_mesh(mesh: &Mesh, m: &DMat4, origin: [f64; 3]) -> Mesh {
    let o = DVec3::from_array(mesh.origin);
    let no = DVec3::from_array(origin);
    let normal_m = DMat3::from_mat4(*m).inverse().transpose();
    let mut out = mesh.clone();
    out.origin = origin;
    for p in &mut out.primitives {
        for v in &mut p.positions {
            let q = m.transform_point3(o + DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)) - no;
            *v = [q.x as f32, q.y as f32, q.z as f32];
        }
        if let Some(ns) = &mut p.normals {
            for n in ns {
                let q = (normal_m * DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64))
                    .normalize_or_zero();
                *n = [q.x as f32, q.y as f32, q.z as f32];
            }
        }
    }
    out
}

/// `mesh` re-expressed relative to `origin` (f64, then f32 again), as [`merge`] does with
/// a mesh whose origin is not the first one's; the mesh itself when it already is.
pub fn reorigin(mesh: Mesh, origin: [f64; 3]) -> Mesh {
    if mesh.origin == origin {
        mesh
    } else {
        transform_mesh(&mesh, &DMat4::IDENTITY, origin)
    }
}

/// Concatenates meshes that share a frame into one (identical images and materials kept
/// once, the rest renumbered).
/// Meshes with another origin than the first are re-expressed relative to it.
pub fn merge(meshes: Vec<Mesh>) -> Mesh {
    let mut out = Mesh::default();
    let Some(first) = meshes.first() else {
        return out;
    };
    out.origin = first.origin;
    for mut m in meshes {
        if m.origin != out.origin {
            m = transform_mesh(&m, &DMat4::IDENTITY, out.origin);
        }
        // Tiles often share textures and materials: keep one copy of each.
        let images: Vec<usize> = m
            .images
            .into_iter()
            .map(|img| match out.images.iter().position(|o| *o == img) {
                Some(i) => i,
                None => {
                    out.images.push(img);
                    out.images.len() - 1
                }
            })
            .collect();
        let materials: Vec<usize> = m
            .materials
            .into_iter()
            .map(|mut mat| {
                if let Some(t) = &mut mat.base_color_texture {
                    t.image = images[t.image];
                }
                match out.materials.iter().position(|o| *o == mat) {
                    Some(i) => i,
                    None => {
                        out.materials.push(mat);
                        out.materials.len() - 1
                    }
                }
            })
            .collect();
        for mut p in m.primitives {
            p.material = p.material.map(|i| materials[i]);
            out.primitives.push(p);
        }
    }
    out
}

/// The finest level of detail of a tileset as one scene-frame mesh (what `bev-render`
/// renders); its `extras` record the tileset and its frame.
pub fn load_finest(path: &Path, up: Option<UpAxis>, limits: &MeshLimits) -> Result<Mesh> {
    let ts = Tileset::open(path)?;
    let refs = ts.finest_contents();
    if refs.is_empty() {
        return Err(fmt(&ts.path, "the tileset has no mesh content"));
    }
    let meshes = refs
        .iter()
        .map(|&r| ts.load_content(r, up, limits))
        .collect::<Result<Vec<_>>>()?;
    let mut mesh = merge(meshes);
    if mesh.triangle_count() as u64 > limits.max_triangles {
        return Err(Error::Limit {
            path: ts.path.clone(),
            what: "triangles",
            value: mesh.triangle_count() as u64,
            limit: limits.max_triangles,
        });
    }
    mesh.extras = Some(json!({
        "deocclude_tileset": {
            "tiles": ts.tiles.len(),
            "contents_merged": refs.len(),
            "frame": ts.frame.to_json(),
        }
    }));
    Ok(mesh)
}

#[cfg(test)]
mod tests;
