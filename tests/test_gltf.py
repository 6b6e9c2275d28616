"""glTF export of the skin material (skin_shading/blender/gltf.py): a standard PBR material and the
skin's maps as sidecar files named in the material's extras, read back from the .glb and checked
by the Khronos glTF validator.

The exports run in a subprocess: after Blender's glTF exporter has run, the bpy 4.2 module crashes
at interpreter exit (the script ends with os._exit(0)).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import missing

REPO = Path(__file__).resolve().parent.parent
VALIDATE_JS = REPO / "tests" / "tools" / "gltf_validate.js"
#: Installed by ./run setup (npm install --prefix .venv/node gltf-validator@<pinned>).
VALIDATOR_PACKAGE = Path(os.environ.get("SKIN_GLTF_VALIDATOR") or REPO / ".venv" / "node" / "node_modules"
                         / "gltf-validator")
MM_PER_UNIT = 5.0  # the bake's: the ellipsoid is 15 x 15 x 7.5 mm across (with OBJECT_SCALE), all of it
OBJECT_SCALE = 1.5  # below VOLUME_MAX_MM thick, so no texel of the volume's thickness is clamped
ROUGHNESS = 0.37  # set on the group, away from its default 0.45 and from glTF's default 1.0
INTENSITY = 0.8  # the group's Specular Intensity: KHR_materials_specular's specularFactor
QUANTUM = 1.0 / 65535.0  # 16-bit PNG

EXPORT_SCRIPT = r'''
import json, os, sys
from pathlib import Path
args = json.loads(sys.argv[1])
sys.path.insert(0, args["repo"])
out = Path(args["out"])
import numpy as np
import bpy, addon_utils

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.eevee.shadow_ray_count = 4  # shadow edges scatter: the penumbra LUT travels too
rng = np.random.default_rng(7)

def image(name, size, rgb, data):
    im = bpy.data.images.new(name, size, size, float_buffer=data)
    im.colorspace_settings.is_data = data
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = rgb
    im.pixels.foreach_set(rgba.ravel())
    return im

slopes = rng.normal(0.0, 0.4, (32, 32, 2))
normals = np.dstack([slopes, np.ones((32, 32))])
normals /= np.linalg.norm(normals, axis=2, keepdims=True)
albedo = image("skin albedo", 32, np.array([0.8, 0.5, 0.4]) * rng.uniform(0.7, 1.0, (32, 32, 1)), False)
bumps = image("skin bumps", 32, normals * 0.5 + 0.5, True)

bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=32, ring_count=16)
obj = bpy.context.active_object
obj.name = "Head"
# An ellipsoid (its thickness varies: 2 x 0.5 units through the poles, 2 units across the equator) on
# a scaled object: the volume's thickness must come out in the mesh's own units.
co = np.empty(len(obj.data.vertices) * 3)
obj.data.vertices.foreach_get("co", co)
obj.data.vertices.foreach_set("co", (co.reshape(-1, 3) * [1.0, 1.0, 0.5]).ravel())
obj.scale = (args["object_scale"],) * 3
bpy.ops.object.shade_smooth()
source = bpy.data.materials.new("Skin Source")
if bpy.app.version < (5, 0, 0):
    source.use_nodes = True
tree = source.node_tree
bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
texture = tree.nodes.new("ShaderNodeTexImage")
texture.image = albedo
tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
texture = tree.nodes.new("ShaderNodeTexImage")
texture.image = bumps
normal_map = tree.nodes.new("ShaderNodeNormalMap")
tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
obj.data.materials.append(source)
bpy.ops.object.light_add(type="SUN", rotation=(0.5, 0.2, 0.0))
bpy.context.view_layer.objects.active = obj

import skin_shading
from skin_shading.blender import bake, gltf
from skin_shading.core import imagefile
from skin_shading.core.profile import DEON_SKIN
from skin_shading.core.transmission import tail_geometry

skin_shading.apply_skin_material(obj, "PRE_INTEGRATED")
bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=args["mm_per_unit"],
                                 maps=("curvature", "normals", "thickness")), scene)
# A sphere's curvature is nearly constant, so the plan would use a constant: force the texture.
skin_shading.apply_skin_material(obj, None, overrides={"curvature_texture": True})
material = obj.active_material
group = material.node_tree.nodes["Skin Material"]
group.inputs["Specular Roughness"].default_value = args["roughness"]
group.inputs["Specular Intensity"].default_value = args["intensity"]
record = json.loads(obj["skin_shading_bake"])

def pixels(name, channels):
    im = bpy.data.images[name]
    w, h = im.size
    data = np.empty(w * h * 4, dtype=np.float32)
    im.pixels.foreach_get(data)
    return data.reshape(h, w, 4)[..., :channels]

lut_name = f"Skin LUT · {material.name}"
# Blender's MikkTSpace tangents of the mesh, per corner, with what identifies a glTF vertex.
mesh = obj.data
mesh.calc_tangents()
corners = len(mesh.loops)
def corner_array(collection, name, width):
    data = np.empty(corners * width, dtype=np.float64)
    collection.foreach_get(name, data)
    return data.reshape(corners, width)
vertex_of = corner_array(mesh.loops, "vertex_index", 1)[:, 0].astype(int)
co = np.empty(len(mesh.vertices) * 3)
mesh.vertices.foreach_get("co", co)
np.savez(out / "expected.npz", curvature=pixels(record["curvature_image"], 1), lut=pixels(lut_name, 3),
         albedo=pixels(albedo.name, 3), thickness=pixels(record["thickness_image"], 1),
         corner_position=co.reshape(-1, 3)[vertex_of], corner_normal=corner_array(mesh.loops, "normal", 3),
         corner_uv=corner_array(mesh.uv_layers.active.data, "uv", 2),
         corner_tangent=corner_array(mesh.loops, "tangent", 3),
         corner_sign=corner_array(mesh.loops, "bitangent_sign", 1)[:, 0],
         **{c: pixels(n, 3) for c, n in zip(("red", "green", "blue"), record["normal_images"])})
mesh.free_tangents()

# The scene's camera: the viewer starts from it.
bpy.ops.object.camera_add(location=(0.3, -7.0, 0.5), rotation=(1.5, 0.0, 0.05))
camera = bpy.context.active_object
camera.data.lens = 70.0
scene.camera = camera
scene.render.resolution_x, scene.render.resolution_y = 640, 480
bpy.context.view_layer.objects.active = obj
outputs = lambda: {n.name: [n.is_active_output, n.target] for n in material.node_tree.nodes if n.type == "OUTPUT_MATERIAL"}
expected = {"material": material.name, "albedo": albedo.name, "normal": bumps.name,
            "curvature_node": material.node_tree.nodes["Skin Curvature"].type,
            "bake_min_radius_mm": record["min_radius_mm"], "normal_convention": record["normal_convention"],
            "lut_size": list(bpy.data.images[lut_name].size),
            "options_min_radius_mm": json.loads(material["skin_shading_options"])["min_radius_mm"],
            "mm_per_unit": record["mm_per_unit"], "thickness_encoding": record.get("thickness_encoding"),
            "camera": {"angle_x": camera.data.angle_x, "sensor_fit": camera.data.sensor_fit,
                       "location": list(camera.matrix_world.translation), "lens": camera.data.lens},
            "profile_mean_mm": [float(v) for v in DEON_SKIN.mean_distance_mm()],
            "diffusion_lengths_mm": [float(v) for v in tail_geometry(None, DEON_SKIN)["length"]]}

# The extension enabled, as after installing it: the exporter asks enabled add-ons for its hook.
addon = bpy.context.preferences.addons.new()
addon.module = "skin_shading"
addon_utils.enable("io_scene_gltf2", default_set=False)

def export(path, **options):
    path.parent.mkdir(parents=True, exist_ok=True)
    result = bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", export_extras=True, **options)
    assert result == {"FINISHED"}, result
    report = gltf.LAST_REPORT[0]  # None when the hook did not run
    return {k: getattr(report, k) if report is not None else None for k in ("files", "kept", "warnings", "errors")}

def stats(folder):
    return {p.name: [p.stat().st_ino, p.stat().st_mtime_ns] for p in sorted(folder.iterdir())}

# File > Export > glTF with the extension enabled (the Cycles output active, as the add-on builds it).
report = export(out / "main" / "head.glb")
expected["main_report"] = report

# The same .glb again: its sidecars are replaced, under the same names.
export(out / "again" / "head.glb")
first = stats(out / "again")
report = export(out / "again" / "head.glb")
expected["again"] = {"first": first, "second": stats(out / "again"), "kept": report["kept"]}

# A file of the user's where a sidecar would go: kept, the map goes to the next free name.
(out / "user").mkdir()
bpy.utils.expose_bundled_modules() if hasattr(bpy.utils, "expose_bundled_modules") else None
user_file = out / "user" / f"head_{material.name.replace(' ', '_')}_curvature.png"
imagefile.write_image(user_file, np.full((4, 4, 1), 0.25))
user_bytes = user_file.read_bytes()
report = export(out / "user" / "head.glb")
expected["user"] = {"file": user_file.name, "unchanged": user_file.read_bytes() == user_bytes,
                    "kept": report["kept"], "warnings": report["warnings"]}

# The EEVEE output made active (a click on it in the node editor does that).
material.node_tree.nodes["Skin Output EEVEE"].is_active_output = True
before = outputs()
export(out / "eevee" / "head.glb")
expected["eevee"] = {"before": before, "after": outputs()}
material.node_tree.nodes["Skin Output Cycles"].is_active_output = True

# One call for pipelines, with the package not enabled as an add-on: .gltf with separate files, EXR maps.
bpy.context.preferences.addons.remove(addon)
(out / "separate").mkdir()
try:
    report = gltf.export_gltf(out / "separate" / "head.gltf", [obj, camera], maps_format="exr")
    files, error = report.files, None
except Exception as ex:
    files, error = None, repr(ex)
expected["separate"] = {"files": files, "error": error,
                        "addons_after": "skin_shading" in bpy.context.preferences.addons}

# A sidecar that cannot be written (the third): the files already written are removed, the material
# names none, export_gltf raises.
(out / "failing").mkdir()
real_write, calls = imagefile.write_image, []
def failing_write(path, *a, **k):
    calls.append(path)
    if len(calls) == 3:
        raise OSError(28, "No space left on device (simulated)")
    return real_write(path, *a, **k)
imagefile.write_image = failing_write
try:
    gltf.export_gltf(out / "failing" / "head.glb", [obj])
    error = None
except Exception as ex:
    error = f"{type(ex).__name__}: {ex}"
imagefile.write_image = real_write
expected["failing"] = {"error": error, "calls": len(calls), "files": sorted(p.name for p in (out / "failing").iterdir())}

# The thickness map of a bake from before the code (2026-12-25): millimetres, 100 where no ray hit, the
# image unstamped and the record without "thickness_encoding".  The export writes what the map holds.
from skin_shading.blender.transmission import THICKNESS_ENCODING_KEY

thickness_image = bpy.data.images[record["thickness_image"]]
stamp = thickness_image.get(THICKNESS_ENCODING_KEY)
w, h = thickness_image.size
code = np.empty(w * h * 4, dtype=np.float32)
thickness_image.pixels.foreach_get(code)
with np.errstate(divide="ignore"):
    mm = np.where(code > 0.0, -4.0 * np.log(np.maximum(code, 1e-30)), 100.0).astype(np.float32)
mm[3::4] = 1.0
thickness_image.pixels.foreach_set(mm)
del thickness_image[THICKNESS_ENCODING_KEY]
obj["skin_shading_bake"] = json.dumps({k: v for k, v in record.items() if k != "thickness_encoding"})
(out / "mm").mkdir()
try:
    report = gltf.export_gltf(out / "mm" / "head.glb", [obj, camera])
    expected["mm"] = {"files": report.files, "warnings": report.warnings, "error": None}
except Exception as ex:
    expected["mm"] = {"error": repr(ex)}
thickness_image.pixels.foreach_set(code)
thickness_image[THICKNESS_ENCODING_KEY] = stamp
obj["skin_shading_bake"] = json.dumps(record)

(out / "expected.json").write_text(json.dumps(expected, indent=1))
sys.stdout.flush()
os._exit(0)  # skip the interpreter teardown that crashes the bpy 4.2 module after the exporter ran
'''


def _glb_json(path: Path) -> dict:
    """The JSON chunk of a .glb (glTF 2.0 binary container: 12-byte header, then chunks)."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data), (magic, version, length, len(data))
    chunk_length, chunk_type = struct.unpack_from("<I4s", data, 12)
    assert chunk_type == b"JSON"
    return json.loads(data[20:20 + chunk_length].decode("utf-8"))


