//! Writing the inpainted heights into the mesh: elevation replacement, distance merge
//! among the changed points, and the topology guard that keeps the surface closed where
//! it was closed and every triangle facing the way it faced in the BEV.
//!
//! Everything works on *points* (vertices welded by exact position, see
//! [`crate::topology`]): a point inside the merged mask gets the inpainted height at its
//! XY; changed points closer than the merge distance are clustered ([`crate::merge`]) and
//! each cluster collapses onto one representative, the member nearest the cluster's
//! centroid. Its position is kept as is (not averaged), so it still lies exactly on the
//! inpainted surface. A collapse is simulated on the triangles around the cluster first
//! and refused when it would open a hole (boundary edge count changes), make an edge
//! non-manifold or flip a triangle's BEV orientation; a refused cluster is then collapsed
//! member by member, skipping the members that cause the trouble.
//!
//! Vertices keep their own attributes when their points merge (only their position
//! changes): two vertices of different texture charts that land on one point stay two
//! vertices, so every surviving triangle keeps its original `TEXCOORD_0` corners. Nothing
//! outside the mask is touched: its vertices keep position and attributes bit for bit and
//! its triangles are never removed.

use crate::inputs::Sampler;
use crate::merge;
use crate::topology::{Incidence, Welded, bev_area2, edge, edge_counts, is_degenerate};
use deocclude::mesh::Mesh;
use deocclude::{Error, Result};
use rayon::prelude::*;
use serde::Serialize;

/// Below this (twice the BEV area, m²) a triangle has no reliable facing: a vertical wall.
const AREA_EPS: f64 = 1e-9;

#[derive(Debug, Clone, Copy)]
pub struct GeometryParams {
    /// Changed points closer than this (metres, 3D) merge.
    pub merge_distance: f64,
    /// A merge is refused when the merged surface misses the inpainted height of a merged
    /// point by more than this (metres): keeps kinks such as a quay edge in place.
    pub merge_tolerance: f64,
}

impl Default for GeometryParams {
    fn default() -> Self {
        GeometryParams {
            merge_distance: 0.4,
            merge_tolerance: 0.05,
        }
    }
}

/// Figures of the geometry step.
#[derive(Debug, Clone, Default, Serialize)]
pub struct GeometryStats {
    pub vertices: usize,
    /// Distinct positions.
    pub points: usize,
    pub points_in_mask: usize,
    /// In the mask but without inpainted height there (kept as they were).
    pub points_without_height: usize,
    /// In the mask's colour-only part (shadows): recoloured, never moved.
    pub points_colour_only: usize,
    /// Points whose elevation was replaced (and so may merge).
    pub points_changed: usize,
    /// In a region (scene manifest `core`): points in the geometry mask left as they were
    /// because their merge component does not reach the core.
    pub points_outside_core: usize,
    /// Changed points whose elevation actually differs.
    pub points_moved: usize,
    pub vertices_changed: usize,
    pub merge_pairs: usize,
    pub merge_clusters: usize,
    /// Points that disappeared into another point.
    pub points_merged: usize,
    /// Merges refused by the topology guard, by reason.
    pub refused_hole: usize,
    pub refused_non_manifold: usize,
    pub refused_flip: usize,
    /// Refused because the merged surface would miss a merged point's height.
    pub refused_shape: usize,
    pub triangles: usize,
    pub triangles_removed_degenerate: usize,
    pub triangles_removed_duplicate: usize,
    pub boundary_edges_before: usize,
    pub boundary_edges_after: usize,
    pub non_manifold_edges_before: usize,
    pub non_manifold_edges_after: usize,
    /// Surviving triangles whose BEV facing differs from the input's (the guard keeps it 0).
    pub flipped_triangles: usize,
}

