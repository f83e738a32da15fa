//! What the glTF reader does with extensions: which it reads, which it refuses by name,
//! and the decoders of the compressed and extended forms real exporters write
//! (`docs/3d-tiles.md` has the table).
//!
//! The `gltf` crate refuses every `extensionsRequired` entry it does not know and requires
//! a texture `source`, so the reader checks extensions here first ([`check`]) and hands the
//! crate a rewritten JSON ([`rewrite_for_parser`]): `extensionsRequired` removed (already
//! checked) and each texture's `source` set to the image we will decode. The bytes
//! themselves are decoded by the submodules: [`meshopt`] (compressed bufferViews),
//! [`draco`] (compressed primitives), [`quantize`] (which integer accessors
//! `KHR_mesh_quantization` allows), [`instancing`] (`EXT_mesh_gpu_instancing`), [`ktx2`]
//! (`KHR_texture_basisu` images).

pub(crate) mod draco;
pub(crate) mod instancing;
pub mod ktx2;
pub(crate) mod meshopt;
pub(crate) mod quantize;

use serde_json::Value;

/// Extensions whose data is decoded or honoured in full.
pub const READ: &[&str] = &[
    "KHR_draco_mesh_compression",
    "EXT_meshopt_compression",
    "KHR_meshopt_compression",
    "KHR_mesh_quantization",
    "EXT_mesh_gpu_instancing",
    "EXT_texture_webp",
    "KHR_texture_basisu",
    "KHR_texture_transform",
    "KHR_materials_emissive_strength",
    "KHR_node_visibility",
];

/// Image extensions we cannot decode, read through the texture's PNG/JPEG `source`
/// fallback. Allowed even when required: a file whose base color texture has no fallback is
/// refused at that texture, naming the extension.
pub const FALLBACK_ONLY: &[(&str, &str)] = &[("MSFT_texture_dds", "image/vnd-ms.dds")];

/// The MIME type of `KHR_texture_basisu` images.
pub const KTX2_MIME: &str = "image/ktx2";

/// Extensions that change neither geometry nor base colour: ignored when required too
/// (materials, lights, metadata, physics; what a top-down colour and height render does not
/// use).
pub const IGNORED: &[&str] = &[
    "KHR_materials_unlit",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_clearcoat",
    "KHR_materials_sheen",
    "KHR_materials_specular",
    "KHR_materials_ior",
    "KHR_materials_transmission",
    "KHR_materials_volume",
    "KHR_materials_iridescence",
    "KHR_materials_anisotropy",
    "KHR_materials_dispersion",
    "KHR_materials_variants",
    "KHR_lights_punctual",
    "EXT_lights_image_based",
    "KHR_xmp_json_ld",
    "KHR_animation_pointer",
    "EXT_mesh_features",
    "EXT_structural_metadata",
    "EXT_instance_features",
    "CESIUM_primitive_outline",
    "MSFT_lod",
    "KHR_physics_rigid_bodies",
    "KHR_implicit_shapes",
    "KHR_node_selectability",
    "KHR_node_hoverability",
];

fn known(name: &str) -> bool {
    READ.contains(&name) || IGNORED.contains(&name) || FALLBACK_ONLY.iter().any(|(e, _)| *e == name)
}

fn ext_names(v: Option<&Value>) -> impl Iterator<Item = &str> {
    v.and_then(|e| e.get("extensions"))
        .and_then(Value::as_object)
        .into_iter()
        .flat_map(|o| o.keys().map(String::as_str))
}

