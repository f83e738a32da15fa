//! Tests of the procedural port generator itself: determinism, the draped and clean
//! surfaces, shadows, the atlas, mesh topology, the GLB round trip and the truth masks.

use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{
    self, PatchEntry, PatchFiles, Scene, SceneManifest, SourceInfo, StageManifest, ToolInfo,
};
use deocclude::mesh::Mesh;
use deocclude_tests::port::{
    self, Kind, PortModel, PortParams, PortScene, Preset, geom, texel_colors,
};
use std::collections::HashMap;
use std::sync::OnceLock;

fn scene() -> &'static PortScene {
    static S: OnceLock<PortScene> = OnceLock::new();
    S.get_or_init(|| port::generate(&PortParams::preset(Preset::Test, 3)).unwrap())
}

/// A lattice of points over `b` (`[min_x, min_y, max_x, max_y]`) at `step` metres.
fn lattice(b: [f64; 4], step: f64) -> impl Iterator<Item = [f64; 2]> {
    let nx = ((b[2] - b[0]) / step).floor() as usize;
    let ny = ((b[3] - b[1]) / step).floor() as usize;
    (0..=ny)
        .flat_map(move |j| (0..=nx).map(move |i| [b[0] + i as f64 * step, b[1] + j as f64 * step]))
}

/// The exact scene position of a mesh vertex (positions are f32 multiples of the cell).
fn on_grid(v: &[f32; 3], cell: f64) -> [f64; 2] {
    let i = (v[0] as f64 / cell).round();
    let j = (v[1] as f64 / cell).round();
    assert!((i * cell - v[0] as f64).abs() < 1e-4 && (j * cell - v[1] as f64).abs() < 1e-4);
    [i * cell, j * cell]
}

/// The square of half-side `r` around `p`.
fn square(p: [f64; 2], r: f64) -> Vec<[f64; 2]> {
    vec![
        [p[0] - r, p[1] - r],
        [p[0] + r, p[1] - r],
        [p[0] + r, p[1] + r],
        [p[0] - r, p[1] + r],
    ]
}

#[test]
fn same_seed_same_bytes_other_seed_other_scene() {
    let p = PortParams::preset(Preset::Test, 3);
    let a = port::generate(&p).unwrap();
    let b = scene();
    assert!(a.mesh == b.mesh && a.clean_mesh == b.clean_mesh);
    let d1 = tempfile::tempdir().unwrap();
    let d2 = tempfile::tempdir().unwrap();
    a.write(d1.path()).unwrap();
    b.write(d2.path()).unwrap();
    for f in ["port.glb", "port-clean.glb", "port.json"] {
        let x = std::fs::read(d1.path().join(f)).unwrap();
        let y = std::fs::read(d2.path().join(f)).unwrap();
        assert!(x == y, "{f} differs between two runs");
    }
    let c = port::generate(&PortParams::preset(Preset::Test, 4)).unwrap();
    assert_ne!(c.model.occluders, b.model.occluders);
}

#[test]
fn clean_surface_is_the_bare_ground() {
    let s = scene();
    let m = &s.model;
    let cell = m.params.cell;
    let qe = m.ground.quay_edge_y;
    // Every clean vertex is the analytic ground at its position.
    for p in &s.clean_mesh.primitives {
        for v in &p.positions {
            let [x, y] = on_grid(v, cell);
            let g = m.ground_height(x, y) as f32;
            assert_eq!(v[2], g, "clean vertex {v:?}");
        }
    }
    // And between vertices: planar pieces, so the grid is exact away from the quay step.
    let [w, h] = m.extent();
    let mut worst = 0.0f64;
    for p in lattice([0.0, 0.0, w, h], 0.137) {
        if (p[1] - qe).abs() <= cell + 1e-9 {
            continue;
        }
        let c = s.clean_height(p[0], p[1]).unwrap();
        worst = worst.max((c - m.ground_height(p[0], p[1])).abs());
    }
    assert!(
        worst < 1e-4,
        "clean surface departs from the ground by {worst} m"
    );
    // The quay step itself is there: water south, quay north, within one cell.
    let x = 0.5 * w;
    assert!(s.clean_height(x, qe - cell - 0.01).unwrap().abs() < 1e-6);
    assert!(s.clean_height(x, qe + cell + 0.01).unwrap() > 2.4);
}

