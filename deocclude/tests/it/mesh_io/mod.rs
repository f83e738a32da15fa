//! Mesh I/O: glTF/GLB/OBJ readers and the GLB writer, on generated data with known values,
//! on the real Autzen mesh, and on damaged input (every failure an error naming the file).

use base64::Engine as _;
use deocclude::mesh::{
    self, Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, UpAxis, Wrap, glb, gltf_read,
};
use image::RgbaImage;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

const AUTZEN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/autzen-lot-north/lot-north-textured.glb"
);

fn autzen() -> Option<PathBuf> {
    let p = PathBuf::from(AUTZEN);
    if p.exists() {
        Some(p)
    } else {
        deocclude::testkit::skip_current(&format!("{} is absent", p.display()));
        None
    }
}

fn limits() -> MeshLimits {
    MeshLimits::default()
}

fn b64(b: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(b)
}

/// Compares two meshes bit for bit (`==` on f32 would let −0.0 equal 0.0).
fn assert_bits_eq(a: &Mesh, b: &Mesh) {
    assert_eq!(a, b);
    for (pa, pb) in a.primitives.iter().zip(&b.primitives) {
        let bits3 = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        let bits2 = |v: &[[f32; 2]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits3(&pa.positions), bits3(&pb.positions));
        assert_eq!(
            pa.normals.as_deref().map(bits3),
            pb.normals.as_deref().map(bits3)
        );
        assert_eq!(pa.uv0.as_deref().map(bits2), pb.uv0.as_deref().map(bits2));
        assert_eq!(pa.uv1.as_deref().map(bits2), pb.uv1.as_deref().map(bits2));
    }
    for k in 0..3 {
        assert_eq!(a.origin[k].to_bits(), b.origin[k].to_bits());
    }
}

fn rgba_image(w: u32, h: u32, alpha: bool) -> RgbaImage {
    RgbaImage::from_fn(w, h, |x, y| {
        image::Rgba([
            (x * 37 + y * 11) as u8,
            (x * 5 + y * 73) as u8,
            (x ^ y) as u8,
            if alpha { (x * 17 + 40) as u8 } else { 255 },
        ])
    })
}

/// A grid of `n×n` quads on z = f(x, y), scene frame, with UVs.
fn grid_primitive(n: u32, x0: f32, material: Option<usize>) -> Primitive {
    let mut p = Primitive {
        material,
        ..Default::default()
    };
    let mut uv = vec![];
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (x0 + i as f32 * 0.5, j as f32 * 0.25);
            p.positions.push([x, y, (x * 0.3).sin() + y * 0.1]);
            uv.push([i as f32 / n as f32, 1.0 - j as f32 / n as f32]);
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            p.indices.push([a, a + 1, a + n + 2]);
            p.indices.push([a, a + n + 2, a + n + 1]);
        }
    }
    p.uv0 = Some(uv);
    p
}

/// Several primitives, two UV sets, colors, normals, two materials with textures (one
/// with alpha), extras and a UTM-sized origin.
fn rich_mesh() -> Mesh {
    let mut a = grid_primitive(4, 0.0, Some(0));
    a.positions[0] = [-0.0, 0.0, -0.0]; // −0.0 must survive
    let nv = a.positions.len();
    a.normals = Some(
        (0..nv)
            .map(|i| {
                let v = glam::Vec3::new((i as f32 * 0.1).sin() * 0.3, 0.2, 1.0).normalize();
                [v.x, v.y, v.z]
            })
            .collect(),
    );
    a.uv1 = Some(
        (0..nv)
            .map(|i| [i as f32 * 0.01, 0.5 - i as f32 * 0.003])
            .collect(),
    );
    a.colors = Some(
        (0..nv)
            .map(|i| [i as f32 / nv as f32, 0.25, 1.0, 0.5 + i as f32 * 0.001])
            .collect(),
    );
    let b = grid_primitive(3, 10.0, Some(1));
    let mut c = grid_primitive(2, -5.0, None);
    c.uv0 = None;
    Mesh {
        origin: [512345.25, 5234567.5, 0.0],
        primitives: vec![a, b, c],
        materials: vec![
            Material {
                name: Some("ground".into()),
                base_color_factor: [0.9, 0.8, 0.7, 1.0],
                base_color_texture: Some(TextureRef {
                    image: 0,
                    tex_coord: 0,
                    wrap_s: Wrap::ClampToEdge,
                    wrap_t: Wrap::MirroredRepeat,
                }),
                double_sided: true,
            },
            Material {
                name: None,
                base_color_factor: [1.0, 0.5, 0.25, 0.75],
                base_color_texture: Some(TextureRef {
                    image: 1,
                    tex_coord: 0,
                    wrap_s: Wrap::Repeat,
                    wrap_t: Wrap::Repeat,
                }),
                double_sided: false,
            },
        ],
        images: vec![
            Texture {
                name: Some("atlas".into()),
                image: rgba_image(13, 7, false),
            },
            Texture {
                name: None,
                image: rgba_image(5, 9, true),
            },
            // No material uses it; extras refer to it (as texture-bake's blend mask).
            Texture {
                name: Some("blend-mask".into()),
                image: RgbaImage::from_fn(8, 8, |x, _| image::Rgba([x as u8 * 30, 0, 0, 255])),
            },
        ],
        extras: Some(json!({"deocclude": {"blend_mask": 2, "note": "ünïcode", "x": 0.1}})),
    }
}

fn simple_mesh(origin: [f64; 3]) -> Mesh {
    Mesh {
        origin,
        primitives: vec![grid_primitive(2, 0.0, None)],
        ..Default::default()
    }
}

fn round_trip(m: &Mesh) -> Mesh {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.glb");
    glb::write(&p, m).unwrap();
    mesh::load(&p, None, &limits()).unwrap()
}

#[test]
fn glb_round_trip_is_bit_exact() {
    for m in [
        rich_mesh(),
        simple_mesh([0.0; 3]),
        simple_mesh([512345.25, 5234567.5, 0.0]),
        simple_mesh([-77.125, 1e6 + 1.0 / 3.0, 0.0]),
    ] {
        let back = round_trip(&m);
        assert_bits_eq(&m, &back);
        // Writing the read mesh again gives the same bytes: the writer is deterministic.
        assert_eq!(glb::to_bytes(&m).unwrap(), glb::to_bytes(&back).unwrap());
        // The streamed writer (remesh's) writes those bytes too.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("streamed.glb");
        glb::write_streamed(&p, &m).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), glb::to_bytes(&m).unwrap());
    }
}

