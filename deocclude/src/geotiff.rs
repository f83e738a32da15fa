//! GeoTIFF rasters in and out: DSMs (one band of heights) and orthophotos (RGB).
//!
//! Reading goes through the `tiff` crate (strips and tiles; uncompressed, LZW, Deflate and
//! PackBits; horizontal and floating-point predictors) and adds what GeoTIFF puts on top:
//! the pixel → CRS mapping (`ModelPixelScale` + `ModelTiepoint`, or
//! `ModelTransformation`), the CRS keys (`GeoKeyDirectory` with its double and ASCII
//! parameters), the linear and vertical units, and GDAL's nodata tag (42113).
//!
//! Writing ([`write_like`]) makes a new GeoTIFF with the samples of one [`GeoTiff`] and
//! *every georeferencing tag of another copied verbatim*, so GDAL and QGIS put the output
//! exactly where the input was, with the same CRS, units and nodata.
//!
//! Only north-up rasters are accepted (no rotation or shear, no flipped axes): the scene
//! grid is axis-aligned, and a rotated DSM would need resampling that changes every
//! height. Geographic (degree) CRSs are refused: a metre scene frame needs a projection.

use crate::error::{Error, Result};
use crate::fsx;
use crate::raster::MAX_PIXELS;
use serde::{Deserialize, Serialize};
use std::io::{BufReader, Cursor};
use std::path::{Path, PathBuf};
use tiff::decoder::{Decoder, DecodingResult};
use tiff::tags::Tag;

/// TIFF tag numbers of the georeferencing, copied verbatim by [`write_like`].
pub mod tags {
    pub const MODEL_PIXEL_SCALE: u16 = 33550;
    pub const MODEL_TIEPOINT: u16 = 33922;
    pub const MODEL_TRANSFORMATION: u16 = 34264;
    pub const GEO_KEY_DIRECTORY: u16 = 34735;
    pub const GEO_DOUBLE_PARAMS: u16 = 34736;
    pub const GEO_ASCII_PARAMS: u16 = 34737;
    pub const GDAL_METADATA: u16 = 42112;
    pub const GDAL_NODATA: u16 = 42113;
}

/// GeoKey ids this module interprets.
mod keys {
    pub const MODEL_TYPE: u16 = 1024;
    pub const RASTER_TYPE: u16 = 1025;
    pub const CITATION: u16 = 1026;
    pub const GEOGRAPHIC_TYPE: u16 = 2048;
    pub const PROJECTED_CS_TYPE: u16 = 3072;
    pub const PROJ_LINEAR_UNITS: u16 = 3076;
    pub const PROJ_LINEAR_UNIT_SIZE: u16 = 3077;
    pub const VERTICAL_CS_TYPE: u16 = 4096;
    pub const VERTICAL_UNITS: u16 = 4099;
}

/// Largest side a GeoTIFF may claim; far beyond any DSM, far below what overflows.
pub const MAX_SIDE: u32 = 1 << 20;

/// A length unit of a CRS axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Unit {
    /// Metre (EPSG 9001).
    M,
    /// International foot, 0.3048 m (EPSG 9002).
    Ft,
    /// US survey foot, 1200/3937 m (EPSG 9003).
    UsFt,
}

impl Unit {
    /// Metres per unit.
    pub fn metres(self) -> f64 {
        match self {
            Unit::M => 1.0,
            Unit::Ft => 0.3048,
            Unit::UsFt => 1200.0 / 3937.0,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Unit::M => "m",
            Unit::Ft => "ft",
            Unit::UsFt => "us-ft",
        }
    }
    /// The unit of an EPSG unit-of-measure code, if it is one of ours.
    pub fn from_epsg(code: u16) -> Option<Unit> {
        match code {
            9001 => Some(Unit::M),
            9002 => Some(Unit::Ft),
            9003 => Some(Unit::UsFt),
            _ => None,
        }
    }
    /// Parses `m`, `ft`, `us-ft` (and a few spellings).
    pub fn parse(s: &str) -> Option<Unit> {
        match s.to_ascii_lowercase().as_str() {
            "m" | "metre" | "meter" | "metres" | "meters" => Some(Unit::M),
            "ft" | "foot" | "feet" | "international-foot" => Some(Unit::Ft),
            "us-ft" | "usft" | "us-foot" | "us-survey-foot" | "ftus" => Some(Unit::UsFt),
            _ => None,
        }
    }
    /// The unit of a metres-per-unit size (ProjLinearUnitSizeGeoKey), when it is ours.
    fn from_size(m: f64) -> Option<Unit> {
        [Unit::M, Unit::Ft, Unit::UsFt]
            .into_iter()
            .find(|u| (u.metres() - m).abs() < 1e-9)
    }
}

