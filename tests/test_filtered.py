"""The filter-aware variants (``brdf.FILTERED``) in the numpy core, against float64 references
built here: a filtered map's offset is the average of unit normals, shorter than one."""
import numpy as np
import pytest

from perturbed_brdf.core import brdf, footprint
from perturbed_brdf.harness import patterns

RNG = np.random.default_rng(7)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _filtered_normals(k=400):
    """Averages of four random unit normals within 40 degrees of +z: a 2x2 mip texel each."""
    a = np.radians(40) * np.sqrt(RNG.random((k, 4)))
    p = 2 * np.pi * RNG.random((k, 4))
    n = np.stack([np.sin(a) * np.cos(p), np.sin(a) * np.sin(p), np.cos(a)], -1)
    return n.mean(1)


def _frame(k):
    """The same k pixels' frame on every call: the variants are compared on one set."""
    rng = np.random.default_rng(k)
    N = np.tile([0.0, 0.0, 1.0], (k, 1))
    T = np.tile([1.0, 0.0, 0.0], (k, 1))
    L = _unit(rng.normal(size=(k, 3)) * [1, 1, 0.3] + [0, 0, 1.0])
    V = _unit(rng.normal(size=(k, 3)) * [1, 1, 0.3] + [0, 0, 1.0])
    return N, T, L, V


def _shade(method, filtered, m, layout="cos_dxdy", n=200.0):
    N, T, L, V = _frame(len(m))
    if method == "classic":
        tex = brdf.Texels(m, None, None, None)
    else:  # the filtered map's parts in float64 (encode_layout would round them to float32)
        sin = np.hypot(m[:, 0], m[:, 1])
        tilt = m[:, :2] / sin[:, None]
        tex = brdf.Texels(m, m[:, 2], sin, tilt, m[:, :2] if layout == "cos_dxdy" else None)
    return brdf.shade(method, normal=N, tangent=T, light=L, view=V, texels=tex, exponent=n, sine_dg="map",
                      filtered=filtered, dtype=np.float64), (N, T, L, V)


def test_filtered_normals_are_shorter_than_one():
    m = _filtered_normals()
    length = np.linalg.norm(m, axis=-1)
    assert length.max() < 1.0 and length.min() < 0.95  # the test below has something to measure


def test_renormalized_exact_equals_normal_mapping_with_the_filtered_normal():
    m = _filtered_normals()
    s, (N, T, L, V) = _shade("exact", "renormalize", m)
    H = _unit(L + V)
    Np = _unit(m)  # the frame is the world's: T = x, B = y, N = z
    lit = np.sum(N * L, -1) > 0
    want = np.where(lit, np.clip(np.sum(Np * H, -1), 0, 1) ** 200.0, 0)
    assert np.abs(s.specular - want).max() < 1e-9
    assert np.abs(s.diffuse - np.where(lit, np.clip(np.sum(Np * L, -1), 0, 1), 0)).max() < 1e-12
    plain, _ = _shade("exact", "none", m)  # power: without the renormalization it is darker
    assert np.abs(plain.specular - want).max() > 0.05 and (plain.specular <= want + 1e-12).all()


def test_toksvig_exponent_and_scale_follow_the_paper_formula():
    m = _filtered_normals()
    length = np.linalg.norm(m, axis=-1)
    n = 200.0
    ft = length / (length + n * (1 - length))  # Toksvig 2005, written out here
    for method in ("classic", "exact"):
        s, (N, T, L, V) = _shade(method, "toksvig", m, n=n)
        H = _unit(L + V)
        lit = np.sum(N * L, -1) > 0
        want = np.where(lit, (1 + ft * n) / (1 + n) * np.clip(np.sum(_unit(m) * H, -1), 0, 1) ** (ft * n), 0)
        assert np.abs(s.specular - want).max() < 1e-9, method


def test_toksvig_of_unit_normals_is_the_plain_method():
    n_unit = _unit(_filtered_normals())
    for method, plain in (("classic", "none"), ("exact", "renormalize")):
        a, _ = _shade(method, "toksvig", n_unit)
        b, _ = _shade(method, plain, n_unit)
        assert np.abs(a.specular - b.specular).max() < 1e-9


