//! glTF 2.0 reader (`.gltf` with external or data-URI buffers and images, `.glb`).
//!
//! The `gltf` crate parses and validates the JSON (it is built without its `import`
//! feature); everything that touches bytes happens here, so that every external path goes
//! through [`fsx::safe_join`], every declared size is checked against [`MeshLimits`]
//! before anything is allocated for it, and every range is checked before it is read.
//! Damaged or hostile files end in an [`Error`] naming the file, never in a panic.
//!
//! Node transforms are taken from the raw JSON as f64 (the `gltf` crate stores them as
//! f32, which would cost UTM-sized translations their centimetres) and composed in f64;
//! the origin ([`Mesh::origin`], see the rule in [`crate::mesh`]) is subtracted before the
//! result is rounded to f32.
//!
//! Only what a top-down render needs is kept: base color factor and texture (with its
//! `KHR_texture_transform` baked into the UV set it reads), vertex colors, UV sets 0 and
//! 1, normals. Every image of the file is decoded (in file order, so [`Mesh::images`]
//! indices are glTF image indices and `extras` may refer to images no material uses).

use super::decode::{self, instancing, meshopt, quantize};

mod extensions;
use super::{
    Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, UpAxis, Wrap, from_scene, to_scene,
};
use crate::error::{Error, Result};
use crate::fsx;
use base64::Engine as _;
use glam::{DMat3, DMat4, DQuat, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::{Mode, Semantic};
use std::borrow::Cow;
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Largest JSON part a glTF may have, on top of its buffers.
const MAX_JSON_BYTES: u64 = 256 << 20;

/// Largest accessor without a bufferView (all zeros but its sparse values).
const MAX_VIEWLESS_BYTES: u64 = 64 << 20;

/// Reads a `.gltf` or `.glb` file (the content decides: GLB starts with `glTF`).
/// `up` names the file's up axis; external files are resolved against `path`'s folder.
///
/// A GLB file is not read whole: its JSON chunk is, while accessors and images are read
/// from the BIN chunk's byte range of the open file as they are decoded, so the file's
/// bytes are never held next to the mesh made of them. External buffer files are read
/// the same way. Either gives the mesh and the errors of [`load_from_bytes`] on the
/// file's bytes.
pub fn load(path: &Path, up: UpAxis, limits: &MeshLimits) -> Result<Mesh> {
    let limit = limits.max_buffer_bytes.saturating_add(MAX_JSON_BYTES);
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    let len = meta.len();
    if len > limit {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "file size",
            value: len,
            limit,
        });
    }
    // Only a regular file can be read at offsets (a pipe would lose its magic here).
    if meta.is_file() {
        let mut magic = Vec::with_capacity(4);
        (&file)
            .take(4)
            .read_to_end(&mut magic)
            .map_err(|e| Error::io(path, e))?;
        if magic == b"glTF"
            && let Ok(len) = usize::try_from(len)
        {
            return load_glb_file(file, len, path, up, limits);
        }
    }
    // glTF JSON (buffers external or data URIs), not glTF at all, or not a regular file:
    // read whole, from the same handle (a pipe cannot be opened twice), capped as
    // `fsx::read_limited` caps.
    if meta.is_file() {
        (&file)
            .seek(SeekFrom::Start(0))
            .map_err(|e| Error::io(path, e))?;
    }
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    (&file)
        .take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "file size",
            value: bytes.len() as u64,
            limit,
        });
    }
    drop(file);
    load_from_bytes(&bytes, path, up, limits)
}

/// [`load`] for a file that starts with the GLB magic.
fn load_glb_file(
    file: File,
    len: usize,
    path: &Path,
    up: UpAxis,
    limits: &MeshLimits,
) -> Result<Mesh> {
    let words = FileWords::new(&file, len);
    let chunks = glb_chunks(len, |at| words.u32_at(at), path);
    if let Some(e) = words.error.take() {
        return Err(Error::io(path, e));
    }
    let (json, bin) = chunks?;
    let file = Arc::new(file);
    let whole = FileRange {
        file,
        start: 0,
        len,
        path: path.to_path_buf(),
    };
    let mut json_bytes = Vec::new();
    whole
        .read_into(json.start, json.len(), &mut json_bytes)
        .map_err(|e| Error::io(path, e))?;
    let bin = bin.map(|r| {
        Buf::File(FileRange {
            start: r.start as u64,
            len: r.len(),
            ..whole.clone()
        })
    });
    from_parts(&json_bytes, bin, path, up, limits)
}

/// Reads glTF or GLB bytes as if they had been read from `path` (which names the file in
/// errors and whose folder external URIs are resolved against), and validates the mesh.
pub fn load_from_bytes(bytes: &[u8], path: &Path, up: UpAxis, limits: &MeshLimits) -> Result<Mesh> {
    if bytes.is_empty() {
        return Err(Error::format(path, "empty file"));
    }
    let is_glb = bytes.starts_with(b"glTF");
    let ext_glb = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    if ext_glb && !is_glb {
        let magic: Vec<u8> = bytes.iter().take(4).copied().collect();
        return Err(Error::format(
            path,
            format!(
                "not a binary glTF file (magic {:?}, expected \"glTF\")",
                String::from_utf8_lossy(&magic)
            ),
        ));
    }
    if !is_glb {
        return from_parts(bytes, None, path, up, limits);
    }
    let (json, bin) = glb_chunks(bytes.len(), |at| le_u32(bytes, at), path)?;
    let bin = bin.map(|r| Buf::Mem(Cow::Borrowed(&bytes[r])));
    from_parts(&bytes[json], bin, path, up, limits)
}

thread_local! {
    /// Parser panics [`from_parts`] turned into errors on this thread.
    static CAUGHT_PANICS: Cell<u64> = const { Cell::new(0) };
}

/// How many panics of the `gltf` parser this thread's reads have turned into errors. The
/// prechecks are meant to leave none (a caught panic is a reader bug that only looks like
/// an error), so the fuzz tests assert that this stays 0 while they run.
pub fn caught_panics() -> u64 {
    CAUGHT_PANICS.with(Cell::get)
}

