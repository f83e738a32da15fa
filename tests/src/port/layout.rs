//! Where things go: quay, road, parking, yard, and the occluders placed on them.
//!
//! Sizes follow real ports: cars 4.2-4.9 × 1.72-1.9 × 1.4-1.65 m in 2.5 m bays, ISO
//! containers 6.06 (20 ft) or 12.19 m (40 ft) × 2.44 × 2.6 m stacked one or two high,
//! a vessel berthed 1.5 m off the quay edge. With the hard cases of issue 16
//! ([`super::Preset::hard_cases`]) the vessel lies flush against the quay wall, its hull
//! overhanging the quay edge by [`OVERHANG`] so the edge is hidden under it; a boat is
//! moored along a timber pier (its hull over the pier's edge too); box trucks (8.5 × 2.5 ×
//! 3.8 m) stand backed onto a loading dock in front of a warehouse; the yard's aisles carry
//! lane lines under the containers' shadows and the apron two crane rails. Every decision
//! draws from its own forked random stream, so the scene depends only on the seed, the
//! extent and the preset.

use super::geom::{self, P2, rect};
use super::{
    BayRow, Ground, Kind, Layout, Occluder, Part, PortParams, Role, Structure, StructureKind,
};
use crate::noise::Rng;

const CAR_COLORS: &[([u8; 3], f64)] = &[
    ([236, 236, 232], 0.24),
    ([186, 189, 193], 0.16),
    ([112, 114, 118], 0.14),
    ([28, 29, 33], 0.16),
    ([160, 28, 30], 0.08),
    ([34, 60, 132], 0.08),
    ([24, 34, 70], 0.05),
    ([44, 84, 58], 0.04),
    ([204, 188, 150], 0.05),
];

const CONTAINER_COLORS: &[[u8; 3]] = &[
    [48, 92, 146],
    [168, 50, 40],
    [206, 112, 38],
    [52, 112, 72],
    [132, 132, 130],
    [214, 214, 208],
    [112, 42, 40],
    [204, 172, 48],
    [30, 120, 140],
];

const DECK_COLORS: &[[u8; 3]] = &[[112, 56, 46], [70, 96, 74], [96, 98, 102]];

/// How far a flush-berthed hull reaches over the quay edge (the flare of its side), m.
pub const OVERHANG: f64 = 0.6;
/// How far a boat's hull reaches over the pier's edge, m.
const BOAT_OVERHANG: f64 = 0.35;
/// How far a truck's rear reaches over the loading dock, m.
const DOCK_OVERHANG: f64 = 0.4;

struct Placer {
    occ: Vec<Occluder>,
    extent: [f64; 2],
    /// Areas where nothing may be placed (structures): `[min_x, min_y, max_x, max_y]`.
    keepout: Vec<[f64; 4]>,
}

impl Placer {
    /// Whether `poly` stays inside the scene and `clearance` away from everything placed.
    fn free(&self, poly: &[P2], clearance: f64) -> bool {
        let b = geom::bbox(poly);
        if b[0] < 0.5 || b[1] < 0.5 || b[2] > self.extent[0] - 0.5 || b[3] > self.extent[1] - 0.5 {
            return false;
        }
        let g = geom::grow(poly, clearance);
        let gb = geom::bbox(&g);
        if self
            .keepout
            .iter()
            .any(|k| gb[0] < k[2] && k[0] < gb[2] && gb[1] < k[3] && k[1] < gb[3])
        {
            return false;
        }
        !self.occ.iter().any(|o| {
            let ob = geom::bbox(&o.footprint);
            gb[0] < ob[2]
                && ob[0] < gb[2]
                && gb[1] < ob[3]
                && ob[1] < gb[3]
                && geom::overlaps(&g, &o.footprint)
        })
    }

    fn push(&mut self, mut o: Occluder) {
        o.id = self.occ.len() as u32 + 1;
        self.occ.push(o);
    }
}

fn pick_weighted(rng: &mut Rng, items: &[([u8; 3], f64)]) -> [u8; 3] {
    let total: f64 = items.iter().map(|i| i.1).sum();
    let mut r = rng.unit() * total;
    for (c, w) in items {
        if r < *w {
            return *c;
        }
        r -= w;
    }
    items[items.len() - 1].0
}

