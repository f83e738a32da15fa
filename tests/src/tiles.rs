//! The demo port as a 3D Tiles 1.1 tileset: a coarse root tile over four full-resolution
//! quadrant tiles (`REPLACE`; `leaves` × `leaves` of them when asked), GLB content (or
//! legacy `b3dm`), placed on the Earth by an east-north-up root transform (by default in
//! the port of Hamburg).
//!
//! - Leaves: the port mesh cut into quadrants (a regular grid of cells) by triangle
//!   centroid, exactly the vertices of `port.glb`, geometric error 0.
//! - Root: every `coarse_step`-th grid post of each atlas chart (the chart's last row and
//!   column always kept, so charts still meet), the same atlas at half resolution. Its
//!   geometric error is the largest height difference between a full-resolution post and
//!   the coarse surface, computed exactly.
//! - Content frame: glTF Y-up with the root translation `(−W/2, −H/2)`, so the root tile
//!   frame (ENU at the scene centre) holds the port centred on its origin and every
//!   vertex keeps its `port.glb` coordinates bit for bit.

use crate::port::{Atlas, PortScene};
use deocclude::mesh::{Mesh, Primitive, Texture, glb};
use deocclude::tiles::implicit::{self as imp, ImplicitCoord, Scheme, SubtreeBits};
use deocclude::tiles::{ecef_to_geodetic, enu_frame, geodetic_to_ecef};
use deocclude::{Error, Result, fsx};
use serde::Serialize;
use serde_json::{Value, json};
use std::path::Path;

/// Where and how the tileset is written.
#[derive(Debug, Clone)]
pub struct TilesetParams {
    /// WGS84 latitude, longitude (degrees) and ellipsoidal height (m) of the scene centre.
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height: f64,
    /// Grid posts skipped by the coarse root tile.
    pub coarse_step: usize,
    /// Write legacy `b3dm` content (with an `RTC_CENTER`) instead of GLB.
    pub b3dm: bool,
    /// Leaf tiles per side (2: the four quadrants). More leaves make a level that a
    /// bounded-memory stage has to cut into chunks.
    pub leaves: usize,
    /// Write the tree as 3D Tiles 1.1 implicit tiling instead of explicit tiles.
    pub implicit: Option<ImplicitParams>,
}

/// The implicit form of the tileset: the root at level 0 and the leaves at level
/// log2(`leaves`) of a quadtree (or octree, every leaf in the lowest layer), the levels
/// between without content, content and subtree URIs templated.
#[derive(Debug, Clone)]
pub struct ImplicitParams {
    pub octree: bool,
    pub subtree_levels: u32,
    /// JSON subtrees with an external `.bin` buffer instead of binary `.subtree` files.
    pub json_subtrees: bool,
    /// A `region` root volume (EPSG:4979) instead of a box.
    pub region: bool,
}

