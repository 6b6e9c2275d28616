"""The skin material as an artist uses it: its own settings, live controls, edits that survive rebuilds,
custom LUTs, material slots, UDIMs, linked data, implausible sizes, the level of detail's hysteresis,
and the material's definition as recorded graphs (node_groups/skin_material.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

SIZE = 32


@pytest.fixture
def addon(bpy_module):
    import skin_shading

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    skin_shading.register()
    yield skin_shading
    skin_shading.unregister()


@pytest.fixture
def scene(bpy_module, addon):
    from skin_shading.blender import render

    scene = bpy_module.context.scene
    render.configure_eevee(scene, SIZE, SIZE, 1)
    render.plain_world(scene, (0.05, 0.05, 0.05))
    return scene


def _camera(bpy, scene, scale=2.4):
    bpy.ops.object.camera_add(location=(0, 0, 10))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = scale
    scene.camera = camera
    return camera


def _normal_image(bpy, size=32, seed=3):
    rng = np.random.default_rng(seed)
    slopes = rng.normal(0.0, 0.5, (size, size, 2))
    normals = np.dstack([slopes, np.ones((size, size))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    image = bpy.data.images.new("bumps", size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    return image


def _principled(bpy, name="Source", subsurface=0.0, normal=None, albedo=(0.8, 0.6, 0.5, 1.0)):
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = albedo
    bsdf.inputs["Subsurface Weight"].default_value = subsurface
    if normal is not None:
        texture = tree.nodes.new("ShaderNodeTexImage")
        texture.image = normal
        normal_map = tree.nodes.new("ShaderNodeNormalMap")
        tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
        tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    return material


def _sphere(bpy, location=(0, 0, 0), material=None, name="Ball"):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=32, ring_count=16, location=location)
    obj = bpy.context.active_object
    obj.name = name
    bpy.ops.object.shade_smooth()
    if material is not None:
        obj.data.materials.append(material)
    return obj


def _sun(bpy, rotation=(0.0, math.radians(50), 0.0), energy=3.0):
    bpy.ops.object.light_add(type="SUN", rotation=rotation)
    sun = bpy.context.active_object
    sun.data.energy = energy
    return sun


def _render(scene):
    from skin_shading.blender import render

    return render.render_pixels(scene)[..., :3].astype(np.float64)


def _structure(material):
    """Every node and link of the material's tree and the groups inside it, with pointers: a value change
    keeps this, a topology change (which makes EEVEE recompile) does not."""
    seen, out = set(), []

    def visit(tree, path):
        if tree.as_pointer() in seen:
            return
        seen.add(tree.as_pointer())
        out.append((path, tree.as_pointer(), len(tree.nodes), len(tree.links)))
        for node in tree.nodes:
            out.append((path, node.name, node.as_pointer(), node.bl_idname))
            if node.type == "GROUP" and node.node_tree is not None:
                visit(node.node_tree, f"{path}/{node.name}")
            if node.type == "TEX_IMAGE" and node.image is not None:
                out.append((path, node.name, "image", node.image.as_pointer()))
        for link in tree.links:
            out.append((path, link.from_node.name, link.from_socket.identifier, link.to_node.name,
                        link.to_socket.identifier))

    visit(material.node_tree, "")
    return out


def _group(material):
    return material.node_tree.nodes["Skin Material"]


# --- settings on the material -------------------------------------------------------------------------


def test_two_objects_have_their_own_skin(bpy_module, scene, addon):
    """Settings live on each material: changing one object's skin leaves the other's and the scene's."""
    bpy = bpy_module
    _camera(bpy, scene, scale=5.0)
    left = _sphere(bpy, (-1.2, 0, 0), _principled(bpy, "Left"), name="Left")
    right = _sphere(bpy, (1.2, 0, 0), _principled(bpy, "Right"), name="Right")
    _sun(bpy)
    a = addon.apply_skin_material(left, "PRE_INTEGRATED", scene=scene).material
    b = addon.apply_skin_material(right, "PRE_INTEGRATED", scene=scene).material
    assert a != b and _group(a).node_tree != _group(b).node_tree
    a.skin_shading.model = "WRAP"  # the panel's property: rebuilds that material only
    a.skin_shading.specular = "PAPER"
    assert a["skin_shading_model"] == "WRAP" and b["skin_shading_model"] == "PRE_INTEGRATED"
    assert json.loads(a["skin_shading_options"])["specular"] == "PAPER"
    # A sun and a uniform world: the material computes its physical lobes too (no BSDF closure), Blended.
    assert b.surface_render_method == "BLENDED" and "GGX computed in the material" in b["skin_shading_plan"]
    assert a.surface_render_method == "BLENDED"
    assert b.skin_shading.specular == "PHYSICAL" and scene.skin_shading.specular == "PHYSICAL"
    _group(b).inputs["Scatter Scale"].default_value = 3.0
    assert _group(a).inputs["Scatter Scale"].default_value == 1.0
    # Another apply of each keeps each one's own settings.
    assert addon.apply_skin_material(left, None, scene=scene).plan["pre_integrated"] is False
    assert addon.apply_skin_material(right, None, scene=scene).plan["pre_integrated"] is True
    assert _group(b).inputs["Scatter Scale"].default_value == 3.0


