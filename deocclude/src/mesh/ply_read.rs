//! Stanford PLY reader (ASCII, binary little and big endian), for the meshes COLMAP and
//! OpenMVS write.
//!
//! - `vertex`: `x y z` (any numeric type; float and double in practice), optional
//!   `nx ny nz`, optional colors `red green blue [alpha]` (also `r g b a` and
//!   `diffuse_red …`), integer types scaled by their maximum (uchar / 255), float colors
//!   taken as 0–1. Colors are taken as sRGB display colors (what COLMAP and MeshLab
//!   store) and turned into linear `COLOR_0`; alpha stays linear. Optional per-vertex
//!   texture coordinates `u v` / `s t` / `texture_u texture_v`.
//! - `face`: the `vertex_indices` (or `vertex_index`) list; polygons are fan-triangulated.
//!   OpenMVS textured meshes carry a per-face `texcoord` list (2 floats per corner), an
//!   optional `texnumber`, and name their images in `comment TextureFile NAME` lines: the
//!   corners are then split into one vertex per (vertex, UV) pair, one primitive per
//!   texture. PLY texture coordinates have `v` up (as in OBJ and MeshLab): `v = 1 − v_ply`.
//!   A textured primitive drops the vertex colors (viewers of these files show the
//!   texture; glTF would multiply the two).
//! - Every other element and property is skipped (in binary by its declared type and list
//!   lengths). A file without faces (COLMAP's `fused.ply` point cloud) is an error that
//!   says to mesh it first.
//! - The default up axis is Z (photogrammetry tools write world coordinates); `--up y`
//!   reads a Y-up file. Origin rule as for OBJ: the scene-frame bounding box minimum
//!   floored to whole metres, z = 0, positions made relative to it in f64.
//!
//! Limits: the file size is capped by [`MeshLimits::max_buffer_bytes`]; element counts
//! are checked against the bytes that follow the header (each element needs at least
//! its fixed-size part) before anything is allocated, and the face count and the
//! triangle count against [`MeshLimits::max_triangles`]. A truncated body, wrong magic
//! or a header that promises more than the file holds is a one-line error.

use super::{Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, UpAxis, Wrap, to_scene};
use crate::error::{Error, Result};
use crate::fsx;
use std::collections::HashMap;
use std::path::Path;

