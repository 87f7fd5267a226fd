"""Compare the methods on your own map: ``compare --height FILE`` (or ``--normal FILE``).

    .venv/bin/python examples/user_map.py --out out/user_map            # makes a height PNG, compares
    ./run cli compare --out out/mine --scene disk --height my_height.png  # the same with your file

Here the "user" map is a 16-bit PNG of hexagonal cells made on the spot, so the example runs
anywhere; the report then has a fourth scene, "user": a plane under a sun showing that map.
"""
import argparse
from pathlib import Path

import numpy as np

from perturbed_brdf import cli
from perturbed_brdf.core import imageio


def cells(n: int = 256) -> np.ndarray:
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n * 6
    q = x * 2 / np.sqrt(3)
    r = y - x / np.sqrt(3)
    d = np.minimum(np.abs(np.sin(np.pi * q)), np.minimum(np.abs(np.sin(np.pi * r)), np.abs(np.sin(np.pi * (q + r)))))
    return np.clip(d * 1.5, 0, 1).astype(np.float32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/user_map")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    height = out / "cells_height.png"
    imageio.write_image(height, cells(), fmt="png16")
    return cli.main(["compare", "--out", str(out), "--quick", "--scene", "disk", "--height", str(height)])


if __name__ == "__main__":
    raise SystemExit(main())
