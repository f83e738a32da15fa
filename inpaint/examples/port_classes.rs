//! Per-class figures of an `inpaint` run on a generated port (the measurements of
//! docs/inpaint.md, "Built steps"): height RMSE inside the true footprints of cars,
//! containers and vessels; under each vessel the fraction of hull pixels whose colour is
//! nearer the quay's than the water's (/work/shared/notes/quality-metrics.md) and the
//! distance between the filled and the true quay edge inside the mask; and a crop PNG of
//! the worst vessel (input, ours, truth: colour above, height below).
//!
//! cargo run --release -p inpaint --example port_classes -- \
//!     out/demo/input/port.json out/demo/scene out/demo/masks out/demo/inpainted \
//!     out/demo/truth [crop.png]

#![allow(clippy::needless_range_loop)]

use deocclude::manifest::{MANIFEST_FILE, Scene, StageManifest, keys};
use deocclude::{fsx, mosaic, raster};
use deocclude_tests::port::{Kind, PortModel};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

struct Layers {
    w: usize,
    h: usize,
    rgb: Vec<[u8; 3]>,
    height: Vec<f32>,
}

/// The global mosaic (owner rule) of a stage's colour and height files.
fn layers(sc: &Scene, dir: &Path, files: &dyn Fn(usize) -> (String, String)) -> Layers {
    let g = &sc.manifest.grid;
    let (w, h) = g.global_size();
    let (w, h) = (w as usize, h as usize);
    let n = sc.manifest.patches.len();
    let imgs: Vec<_> = (0..n)
        .map(|i| {
            let (c, hh) = files(i);
            (
                raster::read_rgb(&dir.join(c)).unwrap(),
                raster::read_exr(&dir.join(hh)).unwrap(),
            )
        })
        .collect();
    let mut out = Layers {
        w,
        h,
        rgb: vec![[0; 3]; w * h],
        height: vec![f32::NAN; w * h],
    };
    for p in 0..w * h {
        let (i, x, y) = mosaic::locate(g, (p % w) as i64, (p / w) as i64).unwrap();
        out.rgb[p] = imgs[i].0.get_pixel(x, y).0;
        out.height[p] = imgs[i].1.get(x, y);
    }
    out
}

fn stage_files(dir: &Path) -> StageManifest {
    fsx::read_json(&dir.join(MANIFEST_FILE)).unwrap()
}

fn dilate(w: usize, h: usize, m: &[bool], r: i64) -> Vec<bool> {
    let mut rows = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (
                (x as i64 - r).max(0) as usize,
                ((x as i64 + r) as usize).min(w - 1),
            );
            rows[y * w + x] = (a..=b).any(|xx| m[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (
                (y as i64 - r).max(0) as usize,
                ((y as i64 + r) as usize).min(h - 1),
            );
            out[y * w + x] = (a..=b).any(|yy| rows[yy * w + x]);
        }
    }
    out
}

