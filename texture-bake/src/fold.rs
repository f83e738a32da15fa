//! Folding `remesh` output back to one UV set.
//!
//! `remesh` (docs/remesh.md) moves the triangles that touch the mask into *atlas
//! primitives*: same vertices and original `TEXCOORD_0`, plus a `TEXCOORD_1` into an
//! inpainted orthophoto atlas, shown by an atlas material (`texCoord: 1`). It describes
//! them in the root extras under `deocclude_blend_mask` ([`deocclude::mesh::blend`]): `atlas_primitives`, `atlas_materials`,
//! and `pages[].atlas_image / blend_image`.
//!
//! How a primitive is recognised as an atlas primitive: it is listed in
//! `atlas_primitives`, or its material samples its base color texture through
//! `TEXCOORD_1` (so a file without the extras, or another tool's two-UV-set output, folds
//! too). Its original material is, in order: `source_materials[k]` of the extras when
//! `remesh` records it; else the only material that samples a texture through
//! `TEXCOORD_0`; else it is an error that says so. Folding gives each atlas primitive its
//! original material back and drops `TEXCOORD_1` everywhere, then drops the atlas
//! materials, the atlas and blend images and the extras entry. Primitives are not merged:
//! keeping them apart leaves every primitive's positions and indices as they were.

use deocclude::error::{Error, Result};
use deocclude::mesh::Mesh;
use deocclude::mesh::blend::{BlendMask, KEY as REMESH_KEY};
use std::collections::BTreeSet;

/// What [`fold`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Folded {
    /// Atlas primitives given back their original material.
    pub atlas_primitives: usize,
    pub materials_dropped: usize,
    pub images_dropped: usize,
    /// Primitives that had a `TEXCOORD_1` which was dropped.
    pub uv1_dropped: usize,
}

