"""The bakes in headless Blender: curvature, softened normals, UVs, export, CLI, bad input."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SIZE = 64


@pytest.fixture
def scene(bpy_module):
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _datablocks(bpy):
    return {kind: sorted(item.name for item in getattr(bpy.data, kind))
            for kind in ("materials", "node_groups", "images", "objects", "meshes")}


def _noise_normal_image(bpy, size=64, seed=1):
    """A tangent-space normal map of random bumps (Non-Color float image)."""
    rng = np.random.default_rng(seed)
    slopes = rng.normal(0.0, 0.4, (size, size, 2))
    normals = np.dstack([slopes, np.ones((size, size))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    image = bpy.data.images.new("bumps", size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    return image


def _sphere_with_normal_map(bpy, radius=1.0):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, segments=32, ring_count=16)
    obj = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("Skin Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = _noise_normal_image(bpy)
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    obj.data.materials.append(material)
    return obj


def _settings(**kw):
    from skin_shading.blender.bake import BakeSettings

    kw.setdefault("size", SIZE)
    kw.setdefault("mm_per_unit", 10.0)
    return BakeSettings(**kw)


@pytest.mark.smoke
def test_bake_curvature_and_normals(scene, bpy_module, tmp_path):
    from skin_shading.blender import bake
    from skin_shading.core import imagefile

    bpy = bpy_module
    obj = _sphere_with_normal_map(bpy, radius=2.0)
    uv_maps = [layer.name for layer in obj.data.uv_layers]
    progress = []
    result = bake.bake(obj, _settings(out_dir=str(tmp_path), formats=("exr", "png")), scene,
                       progress=lambda f, m: progress.append(f))
    assert progress == sorted(progress) and progress[-1] == 1.0
    # A sphere of radius 2 units at 10 mm per unit: curvature 1/20 per mm.
    attribute = obj.data.attributes["skin_curvature"]
    values = np.empty(len(obj.data.vertices), dtype=np.float32)
    attribute.data.foreach_get("value", values)
    assert np.median(values) == pytest.approx(0.05, rel=0.02)
    # The UV sphere's own UVs do not overlap: baked through them, no new map.
    assert result.uv_map == uv_maps[0] and [layer.name for layer in obj.data.uv_layers] == uv_maps
    image = bpy.data.images[result.curvature_image]
    assert image.is_float and image.colorspace_settings.is_data and tuple(image.size) == (SIZE, SIZE)
    pixels = np.empty(SIZE * SIZE * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    covered = pixels.reshape(SIZE, SIZE, 4)[8:56, 8:56, 0]  # away from the poles' rows and the seam
    assert np.median(covered) == pytest.approx(0.05, rel=0.05)
    assert len(result.normal_images) == 3
    for name in result.normal_images:
        normals = np.empty(64 * 64 * 4, dtype=np.float32)
        bpy.data.images[name].pixels.foreach_get(normals)
        decoded = normals.reshape(64, 64, 4)[..., :3] * 2 - 1
        assert np.allclose(np.linalg.norm(decoded, axis=2), 1.0, atol=2e-2)
    # Red is softened most: its bumps are the weakest.
    spread = [np.std(np.array(bpy.data.images[n].pixels[:]).reshape(64, 64, 4)[..., 0]) for n in result.normal_images]
    assert spread[0] < spread[1] < spread[2]
    files = sorted(Path(p).name for p in result.files)
    assert "Sphere_curvature.exr" in files and "Sphere_normal_R.png" in files
    exported = imagefile.read_image(tmp_path / "Sphere_curvature.exr")
    assert np.median(exported[8:56, 8:56, 0]) == pytest.approx(0.05, rel=0.05)
    record = json.loads(obj[bake.BAKE_KEY])
    assert record["curvature_image"] == result.curvature_image


def test_rebake_and_apply_duplicate_nothing(scene, bpy_module):
    import skin_shading
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere_with_normal_map(bpy)
    bpy.ops.object.light_add(type="SUN")
    bpy.context.view_layer.objects.active = obj
    # A sphere's curvature is constant: the plan would use a constant, so force the texture.
    bake.bake(obj, _settings(), scene)
    result = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", overrides={"curvature_texture": True})
    assert result.group.name == f"Skin Pre-Integrated (Baked Normals) · {result.material.name}"
    nodes = result.material.node_tree.nodes
    assert nodes["Skin Curvature"].image.name == "Sphere Curvature"
    assert nodes["Skin Softened Red Texture"].image.name == "Sphere Normal R"
    assert nodes["Skin Material"].inputs["Red Normal"].links[0].from_node.name == "Skin Softened Red"
    inner = result.material_group
    assert inner.nodes["Shading Sun"].node_tree == result.group
    before = _datablocks(bpy)
    bake.bake(obj, _settings(), scene)
    skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", overrides={"curvature_texture": True})
    assert _datablocks(bpy) == before
    # The softened maps come from the original detailed map, not from a previous bake.
    source, _ = __import__("skin_shading.blender.material", fromlist=["x"]).find_normal_map(obj)
    assert source.name == "bumps"


def test_no_uvs_unwraps_with_xatlas(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    obj = bpy.context.active_object
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    assert result.uv_map == bake.BAKE_UV_MAP
    assert [layer.name for layer in obj.data.uv_layers] == [bake.BAKE_UV_MAP]
    assert any("xatlas" in note for note in result.notes)


def test_overlapping_uvs_get_a_new_map_and_the_old_one_is_kept(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    obj = bpy.context.active_object
    layer = obj.data.uv_layers[0]
    collapsed = np.tile([0.1, 0.1, 0.9, 0.1, 0.5, 0.9], len(layer.data) // 3 + 1)[: 2 * len(layer.data)]
    layer.data.foreach_set("uv", collapsed.astype(np.float32))
    obj.data.update()
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    assert result.uv_map == bake.BAKE_UV_MAP
    kept = np.empty(2 * len(layer.data), dtype=np.float32)
    obj.data.uv_layers[0].data.foreach_get("uv", kept)
    assert np.array_equal(kept, collapsed.astype(np.float32))


def test_cancelled_bake_changes_nothing(scene, bpy_module, tmp_path):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere_with_normal_map(bpy)
    before = _datablocks(bpy)
    steps = bake.bake_steps(obj, _settings(out_dir=str(tmp_path)), scene)
    for _ in range(4):
        next(steps)
    steps.close()
    assert _datablocks(bpy) == before
    assert "skin_curvature" not in obj.data.attributes and bake.BAKE_KEY not in obj
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("case", ["existing file", "missing folder", "no normal map", "bad size", "bad map",
                                  "camera", "no faces", "bad mm"])
def test_bad_bake_input_changes_nothing(scene, bpy_module, tmp_path, case):
    from skin_shading.blender import bake
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    kw = {"out_dir": str(tmp_path)}
    obj = _sphere_with_normal_map(bpy)
    if case == "existing file":
        (tmp_path / "Sphere_curvature.exr").write_bytes(b"precious")
    elif case == "missing folder":
        kw["out_dir"] = str(tmp_path / "nope")
    elif case == "no normal map":
        bpy.ops.mesh.primitive_cube_add()
        obj = bpy.context.active_object
        kw["maps"] = ("normals",)
    elif case == "bad size":
        kw["size"] = 100000
    elif case == "bad map":
        kw["maps"] = ("bogus",)
    elif case == "camera":
        bpy.ops.object.camera_add()
        obj = bpy.context.active_object
    elif case == "no faces":
        mesh = bpy.data.meshes.new("edges")
        mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
        obj = bpy.data.objects.new("Edges", mesh)
        scene.collection.objects.link(obj)
    elif case == "bad mm":
        kw["mm_per_unit"] = -3.0
    before = _datablocks(bpy)
    files_before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(SkinShadingError) as info:
        bake.bake(obj, _settings(**kw), scene)
    assert _datablocks(bpy) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == files_before
    if case == "existing file":
        assert (tmp_path / "Sphere_curvature.exr").read_bytes() == b"precious"
        assert "overwrite" in str(info.value)
    expected = {"existing file": "overwrite", "missing folder": "does not exist", "no normal map": "no normal map",
                "bad size": "bake size", "bad map": "unknown maps", "camera": "mesh", "no faces": "no faces",
                "bad mm": "millimetres per unit"}[case]
    assert expected in str(info.value)


def test_mm_per_unit_sources(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_cube_add()
    obj = bpy.context.active_object
    assert bake.mm_per_unit_for(obj, scene) == (1000.0, "scene units")
    scene.unit_settings.scale_length = 0.01
    assert bake.mm_per_unit_for(obj, scene)[0] == pytest.approx(10.0)
    obj[bake.MM_PER_UNIT_KEY] = 17.5
    assert bake.mm_per_unit_for(obj, scene)[0] == 17.5
    assert bake.mm_per_unit_for(obj, scene, 3.0) == (3.0, "given")


def test_object_scale_and_modifiers_are_included(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=32, ring_count=16)
    obj = bpy.context.active_object
    obj.scale = (3.0, 3.0, 3.0)
    bake.bake(obj, _settings(maps=("curvature",), mm_per_unit=1.0), scene)
    values = np.empty(len(obj.data.vertices), dtype=np.float32)
    obj.data.attributes["skin_curvature"].data.foreach_get("value", values)
    assert np.median(values) == pytest.approx(1 / 3.0, rel=0.02)
    obj.modifiers.new("sub", "SUBSURF").levels = 1
    result = bake.bake(obj, _settings(maps=("curvature",), mm_per_unit=1.0), scene)
    assert any("vertex count" in note for note in result.notes)


def test_the_curvatures_repairs_and_deprecations_reach_the_bakes_notes(scene, bpy_module):
    """What the curvature core reports (a loose vertex set to 0) and the deprecated iterations' advice
    are in the bake's notes, once each: the core hands its note to the bake's list (no warnings filter).
    Fails with the core's notes list dropped, or the deprecation note not forwarded."""
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=16, ring_count=8)
    obj = bpy.context.active_object
    obj.data.vertices.add(1)  # in no face
    obj.data.vertices[-1].co = (5.0, 5.0, 5.0)
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    repaired = [n for n in result.notes if "repaired its input" in n]
    assert len(repaired) == 1 and "1 loose vertices" in repaired[0], result.notes
    result = bake.bake(obj, _settings(maps=("curvature",), smoothing=2), scene)
    assert sum("1-ring iterations" in n for n in result.notes) == 1, result.notes