/// Parses the JSON part and decodes the mesh; `bin` is the GLB BIN chunk, if any.
fn from_parts(
    json: &[u8],
    bin: Option<Buf<'_>>,
    path: &Path,
    up: UpAxis,
    limits: &MeshLimits,
) -> Result<Mesh> {
    let raw: serde_json::Value = serde_json::from_slice(json)
        .map_err(|e| Error::format(path, format!("invalid glTF JSON: {e}")))?;
    precheck(&raw, path)?;
    decode::check(&raw).map_err(|m| Error::format(path, m))?;
    // The parser refuses the extensions it does not know and textures without `source`:
    // it reads the JSON `decode` checked and rewrote.
    let rewritten = decode::rewrite_for_parser(&raw);
    let json = rewritten.as_deref().unwrap_or(json);
    // The checks above cover the parser's known panics (gltf-json 1.4 indexes POSITION
    // accessors unchecked while validating); the guard turns any other into an error.
    let parsed = std::panic::catch_unwind(|| gltf::Gltf::from_slice(json)).map_err(|_| {
        CAUGHT_PANICS.with(|c| c.set(c.get() + 1));
        Error::format(path, "invalid glTF: the glTF parser failed")
    })?;
    let gltf =
        parsed.map_err(|e| Error::format(path, format!("invalid glTF: {}", gltf_error(&e))))?;
    let reader = Reader::new(&gltf.document, &raw, bin, path, limits)?;
    let mesh = reader.mesh(up)?;
    mesh.validate(path)?;
    Ok(mesh)
}

