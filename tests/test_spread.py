"""The neighbour spread (core.spread) against independent float64 computations: every adjacent
pair's angle by acos of a dot product in plain loops, and analytic maps (a checkerboard of two
tilts, a sine relief)."""
import math

import numpy as np
import pytest

from perturbed_brdf.core import spread


def _tilted(deg_x: float, deg_y: float = 0.0) -> np.ndarray:
    x, y = math.tan(math.radians(deg_x)), math.tan(math.radians(deg_y))
    v = np.array([x, y, 1.0])
    return v / np.linalg.norm(v)


def _checker(h: int, w: int, cell: int, apart_deg: float) -> np.ndarray:
    """Two tilts ``apart_deg`` apart (about the y axis, +- half each way), in cells of ``cell``."""
    a, b = _tilted(apart_deg / 2), _tilted(-apart_deg / 2)
    yy, xx = np.mgrid[0:h, 0:w]
    pick = ((yy // cell + xx // cell) % 2).astype(bool)
    return np.where(pick[..., None], a, b)


def _all_pairs(n: np.ndarray, wrap: bool) -> np.ndarray:
    """Every adjacent pair's angle in degrees, one pair at a time (acos, float64, clipped)."""
    h, w, _ = n.shape
    out = []
    for y in range(h):
        for x in range(w):
            for dy, dx in ((0, 1), (1, 0)):
                yy, xx = y + dy, x + dx
                if wrap:
                    yy, xx = yy % h, xx % w
                elif yy >= h or xx >= w:
                    continue
                if (yy, xx) == (y, x):
                    continue
                c = float(np.dot(n[y, x], n[yy, xx]) / (np.linalg.norm(n[y, x]) * np.linalg.norm(n[yy, xx])))
                out.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
    return np.array(out)


def test_a_checkerboard_of_two_tilts_20_degrees_apart_has_its_edges_at_20_degrees():
    cell = 8
    r = spread.measure(_checker(32, 48, cell, 20.0))
    assert r["pairs"] == 2 * 32 * 48
    assert r["max_deg"] == pytest.approx(20.0, abs=1e-5)
    # wrapped, every cell boundary is an edge: one pair in ``cell`` across and down
    assert r["share_above_deg"]["10"] == pytest.approx(1 / cell)
    assert r["share_above_deg"]["1"] == r["share_above_deg"]["10"]
    assert r["p50_deg"] == pytest.approx(0.0, abs=spread.BIN_DEG)
    assert r["p90_deg"] == pytest.approx(20.0, abs=spread.BIN_DEG)  # 12.5 % of the pairs are edges


@pytest.mark.parametrize("edges", spread.EDGES)
def test_the_record_agrees_with_every_pair_measured_alone(edges):
    """Random normals, mostly alike, some far apart: the largest angle to 1e-9 degrees, each
    percentile within a bin of numpy's percentile of the pairs, each share exactly."""
    rng = np.random.default_rng(7)
    n = np.array([0.0, 0.0, 1.0]) + 0.05 * rng.standard_normal((9, 13, 3))
    n[rng.random((9, 13)) < 0.1] += 0.8 * rng.standard_normal(3)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    ref = _all_pairs(n, edges == "wrap")
    r = spread.measure(n, edges)
    assert r["pairs"] == ref.size
    assert r["max_deg"] == pytest.approx(ref.max(), abs=1e-5)  # float32
    for p in spread.PERCENTILES:
        want = np.percentile(ref, p, method="inverted_cdf")
        assert want - 1e-9 <= r[f"p{p:g}_deg"] <= want + spread.BIN_DEG + 1e-9, (p, r, want)
    for t in spread.SHARE_ABOVE_DEG:  # no pair sits within a bin of a threshold here
        assert not np.any(np.abs(ref - t) < spread.BIN_DEG)
        assert r["share_above_deg"][f"{t:g}"] == pytest.approx(np.mean(ref > t))


def test_a_map_added_in_bands_is_measured_as_the_whole_map():
    rng = np.random.default_rng(3)
    n = rng.standard_normal((37, 11, 3))
    n[..., 2] = np.abs(n[..., 2]) + 0.5
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    whole = spread.measure(n)
    for cuts in ([1], [5, 6, 26], [36]):
        s = spread.Spread("wrap")
        for band in np.split(n, cuts):
            s.add(band)
        assert s.record() == whole


def test_a_sine_relief_spreads_as_its_slope_changes():
    """h = a sin(2 pi x / period): the normal's tilt is atan(h'), the angle between adjacent texels
    the change of that tilt: largest where h' changes fastest, all in the x direction."""
    a, period, w = 3.0, 40, 80
    x = np.arange(w, dtype=np.float64)
    slope = a * 2 * math.pi / period * np.cos(2 * math.pi * x / period)
    tilt = np.arctan(slope)
    n = np.stack([-np.sin(tilt), np.zeros(w), np.cos(tilt)], axis=-1)[None].repeat(4, axis=0)
    want = np.degrees(np.abs(np.diff(np.concatenate([tilt, tilt[:1]]))))
    r = spread.measure(n)
    assert r["max_deg"] == pytest.approx(want.max(), abs=1e-5)
    assert r["share_above_deg"]["1"] == pytest.approx(np.mean(want > 1.0) / 2)  # the down pairs are 0


def test_a_broken_normal_counts_as_unlike_its_neighbours_and_bad_input_is_refused():
    n = np.tile(np.array([0.0, 0.0, 1.0]), (4, 4, 1))
    n[1, 1] = np.nan
    r = spread.measure(n)
    assert r["max_deg"] == 180.0 and r["share_above_deg"]["10"] == pytest.approx(4 / 32)
    with pytest.raises(ValueError, match="rows x W x 3"):
        spread.measure(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="edges"):
        spread.Spread("mirror")


@pytest.mark.parametrize("apart_deg", [0.5, 5.0, 20.0, 60.0])
@pytest.mark.parametrize("exponent", [1.0, 20.0, 1000.0])
def test_the_lobe_loss_is_what_an_unrenormalized_blend_loses_at_the_peak(apart_deg, exponent):
    """Two unit normals blended evenly (a linear filter between two texels): the specular lobe
    cos^n of the blend m against that of m / |m|, along m's own direction (the peak)."""
    a, b = _tilted(apart_deg / 2, 3.0), _tilted(-apart_deg / 2, 3.0)
    m = 0.5 * (a + b)
    peak = m / np.linalg.norm(m)
    want = 1.0 - float(np.dot(m, peak)) ** exponent / float(np.dot(peak, peak)) ** exponent
    angle = math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b)))  # float64
    assert spread.lobe_loss(angle, exponent) == pytest.approx(want, rel=1e-9, abs=1e-15)
    assert float(spread.pair_angles(a, b)) == pytest.approx(angle, abs=2e-7)  # float32
