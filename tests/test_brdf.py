"""BRDF evaluation: classic against an independent normal-map reference, the angle methods
against analytic identities, and no NaN/Inf for any finite input."""
import numpy as np
import pytest
from hypothesis import given, strategies as st
from hypothesis.extra.numpy import arrays

from perturbed_brdf.core import brdf, sines

RNG = np.random.default_rng(7)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_frame(n):
    N = unit(RNG.normal(size=(n, 3)))
    T = unit(np.cross(N, RNG.normal(size=(n, 3))))
    return N, T


def random_texels(n, max_deg=80.0):
    dg = np.radians(RNG.uniform(0, max_deg, n))
    phi = RNG.uniform(0, 2 * np.pi, n)
    nts = np.stack([np.sin(dg) * np.cos(phi), np.sin(dg) * np.sin(phi), np.cos(dg)], -1)
    return brdf.texels_from_normal(nts), dg, phi


def upper(N, n):
    """Random unit vectors in the hemisphere of N."""
    v = unit(RNG.normal(size=(n, 3)))
    return np.where((np.sum(v * N, -1) < 0)[:, None], -v, v)


def random_case(n):
    """(N, T, texels, L, V) for n pixels: random frames, offsets and lights above the surface."""
    N, T = random_frame(n)
    tx, _, _ = random_texels(n)
    return N, T, tx, upper(N, n), upper(N, n)


def blender_normal_map(N, T, sign, nts):
    """Cycles' Normal Map node (tangent space), as in its source: B = sign cross(N, T)."""
    B = sign * np.cross(N, T)
    return unit(nts[:, :1] * T + nts[:, 1:2] * B + nts[:, 2:3] * N)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_classic_is_normal_mapping(sign):
    n = 20000
    N, T = random_frame(n)
    tx, _, _ = random_texels(n)
    L, V = upper(N, n), upper(N, n)
    sh = brdf.shade("classic", normal=N, tangent=T, light=L, view=V, texels=tx, exponent=37,
                    bitangent_sign=sign, dtype=np.float64)
    Np = blender_normal_map(N, T, sign, tx.normal)
    H = unit(L + V)
    assert np.allclose(sh.cos_g, np.sum(Np * H, -1), atol=1e-12)
    assert np.allclose(sh.specular, np.clip(np.sum(Np * H, -1), 0, 1) ** 37, atol=1e-12)
    assert np.allclose(sh.diffuse, np.clip(np.sum(Np * L, -1), 0, 1), atol=1e-12)


def test_exact_method_equals_classic_for_an_orthonormal_frame():
    n = 20000
    N, T = random_frame(n)
    tx, _, _ = random_texels(n)
    L, V = upper(N, n), upper(N, n)
    kw = dict(normal=N, tangent=T, light=L, view=V, texels=tx, exponent=500.0, dtype=np.float64,
              sine_dg="map")
    a, b = brdf.shade("classic", **kw), brdf.shade("exact", **kw)
    assert np.max(np.abs(a.cos_g - b.cos_g)) < 1e-12
    assert np.max(np.abs(a.cos_q - b.cos_q)) < 1e-12
    assert np.max(np.abs(a.specular - b.specular)) < 1e-9


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_exact_with_the_cos_dxdy_layout_is_normal_mapping_with_no_sine(sign):
    # The map stores (cos dg, sin dg d) = the normal's z, x, y: cos g' = cos g cos dg + (sin dg d).(H.T, H.B)
    from perturbed_brdf.core import bake
    N, T, tx, L, V = random_case(20000)
    px = bake.encode_layout(tx.normal, "cos_dxdy").astype(np.float64)
    dec = bake.decode_layout(px, "cos_dxdy", np.float64)
    assert dec.scaled is not None and np.allclose(dec.scaled, tx.normal[:, :2], atol=1e-6)
    sh = brdf.shade("exact", normal=N, tangent=T, light=L, view=V, texels=dec, exponent=200.0,
                    bitangent_sign=sign, sine_dg="map", dtype=np.float64)
    H = unit(L + V)
    # the stored normal, not renormalized (the 16-bit-exact product): x T + y B + z N
    stored = np.concatenate([dec.scaled, dec.cos[:, None]], -1)
    B = sign * np.cross(N, T)
    raw = stored[:, :1] * T + stored[:, 1:2] * B + stored[:, 2:3] * N
    assert np.max(np.abs(sh.cos_g - np.sum(raw * H, -1))) < 1e-12
    assert np.max(np.abs(sh.cos_q - np.sum(raw * L, -1))) < 1e-12
    # and Blender's Normal Map node (renormalized) to the float32 storage's rounding
    Np = blender_normal_map(N, T, sign, stored)
    assert np.max(np.abs(sh.cos_g - np.sum(Np * H, -1))) < 1e-6
    # the stored product is what is used: no sine (an approximation named for sin dg is ignored)
    other = brdf.shade("exact", normal=N, tangent=T, light=L, view=V, texels=dec, exponent=200.0,
                       bitangent_sign=sign, sine_dg="heron2", dtype=np.float64)
    assert np.array_equal(other.cos_g, sh.cos_g)
    # and the same texels as the four-channel map give the same result to float rounding
    four = bake.decode_layout(bake.encode_layout(tx.normal, "cos_sin_tilt").astype(np.float64), "cos_sin_tilt")
    ref = brdf.shade("exact", normal=N, tangent=T, light=L, view=V, texels=four, exponent=200.0,
                     bitangent_sign=sign, sine_dg="map", dtype=np.float64)
    assert np.max(np.abs(ref.cos_g - sh.cos_g)) < 1e-6


