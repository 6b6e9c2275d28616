"""Scene-aware skin: every light, EEVEE's shadows, world light, and the effects plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

SIZE = 48
ALBEDO = (0.8, 0.6, 0.5, 1.0)


@pytest.fixture
def scene(bpy_module):
    bpy = bpy_module
    from skin_shading.blender import render

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, SIZE, SIZE, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    return scene


def _camera(bpy, scene, scale=2.2, distance=10.0):
    bpy.ops.object.camera_add(location=(0, 0, distance))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = scale
    camera.data.clip_end = 100
    scene.camera = camera
    return camera


def _sphere(bpy, albedo=ALBEDO):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=96, ring_count=48)
    obj = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("base")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = albedo
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    obj.data.materials.append(material)
    return obj


def _three_lights(bpy):
    bpy.ops.object.light_add(type="SUN", rotation=(0.0, math.radians(40), 0.0))
    sun = bpy.context.active_object
    sun.data.energy = 2.0
    bpy.ops.object.light_add(type="POINT", location=(-2.0, 1.5, 2.5))
    point = bpy.context.active_object
    point.data.energy = 400.0
    point.data.shadow_soft_size = 0.0
    point.data.color = (1.0, 0.8, 0.6)
    bpy.ops.object.light_add(type="SPOT", location=(0.5, -3.0, 2.5))
    spot = bpy.context.active_object
    spot.data.energy = 900.0
    spot.data.shadow_soft_size = 0.0
    spot.data.spot_size = math.radians(40)
    spot.data.spot_blend = 0.3
    direction = -spot.location.normalized()
    spot.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    return [sun, point, spot]


def _plane_under_occluder(bpy, scene):
    """A 4-unit plane in an ortho camera's view, a cube hidden from the camera casting its shadow on
    the plane's left side, and a sun from straight above: (plane, sun)."""
    _camera(bpy, scene, scale=4.0)
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    plane = bpy.context.active_object
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(-0.9, 0.0, 0.9))
    bpy.context.active_object.visible_camera = False
    bpy.ops.object.light_add(type="SUN")
    sun = bpy.context.active_object
    sun.data.energy = 3.0
    return plane, sun


def _sphere_pixels():
    """Per pixel of the ortho camera: position and normal on the unit sphere, and a mask."""
    x = ((np.arange(SIZE) + 0.5) / SIZE * 2 - 1) * 1.1
    xx, yy = np.meshgrid(x, x)
    r2 = xx**2 + yy**2
    mask = r2 < 0.92**2  # away from the silhouette, where pixels mix sphere and background
    z = np.sqrt(np.clip(1 - r2, 0, 1))
    normal = np.dstack([xx, yy, z])
    return normal, normal.copy(), mask


def _analytic_lights(lights, position):
    """(direction, radiance) per light, the same model as node_groups/skin_light.py."""
    from skin_shading.blender.lights import RADIANCE_CONSTANT

    out = []
    for ob in lights:
        data = ob.data
        color = np.array(data.color) * data.energy * RADIANCE_CONSTANT[data.type]
        axis = np.array(ob.matrix_world.col[2][:3])
        if data.type == "SUN":
            out.append((np.broadcast_to(axis, position.shape), np.broadcast_to(color, position.shape)))
            continue
        to_light = np.array(ob.matrix_world.col[3][:3]) - position
        d2 = np.sum(to_light**2, axis=-1, keepdims=True)
        direction = to_light / np.sqrt(d2)
        radiance = color / d2
        if data.type == "SPOT":
            cos_half = math.cos(data.spot_size / 2)
            width = (1 - cos_half) * data.spot_blend
            t = np.clip((np.sum(direction * axis, axis=-1, keepdims=True) - cos_half) / width, 0, 1)
            radiance = radiance * t * t * (3 - 2 * t)
        out.append((direction, radiance))
    return out


def _expected(lights, position, normal, curvature, lut):
    from skin_shading.core import shading

    total = np.zeros(normal.shape)
    for direction, radiance in _analytic_lights(lights, position):
        part = shading.pre_integrated_skin(lut, normal, normal, direction, np.broadcast_to((0, 0, 1.0), normal.shape),
                                           curvature, albedo=ALBEDO[:3], light_color=radiance,
                                           softening=(0.0, 0.0, 0.0))
        total += part["final"]
    return total