/// `--compress meshopt` (EXT_meshopt_compression, lossless): the same mesh bit for bit,
/// the extension required, a fallback buffer without bytes, smaller geometry; Draco is
/// refused in one line.
#[test]
fn meshopt_glb_reads_back_bit_exact() {
    use deocclude::mesh::compress::{Compression, MESHOPT};
    for m in [rich_mesh(), simple_mesh([512345.25, 5234567.5, 0.0])] {
        let bytes = glb::to_bytes_with(&m, Compression::Meshopt).unwrap();
        let back = deocclude::mesh::gltf_read::load_from_bytes(
            &bytes,
            Path::new("m.glb"),
            UpAxis::Y,
            &limits(),
        )
        .unwrap();
        assert_bits_eq(&m, &back);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("streamed.glb");
        glb::write_streamed_with(&p, &m, Compression::Meshopt).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), bytes);
        assert_eq!(Compression::of_file(&p), Compression::Meshopt);
        let n = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let j: Value = serde_json::from_slice(&bytes[20..20 + n]).unwrap();
        assert_eq!(j["extensionsRequired"], json!([MESHOPT]));
        assert_eq!(j["buffers"][1]["extensions"][MESHOPT]["fallback"], true);
        assert!(j["buffers"][1].get("uri").is_none());
        for v in j["bufferViews"].as_array().unwrap() {
            // Every geometry view is compressed; only images stay in buffer 0 as they are.
            assert_eq!(
                v["buffer"] == 1,
                v["extensions"][MESHOPT].is_object(),
                "{v}"
            );
        }
    }
    // A large regular grid compresses well below its plain size.
    let big = Mesh {
        primitives: vec![grid_primitive(200, 0.0, None)],
        ..Default::default()
    };
    let plain = glb::to_bytes(&big).unwrap().len();
    let packed = glb::to_bytes_with(&big, Compression::Meshopt)
        .unwrap()
        .len();
    assert!(packed * 2 < plain, "meshopt {packed} B vs plain {plain} B");
    let e = glb::to_bytes_with(&big, Compression::Draco)
        .unwrap_err()
        .to_string();
    assert!(e.contains("Draco output is not written"), "{e}");
}

