//! 3D Tiles 1.1 implicit tiling (`implicitTiling` on a tile, or the 1.0 extension
//! `3DTILES_implicit_tiling`): the quadtree or octree below such a tile is expanded into
//! ordinary [`Tile`]s while the tileset is read, each tagged with its [`ImplicitCoord`],
//! so every stage sees one flat tile list. What is needed to write the tree back with the
//! same scheme (subtree levels, URI templates, subtree file format) is kept in
//! [`ImplicitRoot`]; the writer re-derives the availability bitstreams from what it wrote.
//!
//! Subtree files are the binary `.subtree` format (`subt` header, JSON, binary chunk) or a
//! JSON subtree; availability is a bitstream (LSB first, Morton order within a level) or a
//! constant. Bounding volumes (box or region) are split in halves per level along the
//! subdivided axes (a quadtree keeps a box's third axis and a region's heights), and the
//! geometric error halves per level.

use super::*;
use std::collections::BTreeMap;

/// How an implicit tile divides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    Quadtree,
    Octree,
}

impl Scheme {
    pub fn children(self) -> u64 {
        match self {
            Scheme::Quadtree => 4,
            Scheme::Octree => 8,
        }
    }

    /// Axes divided per level: 2 for a quadtree, 3 for an octree.
    pub fn dims(self) -> usize {
        match self {
            Scheme::Quadtree => 2,
            Scheme::Octree => 3,
        }
    }
}

/// A tile that roots an implicit tree, with what writing it back needs.
#[derive(Debug, Clone)]
pub struct ImplicitRoot {
    /// Index of the tile (level 0) in [`Tileset::tiles`].
    pub tile: usize,
    pub scheme: Scheme,
    pub subtree_levels: u32,
    pub available_levels: u32,
    /// Subtree URI template, relative to the JSON file of the tile.
    pub subtree_uri: String,
    /// Content URI templates (`content`, or each of `contents`) and their JSON pointers.
    pub content_uris: Vec<(String, String)>,
    /// The subtree files read were binary (`subt`), else JSON.
    pub binary_subtrees: bool,
    /// Some subtree carried metadata (property tables), which is not written back.
    pub metadata: bool,
    /// Subtree files read.
    pub subtrees: usize,
    /// The level-0 volume the tree is subdivided from (the tile's JSON `boundingVolume`;
    /// the tile's own volume may come from metadata).
    pub volume: Volume,
}

/// Where an implicit tile sits in its tree.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImplicitCoord {
    /// Index into [`Tileset::implicit`].
    pub root: usize,
    pub level: u32,
    pub x: u64,
    pub y: u64,
    pub z: u64,
}

/// The `implicitTiling` object of a tile, or its 1.0 extension, checked.
pub(super) struct Info {
    pub scheme: Scheme,
    pub subtree_levels: u32,
    pub available_levels: u32,
    pub subtree_uri: String,
}

/// Most levels an implicit tree may have (coordinates stay far inside `u64`).
const MAX_LEVELS: u64 = 48;
/// Most availability bits a subtree may hold when written (1 GiB of bitstream).
const MAX_BITS: u128 = 1 << 33;

pub(super) fn info(tile: &Value, path: &Path, ptr: &str) -> Result<Option<Info>> {
    let (v, extension) = match (
        tile.get("implicitTiling"),
        tile.pointer("/extensions/3DTILES_implicit_tiling"),
    ) {
        (Some(v), _) => (v, false),
        (None, Some(v)) => (v, true),
        (None, None) => return Ok(None),
    };
    let bad = |m: String| fmt(path, format!("{ptr}: implicit tiling: {m}"));
    let scheme = match v.get("subdivisionScheme") {
        Some(Value::String(s)) if s == "QUADTREE" => Scheme::Quadtree,
        Some(Value::String(s)) if s == "OCTREE" => Scheme::Octree,
        s => {
            let s = s.map_or_else(|| "missing".to_string(), |s| s.to_string());
            return Err(bad(format!(
                "subdivisionScheme {s} is neither QUADTREE nor OCTREE"
            )));
        }
    };
    let int = |k: &str| v.get(k).and_then(|x| x.as_u64());
    // Bit counts of a subtree (8^levels for an octree) must fit 128 bits.
    let max_subtree = if scheme == Scheme::Octree {
        40
    } else {
        MAX_LEVELS
    };
    let subtree_levels = int("subtreeLevels")
        .filter(|&l| (1..=max_subtree).contains(&l))
        .ok_or_else(|| {
            bad(format!(
                "subtreeLevels must be an integer 1 to {max_subtree}"
            ))
        })?;
    // 1.1 counts levels; the 1.0 extension named the deepest one.
    let available = if extension {
        int("maximumLevel").map(|m| m + 1)
    } else {
        int("availableLevels")
    };
    let available_levels = available
        .filter(|&l| (1..=MAX_LEVELS).contains(&l))
        .ok_or_else(|| {
            bad(format!(
                "{} must be an integer, at most {MAX_LEVELS} levels",
                if extension {
                    "maximumLevel"
                } else {
                    "availableLevels"
                }
            ))
        })?;
    let subtree_uri = v
        .pointer("/subtrees/uri")
        .or_else(|| v.pointer("/subtrees/url"))
        .and_then(|u| u.as_str())
        .ok_or_else(|| bad("subtrees.uri missing".into()))?
        .to_string();
    if tile.get("children").is_some() {
        return Err(bad(
            "a tile with implicit tiling may not have children".into()
        ));
    }
    Ok(Some(Info {
        scheme,
        subtree_levels: subtree_levels as u32,
        available_levels: available_levels as u32,
        subtree_uri,
    }))
}

