"""Bake inputs as map-makers have them: tiled files and data windows, crashes contained, no
user file ever overwritten, one clear line per problem, the warnings a map-maker expects,
axis flips, data kept out of alpha, and metadata that says only what applies."""
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import NEWEST, NTP_DATA, ROOT

pytestmark = pytest.mark.skipif(not NEWEST, reason="bake's inputs go through numpy and OpenImageIO, never Blender "
                                                   "(one pinned wheel in every environment): "
                                                   "the newest Blender only")
from perturbed_brdf.core import bake, imageio
from perturbed_brdf.jobs import bake as bake_job


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def write_oiio(path, a, pixel_type, tile=None, origin=None):
    """Write with OpenImageIO directly (tiles, data windows), as other tools do."""
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, pixel_type)
    if tile:
        spec.tile_width = spec.tile_height = tile
    if origin:
        spec.x, spec.y = origin
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(np.ascontiguousarray(a)), out.geterror()
    out.close()


def heights(h=64, w=80, seed=0):
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    rng = np.random.default_rng(seed)
    return (0.5 + 0.2 * np.sin(7 * x) * np.cos(5 * y) + 0.05 * rng.random((h, w)))[..., None].astype(np.float32)


def files_in(folder):
    return sorted(p.name for p in folder.iterdir())


# ---------------------------------------------------------------- valid images that failed

@pytest.mark.parametrize("kind", ["tiled_tiff16", "tiled_exr", "data_window_exr", "tiled_data_window_exr"])
def test_tiled_files_and_data_windows_bake_like_their_scanline_twin(tmp_path, kind):
    tiff = "tiff" in kind
    a = (heights() * 65535).astype(np.uint16) if tiff else heights()
    ext, pixel_type = (".tif", "uint16") if tiff else (".exr", "float")
    origin = (5, 7) if "window" in kind else None
    write_oiio(tmp_path / f"in{ext}", a, pixel_type, tile=16 if "tiled" in kind else None, origin=origin)
    write_oiio(tmp_path / f"twin{ext}", a, pixel_type)  # the same pixels, scanline, at (0, 0)
    for name in ("twin", "in"):
        p = cli("bake", tmp_path / f"{name}{ext}", "-o", tmp_path / f"{name}_map.exr", "--strength", 8)
        assert p.returncode == 0, p.stderr
    want, _ = imageio.read_image(tmp_path / "twin_map.exr")
    got, info = imageio.read_image(tmp_path / "in_map.exr")
    assert np.array_equal(got, want) and np.ptp(want) > 0.1
    assert info.meta.get("data_window_origin") == (list(origin) if origin else None)
    assert not [f for f in files_in(tmp_path) if f.startswith(".")]  # no temporaries left


def test_a_crash_in_one_file_is_that_files_failure_and_the_rest_bake(tmp_path):
    import crash_worker
    tasks = []
    for name in ("a.exr", "crash.exr", "b.exr"):
        imageio.write_image(tmp_path / name, heights(16, 20), "exr")
        tasks.append((str(tmp_path / name), str(tmp_path / f"out_{name}"), None,
                      dict(vars(bake.BakeOptions())), False))
    seen = []
    res = bake_job._Contained(2, False, serve=crash_worker.serve).run(tasks, lambda i, r: seen.append(i))
    assert [r[0] for r in res] == [True, False, True] and sorted(seen) == [0, 1, 2]
    assert "crash.exr: the image library crashed on this file (SIGFPE)" in res[1][1]
    assert (tmp_path / "out_a.exr").is_file() and (tmp_path / "out_b.exr").is_file()
    assert not [f for f in files_in(tmp_path) if f.startswith(".")]  # the dead worker's temporary is gone


# ---------------------------------------------------------------- nothing the user owns is overwritten

def test_an_output_that_would_replace_another_input_refuses_the_run(tmp_path):
    m, o = tmp_path / "m", tmp_path / "o"
    m.mkdir()
    o.mkdir()
    imageio.write_image(m / "wood.png", heights(), "png16")
    imageio.write_image(m / "wood_normal.exr", np.full((8, 8, 3), 0.5, np.float32), "exr")  # the user's own
    before = (m / "wood_normal.exr").read_bytes()
    p = cli("bake", m, "-o", o, "--normal-out", m, "--jobs", 2)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "wood_normal.exr" in lines[0] and "wood.png" in lines[0], lines
    assert (m / "wood_normal.exr").read_bytes() == before and files_in(o) == []


