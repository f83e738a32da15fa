//! Raster encodings of the contract.
//!
//! | layer | file | pixel |
//! |---|---|---|
//! | color | PNG | RGB8, sRGB |
//! | height | OpenEXR, one channel `Y` | f32 scene-frame Z in metres, NaN = no surface |
//! | height16 | TIFF | Gray16, `height_min + v/65535·(height_max − height_min)`, 0 where no surface |
//! | coverage, masks | PNG | Gray8, 255 = set, 0 = not set |
//! | instances | PNG | Gray16 instance id, 0 = background |
//!
//! Every reader refuses images larger than [`MAX_PIXELS`] before decoding, so a forged
//! header cannot make a stage allocate gigabytes.

use crate::error::{Error, Result};
use crate::fsx;
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use std::io::{BufReader, Cursor, Write};
use std::path::Path;

/// Largest raster any reader accepts (pixels): 2^28, e.g. 16384².
pub const MAX_PIXELS: u64 = 1 << 28;

/// 16-bit single-channel image (instance ids, normalized heights).
pub type Gray16Image = ImageBuffer<Luma<u16>, Vec<u16>>;

/// A single-channel f32 raster, row-major, row 0 north.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightMap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl HeightMap {
    pub fn new(width: u32, height: u32, fill: f32) -> Self {
        HeightMap {
            width,
            height,
            data: vec![fill; width as usize * height as usize],
        }
    }
    #[inline]
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[y as usize * self.width as usize + x as usize]
    }
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: f32) {
        let w = self.width as usize;
        self.data[y as usize * w + x as usize] = v;
    }
}

fn check_dims(path: &Path, w: u64, h: u64) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(Error::format(path, "image has zero width or height"));
    }
    let n = w.saturating_mul(h);
    if n > MAX_PIXELS {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "image pixel count",
            value: n,
            limit: MAX_PIXELS,
        });
    }
    Ok(())
}

fn open_image(path: &Path) -> Result<image::DynamicImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_image(&bytes, path)
}

/// Decodes PNG or JPEG bytes with the pixel limit; `path` names the source in errors.
pub fn decode_image(bytes: &[u8], path: &Path) -> Result<image::DynamicImage> {
    let reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))?;
    check_dims(path, w as u64, h as u64)?;
    let mut reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_PIXELS * 8);
    reader.limits(limits);
    reader
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))
}

/// Reads an RGB8 PNG (an alpha channel is dropped, gray is expanded).
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    Ok(open_image(path)?.to_rgb8())
}

/// Reads an 8-bit single-channel PNG; refuses color images, which would be ambiguous.
pub fn read_gray8(path: &Path) -> Result<GrayImage> {
    match open_image(path)? {
        image::DynamicImage::ImageLuma8(g) => Ok(g),
        image::DynamicImage::ImageLumaA8(g) => Ok(image::DynamicImage::ImageLumaA8(g).to_luma8()),
        other => Err(Error::format(
            path,
            format!("expected an 8-bit gray PNG, found {:?}", other.color()),
        )),
    }
}

/// Reads a 16-bit single-channel PNG (instance ids).
pub fn read_gray16(path: &Path) -> Result<Gray16Image> {
    match open_image(path)? {
        image::DynamicImage::ImageLuma16(g) => Ok(g),
        other => Err(Error::format(
            path,
            format!("expected a 16-bit gray PNG, found {:?}", other.color()),
        )),
    }
}

fn encode_png<P, C>(img: &ImageBuffer<P, C>, w: &mut dyn Write) -> std::io::Result<()>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    // Fast compression: encoding, not rasterizing, dominates bev-render otherwise
    // (2048² RGB: ~26 ms fast vs ~400 ms best). Gray8 layers are masks and coverage
    // (large flat areas): "up" zeroes them as well as trying all five filters per row
    // does, at a fraction of the work.
    let filter = if P::COLOR_TYPE == image::ExtendedColorType::L8 {
        FilterType::Up
    } else {
        FilterType::Adaptive
    };
    let enc = PngEncoder::new_with_quality(w, CompressionType::Fast, filter);
    enc.write_image(
        image::EncodableLayout::as_bytes(&**img.as_raw()),
        img.width(),
        img.height(),
        P::COLOR_TYPE,
    )
    .map_err(std::io::Error::other)
}

