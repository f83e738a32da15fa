//! GLB writer: a [`Mesh`] out as one binary glTF 2.0 file, Y-up, with the f64 origin as the
//! root node's translation and textures embedded as PNG.
//!
//! Layout: root node `origin` (translation = [`Mesh::origin`] in glTF axes) → child node
//! `mesh` → one mesh holding every primitive. Each attribute gets its own tightly packed,
//! 4-byte aligned bufferView (f32 POSITION with min/max, NORMAL, TEXCOORD_0/1, COLOR_0 as
//! float VEC4, u32 indices). The axis change is a permutation with one negation, exact in
//! f32, and the origin is written as an f64 JSON number, so reading the file back with
//! [`super::gltf_read`] gives the same [`Mesh`] bit for bit. Primitives without triangles
//! are left out (glTF has no empty accessors).
//!
//! With [`Compression::Meshopt`] the same accessors are written, their bufferViews
//! compressed by [`super::compress`] (lossless: the read-back is still bit for bit).

use super::compress::{self, Compression};
use super::{Mesh, Wrap, from_scene};
use crate::error::{Error, Result};
use image::RgbaImage;
use serde_json::{Value, json};
use std::path::Path;

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

/// Encodes `mesh` as GLB bytes (after [`Mesh::validate`]).
pub fn to_bytes(mesh: &Mesh) -> Result<Vec<u8>> {
    to_bytes_with(mesh, Compression::None)
}

/// [`to_bytes`] with the geometry stored as `compression` says.
pub fn to_bytes_with(mesh: &Mesh, compression: Compression) -> Result<Vec<u8>> {
    encode(mesh, Path::new("<GLB output>"), compression)
}

/// Writes `mesh` to `path` atomically.
pub fn write(path: &Path, mesh: &Mesh) -> Result<()> {
    write_with(path, mesh, Compression::None)
}

/// [`write`] with the geometry stored as `compression` says.
pub fn write_with(path: &Path, mesh: &Mesh, compression: Compression) -> Result<()> {
    let bytes = encode(mesh, path, compression)?;
    crate::fsx::write_bytes_atomic(path, &bytes)
}

fn wrap_code(w: Wrap) -> u32 {
    match w {
        Wrap::Repeat => 10497,
        Wrap::ClampToEdge => 33071,
        Wrap::MirroredRepeat => 33648,
    }
}

/// Binary chunk under construction plus its bufferViews and accessors.
#[derive(Default)]
struct Bin {
    data: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    /// Set when the geometry views are meshopt-compressed.
    meshopt: Option<compress::Meshopt>,
}

impl Bin {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
        let mut v = json!({
            "buffer": 0,
            "byteOffset": self.data.len(),
            "byteLength": bytes.len(),
        });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.data.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// A vertex attribute view: plain, or meshopt-compressed (ATTRIBUTES mode).
    fn vertex_view<T>(&mut self, items: &[T], bytes: &[u8]) -> std::result::Result<usize, String> {
        let Some(m) = self.meshopt.as_mut() else {
            return Ok(self.view(bytes, Some(ARRAY_BUFFER)));
        };
        let encoded = compress::encode_vertices(items)?;
        let (stride, count) = (size_of::<T>(), items.len());
        let v = m.view(&mut self.data, &encoded, bytes.len(), count, Some(stride));
        self.views.push(v);
        Ok(self.views.len() - 1)
    }

    fn floats<const N: usize>(
        &mut self,
        items: &[[f32; N]],
        with_bounds: bool,
    ) -> std::result::Result<usize, String> {
        let mut bytes = Vec::with_capacity(items.len() * N * 4);
        for it in items {
            for c in it {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        let view = self.vertex_view(items, &bytes)?;
        let ty = match N {
            2 => "VEC2",
            3 => "VEC3",
            _ => "VEC4",
        };
        let mut acc = json!({
            "bufferView": view,
            "componentType": FLOAT,
            "count": items.len(),
            "type": ty,
        });
        if with_bounds {
            let mut lo = [f32::INFINITY; N];
            let mut hi = [f32::NEG_INFINITY; N];
            for it in items {
                for k in 0..N {
                    lo[k] = lo[k].min(it[k]);
                    hi[k] = hi[k].max(it[k]);
                }
            }
            acc["min"] = json!(lo.as_slice());
            acc["max"] = json!(hi.as_slice());
        }
        self.accessors.push(acc);
        Ok(self.accessors.len() - 1)
    }

    /// The indices of a primitive with `vertices` vertices (plain, or meshopt INDICES).
    fn indices(
        &mut self,
        tris: &[[u32; 3]],
        vertices: usize,
    ) -> std::result::Result<usize, String> {
        let mut bytes = Vec::with_capacity(tris.len() * 12);
        for t in tris {
            for i in t {
                bytes.extend_from_slice(&i.to_le_bytes());
            }
        }
        let view = match self.meshopt.as_mut() {
            None => self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER)),
            Some(m) => {
                let encoded = compress::encode_indices(tris, vertices)?;
                let n = tris.len() * 3;
                let v = m.view(&mut self.data, &encoded, bytes.len(), n, None);
                self.views.push(v);
                self.views.len() - 1
            }
        };
        self.accessors.push(json!({
            "bufferView": view,
            "componentType": UNSIGNED_INT,
            "count": tris.len() * 3,
            "type": "SCALAR",
        }));
        Ok(self.accessors.len() - 1)
    }
}