impl Default for TilesetParams {
    fn default() -> Self {
        TilesetParams {
            // Waltershof, port of Hamburg; the geoid lies ~40 m above the ellipsoid there.
            lat_deg: 53.5407,
            lon_deg: 9.9190,
            height: 40.0,
            coarse_step: 4,
            b3dm: false,
            leaves: 2,
            implicit: None,
        }
    }
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct TilesetSummary {
    pub tiles: usize,
    pub levels: usize,
    pub vertices: Vec<usize>,
    pub triangles: Vec<usize>,
    pub root_geometric_error: f64,
}

/// Which of `k` cells of `[0, size)` holds `v` (the count of cell borders `j·size/k` at or
/// below it; for `k = 2` exactly the test `v >= size / 2`).
fn cell_of(v: f64, size: f64, k: usize) -> usize {
    (1..k).filter(|&j| v >= j as f64 * size / k as f64).count()
}

/// The cell `q = qx + k·qy` (`qx` from the west, `qy` from the south) of a `k` × `k` grid
/// over `extent`: triangles of `mesh` whose centroid lies in it, vertices compacted. For
/// `k = 2`, 0 = south-west, 1 = south-east, 2 = north-west, 3 = north-east.
fn quadrant(mesh: &Mesh, extent: [f64; 2], k: usize, q: usize) -> Mesh {
    let mut out = mesh.clone();
    out.primitives = mesh
        .primitives
        .iter()
        .map(|p| {
            let mut remap = vec![u32::MAX; p.positions.len()];
            let mut keep: Vec<u32> = vec![];
            let mut indices = vec![];
            for t in &p.indices {
                let (mut x, mut y) = (0.0, 0.0);
                for &i in t {
                    x += p.positions[i as usize][0] as f64 / 3.0;
                    y += p.positions[i as usize][1] as f64 / 3.0;
                }
                let tq = cell_of(x, extent[0], k) + k * cell_of(y, extent[1], k);
                if tq != q {
                    continue;
                }
                indices.push(t.map(|i| {
                    if remap[i as usize] == u32::MAX {
                        remap[i as usize] = keep.len() as u32;
                        keep.push(i);
                    }
                    remap[i as usize]
                }));
            }
            let pick = |v: &Option<Vec<[f32; 2]>>| {
                v.as_ref()
                    .map(|v| keep.iter().map(|&i| v[i as usize]).collect())
            };
            Primitive {
                positions: keep.iter().map(|&i| p.positions[i as usize]).collect(),
                normals: p
                    .normals
                    .as_ref()
                    .map(|v| keep.iter().map(|&i| v[i as usize]).collect()),
                uv0: pick(&p.uv0),
                uv1: pick(&p.uv1),
                colors: p
                    .colors
                    .as_ref()
                    .map(|v| keep.iter().map(|&i| v[i as usize]).collect()),
                indices,
                material: p.material,
            }
        })
        .filter(|p| !p.indices.is_empty())
        .collect();
    out
}

/// Grid posts `a, a+k, …, b` (always ending at `b`).
fn posts(a: usize, b: usize, k: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (a..b).step_by(k.max(1)).collect();
    v.push(b);
    v
}

/// The coarse root mesh and its largest height error against the full grid.
fn coarse(scene: &PortScene, k: usize) -> (Mesh, f64) {
    let s = &scene.surface;
    let cell = s.cell;
    let atlas: &Atlas = &scene.atlas;
    let mut prims: Vec<Primitive> = (0..atlas.pages.len())
        .map(|page| Primitive {
            uv0: Some(vec![]),
            material: Some(page),
            ..Default::default()
        })
        .collect();
    let mut err: f64 = 0.0;
    for c in &atlas.charts {
        let [i0, j0, i1, j1] = c.cells;
        let (is, js) = (posts(i0, i1, k), posts(j0, j1, k));
        let p = &mut prims[c.page];
        let base = p.positions.len() as u32;
        for &j in &js {
            for &i in &is {
                let (x, y) = (i as f64 * cell, j as f64 * cell);
                p.positions.push([x as f32, y as f32, s.post(i, j)]);
                p.uv0.as_mut().expect("uv0").push(atlas.uv(c, x, y));
            }
        }
        let row = is.len() as u32;
        for cj in 0..js.len() - 1 {
            for ci in 0..is.len() - 1 {
                let v00 = base + cj as u32 * row + ci as u32;
                let (v10, v01) = (v00 + 1, v00 + row);
                p.indices.push([v00, v10, v10 + row]);
                p.indices.push([v00, v10 + row, v01]);
                // Exact error of this coarse cell against the full-resolution posts.
                let (ia, ib, ja, jb) = (is[ci], is[ci + 1], js[cj], js[cj + 1]);
                let z = |i, j| s.post(i, j) as f64;
                let (z00, z10, z01, z11) = (z(ia, ja), z(ib, ja), z(ia, jb), z(ib, jb));
                for j in ja..=jb {
                    for i in ia..=ib {
                        let fs = (i - ia) as f64 / (ib - ia) as f64;
                        let ft = (j - ja) as f64 / (jb - ja) as f64;
                        let zc = if fs >= ft {
                            z00 + fs * (z10 - z00) + ft * (z11 - z10)
                        } else {
                            z00 + ft * (z01 - z00) + fs * (z11 - z01)
                        };
                        err = err.max((zc - z(i, j)).abs());
                    }
                }
            }
        }
    }
    let mut mesh = scene.mesh.clone();
    mesh.primitives = prims
        .into_iter()
        .filter(|p| !p.indices.is_empty())
        .collect();
    mesh.images = mesh
        .images
        .iter()
        .map(|t| Texture {
            name: t.name.as_ref().map(|n| format!("{n}-half")),
            image: image::imageops::resize(
                &t.image,
                t.image.width().div_ceil(2),
                t.image.height().div_ceil(2),
                image::imageops::FilterType::Triangle,
            ),
        })
        .collect();
    (mesh, err)
}

/// A tight box (root tile frame = content frame + origin) around a mesh's vertices.
fn box_of(mesh: &Mesh) -> [f64; 12] {
    let (lo, hi) = deocclude::mesh::bounding_box(mesh).expect("tiles have triangles");
    let o = mesh.origin;
    let c: Vec<f64> = (0..3)
        .map(|k| o[k] + (lo[k] as f64 + hi[k] as f64) / 2.0)
        .collect();
    // 1 cm of slack keeps f32 vertices inside in every reader's arithmetic.
    let h: Vec<f64> = (0..3)
        .map(|k| (hi[k] as f64 - lo[k] as f64) / 2.0 + 0.01)
        .collect();
    [
        c[0], c[1], c[2], h[0], 0.0, 0.0, 0.0, h[1], 0.0, 0.0, 0.0, h[2],
    ]
}

fn union_box(a: &[f64; 12], b: &[f64; 12]) -> [f64; 12] {
    let mut out = [0.0; 12];
    for k in 0..3 {
        let lo = (a[k] - a[3 + 4 * k]).min(b[k] - b[3 + 4 * k]);
        let hi = (a[k] + a[3 + 4 * k]).max(b[k] + b[3 + 4 * k]);
        out[k] = (lo + hi) / 2.0;
        out[3 + 4 * k] = (hi - lo) / 2.0;
    }
    out
}

/// A `b3dm` around GLB bytes, with `RTC_CENTER` in its feature table.
pub fn b3dm_bytes(glb: &[u8], rtc: [f64; 3]) -> Vec<u8> {
    let mut ft =
        serde_json::to_vec(&json!({ "BATCH_LENGTH": 0, "RTC_CENTER": rtc })).expect("JSON");
    // The GLB must start on an 8-byte boundary.
    while !(28 + ft.len()).is_multiple_of(8) {
        ft.push(b' ');
    }
    let total = 28 + ft.len() + glb.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"b3dm");
    for v in [1, total, ft.len(), 0, 0, 0] {
        out.extend_from_slice(&(v as u32).to_le_bytes());
    }
    out.extend_from_slice(&ft);
    out.extend_from_slice(glb);
    out
}

