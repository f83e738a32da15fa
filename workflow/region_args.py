"""Prints the bev-render flags of one region of a sharded run's plan (bev-render --regions):
the whole map's grid (GSD, patch size, overlap), the region's rendered bounds and its core.

    python3 workflow/region_args.py OUT/plan/regions.json r0c1
"""
import json
import sys


def main(plan_path: str, region_id: str) -> int:
    try:
        with open(plan_path, encoding="utf-8") as f:
            plan = json.load(f)
    except (OSError, ValueError) as e:
        print(f"region_args: {plan_path}: {e}", file=sys.stderr)
        return 1
    regions = {r["id"]: r for r in plan["regions"]}
    if region_id not in regions:
        print(f"region_args: {plan_path}: no region {region_id} (has {', '.join(regions)})",
              file=sys.stderr)
        return 1
    g, r = plan["grid"], regions[region_id]

    def rect(b):
        # repr keeps every digit, so the region's lattice is the whole map's exactly.
        return ",".join(repr(float(b[k])) for k in ("min_x", "min_y", "max_x", "max_y"))

    overlap = 1.0 - g["step"] / g["patch_size"]
    print(f"--gsd {g['gsd']!r} --patch-size {g['patch_size']} --overlap {overlap!r} "
          f"--bounds {rect(r['bounds'])} --core {rect(r['core'])}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