#[test]
fn glb_writer_layout_follows_the_spec() {
    let m = rich_mesh();
    let bytes = glb::to_bytes(&m).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    assert_eq!(jlen % 4, 0);
    assert_eq!(&bytes[16..20], b"JSON");
    let j: Value = serde_json::from_slice(&bytes[20..20 + jlen]).unwrap();
    assert_eq!(j["asset"]["generator"], "deocclude");
    assert_eq!(j["nodes"][0]["name"], "origin");
    // Origin (x east, y north) → glTF translation (x, 0, −y).
    assert_eq!(
        j["nodes"][0]["translation"],
        json!([512345.25, 0.0, -5234567.5])
    );
    assert_eq!(j["meshes"][0]["primitives"].as_array().unwrap().len(), 3);
    for v in j["bufferViews"].as_array().unwrap() {
        assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0);
    }
    let pos = &j["accessors"][j["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize];
    assert!(pos["min"].is_array() && pos["max"].is_array());
    assert_eq!(j["images"][0]["mimeType"], "image/png");
    assert_eq!(j["samplers"][0], json!({"wrapS": 33071, "wrapT": 33648}));
    assert_eq!(j["extras"]["deocclude"]["blend_mask"], 2);
    assert_eq!(j["images"].as_array().unwrap().len(), 3);
    let bin_at = 20 + jlen;
    assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
    let blen = u32::from_le_bytes(bytes[bin_at..bin_at + 4].try_into().unwrap()) as usize;
    assert_eq!(blen % 4, 0);
    assert_eq!(bin_at + 8 + blen, bytes.len());
    assert_eq!(
        j["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
        blen
    );
}

/// Runs tools/validate-gltf.mjs; `None` (the test skipped) when node or the validator is
/// not installed (`make setup` installs it into tools/node_modules).
fn khronos_validate(path: &Path) -> Option<Value> {
    let dir = std::env::var("GLTF_VALIDATOR_DIR").unwrap_or_else(|_| "/tmp/gv".into());
    if !Path::new(&dir).join("node_modules/gltf-validator").exists() {
        deocclude::testkit::skip_current(&format!(
            "the Khronos glTF validator is not installed in {dir} (make setup)"
        ));
        return None;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/validate-gltf.mjs");
    let out = std::process::Command::new("node")
        .arg(script)
        .arg(path)
        .output();
    let Ok(out) = out else {
        deocclude::testkit::skip_current("node is not available for the Khronos glTF validator");
        return None;
    };
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "validator output is not JSON ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    Some(report)
}

#[test]
fn written_glb_passes_the_khronos_validator() {
    let dir = tempfile::tempdir().unwrap();
    let mut meshes = vec![("rich", rich_mesh()), ("simple", simple_mesh([0.0; 3]))];
    if let Some(p) = autzen() {
        meshes.push(("autzen", mesh::load(&p, None, &limits()).unwrap()));
    }
    for (name, m) in meshes {
        let p = dir.path().join(format!("{name}.glb"));
        glb::write(&p, &m).unwrap();
        let Some(report) = khronos_validate(&p) else {
            return;
        };
        eprintln!(
            "{name}: Khronos validator {}: {} errors, {} warnings, {} infos, {} hints",
            report["validatorVersion"],
            report["numErrors"],
            report["numWarnings"],
            report["numInfos"],
            report["numHints"]
        );
        assert_eq!(report["numErrors"], 0, "{name}: {report:#}");
        assert_eq!(report["numWarnings"], 0, "{name}: {report:#}");
    }
}

#[test]
fn real_autzen_glb_counts_and_frame() {
    let Some(p) = autzen() else { return };
    let m = mesh::load(&p, None, &limits()).unwrap();
    assert_eq!(m.primitives.len(), 1);
    assert_eq!(m.vertex_count(), 49_950);
    assert_eq!(m.triangle_count(), 98_936);
    assert_eq!(m.origin.map(f64::to_bits), [0; 3]);
    let prim = &m.primitives[0];
    assert!(prim.uv0.is_some() && prim.uv1.is_none() && prim.normals.is_none());
    assert_eq!(m.images.len(), 1);
    assert_eq!(m.images[0].image.dimensions(), (666, 300));
    let tex = m.materials[prim.material.unwrap()]
        .base_color_texture
        .as_ref()
        .unwrap();
    assert_eq!((tex.image, tex.tex_coord), (0, 0));
    // The POSITION accessor's min/max, read straight from the JSON: scene Z is glTF Y,
    // scene X is glTF X, scene Y is −glTF Z.
    let bytes = std::fs::read(&p).unwrap();
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let j: Value = serde_json::from_slice(&bytes[20..20 + jlen]).unwrap();
    let acc = &j["accessors"][j["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize];
    let f = |v: &Value, k: usize| v[k].as_f64().unwrap() as f32;
    let (lo, hi) = mesh::bounding_box(&m).unwrap();
    assert_eq!((lo[2], hi[2]), (f(&acc["min"], 1), f(&acc["max"], 1)));
    assert_eq!((lo[0], hi[0]), (f(&acc["min"], 0), f(&acc["max"], 0)));
    assert_eq!((lo[1], hi[1]), (-f(&acc["max"], 2), -f(&acc["min"], 2)));
    assert!((hi[2] - 23.5397).abs() < 1e-3, "{hi:?}");
}

#[test]
fn real_autzen_round_trips_glb_mesh_glb_mesh() {
    let Some(p) = autzen() else { return };
    let m = mesh::load(&p, None, &limits()).unwrap();
    let back = round_trip(&m);
    assert_bits_eq(&m, &back);
    let again = round_trip(&back);
    assert_bits_eq(&m, &again);
}

/// Splits a GLB written by us into a `.gltf` whose buffer and images live in separate
/// files (`external`) or in data URIs.
fn glb_to_gltf(bytes: &[u8], dir: &Path, external: bool) -> PathBuf {
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut j: Value = serde_json::from_slice(&bytes[20..20 + jlen]).unwrap();
    let bin = &bytes[20 + jlen + 8..];
    let views = j["bufferViews"].clone();
    for (i, img) in j["images"].as_array_mut().unwrap().iter_mut().enumerate() {
        let v = &views[img["bufferView"].as_u64().unwrap() as usize];
        let (o, l) = (
            v["byteOffset"].as_u64().unwrap() as usize,
            v["byteLength"].as_u64().unwrap() as usize,
        );
        let png = &bin[o..o + l];
        let obj = img.as_object_mut().unwrap();
        obj.remove("bufferView");
        obj.remove("mimeType");
        let uri = if external {
            let name = format!("tex {i}.png"); // a space, to exercise percent-decoding
            std::fs::write(dir.join(&name), png).unwrap();
            format!("tex%20{i}.png")
        } else {
            format!("data:image/png;base64,{}", b64(png))
        };
        obj.insert("uri".into(), json!(uri));
    }
    j["buffers"][0]["uri"] = if external {
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        std::fs::write(dir.join("bin/data.bin"), bin).unwrap();
        json!("./bin/data.bin")
    } else {
        json!(format!("data:application/octet-stream;base64,{}", b64(bin)))
    };
    let p = dir.join(if external { "ext.gltf" } else { "inline.gltf" });
    std::fs::write(&p, serde_json::to_vec_pretty(&j).unwrap()).unwrap();
    p
}

#[test]
fn gltf_with_external_files_and_with_data_uris() {
    let dir = tempfile::tempdir().unwrap();
    let m = rich_mesh();
    let bytes = glb::to_bytes(&m).unwrap();
    for external in [true, false] {
        let p = glb_to_gltf(&bytes, dir.path(), external);
        let back = mesh::load(&p, None, &limits()).unwrap();
        assert_bits_eq(&m, &back);
    }
}

/// A `.gltf` with one buffer in a data URI, built from little-endian parts.
struct Doc {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Doc {
    fn new() -> Self {
        Doc {
            bin: vec![],
            views: vec![],
            accessors: vec![],
        }
    }
    fn add(&mut self, bytes: &[u8], count: usize, comp: u32, ty: &str, extra: Value) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()}));
        self.bin.extend_from_slice(bytes);
        let mut a = json!({"bufferView": self.views.len() - 1, "componentType": comp,
                           "count": count, "type": ty});
        if let Value::Object(o) = extra {
            a.as_object_mut().unwrap().extend(o);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }
    fn f32s(&mut self, v: &[f32], ty: &str) -> usize {
        let n = match ty {
            "VEC2" => 2,
            "VEC3" => 3,
            _ => 4,
        };
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        // glTF requires min/max on POSITION; harmless on the other attributes.
        let lo: Vec<f32> = (0..n)
            .map(|k| {
                v.iter()
                    .skip(k)
                    .step_by(n)
                    .fold(f32::INFINITY, |a, &b| a.min(b))
            })
            .collect();
        let hi: Vec<f32> = (0..n)
            .map(|k| {
                v.iter()
                    .skip(k)
                    .step_by(n)
                    .fold(f32::NEG_INFINITY, |a, &b| a.max(b))
            })
            .collect();
        self.add(&bytes, v.len() / n, 5126, ty, json!({"min": lo, "max": hi}))
    }
    fn u32s(&mut self, v: &[u32]) -> usize {
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.add(&bytes, v.len(), 5125, "SCALAR", json!({}))
    }
    /// `rest` holds meshes, nodes, scenes...; the buffer is appended as a data URI.
    fn finish(self, mut rest: Value) -> Vec<u8> {
        let o = rest.as_object_mut().unwrap();
        o.insert("asset".into(), json!({"version": "2.0"}));
        o.insert(
            "buffers".into(),
            json!([{"byteLength": self.bin.len(),
                    "uri": format!("data:application/octet-stream;base64,{}", b64(&self.bin))}]),
        );
        o.insert("bufferViews".into(), Value::Array(self.views));
        o.insert("accessors".into(), Value::Array(self.accessors));
        serde_json::to_vec(&rest).unwrap()
    }
}

fn load_gltf_bytes(bytes: &[u8], name: &str, up: UpAxis) -> deocclude::Result<Mesh> {
    gltf_read::load_from_bytes(bytes, Path::new(name), up, &limits())
}

/// Unit square in glTF's XZ plane, counter-clockwise seen from +Y (up).
fn square_doc(nodes: Value, scene_nodes: Value) -> Vec<u8> {
    let mut d = Doc::new();
    let pos = d.f32s(&[0., 0., 0., 1., 0., 0., 1., 0., -1., 0., 0., -1.], "VEC3");
    let nrm = d.f32s(&[0., 1., 0., 0., 1., 0., 0., 1., 0., 0., 1., 0.], "VEC3");
    let idx = d.u32s(&[0, 1, 2, 0, 2, 3]);
    d.finish(json!({
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx}]}],
        "nodes": nodes,
        "scenes": [{"nodes": scene_nodes}],
    }))
}

fn tri_normal(p: &Primitive, t: [u32; 3]) -> glam::Vec3 {
    let v = |i: u32| glam::Vec3::from(p.positions[i as usize]);
    (v(t[1]) - v(t[0])).cross(v(t[2]) - v(t[0]))
}

