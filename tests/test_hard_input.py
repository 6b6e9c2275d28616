"""Bad input everywhere: the three operators and the four commands of ``python -m skin_shading``.

Each case checks a clear message (an operator's ERROR report, which a script sees as a
RuntimeError "Error: ...", not a Python traceback; a command's "error: ..." line and exit status 2)
and that the user's data is unchanged: the file's data-blocks (``test_old_files.snapshot``:
names, mesh coordinates / UVs / attributes, materials' and groups' nodes and links, image pixels)
and the output folder (file names and a hash of their bytes), before and after.

Read-only output folders: the tests run as root, where ``chmod`` does not stop writes.  They are
simulated (a) with a path under a regular file (``file.txt/sub``: no process can create it), and
(b) in-process, by making ``os.access`` report the folder unwritable and the temporary file
creation fail with EACCES, as on a read-only mount.

Undo: headless Blender has no window, so ``ed.undo`` cannot run (its poll fails even after
``ed.undo_push``); the tests check that every operator declares ``UNDO`` and that a refused one
returns CANCELLED having changed nothing, so there is nothing to undo.
"""

from __future__ import annotations

import errno
import hashlib
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from conftest import missing
from test_old_files import _pixels, diff, snapshot

REPO = Path(__file__).resolve().parents[1]
CORRUPT_PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR garbage"


# --- helpers ------------------------------------------------------------------------------------


def folder_state(path: Path) -> dict:
    """File names (recursive) and a hash of their bytes."""
    if not path.is_dir():
        return {}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture
def addon(bpy_module):
    import skin_shading

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    skin_shading.register()
    yield skin_shading
    skin_shading.unregister()
    bpy_module.ops.wm.read_factory_settings(use_empty=True)


