"""Light through thin parts against two references: the model itself, and Cycles' random walk.

    python -m evaluation.transmission_study [--quick] [--out DIR]

1. **The implementation** (same model).  A closed slab of thickness d (a box 200 mm wide, its front and
   back faces grids of 6 x 6 quads) is baked with the shipped bake (map ``thickness``), given the skin
   material with the transmission forced on, lit by a sun straight behind it (strength pi: radiance 1)
   and seen by an orthographic camera in front, over the central 40 mm (no pixel within 80 mm of an
   edge).  The EEVEE frame against ``albedo x T(d) x E x R`` (``core.transmission``), d = 0.5 ... 20 mm;
   the frame with the transmission forced off must be black.
2. **An independent reference**: the same slab in Cycles, Random Walk (Skin) set up as docs/cycles.md
   recommends (base colour 0.9, the frame divided by 0.9; Subsurface IOR 1.4, no specular), with the
   profile's mean distance as Radius and with it mapped (x 12.4: the walk's mean exit distance = the
   profile's).  The mean over the frame (all pixels on the front face, far from the edges) with its
   standard error, against T(d) (E = 1: the sun is straight behind), and against a numpy model of
   Cycles' walk through a slab (``walk_transmission``: the calibration's walker, ``cycles_calibration``,
   with a far face), which says why the two differ.
3. **The scanned head** (skipped with a message when it is absent): a white head (so that Cycles' 0.9
   divides out) with its thickness and curvature baked, a sun behind it, the camera in front and 20
   degrees to its left; the ears' mean red in EEVEE with the transmission, forced off, and in
   Cycles (both radii); the forehead's, where the head is thick.  The ear region is defined from the
   baked thickness (``ear_mask``).
4. **The back-lit ear close-up** (``ear_close_up``, the demo's camera): the map baked as before (mm over
   the texels, then encoded) and as now (the per-vertex code spread sideways, ``core.thickness.
   spread_code``), the earlier map read Closest and, without texels, through a vertex attribute; where the
   transmitted red jumps between neighbouring pixels (``step_metric``: across triangle edges, texel lines
   or neither), and Cycles beside them (``plot_ear``).  ``walk_lateral_spread``: how far the walk's light
   travels sideways through a slab (what the spread stands for).

Prints the tables and writes them, as Markdown, to ``DIR/transmission.md`` with the frames as PNGs
(default ``renders/transmission``).  docs/transmission.md discusses a run.
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import bpy
from mathutils import Vector

from skin_shading.core import transmission as model
from skin_shading.core.profile import DEON_SKIN
from skin_shading.core.thickness import NO_HIT_MM, decode_thickness, encode_thickness
from skin_shading.blender import bake, render
from skin_shading.blender.material import apply_skin_material

from . import demo_scene, references

#: Slab thicknesses of the study (mm), and of ``--quick``.
THICKNESSES_MM = (0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0)
QUICK_THICKNESSES_MM = (1.0, 3.0, 10.0)
#: The slab: 1 unit = 10 mm; 200 mm wide and tall; the camera sees its central 40 mm.
SLAB_MM_PER_UNIT = 10.0
SLAB_WIDTH_MM = 200.0
SLAB_VIEW_MM = 40.0
SLAB_GRID = 6
#: The slab's albedo in EEVEE (a colour, so that the albedo's product is checked per channel).
SLAB_ALBEDO = (0.8, 0.6, 0.5)
#: Sun strength pi: radiance 1 (a white Lambertian surface facing it reflects radiance 1), so R = 1.
SUN_STRENGTH = math.pi
#: How far the group may be from its twin (tests/test_transmission.py: 4.8e-4 measured, 1e-3 asserted).
GROUP_TOLERANCE = 1e-3
#: The ear region: baked thickness below this (mm) ...
EAR_THICKNESS_MM = 6.0
#: ... and farther from the head's midline than this (Blender units of the scanned head, 68 mm at
#: HEAD_MM_PER_UNIT): the skull is 1.2-1.45 units wide at the ears' height; the thin parts nearer the
#: midline are the eyelids (x = +-0.6-1.0) and the lips (x < 0.5).
EAR_MIN_ABS_X = 1.5
#: The thick region compared with the ear: baked thickness at least this (mm) and above the brows.
THICK_MIN_MM = 50.0
FOREHEAD_MIN_Z = 1.9
#: The head's view: camera towards (azimuth, elevation) degrees (azimuth 180 = straight in front,
#: smaller turns to the head's left, -X), the sun behind the head; camera centre and width (units).
HEAD_CAMERA = (200.0, 10.0)
HEAD_SUN = (15.0, 0.0)
HEAD_CENTRE = (-0.3, 0.0, 1.35)
HEAD_ORTHO = 4.2
#: The head's albedo in the study (white, so that Cycles' base 0.9 divides out; the term clamps it to 0.9).
HEAD_ALBEDO = (1.0, 1.0, 1.0)


def direction(azimuth_deg: float, elevation_deg: float) -> Vector:
    """Unit vector at ``azimuth_deg`` around +Z from +Y (90 = +X) and ``elevation_deg`` above the XY plane."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return Vector((math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)))


def add_sun(towards, strength: float = SUN_STRENGTH, name: str = "Back Light"):
    """A sun whose +Z axis (the direction towards it) is ``towards``."""
    data = bpy.data.lights.new(name, "SUN")
    data.energy = strength
    data.angle = 0.0
    sun = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(sun)
    sun.rotation_euler = Vector(towards).normalized().to_track_quat("Z", "Y").to_euler()
    return sun


def add_camera(scene, target, towards, ortho_scale, distance=12.0, name="Camera"):
    data = bpy.data.cameras.new(name)
    data.type = "ORTHO"
    data.ortho_scale = ortho_scale
    data.clip_start = 0.01
    data.clip_end = 10.0 * distance
    camera = bpy.data.objects.new(name, data)
    scene.collection.objects.link(camera)
    towards = Vector(towards).normalized()
    camera.location = Vector(target) + distance * towards
    camera.rotation_euler = (-towards).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera
    return camera


def source_material(name: str, albedo):
    """A Principled BSDF of a constant base colour: what the skin material takes its albedo from."""
    material = references.new_material(name)
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*albedo[:3], 1.0)
    return material


# ------------------------------------------------------------------------------------------- the slab


def slab_object(thickness_mm: float, *, mm_per_unit: float = SLAB_MM_PER_UNIT, width_mm: float = SLAB_WIDTH_MM,
                grid: int = SLAB_GRID, name: str = "Slab"):
    """A closed box ``width_mm`` square and ``thickness_mm`` thick (along Y; front face at -Y), centred
    at the origin, flat shaded, with a UV map laying out its six faces without overlap (the front face
    on 58 % of the square's width).  Its front and back faces are ``grid`` x ``grid`` quads, so the
    vertices inside the front face have the face's normal: the bake's rays from them cross the slab
    straight (the rim's vertices average the side faces' normals in)."""
    import bmesh

    w = 0.5 * width_mm / mm_per_unit
    h = 0.5 * thickness_mm / mm_per_unit
    s = np.linspace(-w, w, grid + 1)
    bm = bmesh.new()
    front = [[bm.verts.new((x, -h, z)) for x in s] for z in s]
    back = [[bm.verts.new((x, h, z)) for x in s] for z in s]
    for face_grid in (front, back):
        for i in range(grid):
            for j in range(grid):
                bm.faces.new((face_grid[i][j], face_grid[i][j + 1], face_grid[i + 1][j + 1], face_grid[i + 1][j]))
    rim = ([(0, j) for j in range(grid + 1)] + [(i, grid) for i in range(1, grid + 1)]
           + [(grid, j) for j in range(grid - 1, -1, -1)] + [(i, 0) for i in range(grid - 1, 0, -1)])
    for k in range(len(rim)):
        (a, b), (c, d) = rim[k], rim[(k + 1) % len(rim)]
        bm.faces.new((front[a][b], front[c][d], back[c][d], back[a][b]))
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    uv = bm.loops.layers.uv.new("UVMap")
    side_rows = {(1, 0): 0.40, (-1, 0): 0.52, (0, 1): 0.64, (0, -1): 0.76}  # +X, -X, +Z, -Z strips
    for face in bm.faces:
        n = face.normal
        for loop in face.loops:
            x, y, z = loop.vert.co
            fx, fz, fy = (x / w + 1) / 2, (z / w + 1) / 2, (y / h + 1) / 2
            if n.y < -0.5:
                loop[uv].uv = (0.02 + 0.58 * fx, 0.02 + 0.58 * fz)
            elif n.y > 0.5:
                loop[uv].uv = (0.64 + 0.34 * fx, 0.02 + 0.34 * fz)
            else:
                key = (round(n.x), round(n.z))
                along = fz if key[0] else fx
                loop[uv].uv = (0.64 + 0.34 * along, side_rows[key] + 0.10 * fy)
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


@dataclass
class Slab:
    scene: object
    obj: object
    sun: object
    thickness_mm: float
    baked: object
    baked_mm: np.ndarray  # the baked thickness over the texels the camera sees (mm)
    light: np.ndarray  # towards the sun
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))