def test_three_lights_match_numpy(scene, bpy_module):
    """A sun, a point and a spot: the render matches the numpy model summed over lights (unshadowed sphere)."""
    import skin_shading
    from skin_shading.blender import render
    from skin_shading.core.lut import generate

    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    lights = _three_lights(bpy)
    result = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", curvature_per_mm=0.05, specular="PAPER")
    assert sorted(ob.name for ob in result.lights) == sorted(ob.name for ob in lights)
    pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
    assert np.all(np.isfinite(pixels)) and pixels.min() >= 0.0
    position, normal, mask = _sphere_pixels()
    expected = _expected(lights, position, normal, 0.05, generate(256, 256))
    # Away from each light's terminator band, where the shadow term blends (node_groups/skin_light_mix.py).
    away = mask.copy()
    for direction, radiance in _analytic_lights(lights, position):
        n_dot_l = np.sum(normal * direction, axis=-1)
        away &= (n_dot_l > 0.3) | (n_dot_l < -0.05) | (radiance.max(axis=-1) < 1e-4)
    assert away.sum() > 200
    error = np.abs(pixels - expected)[away]
    scale = np.maximum(expected[away], 0.05)
    # EEVEE's own point and spot falloff departs from the inverse-square law by a few % at grazing angles.
    assert np.percentile(error / scale, 95) < 0.05, np.percentile(error / scale, [50, 95, 100])
    assert (error / scale).max() < 0.15


def test_brightness_matches_principled_when_flat(scene, bpy_module):
    """At zero curvature the LUT is saturate(N.L): skin and a Principled BSDF agree on brightness."""
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    _three_lights(bpy)
    principled = render.render_pixels(scene)[..., :3]
    result = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", curvature_per_mm=0.0)
    # No specular, as the Principled reference: a live control of the material's group.
    result.material.node_tree.nodes["Skin Material"].inputs["Specular Intensity"].default_value = 0.0
    skin = render.render_pixels(scene)[..., :3]
    _, _, mask = _sphere_pixels()
    lit = mask & (principled.sum(axis=-1) > 0.05)
    ratio = skin[lit].sum() / principled[lit].sum()
    assert ratio == pytest.approx(1.0, abs=0.03)


