//! The parts of the glTF reader that turn compressed and extended input into what the
//! plain reader reads: meshopt-compressed bufferViews and Draco-compressed primitives
//! decoded up front into in-memory buffers, and `EXT_mesh_gpu_instancing` transforms read
//! from their accessors (the codecs themselves are in [`crate::mesh::decode`]).

use super::{Buf, Reader};
use crate::error::Result;
use crate::mesh::decode::{draco, instancing, meshopt};
use glam::DMat4;
use gltf::Semantic;
use gltf::accessor::Dimensions;
use std::borrow::Cow;

impl Reader<'_> {
    /// Decodes every meshopt-compressed bufferView ([`meshopt`]).
    pub(super) fn decode_meshopt(&mut self) -> Result<()> {
        let views = self.raw.get("bufferViews").and_then(|v| v.as_array());
        let mut scratch = Vec::new();
        for (vi, v) in views.into_iter().flatten().enumerate() {
            let bad = |m: String| self.err(format!("bufferView {vi}: {m}"));
            let Some(c) = meshopt::compressed(v).map_err(bad)? else {
                continue;
            };
            let buf = self.buffers.get(c.buffer).ok_or_else(|| {
                bad(format!(
                    "meshopt data in buffer {}, which does not exist",
                    c.buffer
                ))
            })?;
            if c.offset.checked_add(c.length).is_none_or(|e| e > buf.len()) {
                return Err(bad(format!(
                    "meshopt data (bytes {}..+{}) lies outside buffer {} ({} bytes)",
                    c.offset,
                    c.length,
                    c.buffer,
                    buf.len()
                )));
            }
            let data = buf.read(c.offset, c.length, &mut scratch)?;
            let out = meshopt::decode(&c, data, self.limits.max_buffer_bytes).map_err(bad)?;
            let declared = v.get("byteLength").and_then(|l| l.as_u64()).unwrap_or(0);
            if (out.len() as u64) < declared {
                return Err(bad(format!(
                    "meshopt data decodes to {} bytes, the view has {declared}",
                    out.len()
                )));
            }
            self.views.insert(vi, Buf::Mem(Cow::Owned(out)));
        }
        Ok(())
    }

    /// Decodes every Draco-compressed primitive ([`draco`]) into its accessors' bytes.
    pub(super) fn decode_draco(&mut self) -> Result<()> {
        let doc = self.doc;
        let mut scratch = Vec::new();
        for mesh in doc.meshes() {
            for prim in mesh.primitives() {
                let raw = self.raw.pointer(&format!(
                    "/meshes/{}/primitives/{}",
                    mesh.index(),
                    prim.index()
                ));
                let Some(ext) =
                    raw.and_then(|p| p.pointer(&format!("/extensions/{}", draco::NAME)))
                else {
                    continue;
                };
                let what = format!(
                    "mesh {} primitive {} ({})",
                    mesh.index(),
                    prim.index(),
                    draco::NAME
                );
                let bad = |m: String| self.err(format!("{what}: {m}"));
                let vi = ext
                    .get("bufferView")
                    .and_then(|v| v.as_u64())
                    .ok_or_else(|| bad("no bufferView".into()))?;
                let view = doc
                    .views()
                    .nth(vi as usize)
                    .ok_or_else(|| bad(format!("bufferView {vi} does not exist")))?;
                let (buf, range) = self.view_range(&view)?;
                let bytes = buf.read(range.start, range.len(), &mut scratch)?;
                let mut d = draco::decode(bytes).map_err(bad)?;
                if let Some((_, pos)) = prim.attributes().find(|(s, _)| *s == Semantic::Positions)
                    && pos.count() != d.points()
                {
                    d.drop_unused_points();
                }
                let mut out = Vec::new();
                let attrs = ext.get("attributes").and_then(|a| a.as_object());
                for (name, uid) in attrs.into_iter().flatten() {
                    let Some(acc) = prim.attributes().find(|(s, _)| s.to_string() == *name) else {
                        continue; // an attribute the primitive does not list is not read
                    };
                    let acc = acc.1;
                    let uid = uid
                        .as_u64()
                        .ok_or_else(|| bad(format!("attribute {name}: bad id {uid}")))?;
                    let (ty, comps, data) = d.attribute(uid).map_err(bad)?;
                    if acc.count() != d.points()
                        || ty != acc.data_type()
                        || comps != acc.dimensions().multiplicity()
                    {
                        return Err(bad(format!(
                            "{name} decodes to {} × {comps} {ty:?}, accessor {} says {} × {} {:?}",
                            d.points(),
                            acc.index(),
                            acc.count(),
                            acc.dimensions().multiplicity(),
                            acc.data_type()
                        )));
                    }
                    out.push((acc.index(), data));
                }
                if let Some(acc) = prim.indices() {
                    let (count, data) = d.indices(acc.data_type()).map_err(bad)?;
                    if count != acc.count() {
                        return Err(bad(format!(
                            "{count} indices decoded, accessor {} says {}",
                            acc.index(),
                            acc.count()
                        )));
                    }
                    out.push((acc.index(), data));
                }
                for (ai, data) in out {
                    self.decoded.insert(ai, Buf::Mem(Cow::Owned(data)));
                }
            }
        }
        Ok(())
    }

    /// The instance transforms of node `ni`'s `EXT_mesh_gpu_instancing` object `ext`.
    pub(super) fn instances(&self, ni: usize, ext: &serde_json::Value) -> Result<Vec<DMat4>> {
        let what = format!("node {ni} ({})", instancing::NAME);
        let attr = |k: &str| {
            ext.pointer(&format!("/attributes/{k}"))
                .and_then(|v| v.as_u64())
        };
        let acc = |k: &str| -> Result<Option<gltf::Accessor<'_>>> {
            match attr(k) {
                None => Ok(None),
                Some(a) => self
                    .doc
                    .accessors()
                    .nth(a as usize)
                    .map(Some)
                    .ok_or_else(|| self.err(format!("{what}: {k} accessor {a} does not exist"))),
            }
        };
        let t = acc("TRANSLATION")?
            .map(|a| self.floats::<3>(&a, "TRANSLATION", Dimensions::Vec3))
            .transpose()?;
        let r = acc("ROTATION")?
            .map(|a| self.floats::<4>(&a, "ROTATION", Dimensions::Vec4))
            .transpose()?;
        let s = acc("SCALE")?
            .map(|a| self.floats::<3>(&a, "SCALE", Dimensions::Vec3))
            .transpose()?;
        instancing::transforms(t, r, s).map_err(|m| self.err(format!("{what}: {m}")))
    }
}
