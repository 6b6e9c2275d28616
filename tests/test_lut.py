"""The pre-integrated diffuse D(N.L, r) and its LUT, against independent scipy references.

The references here share no code with skin_shading.core.lut: the ring integral is done over
the full +-pi (no folding, no per-Gaussian cut-off, no cumulative tables), the sphere as a nested
quad over polar angle and azimuth (no closed-form azimuthal mean).  Both split the range at the
kinks of saturate(cos) and at multiples of sigma/r, so quad resolves narrow peaks at large r.
"""

from __future__ import annotations

import itertools
import math
import sys
import warnings
from functools import cache
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


import numpy as np
import pytest
from scipy.integrate import IntegrationWarning, quad

from skin_shading.core.lut import MAX_LUT_SIZE, Lut, LutAxes, generate, pre_integrated
from skin_shading.core.profile import DEON_SKIN, Profile

NDOTL = (-1.0, -0.5, -0.1, 0.0, 0.1, 0.5, 1.0)
RADII = (1.0, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1000.0, 1e5)

# ------------------------------------------------------------------------------- references


def _quad(f, a, b, epsrel=1e-11):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)  # roundoff at 1e-11 on flat tails
        return quad(f, a, b, epsabs=0.0, epsrel=epsrel, limit=200)[0]


def _scale_breaks(r, variance):
    """Angles (0, pi) where the chord 2 r sin(x/2) is k sigma: where the Gaussian lives."""
    sigma = math.sqrt(variance)
    out = set()
    for k in (0.25, 0.5, 1, 1.5, 2, 3, 4, 6, 8, 12, 16, 24):
        s = k * sigma / (2 * r)
        if s < 1:
            out.add(2 * math.asin(s))
    return out


def _ring_gaussian(theta, r, variance, two_d=False):
    """(numerator, denominator) of the ring integral over [-pi, pi] for one Gaussian."""
    norm = 2 * math.pi * variance if two_d else math.sqrt(2 * math.pi * variance)

    def g(x):
        chord = 2 * r * math.sin(abs(x) / 2)
        return math.exp(-chord * chord / (2 * variance)) / norm

    def f(x):
        return max(math.cos(theta + x), 0.0) * g(x)

    breaks = {-math.pi, 0.0, math.pi}
    for b in _scale_breaks(r, variance):
        breaks.update((b, -b))
    for k in (-1.5, -0.5, 0.5, 1.5):  # theta + x = k pi: the kinks of saturate(cos)
        x = k * math.pi - theta
        if -math.pi < x < math.pi:
            breaks.add(x)
    edges = sorted(breaks)
    num = sum(_quad(f, a, b) for a, b in itertools.pairwise(edges))
    den = sum(_quad(g, a, b) for a, b in itertools.pairwise(edges))
    return num, den


@cache
def ring_reference(ndotl, r, two_d=False):
    theta = math.acos(ndotl)
    parts = np.array([_ring_gaussian(theta, r, v, two_d) for v in DEON_SKIN.variances_mm2])
    w = DEON_SKIN.weight_array
    return (parts[:, 0] @ w) / (parts[:, 1] @ w)


def _sphere_gaussian(theta, r, variance):
    """(numerator, denominator) of the 2-D profile over the sphere surface, nested quad.

    The shaded point is the pole; a point Q at polar angle a, azimuth p has normal
    (sin a cos p, sin a sin p, cos a), L = (sin theta, 0, cos theta), the distance is the chord
    2 r sin(a/2) and the area element r^2 sin a da dp.  Symmetry in p about 0: 2 * int_0^pi.
    """
    st, ct = math.sin(theta), math.cos(theta)

    def G(a):
        chord = 2 * r * math.sin(a / 2)
        return math.exp(-chord * chord / (2 * variance)) / (2 * math.pi * variance) * r * r * math.sin(a)

    def azimuth(a):
        A, B = math.cos(a) * ct, math.sin(a) * st

        def lit(p):
            return max(A + B * math.cos(p), 0.0)

        edges = [0.0, math.pi]
        if B > 0 and -1 < -A / B < 1:  # the terminator crosses this circle of latitude
            edges.insert(1, math.acos(-A / B))
        return 2 * sum(_quad(lit, lo, hi, 1e-12) for lo, hi in itertools.pairwise(edges))

    breaks = {0.0, math.pi} | _scale_breaks(r, variance)
    k1 = abs(math.pi / 2 - theta)
    breaks.update((k1, math.pi - k1))
    edges = sorted(b for b in breaks if 0 <= b <= math.pi)
    num = sum(
        _quad(lambda a: G(a) * azimuth(a), lo, hi, 1e-10) for lo, hi in itertools.pairwise(edges) if hi > lo
    )
    den = 2 * math.pi * sum(_quad(G, lo, hi) for lo, hi in itertools.pairwise(edges) if hi > lo)
    return num, den


