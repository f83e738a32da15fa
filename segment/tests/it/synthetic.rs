//! The height backend, the refinements and the merge on synthetic scenes with known truth.

use crate::common;

use common::{BoxObj, ShadowFigures, Synth, args, gray_bits, iou};
use deocclude::grid::Bounds;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::raster;

fn synth() -> Synth {
    Synth {
        boxes: vec![
            BoxObj::car(4.0, 6.4, true),
            // Straddles the east edge of patch r000c000 (x = 12.8 m).
            BoxObj::car(12.8, 7.0, true),
            BoxObj::car(20.0, 4.0, false),
            // A container.
            BoxObj {
                x0: 16.0,
                y0: 8.5,
                x1: 22.1,
                y1: 11.0,
                h: 2.6,
            },
            BoxObj::car(8.5, 3.0, false),
            BoxObj::car(3.0, 10.5, false),
        ],
        sun: (135.0, 35.0),
        ramp: 0.2,
        shadow_factor: 0.5,
    }
}

fn bounds() -> Bounds {
    Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: 25.6,
        max_y: 12.8,
    }
}

/// Laplace (harmonic) fill of `mask` pixels from the values around them, Gauss-Seidel with
/// over-relaxation.
fn harmonic_fill(h: &mut [f64], w: usize, mask: &[bool]) {
    let idx: Vec<usize> = (0..h.len()).filter(|&i| mask[i]).collect();
    let hh = h.len() / w;
    for _ in 0..4000 {
        let mut change: f64 = 0.0;
        for &i in &idx {
            let (x, y) = (i % w, i / w);
            let mut s = 0.0;
            let mut n = 0.0;
            for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < hh {
                    s += h[ny as usize * w + nx as usize];
                    n += 1.0;
                }
            }
            let v = h[i] + 1.8 * (s / n - h[i]);
            change = change.max((v - h[i]).abs());
            h[i] = v;
        }
        if change < 1e-7 {
            break;
        }
    }
}

#[test]
fn height_backend_footprints_match_truth() {
    let dir = tempfile::tempdir().unwrap();
    let s = synth();
    let m = s.write_scene(&dir.path().join("scene"), bounds(), 0.1, 128, 0.5);
    let out = dir.path().join("masks");
    let a = args(
        &dir.path().join("scene"),
        &out,
        &[
            "--ground-window",
            "8",
            "--no-grow",
            "--no-shadow",
            "--dilate",
            "1",
        ],
    );
    let sum = segment::run_args(&a).unwrap();
    assert_eq!(sum.objects, 6, "{sum:?}");
    for (i, p) in m.patches.iter().enumerate() {
        let (occ, _) = s.truth(&m, i);
        let got = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        let v = iou(&got, &occ);
        eprintln!("patch {}: footprint IoU {v:.3}", p.id);
        assert!(v >= 0.85, "patch {}: IoU {v}", p.id);
    }
}

#[test]
fn straddling_car_is_one_whole_mask_in_both_patches() {
    let dir = tempfile::tempdir().unwrap();
    let s = synth();
    let m = s.write_scene(&dir.path().join("scene"), bounds(), 0.1, 128, 0.5);
    let out = dir.path().join("masks");
    segment::run_args(&args(
        &dir.path().join("scene"),
        &out,
        &["--ground-window", "8", "--no-shadow"],
    ))
    .unwrap();
    let sm = StageManifest::open(&out, "masks", Some(&m)).unwrap();
    let g = m.grid;
    let mut inst = vec![];
    let mut masks = vec![];
    for p in &m.patches {
        inst.push(raster::read_gray16(&sm.file(&out, &p.id, keys::INSTANCES).unwrap()).unwrap());
        masks.push(raster::read_gray8(&sm.file(&out, &p.id, keys::MASK).unwrap()).unwrap());
    }
    // Every global pixel seen by several patches has the same mask value and id in all.
    let (gw, gh) = g.global_size();
    let mut compared = 0;
    for gr in 0..gh as i64 {
        for gc in 0..gw as i64 {
            let mut seen: Option<(u8, u16)> = None;
            for (pi, p) in m.patches.iter().enumerate() {
                let (ox, oy) = g.patch_origin_px(p.row, p.col);
                let (x, y) = (gc - ox as i64, gr - oy as i64);
                if x < 0 || y < 0 || x >= 128 || y >= 128 {
                    continue;
                }
                let v = (
                    masks[pi].get_pixel(x as u32, y as u32).0[0],
                    inst[pi].get_pixel(x as u32, y as u32).0[0],
                );
                match seen {
                    None => seen = Some(v),
                    Some(s) => {
                        assert_eq!(s, v, "global pixel ({gc}, {gr}) differs between patches");
                        compared += 1;
                    }
                }
            }
        }
    }
    assert!(compared > 10_000);
    // The straddling car: all its truth pixels are masked in both patches that see them,
    // under a single id.
    let car = s.boxes[1];
    for pi in [0usize, 1] {
        let (occ, _) = s.truth(&m, pi);
        let p = &m.patches[pi];
        let mut ids = std::collections::BTreeSet::new();
        let mut n = 0;
        for (k, &o) in occ.iter().enumerate() {
            let (x, y) = ((k % 128) as u32, (k / 128) as u32);
            let wx = p.x0 + (x as f64 + 0.5) * g.gsd;
            if !o || !(car.x0..=car.x1).contains(&wx) || wx < 10.0 {
                continue;
            }
            assert_eq!(
                masks[pi].get_pixel(x, y).0[0],
                255,
                "patch {} pixel {x},{y}",
                p.id
            );
            ids.insert(inst[pi].get_pixel(x, y).0[0]);
            n += 1;
        }
        assert!(n > 300, "patch {} sees {n} car pixels", p.id);
        assert_eq!(ids.len(), 1, "patch {}: ids {ids:?}", p.id);
    }
    // Patch r000c000 lists its three cars and the west half of the straddling one.
    let det: Vec<serde_json::Value> =
        deocclude::fsx::read_json(&out.join("detections/r000c000.json")).unwrap();
    assert_eq!(det.len(), 4, "{det:?}");
}

