#!/usr/bin/env python3
"""opencv_inpaint: an external inpainter for the deocclude pipeline, built on OpenCV.

It takes the place of our `inpaint` stage (same command line, same output folder):

    python3 examples/opencv_inpaint.py --scene OUT/scene --masks OUT/masks --out OUT/inpainted
    make demo INPAINT='python3 examples/opencv_inpaint.py'

What it does, honouring docs/artefacts.md:
  1. Reads the scene manifest and the masks manifest (kind "masks", key "mask"), checks
     that they agree, and assembles the patches into one global raster with the contract's
     overlap (owner) rule, so every masked region is filled once and overlapping patches
     stay consistent.
  2. Color: OpenCV's Telea inpainting (cv2.INPAINT_TELEA) on the 8-bit color, per masked
     region.
  3. Height: NOT Telea — OpenCV's inpainting is wrong on float32 input (opencv#25404).
     Heights are filled with the harmonic interpolant (the Laplace equation with the
     surrounding heights as boundary values, solved by conjugate gradients in float64):
     flat and sloped ground is reproduced exactly, and no height is invented outside the
     range of the border. NaN (no surface) next to a hole counts as no boundary.
  4. Writes inpainted/color/<id>.png (RGB8), inpainted/height/<id>.exr (one f32 channel
     "Y") and inpainted/manifest.json (kind "inpainted", keys "color" and "height") into a
     hidden staging folder renamed into place at the end. Pixels outside a patch's mask are
     copied bit for bit.

Flags the pipeline passes to our own inpainter (--color-method, --jobs, ...) are accepted
and ignored; `--truth DIR` (the demo's clean scene) adds height RMSE and color PSNR inside
the mask to inpainted/metrics.json. Bad input ends with one line `opencv_inpaint: error:
...` on stderr and exit status 1.

Requires numpy and opencv-python-headless (examples/requirements.txt).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

# OpenCV's own warnings (e.g. on a truncated PNG) would add lines to our one-line errors.
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
try:
    import cv2  # noqa: E402
except ImportError:  # pragma: no cover - message for users without OpenCV
    print("opencv_inpaint: error: OpenCV is missing: pip install -r examples/requirements.txt", file=sys.stderr)
    sys.exit(1)

import contract  # noqa: E402
import exr  # noqa: E402
from contract import ContractError  # noqa: E402

TOOL = "opencv_inpaint"
VERSION = "0.1.0"


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="opencv_inpaint.py",
        description="Inpaint color (OpenCV Telea) and height (harmonic) under the masks of a deocclude scene.",
        epilog="examples:\n"
        "  python3 examples/opencv_inpaint.py --scene out/demo/scene --masks out/demo/masks --out out/demo/inpainted\n"
        "  make demo INPAINT='python3 examples/opencv_inpaint.py'",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        # Foreign flags are ignored, so they must never be taken for abbreviations of ours.
        allow_abbrev=False,
    )
    ap.add_argument("--scene", type=Path, required=True, help="bev-render output folder")
    ap.add_argument("--masks", type=Path, required=True, help="segment output folder (kind masks)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (replaced atomically)")
    ap.add_argument("--radius", type=float, default=5.0, help="Telea neighbourhood radius in pixels (default 5)")
    ap.add_argument("--tol", type=float, default=1e-7, help="relative residual of the height solve (default 1e-7)")
    ap.add_argument("--truth", type=Path, help="clean scene with the same grid: adds error figures to metrics.json")
    ap.add_argument("--quiet", action="store_true", help="no log lines")
    args, unknown = ap.parse_known_args(argv)
    if not args.radius > 0:
        ap.error("--radius must be positive")
    if unknown and not args.quiet:
        print(f"{TOOL}: ignoring flags meant for another inpainter: {' '.join(unknown)}", file=sys.stderr)
    return args


# ------------------------------------------------------------------------- height solve


def harmonic_fill(h: np.ndarray, unknown: np.ndarray, tol: float) -> tuple[np.ndarray, int]:
    """Solves the 4-neighbour Laplace equation for `h` on `unknown` pixels, with the finite
    known pixels around as Dirichlet values and NaN/outside as no-flux borders. Returns the
    filled copy (float64; unknown pixels with no finite boundary stay NaN) and the CG
    iteration count."""
    known = ~unknown & np.isfinite(h)
    kval = np.where(known, h, 0.0).astype(np.float64)
    u = unknown.copy()
    # A 4-connected piece of `unknown` that touches no known pixel has no unique solution:
    # leave it NaN.
    n, lab = cv2.connectedComponents(u.astype(np.uint8), connectivity=4)
    if n > 1:
        touch = np.zeros(n, dtype=bool)
        kn = np.zeros_like(known)
        kn[1:, :] |= known[:-1, :]
        kn[:-1, :] |= known[1:, :]
        kn[:, 1:] |= known[:, :-1]
        kn[:, :-1] |= known[:, 1:]
        touch[np.unique(lab[u & kn])] = True
        touch[0] = False
        u &= touch[lab]

    def shifts(a):
        # Values of the up, down, left, right neighbour (zero-padded).
        z = np.zeros_like(a)
        up, dn, lf, rt = z.copy(), z.copy(), z.copy(), z
        up[1:, :] = a[:-1, :]
        dn[:-1, :] = a[1:, :]
        lf[:, 1:] = a[:, :-1]
        rt[:, :-1] = a[:, 1:]
        return up, dn, lf, rt

    valid = (u | known).astype(np.float64)
    deg = sum(shifts(valid)) * u
    b = sum(shifts(kval)) * u
    uf = u.astype(np.float64)

    def apply(x):  # A x on the unknowns; x is zero elsewhere
        return (deg * x - sum(shifts(x)) * uf)

    out = np.where(known, h, np.nan).astype(np.float64)
    if not u.any():
        return out, 0
    inv = np.where(u, 1.0 / np.maximum(deg, 1.0), 0.0)
    # Start from the solution at half resolution (recursively): CG then only has to fix
    # the fine detail, instead of diffusing the border inwards pixel by pixel. Where that
    # has nothing, from the mean boundary height.
    x = np.where(u, float(b[u].sum() / max(deg[u].sum(), 1.0)), 0.0)
    guess = _coarse_guess(h, unknown, tol)
    if guess is not None:
        good = u & np.isfinite(guess)
        x[good] = guess[good]
    r = b - apply(x)
    z = inv * r
    p = z.copy()
    rz = float((r * z).sum())
    bnorm = float(np.sqrt((b * b).sum())) or 1.0
    it = 0
    max_it = 20 * max(h.shape) + 200
    while it < max_it and np.sqrt(float((r * r).sum())) > tol * bnorm:
        ap_ = apply(p)
        alpha = rz / float((p * ap_).sum())
        x += alpha * p
        r -= alpha * ap_
        z = inv * r
        rz_new = float((r * z).sum())
        p = z + (rz_new / rz) * p
        rz = rz_new
        it += 1
    out[u] = x[u]
    return out, it


def _coarse_guess(h: np.ndarray, unknown: np.ndarray, tol: float):
    """`harmonic_fill` of the 2×2-block-reduced problem, upsampled to `h`'s shape; None
    when the problem is small enough to solve directly."""
    if min(h.shape) < 24 or unknown.sum() < 1024:
        return None
    H, W = h.shape
    H2, W2 = -(-H // 2), -(-W // 2)
    hp = np.full((2 * H2, 2 * W2), np.nan)
    up = np.zeros((2 * H2, 2 * W2), dtype=bool)
    known = ~unknown & np.isfinite(h)
    hp[:H, :W] = np.where(known, h, np.nan)
    up[:H, :W] = unknown
    blocks = hp.reshape(H2, 2, W2, 2)
    cnt = np.isfinite(blocks).sum(axis=(1, 3))
    ch = np.where(cnt > 0, np.nansum(blocks, axis=(1, 3)) / np.maximum(cnt, 1), np.nan)
    cu = up.reshape(H2, 2, W2, 2).any(axis=(1, 3)) & (cnt == 0)
    coarse, _ = harmonic_fill(ch, cu, tol)
    return np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[:H, :W]


# ------------------------------------------------------------------------- the stage


def load_layers(scene, masks):
    """Every patch's color (BGR), height and mask, checked against the grid."""
    ps = scene.grid.patch_size
    layers = []
    for p in scene.patches:
        cpath = scene.path(p, "color")
        color = contract.read_image(cpath, cv2.IMREAD_COLOR)
        hpath = scene.path(p, "height")
        try:
            height = exr.read_exr(str(hpath))
        except exr.ExrError as e:
            raise ContractError(str(e)) from None
        mpath = masks.path(p.id, "mask")
        mask = contract.read_image(mpath, cv2.IMREAD_UNCHANGED)
        if mask.ndim == 3 and mask.shape[2] == 2:  # gray + alpha
            mask = mask[:, :, 0]
        if mask.ndim != 2 or mask.dtype != np.uint8:
            raise ContractError(f"{mpath}: expected an 8-bit gray PNG mask")
        for path, a in ((cpath, color), (hpath, height), (mpath, mask)):
            if a.shape[:2] != (ps, ps):
                raise ContractError(f"{path}: {a.shape[1]}×{a.shape[0]} pixels, the grid's patches are {ps}×{ps}")
        layers.append((p, color, height, mask >= 128))
    return layers


