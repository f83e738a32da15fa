//! PLY read speed: a generated 2 M-triangle vertex-colored grid (what COLMAP's meshers
//! write) in binary little endian, binary big endian and ASCII.
//! `cargo bench -p deocclude --bench ply_io`.

use deocclude::mesh::ply_write::{self, PlyEncoding};
use deocclude::mesh::{self, Mesh, MeshLimits, Primitive};
use std::time::Instant;

fn grid(n: u32) -> Mesh {
    let mut p = Primitive::default();
    let mut colors = Vec::with_capacity(((n + 1) * (n + 1)) as usize);
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (i as f32 * 0.25, j as f32 * 0.25);
            p.positions.push([x, y, (x * 0.1).sin() + (y * 0.07).cos()]);
            colors.push([(i % 256) as f32 / 255.0, (j % 256) as f32 / 255.0, 0.5, 1.0]);
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            p.indices.push([a, a + 1, a + n + 2]);
            p.indices.push([a, a + n + 2, a + n + 1]);
        }
    }
    p.colors = Some(colors);
    Mesh {
        origin: [512345.0, 5234567.0, 0.0],
        primitives: vec![p],
        ..Default::default()
    }
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = grid(1000);
    let tris = m.triangle_count() as f64;
    for enc in [
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
        PlyEncoding::Ascii,
    ] {
        let path = dir.path().join("grid.ply");
        let bytes = ply_write::to_bytes(&m, enc);
        std::fs::write(&path, &bytes).expect("write");
        let t = Instant::now();
        let back = mesh::load(&path, None, &MeshLimits::default()).expect("read");
        let r = t.elapsed().as_secs_f64();
        assert_eq!(back.triangle_count(), m.triangle_count());
        println!(
            "PLY read {enc:?}: {:.2} M triangles, {:.1} MB in {r:.3} s ({:.1} M tri/s)",
            tris / 1e6,
            bytes.len() as f64 / 1e6,
            tris / r / 1e6
        );
    }
}
