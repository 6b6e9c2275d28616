"""Soften Light for Skin: the light size whose penumbra is as wide as red scatters, and the operator that
sets it on the one light the user chose (no renders)."""

from __future__ import annotations

import math

import pytest

from skin_shading.core import effects


def test_soft_light_size_follows_the_penumbra_geometry():
    # Independent of the code: EEVEE's 10-90 % penumbra is 0.49 h theta (TECHNICAL.md, measured), so a 3 mm
    # red width at a 25 mm nose shadow needs theta = 3 / (0.49 * 25) rad; exact arithmetic, float tolerance.
    theta = 3.0 / (0.49 * 25.0)
    assert effects.soft_light_size("SUN", scatter_width_mm=3.0, occluder_mm=25.0) == pytest.approx(theta, rel=1e-12)
    # A sun's angle does not depend on any distance.
    assert effects.soft_light_size("SUN", 1e9, 3.0) == effects.soft_light_size("SUN", 0.0, 3.0)
    # A point of radius R at D subtends 2 atan(R / D): R = D tan(theta / 2), linear in D from 0 to huge.
    for distance in (0.0, 2.0, 1e9):
        expected = distance * math.tan(theta / 2)
        assert effects.soft_light_size("POINT", distance, 3.0, 25.0) == pytest.approx(expected, rel=1e-12, abs=0)
        assert effects.soft_light_size("AREA", distance, 3.0, 25.0) == pytest.approx(2 * expected, rel=1e-12, abs=0)
    # An occluder touching the skin needs an impossibly wide light: the sun clamps to Blender's pi, a point refuses.
    assert effects.soft_light_size("SUN", 0.0, 3.0, 1e-6) == math.pi
    with pytest.raises(ValueError, match="half-sphere"):
        effects.soft_light_size("POINT", 1.0, 3.0, 1e-6)
    for bad in (dict(distance=-1.0), dict(distance=math.inf), dict(occluder_mm=0.0)):
        with pytest.raises(ValueError):
            effects.soft_light_size("POINT", **{"distance": 1.0, **bad})
    # d'Eon skin's red per-axis sigma, 1.176 mm, gives a Gaussian edge 2 x 1.2816 sigma = 3.01 mm wide (10-90 %).
    assert effects.red_scatter_width_mm(1.176) == pytest.approx(2 * 1.2815516 * 1.176, rel=1e-12)


@pytest.fixture
def addon(bpy_module):
    import skin_shading

    skin_shading.register()
    yield skin_shading
    skin_shading.unregister()


@pytest.fixture
def scene(bpy_module, addon):
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    return bpy_module.context.scene


def _plain(value):
    """A property's value that compares by value (colours and vectors as tuples)."""
    return value if isinstance(value, (str, int, float, bool, set)) else tuple(value)


def _settings(bpy):
    """Every light's and object's settings the operator could touch, and the scene's shadow rays."""
    state = {"shadow_rays": bpy.context.scene.eevee.shadow_ray_count}
    for ob in bpy.data.objects:
        state[ob.name] = (tuple(ob.matrix_world.translation), tuple(ob.rotation_euler), tuple(ob.scale))
    for data in bpy.data.lights:
        state["light " + data.name] = {p.identifier: _plain(getattr(data, p.identifier))
                                       for p in data.bl_rna.properties if p.type in {"FLOAT", "INT", "BOOLEAN", "ENUM"}
                                       and p.identifier != "use_nodes"}  # deprecated in 5.x, warns
    return state


def _scene_with_three_lights(bpy):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.1)
    head = bpy.context.active_object
    made = []
    for kind, location in (("POINT", (0.0, -2.0, 0.0)), ("SUN", (0.0, 0.0, 3.0)), ("AREA", (2.0, 0.0, 0.0))):
        bpy.ops.object.light_add(type=kind, location=location)
        made.append(bpy.context.active_object)
    made[0].data.shadow_soft_size = 0.0  # a hard key light
    return head, made


