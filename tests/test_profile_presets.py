"""Profile presets and fitted profiles: Jensen 2001 dipole skins, Burley profiles, NNLS, ``scaled``.

Every target shape is recomputed here from the papers' formulas, typed in independently of
profile.py, and every integral is done with scipy.integrate.quad (the core uses its own
Gauss-Legendre nodes and no scipy).  The quantity compared is the energy per ring
f(r) = 2 pi r R(r) of the normalised profile, the density of the distance at which light leaves.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.optimize import nnls as scipy_nnls

from skin_shading.core import profile as prof
from skin_shading.core.profile import (
    DEON_SKIN,
    PRESET_INFO,
    PRESETS,
    BurleyTarget,
    Profile,
    burley_d,
    burley_fit,
    burley_profile,
    dipole_reflectance,
    dipole_total_reflectance,
    fit_error,
    nnls,
    scaled,
)

# Jensen, Marschner, Levoy & Hanrahan 2001, table of measured coefficients (1/mm), eta = 1.3.
SKIN = {
    "JENSEN_SKIN1": ((0.74, 0.88, 1.01), (0.032, 0.17, 0.48)),
    "JENSEN_SKIN2": ((1.09, 1.59, 1.79), (0.013, 0.070, 0.145)),
}
ETA = 1.3
ENERGY = 0.999  # the fit range [0, r_max] encloses this fraction of the target's energy


# --- reference shapes, independent of profile.py ---------------------------------------------


def ref_dipole(r, ssp, sa, eta=ETA):
    """Jensen 2001 eq. 5 (dipole diffuse reflectance, 1/mm^2) for one channel."""
    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    a = (1 + fdr) / (1 - fdr)
    st = ssp + sa
    alpha = ssp / st
    s_tr = math.sqrt(3 * sa * st)
    zr = 1 / st
    zv = zr * (1 + 4 / 3 * a)
    dr = math.sqrt(r * r + zr * zr)
    dv = math.sqrt(r * r + zv * zv)
    real = zr * (s_tr * dr + 1) * math.exp(-s_tr * dr) / dr**3
    virtual = zv * (s_tr * dv + 1) * math.exp(-s_tr * dv) / dv**3
    return alpha / (4 * math.pi) * (real + virtual)


def ref_total_reflectance(ssp, sa, eta=ETA):
    """Jensen 2001's closed form of the total diffuse reflectance of the dipole."""
    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    a = (1 + fdr) / (1 - fdr)
    alpha = ssp / (ssp + sa)
    s = math.sqrt(3 * (1 - alpha))
    return alpha / 2 * (1 + math.exp(-4 / 3 * a * s)) * math.exp(-s)


def dipole_ring(ssp, sa):
    total = ref_total_reflectance(ssp, sa)
    return lambda r: 2 * math.pi * r * ref_dipole(r, ssp, sa) / total


def burley_ring(d):
    """Christensen & Burley: R(r) = (e^{-r/d} + e^{-r/3d}) / (8 pi d r), so 2 pi r R(r) is this."""
    return lambda r: (math.exp(-r / d) + math.exp(-r / (3 * d))) / (4 * d)


def profile_ring(profile, c):
    """2 pi r R(r) of one channel, from Profile.radial (not the core's ring_energy)."""
    return lambda r: 2 * math.pi * r * float(profile.radial(r)[c])


def integrate(f, a, b, points=()):
    pts = sorted(p for p in points if a < p < b)
    return quad(f, a, b, points=pts or None, limit=500, epsabs=0, epsrel=1e-10)[0]


def energy_radius(f, scale, energy=ENERGY):
    """r with integral_0^r f = energy (f normalised), by quad and brentq."""
    def excess(x):
        return integrate(f, 0, x, (scale,)) - energy

    return brentq(excess, 1e-9 * scale, 1e4 * scale, xtol=1e-12, rtol=1e-12)


def rel_l2(profile, c, target, r_max):
    fit = profile_ring(profile, c)
    sig = list(np.sqrt(profile.variance_array))
    num = integrate(lambda r: (fit(r) - target(r)) ** 2, 0, r_max, sig)
    den = integrate(lambda r: target(r) ** 2, 0, r_max, sig)
    return math.sqrt(num / den)


def max_abs(profile, c, target, r_max, n=20001):
    r = np.linspace(0, r_max, n)
    fit = 2 * np.pi * r * profile.radial(r)[:, c]
    ref = np.array([target(x) for x in r])
    return float(np.max(np.abs(fit - ref))), float(np.max(ref))