@pytest.fixture(scope="module")
def exported(bpy_module, tmp_path_factory):
    """Runs EXPORT_SCRIPT once: {out folder, expected values, expected pixels}."""
    out = tmp_path_factory.mktemp("gltf")
    args = {"repo": str(REPO), "out": str(out), "roughness": ROUGHNESS, "intensity": INTENSITY,
            "mm_per_unit": MM_PER_UNIT, "object_scale": OBJECT_SCALE}
    proc = subprocess.run([sys.executable, "-c", EXPORT_SCRIPT, json.dumps(args)], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0 and (out / "expected.json").is_file(), proc.stdout[-4000:] + proc.stderr[-4000:]
    expected = json.loads((out / "expected.json").read_text())
    with np.load(out / "expected.npz") as arrays:
        pixels = {name: arrays[name] for name in arrays.files}
    return {"out": out, "expected": expected, "pixels": pixels, "log": proc.stdout + proc.stderr}


def _read(bpy, path):
    from skin_shading.blender import images
    from skin_shading.core import imagefile

    if hasattr(bpy.utils, "expose_bundled_modules"):
        images.expose_openimageio()
    return imagefile.read_image(path)


def _image_name(gltf, texture_info):
    texture = gltf["textures"][texture_info["index"]]
    return gltf["images"][texture["source"]]["name"]


def _check_pbr(gltf, expected):
    assert len(gltf["materials"]) == 1
    material = gltf["materials"][0]
    assert material["name"] == expected["material"]
    pbr = material["pbrMetallicRoughness"]
    assert _image_name(gltf, pbr["baseColorTexture"]) == expected["albedo"]
    # The texture is the albedo: the factor that multiplies it is white (glTF's default when absent).
    assert pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0]) == [1.0, 1.0, 1.0, 1.0], pbr
    assert "normalTexture" in material, material
    assert _image_name(gltf, material["normalTexture"]) == expected["normal"]
    assert "emissiveTexture" not in material
    assert material.get("emissiveFactor", [0.0, 0.0, 0.0]) == [0.0, 0.0, 0.0]
    assert "KHR_materials_emissive_strength" not in material.get("extensions", {})
    assert pbr["roughnessFactor"] == pytest.approx(ROUGHNESS, abs=1e-6)
    assert pbr["metallicFactor"] == 0
    extensions = material["extensions"]
    assert extensions["KHR_materials_specular"]["specularFactor"] == pytest.approx(INTENSITY, abs=1e-6)
    assert extensions["KHR_materials_ior"]["ior"] == pytest.approx(1.4, abs=1e-6)
    assert {"KHR_materials_specular", "KHR_materials_ior"} <= set(gltf["extensionsUsed"])
    return material