#[test]
fn grown_masks_reach_clean_ground_and_fill_well() {
    let dir = tempfile::tempdir().unwrap();
    let s = synth();
    let m = s.write_scene(&dir.path().join("scene"), bounds(), 0.1, 128, 0.5);
    let scene = Scene::open(&dir.path().join("scene")).unwrap();
    let mut rmse = vec![];
    for (flags, tag) in [
        (&["--ground-window", "8", "--no-shadow"][..], "grown"),
        (
            &[
                "--ground-window",
                "8",
                "--no-shadow",
                "--no-grow",
                "--dilate",
                "1",
            ][..],
            "tight",
        ),
    ] {
        let out = dir.path().join(tag);
        segment::run_args(&args(&dir.path().join("scene"), &out, flags)).unwrap();
        let (mut se, mut n, mut worst_border) = (0.0, 0usize, 0.0f64);
        for (pi, p) in m.patches.iter().enumerate() {
            let mask = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
            let hm = raster::read_exr(&scene.path(&p.files.height).unwrap()).unwrap();
            let (occ, _) = s.truth(&m, pi);
            let ground = |k: usize| {
                s.ground(
                    p.x0 + ((k % 128) as f64 + 0.5) * 0.1,
                    p.y0 - ((k / 128) as f64 + 0.5) * 0.1,
                )
            };
            // Border: unmasked pixels next to the mask, as a filler sees them.
            for k in 0..mask.len() {
                let (x, y) = ((k % 128) as i64, (k / 128) as i64);
                if mask[k] {
                    continue;
                }
                let next = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| {
                    let (nx, ny) = (x + dx, y + dy);
                    (0..128).contains(&nx)
                        && (0..128).contains(&ny)
                        && mask[(ny * 128 + nx) as usize]
                });
                if next {
                    worst_border = worst_border.max(hm.data[k] as f64 - ground(k));
                }
            }
            let mut h: Vec<f64> = hm.data.iter().map(|&v| v as f64).collect();
            harmonic_fill(&mut h, 128, &mask);
            for k in 0..mask.len() {
                if occ[k] {
                    se += (h[k] - ground(k)).powi(2);
                    n += 1;
                }
            }
        }
        let r = (se / n as f64).sqrt();
        eprintln!(
            "{tag}: worst border height above clean ground {worst_border:.3} m, fill RMSE {r:.4} m"
        );
        if tag == "grown" {
            assert!(
                worst_border <= 0.05,
                "border pixel {worst_border} m above the ground"
            );
            assert!(r <= 0.05, "RMSE {r}");
        }
        rmse.push(r);
    }
    assert!(
        rmse[1] > 4.0 * rmse[0],
        "tight masks should fill much worse: {rmse:?}"
    );
}

#[test]
fn shadows_are_found_and_the_sun_estimated() {
    let dir = tempfile::tempdir().unwrap();
    let s = synth();
    let m = s.write_scene(&dir.path().join("scene"), bounds(), 0.1, 128, 0.5);
    let out = dir.path().join("masks");
    let sum = segment::run_args(&args(
        &dir.path().join("scene"),
        &out,
        &["--ground-window", "8"],
    ))
    .unwrap();
    let sun = sum.sun.expect("sun estimated");
    let d = (sun.azimuth_deg - s.sun.0 + 540.0) % 360.0 - 180.0;
    eprintln!(
        "sun estimate az {:.1} el {:.1} (truth {:?})",
        sun.azimuth_deg, sun.elevation_deg, s.sun
    );
    // Measured 0.0° (elevation 34.0° for 35°).
    assert!(d.abs() <= 3.0, "azimuth off by {d}°");
    let rim = segment::dilate_radius("0.3m", 0.1).unwrap();
    let p_w = m.grid.patch_size as usize;
    let mut f = ShadowFigures::default();
    for (pi, p) in m.patches.iter().enumerate() {
        let (occ, sh) = s.truth(&m, pi);
        let got =
            gray_bits(&raster::read_gray8(&out.join(format!("shadow/{}.png", p.id))).unwrap());
        let mask = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        f.add(0..sh.len(), p_w, rim, &got, &mask, &occ, &sh);
    }
    eprintln!("{f}");
    f.check(0.95, 0.95);
}
