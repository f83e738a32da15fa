//! Damaged implicit tilesets (3D Tiles 1.1 implicit tiling) through bev-render: subtree
//! files truncated, with a wrong magic, a bitstream shorter than its tiles, a bufferView
//! outside its buffer, a missing child subtree, bad JSON, and a bad `implicitTiling`.

use super::*;

/// A binary subtree's JSON chunk edited by `f` (the binary chunk kept).
fn edit_subtree(p: &Path, f: impl FnOnce(&mut Value)) {
    let b = std::fs::read(p).unwrap();
    let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap()) as usize;
    let (jl, bl) = (u64_at(8), u64_at(16));
    let mut j: Value = serde_json::from_slice(&b[24..24 + jl]).unwrap();
    f(&mut j);
    let mut js = j.to_string().into_bytes();
    while !js.len().is_multiple_of(8) {
        js.push(b' ');
    }
    let mut out = b"subt".to_vec();
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&(js.len() as u64).to_le_bytes());
    out.extend_from_slice(&(bl as u64).to_le_bytes());
    out.extend_from_slice(&js);
    out.extend_from_slice(&b[24 + jl..24 + jl + bl]);
    std::fs::write(p, out).unwrap();
}

#[test]
fn implicit_subtrees() {
    let tmp = tempfile::tempdir().unwrap();
    let make = |out: &Path, extra: &[&str]| {
        run_ok(
            Command::new(bin("gen-scene"))
                .args(["tileset", "--preset", "test", "--leaves", "4"])
                .args(["--implicit", "quadtree", "--out"])
                .arg(out)
                .args(extra),
        );
    };
    let (bin_base, json_base) = (tmp.path().join("binary"), tmp.path().join("json"));
    make(&bin_base, &[]);
    make(&json_base, &["--json-subtrees"]);
    let root = |d: &Path| d.join("t/subtrees/0/0/0.subtree");
    let child = |d: &Path| d.join("t/subtrees/2/1/0.subtree");
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, bool, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "root subtree truncated",
            false,
            Box::new(move |d| half(&root(d))),
            &["0/0/0.subtree", "truncated subtree"],
        ),
        (
            "root subtree cut inside its header",
            false,
            Box::new(move |d| std::fs::write(root(d), b"subt\x01\0\0\0").unwrap()),
            &["0/0/0.subtree", "truncated subtree"],
        ),
        (
            "subtree wrong magic",
            false,
            Box::new(move |d| std::fs::write(child(d), b"glTF\x02\0\0\0....").unwrap()),
            &["2/1/0.subtree", "magic"],
        ),
        (
            "subtree zero-length",
            false,
            Box::new(move |d| std::fs::write(child(d), b"").unwrap()),
            &["2/1/0.subtree", "magic"],
        ),
        (
            "child subtree missing",
            false,
            Box::new(move |d| std::fs::remove_file(child(d)).unwrap()),
            &["2/1/0.subtree"],
        ),
        (
            "bitstream too short",
            false,
            Box::new(move |d| {
                edit_subtree(&root(d), |j| j["bufferViews"][0]["byteLength"] = json!(0))
            }),
            &["0/0/0.subtree", "too short"],
        ),
        (
            "bufferView outside its buffer",
            false,
            Box::new(move |d| {
                edit_subtree(&root(d), |j| {
                    j["bufferViews"][0]["byteOffset"] = json!(1u64 << 40)
                })
            }),
            &["0/0/0.subtree", "outside buffer"],
        ),
        (
            "availability neither bitstream nor constant",
            false,
            Box::new(move |d| {
                edit_subtree(&root(d), |j| j["childSubtreeAvailability"] = json!({}))
            }),
            &["0/0/0.subtree", "childSubtreeAvailability"],
        ),
        (
            "root tile not available",
            false,
            Box::new(move |d| {
                edit_subtree(&root(d), |j| {
                    j["tileAvailability"] = json!({ "constant": 0, "availableCount": 0 })
                })
            }),
            &[
                "tileset.json",
                "0/0/0.subtree",
                "root tile is not available",
            ],
        ),
        (
            "JSON subtree truncated",
            true,
            Box::new(move |d| half(&d.join("t/subtrees/0/0/0.json"))),
            &["0/0/0.json", "bad JSON"],
        ),
        (
            "JSON subtree's buffer missing",
            true,
            Box::new(move |d| std::fs::remove_file(d.join("t/subtrees/0/0/0.bin")).unwrap()),
            &["0/0/0.bin"],
        ),
        (
            "subdivisionScheme unknown",
            false,
            Box::new(move |d| {
                edit_json(&d.join("t/tileset.json"), |j| {
                    j["root"]["implicitTiling"]["subdivisionScheme"] = json!("BINARY")
                })
            }),
            &["tileset.json", "subdivisionScheme"],
        ),
        (
            "a content file missing",
            false,
            Box::new(move |d| std::fs::remove_file(d.join("t/content/2/3/1.glb")).unwrap()),
            &["content/2/3/1.glb"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, json_subtrees, f, exp)) in list.iter().enumerate() {
        let d = tmp.path().join(format!("case{n:02}"));
        std::fs::create_dir_all(&d).unwrap();
        copy_dir(
            if *json_subtrees {
                &json_base
            } else {
                &bin_base
            },
            &d.join("t"),
        );
        f(&d);
        rows.push(Outcome {
            reader: "implicit tileset (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, "t/tileset.json", exp),
        });
    }
    report(rows);
}
