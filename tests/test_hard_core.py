"""Hard cases for the numerical core (no bpy): hypothesis property tests.

Every test here is deterministic (``derandomize=True``) and small (``max_examples`` of 20-50), so the
file runs in a few seconds and a failure reproduces on every machine.

What is checked, per module:

- ``lut.pre_integrated``: random valid profiles, N.L anywhere (also outside [-1, 1]), radii from
  1e-3 to 1e9 mm and 0, inf, float32 inputs: finite, in [0, 1], non-decreasing in N.L, exactly
  saturate(N.L) at r = inf; bad input (NaN, negative radius, bad profiles) raises ValueError.
- ``lut.generate``: random profiles of 1-6 Gaussians, both models, any axes and minimum radius: finite
  float32, in [0, 1], non-decreasing in N.L, row 0 exactly saturate(N.L), within 1e-5 of ``pre_integrated``.
- ``Lut.sample`` against ``pre_integrated``: within the bilinear interpolation error, measured for the
  default 256 x 256 LUT as h/4 at the saturate kink (h = 2/(W - 1), the N.L step: 1/510 = 1.96e-3),
  asserted as h/4 * 1.01 + 1e-5; away from the kink (|N.L| >= 0.05) within 1e-4 (measured 2.8e-5).
- ``curvature.vertex_curvature`` on random degenerate meshes: finite, >= 0 unsigned, exact 2^-k
  scaling for a 2^k scale.
- ``normalmap.decode`` / ``encode`` / ``soften`` on random images with NaN, Inf, zero vectors, 1 x 1
  and non-square sizes: finite, unit-length (decoded) output.
- ``uvraster`` on degenerate UV layouts (NaN, Inf, huge, coincident, collinear, outside [0, 1]).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from conftest import require

hypothesis = require("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from evaluation import meshgen  # noqa: E402
from skin_shading.core import curvature, lut, normalmap, uvraster  # noqa: E402
from skin_shading.core.profile import DEON_SKIN, Profile  # noqa: E402

SETTINGS = settings(max_examples=50, deadline=None, derandomize=True, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(SETTINGS, max_examples=20)

# --- strategies ---------------------------------------------------------------------------------

log_variance = st.floats(min_value=-4.0, max_value=3.0)  # variances 1e-4 ... 1e3 mm^2


@st.composite
def profiles(draw, max_gaussians=4):
    """A valid sum-of-Gaussians profile: 1-4 Gaussians of any width, weights with every channel > 0."""
    n = draw(st.integers(1, max_gaussians))
    variances = tuple(10.0 ** draw(log_variance) for _ in range(n))
    weights = [[draw(st.floats(0.0, 1.0)) for _ in range(3)] for _ in range(n)]
    lead = draw(st.integers(0, n - 1))
    weights[lead] = [w + 1e-3 for w in weights[lead]]  # no channel sums to 0
    return Profile(variances, tuple(tuple(w) for w in weights))


ndotl_values = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
radius_exponents = st.floats(min_value=-3.0, max_value=9.0)  # 1e-3 ... 1e9 mm


def _monotone(d, ndotl, tol):
    """d (N, 3) at ``ndotl`` (N,): non-decreasing in N.L within ``tol``."""
    order = np.argsort(ndotl, kind="stable")
    steps = np.diff(d[order], axis=0)
    return steps.min(initial=0.0) >= -tol


# --- the LUT integrator -------------------------------------------------------------------------


@SETTINGS
@given(profile=profiles(), ndotl=st.lists(ndotl_values, min_size=1, max_size=12),
       exponent=radius_exponents, model=st.sampled_from(["ring", "sphere"]))
def test_pre_integrated_is_a_valid_diffuse_for_any_profile(profile, ndotl, exponent, model):
    nl = np.array(ndotl + [-1.0, 0.0, 1.0])
    radius = 10.0**exponent
    d = lut.pre_integrated(nl, radius, profile, model)
    assert d.shape == nl.shape + (3,)
    assert np.all(np.isfinite(d))
    assert d.min() >= 0.0 and d.max() <= 1.0
    # The ring model is converged to ~1e-15, the sphere model to ~2e-8 (its docstring).
    assert _monotone(d, nl, 1e-12 if model == "ring" else 1e-7), d
    # N.L is clamped: values outside [-1, 1] read the end values.
    clamped = lut.pre_integrated(np.clip(nl, -1.0, 1.0), radius, profile, model)
    assert np.array_equal(d, clamped)


@FEW
@given(profile=profiles(), ndotl=st.lists(ndotl_values, min_size=1, max_size=8))
def test_flat_skin_is_saturate_exactly(profile, ndotl):
    nl = np.array(ndotl)
    want = np.repeat(np.clip(nl, 0.0, 1.0)[:, None], 3, axis=1)
    for radius in (np.inf, 1e9, 1e12, 1e300):
        for model in ("ring", "sphere"):
            assert np.array_equal(lut.pre_integrated(nl, radius, profile, model), want)


@pytest.mark.parametrize("radius", [0.0, 5e-324, 1e-300, 1e-9, 1e-6, 1e-3, 1.0, 1e3, 1e6, 1e8, 999_999_999.0,
                                    1e9, np.inf])
@pytest.mark.parametrize("model", ["ring", "sphere"])
def test_radius_over_every_order_of_magnitude(radius, model):
    nl = np.linspace(-1.5, 1.5, 31)
    d = lut.pre_integrated(nl, radius, model=model)
    assert np.all(np.isfinite(d)) and d.min() >= 0.0 and d.max() <= 1.0
    assert _monotone(d, nl, 1e-12 if model == "ring" else 1e-7)
    if radius <= 1e-6:  # the r -> 0 limit: light spread all around, the same at every N.L
        assert np.ptp(d, axis=0).max() < 1e-7
        assert d[0] == pytest.approx(np.full(3, 1 / np.pi if model == "ring" else 0.25), abs=1e-7)


@FEW
@given(ndotl=hnp.arrays(np.float32, st.integers(1, 16), elements=st.floats(-1.5, 1.5, width=32)),
       exponent=st.floats(-3.0, 9.0))
def test_float32_inputs_match_float64(ndotl, exponent):
    radius32 = np.float32(10.0**exponent)
    d32 = lut.pre_integrated(ndotl, radius32)
    d64 = lut.pre_integrated(ndotl.astype(np.float64), float(radius32))
    assert d32.dtype == np.float64 and np.all(np.isfinite(d32))
    assert np.array_equal(d32, d64)


def test_generate_random_profiles_stays_in_range():
    """A few extreme single-Gaussian profiles (1e-8 ... 1e6 mm^2): every texel finite, in [0, 1], row 0 exact."""
    for variance in (1e-8, 1e-4, 1.0, 1e3, 1e6):
        profile = Profile((variance,), ((1.0, 1.0, 1.0),))
        for model, size in (("ring", 32), ("sphere", 8)):
            table = lut.generate(size, size, profile, model=model)
            data = table.data.astype(np.float64)
            assert np.all(np.isfinite(data)) and data.min() >= 0.0 and data.max() <= 1.0, (variance, model)
            assert np.array_equal(data[0], np.repeat(np.maximum(table.axes.ndotl_at(), 0)[:, None], 3, 1).astype(
                np.float32))
            assert np.diff(data, axis=1).min() >= -1e-6, (variance, model)


@SETTINGS
@given(profile=profiles(6), min_radius=st.floats(-3.0, 3.0), width=st.integers(2, 24), height=st.integers(2, 24),
       model=st.sampled_from(["ring", "sphere"]))
def test_generate_for_any_profile_and_axes(profile, min_radius, width, height, model):
    table = lut.generate(width, height, profile, model=model, min_radius_mm=10.0**min_radius)
    assert table.data.dtype == np.float32 and np.all(np.isfinite(table.data))
    data = table.data.astype(np.float64)
    assert data.shape == (height, width, 3)
    assert data.min() >= 0.0 and data.max() <= 1.0
    assert np.diff(data, axis=1).min() >= -1e-6
    assert np.array_equal(table.data[0], np.repeat(np.maximum(table.axes.ndotl_at(), 0)[:, None], 3, 1).astype(
        np.float32))
    # generate's shared-grid route against the direct quadrature: within 1e-5 (measured <= 3e-8, float32
    # rounding, over random profiles of 1-6 Gaussians with variances 1e-4 ... 1e3 mm^2).
    nl, rr = np.meshgrid(table.axes.ndotl_at(), table.axes.radius_at())
    assert np.abs(data - lut.pre_integrated(nl, rr, profile, model)).max() <= 1e-5


# --- LUT lookup against direct evaluation -------------------------------------------------------

#: Bilinear interpolation error bound of the default LUT: h/4 at the saturate kink, h = 2/(W - 1).
KINK_BOUND = 0.25 * 2.0 / 255.0 * 1.01 + 1e-5
#: Away from the kink (|N.L| >= 0.05), measured 2.8e-5 for the default 256 x 256 ring LUT.
SMOOTH_BOUND = 1e-4


@pytest.fixture(scope="module")
def default_lut():
    return lut.generate()


def test_lut_sample_within_interpolation_error(default_lut):
    rng = np.random.default_rng(6)
    nl = np.concatenate([rng.uniform(-1, 1, 3000), np.linspace(-0.02, 0.02, 201), np.zeros(64)])
    kappa = np.concatenate([rng.uniform(0, 1, 3000), rng.uniform(0, 0.02, 201), np.linspace(0, 1, 64)])
    with np.errstate(divide="ignore"):
        radius = 1.0 / kappa
    error = np.abs(default_lut.sample(nl, kappa) - lut.pre_integrated(nl, radius)).max(axis=1)
    assert error.max() <= KINK_BOUND, (error.max(), nl[np.argmax(error)], kappa[np.argmax(error)])
    assert error.max() >= 0.9 * 0.25 * 2 / 255  # the bound is attained (it is not a loose guess)
    smooth = np.abs(nl) >= 0.05
    assert error[smooth].max() <= SMOOTH_BOUND


@SETTINGS
@given(ndotl=st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=20),
       kappa=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=20))
def test_lut_sample_clamps_and_stays_finite(default_lut, ndotl, kappa):
    nl = np.array(ndotl)[:, None]
    k = np.array(kappa)[None, :]
    sampled = default_lut.sample(nl, k)
    assert sampled.shape == (nl.size, k.size, 3)
    assert np.all(np.isfinite(sampled)) and sampled.min() >= 0.0 and sampled.max() <= 1.0
    assert np.array_equal(sampled, default_lut.sample(np.clip(nl, -1, 1), np.clip(k, 0, 1)))


@FEW
@given(ndotl=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=30), width=st.integers(2, 64))
def test_flat_row_interpolation_error_is_at_most_a_quarter_step(ndotl, width):
    table = lut.generate(width, 2)
    nl = np.array(ndotl)
    error = np.abs(table.sample(nl, 0.0) - np.maximum(nl, 0.0)[:, None]).max()
    assert error <= 0.25 * 2.0 / (width - 1) + 1e-6


# --- bad input to the LUT and profiles ----------------------------------------------------------


@pytest.mark.parametrize("ndotl, radius, match", [
    (np.nan, 1.0, "N.L contains NaN"),
    ([0.1, np.nan], 1.0, "N.L contains NaN"),
    (0.5, np.nan, "radius_mm contains NaN"),
    (0.5, -1e-9, "radius_mm must be >= 0"),
    (0.5, -np.inf, "radius_mm must be >= 0"),
])
def test_pre_integrated_refuses_bad_input(ndotl, radius, match):
    with pytest.raises(ValueError, match=match):
        lut.pre_integrated(ndotl, radius)


bad_numbers = st.sampled_from([0.0, -1.0, -1e-300, np.nan, np.inf, -np.inf])


@SETTINGS
@given(bad=bad_numbers, where=st.integers(0, 5))
def test_profile_refuses_invalid_variances(bad, where):
    variances = list(DEON_SKIN.variances_mm2)
    variances[where] = bad
    with pytest.raises(ValueError, match="variances must be positive and finite"):
        Profile(tuple(variances), DEON_SKIN.weights)


@SETTINGS
@given(bad=st.sampled_from([-1.0, -1e-300, np.nan, np.inf, -np.inf]), row=st.integers(0, 5), col=st.integers(0, 2))
def test_profile_refuses_invalid_weights(bad, row, col):
    weights = [list(w) for w in DEON_SKIN.weights]
    weights[row][col] = bad
    with pytest.raises(ValueError, match="weights must be finite and non-negative"):
        Profile(DEON_SKIN.variances_mm2, tuple(tuple(w) for w in weights))


@pytest.mark.parametrize("variances, weights, match", [
    ((), (), "at least one Gaussian"),
    ((1.0,), ((1.0, 1.0),), "one \\(R, G, B\\) row"),
    ((1.0, 2.0), ((1.0, 1.0, 1.0),), "one \\(R, G, B\\) row"),
    ((1.0,), ((1.0, 0.0, 1.0),), "the G channel's weights sum to 0"),
    ((1.0, 2.0), ((0.0, 1.0, 1.0), (0.0, 1.0, 1.0)), "the R channel"),
])
def test_profile_refuses_malformed_shapes(variances, weights, match):
    with pytest.raises(ValueError, match=match):
        Profile(variances, weights)


@pytest.mark.parametrize("data", [{}, {"variances_mm2": [1.0]}, {"variances_mm2": None, "weights_rgb": None},
                                  [], "deon", {"variances_mm2": [1.0], "weights_rgb": [[1, 1]]},
                                  {"variances_mm2": ["a"], "weights_rgb": [[1, 1, 1]]}])
def test_profile_from_dict_refuses_garbage(data):
    with pytest.raises(ValueError):
        Profile.from_dict(data)


@pytest.mark.parametrize("width, height, radius, match", [
    (1, 16, 1.0, "at least 2 x 2"), (16, 0, 1.0, "at least 2 x 2"), (-5, 16, 1.0, "at least 2 x 2"),
    (lut.MAX_LUT_SIZE + 1, 16, 1.0, f"limited to {lut.MAX_LUT_SIZE}"),
    (16, 10**9, 1.0, f"limited to {lut.MAX_LUT_SIZE}"),
    (2.5, 16, 1.0, "whole number"), (True, 16, 1.0, "whole number"), ("16", 16, 1.0, "whole number"),
    (16, 16, 0.0, "min_radius_mm"), (16, 16, -1.0, "min_radius_mm"), (16, 16, np.nan, "min_radius_mm"),
    (16, 16, np.inf, "min_radius_mm"),
])
def test_lut_axes_refuse_absurd_sizes_quickly(width, height, radius, match):
    with pytest.raises(ValueError, match=match):
        lut.generate(width, height, min_radius_mm=radius)  # refused before any work


def test_generate_refuses_bad_model_and_panels():
    with pytest.raises(ValueError, match="model must be one of"):
        lut.generate(8, 8, model="cylinder")
    with pytest.raises(ValueError, match="panels"):
        lut.generate(8, 8, panels=0)
    with pytest.raises(ValueError, match="model must be one of"):
        lut.pre_integrated(0.5, 1.0, model="torus")


# --- curvature on degenerate meshes -------------------------------------------------------------


@st.composite
def degenerate_meshes(draw):
    """A small base mesh (sphere, plane, random soup) with random damage applied."""
    kind = draw(st.sampled_from(["sphere", "plane", "soup"]))
    if kind == "sphere":
        v, f = meshgen.uv_sphere(1.0, draw(st.integers(3, 10)), draw(st.integers(2, 6)))
    elif kind == "plane":
        v, f = meshgen.plane(1.0, draw(st.integers(1, 5)))
    else:
        n = draw(st.integers(1, 12))
        v = np.array(draw(st.lists(st.tuples(*[st.floats(-1, 1)] * 3), min_size=n, max_size=n)), dtype=np.float64)
        f = np.array(draw(st.lists(st.tuples(*[st.integers(0, n - 1)] * 3), min_size=0, max_size=16)),
                     dtype=np.int64).reshape(-1, 3)
    v = np.array(v, dtype=np.float64)
    f = np.array(f, dtype=np.int64)
    if f.ndim == 2 and f.shape[1] == 4 and draw(st.booleans()):
        f = np.concatenate([f[:, :3], f[:, [0, 2, 3]]])
    tri = f.shape[1] == 3
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    for damage in draw(st.lists(st.sampled_from(["duplicate", "loose", "zero_area", "repeat", "fan", "flip",
                                                  "collapse", "nan", "inf"]), max_size=4)):
        n = len(v)
        if damage == "duplicate":  # split every face's first corner onto a copy (a seam)
            v = np.concatenate([v, v[f[:, 0]]])
            f = f.copy()
            f[:, 0] = n + np.arange(len(f))
        elif damage == "loose":
            v = np.concatenate([v, rng.normal(size=(3, 3))])
        elif damage == "zero_area" and tri and n >= 2:  # a collinear triangle
            a, b = rng.integers(0, n, 2)
            v = np.concatenate([v, [(v[a] + v[b]) / 2]])
            f = np.concatenate([f, [[a, b, n]]])
        elif damage == "repeat" and tri:
            a = int(rng.integers(0, n))
            f = np.concatenate([f, [[a, a, (a + 1) % n]]])
        elif damage == "fan" and tri and len(f):  # three more faces on one edge: non-manifold
            a, b = f[0, 0], f[0, 1]
            v = np.concatenate([v, rng.normal(size=(3, 3))])
            f = np.concatenate([f, [[a, b, n], [b, a, n + 1], [a, b, n + 2]]])
        elif damage == "flip" and len(f):
            flip = rng.random(len(f)) < 0.5
            f = f.copy()
            f[flip] = f[flip][:, ::-1]
        elif damage == "collapse" and n:  # several vertices at one point
            idx = rng.integers(0, n, max(1, n // 3))
            v = v.copy()
            v[idx] = v[idx[0]]
        elif damage in ("nan", "inf") and n:
            v = v.copy()
            v[int(rng.integers(0, n)), int(rng.integers(0, 3))] = np.nan if damage == "nan" else -np.inf
    scale = 2.0 ** draw(st.integers(-200, 200))
    return v, f, scale


@SETTINGS
@given(mesh=degenerate_meshes(), smoothing=st.integers(0, 3), signed=st.booleans())
def test_curvature_is_finite_on_degenerate_meshes(mesh, smoothing, signed):
    v, f, scale = mesh
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", curvature.CurvatureWarning)
        h = curvature.vertex_curvature(v * scale, f, smoothing, signed=signed)
        h1 = curvature.vertex_curvature(v, f, smoothing, signed=signed)
    assert h.shape == (len(v),) and h.dtype == np.float64
    assert np.all(np.isfinite(h))
    if not signed:
        assert h.min(initial=0.0) >= 0.0
    # Scaling by 2^k scales the curvature by exactly 2^-k (the module docstring), where nothing overflows.
    if np.all(np.isfinite(h1)) and np.all(np.isfinite(h1 / scale)) and abs(math.log2(scale)) <= 60:
        np.testing.assert_array_equal(h, h1 / scale)


@pytest.mark.parametrize("scale", [1e-300, 1e-30, 1e-6, 1e6, 1e30, 1e300])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_curvature_of_tiny_and_huge_spheres(scale, dtype):
    v, f = meshgen.uv_sphere(1.0, 16, 8)
    if dtype == np.float32 and not 1e-30 <= scale <= 1e30:
        pytest.skip("not representable in float32")
    vs = (v * scale).astype(dtype)
    h = curvature.vertex_curvature(vs, f)
    assert np.all(np.isfinite(h))
    assert np.median(h) * scale == pytest.approx(1.0, rel=2e-3)


@pytest.mark.parametrize("vertices, faces", [
    (np.zeros((0, 3)), np.zeros((0, 3), np.int64)),
    (np.zeros((4, 3)), np.array([[0, 1, 2], [1, 2, 3]])),  # every vertex at one point
    (np.full((3, 3), np.nan), np.array([[0, 1, 2]])),
    (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e308, -1e308, 1e308]]), np.array([[0, 1, 2], [1, 2, 3]])),
    (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.int32), np.array([[0, 1, 2], [0, 2, 1]])),
    (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]), np.array([[0, 1, 2, 3]])),
])
def test_curvature_corner_meshes(vertices, faces):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", curvature.CurvatureWarning)
        h = curvature.vertex_curvature(vertices, faces, 2)
    assert h.shape == (len(vertices),) and np.all(np.isfinite(h))


@pytest.mark.parametrize("vertices, faces, smoothing, match", [
    (np.zeros((3, 2)), np.array([[0, 1, 2]]), 0, "shape \\(n, 3\\)"),
    (np.array([["a", "b", "c"]]), np.array([[0, 0, 0]]), 0, "real numeric"),
    (np.zeros((3, 3)), np.array([[0, 1, 3]]), 0, "out of range"),
    (np.zeros((3, 3)), np.array([[0, -1, 2]]), 0, "out of range"),
    (np.zeros((3, 3)), np.array([[0.0, 1.0, 2.0]]), 0, "integer"),
    (np.zeros((3, 3)), np.array([[0, 1]]), 0, "faces must have shape"),
    (np.zeros((3, 3)), np.array([[0, 1, 2]]), -1, "smoothing"),
    (np.zeros((3, 3)), np.array([[0, 1, 2]]), 1.5, "smoothing"),
])
def test_curvature_refuses_malformed_input(vertices, faces, smoothing, match):
    with pytest.raises(ValueError, match=match):
        curvature.vertex_curvature(vertices, faces, smoothing)


# --- normal maps --------------------------------------------------------------------------------

special_floats = st.one_of(st.floats(-0.5, 1.5, width=32), st.sampled_from([0.0, 0.5, 1.0, np.nan, np.inf, -np.inf]))


@st.composite
def normal_images(draw, dtypes=(np.float32, np.float64, np.uint8, np.uint16)):
    h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    c = draw(st.sampled_from([2, 3, 4]))
    dtype = draw(st.sampled_from(dtypes))
    if np.issubdtype(dtype, np.integer):
        top = np.iinfo(dtype).max
        return draw(hnp.arrays(dtype, (h, w, c), elements=st.integers(0, top)))
    px = draw(hnp.arrays(dtype, (h, w, c), elements=special_floats))
    if draw(st.booleans()):  # whole zero-vector pixels (mid grey) and all-NaN pixels
        px[0, 0, :] = 0.5
        px[-1, -1, :] = np.nan
    return px


def _unit(n, tol=1e-5):
    length = np.linalg.norm(n.astype(np.float64), axis=-1)
    return np.all(np.isfinite(n)) and (length.size == 0 or np.abs(length - 1.0).max() <= tol)


@SETTINGS
@given(px=normal_images(), convention=st.sampled_from(["OPENGL", "DIRECTX", "opengl"]))
def test_decode_gives_unit_vectors_for_any_image(px, convention):
    decoded = normalmap.decode(px, convention)
    assert decoded.normals.shape == px.shape[:2] + (3,) and decoded.normals.dtype == np.float32
    assert _unit(decoded.normals)
    if np.issubdtype(px.dtype, np.floating):
        bad_pixels = int((~np.isfinite(px[..., :3])).any(axis=-1).sum())
        assert decoded.repaired >= bad_pixels


@SETTINGS
@given(vectors=hnp.arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 6), st.just(3)),
                          elements=st.one_of(st.floats(-1e30, 1e30), st.sampled_from([0.0, np.nan, np.inf]))))
def test_encode_is_finite_and_in_range(vectors):
    encoded = normalmap.encode(vectors)
    assert np.all(np.isfinite(encoded)) and encoded.min() >= 0.0 and encoded.max() <= 1.0
    assert _unit(encoded * 2.0 - 1.0, 1e-5)


densities = st.one_of(
    st.sampled_from([1.0, 0.0, -1.0, np.nan, np.inf, 1e-30, 1e30, 0.05]),
    st.floats(1e-3, 10.0),
)


@SETTINGS
@given(px=normal_images((np.float32, np.uint8)), data=st.data(), convention=st.sampled_from(["OPENGL", "DIRECTX"]),
       fill=st.booleans())
def test_soften_gives_unit_vectors_for_any_image(px, data, convention, fill):
    h, w = px.shape[:2]
    island = data.draw(hnp.arrays(np.int32, (h, w), elements=st.integers(-1, 2)), label="island")
    if data.draw(st.booleans(), label="density map"):
        density = data.draw(hnp.arrays(np.float64, (h, w), elements=densities), label="density")
    else:
        density = data.draw(densities, label="density")
    with np.errstate(all="ignore"):
        maps = normalmap.soften(px, island, density, convention=convention, fill_gutters=fill)
    for channel in "RGB":
        encoded = maps[channel]
        assert encoded.shape == (h, w, 3)
        assert np.all(np.isfinite(encoded)) and encoded.min() >= 0.0 and encoded.max() <= 1.0
        assert _unit(encoded * 2.0 - 1.0, 1e-4), channel
    assert maps["report"]["islands"] <= 3


def test_soften_constant_island_stays_constant_at_any_density():
    px = np.zeros((5, 7, 3), np.float32)
    px[...] = (0.6, 0.4, 0.9)
    want = normalmap.encode(normalmap.decode(px).normals)
    for density in (1e-6, 1e-3, 1.0, 1e6):
        maps = normalmap.soften(px, np.zeros((5, 7), np.int32), density)
        for channel in "RGB":
            np.testing.assert_allclose(maps[channel], want, atol=2e-6)


@pytest.mark.parametrize("px, island, density, match", [
    (np.zeros((4, 4)), np.zeros((4, 4), int), 1.0, "normal map must be"),
    (np.zeros((4, 4, 5)), np.zeros((4, 4), int), 1.0, "normal map must be"),
    (np.zeros((4, 4, 3), dtype=bool), np.zeros((4, 4), int), 1.0, "dtype"),
    (np.zeros((4, 4, 3)), np.zeros((4, 5), int), 1.0, "island must be"),
    (np.zeros((4, 4, 3)), np.zeros((4, 4), float), 1.0, "integer island ids"),
    (np.zeros((4, 4, 3)), np.zeros((4, 4), int), np.ones((2, 2)), "mm_per_texel"),
])
def test_soften_refuses_malformed_input(px, island, density, match):
    with pytest.raises(ValueError, match=match):
        normalmap.soften(px, island, density)
    with pytest.raises(ValueError, match="convention"):
        normalmap.decode(np.zeros((2, 2, 3)), "METAL")


@pytest.mark.parametrize("sigma", [np.nan, np.inf, -1.0])
def test_gaussian_kernel_refuses_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        normalmap.gaussian_kernel(sigma)


# --- UV rasterisation on degenerate layouts -------------------------------------------------------

uv_coords = st.one_of(st.floats(-0.5, 1.5), st.sampled_from([0.0, 0.5, 1.0, np.nan, np.inf, -np.inf, 1e300, -1e18,
                                                                1e-300]))


@st.composite
def uv_layouts(draw):
    k = draw(st.integers(1, 9))
    uv = np.array(draw(st.lists(st.tuples(uv_coords, uv_coords), min_size=k, max_size=k)), dtype=np.float64)
    m = draw(st.integers(0, 10))
    faces = np.array(draw(st.lists(st.tuples(*[st.integers(0, k - 1)] * 3), min_size=m, max_size=m)),
                     dtype=np.int64).reshape(-1, 3)
    if draw(st.booleans()) and k >= 3:  # a valid triangle too, and its mirror image and a coincident copy
        uv[:3] = [(0.1, 0.1), (0.9, 0.2), (0.3, 0.8)]
        faces = np.concatenate([faces, [[0, 1, 2], [0, 2, 1], [0, 1, 2]]])
    return uv, faces


@SETTINGS
@given(layout=uv_layouts(), width=st.integers(1, 12), height=st.integers(1, 12))
def test_rasterize_degenerate_uvs(layout, width, height):
    uv, faces = layout
    with np.errstate(all="ignore"):
        raster = uvraster.rasterize(uv, faces, (width, height), values=np.arange(len(uv), dtype=np.float64))
        overlap = uvraster.overlap_fraction(uv, faces, (width, height))
        verts = np.column_stack([np.nan_to_num(uv, posinf=1.0, neginf=-1.0), np.zeros(len(uv))])
        density = uvraster.texel_density_mm(verts, uv, faces, faces, (width, height))
        islands, n_islands = uvraster.uv_islands(faces, len(uv))
    assert raster.mask.shape == (height, width)
    assert np.all(np.isfinite(raster.bary)) and np.all(np.isfinite(raster.values))
    covered = raster.mask
    np.testing.assert_allclose(raster.bary[covered].sum(axis=-1), 1.0, atol=1e-5)
    assert np.all(raster.count[covered] >= 1) and np.all(raster.count[~covered] == 0)
    assert 0.0 <= overlap < 1.0
    assert np.all(np.isfinite(density)) and density.min(initial=0.0) >= 0.0
    assert islands.shape == (len(faces),) and (n_islands == 0 or islands.max() == n_islands - 1)


@SETTINGS
@given(image=hnp.arrays(np.float32, st.tuples(st.integers(1, 8), st.integers(1, 8)), elements=st.floats(-10, 10,
                                                                                                          width=32)),
       data=st.data(), iterations=st.one_of(st.none(), st.integers(0, 3)))
def test_dilate_stays_finite_and_keeps_covered_texels(image, data, iterations):
    mask = data.draw(hnp.arrays(bool, image.shape), label="mask")
    out = uvraster.dilate(image, mask, iterations)
    assert out.dtype == image.dtype and np.all(np.isfinite(out))
    assert np.array_equal(out[mask], image[mask])
    if mask.any() and iterations is None:
        assert out.min() >= image[mask].min() - 1e-5 and out.max() <= image[mask].max() + 1e-5


@pytest.mark.parametrize("uv, faces, size, match", [
    (np.zeros((3, 3)), [[0, 1, 2]], (4, 4), "uv must be"),
    (np.zeros((3, 2)), [[0, 1, 3]], (4, 4), "face indices"),
    (np.zeros((3, 2)), [[0.0, 1.0, 2.0]], (4, 4), "integer"),
    (np.zeros((3, 2)), [[0, 1, 2]], (0, 4), "at least 1 x 1"),
    (np.zeros((3, 2)), [[0, 1, 2]], (4,), "size must be"),
    (np.zeros((3, 2)), [[0, 1, 2]], "big", "size must be"),
])
def test_rasterize_refuses_malformed_input(uv, faces, size, match):
    with pytest.raises(ValueError, match=match):
        uvraster.rasterize(uv, faces, size)