def test_import_does_not_load_the_hook():
    """Importing the package loads neither bpy nor the glTF module (the exporter's lookup does)."""
    code = ("import sys, skin_shading; "
            "assert 'bpy' not in sys.modules and 'skin_shading.blender.gltf' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                   timeout=60)


def test_hook_is_exposed_for_the_exporter(bpy_module):
    import skin_shading
    from skin_shading.blender.gltf import SkinGltfExtension

    assert skin_shading.glTF2ExportUserExtension is SkinGltfExtension
    for hook in ("gather_material_hook", "gather_gltf_extensions_hook", "gather_asset_hook", "pre_export_hook"):
        assert callable(getattr(SkinGltfExtension, hook))
    assert not hasattr(skin_shading, "glTF2ExportUserExtensions")


def test_material_is_standard_pbr(exported):
    gltf = _glb_json(exported["out"] / "main" / "head.glb")
    material = _check_pbr(gltf, exported["expected"])
    # The material's internal JSON properties are replaced by the documented block.
    assert not [key for key in material["extras"] if key.startswith("skin_shading_")]
    assert exported["expected"]["main_report"]["errors"] == []


def _glb_image(path: Path, gltf: dict, texture_info: dict) -> bytes:
    """The bytes of the image a texture of a .glb points at (a bufferView of its BIN chunk)."""
    data = path.read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    bin_length, bin_type = struct.unpack_from("<I4s", data, 20 + json_length)
    assert bin_type == b"BIN\x00"
    binary = data[28 + json_length:28 + json_length + bin_length]
    image = gltf["images"][gltf["textures"][texture_info["index"]]["source"]]
    view = gltf["bufferViews"][image["bufferView"]]
    return binary[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]]


