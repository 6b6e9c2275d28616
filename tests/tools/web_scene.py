"""The scene tests/test_web.py renders twice: here with EEVEE, and from the exported .glb in headless Chromium.

Run by the test in a subprocess under bpy 5.2 (the glTF exporter's teardown crashes bpy 4.2; the script ends
with os._exit): ``python web_scene.py '{"repo": ..., "out": ..., "subject": "sphere" | "head", ...}'`` (also "size", the
frames' pixels, 128; "bake_size"; "assets", the head's folder; "picture_size": the specular case once more
at that size, ``eevee_picture.npy``; "renders": false, no EEVEE frame: the export only).

Writes into ``out``: ``scene.glb`` and its sidecars (the skin export, the scene camera, MikkTSpace tangents),
``eevee_<case>.npy`` (linear float RGBA, Standard view transform, 1 sample, no pixel filter, rows from the
bottom) for each case, ``lut.npy`` (the exported LUT read back from its sidecar), ``scene.json`` (the sun
in glTF's axes, the world, the cases' controls), ``thickness_mm.exr`` and ``thickness_code.png`` (a
thickness map in schema 2's two encodings, for the test's edited copies of the export) with their values
read back (``.npy``).
"""

import json
import math
import os
import sys
from pathlib import Path

args = json.loads(sys.argv[1])
sys.path.insert(0, args["repo"])
out = Path(args["out"])
out.mkdir(parents=True, exist_ok=True)

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402

import skin_shading  # noqa: E402
from skin_shading.blender import bake, gltf, images, render  # noqa: E402
from skin_shading.core import imagefile  # noqa: E402

SIZE = int(args.get("size", 128))
SUN_STRENGTH = 3.0
#: Towards the sun (Blender's axes): from the camera's left, in front and above, so the terminator shows.
SUN_TOWARDS = Vector((-0.75, -0.45, 0.5)).normalized()
WORLD = (0.05, 0.05, 0.05)
#: The cases: controls set on the group (and in the viewer), and whether the sun casts a shadow.
CASES = {
    "diffuse": {"controls": {"Specular Intensity": 0.0}, "shadow": False},
    "specular": {"controls": {"Specular Intensity": 1.0}, "shadow": False},
    "shadow": {"controls": {"Specular Intensity": 0.0}, "shadow": True},
}

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
render.configure_eevee(scene, SIZE, SIZE, 1, fast=True)
render.plain_world(scene, WORLD)
# Anisotropic filtering off: llvmpipe's anisotropic path filters magnified textures with an elliptical
# footprint (node_groups/skin_pre_integrated.py); a browser's bilinear read does not.
if hasattr(scene.render, "anisotropic_filter"):
    scene.render.anisotropic_filter = "FILTER_0"
scene.eevee.shadow_ray_count = 4  # soft shadow edges: the penumbra LUT is exported and used

if args["subject"] == "head":
    from evaluation import demo_scene

    obj = demo_scene.add_head(Path(args["assets"]))
    mm_per_unit = demo_scene.HEAD_MM_PER_UNIT
    bake_size = int(args.get("bake_size", 256))
