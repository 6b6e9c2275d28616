"""Which lights the skin scatters: the K strongest at the object (issue 14 part 4b).

The rest reach the skin through EEVEE's own lighting and still enter the visibility estimate.  The pure
tests check the irradiance estimate, the choice, the hysteresis, forcing and the plan's lines; the bpy
tests check the node count with 16 lights, the sync (rebuilt only when the chosen set changes), the
panel's properties, and a render with K = 1 of 2 lights against the numpy twin.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from skin_shading.core.effects import (
    DEFAULT_MAX_SCATTERED,
    SCATTER_HYSTERESIS,
    LightDescription,
    SceneDescription,
    irradiance_estimate,
    plan_effects,
    select_lights,
)

SIZE = 32


def _lights(**irradiance):
    return tuple(LightDescription(name, "POINT", True, irradiance=value) for name, value in irradiance.items())


def _scattered(scene):
    return {choice.name for choice in select_lights(scene) if choice.scattered}


# --- the estimate and the choice (no bpy) -------------------------------------------------------------


def test_irradiance_estimate_of_each_light_type():
    """Sun: its strength; point: P / (4 pi d^2); a spot inside its cone as a point, turned away 0; an area
    light facing the object P cos / (pi d^2); x the colour's luminance and the diffuse factor; d at least the
    bounding sphere's radius."""
    centre, radius = (0.0, 0.0, 0.0), 1.0
    assert irradiance_estimate("SUN", 3.0) == pytest.approx(3.0)
    near = irradiance_estimate("POINT", 1000.0, light_position=(0.0, 0.0, 2.0), centre=centre, radius=radius)
    far = irradiance_estimate("POINT", 1000.0, light_position=(0.0, 20.0, 0.0), centre=centre, radius=radius)
    assert near == pytest.approx(1000.0 / (4 * math.pi * 4.0))
    assert far == pytest.approx(near / 100.0)
    aimed = irradiance_estimate("SPOT", 1000.0, light_position=(0.0, 0.0, 2.0), light_axis=(0.0, 0.0, 1.0),
                                spot_size=math.radians(40), centre=centre, radius=radius)
    away = irradiance_estimate("SPOT", 1000.0, light_position=(0.0, 0.0, 2.0), light_axis=(0.0, 0.0, -1.0),
                               spot_size=math.radians(40), centre=centre, radius=radius)
    assert aimed == pytest.approx(near) and away == 0.0
    # Aimed beside the centre but still at the sphere's edge (30 deg off; the sphere spans 30 deg from 2 m).
    edge = irradiance_estimate("SPOT", 1000.0, light_position=(0.0, 0.0, 2.0),
                               light_axis=(math.sin(math.radians(45)), 0.0, math.cos(math.radians(45))),
                               spot_size=math.radians(40), spot_blend=0.0, centre=centre, radius=radius)
    assert edge > 0.0
    area = irradiance_estimate("AREA", 1000.0, light_position=(0.0, 0.0, 2.0), light_axis=(0.0, 0.0, 1.0),
                               centre=centre, radius=radius)
    assert area == pytest.approx(1000.0 / (math.pi * 4.0))
    assert irradiance_estimate("AREA", 1000.0, light_position=(0.0, 0.0, 2.0), light_axis=(0.0, 0.0, -1.0),
                               centre=centre, radius=radius) == 0.0
    red = irradiance_estimate("SUN", 3.0, (1.0, 0.0, 0.0), 0.5)
    assert red == pytest.approx(3.0 * 0.2126 * 0.5)
    inside = irradiance_estimate("POINT", 1000.0, light_position=(0.0, 0.0, 0.1), centre=centre, radius=radius)
    assert inside == pytest.approx(1000.0 / (4 * math.pi))  # d taken as the radius, not 0.1