def test_base_colour_is_the_albedo(exported, bpy_module, tmp_path):
    """baseColorTexture holds the source albedo's pixels (8-bit sRGB, as Blender keeps them: to half a
    step of 1/255), and baseColorFactor does not scale them (``_check_pbr``)."""
    path = exported["out"] / "main" / "head.glb"
    gltf = _glb_json(path)
    pbr = gltf["materials"][0]["pbrMetallicRoughness"]
    image = gltf["images"][gltf["textures"][pbr["baseColorTexture"]["index"]]["source"]]
    assert image["mimeType"] == "image/png"
    png = tmp_path / "base_colour.png"
    png.write_bytes(_glb_image(path, gltf, pbr["baseColorTexture"]))
    got = _read(bpy_module, png)[..., :3].astype(np.float64)
    want = exported["pixels"]["albedo"].astype(np.float64)
    assert got.shape == want.shape
    assert np.abs(got - want).max() <= 0.5 / 255 + 1e-6
    assert want.std() > 0.02  # a texture, not a flat colour: a flipped or shuffled one fails


def test_skin_maps_travel_as_sidecars(exported, bpy_module):
    from skin_shading.core.lut import LutAxes

    out, expected, pixels = exported["out"] / "main", exported["expected"], exported["pixels"]
    extras = _glb_json(out / "head.glb")["materials"][0]["extras"]["skin_shading"]
    assert extras["version"] == 2 and extras["model"] == "PRE_INTEGRATED"
    assert extras["scatter_scale"] == 1.0 and extras["profile"]["preset"] == "DEON"
    assert extras["controls"]["Specular Roughness"] == pytest.approx(ROUGHNESS)
    assert extras["files"]["format"] == "png16"

    curvature = extras["curvature"]
    assert expected["curvature_node"] == "TEX_IMAGE" and curvature["material_uses"] == "texture"
    assert curvature["encoding"] == "s = clamp(curvature_per_mm * r_min, 0, 1)"
    assert curvature["min_radius_mm"] == expected["bake_min_radius_mm"]
    assert curvature["texCoord"] == 0 and curvature["uri"] == "head_Head_Skin_curvature.png"
    data = _read(bpy_module, out / curvature["uri"])
    assert data.shape == pixels["curvature"].shape
    np.testing.assert_allclose(data, pixels["curvature"], atol=QUANTUM, rtol=0)
    assert np.ptp(pixels["curvature"]) > 0.0  # not a blank image compared with a blank file

    softened = extras["softened_normals"]
    assert softened["space"] == "tangent" and softened["convention"] == expected["normal_convention"] == "OPENGL"
    for channel in ("red", "green", "blue"):
        data = _read(bpy_module, out / softened[channel])
        np.testing.assert_allclose(data, pixels[channel], atol=QUANTUM, rtol=0)
    assert len({softened[c] for c in ("red", "green", "blue")}) == 3

    lut = extras["lut"]
    width, height = expected["lut_size"]
    assert lut["axes"] == LutAxes(width, height, expected["options_min_radius_mm"]).to_dict()
    data = _read(bpy_module, out / lut["uri"])
    assert data.shape == pixels["lut"].shape == (height, width, 3)
    np.testing.assert_allclose(data, pixels["lut"], atol=QUANTUM, rtol=0)

    named = {curvature["uri"], lut["uri"], extras["shadow_lut"]["uri"], extras["thickness"]["uri"],
             *(softened[c] for c in ("red", "green", "blue"))}
    assert named <= {p.name for p in out.iterdir()}
    assert sorted(Path(p).name for p in expected["main_report"]["files"]) == sorted(named)


