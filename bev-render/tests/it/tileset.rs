//! A tileset read tile by tile (`bev_render::tiled`, issue 9) renders exactly what the
//! merged finest level renders: every output file byte for byte, whatever the block
//! size and the read-tile cache, while holding only the tiles under a few patches.
//!
//! The tileset is generated here: a 48 × 32 m textured heightfield cut by triangle
//! centroid into 4 × 2 leaf tiles of 12 × 16 m, each written relative to its own corner
//! (so the merge re-expresses them in the first content's origin), one of them placed by
//! its own tile transform (an f64 transform on the way in), the six western leaves
//! sharing one texture (of texels just above 0.115 m, where the derived GSD's rounding flips) and
//! the two eastern ones each with its own; under an `ADD` root whose own content
//! lies on a flat plateau of the ground at exactly the same height (so which surface
//! wins a pixel depends on the drawing order) and a raised vertex-coloured box.

use bev_render::tiled::{StreamOptions, TiledScene};
use bev_render::{RenderOptions, render_scene};
use deocclude::manifest::SourceInfo;
use deocclude::mesh::{self, Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, Wrap};
use deocclude::tiles::{enu_frame, geodetic_to_ecef};
use image::RgbaImage;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::Command;

const W: f32 = 48.0;
const H: f32 = 32.0;
const CELL: f32 = 0.5;
/// Leaves per side.
const KX: usize = 4;
const KY: usize = 2;
/// The leaf placed by its own transform, and the transform's translation.
const MOVED: usize = 5;
const SHIFT: [f64; 2] = [100.25, -50.5];

fn ground(x: f32, y: f32) -> f32 {
    if (10.0..=20.0).contains(&x) && (10.0..=16.0).contains(&y) {
        // The plateau the root's overlay lies on.
        2.0
    } else {
        1.0 + 0.6 * (x * 0.31).sin() * (y * 0.23).cos() + 0.002 * x * y
    }
}

fn texture(seed: u32, w: u32, h: u32) -> RgbaImage {
    RgbaImage::from_fn(w, h, |x, y| {
        let v = (x * (73 + seed)) ^ (y * (151 + 3 * seed));
        image::Rgba([
            (v % 251) as u8,
            ((x * 3 + y + seed * 40) % 256) as u8,
            ((y * 5 + seed * 17) % 256) as u8,
            255,
        ])
    })
}

fn textured(img: RgbaImage) -> (Vec<Material>, Vec<Texture>) {
    (
        vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::ClampToEdge,
                wrap_t: Wrap::ClampToEdge,
            }),
            ..Default::default()
        }],
        vec![Texture {
            name: None,
            image: img,
        }],
    )
}

/// The leaves (scene frame, each relative to its own corner) in row-major tile order.
fn leaves() -> Vec<Mesh> {
    let (nx, ny) = ((W / CELL) as u32, (H / CELL) as u32);
    let post = |i: u32, j: u32| {
        let (x, y) = (i as f32 * CELL, j as f32 * CELL);
        [x, y, ground(x, y)]
    };
    // Texels of 0.115007 m (sqrt(48 · 32 / (395 · 294))), so close to the rounding
    // boundary of the derived GSD (0.11 | 0.12) that the median's first histogram
    // bucket holds both: the streamed median has to read the votes again.
    let shared = texture(1, 395, 294);
    let (tw, th) = (W / KX as f32, H / KY as f32);
    let mut out = vec![];
    for t in 0..KX * KY {
        let (tx, ty) = (t % KX, t / KX);
        let corner = [tx as f32 * tw, ty as f32 * th];
        let mut positions = vec![];
        let mut uv0 = vec![];
        let mut indices = vec![];
        for j in 0..ny {
            for i in 0..nx {
                let quad = [
                    post(i, j),
                    post(i + 1, j),
                    post(i + 1, j + 1),
                    post(i, j + 1),
                ];
                for tri in [[0, 1, 2], [0, 2, 3]] {
                    let p = tri.map(|k| quad[k]);
                    let c = [
                        (p[0][0] + p[1][0] + p[2][0]) / 3.0,
                        (p[0][1] + p[1][1] + p[2][1]) / 3.0,
                    ];
                    let inside =
                        (c[0] / tw).floor() as usize == tx && (c[1] / th).floor() as usize == ty;
                    if !inside {
                        continue;
                    }
                    let n = positions.len() as u32;
                    for v in p {
                        positions.push([v[0] - corner[0], v[1] - corner[1], v[2]]);
                        uv0.push([v[0] / W, 1.0 - v[1] / H]);
                    }
                    indices.push([n, n + 1, n + 2]);
                }
            }
        }
        let img = if tx < 3 {
            shared.clone()
        } else {
            texture(10 + t as u32, 96, 64)
        };
        let (materials, images) = textured(img);
        out.push(Mesh {
            origin: [corner[0] as f64, corner[1] as f64, 0.0],
            primitives: vec![Primitive {
                positions,
                uv0: Some(uv0),
                indices,
                material: Some(0),
                ..Default::default()
            }],
            materials,
            images,
            extras: None,
        });
    }
    out
}

