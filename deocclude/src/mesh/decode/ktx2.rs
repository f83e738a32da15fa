//! `KHR_texture_basisu`: a KTX2 image with a Basis Universal payload (ETC1S, which KTX2
//! stores BasisLZ-supercompressed, or UASTC, plain or Zstandard-supercompressed), decoded
//! to RGBA8 at its full resolution (level 0; smaller mip levels are not read).
//!
//! The `ktx2` crate parses and bounds-checks the container. The transcoder is Binomial's
//! basisu 1.16 (C++, through the `basis-universal` crate), whose Rust binding reads only
//! `.basis` files. The two containers carry the same bitstreams: KTX2's BasisLZ global data
//! holds the ETC1S endpoint and selector codebooks and Huffman tables that a `.basis` file
//! holds after its header, and a level's slices are the `.basis` slices byte for byte. So
//! level 0 is repackaged as a one-image `.basis` file in memory ([`to_basis`]) and
//! transcoded to RGBA32. [`from_basis`] is the inverse, for tests and fixtures: it wraps
//! what the `basis-universal` encoder writes as the KTX2 file glTF wants.
//!
//! Every length and offset is checked here before the C++ code sees the bytes (it trusts
//! the `.basis` header we write); the container parser runs under `catch_unwind` (it
//! panics on some forged DFDs). The image's size is held to the reader's pixel limit.

use basis_universal::{TranscodeParameters, Transcoder, TranscoderTextureFormat};
use ktx2::{ColorModel, SupercompressionScheme};

/// The extension's name.
pub const NAME: &str = "KHR_texture_basisu";

/// The `.basis` version basisu 1.16 reads (`BASISD_SUPPORTED_BASIS_VERSION`).
const BASIS_VERSION: u16 = 0x13;
/// `sizeof(basis_file_header)` and `sizeof(basis_slice_desc)` (packed, basisu_file_headers.h).
const HEADER_LEN: usize = 77;
const SLICE_LEN: usize = 23;
/// `.basis` header flags.
const FLAG_ETC1S: u16 = 1;
const FLAG_HAS_ALPHA_SLICES: u16 = 4;
const FLAG_USES_GLOBAL_CODEBOOK: u16 = 8;
/// Slice flag: an alpha slice.
const SLICE_HAS_ALPHA: u8 = 1;
/// The largest side basisu encodes (`BASISU_MAX_SUPPORTED_TEXTURE_DIMENSION`).
const MAX_SIDE: u32 = 16384;
/// KTX2 DFD channel ids (KHR Data Format spec): ETC1S RGB / AAA, UASTC RGB / RGBA.
const CHANNEL_ETC1S_RGB: u8 = 0;
const CHANNEL_ETC1S_AAA: u8 = 15;
const CHANNEL_UASTC_RGB: u8 = 0;
const CHANNEL_UASTC_RGBA: u8 = 3;

/// ETC1S's codebooks and Huffman tables, as encoded (KTX2 global data, `.basis` body).
#[derive(Default)]
struct Codebooks<'a> {
    endpoint_count: u16,
    endpoints: &'a [u8],
    selector_count: u16,
    selectors: &'a [u8],
    tables: &'a [u8],
}

/// The payload of level 0, as the `.basis` format describes it.
struct Payload<'a> {
    etc1s: bool,
    width: u32,
    height: u32,
    /// ETC1S only.
    codebooks: Option<Codebooks<'a>>,
    rgb: std::borrow::Cow<'a, [u8]>,
    alpha: Option<&'a [u8]>,
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn blocks(side: u32) -> u32 {
    side.div_ceil(4)
}

/// The (width, height) of a KTX2 file from its header, without transcoding; `None` when
/// the bytes are not a KTX2 file the container parser accepts.
pub(crate) fn dimensions(bytes: &[u8]) -> Option<(u32, u32)> {
    let r = std::panic::catch_unwind(|| ktx2::Reader::new(bytes))
        .ok()?
        .ok()?;
    let h = r.header();
    Some((h.pixel_width, h.pixel_height.max(1)))
}