fn main() {
    let a: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    assert!(
        a.len() >= 5,
        "usage: port.json scene masks inpainted truth [crop.png]"
    );
    let model = PortModel::from_json(&a[0]).unwrap();
    let sc = Scene::open(&a[1]).unwrap();
    let g = sc.manifest.grid;
    let input = layers(&sc, &a[1], &|i| {
        let f = &sc.manifest.patches[i].files;
        (f.color.clone(), f.height.clone())
    });
    let inp = stage_files(&a[3]);
    let ours = layers(&sc, &a[3], &|i| {
        let f = &inp.patches[i].files;
        (f[keys::COLOR].clone(), f[keys::HEIGHT].clone())
    });
    let tr = Scene::open(&a[4]).unwrap();
    let truth = layers(&tr, &a[4], &|i| {
        let f = &tr.manifest.patches[i].files;
        (f.color.clone(), f.height.clone())
    });
    let mm = stage_files(&a[2]);
    let mimgs: Vec<_> = mm
        .patches
        .iter()
        .map(|p| raster::read_gray8(&a[2].join(&p.files[keys::MASK])).unwrap())
        .collect();
    let (w, h) = (ours.w, ours.h);
    let dx = sc.manifest.origin[0] - model.params.origin[0];
    let dy = sc.manifest.origin[1] - model.params.origin[1];
    // Per pixel: occluder index (footprint), shadow, mask.
    let mut occ = vec![u32::MAX; w * h];
    let mut shadow = vec![false; w * h];
    let mut mask = vec![false; w * h];
    for p in 0..w * h {
        let (i, x, y) = mosaic::locate(&g, (p % w) as i64, (p / w) as i64).unwrap();
        let e = &sc.manifest.patches[i];
        let wx = e.x0 + dx + (x as f64 + 0.5) * g.gsd;
        let wy = e.y0 + dy - (y as f64 + 0.5) * g.gsd;
        if let Some(o) = model.occluder_at(wx, wy) {
            occ[p] = model.occluders.iter().position(|q| q.id == o.id).unwrap() as u32;
        } else {
            shadow[p] = model.is_shadow(wx, wy);
        }
        mask[p] = mimgs[i].get_pixel(x, y).0[0] >= 128;
    }
    for kind in [Kind::Car, Kind::Container, Kind::Vessel] {
        let (mut se, mut n, mut worst) = (0.0f64, 0usize, 0.0f64);
        for p in 0..w * h {
            if occ[p] != u32::MAX
                && model.occluders[occ[p] as usize].kind == kind
                && ours.height[p].is_finite()
                && truth.height[p].is_finite()
            {
                let d = (ours.height[p] - truth.height[p]) as f64;
                se += d * d;
                n += 1;
                worst = worst.max(d.abs());
            }
        }
        println!(
            "{:9}: height RMSE {:.4} m, worst {:.3} m over {n} px",
            kind.as_str(),
            (se / n.max(1) as f64).sqrt(),
            worst
        );
    }
    let blocked = dilate(
        w,
        h,
        &(0..w * h)
            .map(|p| occ[p] != u32::MAX || shadow[p])
            .collect::<Vec<_>>(),
        5,
    );
    let mut worst_vessel: Option<(f64, usize)> = None;
    let (mut wrong_all, mut hull_all) = (0usize, 0usize);
    for (k, o) in model.occluders.iter().enumerate() {
        if o.kind != Kind::Vessel {
            continue;
        }
        let hull: Vec<bool> = occ.iter().map(|&v| v == k as u32).collect();
        let nh = hull.iter().filter(|&&b| b).count();
        if nh == 0 {
            continue;
        }
        let ring_r = (2.0 / g.gsd).round() as i64;
        let big = dilate(w, h, &hull, ring_r);
        let mut ring_h: Vec<f32> = (0..w * h)
            .filter(|&p| big[p] && !blocked[p] && truth.height[p].is_finite())
            .map(|p| truth.height[p])
            .collect();
        ring_h.sort_by(f32::total_cmp);
        let q = |f: f64| ring_h[((ring_h.len() - 1) as f64 * f) as usize];
        let mid = 0.5 * (q(0.05) + q(0.95));
        let (mut sum, mut cnt) = ([[0.0f64; 3]; 2], [0usize; 2]);
        for p in 0..w * h {
            if big[p] && !blocked[p] && truth.height[p].is_finite() {
                let l = (truth.height[p] >= mid) as usize;
                for c in 0..3 {
                    sum[l][c] += truth.rgb[p][c] as f64;
                }
                cnt[l] += 1;
            }
        }
        let mean = |l: usize| sum[l].map(|s| s / cnt[l].max(1) as f64);
        let (water, quay) = (mean(0), mean(1));
        let d2 =
            |a: [u8; 3], b: [f64; 3]| (0..3).map(|c| (a[c] as f64 - b[c]).powi(2)).sum::<f64>();
        let wrong = (0..w * h)
            .filter(|&p| hull[p] && d2(ours.rgb[p], quay) < d2(ours.rgb[p], water))
            .count();
        let wrong_in = (0..w * h)
            .filter(|&p| hull[p] && d2(input.rgb[p], quay) < d2(input.rgb[p], water))
            .count();
        wrong_all += wrong;
        hull_all += nh;
        // The quay edge inside the mask near the hull: filled vs true level boundary.
        let near = dilate(w, h, &hull, 10);
        let region: Vec<bool> = (0..w * h).map(|p| near[p] && mask[p]).collect();
        let edges = |hs: &[f32]| -> Vec<(f64, f64)> {
            let mut e = vec![];
            for p in 0..w * h {
                if !region[p] || !hs[p].is_finite() {
                    continue;
                }
                let (x, y) = (p % w, p / w);
                for qn in [p + 1, p + w] {
                    if (qn == p + 1 && x + 1 >= w) || (qn == p + w && y + 1 >= h) {
                        continue;
                    }
                    if region[qn] && hs[qn].is_finite() && ((hs[p] >= mid) != (hs[qn] >= mid)) {
                        let (qx, qy) = (qn % w, qn / w);
                        e.push((0.5 * (x + qx) as f64, 0.5 * (y + qy) as f64));
                    }
                }
            }
            e
        };
        let (et, eo) = (edges(&truth.height), edges(&ours.height));
        let far = |from: &[(f64, f64)], to: &[(f64, f64)]| {
            let ds: Vec<f64> = from
                .iter()
                .map(|a| {
                    to.iter()
                        .map(|b| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt())
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            let max = ds.iter().copied().fold(0.0, f64::max);
            let mean = ds.iter().sum::<f64>() / ds.len().max(1) as f64;
            (max, mean)
        };
        let (o2t, t2o) = (far(&eo, &et), far(&et, &eo));
        let (mut se, mut n) = (0.0, 0);
        for p in 0..w * h {
            if hull[p] && ours.height[p].is_finite() && truth.height[p].is_finite() {
                se += ((ours.height[p] - truth.height[p]) as f64).powi(2);
                n += 1;
            }
        }
        let rmse = (se / n.max(1) as f64).sqrt();
        println!(
            "vessel {}: {nh} hull px, height RMSE {rmse:.4} m, quay-like {:.2} % (input {:.1} %), \
             edge in mask: {} true / {} ours edge points, ours→truth max {:.2} mean {:.2} px, \
             truth→ours max {:.2} mean {:.2} px (levels split at {mid:.2} m)",
            o.id,
            100.0 * wrong as f64 / nh as f64,
            100.0 * wrong_in as f64 / nh as f64,
            et.len(),
            eo.len(),
            o2t.0,
            o2t.1,
            t2o.0,
            t2o.1
        );
        let score = wrong as f64 / nh as f64 + rmse;
        if worst_vessel.is_none_or(|(s, _)| score > s) {
            worst_vessel = Some((score, k));
        }
    }
    println!(
        "vessels: quay-like {:.2} % of {hull_all} hull px",
        100.0 * wrong_all as f64 / hull_all.max(1) as f64
    );
    if let (Some(path), Some((_, k))) = (a.get(5), worst_vessel) {
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        for p in 0..w * h {
            if occ[p] == k as u32 {
                let (x, y) = (p % w, p / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
        }
        let m = 40;
        let (x0, y0) = (x0.saturating_sub(m), y0.saturating_sub(m));
        let (x1, y1) = ((x1 + m).min(w - 1), (y1 + m).min(h - 1));
        let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
        let (lo, hi) = (-1.0f32, 4.0f32);
        let mut img = RgbImage::new(3 * cw as u32, 2 * ch as u32);
        for (col, l) in [&input, &ours, &truth].iter().enumerate() {
            for y in 0..ch {
                for x in 0..cw {
                    let p = (y0 + y) * w + x0 + x;
                    img.put_pixel((col * cw + x) as u32, y as u32, Rgb(l.rgb[p]));
                    let v = ((l.height[p] - lo) / (hi - lo)).clamp(0.0, 1.0);
                    let v = if l.height[p].is_finite() {
                        (v * 255.0) as u8
                    } else {
                        0
                    };
                    img.put_pixel((col * cw + x) as u32, (ch + y) as u32, Rgb([v, v, v]));
                }
            }
        }
        raster::write_png(Path::new(path), &img).unwrap();
        println!(
            "crop of vessel {} written to {}",
            model.occluders[k].id,
            path.display()
        );
    }
}