def test_scene_settings_are_the_defaults_of_new_skin(bpy_module, scene, addon):
    bpy = bpy_module
    obj = _sphere(bpy, material=_principled(bpy))
    _sun(bpy)
    scene.skin_shading.specular = "PAPER"
    scene.skin_shading.model = "WRAP"
    result = addon.apply_skin_material(obj, None, scene=scene)
    options = result.material.skin_shading
    assert options.specular == "PAPER" and options.model == "WRAP" and not result.plan["pre_integrated"]
    scene.skin_shading.specular = "PHYSICAL"  # the scene's defaults no longer touch the material
    assert addon.apply_skin_material(obj, None, scene=scene).material.skin_shading.specular == "PAPER"


def test_panel_enables_what_the_model_uses(bpy_module, scene, addon):
    """Drawn into a recording layout: Automatic uses the LUT (and curvature), so nothing of it is greyed out."""
    from skin_shading.ui import panel

    bpy = bpy_module
    obj = _sphere(bpy, material=_principled(bpy))
    _sun(bpy)
    material = addon.apply_skin_material(obj, "AUTO", scene=scene).material

    class Layout:
        def __init__(self, log, enabled=True):
            self.log, self.enabled, self.use_property_split = log, enabled, False

        def _child(self):
            child = Layout(self.log, self.enabled)
            self.log.append(("child", child))
            return child

        column = row = box = lambda self, **kw: self._child()

        def prop(self, data, name, *args, **kw):
            self.log.append(("prop", name, self))

        def label(self, **kw):
            self.log.append(("label", kw.get("text", "")))

        def operator(self, *args, **kw):
            return type("Op", (), {})()

        prop_search = prop

    class Context:
        active_object = obj

    Context.scene = scene
    for model in ("AUTO", "PRE_INTEGRATED", "WRAP"):
        material.skin_shading.model = model
        log = []
        panel._draw_skin(Layout(log), Context, material)
        enabled = {entry[1]: entry[2].enabled for entry in log if entry[0] == "prop"}
        assert enabled["lut_size"] == (model != "WRAP"), model
        shown = {entry[1] for entry in log if entry[0] == "prop"}
        assert ("default_value" in shown) and ("lod_pixels" in shown) == (model == "AUTO")


# --- live controls ------------------------------------------------------------------------------------


def _bumpy_scene(bpy, scene, addon, **options):
    _camera(bpy, scene)
    scene.eevee.shadow_ray_count = 4  # fractional shadows in each sample: the penumbra LUT acts
    obj = _sphere(bpy, material=_principled(bpy, normal=_normal_image(bpy)))
    _sun(bpy)
    bpy.context.view_layer.objects.active = obj
    return obj, addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, curvature_per_mm=0.3, **options)


