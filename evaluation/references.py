"""Blender's own subsurface scattering, given the skin profile: EEVEE's as a peer, Cycles' as a second reference.

Both use a Principled BSDF with Subsurface Weight 1 and the profile's mean scattering distance
per channel as its radius (``Profile.mean_distance_mm``: 1.12, 0.26, 0.17 mm for d'Eon's skin),
white unless told otherwise, with no specular layer, so that what they render is the diffusion
alone.  Cycles renders it with Random Walk (Skin): light walks inside the real geometry, so it is
a reference independent of the surface-convolution ground truth of ``evaluation.groundtruth``
(it also carries light through thin parts, which the surface convolution does not).
"""

from __future__ import annotations

import time

import numpy as np

import bpy

from skin_shading.core.profile import DEON_SKIN, Profile
from skin_shading.blender import render


def subsurface_material(name: str, mm_per_unit: float, *, method: str = "RANDOM_WALK_SKIN", albedo=(1.0, 1.0, 1.0),
                        profile: Profile = DEON_SKIN):
    """A Principled BSDF material scattering like ``profile`` on an object of ``mm_per_unit`` mm per Blender unit.

    ``method``: the Principled BSDF's subsurface method (EEVEE ignores it: its own screen-space
    Christensen-Burley fit of the same radius).  The radius is given in mm, the scale in units per mm.
    """
    if not (mm_per_unit > 0 and mm_per_unit < float("inf")):
        raise ValueError(f"mm_per_unit must be positive and finite, got {mm_per_unit}")
    material = new_material(name)
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.subsurface_method = method
    bsdf.inputs["Base Color"].default_value = (*albedo[:3], 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    bsdf.inputs["Subsurface Weight"].default_value = 1.0
    bsdf.inputs["Subsurface Radius"].default_value = tuple(float(r) for r in profile.mean_distance_mm())
    bsdf.inputs["Subsurface Scale"].default_value = 1.0 / mm_per_unit
    return material


def noise_normal_map(name: str, size: int, slope_sigma: float, seed: int = 3):
    """A float, Non-Color tangent-space normal map of Gaussian slopes (standard deviation ``slope_sigma``)
    on ``size`` x ``size`` texels, seeded: the benchmarks' bumpy skin."""
    rng = np.random.default_rng(seed)
    slopes = rng.normal(0.0, slope_sigma, (size, size, 2))
    normals = np.dstack([slopes, np.ones((size, size))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    image = bpy.data.images.new(name, size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    return image


def new_material(name: str):
    """A new node material (Blender 4.2 needs ``use_nodes``; 5.0 always has nodes)."""
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    return material


def connect_normal_map(material, bsdf, image, uv_map: str | None = None) -> None:
    """``image`` (a tangent-space normal map) through an Image Texture and a Normal Map node into
    ``bsdf``'s Normal input."""
    tree = material.node_tree
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    if uv_map:
        normal_map.uv_map = uv_map
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])


def principled_material(name: str, base_color=(1.0, 1.0, 1.0), normal_image=None, roughness: float | None = None):
    """A Principled BSDF material of ``base_color`` (linear RGB), with ``normal_image`` connected when given."""
    material = new_material(name)
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*base_color[:3], 1.0)
    if roughness is not None:
        bsdf.inputs["Roughness"].default_value = roughness
    if normal_image is not None:
        connect_normal_map(material, bsdf, normal_image)
    return material


def diffuse_material(name: str, normal_image=None):
    """A white Diffuse BSDF (Lambert, no subsurface, no specular): the honest baseline of the comparisons,
    with ``normal_image`` (a tangent-space normal map) through a Normal Map node when given."""
    material = new_material(name)
    tree = material.node_tree
    tree.nodes.clear()
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(diffuse.outputs["BSDF"], output.inputs["Surface"])
    if normal_image is not None:
        connect_normal_map(material, diffuse, normal_image)
    return material


#: The base colour Cycles renders the white reference with.  Random Walk inverts the base colour into a
#: single-scattering albedo that hits its clamp near 0.915 (docs/cycles.md): a white walk then needs
#: thousands of bounces, Cycles drops those still inside after 256, and the frame is 0.91 of Lambert at
#: every radius.  Below 0.9 the inversion is within 1.2 %, so the reference renders 0.9 and is divided
#: by 0.9 (r = 100 mm: 0.0027 RMSE of bias from Lambert, against 0.047 white).
CYCLES_REFERENCE_ALBEDO = 0.9


def cycles_reference_frames(scene, obj, name: str, mm_per_unit: float, samples_list, frames_of):
    """Cycles frames of ``obj`` as a white scatterer: rendered at ``CYCLES_REFERENCE_ALBEDO`` and divided
    by it, through ``frames_of(scene, samples_list)`` ({samples: (pixels, seconds)}); the object keeps
    its material afterwards."""
    kept = obj.material_slots[0].material
    material = subsurface_material(name, mm_per_unit, albedo=(CYCLES_REFERENCE_ALBEDO,) * 3)
    obj.material_slots[0].material = material
    try:
        frames = frames_of(scene, samples_list)
    finally:
        obj.material_slots[0].material = kept
        bpy.data.materials.remove(material)
    return {n: (pixels / CYCLES_REFERENCE_ALBEDO, seconds) for n, (pixels, seconds) in frames.items()}


def configure_cycles(scene, samples: int, seed: int = 0) -> None:
    """Cycles on the CPU, ``samples`` per pixel, no adaptive sampling or denoising, a box-sharp pixel filter."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = samples
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.seed = seed
    cycles.filter_width = 0.01  # each pixel its own centre, as the ground-truth frames sample them
    cycles.max_bounces = 4


def render_seconds(scene):
    """(pixels, seconds) of one render of ``scene`` with its current engine (pixels as ``render.render_pixels``)."""
    start = time.perf_counter()
    pixels = render.render_pixels(scene)
    return pixels, time.perf_counter() - start
