//! Scene builders shared by the integration tests.
#![allow(dead_code)]

use deocclude::manifest::SourceInfo;
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use image::RgbaImage;

pub fn source(name: &str) -> SourceInfo {
    SourceInfo {
        path: name.into(),
        sha256: "0".repeat(64),
        format: "memory".into(),
        up_axis: "z".into(),
    }
}

/// Deterministic pseudo-random numbers in [0, 1).
pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

pub fn prim(positions: Vec<[f32; 3]>, indices: Vec<[u32; 3]>) -> Primitive {
    Primitive {
        positions,
        indices,
        ..Default::default()
    }
}

pub fn mesh(primitives: Vec<Primitive>) -> Mesh {
    Mesh {
        primitives,
        ..Default::default()
    }
}

/// A quad `[x0, x0+w] × [y0, y0+h]` at height `z`, UV `(0,0)` at its north-west corner
/// and `(uv_max, uv_max)` at the south-east, textured with `img`.
pub fn textured_quad(
    x0: f32,
    y0: f32,
    w: f32,
    h: f32,
    uv_max: f32,
    img: RgbaImage,
    wrap: Wrap,
) -> Mesh {
    let positions = vec![
        [x0, y0 + h, 1.0],
        [x0 + w, y0 + h, 1.0],
        [x0 + w, y0, 1.0],
        [x0, y0, 1.0],
    ];
    let uv = vec![[0.0, 0.0], [uv_max, 0.0], [uv_max, uv_max], [0.0, uv_max]];
    Mesh {
        primitives: vec![Primitive {
            positions,
            uv0: Some(uv),
            indices: vec![[0, 3, 2], [0, 2, 1]],
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: wrap,
                wrap_t: wrap,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: None,
            image: img,
        }],
        ..Default::default()
    }
}

/// PSNR (dB) between two equally long byte sequences.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}
