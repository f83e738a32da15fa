//! glTF as real exporters write it (`docs/3d-tiles.md`, compatibility table): the test port
//! converted by gltf-transform (`tools/node_modules`, `make setup`) into Draco, meshopt,
//! quantized and WebP variants, each rendered by bev-render on the plain file's grid
//! (`--like`) and compared with the plain file's render: heights within the quantization
//! step, colour within what the codec loses (PSNR). The same for the port with its atlas
//! as KTX2 (`KHR_texture_basisu`, encoded by the `basis-universal` crate). A damaged
//! compressed file is a one-line error.
//!
//! Without gltf-transform the test records a skip (`deocclude::testkit::skip`, a failure
//! under `DEOCCLUDE_REQUIRE_ALL=1`).

use crate::common;
use common::*;
use deocclude::mesh::decode::ktx2::{self, Format as Ktx2Format};
use deocclude::raster;
use std::path::{Path, PathBuf};
use std::process::Command;

fn gltf_transform() -> Option<PathBuf> {
    let p = root().join("tools/node_modules/.bin/gltf-transform");
    if p.is_file() {
        Some(p)
    } else {
        deocclude::testkit::skip_current(
            "tools/node_modules has no @gltf-transform/cli (make setup installs it)",
        );
        None
    }
}

/// How far a render is from the plain one: heights (max and RMSE in metres over pixels
/// both cover, away from walls), colour PSNR (dB), and pixels covered by only one.
#[derive(Debug)]
struct Diff {
    height_max: f64,
    height_rmse: f64,
    color_psnr: f64,
    coverage_mismatch: usize,
    compared: usize,
}

/// Compares every patch of `dir` with the same patch of `plain`. A pixel next to a height
/// step of more than `wall` metres in the plain render is left out of the height figures:
/// there a wall moved by a sub-millimetre quantization of X/Y flips whole metres of height,
/// which says nothing about the height itself.
fn diff(plain: &Path, dir: &Path, wall: f64) -> Diff {
    let mut d = Diff {
        height_max: 0.0,
        height_rmse: 0.0,
        color_psnr: 0.0,
        coverage_mismatch: 0,
        compared: 0,
    };
    let (mut se_h, mut se_c, mut n_c) = (0.0f64, 0.0f64, 0u64);
    let mut names: Vec<_> = std::fs::read_dir(plain.join("height"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert!(!names.is_empty());
    for name in names {
        let a = raster::read_exr(&plain.join("height").join(&name)).unwrap();
        let b = raster::read_exr(&dir.join("height").join(&name)).unwrap();
        assert_eq!((a.width, a.height), (b.width, b.height));
        let png = Path::new(&name).with_extension("png");
        let ca = image::open(plain.join("color").join(&png))
            .unwrap()
            .to_rgb8();
        let cb = image::open(dir.join("color").join(&png)).unwrap().to_rgb8();
        let (w, h) = (a.width as usize, a.height as usize);
        let at = |m: &raster::HeightMap, x: usize, y: usize| m.data[y * w + x] as f64;
        for y in 0..h {
            for x in 0..w {
                let (ha, hb) = (at(&a, x, y), at(&b, x, y));
                if ha.is_finite() != hb.is_finite() {
                    d.coverage_mismatch += 1;
                    continue;
                }
                if !ha.is_finite() {
                    continue;
                }
                let (pa, pb) = (
                    ca.get_pixel(x as u32, y as u32),
                    cb.get_pixel(x as u32, y as u32),
                );
                se_c += (0..3)
                    .map(|k| (pa[k] as f64 - pb[k] as f64).powi(2))
                    .sum::<f64>();
                n_c += 1;
                let near_wall = (y.saturating_sub(1)..(y + 2).min(h)).any(|yy| {
                    (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| {
                        let v = at(&a, xx, yy);
                        !v.is_finite() || (v - ha).abs() > wall
                    })
                });
                if near_wall {
                    continue;
                }
                let e = (ha - hb).abs();
                d.height_max = d.height_max.max(e);
                se_h += e * e;
                d.compared += 1;
            }
        }
    }
    d.height_rmse = (se_h / d.compared.max(1) as f64).sqrt();
    let mse = se_c / (3.0 * n_c.max(1) as f64);
    d.color_psnr = if mse > 0.0 {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    } else {
        f64::INFINITY
    };
    d
}

/// The test port in `d/in/port.glb`, rendered by bev-render into `d/plain`.
fn plain_port(d: &Path) -> PathBuf {
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["--preset", "test", "--out"])
            .arg(d.join("in")),
    );
    let plain = d.join("in/port.glb");
    run_ok(
        Command::new(bin("bev-render"))
            .arg("--mesh")
            .arg(&plain)
            .arg("--out")
            .arg(d.join("plain"))
            .arg("--quiet"),
    );
    plain
}