def _normal_image(bpy, size=16):
    rng = np.random.default_rng(3)
    n = np.dstack([rng.normal(0, 0.3, (size, size, 2)), np.ones((size, size))])
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    rgba = np.ones((size, size, 4), np.float32)
    rgba[..., :3] = n * 0.5 + 0.5
    image = bpy.data.images.new("bumps", size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    return image


def _material_with_normal_map(bpy, image):
    material = bpy.data.materials.new("Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    return material


def _ball(bpy, name="Ball", normal_image=None, uvs=True):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)
    obj = bpy.context.active_object
    obj.name = name
    if not uvs:
        obj.data.uv_layers.remove(obj.data.uv_layers[0])
    if normal_image is not None:
        obj.data.materials.append(_material_with_normal_map(bpy, normal_image))
    return obj


def _edges_only(bpy, scene):
    mesh = bpy.data.meshes.new("edges")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
    obj = bpy.data.objects.new("Edges", mesh)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def _image_from_file(bpy, path: Path, content: bytes | None):
    """An image data-block reading ``path``; ``content=None``: the file is gone (moved or deleted)."""
    path.write_bytes(CORRUPT_PNG if content is None else content)
    image = bpy.data.images.load(str(path), check_existing=False)
    if content is None:
        path.unlink()
        image.reload()
    return image


def _run_op(op, **kwargs):
    """(result, message): the operator's result set, or None and the RuntimeError's text."""
    try:
        return op(**kwargs), ""
    except RuntimeError as ex:
        return None, str(ex)


def _clear_message(message):
    return "Traceback" not in message and "Error:" in message or "poll()" in message


# --- operators -------------------------------------------------------------------------------------


def _setup(bpy, case, tmp_path):
    """Build the scene of a bad-input case; returns the active object (or None)."""
    scene = bpy.context.scene
    bpy.ops.object.light_add(type="SUN")
    if case == "no active object":
        _ball(bpy)
        bpy.context.view_layer.objects.active = None
        return None
    if case == "camera":
        bpy.ops.object.camera_add()
        return bpy.context.active_object
    if case == "no faces":
        return _edges_only(bpy, scene)
    if case == "no uvs":
        return _ball(bpy, uvs=False)
    if case == "no material":
        return _ball(bpy)
    if case == "missing normal map file":
        return _ball(bpy, normal_image=_image_from_file(bpy, tmp_path / "gone.png", None))
    if case == "corrupt normal map file":
        return _ball(bpy, normal_image=_image_from_file(bpy, tmp_path / "broken.png", CORRUPT_PNG))
    if case == "unsupported normal map format":
        return _ball(bpy, normal_image=_image_from_file(bpy, tmp_path / "normal.txt", b"0.5 0.5 1.0\n"))
    raise AssertionError(case)


APPLY_CASES = {
    # case: (expected result, words of the message)
    "no active object": (None, "No active object"),
    "camera": (None, "not a mesh"),
    "no faces": (None, "no faces"),
    "no uvs": (None, "no UV map"),
    "no material": ({"FINISHED"}, ""),
    "missing normal map file": ({"FINISHED"}, ""),  # the texture is kept (pink, as Blender shows it)
    "corrupt normal map file": ({"FINISHED"}, ""),
}


@pytest.mark.parametrize("case", list(APPLY_CASES))
@pytest.mark.parametrize("model", ["PRE_INTEGRATED", "WRAP"])
def test_apply_operator_bad_input(bpy_module, addon, tmp_path, case, model):
    bpy = bpy_module
    bpy.context.scene.skin_shading.lut_size = 32
    obj = _setup(bpy, case, tmp_path)
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.apply_material, model=model)
    want, words = APPLY_CASES[case]
    assert result == want, message
    if want is None:
        assert words in message and _clear_message(message), message
        assert snapshot(bpy) == before, diff(before, snapshot(bpy))
        return
    # Accepted: the user's own data-blocks are untouched and a second run (redo) changes nothing.
    after = snapshot(bpy)
    for key, value in before.items():
        if key[0] == "mesh":  # only the material slot is new
            assert {**after[key], "materials": ()} == {**value, "materials": ()}, key
        elif key[0] == "image":  # apply marks the normal map Non-Color (on purpose: it is data)
            assert {**after[key], "colorspace": ""} == {**value, "colorspace": ""}, key
        elif key[0] == "material" and key[1] == "Source":
            assert after.get(key) == value, key
    assert obj.active_material.get("skin_shading_model") == model
    again, message = _run_op(bpy.ops.skin_shading.apply_material, model=model)
    assert again == {"FINISHED"}, message
    assert snapshot(bpy) == after, diff(after, snapshot(bpy))


def test_apply_operator_refuses_a_foreign_group_of_the_same_name_without_a_traceback(bpy_module, addon):
    bpy = bpy_module
    _ball(bpy)
    bpy.data.node_groups.new("Skin Wrap Lighting", "GeometryNodeTree")
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.apply_material, model="WRAP")
    assert result is None and "was not made by Skin Shading" in message
    assert snapshot(bpy) == before, diff(before, snapshot(bpy))


def test_apply_operator_foreign_group_message_is_a_report(bpy_module, addon):
    bpy = bpy_module
    _ball(bpy)
    bpy.data.node_groups.new("Skin Wrap Lighting", "GeometryNodeTree")
    result, message = _run_op(bpy.ops.skin_shading.apply_material, model="WRAP")
    assert result is None and _clear_message(message), message


@pytest.mark.parametrize("value, match", [(float("nan"), "curvature"), (float("inf"), "curvature"),
                                          (-1e-9, "curvature")])
def test_apply_refuses_invalid_curvature(bpy_module, addon, value, match):
    bpy = bpy_module
    obj = _ball(bpy)
    before = snapshot(bpy)
    with pytest.raises(addon.SkinShadingError, match=match):
        addon.apply_skin_material(obj, "PRE_INTEGRATED", curvature_per_mm=value, lut_size=32)
    assert snapshot(bpy) == before


