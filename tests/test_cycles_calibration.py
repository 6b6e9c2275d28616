"""Cycles' Random Walk (Skin) calibration (evaluation.cycles_calibration; docs/cycles.md).

The numpy model of Cycles' walk is checked against Chandrasekhar's exact plane albedo and against
the kernel's albedo fit and bounce cap; the Blender scene against analytic Lambert; and the
recommended set-up against the shipped one on the r = 100 mm sphere, where diffusion changes
almost nothing.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from evaluation import cycles_calibration as cc

REPO = Path(__file__).resolve().parents[1]


# --- the numpy model (no bpy) ----------------------------------------------------------------

def test_walker_matches_chandrasekhar_without_the_cap():
    """The half-space walker reproduces 1 - H(mu) sqrt(1 - w); a wrong phase function, free-flight
    distribution or exit test would not."""
    for row in cc.walker_check(walks=40000):
        assert abs(row["walk"] - row["exact"]) < 4 * row["stderr"] + 1e-3, row
        assert row["capped"] <= row["walk"] + 1e-12


def test_h_function_identities():
    """H of isotropic scattering: the zeroth moment is (2/w)(1 - sqrt(1 - w)), and w -> 0 gives H = 1."""
    x, wt = np.polynomial.legendre.leggauss(200)
    x, wt = 0.5 * (x + 1), 0.5 * wt
    for w in (0.5, 0.9, 0.99):
        moment = float(np.sum(wt * cc.h_function(x, w)))
        assert moment == pytest.approx(2 / w * (1 - math.sqrt(1 - w)), rel=2e-3)
    assert np.allclose(cc.h_function([0.1, 0.9], 1e-9), 1.0)


def test_albedo_fit_saturates_and_the_cap_costs_the_white_walk_eight_percent():
    """Cycles' single-scattering albedo reaches its clamp below base colour 0.92; a white walk then
    returns ~0.92 (the 256-flight cap), ~0.99 without it.  Below 0.9 the fit inverts to within 1.5 %."""
    assert cc.chiang_albedo(0.92) == pytest.approx(cc.ALPHA_MAX)
    assert cc.chiang_albedo(0.8) == pytest.approx(0.99175, abs=1e-4)
    white = cc.spherical_albedo(cc.SHIPPED, walks=20000)
    assert 0.90 < white < 0.93
    assert cc.spherical_albedo(cc.SHIPPED, walks=5000, max_bounces=20000) > 0.98
    for base in (0.3, 0.5, 0.8, 0.9):
        assert cc.spherical_albedo(cc.SHIPPED, walks=20000, base_color=base) == pytest.approx(base, rel=0.015)
    assert cc.base_color_for(0.8) == pytest.approx(0.794, abs=0.006)


def test_skin_radius_remap_collapses_near_white():
    """Skin's mean free path / radius: 0.072 at base 0.8 (IOR 1.4), the bisection floor 0.027 at 0.9,
    0.0017 at 1 (where the cap then keeps the light within ~0.03 radii)."""
    assert cc.mean_free_path_factor(cc.SHIPPED, 0.8) == pytest.approx(0.0716, abs=5e-4)
    assert cc.mean_free_path_factor(cc.SHIPPED, 0.9) == pytest.approx(0.0271, abs=5e-4)
    assert cc.mean_free_path_factor(cc.SHIPPED, 1.0) == pytest.approx(math.sqrt(3e-6), rel=1e-3)
    walk = replace(cc.SHIPPED, method="RANDOM_WALK")
    assert cc.mean_free_path_factor(walk) == pytest.approx(0.25 / math.pi)


def test_walk_mean_exit_distance_is_the_radius_mapping():
    """The walk's mean exit distance per unit Radius falls with the base colour (Skin's own albedo
    remap): ~0.36 at 0.5, ~0.17 at 0.8, ~0.005 at 1 (the white walk hardly leaves its entry point)."""
    exits = [cc.mean_exit_distance(cc.SHIPPED, base_color=b, walks=40000) for b in (0.5, 0.8, 1.0)]
    assert exits[0] == pytest.approx(0.36, abs=0.02)
    assert exits[1] == pytest.approx(0.175, abs=0.01)
    assert exits[2] < 0.01
    assert cc.recommended(mapped=True).radius_factor == pytest.approx(12.3, abs=0.6)


def test_the_shipped_radius_knots_make_the_walks_mean_exit_distance_the_radius():
    """node_groups/skin_material.py's radius mapping (``cycles_radius_factor``, the function its node chain
    computes) times the walk's mean exit distance per unit Radius, simulated here afresh (other seeds, off
    the knots, across the steps of Skin's quantised remap), is 1: Radius x factor means the profile's mean
    distance.  A table without the remap's steps (smooth d / R above 0.7: 1.7 x off at 0.895), one for
    Random Walk or no mapping at all fails it.  Tolerance: 4 x the Monte Carlo error of 20000 walks (1.0-1.2 %
    relative, measured over 10 seeds at base 0.3 / 0.8 / 0.9), plus, below 0.7, where the knots smooth the
    remap's steps, half a step: the 12-step bisection leaves a' within 1/4096 of the root, so d / R within
    (1/4096) / (2 (1 - a')) of the unquantised value."""
    import runpy

    definition = runpy.run_path(str(REPO / "node_groups" / "skin_material.py"))
    factor_of = definition["cycles_radius_factor"]
    assert definition["CYCLES_MAX_BASE_COLOR"] == cc.MAX_BASE_COLOR
    for index, base in enumerate((0.1, 0.3, 0.55, 0.68, 0.76, 0.805, 0.83, 0.87, 0.895, 0.9)):
        exit_mm = cc.mean_exit_distance(cc.SHIPPED, base_color=base, walks=20000, seed=101 + index)
        tolerance = 4 * 0.012
        if base < cc.STAIRCASE_FROM:
            tolerance += (1.0 / 4096.0) / (2.0 * (1.0 - cc.skin_alpha_root(base)))
        assert factor_of(base) * exit_mm == pytest.approx(1.0, abs=tolerance), (base, factor_of(base), 1 / exit_mm)
    # Held at the clamp above it, and finite at 0 (no light leaves a black walk: any factor renders black).
    assert factor_of(1.0) == factor_of(0.9) and math.isfinite(factor_of(0.0))


def test_the_sphere_walk_is_the_half_space_walk_on_a_large_sphere():
    """``sphere_walk_light`` on a sphere 10^4 radii across, lit along the normal, carries out the
    half-space walk's directional albedo (``directional_albedo``) at a straight and an oblique view, and
    its entry directions have ``entry_cosines``'s cosines: a walk that drops a bounce's albedo or skips
    the refraction fails it.  (The render test of the skin in Cycles holds the curved case.)"""
    setup = replace(cc.SHIPPED, base_color=0.8)
    for mu_v in (1.0, 0.5):
        view = np.array([math.sqrt(1.0 - mu_v**2), 0.0, mu_v])
        normal = np.array([[0.0, 0.0, 1.0]])
        per_point, error = cc.sphere_walk_light(normal, view, (0.0, 0.0, 1.0), 1.0, 1e4, setup,
                                                walks=20000, seed=4)
        half_space = cc.directional_albedo([mu_v], setup, walks=20000, seed=5)[0]
        # Two independent estimates of one albedo (each walk's weight is at most 1: error < 0.004).
        assert abs(per_point[0] - half_space) < 4 * math.hypot(error, error), (mu_v, per_point, half_space)
        rng = np.random.default_rng(6)
        cosines = -cc.entry_directions(np.repeat(normal, 20000, axis=0), view, setup, rng)[:, 2]
        expected = cc.entry_cosines(np.full(20000, mu_v), setup, np.random.default_rng(7))
        assert abs(cosines.mean() - expected.mean()) < 4 * math.sqrt(2 * expected.var() / 20000), mu_v


# --- Blender ---------------------------------------------------------------------------------

def test_diffuse_scene_reproduces_lambert(bpy_module):
    """A Diffuse BSDF equals albedo x saturate(N.L) to ~1e-4 (the sun is a delta light: no noise);
    the check is sensitive: a sun of strength 3 instead of pi fails it.  The view transform does
    not reach the linear EXR."""
    rows = cc.validate_scene(48, ("side", "top"))
    for row in rows:
        assert row["rmse"] < 5e-4, row
        assert row["ratio"] == pytest.approx(1.0, abs=1e-3), row
    wrong = cc.validate_scene(48, ("side",), sun_strength=3.0)[0]
    assert wrong["rmse"] > 1e-2 and wrong["ratio"] == pytest.approx(3.0 / math.pi, abs=2e-3)
    agx = cc.validate_scene(48, ("side",), view_transform="AgX")[0]
    assert agx["rmse"] == pytest.approx(rows[0]["rmse"], rel=1e-6, abs=1e-9)


def test_recommended_setup_is_lambert_at_r100_and_the_shipped_is_not(bpy_module):
    """On the r = 100 mm sphere the recommended set-up (base colour clamped to 0.9) reproduces
    0.9 x Lambert: its mean lit ratio is 1 within 1.5 % where the shipped white one is ~9 % low, and
    its noise-free RMSE against the walk model is within the noise.  64 samples, fixed seeds.

    Blender 4.2's Cycles replaces a subsurface radius under a quarter of the pixel footprint by a
    diffuse closure (5.0 no longer does): at 48 x 48 every channel of the r = 100 mm sphere is then
    plain Lambert, which is what the test asserts there."""
    sc = cc.SphereScene(48, "side")
    if bpy_module.app.version < (5, 0, 0):
        plain = cc.measure(sc, cc.SHIPPED, samples=16, seeds=cc.SEEDS[:1], model=False)
        assert plain["ratio"] == pytest.approx(1.0, abs=1e-3)
        return
    shipped = cc.measure(sc, cc.SHIPPED, samples=64, model_walks=2000)
    best = cc.measure(sc, cc.recommended(), samples=64, model_walks=2000)
    assert abs(shipped["ratio"] - 1) > 0.06, shipped["ratio"]
    assert abs(best["ratio"] - 1) < 0.015, best["ratio"]
    assert abs(best["ratio"] - 1) < abs(shipped["ratio"] - 1) / 4
    assert best["vs_lambert"]["bias"] < shipped["vs_lambert"]["bias"] / 3
    # the remaining difference is the walk's view factor: against it, within the noise
    assert best["vs_model"]["bias2"] < 2 * best["vs_model"]["resolution"] ** 2, best["vs_model"]


def test_walk_model_predicts_the_view_dependence(bpy_module):
    """At base 0.5 the pixel / (albedo x N.L) of Random Walk (Skin) falls from ~1.11 at the limb to
    ~0.97 at the centre (a function of N.V: the walk starts along the refracted view); the half-space
    model of the kernel predicts every N.V bin within 0.015 and the frames within their noise."""
    if bpy_module.app.version < (5, 0, 0):
        pytest.skip("Blender 4.2 renders this radius as plain diffuse (quarter-pixel fallback)")
    sc = cc.SphereScene(48, "side")
    setup = replace(cc.SHIPPED, label="base 0.5", base_color=0.5)
    half = cc.measure(sc, setup, samples=64, model_walks=10000)
    assert half["by_nv"][0] - half["by_nv"][-1] > 0.1, half["by_nv"]
    assert np.allclose(half["by_nv"], half["model_by_nv"], atol=0.015), (half["by_nv"], half["model_by_nv"])
    assert half["vs_model"]["bias2"] < 2 * half["vs_model"]["resolution"] ** 2, half["vs_model"]
    assert half["vs_lambert"]["bias2"] > 4 * half["vs_lambert"]["resolution"] ** 2  # Lambert is not enough


@pytest.mark.slow
def test_quick_command_prints_its_tables(bpy_module):
    """``python -m evaluation.cycles_calibration --quick`` runs and prints its tables."""
    result = subprocess.run([sys.executable, "-m", "evaluation.cycles_calibration", "--quick",
                             "--size", "32", "--samples", "16"], cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    headings = ("## Scene: Diffuse BSDF", "## r = 100 mm", "## Per radius", "recommended: Skin, base 0.9")
    for heading in headings:
        assert heading in result.stdout, heading
