"""numpy versions of the two node groups, for tests, benchmarks and engines.

Same inputs, same lines as ``node_groups/``: vectors (..., 3) in world space
(normalised here; a zero vector stays zero), colours (..., 3) linear RGB.
They are written independently of the node definitions, from the paper's
listings as interpreted in shared/notes/technique.md.
"""

from __future__ import annotations

import numpy as np

from .lut import Lut

SPECULAR_COLOR = (0.094, 0.114, 0.173)


def _normalize(v):
    v = np.asarray(v, dtype=np.float64)
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def smoothstep(edge0, edge1, x):
    """Hermite smoothstep; reversed edges mirror it; equal edges give 0 (as Blender's Map Range)."""
    edge0, edge1, x = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (edge0, edge1, x)))
    span = edge1 - edge0
    t = np.clip(np.divide(x - edge0, span, out=np.zeros_like(x), where=span != 0), 0.0, 1.0)
    return np.where(span != 0, t * t * (3.0 - 2.0 * t), 0.0)


def wrap_lighting(normal, light, view, *, albedo=(0.8, 0.8, 0.8), light_color=(1.0, 1.0, 1.0), wrap=0.5,
                  scatter_width=0.3, scatter_color=(0.15, 0.0, 0.0), shininess=40.0, specular_color=SPECULAR_COLOR):
    """Algorithm 1 (Green's wrap lighting). Returns a dict of final (..., 3), diffuse, scatter, specular."""
    n, l, v = _normalize(normal), _normalize(light), _normalize(view)
    wrap = np.asarray(wrap, dtype=np.float64)
    wrapped = (_dot(n, l) + wrap) / (1.0 + wrap)
    diffuse = np.maximum(wrapped, 0.0)
    scatter = smoothstep(0.0, scatter_width, wrapped) * smoothstep(2.0 * np.asarray(scatter_width), scatter_width, wrapped)
    h = _normalize(v + l)
    n_dot_h = np.maximum(_dot(n, h), 0.0)
    with np.errstate(over="ignore"):
        specular = np.power(n_dot_h, shininess) * (wrapped > 0)
    tinted = (diffuse[..., None] + scatter[..., None] * np.asarray(scatter_color)) * np.asarray(albedo)
    final = (tinted + specular[..., None] * np.asarray(specular_color)) * np.asarray(light_color)
    return {"final": final, "diffuse": diffuse, "scatter": scatter, "specular": specular}


def pre_integrated_skin(lut: Lut, normal, smooth_normal, light, view, curvature_per_mm, *, albedo=(0.8, 0.8, 0.8),
                        light_color=(1.0, 1.0, 1.0), softening=(1.0, 0.22, 0.14), specular_alpha=1.0 / 128.0,
                        specular_color=SPECULAR_COLOR, ambient_color=(0.05, 0.05, 0.05), ambient_amount=0.0,
                        channel_normals=None):
    """Algorithm 2 (pre-integrated skin), reading ``lut`` as a GPU does (bilinear, clamp to edge).

    ``channel_normals`` (three (..., 3) arrays: red, green, blue) replaces the blend of
    ``normal`` and ``smooth_normal`` by ``softening``, as the baked-normals group does.
    Returns a dict of final (..., 3), diffuse (..., 3), specular (..., 3).
    """
    n_high, l, v = (_normalize(x) for x in (normal, light, view))
    n_low = None if channel_normals is not None else _normalize(smooth_normal)
    diffuse = []
    for channel, k in enumerate(softening):
        if channel_normals is not None:
            n_c = _normalize(channel_normals[channel])
        else:
            n_c = _normalize(n_high + (n_low - n_high) * k)
        diffuse.append(lut.sample(_dot(n_c, l), curvature_per_mm)[..., channel])
    diffuse = np.stack(diffuse, axis=-1)
    h = _normalize(v + l)
    shininess = 40.0 * 128.0 * np.asarray(specular_alpha, dtype=np.float64)
    with np.errstate(over="ignore"):
        specular = np.power(np.clip(_dot(n_high, h), 0.0, 1.0), shininess)[..., None] * np.asarray(specular_color)
    lit = diffuse * np.asarray(light_color)
    amount = np.asarray(ambient_amount, dtype=np.float64)[..., None]
    lit = lit + (np.asarray(ambient_color) - lit) * amount
    final = lit * np.asarray(albedo) + specular * np.asarray(light_color)
    return {"final": final, "diffuse": diffuse, "specular": specular}