/// Writes an RGB8 or Gray8/Gray16 image as PNG, atomically.
pub fn write_png<P, C>(path: &Path, img: &ImageBuffer<P, C>) -> Result<()>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    fsx::write_atomic(path, |w| encode_png(img, w))
}

/// The bytes [`write_png`] writes, for a caller that writes them itself (e.g. on an I/O
/// thread); `path` only names the file in errors.
pub fn png_bytes<P, C>(path: &Path, img: &ImageBuffer<P, C>) -> Result<Vec<u8>>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut out = Vec::with_capacity(img.as_raw().len() / 2 + 1024);
    encode_png(img, &mut out).map_err(|e| Error::format(path, format!("PNG encode: {e}")))?;
    Ok(out)
}

/// The bytes [`write_exr`] writes; `path` only names the file in errors.
pub fn exr_bytes(path: &Path, hm: &HeightMap) -> Result<Vec<u8>> {
    encode_exr(hm).map_err(|e| Error::format(path, format!("EXR encode: {e}")))
}

/// The bytes [`write_tiff16`] writes; `path` only names the file in errors.
pub fn tiff16_bytes(path: &Path, img: &Gray16Image) -> Result<Vec<u8>> {
    let mut buf = Cursor::new(Vec::with_capacity(img.as_raw().len() * 2 + 1024));
    tiff::encoder::TiffEncoder::new(&mut buf)
        .and_then(|mut enc| {
            enc.write_image::<tiff::encoder::colortype::Gray16>(
                img.width(),
                img.height(),
                img.as_raw(),
            )
        })
        .map_err(|e| Error::format(path, format!("TIFF encode: {e}")))?;
    Ok(buf.into_inner())
}

/// Writes a height map as a one-channel (`Y`) f32 OpenEXR, uncompressed (fast; heights
/// compress poorly anyway), atomically.
pub fn write_exr(path: &Path, hm: &HeightMap) -> Result<()> {
    let bytes = encode_exr(hm).map_err(|e| Error::format(path, format!("EXR encode: {e}")))?;
    fsx::write_bytes_atomic(path, &bytes)
}

fn encode_exr(hm: &HeightMap) -> std::result::Result<Vec<u8>, exr::error::Error> {
    use exr::prelude::*;
    let channel = AnyChannel::new("Y", FlatSamples::F32(hm.data.clone()));
    let layer = Layer::new(
        (hm.width as usize, hm.height as usize),
        LayerAttributes::named("height"),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(exr::prelude::SmallVec::from_vec(vec![channel])),
    );
    let image = Image::from_layer(layer);
    let mut out = Cursor::new(Vec::with_capacity(hm.data.len() * 4 + 4096));
    image.write().non_parallel().to_buffered(&mut out)?;
    Ok(out.into_inner())
}

/// Reads a one-channel f32 (or f16/u32) OpenEXR height map. The channel must be named
/// `Y`, `Z`, `R` or be the only channel; ±Inf samples are refused.
pub fn read_exr(path: &Path) -> Result<HeightMap> {
    use exr::prelude::{FlatSamples, ReadChannels, ReadLayers, read};
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // Check the header's size before the decoder allocates anything for the pixels.
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(&bytes), false)
        .map_err(|e| Error::format(path, format!("not a valid OpenEXR file: {e}")))?;
    let header = meta
        .headers
        .first()
        .ok_or_else(|| Error::format(path, "EXR has no layer"))?;
    let size = header.layer_size;
    check_dims(path, size.0 as u64, size.1 as u64)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(&bytes))
        .map_err(|e| Error::format(path, format!("cannot decode EXR: {e}")))?;
    let layer = image.layer_data;
    let chans = &layer.channel_data.list;
    let ch = if chans.len() == 1 {
        &chans[0]
    } else {
        chans
            .iter()
            .find(|c| ["Y", "Z", "R"].contains(&c.name.to_string().as_str()))
            .ok_or_else(|| {
                Error::format(path, "EXR has several channels and none named Y, Z or R")
            })?
    };
    let (w, h) = (layer.size.0 as u32, layer.size.1 as u32);
    let data: Vec<f32> = match &ch.sample_data {
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
        FlatSamples::U32(v) => v.iter().map(|&x| x as f32).collect(),
    };
    if data.len() != w as usize * h as usize {
        return Err(Error::format(
            path,
            "EXR channel size does not match the image size",
        ));
    }
    // ±Inf is no height and no "no surface" either; stages use infinities as sentinels
    // (min/max filters), so one in the input would silently become a wrong answer.
    let infinite = data.iter().filter(|v| v.is_infinite()).count();
    if infinite > 0 {
        return Err(Error::format(
            path,
            format!(
                "{infinite} infinite heights (a height map holds finite metres, NaN = no surface)"
            ),
        ));
    }
    Ok(HeightMap {
        width: w,
        height: h,
        data,
    })
}

