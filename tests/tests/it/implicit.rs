//! 3D Tiles 1.1 implicit tiling in and out (`docs/3d-tiles.md`, issue 20): the test port
//! as quadtree and octree implicit tilesets (binary and JSON subtrees, box and region
//! volumes, child subtrees) renders exactly as the explicit tileset does, is read the same
//! by CesiumGS's 3d-tiles-tools, and is written back with the same scheme (subtree files
//! byte for byte when nothing changed); through remesh and texture-bake an implicit
//! tileset comes out implicit, read back by our reader and shown by CesiumJS.

use crate::common;
use crate::tiles::{gen_tileset, heights, json, node_tools, segment_and_inpaint};
use common::*;
use deocclude::mesh::MeshLimits;
use deocclude::tiles::{self, Scheme, Tileset, Volume};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Every tile as CesiumGS's 3d-tiles-tools traverses it (its own implicit tiling code):
/// `(level, content URIs, bounding volume, geometric error)`; `None` without the tools.
/// A tile as 3d-tiles-tools traverses it: level, content URIs, volume, geometric error.
type ToolsTile = (u64, Vec<String>, Value, f64);

fn tools_traverse(tileset: &Path) -> Option<Vec<ToolsTile>> {
    if !node_tools() {
        return None;
    }
    const SCRIPT: &str = r#"
import { createRequire } from 'node:module';
import fs from 'node:fs';
import path from 'node:path';
const [tools, file] = process.argv.slice(1);
const require = createRequire(path.join(tools, 'node_modules', 'x.js'));
const t = require('3d-tiles-tools');
const dir = path.dirname(file);
const tileset = JSON.parse(fs.readFileSync(file, 'utf8'));
const rr = t.ResourceResolvers.createFileResourceResolver(dir);
const tr = new t.TilesetTraverser(dir, rr, { depthFirst: true });
const out = [];
await tr.traverse(tileset, async (tile) => {
  const f = tile.asFinalTile();
  // The tile holding implicitTiling comes first with its templates, then as level 0.
  if (tile.getFinalContents().some((c) => c.uri.includes('{'))) return true;
  out.push([tile.level, tile.getFinalContents().map((c) => c.uri), f.boundingVolume, f.geometricError]);
  return true;
});
console.log(JSON.stringify(out));
"#;
    let o = Command::new("node")
        .args(["--input-type=module", "-e", SCRIPT])
        .arg(root().join("tools"))
        .arg(tileset)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "3d-tiles-tools traversal: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(serde_json::from_slice(&o.stdout).unwrap())
}

/// Our reader against 3d-tiles-tools' traversal: the same tiles with the same content
/// URIs, volumes (to 1e-9 relative) and geometric errors.
fn same_as_tools(ts: &Tileset, tileset: &Path) {
    let Some(theirs) = tools_traverse(tileset) else {
        return;
    };
    assert_eq!(theirs.len(), ts.tiles.len(), "tile count");
    let key = |uris: &[String]| uris.join(",");
    let mut ours: Vec<(String, Vec<f64>, f64)> = ts
        .tiles
        .iter()
        .map(|t| {
            let v = match t.volume {
                Volume::Box(b) => b.to_vec(),
                Volume::Region(r) => r.to_vec(),
                Volume::Sphere(s) => s.to_vec(),
            };
            let uris: Vec<String> = t.contents.iter().map(|c| c.uri.clone()).collect();
            (key(&uris), v, t.geometric_error)
        })
        .collect();
    let mut tools: Vec<(String, Vec<f64>, f64)> = theirs
        .iter()
        .map(|(_, uris, bv, ge)| {
            let v = ["box", "region", "sphere"]
                .iter()
                .find_map(|k| bv.get(*k))
                .and_then(|v| v.as_array())
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            (key(uris), v, *ge)
        })
        .collect();
    // Empty tiles have no URI to pair them by: compare by volume among them.
    let order = |a: &(String, Vec<f64>, f64), b: &(String, Vec<f64>, f64)| {
        a.0.cmp(&b.0)
            .then(a.1.partial_cmp(&b.1).unwrap_or(std::cmp::Ordering::Equal))
    };
    ours.sort_by(order);
    tools.sort_by(order);
    for (o, t) in ours.iter().zip(&tools) {
        assert_eq!(o.0, t.0, "content URIs");
        assert_eq!(o.1.len(), t.1.len(), "{}: volume kind", o.0);
        for (a, b) in o.1.iter().zip(&t.1) {
            assert!(
                (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                "{}: volume {:?} vs 3d-tiles-tools {:?}",
                o.0,
                o.1,
                t.1
            );
        }
        assert!((o.2 - t.2).abs() < 1e-12, "{}: geometric error", o.0);
    }
}

/// Vertices (of all contents) outside their tile's box by more than 1 mm.
fn outside_count(ts: &Tileset) -> usize {
    let lim = MeshLimits::default();
    let mut n = 0;
    for r in ts.contents() {
        let Volume::Box(b) = ts.tiles[r.0].volume else {
            continue;
        };
        let m = ts.to_tile_frame(r, &ts.load_content(r, None, &lim).unwrap());
        let c = glam::DVec3::new(b[0], b[1], b[2]);
        let axes: Vec<glam::DVec3> = (0..3)
            .map(|i| glam::DVec3::new(b[3 + 3 * i], b[4 + 3 * i], b[5 + 3 * i]))
            .collect();
        for p in &m.primitives {
            for v in &p.positions {
                let q = glam::DVec3::from_array(m.origin)
                    + glam::DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
                    - c;
                let out = axes
                    .iter()
                    .any(|a| q.dot(*a).abs() > a.length_squared() + 1e-3 * a.length());
                n += usize::from(out);
            }
        }
    }
    n
}

fn render(mesh: &Path, out: &Path, grid: &[&str]) {
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(mesh)
            .arg("--out")
            .arg(out)
            .args(grid),
    );
}