def test_reexport_replaces_its_own_sidecars(exported):
    again = exported["expected"]["again"]
    assert sorted(again["first"]) == sorted(again["second"]) and again["kept"] == []  # no "-1" copies
    sidecars = [name for name in again["first"] if name.endswith(".png")]
    assert len(sidecars) == 7  # curvature, three normals, the LUT, the penumbra LUT, the thickness code
    for name in sidecars:  # each replaced (atomically: a new file moved into place)
        assert again["first"][name] != again["second"][name], name


def test_user_file_is_never_overwritten(exported):
    out, user = exported["out"] / "user", exported["expected"]["user"]
    assert user["unchanged"] and [Path(p).name for p in user["kept"]] == [user["file"]]
    assert any("kept" in w for w in user["warnings"])
    curvature = _glb_json(out / "head.glb")["materials"][0]["extras"]["skin_shading"]["curvature"]
    assert curvature["uri"] == "head_Head_Skin_curvature-1.png" and (out / curvature["uri"]).is_file()


def test_eevee_output_active(exported):
    """The EEVEE output active: the exporter would write the Emission inside the group (black base
    colour, a softened normal as emissive texture); the hook exports the Cycles BSDF and restores the
    active output and the Cycles output's target (All during a 5.2 export: its exporter keeps only that
    output)."""
    eevee = exported["expected"]["eevee"]
    assert eevee["before"] == eevee["after"] == {"Skin Output Cycles": [False, "CYCLES"],
                                                 "Skin Output EEVEE": [True, "EEVEE"]}
    _check_pbr(_glb_json(exported["out"] / "eevee" / "head.glb"), exported["expected"])