fn offset(c: P2, yaw: f64, u: f64) -> P2 {
    [c[0] + u * yaw.cos(), c[1] + u * yaw.sin()]
}

fn car(ground: &Ground, c: P2, yaw: f64, rng: &mut Rng) -> Occluder {
    let length = rng.range(4.2, 4.9);
    let width = rng.range(1.72, 1.9);
    let height = rng.range(1.4, 1.65);
    let color = pick_weighted(rng, CAR_COLORS);
    let base = ground.height(c[0], c[1]);
    let footprint = rect(c, length, width, yaw);
    let cabin = rect(
        offset(c, yaw, -0.06 * length),
        0.5 * length,
        0.9 * width,
        yaw,
    );
    Occluder {
        id: 0,
        kind: Kind::Car,
        footprint: footprint.clone(),
        base_z: base,
        height,
        top_z: base + height,
        center: c,
        yaw_deg: yaw.to_degrees(),
        length,
        width,
        color,
        stack: 0,
        parts: vec![
            Part {
                role: Role::CarBody,
                polygon: footprint,
                top_z: base + 0.62 * height,
            },
            Part {
                role: Role::CarCabin,
                polygon: cabin,
                top_z: base + height,
            },
        ],
    }
}

fn container(ground: &Ground, c: P2, length: f64, yaw: f64, stack: u32, rng: &mut Rng) -> Occluder {
    let width = 2.44;
    let height = 2.6 * stack as f64;
    let base = ground.height(c[0], c[1]);
    let footprint = rect(c, length, width, yaw);
    Occluder {
        id: 0,
        kind: Kind::Container,
        footprint: footprint.clone(),
        base_z: base,
        height,
        top_z: base + height,
        center: c,
        yaw_deg: yaw.to_degrees(),
        length,
        width,
        color: *rng.pick(CONTAINER_COLORS),
        stack,
        parts: vec![Part {
            role: Role::Container,
            polygon: footprint,
            top_z: base + height,
        }],
    }
}

fn vessel(
    ground: &Ground,
    cx: f64,
    yc: f64,
    length: f64,
    beam: f64,
    bow_east: bool,
    rng: &mut Rng,
) -> Occluder {
    let s = if bow_east { 1.0 } else { -1.0 };
    let stern = cx - s * 0.5 * length;
    let bow = cx + s * 0.5 * length;
    let shoulder = bow - s * 0.14 * length;
    let mut hull = vec![
        [stern, yc - 0.5 * beam],
        [shoulder, yc - 0.5 * beam],
        [bow, yc],
        [shoulder, yc + 0.5 * beam],
        [stern, yc + 0.5 * beam],
    ];
    if geom::area(&hull) < 0.0 {
        hull.reverse();
    }
    let base = ground.water_z;
    let deck = base + (0.12 * length).clamp(4.0, 9.0);
    let sup_h = (0.2 * length).clamp(6.0, 14.0);
    // Along-ship position measured from the stern towards the bow.
    let at = |u: f64| stern + s * u;
    let mut parts = vec![Part {
        role: Role::Deck,
        polygon: hull.clone(),
        top_z: deck,
    }];
    let hatch_len = (0.09 * length).clamp(3.0, 12.0);
    let (h0, h1) = (0.22 * length, 0.82 * length);
    let n = ((h1 - h0) / (hatch_len + 1.2)).floor().max(1.0) as usize;
    let pitch = (h1 - h0) / n as f64;
    for k in 0..n {
        let u = h0 + (k as f64 + 0.5) * pitch;
        parts.push(Part {
            role: Role::Hatch,
            polygon: rect([at(u), yc], hatch_len, 0.7 * beam, 0.0),
            top_z: deck + 0.9,
        });
    }
    let sup_u = 0.1 * length;
    parts.push(Part {
        role: Role::Superstructure,
        polygon: rect([at(sup_u), yc], 0.14 * length, 0.82 * beam, 0.0),
        top_z: deck + sup_h,
    });
    parts.push(Part {
        role: Role::Funnel,
        polygon: rect([at(0.06 * length), yc], 0.035 * length, 0.16 * beam, 0.0),
        top_z: deck + sup_h + 3.0,
    });
    let top = deck + sup_h + 3.0;
    Occluder {
        id: 0,
        kind: Kind::Vessel,
        footprint: hull,
        base_z: base,
        height: top - base,
        top_z: top,
        center: [cx, yc],
        yaw_deg: if bow_east { 0.0 } else { 180.0 },
        length,
        width: beam,
        color: *rng.pick(DECK_COLORS),
        stack: 0,
        parts,
    }
}

