//! What remesh holds of the scene's rasters: the inpainted height exactly for the blocks
//! within one pixel of the mask, color only near the mask (the atlas crops), and an output
//! byte-identical to one sampled with every block of the mosaic loaded.

use crate::common;

use deocclude::manifest::{StageManifest, keys};
use deocclude::mesh::{self, MeshLimits};
use deocclude::mosaic;
use deocclude::raster;
use deocclude::store::{BLOCK, BlockSet, Blocks};

#[test]
fn rasters_hold_the_mask_reach_only_and_remesh_as_the_whole_mosaic() {
    let fx = common::fixture(11);
    let inputs = remesh::Inputs::load(&fx.scene, &fx.masks, &fx.inpainted).unwrap();
    let g = *inputs.grid();
    let r = &inputs.rasters;
    let blocks = Blocks::of(&g);
    let (gw, gh) = g.global_size();

    // The mask, brute force from the patch files through the owner rule.
    let mm = StageManifest::open(&fx.masks, "masks", None).unwrap();
    let masks: Vec<_> = inputs
        .scene
        .manifest
        .patches
        .iter()
        .map(|p| raster::read_gray8(&mm.file(&fx.masks, &p.id, keys::MASK).unwrap()).unwrap())
        .collect();
    let mut reach = BlockSet::new(&g);
    let mut masked = vec![];
    for gr in 0..gh as i64 {
        for gc in 0..gw as i64 {
            let (i, x, y) = mosaic::locate(&g, gc, gr).unwrap();
            let m = masks[i].get_pixel(x, y).0[0] >= 128;
            assert_eq!(r.mask.get(gc, gr), m, "mask at ({gc}, {gr})");
            if m {
                reach.insert_rect(gc - 1, gr - 1, gc + 1, gr + 1);
                masked.push((gc, gr));
            }
        }
    }
    assert_eq!(r.mask.masked_pixels(), masked.len() as u64);
    assert!(masked.len() > 10_000);
    // Height: exactly the reach, nothing else; color: nothing before the output asks.
    assert_eq!(r.heights.blocks_held(), reach.len());
    for b in 0..blocks.count() {
        assert_eq!(r.heights.is_held(b), reach.contains(b), "height block {b}");
    }
    assert_eq!(r.colors.blocks_held(), 0);
    let whole = blocks.count();
    eprintln!(
        "{} of {whole} blocks of {BLOCK}² px hold height; {} masked px",
        reach.len(),
        masked.len()
    );
    assert!(
        reach.len() < whole,
        "the fixture's mask reaches every block"
    );

    let mesh = mesh::load(&fx.mesh_path, None, &MeshLimits::default()).unwrap();
    let params = remesh::Params {
        geometry: remesh::geometry::GeometryParams {
            merge_distance: 0.4,
            merge_tolerance: 0.05,
        },
        atlas: Default::default(),
    };
    let (out, rep) = remesh::remesh_mesh(&mesh, &inputs, &params).unwrap();
    assert!(rep.output.atlas_triangles > 1000, "{:?}", rep.output);
    // Color blocks lie within the atlas crops: no farther from a masked pixel than the
    // largest triangle plus the crop margin and one bilinear neighbour.
    let s = inputs.sampler(mesh.origin);
    let mut longest = 0.0f64;
    for p in &mesh.primitives {
        for t in &p.indices {
            let q = t.map(|v| {
                let v = p.positions[v as usize];
                s.to_lattice(v[0] as f64, v[1] as f64)
            });
            for k in 0..3 {
                let (a, b) = (q[k], q[(k + 1) % 3]);
                longest = longest.max((a.0 - b.0).abs()).max((a.1 - b.1).abs());
            }
        }
    }
    let reach_px = (longest.ceil() as i64) + params.atlas.margin as i64 + 2;
    let mut near = BlockSet::new(&g);
    for &(gc, gr) in &masked {
        near.insert_rect(gc - reach_px, gr - reach_px, gc + reach_px, gr + reach_px);
    }
    let held_color = r.colors.blocks_held();
    assert!(held_color > 0);
    for b in 0..blocks.count() {
        assert!(
            !r.colors.is_held(b) || near.contains(b),
            "color block {b} is farther than {reach_px} px from the mask"
        );
    }
    assert_eq!(rep.rasters.height_blocks, reach.len());
    assert_eq!(rep.rasters.color_blocks, held_color);
    assert_eq!(
        rep.rasters.bytes_held as usize,
        r.mask.bytes()
            + r.geometry.bytes()
            + (reach.len() * 4 + held_color * 3) * (BLOCK * BLOCK) as usize
    );
    assert_eq!((r.heights.misses(), r.colors.misses()), (0, 0));

    // The same run with every block of the mosaic loaded (what whole patches answer).
    let all = remesh::Inputs::load(&fx.scene, &fx.masks, &fx.inpainted).unwrap();
    all.rasters.heights.ensure_all().unwrap();
    all.rasters.colors.ensure_all().unwrap();
    assert_eq!(all.rasters.colors.blocks_held(), whole);
    let (out_all, _) = remesh::remesh_mesh(&mesh, &all, &params).unwrap();
    let (a, b) = (
        mesh::glb::to_bytes(&out).unwrap(),
        mesh::glb::to_bytes(&out_all).unwrap(),
    );
    assert!(a == b, "outputs differ ({} vs {} bytes)", a.len(), b.len());
    eprintln!(
        "held {:.1} MiB of rasters (all blocks: {:.1} MiB; whole patches: {:.1} MiB), \
         {held_color} color blocks",
        rep.rasters.bytes_held as f64 / 1048576.0,
        all.rasters.bytes() as f64 / 1048576.0,
        (g.patch_count() * (g.patch_size as usize).pow(2) * 8) as f64 / 1048576.0
    );
}