/// PNG bytes of an RGBA8 image; opaque images are stored as RGB (decoding back to RGBA8
/// restores alpha 255, so nothing is lost).
fn png_bytes(img: &RgbaImage, ctx: &Path) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut out = Vec::new();
    let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
    let opaque = img.pixels().all(|p| p[3] == 255);
    let result = if opaque {
        let rgb: Vec<u8> = img
            .as_raw()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        enc.write_image(
            &rgb,
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
    } else {
        enc.write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgba8,
        )
    };
    result.map_err(|e| Error::format(ctx, format!("PNG encoding failed: {e}")))?;
    Ok(out)
}

/// Writes `mesh` to `path` atomically, the same bytes as [`write`], without holding the
/// whole file in memory a second time: the GLB header, JSON chunk and binary chunk go to
/// the file one after the other (what [`to_bytes`] returns is their concatenation).
pub fn write_streamed(path: &Path, mesh: &Mesh) -> Result<()> {
    write_streamed_with(path, mesh, Compression::None)
}

/// [`write_streamed`] with the geometry stored as `compression` says.
pub fn write_streamed_with(path: &Path, mesh: &Mesh, compression: Compression) -> Result<()> {
    let parts = encode_parts(mesh, path, compression)?;
    crate::fsx::write_atomic(path, |w| write_parts(w, &parts))
}

fn encode(mesh: &Mesh, ctx: &Path, compression: Compression) -> Result<Vec<u8>> {
    let parts = encode_parts(mesh, ctx, compression)?;
    let (header, json_bytes, bin) = &parts;
    let mut out = Vec::with_capacity(header.len() + json_bytes.len() + 8 + bin.len());
    write_parts(&mut out, &parts).expect("writing to a Vec cannot fail");
    Ok(out)
}

/// The file from [`encode_parts`]' pieces: header and JSON chunk, then the BIN chunk's
/// header and data.
fn write_parts(
    w: &mut (impl std::io::Write + ?Sized),
    (header, json_bytes, bin): &([u8; 20], Vec<u8>, Vec<u8>),
) -> std::io::Result<()> {
    w.write_all(header)?;
    w.write_all(json_bytes)?;
    w.write_all(&(bin.len() as u32).to_le_bytes())?;
    w.write_all(b"BIN\0")?;
    w.write_all(bin)
}

