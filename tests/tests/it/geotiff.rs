//! GeoTIFF DSM + orthophoto through the pipeline (issue 8): the real Autzen DSM end to end,
//! synthetic GeoTIFFs of every layout with known values, and bad input. GDAL (through
//! rasterio) both writes the synthetic inputs and checks the outputs: same transform, same
//! CRS, samples outside the mask bit for bit. Tests that need rasterio or the shared data
//! skip through `deocclude::testkit::skip` without them (a failure under
//! `DEOCCLUDE_REQUIRE_ALL=1`).

use crate::common;
use common::*;
use deocclude::geotiff::{self, Samples};
use deocclude::layers::{MaskLayers, Role};
use deocclude::manifest::{MANIFEST_FILE, Scene, StageManifest, StagePatch, ToolInfo, keys};
use deocclude::mosaic;
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Luma};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether rasterio is there; the test is skipped when not.
fn rasterio() -> bool {
    python_or_skip(
        &["rasterio", "numpy"],
        "GDAL writes and checks the GeoTIFFs",
    )
}

/// Runs a Python snippet with arguments; returns its stdout, panicking with stderr on failure.
fn py(code: &str, args: &[&Path]) -> String {
    let out = run_ok(Command::new(python()).arg("-c").arg(code).args(args));
    String::from_utf8(out.stdout).unwrap()
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s.trim()).unwrap_or_else(|e| panic!("bad JSON {s:?}: {e}"))
}

/// Stderr of a failing stage run (it must fail, with one line).
fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "{cmd:?} should have failed");
    let e = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(e.lines().count(), 1, "not one line: {e}");
    assert!(!e.contains("panicked"), "{e}");
    e
}

/// The DSM-pixel mask of a scene rendered on the DSM's lattice: true where the owner
/// patch's mask is set.
fn dsm_mask(scene: &Path, masks: &Path) -> (Vec<Role>, u32, u32) {
    let sc = Scene::open(scene).unwrap();
    let m = &sc.manifest;
    let gr = m.georef.as_ref().unwrap();
    let mm = StageManifest::open(masks, "masks", Some(m)).unwrap();
    let layers: Vec<MaskLayers> = m
        .patches
        .iter()
        .map(|p| MaskLayers::read(&mm, masks, &p.id).unwrap())
        .collect();
    let g = m.grid;
    let (dc, dr) = (
        (g.x0 / g.gsd).round() as i64,
        (-g.y0 / g.gsd).round() as i64,
    );
    let mut out = vec![Role::Keep; gr.width as usize * gr.height as usize];
    for r in 0..gr.height as i64 {
        for c in 0..gr.width as i64 {
            if let Some((k, x, y)) = mosaic::locate(&g, c - dc, r - dr) {
                out[(r * gr.width as i64 + c) as usize] = layers[k].role(x, y);
            }
        }
    }
    (out, gr.width, gr.height)
}

/// How far above the highest border pixel of its masked region a pixel must stand to be
/// certainly off the fill's surface: the fill (harmonic, or the step-aware fill from one
/// level of the border) stays within the border's heights up to the solver's tolerance, so
/// it cannot land within the keep-surface rule's 2 cm of such a pixel (3 cm of margin).
const ABOVE_BORDER_M: f64 = inpaint::KEEP_SURFACE_M as f64 + 0.03;

/// Masked DSM pixels (`src` in feet, as the Autzen DSM) standing more than
/// [`ABOVE_BORDER_M`] above every unmasked 8-neighbour of their 8-connected masked region.
fn above_border(mask: &[bool], w: usize, h: usize, src: &geotiff::GeoTiff) -> Vec<bool> {
    let z = |i: usize| src.samples.get(i) * 0.3048;
    let mut region = vec![usize::MAX; w * h];
    let mut out = vec![false; w * h];
    for start in 0..w * h {
        if !mask[start] || region[start] != usize::MAX {
            continue;
        }
        let (mut members, mut stack, mut top) = (vec![], vec![start], f64::NEG_INFINITY);
        region[start] = start;
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            for (nx, ny) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy))) {
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let q = ny as usize * w + nx as usize;
                if !mask[q] {
                    if z(q).is_finite() && !src.is_nodata(src.samples.get(q)) {
                        top = top.max(z(q));
                    }
                } else if region[q] == usize::MAX {
                    region[q] = start;
                    stack.push(q);
                }
            }
        }
        for p in members {
            out[p] = top.is_finite() && z(p) > top + ABOVE_BORDER_M;
        }
    }
    out
}

