//! Assembling a sharded run's regions into one mesh (issue 17, `docs/scale.md`).
//!
//! Each region's `remesh` and `texture-bake` change only what its core owns (a triangle
//! whose BEV centroid lies in the core, [`Bounds::owns`]) and leave the rest of the input
//! mesh as it was, so the regions' outputs are copies of the input mesh, each exact in its
//! own core. The assembled mesh takes every triangle from the region whose core owns its
//! centroid: the cores tile the map's lattice, so each triangle comes from exactly one
//! region. Vertices are welded by their attribute bits, so a vertex that two regions share
//! on a core edge is one vertex again.
//!
//! Textures: a texel that a region's output changed (it differs from the input mesh's
//! texture) is taken from that region. A texel two regions changed to different colours
//! is a **seam texel** (a texture chart on both sides of a core edge, or a gutter): the
//! first region's colour is kept and it is counted.

use crate::error::{Error, Result};
use crate::grid::Bounds;
use crate::mesh::{Mesh, Primitive};
use serde::Serialize;
use std::collections::HashMap;

/// What [`Assembler`] did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Stats {
    /// Triangles taken from each region, in the order the regions were added.
    pub triangles_per_region: Vec<usize>,
    /// Triangles whose centroid lies in no core (outside the map's lattice), taken from the
    /// region whose core is nearest.
    pub triangles_unowned: usize,
    pub triangles: usize,
    pub vertices: usize,
    /// Texels that differ from the input's, and of those the ones two regions changed to
    /// different colours.
    pub texels_changed: usize,
    pub seam_texels: usize,
}

/// A vertex's attributes as bits (position, normal, two UV sets, colour; absent ones 0).
type VertexKey = [u32; 14];

#[derive(Default)]
struct Builder {
    prim: Primitive,
    index: HashMap<VertexKey, u32>,
}

/// Which attributes a primitive carries: triangles go into one output primitive per
/// material and layout.
type PrimKey = (Option<usize>, bool, bool, bool, bool);

fn prim_key(p: &Primitive) -> PrimKey {
    (
        p.material,
        p.normals.is_some(),
        p.uv0.is_some(),
        p.uv1.is_some(),
        p.colors.is_some(),
    )
}

/// Builds one mesh from regions added one at a time, so only one region's mesh is held
/// besides the input and the output.
pub struct Assembler {
    out: Mesh,
    /// The input's textures, to tell which texels a region changed.
    base_images: Vec<image::RgbaImage>,
    cores: Vec<Bounds>,
    /// World position of the scene frame the cores are given in.
    scene_origin: [f64; 3],
    prims: Vec<Builder>,
    by_key: HashMap<PrimKey, usize>,
    stats: Stats,
}

impl Assembler {
    /// `base` is the input mesh (its materials, textures and origin); `cores` the regions'
    /// cores in the scene frame whose world origin is `scene_origin`, in the order the
    /// regions will be added. Fails when two cores overlap.
    pub fn new(base: Mesh, cores: Vec<Bounds>, scene_origin: [f64; 3]) -> Result<Self> {
        if cores.is_empty() {
            return Err(Error::invalid("no regions to assemble"));
        }
        for (i, a) in cores.iter().enumerate() {
            for (j, b) in cores.iter().enumerate().skip(i + 1) {
                let w = a.max_x.min(b.max_x) - a.min_x.max(b.min_x);
                let h = a.max_y.min(b.max_y) - a.min_y.max(b.min_y);
                if w > 0.0 && h > 0.0 {
                    return Err(Error::invalid(format!(
                        "the cores of regions {i} and {j} overlap ({} and {}): not one plan's \
                         regions",
                        a.to_arg(),
                        b.to_arg()
                    )));
                }
            }
        }
        let base_images = base.images.iter().map(|t| t.image.clone()).collect();
        let out = Mesh {
            primitives: vec![],
            ..base
        };
        Ok(Assembler {
            out,
            base_images,
            stats: Stats {
                triangles_per_region: vec![0; cores.len()],
                ..Default::default()
            },
            cores,
            scene_origin,
            prims: vec![],
            by_key: HashMap::new(),
        })
    }