/// The GLB in parts: the 20 header bytes up to the JSON chunk's data, the padded JSON
/// chunk data, the padded binary chunk data.
fn encode_parts(
    mesh: &Mesh,
    ctx: &Path,
    compression: Compression,
) -> Result<([u8; 20], Vec<u8>, Vec<u8>)> {
    mesh.validate(ctx)?;
    let mut bin = Bin::default();
    match compression {
        Compression::None => {}
        Compression::Meshopt => bin.meshopt = Some(compress::Meshopt::default()),
        Compression::Draco => {
            return Err(Error::invalid(format!(
                "{}: Draco output is not written yet (only read): use meshopt or none",
                ctx.display()
            )));
        }
    }
    let enc_err = |e: String| Error::format(ctx, format!("meshopt encoding failed: {e}"));

    let mut prims = Vec::new();
    for p in mesh.primitives.iter().filter(|p| !p.indices.is_empty()) {
        // Scene (x, y, z) → glTF (x, z, −y): exact in f32.
        let pos: Vec<[f32; 3]> = p.positions.iter().map(|v| [v[0], v[2], -v[1]]).collect();
        let mut attrs = serde_json::Map::new();
        let acc = bin.floats(&pos, true).map_err(enc_err)?;
        attrs.insert("POSITION".into(), json!(acc));
        if let Some(n) = &p.normals {
            let n: Vec<[f32; 3]> = n.iter().map(|v| [v[0], v[2], -v[1]]).collect();
            let acc = bin.floats(&n, false).map_err(enc_err)?;
            attrs.insert("NORMAL".into(), json!(acc));
        }
        if let Some(uv) = &p.uv0 {
            let acc = bin.floats(uv, false).map_err(enc_err)?;
            attrs.insert("TEXCOORD_0".into(), json!(acc));
        }
        if let Some(uv) = &p.uv1 {
            let acc = bin.floats(uv, false).map_err(enc_err)?;
            attrs.insert("TEXCOORD_1".into(), json!(acc));
        }
        if let Some(c) = &p.colors {
            let acc = bin.floats(c, false).map_err(enc_err)?;
            attrs.insert("COLOR_0".into(), json!(acc));
        }
        let mut prim = json!({
            "attributes": attrs,
            "indices": bin.indices(&p.indices, p.positions.len()).map_err(enc_err)?,
            "mode": 4,
        });
        if let Some(m) = p.material {
            prim["material"] = json!(m);
        }
        prims.push(prim);
    }

    let mut images = Vec::new();
    for (i, t) in mesh.images.iter().enumerate() {
        let png = png_bytes(&t.image, ctx)?;
        let mut img = json!({ "bufferView": bin.view(&png, None), "mimeType": "image/png" });
        if let Some(n) = &t.name {
            img["name"] = json!(n);
        }
        debug_assert_eq!(images.len(), i);
        images.push(img);
    }

    // One sampler per wrap pair and one texture per (image, sampler), shared by materials.
    let mut samplers: Vec<(Wrap, Wrap)> = Vec::new();
    let mut textures: Vec<(usize, usize)> = Vec::new();
    let mut materials = Vec::new();
    for m in &mesh.materials {
        let mut pbr = json!({
            "baseColorFactor": m.base_color_factor,
            "metallicFactor": 0.0,
            "roughnessFactor": 1.0,
        });
        if let Some(t) = &m.base_color_texture {
            let s = match samplers.iter().position(|&w| w == (t.wrap_s, t.wrap_t)) {
                Some(s) => s,
                None => {
                    samplers.push((t.wrap_s, t.wrap_t));
                    samplers.len() - 1
                }
            };
            let tex = match textures.iter().position(|&x| x == (t.image, s)) {
                Some(x) => x,
                None => {
                    textures.push((t.image, s));
                    textures.len() - 1
                }
            };
            pbr["baseColorTexture"] = json!({ "index": tex, "texCoord": t.tex_coord });
        }
        let mut mat = json!({ "pbrMetallicRoughness": pbr, "doubleSided": m.double_sided });
        if let Some(n) = &m.name {
            mat["name"] = json!(n);
        }
        materials.push(mat);
    }

    let t = from_scene(mesh.origin, super::UpAxis::Y);
    let mut root = json!({
        "asset": { "version": "2.0", "generator": "deocclude" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [
            { "name": "origin", "translation": t, "children": [1] },
            { "name": "mesh", "mesh": 0 },
        ],
        "meshes": [{ "primitives": prims }],
    });
    let obj = root.as_object_mut().expect("root is an object");
    if !materials.is_empty() {
        obj.insert("materials".into(), Value::Array(materials));
    }
    if !textures.is_empty() {
        let tex: Vec<Value> = textures
            .iter()
            .map(|&(image, sampler)| json!({ "source": image, "sampler": sampler }))
            .collect();
        let smp: Vec<Value> = samplers
            .iter()
            .map(|&(s, t)| json!({ "wrapS": wrap_code(s), "wrapT": wrap_code(t) }))
            .collect();
        obj.insert("textures".into(), Value::Array(tex));
        obj.insert("samplers".into(), Value::Array(smp));
    }
    if !images.is_empty() {
        obj.insert("images".into(), Value::Array(images));
    }
    while !bin.data.len().is_multiple_of(4) {
        bin.data.push(0);
    }
    let mut buffers = vec![json!({ "byteLength": bin.data.len() })];
    if let Some(m) = &bin.meshopt {
        buffers.push(m.fallback_buffer());
        // Required: the fallback buffer has no bytes to fall back on.
        obj.insert("extensionsUsed".into(), json!([compress::MESHOPT]));
        obj.insert("extensionsRequired".into(), json!([compress::MESHOPT]));
    }
    obj.insert("buffers".into(), Value::Array(buffers));
    obj.insert(
        "bufferViews".into(),
        Value::Array(std::mem::take(&mut bin.views)),
    );
    obj.insert(
        "accessors".into(),
        Value::Array(std::mem::take(&mut bin.accessors)),
    );
    if let Some(e) = &mesh.extras {
        obj.insert("extras".into(), e.clone());
    }

    let mut json_bytes =
        serde_json::to_vec(&root).map_err(|e| Error::format(ctx, format!("JSON: {e}")))?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() as u64 + 8 + bin.data.len() as u64;
    if total > u32::MAX as u64 {
        return Err(Error::format(
            ctx,
            format!("mesh needs {total} bytes, more than a GLB can hold (4 GiB)"),
        ));
    }
    let mut header = [0u8; 20];
    header[0..4].copy_from_slice(b"glTF");
    header[4..8].copy_from_slice(&2u32.to_le_bytes());
    header[8..12].copy_from_slice(&(total as u32).to_le_bytes());
    header[12..16].copy_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    header[16..20].copy_from_slice(b"JSON");
    Ok((header, json_bytes, bin.data))
}