#: A value for each live control that changes the render of ``_live_controls_scene`` from its baseline.  The
#: test holds these keys equal to the panel's own list (``ui.panel.LIVE``), so a new control fails it until
#: it is given a value here (and, where needed, a scene where it matters).
CHANGED = {"Scatter Scale": 3.0, "Curvature": 0.9, "Red Softening": 0.0, "Green Softening": 1.0, "Blue Softening": 1.0,
           "Penumbra Width": 0.5, "Specular Intensity": 4.0, "Specular Roughness": 0.1, "Lobe Split": 1.0,
           "Ambient Color": (0.6, 0.1, 0.6, 1.0), "Ambient Amount": 0.8, "Wrap": 0.0, "Scatter Width": 1.0,
           "Scatter Color": (0.0, 0.4, 0.4, 1.0)}
#: Where a control's default would hide another: at Ambient Amount 0 the Ambient Color does nothing.
BASELINE = {"Ambient Amount": 0.3}
#: Controls a model's EEVEE look does not read, and the engine they must change instead: the wrap look keeps
#: the paper's Blinn-Phong (exponent 40), so its Specular Roughness drives Cycles' BSDF only (docs/blender.md).
CYCLES_ONLY = {"WRAP": {"Specular Roughness"}}
#: Controls that need the occluder's soft shadow edge to matter; the others render without shadows, which
#: saves EEVEE its shadow pass (about half of a frame here).
NEEDS_SHADOW_EDGE = {"Penumbra Width"}
#: A pixel change a control must exceed: EEVEE and Cycles (fixed seed) render the same frame twice
#: identically (a control cut off from the graph changes no pixel at all, seen by cutting them), so 0.01
#: (2.5/255) is a change one sees, not noise.
SEEN = 0.01


def _live_controls_scene(bpy, scene, addon):
    """The bumpy sphere, its sun 8 degrees wide, and a box between them (hidden from the camera) whose
    soft-edged shadow crosses the lit side: the penumbra LUT has fractional shadows to act on."""
    obj, _ = _bumpy_scene(bpy, scene, addon)
    bpy.data.objects["Sun"].data.angle = math.radians(8)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(1.5, 0.35, 1.3))
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    return obj


def _render_with(scene, engine):
    kept = scene.render.engine
    if engine == "CYCLES":
        scene.render.engine = "CYCLES"
        scene.cycles.samples = 4
        scene.cycles.seed = 1
    try:
        return _render(scene)
    finally:
        scene.render.engine = kept


def test_live_controls_change_the_render_not_the_tree(bpy_module, scene, addon):
    """Each model's live controls, as the panel lists them, one render each (set, then put back): the frame
    changes by more than ``SEEN`` somewhere, the tree does not.  Some ambient (for Ambient Color) throughout;
    the occluder's shadow edge for the controls that need it, shadows off for the others."""
    from skin_shading.ui import panel

    bpy = bpy_module
    assert set(CHANGED) == {name for names in panel.LIVE.values() for name in names}
    obj = _live_controls_scene(bpy, scene, addon)
    unchanged, changes = [], {}
    for model, controls in panel.LIVE.items():
        for shadowed in (True, False):
            chosen = [control for control in controls if (control in NEEDS_SHADOW_EDGE) == shadowed]
            if not chosen:
                continue
            scene.eevee.use_shadows = shadowed
            result = addon.apply_skin_material(obj, model, scene=scene)
            assert result.plan["pre_integrated"] == (model == "PRE_INTEGRATED")
            assert result.plan["shadow_scatter"] == shadowed
            if model == "PRE_INTEGRATED":
                assert result.plan["channel_normals"]
            group = _group(result.material)
            for control, value in BASELINE.items():
                group.inputs[control].default_value = value
            before = {}
            structure = _structure(result.material)
            for control in chosen:
                engine = "CYCLES" if control in CYCLES_ONLY.get(model, ()) else "EEVEE"
                if engine not in before:
                    before[engine] = _render_with(scene, engine)
                socket = group.inputs[control]
                kept = tuple(socket.default_value) if socket.type == "RGBA" else socket.default_value
                socket.default_value = CHANGED[control]
                after = _render_with(scene, engine)
                socket.default_value = kept
                assert _structure(result.material) == structure, control  # a value, not a topology, changed
                changes[model, control] = round(float(np.abs(after - before[engine]).max()), 4)
                if changes[model, control] <= SEEN:
                    unchanged.append(f"{control} ({model}, {engine})")
    print("live controls, largest change of a pixel:", changes)
    assert not unchanged, f"live controls that do not change the render: {unchanged}"


