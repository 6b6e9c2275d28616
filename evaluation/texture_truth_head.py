"""The scanned head with its normal map against a texture-space ground truth (issue 12, part 2).

``python -m evaluation.texture_truth_head [--quick] [--out DIR]`` (from the repository
root, in the bpy venv) writes ``texture_truth.md``, ``texture_truth.json``, the frames and heat maps
to DIR (default ``renders/texture_truth``).  The method and the measured figures are in
``docs/texture_truth.md``.

The ground truth (``evaluation.texture_truth``): one surface point per covered texel of the
head's UV layout at ``texture`` x ``texture`` texels, its irradiance saturate(N_detail.L) x V from
the full-resolution tangent-space normal map through the mesh's MikkTSpace frames, diffused with
the skin profile over the texels as a point cloud in mm (Euclidean neighbours, so light crosses UV
seams).  It is evaluated at the surface point of every rendered pixel: a ray through each pixel
centre of the orthographic camera finds the triangle EEVEE rasterises there and its barycentric
weights, hence the position, smooth normal, tangent frame and UV, and the detailed normal at that
UV.  Two visibilities V:

``ray``    ray casts towards the key light (``mathutils.bvhtree``) from each point, moved
           RAY_OFFSET_MM along its smooth normal and towards the light;
``eevee``  the visibility EEVEE's own shadows give: Diffuse-BSDF frames with the light's shadows on
           and off, their ratio, read at the pixel (for a texel: at the pixel it is seen in, when the
           camera sees it facing it); ray casts where that ratio is ill-conditioned (N_s.L < 0.15,
           the material's own terminator width) and for texels the camera does not see.

The looks are rendered by EEVEE at ``frame`` x ``supersample`` pixels a side (the normal map then
magnified, so that EEVEE and the truth both read it bilinearly) and every frame is box-filtered
down to ``frame`` pixels a side.  Errors are over the head's pixels (every fine pixel covered, one
pixel in from the silhouette), and over its unshadowed part: pixels whose whole diffusion
footprint sees the light by both visibilities (the diffused visibility >= 0.999 in every
channel), where shadow maps and ray casts cannot differ.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from skin_shading.blender import bake, render

from . import demo_scene, references
from . import texture_truth as tt
from .frames import _cycles_convergence, _heat, _save, _skin_look

#: Ray origins: this far along the smooth normal and towards the light (mm), off the faceted surface.
RAY_OFFSET_MM = 0.5
#: EEVEE's visibility is taken where the unshadowed Lambert N_s.L is at least this (the material's own
#: terminator width, below which it ignores shadows) and the texel faces the camera by this much.
EEVEE_MIN_NDOTL = 0.15
EEVEE_MIN_FACING = 0.2
#: A pixel is "unshadowed" where the diffused visibility is at least this in every channel.
UNSHADOWED = 0.999
#: A smoothstep of full width w rises from 10 % to 90 % over 0.6084 w (3t^2 - 2t^3 = 0.1 at t = 0.1958):
#: the skin material's Penumbra Width is the measured 10-90 % width over this.
SMOOTHSTEP_10_90 = 0.6084


@dataclass
class Settings:
    frame: int = 256  # compared frame, pixels a side (about 0.8 mm a pixel on the face)
    supersample: int = 2  # rendered at frame x supersample, box-filtered down
    texture: int = 1024  # the truth's UV layout (the normal map's own resolution)
    convergence: tuple = (512, 2048)  # the same truth at these layouts, against ``texture``
    samples: int = 4  # EEVEE samples
    subdivide: int = 2  # Catmull-Clark levels on the scan (the normal map is its level-2 map)
    bake_size: int = 1024
    lut_size: int = 256
    cycles_samples: tuple = (16, 32)  # per fine pixel (x supersample^2 per compared pixel)
    repeats: int = 3  # timed EEVEE renders per look (median)
    subsamples: int = 2  # each source texel carries the mean irradiance of k x k sub-texels
    looks: tuple | None = None  # None: every look of LOOKS
    # The key light (a sun): its angular diameter (radians, SunLight.angle; 0 is a hard light), the
    # directions over its disc the truth's ray casts average (cone_directions), EEVEE's shadow rays a
    # sample (scene.eevee.shadow_ray_count) and the skin material's Penumbra Width (mm; None: the
    # material's default, or what ``measure`` finds on the cheek's edge line when it is given one).
    light_angle: float = 0.0
    light_samples: int = 128
    shadow_rays: int = 1
    penumbra_width_mm: float | None = None

    @classmethod
    def quick(cls) -> Settings:
        return cls(
            frame=80,
            supersample=2,
            texture=256,
            convergence=(128, 512),
            samples=1,
            subdivide=1,
            bake_size=256,
            lut_size=64,
            cycles_samples=(2, 4),
            repeats=0,
        )


class Look(NamedTuple):
    """How a look is made: ``model`` for apply_skin_material (None: a Principled BSDF with subsurface;
    "DIFFUSE": a Diffuse BSDF, Lambert),
    effect ``overrides``, group ``inputs``, ``base`` material ("normal": white with the normal map,
    "smooth": white without), ``normals`` (None: as the plan decides; "baked": the bake's softened
    maps; "blend": the softened maps hidden from the material, so it blends the detailed and smooth
    normals per channel; "variance": the softened maps replaced by those of the bake before 2026-12, one
    Gaussian of the channel's variance per channel, :func:`variance_softened_maps`), ``curvature`` ("baked", "constant": the bake's median, or None)
    and further apply_skin_material ``options``."""

    model: str | None
    overrides: dict = MappingProxyType({})
    inputs: dict = MappingProxyType({})
    base: str = "normal"
    normals: str | None = None
    curvature: str | None = None
    options: dict = MappingProxyType({})


#: The skin material at Wrap 0: the Lambert the floor and the goal are measured with.
LAMBERT_PATH = "lambert_skin_material"
_PI = {"curvature_texture": True, "channel_normals": True, "shadow_scatter": False}
LOOKS = {
    "lambert": Look("DIFFUSE"),
    # The skin material's own Lambert (Wrap 0): the same nodes, normal and shadow handling as the other skin
    # looks, so the floor and the goal compare like with like (EEVEE's Diffuse BSDF shades a normal-mapped
    # surface its own way: on the test sphere 0.0129 from saturate(N.L) x V where this path is 0.003).
    LAMBERT_PATH: Look("WRAP", inputs={"Wrap": 0.0, "Scatter Width": 0.0}),
    "wrap": Look("WRAP", inputs={"Wrap": 0.5, "Scatter Width": 0.3}),
    "pre_integrated_constant_curvature": Look(
        "PRE_INTEGRATED", {**_PI, "curvature_texture": False}, normals="baked", curvature="constant"
    ),
    "pre_integrated_single_normal": Look(
        "PRE_INTEGRATED", {**_PI, "channel_normals": False}, curvature="baked"
    ),
    "pre_integrated_blended_normals": Look("PRE_INTEGRATED", _PI, normals="blend", curvature="baked"),
    "pre_integrated_baked_normals": Look("PRE_INTEGRATED", _PI, normals="baked", curvature="baked"),
    "pre_integrated_baked_normals_shadow_scatter": Look(
        "PRE_INTEGRATED", {**_PI, "shadows": True, "shadow_scatter": True}, normals="baked", curvature="baked"
    ),
    "pre_integrated_sphere_lut": Look(
        "PRE_INTEGRATED", _PI, normals="baked", curvature="baked", options={"lut_model": "sphere"}
    ),
    "eevee_principled_subsurface": Look(None),
    "cycles_random_walk_skin": Look(None),
    # Diagnostics: no normal map, against the truth of the smooth normal (curvature and shadows alone).
    "lambert_no_normal_map": Look("WRAP", inputs={"Wrap": 0.0, "Scatter Width": 0.0}, base="smooth"),
    "pre_integrated_no_normal_map": Look(
        "PRE_INTEGRATED", {**_PI, "channel_normals": False}, base="smooth", curvature="baked"
    ),
    # For comparison, not a shipped configuration any more: the bake's normals before 2026-12.
    "pre_integrated_variance_normals": Look("PRE_INTEGRATED", _PI, normals="variance", curvature="baked"),
}
#: The shipped pre-integrated configurations with the normal map (the goal's candidates).
PRE_INTEGRATED = [
    k
    for k, v in LOOKS.items()
    if v.model == "PRE_INTEGRATED" and v.base == "normal" and v.normals != "variance"
]
EXPERIMENTS = ("pre_integrated_variance_normals",)
DIAGNOSTIC = ("lambert_no_normal_map", "pre_integrated_no_normal_map")


# ---------------------------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------------------------


def _white(name, normal_image=None):
    return references.principled_material(name, (1.0, 1.0, 1.0), normal_image)


def _emission_material(name, build):
    """A material whose surface is Emission of ``build(tree)`` (a colour socket)."""
    material = references.new_material(name)
    tree = material.node_tree
    tree.nodes.clear()
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(build(tree), emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    return material


def _subsurface_material(name, mm, normal_image):
    material = references.subsurface_material(name, mm)
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    references.connect_normal_map(material, bsdf, normal_image)
    return material


def build_scene(folder: Path, settings: Settings):
    """The head (custom normals cleared, smooth, subdivided), a hard radiance-1 key light, an orthographic
    camera on the face; returns (scene, head, sun, normal image)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    fine = settings.frame * settings.supersample
    render.configure_eevee(scene, fine, fine, settings.samples, fast=True)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    head = demo_scene.add_head(folder)
    normal_image = next(
        n.image
        for n in head.active_material.node_tree.nodes
        if n.type == "TEX_IMAGE" and n.image.colorspace_settings.is_data
    )
    bpy.context.view_layer.objects.active = head
    head.select_set(True)
    if head.data.has_custom_normals:
        bpy.ops.mesh.customdata_custom_splitnormals_clear()
    bpy.ops.object.shade_smooth()
    for _ in range(settings.subdivide):
        modifier = head.modifiers.new("finer", "SUBSURF")
        modifier.levels = modifier.render_levels = 1
        bpy.ops.object.modifier_apply(modifier=modifier.name)
    sun = demo_scene.add_key_light(strength=math.pi)  # radiance 1 on a white surface facing it
    sun.data.angle = 0.0  # a hard light: ray casts are its exact shadows
    demo_scene.frame_camera(scene, [head], margin=1.05)
    camera = scene.camera
    # The face and skull, not the shoulders: the top 45 % of the bust (as report.head_study).
    z_min, z_max = (min(c[2] for c in head.bound_box), max(c[2] for c in head.bound_box))
    z_low = z_max - 0.45 * (z_max - z_min)
    camera.location.z = (z_low + z_max) / 2
    camera.data.ortho_scale = 1.02 * (z_max - z_low)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = head
    return scene, head, sun, normal_image


# ---------------------------------------------------------------------------------------------
# the mesh, its texels, visibility
# ---------------------------------------------------------------------------------------------


