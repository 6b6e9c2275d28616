"""``python -m skin_shading bench render``: EEVEE frame time of the skin material against Principled BSDFs.

One process, one scene: a sphere that fills a square frame, lit by a shadow-casting sun and a grey
world, rendered with each material in turn (median of N renders after two untimed rounds that compile
the shaders).  Ray tracing, ambient occlusion and bloom are off and the sample count is
small.  What EEVEE spends on any material (shadow maps, pre-pass, film: on llvmpipe most of the
frame) is measured with a constant Emission material, and each material's shading time is its frame
time minus that floor: the second column of ratios measures shading alone.  The skin material runs
its full plan: per-channel normals from a normal map, baked curvature texture, shadows, shadow-edge
scattering, world light, its physical specular computed in the material (the default where the scene
allows), and again with that specular as EEVEE's two BSDF lobes (rendered Dithered).  Its last row is the same plan with the transmission forced on (the sphere's
thickness map baked; 40 mm through, so the plan would leave it out): the term's cost, one Skin
Transmission group and the thickness texture.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np

import bpy

from skin_shading.blender import bake, render
from skin_shading.blender.material import apply_skin_material

from . import references


def _normal_map(size=512, seed=3):
    return references.noise_normal_map("bench normal map", size, 0.3, seed)


def _principled(subsurface: bool, normal_image):
    material = references.principled_material("Principled SSS" if subsurface else "Principled", (0.8, 0.56, 0.47),
                                              normal_image, roughness=0.5)
    if subsurface:
        bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
        bsdf.inputs["Subsurface Weight"].default_value = 1.0
        bsdf.inputs["Subsurface Radius"].default_value = (1.0, 0.2, 0.1)
        bsdf.inputs["Subsurface Scale"].default_value = 0.05
    return material


def _emission():
    """The floor: a constant Emission material, shaded for free, so its frame is EEVEE's fixed cost."""
    material = references.new_material("Emission (fixed cost)")
    tree = material.node_tree
    tree.nodes.clear()
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Color"].default_value = (0.5, 0.4, 0.3, 1.0)
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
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


def _cpu_seconds() -> float:
    """The process's CPU time, user + system: llvmpipe's render threads included, and far steadier than
    wall time on a machine other jobs share."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _timed_render(scene, cpu: bool = False) -> float:
    clock = _cpu_seconds if cpu else time.perf_counter
    start = clock()
    render.render_pixels(scene)
    return clock() - start


def time_rounds(scene, sphere, materials, repeats: int, *, cpu: bool = False, warm_up: int = 2) -> list[list[float]]:
    """Frame times per material and round, renders interleaved round by round (so drift hits all
    alike), after ``warm_up`` untimed rounds (default two) that compile the shaders (EEVEE then optimises each in the
    background, and a timed render that pays for that reads up to twice its time):
    ``times[material][round]``, wall seconds, or the process's CPU seconds with ``cpu``."""
    for _ in range(warm_up):
        for material in materials:
            sphere.material_slots[0].material = material
            render.render_pixels(scene)
    times = [[] for _ in materials]
    for _ in range(repeats):
        for index, material in enumerate(materials):
            sphere.material_slots[0].material = material
            times[index].append(_timed_render(scene, cpu))
    return times


def time_materials(scene, sphere, materials, repeats: int, warm_up: int = 2) -> list[float]:
    """Median frame time per material (``time_rounds``)."""
    return [statistics.median(t) for t in time_rounds(scene, sphere, materials, repeats, warm_up=warm_up)]


