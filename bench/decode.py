#!/usr/bin/env python3
"""Decode speed and memory of our glTF reader against gltf-transform's, same files, same run
(issue 20; figures in docs/3d-tiles.md).

The test port (gen-scene --preset test) and, where ../shared/data has it, the real Autzen lot
mesh are converted by tools/node_modules' gltf-transform into Draco, meshopt and quantize
variants, twice: as written (with their PNG atlas) and geometry only (images removed, so
neither side decodes one). Each file is read by
`deocclude/examples/read_mesh.rs` (`deocclude::inputs::load_mesh`) and by
`bench/gltf_transform_read.mjs` (NodeIO + the draco3dgltf and meshoptimizer decoders; on the
textured files with `--images`, so it decodes the atlas to RGBA8 as our reader does), each
under `/usr/bin/time -v`, in alternating order, for a few rounds. Reported per file: the
median in-process time of one read, the whole process's wall time and peak RSS, and the
ratio ours / gltf-transform of the read time.

    make bench-decode          # or: python3 bench/decode.py --reader PATH --gen-scene PATH
"""

import argparse
import json
import re
import statistics
import struct
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GT = ROOT / "tools/node_modules/.bin/gltf-transform"


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))}: exit {r.returncode}: {r.stderr.strip()[-2000:]}")
    return r


def timed(cmd):
    """Runs `cmd` under /usr/bin/time -v: (its JSON line, wall s, peak RSS MiB)."""
    r = run(["/usr/bin/time", "-v", *cmd])
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1))
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", r.stderr).group(1)
    secs = 0.0
    for part in wall.split(":"):
        secs = secs * 60 + float(part)
    return json.loads(r.stdout.strip().splitlines()[-1]), secs, rss / 1024


def strip_images(src: Path, dst: Path):
    """Writes `src` without images, textures and samplers; gltf-transform `copy` then drops
    the orphaned image bytes, so the file holds geometry only."""
    b = src.read_bytes()
    jlen = struct.unpack_from("<I", b, 12)[0]
    doc = json.loads(b[20 : 20 + jlen])
    for k in ("images", "textures", "samplers"):
        doc.pop(k, None)

    def drop(o):
        if isinstance(o, dict):
            for k in [k for k in o if k.endswith("Texture")]:
                del o[k]
            for v in o.values():
                drop(v)
        elif isinstance(o, list):
            for v in o:
                drop(v)

    drop(doc.get("materials", []))
    doc.get("extensionsUsed", []) and doc.update(
        extensionsUsed=[e for e in doc["extensionsUsed"] if "texture" not in e.lower()]
    )
    j = json.dumps(doc, separators=(",", ":")).encode()
    j += b" " * (-len(j) % 4)
    rest = b[20 + jlen :]
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(j) + len(rest))
    tmp = dst.with_suffix(".tmp.glb")
    tmp.write_bytes(out + struct.pack("<II", len(j), 0x4E4F534A) + j + rest)
    run([GT, "copy", tmp, dst])
    tmp.unlink()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reader", default="target/release/examples/read_mesh", help="the read_mesh example")
    ap.add_argument("--gen-scene", default="target/debug/gen-scene", help="the test-scene generator")
    ap.add_argument("--work", default="out/bench-decode")
    ap.add_argument("--runs", type=int, default=7, help="reads per process (median taken)")
    ap.add_argument("--rounds", type=int, default=3, help="processes per file and reader")
    ap.add_argument("--max-ratio", type=float, default=None, help="exit 1 if ours / gltf-transform exceeds it on any file")
    a = ap.parse_args()
    if not GT.is_file():
        sys.exit(f"{GT}: missing (make setup installs @gltf-transform/cli)")
    reader, gen = ROOT / a.reader, ROOT / a.gen_scene
    for p in (reader, gen):
        if not p.is_file():
            sys.exit(f"{p}: missing (make bench-decode builds it)")
    w = ROOT / a.work
    w.mkdir(parents=True, exist_ok=True)
    port = w / "in/port.glb"
    if not port.is_file():
        run([gen, "--quiet", "--preset", "test", "--out", w / "in"])
    # The real Autzen lot mesh (../shared/data, 98 936 triangles) beside the test port
    # where the shared data is there.
    sources = [("port", port)]
    lot = ROOT.parent / "shared/data/autzen-lot-north/lot-north-textured.glb"
    if lot.is_file():
        sources.append(("lot", lot))
    files = {}
    for tag, src0 in sources:
        geo = w / f"{tag}-geometry.glb"
        strip_images(src0, geo)
        files[f"{tag}: plain"] = src0
        files[f"{tag}: plain, no image"] = geo
        for v in ("draco", "meshopt", "quantize"):
            for name, src in (("", src0), (", no image", geo)):
                dst = w / f"{tag}-{v}{'-geo' if name else ''}.glb"
                if not dst.is_file() or dst.stat().st_mtime < src.stat().st_mtime:
                    run([GT, v, src, dst])
                files[f"{tag}: {v}{name}"] = dst
    rows = []
    for label, f in files.items():
        textured = "no image" not in label
        ours = [f"{reader}", f, a.runs]
        peer = ["node", ROOT / "bench/gltf_transform_read.mjs", f, a.runs] + (["--images"] if textured else [])
        res = {"ours": [], "peer": []}
        for r in range(a.rounds):
            order = [("ours", ours), ("peer", peer)]
            for key, cmd in order if r % 2 == 0 else order[::-1]:
                res[key].append(timed(cmd))
        row = {"file": label, "bytes": f.stat().st_size, "triangles": res["ours"][0][0]["triangles"]}
        for key in ("ours", "peer"):
            row[key] = {
                "read_ms": statistics.median(j["median_ms"] for j, _, _ in res[key]),
                "wall_s": statistics.median(s for _, s, _ in res[key]),
                "peak_rss_mib": max(m for _, _, m in res[key]),
            }
        if res["peer"][0][0]["triangles"] != row["triangles"]:
            sys.exit(f"{f}: gltf-transform reads {res['peer'][0][0]['triangles']} triangles, we {row['triangles']}")
        row["ratio"] = row["ours"]["read_ms"] / row["peer"]["read_ms"]
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    (w / "decode.json").write_text(json.dumps(rows, indent=1))
    print("| file | size | deocclude read | process wall | peak RSS | gltf-transform read | process wall | peak RSS | ours / theirs |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        o, p = r["ours"], r["peer"]
        print(
            f"| {r['file']} | {r['bytes'] / 1e6:.2f} MB | {o['read_ms']:.1f} ms | {o['wall_s'] * 1e3:.0f} ms | {o['peak_rss_mib']:.1f} MiB "
            f"| {p['read_ms']:.1f} ms | {p['wall_s'] * 1e3:.0f} ms | {p['peak_rss_mib']:.1f} MiB | {r['ratio']:.2f} |"
        )
    worst = max(rows, key=lambda r: r["ratio"])
    if a.max_ratio is not None and worst["ratio"] > a.max_ratio:
        sys.exit(f"{worst['file']}: ours / gltf-transform = {worst['ratio']:.2f} > {a.max_ratio}")


if __name__ == "__main__":
    main()
