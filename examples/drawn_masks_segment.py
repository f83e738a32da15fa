#!/usr/bin/env python3
"""drawn_masks_segment: an external segmenter for the deocclude pipeline that takes masks
drawn by hand in any image editor.

It takes the place of our `segment` stage (same --scene/--out, same output folder):

    python3 examples/drawn_masks_segment.py --scene OUT/scene --out OUT/masks --drawn DIR
    make demo SEGMENT='python3 examples/drawn_masks_segment.py --drawn DIR'

Input, one of:
  --drawn DIR          one image per patch, named after the patch id (r000c000.png, .jpg,
                       .tif, .bmp, .webp), the patch's size. Patches without a file get an
                       empty mask. Draw on a copy of scene/color/<id>.png in a layer of
                       its own and export only that layer.
  --drawn-global IMG   one image of the whole scene on the global pixel lattice (see
                       docs/artefacts.md), e.g. drawn over the picture that
                       `--template FILE` writes. Its size must be the lattice's, or the
                       same shape scaled (it is then resized, nearest neighbour).
Any color mode (gray, RGB, with alpha, 8/16-bit): a pixel is "remove" when it is not black
(brightest channel above --threshold) and not transparent (alpha at least half).

Drawings of overlapping patches are merged in world space (the union: whatever is drawn in
any patch is removed), optionally dilated by --dilate pixels, and cut back into patches,
so overlapping patches agree. Writes masks/<id>.png (Gray8, 255 = remove) and
masks/manifest.json (kind "masks", key "mask") through a hidden staging folder renamed
into place at the end. Flags meant for our own segmenter (--backend, --jobs, ...) are
ignored. Bad input ends with one line `drawn_masks_segment: error: ...` and exit status 1.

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
except ImportError:  # pragma: no cover
    print("drawn_masks_segment: error: OpenCV is missing: pip install -r examples/requirements.txt", file=sys.stderr)
    sys.exit(1)

import contract  # noqa: E402
from contract import ContractError  # noqa: E402

TOOL = "drawn_masks_segment"
VERSION = "0.1.0"
EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="drawn_masks_segment.py",
        description="Masks for a deocclude scene from images drawn in any image editor.",
        epilog="examples:\n"
        "  python3 examples/drawn_masks_segment.py --scene out/demo/scene --out out/demo/masks --drawn my-masks/\n"
        "  python3 examples/drawn_masks_segment.py --scene out/demo/scene --template whole.png\n"
        "  python3 examples/drawn_masks_segment.py --scene out/demo/scene --out out/demo/masks --drawn-global drawn.png\n"
        "  make demo SEGMENT='python3 examples/drawn_masks_segment.py --drawn my-masks/'",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        # Foreign flags are ignored, so they must never be taken for abbreviations of ours.
        allow_abbrev=False,
    )
    ap.add_argument("--scene", type=Path, required=True, help="bev-render output folder")
    ap.add_argument("--out", type=Path, help="output folder (replaced atomically)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--drawn", type=Path, help="folder with one drawn image per patch id")
    src.add_argument("--drawn-global", type=Path, help="one drawn image on the scene's global pixel lattice")
    src.add_argument("--template", type=Path, help="write the whole-scene color picture (global lattice) to draw on, and exit")
    ap.add_argument("--threshold", type=int, default=32, help="brightness (0-255) above which a pixel counts as drawn (default 32)")
    ap.add_argument("--dilate", type=int, default=0, help="grow the masks by this many pixels (default 0)")
    ap.add_argument("--quiet", action="store_true", help="no log lines")
    args, unknown = ap.parse_known_args(argv)
    if args.template is None:
        if args.out is None:
            ap.error("--out is required")
        if args.drawn is None and args.drawn_global is None:
            ap.error("give --drawn DIR or --drawn-global IMAGE (or --template FILE)")
    if not 0 <= args.threshold <= 254:
        ap.error("--threshold must be in 0..254")
    if args.dilate < 0:
        ap.error("--dilate must be ≥ 0")
    if unknown and not args.quiet:
        print(f"{TOOL}: ignoring flags meant for another segmenter: {' '.join(unknown)}", file=sys.stderr)
    return args


def drawn_to_mask(img: np.ndarray, threshold: int, path: Path) -> np.ndarray:
    """True where the drawing says remove: not black and not transparent."""
    if img.dtype == np.uint8:
        scale = 1.0
    elif img.dtype == np.uint16:
        scale = 1.0 / 257.0
    elif img.dtype in (np.float32, np.float64):
        scale = 255.0
    else:
        raise ContractError(f"{path}: unsupported pixel type {img.dtype}")
    a = img.astype(np.float32) * scale
    if a.ndim == 2:
        color, alpha = a, None
    elif a.ndim == 3 and a.shape[2] in (1, 3):
        color, alpha = a.max(axis=2), None
    elif a.ndim == 3 and a.shape[2] in (2, 4):
        color, alpha = a[:, :, :-1].max(axis=2), a[:, :, -1]
    else:
        raise ContractError(f"{path}: unsupported image layout {img.shape}")
    m = color > threshold
    if alpha is not None:
        m &= alpha >= 127.5
    return m


def read_drawing(path: Path, threshold: int) -> np.ndarray:
    img = contract.read_image(path, cv2.IMREAD_UNCHANGED)
    return drawn_to_mask(img, threshold, path)


def per_patch_drawings(scene, d: Path, threshold: int, log):
    """{patch id: bool mask} from DIR/<id>.<ext>, sizes checked."""
    if not d.is_dir():
        raise ContractError(f"{d}: not a folder")
    ids = {p.id for p in scene.patches}
    found = {}
    for f in sorted(d.iterdir()):
        if f.suffix.lower() not in EXTENSIONS or f.name.startswith("."):
            continue
        if f.stem not in ids:
            raise ContractError(f"{f}: no patch {f.stem!r} in the scene (ids look like {scene.patches[0].id})")
        if f.stem in found:
            raise ContractError(f"{f}: a second drawing for patch {f.stem} (also {found[f.stem]})")
        found[f.stem] = f
    if not found:
        raise ContractError(f"{d}: no drawn image named after a patch id ({scene.patches[0].id}.png, ...)")
    ps = scene.grid.patch_size
    out = {}
    for pid, f in found.items():
        m = read_drawing(f, threshold)
        if m.shape != (ps, ps):
            raise ContractError(f"{f}: {m.shape[1]}×{m.shape[0]} pixels, patch {pid} is {ps}×{ps}")
        out[pid] = m
    log(f"{TOOL}: {len(out)} of {len(scene.patches)} patches have a drawing")
    return out


def global_from_patches(scene, drawings):
    w, h = scene.grid.global_size
    g = np.zeros((h, w), dtype=bool)
    ps = scene.grid.patch_size
    for p in scene.patches:
        m = drawings.get(p.id)
        if m is not None:
            ox, oy = scene.grid.patch_origin(p.row, p.col)
            g[oy : oy + ps, ox : ox + ps] |= m
    return g


def global_drawing(scene, path: Path, threshold: int, log):
    m = read_drawing(path, threshold)
    w, h = scene.grid.global_size
    mh, mw = m.shape
    if (mw, mh) != (w, h):
        # Same shape at another scale (drawn on a downscaled template): within a pixel.
        if abs(mw * h / w - mh) > 1.0:
            raise ContractError(
                f"{path}: {mw}×{mh} pixels; the scene's global lattice is {w}×{h} (or the same shape scaled)"
            )
        m = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        log(f"{TOOL}: {path.name} is {mw}×{mh}, resized to the lattice's {w}×{h}")
    return m


def write_template(scene, path: Path, log):
    """The owner-rule color mosaic of the whole scene: what a whole-scene drawing lies over."""
    w, h = scene.grid.global_size
    if w * h > contract.MAX_PIXELS:
        raise ContractError(f"the scene's {w}×{h} lattice exceeds {contract.MAX_PIXELS} pixels")
    g = np.zeros((h, w, 3), dtype=np.uint8)
    spans = scene.grid.owned_spans()
    ps = scene.grid.patch_size
    for p in scene.patches:
        cpath = scene.path(p, "color")
        c = contract.read_image(cpath, cv2.IMREAD_COLOR)
        if c.shape[:2] != (ps, ps):
            raise ContractError(f"{cpath}: {c.shape[1]}×{c.shape[0]} pixels, the grid's patches are {ps}×{ps}")
        r0, r1, c0, c1 = spans[(p.row, p.col)]
        ox, oy = scene.grid.patch_origin(p.row, p.col)
        g[r0:r1, c0:c1] = c[r0 - oy : r1 - oy, c0 - ox : c1 - ox]
    path.parent.mkdir(parents=True, exist_ok=True)
    contract.write_image(path, g)
    log(f"{TOOL}: wrote the {w}×{h} whole-scene picture to {path}; draw what to remove in a layer of its own")


def run(args):
    t0 = time.monotonic()
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    scene = contract.open_scene(args.scene)
    if args.template is not None:
        write_template(scene, args.template, log)
        return
    if args.drawn is not None:
        g = global_from_patches(scene, per_patch_drawings(scene, args.drawn, args.threshold, log))
        source = {"drawn": str(args.drawn)}
    else:
        g = global_drawing(scene, args.drawn_global, args.threshold, log)
        source = {"drawn_global": str(args.drawn_global)}
    if args.dilate > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * args.dilate + 1, 2 * args.dilate + 1))
        g = cv2.dilate(g.astype(np.uint8), k).astype(bool)
    n_regions = cv2.connectedComponents(g.astype(np.uint8), connectivity=8)[0] - 1
    ps = scene.grid.patch_size
    entries, per_patch = [], {}
    with contract.StagingDir(args.out) as st:
        for p in scene.patches:
            ox, oy = scene.grid.patch_origin(p.row, p.col)
            m = g[oy : oy + ps, ox : ox + ps]
            rel = f"{p.id}.png"
            contract.write_image(st.file(rel), m.astype(np.uint8) * 255)
            entries.append({"id": p.id, "files": {"mask": rel}})
            per_patch[p.id] = int(m.sum())
        summary = {
            "patches": len(entries),
            "regions": n_regions,
            "masked_global_px": int(g.sum()),
            "masked_px": per_patch,
            "seconds": round(time.monotonic() - t0, 3),
        }
        manifest = contract.stage_manifest(
            "masks",
            TOOL,
            VERSION,
            [{"role": "scene", "path": str(args.scene), "sha256": scene.sha256}],
            {**source, "threshold": args.threshold, "dilate": args.dilate},
            entries,
            summary,
        )
        contract.write_json(st.file(contract.MANIFEST_FILE), manifest)
        out = st.commit()
    log(f"{TOOL}: {len(entries)} masks, {n_regions} regions, {int(g.sum())} global pixels to remove -> {out}")


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    contract.fail_main(TOOL, lambda: run(args))


if __name__ == "__main__":
    main()