def test_export_gltf_separate_exr(exported, bpy_module):
    out, separate, pixels = exported["out"] / "separate", exported["expected"]["separate"], exported["pixels"]
    assert separate["error"] is None
    assert separate["addons_after"] is False  # export_gltf removed the add-on entry it added
    gltf = json.loads((out / "head.gltf").read_text())
    material = gltf["materials"][0]
    assert material["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(ROUGHNESS, abs=1e-6)
    assert "emissiveTexture" not in material and "TANGENT" in gltf["meshes"][0]["primitives"][0]["attributes"]
    extras = material["extras"]["skin_shading"]
    assert extras["files"]["format"] == "exr" and extras["lut"]["uri"].endswith(".exr")
    np.testing.assert_array_equal(_read(bpy_module, out / extras["lut"]["uri"]), pixels["lut"])
    np.testing.assert_array_equal(_read(bpy_module, out / extras["curvature"]["uri"]), pixels["curvature"])
    assert len(separate["files"]) == 7  # six maps and the thickness


def test_failed_sidecar_leaves_no_dangling_names(exported):
    failing = exported["expected"]["failing"]
    assert failing["error"] and failing["error"].startswith("SkinShadingError") and "simulated" in failing["error"]
    assert failing["calls"] == 3 and failing["files"] == ["head.glb"]  # the two written were removed
    material = _glb_json(exported["out"] / "failing" / "head.glb")["materials"][0]
    assert "skin_shading" not in (material.get("extras") or {})
    assert material["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(ROUGHNESS, abs=1e-6)


# -- schema 2: thickness, the standard volume, tangents, the camera ----------------------------------

#: Every key of schema 1 (the module docstring of PR 25's gltf.py), by section: schema 2 keeps them all.
SCHEMA_1_KEYS = {
    None: {"version", "model", "specular_model", "scatter_scale", "profile", "controls", "files", "curvature",
           "softened_normals", "lut", "shadow_lut"},
    "profile": {"preset", "name", "variances_mm2", "weights_rgb", "mean_distance_mm"},
    "files": {"format", "colorspace", "row_order"},
    "curvature": {"uri", "encoding", "decode", "min_radius_mm", "texCoord", "uv_map", "material_uses", "channels"},
    "softened_normals": {"red", "green", "blue", "space", "convention", "encoding", "texCoord", "uv_map"},
    "lut": {"uri", "model", "axes", "channels", "lookup", "row_order"},
    "shadow_lut": {"uri", "axes", "channels", "row_order"},
}
#: The code the test writes in EXPORT_SCRIPT for the new bakes (c = exp(-d / 4 mm)).
CODE_ENCODING, CODE_MM = "exp(-d/4mm)", 4.0
NO_HIT_MM = 100.0
VOLUME_MAX_MM = 32.0  # gltf.VOLUME_MAX_MM: the clamp the module docstring states
BYTE = 1.0 / 255.0  # 8-bit PNG


def _extras(path: Path) -> dict:
    return _glb_json(path)["materials"][0]["extras"]["skin_shading"]


def test_schema_1_keys_are_kept(exported):
    """A schema 1 reader finds every key it knows, with the same kind of value, in a schema 2 block."""
    for name in ("main/head.glb", "mm/head.glb"):
        extras = _extras(exported["out"] / name)
        assert extras["version"] == 2
        for section, keys in SCHEMA_1_KEYS.items():
            block = extras if section is None else extras[section]
            assert keys <= set(block), (name, section, sorted(keys - set(block)))
        assert isinstance(extras["curvature"]["min_radius_mm"], float) and extras["files"]["format"] == "png16"
        assert extras["curvature"]["encoding"] == "s = clamp(curvature_per_mm * r_min, 0, 1)"


def _baked_mm(exported):
    """The baked thickness in mm: the bake's map holds the code c = exp(-d / 4 mm), 0 where no ray hit."""
    code = exported["pixels"]["thickness"][..., 0].astype(np.float64)
    return _decode_thickness(code, {"encoding": CODE_ENCODING, "code_mm": CODE_MM, "no_hit_mm": NO_HIT_MM})


def _decode_thickness(texels, entry):
    """d in mm from the sidecar's texels, as the entry says (the decode a reader does; not the module's)."""
    if entry["encoding"] == "mm":
        return texels.astype(np.float64)
    c = texels.astype(np.float64)
    with np.errstate(divide="ignore"):
        return np.where(c > 0, np.minimum(-entry["code_mm"] * np.log(np.maximum(c, 1e-300)), entry["no_hit_mm"]),
                        entry["no_hit_mm"])


def test_thickness_sidecar_decodes_to_the_baked_thickness(exported, bpy_module):
    """The thickness sidecar holds what the map holds: the bake's code exp(-d / 4 mm) as 16-bit PNG, or,
    from a bake before the code, millimetres as float EXR; decoded as its entry says, both give the baked
    thickness."""
    baked = _baked_mm(exported)
    assert exported["expected"]["thickness_encoding"] == CODE_ENCODING  # the bake writes the code
    assert np.ptp(baked[baked < NO_HIT_MM]) > 1.0  # the ellipsoid's thickness varies by millimetres
    for name, encoding, suffix in (("mm", "mm", ".exr"), ("main", CODE_ENCODING, ".png")):
        entry = _extras(exported["out"] / name / "head.glb")["thickness"]
        assert entry["encoding"] == encoding and entry["no_hit_mm"] == NO_HIT_MM, entry
        assert entry["code_mm"] == (None if encoding == "mm" else CODE_MM)
        assert entry["uri"] == f"head_Head_Skin_thickness{suffix}" and entry["texCoord"] == 0
        assert entry["format"] == ("exr" if encoding == "mm" else "png16")
        texels = _read(bpy_module, exported["out"] / name / entry["uri"])[..., 0]
        got = _decode_thickness(texels, entry)
        assert got.shape == baked.shape
        if encoding == "mm":  # float32 written as float32 (the fixture's own decode, rounded to float32)
            np.testing.assert_allclose(got, baked, rtol=2e-7, atol=1e-6)
        else:  # c in 16 bits (half a step 0.5/65535 off at most): d = -d0 ln c moves by d0 * step / c
            c = np.exp(-baked / CODE_MM)
            bound = CODE_MM * (0.5 * QUANTUM) / np.maximum(c - 0.5 * QUANTUM, 1e-300) + 1e-9
            assert np.all(np.abs(got - baked) <= bound), float(np.max(np.abs(got - baked) - bound))
    old = exported["expected"]["mm"]
    assert old["error"] is None and len(old["files"]) == 7, old


def _glb_chunks(path: Path):
    data = path.read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20:20 + json_length])
    bin_length = struct.unpack_from("<I", data, 20 + json_length)[0]
    return gltf, data[28 + json_length:28 + json_length + bin_length]


def _accessor(gltf, binary, index) -> np.ndarray:
    """A float accessor of a .glb as (count, components) float64."""
    accessor = gltf["accessors"][index]
    assert accessor["componentType"] == 5126 and "sparse" not in accessor, accessor  # FLOAT
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[accessor["type"]]
    view = gltf["bufferViews"][accessor["bufferView"]]
    stride = view.get("byteStride", 4 * width)
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    rows = [np.frombuffer(binary, dtype="<f4", count=width, offset=start + i * stride)
            for i in range(accessor["count"])]
    return np.array(rows, dtype=np.float64)