def test_isotropic_is_the_cosine_of_an_angle_difference():
    """sign +1: cos(g - dg), sign -1: cos(g + dg), with g the unperturbed angle to H."""
    n = 5000
    N, T = random_frame(n)
    tx, dg, _ = random_texels(n, 40)
    L, V = upper(N, n), upper(N, n)
    g = np.arccos(np.clip(np.sum(N * unit(L + V), -1), -1, 1))
    for sign, expect in ((1.0, np.cos(g - dg)), (-1.0, np.cos(g + dg))):
        sh = brdf.shade("isotropic", normal=N, tangent=T, light=L, view=V, texels=tx,
                        exponent=1, iso_sign=sign, dtype=np.float64)
        assert np.max(np.abs(sh.cos_g - expect)) < 1e-9  # arccos near 1 loses digits


def test_signed_equals_exact_when_tilt_points_along_h():
    n = 5000
    N, T = random_frame(n)
    B = np.cross(N, T)
    L, V = upper(N, n), upper(N, n)
    H = unit(L + V)
    ht = np.stack([np.sum(H * T, -1), np.sum(H * B, -1)], -1)
    d = unit(ht) * np.where(RNG.uniform(size=n) < 0.5, -1, 1)[:, None]  # toward or away from H
    dg = np.radians(RNG.uniform(0, 60, n))
    nts = np.concatenate([d * np.sin(dg)[:, None], np.cos(dg)[:, None]], -1)
    tx = brdf.texels_from_normal(nts)
    kw = dict(normal=N, tangent=T, light=L, view=V, texels=tx, exponent=10, dtype=np.float64)
    a, b = brdf.shade("signed", **kw), brdf.shade("exact", **kw)
    assert np.max(np.abs(a.cos_g - b.cos_g)) < 1e-12


def test_sine_methods_are_selectable_separately():
    n = 1000
    N, T = random_frame(n)
    tx, _, _ = random_texels(n)
    L, V = upper(N, n), upper(N, n)
    kw = dict(normal=N, tangent=T, light=L, view=V, texels=tx, exponent=10, dtype=np.float64)
    base = brdf.shade("signed", **kw)
    g_only = brdf.shade("signed", sine_g="cubic", **kw)
    dg_only = brdf.shade("signed", sine_dg="cubic", **kw)
    assert not np.allclose(base.cos_g, g_only.cos_g)
    assert not np.allclose(base.cos_g, dg_only.cos_g)
    assert not np.allclose(g_only.cos_g, dg_only.cos_g)
    # sin dg from the map equals exact sin dg
    from_map = brdf.shade("signed", sine_dg="map", **kw)
    assert np.allclose(from_map.cos_g, base.cos_g, atol=1e-12)


def test_unperturbed_diffuse_option():
    n = 100
    N, T = random_frame(n)
    tx, _, _ = random_texels(n)
    L, V = upper(N, n), upper(N, n)
    sh = brdf.shade("exact", normal=N, tangent=T, light=L, view=V, texels=tx, exponent=5,
                    perturb_diffuse=False, dtype=np.float64)
    assert np.allclose(sh.diffuse, np.clip(np.sum(N * L, -1), 0, 1))


def hard_cases():
    """N = +z; L = -V, grazing light, light behind, backfacing N, T parallel to N."""
    z = np.array([0.0, 0.0, 1.0])
    x = np.array([1.0, 0.0, 0.0])
    V = unit(np.array([0.3, 0.2, 0.9]))
    cases = [
        (z, x, -V, V),  # L = -V
        (z, x, x, V),  # grazing light, N.L = 0
        (z, x, unit(np.array([0.0, 1.0, -1e-7])), V),  # light just below
        (-z, x, unit(np.array([0.1, 0.2, 1.0])), V),  # backfacing normal
        (z, z, unit(np.array([0.1, 0.2, 1.0])), V),  # degenerate tangent
        (z, x, V, V),  # L = V: H = N
        (z, x, np.zeros(3), V),  # zero-length light vector
    ]
    return [np.array(c) for c in zip(*cases)]


