//! `KHR_mesh_quantization`: which integer accessors a vertex attribute may use.
//!
//! The values themselves are dequantized where every accessor is read (normalized
//! integers map to `[0, 1]` or `[-1, 1]` as glTF § 3.11 says, unnormalized ones are taken
//! as they are, and the node transform the exporter wrote scales them back to metres);
//! this module only refuses the combinations neither core glTF nor the extension allows, so
//! that a file is never read with a meaning its writer did not give it.

use gltf::accessor::DataType;
use gltf::mesh::Semantic;

/// Whether `sem` may be stored as `ty` (`normalized` as declared) under core glTF or
/// `KHR_mesh_quantization`. Semantics we do not read are not checked.
pub(crate) fn allowed(sem: &Semantic, ty: DataType, normalized: bool) -> bool {
    use DataType as T;
    if ty == T::F32 {
        return true;
    }
    match sem {
        // Core: float. Quantization: (unsigned) byte and short, normalized or not.
        Semantic::Positions => matches!(ty, T::I8 | T::U8 | T::I16 | T::U16),
        // Core: float. Quantization: normalized signed byte or short.
        Semantic::Normals | Semantic::Tangents => normalized && matches!(ty, T::I8 | T::I16),
        // Core: float, normalized unsigned byte/short. Quantization: any (unsigned) byte and
        // short, normalized or not.
        Semantic::TexCoords(_) => matches!(ty, T::I8 | T::U8 | T::I16 | T::U16),
        // Core: float, normalized unsigned byte/short.
        Semantic::Colors(_) => normalized && matches!(ty, T::U8 | T::U16),
        _ => true,
    }
}

/// The refusal for a combination [`allowed`] rejects.
pub(crate) fn refusal(sem: &Semantic, ty: DataType, normalized: bool) -> String {
    format!(
        "{} stored as {}{ty:?}, which neither glTF nor KHR_mesh_quantization allows",
        sem.to_string(),
        if normalized { "normalized " } else { "" }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_table() {
        use DataType as T;
        assert!(allowed(&Semantic::Positions, T::I16, true));
        assert!(allowed(&Semantic::Positions, T::U16, false));
        assert!(!allowed(&Semantic::Positions, T::U32, false));
        assert!(allowed(&Semantic::Normals, T::I8, true));
        assert!(!allowed(&Semantic::Normals, T::I8, false));
        assert!(!allowed(&Semantic::Normals, T::U8, true));
        assert!(allowed(&Semantic::TexCoords(0), T::U16, false));
        assert!(!allowed(&Semantic::Colors(0), T::I16, true));
        assert!(allowed(&Semantic::Colors(0), T::U8, true));
    }
}
