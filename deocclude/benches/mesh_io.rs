//! Mesh I/O speed: GLB write and read of a generated 2 M-triangle textured grid, and a read
//! of the real Autzen mesh when it is present. `cargo bench -p deocclude --bench mesh_io`.

use deocclude::mesh::{self, Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, Wrap};
use std::time::Instant;

fn grid(n: u32) -> Mesh {
    let mut p = Primitive {
        material: Some(0),
        ..Default::default()
    };
    let mut uv = Vec::with_capacity(((n + 1) * (n + 1)) as usize);
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (i as f32 * 0.25, j as f32 * 0.25);
            p.positions.push([x, y, (x * 0.1).sin() + (y * 0.07).cos()]);
            uv.push([i as f32 / n as f32, j as f32 / n as f32]);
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
    Mesh {
        origin: [512345.0, 5234567.0, 0.0],
        primitives: vec![p],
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
            name: None,
            image: image::RgbaImage::from_fn(2048, 2048, |x, y| {
                image::Rgba([(x ^ y) as u8, (x * 3) as u8, (y * 5) as u8, 255])
            }),
        }],
        extras: None,
    }
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = grid(1000);
    let tris = m.triangle_count() as f64;
    let path = dir.path().join("grid.glb");
    let t = Instant::now();
    mesh::glb::write(&path, &m).expect("write");
    let w = t.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path).expect("size").len() as f64 / 1e6;
    let t = Instant::now();
    let back = mesh::load(&path, None, &MeshLimits::default()).expect("read");
    let r = t.elapsed().as_secs_f64();
    assert_eq!(back, m);
    println!(
        "GLB write: {:.2} M triangles + 2048² PNG in {w:.3} s ({size:.1} MB, {:.1} M tri/s)",
        tris / 1e6,
        tris / w / 1e6
    );
    println!(
        "GLB read:  {:.2} M triangles + 2048² PNG in {r:.3} s ({:.1} M tri/s)",
        tris / 1e6,
        tris / r / 1e6
    );
    let autzen = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/autzen-lot-north/lot-north-textured.glb"
    );
    if std::path::Path::new(autzen).exists() {
        let t = Instant::now();
        let a = mesh::load(autzen.as_ref(), None, &MeshLimits::default()).expect("autzen");
        println!(
            "Autzen read: {} triangles + 666×300 PNG in {:.3} s",
            a.triangle_count(),
            t.elapsed().as_secs_f64()
        );
    } else {
        println!("Autzen read skipped: {autzen} is absent");
    }
}
