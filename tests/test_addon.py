"""The add-on in headless Blender: registration, Apply Skin Material, bad input, idempotency."""

from __future__ import annotations

import math

import pytest

from skin_shading.core.nodegraph import Graph

PARAMS = {"lut_width": 256, "lut_height": 256, "min_radius_mm": 1.0}


@pytest.fixture
def addon(bpy_module):
    import skin_shading

    skin_shading.register()
    yield skin_shading
    skin_shading.unregister()


@pytest.fixture
def scene(bpy_module, addon):
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _datablocks(bpy):
    """Names of the data-blocks a failed apply must not touch."""
    return {kind: sorted(item.name for item in getattr(bpy.data, kind))
            for kind in ("materials", "node_groups", "images", "objects", "meshes", "lights")}


def _sphere_and_sun(bpy, name="Skin Test"):
    bpy.ops.mesh.primitive_uv_sphere_add()
    obj = bpy.context.active_object
    obj.name = name
    bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.2, 0.0))
    bpy.context.view_layer.objects.active = obj
    return obj


def _inner(material):
    """The material's own group (node_groups/skin_material.py), where the per-light nodes live."""
    return material.node_tree.nodes["Skin Material"].node_tree


@pytest.mark.smoke
def test_register_unregister_twice(bpy_module):
    import skin_shading

    bpy = bpy_module
    for _ in range(2):
        skin_shading.register()
        assert "apply_material" in dir(bpy.ops.skin_shading)
        assert hasattr(bpy.types.Scene, "skin_shading")
        skin_shading.unregister()
        assert not hasattr(bpy.types.Scene, "skin_shading")


def test_import_does_no_work(bpy_module):
    import importlib
    import sys

    bpy = bpy_module
    for name in [m for m in sys.modules if m == "skin_shading" or m.startswith("skin_shading.")]:
        del sys.modules[name]
    before = _datablocks(bpy)
    module = importlib.import_module("skin_shading")
    assert not hasattr(bpy.types.Scene, "skin_shading")
    assert _datablocks(bpy) == before
    assert callable(module.register) and callable(module.apply_skin_material)


def test_operator_declares_undo(addon, bpy_module):
    # Headless Blender has no undo stack (ed.undo's poll fails without a window), so check the flags.
    op = bpy_module.types.SKIN_SHADING_OT_apply_material
    assert {"REGISTER", "UNDO"} <= set(op.bl_options)


@pytest.mark.smoke
@pytest.mark.parametrize("model, group_name", [("PRE_INTEGRATED", "Skin Pre-Integrated"),
                                                ("WRAP", "Skin Wrap Lighting")])
def test_apply_operator(scene, bpy_module, model, group_name):
    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    assert bpy.ops.skin_shading.apply_material(model=model) == {"FINISHED"}
    material = obj.active_material
    assert material["skin_shading_model"] == model
    sun = next(ob for ob in bpy.data.objects if ob.type == "LIGHT")
    group = _inner(material).nodes[f"Shading {sun.name}"]
    assert group.node_tree.name.startswith(group_name)
    if model == "PRE_INTEGRATED":
        image = next(n.image for n in group.node_tree.nodes if n.type == "TEX_IMAGE")
        assert image.is_float and image.colorspace_settings.is_data
        assert {n.extension for n in group.node_tree.nodes if n.type == "TEX_IMAGE"} == {"EXTEND"}


def test_apply_twice_duplicates_nothing(scene, bpy_module, addon):
    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    addon.apply_skin_material(obj, "PRE_INTEGRATED")
    first = _datablocks(bpy)
    addon.apply_skin_material(obj, "PRE_INTEGRATED")
    assert _datablocks(bpy) == first
    addon.apply_skin_material(obj, "WRAP")
    addon.apply_skin_material(obj, "WRAP")
    after = _datablocks(bpy)
    assert after["materials"] == first["materials"] and after["images"] == first["images"]
    assert after["node_groups"] == sorted(first["node_groups"] + ["Skin Wrap Lighting"])


