#!/bin/bash
# inpaint over the regions of the equality test's setup (docs/scale.md, "The inpaint core
# filter, measured"): the 60 x 120 m test port at 0.1 m/px, 256 px patches, 4 x 1 regions
# with the halo of its 46.0 x 21.8 m largest masked area. Each region's scene and masks are
# made once; then every inpaint binary given runs on the same inputs, side by side:
#   bench/regions_inpaint.sh OUT_DIR BIN_DIR INPAINT_A [INPAINT_B ...]
# e.g. bench/regions_inpaint.sh /tmp/ri target/debug /tmp/inpaint-before target/debug/inpaint
set -eu
[ $# -ge 3 ] || { echo "usage: $0 OUT_DIR BIN_DIR INPAINT..." >&2; exit 2; }
T=$1 B=$2; shift 2
PY=${DEOCCLUDE_PYTHON:-python3}
rm -rf "$T"; mkdir -p "$T"
"$B/gen-scene" --preset test --size 60x120 --out "$T/input" --quiet
M=$T/input/port.glb
"$B/bev-render" --mesh "$M" --out "$T/plan" --patch-size 256 --gsd 0.1 --regions 4x1 \
    --largest-component 46.0,21.8 --quiet
for id in r0c0 r1c0 r2c0 r3c0; do
  # shellcheck disable=SC2046  # region_args prints several flags
  "$B/bev-render" --mesh "$M" --out "$T/$id/scene" $("$PY" workflow/region_args.py "$T/plan/regions.json" "$id") --quiet
  "$B/segment" --scene "$T/$id/scene" --out "$T/$id/masks" --sun 135,45 --quiet
  k=0
  for bin in "$@"; do
    k=$((k + 1))
    /usr/bin/time -f "$id inpaint#$k %e s wall %U s user %M KB" "$bin" --scene "$T/$id/scene" \
        --masks "$T/$id/masks" --out "$T/$id/inpainted-$k" --relight-prior 1.5,1.5,1.5 \
        --jobs 2 2>&1 | grep -E "s wall|components" | tail -2
  done
done