/// How the sample values of a raster are stored.
#[derive(Debug, Clone, PartialEq)]
pub enum Samples {
    U8(Vec<u8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

impl Samples {
    pub fn len(&self) -> usize {
        match self {
            Samples::U8(v) => v.len(),
            Samples::U16(v) => v.len(),
            Samples::I16(v) => v.len(),
            Samples::U32(v) => v.len(),
            Samples::I32(v) => v.len(),
            Samples::F32(v) => v.len(),
            Samples::F64(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Sample `i` as f64 (exact for every type here).
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        match self {
            Samples::U8(v) => v[i] as f64,
            Samples::U16(v) => v[i] as f64,
            Samples::I16(v) => v[i] as f64,
            Samples::U32(v) => v[i] as f64,
            Samples::I32(v) => v[i] as f64,
            Samples::F32(v) => v[i] as f64,
            Samples::F64(v) => v[i],
        }
    }
    /// Stores `x` at `i`, rounded and clamped to the type's range for integer types.
    #[inline]
    pub fn set(&mut self, i: usize, x: f64) {
        fn int<T: TryFrom<i64>>(x: f64, lo: f64, hi: f64) -> T
        where
            <T as TryFrom<i64>>::Error: std::fmt::Debug,
        {
            T::try_from(x.round().clamp(lo, hi) as i64).expect("clamped")
        }
        match self {
            Samples::U8(v) => v[i] = int(x, 0.0, u8::MAX as f64),
            Samples::U16(v) => v[i] = int(x, 0.0, u16::MAX as f64),
            Samples::I16(v) => v[i] = int(x, i16::MIN as f64, i16::MAX as f64),
            Samples::U32(v) => v[i] = int(x, 0.0, u32::MAX as f64),
            Samples::I32(v) => v[i] = int(x, i32::MIN as f64, i32::MAX as f64),
            Samples::F32(v) => v[i] = x as f32,
            Samples::F64(v) => v[i] = x,
        }
    }
    /// Is sample `i` bit-identical in `self` and `other` (same type assumed)?
    pub fn same_bits(&self, other: &Samples, i: usize) -> bool {
        match (self, other) {
            (Samples::F32(a), Samples::F32(b)) => a[i].to_bits() == b[i].to_bits(),
            (Samples::F64(a), Samples::F64(b)) => a[i].to_bits() == b[i].to_bits(),
            (a, b) => {
                std::mem::discriminant(a) == std::mem::discriminant(b) && a.get(i) == b.get(i)
            }
        }
    }
    /// `u8`, `u16`, `i16`, `u32`, `i32`, `f32` or `f64`.
    pub fn type_name(&self) -> &'static str {
        match self {
            Samples::U8(_) => "u8",
            Samples::U16(_) => "u16",
            Samples::I16(_) => "i16",
            Samples::U32(_) => "u32",
            Samples::I32(_) => "i32",
            Samples::F32(_) => "f32",
            Samples::F64(_) => "f64",
        }
    }
    pub fn is_float(&self) -> bool {
        matches!(self, Samples::F32(_) | Samples::F64(_))
    }
}

/// The georeferencing of a north-up GeoTIFF.
#[derive(Debug, Clone, PartialEq)]
pub struct GeoRef {
    /// GDAL-order affine transform of pixel *corners*, CRS units: pixel `(c, r)`'s corner
    /// is at `X = t[0] + c·t[1]`, `Y = t[3] + r·t[5]` (`t[2] = t[4] = 0`, `t[5] < 0`).
    /// PixelIsPoint rasters are shifted by half a pixel here, as GDAL does.
    pub transform: [f64; 6],
    pub pixel_is_point: bool,
    /// EPSG code of the projected (or geographic) CRS, when the keys name one.
    pub epsg: Option<u32>,
    /// GTCitation / PCSCitation text, when present.
    pub citation: Option<String>,
    /// Horizontal unit from the keys (ProjLinearUnits or its size); `None` when the keys
    /// do not say (an EPSG code alone: this crate carries no EPSG database).
    pub xy_unit: Option<Unit>,
    /// Vertical unit from VerticalUnitsGeoKey, when present.
    pub z_unit: Option<Unit>,
    /// Model type 2: a geographic (lat/lon) CRS.
    pub geographic: bool,
}

impl GeoRef {
    /// Pixel size `(x, y)` in CRS units, both positive.
    pub fn pixel_size(&self) -> (f64, f64) {
        (self.transform[1], -self.transform[5])
    }
    /// CRS coordinates of pixel `(c, r)`'s centre.
    pub fn center(&self, c: f64, r: f64) -> (f64, f64) {
        let t = &self.transform;
        (t[0] + (c + 0.5) * t[1], t[3] + (r + 0.5) * t[5])
    }
    /// Continuous pixel coordinates (centres on integers) of CRS point `(x, y)`.
    pub fn to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let t = &self.transform;
        ((x - t[0]) / t[1] - 0.5, (y - t[3]) / t[5] - 0.5)
    }
}

/// What a scene rendered from a GeoTIFF DSM records about its source (the scene
/// manifest's `georef`), so later stages can map between DSM pixels, CRS coordinates and
/// the scene frame, and write results back in the DSM's own units.
///
/// The world frame of such a scene is the CRS's axes scaled to metres:
/// `world = CRS coordinate · xy_unit_m`, and `scene = world − origin`. Heights are
/// `DSM value · z_unit_m`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneGeoRef {
    /// The DSM's GDAL-order transform of pixel corners, CRS units ([`GeoRef::transform`]).
    pub transform: [f64; 6],
    /// DSM size in pixels.
    pub width: u32,
    pub height: u32,
    /// Horizontal CRS unit and metres per unit.
    pub xy_unit: Unit,
    pub xy_unit_m: f64,
    /// Unit of the DSM's values and metres per unit.
    pub z_unit: Unit,
    pub z_unit_m: f64,
    /// Where each unit came from: `geokeys`, `flag`, `wkt`, or `assumed` (the vertical
    /// unit taken to be the horizontal one, when the keys are silent).
    pub xy_unit_source: String,
    pub z_unit_source: String,
    /// EPSG code named by the GeoKeys, when one is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epsg: Option<u32>,
    /// GDAL_NODATA of the DSM (`null` when none; NaN is written as the string "nan").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nodata: Option<String>,
    /// Sample type of the DSM: `f32`, `i16`, ….
    pub sample_type: String,
}

impl SceneGeoRef {
    /// Scene-frame `(x, y)` of CRS point `(x, y)`, with the scene's `origin`.
    pub fn crs_to_scene(&self, origin: [f64; 3], x: f64, y: f64) -> (f64, f64) {
        (
            x * self.xy_unit_m - origin[0],
            y * self.xy_unit_m - origin[1],
        )
    }
    /// CRS coordinates of scene-frame `(x, y)`.
    pub fn scene_to_crs(&self, origin: [f64; 3], x: f64, y: f64) -> (f64, f64) {
        (
            (x + origin[0]) / self.xy_unit_m,
            (y + origin[1]) / self.xy_unit_m,
        )
    }
}

/// A decoded GeoTIFF (first image of the file).
#[derive(Debug, Clone)]
pub struct GeoTiff {
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// Samples per pixel (1 for a DSM, 3 or 4 for an orthophoto).
    pub bands: u16,
    /// Pixel-interleaved samples, row-major, row 0 north.
    pub samples: Samples,
    /// `None`: the file has no (usable) georeferencing tags.
    pub geo: Option<GeoRef>,
    /// GDAL_NODATA parsed (`nan` is NaN).
    pub nodata: Option<f64>,
    /// The TIFF compression code and predictor the file used.
    pub compression: u16,
    pub predictor: u16,
    pub tiled: bool,
    /// Georeferencing tags as found, `(tag, value)`, for [`write_like`].
    geo_tags: Vec<(u16, TagValue)>,
}

#[derive(Debug, Clone, PartialEq)]
enum TagValue {
    Shorts(Vec<u16>),
    Doubles(Vec<f64>),
    Ascii(String),
}

fn compression_name(code: u16) -> String {
    let name = match code {
        1 => "none",
        2 => "CCITT RLE",
        3 => "CCITT Fax3",
        4 => "CCITT Fax4",
        5 => "LZW",
        6 => "old-style JPEG",
        7 => "JPEG",
        8 | 32946 => "Deflate",
        32773 => "PackBits",
        34661 => "JBIG",
        34676 | 34677 => "SGILOG",
        34712 => "JPEG 2000",
        34887 => "LERC",
        34925 => "LZMA",
        50000 => "ZSTD",
        50001 => "WebP",
        50002 => "JPEG XL",
        _ => "unknown",
    };
    format!("{name} ({code})")
}

fn fmt_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::format(path, format!("cannot decode GeoTIFF: {e}"))
}

