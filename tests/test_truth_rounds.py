"""The truth in rounds and its cache (jobs.truth_rounds, harness.cache), without Blender: a fake
renderer whose images are a known image plus noise that falls as 1/sqrt(samples), seeded."""
import json
import math
import shutil

import numpy as np
import pytest

from conftest import ROOT
from perturbed_brdf.core import imageio
from perturbed_brdf.harness import cache
from perturbed_brdf.jobs import truth_rounds
from perturbed_brdf.reports import truth

SHAPE = (24, 32, 3)
TRUE = np.linspace(0.1, 0.9, np.prod(SHAPE)).reshape(SHAPE)
SIGMA = 0.2  # one sample's noise


class FakeRenderer:
    """Renders (seed, path) at m samples: TRUE + N(0, SIGMA^2 / m), the seed the generator's."""

    def __init__(self):
        self.calls = []

    def __call__(self, renders, m):
        self.calls.append((m, [s for s, _ in renders]))
        for s, path in renders:
            noise = np.random.default_rng(s).normal(0, SIGMA / math.sqrt(m), SHAPE)
            imageio.write_image(path, (TRUE + noise).astype(np.float32))


def _rows(tmp_path, row_samples, n=2):
    """Rows at their own samples, noisier than any truth: classic-like (noise only)."""
    paths = []
    for i in range(n):
        p = tmp_path / f"row{i}.exr"
        img = TRUE + np.random.default_rng(100 + i).normal(0, SIGMA / math.sqrt(row_samples), SHAPE)
        imageio.write_image(p, img.astype(np.float32))
        paths.append(p)
    return paths


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV, str(d))
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    return d


def _read(p):
    return imageio.read_image(p)[0][..., :3].astype(np.float64)


def test_rounds_stop_once_the_margin_holds_with_the_safety_factor_and_the_last_round_is_the_truth(tmp_path,
                                                                                                cache_dir):
    rows, fake = _rows(tmp_path, 4), FakeRenderer()
    out = tmp_path / "out"
    out.mkdir()
    e = truth_rounds.render(fake, {"scene": "a"}, rows, out, "t", samples=4, cap=4096)
    # first round 4 x the rows' samples with seeds 1, 2; more rounds with the next seeds, each larger
    assert fake.calls[0] == (16, [1, 2]) and [c[1] for c in fake.calls] == [[2 * r + 1, 2 * r + 2]
                                                                           for r in range(len(fake.calls))]
    assert e["rounds"] == [c[0] for c in fake.calls] and e["rounds"] == sorted(e["rounds"]) and len(e["rounds"]) >= 2
    assert e["samples"] == e["rounds"][-1] < 4096 and e["rendered_samples"] == sum(e["rounds"])
    assert e["seeds"] == [2 * len(e["rounds"]) - 1, 2 * len(e["rounds"])] and not e["cached"]
    a, b = (_read(p) for p in e["paths"])
    # the truth's two images are the last round's renders (the fake's noise, redrawn here)
    for img, seed in zip((a, b), e["seeds"]):
        want = TRUE + np.random.default_rng(seed).normal(0, SIGMA / math.sqrt(e["samples"]), SHAPE)
        assert np.abs(img - want).max() < 1e-6

    def margin(x, y):  # the criterion's margin, recomputed
        noise = math.sqrt(np.mean((x - y) ** 2)) / 2
        return min(math.sqrt(np.mean(((x + y) / 2 - _read(r)) ** 2)) for r in rows) / noise
    assert margin(a, b) >= truth.TRUTH_MARGIN * truth.SAFETY  # held with the safety factor (the cap was not reached)
    # ... and did not hold at the round before (each round was needed)
    prev = e["history"][-2]
    assert prev[1] < truth.TRUTH_MARGIN * truth.SAFETY and [h[0] for h in e["history"]] == e["rounds"]
    assert not list(out.glob("*round*"))  # the rounds' own renders are gone


def test_a_cap_is_never_exceeded_and_a_short_truth_says_so(tmp_path, cache_dir):
    rows, fake = _rows(tmp_path, 4), FakeRenderer()
    e = truth_rounds.render(fake, None, rows, tmp_path, "t", samples=4, cap=4)
    assert e["rounds"] == [4] and fake.calls == [(4, [1, 2])] and e["key"] is None and e["samples"] == 4
    assert not cache_dir.exists()  # no key: nothing stored


def test_a_second_run_renders_nothing_and_a_changed_input_renders_again(tmp_path, cache_dir):
    rows = _rows(tmp_path, 4)
    first, again, changed = FakeRenderer(), FakeRenderer(), FakeRenderer()
    for d in "1234":
        (tmp_path / d).mkdir()
    e1 = truth_rounds.render(first, {"scene": "a", "map": b"\x00\x01"}, rows, tmp_path / "1", "t", 4, 256)
    e2 = truth_rounds.render(again, {"map": b"\x00\x01", "scene": "a"}, rows, tmp_path / "2", "t", 4, 256)
    assert again.calls == [] and e2["cached"] and e2["rendered_rounds"] == 0 and e2["key"] == e1["key"]
    assert e2["rounds"] == e1["rounds"] and e2["seeds"] == e1["seeds"]
    for p, q in zip(e1["paths"], e2["paths"]):
        assert np.array_equal(_read(p), _read(q))
    e3 = truth_rounds.render(changed, {"scene": "a", "map": b"\x00\x02"}, rows, tmp_path / "3", "t", 4, 256)
    assert changed.calls and not e3["cached"] and e3["key"] != e1["key"]
    # another schedule (the rows' samples) is another key too
    assert truth_rounds.render(FakeRenderer(), {"scene": "a", "map": b"\x00\x01"}, rows, tmp_path / "4", "t", 8,
                               512)["key"] != e1["key"]