def corner_arrays(obj, mm_per_unit) -> dict:
    """Per-triangle-corner arrays of ``obj``'s mesh in world millimetres (``texture_truth.texels_from_mesh``'s
    input): positions, triangles, the active UV map, the shading normals and MikkTSpace tangents."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    mesh.calc_tangents(uvmap=mesh.uv_layers.active.name)
    n_tri, n_loops = len(mesh.loop_triangles), len(mesh.loops)
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    tri = np.empty(n_tri * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tri)
    loops = np.empty(n_tri * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    uv = np.empty(n_loops * 2)
    mesh.uv_layers.active.data.foreach_get("uv", uv)
    normals = np.empty(n_loops * 3)
    if hasattr(mesh, "corner_normals"):
        mesh.corner_normals.foreach_get("vector", normals)
    else:  # Blender before 4.1
        mesh.loops.foreach_get("normal", normals)
    tangents = np.empty(n_loops * 3)
    mesh.loops.foreach_get("tangent", tangents)
    signs = np.empty(n_loops)
    mesh.loops.foreach_get("bitangent_sign", signs)
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    linear = matrix[:3, :3]
    normal_matrix = np.linalg.inv(linear).T
    world = co.reshape(-1, 3) @ linear.T + matrix[:3, 3]
    loops = loops.reshape(-1, 3)
    corner_n = normals.reshape(-1, 3)[loops] @ normal_matrix.T
    corner_t = tangents.reshape(-1, 3)[loops] @ linear.T
    flip = -1.0 if np.linalg.det(linear) < 0 else 1.0
    return {
        "vertices": world * mm_per_unit,
        "triangles": tri.reshape(-1, 3),
        "corner_uv": uv.reshape(-1, 2)[loops],
        "corner_normals": corner_n,
        "corner_tangents": corner_t,
        "corner_signs": signs[loops] * flip,
        "polygons": [tuple(p.vertices) for p in mesh.polygons],
        "world": world,
    }


def bvh(arrays) -> BVHTree:
    """The mesh's triangles (as EEVEE draws them) in world units: hit indices are triangle indices."""
    return BVHTree.FromPolygons([tuple(v) for v in arrays["world"]], [tuple(t) for t in arrays["triangles"]])


def ray_visibility(tree, points_mm, normals, direction, mm_per_unit, which=None) -> np.ndarray:
    """1 where a ray from each point (moved RAY_OFFSET_MM along its normal and along ``direction``) towards
    ``direction`` (world, unit) hits nothing, else 0; only the points ``which`` (bool) are cast, the
    others are 1."""
    d = Vector(tuple(float(x) for x in direction))
    origins = (points_mm + RAY_OFFSET_MM * (normals + np.asarray(direction)[None, :])) / mm_per_unit
    visible = np.ones(len(points_mm))
    todo = np.flatnonzero(which) if which is not None else np.arange(len(points_mm))
    cast = tree.ray_cast
    for i in todo:
        if cast(Vector(origins[i]), d)[0] is not None:
            visible[i] = 0.0
    return visible


#: Rim directions (and the axis) a point's rays test first under a soft light: where all agree, the point is
#: taken as fully lit or fully shadowed, missing at most tt.rim_shortcut_error(12) = 0.4 % of the disc for a
#: straight occluder edge; elsewhere all ``samples`` directions are cast.
RIM_RAYS = 12


def soft_ray_visibility(tree, points_mm, normals, light, angle, samples, mm_per_unit, which=None,
                        rim=RIM_RAYS, shortcut=True) -> np.ndarray:
    """The fraction of a sun's disc (angular diameter ``angle``, radians, around the unit ``light``) each point
    sees: ray casts along ``samples`` directions spread over it (``tt.cone_directions``), each from the point
    moved RAY_OFFSET_MM along its normal and towards the light's centre.  Only the points ``which`` are cast
    (the others are 1).  A hard light (angle 0 or one sample) is :func:`ray_visibility`.  With ``shortcut``
    the rim test of RIM_RAYS comes first (its bound: ``tt.rim_shortcut_error``)."""
    light = np.asarray(light, dtype=np.float64)
    if angle <= 0.0 or samples <= 1:
        return ray_visibility(tree, points_mm, normals, light, mm_per_unit, which)
    directions = [Vector(tuple(d)) for d in tt.cone_directions(light, angle, samples)]
    ring = [Vector(tuple(d)) for d in tt.cone_rim(light, angle, rim)]
    origins = (points_mm + RAY_OFFSET_MM * (normals + light[None, :])) / mm_per_unit
    visible = np.ones(len(points_mm))
    todo = np.flatnonzero(which) if which is not None else np.arange(len(points_mm))
    cast = tree.ray_cast
    for i in todo:
        origin = Vector(origins[i])
        if shortcut:
            free = [cast(origin, d)[0] is None for d in ring]
            if all(free) or not any(free):
                visible[i] = 1.0 if free[0] else 0.0
                continue
        visible[i] = sum(cast(origin, d)[0] is None for d in directions) / len(directions)
    return visible


def camera_pixels(camera, points_world, size) -> np.ndarray:
    """(n, 2) pixel coordinates (x right, y up, pixel centres at i + 0.5) of world points in an
    orthographic square ``size`` frame of ``camera``."""
    inverse = np.array(camera.matrix_world.inverted(), dtype=np.float64)
    local = points_world @ inverse[:3, :3].T + inverse[:3, 3]
    scale = camera.data.ortho_scale
    return np.stack([(local[:, 0] / scale + 0.5) * size, (local[:, 1] / scale + 0.5) * size], axis=1)


@dataclass
class PixelPoints:
    """The surface point at each covered pixel centre of a square frame (the camera's first hit)."""

    covered: np.ndarray  # (H, W) bool
    index: np.ndarray  # (p,) flat pixel index
    face: np.ndarray
    bary: np.ndarray
    position_mm: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    sign: np.ndarray
    uv: np.ndarray


def pixel_points(tree, arrays, camera, size, mm_per_unit) -> PixelPoints:
    """Ray casts through the pixel centres of an orthographic ``camera``'s square ``size`` frame: where each
    hits the mesh, its triangle, barycentric weights and the interpolated position, smooth normal,
    tangent frame and UV there (what EEVEE's rasteriser interpolates at that pixel)."""
    matrix = np.array(camera.matrix_world, dtype=np.float64)
    scale = camera.data.ortho_scale
    centres = ((np.arange(size) + 0.5) / size - 0.5) * scale
    xs, ys = np.meshgrid(centres, centres)  # row 0 at the bottom, as rendered frames
    local = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    origins = local @ matrix[:3, :3].T + matrix[:3, 3]
    forward = Vector(tuple(-matrix[:3, 2]))
    faces = np.full(size * size, -1, dtype=np.int64)
    hits = np.zeros((size * size, 3))
    cast = tree.ray_cast
    for i in range(size * size):
        location, _, index, _ = cast(Vector(origins[i]), forward)
        if location is not None:
            faces[i] = index
            hits[i] = location
    covered = faces >= 0
    index = np.flatnonzero(covered)
    face = faces[index]
    p = arrays["world"][arrays["triangles"][face]]  # (p, 3, 3)
    q = hits[index]
    e1, e2, r = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], q - p[:, 0]
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    r1, r2 = (r * e1).sum(1), (r * e2).sum(1)
    det = d11 * d22 - d12 * d12
    b1 = (d22 * r1 - d12 * r2) / det
    b2 = (d11 * r2 - d12 * r1) / det
    bary = np.stack([1 - b1 - b2, b1, b2], axis=1)

    def interpolate(corner):
        return np.einsum("nk,nkc->nc", bary, np.asarray(corner, dtype=np.float64)[face])

    normal = interpolate(arrays["corner_normals"])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    sign = np.where(np.einsum("nk,nk->n", bary, arrays["corner_signs"][face]) < 0, -1.0, 1.0)
    return PixelPoints(
        covered.reshape(size, size),
        index,
        face,
        bary,
        q * mm_per_unit,
        normal,
        interpolate(arrays["corner_tangents"]),
        sign,
        interpolate(arrays["corner_uv"]),
    )


# ---------------------------------------------------------------------------------------------
# the penumbra: a line across the nose's shadow edge on the cheek
# ---------------------------------------------------------------------------------------------

#: The line crosses the edge this far below the nose tip (mm), where the nose's cast shadow lies on the
#: cheek; the edge's direction is fitted over rows within EDGE_ROWS_MM of it; the line runs LINE_MM either
#: side of the edge, a sample every LINE_STEP_MM; its visibility uses LINE_SAMPLES directions over the disc
#: (on a straight edge 512 spiral points are within 0.012 of the exact fraction: tests/test_texture_truth.py).
EDGE_BELOW_TIP_MM = 10.0
EDGE_ROWS_MM = 4.0
LINE_MM = 10.0
LINE_STEP_MM = 0.05
LINE_SAMPLES = 512
#: A surface "faces the light" on the line search where N_s.L is at least this (away from the terminator).
FACING_LIGHT = 0.2


