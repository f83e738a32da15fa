//! The glTF extensions real exporters write, on tiny hand-built files whose right answer is
//! known: KHR_mesh_quantization (integer positions, normals and UVs dequantized as the spec
//! says), EXT_mesh_gpu_instancing (every instance in world geometry), image fallbacks
//! (KTX2 with a PNG fallback reads the PNG, without one it is refused by name; WebP is
//! decoded), EXT_meshopt_compression with a fallback buffer (decoded; damaged data is an
//! error), KHR_node_visibility, and unknown extensions on geometry refused by name.

use base64::Engine as _;
use deocclude::mesh::{Mesh, MeshLimits, UpAxis, gltf_read};
use serde_json::{Value, json};
use std::path::Path;

fn b64(b: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(b)
}

/// A `.gltf` with one buffer in a data URI.
#[derive(Default)]
struct Doc {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Doc {
    fn view(&mut self, bytes: &[u8]) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()}));
        self.bin.extend_from_slice(bytes);
        self.views.len() - 1
    }
    fn add(&mut self, bytes: &[u8], count: usize, comp: u32, ty: &str, extra: Value) -> usize {
        let v = self.view(bytes);
        let mut a = json!({"bufferView": v, "componentType": comp, "count": count, "type": ty});
        a.as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        self.accessors.push(a);
        self.accessors.len() - 1
    }
    fn f32s(&mut self, v: &[f32], ty: &str, extra: Value) -> usize {
        let n = if ty == "VEC3" { 3 } else { 4 };
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.add(&bytes, v.len() / n, 5126, ty, extra)
    }
    fn finish(self, mut rest: Value) -> Vec<u8> {
        let o = rest.as_object_mut().unwrap();
        o.insert("asset".into(), json!({"version": "2.0"}));
        let mut buffers = vec![json!({"byteLength": self.bin.len(),
            "uri": format!("data:application/octet-stream;base64,{}", b64(&self.bin))})];
        if let Some(extra) = o.remove("extraBuffers") {
            buffers.extend(extra.as_array().unwrap().iter().cloned());
        }
        o.insert("buffers".into(), Value::Array(buffers));
        o.insert("bufferViews".into(), Value::Array(self.views));
        o.insert("accessors".into(), Value::Array(self.accessors));
        serde_json::to_vec(&rest).unwrap()
    }
}

fn load(bytes: &[u8]) -> deocclude::Result<Mesh> {
    gltf_read::load_from_bytes(
        bytes,
        Path::new("t.gltf"),
        UpAxis::Y,
        &MeshLimits::default(),
    )
}

fn err(bytes: &[u8]) -> String {
    match load(bytes) {
        Ok(m) => panic!("expected an error, got {} triangles", m.triangle_count()),
        Err(e) => e.to_string(),
    }
}

/// Unit square in glTF's XZ plane (float positions) and its two triangles.
fn square(d: &mut Doc) -> (usize, usize) {
    let pos = d.f32s(
        &[0., 0., 0., 1., 0., 0., 1., 0., -1., 0., 0., -1.],
        "VEC3",
        json!({"min": [0, 0, -1], "max": [1, 0, 0]}),
    );
    let idx: Vec<u8> = [0u16, 1, 2, 0, 2, 3]
        .iter()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let idx = d.add(&idx, 6, 5123, "SCALAR", json!({}));
    (pos, idx)
}