    /// The region whose core owns scene-frame `(x, y)`; else the one with the nearest core.
    fn owner(&self, x: f64, y: f64) -> (usize, bool) {
        if let Some(i) = self.cores.iter().position(|c| c.owns(x, y)) {
            return (i, true);
        }
        let d = |c: &Bounds| {
            let dx = (c.min_x - x).max(x - c.max_x).max(0.0);
            let dy = (c.min_y - y).max(y - c.max_y).max(0.0);
            dx * dx + dy * dy
        };
        let i = (0..self.cores.len())
            .min_by(|&a, &b| d(&self.cores[a]).total_cmp(&d(&self.cores[b])))
            .expect("at least one core");
        (i, false)
    }

    /// Adds region `i`'s output mesh (the same input mesh, changed in that region's core).
    pub fn add(&mut self, i: usize, part: &Mesh) -> Result<()> {
        if i >= self.cores.len() {
            return Err(Error::invalid(format!("region {i} has no core")));
        }
        if part.origin != self.out.origin
            || part.materials.len() != self.out.materials.len()
            || part.images.len() != self.base_images.len()
            || part
                .images
                .iter()
                .zip(&self.base_images)
                .any(|(a, b)| a.image.dimensions() != b.dimensions())
        {
            return Err(Error::invalid(format!(
                "region {i}: its mesh is not the input mesh's (origin, {} materials and {} \
                 textures of the same sizes expected): is it texture-bake output of this mesh?",
                self.out.materials.len(),
                self.base_images.len()
            )));
        }
        let off = [
            part.origin[0] - self.scene_origin[0],
            part.origin[1] - self.scene_origin[1],
        ];
        for p in &part.primitives {
            let key = prim_key(p);
            let bi = *self.by_key.entry(key).or_insert_with(|| {
                self.prims.push(Builder {
                    prim: Primitive {
                        material: p.material,
                        normals: p.normals.as_ref().map(|_| vec![]),
                        uv0: p.uv0.as_ref().map(|_| vec![]),
                        uv1: p.uv1.as_ref().map(|_| vec![]),
                        colors: p.colors.as_ref().map(|_| vec![]),
                        ..Default::default()
                    },
                    index: HashMap::new(),
                });
                self.prims.len() - 1
            });
            for t in &p.indices {
                let c = t.map(|v| p.positions[v as usize]);
                let cx = c.iter().map(|q| q[0] as f64).sum::<f64>() / 3.0 + off[0];
                let cy = c.iter().map(|q| q[1] as f64).sum::<f64>() / 3.0 + off[1];
                let (owner, inside) = self.owner(cx, cy);
                if owner != i {
                    continue;
                }
                if !inside {
                    self.stats.triangles_unowned += 1;
                }
                self.stats.triangles_per_region[i] += 1;
                let b = &mut self.prims[bi];
                let tri = t.map(|v| push_vertex(b, p, v as usize));
                b.prim.indices.push(tri);
            }
        }
        for (k, img) in part.images.iter().enumerate() {
            let base = &self.base_images[k];
            let out = &mut self.out.images[k].image;
            for ((o, b), r) in out.pixels_mut().zip(base.pixels()).zip(img.image.pixels()) {
                if r == b {
                    continue;
                }
                if o == b {
                    *o = *r;
                    self.stats.texels_changed += 1;
                } else if o != r {
                    self.stats.seam_texels += 1;
                }
            }
        }
        Ok(())
    }

    /// The assembled mesh and what was done.
    pub fn finish(mut self) -> (Mesh, Stats) {
        self.out.primitives = self.prims.into_iter().map(|b| b.prim).collect();
        self.stats.triangles = self.out.triangle_count();
        self.stats.vertices = self.out.vertex_count();
        (self.out, self.stats)
    }
}