def test_shadows_darken_and_terminator_is_stable(scene, bpy_module):
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    plane, _ = _plane_under_occluder(bpy, scene)
    bpy.context.view_layer.objects.active = plane
    result = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED")
    assert result.plan["shadows"]
    pixels = render.render_pixels(scene)[..., :3]
    assert np.all(np.isfinite(pixels)) and pixels.min() >= 0.0
    row = pixels[SIZE // 2, :, 0]
    shadow = row[int(SIZE * (0.5 - 0.9 / 4 - 0.05)):int(SIZE * (0.5 - 0.9 / 4 + 0.05))]
    lit = row[int(SIZE * 0.75):]
    assert shadow.max() < 0.3 * lit.mean()


def test_sphere_terminator_has_no_dark_rim(scene, bpy_module):
    """Past the terminator the pre-integrated look is never darker than Lambert (self-shadowing ignored)."""
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    bpy.ops.object.light_add(type="SUN", rotation=(0.0, math.radians(80), 0.0))
    bpy.context.active_object.data.energy = 3.0
    bpy.context.view_layer.objects.active = obj
    lambert = render.render_pixels(scene)[..., :3]
    result = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", curvature_per_mm=0.5)
    assert result.plan["shadows"]
    skin = render.render_pixels(scene)[..., :3]
    assert np.all(np.isfinite(skin)) and skin.min() >= 0.0
    _, _, mask = _sphere_pixels()
    band = mask & (lambert.sum(axis=-1) < 0.05)
    # Red light reaches past the terminator: the band is lit, and reddish.
    assert skin[band, 0].max() > 0.02
    assert skin[band, 0].sum() > skin[band, 2].sum()


def _node_count(material):
    count = len(material.node_tree.nodes)
    seen = set()
    for node in material.node_tree.nodes:
        if node.type == "GROUP" and node.node_tree.name not in seen:
            seen.add(node.node_tree.name)
            count += sum(1 for n in node.node_tree.nodes) * sum(
                1 for m in material.node_tree.nodes if m.type == "GROUP" and m.node_tree == node.node_tree)
    return count


@pytest.mark.parametrize("effect", ["channel_normals", "shadows", "world_light"])
def test_dropped_effects_change_nothing_but_cost(scene, bpy_module, effect):
    """Where the plan drops an effect as irrelevant, forcing it on changes the render within tolerance, not more,
    and costs nodes."""
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    bpy.ops.object.light_add(type="SUN", rotation=(0.0, math.radians(30), 0.0))
    sun = bpy.context.active_object
    sun.data.energy = 3.0
    if effect in ("shadows", "world_light"):
        sun.data.use_shadow = False  # with shadows EEVEE's lighting is used, and carries the world anyway
    bpy.context.view_layer.objects.active = obj
    # The paper's specular: the physical lobes are EEVEE's own BSDFs, which EEVEE lights slightly differently
    # in the Blended and Dithered methods that the effects switch between (see the Blended test below).
    planned = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", specular="PAPER")
    assert not planned.plan[effect], planned.plan.lines()
    planned_count = _node_count(planned.material)
    lean = render.render_pixels(scene)[..., :3]
    forced = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED", overrides={effect: True})
    assert forced.plan[effect]
    full = render.render_pixels(scene)[..., :3]
    _, _, mask = _sphere_pixels()
    assert np.abs(full - lean)[mask].max() < 0.01
    assert _node_count(forced.material) > planned_count


@pytest.mark.parametrize("effect", ["shadows", "world_light"])
def test_effects_change_the_render_where_they_apply(scene, bpy_module, effect):
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    plane, sun = _plane_under_occluder(bpy, scene)
    if effect == "world_light":
        render.plain_world(scene, (0.3, 0.3, 0.3))
        # Without shadows: EEVEE's lighting that carries the shadows would carry the world as well.
        sun.data.use_shadow = False
    bpy.context.view_layer.objects.active = plane
    on = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED")
    assert on.plan[effect]
    with_effect = render.render_pixels(scene)[..., :3]
    skin_shading.apply_skin_material(plane, "PRE_INTEGRATED", overrides={effect: False})
    without = render.render_pixels(scene)[..., :3]
    assert np.abs(with_effect - without).max() > 0.05


def test_level_of_detail_follows_camera_distance(scene, bpy_module):
    import skin_shading

    bpy = bpy_module
    bpy.ops.object.camera_add(location=(0, -4, 0), rotation=(math.pi / 2, 0, 0))
    camera = bpy.context.active_object
    scene.camera = camera
    scene.render.resolution_x = scene.render.resolution_y = 512
    obj = _sphere(bpy)
    bpy.ops.object.light_add(type="SUN")
    bpy.context.view_layer.objects.active = obj
    near = skin_shading.apply_skin_material(obj, "AUTO")
    assert near.plan["pre_integrated"] and near.group.name.startswith("Skin Pre-Integrated")
    camera.location.y = -400.0
    bpy.context.view_layer.update()
    far = skin_shading.apply_skin_material(obj, "AUTO")
    assert not far.plan["pre_integrated"] and far.group.name == "Skin Wrap Lighting"
    assert "level-of-detail" in far.plan.effects["pre_integrated"].reason
    assert far.material == near.material


def test_sync_follows_added_hidden_and_linked_lights(scene, bpy_module):
    import skin_shading
    from skin_shading.blender import sync

    bpy = bpy_module
    skin_shading.register()
    try:
        obj = _sphere(bpy)
        bpy.ops.object.light_add(type="SUN")
        bpy.context.view_layer.objects.active = obj
        result = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED")
        material = result.material
        def names():  # the per-light nodes live in the material's own group
            inner = material.node_tree.nodes["Skin Material"].node_tree
            return sorted(n.name for n in inner.nodes if n.name.startswith("Light "))

        assert names() == ["Light Sun"]
        bpy.ops.object.light_add(type="POINT", location=(1, 1, 2))
        point = bpy.context.active_object
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.skin_shading.sync_lights() == {"FINISHED"}
        assert names() == ["Light Point", "Light Sun"]
        point.hide_render = True
        assert sync.sync_scene(scene) == [material.name]
        assert names() == ["Light Sun"]
        assert sync.sync_scene(scene) == []  # nothing changed: nothing rebuilt
        point.hide_render = False
        from skin_shading.blender.lights import eevee_links_lights

        receivers = bpy.data.collections.new("Receivers")
        point.light_linking.receiver_collection = receivers  # the sphere is not in it
        sync.sync_scene(scene)
        # Linked away, the point light no longer lights the sphere where EEVEE honours linking (4.3+);
        # 4.2's EEVEE still lights it, and so the material still counts it.
        assert names() == (["Light Sun"] if eevee_links_lights() else ["Light Point", "Light Sun"])
    finally:
        skin_shading.unregister()


def test_penumbra_lut_needs_three_shadow_rays():
    """At r shadow rays a sample's shadow is k / r.  The penumbra LUT keeps 0, 1/2 and 1 as they are (a symmetric
    smoothstep edge diffused by a symmetric profile), so at 2 rays it cannot act and the plan must not claim
    that edges scatter; at 3 rays (1/3, 2/3) it moves the values, and the plan turns it on.  Fails with the plan's
    earlier threshold (on at 2 rays)."""
    from skin_shading.core import lut
    from skin_shading.core.effects import SOFT_SHADOW_RAYS, LightDescription, SceneDescription, plan_effects

    # S(1/2) = 1/2 to float precision at every width (symmetry, not a fitted number); S(1/3) moves by far more.
    for width in (0.5, 2.0, 8.0):
        np.testing.assert_allclose(lut.shadow_scatter(0.5, width), 0.5, atol=1e-9)
    assert np.max(np.abs(np.asarray(lut.shadow_scatter(1 / 3, 2.0)) - 1 / 3)) > 1e-3
    lights = (LightDescription("Sun", "SUN", True),)
    two = plan_effects(SceneDescription(lights=lights, projected_pixels=500, shadow_rays=2))
    assert two["shadows"] and not two["shadow_scatter"]
    assert "0, 1/2 or 1" in two.effects["shadow_scatter"].reason
    three = plan_effects(SceneDescription(lights=lights, projected_pixels=500, shadow_rays=3))
    assert three["shadow_scatter"] and SOFT_SHADOW_RAYS == 3


def test_plan_is_pure_and_explains_itself():
    from skin_shading.core.effects import LightDescription, SceneDescription, plan_effects

    scene = SceneDescription(lights=(LightDescription("Sun", "SUN", True),), has_normal_map=True,
                             projected_pixels=500, world_light=True)
    plan = plan_effects(scene)
    assert plan["pre_integrated"] and plan["channel_normals"] and plan["shadows"] and plan["world_light"]
    assert not plan["curvature_texture"] and not plan["specular_map"]
    assert all(":" in line for line in plan.lines())
    crowd = plan_effects(SceneDescription(lights=scene.lights, projected_pixels=40))
    assert not crowd["pre_integrated"] and "40 px" in crowd.effects["pre_integrated"].reason
    nothing = plan_effects(SceneDescription())
    assert not nothing["shadows"] and "no light" in nothing.effects["shadows"].reason
    # Shadow-edge scattering needs fractional shadows in a sample: more than one shadow ray.
    assert not plan["shadow_scatter"] and "1 shadow ray" in plan.effects["shadow_scatter"].reason
    rays = plan_effects(SceneDescription(lights=scene.lights, projected_pixels=500, shadow_rays=4))
    assert rays["shadow_scatter"] and "4 shadow rays" in rays.effects["shadow_scatter"].reason
    unlit = plan_effects(SceneDescription(lights=(LightDescription("Fill", "POINT", False),)))
    assert not unlit["shadows"] and "casts shadows" in unlit.effects["shadows"].reason
    constant = plan_effects(SceneDescription(has_curvature_map=True, curvature_stats={
        "nearly_constant": True, "p50": 0.05, "p1": 0.049, "p99": 0.051}))
    assert not constant["curvature_texture"] and constant.curvature_per_mm == 0.05
    forced = plan_effects(SceneDescription(), {"shadows": True})
    assert forced["shadows"] and forced.effects["shadows"].forced
    with pytest.raises(ValueError, match="unknown effects"):
        plan_effects(SceneDescription(), {"subsurface": True})


def test_plan_computes_the_physical_specular_where_the_scene_allows_and_says_why():
    """The physical lobes are computed in the material (no BSDF closure: Blended) for suns, points and spots
    in a uniform world; EEVEE's BSDF lobes where only they are right: a textured world's reflections, area
    lights, lights outside the scattering (no Skin Light shading of their own), and where the material
    renders Dithered anyway.  The paper's specular is always the material's own."""
    from skin_shading.core.effects import LightDescription, SceneDescription, plan_effects

    sun = LightDescription("Sun", "SUN", True, irradiance=3.0)
    base = dict(lights=(sun,), projected_pixels=500, world_light=True, bsdf_specular=True)
    plan = plan_effects(SceneDescription(**base))
    assert not plan["bsdf_specular"] and not plan["dithered"]
    assert "uniform world" in plan.effects["bsdf_specular"].reason
    cases = {
        "has a texture": dict(world_uniform=False),
        "area lights (Panel)": dict(lights=(sun, LightDescription("Panel", "AREA", True, irradiance=1.0))),
        "outside the scattering (Fill)": dict(lights=(sun, LightDescription("Fill", "POINT", True, irradiance=0.1)),
                                              max_scattered=1),
        "renders Dithered anyway": dict(passes=("skin_diffuse",)),
    }
    for words, change in cases.items():
        lobes = plan_effects(SceneDescription(**{**base, **change}))
        assert lobes["bsdf_specular"] and lobes["dithered"], words
        assert words in lobes.effects["bsdf_specular"].reason, (words, lobes.effects["bsdf_specular"].reason)
    # A black world: nothing to reflect, so no texture matters.
    assert not plan_effects(SceneDescription(**{**base, "world_light": False, "world_uniform": False}))["bsdf_specular"]
    paper = plan_effects(SceneDescription(**{**base, "bsdf_specular": False, "world_uniform": False}))
    assert not paper["bsdf_specular"] and "no physical specular" in paper.effects["bsdf_specular"].reason
    forced = plan_effects(SceneDescription(**base), {"bsdf_specular": True})
    assert forced["bsdf_specular"] and forced["dithered"] and forced.effects["bsdf_specular"].forced
    refused = plan_effects(SceneDescription(**{**base, "bsdf_specular": False}), {"bsdf_specular": True})
    assert not refused["bsdf_specular"] and "needs the physical specular" in refused.effects["bsdf_specular"].reason


def test_sync_follows_the_world_from_uniform_to_textured(scene, bpy_module):
    """A uniform grey world: the material computes its lobes and reflects the world's colour, driven (a new
    colour needs no rebuild); a texture fed into the Background: the next sync rebuilds it with EEVEE's lobes,
    Dithered; the texture removed: back to computed lobes, Blended."""
    import skin_shading
    from skin_shading.blender import render, sync

    bpy = bpy_module
    skin_shading.register()
    try:
        render.plain_world(scene, (0.2, 0.2, 0.2))
        obj = _sphere(bpy)
        bpy.ops.object.light_add(type="SUN")
        bpy.context.view_layer.objects.active = obj
        material = skin_shading.apply_skin_material(obj, "PRE_INTEGRATED").material
        inner = material.node_tree.nodes["Skin Material"].node_tree
        assert material.surface_render_method == "BLENDED" and "World Colour" in inner.nodes
        tree = scene.world.node_tree
        background = next(n for n in tree.nodes if n.type == "BACKGROUND")
        background.inputs["Color"].default_value = (0.5, 0.1, 0.1, 1.0)
        assert sync.sync_scene(scene) == []  # a colour is a driven value, not a rebuild
        texture = tree.nodes.new("ShaderNodeTexNoise")
        link = tree.links.new(texture.outputs["Color"], background.inputs["Color"])
        assert sync.sync_scene(scene) == [material.name]
        inner = material.node_tree.nodes["Skin Material"].node_tree
        assert material.surface_render_method == "DITHERED" and "World Colour" not in inner.nodes
        assert "has a texture" in material["skin_shading_plan"]
        tree.links.remove(link)
        assert sync.sync_scene(scene) == [material.name]
        assert material.surface_render_method == "BLENDED"
    finally:
        skin_shading.unregister()


def test_shadow_edges_turn_red_with_penumbra_scattering(scene, bpy_module):
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    render.configure_eevee(scene, 64, 64, 4)
    plane, sun = _plane_under_occluder(bpy, scene)
    sun.data.angle = 0.5  # a soft shadow: a penumbra several pixels wide
    bpy.context.view_layer.objects.active = plane
    # One shadow ray a sample: each sample's shadow is 0 or 1, which the LUT maps to itself, so the plan
    # leaves the scattering out (forced on, it would change nothing: checked below).
    assert scene.eevee.shadow_ray_count == 1
    single = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED")
    assert single.plan["shadows"] and not single.plan["shadow_scatter"]
    assert "1 shadow ray" in single.plan.effects["shadow_scatter"].reason
    plain_single = render.render_pixels(scene)[..., :3]
    forced = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED", overrides={"shadow_scatter": True})
    forced.material.node_tree.nodes["Skin Material"].inputs["Penumbra Width"].default_value = 2.0
    assert np.abs(render.render_pixels(scene)[..., :3] - plain_single).max() <= 1e-3
    scene.eevee.shadow_ray_count = 4  # fractional shadows in each sample
    on = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED", overrides={"shadow_scatter": None})
    assert on.plan["shadow_scatter"] and not on.plan.effects["shadow_scatter"].forced
    for node in on.material.node_tree.nodes:
        if "Penumbra Width" in node.inputs:
            node.inputs["Penumbra Width"].default_value = 2.0
    scattered = render.render_pixels(scene)[..., :3]
    off = skin_shading.apply_skin_material(plane, "PRE_INTEGRATED", overrides={"shadow_scatter": False})
    assert not off.plan["shadow_scatter"]
    plain = render.render_pixels(scene)[..., :3]
    assert np.all(np.isfinite(scattered)) and scattered.min() >= 0.0
    penumbra = (plain[..., 0] > 0.02) & (plain[..., 0] < 0.6)
    assert penumbra.sum() > 20
    # The dark half of the penumbra brightens, red (which scatters farthest) most, blue least.
    dark = penumbra & (plain[..., 0] < 0.5 * plain[..., 0].max())
    gain = np.mean((scattered[dark] - plain[dark]) / np.maximum(plain[dark], 1e-6), axis=0)
    assert gain[0] > gain[1] > gain[2] > 0.0 and gain[0] > 0.05, gain
    # Fully lit skin renders as without the scattering, and the umbra stays as dark (S(1) = 1, S(0) = 0:
    # before, a 2 mm penumbra took 14 % of the red from every lit pixel).
    lit = plain[..., 0] > 0.98 * plain[..., 0].max()
    umbra = plain[..., 0] < 1e-3
    assert lit.sum() > 100 and umbra.sum() > 20
    assert np.abs(scattered[lit] - plain[lit]).max() <= 2e-3 * plain[lit].max()
    assert np.abs(scattered[umbra] - plain[umbra]).max() <= 1e-3


def test_blended_render_method_changes_no_pixel(scene, bpy_module):
    """Blended without overlap (the fast method) shades only the front-most surface, as Dithered does:
    same pixels on a self-occluding mesh with an opaque object in front and one behind."""
    import skin_shading
    from skin_shading.blender import render

    bpy = bpy_module
    _camera(bpy, scene, scale=2.6)
    bpy.ops.mesh.primitive_monkey_add(rotation=(math.radians(60), 0.0, math.radians(20)))
    monkey = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    bpy.ops.mesh.primitive_plane_add(size=0.7, location=(0.5, 0.3, 2.0))  # in front: Principled, deferred
    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(0.0, 0.0, -2.0))  # behind
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(30), math.radians(20), 0.0))
    bpy.context.active_object.data.energy = 3.0
    bpy.context.view_layer.objects.active = monkey
    # All of the paper's specular is the material's own; the physical lobes are EEVEE's BSDFs, which EEVEE
    # itself lights differently in the two methods (a plain Principled BSDF: up to 0.017 here): checked
    # with their intensity at 0, which leaves everything else the material computes.
    for specular, intensity in (("PAPER", 1.0), ("PHYSICAL", 0.0)):
        # (the plan renders the physical lobes Dithered, which lights a BSDF cheaper: forced Blended here)
        fast = skin_shading.apply_skin_material(monkey, "PRE_INTEGRATED", specular=specular,
                                                overrides={"dithered": False})
        fast.material.node_tree.nodes["Skin Material"].inputs["Specular Intensity"].default_value = intensity
        assert fast.plan["shadows"]
        assert fast.material.surface_render_method == "BLENDED" and not fast.material.use_transparency_overlap
        blended = render.render_pixels(scene)
        kept = skin_shading.apply_skin_material(monkey, "PRE_INTEGRATED", keep_render_passes=True)
        assert kept.material == fast.material and kept.material.surface_render_method == "DITHERED"
        dithered = render.render_pixels(scene)
        assert np.all(np.isfinite(blended))
        assert np.abs(blended - dithered).max() < 1e-4, specular
    # A fully analytic material (no Shader to RGB) stays in the deferred pipeline.
    analytic = skin_shading.apply_skin_material(monkey, "PRE_INTEGRATED", specular="PAPER",
                                                overrides={"shadows": False, "world_light": False})
    assert analytic.material.surface_render_method == "DITHERED"