#: Skin's reflectance at normal incidence (IOR 1.4), as the material's.
SKIN_F0 = ((1.4 - 1.0) / (1.4 + 1.0)) ** 2
#: Unreal's dual-lobe skin specular: (roughness scale, weight) at Lobe Split 1 (node_groups/skin_material.py).
SPECULAR_LOBES = ((0.75, 0.85), (1.3, 0.15))


def lobe_roughnesses(roughness, lobe_split):
    """The two lobes' roughness and the second lobe's weight at Lobe Split t: roughness x (1 + (k - 1) t),
    capped at 1, weight 0.15 t (t = 0: one lobe at the roughness)."""
    t = float(lobe_split)
    scaled = [min(float(roughness) * (1.0 + (k - 1.0) * t), 1.0) for k, _ in SPECULAR_LOBES]
    return scaled, SPECULAR_LOBES[1][1] * t


def ggx(normal, view, light, roughness, angular_radius=0.0):
    """A GGX lobe's reflected radiance per unit Skin Light radiance (a white Lambertian surface facing the
    light would reflect 1), Fresnel not included: pi x D x Vis x saturate(N.L).

    D is GGX's distribution at alpha = roughness^2, Vis Smith's height-correlated visibility
    G / (4 N.L N.V).  A light of angular radius ``angular_radius`` (radians: half a sun's angle, a point
    light's radius over its distance) widens the lobe, alpha' = min(alpha + radius / 2, 1) (the light's
    half-angle in half-vector space; Karis 2013's widening, without his representative point).  Alpha is
    kept >= 1e-3: a roughness of 0 is a tiny highlight, not a division by zero."""
    n, v, l = _normalize(normal), _normalize(view), _normalize(light)
    alpha = np.clip(np.asarray(roughness, dtype=np.float64) ** 2 + 0.5 * np.asarray(angular_radius), 1e-3, 1.0)
    a2 = alpha * alpha
    h = _normalize(v + l)
    n_l = np.clip(_dot(n, l), 0.0, 1.0)
    n_v = np.clip(_dot(n, v), 1e-4, 1.0)
    n_h = np.clip(_dot(n, h), 0.0, 1.0)
    d = a2 / (np.pi * (n_h * n_h * (a2 - 1.0) + 1.0) ** 2)
    vis = 0.5 / (n_l * np.sqrt(n_v * n_v * (1.0 - a2) + a2) + n_v * np.sqrt(n_l * n_l * (1.0 - a2) + a2) + 1e-9)
    return np.pi * d * vis * n_l


def schlick(f0, cosine):
    """Schlick's Fresnel from the reflectance at normal incidence ``f0``."""
    cosine = np.clip(np.asarray(cosine, dtype=np.float64), 0.0, 1.0)
    return f0 + (1.0 - f0) * (1.0 - cosine) ** 5


def environment_brdf(roughness, n_v):
    """The split-sum terms (A, B) of a GGX lobe's directional albedo, F0 x A + F90 x B: Karis's fit for
    mobile ("Physically Based Shading on Mobile", 2014).  It runs below the integral of ``ggx``'s albedo
    at low roughness and N.V (A + B 0.835 against 0.946 at roughness 0.3, N.V 0.3) and passes 1 at grazing
    for a mirror; against EEVEE's own lobes a uniform world's reflection comes out 7 % low
    (tests/test_material_render.py)."""
    r = np.asarray(roughness, dtype=np.float64)
    n_v = np.clip(np.asarray(n_v, dtype=np.float64), 0.0, 1.0)
    r0, r1, r2, r3 = -r + 1.0, -0.0275 * r + 0.0425, -0.572 * r + 1.04, 0.022 * r - 0.04
    a004 = np.minimum(r0 * r0, np.exp2(-9.28 * n_v)) * r0 + r1
    return -1.04 * a004 + r2, 1.04 * a004 + r3


