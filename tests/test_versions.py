"""The supported Blender versions have one home (blender-versions.txt) that the rest agrees with."""
import re
import tomllib

from conftest import BPY_VERSION_STR, ROOT


def _versions() -> list[str]:
    lines = (ROOT / "blender-versions.txt").read_text().splitlines()
    return [v.strip() for v in lines if v.strip() and not v.startswith("#")]


def _key(v: str) -> tuple[int, ...]:
    return tuple(int(x) for x in v.split("."))


def test_the_default_environment_pins_the_newest_listed_version():
    vs = _versions()
    assert vs == sorted(vs, key=_key, reverse=True) and len(set(vs)) == len(vs)
    lock = re.search(r"^bpy==(\S+)$", (ROOT / "requirements.lock").read_text(), re.M).group(1)
    assert lock == vs[0]
    assert BPY_VERSION_STR in vs  # this run tests one of them


def test_manifest_minimum_is_the_oldest_tested_version_and_readme_lists_each():
    manifest = tomllib.loads((ROOT / "addon/perturbed_brdf/blender_manifest.toml").read_text())
    oldest = _key(_versions()[-1])
    assert _key(manifest["blender_version_min"])[:2] == oldest[:2]
    assert "website" not in manifest or "example.invalid" not in manifest["website"]
    readme = (ROOT / "README.md").read_text()
    for v in _versions():
        assert f"`bpy=={v}`" in readme, v
