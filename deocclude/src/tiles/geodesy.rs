//! Earth and bounding-volume geometry of a tileset: WGS84 geodetic ↔ ECEF, east-north-up
//! frames (the scene frame of a georeferenced tileset), and the box arithmetic the writer
//! grows bounding volumes with.

use super::*;

// WGS84.
const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);

/// ECEF (EPSG:4978) of a WGS84 latitude, longitude (radians) and ellipsoidal height (m).
pub fn geodetic_to_ecef(lat: f64, lon: f64, h: f64) -> DVec3 {
    let (sl, cl) = lat.sin_cos();
    let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    DVec3::new(
        (n + h) * cl * lon.cos(),
        (n + h) * cl * lon.sin(),
        (n * (1.0 - WGS84_E2) + h) * sl,
    )
}

/// WGS84 latitude, longitude (radians) and ellipsoidal height of an ECEF point.
pub fn ecef_to_geodetic(p: DVec3) -> (f64, f64, f64) {
    let lon = p.y.atan2(p.x);
    let r = (p.x * p.x + p.y * p.y).sqrt();
    let b = WGS84_A * (1.0 - WGS84_F);
    if r < 1e-6 {
        let lat = if p.z >= 0.0 { 1.0 } else { -1.0 } * std::f64::consts::FRAC_PI_2;
        return (lat, lon, p.z.abs() - b);
    }
    let mut lat = p.z.atan2(r * (1.0 - WGS84_E2));
    let mut h = 0.0;
    for _ in 0..8 {
        let sl = lat.sin();
        let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
        h = r / lat.cos() - n;
        lat = p.z.atan2(r * (1.0 - WGS84_E2 * n / (n + h)));
    }
    (lat, lon, h)
}

/// The east-north-up frame at an ECEF point: columns east, north, up, the point.
pub fn enu_frame(origin: DVec3) -> DMat4 {
    let (lat, lon, _) = ecef_to_geodetic(origin);
    let (sa, ca) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    DMat4::from_cols(
        DVec4::new(-so, co, 0.0, 0.0),
        DVec4::new(-sa * co, -sa * so, ca, 0.0),
        DVec4::new(ca * co, ca * so, sa, 0.0),
        origin.extend(1.0),
    )
}

pub(super) fn is_identity(m: &DMat4) -> bool {
    *m == DMat4::IDENTITY
}

/// Is `m` a rigid ENU frame (the rotation of `enu_frame` at its translation)?
pub(super) fn is_enu(m: &DMat4) -> bool {
    let t = m.w_axis.truncate();
    if t.length() < 1e5 || m.row(3) != DVec4::new(0.0, 0.0, 0.0, 1.0) {
        return false;
    }
    let e = enu_frame(t);
    (0..3).all(|k| (m.col(k) - e.col(k)).abs().max_element() < 1e-7)
}

/// The centre of a volume in the root tile frame (regions: on the ellipsoid).
pub(super) fn volume_centre_ecef(v: &Volume, ecef_from_root: &DMat4) -> DVec3 {
    match v {
        Volume::Box(b) => ecef_from_root.transform_point3(DVec3::new(b[0], b[1], b[2])),
        Volume::Sphere(s) => ecef_from_root.transform_point3(DVec3::new(s[0], s[1], s[2])),
        Volume::Region(r) => geodetic_to_ecef((r[1] + r[3]) / 2.0, (r[0] + r[2]) / 2.0, 0.0),
    }
}

pub(super) fn box_corners(b: &[f64; 12]) -> Vec<DVec3> {
    let c = DVec3::new(b[0], b[1], b[2]);
    let u = DVec3::new(b[3], b[4], b[5]);
    let v = DVec3::new(b[6], b[7], b[8]);
    let w = DVec3::new(b[9], b[10], b[11]);
    let mut out = Vec::with_capacity(8);
    for su in [-1.0, 1.0] {
        for sv in [-1.0, 1.0] {
            for sw in [-1.0, 1.0] {
                out.push(c + u * su + v * sv + w * sw);
            }
        }
    }
    out
}

/// Grows box `b` (centre, half-axes) along its own axes to enclose `pts`, with 1 mm of
/// slack where it grows; true if it grew.
pub fn grow_box(b: &mut [f64; 12], pts: &[DVec3]) -> bool {
    let c = DVec3::new(b[0], b[1], b[2]);
    let u = DMat3::from_cols(
        DVec3::new(b[3], b[4], b[5]),
        DVec3::new(b[6], b[7], b[8]),
        DVec3::new(b[9], b[10], b[11]),
    );
    let lens = DVec3::new(u.x_axis.length(), u.y_axis.length(), u.z_axis.length());
    if u.determinant().abs() <= 1e-12 * lens.x.max(1e-3) * lens.y.max(1e-3) * lens.z.max(1e-3) {
        // A flat or degenerate box: replace it by an axis-aligned one around both.
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in box_corners(b).iter().chain(pts) {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let inside = pts
            .iter()
            .all(|p| box_corners(b).iter().any(|q| (*q - *p).length() < 1e-9));
        if inside {
            return false;
        }
        let (lo, hi) = (lo - 1e-3, hi + 1e-3);
        let m = (lo + hi) / 2.0;
        let h = (hi - lo) / 2.0;
        *b = [m.x, m.y, m.z, h.x, 0.0, 0.0, 0.0, h.y, 0.0, 0.0, 0.0, h.z];
        return true;
    }
    let inv = u.inverse();
    let mut lo = DVec3::splat(-1.0);
    let mut hi = DVec3::splat(1.0);
    for p in pts {
        let s = inv * (*p - c);
        lo = lo.min(s);
        hi = hi.max(s);
    }
    // Points on the surface (a child box equal to its parent's) count as inside.
    let tol = DVec3::new(1e-6 / lens.x, 1e-6 / lens.y, 1e-6 / lens.z);
    if lo.cmpge(DVec3::splat(-1.0) - tol).all() && hi.cmple(DVec3::splat(1.0) + tol).all() {
        return false;
    }
    // 1 mm of slack along each axis that grew.
    let slack = DVec3::new(1e-3 / lens.x, 1e-3 / lens.y, 1e-3 / lens.z);
    for k in 0..3 {
        if lo[k] < -1.0 - tol[k] {
            lo[k] -= slack[k];
        } else {
            lo[k] = -1.0;
        }
        if hi[k] > 1.0 + tol[k] {
            hi[k] += slack[k];
        } else {
            hi[k] = 1.0;
        }
    }
    let mid = (lo + hi) / 2.0;
    let half = (hi - lo) / 2.0;
    let nc = c + u * mid;
    let (a, bb, cc) = (u.x_axis * half.x, u.y_axis * half.y, u.z_axis * half.z);
    *b = [
        nc.x, nc.y, nc.z, a.x, a.y, a.z, bb.x, bb.y, bb.z, cc.x, cc.y, cc.z,
    ];
    true
}