/// The root's content: a red overlay exactly on the plateau, and a raised box top with
/// vertex colours.
fn root_content() -> Mesh {
    let quad = |x0: f32, y0: f32, x1: f32, y1: f32, z: f32| {
        vec![[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]
    };
    Mesh {
        origin: [0.0; 3],
        primitives: vec![
            Primitive {
                positions: quad(11.0, 11.0, 19.0, 15.0, 2.0),
                indices: vec![[0, 1, 2], [0, 2, 3]],
                material: Some(0),
                ..Default::default()
            },
            Primitive {
                positions: quad(30.0, 20.0, 34.0, 22.5, 4.5),
                colors: Some(vec![
                    [1.0, 0.2, 0.1, 1.0],
                    [0.1, 1.0, 0.2, 1.0],
                    [0.2, 0.1, 1.0, 1.0],
                    [0.9, 0.9, 0.1, 1.0],
                ]),
                indices: vec![[0, 1, 2], [0, 2, 3]],
                ..Default::default()
            },
        ],
        materials: vec![Material {
            base_color_factor: [0.8, 0.05, 0.05, 1.0],
            ..Default::default()
        }],
        images: vec![],
        extras: None,
    }
}

fn bbox_json(m: &Mesh, shift: [f64; 2]) -> serde_json::Value {
    let (lo, hi) = mesh::bounding_box(m).unwrap();
    let c = |k: usize| {
        m.origin[k] + (lo[k] as f64 + hi[k] as f64) / 2.0 + shift.get(k).copied().unwrap_or(0.0)
    };
    let h = |k: usize| (hi[k] - lo[k]) as f64 / 2.0 + 0.01;
    json!({ "box": [c(0), c(1), c(2), h(0), 0.0, 0.0, 0.0, h(1), 0.0, 0.0, 0.0, h(2)] })
}

/// Writes the tileset; returns its `tileset.json`.
fn write_tileset(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir.join("content")).unwrap();
    let root = root_content();
    mesh::glb::write(&dir.join("content/root.glb"), &root).unwrap();
    let mut children = vec![];
    for (t, mut leaf) in leaves().into_iter().enumerate() {
        let uri = format!("content/leaf{t}.glb");
        let mut tile = json!({
            "boundingVolume": bbox_json(&leaf, [0.0, 0.0]),
            "geometricError": 0.0,
            "content": { "uri": uri },
        });
        if t == MOVED {
            // Stored relative to the tile frame, which the transform moves back.
            leaf.origin[0] -= SHIFT[0];
            leaf.origin[1] -= SHIFT[1];
            let m = glam::DMat4::from_translation(glam::DVec3::new(SHIFT[0], SHIFT[1], 0.0));
            tile["transform"] = json!(m.to_cols_array().to_vec());
            tile["boundingVolume"] = bbox_json(&leaf, [0.0, 0.0]);
        }
        mesh::glb::write(&dir.join(&uri), &leaf).unwrap();
        children.push(tile);
    }
    let enu = enu_frame(geodetic_to_ecef(
        53.5f64.to_radians(),
        9.9f64.to_radians(),
        40.0,
    ));
    let ts = json!({
        "asset": { "version": "1.1" },
        "geometricError": 10.0,
        "root": {
            "transform": enu.to_cols_array().to_vec(),
            "boundingVolume": { "box": [24.0, 16.0, 3.0, 25.0, 0.0, 0.0, 0.0, 17.0, 0.0, 0.0, 0.0, 4.0] },
            "geometricError": 5.0,
            "refine": "ADD",
            "content": { "uri": "content/root.glb" },
            "children": children,
        },
    });
    let path = dir.join("tileset.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&ts).unwrap()).unwrap();
    path
}

fn source(path: &Path) -> SourceInfo {
    SourceInfo {
        path: path.display().to_string(),
        sha256: deocclude::fsx::sha256_file(path).unwrap(),
        format: "json".into(),
        up_axis: "z".into(),
    }
}

/// Every file under `dir`, relative path → bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = vec![];
    walk(dir, dir, &mut out);
    out.sort();
    out
}

