"""Baking: analytic surfaces, third-party maps, round trips, metadata, and every bad input."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from perturbed_brdf.core import bake, imageio
from conftest import NEWEST, NTP_DATA

pytestmark = pytest.mark.skipif(not NEWEST, reason="the bake command runs no Blender (numpy and OpenImageIO, one "
                                                   "pinned wheel in every environment): "
                                                   "the newest Blender only")


def angle_deg(a, b):
    """Angle between unit vectors, accurate near 0 (atan2 of cross and dot)."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


# ---------------------------------------------------------------- analytic surfaces

def test_tilted_plane_is_exact():
    """h = a x + b y (rows down): every interior normal is exact; central differences of a
    linear function have no discretization error."""
    H, W, a, b, k = 40, 50, 0.01, -0.02, 7.0
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    h = a * x + b * y
    n = bake.normals_from_height(h, k, "central", "clamp")
    # dh/du = a per texel, dh/dv = -b (v is up); normal = normalize(-k a, k b, 1)
    expect = unit(np.array([-k * a, k * b, 1.0]))
    assert np.max(angle_deg(n[1:-1, 1:-1], expect)) < 1e-3
    for f in ("sobel", "scharr"):
        assert np.max(angle_deg(bake.normals_from_height(h, k, f, "clamp")[1:-1, 1:-1], expect)) < 1e-3


def test_sine_field_matches_its_derivative_within_the_derived_error():
    """h = A sin(2 pi x / P): central differences give A (2pi/P) cos() * sinc(2pi/P); the
    slope error is 1 - sin(w)/w ~ w^2/6 relative, which bounds the angle error."""
    W, P, A, k = 64, 16, 0.5, 3.0
    x = np.arange(W)
    h = np.tile(A * np.sin(2 * np.pi * x / P), (8, 1))
    n = bake.normals_from_height(h, k, "central", "wrap")
    w = 2 * np.pi / P
    slope = k * A * w * np.cos(w * x)
    exact = unit(np.stack([-slope, 0 * slope, np.ones_like(slope)], -1))
    bound = np.degrees(np.max(np.abs(slope)) * (1 - np.sin(w) / w))  # d(angle) <= d(slope)
    err = angle_deg(n[3], exact)
    assert err.max() <= bound * 1.01 and err.max() > bound * 0.5  # the derived error, not zero