def test_scatter_scale_is_exactly_a_curvature_scale(bpy_module, scene, addon):
    """The LUTs are functions of r / sigma and w / sigma: widening the profile by k reads the diffusion LUT
    at k x the curvature and the penumbra LUT at 1/k x the width."""
    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon, specular="PAPER")
    assert result.plan["shadow_scatter"]
    group = _group(result.material)
    for name, value in {"Scatter Scale": 2.5, "Curvature": 0.2, "Penumbra Width": 20.0}.items():
        group.inputs[name].default_value = value
    scaled = _render(scene)
    for name, value in {"Scatter Scale": 1.0, "Curvature": 0.5, "Penumbra Width": 8.0}.items():
        group.inputs[name].default_value = value
    plain = _render(scene)
    assert np.abs(scaled - plain).max() < 1e-4
    group.inputs["Curvature"].default_value = 0.2  # and the scale does matter
    assert np.abs(_render(scene) - plain).max() > 0.01


def test_profile_change_rewrites_the_lut_in_place(bpy_module, scene, addon):
    from skin_shading.core import lut as lut_core
    from skin_shading.core import profile

    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon)
    image = result.lut_image
    structure = _structure(result.material)
    before = _render(scene)
    result.material.skin_shading.profile = "JENSEN_SKIN1"
    assert _structure(result.material) == structure
    pixels = np.empty(256 * 256 * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    expected = lut_core.generate(256, 256, profile=profile.PRESETS["JENSEN_SKIN1"]).data
    assert np.abs(pixels.reshape(256, 256, 4)[..., :3] - expected).max() < 1e-6
    radius = result.material_group.nodes["Profile Radius"]
    mean = profile.PRESETS["JENSEN_SKIN1"].mean_distance_mm() / 1000.0  # 1 unit = 1000 mm
    assert [radius.inputs[c].default_value for c in "XYZ"] == pytest.approx(list(mean), rel=1e-5)
    assert np.abs(_render(scene) - before).max() > 0.005  # a wider profile: another look
    # A custom radius (a Christensen-Burley profile fitted by Gaussians) does the same.
    result.material.skin_shading.profile = "CUSTOM"
    result.material.skin_shading.custom_radius_mm = (20.0, 4.0, 2.0)
    expected = lut_core.generate(256, 256, profile=profile.burley_profile((20.0, 4.0, 2.0))).data
    image.pixels.foreach_get(pixels)
    assert np.abs(pixels.reshape(256, 256, 4)[..., :3] - expected).max() < 1e-6
    assert _structure(result.material) == structure


# --- edits survive ------------------------------------------------------------------------------------


def _user_edits(bpy, material):
    """Set controls, put a node of the user's between the albedo texture and the group, add a frame."""
    tree = material.node_tree
    group = tree.nodes["Skin Material"]
    group.inputs["Scatter Scale"].default_value = 1.7
    group.inputs["Specular Roughness"].default_value = 0.62
    group.inputs["Penumbra Width"].default_value = 7.5
    group.inputs["Wrap"].default_value = 0.35
    tint = tree.nodes.new("ShaderNodeHueSaturation")
    tint.name = "My Tint"
    tint.inputs["Saturation"].default_value = 0.5
    tint.inputs["Color"].default_value = (0.9, 0.7, 0.6, 1.0)
    tree.links.new(tint.outputs["Color"], group.inputs["Albedo"])
    note = tree.nodes.new("NodeFrame")
    note.name = "My Note"
    return {"Scatter Scale": 1.7, "Specular Roughness": 0.62, "Penumbra Width": 7.5, "Wrap": 0.35}


def _check_edits(material, values):
    tree = material.node_tree
    group = tree.nodes["Skin Material"]
    for name, value in values.items():
        assert group.inputs[name].default_value == pytest.approx(value), name
    assert "My Tint" in tree.nodes and "My Note" in tree.nodes
    assert tree.nodes["My Tint"].inputs["Saturation"].default_value == pytest.approx(0.5)
    assert group.inputs["Albedo"].links[0].from_node.name == "My Tint"
    # Cycles renders what the group renders: its base colour is the group's Albedo (the user's node), clamped.
    link = tree.nodes["Skin Cycles"].inputs["Base Color"].links[0]
    assert (link.from_node.name, link.from_socket.name) == ("Skin Material", "Cycles Base Color")


def test_edits_survive_apply_bake_sync_light_and_level_of_detail(bpy_module, scene, addon):
    from skin_shading.blender import bake, sync

    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon)
    camera = scene.camera
    material = result.material
    values = _user_edits(bpy, material)
    addon.apply_skin_material(obj, None, scene=scene)  # Apply again
    _check_edits(material, values)
    bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=20.0), scene)  # Bake, then rewire the maps
    again = addon.apply_skin_material(obj, None, scene=scene)
    assert again.material == material and again.plan["channel_normals"]
    assert material.node_tree.nodes["Skin Material"].inputs["Red Normal"].is_linked
    _check_edits(material, values)
    bpy.ops.object.light_add(type="POINT", location=(1, 1, 3))  # a light added: Sync
    assert sync.sync_scene(scene) == [material.name]
    _check_edits(material, values)
    bpy.data.objects["Point"].hide_render = True  # a light hidden
    assert sync.sync_scene(scene) == [material.name]
    _check_edits(material, values)
    material.skin_shading.lod_pixels = 10.0  # the level of detail, following the camera
    material.skin_shading.model = "AUTO"
    assert material["skin_shading_model"] == "PRE_INTEGRATED"  # 27 px on screen
    _check_edits(material, values)
    camera.data.ortho_scale = 400.0
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == [material.name] and material["skin_shading_model"] == "WRAP"
    _check_edits(material, values)


