//! A hole inside a wider masked area: within the usual context margin there is no fully
//! known patch to copy from (a car between container stacks and their shadows, all masked).
//! The colour fill must widen its context until it finds texture, not fail the whole run.

use inpaint::fill::{self, Mosaic};

const RED: [u8; 3] = [200, 40, 40];
const BLUE: [u8; 3] = [40, 40, 200];

#[test]
fn a_hole_enclosed_by_a_wide_mask_takes_texture_from_beyond_it() {
    let (w, h) = (560usize, 560usize);
    let (cx, cy) = (w as i64 / 2, h as i64 / 2);
    // Vertical stripes, 4 px each: any PatchMatch copy keeps the two colours, a blur does not.
    let rgb: Vec<[u8; 3]> = (0..w * h)
        .map(|p| if (p % w / 4) % 2 == 0 { RED } else { BLUE })
        .collect();
    let ring = |p: usize| {
        let (x, y) = ((p % w) as i64, (p / w) as i64);
        (x - cx).abs().max((y - cy).abs())
    };
    // Hole A: the centre square (Chebyshev radius ≤ 8). A 5 px known gap (9..=13: too narrow
    // for a 7×7 patch), then a masked ring out to radius 150: A's usual context window
    // (about 30 px around it) holds no fully known patch. Known texture lies beyond 150.
    let mask: Vec<bool> = (0..w * h)
        .map(|p| {
            let d = ring(p);
            d <= 8 || (14..=150).contains(&d)
        })
        .collect();
    let mut m = Mosaic {
        w,
        h,
        rgb,
        height: vec![0.0; w * h],
        mask: mask.clone(),
    };
    let opts = fill::Options {
        do_height: false,
        ..Default::default()
    };
    fill::inpaint_mosaic(&mut m, &opts).expect("the fill widens its context");
    let centre: Vec<[u8; 3]> = (0..w * h)
        .filter(|&p| ring(p) <= 8)
        .map(|p| m.rgb[p])
        .collect();
    let near = |a: [u8; 3], b: [u8; 3]| a.iter().zip(b).all(|(&x, y)| x.abs_diff(y) <= 40);
    let striped = centre
        .iter()
        .filter(|&&c| near(c, RED) || near(c, BLUE))
        .count() as f64
        / centre.len() as f64;
    eprintln!(
        "centre hole: {} px, {:.1} % within 40 levels of a stripe colour",
        centre.len(),
        100.0 * striped
    );
    assert!(
        striped >= 0.8,
        "only {striped:.2} of the hole is stripe-coloured: not texture"
    );
}
