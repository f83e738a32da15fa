//! 3D Tiles in and out (`docs/3d-tiles.md`): the test port as a two-level tileset (a
//! coarse root over four quadrant tiles) through bev-render → segment → inpaint → remesh →
//! texture-bake, the cleaned tileset checked by CesiumGS's 3d-tiles-tools and the glTF
//! Validator (`tools/validate-tileset.mjs`) and shown in CesiumJS in headless Chromium
//! (`viewer/test/cesium-test.mjs`); legacy b3dm and external tilesets read like GLB; a
//! content URI leaving the tileset folder and damaged b3dm end in one-line errors.
//!
//! The node checks need `tools/node_modules` (`make setup`) and Chromium; where they are
//! missing the test records a skip (`deocclude::testkit::skip`, a failure under
//! `DEOCCLUDE_REQUIRE_ALL=1`) and leaves out those checks only.

use crate::common;
use common::*;
use deocclude::mesh::MeshLimits;
use deocclude::raster;
use deocclude::tiles::{self, Tileset};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

pub(crate) fn gen_tileset(out: &Path, extra: &[&str]) {
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["tileset", "--preset", "test", "--out"])
            .arg(out)
            .args(extra),
    );
}

pub(crate) fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Runs a stage expected to fail; returns its stderr (one line, the error).
pub(crate) fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{cmd:?} should fail with 1");
    let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// Whether the 3D Tiles and glTF validators are installed; the test is skipped (its
/// validator checks, see [`deocclude::testkit`]) when not.
pub(crate) fn node_tools() -> bool {
    let ok = root().join("tools/node_modules/3d-tiles-tools").is_dir()
        && root().join("tools/node_modules/gltf-validator").is_dir();
    if !ok {
        deocclude::testkit::skip_current(
            "tileset validation: tools/node_modules has no 3d-tiles-tools or gltf-validator (make setup)",
        );
    }
    ok
}

