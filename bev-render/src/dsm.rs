//! A GeoTIFF DSM (and optionally an orthophoto) in place of a mesh: the scene is written
//! on a grid aligned with the DSM's pixels, so the height patches *are* the DSM's values
//! (in metres; NaN where the DSM has nodata) and no resampling touches a height.
//!
//! Frames. The world frame of a DSM scene is the CRS's axes scaled to metres
//! (`world = CRS · xy_unit_m`), the origin is the DSM's north-west corner in that frame, so
//! the grid starts at `x0 = y0 = 0` and global pixel `(gc, gr)` is DSM pixel `(gc, gr)`.
//! Heights are `DSM value · z_unit_m`. The manifest's `georef` records the DSM's transform,
//! size, units (and where each came from) and nodata, for `remesh --dsm` to write the
//! cleaned DSM back in the DSM's own units and georeferencing.
//!
//! With `--gsd` other than the DSM's pixel size (or non-square pixels) the heights are
//! resampled bilinearly (nodata neighbours left out). Color is the orthophoto resampled
//! bilinearly in its own georeferencing (another resolution and extent are fine), or,
//! without one, a hillshade of the DSM so the color-based stages still see the relief.

use crate::scene::MAX_PATCHES;
use deocclude::error::{Error, Result};
use deocclude::fsx::{self, StagingDir};
use deocclude::geotiff::{self, GeoRef, GeoTiff, SceneGeoRef, Unit};
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{MANIFEST_FILE, SceneManifest, SourceInfo, ToolInfo};
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Luma, Rgb, RgbImage};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// What to render from a DSM.
#[derive(Debug, Clone)]
pub struct DsmOptions {
    pub dsm: PathBuf,
    pub ortho: Option<PathBuf>,
    /// Metres per pixel; default the DSM's pixel size. Required for a DSM without
    /// georeferencing (it is then the DSM's pixel size, in a local metre frame).
    pub gsd: Option<f64>,
    pub patch_size: u32,
    pub overlap: f64,
    /// Scene-frame rectangle (metres from the DSM's north-west corner, y up, so
    /// negative y is south of it); snapped outwards to DSM pixels when aligned.
    pub bounds: Option<Bounds>,
    /// Overrides of the units found in the files.
    pub xy_unit: Option<Unit>,
    pub z_unit: Option<Unit>,
    /// The CRS as WKT (a `.prj`/`.wkt` file's content) when the GeoKeys have no EPSG code.
    pub crs_wkt: Option<String>,
    pub quiet: bool,
}

/// Figures of a DSM render.
#[derive(Debug, Clone)]
pub struct DsmStats {
    pub aligned: bool,
    pub dsm_size: (u32, u32),
    pub nodata_pixels: u64,
    pub ortho_size: Option<(u32, u32)>,
    pub pixels: u64,
    pub bytes_written: u64,
}

/// The `.prj` or `.wkt` sidecar of a raster (`dsm.prj`, `dsm.wkt`, `dsm.tif.prj`), if any.
pub fn sidecar_wkt(path: &Path) -> Option<(PathBuf, String)> {
    let mut cands = vec![path.with_extension("prj"), path.with_extension("wkt")];
    let mut s = path.as_os_str().to_owned();
    s.push(".prj");
    cands.push(PathBuf::from(s));
    cands.into_iter().find_map(|p| {
        let t = std::fs::read_to_string(&p).ok()?;
        let t = t.trim().to_string();
        (!t.is_empty()).then_some((p, t))
    })
}

/// The linear unit of a WKT (1 or 2) CRS: the last `UNIT[`/`LENGTHUNIT[` conversion
/// factor, which in a projected CRS is its axis unit.
pub fn wkt_unit(wkt: &str) -> Option<Unit> {
    let upper = wkt.to_ascii_uppercase();
    let at = upper.rfind("UNIT[")?;
    let rest = &wkt[at + 5..];
    let comma = rest.find(',')?;
    let num: String = rest[comma + 1..]
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+'))
        .collect();
    let f: f64 = num.parse().ok()?;
    [Unit::M, Unit::Ft, Unit::UsFt]
        .into_iter()
        .find(|u| (u.metres() - f).abs() < 1e-9)
}

/// EPSG codes whose unit is the metre without a database: UTM zones (WGS 84, NAD83,
/// ETRS89) and Web Mercator. Others need ProjLinearUnits in the keys, a WKT or `--xy-unit`.
fn epsg_metre(code: u32) -> bool {
    matches!(code, 32601..=32660 | 32701..=32760 | 26901..=26923 | 25828..=25838 | 3857)
}

