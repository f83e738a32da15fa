//! Wavefront OBJ + MTL reader (through `tobj`).
//!
//! One [`Primitive`] per OBJ object/group (tobj model), triangulated and single-indexed.
//! Material libraries and `map_Kd` textures are resolved inside the OBJ's folder with
//! [`fsx::safe_join`] (textures relative to their MTL file, as the format says); a missing
//! MTL or texture is an error rather than a silently white mesh. OBJ's `v` texture
//! coordinate grows upwards, ours (glTF's) downwards: `v = 1 − v_obj`. Vertex colors
//! (`v x y z r g b`) are taken as sRGB, as OBJ writers store display colors, and turned
//! into linear `COLOR_0` values. OBJ has no nodes and is often written in UTM, so the
//! origin is the scene-frame bounding box minimum floored to whole metres (z = 0), and
//! positions are made relative to it in f64 before they are rounded to f32.

use super::{Material, Mesh, MeshLimits, Primitive, Texture, TextureRef, UpAxis, Wrap, to_scene};
use crate::error::{Error, Result};
use crate::fsx;
use std::cell::RefCell;
use std::collections::HashMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

fn folder(p: &Path) -> &Path {
    p.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The file name and clamp flag of a `map_Kd` value, which may start with options
/// (`-clamp on`, `-o u v w`, `-bm 1`, ...). Without options the whole value is the name,
/// so names with spaces work.
fn parse_map(value: &str) -> (String, bool) {
    let value = value.trim();
    if !value.starts_with('-') {
        return (value.replace('\\', "/"), false);
    }
    let toks: Vec<&str> = value.split_whitespace().collect();
    let mut clamp = false;
    let mut i = 0;
    while i < toks.len() && toks[i].starts_with('-') && toks[i].parse::<f64>().is_err() {
        let opt = toks[i];
        i += 1;
        let (min_args, max_args) = match opt {
            "-blendu" | "-blendv" | "-cc" | "-clamp" | "-bm" | "-boost" | "-texres"
            | "-imfchan" | "-type" => (1, 1),
            "-mm" => (2, 2),
            "-o" | "-s" | "-t" => (1, 3),
            _ => (0, 0),
        };
        if opt == "-clamp" {
            clamp = toks.get(i) == Some(&"on");
        }
        let mut taken = 0;
        while taken < max_args && i < toks.len() - 1 {
            if taken >= min_args && toks[i].parse::<f64>().is_err() {
                break;
            }
            i += 1;
            taken += 1;
        }
    }
    (
        toks[i.min(toks.len())..].join(" ").replace('\\', "/"),
        clamp,
    )
}

fn srgb_to_linear(c: f64) -> f32 {
    let c = c.clamp(0.0, 1.0);
    (if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }) as f32
}

/// Refuses `Ka`/`Kd`/`Ks`/`Ke` lines with fewer than three values: tobj 4.0.5 panics on
/// them (`parse_float3` unwraps a short `Vec`; found by `fuzz/` target `obj`).
fn check_mtl_colors(bytes: &[u8], file: &Path) -> Result<()> {
    for (n, line) in String::from_utf8_lossy(bytes).lines().enumerate() {
        let mut words = line.split_whitespace();
        if let Some(key @ ("Ka" | "Kd" | "Ks" | "Ke")) = words.next()
            && words.count() < 3
        {
            return Err(Error::format(
                file,
                format!(
                    "cannot parse material library: line {}: {key} needs three numbers",
                    n + 1
                ),
            ));
        }
    }
    Ok(())
}

