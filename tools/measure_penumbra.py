"""EEVEE's shadow penumbra on a plane under an occluder's edge: its 10-90 % width in mm against h x theta.

    .venv/bpy-5.0/bin/python tools/measure_penumbra.py

A white plane at 45.6 mm per unit, an edge at height h above it, a sun from straight above with
angular diameter theta, 16 samples, an orthographic 256^2 view 40 mm wide (0.156 mm a pixel).
TECHNICAL.md ("Shadows: the visibility and the penumbra") quotes its table.
"""
import math, sys, time
import numpy as np
import bpy
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))
from skin_shading.blender import render

def run(height_mm, angle_deg, mm_per_unit=45.6, res=256, span_mm=40.0, filt=None):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, res, res, 16)
    u = 1.0 / mm_per_unit
    bpy.ops.mesh.primitive_plane_add(size=200 * u)
    plane = bpy.context.active_object
    mat = bpy.data.materials.new("white"); mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]; bsdf.inputs["Base Color"].default_value = (1, 1, 1, 1)
    bsdf.inputs["Roughness"].default_value = 1.0; bsdf.inputs["Specular IOR Level"].default_value = 0.0
    plane.data.materials.append(mat)
    # Occluder: a thin slab whose edge sits at x = 0, height h.
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(-50 * u, 0, height_mm * u))
    occ = bpy.context.active_object; occ.scale = (100 * u, 200 * u, 0.5 * u)
    occ.visible_camera = False
    bpy.ops.object.light_add(type="SUN", rotation=(0, 0, 0))
    sun = bpy.context.active_object; sun.data.energy = 3.0; sun.data.angle = math.radians(angle_deg)
    if filt is not None:
        sun.data.shadow_filter_radius = filt
    bpy.ops.object.camera_add(location=(0, 0, 300 * u))
    cam = bpy.context.active_object; cam.data.type = "ORTHO"; cam.data.ortho_scale = span_mm * u
    scene.camera = cam
    world = bpy.data.worlds.new("w"); scene.world = world; world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    px = render.render_pixels(scene)[..., 0]
    row = px[res // 4: 3 * res // 4].mean(axis=0)
    lit = row.max(); v = row / lit
    xs = (np.arange(res) + 0.5) / res * span_mm - span_mm / 2
    x10 = np.interp(0.1, v, xs); x90 = np.interp(0.9, v, xs)
    return x90 - x10, x10, x90

print(f"sun default angle {math.degrees(bpy.types.SunLight.bl_rna.properties['angle'].default):.3f} deg, "
      f"filter radius default {bpy.types.Light.bl_rna.properties['shadow_filter_radius'].default if 'shadow_filter_radius' in bpy.types.Light.bl_rna.properties else 'n/a'}")
for h in (5.0, 20.0, 60.0):
    for a in (0.526, 2.0, 10.0):
        t = time.time(); w, lo, hi = run(h, a)
        print(f"h {h:5.1f} mm angle {a:6.3f} deg: 10-90 % width {w:6.2f} mm (geometric h*angle*0.8 {h*math.radians(a)*0.8:6.2f})  [{time.time()-t:.1f}s]", flush=True)