/// Heights bit for bit, and the colour images byte for byte.
fn same_render(a: &Path, b: &Path, what: &str) {
    let (ha, hb) = (heights(a), heights(b));
    assert_eq!(ha.len(), hb.len());
    for ((p, x), (_, y)) in ha.iter().zip(&hb) {
        let diff = x
            .data
            .iter()
            .zip(&y.data)
            .filter(|(u, v)| u.to_bits() != v.to_bits())
            .count();
        assert_eq!(diff, 0, "{what}: {} differs in {diff} pixels", p.display());
        let id = p
            .file_name()
            .unwrap()
            .to_string_lossy()
            .replace(".exr", ".png");
        let (ca, cb) = (a.join("color").join(&id), b.join("color").join(&id));
        if ca.is_file() {
            assert!(
                std::fs::read(&ca).unwrap() == std::fs::read(&cb).unwrap(),
                "{what}: colour {id} differs"
            );
        }
    }
}

/// Every file under `dir` (relative, sorted) with its bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = vec![];
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn implicit_tilesets_read_render_and_write_like_explicit_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let lim = MeshLimits::default();
    gen_tileset(&d.join("explicit"), &["--leaves", "4"]);
    let grid = ["--gsd", "0.2", "--patch-size", "128"];
    render(
        &d.join("explicit/tileset.json"),
        &d.join("scene-explicit"),
        &grid,
    );
    let explicit = tiles::load_finest(&d.join("explicit"), None, &lim).unwrap();
    // (name, flags, scheme, subtree files); 1 + 4 + 16 tiles each. Two levels per subtree
    // put each leaf at the root of its own child subtree.
    let variants: [(&str, &[&str], Scheme, usize); 3] = [
        (
            "quadtree",
            &["--implicit", "quadtree", "--subtree-levels", "2"],
            Scheme::Quadtree,
            17,
        ),
        (
            "quadtree-json-region",
            &[
                "--implicit",
                "quadtree",
                "--subtree-levels",
                "1",
                "--json-subtrees",
                "--region",
            ],
            Scheme::Quadtree,
            21,
        ),
        (
            "octree",
            &["--implicit", "octree", "--subtree-levels", "3"],
            Scheme::Octree,
            1,
        ),
    ];
    for (name, flags, scheme, subtrees) in variants {
        let dir = d.join(name);
        let mut args = vec!["--leaves", "4"];
        args.extend_from_slice(flags);
        gen_tileset(&dir, &args);
        let ts = Tileset::open(&dir).unwrap();
        assert_eq!(ts.implicit.len(), 1, "{name}");
        let imp = &ts.implicit[0];
        assert_eq!(imp.scheme, scheme, "{name}");
        assert_eq!(imp.subtrees, subtrees, "{name}: subtree files read");
        assert_eq!(ts.tiles.len(), 21, "{name}: tiles");
        assert_eq!(ts.contents().len(), 17, "{name}: contents");
        let root_err = ts.tiles[0].geometric_error;
        for t in &ts.tiles {
            let c = t.implicit.unwrap();
            assert_eq!(t.depth, c.level as usize);
            assert_eq!(t.geometric_error, root_err / f64::from(1u32 << c.level));
            // Content only on the root and the leaves, named by the template.
            assert_eq!(t.contents.len(), usize::from(c.level != 1), "{name}: {c:?}");
            for ct in &t.contents {
                assert!(
                    ct.uri
                        .starts_with(&format!("content/{}/{}/{}", c.level, c.x, c.y))
                );
            }
        }
        // A leaf's box is its sixteenth of the root's in X and Y, the same height.
        if let (Volume::Box(r), Some(leaf)) = (
            ts.tiles[0].volume,
            ts.tiles.iter().find(|t| t.implicit.unwrap().level == 2),
        ) {
            let Volume::Box(b) = leaf.volume else {
                panic!("{name}: a box root gives box tiles");
            };
            let c = leaf.implicit.unwrap();
            assert!((b[3] - r[3] / 4.0).abs() < 1e-12 && (b[7] - r[7] / 4.0).abs() < 1e-12);
            let want_x = r[0] - r[3] + r[3] / 4.0 * (2 * c.x + 1) as f64;
            assert!(
                (b[0] - want_x).abs() < 1e-9,
                "{name}: leaf centre {} vs {want_x}",
                b[0]
            );
            let zh = if scheme == Scheme::Octree {
                r[11] / 4.0
            } else {
                r[11]
            };
            assert!((b[11] - zh).abs() < 1e-12, "{name}: leaf height half-axis");
        }
        same_as_tools(&ts, &dir.join("tileset.json"));
        // The finest level is the explicit tileset's: the same triangles, the same render.
        let m = tiles::load_finest(&dir, None, &lim).unwrap();
        assert_eq!(m.triangle_count(), explicit.triangle_count(), "{name}");
        assert_eq!(m.triangle_count(), 120_000, "{name}");
        let scene = d.join(format!("scene-{name}"));
        render(&dir.join("tileset.json"), &scene, &grid);
        same_render(&d.join("scene-explicit"), &scene, name);

        // Written back unchanged: implicit again, the same scheme and templates, every
        // subtree file byte for byte, and read back the same.
        let meshes: Vec<_> = ts
            .contents()
            .into_iter()
            .map(|r| (r, ts.load_content(r, None, &lim).unwrap()))
            .collect();
        let out = d.join(format!("{name}-out"));
        std::fs::create_dir(&out).unwrap();
        let stats = ts.write(&out, &meshes, None).unwrap();
        eprintln!("{name}: {}", serde_json::to_string(&stats).unwrap());
        assert_eq!(stats.subtrees, subtrees, "{name}");
        assert_eq!(stats.implicit_tiles, 21);
        assert_eq!(stats.contents, 17);
        let (tin, tout) = (
            json(&dir.join("tileset.json")),
            json(&out.join("tileset.json")),
        );
        assert_eq!(
            tout["root"]["implicitTiling"],
            tin["root"]["implicitTiling"]
        );
        assert_eq!(tout["root"]["content"], tin["root"]["content"]);
        assert!(tout["root"].get("children").is_none());
        let subs = |dir: &Path| -> Vec<(String, Vec<u8>)> { files(&dir.join("subtrees")) };
        let (si, so) = (subs(&dir), subs(&out));
        assert!(!si.is_empty());
        if scheme == Scheme::Quadtree {
            assert!(
                si == so,
                "{name}: subtree files differ after a write of the same tiles"
            );
            assert!(tout.get("schema").is_none(), "{name}");
        }
        let back = Tileset::open(&out).unwrap();
        assert_eq!(back.tiles.len(), 21);
        for (a, b) in ts.tiles.iter().zip(&back.tiles) {
            assert_eq!(a.implicit, b.implicit);
            assert_eq!(a.contents.len(), b.contents.len());
        }
        same_as_tools(&back, &out.join("tileset.json"));
        if let Volume::Box(_) = back.tiles[0].volume {
            assert_eq!(
                outside_count(&back),
                0,
                "{name}: content outside its tile's volume"
            );
        }
        // The leaves' cells are the port's grid cells, so on the quadtrees every content
        // lies inside the volume its subdivision gives it (the generated root box spans
        // the port exactly); the octree's leaves lie in its lowest layer and their
        // occluders reach above it: counted and reported, since such a volume cannot grow.
        if scheme == Scheme::Quadtree {
            assert_eq!(stats.implicit_outside, 0, "{name}: {stats:?}");
            assert_eq!(stats.implicit_volumes, 0, "{name}: {stats:?}");
        } else {
            // Their grown volumes go into tile metadata (TILE_BOUNDING_BOX), with the
            // ancestors that must enclose them.
            assert!(stats.implicit_outside > 0, "{name}: {stats:?}");
            assert!(
                stats.implicit_volumes > stats.implicit_outside,
                "{name}: {stats:?}"
            );
            assert_eq!(
                tout["schema"]["classes"]["deocclude_tile_box"]["properties"]["boundingBox"]["semantic"],
                "TILE_BOUNDING_BOX"
            );
        }
        render(
            &out.join("tileset.json"),
            &d.join(format!("scene-{name}-out")),
            &grid,
        );
        same_render(&scene, &d.join(format!("scene-{name}-out")), name);
    }
}