/// Encodes heights as 16-bit normalized values between `min` and `max` (the paper's
/// normalized height map); NaN becomes 0.
pub fn normalize16(hm: &HeightMap, min: f64, max: f64) -> Gray16Image {
    let range = (max - min).max(1e-12);
    let data = hm
        .data
        .iter()
        .map(|&h| {
            if h.is_nan() {
                0
            } else {
                // `round()` without the libm call: for 0 ≤ v ≤ 65535 the fraction
                // `v − trunc(v)` is exact, so this is round-half-away-from-zero exactly.
                let v = ((h as f64 - min) / range).clamp(0.0, 1.0) * 65535.0;
                let t = v as u32;
                (t + (v - t as f64 >= 0.5) as u32) as u16
            }
        })
        .collect();
    Gray16Image::from_raw(hm.width, hm.height, data).expect("size matches")
}

/// Writes a Gray16 TIFF (uncompressed: ~3 ms for 2048², deflate costs ~270 ms), atomically.
pub fn write_tiff16(path: &Path, img: &Gray16Image) -> Result<()> {
    fsx::write_atomic(path, |w| {
        let mut buf = Cursor::new(Vec::with_capacity(img.as_raw().len() * 2 + 1024));
        tiff::encoder::TiffEncoder::new(&mut buf)
            .and_then(|mut enc| {
                enc.write_image::<tiff::encoder::colortype::Gray16>(
                    img.width(),
                    img.height(),
                    img.as_raw(),
                )
            })
            .map_err(std::io::Error::other)?;
        w.write_all(buf.get_ref())
    })
}

