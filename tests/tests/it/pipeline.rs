//! The whole pipeline end to end on the generated test port, scored against its ground
//! truth: the figures issue 7 asks of the demo, on a smaller scene.

use crate::common;
use common::*;

#[test]
fn pipeline_removes_occluders_from_the_port() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    prepare(d, 512);
    let s = pipeline(d, &Stages::default());
    eprintln!("scores: {s:#}");

    // Geometry: the BEV inpainting and the final mesh, rendered again, against the clean
    // surface where the occluders stood.
    let h_final = num(&s, "regions.occluders.results.final_mesh.height_rmse_m");
    let h_inp = num(&s, "regions.occluders.results.ours.height_rmse_m");
    let h_before = num(&s, "regions.occluders.results.before.height_rmse_m");
    assert!(
        h_before > 2.0,
        "the occluders should stand out before: {h_before}"
    );
    // Issue 7's target. Measured 0.0023 m since segment's ground estimate keeps the quay
    // strip beside the vessel (it used to join the vessel's mask: 0.35 m).
    assert!(h_inp <= 0.05, "inpainted height RMSE {h_inp} m");
    assert!(
        h_inp < 0.12 * h_before,
        "inpainted height RMSE {h_inp} m vs {h_before} m before"
    );
    assert!(
        h_final <= h_inp + 0.05,
        "final mesh height RMSE {h_final} m, inpainted {h_inp} m"
    );

    // Color: better than before, and texture kept (not a blur).
    let p_before = num(&s, "regions.occluders.results.before.color_psnr_db");
    let p_inp = num(&s, "regions.occluders.results.ours.color_psnr_db");
    assert!(
        p_inp > p_before + 3.0,
        "PSNR {p_inp} dB not clearly above before ({p_before} dB)"
    );
    // Issue 16's range. Seed-dependent: measured 0.77 with the scene-anchored PatchMatch
    // seeds sharded runs need, the per-object segmenter and relighting's lit reference
    // (0.695 with those seeds alone, 0.753 with the old index seeds).
    let tex = num(&s, "regions.occluders.results.ours.texture_ratio");
    assert!(
        (0.7..=1.4).contains(&tex),
        "texture ratio {tex} outside 0.7-1.4"
    );
    // Shadows: on the shadow-only pixels (in the true shadow, outside every footprint) the
    // result is no worse than the darkened input. The report used to score occluders ∪
    // shadows together, where the occluders' gain hid that shadows alone barely improve:
    // they are inpainted as occluders today (measured 13.1 dB against 12.1 dB before;
    // issue 16 asks ≥ 22 dB by relighting them).
    let ps_before = num(&s, "regions.shadows.results.before.color_psnr_db");
    let ps_inp = num(&s, "regions.shadows.results.ours.color_psnr_db");
    assert!(
        ps_inp > ps_before + 0.5,
        "shadow region PSNR {ps_inp} vs before {ps_before}"
    );

    // Both output meshes are valid glTF.
    for glb in ["remeshed.glb", "baked.glb"] {
        if let Some(r) = validate_gltf(&d.join(glb)) {
            assert_eq!(r["numErrors"], 0, "{glb}: {r:#}");
        }
    }
    // The report has its pictures.
    for f in [
        "collage.png",
        "height-change.png",
        "masks.png",
        "wireframe.png",
        "index.html",
    ] {
        assert!(d.join("report").join(f).is_file(), "report/{f} missing");
    }
}
