//! Height fill on real lidar: `../shared/data/autzen-trim/` has a DSM and the DTM under its
//! trees and footbridge. Filling the DSM where `dsm − dtm > 2 ft` and comparing with the
//! DTM measures height inpainting against real ground truth.

use crate::common;

use inpaint::fill::{self, HeightMethod, Mosaic, NanBorder};

/// GDAL FillNodata (rasterio's `fillnodata`, max_search_distance 200) on the same mask,
/// run now by `bench/peer_inpaint.py autzen-trim`: its RMSE against the DTM in feet, with
/// `smoothing` smoothing iterations. `None` (the test skipped) when the data or rasterio
/// is missing.
fn gdal_rmse_ft(smoothing: u32) -> Option<f64> {
    let Some(data) = common::shared_data() else {
        deocclude::testkit::skip_current("../shared/data is missing");
        return None;
    };
    if !common::python_has("rasterio") {
        deocclude::testkit::skip_current(&format!(
            "{} cannot import rasterio, the GDAL peer (make setup installs it into .venv)",
            common::python()
        ));
        return None;
    }
    let out = std::process::Command::new(common::python())
        .arg(common::repo_root().join("bench/peer_inpaint.py"))
        .arg("autzen-trim")
        .arg(data.join("autzen-trim"))
        .args(["--smoothing", &smoothing.to_string()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "peer_inpaint.py failed: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    let rmse = v["rmse_ft"]
        .as_f64()
        .unwrap_or_else(|| panic!("no rmse_ft from the GDAL peer: {v}"));
    eprintln!("autzen-trim GDAL FillNodata, {smoothing} smoothing iterations: RMSE {rmse:.3} ft");
    Some(rmse)
}

fn fill_trim(method: HeightMethod) -> Option<(f64, f64, usize)> {
    let Some(data) = common::shared_data() else {
        deocclude::testkit::skip_current("../shared/data is missing");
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
         MAE {:.3} ft",
        stats.components,
        (se / n as f64).sqrt(),
        (se / n as f64).sqrt() * 0.3048,
        ae / n as f64
    );
    Some(((se / n as f64).sqrt(), ae / n as f64, n))
}

#[test]
fn harmonic_fill_beats_gdal_fillnodata_on_autzen_trim() {
    let Some(gdal) = gdal_rmse_ft(0) else {
        return;
    };
    let Some((rmse, _, n)) = fill_trim(HeightMethod::Harmonic) else {
        return;
    };
    assert!(n > 5000);
    assert!(
        rmse <= gdal,
        "RMSE {rmse:.3} ft > GDAL FillNodata {gdal:.3} ft"
    );
}

#[test]
fn biharmonic_fill_beats_smoothed_gdal_on_autzen_trim() {
    // The thin plate continues the terrain slope under the trees: it beats even GDAL with
    // 10 smoothing iterations.
    let Some(gdal) = gdal_rmse_ft(10) else {
        return;
    };
    let Some((rmse, _, _)) = fill_trim(HeightMethod::Biharmonic) else {
        return;
    };
    assert!(
        rmse <= gdal,
        "RMSE {rmse:.3} ft > GDAL FillNodata with smoothing {gdal:.3} ft"
    );
}