def test_existing_textures_are_wired(scene, bpy_module, addon):
    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    albedo = bpy.data.images.new("albedo", 4, 4)
    normal = bpy.data.images.new("normal", 4, 4)
    original = bpy.data.materials.new("Original")
    if bpy.app.version < (5, 0, 0):
        original.use_nodes = True
    tree = original.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = albedo
    tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    ntex = tree.nodes.new("ShaderNodeTexImage")
    ntex.image = normal
    nmap = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(ntex.outputs["Color"], nmap.inputs["Color"])
    tree.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    obj.data.materials.append(original)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED")
    nodes = result.material.node_tree.nodes
    assert nodes["Skin Albedo"].image == albedo
    assert nodes["Skin Normal Texture"].image == normal
    # A generated normal map read as colour is not switched to Non-Color (that reloads it, wiping its
    # pixels): the user is told instead.
    assert not normal.colorspace_settings.is_data and any("Non-Color" in note for note in result.notes)
    group = nodes["Skin Material"]
    assert group.inputs["Normal"].links[0].from_node.name == "Skin Normal Map"
    assert group.inputs["Albedo"].links[0].from_node.name == "Skin Albedo"
    # Cycles renders the same textures: its Principled BSDF reads the group's Albedo (the texture) clamped
    # to 0.9 (the group's Cycles Base Color), and the normal map that feeds the group.
    cycles = nodes["Skin Cycles"]
    base = cycles.inputs["Base Color"].links[0]
    assert (base.from_node.name, base.from_socket.name) == ("Skin Material", "Cycles Base Color")
    assert cycles.inputs["Normal"].links[0].from_node.name == "Skin Normal Map"
    assert result.material["skin_shading_original"] == "Original"
    assert "Original" in bpy.data.materials  # kept, so the user can go back


def test_light_inputs_follow_the_sun(scene, bpy_module, addon):
    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    sun = next(ob for ob in bpy.data.objects if ob.type == "LIGHT")
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED")
    light_node = _inner(result.material).nodes[f"Light {sun.name}"]
    assert light_node.node_tree.name == "Skin Light (Sun)"
    for rotation in ((0.0, 0.0, 0.0), (1.0, 0.3, -0.7)):
        sun.rotation_euler = rotation
        bpy.context.view_layer.update()
        axis = sun.matrix_world.col[2]
        assert list(light_node.inputs["Light Axis"].default_value) == pytest.approx(list(axis[:3]), abs=1e-5)
    sun.data.energy = 3.0
    sun.data.color = (1.0, 0.5, 0.25)
    bpy.context.view_layer.update()
    color = light_node.inputs["Light Color"].default_value
    # Sun strength S reflects S / pi from a white Lambertian surface (Blender's convention).
    assert list(color[:3]) == pytest.approx([3.0 / math.pi, 1.5 / math.pi, 0.75 / math.pi], abs=1e-5)
    sun.hide_render = True
    bpy.context.view_layer.update()
    assert list(light_node.inputs["Light Color"].default_value[:3]) == pytest.approx([0, 0, 0], abs=1e-7)


def test_no_light_gives_a_note(scene, bpy_module, addon):
    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add()
    result = addon.apply_skin_material(bpy.context.active_object, "WRAP")
    assert result.light is None and "No light" in result.notes[0]
    assert not any(n.name.startswith("Light ") for n in _inner(result.material).nodes)


@pytest.mark.parametrize("case", ["no object", "camera", "no faces", "no uvs", "bad model", "negative curvature"])
def test_bad_input_changes_nothing(scene, bpy_module, addon, case):
    bpy = bpy_module
    obj = None
    kwargs = {}
    model = "PRE_INTEGRATED"
    if case == "camera":
        bpy.ops.object.camera_add()
        obj = bpy.context.active_object
    elif case == "no faces":
        mesh = bpy.data.meshes.new("empty")
        mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
        obj = bpy.data.objects.new("Edges", mesh)
        scene.collection.objects.link(obj)
    elif case in ("no uvs", "bad model", "negative curvature"):
        bpy.ops.mesh.primitive_uv_sphere_add()
        obj = bpy.context.active_object
        if case == "no uvs":
            obj.data.uv_layers.remove(obj.data.uv_layers[0])
        elif case == "bad model":
            model = "CYCLES_SSS"
        else:
            kwargs["curvature_per_mm"] = -1.0
    before = _datablocks(bpy)
    with pytest.raises(addon.SkinShadingError) as info:
        addon.apply_skin_material(obj, model, **kwargs)
    assert _datablocks(bpy) == before
    message = str(info.value)
    expected = {"no object": "No active object", "camera": "not a mesh", "no faces": "no faces",
                "no uvs": "UV > Unwrap", "bad model": "unknown skin model", "negative curvature": "curvature"}[case]
    assert expected in message