fn tag_u16<R: std::io::Read + std::io::Seek>(
    dec: &mut Decoder<R>,
    path: &Path,
    tag: Tag,
    default: u16,
) -> Result<u16> {
    match dec.find_tag(tag).map_err(|e| fmt_err(path, e))? {
        None => Ok(default),
        Some(v) => v
            .into_u16()
            .map_err(|e| fmt_err(path, format!("tag {tag:?}: {e}"))),
    }
}

/// Reads the first image of a GeoTIFF. Refuses, with a message naming the cause,
/// dimensions above [`MAX_SIDE`] or [`MAX_PIXELS`], compressions other than none, LZW,
/// Deflate and PackBits, band-separate (planar) layouts, and sample formats other than
/// 8/16/32-bit integers and 32/64-bit floats. A file without georeferencing tags reads
/// with `geo: None`; damaged georeferencing (rotation, several tiepoints without a scale,
/// zero pixel size) is an error.
/// Whether `path` names a GeoTIFF by its extension (`.tif` / `.tiff`, any case): the check
/// both GeoTIFF writers make on their `--out` before doing any work.
pub fn is_tiff_path(path: &std::path::Path) -> bool {
    path.extension().is_some_and(|e| {
        matches!(
            e.to_string_lossy().to_ascii_lowercase().as_str(),
            "tif" | "tiff"
        )
    })
}