#[test]
fn occluders_raise_the_surface_and_ramps_are_one_cell_wide() {
    let s = scene();
    let m = &s.model;
    let cell = m.params.cell;
    // The draped mesh's vertices are the true surface at their positions.
    for p in &s.mesh.primitives {
        for v in &p.positions {
            let [x, y] = on_grid(v, cell);
            let t = m.true_surface(x, y) as f32;
            assert_eq!(v[2], t, "vertex {v:?}");
        }
    }
    let kinds: Vec<Kind> = m.occluders.iter().map(|o| o.kind).collect();
    for k in [Kind::Car, Kind::Container, Kind::Vessel] {
        assert!(kinds.contains(&k), "no {k:?} in the test scene");
    }
    let r = cell + 1e-6;
    for o in &m.occluders {
        let b = geom::bbox(&o.footprint);
        let (mut inside, mut at_top) = (0usize, 0usize);
        for p in lattice(
            [
                b[0] - 3.0 * cell,
                b[1] - 3.0 * cell,
                b[2] + 3.0 * cell,
                b[3] + 3.0 * cell,
            ],
            0.05,
        ) {
            let sq = square(p, r);
            let z = s.surface_height(p[0], p[1]).unwrap();
            // Farther than one cell outside every footprint: the clean ground.
            if !m
                .occluders
                .iter()
                .any(|q| geom::overlaps(&sq, &q.footprint))
            {
                let c = s.clean_height(p[0], p[1]).unwrap();
                assert!(
                    (z - c).abs() < 1e-4,
                    "occluder {} raises {p:?} by {} m",
                    o.id,
                    z - c
                );
                continue;
            }
            // Deeper than one cell inside a part and clear of higher parts: its top.
            for part in &o.parts {
                if sq.iter().all(|&c| geom::contains(&part.polygon, c))
                    && !o
                        .parts
                        .iter()
                        .any(|q| q.top_z > part.top_z && geom::overlaps(&sq, &q.polygon))
                {
                    assert!(
                        (z - part.top_z).abs() < 1e-4,
                        "{p:?}: {z} vs top {}",
                        part.top_z
                    );
                    inside += 1;
                    at_top += ((z - o.top_z).abs() < 1e-4) as usize;
                }
            }
        }
        assert!(
            inside > 0 && at_top > 0,
            "occluder {} never reaches its height",
            o.id
        );
        // The height recorded is the one reached.
        assert!((o.top_z - o.base_z - o.height).abs() < 1e-5);
    }
}

#[test]
fn shadows_fall_away_from_the_sun_with_the_right_length() {
    let s = scene();
    let m = &s.model;
    let sun = m.sun();
    let h = sun.horizontal();
    let polys = m.shadow_polygons();
    for (o, sh) in m.occluders.iter().zip(&polys) {
        assert_eq!(o.id, sh.occluder);
        for (part, poly) in o.parts.iter().zip(&sh.polygons) {
            let c = geom::centroid(&part.polygon);
            let sc = geom::centroid(poly);
            let along = (sc[0] - c[0]) * h[0] + (sc[1] - c[1]) * h[1];
            assert!(along < 0.0, "occluder {} casts towards the sun", o.id);
            // The swept polygon reaches exactly one shadow length beyond the part.
            let reach = |p: &[[f64; 2]]| {
                p.iter()
                    .map(|q| -(q[0] * h[0] + q[1] * h[1]))
                    .fold(f64::MIN, f64::max)
            };
            let extra = reach(poly) - reach(&part.polygon);
            let want = sun.shadow_length(part.top_z - o.base_z);
            assert!(
                (extra - want).abs() < 1e-6,
                "shadow length {extra} vs {want}"
            );
        }
    }
    // Every truth shadow point sees an occluder when walking towards the sun, within the
    // longest shadow; and the texture is darker there by the shadow factor.
    let [w, hh] = m.extent();
    let longest = sun.shadow_length(m.occluders.iter().map(|o| o.top_z).fold(0.0, f64::max));
    let (mut n, mut n_sun_side) = (0usize, 0usize);
    for p in lattice([0.0, 0.0, w, hh], 0.31) {
        if !s.is_shadow(p[0], p[1]) {
            continue;
        }
        n += 1;
        let ray = |d: f64| [p[0] + d * h[0] * longest, p[1] + d * h[1] * longest];
        let hit = m
            .occluders
            .iter()
            .any(|o| geom::segment_hits(&o.footprint, p, ray(1.0)));
        assert!(hit, "shadow at {p:?} has no occluder towards the sun");
        let back = m
            .occluders
            .iter()
            .any(|o| geom::segment_hits(&o.footprint, p, ray(-1.0)));
        n_sun_side += back as usize;
        let (occ, clean) = texel_colors(m, p[0], p[1]);
        for ch in 0..3 {
            let want = clean[ch] as f64 * m.params.shadow_factor[ch];
            assert!(
                (occ[ch] as f64 - want).abs() <= 1.0,
                "{p:?}: {occ:?} vs {clean:?}"
            );
        }
    }
    assert!(n > 500, "only {n} shadow samples");
    assert!(
        2 * n_sun_side < n,
        "shadows look symmetric: {n_sun_side} of {n}"
    );
}