def physical_specular(normal, view, light, *, roughness=0.45, lobe_split=0.0, intensity=1.0, angular_radius=0.0):
    """The skin's physical specular for one light, per unit radiance: the two lobes (``lobe_roughnesses``)
    of ``ggx``, mixed, times intensity x Schlick(F0, V.H) (clamped to 1), skin's F0 of 0.028 (IOR 1.4).
    (..., ) array."""
    n, v, l = _normalize(normal), _normalize(view), _normalize(light)
    (r1, r2), weight = lobe_roughnesses(roughness, lobe_split)
    lobes = (1.0 - weight) * ggx(n, v, l, r1, angular_radius) + weight * ggx(n, v, l, r2, angular_radius)
    fresnel = np.clip(schlick(SKIN_F0, _dot(v, _normalize(v + l))) * float(intensity), 0.0, 1.0)
    return lobes * fresnel


def world_specular(normal, view, world_color, *, roughness=0.45, lobe_split=0.0, intensity=1.0):
    """What the two lobes reflect of a uniform world of radiance ``world_color``: world x intensity x
    min(F0 A + B, 1) per lobe (``environment_brdf``), mixed as the lobes.  (..., 3)."""
    n_v = _dot(_normalize(normal), _normalize(view))
    (r1, r2), weight = lobe_roughnesses(roughness, lobe_split)
    total = 0.0
    for r, w in ((r1, 1.0 - weight), (r2, weight)):
        a, b = environment_brdf(r, n_v)
        total = total + w * np.minimum(SKIN_F0 * a + b, 1.0)  # the fit passes 1 at grazing for a mirror
    return (total * float(intensity))[..., None] * np.asarray(world_color, dtype=np.float64)


def _shadow_lut_sample(table, axes, visibility, penumbra_mm):
    """The penumbra LUT read as the mix group reads it: bilinear over texel centres, log width rows."""
    height, width, _ = table.shape
    col = np.clip(visibility, 0.0, 1.0) * (width - 1)
    w = np.clip(np.asarray(penumbra_mm, dtype=np.float64), axes.min_width_mm, axes.max_width_mm)
    row = np.clip(np.log(w / axes.min_width_mm) / np.log(axes.max_width_mm / axes.min_width_mm), 0.0, 1.0) * (height - 1)
    row = np.broadcast_to(row, np.shape(col))
    x0 = np.floor(np.minimum(col, width - 2)).astype(np.int64)
    y0 = np.floor(np.minimum(row, height - 2)).astype(np.int64)
    ax, ay = (col - x0)[..., None], (row - y0)[..., None]
    d = table.astype(np.float64)
    bottom = d[y0, x0] * (1 - ax) + d[y0, x0 + 1] * ax
    top = d[y0 + 1, x0] * (1 - ax) + d[y0 + 1, x0 + 1] * ax
    return bottom * (1 - ay) + top * ay


def light_mix(diffuse, specular, radiance, light_direction, *, lambert_normal=None, geometry_normal=None,
              visibility=None, terminator_width=0.15, shadow_lut=None, penumbra_mm=20.0):
    """``node_groups/skin_light_mix.py`` in numpy: one light's (Scatter, Specular), each (..., 3).

    ``lambert_normal`` None: the analytic variant (R x D, nothing of EEVEE's to replace); given: R x
    (D - saturate(N_s.L)).  ``visibility`` given (with ``geometry_normal``): the shadowed variant,
    R x (max(S, 1 - facing) x D - V x saturate(N_s.L)) with S = V, or the shadow LUT's per-channel
    S(V, w) when ``shadow_lut`` = (table, ShadowLutAxes) is given; specular R x V x spec.
    """
    diffuse = np.asarray(diffuse, dtype=np.float64)
    radiance = np.asarray(radiance, dtype=np.float64)
    l_dir = _normalize(light_direction)
    lambert = 0.0
    if lambert_normal is not None:
        lambert = np.clip(_dot(_normalize(lambert_normal), l_dir), 0.0, 1.0)[..., None]
    if visibility is None:
        return radiance * (diffuse - lambert), radiance * np.asarray(specular, dtype=np.float64)
    vis = np.asarray(visibility, dtype=np.float64)[..., None]
    facing = smoothstep(0.0, terminator_width, _dot(_normalize(geometry_normal), l_dir))[..., None]
    shadow = vis
    if shadow_lut is not None:  # Penner: the diffuse times the per-channel scattered shadow
        table, axes = shadow_lut
        shadow = _shadow_lut_sample(table, axes, vis[..., 0], penumbra_mm)
    scatter = radiance * (np.maximum(shadow, 1.0 - facing) * diffuse - vis * lambert)
    return scatter, radiance * vis * np.asarray(specular, dtype=np.float64)


