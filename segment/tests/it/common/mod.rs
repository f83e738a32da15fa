//! Synthetic scenes with known truth for the segment tests: sloped ground with a noisy
//! grey texture, boxes (cars, containers) draped by a one-cell ramp as a photogrammetry
//! mesh would be, and cast shadows painted into the colour. Written patch by patch through
//! `deocclude::raster` with a proper `SceneManifest`, as bev-render would.
#![allow(dead_code)]

use deocclude::fsx;
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{
    MANIFEST_FILE, PatchEntry, PatchFiles, SceneManifest, SourceInfo, ToolInfo, patch_id,
};
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Rgb, RgbImage};
use std::path::Path;

/// An axis-aligned box standing on the ground.
#[derive(Debug, Clone, Copy)]
pub struct BoxObj {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    pub h: f64,
}

impl BoxObj {
    pub fn car(cx: f64, cy: f64, along_x: bool) -> Self {
        let (hx, hy) = if along_x { (2.25, 0.9) } else { (0.9, 2.25) };
        BoxObj {
            x0: cx - hx,
            y0: cy - hy,
            x1: cx + hx,
            y1: cy + hy,
            h: 1.5,
        }
    }
    /// Signed distance to the footprint's outline (negative inside).
    fn signed_dist(&self, x: f64, y: f64) -> f64 {
        let dx = (self.x0 - x).max(x - self.x1);
        let dy = (self.y0 - y).max(y - self.y1);
        if dx <= 0.0 && dy <= 0.0 {
            dx.max(dy)
        } else {
            (dx.max(0.0).powi(2) + dy.max(0.0).powi(2)).sqrt()
        }
    }
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

#[derive(Debug, Clone)]
pub struct Synth {
    pub boxes: Vec<BoxObj>,
    /// Sun azimuth (to the sun, clockwise from north) and elevation, degrees.
    pub sun: (f64, f64),
    /// Width of the drape ramp around each box, metres.
    pub ramp: f64,
    pub shadow_factor: f64,
}

fn hash(x: i64, y: i64) -> f64 {
    let mut z = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z ^= z >> 31;
    z = z.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z ^= z >> 29;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

impl Synth {
    pub fn ground(&self, x: f64, y: f64) -> f64 {
        10.0 + 0.01 * x - 0.005 * y
    }
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let mut top: f64 = 0.0;
        for b in &self.boxes {
            // A ramp one mesh cell wide centred on the true edge, as a mesh drapes it.
            let d = b.signed_dist(x, y);
            top = top.max(b.h * (0.5 - d / self.ramp).clamp(0.0, 1.0));
        }
        self.ground(x, y) + top
    }
    pub fn occluder(&self, x: f64, y: f64) -> bool {
        self.boxes.iter().any(|b| b.contains(x, y))
    }
    /// Ground point in a cast shadow (march towards the sun).
    pub fn shadow(&self, x: f64, y: f64) -> bool {
        if self.occluder(x, y) {
            return false;
        }
        let (az, el) = (self.sun.0.to_radians(), self.sun.1.to_radians());
        let (sx, sy) = (az.sin(), az.cos());
        let tan = el.tan();
        let maxh = self.boxes.iter().map(|b| b.h).fold(0.0, f64::max);
        let mut t = 0.0;
        while t <= maxh / tan {
            let (px, py) = (x + sx * t, y + sy * t);
            if self
                .boxes
                .iter()
                .any(|b| b.contains(px, py) && b.h >= t * tan)
            {
                return true;
            }
            t += 0.02;
        }
        false
    }
    pub fn color(&self, x: f64, y: f64) -> [u8; 3] {
        if let Some(k) = self.boxes.iter().position(|b| b.contains(x, y)) {
            let palette = [
                [200, 40, 40],
                [30, 60, 180],
                [230, 230, 230],
                [40, 40, 40],
                [200, 160, 20],
            ];
            return palette[k % palette.len()];
        }
        // Asphalt-like texture: grey with per-decimetre noise.
        let n = hash((x * 10.0).floor() as i64, (y * 10.0).floor() as i64);
        let mut g = 125.0 + 30.0 * (n - 0.5);
        if self.shadow(x, y) {
            g *= self.shadow_factor;
        }
        let g = g.round() as u8;
        [g, g, g.saturating_add(4)]
    }

    /// Writes a scene folder covering `bounds`.
    pub fn write_scene(
        &self,
        dir: &Path,
        bounds: Bounds,
        gsd: f64,
        patch: u32,
        overlap: f64,
    ) -> SceneManifest {
        let grid = Grid::covering(&bounds, gsd, patch, overlap).unwrap();
        let mut patches = vec![];
        let (hmin, hmax) = (0.0, 30.0);
        let (eye, near, far) = (40.0, 0.0, 60.0);
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                let id = patch_id(row, col);
                let (x0, y0) = grid.patch_nw(row, col);
                let mut hm = HeightMap::new(patch, patch, 0.0);
                let mut rgb = RgbImage::new(patch, patch);
                for r in 0..patch {
                    for c in 0..patch {
                        let x = x0 + (c as f64 + 0.5) * gsd;
                        let y = y0 - (r as f64 + 0.5) * gsd;
                        hm.set(c, r, self.height(x, y) as f32);
                        rgb.put_pixel(c, r, Rgb(self.color(x, y)));
                    }
                }
                let files = PatchFiles {
                    color: format!("color/{id}.png"),
                    height: format!("height/{id}.exr"),
                    height16: None,
                    coverage: None,
                };
                raster::write_png(&dir.join(&files.color), &rgb).unwrap();
                raster::write_exr(&dir.join(&files.height), &hm).unwrap();
                patches.push(PatchEntry {
                    id,
                    row,
                    col,
                    x0,
                    y0,
                    width: patch,
                    height: patch,
                    view: grid.view_matrix(row, col, eye).to_cols_array(),
                    projection: grid.projection_matrix(near, far).to_cols_array(),
                    files,
                });
            }
        }
        let m = SceneManifest {
            version: deocclude::CONTRACT_VERSION,
            tool: ToolInfo::new("synthetic", "0"),
            source: SourceInfo {
                path: "synthetic".into(),
                sha256: "0".repeat(64),
                format: "glb".into(),
                up_axis: "z".into(),
            },
            origin: [0.0; 3],
            crs: None,
            georef: None,
            bounds,
            grid,
            core: None,
            height_min: hmin,
            height_max: hmax,
            eye_z: eye,
            near,
            far,
            patches,
        };
        fsx::write_json_atomic(&dir.join(MANIFEST_FILE), &m).unwrap();
        m
    }

    /// Truth rasters of one patch: (occluder, shadow).
    pub fn truth(&self, m: &SceneManifest, index: usize) -> (Vec<bool>, Vec<bool>) {
        let p = &m.patches[index];
        let gsd = m.grid.gsd;
        let n = (p.width * p.height) as usize;
        let (mut occ, mut sh) = (vec![false; n], vec![false; n]);
        for r in 0..p.height {
            for c in 0..p.width {
                let x = p.x0 + (c as f64 + 0.5) * gsd;
                let y = p.y0 - (r as f64 + 0.5) * gsd;
                let i = (r * p.width + c) as usize;
                occ[i] = self.occluder(x, y);
                sh[i] = self.shadow(x, y);
            }
        }
        (occ, sh)
    }
}

pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let i = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let u = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if u == 0 { 1.0 } else { i as f64 / u as f64 }
}

pub fn gray_bits(img: &GrayImage) -> Vec<bool> {
    img.as_raw().iter().map(|&v| v >= 128).collect()
}

/// `segment` CLI arguments with the scene and out folders.
pub fn args(scene: &Path, out: &Path, extra: &[&str]) -> segment::Args {
    use clap::Parser;
    let mut v = vec![
        "segment".to_string(),
        "--scene".into(),
        scene.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--quiet".into(),
    ];
    v.extend(extra.iter().map(|s| s.to_string()));
    segment::Args::try_parse_from(v).unwrap()
}

/// The shadow layer scored against the truth. The layer is colour-only (the height is
/// kept), so it must stay off the true footprints; the footprints' dilated rim is geometry
/// even where it lies in shadow, so shadow coverage counts the whole mask (everything
/// masked is recoloured), and the layer's own coverage counts the shadow outside geometry.
/// The layer reaches one pixel of the mask's dilation rim past the detected shadow (its
/// penumbra edge: relight leaves a pixel as bright as its lit partner as it is), so the
/// layer's false area counts only what lies beyond the truth shadow dilated by the mask's
/// kernel.
#[derive(Default)]
pub struct ShadowFigures {
    shadow: usize,
    shadow_masked: usize,
    shadow_layer: usize,
    shadow_not_geometry: usize,
    layer: usize,
    layer_beyond_rim: usize,
    layer_on_occluder: usize,
    layer_outside_mask: usize,
}

