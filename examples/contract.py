"""The deocclude artefact contract (docs/artefacts.md) for external tools in Python.

What the example tools share: reading and validating the scene manifest and stage
manifests, path safety, the patch grid's overlap (owner) rule, assembling patches into one
global raster and splitting it back, and writing a whole output folder atomically. It
mirrors the Rust `deocclude` crate (manifest.rs, grid.rs, mosaic.rs, fsx.rs); where the two
could disagree, the Rust crate is the reference.

numpy and OpenCV only (`pip install -r examples/requirements.txt`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CONTRACT_VERSION = 1
MANIFEST_FILE = "manifest.json"
MAX_PIXELS = 1 << 28
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class ContractError(Exception):
    """Bad input: the message is one line that names the file."""


def fail_main(tool: str, fn) -> None:
    """Runs `fn()`; a ContractError (or an OS error) becomes `<tool>: error: ...` and exit 1."""
    try:
        fn()
    except (ContractError, OSError, ValueError) as e:
        msg = " ".join(str(e).split())
        print(f"{tool}: error: {msg}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"{tool}: interrupted", file=sys.stderr)
        sys.exit(130)


def read_json(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ContractError(f"{path}: no such file") from None
    except OSError as e:
        raise ContractError(f"{path}: {e.strerror}") from None
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise ContractError(f"{path}: invalid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    if not isinstance(v, dict):
        raise ContractError(f"{path}: expected a JSON object")
    return v


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def safe_join(base: Path, rel, ctx: Path) -> Path:
    """`base/rel`, refusing paths that are absolute, contain `..` or backslashes, or resolve
    (through a symlink) outside `base` — fsx::safe_join."""
    if not isinstance(rel, str) or not rel:
        raise ContractError(f"{ctx}: path {rel!r}: must be a non-empty string")
    if "\\" in rel or "\0" in rel:
        raise ContractError(f"{ctx}: path {rel!r}: backslashes and NUL are not allowed")
    if rel.startswith("/") or re.match(r"^[A-Za-z]:", rel):
        raise ContractError(f"{ctx}: path {rel!r}: absolute paths are not allowed")
    if ".." in rel.split("/"):
        raise ContractError(f"{ctx}: path {rel!r}: `..` escapes the folder")
    joined = base / rel
    if joined.exists():
        real_base = base.resolve()
        real = joined.resolve()
        if real != real_base and real_base not in real.parents:
            raise ContractError(f"{ctx}: path {rel!r}: resolves (through a symlink) outside the folder")
    return joined


def _num(m: dict, key: str, ctx: Path, kind=(int, float)):
    v = m.get(key)
    if isinstance(v, bool) or not isinstance(v, kind):
        raise ContractError(f"{ctx}: {key} missing or not a number")
    return v


def _check_version(m: dict, ctx: Path) -> None:
    v = m.get("version")
    if v != CONTRACT_VERSION:
        raise ContractError(f"{ctx}: contract version {v}, this tool reads version {CONTRACT_VERSION}")


@dataclass(frozen=True)
class Grid:
    """The global pixel lattice: grid.rs `Grid`."""

    x0: float
    y0: float
    gsd: float
    patch_size: int
    step: int
    cols: int
    rows: int

    @property
    def global_size(self) -> tuple[int, int]:
        """(width, height) of the global lattice in pixels."""
        span = lambda n: (n - 1) * self.step + self.patch_size  # noqa: E731
        return span(self.cols), span(self.rows)

    def _owner_1d(self, n: int, length: int) -> np.ndarray:
        # For each global index g, the patch index k along this axis that owns it: among
        # the patches containing g, the one where g is farthest from the patch edge, ties
        # to the lower index (grid.rs owner_1d). Separable because max(min(a, b)) is.
        p, s = self.patch_size, self.step
        g = np.arange(length)
        best_k = np.full(length, -1, dtype=np.int64)
        best_d = np.full(length, -1, dtype=np.int64)
        for k in range(n):
            local = g - k * s
            inside = (local >= 0) & (local < p)
            d = np.minimum(2 * local + 1, 2 * (p - local) - 1)
            better = inside & (d > best_d)
            best_k[better] = k
            best_d[better] = d[better]
        return best_k

    def owned_spans(self):
        """Per patch (row, col): the global window it owns, as (gr0, gr1, gc0, gc1)
        half-open. Owned windows tile the global lattice without overlap."""
        w, h = self.global_size
        oc = self._owner_1d(self.cols, w)
        orow = self._owner_1d(self.rows, h)

        def spans(owner, n):
            out = {}
            for k in range(n):
                idx = np.nonzero(owner == k)[0]
                out[k] = (int(idx[0]), int(idx[-1]) + 1) if len(idx) else (0, 0)
            return out

        cs, rs = spans(oc, self.cols), spans(orow, self.rows)
        return {(r, c): (rs[r][0], rs[r][1], cs[c][0], cs[c][1]) for r in range(self.rows) for c in range(self.cols)}

    def patch_origin(self, row: int, col: int) -> tuple[int, int]:
        """Global (gc, gr) of the patch's top-left pixel."""
        return col * self.step, row * self.step