def slab_scene(thickness_mm: float, *, size: int = 32, samples: int = 1, bake_size: int = 64,
               tilt_deg: float = 0.0, albedo=SLAB_ALBEDO) -> Slab:
    """A fresh scene with the slab, baked (thickness only), a black world, the camera in front and a sun
    behind, turned ``tilt_deg`` about Z from straight behind (N.L = -cos tilt)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, size, size, samples)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    scene.unit_settings.scale_length = SLAB_MM_PER_UNIT / 1000.0
    obj = slab_object(thickness_mm)
    obj.data.materials.append(source_material("Slab Source", albedo))
    add_camera(scene, (0.0, 0.0, 0.0), (0.0, -1.0, 0.0), SLAB_VIEW_MM / SLAB_MM_PER_UNIT,
               distance=2.0 + thickness_mm / SLAB_MM_PER_UNIT)
    towards = direction(tilt_deg, 0.0)  # +Y: behind the slab as the camera sees it
    sun = add_sun(towards)
    bpy.context.view_layer.objects.active = obj
    baked = bake.bake(obj, bake.BakeSettings(size=bake_size, mm_per_unit=SLAB_MM_PER_UNIT, maps=("thickness",)), scene)
    return Slab(scene, obj, sun, float(thickness_mm), baked, _seen_texels(baked, bake_size), np.array(towards))


def _seen_texels(baked, bake_size: int) -> np.ndarray:
    """The baked thickness (mm) of the texels under the camera's view (the front face's central 40 mm,
    widened by a texel each side for the bilinear filter)."""
    image = bpy.data.images[baked.thickness_image]
    pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    red = pixels.reshape(image.size[1], image.size[0], 4)[..., 0]
    red = decode_thickness(red)  # the bake stores exp(-d / 4 mm) (THICKNESS_ENCODING)
    half = 0.5 * SLAB_VIEW_MM / SLAB_WIDTH_MM * 0.58  # UV half-width of the view on the front face
    centre = 0.02 + 0.29
    texels = (np.arange(bake_size) + 0.5) / bake_size
    pad = 1.0 / bake_size
    near = (texels > centre - half - pad) & (texels < centre + half + pad)
    return red[np.ix_(near, near)].astype(np.float64)


def slab_expected(slab: Slab, albedo=SLAB_ALBEDO, thickness_mm=None) -> np.ndarray:
    """albedo x T(d) x E x R (R = 1) for the slab's front face: what the EEVEE frame should hold."""
    d = slab.thickness_mm if thickness_mm is None else thickness_mm
    term = model.transmission(d, slab.normal, slab.light, np.ones(3), albedo=albedo[:3])["transmission"]
    return term * np.asarray(albedo[:3])


def eevee_slab(slab: Slab, *, lod_pixels: float = 1.0) -> dict:
    """The slab's EEVEE frames with the transmission forced on and off, and the model's value.

    Returns {"on", "off": frames (H, W, 3), "expected": (3,), "plan": the on plan's transmission line,
    "error": max |on - expected| over the frame, "off_max", "tolerance"}: the tolerance is the group's
    against its twin (GROUP_TOLERANCE) plus what the baked thickness's spread over the texels seen
    can move T (|T'(d)| x max |baked - d|)."""
    frames, plans = {}, {}
    for state in (True, False):
        result = apply_skin_material(slab.obj, "PRE_INTEGRATED", scene=slab.scene, curvature_per_mm=0.0,
                                     lod_pixels=lod_pixels, specular="PAPER", overrides={"transmission": state})
        plans[state] = result.plan
        frames[state] = render.render_pixels(slab.scene)[..., :3].astype(np.float64)
    expected = slab_expected(slab)
    spread = float(np.abs(slab.baked_mm - slab.thickness_mm).max())
    slope = _slope(slab.thickness_mm) * np.asarray(SLAB_ALBEDO[:3])
    tolerance = GROUP_TOLERANCE + float(slope.max()) * spread
    return {"on": frames[True], "off": frames[False], "expected": expected,
            "error": float(np.abs(frames[True] - expected).max()), "off_max": float(np.abs(frames[False]).max()),
            "tolerance": tolerance, "baked_spread_mm": spread, "plan_on": plans[True]["transmission"],
            "plan_off": plans[False]["transmission"]}


def _slope(d_mm: float, albedo=SLAB_ALBEDO) -> np.ndarray:
    """|dT/dd| per channel at ``d_mm`` (per mm): a central difference of the model over 1e-3 mm."""
    h = 5e-4
    return np.abs(model.transmittance(d_mm + h, albedo=albedo[:3])
                  - model.transmittance(max(d_mm - h, 0.0), albedo=albedo[:3])) / (2 * h)


def cycles_radius_factor() -> float:
    """docs/cycles.md's radius mapping at base colour 0.9: 1 / the walk's mean exit distance per unit
    Radius (12.4), from ``cycles_calibration`` (rounded as its recommended set-up is)."""
    from . import cycles_calibration as calibration

    return round(calibration.radius_factor_for(calibration.recommended()), 2)


def cycles_radius_factor_at(base_color: float) -> float:
    """The same mapping at another base colour (x 5.75 at 0.8): 1 / the walk's mean exit distance per unit
    Radius of Random Walk (Skin) at ``base_color``, Subsurface IOR 1.4 (``cycles_calibration``)."""
    from . import cycles_calibration as calibration

    return round(calibration.radius_factor_for(calibration.Setup(f"Skin, base {base_color:g}",
                                                                 base_color=float(base_color))), 2)


def cycles_material(name: str, mm_per_unit: float, radius_factor: float = 1.0,
                    base_color: float = references.CYCLES_REFERENCE_ALBEDO):
    """``references.subsurface_material`` at ``base_color`` (default ``CYCLES_REFERENCE_ALBEDO``,
    docs/cycles.md), its Radius x ``radius_factor``, Subsurface IOR 1.4 set explicitly."""
    material = references.subsurface_material(name, mm_per_unit, albedo=(float(base_color),) * 3)
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Subsurface IOR"].default_value = 1.4
    radius = bsdf.inputs["Subsurface Radius"].default_value
    bsdf.inputs["Subsurface Radius"].default_value = tuple(float(r) * radius_factor for r in radius)
    return material


def cycles_frame(scene, obj, material, samples: int, seed: int = 1000,
                 base_color: float = references.CYCLES_REFERENCE_ALBEDO):
    """(Cycles frame / ``base_color`` (H, W, 4), seconds) of ``obj`` with ``material``; the object keeps its
    material and the scene its engine afterwards."""
    kept, engine = obj.material_slots[0].material, scene.render.engine
    obj.material_slots[0].material = material
    references.configure_cycles(scene, samples, seed)
    try:
        pixels, seconds = references.render_seconds(scene)
    finally:
        obj.material_slots[0].material = kept
        scene.render.engine = engine
    pixels = pixels.astype(np.float64)
    pixels[..., :3] /= float(base_color)
    return pixels, seconds


def cycles_slab(slab: Slab, radius_factor: float, samples: int,
                base_color: float = references.CYCLES_REFERENCE_ALBEDO) -> dict:
    """Cycles' transmitted radiance through the slab / ``base_color``: per-channel mean over the frame and
    its standard error (pixels are independent: the pixel filter is 0.01 px wide)."""
    material = cycles_material(f"Slab Cycles x{radius_factor:g}", SLAB_MM_PER_UNIT, radius_factor, base_color)
    pixels, seconds = cycles_frame(slab.scene, slab.obj, material, samples, base_color=base_color)
    bpy.data.materials.remove(material)
    rgb = pixels[..., :3].reshape(-1, 3)
    return {"mean": rgb.mean(axis=0), "stderr": rgb.std(axis=0, ddof=1) / math.sqrt(len(rgb)), "seconds": seconds}


def walk_transmission(thickness_mm: float, radius_factor: float = 1.0, *, walks: int = 100000, seed: int = 5,
                      max_bounces: int | None = None, profile=DEON_SKIN) -> np.ndarray:
    """A numpy model of what Cycles renders on the slab / 0.9: per channel the weight that Random Walk
    (Skin) at base colour 0.9 carries out through the far face, for a camera looking straight at the
    near face (the walk starts there, ``cycles_calibration.entry_cosines`` at N.V = 1) and a sun straight
    behind (the exit's diffuse BSDF takes N.L = 1 there; walks leaving through the near face see
    N.L < 0).  The walker is ``cycles_calibration``'s (validated against Cycles' sphere frames and
    Chandrasekhar), given a far face at the slab's thickness in mean free paths; walks still inside
    after ``max_bounces`` (Cycles: 256) are dropped as Cycles drops them."""
    from . import cycles_calibration as calibration

    max_bounces = calibration.MAX_BOUNCES if max_bounces is None else int(max_bounces)
    setup = calibration.recommended()
    w = float(calibration.chiang_albedo(setup.base_color))
    mfp = calibration.mean_free_path_factor(setup) * profile.mean_distance_mm() * radius_factor
    rng = np.random.default_rng(seed)
    out = np.zeros(3)
    for channel in range(3):
        depth = thickness_mm / mfp[channel]  # mean free paths
        mu = calibration.entry_cosines(np.ones(walks), setup, rng)
        alive = np.flatnonzero(mu > 0)
        z, mu, weight, through = np.zeros(alive.size), mu[alive], np.ones(alive.size), 0.0
        for _ in range(max_bounces):
            if alive.size == 0 or weight[0] < 1e-6:  # all alive walks carry w^n
                break
            z = z + mu * -np.log1p(-rng.random(alive.size))
            far = z >= depth
            through += float(weight[far].sum())
            keep = (z > 0.0) & ~far
            alive, z, weight = alive[keep], z[keep], weight[keep] * w
            mu = rng.uniform(-1.0, 1.0, alive.size)
        out[channel] = through / walks
    return out / setup.base_color