else:
    rng = np.random.default_rng(7)
    slopes = rng.normal(0.0, 0.35, (32, 32, 2))
    normals = np.dstack([slopes, np.ones((32, 32))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    # A byte image, as users' normal maps are (8-bit PNG or JPEG): the export then carries the very texels
    # EEVEE reads (a float image would be quantised to 8 bits by the exporter only).
    bumps = bpy.data.images.new("skin bumps", 32, 32, float_buffer=False)
    bumps.colorspace_settings.is_data = True
    rgba = np.ones((32, 32, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    bumps.pixels.foreach_set(rgba.ravel())
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=48, ring_count=24)
    obj = bpy.context.active_object
    obj.name = "Skin Sphere"
    bpy.ops.object.shade_smooth()
    source = bpy.data.materials.new("Skin Source")
    if bpy.app.version < (5, 0, 0):
        source.use_nodes = True
    tree = source.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.8, 0.5, 0.4, 1.0)
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = bumps
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    obj.data.materials.append(source)
    # A 6 mm sphere (curvature 1/6 /mm, an ear's rim or a nostril's wing): there the LUT is far from Lambert,
    # so a lookup replaced by saturate(N.L) shows (at 20 mm it stays below 1/255 on average).
    mm_per_unit = 6.0
    bake_size = 64

# The sun, and a box between it and the subject that casts the shadow of the "shadow" case.
bpy.ops.object.light_add(type="SUN")
sun = bpy.context.active_object
sun.name = "Key Light"
sun.rotation_euler = SUN_TOWARDS.to_track_quat("Z", "Y").to_euler()
sun.data.energy = SUN_STRENGTH
centre = obj.matrix_world @ (sum((Vector(c) for c in obj.bound_box), Vector()) / 8.0)
extent = max(obj.dimensions) / 2.0
# The box sits on the ray from the subject's sun-facing side: its shadow falls on the lit side.
bpy.ops.mesh.primitive_cube_add(size=0.6 * extent,
                                location=centre + SUN_TOWARDS * (1.9 * extent) + Vector((0.0, 0.0, 0.25 * extent)))
occluder = bpy.context.active_object
occluder.name = "Occluder"

# The camera: perspective, in front (-Y), framing the subject.
bpy.ops.object.camera_add(location=centre + Vector((0.0, -4.2 * extent, 0.0)), rotation=(math.pi / 2, 0.0, 0.0))
camera = bpy.context.active_object
camera.data.lens = 50.0
camera.data.sensor_fit = "AUTO"
camera.data.clip_start = 0.05 * extent
camera.data.clip_end = 20.0 * extent
scene.camera = camera
bpy.context.view_layer.objects.active = obj

skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
bake.bake(obj, bake.BakeSettings(size=bake_size, mm_per_unit=mm_per_unit), scene)
skin_shading.apply_skin_material(obj, None, scene=scene, overrides={"curvature_texture": True})
material = obj.active_material


def set_controls(controls):
    group = material.node_tree.nodes["Skin Material"]
    for name, value in controls.items():
        group.inputs[name].default_value = value


# The export: what a user's File > Export writes, with the camera.  Exported with the sun casting (the
# plan then scatters shadow edges and the penumbra LUT travels).
report = gltf.export_gltf(out / "scene.glb", export_cameras=True, export_lights=False)
block = None
for path in report.files:
    if path.endswith("_lut.png") and "shadow" not in Path(path).name:
        images.expose_openimageio()
        np.save(out / "lut.npy", imagefile.read_image(path))

# Thickness sidecars in schema 2's two encodings, written as the export writes its maps (imagefile.write_image,
# one channel, row 0 at the bottom), for the test to name in an edited copy of the export: an 8 x 8 map
# of distinct thicknesses 0-12 mm (the transmittance's range) and two texels where no ray hit.
thickness_mm = np.linspace(0.0, 12.0, 64).reshape(8, 8)
thickness_mm[7, 6:] = 100.0  # core.thickness.NO_HIT_MM
images.expose_openimageio()
for encoding, name, texels in (("mm", "thickness_mm.exr", thickness_mm),
                               ("exp(-d/4mm)", "thickness_code.png",
                                np.where(thickness_mm >= 100.0, 0.0, np.exp(-thickness_mm / 4.0)))):
    imagefile.write_image(out / name, texels[..., None].astype(np.float32), colorspace="Non-Color")
    np.save(out / (Path(name).stem + ".npy"), imagefile.read_image(out / name))  # the file's values, read back

frames = {}
for index, (name, case) in enumerate(CASES.items() if args.get("renders", True) else ()):
    # The material's plan follows the sun's shadow: rebuilt when that changes (a rebuild costs a shader
    # compile in the next render; the control values alone do not need one).
    if index == 0 or sun.data.use_shadow != case["shadow"]:
        sun.data.use_shadow = case["shadow"]
        skin_shading.apply_skin_material(obj, None, scene=scene, overrides={"curvature_texture": True})
    set_controls(case["controls"])
    pixels = render.render_pixels(scene)
    np.save(out / f"eevee_{name}.npy", pixels)
    render.save_png(pixels, out / f"eevee_{name}.png")
    if name == "specular" and args.get("picture_size"):
        # The README's picture (evaluation.web_head): this case again, larger.
        scene.render.resolution_x = scene.render.resolution_y = int(args["picture_size"])
        np.save(out / "eevee_picture.npy", render.render_pixels(scene))
        scene.render.resolution_x = scene.render.resolution_y = SIZE


def to_gltf(v):
    """Blender (Z up) to glTF (Y up): (x, y, z) -> (x, z, -y)."""
    return [float(v[0]), float(v[2]), float(-v[1])]


(out / "scene.json").write_text(json.dumps({
    "size": SIZE, "world": list(WORLD), "cases": CASES, "files": [Path(p).name for p in report.files],
    "sun": {"direction": to_gltf(SUN_TOWARDS), "strength": SUN_STRENGTH, "angle": float(sun.data.angle)},
    "mm_per_unit": mm_per_unit, "blender": bpy.app.version_string,
}, indent=2))
sys.stdout.flush()
os._exit(0)  # the bpy 4.2 module crashes at teardown after the exporter ran
