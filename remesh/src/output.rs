//! Assembling the output mesh: the triangles that touch the mask move into new
//! primitives whose material shows the inpainted orthophoto atlas through `TEXCOORD_1`,
//! the others stay in their primitive with their material, and the blend mask is stored
//! as a texture described in the root `extras` (see `docs/remesh.md`).
//!
//! Primitives colored by `COLOR_0` without a base color texture (PLY meshes from COLMAP
//! and OpenMVS, OBJ with vertex colors) get no atlas: the paper's color write-back is
//! texture-based, and its equivalent for a colored mesh is the vertex color. Every vertex
//! inside the mask takes the inpainted color at its (new) position, sRGB → linear, alpha
//! kept; every other vertex keeps its color bit for bit, and the triangles stay in their
//! primitive with their material.

use crate::atlas::{self, Atlas};
use crate::geometry::GeometryOutput;
use crate::inputs::Sampler;
use deocclude::labels::UnionFind;
use deocclude::mesh::blend::{self, BlendMask};
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use rayon::prelude::*;
use serde::Serialize;

#[derive(Debug, Clone, Copy)]
pub struct AtlasParams {
    /// Largest page side in texels (GPU texture limit; 8192 is safe on WebGL 2).
    pub max_side: u32,
    /// Texels of context around every crop (bilinear filtering and mipmaps read them).
    pub margin: u32,
}

