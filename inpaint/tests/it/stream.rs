//! The streamed fill (bounded memory, patch by patch) against the whole-mosaic reference
//! path on files: a tiny work-window budget and a one-patch cache (many batches, patches
//! evicted and read again) give byte-identical height EXRs, colour PNGs, metrics and
//! manifest to the default budget and to `--whole-mosaic`.

use crate::common;

use clap::Parser;
use common::Synthetic;
use deocclude::manifest::{self, StageManifest, keys};
use deocclude::raster::{self, Gray16Image};
use image::Luma;
use std::path::Path;

fn texture(x: u32, y: u32) -> [u8; 3] {
    let v = ((x * 7 + y * 13) % 31) as u8;
    if (x / 4 + y / 6).is_multiple_of(2) {
        [90 + v, 100 + (x % 5) as u8 * 9, 80 + v / 2]
    } else {
        [40 + v / 2, 60, 120 + v]
    }
}

fn terrain(x: u32, y: u32) -> f32 {
    // A quay step between two levels and a gentle slope.
    (if y < 70 { 3.0 } else { 0.5 }) + 0.01 * x as f32 + 0.2 * (0.3 * x as f32).sin()
}

fn disc(x: u32, y: u32, cx: i64, cy: i64, r: i64) -> bool {
    (x as i64 - cx).pow(2) + (y as i64 - cy).pow(2) <= r * r
}

/// Instance id of a global pixel: touching occluders with different ids (split when
/// both reach ground), one enclosed by another (kept whole), a vessel on the step.
fn instance(x: u32, y: u32) -> u16 {
    if disc(x, y, 40, 36, 10) {
        if x < 40 { 1 } else { 2 }
    } else if disc(x, y, 96, 30, 3) {
        3
    } else if disc(x, y, 96, 30, 9) {
        4
    } else if (62..78).contains(&y) && (20..110).contains(&x) {
        5
    } else if disc(x, y, 120, 110, 6) || disc(x, y, 10, 118, 4) {
        6
    } else {
        0
    }
}

fn files_under(dir: &Path) -> Vec<String> {
    let mut out = vec![];
    for sub in ["", "color", "height"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() {
                let name = e.file_name().to_string_lossy().into_owned();
                out.push(if sub.is_empty() {
                    name
                } else {
                    format!("{sub}/{name}")
                });
            }
        }
    }
    out.sort();
    out
}

#[test]
fn streamed_outputs_are_byte_identical_under_a_tiny_budget() {
    let dir = tempfile::tempdir().unwrap();
    let mask = |x: u32, y: u32| instance(x, y) != 0;
    let s = Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 128,
        height: 128,
        color: &texture,
        z: &terrain,
        mask: &mask,
    };
    let (sc, mk) = s.write(dir.path());
    let grid = s.grid();
    // segment's instance ids, and masks that disagree in the overlaps: odd patches also
    // mark a few pixels near their north-west corner, which a neighbour owns.
    let mut mm: StageManifest =
        serde_json::from_slice(&std::fs::read(mk.join(manifest::MANIFEST_FILE)).unwrap()).unwrap();
    for p in &mut mm.patches {
        let (row, col) = (
            p.id[1..4].parse::<u32>().unwrap(),
            p.id[5..8].parse::<u32>().unwrap(),
        );
        let (ox, oy) = grid.patch_origin_px(row, col);
        let (ox, oy) = (ox as u32, oy as u32);
        let n = grid.patch_size;
        let ids = Gray16Image::from_fn(n, n, |x, y| Luma([instance(ox + x, oy + y)]));
        let rel = format!("instances/{}.png", p.id);
        raster::write_png(&mk.join(&rel), &ids).unwrap();
        p.files.insert(keys::INSTANCES.to_string(), rel);
        if (row + col) % 2 == 1 {
            let path = mk.join(&p.files[keys::MASK]);
            let mut m = raster::read_gray8(&path).unwrap();
            for y in 2..6 {
                for x in 3..7 {
                    m.put_pixel(x, y, Luma([255]));
                }
            }
            raster::write_png(&path, &m).unwrap();
        }
    }
    deocclude::fsx::write_json_atomic(&mk.join(manifest::MANIFEST_FILE), &mm).unwrap();

    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut a: Vec<String> = [
            "inpaint",
            "--scene",
            sc.to_str().unwrap(),
            "--masks",
            mk.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--truth",
            sc.to_str().unwrap(),
            "--guide-height",
            "--step-split",
            "1.0",
            "--quiet",
            "--jobs",
            "2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.extend(extra.iter().map(|s| s.to_string()));
        let o = inpaint::run_args(&inpaint::Args::parse_from(&a)).unwrap();
        (out, o)
    };
    let (reference, r) = run("whole", &["--whole-mosaic"]);
    assert!(r.stream.is_none());
    assert_eq!(r.stats.components, 6, "{:?}", r.stats);
    let (default, d) = run("default", &[]);
    let (tiny, t) = run(
        "tiny",
        &["--max-window-pixels", "900", "--cache-patches", "1"],
    );
    let (ds, ts) = (d.stream.unwrap(), t.stream.unwrap());
    eprintln!("default: {ds:?}\ntiny: {ts:?}");
    // The default budget holds this scene in one batch per pass; the tiny one cuts it
    // into many, has components over it, and with one patch cached reads patches again.
    assert_eq!((ds.height_batches, ds.color_batches), (1, 1));
    assert!(ts.height_batches >= 5 && ts.over_budget > 0, "{ts:?}");
    assert_eq!(ts.max_held, 1, "{ts:?}");
    assert!(
        ts.max_fill_px <= 900 || ts.max_fill_px <= ts.largest_crop_px,
        "{ts:?}"
    );
    assert!(ds.max_held <= 4, "{ds:?}");
    assert!(ts.decodes > ds.decodes, "{ts:?} vs {ds:?}");

    let names = files_under(&reference);
    assert_eq!(names.len(), 2 + 2 * grid.patch_count(), "{names:?}");
    for other in [&default, &tiny] {
        assert_eq!(files_under(other), names);
        for f in &names {
            let (a, b) = (
                std::fs::read(reference.join(f)).unwrap(),
                std::fs::read(other.join(f)).unwrap(),
            );
            assert!(
                a == b,
                "{f} differs between {} and {}",
                reference.display(),
                other.display()
            );
        }
    }
    // The comparison means something: the fill changed the masked pixels.
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(reference.join("metrics.json")).unwrap()).unwrap();
    assert!(m["mean"]["masked_pixels"].as_u64().unwrap() > 2000, "{m}");
    assert!(m["mean"]["height_rmse_m"].as_f64().unwrap() > 0.0, "{m}");
}