/// The mesh after the geometry step, still in the input's primitive and vertex layout.
#[derive(Debug, Clone)]
pub struct GeometryOutput {
    /// New position of every vertex of every primitive (unchanged ones bit for bit).
    pub positions: Vec<Vec<[f32; 3]>>,
    /// Recomputed normals of changed vertices where the primitive has normals.
    pub normals: Vec<Option<Vec<[f32; 3]>>>,
    /// Per primitive and triangle: kept?
    pub alive: Vec<Vec<bool>>,
    /// Per primitive and vertex: its point got the inpainted height.
    pub changed: Vec<Vec<bool>>,
    /// Per primitive and vertex: its point lies inside the mask.
    pub in_mask: Vec<Vec<bool>>,
    /// Per primitive and vertex: its final point (welded id after merging).
    pub point: Vec<Vec<u32>>,
    pub stats: GeometryStats,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Refusal {
    Hole,
    NonManifold,
    Flip,
    Shape,
}

/// The effect of one simulated collapse.
struct Plan {
    die_degenerate: Vec<u32>,
    die_duplicate: Vec<u32>,
    remap: Vec<(u32, [u32; 3])>,
    edge_delta: Vec<((u32, u32), i32)>,
}

struct State<'a> {
    orig: &'a [[f32; 3]],
    pos: &'a [[f32; 3]],
    tris0: &'a [[u32; 3]],
    cur: Vec<[u32; 3]>,
    alive: Vec<bool>,
    counts: crate::fxhash::FxHashMap<(u32, u32), u32>,
    rep: Vec<u32>,
    /// Scratch: `mover[p] == stamp` marks the points moving in the current plan.
    mover: Vec<u32>,
    stamp: u32,
}

impl State<'_> {
    /// Simulates collapsing `movers` onto `r`; `also` are points merged into `r` before,
    /// whose heights the merged surface must keep too.
    fn plan(
        &mut self,
        movers: &[u32],
        also: &[u32],
        r: u32,
        tri_set: &[u32],
        tolerance: f64,
    ) -> Result<Plan, Refusal> {
        self.stamp += 1;
        for &m in movers {
            self.mover[m as usize] = self.stamp;
        }
        let (mover, stamp) = (&self.mover, self.stamp);
        let map = |p: u32| if mover[p as usize] == stamp { r } else { p };
        let sorted = |mut t: [u32; 3]| {
            t.sort_unstable();
            t
        };
        let mut plan = Plan {
            die_degenerate: vec![],
            die_duplicate: vec![],
            remap: vec![],
            edge_delta: vec![],
        };
        // Triangles this collapse leaves alone, and those it remaps.
        let mut seen: Vec<[u32; 3]> = vec![];
        let mut fan: Vec<[u32; 3]> = vec![];
        let mut moved: Vec<(u32, [u32; 3])> = vec![];
        for &t in tri_set {
            if !self.alive[t as usize] {
                continue;
            }
            let old = self.cur[t as usize];
            let new = old.map(map);
            if new == old {
                seen.push(sorted(old));
                fan.push(old);
            } else {
                moved.push((t, new));
            }
        }
        for (t, new) in moved {
            let old = self.cur[t as usize];
            for k in 0..3 {
                plan.edge_delta.push((edge(old[k], old[(k + 1) % 3]), -1));
            }
            if is_degenerate(&new) {
                plan.die_degenerate.push(t);
                continue;
            }
            let s = sorted(new);
            if seen.contains(&s) {
                plan.die_duplicate.push(t);
                continue;
            }
            let o = self.tris0[t as usize];
            let a0 = bev_area2(
                self.orig[o[0] as usize],
                self.orig[o[1] as usize],
                self.orig[o[2] as usize],
            );
            let a1 = bev_area2(
                self.pos[new[0] as usize],
                self.pos[new[1] as usize],
                self.pos[new[2] as usize],
            );
            if a0.abs() > AREA_EPS && a1.abs() > AREA_EPS && (a0 > 0.0) != (a1 > 0.0) {
                return Err(Refusal::Flip);
            }
            seen.push(s);
            fan.push(new);
            for k in 0..3 {
                plan.edge_delta.push((edge(new[k], new[(k + 1) % 3]), 1));
            }
            plan.remap.push((t, new));
        }
        // The merged surface must still pass (within the tolerance) through the inpainted
        // height at every point that disappears into `r`.
        for &m in movers.iter().chain(also) {
            let p = self.pos[m as usize];
            if let Some(z) = height_on(&fan, self.pos, p[0] as f64, p[1] as f64)
                && (z - p[2] as f64).abs() > tolerance
            {
                return Err(Refusal::Shape);
            }
        }
        plan.edge_delta.sort_unstable();
        let mut merged: Vec<((u32, u32), i32)> = vec![];
        for (e, d) in plan.edge_delta.drain(..) {
            match merged.last_mut() {
                Some((le, ld)) if *le == e => *ld += d,
                _ => merged.push((e, d)),
            }
        }
        merged.retain(|&(_, d)| d != 0);
        let (mut b0, mut b1) = (0usize, 0usize);
        for &(e, d) in &merged {
            let before = self.counts.get(&e).copied().unwrap_or(0) as i64;
            let after = before + d as i64;
            b0 += (before == 1) as usize;
            b1 += (after == 1) as usize;
            if after > 2 && after > before {
                return Err(Refusal::NonManifold);
            }
        }
        if b0 != b1 {
            return Err(Refusal::Hole);
        }
        plan.edge_delta = merged;
        Ok(plan)
    }

    fn apply(&mut self, plan: Plan, movers: &[u32], r: u32, stats: &mut GeometryStats) {
        for t in plan.die_degenerate {
            self.alive[t as usize] = false;
            stats.triangles_removed_degenerate += 1;
        }
        for t in plan.die_duplicate {
            self.alive[t as usize] = false;
            stats.triangles_removed_duplicate += 1;
        }
        for (t, new) in plan.remap {
            self.cur[t as usize] = new;
        }
        for (e, d) in plan.edge_delta {
            let c = self.counts.entry(e).or_insert(0);
            *c = (*c as i64 + d as i64) as u32;
            if *c == 0 {
                self.counts.remove(&e);
            }
        }
        for &m in movers {
            self.rep[m as usize] = r;
        }
        stats.points_merged += movers.len();
    }
}