#[test]
fn a_lone_box_casts_exactly_its_swept_shadow() {
    // One container on the flat part of the quay, sun from the south-east: the truth
    // shadow is the footprint swept by height / tan(elevation) away from the sun.
    let base = scene();
    let g = base.model.ground.clone();
    let mut params = base.model.params.clone();
    params.sun = port::Sun {
        azimuth_deg: 120.0,
        elevation_deg: 40.0,
    };
    let c = [30.0, g.quay_edge_y + 3.3];
    let foot = geom::rect(c, 6.06, 2.44, 0.3);
    let z0 = g.height(c[0], c[1]);
    let mut o = base
        .model
        .occluders
        .iter()
        .find(|o| o.kind == Kind::Container)
        .unwrap()
        .clone();
    o.footprint = foot.clone();
    o.parts[0].polygon = foot.clone();
    o.base_z = z0;
    o.height = 2.6;
    o.top_z = z0 + 2.6;
    o.parts[0].top_z = z0 + 2.6;
    let m = PortModel::new(
        params.clone(),
        g.clone(),
        base.model.layout.clone(),
        vec![o],
    );
    // The quay slopes a little, so compare with sweeps a few millimetres shorter and longer.
    let h = |d: f64| params.sun.shadow_offset(2.6 + d);
    let (inner, outer) = (geom::sweep(&foot, h(-0.01)), geom::sweep(&foot, h(0.01)));
    let (mut n, mut bad) = (0, 0);
    for p in lattice([c[0] - 10.0, c[1] - 5.0, c[0] + 10.0, c[1] + 5.0], 0.0371) {
        let want_in = geom::contains(&inner, p) && !geom::contains(&foot, p);
        let want_out = !geom::contains(&outer, p) || geom::contains(&foot, p);
        let got = m.is_shadow(p[0], p[1]);
        n += got as usize;
        bad += ((want_in && !got) || (want_out && got)) as usize;
    }
    let want_area = geom::area(&geom::sweep(&foot, h(0.0))) - geom::area(&foot);
    assert_eq!(bad, 0);
    let area = n as f64 * 0.0371 * 0.0371;
    assert!(
        (area / want_area - 1.0).abs() < 0.02,
        "shadow {area} m² vs {want_area} m²"
    );
    assert!(want_area > 6.0 * 2.0);
}