def test_the_k_strongest_scatter():
    """A sun, a near point, a far point and a spot turned away, K = 2: the near point and the sun scatter,
    the far point and the spot reach the skin through EEVEE's lighting only."""
    centre, radius = (0.0, 0.0, 0.0), 1.0
    lights = (
        LightDescription("Sun", "SUN", True, irradiance=irradiance_estimate("SUN", 3.0)),
        LightDescription("Near", "POINT", True, irradiance=irradiance_estimate(
            "POINT", 1000.0, light_position=(0.0, 0.0, 2.0), centre=centre, radius=radius)),
        LightDescription("Far", "POINT", True, irradiance=irradiance_estimate(
            "POINT", 1000.0, light_position=(0.0, 20.0, 0.0), centre=centre, radius=radius)),
        LightDescription("Away", "SPOT", True, irradiance=irradiance_estimate(
            "SPOT", 1e5, light_position=(0.0, 0.0, 2.0), light_axis=(0.0, 0.0, -1.0), centre=centre, radius=radius)),
    )
    assert _scattered(SceneDescription(lights=lights, max_scattered=2)) == {"Near", "Sun"}
    # K = 4 (the default): the spot that lights nothing of the object still stays out.
    assert DEFAULT_MAX_SCATTERED == 4
    assert _scattered(SceneDescription(lights=lights)) == {"Near", "Sun", "Far"}
    assert _scattered(SceneDescription(lights=lights, max_scattered=0)) == set()
    order = [choice.name for choice in select_lights(SceneDescription(lights=lights))]
    assert order == ["Near", "Sun", "Far", "Away"]


def test_hysteresis_keeps_the_scattered_light_until_another_is_20_percent_stronger():
    lights = dict(Key=10.0, Fill=5.0, Rim=1.0)
    now = ("Key", "Fill")  # K = 2: Fill scatters now
    for rim, swaps in ((5.0 * (1 + SCATTER_HYSTERESIS) * 0.99, False), (5.0 * (1 + SCATTER_HYSTERESIS) * 1.01, True)):
        scene = SceneDescription(lights=_lights(**{**lights, "Rim": rim}), max_scattered=2, current_scattered=now)
        assert _scattered(scene) == ({"Key", "Rim"} if swaps else {"Key", "Fill"}), rim
    # Stronger but within the margin: the plan says why each is where it is.
    scene = SceneDescription(lights=_lights(Key=10.0, Fill=5.0, Rim=5.5), max_scattered=2, current_scattered=now)
    reasons = {choice.name: choice.reason for choice in select_lights(scene)}
    assert "kept: Rim is not 20 % stronger" in reasons["Fill"]
    assert "not 20 % stronger than the scattered Fill" in reasons["Rim"]
    # A new material (nothing scattered yet) takes the strongest.
    assert _scattered(SceneDescription(lights=_lights(Key=10.0, Fill=5.0, Rim=5.5), max_scattered=2)) == {"Key", "Rim"}
    # Two near-equal lights do not flip back and forth as their order wobbles.
    current = ("A",)
    for a, b in ((1.0, 1.05), (1.05, 1.0), (1.0, 1.1), (1.1, 1.0)):
        current = tuple(sorted(_scattered(SceneDescription(lights=_lights(A=a, B=b), max_scattered=1,
                                                          current_scattered=current))))
        assert current == ("A",)


def test_forcing_a_light_in_or_out():
    base = dict(Key=10.0, Fill=5.0, Rim=1.0, Bounce=0.5)

    def forced(**force):
        return tuple(LightDescription(name, "POINT", True, irradiance=value, force=force.get(name))
                     for name, value in base.items())

    assert _scattered(SceneDescription(lights=forced(), max_scattered=2)) == {"Key", "Fill"}
    # Forced in: takes one of the K slots, the strongest of the rest fill the others.
    assert _scattered(SceneDescription(lights=forced(Bounce=True), max_scattered=2)) == {"Bounce", "Key"}
    # Forced out: never scattered, however strong.
    assert _scattered(SceneDescription(lights=forced(Key=False), max_scattered=2)) == {"Fill", "Rim"}
    # More forced in than K: every forced light scatters.
    assert _scattered(SceneDescription(lights=forced(Rim=True, Bounce=True), max_scattered=1)) == {"Rim", "Bounce"}
    # Scatter Only names one light: it alone scatters.
    assert _scattered(SceneDescription(lights=forced(), only_light="Rim")) == {"Rim"}
    choices = {c.name: c for c in select_lights(SceneDescription(lights=forced(Bounce=True, Key=False)))}
    assert choices["Bounce"].forced and choices["Bounce"].reason.startswith("scattered (forced in")
    assert choices["Key"].forced and choices["Key"].reason.startswith("EEVEE's lighting only (forced out")