def test_a_cached_truth_too_short_for_closer_rows_is_continued_not_rerendered(tmp_path, cache_dir):
    (tmp_path / "1").mkdir()
    (tmp_path / "2").mkdir()
    first = FakeRenderer()
    e1 = truth_rounds.render(first, {"scene": "a"}, _rows(tmp_path, 4), tmp_path / "1", "t", 4, 4096)
    closer, more = _rows(tmp_path, 64), FakeRenderer()  # rows with less noise need a longer truth
    e2 = truth_rounds.render(more, {"scene": "a"}, closer, tmp_path / "2", "t", 4, 4096)
    assert e2["cached"] and e2["rounds"][:len(e1["rounds"])] == e1["rounds"] and e2["samples"] > e1["samples"]
    assert e2["rendered_samples"] == sum(e2["rounds"][len(e1["rounds"]):])
    assert [c[1] for c in more.calls][0] == list(truth.seeds_of_round(len(e1["rounds"])))  # the next seeds
    e3 = truth_rounds.render(FakeRenderer(), {"scene": "a"}, closer, tmp_path / "2", "t", 4, 4096)
    assert e3["samples"] == e2["samples"] and e3["rendered_rounds"] == 0  # the longer truth replaced it


def test_no_cache_neither_reads_nor_writes(tmp_path, cache_dir, monkeypatch):
    rows = _rows(tmp_path, 4)
    truth_rounds.render(FakeRenderer(), {"scene": "a"}, rows, tmp_path, "t", 4, 64)
    monkeypatch.setenv(cache.ENV_OFF, "1")
    fake = FakeRenderer()
    e = truth_rounds.render(fake, {"scene": "a"}, rows, tmp_path, "t", 4, 64)
    assert fake.calls and not e["cached"]


def test_a_damaged_entry_is_a_miss_and_an_unwritable_cache_fails_nothing(tmp_path, cache_dir, monkeypatch):
    rows = _rows(tmp_path, 4)
    e = truth_rounds.render(FakeRenderer(), {"scene": "a"}, rows, tmp_path, "t", 4, 64)
    entry = next(cache_dir.rglob("entry.json")).parent
    (entry / "a.exr").unlink()
    fake = FakeRenderer()
    assert not truth_rounds.render(fake, {"scene": "a"}, rows, tmp_path, "t", 4, 64)["cached"] and fake.calls
    (entry / "entry.json").write_text("{not json")
    assert not truth_rounds.render(FakeRenderer(), {"scene": "a"}, rows, tmp_path, "t", 4, 64)["cached"]
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(cache.ENV, str(blocker / "cache"))  # under a file: cannot be created
    assert truth_rounds.render(FakeRenderer(), {"scene": "a"}, rows, tmp_path, "t", 4, 64)["samples"] == e["samples"]


def test_next_samples_fits_the_margins_growth_from_1_5_to_4_times_within_the_cap():
    target = truth.TRUTH_MARGIN * truth.SAFETY
    assert truth.next_samples([(64, target)], 1024) is None and truth.next_samples([(64, None)], 1024) is None
    assert truth.next_samples([(1024, 1.0)], 1024) is None
    # after one round the square-root law: margin x1.5 needs samples x2.25 (+10 %)
    assert truth.next_samples([(64, target / 1.5)], 4096) == math.ceil(1.1 * 64 * 2.25)
    assert truth.next_samples([(64, target * 0.95)], 4096) == 96  # at least 1.5 times
    assert truth.next_samples([(64, 1.0)], 4096) == 256 and truth.next_samples([(64, 1.0)], 200) == 200
    # margins that grew as the samples themselves (power 1): the next round asks for that power
    assert truth.next_samples([(64, target / 8), (256, target / 2)], 4096) == math.ceil(1.1 * 256 * 2)
    # a power outside [1/2, 3/2] is clamped: margins that did not grow ask the square-root law
    assert truth.next_samples([(64, target / 2), (128, target / 2)], 4096) == 512


def test_the_source_key_changes_with_any_shader_or_building_file(tmp_path):
    pkg = tmp_path / "repo" / "addon" / "perturbed_brdf"
    shutil.copytree(ROOT / "addon" / "perturbed_brdf", pkg)
    shutil.copytree(ROOT / "osl", tmp_path / "repo" / "osl")
    base = cache.source_parts(pkg)
    assert base == cache.source_parts(pkg) and base != {}
    osl = tmp_path / "repo" / "osl" / "perturbed_brdf.osl"
    osl.write_text(osl.read_text() + "\n// changed\n")
    assert cache.source_parts(pkg) != base
    osl.write_text(osl.read_text().replace("\n// changed\n", ""))
    assert cache.source_parts(pkg) == base
    (pkg / "harness" / "scene_build.py").write_text((pkg / "harness" / "scene_build.py").read_text() + "\n#\n")
    assert cache.source_parts(pkg) != base


def test_cache_keys_hash_bytes_and_ignore_dict_order():
    assert cache.key({"a": 1, "b": b"xy"}) == cache.key({"b": b"xy", "a": 1}) != cache.key({"a": 1, "b": b"xz"})
    assert json.loads(json.dumps(cache.key({"a": [1, 2]})))
