"""Prints a map-wide parameter that one region's stage estimated, for the other regions of a
sharded run (docs/scale.md): the sun from a masks manifest (`segment --sun AZ,EL`) or the
shadow relighting's prior from an inpainted manifest (`inpaint --relight-prior R,G,B`).
Prints nothing when the stage estimated none (no shadow to estimate it from).

    python3 workflow/mapwide.py sun OUT/regions/r1c1/masks/manifest.json
    python3 workflow/mapwide.py relight-prior OUT/regions/r1c1/inpainted/manifest.json
"""
import json
import sys


def main(what: str, path: str) -> int:
    try:
        with open(path, encoding="utf-8") as f:
            summary = json.load(f)["summary"]
        if what == "sun":
            sun = summary.get("sun")
            if sun is not None:
                print(f"{float(sun['azimuth_deg'])!r},{float(sun['elevation_deg'])!r}")
        elif what == "relight-prior":
            prior = summary.get("relight_prior")
            if prior is not None:
                print(",".join(repr(float(v)) for v in prior))
        else:
            print(__doc__, file=sys.stderr)
            return 2
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"mapwide: {path}: no {what} in the summary ({e})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
