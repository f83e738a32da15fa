//! PLY reader: round trips of generated meshes in all three encodings, files shaped like
//! COLMAP's and OpenMVS's, the up axis, and damaged input (every failure an error naming
//! the file, never a panic).

use deocclude::mesh::ply_write::PlyEncoding;
use deocclude::mesh::{self, Mesh, MeshLimits, Primitive, UpAxis, ply_read, ply_write};
use std::path::{Path, PathBuf};

const ENCODINGS: [PlyEncoding; 3] = [
    PlyEncoding::Ascii,
    PlyEncoding::BinaryLittleEndian,
    PlyEncoding::BinaryBigEndian,
];

fn srgb8_to_linear(c: u8) -> f32 {
    let c = c as f64 / 255.0;
    (if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }) as f32
}

fn linear_to_srgb8(l: f32) -> u8 {
    let l = l as f64;
    let s = if l <= 0.0031308 {
        l * 12.92
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round() as u8
}

/// An `n×n`-quad terrain in UTM (origin 500 000 / 4 000 000 m), with unit normals and
/// sRGB-byte vertex colors; its bounding box minimum lies inside the origin's first metre
/// so the reader's origin rule gives the same origin back.
fn colored_terrain(n: u32) -> (Mesh, Vec<[u8; 4]>) {
    let mut p = Primitive::default();
    let mut normals = vec![];
    let mut colors = vec![];
    let mut bytes = vec![];
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (0.25 + i as f32 * 0.7, 0.5 + j as f32 * 0.45);
            p.positions.push([x, y, 12.0 + (x * 0.3).sin() + y * 0.1]);
            let nn = glam::Vec3::new(-0.3 * (x * 0.3).cos(), -0.1, 1.0).normalize();
            normals.push([nn.x, nn.y, nn.z]);
            let c = [
                (i * 37 % 256) as u8,
                (j * 53 % 256) as u8,
                ((i ^ j) * 11 % 256) as u8,
                255,
            ];
            bytes.push(c);
            colors.push([
                srgb8_to_linear(c[0]),
                srgb8_to_linear(c[1]),
                srgb8_to_linear(c[2]),
                1.0,
            ]);
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            let (b, c, d) = (a + 1, a + n + 2, a + n + 1);
            p.indices.push([a, b, c]);
            p.indices.push([a, c, d]);
        }
    }
    p.normals = Some(normals);
    p.colors = Some(colors);
    let mesh = Mesh {
        origin: [500_000.0, 4_000_000.0, 0.0],
        primitives: vec![p],
        ..Default::default()
    };
    (mesh, bytes)
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn load(p: &Path) -> deocclude::Result<Mesh> {
    mesh::load(p, None, &MeshLimits::default())
}

fn err(p: &Path) -> String {
    let e = load(p).expect_err("the file should be refused").to_string();
    assert!(
        e.contains(&p.display().to_string()),
        "the error should name the file: {e}"
    );
    assert!(!e.contains('\n'), "one line: {e}");
    e
}

#[test]
fn generated_mesh_round_trips_in_every_encoding() {
    let dir = tempfile::tempdir().unwrap();
    let (m, srgb) = colored_terrain(12);
    let mut read_back = vec![];
    for enc in ENCODINGS {
        let bytes = ply_write::to_bytes(&m, enc);
        let path = write(dir.path(), &format!("{enc:?}.ply"), &bytes);
        let r = load(&path).unwrap();
        assert_eq!(r.origin, m.origin, "{enc:?}");
        assert_eq!(r.primitives.len(), 1);
        let (a, b) = (&r.primitives[0], &m.primitives[0]);
        assert_eq!(a.indices, b.indices, "{enc:?}");
        // Positions bit for bit (written as double world coordinates).
        let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.positions), bits(&b.positions), "{enc:?}");
        // Normals: float in the file, renormalised on read.
        let worst = a
            .normals
            .as_ref()
            .unwrap()
            .iter()
            .flatten()
            .zip(b.normals.as_ref().unwrap().iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "{enc:?}: normal error {worst}");
        // Colors: the same sRGB bytes.
        let got: Vec<[u8; 4]> = a
            .colors
            .as_ref()
            .unwrap()
            .iter()
            .map(|c| {
                [
                    linear_to_srgb8(c[0]),
                    linear_to_srgb8(c[1]),
                    linear_to_srgb8(c[2]),
                    (c[3] * 255.0).round() as u8,
                ]
            })
            .collect();
        assert_eq!(got, srgb, "{enc:?}");
        assert!(a.material.is_none() && r.materials.is_empty());
        // Writing what was read gives the same file (normals aside: renormalised).
        let strip = |m: &Mesh| {
            let mut m = m.clone();
            m.primitives[0].normals = None;
            ply_write::to_bytes(&m, enc)
        };
        assert!(
            strip(&r) == strip(&m),
            "{enc:?}: the rewritten file differs"
        );
        read_back.push(r);
    }
    assert!(
        read_back[0] == read_back[1],
        "ASCII and little endian differ"
    );
    assert!(read_back[1] == read_back[2], "little and big endian differ");
}