def test_sphere_cap_offset_angle():
    """A spherical cap of radius R texels: the offset angle at distance r is asin(r / R)."""
    N, R = 101, 200.0
    y, x = np.mgrid[0:N, 0:N] - N // 2
    r2 = (x * x + y * y).astype(np.float64)
    h = np.sqrt(R * R - r2)
    n = bake.normals_from_height(h / 10.0, 10.0, "central", "clamp")  # heights in texels
    dg = np.degrees(np.arccos(n[..., 2]))
    expect = np.degrees(np.arcsin(np.sqrt(r2) / R))
    inner = r2 < 40 ** 2
    # central difference on a sphere: slope error O((1/R)^2) relative -> far below 0.05 deg
    assert np.max(np.abs(dg - expect)[inner]) < 0.05
    # the tilt direction points away from the centre (downhill is outward), in OpenGL v-up
    tx = bake.decode_layout(bake.encode_layout(n, "cos_sin_tilt"), "cos_sin_tilt")
    p = (N // 2 + 20, N // 2)  # 20 rows below the centre: downhill is -v
    assert tx.tilt[p][1] < -0.99


def test_wrap_vs_clamp_at_the_border():
    h = np.zeros((6, 6))
    h[:, -1] = 1.0  # a step at the last column
    wrap = bake.normals_from_height(h, 1.0, "central", "wrap")
    clamp = bake.normals_from_height(h, 1.0, "central", "clamp")
    # wrap: the first column sees the step across the seam (neighbour at -1 is height 1)
    assert wrap[2, 0, 0] > 0.4 and abs(clamp[2, 0, 0]) < 1e-7
    # last column: wrap sees (h[0] - h[-2]) / 2 = 0; clamp sees (h[-1] - h[-2]) / 2 = 0.5
    assert abs(wrap[2, -1, 0]) < 1e-7 and clamp[2, -1, 0] < -0.4


def test_bands_equal_whole_image(tmp_path):
    rng = np.random.default_rng(3)
    h = rng.random((177, 128)).astype(np.float32)  # odd, non-square
    src = tmp_path / "h.exr"
    imageio.write_image(src, h[..., None], "exr")
    for edges in ("wrap", "clamp"):
        opts = bake.BakeOptions(strength=4, edges=edges, filter="sobel", layout="cos_sin_tilt")
        bake.bake_file(src, tmp_path / "a.exr", opts, band_rows=7)
        bake.bake_file(src, tmp_path / "b.exr", opts, band_rows=1000)
        a, _ = imageio.read_image(tmp_path / "a.exr")
        b, _ = imageio.read_image(tmp_path / "b.exr")
        assert a.shape == (177, 128, 4) and np.array_equal(a, b)
        whole = bake.encode_layout(bake.normals_from_height(h, 4, "sobel", edges), "cos_sin_tilt")
        assert np.max(np.abs(a - whole)) < 1e-6


# ---------------------------------------------------------------- third-party maps

@pytest.mark.parametrize("height,ref", [("ntp_heightfield.png", "ntp_heightfield_gimp.png"),
                                        ("squiggles.png", "squiggles_ntp_quick.png")])
def test_reproduces_other_tools_normal_maps(tmp_path, height, ref):
    out, nout = tmp_path / "o.exr", tmp_path / "n.exr"
    p = cli("bake", NTP_DATA / height, "-o", out, "--strength", 10, "--edges", "wrap",
            "--normal-out", nout)
    assert p.returncode == 0, p.stderr
    ours, _ = imageio.read_image(nout)
    theirs, _ = imageio.read_image(NTP_DATA / ref)
    a = angle_deg(bake.decode_normals(ours)[0], bake.decode_normals(theirs[..., :3])[0])
    assert a.mean() <= 0.5 and np.percentile(a, 99) <= 1.5
    # and the offset map agrees with that normal map
    tx, meta = bake.load_offset_map(out)
    assert meta["strength"] == 10 and meta["edges"] == "wrap" and meta["source"] == "height"
    n = bake.decode_normals(ours)[0]
    assert np.max(np.abs(tx.cos - n[..., 2])) < 1e-6


def test_opengl_and_directx_maps_give_the_same_normals():
    gl, info = imageio.read_image(NTP_DATA / "r_normal_map.png")
    dx, _ = imageio.read_image(NTP_DATA / "r_normal_map_reversed_y.png")
    assert info.alpha_channel == 3
    a = angle_deg(bake.decode_normals(gl[..., :3], "opengl")[0],
                  bake.decode_normals(dx[..., :3], "directx")[0])
    assert np.percentile(a, 99) <= 0.5


def test_alpha_is_never_height(tmp_path):
    rng = np.random.default_rng(1)
    rgba = np.concatenate([np.repeat(rng.random((16, 16, 1)), 3, -1), rng.random((16, 16, 1))], -1)
    src = tmp_path / "h.png"
    imageio.write_image(src, rgba.astype(np.float32), "png16")
    grey = tmp_path / "g.png"
    imageio.write_image(grey, rgba[..., :1].astype(np.float32), "png16")
    for s, ch in ((src, None), (src, 1)):
        bake.bake_file(s, tmp_path / "a.exr", bake.BakeOptions(strength=3, channel=ch))
        bake.bake_file(grey, tmp_path / "b.exr", bake.BakeOptions(strength=3))
        a, b = imageio.read_image(tmp_path / "a.exr")[0], imageio.read_image(tmp_path / "b.exr")[0]
        assert np.max(np.abs(a - b)) < 1e-5  # mean of three equal values: float rounding only
    with pytest.raises(imageio.ImageError, match="channel 3 is not a colour channel"):
        bake.bake_file(src, tmp_path / "c.exr", bake.BakeOptions(channel=3))


def test_normal_map_encodings_and_invalid_texels():
    n = unit(np.array([[0.3, -0.2, 0.9], [0.0, 0.0, 1.0], [0.5, 0.5, 0.7]]))
    rgb = (n + 1) / 2
    for enc, v in (("rgb", rgb), ("zzero", np.concatenate([rgb[:, :2], n[:, 2:]], -1)),
                   ("xy", np.concatenate([rgb[:, :2], np.zeros((3, 1))], -1))):
        got, bad = bake.decode_normals(v, "opengl", enc)
        assert not bad.any() and np.max(angle_deg(got, n)) < 1e-4, enc
    broken = np.array([[0.5, 0.5, 0.5], [np.nan, 0.5, 1.0], [0.5, 0.5, 0.2], [0.9, 0.9, 0.5]])
    got, bad = bake.decode_normals(broken)
    assert bad.tolist() == [True, True, True, True]
    assert np.array_equal(got, np.tile([0, 0, 1.0], (4, 1)))


def test_invalid_normals_are_counted_in_a_warning(tmp_path):
    v = np.full((4, 4, 3), 0.5, np.float32)
    v[..., 2] = 1.0
    v[0, 0] = (0.5, 0.5, 0.5)  # zero length
    v[1, 1] = (np.nan, 0.5, 1.0)
    src = tmp_path / "n.exr"
    imageio.write_image(src, v, "exr")
    p = cli("bake", src, "-o", tmp_path / "o.exr", "--from", "normal")
    assert p.returncode == 0 and "2 texels are not normals" in p.stderr


# ---------------------------------------------------------------- formats and metadata

@pytest.mark.parametrize("fmt,ext", [("exr", ".exr"), ("exr-half", ".exr"), ("png16", ".png"),
                                     ("tiff16", ".tif"), ("png8", ".png")])
@pytest.mark.parametrize("layout", list(bake.LAYOUTS))
def test_round_trip_and_metadata(tmp_path, fmt, ext, layout):
    rng = np.random.default_rng(5)
    h = rng.random((33, 21)).astype(np.float32)
    src = tmp_path / "h.exr"
    imageio.write_image(src, h[..., None], "exr")
    out = tmp_path / f"o{ext}"
    opts = bake.BakeOptions(strength=2.5, layout=layout, format=fmt, filter="scharr", edges="clamp")
    bake.bake_file(src, out, opts)
    tx, meta = bake.load_offset_map(out)
    assert meta["layout"] == layout and meta["format"] == fmt and meta["strength"] == 2.5
    assert meta["filter"] == "scharr" and meta["edges"] == "clamp" and meta["source_file"] == "h.exr"
    n = bake.normals_from_height(h, 2.5, "scharr", "clamp")
    step = bake.cos_step_near_one(fmt, layout)  # twice the storage's where cos is signed (normal)
    assert np.max(np.abs(tx.cos - n[..., 2])) <= max(step, 1e-7) * 0.51 + 1e-7
    # offset angle error: bounded by the worst case near cos = 1
    dg_err = np.abs(np.degrees(np.arccos(np.clip(tx.cos, -1, 1))) - np.degrees(np.arccos(n[..., 2])))
    assert dg_err.max() <= bake.quantization_angle_error_deg(fmt, layout) * 1.01 + 1e-4


def test_quantization_table_is_what_the_storage_does():
    """The printed 8-bit estimate: cos = 1 - q/2 (just over) rounds to 1 in 8-bit storage."""
    q = 1 / 255
    c = np.float32(1 - q / 2 + 1e-6)
    assert np.round(c * 255) / 255 == 1.0
    assert bake.quantization_angle_error_deg("png8") == pytest.approx(math.degrees(math.acos(1 - q / 2)))
    assert bake.quantization_angle_error_deg("png8") > 3.5 > bake.quantization_angle_error_deg("exr-half")


def test_png8_prints_the_angle_error(tmp_path):
    src = tmp_path / "h.png"
    imageio.write_image(src, np.random.default_rng(2).random((16, 16, 1)).astype(np.float32), "png16")
    p = cli("bake", src, "-o", tmp_path / "o.png", "--format", "png8")
    assert p.returncode == 0 and "3.59 deg" in p.stderr


# ---------------------------------------------------------------- bad inputs

def _snapshot(folder):
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()}