#[test]
fn quantized_attributes_are_dequantized_as_the_spec_says() {
    let mut d = Doc::default();
    // Positions: normalized i16 over a node scale of 50 m (what gltf-transform writes).
    let q = |m: f32| (m / 50.0 * 32767.0).round() as i16;
    let world = [[0.0f32, 0.0, 0.0], [37.5, 2.25, 0.0], [37.5, 0.0, -20.0]];
    let pos: Vec<u8> = world
        .iter()
        .flat_map(|p| [q(p[0]), q(p[1]), q(p[2]), 0])
        .flat_map(|c| c.to_le_bytes())
        .collect();
    let pos = d.add(
        &pos,
        3,
        5122,
        "VEC3",
        json!({"normalized": true, "byteOffset": 0,
        "min": [0, 0, q(-20.0)], "max": [q(37.5), q(2.25), 0]}),
    );
    d.views[0]["byteStride"] = json!(8);
    // Normals: normalized i8 (not unit after rounding), UVs: normalized u16.
    let nrm: Vec<u8> = [[0i8, 127, 0, 0], [90, 90, 0, 0], [0, 127, 1, 0]]
        .iter()
        .flatten()
        .map(|&c| c as u8)
        .collect();
    let nrm = d.add(&nrm, 3, 5120, "VEC3", json!({"normalized": true}));
    d.views[1]["byteStride"] = json!(4);
    let uv: Vec<u8> = [0u16, 0, 65535, 32768, 65535, 65535]
        .iter()
        .flat_map(|c| c.to_le_bytes())
        .collect();
    let uv = d.add(&uv, 3, 5123, "VEC2", json!({"normalized": true}));
    let doc = |normal_normalized: bool| {
        let mut d2 = Doc {
            bin: d.bin.clone(),
            views: d.views.clone(),
            accessors: d.accessors.clone(),
        };
        d2.accessors[nrm]["normalized"] = json!(normal_normalized);
        d2.finish(json!({
            "extensionsUsed": ["KHR_mesh_quantization"],
            "extensionsRequired": ["KHR_mesh_quantization"],
            "meshes": [{"primitives": [{"attributes":
                {"POSITION": pos, "NORMAL": nrm, "TEXCOORD_0": uv}}]}],
            "nodes": [{"mesh": 0, "scale": [50, 50, 50]}],
        }))
    };
    let m = load(&doc(true)).unwrap();
    let p = &m.primitives[0];
    let step = 50.0 / 32767.0;
    for (got, want) in p.positions.iter().zip(&world) {
        // Scene frame: glTF (x, y, z) is (x, -z, y).
        let want = [want[0], -want[2], want[1]];
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() <= step, "{got:?} vs {want:?}");
        }
    }
    for n in p.normals.as_ref().unwrap() {
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        assert!((len - 1.0).abs() < 1e-6, "normal {n:?} not unit");
    }
    assert!((p.normals.as_ref().unwrap()[1][0] - 0.70710677).abs() < 1e-6);
    assert_eq!(p.uv0.as_ref().unwrap()[1], [1.0, 32768.0 / 65535.0]);
    // An unnormalized i8 normal is allowed by neither glTF nor the extension.
    let e = err(&doc(false));
    assert!(e.contains("t.gltf") && e.contains("NORMAL") && e.contains("KHR_mesh_quantization"));
}

#[test]
fn gpu_instances_become_world_geometry() {
    let mut d = Doc::default();
    let (pos, idx) = square(&mut d);
    let t = d.f32s(&[0., 0., 0., 10., 0., 0., 0., 0., -20.], "VEC3", json!({}));
    // The third instance is turned 90° about Y (glTF up).
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let r = d.f32s(
        &[0., 0., 0., 1., 0., 0., 0., 1., 0., h, 0., h],
        "VEC4",
        json!({}),
    );
    let bytes = d.finish(json!({
        "extensionsUsed": ["EXT_mesh_gpu_instancing"],
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}],
        "nodes": [{"mesh": 0, "translation": [100, 0, 0], "extensions": {"EXT_mesh_gpu_instancing":
            {"attributes": {"TRANSLATION": t, "ROTATION": r}}}}],
    }));
    let m = load(&bytes).unwrap();
    assert_eq!(m.triangle_count(), 6, "every instance drawn");
    let corner = |i: usize| {
        let p = m.primitives[i].positions[1]; // glTF (1, 0, 0)
        [m.origin[0] + p[0] as f64, m.origin[1] + p[1] as f64]
    };
    let near = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 1e-5;
    assert!(near(corner(0), [101.0, 0.0]), "{:?}", corner(0));
    assert!(near(corner(1), [111.0, 0.0]), "{:?}", corner(1));
    // Instance 3: (1, 0, 0) turned +90° about Y is (0, 0, -1), then moved to (100, 0, -20):
    // glTF (100, 0, -21) is scene (100, 21).
    assert!(near(corner(2), [100.0, 21.0]), "{:?}", corner(2));
    // Instances with different counts are an error, not a guess.
    let mut j: Value = serde_json::from_slice(&bytes).unwrap();
    j["accessors"][r]["count"] = json!(2);
    let e = err(&serde_json::to_vec(&j).unwrap());
    assert!(
        e.contains("EXT_mesh_gpu_instancing") && e.contains("node 0"),
        "{e}"
    );
}