def walk_lateral_spread(thickness_mm: float, radius_factor: float = 1.0, *, walks: int = 100000,
                        seed: int = 5, profile=DEON_SKIN) -> np.ndarray:
    """Per channel, the standard deviation (mm, along one surface axis) of where the weight that
    ``walk_transmission``'s walker carries through the slab leaves the far face, from its entry point: the
    same walk in 3-D (isotropic scattering, the azimuth uniform), the weight-weighted second moment of the
    exit's x offset.  What core.thickness.LATERAL_SPREAD_MM stands for (the light through a part is the
    far side's transmittance averaged over this spot)."""
    from . import cycles_calibration as calibration

    setup = calibration.recommended()
    w = float(calibration.chiang_albedo(setup.base_color))
    mfp = calibration.mean_free_path_factor(setup) * profile.mean_distance_mm() * radius_factor
    rng = np.random.default_rng(seed)
    out = np.zeros(3)
    for channel in range(3):
        depth = thickness_mm / mfp[channel]
        mu = calibration.entry_cosines(np.ones(walks), setup, rng)
        mu = mu[mu > 0]
        z, x, weight = np.zeros(mu.size), np.zeros(mu.size), np.ones(mu.size)
        sin_cos = np.sqrt(np.maximum(0.0, 1.0 - mu * mu)) * np.cos(rng.uniform(0, 2 * np.pi, mu.size))
        total, moment = 0.0, 0.0
        for _ in range(calibration.MAX_BOUNCES):
            if z.size == 0:
                break
            step = -np.log1p(-rng.random(z.size))
            # Where the flight crosses the far face, its x there (the flight cut at the face).
            far = z + mu * step >= depth
            cut = np.where(far, (depth - z) / np.where(mu > 0, mu, 1.0), step)
            x_exit = x + sin_cos * cut
            total += float(weight[far].sum())
            moment += float((weight[far] * x_exit[far] ** 2).sum())
            z, x = z + mu * step, x + sin_cos * step
            keep = (z > 0.0) & ~far
            z, x, weight = z[keep], x[keep], weight[keep] * w
            mu = rng.uniform(-1.0, 1.0, z.size)
            sin_cos = np.sqrt(1.0 - mu * mu) * np.cos(rng.uniform(0, 2 * np.pi, z.size))
        out[channel] = math.sqrt(moment / total) * mfp[channel] if total > 0 else float("nan")
    return out


def fit_tail(albedos=tuple(0.5 + 0.025 * i for i in range(17)), *, walks: int = 200000, degree: int = 4) -> dict:
    """The model's constants again (``core.transmission.TAIL_FITS``), from ``cycles_calibration``: per
    base colour A, Random Walk (Skin) at IOR 1.4 with the radius mapped (x ``radius_factor_for``, so the
    walk's mean exit distance is the profile's m) has the mean free path p(A) m and the diffusion length
    l = q(A) m (``mean_free_path_factor``, ``diffusion_length_factor``: Chiang's albedo fit).  The slab's
    diffusion (z0 = p m, zb = 2/3 p m; ``core.transmission``) gives C1 = exp((z0 - zb) / l) - exp(-(z0 +
    3 zb) / l), C2 = exp(-4 zb / l), both functions of p / q only.  Returns {"albedos", "inverse_length": 1
    / q, "c1", "c2" (the values), "fits": {key: coefficients, highest power first}, "max_rel_error": {key:
    the fit's}}: weighted least squares (weights 1 / value: relative error)."""
    from . import cycles_calibration as calibration

    values = {"inverse_length": [], "c1": [], "c2": []}
    for a in albedos:
        setup = calibration.Setup(f"Skin, base {a:g}", base_color=float(a))
        factor = calibration.radius_factor_for(setup, walks=walks)
        q = calibration.diffusion_length_factor(setup) * factor
        p = calibration.mean_free_path_factor(setup) * factor
        z0, zb = p, 2.0 * p / 3.0
        values["inverse_length"].append(1.0 / q)
        values["c1"].append(math.exp((z0 - zb) / q) - math.exp(-(z0 + 3.0 * zb) / q))
        values["c2"].append(math.exp(-4.0 * zb / q))
    x = np.asarray(albedos, dtype=np.float64)
    out = {"albedos": list(map(float, x)), "fits": {}, "max_rel_error": {}}
    for key, v in values.items():
        v = np.asarray(v)
        coeffs = np.polyfit(x, v, degree, w=1.0 / v)
        out[key] = v
        out["fits"][key] = tuple(float(f"{c:.6g}") for c in coeffs)
        out["max_rel_error"][key] = float(np.abs(np.polyval(coeffs, x) / v - 1.0).max())
    return out


#: Issue 25's goal: through a baked slab, red T(d) within 25 % of calibrated Cycles at these thicknesses
#: (mm) and base colours; green and blue only where Cycles' standard error is under 5 % of its mean.
GOAL_THICKNESSES_MM = (1.0, 2.0, 3.0, 5.0)
GOAL_BASE_COLORS = (0.8, 0.9)
GOAL_RATIO = 0.25
GOAL_MAX_STDERR = 0.05


def cycles_goal(thicknesses=GOAL_THICKNESSES_MM, base_colors=GOAL_BASE_COLORS, *, size: int = 16,
                samples: int = 256, log=print) -> list[dict]:
    """Per base colour A and thickness d: a slab of albedo A (grey) baked by the shipped bake; EEVEE with
    the transmission forced on (frame / A: the term's T through the baked map, E = 1, radiance 1), the
    model's T(d) at A, and Cycles' Random Walk (Skin) at base A with the radius mapped at A (docs/cycles.md:
    the walk's mean exit distance = the profile's; x 5.75 at 0.8, x 12.38 at 0.9), frame / A, mean and
    standard error over the ``size``^2 independent pixels.  Returns rows {"base", "d", "factor", "eevee",
    "model", "cycles", "stderr", "seconds"} (per channel arrays)."""
    rows = []
    for base in base_colors:
        factor = cycles_radius_factor_at(base)
        for d in thicknesses:
            start = time.perf_counter()
            slab = slab_scene(d, size=size, albedo=(base,) * 3)
            apply_skin_material(slab.obj, "PRE_INTEGRATED", scene=slab.scene, curvature_per_mm=0.0, lod_pixels=1.0,
                                specular="PAPER", overrides={"transmission": True})
            eevee = render.render_pixels(slab.scene)[..., :3].astype(np.float64).reshape(-1, 3).mean(axis=0) / base
            cycles = cycles_slab(slab, factor, samples, base_color=base)
            rows.append({"base": base, "d": d, "factor": factor, "eevee": eevee,
                         "model": model.transmittance(d, albedo=base), "cycles": cycles["mean"],
                         "stderr": cycles["stderr"], "seconds": time.perf_counter() - start})
            r = rows[-1]
            log(f"  base {base:g}, {d:g} mm: Cycles red {r['cycles'][0]:.4g} +- {r['stderr'][0]:.2g}, model "
                f"{r['model'][0]:.4g}, EEVEE {r['eevee'][0]:.4g} ({r['seconds']:.0f} s)")
    return rows


def goal_table(rows) -> str:
    """The goal's table: per base colour and d, Cycles +- its standard error, the model, EEVEE, EEVEE /
    Cycles per channel ("-" where Cycles' standard error is 5 % of its mean or more: not measured)."""
    out = []
    for r in rows:
        ratio = []
        for c in range(3):
            measured = r["cycles"][c] > 0 and r["stderr"][c] < GOAL_MAX_STDERR * r["cycles"][c]
            ratio.append(f"{r['eevee'][c] / r['cycles'][c]:.3f}" if measured else "-")
        out.append([f"{r['base']:g} (x {r['factor']:g})", f"{r['d']:g}",
                    " / ".join(f"{m:.3g}±{e:.1g}" for m, e in zip(r["cycles"], r["stderr"])),
                    _rgb(r["model"]), _rgb(r["eevee"]), " / ".join(ratio)])
    return _table(["base colour (radius x)", "d (mm)", "Cycles R / G / B (± se)", "model T(d)", "EEVEE / albedo",
                   "EEVEE / Cycles"], out)


def goal_met(rows) -> bool:
    """Whether every row's red, and green and blue where measured, is within GOAL_RATIO of Cycles."""
    for r in rows:
        for c in range(3):
            if c and not (r["cycles"][c] > 0 and r["stderr"][c] < GOAL_MAX_STDERR * r["cycles"][c]):
                continue
            if not r["cycles"][c] > 0 or abs(r["eevee"][c] / r["cycles"][c] - 1.0) > GOAL_RATIO:
                return False
    return True


