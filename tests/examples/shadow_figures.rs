//! Figures of the shadow-only pixels (the masks' colour-only part) for docs/inpaint.md
//! "Shadows": per run, colour PSNR and texture ratio against the clean truth, how many
//! heights changed in `inpainted/`, how many mesh points there moved in the remeshed mesh,
//! and a crop PNG (input | run … | truth) around the most shadowed cell.
//!
//! ```text
//! cargo run --release -p deocclude-tests --example shadow_figures -- \
//!     out/demo/scene out/demo/masks out/demo/truth out/demo/input/port.glb crop.png \
//!     before=/tmp/before/inpainted:/tmp/before/remeshed.glb after=out/demo/inpainted:out/demo/remeshed.glb
//! ```

use anyhow::{Context, Result};
use deocclude::layers::{MaskLayers, Role};
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mesh::{self, MeshLimits};
use deocclude::{mosaic, raster};
use image::RgbImage;
use std::collections::HashSet;
use std::path::Path;

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() >= 6,
        "usage: shadow_figures SCENE MASKS TRUTH MESH CROP.png LABEL=INPAINTED[:REMESHED]..."
    );
    let sc = Scene::open(Path::new(&a[0]))?;
    let masks_dir = Path::new(&a[1]);
    let mm = StageManifest::open(masks_dir, "masks", Some(&sc.manifest))?;
    let truth = Scene::open(Path::new(&a[2]))?;
    let g = sc.manifest.grid;
    let (gw, gh) = g.global_size();
    let (gw, gh) = (gw as usize, gh as usize);
    let mut ps = sc.manifest.patches.clone();
    ps.sort_by_key(|p| (p.row, p.col));
    let layers: Vec<MaskLayers> = ps
        .iter()
        .map(|p| MaskLayers::read(&mm, masks_dir, &p.id))
        .collect::<deocclude::Result<_>>()?;
    let tpatch = |p: &deocclude::manifest::PatchEntry| {
        truth
            .manifest
            .patches
            .iter()
            .find(|q| q.id == p.id)
            .cloned()
            .context("truth lacks a patch")
    };
    let mosaic_rgb = |imgs: &[RgbImage]| -> Vec<[u8; 3]> {
        (0..gw * gh)
            .map(|k| {
                let (i, x, y) = mosaic::locate(&g, (k % gw) as i64, (k / gw) as i64).unwrap();
                imgs[i].get_pixel(x, y).0
            })
            .collect()
    };
    let role: Vec<Role> = (0..gw * gh)
        .map(|k| {
            let (i, x, y) = mosaic::locate(&g, (k % gw) as i64, (k / gw) as i64).unwrap();
            layers[i].role(x, y)
        })
        .collect();
    let sel: Vec<bool> = role.iter().map(|&r| r == Role::ColourOnly).collect();
    let src_imgs: Vec<RgbImage> = ps
        .iter()
        .map(|p| raster::read_rgb(&sc.path(&p.files.color)?))
        .collect::<deocclude::Result<_>>()?;
    let src = mosaic_rgb(&src_imgs);
    let mut clean_imgs = vec![];
    for p in &ps {
        clean_imgs.push(raster::read_rgb(&truth.path(&tpatch(p)?.files.color)?)?);
    }
    let clean = mosaic_rgb(&clean_imgs);
    let src_h: Vec<raster::HeightMap> = ps
        .iter()
        .map(|p| raster::read_exr(&sc.path(&p.files.height)?))
        .collect::<deocclude::Result<_>>()?;
    let n_sel = sel.iter().filter(|&&b| b).count();
    println!(
        "shadow-only (colour-only) pixels: {n_sel}; input PSNR {:.2} dB, texture ratio {:.3}",
        inpaint::metrics::psnr_in(&src, &clean, &sel),
        inpaint::metrics::texture_ratio(gw, gh, &src, &clean, &sel)
    );
    // Mesh points (distinct positions) whose XY lies in a colour-only pixel.
    let orig = mesh::load(Path::new(&a[3]), None, &MeshLimits::default())?;
    let off = [
        orig.origin[0] - sc.manifest.origin[0],
        orig.origin[1] - sc.manifest.origin[1],
    ];
    let in_shadow = |p: &[f32; 3]| {
        mosaic::sample_mask_by(
            &g,
            |gc, gr| {
                gc >= 0
                    && gr >= 0
                    && (gc as usize) < gw
                    && (gr as usize) < gh
                    && sel[gr as usize * gw + gc as usize]
            },
            p[0] as f64 + off[0],
            p[1] as f64 + off[1],
        )
    };
    let shadow_pts: HashSet<[u32; 3]> = orig
        .primitives
        .iter()
        .flat_map(|p| p.positions.iter())
        .filter(|p| in_shadow(p))
        .map(|p| p.map(f32::to_bits))
        .collect();
    println!("mesh points in shadow-only pixels: {}", shadow_pts.len());
    // The crop: the 192² window (on a 64 px lattice) with the most shadow-only pixels.
    let side = 192usize.min(gw).min(gh);
    let mut best = (0usize, 0usize, 0usize);
    for y0 in (0..=gh - side).step_by(64) {
        for x0 in (0..=gw - side).step_by(64) {
            let c = (y0..y0 + side)
                .map(|y| {
                    sel[y * gw + x0..y * gw + x0 + side]
                        .iter()
                        .filter(|&&b| b)
                        .count()
                })
                .sum();
            if c > best.0 {
                best = (c, x0, y0);
            }
        }
    }
    let mut panels = vec![src.clone()];
    for run in &a[5..] {
        let (label, rest) = run.split_once('=').context("LABEL=INPAINTED[:REMESHED]")?;
        let (inp, rem) = match rest.split_once(':') {
            Some((i, r)) => (i, Some(r)),
            None => (rest, None),
        };
        let idir = Path::new(inp);
        let im = StageManifest::open(idir, "inpainted", Some(&sc.manifest))?;
        let mut imgs = vec![];
        let mut changed = 0usize;
        let mut max_dh = 0.0f32;
        for (i, p) in ps.iter().enumerate() {
            imgs.push(raster::read_rgb(&im.file(idir, &p.id, keys::COLOR)?)?);
            let h = raster::read_exr(&im.file(idir, &p.id, keys::HEIGHT)?)?;
            for (k, &r) in layers[i].raw().iter().enumerate() {
                if r == 1 && h.data[k].to_bits() != src_h[i].data[k].to_bits() {
                    // Owner pixels only, so the count is per scene pixel.
                    let (x, y) = (
                        (k % g.patch_size as usize) as u32,
                        (k / g.patch_size as usize) as u32,
                    );
                    let (ox, oy) = g.patch_origin_px(p.row, p.col);
                    if mosaic::locate(&g, (ox + x as u64) as i64, (oy + y as u64) as i64)
                        == Some((i, x, y))
                    {
                        changed += 1;
                        max_dh = max_dh.max((h.data[k] - src_h[i].data[k]).abs());
                    }
                }
            }
        }
        let out = mosaic_rgb(&imgs);
        let moved = match rem {
            Some(r) => {
                let m = mesh::load(Path::new(r), None, &MeshLimits::default())?;
                let kept: HashSet<[u32; 3]> = m
                    .primitives
                    .iter()
                    .flat_map(|p| p.positions.iter())
                    .map(|p| p.map(f32::to_bits))
                    .collect();
                format!(
                    "{} of {} shadow-only mesh points moved or merged",
                    shadow_pts.iter().filter(|p| !kept.contains(*p)).count(),
                    shadow_pts.len()
                )
            }
            None => "no mesh".into(),
        };
        println!(
            "{label}: PSNR {:.2} dB, texture ratio {:.3}, {changed} heights changed \
             (max |Δ| {max_dh:.3} m), {moved}",
            inpaint::metrics::psnr_in(&out, &clean, &sel),
            inpaint::metrics::texture_ratio(gw, gh, &out, &clean, &sel),
        );
        panels.push(out);
    }
    panels.push(clean);
    let (_, x0, y0) = best;
    let gap = 4u32;
    let np = panels.len() as u32;
    let mut img = RgbImage::new(np * side as u32 + (np - 1) * gap, side as u32);
    for (k, pnl) in panels.iter().enumerate() {
        for y in 0..side {
            for x in 0..side {
                let c = pnl[(y0 + y) * gw + x0 + x];
                img.put_pixel(
                    k as u32 * (side as u32 + gap) + x as u32,
                    y as u32,
                    image::Rgb(c),
                );
            }
        }
    }
    raster::write_png(Path::new(&a[4]), &img)?;
    println!(
        "crop: global pixels x {x0}..{}, y {y0}..{} ({} shadow-only px): input | runs | truth -> {}",
        x0 + side,
        y0 + side,
        best.0,
        a[4]
    );
    Ok(())
}