#[test]
fn atlas_charts_are_disjoint_and_uvs_hit_the_painted_texels() {
    let s = scene();
    let a = &s.atlas;
    assert!(
        a.charts.len() >= 4 && a.charts.len() <= 12,
        "{} charts",
        a.charts.len()
    );
    let rotations: std::collections::HashSet<u32> = a.charts.iter().map(|c| c.rotation).collect();
    assert!(rotations.len() >= 2, "all charts share one rotation");
    for page in &a.pages {
        assert!(page[0] <= 8192 && page[1] <= 8192);
    }
    for (i, c) in a.charts.iter().enumerate() {
        let sc = c.slot(a.gutter);
        let [pw, ph] = a.pages[c.page];
        assert!(sc[2] <= pw && sc[3] <= ph, "chart {i} leaves its page");
        for d in &a.charts[i + 1..] {
            let sd = d.slot(a.gutter);
            let apart = c.page != d.page
                || sc[2] <= sd[0]
                || sd[2] <= sc[0]
                || sc[3] <= sd[1]
                || sd[3] <= sc[1];
            assert!(apart, "charts {} and {} overlap", c.id, d.id);
        }
    }
    // Every UV lies in [0, 1]; at triangle centroids (strictly inside a chart) the
    // interpolated UV falls in the texel painted for a point within half a texel of the
    // centroid, with exactly that colour (both textures).
    let t = a.texel;
    let (mesh, clean) = s.meshes();
    let mut checked = 0;
    for (mi, m) in [mesh, clean].into_iter().enumerate() {
        for prim in &m.primitives {
            let tex = m.materials[prim.material.unwrap()]
                .base_color_texture
                .as_ref()
                .unwrap();
            let img = &m.images[tex.image].image;
            let uv = prim.uv0.as_ref().unwrap();
            assert!(
                uv.iter()
                    .all(|q| (0.0..=1.0).contains(&q[0]) && (0.0..=1.0).contains(&q[1]))
            );
            for tri in prim.indices.iter().step_by(53) {
                let mean = |f: &dyn Fn(usize) -> f64| {
                    tri.iter().map(|&i| f(i as usize)).sum::<f64>() / 3.0
                };
                let (x, y) = (
                    mean(&|i| prim.positions[i][0] as f64),
                    mean(&|i| prim.positions[i][1] as f64),
                );
                let u = mean(&|i| uv[i][0] as f64) * img.width() as f64;
                let v = mean(&|i| uv[i][1] as f64) * img.height() as f64;
                let (ix, iy) = (u.floor() as u32, v.floor() as u32);
                let chart = a
                    .charts
                    .iter()
                    .find(|c| {
                        let sl = c.slot(0);
                        c.page == tex.image
                            && ix >= sl[0]
                            && ix < sl[2]
                            && iy >= sl[1]
                            && iy < sl[3]
                    })
                    .unwrap_or_else(|| {
                        panic!("centroid ({x}, {y}) maps to texel {ix},{iy} in no chart")
                    });
                let w = chart.from_page(t, ix as f64 + 0.5, iy as f64 + 0.5);
                assert!(
                    (w[0] - x).abs() <= 0.5 * t + 1e-4 && (w[1] - y).abs() <= 0.5 * t + 1e-4,
                    "texel {ix},{iy} shows {w:?}, centroid at ({x}, {y})"
                );
                let want = texel_colors(&s.model, w[0], w[1]);
                let want = if mi == 0 { want.0 } else { want.1 };
                assert_eq!(&img.get_pixel(ix, iy).0[..3], &want[..], "texel {ix},{iy}");
                checked += 1;
            }
        }
    }
    assert!(checked > 4000, "{checked}");
}

/// A grid post `(i, j)`.
type Post = (i64, i64);

/// Boundary loops of a mesh, vertices welded by position.
fn boundary_loops(m: &Mesh, cell: f64) -> (usize, usize, usize) {
    let key = |v: &[f32; 3]| {
        (
            (v[0] as f64 / cell).round() as i64,
            (v[1] as f64 / cell).round() as i64,
        )
    };
    let mut directed: HashMap<(Post, Post), u32> = HashMap::new();
    for p in &m.primitives {
        for t in &p.indices {
            for e in 0..3 {
                let a = key(&p.positions[t[e] as usize]);
                let b = key(&p.positions[t[(e + 1) % 3] as usize]);
                *directed.entry((a, b)).or_default() += 1;
            }
        }
    }
    assert!(
        directed.values().all(|&n| n == 1),
        "a directed edge is used twice (flipped or duplicated triangle)"
    );
    let boundary: Vec<_> = directed
        .keys()
        .filter(|(a, b)| !directed.contains_key(&(*b, *a)))
        .copied()
        .collect();
    let mut next: HashMap<(i64, i64), (i64, i64)> = HashMap::new();
    for (a, b) in &boundary {
        assert!(
            next.insert(*a, *b).is_none(),
            "boundary vertex {a:?} is pinched"
        );
    }
    let mut seen = std::collections::HashSet::new();
    let mut loops = 0;
    let mut longest = 0;
    for &(start, _) in &boundary {
        if seen.contains(&start) {
            continue;
        }
        loops += 1;
        let (mut v, mut len) = (start, 0);
        while seen.insert(v) {
            v = next[&v];
            len += 1;
        }
        longest = longest.max(len);
    }
    (loops, longest, boundary.len())
}

