//! Damaged meshes: glTF/GLB, OBJ + MTL and PLY through bev-render.

use super::*;

/// Accessor index of attribute `attr` ("POSITION", …) of primitive 0.
fn attr_accessor(j: &Value, attr: &str) -> usize {
    j["meshes"][0]["primitives"][0]["attributes"][attr]
        .as_u64()
        .unwrap() as usize
}

fn edit_glb(p: &Path, f: impl FnOnce(&mut Value, &mut Vec<u8>)) {
    let (mut j, mut bin) = glb_split(&std::fs::read(p).unwrap());
    f(&mut j, &mut bin);
    std::fs::write(p, glb_join(&j, &bin)).unwrap();
}

/// Sets the first POSITION x to `v` in a GLB.
fn glb_position(p: &Path, v: f32) {
    edit_glb(p, |j, bin| {
        let a = attr_accessor(j, "POSITION");
        let view = j["accessors"][a]["bufferView"].as_u64().unwrap() as usize;
        let off = j["bufferViews"][view]["byteOffset"].as_u64().unwrap_or(0) as usize
            + j["accessors"][a]["byteOffset"].as_u64().unwrap_or(0) as usize;
        bin[off..off + 4].copy_from_slice(&v.to_le_bytes());
    })
}

#[test]
fn gltf_and_glb() {
    let tmp = tempfile::tempdir().unwrap();
    let g = |d: &Path| d.join("mesh.glb");
    let t = |d: &Path| d.join("mesh.gltf");
    let outside = tmp.path().join("outside.bin");
    std::fs::copy(base().join("mesh.bin"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    let huge_png = png_header(100_000, 100_000);
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, &str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "GLB truncated",
            "mesh.glb",
            Box::new(move |d| half(&g(d))),
            &["mesh.glb", "truncated"],
        ),
        (
            "GLB zero-length",
            "mesh.glb",
            Box::new(move |d| std::fs::write(g(d), b"").unwrap()),
            &["mesh.glb", "empty"],
        ),
        (
            "GLB wrong magic",
            "mesh.glb",
            Box::new(move |d| std::fs::write(g(d), png_header(4, 4)).unwrap()),
            &["mesh.glb", "magic"],
        ),
        (
            "glTF JSON truncated",
            "mesh.gltf",
            Box::new(move |d| half(&t(d))),
            &["mesh.gltf", "JSON"],
        ),
        (
            "GLB buffer claims 4 GiB",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    j["buffers"][0]["byteLength"] = json!(4u64 << 30)
                })
            }),
            &["mesh.glb", "byteLength"],
        ),
        (
            "GLB buffer claims 5 GiB",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    j["buffers"][0]["byteLength"] = json!(5u64 << 30)
                })
            }),
            &["mesh.glb", "limit"],
        ),
        (
            "accessor claims 300M VEC3 (3.6 GB)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["count"] = json!(300_000_000u64);
                })
            }),
            &["mesh.glb"],
        ),
        (
            "accessor claims 2^30 VEC3 (12 GiB)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["count"] = json!(1u64 << 30);
                })
            }),
            &["mesh.glb", "limit"],
        ),
        (
            "embedded texture PNG claims 100000²",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, bin| {
                    let v = j["images"][0]["bufferView"].as_u64().unwrap() as usize;
                    let off = bin.len().next_multiple_of(4);
                    bin.resize(off, 0);
                    bin.extend(&huge_png);
                    j["bufferViews"][v]["byteOffset"] = json!(off);
                    j["bufferViews"][v]["byteLength"] = json!(huge_png.len());
                    j["buffers"][0]["byteLength"] = json!(bin.len());
                })
            }),
            &["image 0", "limit"],
        ),
        (
            "NaN vertex position",
            "mesh.glb",
            Box::new(move |d| glb_position(&g(d), f32::NAN)),
            &["mesh.glb", "non-finite"],
        ),
        (
            "Inf vertex position",
            "mesh.glb",
            Box::new(move |d| glb_position(&g(d), f32::INFINITY)),
            &["mesh.glb", "non-finite"],
        ),
        (
            "wrong channel count (POSITION as VEC2)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["type"] = json!("VEC2");
                })
            }),
            &["mesh.glb"],
        ),
        (
            "wrong channel count (TEXCOORD_0 as VEC3)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "TEXCOORD_0");
                    j["accessors"][a]["type"] = json!("VEC3");
                })
            }),
            &["mesh.glb"],
        ),
        (
            "index out of range",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, bin| {
                    let a = j["meshes"][0]["primitives"][0]["indices"].as_u64().unwrap() as usize;
                    let view = j["accessors"][a]["bufferView"].as_u64().unwrap() as usize;
                    let off = j["bufferViews"][view]["byteOffset"].as_u64().unwrap_or(0) as usize;
                    bin[off..off + 4].copy_from_slice(&u32::MAX.to_le_bytes());
                })
            }),
            &["mesh.glb", "out of range"],
        ),
        (
            "buffer URI absolute",
            "mesh.gltf",
            Box::new(move |d| edit_json(&t(d), |v| v["buffers"][0]["uri"] = json!(outside_abs))),
            &["mesh.gltf", "absolute"],
        ),
        (
            "buffer URI `..`",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| v["buffers"][0]["uri"] = json!("../outside.bin"))
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer URI `%2e%2e/` (escaped `..`)",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    v["buffers"][0]["uri"] = json!("%2e%2e/outside.bin")
                })
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer URI file:///etc/passwd",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    v["buffers"][0]["uri"] = json!("file:///etc/passwd")
                })
            }),
            &["mesh.gltf", "file:"],
        ),
        (
            "buffer file symlinked outside",
            "mesh.gltf",
            Box::new(move |d| symlink(&outside_link, &d.join("mesh.bin"))),
            &["mesh.gltf", "symlink"],
        ),
        (
            "image URI `..`",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    let img = &mut v["images"][0];
                    img.as_object_mut().unwrap().remove("bufferView");
                    img.as_object_mut().unwrap().remove("mimeType");
                    img["uri"] = json!("../t.png");
                })
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer file missing",
            "mesh.gltf",
            Box::new(move |d| std::fs::remove_file(d.join("mesh.bin")).unwrap()),
            &["mesh.gltf", "mesh.bin"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, file, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.glb", "mesh.gltf", "mesh.bin"]);
        f(&d);
        rows.push(Outcome {
            reader: "glTF/GLB (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, file, exp),
        });
    }
    report(rows);
}

