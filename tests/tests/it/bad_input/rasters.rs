//! Damaged rasters (PNG, EXR, TIFF) and ONNX models through the stages that read them.

use super::*;

#[test]
fn png_rasters() {
    let tmp = tempfile::tempdir().unwrap();
    let color = first_file(&base().join("scene"), "color");
    let mask = first_file(&base().join("masks"), "mask");
    let color = move |d: &Path| d.join("scene").join(&color);
    let mask = move |d: &Path| d.join("masks").join(&mask);
    let (c1, c2, c3, c4, c5, c6) = (
        color.clone(),
        color.clone(),
        color.clone(),
        color.clone(),
        color.clone(),
        color,
    );
    let (m1, m2, m3) = (mask.clone(), mask.clone(), mask);
    // (what, damage, run inpaint (mask) rather than segment (color), expected)
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, bool, &[&str])> = vec![
        (
            "color truncated",
            Box::new(move |d| half(&c1(d))),
            false,
            &[".png"],
        ),
        (
            "color zero-length",
            Box::new(move |d| std::fs::write(c2(d), b"").unwrap()),
            false,
            &[".png"],
        ),
        (
            "color wrong magic (an EXR)",
            Box::new(move |d| {
                let h = first_file(&d.join("scene"), "height");
                std::fs::copy(d.join("scene").join(h), c3(d))
                    .map(|_| ())
                    .unwrap()
            }),
            false,
            &[".png"],
        ),
        (
            "color header claims 100000²",
            Box::new(move |d| std::fs::write(c4(d), png_header(100_000, 100_000)).unwrap()),
            false,
            &[".png", "limit"],
        ),
        (
            "color of the wrong size (16²)",
            Box::new(move |d| raster::write_png(&c5(d), &RgbImage::new(16, 16)).unwrap()),
            false,
            &["r000c000", ".png", "16×16", "32×32"],
        ),
        (
            "color with 16-bit gray channels",
            Box::new(move |d| {
                raster::write_png(&c6(d), &raster::Gray16Image::new(32, 32)).unwrap()
            }),
            false,
            &[
                ACCEPTED,
                "documented: color is converted to RGB8 (gray expanded, alpha dropped)",
            ],
        ),
        (
            "mask truncated",
            Box::new(move |d| half(&m1(d))),
            true,
            &[".png"],
        ),
        (
            "mask with 3 channels (RGB)",
            Box::new(move |d| raster::write_png(&m2(d), &RgbImage::new(32, 32)).unwrap()),
            true,
            &[".png", "gray"],
        ),
        (
            "mask of the wrong size (16²)",
            Box::new(move |d| {
                raster::write_png(&m3(d), &GrayImage::from_pixel(16, 16, Luma([255]))).unwrap()
            }),
            true,
            &[".png"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, inp, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["scene", "masks"]);
        f(&d);
        let (reader, result) = if *inp {
            ("PNG (inpaint: mask)", run_inpaint(&d, exp))
        } else {
            ("PNG (segment: color)", run_segment(&d, exp))
        };
        rows.push(Outcome {
            reader,
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}

fn write_exr_channels(path: &Path, names: &[&str], w: usize, h: usize) {
    use exr::prelude::*;
    let chans: Vec<AnyChannel<FlatSamples>> = names
        .iter()
        .map(|n| AnyChannel::new(*n, FlatSamples::F32(vec![1.0; w * h])))
        .collect();
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("x"),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(SmallVec::from_vec(chans)),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

#[test]
fn exr_rasters() {
    let tmp = tempfile::tempdir().unwrap();
    let rel = first_file(&base().join("scene"), "height");
    let hp = move |d: &Path| d.join("scene").join(&rel);
    let h: Vec<_> = (0..9).map(|_| hp.clone()).collect();
    let with_inf = |v: f32| {
        let mut hm = HeightMap::new(32, 32, 0.5);
        for i in 0..32 * 32 {
            if i % 7 == 0 {
                hm.data[i] = v;
            }
        }
        hm
    };
    let (inf, ninf) = (with_inf(f32::INFINITY), with_inf(f32::NEG_INFINITY));
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated",
            Box::new({
                let h = h[0].clone();
                move |d| half(&h(d))
            }),
            &[".exr"],
        ),
        (
            "zero-length",
            Box::new({
                let h = h[1].clone();
                move |d| std::fs::write(h(d), b"").unwrap()
            }),
            &[".exr"],
        ),
        (
            "wrong magic (a PNG)",
            Box::new({
                let h = h[2].clone();
                move |d| std::fs::write(h(d), png_header(32, 32)).unwrap()
            }),
            &[".exr"],
        ),
        (
            "header claims 100000²",
            Box::new({
                let h = h[3].clone();
                move |d| {
                    let b = std::fs::read(h(d)).unwrap();
                    std::fs::write(h(d), exr_with_size(&b, 100_000, 100_000)).unwrap()
                }
            }),
            &[".exr", "limit"],
        ),
        (
            "+Inf heights",
            Box::new({
                let h = h[4].clone();
                move |d| raster::write_exr(&h(d), &inf).unwrap()
            }),
            &[".exr", "infinite"],
        ),
        (
            "−Inf heights",
            Box::new({
                let h = h[5].clone();
                move |d| raster::write_exr(&h(d), &ninf).unwrap()
            }),
            &[".exr", "infinite"],
        ),
        (
            "wrong channel count (A, B)",
            Box::new({
                let h = h[6].clone();
                move |d| write_exr_channels(&h(d), &["A", "B"], 32, 32)
            }),
            &[".exr", "channel"],
        ),
        (
            "wrong size (16²)",
            Box::new({
                let h = h[7].clone();
                move |d| raster::write_exr(&h(d), &HeightMap::new(16, 16, 1.0)).unwrap()
            }),
            &[".exr"],
        ),
        (
            "file missing",
            Box::new({
                let h = h[8].clone();
                move |d| std::fs::remove_file(h(d)).unwrap()
            }),
            &[".exr"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["scene"]);
        f(&d);
        rows.push(Outcome {
            reader: "EXR (segment: height)",
            damage: what.to_string(),
            result: run_segment(&d, exp),
        });
    }
    report(rows);
}

/// No stage reads height16 TIFFs (they are for people and external tools), so the TIFF
/// reader is checked through the library: every case must be an `Err` naming the file.
#[test]
fn tiff_rasters_through_the_library() {
    use tiff::encoder::{TiffEncoder, colortype};
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.tif");
    raster::write_tiff16(&good, &raster::Gray16Image::new(32, 32)).unwrap();
    let good_bytes = std::fs::read(&good).unwrap();
    type Enc<'a> = TiffEncoder<&'a mut std::io::Cursor<Vec<u8>>>;
    let encode = |f: &dyn Fn(&mut Enc)| {
        let mut c = std::io::Cursor::new(vec![]);
        let mut e = TiffEncoder::new(&mut c).unwrap();
        f(&mut e);
        c.into_inner()
    };
    let rgb16 = encode(&|e| {
        e.write_image::<colortype::RGB16>(32, 32, &[0u16; 32 * 32 * 3])
            .unwrap()
    });
    let gray8 = encode(&|e| {
        e.write_image::<colortype::Gray8>(32, 32, &[0u8; 32 * 32])
            .unwrap()
    });
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", good_bytes[..good_bytes.len() / 2].to_vec(), ""),
        ("zero-length", vec![], ""),
        ("wrong magic (a PNG)", png_header(32, 32), ""),
        (
            "header claims 65535²",
            tiff_with_size(&good_bytes, 65535),
            "",
        ),
        ("wrong channel count (RGB16)", rgb16, "single-channel"),
        ("wrong sample type (Gray8)", gray8, "single-channel"),
    ];
    let mut rows = vec![];
    for (what, bytes, want) in cases {
        let p = tmp.path().join("h.tif");
        std::fs::write(&p, &bytes).unwrap();
        let result = match std::panic::catch_unwind(|| raster::read_tiff16(&p)) {
            Err(_) => Err("panic".to_string()),
            Ok(Ok(_)) => Err("accepted".to_string()),
            Ok(Err(e)) => {
                let m = e.to_string();
                if m.contains("h.tif") && m.contains(want) && !m.contains('\n') {
                    Ok(m.replace(&format!("{}/", tmp.path().display()), ""))
                } else {
                    Err(format!("unclear: {m}"))
                }
            }
        };
        rows.push(Outcome {
            reader: "TIFF (library read_tiff16)",
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}

#[test]
fn onnx_models() {
    let model = base().join("model.onnx");
    if !model.is_file() {
        let why = std::fs::read_to_string(base().join("model.why")).unwrap_or_default();
        deocclude::testkit::skip_current(&format!("no ONNX model: {}", why.trim()));
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // The valid model is accepted: the refusals below are about the damage.
    let ok = tmp.path().join("ok");
    run_ok(
        stage("segment")
            .arg("--scene")
            .arg(base().join("scene"))
            .arg("--out")
            .arg(&ok)
            .args(["--backend", "onnx", "--model"])
            .arg(&model),
    );
    let bytes = std::fs::read(&model).unwrap();
    let huge = tmp.path().join("huge.onnx");
    let four = tmp.path().join("four.onnx");
    let built = make_onnx(&huge, &[1, 3, 102_400, 102_400]).is_none()
        && make_onnx(&four, &[1, 4, 64, 64]).is_none();
    assert!(built, "could build the base model but not its variants");
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("truncated", bytes[..bytes.len() / 2].to_vec(), &["m.onnx"]),
        ("zero-length", vec![], &["m.onnx", "empty"]),
        ("wrong magic (a PNG)", png_header(4, 4), &["m.onnx"]),
        (
            "absurd input (1×3×102400×102400)",
            std::fs::read(&huge).unwrap(),
            &["m.onnx", "limit"],
        ),
        (
            "wrong channel count (1×4×64×64 input)",
            std::fs::read(&four).unwrap(),
            &["m.onnx"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, b, exp)) in cases.into_iter().enumerate() {
        let d = tmp.path().join(format!("case{n}"));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("m.onnx"), b).unwrap();
        let (s, o, m) = (base().join("scene"), d.join("out"), d.join("m.onnx"));
        let result = refusal(
            "segment",
            &[
                os("--scene"),
                os(&s),
                os("--out"),
                os(&o),
                os("--backend"),
                os("onnx"),
                os("--model"),
                os(&m),
            ],
            &o,
            exp,
        );
        rows.push(Outcome {
            reader: "ONNX (segment --model)",
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}