/// A template URI with `{level}`, `{x}`, `{y}`, `{z}` filled in.
pub fn expand(template: &str, c: &ImplicitCoord) -> String {
    template
        .replace("{level}", &c.level.to_string())
        .replace("{x}", &c.x.to_string())
        .replace("{y}", &c.y.to_string())
        .replace("{z}", &c.z.to_string())
}

/// Index of `(x, y, z)` in Morton (Z) order: bit `i` of x, y, z lands at `d·i`, `d·i + 1`,
/// `d·i + 2`.
pub fn morton(scheme: Scheme, x: u64, y: u64, z: u64) -> u128 {
    let d = scheme.dims();
    let mut out = 0u128;
    // Subtree levels are capped (`info`) so that local coordinates fit 128 bits.
    for i in 0..128 / d {
        out |= (((x >> i) & 1) as u128) << (d * i);
        out |= (((y >> i) & 1) as u128) << (d * i + 1);
        if d == 3 {
            out |= (((z >> i) & 1) as u128) << (d * i + 2);
        }
    }
    out
}

/// Tiles above level `l` of a subtree (where level `l` starts in its bitstream).
pub fn level_offset(scheme: Scheme, l: u32) -> u128 {
    let n = scheme.children() as u128;
    (n.pow(l) - 1) / (n - 1)
}

/// The volume of tile `c` of an implicit tree whose level-0 volume is `root`.
pub fn subdivide(root: &Volume, scheme: Scheme, c: &ImplicitCoord) -> Volume {
    let n = (1u64 << c.level) as f64;
    let at = [c.x, c.y, c.z];
    match *root {
        Volume::Box(b) => {
            let mut out = b;
            for (i, &k) in at.iter().enumerate().take(scheme.dims()) {
                // Cell k of n along axis i spans [-1 + 2k/n, -1 + 2(k+1)/n] half-axes.
                let mid = -1.0 + (2.0 * k as f64 + 1.0) / n;
                for j in 0..3 {
                    out[j] += b[3 + 3 * i + j] * mid;
                    out[3 + 3 * i + j] = b[3 + 3 * i + j] / n;
                }
            }
            Volume::Box(out)
        }
        Volume::Region(r) => {
            let width = lon_width(&r);
            let cell = |lo: f64, span: f64, k: u64| {
                (lo + span * k as f64 / n, lo + span * (k + 1) as f64 / n)
            };
            let (w, e) = cell(r[0], width, c.x);
            let (s, nn) = cell(r[1], r[3] - r[1], c.y);
            let (h0, h1) = if scheme == Scheme::Octree {
                cell(r[4], r[5] - r[4], c.z)
            } else {
                (r[4], r[5])
            };
            Volume::Region([wrap_lon(w), s, wrap_lon(e), nn, h0, h1])
        }
        Volume::Sphere(s) => Volume::Sphere(s),
    }
}

