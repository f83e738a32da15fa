//! Unit tests of the solvers: exactness on harmonic fields, convergence and error cases.
use super::*;

fn field(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
    (0..w * h)
        .map(|p| f((p % w) as f64, (p / w) as f64))
        .collect()
}

fn disc(w: usize, h: usize, cx: f64, cy: f64, r: f64) -> Vec<bool> {
    (0..w * h)
        .map(|p| {
            let (x, y) = ((p % w) as f64 - cx, (p / w) as f64 - cy);
            x * x + y * y <= r * r
        })
        .collect()
}

#[test]
fn iterations_stay_low_on_a_large_hole() {
    let (w, h) = (300, 260);
    let truth = field(w, h, |x, y| {
        ((x - 150.0).powi(2) - (y - 130.0).powi(2)) * 1e-3
    });
    let unknown = disc(w, h, 150.0, 130.0, 120.0);
    let mut v: Vec<f64> = truth
        .iter()
        .zip(&unknown)
        .map(|(&t, &u)| if u { 0.0 } else { t })
        .collect();
    let s = fill(w, h, &mut v, &unknown, Order::Harmonic).unwrap();
    assert!(s.iterations < 40, "{s:?}");
    let err = v
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(err < ERROR_TOLERANCE, "max error {err}");
}

#[test]
fn biharmonic_reproduces_a_cubic_free_bilaplacian_field() {
    // u = x³ − 3xy² (harmonic, hence biharmonic) and u = x² + y² (Δ²u = 0).
    let (w, h) = (90, 80);
    for f in [
        (|x: f64, y: f64| ((x - 45.0).powi(3) - 3.0 * (x - 45.0) * (y - 40.0).powi(2)) * 1e-4)
            as fn(f64, f64) -> f64,
        |x, y| ((x - 45.0).powi(2) + (y - 40.0).powi(2)) * 1e-2,
    ] {
        let truth = field(w, h, f);
        let unknown = disc(w, h, 45.0, 40.0, 30.0);
        let mut v = truth.clone();
        for (a, &u) in v.iter_mut().zip(&unknown) {
            if u {
                *a = 0.0;
            }
        }
        let tight = |v: &mut Vec<f64>| {
            fill_with(w, h, v, &unknown, Order::Biharmonic, Stop::Residual(1e-12))
        };
        let mut exact = v.clone();
        let s = fill(w, h, &mut v, &unknown, Order::Biharmonic).unwrap();
        tight(&mut exact).unwrap();
        let max_err = |v: &[f64]| {
            v.iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        // The default stop is within its error bound, the converged solve exact.
        assert!(
            max_err(&v) < ERROR_TOLERANCE,
            "max error {} {s:?}",
            max_err(&v)
        );
        assert!(max_err(&exact) < 1e-9, "max error {}", max_err(&exact));
    }
}

/// Holes along zero-flux edges — the raster's edge (one side, a corner, the full
/// width) and a NaN block — converge in about as many iterations as enclosed holes
/// (the prolongation folds, [`Fold`]), to the converged solution, and a cubic field
/// symmetric about the raster edges it reaches (half a pixel beyond the edge pixel,
/// where the zero-flux edge mirrors) comes back to the error tolerance. Without the
/// folds: 32 biharmonic iterations on the top edge, 125 biharmonic and 11 harmonic
/// beside the NaN block, 500+ on a NaN-side hole 4 times larger.
#[test]
fn holes_on_zero_flux_edges_converge_like_enclosed_ones() {
    let (w, h) = (120, 90);
    // Every polynomial of degree ≤ 3 is biharmonic, on the lattice too.
    type Field = fn(f64, f64) -> f64;
    type Hole = fn(usize, usize) -> bool;
    let cases: [(&str, Hole, Field, bool); 4] = [
        (
            "top edge",
            |x, y| (20..90).contains(&x) && y < 50,
            |x, y| {
                let b = y + 0.5;
                1e-2 * b * b + 2e-5 * (x - 50.0).powi(3) - 3e-4 * (x - 50.0) * b * b + 1.5
            },
            true,
        ),
        (
            "top-left corner",
            |x, y| x < 70 && y < 50,
            |x, y| 1e-2 * (y + 0.5).powi(2) + 2e-3 * (x + 0.5).powi(2) + 1.5,
            true,
        ),
        (
            "full width",
            |_, y| (10..40).contains(&y),
            |_, y| 1e-4 * (y - 25.0).powi(3) + 1.5,
            true,
        ),
        (
            // Rows 20..40 are NaN (no surface) over the hole's width.
            "beside a NaN block",
            |x, y| (10..110).contains(&x) && (40..80).contains(&y),
            |x, y| (x / 17.0).sin() + 0.5 * (y / 13.0).cos(),
            false,
        ),
    ];
    for (name, hole, f, symmetric) in cases {
        let truth: Vec<f64> = (0..w * h)
            .map(|p| f((p % w) as f64, (p / w) as f64))
            .collect();
        let unknown: Vec<bool> = (0..w * h).map(|p| hole(p % w, p / w)).collect();
        let v0: Vec<f64> = (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                if unknown[p] {
                    0.0
                } else if !symmetric && (10..110).contains(&x) && (20..40).contains(&y) {
                    f64::NAN
                } else {
                    truth[p]
                }
            })
            .collect();
        for (order, max_iter) in [(Order::Biharmonic, 20), (Order::Harmonic, 10)] {
            let mut v = v0.clone();
            let s = fill(w, h, &mut v, &unknown, order).unwrap();
            assert!(s.iterations < max_iter, "{name} {order:?}: {s:?}");
            let mut exact = v0.clone();
            fill_with(w, h, &mut exact, &unknown, order, Stop::Residual(1e-12)).unwrap();
            let dev = |a: &[f64], b: &[f64]| {
                (0..w * h)
                    .filter(|&p| unknown[p])
                    .map(|p| (a[p] - b[p]).abs())
                    .fold(0.0, f64::max)
            };
            let d = dev(&v, &exact);
            assert!(
                d < 2.0 * ERROR_TOLERANCE,
                "{name} {order:?}: {d} from converged"
            );
            if symmetric && order == Order::Biharmonic {
                let e = dev(&v, &truth);
                assert!(e < 2.0 * ERROR_TOLERANCE, "{name}: max error {e} {s:?}");
            }
        }
    }
}