@pytest.mark.parametrize("case", ["sidecar not json", "sidecar negative radius", "sidecar nan radius",
                                  "values above 1", "one row", "unsupported format"])
def test_apply_refuses_bad_lut_files(bpy_module, addon, tmp_path, case):
    from skin_shading.blender.images import expose_openimageio
    from skin_shading.core import imagefile
    from skin_shading.core.lut import generate

    bpy = bpy_module
    expose_openimageio()
    obj = _ball(bpy)
    path = tmp_path / "lut.exr"
    data = generate(16, 8).data
    if case == "values above 1":
        data = data * 2.0 + 0.1
    if case == "one row":
        data = data[:1]
    if case == "unsupported format":
        path = tmp_path / "lut.txt"
        path.write_text("not an image")
    else:
        imagefile.write_image(path, data)
    if case.startswith("sidecar"):
        text = {"sidecar not json": "{not json", "sidecar negative radius": '{"axes": {"min_radius_mm": -1}}',
                "sidecar nan radius": '{"axes": {"min_radius_mm": NaN}}'}[case]
        path.with_suffix(".json").write_text(text)
    before = snapshot(bpy)
    with pytest.raises(addon.SkinShadingError) as info:
        addon.apply_skin_material(obj, "PRE_INTEGRATED", lut_path=path)
    assert snapshot(bpy) == before, diff(before, snapshot(bpy))
    assert str(path.name) in str(info.value) or "LUT" in str(info.value) or "min_radius" in str(info.value)


def test_settings_clamp_absurd_sizes_to_the_documented_limits(bpy_module, addon):
    from skin_shading.blender.bake import MAX_BAKE_SIZE
    from skin_shading.core.lut import MAX_LUT_SIZE

    settings = bpy_module.context.scene.skin_shading
    settings.lut_size = 10**9
    settings.bake_size = 10**9
    assert settings.lut_size == MAX_LUT_SIZE and settings.bake_size == MAX_BAKE_SIZE
    settings.lut_size = -5
    settings.bake_size = 0
    assert settings.lut_size >= 2 and settings.bake_size >= 16
    settings.lod_pixels = -3.0
    assert settings.lod_pixels == 0.0
    from evaluation.bench_bake import MAX_BENCH_NORMAL_SIZE

    assert MAX_BENCH_NORMAL_SIZE == MAX_BAKE_SIZE  # bench bake refuses what the bakes refuse


BAKE_CASES = {
    "no active object": "Select a mesh",
    "camera": "Select a mesh",
    "no faces": "no faces",
    "no uvs": "no normal map",  # the default maps include the softened normals
    "no material": "no normal map",
    "missing normal map file": "no pixels",
    "corrupt normal map file": "no pixels",
    "unsupported normal map format": "no pixels",
}


@pytest.mark.parametrize("case", list(BAKE_CASES))
def test_bake_operator_bad_input(bpy_module, addon, tmp_path, case):
    bpy = bpy_module
    bpy.context.scene.skin_shading.bake_size = 16
    _setup(bpy, case, tmp_path)
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.bake)
    assert result is None and BAKE_CASES[case] in message and _clear_message(message), message
    assert snapshot(bpy) == before, diff(before, snapshot(bpy))


def test_bake_operator_twice_is_idempotent(bpy_module, addon):
    bpy = bpy_module
    settings = bpy.context.scene.skin_shading
    settings.bake_size = 16
    obj = _ball(bpy, normal_image=_normal_image(bpy))
    user_uv = snapshot(bpy)[("mesh", obj.data.name)]["uv_layers"]
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    first = snapshot(bpy)
    assert first[("mesh", obj.data.name)]["uv_layers"][:len(user_uv)] == user_uv  # the user's UVs untouched
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    assert snapshot(bpy) == first, diff(first, snapshot(bpy))


