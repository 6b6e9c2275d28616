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