def test_bake_keeps_the_material_settings(bpy_module, scene, addon):
    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon)
    settings = result.material.skin_shading
    settings.force_shadow_scatter = "OFF"
    settings.lut_model = "sphere"
    settings.specular = "PAPER"
    settings.force_dithered = "ON"
    scene.skin_shading.bake_size = 32
    obj["skin_mm_per_unit"] = 20.0
    assert bpy.ops.skin_shading.bake() == {"FINISHED"}
    material = obj.active_material
    assert material == result.material
    options = json.loads(material["skin_shading_options"])
    assert options["lut_model"] == "sphere" and options["specular"] == "PAPER"
    assert options["overrides"] == {"shadow_scatter": False, "dithered": True}
    plan = json.loads(material["skin_shading_plan"])
    assert any(line.startswith("off shadow scatter (forced)") for line in plan)
    assert material.surface_render_method == "DITHERED"
    assert material.node_tree.nodes["Skin Material"].inputs["Red Normal"].is_linked  # the new maps


# --- LUT files ----------------------------------------------------------------------------------------


def test_a_custom_lut_files_pixels_are_what_the_material_samples(bpy_module, scene, addon, tmp_path):
    """Applied after the default LUT of the same size, a LUT file scaled by 0.5 is what the image holds and
    what renders (the previous release returned the first LUT of that size)."""
    from skin_shading.core import imagefile
    from skin_shading.core.lut import generate

    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon, specular="PAPER")
    _group(result.material).inputs["Specular Intensity"].default_value = 0.0
    full = _render(scene)
    table = generate(256, 256).data * 0.5
    imagefile.write_image(tmp_path / "half.exr", table)
    custom = addon.apply_skin_material(obj, None, scene=scene, lut_path=tmp_path / "half.exr")
    pixels = np.empty(256 * 256 * 4, dtype=np.float32)
    custom.lut_image.pixels.foreach_get(pixels)
    assert np.abs(pixels.reshape(256, 256, 4)[..., :3] - table).max() < 1e-6
    half = _render(scene)
    lit = full.sum(axis=-1) > 0.3
    # Only the scattering term (LUT - Lambert) halves; the frame is clearly darker where lit.
    assert np.mean(half[lit]) < 0.9 * np.mean(full[lit])


# --- the material as recorded graphs ------------------------------------------------------------------