def test_soften_light_changes_only_the_chosen_light(scene, bpy_module):
    bpy = bpy_module
    head, (point, sun, area) = _scene_with_three_lights(bpy)
    bpy.context.view_layer.objects.active = head  # the skin panel's case: the mesh active, the light named
    before = _settings(bpy)
    assert bpy.ops.skin_shading.soften_light(light=point.name) == {"FINISHED"}
    after = _settings(bpy)
    # The size the core function gives for d'Eon skin's red (no skin material: scale 1) at the light's
    # distance to the sphere's centre, 2 units.
    width = effects.red_scatter_width_mm(1.1759541)
    assert point.data.shadow_soft_size == pytest.approx(effects.soft_light_size("POINT", 2.0, width), rel=1e-5)
    assert point.data.shadow_soft_size > 0.1  # the hard light became soft, not a rounding of 0
    changed = {key for key in before if before[key] != after[key]}
    assert changed == {"light " + point.data.name}
    assert {k for k, v in before[f"light {point.data.name}"].items()
            if after[f"light {point.data.name}"][k] != v} == {"shadow_soft_size"}
    # Asked, the scene's shadow rays too (and the light, already soft enough, is left as it is).
    assert bpy.ops.skin_shading.soften_light(light=point.name, shadow_rays=True) == {"FINISHED"}
    final = _settings(bpy)
    assert final["shadow_rays"] == effects.SOFT_SHADOW_RAYS
    assert {key for key in after if after[key] != final[key]} == {"shadow_rays"}


class _Layout:
    """Enough of a bpy UILayout to record what a panel draws."""

    def __init__(self, lines):
        self.lines = lines

    def row(self):
        return self

    def label(self, text="", icon="NONE"):
        self.lines.append(text)

    def operator(self, idname, text="", icon="NONE"):
        self.lines.append(f"[{idname}]")
        return type("Props", (), {})()


def test_panel_says_what_would_soften_a_hard_light_and_changes_nothing(scene, bpy_module):
    from skin_shading.ui.panel import _draw_hard_lights

    bpy = bpy_module
    head, (point, sun, area) = _scene_with_three_lights(bpy)
    sun.data.angle = math.pi / 2  # soft enough: no line for it
    bpy.context.view_layer.objects.active = head
    before = _settings(bpy)
    lines = []
    _draw_hard_lights(_Layout(lines), bpy.context, None)
    assert _settings(bpy) == before
    needed = effects.soft_light_size("POINT", 2.0, effects.red_scatter_width_mm(1.1759541))
    assert f"{point.name}: radius {needed:.3g} would let shadow edges scatter" in lines
    assert not any(line.startswith(sun.name) for line in lines)
    # The area light's default 1-unit side at 2 units is above the 0.49 needed: only the point is hard.
    assert lines.count("[skin_shading.soften_light]") == 1
    assert any("1 shadow ray a sample" in line for line in lines)


def test_soften_light_sets_a_suns_angle_and_refuses_without_a_light(scene, bpy_module):
    bpy = bpy_module
    # Nothing chosen: poll refuses (no active object, then a mesh in a scene without lights).
    assert not bpy.types.SKIN_SHADING_OT_soften_light.poll(bpy.context)
    bpy.ops.mesh.primitive_cube_add()
    assert not bpy.ops.skin_shading.soften_light.poll()
    with pytest.raises(RuntimeError, match="Choose a light"):
        bpy.ops.skin_shading.soften_light()
    bpy.ops.object.light_add(type="SUN")
    sun = bpy.context.active_object
    sun.data.angle = 0.0
    assert bpy.ops.skin_shading.soften_light() == {"FINISHED"}  # the active light, no distance needed
    assert sun.data.angle == pytest.approx(effects.soft_light_size("SUN", 0.0, effects.red_scatter_width_mm(1.1759541)),
                                           rel=1e-5)
    assert bpy.context.scene.eevee.shadow_ray_count == 1  # not asked


def test_soften_light_is_registered_with_undo(addon, bpy_module):
    # Headless Blender has no undo stack (ed.undo's poll fails without a window), so check the flags.
    op = bpy_module.types.SKIN_SHADING_OT_soften_light
    assert op.bl_label == "Soften Light for Skin"
    assert {"REGISTER", "UNDO"} <= set(op.bl_options)
