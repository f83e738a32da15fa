//! Unit tests of the tileset reader and writer.

use super::*;

#[test]
fn geodesy_round_trips() {
    for (lat, lon, h) in [(53.54, 9.97, 40.0), (-33.9, 151.2, -20.0), (0.0, 0.0, 0.0)] {
        let p = geodetic_to_ecef(f64::to_radians(lat), f64::to_radians(lon), h);
        let (a, o, hh) = ecef_to_geodetic(p);
        assert!((a.to_degrees() - lat).abs() < 1e-9, "{lat}");
        assert!((o.to_degrees() - lon).abs() < 1e-9, "{lon}");
        assert!((hh - h).abs() < 1e-6, "{h} vs {hh}");
        let e = enu_frame(p);
        assert!(is_enu(&e) || p.length() < 1e5);
        // Up is the ellipsoid normal: a point 10 m up is 10 m higher.
        let (_, _, h2) = ecef_to_geodetic(e.transform_point3(DVec3::new(0.0, 0.0, 10.0)));
        assert!((h2 - h - 10.0).abs() < 1e-6);
    }
}

#[test]
fn box_grows_to_enclose_points_and_only_then() {
    let mut b = [0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5];
    assert!(!grow_box(&mut b, &[DVec3::new(1.9, -0.9, 0.4)]));
    assert!(grow_box(&mut b, &[DVec3::new(3.0, 0.0, -1.0)]));
    // x now spans -2..3 (+1 mm), z -1 (−1 mm)..0.5.
    assert!((b[0] - 0.5005).abs() < 1e-9, "{b:?}");
    assert!((b[3] - 2.5005).abs() < 1e-9, "{b:?}");
    assert!((b[2] + 0.2505).abs() < 1e-9, "{b:?}");
    assert!((b[11] - 0.7505).abs() < 1e-9, "{b:?}");
}

/// A region root (identity transform, so the scene frame is ENU at the region's
/// centre on the ellipsoid) over a box child placed by its own ENU transform 40 m up:
/// content goes through the general f64 path both ways, and growing content grows the
/// child's box and the root's region.
#[test]
fn region_root_and_transformed_child_round_trip_and_grow() {
    use crate::mesh::{Mesh, Primitive};
    let dir = tempfile::tempdir().unwrap();
    let (lat, lon) = (53.5f64.to_radians(), 9.9f64.to_radians());
    let child = enu_frame(geodetic_to_ecef(lat, lon, 40.0));
    // A 10 × 10 m square at 0..1 m in the child's frame (glTF written Y-up by glb).
    let square = |z: f32| Mesh {
        primitives: vec![Primitive {
            positions: vec![
                [-5.0, -5.0, 0.0],
                [5.0, -5.0, 0.0],
                [5.0, 5.0, z],
                [-5.0, 5.0, z],
            ],
            indices: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        }],
        ..Default::default()
    };
    glb::write(&dir.path().join("c.glb"), &square(1.0)).unwrap();
    let d = 1e-5; // ~60 m of latitude
    let ts_json = json!({
        "asset": {"version": "1.0"},
        "geometricError": 10.0,
        "root": {
            "boundingVolume": {"region": [lon - d, lat - d, lon + d, lat + d, 30.0, 50.0]},
            "geometricError": 5.0,
            "refine": "ADD",
            "children": [{
                "transform": child.to_cols_array().to_vec(),
                "boundingVolume": {"box": [0.0, 0.0, 0.5, 5.1, 0.0, 0.0, 0.0, 5.1, 0.0, 0.0, 0.0, 0.6]},
                "geometricError": 0.0,
                "content": {"url": "c.glb"},
            }],
        },
    });
    std::fs::write(dir.path().join("tileset.json"), ts_json.to_string()).unwrap();
    let ts = Tileset::open(dir.path()).unwrap();
    assert!(ts.frame.scene_from_root != DMat4::IDENTITY);
    let g = ts.frame.origin_geodetic().unwrap();
    assert!((g[0] - 53.5).abs() < 1e-9 && (g[1] - 9.9).abs() < 1e-9 && g[2].abs() < 1e-6);
    let lim = MeshLimits::default();
    let m = ts.load_content((1, 0), None, &lim).unwrap();
    let (lo, hi) = crate::mesh::bounding_box(&m).unwrap();
    // 40 m up, within the curvature of the ENU plane over a few metres.
    assert!(
        (lo[2] - 40.0).abs() < 0.01 && (hi[2] - 41.0).abs() < 0.01,
        "{lo:?} {hi:?}"
    );
    // Back to the tile frame: the same points.
    let back = ts.to_tile_frame((1, 0), &m);
    for (p, q) in back.primitives[0]
        .positions
        .iter()
        .zip(&square(1.0).primitives[0].positions)
    {
        for k in 0..3 {
            assert!(
                (back.origin[k] + p[k] as f64 - q[k] as f64).abs() < 1e-4,
                "{p:?} {q:?}"
            );
        }
    }
    // Raise the content by 15 m: the child's box and the root's region grow.
    let mut up = m.clone();
    for p in &mut up.primitives[0].positions {
        p[2] += 15.0;
    }
    let out = tempfile::tempdir().unwrap();
    let st = ts.write(out.path(), &[((1, 0), up)], None).unwrap();
    assert_eq!(st.volumes_grown, 2);
    let w = Tileset::open(out.path()).unwrap();
    match (w.tiles[0].volume, w.tiles[1].volume) {
        (Volume::Region(r), Volume::Box(b)) => {
            assert!(r[5] > 56.0 && r[5] < 56.1, "{r:?}");
            assert!(b[2] + b[11] > 16.0 && b[2] + b[11] < 16.1, "{b:?}");
            assert!((b[2] - b[11] - (-0.1)).abs() < 1e-9, "bottom kept: {b:?}");
        }
        v => panic!("{v:?}"),
    }
    let written = std::fs::read_to_string(out.path().join("tileset.json")).unwrap();
    assert!(written.contains("\"uri\"") && !written.contains("\"url\""));
    assert!(written.contains("\"1.1\""));
}