#[test]
fn mesh_is_one_sheet_with_one_outer_boundary() {
    let s = scene();
    let (nx, ny) = s.model.params.cells();
    for m in [&s.mesh, &s.clean_mesh] {
        m.validate(std::path::Path::new("generated")).unwrap();
        assert_eq!(m.triangle_count(), 2 * nx * ny);
        let (loops, longest, edges) = boundary_loops(m, s.model.params.cell);
        assert_eq!((loops, longest, edges), (1, 2 * (nx + ny), 2 * (nx + ny)));
    }
}

#[test]
fn glb_round_trip_keeps_the_mesh() {
    let s = scene();
    let dir = tempfile::tempdir().unwrap();
    s.write(dir.path()).unwrap();
    let limits = deocclude::mesh::MeshLimits::default();
    for (f, m) in [("port.glb", &s.mesh), ("port-clean.glb", &s.clean_mesh)] {
        let back = deocclude::mesh::load(&dir.path().join(f), None, &limits).unwrap();
        assert_eq!(back.origin, s.model.params.origin);
        assert_eq!(back.triangle_count(), m.triangle_count());
        assert!(
            back.primitives
                .iter()
                .zip(&m.primitives)
                .all(|(a, b)| a.positions == b.positions
                    && a.uv0 == b.uv0
                    && a.indices == b.indices),
            "{f}: geometry changed"
        );
        assert!(
            back.images
                .iter()
                .zip(&m.images)
                .all(|(a, b)| a.image == b.image),
            "{f}: texture changed"
        );
    }
    // port.json reads back into the same model.
    let back = PortModel::from_json(&dir.path().join("port.json")).unwrap();
    assert_eq!(back.occluders, s.model.occluders);
    assert_eq!(back.params, s.model.params);
}

/// A scene manifest over the port, as bev-render would write it, with its own origin.
fn fake_scene(dir: &std::path::Path, origin: [f64; 3], b: Bounds, gsd: f64, size: u32) -> Scene {
    let grid = Grid::covering(&b, gsd, size, 0.5).unwrap();
    let mut patches = vec![];
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let id = manifest::patch_id(row, col);
            let (x0, y0) = grid.patch_nw(row, col);
            patches.push(PatchEntry {
                id: id.clone(),
                row,
                col,
                x0,
                y0,
                width: size,
                height: size,
                view: grid.view_matrix(row, col, 100.0).to_cols_array(),
                projection: grid.projection_matrix(0.0, 200.0).to_cols_array(),
                files: PatchFiles {
                    color: format!("color/{id}.png"),
                    height: format!("height/{id}.exr"),
                    height16: Some(format!("height16/{id}.tif")),
                    coverage: Some(format!("coverage/{id}.png")),
                },
            });
        }
    }
    let m = SceneManifest {
        version: deocclude::CONTRACT_VERSION,
        tool: ToolInfo::new("test", "0"),
        source: SourceInfo {
            path: "port.glb".into(),
            sha256: String::new(),
            format: "glb".into(),
            up_axis: "y".into(),
        },
        origin,
        crs: None,
        georef: None,
        bounds: b,
        grid,
        core: None,
        height_min: 0.0,
        height_max: 30.0,
        eye_z: 100.0,
        near: 0.0,
        far: 200.0,
        patches,
    };
    deocclude::fsx::write_json_atomic(&dir.join("manifest.json"), &m).unwrap();
    Scene::open(dir).unwrap()
}