struct Source {
    dsm: GeoTiff,
    geo: GeoRef,
    gref: SceneGeoRef,
    crs: Option<String>,
}

fn open_dsm(opts: &DsmOptions) -> Result<Source> {
    let path = &opts.dsm;
    let mut dsm = geotiff::read(path)?;
    if dsm.bands != 1 {
        return Err(Error::format(
            path,
            format!(
                "{} bands: a DSM has one band of heights (an orthophoto goes to --ortho)",
                dsm.bands
            ),
        ));
    }
    let (geo, xy_src) = match dsm.geo.take() {
        Some(g) => (g, None),
        None => match opts.gsd {
            Some(gsd) if gsd.is_finite() && gsd > 0.0 => (
                GeoRef {
                    transform: [0.0, gsd, 0.0, 0.0, 0.0, -gsd],
                    pixel_is_point: false,
                    epsg: None,
                    citation: None,
                    xy_unit: Some(Unit::M),
                    z_unit: None,
                    geographic: false,
                },
                Some("no georeferencing: local frame at --gsd"),
            ),
            _ => {
                return Err(Error::format(
                    path,
                    "no georeferencing (neither ModelPixelScale+ModelTiepoint nor \
                     ModelTransformation); pass --gsd M to render it in a local metre frame",
                ));
            }
        },
    };
    if geo.geographic {
        return Err(Error::format(
            path,
            "geographic (latitude/longitude) CRS: the scene frame is metres; reproject \
             first, e.g. `gdalwarp -t_srs EPSG:<UTM zone>`",
        ));
    }
    let sidecar = sidecar_wkt(path);
    let wkt = opts
        .crs_wkt
        .clone()
        .or_else(|| sidecar.as_ref().map(|(_, t)| t.clone()));
    let (xy_unit, xy_source) = if let Some(u) = opts.xy_unit {
        (u, "flag")
    } else if let Some(u) = geo.xy_unit {
        (u, xy_src.unwrap_or("geokeys"))
    } else if let Some(u) = wkt.as_deref().and_then(wkt_unit) {
        (u, "wkt")
    } else if geo.epsg.is_some_and(epsg_metre) {
        (Unit::M, "epsg")
    } else {
        return Err(Error::format(
            path,
            format!(
                "the horizontal unit is not in the GeoKeys{}; pass --xy-unit m|ft|us-ft",
                geo.epsg
                    .map(|c| format!(" (EPSG:{c} alone, no unit)"))
                    .unwrap_or_default()
            ),
        ));
    };
    let (z_unit, z_source) = if let Some(u) = opts.z_unit {
        (u, "flag")
    } else if let Some(u) = geo.z_unit {
        (u, "geokeys")
    } else {
        (xy_unit, "assumed")
    };
    let crs = geo
        .epsg
        .map(|c| format!("EPSG:{c}"))
        .or(wkt)
        .or_else(|| geo.citation.clone());
    let gref = SceneGeoRef {
        transform: geo.transform,
        width: dsm.width,
        height: dsm.height,
        xy_unit,
        xy_unit_m: xy_unit.metres(),
        z_unit,
        z_unit_m: z_unit.metres(),
        xy_unit_source: xy_source.into(),
        z_unit_source: z_source.into(),
        epsg: geo.epsg,
        nodata: dsm.nodata.map(|v| {
            if v.is_nan() {
                "nan".to_string()
            } else {
                format!("{v}")
            }
        }),
        sample_type: dsm.samples.type_name().into(),
    };
    Ok(Source {
        dsm,
        geo,
        gref,
        crs,
    })
}

/// Heights of the DSM in metres (NaN = nodata), on the DSM's own pixels.
fn heights_m(src: &Source) -> Vec<f32> {
    let d = &src.dsm;
    let zm = src.gref.z_unit_m;
    (0..d.pixels())
        .into_par_iter()
        .map(|i| {
            let v = d.samples.get(i);
            if v.is_nan() || d.is_nodata(v) {
                f32::NAN
            } else {
                (v * zm) as f32
            }
        })
        .collect()
}

/// An orthophoto opened for bilinear sampling in scene coordinates.
struct Ortho {
    img: GeoTiff,
    geo: GeoRef,
    unit_m: f64,
}

