//! 2-D convex polygon helpers for footprints and shadows (scene frame, metres).
//!
//! Every footprint of the port scene is convex (cars and containers are rectangles, the
//! hull is a pentagon), which keeps containment, intersection and shadow sweeps exact and
//! cheap.

/// A point `[x, y]`.
pub type P2 = [f64; 2];

#[inline]
fn cross(o: P2, a: P2, b: P2) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Rectangle of `length` along the heading `yaw` (radians, counter-clockwise from +x)
/// and `width` across it, centred at `c`; counter-clockwise corners.
pub fn rect(c: P2, length: f64, width: f64, yaw: f64) -> Vec<P2> {
    let (s, co) = yaw.sin_cos();
    let (hl, hw) = (0.5 * length, 0.5 * width);
    [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
        .iter()
        .map(|&(u, v)| [c[0] + u * co - v * s, c[1] + u * s + v * co])
        .collect()
}

/// Whether `p` lies inside or on the border of the counter-clockwise convex polygon.
#[inline]
pub fn contains(poly: &[P2], p: P2) -> bool {
    let n = poly.len();
    (0..n).all(|i| cross(poly[i], poly[(i + 1) % n], p) >= 0.0)
}

/// Axis-aligned bounding box `[min_x, min_y, max_x, max_y]`.
pub fn bbox(poly: &[P2]) -> [f64; 4] {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in poly {
        b[0] = b[0].min(p[0]);
        b[1] = b[1].min(p[1]);
        b[2] = b[2].max(p[0]);
        b[3] = b[3].max(p[1]);
    }
    b
}

/// Whether the segment `a → b` meets the convex polygon (Cyrus–Beck clipping).
pub fn segment_hits(poly: &[P2], a: P2, b: P2) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = [b[0] - a[0], b[1] - a[1]];
    let n = poly.len();
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        // Inward normal of a counter-clockwise edge.
        let nrm = [-(q[1] - p[1]), q[0] - p[0]];
        let num = nrm[0] * (a[0] - p[0]) + nrm[1] * (a[1] - p[1]);
        let den = nrm[0] * d[0] + nrm[1] * d[1];
        if den == 0.0 {
            if num < 0.0 {
                return false;
            }
        } else {
            let t = -num / den;
            if den > 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

/// Convex hull (counter-clockwise, no collinear points) by the monotone chain.
pub fn convex_hull(points: &[P2]) -> Vec<P2> {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let mut hull: Vec<P2> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &P2>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// The region swept by the polygon moving along `d`: its Minkowski sum with the segment
/// `[0, d]` (what a prism's shadow covers on a plane).
pub fn sweep(poly: &[P2], d: P2) -> Vec<P2> {
    let mut pts = poly.to_vec();
    pts.extend(poly.iter().map(|p| [p[0] + d[0], p[1] + d[1]]));
    convex_hull(&pts)
}

/// Whether two convex polygons overlap with positive area (separating axis test).
pub fn overlaps(a: &[P2], b: &[P2]) -> bool {
    for (poly, other) in [(a, b), (b, a)] {
        let n = poly.len();
        for i in 0..n {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            // Outward normal of a counter-clockwise edge.
            let nrm = [q[1] - p[1], -(q[0] - p[0])];
            let proj = |s: &P2| nrm[0] * (s[0] - p[0]) + nrm[1] * (s[1] - p[1]);
            if other.iter().all(|s| proj(s) >= 0.0) {
                return false;
            }
        }
    }
    true
}

/// Signed distance from `p` to the border of the counter-clockwise convex polygon
/// (positive inside; outside it is a lower bound of the true distance).
pub fn inner_distance(poly: &[P2], p: P2) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            cross(a, b, p) / len
        })
        .fold(f64::INFINITY, f64::min)
}

/// Polygon area (positive for counter-clockwise).
pub fn area(poly: &[P2]) -> f64 {
    let n = poly.len();
    0.5 * (0..n)
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            p[0] * q[1] - q[0] * p[1]
        })
        .sum::<f64>()
}

/// Area centroid of a polygon.
pub fn centroid(poly: &[P2]) -> P2 {
    let n = poly.len();
    let (mut cx, mut cy, mut a2) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        let w = p[0] * q[1] - q[0] * p[1];
        cx += (p[0] + q[0]) * w;
        cy += (p[1] + q[1]) * w;
        a2 += w;
    }
    [cx / (3.0 * a2), cy / (3.0 * a2)]
}

/// The polygon grown by `d` metres (each vertex pushed out along its edges' normals; exact
/// for rectangles, conservative enough for spacing checks on the other convex shapes).
pub fn grow(poly: &[P2], d: f64) -> Vec<P2> {
    let c = centroid(poly);
    let b = bbox(poly);
    let r = 0.5 * (b[2] - b[0]).max(b[3] - b[1]);
    let k = (r + d * std::f64::consts::SQRT_2) / r.max(1e-9);
    poly.iter()
        .map(|p| [c[0] + (p[0] - c[0]) * k, c[1] + (p[1] - c[1]) * k])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_contains_and_hits() {
        let r = rect([1.0, 2.0], 4.0, 2.0, 0.3);
        assert!((area(&r) - 8.0).abs() < 1e-12);
        assert!(contains(&r, [1.0, 2.0]));
        assert!(!contains(&r, [4.0, 2.0]));
        let c = centroid(&r);
        assert!((c[0] - 1.0).abs() < 1e-12 && (c[1] - 2.0).abs() < 1e-12);
        assert!(segment_hits(&r, [-5.0, 2.0], [5.0, 2.0]));
        assert!(!segment_hits(&r, [-5.0, 9.0], [5.0, 9.0]));
        assert!(!segment_hits(&r, [-5.0, 2.0], [-4.0, 2.0]));
        let s = sweep(&r, [3.0, 0.0]);
        assert!(area(&s) > 8.0 + 3.0 * 2.0 - 1e-9);
        assert!(contains(&s, [5.5, 2.0]));
        assert!(overlaps(&r, &s));
        assert!(!overlaps(&r, &rect([10.0, 2.0], 4.0, 2.0, 0.0)));
    }
}
