"""The demo's scene and the paper's three looks (Figures 2-4), used by the demo, the reference frames,
the studies and the benches.

``python -m skin_shading demo`` runs the whole pipeline of ``demo_pipeline`` (bake, looks, close-ups,
contact sheet; its entry point is ``demo.main``); this module keeps the scene builders it shares with the
reference-frame tests, ``transmission_study`` and ``texture_truth_head``.  It imports neither ``demo`` nor
``demo_pipeline``, so they can both import it (``demo`` re-exports its names).

Looks: ``texture`` (texture mapping with plain Lambert lighting, Fig. 2), ``wrap``
(Algorithm 1, Fig. 3) and ``pre_integrated`` (Algorithm 2, Fig. 4).  The subject is the
scanned head of ../shared/assets when present (or $SKIN_SHADING_ASSETS), else Suzanne.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import os
import time
from pathlib import Path

import bpy
from mathutils import Vector

from skin_shading.errors import SkinShadingError
from skin_shading.blender import render
from skin_shading.blender.material import apply_skin_material

from . import references


# The demo's close-ups and back light, here so that the studies (transmission_study) and the demo
# (demo_pipeline) share them without importing each other.
@dataclass(frozen=True)
class CloseUp:
    name: str
    centre: tuple  # object space, Blender units
    towards_camera: tuple  # unit vector from the centre to the camera
    width_mm: float


#: Close-ups of the scanned head (object space of LeePerrySmith.glb, which faces -Y, up +Z; found from
#: its vertices: the nose tip at (-0.09, -2.59, 1.10), the left ear's rim at (-1.90, 0.16, 1.51), the
#: mouth's midline at z = 0.43).  The key light comes from the front left, so the nose's shadow falls
#: on the right cheek (+X).
HEAD_CLOSE_UPS = (
    CloseUp("nose and its shadow", (0.25, -2.3, 0.95), (0.0, -1.0, 0.0), 60.0),
    CloseUp("ear", (-1.85, 0.25, 1.45), (-0.85, -0.5, 0.15), 64.0),
    CloseUp("lips", (-0.1, -2.3, 0.43), (0.0, -1.0, 0.0), 52.0),
)
#: Direction towards the back light of the back-lit frames: behind the subject (+Y), 15 degrees to its
#: right, level (the camera looks along +Y: L.V = -0.97).  From there the light reaches the left ear's
#: back (the head does not block it) and the ear's close-up camera sees the far side of what it lights.
BACK_LIGHT_DIRECTION = Vector((0.2588, 0.9659, 0.0)).normalized()

#: The live controls a look does not set (so that one look does not inherit another's).
LOOK_DEFAULTS = {"Wrap": 0.5, "Scatter Width": 0.3}
#: look -> (model, values of the material group's live controls)
LOOKS = {
    "texture": ("WRAP", {"Wrap": 0.0, "Scatter Width": 0.0}),
    "wrap": ("WRAP", {}),
    "pre_integrated": ("PRE_INTEGRATED", {}),
}
#: Direction towards the key light (front, left, above), world space.
KEY_LIGHT_DIRECTION = Vector((-0.55, -0.65, 0.52)).normalized()
#: A head is about 195 mm long, brow to the back of the skull; the shared head's is 4.28 units
#: (its 8.55-unit width is the shoulders').
HEAD_MM_PER_UNIT = 195.0 / 4.28


def assets_dir() -> Path:
    env = os.environ.get("SKIN_SHADING_ASSETS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "assets" / "lee_perry_smith"


def _image(path: Path, data: bool):
    image = bpy.data.images.load(str(path), check_existing=True)
    if data:
        image.colorspace_settings.is_data = True
    return image


def add_head(folder: Path):
    """Import the scanned head and give it a Principled material with its albedo and normal map."""
    import addon_utils

    mesh_path = folder / "LeePerrySmith.glb"
    if not mesh_path.is_file():
        raise SkinShadingError(f"the scanned head is not at {mesh_path}; set SKIN_SHADING_ASSETS")
    addon_utils.enable("io_scene_gltf2", default_set=False)
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(mesh_path))
    imported = [ob for ob in bpy.data.objects if ob not in before]
    head = next(ob for ob in imported if ob.type == "MESH")
    for ob in imported:
        if ob is not head:
            bpy.data.objects.remove(ob)
    material = references.new_material("Lee Perry-Smith")
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    albedo = tree.nodes.new("ShaderNodeTexImage")
    albedo.image = _image(folder / "Map-COL.jpg", data=False)
    tree.links.new(albedo.outputs["Color"], bsdf.inputs["Base Color"])
    references.connect_normal_map(material, bsdf, _image(folder / "Infinite-Level_02_Tangent_SmoothUV.jpg", data=True))
    head.data.materials.clear()
    head.data.materials.append(material)
    return head


def add_subject(kind: str, location=(0.0, 0.0, 0.0)):
    """A mesh to shade and its curvature (1/mm) for a constant-curvature material."""
    if kind == "head":
        head = add_head(assets_dir())
        # A face is curved like a sphere of roughly 40 mm radius at the cheeks and forehead.
        return head, 1.0 / 40.0
    if kind == "suzanne":
        bpy.ops.mesh.primitive_monkey_add(size=2.0, location=location)
        obj = bpy.context.active_object
    elif kind == "sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, location=location, segments=64, ring_count=32)
        obj = bpy.context.active_object
    else:
        raise SkinShadingError(f"unknown subject {kind!r}: use head, suzanne or sphere")
    bpy.ops.object.shade_smooth()
    # Read as a 1-unit-radius object at 1 unit = 20 mm: curvature 0.05 / mm.
    return obj, 0.05


def add_key_light(strength: float = 3.0):
    bpy.ops.object.light_add(type="SUN")
    sun = bpy.context.active_object
    sun.name = "Key Light"
    sun.rotation_euler = KEY_LIGHT_DIRECTION.to_track_quat("Z", "Y").to_euler()
    sun.data.energy = strength
    return sun


def frame_camera(scene, objects, margin=1.15):
    """An orthographic camera looking along +Y at the bounding box of ``objects``."""
    points = [ob.matrix_world @ Vector(corner) for ob in objects for corner in ob.bound_box]
    lo = Vector([min(p[i] for p in points) for i in range(3)])
    hi = Vector([max(p[i] for p in points) for i in range(3)])
    centre = (lo + hi) / 2
    bpy.ops.object.camera_add(location=(centre.x, lo.y - 10.0, centre.z), rotation=(math.pi / 2, 0.0, 0.0))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    aspect = scene.render.resolution_x / scene.render.resolution_y
    camera.data.ortho_scale = margin * max(hi.x - lo.x, (hi.z - lo.z) * aspect)
    camera.data.clip_end = 100.0
    scene.camera = camera
    return camera


def build_scene(subjects, size: int, samples: int):
    """A fresh scene with the subjects in a row, the key light and the camera."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, size, size, samples, fast=True)
    render.plain_world(scene, (0.02, 0.02, 0.02))
    objects = []
    spacing = 2.6
    for index, kind in enumerate(subjects):
        x = (index - (len(subjects) - 1) / 2) * spacing
        obj, curvature = add_subject(kind, location=(x, 0.0, 0.0))
        objects.append((obj, curvature))
    if len(objects) > 1:
        scene.render.resolution_x = size * len(objects)
    sun = add_key_light()
    frame_camera(scene, [ob for ob, _ in objects])
    return scene, objects, sun


def apply_look(scene, objects, look: str, light):
    """The paper's look ``look``: its model, with the paper's Blinn-Phong specular, and the look's
    live controls set on the material's group node."""
    model, controls = LOOKS[look]
    for obj, curvature in objects:
        result = apply_skin_material(obj, model, scene=scene, light=light, curvature_per_mm=curvature,
                                     specular="PAPER")
        group = result.material.node_tree.nodes["Skin Material"]
        for name, value in {**LOOK_DEFAULTS, **controls}.items():
            group.inputs[name].default_value = value


def render_looks(scene, objects, light, looks=tuple(LOOKS)):
    """Render each look; returns {look: (pixels RGBA float, seconds)}."""
    frames = {}
    for look in looks:
        apply_look(scene, objects, look, light)
        start = time.perf_counter()
        pixels = render.render_pixels(scene)
        frames[look] = (pixels, time.perf_counter() - start)
    return frames
