//! What a tileset's content files hold, read by their bytes: the kind sniffed from the
//! first bytes, whether a mesh content has any triangles (a tile without any is carried
//! through), the legacy `b3dm` wrapper unwrapped, a root translation folded out of a GLB,
//! and image placeholders for contents whose images are not needed.

use super::*;

pub(super) enum Sniffed {
    Mesh(ContentKind),
    Tileset,
    /// Content that is not a mesh (points, instances, vectors, composites), by magic.
    Carried(String),
}

/// What a content file holds, by its first bytes.
pub(super) fn sniff(path: &Path) -> Result<Sniffed> {
    use std::io::Read;
    let mut head = [0u8; 4];
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
    let head = &head[..n];
    match head {
        b"glTF" => Ok(Sniffed::Mesh(ContentKind::Glb)),
        b"b3dm" => Ok(Sniffed::Mesh(ContentKind::B3dm)),
        b"i3dm" | b"pnts" | b"cmpt" | b"vctr" | b"geom" => Ok(Sniffed::Carried(format!(
            "{} content",
            String::from_utf8_lossy(head)
        ))),
        _ if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("gltf")) =>
        {
            Ok(Sniffed::Mesh(ContentKind::Gltf))
        }
        _ if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json")) =>
        {
            Ok(Sniffed::Tileset)
        }
        _ => Err(fmt(
            path,
            format!(
                "unknown content (magic {:?}; expected glTF, b3dm or a tileset JSON)",
                String::from_utf8_lossy(head)
            ),
        )),
    }
}

/// Whether a mesh content has a triangle primitive (mode 4, 5, 6 or none given), from its
/// glTF JSON alone (a GLB's or b3dm's JSON chunk, [`crate::mesh::compress::gltf_json`]:
/// the buffers are not read). Content that cannot be classified here (`None`) counts as a
/// mesh: reading it then fails with the reader's own error, naming the file.
pub(super) fn has_triangles(json: Option<&Value>) -> bool {
    let Some(j) = json else {
        return true;
    };
    let mut prims = j
        .get("meshes")
        .and_then(|m| m.as_array())
        .into_iter()
        .flatten()
        .filter_map(|m| m.get("primitives").and_then(|p| p.as_array()))
        .flatten()
        .peekable();
    // A glTF without meshes at all is left to the reader's "no triangles" error.
    prims.peek().is_none()
        || prims.any(|p| matches!(p.get("mode").and_then(|m| m.as_u64()), None | Some(4..=6)))
}

/// The GLB inside a `b3dm` and its `RTC_CENTER`.
pub fn unwrap_b3dm<'a>(bytes: &'a [u8], path: &Path) -> Result<(&'a [u8], Option<DVec3>)> {
    let bad = |m: String| fmt(path, format!("damaged b3dm: {m}"));
    if bytes.len() < 28 || &bytes[..4] != b"b3dm" {
        return Err(bad(format!(
            "{} bytes, shorter than the 28-byte header or no \"b3dm\" magic",
            bytes.len()
        )));
    }
    let u = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes")) as u64;
    let version = u(4);
    if version != 1 {
        return Err(bad(format!("version {version}, expected 1")));
    }
    let total = u(8);
    if total > bytes.len() as u64 || total < 28 {
        return Err(bad(format!(
            "header says {total} bytes, the file has {}",
            bytes.len()
        )));
    }
    let (ftj, ftb, btj, btb) = (u(12), u(16), u(20), u(24));
    // Pre-1.0 headers were 20 or 24 bytes long: their GLB magic lands in these fields.
    if btj >= 570_425_344 || btb >= 570_425_344 {
        return Err(bad(
            "legacy (pre-1.0) b3dm header: convert it with 3d-tiles-tools upgrade".into(),
        ));
    }
    let glb_start = 28 + ftj + ftb + btj + btb;
    if glb_start > total {
        return Err(bad(format!(
            "feature/batch tables ({} bytes) run past the end ({total} bytes)",
            glb_start - 28
        )));
    }
    let mut rtc = None;
    if ftj > 0 {
        let ft: Value = serde_json::from_slice(&bytes[28..(28 + ftj) as usize])
            .map_err(|e| bad(format!("feature table JSON: {e}")))?;
        if let Some(r) = ft.get("RTC_CENTER") {
            let c = if let Some(off) = r.get("byteOffset").and_then(|o| o.as_u64()) {
                let start = 28 + ftj + off;
                if off + 12 > ftb {
                    return Err(bad(
                        "RTC_CENTER lies outside the feature table binary".into()
                    ));
                }
                let f = |k: u64| {
                    let i = (start + 4 * k) as usize;
                    f32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes")) as f64
                };
                [f(0), f(1), f(2)]
            } else {
                numbers(r, "RTC_CENTER", path, "feature table")?
            };
            if c.iter().any(|v| !v.is_finite()) {
                return Err(bad("non-finite RTC_CENTER".into()));
            }
            rtc = Some(DVec3::from_array(c));
        }
    }
    let glb = &bytes[glb_start as usize..total as usize];
    if !glb.starts_with(b"glTF") {
        return Err(bad("no GLB after the feature and batch tables".into()));
    }
    Ok((glb, rtc))
}

