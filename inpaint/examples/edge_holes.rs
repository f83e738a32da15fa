//! CG iterations of the height solver on holes along zero-flux edges (the raster's edge, a
//! NaN block) next to the same holes enclosed: the figures of docs/inpaint.md, "Holes
//! along zero-flux edges".
//!
//! `cargo run --release -p inpaint --example edge_holes [HEIGHT.exr MASK.png X Y]`: with
//! a patch's height and mask (e.g. the demo's `out/demo/scene/height/r000c000.exr` and
//! `out/demo/masks/r000c000.png`), also the masked component through pixel (X, Y), cut
//! out with the 3-pixel margin `inpaint` uses.

use inpaint::solve::{self, Order};
use std::path::Path;
use std::time::Instant;

fn terrain(x: usize, y: usize) -> f64 {
    2.78 + 0.01 * (x as f64 / 50.0).sin() + 0.01 * (y as f64 / 40.0).cos()
}

fn run(name: &str, w: usize, h: usize, values: &[f64], unknown: &[bool]) {
    for order in [Order::Harmonic, Order::Biharmonic] {
        let mut v = values.to_vec();
        let t = Instant::now();
        match solve::fill(w, h, &mut v, unknown, order) {
            Ok(s) => println!(
                "{name:<34} {order:<10?} {:>7} unknowns {:>4} iterations {:>7.3} s",
                s.unknowns,
                s.iterations,
                t.elapsed().as_secs_f64()
            ),
            Err(e) => println!("{name:<34} {order:<10?} failed: {e}"),
        }
    }
}

/// A `w × h` terrain with the hole `hole` and NaN where `nan`.
fn case(
    name: &str,
    w: usize,
    h: usize,
    hole: impl Fn(usize, usize) -> bool,
    nan: impl Fn(usize, usize) -> bool,
) {
    let unknown: Vec<bool> = (0..w * h).map(|p| hole(p % w, p / w)).collect();
    let values: Vec<f64> = (0..w * h)
        .map(|p| {
            let (x, y) = (p % w, p / w);
            if unknown[p] {
                0.0
            } else if nan(x, y) {
                f64::NAN
            } else {
                terrain(x, y)
            }
        })
        .collect();
    run(name, w, h, &values, &unknown);
}

fn main() {
    let (w, h) = (740, 275);
    case(
        "734 x 269 band, enclosed",
        w,
        h,
        |x, y| (3..w - 3).contains(&x) && (3..h - 3).contains(&y),
        |_, _| false,
    );
    case(
        "734 x 272 band on the top edge",
        w,
        h,
        |x, y| (3..w - 3).contains(&x) && y < h - 3,
        |_, _| false,
    );
    for k in [1, 2, 4] {
        let (w, h) = (340 * k, 200 * k);
        case(
            &format!("{} x {} beside a NaN block", 300 * k, 100 * k),
            w,
            h,
            |x, y| (20..20 + 300 * k).contains(&x) && (60 * k..160 * k).contains(&y),
            |x, y| (20..20 + 300 * k).contains(&x) && (20..60 * k).contains(&y),
        );
        case(
            &format!("{} x {} 3 px off a NaN block", 300 * k, 100 * k - 3),
            w,
            h,
            |x, y| (20..20 + 300 * k).contains(&x) && (60 * k + 3..160 * k).contains(&y),
            |x, y| (20..20 + 300 * k).contains(&x) && (20..60 * k).contains(&y),
        );
    }
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() == 4
        && let Err(e) = patch(&a)
    {
        eprintln!("edge_holes: error: {e:#}");
        std::process::exit(1);
    }
}

fn patch(a: &[String]) -> Result<(), Box<dyn std::error::Error>> {
    let hm = deocclude::raster::read_exr(Path::new(&a[0]))?;
    let mk = deocclude::raster::read_gray8(Path::new(&a[1]))?;
    let (w, h) = (hm.width as usize, hm.height as usize);
    let mask: Vec<bool> = mk.as_raw().iter().map(|&v| v > 0).collect();
    if mask.len() != w * h {
        return Err("height and mask sizes differ".into());
    }
    let (sx, sy): (usize, usize) = (a[2].parse()?, a[3].parse()?);
    let comps = inpaint::fill::components(w, h, &mask);
    let c = comps
        .iter()
        .find(|c| c.pixels.contains(&(sy * w + sx)))
        .ok_or("no masked component at that pixel")?;
    let (x0, y0) = (c.x0.saturating_sub(3), c.y0.saturating_sub(3));
    let (x1, y1) = ((c.x1 + 4).min(w), (c.y1 + 4).min(h));
    let (cw, ch) = (x1 - x0, y1 - y0);
    let mut values = vec![f64::NAN; cw * ch];
    let mut unknown = vec![false; cw * ch];
    for y in 0..ch {
        for x in 0..cw {
            let p = (y + y0) * w + x + x0;
            if !mask[p] {
                values[y * cw + x] = hm.data[p] as f64;
            }
        }
    }
    for &p in &c.pixels {
        let i = (p / w - y0) * cw + p % w - x0;
        unknown[i] = true;
        values[i] = 0.0;
    }
    run(
        &format!("component at ({sx}, {sy}), {cw} x {ch}"),
        cw,
        ch,
        &values,
        &unknown,
    );
    Ok(())
}