@pytest.mark.parametrize("specular", ["PAPER", "PHYSICAL"])
def test_material_graphs_read_back_as_their_source(bpy_module, scene, addon, specular):
    """Build -> read back reproduces the recorded graphs: the material's group (nodes, links, the lights'
    drivers) and, on a fresh material, its top-level tree."""
    from skin_shading.blender import nodes
    from skin_shading.core.nodegraph import Graph

    bpy = bpy_module
    obj, result = _bumpy_scene(bpy, scene, addon, specular=specular)
    bpy.ops.object.light_add(type="SPOT", location=(2, 0, 3))
    result = addon.apply_skin_material(obj, None, scene=scene)
    (inner_graph, inner_bound), (tree_graph, tree_bound) = result.recorded
    assert Graph.rounded(nodes.dump(result.material_group, inner_graph, inner_bound)) == Graph.rounded(
        inner_graph.to_data())
    # (the uniform world's colour drives the physical specular's reflection of it)
    world = {"World Colour"} if specular == "PHYSICAL" and result.plan["world_light"] else set()
    assert world or specular == "PAPER"
    assert {d["node"] for d in inner_graph.drivers} == {f"{kind} {name}" for name in ("Sun", "Spot")
                                                        for kind in ("Light", "Diffuse Factor", "Specular Factor")} | world
    top = nodes.dump(result.material.node_tree, tree_graph, tree_bound)
    recorded = tree_graph.to_data()
    assert Graph.rounded(top["nodes"]) == Graph.rounded(recorded["nodes"])
    # Besides the recorded links, only the mirrored ones: Cycles' BSDF reads what feeds the group.
    extra = [link for link in top["links"] if link not in recorded["links"]]
    assert all(link in top["links"] for link in recorded["links"])
    assert extra == [["Skin Normal Map", "Normal", "Skin Cycles", "Normal"]]


# --- slots, UDIMs, linked data, sizes -----------------------------------------------------------------


def test_apply_converts_every_skin_slot_and_leaves_the_eyes(bpy_module, scene, addon):
    bpy = bpy_module
    obj = _sphere(bpy)
    head = _principled(bpy, "Head", subsurface=1.0)
    eyes = _principled(bpy, "Eyes", albedo=(0.9, 0.9, 0.9, 1.0))
    ears = _principled(bpy, "Ears", subsurface=0.5, albedo=(0.7, 0.4, 0.3, 1.0))
    for material in (head, eyes, ears):
        obj.data.materials.append(material)
    obj.active_material_index = 1  # the eyes are active: still only the skin slots change
    _sun(bpy)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    names = [slot.material.name for slot in obj.material_slots]
    assert names[1] == "Eyes" and all(obj.material_slots[i].material.get("skin_shading_model") for i in (0, 2))
    assert len(result.materials) == 2
    assert list(_group(obj.material_slots[2].material).inputs["Albedo"].default_value)[:3] == pytest.approx(
        [0.7, 0.4, 0.3])
    only = addon.apply_skin_material(obj, "WRAP", scene=scene, slots=[2])
    assert [m.name for m in only.materials] == [obj.material_slots[2].material.name]
    assert obj.material_slots[0].material["skin_shading_model"] == "PRE_INTEGRATED"


def test_udim_textures_are_kept(bpy_module, scene, addon, tmp_path):
    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    path = tmp_path / "albedo.<UDIM>.png"
    for tile, value in ((1001, 0.8), (1002, 0.2)):
        image = bpy.data.images.new(f"t{tile}", 4, 4)
        image.pixels.foreach_set(np.full(4 * 4 * 4, value, dtype=np.float32))
        image.filepath_raw = str(tmp_path / f"albedo.{tile}.png")
        image.file_format = "PNG"
        image.save()
    tiled = bpy.data.images.load(str(tmp_path / "albedo.1001.png"))
    tiled.source = "TILED"
    tiled.filepath = str(path)
    if len(tiled.tiles) < 2:
        tiled.tiles.new(tile_number=1002)
    material = _principled(bpy)
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = tiled
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    material.node_tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    obj.data.materials.append(material)
    _sun(bpy)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    albedo = _group(result.material).inputs["Albedo"].links[0].from_node
    assert albedo.image == tiled and albedo.image.source == "TILED"
    pixels = _render(scene)
    assert np.all(np.isfinite(pixels)) and pixels.max() > 0.05
    from skin_shading.blender import bake

    normal_material = _principled(bpy, "udim normal")
    node = normal_material.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = tiled
    nmap = normal_material.node_tree.nodes.new("ShaderNodeNormalMap")
    normal_material.node_tree.links.new(node.outputs["Color"], nmap.inputs["Color"])
    bsdf = next(n for n in normal_material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    normal_material.node_tree.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    obj.material_slots[0].material = normal_material
    # A UDIM normal map softens tile by tile (tests/test_udim.py): the softened maps are tiled too.
    result = bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=20.0, maps=("normals",)), scene)
    assert len(result.normal_images) == 3
    assert all(bpy.data.images[name].source == "TILED" for name in result.normal_images)