/// Reads an OBJ file (and its MTL libraries and `map_Kd` textures).
pub fn load(path: &Path, up: UpAxis, limits: &MeshLimits) -> Result<Mesh> {
    let obj = fsx::read_referenced(path, limits.max_buffer_bytes, path, "OBJ")?;
    let dir = folder(path);
    // MTL paths as tobj saw them → (resolved file, its folder), for the textures.
    let mtl_files: RefCell<Vec<PathBuf>> = RefCell::new(vec![]);
    let mtl_error: RefCell<Option<Error>> = RefCell::new(None);
    // tobj has more fields when another crate enables its `merging`/`reordering` features.
    #[allow(clippy::needless_update)]
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let loaded = tobj::load_obj_buf(&mut Cursor::new(&obj), &opts, |mtl: &Path| {
        let result = (|| {
            let rel = mtl.to_string_lossy().replace('\\', "/");
            let file = fsx::safe_join(dir, &rel, path)?;
            let bytes = fsx::read_referenced(&file, limits.max_buffer_bytes, path, "mtllib")?;
            check_mtl_colors(&bytes, &file)?;
            let mats = tobj::load_mtl_buf(&mut Cursor::new(bytes))
                .map_err(|e| Error::format(&file, format!("cannot parse material library: {e}")))?;
            Ok::<_, Error>((file, mats))
        })();
        match result {
            Ok((file, mats)) => {
                mtl_files.borrow_mut().push(file);
                Ok(mats)
            }
            Err(e) => {
                mtl_error.borrow_mut().get_or_insert(e);
                Err(tobj::LoadError::OpenFileFailed)
            }
        }
    });
    if let Some(e) = mtl_error.into_inner() {
        return Err(e);
    }
    let (models, materials) =
        loaded.map_err(|e| Error::format(path, format!("cannot parse OBJ: {e}")))?;
    let tobj_materials =
        materials.map_err(|e| Error::format(path, format!("material library: {e}")))?;

    // tobj merges every library into one list without saying which file a material
    // came from; textures are resolved against the first library's folder (nearly all
    // OBJ files have one), falling back to the OBJ's folder.
    let mtl_files = mtl_files.into_inner();
    let tex_dir = mtl_files.first().map_or(dir, |f| folder(f)).to_path_buf();
    let mut images: Vec<Texture> = vec![];
    let mut image_of: HashMap<PathBuf, usize> = HashMap::new();
    let mut materials = Vec::with_capacity(tobj_materials.len());
    for m in &tobj_materials {
        let d = m.diffuse.unwrap_or([1.0; 3]);
        let alpha = m.dissolve.unwrap_or(1.0).clamp(0.0, 1.0);
        let mut mat = Material {
            name: Some(m.name.clone()),
            base_color_factor: [d[0] as f32, d[1] as f32, d[2] as f32, alpha as f32],
            ..Default::default()
        };
        if let Some(map) = &m.diffuse_texture {
            let (name, clamp) = parse_map(map);
            let what = format!("material {:?}: map_Kd", m.name);
            let file = fsx::safe_join(&tex_dir, &name, path)?;
            let image = match image_of.get(&file) {
                Some(&i) => i,
                None => {
                    let bytes = fsx::read_referenced(&file, limits.max_buffer_bytes, path, &what)?;
                    let img = crate::raster::decode_image(&bytes, &file)?;
                    images.push(Texture {
                        name: Some(name.clone()),
                        image: img.to_rgba8(),
                    });
                    image_of.insert(file, images.len() - 1);
                    images.len() - 1
                }
            };
            let w = if clamp {
                Wrap::ClampToEdge
            } else {
                Wrap::Repeat
            };
            mat.base_color_texture = Some(TextureRef {
                image,
                tex_coord: 0,
                wrap_s: w,
                wrap_t: w,
            });
        }
        materials.push(mat);
    }

    let triangles: u64 = models.iter().map(|m| m.mesh.indices.len() as u64 / 3).sum();
    if triangles > limits.max_triangles {
        return Err(Error::Limit {
            path: path.to_path_buf(),
            what: "triangle count",
            value: triangles,
            limit: limits.max_triangles,
        });
    }

    let scene_pos = |p: &[f64]| to_scene([p[0], p[1], p[2]], up);
    let mut lo = [f64::INFINITY; 2];
    for m in &models {
        for p in m.mesh.positions.chunks_exact(3) {
            let s = scene_pos(p);
            lo[0] = lo[0].min(s[0]);
            lo[1] = lo[1].min(s[1]);
        }
    }
    let origin = if lo.iter().all(|v| v.is_finite()) {
        [lo[0].floor(), lo[1].floor(), 0.0]
    } else {
        [0.0; 3]
    };

    let mut primitives = Vec::with_capacity(models.len());
    for model in &models {
        let mesh = &model.mesh;
        let n = mesh.positions.len() / 3;
        let bad = |what: &str, len: usize, per: usize| {
            Error::format(
                path,
                format!(
                    "object {:?}: {len} {what} values for {n} vertices (expected {})",
                    model.name,
                    n * per
                ),
            )
        };
        let positions = mesh
            .positions
            .chunks_exact(3)
            .map(|p| {
                let s = scene_pos(p);
                [
                    (s[0] - origin[0]) as f32,
                    (s[1] - origin[1]) as f32,
                    (s[2] - origin[2]) as f32,
                ]
            })
            .collect();
        let normals = match mesh.normals.len() {
            0 => None,
            l if l == n * 3 => Some(
                mesh.normals
                    .chunks_exact(3)
                    .map(|v| {
                        // OBJ does not require unit normals, glTF (and our writer) does.
                        let s = to_scene([v[0], v[1], v[2]], up);
                        let s = glam::DVec3::from(s).normalize_or_zero();
                        [s.x as f32, s.y as f32, s.z as f32]
                    })
                    .collect(),
            ),
            l => return Err(bad("normal", l, 3)),
        };
        let uv0 = match mesh.texcoords.len() {
            0 => None,
            l if l == n * 2 => Some(
                mesh.texcoords
                    .chunks_exact(2)
                    .map(|t| [t[0] as f32, (1.0 - t[1]) as f32])
                    .collect(),
            ),
            l => return Err(bad("texture coordinate", l, 2)),
        };
        let colors = match mesh.vertex_color.len() {
            0 => None,
            l if l == n * 3 => Some(
                mesh.vertex_color
                    .chunks_exact(3)
                    .map(|c| {
                        [
                            srgb_to_linear(c[0]),
                            srgb_to_linear(c[1]),
                            srgb_to_linear(c[2]),
                            1.0,
                        ]
                    })
                    .collect(),
            ),
            l => return Err(bad("vertex color", l, 3)),
        };
        if let Some(&i) = mesh.indices.iter().find(|&&i| i as usize >= n) {
            return Err(Error::format(
                path,
                format!(
                    "object {:?}: vertex index {} out of range ({n} vertices)",
                    model.name, i
                ),
            ));
        }
        let indices = mesh
            .indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();
        primitives.push(Primitive {
            positions,
            normals,
            uv0,
            uv1: None,
            colors,
            indices,
            material: mesh.material_id,
        });
    }
    let mesh = Mesh {
        origin,
        primitives,
        materials,
        images,
        extras: None,
    };
    mesh.validate(path)?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_mtl_color_is_an_error_not_a_panic() {
        // The fuzz crash (fuzz/regressions/obj/): the OBJ names itself as its MTL, whose
        // `Ka ` line has no values.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.obj");
        std::fs::write(
            &p,
            b"mtllib m.obj\nv \x01\x00\x00.0  1 0.5\nv 0 1 0 1 0\nvt 0 1\nKa ",
        )
        .unwrap();
        let e = load(&p, UpAxis::Z, &MeshLimits::default()).unwrap_err();
        assert!(e.to_string().contains("Ka needs three numbers"), "{e}");
        std::fs::write(dir.path().join("a.mtl"), "newmtl a\nKd 1 1\n").unwrap();
        std::fs::write(&p, "mtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let e = load(&p, UpAxis::Z, &MeshLimits::default()).unwrap_err();
        assert!(e.to_string().contains("line 2: Kd"), "{e}");
    }

    #[test]
    fn map_kd_options_are_skipped() {
        assert_eq!(parse_map("tex.png"), ("tex.png".into(), false));
        assert_eq!(parse_map("my tex.png"), ("my tex.png".into(), false));
        assert_eq!(
            parse_map("textures\\a.jpg"),
            ("textures/a.jpg".into(), false)
        );
        assert_eq!(parse_map("-clamp on a.png"), ("a.png".into(), true));
        assert_eq!(
            parse_map("-o 0.5 0.5 -s 2 2 1 -bm 1 -clamp off b.png"),
            ("b.png".into(), false)
        );
        assert_eq!(parse_map("-o 0.5 c.png"), ("c.png".into(), false));
    }

    #[test]
    fn srgb_conversion_endpoints() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert_eq!(srgb_to_linear(1.0), 1.0);
        assert!((srgb_to_linear(0.5) - 0.21404).abs() < 1e-4);
    }
}
