//! The OBJ + MTL reader: textures, origin, V flip, vertex colours, and damaged input.

use super::*;

/// An OBJ in UTM-sized coordinates with an MTL and a `map_Kd` texture in a subfolder.
fn write_obj_scene(dir: &Path, faces: &str, map: &str) -> PathBuf {
    let obj = format!(
        "# test\nmtllib scene.mtl\n\
         v 512345.75 5234567.25 10.5\nv 512347.75 5234567.25 10.5\nv 512347.75 5234569.25 11.5\nv 512345.75 5234569.25 11.5\n\
         vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
         usemtl ground\n{faces}\n"
    );
    std::fs::write(dir.join("scene.obj"), obj).unwrap();
    std::fs::write(
        dir.join("scene.mtl"),
        format!("newmtl ground\nKd 0.8 0.6 0.4\n{map}\n"),
    )
    .unwrap();
    std::fs::create_dir_all(dir.join("tex")).unwrap();
    rgba_image(6, 4, false)
        .save(dir.join("tex/ground.png"))
        .unwrap();
    dir.join("scene.obj")
}

#[test]
fn obj_with_mtl_texture_origin_and_v_flip() {
    let dir = tempfile::tempdir().unwrap();
    let p = write_obj_scene(dir.path(), "f 1/1 2/2 3/3 4/4", "map_Kd tex/ground.png");
    let m = mesh::load(&p, None, &limits()).unwrap();
    // Bounding box minimum floored to whole metres, z origin 0.
    assert_eq!(m.origin, [512345.0, 5234567.0, 0.0]);
    assert_eq!(m.triangle_count(), 2);
    let prim = &m.primitives[0];
    assert_eq!(prim.positions.len(), 4);
    assert_eq!(prim.positions[0], [0.75, 0.25, 10.5]);
    assert_eq!(prim.positions[2], [2.75, 2.25, 11.5]);
    let uv = prim.uv0.as_ref().unwrap();
    assert_eq!(uv[0], [0.0, 1.0]); // OBJ v = 0 is the bottom row
    assert_eq!(uv[2], [1.0, 0.0]);
    // The quad is counter-clockwise seen from above (+Z).
    for &t in &prim.indices {
        assert!(tri_normal(prim, t).z > 0.0);
    }
    let mat = &m.materials[prim.material.unwrap()];
    assert_eq!(mat.name.as_deref(), Some("ground"));
    assert_eq!(mat.base_color_factor, [0.8, 0.6, 0.4, 1.0]);
    let tex = mat.base_color_texture.as_ref().unwrap();
    assert_eq!(m.images[tex.image].image, rgba_image(6, 4, false));
    assert_eq!((tex.wrap_s, tex.wrap_t), (Wrap::Repeat, Wrap::Repeat));
    // An OBJ read with --up y swaps axes: file y becomes scene z.
    let y = mesh::load(&p, Some(UpAxis::Y), &limits()).unwrap();
    assert_eq!(y.origin, [512345.0, -12.0, 0.0]);
    assert_eq!(y.primitives[0].positions[0], [0.75, 1.5, 5234567.25]);
    // OBJ → GLB → Mesh is exact too.
    assert_bits_eq(&m, &round_trip(&m));
}

#[test]
fn obj_vertex_colors_and_map_options() {
    let dir = tempfile::tempdir().unwrap();
    let obj = "v 0 0 0 1 0.5 0\nv 1 0 0 0 0 1\nv 0 1 0 1 1 1\nvn 0 3 4\nf 1//1 2//1 3//1\n";
    std::fs::write(dir.path().join("c.obj"), obj).unwrap();
    let m = mesh::load(&dir.path().join("c.obj"), None, &limits()).unwrap();
    let c = m.primitives[0].colors.as_ref().unwrap();
    assert_eq!(c[0][0], 1.0);
    assert!(
        (c[0][1] - 0.21404).abs() < 1e-4,
        "sRGB 0.5 → linear: {:?}",
        c[0]
    );
    assert_eq!(c[1], [0.0, 0.0, 1.0, 1.0]);
    // Normals are made unit length (glTF requires it); Z up: no axis swap.
    assert_eq!(
        m.primitives[0].normals.as_ref().unwrap()[0],
        [0.0, 0.6, 0.8]
    );
    assert!(m.primitives[0].uv0.is_none() && m.materials.is_empty());
    let p = write_obj_scene(
        dir.path(),
        "f 1/1 2/2 3/3",
        "map_Kd -clamp on -o 0 0 tex/ground.png",
    );
    let m = mesh::load(&p, None, &limits()).unwrap();
    let tex = m.materials[0].base_color_texture.as_ref().unwrap();
    assert_eq!(tex.wrap_s, Wrap::ClampToEdge);
}

#[test]
fn bad_obj_input_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let check = |p: &Path, want: &[&str]| {
        let e = err_of(mesh::load(p, None, &limits()));
        for w in want {
            assert!(e.contains(w), "{}: {e:?} lacks {w:?}", p.display());
        }
    };
    let p = write_obj_scene(d, "f 1/1 2/2 3/3", "map_Kd tex/missing.png");
    check(&p, &["scene.obj", "missing.png"]);
    let p = write_obj_scene(d, "f 1/1 2/2 3/3", "map_Kd ../ground.png");
    check(&p, &["scene.obj", "`..`"]);
    let p = write_obj_scene(d, "f 1/1 2/2 9/3", "map_Kd tex/ground.png");
    check(&p, &["scene.obj", "out of bounds"]);
    let p = write_obj_scene(d, "f 1/1 2/2 3/7", "map_Kd tex/ground.png");
    check(&p, &["scene.obj"]);
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    check(
        &write("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        &["nan.obj", "non-finite"],
    );
    check(
        &write("inf.obj", "v 1e999 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        &["inf.obj"],
    );
    check(
        &write("empty.obj", "v 0 0 0\nv 1 0 0\n"),
        &["empty.obj", "no triangles"],
    );
    check(&write("zero.obj", ""), &["zero.obj", "no triangles"]);
    check(
        &write("idx0.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
        &["idx0.obj"],
    );
    check(
        &write("neg.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -9\n"),
        &["neg.obj"],
    );
    check(
        &write("garbage.obj", "v a b c\nf x y z\n"),
        &["garbage.obj"],
    );
    check(
        &write(
            "mtl.obj",
            "mtllib /etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        ),
        &["mtl.obj", "absolute"],
    );
    check(
        &write(
            "nomtl.obj",
            "mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        ),
        &["nomtl.obj", "gone.mtl"],
    );
    check(&d.join("absent.obj"), &["absent.obj"]);
}

/// Random edits of a small OBJ must give an error or a mesh, never a panic.
#[test]
fn random_obj_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let base = write_obj_scene(
        dir.path(),
        "f 1/1 2/2 3/3 4/4\nf 1 3 4",
        "map_Kd tex/ground.png",
    );
    let good = std::fs::read(&base).unwrap();
    let alphabet = b" \n/-0123456789.efvtnm#";
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let p = dir.path().join("fuzz.obj");
    for _ in 0..400 {
        let mut b = good.clone();
        for _ in 0..1 + next() % 3 {
            let at = next() as usize % b.len();
            b[at] = alphabet[next() as usize % alphabet.len()];
        }
        std::fs::write(&p, &b).unwrap();
        let _ = mesh::load(&p, None, &limits());
    }
}