#[test]
fn node_transforms_are_applied_and_mirrors_flip_winding() {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let bytes = square_doc(
        json!([
            {"children": [1, 2], "translation": [100.0, 0.0, -200.0]},
            // rotate 90° about +Y, scale 2, translate (10, 2, −5)
            {"mesh": 0, "translation": [10.0, 2.0, -5.0], "rotation": [0.0, s, 0.0, s], "scale": [2.0, 2.0, 2.0]},
            // mirror in x
            {"mesh": 0, "scale": [-1.0, 1.0, 1.0]},
        ]),
        json!([0]),
    );
    let m = load_gltf_bytes(&bytes, "nodes.gltf", UpAxis::Y).unwrap();
    // The only root's translation (100, 0, −200) in glTF axes → origin (100, 200, 0).
    assert_eq!(m.origin, [100.0, 200.0, 0.0]);
    assert_eq!(m.primitives.len(), 2);
    let (a, b) = (&m.primitives[0], &m.primitives[1]);
    // Rotation of (x, y, z) by 90° about Y: (z, y, −x); ×2; + (10, 2, −5); scene (x, −z, y).
    let expect = |p: [f64; 3]| {
        let r = [p[2] * 2.0 + 10.0, p[1] * 2.0 + 2.0, -p[0] * 2.0 - 5.0];
        [r[0], -r[2], r[1]]
    };
    let src = [[0., 0., 0.], [1., 0., 0.], [1., 0., -1.], [0., 0., -1.]];
    for (got, p) in a.positions.iter().zip(src) {
        let e = expect(p);
        for k in 0..3 {
            assert!((got[k] as f64 - e[k]).abs() < 1e-6, "{got:?} vs {e:?}");
        }
    }
    for n in a.normals.as_ref().unwrap() {
        assert!((n[2] - 1.0).abs() < 1e-6 && n[0].abs() < 1e-6, "{n:?}");
    }
    // The mirrored copy: x negated, still facing up thanks to the flipped winding.
    assert_eq!(b.positions[1], [-1.0, 0.0, 0.0]);
    for p in [a, b] {
        for &t in &p.indices {
            let n = tri_normal(p, t);
            assert!(n.z > 0.0 && n.x.abs() < 1e-5 && n.y.abs() < 1e-5, "{n:?}");
        }
    }
    assert_eq!(b.indices[0], [0, 2, 1]);
}

#[test]
fn origin_is_zero_when_roots_differ_and_up_z_keeps_axes() {
    let bytes = square_doc(
        json!([
            {"mesh": 0, "translation": [5.0, 0.0, 0.0]},
            {"mesh": 0, "translation": [6.0, 0.0, 0.0]},
        ]),
        json!([0, 1]),
    );
    let m = load_gltf_bytes(&bytes, "two.gltf", UpAxis::Y).unwrap();
    assert_eq!(m.origin, [0.0; 3]);
    assert_eq!(m.primitives[1].positions[2], [7.0, 1.0, 0.0]);
    let bytes = square_doc(
        json!([{"mesh": 0, "translation": [300000.5, 4000000.25, 12.0]}]),
        json!([0]),
    );
    let m = load_gltf_bytes(&bytes, "z.gltf", UpAxis::Z).unwrap();
    // Z up: no axis swap, the vertical translation stays in the positions.
    assert_eq!(m.origin, [300000.5, 4000000.25, 0.0]);
    assert_eq!(m.primitives[0].positions[2], [1.0, 0.0, 11.0]);
}

#[test]
fn strips_fans_unindexed_and_quantized_attributes() {
    let mut d = Doc::new();
    // Four vertices of a unit square in XZ (glTF), as a strip 0-1-3-2 and as a fan.
    let pos = d.f32s(&[0., 0., 0., 1., 0., 0., 1., 0., -1., 0., 0., -1.], "VEC3");
    let strip = d.u32s(&[0, 1, 3, 2]);
    let fan = d.u32s(&[0, 1, 2, 3]);
    let uv = d.add(
        &[0, 0, 255, 0, 255, 255, 0, 255],
        4,
        5121,
        "VEC2",
        json!({"normalized": true}),
    );
    let col: Vec<u8> = [
        0u16, 65535, 32768, 65535, 0, 0, 0, 0, 65535, 65535, 65535, 65535,
    ]
    .iter()
    .flat_map(|x| x.to_le_bytes())
    .collect();
    let col = d.add(&col, 4, 5123, "VEC3", json!({"normalized": true}));
    let bytes = d.finish(json!({
        "meshes": [{"primitives": [
            {"attributes": {"POSITION": pos, "TEXCOORD_0": uv, "COLOR_0": col}, "indices": strip, "mode": 5},
            {"attributes": {"POSITION": pos}, "indices": fan, "mode": 6},
            {"attributes": {"POSITION": pos}, "mode": 4},
            {"attributes": {"POSITION": pos}, "mode": 1},
        ]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }));
    // Non-indexed TRIANGLES over 4 vertices is not a multiple of 3: expect a clear error.
    let e = load_gltf_bytes(&bytes, "strip.gltf", UpAxis::Y).unwrap_err();
    assert!(
        e.to_string().contains("strip.gltf") && e.to_string().contains("multiple of 3"),
        "{e}"
    );
    let mut j: Value = serde_json::from_slice(&bytes).unwrap();
    j["meshes"][0]["primitives"]
        .as_array_mut()
        .unwrap()
        .remove(2);
    let m = load_gltf_bytes(&serde_json::to_vec(&j).unwrap(), "strip.gltf", UpAxis::Y).unwrap();
    // The line primitive is skipped, strip and fan give two triangles each, facing up.
    assert_eq!(m.primitives.len(), 2);
    for p in &m.primitives {
        assert_eq!(p.indices.len(), 2);
        for &t in &p.indices {
            assert!(tri_normal(p, t).z > 0.0, "{:?}", p.indices);
        }
    }
    assert_eq!(m.primitives[0].indices, vec![[0, 1, 3], [1, 2, 3]]);
    assert_eq!(m.primitives[1].indices, vec![[1, 2, 0], [2, 3, 0]]);
    let p = &m.primitives[0];
    assert_eq!(p.uv0.as_ref().unwrap()[1], [1.0, 0.0]);
    let c = p.colors.as_ref().unwrap();
    assert_eq!(c[0], [0.0, 1.0, 32768.0 / 65535.0, 1.0]);
    assert_eq!(c[3], [1.0, 1.0, 1.0, 1.0]);

    // A non-indexed triangle list gets sequential indices.
    let mut d = Doc::new();
    let pos = d.f32s(&[0., 0., 0., 1., 0., 0., 1., 0., -1.], "VEC3");
    let bytes = d.finish(json!({
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}}]}],
        "nodes": [{"mesh": 0}],
    }));
    let m = load_gltf_bytes(&bytes, "flat.gltf", UpAxis::Y).unwrap();
    assert_eq!(m.primitives[0].indices, vec![[0, 1, 2]]);
}