#[test]
fn truth_masks_match_the_footprints_in_any_frame() {
    let s = scene();
    let m = &s.model;
    let [w, h] = m.extent();
    let gsd = 0.1;
    // A bev-render frame shifted by (10, −5) m from the port's.
    let shift = [10.0, -5.0];
    let origin = [
        m.params.origin[0] + shift[0],
        m.params.origin[1] + shift[1],
        0.0,
    ];
    let b = Bounds {
        min_x: -shift[0],
        min_y: -shift[1],
        max_x: w - shift[0],
        max_y: h - shift[1],
    };
    let sdir = tempfile::tempdir().unwrap();
    let sc = fake_scene(sdir.path(), origin, b, gsd, 256);
    let out = tempfile::tempdir().unwrap();
    let tdir = out.path().join("truth");
    let sum = port::write_truth_masks(m, None, &sc, &tdir, true).unwrap();
    let tm = StageManifest::open(&tdir, "truth", Some(&sc.manifest)).unwrap();
    assert_eq!(sum.patches, sc.manifest.patches.len());
    // Over the mosaic (owner patch per pixel) the occluder area equals the footprints'.
    let grid = sc.manifest.grid;
    let masks: Vec<_> = sc
        .manifest
        .patches
        .iter()
        .map(|p| {
            deocclude::raster::read_gray8(&tm.file(&tdir, &p.id, "occluders").unwrap()).unwrap()
        })
        .collect();
    let shadows: Vec<_> = sc
        .manifest
        .patches
        .iter()
        .map(|p| deocclude::raster::read_gray8(&tm.file(&tdir, &p.id, "shadow").unwrap()).unwrap())
        .collect();
    let (gw, gh) = grid.global_size();
    let (mut occ_px, mut both) = (0u64, 0u64);
    for gr in 0..gh as i64 {
        for gc in 0..gw as i64 {
            let (i, x, y) = deocclude::mosaic::locate(&grid, gc, gr).unwrap();
            let o = masks[i].get_pixel(x, y).0[0] == 255;
            let sh = shadows[i].get_pixel(x, y).0[0] == 255;
            occ_px += o as u64;
            both += (o && sh) as u64;
            if (gc * 7 + gr * 13) % 101 == 0 {
                let (px, py) = grid.pixel_center(gc as f64, gr as f64);
                let (px, py) = (px + shift[0], py + shift[1]);
                assert_eq!(o, m.is_occluder(px, py), "pixel {gc},{gr}");
                assert_eq!(sh, m.is_shadow(px, py), "pixel {gc},{gr}");
            }
        }
    }
    assert_eq!(both, 0, "a pixel is both occluder and shadow");
    // The in-memory helpers give the same masks as the files, and heights on the raster.
    let p0 = &sc.manifest.patches[1];
    let (occ, sh) = port::masks_at(
        m,
        p0.x0 + shift[0],
        p0.y0 + shift[1],
        gsd,
        p0.width,
        p0.height,
    );
    assert!(occ == masks[1] && sh == shadows[1]);
    let hm = s.clean_height_map(p0.x0 + shift[0], p0.y0 + shift[1], gsd, p0.width, p0.height);
    let (c, r) = (100u32, 37u32);
    let (x, y) = (
        p0.x0 + shift[0] + (c as f64 + 0.5) * gsd,
        p0.y0 + shift[1] - (r as f64 + 0.5) * gsd,
    );
    assert_eq!(hm.get(c, r), s.clean_height(x, y).unwrap() as f32);
    let area: f64 = m.occluders.iter().map(|o| geom::area(&o.footprint)).sum();
    let measured = occ_px as f64 * gsd * gsd;
    assert!(
        (measured / area - 1.0).abs() < 0.02,
        "mask area {measured} m² vs footprints {area} m²"
    );
}

#[test]
fn parameters_are_checked() {
    let mut p = PortParams::preset(Preset::Test, 1);
    p.cell = 0.0;
    assert!(port::generate(&p).is_err());
    let mut p = PortParams::preset(Preset::Test, 1);
    p.sun.elevation_deg = 2.0;
    assert!(
        port::generate(&p)
            .unwrap_err()
            .to_string()
            .contains("elevation")
    );
    let mut p = PortParams::preset(Preset::Test, 1);
    p.size = [10.0, 10.0];
    assert!(port::generate(&p).is_err());
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("port.json");
    std::fs::write(&f, b"{\"params\": 3}").unwrap();
    let e = PortModel::from_json(&f).unwrap_err().to_string();
    assert!(e.contains("port.json"), "{e}");
}