def assemble(grid, layers):
    """Global color, height and mask rasters from the owner of every global pixel."""
    w, h = grid.global_size
    if w * h > 4 * contract.MAX_PIXELS:
        raise ContractError(f"scene of {w}×{h} global pixels is too large for this example tool")
    gc = np.zeros((h, w, 3), dtype=np.uint8)
    gh = np.full((h, w), np.nan, dtype=np.float32)
    gm = np.zeros((h, w), dtype=bool)
    spans = grid.owned_spans()
    for p, color, height, mask in layers:
        r0, r1, c0, c1 = spans[(p.row, p.col)]
        ox, oy = grid.patch_origin(p.row, p.col)
        loc = (slice(r0 - oy, r1 - oy), slice(c0 - ox, c1 - ox))
        gc[r0:r1, c0:c1] = color[loc]
        gh[r0:r1, c0:c1] = height[loc]
        gm[r0:r1, c0:c1] = mask[loc]
    return gc, gh, gm


def inpaint_global(gc, gh, gm, radius, tol, log):
    """Fills every 8-connected masked region of the global rasters in place."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(gm.astype(np.uint8), connectivity=8)
    H, W = gm.shape
    margin = int(np.ceil(radius)) + 2
    iters = 0
    unfilled = 0
    for i in range(1, n):
        x, y, w, h = (int(v) for v in stats[i, :4])
        y0, y1 = max(0, y - margin), min(H, y + h + margin)
        x0, x1 = max(0, x - margin), min(W, x + w + margin)
        region = labels[y0:y1, x0:x1] == i
        # Color: Telea sees every masked pixel of the crop as unknown (a neighbour region
        # cut by the crop must not serve as a source), but only this region is written.
        crop_mask = gm[y0:y1, x0:x1].astype(np.uint8) * 255
        filled = cv2.inpaint(gc[y0:y1, x0:x1], crop_mask, radius, cv2.INPAINT_TELEA)
        gc[y0:y1, x0:x1][region] = filled[region]
        # Height: 8-separate regions are 4-separate, so each region's Laplace system is
        # independent of the others.
        hf, it = harmonic_fill(gh[y0:y1, x0:x1], region, tol)
        iters += it
        vals = hf[region]
        unfilled += int(np.isnan(vals).sum())
        gh[y0:y1, x0:x1][region] = vals.astype(np.float32)
    log(f"{TOOL}: {n - 1} masked regions, {int(gm.sum())} global pixels, {iters} CG iterations")
    return n - 1, unfilled


def truth_metrics(truth_dir, scene, gc, gh, gm):
    truth = contract.open_scene(truth_dir)
    if truth.grid != scene.grid:
        raise ContractError(f"{truth_dir / contract.MANIFEST_FILE}: the truth scene's grid differs from the scene's")
    tl = []
    for p in truth.patches:
        c = contract.read_image(truth.path(p, "color"), cv2.IMREAD_COLOR)
        try:
            hh = exr.read_exr(str(truth.path(p, "height")))
        except exr.ExrError as e:
            raise ContractError(str(e)) from None
        tl.append((p, c, hh, np.zeros(hh.shape, dtype=bool)))
    tc, th, _ = assemble(truth.grid, tl)
    sel = gm & np.isfinite(gh) & np.isfinite(th)
    out = {"masked_px": int(gm.sum())}
    if sel.any():
        d = gh[sel].astype(np.float64) - th[sel]
        out["height_rmse_m"] = float(np.sqrt(np.mean(d * d)))
        out["height_mae_m"] = float(np.mean(np.abs(d)))
    if gm.any():
        e = gc[gm].astype(np.float64) - tc[gm]
        mse = float(np.mean(e * e))
        out["color_psnr_db"] = float(10 * np.log10(255.0**2 / mse)) if mse > 0 else float("inf")
    return out


def run(args):
    t0 = time.monotonic()
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    scene = contract.open_scene(args.scene)
    masks = contract.open_stage(args.masks, "masks", scene, required=("mask",))
    layers = load_layers(scene, masks)
    gc, gh, gm = assemble(scene.grid, layers)
    regions, unfilled = inpaint_global(gc, gh, gm, args.radius, args.tol, log)
    metrics = {"mean": truth_metrics(args.truth, scene, gc, gh, gm)} if args.truth else {"mean": {"masked_px": int(gm.sum())}}

    spans_origin = {p.id: scene.grid.patch_origin(p.row, p.col) for p in scene.patches}
    ps = scene.grid.patch_size
    entries = []
    with contract.StagingDir(args.out) as st:
        for p, color, height, mask in layers:
            ox, oy = spans_origin[p.id]
            win = (slice(oy, oy + ps), slice(ox, ox + ps))
            out_c = color.copy()
            out_c[mask] = gc[win][mask]
            out_h = height.copy()
            out_h[mask] = gh[win][mask]
            crel, hrel = f"color/{p.id}.png", f"height/{p.id}.exr"
            contract.write_image(st.file(crel), out_c)
            exr.write_exr(str(st.file(hrel)), out_h)
            entries.append({"id": p.id, "files": {"color": crel, "height": hrel}})
        summary = {
            "patches": len(entries),
            "regions": regions,
            "masked_px": int(gm.sum()),
            "unfilled_height_px": unfilled,
            "seconds": round(time.monotonic() - t0, 3),
        }
        manifest = contract.stage_manifest(
            "inpainted",
            TOOL,
            VERSION,
            [
                {"role": "scene", "path": str(args.scene), "sha256": scene.sha256},
                {"role": "masks", "path": str(args.masks), "sha256": masks.sha256},
            ],
            {"color_method": "opencv-telea", "radius": args.radius, "height_method": "harmonic-cg", "tol": args.tol},
            entries,
            summary,
        )
        contract.write_json(st.file("metrics.json"), metrics)
        contract.write_json(st.file(contract.MANIFEST_FILE), manifest)
        out = st.commit()
    extra = "".join(f", {k} {v:.4g}" for k, v in metrics["mean"].items() if k != "masked_px")
    log(f"{TOOL}: {len(entries)} patches, {regions} regions filled in {summary['seconds']:.2f} s{extra} -> {out}")


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    contract.fail_main(TOOL, lambda: run(args))


if __name__ == "__main__":
    main()