/// Refuses, by name, every `extensionsRequired` entry we neither read nor may ignore, and
/// every unknown extension on an object that carries geometry (node, mesh, primitive,
/// accessor, bufferView, buffer): ignoring one of those could move, drop or garble
/// triangles in silence. The message is the whole reason, without the file's path.
pub fn check(raw: &Value) -> Result<(), String> {
    let required: Vec<&str> = raw
        .get("extensionsRequired")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .filter_map(Value::as_str)
        .collect();
    let refused: Vec<&str> = required.iter().copied().filter(|e| !known(e)).collect();
    if !refused.is_empty() {
        return Err(format!(
            "requires the glTF extension{} {} (extensionsRequired), which deocclude does not read \
             (it reads {})",
            if refused.len() > 1 { "s" } else { "" },
            refused.join(", "),
            READ.join(", ")
        ));
    }
    let arr = |k: &str| {
        raw.get(k)
            .and_then(Value::as_array)
            .map_or(&[][..], Vec::as_slice)
    };
    let mut objects: Vec<(String, &Value)> = Vec::new();
    for k in ["nodes", "meshes", "accessors", "bufferViews", "buffers"] {
        let what = k.trim_end_matches('s');
        objects.extend(
            arr(k)
                .iter()
                .enumerate()
                .map(|(i, v)| (format!("{what} {i}"), v)),
        );
    }
    for (mi, m) in arr("meshes").iter().enumerate() {
        let prims = m.get("primitives").and_then(Value::as_array);
        for (pi, p) in prims.into_iter().flatten().enumerate() {
            objects.push((format!("mesh {mi} primitive {pi}"), p));
        }
    }
    for (what, v) in objects {
        if let Some(e) = ext_names(Some(v)).find(|e| !known(e)) {
            return Err(format!(
                "{what} uses the glTF extension {e}, which may change the geometry and which \
                 deocclude does not read"
            ));
        }
    }
    Ok(())
}

/// The MIME type of an image, from `mimeType` or, for a URI, its file extension.
pub(crate) fn image_mime(img: &Value) -> Option<String> {
    if let Some(m) = img.get("mimeType").and_then(Value::as_str) {
        return Some(m.to_string());
    }
    let uri = img.get("uri").and_then(Value::as_str)?;
    if let Some(rest) = uri.strip_prefix("data:") {
        return rest.split([';', ',']).next().map(str::to_string);
    }
    let ext = uri.rsplit('.').next()?.to_ascii_lowercase();
    Some(
        match ext.as_str() {
            "png" => "image/png",
            "jpg" | "jpeg" => "image/jpeg",
            "webp" => "image/webp",
            "ktx2" => KTX2_MIME,
            "dds" => "image/vnd-ms.dds",
            _ => return None,
        }
        .to_string(),
    )
}

/// Whether images of this MIME type are decoded.
pub(crate) fn decodable(mime: &str) -> bool {
    matches!(mime, "image/png" | "image/jpeg" | "image/webp")
}

/// The extension that brings images of this MIME type, for errors.
pub(crate) fn image_extension(mime: &str) -> Option<&'static str> {
    if mime == "image/webp" {
        return Some("EXT_texture_webp");
    }
    if mime == KTX2_MIME {
        return Some(ktx2::NAME);
    }
    FALLBACK_ONLY
        .iter()
        .find(|(_, m)| *m == mime)
        .map(|(e, _)| *e)
}

/// The image a texture is read from: its `EXT_texture_webp` source (decoded), else its own
/// `source` (the PNG/JPEG fallback of a KTX2/DDS texture: the encoder's input, not
/// re-quantized to GPU blocks), else its KTX2 source (decoded), else the source of an image
/// extension we cannot decode (refused later, by name, if a base colour uses it).
pub(crate) fn texture_source(tex: &Value) -> Option<u64> {
    let ext = |name: &str| {
        tex.get("extensions")
            .and_then(|e| e.get(name))
            .and_then(|e| e.get("source"))
            .and_then(Value::as_u64)
    };
    ext("EXT_texture_webp")
        .or_else(|| tex.get("source").and_then(Value::as_u64))
        .or_else(|| ext(ktx2::NAME))
        .or_else(|| FALLBACK_ONLY.iter().find_map(|(e, _)| ext(e)))
}

/// The accessors of Draco-compressed primitives that have no bufferView, each with the
/// Draco bufferView of its primitive.
fn draco_accessors(raw: &Value) -> Vec<(usize, u64)> {
    let mut out = Vec::new();
    let meshes = raw.get("meshes").and_then(Value::as_array);
    let prims = meshes
        .into_iter()
        .flatten()
        .filter_map(|m| m.get("primitives").and_then(Value::as_array))
        .flatten();
    for p in prims {
        let Some(ext) = p.get("extensions").and_then(|e| e.get(draco::NAME)) else {
            continue;
        };
        let Some(view) = ext.get("bufferView").and_then(Value::as_u64) else {
            continue;
        };
        let attrs = p.get("attributes").and_then(Value::as_object);
        // Only the attributes the stream carries: another one without a view is zeros.
        let coded = ext.get("attributes").and_then(Value::as_object);
        let accs = attrs
            .into_iter()
            .flatten()
            .filter(|(k, _)| coded.is_some_and(|c| c.contains_key(*k)))
            .map(|(_, v)| v)
            .chain(p.get("indices"))
            .filter_map(Value::as_u64);
        for a in accs {
            let no_view = raw
                .get("accessors")
                .and_then(|v| v.get(a as usize))
                .is_some_and(|acc| acc.get("bufferView").is_none());
            if no_view {
                out.push((a as usize, view));
            }
        }
    }
    out
}