def test_volume_thickness_is_in_local_units(exported, bpy_module, tmp_path):
    """KHR_materials_volume: thicknessFactor x the thickness texture's G is the baked thickness (world
    mm) in the mesh's local units, mm / (mm per unit x the object's scale), for either encoding of the
    map; the attenuation makes exp(-d / l_c) with l_c the transmittance model's diffusion length per
    channel (at the model's default albedo: this material's albedo is a texture); the
    diffuse transmission's colour is the albedo texture; both extensions used, neither required."""
    baked = _baked_mm(exported)
    assert baked.max() < VOLUME_MAX_MM  # no texel clamped: every one shows the conversion
    expected_local = baked / (MM_PER_UNIT * OBJECT_SCALE)
    lengths = np.array(exported["expected"]["diffusion_lengths_mm"])  # Scatter Scale 1
    for name in ("main", "mm"):
        path = exported["out"] / name / "head.glb"
        gltf, binary = _glb_chunks(path)
        assert gltf["nodes"][[n for n in range(len(gltf["nodes"])) if "mesh" in gltf["nodes"][n]][0]]["scale"] \
            == pytest.approx([OBJECT_SCALE] * 3)  # the scale stays on the node: the mesh is in local units
        material = gltf["materials"][0]
        volume = material["extensions"]["KHR_materials_volume"]
        png = tmp_path / f"{name}_volume.png"
        png.write_bytes(_glb_image(path, gltf, volume["thicknessTexture"]))
        texture = _read(bpy_module, png)
        green = texture[..., 1] if texture.shape[2] >= 3 else texture[..., 0]  # a grey PNG reads as RGB
        got = volume["thicknessFactor"] * green.astype(np.float64)
        # 8 bits over the factor: half a step, plus float32's rounding of the factor
        bound = volume["thicknessFactor"] * (0.5 * BYTE) + 1e-6
        assert got.shape == expected_local.shape
        assert np.all(np.abs(got - expected_local) <= bound), (name, float(np.max(np.abs(got - expected_local))))
        assert volume["thicknessTexture"].get("texCoord", 0) == 0
        assert volume["attenuationDistance"] == pytest.approx(lengths.max() / MM_PER_UNIT, rel=1e-6)
        assert volume["attenuationColor"] == pytest.approx(np.exp(-lengths.max() / lengths), rel=1e-6)
        through = material["extensions"]["KHR_materials_diffuse_transmission"]
        assert 0.0 < through["diffuseTransmissionFactor"] <= 1.0
        base = material["pbrMetallicRoughness"]["baseColorTexture"]
        assert through["diffuseTransmissionColorTexture"]["index"] == base["index"]
        assert {"KHR_materials_volume", "KHR_materials_diffuse_transmission"} <= set(gltf["extensionsUsed"])
        assert not {"KHR_materials_volume", "KHR_materials_diffuse_transmission"} & set(
            gltf.get("extensionsRequired", []))