@pytest.mark.parametrize("method", brdf.METHODS)
@pytest.mark.parametrize("exponent", [1.0, 50.0, 1000.0, 10000.0])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_no_nan_or_inf_on_hard_cases(method, exponent, dtype):
    N, T, L, V = hard_cases()
    n = len(N)
    dg = np.radians(np.linspace(0, 89, n))
    tx = brdf.texels_from_normal(np.stack([np.sin(dg), 0 * dg, np.cos(dg)], -1))
    for sine in sines.SINE_NAMES:
        sh = brdf.shade(method, normal=N, tangent=T, light=L, view=V, texels=tx, exponent=exponent,
                        sine_g=sine, sine_dg=sine, dtype=dtype)
        for arr in (sh.specular, sh.diffuse):
            assert np.all(np.isfinite(arr)) and np.all(arr >= 0) and np.all(arr <= 1)
    # L = -V, light below and zero light: nothing lit
    assert sh.specular[0] == 0 and sh.specular[2] == 0 and sh.specular[6] == 0


vec = arrays(np.float64, 3, elements=st.floats(-1e6, 1e6))


@given(vec, vec, vec, vec, st.floats(0, 1.5), st.floats(1, 10000),
       st.sampled_from(brdf.METHODS), st.sampled_from(sines.SINE_NAMES))
def test_any_finite_input_gives_finite_output(N, T, L, V, dg, n, method, sine):
    tx = brdf.texels_from_normal(np.array([[np.sin(dg), 0.0, np.cos(dg) + 1e-3]]))
    sh = brdf.shade(method, normal=N[None], tangent=T[None], light=L[None], view=V[None],
                    texels=tx, exponent=n, sine_g=sine, sine_dg=sine)
    rad = brdf.radiance(sh, ambient=0.1)
    assert np.all(np.isfinite(rad)) and np.all(np.isfinite(sh.specular))


def test_radiance_combines_lobes():
    sh = brdf.Shading(np.array([1.0]), np.array([1.0]), np.array([0.25]), np.array([0.5]))
    rad = brdf.radiance(sh, light_color=(1, 0.5, 0), strength=2, diffuse_color=(0.2, 0.4, 0.6),
                        specular_color=(1, 1, 1), ambient=0.1, dtype=np.float64)
    expect = 0.1 * np.array([0.2, 0.4, 0.6]) + 2 * np.array([1, 0.5, 0]) * (
        np.array([0.2, 0.4, 0.6]) * 0.5 + 0.25)
    assert np.allclose(rad[0], expect)


def test_unknown_method():
    with pytest.raises(ValueError, match="unknown method"):
        brdf.shade("bump", normal=[0, 0, 1], tangent=[1, 0, 0], light=[0, 0, 1], view=[0, 0, 1],
                   texels=brdf.texels_from_normal([0, 0, 1]), exponent=1)


@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9), st.floats(0.0, 6.283), st.floats(0.0, 1.2),
       st.sampled_from([1.0, -1.0]), st.floats(-0.7, 0.7), st.floats(-0.7, 0.7))
def test_object_frame_gives_blenders_normal_map_node_on_an_unevenly_scaled_object(m, a, b, sign, x, y):
    # Cycles' tangent-space Normal Map node, written here in float64: the map applied in object
    # space, N' = normalize(M^-T (x To + y Bo + z No)); what the shader sees in the world is
    # N = normalize(M^-T No) and the Tangent node's T = M^-T To made orthogonal to N
    M = np.eye(3) * 1.5 + 0.5 * np.array(m).reshape(3, 3)
    if np.linalg.det(M) < 0.2 or np.linalg.cond(M) > 30:
        return
    No = np.array([np.sin(b) * np.cos(a), np.sin(b) * np.sin(a), np.cos(b)])
    To = np.cross(No, [0.3, 0.9, 0.1])
    To /= np.linalg.norm(To)
    Bo = sign * np.cross(No, To)
    Mit = np.linalg.inv(M).T
    z = np.sqrt(1.0 - x * x - y * y)
    want = Mit @ (x * To + y * Bo + z * No)
    want /= np.linalg.norm(want)
    N = Mit @ No
    N /= np.linalg.norm(N)
    T = Mit @ To
    T -= (T @ N) * N
    T /= np.linalg.norm(T)
    Tp, Bp = brdf.object_frame(N, T, sign, M, np.float64)
    got = x * Tp + y * Bp + z * N
    assert np.allclose(got / np.linalg.norm(got), want, atol=1e-9)
    # and the shader's classic and exact methods agree with it through shade(matrix=...)
    texels = brdf.texels_from_normal(np.array([[x, y, z]]), np.float64)
    L = np.array([[0.3, -0.2, 0.93]]) / np.linalg.norm([0.3, -0.2, 0.93])
    args = dict(normal=N[None], tangent=T[None], light=L, view=N[None], texels=texels, exponent=20.0,
                bitangent_sign=sign, matrix=M, dtype=np.float64)
    classic = brdf.shade("classic", **args)
    exact = brdf.shade("exact", sine_dg="map", **args)
    assert np.allclose(classic.cos_q, want @ L[0], atol=1e-9)
    assert np.allclose(exact.cos_q, classic.cos_q, atol=1e-9) and np.allclose(exact.cos_g, classic.cos_g, atol=1e-9)