/// The JSON the `gltf` crate parses, when it must differ from the file's: without
/// `extensionsRequired` (checked by [`check`]), with each texture's `source` set to
/// [`texture_source`], and with the accessors of Draco primitives pointing at their Draco
/// bufferView (the parser wants a view; the reader reads their decoded bytes instead).
/// `None` when the file's JSON can be parsed as it is.
pub fn rewrite_for_parser(raw: &Value) -> Option<Vec<u8>> {
    let draco = draco_accessors(raw);
    let has_required = !draco.is_empty()
        || raw
            .get("extensionsRequired")
            .and_then(Value::as_array)
            .is_some_and(|a| !a.is_empty());
    let textures = raw.get("textures").and_then(Value::as_array);
    let retarget = textures.into_iter().flatten().any(|t| {
        let src = t.get("source").and_then(Value::as_u64);
        texture_source(t).is_some() && texture_source(t) != src
    });
    if !has_required && !retarget {
        return None;
    }
    let mut out = raw.clone();
    if let Some(o) = out.as_object_mut() {
        o.remove("extensionsRequired");
    }
    if let Some(ts) = out.get_mut("textures").and_then(Value::as_array_mut) {
        for t in ts {
            if let Some(s) = texture_source(t)
                && let Some(o) = t.as_object_mut()
            {
                o.insert("source".into(), Value::from(s));
            }
        }
    }
    if let Some(accs) = out.get_mut("accessors").and_then(Value::as_array_mut) {
        for (a, view) in draco {
            if let Some(o) = accs.get_mut(a).and_then(Value::as_object_mut) {
                o.insert("bufferView".into(), Value::from(view));
            }
        }
    }
    serde_json::to_vec(&out).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn every_unknown_required_extension_is_named() {
        let raw = json!({"extensionsRequired": ["KHR_mesh_quantization", "EXT_foo", "EXT_bar"]});
        let e = check(&raw).unwrap_err();
        assert!(e.contains("EXT_foo, EXT_bar"), "{e}");
        assert!(!e.contains("requires the glTF extensions KHR_mesh"), "{e}");
        assert!(check(&json!({"extensionsRequired": ["KHR_draco_mesh_compression"]})).is_ok());
    }

    #[test]
    fn an_unknown_extension_on_geometry_is_refused_when_only_used() {
        let raw = json!({"meshes": [{"primitives": [{"attributes": {},
            "extensions": {"KHR_gaussian_splatting": {}}}]}]});
        let e = check(&raw).unwrap_err();
        assert!(e.contains("mesh 0 primitive 0") && e.contains("KHR_gaussian_splatting"));
        // Metadata on a primitive is not geometry.
        let raw = json!({"meshes": [{"primitives": [{"attributes": {},
            "extensions": {"EXT_mesh_features": {}}}]}]});
        assert!(check(&raw).is_ok());
    }

    #[test]
    fn textures_take_webp_else_the_fallback() {
        let webp = json!({"extensions": {"EXT_texture_webp": {"source": 1}}, "source": 0});
        assert_eq!(texture_source(&webp), Some(1));
        let ktx = json!({"extensions": {"KHR_texture_basisu": {"source": 1}}, "source": 0});
        assert_eq!(texture_source(&ktx), Some(0));
        let ktx_only = json!({"extensions": {"KHR_texture_basisu": {"source": 1}}});
        assert_eq!(texture_source(&ktx_only), Some(1));
        let raw = json!({"extensionsRequired": ["EXT_texture_webp"], "textures": [webp]});
        let out: Value = serde_json::from_slice(&rewrite_for_parser(&raw).unwrap()).unwrap();
        assert_eq!(out["textures"][0]["source"], 1);
        assert!(out.get("extensionsRequired").is_none());
        assert!(rewrite_for_parser(&json!({"textures": [{"source": 0}]})).is_none());
    }
}