/// `tools/validate-tileset.mjs` on a tileset: (exit code, summary).
fn validate(tileset: &Path) -> (i32, Value) {
    let out = Command::new("node")
        .arg(root().join("tools/validate-tileset.mjs"))
        .arg(tileset)
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|_| {
        panic!(
            "validator output: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code().unwrap_or(-1), v)
}

/// Tile tree shape and geometric errors, by JSON pointer order.
fn tree(v: &Value, out: &mut Vec<(usize, f64, usize)>, depth: usize) {
    let kids = v["children"].as_array().map_or(0, |a| a.len());
    out.push((depth, v["geometricError"].as_f64().unwrap(), kids));
    for c in v["children"].as_array().into_iter().flatten() {
        tree(c, out, depth + 1);
    }
}

pub(crate) fn heights(dir: &Path) -> Vec<(PathBuf, raster::HeightMap)> {
    let mut v: Vec<_> = std::fs::read_dir(dir.join("height"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v.into_iter()
        .map(|p| {
            let h = raster::read_exr(&p).unwrap();
            (p, h)
        })
        .collect()
}

#[test]
fn tileset_round_trips_through_the_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(&d.join("tiles"), &[]);
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--out"])
            .arg(d.join("input")),
    );
    // A small grid keeps the suite fast: 0.1 m pixels, 256 px patches.
    let render = |mesh: &Path, out: &str| {
        run_ok(
            stage("bev-render")
                .arg("--mesh")
                .arg(mesh)
                .arg("--out")
                .arg(d.join(out))
                .args(["--gsd", "0.1", "--patch-size", "256"]),
        );
    };
    render(&d.join("tiles/tileset.json"), "scene");
    render(&d.join("input/port.glb"), "scene-glb");
    // The finest level of the tileset is port.glb itself: the same rasters bit for bit.
    let (ht, hg) = (heights(&d.join("scene")), heights(&d.join("scene-glb")));
    assert_eq!(ht.len(), hg.len());
    for ((p, a), (_, b)) in ht.iter().zip(&hg) {
        let same = a
            .data
            .iter()
            .zip(&b.data)
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "{} differs from the GLB's render", p.display());
    }
    let scene = json(&d.join("scene/manifest.json"));
    assert_eq!(scene["source"]["format"], "json");

    segment_and_inpaint(d);
    mesh_stage(
        "remesh",
        d,
        &d.join("tiles/tileset.json"),
        &d.join("remeshed-tiles"),
    );
    mesh_stage(
        "texture-bake",
        d,
        &d.join("remeshed-tiles/tileset.json"),
        &d.join("baked-tiles"),
    );

    // Same tree, same geometric errors, 3D Tiles 1.1, GLB content.
    let tin = json(&d.join("tiles/tileset.json"));
    let mut want = vec![];
    tree(&tin["root"], &mut want, 0);
    assert_eq!(want.len(), 5, "{want:?}");
    for out in ["remeshed-tiles", "baked-tiles"] {
        let t = json(&d.join(out).join("tileset.json"));
        let mut got = vec![];
        tree(&t["root"], &mut got, 0);
        assert_eq!(got, want, "{out}: tree or geometric errors changed");
        assert_eq!(t["asset"]["version"], "1.1");
        assert_eq!(t["geometricError"], tin["geometricError"]);
        assert_eq!(
            t["root"]["transform"], tin["root"]["transform"],
            "{out}: the tileset moved"
        );
    }
    let rep = json(&d.join("remeshed-tiles/remesh.json"));
    let levels = rep["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 2);
    for l in levels {
        assert_eq!(
            l["boundary_edges_before"], l["boundary_edges_after"],
            "holes opened: {l}"
        );
        assert!(l["points_moved"].as_u64().unwrap() > 100, "{l}");
    }
    // The root's merge distance follows its geometric error; the leaves use the base.
    let root_err = tin["root"]["geometricError"].as_f64().unwrap();
    assert!(root_err > 1.0, "root geometric error {root_err}");
    assert_eq!(
        levels[0]["merge_distance"].as_f64().unwrap(),
        root_err / 2.0
    );
    assert_eq!(levels[1]["merge_distance"].as_f64().unwrap(), 0.4);
    for t in rep["tiles"].as_array().unwrap() {
        let (b, a) = (
            t["triangles_in_mask_before"].as_u64().unwrap(),
            t["triangles_in_mask_after"].as_u64().unwrap(),
        );
        assert!(b > 0 && a * 2 < b, "{t}");
    }

    // The cleaned finest level, rendered again: occluders gone, no crack between tiles,
    // heights away from the mask exactly as before.
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("baked-tiles/tileset.json"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("after")),
    );
    let after = heights(&d.join("after"));
    let max = |v: &[(PathBuf, raster::HeightMap)]| {
        v.iter()
            .flat_map(|(_, h)| h.data.iter().copied().filter(|z| z.is_finite()))
            .fold(f32::MIN, f32::max)
    };
    let quay = 2.7;
    assert!(max(&ht) > 8.0, "occluders before: {}", max(&ht));
    assert!(
        max(&after) < quay,
        "occluders left: max height {}",
        max(&after)
    );
    // A vertex inside the mask moves (new height, merged up to 0.4 m away); the triangles
    // around it reach one 0.2 m cell further. Farther than that nothing may change.
    const REACH: i64 = 10; // pixels of 0.1 m: 0.4 m merge + 3 cells
    let (mut holes_before, mut holes_after, mut changed, mut worst) = (0, 0, 0, 0);
    for ((p, b), (_, a)) in ht.iter().zip(&after) {
        let id = p.file_stem().unwrap().to_string_lossy().into_owned();
        let mask = raster::read_gray8(&d.join("masks").join(format!("{id}.png"))).unwrap();
        let (w, h) = (b.width as i64, b.height as i64);
        // Chebyshev distance to the nearest mask pixel, up to 2·REACH.
        let dist = |x: i64, y: i64| {
            (0..=2 * REACH)
                .find(|&r| {
                    (-r..=r).any(|dy| {
                        (-r..=r).any(|dx| {
                            let (u, v) = (x + dx, y + dy);
                            u >= 0
                                && v >= 0
                                && u < w
                                && v < h
                                && mask.get_pixel(u as u32, v as u32)[0] >= 128
                        })
                    })
                })
                .unwrap_or(i64::MAX)
        };
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                holes_before += usize::from(b.data[i].is_nan());
                holes_after += usize::from(a.data[i].is_nan());
                // Near a patch edge the mask may lie in the next patch; with 50 % overlap
                // every pixel is far from the edge of some patch.
                let inner =
                    x >= 2 * REACH && y >= 2 * REACH && x < w - 2 * REACH && y < h - 2 * REACH;
                if inner && a.data[i].to_bits() != b.data[i].to_bits() {
                    changed += 1;
                    worst = worst.max(dist(x, y));
                }
            }
        }
    }
    eprintln!("{changed} height pixels changed, the farthest {worst} px from the mask");
    assert_eq!(holes_after, holes_before, "cracks: no-surface pixels grew");
    assert!(changed > 10_000, "{changed}");
    assert!(
        worst <= REACH,
        "a height changed {worst} px (0.1 m) from the mask"
    );

    if node_tools() {
        for t in ["tiles", "remeshed-tiles", "baked-tiles"] {
            let (code, v) = validate(&d.join(t).join("tileset.json"));
            eprintln!("validate {t}: {}", serde_json::to_string(&v).unwrap());
            assert_eq!(code, 0, "{t}: {v:#}");
            assert_eq!(v["numErrors"], 0, "{t}: {v:#}");
            assert_eq!(v["tiles"], 5);
            assert_eq!(v["contents"], 5);
            assert_eq!(v["levels"], 2);
            assert_eq!(v["gltfErrors"], 0);
        }
        // The validator does catch a box its content pokes out of.
        let bad = d.join("bad");
        std::fs::create_dir(&bad).unwrap();
        std::fs::create_dir(bad.join("content")).unwrap();
        for e in std::fs::read_dir(d.join("baked-tiles/content")).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), bad.join("content").join(e.file_name())).unwrap();
        }
        let mut t = json(&d.join("baked-tiles/tileset.json"));
        t["root"]["children"][1]["boundingVolume"]["box"][11] = 0.5.into();
        std::fs::write(bad.join("tileset.json"), t.to_string()).unwrap();
        let (code, v) = validate(&bad.join("tileset.json"));
        assert_eq!(code, 1, "{v:#}");
        assert!(
            v["errors"][0]
                .as_str()
                .unwrap()
                .contains("outside the bounding volume")
        );
    }

    // CesiumJS in headless Chromium: every tile loads, the tileset draws.
    let shot = d.join("cesium.png");
    let Some(stdout) = cesium_view(&d.join("baked-tiles/tileset.json"), &shot) else {
        return;
    };
    assert!(stdout.contains("lat 53.5407"), "{stdout}");
    assert!(shot.is_file());
}