/// rasterio's view of input and output: transform, CRS, dtype, nodata equal; with a mask
/// file (u8 per pixel), samples outside bit-identical and the count changed inside.
const COMPARE: &str = r#"
import sys, json, numpy as np, rasterio
a, b = rasterio.open(sys.argv[1]), rasterio.open(sys.argv[2])
x, y = a.read(), b.read()
r = {"transform": a.transform == b.transform, "crs": a.crs == b.crs,
     "crs_text": a.crs.to_string() if a.crs else None,
     "dtype": a.dtypes == b.dtypes, "nodata": bool((a.nodata == b.nodata) or
         (a.nodata is not None and b.nodata is not None and np.isnan(a.nodata) and np.isnan(b.nodata))),
     "size": (a.width, a.height, a.count) == (b.width, b.height, b.count)}
if len(sys.argv) > 3:
    m = np.fromfile(sys.argv[3], dtype=np.uint8).reshape(a.height, a.width).astype(bool)
    bits = lambda v: v.view(np.dtype(f"u{v.dtype.itemsize}"))
    same = (bits(x) == bits(y)).all(axis=0)
    r["masked"] = int(m.sum())
    r["outside_identical"] = bool(same[~m].all())
    r["inside_changed"] = int((~same[m]).sum())
    if a.count == 1:
        r["mean_change"] = float((y[0][m].astype(np.float64) - x[0][m]).mean())
print(json.dumps(r))
"#;