pub fn read(path: &Path) -> Result<GeoTiff> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut dec = Decoder::new(BufReader::new(f))
        .map_err(|e| Error::format(path, format!("not a valid TIFF: {e}")))?;
    let (w, h) = dec.dimensions().map_err(|e| fmt_err(path, e))?;
    if w == 0 || h == 0 {
        return Err(Error::format(path, "image has zero width or height"));
    }
    for side in [w, h] {
        if side > MAX_SIDE {
            return Err(Error::Limit {
                path: path.to_path_buf(),
                what: "GeoTIFF side in pixels",
                value: side as u64,
                limit: MAX_SIDE as u64,
            });
        }
    }
    let bands = tag_u16(&mut dec, path, Tag::SamplesPerPixel, 1)?;
    if bands == 0 || bands > 8 {
        return Err(Error::format(
            path,
            format!("{bands} samples per pixel: expected 1 (DSM) or 3-4 (RGB)"),
        ));
    }
    let n = (w as u64) * (h as u64);
    if n > MAX_PIXELS {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "image pixel count",
            value: n,
            limit: MAX_PIXELS,
        });
    }
    let compression = tag_u16(&mut dec, path, Tag::Compression, 1)?;
    if !matches!(compression, 1 | 5 | 8 | 32946 | 32773) {
        return Err(Error::format(
            path,
            format!(
                "compression {} is not supported (readable: none, LZW, Deflate, PackBits); \
                 convert with e.g. `gdal_translate -co COMPRESS=DEFLATE`",
                compression_name(compression)
            ),
        ));
    }
    let predictor = tag_u16(&mut dec, path, Tag::Predictor, 1)?;
    if !matches!(predictor, 1..=3) {
        return Err(Error::format(
            path,
            format!(
                "predictor {predictor} is not supported (1 none, 2 horizontal, 3 floating point)"
            ),
        ));
    }
    let planar = tag_u16(&mut dec, path, Tag::PlanarConfiguration, 1)?;
    if planar != 1 {
        return Err(Error::format(
            path,
            "band-separate (planar configuration 2) layout is not supported; convert with \
             `gdal_translate -co INTERLEAVE=PIXEL`",
        ));
    }
    let photometric = tag_u16(&mut dec, path, Tag::PhotometricInterpretation, 1)?;
    if photometric == 3 {
        return Err(Error::format(
            path,
            "palette (indexed color) images are not supported; expand with `gdal_translate -expand rgb`",
        ));
    }
    let tiled = dec
        .find_tag(Tag::TileWidth)
        .map_err(|e| fmt_err(path, e))?
        .is_some();
    // Georeferencing first: tag reads move the reader, the pixel decode comes last.
    let mut geo_tags = vec![];
    for t in [
        tags::MODEL_PIXEL_SCALE,
        tags::MODEL_TIEPOINT,
        tags::MODEL_TRANSFORMATION,
    ] {
        if let Some(v) = dec
            .find_tag(Tag::Unknown(t))
            .map_err(|e| fmt_err(path, e))?
        {
            let d = v
                .into_f64_vec()
                .map_err(|e| fmt_err(path, format!("tag {t}: {e}")))?;
            geo_tags.push((t, TagValue::Doubles(d)));
        }
    }
    if let Some(v) = dec
        .find_tag(Tag::Unknown(tags::GEO_KEY_DIRECTORY))
        .map_err(|e| fmt_err(path, e))?
    {
        let k = v
            .into_u16_vec()
            .map_err(|e| fmt_err(path, format!("GeoKeyDirectory: {e}")))?;
        geo_tags.push((tags::GEO_KEY_DIRECTORY, TagValue::Shorts(k)));
    }
    if let Some(v) = dec
        .find_tag(Tag::Unknown(tags::GEO_DOUBLE_PARAMS))
        .map_err(|e| fmt_err(path, e))?
    {
        let d = v
            .into_f64_vec()
            .map_err(|e| fmt_err(path, format!("GeoDoubleParams: {e}")))?;
        geo_tags.push((tags::GEO_DOUBLE_PARAMS, TagValue::Doubles(d)));
    }
    for t in [
        tags::GEO_ASCII_PARAMS,
        tags::GDAL_METADATA,
        tags::GDAL_NODATA,
    ] {
        if let Some(v) = dec
            .find_tag(Tag::Unknown(t))
            .map_err(|e| fmt_err(path, e))?
        {
            let s = v
                .into_string()
                .map_err(|e| fmt_err(path, format!("tag {t}: {e}")))?;
            geo_tags.push((t, TagValue::Ascii(s)));
        }
    }
    let nodata =
        match find(&geo_tags, tags::GDAL_NODATA) {
            Some(TagValue::Ascii(s)) => {
                let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
                Some(parse_nodata(s).ok_or_else(|| {
                    Error::format(path, format!("GDAL_NODATA {s:?} is not a number"))
                })?)
            }
            _ => None,
        };
    let geo = georef(path, &geo_tags)?;
    let decoded = match dec.read_image() {
        Ok(d) => d,
        // The tiff crate (0.11.3) stops on LZW chunks that GDAL writes for well-compressible
        // tiles ("no lzw end code found"); decode those chunks ourselves.
        Err(e) if compression == 5 => lzw_fallback(&mut dec, path, w, h, bands, predictor)
            .map_err(|e2| fmt_err(path, format!("{e}; and LZW chunk by chunk: {e2}")))?,
        Err(e) => return Err(fmt_err(path, e)),
    };
    let samples = match decoded {
        DecodingResult::U8(v) => Samples::U8(v),
        DecodingResult::U16(v) => Samples::U16(v),
        DecodingResult::I16(v) => Samples::I16(v),
        DecodingResult::U32(v) => Samples::U32(v),
        DecodingResult::I32(v) => Samples::I32(v),
        DecodingResult::F32(v) => Samples::F32(v),
        DecodingResult::F64(v) => Samples::F64(v),
        other => {
            let name = match other {
                DecodingResult::U64(_) => "u64",
                DecodingResult::I64(_) => "i64",
                DecodingResult::I8(_) => "i8",
                DecodingResult::F16(_) => "f16",
                _ => "this",
            };
            return Err(Error::format(
                path,
                format!("sample format {name} is not supported (u8, u16, i16, u32, i32, f32, f64)"),
            ));
        }
    };
    if samples.len() != n as usize * bands as usize {
        return Err(Error::format(
            path,
            "decoded sample count does not match width × height × bands",
        ));
    }
    Ok(GeoTiff {
        path: path.to_path_buf(),
        width: w,
        height: h,
        bands,
        samples,
        geo,
        nodata,
        compression,
        predictor,
        tiled,
        geo_tags,
    })
}