def _blender_to_gltf(v):
    """Blender's Z-up axes to glTF's Y-up (the exporter's default): (x, y, z) -> (x, z, -y)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 0], v[..., 2], -v[..., 1]], axis=-1)


def test_tangents_are_blender_mikktspace(exported):
    """export_gltf writes the TANGENT attribute, and it is Blender's MikkTSpace (mesh.calc_tangents(),
    the frame EEVEE shades the normal maps in) at every vertex: xyz in glTF's axes, w the bitangent sign.
    File > Export without tangents logs a warning."""
    pixels = exported["pixels"]
    gltf, binary = _glb_chunks(exported["out"] / "mm" / "head.glb")
    primitive = next(m for m in gltf["meshes"])["primitives"][0]
    assert "TANGENT" in primitive["attributes"], primitive["attributes"]
    position = _accessor(gltf, binary, primitive["attributes"]["POSITION"])
    normal = _accessor(gltf, binary, primitive["attributes"]["NORMAL"])
    uv = _accessor(gltf, binary, primitive["attributes"]["TEXCOORD_0"])
    tangent = _accessor(gltf, binary, primitive["attributes"]["TANGENT"])
    corner_position = _blender_to_gltf(pixels["corner_position"])
    corner_normal = _blender_to_gltf(pixels["corner_normal"])
    corner_uv = np.stack([pixels["corner_uv"][:, 0], 1.0 - pixels["corner_uv"][:, 1]], axis=1)  # V flipped
    corner_tangent = np.concatenate([_blender_to_gltf(pixels["corner_tangent"]), pixels["corner_sign"][:, None]],
                                    axis=1)
    # The exporter rounds normals and tangents to 4 decimals (io_scene_gltf2's ROUNDING_DIGIT), then
    # normalises: each component moves by at most 5e-5 (the rounding) + sqrt(3) x 5e-5 (the length's
    # change), plus float32 storage (1e-6 covers a few ulps of 1).  Positions and UVs are float32 as read.
    rounded = 5e-5 * (1.0 + np.sqrt(3.0)) + 1e-6
    same = 1e-6
    worst = 0.0
    for i in range(len(position)):
        match = ((np.abs(corner_position - position[i]).max(axis=1) <= same)
                 & (np.abs(corner_uv - uv[i]).max(axis=1) <= same)
                 & (np.abs(corner_normal - normal[i]).max(axis=1) <= rounded))
        assert match.any(), i  # every vertex is some corner of the mesh
        worst = max(worst, float(np.abs(corner_tangent[match] - tangent[i]).max(axis=1).min()))
    assert worst <= rounded, worst
    assert len(position) > 100 and set(tangent[:, 3]) <= {-1.0, 1.0}
    assert any("tangents" in w for w in exported["expected"]["main_report"]["warnings"])  # bpy.ops without them
    assert not any("tangents" in w for w in exported["expected"]["mm"]["warnings"])


def test_camera_is_exported(exported):
    """export_gltf exports the scene camera: the viewer starts from it (glTF's yfov from Blender's
    horizontal angle at the render's 640 x 480, its position in glTF's axes)."""
    camera = exported["expected"]["camera"]
    assert camera["sensor_fit"] == "AUTO"  # the wider side (width here) takes the angle
    for name in ("mm/head.glb", "separate/head.gltf"):
        path = exported["out"] / name
        gltf = _glb_json(path) if path.suffix == ".glb" else json.loads(path.read_text())
        assert len(gltf.get("cameras", [])) == 1, name
        perspective = gltf["cameras"][0]["perspective"]
        assert perspective["yfov"] == pytest.approx(2 * np.arctan(np.tan(camera["angle_x"] / 2) * 480 / 640), rel=1e-5)
        assert perspective["aspectRatio"] == pytest.approx(640 / 480, rel=1e-5)
        node = next(n for n in gltf["nodes"] if "camera" in n or any("camera" in gltf["nodes"][c]
                                                                      for c in n.get("children", [])))
        assert node["translation"] == pytest.approx(_blender_to_gltf(camera["location"]).tolist(), abs=1e-5)


@pytest.fixture(scope="session")
def gltf_validator():
    """Runs tests/tools/gltf_validate.js: a function path -> the validator's report (dict).  Skips
    when node or the validator package is missing; fails instead under CI (./run setup installs it)."""
    node = shutil.which("node")
    problem = None
    if node is None:
        problem = "node is not on PATH: install Node.js to run the Khronos glTF validator"
    elif not (VALIDATOR_PACKAGE / "package.json").is_file():
        problem = (f"the Khronos glTF validator is not installed at {VALIDATOR_PACKAGE}: run ./run setup "
                   "(npm install --prefix .venv/node gltf-validator), or set SKIN_GLTF_VALIDATOR to the package")
    if problem is not None:
        missing(problem)

    def validate(path):
        proc = subprocess.run([node, str(VALIDATE_JS), str(VALIDATOR_PACKAGE), str(path)], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)

    return validate


@pytest.mark.parametrize("name", ["main/head.glb", "eevee/head.glb", "separate/head.gltf", "mm/head.glb"])
def test_khronos_validator(exported, gltf_validator, name):
    report = gltf_validator(exported["out"] / name)
    issues = report["issues"]
    summary = {k: issues[k] for k in ("numErrors", "numWarnings", "numInfos", "numHints")}
    print(f"{name}: glTF validator {report['validatorVersion']}: {summary}")
    for message in issues["messages"]:
        print(f"  {message['severity']} {message['code']} {message.get('pointer', '')}: {message['message']}")
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, errors
    assert {"KHR_materials_specular", "KHR_materials_ior", "KHR_materials_volume",
            "KHR_materials_diffuse_transmission"} <= set(report["info"].get("extensionsUsed", []))


def test_transmission_model_in_the_extras_is_the_materials(exported):
    """extras.transmission describes T as the material computes it: a reader evaluating it from the JSON
    alone (polynomials in the clamped albedo, the code raised to a power) gets core.transmission's T at
    any code, albedo and Scatter Scale (fails with the polynomials' order reversed or the clamp left out)."""
    from skin_shading.core import transmission

    extras = _extras(exported["out"] / "main" / "head.glb")
    model = extras["transmission"]
    mean = np.array(extras["profile"]["mean_distance_mm"])
    rng = np.random.default_rng(5)
    code = rng.uniform(0.0, 1.0, (64, 1))
    albedo = rng.uniform(0.2, 1.0, (64, 3))  # beyond the fitted range both ways
    for scale in (0.5, 1.0, 3.0):
        a = np.clip(albedo, *model["albedo_range"])
        k = {key: np.polyval(coeffs, a) for key, coeffs in model["polynomials"].items()}
        u = code ** (model["code_mm"] * k["inverse_length"] / (mean * scale))
        reader = np.minimum(k["c1"] * u / (1.0 - k["c2"] * u * u), 1.0)
        want = np.stack([transmission.transmittance_from_code(c, albedo=alb, scale=scale)
                         for c, alb in zip(code[:, 0], albedo)])
        np.testing.assert_allclose(reader, want, rtol=1e-9, atol=1e-12)  # the same arithmetic in float64