#[test]
fn autzen_dsm_and_ortho_through_the_pipeline() {
    let data = root().join("../shared/data/autzen-lot-north");
    if !data.is_dir() {
        deocclude::testkit::skip_current(&format!("{} is missing", data.display()));
        return;
    }
    let (dsm, ortho) = (data.join("dsm.tif"), data.join("ortho-naip-1ft.tif"));
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // The central parking lot (scene frame: metres east and north of the DSM's NW corner),
    // 263 × 154 DSM pixels, keeps the run short; remesh still writes the whole DSM.
    run_ok(
        stage("bev-render")
            .arg("--dsm")
            .arg(&dsm)
            .arg("--ortho")
            .arg(&ortho)
            .arg("--crs-wkt")
            .arg(data.join("autzen-srs.wkt"))
            .args(["--bounds", "40,-115,160,-45", "--patch-size", "256"])
            .arg("--out")
            .arg(d.join("scene")),
    );
    let sc = Scene::open(&d.join("scene")).unwrap();
    let m = &sc.manifest;
    let gr = m.georef.clone().unwrap();
    assert_eq!((gr.xy_unit.as_str(), gr.z_unit.as_str()), ("ft", "ft"));
    assert_eq!(m.grid.gsd, 1.5 * 0.3048);
    assert!(
        m.crs
            .as_deref()
            .unwrap()
            .contains("Lambert_Conformal_Conic")
    );
    assert_eq!(m.origin, [637200.0 * 0.3048, 853050.0 * 0.3048, 0.0]);
    // The height patches are the DSM's values in metres, pixel for pixel.
    let src = geotiff::read(&dsm).unwrap();
    let heights: Vec<HeightMap> = m
        .patches
        .iter()
        .map(|p| raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap())
        .collect();
    let (dc, dr) = (
        (m.grid.x0 / m.grid.gsd).round() as i64,
        (-m.grid.y0 / m.grid.gsd).round() as i64,
    );
    let mut compared = 0;
    for r in 0..src.height as i64 {
        for c in 0..src.width as i64 {
            if let Some(h) = mosaic::height_px(&m.grid, &heights, c - dc, r - dr) {
                let want = (src.samples.get((r * src.width as i64 + c) as usize) * 0.3048) as f32;
                assert_eq!(h.to_bits(), want.to_bits(), "pixel ({c}, {r})");
                compared += 1;
            }
        }
    }
    assert!(compared > 263 * 154, "{compared} pixels compared");

    segment_in(stage("segment"), d);
    inpaint_in(stage("inpaint"), d);
    let clean_dsm = d.join("out/cleaned-dsm.tif");
    let clean_ortho = d.join("out/cleaned-ortho.tif");
    let stages: Vec<std::ffi::OsString> = vec![
        "--scene".into(),
        d.join("scene").into(),
        "--masks".into(),
        d.join("masks").into(),
        "--inpainted".into(),
        d.join("inpainted").into(),
    ];
    run_ok(
        stage("remesh")
            .arg("--dsm")
            .arg(&dsm)
            .args(&stages)
            .arg("--out")
            .arg(&clean_dsm),
    );
    run_ok(
        stage("texture-bake")
            .arg("--ortho")
            .arg(&ortho)
            .args(&stages)
            .arg("--out")
            .arg(&clean_ortho),
    );

    // Our own reading of the result.
    let out = geotiff::read(&clean_dsm).unwrap();
    let (mask, w, h) = dsm_mask(&d.join("scene"), &d.join("masks"));
    assert_eq!((w, h), (src.width, src.height));
    let (mut changed, mut sum) = (0usize, 0.0f64);
    for (i, &role) in mask.iter().enumerate() {
        let same = out.samples.same_bits(&src.samples, i);
        match role {
            Role::Keep => assert!(same, "pixel {i} outside the mask changed"),
            // A cast shadow keeps its height (deocclude::layers): only its colour is redone.
            Role::ColourOnly => assert!(same, "colour-only pixel {i} changed height"),
            Role::Geometry if !same => {
                changed += 1;
                sum += (out.samples.get(i) - src.samples.get(i)) * 0.3048;
            }
            Role::Geometry => {}
        }
    }
    let masked = mask.iter().filter(|&&r| r == Role::Geometry).count();
    let colour = mask.iter().filter(|&&r| r == Role::ColourOnly).count();
    let mean = sum / changed.max(1) as f64;
    let geom: Vec<bool> = mask.iter().map(|&r| r == Role::Geometry).collect();
    let ab = above_border(&geom, w as usize, h as usize, &src);
    let (above, above_changed) = (
        ab.iter().filter(|&&a| a).count(),
        (0..mask.len())
            .filter(|&i| ab[i] && !out.samples.same_bits(&src.samples, i))
            .count(),
    );
    eprintln!(
        "autzen DSM: {masked} px masked as geometry ({colour} colour-only), {changed} changed, \
         mean height change {mean:.3} m; {above} stand more than {ABOVE_BORDER_M:.2} m above \
         their region's border, {above_changed} of them changed"
    );
    // Cars (~1.5 m) and trees are removed: every geometry pixel standing above all the
    // ground around its region changes (a fill bounded by the border cannot land within
    // 2 cm of it), and the surface drops where they stood. Ground in the mask's dilated rim
    // keeps its measured height, and so does a cast shadow (colour-only).
    assert!(
        masked > 2000 && above as f64 > 0.1 * masked as f64,
        "only {above} of {masked} masked pixels stand above their region's border"
    );
    assert_eq!(
        above_changed, above,
        "pixels above their border kept their height"
    );
    assert!(mean < -0.3, "mean height change {mean} m");
    let report = json(&std::fs::read_to_string(d.join("out/cleaned-dsm.json")).unwrap());
    assert_eq!(report["pixels_changed"], changed as u64);
    assert_eq!(report["pixels_changed_outside_mask"], 0);

    if !rasterio() {
        return;
    }
    let mask_file = d.join("mask.bin");
    std::fs::write(
        &mask_file,
        mask.iter()
            .map(|&r| (r != Role::Keep) as u8)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let r = json(&py(COMPARE, &[&dsm, &clean_dsm, &mask_file]));
    eprintln!("rasterio, DSM: {r}");
    for k in [
        "transform",
        "crs",
        "dtype",
        "nodata",
        "size",
        "outside_identical",
    ] {
        assert_eq!(r[k], true, "{k}: {r}");
    }
    assert_eq!(r["masked"], (masked + colour) as u64);
    assert_eq!(r["inside_changed"], changed as u64);
    // rasterio's mean is over every masked pixel, kept ones (a change of 0) included.
    let mean_masked = sum / (masked + colour).max(1) as f64;
    assert!((r["mean_change"].as_f64().unwrap() * 0.3048 - mean_masked).abs() < 1e-3);

    // The orthophoto, in its own 1 ft grid: outside the mask (nearest BEV pixel, the
    // bake's rule) bit for bit.
    let o_in = geotiff::read(&ortho).unwrap();
    let o_out = geotiff::read(&clean_ortho).unwrap();
    let og = o_in.geo.clone().unwrap();
    let mm = StageManifest::open(&d.join("masks"), "masks", Some(m)).unwrap();
    let masks: Vec<GrayImage> = m
        .patches
        .iter()
        .map(|p| {
            raster::read_gray8(&mm.file(&d.join("masks"), &p.id, keys::MASK).unwrap()).unwrap()
        })
        .collect();
    let omask: Vec<bool> = (0..o_in.pixels())
        .map(|i| {
            let (cx, cy) = og.center(
                (i % o_in.width as usize) as f64,
                (i / o_in.width as usize) as f64,
            );
            let (x, y) = gr.crs_to_scene(m.origin, cx, cy);
            mosaic::sample_mask(&m.grid, &masks, x, y)
        })
        .collect();
    let omask_file = d.join("omask.bin");
    std::fs::write(
        &omask_file,
        omask.iter().map(|&m| m as u8).collect::<Vec<_>>(),
    )
    .unwrap();
    let r = json(&py(COMPARE, &[&ortho, &clean_ortho, &omask_file]));
    eprintln!("rasterio, ortho: {r}");
    for k in ["transform", "crs", "dtype", "size", "outside_identical"] {
        assert_eq!(r[k], true, "{k}: {r}");
    }
    let (om, oc) = (
        r["masked"].as_u64().unwrap(),
        r["inside_changed"].as_u64().unwrap(),
    );
    assert!(om > 4000 && oc as f64 > 0.9 * om as f64, "{r}");
    assert_eq!(o_out.samples.len(), o_in.samples.len());
}

/// Writes GeoTIFFs with rasterio: known values in every layout this reader promises.
const WRITE_LAYOUTS: &str = r#"
import sys, json, numpy as np, rasterio
from rasterio.transform import from_origin
out = sys.argv[1]
W, H = 45, 37
r, c = np.mgrid[0:H, 0:W]
cases = [
  ("f32-deflate-fp-tiled-ft", "float32", "deflate", 3, True, "EPSG:2994", float("nan")),
  ("f32-lzw-fp-strip-m", "float32", "lzw", 3, False, "EPSG:32610", -9999.0),
  ("i16-deflate-h-strip-usft", "int16", "deflate", 2, False, "EPSG:2229", -32768),
  ("i16-lzw-h-tiled-m", "int16", "lzw", 2, True, "EPSG:32610", -32768),
  ("f32-packbits-strip-ft", "float32", "packbits", 1, False, "EPSG:2994", None),
  ("f64-none-tiled-m", "float64", None, 1, True, "EPSG:32610", None),
  # Big-endian, and LZW tiles the tiff crate alone cannot finish (the chunk fallback).
  ("i16-lzw-h-tiled-big-ft", "int16", "lzw", 2, True, "EPSG:2994", -32768),
  ("f32-lzw-fp-tiled-big-m", "float32", "lzw", 3, True, "EPSG:32610", float("nan")),
]
for name, dt, comp, pred, tiled, crs, nodata in cases:
    if dt == "int16":
        v = ((r * 37 + c * 11) % 2000 - 500).astype(dt)
    else:
        v = (100 + r * 0.25 + c * 0.125 + np.sin(r * c * 0.01)).astype(dt)
    if nodata is not None:
        v[3, 5] = nodata; v[H - 1, W - 1] = nodata
    kw = dict(driver="GTiff", width=W, height=H, count=1, dtype=dt, crs=crs,
              transform=from_origin(500000.0, 4000000.0, 1.5, 1.5))
    if comp: kw["compress"] = comp
    if pred > 1: kw["predictor"] = pred
    if tiled: kw.update(tiled=True, blockxsize=16, blockysize=16)
    if nodata is not None: kw["nodata"] = nodata
    if "-big" in name: kw["endianness"] = "BIG"
    with rasterio.open(f"{out}/{name}.tif", "w", **kw) as d:
        d.write(v, 1)
    v.astype("<f8").tofile(f"{out}/{name}.f64")
print(json.dumps([c[0] for c in cases]))
"#;

#[test]
fn synthetic_geotiffs_of_every_layout_render_their_exact_values() {
    if !rasterio() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let names = json(&py(WRITE_LAYOUTS, &[d]));
    for name in names.as_array().unwrap() {
        let name = name.as_str().unwrap();
        let tif = d.join(format!("{name}.tif"));
        let truth: Vec<f64> = std::fs::read(d.join(format!("{name}.f64")))
            .unwrap()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect();
        let t = geotiff::read(&tif).unwrap();
        assert_eq!((t.width, t.height), (45, 37), "{name}");
        for (i, &v) in truth.iter().enumerate() {
            let got = t.samples.get(i);
            assert!(
                got == v || (got.is_nan() && v.is_nan()),
                "{name} sample {i}: {got} vs {v}"
            );
        }
        let unit = if name.ends_with("-usft") {
            1200.0 / 3937.0
        } else if name.ends_with("-ft") {
            0.3048
        } else {
            1.0
        };
        let scene = d.join(format!("scene-{name}"));
        run_ok(
            stage("bev-render")
                .arg("--dsm")
                .arg(&tif)
                .args(["--patch-size", "32"])
                .arg("--out")
                .arg(&scene),
        );
        let sc = Scene::open(&scene).unwrap();
        let m = &sc.manifest;
        let gr = m.georef.as_ref().unwrap();
        assert_eq!(gr.xy_unit_m, unit, "{name}");
        assert_eq!(gr.z_unit_m, unit, "{name}");
        assert_eq!(m.grid.gsd, 1.5 * unit, "{name}");
        assert_eq!(m.origin[0], 500000.0 * unit);
        let hm: Vec<HeightMap> = m
            .patches
            .iter()
            .map(|p| raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap())
            .collect();
        let mut nodata = 0;
        for r in 0..37i64 {
            for c in 0..45i64 {
                let v = truth[(r * 45 + c) as usize];
                let h = mosaic::height_px(&m.grid, &hm, c, r).unwrap();
                if t.is_nodata(v) || v.is_nan() {
                    assert!(h.is_nan(), "{name} ({c}, {r}): nodata rendered as {h}");
                    nodata += 1;
                } else {
                    assert_eq!(
                        h.to_bits(),
                        ((v * unit) as f32).to_bits(),
                        "{name} ({c}, {r})"
                    );
                }
            }
        }
        assert_eq!(nodata, if t.nodata.is_some() { 2 } else { 0 }, "{name}");
        // Beyond the DSM the lattice has no surface.
        assert!(mosaic::height_px(&m.grid, &hm, 46, 0).is_none_or(|h| h.is_nan()));
        if name == "f64-none-tiled-m" {
            // --gsd twice the pixel size: each scene pixel centre lies between four DSM
            // pixel centres, so its height is their mean (bilinear, equal weights).
            let coarse = d.join("scene-coarse");
            run_ok(
                stage("bev-render")
                    .arg("--dsm")
                    .arg(&tif)
                    .args(["--gsd", "3", "--patch-size", "16"])
                    .arg("--out")
                    .arg(&coarse),
            );
            let sc = Scene::open(&coarse).unwrap();
            let cm = &sc.manifest;
            let ch: Vec<HeightMap> = cm
                .patches
                .iter()
                .map(|p| raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap())
                .collect();
            for gr in 0..18i64 {
                for gc in 0..22i64 {
                    let v = |c: i64, r: i64| truth[(r * 45 + c) as usize];
                    let (c, r) = (2 * gc, 2 * gr);
                    let want = (v(c, r) + v(c + 1, r) + v(c, r + 1) + v(c + 1, r + 1)) / 4.0;
                    let h = mosaic::height_px(&cm.grid, &ch, gc, gr).unwrap() as f64;
                    assert!(
                        (h - want).abs() < 1e-4,
                        "coarse ({gc}, {gr}): {h} vs {want}"
                    );
                }
            }
        }

        // Geometry stage by hand: a mask rectangle filled with one known height.
        let (masks, inpainted) = fake_stages(&scene, d, name, 10..20, 8..15, 30.0);
        let out = d.join(format!("clean-{name}.tif"));
        run_ok(
            stage("remesh")
                .arg("--dsm")
                .arg(&tif)
                .arg("--scene")
                .arg(&scene)
                .arg("--masks")
                .arg(&masks)
                .arg("--inpainted")
                .arg(&inpainted)
                .arg("--out")
                .arg(&out),
        );
        let o = geotiff::read(&out).unwrap();
        assert_eq!(o.samples.type_name(), t.samples.type_name());
        let want = 30.0 / unit;
        let want = if t.samples.is_float() {
            want
        } else {
            want.round()
        };
        let mut mask = vec![0u8; 45 * 37];
        let mut differ = 0u64;
        for r in 0..37usize {
            for c in 0..45usize {
                let i = r * 45 + c;
                if (10..20).contains(&c) && (8..15).contains(&r) {
                    mask[i] = 1;
                    let got = o.samples.get(i);
                    let exp = match &o.samples {
                        Samples::F32(_) => want as f32 as f64,
                        _ => want,
                    };
                    assert_eq!(got, exp, "{name} ({c}, {r})");
                    differ += (t.samples.get(i) != exp) as u64;
                } else {
                    assert!(
                        o.samples.same_bits(&t.samples, i),
                        "{name} ({c}, {r}) changed"
                    );
                }
            }
        }
        let mf = d.join(format!("mask-{name}.bin"));
        std::fs::write(&mf, &mask).unwrap();
        let r = json(&py(COMPARE, &[&tif, &out, &mf]));
        for k in [
            "transform",
            "crs",
            "dtype",
            "nodata",
            "size",
            "outside_identical",
        ] {
            assert_eq!(r[k], true, "{name} {k}: {r}");
        }
        // Every masked pixel whose value was not already the fill value changed.
        assert_eq!(r["masked"], 70, "{name}: {r}");
        assert_eq!(r["inside_changed"], differ, "{name}: {r}");
        assert!(differ >= 69, "{name}: {differ}");
    }
}

/// Masks and inpainted folders written by hand for a DSM scene: global pixels in
/// `cols × rows` masked, their inpainted height `h` metres; everything else the scene's.
fn fake_stages(
    scene: &Path,
    d: &Path,
    name: &str,
    cols: std::ops::Range<u64>,
    rows: std::ops::Range<u64>,
    h: f32,
) -> (PathBuf, PathBuf) {
    let sc = Scene::open(scene).unwrap();
    let m = &sc.manifest;
    let (md, id) = (
        d.join(format!("masks-{name}")),
        d.join(format!("inp-{name}")),
    );
    let mut mm = StageManifest::new("masks", ToolInfo::new("test", "0"));
    let mut im = StageManifest::new("inpainted", ToolInfo::new("test", "0"));
    for p in &m.patches {
        let (pc, pr) = m.grid.patch_origin_px(p.row, p.col);
        let inside =
            |x: u32, y: u32| cols.contains(&(pc + x as u64)) && rows.contains(&(pr + y as u64));
        let ps = m.grid.patch_size;
        let mask = GrayImage::from_fn(ps, ps, |x, y| Luma([if inside(x, y) { 255 } else { 0 }]));
        raster::write_png(&md.join(format!("{}.png", p.id)), &mask).unwrap();
        let mut hm = raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap();
        for y in 0..ps {
            for x in 0..ps {
                if inside(x, y) {
                    hm.set(x, y, h);
                }
            }
        }
        raster::write_exr(&id.join(format!("height/{}.exr", p.id)), &hm).unwrap();
        let color = raster::read_rgb(&sc.path(&p.files.color).unwrap()).unwrap();
        raster::write_png(&id.join(format!("color/{}.png", p.id)), &color).unwrap();
        mm.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(keys::MASK.to_string(), format!("{}.png", p.id))].into(),
        });
        im.patches.push(StagePatch {
            id: p.id.clone(),
            files: [
                (keys::HEIGHT.to_string(), format!("height/{}.exr", p.id)),
                (keys::COLOR.to_string(), format!("color/{}.png", p.id)),
            ]
            .into(),
        });
    }
    deocclude::fsx::write_json_atomic(&md.join(MANIFEST_FILE), &mm).unwrap();
    deocclude::fsx::write_json_atomic(&id.join(MANIFEST_FILE), &im).unwrap();
    (md, id)
}

