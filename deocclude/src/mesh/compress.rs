//! Compressed glTF on output: which compression a stage writes (`--compress`), which one an
//! input came with (so a compressed tileset goes out compressed the same way), and the
//! `EXT_meshopt_compression` bufferView encoder the GLB writer ([`super::glb`]) calls.
//!
//! meshopt output is lossless: the writer's f32 attributes and u32 indices go through
//! meshoptimizer's vertex codec (version 0, the one `EXT_meshopt_compression` allows) and
//! index-sequence codec (mode `INDICES`), filter `NONE`, in the writer's own vertex order;
//! reading the file back gives the same [`super::Mesh`] bit for bit. The `TRIANGLES` index
//! codec would be smaller but rotates triangles (`[1, 2, 7]` comes back `[2, 7, 1]`): the
//! same surface, not the same mesh. The compressed bytes live in the GLB's binary
//! chunk; every compressed view points into a second, byte-less `fallback` buffer, and the
//! extension is required (`docs/3d-tiles.md`).
//!
//! Draco output is not written: the only well-kept pure-Rust Draco encoder (`draco-oxide`
//! 0.1.0-alpha.12) comes in a crate that pulls `image` with every default format (the
//! `rav1e` AVIF encoder among ~50 new crates) into the whole workspace, which would also
//! widen what every `with_guessed_format` call accepts. `--compress draco` is refused, and
//! an input that came in Draco-compressed goes out meshopt-compressed (with a warning).

use serde_json::{Value, json};
use std::path::Path;

/// The extension written by [`Compression::Meshopt`].
pub const MESHOPT: &str = "EXT_meshopt_compression";
/// The Draco extension (read only).
pub const DRACO: &str = "KHR_draco_mesh_compression";

/// How a GLB's geometry is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Plain accessors.
    #[default]
    None,
    /// `EXT_meshopt_compression` (lossless, see the module documentation).
    Meshopt,
    /// `KHR_draco_mesh_compression` (detected on input; not written).
    Draco,
}

impl Compression {
    pub fn as_str(self) -> &'static str {
        match self {
            Compression::None => "none",
            Compression::Meshopt => "meshopt",
            Compression::Draco => "draco",
        }
    }

    /// The compression a glTF JSON declares in `extensionsUsed` (Draco before meshopt, as a
    /// file using both is mostly Draco geometry).
    pub fn of_json(json: &Value) -> Compression {
        let used: Vec<&str> = json
            .get("extensionsUsed")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .collect();
        if used.contains(&DRACO) {
            Compression::Draco
        } else if used
            .iter()
            .any(|e| super::decode::meshopt::NAMES.contains(e))
        {
            Compression::Meshopt
        } else {
            Compression::None
        }
    }

    /// The compression of a mesh file (GLB, b3dm, `.gltf`) from its JSON alone; `None` for
    /// other formats and for files whose JSON cannot be read (the reader reports those).
    pub fn of_file(path: &Path) -> Compression {
        gltf_json(path).map_or(Compression::None, |j| Compression::of_json(&j))
    }
}

/// What the user asked for with `--compress`: `auto` (the default) writes what the input
/// came with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compress {
    #[default]
    Auto,
    Exactly(Compression),
}

/// The values `--compress` takes, for help texts.
pub const COMPRESS_VALUES: &str = "auto|none|meshopt|draco";

impl std::str::FromStr for Compress {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Compress::Auto),
            "none" => Ok(Compress::Exactly(Compression::None)),
            "meshopt" => Ok(Compress::Exactly(Compression::Meshopt)),
            // Parsed so that the stage can refuse it with its own one-line error.
            "draco" => Ok(Compress::Exactly(Compression::Draco)),
            _ => Err(format!("{s:?}: expected one of {COMPRESS_VALUES}")),
        }
    }
}

impl Compress {
    /// Refuses what cannot be written (`--compress draco`), before any work is done.
    pub fn check(self) -> Result<(), String> {
        match self {
            Compress::Exactly(Compression::Draco) => Err(format!(
                "--compress draco: Draco output is not written yet (only read); use meshopt \
                 ({MESHOPT}) or none (docs/3d-tiles.md)"
            )),
            _ => Ok(()),
        }
    }

    /// The compression written for a content that came with `input`. A Draco input under
    /// `auto` is written meshopt-compressed (Draco is not written): the second value says so.
    pub fn resolve(self, input: Compression) -> (Compression, bool) {
        match (self, input) {
            (Compress::Exactly(c), _) => (c, false),
            (Compress::Auto, Compression::Draco) => (Compression::Meshopt, true),
            (Compress::Auto, c) => (c, false),
        }
    }

    /// [`Compress::resolve`] for the mesh file `input`, with the Draco-to-meshopt warning
    /// printed on stderr (one line, naming the file).
    pub fn for_input(self, input: &Path) -> Compression {
        if matches!(self, Compress::Exactly(_)) {
            return self.resolve(Compression::None).0;
        }
        let (c, swapped) = self.resolve(Compression::of_file(input));
        if swapped {
            eprintln!("{}", draco_warning(&input.display().to_string(), 1));
        }
        c
    }
}

/// The warning for `n` Draco-compressed inputs (`what` names the file or tileset) written
/// meshopt-compressed.
pub fn draco_warning(what: &str, n: usize) -> String {
    let s = if n == 1 { "" } else { "s" };
    format!(
        "warning: {what}: {n} Draco-compressed content{s} written with {MESHOPT} instead (Draco \
         output is not written yet; --compress none for plain glTF)"
    )
}