def _camera_hits(tree, arrays, camera, image_xy, size, mm_per_unit):
    """Surface points (mm) and smooth normals where the orthographic ``camera``'s rays through the image
    points ``image_xy`` ((n, 2), pixels of a square ``size`` frame, x right, y up) hit the mesh; NaN rows miss."""
    matrix = np.array(camera.matrix_world, dtype=np.float64)
    scale = camera.data.ortho_scale
    local = np.column_stack([(image_xy / size - 0.5) * scale, np.zeros(len(image_xy))])
    origins = local @ matrix[:3, :3].T + matrix[:3, 3]
    forward = Vector(tuple(-matrix[:3, 2]))
    positions = np.full((len(image_xy), 3), np.nan)
    normals = np.full((len(image_xy), 3), np.nan)
    tri = arrays["triangles"]
    for i, origin in enumerate(origins):
        location, _, face, _ = tree.ray_cast(Vector(origin), forward)
        if location is None:
            continue
        p = arrays["world"][tri[face]]
        q = np.array(location)
        # Barycentric weights of q in its triangle: the smooth normal as the rasteriser interpolates it.
        e1, e2, r = p[1] - p[0], p[2] - p[0], q - p[0]
        d11, d12, d22, r1, r2 = e1 @ e1, e1 @ e2, e2 @ e2, r @ e1, r @ e2
        det = d11 * d22 - d12 * d12
        b1, b2 = (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det
        n = np.array([1 - b1 - b2, b1, b2]) @ arrays["corner_normals"][face]
        positions[i], normals[i] = q * mm_per_unit, n / np.linalg.norm(n)
    return positions, normals


def cheek_edge_line(tree, arrays, camera, pixels, light, size, mm_per_unit) -> dict | None:
    """A line across the outer edge of the nose's hard shadow on the cheek, perpendicular to it in the image.

    The nose tip is the pixel point nearest the camera.  In each image row within EDGE_ROWS_MM of
    EDGE_BELOW_TIP_MM below it, walking away from the nose (+x, the side the front-left key light throws the
    shadow to), the edge is the first pixel that is lit (facing the light and unblocked) after one that faces
    the light but is blocked (the hard shadow: the light's centre).  A straight line x = a + b y through
    those rows' edges gives the edge's direction; the line crosses it at the middle row, along the image
    normal (1, -b), from shadow to light, LINE_MM either side.  Returns {"image_xy" (fine pixels),
    "position_mm", "normal", "arc_mm" (arc length along the surface, from the line's start), "rows"} or None
    where no edge is found."""
    mm_per_px = camera.data.ortho_scale * mm_per_unit / size
    tip = int(np.argmin(pixels.position_mm[:, 1]))  # the camera looks along +Y
    tip_x, tip_y = pixels.index[tip] % size, pixels.index[tip] // size
    v = np.full(size * size, np.nan)
    facing = np.zeros(size * size, dtype=bool)
    facing[pixels.index] = pixels.normal @ light >= FACING_LIGHT
    v[pixels.index] = ray_visibility(tree, pixels.position_mm, pixels.normal, light, mm_per_unit,
                                     facing[pixels.index])
    v, facing = v.reshape(size, size), facing.reshape(size, size)
    middle = tip_y - int(round(EDGE_BELOW_TIP_MM / mm_per_px))
    half = max(1, int(round(EDGE_ROWS_MM / mm_per_px)))
    rows = []
    for y in range(middle - half, middle + half + 1):
        shadowed = False
        for x in range(tip_x, min(size, tip_x + int(60.0 / mm_per_px))):
            if facing[y, x] and v[y, x] == 0.0:
                shadowed = True
            elif shadowed and facing[y, x] and v[y, x] == 1.0:
                rows.append((x, y))  # the edge between pixel x - 1 and x
                break
    if len(rows) < 3:
        return None
    xs, ys = np.array(rows, dtype=np.float64).T
    b, a = np.polyfit(ys + 0.5, xs, 1)
    normal = np.array([1.0, -b]) / math.hypot(1.0, b)
    centre = np.array([a + b * (middle + 0.5), middle + 0.5])
    steps = np.arange(-LINE_MM, LINE_MM + 1e-9, LINE_STEP_MM) / mm_per_px
    image_xy = centre[None, :] + steps[:, None] * normal[None, :]
    position, normals = _camera_hits(tree, arrays, camera, image_xy, size, mm_per_unit)
    keep = np.isfinite(position).all(axis=1)
    position, normals, image_xy = position[keep], normals[keep], image_xy[keep]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(position, axis=0), axis=1))])
    return {"image_xy": image_xy, "position_mm": position, "normal": normals, "arc_mm": arc,
            "rows": len(rows), "mm_per_px": mm_per_px}


def _bilinear(frame, image_xy):
    """``frame`` (H, W) read bilinearly at image points (pixel units, centres at i + 0.5), NaN-aware: NaN
    where any of the four pixels is NaN."""
    h, w = frame.shape
    x = np.clip(image_xy[:, 0] - 0.5, 0, w - 1.000001)
    y = np.clip(image_xy[:, 1] - 0.5, 0, h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((1 - fx) * (1 - fy) * frame[y0, x0] + fx * (1 - fy) * frame[y0, x0 + 1]
            + (1 - fx) * fy * frame[y0 + 1, x0] + fx * fy * frame[y0 + 1, x0 + 1])


def line_penumbra(tree, line, light, angle, mm_per_unit, samples=LINE_SAMPLES, v_pixels=None) -> dict:
    """The 10-90 % width (mm along the surface) of the light's fractional visibility along ``line``
    (``cheek_edge_line``), from ray casts over the disc (no rim shortcut), and of EEVEE's visibility frame
    ``v_pixels`` read bilinearly on the same line when given."""
    v = soft_ray_visibility(tree, line["position_mm"], line["normal"], light, angle, samples, mm_per_unit,
                            shortcut=False)
    out = {"truth": tt.width_10_90(line["arc_mm"], v), "truth_profile": v}
    if v_pixels is not None:
        e = _bilinear(v_pixels, line["image_xy"])
        ok = np.isfinite(e)
        out["eevee"] = tt.width_10_90(line["arc_mm"][ok], e[ok])
        out["eevee_profile"] = e
    return out


# ---------------------------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------------------------


def render_with(scene, obj, material, transparent=False) -> np.ndarray:
    previous = obj.material_slots[0].material
    obj.material_slots[0].material = material
    scene.render.film_transparent = transparent
    try:
        return render.render_pixels(scene).astype(np.float64)
    finally:
        scene.render.film_transparent = False
        obj.material_slots[0].material = previous


def eevee_visibility(scene, obj, sun):
    """EEVEE's shadowing of the key light per fine pixel: Diffuse BSDF frames with its shadows on / off,
    their ratio, NaN where the unshadowed frame is below EEVEE_MIN_NDOTL; the unshadowed frame; its alpha."""
    material = references.diffuse_material("tt diffuse")
    lit = render_with(scene, obj, material)[..., 0]
    sun.data.use_shadow = False
    try:
        unshadowed = render_with(scene, obj, material, transparent=True)
    finally:
        sun.data.use_shadow = True
    alpha, unshadowed = unshadowed[..., 3], unshadowed[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(
            unshadowed >= EEVEE_MIN_NDOTL,
            np.clip(lit / np.where(unshadowed > 0, unshadowed, 1.0), 0, 1),
            np.nan,
        )
    return v, unshadowed, alpha


def head_masks(covered, factor):
    """Compared pixels: every fine pixel covered, one compared pixel in from the silhouette."""
    full = tt.box_down(covered.astype(np.float64), factor) > 0.9999
    mask = full.copy()
    mask[1:] &= full[:-1]
    mask[:-1] &= full[1:]
    mask[:, 1:] &= full[:, :-1]
    mask[:, :-1] &= full[:, 1:]
    return mask


# ---------------------------------------------------------------------------------------------
# the truth at one texture resolution
# ---------------------------------------------------------------------------------------------


@dataclass
class Truth:
    size: int
    texels: int  # source texels of the layout (within reach of the pixels)
    samples: int  # irradiance samples (sub-texels)
    frames: dict = field(default_factory=dict)  # name -> compared frame (frame, frame, 3)
    seconds: dict = field(default_factory=dict)


def _near(points_mm, targets_mm, reach):
    """Bool (n,): points within about ``reach`` mm (at least, at most twice) of some target (voxel test)."""
    keys = np.floor(points_mm / reach).astype(np.int64)
    tkeys = np.unique(np.floor(targets_mm / reach).astype(np.int64), axis=0)
    shifts = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)])
    near = np.unique((tkeys[:, None, :] + shifts[None, :, :]).reshape(-1, 3), axis=0)
    lo = np.minimum(keys.min(axis=0), near.min(axis=0))
    dims = np.maximum(keys.max(axis=0), near.max(axis=0)) - lo + 1

    def flat(k):
        return ((k[:, 0] - lo[0]) * dims[1] + (k[:, 1] - lo[1])) * dims[2] + (k[:, 2] - lo[2])

    return np.isin(flat(keys), flat(near))


def truth_frames(
    arrays,
    tree,
    normal_pixels,
    size,
    light,
    camera,
    pixels,
    v_pixels,
    settings,
    mm_per_unit,
    full=True,
    log=print,
) -> Truth:
    """The texture-space truth from a ``size`` layout of texels, evaluated at every fine pixel's surface point
    (``pixels``, a PixelPoints) and box-filtered down to the compared frame.

    Frames (each (frame, frame, 3)): ``truth_eevee`` / ``truth_ray`` (the diffused irradiance with EEVEE's /
    ray-cast visibility); with ``full`` also ``irradiance_eevee`` / ``irradiance_ray`` (undiffused, at the
    pixel), ``truth_smooth`` / ``irradiance_smooth`` (the smooth normal, EEVEE's visibility: no normal
    map), ``visibility_ray`` / ``visibility_eevee`` (the visibilities diffused, for the unshadowed
    mask) and ``lambert_smooth`` (saturate(N_s.L), undiffused and unshadowed: the pipeline check)."""
    seconds = {}
    start = time.perf_counter()
    reach = tt.CUTOFF_SIGMAS * math.sqrt(float(max(tt.DEON_SKIN.variance_array))) + 1.0
    k = settings.subsamples
    texels = tt.texels_from_mesh(
        arrays["vertices"],
        arrays["triangles"],
        arrays["corner_uv"],
        arrays["corner_normals"],
        arrays["corner_tangents"],
        arrays["corner_signs"],
        size * k,
        keep=lambda p: _near(p, pixels.position_mm, reach),
    )
    fine = pixels.covered.shape[0]

    def detailed(points):
        encoded = tt.sample_texture(normal_pixels, points.uv)
        return tt.decode_tangent_normals(encoded, points.normal, points.tangent, points.sign)

    t_detail, p_detail = detailed(texels), detailed(pixels)
    seconds["texels"] = time.perf_counter() - start
    start = time.perf_counter()

    def irradiance(points, detail, v_measured):
        """Columns at ``points``: lit detailed, lit smooth, ray-cast and EEVEE visibility."""
        n_light = points.normal @ light
        lit_detail = np.maximum(detail @ light, 0.0)
        cast = (n_light > 0) | (lit_detail > 0)
        v_ray = soft_ray_visibility(tree, points.position_mm, points.normal, light, settings.light_angle,
                                    settings.light_samples, mm_per_unit, cast)
        v_eevee = v_ray.copy()
        usable = np.isfinite(v_measured) & (n_light >= EEVEE_MIN_NDOTL)
        v_eevee[usable] = v_measured[usable]
        return n_light, lit_detail, v_ray, v_eevee

    # EEVEE's visibility for a texel: at the pixel it is seen in, when the camera sees it, facing.
    towards_camera = np.array(camera.matrix_world.col[2][:3])
    pix = camera_pixels(camera, texels.position_mm / mm_per_unit, fine)
    inside = (pix >= 0).all(axis=1) & (pix < fine).all(axis=1)
    facing = texels.normal @ towards_camera
    seen = inside & (facing >= EEVEE_MIN_FACING)
    seen &= ray_visibility(tree, texels.position_mm, texels.normal, towards_camera, mm_per_unit, seen) > 0
    t_measured = np.full(len(texels), np.nan)
    px = np.clip(np.floor(pix[seen]).astype(np.int64), 0, fine - 1)
    t_measured[seen] = v_pixels[px[:, 1], px[:, 0]]
    p_measured = v_pixels.reshape(-1)[pixels.index]
    t_cols = irradiance(texels, t_detail, t_measured)
    p_cols = irradiance(pixels, p_detail, p_measured)
    seconds["visibility"] = time.perf_counter() - start

    def columns(cols):
        n_light, lit_detail, v_ray, v_eevee = cols
        out = {"eevee": lit_detail * v_eevee, "ray": lit_detail * v_ray}
        if full:
            out.update(
                {
                    "smooth": np.maximum(n_light, 0.0) * v_eevee,
                    "vis_ray": np.where(n_light > 0, v_ray, 1.0),
                    "vis_eevee": np.where(n_light > 0, v_eevee, 1.0),
                    "lit": lit_detail,
                }
            )
        return out

    t_values, p_values = columns(t_cols), columns(p_cols)
    names = list(t_values)
    # The sources: the texels of the ``size`` layout, each with its k x k sub-texels' mean irradiance.
    src_position, src_area, src_values, _ = tt.aggregate(
        texels, np.stack([t_values[n] for n in names], axis=1), k
    )
    spacing = math.sqrt(float(np.median(src_area)))
    start = time.perf_counter()
    diffused, stats = tt.point_diffusion(
        src_position,
        src_area,
        src_values,
        target_points=pixels.position_mm,
        target_values=np.stack([p_values[n] for n in names], axis=1),
        return_stats=True,
    )
    seconds["diffusion"] = time.perf_counter() - start
    log(
        f"  truth {size}^2: {len(src_area):,} texels within reach ({spacing:.2f} mm apart, {k}x{k} samples "
        f"each), {len(pixels.index):,} pixel points; diffusion {seconds['diffusion']:.1f} s"
    )
    per_pixel = {f"truth_{n}": diffused[:, i, :] for i, n in enumerate(names)}
    if full:
        per_pixel["visibility_ray"] = per_pixel.pop("truth_vis_ray")
        per_pixel["visibility_eevee"] = per_pixel.pop("truth_vis_eevee")
        for name in ("eevee", "ray", "smooth"):
            per_pixel[f"irradiance_{name}"] = np.repeat(p_values[name][:, None], 3, axis=1)
        per_pixel["lambert_smooth"] = np.repeat(np.maximum(p_cols[0], 0.0)[:, None], 3, axis=1)
        per_pixel["lambert_detail"] = np.repeat(p_cols[1][:, None], 3, axis=1)
        # A look whose shadows scatter exactly as the truth's: saturate(N_detail.L) x S, S per channel the
        # shadowed over the unshadowed diffused irradiance (Lambert with a perfect shadow-scattering factor).
        lit = per_pixel.pop("truth_lit")
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(lit > 1e-6, per_pixel["truth_eevee"] / np.where(lit > 1e-6, lit, 1.0), 0.0)
        per_pixel["shadow_twin"] = p_cols[1][:, None] * np.clip(factor, 0.0, 1.0)
    frames = {}
    for name, values in per_pixel.items():
        frame = np.zeros((fine * fine, 3))
        frame[pixels.index] = values
        frames[name] = tt.box_down(frame.reshape(fine, fine, 3), settings.supersample)
    return Truth(
        size,
        len(src_area),
        len(texels),
        frames,
        {**seconds, "passes": stats["passes"], "spacing_mm": spacing},
    )