/// Decodes an LZW image chunk by chunk (strips or tiles): raw chunk bytes, LZW with the
/// TIFF early-change code size, without insisting on the end code (libtiff does not
/// either), then the predictor, then the byte order.
fn lzw_fallback<R: std::io::Read + std::io::Seek>(
    dec: &mut Decoder<R>,
    path: &Path,
    w: u32,
    h: u32,
    bands: u16,
    predictor: u16,
) -> std::result::Result<DecodingResult, String> {
    use std::io::SeekFrom;
    let e = |x: tiff::TiffError| x.to_string();
    let bps = dec.get_tag_u16_vec(Tag::BitsPerSample).map_err(e)?;
    let bits = bps[0];
    if bps.iter().any(|&b| b != bits) || !matches!(bits, 8 | 16 | 32 | 64) {
        return Err(format!("bits per sample {bps:?}"));
    }
    let fmt = tag_u16(dec, path, Tag::SampleFormat, 1).map_err(|x| x.to_string())?;
    let tiled = dec.find_tag(Tag::TileWidth).map_err(e)?.is_some();
    let (cw, ch, offs, counts) = if tiled {
        (
            dec.get_tag_u32(Tag::TileWidth).map_err(e)?,
            dec.get_tag_u32(Tag::TileLength).map_err(e)?,
            dec.get_tag_u64_vec(Tag::TileOffsets).map_err(e)?,
            dec.get_tag_u64_vec(Tag::TileByteCounts).map_err(e)?,
        )
    } else {
        let rps = dec
            .find_tag_unsigned::<u32>(Tag::RowsPerStrip)
            .map_err(e)?
            .unwrap_or(h)
            .min(h);
        (
            w,
            rps,
            dec.get_tag_u64_vec(Tag::StripOffsets).map_err(e)?,
            dec.get_tag_u64_vec(Tag::StripByteCounts).map_err(e)?,
        )
    };
    if cw == 0 || ch == 0 || cw > MAX_SIDE || ch > MAX_SIDE {
        return Err(format!("chunk size {cw}×{ch}"));
    }
    let (across, down) = (w.div_ceil(cw) as usize, h.div_ceil(ch) as usize);
    if offs.len() < across * down || counts.len() < across * down {
        return Err("fewer chunk offsets than chunks".into());
    }
    let bpsmp = bits as usize / 8;
    let px = bands as usize * bpsmp;
    let row_bytes = cw as usize * px;
    let mut magic = [0u8; 2];
    let r = dec.inner();
    r.seek(SeekFrom::Start(0)).map_err(|x| x.to_string())?;
    r.read_exact(&mut magic).map_err(|x| x.to_string())?;
    let big_endian = &magic == b"MM";
    let mut img = vec![0u8; w as usize * h as usize * px];
    let mut raw = vec![];
    let mut chunk = vec![0u8; row_bytes * ch as usize];
    for (k, (&off, &len)) in offs.iter().zip(&counts).take(across * down).enumerate() {
        if len > 1 << 31 {
            return Err(format!("chunk {k} claims {len} bytes"));
        }
        raw.resize(len as usize, 0);
        let r = dec.inner();
        r.seek(SeekFrom::Start(off)).map_err(|x| x.to_string())?;
        r.read_exact(&mut raw)
            .map_err(|x| format!("chunk {k}: {x}"))?;
        let mut lzw =
            weezl::decode::Configuration::with_tiff_size_switch(weezl::BitOrder::Msb, 8).build();
        let (mut inp, mut got) = (&raw[..], 0usize);
        while got < chunk.len() {
            let res = lzw.decode_bytes(inp, &mut chunk[got..]);
            res.status.map_err(|x| format!("chunk {k}: {x}"))?;
            inp = &inp[res.consumed_in..];
            got += res.consumed_out;
            if res.consumed_in == 0 && res.consumed_out == 0 {
                break;
            }
        }
        // Strips at the bottom are short; a chunk must hold its rows' worth of samples.
        let (tc, tr) = ((k % across) as u32 * cw, (k / across) as u32 * ch);
        let rows = ch.min(h - tr) as usize;
        let need = if tiled { chunk.len() } else { rows * row_bytes };
        if got < need {
            return Err(format!("chunk {k}: {got} of {need} bytes"));
        }
        for row in chunk.chunks_exact_mut(row_bytes).take(rows) {
            undo_predictor(row, predictor, bands as usize, bpsmp, big_endian);
        }
        let cols = cw.min(w - tc) as usize;
        for y in 0..rows {
            let src = &chunk[y * row_bytes..y * row_bytes + cols * px];
            let at = ((tr as usize + y) * w as usize + tc as usize) * px;
            img[at..at + cols * px].copy_from_slice(src);
        }
    }
    // `img` holds native-endian samples now.
    let n = img.len() / bpsmp;
    macro_rules! cast {
        ($t:ty, $v:ident) => {
            DecodingResult::$v(
                img.chunks_exact(bpsmp)
                    .map(|b| <$t>::from_ne_bytes(b.try_into().expect("sample size")))
                    .collect::<Vec<_>>(),
            )
        };
    }
    let out = match (fmt, bits) {
        (1, 8) => DecodingResult::U8(img),
        (1, 16) => cast!(u16, U16),
        (2, 16) => cast!(i16, I16),
        (1, 32) => cast!(u32, U32),
        (2, 32) => cast!(i32, I32),
        (3, 32) => cast!(f32, F32),
        (3, 64) => cast!(f64, F64),
        (f, b) => return Err(format!("sample format {f} with {b} bits")),
    };
    debug_assert!(n > 0);
    Ok(out)
}

/// Undoes a TIFF predictor on one decoded row in place and leaves native-endian samples.
fn undo_predictor(row: &mut [u8], predictor: u16, bands: usize, bps: usize, big_endian: bool) {
    let swap = big_endian != cfg!(target_endian = "big");
    match predictor {
        3 => {
            // Bytes were differenced, then split into planes most significant first.
            for i in bands..row.len() {
                row[i] = row[i].wrapping_add(row[i - bands]);
            }
            let n = row.len() / bps;
            let planes = row.to_vec();
            for j in 0..n {
                for b in 0..bps {
                    let v = planes[b * n + j];
                    let at = if cfg!(target_endian = "big") {
                        b
                    } else {
                        bps - 1 - b
                    };
                    row[j * bps + at] = v;
                }
            }
        }
        _ => {
            if swap {
                for s in row.chunks_exact_mut(bps) {
                    s.reverse();
                }
            }
            if predictor == 2 {
                let stride = bands * bps;
                for i in (stride..row.len()).step_by(bps) {
                    macro_rules! add {
                        ($t:ty) => {{
                            let prev = <$t>::from_ne_bytes(
                                row[i - stride..i - stride + bps].try_into().unwrap(),
                            );
                            let cur = <$t>::from_ne_bytes(row[i..i + bps].try_into().unwrap());
                            row[i..i + bps].copy_from_slice(&cur.wrapping_add(prev).to_ne_bytes());
                        }};
                    }
                    match bps {
                        1 => add!(u8),
                        2 => add!(u16),
                        4 => add!(u32),
                        _ => add!(u64),
                    }
                }
            }
        }
    }
}

fn parse_nodata(s: &str) -> Option<f64> {
    match s.to_ascii_lowercase().as_str() {
        "nan" | "-nan" => Some(f64::NAN),
        "inf" | "+inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        t => t.parse().ok(),
    }
}

fn find(tags: &[(u16, TagValue)], t: u16) -> Option<&TagValue> {
    tags.iter().find(|(k, _)| *k == t).map(|(_, v)| v)
}

fn doubles(tags: &[(u16, TagValue)], t: u16) -> Option<&[f64]> {
    match find(tags, t) {
        Some(TagValue::Doubles(d)) => Some(d),
        _ => None,
    }
}

/// A GeoKey's value: a short, or a slice of the double/ASCII parameters.
enum KeyValue<'a> {
    Short(u16),
    Doubles(&'a [f64]),
    Ascii(String),
}