/// A region's longitude span, across the antimeridian when east < west.
fn lon_width(r: &[f64; 6]) -> f64 {
    let w = r[2] - r[0];
    if w < 0.0 {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

fn wrap_lon(l: f64) -> f64 {
    if l > std::f64::consts::PI + 1e-12 {
        l - std::f64::consts::TAU
    } else {
        l
    }
}

/// One availability: a constant or a bitstream.
#[derive(Debug, Clone, PartialEq)]
pub enum Bits {
    Constant(bool),
    Stream(Vec<u8>),
}

impl Bits {
    pub fn get(&self, i: u128) -> bool {
        match self {
            Bits::Constant(b) => *b,
            Bits::Stream(v) => {
                usize::try_from(i / 8)
                    .ok()
                    .and_then(|b| v.get(b))
                    .copied()
                    .unwrap_or(0)
                    >> (i % 8)
                    & 1
                    == 1
            }
        }
    }
}

/// What a subtree file says.
#[derive(Debug, Clone)]
pub struct Subtree {
    pub tiles: Bits,
    /// One per content of the implicit tile.
    pub contents: Vec<Bits>,
    pub children: Bits,
    /// Binary (`subt`) rather than JSON.
    pub binary: bool,
    /// Property tables or tile / content / subtree metadata are present (other than the
    /// tile volumes below).
    pub metadata: bool,
    /// Tile volumes given by metadata (`TILE_BOUNDING_BOX`: 12 numbers per available
    /// tile, `TILE_BOUNDING_REGION`: 6), in the order of the available tiles.
    pub volumes: Option<(usize, Vec<f64>)>,
    /// Available tiles before each byte of the tile bitstream (for [`Subtree::rank`]).
    ranks: Vec<u64>,
    /// The file (for errors found later).
    pub path: PathBuf,
}

impl Subtree {
    /// How many tiles before `bit` are available: the tile's row in the property table.
    pub fn rank(&self, bit: u128) -> u128 {
        match &self.tiles {
            Bits::Constant(true) => bit,
            Bits::Constant(false) => 0,
            Bits::Stream(v) => {
                let byte = (bit / 8) as usize;
                let before = self.ranks.get(byte).copied().unwrap_or(0) as u128;
                let mask = (1u16 << (bit % 8)) - 1;
                before + (v.get(byte).copied().unwrap_or(0) as u16 & mask).count_ones() as u128
            }
        }
    }

    /// The metadata volume of the tile at `bit`, if the subtree gives one.
    pub fn volume(&self, bit: u128) -> Result<Option<Volume>> {
        let path = &self.path;
        let Some((n, vals)) = &self.volumes else {
            return Ok(None);
        };
        let r = self.rank(bit) as usize;
        let v = vals.get(r * n..(r + 1) * n).ok_or_else(|| {
            fmt(
                path,
                format!(
                    "subtree tile metadata: {} tile volumes, tile {} has none",
                    vals.len() / n,
                    r
                ),
            )
        })?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(fmt(
                path,
                format!("subtree tile metadata: tile {r}: non-finite volume"),
            ));
        }
        Ok(Some(if *n == 12 {
            Volume::Box(v.try_into().expect("12 numbers"))
        } else {
            Volume::Region(v.try_into().expect("6 numbers"))
        }))
    }
}

/// The schema classes (one property each, so that readers find no other) the writer
/// stores tile volumes in, when a tile's content outgrows the cell its subdivision gives
/// it.
pub const VOLUME_CLASS: &str = "deocclude_tile_box";
const VOLUME_CLASS_REGION: &str = "deocclude_tile_region";
const VOLUME_BOX: &str = "boundingBox";
const VOLUME_REGION: &str = "boundingRegion";

/// `(class, property, numbers)` of every schema property with the semantic
/// `TILE_BOUNDING_BOX` (12 FLOAT64) or `TILE_BOUNDING_REGION` (6 FLOAT64).
pub fn volume_properties(tileset: &Value) -> Vec<(String, String, usize)> {
    let mut out = vec![];
    let classes = tileset
        .pointer("/schema/classes")
        .and_then(|c| c.as_object());
    for (cn, c) in classes.into_iter().flatten() {
        let props = c.get("properties").and_then(|p| p.as_object());
        for (pn, p) in props.into_iter().flatten() {
            let n = match p.get("semantic").and_then(|s| s.as_str()) {
                Some("TILE_BOUNDING_BOX") => 12,
                Some("TILE_BOUNDING_REGION") => 6,
                _ => continue,
            };
            let ok = p.get("componentType").and_then(|t| t.as_str()) == Some("FLOAT64")
                && p.get("array").and_then(|a| a.as_bool()) == Some(true)
                && p.get("count").and_then(|c| c.as_u64()) == Some(n as u64);
            if ok {
                out.push((cn.clone(), pn.clone(), n));
            }
        }
    }
    out
}

/// Adds the writer's volume class to a tileset JSON's schema; false when the schema is
/// external (`schemaUri`), which is not edited.
pub fn add_volume_class(tileset: &mut Value) -> bool {
    let Some(o) = tileset.as_object_mut() else {
        return false;
    };
    if o.contains_key("schemaUri") {
        return false;
    }
    let schema = o
        .entry("schema")
        .or_insert_with(|| json!({ "id": "deocclude" }));
    let Some(so) = schema.as_object_mut() else {
        return false;
    };
    let classes = so.entry("classes").or_insert_with(|| json!({}));
    let Some(co) = classes.as_object_mut() else {
        return false;
    };
    let prop = |n: usize, sem: &str| {
        json!({ "type": "SCALAR", "componentType": "FLOAT64", "array": true, "count": n,
                "semantic": sem })
    };
    for (class, prop_name, n, sem) in [
        (VOLUME_CLASS, VOLUME_BOX, 12, "TILE_BOUNDING_BOX"),
        (
            VOLUME_CLASS_REGION,
            VOLUME_REGION,
            6,
            "TILE_BOUNDING_REGION",
        ),
    ] {
        co.insert(
            class.into(),
            json!({
                "description": "Tile volume grown to the content (deocclude): an implicit \
                                tile's own volume cannot grow",
                "properties": { prop_name: prop(n, sem) }
            }),
        );
    }
    true
}

/// Reads and checks a subtree file (binary or JSON) of a tree with `levels` subtree levels
/// and `ncontents` contents per tile; every error names the file.
pub fn read_subtree(
    path: &Path,
    scheme: Scheme,
    levels: u32,
    ncontents: usize,
    volume_props: &[(String, String, usize)],
) -> Result<Subtree> {
    let bytes = fsx::read_limited(path, MAX_JSON_BYTES, "file size")?;
    let (json_bytes, bin, binary) = if bytes.starts_with(b"subt") {
        if bytes.len() < 24 {
            return Err(fmt(
                path,
                format!(
                    "truncated subtree: {} bytes, the header alone is 24",
                    bytes.len()
                ),
            ));
        }
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
        let version = u32_at(4);
        if version != 1 {
            return Err(fmt(
                path,
                format!("subtree version {version}: only version 1 is read"),
            ));
        }
        let (jl, bl) = (u64_at(8), u64_at(16));
        let need = 24u128 + jl as u128 + bl as u128;
        if need > bytes.len() as u128 {
            return Err(fmt(
                path,
                format!(
                    "truncated subtree: its header says {need} bytes (JSON {jl}, binary {bl}), \
                     the file has {}",
                    bytes.len()
                ),
            ));
        }
        let (jl, bl) = (jl as usize, bl as usize);
        (
            bytes[24..24 + jl].to_vec(),
            Some(bytes[24 + jl..24 + jl + bl].to_vec()),
            true,
        )
    } else if bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
        (bytes, None, false)
    } else {
        let magic: String = bytes
            .iter()
            .take(4)
            .map(|&b| if b.is_ascii_graphic() { b as char } else { '.' })
            .collect();
        return Err(fmt(
            path,
            format!("not a subtree: magic {magic:?} (expected \"subt\" or a JSON subtree)"),
        ));
    };
    let trimmed: &[u8] = {
        let end = json_bytes
            .iter()
            .rposition(|&b| b != 0 && b != b' ')
            .map_or(0, |i| i + 1);
        &json_bytes[..end]
    };
    let j: Value = serde_json::from_slice(trimmed)
        .map_err(|e| fmt(path, format!("subtree: bad JSON: {e}")))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    // Buffers are loaded when a bufferView uses them.
    let mut buffers: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    let mut view = |idx: &Value, what: &str| -> Result<Vec<u8>> {
        let bad = |m: String| fmt(path, format!("subtree {what}: {m}"));
        let i = idx
            .as_u64()
            .ok_or_else(|| bad(format!("bitstream {idx} is not an index")))?;
        let v = j
            .pointer(&format!("/bufferViews/{i}"))
            .ok_or_else(|| bad(format!("bufferView {i} does not exist")))?;
        let b = v.get("buffer").and_then(|b| b.as_u64()).unwrap_or(u64::MAX);
        let off = v.get("byteOffset").and_then(|o| o.as_u64()).unwrap_or(0);
        let len = v
            .get("byteLength")
            .and_then(|o| o.as_u64())
            .ok_or_else(|| bad(format!("bufferView {i} has no byteLength")))?;
        if let std::collections::btree_map::Entry::Vacant(e) = buffers.entry(b) {
            let bj = j
                .pointer(&format!("/buffers/{b}"))
                .ok_or_else(|| bad(format!("bufferView {i}: buffer {b} does not exist")))?;
            let data = match bj.get("uri").and_then(|u| u.as_str()) {
                None => bin.clone().ok_or_else(|| {
                    bad(format!(
                        "buffer {b} has no uri and the file has no binary chunk"
                    ))
                })?,
                Some(u) if u.contains("://") || u.starts_with("data:") => {
                    return Err(bad(format!(
                        "buffer {b} uri {u:?}: only relative file URIs are supported"
                    )));
                }
                Some(u) => {
                    let p = fsx::safe_join(dir, u, path)?;
                    fsx::read_limited(&p, MAX_JSON_BYTES, "file size")?
                }
            };
            let declared = bj.get("byteLength").and_then(|l| l.as_u64()).unwrap_or(0);
            if (data.len() as u64) < declared {
                return Err(bad(format!(
                    "buffer {b} holds {} bytes, its byteLength says {declared}",
                    data.len()
                )));
            }
            e.insert(data);
        }
        let data = &buffers[&b];
        let end = off
            .checked_add(len)
            .filter(|&e| e <= data.len() as u64)
            .ok_or_else(|| {
                bad(format!(
                    "bufferView {i} (bytes {off}..{}) lies outside buffer {b} ({} bytes)",
                    off.saturating_add(len),
                    data.len()
                ))
            })?;
        Ok(data[off as usize..end as usize].to_vec())
    };
    let n = scheme.children() as u128;
    let tile_bits = level_offset(scheme, levels);
    let child_bits = n.pow(levels);
    let mut avail = |v: Option<&Value>, what: &str, count: u128| -> Result<Bits> {
        let v = v
            .and_then(|v| v.as_object())
            .ok_or_else(|| fmt(path, format!("subtree: {what} missing or not an object")))?;
        if let Some(c) = v.get("constant") {
            return match c.as_u64() {
                Some(0) => Ok(Bits::Constant(false)),
                Some(1) => Ok(Bits::Constant(true)),
                _ => Err(fmt(
                    path,
                    format!("subtree {what}: constant {c} is neither 0 nor 1"),
                )),
            };
        }
        // 1.0 drafts named the bitstream `bufferView`.
        let idx = v
            .get("bitstream")
            .or_else(|| v.get("bufferView"))
            .ok_or_else(|| {
                fmt(
                    path,
                    format!("subtree {what}: neither bitstream nor constant"),
                )
            })?;
        let bytes = view(idx, what)?;
        let need = count.div_ceil(8);
        if (bytes.len() as u128) < need {
            return Err(fmt(
                path,
                format!(
                    "subtree {what}: bitstream of {} bytes is too short for {count} bits \
                     (needs {need})",
                    bytes.len()
                ),
            ));
        }
        Ok(Bits::Stream(bytes))
    };
    let tiles = avail(j.get("tileAvailability"), "tileAvailability", tile_bits)?;
    let content_json: Vec<&Value> = match j.get("contentAvailability") {
        None => vec![],
        Some(Value::Array(a)) => a.iter().collect(),
        Some(o) => vec![o],
    };
    if content_json.len() != ncontents && !(content_json.is_empty() && ncontents == 0) {
        return Err(fmt(
            path,
            format!(
                "subtree: contentAvailability has {} entries, the implicit tile has {ncontents} \
                 contents",
                content_json.len()
            ),
        ));
    }
    let contents = content_json
        .into_iter()
        .enumerate()
        .map(|(i, c)| avail(Some(c), &format!("contentAvailability[{i}]"), tile_bits))
        .collect::<Result<Vec<_>>>()?;
    let children = avail(
        j.get("childSubtreeAvailability"),
        "childSubtreeAvailability",
        child_bits,
    )?;
    // Tile volumes from metadata: the tile property table's property with a bounding
    // volume semantic.
    let mut volumes = None;
    let mut known_tables = 0;
    if let Some(ti) = j.get("tileMetadata").and_then(|t| t.as_u64()) {
        let table = j.pointer(&format!("/propertyTables/{ti}")).ok_or_else(|| {
            fmt(
                path,
                format!("subtree: tileMetadata {ti}: no such property table"),
            )
        })?;
        let class = table.get("class").and_then(|c| c.as_str()).unwrap_or("");
        let count = table.get("count").and_then(|c| c.as_u64()).unwrap_or(0);
        let props = table.get("properties").and_then(|p| p.as_object());
        for (c, p, n) in volume_props {
            let Some(values) = props
                .and_then(|ps| ps.get(p))
                .filter(|_| c == class)
                .and_then(|v| v.get("values"))
            else {
                continue;
            };
            let bytes = view(values, "tile metadata")?;
            let need = count as u128 * *n as u128 * 8;
            if (bytes.len() as u128) < need {
                return Err(fmt(
                    path,
                    format!(
                        "subtree tile metadata: {p} holds {} bytes, {count} tiles need {need}",
                        bytes.len()
                    ),
                ));
            }
            let vals: Vec<f64> = bytes[..need as usize]
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect();
            volumes = Some((*n, vals));
            if props.is_some_and(|ps| ps.len() == 1) {
                known_tables = 1;
            }
            break;
        }
    }
    let tables = j
        .get("propertyTables")
        .and_then(|t| t.as_array())
        .map_or(0, |a| a.len());
    let metadata = tables > known_tables
        || ["contentMetadata", "subtreeMetadata"]
            .iter()
            .any(|k| j.get(*k).is_some());
    let ranks = match &tiles {
        Bits::Stream(v) if volumes.is_some() => {
            let mut acc = 0u64;
            v.iter()
                .map(|b| {
                    let r = acc;
                    acc += b.count_ones() as u64;
                    r
                })
                .collect()
        }
        _ => vec![],
    };
    Ok(Subtree {
        tiles,
        contents,
        children,
        binary,
        metadata,
        volumes,
        ranks,
        path: path.to_path_buf(),
    })
}