/// A rough field (a bench-like terrain plus noise), several holes of different sizes,
/// unavailable (NaN) pixels and a hole on the raster edge: the default error-based stop
/// lands within ERROR_TOLERANCE of the converged solution of the same system.
#[test]
fn error_stop_is_within_its_tolerance_of_the_converged_solve() {
    let (w, h) = (260, 180);
    let mut seed = 1u64;
    let mut noise = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let field: Vec<f64> = (0..w * h)
        .map(|p| {
            let (x, y) = ((p % w) as f64, (p / w) as f64);
            300.0 + 2.0 * (x / 15.0).sin() * (y / 20.0).cos() + 0.002 * x + 0.05 * noise()
        })
        .collect();
    let mut unknown = disc(w, h, 80.0, 90.0, 50.0);
    for (p, u) in unknown.iter_mut().enumerate() {
        let (x, y) = (p % w, p / w);
        *u |= (150..250).contains(&x) && (20..60).contains(&y);
        *u |= x < 12 && (100..140).contains(&y);
        *u |= (180..200).contains(&x) && (120..175).contains(&y);
    }
    for order in [Order::Harmonic, Order::Biharmonic] {
        let mut v: Vec<f64> = field
            .iter()
            .zip(&unknown)
            .enumerate()
            .map(|(p, (&f, &u))| {
                let (x, y) = (p % w, p / w);
                if u {
                    0.0
                } else if (60..70).contains(&x) && (135..150).contains(&y) {
                    f64::NAN
                } else {
                    f
                }
            })
            .collect();
        let mut exact = v.clone();
        let s = fill(w, h, &mut v, &unknown, order).unwrap();
        fill_with(w, h, &mut exact, &unknown, order, Stop::Residual(1e-13)).unwrap();
        let diff = v
            .iter()
            .zip(&exact)
            .zip(&unknown)
            .filter(|(_, u)| **u)
            .map(|((a, b), _)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(diff < ERROR_TOLERANCE, "{order:?}: {diff} {s:?}");
    }
}

/// The Galerkin rows deep inside a hole are written from templates instead of being
/// summed: every coarse operator is bit-identical to the summed one (holes of several
/// shapes, NaN pixels, a hole on the raster edge, both orders).
#[test]
fn interior_templates_match_the_summed_galerkin_rows() {
    let (w, h) = (150, 110);
    let mut unknown = disc(w, h, 60.0, 55.0, 40.0);
    for (p, u) in unknown.iter_mut().enumerate() {
        let (x, y) = (p % w, p / w);
        *u |= (90..148).contains(&x) && (10..40).contains(&y);
        *u |= (100..125).contains(&x) && (30..105).contains(&y);
        *u |= x < 20 && (80..110).contains(&y);
        *u &= !((50..54).contains(&x) && (50..70).contains(&y));
    }
    let v: Vec<f64> = (0..w * h)
        .map(|p| {
            let (x, y) = (p % w, p / w);
            if unknown[p] {
                0.0
            } else if (30..34).contains(&x) && (10..14).contains(&y) {
                f64::NAN
            } else {
                (x as f64 * 0.1).sin() + 0.01 * y as f64
            }
        })
        .collect();
    for order in [Order::Harmonic, Order::Biharmonic] {
        let (fine, _) = grid_system(w, h, &v, &unknown, order, 0.0);
        let (a, b) = (GridMg::build(&fine), GridMg::build_with(&fine, false));
        assert!(a.levels.len() >= 4, "{order:?}: {} levels", a.levels.len());
        let deep = interior_rows(&fine, None, a.levels[1].lat);
        let n = deep.iter().filter(|&&d| d).count();
        assert!(n > 500, "{order:?}: {n} interior rows on level 1");
        for (k, (la, lb)) in a.levels.iter().zip(&b.levels).enumerate().skip(1) {
            let (GridOp::Planes { coef: ca }, GridOp::Planes { coef: cb }) = (&la.op, &lb.op)
            else {
                panic!("level {k} is not a stencil");
            };
            let same = ca.iter().zip(cb).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "{order:?}: level {k} differs");
        }
        assert_eq!(a.coarsest.chol.len(), b.coarsest.chol.len());
        let same = a.coarsest.chol.iter().zip(&b.coarsest.chol);
        assert!(same.into_iter().all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}

#[test]
fn hole_without_boundary_is_an_error() {
    let (w, h) = (20, 20);
    let unknown = vec![true; w * h];
    let mut v = vec![0.0; w * h];
    assert!(matches!(
        fill(w, h, &mut v, &unknown, Order::Harmonic),
        Err(SolveError::NoBoundary { .. })
    ));
    // Surrounded by unavailable (NaN) pixels only.
    let unknown = disc(w, h, 10.0, 10.0, 4.0);
    let mut v: Vec<f64> = unknown
        .iter()
        .map(|&u| if u { 0.0 } else { f64::NAN })
        .collect();
    assert!(fill(w, h, &mut v, &unknown, Order::Biharmonic).is_err());
}

/// A group of unknowns linked to the rest of its component only diagonally, with
/// unavailable (other-masked) pixels on its four sides: it used to fail the whole
/// component ("no known value next to it", seen on a 240 × 160 m port); now it takes
/// its solved 8-neighbours' mean, and the rest of the solve is unchanged.
#[test]
fn diagonally_attached_pixels_are_filled_from_their_neighbours() {
    let (w, h) = (24, 24);
    let plane = |x: usize, y: usize| 3.0 + 0.25 * x as f64 - 0.5 * y as f64;
    let block = |x: usize, y: usize| (6..13).contains(&x) && (6..13).contains(&y);
    // (13, 13) touches the block's corner (12, 12) diagonally; its 4-neighbours are
    // masked for another reason (NaN).
    let nan = |x: usize, y: usize| matches!((x, y), (12, 13) | (14, 13) | (13, 12) | (13, 14));
    for order in [Order::Harmonic, Order::Biharmonic] {
        let mut unknown = vec![false; w * h];
        let mut v = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                unknown[p] = block(x, y) || (x, y) == (13, 13);
                v[p] = if unknown[p] {
                    0.0
                } else if nan(x, y) {
                    f64::NAN
                } else {
                    plane(x, y)
                };
            }
        }
        let mut alone = v.clone();
        let block_only: Vec<bool> = (0..w * h).map(|p| block(p % w, p / w)).collect();
        alone[13 * w + 13] = f64::NAN;
        fill(w, h, &mut alone, &block_only, order).unwrap();
        fill(w, h, &mut v, &unknown, order).unwrap();
        for p in (0..w * h).filter(|&p| block_only[p]) {
            assert_eq!(
                v[p].to_bits(),
                alone[p].to_bits(),
                "{order:?}: the block changed"
            );
        }
        // Its available 8-neighbours: (12, 12) (solved), (14, 12), (12, 14), (14, 14).
        let want = (v[12 * w + 12] + plane(14, 12) + plane(12, 14) + plane(14, 14)) / 4.0;
        assert!(
            (v[13 * w + 13] - want).abs() < 1e-4,
            "{order:?}: {}",
            v[13 * w + 13]
        );
    }
}