fn geokeys<'a>(path: &Path, tags: &'a [(u16, TagValue)]) -> Result<Vec<(u16, KeyValue<'a>)>> {
    let Some(TagValue::Shorts(dir)) = find(tags, tags::GEO_KEY_DIRECTORY) else {
        return Ok(vec![]);
    };
    let bad = |m: &str| Error::format(path, format!("GeoKeyDirectory: {m}"));
    if dir.len() < 4 {
        return Err(bad("shorter than its header"));
    }
    let n = dir[3] as usize;
    if dir.len() < 4 + 4 * n {
        return Err(bad("fewer entries than its header says"));
    }
    let dbl = doubles(tags, tags::GEO_DOUBLE_PARAMS).unwrap_or(&[]);
    let ascii = match find(tags, tags::GEO_ASCII_PARAMS) {
        Some(TagValue::Ascii(s)) => s.as_str(),
        _ => "",
    };
    let mut out = Vec::with_capacity(n);
    for e in dir[4..4 + 4 * n].chunks_exact(4) {
        let (id, loc, count, off) = (e[0], e[1], e[2] as usize, e[3] as usize);
        let v = match loc {
            0 => KeyValue::Short(e[3]),
            tags::GEO_DOUBLE_PARAMS => KeyValue::Doubles(
                dbl.get(off..off + count)
                    .ok_or_else(|| bad(&format!("key {id} points past GeoDoubleParams")))?,
            ),
            tags::GEO_ASCII_PARAMS => {
                let s = ascii
                    .get(off..(off + count).min(ascii.len()))
                    .ok_or_else(|| bad(&format!("key {id} points past GeoAsciiParams")))?;
                KeyValue::Ascii(s.trim_end_matches(['|', '\0']).to_string())
            }
            // A key stored in another tag (e.g. a short list in GeoKeyDirectory itself) is
            // nothing this module interprets.
            _ => continue,
        };
        out.push((id, v));
    }
    Ok(out)
}

fn georef(path: &Path, tags: &[(u16, TagValue)]) -> Result<Option<GeoRef>> {
    let keys = geokeys(path, tags)?;
    let short = |id: u16| {
        keys.iter().find_map(|(k, v)| match v {
            KeyValue::Short(s) if *k == id => Some(*s),
            _ => None,
        })
    };
    let pixel_is_point = short(keys::RASTER_TYPE) == Some(2);
    let bad = |m: String| Error::format(path, format!("georeferencing: {m}"));
    let mut t = if let Some(m) = doubles(tags, tags::MODEL_TRANSFORMATION) {
        if m.len() != 16 {
            return Err(bad(format!(
                "ModelTransformation has {} values, not 16",
                m.len()
            )));
        }
        if m[1] != 0.0 || m[4] != 0.0 {
            return Err(bad(
                "rotated or sheared rasters are not supported; warp to north-up with `gdalwarp`"
                    .into(),
            ));
        }
        [m[3], m[0], 0.0, m[7], 0.0, m[5]]
    } else if let Some(tp) = doubles(tags, tags::MODEL_TIEPOINT) {
        let Some(sc) = doubles(tags, tags::MODEL_PIXEL_SCALE) else {
            return Err(bad(
                "tiepoints without ModelPixelScale (ground control points) are not supported; \
                 warp with `gdalwarp`"
                    .into(),
            ));
        };
        if tp.len() < 6 || sc.len() < 2 {
            return Err(bad("ModelTiepoint or ModelPixelScale too short".into()));
        }
        if tp.len() > 6 {
            return Err(bad(format!(
                "{} tiepoints: ground control points are not supported; warp with `gdalwarp`",
                tp.len() / 6
            )));
        }
        let (sx, sy) = (sc[0], sc[1]);
        [tp[3] - tp[0] * sx, sx, 0.0, tp[4] + tp[1] * sy, 0.0, -sy]
    } else {
        return Ok(None);
    };
    if !t.iter().all(|v| v.is_finite()) || t[1] <= 0.0 || t[5] >= 0.0 {
        return Err(bad(format!(
            "pixel size {} × {} is not a north-up raster (x must grow east, y south, both non-zero)",
            t[1], -t[5]
        )));
    }
    if pixel_is_point {
        // The tiepoint names a pixel centre: move to the corner, as GDAL does.
        t[0] -= 0.5 * t[1];
        t[3] -= 0.5 * t[5];
    }
    let epsg = short(keys::PROJECTED_CS_TYPE)
        .or_else(|| short(keys::GEOGRAPHIC_TYPE))
        .filter(|&c| c != 0 && c != 32767)
        .map(u32::from);
    let citation = keys.iter().find_map(|(k, v)| match v {
        KeyValue::Ascii(s) if *k == keys::CITATION || *k == 3073 => Some(s.clone()),
        _ => None,
    });
    let xy_unit = match short(keys::PROJ_LINEAR_UNITS) {
        Some(32767) | None => keys.iter().find_map(|(k, v)| match v {
            KeyValue::Doubles(d) if *k == keys::PROJ_LINEAR_UNIT_SIZE && !d.is_empty() => {
                Unit::from_size(d[0])
            }
            _ => None,
        }),
        Some(c) => Some(Unit::from_epsg(c).ok_or_else(|| {
            bad(format!(
                "linear unit EPSG:{c} is not supported (metre 9001, foot 9002, US survey foot 9003)"
            ))
        })?),
    };
    let z_unit = match short(keys::VERTICAL_UNITS) {
        None | Some(32767) => None,
        Some(c) => Some(Unit::from_epsg(c).ok_or_else(|| {
            bad(format!(
                "vertical unit EPSG:{c} is not supported (metre 9001, foot 9002, US survey foot 9003)"
            ))
        })?),
    };
    let _ = short(keys::VERTICAL_CS_TYPE);
    Ok(Some(GeoRef {
        transform: t,
        pixel_is_point,
        epsg,
        citation,
        xy_unit,
        z_unit,
        geographic: short(keys::MODEL_TYPE) == Some(2),
    }))
}