def test_baking_a_folder_into_itself_twice_skips_our_maps_and_needs_force(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    imageio.write_image(maps / "rock.png", heights(), "png16")
    assert cli("bake", maps, "-o", maps, "--normal-out", maps).returncode == 0
    assert files_in(maps) == ["rock.png", "rock_normal.exr", "rock_offset.exr"]
    again = cli("bake", maps, "-o", maps, "--normal-out", maps)
    assert again.returncode == 2 and "rock_offset.exr: exists (an earlier bake); use --force" in again.stderr
    forced = cli("bake", maps, "-o", maps, "--normal-out", maps, "--force")
    assert forced.returncode == 0, forced.stderr
    assert "rock_offset.exr: already a perturbed_brdf offset map (baked from rock.png); skipped" in forced.stderr
    assert "rock_normal.exr: a normal map baked by perturbed_brdf" in forced.stderr
    assert files_in(maps) == ["rock.png", "rock_normal.exr", "rock_offset.exr"]  # no *_offset_offset


def test_force_never_replaces_a_file_that_is_not_ours(tmp_path):
    imageio.write_image(tmp_path / "h.png", heights(), "png16")
    imageio.write_image(tmp_path / "theirs.exr", heights(), "exr")
    before = (tmp_path / "theirs.exr").read_bytes()
    p = cli("bake", tmp_path / "h.png", "-o", tmp_path / "theirs.exr", "--force")
    assert p.returncode == 2 and "is not a map baked by perturbed_brdf" in p.stderr
    assert (tmp_path / "theirs.exr").read_bytes() == before


def test_an_unwritable_output_names_the_output_and_the_reason(tmp_path):
    imageio.write_image(tmp_path / "height_ok.exr", heights(), "exr")
    p = cli("bake", tmp_path / "height_ok.exr", "-o", "/proc/x_offset.exr")
    assert p.returncode == 2  # refused before any work
    assert p.stderr.strip().splitlines() == ["perturbed-brdf bake: /proc/x_offset.exr: cannot be written "
                                             "(No such file or directory)"], p.stderr


# ---------------------------------------------------------------- clear messages, never noise

@pytest.mark.parametrize("fmt,ext", [("png16", ".png"), ("exr", ".exr")])
def test_a_truncated_file_gives_exactly_one_line(tmp_path, fmt, ext):
    good = tmp_path / f"good{ext}"
    imageio.write_image(good, heights(), fmt)
    data = good.read_bytes()
    (tmp_path / f"trunc{ext}").write_bytes(data[: len(data) // 2])
    p = cli("bake", tmp_path / f"trunc{ext}", "-o", tmp_path / "x.exr")
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1 and len(lines) == 1 and lines[0].startswith("bake: error: ") and "trunc" in lines[0], p.stderr
    assert not (tmp_path / "x.exr").exists() and not [f for f in files_in(tmp_path) if f.startswith(".")]


def test_strengths_that_overflow_float32_are_refused_without_numpy_warnings(tmp_path):
    imageio.write_image(tmp_path / "h.exr", heights(), "exr")
    p = cli("bake", tmp_path / "h.exr", "-o", tmp_path / "x.exr", "--strength", "1e25")
    assert p.returncode == 2 and "usable: up to 1e+18" in p.stderr and "Warning" not in p.stderr, p.stderr
    huge = heights() * np.float32(1e21)  # float heights far beyond [0, 1]: caught while baking
    imageio.write_image(tmp_path / "huge.exr", huge, "exr")
    p = cli("bake", tmp_path / "huge.exr", "-o", tmp_path / "y.exr", "--strength", "1e18")
    assert p.returncode == 1 and "overflow float32" in p.stderr and "Warning" not in p.stderr, p.stderr
    assert files_in(tmp_path) == ["h.exr", "huge.exr"]


def test_messages_say_what_is_wrong(tmp_path):
    imageio.write_image(tmp_path / "h.png", heights(), "png16")
    ga = np.concatenate([heights(), np.ones_like(heights())], -1)
    imageio.write_image(tmp_path / "ga.png", ga, "png16")  # grey + alpha
    cases = [
        (["h.png", "-o", "noext"], "the name has no extension; end it in .exr, .png or .tif"),
        (["h.png", "-o", "noext", "--format", "exr"], "format exr writes .exr files, not (no extension)"),
        (["h.png", "-o", "x.exr", "--channel", "3"], "channels 0 to 0, no alpha"),
        (["ga.png", "-o", "x.exr", "--channel", "1"], "channel 1 is alpha"),
        (["ga.png", "-o", "x.exr", "--from", "normal", "--normal-encoding", "xy"],
         "needs 2 colour channels, this image has 1 colour channel and alpha"),
        (["h.png", "-o", "x.exr", "--flip-x"], "--flip-x and --flip-y are for normal-map inputs"),
    ]
    for args, words in cases:
        p = cli("bake", *args, cwd=tmp_path)
        assert p.returncode != 0 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, (args, p.stderr)
    one = np.full((4, 4, 3), 0.5, np.float32)
    one[..., 2] = 1.0
    one[1, 2] = (0.5, 0.5, 0.0)  # z <= 0: one invalid texel
    imageio.write_image(tmp_path / "n1.exr", one, "exr")
    p = cli("bake", "n1.exr", "-o", "m1.exr", "--from", "normal", cwd=tmp_path)
    assert p.returncode == 0 and "1 texel is not normals" in p.stderr and "1 texels" not in p.stderr


@pytest.mark.parametrize("sig,status,said", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "cancelled (SIGTERM)")],
                         ids=["ctrl-c", "sigterm"])
def test_an_interrupt_is_its_own_line_and_leaves_nothing(tmp_path, sig, status, said):
    imageio.write_image(tmp_path / "big.exr", np.random.default_rng(0).random((2600, 2600, 1)).astype(np.float32), "exr")
    (tmp_path / "out.exr").write_bytes(b"")
    # Ctrl-C as a terminal sends it: with SIGINT's default action, even when the suite itself
    # runs as a background job (where the shell starts it ignored, and children inherit that)
    p = subprocess.Popen([sys.executable, "-m", "perturbed_brdf.cli", "bake", str(tmp_path / "big.exr"),
                          "-o", str(tmp_path / "x.exr")], stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    got = []
    t = threading.Thread(target=lambda: got.extend(iter(lambda: p.stderr.read(1), "")), daemon=True)
    t.start()
    deadline = time.time() + 120
    while "%" not in "".join(got) and time.time() < deadline and p.poll() is None:
        time.sleep(0.02)
    assert "%" in "".join(got), "".join(got)  # a progress line is open
    p.send_signal(sig)
    assert p.wait(timeout=60) == status
    t.join(timeout=10)
    err = "".join(got)
    assert f"%\nperturbed-brdf bake: {said}" in err and "Traceback" not in err, repr(err[-200:])
    assert files_in(tmp_path) == ["big.exr", "out.exr"]  # no map, no temporaries


#: A stand-in job (no bpy) whose interrupt lands inside a weakref callback, as a SIGTERM once
#: landed in Dask's WeakSet: Python swallows an exception raised there ("Exception ignored in").
_LOST_INTERRUPT = """
import argparse, signal, sys, time, weakref
from perturbed_brdf import cli
signal.signal(signal.SIGINT, signal.default_int_handler)  # as a terminal's job has it
def job(args):
    class A:
        pass
    def callback(ref):
        signal.raise_signal(getattr(signal, sys.argv[1]))
        for _ in range(1000):  # the handler runs here, inside the callback
            pass
    a = A()
    r = weakref.ref(a, callback)
    del a
    time.sleep(30)  # the lost interrupt: the job runs on
    return 0
cli._parse = lambda argv: argparse.Namespace(command="stand-in", func=job)
sys.exit(cli.main([]))
"""


@pytest.mark.parametrize("sig,status,said", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "cancelled (SIGTERM)")],
                         ids=["ctrl-c", "sigterm"])