/// Longest header searched for `end_header`.
const MAX_HEADER: usize = 1 << 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
    /// The value a color channel of this type has at full intensity.
    fn full_scale(self) -> f64 {
        match self {
            Scalar::I8 => 127.0,
            Scalar::U8 => 255.0,
            Scalar::I16 => 32767.0,
            Scalar::U16 => 65535.0,
            Scalar::I32 => 2147483647.0,
            Scalar::U32 => 4294967295.0,
            Scalar::F32 | Scalar::F64 => 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    /// (count type, item type)
    List(Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

impl Element {
    /// Bytes (binary) or characters (ASCII: a digit and a separator per value) every
    /// instance needs at least.
    fn min_size(&self, enc: Encoding) -> u64 {
        self.props
            .iter()
            .map(|p| match (enc, p.kind) {
                (Encoding::Ascii, _) => 2,
                (_, Kind::Scalar(s)) => s.size() as u64,
                (_, Kind::List(c, _)) => c.size() as u64,
            })
            .sum()
    }
    fn find(&self, names: &[&str]) -> Option<usize> {
        names
            .iter()
            .find_map(|n| self.props.iter().position(|p| p.name == *n))
    }
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    texture_files: Vec<String>,
    body: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let bad = |msg: String| Error::format(path, msg);
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")) {
        return Err(bad(
            "not a PLY file (it does not start with the line \"ply\")".into(),
        ));
    }
    let window = &bytes[..bytes.len().min(MAX_HEADER)];
    let mut end = None;
    let mut pos = 0;
    while pos < window.len() {
        let nl = window[pos..].iter().position(|&b| b == b'\n');
        let Some(nl) = nl else { break };
        let line = &window[pos..pos + nl];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.split(|b| b.is_ascii_whitespace()).next() == Some(b"end_header") {
            end = Some((pos, pos + nl + 1));
            break;
        }
        pos += nl + 1;
    }
    let Some((header_end, body)) = end else {
        return Err(bad(format!(
            "PLY header has no end_header line in its first {} bytes (truncated?)",
            window.len()
        )));
    };
    let text = std::str::from_utf8(&bytes[..header_end])
        .map_err(|_| bad("PLY header is not text".into()))?;
    let mut encoding = None;
    let mut elements: Vec<Element> = vec![];
    let mut texture_files = vec![];
    for (no, line) in text.lines().enumerate().skip(1) {
        let line = line.trim_end_matches('\r');
        let at = |msg: &str| bad(format!("PLY header line {}: {msg}: {line:?}", no + 1));
        let mut toks = line.split_ascii_whitespace();
        match toks.next() {
            None => {}
            Some("comment") => {
                let rest = line.trim_start()["comment".len()..].trim();
                if let Some(name) = rest.strip_prefix("TextureFile") {
                    let name = name.trim();
                    if name.is_empty() {
                        return Err(at("TextureFile without a file name"));
                    }
                    texture_files.push(name.replace('\\', "/"));
                }
            }
            Some("obj_info") => {}
            Some("format") => {
                let e = match toks.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLe,
                    Some("binary_big_endian") => Encoding::BinaryBe,
                    _ => return Err(at("unknown format")),
                };
                match toks.next() {
                    Some("1.0") | Some("1") => {}
                    _ => return Err(at("unsupported PLY version (expected 1.0)")),
                }
                encoding = Some(e);
            }
            Some("element") => {
                let (Some(name), Some(count), None) = (toks.next(), toks.next(), toks.next())
                else {
                    return Err(at("expected \"element NAME COUNT\""));
                };
                let count: u64 = count.parse().map_err(|_| at("bad element count"))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: vec![],
                });
            }
            Some("property") => {
                let Some(el) = elements.last_mut() else {
                    return Err(at("property before any element"));
                };
                let t: Vec<&str> = toks.collect();
                let ty = |s: &str| Scalar::parse(s).ok_or_else(|| at("unknown property type"));
                let (kind, name) = match t.as_slice() {
                    ["list", c, i, name] => {
                        let (c, i) = (ty(c)?, ty(i)?);
                        if c.is_float() {
                            return Err(at("a list length must have an integer type"));
                        }
                        (Kind::List(c, i), *name)
                    }
                    [s, name] if *s != "list" => (Kind::Scalar(ty(s)?), *name),
                    _ => return Err(at("expected \"property TYPE NAME\" or a list property")),
                };
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            Some(_) => return Err(at("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| bad("PLY header has no format line".into()))?;
    Ok(Header {
        encoding,
        elements,
        texture_files,
        body,
    })
}

/// The body, read value by value.
enum Body<'a> {
    Binary {
        data: &'a [u8],
        pos: usize,
        big: bool,
    },
    /// Whitespace-separated tokens (lines carry no meaning beyond separating).
    Ascii { data: &'a [u8], pos: usize },
}

impl Body<'_> {
    /// Bytes left.
    fn remaining(&self) -> u64 {
        match self {
            Body::Binary { data, pos, .. } | Body::Ascii { data, pos } => (data.len() - pos) as u64,
        }
    }

    /// One value as f64 (every PLY integer type fits exactly); `None` at the end.
    #[inline]
    fn value(&mut self, s: Scalar) -> std::result::Result<f64, &'static str> {
        match self {
            Body::Binary { data, pos, big } => {
                let n = s.size();
                let Some(b) = data.get(*pos..*pos + n) else {
                    return Err("the file ends early");
                };
                *pos += n;
                macro_rules! num {
                    ($t:ty) => {{
                        let a = b.try_into().unwrap();
                        (if *big {
                            <$t>::from_be_bytes(a)
                        } else {
                            <$t>::from_le_bytes(a)
                        }) as f64
                    }};
                }
                Ok(match s {
                    Scalar::I8 => b[0] as i8 as f64,
                    Scalar::U8 => b[0] as f64,
                    Scalar::I16 => num!(i16),
                    Scalar::U16 => num!(u16),
                    Scalar::I32 => num!(i32),
                    Scalar::U32 => num!(u32),
                    Scalar::F32 => num!(f32),
                    Scalar::F64 => num!(f64),
                })
            }
            Body::Ascii { data, pos } => {
                while *pos < data.len() && data[*pos].is_ascii_whitespace() {
                    *pos += 1;
                }
                let start = *pos;
                while *pos < data.len() && !data[*pos].is_ascii_whitespace() {
                    *pos += 1;
                }
                if start == *pos {
                    return Err("the file ends early");
                }
                let t =
                    std::str::from_utf8(&data[start..*pos]).map_err(|_| "a value is not text")?;
                if s == Scalar::F32 {
                    // The value the binary file would hold: the nearest float.
                    t.parse::<f32>()
                        .map(f64::from)
                        .map_err(|_| "a value is not a number")
                } else if s == Scalar::F64 {
                    t.parse::<f64>().map_err(|_| "a value is not a number")
                } else {
                    t.parse::<i64>()
                        .map(|v| v as f64)
                        .map_err(|_| "an integer value is not an integer")
                }
            }
        }
    }

    /// A list length.
    #[inline]
    fn count(&mut self, s: Scalar) -> std::result::Result<usize, &'static str> {
        let v = self.value(s)?;
        if v < 0.0 {
            return Err("a list length is negative");
        }
        if v > self.remaining() as f64 {
            return Err("a list is longer than the rest of the file");
        }
        Ok(v as usize)
    }

    fn skip(&mut self, kind: Kind) -> std::result::Result<(), &'static str> {
        match kind {
            Kind::Scalar(s) => {
                self.value(s)?;
            }
            Kind::List(c, i) => {
                let n = self.count(c)?;
                match self {
                    Body::Binary { data, pos, .. } => {
                        let len = n * i.size();
                        if data.len() - *pos < len {
                            return Err("the file ends early");
                        }
                        *pos += len;
                    }
                    Body::Ascii { .. } => {
                        for _ in 0..n {
                            self.value(i)?;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn srgb_to_linear(c: f64) -> f32 {
    let c = c.clamp(0.0, 1.0);
    (if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }) as f32
}

/// What the reader keeps of the vertex element.
#[derive(Default)]
struct Vertices {
    pos: Vec<[f64; 3]>,
    normals: Option<Vec<[f64; 3]>>,
    colors: Option<Vec<[f32; 4]>>,
    uv: Option<Vec<[f32; 2]>>,
}

/// What the reader keeps of the face element: corners of every polygon, flattened.
#[derive(Default)]
struct Faces {
    /// Corner vertex indices, polygon after polygon.
    corners: Vec<u32>,
    /// Start of each polygon in `corners` (plus a final end).
    starts: Vec<usize>,
    /// Per-corner texture coordinates (OpenMVS `texcoord`), flattened like `corners`.
    texcoords: Option<Vec<[f32; 2]>>,
    texnumber: Option<Vec<u32>>,
}

/// Reads a PLY file, resolving `TextureFile` images in its folder.
pub fn load(path: &Path, up: UpAxis, limits: &MeshLimits) -> Result<Mesh> {
    let bytes = fsx::read_limited(path, limits.max_buffer_bytes, "file size")?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let (verts, faces, texture_files) = read_body(&bytes, path, limits)?;
    // Everything the mesh is built from is decoded: the file's bytes can go.
    drop(bytes);
    let mesh = build(verts, faces, &texture_files, path, Some(dir), up, limits)?;
    mesh.validate(path)?;
    Ok(mesh)
}

/// Parses PLY bytes; `path` names the file in errors. Textures are read from `dir` (none
/// when `None`: a textured PLY then becomes an untextured mesh with `TEXCOORD_0`).
pub fn parse(
    bytes: &[u8],
    path: &Path,
    dir: Option<&Path>,
    up: UpAxis,
    limits: &MeshLimits,
) -> Result<Mesh> {
    let (verts, faces, texture_files) = read_body(bytes, path, limits)?;
    build(verts, faces, &texture_files, path, dir, up, limits)
}

/// The header's checks and the vertex and face elements, decoded and checked (indices in
/// range, some triangle), with the header's `TextureFile` names.
fn read_body(
    bytes: &[u8],
    path: &Path,
    limits: &MeshLimits,
) -> Result<(Vertices, Faces, Vec<String>)> {
    let h = parse_header(bytes, path)?;
    let bad = |msg: String| Error::format(path, msg);
    let rest = &bytes[h.body..];
    let mut body = match h.encoding {
        Encoding::Ascii => Body::Ascii { data: rest, pos: 0 },
        Encoding::BinaryLe | Encoding::BinaryBe => Body::Binary {
            data: rest,
            pos: 0,
            big: h.encoding == Encoding::BinaryBe,
        },
    };
    if !h.elements.iter().any(|e| e.name == "vertex") {
        return Err(bad("PLY has no vertex element".into()));
    }
    let faces_el = h.elements.iter().find(|e| e.name == "face");
    if faces_el.is_none_or(|e| e.count == 0) {
        return Err(bad(
            "PLY has no faces: a point cloud (such as COLMAP's fused.ply) must be meshed first \
             (e.g. colmap poisson_mesher or delaunay_mesher)"
                .into(),
        ));
    }
    if let Some(f) = faces_el
        && f.count > limits.max_triangles
    {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "face count",
            value: f.count,
            limit: limits.max_triangles,
        });
    }

    let mut verts = Vertices::default();
    let mut faces = Faces::default();
    let mut triangles: u64 = 0;
    for el in &h.elements {
        // Every instance needs at least its fixed-size part: a header that promises more
        // than the file holds fails here, before anything is allocated.
        let need = el.count.saturating_mul(el.min_size(h.encoding));
        // (ASCII: the last value needs no separator.)
        let have = body.remaining() + u64::from(h.encoding == Encoding::Ascii);
        if need > have {
            return Err(bad(format!(
                "the header declares {} {} elements (at least {need} bytes) but only {have} \
                 bytes follow: truncated file or a wrong count",
                el.count, el.name
            )));
        }
        let fail =
            |i: u64, why: &str| bad(format!("{} element {i} of {}: {why}", el.name, el.count));
        match el.name.as_str() {
            "vertex" => {
                if !verts.pos.is_empty() {
                    return Err(bad("PLY has two vertex elements".into()));
                }
                if el.count > u32::MAX as u64 {
                    return Err(Error::Limit {
                        path: path.to_path_buf(),
                        what: "vertex count",
                        value: el.count,
                        limit: u32::MAX as u64,
                    });
                }
                read_vertices(el, &mut body, &mut verts).map_err(|(i, w)| fail(i, w))?;
            }
            "face" => {
                triangles = read_faces(el, &mut body, &mut faces, limits)
                    .map_err(|e| e.into_error(el, path))?;
            }
            _ => {
                for i in 0..el.count {
                    for p in &el.props {
                        body.skip(p.kind).map_err(|w| fail(i, w))?;
                    }
                }
            }
        }
    }
    let nv = verts.pos.len();
    if let Some((k, &c)) = faces
        .corners
        .iter()
        .enumerate()
        .find(|&(_, &c)| c as usize >= nv)
    {
        let f = faces.starts.partition_point(|&s| s <= k) - 1;
        return Err(bad(format!(
            "face {f}: vertex index {c} out of range ({nv} vertices)"
        )));
    }
    if triangles == 0 {
        return Err(bad(
            "PLY faces make no triangle (all have fewer than 3 corners)".into(),
        ));
    }
    Ok((verts, faces, h.texture_files))
}

fn read_vertices(
    el: &Element,
    body: &mut Body<'_>,
    out: &mut Vertices,
) -> Result<(), (u64, &'static str)> {
    let scalar = |names: &[&str]| -> Option<(usize, Scalar)> {
        let i = el.find(names)?;
        match el.props[i].kind {
            Kind::Scalar(s) => Some((i, s)),
            Kind::List(..) => None,
        }
    };
    let (Some(x), Some(y), Some(z)) = (scalar(&["x"]), scalar(&["y"]), scalar(&["z"])) else {
        return Err((0, "the vertex element has no scalar x, y and z properties"));
    };
    let normal = match (scalar(&["nx"]), scalar(&["ny"]), scalar(&["nz"])) {
        (Some(a), Some(b), Some(c)) => Some([a.0, b.0, c.0]),
        _ => None,
    };
    let rgb = match (
        scalar(&["red", "r", "diffuse_red"]),
        scalar(&["green", "g", "diffuse_green"]),
        scalar(&["blue", "b", "diffuse_blue"]),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let alpha = scalar(&["alpha", "a", "diffuse_alpha"]);
    let uv = match (
        scalar(&["u", "s", "texture_u"]),
        scalar(&["v", "t", "texture_v"]),
    ) {
        (Some(a), Some(b)) => Some([a.0, b.0]),
        _ => None,
    };
    let n = el.count as usize;
    out.pos = Vec::with_capacity(n);
    if normal.is_some() {
        out.normals = Some(Vec::with_capacity(n));
    }
    if rgb.is_some() {
        out.colors = Some(Vec::with_capacity(n));
    }
    if uv.is_some() {
        out.uv = Some(Vec::with_capacity(n));
    }
    // Per-property slot: where the value goes.
    #[derive(Clone, Copy)]
    enum Slot {
        Skip,
        Pos(usize),
        Normal(usize),
        /// Channel, full-scale value, uchar (table lookup).
        Color(usize, f64, bool),
        Uv(usize),
    }
    // uchar sRGB → linear by table: one `powf` per vertex channel would dominate.
    let lut: [f32; 256] = std::array::from_fn(|c| srgb_to_linear(c as f64 / 255.0));
    let mut slots = vec![Slot::Skip; el.props.len()];
    for (k, i) in [x.0, y.0, z.0].into_iter().enumerate() {
        slots[i] = Slot::Pos(k);
    }
    if let Some(ns) = normal {
        for (k, i) in ns.into_iter().enumerate() {
            slots[i] = Slot::Normal(k);
        }
    }
    if let Some(cs) = rgb {
        for (k, (i, s)) in cs.into_iter().enumerate() {
            slots[i] = Slot::Color(k, s.full_scale(), s == Scalar::U8);
        }
        if let Some((i, s)) = alpha {
            slots[i] = Slot::Color(3, s.full_scale(), false);
        }
    }
    if let Some(us) = uv {
        for (k, i) in us.into_iter().enumerate() {
            slots[i] = Slot::Uv(k);
        }
    }
    for i in 0..el.count {
        let mut p = [0.0f64; 3];
        let mut nrm = [0.0f64; 3];
        let mut col = [0.0f32, 0.0, 0.0, 1.0];
        let mut t = [0.0f64; 2];
        for (prop, slot) in el.props.iter().zip(&slots) {
            let v = match (*slot, prop.kind) {
                (Slot::Skip, kind) => {
                    body.skip(kind).map_err(|w| (i, w))?;
                    continue;
                }
                (_, Kind::Scalar(s)) => body.value(s).map_err(|w| (i, w))?,
                (_, Kind::List(..)) => unreachable!("slots are only given to scalars"),
            };
            match *slot {
                Slot::Pos(k) => p[k] = v,
                Slot::Normal(k) => nrm[k] = v,
                Slot::Color(k, _, true) => col[k] = lut[v.clamp(0.0, 255.0) as usize],
                Slot::Color(3, full, false) => col[3] = (v / full).clamp(0.0, 1.0) as f32,
                Slot::Color(k, full, false) => col[k] = srgb_to_linear(v / full),
                Slot::Uv(k) => t[k] = v,
                Slot::Skip => {}
            }
        }
        out.pos.push(p);
        if let Some(ns) = &mut out.normals {
            ns.push(nrm);
        }
        if let Some(cs) = &mut out.colors {
            cs.push(col);
        }
        if let Some(us) = &mut out.uv {
            us.push([t[0] as f32, (1.0 - t[1]) as f32]);
        }
    }
    Ok(())
}

enum FaceError {
    At(u64, &'static str),
    Limit(u64, u64),
    Structure(&'static str),
}

impl FaceError {
    fn into_error(self, el: &Element, path: &Path) -> Error {
        match self {
            FaceError::At(i, why) => Error::format(
                path,
                format!("{} element {i} of {}: {why}", el.name, el.count),
            ),
            FaceError::Limit(value, limit) => Error::Limit {
                path: path.to_path_buf(),
                what: "triangle count",
                value,
                limit,
            },
            FaceError::Structure(why) => Error::format(path, why),
        }
    }
}

/// Reads the face element; returns the number of triangles the fans make.
fn read_faces(
    el: &Element,
    body: &mut Body<'_>,
    out: &mut Faces,
    limits: &MeshLimits,
) -> Result<u64, FaceError> {
    let list = |names: &[&str]| -> Option<(usize, Scalar, Scalar)> {
        let i = el.find(names)?;
        match el.props[i].kind {
            Kind::List(c, t) => Some((i, c, t)),
            Kind::Scalar(_) => None,
        }
    };
    let Some((vi, _, vt)) = list(&["vertex_indices", "vertex_index"]) else {
        return Err(FaceError::Structure(
            "the face element has no vertex_indices list",
        ));
    };
    if vt.is_float() {
        return Err(FaceError::Structure(
            "vertex_indices must have an integer type",
        ));
    }
    let tc = list(&["texcoord"]).map(|t| t.0);
    let tn = el
        .find(&["texnumber"])
        .filter(|&i| matches!(el.props[i].kind, Kind::Scalar(_)));
    // Three corners per face at least: a generous first guess that the body can hold.
    let guess = (el.count as usize)
        .saturating_mul(3)
        .min(body.remaining() as usize);
    out.corners = Vec::with_capacity(guess);
    out.starts = Vec::with_capacity(el.count as usize + 1);
    if tc.is_some() {
        out.texcoords = Some(Vec::with_capacity(guess));
    }
    if tn.is_some() {
        out.texnumber = Some(Vec::with_capacity(el.count as usize));
    }
    let mut triangles: u64 = 0;
    for i in 0..el.count {
        let at = |w| FaceError::At(i, w);
        out.starts.push(out.corners.len());
        for (k, prop) in el.props.iter().enumerate() {
            if k == vi {
                let Kind::List(c, t) = prop.kind else {
                    unreachable!()
                };
                let n = body.count(c).map_err(at)?;
                for _ in 0..n {
                    let v = body.value(t).map_err(at)?;
                    if v < 0.0 || v > u32::MAX as f64 {
                        return Err(at("a vertex index is negative or too large"));
                    }
                    out.corners.push(v as u32);
                }
                triangles += n.saturating_sub(2) as u64;
                if triangles > limits.max_triangles {
                    return Err(FaceError::Limit(triangles, limits.max_triangles));
                }
            } else if Some(k) == tc {
                let Kind::List(c, t) = prop.kind else {
                    unreachable!()
                };
                let n = body.count(c).map_err(at)?;
                if n % 2 != 0 {
                    return Err(at("texcoord list has an odd length"));
                }
                let tcs = out.texcoords.as_mut().unwrap();
                for _ in 0..n / 2 {
                    let u = body.value(t).map_err(at)?;
                    let v = body.value(t).map_err(at)?;
                    tcs.push([u as f32, (1.0 - v) as f32]);
                }
            } else if Some(k) == tn {
                let Kind::Scalar(s) = prop.kind else {
                    unreachable!()
                };
                let v = body.value(s).map_err(at)?;
                if v < 0.0 || v.fract() != 0.0 || v > u32::MAX as f64 {
                    return Err(at("texnumber is not a non-negative integer"));
                }
                out.texnumber.as_mut().unwrap().push(v as u32);
            } else {
                body.skip(prop.kind).map_err(at)?;
            }
        }
        if let Some(tcs) = &out.texcoords
            && tcs.len() != out.corners.len()
        {
            return Err(at("texcoord list length differs from 2 × the corner count"));
        }
    }
    out.starts.push(out.corners.len());
    Ok(triangles)
}

fn build(
    verts: Vertices,
    mut faces: Faces,
    texture_files: &[String],
    path: &Path,
    dir: Option<&Path>,
    up: UpAxis,
    limits: &MeshLimits,
) -> Result<Mesh> {
    let bad = |msg: String| Error::format(path, msg);
    let Vertices {
        pos: mut scene,
        normals: vert_normals,
        colors: vert_colors,
        uv: vert_uv,
    } = verts;
    // Origin: the scene-frame bounding box minimum of all vertices, floored. The file's
    // f64 positions become scene-frame ones in place.
    for p in &mut scene {
        *p = to_scene(*p, up);
    }
    let mut lo = [f64::INFINITY; 2];
    for s in &scene {
        lo[0] = lo[0].min(s[0]);
        lo[1] = lo[1].min(s[1]);
    }
    let origin = if lo.iter().all(|v| v.is_finite()) {
        [lo[0].floor(), lo[1].floor(), 0.0]
    } else {
        [0.0; 3]
    };
    let rel = |s: [f64; 3]| {
        [
            (s[0] - origin[0]) as f32,
            (s[1] - origin[1]) as f32,
            (s[2] - origin[2]) as f32,
        ]
    };
    let normal = |n: [f64; 3]| {
        // PLY does not require unit normals, glTF (and our writer) does.
        let s = glam::DVec3::from(to_scene(n, up)).normalize_or_zero();
        [s.x as f32, s.y as f32, s.z as f32]
    };

    // Textures (only used when some texture coordinates exist).
    let has_uv = faces.texcoords.is_some() || vert_uv.is_some();
    let mut images = vec![];
    let mut materials = vec![];
    if has_uv && let Some(dir) = dir {
        for name in texture_files {
            let file = fsx::safe_join(dir, name, path)?;
            let bytes = fsx::read_referenced(&file, limits.max_buffer_bytes, path, "TextureFile")?;
            let img = crate::raster::decode_image(&bytes, &file)?;
            drop(bytes);
            images.push(Texture {
                name: Some(name.clone()),
                image: img.into_rgba8(),
            });
            materials.push(Material {
                name: Some(name.clone()),
                base_color_texture: Some(TextureRef {
                    image: images.len() - 1,
                    tex_coord: 0,
                    wrap_s: Wrap::Repeat,
                    wrap_t: Wrap::Repeat,
                }),
                ..Default::default()
            });
        }
    }
    let textured = !materials.is_empty();

    let primitives = match &faces.texcoords {
        None => {
            let c = &faces.corners;
            let fans = faces
                .starts
                .windows(2)
                .map(|w| (w[1] - w[0]).saturating_sub(2));
            let mut indices = Vec::with_capacity(fans.sum());
            for f in 0..faces.starts.len() - 1 {
                let (s, e) = (faces.starts[f], faces.starts[f + 1]);
                for k in s + 1..e.saturating_sub(1) {
                    indices.push([c[s], c[k], c[k + 1]]);
                }
            }
            // The polygons are triangles now.
            drop(std::mem::take(&mut faces.corners));
            drop(std::mem::take(&mut faces.starts));
            let positions = scene.iter().map(|&s| rel(s)).collect();
            drop(scene);
            // The per-vertex arrays are moved, not copied.
            vec![Primitive {
                positions,
                normals: vert_normals.map(|ns| ns.iter().map(|&n| normal(n)).collect()),
                uv0: vert_uv,
                uv1: None,
                colors: if textured { None } else { vert_colors },
                indices,
                material: textured.then_some(0),
            }]
        }
        Some(tcs) => {
            // One vertex per (vertex, UV) pair, one primitive per texture.
            let nfaces = faces.starts.len() - 1;
            let tex_of = |f: usize| faces.texnumber.as_ref().map_or(0, |t| t[f]);
            if textured
                && let Some(f) = (0..nfaces).find(|&f| tex_of(f) as usize >= materials.len())
            {
                return Err(bad(format!(
                    "face {f}: texnumber {} but the header names {} TextureFile(s)",
                    tex_of(f),
                    materials.len()
                )));
            }
            let groups = if textured { materials.len() } else { 1 };
            let mut prims = vec![];
            for g in 0..groups {
                let mut slot: HashMap<(u32, u32, u32), u32> = HashMap::new();
                let mut order: Vec<(u32, [f32; 2])> = vec![];
                let mut indices = vec![];
                for f in 0..nfaces {
                    if textured && tex_of(f) as usize != g {
                        continue;
                    }
                    let (s, e) = (faces.starts[f], faces.starts[f + 1]);
                    let mut idx = |k: usize| -> u32 {
                        let v = faces.corners[k];
                        let t = tcs[k];
                        *slot
                            .entry((v, t[0].to_bits(), t[1].to_bits()))
                            .or_insert_with(|| {
                                order.push((v, t));
                                order.len() as u32 - 1
                            })
                    };
                    for k in s + 1..e.saturating_sub(1) {
                        indices.push([idx(s), idx(k), idx(k + 1)]);
                    }
                }
                if indices.is_empty() {
                    continue;
                }
                prims.push(Primitive {
                    positions: order.iter().map(|&(v, _)| rel(scene[v as usize])).collect(),
                    normals: vert_normals
                        .as_ref()
                        .map(|ns| order.iter().map(|&(v, _)| normal(ns[v as usize])).collect()),
                    uv0: Some(order.iter().map(|&(_, t)| t).collect()),
                    uv1: None,
                    colors: if textured {
                        None
                    } else {
                        vert_colors
                            .as_ref()
                            .map(|cs| order.iter().map(|&(v, _)| cs[v as usize]).collect())
                    },
                    indices,
                    material: textured.then_some(g),
                });
            }
            prims
        }
    };
    Ok(Mesh {
        origin,
        primitives,
        materials,
        images,
        extras: None,
    })
}