/// Height at `(x, y)` of the first triangle of `fan` whose BEV projection contains it
/// (boundary included), by barycentric interpolation.
fn height_on(fan: &[[u32; 3]], pos: &[[f32; 3]], x: f64, y: f64) -> Option<f64> {
    for t in fan {
        let [a, b, c] = t.map(|p| pos[p as usize].map(|v| v as f64));
        let d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if d.abs() <= AREA_EPS {
            continue;
        }
        let l1 = ((x - a[0]) * (c[1] - a[1]) - (y - a[1]) * (c[0] - a[0])) / d;
        let l2 = ((b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])) / d;
        let l0 = 1.0 - l1 - l2;
        let e = -1e-9;
        if l0 >= e && l1 >= e && l2 >= e {
            return Some(l0 * a[2] + l1 * b[2] + l2 * c[2]);
        }
    }
    None
}

fn dist2(a: [f32; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k]).powi(2)).sum()
}

/// Runs elevation replacement, merge and cleanup on `mesh` (scene frame of the mesh).
pub fn process(mesh: &Mesh, s: &Sampler<'_>, params: &GeometryParams) -> Result<GeometryOutput> {
    let w = Welded::new(mesh);
    let np = w.points.len();
    let mut stats = GeometryStats {
        vertices: mesh.vertex_count(),
        points: np,
        triangles: mesh.triangle_count(),
        ..Default::default()
    };

    // 1. Elevation replacement.
    // A point in the colour-only part of the mask (a cast shadow) keeps its position:
    // neither elevation replacement nor the merge (which only clusters changed points)
    // touches it.
    let looked: Vec<(bool, bool, Option<f32>)> = w
        .points
        .par_iter()
        .map(|p| {
            let (x, y) = (p[0] as f64, p[1] as f64);
            if !s.in_mask(x, y) {
                (false, false, None)
            } else if !s.in_geometry(x, y) {
                (true, true, None)
            } else {
                (true, false, s.height(x, y).filter(|h| h.is_finite()))
            }
        })
        .collect();
    let mut pos = w.points.clone();
    let mut changed_pt = vec![false; np];
    let mut in_mask_pt = vec![false; np];
    for (p, &(m, colour_only, h)) in looked.iter().enumerate() {
        in_mask_pt[p] = m;
        if m {
            stats.points_in_mask += 1;
        }
        if colour_only {
            stats.points_colour_only += 1;
            continue;
        }
        match h {
            Some(h) => {
                changed_pt[p] = true;
                stats.points_changed += 1;
                if h.to_bits() != pos[p][2].to_bits() {
                    stats.points_moved += 1;
                }
                pos[p][2] = h;
            }
            None if m => stats.points_without_height += 1,
            None => {}
        }
    }
    drop(looked);
    let tris0 = w.triangles(mesh);

    // 1b. A region's core (`docs/scale.md`): only the merge components of changed points
    // that reach a triangle the core owns keep their new heights. A component is what one
    // merge can chain through, so a kept one is the whole run's there; one that does not
    // reach the core belongs to another region (or lies in this one's halo, where the
    // rasters are not the whole run's). A collapse moves a point by at most two merge
    // distances (to a member of a cluster of that radius), so a triangle the core owns in
    // the output owned it within that margin in the input.
    if s.core.is_some() {
        let grow = 2.0 * params.merge_distance;
        let mut seed = vec![false; np];
        for tri in &tris0 {
            if s.owns(tri.map(|p| w.points[p as usize]), grow) {
                for &p in tri {
                    seed[p as usize] = true;
                }
            }
        }
        let active: Vec<u32> = (0..np as u32).filter(|&p| changed_pt[p as usize]).collect();
        let keep = merge::reaching(&pos, &active, params.merge_distance, |p| seed[p as usize])
            .map_err(|e| Error::invalid(e.to_string()))?;
        for (&p, k) in active.iter().zip(keep) {
            let p = p as usize;
            if !k {
                changed_pt[p] = false;
                stats.points_changed -= 1;
                if pos[p][2].to_bits() != w.points[p][2].to_bits() {
                    stats.points_moved -= 1;
                }
                pos[p][2] = w.points[p][2];
                stats.points_outside_core += 1;
            }
        }
    }

    // 2. Clusters among the changed points.
    let active: Vec<u32> = (0..np as u32).filter(|&p| changed_pt[p as usize]).collect();
    let clusters = merge::cluster(&pos, &active, params.merge_distance)
        .map_err(|e| Error::invalid(e.to_string()))?;
    stats.merge_pairs = clusters.pairs;
    stats.merge_clusters = clusters.clusters.len();

    // 3. Collapse with the topology guard.
    let inc = Incidence::new(np, &tris0);
    let counts = edge_counts(&tris0);
    stats.boundary_edges_before = counts.values().filter(|&&c| c == 1).count();
    stats.non_manifold_edges_before = counts.values().filter(|&&c| c > 2).count();
    let mut st = State {
        orig: &w.points,
        pos: &pos,
        tris0: &tris0,
        cur: tris0.clone(),
        alive: vec![true; tris0.len()],
        counts,
        rep: (0..np as u32).collect(),
        mover: vec![0; np],
        stamp: 0,
    };
    // Degenerate input triangles at changed points go: they carry no surface.
    for (t, tri) in tris0.iter().enumerate() {
        if is_degenerate(tri) && tri.iter().any(|&p| changed_pt[p as usize]) {
            st.alive[t] = false;
            stats.triangles_removed_degenerate += 1;
        }
    }
    let refuse = |r: Refusal, stats: &mut GeometryStats| match r {
        Refusal::Hole => stats.refused_hole += 1,
        Refusal::NonManifold => stats.refused_non_manifold += 1,
        Refusal::Flip => stats.refused_flip += 1,
        Refusal::Shape => stats.refused_shape += 1,
    };
    for cl in &clusters.clusters {
        let n = cl.len() as f64;
        let mut c = [0.0f64; 3];
        for &m in cl {
            for k in 0..3 {
                c[k] += pos[m as usize][k] as f64 / n;
            }
        }
        let mut cands = cl.clone();
        cands.sort_by(|&a, &b| {
            dist2(pos[a as usize], c)
                .total_cmp(&dist2(pos[b as usize], c))
                .then(a.cmp(&b))
        });
        let mut tri_set: Vec<u32> = cl.iter().flat_map(|&m| inc.of(m).iter().copied()).collect();
        tri_set.sort_unstable();
        tri_set.dedup();
        let mut done = false;
        let mut first_refusal = None;
        for &r in cands.iter().take(3) {
            let movers: Vec<u32> = cl.iter().copied().filter(|&m| m != r).collect();
            match st.plan(&movers, &[], r, &tri_set, params.merge_tolerance) {
                Ok(plan) => {
                    st.apply(plan, &movers, r, &mut stats);
                    done = true;
                    break;
                }
                Err(e) => {
                    first_refusal.get_or_insert(e);
                }
            }
        }
        if done {
            continue;
        }
        if let Some(e) = first_refusal {
            refuse(e, &mut stats);
        }
        // Member by member onto the best representative, nearest first.
        let r = cands[0];
        let rp = pos[r as usize];
        let mut rest: Vec<u32> = cands[1..].to_vec();
        rest.sort_by(|&a, &b| {
            let da = dist2(pos[a as usize], rp.map(|v| v as f64));
            let db = dist2(pos[b as usize], rp.map(|v| v as f64));
            da.total_cmp(&db).then(a.cmp(&b))
        });
        let mut merged_into_r: Vec<u32> = vec![];
        for m in rest {
            match st.plan(&[m], &merged_into_r, r, &tri_set, params.merge_tolerance) {
                Ok(plan) => {
                    st.apply(plan, &[m], r, &mut stats);
                    merged_into_r.push(m);
                }
                Err(e) => refuse(e, &mut stats),
            }
        }
    }
    stats.boundary_edges_after = st.counts.values().filter(|&&c| c == 1).count();
    stats.non_manifold_edges_after = st.counts.values().filter(|&&c| c > 2).count();
    // What only the collapse needed goes before the per-vertex output is built.
    drop(clusters);
    drop(inc);

    // 4. Final positions, normals, per-primitive layout.
    let State {
        rep,
        alive: alive_all,
        cur,
        counts,
        mover,
        ..
    } = st;
    drop((counts, mover));
    let fpos: Vec<[f32; 3]> = (0..np).map(|p| pos[rep[p] as usize]).collect();
    drop(pos);
    for (t, tri) in cur.iter().enumerate() {
        if !alive_all[t] {
            continue;
        }
        let o = tris0[t];
        let a0 = bev_area2(
            w.points[o[0] as usize],
            w.points[o[1] as usize],
            w.points[o[2] as usize],
        );
        let a1 = bev_area2(
            fpos[tri[0] as usize],
            fpos[tri[1] as usize],
            fpos[tri[2] as usize],
        );
        if a0.abs() > AREA_EPS && a1.abs() > AREA_EPS && (a0 > 0.0) != (a1 > 0.0) {
            stats.flipped_triangles += 1;
        }
    }
    drop(tris0);
    let any_normals = mesh.primitives.iter().any(|p| p.normals.is_some());
    let pnormal: Vec<[f32; 3]> = if any_normals {
        let mut acc = vec![[0.0f64; 3]; np];
        for (t, tri) in cur.iter().enumerate() {
            if !alive_all[t] || !tri.iter().any(|&p| changed_pt[p as usize]) {
                continue;
            }
            let [a, b, c] = tri.map(|p| fpos[p as usize].map(|v| v as f64));
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            for &p in tri {
                for k in 0..3 {
                    acc[p as usize][k] += n[k];
                }
            }
        }
        acc.iter()
            .map(|n| {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if l > 0.0 {
                    [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
                } else {
                    [f32::NAN; 3]
                }
            })
            .collect()
    } else {
        vec![]
    };

    let mut out = GeometryOutput {
        positions: vec![],
        normals: vec![],
        alive: vec![],
        changed: vec![],
        in_mask: vec![],
        point: vec![],
        stats,
    };
    let mut t0 = 0usize;
    for (pi, prim) in mesh.primitives.iter().enumerate() {
        let map = &w.point_of[pi];
        let changed: Vec<bool> = map.iter().map(|&p| changed_pt[p as usize]).collect();
        out.stats.vertices_changed += changed.iter().filter(|&&c| c).count();
        out.positions.push(
            prim.positions
                .iter()
                .zip(map)
                .map(|(&v, &p)| {
                    if changed_pt[p as usize] {
                        fpos[p as usize]
                    } else {
                        v
                    }
                })
                .collect(),
        );
        out.normals.push(prim.normals.as_ref().map(|ns| {
            ns.iter()
                .zip(map)
                .map(|(&n, &p)| {
                    let q = rep[p as usize] as usize;
                    if changed_pt[p as usize] && !pnormal[q][0].is_nan() {
                        pnormal[q]
                    } else {
                        n
                    }
                })
                .collect()
        }));
        out.in_mask
            .push(map.iter().map(|&p| in_mask_pt[p as usize]).collect());
        out.point
            .push(map.iter().map(|&p| rep[p as usize]).collect());
        out.changed.push(changed);
        let nt = prim.indices.len();
        out.alive.push(alive_all[t0..t0 + nt].to_vec());
        t0 += nt;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topology::edge_stats;
    use deocclude::grid::{Bounds, Grid};
    use deocclude::mesh::Primitive;
    use deocclude::raster::HeightMap;
    use image::{GrayImage, Luma, RgbImage};

    /// One 128² patch at 0.1 m over [0, 12.8]²; mask = `inside`, inpainted height = `h`.
    fn rasters(
        inside: impl Fn(f64, f64) -> bool,
        h: impl Fn(f64, f64) -> f32,
    ) -> (Grid, Vec<GrayImage>, Vec<HeightMap>, Vec<RgbImage>) {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 12.8,
            max_y: 12.8,
        };
        let g = Grid::covering(&b, 0.1, 128, 0.5).unwrap();
        let mut m = GrayImage::new(128, 128);
        let mut hm = HeightMap::new(128, 128, 0.0);
        for r in 0..128 {
            for c in 0..128 {
                let (x, y) = g.pixel_center(c as f64, r as f64);
                if inside(x, y) {
                    m.put_pixel(c, r, Luma([255]));
                }
                hm.set(c, r, h(x, y));
            }
        }
        (g, vec![m], vec![hm], vec![RgbImage::new(128, 128)])
    }

    /// A 2.5D grid mesh of `n`² cells of `cell` m with height `z(x, y)`.
    fn grid_mesh(n: usize, cell: f32, z: impl Fn(f32, f32) -> f32) -> Mesh {
        let mut p = Primitive::default();
        let mut uv = vec![];
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (0.4 + i as f32 * cell, 0.4 + j as f32 * cell);
                p.positions.push([x, y, z(x, y)]);
                uv.push([i as f32 / n as f32, 1.0 - j as f32 / n as f32]);
            }
        }
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                p.indices.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                p.indices.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        p.uv0 = Some(uv);
        Mesh {
            primitives: vec![p],
            ..Default::default()
        }
    }

    fn bump(x: f32, y: f32) -> f32 {
        let inb = (4.0..7.0).contains(&x) && (5.0..8.0).contains(&y);
        0.02 * x + if inb { 2.5 } else { 0.0 }
    }

    #[test]
    fn flattens_merges_and_keeps_the_rest_bit_for_bit() {
        let plane = |x: f64, _y: f64| (0.02 * x) as f32;
        let inside = |x: f64, y: f64| (3.5..7.5).contains(&x) && (4.5..8.5).contains(&y);
        let (grid, masks, heights, colors) = rasters(inside, plane);
        let r = crate::Rasters::from_patches(&grid, &masks, heights, colors).unwrap();
        let s = r.sampler([0.0, 0.0]);
        let mesh = grid_mesh(48, 0.25, bump);
        let g = process(&mesh, &s, &GeometryParams::default()).unwrap();
        let st = &g.stats;
        assert!(st.points_moved > 100 && st.points_merged > 50, "{st:?}");
        assert!(st.triangles_removed_degenerate > 100, "{st:?}");
        assert_eq!(st.boundary_edges_before, st.boundary_edges_after);
        assert_eq!(st.flipped_triangles, 0);
        let p0 = &mesh.primitives[0];
        for (v, &c) in g.changed[0].iter().enumerate() {
            let [x, y, z] = g.positions[0][v];
            if c {
                // On the inpainted plane (bilinear of a plane is exact up to f32).
                assert!((z - 0.02 * x).abs() < 1e-4, "vertex {v} at {x},{y},{z}");
            } else {
                assert_eq!(
                    g.positions[0][v].map(f32::to_bits),
                    p0.positions[v].map(f32::to_bits)
                );
                assert!(!inside(x as f64, y as f64) || g.in_mask[0][v]);
            }
        }
        // Triangles outside the mask all survive.
        for (t, tri) in p0.indices.iter().enumerate() {
            if !tri.iter().any(|&v| g.changed[0][v as usize]) {
                assert!(g.alive[0][t]);
            }
        }
        // Rebuild and check the boundary on the welded result.
        let mut out = mesh.clone();
        out.primitives[0].positions = g.positions[0].clone();
        let alive = &g.alive[0];
        out.primitives[0].indices = p0
            .indices
            .iter()
            .enumerate()
            .filter(|(t, _)| alive[*t])
            .map(|(_, t)| *t)
            .collect();
        assert_eq!(edge_stats(&out), edge_stats(&mesh));
    }

    /// Largest difference between the output surface and `truth` at the input vertices'
    /// XY (where the output has a surface there).
    fn surface_error(mesh: &Mesh, g: &GeometryOutput, truth: impl Fn(f64, f64) -> f64) -> f64 {
        let pos = &g.positions[0];
        let fan: Vec<[u32; 3]> = mesh.primitives[0]
            .indices
            .iter()
            .enumerate()
            .filter(|(t, _)| g.alive[0][*t])
            .map(|(_, t)| *t)
            .collect();
        let mut worst = 0.0f64;
        for v in &mesh.primitives[0].positions {
            let (x, y) = (v[0] as f64, v[1] as f64);
            if let Some(z) = height_on(&fan, pos, x, y) {
                worst = worst.max((z - truth(x, y)).abs());
            }
        }
        worst
    }

    #[test]
    fn a_kink_is_not_merged_away() {
        // Flat, then a 1.2:1 ramp from y = 6 (a quay edge seen by a DSM): merging across
        // the kink would cut it.
        let truth = |_x: f64, y: f64| if y > 6.0 { 1.2 * (y - 6.0) } else { 0.0 };
        let (grid, masks, heights, colors) = rasters(|_, _| true, |x, y| truth(x, y) as f32);
        let r = crate::Rasters::from_patches(&grid, &masks, heights, colors).unwrap();
        let s = r.sampler([0.0, 0.0]);
        let mesh = grid_mesh(40, 0.25, |_, _| 1.0);
        let tight = process(&mesh, &s, &GeometryParams::default()).unwrap();
        assert!(tight.stats.refused_shape > 0, "{:?}", tight.stats);
        let loose = process(
            &mesh,
            &s,
            &GeometryParams {
                merge_tolerance: f64::INFINITY,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(loose.stats.points_merged > tight.stats.points_merged);
        let (et, el) = (
            surface_error(&mesh, &tight, truth),
            surface_error(&mesh, &loose, truth),
        );
        // Bilinear sampling at the kink costs up to slope·gsd/4 = 0.03 m on its own.
        assert!(et <= 0.05 + 0.031, "tight {et}");
        assert!(el > et + 0.02, "tight {et} loose {el}");
        eprintln!("kink: surface error {et:.4} m with the guard, {el:.4} m without");
    }

    #[test]
    fn a_closed_box_stays_closed_when_flattened() {
        // A closed 2 × 2 × 2 m box made of 0.25 m quads, fully masked, inpainted flat.
        let mut p = Primitive::default();
        let n = 8;
        let mut idx = std::collections::HashMap::new();
        let mut vid = |p: &mut Primitive, v: [i32; 3]| -> u32 {
            *idx.entry(v).or_insert_with(|| {
                p.positions.push([
                    5.0 + v[0] as f32 * 0.25,
                    5.0 + v[1] as f32 * 0.25,
                    1.0 + v[2] as f32 * 0.25,
                ]);
                p.positions.len() as u32 - 1
            })
        };
        // Faces as (origin, u, v) with u × v pointing outwards.
        let faces: [([i32; 3], [i32; 3], [i32; 3]); 6] = [
            ([0, 0, n], [1, 0, 0], [0, 1, 0]),
            ([0, 0, 0], [0, 1, 0], [1, 0, 0]),
            ([0, 0, 0], [1, 0, 0], [0, 0, 1]),
            ([0, n, 0], [0, 0, 1], [1, 0, 0]),
            ([0, 0, 0], [0, 0, 1], [0, 1, 0]),
            ([n, 0, 0], [0, 1, 0], [0, 0, 1]),
        ];
        for (o, u, v) in faces {
            for a in 0..n {
                for b in 0..n {
                    let at =
                        |i: i32, j: i32| [0, 1, 2].map(|k| o[k] + u[k] * (a + i) + v[k] * (b + j));
                    let q = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)].map(|c| vid(&mut p, c));
                    p.indices.push([q[0], q[1], q[2]]);
                    p.indices.push([q[0], q[2], q[3]]);
                }
            }
        }
        let mesh = Mesh {
            primitives: vec![p],
            ..Default::default()
        };
        assert_eq!(edge_stats(&mesh).boundary, 0);
        let (grid, masks, heights, colors) = rasters(|_, _| true, |_, _| 0.5);
        let r = crate::Rasters::from_patches(&grid, &masks, heights, colors).unwrap();
        let s = r.sampler([0.0, 0.0]);
        let g = process(&mesh, &s, &GeometryParams::default()).unwrap();
        assert_eq!(g.stats.boundary_edges_after, 0, "{:?}", g.stats);
        assert_eq!(g.stats.non_manifold_edges_after, 0, "{:?}", g.stats);
        assert_eq!(g.stats.flipped_triangles, 0);
        assert!(g.stats.points_merged > 0);
        let mut out = mesh.clone();
        out.primitives[0].positions = g.positions[0].clone();
        let alive = &g.alive[0];
        out.primitives[0].indices = mesh.primitives[0]
            .indices
            .iter()
            .enumerate()
            .filter(|(t, _)| alive[*t])
            .map(|(_, t)| *t)
            .collect();
        assert_eq!(edge_stats(&out).boundary, 0);
    }
}