impl ShadowFigures {
    /// Adds the pixels `ks` of one patch (`w` pixels wide): the layer, the mask, the truth
    /// occluders and shadow; `rim` is the mask's dilation radius in pixels.
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        ks: impl Iterator<Item = usize>,
        w: usize,
        rim: u32,
        layer: &[bool],
        mask: &[bool],
        occ: &[bool],
        sh: &[bool],
    ) {
        let near = dilate_bits(sh, w, rim as usize);
        for k in ks {
            self.layer_beyond_rim += (layer[k] && !near[k]) as usize;
            let geometry = mask[k] && !layer[k];
            self.shadow += sh[k] as usize;
            self.shadow_masked += (sh[k] && mask[k]) as usize;
            self.shadow_layer += (sh[k] && layer[k]) as usize;
            self.shadow_not_geometry += (sh[k] && !geometry) as usize;
            self.layer += layer[k] as usize;
            self.layer_on_occluder += (layer[k] && occ[k]) as usize;
            self.layer_outside_mask += (layer[k] && !mask[k]) as usize;
        }
    }

    /// Share of the truth shadow that is masked (recoloured, as geometry or colour-only).
    pub fn recoloured(&self) -> f64 {
        self.shadow_masked as f64 / self.shadow.max(1) as f64
    }

    /// Share of the truth shadow outside the geometry part that the layer marks colour-only.
    pub fn layer_cover(&self) -> f64 {
        self.shadow_layer as f64 / self.shadow_not_geometry.max(1) as f64
    }

    /// Layer pixels beyond the truth shadow's dilation rim, as a share of the truth shadow.
    pub fn false_area(&self) -> f64 {
        self.layer_beyond_rim as f64 / self.shadow.max(1) as f64
    }

    /// Layer pixels on a true occluder (they would keep the occluder's height).
    pub fn on_occluder(&self) -> f64 {
        self.layer_on_occluder as f64 / self.layer.max(1) as f64
    }

    pub fn check(&self, min_recoloured: f64, min_layer_cover: f64) {
        assert_eq!(
            self.layer_outside_mask, 0,
            "the shadow layer is part of the mask"
        );
        assert!(self.recoloured() >= min_recoloured, "{self}");
        assert!(self.layer_cover() >= min_layer_cover, "{self}");
        assert!(self.false_area() < 0.05, "{self}");
        assert!(self.on_occluder() <= 0.01, "{self}");
    }
}

/// `b` (`w` wide, row-major) dilated by a square of radius `r`.
pub fn dilate_bits(b: &[bool], w: usize, r: usize) -> Vec<bool> {
    let h = b.len() / w.max(1);
    let mut rows = vec![false; b.len()];
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            rows[y * w + x] = b[y * w + x0..y * w + x1].iter().any(|&v| v);
        }
    }
    let mut out = vec![false; b.len()];
    for y in 0..h {
        for x in 0..w {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            out[y * w + x] = (y0..y1).any(|yy| rows[yy * w + x]);
        }
    }
    out
}

impl std::fmt::Display for ShadowFigures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "shadow recoloured {:.3}, colour-only layer covers {:.3} of the shadow outside geometry, false area {:.3}, layer on occluders {:.4}",
            self.recoloured(),
            self.layer_cover(),
            self.false_area(),
            self.on_occluder()
        )
    }
}

/// Reads a whole TIFF (the Autzen GeoTIFFs): width, height and samples.
pub fn read_tiff(path: &Path) -> (u32, u32, tiff::decoder::DecodingResult) {
    let f = std::fs::File::open(path).unwrap();
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(f)).unwrap();
    let (w, h) = dec.dimensions().unwrap();
    (w, h, dec.read_image().unwrap())
}

/// The manifest of a scene made from a lidar DSM GeoTIFF (heights 0–200 m, the camera
/// 300 m up), written into `dir`.
pub fn write_dsm_manifest(
    dir: &Path,
    bounds: Bounds,
    grid: Grid,
    patches: Vec<PatchEntry>,
) -> SceneManifest {
    let m = SceneManifest {
        version: deocclude::CONTRACT_VERSION,
        tool: ToolInfo::new("autzen-test", "0"),
        source: SourceInfo {
            path: "dsm.tif".into(),
            sha256: "0".repeat(64),
            format: "geotiff".into(),
            up_axis: "z".into(),
        },
        origin: [0.0; 3],
        crs: None,
        georef: None,
        bounds,
        grid,
        core: None,
        height_min: 0.0,
        height_max: 200.0,
        eye_z: 300.0,
        near: 0.0,
        far: 400.0,
        patches,
    };
    fsx::write_json_atomic(&dir.join(MANIFEST_FILE), &m).unwrap();
    m
}