@dataclass
class Patch:
    id: str
    row: int
    col: int
    files: dict


@dataclass
class Scene:
    dir: Path
    manifest: dict
    sha256: str
    grid: Grid
    patches: list

    def path(self, patch: Patch, key: str) -> Path:
        return safe_join(self.dir, patch.files[key], self.dir / MANIFEST_FILE)


def open_scene(d: Path) -> Scene:
    """Reads and validates `d/manifest.json` (SceneManifest::validate)."""
    ctx = d / MANIFEST_FILE
    if not ctx.is_file():
        raise ContractError(f"{ctx}: no scene manifest (is this a bev-render output folder?)")
    m = read_json(ctx)
    _check_version(m, ctx)
    g = m.get("grid")
    if not isinstance(g, dict):
        raise ContractError(f"{ctx}: grid missing")
    grid = Grid(
        x0=float(_num(g, "x0", ctx)),
        y0=float(_num(g, "y0", ctx)),
        gsd=float(_num(g, "gsd", ctx)),
        patch_size=_num(g, "patch_size", ctx, int),
        step=_num(g, "step", ctx, int),
        cols=_num(g, "cols", ctx, int),
        rows=_num(g, "rows", ctx, int),
    )
    if not (grid.gsd > 0 and grid.patch_size > 0 and grid.step > 0):
        raise ContractError(f"{ctx}: grid: gsd, patch_size and step must be positive")
    if grid.step > grid.patch_size:
        raise ContractError(f"{ctx}: grid: step larger than patch_size leaves gaps")
    if grid.patch_size > 1 << 15 or grid.rows <= 0 or grid.cols <= 0:
        raise ContractError(f"{ctx}: grid: absurd patch_size or empty grid")
    plist = m.get("patches")
    if not isinstance(plist, list) or len(plist) != grid.rows * grid.cols:
        n = len(plist) if isinstance(plist, list) else 0
        raise ContractError(f"{ctx}: {n} patches listed, the {grid.rows}×{grid.cols} grid has {grid.rows * grid.cols}")
    patches, seen_pos, seen_id = [], set(), set()
    for p in plist:
        if not isinstance(p, dict):
            raise ContractError(f"{ctx}: a patch entry is not an object")
        pid = p.get("id")
        if not isinstance(pid, str) or not _ID.match(pid):
            raise ContractError(f"{ctx}: patch id {pid!r} must be 1-64 characters of [A-Za-z0-9_-]")
        row, col = p.get("row"), p.get("col")
        if not (isinstance(row, int) and isinstance(col, int)) or not (0 <= row < grid.rows and 0 <= col < grid.cols) or (row, col) in seen_pos:
            raise ContractError(f"{ctx}: patch {pid}: grid position ({row}, {col}) duplicated or outside the grid")
        if p.get("width") != grid.patch_size or p.get("height") != grid.patch_size:
            raise ContractError(f"{ctx}: patch {pid}: size differs from the grid")
        if pid in seen_id:
            raise ContractError(f"{ctx}: duplicate patch ids")
        files = p.get("files")
        if not isinstance(files, dict):
            raise ContractError(f"{ctx}: patch {pid}: files missing")
        for key in ("color", "height"):
            safe_join(d, files.get(key), ctx)
        # Optional: no stage reads them (height16 is for people, coverage equals a finite height).
        for key in ("height16", "coverage"):
            if files.get(key) is not None:
                safe_join(d, files[key], ctx)
        seen_pos.add((row, col))
        seen_id.add(pid)
        patches.append(Patch(pid, row, col, files))
    return Scene(d, m, sha256_file(ctx), grid, patches)


@dataclass
class Stage:
    dir: Path
    manifest: dict
    sha256: str
    files: dict  # id -> {key: rel}

    def path(self, pid: str, key: str) -> Path:
        ctx = self.dir / MANIFEST_FILE
        rel = self.files.get(pid, {}).get(key)
        if rel is None:
            raise ContractError(f"{ctx}: patch {pid} has no {key!r} file")
        return safe_join(self.dir, rel, ctx)


