//! `EXT_meshopt_compression` / `KHR_meshopt_compression`: a compressed bufferView decoded
//! to the bytes the plain view would hold, with the `meshopt` crate (meshoptimizer's own
//! decoders, which are safe on untrusted input: damaged data gives an error or garbage
//! values, never a read out of bounds; garbage indices are caught by the reader's range
//! checks).
//!
//! The extension object says where the compressed bytes are (`buffer`, `byteOffset`,
//! `byteLength`), what they decode to (`count` elements of `byteStride` bytes) and how
//! (`mode` ATTRIBUTES / TRIANGLES / INDICES, `filter` NONE / OCTAHEDRAL / QUATERNION /
//! EXPONENTIAL / COLOR). The view's own buffer is then usually a `fallback` buffer without
//! bytes.

use serde_json::Value;

/// The two names of the extension (EXT first, the Khronos ratification second; the
/// bitstream is the same, KHR also allows vertex codec version 1 and the COLOR filter,
/// which meshoptimizer 1.x decodes either way).
pub const NAMES: [&str; 2] = ["EXT_meshopt_compression", "KHR_meshopt_compression"];

/// A compressed view's extension object, parsed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Compressed {
    pub buffer: usize,
    pub offset: usize,
    pub length: usize,
    pub stride: usize,
    pub count: usize,
    pub mode: String,
    pub filter: String,
}

/// The compression of a bufferView, if any (`Err` for a malformed extension object).
pub(crate) fn compressed(view: &Value) -> Result<Option<Compressed>, String> {
    let Some(ext) = NAMES
        .iter()
        .find_map(|n| view.get("extensions").and_then(|e| e.get(*n)))
    else {
        return Ok(None);
    };
    let num = |k: &str| -> Result<usize, String> {
        ext.get(k)
            .and_then(Value::as_u64)
            .and_then(|v| usize::try_from(v).ok())
            .ok_or_else(|| format!("meshopt compression without a valid {k:?}"))
    };
    let text = |k: &str, default: &str| {
        ext.get(k)
            .and_then(Value::as_str)
            .unwrap_or(default)
            .to_string()
    };
    Ok(Some(Compressed {
        buffer: num("buffer")?,
        offset: ext.get("byteOffset").and_then(Value::as_u64).unwrap_or(0) as usize,
        length: num("byteLength")?,
        stride: num("byteStride")?,
        count: num("count")?,
        mode: text("mode", ""),
        filter: text("filter", "NONE"),
    }))
}

/// Whether a buffer is a meshopt fallback (a placeholder whose bytes are never read).
pub(crate) fn is_fallback(buffer: &Value) -> bool {
    NAMES.iter().any(|n| {
        buffer
            .get("extensions")
            .and_then(|e| e.get(*n))
            .and_then(|e| e.get("fallback"))
            .and_then(Value::as_bool)
            == Some(true)
    })
}

/// Decodes `data` (the compressed bytes) to `c.count × c.stride` bytes. `max_bytes` caps
/// the output, checked before anything is allocated.
pub(crate) fn decode(c: &Compressed, data: &[u8], max_bytes: u64) -> Result<Vec<u8>, String> {
    let total = (c.count as u64).saturating_mul(c.stride as u64);
    if total > max_bytes {
        return Err(format!(
            "decodes to {total} bytes, more than the limit of {max_bytes}"
        ));
    }
    let bad = |e: meshopt::Error| format!("damaged meshopt data ({} mode): {e}", c.mode);
    match c.mode.as_str() {
        "ATTRIBUTES" => {
            if c.stride == 0 || !c.stride.is_multiple_of(4) || c.stride > 256 {
                return Err(format!(
                    "ATTRIBUTES byteStride {} (must be a multiple of 4, at most 256)",
                    c.stride
                ));
            }
            let mut out = vertices(data, c.count, c.stride).map_err(bad)?;
            filter(&mut out, c)?;
            Ok(out)
        }
        "TRIANGLES" | "INDICES" => {
            if c.filter != "NONE" {
                return Err(format!("{} mode with filter {}", c.mode, c.filter));
            }
            let tri = c.mode == "TRIANGLES";
            if tri && !c.count.is_multiple_of(3) {
                return Err(format!("TRIANGLES mode with count {}", c.count));
            }
            match c.stride {
                2 => {
                    let v: Vec<u16> = if tri {
                        meshopt::decode_index_buffer(data, c.count)
                    } else {
                        meshopt::decode_index_sequence(data, c.count)
                    }
                    .map_err(bad)?;
                    Ok(v.iter().flat_map(|i| i.to_le_bytes()).collect())
                }
                4 => {
                    let v: Vec<u32> = if tri {
                        meshopt::decode_index_buffer(data, c.count)
                    } else {
                        meshopt::decode_index_sequence(data, c.count)
                    }
                    .map_err(bad)?;
                    Ok(v.iter().flat_map(|i| i.to_le_bytes()).collect())
                }
                s => Err(format!("{} mode with byteStride {s} (2 or 4)", c.mode)),
            }
        }
        m => Err(format!("unknown meshopt mode {m:?}")),
    }
}

