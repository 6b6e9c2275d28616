"""Sum-of-Gaussians profiles: validation, normalisation, and the radial profile's integral."""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


import numpy as np
import pytest
from scipy.integrate import quad

from skin_shading.core.profile import DEON_SKIN, Profile

# d'Eon & Luebke, GPU Gems 3 ch. 14 (technique.md's table), typed in independently of profile.py.
TABLE_VARIANCES = (0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41)
TABLE_WEIGHTS = (
    (0.233, 0.455, 0.649),
    (0.100, 0.336, 0.344),
    (0.118, 0.198, 0.000),
    (0.113, 0.007, 0.007),
    (0.358, 0.004, 0.000),
    (0.078, 0.000, 0.000),
)


def test_deon_skin_is_the_published_table():
    assert DEON_SKIN.variances_mm2 == TABLE_VARIANCES
    np.testing.assert_allclose(DEON_SKIN.weight_array, np.array(TABLE_WEIGHTS), rtol=0, atol=1e-12)
    # The known copy error (w_R6 = 0.233) would make red sum to 1.155: the raw table sums to 1.
    np.testing.assert_allclose(np.array(TABLE_WEIGHTS).sum(axis=0), 1.0, atol=1e-12)


def test_deon_skin_weights_sum_to_one_per_channel():
    np.testing.assert_allclose(DEON_SKIN.weight_array.sum(axis=0), [1.0, 1.0, 1.0], rtol=0, atol=1e-15)
    assert DEON_SKIN.weight_array.shape == (6, 3)
    np.testing.assert_allclose(DEON_SKIN.sigma_mm, np.sqrt(TABLE_VARIANCES))


def test_per_axis_sigma_matches_the_notes():
    # technique.md: sqrt(sum_i w_i v_i) = 1.18 / 0.26 / 0.16 mm for R / G / B.
    np.testing.assert_allclose(DEON_SKIN.per_axis_sigma_mm(), [1.18, 0.26, 0.16], atol=0.005)


def test_non_normalised_weights_are_normalised():
    p = Profile(variances_mm2=(1.0, 2.0), weights=((2.0, 1.0, 0.5), (6.0, 1.0, 0.0)))
    np.testing.assert_allclose(p.weight_array, [[0.25, 0.5, 1.0], [0.75, 0.5, 0.0]], atol=1e-15)
    np.testing.assert_allclose(p.weight_array.sum(axis=0), 1.0, atol=1e-15)


def test_scaling_all_weights_changes_nothing():
    scaled = Profile(DEON_SKIN.variances_mm2, tuple(tuple(7.5 * w for w in row) for row in TABLE_WEIGHTS))
    np.testing.assert_allclose(scaled.weight_array, DEON_SKIN.weight_array, atol=1e-15)


@pytest.mark.parametrize(
    "variances, weights",
    [
        ((0.0,), ((1, 1, 1),)),  # zero variance
        ((-1.0,), ((1, 1, 1),)),  # negative variance
        ((float("nan"),), ((1, 1, 1),)),  # NaN variance
        ((float("inf"),), ((1, 1, 1),)),  # infinite variance
        ((1.0, 2.0), ((1, 1, 1), (-0.1, 1, 1))),  # negative weight
        ((1.0,), ((1, float("nan"), 1),)),  # NaN weight
        ((1.0,), ((1, float("inf"), 1),)),  # infinite weight
        ((1.0, 2.0), ((1, 0, 1), (1, 0, 1))),  # green sums to 0
        ((), ()),  # no Gaussians
        ((1.0, 2.0), ((1, 1, 1),)),  # one weight row too few
        ((1.0,), ((1, 1),)),  # two channels
        ((1.0,), ((1, 1, 1, 1),)),  # four channels
        (((1.0, 2.0),), ((1, 1, 1),)),  # 2-D variances
    ],
)
def test_invalid_profiles_raise_value_error(variances, weights):
    with pytest.raises(ValueError):
        Profile(variances_mm2=variances, weights=weights)


def test_from_dict_round_trip_and_bad_dict():
    again = Profile.from_dict(DEON_SKIN.to_dict())
    assert again == DEON_SKIN
    with pytest.raises(ValueError):
        Profile.from_dict({"variances_mm2": [1.0]})
    with pytest.raises(ValueError):
        Profile.from_dict({"variances_mm2": [1.0], "weights_rgb": [[1, 1, -1]]})


def test_radial_is_the_2d_gaussian_sum():
    d = np.array([0.0, 0.05, 0.3, 1.0, 4.0])
    expected = np.zeros((d.size, 3))
    for v, w in zip(TABLE_VARIANCES, TABLE_WEIGHTS):
        expected += np.exp(-(d[:, None] ** 2) / (2 * v)) / (2 * math.pi * v) * np.array(w)
    np.testing.assert_allclose(DEON_SKIN.radial(d), expected, rtol=1e-13, atol=0)
    assert DEON_SKIN.radial(0.5).shape == (3,)
    assert DEON_SKIN.radial(np.zeros((2, 4))).shape == (2, 4, 3)


@pytest.mark.parametrize("channel", [0, 1, 2])
def test_radial_integrates_to_one_over_the_plane(channel):
    """int_0^inf R(d) 2 pi d dd = 1, with breakpoints at every Gaussian's scale."""
    f = lambda d: DEON_SKIN.radial(d)[channel] * 2 * math.pi * d
    sigmas = sorted(DEON_SKIN.sigma_mm)
    edges = [0.0] + sorted({k * s for s in sigmas for k in (1, 3, 6)}) + [12 * sigmas[-1]]
    total = sum(quad(f, a, b, epsabs=0, epsrel=1e-12)[0] for a, b in itertools.pairwise(edges))
    total += quad(f, edges[-1], math.inf)[0]
    assert total == pytest.approx(1.0, abs=1e-10)


def test_radial_integrates_to_one_on_a_cartesian_grid():
    """The same, as a plain 2-D sum over x, y (no polar shortcut)."""
    # h = sigma_min / 4: the trapezoid error on a Gaussian is ~exp(-2 pi^2 sigma^2 / h^2), negligible;
    # +-22 mm is 8 sigma of the widest Gaussian.
    h = 0.02
    x = np.arange(-22.0, 22.0 + h / 2, h)
    rows = [DEON_SKIN.radial(np.hypot(xi, x)).sum(axis=0) for xi in x]
    total = np.sum(rows, axis=0) * h * h
    np.testing.assert_allclose(total, 1.0, atol=1e-6)


def test_mean_distance_is_the_first_moment_of_the_radial_profile():
    """Checked by quadrature of d * R(d) * 2 pi d, independent of the closed form."""
    from scipy import integrate

    means = DEON_SKIN.mean_distance_mm()
    for channel in range(3):
        value, _ = integrate.quad(lambda d: d * DEON_SKIN.radial(d)[channel] * 2 * np.pi * d, 0, 60, limit=400,
                                  points=(0.1, 0.5, 1, 3, 10))
        assert means[channel] == pytest.approx(value, rel=1e-8)
    assert np.allclose(means, (1.12, 0.26, 0.17), atol=0.01)  # red scatters farthest
    assert means[0] > means[1] > means[2] > 0