def test_operator_reports_errors(scene, bpy_module):
    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add()
    obj = bpy.context.active_object
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    # An operator's ERROR report becomes a RuntimeError when it is called from a script.
    with pytest.raises(RuntimeError, match="no UV map"):
        bpy.ops.skin_shading.apply_material(model="WRAP")
    assert obj.active_material is None and len(bpy.data.materials) == 0
    bpy.ops.object.camera_add()
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.skin_shading.apply_material()


@pytest.mark.parametrize("content", [None, b"", b"not an image at all", b"\x89PNG\r\n\x1a\n broken"])
def test_missing_or_malformed_lut_file(scene, bpy_module, addon, tmp_path, content):
    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    path = tmp_path / "lut.exr"
    if content is not None:
        path.write_bytes(content)
    before = _datablocks(bpy)
    with pytest.raises(addon.SkinShadingError, match="LUT"):
        addon.apply_skin_material(obj, "PRE_INTEGRATED", lut_path=path)
    assert _datablocks(bpy) == before


def test_lut_file_is_used(scene, bpy_module, addon, tmp_path):
    from skin_shading.core import imagefile
    from skin_shading.core.lut import generate

    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    lut = generate(32, 16)
    imagefile.write_image(tmp_path / "small.exr", lut.data)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", lut_path=tmp_path / "small.exr")
    assert tuple(result.lut_image.size) == (32, 16)


@pytest.mark.parametrize("model, baked", [("WRAP", False), ("PRE_INTEGRATED", False), ("PRE_INTEGRATED", True)])
def test_built_group_reads_back_as_its_source(scene, bpy_module, model, baked):
    """Build -> dump reproduces the definition in node_groups/ (nodes, properties, constants, links, interface)."""
    from skin_shading.blender import images, nodes
    from skin_shading.core.lut import generate

    bound = {"lut": images.image_from_lut(generate(256, 256))} if model == "PRE_INTEGRATED" else {}
    graph = nodes.record(model, {**PARAMS, "baked_normals": baked})
    tree = nodes.ensure_group(graph, bound)
    assert tree.name == ("Skin Pre-Integrated (Baked Normals)" if baked else graph.name)
    assert Graph.rounded(nodes.dump(tree, graph, bound)) == Graph.rounded(graph.to_data())


def test_stale_group_is_rebuilt_in_place(scene, bpy_module, addon):
    from skin_shading.blender import nodes

    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    result = addon.apply_skin_material(obj, "WRAP")
    tree = result.group
    tree[nodes.STAMP_KEY] = "0:old"
    for node in list(tree.nodes)[:5]:
        tree.nodes.remove(node)
    other = bpy.data.node_groups.new("Unrelated", "ShaderNodeTree")
    again = addon.apply_skin_material(obj, "WRAP")
    assert again.group == tree and again.group.name == "Skin Wrap Lighting"
    graph = nodes.record("WRAP", {})
    assert tree[nodes.STAMP_KEY].startswith(graph.stamp())
    assert Graph.rounded(nodes.dump(tree, graph)) == Graph.rounded(graph.to_data())
    names = sorted(g.name for g in bpy.data.node_groups)
    assert names.count("Skin Wrap Lighting") == 1 and not any(n.endswith(".001") for n in names)
    assert other.name == "Unrelated" and "Unrelated" in names


def test_moving_the_sun_moves_the_shading(scene, bpy_module, addon):
    """Rendered, not only driven: the frame changes with the sun's rotation and is lit on the sun's side."""
    from skin_shading.blender import render

    bpy = bpy_module
    obj = _sphere_and_sun(bpy)
    sun = next(ob for ob in bpy.data.objects if ob.type == "LIGHT")
    bpy.ops.object.camera_add(location=(0, -6, 0), rotation=(1.5707963, 0, 0))
    scene.camera = bpy.context.active_object
    render.configure_eevee(scene, 32, 32)
    render.plain_world(scene, (0, 0, 0))
    addon.apply_skin_material(obj, "PRE_INTEGRATED")
    halves = []
    for rotation in ((0.0, -1.2, 0.0), (0.0, 1.2, 0.0)):  # sun towards -X, then towards +X
        sun.rotation_euler = rotation
        pixels = render.render_pixels(scene)[..., :3].sum(axis=2)
        halves.append((pixels[:, :16].sum(), pixels[:, 16:].sum()))
    (left_a, right_a), (left_b, right_b) = halves
    assert left_a > 2 * right_a and right_b > 2 * left_b