/// Reads a Gray16 TIFF.
pub fn read_tiff16(path: &Path) -> Result<Gray16Image> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut dec = tiff::decoder::Decoder::new(BufReader::new(f))
        .map_err(|e| Error::format(path, format!("not a valid TIFF: {e}")))?;
    let (w, h) = dec
        .dimensions()
        .map_err(|e| Error::format(path, format!("TIFF: {e}")))?;
    check_dims(path, w as u64, h as u64)?;
    match dec
        .read_image()
        .map_err(|e| Error::format(path, format!("cannot decode TIFF: {e}")))?
    {
        tiff::decoder::DecodingResult::U16(v) if v.len() == w as usize * h as usize => {
            Ok(Gray16Image::from_raw(w, h, v).expect("size checked"))
        }
        _ => Err(Error::format(path, "expected a single-channel 16-bit TIFF")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_round_trips_bit_exact_with_nan() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.exr");
        let mut hm = HeightMap::new(37, 19, 0.0);
        for (i, v) in hm.data.iter_mut().enumerate() {
            *v = (i as f32 * 0.731).sin() * 100.0 + 1234.5678;
        }
        hm.data[5] = f32::NAN;
        write_exr(&p, &hm).unwrap();
        let back = read_exr(&p).unwrap();
        assert_eq!((back.width, back.height), (37, 19));
        for (a, b) in hm.data.iter().zip(&back.data) {
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        }
    }

    #[test]
    fn png_and_tiff_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let rgb = RgbImage::from_fn(31, 17, |x, y| image::Rgb([x as u8 * 7, y as u8 * 11, 200]));
        write_png(&dir.path().join("c.png"), &rgb).unwrap();
        assert_eq!(read_rgb(&dir.path().join("c.png")).unwrap(), rgb);
        let g = GrayImage::from_fn(31, 17, |x, _| Luma([if x > 10 { 255 } else { 0 }]));
        write_png(&dir.path().join("m.png"), &g).unwrap();
        assert_eq!(read_gray8(&dir.path().join("m.png")).unwrap(), g);
        assert!(read_gray8(&dir.path().join("c.png")).is_err());
        let g16 = Gray16Image::from_fn(31, 17, |x, y| Luma([(x * 1000 + y) as u16]));
        write_png(&dir.path().join("i.png"), &g16).unwrap();
        assert_eq!(read_gray16(&dir.path().join("i.png")).unwrap(), g16);
        write_tiff16(&dir.path().join("h.tif"), &g16).unwrap();
        assert_eq!(read_tiff16(&dir.path().join("h.tif")).unwrap(), g16);
    }

    #[test]
    fn normalize16_maps_range() {
        let hm = HeightMap {
            width: 3,
            height: 1,
            data: vec![10.0, 15.0, f32::NAN],
        };
        let n = normalize16(&hm, 10.0, 20.0);
        assert_eq!(n.as_raw(), &vec![0, 32768, 0]);
        // Against f64::round, densely and at every half step.
        let data: Vec<f32> = (0..200_000).map(|i| 10.0 + i as f32 * 5e-5).collect();
        let hm = HeightMap {
            width: data.len() as u32,
            height: 1,
            data,
        };
        let n = normalize16(&hm, 10.0, 20.0);
        for (h, v) in hm.data.iter().zip(n.as_raw()) {
            let want = (((*h as f64 - 10.0) / 10.0).clamp(0.0, 1.0) * 65535.0).round() as u16;
            assert_eq!(*v, want, "{h}");
        }
    }

    #[test]
    fn damaged_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let hm = HeightMap::new(64, 64, 1.0);
        let p = dir.path().join("h.exr");
        write_exr(&p, &hm).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        assert!(read_exr(&p).is_err());
        std::fs::write(&p, b"").unwrap();
        assert!(read_exr(&p).is_err());
        let png = dir.path().join("c.png");
        write_png(&png, &RgbImage::new(64, 64)).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        std::fs::write(&png, &bytes[..bytes.len() / 2]).unwrap();
        assert!(read_rgb(&png).is_err());
        std::fs::write(&png, b"not a png at all").unwrap();
        assert!(read_rgb(&png).is_err());
        assert!(read_tiff16(&png).is_err());
    }

    #[test]
    fn infinite_heights_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.exr");
        let mut hm = HeightMap::new(8, 8, f32::NAN);
        hm.data[3] = f32::NEG_INFINITY;
        write_exr(&p, &hm).unwrap();
        let e = read_exr(&p).unwrap_err().to_string();
        assert!(e.contains("1 infinite heights"), "{e}");
        hm.data[3] = 2.5;
        assert!(read_exr(&p).is_err(), "not written yet");
        write_exr(&p, &hm).unwrap();
        assert_eq!(read_exr(&p).unwrap().data[3], 2.5);
    }

    #[test]
    fn absurd_png_header_is_refused_before_allocation() {
        // A valid PNG signature and IHDR claiming 100000×100000.
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend_from_slice(&100_000u32.to_be_bytes());
        ihdr.extend_from_slice(&100_000u32.to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
        png.extend_from_slice(&13u32.to_be_bytes());
        png.extend_from_slice(&ihdr);
        png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
        for chunk in [&b"IDAT"[..], &b"IEND"[..]] {
            png.extend_from_slice(&0u32.to_be_bytes());
            png.extend_from_slice(chunk);
            png.extend_from_slice(&crc32(chunk).to_be_bytes());
        }
        let e = decode_image(&png, Path::new("big.png")).unwrap_err();
        assert!(matches!(e, Error::Limit { .. }), "{e}");
    }

    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
}
