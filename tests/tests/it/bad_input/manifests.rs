//! Damaged scene and stage manifests: every stage that reads them refuses in one line.

use super::*;

#[test]
fn scene_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let m = |d: &Path| d.join("scene/manifest.json");
    let outside = tmp.path().join("outside.png");
    std::fs::copy(base().join("scene/color/r000c000.png"), &outside).unwrap();
    let list: Vec<Damage> = vec![
        ("truncated", Box::new(move |d| half(&m(d)))),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(m(d), b"").unwrap()),
        ),
        (
            "wrong magic (a PNG)",
            Box::new(move |d| std::fs::write(m(d), png_header(4, 4)).unwrap()),
        ),
        (
            "absurd patch_size (100000)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["grid"]["patch_size"] = json!(100_000);
                    for p in v["patches"].as_array_mut().unwrap() {
                        p["width"] = json!(100_000);
                        p["height"] = json!(100_000);
                    }
                })
            }),
        ),
        (
            "absurd grid (65536×65536 patches)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["grid"]["rows"] = json!(65536);
                    v["grid"]["cols"] = json!(65536);
                })
            }),
        ),
        (
            "Inf gsd (1e999)",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                let s = s.replacen("\"gsd\": 0.5", "\"gsd\": 1e999", 1);
                std::fs::write(m(d), s).unwrap()
            }),
        ),
        (
            "NaN literal",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                std::fs::write(m(d), s.replacen("\"gsd\": 0.5", "\"gsd\": NaN", 1)).unwrap()
            }),
        ),
        (
            "negative gsd",
            Box::new(move |d| edit_json(&m(d), |v| v["grid"]["gsd"] = json!(-0.5))),
        ),
        (
            "height_min > height_max",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["height_min"] = json!(10.0);
                    v["height_max"] = json!(-10.0);
                })
            }),
        ),
        (
            "wrong count (view matrix of 15 numbers)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["view"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "patch missing from the list",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "absolute path /etc/passwd",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["color"] = json!("/etc/passwd")
                })
            }),
        ),
        (
            "`..` path",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["color"] = json!("../outside.png")
                })
            }),
        ),
        (
            "file symlinked outside",
            Box::new(move |d| symlink(&outside, &d.join("scene/color/r000c000.png"))),
        ),
        (
            "folder symlinked outside",
            Box::new(move |d| {
                let c = d.join("scene/color");
                std::fs::rename(&c, d.join("color-moved")).unwrap();
                symlink(&d.join("color-moved"), &c);
            }),
        ),
        (
            "other contract version (2)",
            Box::new(move |d| edit_json(&m(d), |v| v["version"] = json!(2))),
        ),
    ];
    let expect: &[&[&str]] = &[
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "patch_size"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "gsd"],
        &["manifest.json", "height_min"],
        &["manifest.json"],
        &["manifest.json", "patches"],
        &["/etc/passwd", "absolute"],
        &["..", "escapes"],
        &["symlink"],
        &["symlink"],
        &["version"],
    ];
    let mut rows = vec![];
    for (n, ((what, f), exp)) in list.iter().zip(expect).enumerate() {
        let d = case(tmp.path(), n, &["scene"]);
        f(&d);
        rows.push(Outcome {
            reader: "scene manifest (segment)",
            damage: what.to_string(),
            result: run_segment(&d, exp),
        });
    }
    report(rows);
}

#[test]
fn stage_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let m = |d: &Path| d.join("masks/manifest.json");
    let outside = tmp.path().join("outside.png");
    std::fs::copy(
        base()
            .join("masks")
            .join(first_file(&base().join("masks"), "mask")),
        &outside,
    )
    .unwrap();
    let mask_rel = first_file(&base().join("masks"), "mask");
    let mask_rel2 = mask_rel.clone();
    let list: Vec<Damage> = vec![
        ("truncated", Box::new(move |d| half(&m(d)))),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(m(d), b"").unwrap()),
        ),
        (
            "wrong magic (a PNG)",
            Box::new(move |d| std::fs::write(m(d), png_header(4, 4)).unwrap()),
        ),
        (
            "Inf version (1e999)",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                std::fs::write(m(d), s.replacen("\"version\": 1", "\"version\": 1e999", 1)).unwrap()
            }),
        ),
        (
            "wrong kind",
            Box::new(move |d| edit_json(&m(d), |v| v["kind"] = json!("inpainted"))),
        ),
        (
            "a scene patch missing",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "patch id `../x`",
            Box::new(move |d| edit_json(&m(d), |v| v["patches"][0]["id"] = json!("../x"))),
        ),
        (
            "absolute path /etc/passwd",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["mask"] = json!("/etc/passwd")
                })
            }),
        ),
        (
            "`..` path",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["mask"] = json!("../outside.png")
                })
            }),
        ),
        (
            "file symlinked outside",
            Box::new(move |d| symlink(&outside, &d.join("masks").join(&mask_rel))),
        ),
        (
            "file missing",
            Box::new(move |d| std::fs::remove_file(d.join("masks").join(&mask_rel2)).unwrap()),
        ),
    ];
    let expect: &[&[&str]] = &[
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "kind"],
        &["manifest.json"],
        &["manifest.json", "../x"],
        &["/etc/passwd", "absolute"],
        &["..", "escapes"],
        &["symlink"],
        &[".png"],
    ];
    let mut rows = vec![];
    for (n, ((what, f), exp)) in list.iter().zip(expect).enumerate() {
        let d = case(tmp.path(), n, &["scene", "masks"]);
        f(&d);
        rows.push(Outcome {
            reader: "stage manifest (inpaint --masks)",
            damage: what.to_string(),
            result: run_inpaint(&d, exp),
        });
    }
    report(rows);
}
