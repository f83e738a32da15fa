//! The blend-mask description `remesh` writes into a mesh's root extras, as one typed
//! schema: `remesh` writes it, its tileset writer renumbers it per tile, and
//! `texture-bake` reads it to fold the atlas back into one UV set (docs/artefacts.md,
//! "Blend mask").
//!
//! Every index is into the same mesh's arrays. `source_materials[k]` belongs to
//! `atlas_primitives[k]` (`None`: the primitive had no material).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Root-extras key of the description.
pub const KEY: &str = "deocclude_blend_mask";

/// What a reader (a person or a custom shader) needs to know, written with the data.
pub const DESCRIPTION: &str = "Inpainted orthophoto atlas and blend mask written by deocclude \
    remesh. Primitives listed in atlas_primitives show the atlas through TEXCOORD_1 and keep \
    the original TEXCOORD_0; blend (255 = inpainted, 0 = original) is laid out like the atlas, \
    so a custom shader can mix the original texture (TEXCOORD_0) and the atlas (TEXCOORD_1) \
    by the blend value.";

/// One atlas page: its colour image and its blend image, of the same size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Page {
    #[serde(default)]
    pub atlas_image: Option<usize>,
    #[serde(default)]
    pub blend_image: Option<usize>,
    #[serde(default)]
    pub width: u32,
    #[serde(default)]
    pub height: u32,
}

/// The description under [`KEY`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlendMask {
    #[serde(default)]
    pub description: String,
    /// The UV set the atlas is sampled through.
    #[serde(default = "one")]
    pub texcoord: u32,
    #[serde(default)]
    pub pages: Vec<Page>,
    /// Materials that show an atlas page.
    #[serde(default)]
    pub atlas_materials: Vec<usize>,
    /// Primitives moved into the atlas (their triangles touch the mask).
    #[serde(default)]
    pub atlas_primitives: Vec<usize>,
    /// Each atlas primitive's original material.
    #[serde(default)]
    pub source_materials: Vec<Option<usize>>,
}

fn one() -> u32 {
    1
}

impl Default for BlendMask {
    fn default() -> Self {
        BlendMask {
            description: DESCRIPTION.into(),
            texcoord: 1,
            pages: vec![],
            atlas_materials: vec![],
            atlas_primitives: vec![],
            source_materials: vec![],
        }
    }
}

impl BlendMask {
    /// The description in a mesh's root `extras`, if there is one; an entry that does not
    /// follow the schema is an error naming the key.
    pub fn from_extras(extras: Option<&Value>) -> Result<Option<Self>> {
        match extras.and_then(|e| e.get(KEY)) {
            None => Ok(None),
            Some(v) => serde_json::from_value(v.clone())
                .map(Some)
                .map_err(|e| Error::invalid(format!("root extras {KEY}: {e}"))),
        }
    }

    /// The original material of atlas primitive `pi`, when recorded.
    pub fn source_material(&self, pi: usize) -> Option<usize> {
        let k = self.atlas_primitives.iter().position(|&p| p == pi)?;
        self.source_materials.get(k).copied().flatten()
    }

    /// Writes the description into `extras` (other root entries are kept; a root that is
    /// not an object is kept under `original`).
    pub fn insert_into(&self, extras: &mut Option<Value>) {
        let mut root = match extras.take() {
            Some(Value::Object(m)) => m,
            Some(other) => {
                let mut m = serde_json::Map::new();
                m.insert("original".into(), other);
                m
            }
            None => serde_json::Map::new(),
        };
        root.insert(
            KEY.into(),
            serde_json::to_value(self).expect("a blend mask serialises"),
        );
        *extras = Some(Value::Object(root));
    }

    /// Removes the description from `extras` (and `extras` itself once it is empty).
    pub fn remove_from(extras: &mut Option<Value>) {
        if let Some(Value::Object(root)) = extras {
            root.remove(KEY);
            if root.is_empty() {
                *extras = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_extras_and_keeps_other_entries() {
        let b = BlendMask {
            pages: vec![Page {
                atlas_image: Some(1),
                blend_image: Some(2),
                width: 64,
                height: 32,
            }],
            atlas_materials: vec![3],
            atlas_primitives: vec![4, 5],
            source_materials: vec![Some(0), None],
            ..Default::default()
        };
        let mut extras = Some(serde_json::json!({"keep": 1}));
        b.insert_into(&mut extras);
        assert_eq!(
            BlendMask::from_extras(extras.as_ref()).unwrap(),
            Some(b.clone())
        );
        assert_eq!(extras.as_ref().unwrap()["keep"], 1);
        assert_eq!(b.source_material(4), Some(0));
        assert_eq!(b.source_material(5), None);
        BlendMask::remove_from(&mut extras);
        assert_eq!(extras, Some(serde_json::json!({"keep": 1})));
        let mut only = None;
        b.insert_into(&mut only);
        BlendMask::remove_from(&mut only);
        assert_eq!(only, None);
    }

    #[test]
    fn a_partial_entry_reads_with_defaults_and_a_wrong_one_is_named() {
        let e = serde_json::json!({KEY: {"atlas_primitives": [2], "source_materials": [1]}});
        let b = BlendMask::from_extras(Some(&e)).unwrap().unwrap();
        assert_eq!((b.texcoord, b.source_material(2)), (1, Some(1)));
        let bad = serde_json::json!({KEY: {"atlas_primitives": "two"}});
        let err = BlendMask::from_extras(Some(&bad)).unwrap_err().to_string();
        assert!(err.contains(KEY), "{err}");
        assert_eq!(BlendMask::from_extras(None).unwrap(), None);
    }
}