/// Decodes a KTX2 Basis Universal image to RGBA8; the message says why one is refused.
pub(crate) fn decode(bytes: &[u8]) -> Result<image::RgbaImage, String> {
    let reader = std::panic::catch_unwind(|| ktx2::Reader::new(bytes))
        .map_err(|_| "damaged KTX2 container (the parser failed)".to_string())?
        .map_err(|e| format!("damaged KTX2 container: {e}"))?;
    let p = payload(&reader)?;
    let n = p.width as u64 * p.height as u64;
    if n > crate::raster::MAX_PIXELS {
        return Err(format!(
            "KTX2 image of {} x {} pixels is over the limit of {} pixels",
            p.width,
            p.height,
            crate::raster::MAX_PIXELS
        ));
    }
    let basis = to_basis(&p);
    let mut t = Transcoder::new();
    let what = if p.etc1s { "ETC1S" } else { "UASTC" };
    t.prepare_transcoding(&basis)
        .map_err(|_| format!("damaged KTX2 {what} data (codebooks or tables)"))?;
    let rgba = t
        .transcode_image_level(
            &basis,
            TranscoderTextureFormat::RGBA32,
            TranscodeParameters::default(),
        )
        .map_err(|e| format!("damaged KTX2 {what} data ({e:?})"))?;
    t.end_transcoding();
    image::RgbaImage::from_raw(p.width, p.height, rgba)
        .ok_or_else(|| format!("KTX2 {what}: the transcoder returned a short image"))
}

/// Level 0 of a parsed KTX2 file, checked against what a 2D Basis Universal texture may be.
fn payload<'a>(r: &'a ktx2::Reader<&'a [u8]>) -> Result<Payload<'a>, String> {
    let h = r.header();
    if let Some(f) = h.format {
        return Err(format!(
            "KTX2 vkFormat {f:?}: only Basis Universal payloads (vkFormat 0, ETC1S or UASTC) are read"
        ));
    }
    if h.pixel_height == 0 || h.pixel_depth > 1 || h.layer_count > 1 || h.face_count != 1 {
        return Err(format!(
            "KTX2 of {} x {} x {} pixels, {} layers, {} faces: only a 2D texture is read",
            h.pixel_width, h.pixel_height, h.pixel_depth, h.layer_count, h.face_count
        ));
    }
    let (width, height) = (h.pixel_width, h.pixel_height);
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(format!(
            "KTX2 of {width} x {height} pixels: Basis Universal sides are at most {MAX_SIDE}"
        ));
    }
    let dfd = r
        .basic_dfd()
        .ok_or("KTX2 without a basic data format descriptor")?;
    let level = r.levels().next().ok_or("KTX2 without a level")?;
    let (nbx, nby) = (blocks(width) as usize, blocks(height) as usize);
    let scheme = h.supercompression_scheme;
    match dfd.color_model {
        Some(ColorModel::ETC1S) => {
            if scheme != Some(SupercompressionScheme::BasisLZ) {
                return Err(format!(
                    "KTX2 ETC1S with supercompression {scheme:?} (ETC1S is BasisLZ)"
                ));
            }
            let levels = h.level_count.max(1) as usize;
            let sgd = r.supercompression_global_data();
            let bad = |why: &str| format!("damaged KTX2 BasisLZ global data: {why}");
            if sgd.len() < 20 {
                return Err(bad("shorter than its header"));
            }
            let (ne, ns) = (le16(sgd, 0), le16(sgd, 2));
            let lens: Vec<usize> = (0..4).map(|k| le32(sgd, 4 + 4 * k) as usize).collect();
            let descs = 20 + 20 * levels;
            let total = lens.iter().try_fold(descs, |a, &l| a.checked_add(l));
            if total != Some(sgd.len()) {
                return Err(bad(&format!(
                    "{} bytes, its lengths say {total:?}",
                    sgd.len()
                )));
            }
            let (e0, s0) = (descs, descs + lens[0]);
            let (t0, t1) = (s0 + lens[1], s0 + lens[1] + lens[2]);
            // Image descriptor 0 (level 0): flags, then RGB and alpha slices, each an
            // offset into the level's data and a length.
            let d = &sgd[20..40];
            let slice = |at: usize| -> Result<Option<&'a [u8]>, String> {
                let (off, len) = (le32(d, at) as usize, le32(d, at + 4) as usize);
                if len == 0 {
                    return Ok(None);
                }
                off.checked_add(len)
                    .and_then(|end| level.data.get(off..end))
                    .map(Some)
                    .ok_or_else(|| {
                        bad(&format!(
                            "a slice of {len} bytes at {off} lies outside level 0 ({} bytes)",
                            level.data.len()
                        ))
                    })
            };
            let rgb = slice(4)?.ok_or_else(|| bad("level 0 has no RGB slice"))?;
            let alpha = slice(12)?;
            if ne == 0 || ns == 0 || lens[0] == 0 || lens[1] == 0 || lens[2] == 0 {
                return Err(bad("empty codebooks or tables"));
            }
            Ok(Payload {
                etc1s: true,
                width,
                height,
                codebooks: Some(Codebooks {
                    endpoint_count: ne,
                    endpoints: &sgd[e0..s0],
                    selector_count: ns,
                    selectors: &sgd[s0..t0],
                    tables: &sgd[t0..t1],
                }),
                rgb: rgb.into(),
                alpha,
            })
        }
        Some(ColorModel::UASTC) => {
            let want = nbx * nby * 16;
            let rgb: std::borrow::Cow<[u8]> = match scheme {
                None => level.data.into(),
                Some(SupercompressionScheme::Zstandard) => zstd(level.data, want)?.into(),
                s => {
                    return Err(format!(
                        "KTX2 UASTC with supercompression {s:?} (none or Zstandard are read)"
                    ));
                }
            };
            if rgb.len() != want {
                return Err(format!(
                    "damaged KTX2 UASTC data: level 0 has {} bytes, {width} x {height} pixels \
                     need {want}",
                    rgb.len()
                ));
            }
            Ok(Payload {
                etc1s: false,
                width,
                height,
                codebooks: None,
                rgb,
                alpha: None,
            })
        }
        m => Err(format!(
            "KTX2 colour model {m:?}: only Basis Universal (ETC1S, UASTC) is read"
        )),
    }
}