def _run_cli(args, cwd, env_extra=None):
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "skin_shading", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_cli_bake_end_to_end(bpy_module, tmp_path, blender_user_dir):
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = _sphere_with_normal_map(bpy)
    obj.name = "Head"
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = tmp_path / "out"
    out.mkdir()
    env = {"PYTHONPATH": str(REPO)}
    proc = _run_cli(["bake", str(blend), "--object", "Head", "--out", str(out), "--size", "32",
                     "--mm-per-unit", "10", "--formats", "exr,tif"], tmp_path, env)
    assert proc.returncode == 0, proc.stderr
    assert "[100.0 %] done" in proc.stdout
    # A unit sphere at 10 mm per unit: curvature 1/(1 x 10 mm) = 0.1 /mm (a coarse 32 x 16 UV sphere).
    median = re.search(r"curvature \(1/mm\): .*median ([0-9.e-]+)", proc.stdout)
    assert median and float(median.group(1)) == pytest.approx(0.1, rel=0.02), proc.stdout
    names = sorted(p.name for p in out.iterdir())
    for expected in ("Head_curvature.exr", "Head_curvature.tif", "Head_normal_B.exr", "skin_lut_ring_256x256.exr",
                     "skin_lut_ring_256x256.txt", "skin_lut_ring_256x256.json"):
        assert expected in names
    assert "N.L * 0.5 + 0.5" in (out / "skin_lut_ring_256x256.txt").read_text()
    # Again without --overwrite: refused, files untouched.
    stamp = (out / "Head_curvature.exr").stat().st_mtime_ns
    again = _run_cli(["bake", str(blend), "--object", "Head", "--out", str(out), "--size", "32"], tmp_path, env)
    assert again.returncode == 2 and "overwrite" in again.stderr
    assert (out / "Head_curvature.exr").stat().st_mtime_ns == stamp