impl GeoTiff {
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
    /// Is band-0 sample `v` the nodata value (NaN matches NaN)?
    #[inline]
    pub fn is_nodata(&self, v: f64) -> bool {
        match self.nodata {
            Some(nd) if nd.is_nan() => v.is_nan(),
            Some(nd) => v == nd,
            None => false,
        }
    }
    /// The georeferencing tags as read, for a writer that copies them.
    pub fn has_geo_tags(&self) -> bool {
        !self.geo_tags.is_empty()
    }
}

fn write_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::format(path, format!("cannot encode GeoTIFF: {e}"))
}

/// Writes `samples` (same width, height, bands and sample type as `like`, or a clear
/// error) as a GeoTIFF carrying every georeferencing tag of `like` verbatim (pixel scale,
/// tiepoint or transformation, GeoKeys with their double and ASCII parameters, GDAL
/// metadata and nodata), Deflate-compressed (LZW if `like` was LZW), with the horizontal
/// predictor for integer samples. Atomic, like every write of the contract.
pub fn write_like(path: &Path, like: &GeoTiff, samples: &Samples) -> Result<()> {
    use tiff::encoder::{Compression, DeflateLevel, Predictor, TiffEncoder, colortype};
    if samples.len() != like.samples.len()
        || std::mem::discriminant(samples) != std::mem::discriminant(&like.samples)
    {
        return Err(Error::invalid(format!(
            "{}: samples do not match the template {} ({} {} vs {} {})",
            path.display(),
            like.path.display(),
            samples.len(),
            samples.type_name(),
            like.samples.len(),
            like.samples.type_name()
        )));
    }
    let compression = if like.compression == 5 {
        Compression::Lzw
    } else {
        Compression::Deflate(DeflateLevel::Fast)
    };
    let predictor = if samples.is_float() {
        Predictor::None
    } else {
        Predictor::Horizontal
    };
    let (w, h) = (like.width, like.height);
    let mut buf = Cursor::new(Vec::with_capacity(samples.len() * 2 + 4096));
    {
        let mut enc = TiffEncoder::new(&mut buf)
            .map_err(|e| write_err(path, e))?
            .with_compression(compression)
            .with_predictor(predictor);
        macro_rules! put {
            ($ct:ty, $data:expr) => {{
                let mut img = enc.new_image::<$ct>(w, h).map_err(|e| write_err(path, e))?;
                for (t, v) in &like.geo_tags {
                    let r = match v {
                        TagValue::Shorts(s) => img.encoder().write_tag(Tag::Unknown(*t), &s[..]),
                        TagValue::Doubles(d) => img.encoder().write_tag(Tag::Unknown(*t), &d[..]),
                        TagValue::Ascii(a) => img.encoder().write_tag(Tag::Unknown(*t), a.as_str()),
                    };
                    r.map_err(|e| write_err(path, e))?;
                }
                img.write_data($data).map_err(|e| write_err(path, e))?;
            }};
        }
        let b = like.bands;
        match (samples, b) {
            (Samples::F32(d), 1) => put!(colortype::Gray32Float, d),
            (Samples::F64(d), 1) => put!(colortype::Gray64Float, d),
            (Samples::I16(d), 1) => put!(colortype::GrayI16, d),
            (Samples::U16(d), 1) => put!(colortype::Gray16, d),
            (Samples::I32(d), 1) => put!(colortype::GrayI32, d),
            (Samples::U32(d), 1) => put!(colortype::Gray32, d),
            (Samples::U8(d), 1) => put!(colortype::Gray8, d),
            (Samples::U8(d), 3) => put!(colortype::RGB8, d),
            (Samples::U8(d), 4) => put!(colortype::RGBA8, d),
            (Samples::U16(d), 3) => put!(colortype::RGB16, d),
            (Samples::U16(d), 4) => put!(colortype::RGBA16, d),
            (s, b) => {
                return Err(Error::invalid(format!(
                    "{}: writing {b} band(s) of {} is not supported",
                    path.display(),
                    s.type_name()
                )));
            }
        }
    }
    fsx::write_bytes_atomic(path, buf.get_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A georeferenced float DSM in feet, written by this module's own writer from a
    /// template whose tags we set by hand.
    fn template(samples: Samples, w: u32, h: u32, bands: u16) -> GeoTiff {
        GeoTiff {
            path: "template.tif".into(),
            width: w,
            height: h,
            bands,
            samples,
            geo: None,
            nodata: Some(-9999.0),
            compression: 8,
            predictor: 1,
            tiled: false,
            geo_tags: vec![
                (
                    tags::MODEL_PIXEL_SCALE,
                    TagValue::Doubles(vec![1.5, 1.5, 0.0]),
                ),
                (
                    tags::MODEL_TIEPOINT,
                    TagValue::Doubles(vec![0.0, 0.0, 0.0, 637200.0, 853050.0, 0.0]),
                ),
                (
                    tags::GEO_KEY_DIRECTORY,
                    TagValue::Shorts(vec![
                        1, 1, 0, 4, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 2994, 3076, 0, 1,
                        9002,
                    ]),
                ),
                (tags::GDAL_NODATA, TagValue::Ascii("-9999".into())),
            ],
        }
    }

    #[test]
    fn write_like_round_trips_samples_and_georeferencing() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (37u32, 23u32);
        for samples in [
            Samples::F32(
                (0..w * h)
                    .map(|i| 400.0 + (i as f32 * 0.37).sin() * 20.0)
                    .collect(),
            ),
            Samples::I16(
                (0..w * h)
                    .map(|i| (i as i16).wrapping_mul(7) - 300)
                    .collect(),
            ),
        ] {
            let t = template(samples.clone(), w, h, 1);
            let p = dir.path().join(format!("{}.tif", samples.type_name()));
            write_like(&p, &t, &samples).unwrap();
            let back = read(&p).unwrap();
            assert_eq!((back.width, back.height, back.bands), (w, h, 1));
            assert_eq!(back.samples, samples);
            assert_eq!(back.nodata, Some(-9999.0));
            let g = back.geo.unwrap();
            assert_eq!(g.transform, [637200.0, 1.5, 0.0, 853050.0, 0.0, -1.5]);
            assert_eq!(g.epsg, Some(2994));
            assert_eq!(g.xy_unit, Some(Unit::Ft));
            assert_eq!(g.z_unit, None);
            assert_eq!(back.geo_tags, t.geo_tags);
        }
    }

    #[test]
    fn rgb_round_trips_and_mismatch_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let rgb = Samples::U8((0..20 * 10 * 3).map(|i| (i * 13 % 251) as u8).collect());
        let t = template(rgb.clone(), 20, 10, 3);
        let p = dir.path().join("rgb.tif");
        write_like(&p, &t, &rgb).unwrap();
        assert_eq!(read(&p).unwrap().samples, rgb);
        let e = write_like(&p, &t, &Samples::F32(vec![0.0; 600])).unwrap_err();
        assert!(e.to_string().contains("do not match"), "{e}");
    }

    #[test]
    fn plain_tiff_has_no_georeferencing_and_bad_tags_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("plain.tif");
        let g16 = crate::raster::Gray16Image::new(8, 8);
        crate::raster::write_tiff16(&p, &g16).unwrap();
        let t = read(&p).unwrap();
        assert!(t.geo.is_none() && t.nodata.is_none());

        // A rotated ModelTransformation.
        let mut t = template(Samples::F32(vec![1.0; 64]), 8, 8, 1);
        t.geo_tags = vec![(
            tags::MODEL_TRANSFORMATION,
            TagValue::Doubles(vec![
                1.0, 0.5, 0.0, 100.0, 0.5, -1.0, 0.0, 200.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ]),
        )];
        let p = dir.path().join("rot.tif");
        write_like(&p, &t, &t.samples.clone()).unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("rotated"), "{e}");

        // A PixelIsPoint raster: the tiepoint is a pixel centre.
        let mut t = template(Samples::F32(vec![1.0; 64]), 8, 8, 1);
        t.geo_tags[2] = (
            tags::GEO_KEY_DIRECTORY,
            TagValue::Shorts(vec![
                1, 1, 0, 3, 1025, 0, 1, 2, 3076, 0, 1, 9003, 4099, 0, 1, 9001,
            ]),
        );
        let p = dir.path().join("point.tif");
        write_like(&p, &t, &t.samples.clone()).unwrap();
        let g = read(&p).unwrap().geo.unwrap();
        assert_eq!(g.transform[0], 637200.0 - 0.75);
        assert_eq!(g.transform[3], 853050.0 + 0.75);
        assert_eq!(g.xy_unit, Some(Unit::UsFt));
        assert_eq!(g.z_unit, Some(Unit::M));
        assert!(g.pixel_is_point);
    }

    #[test]
    fn north_up_model_transformation_reads() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = template(Samples::I16(vec![7; 12]), 4, 3, 1);
        t.geo_tags = vec![(
            tags::MODEL_TRANSFORMATION,
            TagValue::Doubles(vec![
                2.0, 0.0, 0.0, 100.0, 0.0, -3.0, 0.0, 200.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ]),
        )];
        let p = dir.path().join("mt.tif");
        write_like(&p, &t, &t.samples.clone()).unwrap();
        let g = read(&p).unwrap().geo.unwrap();
        assert_eq!(g.transform, [100.0, 2.0, 0.0, 200.0, 0.0, -3.0]);
        assert_eq!(g.center(1.0, 1.0), (103.0, 195.5));
        assert_eq!(g.to_pixel(103.0, 195.5), (1.0, 1.0));
    }

    /// A TIFF header claiming 2^21 × 2^21 pixels: refused before anything is allocated.
    #[test]
    fn absurd_dimensions_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut b: Vec<u8> = b"II*\0".to_vec();
        b.extend_from_slice(&8u32.to_le_bytes());
        let entries: [(u16, u16, u32); 10] = [
            (256, 4, 1 << 21),
            (257, 4, 1 << 21),
            (258, 3, 32),
            (259, 3, 1),
            (262, 3, 1),
            (273, 4, 0),
            (277, 3, 1),
            (278, 4, 1 << 21),
            (279, 4, 4),
            (339, 3, 3),
        ];
        b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for (tag, ty, v) in entries {
            b.extend_from_slice(&tag.to_le_bytes());
            b.extend_from_slice(&ty.to_le_bytes());
            b.extend_from_slice(&1u32.to_le_bytes());
            if ty == 3 {
                b.extend_from_slice(&(v as u16).to_le_bytes());
                b.extend_from_slice(&[0, 0]);
            } else {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        b.extend_from_slice(&0u32.to_le_bytes());
        let p = dir.path().join("huge.tif");
        std::fs::write(&p, &b).unwrap();
        let e = read(&p).unwrap_err();
        assert!(matches!(e, Error::Limit { .. }), "{e}");
        // Within the side limit but above the pixel limit.
        b[18..22].copy_from_slice(&(1u32 << 20).to_le_bytes());
        b[30..34].copy_from_slice(&(1u32 << 20).to_le_bytes());
        b[102..106].copy_from_slice(&(1u32 << 20).to_le_bytes());
        std::fs::write(&p, &b).unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("pixel count exceeds the limit"), "{e}");
    }

    #[test]
    fn units_convert() {
        assert_eq!(Unit::Ft.metres(), 0.3048);
        assert!((Unit::UsFt.metres() - 0.304_800_609_6).abs() < 1e-10);
        assert_eq!(Unit::parse("US-FT"), Some(Unit::UsFt));
        assert_eq!(Unit::from_size(0.3048), Some(Unit::Ft));
    }
}