/// Inflates a Zstandard level of known size, reading no more than `want + 1` bytes out.
fn zstd(data: &[u8], want: usize) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let dec = ruzstd::decoding::StreamingDecoder::new(data)
        .map_err(|e| format!("damaged KTX2 Zstandard data: {e}"))?;
    let mut out = Vec::with_capacity(want);
    dec.take(want as u64 + 1)
        .read_to_end(&mut out)
        .map_err(|e| format!("damaged KTX2 Zstandard data: {e}"))?;
    Ok(out)
}

/// basisu's CRC-16 (`basist::crc16`), which the `.basis` header carries.
fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = !0;
    for &b in bytes {
        let q = (b as u16) ^ (crc >> 8);
        let k = (q >> 4) ^ q;
        crc = (((crc << 8) ^ k) ^ (k << 5)) ^ (k << 12);
    }
    !crc
}

/// `n` as `width` little-endian bytes (the `.basis` header's packed integers).
fn put(out: &mut Vec<u8>, n: u64, width: usize) {
    out.extend_from_slice(&n.to_le_bytes()[..width]);
}

/// A one-image, one-level `.basis` file holding `p`: header, slice descriptors, codebooks
/// and tables (ETC1S), then the slices.
fn to_basis(p: &Payload) -> Vec<u8> {
    let slices: Vec<&[u8]> = std::iter::once(&p.rgb[..]).chain(p.alpha).collect();
    let none = Codebooks::default();
    let cb = p.codebooks.as_ref().unwrap_or(&none);
    let (ep, sel, tables) = (cb.endpoints, cb.selectors, cb.tables);
    let descs_at = HEADER_LEN;
    let ep_at = descs_at + SLICE_LEN * slices.len();
    let sel_at = ep_at + ep.len();
    let tables_at = sel_at + sel.len();
    let mut slice_at = tables_at + tables.len();
    let mut data = Vec::new();
    for (i, s) in slices.iter().enumerate() {
        put(&mut data, 0, 3); // image index
        put(&mut data, 0, 1); // level index
        put(
            &mut data,
            if i == 1 { SLICE_HAS_ALPHA } else { 0 } as u64,
            1,
        );
        put(&mut data, p.width as u64, 2);
        put(&mut data, p.height as u64, 2);
        put(&mut data, blocks(p.width) as u64, 2);
        put(&mut data, blocks(p.height) as u64, 2);
        put(&mut data, slice_at as u64, 4);
        put(&mut data, s.len() as u64, 4);
        put(&mut data, crc16(s) as u64, 2);
        slice_at += s.len();
    }
    for part in [ep, sel, tables].into_iter().chain(slices.iter().copied()) {
        data.extend_from_slice(part);
    }
    let mut flags = if p.etc1s { FLAG_ETC1S } else { 0 };
    if p.alpha.is_some() {
        flags |= FLAG_HAS_ALPHA_SLICES;
    }
    // The header after its CRC field, which covers it.
    let mut tail = Vec::with_capacity(HEADER_LEN - 8);
    put(&mut tail, data.len() as u64, 4);
    put(&mut tail, crc16(&data) as u64, 2);
    put(&mut tail, slices.len() as u64, 3);
    put(&mut tail, 1, 3); // images
    put(&mut tail, u64::from(!p.etc1s), 1); // tex format: 0 ETC1S, 1 UASTC 4x4
    put(&mut tail, flags as u64, 2);
    put(&mut tail, 0, 1); // 2D
    put(&mut tail, 0, 3); // us per frame
    put(&mut tail, 0, 4); // reserved
    put(&mut tail, 0, 8); // user data 0 and 1
    put(&mut tail, cb.endpoint_count as u64, 2);
    put(&mut tail, ep_at as u64, 4);
    put(&mut tail, ep.len() as u64, 3);
    put(&mut tail, cb.selector_count as u64, 2);
    put(&mut tail, sel_at as u64, 4);
    put(&mut tail, sel.len() as u64, 3);
    put(&mut tail, tables_at as u64, 4);
    put(&mut tail, tables.len() as u64, 4);
    put(&mut tail, descs_at as u64, 4);
    put(&mut tail, 0, 8); // no extended data
    debug_assert_eq!(tail.len(), HEADER_LEN - 8);
    let mut out = Vec::with_capacity(HEADER_LEN + data.len());
    put(&mut out, u64::from(u16::from_be_bytes([b'B', b's'])), 2);
    put(&mut out, BASIS_VERSION as u64, 2);
    put(&mut out, HEADER_LEN as u64, 2);
    put(&mut out, crc16(&tail) as u64, 2);
    out.extend_from_slice(&tail);
    out.extend_from_slice(&data);
    out
}

