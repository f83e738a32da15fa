//! The generated port scene prepared the way the pipeline would leave it for remesh:
//! `port.glb` rendered by bev-render, masks = the generator's true occluder footprints
//! dilated, inpainted color and height = the render of `port-clean.glb` (the truth)
//! inside the mask and the source render outside.

#![allow(dead_code)]

use deocclude::fsx;
use deocclude::manifest::{
    MANIFEST_FILE, Scene, SourceInfo, StageManifest, StagePatch, ToolInfo, keys,
};
use deocclude::mesh::{self, Mesh, MeshLimits};
use deocclude::raster;
use deocclude_tests::port::{self, PortParams, PortScene, Preset};
use image::{GrayImage, Luma};
use std::path::{Path, PathBuf};

pub const GSD: f64 = 0.1;
pub const PATCH: u32 = 256;
/// Mask dilation in pixels (0.5 m: covers the one-cell ramps a DSM mesh drapes around
/// every occluder).
pub const DILATE: i64 = 5;

pub struct Fixture {
    pub dir: tempfile::TempDir,
    pub port: PortScene,
    pub mesh_path: PathBuf,
    pub clean_path: PathBuf,
    pub scene: PathBuf,
    pub truth: PathBuf,
    pub masks: PathBuf,
    pub inpainted: PathBuf,
}

impl Fixture {
    pub fn out(&self) -> PathBuf {
        self.dir.path().join("out").join("remeshed.glb")
    }
    pub fn args(&self) -> remesh::Args {
        remesh::Args {
            mesh: self.mesh_path.clone(),
            dsm: None,
            mesh_input: Default::default(),
            scene: self.scene.clone(),
            masks: self.masks.clone(),
            inpainted: self.inpainted.clone(),
            out: self.out(),
            merge_distance: 0.4,
            merge_tolerance: 0.05,
            atlas_max: 8192,
            atlas_margin: 4,
            chunk_triangles: remesh::tiles::DEFAULT_CHUNK_TRIANGLES,
            output: Default::default(),
            force: false,
            run: deocclude::cli::Run::quiet(),
        }
    }
}

pub fn source_for(path: &Path) -> SourceInfo {
    SourceInfo {
        path: path.file_name().unwrap().to_string_lossy().into_owned(),
        sha256: fsx::sha256_file(path).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    }
}

pub fn render(mesh: &Mesh, path: &Path, bounds: Option<deocclude::grid::Bounds>, out: &Path) {
    let opts = bev_render::RenderOptions {
        gsd: Some(GSD),
        patch_size: PATCH,
        overlap: 0.5,
        bounds,
        quiet: true,
    };
    bev_render::render_scene(mesh, source_for(path), &opts, out).unwrap();
}

fn dilate(m: &GrayImage, r: i64) -> GrayImage {
    let (w, h) = (m.width() as i64, m.height() as i64);
    GrayImage::from_fn(m.width(), m.height(), |x, y| {
        for dy in -r..=r {
            for dx in -r..=r {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                if xx >= 0
                    && yy >= 0
                    && xx < w
                    && yy < h
                    && m.get_pixel(xx as u32, yy as u32).0[0] > 0
                {
                    return Luma([255]);
                }
            }
        }
        Luma([0])
    })
}

