#!/usr/bin/env python3
"""Peers of the `inpaint` stage, for benchmarks and reference figures.

    pip install rasterio opencv-python-headless pypatchmatch

Modes (raw little-endian files, row-major, so the Rust side needs no extra codec):
  fillnodata W H HEIGHT.f32 MASK.u8 OUT.f32   GDAL FillNodata (rasterio.fill.fillnodata)
  telea      W H RGB.u8 MASK.u8 OUT.u8        OpenCV cv2.inpaint, INPAINT_TELEA, radius 5
  patchmatch W H RGB.u8 MASK.u8 OUT.u8        PyPatchMatch patch_match.inpaint, 7x7 patches
  autzen-trim DATA_DIR                        GDAL FillNodata on the DSM where dsm-dtm > 2 ft,
                                              RMSE/MAE against the DTM inside the mask (feet)
MASK: 1 byte per pixel, nonzero = fill. Each mode prints one JSON line on stdout with the
seconds spent in the peer call itself. A missing module prints {"skipped": "..."} and exits 0.
Options: --max-search N (fillnodata, default 200 px), --smoothing N (default 0),
--repeat N (fillnodata: run N times on fresh copies, report the fastest; default 1).
"""
import json
import sys
import time


def skip(why):
    print(json.dumps({"skipped": why}))
    sys.exit(0)


def opt(name, default):
    if name in sys.argv:
        i = sys.argv.index(name)
        v = sys.argv[i + 1]
        del sys.argv[i : i + 2]
        return int(v)
    return default


def main():
    max_search = opt("--max-search", 200)
    smoothing = opt("--smoothing", 0)
    repeat = max(1, opt("--repeat", 1))
    try:
        import numpy as np
    except ImportError:
        skip("numpy is not installed")
    mode = sys.argv[1]
    if mode == "autzen-trim":
        try:
            import rasterio
            from rasterio.fill import fillnodata
        except ImportError:
            skip("rasterio is not installed (pip install rasterio)")
        d = sys.argv[2]
        dsm = rasterio.open(f"{d}/autzen_trim_dsm.tif").read(1).astype(np.float32)
        dtm = rasterio.open(f"{d}/autzen_trim_dtm.tif").read(1).astype(np.float32)
        mask = (dsm - dtm) > 2.0
        t = time.perf_counter()
        out = fillnodata(dsm.copy(), mask=(~mask).astype(np.uint8), max_search_distance=max_search,
                         smoothing_iterations=smoothing)
        dt = time.perf_counter() - t
        err = (out - dtm)[mask]
        print(json.dumps({"peer": "gdal-fillnodata", "seconds": dt, "masked": int(mask.sum()),
                          "rmse_ft": float(np.sqrt(np.mean(err ** 2))),
                          "mae_ft": float(np.mean(np.abs(err))),
                          "max_search": max_search, "smoothing": smoothing}))
        return
    w, h = int(sys.argv[2]), int(sys.argv[3])
    mask = np.fromfile(sys.argv[5], dtype=np.uint8).reshape(h, w)
    out_path = sys.argv[6]
    if mode == "fillnodata":
        try:
            from rasterio.fill import fillnodata
        except ImportError:
            skip("rasterio is not installed (pip install rasterio)")
        z = np.fromfile(sys.argv[4], dtype="<f4").reshape(h, w)
        dt = float("inf")
        for _ in range(repeat):
            src, valid = z.copy(), (mask == 0).astype(np.uint8)
            t = time.perf_counter()
            out = fillnodata(src, mask=valid, max_search_distance=max_search,
                             smoothing_iterations=smoothing)
            dt = min(dt, time.perf_counter() - t)
        out.astype("<f4").tofile(out_path)
        print(json.dumps({"peer": "gdal-fillnodata", "seconds": dt}))
        return
    rgb = np.fromfile(sys.argv[4], dtype=np.uint8).reshape(h, w, 3)
    if mode == "telea":
        try:
            import cv2
        except ImportError:
            skip("cv2 is not installed (pip install opencv-python-headless)")
        t = time.perf_counter()
        out = cv2.inpaint(np.ascontiguousarray(rgb), (mask > 0).astype(np.uint8) * 255, 5,
                          cv2.INPAINT_TELEA)
        dt = time.perf_counter() - t
    elif mode == "patchmatch":
        try:
            from patchmatch import patch_match  # pypatchmatch >= 2
        except Exception:
            try:
                from patch_match import patch_match  # older layout
            except Exception as e:  # the module loads a shared library at import
                skip(f"pypatchmatch is not usable ({e})")
        t = time.perf_counter()
        out = patch_match.inpaint(np.ascontiguousarray(rgb), (mask > 0).astype(np.uint8) * 255,
                                  patch_size=7)
        dt = time.perf_counter() - t
    else:
        sys.exit(f"unknown mode {mode}")
    np.ascontiguousarray(out, dtype=np.uint8).tofile(out_path)
    print(json.dumps({"peer": mode, "seconds": dt}))


if __name__ == "__main__":
    main()
