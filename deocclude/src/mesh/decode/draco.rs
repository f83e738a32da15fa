//! `KHR_draco_mesh_compression`: a compressed primitive decoded with `draco-oxide-decoder`
//! (pure Rust, Draco bitstream 2.2, the one every current encoder writes) into the bytes its
//! accessors would hold uncompressed: each attribute per point in the accessor's component
//! type, the triangles as the indices accessor's unsigned integers.
//!
//! `draco-oxide-decoder` can return points no face uses (148 of 50 098 for the Autzen lot
//! mesh as gltf-transform's Draco wrote it, where Draco's own decoder gives the 49 950 the
//! accessors declare): when the decoded count differs from the accessors', the unused points
//! are dropped ([`Decoded::drop_unused_points`]) and the counts compared again.
//!
//! The decoder is run under `catch_unwind`: it is young, and a damaged stream must end in
//! an error naming the file, never in a crash.

use draco_oxide_core::attribute::ComponentDataType as C;
use gltf::accessor::DataType;

/// The extension's name.
pub const NAME: &str = "KHR_draco_mesh_compression";

/// A decoded Draco mesh.
pub(crate) struct Decoded {
    mesh: draco_oxide_core::mesh::Mesh,
    /// After [`Decoded::drop_unused_points`]: the decoded points kept, in their order.
    kept: Option<Vec<usize>>,
    /// After [`Decoded::drop_unused_points`]: each decoded point's new index (`u32::MAX`
    /// for a dropped one).
    remap: Vec<u32>,
}

/// Decodes a Draco stream; the message says why a stream is refused.
pub(crate) fn decode(bytes: &[u8]) -> Result<Decoded, String> {
    let r = std::panic::catch_unwind(|| draco_oxide_decoder::decode_mesh(bytes))
        .map_err(|_| "damaged Draco data (the decoder failed)".to_string())?;
    let mesh = r.map_err(|e| format!("damaged Draco data: {e}"))?;
    Ok(Decoded {
        mesh,
        kept: None,
        remap: vec![],
    })
}

fn data_type(c: C) -> Option<DataType> {
    Some(match c {
        C::I8 => DataType::I8,
        C::U8 => DataType::U8,
        C::I16 => DataType::I16,
        C::U16 => DataType::U16,
        C::U32 => DataType::U32,
        C::F32 => DataType::F32,
        _ => return None,
    })
}

impl Decoded {
    /// How many points (glTF vertices) the mesh has: the length of its attributes.
    pub fn points(&self) -> usize {
        match &self.kept {
            Some(k) => k.len(),
            None => self.decoded_points(),
        }
    }

    fn decoded_points(&self) -> usize {
        self.mesh.attributes.first().map_or(0, |a| a.len())
    }

    /// Keeps only the points some face uses, in decoded order, and renumbers the faces. A
    /// face naming a point that does not exist is left for [`Decoded::indices`] to refuse.
    pub fn drop_unused_points(&mut self) {
        let n = self.decoded_points();
        let mut used = vec![false; n];
        for f in &self.mesh.faces {
            for &p in f {
                if let Some(u) = used.get_mut(usize::from(p)) {
                    *u = true;
                }
            }
        }
        let kept: Vec<usize> = (0..n).filter(|&i| used[i]).collect();
        self.remap = vec![u32::MAX; n];
        for (new, &old) in kept.iter().enumerate() {
            self.remap[old] = new as u32;
        }
        self.kept = Some(kept);
    }

    /// The attribute with Draco unique id `uid` as `(component type, components, bytes per
    /// point)`, or why not.
    pub fn attribute(&self, uid: u64) -> Result<(DataType, usize, Vec<u8>), String> {
        let a = self
            .mesh
            .attributes
            .iter()
            .find(|a| a.get_id().as_usize() as u64 == uid)
            .ok_or_else(|| format!("the Draco stream has no attribute {uid}"))?;
        let ty = data_type(a.get_component_type()).ok_or_else(|| {
            format!(
                "Draco attribute {uid} has component type {:?}, which glTF has not",
                a.get_component_type()
            )
        })?;
        let elem = a.get_num_components() * ty.size();
        let values = a.get_data_as_bytes();
        let n = a.len();
        if n != self.decoded_points() {
            return Err(format!(
                "Draco attribute {uid} has {n} points, the mesh {}",
                self.decoded_points()
            ));
        }
        let value = |v: usize| {
            values
                .get(v * elem..(v + 1) * elem)
                .ok_or_else(|| format!("Draco attribute {uid}: value {v} out of range"))
        };
        let map = a.point_map_as_slice();
        let value_of = |p: usize| match map {
            Some(m) => value(usize::from(m[p])),
            None => value(p),
        };
        let mut out = Vec::with_capacity(self.points() * elem);
        match (&self.kept, map) {
            (Some(kept), _) => {
                for &p in kept {
                    out.extend_from_slice(value_of(p)?);
                }
            }
            (None, Some(m)) => {
                for &v in m {
                    out.extend_from_slice(value(usize::from(v))?);
                }
            }
            (None, None) => out.extend_from_slice(values.get(..n * elem).ok_or_else(|| {
                format!("Draco attribute {uid} has fewer values than its {n} points")
            })?),
        }
        Ok((ty, a.get_num_components(), out))
    }

    /// The triangles as little-endian indices of `ty` (an unsigned integer type), checked
    /// to fit it and to name existing points.
    pub fn indices(&self, ty: DataType) -> Result<(usize, Vec<u8>), String> {
        let n = self.points();
        let size = ty.size();
        let max = match ty {
            DataType::U8 => u8::MAX as usize,
            DataType::U16 => u16::MAX as usize,
            DataType::U32 => u32::MAX as usize,
            t => return Err(format!("indices of component type {t:?}")),
        };
        let mut out = Vec::with_capacity(self.mesh.faces.len() * 3 * size);
        for f in &self.mesh.faces {
            for &p in f {
                let i = match &self.kept {
                    Some(_) => self
                        .remap
                        .get(usize::from(p))
                        .map_or(usize::from(p), |&r| r as usize),
                    None => usize::from(p),
                };
                if i >= n || i > max {
                    return Err(format!(
                        "Draco face refers to point {i} ({n} points, {ty:?} indices)"
                    ));
                }
                out.extend_from_slice(&(i as u32).to_le_bytes()[..size]);
            }
        }
        Ok((self.mesh.faces.len() * 3, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damaged_streams_are_errors() {
        for bytes in [
            &b""[..],
            b"DRACO",
            b"DRACO\x02\x02\x01\x01\x00\x00",
            &[0xff; 64],
        ] {
            assert!(decode(bytes).is_err());
        }
    }
}
