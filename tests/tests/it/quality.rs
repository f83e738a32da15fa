//! Per-class quality on the small `quality` port (one of every hard case of issue 16),
//! with the stages' default flags, through `deocclude_tests::quality`; and the Rust Canny
//! behind the edge F1 against OpenCV's, bit for bit.
//!
//! The thresholds are today's level, each a little below what the code achieved when
//! they were written (figures in `docs/quality.md`), so a regression fails and nothing
//! fails in silence. The targets are in the comments: raise a threshold to its
//! target when the work that reaches it lands.

use crate::common;
use common::*;
use deocclude_tests::port::{PortParams, Preset, texel_colors};
use deocclude_tests::quality::{self, Quality, canny};
use std::process::Command;

// The ground sampling distance the figures are measured at.
const GSD_M: f64 = 0.1;
// Measured at 10 cm with the default flags (docs/quality.md, "Session 7" and "The pier
// kept"): vehicle 0.016 m, container 0.005 m, vessel 0.106 m (0.162-0.182 m while segment
// masked the pier with the boat at it and the pier was filled as water; the flush hull
// alone 0.10 m). Target of issue 16: ≤ 0.05 m for every class.
const VEHICLE_HEIGHT_RMSE_MAX_M: f64 = 0.04;
const CONTAINER_HEIGHT_RMSE_MAX_M: f64 = 0.05;
const VESSEL_HEIGHT_RMSE_MAX_M: f64 = 0.13;
// Colour PSNR inside the footprints: at least this many dB above the input (measured 9.5
// or more for every class).
const PSNR_GAIN_MIN_DB: f64 = 8.0;
// Against OpenCV Telea on the same masks, when cv2 is installed: measured +0.9 dB
// (container) to +12.4 dB (vessel). Target: Telea + 1 dB for every class.
const PSNR_OVER_TELEA_MIN_DB: f64 = 0.5;
// Texture ratio of the fill inside the footprints: measured 0.51 (container) to 1.00
// (vehicle, vessel). Target 0.7-1.4 for every class.
const TEXTURE_RATIO_RANGE: (f64, f64) = (0.4, 1.5);
// Shadow-only pixels (truth shadow outside every true footprint, showing the clean ground
// in the input): fraction whose height changed in inpainted/, measured 0.002 (0.006 before
// segment's per-object decisions kept the loading dock, 0.037 before the pixels where the
// input shows the occluder's own wall triangles past its footprint polygon were left out of
// the region, 0.21 before the keep-surface rule); 0.0 % in the report since segment keeps
// the pier (what was left lay beside the boat at it, removed with the pier). Target 0:
// bit-identical.
const SHADOW_HEIGHTS_CHANGED_MAX: f64 = 0.005;
// The same in the final mesh, counting moves of more than 1 mm (a kept vertex never moves,
// but a triangle with a moved corner re-interpolates a kept pixel): measured 0.009 (0.116
// before remesh moved vertices only where the inpainted height changed).
const SHADOW_HEIGHTS_MOVED_FINAL_MAX: f64 = 0.015;
// Shadow-only colour PSNR, measured 25.2 dB (21.3 before relighting walked the layer's
// lit ring instead of leaving every pixel as bright as the lit ground alone, which left
// white lines inside shadows dark; 19.0 before the lit reference and segment's sun from
// its shadows). Target ≥ 22 dB.
const SHADOW_PSNR_MIN_DB: f64 = 24.0;
// Shadow-only texture ratio, measured 0.87 (0.71 before the lit ring). Target 0.8-1.25.
const SHADOW_TEXTURE_RATIO_RANGE: (f64, f64) = (0.8, 1.25);
// Vessels: hull pixels of the wrong surface, measured 0.014. Target ≤ 0.02.
const VESSEL_WRONG_SURFACE_MAX: f64 = 0.02;
// Vessels: mean distance of the hidden quay edge from the truth, measured 0.00 px since
// segment keeps the pier (4.0-6.05 px while the pier's 51 edge pixels under the small boat
// went with it). Target ≤ 1 px.
const QUAY_EDGE_MEAN_MAX_PX: f64 = 0.5;
// Edge F1 inside the footprints eroded 3 px: measured 0.11 (container), 0.49 (vehicle),
// 0.98 (vessel). Target ≥ 0.5.
const EDGE_F1_MIN: f64 = 0.08;
// The occluder mask (less its shadow extension) against the true footprints: measured
// 0.825 (0.80 while the pier went with the boat, 0.55 before segment's per-object
// decisions kept the warehouse and the dock).
const OCCLUDER_IOU_MIN: f64 = 0.78;

fn fig(q: &Quality, region: &str, method: &str) -> quality::Figures {
    q.get(region, method)
        .unwrap_or_else(|| panic!("no {region}/{method} in quality.json"))
        .clone()
}