/// GLB content placed in ECEF by its root node's translation (no RTC_CENTER, no tile
/// transform) keeps millimetres: the translation is applied in f64.
#[test]
fn ecef_placed_glb_keeps_precision() {
    use crate::mesh::{Mesh, Primitive};
    let dir = tempfile::tempdir().unwrap();
    let p = geodetic_to_ecef(53.5f64.to_radians(), 9.9f64.to_radians(), 40.0);
    let e = enu_frame(p);
    // A 2 m square 1 m above p, in ECEF, relative to p (the GLB root translation).
    let pts: Vec<DVec3> = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .iter()
        .map(|[x, y]| e.transform_vector3(DVec3::new(*x, *y, 1.0)))
        .collect();
    let mesh = Mesh {
        origin: p.to_array(),
        primitives: vec![Primitive {
            positions: pts
                .iter()
                .map(|v| [v.x as f32, v.y as f32, v.z as f32])
                .collect(),
            indices: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        }],
        ..Default::default()
    };
    glb::write(&dir.path().join("c.glb"), &mesh).unwrap();
    let ts_json = json!({
        "asset": {"version": "1.1"},
        "geometricError": 1.0,
        "root": {
            "boundingVolume": {"sphere": [p.x, p.y, p.z, 10.0]},
            "geometricError": 0.0,
            "refine": "REPLACE",
            "content": {"uri": "c.glb"},
        },
    });
    std::fs::write(dir.path().join("tileset.json"), ts_json.to_string()).unwrap();
    let ts = Tileset::open(&dir.path().join("tileset.json")).unwrap();
    let m = ts
        .load_content((0, 0), None, &MeshLimits::default())
        .unwrap();
    for v in &m.primitives[0].positions {
        let z = m.origin[2] + v[2] as f64;
        assert!(
            (z - 41.0).abs() < 0.005,
            "height {z}, want 41 (ENU at h = 0)"
        );
    }
}