/// The glTF JSON of a GLB (by its magic), a b3dm's GLB, or a `.gltf` file, read without
/// the binary data; `None` when there is none or it does not parse.
pub fn gltf_json(path: &Path) -> Option<Value> {
    use std::io::{Read, Seek, SeekFrom};
    const MAX_JSON: u64 = 64 << 20;
    let mut f = std::fs::File::open(path).ok()?;
    let mut word = |at: u64| -> Option<u64> {
        let mut b = [0u8; 4];
        f.seek(SeekFrom::Start(at)).ok()?;
        f.read_exact(&mut b).ok()?;
        Some(u32::from_le_bytes(b) as u64)
    };
    let magic = word(0).map(|m| (m as u32).to_le_bytes());
    let glb = match magic.as_ref() {
        Some(b"glTF") => 0,
        // b3dm header: magic, version, length, then the four table lengths.
        Some(b"b3dm") => 28 + (0..4).map(|k| word(12 + 4 * k)).sum::<Option<u64>>()?,
        _ => {
            let gltf = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("gltf"));
            if !gltf {
                return None;
            }
            let bytes = crate::fsx::read_limited(path, MAX_JSON, "file size").ok()?;
            return serde_json::from_slice(&bytes).ok();
        }
    };
    let len = word(glb + 12)?;
    if len > MAX_JSON {
        return None;
    }
    let mut v = vec![0u8; len as usize];
    f.seek(SeekFrom::Start(glb + 20)).ok()?;
    f.read_exact(&mut v).ok()?;
    serde_json::from_slice(&v).ok()
}

/// meshopt state of a GLB under construction: the compressed bytes go to the binary chunk,
/// the views' decoded bytes are laid out in the fallback buffer (index 1).
#[derive(Debug, Default)]
pub(super) struct Meshopt {
    /// Length of the (byte-less) fallback buffer so far.
    pub fallback_len: usize,
}

impl Meshopt {
    /// Appends `encoded` (the compressed form of `raw_len` bytes: `count` vertices of
    /// `Some(stride)` bytes, or `count` u32 indices for `None`) to `data` and returns the
    /// bufferView object.
    pub fn view(
        &mut self,
        data: &mut Vec<u8>,
        encoded: &[u8],
        raw_len: usize,
        count: usize,
        vertex_stride: Option<usize>,
    ) -> Value {
        // ARRAY_BUFFER / ELEMENT_ARRAY_BUFFER.
        let (mode, stride, target) = match vertex_stride {
            Some(s) => ("ATTRIBUTES", s, 34962),
            None => ("INDICES", 4, 34963),
        };
        while !data.len().is_multiple_of(4) {
            data.push(0);
        }
        let offset = data.len();
        data.extend_from_slice(encoded);
        while !self.fallback_len.is_multiple_of(4) {
            self.fallback_len += 1;
        }
        let mut v = json!({
            "buffer": 1,
            "byteOffset": self.fallback_len,
            "byteLength": raw_len,
            "target": target,
            "extensions": { MESHOPT: {
                "buffer": 0,
                "byteOffset": offset,
                "byteLength": encoded.len(),
                "byteStride": stride,
                "count": count,
                "mode": mode,
            }},
        });
        if mode == "ATTRIBUTES" {
            v["byteStride"] = json!(stride);
        }
        self.fallback_len += raw_len;
        v
    }

    /// The fallback buffer object.
    pub fn fallback_buffer(&self) -> Value {
        json!({
            "byteLength": self.fallback_len.max(1),
            "extensions": { MESHOPT: { "fallback": true } },
        })
    }
}

/// meshoptimizer's vertex codec, version 0 (the only one `EXT_meshopt_compression` allows).
pub(super) fn encode_vertices<T>(items: &[T]) -> Result<Vec<u8>, String> {
    meshopt::encode_vertex_buffer_level(items, 2, Some(0)).map_err(|e| format!("{e:?}"))
}

/// meshoptimizer's index-sequence codec (INDICES mode: the order of every index is kept)
/// over `indices` of `vertices` vertices.
pub(super) fn encode_indices(indices: &[[u32; 3]], vertices: usize) -> Result<Vec<u8>, String> {
    let flat: Vec<u32> = indices.iter().flatten().copied().collect();
    meshopt::encode_index_sequence(&flat, vertices).map_err(|e| format!("{e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choices_parse_and_resolve() {
        assert_eq!("auto".parse::<Compress>(), Ok(Compress::Auto));
        assert_eq!(
            "MESHOPT".parse::<Compress>(),
            Ok(Compress::Exactly(Compression::Meshopt))
        );
        let draco = "draco".parse::<Compress>().unwrap();
        assert!(draco.check().unwrap_err().contains("not written"));
        assert_eq!(Compress::Auto.check(), Ok(()));
        assert!(
            "zip"
                .parse::<Compress>()
                .unwrap_err()
                .contains(COMPRESS_VALUES)
        );
        let auto = Compress::Auto;
        assert_eq!(auto.resolve(Compression::None), (Compression::None, false));
        assert_eq!(
            auto.resolve(Compression::Meshopt),
            (Compression::Meshopt, false)
        );
        assert_eq!(
            auto.resolve(Compression::Draco),
            (Compression::Meshopt, true)
        );
        let none = Compress::Exactly(Compression::None);
        assert_eq!(
            none.resolve(Compression::Meshopt),
            (Compression::None, false)
        );
    }

    #[test]
    fn compression_is_read_from_extensions_used() {
        let j = |e: &[&str]| json!({ "extensionsUsed": e });
        assert_eq!(Compression::of_json(&json!({})), Compression::None);
        assert_eq!(
            Compression::of_json(&j(&["KHR_meshopt_compression"])),
            Compression::Meshopt
        );
        assert_eq!(
            Compression::of_json(&j(&[MESHOPT, DRACO])),
            Compression::Draco
        );
        assert_eq!(
            Compression::of_json(&j(&["KHR_mesh_quantization"])),
            Compression::None
        );
    }
}