/// Availability bits being collected for one subtree (set bits only).
#[derive(Debug, Clone, Default)]
pub struct SubtreeBits {
    pub tiles: std::collections::BTreeSet<u128>,
    pub contents: Vec<std::collections::BTreeSet<u128>>,
    pub children: std::collections::BTreeSet<u128>,
    /// Metadata volumes by tile bit (all of the subtree's tiles, or none).
    pub volumes: BTreeMap<u128, Volume>,
}

/// The bytes of a subtree file: binary (`subt`, bitstreams in the binary chunk) or JSON
/// (bitstreams in the buffer `bin_uri`, returned second). All-0 and all-1 availabilities
/// are written as constants.
pub fn subtree_bytes(
    s: &SubtreeBits,
    scheme: Scheme,
    levels: u32,
    binary: bool,
    bin_uri: &str,
    ctx: &Path,
) -> Result<(Vec<u8>, Option<Vec<u8>>)> {
    let tile_bits = level_offset(scheme, levels);
    let child_bits = (scheme.children() as u128).pow(levels);
    if tile_bits.max(child_bits) > MAX_BITS {
        return Err(Error::invalid(format!(
            "{}: a subtree of {levels} levels has {} availability bits, more than {MAX_BITS} \
             are not written",
            ctx.display(),
            tile_bits.max(child_bits)
        )));
    }
    let mut buf: Vec<u8> = vec![];
    let mut views: Vec<Value> = vec![];
    let mut avail = |set: &std::collections::BTreeSet<u128>, count: u128| -> Value {
        let n = set.len() as u128;
        if n == 0 {
            return json!({ "constant": 0, "availableCount": 0 });
        }
        if n == count {
            return json!({ "constant": 1, "availableCount": n as u64 });
        }
        let mut bytes = vec![0u8; count.div_ceil(8) as usize];
        for &i in set {
            bytes[(i / 8) as usize] |= 1 << (i % 8);
        }
        while !buf.len().is_multiple_of(8) {
            buf.push(0);
        }
        views.push(json!({ "buffer": 0, "byteOffset": buf.len(), "byteLength": bytes.len() }));
        buf.extend_from_slice(&bytes);
        json!({ "bitstream": views.len() - 1, "availableCount": n as u64 })
    };
    let tiles = avail(&s.tiles, tile_bits);
    let contents: Vec<Value> = s.contents.iter().map(|c| avail(c, tile_bits)).collect();
    let children = avail(&s.children, child_bits);
    let table = if s.volumes.is_empty() {
        None
    } else {
        let mut bytes = vec![];
        let (mut class, mut name) = (VOLUME_CLASS, VOLUME_BOX);
        for bit in &s.tiles {
            let v: Vec<f64> = match s.volumes.get(bit) {
                Some(Volume::Box(b)) => b.to_vec(),
                Some(Volume::Region(r)) => {
                    (class, name) = (VOLUME_CLASS_REGION, VOLUME_REGION);
                    r.to_vec()
                }
                _ => {
                    return Err(Error::invalid(format!(
                        "{}: a tile of the subtree has no volume to write",
                        ctx.display()
                    )));
                }
            };
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
        }
        while !buf.len().is_multiple_of(8) {
            buf.push(0);
        }
        views.push(json!({ "buffer": 0, "byteOffset": buf.len(), "byteLength": bytes.len() }));
        buf.extend_from_slice(&bytes);
        Some(json!([{
            "class": class,
            "count": s.tiles.len(),
            "properties": { name: { "values": views.len() - 1 } },
        }]))
    };
    while !buf.len().is_multiple_of(8) {
        buf.push(0);
    }
    let mut j = serde_json::Map::new();
    if !buf.is_empty() {
        let b = if binary {
            json!({ "byteLength": buf.len() })
        } else {
            json!({ "uri": bin_uri, "byteLength": buf.len() })
        };
        j.insert("buffers".into(), json!([b]));
        j.insert("bufferViews".into(), Value::Array(views));
    }
    j.insert("tileAvailability".into(), tiles);
    if !contents.is_empty() {
        j.insert("contentAvailability".into(), Value::Array(contents));
    }
    j.insert("childSubtreeAvailability".into(), children);
    if let Some(t) = table {
        j.insert("propertyTables".into(), t);
        j.insert("tileMetadata".into(), json!(0));
    }
    let mut js = serde_json::to_vec(&Value::Object(j)).map_err(|e| Error::format(ctx, e))?;
    if !binary {
        return Ok((js, (!buf.is_empty()).then_some(buf)));
    }
    while !js.len().is_multiple_of(8) {
        js.push(b' ');
    }
    let mut out = Vec::with_capacity(24 + js.len() + buf.len());
    out.extend_from_slice(b"subt");
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&(js.len() as u64).to_le_bytes());
    out.extend_from_slice(&(buf.len() as u64).to_le_bytes());
    out.extend_from_slice(&js);
    out.extend_from_slice(&buf);
    Ok((out, None))
}