def _bad(tmp_path, args, message):
    """Refused (exit 2) before any work; what only the pixels show fails the bake (exit 1)."""
    before = _snapshot(tmp_path)
    p = cli("bake", *args)
    pixels = any(w in message for w in ("trunc", "at least 2x2", "NaN or Inf"))
    assert p.returncode == (1 if pixels else 2), (args, p.returncode, p.stderr)
    err = p.stderr.strip().splitlines()
    assert err and "Traceback" not in p.stderr and message in p.stderr, p.stderr
    assert _snapshot(tmp_path) == before, "no file written or changed"


def test_bad_inputs(tmp_path):
    (tmp_path / "dir").mkdir()
    (tmp_path / "notimage.png").write_bytes(b"this is not a png")
    good = tmp_path / "good.png"
    imageio.write_image(good, np.random.default_rng(0).random((64, 64, 1)).astype(np.float32), "png16")
    data = good.read_bytes()
    (tmp_path / "trunc.png").write_bytes(data[: len(data) // 2])
    imageio.write_image(tmp_path / "one.exr", np.zeros((1, 1, 1), np.float32), "exr")
    nan = np.zeros((8, 8, 1), np.float32)
    nan[3, 3] = np.nan
    imageio.write_image(tmp_path / "nan.exr", nan, "exr")
    inf = np.zeros((8, 8, 1), np.float32)
    inf[0, 0] = np.inf
    imageio.write_image(tmp_path / "inf.exr", inf, "exr")
    (tmp_path / "empty.png").write_bytes(b"")
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        cases = [
            ([tmp_path / "missing.png", "-o", tmp_path / "x.exr"], "missing.png: not found"),
            ([tmp_path / "dir", "-o", tmp_path / "x.exr"], "folder holds no images"),
            ([tmp_path / "notimage.png", "-o", tmp_path / "x.exr"], "notimage.png: cannot be read"),
            ([tmp_path / "empty.png", "-o", tmp_path / "x.exr"], "empty.png: cannot be read"),
            ([tmp_path / "trunc.png", "-o", tmp_path / "x.exr"], "trunc.png"),
            ([tmp_path / "one.exr", "-o", tmp_path / "x.exr"], "1x1; at least 2x2"),
            ([tmp_path / "nan.exr", "-o", tmp_path / "x.exr"], "nan.exr: height has NaN or Inf"),
            ([tmp_path / "inf.exr", "-o", tmp_path / "x.exr"], "inf.exr: height has NaN or Inf"),
            ([good, "-o", good], "output path is the input file"),
            ([good, "-o", tmp_path / "nofolder" / "x.exr"], "output folder"),
            ([good, "-o", tmp_path / "x.jpg"], "cannot tell the format"),
            ([good, "-o", tmp_path / "x.png", "--format", "exr"], "writes .exr files"),
            ([good, "-o", tmp_path / "x.exr", "--strength", "-1"], "strength must be a positive"),
            ([good, "-o", tmp_path / "x.exr", "--strength", "nan"], "strength must be a positive"),
        ]
        if os.geteuid() != 0:  # root writes anywhere; the check is os.access, which root passes
            cases.append(([good, "-o", ro / "x.exr"], "not writable"))
        for args, msg in cases:
            _bad(tmp_path, args, msg)
    finally:
        os.chmod(ro, 0o755)


def test_unwritable_folder_is_reported(tmp_path, monkeypatch):
    """os.access decides; simulate a read-only folder even when running as root."""
    good = tmp_path / "good.exr"
    imageio.write_image(good, np.zeros((4, 4, 1), np.float32), "exr")
    real = os.access
    monkeypatch.setattr(bake.os, "access", lambda p, m: False if str(p) == str(tmp_path / "ro") else real(p, m))
    (tmp_path / "ro").mkdir()
    with pytest.raises(imageio.ImageError, match="is not writable"):
        bake.bake_file(good, tmp_path / "ro" / "x.exr", bake.BakeOptions())
    assert not list((tmp_path / "ro").iterdir())


def test_interrupted_bake_leaves_nothing(tmp_path):
    src = tmp_path / "h.exr"
    imageio.write_image(src, np.random.default_rng(0).random((300, 40, 1)).astype(np.float32), "exr")
    out = tmp_path / "o.exr"
    out.write_bytes(b"old contents")

    def interrupt(frac):
        if frac > 0.3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bake.bake_file(src, out, bake.BakeOptions(), tmp_path / "n.exr", progress=interrupt, band_rows=50)
    assert out.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.exr", "o.exr"]


def test_batch_reports_one_failure_and_bakes_the_rest(tmp_path):
    ins = tmp_path / "in"
    outs = tmp_path / "out"
    ins.mkdir()
    outs.mkdir()
    for i in range(3):
        imageio.write_image(ins / f"h{i}.png", np.random.default_rng(i).random((20, 30, 1)).astype(np.float32), "png16")
    (ins / "broken.png").write_bytes(b"nope")
    p = cli("bake", ins, "-o", outs, "--jobs", 2, "--normal-out", outs)
    assert p.returncode == 1
    assert "3 of 4 baked, 1 failed" in p.stdout
    assert "broken.png: cannot be read" in p.stderr and "Traceback" not in p.stderr
    assert sorted(x.name for x in outs.iterdir()) == sorted(
        [f"h{i}_offset.exr" for i in range(3)] + [f"h{i}_normal.exr" for i in range(3)])


def test_help_has_examples():
    p = cli("bake", "--help")
    assert p.returncode == 0 and "examples:" in p.stdout and "--strength" in p.stdout


def test_outputs_get_ordinary_file_permissions(tmp_path):
    """Atomic writes go through mkstemp (0600); the result must be readable like any new file."""
    src = tmp_path / "h.exr"
    imageio.write_image(src, np.zeros((8, 8), np.float32))
    bake.bake_file(src, tmp_path / "m.exr", bake.BakeOptions(), normal_out=tmp_path / "n.png")
    mask = os.umask(0)
    os.umask(mask)
    for f in ("h.exr", "m.exr", "n.png"):
        assert (tmp_path / f).stat().st_mode & 0o777 == 0o666 & ~mask


@given(st.floats(0.0, 8.0), st.floats(0.02, 0.98), st.floats(0.02, 0.98), st.floats(0.55, 1.0))
def test_normal_strength_is_applied_as_blenders_normal_map_node_applies_it(s, r, g, b):
    # Cycles' svm_node_normal_map, tangent space, written here in float64: c = 2 (rgb - 0.5);
    # c.xy *= strength; c.z = mix(1, c.z, saturate(strength)); N = normalize(c)
    c = 2.0 * (np.array([r, g, b]) - 0.5)
    c[:2] *= s
    c[2] = 1.0 + min(max(s, 0.0), 1.0) * (c[2] - 1.0)
    if np.linalg.norm(c) < 1e-3:
        return
    got, bad = bake.decode_normals(np.array([[r, g, b]], np.float32), strength=s)
    assert np.allclose(got[0], c / np.linalg.norm(c), atol=3e-5)
    plain, _ = bake.decode_normals(np.array([[r, g, b]], np.float32))
    if s == 1.0:
        assert np.array_equal(got, plain)
    if s == 0.0:
        assert np.allclose(got[0], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("band_rows", [7, 256])
def test_a_bake_records_how_unlike_its_neighbouring_texels_are(tmp_path, band_rows):
    """A normal map of two tilts 20 degrees apart in 8-texel cells (float EXR): the baked map's
    metadata and the result say its neighbours are 20 degrees apart at most, one pair in eight
    (wrapped: every cell boundary, across and down); in bands of any height the same record. A
    smooth height bake says its neighbours are alike."""
    from inside_blender.sharp_edge_cases import checker
    w = 32
    src = tmp_path / "checker_normal.exr"
    imageio.write_image(src, checker(w, 8, 20.0))
    r = bake.bake_file(src, tmp_path / "o.exr", bake.BakeOptions(source="normal"), band_rows=band_rows)
    _, meta = bake.load_offset_map(tmp_path / "o.exr")
    assert meta["neighbours"] == r.neighbours
    assert r.neighbours["max_deg"] == pytest.approx(20.0, abs=1e-3)  # float32 texels
    assert r.neighbours["share_above_deg"]["10"] == pytest.approx(1 / 8)
    # measured alone (Convert, before it decides whether to bake), the same record, nothing written
    before = sorted(tmp_path.iterdir())
    assert bake.measure_neighbours(src, bake.BakeOptions(source="normal"), band_rows=band_rows) == r.neighbours
    assert sorted(tmp_path.iterdir()) == before
    heights = (0.5 + 0.5 * np.sin(2 * np.pi * np.mgrid[0:w, 0:w][1] / w)).astype(np.float32)
    imageio.write_image(tmp_path / "h.exr", heights)
    smooth = bake.bake_file(tmp_path / "h.exr", tmp_path / "s.exr", bake.BakeOptions(strength=1.0),
                            band_rows=band_rows).neighbours
    assert smooth["max_deg"] < 3.0 and smooth["share_above_deg"]["5"] == 0.0, smooth