/// Writes the tileset of `scene` into folder `out` (replaced as a whole).
pub fn write_tileset(scene: &PortScene, out: &Path, p: &TilesetParams) -> Result<TilesetSummary> {
    if p.coarse_step < 2 {
        return Err(Error::invalid("the coarse step must be at least 2 posts"));
    }
    if !(1..=64).contains(&p.leaves) {
        return Err(Error::invalid(format!(
            "{} leaves per side: expected 1 to 64",
            p.leaves
        )));
    }
    if !(p.lat_deg.abs() <= 89.0 && p.lon_deg.abs() <= 180.0 && p.height.is_finite()) {
        return Err(Error::invalid(format!(
            "latitude {} / longitude {} / height {} out of range",
            p.lat_deg, p.lon_deg, p.height
        )));
    }
    let [w, h] = scene.model.params.extent();
    let centre = [w / 2.0, h / 2.0];
    let mut fine = scene.mesh.clone();
    fine.origin = [-centre[0], -centre[1], 0.0];
    fine.extras = None;
    let (mut root, root_error) = coarse(scene, p.coarse_step);
    root.origin = fine.origin;
    root.extras = None;
    let k = p.leaves;
    // (cell, mesh) of every cell that holds a triangle.
    let leaves: Vec<(usize, Mesh)> = (0..k * k)
        .map(|q| (q, quadrant(&fine, [w, h], k, q)))
        .filter(|(_, m)| !m.primitives.is_empty())
        .collect();

    if let Some(ip) = &p.implicit {
        return write_implicit(scene, out, p, ip, &root, root_error, &leaves, [w, h]);
    }
    let stage = fsx::StagingDir::new(out)?;
    let ext = if p.b3dm { "b3dm" } else { "glb" };
    let write = |name: &str, mesh: &Mesh| -> Result<String> {
        let uri = format!("content/{name}.{ext}");
        let path = stage.file(&uri)?;
        if p.b3dm {
            // RTC_CENTER carries the origin; the GLB itself is at 0.
            let mut m = mesh.clone();
            m.origin = [0.0; 3];
            let bytes = b3dm_bytes(&glb::to_bytes(&m)?, mesh.origin);
            fsx::write_bytes_atomic(&path, &bytes)?;
        } else {
            glb::write(&path, mesh)?;
        }
        Ok(uri)
    };
    let mut children = vec![];
    let mut all_box = box_of(&root);
    for (q, leaf) in &leaves {
        let q = *q;
        // Cell names: row 0 is the north (as the patch grid), column 0 the west.
        let name = format!("r{}c{}", k - 1 - q / k, q % k);
        let name = name.as_str();
        let b = box_of(leaf);
        all_box = union_box(&all_box, &b);
        children.push(json!({
            "boundingVolume": { "box": b.to_vec() },
            "geometricError": 0.0,
            "content": { "uri": write(name, leaf)? },
        }));
    }
    let enu = enu_frame(geodetic_to_ecef(
        p.lat_deg.to_radians(),
        p.lon_deg.to_radians(),
        p.height,
    ));
    let tileset: Value = json!({
        "asset": { "version": "1.1", "generator": "deocclude gen-scene tileset" },
        "geometricError": (2.0 * root_error).max(1.0),
        "root": {
            "transform": enu.to_cols_array().to_vec(),
            "boundingVolume": { "box": all_box.to_vec() },
            "geometricError": root_error,
            "refine": "REPLACE",
            "content": { "uri": write("root", &root)? },
            "children": children,
        },
        "extras": {
            "deocclude_port": {
                "preset": scene.model.params.preset.as_str(),
                "seed": scene.model.params.seed,
                "lat_lon_h": [p.lat_deg, p.lon_deg, p.height],
                "coarse_step": p.coarse_step,
            }
        }
    });
    fsx::write_json_atomic(&stage.file("tileset.json")?, &tileset)?;
    stage.commit()?;
    let mut vertices = vec![root.vertex_count()];
    let mut triangles = vec![root.triangle_count()];
    vertices.extend(leaves.iter().map(|(_, m)| m.vertex_count()));
    triangles.extend(leaves.iter().map(|(_, m)| m.triangle_count()));
    Ok(TilesetSummary {
        tiles: 1 + leaves.len(),
        levels: 2,
        vertices,
        triangles,
        root_geometric_error: root_error,
    })
}