/// A COLMAP-style `meshed-poisson.ply`: float positions, big endian, uchar colors, an
/// unknown scalar and an unknown list in the vertex element, a quad and a pentagon,
/// and an extra element after the faces.
#[test]
fn colmap_style_binary_with_unknown_properties_and_polygons() {
    let dir = tempfile::tempdir().unwrap();
    let header = "ply\r\nformat binary_big_endian 1.0\r\ncomment generated by a test\r\n\
        element vertex 5\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
        property float confidence\r\nproperty list uchar short extra\r\n\
        property uchar red\r\nproperty uchar green\r\nproperty uchar blue\r\n\
        element face 2\r\nproperty uchar flags\r\nproperty list uchar uint vertex_index\r\n\
        element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\nend_header\r\n";
    let mut b = header.as_bytes().to_vec();
    let verts: [([f32; 3], u8, [u8; 3]); 5] = [
        ([10.5, 20.25, 3.0], 0, [255, 0, 0]),
        ([12.5, 20.25, 3.0], 2, [0, 255, 0]),
        ([12.5, 22.25, 3.5], 1, [0, 0, 255]),
        ([10.5, 22.25, 3.5], 0, [128, 128, 128]),
        ([11.5, 23.25, 4.0], 3, [10, 20, 30]),
    ];
    for (p, nextra, c) in verts {
        for x in p {
            b.extend_from_slice(&x.to_be_bytes());
        }
        b.extend_from_slice(&0.9f32.to_be_bytes());
        b.push(nextra);
        for k in 0..nextra {
            b.extend_from_slice(&(k as i16 * 1000 - 7).to_be_bytes());
        }
        b.extend_from_slice(&c);
    }
    // Face 0: quad 0 1 2 3; face 1: pentagon 0 1 2 4 3.
    for (flags, f) in [(7u8, vec![0u32, 1, 2, 3]), (1, vec![0, 1, 2, 4, 3])] {
        b.push(flags);
        b.push(f.len() as u8);
        for i in f {
            b.extend_from_slice(&i.to_be_bytes());
        }
    }
    b.extend_from_slice(&0i32.to_be_bytes());
    b.extend_from_slice(&1i32.to_be_bytes());
    let path = write(dir.path(), "meshed-poisson.ply", &b);
    let m = load(&path).unwrap();
    assert_eq!(m.origin, [10.0, 20.0, 0.0]);
    let p = &m.primitives[0];
    assert_eq!(p.positions.len(), 5);
    assert_eq!(p.positions[4], [1.5, 3.25, 4.0]);
    assert_eq!(
        p.indices,
        vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 4], [0, 4, 3]]
    );
    let c = p.colors.as_ref().unwrap();
    assert_eq!(c[0], [1.0, 0.0, 0.0, 1.0]);
    assert_eq!(linear_to_srgb8(c[3][0]), 128);
    assert_eq!(linear_to_srgb8(c[4][2]), 30);
    assert!(p.normals.is_none() && p.uv0.is_none());
}