fn png_bytes(rgb: [u8; 3]) -> Vec<u8> {
    let img = image::RgbaImage::from_pixel(2, 2, image::Rgba([rgb[0], rgb[1], rgb[2], 255]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn textured(d: &mut Doc, images: Value, texture: Value, required: &[&str]) -> Vec<u8> {
    let (pos, idx) = square(d);
    let uv = d.f32s(&[0., 0., 1., 0., 1., 1., 0., 1.], "VEC4", json!({}));
    d.accessors[uv]["type"] = json!("VEC2");
    d.accessors[uv]["count"] = json!(4);
    let d = std::mem::take(d);
    d.finish(json!({
        "extensionsUsed": required,
        "extensionsRequired": required,
        "images": images,
        "textures": [texture],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos, "TEXCOORD_0": uv},
            "indices": idx, "material": 0}]}],
        "nodes": [{"mesh": 0}],
    }))
}

#[test]
fn image_fallbacks_are_taken_and_webp_is_decoded() {
    let ktx2 = b"\xabKTX 20\xbb\r\n\x1a\n not really basis data";
    let uri = |mime: &str, b: &[u8]| format!("data:{mime};base64,{}", b64(b));
    let images = json!([{"uri": uri("image/png", &png_bytes([200, 10, 10]))},
                        {"uri": uri("image/ktx2", ktx2)}]);
    // KTX2 used with a PNG fallback: the PNG is read, the KTX2 image kept as a placeholder.
    let basisu = json!({"source": 0, "extensions": {"KHR_texture_basisu": {"source": 1}}});
    let m = load(&textured(&mut Doc::default(), images.clone(), basisu, &[])).unwrap();
    let t = m.materials[0].base_color_texture.as_ref().unwrap();
    assert_eq!(t.image, 0);
    assert_eq!(m.images[0].image.get_pixel(0, 0).0, [200, 10, 10, 255]);
    assert_eq!(m.images[1].image.dimensions(), (1, 1));
    assert!(m.images[1].name.as_ref().unwrap().contains("image/ktx2"));
    // Required and without a fallback: the KTX2 image itself is decoded; damaged, it is
    // refused naming the file, the image and the extension.
    let only = json!({"extensions": {"KHR_texture_basisu": {"source": 1}}});
    let e = err(&textured(
        &mut Doc::default(),
        images,
        only.clone(),
        &["KHR_texture_basisu"],
    ));
    assert!(
        e.contains("t.gltf (image 1)") && e.contains("KHR_texture_basisu") && e.contains("damaged"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1);
    let src = image::RgbaImage::from_pixel(8, 4, image::Rgba([40, 120, 220, 255]));
    let ktx =
        deocclude::mesh::decode::ktx2::encode(&src, deocclude::mesh::decode::ktx2::Format::Uastc)
            .unwrap();
    let images = json!([{"uri": uri("image/png", &png_bytes([200, 10, 10]))},
                        {"uri": uri("image/ktx2", &ktx)}]);
    let m = load(&textured(
        &mut Doc::default(),
        images,
        only,
        &["KHR_texture_basisu"],
    ))
    .unwrap();
    assert_eq!(m.materials[0].base_color_texture.as_ref().unwrap().image, 1);
    let px = m.images[1].image.get_pixel(5, 2).0;
    assert!(
        px.iter()
            .zip([40, 120, 220, 255])
            .all(|(&a, b)| (a as i32 - b).abs() <= 2),
        "{px:?}"
    );

    // WebP (required, no fallback) is decoded.
    let img = image::RgbaImage::from_pixel(2, 2, image::Rgba([10, 200, 10, 255]));
    let mut webp = Vec::new();
    image::codecs::webp::WebPEncoder::new_lossless(&mut webp)
        .encode(&img, 2, 2, image::ExtendedColorType::Rgba8)
        .unwrap();
    let images = json!([{"uri": uri("image/webp", &webp)}]);
    let tex = json!({"extensions": {"EXT_texture_webp": {"source": 0}}});
    let m = load(&textured(
        &mut Doc::default(),
        images,
        tex,
        &["EXT_texture_webp"],
    ))
    .unwrap();
    assert_eq!(m.images[0].image.get_pixel(1, 1).0, [10, 200, 10, 255]);
}

#[test]
fn meshopt_views_decode_and_damage_is_an_error() {
    // Positions and indices compressed into buffer 0; the views live in a fallback buffer
    // with no bytes, as gltf-transform writes them.
    let pos: Vec<[f32; 3]> = vec![[0., 0., 0.], [1., 0., 0.], [1., 0., -1.], [0., 0., -1.]];
    let idx: Vec<u32> = vec![0, 1, 2, 0, 2, 3];
    let vpos = meshopt::encode_vertex_buffer(&pos).unwrap();
    let vidx = meshopt::encode_index_buffer(&idx, 4).unwrap();
    let build = |vpos: &[u8]| {
        let mut d = Doc::default();
        let a = d.view(vpos);
        let b = d.view(&vidx);
        let off = |v: usize| d.views[v]["byteOffset"].clone();
        let views = json!([
            {"buffer": 1, "byteOffset": 0, "byteLength": 48, "byteStride": 12,
             "extensions": {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": off(a),
                "byteLength": vpos.len(), "byteStride": 12, "count": 4, "mode": "ATTRIBUTES"}}},
            {"buffer": 1, "byteOffset": 48, "byteLength": 24,
             "extensions": {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": off(b),
                "byteLength": vidx.len(), "byteStride": 4, "count": 6, "mode": "TRIANGLES"}}},
        ]);
        d.views = views.as_array().unwrap().clone();
        d.accessors = vec![
            json!({"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                   "min": [0, 0, -1], "max": [1, 0, 0]}),
            json!({"bufferView": 1, "componentType": 5125, "count": 6, "type": "SCALAR"}),
        ];
        d.finish(json!({
            "extensionsUsed": ["EXT_meshopt_compression"],
            "extensionsRequired": ["EXT_meshopt_compression"],
            "extraBuffers": [{"byteLength": 72,
                "extensions": {"EXT_meshopt_compression": {"fallback": true}}}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "nodes": [{"mesh": 0}],
        }))
    };
    let m = load(&build(&vpos)).unwrap();
    assert_eq!(m.primitives[0].indices, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(m.primitives[0].positions[2], [1.0, 1.0, 0.0]);
    let mut bad = vpos.clone();
    bad.truncate(bad.len() - 3);
    let e = err(&build(&bad));
    assert!(e.contains("t.gltf") && e.contains("meshopt"), "{e}");
}

#[test]
fn hidden_nodes_and_unknown_geometry_extensions() {
    let mut d = Doc::default();
    let (pos, idx) = square(&mut d);
    let bytes = d.finish(json!({
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}],
        "nodes": [{"mesh": 0}, {"mesh": 0, "translation": [5, 0, 0],
            "extensions": {"KHR_node_visibility": {"visible": false}}}],
        "scenes": [{"nodes": [0, 1]}],
    }));
    assert_eq!(load(&bytes).unwrap().triangle_count(), 2);
    let mut j: Value = serde_json::from_slice(&bytes).unwrap();
    j["nodes"][1]["extensions"] = json!({"EXT_made_up_lod": {}});
    let e = err(&serde_json::to_vec(&j).unwrap());
    assert!(e.contains("node 1") && e.contains("EXT_made_up_lod"), "{e}");
}