def check_weights(profile):
    w = profile.weight_array
    assert 1 <= w.shape[0] <= 6
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-12)
    assert np.all(np.isfinite(profile.variance_array)) and np.all(profile.variance_array > 0)


# --- the dipole itself ---------------------------------------------------------------------


def test_fdr_at_eta_1_3_is_the_hand_computed_value():
    # -1.440/1.69 + 0.710/1.3 + 0.668 + 0.0636*1.3 = -0.852071 + 0.546154 + 0.668 + 0.08268
    assert float(prof.fdr_egan(1.3)) == pytest.approx(0.444763, abs=1e-6)


@pytest.mark.parametrize("key", sorted(SKIN))
def test_dipole_reflectance_is_jensens_formula(key):
    ssp, sa = SKIN[key]
    r = np.array([0.0, 0.01, 0.3, 1.0, 4.0, 15.0])
    got = dipole_reflectance(r, ssp, sa, ETA)
    assert got.shape == (6, 3)
    want = np.array([[ref_dipole(x, ssp[c], sa[c]) for c in range(3)] for x in r])
    np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("key", sorted(SKIN))
def test_dipole_total_reflectance_is_the_plane_integral(key):
    # The plane integral (quad) must equal Jensen's closed form: checks both z_r and z_v terms and Fdr.
    ssp, sa = SKIN[key]
    got = dipole_total_reflectance(ssp, sa, ETA)
    for c in range(3):
        def ring(r, c=c):
            return 2 * math.pi * r * float(dipole_reflectance(r, ssp[c], sa[c], ETA)[0])

        plane = integrate(ring, 0, np.inf)
        assert plane == pytest.approx(ref_total_reflectance(ssp[c], sa[c]), rel=1e-8)
        assert got[c] == pytest.approx(plane, rel=1e-8)


@pytest.mark.parametrize("key", sorted(SKIN))
def test_dipole_target_cdf_radius_and_mean(key):
    ssp, sa = SKIN[key]
    target = prof.jensen_target(key)
    r_max = target.r_max_mm(ENERGY)
    for c in range(3):
        f = dipole_ring(ssp[c], sa[c])
        scale = 1 / (ssp[c] + sa[c])
        assert r_max[c] == pytest.approx(energy_radius(f, scale), rel=1e-7)
        mean = integrate(lambda r: r * f(r), 0, np.inf)
        assert target.mean_distance_mm()[c] == pytest.approx(mean, rel=1e-6)
        x = np.zeros(3)
        x[c] = 2.0
        assert target.cdf(x)[c] == pytest.approx(integrate(f, 0, 2.0), rel=1e-9)


def test_dipole_rejects_bad_coefficients():
    bad = [
        ((0.0, 1, 1), (0.1, 0.1, 0.1), 1.3),
        ((1, 1, 1), (-0.1, 0.1, 0.1), 1.3),
        ((1, 1, 1), (0.1,) * 3, float("nan")),
    ]
    for ssp, sa, eta in bad:
        with pytest.raises(ValueError):
            dipole_reflectance([1.0], ssp, sa, eta)
    with pytest.raises(ValueError):
        dipole_reflectance([-1.0], (1, 1, 1), (0.1,) * 3)


# --- NNLS ------------------------------------------------------------------------------------


def test_nnls_matches_scipy_on_random_problems():
    rng = np.random.default_rng(7)
    for _ in range(300):
        m, n = int(rng.integers(2, 40)), int(rng.integers(1, 9))
        a = rng.normal(size=(m, n))
        b = rng.normal(size=m)
        x, res = nnls(a, b)
        xs, rs = scipy_nnls(a, b)
        assert np.all(x >= 0)
        assert res == pytest.approx(rs, rel=1e-9, abs=1e-12)
        if m >= n:  # full column rank (almost surely): the solution is unique
            np.testing.assert_allclose(x, xs, atol=1e-8)
        # KKT: the gradient A^T (b - A x) is <= 0 where x = 0 and = 0 where x > 0
        g = a.T @ (b - a @ x)
        assert np.all(g[x == 0] <= 1e-9) and np.all(np.abs(g[x > 0]) <= 1e-8)


def test_nnls_all_negative_correlations_give_zero():
    a = np.eye(3)
    x, res = nnls(a, np.array([-1.0, -2.0, -3.0]))
    assert np.all(x == 0) and res == pytest.approx(math.sqrt(14))