/// The KTX2 file of level 0 of image 0 of a `.basis` file as the `basis-universal`
/// encoder writes it (no global codebook), as `KHR_texture_basisu` wants it: ETC1S
/// BasisLZ-supercompressed, UASTC as it is or, with `zstd`, Zstandard-supercompressed
/// (ruzstd's fastest level). For tests and fixtures; the message says why a file is refused.
pub fn from_basis(basis: &[u8], zstd: bool) -> Result<Vec<u8>, String> {
    if basis.len() < HEADER_LEN
        || le16(basis, 0) != u16::from_be_bytes([b'B', b's'])
        || le16(basis, 2) != BASIS_VERSION
    {
        return Err("not a .basis file of version 0x13".into());
    }
    let u24 = |at: usize| u24_of(basis, at);
    let total_slices = u24(14) as usize;
    let etc1s = basis[20] == 0;
    let flags = le16(basis, 21);
    if flags & FLAG_USES_GLOBAL_CODEBOOK != 0 {
        return Err(".basis file with a global codebook".into());
    }
    let range = |ofs: usize, len: usize| {
        basis
            .get(ofs..ofs + len)
            .ok_or_else(|| format!(".basis part of {len} bytes at {ofs} is outside the file"))
    };
    let descs_at = le32(basis, 65) as usize;
    let mut level0: Vec<(u8, u32, u32, &[u8])> = Vec::new();
    for i in 0..total_slices {
        let d = range(descs_at + SLICE_LEN * i, SLICE_LEN)?;
        let (image, level) = (u24_of(d, 0), d[3]);
        if image == 0 && level == 0 {
            let s = range(le32(d, 13) as usize, le32(d, 17) as usize)?;
            level0.push((d[4], le16(d, 5) as u32, le16(d, 7) as u32, s));
        }
    }
    // ETC1S keeps alpha in a slice of its own, flagged; UASTC has one slice, flagged when
    // its blocks hold alpha.
    let rgb = level0
        .iter()
        .find(|s| !etc1s || s.0 & SLICE_HAS_ALPHA == 0)
        .ok_or(".basis file without an RGB slice for image 0")?;
    let alpha = level0.iter().find(|s| etc1s && s.0 & SLICE_HAS_ALPHA != 0);
    let (width, height) = (rgb.1, rgb.2);

    let mut sgd = Vec::new();
    let (level, uncompressed, scheme, model, channels): (Vec<u8>, usize, u32, u8, Vec<u8>) =
        if etc1s {
            let ep = range(le32(basis, 41) as usize, u24(45) as usize)?;
            let sel = range(le32(basis, 50) as usize, u24(54) as usize)?;
            let tables = range(le32(basis, 57) as usize, le32(basis, 61) as usize)?;
            sgd.extend_from_slice(&basis[39..41]); // endpoint count
            sgd.extend_from_slice(&basis[48..50]); // selector count
            for l in [ep.len(), sel.len(), tables.len(), 0] {
                put(&mut sgd, l as u64, 4);
            }
            let alpha_len = alpha.map_or(0, |a| a.3.len());
            put(&mut sgd, 0, 4); // image flags
            put(&mut sgd, 0, 4);
            put(&mut sgd, rgb.3.len() as u64, 4);
            put(
                &mut sgd,
                if alpha_len > 0 { rgb.3.len() } else { 0 } as u64,
                4,
            );
            put(&mut sgd, alpha_len as u64, 4);
            for part in [ep, sel, tables] {
                sgd.extend_from_slice(part);
            }
            let mut level = rgb.3.to_vec();
            let mut ch = vec![CHANNEL_ETC1S_RGB];
            if let Some(a) = alpha {
                level.extend_from_slice(a.3);
                ch.push(CHANNEL_ETC1S_AAA);
            }
            (level, 0, 1, 163, ch)
        } else {
            let raw = rgb.3;
            let ch = if flags & FLAG_HAS_ALPHA_SLICES != 0 || rgb.0 & SLICE_HAS_ALPHA != 0 {
                CHANNEL_UASTC_RGBA
            } else {
                CHANNEL_UASTC_RGB
            };
            if zstd {
                let c = ruzstd::encoding::compress_to_vec(
                    raw,
                    ruzstd::encoding::CompressionLevel::Fastest,
                );
                (c, raw.len(), 2, 166, vec![ch])
            } else {
                (raw.to_vec(), raw.len(), 0, 166, vec![ch])
            }
        };

    // Data format descriptor: one basic block, one 16-byte sample per channel.
    let mut dfd = Vec::new();
    let block_len = 24 + 16 * channels.len();
    put(&mut dfd, (4 + block_len) as u64, 4);
    put(&mut dfd, 0, 4); // Khronos vendor, basic descriptor type
    put(&mut dfd, 2, 2); // version
    put(&mut dfd, block_len as u64, 2);
    dfd.extend_from_slice(&[model, 1, 2, 0]); // BT.709 primaries, sRGB transfer, straight
    dfd.extend_from_slice(&[3, 3, 0, 0]); // 4 x 4 blocks
    let bytes_plane0 = if etc1s { 0 } else { 16 };
    dfd.extend_from_slice(&[bytes_plane0, 0, 0, 0, 0, 0, 0, 0]);
    let bits: u8 = if etc1s { 63 } else { 127 };
    for (i, &c) in channels.iter().enumerate() {
        put(&mut dfd, (i * (bits as usize + 1)) as u64, 2);
        dfd.extend_from_slice(&[bits, c, 0, 0, 0, 0]);
        put(&mut dfd, 0, 4);
        put(&mut dfd, u32::MAX as u64, 4);
    }

    let dfd_at = 80 + 24;
    let sgd_at = (dfd_at + dfd.len()).next_multiple_of(8);
    let level_at = (sgd_at + sgd.len()).next_multiple_of(16);
    let mut out = Vec::with_capacity(level_at + level.len());
    out.extend_from_slice(&[
        0xAB, b'K', b'T', b'X', b' ', b'2', b'0', 0xBB, b'\r', b'\n', 0x1A, b'\n',
    ]);
    for v in [0, 1, width, height, 0, 0, 1, 1, scheme] {
        put(&mut out, v as u64, 4);
    }
    put(&mut out, dfd_at as u64, 4);
    put(&mut out, dfd.len() as u64, 4);
    put(&mut out, 0, 8); // no key/value data
    put(&mut out, if sgd.is_empty() { 0 } else { sgd_at } as u64, 8);
    put(&mut out, sgd.len() as u64, 8);
    put(&mut out, level_at as u64, 8);
    put(&mut out, level.len() as u64, 8);
    put(&mut out, uncompressed as u64, 8);
    out.extend_from_slice(&dfd);
    out.resize(sgd_at, 0);
    out.extend_from_slice(&sgd);
    out.resize(level_at, 0);
    out.extend_from_slice(&level);
    Ok(out)
}