fn err_of(r: deocclude::Result<Mesh>) -> String {
    match r {
        Ok(m) => panic!(
            "expected an error, got a mesh with {} triangles",
            m.triangle_count()
        ),
        Err(e) => {
            eprintln!("expected error: {e}");
            e.to_string()
        }
    }
}

#[test]
fn damaged_glb_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = glb::to_bytes(&rich_mesh()).unwrap();
    let p = dir.path().join("cut.glb");
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    for cut in [
        0,
        3,
        11,
        12,
        19,
        20,
        21,
        100,
        20 + jlen,
        20 + jlen + 5,
        20 + jlen + 8,
        bytes.len() - 1,
    ] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = err_of(mesh::load(&p, None, &limits()));
        assert!(e.contains("cut.glb"), "cut at {cut}: {e}");
    }
    std::fs::write(&p, b"").unwrap();
    assert!(err_of(mesh::load(&p, None, &limits())).contains("empty file"));
    let mut wrong = bytes.clone();
    wrong[..4].copy_from_slice(b"glTf");
    std::fs::write(&p, &wrong).unwrap();
    let e = err_of(mesh::load(&p, None, &limits()));
    assert!(e.contains("cut.glb") && e.contains("magic"), "{e}");
    assert!(
        mesh::load(&dir.path().join("absent.glb"), None, &limits())
            .unwrap_err()
            .to_string()
            .contains("absent.glb")
    );
}

/// Rewrites the JSON chunk of a GLB.
fn patch_glb(bytes: &[u8], f: impl FnOnce(&mut Value)) -> Vec<u8> {
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut j: Value = serde_json::from_slice(&bytes[20..20 + jlen]).unwrap();
    f(&mut j);
    let mut js = serde_json::to_vec(&j).unwrap();
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let bin = &bytes[20 + jlen..];
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((20 + js.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    out.extend_from_slice(bin);
    out
}

#[test]
fn hostile_gltf_json_is_refused() {
    let bytes = glb::to_bytes(&simple_mesh([0.0; 3])).unwrap();
    let load = |b: &[u8]| err_of(load_gltf_bytes(b, "bad.glb", UpAxis::Y));
    // A buffer claiming 4 GiB: refused by the limit before anything is allocated.
    let b = patch_glb(&bytes, |j| {
        j["buffers"][0]["byteLength"] = json!(4u64 << 30)
    });
    let e = load_gltf_bytes(&b, "bad.glb", UpAxis::Y).unwrap_err();
    assert!(
        matches!(e, deocclude::Error::Limit { .. }) || e.to_string().contains("shorter"),
        "{e}"
    );
    let b = patch_glb(&bytes, |j| {
        j["buffers"][0]["byteLength"] = json!(8u64 << 30)
    });
    let e = load_gltf_bytes(&b, "bad.glb", UpAxis::Y).unwrap_err();
    assert!(matches!(e, deocclude::Error::Limit { .. }), "{e}");
    let small = MeshLimits {
        max_buffer_bytes: 1 << 20,
        ..limits()
    };
    let e = gltf_read::load_from_bytes(&b, Path::new("bad.glb"), UpAxis::Y, &small).unwrap_err();
    assert!(matches!(e, deocclude::Error::Limit { .. }), "{e}");
    assert!(e.to_string().contains("bad.glb"), "{e}");
    // Declared longer than the BIN chunk.
    let b = patch_glb(&bytes, |j| {
        j["buffers"][0]["byteLength"] = json!(1u64 << 20)
    });
    assert!(load(&b).contains("shorter than its byteLength"));
    // Accessor reading past its view; view past its buffer; index out of range.
    let b = patch_glb(&bytes, |j| j["accessors"][0]["count"] = json!(1000));
    let e = load(&b);
    assert!(e.contains("bad.glb") && e.contains("read past"), "{e}");
    let b = patch_glb(&bytes, |j| {
        j["accessors"][0]["byteOffset"] = json!(4_000_000_000u64)
    });
    assert!(load(&b).contains("read past"));
    let b = patch_glb(&bytes, |j| {
        j["bufferViews"][0]["byteLength"] = json!(1u64 << 40)
    });
    assert!(load(&b).contains("outside buffer"));
    let b = patch_glb(&bytes, |j| j["bufferViews"][0]["byteStride"] = json!(8));
    assert!(load(&b).contains("bad.glb"));
    // Indices accessor pointing at POSITION data reinterpreted as u32: huge indices.
    let b = patch_glb(&bytes, |j| {
        let pos = j["meshes"][0]["primitives"][0]["attributes"]["POSITION"].clone();
        let acc = j["accessors"][pos.as_u64().unwrap() as usize].clone();
        let idx = j["meshes"][0]["primitives"][0]["indices"].as_u64().unwrap() as usize;
        j["accessors"][idx]["bufferView"] = acc["bufferView"].clone();
        j["accessors"][idx]["count"] = json!(acc["count"].as_u64().unwrap() * 3);
    });
    assert!(load(&b).contains("out of range"));
    // Too many triangles for the limit.
    let tiny = MeshLimits {
        max_triangles: 3,
        ..limits()
    };
    let e = gltf_read::load_from_bytes(&bytes, Path::new("bad.glb"), UpAxis::Y, &tiny).unwrap_err();
    assert!(matches!(e, deocclude::Error::Limit { .. }), "{e}");
    // A dangling reference, a node cycle, an unsupported required extension.
    let b = patch_glb(&bytes, |j| j["nodes"][1]["mesh"] = json!(7));
    assert!(load(&b).contains("invalid glTF"));
    let b = patch_glb(&bytes, |j| j["nodes"][1]["children"] = json!([0]));
    assert!(load(&b).contains("bad.glb"));
    // An extension we do not read is refused by name, however many other errors follow.
    let b = patch_glb(&bytes, |j| {
        j["extensionsRequired"] = json!(["KHR_draco_mesh_compression", "EXT_made_up"]);
        j["extensionsUsed"] = json!(["KHR_draco_mesh_compression", "EXT_made_up"]);
    });
    let e = load(&b);
    assert!(e.contains("bad.glb") && e.contains("EXT_made_up"), "{e}");
    assert!(
        e.contains("extension EXT_made_up (extensionsRequired)"),
        "{e}"
    );
}

#[test]
fn nan_vertex_and_empty_mesh_are_errors() {
    let mut d = Doc::new();
    let pos = d.f32s(&[0., 0., 0., f32::NAN, 0., 0., 1., 0., -1.], "VEC3");
    let bytes = d.finish(json!({
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}}]}],
        "nodes": [{"mesh": 0}],
    }));
    let e = err_of(load_gltf_bytes(&bytes, "nan.gltf", UpAxis::Y));
    assert!(e.contains("nan.gltf") && e.contains("non-finite"), "{e}");
    let bytes = serde_json::to_vec(&json!({"asset": {"version": "2.0"}, "nodes": [{}]})).unwrap();
    let e = err_of(load_gltf_bytes(&bytes, "empty.gltf", UpAxis::Y));
    assert!(
        e.contains("empty.gltf") && e.contains("no triangles"),
        "{e}"
    );
    let e = glb::to_bytes(&Mesh::default()).unwrap_err().to_string();
    assert!(e.contains("no triangles"), "{e}");
}

