"""The truth's cache in real comparisons: a second run renders no truth and shows the same one,
a changed map renders it again, --no-cache renders afresh; and the key sees every input of the
built scene (the shader's text, a map's pixels, a lamp, the camera) and nothing run-specific."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST, ROOT, call_in_blender
from perturbed_brdf.core import imageio
from perturbed_brdf.harness import cache

ARGS = ["--quick", "--scene", "disk", "--methods", "exact", "--sines", "exact", "--variants", "exact/map",
        "--no-timing", "--resolution", "32", "24"]


def _run(out, cache_dir, height, *extra):
    env = dict(__import__("os").environ, **{cache.ENV: str(cache_dir)})
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(out), *ARGS,
                        "--height", str(height), *extra], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env=env)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((out / "results.json").read_text())
    return {s["name"]: s["exponents"][0]["truth"] for s in r["scenes"]}, (out / "report.md").read_text()


def _pixels(out, t):
    return [imageio.read_image(out / p)[0][..., :3] for p in t["renders"]]


@pytest.mark.skipif(not NEWEST, reason="the cache's use is version-independent (the key, which names the Blender, is "
                                       "checked on every one below): the newest Blender only")
def test_a_second_run_renders_no_truth_and_a_changed_map_renders_it_again(tmp_path):
    height = tmp_path / "h.exr"
    yy, xx = np.mgrid[0:64, 0:64] / 63.0
    imageio.write_image(height, (0.5 + 0.25 * np.sin(6 * xx) * np.cos(5 * yy)).astype(np.float32)[..., None])
    c = tmp_path / "cache"
    first, md1 = _run(tmp_path / "1", c, height)
    assert all(not t["cached"] and t["rendered_rounds"] == len(t["rounds"]) for t in first.values()), first
    assert "; rendered in this run)" in md1
    again, md2 = _run(tmp_path / "2", c, height)
    assert all(t["cached"] and t["rendered_rounds"] == 0 for t in again.values()), again
    assert "; from the cache)" in md2 and "rendered in this run" not in md2
    for name in first:
        assert again[name]["samples"] == first[name]["samples"]
        for a, b in zip(_pixels(tmp_path / "1", first[name]), _pixels(tmp_path / "2", again[name])):
            assert np.array_equal(a, b)
    # the user's map changes by a few texels: its scene's truth is rendered again, the disk's is not
    img = imageio.read_image(height)[0]
    img[10:14, 20:24] += 0.2
    imageio.write_image(height, img)
    changed, _ = _run(tmp_path / "3", c, height)
    assert changed["disk"]["cached"] and not changed["user"]["cached"], changed
    fresh, md4 = _run(tmp_path / "4", c, height, "--no-cache")
    assert all(not t["cached"] for t in fresh.values()) and "from the cache" not in md4


def test_the_key_sees_the_shader_the_maps_the_lamp_and_the_camera_and_not_the_run():
    r = call_in_blender("truth_key_cases.changes", timeout=600)
    assert r["rebuilt_elsewhere"] == r["base"], "a build in another folder must have the same key"
    for what in ("shader_text", "normal_map_texel", "lamp_energy", "camera_lens", "exponent_node", "resolution"):
        assert r[what] != r["base"], what