def test_plan_lines_give_each_lights_reason():
    irradiance = dict(A=40.0, B=30.0, C=12.0, D=8.0, E=6.0, F=4.0)  # total 100
    plan = plan_effects(SceneDescription(lights=_lights(**irradiance)))
    light_lines = [line for line in plan.lines() if line[3:].startswith(" light ")]
    assert light_lines == [
        "on  light A: scattered (1st strongest, 40 % of the irradiance)",
        "on  light B: scattered (2nd strongest, 30 % of the irradiance)",
        "on  light C: scattered (3rd strongest, 12 % of the irradiance)",
        "on  light D: scattered (4th strongest, 8 % of the irradiance)",
        "off light E: EEVEE's lighting only (beyond the 4 strongest: 5th strongest, 6 % of the irradiance)",
        "off light F: EEVEE's lighting only (beyond the 4 strongest: 6th strongest, 4 % of the irradiance)",
    ]
    assert plan.scattered == ("A", "B", "C", "D") and plan.unscattered == ("E", "F")
    # The chosen set is in the signature (a change rebuilds the material), the order of equal sets is not.
    other = plan_effects(SceneDescription(lights=_lights(**{**irradiance, "E": 9.0})))
    assert other.signature() != plan.signature()
    assert plan_effects(SceneDescription(lights=_lights(**{**irradiance, "A": 35.0}))).signature() == plan.signature()


def test_lights_left_out_make_the_material_read_eevees_lighting():
    """Without shadows and world the material is fully analytic only while every light scatters: a light
    left out reaches the skin through EEVEE's lighting S, so S must be read."""
    lights = tuple(LightDescription(n, "POINT", False, irradiance=v) for n, v in dict(A=3.0, B=2.0).items())
    every = plan_effects(SceneDescription(lights=lights))
    assert not every.reads_eevee and every["dithered"] and "fully analytic" in every.effects["dithered"].reason
    one = plan_effects(SceneDescription(lights=lights, max_scattered=1))
    assert one.reads_eevee and not one["dithered"] and one.unscattered == ("B",)
    none = plan_effects(SceneDescription(lights=lights, max_scattered=0))
    assert none.reads_eevee and not none["shadows"] and "no light scatters" in none.effects["shadows"].reason


# --- in Blender --------------------------------------------------------------------------------------


@pytest.fixture
def addon(bpy_module):
    import skin_shading
    from skin_shading.blender import render

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    skin_shading.register()
    render.configure_eevee(bpy_module.context.scene, SIZE, SIZE, 1)
    render.plain_world(bpy_module.context.scene, (0.0, 0.0, 0.0))
    yield skin_shading
    skin_shading.unregister()


def _sphere(bpy, albedo=(0.8, 0.6, 0.5, 1.0)):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=48, ring_count=24)
    obj = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = albedo
    obj.data.materials.append(material)
    return obj


def _point(bpy, index, energy, shadow=True):
    angle = 2.0 * math.pi * index / 16.0
    bpy.ops.object.light_add(type="POINT", location=(4.0 * math.cos(angle), 4.0 * math.sin(angle), 2.0))
    ob = bpy.context.active_object
    ob.name = f"Point {index:02d}"
    ob.data.energy = energy
    ob.data.use_shadow = shadow
    return ob


def _inner(material):
    return material.node_tree.nodes["Skin Material"].node_tree


def _groups(material, prefix):
    return sorted(n.name[len(prefix):] for n in _inner(material).nodes if n.type == "GROUP" and n.name.startswith(prefix))