/// GLB bytes without the common translation of the scene's root nodes, and that
/// translation in the tile frame, when its vertical part is large enough (> 1 km) to cost
/// f32 positions precision; `None` otherwise (the reader's origin rule is exact then).
pub(super) fn strip_root_translation(bytes: &[u8], up: UpAxis) -> Option<(Vec<u8>, DVec3)> {
    if bytes.len() < 20 || !bytes.starts_with(b"glTF") || &bytes[16..20] != b"JSON" {
        return None;
    }
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().ok()?) as usize;
    let end = 20usize.checked_add(json_len)?;
    let mut v: Value = serde_json::from_slice(bytes.get(20..end)?).ok()?;
    let scene = v.get("scene").and_then(|s| s.as_u64()).unwrap_or(0) as usize;
    let roots: Vec<usize> = v
        .pointer(&format!("/scenes/{scene}/nodes"))?
        .as_array()?
        .iter()
        .map(|n| n.as_u64().map(|n| n as usize))
        .collect::<Option<_>>()?;
    let mut common: Option<[f64; 3]> = None;
    for &n in &roots {
        let node = v.pointer(&format!("/nodes/{n}"))?;
        if node.get("matrix").is_some() {
            return None;
        }
        let t: [f64; 3] = match node.get("translation") {
            Some(t) => serde_json::from_value(t.clone()).ok()?,
            None => [0.0; 3],
        };
        if common.is_some_and(|c| c != t) {
            return None;
        }
        common = Some(t);
    }
    let t = DVec3::from_array(crate::mesh::to_scene(common?, up));
    if t.z.abs() <= 1000.0 {
        return None;
    }
    for &n in &roots {
        v.pointer_mut(&format!("/nodes/{n}"))?
            .as_object_mut()?
            .remove("translation");
    }
    Some((with_json(bytes, end, &v)?, t))
}

/// The GLB `bytes` (header checked by the caller, JSON chunk ending at `end`) with its JSON
/// chunk replaced by `v`, padded to 4 bytes; the chunks after it are kept as they are.
pub(super) fn with_json(bytes: &[u8], end: usize, v: &Value) -> Option<Vec<u8>> {
    let mut json = serde_json::to_vec(v).ok()?;
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let rest = bytes.get(end..)?;
    let total = u32::try_from(12 + 8 + json.len() + rest.len()).ok()?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend_from_slice(&bytes[..8]);
    out.extend_from_slice(&total.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(rest);
    Some(out)
}

/// (width, height) of each image of a content, by image index.
pub type ImageSizes = Vec<(u32, u32)>;

/// A 1 × 1 white PNG.
pub(super) const PLACEHOLDER_PNG: &str = "data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAAC0lEQVR4nGP4DwQACfsD/fteaysAAAAASUVORK5CYII=";

/// A GLB whose images, all embedded in its binary chunk, are replaced by
/// [`PLACEHOLDER_PNG`], with the images' sizes read from their headers; `None` when the
/// bytes are not such a GLB or an image cannot be sized that way (the caller then reads
/// the content in full, where any error is reported).
pub(super) fn placeholder_images(bytes: &[u8]) -> Option<(Vec<u8>, ImageSizes)> {
    if bytes.len() < 20 || !bytes.starts_with(b"glTF") || &bytes[16..20] != b"JSON" {
        return None;
    }
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().ok()?) as usize;
    let end = 20usize.checked_add(json_len)?;
    let mut v: Value = serde_json::from_slice(bytes.get(20..end)?).ok()?;
    let images = v.get("images")?.as_array()?.clone();
    if images.is_empty() {
        return None;
    }
    // The binary chunk: buffer 0 without a URI.
    let bin_len = u32::from_le_bytes(bytes.get(end..end + 4)?.try_into().ok()?) as usize;
    if bytes.get(end + 4..end + 8)? != b"BIN\0" {
        return None;
    }
    let bin = bytes.get(end + 8..(end + 8).checked_add(bin_len)?)?;
    let mut sizes = vec![];
    let mut placeholders = vec![];
    for img in &images {
        let bv = img.get("bufferView")?.as_u64()? as usize;
        let view = v.pointer(&format!("/bufferViews/{bv}"))?;
        if view.get("buffer").and_then(|b| b.as_u64()) != Some(0)
            || v.pointer("/buffers/0/uri").is_some()
        {
            return None;
        }
        let off = view.get("byteOffset").map_or(Some(0), |o| o.as_u64())? as usize;
        let len = view.get("byteLength")?.as_u64()? as usize;
        let data = bin.get(off..off.checked_add(len)?)?;
        // A KTX2 image is sized from its header: a geometry pass never transcodes it.
        let dims = match crate::mesh::decode::ktx2::dimensions(data) {
            Some(d) => d,
            None => image::ImageReader::new(std::io::Cursor::new(data))
                .with_guessed_format()
                .ok()?
                .into_dimensions()
                .ok()?,
        };
        sizes.push(dims);
        let mut p = json!({ "uri": PLACEHOLDER_PNG });
        if let Some(n) = img.get("name") {
            p["name"] = n.clone();
        }
        placeholders.push(p);
    }
    v["images"] = Value::Array(placeholders);
    Some((with_json(bytes, end, &v)?, sizes))
}