def skin_material(lights, *, albedo, normal, smooth_normal, view, lut=None, curvature_per_mm=0.1, scatter_scale=1.0,
                  normals="single", channel_normals=None, softening=(1.0, 0.22, 0.14), eevee_lighting=None,
                  shadows=False, shadow_lut=None, penumbra_mm=20.0, terminator_width=0.15, specular="PAPER",
                  specular_intensity=1.0, specular_alpha=1.0 / 128.0, ambient_color=(0.05, 0.05, 0.05),
                  ambient_amount=0.0, model="PRE_INTEGRATED", wrap=0.5, scatter_width=0.3,
                  scatter_color=(0.15, 0.0, 0.0), thickness_mm=None, profile=None, transmission_wrap=None,
                  specular_roughness=0.45, lobe_split=0.0, bsdf_specular=True, world_color=None):
    """The whole skin material (``node_groups/skin_material.py``) in numpy: what its EEVEE output emits.

    ``lights``: (direction towards the light (..., 3), radiance (..., 3), casts a shadow[, extra]) per
    light EEVEE renders, as the Skin Light groups give them; ``extra`` may hold ``diffuse_factor`` and
    ``specular_factor`` (the light's Influence) and ``scatter`` (False: the light reaches the skin only
    through EEVEE's lighting S and enters the visibility estimate).  ``eevee_lighting``: S, EEVEE's diffuse lighting of a white surface
    with the Lambert normal (all lights, shadows, world), which has no numpy twin: take it from a render
    (None: the fully analytic material).  ``shadow_lut``: (table (H, W, 3), ShadowLutAxes) for the
    shadow-edge scattering, or None.  ``normals``: "single", "blend" or "baked" (``channel_normals``).
    ``thickness_mm`` (the thickness map, mm; None: no transmission) adds each scattered light's light
    through thin parts (``core.transmission.transmission`` for ``profile``, default d'Eon's, at the
    thickness over ``scatter_scale``, with the smooth normal), times its diffuse factor.
    Returns {"final", "diffuse", "specular"} (..., 3).  With ``specular="PHYSICAL"`` and ``bsdf_specular``
    the GGX lobes are EEVEE's BSDFs, not part of ``final``: only the Fresnel share they take from the
    diffuse is.  With ``bsdf_specular=False`` the material computes them (``physical_specular`` per
    scattered light at its ``extra["angular_radius"]``, radians, times its visibility; plus
    ``world_specular`` of ``world_color``, the uniform world's radiance, None: black).
    """
    n_high = _normalize(normal)
    n_high = np.where(np.linalg.norm(np.asarray(normal, dtype=np.float64), axis=-1, keepdims=True) > 0.5, n_high,
                      _normalize(smooth_normal))
    smooth = _normalize(smooth_normal)
    v = _normalize(view)
    intensity = float(specular_intensity)
    physical = specular == "PHYSICAL" and model == "PRE_INTEGRATED"  # wrap lighting keeps its own specular
    spec_color = np.zeros(3) if physical else np.asarray(SPECULAR_COLOR) * intensity
    if normals == "baked":
        lambert_normal = _normalize(channel_normals[1])
    elif normals == "blend":
        lambert_normal = _normalize(n_high + (smooth - n_high) * softening[1])
    else:
        lambert_normal = smooth
    scale = max(float(scatter_scale), 1e-3)
    per_light, lambert_only = [], []
    for entry in lights:
        direction, radiance, casts = entry[:3]
        extra = entry[3] if len(entry) > 3 else {}
        factors = (float(extra.get("diffuse_factor", 1.0)), float(extra.get("specular_factor", 1.0)))
        l_dir = _normalize(direction)
        if not extra.get("scatter", True):
            lambert_only.append((l_dir, np.asarray(radiance, dtype=np.float64), bool(casts), None, None, factors))
            continue
        if model == "PRE_INTEGRATED":
            if normals == "single":
                d = lut.sample(_dot(n_high, l_dir), curvature_per_mm * scale)
            else:
                d = pre_integrated_skin(lut, n_high, smooth, l_dir, v, curvature_per_mm * scale, softening=softening,
                                        channel_normals=channel_normals if normals == "baked" else None)["diffuse"]
            if physical and not bsdf_specular:
                spec = physical_specular(n_high, v, l_dir, roughness=specular_roughness, lobe_split=lobe_split,
                                         intensity=intensity, angular_radius=extra.get("angular_radius", 0.0))
                spec = spec[..., None] * np.ones(3)
            else:
                h = _normalize(v + l_dir)
                shininess = 40.0 * 128.0 * np.asarray(specular_alpha, dtype=np.float64)
                with np.errstate(over="ignore"):
                    spec = np.power(np.clip(_dot(n_high, h), 0.0, 1.0), shininess)[..., None] * spec_color
        else:
            parts = wrap_lighting(n_high, l_dir, v, wrap=wrap, scatter_width=scatter_width, shininess=40.0,
                                  scatter_color=scatter_color)
            d = parts["diffuse"][..., None] + parts["scatter"][..., None] * np.asarray(scatter_color)
            spec = parts["specular"][..., None] * spec_color
        per_light.append((l_dir, np.asarray(radiance, dtype=np.float64), bool(casts), d, spec, factors))
    eevee = eevee_lighting is not None or shadows
    visibility = None
    if shadows and per_light:
        # S less the unshadowed lights' Lambert, over the shadowed lights' unshadowed Lambert (every light
        # EEVEE renders, scattered or not, with its diffuse factor).
        measured = np.mean(eevee_lighting, axis=-1)
        expected = np.zeros_like(measured)
        for l_dir, r, casts, _, _, (diffuse_factor, _) in per_light + lambert_only:
            term = np.mean(r, axis=-1) * diffuse_factor * np.maximum(_dot(lambert_normal, l_dir), 0.0)
            if casts:
                expected = expected + term
            else:
                measured = measured - term
        visibility = np.clip(np.divide(measured, expected, out=np.zeros_like(measured), where=expected != 0), 0, 1)
        if not any(casts for _, _, casts, _, _, _ in per_light + lambert_only):
            visibility = np.ones_like(measured)
    diffuse_light = np.zeros(np.shape(smooth))
    specular_sum = np.zeros(np.shape(smooth))
    for l_dir, radiance, casts, d, spec, (diffuse_factor, specular_factor) in per_light:
        shadowed = shadows and casts
        scatter, spec_out = light_mix(
            d, spec, radiance, l_dir, lambert_normal=lambert_normal if eevee else None,
            geometry_normal=smooth, visibility=visibility if shadowed else None, terminator_width=terminator_width,
            shadow_lut=shadow_lut if shadowed else None, penumbra_mm=penumbra_mm / scale)
        diffuse_light += diffuse_factor * scatter
        specular_sum += specular_factor * spec_out
        if thickness_mm is not None:
            from . import transmission as transmission_core

            through = transmission_core.transmission(
                np.asarray(thickness_mm, dtype=np.float64), smooth, l_dir, radiance,
                profile=profile or transmission_core.DEON_SKIN, albedo=albedo, scale=scale,
                wrap=transmission_core.DEFAULT_WRAP if transmission_wrap is None else transmission_wrap)
            diffuse_light += diffuse_factor * through["transmission"]
    if eevee_lighting is not None:
        diffuse_light = np.asarray(eevee_lighting, dtype=np.float64) + diffuse_light
    amount = float(ambient_amount)
    diffuse_light = diffuse_light + (np.asarray(ambient_color) - diffuse_light) * amount
    diffuse = diffuse_light * np.asarray(albedo)
    if physical:
        # The lobes reflect F(N.V) of the light, which the diffuse then lacks.
        diffuse = diffuse * (1.0 - np.clip(schlick(SKIN_F0, _dot(n_high, v)) * intensity, 0.0, 1.0))[..., None]
        if bsdf_specular:
            specular_sum = np.zeros_like(diffuse)
        elif world_color is not None:
            specular_sum = specular_sum + world_specular(n_high, v, world_color, roughness=specular_roughness,
                                                         lobe_split=lobe_split, intensity=intensity)
    final = np.maximum(diffuse + specular_sum, 0.0)
    return {"final": final, "diffuse": diffuse, "specular": specular_sum}