# ---------------------------------------------------------------------------------------------
# the looks
# ---------------------------------------------------------------------------------------------


def _with_normals_record(head, mode):
    """Context for applying a look: the bake record with its softened normals hidden when ``mode`` is
    "blend" (the material then blends the detailed and smooth normals per channel)."""

    class _Ctx:
        def __enter__(self):
            self.saved = head.get(bake.BAKE_KEY)
            if mode == "blend" and self.saved:
                record = json.loads(self.saved)
                record["normal_images"] = []
                head[bake.BAKE_KEY] = json.dumps(record)

        def __exit__(self, *exc):
            if self.saved is not None:
                head[bake.BAKE_KEY] = self.saved

    return _Ctx()


def look_material(look, scene, head, sun, bases, normal_image, mm, settings, constant_curvature):
    spec = LOOKS[look]
    if spec.model is None:
        return _subsurface_material(f"tt {look}", mm, normal_image)
    if spec.model == "DIFFUSE":
        return references.diffuse_material(f"tt {look}", normal_image if spec.base == "normal" else None)
    options = {"light": sun, "lut_size": settings.lut_size, **spec.options}
    if spec.curvature == "constant":
        options["curvature_per_mm"] = constant_curvature
    inputs = dict(spec.inputs)
    if settings.penumbra_width_mm is not None:  # the shadow-edge LUT's penumbra (mm), where a look has it
        inputs.setdefault("Penumbra Width", settings.penumbra_width_mm)
    with _with_normals_record(head, spec.normals):
        material = _skin_look(
            head, scene, bases[spec.base], spec.model, spec.overrides, inputs, **options
        )
    copy = material.copy()
    copy.name = f"tt {look}"
    head.material_slots[0].material = bases[spec.base]
    return copy


def _cycles(scene, head, material, samples_list, factor):
    """{samples: (compared frame, seconds)} of Cycles renders at the fine size, box-filtered."""
    eevee = (scene.render.engine, scene.eevee.taa_render_samples)
    out = {}
    previous = head.material_slots[0].material
    head.material_slots[0].material = material
    try:
        for samples in samples_list:
            references.configure_cycles(scene, samples, seed=samples)
            pixels, seconds = references.render_seconds(scene)
            out[samples] = (tt.box_down(pixels[..., :3].astype(np.float64), factor), seconds)
    finally:
        scene.render.engine = eevee[0]
        scene.eevee.taa_render_samples = eevee[1]
        head.material_slots[0].material = previous
    return out


def time_looks(scene, head, materials, repeats):
    """Median EEVEE frame time per material at the scene's resolution, renders interleaved round by round
    (each material has been rendered once already: its shaders are compiled)."""
    previous = head.material_slots[0].material
    times = {name: [] for name in materials}
    try:
        for _ in range(repeats):
            for name, material in materials.items():
                head.material_slots[0].material = material
                start = time.perf_counter()
                render.render_pixels(scene)
                times[name].append(time.perf_counter() - start)
    finally:
        head.material_slots[0].material = previous
    return {name: statistics.median(t) for name, t in times.items()}


# ---------------------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------------------


def study(folder: Path, settings: Settings | None = None, out: Path | None = None, log=print) -> dict | None:
    """Every look of LOOKS on the scanned head with its normal map against the texture-space truth; None when
    the head is absent.  Returns ``measure``'s dict."""
    settings = settings or Settings()
    if not (Path(folder) / "LeePerrySmith.glb").is_file():
        return None
    clock = time.perf_counter()
    scene, head, sun, normal_image = build_scene(Path(folder), settings)
    return measure(
        scene,
        head,
        sun,
        normal_image,
        settings,
        demo_scene.HEAD_MM_PER_UNIT,
        out=out,
        log=log,
        seconds={"scene": time.perf_counter() - clock},
        clock=clock,
    )


#: The soft-light study's looks: every EEVEE look with the normal map (Cycles, the diagnostics without the
#: normal map and the old bake's normals are left out: see docs/texture_truth.md, "A soft key light").
SOFT_LOOKS = (
    "lambert",
    LAMBERT_PATH,
    "wrap",
    "pre_integrated_constant_curvature",
    "pre_integrated_single_normal",
    "pre_integrated_blended_normals",
    "pre_integrated_baked_normals",
    "pre_integrated_baked_normals_shadow_scatter",
    "pre_integrated_sphere_lut",
    "eevee_principled_subsurface",
)
#: At 2 or more shadow rays the plan turns the shadow-edge LUT on: the default look is then this row (the
#: baked curvature and per-channel normals, shadow-edge scattering on); the same with it forced off is
#: ``pre_integrated_baked_normals``.
SOFT_DEFAULT = "pre_integrated_baked_normals_shadow_scatter"
SOFT_LUT_OFF = "pre_integrated_baked_normals"
#: The first guess of the sun's angle for a penumbra: the geometric 10-90 % width of a disc over a straight
#: edge, 2 x 0.687 h tan(theta / 2) ~ 0.687 h theta (tests/test_texture_truth.py), at h = the nose's 25 mm.
_GUESS_H_MM = 25.0
_DISC_10_90 = 0.687


def calibrate_angle(tree, line, light, target_mm, mm_per_unit, tolerance=0.03, tries=5, log=print):
    """The sun's angular diameter (radians) whose fractional visibility on ``line`` has a 10-90 % width within
    ``tolerance`` (relative) of ``target_mm``: the width grows in proportion to the angle, so each try scales
    the angle by target / measured.  Returns (angle, the measured width dict)."""
    angle = target_mm / (_DISC_10_90 * _GUESS_H_MM)
    for _ in range(tries):
        width = line_penumbra(tree, line, light, angle, mm_per_unit)["truth"]
        log(f"  angle {math.degrees(angle):.3f} deg: penumbra {width['width']:.3f} mm")
        if not np.isfinite(width["width"]) or width["width"] <= 0:
            raise RuntimeError(f"no penumbra on the cheek's edge line at {math.degrees(angle):.3f} deg")
        if abs(width["width"] / target_mm - 1.0) <= tolerance:
            return angle, width
        angle *= target_mm / width["width"]
    return angle, line_penumbra(tree, line, light, angle, mm_per_unit)["truth"]


def soft_study(folder: Path, settings: Settings | None = None, penumbrae=(1.0, 2.0, 5.0), shadow_rays=4,
               out: Path | None = None, log=print) -> dict | None:
    """The head study under a soft key light, once per penumbra width (mm, 10-90 %, on the cheek's edge line:
    ``cheek_edge_line``; 0 is the hard light at one shadow ray): the sun's angle calibrated on the truth's
    fractional visibility, EEVEE at ``shadow_rays``, the skin material's Penumbra Width from EEVEE's own
    penumbra on that line.  One scene and one bake for all.  Returns {"line", "runs": {width: measure()'s
    dict, with "calibration"}} or None when the head is absent; frames go to out / "penumbra_<w>mm"."""
    settings = replace(settings or Settings(), looks=(settings.looks if settings and settings.looks else SOFT_LOOKS))
    if not (Path(folder) / "LeePerrySmith.glb").is_file():
        return None
    clock = time.perf_counter()
    scene, head, sun, normal_image = build_scene(Path(folder), settings)
    mm = demo_scene.HEAD_MM_PER_UNIT
    fine = settings.frame * settings.supersample
    arrays = corner_arrays(head, mm)
    tree = bvh(arrays)
    pixels = pixel_points(tree, arrays, scene.camera, fine, mm)
    light = np.array(sun.matrix_world.col[2][:3], dtype=np.float64)
    light /= np.linalg.norm(light)
    line = cheek_edge_line(tree, arrays, scene.camera, pixels, light, fine, mm)
    if line is None:
        raise RuntimeError("no edge of the nose's shadow found on the cheek")
    log(f"edge line: {len(line['arc_mm'])} points, {line['arc_mm'][-1]:.1f} mm along the surface, "
        f"edge fitted over {line['rows']} rows; scene {time.perf_counter() - clock:.1f} s")
    runs, curvature = {}, None
    for target in penumbrae:
        start = time.perf_counter()
        if target > 0:
            angle, width = calibrate_angle(tree, line, light, target, mm, log=log)
            run = replace(settings, light_angle=angle, shadow_rays=shadow_rays, penumbra_width_mm=None)
        else:
            angle, width = 0.0, None
            run = replace(settings, light_angle=0.0, shadow_rays=1, penumbra_width_mm=None)
        log(f"penumbra {target:g} mm: sun angle {math.degrees(angle):.3f} deg, {run.shadow_rays} shadow rays")
        result = measure(scene, head, sun, normal_image, run, mm,
                         out=None if out is None else Path(out) / f"penumbra_{target:g}mm", log=log,
                         baked_curvature=curvature, edge_line=line if target > 0 else None)
        curvature = result["constant_curvature_per_mm"]
        result["calibration"] = {"target_mm": target, "angle": angle, "width": width,
                                 "seconds": time.perf_counter() - start}
        runs[target] = result
    centre = line["image_xy"][np.argmin(np.abs(line["arc_mm"] - 0.5 * line["arc_mm"][-1]))]
    return {"line": {"centre_fine_px": [float(c) for c in centre], "points": len(line["arc_mm"]),
                     "length_mm": float(line["arc_mm"][-1]), "rows": line["rows"],
                     "mm_per_fine_px": line["mm_per_px"]},
            "runs": runs, "seconds": time.perf_counter() - clock}