/// Issue 20's round trip for implicit tiling: an implicit quadtree through remesh and
/// texture-bake comes out implicit (same scheme, subtree levels and templates),
/// availability written from the cleaned contents, read back by our reader and by
/// 3d-tiles-tools, and shown by CesiumJS.
#[test]
fn implicit_tileset_round_trips_through_the_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(
        &d.join("tiles"),
        &["--implicit", "quadtree", "--subtree-levels", "1"],
    );
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("tiles/tileset.json"))
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.1", "--patch-size", "256"]),
    );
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
    let tin = json(&d.join("tiles/tileset.json"));
    let rep = json(&d.join("remeshed-tiles/remesh.json"));
    eprintln!("remesh wrote {}", rep["written"]);
    assert_eq!(rep["written"]["subtrees"], 5, "{}", rep["written"]);
    assert_eq!(rep["written"]["implicit_tiles"], 5, "{}", rep["written"]);
    // Cleaned content that crossed a cell border grew its tile's volume (in metadata).
    let grown = rep["written"]["implicit_volumes"].as_u64().unwrap();
    assert!(grown >= rep["written"]["implicit_outside"].as_u64().unwrap());
    for out in ["remeshed-tiles", "baked-tiles"] {
        let t = json(&d.join(out).join("tileset.json"));
        assert_eq!(
            t["root"]["implicitTiling"], tin["root"]["implicitTiling"],
            "{out}"
        );
        assert_eq!(t["root"]["content"], tin["root"]["content"], "{out}");
        assert_eq!(t["root"]["transform"], tin["root"]["transform"], "{out}");
        assert_eq!(t["root"]["geometricError"], tin["root"]["geometricError"]);
        for s in [
            "subtrees/0/0/0.subtree",
            "subtrees/1/0/0.subtree",
            "subtrees/1/1/1.subtree",
        ] {
            assert!(d.join(out).join(s).is_file(), "{out}: {s}");
        }
        let ts = Tileset::open(&d.join(out)).unwrap();
        assert_eq!(ts.tiles.len(), 5, "{out}");
        assert_eq!(ts.contents().len(), 5, "{out}");
        same_as_tools(&ts, &d.join(out).join("tileset.json"));
        assert_eq!(
            outside_count(&ts),
            0,
            "{out}: content outside its tile's volume"
        );
        // Every written content passes the Khronos glTF Validator.
        for r in ts.contents() {
            let p = &ts.tiles[r.0].contents[r.1].path;
            if let Some(v) = validate_gltf(p) {
                assert_eq!(v["numErrors"], 0, "{}: {v:#}", p.display());
            }
        }
    }
    // Cleaned: the occluders are gone from the re-render of the baked implicit tileset.
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("baked-tiles/tileset.json"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("after")),
    );
    let max = |dir: &Path| {
        heights(dir)
            .iter()
            .flat_map(|(_, h)| {
                h.data
                    .iter()
                    .copied()
                    .filter(|z| z.is_finite())
                    .collect::<Vec<_>>()
            })
            .fold(f32::MIN, f32::max)
    };
    let (before, after) = (max(&d.join("scene")), max(&d.join("after")));
    eprintln!("highest point {before} m before, {after} m after");
    assert!(before > 8.0 && after < 2.7, "{before} → {after}");

    let shot = d.join("cesium.png");
    let Some(stdout) = cesium_view(&d.join("baked-tiles/tileset.json"), &shot) else {
        return;
    };
    assert!(stdout.contains("lat 53.5407"), "{stdout}");
    assert!(shot.is_file());
}