def open_stage(d: Path, kind: str, scene: Scene, required=()) -> Stage:
    """Reads `d/manifest.json` of `kind`, checking that it names exactly the scene's
    patches, each with the `required` keys (StageManifest::open)."""
    ctx = d / MANIFEST_FILE
    if not ctx.is_file():
        raise ContractError(f"{ctx}: no {kind} manifest")
    m = read_json(ctx)
    _check_version(m, ctx)
    if m.get("kind") != kind:
        raise ContractError(f"{ctx}: kind {m.get('kind')!r}, expected {kind!r}")
    plist = m.get("patches")
    if not isinstance(plist, list):
        raise ContractError(f"{ctx}: patches missing")
    files = {}
    for p in plist:
        pid = p.get("id") if isinstance(p, dict) else None
        if not isinstance(pid, str) or not _ID.match(pid):
            raise ContractError(f"{ctx}: patch id {pid!r} must be 1-64 characters of [A-Za-z0-9_-]")
        if pid in files:
            raise ContractError(f"{ctx}: patch {pid} listed twice")
        f = p.get("files")
        if not isinstance(f, dict):
            raise ContractError(f"{ctx}: patch {pid}: files missing")
        for rel in f.values():
            safe_join(d, rel, ctx)
        for key in required:
            if key not in f:
                raise ContractError(f"{ctx}: patch {pid} has no {key!r} file")
        files[pid] = f
    for sp in scene.patches:
        if sp.id not in files:
            raise ContractError(f"{ctx}: scene patch {sp.id} has no entry")
    if len(files) != len(scene.patches):
        raise ContractError(f"{ctx}: lists patches the scene does not have")
    return Stage(d, m, sha256_file(ctx), files)


class StagingDir:
    """A whole output folder written atomically (fsx::StagingDir): write under `.path`,
    then `commit()` swaps it in; on an error the staging folder is removed and any previous
    output is left untouched. Use as a context manager."""

    _counter = 0

    def __init__(self, target: Path):
        self.target = Path(target)
        StagingDir._counter += 1
        self.path = self._sibling("partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.mkdir()
        self.committed = False

    def _sibling(self, tag: str) -> Path:
        name = self.target.name or "out"
        return self.target.with_name(f".{name}.{tag}-{os.getpid()}-{StagingDir._counter}")

    def file(self, rel: str) -> Path:
        p = self.path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def commit(self) -> Path:
        old = self._sibling("old")
        had_old = False
        if self.target.is_symlink() or (self.target.exists() and not self.target.is_dir()):
            raise ContractError(f"{self.target}: exists and is not a folder")
        if self.target.exists():
            os.rename(self.target, old)
            had_old = True
        try:
            os.rename(self.path, self.target)
        except OSError:
            if had_old:
                os.rename(old, self.target)
            raise
        self.committed = True
        if had_old:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
        return False


def write_json(path: Path, value) -> None:
    """Pretty JSON, atomically (temp sibling + rename)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(value, f, indent=2)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_image(path: Path, img: np.ndarray) -> None:
    """PNG via OpenCV (3-channel arrays are BGR, as cv2 reads them), atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ContractError(f"{path}: PNG encoding failed")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(buf.tobytes())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_image(path: Path, flags: int) -> np.ndarray:
    """cv2.imread with the contract's size limit checked first and a clear error."""
    import cv2

    if not path.is_file():
        raise ContractError(f"{path}: no such file")
    data = np.fromfile(path, dtype=np.uint8)
    w, h = _png_size(data)
    if w is not None and w * h > MAX_PIXELS:
        raise ContractError(f"{path}: {w}×{h} pixels exceeds the limit of {MAX_PIXELS}")
    img = cv2.imdecode(data, flags)
    if img is None:
        raise ContractError(f"{path}: cannot decode image")
    return img


def _png_size(data: np.ndarray):
    b = data[:24].tobytes()
    if len(b) == 24 and b[:8] == b"\x89PNG\r\n\x1a\n" and b[12:16] == b"IHDR":
        return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    return None, None


def stage_manifest(kind: str, tool: str, version: str, inputs, params, patches, summary) -> dict:
    return {
        "version": CONTRACT_VERSION,
        "kind": kind,
        "tool": {"name": tool, "version": version},
        "inputs": inputs,
        "params": params,
        "patches": patches,
        "summary": summary,
    }