@cache
def sphere_reference(ndotl, r):
    theta = math.acos(ndotl)
    parts = np.array([_sphere_gaussian(theta, r, v) for v in DEON_SKIN.variances_mm2])
    w = DEON_SKIN.weight_array
    return (parts[:, 0] @ w) / (parts[:, 1] @ w)


def naive_midpoints_float32(ndotl, r, samples=32):
    """A LUT-free runtime variant: uniform midpoints over +-pi, float32, / discrete weight sum."""
    f32 = np.float32
    k = np.arange(samples, dtype=f32)
    x = f32(-np.pi) + (k + f32(0.5)) * f32(2 * np.pi / samples)
    theta = np.arccos(f32(ndotl))
    chord = np.abs(f32(2 * r) * np.sin(f32(0.5) * x))
    v = DEON_SKIN.variance_array.astype(f32)
    g = np.exp(-(chord * chord)[:, None] / (f32(2) * v)) / np.sqrt(f32(2 * np.pi) * v)
    w = g @ DEON_SKIN.weight_array.astype(f32)  # (S, 3)
    lit = np.maximum(np.cos(theta + x), f32(0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (lit @ w) / w.sum(axis=0)


# ------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def ring_lut():
    return generate()


@pytest.fixture(scope="module")
def ring_grid(ring_lut):
    nl, rr = np.meshgrid(ring_lut.axes.ndotl_at(), ring_lut.axes.radius_at())
    return pre_integrated(nl, rr, model="ring")


# ----------------------------------------------------------------------- the published figures

# technique.md: D, red channel, N.L = 0: ring with 1-D Gaussians / ring with 2-D Gaussians / sphere.
PUBLISHED = {
    1: (0.2064, 0.0778, 0.1492),
    2: (0.1547, 0.0470, 0.1281),
    5: (0.0708, 0.0196, 0.0679),
    10: (0.0356, 0.0098, 0.0353),
    50: (0.0071, 0.0020, 0.0071),
}


@pytest.mark.parametrize("r", sorted(PUBLISHED))
def test_published_table(r):
    ring, ring_2d, sphere = PUBLISHED[r]
    assert round(float(pre_integrated(0.0, r, model="ring")[0]), 4) == ring
    assert round(float(pre_integrated(0.0, r, model="sphere")[0]), 4) == sphere
    # The references reproduce the table too (the 2-D-Gaussian ring exists only here: it is the
    # normalisation the notes warn against, so the notes' column is checked independently).
    assert round(float(ring_reference(0.0, float(r))[0]), 4) == ring
    assert round(float(ring_reference(0.0, float(r), two_d=True)[0]), 4) == ring_2d
    assert round(float(sphere_reference(0.0, float(r))[0]), 4) == sphere


# ------------------------------------------------------------------ against the quad references


def test_ring_matches_quad_reference():
    got = pre_integrated(np.array(NDOTL)[:, None], np.array(RADII)[None, :], model="ring")
    ref = np.array([[ring_reference(nl, r) for r in RADII] for nl in NDOTL])
    err = np.abs(got - ref).max()
    assert err <= 1e-9, err  # split Gauss-Legendre order 32 is converged (measured ~1e-15)


def test_sphere_matches_nested_quad_reference():
    got = pre_integrated(np.array(NDOTL)[:, None], np.array(RADII)[None, :], model="sphere")
    ref = np.array([[sphere_reference(nl, r) for r in RADII] for nl in NDOTL])
    err = np.abs(got - ref).max()
    # Measured 1.6e-8 (order 32; the azimuthal mean is not smooth at the terminator, so Gauss-Legendre
    # converges algebraically there); the brief's bound is 1e-4.
    assert err <= 1e-6, err


def test_generate_ring_matches_pre_integrated_at_every_texel(ring_lut, ring_grid):
    assert ring_lut.data.shape == (256, 256, 3) and ring_lut.data.dtype == np.float32
    err = np.abs(ring_lut.data.astype(np.float64) - ring_grid).max()
    assert err <= 1e-5, err  # measured 3.0e-8 (float32 rounding; 7e-11 before it)


def test_generate_ring_matches_quad_at_sample_texels(ring_lut):
    axes = ring_lut.axes
    rng = np.random.default_rng(7)
    rows = [1, 2, 5, 17, 64, 128, 200, 255]  # r = 255 mm ... 1 mm
    for i in rows:
        for j in rng.choice(axes.width, 3, replace=False):
            ref = ring_reference(float(axes.ndotl_at()[j]), float(axes.radius_at()[i]))
            np.testing.assert_allclose(ring_lut.data[i, j], ref, rtol=0, atol=1e-5)


# Profiles other than the default: six Gaussians from 1e-4 to 1e2 mm^2, a single Gaussian, and two
# very narrow ones (sigma 1 um and 10 um) whose rows at r >= 150 mm defeat any uniform grid.
SIX = Profile(tuple(10.0 ** np.linspace(-4, 2, 6)), tuple((1.0, 0.5 + 0.1 * i, 1.0 / (i + 1)) for i in range(6)))
ONE = Profile((0.3,), ((1.0, 1.0, 1.0),))
NARROW = Profile((1e-6, 1e-4), ((1.0, 0.2, 0.5), (0.1, 1.0, 0.5)))

GENERATE_CASES = [
    # model, width, height, profile, min radius (mm)
    ("sphere", 256, 256, DEON_SKIN, 1.0),
    ("ring", 97, 40, SIX, 1.0),
    ("sphere", 97, 40, SIX, 1.0),
    ("ring", 64, 33, ONE, 0.5),
    ("sphere", 33, 64, ONE, 0.5),
    ("ring", 50, 21, NARROW, 150.0),
    ("sphere", 50, 21, NARROW, 150.0),
    ("ring", 40, 24, DEON_SKIN, 1e-3),
    ("sphere", 24, 40, DEON_SKIN, 1e-3),
]


def generate_errors(lut):
    """Max |generate - pre_integrated| over every texel and channel, and the row-0 and NaN checks."""
    axes = lut.axes
    nl, rr = np.meshgrid(axes.ndotl_at(), axes.radius_at())
    ref = pre_integrated(nl, rr, lut.profile, lut.model)
    data = lut.data.astype(np.float64)
    return float(np.abs(data - ref).max())


def check_generated(lut, tol=1e-5):
    """Everything a generated LUT must satisfy; raises AssertionError naming what failed."""
    data = lut.data
    assert data.dtype == np.float32 and data.shape == (lut.axes.height, lut.axes.width, 3)
    assert np.all(np.isfinite(data)), "NaN or Inf in the LUT"
    assert data.min() >= 0.0 and data.max() <= 1.0
    flat = np.maximum(lut.axes.ndotl_at(), 0.0).astype(np.float32)
    assert np.array_equal(data[0], np.repeat(flat[:, None], 3, axis=1)), "row 0 is not saturate(N.L) exactly"
    assert np.diff(data.astype(np.float64), axis=1).min() >= -1e-6, "not non-decreasing in N.L"
    err = generate_errors(lut)
    assert err <= tol, f"max error {err:.2e} against pre_integrated"
    return err


@pytest.mark.parametrize("model, width, height, profile, min_radius", GENERATE_CASES)
def test_generate_matches_pre_integrated_at_every_texel(model, width, height, profile, min_radius):
    """generate (both models, square and not, four profiles, r_min from 1 um to 150 mm) against the
    converged direct quadrature at every texel: measured <= 3.0e-8 everywhere (float32 rounding)."""
    lut = generate(width, height, profile, model=model, min_radius_mm=min_radius)
    check_generated(lut)


def test_generate_accuracy_check_can_fail(monkeypatch):
    """The checks above catch a broken fast path: each mutation of ``generate``'s shared-grid route
    (an off-by-one in the grid, in the mirrored columns, in the kernel's kink) must fail them."""
    from skin_shading.core import lut as lut_mod

    good_edges = lut_mod._grid_edges
    good_ring = lut_mod._ring_kernel_weights
    mutations = {
        # The grid stops one panel short of pi: the tail of the wide Gaussians is lost.
        "grid misses its last panel": ("_grid_edges", lambda narrowest, panels: good_edges(narrowest, panels)[:-1]),
        # The grid's first panel starts at its second edge: the narrow Gaussians' peak is lost.
        "grid misses its first panel": ("_grid_edges", lambda narrowest, panels: good_edges(narrowest, panels)[1:]),
        # Kernel weights of the neighbouring column (theta one column off).
        "kernel one column off": (
            "_ring_kernel_weights",
            lambda theta, edges, n: good_ring(np.roll(theta, 1), edges, n),
        ),
        # The kernel integrated at theta + 1 mrad: both kinks misplaced.
        "kink misplaced": (
            "_ring_kernel_weights",
            lambda theta, edges, n: good_ring(np.clip(theta + 1e-3, 0, np.pi), edges, n),
        ),
    }
    # lut_mod.generate, not this file's import: another test may have re-imported the package, and the
    # patches must reach the module that generate runs in.
    assert check_generated(lut_mod.generate(64, 33, model="ring")) <= 1e-5  # unbroken: passes
    for name, (attr, broken) in mutations.items():
        with monkeypatch.context() as patch:
            patch.setattr(lut_mod, attr, broken)
            with pytest.raises(AssertionError):
                check_generated(lut_mod.generate(64, 33, model="ring"))
                pytest.fail(f"mutation not caught: {name}")


def test_generate_panels_sets_the_resolution():
    """``panels`` (kept for compatibility) now sets the shared grid's resolution: coarser with
    fewer, converged at the default; every value >= 1 works and stays finite."""
    nl, rr = np.meshgrid(LutAxes(48, 24).ndotl_at(), LutAxes(48, 24).radius_at())
    ref = pre_integrated(nl, rr)
    errors = {p: float(np.abs(generate(48, 24, panels=p).data - ref).max()) for p in (1, 2, 4, 16, 32, 64)}
    assert errors[4] > errors[16] > 1e-9 and errors[32] <= 1e-7 and errors[64] <= 1e-7, errors
    assert all(math.isfinite(e) and e < 0.2 for e in errors.values()), errors


def test_generate_sphere_matches_references():
    lut = generate(64, 16, model="sphere")
    nl, rr = np.meshgrid(lut.axes.ndotl_at(), lut.axes.radius_at())
    np.testing.assert_allclose(lut.data, pre_integrated(nl, rr, model="sphere"), rtol=0, atol=1e-6)
    for i, j in [(1, 0), (1, 31), (3, 40), (8, 20), (15, 32), (15, 63)]:
        ref = sphere_reference(float(lut.axes.ndotl_at()[j]), float(lut.axes.radius_at()[i]))
        np.testing.assert_allclose(lut.data[i, j], ref, rtol=0, atol=1e-5)


# 256^2 rows: the lowest non-zero curvature (row 1, r = 255 mm, where the narrowest Gaussian is 3e-4 rad
# wide), two more large radii, the middle, and the highest curvatures (row 255, r = 1 mm); columns:
# N.L = -1 and +1 (the table's ends), the texels either side of the terminator, and +-0.5.
EXTREME_ROWS = (1, 2, 3, 128, 254, 255)
EXTREME_COLUMNS = (0, 1, 64, 127, 128, 191, 254, 255)


@pytest.mark.parametrize("model", ["ring", "sphere"])
def test_generate_256_at_the_extremes_matches_the_scipy_references(model, ring_lut):
    """The fast path against the converged reference that shares no code with it (adaptive scipy quad
    over +-pi for the ring, nested quad for the sphere) at the extreme rows and columns of the 256^2
    table, both models: within 1e-5 (measured ~3e-8, float32 rounding)."""
    lut = ring_lut if model == "ring" else generate(model="sphere")
    reference = ring_reference if model == "ring" else sphere_reference
    ndotl, radius = lut.axes.ndotl_at(), lut.axes.radius_at()
    worst = 0.0
    for i in EXTREME_ROWS:
        for j in EXTREME_COLUMNS:
            ref = reference(float(ndotl[j]), float(radius[i]))
            worst = max(worst, float(np.abs(lut.data[i, j] - ref).max()))
    assert worst <= 1e-5, worst
    assert ndotl[0] == -1.0 and ndotl[-1] == 1.0 and radius[-1] == 1.0 and radius[1] == 255.0


@pytest.mark.parametrize("model", ["ring", "sphere"])
def test_bench_baseline_is_the_same_integral(model):
    """``bench lut``'s fair baseline (GPU Pro 2's uniform midpoints, evaluation.bench_lut.baseline_rows)
    converges to the reference, so the benchmark compares two routes to one integral: its sample
    search finds a count within 1e-5 on the rows it searches, the full table at that count is within
    1e-5 too, and a quarter of the count is clearly worse."""
    from evaluation.bench_lut import baseline_rows, find_baseline_samples

    axes = LutAxes(32, 24)
    nl, rr = np.meshgrid(axes.ndotl_at(), axes.radius_at())
    ref = pre_integrated(nl, rr, model=model, order=32 if model == "ring" else 64)
    rows = np.array([0, 1, 2, 8, 16, 23])
    samples, trail = find_baseline_samples(axes, DEON_SKIN, model, rows, ref[rows], 1e-5)
    assert samples is not None and dict(trail)[samples] <= 1e-5 and trail[0][0] == 1000
    assert np.abs(baseline_rows(axes, samples, DEON_SKIN, model, rows) - ref[rows]).max() <= 1e-5
    full = baseline_rows(axes, samples, DEON_SKIN, model)
    assert full.shape == (24, 32, 3) and np.abs(full - ref).max() <= 1e-5
    assert np.array_equal(full[0], np.repeat(np.maximum(axes.ndotl_at(), 0.0)[:, None], 3, axis=1))
    assert np.abs(baseline_rows(axes, samples // 4, DEON_SKIN, model) - ref).max() > 1e-5


# ------------------------------------------------------------------------- flat and tiny radii


def test_flat_is_saturate_exactly():
    nl = np.linspace(-1, 1, 101)
    for model in ("ring", "sphere"):
        d = pre_integrated(nl, np.inf, model=model)
        assert np.array_equal(d, np.repeat(np.maximum(nl, 0.0)[:, None], 3, axis=1))
        d = pre_integrated(nl, 1e8, model=model)
        assert np.abs(d - np.maximum(nl, 0.0)[:, None]).max() <= 1e-6


def test_generate_row_zero_is_saturate_exactly(ring_lut):
    expected = np.maximum(ring_lut.axes.ndotl_at(), 0.0).astype(np.float32)
    for c in range(3):
        assert np.array_equal(ring_lut.data[0, :, c], expected)


def test_small_radius_limits_derived():
    """As r -> 0 every chord -> 0, so R(chord) is the same everywhere and D is the plain mean of
    saturate(N_Q.L) over the ring (1/(2 pi) * int_-pi^pi max(cos x, 0) dx = 2/(2 pi) = 1/pi) or over
    the sphere ((1/4 pi) * int max(cos a, 0) dOmega = (1/4 pi) * 2 pi * int_0^{pi/2} cos a sin a da
    = (1/4 pi) * pi = 1/4), whatever the light direction.  Checked numerically here."""
    assert _quad(lambda x: max(math.cos(x), 0.0), -math.pi, math.pi) / (2 * math.pi) == pytest.approx(
        1 / math.pi
    )
    assert 2 * math.pi * _quad(lambda a: max(math.cos(a), 0.0) * math.sin(a), 0, math.pi) / (4 * math.pi) == (
        pytest.approx(0.25)
    )


@pytest.mark.parametrize("model, limit", [("ring", 1 / math.pi), ("sphere", 0.25)])
def test_tiny_and_zero_radius_are_at_the_limit(model, limit):
    nl = np.array(NDOTL)
    for r in (0.0, 1e-9):
        d = pre_integrated(nl, r, model=model)
        assert np.all(np.isfinite(d))
        np.testing.assert_allclose(d, limit, rtol=0, atol=1e-8)


def test_range_and_monotone_in_ndotl():
    nl = np.linspace(-1, 1, 2001)
    for model in ("ring", "sphere"):
        for r in (0.5, 1.0, 2.0, 7.0, 40.0, 300.0, 1e4):
            d = pre_integrated(nl, r, model=model)
            assert d.min() >= 0.0 and d.max() <= 1.0
            steps = np.diff(d, axis=0)
            assert steps.min() >= -1e-12, (model, r, steps.min())


def test_lut_range_and_monotone(ring_lut):
    d = ring_lut.data
    assert d.min() >= 0.0 and d.max() <= 1.0
    assert np.diff(d, axis=1).min() >= -1e-6  # non-decreasing in N.L along every row


def test_float32_inputs_match_float64():
    nl32 = np.linspace(-1, 1, 37, dtype=np.float32)
    r32 = np.array([0.7, 1.0, 3.3, 50.0, 2e4], dtype=np.float32)
    for model in ("ring", "sphere"):
        a = pre_integrated(nl32[:, None], r32[None, :], model=model)
        b = pre_integrated(nl32.astype(np.float64)[:, None], r32.astype(np.float64)[None, :], model=model)
        assert a.dtype == np.float64
        assert np.array_equal(a, b)


def test_ndotl_outside_range_is_clamped():
    for model in ("ring", "sphere"):
        np.testing.assert_array_equal(
            pre_integrated([-3.0, 2.5], 4.0, model=model), pre_integrated([-1.0, 1.0], 4.0, model=model)
        )


@pytest.mark.parametrize("bad", [float("nan"), -1.0, -1e-12, [1.0, float("nan")]])
def test_bad_radius_raises(bad):
    with pytest.raises(ValueError):
        pre_integrated(0.3, bad)


def test_bad_model_raises():
    with pytest.raises(ValueError):
        pre_integrated(0.3, 1.0, model="cylinder")
    with pytest.raises(ValueError):
        generate(8, 8, model="cylinder")


def test_broadcasting_shapes():
    assert pre_integrated(0.2, 3.0).shape == (3,)
    assert pre_integrated(np.linspace(-1, 1, 5), 3.0).shape == (5, 3)
    assert pre_integrated(0.2, np.array([1.0, 2.0])).shape == (2, 3)
    out = pre_integrated(np.linspace(-1, 1, 4)[:, None], np.array([1.0, 2.0, np.inf])[None, :])
    assert out.shape == (4, 3, 3)
    # Each entry is the scalar evaluation.
    assert np.allclose(out[2, 1], pre_integrated(np.linspace(-1, 1, 4)[2], 2.0), rtol=0, atol=1e-15)


def test_red_scatters_farthest():
    for r in (1.0, 2.0, 3.0, 5.0, 10.0):
        red, green, blue = pre_integrated(0.0, r)
        assert red > green > blue, r
        red, green, blue = pre_integrated(0.0, r, model="sphere")
        assert red > green > blue, r


def test_ring_and_sphere_models_differ_at_small_radius_only():
    nl = np.linspace(-1, 1, 401)
    small = np.abs(pre_integrated(nl, 1.0, model="ring") - pre_integrated(nl, 1.0, model="sphere"))
    assert 0.03 <= small.max() <= 0.1, small.max()  # measured 0.058 (red)
    large = np.abs(pre_integrated(nl, 100.0, model="ring") - pre_integrated(nl, 100.0, model="sphere"))
    assert large.max() < 1e-3, large.max()


def test_other_profiles_are_honoured():
    one = Profile(variances_mm2=(0.5,), weights=((1.0, 1.0, 1.0),))
    d = pre_integrated(0.0, 2.0, profile=one)
    assert d[0] == pytest.approx(d[1], abs=1e-15) == pytest.approx(d[2], abs=1e-15)
    assert not np.allclose(d, pre_integrated(0.0, 2.0))


# ----------------------------------------------------------------------------------- the trap


def test_naive_float32_midpoints_give_nan_at_large_radii_where_we_do_not():
    """32 uniform midpoints over +-pi in float32: at r >= 150 mm no sample lands near x = 0, every
    blue weight underflows and D = 0/0.  pre_integrated and generate stay finite and correct."""
    big = (150.0, 300.0, 1000.0, 1e5)
    for r in big:
        assert np.isnan(naive_midpoints_float32(0.3, r)).any(), r
    for r in (1.0, 10.0, 50.0):
        assert np.all(np.isfinite(naive_midpoints_float32(0.3, r)))
    nl = np.array(NDOTL)
    for r in big:
        d = pre_integrated(nl, r)
        assert np.all(np.isfinite(d))
        ref = np.array([ring_reference(float(x), r) for x in nl])
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-9)
    # A LUT whose every finite row is at r >= 150 mm.
    lut = generate(64, 8, min_radius_mm=150.0)
    radius = lut.axes.radius_at()
    assert radius[1:].min() == pytest.approx(150.0)
    assert np.all(np.isfinite(lut.data))
    for i in (1, 4, 7):
        for j in (0, 20, 31, 32, 45, 63):
            ref = ring_reference(float(lut.axes.ndotl_at()[j]), float(radius[i]))
            np.testing.assert_allclose(lut.data[i, j], ref, rtol=0, atol=1e-5)


# -------------------------------------------------------------------------------- LUT axes


def test_texcoords_hit_texel_centres():
    for w, h, rmin in ((256, 256, 1.0), (64, 32, 2.5), (2, 2, 1.0)):
        axes = LutAxes(w, h, rmin)
        u, v = axes.texcoords(np.array([-1.0, 1.0]), np.array([0.0, 1.0 / rmin]))
        assert u[0] == pytest.approx(0.5 / w, abs=1e-15) and u[1] == pytest.approx((w - 0.5) / w, abs=1e-15)
        assert v[0] == pytest.approx(0.5 / h, abs=1e-15) and v[1] == pytest.approx((h - 0.5) / h, abs=1e-15)
        # And every column / row centre in between.
        u, _ = axes.texcoords(axes.ndotl_at(), 0.0)
        np.testing.assert_allclose(u, (np.arange(w) + 0.5) / w, rtol=0, atol=1e-15)
        _, v = axes.texcoords(0.0, axes.curvature_at())
        np.testing.assert_allclose(v, (np.arange(h) + 0.5) / h, rtol=0, atol=1e-15)


def test_axes_values():
    axes = LutAxes(5, 3, 2.0)
    np.testing.assert_array_equal(axes.ndotl_at(), [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_array_equal(axes.curvature_at(), [0.0, 0.25, 0.5])
    np.testing.assert_array_equal(axes.radius_at(), [np.inf, 4.0, 2.0])
    t, s = axes.grid_coords([-2.0, 0.0], [-1.0, 10.0])  # clamped
    np.testing.assert_array_equal(t, [0.0, 0.5])
    np.testing.assert_array_equal(s, [0.0, 1.0])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"width": 1, "height": 8},
        {"width": 8, "height": 1},
        {"width": 0, "height": 0},
        {"width": MAX_LUT_SIZE + 1, "height": 8},
        {"width": 8, "height": MAX_LUT_SIZE + 1},
        {"width": 8, "height": 8, "min_radius_mm": 0.0},
        {"width": 8, "height": 8, "min_radius_mm": -1.0},
        {"width": 8, "height": 8, "min_radius_mm": float("nan")},
        {"width": 8, "height": 8, "min_radius_mm": float("inf")},
        {"width": 8.0, "height": 8},
    ],
)
def test_axes_reject_bad_values(kwargs):
    with pytest.raises(ValueError):
        LutAxes(**kwargs)


def test_axes_accept_limits():
    LutAxes(2, 2)
    LutAxes(MAX_LUT_SIZE, 2)


def test_axes_take_numpy_integers_and_refuse_bools():
    axes = LutAxes(np.int64(64), np.int32(32))
    assert (axes.width, axes.height) == (64, 32) and type(axes.width) is int
    with pytest.raises(ValueError, match="whole number"):
        LutAxes(True, 8)
    with pytest.raises(ValueError, match="whole number"):
        LutAxes(8, 8.0)


def test_sample_at_grid_points_returns_stored_values(ring_lut):
    lut = generate(64, 32, min_radius_mm=2.0)
    nl, curv = np.meshgrid(lut.axes.ndotl_at(), lut.axes.curvature_at())
    got = lut.sample(nl, curv)
    # t * (W - 1) is not always an exact integer in floating point (one ulp off at some columns),
    # so "exactly" holds to rounding: measured <= 4e-16.
    np.testing.assert_allclose(got, lut.data, rtol=0, atol=1e-12)
    # The corners are exact.
    assert np.array_equal(lut.sample(-1.0, 0.0), lut.data[0, 0].astype(np.float64))
    assert np.array_equal(lut.sample(1.0, 0.5), lut.data[-1, -1].astype(np.float64))
    # Clamp to edge: curvature beyond 1/min_radius and N.L beyond +-1.
    assert np.array_equal(lut.sample(5.0, 99.0), lut.data[-1, -1].astype(np.float64))


def test_sample_of_small_lut_interpolation_error():
    """Bilinear sampling of a 64x64 LUT against the direct evaluation at random points.

    The worst case is the kink of saturate(N.L) on the nearly flat rows: linear interpolation of
    max(x, 0) across a cell of width h = 2/63 in N.L errs by up to h/4 = 0.0079.  Measured 0.0071
    (0.0052 away from the flattest rows)."""
    lut = generate(64, 64)
    rng = np.random.default_rng(3)
    nl = rng.uniform(-1, 1, 3000)
    curv = rng.uniform(0, 1, 3000)
    with np.errstate(divide="ignore"):
        radius = 1.0 / curv
    err = np.abs(lut.sample(nl, curv) - pre_integrated(nl, radius))
    assert err.max() <= 0.01, err.max()
    assert err.max() >= 1e-4  # the sampler really interpolates (not a lookup of the exact value)
    assert np.median(err) <= 1e-3


def test_lut_sidecar(ring_lut):
    side = ring_lut.sidecar()
    assert side["model"] == "ring"
    assert (
        side["axes"]["width"] == 256
        and side["axes"]["height"] == 256
        and side["axes"]["min_radius_mm"] == 1.0
    )
    assert Profile.from_dict(side["profile"]) == DEON_SKIN
    assert isinstance(ring_lut, Lut)


def _scipy_diffused_penumbra(u0, w, profile, c):
    """int smoothstep(-w/2, w/2, u0 + x) R1(x) dx for channel c, by scipy (written out again)."""
    from scipy import integrate

    def f(x):
        t = np.clip((u0 + x) / w + 0.5, 0, 1)
        g = sum(profile.weight_array[i, c] * np.exp(-x * x / (2 * v)) / np.sqrt(2 * np.pi * v)
                for i, v in enumerate(profile.variance_array))
        return t * t * (3 - 2 * t) * g

    return integrate.quad(f, -60, 60, points=[-u0 - w / 2, -u0 + w / 2, 0.0], limit=400)[0]


def test_shadow_scatter_matches_quadrature():
    """Penner's penumbra scattering, renormalised to the penumbra's ends, against an independent scipy
    quadrature of the same integral."""
    from skin_shading.core import lut

    profile = lut.DEON_SKIN
    for s, w in [(0.03, 1.0), (0.5, 2.0), (0.2, 10.0), (0.9, 50.0), (0.1, 4.0)]:
        got = lut.shadow_scatter(s, w)
        t0 = 0.5 - np.sin(np.arcsin(1 - 2 * s) / 3)  # inverse smoothstep, written out again
        assert 3 * t0**2 - 2 * t0**3 == pytest.approx(s, abs=1e-12)
        for c in range(3):
            lo = _scipy_diffused_penumbra(-w / 2, w, profile, c)
            hi = _scipy_diffused_penumbra(w / 2, w, profile, c)
            ref = (_scipy_diffused_penumbra((t0 - 0.5) * w, w, profile, c) - lo) / (hi - lo)
            assert got[c] == pytest.approx(ref, abs=1e-5)


@pytest.mark.parametrize("width", [1e-4, 0.05, 1.0, 2.0, 20.0, 100.0, 1e4])
def test_shadow_scatter_keeps_lit_skin_lit_and_the_umbra_dark(width):
    """S(1, w) = 1 and S(0, w) = 0 exactly at every width (before: 0.78 and 0.16 in red at 1 mm), and
    S is non-decreasing in s and stays in [0, 1]."""
    from skin_shading.core import lut

    s = np.linspace(0.0, 1.0, 201)
    got = lut.shadow_scatter(s, width)
    assert np.all(got[-1] == 1.0) and np.all(got[0] == 0.0)
    assert np.all(np.isfinite(got)) and got.min() >= 0.0 and got.max() <= 1.0
    assert np.all(np.diff(got, axis=0) >= -1e-12)


def test_shadow_scatter_reddens_the_dark_half_where_the_penumbra_is_as_wide_as_the_profile():
    """At w ~ sigma the dark half of the penumbra brightens, red most; wide penumbras tend to s;
    penumbras far narrower than every Gaussian tend to the colourless ramp p^-1(s)."""
    from skin_shading.core import lut

    s = 0.1
    near = lut.shadow_scatter(s, 2.0)
    assert near[0] > near[1] > near[2] > s
    assert near[0] - s > 0.02
    assert np.all(np.abs(lut.shadow_scatter(s, 1e4) - s) < 1e-3)
    t0 = 0.5 - np.sin(np.arcsin(1 - 2 * s) / 3)
    assert np.all(np.abs(lut.shadow_scatter(s, 1e-4) - t0) < 1e-3)


@pytest.mark.parametrize("axes_args", [{}, {"width": 9, "height": 7, "min_width_mm": 0.5, "max_width_mm": 20.0}])
def test_shadow_lut_rows_sit_at_logarithmic_widths(axes_args):
    """Row i of the penumbra LUT is shadow_scatter(s, w_i) at w_i = min (max / min)^(i / (H - 1)) (the
    widths written out here, not read from ``width_at``), column j at s = j / (W - 1), to float32's
    rounding; and ``row_coord`` (what the Skin Light Mix group's row lookup follows) puts w_i at row i.
    Linear widths (min + (max - min) i / (H - 1)) are off by up to 0.03 in the middle rows."""
    from skin_shading.core import lut

    axes = lut.ShadowLutAxes(**axes_args)
    table = lut.generate_shadow_lut(axes)
    assert table.shape == (axes.height, axes.width, 3) and table.dtype == np.float32
    lo, hi, rows = axes.min_width_mm, axes.max_width_mm, axes.height
    s = np.arange(axes.width) / (axes.width - 1)
    for i in sorted({0, 1, rows // 3, rows // 2, rows - 2, rows - 1}):
        w = lo * (hi / lo) ** (i / (rows - 1))
        want = lut.shadow_scatter(s, w)
        assert np.abs(table[i] - want).max() <= 6e-8, (i, w)  # float32 holds values in [0, 1] to 2^-24
        assert axes.row_coord(w) == pytest.approx(i / (rows - 1), abs=1e-12)
    linear = lo + (hi - lo) * (rows // 2) / (rows - 1)
    assert np.abs(table[rows // 2] - lut.shadow_scatter(s, linear)).max() > 1e-3  # the rows tell the two apart


def test_shadow_lut_table():
    from skin_shading.core import lut

    table = lut.generate_shadow_lut()
    assert np.all(np.isfinite(table)) and table.min() >= 0 and table.max() <= 1
    # The table's ends are exact; red scatters farthest: in the dark half of a narrow penumbra it is lit most.
    assert np.all(table[:, 0] == 0.0) and np.all(table[:, -1] == 1.0)
    assert table[0, 6, 0] > table[0, 6, 1] > table[0, 6, 2]
    # Non-decreasing in the shadow value; wide penumbras scatter less (S -> s).
    assert np.all(np.diff(table, axis=1) >= -1e-6)
    assert abs(table[-1, 10, 0] - 10 / 63) < abs(table[0, 10, 0] - 10 / 63)
    for bad in (-1.0, 0.0, np.nan, np.inf):
        with pytest.raises(ValueError):
            lut.shadow_scatter(0.5, bad)