fn assert_same_files(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    let names = |f: &[(String, Vec<u8>)]| f.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&fa), names(&fb), "{} vs {}", a.display(), b.display());
    for ((n, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(
            x == y,
            "{n} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert!(fa.len() > 4, "{} files", fa.len());
}

/// Patches of about 8 × 8 m at the given 0.25 m or the derived 0.12 m.
fn opts(gsd: Option<f64>) -> RenderOptions {
    RenderOptions {
        gsd,
        patch_size: if gsd.is_some() { 32 } else { 64 },
        overlap: 0.5,
        bounds: None,
        quiet: true,
    }
}

#[test]
fn tile_by_tile_render_is_byte_identical_to_the_merged_mesh() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let ts = write_tileset(&d.join("tiles"));
    let lim = MeshLimits::default();
    let merged = deocclude::inputs::load_mesh(&ts, None, &lim).unwrap();
    let total = merged.triangle_count();
    assert_eq!(total, 2 * 96 * 64 + 4);
    // Given GSD, and derived (the median texel size: the streamed median).
    for gsd in [Some(0.25), None] {
        let whole = d.join(format!("whole-{gsd:?}"));
        let (mw, sw) = render_scene(&merged, source(&ts), &opts(gsd), &whole).unwrap();
        if gsd.is_none() {
            assert_eq!(
                Some(mw.grid.gsd),
                bev_render::derive_gsd(&merged).map(|g| g.0)
            );
            assert_eq!(mw.grid.gsd, 0.12);
        }
        let g = mw.grid;
        assert!(g.cols >= 4 && g.rows >= 3, "{g:?}");
        // Default streaming, one patch per block without any cache, and blocks of 3
        // with a cache of two leaves.
        for (k, so) in [
            StreamOptions::default(),
            StreamOptions {
                cache_triangles: 0,
                block_patches: 1,
            },
            StreamOptions {
                cache_triangles: 2 * total / 8,
                block_patches: 3,
            },
        ]
        .into_iter()
        .enumerate()
        {
            let out = d.join(format!("tiled-{gsd:?}-{k}"));
            let mut t = TiledScene::open(&ts, None, &lim, gsd.is_none()).unwrap();
            assert_eq!(t.origin, merged.origin);
            assert_eq!(t.triangle_count(), total);
            let plan = t.plan(&opts(gsd)).unwrap();
            assert_eq!(plan.grid, g);
            let (mt, st) = t.render(source(&ts), &plan, true, &out, &so).unwrap();
            assert_eq!(mt.patches.len(), mw.patches.len());
            assert_eq!(mw.crs, mt.crs);
            assert!(mt.crs.is_some());
            assert_eq!(
                (st.triangles, st.binned, st.pixels, st.bytes_written),
                (sw.triangles, sw.binned, sw.pixels, sw.bytes_written)
            );
            assert_same_files(&whole, &out);
            let s = t.stats;
            assert_eq!(s.contents, 9);
            assert_eq!(s.stats_loads, 9);
            eprintln!("gsd {gsd:?} {so:?}: {s:?}");
            if k == 1 {
                // One patch of about 8 × 8 m reaches at most 2 × 2 leaves of 12 × 16 m
                // (1 536 triangles each) plus the root: never more than 5 of the 9
                // contents held, kept only for the next patch, so some are read again.
                assert!(s.tiles_held_max <= 5, "{s:?}");
                assert!(s.triangles_held_max <= 4 * 1536 + 4, "{s:?}");
                assert_eq!(s.blocks, mw.patches.len());
                assert!(s.render_loads > 2 * s.contents, "{s:?}");
            }
            // Equal images share one pyramid: the six west leaves' texture and the two
            // east ones' own: at most 3 alive.
            assert!(s.pyramids_max <= 3, "{s:?}");
            if gsd.is_none() {
                // The first histogram could not settle the rounding: one more pass
                // over the leaves with votes in the median's bucket.
                assert!(s.gsd_passes >= 1 && s.gsd_loads >= 6, "{s:?}");
            }
        }
    }
}

#[test]
fn command_line_streams_unless_told_to_merge() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let ts = write_tileset(&d.join("tiles"));
    let run = |out: &str, extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_bev-render"))
            .arg("--mesh")
            .arg(&ts)
            .arg("--out")
            .arg(d.join(out))
            .args(["--patch-size", "96", "--gsd", "0.2"])
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{err}");
        err
    };
    let whole = run("whole", &["--whole-mesh", "--jobs", "2"]);
    let tiled = run("tiled", &["--tile-cache-triangles", "0", "--jobs", "2"]);
    // One worker: blocks of one patch, other reads, the same files.
    let one = run("tiled-1", &["--jobs", "1"]);
    assert!(!whole.contains("tile by tile"), "{whole}");
    assert!(tiled.contains("tile by tile: 9 contents"), "{tiled}");
    assert!(one.contains("tile by tile: 9 contents"), "{one}");
    assert_same_files(&d.join("whole"), &d.join("tiled"));
    assert_same_files(&d.join("whole"), &d.join("tiled-1"));
}