const TRUCK_COLORS: &[[u8; 3]] = &[
    [236, 236, 232],
    [196, 40, 36],
    [40, 72, 150],
    [226, 226, 226],
    [60, 120, 70],
];

/// A box truck centred at `c`, heading `yaw` (its cab at the front, +u).
fn truck(ground: &Ground, c: P2, yaw: f64, rng: &mut Rng) -> Occluder {
    let (length, width) = (8.5, 2.5);
    let base = ground.bare_height(c[0], c[1]);
    let footprint = rect(c, length, width, yaw);
    let cab_len = 2.2;
    let cab = rect(
        offset(c, yaw, 0.5 * length - 0.5 * cab_len),
        cab_len,
        width,
        yaw,
    );
    let body = rect(offset(c, yaw, -0.5 * cab_len), length - cab_len, width, yaw);
    Occluder {
        id: 0,
        kind: Kind::Truck,
        footprint,
        base_z: base,
        height: 3.8,
        top_z: base + 3.8,
        center: c,
        yaw_deg: yaw.to_degrees(),
        length,
        width,
        color: *rng.pick(TRUCK_COLORS),
        stack: 0,
        parts: vec![
            Part {
                role: Role::TruckCab,
                polygon: cab,
                top_z: base + 3.0,
            },
            Part {
                role: Role::TruckBox,
                polygon: body,
                top_z: base + 3.8,
            },
        ],
    }
}

/// A small boat (pointed bow, cabin aft of midships) centred at `c`, heading `yaw`.
fn boat(ground: &Ground, c: P2, length: f64, beam: f64, yaw: f64, rng: &mut Rng) -> Occluder {
    let (s, co) = yaw.sin_cos();
    let at = |u: f64, v: f64| [c[0] + u * co - v * s, c[1] + u * s + v * co];
    let (hl, hb) = (0.5 * length, 0.5 * beam);
    let hull = vec![
        at(-hl, -hb),
        at(0.2 * hl, -hb),
        at(hl, 0.0),
        at(0.2 * hl, hb),
        at(-hl, hb),
    ];
    let base = ground.water_z;
    let deck = base + 1.2;
    let cabin = rect(at(-0.15 * hl, 0.0), 0.32 * length, 0.7 * beam, yaw);
    Occluder {
        id: 0,
        kind: Kind::Vessel,
        footprint: hull.clone(),
        base_z: base,
        height: 2.6,
        top_z: base + 2.6,
        center: c,
        yaw_deg: yaw.to_degrees(),
        length,
        width: beam,
        color: *rng.pick(DECK_COLORS),
        stack: 0,
        parts: vec![
            Part {
                role: Role::Deck,
                polygon: hull,
                top_z: deck,
            },
            Part {
                role: Role::Superstructure,
                polygon: cabin,
                top_z: base + 2.6,
            },
        ],
    }
}