/// Bad GeoTIFFs, written by rasterio: each gives a one-line error naming the cause.
const WRITE_BAD: &str = r#"
import sys, numpy as np, rasterio
from rasterio.transform import from_origin
out = sys.argv[1]
v = np.full((20, 30), 100, dtype="float32")
geo = dict(crs="EPSG:32610", transform=from_origin(500000.0, 4000000.0, 1.0, 1.0))
def w(name, dt="float32", count=1, **kw):
    with rasterio.open(f"{out}/{name}.tif", "w", driver="GTiff", width=30, height=20,
                       count=count, dtype=dt, **kw) as d:
        d.write(np.stack([v.astype(dt)] * count))
w("nogeo")
w("zstd", compress="zstd", **geo)
w("jpeg", dt="uint8", count=3, compress="jpeg", **geo)
w("lonlat", crs="EPSG:4326", transform=from_origin(-123.0, 44.0, 1e-5, 1e-5))
w("rgb", dt="uint8", count=3, **geo)
"#;

#[test]
fn bad_geotiffs_are_clear_one_line_errors() {
    if !rasterio() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    py(WRITE_BAD, &[d]);
    let bev = |file: &str, extra: &[&str]| {
        let mut c = stage("bev-render");
        c.arg("--dsm")
            .arg(d.join(file))
            .args(extra)
            .arg("--out")
            .arg(d.join(format!("scene-{file}")));
        c
    };
    let e = fails(&mut bev("nogeo.tif", &[]));
    assert!(
        e.contains("no georeferencing") && e.contains("--gsd"),
        "{e}"
    );
    // With an explicit GSD it renders in a local metre frame.
    run_ok(&mut bev(
        "nogeo.tif",
        &["--gsd", "0.5", "--patch-size", "16"],
    ));
    let m = Scene::open(&d.join("scene-nogeo.tif")).unwrap().manifest;
    assert_eq!((m.grid.gsd, m.origin), (0.5, [0.0; 3]));
    assert_eq!(
        m.georef.unwrap().xy_unit_source,
        "no georeferencing: local frame at --gsd"
    );

    let e = fails(&mut bev("zstd.tif", &[]));
    assert!(
        e.contains("compression ZSTD (50000) is not supported"),
        "{e}"
    );
    let e = fails(&mut bev("lonlat.tif", &[]));
    assert!(e.contains("geographic"), "{e}");
    let e = fails(&mut bev("rgb.tif", &[]));
    assert!(e.contains("3 bands"), "{e}");
    // A JPEG orthophoto: named, not decoded wrongly.
    let e = fails(
        bev("nogeo.tif", &["--gsd", "0.5", "--patch-size", "16"])
            .arg("--ortho")
            .arg(d.join("jpeg.tif")),
    );
    assert!(e.contains("JPEG (7) is not supported"), "{e}");
    // remesh --dsm on a mesh scene is refused, naming the reason.
    let e = fails(
        stage("remesh")
            .arg("--dsm")
            .arg(d.join("nogeo.tif"))
            .args([
                "--scene",
                "/nonexistent",
                "--masks",
                "/x",
                "--inpainted",
                "/y",
            ])
            .arg("--out")
            .arg(d.join("o.tif")),
    );
    assert!(e.contains("no scene manifest"), "{e}");
}