def plot_goal(rows, path) -> None:
    """The slab curves as a PNG: per base colour, the model's red T(d) over 0-6 mm (a line), EEVEE through
    the baked slab (dots) and Cycles +- 2 standard errors (bars), log scale; green and blue lighter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), dpi=110, sharey=True)
    d = np.linspace(0.0, 6.0, 121)
    colours = ("tab:red", "tab:green", "tab:blue")
    for axis, base in zip(axes, sorted({r["base"] for r in rows})):
        mine = [r for r in rows if r["base"] == base]
        curve = model.transmittance(d, albedo=base)
        for c, colour in enumerate(colours):
            alpha = 1.0 if c == 0 else 0.45
            axis.plot(d, curve[:, c], color=colour, alpha=alpha, lw=1.2, label="model T(d)" if c == 0 else None)
            xs = np.array([r["d"] for r in mine])
            axis.plot(xs, [r["eevee"][c] for r in mine], "o", color=colour, alpha=alpha, ms=4, mfc="none",
                      label="EEVEE, baked slab" if c == 0 else None)
            ok = np.array([r["cycles"][c] > 0 and r["stderr"][c] < GOAL_MAX_STDERR * r["cycles"][c] for r in mine])
            if ok.any():
                axis.errorbar(xs[ok] + 0.08, np.array([r["cycles"][c] for r in mine])[ok],
                              yerr=2 * np.array([r["stderr"][c] for r in mine])[ok], fmt="s", ms=3, color=colour,
                              alpha=alpha, label="Cycles Random Walk (Skin), radius mapped" if c == 0 else None)
        axis.set_yscale("log")
        axis.set_ylim(1e-4, 1.0)
        axis.set_xlabel("slab thickness d (mm)")
        axis.set_title(f"base colour {base:g} (radius x {mine[0]['factor']:g})", fontsize=9)
        axis.grid(True, which="both", alpha=0.25)
    axes[0].set_ylabel("transmitted share T (red; green, blue lighter)")
    axes[0].legend(fontsize=7, loc="lower left")
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def plot_ear(frames, path, *, zoom: int = 3) -> None:
    """The ear close-ups side by side (sRGB, nearest-neighbour enlarged ``zoom`` times): EEVEE through the map
    baked as before and as now (``ear_close_up``), Cycles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("eevee_before", "EEVEE before: mm over the texels, encoded"),
              ("eevee_after", "EEVEE after: the code spread 2 mm"), ("cycles", "Cycles Random Walk (Skin)")]
    panels = [(k, t) for k, t in panels if k in frames]
    figure, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 2.9), dpi=110)
    for axis, (key, title) in zip(np.atleast_1d(axes), panels):
        rgb = np.clip(np.asarray(frames[key])[..., :3], 0.0, 1.0)
        srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * rgb ** (1 / 2.4) - 0.055)
        axis.imshow(np.flipud(np.kron(srgb, np.ones((zoom, zoom, 1)))), interpolation="nearest")
        axis.set_title(title, fontsize=7)
        axis.set_xticks([])
        axis.set_yticks([])
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


# ------------------------------------------------------------------------------------------- the head


