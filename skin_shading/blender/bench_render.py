"""``python -m skin_shading bench render``: EEVEE frame time of the skin material against Principled BSDFs.

One process, one scene: a sphere that fills a square frame, lit by a shadow-casting sun and a grey
world, rendered with each material in turn (median of N renders after a warm-up render that
compiles the shaders).  Ray tracing, ambient occlusion and bloom are off and the sample count is
small, so fixed per-frame passes are small next to shading.  The skin material runs its full plan:
per-channel normals from a normal map, baked curvature texture, shadows, world light.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import bpy

from . import bake, render
from .material import apply_skin_material


def _normal_map(size=512, seed=3):
    rng = np.random.default_rng(seed)
    slopes = rng.normal(0.0, 0.3, (size, size, 2))
    normals = np.dstack([slopes, np.ones((size, size))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    image = bpy.data.images.new("bench normal map", size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    return image


def _principled(subsurface: bool, normal_image):
    material = bpy.data.materials.new("Principled SSS" if subsurface else "Principled")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.8, 0.56, 0.47, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.5
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = normal_image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    if subsurface:
        bsdf.inputs["Subsurface Weight"].default_value = 1.0
        bsdf.inputs["Subsurface Radius"].default_value = (1.0, 0.2, 0.1)
        bsdf.inputs["Subsurface Scale"].default_value = 0.05
    return material


def build_scene(size: int, samples: int):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, size, size, samples, fast=True)
    render.plain_world(scene, (0.1, 0.1, 0.1))
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=128, ring_count=64)
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    bpy.ops.object.camera_add(location=(0, -10, 0), rotation=(np.pi / 2, 0, 0))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 1.6  # the sphere covers the whole frame
    scene.camera = camera
    bpy.ops.object.light_add(type="SUN", rotation=(0.9, 0.0, 0.6))
    bpy.context.active_object.data.energy = 3.0
    bpy.context.view_layer.objects.active = sphere
    return scene, sphere


def _timed_render(scene) -> float:
    start = time.perf_counter()
    render.render_pixels(scene)
    return time.perf_counter() - start


def time_materials(scene, sphere, materials, repeats: int) -> list[float]:
    """Median frame time per material, renders interleaved round by round (so drift hits all alike)."""
    for material in materials:  # warm-up: compile every shader once
        sphere.material_slots[0].material = material
        render.render_pixels(scene)
    times = [[] for _ in materials]
    for _ in range(repeats):
        for index, material in enumerate(materials):
            sphere.material_slots[0].material = material
            times[index].append(_timed_render(scene))
    return [statistics.median(t) for t in times]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skin_shading bench render", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024, help="frame size in pixels (default 1024)")
    parser.add_argument("--samples", type=int, default=4, help="EEVEE samples per frame (default 4)")
    parser.add_argument("--repeats", type=int, default=5, help="timed renders per material (median; default 5)")
    args = parser.parse_args(argv)
    scene, sphere = build_scene(args.size, args.samples)
    normal_image = _normal_map()
    principled = _principled(False, normal_image)
    subsurface = _principled(True, normal_image)
    sphere.data.materials.append(principled)
    bake.bake(sphere, bake.BakeSettings(size=512, mm_per_unit=20.0, maps=("curvature", "normals")), scene)
    full = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides={"curvature_texture": True})
    skin = full.material
    skin_full = skin.copy()  # keep the full plan while the level-of-detail one is built
    sphere.material_slots[0].material = principled
    lean = apply_skin_material(sphere, "WRAP", scene=scene)
    plan = full.plan
    materials = [principled, subsurface, skin_full, lean.material]
    seconds = time_materials(scene, sphere, materials, args.repeats)
    rows = list(zip(["Principled BSDF (no subsurface)", "Principled BSDF, Subsurface Weight 1",
                     f"skin, full plan ({full.group.name})", f"skin, level of detail ({lean.group.name})"], seconds))
    base = rows[0][1]
    print(f"EEVEE ({render.eevee_engine_id()}), {args.size}x{args.size}, {args.samples} samples, "
          f"median of {args.repeats} interleaved renders after a warm-up, Blender {bpy.app.version_string}")
    print("skin plan: " + "; ".join(plan.lines()))
    print(f"{'material':58s} {'seconds':>8s} {'ratio':>6s}")
    for name, seconds in rows:
        print(f"{name:58s} {seconds:8.3f} {seconds / base:6.2f}")
    skin = rows[2][1]
    print(f"skin / Principled = {skin / base:.2f} (target <= 1.15); "
          f"skin / Principled subsurface = {skin / rows[1][1]:.2f} (target < 1)")
    return 0
