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


def skin_material(lights, *, albedo, normal, smooth_normal, view, lut=None, curvature_per_mm=0.1, scatter_scale=1.0,
                  normals="single", channel_normals=None, softening=(1.0, 0.22, 0.14), eevee_lighting=None,
                  shadows=False, shadow_lut=None, penumbra_mm=20.0, terminator_width=0.15, specular="PAPER",
                  specular_intensity=1.0, specular_alpha=1.0 / 128.0, ambient_color=(0.05, 0.05, 0.05),
                  ambient_amount=0.0, model="PRE_INTEGRATED", wrap=0.5, scatter_width=0.3,
                  scatter_color=(0.15, 0.0, 0.0)):
    """The whole skin material (``node_groups/skin_material.py``) in numpy: what its EEVEE output emits.

    ``lights``: (direction towards the light (..., 3), radiance (..., 3), casts a shadow) per light, as
    the Skin Light groups give them.  ``eevee_lighting``: S, EEVEE's diffuse lighting of a white surface
    with the Lambert normal (all lights, shadows, world), which has no numpy twin: take it from a render
    (None: the fully analytic material).  ``shadow_lut``: (table (H, W, 3), ShadowLutAxes) for the
    shadow-edge scattering, or None.  ``normals``: "single", "blend" or "baked" (``channel_normals``).
    Returns {"final", "diffuse", "specular"} (..., 3); with ``specular="PHYSICAL"`` the GGX lobes are
    EEVEE's BSDFs, not part of ``final``: only the Fresnel share they take from the diffuse is.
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
    per_light = []
    for direction, radiance, casts in lights:
        l_dir = _normalize(direction)
        if model == "PRE_INTEGRATED":
            if normals == "single":
                d = lut.sample(_dot(n_high, l_dir), curvature_per_mm * scale)
            else:
                d = pre_integrated_skin(lut, n_high, smooth, l_dir, v, curvature_per_mm * scale, softening=softening,
                                        channel_normals=channel_normals if normals == "baked" else None)["diffuse"]
            h = _normalize(v + l_dir)
            shininess = 40.0 * 128.0 * np.asarray(specular_alpha, dtype=np.float64)
            with np.errstate(over="ignore"):
                spec = np.power(np.clip(_dot(n_high, h), 0.0, 1.0), shininess)[..., None] * spec_color
        else:
            parts = wrap_lighting(n_high, l_dir, v, wrap=wrap, scatter_width=scatter_width, shininess=40.0,
                                  scatter_color=scatter_color)
            d = parts["diffuse"][..., None] + parts["scatter"][..., None] * np.asarray(scatter_color)
            spec = parts["specular"][..., None] * spec_color
        per_light.append((l_dir, np.asarray(radiance, dtype=np.float64), bool(casts), d, spec))
    eevee = eevee_lighting is not None or shadows
    visibility = None
    if shadows and per_light:
        measured = np.mean(eevee_lighting, axis=-1)
        expected = sum(np.mean(r, axis=-1) * np.maximum(_dot(lambert_normal, l_dir), 0.0)
                       for l_dir, r, _, _, _ in per_light)
        visibility = np.clip(np.divide(measured, expected, out=np.zeros_like(measured), where=expected != 0), 0, 1)
    diffuse_light = np.zeros(np.shape(smooth))
    specular_sum = np.zeros(np.shape(smooth))
    for l_dir, radiance, casts, d, spec in per_light:
        lambert = np.clip(_dot(lambert_normal, l_dir), 0.0, 1.0)[..., None] if eevee else 0.0
        if shadows and casts:
            vis = visibility[..., None]
            facing = smoothstep(0.0, terminator_width, _dot(smooth, l_dir))[..., None]
            scatter_vis = np.maximum(vis, 1.0 - facing)
            scatter = radiance * (scatter_vis * d - vis * lambert)
            if shadow_lut is not None:
                table, axes = shadow_lut
                scattered = _shadow_lut_sample(table, axes, visibility, penumbra_mm / scale)
                scatter = scatter + radiance * ((scattered - vis) * lambert)
            specular_sum += radiance * vis * spec
        else:
            scatter = radiance * (d - lambert)
            specular_sum += radiance * spec
        diffuse_light += scatter
    if eevee_lighting is not None:
        diffuse_light = np.asarray(eevee_lighting, dtype=np.float64) + diffuse_light
    amount = float(ambient_amount)
    diffuse_light = diffuse_light + (np.asarray(ambient_color) - diffuse_light) * amount
    diffuse = diffuse_light * np.asarray(albedo)
    if physical:
        f0 = ((1.4 - 1.0) / (1.4 + 1.0)) ** 2
        schlick = f0 + (1.0 - f0) * (1.0 - np.clip(_dot(n_high, v), 0.0, 1.0)) ** 5
        diffuse = diffuse * (1.0 - np.clip(schlick * intensity, 0.0, 1.0))[..., None]
        specular_sum = np.zeros_like(diffuse)
    final = np.maximum(diffuse + specular_sum, 0.0)
    return {"final": final, "diffuse": diffuse, "specular": specular_sum}