/// Basis Universal's two payloads, for [`encode`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// ETC1S at basisu's default quality (lossy, small; BasisLZ in KTX2).
    Etc1s,
    /// UASTC at basisu's default level, the level data as it is.
    Uastc,
    /// UASTC, Zstandard-supercompressed (what `toktx --uastc --zcmp` writes).
    UastcZstd,
}

/// `img` encoded by the `basis-universal` encoder (basisu 1.16, sRGB, no mipmaps) as a
/// `KHR_texture_basisu` KTX2 file. For tests and fixtures: it is how the reader's KTX2 path
/// is checked against a known source image.
pub fn encode(img: &image::RgbaImage, format: Format) -> Result<Vec<u8>, String> {
    from_basis(&encode_basis(img, format)?, format == Format::UastcZstd)
}

/// `img` as the `.basis` file the encoder writes.
#[allow(unsafe_code)]
fn encode_basis(img: &image::RgbaImage, format: Format) -> Result<Vec<u8>, String> {
    use basis_universal::{BasisTextureFormat, ColorSpace, Compressor, CompressorParams};
    let mut params = CompressorParams::new();
    params.set_basis_format(if format == Format::Etc1s {
        BasisTextureFormat::ETC1S
    } else {
        BasisTextureFormat::UASTC4x4
    });
    params.set_etc1s_quality_level(basis_universal::ETC1S_QUALITY_DEFAULT);
    params.set_uastc_quality_level(basis_universal::UASTC_QUALITY_DEFAULT);
    params.set_color_space(ColorSpace::Srgb);
    params.set_generate_mipmaps(false);
    params.set_print_status_to_stdout(false);
    params
        .source_image_mut(0)
        .init(img.as_raw(), img.width(), img.height(), 4);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    let mut c = Compressor::new(threads);
    // SAFETY: the parameters are the binding's own setters with in-range values (quality
    // levels from its constants) and one RGBA8 source image whose buffer matches its size,
    // the case the C++ encoder validates and the binding's own tests run.
    let ok = unsafe { c.init(&params) };
    if !ok {
        return Err("the basisu encoder refused its parameters".into());
    }
    // SAFETY: as above; `init` accepted the parameters.
    unsafe { c.process() }.map_err(|e| format!("the basisu encoder failed: {e:?}"))?;
    Ok(c.basis_file().to_vec())
}