/// An OpenMVS-style `scene_dense_mesh_texture.ply`: ASCII, per-face `texcoord` lists,
/// two `TextureFile`s selected by `texnumber`, float colors that the texture replaces.
#[test]
fn openmvs_style_texcoords_and_texture_files() {
    let dir = tempfile::tempdir().unwrap();
    for (name, c) in [("tex0.png", [200u8, 10, 10]), ("tex1.png", [10u8, 10, 200])] {
        image::RgbImage::from_pixel(4, 4, image::Rgb(c))
            .save(dir.path().join(name))
            .unwrap();
    }
    let text = "ply\nformat ascii 1.0\ncomment TextureFile tex0.png\n\
        comment TextureFile tex1.png\nelement vertex 4\nproperty float x\nproperty float y\n\
        property float z\nproperty float nx\nproperty float ny\nproperty float nz\n\
        property float red\nproperty float green\nproperty float blue\n\
        element face 2\nproperty list uchar int vertex_indices\n\
        property list uchar float texcoord\nproperty int texnumber\nend_header\n\
        0 0 0 0 0 2 1 0 0\n1 0 0 0 0 2 1 0 0\n1 1 0 0 0 2 1 0 0\n0 1 0 0 0 2 1 0 0\n\
        3 0 1 2 6 0 0 1 0 1 1 0\n\
        3 0 2 3 6 0.25 0.25 0.75 0.75 0.25 0.75 1\n";
    let path = write(dir.path(), "scene_dense_mesh_texture.ply", text.as_bytes());
    let m = load(&path).unwrap();
    assert_eq!(m.images.len(), 2);
    assert_eq!(m.materials.len(), 2);
    assert_eq!(m.primitives.len(), 2);
    for (k, p) in m.primitives.iter().enumerate() {
        assert_eq!(p.material, Some(k));
        assert_eq!(p.indices, vec![[0, 1, 2]]);
        assert!(p.colors.is_none(), "the texture replaces vertex colors");
        assert_eq!(p.normals.as_ref().unwrap()[0], [0.0, 0.0, 1.0]);
    }
    // v flipped: PLY v = 1 → glTF v = 0.
    assert_eq!(
        m.primitives[0].uv0.as_ref().unwrap(),
        &vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]
    );
    assert_eq!(m.primitives[1].positions[2], [0.0, 1.0, 0.0]);
    assert_eq!(m.images[1].image.get_pixel(0, 0).0, [10, 10, 200, 255]);

    // The same file with a texture name leaving the folder is refused.
    let evil = text.replace("tex1.png", "../tex1.png");
    let path = write(dir.path(), "evil.ply", evil.as_bytes());
    assert!(err(&path).contains("refusing path"));
    // …and with a missing texture too (rather than a silently white mesh).
    let missing = text.replace("tex1.png", "nope.png");
    let path = write(dir.path(), "missing.ply", missing.as_bytes());
    assert!(err(&path).contains("nope.png"));
    // A texnumber without its TextureFile.
    let path = write(
        dir.path(),
        "texnumber.ply",
        text.replace("0.75 1\n", "0.75 2\n").as_bytes(),
    );
    assert!(err(&path).contains("texnumber 2"));
}

#[test]
fn default_up_is_z_and_up_y_rotates() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n\
        property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n0 2 5\n3 0 1 2\n";
    let path = write(dir.path(), "tri.ply", text.as_bytes());
    let z = load(&path).unwrap();
    assert_eq!(z.primitives[0].positions[2], [0.0, 2.0, 5.0]);
    assert_eq!(mesh::default_up(&path), UpAxis::Z);
    let y = mesh::load(&path, Some(UpAxis::Y), &MeshLimits::default()).unwrap();
    // File (x, y, z) with Y up is scene (x, −z, y); the origin is the floored minimum.
    assert_eq!(y.origin, [0.0, -5.0, 0.0]);
    assert_eq!(y.primitives[0].positions[2], [0.0, 0.0, 2.0]);
}