def test_toksvig_keeps_the_lobes_energy():
    """The scaled lobe (1 + n') / (1 + n) cos^n' integrates over the hemisphere to what cos^n does."""
    theta = np.linspace(0, np.pi / 2, 200001)
    w = np.sin(theta) * 2 * np.pi  # d omega

    def energy(n, scale=1.0):
        return np.trapz(scale * np.cos(theta) ** n * w, theta)
    for n in (20.0, 200.0, 2000.0):
        for length in (0.99, 0.9, 0.6):
            ne, scale = brdf.toksvig(length, n, np.float64)
            assert ne < n
            assert energy(ne, scale) == pytest.approx(energy(n), rel=1e-4)


def test_a_rounded_length_above_one_changes_nothing():
    ne, scale = brdf.toksvig(np.array([1.0, 1.002]), 500.0, np.float64)
    assert np.allclose(ne, 500.0) and np.allclose(scale, 1.0)


def test_filtered_choices_are_refused_where_they_mean_nothing():
    m = _filtered_normals(4)
    for method, filtered in (("isotropic", "toksvig"), ("signed", "renormalize"), ("classic", "renormalize")):
        with pytest.raises(ValueError, match="not a choice"):
            _shade(method, filtered, m, layout="cos_sin_tilt")
    with pytest.raises(ValueError):
        _shade("exact", "mipmap", m)


def test_the_verification_pattern_has_shortened_texels_that_tell_the_variants_apart():
    """verify-osl/verify-nodes check the filtered variants on the pattern's shortened rows: there
    the variants differ by far more than the verification's tolerance; on unit rows they agree."""
    p = patterns.build(angles=(0.0, 2, 7.5, 20, 45), tilts=8, lights=((60, 30), (30, 120)), exponents=(50.0,))
    length = np.linalg.norm(p.normal, axis=-1)
    short = length < 0.999
    assert short.any() and (~short).any()
    kw = dict(view=(0.0, 0.0, 1.0), sine_g="exact", sine_dg="map", layout="cos_dxdy", diffuse_color=(0.6, 0.5, 0.4),
              specular_color=(1, 1, 1), ambient=0.0, radiometry="paper")
    plain = patterns.expected(p, "exact", filtered="none", **kw)
    renorm = patterns.expected(p, "exact", filtered="renormalize", **kw)
    toks = patterns.expected(p, "exact", filtered="toksvig", **kw)
    tol = 1e-4 + 50 * 1e-7  # verify_osl.tolerance(50)
    assert np.abs(renorm - plain)[short].max() > 100 * tol
    assert np.abs(toks - renorm)[short].max() > 100 * tol
    assert np.abs(renorm - plain)[~short].max() < tol and np.abs(toks - renorm)[~short].max() < tol


def _perspective(f: float, aspect: float = 1.0, near: float = 0.1, far: float = 100.0):
    """OpenGL's projection looking down -z from the origin (focal length f in NDC units)."""
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def _square(z: float, half: float):
    """A square facing the camera at depth z, UVs 0..1 across it (two triangles)."""
    p = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    tri = [[0, 1, 2], [0, 2, 3]]
    return p[tri], uv[tri]


def test_footprint_of_a_square_facing_the_camera_is_the_analytic_one():
    """At depth d a pixel step (2 / W in NDC) spans 2 d / (W f) world units; the square is 2 h
    wide and holds S texels: rho = S * (2 d / (W f)) / (2 h)."""
    f, W, H, S, h = 1.5, 200, 200, 512, 0.5
    for d in (2.0, 4.0, 8.0):
        P, uv = _square(-d, h)
        rho = footprint.texels_per_pixel(P, uv, _perspective(f), (W, H), (S, S))
        want = S * (2 * d / (W * f)) / (2 * h)
        assert rho.size > 0 and np.allclose(rho, want, rtol=1e-6), (d, rho.min(), rho.max(), want)


def test_footprint_grows_towards_the_horizon_of_a_grazing_plane():
    f, W, H, S = 1.2, 160, 120, 512
    # a floor 1 m below the camera, seen along -z: depth grows with distance, footprint with it
    p = np.array([[-2, -1, -1.0], [2, -1, -1.0], [2, -1, -12.0], [-2, -1, -12.0]])
    uv = np.array([[0, 0], [1, 0], [1, 3], [0, 3.0]])
    tri = [[0, 1, 2], [0, 2, 3]]
    proj = _perspective(f, W / H)
    rho = footprint.texels_per_pixel(p[tri], uv[tri], proj, (W, H), (S, S))
    assert rho.size > 0 and rho.max() > 5 * rho.min()
    s = footprint.summary(rho)
    assert s["max_texels_per_pixel"] == pytest.approx(rho.max()) and 0 < s["minified_share"] <= 1