#[test]
fn obj_and_mtl() {
    let tmp = tempfile::tempdir().unwrap();
    let o = |d: &Path| d.join("mesh.obj");
    let outside = tmp.path().join("outside.mtl");
    std::fs::copy(base().join("m.mtl"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    let edit = |d: &Path, f: &dyn Fn(String) -> String| {
        let s = std::fs::read_to_string(o(d)).unwrap();
        std::fs::write(o(d), f(s)).unwrap();
    };
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated inside the vertex list",
            Box::new(move |d| {
                let s = std::fs::read_to_string(o(d)).unwrap();
                std::fs::write(o(d), &s[..s.find("vt ").unwrap() / 2]).unwrap()
            }),
            &["mesh.obj"],
        ),
        (
            "truncated inside a face line",
            Box::new(move |d| {
                let s = std::fs::read_to_string(o(d)).unwrap();
                let f = s.rfind("\nf ").unwrap();
                std::fs::write(o(d), format!("{}\nf 1/1 2/", &s[..f])).unwrap()
            }),
            &[
                ACCEPTED,
                "a cut text OBJ is a shorter OBJ; the faces before the cut are read, the two-vertex stub is dropped",
            ],
        ),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(o(d), b"").unwrap()),
            &["mesh.obj"],
        ),
        (
            "wrong magic (binary: a GLB)",
            Box::new(move |d| {
                std::fs::copy(base().join("mesh.glb"), o(d))
                    .map(|_| ())
                    .unwrap()
            }),
            &["mesh.obj"],
        ),
        (
            "absurd index (f 1 2 4294967295)",
            Box::new(move |d| edit(d, &|s| s + "f 1 2 4294967295\n")),
            &["mesh.obj"],
        ),
        (
            "absurd index (f 1 2 99999999999999999999)",
            Box::new(move |d| edit(d, &|s| s + "f 1 2 99999999999999999999\n")),
            &["mesh.obj"],
        ),
        (
            "NaN vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v nan 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "Inf vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v inf 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "1e999 vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v 1e999 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "wrong channel count (v with 2 coordinates)",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "mtllib absolute",
            Box::new(move |d| {
                let a = outside_abs.clone();
                edit(d, &move |s| {
                    s.replacen("mtllib m.mtl", &format!("mtllib {a}"), 1)
                })
            }),
            &["mesh.obj", "absolute"],
        ),
        (
            "mtllib `..`",
            Box::new(move |d| {
                edit(d, &|s| {
                    s.replacen("mtllib m.mtl", "mtllib ../outside.mtl", 1)
                })
            }),
            &["mesh.obj", ".."],
        ),
        (
            "mtllib symlinked outside",
            Box::new(move |d| symlink(&outside_link, &d.join("m.mtl"))),
            &["mesh.obj", "symlink"],
        ),
        (
            "mtllib missing",
            Box::new(move |d| std::fs::remove_file(d.join("m.mtl")).unwrap()),
            &["mesh.obj", "m.mtl"],
        ),
        (
            "MTL `Kd` with 2 values (fuzz crash: tobj panicked)",
            Box::new(move |d| std::fs::write(d.join("m.mtl"), "newmtl a\nKd 1 1\n").unwrap()),
            &["m.mtl", "Kd needs three numbers"],
        ),
        (
            "map_Kd `..`",
            Box::new(move |d| {
                std::fs::write(d.join("m.mtl"), "newmtl a\nmap_Kd ../t.png\n").unwrap()
            }),
            &["..", "escapes"],
        ),
        (
            "map_Kd absolute",
            Box::new(move |d| {
                std::fs::write(d.join("m.mtl"), "newmtl a\nmap_Kd /etc/passwd\n").unwrap()
            }),
            &["/etc/passwd", "absolute"],
        ),
        (
            "texture PNG claims 100000²",
            Box::new(move |d| {
                std::fs::write(d.join("t.png"), png_header(100_000, 100_000)).unwrap()
            }),
            &["t.png", "limit"],
        ),
        (
            "texture truncated",
            Box::new(move |d| half(&d.join("t.png"))),
            &["t.png"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.obj", "m.mtl", "t.png"]);
        f(&d);
        rows.push(Outcome {
            reader: "OBJ/MTL (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, "mesh.obj", exp),
        });
    }
    report(rows);
}