/// Collects the availability of every subtree of implicit tree `k` from the tiles and the
/// available contents (`content(t, i)`: content template `i` of tile `t` is there), keyed
/// by the subtree root `(level, x, y, z)`.
pub fn collect_subtrees(
    ts: &Tileset,
    k: usize,
    content: impl Fn(usize, usize) -> bool,
    volume: impl Fn(usize) -> Option<Volume>,
) -> BTreeMap<(u32, u64, u64, u64), SubtreeBits> {
    let root = &ts.implicit[k];
    let (scheme, sl) = (root.scheme, root.subtree_levels);
    let nc = root.content_uris.len();
    let mut subs: BTreeMap<(u32, u64, u64, u64), SubtreeBits> = BTreeMap::new();
    for (t, tile) in ts.tiles.iter().enumerate() {
        let Some(c) = tile.implicit.filter(|c| c.root == k) else {
            continue;
        };
        let l = c.level % sl;
        let key = (c.level - l, c.x >> l, c.y >> l, c.z >> l);
        let s = subs.entry(key).or_insert_with(|| SubtreeBits {
            contents: vec![Default::default(); nc],
            ..Default::default()
        });
        let bit = level_offset(scheme, l)
            + morton(
                scheme,
                c.x - (key.1 << l),
                c.y - (key.2 << l),
                c.z - (key.3 << l),
            );
        s.tiles.insert(bit);
        if let Some(v) = volume(t) {
            s.volumes.insert(bit, v);
        }
        for i in 0..nc {
            if content(t, i) {
                s.contents[i].insert(bit);
            }
        }
    }
    let keys: Vec<_> = subs.keys().copied().collect();
    for key in keys {
        if key.0 == 0 {
            continue;
        }
        let p = (key.0 - sl, key.1 >> sl, key.2 >> sl, key.3 >> sl);
        let bit = morton(
            scheme,
            key.1 - (p.1 << sl),
            key.2 - (p.2 << sl),
            key.3 - (p.3 << sl),
        );
        if let Some(ps) = subs.get_mut(&p) {
            ps.children.insert(bit);
        }
    }
    subs
}

