//! The generated port scene (several rotated atlas charts): bake into the original mesh
//! and into `remesh`'s output, render with `bev-render`, compare with the truth.
//!
//! Masks: the truth occluder footprints dilated by [`DILATE`] pixels; inpainted color and
//! height: the rendering of `port-clean.glb` (what a perfect inpainter gives).

use crate::common;

use bev_render::RenderOptions;
use common::{psnr, validator_errors};
use deocclude::fsx;
use deocclude::grid::Grid;
use deocclude::manifest::{
    self, MANIFEST_FILE, Scene, SourceInfo, StageManifest, StagePatch, ToolInfo,
};
use deocclude::mesh::{self, Mesh, MeshLimits};
use deocclude::raster;
use deocclude_tests::port::{self, PortParams, Preset};
use image::{GrayImage, Luma, RgbImage};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use texture_bake::cli::{Cli, REPORT_FILE, run_with};
use texture_bake::uvraster::{TexTri, for_each_texel};

const GSD: f64 = 0.1;
const DILATE: i64 = 4;
/// Pixels farther than this from the mask must render bit for bit as before.
const FAR: i64 = 4;

struct Setup {
    _dir: tempfile::TempDir,
    port_glb: PathBuf,
    scene: PathBuf,
    masks: PathBuf,
    inpainted: PathBuf,
    grid: Grid,
    /// Global mask (row-major over the global lattice).
    mask: Vec<bool>,
    gw: usize,
    gh: usize,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let ps = port::generate(&PortParams::preset(Preset::Test, 3)).unwrap();
    assert!(ps.atlas.charts.len() >= 4);
    assert!(ps.atlas.charts.iter().any(|c| c.rotation != 0));
    let port_glb = dir.path().join("port.glb");
    mesh::glb::write(&port_glb, &ps.mesh).unwrap();
    let occluded = mesh::load(&port_glb, None, &MeshLimits::default()).unwrap();
    let clean_glb = dir.path().join("port-clean.glb");
    mesh::glb::write(&clean_glb, &ps.clean_mesh).unwrap();
    let clean = mesh::load(&clean_glb, None, &MeshLimits::default()).unwrap();
    let opts = RenderOptions {
        gsd: Some(GSD),
        patch_size: 256,
        overlap: 0.5,
        bounds: None,
        quiet: true,
    };
    let src = |p: &Path| SourceInfo {
        path: p.display().to_string(),
        sha256: fsx::sha256_file(p).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    };
    let scene = dir.path().join("scene");
    let (m, _) = bev_render::render_scene(&occluded, src(&port_glb), &opts, &scene).unwrap();
    let clean_scene = dir.path().join("clean-scene");
    bev_render::render_scene(&clean, src(&clean_glb), &opts, &clean_scene).unwrap();
    let g = m.grid;
    let (gw, gh) = g.global_size();
    let (gw, gh) = (gw as usize, gh as usize);
    // Truth footprints at pixel centres, then a square dilation.
    let dx = m.origin[0] - ps.model.params.origin[0];
    let dy = m.origin[1] - ps.model.params.origin[1];
    let mut foot = vec![false; gw * gh];
    for r in 0..gh {
        for c in 0..gw {
            let (x, y) = g.pixel_center(c as f64, r as f64);
            foot[r * gw + c] = ps.is_occluder(x + dx, y + dy);
        }
    }
    let mask = dilate(&foot, gw, gh, DILATE);
    let masks = dir.path().join("masks");
    let inpainted = dir.path().join("inpainted");
    let mut mm = StageManifest::new("masks", ToolInfo::new("truth", "0"));
    let mut im = StageManifest::new("inpainted", ToolInfo::new("clean-render", "0"));
    for p in &m.patches {
        let (pc, pr) = g.patch_origin_px(p.row, p.col);
        let img = GrayImage::from_fn(p.width, p.height, |x, y| {
            let (c, r) = (pc as usize + x as usize, pr as usize + y as usize);
            Luma([if mask[r * gw + c] { 255 } else { 0 }])
        });
        let rel = format!("{}.png", p.id);
        raster::write_png(&masks.join(&rel), &img).unwrap();
        mm.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(manifest::keys::MASK.to_string(), rel)].into(),
        });
        let crel = format!("color/{}.png", p.id);
        let hrel = format!("height/{}.exr", p.id);
        std::fs::create_dir_all(inpainted.join("color")).unwrap();
        std::fs::create_dir_all(inpainted.join("height")).unwrap();
        std::fs::copy(clean_scene.join(&p.files.color), inpainted.join(&crel)).unwrap();
        std::fs::copy(clean_scene.join(&p.files.height), inpainted.join(&hrel)).unwrap();
        im.patches.push(StagePatch {
            id: p.id.clone(),
            files: [
                (manifest::keys::COLOR.to_string(), crel),
                (manifest::keys::HEIGHT.to_string(), hrel),
            ]
            .into(),
        });
    }
    fsx::write_json_atomic(&masks.join(MANIFEST_FILE), &mm).unwrap();
    fsx::write_json_atomic(&inpainted.join(MANIFEST_FILE), &im).unwrap();
    Setup {
        _dir: dir,
        port_glb,
        scene,
        masks,
        inpainted,
        grid: g,
        mask,
        gw,
        gh,
    }
}