#[test]
fn b3dm_and_external_tilesets_read_like_glb() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(&d.join("glb"), &[]);
    gen_tileset(&d.join("b3dm"), &["--b3dm"]);
    let lim = MeshLimits::default();
    let a = tiles::load_finest(&d.join("glb/tileset.json"), None, &lim).unwrap();
    let b = tiles::load_finest(&d.join("b3dm"), None, &lim).unwrap();
    // GLB: passed through (origin = the content's root translation); b3dm: RTC_CENTER
    // applied, so re-expressed in the scene frame. Same points to float precision.
    assert_eq!(a.origin, [-30.0, -20.0, 0.0]);
    assert_eq!(a.triangle_count(), 120_000);
    assert_eq!(a.triangle_count(), b.triangle_count());
    let mut worst: f64 = 0.0;
    for (pa, pb) in a.primitives.iter().zip(&b.primitives) {
        for (va, vb) in pa.positions.iter().zip(&pb.positions) {
            for k in 0..3 {
                let wa = a.origin[k] + va[k] as f64;
                let wb = b.origin[k] + vb[k] as f64;
                worst = worst.max((wa - wb).abs());
            }
        }
    }
    assert!(worst < 1e-5, "b3dm differs from GLB by {worst} m");
    let ts = Tileset::open(&d.join("b3dm/tileset.json")).unwrap();
    let g = ts.frame.origin_geodetic().unwrap();
    assert!(
        (g[0] - 53.5407).abs() < 1e-9 && (g[1] - 9.919).abs() < 1e-9 && (g[2] - 40.0).abs() < 1e-6,
        "{g:?}"
    );

    // An external tileset: the four leaves moved into ext/tileset.json below a tile.
    let e = d.join("ext");
    std::fs::create_dir_all(e.join("ext/content")).unwrap();
    std::fs::create_dir_all(e.join("content")).unwrap();
    std::fs::copy(d.join("glb/content/root.glb"), e.join("content/root.glb")).unwrap();
    let mut t = json(&d.join("glb/tileset.json"));
    for c in t["root"]["children"].as_array().unwrap() {
        let uri = c["content"]["uri"].as_str().unwrap();
        std::fs::copy(d.join("glb").join(uri), e.join("ext").join(uri)).unwrap();
    }
    let inner = serde_json::json!({
        "asset": {"version": "1.1"},
        "geometricError": 1.0,
        "root": {
            "boundingVolume": t["root"]["boundingVolume"].clone(),
            "geometricError": 0.5,
            "refine": "REPLACE",
            "children": t["root"]["children"].clone(),
        }
    });
    std::fs::write(e.join("ext/tileset.json"), inner.to_string()).unwrap();
    t["root"]["children"] = serde_json::json!([{
        "boundingVolume": t["root"]["boundingVolume"].clone(),
        "geometricError": 0.5,
        "content": {"uri": "ext/tileset.json"},
    }]);
    std::fs::write(e.join("tileset.json"), t.to_string()).unwrap();
    let ts = Tileset::open(&e.join("tileset.json")).unwrap();
    assert_eq!(ts.tiles.len(), 7);
    assert_eq!(ts.files.len(), 2);
    assert_eq!(ts.finest_contents().len(), 4);
    let c = tiles::load_finest(&e, None, &lim).unwrap();
    assert_eq!(c.triangle_count(), a.triangle_count());
    // Written back: both JSON files, same tree.
    let meshes: Vec<_> = ts
        .contents()
        .into_iter()
        .map(|r| (r, ts.load_content(r, None, &lim).unwrap()))
        .collect();
    let out = d.join("ext-out");
    std::fs::create_dir(&out).unwrap();
    let st = ts.write(&out, &meshes, None).unwrap();
    assert_eq!((st.tiles, st.contents, st.volumes_grown), (7, 5, 0));
    assert!(out.join("ext/tileset.json").is_file() && out.join("ext/content/r0c0.glb").is_file());
    if node_tools() {
        for dir in [&d.join("b3dm"), &out] {
            let (code, v) = validate(&dir.join("tileset.json"));
            assert_eq!(code, 0, "{v:#}");
            assert_eq!(v["contents"], 5, "{v:#}");
        }
    }
}

