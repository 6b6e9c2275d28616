"""Accuracy metrics and sweeps (evaluation.accuracy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation import accuracy as ac

# Sharma, Wu & Dalal (2005), Table 1: L1 a1 b1  L2 a2 b2  dE00, all 34 pairs.
SHARMA = """
50.0000 2.6772 -79.7751 50.0000 0.0000 -82.7485 2.0425
50.0000 3.1571 -77.2803 50.0000 0.0000 -82.7485 2.8615
50.0000 2.8361 -74.0200 50.0000 0.0000 -82.7485 3.4412
50.0000 -1.3802 -84.2814 50.0000 0.0000 -82.7485 1.0000
50.0000 -1.1848 -84.8006 50.0000 0.0000 -82.7485 1.0000
50.0000 -0.9009 -85.5211 50.0000 0.0000 -82.7485 1.0000
50.0000 0.0000 0.0000 50.0000 -1.0000 2.0000 2.3669
50.0000 -1.0000 2.0000 50.0000 0.0000 0.0000 2.3669
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0009 7.1792
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0010 7.1792
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0011 7.2195
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0012 7.2195
50.0000 -0.0010 2.4900 50.0000 0.0009 -2.4900 4.8045
50.0000 -0.0010 2.4900 50.0000 0.0010 -2.4900 4.8045
50.0000 -0.0010 2.4900 50.0000 0.0011 -2.4900 4.7461
50.0000 2.5000 0.0000 50.0000 0.0000 -2.5000 4.3065
50.0000 2.5000 0.0000 73.0000 25.0000 -18.0000 27.1492
50.0000 2.5000 0.0000 61.0000 -5.0000 29.0000 22.8977
50.0000 2.5000 0.0000 56.0000 -27.0000 -3.0000 31.9030
50.0000 2.5000 0.0000 58.0000 24.0000 15.0000 19.4535
50.0000 2.5000 0.0000 50.0000 3.1736 0.5854 1.0000
50.0000 2.5000 0.0000 50.0000 3.2972 0.0000 1.0000
50.0000 2.5000 0.0000 50.0000 1.8634 0.5757 1.0000
50.0000 2.5000 0.0000 50.0000 3.2592 0.3350 1.0000
60.2574 -34.0099 36.2677 60.4626 -34.1751 39.4387 1.2644
63.0109 -31.0961 -5.8663 62.8187 -29.7946 -4.0864 1.2630
61.2901 3.7196 -5.3901 61.4292 2.2480 -4.9620 1.8731
35.0831 -44.1164 3.7933 35.0232 -40.0716 1.5901 1.8645
22.7233 20.0904 -46.6940 23.0331 14.9730 -42.5619 2.0373
36.4612 47.8580 18.3852 36.2715 50.5065 21.2231 1.4146
90.8027 -2.0831 1.4410 91.1528 -1.6435 0.0447 1.4441
90.9257 -0.5406 -0.9208 88.6381 -0.8985 -0.7239 1.5381
6.7747 -0.2908 -2.4247 5.8714 -0.0985 -2.2286 0.6377
2.0776 0.0795 -1.1350 0.9033 -0.0636 -0.5514 0.9082
"""


def _sharma():
    rows = np.array([[float(x) for x in line.split()] for line in SHARMA.strip().splitlines()])
    assert rows.shape == (34, 7)
    return rows[:, :3], rows[:, 3:6], rows[:, 6]


def test_ciede2000_reproduces_sharma_table():
    lab1, lab2, want = _sharma()
    np.testing.assert_allclose(ac.ciede2000_lab(lab1, lab2), want, atol=1e-4)
    np.testing.assert_allclose(ac.ciede2000_lab(lab2, lab1), want, atol=1e-4)  # symmetric
    assert np.all(ac.ciede2000_lab(lab1, lab1) == 0)


def test_lab_of_white_black_and_grey():
    lab = ac.linear_rgb_to_lab(np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.18, 0.18, 0.18]]))
    np.testing.assert_allclose(lab[0], [100.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(lab[1], [0.0, 0.0, 0.0], atol=1e-9)
    assert lab[2, 0] == pytest.approx(49.496, abs=1e-3)  # 18 % grey is L* 49.5
    np.testing.assert_allclose(lab[2, 1:], 0.0, atol=1e-9)
    # A brighter reference white darkens everything.
    assert ac.linear_rgb_to_lab([1.0, 1.0, 1.0], white_y=2.0)[0] < 100.0
    assert ac.ciede2000([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]) == 0.0


def test_rmse_and_max_abs():
    a = np.zeros((4, 3))
    b = np.zeros((4, 3))
    b[0, 0] = 0.3
    assert ac.max_abs(a, b) == pytest.approx(0.3)
    assert ac.rmse(a, b) == pytest.approx(0.3 / math.sqrt(12))


def test_sphere_looks_shapes_and_lambert():
    looks = ac.sphere_looks(5.0, n_samples=65)
    assert set(looks) == set(ac.LOOKS)
    mu = ac.sweep_ndotl(65)
    for name, value in looks.items():
        assert value.shape == (65, 3), name
        assert np.isfinite(value).all(), name
    np.testing.assert_array_equal(looks["lambert"], np.repeat(np.maximum(mu, 0)[:, None], 3, 1))
    # wrap lighting without specular: (N.L + 0.5) / 1.5 at the lit pole = 1, red tint near the terminator
    np.testing.assert_allclose(looks["wrap"][0], 1.0)
    assert (looks["wrap"][:, 0] >= looks["wrap"][:, 1]).all()


def test_radius_sweep():
    rows = ac.radius_sweep((1, 2, 5, 50), n_samples=129)
    assert len(rows) == 4 * len(ac.LOOKS)
    for row in rows:
        for key in ("rmse", "max_abs", "max_8bit", "de00_mean", "de00_max"):
            assert math.isfinite(row[key]) and row[key] >= 0, row
        if row["look"] == "ground_truth":
            assert row["rmse"] == 0 and row["max_abs"] == 0 and row["de00_max"] == 0
    by = {(r["radius_mm"], r["look"]): r for r in rows}
    # Measured (513 samples; this test uses 129): RMSE at r = 1 / 2 mm: lambert 0.077 / 0.053,
    # wrap 0.184 / 0.181, ring LUT 0.026 / 0.017, sphere LUT 3e-6 / 6e-6 (the sphere LUT is the same
    # integral as the ground truth; what is left is bilinear interpolation and float32).
    for r in (1.0, 2.0):
        lam, wrap = by[(r, "lambert")]["rmse"], by[(r, "wrap")]["rmse"]
        sph, ring = by[(r, "pre_integrated_sphere")]["rmse"], by[(r, "pre_integrated_ring")]["rmse"]
        assert sph < 0.01 * lam
        assert ring < 0.5 * lam
        assert sph < 0.5 * wrap and ring < 0.5 * wrap  # the goal: at most half of wrap's error
        assert by[(r, "pre_integrated_sphere")]["de00_max"] < 0.1
    # Large radii: every look but wrap tends to Lambert, which tends to the truth.
    assert by[(50.0, "lambert")]["rmse"] < 1e-3
    assert by[(50.0, "wrap")]["rmse"] > 0.1


def test_lut_settings_sweep_reduced():
    rows = ac.lut_settings_sweep(resolutions=(32, 128), panels=(4, 16), n_points=3000, repeats=1)
    assert len(rows) == 4
    by = {(r["resolution"], r["panels"]): r for r in rows}
    for row in rows:
        assert all(math.isfinite(row[k]) for k in ("ms", "max_error", "rms_error", "texel_error"))
    assert by[(128, 16)]["max_error"] < by[(32, 16)]["max_error"]  # interpolation error falls with size
    assert by[(128, 16)]["texel_error"] < by[(128, 4)]["texel_error"]  # quadrature error with panels


def test_normal_blur_sweep_reduced():
    rows = ac.normal_blur_sweep(factors=(0.0, 1.0), size=64, light_elevations_deg=(30.0,), repeats=1)
    total = {r["factor"]: r for r in rows if r["elevation_deg"] is None}
    assert set(total) == {0.0, 1.0}
    assert total[1.0]["rmse"] < 0.6 * total[0.0]["rmse"]  # softened normals beat the detailed normal
    assert all(math.isfinite(r["ms"]) for r in rows)


def test_curvature_smoothing_sweep_reduced():
    rows = ac.curvature_smoothing_sweep(iterations=(0, 8, 256), n_major=96, n_minor=48, repeats=1)
    by = {r["iterations"]: r for r in rows}
    assert by[8]["rms_error"] < 0.25 * by[0]["rms_error"]  # smoothing removes the noise ...
    assert by[256]["clean_rms_error"] > by[8]["clean_rms_error"]  # ... and, overdone, the shape
    assert all(math.isfinite(r["shading_8bit"]) for r in rows)