fn dilate(m: &[bool], w: usize, h: usize, r: i64) -> Vec<bool> {
    let mut out = vec![false; w * h];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            out[y as usize * w + x as usize] = (-r..=r).any(|dy| {
                (-r..=r).any(|dx| {
                    let (a, b) = (x + dx, y + dy);
                    a >= 0
                        && b >= 0
                        && a < w as i64
                        && b < h as i64
                        && m[b as usize * w + a as usize]
                })
            });
        }
    }
    out
}

/// The global mosaic of a scene folder's color layer (or of an inpainted folder's).
fn mosaic(dir: &Path, s: &Setup, stage: Option<&str>) -> Vec<[u8; 3]> {
    let sc = Scene::open(&s.scene).unwrap();
    let imgs: Vec<RgbImage> = sc
        .manifest
        .patches
        .iter()
        .map(|p| {
            let path = match stage {
                None => dir.join(&p.files.color),
                Some(kind) => StageManifest::open(dir, kind, None)
                    .unwrap()
                    .file(dir, &p.id, manifest::keys::COLOR)
                    .unwrap(),
            };
            raster::read_rgb(&path).unwrap()
        })
        .collect();
    let mut out = vec![[0u8; 3]; s.gw * s.gh];
    for r in 0..s.gh {
        for c in 0..s.gw {
            let (i, x, y) = deocclude::mosaic::locate(&s.grid, c as i64, r as i64).unwrap();
            out[r * s.gw + c] = imgs[i].get_pixel(x, y).0;
        }
    }
    out
}

fn render(glb: &Path, dir: &Path, s: &Setup) -> PathBuf {
    let m = mesh::load(glb, None, &MeshLimits::default()).unwrap();
    let opts = RenderOptions {
        gsd: Some(GSD),
        patch_size: 256,
        overlap: 0.5,
        bounds: None,
        quiet: true,
    };
    let src = SourceInfo {
        path: glb.display().to_string(),
        sha256: fsx::sha256_file(glb).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    };
    let sc = Scene::open(&s.scene).unwrap();
    let out = dir.to_path_buf();
    let (m2, _) = bev_render::render_scene(
        &m,
        src,
        &RenderOptions {
            bounds: Some(sc.manifest.bounds),
            ..opts
        },
        &out,
    )
    .unwrap();
    assert_eq!(m2.grid, sc.manifest.grid);
    out
}

fn bake_cli(s: &Setup, input: &Path, out: &Path) {
    use clap::Parser;
    let c = Cli::parse_from([
        "texture-bake".as_ref(),
        "--mesh".as_ref(),
        input.as_os_str(),
        "--scene".as_ref(),
        s.scene.as_os_str(),
        "--masks".as_ref(),
        s.masks.as_os_str(),
        "--inpainted".as_ref(),
        s.inpainted.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--quiet".as_ref(),
    ]);
    run_with(c).unwrap();
}