pub(super) fn build(p: &PortParams) -> (Ground, Layout, Vec<Occluder>) {
    let [w, h] = p.extent();
    let root = Rng::new(p.seed);
    let hard = p.preset.hard_cases();
    let mirrored = p.preset.mirrored();
    let vessels: Vec<(f64, f64)> = if w < 100.0 {
        vec![(28.0, 7.0)]
    } else if w < 155.0 {
        vec![(40.0, 10.0)]
    } else if w < 250.0 {
        vec![(46.0, 11.0)]
    } else {
        vec![((0.3 * w).min(120.0), 16.0), (45.0, 11.0)]
    };
    let max_beam = vessels.iter().map(|v| v.1).fold(0.0, f64::max);
    let qe = (0.2 * h).max(max_beam + 4.5);
    let mut ground = Ground {
        water_z: 0.0,
        quay_edge_y: qe,
        quay_z: 2.5,
        quay_slope: [0.0008, 0.003],
        structures: vec![],
    };
    let road = [qe + 6.0, qe + 13.0];
    let grass_y = h - 1.5;
    let xp = (0.45 * w).round();
    let north0 = road[1] + 0.5;
    let top = grass_y - 0.3;
    // Parking west and the yard east, or the other way round.
    let (park_x, yard_x) = if mirrored {
        ([w - xp, w - 1.0], [1.5, w - xp - 3.0])
    } else {
        ([1.0, xp], [xp + 3.0, w - 1.5])
    };

    // The warehouse with its loading dock across the north of the yard, and the yard
    // below them (hard cases only).
    let mut yard_top = top;
    let mut stack_top = top;
    let mut dock = None;
    if hard {
        let wy0 = h - 9.0;
        let dy0 = wy0 - 2.5;
        let (x0, x1) = if mirrored {
            (0.0, yard_x[1])
        } else {
            (yard_x[0], w)
        };
        let dock_z = ground.bare_height(0.5 * (x0 + x1), dy0) + 1.2;
        ground.structures.push(Structure {
            kind: StructureKind::Dock,
            rect: [x0, dy0, x1, wy0],
            z: q6(dock_z),
        });
        ground.structures.push(Structure {
            kind: StructureKind::Building,
            rect: [x0, wy0, x1, h],
            z: q6(dock_z + 5.5),
        });
        dock = Some((x0, x1, dy0));
        // The paved yard runs up to the dock; containers stop short of the trucks.
        stack_top = dy0 - 8.5 - 1.5;
        yard_top = dy0;
    }

    // Parking rows: a row facing the road, then aisle + two rows back to back, ...
    let mut bay_rows = vec![];
    let bay = 2.5;
    let nb = ((park_x[1] - park_x[0] - 1.0) / bay).floor().max(1.0);
    let (bx0, bx1) = if mirrored {
        (park_x[1] - 0.5 - nb * bay, park_x[1] - 0.5)
    } else {
        (1.5, 1.5 + nb * bay)
    };
    let mut y = north0;
    let mut after_aisle = false;
    while y + 5.0 <= top {
        bay_rows.push(BayRow {
            x0: bx0,
            x1: bx1,
            y0: y,
            y1: y + 5.0,
            bay,
        });
        y += 5.0;
        if after_aisle && y + 5.0 <= top {
            after_aisle = false;
            continue;
        }
        y += 6.0;
        after_aisle = true;
    }
    let mut layout = Layout {
        coping: 0.5,
        safety_line_y: qe + 1.2,
        apron: [qe, road[0]],
        road,
        parking_area: [park_x[0], road[1], park_x[1], grass_y],
        bay_rows,
        yard: [yard_x[0], north0, yard_x[1], yard_top],
        grass_y,
        rails: if hard {
            vec![q6(qe + 2.0), q6(qe + 5.0)]
        } else {
            vec![]
        },
        yard_lanes: vec![],
    };
    let mut pl = Placer {
        occ: vec![],
        extent: [w, h],
        keepout: ground.structures.iter().map(|s| s.rect).collect(),
    };

    // A timber pier into the water with a boat moored along it, its hull over the pier's
    // edge (hard cases).
    if hard {
        let (pw, plen) = (3.5, (qe - 1.0).min(12.0));
        let px = if mirrored { 0.12 * w } else { 0.84 * w };
        let pier = Structure {
            kind: StructureKind::Pier,
            rect: [q6(px), q6(qe - plen), q6(px + pw), qe],
            z: 1.9,
        };
        let mut rng = root.fork(6);
        let (blen, bbeam) = (7.5, 2.6);
        // Moored along the pier's side away from the berth, bow to the south.
        let bx = if mirrored {
            px - 0.5 * bbeam + BOAT_OVERHANG
        } else {
            px + pw + 0.5 * bbeam - BOAT_OVERHANG
        };
        let by = qe - 1.2 - 0.5 * blen;
        let b = boat(
            &ground,
            [bx, by],
            blen,
            bbeam,
            -90f64.to_radians(),
            &mut rng,
        );
        // The vessel must keep clear of the pier and the boat.
        pl.keepout.push([
            pier.rect[0] - 3.0,
            pier.rect[1],
            pier.rect[2] + 3.0 + bbeam,
            qe,
        ]);
        ground.structures.push(pier);
        pl.push(b);
    }

    // Vessels alongside the quay: 1.5 m off the edge, or flush with the hull over it.
    let mut rng = root.fork(1);
    for &(len, beam) in &vessels {
        let yc = if hard {
            qe + OVERHANG - 0.5 * beam
        } else {
            qe - 1.5 - 0.5 * beam
        };
        for _ in 0..40 {
            let cx = rng.range(3.0 + 0.5 * len, w - 3.0 - 0.5 * len);
            let v = vessel(&ground, cx, yc, len, beam, rng.chance(0.5), &mut rng);
            // A flush hull reaches over the quay: check its water part only.
            let probe: Vec<P2> = v
                .footprint
                .iter()
                .map(|q| [q[0], q[1].min(qe - 0.05)])
                .collect();
            if pl.free(&probe, 4.0) {
                pl.push(v);
                break;
            }
        }
    }

    // Trucks backed onto the loading dock, their rear over the dock's edge.
    if let Some((x0, x1, dy0)) = dock {
        let mut rng = root.fork(7);
        let n = (((x1 - x0) / 14.0).floor() as usize).clamp(1, 4);
        for k in 0..n {
            let cx = x0 + (k as f64 + 0.5) * (x1 - x0) / n as f64 + rng.range(-1.0, 1.0);
            let c = [cx, dy0 + DOCK_OVERHANG - 4.25];
            // Heading south: the cab away from the dock.
            let yaw = (-90.0 + rng.range(-1.5, 1.5)).to_radians();
            let t = truck(&ground, c, yaw, &mut rng);
            // The dock is a keep-out area; the truck may reach over it.
            let probe: Vec<P2> = t
                .footprint
                .iter()
                .map(|q| [q[0], q[1].min(dy0 - 0.6)])
                .collect();
            if pl.free(&probe, 0.3) {
                pl.push(t);
            }
        }
    }

    // Parked cars.
    let mut rng = root.fork(2);
    for row in &layout.bay_rows {
        let n = ((row.x1 - row.x0) / row.bay).round() as usize;
        for k in 0..n {
            if !rng.chance(0.68) {
                continue;
            }
            let c = [
                row.x0 + (k as f64 + 0.5) * row.bay + rng.range(-0.12, 0.12),
                0.5 * (row.y0 + row.y1) + rng.range(-0.2, 0.2),
            ];
            let facing = if rng.chance(0.5) { 90.0 } else { -90.0 };
            let mut yaw = facing + rng.range(-3.0, 3.0);
            if rng.chance(0.12) {
                yaw += rng.range(8.0, 20.0) * if rng.chance(0.5) { 1.0 } else { -1.0 };
            }
            let mut sub = rng.fork(k as u64);
            for attempt in 0..2 {
                let y = if attempt == 0 { yaw } else { facing };
                let o = car(&ground, c, y.to_radians(), &mut sub);
                if pl.free(&o.footprint, 0.12) {
                    pl.push(o);
                    break;
                }
            }
        }
    }

    // Traffic on the road.
    let mut rng = root.fork(3);
    let n_road = ((w / 40.0).round() as usize).max(2);
    for _ in 0..n_road {
        for _ in 0..10 {
            let east = rng.chance(0.5);
            let yc = if east { road[0] + 1.75 } else { road[0] + 5.25 } + rng.range(-0.2, 0.2);
            let yaw = if east { 0.0 } else { 180.0 } + rng.range(-2.0, 2.0);
            let o = car(
                &ground,
                [rng.range(4.0, w - 4.0), yc],
                yaw.to_radians(),
                &mut rng,
            );
            if pl.free(&o.footprint, 1.5) {
                pl.push(o);
                break;
            }
        }
    }

    // Service vehicles and loose containers on the apron, at odd angles.
    let mut rng = root.fork(4);
    let n_apron = ((w / 60.0).round() as usize).max(1);
    for i in 0..n_apron {
        for _ in 0..20 {
            let c = [rng.range(4.0, w - 4.0), rng.range(qe + 2.6, road[0] - 2.4)];
            let o = if i % 2 == 1 {
                container(
                    &ground,
                    [c[0], qe + 3.4],
                    6.06,
                    rng.range(-6.0f64, 6.0).to_radians(),
                    1,
                    &mut rng,
                )
            } else {
                car(&ground, c, rng.range(0.0f64, 360.0).to_radians(), &mut rng)
            };
            let b = geom::bbox(&o.footprint);
            if b[1] > qe + layout.coping && b[3] < road[0] - 0.2 && pl.free(&o.footprint, 1.0) {
                pl.push(o);
                break;
            }
        }
    }

    // The container yard: blocks of four rows along x, aisles between blocks.
    let mut rng = root.fork(5);
    let yard = layout.yard;
    let pitch = 6.06 + 0.5;
    let slots = ((yard[2] - yard[0] - 0.3) / pitch).floor().max(0.0) as usize;
    let mut y = yard[1] + 0.5;
    let mut row_in_block = 0;
    while y + 2.44 <= stack_top {
        let yc = y + 1.22;
        let mut s = 0;
        while s < slots {
            let x = yard[0] + 0.3 + s as f64 * pitch;
            if !rng.chance(0.8) {
                s += 1;
                continue;
            }
            let forty = s + 1 < slots && rng.chance(0.22);
            let length = if forty { 12.19 } else { 6.06 };
            let span = if forty { 2.0 } else { 1.0 };
            let c = [
                x + 0.5 * (span * pitch - 0.5) + rng.range(-0.06, 0.06),
                yc + rng.range(-0.06, 0.06),
            ];
            let stack = if rng.chance(0.4) { 2 } else { 1 };
            let yaw = rng.range(-0.6f64, 0.6).to_radians();
            let o = container(&ground, c, length, yaw, stack, &mut rng);
            if pl.free(&o.footprint, 0.05) {
                pl.push(o);
            }
            s += span as usize;
        }
        row_in_block += 1;
        y += 2.44 + 0.35;
        if row_in_block == 4 {
            row_in_block = 0;
            y += 6.5;
        }
    }
    // Lane lines along the aisle north of every block of four rows (and of the last,
    // shorter one), where the stacks' shadows fall when the sun is in the south.
    if hard {
        let mut y = yard[1] + 0.5;
        let mut row = 0;
        while y + 2.44 <= stack_top {
            row += 1;
            y += 2.44 + 0.35;
            let last = y + 2.44 > stack_top;
            if row % 4 == 0 || last {
                let lane = y - 0.35 + 3.1;
                if lane + 2.2 < yard[3] {
                    layout.yard_lanes.push(q6(lane));
                }
                y += 6.5;
            }
        }
    }
    let mut occ = pl.occ;
    quantize(&mut occ);
    (q_ground(ground), q_layout(layout), occ)
}