/// (file stem, how to break the JSON, what the error must say)
type Case = (&'static str, Box<dyn Fn(&mut Value)>, &'static str);

#[test]
fn unsafe_and_missing_uris_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("scene");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(dir.path().join("outside.bin"), vec![0u8; 64]).unwrap();
    let bytes = glb::to_bytes(&rich_mesh()).unwrap();
    let good = glb_to_gltf(&bytes, &sub, true);
    let j: Value = serde_json::from_slice(&std::fs::read(&good).unwrap()).unwrap();
    let cases: [Case; 6] = [
        (
            "dotdot",
            Box::new(|j| j["buffers"][0]["uri"] = json!("../outside.bin")),
            "`..`",
        ),
        (
            "abs",
            Box::new(|j| j["buffers"][0]["uri"] = json!("/etc/passwd")),
            "absolute",
        ),
        (
            "img-dotdot",
            Box::new(|j| j["images"][0]["uri"] = json!("bin/../../outside.bin")),
            "`..`",
        ),
        (
            "scheme",
            Box::new(|j| j["images"][0]["uri"] = json!("file:///etc/passwd")),
            "relative",
        ),
        (
            "missing-tex",
            Box::new(|j| j["images"][1]["uri"] = json!("nope.png")),
            "nope.png",
        ),
        (
            "missing-bin",
            Box::new(|j| j["buffers"][0]["uri"] = json!("gone.bin")),
            "gone.bin",
        ),
    ];
    for (name, f, why) in cases {
        let mut j = j.clone();
        f(&mut j);
        let p = sub.join(format!("{name}.gltf"));
        std::fs::write(&p, serde_json::to_vec(&j).unwrap()).unwrap();
        let e = err_of(mesh::load(&p, None, &limits()));
        assert!(
            e.contains(&format!("{name}.gltf")) && e.contains(why),
            "{name}: {e}"
        );
    }
    // A symlink inside the folder that points outside.
    std::os::unix::fs::symlink(dir.path().join("outside.bin"), sub.join("link.bin")).unwrap();
    let mut j = j.clone();
    j["buffers"][0]["uri"] = json!("link.bin");
    let p = sub.join("link.gltf");
    std::fs::write(&p, serde_json::to_vec(&j).unwrap()).unwrap();
    assert!(err_of(mesh::load(&p, None, &limits())).contains("symlink"));
}

/// xorshift64: a reproducible stream of damage.
fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

/// Overwrites `n` random bytes of the GLB `b`: anywhere, or only in its header and JSON
/// chunk (the first `20 + jlen` bytes), where the structure lives.
fn scramble(b: &mut [u8], n: usize, anywhere: bool, jlen: usize, next: &mut impl FnMut() -> u64) {
    for _ in 0..n {
        let at = if anywhere {
            (next() as usize) % b.len()
        } else {
            (next() as usize) % (20 + jlen)
        };
        b[at] = next() as u8;
    }
}

/// Random byte damage to a small GLB must give an error or a mesh, never a panic.
#[test]
fn random_damage_never_panics() {
    let before = gltf_read::caught_panics();
    let good = glb::to_bytes(&rich_mesh()).unwrap();
    let mut next = xorshift(0x2545_f491_4f6c_dd1d);
    let jlen = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    for round in 0..3000 {
        let mut b = good.clone();
        // Mostly hit the header and JSON.
        let flips = 1 + (next() % 4) as usize;
        scramble(&mut b, flips, round % 3 == 0, jlen, &mut next);
        if let Err(e) = load_gltf_bytes(&b, "fuzz.glb", UpAxis::Y) {
            assert!(e.to_string().contains("fuzz.glb"), "round {round}: {e}");
        }
    }
    // The reader catches the parser's panics and returns an error: that must not have
    // been needed (a panic it catches is one the prechecks missed).
    assert_eq!(
        gltf_read::caught_panics(),
        before,
        "the glTF parser panicked on damaged input"
    );
}

#[test]
fn texture_transform_is_baked_into_uvs() {
    let mut d = Doc::new();
    let pos = d.f32s(&[0., 0., 0., 1., 0., 0., 1., 0., -1.], "VEC3");
    let uv = d.f32s(&[0.25, 0.5, 0.0, 0.0, 1.0, 1.0], "VEC2");
    let mut png = vec![];
    image::DynamicImage::ImageRgba8(rgba_image(4, 4, false))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let doc = |tt: Value| {
        let mut d = Doc {
            bin: d.bin.clone(),
            views: d.views.clone(),
            accessors: d.accessors.clone(),
        };
        d.bin.shrink_to_fit();
        d.finish(json!({
            "extensionsUsed": ["KHR_texture_transform"],
            "meshes": [{"primitives": [{"attributes": {"POSITION": pos, "TEXCOORD_0": uv}, "material": 0}]}],
            "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0,
                "extensions": {"KHR_texture_transform": tt}}}}],
            "textures": [{"source": 0}],
            "images": [{"uri": format!("data:image/png;base64,{}", b64(&png))}],
            "nodes": [{"mesh": 0}],
        }))
    };
    let m = load_gltf_bytes(
        &doc(json!({"offset": [0.5, 0.0], "scale": [2.0, 2.0]})),
        "tt.gltf",
        UpAxis::Y,
    )
    .unwrap();
    assert_eq!(m.primitives[0].uv0.as_ref().unwrap()[0], [1.0, 1.0]);
    assert_eq!(m.images[0].image, rgba_image(4, 4, false));
    let m = load_gltf_bytes(
        &doc(json!({"rotation": std::f64::consts::FRAC_PI_2})),
        "tt.gltf",
        UpAxis::Y,
    )
    .unwrap();
    // A quarter turn: (u, v) → (v, −u).
    let got = m.primitives[0].uv0.as_ref().unwrap()[0];
    assert!(
        (got[0] - 0.5).abs() < 1e-6 && (got[1] + 0.25).abs() < 1e-6,
        "{got:?}"
    );
}