#[test]
fn damaged_files_give_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ascii = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
        property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    assert!(load(&write(d, "ok.ply", ascii.as_bytes())).is_ok());
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "magic.ply",
            ascii.replacen("ply", "plx", 1),
            "not a PLY file",
        ),
        (
            "noend.ply",
            ascii.replace("end_header", "end_headr"),
            "no end_header",
        ),
        (
            "format.ply",
            ascii.replace("ascii 1.0", "binary_middle_endian 1.0"),
            "unknown format",
        ),
        (
            "type.ply",
            ascii.replace("float x", "float128 x"),
            "unknown property type",
        ),
        (
            "lie.ply",
            ascii.replace("vertex 3", "vertex 3000000000000"),
            "truncated file or a wrong count",
        ),
        (
            "short.ply",
            ascii.replace("0 1 0\n3 0 1 2\n", "0 1 0\n3 0 1\n"),
            "ends early",
        ),
        (
            "index.ply",
            ascii.replace("3 0 1 2", "3 0 1 7"),
            "vertex index 7 out of range",
        ),
        (
            "nan.ply",
            ascii.replace("1 0 0\n", "1 zero 0\n"),
            "not a number",
        ),
        (
            "points.ply",
            ascii.replace("face 1", "face 0").replace("3 0 1 2\n", ""),
            "point cloud",
        ),
        (
            "noxyz.ply",
            ascii.replace("float z", "float w"),
            "no scalar x, y and z",
        ),
        (
            "listlen.ply",
            ascii.replace("3 0 1 2", "300000 0 1 2"),
            "longer than the rest of the file",
        ),
        (
            "degenerate.ply",
            ascii.replace("3 0 1 2", "2 0 1 "),
            "no triangle",
        ),
    ];
    for (name, text, want) in &cases {
        let p = write(d, name, text.as_bytes());
        let e = err(&p);
        assert!(e.contains(want), "{name}: {e}");
    }
    // The triangle limit is checked before the faces are read.
    let p = write(d, "limit.ply", ascii.as_bytes());
    let limits = MeshLimits {
        max_triangles: 0,
        ..Default::default()
    };
    let e = mesh::load(&p, None, &limits).unwrap_err().to_string();
    assert!(e.contains("exceeds the limit"), "{e}");
    // Non-finite positions are caught by the mesh invariants.
    let p = write(
        d,
        "inf.ply",
        ascii.replace("1 0 0\n", "1 inf 0\n").as_bytes(),
    );
    assert!(err(&p).contains("non-finite"));
}

/// Every prefix of a binary file and every single-byte corruption of its header and
/// first values: an error or a mesh, never a panic, and the count header lie cannot make
/// the reader allocate.
#[test]
fn truncated_and_corrupted_binaries_never_panic() {
    let (m, _) = colored_terrain(3);
    for enc in [
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
    ] {
        let bytes = ply_write::to_bytes(&m, enc);
        let path = Path::new("mem.ply");
        let parse = |b: &[u8]| ply_read::parse(b, path, None, UpAxis::Z, &MeshLimits::default());
        let mut errors = 0;
        for n in 0..bytes.len() {
            if parse(&bytes[..n]).is_err() {
                errors += 1;
            }
        }
        // A prefix that keeps every face is complete; every shorter one fails.
        assert_eq!(errors, bytes.len(), "{enc:?}: every truncation is an error");
        for i in 0..bytes.len().min(600) {
            for v in [0u8, 0xff, b'9', b' '] {
                let mut b = bytes.clone();
                b[i] = v;
                let _ = parse(&b);
            }
        }
    }
    // ASCII: a prefix may still parse (a cut "12" reads as "1"), but nothing panics, and
    // the prefixes that end inside the header or the vertices all fail.
    let bytes = ply_write::to_bytes(&m, PlyEncoding::Ascii);
    let path = Path::new("mem.ply");
    let parse = |b: &[u8]| ply_read::parse(b, path, None, UpAxis::Z, &MeshLimits::default());
    let faces_at = bytes.len() - (m.triangle_count() * 6);
    let mut ok_prefixes = 0;
    for n in 0..bytes.len() {
        if parse(&bytes[..n]).is_ok() {
            ok_prefixes += 1;
            assert!(
                n > faces_at,
                "a prefix of {n} bytes without all faces parsed"
            );
        }
    }
    eprintln!("{ok_prefixes} ASCII prefixes parse (cut inside the last face line)");
    for i in 0..bytes.len() {
        for v in [0u8, b'-', b'9', b'\n', b'e'] {
            let mut b = bytes.clone();
            b[i] = v;
            let _ = parse(&b);
        }
    }
}