impl Ortho {
    fn open(path: &Path, dsm: &Source) -> Result<Self> {
        let img = geotiff::read(path)?;
        if !matches!(img.bands, 1 | 3 | 4) {
            return Err(Error::format(
                path,
                format!(
                    "{} bands: expected RGB (3), RGBA/RGBN (4) or gray (1)",
                    img.bands
                ),
            ));
        }
        if !matches!(
            img.samples,
            geotiff::Samples::U8(_) | geotiff::Samples::U16(_)
        ) {
            return Err(Error::format(
                path,
                format!(
                    "{} samples: an orthophoto must be 8- or 16-bit",
                    img.samples.type_name()
                ),
            ));
        }
        let geo = img.geo.clone().ok_or_else(|| {
            Error::format(
                path,
                "the orthophoto has no georeferencing: it cannot be placed on the DSM",
            )
        })?;
        if let (Some(a), Some(b)) = (geo.epsg, dsm.geo.epsg)
            && a != b
        {
            return Err(Error::format(
                path,
                format!("CRS EPSG:{a} differs from the DSM's EPSG:{b}; reproject one of them"),
            ));
        }
        let unit_m = geo.xy_unit.map(Unit::metres).unwrap_or(dsm.gref.xy_unit_m);
        Ok(Ortho { img, geo, unit_m })
    }

    /// Bilinear RGB at world (metre) point `(wx, wy)`, clamped to the image edge inside,
    /// `None` outside the image.
    fn sample(&self, wx: f64, wy: f64) -> Option<[u8; 3]> {
        let (u, v) = self.geo.to_pixel(wx / self.unit_m, wy / self.unit_m);
        let (w, h) = (self.img.width as f64, self.img.height as f64);
        if !(u >= -0.5 && v >= -0.5 && u <= w - 0.5 && v <= h - 0.5) {
            return None;
        }
        let u = u.clamp(0.0, w - 1.0);
        let v = v.clamp(0.0, h - 1.0);
        let (c0, r0) = (u.floor() as usize, v.floor() as usize);
        let (c1, r1) = (
            (c0 + 1).min(self.img.width as usize - 1),
            (r0 + 1).min(self.img.height as usize - 1),
        );
        let (fu, fv) = (u - c0 as f64, v - r0 as f64);
        let b = self.img.bands as usize;
        let wid = self.img.width as usize;
        let scale = if matches!(self.img.samples, geotiff::Samples::U16(_)) {
            1.0 / 257.0
        } else {
            1.0
        };
        let mut out = [0u8; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let band = if b == 1 { 0 } else { k };
            let at = |c: usize, r: usize| self.img.samples.get((r * wid + c) * b + band);
            let x = (1.0 - fu) * (1.0 - fv) * at(c0, r0)
                + fu * (1.0 - fv) * at(c1, r0)
                + (1.0 - fu) * fv * at(c0, r1)
                + fu * fv * at(c1, r1);
            *o = (x * scale).round().clamp(0.0, 255.0) as u8;
        }
        Some(out)
    }
}

/// Gray hillshade (light from the north-west, 45° up) of one patch's heights: the color
/// layer when no orthophoto is given.
fn hillshade(hm: &HeightMap, gsd: f64) -> RgbImage {
    let (w, h) = (hm.width as i64, hm.height as i64);
    let at = |x: i64, y: i64| -> f32 { hm.get(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32) };
    let (az, alt) = (315f64.to_radians(), 45f64.to_radians());
    RgbImage::from_fn(hm.width, hm.height, |x, y| {
        let (x, y) = (x as i64, y as i64);
        let z = at(x, y);
        if z.is_nan() {
            return Rgb([0, 0, 0]);
        }
        let nb = |dx: i64, dy: i64| {
            let v = at(x + dx, y + dy);
            if v.is_nan() { z } else { v }
        };
        let dzdx = (nb(1, 0) - nb(-1, 0)) as f64 / (2.0 * gsd);
        // Rows grow south: north is −y.
        let dzdy = (nb(0, -1) - nb(0, 1)) as f64 / (2.0 * gsd);
        let slope = (dzdx * dzdx + dzdy * dzdy).sqrt().atan();
        let aspect = dzdy.atan2(-dzdx);
        let s = alt.sin() * slope.cos() + alt.cos() * slope.sin() * (az - aspect).cos();
        let g = (40.0 + 215.0 * s.max(0.0)).round().clamp(0.0, 255.0) as u8;
        Rgb([g, g, g])
    })
}