def test_sixteen_lights_build_at_most_k_scattering_groups(bpy_module, addon):
    """16 point lights: K = 4 builds 4 shading and 4 mix groups, for the 4 strongest; the other 12 keep only
    what the visibility sum needs (their Skin Light group and a few nodes), and, with EEVEE's shadows off,
    nothing at all: the node count is then that of the 4 strongest lights alone."""
    from skin_shading.blender import material as material_module

    bpy = bpy_module
    scene = bpy.context.scene
    obj = _sphere(bpy)
    lights = [_point(bpy, i, 1000.0 * 0.8**i) for i in range(16)]
    bpy.context.view_layer.objects.active = obj
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    strongest = sorted(ob.name for ob in lights[:4])
    assert result.plan["shadows"] and sorted(result.plan.scattered) == strongest
    assert _groups(result.material, "Shading ") == strongest and _groups(result.material, "Mix ") == strongest
    assert len(_groups(result.material, "Light ")) == 16  # the visibility sums every light EEVEE renders
    k4 = material_module.node_count(result.material)
    every = material_module.node_count(addon.apply_skin_material(obj, None, scene=scene,
                                                                 max_scattered_lights=16).material)
    per_scattered = (every - k4) / 12.0
    addon.apply_skin_material(obj, None, scene=scene, max_scattered_lights=4)
    alone = []
    for ob in lights[4:]:
        ob.hide_render = True
    alone.append(material_module.node_count(addon.apply_skin_material(obj, None, scene=scene).material))
    for ob in lights[4:]:
        ob.hide_render = False
    per_unscattered = (k4 - alone[0]) / 12.0
    print(f"16 lights: K=4 {k4} nodes, all {every}, the 4 alone {alone[0]}; per scattered light "
          f"{per_scattered:.1f}, per light left out {per_unscattered:.1f}")
    assert k4 < every and per_unscattered < 0.5 * per_scattered
    # Shadows off: a light left out needs no node (EEVEE's lighting brings it).  A grey world keeps both
    # materials reading EEVEE's lighting, so they differ only by the lights.
    from skin_shading.blender import render

    render.plain_world(scene, (0.05, 0.05, 0.05))
    scene.eevee.use_shadows = False
    # (EEVEE's specular lobes in both: lights left out would otherwise turn them on, see bsdf_specular)
    sixteen = addon.apply_skin_material(obj, None, scene=scene, overrides={"bsdf_specular": True})
    assert not sixteen.plan["shadows"] and len(sixteen.plan.scattered) == 4
    assert _groups(sixteen.material, "Light ") == strongest
    count16 = material_module.node_count(sixteen.material)
    for ob in lights[4:]:
        ob.hide_render = True
    assert material_module.node_count(addon.apply_skin_material(
        obj, None, scene=scene, overrides={"bsdf_specular": True}).material) == count16


def test_node_count_counts_nested_groups(bpy_module, addon):
    """node_count: every node, groups inlined (nested ones too, once per instance), without group nodes,
    group inputs and outputs."""
    from skin_shading.blender import material as material_module

    bpy = bpy_module
    inner = bpy.data.node_groups.new("inner", "ShaderNodeTree")
    for kind in ("NodeGroupInput", "NodeGroupOutput", "ShaderNodeMath", "ShaderNodeMath"):
        inner.nodes.new(kind)
    outer = bpy.data.node_groups.new("outer", "ShaderNodeTree")
    outer.nodes.new("ShaderNodeMath")
    for _ in range(2):
        outer.nodes.new("ShaderNodeGroup").node_tree = inner
    material = bpy.data.materials.new("count")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    material.node_tree.nodes.clear()
    material.node_tree.nodes.new("ShaderNodeOutputMaterial")
    for _ in range(3):
        material.node_tree.nodes.new("ShaderNodeGroup").node_tree = outer
    assert material_module.node_count(material) == 1 + 3 * (1 + 2 * 2)


def test_sync_rebuilds_only_when_the_chosen_set_changes(bpy_module, addon):
    """Shadows off (a light left out holds no node): a weak light added, or one of near-equal strength
    overtaking a scattered one by less than the margin, rebuilds nothing (the plan's lines still follow);
    past the margin the set changes and the material is rebuilt."""
    from skin_shading.blender import material as material_module
    from skin_shading.blender import sync

    bpy = bpy_module
    scene = bpy.context.scene
    scene.eevee.use_shadows = False
    obj = _sphere(bpy)
    lights = [_point(bpy, i, 1000.0 * 0.8**i) for i in range(6)]
    bpy.context.view_layer.objects.active = obj
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    material = result.material
    assert sorted(result.plan.scattered) == sorted(ob.name for ob in lights[:4])
    assert sync.sync_scene(scene) == []
    _point(bpy, 8, 1.0)  # weak, far from the others
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == []
    assert any("Point 08: EEVEE's lighting only" in line for line in json.loads(material[material_module.PLAN_KEY]))
    # The 5th light (0.8^4) overtakes the 4th (0.8^3) by 10 %: kept; by 30 %: swapped.
    fifth, fourth = lights[4], lights[3]
    fifth.data.energy = fourth.data.energy * 1.1 * (fourth.location - obj.location).length_squared / (
        fifth.location - obj.location).length_squared
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == []
    assert fourth.name in material_module.current_scattered(material)
    fifth.data.energy *= 1.3 / 1.1
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == [material.name]
    assert fifth.name in material_module.current_scattered(material)
    assert fourth.name not in material_module.current_scattered(material)
    assert sync.sync_scene(scene) == []


