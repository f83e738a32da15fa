//! Helpers shared by the integration tests: synthetic scenes and masks on disk, and the
//! paths of the real data.
#![allow(dead_code)]

use deocclude::fsx;
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{
    self, PatchEntry, PatchFiles, SceneManifest, SourceInfo, StageManifest, StagePatch, ToolInfo,
    keys,
};
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Luma, Rgb, RgbImage};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A scene defined by functions of the global pixel (gx, gy).
pub struct Synthetic<'a> {
    pub patch: u32,
    pub overlap: f64,
    /// Global size in pixels (the lattice is at least this big).
    pub width: u32,
    pub height: u32,
    pub color: &'a dyn Fn(u32, u32) -> [u8; 3],
    pub z: &'a dyn Fn(u32, u32) -> f32,
    pub mask: &'a dyn Fn(u32, u32) -> bool,
}

impl Synthetic<'_> {
    pub fn grid(&self) -> Grid {
        let gsd = 0.1;
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: self.width as f64 * gsd,
            max_y: self.height as f64 * gsd,
        };
        Grid::covering(&b, gsd, self.patch, self.overlap).unwrap()
    }

    /// Writes `dir/scene` and `dir/masks`; returns their paths.
    pub fn write(&self, dir: &Path) -> (PathBuf, PathBuf) {
        let grid = self.grid();
        let scene = dir.join("scene");
        let masks = dir.join("masks");
        let n = grid.patch_size;
        let mut patches = vec![];
        let mut mpatches = vec![];
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                let id = manifest::patch_id(row, col);
                let (ox, oy) = grid.patch_origin_px(row, col);
                let (ox, oy) = (ox as u32, oy as u32);
                let rgb = RgbImage::from_fn(n, n, |x, y| Rgb((self.color)(ox + x, oy + y)));
                let mut hm = HeightMap::new(n, n, 0.0);
                for y in 0..n {
                    for x in 0..n {
                        hm.set(x, y, (self.z)(ox + x, oy + y));
                    }
                }
                let m = GrayImage::from_fn(n, n, |x, y| {
                    Luma([if (self.mask)(ox + x, oy + y) { 255 } else { 0 }])
                });
                let files = PatchFiles {
                    color: format!("color/{id}.png"),
                    height: format!("height/{id}.exr"),
                    height16: None,
                    coverage: None,
                };
                raster::write_png(&scene.join(&files.color), &rgb).unwrap();
                raster::write_exr(&scene.join(&files.height), &hm).unwrap();
                raster::write_png(&masks.join(format!("{id}.png")), &m).unwrap();
                let (x0, y0) = grid.patch_nw(row, col);
                patches.push(PatchEntry {
                    id: id.clone(),
                    row,
                    col,
                    x0,
                    y0,
                    width: n,
                    height: n,
                    view: grid.view_matrix(row, col, 100.0).to_cols_array(),
                    projection: grid.projection_matrix(0.0, 200.0).to_cols_array(),
                    files,
                });
                mpatches.push(StagePatch {
                    id: id.clone(),
                    files: [(keys::MASK.to_string(), format!("{id}.png"))].into(),
                });
            }
        }
        let sm = SceneManifest {
            version: deocclude::CONTRACT_VERSION,
            tool: ToolInfo::new("test", "0"),
            source: SourceInfo {
                path: "synthetic".into(),
                sha256: "0".repeat(64),
                format: "glb".into(),
                up_axis: "z".into(),
            },
            origin: [0.0; 3],
            crs: None,
            georef: None,
            bounds: Bounds {
                min_x: 0.0,
                min_y: 0.0,
                max_x: self.width as f64 * 0.1,
                max_y: self.height as f64 * 0.1,
            },
            grid,
            core: None,
            height_min: -50.0,
            height_max: 50.0,
            eye_z: 100.0,
            near: 0.0,
            far: 200.0,
            patches,
        };
        fsx::write_json_atomic(&scene.join(manifest::MANIFEST_FILE), &sm).unwrap();
        let mut mm = StageManifest::new("masks", ToolInfo::new("test", "0"));
        mm.patches = mpatches;
        fsx::write_json_atomic(&masks.join(manifest::MANIFEST_FILE), &mm).unwrap();
        (scene, masks)
    }
}

/// Runs the binary; returns (success, stderr).
pub fn inpaint(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_inpaint"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `../shared/data` relative to the repository root, if present.
pub fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    p.is_dir().then_some(p)
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Python interpreter for helpers (DEOCCLUDE_PYTHON or python3).
pub fn python() -> String {
    std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Whether `python -c "import <module>"` works.
pub fn python_has(module: &str) -> bool {
    Command::new(python())
        .args(["-c", &format!("import {module}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// Reads a single-band float32 GeoTIFF (any compression the `tiff` crate decodes).
pub fn read_tiff_f32(path: &Path) -> (usize, usize, Vec<f32>) {
    let f = std::fs::File::open(path).unwrap();
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(f)).unwrap();
    let (w, h) = dec.dimensions().unwrap();
    match dec.read_image().unwrap() {
        tiff::decoder::DecodingResult::F32(v) => (w as usize, h as usize, v),
        other => panic!(
            "{}: not float32 ({:?})",
            path.display(),
            std::mem::discriminant(&other)
        ),
    }
}

/// Reads an 8-bit RGB (chunky) TIFF.
pub fn read_tiff_rgb(path: &Path) -> (usize, usize, Vec<[u8; 3]>) {
    let f = std::fs::File::open(path).unwrap();
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(f)).unwrap();
    let (w, h) = dec.dimensions().unwrap();
    match dec.read_image().unwrap() {
        tiff::decoder::DecodingResult::U8(v) => {
            let c = v.len() / (w as usize * h as usize);
            assert!(c >= 3, "{}: {c} channels", path.display());
            (
                w as usize,
                h as usize,
                v.chunks(c).map(|p| [p[0], p[1], p[2]]).collect(),
            )
        }
        _ => panic!("{}: not 8-bit", path.display()),
    }
}
