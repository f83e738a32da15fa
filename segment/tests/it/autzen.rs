//! The real Autzen parking lot (../shared/data/autzen-lot-north): the height backend on the
//! lidar DSM (0.457 m cells, feet), written as a scene of 256² patches. Parked cars are
//! counted by footprint and height; skipped when the data folder is missing.

use crate::common;

use common::{args, read_tiff};
use deocclude::fsx;
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{PatchEntry, PatchFiles, SceneManifest, patch_id};
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Luma, Rgb, RgbImage};
use std::path::{Path, PathBuf};

const FT: f64 = 0.3048;
const CELL: f64 = 1.5 * FT;

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/autzen-lot-north");
    d.is_dir().then_some(d)
}

/// Writes the DSM (metres) and its colour as a scene of `patch`² patches, 50 % overlap.
fn write_scene(dir: &Path, z: &[f32], rgb: &[u8], w: u32, h: u32, patch: u32) -> SceneManifest {
    let bounds = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: w as f64 * CELL,
        max_y: h as f64 * CELL,
    };
    let grid = Grid::covering(&bounds, CELL, patch, 0.5).unwrap();
    let mut patches = vec![];
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let id = patch_id(row, col);
            let (ox, oy) = grid.patch_origin_px(row, col);
            let mut hm = HeightMap::new(patch, patch, f32::NAN);
            let mut img = RgbImage::new(patch, patch);
            let mut cov = GrayImage::new(patch, patch);
            for r in 0..patch {
                for c in 0..patch {
                    let (gx, gy) = (ox as u32 + c, oy as u32 + r);
                    if gx < w && gy < h {
                        let i = (gy * w + gx) as usize;
                        hm.set(c, r, z[i]);
                        img.put_pixel(c, r, Rgb([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]));
                        cov.put_pixel(c, r, Luma([255]));
                    }
                }
            }
            let files = PatchFiles {
                color: format!("color/{id}.png"),
                height: format!("height/{id}.exr"),
                height16: None,
                coverage: None,
            };
            raster::write_png(&dir.join(&files.color), &img).unwrap();
            raster::write_exr(&dir.join(&files.height), &hm).unwrap();
            let (x0, y0) = grid.patch_nw(row, col);
            patches.push(PatchEntry {
                id,
                row,
                col,
                x0,
                y0,
                width: patch,
                height: patch,
                view: grid.view_matrix(row, col, 300.0).to_cols_array(),
                projection: grid.projection_matrix(0.0, 400.0).to_cols_array(),
                files,
            });
        }
    }
    common::write_dsm_manifest(dir, bounds, grid, patches)
}

#[test]
fn autzen_parked_cars_are_found() {
    let Some(data) = data_dir() else {
        deocclude::testkit::skip_current("../shared/data/autzen-lot-north not found");
        return;
    };
    let (w, h, dsm) = read_tiff(&data.join("dsm.tif"));
    let tiff::decoder::DecodingResult::F32(ft) = dsm else {
        panic!("dsm.tif is not float32")
    };
    let z: Vec<f32> = ft.iter().map(|&v| (v as f64 * FT) as f32).collect();
    let (w2, h2, rgb) = read_tiff(&data.join("rgb.tif"));
    assert_eq!((w, h), (w2, h2));
    let tiff::decoder::DecodingResult::U8(rgb) = rgb else {
        panic!("rgb.tif is not 8-bit")
    };
    assert_eq!(rgb.len(), (w * h * 3) as usize);
    let dir = tempfile::tempdir().unwrap();
    let sc = dir.path().join("scene");
    let m = write_scene(&sc, &z, &rgb, w, h, 256);
    let out = std::env::var_os("SEGMENT_AUTZEN_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| dir.path().join("masks"));
    let sum = segment::run_args(&args(
        &sc,
        &out,
        &[
            "--no-shadow",
            "--dilate",
            "1",
            "--min-height",
            "0.8",
            "--max-green",
            "0.05",
        ],
    ))
    .unwrap();
    // Classify merged objects by footprint and height (each listed once, by its source).
    let (mut cars, mut big, mut small, mut tall) = (0, 0, 0, 0);
    let mut seen = std::collections::BTreeSet::new();
    for p in &m.patches {
        let det: Vec<serde_json::Value> =
            fsx::read_json(&out.join(format!("detections/{}.json", p.id))).unwrap();
        for d in det {
            let id = d["id"].as_u64().unwrap();
            if d["source"] != p.id.as_str() || !seen.insert(id) {
                continue;
            }
            let area = d["area_px"].as_f64().unwrap() * CELL * CELL;
            let ht = d["height_m"].as_f64().unwrap();
            if ht > 3.0 {
                tall += 1;
            } else if area < 4.0 {
                small += 1;
            } else if area <= 30.0 {
                cars += 1;
            } else {
                big += 1;
            }
        }
    }
    eprintln!(
        "autzen: {} objects: {cars} car-sized (4-30 m², ≤ 3 m), {big} larger, {small} smaller, {tall} taller than 3 m",
        sum.objects
    );
    assert!(cars >= 40, "only {cars} car-sized objects");
}