#[test]
fn escaping_uris_and_damaged_b3dm_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(&d.join("t"), &["--b3dm"]);
    let render = |tileset: &Path| {
        let mut c = stage("bev-render");
        c.arg("--mesh")
            .arg(tileset)
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.2", "--patch-size", "128"]);
        c
    };
    let orig = json(&d.join("t/tileset.json"));
    std::fs::write(d.join("outside.glb"), b"glTF").unwrap();
    for (uri, why) in [
        ("../outside.glb", "`..` escapes the folder"),
        ("/etc/passwd", "absolute paths are not allowed"),
        ("content/../../outside.glb", "`..` escapes the folder"),
        ("https://example.invalid/a.glb", "only relative file URIs"),
    ] {
        let mut t = orig.clone();
        t["root"]["children"][2]["content"]["uri"] = uri.into();
        std::fs::write(d.join("t/tileset.json"), t.to_string()).unwrap();
        let err = fails(&mut render(&d.join("t/tileset.json")));
        assert!(
            err.starts_with("bev-render: error:") && err.contains(why),
            "{uri}: {err}"
        );
        assert!(err.contains("tileset.json"), "{err}");
    }
    std::fs::write(d.join("t/tileset.json"), orig.to_string()).unwrap();
    assert!(!d.join("scene").exists(), "a failed run left output");

    let b3dm = d.join("t/content/r0c0.b3dm");
    let good = std::fs::read(&b3dm).unwrap();
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..good.len() / 2].to_vec(), "damaged b3dm: header says"),
        (good[..20].to_vec(), "shorter than the 28-byte header"),
        (
            {
                let mut b = good.clone();
                b[12..16].copy_from_slice(&(good.len() as u32).to_le_bytes());
                b
            },
            "feature/batch tables",
        ),
        (
            {
                let mut b = good.clone();
                b[4] = 2;
                b
            },
            "version 2",
        ),
        (
            {
                // The GLB inside cut short (the header's length shortened with it).
                let n = good.len() - 5000;
                let mut b = good[..n].to_vec();
                b[8..12].copy_from_slice(&(n as u32).to_le_bytes());
                b
            },
            "r0c0.b3dm",
        ),
    ];
    for (bytes, want) in cases {
        std::fs::write(&b3dm, &bytes).unwrap();
        let err = fails(&mut render(&d.join("t/tileset.json")));
        assert!(
            err.contains(want) && err.contains("r0c0.b3dm"),
            "want {want:?}: {err}"
        );
    }
}