# --- scaled ----------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [1e-3, 0.37, 1.0, 2.5, 1e3])
def test_scaled_profile_is_exactly_widened(k):
    d = np.linspace(0, 12, 97)
    wide = scaled(DEON_SKIN, k)
    np.testing.assert_allclose(wide.radial(k * d) * k * k, DEON_SKIN.radial(d), rtol=1e-12, atol=0)
    np.testing.assert_allclose(wide.mean_distance_mm(), k * DEON_SKIN.mean_distance_mm(), rtol=1e-12)
    assert wide.weights == DEON_SKIN.weights


@pytest.mark.parametrize("k", [0.0, -1.0, float("nan"), float("inf"), -float("inf"), "two", None])
def test_scaled_rejects_bad_factors(k):
    with pytest.raises(ValueError):
        scaled(DEON_SKIN, k)


# --- presets ---------------------------------------------------------------------------------


def test_preset_registry():
    assert set(PRESETS) == {"DEON", "JENSEN_SKIN1", "JENSEN_SKIN2"} == set(PRESET_INFO)
    assert PRESETS["DEON"] is DEON_SKIN
    for key, p in PRESETS.items():
        assert isinstance(p, Profile)
        check_weights(p)
        info = PRESET_INFO[key]
        assert info["label"] and info["description"]
    assert "d'Eon" in PRESET_INFO["DEON"]["description"] and "2007" in PRESET_INFO["DEON"]["description"]
    for key in SKIN:
        assert "Jensen" in PRESET_INFO[key]["description"] and "2001" in PRESET_INFO[key]["description"]


@pytest.mark.parametrize("key", sorted(SKIN))
@pytest.mark.parametrize("c", [0, 1, 2])
def test_jensen_preset_fits_the_dipole(key, c):
    """The stored preset against the dipole, all recomputed here with quad.

    Bounds: the fit reaches rel. L2 0.47-0.94 % (6 log-spaced variances; letting all 6 variances
    free reaches 0.3-0.6 %), so 1.5 % fails a fit 60 % worse than the worst channel; max abs
    error over 2 % of the peak, or a mean distance off by 0.1 % (the fit matches it), fail too.
    Fitting R(r) instead of r R(r) (dropping the ring weighting) gives 2.3 % on Skin2's red and
    fails here; on Skin1 (1.2 %) only ``test_stored_jensen_profiles_are_the_fit`` catches it.
    """
    ssp, sa = SKIN[key]
    f = dipole_ring(ssp[c], sa[c])
    r_max = energy_radius(f, 1 / (ssp[c] + sa[c]))
    p = PRESETS[key]
    err = rel_l2(p, c, f, r_max)
    assert err < 0.015
    worst, peak = max_abs(p, c, f, r_max)
    assert worst / peak < 0.02
    mean = integrate(lambda r: r * f(r), 0, np.inf)
    assert p.mean_distance_mm()[c] == pytest.approx(mean, rel=1e-3)
    # the stored figures are these (to their rounding and the difference of the quadratures)
    fig = PRESET_INFO[key]["fit_error"]
    assert fig["rel_l2"][c] == pytest.approx(err, rel=0.01)
    assert fig["r_max_mm"][c] == pytest.approx(r_max, rel=1e-3)
    assert fig["max_abs_per_mm"][c] == pytest.approx(worst, rel=0.01)
    assert fig["target_mean_distance_mm"][c] == pytest.approx(mean, rel=1e-3)
    assert fig["mean_distance_mm"][c] == pytest.approx(p.mean_distance_mm()[c], rel=1e-3)


@pytest.mark.parametrize("key", sorted(SKIN))
def test_stored_figures_are_what_fit_error_computes(key):
    err = fit_error(PRESETS[key], prof.preset_target(key))
    fig = PRESET_INFO[key]["fit_error"]
    names = ("r_max_mm", "rel_l2", "max_abs_per_mm", "max_cdf", "mean_distance_mm", "target_mean_distance_mm")
    for name in names:
        np.testing.assert_allclose(getattr(err, name), fig[name], rtol=6e-3, err_msg=name)
    rows = [row for row in prof.preset_table() if row["preset"] == key]
    assert [row["channel"] for row in rows] == ["R", "G", "B"]
    np.testing.assert_allclose([row["rel_l2"] for row in rows], err.rel_l2, rtol=1e-12)


@pytest.mark.parametrize("key", sorted(SKIN))
def test_stored_jensen_profiles_are_the_fit(key):
    refit = prof.fit_jensen(key)
    stored = PRESETS[key]
    check_weights(refit)
    np.testing.assert_allclose(refit.variance_array, stored.variance_array, rtol=1e-5)
    np.testing.assert_allclose(refit.weight_array, stored.weight_array, atol=1e-5)