def test_footprint_leaves_out_what_the_camera_does_not_see():
    P, uv = _square(+3.0, 0.5)  # behind the camera
    assert footprint.texels_per_pixel(P, uv, _perspective(1.5), (100, 100), (64, 64)).size == 0
    assert footprint.summary(np.zeros(0))["max_texels_per_pixel"] is None


def test_auto_renormalizes_only_where_a_filtering_renderer_minifies_the_map():
    from perturbed_brdf.core import choice
    f, why = choice.choose_filtered("exact", filters=True, max_texels_per_pixel=2.5)
    assert f == "renormalize" and "minified" in why["filtered"]
    assert choice.choose_filtered("exact", filters=True, max_texels_per_pixel=0.8)[0] == "none"
    assert choice.choose_filtered("exact", filters=False, max_texels_per_pixel=9.0)[0] == "none"  # Closest
    assert choice.choose_filtered("exact", max_texels_per_pixel=1.005)[0] == "none"  # one texel, rounded
    assert choice.choose_filtered("exact", filters=True, max_texels_per_pixel=None)[0] == "renormalize"
    for m in ("classic", "isotropic", "signed"):
        assert choice.choose_filtered(m, filters=True, max_texels_per_pixel=4.0)[0] == "none"
    assert choice.choose_filtered("classic", "toksvig", filters=False, max_texels_per_pixel=None)[0] == "toksvig"
    with pytest.raises(choice.ChoiceError, match="not a choice for the isotropic"):
        choice.choose_filtered("isotropic", "renormalize", filters=True, max_texels_per_pixel=3.0)


@pytest.mark.parametrize("apart_deg", [0.1, 0.5, 2.0, 5.0, 20.0])
@pytest.mark.parametrize("exponent", [1.0, 20.0, 200.0, 10000.0])
def test_auto_renormalizes_a_magnified_map_whose_neighbours_are_unlike_enough_to_dim_the_lobe(apart_deg, exponent):
    """Magnified, a Linear or Cubic read blends two neighbours: exact renormalizes where its
    blended offset, unrenormalized, would lose more than half an 8-bit level of the lobe's peak.
    The reference: the even blend of two unit normals that far apart, in float64, and the
    lobe cos^n of it against that of its renormalized direction."""
    from perturbed_brdf.core import choice
    t = np.radians(apart_deg / 2)
    a, b = np.array([np.sin(t), 0.0, np.cos(t)]), np.array([-np.sin(t), 0.0, np.cos(t)])
    m = 0.5 * (a + b)
    loss = 1.0 - float(np.dot(m, m / np.linalg.norm(m))) ** exponent
    want = "renormalize" if loss > 0.5 / 255 else "none"
    got, why = choice.choose_filtered("exact", max_texels_per_pixel=0.4, neighbours={"max_deg": apart_deg},
                                      exponent=exponent)
    assert got == want, (loss, why)
    assert why["lobe_loss"] == pytest.approx(loss, rel=1e-9, abs=1e-15)
    assert ("magnified, but" in why["filtered"]) == (want == "renormalize")


def test_the_map_neighbours_decide_only_where_the_map_is_magnified_and_read_filtered():
    from perturbed_brdf.core import choice
    sharp = {"max_deg": 20.0}
    assert choice.choose_filtered("exact", max_texels_per_pixel=0.4, exponent=20.0)[0] == "none"  # not measured
    assert choice.choose_filtered("exact", filters=False, max_texels_per_pixel=0.4, neighbours=sharp,
                                  exponent=20.0)[0] == "none"  # Closest: nothing blended
    assert choice.choose_filtered("exact", max_texels_per_pixel=3.0, neighbours={"max_deg": 0.0},
                                  exponent=20.0)[0] == "renormalize"  # minified: many texels, as before
    for m in ("classic", "isotropic", "signed"):
        assert choice.choose_filtered(m, max_texels_per_pixel=0.4, neighbours=sharp, exponent=20.0)[0] == "none"