/// Bilinear RGB of `img` at glTF UV `uv` (texel centres at half integers, edges clamped).
fn bilinear(img: &image::RgbaImage, uv: [f32; 2]) -> [f64; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let x = uv[0] as f64 * w as f64 - 0.5;
    let y = uv[1] as f64 * h as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let px = |c: i64, r: i64| img.get_pixel(c.clamp(0, w - 1) as u32, r.clamp(0, h - 1) as u32);
    let mut out = [0.0; 3];
    for (dc, dr, wt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let p = px(x0 as i64 + dc, y0 as i64 + dr);
        for k in 0..3 {
            out[k] += wt * p[k] as f64;
        }
    }
    out
}

/// Compares two remesh outputs of one content: every primitive's positions, normals,
/// `TEXCOORD_0`, colours, indices and (original) material bit for bit; the `TEXCOORD_1`
/// atlas only by what it shows (the inpainted colour under every atlas vertex, bilinear,
/// within 1/255). Returns the atlas vertices compared.
fn same_but_atlas(a: &Path, b: &Path) -> usize {
    let lim = MeshLimits::default();
    let (ma, mb) = (
        deocclude::mesh::load(a, None, &lim).unwrap(),
        deocclude::mesh::load(b, None, &lim).unwrap(),
    );
    let name = a.display();
    assert_eq!(ma.origin, mb.origin, "{name}");
    assert_eq!(ma.primitives.len(), mb.primitives.len(), "{name}");
    let mut atlas_vertices = 0;
    let bits = |v: &Option<Vec<[f32; 2]>>| {
        v.as_ref()
            .map(|v| v.iter().map(|x| x.map(f32::to_bits)).collect::<Vec<_>>())
    };
    for (k, (pa, pb)) in ma.primitives.iter().zip(&mb.primitives).enumerate() {
        let at = format!("{name} primitive {k}");
        let pos = |p: &deocclude::mesh::Primitive| {
            p.positions
                .iter()
                .map(|v| v.map(f32::to_bits))
                .collect::<Vec<_>>()
        };
        assert!(pos(pa) == pos(pb), "{at}: positions differ");
        let nrm = |p: &deocclude::mesh::Primitive| {
            p.normals
                .as_ref()
                .map(|v| v.iter().map(|x| x.map(f32::to_bits)).collect::<Vec<_>>())
        };
        assert!(nrm(pa) == nrm(pb), "{at}: normals differ");
        assert!(bits(&pa.uv0) == bits(&pb.uv0), "{at}: TEXCOORD_0 differs");
        assert!(pa.colors == pb.colors, "{at}: COLOR_0 differs");
        assert!(pa.indices == pb.indices, "{at}: indices differ");
        let (mta, mtb) = (
            &ma.materials[pa.material.unwrap()],
            &mb.materials[pb.material.unwrap()],
        );
        let (ta, tb) = (
            mta.base_color_texture.as_ref().unwrap(),
            mtb.base_color_texture.as_ref().unwrap(),
        );
        assert_eq!(ta.tex_coord, tb.tex_coord, "{at}");
        if ta.tex_coord == 0 {
            assert_eq!(mta, mtb, "{at}: material differs");
            assert!(
                ma.images[ta.image] == mb.images[tb.image],
                "{at}: texture differs"
            );
            assert!(bits(&pa.uv1) == bits(&pb.uv1), "{at}: TEXCOORD_1 differs");
            continue;
        }
        let (ia, ib) = (&ma.images[ta.image].image, &mb.images[tb.image].image);
        let (ua, ub) = (pa.uv1.as_ref().unwrap(), pb.uv1.as_ref().unwrap());
        for (v, (x, y)) in ua.iter().zip(ub).enumerate() {
            let (ca, cb) = (bilinear(ia, *x), bilinear(ib, *y));
            let diff = (0..3).map(|c| (ca[c] - cb[c]).abs()).fold(0.0, f64::max);
            assert!(diff <= 1.0, "{at} vertex {v}: atlas shows {ca:?} vs {cb:?}");
            atlas_vertices += 1;
        }
    }
    atlas_vertices
}