/// Rounds to the micrometre: such numbers print short in `port.json` and read back into
/// the very same f64 (serde_json parses them exactly), so a model rebuilt from the JSON
/// gives bit-identical truth.
fn q6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

fn q_poly(p: &mut [P2]) {
    for v in p.iter_mut() {
        *v = [q6(v[0]), q6(v[1])];
    }
}

fn quantize(occ: &mut [Occluder]) {
    for o in occ {
        q_poly(&mut o.footprint);
        o.center = [q6(o.center[0]), q6(o.center[1])];
        o.base_z = q6(o.base_z);
        o.height = q6(o.height);
        o.top_z = q6(o.top_z);
        o.yaw_deg = q6(o.yaw_deg);
        o.length = q6(o.length);
        o.width = q6(o.width);
        for p in &mut o.parts {
            q_poly(&mut p.polygon);
            p.top_z = q6(p.top_z);
        }
    }
}

fn q_ground(g: Ground) -> Ground {
    Ground {
        water_z: q6(g.water_z),
        quay_edge_y: q6(g.quay_edge_y),
        quay_z: q6(g.quay_z),
        quay_slope: g.quay_slope,
        structures: g
            .structures
            .into_iter()
            .map(|s| Structure {
                rect: s.rect.map(q6),
                z: q6(s.z),
                ..s
            })
            .collect(),
    }
}

fn q_layout(mut l: Layout) -> Layout {
    for v in l.rails.iter_mut().chain(l.yard_lanes.iter_mut()) {
        *v = q6(*v);
    }
    l.safety_line_y = q6(l.safety_line_y);
    for v in l.apron.iter_mut().chain(l.road.iter_mut()) {
        *v = q6(*v);
    }
    for v in l.parking_area.iter_mut().chain(l.yard.iter_mut()) {
        *v = q6(*v);
    }
    for r in &mut l.bay_rows {
        for v in [&mut r.x0, &mut r.x1, &mut r.y0, &mut r.y1] {
            *v = q6(*v);
        }
    }
    l.grass_y = q6(l.grass_y);
    l
}