def test_linked_materials_are_refused(bpy_module, scene, addon, tmp_path):
    bpy = bpy_module
    library = tmp_path / "library.blend"
    shared = _principled(bpy, "Shared Skin", subsurface=1.0)
    shared.use_fake_user = True
    bpy.data.libraries.write(str(library), {shared})
    bpy.data.materials.remove(shared)
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.materials = ["Shared Skin"]
    linked = bpy.data.materials["Shared Skin"]
    assert linked.library is not None
    obj = _sphere(bpy, material=linked)
    _sun(bpy)
    before = sorted(m.name for m in bpy.data.materials), sorted(g.name for g in bpy.data.node_groups)
    with pytest.raises(addon.SkinShadingError, match="linked from .*Make Local"):
        addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    assert (sorted(m.name for m in bpy.data.materials), sorted(g.name for g in bpy.data.node_groups)) == before
    assert obj.active_material == linked


def test_implausible_size_warns_with_the_size_and_the_fix(bpy_module, scene, addon):
    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(radius=4.3)  # 8.6 units: the shared head's width
    obj = bpy.context.active_object
    _sun(bpy)
    notes = addon.apply_skin_material(obj, "WRAP", scene=scene).notes
    warning = next(note for note in notes if "implausible" in note)
    assert "8.6 m" in warning and "mm per unit" in warning and "22.7" in warning
    obj["skin_mm_per_unit"] = 45.6
    assert not any("implausible" in note for note in addon.apply_skin_material(obj, None, scene=scene).notes)
    from skin_shading.blender import bake

    obj["skin_mm_per_unit"] = 1000.0
    result = bake.bake(obj, bake.BakeSettings(size=32, maps=("curvature",)), scene)
    assert any("implausible" in note and "8.6 m" in note for note in result.notes)


# --- level of detail ----------------------------------------------------------------------------------


def test_level_of_detail_switches_with_hysteresis():
    from skin_shading.core.effects import LOD_HYSTERESIS, SceneDescription, plan_effects

    assert LOD_HYSTERESIS == 0.2

    def look(px, current, hold=False):
        return plan_effects(SceneDescription(projected_pixels=px, lod_pixels=100.0, current_pre_integrated=current,
                                             hold_lod=hold))["pre_integrated"]

    assert look(90, None) is False and look(110, None) is True  # a new material: the size itself
    assert look(85, True) is True and look(79, True) is False  # pre-integrated now: wrap below 80 px
    assert look(115, False) is False and look(121, False) is True  # wrap now: back above 120 px
    assert look(10, True, hold=True) is True and look(1000, False, hold=True) is False  # held


def test_camera_moves_inside_the_band_rebuild_nothing(bpy_module, scene, addon):
    from skin_shading.blender import sync

    bpy = bpy_module
    camera = _camera(bpy, scene, scale=2.0)
    scene.render.resolution_x = scene.render.resolution_y = 100
    obj = _sphere(bpy, material=_principled(bpy))
    _sun(bpy)
    result = addon.apply_skin_material(obj, "AUTO", scene=scene, lod_pixels=50.0)
    assert result.plan["pre_integrated"]  # 100 px on screen
    structure = _structure(result.material)
    # The diameter on screen is the bounding box's: 2 sqrt(3) units / ortho scale x 100 px.
    for scale in (7.7, 6.19, 8.25):  # 45, 56, 42 px: inside 40-60 px
        camera.data.ortho_scale = scale
        bpy.context.view_layer.update()
        assert sync.sync_scene(scene) == []
    assert _structure(result.material) == structure
    camera.data.ortho_scale = 9.62  # 36 px
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == [result.material.name] and result.material["skin_shading_model"] == "WRAP"
    camera.data.ortho_scale = 6.19  # 56 px: inside the band, wrap stays
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == []


def test_long_material_names_keep_their_own_groups(bpy_module, scene, addon):
    """Blender 4.2 cuts names at 63 bytes: a material's groups and LUTs are named to fit, with a digest of
    the whole name, so applying again finds them (no duplicates) and two long names never share them."""
    bpy = bpy_module
    _sun(bpy)
    long = "Character_Head_Skin_Material_From_The_Scan_Version_"
    first = _sphere(bpy, name=long + "A")
    second = _sphere(bpy, (3, 0, 0), name=long + "B")
    a = addon.apply_skin_material(first, "PRE_INTEGRATED", scene=scene)
    before = sorted(g.name for g in bpy.data.node_groups), sorted(i.name for i in bpy.data.images)
    assert addon.apply_skin_material(first, None, scene=scene).material_group == a.material_group
    assert (sorted(g.name for g in bpy.data.node_groups), sorted(i.name for i in bpy.data.images)) == before
    b = addon.apply_skin_material(second, "PRE_INTEGRATED", scene=scene)
    assert b.material_group != a.material_group and b.lut_image != a.lut_image and b.group != a.group
    assert all(len(g.name.encode()) <= 63 for g in bpy.data.node_groups)


def test_level_of_detail_holds_during_an_animation_render(bpy_module, scene, addon):
    """While a render runs (an animation's frames), the look holds: no rebuild, no recompile mid-shot;
    the material's Switch During Animation lets it switch."""
    from skin_shading.blender import material as material_module
    from skin_shading.blender import sync

    bpy = bpy_module
    camera = _camera(bpy, scene, scale=2.0)
    scene.render.resolution_x = scene.render.resolution_y = 100
    obj = _sphere(bpy, material=_principled(bpy))
    _sun(bpy)
    result = addon.apply_skin_material(obj, "AUTO", scene=scene, lod_pixels=50.0)
    assert result.plan["pre_integrated"]
    camera.data.ortho_scale = 40.0  # 9 px on screen: far below the level of detail
    bpy.context.view_layer.update()
    sync.on_render_init(scene)  # what Blender calls when a render starts
    try:
        assert material_module.animation_running()
        assert sync.sync_scene(scene) == [] and result.material["skin_shading_model"] == "PRE_INTEGRATED"
        result.material.skin_shading.lod_during_animation = True
        assert sync.sync_scene(scene) == [result.material.name]
        assert result.material["skin_shading_model"] == "WRAP"
    finally:
        sync.on_render_end(scene)
    assert not material_module.animation_running()


@pytest.mark.parametrize("varying_alpha", [False, True])
def test_a_specular_maps_alpha_is_read_only_when_it_means_something(bpy_module, scene, addon, varying_alpha):
    """An opaque specular map (alpha 1 everywhere) would give the paper's exponent 40 x 128 = 5120 and no
    highlight: its value then sets the intensity; an alpha of its own sets the shininess."""
    bpy = bpy_module
    obj = _sphere(bpy)
    _sun(bpy)
    image = bpy.data.images.new("spec", 8, 8, alpha=True, float_buffer=True)
    rgba = np.full((8, 8, 4), 0.7, dtype=np.float32)
    rgba[..., 3] = np.linspace(0.0, 0.02, 64).reshape(8, 8) if varying_alpha else 1.0
    image.pixels.foreach_set(rgba.ravel())
    material = _principled(bpy)
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    material.node_tree.links.new(texture.outputs["Color"], bsdf.inputs["Specular IOR Level"])
    obj.data.materials.append(material)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER")
    group = _group(result.material)
    used, unused = ("Shininess Map", "Specular Map") if varying_alpha else ("Specular Map", "Shininess Map")
    assert group.inputs[used].is_linked and not group.inputs[unused].is_linked
    reason = result.plan.effects["specular_map"].reason
    assert ("alpha sets the shininess" in reason) == varying_alpha and result.plan["specular_map"]
