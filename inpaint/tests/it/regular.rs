//! Regular structure continues through holes at its period (docs/inpaint.md, "Regular
//! structure"): on generated ground with slab joints and parking-bay markings at known
//! periods (the truth is the ground itself), the colour fill's Canny-edge F1 inside the
//! holes eroded by 3 px is ≥ 0.5 and clearly above plain PatchMatch's, and the result does
//! not depend on the thread count.

use deocclude_tests::quality;
use inpaint::fill::{self, Mosaic};
use inpaint::metrics;

const W: usize = 360;
const H: usize = 280;

fn hash(x: usize, y: usize, s: u64) -> f64 {
    let mut v = (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
        ^ s;
    v ^= v >> 31;
    v = v.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    v ^= v >> 29;
    (v >> 11) as f64 / (1u64 << 53) as f64
}

/// Concrete slabs with dark joints every `period` px on both axes (the port's yard), a
/// per-slab tone and a grain that never repeats.
fn slabs(period: usize) -> Vec<[u8; 3]> {
    (0..W * H)
        .map(|p| {
            let (x, y) = (p % W, p / W);
            let slab = 0.93 + 0.12 * hash(x / period, y / period, 1);
            let g = 0.95 + 0.1 * hash(x, y, 2);
            let joint = x % period < 2 || y % period < 2;
            let k = slab * g * if joint { 0.62 } else { 1.0 };
            [138.0 * k, 133.0 * k, 124.0 * k].map(|v| v.round() as u8)
        })
        .collect()
}

/// Asphalt with rows of parking bays: white dividers every `bay` px, 3 px wide, between
/// back lines, as in the port's car park.
fn bays(bay: usize) -> Vec<[u8; 3]> {
    (0..W * H)
        .map(|p| {
            let (x, y) = (p % W, p / W);
            let a = 0.86 + 0.28 * hash(x, y, 3);
            let asphalt = [88.0 * a, 88.0 * a, 87.0 * a];
            let row = y % 140;
            let in_row = (20..120).contains(&row);
            let divider = in_row && (x + 7) % bay < 3;
            let back = (18..21).contains(&row) || (119..122).contains(&row);
            let c = if divider || back {
                [226.0, 226.0, 220.0].map(|v| v * (0.85 + 0.1 * hash(x, y, 4)))
            } else {
                asphalt
            };
            c.map(|v| v.round() as u8)
        })
        .collect()
}

/// Container- and car-sized holes spread over the image.
fn holes() -> Vec<bool> {
    let rects = [
        (40, 30, 70, 28),
        (170, 50, 30, 62),
        (250, 150, 80, 30),
        (60, 170, 34, 64),
        (150, 190, 56, 26),
    ];
    let mut m = vec![false; W * H];
    for (x0, y0, w, h) in rects {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                m[y * W + x] = true;
            }
        }
    }
    m
}

fn erode(mask: &[bool], r: usize) -> Vec<bool> {
    (0..W * H)
        .map(|p| {
            let (x, y) = (p % W, p / W);
            x >= r
                && y >= r
                && x + r < W
                && y + r < H
                && (y - r..=y + r).all(|yy| (x - r..=x + r).all(|xx| mask[yy * W + xx]))
        })
        .collect()
}

fn fill(truth: &[[u8; 3]], mask: &[bool], offsets: usize, jobs: usize) -> Vec<[u8; 3]> {
    let mut m = Mosaic {
        w: W,
        h: H,
        rgb: truth
            .iter()
            .zip(mask)
            .map(|(c, &b)| if b { [0, 255, 0] } else { *c })
            .collect(),
        height: vec![0.0; W * H],
        mask: mask.to_vec(),
    };
    let mut opts = fill::Options {
        do_height: false,
        ..Default::default()
    };
    opts.patchmatch.offsets = offsets;
    rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .unwrap()
        .install(|| fill::inpaint_mosaic(&mut m, &opts).unwrap());
    m.rgb
}

fn check(name: &str, truth: &[[u8; 3]]) {
    let mask = holes();
    let ours = fill(
        truth,
        &mask,
        inpaint::patchmatch::Params::default().offsets,
        2,
    );
    let plain = fill(truth, &mask, 0, 2);
    let f1 = |img: &[[u8; 3]]| quality::edge_f1(W, H, img, truth, &mask).unwrap();
    let (p, r, f) = f1(&ours);
    let (pp, pr, pf) = f1(&plain);
    let psnr = metrics::psnr_in(&ours, truth, &mask);
    let ppsnr = metrics::psnr_in(&plain, truth, &mask);
    let tex = metrics::texture_ratio(W, H, &ours, truth, &erode(&mask, 2));
    eprintln!(
        "{name}: dominant offsets edge F1 {f:.3} (P {p:.2} R {r:.2}), PSNR {psnr:.2} dB, texture {tex:.2}; \
         plain PatchMatch F1 {pf:.3} (P {pp:.2} R {pr:.2}), PSNR {ppsnr:.2} dB"
    );
    assert!(f >= 0.5, "{name}: edge F1 {f:.3} < 0.5");
    assert!(
        f >= pf + 0.15,
        "{name}: edge F1 {f:.3} not clearly above plain PatchMatch's {pf:.3}"
    );
    assert!(
        psnr >= ppsnr - 0.5,
        "{name}: PSNR {psnr:.2} dB vs plain {ppsnr:.2} dB"
    );
    assert!((0.7..=1.4).contains(&tex), "{name}: texture ratio {tex:.2}");
    assert!(
        ours == fill(
            truth,
            &mask,
            inpaint::patchmatch::Params::default().offsets,
            1
        ),
        "{name}: the fill depends on the thread count"
    );
}

#[test]
fn slab_joints_continue_through_holes() {
    check("slab joints, 37 px period", &slabs(37));
}

#[test]
fn bay_markings_continue_through_holes() {
    check("bay markings, 29 px period", &bays(29));
}
