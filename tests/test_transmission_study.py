"""The transmission against its references (evaluation/transmission_study.py, docs/transmission.md).

A closed slab baked with the shipped bake and rendered by EEVEE with the transmission forced on, against
the numpy model at two thicknesses and two light directions; Cycles' random walk through the slab against
the walk model that explains why it transmits more; the scanned head lit from behind: the ear glows red
where the material without the transmission is black, the forehead does not; the benchmark's row.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def study(bpy_module):
    from evaluation import transmission_study

    return transmission_study


# (thickness mm, sun turned from straight behind, degrees): E = 1, and N.L = -0.6 (E = 0.9 / 1.3).
SLABS = [(1.0, 0.0), (3.0, 0.0), (2.0, 53.13), (5.0, 0.0)]


@pytest.mark.parametrize("thickness, tilt", SLABS)
def test_slab_in_eevee_matches_the_model(study, thickness, tilt):
    """The skin material's EEVEE frame of a back-lit slab whose thickness the shipped bake measured is
    albedo x T(d) x E x R (``core.transmission``) within the group's 1e-3 against its twin plus what the
    baked thickness's spread can move T (|T'(d)| x max |baked - d| over the texels seen: below 1e-6 mm
    here, since every vertex inside the front face has the face's normal and the map is constant there).
    Forced off the frame is black (the near face faces away from the light; the slab is flat).  The other
    constant, exp(-d^2 / v), or a missing E would be far outside the tolerance."""
    from skin_shading.core.profile import DEON_SKIN

    slab = study.slab_scene(thickness, size=16, tilt_deg=tilt)
    assert np.abs(slab.baked_mm - thickness).max() < 1e-4, slab.baked_mm
    result = study.eevee_slab(slab)
    assert result["plan_on"] and not result["plan_off"]
    print(f"d {thickness} mm, tilt {tilt}: max error {result['error']:.2e} (tolerance {result['tolerance']:.2e}), "
          f"off {result['off_max']:.1e}")
    assert result["tolerance"] < 1.01e-3
    assert result["error"] <= result["tolerance"]
    assert result["off_max"] < 1e-6
    albedo = np.asarray(study.SLAB_ALBEDO)
    e = float(study.model.back_irradiance(slab.normal, slab.light))
    assert e == pytest.approx(1.0 if tilt == 0.0 else 0.9 / 1.3, abs=1e-4)
    wrong = albedo * study.model.gaussian_transmittance(thickness) * e  # the earlier, Gaussian tail
    assert np.abs(result["on"] - wrong).max() > 10 * result["tolerance"]
    if e < 1.0:  # the wrap matters: the far face's plain Lambert max(-N.L, 0) would be 0.6, not 0.69
        no_wrap = albedo * study.model.transmittance(thickness, albedo=albedo) * max(0.0, -float(slab.normal @ slab.light))
        assert np.abs(result["on"] - no_wrap).max() > 10 * result["tolerance"]


def test_cycles_through_the_slab_is_the_walk_model_not_the_profile(study):
    """Cycles' Random Walk (Skin) at docs/cycles.md's set-up (base 0.9, / 0.9), the radius mapped, through a
    3 mm slab: its red agrees with the numpy walk model within 4 standard errors (+3 % for the model's own
    noise) and is twice the profile's T(3 mm) = 0.080; with the profile's radius unmapped it is black (its
    walks need more than Cycles' 256 flights to cross)."""
    slab = study.slab_scene(3.0, size=16)
    factor = study.cycles_radius_factor()
    assert factor == pytest.approx(12.4, abs=0.2)
    mapped = study.cycles_slab(slab, factor, 128)
    walk = study.walk_transmission(3.0, factor, walks=20000)
    t = study.model.gaussian_transmittance(3.0)  # the profile's Gaussian tail
    # The shipped model (diffusion through the slab at albedo 0.9) is within issue 25's 25 % of Cycles.
    model = study.model.transmittance(3.0, albedo=0.9)
    assert abs(model[0] / mapped["mean"][0] - 1.0) < 0.25
    print(f"Cycles red {mapped['mean'][0]:.4f} +- {mapped['stderr'][0]:.4f}, walk {walk[0]:.4f}, T {t[0]:.4f}")
    assert abs(mapped["mean"][0] - walk[0]) < 4 * mapped["stderr"][0] + 0.03 * walk[0]
    assert mapped["mean"][0] > 1.6 * t[0]
    plain = study.cycles_slab(slab, 1.0, 32)
    assert plain["mean"][0] < 0.01 * t[0]


def test_walk_model_cap_and_thickness(study):
    """The walk model: less through a thicker slab; Cycles' 256-flight cap only removes light; at 1 mm with
    the mapped radius it is the profile's red within 3 % (both spread light as far on average)."""
    factor = study.cycles_radius_factor()
    walks = [study.walk_transmission(d, factor, walks=20000, seed=3)[0] for d in (1.0, 3.0, 10.0)]
    assert walks[0] > walks[1] > walks[2] > 0.0
    assert study.walk_transmission(10.0, factor, walks=4000, max_bounces=100000)[0] > walks[2]
    assert walks[0] == pytest.approx(study.model.gaussian_transmittance(1.0)[0], rel=0.03)


def test_tail_constants_come_from_the_calibrated_walk(study):
    """The shipped constants (TAIL_FITS) are what ``evaluation.transmission_study.fit_tail`` derives from
    ``cycles_calibration`` (Chiang's albedo fit, Skin's radius remap, the radius mapped so that the walk's
    mean exit distance is the profile's; slab diffusion with z0 = mfp, zb = 2/3 mfp) at base colours
    0.5, 0.8 and 0.9.  Tolerance 2.5 %: the fit's own largest error (1.34 %, TAIL_FITS' comment) plus the
    radius factor's Monte Carlo error at 50,000 walks (the mean exit distance's relative standard error,
    about 0.4 % there; 1/q and C1 move with it, 3 se = 1.2 %).  A constant copied from the earlier model
    (the profile's Gaussians) or a fit to another mapping (the profile's radius unmapped: 1/q 12x larger)
    is far off."""
    from skin_shading.core import transmission

    derived = study.fit_tail((0.5, 0.8, 0.9), walks=50000, degree=2)
    for index, a in enumerate(derived["albedos"]):
        shipped = transmission.tail_constants(a)
        for key in ("inverse_length", "c1", "c2"):
            assert shipped[key][0] == pytest.approx(derived[key][index], rel=0.025), (a, key)


@pytest.mark.assets
def test_back_lit_ear_transmits_red_and_the_forehead_does_not(study, shared_assets):
    """The scanned head, white, lit from behind (L.V = -0.98), its thickness and curvature baked: the plan
    turns the transmission on by itself.  The ear region (nearest baked texel under 6 mm, farther than 68 mm
    from the midline: both ears, not the eyelids and lips) has a mean red (linear) of at least 0.01 over its
    pixels that are black without the transmission (forced off: under 1e-3; the others, at the rim, get the
    LUT's light past the terminator), and at least 0.01 more than forced off over the whole ear; the forehead
    (baked at least 50 mm, above the brows) gets under a tenth of the ear's, its term under 2 % of the ear's.  Per pixel the frame's term
    (on - off) is T x E with the map's code filtered as the material reads it, within 1e-3."""
    scene, head, sun = study.head_scene(shared_assets, size=64, bake_size=256)
    data = study.data_frame(scene, head)
    frames = study.skin_frames(scene, head)
    assert frames["plan"] and "lit from behind" in frames["reason"], frames["reason"]
    on, off = frames[True][..., 0], frames[False][..., 0]
    ear, forehead = study.ear_mask(data), study.thick_mask(data)
    dark = ear & (off < study.DARK_RED)
    print(f"ear {ear.sum()} px, {dark.sum()} black without it; red on {on[dark].mean():.4f}, off {off[dark].mean():.2e}; "
          f"whole ear on - off {(on - off)[ear].mean():.4f}; forehead {forehead.sum()} px, red {on[forehead].mean():.2e}")
    assert ear.sum() >= 20 and dark.sum() >= 10 and forehead.sum() >= 300
    assert on[dark].mean() >= 0.01 and off[dark].mean() < 1e-3
    assert (on - off)[ear].mean() >= 0.01
    assert on[forehead].mean() < 0.1 * on[dark].mean()
    # Issue 25's goal: the forehead's term under 2 % of the ear's.  (Per pixel it is not bounded by T(50 mm) =
    # 2.3e-4: a mip footprint that reaches a thin texel of a neighbouring UV island brings its light in, up to
    # 0.025 in a few of the 1307 px at 64 x 64; the per-pixel check below holds the term to the filtered code.)
    assert (on - off)[forehead].mean() < 0.02 * (on - off)[ear].mean()
    light = np.array(sun.matrix_world.to_3x3().col[2])
    # The head is white (HEAD_ALBEDO): the term's tail is the albedo's, clamped to 0.9.
    t = study.model.transmittance_from_code(data["filtered_code"], albedo=study.HEAD_ALBEDO)[..., 0]
    want = t * study.model.back_irradiance(data["normal"], light)
    assert np.abs((on - off) - want)[data["covered"]].max() < 1e-3


@pytest.mark.slow
def test_study_command_quick(bpy_module, tmp_path):
    """``python -m evaluation.transmission_study --quick`` on a tiny set-up: the tables are printed
    and written, and the slab check passes (exit status 0).  (``bench render``'s transmission row is checked
    in tests/test_bake.py::test_bench_render_runs.)"""
    env = {**os.environ, "PYTHONPATH": str(REPO), "SKIN_SHADING_ASSETS": str(tmp_path / "no head here")}
    proc = subprocess.run([sys.executable, "-m", "evaluation.transmission_study", "--quick", "--out",
                           str(tmp_path), "--size", "8", "--cycles-samples", "4", "--walks", "2000"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = (tmp_path / "transmission.md").read_text()
    for part in ("1. EEVEE against the model", "2. Cycles Random Walk (Skin)", "Radius x 12.38", "2b. The goal",
                 "| 0.8 (x 5.75) | 1 |", "| 0.9 (x 12.38) | 1 |",
                 "3. The scanned head", "Skipped: the scanned head is not at"):
        assert part in text, part
    assert "head: skipped" in proc.stdout
