"""Frame helpers shared by the report (``report``) and the head against the texture-space truth
(``texture_truth_head``): a frame saved as PNG, a skin look applied with its specular off, a frame's
errors against a truth, the difference heat map, Cycles' convergence.  Neither of the two imports the
other for these (``report`` re-exports them under the same names).
"""

from __future__ import annotations

import math

import numpy as np

from skin_shading.blender import render
from skin_shading.blender.material import apply_skin_material

from . import accuracy


def _save(pixels, path, srgb=True):
    render.save_png(pixels, path, srgb=srgb)


def _skin_look(obj, scene, base, model, overrides, inputs, **options):
    """``obj`` given the skin material from its ``base`` material, the shading group's ``inputs`` set and
    its specular off (the ground truth is diffuse only); returns the skin material."""
    obj.material_slots[0].material = base
    result = apply_skin_material(obj, model, scene=scene, overrides=overrides, specular="PAPER", **options)
    group = result.material.node_tree.nodes["Skin Material"]  # the live controls
    for name, value in {**inputs, "Specular Intensity": 0.0}.items():
        group.inputs[name].default_value = value
    return result.material


def _errors(pixels, truth, mask):
    """RMSE, maximum and mean CIEDE2000 of ``pixels`` against ``truth`` (linear RGB) over ``mask``."""
    a, b = pixels[mask].astype(np.float64), truth[mask].astype(np.float64)
    return {"rmse": accuracy.rmse(a, b), "max": accuracy.max_abs(a, b),
            "de00": float(np.mean(accuracy.ciede2000(a, b)))}


def _heat(pixels, truth, mask):
    """Difference heat map: red from 0 to 0.1 (linear RGB, the largest channel), yellow above."""
    diff = np.abs(pixels - truth).max(axis=2) * mask
    heat = np.zeros_like(pixels)
    heat[..., 0] = np.clip(diff / 0.1, 0, 1)
    heat[..., 1] = np.clip(diff / 0.1 - 1, 0, 1)
    return heat


def _cycles_convergence(frames, truth, mask):
    """Cycles' error at each sample count and the noise-free part, from RMSE^2 = bias^2 + noise^2 / N.

    With N and 2N samples the extrapolation is sqrt(max(2 e_2N^2 - e_N^2, 0)); the largest two
    counts are used.  Also returns the RMSE between the two largest counts (the noise left)."""
    counts = sorted(frames)
    errors = {n: _errors(frames[n][0], truth, mask) for n in counts}
    a, b = counts[-2], counts[-1]
    bias = math.sqrt(max(2 * errors[b]["rmse"] ** 2 - errors[a]["rmse"] ** 2, 0.0))
    return {"errors": errors, "rmse_limit": bias, "rmse_between": accuracy.rmse(frames[a][0][mask], frames[b][0][mask]),
            "seconds": {n: frames[n][1] for n in counts}}