def ratio_spread(times, base_times) -> tuple[float, float, float]:
    """(median, min, max) over the rounds of one material's frame time / the base's in the same round."""
    ratios = [a / b for a, b in zip(times, base_times)]
    return statistics.median(ratios), min(ratios), max(ratios)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skin_shading bench render", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024, help="frame size in pixels (default 1024)")
    parser.add_argument("--samples", type=int, default=4, help="EEVEE samples per frame (default 4)")
    parser.add_argument("--repeats", type=int, default=5, help="timed renders per material (median; default 5)")
    parser.add_argument("--warm-up", type=int, default=2, help="untimed rounds first (default 2)")
    args = parser.parse_args(argv)
    if not (16 <= args.size <= 4096) or not (1 <= args.samples <= 1024) or not (1 <= args.repeats <= 100):
        parser.error("--size must be 16-4096, --samples 1-1024, --repeats 1-100")
    scene, sphere = build_scene(args.size, args.samples)
    normal_image = _normal_map()
    principled = _principled(False, normal_image)
    subsurface = _principled(True, normal_image)
    sphere.data.materials.append(principled)
    bake.bake(sphere, bake.BakeSettings(size=512, mm_per_unit=20.0, maps=("curvature", "normals", "thickness")), scene)
    # The most expensive plan: shadow-edge scattering forced on (at EEVEE's default of one shadow ray a
    # sample the plan leaves it out, and it changes no pixel there, but its nodes still cost).
    every = {"curvature_texture": True, "shadow_scatter": True}
    full = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides=every)
    skin = full.material
    skin_full = skin.copy()  # keep the full plan while the level-of-detail one is built
    sphere.material_slots[0].material = principled
    lean = apply_skin_material(sphere, "WRAP", scene=scene)
    sphere.material_slots[0].material = principled  # each look its own material (and groups)
    paper = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides=every, specular="PAPER")
    plan = full.plan
    sphere.material_slots[0].material = principled
    through = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides={**every, "transmission": True})
    sphere.material_slots[0].material = principled
    lobes = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides={**every, "bsdf_specular": True})
    lambert = references.diffuse_material("Diffuse BSDF (Lambert)", normal_image)
    materials = [_emission(), principled, subsurface, skin_full, lobes.material, paper.material, lean.material, lambert,
                 through.material]
    seconds = time_materials(scene, sphere, materials, args.repeats, max(args.warm_up, 0))
    names = ["Emission (EEVEE's fixed cost)", "Principled BSDF (no subsurface)", "Principled BSDF, Subsurface Weight 1",
             f"skin, full plan, physical specular in the material ({skin_full.surface_render_method.title()}: "
             "the default)",
             f"skin, full plan, EEVEE's BSDF lobes ({lobes.material.surface_render_method.title()})",
             f"skin, full plan, the paper's Blinn-Phong ({paper.material.surface_render_method.title()})",
             f"skin, level of detail (wrap lighting, {lean.material.surface_render_method.title()})",
             "Diffuse BSDF (Lambert), the same normal map",
             f"skin, full plan + transmission forced on ({through.material.surface_render_method.title()})"]
    floor, base = seconds[0], seconds[1]
    print(f"EEVEE ({render.eevee_engine_id()}), {args.size}x{args.size}, {args.samples} samples, "
          f"median of {args.repeats} interleaved renders after two warm-up rounds, Blender {bpy.app.version_string}")
    print("skin plan: " + "; ".join(plan.lines()))
    print(f"skin render method: {skin_full.surface_render_method} (transparency overlap "
          f"{'on' if skin_full.use_transparency_overlap else 'off'})")

    def shading_ratio(a, b):  # NaN where noise leaves no shading time to compare
        return (a - floor) / (b - floor) if b > floor else float("nan")

    print(f"{'material':66s} {'seconds':>8s} {'frame ratio':>12s} {'shading ratio':>14s}")
    for name, value in zip(names, seconds):
        print(f"{name:66s} {value:8.3f} {value / base:12.2f} {shading_ratio(value, base):14.2f}")
    skin = seconds[3]
    print(f"level of detail / full plan = {seconds[6] / skin:.2f} per frame (what the LOD saves: "
          f"{1 - seconds[6] / skin:.0%}); paper specular / physical = {seconds[5] / skin:.2f}")
    print(f"skin / Principled = {skin / base:.2f} per frame (target <= 1.15), "
          f"{shading_ratio(skin, base):.2f} in shading time; "
          f"skin / Principled subsurface = {skin / seconds[2]:.2f} per frame (target < 1), "
          f"{shading_ratio(skin, seconds[2]):.2f} in shading time")
    print(f"skin / Lambert (Diffuse BSDF) = {skin / seconds[7]:.2f} per frame, "
          f"{shading_ratio(skin, seconds[7]):.2f} in shading time")
    print(f"transmission forced on / off = {seconds[8] / skin:.3f} per frame (+{seconds[8] - skin:.4f} s), "
          f"{shading_ratio(seconds[8], skin):.2f} in shading time; its plan: "
          f"{through.plan.effects['transmission'].reason}")
    return 0