#[test]
fn hard_cases_are_in_the_demo_like_presets_with_their_truth() {
    use deocclude_tests::port::{Class, StructureKind};
    for (preset, seed) in [(Preset::Quality, 1), (Preset::Demo, 1), (Preset::Port2, 2)] {
        let m = PortModel::layout(&PortParams::preset(preset, seed)).unwrap();
        let g = &m.ground;
        let qe = g.quay_edge_y;
        let st = |k: StructureKind| g.structures.iter().find(|s| s.kind == k).unwrap();
        // A vessel flush against the quay: its hull reaches over the quay edge, and the
        // clean ground under the overhang is the quay, south of the edge the water.
        let v = m
            .occluders
            .iter()
            .filter(|o| o.kind.class() == Class::Vessel)
            .max_by(|a, b| a.length.total_cmp(&b.length))
            .unwrap();
        let b = geom::bbox(&v.footprint);
        assert!(
            b[1] < qe && b[3] > qe + 0.3,
            "{preset:?}: hull {b:?}, quay at {qe}"
        );
        let x = 0.5 * (b[0] + b[2]);
        assert!(m.is_occluder(x, qe + 0.2) && m.ground_height(x, qe + 0.2) > 2.4);
        assert_eq!(m.ground_height(x, qe - 0.2), g.water_z);
        // Its shadow falls across the quay edge: shadowed ground on both sides near it.
        let shadowed = |lo: f64, hi: f64| {
            lattice([b[0] - 20.0, lo, b[2] + 20.0, hi], 0.25).any(|p| m.is_shadow(p[0], p[1]))
        };
        assert!(
            shadowed(qe + 0.1, qe + 3.0),
            "{preset:?}: no vessel shadow on the quay"
        );
        // A boat at the pier, its hull over the pier's edge.
        let pier = st(StructureKind::Pier);
        let boat = m
            .occluders
            .iter()
            .find(|o| o.kind.class() == Class::Vessel && o.length < 10.0)
            .expect("a boat");
        assert!(boat.footprint.iter().any(|p| pier.contains(p[0], p[1])));
        assert!(boat.footprint.iter().any(|p| !pier.contains(p[0], p[1])));
        // Trucks backed onto the loading dock in front of the warehouse.
        let dock = st(StructureKind::Dock);
        let building = st(StructureKind::Building);
        assert!(building.z > dock.z && dock.z > g.quay_z);
        let trucks: Vec<_> = m
            .occluders
            .iter()
            .filter(|o| o.kind == Kind::Truck)
            .collect();
        assert!(!trucks.is_empty(), "{preset:?}: no truck");
        for t in &trucks {
            assert_eq!(t.kind.class(), Class::Vehicle);
            assert!(t.footprint.iter().any(|p| dock.contains(p[0], p[1])));
        }
        // Markings in the clean texture: lane lines in the yard, partly in container
        // shadow; crane rails on the apron.
        let l = &m.layout;
        assert!(!l.yard_lanes.is_empty() && l.rails.len() == 2);
        let (x0, x1) = (l.yard[0], l.yard[2]);
        let yellow = |p: [u8; 3]| p[0] > 150 && p[2] < 110;
        // Any lane: which one the stacks' shadows reach depends on the sun and the rows.
        let on_lane: Vec<[f64; 2]> = l
            .yard_lanes
            .iter()
            .flat_map(|&lane| {
                // The lane's centre line and its white edge lines 2 m either side.
                [-2.0, 0.0, 2.0]
                    .into_iter()
                    .flat_map(move |d| lattice([x0, lane + d, x1, lane + d], 0.1))
            })
            .filter(|p| {
                let c = texel_colors(&m, p[0], p[1]).1;
                yellow(c) || c.iter().all(|&v| v > 190)
            })
            .collect();
        assert!(on_lane.len() > 20, "{preset:?}: no lane paint in the yard");
        assert!(
            on_lane.iter().any(|p| m.is_shadow(p[0], p[1])),
            "{preset:?}: no container shadow across a lane line"
        );
        let rail = texel_colors(&m, 0.5 * (x0 + x1), l.rails[0]).1;
        assert!(rail[0] > 170, "rail head {rail:?}");
    }
}