/// Hostile values in every numeric field of a valid GLB's JSON (counts, offsets, indices,
/// lengths, strides): each load is an error or a valid mesh, never a panic.
#[test]
fn hostile_json_numbers_never_panic() {
    let before = gltf_read::caught_panics();
    let good = glb::to_bytes(&rich_mesh()).unwrap();
    let jlen = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    let j: Value = serde_json::from_slice(&good[20..20 + jlen]).unwrap();
    fn paths(v: &Value, at: &mut Vec<String>, out: &mut Vec<String>) {
        match v {
            Value::Number(_) => out.push(format!("/{}", at.join("/"))),
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    at.push(i.to_string());
                    paths(x, at, out);
                    at.pop();
                }
            }
            Value::Object(o) => {
                for (k, x) in o {
                    at.push(k.clone());
                    paths(x, at, out);
                    at.pop();
                }
            }
            _ => {}
        }
    }
    let mut all = vec![];
    paths(&j, &mut vec![], &mut all);
    let hostile = [
        json!(0),
        json!(1),
        json!(3),
        json!(-1),
        json!(255),
        json!(65535),
        json!(1u64 << 31),
        json!(u32::MAX),
        json!(1u64 << 32),
        json!(u64::MAX),
        json!(1e30),
        json!(0.5),
        json!(5120),
        json!(5121),
        json!(5123),
        json!(5),
        json!(6),
    ];
    let mut state = 0x1234_5678_9abc_def1u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut ok = 0;
    for round in 0..2500 {
        let mut m = j.clone();
        for _ in 0..1 + next() % 2 {
            let p = &all[next() as usize % all.len()];
            *m.pointer_mut(p).unwrap() = hostile[next() as usize % hostile.len()].clone();
        }
        let b = patch_glb(&good, |x| *x = m);
        // Every few rounds, also shrink the limits to exercise those paths.
        let lim = if round % 5 == 0 {
            MeshLimits {
                max_buffer_bytes: 4096,
                max_triangles: 50,
            }
        } else {
            limits()
        };
        match gltf_read::load_from_bytes(&b, Path::new("h.glb"), UpAxis::Y, &lim) {
            Ok(_) => ok += 1,
            Err(e) => assert!(e.to_string().contains("h.glb"), "round {round}: {e}"),
        }
    }
    eprintln!("{ok} of 2500 mutated files still loaded");
    assert_eq!(
        gltf_read::caught_panics(),
        before,
        "the glTF parser panicked on a hostile number"
    );
    // Both outcomes occur: the mutations reach checks that refuse them, and harmless ones
    // (a changed min/max, a factor) still load.
    assert!(ok > 100 && ok < 2400, "{ok} of 2500 loaded");
}

#[test]
fn sparse_accessors_matrices_and_f64_translations() {
    let mut d = Doc::new();
    let pos = d.f32s(&[0., 0., 0., 1., 0., 0., 1., 0., -1.], "VEC3");
    // Sparse substitution of vertex 2 by (3, 4, −5), on top of the dense data.
    let sidx = d.add(&2u16.to_le_bytes(), 1, 5123, "SCALAR", json!({}));
    let svals: Vec<u8> = [3f32, 4., -5.]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let sval = d.add(&svals, 1, 5126, "VEC3", json!({}));
    let view = |a: usize, d: &Doc| d.accessors[a]["bufferView"].clone();
    let sparse = json!({"bufferView": view(pos, &d), "componentType": 5126, "count": 3, "type": "VEC3",
        "min": [0.0, 0.0, -5.0], "max": [3.0, 4.0, 0.0],
        "sparse": {"count": 1, "indices": {"bufferView": view(sidx, &d), "componentType": 5123},
                   "values": {"bufferView": view(sval, &d)}}});
    d.accessors.push(sparse);
    let spos = d.accessors.len() - 1;
    let degenerate = d.u32s(&[0, 1, 1]);
    // A translation that f32 cannot hold: 512345.123456789 needs f64.
    let (tx, tz) = (512345.123456789f64, -5234567.987654321f64);
    let bytes = d.finish(json!({
        "meshes": [{"primitives": [{"attributes": {"POSITION": spos}}]}],
        "nodes": [
            {"translation": [tx, 7.0, tz], "children": [1]},
            {"mesh": 0, "matrix": [1.0, 0.0, 0.0, 0.0,  0.0, 1.0, 0.0, 0.0,  0.0, 0.0, 1.0, 0.0,  0.5, 0.25, -0.125, 1.0]},
        ],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
    }));
    let m = load_gltf_bytes(&bytes, "sparse.gltf", UpAxis::Y).unwrap();
    assert_eq!(m.origin, [tx, -tz, 0.0]);
    let p = &m.primitives[0].positions;
    // glTF (x, y, z) + child (0.5, 0.25, −0.125) + root y 7 → scene (x, −z, y).
    assert_eq!(p[0], [0.5, 0.125, 7.25]);
    assert_eq!(p[1], [1.5, 0.125, 7.25]);
    assert_eq!(p[2], [3.5, 5.125, 11.25]);
    // A sparse index past the count is refused.
    let mut j: Value = serde_json::from_slice(&bytes).unwrap();
    j["accessors"][spos]["count"] = json!(2);
    j["meshes"][0]["primitives"][0]["indices"] = json!(degenerate);
    let e = err_of(load_gltf_bytes(
        &serde_json::to_vec(&j).unwrap(),
        "sparse.gltf",
        UpAxis::Y,
    ));
    assert!(e.contains("sparse index 2 out of range"), "{e}");
    // A bufferView-less accessor asking for 1.2 GB of zeros is refused.
    let mut j: Value = serde_json::from_slice(&bytes).unwrap();
    j["accessors"][spos]["count"] = json!(100_000_002);
    j["accessors"][spos]
        .as_object_mut()
        .unwrap()
        .remove("bufferView");
    let e =
        load_gltf_bytes(&serde_json::to_vec(&j).unwrap(), "sparse.gltf", UpAxis::Y).unwrap_err();
    assert!(matches!(e, deocclude::Error::Limit { .. }), "{e}");
}