def head_scene(folder: Path, *, size: int = 96, samples: int = 1, bake_size: int = 256, albedo=(1.0, 1.0, 1.0),
               textured: bool = False, camera=HEAD_CAMERA, sun=HEAD_SUN):
    """A fresh scene with the scanned head (``demo_scene.add_head``), black world, its thickness and curvature
    baked; a sun behind it; an orthographic camera.  White (``albedo``, no normal map) unless
    ``textured`` (its own albedo and normal map, and the normal bake).  Returns (scene, head, sun)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, size, size, samples)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    head = demo_scene.add_head(folder)
    # After the import: glTF's importer scales what it brings in by the scene's unit scale.
    scene.unit_settings.scale_length = demo_scene.HEAD_MM_PER_UNIT / 1000.0
    if not textured:
        head.data.materials.clear()
        head.data.materials.append(source_material("Head Source", albedo))
    add_camera(scene, HEAD_CENTRE, direction(*camera), HEAD_ORTHO)
    light = add_sun(direction(*sun))
    maps = ("curvature", "thickness") + (("normals",) if textured else ())
    bpy.context.view_layer.objects.active = head
    bake.bake(head, bake.BakeSettings(size=bake_size, mm_per_unit=demo_scene.HEAD_MM_PER_UNIT, maps=maps), scene)
    return scene, head, light


def _emission_frame(scene, obj, colour_of) -> np.ndarray:
    """A one-sample EEVEE frame (H, W, 4) of ``obj`` with an Emission material whose colour is
    ``colour_of(tree)`` (a socket); transparent film, so alpha is the coverage.  The object keeps its
    material and the scene its settings."""
    material = references.new_material("Transmission Study Data")
    tree = material.node_tree
    tree.nodes.clear()
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(colour_of(tree), emission.inputs["Color"])
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    kept, transparent = obj.material_slots[0].material, scene.render.film_transparent
    samples, engine = scene.eevee.taa_render_samples, scene.render.engine
    obj.material_slots[0].material = material
    scene.render.film_transparent = True
    scene.render.engine = render.eevee_engine_id()
    scene.eevee.taa_render_samples = 1
    try:
        return render.render_pixels(scene).astype(np.float64)
    finally:
        obj.material_slots[0].material = kept
        scene.render.film_transparent = transparent
        scene.eevee.taa_render_samples = samples
        scene.render.engine = engine
        bpy.data.materials.remove(material)


def data_frame(scene, obj) -> dict:
    """Per pixel, from one-sample EEVEE frames of Emission materials (the same camera): "thickness" (the
    baked map decoded to mm, through the bake's UV map, its nearest texel: what the bake says there),
    "filtered_code" (the map's code exp(-d / 4 mm) filtered as the skin material reads it: linear,
    mipmapped), "filtered" (that code decoded, mm: the thickness the filtered read stands for), "abs_x"
    and "z" (object space, units), "normal" (world space, the smooth geometric normal) and "covered".
    A bake without ``thickness_encoding`` in its record (older) holds mm: "filtered_code" is then the
    code of the linearly filtered mm, as the material reads such a map."""
    record = bake.baked_record(obj)
    from skin_shading.blender.transmission import thickness_encoding

    coded = thickness_encoding(record) is not None

    def thickness(tree, interpolation):
        uv = tree.nodes.new("ShaderNodeUVMap")
        uv.uv_map = record["uv_map"]
        texture = tree.nodes.new("ShaderNodeTexImage")
        texture.image = bpy.data.images[record["thickness_image"]]
        texture.interpolation = interpolation
        tree.links.new(uv.outputs["UV"], texture.inputs["Vector"])
        separate = tree.nodes.new("ShaderNodeSeparateColor")
        tree.links.new(texture.outputs["Color"], separate.inputs["Color"])
        return separate.outputs["Red"]

    def first(tree):  # (nearest texel, filtered, object z)
        coordinates = tree.nodes.new("ShaderNodeTexCoord")
        xyz = tree.nodes.new("ShaderNodeSeparateXYZ")
        tree.links.new(coordinates.outputs["Object"], xyz.inputs["Vector"])
        combine = tree.nodes.new("ShaderNodeCombineXYZ")
        tree.links.new(thickness(tree, "Closest"), combine.inputs["X"])
        tree.links.new(thickness(tree, "Linear"), combine.inputs["Y"])
        tree.links.new(xyz.outputs["Z"], combine.inputs["Z"])
        return combine.outputs["Vector"]

    def second(tree):  # (0.5 + 0.5 N, an Emission colour stays positive) and |x| in alpha's place: a 4th frame
        geometry = tree.nodes.new("ShaderNodeNewGeometry")
        encode = tree.nodes.new("ShaderNodeVectorMath")
        encode.operation = "MULTIPLY_ADD"
        tree.links.new(geometry.outputs["Normal"], encode.inputs[0])
        encode.inputs[1].default_value = (0.5, 0.5, 0.5)
        encode.inputs[2].default_value = (0.5, 0.5, 0.5)
        return encode.outputs["Vector"]

    def third(tree):
        coordinates = tree.nodes.new("ShaderNodeTexCoord")
        xyz = tree.nodes.new("ShaderNodeSeparateXYZ")
        tree.links.new(coordinates.outputs["Object"], xyz.inputs["Vector"])
        absolute = tree.nodes.new("ShaderNodeMath")
        absolute.operation = "ABSOLUTE"
        tree.links.new(xyz.outputs["X"], absolute.inputs[0])
        combine = tree.nodes.new("ShaderNodeCombineXYZ")
        tree.links.new(absolute.outputs["Value"], combine.inputs["X"])
        return combine.outputs["Vector"]

    a = _emission_frame(scene, obj, first)
    b = _emission_frame(scene, obj, second)
    c = _emission_frame(scene, obj, third)
    n = 2.0 * b[..., :3] - 1.0
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)
    if coded:
        nearest, filtered_code = decode_thickness(a[..., 0]), a[..., 1]
    else:
        nearest, filtered_code = a[..., 0], encode_thickness(a[..., 1])
    return {"thickness": nearest, "filtered_code": filtered_code, "filtered": decode_thickness(filtered_code),
            "z": a[..., 2], "abs_x": c[..., 0], "normal": n, "covered": a[..., 3] > 0.999}


def ear_mask(data: dict) -> np.ndarray:
    """Pixels of the ear: covered, baked thickness (nearest texel) below EAR_THICKNESS_MM and farther than
    EAR_MIN_ABS_X from the midline.  Why so: the baked thickness is what the term reads, so "thin" is
    where it can show at all (red T(6 mm) = 0.008); on the scanned head the vertices under 6 mm away
    from the midline are both ears' (rim, bowl and lobe: 2.3-5.8 mm, median 3.8 mm), those nearer it
    the eyelids and the lips."""
    return data["covered"] & (data["thickness"] < EAR_THICKNESS_MM) & (data["abs_x"] > EAR_MIN_ABS_X)


def thick_mask(data: dict) -> np.ndarray:
    """Pixels of the forehead and the crown: covered, baked thickness at least THICK_MIN_MM (T = 0 there:
    red T(50 mm) < 1e-70) and above the brows (object z > FOREHEAD_MIN_Z)."""
    return data["covered"] & (data["thickness"] >= THICK_MIN_MM) & (data["z"] > FOREHEAD_MIN_Z)


def skin_frames(scene, head, *, specular_intensity: float = 0.0, lod_pixels: float = 1.0) -> dict:
    """The head's EEVEE frames with the transmission forced on and off (RGBA), the on plan's line."""
    out = {}
    for state in (True, False):
        result = apply_skin_material(head, "PRE_INTEGRATED", scene=scene, lod_pixels=lod_pixels, specular="PAPER",
                                     overrides={"transmission": state})
        group = result.material.node_tree.nodes["Skin Material"]
        group.inputs["Specular Intensity"].default_value = specular_intensity  # the Cycles reference has none
        start = time.perf_counter()
        out[state] = render.render_pixels(scene).astype(np.float64)
        out[f"seconds {state}"] = time.perf_counter() - start
        if state:
            out["reason"] = result.plan.effects["transmission"].reason
            out["plan"] = result.plan["transmission"]
    return out


def region_means(frame, mask) -> np.ndarray:
    return frame[..., :3][mask].mean(axis=0) if mask.any() else np.full(3, np.nan)


#: Ear pixels whose red without the transmission is below this count as black there (the rest, at the
#: ear's rim, get the LUT's light past the terminator: TECHNICAL.md, "Overlap with the LUT").
DARK_RED = 1e-3
#: The thickness grid (mm) of the walk model for the head's pixels (interpolated linearly).
WALK_GRID_MM = tuple(0.25 * i for i in range(33))


def walk_table(radius_factor: float, *, walks: int = 20000) -> np.ndarray:
    """``walk_transmission`` over WALK_GRID_MM, shape (len(WALK_GRID_MM), 3)."""
    return np.array([walk_transmission(d, radius_factor, walks=walks) for d in WALK_GRID_MM])


def _interpolate(table, d):
    return np.stack([np.interp(d, WALK_GRID_MM, table[:, c]) for c in range(3)], axis=-1)


def head_study(folder: Path, *, size: int = 96, cycles_samples: int = 64, bake_size: int = 256,
               radius_factors=(1.0,), walks: int = 20000, out: Path | None = None) -> dict:
    """The ear's and the forehead's mean colour with the back light: EEVEE with the transmission on and
    forced off, Cycles (Random Walk (Skin), base 0.9 / 0.9) at each radius factor, and what the slab
    models predict for the ear's pixels at their baked thickness: the term's T(d) x E, and the walk's
    (``walk_transmission``) with the term's E (wrap 0.3) or with the far face's Lambert max(-N.L, 0).
    Saves the frames as PNGs under ``out`` when given."""
    scene, head, sun = head_scene(folder, size=size, bake_size=bake_size, albedo=HEAD_ALBEDO)
    data = data_frame(scene, head)
    light = np.array(sun.matrix_world.to_3x3() @ Vector((0.0, 0.0, 1.0)))
    ear, thick = ear_mask(data), thick_mask(data)
    frames = skin_frames(scene, head)
    on, off = frames[True], frames[False]
    dark = ear & (off[..., 0] < DARK_RED)
    d = data["thickness"]
    e_wrap = model.back_irradiance(data["normal"], light)
    e_far = np.clip(-(data["normal"] @ light), 0.0, 1.0)
    regions = {"ear": ear, "dark ear": dark, "forehead": thick}
    result = {"size": size, "pixels": {k: int(v.sum()) for k, v in regions.items()},
              "ear_thickness_mm": np.percentile(d[ear], [10, 50, 90]) if ear.any() else None,
              "ear_e": float(e_wrap[ear].mean()) if ear.any() else None,
              "eevee_on": {k: region_means(on, v) for k, v in regions.items()},
              "eevee_off": {k: region_means(off, v) for k, v in regions.items()},
              "eevee_seconds": frames["seconds True"], "reason": frames["reason"], "plan": frames["plan"],
              "cycles": {}, "predicted": {}}
    # The term at the head's albedo (white: clamped to the fits' 0.9), from the code the material reads.
    filtered = model.transmittance_from_code(data["filtered_code"], albedo=HEAD_ALBEDO)
    nearest = model.transmittance(d, albedo=HEAD_ALBEDO)
    result["predicted"]["the term T(d) x E, the code filtered as the material reads it"] = {
        k: region_means(filtered * e_wrap[..., None], v) for k, v in regions.items()}
    result["predicted"]["the term T(d) x E, d the nearest texel"] = {
        k: region_means(nearest * e_wrap[..., None], v) for k, v in regions.items()}
    # The ear's loss from the filtered read (issue 25: x1.8 with mm read linearly): unfiltered / filtered.
    result["filter_loss"] = {k: float(region_means(nearest * e_wrap[..., None], v)[0]
                                      / max(region_means(filtered * e_wrap[..., None], v)[0], 1e-30))
                             for k, v in regions.items() if k != "forehead"}
    result["eevee_term"] = {k: region_means(on - off, v) for k, v in regions.items()}
    result["filtered_thickness_mm"] = np.percentile(data["filtered"][ear], [10, 50, 90]) if ear.any() else None
    images = {"eevee_on": on, "eevee_off": off}
    for factor in radius_factors:
        table = walk_table(factor, walks=walks)
        walk = _interpolate(table, np.minimum(d, WALK_GRID_MM[-1])) * (d < WALK_GRID_MM[-1])[..., None]
        result["predicted"][f"walk x {factor:g}, E (wrap)"] = {k: region_means(walk * e_wrap[..., None], v)
                                                             for k, v in regions.items()}
        result["predicted"][f"walk x {factor:g}, max(-N.L, 0)"] = {k: region_means(walk * e_far[..., None], v)
                                                                  for k, v in regions.items()}
        material = cycles_material(f"Head Cycles x{factor:g}", demo_scene.HEAD_MM_PER_UNIT, factor)
        pixels, seconds = cycles_frame(scene, head, material, cycles_samples)
        bpy.data.materials.remove(material)
        result["cycles"][factor] = {k: region_means(pixels, v) for k, v in regions.items()}
        result["cycles"][factor].update(
            stderr={k: pixels[..., :3][v].std(axis=0, ddof=1) / math.sqrt(v.sum()) if v.sum() > 1 else np.full(3, np.nan)
                    for k, v in regions.items()},
            seconds=seconds, samples=cycles_samples)
        images[f"cycles_x{factor:g}"] = pixels
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name, pixels in images.items():
            rgba = np.array(pixels, dtype=np.float32)
            rgba[..., 3] = 1.0
            render.save_png(rgba, out / f"head_backlit_{name}.png")
        mask = np.zeros(d.shape + (4,), dtype=np.float32)
        mask[..., 0], mask[..., 2], mask[..., 3] = ear, thick, 1.0
        mask[..., 1] = 0.25 * data["covered"] + 0.5 * dark
        render.save_png(mask, out / "head_backlit_regions.png", srgb=False)
    result["images"] = images
    result["masks"] = regions
    return result


def as_millimetre_bake(obj):
    """Turn ``obj``'s baked thickness map into what a bake before the code stored (d in mm, no encoding in
    the record or on the image), in place, so that the material reads it as it read such maps: linearly
    filtered mm, then encoded in the shader.  Returns a function that puts the code back."""
    import json

    from skin_shading.blender import surface
    from skin_shading.blender.transmission import THICKNESS_ENCODING_KEY

    text = obj[surface.BAKE_KEY]
    record = json.loads(text)
    image = bpy.data.images[record["thickness_image"]]
    code = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(code)
    mm = code.reshape(-1, 4).copy()
    mm[:, :3] = decode_thickness(mm[:, :3]).astype(np.float32)  # no hit -> NO_HIT_MM, as older bakes stored it
    stamp = image.get(THICKNESS_ENCODING_KEY)
    image.pixels.foreach_set(mm.ravel())
    if stamp is not None:
        del image[THICKNESS_ENCODING_KEY]
    obj[surface.BAKE_KEY] = json.dumps({k: v for k, v in record.items() if k != "thickness_encoding"})

    def restore():
        image.pixels.foreach_set(code)
        if stamp is not None:
            image[THICKNESS_ENCODING_KEY] = stamp
        obj[surface.BAKE_KEY] = text

    return restore


#: A neighbouring pixel pair is a step when the transmitted red changes by more than this share of the
#: larger of the two.  Why 25 %: light that crosses a part spreads sideways over about the part's
#: thickness and varies over the red diffusion length l (2.9-7.8 mm), so across a 0.5 mm pixel a smooth
#: term changes by about 0.5 / l of itself (6-17 %); 25 % is past that at the shortest l.
STEP_JUMP = 0.25
#: Pairs count only where the larger value is visible: the term above this (the frame's linear red at the
#: study's strength 10 sun; 0.02 is about 40/255 in sRGB).
STEP_VISIBLE = 0.02


def face_neighbours(obj) -> np.ndarray:
    """Sorted int64 keys a * F + b (a < b, F faces) of the pairs of ``obj``'s faces that share a corner
    position (welded to 1e-6 units, so across UV seams): a step between such faces is the surface's own
    interpolation; between others, an occlusion or a fold the camera sees across."""
    mesh = obj.data
    n_faces = len(mesh.polygons)
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    _, welded = np.unique(np.round(co.reshape(-1, 3) / 1e-6), axis=0, return_inverse=True)
    loops = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", loops)
    totals = np.empty(n_faces, dtype=np.int64)
    mesh.polygons.foreach_get("loop_total", totals)
    corner_face = np.repeat(np.arange(n_faces), totals)
    corner_vertex = welded.reshape(-1)[loops]
    order = np.argsort(corner_vertex, kind="stable")
    v, f = corner_vertex[order], corner_face[order]
    keys = []
    starts = np.flatnonzero(np.append(True, v[1:] != v[:-1]))
    for a, b in zip(starts, np.append(starts[1:], len(v))):
        around = np.unique(f[a:b])
        if len(around) > 1:
            i, j = np.triu_indices(len(around), 1)
            keys.append(around[i] * n_faces + around[j])
    return np.unique(np.concatenate(keys)) if keys else np.zeros(0, dtype=np.int64)


def step_metric(term, face, uv, covered, bake_size: int, neighbours=None, n_mesh_faces=None) -> dict:
    """Where the transmitted red ``term`` (H, W) jumps between neighbouring pixels (right and up pairs, both
    ``covered``, the larger term above STEP_VISIBLE): "steps" the pairs whose change is over STEP_JUMP of the
    larger, split by what the pair crosses ("face": the two pixels see different triangles, from ``face``,
    the face index per pixel; "texel": the same triangle but different texels of a ``bake_size`` map, from
    ``uv``; "inside": neither; with ``neighbours`` (:func:`face_neighbours`) "face" is split into "mesh",
    faces that share a corner, and "occlusion", faces that do not; ``n_mesh_faces``: the F of its keys);
    and the energy of the change, mean (dt)^2 over pairs that cross a face edge
    ("face_energy") and a texel line of one face ("texel_energy"), each over the mean inside both: about 1
    where the term ignores the mesh and the texels, large where its edges follow them."""
    texel = np.floor(np.asarray(uv)[..., :2] * bake_size).astype(np.int64)
    out = {"pairs": 0, "steps": 0, "face": 0, "texel": 0, "inside": 0, "mesh": 0, "occlusion": 0}
    n_faces = n_mesh_faces if n_mesh_faces is not None else int(face.max()) + 1
    energy = {"face": [0.0, 0], "texel": [0.0, 0], "inside": [0.0, 0]}
    for a, b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        ta, tb = term[a], term[b]
        top = np.maximum(ta, tb)
        counted = covered[a] & covered[b] & (top > STEP_VISIBLE)
        same_face = face[a] == face[b]
        same_texel = (texel[a] == texel[b]).all(axis=-1)
        step = counted & (np.abs(ta - tb) > STEP_JUMP * top)
        out["pairs"] += int(counted.sum())
        out["steps"] += int(step.sum())
        change = (ta - tb) ** 2
        classes = (("face", ~same_face), ("texel", same_face & ~same_texel), ("inside", same_face & same_texel))
        for key, where in classes:
            out[key] += int((step & where).sum())
            energy[key][0] += float(change[counted & where].sum())
            energy[key][1] += int((counted & where).sum())
        if neighbours is not None:
            lo, hi = np.minimum(face[a], face[b]), np.maximum(face[a], face[b])
            touching = np.isin(lo * n_faces + hi, neighbours)
            out["mesh"] += int((step & ~same_face & touching).sum())
            out["occlusion"] += int((step & ~same_face & ~touching).sum())
    inside = energy["inside"][0] / max(energy["inside"][1], 1)
    for key in ("face", "texel"):
        mean = energy[key][0] / max(energy[key][1], 1)
        out[f"{key}_energy"] = mean / inside if inside > 0 else float("nan")
    out["step_fraction"] = out["steps"] / max(out["pairs"], 1)
    return out


def _vertex_mm_and_no_hit(obj):
    """(mm per vertex of ``obj``'s mesh, no hit per vertex): the bake's rays again
    (``bake.vertex_thickness``)."""
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), demo_scene.HEAD_MM_PER_UNIT)
    if len(arrays.vertices_mm) != len(obj.data.vertices):
        raise ValueError("the evaluated mesh's vertices are not the object's: no per-vertex read")
    thick = bake.vertex_thickness(obj, arrays)
    return thick.mm, ~thick.hit | (thick.mm >= NO_HIT_MM)


def _face_and_uv(scene, obj, uv_map) -> tuple:
    """(face index (H, W) int, the bake's UV (H, W, 2), covered (H, W)) per pixel, from one-sample Emission
    frames: the face index through a FACE attribute (exact below 2^19 faces)."""
    mesh = obj.data
    # The index as (i mod 256, i div 256, 0): the frames come back as half floats, exact only to 2048.
    index = np.arange(len(mesh.polygons))
    attribute = mesh.attributes.new("transmission_study_face", "FLOAT_VECTOR", "FACE")
    split = np.stack([index % 256, index // 256, 0 * index], axis=1).astype(np.float32)
    attribute.data.foreach_set("vector", split.ravel())

    def face_of(tree):
        node = tree.nodes.new("ShaderNodeAttribute")
        node.attribute_type, node.attribute_name = "GEOMETRY", "transmission_study_face"
        return node.outputs["Vector"]

    def uv_of(tree):
        node = tree.nodes.new("ShaderNodeUVMap")
        node.uv_map = uv_map
        return node.outputs["UV"]

    # No reconstruction filter (EEVEE's 1.5 px would blend the indices of neighbouring faces at their edges).
    kept, scene.render.filter_size = scene.render.filter_size, 0.0
    try:
        face = _emission_frame(scene, obj, face_of)
        uv = _emission_frame(scene, obj, uv_of)
    finally:
        scene.render.filter_size = kept
        mesh.attributes.remove(mesh.attributes["transmission_study_face"])
    face_index = np.rint(face[..., 0]).astype(np.int64) + 256 * np.rint(face[..., 1]).astype(np.int64)
    return face_index, uv[..., :2], face[..., 3] > 0.999


def ear_close_up(folder: Path, *, size: int = 128, bake_size: int = 512, cycles_samples: int = 64,
                 strength: float = 10.0, out: Path | None = None, cycles: bool = True) -> dict:
    """The demo's back-lit ear close-up (``demo_scene.HEAD_CLOSE_UPS``' ear: 64 mm wide, its camera; the
    back light from ``BACK_LIGHT_DIRECTION`` at the demo's strength 10; a 512^2 bake as the demo's), with
    the study's white head and black world so that Cycles compares: EEVEE (1 sample, the transmission
    forced on) through the map baked as before (``bake._THICKNESS_TEXELS_FROM_MM``: the per-vertex mm
    interpolated over the texels, then encoded: "eevee_before") and as now (the per-vertex code spread
    sideways, then interpolated: "eevee_after"), its transmission forced off ("eevee_off", what the term
    adds to), and Cycles (base 0.9 / 0.9, radius x 12.38; ``cycles``).  Returns the frames (H, W, 4) by
    name, and "steps": {frame: :func:`step_metric` of its transmitted red (the frame's red less the off
    frame's)}; PNGs under ``out`` when given."""
    close = demo_scene.HEAD_CLOSE_UPS[1]
    frames, steps = {}, {}
    for state, name in ((True, "eevee_before"), (False, "eevee_after")):
        kept, bake._THICKNESS_TEXELS_FROM_MM = bake._THICKNESS_TEXELS_FROM_MM, state
        try:
            scene, head, sun = head_scene(folder, size=size, bake_size=bake_size, albedo=HEAD_ALBEDO)
        finally:
            bake._THICKNESS_TEXELS_FROM_MM = kept
        sun.rotation_euler = demo_scene.BACK_LIGHT_DIRECTION.to_track_quat("Z", "Y").to_euler()
        sun.data.energy = strength
        add_camera(scene, head.matrix_world @ Vector(close.centre), close.towards_camera,
                   close.width_mm / demo_scene.HEAD_MM_PER_UNIT, name="Ear Close-up")
        variants = ((name, True, None),) + ((("eevee_off", False, None), ("before_closest", True, "Closest"),
                                             ("before_vertex", True, "VERTEX")) if state else ())
        for key, forced, read in variants:
            result = apply_skin_material(head, "PRE_INTEGRATED", scene=scene, specular="PAPER",
                                         overrides={"transmission": forced})
            tree = result.material.node_tree
            tree.nodes["Skin Material"].inputs["Specular Intensity"].default_value = 0.0
            attribute = None
            if read == "Closest":  # the read: the texels themselves
                tree.nodes["Skin Thickness"].interpolation = "Closest"
            elif read == "VERTEX":  # no texels: the per-vertex code (of the mm, as that bake), GPU-interpolated
                codes = encode_thickness(*_vertex_mm_and_no_hit(head))
                mesh_attribute = head.data.attributes.new("transmission_study_code", "FLOAT", "POINT")
                mesh_attribute.data.foreach_set("value", codes.astype(np.float32))
                attribute = tree.nodes.new("ShaderNodeAttribute")
                attribute.attribute_type, attribute.attribute_name = "GEOMETRY", "transmission_study_code"
                for link in list(tree.nodes["Skin Thickness"].outputs["Color"].links):
                    tree.links.new(attribute.outputs["Fac"], link.to_socket)
            frames[key] = render.render_pixels(scene).astype(np.float64)
            if attribute is not None:
                tree.nodes.remove(attribute)
                head.data.attributes.remove(head.data.attributes["transmission_study_code"])
                bpy.data.materials.remove(result.material)  # its links are the attribute's no more
        if state:
            face, uv, covered = _face_and_uv(scene, head, bake.baked_record(head)["uv_map"])
            neighbours = face_neighbours(head)
    if cycles:
        material = cycles_material("Ear Cycles", demo_scene.HEAD_MM_PER_UNIT, cycles_radius_factor())
        frames["cycles"], _ = cycles_frame(scene, head, material, cycles_samples)
        bpy.data.materials.remove(material)
    for name in ("eevee_before", "before_closest", "before_vertex", "eevee_after"):
        term = frames[name][..., 0] - frames["eevee_off"][..., 0]
        steps[name] = step_metric(term, face, uv, covered, bake_size, neighbours, len(head.data.polygons))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name, pixels in frames.items():
            rgba = np.array(pixels, dtype=np.float32)
            rgba[..., 3] = 1.0
            render.save_png(rgba, out / f"ear_closeup_{name}.png")
    frames["steps"] = steps
    return frames


def steps_table(steps: dict) -> str:
    """:func:`ear_close_up`'s "steps" as a Markdown table."""
    rows = [[name, str(m["pairs"]), f"{m['steps']} ({m['step_fraction']:.1%})",
             f"{m['mesh']} / {m['occlusion']}", str(m["texel"]), str(m["inside"]), f"{m['face_energy']:.2f}",
             f"{m['texel_energy']:.2f}"] for name, m in steps.items()]
    return _table(["frame", "lit pairs", f"steps (> {STEP_JUMP:.0%})",
                   "across a face edge: joined / occluding", "across a texel line", "inside both",
                   "energy at face edges", "energy at texel lines"], rows)


# ------------------------------------------------------------------------------------------- the study


def _rgb(values, fmt="{:.3g}"):
    return " / ".join(fmt.format(float(v)) for v in values)


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


#: Flights of the walk model "without the cap" (its walks end by the weight floor w^n < 1e-6 first:
#: 17,900 flights at base colour 0.9).
NO_CAP_BOUNCES = 100000


def slab_study(thicknesses, *, size: int, cycles_samples: int, walks: int, factors, log=print) -> dict:
    """Per thickness: the EEVEE check (``eevee_slab``), Cycles at each radius factor, the walk model."""
    rows = []
    for d in thicknesses:
        start = time.perf_counter()
        slab = slab_scene(d, size=size)
        # T at the slab's own albedo (what EEVEE renders) and at Cycles' base colour (what it is compared with).
        row = {"d": d, "eevee": eevee_slab(slab), "t": model.transmittance(d, albedo=SLAB_ALBEDO),
               "t_cycles": model.transmittance(d, albedo=references.CYCLES_REFERENCE_ALBEDO), "cycles": {}, "walk": {},
               "walk_nocap": {}}
        for factor in factors:
            row["cycles"][factor] = cycles_slab(slab, factor, cycles_samples)
            row["walk"][factor] = walk_transmission(d, factor, walks=walks)
            row["walk_nocap"][factor] = walk_transmission(d, factor, walks=max(walks // 10, 2000),
                                                          max_bounces=NO_CAP_BOUNCES)
        row["seconds"] = time.perf_counter() - start
        log(f"  slab {d:g} mm: EEVEE error {row['eevee']['error']:.1e} (tolerance {row['eevee']['tolerance']:.1e}), "
            + ", ".join(f"Cycles x{f:g} red {row['cycles'][f]['mean'][0]:.4g}" for f in factors)
            + f" ({row['seconds']:.0f} s)")
        rows.append(row)
    tilted = slab_scene(2.0, size=size, tilt_deg=53.13)  # N.L = -0.6: E = 0.9 / 1.3
    return {"rows": rows, "tilted": eevee_slab(tilted)}


#: Issue 25's cost goal: the skin's frame with the transmission and its thickness read over without them,
#: on the back-lit slab.
COST_GOAL = 1.05
#: The report's slabs (``report_section``): thin, an ear's, thick.
REPORT_THICKNESSES_MM = (1.0, 3.0, 10.0)


def frame_cost(thickness_mm: float = 3.0, *, size: int = 256, samples: int = 4, repeats: int = 5) -> dict:
    """Frame times on the back-lit slab filling the frame: a white Diffuse BSDF (Lambert), the skin
    material with the transmission forced off and on (``bench_render.time_rounds``: the process's CPU
    time, interleaved rounds after a warm-up).  Returns {"seconds": {look: median}, "ratio": {look: (median, min, max)
    of the per-round ratio to Lambert}, "on_off": the same of the skin with the transmission over without,
    "nodes": {look: node count after inlining}, "counts": {look: what EEVEE compiles (``bench_shading.
    compiled_nodes``: the nodes the EEVEE output depends on, groups inlined), by kind}, "lookups": {look: image
    lookups among them}}: the counts are the cost no machine's noise moves."""
    from . import bench_render, bench_shading
    from skin_shading.blender.material import node_count

    slab = slab_scene(thickness_mm, size=size, samples=samples)
    source = slab.obj.material_slots[0].material
    materials = {"lambert": references.diffuse_material("Slab Lambert")}
    for look, state in (("skin", False), ("skin_transmission", True)):
        slab.obj.material_slots[0].material = source  # each look its own material
        materials[look] = apply_skin_material(slab.obj, "PRE_INTEGRATED", scene=slab.scene, curvature_per_mm=0.0,
                                              specular="PAPER", overrides={"transmission": state}).material
    counts = {k: bench_shading.compiled_nodes(m) for k, m in materials.items() if k != "lambert"}
    times = dict(zip(materials, bench_render.time_rounds(slab.scene, slab.obj, list(materials.values()), repeats,
                                                         cpu=True, warm_up=2 if repeats > 1 else 1)))
    return {"seconds": {k: float(np.median(t)) for k, t in times.items()},
            "ratio": {k: bench_render.ratio_spread(t, times["lambert"]) for k, t in times.items()},
            "on_off": bench_render.ratio_spread(times["skin_transmission"], times["skin"]),
            "nodes": {k: node_count(m) for k, m in materials.items() if k != "lambert"},
            "counts": {k: dict(counts[k]) for k in counts},
            "lookups": {k: counts[k]["LUT lookups"] + counts[k]["other lookups"] for k in counts}}


def report_section(*, thicknesses=REPORT_THICKNESSES_MM, size: int = 32, timing_size: int = 256, samples: int = 4,
                   repeats: int = 5) -> list[str]:
    """``bench report``'s section on light through thin parts (Markdown lines): the slab check per
    thickness (EEVEE against the model, as ``eevee_slab``) and the term's frame-time cost
    (``frame_cost`` on the 3 mm slab).  Cycles' comparison is the study's (docs/transmission.md): its
    1,024-sample slabs take longer than the whole report.  Replaces the open scene."""
    rows = []
    for d in thicknesses:
        check = eevee_slab(slab_scene(d, size=size))
        seen = check["on"].reshape(-1, 3).mean(axis=0) / np.asarray(SLAB_ALBEDO)
        rows.append([f"{d:g}", _rgb(model.transmittance(d, albedo=SLAB_ALBEDO)), _rgb(seen), f"{check['error']:.1e}",
                     f"{check['tolerance']:.1e}", f"{check['off_max']:.1e}"])
    cost = frame_cost(3.0 if 3.0 in thicknesses else thicknesses[0], size=timing_size, samples=samples,
                      repeats=repeats)
    ratio, nodes, on_off = cost["ratio"], cost["nodes"], cost["on_off"]
    compiled = lambda look: f"{sum(cost['counts'][look].values())} ({cost['lookups'][look]})"  # noqa: E731
    added = sum(cost["counts"]["skin_transmission"].values()) - sum(cost["counts"]["skin"].values())
    spread = lambda look: f"{ratio[look][0]:.2f} ({ratio[look][1]:.2f}-{ratio[look][2]:.2f})"  # noqa: E731
    return ["## Light through thin parts (transmission)", "",
            "A slab d thick, its thickness baked by the shipped bake, a radiance-1 sun straight behind it, the "
            f"camera in front ({size}x{size}, 1 sample); albedo {_rgb(SLAB_ALBEDO)}: the frame should be albedo x "
            "T(d) (`skin_shading.core.transmission`). Max error over the frame against that; tolerance 1e-3 (the "
            "group against its twin) + |T'(d)| x the baked thickness's spread; forced off, the frame must be black. "
            "Cycles Random Walk through the same slabs and the back-lit head: `docs/transmission.md` "
            "(`python -m evaluation.transmission_study`).", "",
            _table(["d (mm)", "T(d) R / G / B", "EEVEE / albedo", "max error", "tolerance", "forced off: max"], rows),
            "", f"Frame time (CPU) on the back-lit 3 mm slab filling a {timing_size}x{timing_size} frame ({samples} "
            f"samples, {repeats} interleaved rounds), per round / a white Diffuse BSDF's, median (min-max):", "",
            _table(["look", "frame time / Lambert", "nodes (groups inlined)", "compiled nodes (image lookups)"],
                   [["Lambert (Diffuse BSDF)", spread("lambert"), "", ""],
                    ["skin, transmission forced off", spread("skin"), str(nodes["skin"]), compiled("skin")],
                    ["skin, transmission forced on", spread("skin_transmission"), str(nodes["skin_transmission"]),
                     compiled("skin_transmission")]]),
            "", f"The transmission and its thickness read (one light): x{on_off[0]:.3f} ({on_off[1]:.3f}-{on_off[2]:.3f}) "
            f"the skin's frame time without them, per round (goal <= {COST_GOAL:g}: "
            f"{'met' if on_off[0] <= COST_GOAL else 'NOT met'}); they add {added} compiled nodes, "
            f"{cost['lookups']['skin_transmission'] - cost['lookups']['skin']} image lookup(s) "
            f"({nodes['skin_transmission'] - nodes['skin']} nodes in the tree).", ""]


def report(slabs, head, args, seconds, goal=None) -> str:
    factors = list(slabs["rows"][0]["cycles"]) if slabs["rows"] else []
    lines = [f"# Transmission study: measured {datetime.date.today().isoformat()}", "",
             f"`python -m evaluation.transmission_study{' --quick' if args.quick else ''}`: "
             f"{seconds:.0f} s on {platform.machine()} {platform.system()}, Blender {bpy.app.version_string}, "
             f"EEVEE {args.size}x{args.size} 1 sample, Cycles (CPU) {args.size}x{args.size} at {args.cycles_samples} "
             f"samples, walk model {args.walks} walks a channel.", "",
             "## 1. EEVEE against the model (slab, thickness baked by the shipped bake, sun straight behind)", "",
             f"Albedo {_rgb(SLAB_ALBEDO)}, radiance 1, E = 1: the frame should be albedo x T(d). Error: max over the "
             "frame's pixels and channels of |EEVEE - model|; tolerance: 1e-3 (the group against its twin) + "
             "|T'(d)| x the baked thickness's largest deviation from d over the texels seen.", ""]
    rows = []
    for row in slabs["rows"]:
        e = row["eevee"]
        seen = e["on"].reshape(-1, 3).mean(axis=0)
        rows.append([f"{row['d']:g}", f"{e['baked_spread_mm']:.1e}", _rgb(seen / np.asarray(SLAB_ALBEDO)),
                     _rgb(row["t"]), f"{e['error']:.1e}", f"{e['tolerance']:.1e}", f"{e['off_max']:.1e}",
                     "on" if e["plan_on"] else "OFF"])
    lines.append(_table(["d (mm)", "baked - d (mm)", "EEVEE / albedo (R / G / B)", "T(d)", "max error",
                         "tolerance", "forced off: max", "plan"], rows))
    tilted = slabs["tilted"]
    lines += ["", f"Sun turned 53.13 deg (N.L = -0.6, E = 0.692), d = 2 mm: max error {tilted['error']:.1e} "
              f"(tolerance {tilted['tolerance']:.1e}), forced off max {tilted['off_max']:.1e}.", ""]
    lines += ["## 2. Cycles Random Walk (Skin) through the slab", "",
              "Base colour 0.9, frame / 0.9, sun straight behind (strength pi), mean of the frame +- its standard "
              "error; 'walk model': `walk_transmission` (the calibration's walker with a far face, 256 flights "
              "as Cycles; 'no cap': until the weight floor).", ""]
    header = ["d (mm)", "profile T(d) R / G / B"]
    for f in factors:
        header += [f"Cycles, Radius x {f:g}", f"walk model x {f:g}", "walk model, no cap"]
    rows = []
    for row in slabs["rows"]:
        cells = [f"{row['d']:g}", _rgb(row["t_cycles"])]
        for f in factors:
            c = row["cycles"][f]
            cells += [" / ".join(f"{m:.3g}±{s:.1g}" for m, s in zip(c["mean"], c["stderr"])), _rgb(row["walk"][f]),
                      _rgb(row["walk_nocap"][f])]
        rows.append(cells)
    lines.append(_table(header, rows))
    rows = []
    for row in slabs["rows"]:
        cells = [f"{row['d']:g}"]
        for f in factors:
            ratio = row["cycles"][f]["mean"][0] / row["t_cycles"][0] if row["t_cycles"][0] > 0 else float("inf")
            cells.append(f"{ratio:.3g}")
        rows.append(cells)
    lines += ["", "Red, Cycles / T(d):", "", _table(["d (mm)"] + [f"Radius x {f:g}" for f in factors], rows)]
    if goal:
        lines += ["", "## 2b. The goal: through the baked slab against calibrated Cycles at two base colours", "",
                  f"EEVEE (transmission forced on, albedo A grey, frame / A) and the model T(d) at A against Cycles' "
                  f"Random Walk (Skin) at base A, the radius mapped at A (frame / A; {args.goal_size}x{args.goal_size} px, "
                  f"{args.goal_samples} samples). Goal: red within {GOAL_RATIO:.0%} of Cycles; green and blue where "
                  f"Cycles' standard error is under {GOAL_MAX_STDERR:.0%} ('-' elsewhere).", "", goal_table(goal), "",
                  f"Goal {'met' if goal_met(goal) else 'NOT met'} (red and the measured green / blue).",
                  "The curves: transmission_slab.png."]
    lines += ["", "## 3. The scanned head, back-lit", ""]
    if head is None:
        lines.append(f"Skipped: the scanned head is not at {demo_scene.assets_dir()} (set SKIN_SHADING_ASSETS).")
    else:
        p, q, n = head["ear_thickness_mm"], head["filtered_thickness_mm"], head["pixels"]
        lines += [f"{head['size']}x{head['size']} px. Ear: {n['ear']} px (baked thickness 10 / 50 / 90 %: "
                  f"{p[0]:.1f} / {p[1]:.1f} / {p[2]:.1f} mm at the nearest texel, {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f} mm "
                  f"filtered as the material reads it; mean E {head['ear_e']:.2f}), of which {n['dark ear']} "
                  f"black without the transmission (red < {DARK_RED:g}); forehead {n['forehead']} px. White head, "
                  "no specular; Cycles / 0.9.", "", f"Plan: {head['reason']}", ""]
        keys = ("ear", "dark ear", "forehead")
        rows = [["EEVEE, transmission on"] + [_rgb(head["eevee_on"][k]) for k in keys],
                ["EEVEE, transmission forced off"] + [_rgb(head["eevee_off"][k]) for k in keys],
                ["EEVEE, on - off (the term)"] + [_rgb(head["eevee_term"][k]) for k in keys]]
        for f, c in head["cycles"].items():
            rows.append([f"Cycles, Radius x {f:g} ({c['samples']} samples)"]
                        + [" / ".join(f"{m:.3g}±{s:.1g}" for m, s in zip(c[k], c["stderr"][k])) for k in keys])
        for name, values in head["predicted"].items():
            rows.append([f"predicted: {name}"] + [_rgb(values[k]) for k in keys])
        lines.append(_table(["", "ear mean R / G / B", "ear black without it", "forehead"], rows))
        for f, c in head["cycles"].items():
            lines += ["", f"Ear red, EEVEE / Cycles (radius x {f:g}): {head['eevee_on']['ear'][0] / c['ear'][0]:.2f}; "
                      f"the forehead's over the ear's (EEVEE): {head['eevee_on']['forehead'][0] / head['eevee_on']['ear'][0]:.2%}."]
        loss = head.get("filter_loss", {})
        lines.append(f"The filtered read's loss (the term at the nearest texel over the term as read): ear x{loss.get('ear', float('nan')):.2f}, "
                     f"its pixels black without it x{loss.get('dark ear', float('nan')):.2f}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.transmission_study",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="three thicknesses, few samples, small frames")
    parser.add_argument("--out", type=Path, default=Path("renders/transmission"),
                        help="folder for transmission.md and the head's frames (default renders/transmission)")
    parser.add_argument("--size", type=int, help="slab frame size, px (default 32; quick: --cycles-samples)")
    parser.add_argument("--cycles-samples", type=int, help="Cycles samples of the slab (default 1024; quick 32); the head gets a quarter")
    parser.add_argument("--walks", type=int, help="walk model walks a channel (default 200000; quick 20000)")
    parser.add_argument("--head-size", type=int, help="head frame size, px (default 128; quick 64)")
    parser.add_argument("--goal-size", type=int, help="the goal's slab frames, px (default 16; quick 8)")
    parser.add_argument("--goal-samples", type=int,
                        help="Cycles samples of the goal's slabs (default 512: red's standard error < 5 %% at 5 mm; quick: --cycles-samples)")
    args = parser.parse_args(argv)
    args.size = args.size or (16 if args.quick else 32)
    args.cycles_samples = args.cycles_samples or (32 if args.quick else 1024)
    args.walks = args.walks or (20000 if args.quick else 200000)
    args.head_size = args.head_size or (64 if args.quick else 128)
    args.goal_size = args.goal_size or (8 if args.quick else 16)
    args.goal_samples = args.goal_samples or (args.cycles_samples if args.quick else 512)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    factors = (1.0, cycles_radius_factor())
    thicknesses = QUICK_THICKNESSES_MM if args.quick else THICKNESSES_MM
    print(f"slab: {len(thicknesses)} thicknesses, Cycles radius x {', '.join(f'{f:g}' for f in factors)}")
    slabs = slab_study(thicknesses, size=args.size, cycles_samples=args.cycles_samples, walks=args.walks,
                       factors=factors)
    print(f"goal: Cycles at base colours {', '.join(f'{b:g}' for b in GOAL_BASE_COLORS)}, the radius mapped at each")
    goal = cycles_goal((1.0,) if args.quick else GOAL_THICKNESSES_MM, size=args.goal_size,
                       samples=args.goal_samples)
    plot_goal(goal, args.out / "transmission_slab.png")
    folder = demo_scene.assets_dir()
    head = None
    if (folder / "LeePerrySmith.glb").is_file():
        print("head: back-lit, EEVEE and Cycles")
        head = head_study(folder, size=args.head_size, cycles_samples=max(16, args.cycles_samples // 4),
                          radius_factors=factors, walks=max(args.walks // 10, 2000), out=args.out)
        print("ear close-up: the map baked as before and now, Cycles")
        frames = ear_close_up(folder, size=args.head_size, bake_size=256 if args.quick else 512,
                              cycles_samples=max(16, args.cycles_samples // 16), out=args.out)
        plot_ear(frames, args.out / "transmission_ear.png")
        print(steps_table(frames["steps"]))
    else:
        print(f"head: skipped, the scanned head is not at {folder} (set SKIN_SHADING_ASSETS)")
    text = report(slabs, head, args, time.perf_counter() - start, goal=goal)
    print()
    print(text)
    path = args.out / "transmission.md"
    path.write_text(text)
    print(f"-> {path}")
    failed = [row["d"] for row in slabs["rows"] if row["eevee"]["error"] > row["eevee"]["tolerance"]]
    if failed:
        print(f"EEVEE off the model beyond the tolerance at {', '.join(f'{d:g}' for d in failed)} mm")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