/// Checks the rendering of `baked` against the inpainted color inside the mask and
/// against `reference` (a rendering folder) far outside it; returns the PSNR.
fn check_render(s: &Setup, baked: &Path, reference: &[[u8; 3]], label: &str) -> f64 {
    let rdir = baked.parent().unwrap().join(format!("render-{label}"));
    let rdir = render(baked, &rdir, s);
    let after = mosaic(&rdir, s, None);
    let inp = mosaic(&s.inpainted, s, Some("inpainted"));
    let inside: Vec<usize> = (0..s.mask.len()).filter(|&i| s.mask[i]).collect();
    let near = dilate(&s.mask, s.gw, s.gh, FAR);
    let outside: Vec<usize> = (0..s.mask.len()).filter(|&i| !near[i]).collect();
    assert!(inside.len() > 2000 && outside.len() > 10000);
    let pick = |v: &[[u8; 3]], idx: &[usize]| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
    let p_before = psnr(&pick(reference, &inside), &pick(&inp, &inside));
    let p = psnr(&pick(&after, &inside), &pick(&inp, &inside));
    let differ = outside
        .iter()
        .filter(|&&i| after[i] != reference[i])
        .count();
    eprintln!(
        "{label}: inside the mask ({} px) PSNR {p_before:.1} dB before, {p:.1} dB baked; \
         {differ} of {} pixels far outside differ",
        inside.len(),
        outside.len()
    );
    assert!(p >= 30.0, "{label}: PSNR {p:.1} dB inside the mask");
    assert_eq!(differ, 0, "{label}: pixels outside the mask changed");
    p
}

/// Texels in the gutter of baked charts hold chart colors: uncovered texels within
/// `gutter` rings of a changed texel are never the atlas background and stay close to
/// the chart texels around them.
fn check_gutters(before: &Mesh, after: &Mesh, gutter: i64) {
    for (ii, (a, b)) in before.images.iter().zip(&after.images).enumerate() {
        let (w, h) = a.image.dimensions();
        let mut covered = vec![false; (w * h) as usize];
        for p in &after.primitives {
            let Some(uv) = &p.uv0 else { continue };
            let uses = p
                .material
                .and_then(|m| after.materials[m].base_color_texture.as_ref())
                .is_some_and(|t| t.image == ii);
            if !uses {
                continue;
            }
            for t in &p.indices {
                let tt = TexTri::from_uv(t.map(|k| uv[k as usize]), w, h);
                for_each_texel(&tt, |i, j, _| {
                    if i >= 0 && j >= 0 && (i as u32) < w && (j as u32) < h {
                        covered[(j as u32 * w + i as u32) as usize] = true;
                    }
                });
            }
        }
        let changed: HashSet<(i64, i64)> = (0..h)
            .flat_map(|j| (0..w).map(move |i| (i, j)))
            .filter(|&(i, j)| {
                covered[(j * w + i) as usize] && a.image.get_pixel(i, j) != b.image.get_pixel(i, j)
            })
            .map(|(i, j)| (i as i64, j as i64))
            .collect();
        let (mut n, mut close) = (0usize, 0usize);
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                if covered[(j * w as i64 + i) as usize] {
                    continue;
                }
                let near = (-gutter..=gutter)
                    .any(|dj| (-gutter..=gutter).any(|di| changed.contains(&(i + di, j + dj))));
                if !near {
                    continue;
                }
                let p = b.image.get_pixel(i as u32, j as u32).0;
                assert_ne!(
                    p,
                    [128, 128, 128, 255],
                    "image {ii}: gutter texel {i},{j} is background"
                );
                // The mean of the covered texels around it.
                let (mut acc, mut k) = ([0f64; 3], 0);
                for dj in -gutter - 1..=gutter + 1 {
                    for di in -gutter - 1..=gutter + 1 {
                        let (x, y) = (i + di, j + dj);
                        if x >= 0
                            && y >= 0
                            && x < w as i64
                            && y < h as i64
                            && covered[(y * w as i64 + x) as usize]
                        {
                            let q = b.image.get_pixel(x as u32, y as u32).0;
                            for c in 0..3 {
                                acc[c] += q[c] as f64;
                            }
                            k += 1;
                        }
                    }
                }
                n += 1;
                if k > 0 && (0..3).all(|c| (acc[c] / k as f64 - p[c] as f64).abs() <= 32.0) {
                    close += 1;
                }
            }
        }
        if n > 0 {
            eprintln!("image {ii}: {n} gutter texels, {close} close to their chart's colors");
            assert!(
                close as f64 >= 0.95 * n as f64,
                "image {ii}: {close} of {n}"
            );
        }
    }
}