def test_panel_settings_set_k_and_force_lights(bpy_module, addon):
    """material.skin_shading: Scattered Lights sets K; Force Light + Scattering forces the picked light in
    or out; each rebuilds the material.  A new material takes K from the scene's default."""
    bpy = bpy_module
    scene = bpy.context.scene
    scene.skin_shading.max_scattered_lights = 3
    obj = _sphere(bpy)
    lights = [_point(bpy, i, 1000.0 * 0.8**i) for i in range(6)]
    bpy.context.view_layer.objects.active = obj
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    material = result.material
    settings = material.skin_shading
    assert settings.max_scattered_lights == 3 and len(result.plan.scattered) == 3

    def scattered():
        return set(_groups(material, "Shading "))

    settings.max_scattered_lights = 2
    assert scattered() == {lights[0].name, lights[1].name}
    settings.light_force_pick = lights[5].name
    settings.light_force = "ON"
    assert scattered() == {lights[0].name, lights[5].name}
    settings.light_force_pick = lights[0].name
    assert settings.light_force == "AUTO"
    settings.light_force = "OFF"
    assert scattered() == {lights[1].name, lights[5].name}
    from skin_shading.ui.props import forced_lights

    assert forced_lights(material) == {lights[0].name: False, lights[5].name: True}
    # Kept by Apply (None keeps what the material stored), replaced when given.
    again = addon.apply_skin_material(obj, None, scene=scene)
    assert set(again.plan.scattered) == {lights[1].name, lights[5].name}
    again = addon.apply_skin_material(obj, None, scene=scene, force_lights={})
    assert set(again.plan.scattered) == {lights[0].name, lights[1].name}
    with pytest.raises(addon.SkinShadingError):
        addon.apply_skin_material(obj, None, scene=scene, max_scattered_lights=-1)


def test_k1_of_two_lights_matches_the_twin(bpy_module, addon):
    """A shadowed sun (the stronger, the one scattered at K = 1) and an unshadowed point light left out of
    the scattering, an occluder shadowing the sun: the material matches its numpy twin with the point light
    lit by EEVEE only but in the visibility sum (as Scatter Only's lights in test_material_render's
    three-light test), <= 1e-3; the twin without it in the sum, or with both scattered, fails."""
    import test_material_render as probes
    from skin_shading.blender import render
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    bpy = bpy_module
    scene = bpy.context.scene
    probes._camera(bpy, scene)
    obj = _sphere(bpy)
    sun = probes._light(bpy, "SUN", rotation=(math.radians(-20), math.radians(50), 0.0), energy=1.0)
    point = probes._light(bpy, "POINT", location=(-2.0, 1.0, 2.0), energy=40.0, shadow=False)
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.4, 0.0, 1.6))
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4,
                                       max_scattered_lights=1)
    assert result.plan.scattered == (sun.name,) and result.plan["shadows"]
    assert _groups(result.material, "Light ") == sorted([sun.name, point.name])
    skin = probes._render(scene)
    position = probes._geometry(bpy, scene, obj, "Position")
    normal = probes._geometry(bpy, scene, obj, "Normal")
    view = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)
    lambert = probes._lambert(bpy, scene, obj)
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    lights = [sun, point]
    entries = probes._lights_at(lights, position)
    inside = probes._disc(SIZE, margin=0.97)

    def error(light_entries):
        expected = shading.skin_material(light_entries, albedo=(0.8, 0.6, 0.5), normal=normal, smooth_normal=normal,
                                         view=view, lut=lut, curvature_per_mm=0.4, eevee_lighting=lambert,
                                         shadows=True, specular="PAPER")["final"]
        return np.abs(skin - expected).max(where=inside[..., None], initial=0.0)

    errors = {"intact": error(probes._influence(lights, entries, {sun.name})),
              "the left-out light not in the sum": error(probes._influence(lights[:1], entries[:1], {sun.name})),
              "both scattered": error(probes._influence(lights, entries, {sun.name, point.name}))}
    print("K = 1 of 2 lights, errors against the twin:", errors)
    assert errors["intact"] <= 1e-3, errors
    assert errors["the left-out light not in the sum"] > 2e-3 and errors["both scattered"] > 2e-3, errors
