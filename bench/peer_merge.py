#!/usr/bin/env python3
# Peer for `cargo bench -p remesh` (remesh/benches/merge.rs): Open3D's distance merge
# TriangleMesh.merge_close_vertices(eps) on the same vertices and distance.
#
#   pip install open3d            (0.20.0 measured; `apt-get install -y libusb-1.0-0` may be needed)
#
# Usage: peer_merge.py VERTICES.f32 DISTANCE [TRIANGLES.u32]
#   VERTICES.f32: little-endian float32 x y z per vertex; TRIANGLES.u32: uint32 triples.
# Prints one JSON line: {"peer", "version", "vertices_in", "vertices_out", "merged", "seconds"}
# (seconds = the merge call alone, best of --repeat runs). Exit status 3 when open3d is missing.
import json
import sys
import time

try:
    import numpy as np
    import open3d as o3d
except Exception as e:  # ImportError, or a missing shared library such as libusb
    print(json.dumps({"peer": "open3d", "skipped": f"{type(e).__name__}: {e}"}))
    sys.exit(3)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--repeat=")]
    repeat = 1
    for a in sys.argv[1:]:
        if a.startswith("--repeat="):
            repeat = int(a.split("=", 1)[1])
    if len(args) < 2:
        print(__doc__ or "usage: peer_merge.py VERTICES.f32 DISTANCE [TRIANGLES.u32]", file=sys.stderr)
        sys.exit(2)
    v = np.fromfile(args[0], dtype="<f4").reshape(-1, 3).astype(np.float64)
    eps = float(args[1])
    tris = None
    if len(args) > 2:
        tris = np.fromfile(args[2], dtype="<u4").reshape(-1, 3).astype(np.int32)
    best = None
    out_n = None
    for _ in range(repeat):
        mesh = o3d.geometry.TriangleMesh()
        mesh.vertices = o3d.utility.Vector3dVector(v)
        if tris is not None:
            mesh.triangles = o3d.utility.Vector3iVector(tris)
        t = time.perf_counter()
        mesh.merge_close_vertices(eps)
        dt = time.perf_counter() - t
        out_n = len(mesh.vertices)
        best = dt if best is None else min(best, dt)
    print(json.dumps({
        "peer": "open3d",
        "version": o3d.__version__,
        "vertices_in": int(v.shape[0]),
        "vertices_out": int(out_n),
        "merged": int(v.shape[0] - out_n),
        "seconds": best,
    }))


if __name__ == "__main__":
    main()