def test_bake_without_uvs_keeps_trying_nothing_twice(bpy_module, addon):
    """No UV map, curvature only: the bake unwraps 'SkinBake' once; a second bake reuses it."""
    bpy = bpy_module
    settings = bpy.context.scene.skin_shading
    settings.bake_size = 16
    settings.bake_normals = False
    obj = _ball(bpy, uvs=False)
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    assert [layer.name for layer in obj.data.uv_layers] == ["SkinBake"]
    first, pixels = snapshot(bpy, names_only=("images",)), _pixels(bpy.data.images["Ball Curvature"])
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    assert snapshot(bpy, names_only=("images",)) == first, diff(first, snapshot(bpy))
    # The first bake rasterises xatlas' float64 UVs, the second the stored float32 map: 2e-10 apart.
    np.testing.assert_allclose(_pixels(bpy.data.images["Ball Curvature"]), pixels, atol=1e-6)


def test_bake_leaves_a_user_image_with_the_same_name_alone(bpy_module, addon):
    bpy = bpy_module
    bpy.context.scene.skin_shading.bake_size = 16
    bpy.context.scene.skin_shading.bake_normals = False
    _ball(bpy)
    mine = bpy.data.images.new("Ball Curvature", 4, 4)
    mine.use_fake_user = True
    before = snapshot(bpy)[("image", "Ball Curvature")]
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    assert snapshot(bpy).get(("image", "Ball Curvature")) == before


def test_bake_into_a_read_only_folder_changes_nothing(bpy_module, addon, tmp_path, monkeypatch):
    from skin_shading.blender import bake
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    obj = _ball(bpy)
    out = tmp_path / "out"
    out.mkdir()
    _read_only(monkeypatch, out)
    before = snapshot(bpy)
    with pytest.raises(SkinShadingError):
        bake.bake(obj, bake.BakeSettings(size=16, maps=("curvature",), mm_per_unit=10.0, out_dir=str(out)))
    assert snapshot(bpy) == before, diff(before, snapshot(bpy))
    assert folder_state(out) == {}


def test_set_mm_per_unit_without_an_object(bpy_module, addon, tmp_path):
    bpy = bpy_module
    _setup(bpy, "no active object", tmp_path)
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.set_mm_per_unit, mm_per_unit=5.0)
    assert result is None and "Select a mesh object" in message
    assert snapshot(bpy) == before


def test_set_mm_per_unit_refuses_a_non_mesh(bpy_module, addon, tmp_path):
    bpy = bpy_module
    _setup(bpy, "camera", tmp_path)
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.set_mm_per_unit, mm_per_unit=5.0)
    assert result is None and "mesh" in message
    assert snapshot(bpy) == before


@pytest.mark.parametrize("value", [-1.0, 0.0, 1e-30, float("inf"), 17.5])
def test_set_mm_per_unit_values(bpy_module, addon, value):
    from skin_shading.blender.bake import MM_PER_UNIT_KEY, mm_per_unit_for

    bpy = bpy_module
    obj = _ball(bpy)
    assert bpy.ops.skin_shading.set_mm_per_unit(mm_per_unit=value) == {"FINISHED"}
    stored = obj[MM_PER_UNIT_KEY]
    assert np.isfinite(stored) and stored > 0  # clamped to the property's range
    first = snapshot(bpy)
    assert bpy.ops.skin_shading.set_mm_per_unit(mm_per_unit=value) == {"FINISHED"}  # idempotent
    assert snapshot(bpy) == first
    assert mm_per_unit_for(obj, bpy.context.scene)[0] == pytest.approx(stored)


def test_set_mm_per_unit_refuses_nan(bpy_module, addon):
    bpy = bpy_module
    _ball(bpy)
    before = snapshot(bpy)
    result, message = _run_op(bpy.ops.skin_shading.set_mm_per_unit, mm_per_unit=float("nan"))
    assert result is None and snapshot(bpy) == before


