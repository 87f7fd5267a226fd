"""The material in an artist's scene, through the installed extension (tests/inside_blender/
artist_scene.py): every case against Cycles' own Diffuse BSDF + Normal Map node, lit by the
same Blender lamps. Also the README's headless snippet, run as written."""
import re

import pytest

import artist_run
from artist_run import EXT
from conftest import BPY_VERSION, ROOT


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """The extension zip built and installed, with Blender's own tooling, into a user folder."""
    return artist_run.install(tmp_path_factory.mktemp("artist"))


def _readme_snippet() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- headless-snippet -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no headless snippet"
    return m.group(1)


def test_the_readmes_headless_snippet_enables_the_installed_extension(user):
    snippet = _readme_snippet()
    p = artist_run.python(snippet + "\nprint('ENABLED')\n", user)
    assert p.returncode == 0 and "ENABLED" in p.stdout, p.stdout[-2000:] + p.stderr[-3000:]
    # the snippet is needed: without addon_enable the pip module starts with factory settings
    without = "\n".join(line for line in snippet.splitlines() if "addon_enable" not in line)
    p = artist_run.python(without, user)
    assert p.returncode != 0 and "AssertionError" in p.stderr, p.stdout[-2000:] + p.stderr[-3000:]


@pytest.fixture(scope="module", params=["osl", "nodes"])
def results(request, user, tmp_path_factory):
    r = artist_run.run_all(user, request.param, tmp_path_factory.mktemp(f"artist_{request.param}"))
    r["backend"] = request.param
    return r


def test_it_ran_the_installed_extension(results):
    assert not results["dev_tree_imported"]
    assert results["operator_module"].startswith(EXT)


def test_front_faces_match_blenders_normal_map_node_and_diffuse_bsdf(results):
    for kind in ("cube", "mirrored_plane", "two_uv_plane"):
        r = results["objects"][kind]
        assert r["lit"] > 1000 and r["max_rel"] < 0.01, (kind, r)
    # the smooth sphere: within 1 % but for a few pixels on its shadow terminator, where the
    # light grazes (N.L -> 0 magnifies any difference)
    r = results["objects"]["sphere"]
    assert r["p99_rel"] < 0.01 and r["over_1pct"] <= 0.005 * r["lit"], r


def test_back_faces_match_blenders_normal_map_node(results):
    r = results["back_face"]
    assert r["lit"] > 1000 and r["max_rel"] < 0.01, r


def test_lamps_radiometry_matches_cycles_per_pixel(results):
    for kind in ("sun", "point", "spot"):
        r = results["lamp_types"][kind]
        assert r["lit"] > 1000 and r["max_rel"] < 0.01, (kind, r)
    # the area lamp as its power from the centre: an approximation, its error measured
    area, large = results["lamp_types"]["area"], results["lamp_types"]["area_large"]
    assert abs(area["mean_ratio"] - 1.0) < 0.02 and area["max_rel"] < 0.03, area
    assert abs(area["mean_ratio"] - 1.0) > 1e-3  # it is an approximation: the test can tell
    assert large["max_rel"] > area["max_rel"]  # ... which worsens as the lamp grows
    # model only what a scene needs: a lone plane casts no shadow, a sun needs no falloff
    assert all(r["shadows"].startswith("none") for r in results["lamp_types"].values())
    assert "no falloff code: only suns" in results["lamp_types"]["sun"]["built"]
    assert "falloff" not in results["lamp_types"]["point"]["built"]


def test_shadows_match_cycles_on_both_backends(results):
    """OSL traces its shadow rays; the node material (Cycles SVM, as every GPU renders it) is
    shadowed by Cycles' own through its Diffuse BSDF (``shadowed_surface``)."""
    for kind in ("sun", "point", "sun_below"):  # sun_below: on a back face
        r = results["shadows"][kind]
        assert r["cast_shadow_off"]["max_rel"] < 0.01, (kind, r)  # Cast Shadow off is followed
        assert r["shadows"].startswith("traced" if results["backend"] == "osl" else "the engine's own"), r
        assert r["shadowed_native"] > 100 and r["differ_off_border"] == 0, (kind, r)


def test_lamp_edits_are_followed(results):
    r = results["lamp_state"]
    steps = ["wired", "hidden", "renamed", "type_changed", "deleted_data", "deleted_operator"]
    if BPY_VERSION >= (4, 5):
        steps.append("exposure_temperature")
    for step in steps:
        assert r[step]["max_rel"] < 0.01 and r[step]["lit"] > 500, (step, r[step])
    assert r["renamed_record"] == ["Sun", "Point", "Key light"]
    assert r["record_lamps"] == ["Point"] and r["lamp_nodes"] == 1


def test_a_plain_world_drives_the_ambient_term(results):
    r = results["world_ambient"]
    assert r["ambient"].startswith("the world's colour")
    assert max(abs(a - b) for a, b in zip(r["ours_mean"], r["expected"])) < 1e-5, r
    assert abs(r["doubled"] - 2.0) < 1e-5
    # a textured world is not a plain colour: re-wired to the material's own Ambient (0 here)
    assert r["ambient_after_sky"].startswith("the material's Ambient: the world is not a plain colour"), r
    assert r["ours_after_sky_mean"] == 0.0
    # Cycles' own Lambert under the same uniform sky, without relief: kd x world radiance
    assert max(abs(a / b - 1.0) for a, b in zip(r["native_flat_mean"], r["expected"])) < 0.01, r
