//! `EXT_mesh_gpu_instancing`: a node's mesh drawn once per instance, each with its own
//! translation, rotation and scale (applied before the node's own transform). The reader
//! expands the instances into world geometry, so every stage sees every instance.

use glam::{DMat4, DQuat, DVec3};

/// The extension's name.
pub const NAME: &str = "EXT_mesh_gpu_instancing";

/// The instance transforms (node-local) from the extension's `TRANSLATION`, `ROTATION`
/// (xyzw, normalized on the way) and `SCALE` attributes; a missing attribute is the
/// identity. All present attributes must have the same count.
pub(crate) fn transforms(
    translation: Option<Vec<[f32; 3]>>,
    rotation: Option<Vec<[f32; 4]>>,
    scale: Option<Vec<[f32; 3]>>,
) -> Result<Vec<DMat4>, String> {
    let counts: Vec<usize> = [
        translation.as_ref().map(Vec::len),
        rotation.as_ref().map(Vec::len),
        scale.as_ref().map(Vec::len),
    ]
    .into_iter()
    .flatten()
    .collect();
    let Some(&n) = counts.first() else {
        return Err(format!("{NAME} without TRANSLATION, ROTATION or SCALE"));
    };
    if counts.iter().any(|&c| c != n) {
        return Err(format!("{NAME} attributes of different counts {counts:?}"));
    }
    let d3 = |v: [f32; 3]| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
    Ok((0..n)
        .map(|i| {
            let t = translation.as_ref().map_or(DVec3::ZERO, |v| d3(v[i]));
            let s = scale.as_ref().map_or(DVec3::ONE, |v| d3(v[i]));
            let q = rotation.as_ref().map_or(DQuat::IDENTITY, |v| {
                let [x, y, z, w] = v[i].map(f64::from);
                let q = DQuat::from_xyzw(x, y, z, w);
                if q.length_squared() > 0.0 {
                    q.normalize()
                } else {
                    DQuat::IDENTITY
                }
            });
            DMat4::from_scale_rotation_translation(s, q, t)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composes_trs_and_checks_counts() {
        let m = transforms(
            Some(vec![[1.0, 2.0, 3.0], [0.0; 3]]),
            None,
            Some(vec![[2.0; 3], [1.0; 3]]),
        )
        .unwrap();
        assert_eq!(m.len(), 2);
        let p = m[0].transform_point3(DVec3::ONE);
        assert_eq!(p, DVec3::new(3.0, 4.0, 5.0));
        assert!(transforms(Some(vec![[0.0; 3]]), None, Some(vec![])).is_err());
        assert!(transforms(None, None, None).is_err());
    }
}