/// A GLB from a JSON document and its BIN chunk (both padded to 4 bytes).
fn glb_of(mut j: Value, bin: &[u8]) -> Vec<u8> {
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    j["buffers"] = json!([{ "byteLength": bin.len() }]);
    let mut js = serde_json::to_vec(&j).unwrap();
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((28 + js.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

/// `mesh::load` reads a GLB from the open file (the BIN chunk in blocks of 1 MiB) and an
/// external `.bin` the same way: both must give exactly what the in-memory reader gives
/// on the file's bytes, and the known values. The accessors here cross block borders:
/// 100 000 interleaved POSITION + TEXCOORD_0 vertices (stride 20, 2 MB), a sparse
/// substitution on top, 1.2 MB of u32 indices read straight into triangles.
#[test]
fn large_glb_read_from_the_file_equals_its_bytes_and_the_truth() {
    let n = 100_000usize;
    let pos = |i: usize| {
        [
            (i % 317) as f32 * 0.25,
            (i / 317) as f32 * 0.5,
            -(i as f32) * 1e-3,
        ]
    };
    let uv = |i: usize| [(i % 1000) as f32 / 1000.0, (i / 1000) as f32 / 100.0];
    let mut bin = Vec::new();
    for i in 0..n {
        for c in pos(i).into_iter().chain(uv(i)) {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let tris: Vec<[u32; 3]> = (0..n as u32 - 2).map(|i| [i, i + 1, i + 2]).collect();
    let idx_at = bin.len();
    for t in &tris {
        for i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    // Sparse: vertices 7 and 99 998 replaced.
    let sp_at = bin.len();
    for i in [7u32, 99_998] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let sv_at = bin.len();
    let subst = [[1.0f32, 2.0, 3.0], [-4.0, 5.5, -6.25]];
    for c in subst.iter().flatten() {
        bin.extend_from_slice(&c.to_le_bytes());
    }
    let j = json!({
        "asset": {"version": "2.0"},
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": idx_at, "byteStride": 20},
            {"buffer": 0, "byteOffset": idx_at, "byteLength": sp_at - idx_at},
            {"buffer": 0, "byteOffset": sp_at, "byteLength": 8},
            {"buffer": 0, "byteOffset": sv_at, "byteLength": 24},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3",
             "min": [0.0, 0.0, -100.0], "max": [80.0, 160.0, 0.0],
             "sparse": {"count": 2, "indices": {"bufferView": 2, "componentType": 5125},
                        "values": {"bufferView": 3}}},
            {"bufferView": 0, "byteOffset": 12, "componentType": 5126, "count": n, "type": "VEC2"},
            {"bufferView": 1, "componentType": 5125, "count": tris.len() * 3, "type": "SCALAR"},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}]}],
        "nodes": [{"mesh": 0}],
    });
    let bytes = glb_of(j.clone(), &bin);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("big.glb");
    std::fs::write(&p, &bytes).unwrap();
    let from_file = mesh::load(&p, None, &limits()).unwrap();
    let from_bytes = gltf_read::load_from_bytes(&bytes, &p, UpAxis::Y, &limits()).unwrap();
    assert_bits_eq(&from_file, &from_bytes);
    let prim = &from_file.primitives[0];
    assert_eq!(prim.indices, tris);
    assert_eq!(prim.positions.len(), n);
    let scene = |q: [f32; 3]| [q[0], -q[2], q[1]];
    for i in [0, 1, 7, 52_428, 52_429, 99_998, 99_999] {
        let want = match i {
            7 => scene(subst[0]),
            99_998 => scene(subst[1]),
            _ => scene(pos(i)),
        };
        assert_eq!(prim.positions[i], want, "vertex {i}");
        assert_eq!(prim.uv0.as_ref().unwrap()[i], uv(i), "uv {i}");
    }
    // The same buffer as an external file of a `.gltf`.
    let mut g = j;
    std::fs::write(
        dir.path().join("big.bin"),
        &bytes[bytes.len() - bin.len().next_multiple_of(4)..],
    )
    .unwrap();
    g["buffers"] = json!([{ "byteLength": bin.len().next_multiple_of(4), "uri": "big.bin" }]);
    let gp = dir.path().join("big.gltf");
    std::fs::write(&gp, serde_json::to_vec(&g).unwrap()).unwrap();
    assert_bits_eq(&mesh::load(&gp, None, &limits()).unwrap(), &from_file);
    // An external file longer than its byteLength is refused as before.
    g["buffers"][0]["byteLength"] = json!(1000);
    std::fs::write(&gp, serde_json::to_vec(&g).unwrap()).unwrap();
    let e = mesh::load(&gp, None, &limits()).unwrap_err();
    assert!(
        matches!(
            e,
            deocclude::Error::Limit {
                value: 1001,
                limit: 1000,
                ..
            }
        ),
        "{e}"
    );
}

/// Damaged GLB files read from disk fail (or load) exactly as their bytes do in memory:
/// same mesh bit for bit, or the same error message.
#[test]
fn damaged_glb_files_fail_like_their_bytes() {
    let good = glb::to_bytes(&rich_mesh()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("fuzz.glb");
    let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
    let jlen = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    let (mut oks, mut errs) = (0, 0);
    for round in 0..600 {
        let mut b = good.clone();
        match round % 4 {
            // Cut anywhere.
            0 => b.truncate((next() as usize) % b.len()),
            // Damage the header and JSON chunk, or anywhere.
            r => {
                let n = 1 + (next() % 3) as usize;
                scramble(&mut b, n, r == 1, jlen, &mut next);
            }
        }
        std::fs::write(&p, &b).unwrap();
        let file = gltf_read::load(&p, UpAxis::Y, &limits());
        let bytes = gltf_read::load_from_bytes(&b, &p, UpAxis::Y, &limits());
        match (file, bytes) {
            (Ok(a), Ok(m)) => {
                assert_bits_eq(&a, &m);
                oks += 1;
            }
            (Err(a), Err(m)) => {
                assert_eq!(a.to_string(), m.to_string(), "round {round}");
                errs += 1;
            }
            (a, m) => panic!(
                "round {round}: file {:?} vs bytes {:?}",
                a.map(|m| m.triangle_count()),
                m.map(|m| m.triangle_count())
            ),
        }
    }
    eprintln!("{oks} loaded, {errs} refused");
    assert!(oks > 0 && errs > 100, "{oks} loaded, {errs} refused");
}

/// A GLB that is not a regular file (a named pipe) cannot be read at offsets: it is read
/// whole, as before, instead of losing its first bytes to the magic check.
#[test]
fn glb_from_a_named_pipe_is_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pipe.glb");
    let made = std::process::Command::new("mkfifo").arg(&p).status();
    if !made.is_ok_and(|s| s.success()) {
        deocclude::testkit::skip_current("mkfifo is not available");
        return;
    }
    let m = rich_mesh();
    let bytes = glb::to_bytes(&m).unwrap();
    let writer = {
        let p = p.clone();
        std::thread::spawn(move || std::fs::write(&p, &bytes).unwrap())
    };
    // A reader that opens the pipe a second time waits for a writer forever: fail, not hang.
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = {
        let p = p.clone();
        std::thread::spawn(move || tx.send(mesh::load(&p, None, &limits())).unwrap())
    };
    let back = rx
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("mesh::load did not return within 60 s: did it open the pipe twice?")
        .unwrap();
    reader.join().unwrap();
    writer.join().unwrap();
    assert_bits_eq(&m, &back);
}

mod obj;