/// `meshopt::decode_vertex_buffer` for a stride known only at run time: the element type
/// is a byte array of that size (a multiple of 4 up to 256, as the format allows).
fn vertices(data: &[u8], count: usize, stride: usize) -> Result<Vec<u8>, meshopt::Error> {
    fn go<const N: usize>(data: &[u8], count: usize) -> Result<Vec<u8>, meshopt::Error>
    where
        [u8; N]: Default,
    {
        let v: Vec<[u8; N]> = meshopt::decode_vertex_buffer(data, count)?;
        Ok(v.into_flattened())
    }
    macro_rules! strides {
        ($($n:literal)*) => {
            match stride {
                $($n => go::<$n>(data, count),)*
                _ => go_large(data, count, stride),
            }
        };
    }
    strides!(4 8 12 16 20 24 28 32)
}

/// Strides past 32 bytes (`[u8; N]: Default` stops at 32): decoded as `[u32; N/4]`-sized
/// elements through a fixed 256-byte element and repacked.
fn go_large(data: &[u8], count: usize, stride: usize) -> Result<Vec<u8>, meshopt::Error> {
    #[derive(Clone, Copy)]
    struct Wide<const N: usize>([u8; N]);
    impl<const N: usize> Default for Wide<N> {
        fn default() -> Self {
            Wide([0; N])
        }
    }
    fn go<const N: usize>(data: &[u8], count: usize) -> Result<Vec<u8>, meshopt::Error> {
        let v: Vec<Wide<N>> = meshopt::decode_vertex_buffer(data, count)?;
        Ok(v.into_iter().flat_map(|w| w.0).collect())
    }
    macro_rules! strides {
        ($($n:literal)*) => {
            match stride {
                $($n => go::<$n>(data, count),)*
                _ => Err(meshopt::Error::Parse(format!("byteStride {stride}"))),
            }
        };
    }
    strides!(36 40 44 48 52 56 60 64 68 72 76 80 84 88 92 96 100 104 108 112 116 120 124 128
        132 136 140 144 148 152 156 160 164 168 172 176 180 184 188 192 196 200 204 208 212 216
        220 224 228 232 236 240 244 248 252 256)
}