/// Folds `mesh` in place (see the module docs). A mesh without atlas primitives only
/// loses its `TEXCOORD_1`.
pub fn fold(mesh: &mut Mesh) -> Result<Folded> {
    let mut out = Folded::default();
    let desc = BlendMask::from_extras(mesh.extras.as_ref())?.unwrap_or_else(|| BlendMask {
        description: String::new(),
        ..Default::default()
    });
    let mut atlas_prims: BTreeSet<usize> = desc.atlas_primitives.iter().copied().collect();
    let mut atlas_mats: BTreeSet<usize> = desc.atlas_materials.iter().copied().collect();
    let mut atlas_images: BTreeSet<usize> = desc
        .pages
        .iter()
        .flat_map(|p| [p.atlas_image, p.blend_image])
        .flatten()
        .collect();
    for (mi, m) in mesh.materials.iter().enumerate() {
        if m.base_color_texture
            .as_ref()
            .is_some_and(|t| t.tex_coord == 1)
        {
            atlas_mats.insert(mi);
        }
    }
    for (pi, p) in mesh.primitives.iter().enumerate() {
        if p.material.is_some_and(|m| atlas_mats.contains(&m)) {
            atlas_prims.insert(pi);
        }
    }
    if let Some(&pi) = atlas_prims.iter().find(|&&pi| pi >= mesh.primitives.len()) {
        return Err(Error::invalid(format!(
            "root extras {REMESH_KEY}: atlas primitive {pi} does not exist"
        )));
    }
    for &mi in &atlas_mats {
        if let Some(t) = mesh
            .materials
            .get(mi)
            .and_then(|m| m.base_color_texture.as_ref())
        {
            atlas_images.insert(t.image);
        }
    }
    // The fallback original material: the only one showing a texture through TEXCOORD_0.
    let uv0_textured: Vec<usize> = mesh
        .materials
        .iter()
        .enumerate()
        .filter(|(mi, m)| {
            !atlas_mats.contains(mi)
                && m.base_color_texture
                    .as_ref()
                    .is_some_and(|t| t.tex_coord == 0)
        })
        .map(|(mi, _)| mi)
        .collect();
    for &pi in &atlas_prims {
        let source = desc.source_material(pi);
        let orig = match source {
            Some(m) if m < mesh.materials.len() && !atlas_mats.contains(&m) => m,
            Some(m) => {
                return Err(Error::invalid(format!(
                    "root extras {REMESH_KEY}: source material {m} of atlas primitive {pi} \
                     is missing or is an atlas material"
                )));
            }
            None if uv0_textured.len() == 1 => uv0_textured[0],
            None => {
                return Err(Error::invalid(format!(
                    "primitive {pi} shows a TEXCOORD_1 atlas, and its original material \
                     cannot be told: {} materials sample a texture through TEXCOORD_0 and \
                     the root extras {REMESH_KEY} has no source_materials",
                    uv0_textured.len()
                )));
            }
        };
        let p = &mut mesh.primitives[pi];
        // remesh fills a missing TEXCOORD_0 with the atlas UVs: those are no original UVs.
        if p.uv0.is_none() || (p.uv1.is_some() && p.uv0 == p.uv1) {
            return Err(Error::invalid(format!(
                "primitive {pi} (atlas) has no original TEXCOORD_0 to bake into"
            )));
        }
        p.material = Some(orig);
        out.atlas_primitives += 1;
    }
    for p in &mut mesh.primitives {
        if p.uv1.take().is_some() {
            out.uv1_dropped += 1;
        }
    }
    // Drop atlas materials and images that nothing uses any more, reindexing the rest.
    let used_mats: BTreeSet<usize> = mesh.primitives.iter().filter_map(|p| p.material).collect();
    let keep_mat: Vec<bool> = (0..mesh.materials.len())
        .map(|mi| !atlas_mats.contains(&mi) || used_mats.contains(&mi))
        .collect();
    let mut mat_map = vec![usize::MAX; mesh.materials.len()];
    let mut mats = vec![];
    for (mi, m) in std::mem::take(&mut mesh.materials).into_iter().enumerate() {
        if keep_mat[mi] {
            mat_map[mi] = mats.len();
            mats.push(m);
        } else {
            out.materials_dropped += 1;
        }
    }
    mesh.materials = mats;
    for p in &mut mesh.primitives {
        if let Some(m) = p.material {
            p.material = Some(mat_map[m]);
        }
    }
    let used_imgs: BTreeSet<usize> = mesh
        .materials
        .iter()
        .filter_map(|m| m.base_color_texture.as_ref().map(|t| t.image))
        .collect();
    let mut img_map = vec![usize::MAX; mesh.images.len()];
    let mut imgs = vec![];
    for (ii, im) in std::mem::take(&mut mesh.images).into_iter().enumerate() {
        if atlas_images.contains(&ii) && !used_imgs.contains(&ii) {
            out.images_dropped += 1;
        } else {
            img_map[ii] = imgs.len();
            imgs.push(im);
        }
    }
    mesh.images = imgs;
    for m in &mut mesh.materials {
        if let Some(t) = &mut m.base_color_texture {
            t.image = img_map[t.image];
        }
    }
    BlendMask::remove_from(&mut mesh.extras);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::mesh::{Material, Primitive, Texture, TextureRef, Wrap};
    use image::RgbaImage;

    fn tex(image: usize, tex_coord: u32) -> Option<TextureRef> {
        Some(TextureRef {
            image,
            tex_coord,
            wrap_s: Wrap::Repeat,
            wrap_t: Wrap::Repeat,
        })
    }

    fn prim(material: usize, uv1: bool) -> Primitive {
        Primitive {
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            uv0: Some(vec![[0.0; 2], [0.5, 0.0], [0.0, 0.5]]),
            uv1: uv1.then(|| vec![[0.1; 2], [0.2, 0.1], [0.1, 0.2]]),
            indices: vec![[0, 1, 2]],
            material: Some(material),
            ..Default::default()
        }
    }

    #[test]
    fn remesh_layout_folds_to_original_material() {
        let img = |n: &str| Texture {
            name: Some(n.into()),
            image: RgbaImage::new(2, 2),
        };
        let mut m = Mesh {
            primitives: vec![prim(0, false), prim(1, true)],
            materials: vec![
                Material {
                    base_color_texture: tex(0, 0),
                    ..Default::default()
                },
                Material {
                    base_color_texture: tex(1, 1),
                    ..Default::default()
                },
            ],
            images: vec![img("orig"), img("atlas"), img("blend")],
            extras: Some(serde_json::json!({
                "keep": 1,
                REMESH_KEY: {
                    "texcoord": 1,
                    "pages": [{"atlas_image": 1, "blend_image": 2}],
                    "atlas_materials": [1],
                    "atlas_primitives": [1],
                }
            })),
            ..Default::default()
        };
        let before: Vec<_> = m
            .primitives
            .iter()
            .map(|p| (p.positions.clone(), p.indices.clone()))
            .collect();
        let f = fold(&mut m).unwrap();
        assert_eq!(
            f,
            Folded {
                atlas_primitives: 1,
                materials_dropped: 1,
                images_dropped: 2,
                uv1_dropped: 1
            }
        );
        assert_eq!(m.materials.len(), 1);
        assert_eq!(m.images.len(), 1);
        assert!(
            m.primitives
                .iter()
                .all(|p| p.material == Some(0) && p.uv1.is_none())
        );
        assert_eq!(m.extras, Some(serde_json::json!({"keep": 1})));
        let after: Vec<_> = m
            .primitives
            .iter()
            .map(|p| (p.positions.clone(), p.indices.clone()))
            .collect();
        assert_eq!(before, after);
        m.validate(std::path::Path::new("x")).unwrap();
    }

    #[test]
    fn ambiguous_original_material_is_an_error() {
        let mut m = Mesh {
            primitives: vec![prim(0, false), prim(1, false), prim(2, true)],
            materials: vec![
                Material {
                    base_color_texture: tex(0, 0),
                    ..Default::default()
                },
                Material {
                    base_color_texture: tex(1, 0),
                    ..Default::default()
                },
                Material {
                    base_color_texture: tex(2, 1),
                    ..Default::default()
                },
            ],
            images: (0..3)
                .map(|_| Texture {
                    name: None,
                    image: RgbaImage::new(1, 1),
                })
                .collect(),
            ..Default::default()
        };
        let e = fold(&mut m.clone()).unwrap_err().to_string();
        assert!(e.contains("original material"), "{e}");
        m.extras = Some(serde_json::json!({REMESH_KEY: {
            "atlas_primitives": [2], "source_materials": [1]}}));
        fold(&mut m).unwrap();
        assert_eq!(m.primitives[2].material, Some(1));
        assert_eq!(m.materials.len(), 2);
    }
}
