//! The two meshes: one primitive per atlas page, one vertex grid per chart (vertices on
//! chart borders are duplicated, each copy with its own chart's UV), triangles
//! counter-clockwise seen from above, cells split along the SW → NE diagonal.

use super::{Atlas, HeightGrid, PortModel};
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use image::RgbaImage;

pub(super) fn build(
    m: &PortModel,
    atlas: &Atlas,
    surface: &HeightGrid,
    clean: &HeightGrid,
    occ_images: Vec<RgbaImage>,
    clean_images: Vec<RgbaImage>,
) -> (Mesh, Mesh) {
    let cell = m.params.cell;
    let mut occ_prims = vec![];
    let mut clean_prims = vec![];
    for page in 0..atlas.pages.len() {
        let mut positions = vec![];
        let mut zs_clean = vec![];
        let mut uv = vec![];
        let mut indices = vec![];
        for c in atlas.charts.iter().filter(|c| c.page == page) {
            let [i0, j0, i1, j1] = c.cells;
            let base = positions.len() as u32;
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let (x, y) = (i as f64 * cell, j as f64 * cell);
                    positions.push([x as f32, y as f32, surface.post(i, j)]);
                    zs_clean.push(clean.post(i, j));
                    uv.push(atlas.uv(c, x, y));
                }
            }
            let row = (i1 - i0 + 1) as u32;
            for cj in 0..(j1 - j0) as u32 {
                for ci in 0..(i1 - i0) as u32 {
                    let v00 = base + cj * row + ci;
                    let (v10, v01) = (v00 + 1, v00 + row);
                    let v11 = v01 + 1;
                    indices.push([v00, v10, v11]);
                    indices.push([v00, v11, v01]);
                }
            }
        }
        let clean_positions = positions
            .iter()
            .zip(&zs_clean)
            .map(|(p, &z)| [p[0], p[1], z])
            .collect();
        let prim = Primitive {
            positions,
            normals: None,
            uv0: Some(uv),
            uv1: None,
            colors: None,
            indices,
            material: Some(page),
        };
        clean_prims.push(Primitive {
            positions: clean_positions,
            ..prim.clone()
        });
        occ_prims.push(prim);
    }
    let materials: Vec<Material> = (0..atlas.pages.len())
        .map(|page| Material {
            name: Some(format!("port-atlas-{page}")),
            base_color_factor: [1.0; 4],
            base_color_texture: Some(TextureRef {
                image: page,
                tex_coord: 0,
                wrap_s: Wrap::ClampToEdge,
                wrap_t: Wrap::ClampToEdge,
            }),
            double_sided: false,
        })
        .collect();
    let make = |prims: Vec<Primitive>, images: Vec<RgbaImage>, variant: &str| Mesh {
        origin: m.params.origin,
        primitives: prims,
        materials: materials.clone(),
        images: images
            .into_iter()
            .enumerate()
            .map(|(i, image)| Texture {
                name: Some(format!("port-{variant}-atlas-{i}")),
                image,
            })
            .collect(),
        extras: Some(serde_json::json!({
            "deocclude_port": {
                "variant": variant,
                "preset": m.params.preset.as_str(),
                "seed": m.params.seed,
                "cell": m.params.cell,
                "texel": m.params.texel,
            }
        })),
    };
    (
        make(occ_prims, occ_images, "occluded"),
        make(clean_prims, clean_images, "clean"),
    )
}