pub fn fixture(seed: u64) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let params = PortParams::preset(Preset::Test, seed);
    let port = port::generate(&params).unwrap();
    let mesh_path = dir.path().join("port.glb");
    let clean_path = dir.path().join("port-clean.glb");
    mesh::glb::write(&mesh_path, &port.mesh).unwrap();
    mesh::glb::write(&clean_path, &port.clean_mesh).unwrap();
    let scene = dir.path().join("scene");
    let truth = dir.path().join("truth");
    let mesh = mesh::load(&mesh_path, None, &MeshLimits::default()).unwrap();
    render(&mesh, &mesh_path, None, &scene);
    let sc = Scene::open(&scene).unwrap();
    let clean = mesh::load(&clean_path, None, &MeshLimits::default()).unwrap();
    render(&clean, &clean_path, Some(sc.manifest.bounds), &truth);
    let tr = Scene::open(&truth).unwrap();
    assert_eq!(sc.manifest.grid, tr.manifest.grid);

    let masks = dir.path().join("masks");
    let inpainted = dir.path().join("inpainted");
    let mut mm = StageManifest::new("masks", ToolInfo::new("remesh-tests", "0"));
    let mut im = StageManifest::new("inpainted", ToolInfo::new("remesh-tests", "0"));
    for (i, p) in sc.manifest.patches.iter().enumerate() {
        let (occ, _) = port::truth::patch_masks(&port.model, &sc, i);
        let m = dilate(&occ, DILATE);
        let mrel = format!("mask/{}.png", p.id);
        raster::write_png(&masks.join(&mrel), &m).unwrap();
        mm.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(keys::MASK.to_string(), mrel)].into(),
        });
        let src_c = raster::read_rgb(&sc.path(&p.files.color).unwrap()).unwrap();
        let src_h = raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap();
        let tp = &tr.manifest.patches[i];
        let mut c = raster::read_rgb(&tr.path(&tp.files.color).unwrap()).unwrap();
        let mut h = raster::read_exr(&tr.path(&tp.files.height).unwrap()).unwrap();
        for (x, y, v) in m.enumerate_pixels() {
            if v.0[0] == 0 {
                c.put_pixel(x, y, *src_c.get_pixel(x, y));
                h.set(x, y, src_h.get(x, y));
            }
        }
        let crel = format!("color/{}.png", p.id);
        let hrel = format!("height/{}.exr", p.id);
        raster::write_png(&inpainted.join(&crel), &c).unwrap();
        raster::write_exr(&inpainted.join(&hrel), &h).unwrap();
        im.patches.push(StagePatch {
            id: p.id.clone(),
            files: [
                (keys::COLOR.to_string(), crel),
                (keys::HEIGHT.to_string(), hrel),
            ]
            .into(),
        });
    }
    fsx::write_json_atomic(&masks.join(MANIFEST_FILE), &mm).unwrap();
    fsx::write_json_atomic(&inpainted.join(MANIFEST_FILE), &im).unwrap();
    Fixture {
        dir,
        port,
        mesh_path,
        clean_path,
        scene,
        truth,
        masks,
        inpainted,
    }
}

/// Closest point of triangle `abc` to `p` (Ericson, Real-Time Collision Detection 5.1.5).
fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let sub = |u: [f64; 3], v: [f64; 3]| [u[0] - v[0], u[1] - v[1], u[2] - v[2]];
    let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    let add =
        |u: [f64; 3], v: [f64; 3], s: f64| [u[0] + v[0] * s, u[1] + v[1] * s, u[2] + v[2] * s];
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return add(b, sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [
        a[0] + ab[0] * v + ac[0] * w,
        a[1] + ab[1] * v + ac[1] * w,
        a[2] + ab[2] * v + ac[2] * w,
    ]
}

/// Euclidean distance from `p` (scene frame) to the clean truth surface, searched within
/// `reach` metres horizontally (beyond that it returns at least `reach`).
pub fn dist_to_clean(port: &PortScene, p: [f64; 3], reach: f64) -> f64 {
    let g = &port.clean;
    let cell = g.cell;
    let i0 = (((p[0] - reach) / cell).floor().max(0.0)) as usize;
    let j0 = (((p[1] - reach) / cell).floor().max(0.0)) as usize;
    let i1 = (((p[0] + reach) / cell).floor() as usize).min(g.nx - 1);
    let j1 = (((p[1] + reach) / cell).floor() as usize).min(g.ny - 1);
    let post = |i: usize, j: usize| [i as f64 * cell, j as f64 * cell, g.post(i, j) as f64];
    let mut best = f64::INFINITY;
    for j in j0..=j1 {
        for i in i0..=i1 {
            let (p00, p10, p11, p01) = (
                post(i, j),
                post(i + 1, j),
                post(i + 1, j + 1),
                post(i, j + 1),
            );
            for (a, b, c) in [(p00, p10, p11), (p00, p11, p01)] {
                let q = closest_on_triangle(p, a, b, c);
                let d =
                    ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt();
                best = best.min(d);
            }
        }
    }
    best
}

/// Runs `node tools/validate-gltf.mjs FILE`: `Some(report)` when it ran, `None` (the test
/// skipped, see `deocclude::testkit`) when node or the validator is missing.
pub fn validate_gltf(file: &Path) -> Option<(bool, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let script = root.join("tools/validate-gltf.mjs");
    let out = match std::process::Command::new("node")
        .arg(&script)
        .arg(file)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            deocclude::testkit::skip_current(&format!("glTF validator: cannot run node ({e})"));
            return None;
        }
    };
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    match out.status.code() {
        Some(0) => Some((true, text)),
        Some(1) => Some((false, text)),
        _ => {
            deocclude::testkit::skip_current(&format!("glTF validator: {}", text.trim()));
            None
        }
    }
}
