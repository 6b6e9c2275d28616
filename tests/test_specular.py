"""The physical specular the material computes (``skin_shading.core.shading``: ``ggx``,
``environment_brdf``, ``physical_specular``, ``world_specular``), checked against numerical integration
over the hemisphere: no bpy.  The renders against EEVEE's own lobes are in tests/test_material_render.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skin_shading.core import shading


def _hemisphere(n_theta=600, n_phi=1200):
    """Directions l over the upper hemisphere about +Z and their solid angles (midpoint rule)."""
    theta = (np.arange(n_theta) + 0.5) * (math.pi / 2) / n_theta
    phi = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    l = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    d_omega = np.sin(t) * (math.pi / 2 / n_theta) * (2 * math.pi / n_phi)
    return l, d_omega


def _view(n_v):
    return np.array([math.sqrt(1 - n_v * n_v), 0.0, n_v])


def _albedo(roughness, n_v, weight=None):
    """Directional albedo of ``ggx`` (Fresnel 1, or the ``weight(l, v)`` given): (1/pi) x integral of
    ggx over the light's directions (ggx is per unit radiance, irradiance pi x radiance)."""
    l, d_omega = _hemisphere()
    v = _view(n_v)
    lobe = shading.ggx(np.array([0.0, 0.0, 1.0]), v, l, roughness)
    if weight is not None:
        lobe = lobe * weight(l, v)
    return float(np.sum(lobe * d_omega) / math.pi)


@pytest.mark.parametrize("n_v", [0.3, 0.6, 0.95])
def test_ggx_reflects_at_most_what_arrives_and_nearly_all_when_smooth(n_v):
    """The white furnace: the lobe's directional albedo with F = 1, integrated over the hemisphere, is at
    most 1, falls as the roughness grows (single scattering loses energy), and is within 2 % of 1 for a
    smooth lobe (roughness 0.1) seen head-on.  Vis without its 1/2 or a D without its alpha^2 numerator
    breaks these; alpha = roughness instead of roughness^2 is caught by the highlight's peak against EEVEE's
    lobes (tests/test_material_render.py)."""
    albedo = [_albedo(roughness, n_v) for roughness in (0.1, 0.3, 0.45, 0.7, 1.0)]
    assert all(a <= 1.0 + 1e-3 for a in albedo), albedo
    assert all(a >= b - 1e-3 for a, b in zip(albedo, albedo[1:])), albedo
    if n_v > 0.9:
        assert albedo[0] == pytest.approx(1.0, abs=0.02), albedo


def test_a_wider_light_spreads_the_highlight_and_keeps_its_energy():
    """alpha' = alpha + radius / 2: the mirror direction's peak falls as the light grows, and the lobe's
    albedo stays that of a normalised GGX (no energy made, none lost beyond the rougher lobe's own)."""
    n, v = np.array([0.0, 0.0, 1.0]), _view(0.8)
    mirror = np.array([-v[0], 0.0, v[2]])
    peaks = [float(shading.ggx(n, v, mirror, 0.45, radius)) for radius in (0.0, 0.05, 0.2, 0.8)]
    assert all(a > b for a, b in zip(peaks, peaks[1:])), peaks
    l, d_omega = _hemisphere()
    for radius in (0.05, 0.2):
        widened = float(np.sum(shading.ggx(n, v, l, 0.45, radius) * d_omega) / math.pi)
        assert widened <= 1.0 + 1e-3
        # the same lobe as a rougher light-free one: alpha' = 0.45^2 + radius / 2
        same = _albedo(math.sqrt(0.45**2 + radius / 2), 0.8)
        assert widened == pytest.approx(same, rel=1e-6)


def test_the_specular_stays_finite_at_the_extremes():
    """Roughness 0 (alpha held at 1e-3), grazing view, light behind the surface or exactly at the horizon,
    zero intensity, huge lights: finite, non-negative, and 0 where the light is below the horizon."""
    n = np.array([0.0, 0.0, 1.0])
    views = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8], [-1.0, 0.0, 1e-9]])
    lights = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [-0.6, 0.0, 0.8]])
    for roughness in (0.0, 1e-4, 0.45, 1.0):
        for radius in (0.0, 0.5, 10.0):
            for intensity in (0.0, 1.0, 10.0):
                value = shading.physical_specular(n, views[:, None], lights[None], roughness=roughness, lobe_split=0.7,
                                                  intensity=intensity, angular_radius=radius)
                assert np.all(np.isfinite(value)) and np.all(value >= 0), (roughness, radius, intensity)
                assert np.all(value[:, 2] == 0)  # light from below
                if intensity == 0:
                    assert np.all(value == 0)
    world = shading.world_specular(n, views, (1.0, 1.0, 1.0), roughness=0.0)
    # Karis's fit reaches 1.04 at grazing for a mirror: clamped, a surface reflects at most what arrives
    assert np.all(np.isfinite(world)) and np.all(world >= 0) and np.all(world <= 1.0)


def test_a_uniform_worlds_reflection_is_the_world_times_the_lobes_split_sum():
    """A uniform world of radiance W reflects W x intensity x (F0 A + B) per lobe (Karis's fit of A and B),
    mixed as the lobes: linear in W and in the intensity, brighter at grazing (Fresnel), the lobes' mix
    as ``lobe_roughnesses`` gives it.  (How close that is to EEVEE's own lobes is measured in a render:
    tests/test_material_render.py.)"""
    (r1, r2), w = shading.lobe_roughnesses(0.45, 1.0)
    assert (r1, r2, w) == pytest.approx((0.45 * 0.75, 0.45 * 1.3, 0.15))
    assert shading.lobe_roughnesses(0.9, 1.0)[0][1] == 1.0  # capped
    n = np.array([0.0, 0.0, 1.0])
    for n_v in (0.2, 0.7, 1.0):
        one = [shading.SKIN_F0 * a + b for a, b in [shading.environment_brdf(r, n_v) for r in (r1, r2)]]
        world = shading.world_specular(n, _view(n_v), (0.5, 1.0, 2.0), lobe_split=1.0, intensity=2.0)
        assert world == pytest.approx(2.0 * np.array([0.5, 1.0, 2.0]) * ((1 - w) * one[0] + w * one[1]), rel=1e-9)
    head_on = shading.world_specular(n, _view(1.0), (1.0, 1.0, 1.0))[0]
    grazing = shading.world_specular(n, _view(0.1), (1.0, 1.0, 1.0))[0]
    assert 0.02 < head_on < 0.06 < grazing  # about skin's F0 of 0.028 head-on