def test_an_interrupt_that_lands_in_a_finalizer_still_stops_the_job(sig, status, said):
    """The CLI delivers again an interrupt whose exception Python swallowed: the job stops at
    once with its status and line. Power: without it the stand-in sleeps its 30 s and exits 0."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _LOST_INTERRUPT, sig], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == status and time.perf_counter() - t0 < 20, (p.returncode, p.stderr[-2000:])
    assert p.stderr.strip() == f"perturbed-brdf stand-in: {said}", p.stderr[-2000:]


# ---------------------------------------------------------------- warnings a map-maker expects

def _warnings(tmp_path, name, *args):
    p = cli("bake", tmp_path / name, "-o", tmp_path / f"{name}_out{args[0] if args and args[0].startswith('.') else '.exr'}",
            *[a for a in args if not a.startswith(".")], "--force")
    assert p.returncode == 0, p.stderr
    return [line for line in p.stderr.splitlines() if "warning" in line]


def test_warnings_a_map_maker_expects(tmp_path):
    imageio.write_image(tmp_path / "h8.png", heights(), "png8")
    w = _warnings(tmp_path, "h8.png", "--strength", "40")
    assert len(w) == 1 and "8-bit heights at strength 40" in w[0] and "4.48 deg" in w[0], w
    assert _warnings(tmp_path, "h8.png", "--strength", "2") == []
    # a gentle normal map in a cos-only layout in half EXR: most tilted texels read back flat
    gentle = np.stack([0.5 + 0.01 * np.sin(np.arange(64) / 5)[None, :].repeat(64, 0), np.full((64, 64), 0.5),
                       np.ones((64, 64))], -1).astype(np.float32)
    imageio.write_image(tmp_path / "gentle.exr", gentle, "exr")
    w = _warnings(tmp_path, "gentle.exr", "--from", "normal", "--layout", "cos", "--format", "exr-half")
    assert len(w) == 1 and "of the tilted texels read back flat" in w[0], w
    share = float(w[0].split("%")[0].split()[-1])
    n, _ = bake.decode_normals(gentle)
    tilted = np.hypot(n[..., 0], n[..., 1]) > 1e-6
    half = n[..., 2].astype(np.float16).astype(np.float32)
    assert abs(share - 100 * np.mean(half[tilted] == 1.0)) < 1
    assert _warnings(tmp_path, "gentle.exr", "--from", "normal", "--layout", "cos_sin", "--format", "exr-half") == []
    # another encoding: blue holds z in [0, 1] (zzero), or a constant blue (an x, y map)
    nx = np.random.default_rng(1).uniform(-0.95, 0.95, (32, 32))
    z = np.sqrt(1 - nx ** 2)
    zzero = np.stack([(nx + 1) / 2, np.full_like(nx, 0.5), z], -1).astype(np.float32)
    imageio.write_image(tmp_path / "zzero.exr", zzero, "exr")
    w = _warnings(tmp_path, "zzero.exr", "--from", "normal")
    assert any("try --normal-encoding zzero" in x for x in w), w
    assert _warnings(tmp_path, "zzero.exr", "--from", "normal", "--normal-encoding", "zzero") == []
    xy = np.stack([(nx + 1) / 2, np.full_like(nx, 0.5), np.zeros_like(nx)], -1).astype(np.float32)
    imageio.write_image(tmp_path / "xy.exr", xy, "exr")
    w = _warnings(tmp_path, "xy.exr", "--from", "normal")
    assert len(w) == 1 and "try --normal-encoding xy" in w[0], w
    # a constant grey image is no normal map: lengths near 0.007
    imageio.write_image(tmp_path / "grey.png", np.full((16, 16, 3), 128 / 255, np.float32), "png8")
    w = _warnings(tmp_path, "grey.png", "--from", "normal")
    assert any("100 % of texels are far from unit length (mean length 0.00679" in x for x in w), w


def test_an_offset_map_as_input_is_named(tmp_path):
    imageio.write_image(tmp_path / "h.exr", heights(), "exr")
    bake.bake_file(tmp_path / "h.exr", tmp_path / "m.exr", bake.BakeOptions())
    r = bake.bake_file(tmp_path / "m.exr", tmp_path / "mm.exr", bake.BakeOptions())
    assert any("is already a perturbed_brdf offset map (layout cos_dxdy)" in w for w in r.warnings)
    p = cli("bake", tmp_path / "m.exr", "-o", tmp_path / "m2.exr")
    assert p.returncode == 0 and "m.exr: already a perturbed_brdf offset map (baked from h.exr); skipped" in p.stderr
    assert not (tmp_path / "m2.exr").exists()


# ---------------------------------------------------------------- conventions users have

def test_a_normal_map_given_as_a_height_map_is_named_in_one_line(tmp_path):
    """A tangent-space normal map baked by mistake as heights (the CLI's default --from) is
    named, with the option that bakes it right; a height map, grey or coloured, and a colour
    texture are not (the check's power: it tells them apart)."""
    y, x = np.mgrid[0:96, 0:80] / 16.0
    h = 0.5 + 0.25 * np.sin(x) * np.cos(1.3 * y)  # an analytic surface and its exact normals
    gx, gy = 0.25 * np.cos(x) * np.cos(1.3 * y), -0.325 * np.sin(x) * np.sin(1.3 * y)
    n = np.stack([-gx, -gy, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rng = np.random.default_rng(3)
    inputs = {"normal": (n + 1) / 2, "grey height": np.repeat(h[..., None], 3, -1),
              "tinted height": h[..., None] * np.array([0.9, 0.6, 0.3]), "texture": rng.random((96, 80, 3))}
    said = {}
    for name, px in inputs.items():
        src = tmp_path / f"{name.replace(' ', '_')}.png"
        imageio.write_image(src, px.astype(np.float32), fmt="png16")
        p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "bake", str(src), "-o", str(tmp_path / f"{src.stem}.exr")],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert p.returncode == 0, p.stderr
        said[name] = [line for line in p.stderr.splitlines() if "normal map" in line]
    assert len(said["normal"]) == 1 and "--from normal" in said["normal"][0], said
    assert not said["grey height"] and not said["tinted height"] and not said["texture"], said


def test_one_layout_and_one_strength_are_the_default_everywhere():
    """cos_dxdy and strength 4: the bake, convert and compare commands' defaults and the core's
    (the panel's are checked in Blender, tests/test_addon.py)."""
    from perturbed_brdf import cli
    assert (bake.DEFAULT_LAYOUT, bake.DEFAULT_STRENGTH) == ("cos_dxdy", 4.0)
    assert (bake.BakeOptions().layout, bake.BakeOptions().strength) == ("cos_dxdy", 4.0)
    parser = cli.build_parser()
    b = parser.parse_args(["bake", "in.png", "-o", "out.exr"])
    assert (b.layout, b.strength, b.source) == ("cos_dxdy", 4.0, "height")
    assert parser.parse_args(["convert", "in.blend", "-o", "out.blend"]).layout == "cos_dxdy"
    assert parser.parse_args(["compare", "--out", "o"]).strength == 4.0


def test_flip_x_and_flip_y_undo_mirrored_maps(tmp_path):
    src, _ = imageio.read_image(NTP_DATA / "r_normal_map.png")
    twin = src.copy()
    twin[..., 0] = 1.0 - twin[..., 0]  # x negated, as NormalMap-Online writes it
    both = twin.copy()
    both[..., 1] = 1.0 - both[..., 1]
    for name, a in (("orig", src), ("xneg", twin), ("xyneg", both)):
        imageio.write_image(tmp_path / f"{name}.png", a, "png16")
    runs = {"orig": [], "xneg": ["--flip-x"], "xyneg": ["--flip-x", "--flip-y"]}
    maps = {}
    for name, extra in runs.items():
        p = cli("bake", tmp_path / f"{name}.png", "-o", tmp_path / f"{name}_m.exr", "--from", "normal", *extra)
        assert p.returncode == 0, p.stderr
        maps[name], _ = imageio.read_image(tmp_path / f"{name}_m.exr")
    assert np.abs(maps["xneg"] - maps["orig"]).max() < 1e-4
    assert np.abs(maps["xyneg"] - maps["orig"]).max() < 1e-4
    # the flip is not a no-op: unflipped, the mirrored twin gives another map
    p = cli("bake", tmp_path / "xneg.png", "-o", tmp_path / "plain_m.exr", "--from", "normal")
    plain, _ = imageio.read_image(tmp_path / "plain_m.exr")
    assert np.abs(plain - maps["orig"]).max() > 0.5
    # --flip-y is --convention directx, and the two together cancel
    a = bake.BakeOptions(source="normal", flip_y=True)
    assert bake._convention(a) == "directx"
    assert bake._convention(bake.BakeOptions(source="normal", flip_y=True, convention="directx")) == "opengl"


@pytest.mark.parametrize("fmt", list(imageio.FORMATS))
def test_a_default_openimageio_read_gives_the_stored_values_unless_alpha_holds_data(tmp_path, fmt):
    ext = imageio.FORMATS[fmt][0]
    imageio.write_image(tmp_path / "n.exr", np.stack([0.5 + 0.3 * heights()[..., 0] - 0.15,
                                                      np.full((64, 80), 0.4), np.full((64, 80), 0.9)], -1))
    readme = (ROOT / "docs" / "baking.md").read_text()  # the manual's page on the bake
    for layout, names in bake.LAYOUTS.items():
        out = tmp_path / f"{layout}{ext}"
        p = cli("bake", tmp_path / "n.exr", "-o", out, "--from", "normal", "--layout", layout, "--format", fmt)
        assert p.returncode == 0, p.stderr
        ours, info = imageio.read_image(out)  # unassociated alpha: the values as stored
        buf = oiio.ImageBuf(str(out))  # what an ordinary reader gets
        plain = buf.get_pixels(oiio.FLOAT).reshape(ours.shape)
        assert info.meta["colorspace"] == "Non-Color"
        if imageio.alpha_holds_data(fmt, len(names)):
            assert np.abs(plain - ours).max() > 0.05  # premultiplied: the flag is needed
            assert f"{len(names)}-channel" in readme and "PNG" in readme
            assert "Channel Packed" in p.stderr
        else:
            assert np.abs(plain - ours).max() <= 1e-6, (layout, np.abs(plain - ours).max())


def test_metadata_records_only_what_applies(tmp_path):
    imageio.write_image(tmp_path / "h.exr", heights(), "exr")
    bake.bake_file(tmp_path / "h.exr", tmp_path / "m.exr", bake.BakeOptions(strength=3))
    _, mh = bake.load_offset_map(tmp_path / "m.exr")
    assert mh["strength"] == 3 and mh["filter"] == "central" and "convention" not in mh and "flip_x" not in mh
    imageio.write_image(tmp_path / "nm.exr", np.repeat(heights(), 3, -1))
    bake.bake_file(tmp_path / "nm.exr", tmp_path / "n.exr", bake.BakeOptions(source="normal", flip_x=True))
    _, mn = bake.load_offset_map(tmp_path / "n.exr")
    assert "strength" not in mn and "filter" not in mn and "edges" not in mn and mn["flip_x"] is True
    assert mh["colorspace"] == mn["colorspace"] == "Non-Color" and "data_window_origin" not in mh


# ---------------------------------------------------------------- a fuzz test that would have found these

from hypothesis import given, settings, strategies as st  # noqa: E402

# (extension, pixel type, can tile, can have a data window)
STORAGE = [(".png", "uint8", False, False), (".png", "uint16", False, False),
           (".tif", "uint8", True, False), (".tif", "uint16", True, False), (".tif", "float", True, False),
           (".exr", "half", True, True), (".exr", "float", True, True)]
SIZES = [(2, 2), (3, 5), (17, 33), (100, 50), (128, 177), (64, 64)]


def _quantized(h, pixel_type):
    """What the stored values read back as, computed independently of the reader."""
    if pixel_type == "uint8":
        k = np.round(h * 255)
        return k.astype(np.uint8), (k / 255).astype(np.float32)
    if pixel_type == "uint16":
        k = np.round(h * 65535)
        return k.astype(np.uint16), (k / 65535).astype(np.float32)
    if pixel_type == "half":
        v = h.astype(np.float16)
        return v, v.astype(np.float32)
    return h.astype(np.float32), h.astype(np.float32)


case = st.fixed_dictionaries({
    "storage": st.sampled_from(STORAGE), "size": st.sampled_from(SIZES), "channels": st.integers(1, 4),
    "tiled": st.booleans(), "window": st.booleans(), "truncate": st.sampled_from([False] * 5 + [True]),
    "seed": st.integers(0, 2 ** 16)})


@settings(max_examples=int(os.environ.get("PB_FUZZ_EXAMPLES", "4")))
@given(cases=st.lists(case, min_size=12, max_size=12))
def test_fuzz_every_valid_image_bakes_like_its_float_twin_and_nothing_else_breaks(tmp_path_factory, cases):
    d = tmp_path_factory.mktemp("fuzz")
    ins, outs = d / "in", d / "out"
    ins.mkdir()
    outs.mkdir()
    expect = {}
    for i, c in enumerate(cases):
        ext, pixel_type, can_tile, can_window = c["storage"]
        (w, h), n = c["size"], c["channels"]
        rng = np.random.default_rng(c["seed"])
        height = rng.random((h, w)) * 0.9 + 0.05
        stored, value = _quantized(height, pixel_type)
        name = f"c{i:02d}_{pixel_type}{'_tiled' if c['tiled'] and can_tile else ''}" \
               f"{'_window' if c['window'] and can_window else ''}_{n}ch_{w}x{h}"
        spec = oiio.ImageSpec(w, h, n, pixel_type)
        spec.attribute("oiio:UnassociatedAlpha", 1)  # every channel holds the height: alpha too
        if c["tiled"] and can_tile:
            spec.tile_width = spec.tile_height = 16
        if c["window"] and can_window:
            spec.x, spec.y = 3, 11
        path = ins / f"{name}{ext}"
        out = oiio.ImageOutput.create(str(path))
        assert out.open(str(path), spec), out.geterror()
        assert out.write_image(np.ascontiguousarray(np.repeat(stored[..., None], n, -1))), out.geterror()
        out.close()
        if c["truncate"]:
            data = path.read_bytes()
            path.write_bytes(data[: len(data) * 2 // 3])
        imageio.write_image(ins / f"{name}_twin.exr", value[..., None], "exr")
        expect[name] = c["truncate"]
    p = cli("bake", ins, "-o", outs, "--strength", 6, "--jobs", 2)
    assert p.returncode in (0, 1) and "Traceback" not in p.stderr and "Warning" not in p.stderr, p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("bake: error:")]
    noise = [line for line in p.stderr.splitlines() if not line.startswith(("bake: error:", "bake: [", "bake: warning:"))]
    assert not noise, noise  # no library messages, no blank lines
    assert sum(1 for line in p.stderr.splitlines() if "FAILED" in line) == len(errors)  # one progress line each
    for name, truncated in expect.items():
        twin, _ = imageio.read_image(outs / f"{name}_twin_offset.exr")
        mine = [e for e in errors if f"{name}." in e]
        if (outs / f"{name}_offset.exr").is_file():
            got, _ = imageio.read_image(outs / f"{name}_offset.exr")
            assert not mine and np.abs(got - twin).max() < 1e-4, (name, np.abs(got - twin).max())
        else:
            assert truncated and len(mine) == 1, (name, mine, p.stderr)  # only a damaged file may fail
    assert p.returncode == (1 if len(errors) else 0)
    assert not [f for f in os.listdir(outs) if f.startswith(".")]  # no left-over temporaries


def test_a_truncated_tiff_read_in_one_call_is_an_error_not_zeros(tmp_path):
    """The fuzz test's find: OpenImageIO reads a truncated TIFF's missing strips as zeros and
    leaves the error pending. A map of one band (up to 256 rows) is read in one call, so its
    bake took the zeros for heights; the error is now the bake's."""
    a = (np.random.default_rng(0).random((64, 64, 1)) * 255).astype(np.uint8)
    src = tmp_path / "t.tif"
    write_oiio(src, a, "uint8")
    src.write_bytes(src.read_bytes()[: src.stat().st_size * 2 // 3])
    p = cli("bake", src, "-o", tmp_path / "o.exr")
    assert p.returncode == 1 and "t.tif: read failed at rows 0-64" in p.stderr, p.stderr
    assert sorted(q.name for q in tmp_path.iterdir()) == ["t.tif"]  # nothing written