/// segment and inpaint on `d/scene` with the flags these small tile ports need.
pub(crate) fn segment_and_inpaint(d: &Path) {
    let mut seg = stage("segment");
    seg.args(["--ground-window", "12"]);
    segment_in(seg, d);
    let mut inp = stage("inpaint");
    inp.args(["--step-split", "1.5"]);
    inpaint_in(inp, d);
}

/// Issue 9, the mesh side: a level larger than `--chunk-triangles` is remeshed chunk by
/// chunk (each chunk with the halo its merges can reach) and every tile is written as it
/// is finished. The geometry is the whole level's bit for bit and the baked tileset is
/// byte-identical; only remesh's TEXCOORD_1 atlas is packed per chunk (docs/3d-tiles.md).
#[test]
fn chunked_remesh_equals_the_whole_level() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // 16 leaves of 15 × 10 m (7 500 triangles each) under the root.
    gen_tileset(&d.join("tiles"), &["--leaves", "4"]);
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("tiles/tileset.json"))
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.1", "--patch-size", "256"]),
    );
    segment_and_inpaint(d);
    let remesh = |out: &str, budget: usize| -> Value {
        let mut c = mesh_stage_cmd("remesh", d, &d.join("tiles/tileset.json"), &d.join(out));
        run_ok(c.args(["--chunk-triangles", &budget.to_string()]));
        json(&d.join(out).join("remesh.json"))
    };
    let bake = |from: &str, out: &str| {
        mesh_stage(
            "texture-bake",
            d,
            &d.join(from).join("tileset.json"),
            &d.join(out),
        );
    };
    let whole = remesh("whole", 10_000_000);
    let leaves = &whole["levels"][1];
    assert_eq!(leaves["tiles"], 16);
    assert_eq!(leaves["chunks"], 1);
    let level_tris = leaves["triangles"].as_u64().unwrap();
    assert_eq!(level_tris, 120_000);
    // One leaf with the 4d halo around it: itself and its (up to 8) neighbours.
    let one_tile_with_halo = 9 * 7_500;
    bake("whole", "whole-baked");
    for budget in [1, 70_000] {
        let run = format!("chunked-{budget}");
        let rep = remesh(&run, budget);
        let lv = &rep["levels"][1];
        let chunks = lv["chunk_list"].as_array().unwrap();
        eprintln!(
            "budget {budget}: {} chunks, at most {} of {level_tris} triangles held, {} tiles \
             loaded for 16, {} added by the region rule",
            chunks.len(),
            lv["triangles_held_max"],
            lv["tiles_loaded"],
            lv["tiles_added_for_regions"]
        );
        assert!(chunks.len() > 1 && chunks.len() <= 16, "{lv}");
        assert_eq!(
            chunks
                .iter()
                .map(|c| c["own_tiles"].as_u64().unwrap())
                .sum::<u64>(),
            16
        );
        let mut held_max = 0;
        for c in chunks {
            let planned = c["planned_triangles"].as_u64().unwrap();
            let held = c["triangles_held"].as_u64().unwrap();
            // The plan keeps the budget, or the chunk is a single tile with its halo.
            assert!(
                planned <= (budget as u64).max(one_tile_with_halo),
                "chunk over budget: {c}"
            );
            assert!(held >= planned, "{c}");
            held_max = held_max.max(held);
        }
        assert_eq!(lv["triangles_held_max"].as_u64().unwrap(), held_max);
        assert!(held_max < level_tris, "the whole level was held: {lv}");
        // Same tree, same grown volumes (they follow the written vertices).
        assert!(
            std::fs::read(d.join(&run).join("tileset.json")).unwrap()
                == std::fs::read(d.join("whole/tileset.json")).unwrap(),
            "{run}: tileset.json differs"
        );
        let mut atlas_vertices = 0;
        for e in std::fs::read_dir(d.join("whole/content")).unwrap() {
            let p = e.unwrap().path();
            atlas_vertices += same_but_atlas(
                &p,
                &d.join(&run).join("content").join(p.file_name().unwrap()),
            );
        }
        assert!(atlas_vertices > 1000, "{atlas_vertices}");
        // What a viewer shows (the bake folds the atlas back) is byte-identical.
        let baked = format!("{run}-baked");
        bake(&run, &baked);
        for f in std::iter::once(PathBuf::from("tileset.json")).chain(
            std::fs::read_dir(d.join("whole-baked/content"))
                .unwrap()
                .map(|e| PathBuf::from("content").join(e.unwrap().file_name())),
        ) {
            assert!(
                std::fs::read(d.join("whole-baked").join(&f)).unwrap()
                    == std::fs::read(d.join(&baked).join(&f)).unwrap(),
                "{baked}: {} differs from the whole-level run's",
                f.display()
            );
        }
        if node_tools() {
            let (code, v) = validate(&d.join(&run).join("tileset.json"));
            assert_eq!(code, 0, "{run}: {v:#}");
            assert_eq!(v["numErrors"], 0, "{run}: {v:#}");
            assert_eq!(v["tiles"], 17);
        }
    }
}