/// Vertex `v` of `p` in `b`, welded with an identical one already there.
fn push_vertex(b: &mut Builder, p: &Primitive, v: usize) -> u32 {
    let mut key: VertexKey = [0; 14];
    let pos = p.positions[v];
    key[..3].copy_from_slice(&pos.map(f32::to_bits));
    if let Some(n) = &p.normals {
        key[3..6].copy_from_slice(&n[v].map(f32::to_bits));
    }
    if let Some(u) = &p.uv0 {
        key[6..8].copy_from_slice(&u[v].map(f32::to_bits));
    }
    if let Some(u) = &p.uv1 {
        key[8..10].copy_from_slice(&u[v].map(f32::to_bits));
    }
    if let Some(c) = &p.colors {
        key[10..14].copy_from_slice(&c[v].map(f32::to_bits));
    }
    let next = b.prim.positions.len() as u32;
    let idx = *b.index.entry(key).or_insert(next);
    if idx == next {
        b.prim.positions.push(pos);
        if let (Some(o), Some(n)) = (&mut b.prim.normals, &p.normals) {
            o.push(n[v]);
        }
        if let (Some(o), Some(u)) = (&mut b.prim.uv0, &p.uv0) {
            o.push(u[v]);
        }
        if let (Some(o), Some(u)) = (&mut b.prim.uv1, &p.uv1) {
            o.push(u[v]);
        }
        if let (Some(o), Some(c)) = (&mut b.prim.colors, &p.colors) {
            o.push(c[v]);
        }
    }
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Texture;

    /// A strip of 4 unit squares along x (8 triangles) with a 4 × 1 texture, one texel per
    /// square.
    fn strip() -> Mesh {
        let mut p = Primitive {
            material: Some(0),
            ..Default::default()
        };
        let mut uv = vec![];
        for i in 0..5 {
            for y in [0.0f32, 1.0] {
                p.positions.push([i as f32, y, 0.0]);
                uv.push([i as f32 / 4.0, y]);
            }
        }
        for i in 0..4u32 {
            let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
            p.indices.push([a, c, d]);
            p.indices.push([a, d, b]);
        }
        p.uv0 = Some(uv);
        Mesh {
            primitives: vec![p],
            materials: vec![Default::default()],
            images: vec![Texture {
                name: None,
                image: image::RgbaImage::from_pixel(4, 1, image::Rgba([0, 0, 0, 255])),
            }],
            ..Default::default()
        }
    }

    fn core(x0: f64, x1: f64) -> Bounds {
        Bounds {
            min_x: x0,
            min_y: -1.0,
            max_x: x1,
            max_y: 2.0,
        }
    }

    #[test]
    fn triangles_come_from_the_core_that_owns_them_and_seams_are_counted() {
        let base = strip();
        // Region 0 owns x < 2 and lifts every vertex by 1 m; region 1 owns the rest and
        // lifts by 2 m: the assembly must take each triangle from its owner.
        let mut parts = [strip(), strip()];
        for (k, part) in parts.iter_mut().enumerate() {
            for q in &mut part.primitives[0].positions {
                q[2] = k as f32 + 1.0;
            }
            // Both change texel 1 (a seam, differently) and their own texel.
            let img = &mut part.images[0].image;
            img.put_pixel(1, 0, image::Rgba([10 + k as u8, 0, 0, 255]));
            img.put_pixel(3 * k as u32, 0, image::Rgba([50, 0, 0, 255]));
        }
        let mut a = Assembler::new(base, vec![core(-9.0, 2.0), core(2.0, 9.0)], [0.0; 3]).unwrap();
        a.add(0, &parts[0]).unwrap();
        a.add(1, &parts[1]).unwrap();
        let (m, st) = a.finish();
        assert_eq!(st.triangles_per_region, vec![4, 4]);
        assert_eq!((st.triangles, st.triangles_unowned), (8, 0));
        // Vertices at x = 2 are shared by both regions but differ in height: not welded.
        assert_eq!(st.vertices, 12);
        let p = &m.primitives[0];
        for t in &p.indices {
            let c = t.map(|v| p.positions[v as usize]);
            let cx = (c[0][0] + c[1][0] + c[2][0]) / 3.0;
            let want = if cx < 2.0 { 1.0 } else { 2.0 };
            assert!(c.iter().all(|q| q[2] == want), "{c:?}");
        }
        assert_eq!((st.texels_changed, st.seam_texels), (3, 1));
        let img = &m.images[0].image;
        assert_eq!(
            img.get_pixel(1, 0).0[0],
            10,
            "the first region's colour is kept"
        );
        assert_eq!(img.get_pixel(0, 0).0[0], 50);
        assert_eq!(img.get_pixel(3, 0).0[0], 50);
        // Overlapping cores are refused.
        assert!(Assembler::new(strip(), vec![core(0.0, 3.0), core(2.0, 4.0)], [0.0; 3]).is_err());
    }
}
