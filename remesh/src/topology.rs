//! Mesh topology as seen by position: vertices that share a position bit for bit are one
//! *point* (a photogrammetry mesh duplicates vertices along every texture-chart seam, so
//! index topology would count each seam as a hole). Boundary edges, incidence and the
//! BEV orientation of triangles are all computed on points.

use crate::fxhash::{FxHashMap, map_with_capacity};
use deocclude::mesh::Mesh;

/// Position bits with −0.0 folded into +0.0, so equal positions weld.
#[inline]
pub fn pos_key(p: [f32; 3]) -> [u32; 3] {
    [
        (p[0] + 0.0).to_bits(),
        (p[1] + 0.0).to_bits(),
        (p[2] + 0.0).to_bits(),
    ]
}

/// Vertices welded into points by exact position.
#[derive(Debug, Clone)]
pub struct Welded {
    /// Position of every point.
    pub points: Vec<[f32; 3]>,
    /// For every primitive, the point of each of its vertices.
    pub point_of: Vec<Vec<u32>>,
}

impl Welded {
    pub fn new(mesh: &Mesh) -> Self {
        let mut index: FxHashMap<[u32; 3], u32> = map_with_capacity(mesh.vertex_count());
        let mut points = Vec::with_capacity(mesh.vertex_count());
        let point_of = mesh
            .primitives
            .iter()
            .map(|p| {
                p.positions
                    .iter()
                    .map(|&v| {
                        *index.entry(pos_key(v)).or_insert_with(|| {
                            points.push(v);
                            points.len() as u32 - 1
                        })
                    })
                    .collect()
            })
            .collect();
        Welded { points, point_of }
    }

    /// Triangles of the whole mesh as point triples, primitive after primitive.
    pub fn triangles(&self, mesh: &Mesh) -> Vec<[u32; 3]> {
        let mut out = Vec::with_capacity(mesh.triangle_count());
        for (pi, p) in mesh.primitives.iter().enumerate() {
            let map = &self.point_of[pi];
            out.extend(
                p.indices
                    .iter()
                    .map(|t| [map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]]),
            );
        }
        out
    }
}

/// Undirected edge key.
#[inline]
pub fn edge(a: u32, b: u32) -> (u32, u32) {
    if a < b { (a, b) } else { (b, a) }
}

/// How many triangles use each undirected edge (degenerate triangles are left out).
pub fn edge_counts(tris: &[[u32; 3]]) -> FxHashMap<(u32, u32), u32> {
    let mut m: FxHashMap<(u32, u32), u32> = map_with_capacity(tris.len() * 3 / 2 + 16);
    for t in tris {
        if is_degenerate(t) {
            continue;
        }
        for k in 0..3 {
            *m.entry(edge(t[k], t[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    m
}

#[inline]
pub fn is_degenerate(t: &[u32; 3]) -> bool {
    t[0] == t[1] || t[1] == t[2] || t[0] == t[2]
}

/// Edge statistics of a mesh, welded by position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EdgeStats {
    /// Edges used by exactly one triangle: the rims of holes and of the surface.
    pub boundary: usize,
    /// Edges used by three or more triangles.
    pub non_manifold: usize,
}

pub fn edge_stats(mesh: &Mesh) -> EdgeStats {
    let w = Welded::new(mesh);
    let counts = edge_counts(&w.triangles(mesh));
    EdgeStats {
        boundary: counts.values().filter(|&&c| c == 1).count(),
        non_manifold: counts.values().filter(|&&c| c > 2).count(),
    }
}

/// Twice the signed area of a triangle projected onto the BEV (XY) plane: positive when
/// it faces up (counter-clockwise seen from above), i.e. the sign of its normal's Z.
#[inline]
pub fn bev_area2(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> f64 {
    let (ax, ay) = (a[0] as f64, a[1] as f64);
    (b[0] as f64 - ax) * (c[1] as f64 - ay) - (b[1] as f64 - ay) * (c[0] as f64 - ax)
}

/// Point → triangles incidence in CSR form.
#[derive(Debug, Clone)]
pub struct Incidence {
    start: Vec<u32>,
    tris: Vec<u32>,
}

impl Incidence {
    pub fn new(npoints: usize, tris: &[[u32; 3]]) -> Self {
        let mut start = vec![0u32; npoints + 1];
        for t in tris {
            for &p in t {
                start[p as usize + 1] += 1;
            }
        }
        for i in 0..npoints {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut out = vec![0u32; tris.len() * 3];
        for (ti, t) in tris.iter().enumerate() {
            for &p in t {
                out[fill[p as usize] as usize] = ti as u32;
                fill[p as usize] += 1;
            }
        }
        Incidence { start, tris: out }
    }
    /// Triangles that use point `p` (a triangle using it twice is listed twice).
    pub fn of(&self, p: u32) -> &[u32] {
        &self.tris[self.start[p as usize] as usize..self.start[p as usize + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::mesh::Primitive;

    #[test]
    fn seams_are_not_holes() {
        // A closed tetrahedron split into two primitives with duplicated vertices.
        let v = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        let a = Primitive {
            positions: vec![v[0], v[2], v[1], v[3]],
            indices: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        };
        let b = Primitive {
            positions: vec![v[0], v[3], v[2], v[1], [-0.0, 0.0, 1.0]],
            indices: vec![[4, 2, 0], [1, 3, 2]],
            ..Default::default()
        };
        let mesh = Mesh {
            primitives: vec![a, b],
            ..Default::default()
        };
        assert_eq!(
            edge_stats(&mesh),
            EdgeStats {
                boundary: 0,
                non_manifold: 0
            }
        );
        let mut open = mesh.clone();
        open.primitives[1].indices.pop();
        assert_eq!(edge_stats(&open).boundary, 3);
        assert!(bev_area2(v[0], v[1], v[2]) > 0.0 && bev_area2(v[0], v[2], v[1]) < 0.0);
    }
}