def test_fit_weights_agree_with_scipy_nnls():
    # The core's NNLS fit on the stored variances gives the weights scipy's NNLS gives on the
    # same quadrature system (sum and mean rows included).
    key = "JENSEN_SKIN1"
    target = prof.preset_target(key)
    p = prof.fit_gaussians(target, PRESETS[key].variances_mm2, name="x")
    x, q = prof._NODES, prof._NODE_WEIGHTS
    r_max = target.r_max_mm()
    v = PRESETS[key].variance_array
    for c in range(3):
        r = x * r_max[c]
        sq = np.sqrt(q * r_max[c])
        a = (r[:, None] / v) * np.exp(-(r[:, None] ** 2) / (2 * v)) * sq[:, None]
        full = np.zeros((r.size, 3))
        full[:, c] = r
        b = target.ring(full)[:, c] * sq
        nb = np.linalg.norm(b)
        m = target.mean_distance_mm()[c]
        a2 = np.vstack([a, 30 * nb * np.ones(v.size), 10 * nb * np.sqrt(np.pi * v / 2) / m])
        b2 = np.concatenate([b, [30 * nb, 10 * nb]])
        w, _ = scipy_nnls(a2, b2)
        np.testing.assert_allclose(p.weight_array[:, c], w / w.sum(), atol=1e-9)


# --- Burley ----------------------------------------------------------------------------------


def test_burley_d_follows_blender():
    # s(A) = 1.9 - A + 3.5 (A - 0.8)^2: s(0.8) = 1.1, s(1) = 1.04 (EEVEE evaluates A = 1).
    s = prof.burley_scaling([0.8, 1.0, 0.0])
    np.testing.assert_allclose(s, [1.1, 1.04, 1.9 + 3.5 * 0.64], rtol=1e-15)
    radius = np.array([1.0, 0.2, 0.1])
    np.testing.assert_allclose(burley_d(radius), radius / (4 * np.pi * 1.1), rtol=1e-15)
    np.testing.assert_allclose(burley_d(radius, 1.0), radius / (4 * np.pi * 1.04), rtol=1e-15)
    np.testing.assert_allclose(burley_d(radius, 0.8, convention="mfp"), radius / 1.1, rtol=1e-15)
    np.testing.assert_allclose(burley_d(2.0), np.full(3, 2.0 / (4 * np.pi * 1.1)), rtol=1e-15)


def test_burley_shape_mean_distance_is_2_5_d():
    for d in (0.01, 1.0, 7.0):
        f = burley_ring(d)
        assert integrate(f, 0, np.inf) == pytest.approx(1.0, rel=1e-10)  # normalised
        assert integrate(lambda r: r * f(r), 0, np.inf) == pytest.approx(2.5 * d, rel=1e-10)
    assert np.all(BurleyTarget((0.01, 1.0, 7.0)).mean_distance_mm() == 2.5 * np.array([0.01, 1.0, 7.0]))


# (radius, bound on rel. L2, bound on max CDF error).  The bounds come from the fit: 6
# Gaussians cannot follow f(0) = 1/(2d) (every Gaussian's ring energy is 0 at r = 0), which
# costs 8.7 % for equal radii (6 free variances: 7 %); spreading the radii over a decade spreads
# the 6 Gaussians thinner (10-16 %).  Each bound is about 15 % above the fit's worst channel.
BURLEY_CASES = [
    ((1.0, 1.0, 1.0), 0.10, 0.022),
    ((1.0, 0.2, 0.1), 0.185, 0.04),
    ((1.12, 0.26, 0.17), 0.175, 0.037),
    ((3.67, 1.37, 0.68), 0.17, 0.037),
]


@pytest.mark.parametrize("radius, l2_bound, cdf_bound", BURLEY_CASES)
def test_burley_fit_against_the_exact_shape(radius, l2_bound, cdf_bound):
    fit = burley_fit(radius)
    p = fit.profile
    check_weights(p)
    d = np.array(radius) / (4 * np.pi * 1.1)
    np.testing.assert_allclose(fit.d_mm, d, rtol=1e-15)
    err = fit.error()
    for c in range(3):
        f = burley_ring(d[c])
        r_max = energy_radius(f, d[c])
        assert err.r_max_mm[c] == pytest.approx(r_max, rel=1e-7)
        e = rel_l2(p, c, f, r_max)
        assert e < l2_bound
        assert err.rel_l2[c] == pytest.approx(e, rel=0.01)
        assert fit.rel_l2[c] == pytest.approx(e, rel=0.03)  # the fit's own, coarser estimate
        # the enclosed energy: Gaussian CDFs against 1 - e^{-u}/4 - 3 e^{-u/3}/4, u = r/d
        r = np.linspace(0, r_max, 5001)
        cdf_fit = (1 - np.exp(-(r[:, None] ** 2) / (2 * p.variance_array))) @ p.weight_array[:, c]
        u = r / d[c]
        cdf_ref = 1 - 0.25 * np.exp(-u) - 0.75 * np.exp(-u / 3)
        assert np.max(np.abs(cdf_fit - cdf_ref)) < cdf_bound
        # mean distance: 2.5 d (matched by the fit)
        assert p.mean_distance_mm()[c] == pytest.approx(2.5 * d[c], rel=2e-3)