/// The geometry-only read gives `load_content`'s mesh with placeholder images and
/// the real image sizes.
#[test]
fn geometry_read_skips_the_texels_only() {
    use crate::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
    let dir = tempfile::tempdir().unwrap();
    let img = image::RgbaImage::from_fn(37, 23, |x, y| image::Rgba([x as u8, y as u8, 7, 255]));
    let mesh = Mesh {
        origin: [10.0, -4.0, 0.0],
        primitives: vec![Primitive {
            positions: vec![[0.0, 0.0, 1.0], [3.0, 0.0, 1.5], [0.0, 2.0, 2.0]],
            uv0: Some(vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
            indices: vec![[0, 1, 2]],
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::Repeat,
                wrap_t: Wrap::Repeat,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: Some("atlas".into()),
            image: img,
        }],
        extras: None,
    };
    glb::write(&dir.path().join("c.glb"), &mesh).unwrap();
    let ts_json = json!({
        "asset": {"version": "1.1"},
        "geometricError": 1.0,
        "root": {
            "boundingVolume": {"box": [11.5, -3.0, 1.5, 2.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 1.0]},
            "geometricError": 0.0,
            "content": {"uri": "c.glb"},
        },
    });
    std::fs::write(dir.path().join("tileset.json"), ts_json.to_string()).unwrap();
    let ts = Tileset::open(dir.path()).unwrap();
    let lim = MeshLimits::default();
    let full = ts.load_content((0, 0), None, &lim).unwrap();
    let (geo, sizes) = ts.load_content_geometry((0, 0), None, &lim).unwrap();
    assert_eq!(sizes, vec![(37, 23)]);
    assert_eq!(geo.primitives, full.primitives);
    assert_eq!(geo.materials, full.materials);
    assert_eq!(geo.origin, full.origin);
    assert_eq!(geo.images.len(), 1);
    assert_eq!(geo.images[0].name.as_deref(), Some("atlas"));
    assert_eq!(geo.images[0].image.dimensions(), (1, 1));
    assert_eq!(full.images[0].image.dimensions(), (37, 23));
}

#[test]
fn b3dm_damage_is_a_clear_error() {
    let p = Path::new("t.b3dm");
    for (bytes, want) in [
        (b"b3dm".to_vec(), "shorter than the 28-byte header"),
        (
            [
                b"b3dm".as_slice(),
                &1u32.to_le_bytes(),
                &999u32.to_le_bytes(),
                &[0; 16],
            ]
            .concat(),
            "header says 999 bytes",
        ),
        (
            [
                b"b3dm".as_slice(),
                &1u32.to_le_bytes(),
                &28u32.to_le_bytes(),
                &[0; 16],
            ]
            .concat(),
            "no GLB",
        ),
    ] {
        let e = unwrap_b3dm(&bytes, p).unwrap_err().to_string();
        assert!(e.contains("damaged b3dm") && e.contains(want), "{e}");
    }
}

#[test]
fn implicit_morton_offsets_and_subdivision() {
    use implicit::*;
    // Quadtree: x in the even bits, y in the odd; octree: x, y, z in turn.
    assert_eq!(morton(Scheme::Quadtree, 1, 0, 0), 1);
    assert_eq!(morton(Scheme::Quadtree, 0, 1, 0), 2);
    assert_eq!(morton(Scheme::Quadtree, 3, 2, 0), 0b1101);
    assert_eq!(morton(Scheme::Octree, 1, 1, 1), 7);
    assert_eq!(morton(Scheme::Octree, 2, 0, 1), 0b001_100);
    assert_eq!(level_offset(Scheme::Quadtree, 3), 1 + 4 + 16);
    assert_eq!(level_offset(Scheme::Octree, 2), 9);
    let c = |level, x, y, z| ImplicitCoord {
        root: 0,
        level,
        x,
        y,
        z,
    };
    let root = Volume::Box([10.0, 20.0, 5.0, 8.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 2.0]);
    // Quadtree level 2, (3, 0): the east-most, south-most sixteenth, full height.
    let Volume::Box(b) = subdivide(&root, Scheme::Quadtree, &c(2, 3, 0, 0)) else {
        panic!()
    };
    assert_eq!([b[0], b[1], b[2]], [10.0 + 6.0, 20.0 - 3.0, 5.0]);
    assert_eq!([b[3], b[7], b[11]], [2.0, 1.0, 2.0]);
    let Volume::Box(b) = subdivide(&root, Scheme::Octree, &c(1, 0, 1, 1)) else {
        panic!()
    };
    assert_eq!([b[0], b[1], b[2]], [6.0, 22.0, 6.0]);
    assert_eq!([b[3], b[7], b[11]], [4.0, 2.0, 1.0]);
    // A region across the antimeridian splits its longitudes the short way round.
    let pi = std::f64::consts::PI;
    let r = Volume::Region([pi - 0.1, 0.0, -pi + 0.1, 0.2, -5.0, 15.0]);
    let Volume::Region(q) = subdivide(&r, Scheme::Quadtree, &c(1, 1, 1, 0)) else {
        panic!()
    };
    assert!(
        (q[0] - pi).abs() < 1e-12 || (q[0] + pi).abs() < 1e-12,
        "{q:?}"
    );
    assert!((q[2] - (-pi + 0.1)).abs() < 1e-12, "{q:?}");
    assert_eq!([q[1], q[3], q[4], q[5]], [0.1, 0.2, -5.0, 15.0]);
    assert_eq!(
        expand("c/{level}/{x}/{y}/{z}.glb", &c(3, 5, 6, 7)),
        "c/3/5/6/7.glb"
    );
}

#[test]
fn subtree_files_round_trip_and_damage_is_named() {
    use implicit::*;
    let dir = tempfile::tempdir().unwrap();
    let mut bits = SubtreeBits {
        contents: vec![Default::default(), Default::default()],
        ..Default::default()
    };
    for i in [0u128, 1, 3, 4] {
        bits.tiles.insert(i);
    }
    bits.contents[0].insert(0);
    bits.contents[0].insert(4);
    bits.children.insert(15);
    for binary in [true, false] {
        let p = dir.path().join(if binary { "0.subtree" } else { "0.json" });
        let (b, bin) = subtree_bytes(&bits, Scheme::Quadtree, 2, binary, "0.bin", &p).unwrap();
        std::fs::write(&p, &b).unwrap();
        if let Some(bin) = bin {
            std::fs::write(dir.path().join("0.bin"), bin).unwrap();
        }
        let s = read_subtree(&p, Scheme::Quadtree, 2, 2, &[]).unwrap();
        assert_eq!(s.binary, binary);
        let got: Vec<bool> = (0..5).map(|i| s.tiles.get(i)).collect();
        assert_eq!(got, [true, true, false, true, true]);
        assert!(s.contents[0].get(4) && !s.contents[0].get(1));
        assert_eq!(s.contents[1], Bits::Constant(false));
        assert!(s.children.get(15) && !s.children.get(14));
        // Two contents written, one declared: refused, naming the file.
        let e = read_subtree(&p, Scheme::Quadtree, 2, 1, &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains(&p.display().to_string()) && e.contains("contentAvailability"));
        // Three levels need more bits than two levels' bitstreams hold.
        let e = read_subtree(&p, Scheme::Quadtree, 3, 2, &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("too short"), "{e}");
    }
    let p = dir.path().join("0.subtree");
    let b = std::fs::read(&p).unwrap();
    std::fs::write(&p, &b[..b.len() - 3]).unwrap();
    let e = read_subtree(&p, Scheme::Quadtree, 2, 2, &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("0.subtree") && e.contains("truncated"), "{e}");
    let mut bad = b.clone();
    bad[4] = 2;
    std::fs::write(&p, &bad).unwrap();
    let e = read_subtree(&p, Scheme::Quadtree, 2, 2, &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("version 2"), "{e}");
}
