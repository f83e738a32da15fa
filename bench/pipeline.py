#!/usr/bin/env python3
"""Wall time and peak memory of every pipeline stage, and how they grow with scene area.

Runs gen-scene -> bev-render -> segment -> inpaint -> remesh -> texture-bake on generated
ports of increasing size (the demo's, then larger ones up to >= 50 patches of 2048 px) and
prints one table row per stage and scene: seconds, peak resident memory (from wait4's
rusage of that process alone), patches and megapixels. `make bench-pipeline` runs it.

    python3 bench/pipeline.py [--bin target/release] [--sizes 150x100,300x160,560x300]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time


def run(cmd, log):
    """Runs cmd, returns (seconds, peak RSS in MiB) of that child alone."""
    t0 = time.perf_counter()
    with open(log, "ab") as f:
        p = subprocess.Popen(cmd, stdout=f, stderr=f)
        _, status, ru = os.wait4(p.pid, 0)
    dt = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        sys.exit(f"bench-pipeline: {' '.join(cmd)} failed with {code}; see {log}")
    return dt, ru.ru_maxrss / 1024.0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/release", help="folder with the stage binaries")
    ap.add_argument("--sizes", default="150x100,300x160,560x300",
                    help="scene sizes WxH in metres (560x300 at 0.05 m is 50 patches of 2048²)")
    ap.add_argument("--gsd", default="0.05")
    ap.add_argument("--patch-size", default="2048")
    ap.add_argument("--texel", default="0.07", help="generator texel (keeps the atlas <= 8192²)")
    ap.add_argument("--keep", help="keep the runs under this folder")
    args = ap.parse_args()

    b = lambda name: os.path.join(args.bin, name)
    for name in ["gen-scene", "bev-render", "segment", "inpaint", "remesh", "texture-bake"]:
        if not os.access(b(name), os.X_OK):
            sys.exit(f"bench-pipeline: {b(name)} missing: run `cargo build --release --workspace --bins`")

    root = args.keep or tempfile.mkdtemp(prefix="deocclude-bench-")
    rows = []
    # The 1-minute load average after each stage: on a shared machine it says how far the
    # seconds are inflated by other work (the memory figures are not).
    print(f"{'scene':>10} {'stage':>13} {'seconds':>9} {'peak MiB':>9} {'patches':>8} {'Mpx':>8} {'load':>5}",
          flush=True)
    for size in args.sizes.split(","):
        d = os.path.join(root, size)
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
        log = os.path.join(d, "log.txt")
        stages = [
            ("gen-scene", [b("gen-scene"), "--out", f"{d}/input", "--preset", "bench", "--size", size,
                           "--texel", args.texel, "--quiet"]),
            ("bev-render", [b("bev-render"), "--mesh", f"{d}/input/port.glb", "--out", f"{d}/scene",
                            "--gsd", args.gsd, "--patch-size", args.patch_size, "--quiet"]),
            ("segment", [b("segment"), "--scene", f"{d}/scene", "--out", f"{d}/masks", "--quiet"]),
            ("inpaint", [b("inpaint"), "--scene", f"{d}/scene", "--masks", f"{d}/masks",
                         "--out", f"{d}/inpainted", "--quiet"]),
            ("remesh", [b("remesh"), "--mesh", f"{d}/input/port.glb", "--scene", f"{d}/scene",
                        "--masks", f"{d}/masks", "--inpainted", f"{d}/inpainted",
                        "--out", f"{d}/remeshed.glb", "--quiet"]),
            ("texture-bake", [b("texture-bake"), "--mesh", f"{d}/remeshed.glb", "--scene", f"{d}/scene",
                              "--masks", f"{d}/masks", "--inpainted", f"{d}/inpainted",
                              "--out", f"{d}/baked.glb", "--quiet"]),
        ]
        patches = mpx = 0
        total = 0.0
        for name, cmd in stages:
            secs, mib = run(cmd, log)
            total += secs
            if name == "bev-render":
                with open(f"{d}/scene/manifest.json") as f:
                    m = json.load(f)
                patches = len(m["patches"])
                mpx = patches * m["grid"]["patch_size"] ** 2 / 1e6
            load = os.getloadavg()[0]
            rows.append({"scene": size, "stage": name, "seconds": secs, "peak_mib": mib,
                         "patches": patches, "mpx": mpx, "load": load})
            print(f"{size:>10} {name:>13} {secs:9.2f} {mib:9.0f} {patches:8d} {mpx:8.1f} {load:5.1f}",
                  flush=True)
        print(f"{size:>10} {'total':>13} {total:9.2f}", flush=True)
    # Growth: seconds per megapixel of the pipeline (without the generator) per scene.
    print("\nseconds per Mpx of BEV (all stages but gen-scene):")
    for size in args.sizes.split(","):
        r = [x for x in rows if x["scene"] == size and x["stage"] != "gen-scene"]
        s = sum(x["seconds"] for x in r)
        print(f"  {size:>10}: {s / max(r[0]['mpx'], 1e-9):.3f} s/Mpx over {r[0]['mpx']:.1f} Mpx")
    with open(os.path.join(root, "bench-pipeline.json"), "w") as f:
        json.dump(rows, f, indent=2)
    print(f"\nruns and bench-pipeline.json in {root}")


if __name__ == "__main__":
    main()
