#!/usr/bin/env python3
"""Self-check of the example external tools, no pytest needed:

    python3 examples/selfcheck.py [--keep DIR]

Writes a tiny scene folder by hand (3×2 patches of 64² pixels with 50 % overlap over a
sloped quay, a 1.5 m tall red "container" standing across a patch overlap, and the same
scene without it as the truth), then runs both tools as a pipeline would (as subprocesses,
with extra flags meant for our own stages) and checks, with known truth:

  - drawn_masks_segment: per-patch drawings in mixed color modes (RGBA on transparent,
    JPEG white on black, 16-bit gray) and a whole-scene drawing at half scale give exactly
    the drawn footprint, Gray8 0/255, identical in overlapping patches; bad drawings fail
    with one error line and leave no output;
  - opencv_inpaint: heights under the mask match the clean plane (harmonic fill reproduces
    a plane: max error < 1 mm), the red is gone, pixels outside the masks are bit-identical
    to the scene, overlapping patches agree, metrics.json has the truth figures; a damaged
    mask fails with one error line and leaves the previous output untouched.

Ends with `N passed, N failed`; exit status 0 only when nothing failed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import exr  # noqa: E402

PS, STEP, COLS, ROWS, GSD = 64, 32, 3, 2, 0.1
GW, GH = (COLS - 1) * STEP + PS, (ROWS - 1) * STEP + PS  # 128 × 96
X0, Y0 = 0.0, GH * GSD
BOX = (52, 70, 20, 44)  # global columns c0:c1, rows r0:r1 (straddles patches)


def plane(gc, gr):
    return 2.0 + 0.013 * gc - 0.021 * gr


def ortho(s, near, far):
    h = s / 2
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = 1 / h
    m[2, 2] = -2 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    m[3, 3] = 1
    return m


def write_scene(d: Path, with_box: bool):
    gr, gc = np.mgrid[0:GH, 0:GW].astype(np.float64)
    height = plane(gc, gr)
    rng = np.random.default_rng(7)
    base = 110 + 25 * np.sin(gc / 3.0)[..., None] * np.array([1.0, 0.9, 0.7]) + rng.normal(0, 6, (GH, GW, 3))
    color = np.clip(base, 0, 255).astype(np.uint8)  # BGR
    if with_box:
        c0, c1, r0, r1 = BOX
        height[r0:r1, c0:c1] += 1.5
        color[r0:r1, c0:c1] = (30, 30, 200)
    height = height.astype(np.float32)
    hmin, hmax = float(height.min()), float(height.max())
    # height16/ and coverage/ are optional in the contract (no stage reads them): an external
    # renderer such as this one leaves them out.
    for sub in ("color", "height"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    eye_z = hmax + 10
    near, far = 1.0, eye_z - hmin + 1.0
    patches = []
    for row in range(ROWS):
        for col in range(COLS):
            pid = f"r{row:03d}c{col:03d}"
            ox, oy = col * STEP, row * STEP
            win = (slice(oy, oy + PS), slice(ox, ox + PS))
            cv2.imwrite(str(d / "color" / f"{pid}.png"), color[win])
            exr.write_exr(str(d / "height" / f"{pid}.exr"), height[win])
            px0, py0 = X0 + ox * GSD, Y0 - oy * GSD
            cx, cy = px0 + PS * GSD / 2, py0 - PS * GSD / 2
            view = np.eye(4)
            view[:3, 3] = (-cx, -cy, -eye_z)
            patches.append(
                {
                    "id": pid, "row": row, "col": col, "x0": px0, "y0": py0, "width": PS, "height": PS,
                    "view": view.T.ravel().tolist(), "projection": ortho(PS * GSD, near, far).T.ravel().tolist(),
                    "files": {"color": f"color/{pid}.png", "height": f"height/{pid}.exr"},
                }
            )
    manifest = {
        "version": 1, "tool": {"name": "selfcheck", "version": "0"},
        "source": {"path": "synthetic", "sha256": "0" * 64, "format": "glb", "up_axis": "y"},
        "origin": [0.0, 0.0, 0.0],
        "bounds": {"min_x": X0, "min_y": 0.0, "max_x": X0 + GW * GSD, "max_y": Y0},
        "grid": {"x0": X0, "y0": Y0, "gsd": GSD, "patch_size": PS, "step": STEP, "cols": COLS, "rows": ROWS},
        "height_min": hmin, "height_max": hmax, "eye_z": eye_z, "near": near, "far": far,
        "patches": patches,
    }
    (d / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return color, height


def run_tool(script, *args):
    p = subprocess.run([sys.executable, str(HERE / script), *map(str, args)], capture_output=True, text=True)
    return p.returncode, p.stderr


class Checks:
    def __init__(self):
        self.passed = self.failed = 0

    def __call__(self, ok, what):
        if ok:
            self.passed += 1
        else:
            self.failed += 1
        print(f"{'ok' if ok else 'FAIL'} - {what}")
        return ok


def masks_global(d: Path):
    m = json.loads((d / "manifest.json").read_text())
    g = np.zeros((GH, GW), dtype=np.int32)
    cover = np.zeros((GH, GW), dtype=np.int32)
    consistent, binary = True, True
    for e in m["patches"]:
        row, col = int(e["id"][1:4]), int(e["id"][5:8])
        img = cv2.imread(str(d / e["files"]["mask"]), cv2.IMREAD_UNCHANGED)
        binary &= img.ndim == 2 and img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
        win = (slice(row * STEP, row * STEP + PS), slice(col * STEP, col * STEP + PS))
        seen = cover[win] > 0
        consistent &= bool(np.all((g[win][seen] > 0) == (img[seen] > 0)))
        g[win] = np.maximum(g[win], img)
        cover[win] += 1
    return m, g > 0, consistent, binary


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="deocclude-examples-")) if a.keep is None else a.keep
    tmp.mkdir(parents=True, exist_ok=True)
    check = Checks()
    try:
        scene, truth = tmp / "scene", tmp / "truth"
        color, height = write_scene(scene, True)
        _, clean_height = write_scene(truth, False)
        c0, c1, r0, r1 = BOX
        want = np.zeros((GH, GW), dtype=bool)
        want[r0 - 1 : r1 + 1, c0 - 1 : c1 + 1] = True  # footprint + 1 px, as a user would draw

        # --- per-patch drawings in mixed color modes
        drawn = tmp / "drawn"
        drawn.mkdir()
        for row in range(ROWS):
            for col in range(COLS):
                pid = f"r{row:03d}c{col:03d}"
                win = (slice(row * STEP, row * STEP + PS), slice(col * STEP, col * STEP + PS))
                m = want[win]
                if not m.any():
                    continue
                if (row, col) == (0, 1):  # RGBA: red strokes on transparent
                    img = np.zeros((PS, PS, 4), np.uint8)
                    img[m] = (0, 0, 255, 255)
                    img[~m, :3] = 255  # white but transparent: must be ignored
                    cv2.imwrite(str(drawn / f"{pid}.png"), img)
                elif (row, col) == (1, 1):  # 16-bit gray
                    cv2.imwrite(str(drawn / f"{pid}.png"), (m * 65535).astype(np.uint16))
                else:  # JPEG, white on black (lossy: the threshold absorbs the ringing)
                    cv2.imwrite(str(drawn / f"{pid}.jpg"), (m * 255).astype(np.uint8))
        masks = tmp / "masks"
        rc, err = run_tool("drawn_masks_segment.py", "--drawn", drawn, "--scene", scene, "--out", masks,
                           "--backend", "height", "--jobs", "2")
        check(rc == 0, f"segmenter runs on per-patch drawings with foreign flags (rc {rc}) {err.strip()[-200:]}")
        if rc == 0:
            m, g, consistent, binary = masks_global(masks)
            check(m["kind"] == "masks" and m["version"] == 1 and len(m["patches"]) == ROWS * COLS
                  and all("mask" in e["files"] for e in m["patches"]), "masks manifest: kind, version, every patch, key mask")
            check(binary, "masks are Gray8 with values 0/255 only")
            check(consistent, "overlapping patches have identical masks")
            check(np.array_equal(g, want), f"mask equals the drawn footprint ({int(g.sum())} px, want {int(want.sum())}; "
                  f"{int((g ^ want).sum())} differ)")
            check(not any(p.name.startswith(".") for p in tmp.iterdir()), "no staging folder left behind")

        # --- a whole-scene drawing at half scale, over the template
        tpl = tmp / "template.png"
        rc, _ = run_tool("drawn_masks_segment.py", "--scene", scene, "--template", tpl)
        t = cv2.imread(str(tpl)) if rc == 0 else None
        check(t is not None and t.shape == (GH, GW, 3) and np.array_equal(t, color),
              "template is the whole-scene color on the global lattice")
        half = np.zeros((GH // 2, GW // 2, 4), np.uint8)
        half[(r0 - 2) // 2 : (r1 + 2) // 2, (c0 - 2) // 2 : (c1 + 2) // 2] = (255, 255, 0, 255)
        cv2.imwrite(str(tmp / "global.png"), half)
        masks_g = tmp / "masks-global"
        rc, err = run_tool("drawn_masks_segment.py", "--drawn-global", tmp / "global.png", "--scene", scene, "--out", masks_g)
        if check(rc == 0, f"segmenter runs on a half-scale whole-scene drawing (rc {rc}) {err.strip()[-200:]}"):
            _, g2, consistent2, _ = masks_global(masks_g)
            w2 = np.zeros_like(want)
            w2[r0 - 2 : r1 + 2, c0 - 2 : c1 + 2] = True
            check(np.array_equal(g2, w2) and consistent2, f"whole-scene mask equals the drawing ({int((g2 ^ w2).sum())} px differ)")

        # --- segmenter refuses bad drawings
        bad = tmp / "bad-drawn"
        bad.mkdir()
        cv2.imwrite(str(bad / "r000c000.png"), np.zeros((PS, PS + 1), np.uint8))
        rc, err = run_tool("drawn_masks_segment.py", "--drawn", bad, "--scene", scene, "--out", tmp / "masks-bad")
        check(rc == 1 and err.count("\n") == 1 and "r000c000.png" in err and "64×64" in err
              and not (tmp / "masks-bad").exists(), f"wrong-size drawing: one error line, no output: {err.strip()}")
        os.remove(bad / "r000c000.png")
        cv2.imwrite(str(bad / "r009c009.png"), np.zeros((PS, PS), np.uint8))
        rc, err = run_tool("drawn_masks_segment.py", "--drawn", bad, "--scene", scene, "--out", tmp / "masks-bad")
        check(rc == 1 and "r009c009" in err, f"drawing for an unknown patch is refused: {err.strip()}")

        # --- the inpainter on the segmenter's masks
        out = tmp / "inpainted"
        rc, err = run_tool("opencv_inpaint.py", "--scene", scene, "--masks", masks, "--out", out,
                           "--truth", truth, "--color-method", "patchmatch", "--jobs", "2")
        check(rc == 0, f"inpainter runs with foreign flags (rc {rc}) {err.strip()[-300:]}")
        if rc == 0:
            m = json.loads((out / "manifest.json").read_text())
            check(m["kind"] == "inpainted" and len(m["patches"]) == ROWS * COLS
                  and all({"color", "height"} <= set(e["files"]) for e in m["patches"]),
                  "inpainted manifest: kind, every patch, keys color and height")
            worst_h, outside_same, red_left, agree = 0.0, True, 0, True
            gh = np.full((GH, GW), np.nan)
            gcol = np.zeros((GH, GW, 3), np.int32) - 1
            for e in m["patches"]:
                row, col = int(e["id"][1:4]), int(e["id"][5:8])
                win = (slice(row * STEP, row * STEP + PS), slice(col * STEP, col * STEP + PS))
                c = cv2.imread(str(out / e["files"]["color"]), cv2.IMREAD_UNCHANGED)
                h = exr.read_exr(str(out / e["files"]["height"]))
                mk = want[win]
                outside_same &= c.shape == (PS, PS, 3) and np.array_equal(c[~mk], color[win][~mk])
                outside_same &= np.array_equal(h[~mk].view(np.uint32), height[win][~mk].view(np.uint32))
                worst_h = max(worst_h, float(np.abs(h[mk] - clean_height[win][mk]).max()))
                red_left += int(((c[..., 2].astype(int) - c[..., 0]) > 100)[mk].sum())
                prev = gh[win]
                seen = np.isfinite(prev)
                agree &= np.array_equal(prev[seen], h[seen].astype(np.float64))
                agree &= np.array_equal(gcol[win][seen], c[seen].astype(np.int32))
                gh[win], gcol[win] = h, c
            check(outside_same, "outside the masks color and height are bit-identical to the scene")
            check(worst_h < 1e-3, f"height under the mask matches the clean plane: max error {worst_h * 1000:.4f} mm < 1 mm")
            check(red_left == 0, f"no red container pixel left under the mask ({red_left})")
            check(agree, "overlapping patches agree after inpainting")
            mt = json.loads((out / "metrics.json").read_text())["mean"]
            check(mt.get("height_rmse_m", 1) < 1e-3 and mt.get("color_psnr_db", 0) > 20,
                  f"metrics.json against the truth: height RMSE {mt.get('height_rmse_m')} m, PSNR {mt.get('color_psnr_db')} dB")

            # --- a damaged mask: one error line, the previous output untouched
            before = (out / "manifest.json").read_bytes()
            dmg = tmp / "masks-damaged"
            shutil.copytree(masks, dmg)
            p = dmg / "r000c001.png"
            p.write_bytes(p.read_bytes()[:40])
            rc, err = run_tool("opencv_inpaint.py", "--scene", scene, "--masks", dmg, "--out", out)
            check(rc == 1 and err.count("\n") == 1 and err.startswith("opencv_inpaint: error:") and "r000c001.png" in err,
                  f"damaged mask: exit 1 with one line: {err.strip()}")
            check((out / "manifest.json").read_bytes() == before and not any(x.name.startswith(".inpainted") for x in tmp.iterdir()),
                  "failed run left the previous output untouched and no staging folder")
            # masks manifest missing a scene patch
            mm = json.loads((dmg / "manifest.json").read_text())
            mm["patches"] = mm["patches"][1:]
            (dmg / "manifest.json").write_text(json.dumps(mm))
            rc, err = run_tool("opencv_inpaint.py", "--scene", scene, "--masks", dmg, "--out", tmp / "x")
            check(rc == 1 and "has no entry" in err, f"masks manifest lacking a patch is refused: {err.strip()}")
    finally:
        if a.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"{check.passed} passed, {check.failed} failed")
    sys.exit(1 if check.failed else 0)


if __name__ == "__main__":
    main()