@pytest.mark.parametrize("case", ["missing object", "missing input", "unsupported", "missing folder"])
def test_cli_bad_input(bpy_module, tmp_path, case):
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    args = {"missing object": [str(blend), "--object", "Nobody", "--out", str(tmp_path)],
            "missing input": [str(tmp_path / "none.blend"), "--out", str(tmp_path)],
            "unsupported": [str(tmp_path / "x.stl"), "--out", str(tmp_path)],
            "missing folder": [str(blend), "--out", str(tmp_path / "nope")]}[case]
    if case == "unsupported":
        (tmp_path / "x.stl").write_text("solid x")
    proc = _run_cli(["bake", *args], tmp_path, {"PYTHONPATH": str(REPO)})
    assert proc.returncode == 2
    message = {"missing object": "no object named 'Nobody'", "missing input": "not found",
               "unsupported": "unsupported input", "missing folder": "does not exist"}[case]
    assert message in proc.stderr


def test_glb_input(bpy_module, tmp_path):
    """A .glb exported from Blender bakes from the CLI (importer path)."""
    glb = tmp_path / "ball.glb"
    # Exported in its own process: after the glTF exporter has run, the bpy 4.2 module crashes at
    # interpreter exit.
    export = (
        "import bpy, addon_utils\n"
        "bpy.ops.wm.read_factory_settings(use_empty=True)\n"
        "bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)\n"
        "bpy.context.active_object.name = 'Ball'\n"
        "addon_utils.enable('io_scene_gltf2', default_set=False)\n"
        f"bpy.ops.export_scene.gltf(filepath={str(glb)!r}, export_format='GLB')\n"
        "import os; os._exit(0)\n"  # skip the interpreter teardown that crashes after the exporter ran
    )
    subprocess.run([sys.executable, "-c", export], check=True, capture_output=True, timeout=300)
    out = tmp_path / "out"
    out.mkdir()
    proc = _run_cli(["bake", str(glb), "--object", "Ball", "--out", str(out), "--size", "32", "--maps", "curvature",
                     "--mm-per-unit", "20"], tmp_path, {"PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr
    assert (out / "Ball_curvature.exr").exists()


def test_scanned_head_bake(bpy_module, shared_assets, tmp_path):
    """The scanned head: curvature, three softened normal maps at 1024² and the LUT."""
    from skin_shading.blender import bake
    from evaluation import demo

    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(shared_assets)
    result = bake.bake(head, bake.BakeSettings(size=1024, mm_per_unit=demo.HEAD_MM_PER_UNIT,
                                               maps=("curvature", "normals", "lut"), out_dir=str(tmp_path)),
                       bpy.context.scene)
    stats = result.curvature_stats
    # A head: mostly gentle (radius 10-100 mm), sharper at the ears, nose and lips.
    assert 0.005 < stats["p50"] < 0.3  # 0.12 /mm measured at smoothing 1: the scan has mm-scale detail
    assert stats["p99"] > stats["p50"]
    assert len(result.normal_images) == 3 and result.curvature_image
    print("head bake seconds:", {k: round(v, 2) for k, v in result.seconds.items()})


def test_bake_operator(scene, bpy_module):
    import skin_shading

    bpy = bpy_module
    skin_shading.register()
    try:
        obj = _sphere_with_normal_map(bpy)
        scene.skin_shading.bake_size = 32
        skin_shading.apply_skin_material(obj, "PRE_INTEGRATED")
        assert bpy.ops.skin_shading.bake() == {"FINISHED"}
        # The operator rewires the skin material to the new maps.
        assert obj.active_material.node_tree.nodes.get("Skin Softened Red Texture") is not None
        assert {"REGISTER", "UNDO"} <= set(bpy.types.SKIN_SHADING_OT_bake.bl_options)
        bpy.ops.object.camera_add()
        with pytest.raises(RuntimeError, match="poll"):
            bpy.ops.skin_shading.bake()
    finally:
        skin_shading.unregister()


@pytest.mark.evaluation
def test_bench_bake_runs(bpy_module, tmp_path):
    """The benchmark command on reduced settings, so that it cannot rot (no timing asserted)."""
    proc = _run_cli(["bench", "bake", "--triangles", "20000", "--normal-size", "256", "--repeats", "1"], tmp_path,
                    {"PYTHONPATH": str(REPO)})
    assert proc.returncode in (0, 1), proc.stderr
    assert "curvature, " in proc.stdout and "softened normal maps" in proc.stdout and "scanned head" in proc.stdout


@pytest.mark.evaluation
def test_bench_render_runs(bpy_module, tmp_path, blender_user_dir):
    """``bench render`` on a tiny frame, so that it cannot rot (no timing asserted): every row and both
    ratio columns are printed, and the full plan really renders with shadows, Blended with its physical
    specular computed in the material (EEVEE's lobes Dithered, the paper's look Blended)."""
    proc = _run_cli(["bench", "render", "--size", "32", "--samples", "1", "--repeats", "1", "--warm-up", "0"], tmp_path,
                    {"PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    for row in ("Emission (EEVEE's fixed cost)", "Principled BSDF (no subsurface)",
                "skin, full plan, physical specular in the material (Blended: the default)",
                "skin, full plan, EEVEE's BSDF lobes (Dithered)",
                "the paper's Blinn-Phong (Blended)", "skin, level of detail (wrap lighting, Blended)", "shading ratio",
                "skin / Principled subsurface", "what the LOD saves", "Diffuse BSDF (Lambert), the same normal map",
                "skin / Lambert (Diffuse BSDF)", "skin, full plan + transmission forced on",
                "transmission forced on / off = ", "forced on (would be off"):
        assert row in out, out
    assert "on  shadows" in out and "on  shadow scatter (forced)" in out and "render method: BLENDED" in out


def test_corners_are_one_uv_vertex_where_vertex_and_uv_agree(bpy_module):
    """bake.dedupe_corners against np.unique over (vertex, UV to 7 decimals) rows: the same UV vertices in
    the same order and the same index for every corner, on corners in a mesh's random order where a few
    per cent of the vertices carry two or three UVs in any order (seams: A B A must be two UV vertices, not
    three), UVs equal to within the rounding, a NaN UV, and vertex indices too large to pack (the lexsort
    path).  Fails when corners that agree are split (an island cut at a seam vertex) or ones that differ are
    joined."""
    from skin_shading.blender.bake import dedupe_corners

    rng = np.random.default_rng(5)
    n_vertices = 5000
    loop_vertex = rng.permutation(np.repeat(np.arange(n_vertices), 6))
    loop_uv = rng.random((n_vertices, 2))[loop_vertex]
    seam = rng.random(len(loop_vertex)) < 0.04
    loop_uv[seam] += rng.integers(1, 3, int(seam.sum()))[:, None] * 0.125  # a second or third UV
    loop_uv[::7] += 2e-9  # the same UV to 7 decimals
    loop_uv[11] = np.nan
    for vertices in (loop_vertex, loop_vertex + 2**59):
        uv, index = dedupe_corners(vertices, loop_uv)
        rounded = np.nan_to_num(np.round(loop_uv, 7), nan=-1.0)
        rows = np.column_stack([(vertices - vertices.min()).astype(np.float64), rounded])
        expected, expected_index = np.unique(rows, axis=0, return_inverse=True)
        assert len(uv) == len(expected) < len(loop_vertex)
        np.testing.assert_array_equal(np.nan_to_num(uv, nan=-1.0), expected[:, 1:])
        np.testing.assert_array_equal(index, expected_index.reshape(-1))
    empty_uv, empty_index = dedupe_corners(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
    assert empty_uv.shape == (0, 2) and empty_index.shape == (0,)