def test_the_comparison_plan_adds_the_filter_aware_variants_only_where_maps_are_filtered():
    from perturbed_brdf.jobs import runner
    plain = [v["name"] for v in runner.plan(["exact"], ["exact"])]
    auto = [v["name"] for v in runner.plan(["exact"], ["exact"], auto_row=True)]
    both = [v["name"] for v in runner.plan(["exact"], ["exact"], filtered=True)]
    assert not any("renormalize" in n or "toksvig" in n for n in plain)
    assert set(auto) - set(plain) == {"exact/map renormalize"}  # auto's pick where a map is minified
    assert set(both) - set(plain) == {v["name"] for v in runner.FILTERED_VARIANTS}
    only = runner.plan(["exact"], ["exact"], filtered=True, only=["classic toksvig"])
    assert [v["name"] for v in only] == ["classic", "native", "classic toksvig"]
    with pytest.raises(ValueError, match="unknown variant 'exact/map toksvig'"):
        runner.plan(["exact"], ["exact"], filtered=True, only=["exact/map toksvig"])
    # the normal layout's row only when named (it is no default row)
    assert "exact/map normal renormalize" not in both
    named = runner.plan(["exact"], ["exact"], filtered=True, only=["exact/map normal renormalize"])
    assert [v["name"] for v in named][2:] == ["exact/map normal renormalize"] and named[2]["layout"] == "normal"


def test_a_large_mesh_is_judged_by_an_even_sample_of_its_triangles():
    P, uv = _square(-4.0, 0.5)
    many = footprint.MAX_TRIANGLES + 1000
    rho = footprint.texels_per_pixel(np.repeat(P, many // 2, 0), np.repeat(uv, many // 2, 0), _perspective(1.5),
                                     (200, 200), (512, 512))
    assert rho.size <= footprint.MAX_TRIANGLES * 10
    assert np.allclose(rho, 512 * (2 * 4.0 / (200 * 1.5)), rtol=1e-6)  # the same square's footprint


def test_an_integer_normal_map_read_as_its_own_offset_map_is_always_renormalized_by_exact():
    """The normal layout read from an 8-bit map: its texels are not of unit length (classic
    normalizes them), so exact renormalizes even where nothing is averaged; the methods that read
    no direction are left alone."""
    from perturbed_brdf.core import choice
    for filters, texels in ((False, 9.0), (True, 0.4), (True, None)):
        f, why = choice.choose_filtered("exact", filters=filters, max_texels_per_pixel=texels, unit_texels=False)
        assert f == "renormalize" and "not of unit length" in why["filtered"], why
    assert choice.choose_filtered("isotropic", filters=False, max_texels_per_pixel=None, unit_texels=False)[0] == "none"
    assert choice.choose_filtered("exact", filters=False, max_texels_per_pixel=9.0, unit_texels=True)[0] == "none"


def test_the_normal_layout_is_the_8_bit_normal_map_and_renormalized_it_is_classics_normal():
    """An 8-bit OpenGL normal map's bytes, decoded as the normal layout: cos dg is z = 2v - 1, the
    scaled tilt (x, y); renormalized (the length of (x, y, z), as the shader's Filtered does) it is
    the normal classic computes from the same bytes, normalize(2v - 1), in float64."""
    from perturbed_brdf.core import bake
    rng = np.random.default_rng(11)
    v = rng.normal(size=(17, 13, 3)) * (0.4, 0.4, 1.0)
    v[..., 2] = np.abs(v[..., 2]) + 0.05
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    px = np.round((v + 1.0) / 2.0 * 255.0) / 255.0  # what the PNG stores, read back
    classic = 2.0 * px - 1.0
    classic /= np.linalg.norm(classic, axis=-1, keepdims=True)
    tx = bake.decode_layout(px, "normal")
    raw = np.concatenate([tx.scaled, tx.cos[..., None]], -1)
    assert np.allclose(raw, 2.0 * px - 1.0, atol=1e-15)
    assert np.allclose(tx.sin, np.hypot(raw[..., 0], raw[..., 1]), atol=1e-15)
    assert np.allclose(raw / np.linalg.norm(raw, axis=-1, keepdims=True), classic, atol=1e-12)
    # and the power of the check: unrenormalized, 8-bit texels are off unit length by up to ~0.5 %
    assert np.max(np.abs(np.linalg.norm(raw, axis=-1) - 1.0)) > 1e-3