/// [`write_tileset`] in implicit form ([`ImplicitParams`]).
#[allow(clippy::too_many_arguments)]
fn write_implicit(
    scene: &PortScene,
    out: &Path,
    p: &TilesetParams,
    ip: &ImplicitParams,
    root: &Mesh,
    root_error: f64,
    leaves: &[(usize, Mesh)],
    [w, h]: [f64; 2],
) -> Result<TilesetSummary> {
    let k = p.leaves;
    if !k.is_power_of_two() || p.b3dm || ip.subtree_levels == 0 {
        return Err(Error::invalid(
            "implicit tiling needs a power of two of leaves per side, GLB content and at \
             least one subtree level",
        ));
    }
    let leaf_level = k.trailing_zeros();
    let scheme = if ip.octree {
        Scheme::Octree
    } else {
        Scheme::Quadtree
    };
    // The root volume spans the port exactly in X and Y, so the subdivision's cells are
    // the leaves' cells; triangles cut by centroid reach a little over their cell's edge.
    let mut all_box = box_of(root);
    for (_, m) in leaves {
        all_box = union_box(&all_box, &box_of(m));
    }
    let bx = [
        0.0,
        0.0,
        all_box[2],
        w / 2.0,
        0.0,
        0.0,
        0.0,
        h / 2.0,
        0.0,
        0.0,
        0.0,
        all_box[11],
    ];
    let enu = enu_frame(geodetic_to_ecef(
        p.lat_deg.to_radians(),
        p.lon_deg.to_radians(),
        p.height,
    ));
    let volume = if ip.region {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let q = glam::DVec3::new(sx * bx[3], sy * bx[7], bx[2] + sz * bx[11]);
                    let (lat, lon, hh) = ecef_to_geodetic(enu.transform_point3(q));
                    for (i, v) in [lon, lat, hh].into_iter().enumerate() {
                        lo[i] = lo[i].min(v);
                        hi[i] = hi[i].max(v);
                    }
                }
            }
        }
        json!({ "region": [lo[0], lo[1], hi[0], hi[1], lo[2], hi[2]] })
    } else {
        json!({ "box": bx.to_vec() })
    };
    let (content_t, subtree_t) = match (ip.octree, ip.json_subtrees) {
        (false, j) => (
            "content/{level}/{x}/{y}.glb",
            if j {
                "subtrees/{level}/{x}/{y}.json"
            } else {
                "subtrees/{level}/{x}/{y}.subtree"
            },
        ),
        (true, j) => (
            "content/{level}/{x}/{y}/{z}.glb",
            if j {
                "subtrees/{level}/{x}/{y}/{z}.json"
            } else {
                "subtrees/{level}/{x}/{y}/{z}.subtree"
            },
        ),
    };
    let stage = fsx::StagingDir::new(out)?;
    let at = |level: u32, x: u64, y: u64| ImplicitCoord {
        root: 0,
        level,
        x,
        y,
        z: 0,
    };
    // (tile, has content) for the root, the leaves and every tile between.
    let mut tiles: Vec<(ImplicitCoord, bool)> = vec![(at(0, 0, 0), true)];
    glb::write(&stage.file(&imp::expand(content_t, &tiles[0].0))?, root)?;
    for (q, leaf) in leaves {
        let (x, y) = ((q % k) as u64, (q / k) as u64);
        let c = at(leaf_level, x, y);
        if leaf_level > 0 {
            glb::write(&stage.file(&imp::expand(content_t, &c))?, leaf)?;
        }
        for l in 1..leaf_level {
            let s = leaf_level - l;
            let a = at(l, x >> s, y >> s);
            if !tiles.iter().any(|(t, _)| *t == a) {
                tiles.push((a, false));
            }
        }
        if leaf_level > 0 {
            tiles.push((c, true));
        }
    }
    let sl = ip.subtree_levels;
    let mut subs: std::collections::BTreeMap<(u32, u64, u64, u64), SubtreeBits> =
        Default::default();
    for (c, content) in &tiles {
        let l = c.level % sl;
        let key = (c.level - l, c.x >> l, c.y >> l, c.z >> l);
        let s = subs.entry(key).or_insert_with(|| SubtreeBits {
            contents: vec![Default::default()],
            ..Default::default()
        });
        let bit = imp::level_offset(scheme, l)
            + imp::morton(scheme, c.x - (key.1 << l), c.y - (key.2 << l), 0);
        s.tiles.insert(bit);
        if *content {
            s.contents[0].insert(bit);
        }
    }
    let keys: Vec<_> = subs.keys().copied().collect();
    for key in keys.iter().filter(|k| k.0 > 0) {
        let pk = (key.0 - sl, key.1 >> sl, key.2 >> sl, key.3 >> sl);
        let bit = imp::morton(scheme, key.1 - (pk.1 << sl), key.2 - (pk.2 << sl), 0);
        subs.get_mut(&pk)
            .expect("parent subtree")
            .children
            .insert(bit);
    }
    for (key, bits) in &subs {
        let c = ImplicitCoord {
            root: 0,
            level: key.0,
            x: key.1,
            y: key.2,
            z: key.3,
        };
        let rel = imp::expand(subtree_t, &c);
        let path = stage.file(&rel)?;
        let bin_name = format!(
            "{}.bin",
            path.file_stem().unwrap_or_default().to_string_lossy()
        );
        let (bytes, bin) =
            imp::subtree_bytes(bits, scheme, sl, !ip.json_subtrees, &bin_name, &path)?;
        if let Some(bin) = bin {
            fsx::write_bytes_atomic(&path.with_file_name(&bin_name), &bin)?;
        }
        fsx::write_bytes_atomic(&path, &bytes)?;
    }
    let tileset: Value = json!({
        "asset": { "version": "1.1", "generator": "deocclude gen-scene tileset --implicit" },
        "geometricError": (2.0 * root_error).max(1.0),
        "root": {
            "transform": enu.to_cols_array().to_vec(),
            "boundingVolume": volume,
            "geometricError": root_error,
            "refine": "REPLACE",
            "content": { "uri": content_t },
            "implicitTiling": {
                "subdivisionScheme": if ip.octree { "OCTREE" } else { "QUADTREE" },
                "subtreeLevels": sl,
                "availableLevels": leaf_level + 1,
                "subtrees": { "uri": subtree_t },
            },
        },
        "extras": {
            "deocclude_port": {
                "preset": scene.model.params.preset.as_str(),
                "seed": scene.model.params.seed,
                "lat_lon_h": [p.lat_deg, p.lon_deg, p.height],
                "coarse_step": p.coarse_step,
            }
        }
    });
    fsx::write_json_atomic(&stage.file("tileset.json")?, &tileset)?;
    stage.commit()?;
    let mut vertices = vec![root.vertex_count()];
    let mut triangles = vec![root.triangle_count()];
    vertices.extend(leaves.iter().map(|(_, m)| m.vertex_count()));
    triangles.extend(leaves.iter().map(|(_, m)| m.triangle_count()));
    Ok(TilesetSummary {
        tiles: tiles.len(),
        levels: leaf_level as usize + 1,
        vertices,
        triangles,
        root_geometric_error: root_error,
    })
}
