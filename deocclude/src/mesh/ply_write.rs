//! A small PLY writer (the inverse of [`super::ply_read`] for untextured meshes), for
//! tests, examples and users who want a colored mesh in the format COLMAP writes.
//!
//! All primitives go into one vertex and one face list (PLY has no materials without
//! conventions). Positions are written in world coordinates (`origin + position`) as
//! `double`, so a file in UTM keeps its centimetres and reading it back gives the same
//! f32 positions when the mesh's origin follows the reader's rule (bounding box minimum
//! floored). Normals are `float`; colors `uchar` red/green/blue/alpha, sRGB like COLMAP
//! (linear `COLOR_0` → sRGB, rounded), white for primitives without colors. Z is up.

use super::Mesh;

/// Body encoding of a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

fn linear_to_srgb8(l: f32) -> u8 {
    let l = l.clamp(0.0, 1.0) as f64;
    let s = if l <= 0.0031308 {
        l * 12.92
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Encodes `mesh` as PLY.
pub fn to_bytes(mesh: &Mesh, enc: PlyEncoding) -> Vec<u8> {
    let nv: usize = mesh.vertex_count();
    let nf: usize = mesh.triangle_count();
    let normals = mesh.primitives.iter().all(|p| p.normals.is_some());
    let colors = mesh.primitives.iter().any(|p| p.colors.is_some());
    let mut out = Vec::with_capacity(256 + nv * 40 + nf * 13);
    let format = match enc {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
        PlyEncoding::BinaryBigEndian => "binary_big_endian",
    };
    let mut header = format!(
        "ply\nformat {format} 1.0\ncomment written by deocclude\nelement vertex {nv}\n\
         property double x\nproperty double y\nproperty double z\n"
    );
    if normals {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if colors {
        header.push_str(
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n",
        );
    }
    header.push_str(&format!(
        "element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    ));
    out.extend_from_slice(header.as_bytes());
    let big = enc == PlyEncoding::BinaryBigEndian;
    macro_rules! put {
        ($v:expr) => {
            if big {
                out.extend_from_slice(&$v.to_be_bytes())
            } else {
                out.extend_from_slice(&$v.to_le_bytes())
            }
        };
    }
    for p in &mesh.primitives {
        for (i, v) in p.positions.iter().enumerate() {
            let w = [0, 1, 2].map(|k| mesh.origin[k] + v[k] as f64);
            let n = p.normals.as_ref().map(|ns| ns[i]);
            let c = p.colors.as_ref().map_or([255; 4], |cs| {
                let c = cs[i];
                [
                    linear_to_srgb8(c[0]),
                    linear_to_srgb8(c[1]),
                    linear_to_srgb8(c[2]),
                    (c[3].clamp(0.0, 1.0) * 255.0).round() as u8,
                ]
            });
            if enc == PlyEncoding::Ascii {
                let mut line = format!("{} {} {}", w[0], w[1], w[2]);
                if normals && let Some(n) = n {
                    line.push_str(&format!(" {} {} {}", n[0], n[1], n[2]));
                }
                if colors {
                    line.push_str(&format!(" {} {} {} {}", c[0], c[1], c[2], c[3]));
                }
                line.push('\n');
                out.extend_from_slice(line.as_bytes());
            } else {
                for x in w {
                    put!(x);
                }
                if normals && let Some(n) = n {
                    for x in n {
                        put!(x);
                    }
                }
                if colors {
                    out.extend_from_slice(&c);
                }
            }
        }
    }
    let mut base = 0u32;
    for p in &mesh.primitives {
        for t in &p.indices {
            let t = t.map(|i| i + base);
            if enc == PlyEncoding::Ascii {
                out.extend_from_slice(format!("3 {} {} {}\n", t[0], t[1], t[2]).as_bytes());
            } else {
                out.push(3);
                for i in t {
                    put!(i as i32);
                }
            }
        }
        base += p.positions.len() as u32;
    }
    out
}