def test_operators_declare_undo(bpy_module, addon):
    bpy = bpy_module
    for name in ("SKIN_SHADING_OT_apply_material", "SKIN_SHADING_OT_bake", "SKIN_SHADING_OT_set_mm_per_unit"):
        assert {"REGISTER", "UNDO"} <= set(getattr(bpy.types, name).bl_options), name
    # Without a window there is no undo to run, even once the undo system is initialised.
    bpy.ops.ed.undo_push(message="start")
    assert not bpy.ops.ed.undo.poll()


# --- read-only folders, simulated -----------------------------------------------------------------


def _read_only(monkeypatch, folder: Path):
    """Make ``folder`` behave as on a read-only mount, in this process (root ignores chmod)."""
    import tempfile

    real_access, real_mkstemp = os.access, tempfile.mkstemp
    folder = str(folder)

    def access(path, mode, *args, **kwargs):
        if str(path) == folder and mode & os.W_OK:
            return False
        return real_access(path, mode, *args, **kwargs)

    def mkstemp(*args, **kwargs):
        if str(kwargs.get("dir", "")) == folder:
            raise PermissionError(errno.EACCES, "Permission denied", folder)
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(os, "access", access)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


def _oiio_or_skip():
    try:
        import OpenImageIO  # noqa: F401
    except ImportError:
        try:
            import bpy

            bpy.utils.expose_bundled_modules()
            import OpenImageIO  # noqa: F401
        except (ImportError, AttributeError):
            missing("OpenImageIO is not importable here")