fn u24_of(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], 0])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn psnr(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
        let se: f64 = a
            .as_raw()
            .iter()
            .zip(b.as_raw())
            .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
            .sum();
        let mse = se / a.as_raw().len() as f64;
        10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
    }

    /// A gradient with a sharp red disc, the left quarter half transparent when `alpha`.
    /// Not a multiple of 4 wide or high, so partial blocks are covered. The disc's edges
    /// are what ETC1S (one colour pair per 4 × 4 block) loses most on: 23.9 dB here,
    /// UASTC 48–54 dB (2026-12-22).
    fn source(alpha: bool) -> image::RgbaImage {
        image::RgbaImage::from_fn(37, 20, |x, y| {
            let inside = (x as i32 - 18).pow(2) + (y as i32 - 10).pow(2) < 36;
            let a = if alpha && x < 9 { 128 } else { 255 };
            if inside {
                image::Rgba([230, 40, 30, a])
            } else {
                image::Rgba([(x * 3) as u8, (y * 5) as u8, 120, a])
            }
        })
    }

    #[test]
    fn encoded_images_decode_back_in_every_form() {
        for alpha in [false, true] {
            let src = source(alpha);
            for (format, floor) in [
                (Format::Etc1s, 22.0),
                (Format::Uastc, 45.0),
                (Format::UastcZstd, 45.0),
            ] {
                let basis = encode_basis(&src, format).unwrap();
                let ktx = from_basis(&basis, format == Format::UastcZstd).unwrap();
                assert_eq!(dimensions(&ktx), Some(src.dimensions()));
                let out = decode(&ktx).unwrap();
                assert_eq!(out.dimensions(), src.dimensions());
                // Through KTX2 and our repackaging, the pixels basisu gives for the file its
                // encoder wrote, bit for bit.
                let mut t = Transcoder::new();
                t.prepare_transcoding(&basis).unwrap();
                let direct = t
                    .transcode_image_level(
                        &basis,
                        TranscoderTextureFormat::RGBA32,
                        TranscodeParameters::default(),
                    )
                    .unwrap();
                assert!(out.as_raw() == &direct, "{format:?} alpha {alpha}");
                let p = psnr(&src, &out);
                assert!(p >= floor, "{format:?} alpha {alpha}: {p:.1} dB");
                // The UASTC forms hold the same blocks.
                if format == Format::UastcZstd {
                    assert_eq!(out, decode(&encode(&src, Format::Uastc).unwrap()).unwrap());
                }
            }
        }
    }

    #[test]
    fn the_basis_header_crc_is_basisus() {
        // The encoder's own header CRC, over the header after the field.
        let c = {
            let ktx = encode(&source(false), Format::Etc1s).unwrap();
            let r = ktx2::Reader::new(&ktx[..]).unwrap();
            to_basis(&payload(&r).unwrap())
        };
        assert_eq!(le16(&c, 6), crc16(&c[8..HEADER_LEN]));
        // basist::crc16 of "123456789": CRC-16/GENIBUS.
        assert_eq!(crc16(b"123456789"), 0xD64E);
    }

    #[test]
    fn damaged_payloads_are_errors_not_crashes() {
        let src = source(true);
        for format in [Format::Etc1s, Format::Uastc, Format::UastcZstd] {
            let ktx = encode(&src, format).unwrap();
            // Truncated anywhere: refused by the container checks.
            for cut in [10, 90, ktx.len() / 2, ktx.len() - 1] {
                assert!(decode(&ktx[..cut]).is_err(), "{format:?} cut at {cut}");
            }
            // Bytes flipped in the global data or the level: an error or some image, never
            // a crash.
            for at in (104..ktx.len()).step_by(7) {
                let mut bad = ktx.clone();
                bad[at] ^= 0xa5;
                if let Ok(img) = decode(&bad) {
                    assert_eq!(img.dimensions(), src.dimensions());
                }
            }
        }
    }

    #[test]
    fn forged_containers_are_refused_without_a_panic() {
        assert!(decode(b"not ktx2").unwrap_err().contains("damaged KTX2"));
        let mut head = vec![
            0xAB, b'K', b'T', b'X', b' ', b'2', b'0', 0xBB, b'\r', b'\n', 0x1A, b'\n',
        ];
        head.resize(200, 0xff);
        assert!(decode(&head).is_err());
    }
}