impl Default for AtlasParams {
    fn default() -> Self {
        AtlasParams {
            max_side: 8192,
            margin: 4,
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct OutputStats {
    /// Triangles moved into atlas primitives.
    pub atlas_triangles: usize,
    pub atlas_crops: usize,
    /// `[width, height]` of every atlas page.
    pub atlas_pages: Vec<[u32; 2]>,
    pub atlas_texels: u64,
    /// Crops sampled coarser than one texel per BEV pixel.
    pub atlas_coarse_crops: usize,
    pub vertices_out: usize,
    pub triangles_out: usize,
    /// Primitives colored by `COLOR_0` without a texture (kept out of the atlas).
    pub vertex_color_primitives: usize,
    /// Their vertices inside the mask that took the inpainted color.
    pub vertices_recolored: usize,
}

/// Is `prim` colored by `COLOR_0` alone (no base color texture)?
pub fn vertex_colored(mesh: &Mesh, prim: &Primitive) -> bool {
    prim.colors.is_some()
        && prim
            .material
            .and_then(|m| mesh.materials.get(m))
            .is_none_or(|m| m.base_color_texture.is_none())
}

/// sRGB byte value (as f32, 0-255) → linear.
fn srgb_to_linear(c: f32) -> f32 {
    let c = (c / 255.0).clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// `COLOR_0` of a vertex-colored primitive with the inpainted color on the vertices
/// inside the mask; returns the colors and how many changed.
fn recolor(
    prim: &Primitive,
    g: &GeometryOutput,
    pi: usize,
    s: &Sampler<'_>,
) -> deocclude::Result<(Vec<[f32; 4]>, usize)> {
    let cs = prim.colors.as_ref().expect("vertex-colored primitive");
    s.ensure_rgb_points(
        (0..cs.len())
            .filter(|&v| g.in_mask[pi][v])
            .map(|v| (g.positions[pi][v][0] as f64, g.positions[pi][v][1] as f64)),
    )?;
    let out: Vec<([f32; 4], bool)> = cs
        .par_iter()
        .enumerate()
        .map(|(v, &c)| {
            if !g.in_mask[pi][v] {
                return (c, false);
            }
            let p = g.positions[pi][v];
            match s.rgb(p[0] as f64, p[1] as f64) {
                Some(rgb) => (
                    [
                        srgb_to_linear(rgb[0]),
                        srgb_to_linear(rgb[1]),
                        srgb_to_linear(rgb[2]),
                        c[3],
                    ],
                    true,
                ),
                None => (c, false),
            }
        })
        .collect();
    let n = out.iter().filter(|x| x.1).count();
    Ok((out.into_iter().map(|x| x.0).collect(), n))
}

/// Does the triangle (lattice coordinates, edges on integers) cover the centre of a
/// masked pixel? Blocks of the mask store without a masked pixel are skipped whole, so
/// the (many) triangles far from any mask cost no pixel lookups.
fn covers_mask(s: &Sampler<'_>, t: [(f64, f64); 3]) -> bool {
    let blocks = s.mask.blocks();
    const B: i64 = deocclude::store::BLOCK as i64;
    let umin = t.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let umax = t.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let vmin = t.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let vmax = t.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    // Pixels whose centre (c + 0.5) lies in the box.
    let c0 = ((umin - 0.5).ceil() as i64).max(0);
    let c1 = ((umax - 0.5).floor() as i64).min(blocks.width - 1);
    let r0 = ((vmin - 0.5).ceil() as i64).max(0);
    let r1 = ((vmax - 0.5).floor() as i64).min(blocks.height - 1);
    if c0 > c1 || r0 > r1 {
        return false;
    }
    let area = (t[1].0 - t[0].0) * (t[2].1 - t[0].1) - (t[1].1 - t[0].1) * (t[2].0 - t[0].0);
    if area == 0.0 {
        return false;
    }
    let sgn = area.signum();
    let inside = |x: f64, y: f64| {
        (0..3).all(|k| {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            sgn * ((b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0)) >= 0.0
        })
    };
    for br in r0 / B..=r1 / B {
        for bc in c0 / B..=c1 / B {
            if !s.mask.block_masked((br * blocks.cols as i64 + bc) as usize) {
                continue;
            }
            for gr in (br * B).max(r0)..=((br + 1) * B - 1).min(r1) {
                for gc in (bc * B).max(c0)..=((bc + 1) * B - 1).min(c1) {
                    if inside(gc as f64 + 0.5, gr as f64 + 0.5) && s.mask_px(gc, gr) {
                        return true;
                    }
                }
            }
        }
    }
    false
}

/// Which alive triangles touch the mask: a corner inside it, or a masked pixel centre
/// under the triangle (what a BEV render of it would show).
pub fn touching(mesh: &Mesh, g: &GeometryOutput, s: &Sampler<'_>) -> Vec<Vec<bool>> {
    mesh.primitives
        .iter()
        .enumerate()
        .map(|(pi, prim)| {
            prim.indices
                .par_iter()
                .enumerate()
                .map(|(t, tri)| {
                    if !g.alive[pi][t] {
                        return false;
                    }
                    // A region colours only the triangles its core owns.
                    if !s.owns(tri.map(|v| g.positions[pi][v as usize]), 0.0) {
                        return false;
                    }
                    if tri.iter().any(|&v| g.in_mask[pi][v as usize]) {
                        return true;
                    }
                    let c = tri.map(|v| {
                        let p = g.positions[pi][v as usize];
                        s.to_lattice(p[0] as f64, p[1] as f64)
                    });
                    covers_mask(s, c)
                })
                .collect()
        })
        .collect()
}

/// Builds the output mesh.
pub fn assemble(
    mesh: &Mesh,
    g: &GeometryOutput,
    s: &Sampler<'_>,
    params: &AtlasParams,
) -> deocclude::Result<(Mesh, OutputStats)> {
    assemble_with_images(mesh, mesh.images.clone(), g, s, params)
}

/// [`assemble`] with the input's images given (moved) instead of copied from `mesh`, whose
/// own `images` are not read: the output keeps them in front of the atlas pages.
pub fn assemble_with_images(
    mesh: &Mesh,
    images: Vec<Texture>,
    g: &GeometryOutput,
    s: &Sampler<'_>,
    params: &AtlasParams,
) -> deocclude::Result<(Mesh, OutputStats)> {
    let mut touch = touching(mesh, g, s);
    let mut stats = OutputStats::default();
    // Vertex-colored primitives: no atlas, the inpainted color goes into COLOR_0.
    let mut colors: Vec<Option<Vec<[f32; 4]>>> = vec![None; mesh.primitives.len()];
    for (pi, prim) in mesh.primitives.iter().enumerate() {
        if vertex_colored(mesh, prim) {
            let (c, n) = recolor(prim, g, pi, s)?;
            colors[pi] = Some(c);
            stats.vertex_color_primitives += 1;
            stats.vertices_recolored += n;
            touch[pi].iter_mut().for_each(|t| *t = false);
        }
    }

    // Groups of atlas triangles connected through final points.
    let npoints = g
        .point
        .iter()
        .flatten()
        .copied()
        .max()
        .map_or(0, |m| m as usize + 1);
    let mut uf = UnionFind::new(npoints);
    let mut atlas_tris: Vec<(usize, usize)> = vec![];
    for (pi, prim) in mesh.primitives.iter().enumerate() {
        for (t, tri) in prim.indices.iter().enumerate() {
            if !touch[pi][t] {
                continue;
            }
            atlas_tris.push((pi, t));
            let p = tri.map(|v| g.point[pi][v as usize]);
            uf.union(p[0], p[1]);
            uf.union(p[0], p[2]);
        }
    }
    stats.atlas_triangles = atlas_tris.len();
    let lat = |pi: usize, v: u32| {
        let p = g.positions[pi][v as usize];
        s.to_lattice(p[0] as f64, p[1] as f64)
    };
    let tri_box = |pi: usize, t: usize| {
        let tri = mesh.primitives[pi].indices[t];
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for &v in &tri {
            let (u, w) = lat(pi, v);
            b = [b[0].min(u), b[1].min(w), b[2].max(u), b[3].max(w)];
        }
        b
    };
    let union_box = |a: [f64; 4], b: [f64; 4]| {
        [
            a[0].min(b[0]),
            a[1].min(b[1]),
            a[2].max(b[2]),
            a[3].max(b[3]),
        ]
    };
    // Group → (bbox, triangles).
    let mut groups: crate::fxhash::FxHashMap<u32, ([f64; 4], Vec<usize>)> =
        crate::fxhash::map_with_capacity(64);
    for (k, &(pi, t)) in atlas_tris.iter().enumerate() {
        let v = mesh.primitives[pi].indices[t][0];
        let root = uf.find(g.point[pi][v as usize]);
        let b = tri_box(pi, t);
        let e = groups.entry(root).or_insert((
            [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ],
            vec![],
        ));
        e.0 = union_box(e.0, b);
        e.1.push(k);
    }
    let mut groups: Vec<([f64; 4], Vec<usize>)> = groups.into_values().collect();
    groups.sort_by_key(|g| g.1[0]);
    // Cut groups wider than a page into chunks by triangle centroid.
    let fit = params.max_side.saturating_sub(2 * params.margin).max(1) as f64;
    let chunk = (params.max_side / 2).max(1) as f64;
    let mut crops = vec![];
    let mut crop_of = vec![0usize; atlas_tris.len()];
    for (b, tris) in groups {
        if b[2] - b[0] <= fit && b[3] - b[1] <= fit {
            for &k in &tris {
                crop_of[k] = crops.len();
            }
            crops.push(atlas::crop_for(b, params.margin, params.max_side));
            continue;
        }
        let mut chunks: std::collections::BTreeMap<(i64, i64), ([f64; 4], Vec<usize>)> =
            Default::default();
        for &k in &tris {
            let (pi, t) = atlas_tris[k];
            let tb = tri_box(pi, t);
            let key = (
                (((tb[0] + tb[2]) * 0.5 - b[0]) / chunk).floor() as i64,
                (((tb[1] + tb[3]) * 0.5 - b[1]) / chunk).floor() as i64,
            );
            let e = chunks.entry(key).or_insert((
                [
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ],
                vec![],
            ));
            e.0 = union_box(e.0, tb);
            e.1.push(k);
        }
        for (_, (cb, ks)) in chunks {
            for &k in &ks {
                crop_of[k] = crops.len();
            }
            crops.push(atlas::crop_for(cb, params.margin, params.max_side));
        }
    }
    let atlas: Atlas = atlas::pack(crops, params.max_side);
    stats.atlas_crops = atlas.crops.len();
    stats.atlas_coarse_crops = atlas.crops.iter().filter(|c| c.scale > 1).count();
    stats.atlas_pages = atlas.pages.iter().map(|p| [p.width, p.height]).collect();
    stats.atlas_texels = atlas
        .pages
        .iter()
        .map(|p| p.width as u64 * p.height as u64)
        .sum();
    let rendered = if atlas.crops.is_empty() {
        vec![]
    } else {
        s.ensure_rgb_rects(atlas.crops.iter().map(atlas::sampled_rect))?;
        atlas::render(&atlas, s)
    };

    // Output: the untouched part of each primitive, then atlas primitives.
    let mut out = Mesh {
        origin: mesh.origin,
        primitives: vec![],
        materials: mesh.materials.clone(),
        images,
        extras: mesh.extras.clone(),
    };
    // An input that is itself a remesh output carries a description of *its* atlas, whose
    // indices mean nothing here: only the one written below may stand.
    BlendMask::remove_from(&mut out.extras);
    for (pi, prim) in mesh.primitives.iter().enumerate() {
        let tris: Vec<u32> = (0..prim.indices.len())
            .filter(|&t| g.alive[pi][t] && !touch[pi][t])
            .map(|t| t as u32)
            .collect();
        if !tris.is_empty() {
            let cs = colors[pi].as_deref().or(prim.colors.as_deref());
            out.primitives
                .push(subset(prim, cs, g, pi, &tris, None, &atlas, s));
        }
    }
    let mut page_images = vec![];
    for (page, (color, blend)) in rendered.into_iter().enumerate() {
        let ci = out.images.len();
        out.images.push(Texture {
            name: Some(format!("deocclude-atlas-{page}")),
            image: color,
        });
        let bi = out.images.len();
        out.images.push(Texture {
            name: Some(format!("deocclude-blend-{page}")),
            image: blend,
        });
        page_images.push((ci, bi));
    }
    let mut atlas_materials: Vec<((usize, bool), usize)> = vec![];
    let mut atlas_prims = vec![];
    // The original material of each atlas primitive, so texture-bake can fold it back.
    let mut source_materials: Vec<Option<usize>> = vec![];
    // Atlas triangles grouped by (primitive, page), in a fixed order.
    let mut by_key: std::collections::BTreeMap<(usize, usize), Vec<(usize, usize)>> =
        Default::default();
    for (k, &(pi, t)) in atlas_tris.iter().enumerate() {
        by_key
            .entry((pi, atlas.crops[crop_of[k]].page))
            .or_default()
            .push((t, k));
    }
    for ((pi, page), list) in by_key {
        let prim = &mesh.primitives[pi];
        let double_sided = prim
            .material
            .and_then(|m| mesh.materials.get(m))
            .is_some_and(|m| m.double_sided);
        let mat = match atlas_materials
            .iter()
            .find(|(k, _)| *k == (page, double_sided))
        {
            Some(&(_, m)) => m,
            None => {
                let m = out.materials.len();
                out.materials.push(Material {
                    name: Some(format!("deocclude-atlas-{page}")),
                    base_color_factor: [1.0; 4],
                    base_color_texture: Some(TextureRef {
                        image: page_images[page].0,
                        tex_coord: 1,
                        wrap_s: Wrap::ClampToEdge,
                        wrap_t: Wrap::ClampToEdge,
                    }),
                    double_sided,
                });
                atlas_materials.push(((page, double_sided), m));
                m
            }
        };
        let tris: Vec<u32> = list.iter().map(|&(t, _)| t as u32).collect();
        let crop_list: Vec<usize> = list.iter().map(|&(_, k)| crop_of[k]).collect();
        let mut p = subset(
            prim,
            prim.colors.as_deref(),
            g,
            pi,
            &tris,
            Some(&crop_list),
            &atlas,
            s,
        );
        p.material = Some(mat);
        source_materials.push(prim.material);
        atlas_prims.push(out.primitives.len());
        out.primitives.push(p);
    }
    stats.vertices_out = out.vertex_count();
    stats.triangles_out = out.triangle_count();

    if !atlas.crops.is_empty() {
        let desc = BlendMask {
            pages: page_images
                .iter()
                .enumerate()
                .map(|(i, &(c, b))| blend::Page {
                    atlas_image: Some(c),
                    blend_image: Some(b),
                    width: atlas.pages[i].width,
                    height: atlas.pages[i].height,
                })
                .collect(),
            atlas_materials: atlas_materials.iter().map(|&(_, m)| m).collect(),
            atlas_primitives: atlas_prims,
            source_materials,
            ..Default::default()
        };
        desc.insert_into(&mut out.extras);
    }
    Ok((out, stats))
}

/// A primitive made of triangles `tris` of `prim` (indices into `prim.indices`), with the
/// used vertices in their original order. Unchanged vertices are copied bit for bit;
/// changed vertices with identical attributes (merged points) become one. With `crops`
/// (one per triangle), `TEXCOORD_1` points into the atlas, vertices are split per crop and
/// `COLOR_0` is dropped (glTF would multiply the atlas by it); without, `colors` (the
/// primitive's, or its recolored `COLOR_0`) is used.
#[allow(clippy::too_many_arguments)]
fn subset(
    prim: &Primitive,
    colors: Option<&[[f32; 4]]>,
    g: &GeometryOutput,
    pi: usize,
    tris: &[u32],
    crops: Option<&[usize]>,
    atlas: &Atlas,
    s: &Sampler<'_>,
) -> Primitive {
    let mut dedup: crate::fxhash::FxHashMap<Vec<u32>, u32> = crate::fxhash::map_with_capacity(64);
    let mut order: Vec<(u32, u32)> = vec![];
    // The new index of the use (v, c), in first-use order.
    let mut new_index = |v: u32, c: u32, order: &mut Vec<(u32, u32)>| -> u32 {
        if g.changed[pi][v as usize] {
            let key = attr_key(prim, colors, g, pi, v, c);
            *dedup.entry(key).or_insert_with(|| {
                order.push((v, c));
                order.len() as u32 - 1
            })
        } else {
            order.push((v, c));
            order.len() as u32 - 1
        }
    };
    // First-use order of vertices follows the original vertex order: visit the (vertex,
    // crop) uses sorted.
    let indices: Vec<[u32; 3]> = match crops {
        None => {
            // One crop (none): a slot per vertex of the primitive instead of a map of the
            // uses, in ascending vertex order, which is the sorted order of the uses.
            const UNUSED: u32 = u32::MAX;
            const USED: u32 = u32::MAX - 1;
            let mut slot = vec![UNUSED; prim.positions.len()];
            for &t in tris {
                for &v in &prim.indices[t as usize] {
                    slot[v as usize] = USED;
                }
            }
            for (v, sl) in slot.iter_mut().enumerate() {
                if *sl == USED {
                    *sl = new_index(v as u32, u32::MAX, &mut order);
                }
            }
            tris.iter()
                .map(|&t| prim.indices[t as usize].map(|v| slot[v as usize]))
                .collect()
        }
        Some(cs) => {
            // (vertex, crop) → new index.
            let mut slot: crate::fxhash::FxHashMap<(u32, u32), u32> =
                crate::fxhash::map_with_capacity(tris.len() * 2);
            let mut uses: Vec<(u32, u32)> = tris
                .iter()
                .zip(cs)
                .flat_map(|(&t, &c)| prim.indices[t as usize].iter().map(move |&v| (v, c as u32)))
                .collect();
            uses.sort_unstable();
            uses.dedup();
            for &(v, c) in &uses {
                let i = new_index(v, c, &mut order);
                slot.insert((v, c), i);
            }
            drop(uses);
            tris.iter()
                .zip(cs)
                .map(|(&t, &c)| prim.indices[t as usize].map(|v| slot[&(v, c as u32)]))
                .collect()
        }
    };
    let positions = order
        .iter()
        .map(|&(v, _)| g.positions[pi][v as usize])
        .collect();
    let normals = g.normals[pi]
        .as_ref()
        .map(|ns| order.iter().map(|&(v, _)| ns[v as usize]).collect());
    let uv1_atlas: Option<Vec<[f32; 2]>> = crops.map(|_| {
        order
            .iter()
            .map(|&(v, c)| {
                let p = g.positions[pi][v as usize];
                let (u, w) = s.to_lattice(p[0] as f64, p[1] as f64);
                atlas.uv(c as usize, u, w)
            })
            .collect()
    });
    let uv0 = prim
        .uv0
        .as_ref()
        .map(|uv| order.iter().map(|&(v, _)| uv[v as usize]).collect());
    match uv1_atlas {
        Some(uv1) => Primitive {
            positions,
            normals,
            uv0: Some(uv0.unwrap_or_else(|| uv1.clone())),
            uv1: Some(uv1),
            colors: None,
            indices,
            material: prim.material,
        },
        None => Primitive {
            positions,
            normals,
            uv0,
            uv1: prim
                .uv1
                .as_ref()
                .map(|uv| order.iter().map(|&(v, _)| uv[v as usize]).collect()),
            colors: colors.map(|cs| order.iter().map(|&(v, _)| cs[v as usize]).collect()),
            indices,
            material: prim.material,
        },
    }
}

/// Every attribute's bits, for merging changed vertices that became identical.
fn attr_key(
    prim: &Primitive,
    colors: Option<&[[f32; 4]]>,
    g: &GeometryOutput,
    pi: usize,
    v: u32,
    c: u32,
) -> Vec<u32> {
    let i = v as usize;
    let mut k = Vec::with_capacity(16);
    k.push(c);
    k.extend(crate::topology::pos_key(g.positions[pi][i]));
    if let Some(ns) = &g.normals[pi] {
        k.extend(ns[i].map(f32::to_bits));
    }
    if let Some(uv) = &prim.uv0 {
        k.extend(uv[i].map(f32::to_bits));
    }
    if let Some(uv) = &prim.uv1 {
        k.extend(uv[i].map(f32::to_bits));
    }
    if let Some(cs) = colors {
        k.extend(cs[i].map(f32::to_bits));
    }
    k
}