/// Extent bookkeeping for writing: where each content landed in the parameters of its
/// tree's root volume (box: half-axis units in [-1, 1]; region: longitude and latitude in
/// radians, height in metres).
pub type Extent = [[f64; 2]; 3];

/// `p` (root tile frame) in the parameters of implicit root volume `root`.
pub(super) fn param(ts: &Tileset, root: &Volume, local: &DMat4, p: DVec3) -> [f64; 3] {
    match root {
        Volume::Box(b) => {
            let q = local.inverse().transform_point3(p) - DVec3::new(b[0], b[1], b[2]);
            let mut out = [0.0; 3];
            for (i, o) in out.iter_mut().enumerate() {
                let a = DVec3::new(b[3 + 3 * i], b[4 + 3 * i], b[5 + 3 * i]);
                let l2 = a.length_squared();
                *o = if l2 > 0.0 { q.dot(a) / l2 } else { 0.0 };
            }
            out
        }
        Volume::Region(r) => {
            let (lat, mut lon, h) = ecef_to_geodetic(ts.root_transform.transform_point3(p));
            if lon < r[0] - 1e-9 && r[2] < r[0] {
                lon += std::f64::consts::TAU;
            }
            [lon, lat, h]
        }
        Volume::Sphere(_) => [0.0; 3],
    }
}

