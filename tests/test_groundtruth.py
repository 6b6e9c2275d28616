"""Ground truth for skin diffusion (evaluation.groundtruth): the exact sphere reduction
against the LUT's sphere model and an independent scipy double integral, and the mesh integrator's
convergence and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import require

from evaluation import groundtruth as gt
from evaluation import meshgen
from skin_shading.core import lut
from skin_shading.core.profile import DEON_SKIN

scipy_integrate = require("scipy.integrate")
scipy_special = require("scipy.special")


@pytest.mark.parametrize("radius", [0.5, 1.0, 2.0, 5.0, 20.0, 100.0, 1e4])
def test_sphere_reference_matches_lut_sphere_model(radius):
    mu = np.linspace(-1.0, 1.0, 401)
    ours = gt.sphere_reference(mu, radius)
    theirs = lut.pre_integrated(mu, radius, DEON_SKIN, model="sphere")
    assert np.abs(ours - theirs).max() <= 1e-6


def test_sphere_reference_limits():
    mu = np.linspace(-1.0, 1.0, 21)
    np.testing.assert_array_equal(gt.sphere_reference(mu, np.inf), np.repeat(np.maximum(mu, 0)[:, None], 3, 1))
    out = gt.sphere_reference(mu, 1e6)
    assert np.abs(out - np.maximum(mu, 0)[:, None]).max() < 1e-5
    assert gt.sphere_reference(np.zeros((2, 3)), 2.0).shape == (2, 3, 3)
    with pytest.raises(ValueError):
        gt.sphere_reference(0.5, -1.0)


def _dblquad_reference(mu, radius):
    """The surface integral in the light's frame (polar beta from L, azimuth psi), by scipy.dblquad,
    Gaussian by Gaussian over the part of the sphere within 9 sigma (chord) of the point."""
    theta = math.acos(mu)
    st, ct = math.sin(theta), math.cos(theta)
    numer, denom = [], []
    for v in DEON_SKIN.variances_mm2:
        c = min(9.0 * math.sqrt(v), 2.0 * radius)
        half = 2.0 * math.asin(min(1.0, c / (2.0 * radius)))
        b_lo, b_hi = max(0.0, theta - half), min(math.pi, theta + half)

        def psi_max(beta):
            sb = math.sin(beta)
            if sb * st <= 0:
                return math.pi
            bound = (1.0 - c * c / (2.0 * radius * radius) - math.cos(beta) * ct) / (sb * st)
            return math.acos(min(1.0, max(-1.0, bound)))

        def g(psi, beta, lit):
            chord2 = 2.0 * radius * radius * (1.0 - math.cos(beta) * ct - math.sin(beta) * st * math.cos(psi))
            val = math.exp(-chord2 / (2 * v)) / (2 * math.pi * v) * radius * radius * math.sin(beta)
            return val * max(math.cos(beta), 0.0) if lit else val

        kw = dict(epsabs=1e-13, epsrel=1e-11)
        n_i = 2 * scipy_integrate.dblquad(g, b_lo, b_hi, 0.0, psi_max, args=(True,), **kw)[0]
        d_i = 2 * scipy_integrate.dblquad(g, b_lo, b_hi, 0.0, psi_max, args=(False,), **kw)[0]
        numer.append(n_i)
        denom.append(d_i)
    w = DEON_SKIN.weight_array
    return (np.array(numer) @ w) / (np.array(denom) @ w)


@pytest.mark.parametrize("mu", [0.9, 0.15, -0.35])
def test_sphere_reference_matches_scipy_dblquad(mu):
    radius = 1.5
    want = _dblquad_reference(mu, radius)
    got = gt.sphere_reference(mu, radius)
    np.testing.assert_allclose(got, want, atol=1e-7)


def test_surface_diffusion_converges_on_icospheres():
    # Measured (r = 2 mm, default samples): level 3 (642 vertices) max 1.26e-2, level 4 (2562)
    # 4.1e-3, level 5 (10242) 8.8e-4; rms 2.0e-3, 4.2e-4, 8.7e-5: second order in the spacing.
    rows = gt.convergence(2.0, (3, 4, 5))
    assert [r["vertices"] for r in rows] == [642, 2562, 10242]
    for a, b in zip(rows, rows[1:]):
        assert b["max_error"] < 0.5 * a["max_error"]
        assert b["rms_error"] < 0.5 * a["rms_error"]
    assert rows[-1]["max_error"] <= 2e-3
    assert rows[-1]["rms_error"] <= 2e-4
    assert all(math.isfinite(r["seconds"]) and r["seconds"] > 0 for r in rows)


def test_merged_sources_do_not_limit_accuracy():
    # Doubling `samples` (source points per sigma of the merged, wide Gaussians) changes the
    # result far less than the error against the exact sphere.
    v, f = meshgen.icosphere(2.0, 4)
    mu = v[:, 2] / 2.0
    e = gt.sphere_irradiance(mu)
    a = gt.surface_diffusion(v, f, e)  # samples = 8
    b = gt.surface_diffusion(v, f, e, samples=16)
    ref = gt.sphere_reference(mu, 2.0)
    assert np.abs(a - b).max() < 0.25 * np.abs(b - ref).max()


def test_uniform_irradiance_is_returned_exactly():
    v, f = meshgen.icosphere(3.0, 3)
    out = gt.surface_diffusion(v, f, np.full(len(v), 0.37))
    np.testing.assert_allclose(out, 0.37, rtol=1e-12)
    colour = np.tile([0.2, 0.5, 0.9], (len(v), 1))
    np.testing.assert_allclose(gt.surface_diffusion(v, f, colour), colour, rtol=1e-12)


def test_flat_plane():
    # A plane lit at N.L = 0.6 gives saturate(N.L); with a shadow edge along x = 0 the interior
    # follows the exact infinite-plane answer sum_i w_i Phi(x / sigma_i) (the 2-D Gaussian's
    # marginal), although the mesh (0.3 mm) does not resolve the narrow Gaussians (0.08, 0.22 mm):
    # the self term absorbs them.  Measured max error 2.9e-3 at |x| >= 0.6 mm (1.4e-2 at the first
    # vertices off the edge, |x| = 0.3 mm: the edge itself is only resolved to the spacing).
    v, f = meshgen.plane(36.0, 120)
    out = gt.surface_diffusion(v, f, np.full(len(v), 0.6))
    np.testing.assert_allclose(out, 0.6, rtol=1e-12)
    x = v[:, 0]
    step = np.where(x > 0, 1.0, np.where(x < 0, 0.0, 0.5))
    out = gt.surface_diffusion(v, f, step)
    inner = (np.abs(v[:, 1]) < 1.5) & (np.abs(x) < 1.6) & (np.abs(x) >= 0.6)
    sig = DEON_SKIN.sigma_mm
    exact = scipy_special.ndtr(x[inner, None] / sig[None, :]) @ DEON_SKIN.weight_array
    assert np.abs(out[inner] - exact).max() < 5e-3
    # on the edge itself, 0.5 by antisymmetry (to the merging error of the wide Gaussians)
    np.testing.assert_allclose(out[(np.abs(v[:, 1]) < 1.5) & (np.abs(x) < 1e-9)], 0.5, atol=1e-5)


def test_unresolved_gaussian_keeps_its_weight():
    # Without the self term an unresolved narrow Gaussian's point term A/(2 pi v) (x25 here) would
    # take over the channel; with it, a coarse mesh lit with a smooth field gets the exact answer
    # (measured max error 2.9e-5).
    v, f = meshgen.plane(40.0, 80)  # 0.5 mm spacing, sigma_1 = 0.08 mm
    e = 0.5 + 0.3 * np.sin(v[:, 0] / 4.0)
    out = gt.surface_diffusion(v, f, e)
    inner = (np.abs(v[:, 0]) < 2.0) & (np.abs(v[:, 1]) < 2.0)
    # exact infinite-plane answer: each Gaussian damps sin(x/4) by exp(-v/32)
    damp = np.exp(-DEON_SKIN.variance_array / 32.0) @ DEON_SKIN.weight_array
    exact = 0.5 + 0.3 * np.sin(v[inner, 0:1] / 4.0) * damp[None, :]
    assert np.abs(out[inner] - exact).max() < 1e-4


def test_surface_diffusion_validates_input():
    v, f = meshgen.icosphere(1.0, 1)
    with pytest.raises(ValueError):
        gt.surface_diffusion(v, f, np.zeros(len(v) + 1))
    with pytest.raises(ValueError):
        gt.surface_diffusion(v[:, :2], f, np.zeros(len(v)))
    with pytest.raises(ValueError):
        gt.surface_diffusion(v, f + 100, np.zeros(len(v)))


def test_vertex_areas_sum_to_mesh_area():
    v, f = meshgen.plane(2.0, 10)
    assert gt.vertex_areas(v, f).sum() == pytest.approx(4.0)