/// The 3D Tiles 1.0 form, extension `3DTILES_implicit_tiling` with `maximumLevel`, reads
/// as the 1.1 form does and is written back in its own form.
#[test]
fn implicit_tiling_extension_of_3d_tiles_1_0_reads_like_1_1() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(
        &d.join("t"),
        &[
            "--leaves",
            "4",
            "--implicit",
            "quadtree",
            "--subtree-levels",
            "2",
        ],
    );
    let a = Tileset::open(&d.join("t")).unwrap();
    let mut j = json(&d.join("t/tileset.json"));
    let mut it = j["root"]
        .as_object_mut()
        .unwrap()
        .remove("implicitTiling")
        .unwrap();
    let levels = it
        .as_object_mut()
        .unwrap()
        .remove("availableLevels")
        .unwrap();
    it["maximumLevel"] = (levels.as_u64().unwrap() - 1).into();
    j["root"]["extensions"] = serde_json::json!({ "3DTILES_implicit_tiling": it });
    j["asset"]["version"] = "1.0".into();
    j["extensionsUsed"] = serde_json::json!(["3DTILES_implicit_tiling"]);
    j["extensionsRequired"] = j["extensionsUsed"].clone();
    std::fs::write(d.join("t/tileset.json"), j.to_string()).unwrap();
    let b = Tileset::open(&d.join("t")).unwrap();
    assert_eq!(a.tiles.len(), b.tiles.len());
    for (x, y) in a.tiles.iter().zip(&b.tiles) {
        assert_eq!(x.implicit, y.implicit);
        assert_eq!(x.volume, y.volume);
        assert_eq!(x.geometric_error, y.geometric_error);
        let uris = |t: &tiles::Tile| t.contents.iter().map(|c| c.uri.clone()).collect::<Vec<_>>();
        assert_eq!(uris(x), uris(y));
    }
    let lim = MeshLimits::default();
    let meshes: Vec<_> = b
        .contents()
        .into_iter()
        .map(|r| (r, b.load_content(r, None, &lim).unwrap()))
        .collect();
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    b.write(&out, &meshes, None).unwrap();
    let back = json(&out.join("tileset.json"));
    assert_eq!(
        back["root"]["extensions"]["3DTILES_implicit_tiling"],
        j["root"]["extensions"]["3DTILES_implicit_tiling"]
    );
    assert!(back["root"].get("implicitTiling").is_none());
    assert_eq!(Tileset::open(&out).unwrap().tiles.len(), 21);
}