/// The parameter ranges of cell `c` of the tree and metres per parameter unit.
pub(super) fn cell(root: &Volume, scheme: Scheme, c: &ImplicitCoord) -> (Extent, [f64; 3]) {
    let n = (1u64 << c.level) as f64;
    let at = [c.x, c.y, c.z];
    match root {
        Volume::Box(b) => {
            let mut e = [[-1.0, 1.0]; 3];
            let mut scale = [0.0; 3];
            for i in 0..3 {
                scale[i] = DVec3::new(b[3 + 3 * i], b[4 + 3 * i], b[5 + 3 * i]).length();
                if i < scheme.dims() {
                    e[i] = [
                        -1.0 + 2.0 * at[i] as f64 / n,
                        -1.0 + 2.0 * (at[i] + 1) as f64 / n,
                    ];
                }
            }
            (e, scale)
        }
        Volume::Region(r) => {
            let spans = [
                (r[0], lon_width(r)),
                (r[1], r[3] - r[1]),
                (r[4], r[5] - r[4]),
            ];
            let mut e = [[r[0], r[0] + lon_width(r)], [r[1], r[3]], [r[4], r[5]]];
            for (i, (lo, span)) in spans.iter().enumerate().take(scheme.dims()) {
                e[i] = [
                    lo + span * at[i] as f64 / n,
                    lo + span * (at[i] + 1) as f64 / n,
                ];
            }
            const R: f64 = 6_378_137.0;
            let mid_lat = (r[1] + r[3]) / 2.0;
            (e, [R * mid_lat.cos(), R, 1.0])
        }
        Volume::Sphere(_) => ([[0.0; 2]; 3], [0.0; 3]),
    }
}