#[test]
fn port_scene_bakes_into_original_and_remeshed_meshes() {
    let s = setup();
    let original = mosaic(&s.scene, &s, None);
    let root = s.scene.parent().unwrap().to_path_buf();

    // 1. Into the original mesh.
    let out = root.join("baked/baked.glb");
    bake_cli(&s, &s.port_glb, &out);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.parent().unwrap().join(REPORT_FILE)).unwrap())
            .unwrap();
    eprintln!("original mesh: {report}");
    check_render(&s, &out, &original, "original");
    let before = mesh::load(&s.port_glb, None, &MeshLimits::default()).unwrap();
    let after = mesh::load(&out, None, &MeshLimits::default()).unwrap();
    for (a, b) in before.primitives.iter().zip(&after.primitives) {
        assert_eq!(a.positions, b.positions);
        assert_eq!(a.indices, b.indices);
    }
    check_gutters(&before, &after, 4);
    if let Some(e) = validator_errors(&out) {
        assert_eq!(e, 0);
    }

    // 2. Into remesh's output (moved/merged vertices, TEXCOORD_1 atlas primitives).
    let remeshed = root.join("remeshed/remeshed.glb");
    // Parsed like the command line, so new remesh flags with defaults need no change here.
    let args = <remesh::Args as clap::Parser>::parse_from([
        "remesh".as_ref(),
        "--mesh".as_ref(),
        s.port_glb.as_os_str(),
        "--scene".as_ref(),
        s.scene.as_os_str(),
        "--masks".as_ref(),
        s.masks.as_os_str(),
        "--inpainted".as_ref(),
        s.inpainted.as_os_str(),
        "--out".as_ref(),
        remeshed.as_os_str(),
        "--quiet".as_ref(),
    ]);
    remesh::run_args(&args).unwrap();
    let rm = mesh::load(&remeshed, None, &MeshLimits::default()).unwrap();
    assert!(rm.primitives.iter().any(|p| p.uv1.is_some()));
    // How many triangles of remesh's output reach across charts (informational).
    for (pi, p) in rm.primitives.iter().enumerate() {
        let size = rm.images[0].image.dimensions();
        let r = texture_bake::charts::repair(
            &p.positions,
            p.uv0.as_ref().unwrap(),
            &p.indices,
            &vec![false; p.indices.len()],
            size,
        );
        eprintln!(
            "remeshed primitive {pi}: {} triangles, {} cross-chart",
            p.indices.len(),
            r.found_elsewhere
        );
    }
    let rrender = render(&remeshed, &root.join("render-remeshed"), &s);
    let remeshed_render = mosaic(&rrender, &s, None);
    let out2 = root.join("baked2/baked.glb");
    bake_cli(&s, &remeshed, &out2);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out2.parent().unwrap().join(REPORT_FILE)).unwrap())
            .unwrap();
    eprintln!("remeshed mesh: {report}");
    assert!(report["atlas_primitives_folded"].as_u64().unwrap() >= 1);
    check_render(&s, &out2, &remeshed_render, "remeshed");
    let baked = mesh::load(&out2, None, &MeshLimits::default()).unwrap();
    assert!(baked.primitives.iter().all(|p| p.uv1.is_none()));
    assert!(baked.materials.iter().all(|m| {
        m.base_color_texture
            .as_ref()
            .is_none_or(|t| t.tex_coord == 0)
    }));
    assert_eq!(baked.images.len(), before.images.len());
    // Same geometry as the input: every triangle's corners where they were.
    assert_eq!(baked.primitives.len(), rm.primitives.len());
    for (a, b) in rm.primitives.iter().zip(&baked.primitives) {
        assert_eq!(a.indices.len(), b.indices.len());
        for (ta, tb) in a.indices.iter().zip(&b.indices) {
            for k in 0..3 {
                assert_eq!(a.positions[ta[k] as usize], b.positions[tb[k] as usize]);
            }
        }
    }
    if let Some(e) = validator_errors(&out2) {
        assert_eq!(e, 0);
    }
}