/// Renders the DSM (and orthophoto) into the scene folder `out`, replaced only when
/// complete. Uses the current rayon pool.
pub fn render_dsm(opts: &DsmOptions, out: &Path) -> Result<(SceneManifest, DsmStats)> {
    if std::fs::symlink_metadata(out).is_ok_and(|m| !m.is_dir()) {
        return Err(Error::invalid(format!(
            "{}: exists and is not a folder",
            out.display()
        )));
    }
    if opts.patch_size == 0 || opts.patch_size > 16384 {
        return Err(Error::invalid(format!(
            "--patch-size {} must be in 1..=16384",
            opts.patch_size
        )));
    }
    let src = open_dsm(opts)?;
    let g = &src.gref;
    let (psx, psy) = src.geo.pixel_size();
    let (psx, psy) = (psx * g.xy_unit_m, psy * g.xy_unit_m);
    let square = ((psx - psy) / psx).abs() < 1e-9;
    let gsd = match opts.gsd {
        Some(v) if !(v.is_finite() && v > 0.0) => {
            return Err(Error::invalid(format!(
                "--gsd must be a positive number of metres, got {v}"
            )));
        }
        Some(v) => v,
        None if square => psx,
        None => {
            return Err(Error::format(
                &opts.dsm,
                format!("pixels are {psx:.4} × {psy:.4} m (not square): pass --gsd to resample"),
            ));
        }
    };
    let aligned = square && ((gsd - psx) / psx).abs() < 1e-9;
    // The world position of the DSM's north-west corner is the origin.
    let origin = [
        src.geo.transform[0] * g.xy_unit_m,
        src.geo.transform[3] * g.xy_unit_m,
        0.0,
    ];
    let full = Bounds {
        min_x: 0.0,
        min_y: -(src.dsm.height as f64) * psy,
        max_x: src.dsm.width as f64 * psx,
        max_y: 0.0,
    };
    let bounds = match opts.bounds {
        None => full,
        Some(b) => {
            if !b.intersects(&full) {
                return Err(Error::invalid(format!(
                    "bounds {},{},{},{} miss the DSM, whose extent is {},{},{},{} (scene frame: \
                     metres from its north-west corner)",
                    b.min_x,
                    b.min_y,
                    b.max_x,
                    b.max_y,
                    full.min_x,
                    full.min_y,
                    full.max_x,
                    full.max_y
                )));
            }
            if aligned {
                // Whole DSM pixels, so the grid stays on the DSM's lattice.
                Bounds {
                    min_x: (b.min_x / gsd).floor() * gsd,
                    min_y: b.min_y,
                    max_x: b.max_x,
                    max_y: (b.max_y / gsd).ceil() * gsd,
                }
            } else {
                b
            }
        }
    };
    let grid = Grid::covering(&bounds, gsd, opts.patch_size, opts.overlap)?;
    if grid.patch_count() > MAX_PATCHES {
        return Err(Error::invalid(format!(
            "{} patches of {} px at {gsd} m/px: more than {MAX_PATCHES}; choose a coarser \
             --gsd or smaller --bounds",
            grid.patch_count(),
            opts.patch_size
        )));
    }
    let heights = heights_m(&src);
    let nodata_pixels = heights.iter().filter(|h| h.is_nan()).count() as u64;
    let (zmin, zmax) = heights
        .iter()
        .filter(|h| !h.is_nan())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &h| {
            (a.min(h as f64), b.max(h as f64))
        });
    if !zmin.is_finite() {
        return Err(Error::format(&opts.dsm, "every pixel is nodata"));
    }
    let ortho = opts
        .ortho
        .as_deref()
        .map(|p| Ortho::open(p, &src))
        .transpose()?;
    let (dw, dh) = (src.dsm.width as i64, src.dsm.height as i64);
    // DSM pixel of global pixel (0, 0) in aligned mode.
    let (dc0, dr0) = (
        (grid.x0 / gsd).round() as i64,
        (-grid.y0 / gsd).round() as i64,
    );
    let height_at = |gc: i64, gr: i64| -> f32 {
        if aligned {
            let (c, r) = (gc + dc0, gr + dr0);
            if c < 0 || r < 0 || c >= dw || r >= dh {
                return f32::NAN;
            }
            return heights[(r * dw + c) as usize];
        }
        let (x, y) = grid.pixel_center(gc as f64, gr as f64);
        let (cx, cy) = g.scene_to_crs(origin, x, y);
        let (u, v) = src.geo.to_pixel(cx, cy);
        if !(u >= -0.5 && v >= -0.5 && u <= dw as f64 - 0.5 && v <= dh as f64 - 0.5) {
            return f32::NAN;
        }
        let (u, v) = (u.clamp(0.0, (dw - 1) as f64), v.clamp(0.0, (dh - 1) as f64));
        let (c0, r0) = (u.floor() as i64, v.floor() as i64);
        let (fu, fv) = (u - c0 as f64, v - r0 as f64);
        let (mut acc, mut ws) = (0.0f64, 0.0f64);
        for (dc, dr, w) in [
            (0, 0, (1.0 - fu) * (1.0 - fv)),
            (1, 0, fu * (1.0 - fv)),
            (0, 1, (1.0 - fu) * fv),
            (1, 1, fu * fv),
        ] {
            let (c, r) = ((c0 + dc).min(dw - 1), (r0 + dr).min(dh - 1));
            let h = heights[(r * dw + c) as usize];
            if w > 0.0 && !h.is_nan() {
                acc += w * h as f64;
                ws += w;
            }
        }
        if ws > 0.0 {
            (acc / ws) as f32
        } else {
            f32::NAN
        }
    };
    let margin = (0.01 * (zmax - zmin)).max(1.0);
    let eye_z = zmax + margin;
    let (near, far) = (0.0, eye_z - zmin + margin);
    let patches = crate::scene::patch_entries(&grid, eye_z, near, far);
    let manifest = SceneManifest {
        version: deocclude::CONTRACT_VERSION,
        tool: ToolInfo::new("bev-render", env!("CARGO_PKG_VERSION")),
        source: SourceInfo {
            path: opts.dsm.display().to_string(),
            sha256: fsx::sha256_file(&opts.dsm)?,
            format: "geotiff".into(),
            up_axis: "z".into(),
        },
        origin,
        crs: src.crs.clone(),
        georef: Some(src.gref.clone()),
        bounds,
        grid,
        core: None,
        height_min: zmin,
        height_max: zmax,
        eye_z,
        near,
        far,
        patches,
    };
    let staging = StagingDir::new(out)?;
    let bar = deocclude::progress::bar(manifest.patches.len() as u64, "patches", opts.quiet);
    let bytes = AtomicU64::new(0);
    let ps = grid.patch_size;
    manifest
        .patches
        .par_iter()
        .try_for_each(|e| -> Result<()> {
            let (pc, pr) = grid.patch_origin_px(e.row, e.col);
            let mut hm = HeightMap::new(ps, ps, f32::NAN);
            for r in 0..ps {
                for c in 0..ps {
                    hm.set(c, r, height_at(pc as i64 + c as i64, pr as i64 + r as i64));
                }
            }
            let coverage = GrayImage::from_fn(ps, ps, |c, r| {
                Luma([if hm.get(c, r).is_nan() { 0 } else { 255 }])
            });
            let color = match &ortho {
                Some(o) => RgbImage::from_fn(ps, ps, |c, r| {
                    let (x, y) = grid.pixel_center((pc + c as u64) as f64, (pr + r as u64) as f64);
                    Rgb(o.sample(x + origin[0], y + origin[1]).unwrap_or([0, 0, 0]))
                }),
                None => hillshade(&hm, gsd),
            };
            let f = &e.files;
            let paths = [
                staging.file(&f.color)?,
                staging.file(&f.height)?,
                staging.file(crate::scene::written(&f.height16))?,
                staging.file(crate::scene::written(&f.coverage))?,
            ];
            raster::write_png(&paths[0], &color)?;
            raster::write_exr(&paths[1], &hm)?;
            raster::write_tiff16(&paths[2], &raster::normalize16(&hm, zmin, zmax))?;
            raster::write_png(&paths[3], &coverage)?;
            let n: u64 = paths
                .iter()
                .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
                .sum();
            bytes.fetch_add(n, Ordering::Relaxed);
            bar.inc(1);
            Ok(())
        })?;
    bar.finish_and_clear();
    let mpath = staging.path().join(MANIFEST_FILE);
    fsx::write_json_atomic(&mpath, &manifest)?;
    staging.commit()?;
    let stats = DsmStats {
        aligned,
        dsm_size: (src.dsm.width, src.dsm.height),
        nodata_pixels,
        ortho_size: ortho.as_ref().map(|o| (o.img.width, o.img.height)),
        pixels: manifest.patches.len() as u64 * (ps as u64).pow(2),
        bytes_written: bytes.into_inner(),
    };
    Ok((manifest, stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wkt_units() {
        let w1 = r#"PROJCS["x",GEOGCS["g",UNIT["degree",0.0174532925199433]],UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]"#;
        assert_eq!(wkt_unit(w1), Some(Unit::Ft));
        let w2 = r#"PROJCRS["x",CS[Cartesian,2],AXIS["e",east,LENGTHUNIT["US survey foot",0.304800609601219]]]"#;
        assert_eq!(wkt_unit(w2), Some(Unit::UsFt));
        assert_eq!(wkt_unit(r#"PROJCS["x",UNIT["metre",1]]"#), Some(Unit::M));
        assert_eq!(wkt_unit("garbage"), None);
    }
}
