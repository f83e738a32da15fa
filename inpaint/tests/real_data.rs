//! Height fill on real lidar: `../shared/data/autzen-trim/` has a DSM and the DTM under its
//! trees and footbridge. Filling the DSM where `dsm − dtm > 2 ft` and comparing with the
//! DTM measures height inpainting against real ground truth.

mod common;

use inpaint::fill::{self, HeightMethod, Mosaic, NanBorder};

/// GDAL FillNodata on the same mask (`bench/peer_inpaint.py autzen-trim`, rasterio 1.4.4,
/// max_search_distance 200, no smoothing): RMSE 1.449 ft against the DTM; with 10
/// smoothing iterations 1.356 ft. The test asserts we do no worse than GDAL's default
/// (no smoothing); the smoothed figure is in the notes for comparison.
const GDAL_RMSE_FT: f64 = 1.449;

fn fill_trim(method: HeightMethod) -> Option<(f64, f64, usize)> {
    let Some(data) = common::shared_data() else {
        eprintln!("skipping: ../shared/data is missing");
        return None;
    };
    let d = data.join("autzen-trim");
    let (w, h, dsm) = common::read_tiff_f32(&d.join("autzen_trim_dsm.tif"));
    let (w2, h2, dtm) = common::read_tiff_f32(&d.join("autzen_trim_dtm.tif"));
    assert_eq!((w, h), (w2, h2));
    let mask: Vec<bool> = dsm.iter().zip(&dtm).map(|(s, t)| s - t > 2.0).collect();
    let mut m = Mosaic {
        w,
        h,
        rgb: vec![[0, 0, 0]; w * h],
        height: dsm.clone(),
        mask: mask.clone(),
    };
    let opts = fill::Options {
        height: method,
        do_color: false,
        nan_border: NanBorder::Error,
        ..Default::default()
    };
    let stats = fill::inpaint_mosaic(&mut m, &opts).unwrap();
    let (mut se, mut ae, mut n) = (0.0f64, 0.0f64, 0usize);
    for p in 0..w * h {
        if mask[p] {
            let e = (m.height[p] - dtm[p]) as f64;
            se += e * e;
            ae += e.abs();
            n += 1;
        } else {
            assert_eq!(m.height[p].to_bits(), dsm[p].to_bits());
        }
    }
    eprintln!(
        "autzen-trim {method:?}: {n} masked cells in {} components, RMSE {:.3} ft ({:.3} m), \
         MAE {:.3} ft; GDAL FillNodata {GDAL_RMSE_FT} ft",
        stats.components,
        (se / n as f64).sqrt(),
        (se / n as f64).sqrt() * 0.3048,
        ae / n as f64
    );
    Some(((se / n as f64).sqrt(), ae / n as f64, n))
}

#[test]
fn harmonic_fill_beats_gdal_fillnodata_on_autzen_trim() {
    let Some((rmse, _, n)) = fill_trim(HeightMethod::Harmonic) else {
        return;
    };
    assert!(n > 5000);
    assert!(
        rmse <= GDAL_RMSE_FT,
        "RMSE {rmse:.3} ft > GDAL {GDAL_RMSE_FT} ft"
    );
}

#[test]
fn biharmonic_fill_beats_smoothed_gdal_on_autzen_trim() {
    // The thin plate continues the terrain slope under the trees: it beats even GDAL with
    // 10 smoothing iterations (1.356 ft).
    let Some((rmse, _, _)) = fill_trim(HeightMethod::Biharmonic) else {
        return;
    };
    assert!(rmse <= 1.356, "RMSE {rmse:.3} ft");
}