/// Availability follows what is written: a leaf whose content comes back empty keeps its
/// tile but loses its content bit (and file), in its own subtree file.
#[test]
fn implicit_availability_is_rederived_from_the_written_contents() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    gen_tileset(
        &d.join("t"),
        &[
            "--leaves",
            "4",
            "--implicit",
            "quadtree",
            "--subtree-levels",
            "2",
        ],
    );
    let ts = Tileset::open(&d.join("t")).unwrap();
    let lim = MeshLimits::default();
    let gone = ts
        .tiles
        .iter()
        .position(|t| t.implicit.is_some_and(|c| (c.level, c.x, c.y) == (2, 1, 0)))
        .unwrap();
    let meshes: Vec<_> = ts
        .contents()
        .into_iter()
        .map(|r| {
            let mut m = ts.load_content(r, None, &lim).unwrap();
            if r.0 == gone {
                m.primitives.clear();
            }
            (r, m)
        })
        .collect();
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    let stats = ts.write(&out, &meshes, None).unwrap();
    assert_eq!((stats.contents, stats.implicit_empty), (16, 1), "{stats:?}");
    assert!(!out.join("content/2/1/0.glb").exists());
    assert!(out.join("content/2/0/0.glb").is_file());
    let back = Tileset::open(&out).unwrap();
    assert_eq!(back.tiles.len(), 21, "the tile stays");
    assert_eq!(back.contents().len(), 16, "its content goes");
    let t = back
        .tiles
        .iter()
        .find(|t| t.implicit.is_some_and(|c| (c.level, c.x, c.y) == (2, 1, 0)))
        .unwrap();
    assert!(t.contents.is_empty());
    // Only that leaf's subtree file changed; it now says "no content" as a constant.
    let (a, b) = (files(&d.join("t/subtrees")), files(&out.join("subtrees")));
    let changed: Vec<&str> = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x != y)
        .map(|(x, _)| x.0.as_str())
        .collect();
    assert_eq!(changed, ["2/1/0.subtree"]);
    let sub = &b.iter().find(|f| f.0 == "2/1/0.subtree").unwrap().1;
    let jl = u64::from_le_bytes(sub[8..16].try_into().unwrap()) as usize;
    let j: Value = serde_json::from_slice(&sub[24..24 + jl]).unwrap();
    assert_eq!(j["contentAvailability"][0]["constant"], 0, "{j}");
}
