//! Color: a checkerboard-textured quad against the analytic image (the checkerboard
//! box-filtered over each pixel's footprint, in linear light), at 1 texel per pixel and
//! at 2 texels per pixel (mip level 1), with repeat wrapping and a sub-pixel offset; and
//! vertex colors × baseColorFactor multiplied in linear light.

use crate::common;

use bev_render::texture::{DECODE, ENCODE};
use bev_render::{DrawOptions, Renderer};
use common::{mesh, prim, psnr, textured_quad};
use deocclude::grid::{Bounds, Grid};
use deocclude::mesh::{Material, Wrap};
use image::RgbaImage;

const A: [u8; 3] = [200, 40, 40];
const B: [u8; 3] = [30, 90, 220];

/// 256² texels, squares of 64 texels: period 128 texels, so UV 0..2 repeats seamlessly.
fn checker() -> RgbaImage {
    RgbaImage::from_fn(256, 256, |x, y| {
        let c = if ((x / 64) + (y / 64)) % 2 == 0 { A } else { B };
        image::Rgba([c[0], c[1], c[2], 255])
    })
}

/// Fraction of `[a, b]` where `floor(t / s)` is odd.
fn odd_fraction(a: f64, b: f64, s: f64) -> f64 {
    // ∫ of the indicator, via the antiderivative of a square wave of period 2s.
    let prim = |t: f64| {
        let k = (t / (2.0 * s)).floor();
        let r = t - k * 2.0 * s;
        k * s + (r - s).max(0.0)
    };
    (prim(b) - prim(a)) / (b - a)
}

/// Renders the quad `[qx, qx+side]²` (scene metres, gsd 1) with UV 0..uv_max and
/// compares the interior pixels with the exact box-filtered checkerboard.
fn checker_psnr(qx: f64, side: f64, uv_max: f32) -> f64 {
    let m = textured_quad(
        qx as f32,
        qx as f32,
        side as f32,
        side as f32,
        uv_max,
        checker(),
        Wrap::Repeat,
    );
    let size = (side + 2.0 * qx).ceil() as u32;
    let b = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: size as f64,
        max_y: size as f64,
    };
    let g = Grid::covering(&b, 1.0, size, 0.0).unwrap();
    let r = Renderer::new(&m).unwrap();
    let out = r.render_patch(&g, 0, 0, &r.all_triangles(), DrawOptions::default());
    // One checker square on the ground, metres.
    let sq = 64.0 / 256.0 / uv_max as f64 * side;
    let dec = &*DECODE;
    let (la, lb) = (A.map(|c| dec[c as usize]), B.map(|c| dec[c as usize]));
    let (mut got, mut want) = (vec![], vec![]);
    for r_ in 0..size {
        for c in 0..size {
            let (x0, x1) = (c as f64, c as f64 + 1.0);
            // World y grows north; quad's north edge (v = 0) is at qx + side.
            let (y0, y1) = (size as f64 - r_ as f64 - 1.0, size as f64 - r_ as f64);
            if x0 < qx || x1 > qx + side || y0 < qx || y1 > qx + side {
                continue;
            }
            // Texture coordinates grow east (u) and south (v) from the quad's NW corner.
            let fu = odd_fraction(x0 - qx, x1 - qx, sq);
            let fv = odd_fraction(qx + side - y1, qx + side - y0, sq);
            let fb = fu * (1.0 - fv) + (1.0 - fu) * fv;
            for k in 0..3 {
                let l = la[k] as f64 * (1.0 - fb) + lb[k] as f64 * fb;
                want.push(ENCODE.encode(l as f32));
                got.push(out.color.get_pixel(c, r_).0[k]);
            }
        }
    }
    assert!(got.len() > 3 * 100 * 100);
    psnr(&got, &want)
}

#[test]
fn checkerboard_one_texel_per_pixel_with_subpixel_offset() {
    let p = checker_psnr(3.37, 256.0, 1.0);
    eprintln!("1 texel/px: PSNR {p:.1} dB");
    assert!(p >= 35.0, "PSNR {p:.1} dB");
}

#[test]
fn checkerboard_two_texels_per_pixel_uses_the_mip_level() {
    // UV 0..2 over 256 px: 512 texels → 2 texels per pixel, repeat wrapping.
    let p = checker_psnr(5.61, 256.0, 2.0);
    eprintln!("2 texels/px: PSNR {p:.1} dB");
    assert!(p >= 35.0, "PSNR {p:.1} dB");
}

#[test]
fn checkerboard_minified_off_the_level_grid_stays_close() {
    // 3 texels per pixel: trilinear between levels 1 and 2 only approximates a box filter.
    let p = checker_psnr(4.2, 256.0, 3.0);
    eprintln!("3 texels/px: PSNR {p:.1} dB");
    assert!(p >= 25.0, "PSNR {p:.1} dB");
}

#[test]
fn vertex_colors_times_factor_in_linear_light() {
    let mut p = prim(
        vec![
            [0.0, 8.0, 0.0],
            [8.0, 8.0, 0.0],
            [8.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    p.colors = Some(vec![[0.5, 0.25, 1.0, 1.0]; 4]);
    p.material = Some(0);
    let mut m = mesh(vec![p]);
    m.materials.push(Material {
        base_color_factor: [0.5, 1.0, 0.2, 1.0],
        ..Default::default()
    });
    let g = Grid::covering(
        &Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 8.0,
            max_y: 8.0,
        },
        1.0,
        8,
        0.0,
    )
    .unwrap();
    let r = Renderer::new(&m).unwrap();
    let out = r.render_patch(&g, 0, 0, &r.all_triangles(), DrawOptions::default());
    let want = [0.25f32, 0.25, 0.2].map(|l| ENCODE.encode(l));
    // Linear 0.25 is sRGB 137, not 64: the product is taken in linear light.
    assert_eq!(want, [137, 137, 124]);
    assert!(out.color.pixels().all(|p| p.0 == want));
}

#[test]
fn texture_passes_through_unchanged_at_texel_centres() {
    // 1 texel per pixel aligned with the pixel grid: every pixel is its texel, exactly.
    let img = RgbaImage::from_fn(32, 32, |x, y| {
        image::Rgba([(x * 8) as u8, (y * 8) as u8, ((x ^ y) * 8) as u8, 255])
    });
    let m = textured_quad(0.0, 0.0, 32.0, 32.0, 1.0, img.clone(), Wrap::ClampToEdge);
    let g = Grid::covering(
        &Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 32.0,
            max_y: 32.0,
        },
        1.0,
        32,
        0.0,
    )
    .unwrap();
    let r = Renderer::new(&m).unwrap();
    let out = r.render_patch(&g, 0, 0, &r.all_triangles(), DrawOptions::default());
    for (x, y, p) in out.color.enumerate_pixels() {
        let t = img.get_pixel(x, y).0;
        assert_eq!(p.0, [t[0], t[1], t[2]], "pixel {x},{y}");
    }
}