#[test]
fn every_class_is_scored_on_the_hard_port_with_default_flags() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // At 10 cm (a quarter of the pixels of 5 cm) the pipeline stays well under two minutes
    // in the dev profile; the figures below were measured at this resolution.
    prepare_preset(d, "quality", 400, Some(GSD_M));
    let stages = Stages {
        segment: vec![bin("segment").display().to_string(), "--quiet".into()],
        inpaint: vec![bin("inpaint").display().to_string(), "--quiet".into()],
    };
    pipeline(d, &stages);
    // OpenCV Telea on the same masks, when cv2 is there; the report then scores it too.
    let telea = python_has(&["cv2", "numpy"]);
    if telea {
        run_ok(
            Command::new(python())
                .arg(root().join("examples/opencv_inpaint.py"))
                .arg("--scene")
                .arg(d.join("scene"))
                .arg("--masks")
                .arg(d.join("masks"))
                .arg("--out")
                .arg(d.join("telea"))
                .arg("--quiet"),
        );
        run_ok(Command::new(bin("report")).arg("--run").arg(d));
    } else {
        deocclude::testkit::skip(
            "every_class_is_scored_on_the_hard_port_with_default_flags (Telea part)",
            "the Python environment lacks cv2/numpy (make setup)",
        );
    }
    let q: Quality = deocclude::fsx::read_json(&d.join(quality::QUALITY_FILE)).unwrap();
    eprintln!("{}", quality::table::markdown(&q));
    for c in ["vehicle", "container", "vessel"] {
        let r = &q.regions[c];
        assert!(
            r.pixels > 0 && r.instances > 0,
            "no {c} in the quality port"
        );
    }
    assert!(
        q.regions["vessel"].instances >= 2,
        "the vessel and the boat at the pier"
    );
    assert!(
        // At 10 cm the flush hull hides about 25 m of the quay's edge (248 px) and the small
        // boat 5 m of its pier's (51 px).
        q.regions["vessel"].hidden_quay_edge_px.unwrap_or(0) > 250,
        "the berthed hull hides the quay edge: {:?} edge pixels under it",
        q.regions["vessel"].hidden_quay_edge_px
    );
    assert!(q.regions["shadows"].pixels > 1000);

    for (c, max) in [
        ("vehicle", VEHICLE_HEIGHT_RMSE_MAX_M),
        ("container", CONTAINER_HEIGHT_RMSE_MAX_M),
        ("vessel", VESSEL_HEIGHT_RMSE_MAX_M),
    ] {
        let before = fig(&q, c, "before");
        let ours = fig(&q, c, "ours");
        let fin = fig(&q, c, "final_mesh");
        let h = ours.height_rmse_m.unwrap();
        assert!(h <= max, "{c}: height RMSE {h} m > {max} m");
        let hf = fin.height_rmse_m.unwrap();
        assert!(hf <= h + 0.05, "{c}: final mesh {hf} m vs inpainted {h} m");
        let (pb, po) = (before.color_psnr_db, ours.color_psnr_db);
        assert!(
            po >= pb + PSNR_GAIN_MIN_DB,
            "{c}: PSNR {po} dB vs {pb} before"
        );
        let t = ours.texture_ratio.unwrap();
        assert!(
            (TEXTURE_RATIO_RANGE.0..=TEXTURE_RATIO_RANGE.1).contains(&t),
            "{c}: texture ratio {t}"
        );
        let e = ours.edge_f1.unwrap_or(0.0);
        assert!(e >= EDGE_F1_MIN, "{c}: edge F1 {e}");
        if telea {
            let pt = fig(&q, c, "telea").color_psnr_db;
            assert!(
                po >= pt + PSNR_OVER_TELEA_MIN_DB,
                "{c}: PSNR {po} dB vs Telea {pt} dB"
            );
        }
    }
    let v = fig(&q, "vessel", "ours");
    let ws = v.wrong_surface_frac.unwrap();
    assert!(ws <= VESSEL_WRONG_SURFACE_MAX, "wrong surface {ws}");
    let qe = v.quay_edge_mean_px.expect("no quay-edge error measured");
    assert!(
        qe <= QUAY_EDGE_MEAN_MAX_PX,
        "hidden quay edge off by {qe} px"
    );

    let s = fig(&q, "shadows", "ours");
    let ch = s.heights_changed_frac.unwrap();
    assert!(
        ch <= SHADOW_HEIGHTS_CHANGED_MAX,
        "shadow heights changed: {ch}"
    );
    let mv = fig(&q, "shadows", "final_mesh").heights_moved_frac.unwrap();
    assert!(
        mv <= SHADOW_HEIGHTS_MOVED_FINAL_MAX,
        "shadow heights moved in the final mesh: {mv}"
    );
    assert!(
        s.color_psnr_db >= SHADOW_PSNR_MIN_DB,
        "shadow PSNR {}",
        s.color_psnr_db
    );
    let (lo, hi) = SHADOW_TEXTURE_RATIO_RANGE;
    let tr = s.texture_ratio.expect("shadow texture ratio");
    assert!((lo..=hi).contains(&tr), "shadow texture ratio {tr}");
    // The input itself leaves every shadow height as it is.
    assert_eq!(fig(&q, "shadows", "before").heights_changed_frac, Some(0.0));
    let m = q.masks.as_ref().expect("mask scores");
    assert!(
        m.occluder_iou >= OCCLUDER_IOU_MIN,
        "occluder IoU {}",
        m.occluder_iou
    );
    // The report shows the table and a crop of the worst object of every class.
    let html = std::fs::read_to_string(d.join("report/index.html")).unwrap();
    assert!(html.contains("<table class=\"q\">"));
    for c in ["vehicle", "container", "vessel"] {
        assert!(
            d.join(format!("report/worst-{c}.png")).is_file(),
            "worst-{c}.png"
        );
    }
}

