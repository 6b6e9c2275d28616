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

skin_shading.apply_skin_material(obj, "PRE_INTEGRATED")
bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=20), scene)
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
np.savez(out / "expected.npz", curvature=pixels(record["curvature_image"], 1), lut=pixels(lut_name, 3),
         albedo=pixels(albedo.name, 3),
         **{c: pixels(n, 3) for c, n in zip(("red", "green", "blue"), record["normal_images"])})
outputs = lambda: {n.name: [n.is_active_output, n.target] for n in material.node_tree.nodes if n.type == "OUTPUT_MATERIAL"}
expected = {"material": material.name, "albedo": albedo.name, "normal": bumps.name,
            "curvature_node": material.node_tree.nodes["Skin Curvature"].type,
            "bake_min_radius_mm": record["min_radius_mm"], "normal_convention": record["normal_convention"],
            "lut_size": list(bpy.data.images[lut_name].size),
            "options_min_radius_mm": json.loads(material["skin_shading_options"])["min_radius_mm"]}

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
    report = gltf.export_gltf(out / "separate" / "head.gltf", [obj], maps_format="exr")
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
    args = {"repo": str(REPO), "out": str(out), "roughness": ROUGHNESS, "intensity": INTENSITY}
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
    assert extras["version"] == 1 and extras["model"] == "PRE_INTEGRATED"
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

    named = {curvature["uri"], lut["uri"], extras["shadow_lut"]["uri"], *(softened[c] for c in ("red", "green", "blue"))}
    assert named <= {p.name for p in out.iterdir()}
    assert sorted(Path(p).name for p in expected["main_report"]["files"]) == sorted(named)


def test_reexport_replaces_its_own_sidecars(exported):
    again = exported["expected"]["again"]
    assert sorted(again["first"]) == sorted(again["second"]) and again["kept"] == []  # no "-1" copies
    sidecars = [name for name in again["first"] if name.endswith(".png")]
    assert len(sidecars) == 6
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
    assert len(separate["files"]) == 6


def test_failed_sidecar_leaves_no_dangling_names(exported):
    failing = exported["expected"]["failing"]
    assert failing["error"] and failing["error"].startswith("SkinShadingError") and "simulated" in failing["error"]
    assert failing["calls"] == 3 and failing["files"] == ["head.glb"]  # the two written were removed
    material = _glb_json(exported["out"] / "failing" / "head.glb")["materials"][0]
    assert "skin_shading" not in (material.get("extras") or {})
    assert material["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(ROUGHNESS, abs=1e-6)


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


@pytest.mark.parametrize("name", ["main/head.glb", "eevee/head.glb", "separate/head.gltf"])
def test_khronos_validator(exported, gltf_validator, name):
    report = gltf_validator(exported["out"] / name)
    issues = report["issues"]
    summary = {k: issues[k] for k in ("numErrors", "numWarnings", "numInfos", "numHints")}
    print(f"{name}: glTF validator {report['validatorVersion']}: {summary}")
    for message in issues["messages"]:
        print(f"  {message['severity']} {message['code']} {message.get('pointer', '')}: {message['message']}")
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, errors
    assert {"KHR_materials_specular", "KHR_materials_ior"} <= set(report["info"].get("extensionsUsed", []))