def test_lut_command_into_a_read_only_folder(tmp_path, monkeypatch, capsys):
    from skin_shading import cli

    _oiio_or_skip()
    _read_only(monkeypatch, tmp_path)
    assert cli.main(["lut", "--size", "8", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "error: cannot write the LUT files" in err and "Traceback" not in err
    assert folder_state(tmp_path) == {}


def test_lut_command_failing_midway_leaves_no_partial_set(tmp_path, monkeypatch, capsys):
    """The PNG cannot be written (disk full): the EXR written just before is removed again."""
    from skin_shading import cli
    from skin_shading.core import imagefile

    _oiio_or_skip()
    real = imagefile.write_image

    def write_image(path, *args, **kwargs):
        if str(path).endswith(".png"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, *args, **kwargs)

    monkeypatch.setattr(imagefile, "write_image", write_image)
    (tmp_path / "keep.txt").write_text("mine")
    before = folder_state(tmp_path)
    assert cli.main(["lut", "--size", "8", "--out", str(tmp_path)]) == 2
    assert "No space left" in capsys.readouterr().err
    assert folder_state(tmp_path) == before


# --- the command line, in subprocesses ------------------------------------------------------------

#: case -> (arguments, expected exit status, words of stderr).  "{t}" is the case's own folder; every case
#: gets {t}/in.blend (a ball with a packed normal map, a camera and an edges-only mesh), {t}/out (empty,
#: except for the "existing" cases), {t}/file.txt, {t}/broken.blend, {t}/broken.png, {t}/normal.txt.
CLI_CASES = {
    # lut (numpy only)
    "lut: out under a file": (["lut", "--size", "8", "--out", "{t}/file.txt/sub"], 2, "does not exist"),
    "lut: out is a file": (["lut", "--size", "8", "--out", "{t}/file.txt"], 2, "not a folder"),
    "lut: missing folder": (["lut", "--size", "8", "--out", "{t}/nope"], 2, "does not exist"),
    "lut: absurd size": (["lut", "--size", "100000", "--out", "{t}/out"], 2, "limited to 4096"),
    "lut: zero size": (["lut", "--size", "0x16", "--out", "{t}/out"], 2, "at least 2 x 2"),
    "lut: not a size": (["lut", "--size", "big", "--out", "{t}/out"], 2, "size must be N or WxH"),
    "lut: nan radius": (["lut", "--size", "8", "--min-radius-mm", "nan", "--out", "{t}/out"], 2, "min_radius_mm"),
    "lut: negative radius": (["lut", "--size", "8", "--min-radius-mm", "-1", "--out", "{t}/out"], 2,
                             "min_radius_mm"),
    "lut: unknown model": (["lut", "--size", "8", "--model", "cube", "--out", "{t}/out"], 2, "invalid choice"),
    "lut: existing files": (["lut", "--size", "8", "--out", "{t}/out"], 2, "refusing to overwrite"),
    # bench lut / bench bake
    "bench lut: absurd size": (["bench", "lut", "--sizes", "100000"], 2, "between 2 and 4096"),
    "bench lut: not sizes": (["bench", "lut", "--sizes", "a,b"], 2, "comma-separated integers"),
    "bench lut: naive size 1": (["bench", "lut", "--sizes", "8", "--naive-size", "1"], 2, "--naive-size"),
    "bench lut: no naive samples": (["bench", "lut", "--sizes", "8", "--naive-samples", "0"], 2,
                                    "--naive-samples"),
    "bench bake: absurd normal map": (["bench", "bake", "--normal-size", "100000"], 2, "--normal-size"),
    "bench bake: no triangles": (["bench", "bake", "--triangles", "0"], 2, "--triangles"),
    "bench: nothing": (["bench"], 2, "WHAT"),
    # bake (bpy)
    "bake: missing input": (["bake", "{t}/none.blend", "--out", "{t}/out"], 2, "not found"),
    "bake: unsupported input": (["bake", "{t}/file.txt", "--out", "{t}/out"], 2, "unsupported input"),
    "bake: corrupt blend": (["bake", "{t}/broken.blend", "--out", "{t}/out"], 2, "broken.blend"),
    "bake: no object": (["bake", "{t}/in.blend", "--object", "Nobody", "--out", "{t}/out"], 2, "no object named"),
    "bake: camera": (["bake", "{t}/in.blend", "--object", "Camera", "--out", "{t}/out", "--maps", "curvature"], 2,
                     "mesh"),
    "bake: no faces": (["bake", "{t}/in.blend", "--object", "Edges", "--out", "{t}/out", "--maps", "curvature"], 2,
                       "no faces"),
    "bake: missing normal map": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                                  "normals", "--normal-map", "{t}/gone.png"], 2, "cannot read the normal map"),
    "bake: corrupt normal map": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                                  "normals", "--normal-map", "{t}/broken.png"], 2, "cannot read the normal map"),
    "bake: unsupported normal map": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                                      "normals", "--normal-map", "{t}/normal.txt"], 2,
                                     "cannot read the normal map"),
    "bake: out under a file": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/file.txt/sub"], 2,
                               "does not exist"),
    "bake: existing files": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                              "curvature", "--size", "16"], 2, "overwrite"),
    "bake: absurd size": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--size", "100000"], 2,
                          "--size must be between 16 and 8192"),
    "bake: nan mm per unit": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                               "curvature", "--mm-per-unit", "nan"], 2, "millimetres per unit"),
    "bake: unknown format": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--formats", "jpg"],
                             2, "choose from exr, png, tif"),
    "bake: negative smoothing": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out", "--maps",
                                  "curvature", "--size", "16", "--smoothing", "-1"], 2, "smoothing"),
    "bake: save over an existing file": (["bake", "{t}/in.blend", "--object", "Ball", "--out", "{t}/out",
                                          "--maps", "curvature", "--size", "16", "--save", "{t}/file.txt"], 2,
                                         "overwrite"),
    # demo (bpy)
    "demo: absurd size": (["demo", "--size", "100000", "--out", "{t}/out"], 2, "--size must be between"),
    "demo: unknown subject": (["demo", "--subject", "dragon", "--out", "{t}/out"], 2, "invalid choice"),
    "demo: out under a file": (["demo", "--subject", "sphere", "--size", "16", "--samples", "1",
                                "--out", "{t}/file.txt/sub"], 2, "file.txt"),
}