/// Test images: the port's clean texture over markings, noise with blocks, a disc on a
/// ramp.
fn test_images() -> Vec<(String, Vec<[u8; 3]>, usize, usize)> {
    let p = PortParams::preset(Preset::Quality, 1);
    let m = deocclude_tests::port::PortModel::layout(&p).unwrap();
    let (w, h) = (240usize, 180usize);
    let mut out = vec![];
    let qe = m.ground.quay_edge_y;
    for (name, x0, y0) in [("quay", 20.0, qe + 9.0), ("road", 5.0, qe + 16.0)] {
        let img = (0..w * h)
            .map(|i| {
                let (c, r) = ((i % w) as f64, (i / w) as f64);
                texel_colors(&m, x0 + (c + 0.5) * 0.05, y0 - (r + 0.5) * 0.05).1
            })
            .collect();
        out.push((name.to_string(), img, w, h));
    }
    let mut s = 12345u64;
    let noise = (0..w * h)
        .map(|i| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let n = (s >> 58) as u8;
            let block = if (i % w / 30 + i / w / 30) % 2 == 0 {
                60
            } else {
                170
            };
            [block + n, block.saturating_sub(n), block / 2 + n]
        })
        .collect();
    out.push(("noise".into(), noise, w, h));
    let disc = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let r = ((x - 100.0).powi(2) + (y - 80.0).powi(2)).sqrt();
            let v = if r < 50.0 { 200.0 } else { x * 0.8 };
            [v as u8, (v * 0.7) as u8, 40]
        })
        .collect();
    out.push(("disc".into(), disc, w, h));
    out
}

#[test]
fn canny_matches_opencv_bit_for_bit() {
    if !python_has(&["cv2", "numpy"]) {
        deocclude::testkit::skip(
            "canny_matches_opencv_bit_for_bit",
            "the Python environment lacks cv2/numpy (make setup)",
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut ours = vec![];
    for (name, img, w, h) in test_images() {
        let rgb = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
            image::Rgb(img[y as usize * w + x as usize])
        });
        rgb.save(tmp.path().join(format!("{name}.png"))).unwrap();
        let gray = canny::Gray {
            w,
            h,
            data: img.iter().map(|&p| canny::cv_gray(p)).collect(),
        };
        ours.push((name, canny::edges(&gray), w, h));
    }
    let code = "import cv2, sys, glob\n\
        for f in sys.argv[1:]:\n\
        \x20   g = cv2.cvtColor(cv2.imread(f, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)\n\
        \x20   e = cv2.Canny(cv2.GaussianBlur(g, (3, 3), 0), 40, 100)\n\
        \x20   cv2.imwrite(f[:-4] + '.edges.png', e)\n";
    let mut cmd = Command::new(python());
    cmd.arg("-c").arg(code);
    for (name, ..) in &ours {
        cmd.arg(tmp.path().join(format!("{name}.png")));
    }
    run_ok(&mut cmd);
    for (name, e, w, h) in ours {
        let cv = image::open(tmp.path().join(format!("{name}.edges.png")))
            .unwrap()
            .to_luma8();
        assert_eq!((cv.width() as usize, cv.height() as usize), (w, h));
        let n_cv = cv.as_raw().iter().filter(|&&v| v != 0).count();
        let differ = (0..w * h)
            .filter(|&i| (cv.as_raw()[i] != 0) != (e[i] == 1))
            .count();
        assert!(n_cv > 50, "{name}: OpenCV found only {n_cv} edge pixels");
        assert_eq!(
            differ, 0,
            "{name}: {differ} of {n_cv} edge pixels differ from OpenCV"
        );
    }
}