#[test]
fn ply() {
    let tmp = tempfile::tempdir().unwrap();
    let y = |d: &Path| d.join("mesh.ply");
    let edit = move |d: &Path, f: &dyn Fn(String) -> String| {
        let s = std::fs::read_to_string(y(d)).unwrap();
        std::fs::write(y(d), f(s)).unwrap();
    };
    // Replaces the header line that starts like `new` (`element vertex 4000000000`: the
    // line `element vertex N`) with `new`.
    fn header_line(s: String, new: &str) -> String {
        let key = new.rsplit_once(' ').unwrap().0;
        let old = s.lines().find(|l| l.starts_with(key)).unwrap().to_string();
        s.replacen(&old, new, 1)
    }
    let outside = tmp.path().join("outside.png");
    std::fs::copy(base().join("t.png"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated (inside the faces)",
            Box::new(move |d| half(&y(d))),
            &["mesh.ply"],
        ),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(y(d), b"").unwrap()),
            &["mesh.ply"],
        ),
        (
            "wrong magic (a GLB)",
            Box::new(move |d| {
                std::fs::copy(base().join("mesh.glb"), y(d))
                    .map(|_| ())
                    .unwrap()
            }),
            &["mesh.ply"],
        ),
        (
            "absurd vertex count (4000000000)",
            Box::new(move |d| edit(d, &|s| header_line(s, "element vertex 4000000000"))),
            &["mesh.ply"],
        ),
        (
            "absurd face count (300000000)",
            Box::new(move |d| edit(d, &|s| header_line(s, "element face 300000000"))),
            &["mesh.ply"],
        ),
        (
            "NaN vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("\n0 0 0\n", "\nnan 0 0\n", 1))),
            &["mesh.ply"],
        ),
        (
            "Inf vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("\n0 0 0\n", "\ninf 0 0\n", 1))),
            &["mesh.ply"],
        ),
        (
            "wrong channel count (no z property)",
            Box::new(move |d| edit(d, &|s| s.replacen("property float z\n", "", 1))),
            &["mesh.ply"],
        ),
        (
            "index out of range",
            Box::new(move |d| edit(d, &|s| s.replacen("\n3 0 1 12 ", "\n3 0 1 4000000 ", 1))),
            &["mesh.ply"],
        ),
        (
            "TextureFile `..`",
            Box::new(move |d| {
                edit(d, &|s| {
                    s.replacen("TextureFile t.png", "TextureFile ../outside.png", 1)
                })
            }),
            &["mesh.ply", ".."],
        ),
        (
            "TextureFile absolute",
            Box::new(move |d| {
                let a = outside_abs.clone();
                edit(d, &move |s| {
                    s.replacen("TextureFile t.png", &format!("TextureFile {a}"), 1)
                })
            }),
            &["mesh.ply", "absolute"],
        ),
        (
            "TextureFile symlinked outside",
            Box::new(move |d| symlink(&outside_link, &d.join("t.png"))),
            &["mesh.ply", "symlink"],
        ),
        (
            "texture PNG claims 100000²",
            Box::new(move |d| {
                std::fs::write(d.join("t.png"), png_header(100_000, 100_000)).unwrap()
            }),
            &["t.png", "limit"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.ply", "t.png"]);
        f(&d);
        rows.push(Outcome {
            reader: "PLY (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, "mesh.ply", exp),
        });
    }
    report(rows);
}