CLI_XFAIL: dict = {}  # cases expected to fail (none at present)


def _prepare_case(bpy, folder: Path, case: str, blend_bytes: bytes):
    folder.mkdir()
    (folder / "out").mkdir()
    (folder / "in.blend").write_bytes(blend_bytes)
    (folder / "file.txt").write_text("a regular file")
    (folder / "broken.blend").write_bytes(b"BLENDER-v999 this is not a blend file")
    (folder / "broken.png").write_bytes(CORRUPT_PNG)
    (folder / "normal.txt").write_text("0.5 0.5 1.0\n")
    if case == "lut: existing files":
        for ext in ("exr", "png", "json"):
            (folder / "out" / f"skin_lut_ring_8x8.{ext}").write_bytes(b"precious " + ext.encode())
    if case == "bake: existing files":
        (folder / "out" / "Ball_curvature.exr").write_bytes(b"precious")


def _cli(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "skin_shading", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def cli_runs(bpy_module, tmp_path_factory):
    """Every CLI case run once, two at a time; returns case -> (before, after, process)."""
    bpy = bpy_module
    import skin_shading  # noqa: F401

    bpy.ops.wm.read_factory_settings(use_empty=True)
    _ball(bpy, normal_image=_normal_image(bpy))
    bpy.ops.object.camera_add()
    _edges_only(bpy, bpy.context.scene)
    root = tmp_path_factory.mktemp("cli")
    source = root / "source.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(source), copy=True)
    blend_bytes = source.read_bytes()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    jobs = {}
    for k, case in enumerate(CLI_CASES):
        folder = root / f"case{k}"
        _prepare_case(bpy, folder, case, blend_bytes)
        jobs[case] = (folder, [a.replace("{t}", str(folder)) for a in CLI_CASES[case][0]], folder_state(folder))
    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {case: pool.submit(_cli, args, folder) for case, (folder, args, _) in jobs.items()}
        results = {case: future.result() for case, future in futures.items()}
    return {case: (jobs[case][2], folder_state(jobs[case][0]), results[case]) for case in CLI_CASES}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=CLI_XFAIL[c]))
                                  if c in CLI_XFAIL else c for c in CLI_CASES])
def test_cli_bad_input(cli_runs, case):
    before, after, proc = cli_runs[case]
    _, status, words = CLI_CASES[case]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == status, (proc.returncode, proc.stderr[-2000:])
    assert words in proc.stderr, proc.stderr[-2000:]
    assert "error" in proc.stderr
    # Nothing in the case's folder changed: the input .blend, the output folder, the other files.
    assert after == before, sorted(set(after.items()) ^ set(before.items()))


def test_cli_second_run_is_idempotent(bpy_module, tmp_path):
    """``lut --overwrite`` and ``bake --overwrite`` twice: the same files with the same pixels (the EXR
    header's DateTime differs, so not the same bytes); the input untouched."""
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    _ball(bpy, normal_image=_normal_image(bpy))
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    source = blend.read_bytes()
    out = tmp_path / "out"
    out.mkdir()
    runs = [["lut", "--size", "8", "--out", str(out), "--overwrite"],
            ["bake", str(blend), "--object", "Ball", "--out", str(out), "--size", "16", "--maps",
             "curvature,normals", "--mm-per-unit", "10", "--overwrite"]]
    from skin_shading.core import imagefile

    _oiio_or_skip()
    states = []
    for _ in range(2):
        for args in runs:
            proc = _cli(args, tmp_path)
            assert proc.returncode == 0, proc.stderr[-2000:]
        states.append({p.name: imagefile.read_image(p).tobytes() if p.suffix in (".exr", ".png") else p.read_bytes()
                       for p in sorted(out.iterdir())})
    assert states[0] == states[1]
    assert {"skin_lut_ring_8x8.exr", "Ball_curvature.exr", "Ball_normal_R.exr"} <= set(states[0])
    assert blend.read_bytes() == source