/// The root volume grown along the axes the scheme does not divide (a quadtree's box
/// third axis, a region's heights) to hold `ext` (the union of every content's extent),
/// with 1 mm of slack.
pub(super) fn grow_root(root: &Volume, scheme: Scheme, ext: &Extent) -> Volume {
    if scheme == Scheme::Octree || ext[2][0] > ext[2][1] {
        return *root;
    }
    match *root {
        Volume::Box(b) => {
            let a = DVec3::new(b[9], b[10], b[11]);
            let len = a.length();
            if len == 0.0 {
                return *root;
            }
            let slack = 1e-3 / len;
            let (lo, hi) = ((ext[2][0] - slack).min(-1.0), (ext[2][1] + slack).max(1.0));
            if lo == -1.0 && hi == 1.0 {
                return *root;
            }
            let mut out = b;
            let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
            for j in 0..3 {
                out[j] += b[9 + j] * mid;
                out[9 + j] = b[9 + j] * half;
            }
            Volume::Box(out)
        }
        Volume::Region(r) => {
            let mut out = r;
            if ext[2][0] < r[4] {
                out[4] = ext[2][0] - 1e-3;
            }
            if ext[2][1] > r[5] {
                out[5] = ext[2][1] + 1e-3;
            }
            Volume::Region(out)
        }
        Volume::Sphere(_) => *root,
    }
}

/// How far (m) extent `e` reaches outside cell `c` along the divided axes.
pub(super) fn outside(root: &Volume, scheme: Scheme, c: &ImplicitCoord, e: &Extent) -> f64 {
    let (cell, scale) = cell(root, scheme, c);
    (0..scheme.dims())
        .map(|i| {
            let over = (cell[i][0] - e[i][0]).max(e[i][1] - cell[i][1]).max(0.0);
            over * scale[i]
        })
        .fold(0.0, f64::max)
}

/// Tile `c`'s volume `v` (its subdivided one) with the divided axes spanning `ranges`
/// (root volume `root`'s parameters, as [`cell`] gives them) instead of its cell.
pub(super) fn with_ranges(
    v: &Volume,
    root: &Volume,
    scheme: Scheme,
    c: &ImplicitCoord,
    ranges: &Extent,
) -> Volume {
    let (cellr, _) = cell(root, scheme, c);
    match (*v, root) {
        (Volume::Box(mut b), Volume::Box(r)) => {
            for i in 0..scheme.dims() {
                let shift = (ranges[i][0] + ranges[i][1] - cellr[i][0] - cellr[i][1]) / 2.0;
                let half = (ranges[i][1] - ranges[i][0]) / 2.0;
                for j in 0..3 {
                    b[j] += r[3 + 3 * i + j] * shift;
                    b[3 + 3 * i + j] = r[3 + 3 * i + j] * half;
                }
            }
            Volume::Box(b)
        }
        (Volume::Region(mut g), Volume::Region(_)) => {
            g[0] = wrap_lon(ranges[0][0]);
            g[2] = wrap_lon(ranges[0][1]);
            g[1] = ranges[1][0];
            g[3] = ranges[1][1];
            if scheme == Scheme::Octree {
                g[4] = ranges[2][0];
                g[5] = ranges[2][1];
            }
            Volume::Region(g)
        }
        _ => *v,
    }
}

/// [`cell`]'s ranges widened to hold `e` with 1 mm of slack, along the divided axes.
pub(super) fn widen(root: &Volume, scheme: Scheme, c: &ImplicitCoord, e: &Extent) -> Extent {
    let (mut r, scale) = cell(root, scheme, c);
    for i in 0..scheme.dims() {
        if e[i][0] > e[i][1] || scale[i] <= 0.0 {
            continue;
        }
        let slack = 1e-3 / scale[i];
        if e[i][0] < r[i][0] - 1e-3 / scale[i] {
            r[i][0] = e[i][0] - slack;
        }
        if e[i][1] > r[i][1] + 1e-3 / scale[i] {
            r[i][1] = e[i][1] + slack;
        }
    }
    r
}