/// A one-point `pnts` file (header, feature table JSON and binary; no batch table).
fn pnts_bytes() -> Vec<u8> {
    let mut ft = br#"{"POINTS_LENGTH":1,"POSITION":{"byteOffset":0}}"#.to_vec();
    while !(28 + ft.len()).is_multiple_of(8) {
        ft.push(b' ');
    }
    let bin = [0u8; 16];
    let mut out = b"pnts".to_vec();
    for v in [
        1,
        (28 + ft.len() + bin.len()) as u32,
        ft.len() as u32,
        16,
        0,
        0,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&ft);
    out.extend_from_slice(&bin);
    out
}

#[test]
fn points_tiles_are_carried_through_and_tileset_extensions_named() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(&d.join("t"), &[]);
    let orig = json(&d.join("t/tileset.json"));
    let mut t = orig.clone();
    // A multi-content leaf: its mesh plus a point cloud; and a leaf of points only.
    let leaf = t["root"]["children"][0].clone();
    let uri = leaf["content"]["uri"].clone();
    t["root"]["children"][0]["contents"] =
        serde_json::json!([{"uri": uri}, {"uri": "content/points.pnts"}]);
    t["root"]["children"][0]
        .as_object_mut()
        .unwrap()
        .remove("content");
    let mut pts = leaf.clone();
    pts["content"] = serde_json::json!({"uri": "content/more.pnts"});
    t["root"]["children"].as_array_mut().unwrap().push(pts);
    std::fs::write(d.join("t/content/points.pnts"), pnts_bytes()).unwrap();
    std::fs::write(d.join("t/content/more.pnts"), pnts_bytes()).unwrap();
    std::fs::write(d.join("t/tileset.json"), t.to_string()).unwrap();

    let lim = MeshLimits::default();
    let ts = Tileset::open(&d.join("t")).unwrap();
    assert_eq!(ts.carried.len(), 2);
    assert!(ts.carried.iter().all(|c| c.what == "pnts content"));
    let m = tiles::load_finest(&d.join("t"), None, &lim).unwrap();
    assert_eq!(m.triangle_count(), 120_000, "every mesh tile read");
    // Written back: the points files copied unchanged, their entries kept.
    let meshes: Vec<_> = ts
        .contents()
        .into_iter()
        .map(|r| (r, ts.load_content(r, None, &lim).unwrap()))
        .collect();
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    ts.write(&out, &meshes, None).unwrap();
    for f in ["points.pnts", "more.pnts"] {
        assert_eq!(
            std::fs::read(out.join("content").join(f)).unwrap(),
            pnts_bytes()
        );
    }
    let back = json(&out.join("tileset.json"));
    assert_eq!(
        back["root"]["children"][0]["contents"][1]["uri"],
        "content/points.pnts"
    );
    assert_eq!(
        back["root"]["children"][4]["content"]["uri"],
        "content/more.pnts"
    );
    // bev-render warns about them and renders the rest.
    let o = run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("t"))
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.2", "--patch-size", "128"]),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("more.pnts") && err.contains("carried through"),
        "{err}"
    );

    // A tileset extension we do not read is refused by name, naming the file.
    let mut t2 = t.clone();
    t2["extensionsUsed"] = serde_json::json!(["3DTILES_bounding_volume_S2", "3DTILES_metadata"]);
    t2["extensionsRequired"] = t2["extensionsUsed"].clone();
    std::fs::write(d.join("t/tileset.json"), t2.to_string()).unwrap();
    let e = fails(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("t/tileset.json"))
            .arg("--out")
            .arg(d.join("scene2")),
    );
    assert!(
        e.contains("tileset.json")
            && e.contains("3DTILES_bounding_volume_S2")
            && !e.contains("3DTILES_metadata"),
        "{e}"
    );
    // A content that fails names its own file.
    std::fs::write(d.join("t/tileset.json"), orig.to_string()).unwrap();
    std::fs::write(
        d.join("t").join(uri.as_str().unwrap()),
        b"glTF\x02\0\0\0junk",
    )
    .unwrap();
    let e = fails(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("t"))
            .arg("--out")
            .arg(d.join("scene3")),
    );
    assert!(e.contains(uri.as_str().unwrap()), "{e}");
}