/// Applies the view's filter to the decoded elements, in place.
fn filter(out: &mut [u8], c: &Compressed) -> Result<(), String> {
    let i16s = |b: &[u8]| -> Vec<[i16; 4]> {
        b.chunks_exact(8)
            .map(|e| std::array::from_fn(|k| i16::from_le_bytes([e[2 * k], e[2 * k + 1]])))
            .collect()
    };
    let put_i16s = |out: &mut [u8], v: &[[i16; 4]]| {
        for (o, e) in out.chunks_exact_mut(2).zip(v.as_flattened()) {
            o.copy_from_slice(&e.to_le_bytes());
        }
    };
    let i8s = |b: &[u8]| -> Vec<[i8; 4]> {
        b.chunks_exact(4)
            .map(|e| std::array::from_fn(|k| e[k] as i8))
            .collect()
    };
    let put_i8s = |out: &mut [u8], v: &[[i8; 4]]| {
        for (o, e) in out.iter_mut().zip(v.as_flattened()) {
            *o = *e as u8;
        }
    };
    match (c.filter.as_str(), c.stride) {
        ("NONE", _) => {}
        ("OCTAHEDRAL", 4) => {
            let mut v = i8s(out);
            meshopt::decode_filter_oct(&mut v);
            put_i8s(out, &v);
        }
        ("OCTAHEDRAL", 8) => {
            let mut v = i16s(out);
            meshopt::decode_filter_oct(&mut v);
            put_i16s(out, &v);
        }
        ("QUATERNION", 8) => {
            let mut v = i16s(out);
            meshopt::decode_filter_quat(&mut v);
            put_i16s(out, &v);
        }
        ("COLOR", 4) => {
            let mut v = i8s(out);
            meshopt::decode_filter_color(&mut v);
            put_i8s(out, &v);
        }
        ("COLOR", 8) => {
            let mut v = i16s(out);
            meshopt::decode_filter_color(&mut v);
            put_i16s(out, &v);
        }
        ("EXPONENTIAL", s) if s.is_multiple_of(4) => {
            // Each 32-bit component decodes on its own, so one component per element.
            let mut v: Vec<[u32; 1]> = out
                .chunks_exact(4)
                .map(|e| [u32::from_le_bytes([e[0], e[1], e[2], e[3]])])
                .collect();
            meshopt::decode_filter_exp(&mut v);
            for (o, e) in out.chunks_exact_mut(4).zip(v.as_flattened()) {
                o.copy_from_slice(&e.to_le_bytes());
            }
        }
        (f, s) => return Err(format!("meshopt filter {f} with byteStride {s}")),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(mode: &str, stride: usize, count: usize, filter: &str) -> Compressed {
        Compressed {
            buffer: 0,
            offset: 0,
            length: 0,
            stride,
            count,
            mode: mode.into(),
            filter: filter.into(),
        }
    }

    #[test]
    fn vertices_and_indices_round_trip() {
        let verts: Vec<[u16; 6]> = (0..100u16)
            .map(|i| [i, i * 3, 7, i ^ 5, 1000 - i, 42])
            .collect();
        let enc = meshopt::encode_vertex_buffer(&verts).unwrap();
        let dec = decode(&c("ATTRIBUTES", 12, 100, "NONE"), &enc, 1 << 20).unwrap();
        let want: Vec<u8> = verts
            .as_flattened()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(dec, want);
        let idx: Vec<u32> = (0..30).map(|i| (i * 7) % 50).collect();
        let enc = meshopt::encode_index_buffer(&idx, 50).unwrap();
        let dec = decode(&c("TRIANGLES", 4, 30, "NONE"), &enc, 1 << 20).unwrap();
        let want: Vec<u8> = idx.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(dec, want);
        // A wide stride (> 32 bytes) goes through the second table.
        let wide: Vec<[u32; 10]> = (0..20u32).map(|i| [i; 10]).collect();
        let enc = meshopt::encode_vertex_buffer(&wide).unwrap();
        let dec = decode(&c("ATTRIBUTES", 40, 20, "NONE"), &enc, 1 << 20).unwrap();
        assert_eq!(dec.len(), 800);
        assert_eq!(&dec[40..44], &1u32.to_le_bytes());
    }

    #[test]
    fn damaged_data_is_an_error() {
        let verts: Vec<[u8; 8]> = (0..64u8).map(|i| [i; 8]).collect();
        let enc = meshopt::encode_vertex_buffer(&verts).unwrap();
        for cut in [0, 1, enc.len() / 2, enc.len() - 1] {
            assert!(decode(&c("ATTRIBUTES", 8, 64, "NONE"), &enc[..cut], 1 << 20).is_err());
        }
        let mut junk = enc.clone();
        junk[0] = 0x00; // not a vertex codec header
        assert!(decode(&c("ATTRIBUTES", 8, 64, "NONE"), &junk, 1 << 20).is_err());
        assert!(decode(&c("ATTRIBUTES", 6, 64, "NONE"), &enc, 1 << 20).is_err());
        assert!(decode(&c("TRIANGLES", 2, 64, "NONE"), &enc, 1 << 20).is_err());
        assert!(decode(&c("ATTRIBUTES", 8, 1 << 30, "NONE"), &enc, 1 << 20).is_err());
        assert!(decode(&c("NONSENSE", 8, 64, "NONE"), &enc, 1 << 20).is_err());
    }
}