/// Checks the references that the `gltf` crate's validation itself follows unchecked.
fn precheck(raw: &serde_json::Value, path: &Path) -> Result<()> {
    let count = |k: &str| raw.get(k).and_then(|v| v.as_array()).map_or(0, |a| a.len());
    let accessors = count("accessors");
    let meshes = raw.get("meshes").and_then(|v| v.as_array());
    for (mi, m) in meshes.into_iter().flatten().enumerate() {
        let prims = m.get("primitives").and_then(|v| v.as_array());
        for (pi, p) in prims.into_iter().flatten().enumerate() {
            let attrs = p.get("attributes").and_then(|v| v.as_object());
            let refs = attrs
                .into_iter()
                .flatten()
                .map(|(k, v)| (k.as_str(), v))
                .chain(p.get("indices").map(|v| ("indices", v)));
            for (what, v) in refs {
                if v.as_u64().is_some_and(|a| a as usize >= accessors) {
                    return Err(Error::format(
                        path,
                        format!(
                            "invalid glTF: mesh {mi} primitive {pi}: {what} refers to accessor {v}, \
                             which does not exist ({accessors} accessors)"
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The parser's complaint in one line: the first few validation errors, those about
/// extensions first (they say why the rest fails), and how many more there are.
fn gltf_error(e: &gltf::Error) -> String {
    const SHOWN: usize = 5;
    match e {
        gltf::Error::Validation(list) => {
            let mut all: Vec<String> = list.iter().map(|(p, err)| format!("{p}: {err}")).collect();
            all.sort_by_key(|m| !m.contains("extension"));
            let more = all.len().saturating_sub(SHOWN);
            all.truncate(SHOWN);
            let mut out = all.join("; ");
            if more > 0 {
                out.push_str(&format!("; and {more} more"));
            }
            out
        }
        other => other.to_string(),
    }
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Splits a GLB of `len` bytes into its JSON chunk's and optional BIN chunk's byte ranges,
/// checking every length; `word(at)` is the little-endian u32 at byte `at` (`None` past
/// the end), so that a file can be walked without being read.
fn glb_chunks(
    len: usize,
    word: impl Fn(usize) -> Option<u32>,
    path: &Path,
) -> Result<(Range<usize>, Option<Range<usize>>)> {
    let bad = |msg: String| Error::format(path, msg);
    if len < 12 {
        return Err(bad(format!(
            "truncated GLB: {len} bytes, the header alone has 12"
        )));
    }
    let version = word(4).unwrap_or(0);
    if version != 2 {
        return Err(bad(format!(
            "unsupported GLB version {version} (expected 2)"
        )));
    }
    let length = word(8).unwrap_or(0) as usize;
    if length > len {
        return Err(bad(format!(
            "truncated GLB: the header says {length} bytes, the file has {len}"
        )));
    }
    if length < 20 {
        return Err(bad(format!(
            "GLB too short ({length} bytes) for a JSON chunk"
        )));
    }
    // Only the first `length` bytes are the GLB.
    let body = |at: usize| {
        at.checked_add(4)
            .is_some_and(|e| e <= length)
            .then(|| word(at))
            .flatten()
    };
    let mut at = 12usize;
    let mut json = None;
    let mut bin = None;
    while at < length {
        let (Some(clen), Some(ctype)) = (body(at), body(at + 4)) else {
            return Err(bad(format!("truncated GLB: chunk header at byte {at}")));
        };
        let start = at + 8;
        let end = start
            .checked_add(clen as usize)
            .filter(|&e| e <= length)
            .ok_or_else(|| {
                bad(format!(
                    "truncated GLB: chunk at byte {at} has {clen} bytes, only {} remain",
                    length.saturating_sub(start)
                ))
            })?;
        let data = start..end;
        match &ctype.to_le_bytes() {
            b"JSON" if json.is_none() && at == 12 => json = Some(data),
            b"BIN\0" if json.is_some() && bin.is_none() => bin = Some(data),
            b"JSON" | b"BIN\0" => {
                return Err(bad(format!("misplaced GLB chunk at byte {at}")));
            }
            // Unknown chunks are to be ignored (glTF 2.0 § 4.4.3.1).
            _ if json.is_some() => {}
            _ => return Err(bad("the first GLB chunk is not JSON".into())),
        }
        at = end.next_multiple_of(4);
    }
    let json = json.ok_or_else(|| bad("GLB without a JSON chunk".into()))?;
    Ok((json, bin))
}

/// How many bytes of a file [`FileWords`] reads at a time.
const WORD_WINDOW: usize = 64 << 10;

/// Little-endian u32s of an open file through a small window, to walk GLB chunk headers
/// without reading the chunks. A read error is kept in `error` and ends the walk.
struct FileWords<'f> {
    file: &'f File,
    len: usize,
    /// File offset of `buf[0]`, and the window's bytes.
    window: RefCell<(usize, Vec<u8>)>,
    error: Cell<Option<std::io::Error>>,
}

impl<'f> FileWords<'f> {
    fn new(file: &'f File, len: usize) -> Self {
        FileWords {
            file,
            len,
            window: RefCell::new((0, Vec::new())),
            error: Cell::new(None),
        }
    }

    fn u32_at(&self, at: usize) -> Option<u32> {
        let end = at.checked_add(4).filter(|&e| e <= self.len)?;
        let mut w = self.window.borrow_mut();
        let (base, buf) = &mut *w;
        if at < *base || end > *base + buf.len() {
            buf.resize(WORD_WINDOW.min(self.len - at), 0);
            let read = (&*self.file)
                .seek(SeekFrom::Start(at as u64))
                .and_then(|_| (&*self.file).read_exact(buf));
            if let Err(e) = read {
                buf.clear();
                self.error.set(Some(e));
                return None;
            }
            *base = at;
        }
        le_u32(buf, at - *base)
    }
}

/// A byte range of an open file, read on demand.
#[derive(Clone)]
struct FileRange {
    file: Arc<File>,
    start: u64,
    len: usize,
    /// Names the file in read errors.
    path: PathBuf,
}

impl FileRange {
    /// Reads `len` bytes at `at` (relative to the range, inside it) into `buf`.
    fn read_into<'b>(
        &self,
        at: usize,
        len: usize,
        buf: &'b mut Vec<u8>,
    ) -> std::io::Result<&'b [u8]> {
        debug_assert!(at + len <= self.len);
        buf.clear();
        buf.resize(len, 0);
        (&*self.file).seek(SeekFrom::Start(self.start + at as u64))?;
        (&*self.file).read_exact(buf)?;
        Ok(buf)
    }
}

/// Bytes read from a file per step while decoding an accessor from a [`Buf::File`].
const READ_BLOCK: usize = 1 << 20;

/// A glTF buffer's bytes: in memory (a GLB given as bytes, a data URI, a special file),
/// or a range of an open file (a GLB's BIN chunk, an external `.bin`) read as needed.
#[derive(Clone)]
enum Buf<'a> {
    Mem(Cow<'a, [u8]>),
    File(FileRange),
}

impl Buf<'_> {
    fn len(&self) -> usize {
        match self {
            Buf::Mem(m) => m.len(),
            Buf::File(f) => f.len,
        }
    }

    /// The first `len` bytes (`len` ≤ [`Buf::len`]).
    fn truncated(self, len: usize) -> Self {
        match self {
            Buf::Mem(Cow::Borrowed(d)) => Buf::Mem(Cow::Borrowed(&d[..len])),
            Buf::Mem(Cow::Owned(mut d)) => {
                d.truncate(len);
                Buf::Mem(Cow::Owned(d))
            }
            Buf::File(f) => Buf::File(FileRange { len, ..f }),
        }
    }

    /// `len` bytes at `at` (inside the buffer): borrowed from memory, or read into
    /// `scratch`.
    fn read<'s>(&'s self, at: usize, len: usize, scratch: &'s mut Vec<u8>) -> Result<&'s [u8]> {
        match self {
            Buf::Mem(m) => Ok(&m[at..at + len]),
            Buf::File(f) => f
                .read_into(at, len, scratch)
                .map_err(|e| Error::io(&f.path, e)),
        }
    }

    /// How many elements of `stride` bytes to read per step: all at once from memory,
    /// about [`READ_BLOCK`] bytes' worth from a file.
    fn block_elems(&self, stride: usize) -> usize {
        match self {
            Buf::Mem(_) => usize::MAX,
            Buf::File(_) => (READ_BLOCK / stride.max(1)).max(1),
        }
    }
}

/// Decodes `%XX` escapes of a URI reference (glTF URIs are RFC 3986 references).
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// Where a URI's bytes are.
enum UriData {
    /// A decoded base64 `data:` URI.
    Inline(Vec<u8>),
    /// A file inside the glTF's folder.
    File(PathBuf),
}

/// Resolves a URI: a base64 `data:` URI is decoded (refused when it would exceed `max`
/// bytes), a relative path is joined to the glTF's folder through [`fsx::safe_join`].
/// `what` names the referencing object in errors.
fn resolve_uri(uri: &str, gltf_path: &Path, what: &str, max: u64) -> Result<UriData> {
    if let Some(rest) = uri.strip_prefix("data:") {
        let (header, payload) = rest
            .split_once(',')
            .ok_or_else(|| Error::format(gltf_path, format!("{what}: malformed data URI")))?;
        if !header.ends_with(";base64") {
            return Err(Error::format(
                gltf_path,
                format!("{what}: only base64 data URIs are supported"),
            ));
        }
        let decoded_len = (payload.len() as u64 / 4) * 3;
        if decoded_len > max.saturating_add(3) {
            return Err(Error::Limit {
                path: gltf_path.to_path_buf(),
                what: "data URI size",
                value: decoded_len,
                limit: max,
            });
        }
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(payload.trim_end())
            .map_err(|e| Error::format(gltf_path, format!("{what}: bad base64 data URI: {e}")))?;
        return Ok(UriData::Inline(bytes));
    }
    let scheme_end = uri.find(':');
    if let Some(k) = scheme_end
        && k > 1
        && uri[..k]
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
    {
        return Err(Error::UnsafePath {
            path: gltf_path.to_path_buf(),
            found: uri.to_string(),
            why: "only relative paths and data: URIs are allowed",
        });
    }
    let rel = percent_decode(uri).ok_or_else(|| Error::UnsafePath {
        path: gltf_path.to_path_buf(),
        found: uri.to_string(),
        why: "malformed percent escape",
    })?;
    let dir = gltf_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    Ok(UriData::File(fsx::safe_join(dir, &rel, gltf_path)?))
}

fn cannot_read(gltf_path: &Path, what: &str, file: &Path, e: std::io::Error) -> Error {
    Error::format(
        gltf_path,
        format!("{what}: cannot read {}: {e}", file.display()),
    )
}

fn too_large(file: &Path, value: u64, max: u64) -> Error {
    Error::Limit {
        path: file.to_path_buf(),
        what: "external file size",
        value,
        limit: max,
    }
}

/// A whole referenced file, at most `max` bytes of it (more is an error).
fn read_capped(file: &Path, gltf_path: &Path, what: &str, max: u64) -> Result<Vec<u8>> {
    let read = || -> std::io::Result<Vec<u8>> {
        let f = File::open(file)?;
        let cap = f
            .metadata()
            .map_or(0, |m| m.len().min(max.saturating_add(1)));
        let mut v = Vec::with_capacity(usize::try_from(cap).unwrap_or(0));
        f.take(max.saturating_add(1)).read_to_end(&mut v)?;
        Ok(v)
    };
    let bytes = read().map_err(|e| cannot_read(gltf_path, what, file, e))?;
    if bytes.len() as u64 > max {
        return Err(too_large(file, bytes.len() as u64, max));
    }
    Ok(bytes)
}

/// A URI's bytes: a base64 `data:` URI, or a relative file inside the glTF's folder.
/// `what` names the referencing object in errors; at most `max` bytes are read.
fn uri_bytes(uri: &str, gltf_path: &Path, what: &str, max: u64) -> Result<(Vec<u8>, PathBuf)> {
    match resolve_uri(uri, gltf_path, what, max)? {
        UriData::Inline(bytes) => Ok((bytes, gltf_path.to_path_buf())),
        UriData::File(file) => Ok((read_capped(&file, gltf_path, what, max)?, file)),
    }
}

/// A buffer's URI as a [`Buf`]: a regular file stays on disk and is read as accessors
/// need it; a data URI (or a special file) is read into memory. Same checks and errors
/// as [`uri_bytes`].
fn uri_buffer(uri: &str, gltf_path: &Path, what: &str, max: u64) -> Result<Buf<'static>> {
    let file = match resolve_uri(uri, gltf_path, what, max)? {
        UriData::Inline(bytes) => return Ok(Buf::Mem(Cow::Owned(bytes))),
        UriData::File(file) => file,
    };
    let f = File::open(&file).map_err(|e| cannot_read(gltf_path, what, &file, e))?;
    let meta = f
        .metadata()
        .map_err(|e| cannot_read(gltf_path, what, &file, e))?;
    if !meta.is_file() {
        return Ok(Buf::Mem(Cow::Owned(read_capped(
            &file, gltf_path, what, max,
        )?)));
    }
    let len = meta.len();
    if len > max {
        // The value a capped read would have seen.
        return Err(too_large(&file, len.min(max.saturating_add(1)), max));
    }
    Ok(Buf::File(FileRange {
        file: Arc::new(f),
        start: 0,
        len: len as usize,
        path: file,
    }))
}

fn wrap(w: gltf::texture::WrappingMode) -> Wrap {
    use gltf::texture::WrappingMode as W;
    match w {
        W::Repeat => Wrap::Repeat,
        W::ClampToEdge => Wrap::ClampToEdge,
        W::MirroredRepeat => Wrap::MirroredRepeat,
    }
}

fn raw_f64s<const N: usize>(v: Option<&serde_json::Value>) -> Option<[f64; N]> {
    let a = v?.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64()?;
    }
    Some(out)
}

struct Reader<'a> {
    doc: &'a gltf::Document,
    raw: &'a serde_json::Value,
    buffers: Vec<Buf<'a>>,
    /// Meshopt-compressed bufferViews, decoded (by view index).
    views: HashMap<usize, Buf<'static>>,
    /// Accessors of Draco-compressed primitives, decoded to their plain bytes (by accessor
    /// index): they have no bufferView of their own.
    decoded: HashMap<usize, Buf<'static>>,
    path: &'a Path,
    limits: &'a MeshLimits,
}

/// An accessor's dense part: its buffer, where its bufferView starts in it, the element
/// stride and the accessor's offset in the view.
struct Dense<'r, 'a> {
    buf: &'r Buf<'a>,
    view_start: usize,
    stride: usize,
    offset: usize,
}

impl<'a> Reader<'a> {
    fn new(
        doc: &'a gltf::Document,
        raw: &'a serde_json::Value,
        bin: Option<Buf<'a>>,
        path: &'a Path,
        limits: &'a MeshLimits,
    ) -> Result<Self> {
        let mut buffers = Vec::new();
        let raw_buffers = raw.get("buffers").and_then(|v| v.as_array());
        for b in doc.buffers() {
            let i = b.index();
            let declared = b.length() as u64;
            // A meshopt fallback buffer has no bytes (no URI, yet not the BIN chunk): only
            // compressed views point into it, and those are decoded instead.
            let raw_b = raw_buffers.and_then(|a| a.get(i));
            if raw_b.is_some_and(meshopt::is_fallback) && raw_b.and_then(|r| r.get("uri")).is_none()
            {
                buffers.push(Buf::Mem(Cow::Borrowed(&[])));
                continue;
            }
            if declared > limits.max_buffer_bytes {
                return Err(Error::Limit {
                    path: path.to_path_buf(),
                    what: "buffer byteLength",
                    value: declared,
                    limit: limits.max_buffer_bytes,
                });
            }
            let data = match b.source() {
                gltf::buffer::Source::Bin => bin.clone().ok_or_else(|| {
                    Error::format(
                        path,
                        format!("buffer {i} refers to the GLB BIN chunk, which is missing"),
                    )
                })?,
                gltf::buffer::Source::Uri(uri) => {
                    uri_buffer(uri, path, &format!("buffer {i}"), declared)?
                }
            };
            if (data.len() as u64) < declared {
                return Err(Error::format(
                    path,
                    format!(
                        "buffer {i} has {} bytes, shorter than its byteLength {declared}",
                        data.len()
                    ),
                ));
            }
            buffers.push(data.truncated(declared as usize));
        }
        let mut reader = Reader {
            doc,
            raw,
            buffers,
            views: HashMap::new(),
            decoded: HashMap::new(),
            path,
            limits,
        };
        reader.decode_meshopt()?;
        reader.decode_draco()?;
        Ok(reader)
    }

    fn err(&self, msg: impl std::fmt::Display) -> Error {
        Error::format(self.path, msg)
    }

    /// A bufferView's buffer and byte range in it, checked to lie inside the buffer.
    fn view_range(&self, view: &gltf::buffer::View) -> Result<(&Buf<'a>, Range<usize>)> {
        if let Some(b) = self.views.get(&view.index()) {
            return Ok((b, 0..view.length().min(b.len())));
        }
        let buf = &self.buffers[view.buffer().index()];
        view.offset()
            .checked_add(view.length())
            .filter(|&end| end <= buf.len())
            .map(|end| (buf, view.offset()..end))
            .ok_or_else(|| {
                self.err(format!(
                    "bufferView {} (bytes {}..+{}) lies outside buffer {} ({} bytes)",
                    view.index(),
                    view.offset(),
                    view.length(),
                    view.buffer().index(),
                    buf.len()
                ))
            })
    }

    /// Reads every component of an accessor (dense part, then sparse substitution),
    /// checking all ranges first, straight into groups of `K` components (`K` = the
    /// element's component count for attributes, 3 for a triangle list's indices): the
    /// result is `count × components / K` long, allocated once at its final size, and
    /// a file-backed buffer is read about [`READ_BLOCK`] bytes at a time.
    fn gather<T: Copy + Default, const K: usize>(
        &self,
        acc: &gltf::Accessor,
        what: &str,
        conv: impl Fn(&[u8]) -> T,
    ) -> Result<Vec<[T; K]>> {
        let ai = acc.index();
        let bad = |msg: String| self.err(format!("accessor {ai} ({what}): {msg}"));
        if matches!(
            acc.dimensions(),
            Dimensions::Mat2 | Dimensions::Mat3 | Dimensions::Mat4
        ) {
            return Err(bad("matrix accessors are not supported here".into()));
        }
        let n = acc.count();
        let comps = acc.dimensions().multiplicity();
        let csize = acc.data_type().size();
        let elem = comps * csize;
        let total_bytes = (n as u64).saturating_mul(elem as u64);
        if total_bytes > self.limits.max_buffer_bytes {
            return Err(Error::Limit {
                path: self.path.to_path_buf(),
                what: "accessor size",
                value: total_bytes,
                limit: self.limits.max_buffer_bytes,
            });
        }
        // Without a bufferView the accessor is zeros plus its sparse values: real files
        // use that for small patches, a hostile one to ask for gigabytes from nothing.
        if acc.view().is_none()
            && !self.decoded.contains_key(&acc.index())
            && total_bytes > MAX_VIEWLESS_BYTES
        {
            return Err(Error::Limit {
                path: self.path.to_path_buf(),
                what: "accessor without bufferView",
                value: total_bytes,
                limit: MAX_VIEWLESS_BYTES,
            });
        }
        if !(n * comps).is_multiple_of(K) {
            return Err(bad(format!(
                "{n} × {comps} components do not form groups of {K}"
            )));
        }
        // Every range is checked before the output is allocated: a count the file's bytes
        // cannot back must not cost memory (a 1 KB file may claim 3.6 GB of positions).
        let dense = match (self.decoded.get(&ai), acc.view()) {
            (Some(buf), _) => {
                if (buf.len() as u64) < total_bytes {
                    return Err(bad(format!(
                        "decoded to {} bytes, {n} elements need {total_bytes}",
                        buf.len()
                    )));
                }
                Some(Dense {
                    buf,
                    view_start: 0,
                    stride: elem,
                    offset: 0,
                })
            }
            (None, Some(view)) => {
                let (buf, range) = self.view_range(&view)?;
                let stride = view.stride().unwrap_or(elem);
                if stride < elem {
                    return Err(bad(format!(
                        "byteStride {stride} is smaller than an element ({elem} bytes)"
                    )));
                }
                let off = acc.offset();
                if n > 0 {
                    let need = (n as u64 - 1)
                        .checked_mul(stride as u64)
                        .and_then(|x| x.checked_add(off as u64 + elem as u64));
                    if need.is_none_or(|need| need > range.len() as u64) {
                        return Err(bad(format!(
                            "{n} elements at offset {off} with stride {stride} read past bufferView {} ({} bytes)",
                            view.index(),
                            range.len()
                        )));
                    }
                }
                Some(Dense {
                    buf,
                    view_start: range.start,
                    stride,
                    offset: off,
                })
            }
            (None, None) => None,
        };
        // The sparse part's ranges too, before anything is allocated or read.
        let sparse = match acc.sparse() {
            Some(sp) => {
                let sc = sp.count();
                if sc > n {
                    return Err(bad(format!("sparse count {sc} exceeds count {n}")));
                }
                let iv = sp.indices();
                let isize_ = match iv.index_type() {
                    gltf::accessor::sparse::IndexType::U8 => 1,
                    gltf::accessor::sparse::IndexType::U16 => 2,
                    gltf::accessor::sparse::IndexType::U32 => 4,
                };
                let (ibuf, irange) = self.view_range(&iv.view())?;
                let ioff = iv.offset();
                if ioff as u64 + (sc * isize_) as u64 > irange.len() as u64 {
                    return Err(bad("sparse indices read past their bufferView".into()));
                }
                let vv = sp.values();
                let (vbuf, vrange) = self.view_range(&vv.view())?;
                let voff = vv.offset();
                if voff as u64 + (sc as u64) * (elem as u64) > vrange.len() as u64 {
                    return Err(bad("sparse values read past their bufferView".into()));
                }
                let ibytes = (ibuf, irange.start + ioff, sc * isize_);
                let vbytes = (vbuf, vrange.start + voff, sc * elem);
                Some((sc, isize_, ibytes, vbytes))
            }
            None => None,
        };
        let mut out = vec![[T::default(); K]; n * comps / K];
        let flat = out.as_flattened_mut();
        let (mut scratch, mut scratch2) = (Vec::new(), Vec::new());
        if let Some(d) = dense {
            let per = d.buf.block_elems(d.stride);
            let mut first = 0;
            while first < n {
                let k = per.min(n - first);
                let at = d.view_start + d.offset + first * d.stride;
                let data = d.buf.read(at, (k - 1) * d.stride + elem, &mut scratch)?;
                let dst = &mut flat[first * comps..(first + k) * comps];
                if d.stride == elem {
                    for (v, b) in dst.iter_mut().zip(data.chunks_exact(csize)) {
                        *v = conv(b);
                    }
                } else {
                    for (i, o) in dst.chunks_exact_mut(comps).enumerate() {
                        let base = i * d.stride;
                        for (c, v) in o.iter_mut().enumerate() {
                            let p = base + c * csize;
                            *v = conv(&data[p..p + csize]);
                        }
                    }
                }
                first += k;
            }
        }
        if let Some((sc, isize_, (ibuf, iat, ilen), (vbuf, vat, vlen))) = sparse {
            let idata = ibuf.read(iat, ilen, &mut scratch2)?;
            let vdata = vbuf.read(vat, vlen, &mut scratch)?;
            for k in 0..sc {
                let ib = &idata[k * isize_..];
                let idx = match isize_ {
                    1 => ib[0] as usize,
                    2 => u16::from_le_bytes([ib[0], ib[1]]) as usize,
                    _ => u32::from_le_bytes([ib[0], ib[1], ib[2], ib[3]]) as usize,
                };
                if idx >= n {
                    return Err(bad(format!(
                        "sparse index {idx} out of range ({n} elements)"
                    )));
                }
                for c in 0..comps {
                    let p = k * elem + c * csize;
                    flat[idx * comps + c] = conv(&vdata[p..p + csize]);
                }
            }
        }
        Ok(out)
    }

    /// An accessor's components as f32 in groups of `K`, normalized integers mapped as
    /// glTF says.
    fn float_groups<const K: usize>(
        &self,
        acc: &gltf::Accessor,
        what: &str,
    ) -> Result<Vec<[f32; K]>> {
        let u16_ = |b: &[u8]| u16::from_le_bytes([b[0], b[1]]);
        let i16_ = |b: &[u8]| i16::from_le_bytes([b[0], b[1]]);
        let u32_ = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        match (acc.data_type(), acc.normalized()) {
            (DataType::F32, _) => self.gather(acc, what, |b| f32::from_bits(u32_(b))),
            (DataType::U8, true) => self.gather(acc, what, |b| b[0] as f32 / 255.0),
            (DataType::I8, true) => {
                self.gather(acc, what, |b| (b[0] as i8 as f32 / 127.0).max(-1.0))
            }
            (DataType::U16, true) => self.gather(acc, what, |b| u16_(b) as f32 / 65535.0),
            (DataType::I16, true) => {
                self.gather(acc, what, |b| (i16_(b) as f32 / 32767.0).max(-1.0))
            }
            (DataType::U32, true) => {
                self.gather(acc, what, |b| (u32_(b) as f64 / u32::MAX as f64) as f32)
            }
            (DataType::U8, false) => self.gather(acc, what, |b| b[0] as f32),
            (DataType::I8, false) => self.gather(acc, what, |b| b[0] as i8 as f32),
            (DataType::U16, false) => self.gather(acc, what, |b| u16_(b) as f32),
            (DataType::I16, false) => self.gather(acc, what, |b| i16_(b) as f32),
            (DataType::U32, false) => self.gather(acc, what, |b| u32_(b) as f32),
        }
    }

    fn floats<const N: usize>(
        &self,
        acc: &gltf::Accessor,
        what: &str,
        dims: Dimensions,
    ) -> Result<Vec<[f32; N]>> {
        if acc.dimensions() != dims {
            return Err(self.err(format!(
                "accessor {} ({what}): type {:?}, expected {dims:?}",
                acc.index(),
                acc.dimensions()
            )));
        }
        self.float_groups::<N>(acc, what)
    }

    /// An index accessor's values in groups of `K` (3: a triangle list's triangles, 1:
    /// a strip's or fan's sequence), each checked to be below `n`.
    fn index_groups<const K: usize>(&self, a: &gltf::Accessor, n: usize) -> Result<Vec<[u32; K]>> {
        if a.dimensions() != Dimensions::Scalar {
            return Err(self.err(format!("accessor {} (indices) is not SCALAR", a.index())));
        }
        let v = match a.data_type() {
            DataType::U8 => self.gather(a, "indices", |b| b[0] as u32)?,
            DataType::U16 => {
                self.gather(a, "indices", |b| u16::from_le_bytes([b[0], b[1]]) as u32)?
            }
            DataType::U32 => self.gather(a, "indices", |b| {
                u32::from_le_bytes([b[0], b[1], b[2], b[3]])
            })?,
            t => {
                return Err(self.err(format!(
                    "accessor {} (indices): component type {t:?} is not an unsigned integer",
                    a.index()
                )));
            }
        };
        if let Some(bad) = v.as_flattened().iter().find(|&&i| i as usize >= n) {
            return Err(self.err(format!(
                "accessor {} (indices): vertex index {bad} out of range ({n} vertices)",
                a.index()
            )));
        }
        Ok(v)
    }

    /// A vertex attribute with `n` elements, or `None` when the primitive lacks it.
    fn attribute<const N: usize>(
        &self,
        prim: &gltf::Primitive,
        sem: Semantic,
        n: usize,
        dims: Dimensions,
    ) -> Result<Option<Vec<[f32; N]>>> {
        let what = sem.to_string();
        let Some(acc) = prim.get(&sem) else {
            return Ok(None);
        };
        if !quantize::allowed(&sem, acc.data_type(), acc.normalized()) {
            return Err(self.err(format!(
                "accessor {}: {}",
                acc.index(),
                quantize::refusal(&sem, acc.data_type(), acc.normalized())
            )));
        }
        if acc.count() != n {
            return Err(self.err(format!(
                "accessor {} ({what}) has {} elements, POSITION has {n}",
                acc.index(),
                acc.count()
            )));
        }
        self.floats(&acc, &what, dims).map(Some)
    }

    fn colors(&self, prim: &gltf::Primitive, n: usize) -> Result<Option<Vec<[f32; 4]>>> {
        let Some(acc) = prim.get(&Semantic::Colors(0)) else {
            return Ok(None);
        };
        match acc.dimensions() {
            Dimensions::Vec4 => self.attribute(prim, Semantic::Colors(0), n, Dimensions::Vec4),
            Dimensions::Vec3 => Ok(self
                .attribute::<3>(prim, Semantic::Colors(0), n, Dimensions::Vec3)?
                .map(|v| v.into_iter().map(|c| [c[0], c[1], c[2], 1.0]).collect())),
            d => Err(self.err(format!(
                "accessor {} (COLOR_0): type {d:?}, expected Vec3 or Vec4",
                acc.index()
            ))),
        }
    }

    /// A node's local transform in f64, from the raw JSON where possible.
    fn local_matrix(&self, node: &gltf::Node) -> DMat4 {
        let raw = self.raw.get("nodes").and_then(|n| n.get(node.index()));
        let field = |k: &str| raw.and_then(|r| r.get(k));
        if let Some(m) = raw_f64s::<16>(field("matrix")) {
            return DMat4::from_cols_array(&m);
        }
        let (t32, r32, s32) = node.transform().decomposed();
        let t = raw_f64s::<3>(field("translation")).unwrap_or(t32.map(f64::from));
        let r = raw_f64s::<4>(field("rotation")).unwrap_or(r32.map(f64::from));
        let s = raw_f64s::<3>(field("scale")).unwrap_or(s32.map(f64::from));
        let q = DQuat::from_xyzw(r[0], r[1], r[2], r[3]);
        let q = if q.length_squared() > 0.0 && q != DQuat::IDENTITY {
            q.normalize()
        } else {
            DQuat::IDENTITY
        };
        DMat4::from_scale_rotation_translation(DVec3::from(s), q, DVec3::from(t))
    }

    /// The root nodes to draw: the default scene's, else scene 0's, else every node
    /// without a parent. Refuses hierarchies that are not disjoint trees (the spec's
    /// rule), which also rules out cycles and exponential instancing.
    fn roots(&self) -> Result<Vec<usize>> {
        let n = self.doc.nodes().len();
        let mut parent = vec![None::<usize>; n];
        for node in self.doc.nodes() {
            for c in node.children() {
                if let Some(p) = parent[c.index()] {
                    return Err(self.err(format!(
                        "node {} has two parents ({p} and {}): not a tree",
                        c.index(),
                        node.index()
                    )));
                }
                parent[c.index()] = Some(node.index());
            }
        }
        let scene = self
            .doc
            .default_scene()
            .or_else(|| self.doc.scenes().next());
        let roots: Vec<usize> = match scene {
            Some(s) => s.nodes().map(|n| n.index()).collect(),
            None => (0..n).filter(|&i| parent[i].is_none()).collect(),
        };
        let mut seen = vec![false; n];
        for &r in &roots {
            if parent[r].is_some() {
                return Err(self.err(format!("scene root node {r} has a parent")));
            }
            if std::mem::replace(&mut seen[r], true) {
                return Err(self.err(format!("scene lists node {r} twice")));
            }
        }
        Ok(roots)
    }

    /// Every image, decoded, in file order. An image no base colour texture reads (it has
    /// a PNG/JPEG fallback, or serves another texture slot) that we cannot decode (DDS) or
    /// need not transcode (KTX2) becomes a 1 × 1 placeholder, named so, keeping the glTF
    /// indices.
    fn images(&self, materials: &[Material]) -> Result<Vec<Texture>> {
        let json = self.doc.as_json();
        let raw_images = self.raw.get("images").and_then(|v| v.as_array());
        let mut out = Vec::with_capacity(json.images.len());
        for (i, img) in json.images.iter().enumerate() {
            let what = format!("image {i}");
            let mime = raw_images
                .and_then(|a| a.get(i))
                .and_then(decode::image_mime);
            let used = materials.iter().enumerate().find(|(_, mat)| {
                mat.base_color_texture
                    .as_ref()
                    .is_some_and(|t| t.image == i)
            });
            let ktx2 = mime.as_deref() == Some(decode::KTX2_MIME);
            if let Some(m) = mime.as_deref()
                && !decode::decodable(m)
                && !(ktx2 && used.is_some())
            {
                let ext = decode::image_extension(m);
                if let Some((mi, _)) = used {
                    return Err(self.err(format!(
                        "{what} is {m}{}, which deocclude does not decode, and the base color \
                         texture of material {mi} has no PNG/JPEG fallback",
                        ext.map(|e| format!(" ({e})")).unwrap_or_default()
                    )));
                }
                out.push(Texture {
                    name: Some(format!(
                        "{} (not decoded: {m})",
                        img.name.as_deref().unwrap_or(&what)
                    )),
                    image: image::RgbaImage::new(1, 1),
                });
                continue;
            }
            let mut scratch = Vec::new();
            let (bytes, ctx): (Cow<[u8]>, PathBuf) = match (&img.buffer_view, &img.uri) {
                (Some(v), _) => {
                    let view =
                        self.doc.views().nth(v.value()).ok_or_else(|| {
                            self.err(format!("{what}: no bufferView {}", v.value()))
                        })?;
                    let (buf, range) = self.view_range(&view)?;
                    (
                        Cow::Borrowed(buf.read(range.start, range.len(), &mut scratch)?),
                        PathBuf::from(format!("{} ({what})", self.path.display())),
                    )
                }
                (None, Some(uri)) => {
                    let (b, p) = uri_bytes(uri, self.path, &what, self.limits.max_buffer_bytes)?;
                    let p = if p == self.path {
                        PathBuf::from(format!("{} ({what})", self.path.display()))
                    } else {
                        p
                    };
                    (Cow::Owned(b), p)
                }
                (None, None) => {
                    return Err(self.err(format!("{what} has neither a bufferView nor a uri")));
                }
            };
            if let Some(m) = &img.mime_type
                && !decode::decodable(&m.0)
                && !ktx2
            {
                return Err(self.err(format!(
                    "{what}: unsupported image type {:?} (PNG, JPEG, WebP and KTX2 are)",
                    m.0
                )));
            }
            let decoded = if ktx2 {
                decode::ktx2::decode(&bytes).map_err(|e| {
                    Error::format(&ctx, format!("{} image: {e}", decode::ktx2::NAME))
                })?
            } else {
                crate::raster::decode_image(&bytes, &ctx)?.into_rgba8()
            };
            // The encoded bytes are not needed next to the RGBA8 copy; an RGBA8 image
            // is moved, not copied.
            drop(bytes);
            drop(scratch);
            out.push(Texture {
                name: img.name.clone(),
                image: decoded,
            });
        }
        Ok(out)
    }

    fn materials(&self) -> Vec<Material> {
        self.doc
            .materials()
            .map(|m| {
                let pbr = m.pbr_metallic_roughness();
                Material {
                    name: m.name().map(str::to_string),
                    base_color_factor: pbr.base_color_factor(),
                    base_color_texture: pbr.base_color_texture().map(|info| {
                        let tex = info.texture();
                        let sampler = tex.sampler();
                        TextureRef {
                            image: tex.source().index(),
                            tex_coord: info
                                .texture_transform()
                                .and_then(|t| t.tex_coord())
                                .unwrap_or(info.tex_coord()),
                            wrap_s: wrap(sampler.wrap_s()),
                            wrap_t: wrap(sampler.wrap_t()),
                        }
                    }),
                    double_sided: m.double_sided(),
                }
            })
            .collect()
    }

    fn mesh(&self, up: UpAxis) -> Result<Mesh> {
        let roots = self.roots()?;
        let root_t: Vec<[f64; 3]> = roots
            .iter()
            .filter_map(|&r| self.doc.nodes().nth(r))
            .map(|n| self.local_matrix(&n).w_axis.truncate().to_array())
            .collect();
        let origin = match root_t.first() {
            Some(t0) if root_t.iter().all(|t| t == t0) => {
                let s = to_scene(*t0, up);
                // `+ 0.0` turns the −0.0 of a negated zero into 0.0.
                [s[0] + 0.0, s[1] + 0.0, 0.0]
            }
            _ => [0.0; 3],
        };
        // World → origin-relative, in the file's axes, composed before any vertex is
        // touched so that an origin-only root transform cancels exactly.
        let to_rel = DMat4::from_translation(-DVec3::from(from_scene(origin, up)));

        let materials = self.materials();
        let mut mesh = Mesh {
            origin,
            primitives: vec![],
            images: self.images(&materials)?,
            materials,
            extras: self.raw.get("extras").cloned(),
        };
        let mut triangles = 0u64;
        let mut stack: Vec<(usize, DMat4)> = roots.iter().rev().map(|&r| (r, to_rel)).collect();
        while let Some((ni, parent)) = stack.pop() {
            let Some(node) = self.doc.nodes().nth(ni) else {
                continue;
            };
            let raw_node = self.raw.pointer(&format!("/nodes/{ni}"));
            // KHR_node_visibility: a hidden node hides its subtree.
            if raw_node
                .and_then(|r| r.pointer("/extensions/KHR_node_visibility/visible"))
                .and_then(|v| v.as_bool())
                == Some(false)
            {
                continue;
            }
            let m = parent * self.local_matrix(&node);
            if let Some(gm) = node.mesh() {
                let inst =
                    raw_node.and_then(|r| r.pointer(&format!("/extensions/{}", instancing::NAME)));
                let instances = match inst {
                    Some(ext) => self.instances(ni, ext)?,
                    None => vec![DMat4::IDENTITY],
                };
                for t in &instances {
                    let mi = m * *t;
                    for prim in gm.primitives() {
                        if let Some(p) = self.primitive(&prim, &mi, up, &mut triangles)? {
                            mesh.primitives.push(p);
                        }
                    }
                }
            }
            for c in node.children().collect::<Vec<_>>().into_iter().rev() {
                stack.push((c.index(), m));
            }
        }
        Ok(mesh)
    }

    fn primitive(
        &self,
        prim: &gltf::Primitive,
        m: &DMat4,
        up: UpAxis,
        triangles: &mut u64,
    ) -> Result<Option<Primitive>> {
        let mode = prim.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            return Ok(None); // points and lines have no surface to render
        }
        let linear = DMat3::from_mat4(*m);
        let det = linear.determinant();
        if det == 0.0 || !det.is_finite() {
            return Ok(None); // a zero scale hides the mesh
        }
        let pos_acc = prim.get(&Semantic::Positions).ok_or_else(|| {
            self.err(format!(
                "mesh primitive {} has no POSITION attribute",
                prim.index()
            ))
        })?;
        if !quantize::allowed(
            &Semantic::Positions,
            pos_acc.data_type(),
            pos_acc.normalized(),
        ) {
            return Err(self.err(format!(
                "accessor {}: {}",
                pos_acc.index(),
                quantize::refusal(
                    &Semantic::Positions,
                    pos_acc.data_type(),
                    pos_acc.normalized()
                )
            )));
        }
        let n = pos_acc.count();
        if n > u32::MAX as usize {
            return Err(self.err(format!("primitive with {n} vertices (> 2^32)")));
        }
        let idx_acc = prim.indices();
        let idx_count = idx_acc.as_ref().map_or(n, |a| a.count());
        let tris = match mode {
            Mode::Triangles => {
                if !idx_count.is_multiple_of(3) {
                    return Err(self.err(format!(
                        "TRIANGLES primitive with {idx_count} indices (not a multiple of 3)"
                    )));
                }
                idx_count / 3
            }
            _ => idx_count.saturating_sub(2),
        } as u64;
        *triangles += tris;
        if *triangles > self.limits.max_triangles {
            return Err(Error::Limit {
                path: self.path.to_path_buf(),
                what: "triangle count",
                value: *triangles,
                limit: self.limits.max_triangles,
            });
        }
        // A triangle list's indices are read straight into triangles; strips and fans
        // go through the flat sequence.
        let mut indices: Vec<[u32; 3]> = match (mode, &idx_acc) {
            (Mode::Triangles, Some(a)) => self.index_groups::<3>(a, n)?,
            (Mode::Triangles, None) => (0..(n / 3) as u32)
                .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
                .collect(),
            _ => {
                let seq: Vec<[u32; 1]> = match &idx_acc {
                    Some(a) => self.index_groups::<1>(a, n)?,
                    None => (0..n as u32).map(|i| [i]).collect(),
                };
                let flat = seq.as_flattened();
                let mut tris = Vec::with_capacity(flat.len().saturating_sub(2));
                if mode == Mode::TriangleStrip {
                    tris.extend((0..flat.len().saturating_sub(2)).map(|i| {
                        if i % 2 == 0 {
                            [flat[i], flat[i + 1], flat[i + 2]]
                        } else {
                            [flat[i], flat[i + 2], flat[i + 1]]
                        }
                    }));
                } else {
                    tris.extend(
                        (0..flat.len().saturating_sub(2))
                            .map(|i| [flat[i + 1], flat[i + 2], flat[0]]),
                    );
                }
                tris.retain(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
                tris
            }
        };
        if det < 0.0 {
            for t in &mut indices {
                t.swap(1, 2);
            }
        }

        let identity = *m == DMat4::IDENTITY;
        let scene = |p: DVec3| {
            let s = to_scene(p.to_array(), up);
            [s[0] as f32, s[1] as f32, s[2] as f32]
        };
        // Converted in place: one array per attribute, at its final size.
        let mut positions = self.floats::<3>(&pos_acc, "POSITION", Dimensions::Vec3)?;
        for p in &mut positions {
            let q = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            // Skipping the product keeps the identity case bit-exact (−0.0 included).
            *p = scene(if identity { q } else { m.transform_point3(q) });
        }
        let normal_m = linear.inverse().transpose();
        let mut normals = self.attribute::<3>(prim, Semantic::Normals, n, Dimensions::Vec3)?;
        // Quantized normals (KHR_mesh_quantization) are only near unit length.
        let quantized = prim
            .get(&Semantic::Normals)
            .is_some_and(|a| a.data_type() != DataType::F32);
        for q in normals.iter_mut().flatten() {
            let d = DVec3::new(q[0] as f64, q[1] as f64, q[2] as f64);
            *q = if identity && !quantized {
                scene(d)
            } else {
                scene((normal_m * d).normalize_or_zero())
            };
        }
        let mut uv0 = self.attribute::<2>(prim, Semantic::TexCoords(0), n, Dimensions::Vec2)?;
        let mut uv1 = self.attribute::<2>(prim, Semantic::TexCoords(1), n, Dimensions::Vec2)?;
        // KHR_texture_transform on the base color texture is baked into the UV set it
        // reads, since our materials carry no texture transform.
        if let Some(info) = prim
            .material()
            .pbr_metallic_roughness()
            .base_color_texture()
            && let Some(tt) = info.texture_transform()
        {
            let set = match tt.tex_coord().unwrap_or(info.tex_coord()) {
                0 => uv0.as_mut(),
                1 => uv1.as_mut(),
                _ => None,
            };
            let ([ox, oy], r, [sx, sy]) = (tt.offset(), tt.rotation(), tt.scale());
            let (sin, cos) = (r as f64).sin_cos();
            for uv in set.into_iter().flatten() {
                let (u, v) = (uv[0] as f64 * sx as f64, uv[1] as f64 * sy as f64);
                *uv = [
                    (cos * u + sin * v + ox as f64) as f32,
                    (-sin * u + cos * v + oy as f64) as f32,
                ];
            }
        }
        let colors = self.colors(prim, n)?;
        Ok(Some(Primitive {
            positions,
            normals,
            uv0,
            uv1,
            colors,
            indices,
            material: prim.material().index(),
        }))
    }
}