def soft_markdown(result, command) -> str:
    """The soft-light study as Markdown: the light per penumbra, then look x penumbra near-shadow and head RMSE,
    the floor, the goal and what the shadow-edge LUT gains."""
    runs = result["runs"]
    widths = list(runs)
    first = runs[widths[0]]
    s = first["settings"]
    lines = [
        f"Generated by `{command}`: {s['frame']}x{s['frame']} compared pixels at {s['supersample']}x, EEVEE "
        f"{s['samples']} samples, truth on a {s['texture']}x{s['texture']} layout; the edge line crosses the "
        f"nose's shadow on the cheek ({result['line']['length_mm']:.1f} mm along the surface).",
        "",
        "| penumbra asked (mm) | sun angle (deg) | shadow rays | truth's 10-90 % (mm) | EEVEE's 10-90 % (mm) | "
        "Penumbra Width (mm) | near-shadow pixels | truth's visibility noise near shadows (RMSE / max) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for w, r in runs.items():
        p, n = r.get("penumbra"), r.get("visibility_noise")
        truth = "-" if not p else f"{p['truth']['width']:.2f}"
        eevee = "-" if not p else f"{p['eevee']['width']:.2f}"
        width = "-" if r["light"]["penumbra_width_mm"] is None else f"{r['light']['penumbra_width_mm']:.2f}"
        noise = "-" if not n else (f"{n['rmse']:.4f} / {n['max']:.3f} ({n['samples']} vs {n['reference_samples']} "
                                   f"directions, {n['points']} points)")
        lines.append(f"| {'hard' if w == 0 else f'{w:g}'} | {math.degrees(r['light']['angle']):.3f} | "
                     f"{r['light']['shadow_rays']} | {truth} | {eevee} | {width} | {r['terms']['pixels']['edge']:,} | "
                     f"{noise} |")
    lines += ["", "RMSE near shadows / over the head, against the truth with EEVEE's visibility:", "",
              "| look | " + " | ".join(f"{'hard' if w == 0 else f'{w:g} mm'}" for w in widths) + " |",
              "| --- | " + " | ".join("---" for _ in widths) + " |"]
    lines.append("| *floor (the skin material's Lambert against the undiffused irradiance)* | " + " | ".join(
        f"{r['floors']['edge']['rmse']:.4f} / {r['floors']['eevee_head']['rmse']:.4f}" for r in runs.values()) + " |")
    lines.append("| *the truth's own change at half its layout (near shadows / head)* | " + " | ".join(
        (lambda c: f"{c['edge']['rmse']:.4f} / {c['head']['rmse']:.4f}" if c else "-")(
            next((row for row in r["convergence"]), None)) for r in runs.values()) + " |")
    for look in first["rows"]:
        cells = []
        for r in runs.values():
            region = r["terms"]["regions"].get(look)
            cells.append("-" if region is None else
                         f"{region['edge']['rmse']:.4f} / {r['rows'][look]['eevee_head']['rmse']:.4f}")
        name = _label(look) + (" (the default at 2+ shadow rays)" if look == SOFT_DEFAULT else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "The goal near shadows (the default look at most half of Lambert's error above the floor there; "
              "Lambert: the skin material at Wrap 0) and the shadow-edge LUT's gain (its RMSE off minus on):", "",
              "| penumbra | floor | Lambert above it | default above it | ratio | goal | LUT gain near shadows | "
              "LUT gain, head |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for w, r in runs.items():
        g = soft_goal(r)
        if g is None:
            continue
        lines.append(f"| {'hard' if w == 0 else f'{w:g} mm'} | {g['floor']:.4f} | {g['lambert_above']:.4f} | "
                     f"{g['default_above']:.4f} | {g['ratio']:.2f} | {'met' if g['met'] else 'NOT met'} | "
                     f"{g['lut_gain_edge']:+.4f} | {g['lut_gain_head']:+.4f} |")
    lines.append("")
    lines.append("- seconds: " + ", ".join(f"{'hard' if w == 0 else f'{w:g} mm'} {r['calibration']['seconds']:.0f}"
                                            for w, r in runs.items()) + f"; total {result['seconds']:.0f}")
    return "\n".join(lines) + "\n"


def soft_cheek_figure(out: Path, result, path: Path, width: float = 2.0, crop: int = 48) -> Path:
    """The cheek under the nose's shadow at the ``width`` mm penumbra: the truth (EEVEE's visibility), the default
    look with the shadow-edge LUT, the same without it, and the skin material's Lambert, each ``crop`` compared
    pixels square around the edge line's middle, with their red error (look - truth, -0.05 to 0.05 linear)
    below; from the frames ``soft_study`` saved under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = result["runs"][width]
    folder = Path(out) / f"penumbra_{width:g}mm"
    factor = run["settings"]["supersample"]
    cx, cy = (int(c / factor) for c in result["line"]["centre_fine_px"])
    size = run["settings"]["frame"]
    x0, y0 = min(max(cx - crop // 2, 0), size - crop), min(max(cy - crop // 2, 0), size - crop)
    window = (slice(y0, y0 + crop), slice(x0, x0 + crop))
    truth = np.load(folder / f"truth_eevee_{run['settings']['texture']}.npy")[window]
    panels = [("truth (EEVEE's soft shadow, diffused)", truth)]
    for look, label in ((SOFT_DEFAULT, "default: shadow-edge LUT on"), (SOFT_LUT_OFF, "shadow-edge LUT off"),
                        (LAMBERT_PATH, "Lambert (skin material, Wrap 0)")):
        panels.append((label, np.load(folder / f"frame_{look}.npy")[window]))
    mm_px = result["line"]["mm_per_fine_px"] * factor
    figure, axes = plt.subplots(2, 4, figsize=(10, 5.4), dpi=100)
    for column, (label, frame) in enumerate(panels):
        srgb = np.where(frame <= 0.0031308, 12.92 * frame, 1.055 * np.power(np.clip(frame, 0, 1), 1 / 2.4) - 0.055)
        axes[0, column].imshow(np.flipud(np.clip(srgb, 0, 1)), interpolation="nearest")
        axes[0, column].set_title(label, fontsize=8)
        if column:
            shown = axes[1, column].imshow(np.flipud(frame[..., 0] - truth[..., 0]), cmap="RdBu_r", vmin=-0.05,
                                           vmax=0.05, interpolation="nearest")
            rmse = float(np.sqrt(np.mean((frame - truth) ** 2)))
            axes[1, column].set_title(f"red - truth; RMSE here {rmse:.4f}", fontsize=8)
        for row in (0, 1):
            axes[row, column].set_xticks([])
            axes[row, column].set_yticks([])
    axes[1, 0].axis("off")
    axes[1, 0].text(0, 0.5, f"penumbra {width:g} mm (10-90 %, the light's\nvisibility across the edge),\n"
                    f"{crop} px = {crop * mm_px:.0f} mm, {mm_px:.2f} mm a pixel", fontsize=8)
    figure.colorbar(shown, ax=axes[1, 1:], fraction=0.02, pad=0.02)
    path = Path(path)
    figure.savefig(path, bbox_inches="tight")
    plt.close(figure)
    return path


def soft_goal(run) -> dict | None:
    """Near shadows: the floor, Lambert's (LAMBERT_PATH) and the default's (SOFT_DEFAULT) RMSE above it, their
    ratio (the goal: <= 1/2) and the shadow-edge LUT's gain (SOFT_LUT_OFF's RMSE minus SOFT_DEFAULT's)."""
    regions = run["terms"]["regions"]
    if any(k not in regions for k in (LAMBERT_PATH, SOFT_DEFAULT, SOFT_LUT_OFF)) or "edge" not in run["floors"]:
        return None
    floor = run["floors"]["edge"]["rmse"]
    lam = regions[LAMBERT_PATH]["edge"]["rmse"] - floor
    default = regions[SOFT_DEFAULT]["edge"]["rmse"] - floor
    rows = run["rows"]
    return {"floor": floor, "lambert_above": lam, "default_above": default,
            "ratio": default / lam if lam > 0 else float("nan"), "met": default <= 0.5 * lam,
            "lut_gain_edge": regions[SOFT_LUT_OFF]["edge"]["rmse"] - regions[SOFT_DEFAULT]["edge"]["rmse"],
            "lut_gain_head": rows[SOFT_LUT_OFF]["eevee_head"]["rmse"] - rows[SOFT_DEFAULT]["eevee_head"]["rmse"]}


def _normal_pixels(image):
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(height, width, 4)[..., :3]


def measure(
    scene, obj, sun, normal_image, settings: Settings, mm, *, out=None, log=print, seconds=None, clock=None,
    baked_curvature=None, edge_line=None,
) -> dict:
    """The looks of ``settings.looks`` on ``obj`` (a mesh with UVs, lit by the sun ``sun``, seen by the scene's
    orthographic camera, square frames) with the tangent-space ``normal_image`` against the truth.

    Returns a JSON-ready dict: ``rows`` {look: {"eevee_head", "ray_unshadowed", "ray_head": errors,
    "time_ratio", "seconds"}}, ``floors``, ``diffusion``, ``convergence`` (and ``convergence_ray``),
    ``terms``, ``pipeline_check``, ``cycles``, ``pixels``, ``truths``, ``seconds``, and ``penumbra`` (the
    10-90 % widths on ``edge_line``, a ``cheek_edge_line``, when given).

    The sun gets ``settings.light_angle`` and the scene ``settings.shadow_rays``.  ``baked_curvature`` (the
    bake's median, 1/mm) says ``obj`` is baked already: no second bake."""
    clock = clock or time.perf_counter()
    seconds = dict(seconds or {})
    sun.data.angle = settings.light_angle
    if hasattr(scene.eevee, "shadow_ray_count"):
        scene.eevee.shadow_ray_count = settings.shadow_rays
    looks = list(settings.looks or LOOKS)
    factor = settings.supersample
    light = np.array(sun.matrix_world.col[2][:3], dtype=np.float64)
    light /= np.linalg.norm(light)
    bases = {"normal": _white("tt white normal map", normal_image), "smooth": _white("tt white")}
    if not obj.material_slots:
        obj.data.materials.append(bases["normal"])
    obj.material_slots[0].material = bases["normal"]
    constant_curvature = baked_curvature
    if constant_curvature is None and any(
        LOOKS[look].curvature for look in looks
    ):  # a pre-integrated look: bake curvature and softened normals
        start = time.perf_counter()
        baked = bake.bake(
            obj,
            bake.BakeSettings(size=settings.bake_size, mm_per_unit=mm, maps=("curvature", "normals")),
            scene,
        )
        constant_curvature = float(baked.curvature_stats.get("p50", 1.0 / 40.0))
        seconds["bake"] = time.perf_counter() - start
        log(f"baked in {seconds['bake']:.1f} s (median curvature {constant_curvature:.4f} /mm)")

    start = time.perf_counter()
    v_pixels, unshadowed_pixels, alpha = eevee_visibility(scene, obj, sun)
    seconds["visibility_frames"] = time.perf_counter() - start
    start = time.perf_counter()
    arrays = corner_arrays(obj, mm)
    tree = bvh(arrays)
    pixels = pixel_points(tree, arrays, scene.camera, settings.frame * factor, mm)
    mask = head_masks(pixels.covered & (alpha > 0.999), factor)
    normal_pixels = _normal_pixels(normal_image)
    seconds["mesh_and_pixels"] = time.perf_counter() - start
    penumbra = None
    if edge_line is not None:
        measured = line_penumbra(tree, edge_line, light, settings.light_angle, mm,
                                 v_pixels=v_pixels)
        penumbra = {"angle": settings.light_angle, "truth": measured["truth"], "eevee": measured["eevee"]}
        if settings.penumbra_width_mm is None and np.isfinite(measured["eevee"]["width"]):
            # The material's Penumbra Width is a smoothstep's full width: its 10-90 % is SMOOTHSTEP_10_90 of it.
            settings = replace(settings, penumbra_width_mm=measured["eevee"]["width"] / SMOOTHSTEP_10_90)
        penumbra["material_width_mm"] = settings.penumbra_width_mm
        log(f"  penumbra on the cheek: truth {measured['truth']['width']:.2f} mm, EEVEE "
            f"{measured['eevee']['width']:.2f} mm (10-90 %); the material's Penumbra Width "
            f"{settings.penumbra_width_mm}")
    truths = {}
    for size in sorted({settings.texture, *settings.convergence}):
        truths[size] = truth_frames(
            arrays,
            tree,
            normal_pixels,
            size,
            light,
            scene.camera,
            pixels,
            v_pixels,
            settings,
            mm,
            full=size == settings.texture,
            log=log,
        )
    truth = truths[settings.texture].frames
    seconds["truth"] = sum(
        t.seconds["texels"] + t.seconds["visibility"] + t.seconds["diffusion"] for t in truths.values()
    )
    unshadowed = (
        mask
        & (truth["visibility_ray"].min(axis=2) >= UNSHADOWED)
        & (truth["visibility_eevee"].min(axis=2) >= UNSHADOWED)
    )
    noise = None
    if settings.light_angle > 0.0 and settings.light_samples > 1:
        noise = visibility_noise(tree, pixels, np.kron(mask & ~unshadowed, np.ones((factor, factor), bool)),
                                 light, settings.light_angle, settings.light_samples, mm)
        log(f"  the truth's visibility near shadows, {settings.light_samples} directions against "
            f"{noise['reference_samples']}: RMSE {noise['rmse']:.4f}, max {noise['max']:.3f} "
            f"({noise['points']} points); the rim shortcut changes {noise['shortcut_changed']} of them")
    # The pipeline check: EEVEE's unshadowed Diffuse frame against saturate(N_s.L) at the pixels' points.
    check = tt.frame_errors(
        np.repeat(tt.box_down(unshadowed_pixels, factor)[..., None], 3, axis=2), truth["lambert_smooth"], mask
    )

    frames, materials, cycles = render_looks(
        scene,
        obj,
        sun,
        bases,
        normal_image,
        mm,
        settings,
        looks,
        constant_curvature,
        truth,
        mask,
        seconds,
        log,
        arrays,
        normal_pixels,
    )
    start = time.perf_counter()
    timed = {k: v for k, v in materials.items() if k not in DIAGNOSTIC}
    frame_seconds = time_looks(scene, obj, timed, settings.repeats) if settings.repeats else {}
    seconds["timing"] = time.perf_counter() - start

    finest = max(truths)
    rows = {}
    for look, frame in frames.items():
        diagnostic = look in DIAGNOSTIC
        rows[look] = {
            "eevee_head_finest": None
            if diagnostic or finest == settings.texture
            else tt.frame_errors(frame, truths[finest].frames["truth_eevee"], mask),
            "eevee_head": tt.frame_errors(
                frame, truth["truth_smooth" if diagnostic else "truth_eevee"], mask
            ),
            "ray_unshadowed": tt.frame_errors(
                frame, truth["truth_smooth" if diagnostic else "truth_ray"], unshadowed
            ),
            "ray_head": None if diagnostic else tt.frame_errors(frame, truth["truth_ray"], mask),
            "time_ratio": (
                frame_seconds[look] / frame_seconds["lambert"]
                if look in frame_seconds and "lambert" in frame_seconds
                else None
            ),
            "seconds": frame_seconds.get(look),
        }
    floors = {}
    reference = _floor_look(frames)
    if reference is not None:
        floors = {
            "look": reference,
            "eevee_head": tt.frame_errors(frames[reference], truth["irradiance_eevee"], mask),
            "ray_unshadowed": tt.frame_errors(frames[reference], truth["irradiance_ray"], unshadowed),
            "ray_head": tt.frame_errors(frames[reference], truth["irradiance_ray"], mask),
        }
    if reference is not None:
        floors["edge"] = tt.frame_errors(frames[reference], truth["irradiance_eevee"], mask & ~unshadowed)
    if "lambert_no_normal_map" in frames:
        floors["smooth_head"] = tt.frame_errors(
            frames["lambert_no_normal_map"], truth["irradiance_smooth"], mask
        )
        floors["smooth_unshadowed"] = tt.frame_errors(
            frames["lambert_no_normal_map"], truth["irradiance_smooth"], unshadowed
        )
    diffusion = {
        "eevee_head": tt.frame_errors(truth["irradiance_eevee"], truth["truth_eevee"], mask),
        "ray_unshadowed": tt.frame_errors(truth["irradiance_ray"], truth["truth_ray"], unshadowed),
        "normal_map": tt.frame_errors(truth["truth_smooth"], truth["truth_eevee"], mask),
        "visibility": tt.frame_errors(truth["truth_ray"], truth["truth_eevee"], mask),
    }
    regions = {"head": mask, "unshadowed": unshadowed, "edge": mask & ~unshadowed}
    convergence = tt.convergence_rows(
        {s: t.frames["truth_eevee"] for s, t in truths.items()}, settings.texture, regions
    )
    convergence_ray = tt.convergence_rows(
        {s: t.frames["truth_ray"] for s, t in truths.items()}, settings.texture, regions
    )
    if out is not None:
        _write_frames(out, frames, truth, truths, mask, unshadowed)
    seconds["total"] = time.perf_counter() - clock
    return {
        "settings": asdict(settings),
        "vertices": len(obj.data.vertices),
        "rows": rows,
        "floors": floors,
        "diffusion": diffusion,
        "convergence": convergence,
        "convergence_ray": convergence_ray,
        "terms": terms(frames, truth, mask, unshadowed),
        "pipeline_check": check,
        "cycles": cycles,
        "pixels": {k: int(v.sum()) for k, v in regions.items()},
        "constant_curvature_per_mm": constant_curvature,
        "finest": int(finest),
        "truths": {
            int(s): {
                "texels": t.texels,
                "samples": t.samples,
                "spacing_mm": t.seconds.get("spacing_mm"),
                "seconds": {k: v for k, v in t.seconds.items() if k not in ("passes", "spacing_mm")},
            }
            for s, t in truths.items()
        },
        "seconds": seconds,
        "penumbra": penumbra,
        "visibility_noise": noise,
        "light": {"angle": settings.light_angle, "samples": settings.light_samples,
                  "shadow_rays": settings.shadow_rays, "penumbra_width_mm": settings.penumbra_width_mm},
    }


def visibility_noise(tree, pixels, fine_edge, light, angle, samples, mm_per_unit, count=3000, factor=4,
                     seed=0) -> dict:
    """How far the truth's fractional visibility is from converged near shadows: at up to ``count`` random
    pixel points inside ``fine_edge`` (fine frame, bool) that face the light, the visibility with
    ``samples`` directions (and the rim shortcut, as the truth casts it) against ``factor`` x ``samples``
    directions without it.  The undiffused irradiance's error there is at most this (saturate(N.L) <= 1);
    diffusion only averages it.  ``shortcut_changed``: points where the shortcut alone moved the value by
    more than 1e-9."""
    size = fine_edge.shape[0]
    inside = fine_edge.reshape(-1)[pixels.index] & (pixels.normal @ light > 0)
    chosen = np.flatnonzero(inside)
    if chosen.size > count:
        chosen = np.sort(np.random.default_rng(seed).choice(chosen, count, replace=False))
    points, normals = pixels.position_mm[chosen], pixels.normal[chosen]
    truth = soft_ray_visibility(tree, points, normals, light, angle, samples, mm_per_unit)
    full = soft_ray_visibility(tree, points, normals, light, angle, samples, mm_per_unit, shortcut=False)
    fine = soft_ray_visibility(tree, points, normals, light, angle, factor * samples, mm_per_unit,
                               shortcut=False)
    error = truth - fine
    return {"points": int(chosen.size), "samples": samples, "reference_samples": factor * samples,
            "rmse": float(np.sqrt(np.mean(error**2))) if error.size else float("nan"),
            "max": float(np.abs(error).max()) if error.size else float("nan"),
            "shortcut_changed": int((np.abs(truth - full) > 1e-9).sum()),
            "shortcut_max": float(np.abs(truth - full).max()) if error.size else float("nan")}


def variance_softened_maps(arrays, normal_pixels, profile=tt.DEON_SKIN) -> dict:
    """The per-channel softened normal maps the bake made before 2026-12: each channel blurred with one
    Gaussian of the channel's variance (``normalmap.soften(kernel="variance")``), whose response to a bump
    of spatial frequency f is exp(-2 pi^2 (sum_i w_ci v_i) f^2); the bake's profile kernel keeps the
    truth's sum_i w_ci exp(-2 pi^2 v_i f^2).  Returns {"R", "G", "B"}: encoded (H, W, 3)."""
    from skin_shading.core import normalmap, uvraster

    vid = arrays["triangles"].reshape(-1)
    key = np.column_stack([vid.astype(np.float64), np.round(arrays["corner_uv"].reshape(-1, 2), 7)])
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    uv, tri_uv = unique[:, 1:], inverse.reshape(-1, 3)
    height, width = normal_pixels.shape[:2]
    density = uvraster.texel_density_mm(arrays["vertices"], uv, arrays["triangles"], tri_uv, (width, height))
    islands, _ = uvraster.uv_islands(tri_uv, len(uv))
    raster = uvraster.rasterize(uv, tri_uv, (width, height))
    island_map = np.where(raster.mask, islands[np.maximum(raster.face, 0)], -1)
    maps = normalmap.soften(normal_pixels, island_map, density, profile, mask=raster.mask, kernel="variance")
    return {channel: maps[channel] for channel in "RGB"}


def _replace_baked_normals(obj, maps):
    record = json.loads(obj[bake.BAKE_KEY])
    for name, channel in zip(record["normal_images"], "RGB"):
        image = bpy.data.images[name]
        height, width = maps[channel].shape[:2]
        rgba = np.ones((height, width, 4), dtype=np.float32)
        rgba[..., :3] = maps[channel]
        image.pixels.foreach_set(rgba.ravel())
        image.update()


def render_looks(
    scene,
    obj,
    sun,
    bases,
    normal_image,
    mm,
    settings,
    looks,
    constant_curvature,
    truth,
    mask,
    seconds,
    log,
    arrays=None,
    normal_pixels=None,
):
    """{look: compared frame}, {look: material} (EEVEE looks) and Cycles' convergence (or None).  The
    comparison (the previous bake's normals) comes last: it overwrites the baked normal maps."""
    start = time.perf_counter()
    frames, materials = {}, {}
    looks = [k for k in looks if k not in EXPERIMENTS] + [k for k in looks if k in EXPERIMENTS]
    for look in looks:
        if look == "cycles_random_walk_skin":
            continue
        if LOOKS[look].normals == "variance":
            begin = time.perf_counter()
            _replace_baked_normals(obj, variance_softened_maps(arrays, normal_pixels))
            seconds["variance_normals"] = time.perf_counter() - begin
        material = look_material(look, scene, obj, sun, bases, normal_image, mm, settings, constant_curvature)
        materials[look] = material
        frames[look] = tt.box_down(render_with(scene, obj, material)[..., :3], settings.supersample)
        log(f"  rendered {look}")
    seconds["looks"] = time.perf_counter() - start
    cycles = None
    if "cycles_random_walk_skin" in looks:
        start = time.perf_counter()
        material = look_material(
            "cycles_random_walk_skin", scene, obj, sun, bases, normal_image, mm, settings, constant_curvature
        )
        cycles_frames = _cycles(scene, obj, material, settings.cycles_samples, settings.supersample)
        frames["cycles_random_walk_skin"] = cycles_frames[max(settings.cycles_samples)][0]
        cycles = {
            "ray": _cycles_convergence(cycles_frames, truth["truth_ray"], mask),
            "eevee": _cycles_convergence(cycles_frames, truth["truth_eevee"], mask),
            "seconds": {n: s for n, (_, s) in cycles_frames.items()},
        }
        seconds["cycles"] = time.perf_counter() - start
    return frames, materials, cycles


def _side_columns(shape, fraction=0.14):
    """The outer ``fraction`` of the frame's width on each side (where the head's ears are)."""
    out = np.zeros(shape, dtype=bool)
    width = shape[1]
    out[:, : int(fraction * width)] = True
    out[:, int((1 - fraction) * width) :] = True
    return out


def terms(frames, truth, mask, unshadowed) -> dict:
    """What each term costs: the error near cast shadows against the rest (shadows), the normal map's detail
    per channel (normals), the looks without the normal map in the unshadowed part (curvature)."""
    edge = mask & ~unshadowed
    ears = mask & _side_columns(mask.shape)
    out = {"pixels": {"edge": int(edge.sum()), "ears": int(ears.sum())}, "regions": {}, "detail": {}}
    for look, frame in frames.items():
        ref = truth["truth_smooth"] if look in DIAGNOSTIC else truth["truth_eevee"]
        e2 = ((frame - ref) ** 2).mean(axis=2)
        total = float(e2[mask].sum())
        out["regions"][look] = {
            name: {
                "rmse": float(np.sqrt(e2[m].mean())) if m.any() else float("nan"),
                "share": float(e2[m].sum() / total) if total > 0 else float("nan"),
            }
            for name, m in (
                ("edge", edge),
                ("unshadowed", unshadowed),
                ("ears", ears),
                ("unshadowed_without_ears", unshadowed & ~ears),
            )
        }
    # Shadows: Lambert's irradiance with its visibility diffused per channel (numpy, at the pixels), near
    # cast shadows: what a look would reach whose shadows scatter as the truth's do.
    twin = truth["shadow_twin"]
    out["shadow_twin"] = {
        "edge": tt.frame_errors(twin, truth["truth_eevee"], edge),
        "lambert_twin_edge": tt.frame_errors(truth["irradiance_eevee"], truth["truth_eevee"], edge),
    }
    # Normals: the normal map's contribution, truth and looks, per channel, where nothing is shadowed.
    region = unshadowed & ~ears
    truth_detail = truth["truth_eevee"] - truth["truth_smooth"]

    def per_channel(x):
        return (
            [float(np.sqrt((x[region][:, c] ** 2).mean())) for c in range(3)]
            if region.any()
            else [float("nan")] * 3
        )

    out["detail"]["truth"] = per_channel(truth_detail)
    out["detail"]["undiffused"] = per_channel(truth["irradiance_eevee"] - truth["irradiance_smooth"])
    pairs = {
        LAMBERT_PATH: "lambert_no_normal_map",
        **{k: "pre_integrated_no_normal_map" for k in (*PRE_INTEGRATED, *EXPERIMENTS)},
    }
    for look, plain in pairs.items():
        if look in frames and plain in frames:
            detail = frames[look] - frames[plain]
            out["detail"][look] = {
                "amplitude": per_channel(detail),
                "error": per_channel(detail - truth_detail),
            }
    return out


def _write_frames(out, frames, truth, truths, mask, unshadowed):
    out.mkdir(parents=True, exist_ok=True)
    _save(truth["truth_eevee"], out / "head_truth_eevee.png")
    _save(truth["truth_ray"], out / "head_truth_ray.png")
    _save(
        np.repeat(unshadowed[..., None], 3, axis=2).astype(np.float64),
        out / "head_unshadowed_mask.png",
        srgb=False,
    )
    for look, frame in frames.items():
        ref = truth["truth_smooth"] if look in DIAGNOSTIC else truth["truth_eevee"]
        _save(frame, out / f"head_{look}.png")
        _save(_heat(frame, ref, mask), out / f"head_diff_{look}.png", srgb=False)
        np.save(out / f"frame_{look}.npy", frame.astype(np.float32))
    for size, t in truths.items():
        np.save(out / f"truth_eevee_{size}.npy", t.frames["truth_eevee"].astype(np.float32))
        np.save(out / f"truth_ray_{size}.npy", t.frames["truth_ray"].astype(np.float32))
    np.save(out / "mask_head.npy", mask)
    np.save(out / "mask_unshadowed.npy", unshadowed)
    for name in (
        "truth_smooth",
        "irradiance_eevee",
        "irradiance_ray",
        "irradiance_smooth",
        "visibility_eevee",
        "visibility_ray",
        "lambert_detail",
        "lambert_smooth",
    ):
        np.save(out / f"{name}.npy", truth[name].astype(np.float32))


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------


def _label(look):
    return look.replace("_", " ")


def _floor_look(looks):
    """The Lambert the floor and the goal use: the skin material's own (LAMBERT_PATH), else the Diffuse BSDF."""
    return LAMBERT_PATH if LAMBERT_PATH in looks else "lambert" if "lambert" in looks else None


def goal(result, region="eevee_head", best=None) -> dict:
    """Lambert's (the skin material's own, ``_floor_look``) and the best pre-integrated look's RMSE above the
    floor in ``region``; the goal is met when the latter is at most half the former."""
    rows = result["rows"]
    lambert = _floor_look(rows)
    if lambert is None or any(rows[k].get(region) is None for k in rows if k == lambert or k in PRE_INTEGRATED):
        return None
    floor = result["floors"]["eevee_head" if region == "eevee_head_finest" else region]["rmse"]
    candidates = [k for k in PRE_INTEGRATED if k in rows]
    if best is None and not candidates:
        return None
    best = best or min(candidates, key=lambda k: rows[k][region]["rmse"])
    lam = rows[lambert][region]["rmse"] - floor
    pre = rows[best][region]["rmse"] - floor
    return {
        "region": region,
        "floor": floor,
        "best": best,
        "lambert": lambert,
        "lambert_above": lam,
        "best_above": pre,
        "ratio": pre / lam if lam > 0 else float("nan"),
        "met": pre <= 0.5 * lam,
    }


def markdown(result, command) -> str:
    """The study's figures as Markdown: the table of looks, the goal, the terms and the convergence."""
    lines = _md_looks(result, command) + _md_goal(result) + _md_terms(result) + _md_convergence(result)
    return "\n".join(lines) + "\n"


def _f(errors, key="rmse", digits=4):
    return "-" if errors is None else f"{errors[key]:.{digits}f}"


def _md_looks(result, command) -> list:
    s = result["settings"]
    finest = result.get("finest", s["texture"])
    lines = [
        (
            f"Generated by `{command}`: the head ({result['vertices']:,} vertices, subdivided {s['subdivide']} "
            f"times), {s['frame']}x{s['frame']} compared pixels rendered at {s['supersample']}x, EEVEE "
            f"{s['samples']} samples, truth on a {s['texture']}x{s['texture']} UV layout; "
            f"{result['pixels']['head']:,} head pixels, {result['pixels']['unshadowed']:,} of them unshadowed."
        ),
        "",
        (
            "| look | frame time / Lambert | RMSE | max | mean CIEDE2000 | RMSE, unshadowed (ray-cast truth) | "
            f"max, unshadowed | RMSE, ray-cast truth | RMSE, truth at {finest}^2 |"
        ),
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    f = result["floors"]
    if f:
        lines.append(
            f"| *floor: {_label(f.get('look', 'lambert'))} against the undiffused irradiance* | | {_f(f['eevee_head'])} | "
            f"{_f(f['eevee_head'], 'max', 3)} | {_f(f['eevee_head'], 'de00', 2)} | {_f(f['ray_unshadowed'])} | "
            f"{_f(f['ray_unshadowed'], 'max', 3)} | {_f(f['ray_head'])} | {_f(f['eevee_head'])} |"
        )
    for look, row in result["rows"].items():
        ratio = "" if row["time_ratio"] is None else f"{row['time_ratio']:.2f}"
        if look == "cycles_random_walk_skin" and result["cycles"]:
            ratio = f"{max(result['cycles']['seconds'].values()):.0f} s (CPU)"
        e, u = row["eevee_head"], row["ray_unshadowed"]
        lines.append(
            f"| {_label(look)} | {ratio} | {_f(e)} | {_f(e, 'max', 3)} | {_f(e, 'de00', 2)} | {_f(u)} | "
            f"{_f(u, 'max', 3)} | {_f(row['ray_head'])} | {_f(row.get('eevee_head_finest'))} |"
        )
    lines.append("")
    if "smooth_head" in f:
        lines.append(
            "No-normal-map rows are against the truth of the smooth normal; their floor (Lambert without "
            f"the normal map against its undiffused irradiance): {_f(f['smooth_head'])} over the head, "
            f"{_f(f['smooth_unshadowed'])} unshadowed."
        )
    d, check = result["diffusion"], result["pipeline_check"]
    lines += [
        (
            f"What diffusion changes (truth against its undiffused irradiance): {_f(d['eevee_head'])} over the "
            f"head (EEVEE's visibility), {_f(d['ray_unshadowed'])} unshadowed (ray casts). The normal map's "
            f"share of the truth (smooth-normal truth against it): {_f(d['normal_map'])}. EEVEE's visibility "
            f"against ray casts, in the truth: {_f(d['visibility'])}."
        ),
        (
            "Pipeline check (EEVEE's unshadowed Diffuse frame against saturate(N_s.L) at the pixels' surface "
            f"points): RMSE {_f(check, 'rmse', 5)}, max {_f(check, 'max')}."
        ),
        "",
    ]
    return lines


def _md_goal(result) -> list:
    lines = []
    finest = result.get("finest", result["settings"]["texture"])
    if not result["floors"] or _floor_look(result["rows"]) is None:
        return lines
    for region, name in (
        ("eevee_head", "the head, EEVEE's visibility"),
        ("ray_unshadowed", "unshadowed, ray casts"),
        ("eevee_head_finest", f"the head, the truth at {finest}^2"),
    ):
        g = goal(result, region)
        if g is not None:
            lines.append(
                f"Goal ({name}): floor {g['floor']:.4f}; {_label(g['lambert'])} {g['lambert_above']:.4f} above it, best "
                f"pre-integrated ({_label(g['best'])}) {g['best_above']:.4f} above it, "
                f"{g['ratio']:.2f} of Lambert's: {'met' if g['met'] else 'NOT met'}."
            )
    lines += _md_responsible(result)
    return lines


def _md_responsible(result) -> list:
    """Where the best look's error lies when the goal over the head is missed: its share near cast shadows,
    and the RMSE those pixels alone give over the head against what the goal allows."""
    g = goal(result, "eevee_head")
    regions = result.get("terms", {}).get("regions", {})
    if g is None or g["met"] or g["best"] not in regions:
        return []
    share = regions[g["best"]]["edge"]["share"]
    alone = math.sqrt(share) * result["rows"][g["best"]]["eevee_head"]["rmse"]
    allowed = g["floor"] + 0.5 * g["lambert_above"]
    term = "shadows" if alone > allowed else "shadows and the rest together"
    return [
        "",
        f"Responsible term ({term}): {share:.0%} of the best look's squared error lies in the "
        f"{result['terms']['pixels']['edge']:,} pixels near cast shadows; they alone give {alone:.4f} RMSE over "
        f"the head against the {allowed:.4f} the goal allows (the normals' and curvature's shares: "
        "docs/texture_truth.md).",
    ]


def _md_terms(result) -> list:
    t = result["terms"]
    lines = [
        "",
        (
            f"Terms: where the error is ({t['pixels']['edge']:,} head pixels near cast shadows, "
            f"{t['pixels']['ears']:,} in the frame's outer columns, the ears):"
        ),
        "",
        "| look | RMSE near shadows (share of the MSE) | RMSE unshadowed | RMSE unshadowed, ears out | RMSE ears |",
        "| --- | --- | --- | --- | --- |",
    ]
    for look, reg in t["regions"].items():
        lines.append(
            f"| {_label(look)} | {reg['edge']['rmse']:.4f} ({reg['edge']['share']:.0%}) | "
            f"{reg['unshadowed']['rmse']:.4f} | {reg['unshadowed_without_ears']['rmse']:.4f} | "
            f"{reg['ears']['rmse']:.4f} |"
        )
    tw, det = t["shadow_twin"], t["detail"]

    def rgb(values):
        return " / ".join(f"{x:.4f}" for x in values)

    lines += [
        "",
        (
            "Near cast shadows the undiffused irradiance (Lambert's numpy twin) is "
            f"{_f(tw['lambert_twin_edge'])} from the truth; times a perfect per-channel shadow-scattering factor "
            f"(the truth over the truth without shadows, R * (E V) / R * E), {_f(tw['edge'])}."
        ),
        "",
        (
            "The normal map's detail (a look against the same look without the normal map; the truth against "
            "the smooth-normal truth), RMS per channel R / G / B, unshadowed, ears out:"
        ),
        "",
        "| | detail | detail error |",
        "| --- | --- | --- |",
        f"| truth | {rgb(det['truth'])} | |",
        f"| undiffused irradiance | {rgb(det['undiffused'])} | |",
    ]
    for look, entry in det.items():
        if isinstance(entry, dict):
            lines.append(f"| {_label(look)} | {rgb(entry['amplitude'])} | {rgb(entry['error'])} |")
    return lines


def _md_convergence(result) -> list:
    lines = [
        "",
        "Convergence of the truth (its frame at another UV layout against the compared one):",
        "",
        (
            "| layout | RMSE, head | max, head | RMSE, unshadowed | max, unshadowed | RMSE, near shadows | "
            "RMSE, head (ray casts) |"
        ),
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row, ray in zip(result["convergence"], result["convergence_ray"]):
        lines.append(
            f"| {row['size']} vs {row['reference']} | {_f(row['head'])} | {_f(row['head'], 'max', 3)} | "
            f"{_f(row['unshadowed'])} | {_f(row['unshadowed'], 'max', 3)} | {_f(row['edge'])} | "
            f"{_f(ray['head'])} |"
        )
    lines.append("")
    for size, t in result["truths"].items():
        lines.append(
            f"- truth at {size}^2: {t['texels']:,} texels within reach of the face "
            f"({t['spacing_mm']:.2f} mm apart, {t['samples']:,} irradiance samples); "
            + ", ".join(f"{k} {v:.1f} s" for k, v in t["seconds"].items())
        )
    c = result["cycles"]
    if c:
        counts = sorted(c["seconds"], key=float)
        limit = (
            f"{c['eevee']['rmse_limit']:.4f} (EEVEE's visibility), {c['ray']['rmse_limit']:.4f} (ray casts)"
            if c["eevee"]["rmse_limit"] > 0
            else "not estimable (noise dominates)"
        )
        lines.append(
            "- Cycles: RMSE "
            + ", ".join(f"{c['eevee']['errors'][n]['rmse']:.4f} at {n}" for n in counts)
            + f" samples a fine pixel; noise-free (RMSE^2 = bias^2 + noise^2 / N) {limit}; the two sample "
            f"counts differ by {c['eevee']['rmse_between']:.4f}"
        )
    lines.append("- seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in result["seconds"].items()))
    return lines


def _jsonable(value):
    """json.dumps' fallback: numpy arrays as lists, everything else as a float."""
    return value.tolist() if isinstance(value, np.ndarray) else float(value)


def main(argv=None) -> int:
    import sys

    parser = argparse.ArgumentParser(
        prog="python -m evaluation.texture_truth_head", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("renders") / "texture_truth")
    parser.add_argument(
        "--quick", action="store_true", help="small settings (a couple of minutes on 2 cores)"
    )
    parser.add_argument("--assets", type=Path, default=None, help="folder with LeePerrySmith.glb")
    for name in ("frame", "supersample", "texture", "samples", "subdivide", "repeats", "subsamples"):
        parser.add_argument(f"--{name}", type=int, default=None)
    parser.add_argument(
        "--convergence", default=None, help="comma-separated layouts, e.g. 512,2048 ('' for none)"
    )
    parser.add_argument("--looks", default=None, help="comma-separated looks (default all)")
    parser.add_argument("--penumbra", default=None,
                        help="comma-separated 10-90 %% penumbra widths on the cheek (mm; 0: the hard light): the "
                             "soft-light study (soft_study), one run per width")
    parser.add_argument("--shadow-rays", type=int, default=4,
                        help="EEVEE shadow rays under a soft light (at 2 the penumbra LUT cannot act)")
    parser.add_argument("--light-samples", type=int, default=None,
                        help="directions over the sun's disc the truth's ray casts average (default 128)")
    args = parser.parse_args(argv)
    settings = Settings.quick() if args.quick else Settings()
    for name in ("frame", "supersample", "texture", "samples", "subdivide", "repeats", "subsamples"):
        if getattr(args, name) is not None:
            settings = replace(settings, **{name: getattr(args, name)})
    if args.convergence is not None:
        settings = replace(settings, convergence=tuple(int(x) for x in args.convergence.split(",") if x))
    if args.looks:
        unknown = set(args.looks.split(",")) - set(LOOKS)
        if unknown:
            parser.error(f"unknown looks {sorted(unknown)}; known: {', '.join(LOOKS)}")
        settings = replace(settings, looks=tuple(args.looks.split(",")))
    if args.light_samples is not None:
        settings = replace(settings, light_samples=args.light_samples)
    folder = args.assets or demo_scene.assets_dir()
    command = "python -m evaluation.texture_truth_head " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.penumbra is not None:
        widths = tuple(float(x) for x in args.penumbra.split(",") if x)
        result = soft_study(folder, settings, widths, args.shadow_rays, out=args.out)
        if result is None:
            print(f"the scanned head is not at {folder} (set SKIN_SHADING_ASSETS): nothing measured")
            return 0
        text = soft_markdown(result, command.strip())
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "texture_truth_soft.md").write_text(text)
        (args.out / "texture_truth_soft.json").write_text(json.dumps(result, indent=1, default=_jsonable))
        if 2.0 in result["runs"]:
            soft_cheek_figure(args.out, result, args.out / "texture_truth_soft_cheek.png")
        print(text)
        return 0
    result = study(folder, settings, out=args.out)
    if result is None:
        print(f"the scanned head is not at {folder} (set SKIN_SHADING_ASSETS): nothing measured")
        return 0
    text = markdown(result, command.strip())
    (args.out / "texture_truth.md").write_text(text)
    (args.out / "texture_truth.json").write_text(json.dumps(result, indent=1, default=float))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