@pytest.mark.parametrize("radius", [(1.0, 0.5, 0.3), (0.4, 2.0, 0.9), (1.0, 1.0, 0.1), (5.0, 0.08, 0.6)])
def test_burley_basis_table_is_near_the_full_search(radius):
    # The interactive fit reads its variances from a table; the slow search over the end points
    # (fit_log_spaced) must not do more than 6 % better.
    fit = burley_fit(radius)
    slow = prof.fit_log_spaced(fit.target)
    fast_err = np.linalg.norm(fit.error().rel_l2)
    slow_err = np.linalg.norm(fit_error(slow, fit.target).rel_l2)
    assert fast_err <= 1.06 * slow_err


def test_burley_scales_exactly_with_the_radius():
    base = burley_profile((1.0, 0.2, 0.1))
    for k in (1e-3, 0.5, 3.0, 1e3):
        big = burley_profile((k, 0.2 * k, 0.1 * k))
        np.testing.assert_allclose(big.variance_array, base.variance_array * k * k, rtol=1e-12)
        np.testing.assert_allclose(big.weight_array, base.weight_array, atol=1e-12)


def test_burley_is_monotonic_in_radius():
    radii = np.geomspace(0.05, 20, 40)
    red = [burley_profile((r, 0.3, 0.2)).mean_distance_mm()[0] for r in radii]
    assert np.all(np.diff(red) > 0)
    np.testing.assert_allclose(red, 2.5 * radii / (4 * np.pi * 1.1), rtol=3e-3)
    # the energy enclosed within 0.5 mm falls as the radius grows (here from 0.99 to 0.1)
    enclosed = []
    for r in np.geomspace(0.5, 20, 40):
        p = burley_profile((r, 0.3, 0.2))
        enclosed.append(float((1 - np.exp(-0.25 / (2 * p.variance_array))) @ p.weight_array[:, 0]))
    assert np.all(np.diff(enclosed) < 0)
    assert enclosed[0] > 0.98 and enclosed[-1] < 0.15


@pytest.mark.parametrize(
    "radius, mean_rtol",
    # 7 decades between the channels leave 6 Gaussians far apart: the mean is matched less tightly
    [(1e-4, 2e-3), (1e3, 2e-3), ((1e-4, 1e-4, 2e-4), 2e-3), ((1e3, 1.0, 1e-4), 0.02)],
)
def test_burley_tiny_and_huge_radii_give_valid_profiles(radius, mean_rtol):
    fit = burley_fit(radius)
    p = fit.profile
    check_weights(p)
    d = burley_d(radius)
    np.testing.assert_allclose(p.mean_distance_mm(), 2.5 * d, rtol=mean_rtol)
    assert np.all(np.isfinite(p.radial(np.array([0.0, float(d.min()), float(d.max())]))))
    assert np.all(np.isfinite(fit.error().rel_l2))


@pytest.mark.parametrize(
    "radius, albedo, convention",
    [
        (0.0, 0.8, "blender"),
        ((1.0, 0.0, 1.0), 0.8, "blender"),
        ((1.0, -0.2, 1.0), 0.8, "blender"),
        ((1.0, float("nan"), 1.0), 0.8, "blender"),
        ((1.0, float("inf"), 1.0), 0.8, "blender"),
        ((1.0, 0.5), 0.8, "blender"),
        ((1.0, 0.5, 0.2, 0.1), 0.8, "blender"),
        (((1.0, 0.5, 0.2),), 0.8, "blender"),
        ("red", 0.8, "blender"),
        (None, 0.8, "blender"),
        (1.0, -0.1, "blender"),
        (1.0, 1.5, "blender"),
        (1.0, (0.8, float("nan"), 0.8), "blender"),
        (1.0, (0.8, 0.8), "blender"),
        (1.0, 0.8, "cycles"),
    ],
)
def test_burley_bad_input_raises(radius, albedo, convention):
    with pytest.raises(ValueError):
        burley_profile(radius, albedo, convention=convention)