/// `mesh` rendered by bev-render on the grid of `d/plain`, into `d/name`.
fn render_like_plain(d: &Path, mesh: &Path, name: &str) {
    run_ok(
        Command::new(bin("bev-render"))
            .arg("--mesh")
            .arg(mesh)
            .arg("--like")
            .arg(d.join("plain"))
            .arg("--out")
            .arg(d.join(name))
            .arg("--quiet"),
    );
}

#[test]
fn compressed_variants_render_like_the_plain_file() {
    let Some(gt) = gltf_transform() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let plain = plain_port(d);
    // (variant, gltf-transform arguments, height max, height RMSE, colour PSNR floor).
    // gltf-transform quantizes positions to 14 bits of the mesh's extent by default (Draco,
    // meshopt, quantize): a 60 m port gives a step of 60 / 16383 = 3.7 mm, so a height is
    // off by at most half a step (1.8 mm) where the surface is flat and by the slope
    // times the X/Y step on a slope: the bound is one step, the RMSE that of a uniform
    // error over one step (step / sqrt 12). Texture coordinates are quantized
    // to 12 bits (0.2 texel of the 868-texel atlas): the colour stays above 40 dB. WebP is
    // lossy (quality 80 by default): 33 dB, geometry unchanged (exact).
    let step = 60.0 / 16383.0;
    let (max_q, rmse_q) = (step, step / 12f64.sqrt());
    let cases: [(&str, &[&str], f64, f64, f64); 5] = [
        ("draco", &["draco"], max_q, rmse_q, 40.0),
        ("meshopt", &["meshopt"], max_q, rmse_q, 40.0),
        // The same bitstream under the ratified name (gltf-transform 4.5 writes EXT_).
        ("meshopt-khr", &[], max_q, rmse_q, 40.0),
        ("quantize", &["quantize"], max_q, rmse_q, 40.0),
        ("webp", &["webp"], 0.0, 0.0, 33.0),
    ];
    let mut report = Vec::new();
    for (name, args, max_h, rmse_h, psnr) in cases {
        let glb = d.join(format!("port-{name}.glb"));
        if args.is_empty() {
            // Same length, so the GLB's chunk lengths stay right.
            let mut bytes = std::fs::read(d.join("port-meshopt.glb")).unwrap();
            let (from, to) = (b"EXT_meshopt_compression", b"KHR_meshopt_compression");
            let mut at = 0;
            while let Some(k) = bytes[at..].windows(from.len()).position(|w| w == from) {
                bytes[at + k..at + k + to.len()].copy_from_slice(to);
                at += k + to.len();
            }
            std::fs::write(&glb, bytes).unwrap();
        } else {
            run_ok(
                Command::new(&gt)
                    .arg(args[0])
                    .arg(&plain)
                    .arg(&glb)
                    .args(&args[1..]),
            );
        }
        render_like_plain(d, &glb, name);
        let r = diff(&d.join("plain"), &d.join(name), 0.05);
        eprintln!("{name}: {r:?}");
        assert!(r.compared > 100_000, "{name}: {r:?}");
        assert!(
            r.height_max <= max_h && r.height_rmse <= rmse_h,
            "{name}: heights differ from the plain file's: {r:?}"
        );
        assert!(r.color_psnr >= psnr, "{name}: colour {r:?}");
        // Coverage: the outline moves by at most the X/Y step, a few edge pixels.
        assert!(r.coverage_mismatch <= 200, "{name}: {r:?}");
        report.push((name, r));
    }

    // Damaged compressed data: one line naming the file, exit 1, no scene written.
    for name in ["draco", "meshopt"] {
        let mut bytes = std::fs::read(d.join(format!("port-{name}.glb"))).unwrap();
        let n = bytes.len();
        // The compressed geometry sits behind the atlas PNG, at the end of the BIN chunk.
        for b in &mut bytes[n - 40_000..n - 20_000] {
            *b ^= 0x5a;
        }
        let bad = d.join(format!("bad-{name}.glb"));
        std::fs::write(&bad, &bytes).unwrap();
        let out = Command::new(bin("bev-render"))
            .arg("--mesh")
            .arg(&bad)
            .arg("--out")
            .arg(d.join(format!("bad-{name}")))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(
            err.trim().lines().count() == 1 && err.contains(&format!("bad-{name}.glb")),
            "{name}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        eprintln!("{name} damaged: {}", err.trim());
        assert!(!d.join(format!("bad-{name}")).exists());
    }
}

/// The atlas of `plain` (a GLB with one image, in its binary chunk) as KTX2 in `format`,
/// `KHR_texture_basisu` required and no PNG fallback: every texture reads the KTX2 image.
/// Returns the GLB and the KTX2 file's size.
fn with_ktx2_atlas(plain: &[u8], format: Ktx2Format) -> (Vec<u8>, usize) {
    let (mut j, mut bin) = glb_split(plain);
    let view = j["images"][0]["bufferView"].as_u64().unwrap() as usize;
    let v = &j["bufferViews"][view];
    let at = v["byteOffset"].as_u64().unwrap_or(0) as usize;
    let png = &bin[at..at + v["byteLength"].as_u64().unwrap() as usize];
    let atlas = image::load_from_memory(png).unwrap().to_rgba8();
    let ktx = ktx2::encode(&atlas, format).unwrap();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let views = j["bufferViews"].as_array_mut().unwrap();
    views.push(serde_json::json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": ktx.len()}));
    let new_view = views.len() - 1;
    bin.extend_from_slice(&ktx);
    j["buffers"][0]["byteLength"] = bin.len().into();
    j["images"][0] = serde_json::json!({"bufferView": new_view, "mimeType": "image/ktx2"});
    for t in j["textures"].as_array_mut().unwrap() {
        let o = t.as_object_mut().unwrap();
        o.remove("source");
        o.insert(
            "extensions".into(),
            serde_json::json!({"KHR_texture_basisu": {"source": 0}}),
        );
    }
    for k in ["extensionsUsed", "extensionsRequired"] {
        let list = j
            .as_object_mut()
            .unwrap()
            .entry(k)
            .or_insert(serde_json::json!([]));
        list.as_array_mut()
            .unwrap()
            .push("KHR_texture_basisu".into());
    }
    (glb_join(&j, &bin), ktx.len())
}

fn rgb_psnr(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
    let se: f64 = a
        .pixels()
        .zip(b.pixels())
        .map(|(p, q)| {
            (0..3)
                .map(|k| (p[k] as f64 - q[k] as f64).powi(2))
                .sum::<f64>()
        })
        .sum();
    let mse = se / (3.0 * a.pixels().len() as f64);
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

#[test]
fn ktx2_atlases_render_like_the_png_one() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let plain = plain_port(d);
    let plain_bytes = std::fs::read(&plain).unwrap();
    let limits = deocclude::mesh::MeshLimits::default();
    let source = deocclude::mesh::load(&plain, None, &limits).unwrap().images[0]
        .image
        .clone();
    // (format, floor of the atlas's PSNR against the PNG, floor of the render's colour
    // PSNR against the plain render). ETC1S (basisu's default quality 128) is the lossy,
    // small form: measured 33.6 dB on the atlas, 33.5 dB in the render; UASTC 51.3 /
    // 51.2 dB, the same pixels with Zstandard (2026-12-22); the floors sit under those.
    // The floors catch a wrong decode (shuffled blocks, swapped channels, flipped rows).
    let cases = [
        (Ktx2Format::Etc1s, 32.0, 32.0),
        (Ktx2Format::Uastc, 50.0, 50.0),
        (Ktx2Format::UastcZstd, 50.0, 50.0),
    ];
    for (format, atlas_floor, render_floor) in cases {
        let name = format!("{format:?}").to_lowercase();
        let (glb, ktx_len) = with_ktx2_atlas(&plain_bytes, format);
        let path = d.join(format!("port-{name}.glb"));
        std::fs::write(&path, &glb).unwrap();
        let m = deocclude::mesh::load(&path, None, &limits).unwrap();
        let atlas = &m.images[0].image;
        assert_eq!(atlas.dimensions(), source.dimensions());
        let atlas_psnr = rgb_psnr(&source, atlas);
        render_like_plain(d, &path, &name);
        let r = diff(&d.join("plain"), &d.join(&name), 0.05);
        eprintln!(
            "{name}: KTX2 {ktx_len} B, GLB {} B, atlas {atlas_psnr:.1} dB, render {r:?}",
            glb.len()
        );
        assert!(
            atlas_psnr >= atlas_floor,
            "{name}: atlas {atlas_psnr:.1} dB"
        );
        // The geometry is the plain file's: the same heights, the same coverage.
        assert!(r.compared > 100_000 && r.height_max == 0.0, "{name}: {r:?}");
        assert_eq!(r.coverage_mismatch, 0, "{name}: {r:?}");
        assert!(r.color_psnr >= render_floor, "{name}: colour {r:?}");
    }

    // A tileset whose contents' atlases are KTX2: read in full, each atlas transcoded; read
    // for geometry only (remesh's pass), each sized from its KTX2 header, the same size.
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["tileset", "--preset", "test", "--out"])
            .arg(d.join("tiles")),
    );
    for e in std::fs::read_dir(d.join("tiles/content")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|e| e == "glb") {
            let (glb, _) = with_ktx2_atlas(&std::fs::read(&p).unwrap(), Ktx2Format::Etc1s);
            std::fs::write(&p, glb).unwrap();
        }
    }
    let ts = deocclude::tiles::Tileset::open(&d.join("tiles/tileset.json")).unwrap();
    assert_eq!(ts.contents().len(), 5);
    for c in ts.contents() {
        let full = ts.load_content(c, None, &limits).unwrap();
        let (geometry, sizes) = ts.load_content_geometry(c, None, &limits).unwrap();
        assert_eq!(sizes, vec![full.images[0].image.dimensions()]);
        assert!(full.images[0].image.width() > 16);
        assert_eq!(geometry.triangle_count(), full.triangle_count());
    }

    // A damaged KTX2 image: one line naming the file, the image and the extension; exit 1,
    // nothing written.
    let (glb, _) = with_ktx2_atlas(&plain_bytes, Ktx2Format::Etc1s);
    let (mut j, chunk) = glb_split(&glb);
    let view = j["images"][0]["bufferView"].as_u64().unwrap() as usize;
    let len = j["bufferViews"][view]["byteLength"].as_u64().unwrap();
    j["bufferViews"][view]["byteLength"] = (len / 2).into();
    let bad = d.join("bad-ktx2.glb");
    std::fs::write(&bad, glb_join(&j, &chunk)).unwrap();
    let out = Command::new(bin("bev-render"))
        .arg("--mesh")
        .arg(&bad)
        .arg("--out")
        .arg(d.join("bad-ktx2"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    eprintln!("damaged: {}", err.trim());
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("bad-ktx2.glb (image 0)") && err.contains("KHR_texture_basisu"),
        "{err}"
    );
    assert!(!d.join("bad-ktx2").exists());
}
