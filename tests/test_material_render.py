"""The skin material in renders: Cycles, compositing passes, ray-traced reflections, the physical
specular's world reflections, a .blend rendered where the extension is not installed, and the whole
composition against its numpy twin (skin_shading.core.shading.skin_material)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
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
    render.plain_world(scene, (0.0, 0.0, 0.0))
    return scene


def _camera(bpy, scene, scale=2.4, location=(0, 0, 10), rotation=(0, 0, 0)):
    bpy.ops.object.camera_add(location=location, rotation=rotation)
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = scale
    camera.data.clip_end = 100.0
    scene.camera = camera
    return camera


def _sphere(bpy, location=(0, 0, 0), radius=1.0, albedo=(0.8, 0.6, 0.5, 1.0), roughness=0.5):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, segments=48, ring_count=24, location=location)
    obj = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = albedo
    bsdf.inputs["Roughness"].default_value = roughness
    obj.data.materials.append(material)
    return obj


def _sun(bpy, rotation=(0.0, math.radians(35), 0.0), energy=3.0):
    bpy.ops.object.light_add(type="SUN", rotation=rotation)
    sun = bpy.context.active_object
    sun.data.energy = energy
    return sun


def _render(scene):
    from skin_shading.blender import render

    return render.render_pixels(scene)[..., :3].astype(np.float64)


def _disc(size, scale=2.4, radius=1.0, margin=0.9):
    x = ((np.arange(size) + 0.5) / size * 2 - 1) * scale / 2
    xx, yy = np.meshgrid(x, x)
    return xx**2 + yy**2 < (radius * margin) ** 2


# --- Cycles -------------------------------------------------------------------------------------------


def test_cycles_renders_the_skin_as_bright_as_eevee(bpy_module, scene, addon):
    """A lit sphere at low curvature (1 unit = 1 m): Cycles' Random Walk (Skin) output and the EEVEE output
    agree on mean brightness within 10 %, and neither is black (the previous release rendered black in
    Cycles whenever it read EEVEE's lighting)."""
    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    _sun(bpy)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    assert result.plan["shadows"]  # the plan reads EEVEE's lighting (Shader to RGB)
    eevee = _render(scene)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 32
    scene.cycles.seed = 1
    cycles = _render(scene)
    disc = _disc(SIZE)
    for frame in (eevee, cycles):
        assert frame[disc].mean() > 0.1
    ratio = cycles[disc].mean() / eevee[disc].mean()
    assert ratio == pytest.approx(1.0, abs=0.10), ratio
    principled = result.material.node_tree.nodes["Skin Cycles"]
    assert principled.subsurface_method == "RANDOM_WALK_SKIN"


def test_cycles_scatters_light_past_the_terminator_as_far_as_the_profiles_radius(bpy_module, scene, addon):
    """At skin scale (a sphere of radius 2 mm, lit from the side) the Cycles output carries light past
    the terminator, where a plain diffuse sphere is black, and as much per channel as Cycles' own walk
    predicts for the shipped set-up (docs/cycles.md, "What the product ships"): base colour min(albedo,
    0.9), Radius = the profile's mean scattering distance x 1 / m(base colour), m the walk's mean exit
    distance per unit Radius, so that the walk's light leaves as far from its entry as the profile's.  The
    walk model (``evaluation.cycles_calibration``: Cycles' albedo fit, Skin's radius remap and bounce
    cap, ``mean_exit_distance`` for m and ``sphere_walk_light`` walked in the sphere) is computed here from
    the albedo, not from the node's knot table.  Red's albedo is 1.0, above the clamp: Cycles' Skin remap at
    base colour 1.0 shrinks the mean free path 16 x (docs/cycles.md), so the unclamped albedo renders red
    far below the model; the radius unmapped (the profile's mean distance as Radius, the set-up before)
    renders a tenth of it; Subsurface Weight 0 leaves the band black."""
    from evaluation import cycles_calibration as walk_model
    from skin_shading.blender.surface import MM_PER_UNIT_KEY, group_node
    from skin_shading.core.profile import DEON_SKIN

    bpy = bpy_module
    size, sphere_mm, albedo = 48, 2.0, (1.0, 0.6, 0.5, 1.0)
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=albedo)
    obj[MM_PER_UNIT_KEY] = sphere_mm  # the unit sphere is 2 mm in radius: red's 1.1 mm radius matters
    sun = _sun(bpy, rotation=(0.0, math.radians(90), 0.0), energy=math.pi)  # light along +x
    sun.data.angle = 0.0  # a delta light: a white Lambertian surface facing it has radiance 1
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, profile="DEON")
    # The walk model has no specular layer: at Specular Intensity 0 the Principled BSDF builds none.
    group_node(result.material).inputs["Specular Intensity"].default_value = 0.0
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.filter_width = 0.01  # every sample at the pixel's centre, whose normal is computed below
    cycles.sample_clamp_direct = cycles.sample_clamp_indirect = 0.0
    cycles.samples = 64

    # The band just past the terminator (-0.25 < N.L < 0) and the lit band beside it, from the pixel
    # centres of the orthographic view (the sphere's normal is its position), away from the limb.
    x = ((np.arange(size) + 0.5) / size * 2 - 1) * 2.4 / 2
    xx, yy = np.meshgrid(x, x)
    inner = xx**2 + yy**2 < 0.9
    normals = np.stack([xx, yy, np.sqrt(np.maximum(1.0 - xx**2 - yy**2, 0.0))], axis=-1)
    unlit = inner & (xx > -0.25) & (xx < 0.0)
    lit = inner & (xx > 0.0) & (xx < 0.25)

    # Two seeds far apart in their bits (docs/cycles.md: near seeds correlate): their mean is the
    # measurement, their difference its noise, per pixel, so the standard error of the band's mean.
    frames = []
    for seed in (1000, 31337):
        cycles.seed = seed
        frames.append(_render(scene))
    skin = 0.5 * (frames[0] + frames[1])[unlit].mean(axis=0)
    skin_error = np.sqrt(((frames[0] - frames[1])[unlit] ** 2).sum(axis=0) / 4.0) / unlit.sum()

    # The alternative, rendered: a plain Diffuse BSDF of the same albedo is black past the terminator,
    # and its lit band gives the unit the walk model is in (albedo x N.L; a wrong sun would show here).
    plain = bpy.data.materials.new("Plain Diffuse")
    if bpy.app.version < (5, 0, 0):
        plain.use_nodes = True
    plain.node_tree.nodes.clear()
    diffuse = plain.node_tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = albedo
    output = plain.node_tree.nodes.new("ShaderNodeOutputMaterial")
    plain.node_tree.links.new(diffuse.outputs["BSDF"], output.inputs["Surface"])
    obj.material_slots[0].material = plain
    cycles.samples = 1  # a delta sun on a diffuse surface, sampled at pixel centres: no noise
    reference = _render(scene)
    lambert = np.asarray(albedo[:3]) * xx[lit].mean()
    unit = reference[lit].mean(axis=0) / lambert
    assert unit == pytest.approx(1.0, abs=0.01), unit
    assert np.all(reference[unlit].mean(axis=0) < 1e-6)
    assert np.all(skin > 5 * skin_error), (skin, skin_error)  # light past the terminator, not noise

    predicted, model_error = [], []
    for channel, radius_mm in enumerate(DEON_SKIN.mean_distance_mm()):
        setup = walk_model.Setup("shipped, one channel", base_color=min(albedo[channel], 0.9))
        # m from 20000 flat-surface walks: its Monte Carlo error (< 1 %) is far below the band's.
        mapped_mm = radius_mm / walk_model.mean_exit_distance(setup, walks=20000, seed=17)
        per_pixel, error = walk_model.sphere_walk_light(normals[unlit], (0.0, 0.0, 1.0), (1.0, 0.0, 0.0),
                                                        mapped_mm, sphere_mm, setup, walks=300, seed=3)
        predicted.append(per_pixel.mean())
        model_error.append(error)
    predicted = np.asarray(predicted) * unit
    # Both sides are Monte Carlo estimates of the same walk: within 4 standard errors of their
    # difference (the band's mean, its per-pixel noise averaged over the band's pixels).
    tolerance = 4.0 * np.hypot(skin_error, np.asarray(model_error) * unit)
    print(f"band R G B: Cycles {skin}, model {predicted}, ratio {skin / predicted}, tolerance {tolerance}")
    assert np.all(np.abs(skin - predicted) < tolerance), (skin, predicted, tolerance)
    # Red goes furthest: the band's red is the largest share of its lit neighbour's.
    share = skin / reference[lit].mean(axis=0)
    assert share[0] > share[1] > share[2], share


def test_a_material_from_before_the_clamped_base_color_is_rebuilt_to_it_and_keeps_a_users_link(
        bpy_module, scene, addon):
    """A skin material built by MATERIAL version 4 had the Cycles BSDF's Base Color linked to what fed the
    group's Albedo (the albedo texture, unclamped) and the radius unmapped.  Its stored signature names
    the definitions' versions, so the next sync rebuilds it, and then Base Color reads the group's clamped
    Cycles Base Color (and Radius the mapped radius).  A link of the user's own into Base Color (anything
    but the Albedo's source) stays.  Without ``_drop_mirrored_base_color`` the old texture link would stay
    (reconcile keeps a link into a managed node that no managed node made)."""
    from skin_shading.blender import material as material_module
    from skin_shading.blender import sync

    bpy = bpy_module
    obj = _sphere(bpy)
    _sun(bpy)
    source = obj.data.materials[0]
    texture = source.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = bpy.data.images.new("albedo", 4, 4)
    bsdf = next(n for n in source.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    source.node_tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    material = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene).material
    tree = material.node_tree
    cycles, group = tree.nodes["Skin Cycles"], tree.nodes["Skin Material"]

    def base_source():
        link = cycles.inputs["Base Color"].links[0]
        return link.from_node.name, link.from_socket.name

    assert base_source() == ("Skin Material", "Cycles Base Color")
    assert cycles.inputs["Subsurface Radius"].links[0].from_socket.name == "Subsurface Radius"
    # The version-4 tree: Base Color mirrored from the texture, the signature of version 4's definitions.
    tree.links.new(group.inputs["Albedo"].links[0].from_socket, cycles.inputs["Base Color"])
    key = material_module.SIGNATURE_KEY
    assert "MATERIAL5" in material[key]
    material[key] = material[key].replace("MATERIAL5", "MATERIAL4")
    assert material.name in sync.sync_scene(scene)
    assert base_source() == ("Skin Material", "Cycles Base Color")
    mine = tree.nodes.new("ShaderNodeRGB")
    mine.name = "My Colour"
    tree.links.new(mine.outputs["Color"], cycles.inputs["Base Color"])
    addon.apply_skin_material(obj, None, scene=scene)
    assert base_source() == ("My Colour", "Color")


# --- passes -------------------------------------------------------------------------------------------


@pytest.mark.smoke  # the passes are read another way on 5.x (render.render_passes): every version checks them
def test_aovs_hold_the_skins_diffuse_and_specular(bpy_module, scene, addon):
    """The group's Diffuse and Specular outputs make up the frame; with the AOVs in the view layer the
    plan renders Dithered, and the AOV passes hold them (read from the render on every version: the
    multilayer EXR on 4.x, a compositor File Output node on 5.x).  An AOV Output node fed the wrong
    output, or none, fails it."""
    from skin_shading.blender import material as material_module
    from skin_shading.blender import render
    from skin_shading.blender.surface import group_node

    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    _sun(bpy)
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER")
    material = result.material
    assert material.surface_render_method == "BLENDED"
    combined = _render(scene)
    tree = material.node_tree
    aovs = {node.aov_name: node for node in tree.nodes if node.type == "OUTPUT_AOV"}
    assert sorted(aovs) == sorted(material_module.AOVS)
    parts = {}
    group = group_node(material)
    for name, output_name in (("skin_diffuse", "Diffuse"), ("skin_specular", "Specular")):
        # The group's output itself (not what the AOV node happens to receive), through an Emission.
        probe = tree.nodes.new("ShaderNodeEmission")
        tree.links.new(group.outputs[output_name], probe.inputs["Color"])
        output = tree.nodes["Skin Output EEVEE"]
        kept = output.inputs["Surface"].links[0].from_socket
        tree.links.new(probe.outputs[0], output.inputs["Surface"])
        parts[name] = _render(scene)
        tree.links.new(kept, output.inputs["Surface"])
        tree.nodes.remove(probe)
    disc = _disc(SIZE)
    assert parts["skin_diffuse"][disc].mean() > 0.1 and parts["skin_specular"][disc].max() > 0.01
    assert np.abs(parts["skin_diffuse"] + parts["skin_specular"] - combined)[disc].max() < 2e-3
    assert bpy.ops.skin_shading.add_aovs() == {"FINISHED"}
    assert [a.name for a in bpy.context.view_layer.aovs] == list(material_module.AOVS)
    # Blended surfaces write no passes: with the AOVs asked for, the plan renders Dithered, and says so.
    assert material.surface_render_method == "DITHERED"
    reason = material["skin_shading_plan"]
    assert "AOV skin_diffuse" in reason and "write no passes" in reason
    passes = render.render_passes(scene, ["Combined", *material_module.AOVS])
    assert sorted(passes) == sorted(["Combined", *material_module.AOVS]), sorted(passes)
    # The EEVEE output is an Emission here (paper specular), so Dithered renders Blended's pixels: the
    # passes agree with the Emission frames as closely as those agree with each other (2e-3, above).
    assert np.abs(passes["Combined"][..., :3] - combined)[disc].max() < 2e-3
    for name in material_module.AOVS:
        assert np.abs(passes[name][..., :3] - parts[name])[disc].max() < 2e-3, name


# --- ray-traced reflections ---------------------------------------------------------------------------


def _mirror_scene(bpy, scene):
    """A sphere over a mirror floor under a grey world, seen from above at a low angle: the bottom of the
    frame is the floor, where the sphere's reflection replaces the world's."""
    from skin_shading.blender import render

    # Four samples, not one: EEVEE's screen-space tracing reflects the radiance of the previous sample.
    # 5.2 traces no screen-space reflection at all in a render's first sample (the mirror shows only the
    # world there: a 1-sample frame is the same with and without the sphere); 4.2 and 5.0 find the
    # sphere in the first sample but reflect it black, with no radiance yet.  From the second sample on
    # every version reflects the sphere's own radiance.
    render.configure_eevee(scene, 64, 64, 4, fast=False)
    render.plain_world(scene, (0.1, 0.1, 0.1))
    scene.eevee.use_raytracing = True
    _camera(bpy, scene, scale=6.0, location=(0, -8, 4), rotation=(math.radians(65), 0, 0))
    bpy.ops.mesh.primitive_plane_add(size=20.0, location=(0, 0, -1.0))
    floor = bpy.context.active_object
    floor.name = "Mirror"
    mirror = bpy.data.materials.new("Mirror")
    if bpy.app.version < (5, 0, 0):
        mirror.use_nodes = True
    bsdf = next(n for n in mirror.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.9, 0.9, 0.9, 1.0)  # a metal's colour is its reflectance
    bsdf.inputs["Metallic"].default_value = 1.0
    bsdf.inputs["Roughness"].default_value = 0.02
    floor.data.materials.append(mirror)
    obj = _sphere(bpy, location=(0, 0, 0.2))
    _sun(bpy, rotation=(math.radians(80), 0, 0))  # from the camera's side, low: the underside is lit
    bpy.context.view_layer.objects.active = obj
    return obj


def test_skin_shows_in_ray_traced_reflections(bpy_module, scene, addon):
    """With ray tracing on and a mirror in view the plan renders Dithered (a Blended surface is missing
    from EEVEE's reflections, as the previous release's was): the mirror shows the skin where it shows a
    Principled sphere; forced Blended, the floor there reads as bare floor."""
    bpy = bpy_module
    obj = _mirror_scene(bpy, scene)
    principled = _render(scene)
    obj.hide_render = True
    bare = _render(scene)
    obj.hide_render = False
    reflection = np.zeros(principled.shape[:2], dtype=bool)
    reflection[:12] = np.abs(principled - bare)[:12].sum(axis=-1) > 0.02  # the floor, at the bottom
    assert reflection.sum() > 20
    # The paper's specular, which alone would render Blended (the physical lobes render Dithered anyway).
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER")
    assert result.plan["dithered"] and "Mirror" in result.plan.effects["dithered"].reason
    assert result.material.surface_render_method == "DITHERED"
    skin = _render(scene)
    change = lambda frame: np.abs(frame - bare)[reflection].sum(axis=-1).mean()  # noqa: E731
    assert change(skin) > 0.7 * change(principled)
    addon.apply_skin_material(obj, None, scene=scene, overrides={"dithered": False})
    assert obj.active_material.surface_render_method == "BLENDED"
    assert change(_render(scene)) < 0.2 * change(principled)
    scene.eevee.use_raytracing = False  # no ray tracing: the fast method again
    assert not addon.apply_skin_material(obj, None, scene=scene, overrides={}).plan["dithered"]


# --- specular -----------------------------------------------------------------------------------------


def test_physical_specular_reflects_the_world_and_the_papers_does_not(bpy_module, scene, addon):
    """No lamp, a bright world, black albedo: what shows is the specular alone.  The paper's Blinn-Phong
    comes from the lights only (black); the physical lobes reflect the world, brightest at grazing
    angles (Fresnel)."""
    from skin_shading.blender import render

    bpy = bpy_module
    render.plain_world(scene, (1.0, 1.0, 1.0))
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=(0.0, 0.0, 0.0, 1.0))
    disc = _disc(SIZE)
    centre = _disc(SIZE, margin=0.3)
    rim = disc & ~_disc(SIZE, margin=0.75)
    paper = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER")
    assert paper.plan["world_light"]
    black = _render(scene)
    assert black[disc].max() < 2e-3
    addon.apply_skin_material(obj, None, scene=scene, specular="PHYSICAL")
    shiny = _render(scene)
    assert 0.01 < shiny[centre].mean() < 0.08  # about skin's F0 of 0.028 of a white world
    assert shiny[rim].mean() > 1.5 * shiny[centre].mean()


def _specular_scene(bpy, scene, size, world):
    from skin_shading.blender import render

    render.configure_eevee(scene, size, size, 1)
    render.plain_world(scene, (world,) * 3)
    _camera(bpy, scene)
    return _sphere(bpy, albedo=(0.0, 0.0, 0.0, 1.0))


def test_the_physical_specular_computed_in_the_material_matches_eevees_lobes(bpy_module, scene, addon):
    """Black skin, so only the specular shows: the lobes the material computes (the default where the
    scene allows: a sun, a uniform world) against EEVEE's own BSDF lobes (``bsdf_specular`` forced on),
    the independent reference.  Under a sun (black world) the highlight's peak and its total within 10 %
    and no pixel off by more than 10 % of the peak; under a white world (no lamp) the reflection's mean
    over the disc within 10 %.  alpha = roughness instead of roughness^2, the Fresnel at N.V instead of
    V.H, or no world reflection fail this (tried)."""
    bpy = bpy_module
    obj = _specular_scene(bpy, scene, 64, 0.0)
    _sun(bpy, rotation=(math.radians(-25), math.radians(30), 0.0), energy=3.0)
    computed = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    assert not computed.plan["bsdf_specular"] and computed.material.surface_render_method == "BLENDED"
    ours = _render(scene)[..., 0]
    lobes = addon.apply_skin_material(obj, None, scene=scene, overrides={"bsdf_specular": True})
    assert lobes.plan["bsdf_specular"] and lobes.material.surface_render_method == "DITHERED"
    eevee = _render(scene)[..., 0]
    disc = _disc(64, margin=0.97)
    peak = eevee[disc].max()
    print("sun: peak", ours[disc].max(), peak, "total", ours[disc].sum(), eevee[disc].sum(),
          "max diff", np.abs(ours - eevee)[disc].max())
    assert peak > 0.05
    assert ours[disc].max() == pytest.approx(peak, rel=0.1)
    assert ours[disc].sum() == pytest.approx(eevee[disc].sum(), rel=0.1)
    assert np.abs(ours - eevee)[disc].max() <= 0.1 * peak
    bpy.data.objects.remove(bpy.data.objects["Sun"])
    from skin_shading.blender import render

    render.plain_world(scene, (1.0, 1.0, 1.0))
    world = addon.apply_skin_material(obj, None, scene=scene, overrides={})
    assert not world.plan["bsdf_specular"]
    ours = _render(scene)[..., 0]
    addon.apply_skin_material(obj, None, scene=scene, overrides={"bsdf_specular": True})
    eevee = _render(scene)[..., 0]
    inside = _disc(64, margin=0.9)
    print("world: mean", ours[inside].mean(), eevee[inside].mean())
    assert ours[inside].mean() == pytest.approx(eevee[inside].mean(), rel=0.1)


def test_the_physical_specular_computed_in_the_material_matches_numpy(bpy_module, scene, addon):
    """A sun 8 degrees wide and a point light with a radius, both casting shadows, a grey world, both lobes
    (Lobe Split 0.5): the material's EEVEE output against ``shading.skin_material`` with
    ``bsdf_specular=False`` fed EEVEE's own geometry and Lambert lighting, <= 1e-3 a pixel.  The twin
    without the lights' widening or without the world's reflection must miss by more than twice that."""
    from skin_shading.core import shading

    bpy = bpy_module
    obj, sun = _composition_scene(bpy, scene, 0.2, (0.5, 0.35, 0.3, 1.0), (math.radians(-20), math.radians(40), 0.0), 1.0)
    bpy.ops.object.light_add(type="POINT", location=(-2.0, 1.0, 2.5))
    point = bpy.context.active_object
    point.data.energy = 60.0
    point.data.shadow_soft_size = 0.3
    bpy.context.view_layer.objects.active = obj
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, curvature_per_mm=0.2)
    assert not result.plan["bsdf_specular"] and result.plan["world_light"] and result.plan["shadows"]
    result.material.node_tree.nodes["Skin Material"].inputs["Lobe Split"].default_value = 0.5
    skin = _render(scene)
    position, normal, view, lambert, lut = _eevee_inputs(bpy, scene, obj)
    (sun_l, sun_r, _), (point_l, point_r, _) = _lights_at([sun, point], position)
    distance = np.linalg.norm(np.array(point.matrix_world.col[3][:3]) - position, axis=-1)
    inside = _disc(48, margin=0.97)
    errors = {}
    for name, widened, world in (("intact", True, True), ("no widening", False, True), ("no world", True, False)):
        lights = [(sun_l, sun_r, True, {"angular_radius": sun.data.angle / 2 if widened else 0.0}),
                  (point_l, point_r, True, {"angular_radius": 0.3 / distance if widened else 0.0})]
        expected = shading.skin_material(
            lights, albedo=(0.5, 0.35, 0.3), normal=normal, smooth_normal=normal, view=view, lut=lut,
            curvature_per_mm=0.2, eevee_lighting=lambert, shadows=True, specular="PHYSICAL", bsdf_specular=False,
            lobe_split=0.5, world_color=(0.2, 0.2, 0.2) if world else None)["final"]
        errors[name] = np.abs(skin - expected)[inside].max()
    print("physical specular max errors:", errors)
    assert errors["intact"] <= 1e-3, errors
    assert errors["no widening"] > 2e-3 and errors["no world"] > 2e-3, errors


# --- a file without the extension --------------------------------------------------------------------


_FARM = textwrap.dedent('''
    import math, os, sys
    import bpy
    import numpy as np
    assert "skin_shading" not in sys.modules
    bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
    scene = bpy.context.scene
    assert not hasattr(bpy.types.Material, "skin_shading")  # the extension is not there
    def frame(path):
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        image = bpy.data.images.load(path, check_existing=False)
        pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels
    np.save(sys.argv[2], frame(sys.argv[2] + ".exr"))
    sun = bpy.data.objects["Sun"]
    sun.rotation_euler = (0.0, math.radians(-60), 0.0)
    bpy.context.view_layer.update()
    np.save(sys.argv[3], frame(sys.argv[3] + ".exr"))
    os._exit(0)
''')


def test_a_blend_renders_the_same_without_the_extension(bpy_module, scene, addon, tmp_path):
    """Render farms often lack add-ons: the saved file renders the same pixels in a Blender that never
    loaded the extension, and the lights still drive the shading (drivers without Python)."""
    bpy = bpy_module
    _camera(bpy, scene)
    obj = _sphere(bpy)
    sun = _sun(bpy)
    sun.name = "Sun"
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    _group = result.material.node_tree.nodes["Skin Material"]
    _group.inputs["Scatter Scale"].default_value = 2.0  # a live control: saved as a value
    here = _render(scene).astype(np.float32)
    path = tmp_path / "farm.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    script = tmp_path / "farm.py"
    script.write_text(_FARM)
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER")}
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "user")
    env["PYTHONPATH"] = ""  # the checkout is not importable there
    proc = subprocess.run([sys.executable, str(script), str(path), str(tmp_path / "a.npy"), str(tmp_path / "b.npy")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    there = np.load(tmp_path / "a.npy").reshape(SIZE, SIZE, 4)[..., :3]
    moved = np.load(tmp_path / "b.npy").reshape(SIZE, SIZE, 4)[..., :3]
    assert np.abs(there - here).max() < 1e-3
    assert np.abs(moved - there).max() > 0.1


# --- the whole composition against numpy -------------------------------------------------------------


def _emit(bpy, obj, build):
    """Give ``obj`` an Emission material whose colour ``build(tree)`` makes; returns it."""
    material = bpy.data.materials.new("probe")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    tree.links.new(build(tree), emission.inputs["Color"])
    obj.material_slots[0].material = material
    return material


def _vector(bpy, scene, obj, make):
    """EEVEE's own per-pixel value of the vector ``make(tree)`` returns.  The film holds half floats
    (relative precision 2^-11), so each sign is rendered on its own, as a non-negative value: max(v, 0)
    and max(-v, 0)."""
    parts = []
    for sign in (1.0, -1.0):
        def build(tree, sign=sign):
            scale = tree.nodes.new("ShaderNodeVectorMath")
            scale.operation = "SCALE"
            tree.links.new(make(tree), scale.inputs[0])
            scale.inputs["Scale"].default_value = sign
            positive = tree.nodes.new("ShaderNodeVectorMath")
            positive.operation = "MAXIMUM"
            tree.links.new(scale.outputs["Vector"], positive.inputs[0])
            positive.inputs[1].default_value = (0.0, 0.0, 0.0)
            return positive.outputs["Vector"]

        _emit(bpy, obj, build)
        parts.append(_render(scene))
    return parts[0] - parts[1]


def _geometry(bpy, scene, obj, output):
    """EEVEE's own per-pixel position or normal (Geometry ``output``)."""
    return _vector(bpy, scene, obj, lambda tree: tree.nodes.new("ShaderNodeNewGeometry").outputs[output])


def _lambert(bpy, scene, obj, normal=None):
    """S: EEVEE's lighting of a white Diffuse BSDF, with the smooth normal or the one ``normal(tree)`` gives
    (the material's Lambert normal)."""
    material = bpy.data.materials.new("white diffuse")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1, 1, 1, 1)
    if normal is not None:
        tree.links.new(normal(tree), diffuse.inputs["Normal"])
    to_rgb = tree.nodes.new("ShaderNodeShaderToRGB")
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(diffuse.outputs[0], to_rgb.inputs[0])
    tree.links.new(to_rgb.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs[0], output.inputs["Surface"])
    material.surface_render_method = "BLENDED"
    material.use_transparency_overlap = False
    obj.material_slots[0].material = material
    return _render(scene)


def _composition_scene(bpy, scene, world, albedo, sun_rotation, sun_energy):
    """A 48² frame of a sphere of ``albedo`` in a grey world under a sun 8 degrees wide: (sphere, sun)."""
    from skin_shading.blender import render

    render.configure_eevee(scene, 48, 48, 1)
    render.plain_world(scene, (world,) * 3)
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=albedo)
    sun = _sun(bpy, rotation=sun_rotation, energy=sun_energy)
    sun.data.angle = math.radians(8)
    return obj, sun


def _eevee_inputs(bpy, scene, obj):
    """What the numpy twin is fed, from EEVEE itself: (position, normal, view (orthographic, down -Z),
    S (its Lambert lighting), the default 256² LUT)."""
    from skin_shading.core import lut as lut_core

    position = _geometry(bpy, scene, obj, "Position")
    normal = _geometry(bpy, scene, obj, "Normal")
    view = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    return position, normal, view, _lambert(bpy, scene, obj), lut


#: The radiance a white Lambertian surface reflects per unit of colour x power, from the units Blender's
#: API documents (bpy.types.*Light.energy), not from the add-on: a Lambertian surface of albedo 1 under
#: irradiance E reflects the radiance E / pi.
#: - SUN: "Sunlight strength in watts per meter squared (W/m²)", the irradiance E on a surface facing it.
#: - POINT: "Light energy emitted over the entire area of the light in all directions, in units of radiant
#:   power (W)": P over 4 pi sr, the intensity P / (4 pi) W/sr and E = P / (4 pi d²) at distance d.
#: - SPOT: "The energy this light would emit over its entire area if it wasn't limited by the spot angle":
#:   inside the cone, the point light's P / (4 pi d²).
#: - AREA: P emitted over the area A in all directions of one side, a Lambertian emitter: radiance
#:   P / (pi A), intensity along its axis P / pi, E = P / (pi d²) on the axis at d (A << d²).
#: Per unit of d⁻² for the lights at a distance.
DOCUMENTED_RADIANCE = {"SUN": 1.0 / math.pi, "POINT": 1.0 / (4.0 * math.pi) / math.pi,
                       "SPOT": 1.0 / (4.0 * math.pi) / math.pi, "AREA": 1.0 / math.pi / math.pi}


def _lights_at(lights, position):
    out = []
    for ob in lights:
        data = ob.data
        color = np.array(data.color) * data.energy * DOCUMENTED_RADIANCE[data.type]
        if data.type == "SUN":
            axis = np.array(ob.matrix_world.col[2][:3])
            out.append((np.broadcast_to(axis, position.shape), np.broadcast_to(color, position.shape), True))
        else:
            to_light = np.array(ob.matrix_world.col[3][:3]) - position
            d2 = np.sum(to_light**2, axis=-1, keepdims=True)
            out.append((to_light / np.sqrt(d2), color / d2, bool(data.use_shadow)))
    return out


def test_the_light_units_are_blenders_documented_ones(bpy_module, scene, addon):
    """The constant that turns a light's colour x power into radiance (``lights.RADIANCE_CONSTANT``, read
    by the material's drivers and the light selection) is the one Blender's documented units give
    (``DOCUMENTED_RADIANCE``) for every light type, and EEVEE renders a white Diffuse BSDF plane under a
    sun, a point and a spot light as those units say, per pixel (cosine and distance falloff included).
    A constant 10 % off fails (tried)."""
    from skin_shading.blender import lights as lights_module
    from skin_shading.blender import render

    bpy = bpy_module
    assert set(lights_module.RADIANCE_CONSTANT) == set(DOCUMENTED_RADIANCE)
    for kind, constant in lights_module.RADIANCE_CONSTANT.items():
        assert constant == pytest.approx(DOCUMENTED_RADIANCE[kind], rel=1e-12), kind

    size, height = 16, 2.0
    render.configure_eevee(scene, size, size, 1)
    _camera(bpy, scene, scale=2.0)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    white = bpy.data.materials.new("white diffuse")
    if bpy.app.version < (5, 0, 0):
        white.use_nodes = True
    tree = white.node_tree
    tree.nodes.clear()
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    tree.links.new(diffuse.outputs[0], tree.nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    plane.data.materials.append(white)
    # The sun straight down, the point and spot light straight above the plane's centre (the spot pointing
    # down, its cone wider than the plane's corners, 35 degrees off its axis).
    sun = _light(bpy, "SUN", energy=1.2, shadow=False)
    sun.data.angle = 0.0
    point = _light(bpy, "POINT", location=(0.0, 0.0, height), energy=60.0, shadow=False)
    spot = _light(bpy, "SPOT", location=(0.0, 0.0, height), energy=60.0, shadow=False)
    spot.data.spot_size, spot.data.spot_blend = math.radians(150), 0.0
    x = (np.arange(size) + 0.5) / size * 2 - 1  # pixel centres on the plane (symmetric: no row order)
    xx, yy = np.meshgrid(x, x)
    d2 = xx**2 + yy**2 + height**2
    # E at each pixel: the sun's strength; the point and spot light's intensity P / (4 pi) x cos / d².
    point_irradiance = point.data.energy / (4 * math.pi) * (height / np.sqrt(d2)) / d2
    irradiance = {sun.name: np.full_like(xx, sun.data.energy), point.name: point_irradiance,
                  spot.name: spot.data.energy / point.data.energy * point_irradiance}
    # The sun's frame is exact to the film's half floats (relative rounding 2^-12, 2.4e-4): 1e-3.  EEVEE
    # lights with a point or spot light as a small sphere through its LTC tables, an approximation: 0.8 %
    # under the documented value at the centre, 1.9 % at the corners (bpy 5.2.4 and 4.2.23), where Cycles,
    # which integrates exactly, agrees within its noise at 16 samples.  5 % for them: above that
    # approximation, half the smallest wrong constant this must catch (x 1.1; a unit mistake: pi or 4).
    tolerance = {"SUN": 1e-3, "POINT": 5e-2, "SPOT": 5e-2}
    lamps = (sun, point, spot)
    errors = {}
    for lamp in lamps:
        for other in lamps:
            other.hide_render = other is not lamp
        radiance = irradiance[lamp.name] / math.pi  # a white Lambertian surface's, Blender's convention
        errors[lamp.data.type] = np.abs(_render(scene) / radiance[..., None] - 1.0).max()
    print("white Lambertian radiance against the documented units, max relative error:", errors)
    for kind, error in errors.items():
        assert error < tolerance[kind], (kind, errors)


def test_the_whole_composition_matches_numpy(bpy_module, scene, addon):
    """A sphere under a shadow-casting sun and an unshadowed point light, an occluder's shadow on it and a
    grey world: the material's EEVEE output against ``shading.skin_material`` fed with EEVEE's own
    geometry and Lambert lighting, at <= 1e-3 per pixel.  The same comparison with the LUT replaced by
    saturate(N.L), or the shadow LUT by the plain visibility, must fail (checked by doing it)."""
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    bpy = bpy_module
    # Lights that keep the frame below 0.5, where the half-float film rounds to 1.2e-4 or better.
    obj, sun = _composition_scene(bpy, scene, 0.05, (0.8, 0.6, 0.5, 1.0), (math.radians(-20), math.radians(55), 0.0), 1.2)
    scene.eevee.shadow_ray_count = 4  # fractional shadows in each sample: the penumbra LUT acts
    bpy.ops.object.light_add(type="POINT", location=(-2.0, 1.0, 2.0))
    point = bpy.context.active_object
    point.data.energy = 70.0
    point.data.use_shadow = False
    point.data.shadow_soft_size = 0.0
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.4, 0.0, 1.6))  # casts a shadow on the sphere
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4)
    skin_material = result.material
    assert result.plan["shadows"] and result.plan["shadow_scatter"] and result.plan["world_light"]
    group = skin_material.node_tree.nodes["Skin Material"]
    group.inputs["Penumbra Width"].default_value = 4.0
    skin = _render(scene)
    position = _geometry(bpy, scene, obj, "Position")
    normal = _geometry(bpy, scene, obj, "Normal")
    view = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)  # orthographic, looking down -Z
    lambert = _lambert(bpy, scene, obj)
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    shadow_axes = lut_core.ShadowLutAxes()
    shadow_table = lut_core.generate_shadow_lut(shadow_axes)
    flat = lut_core.Lut(np.broadcast_to(lut.data[0], lut.data.shape).copy(), lut.axes)  # saturate(N.L) in every row
    plain = np.broadcast_to(np.linspace(0, 1, shadow_axes.width)[None, :, None], shadow_table.shape)  # S(s, w) = s
    inside = _disc(48, margin=0.97)
    errors = {}
    for name, table, shadows in (("intact", lut, shadow_table), ("no pre-integration", flat, shadow_table),
                                 ("no shadow-edge scattering", lut, plain)):
        expected = shading.skin_material(
            _lights_at([sun, point], position), albedo=(0.8, 0.6, 0.5), normal=normal, smooth_normal=normal,
            view=view, lut=table, curvature_per_mm=0.4, eevee_lighting=lambert, shadows=True,
            shadow_lut=(shadows, shadow_axes), penumbra_mm=4.0, specular="PAPER")["final"]
        errors[name] = np.abs(skin - expected)[inside].max()
    print("composition max errors:", errors)
    assert errors["intact"] <= 1e-3, errors
    # Each break must show beyond the tolerance the intact material passes at: the LUT's by ten times it
    # (0.059 measured), the shadow LUT's by twice (0.0061-0.0063 measured: the 4 mm penumbra is narrow),
    # as docs/hard_cases.md states.
    assert errors["no pre-integration"] > 1e-2 and errors["no shadow-edge scattering"] > 2e-3, errors


def test_scatter_scale_is_the_profile_widened_across_a_shadow_edge(bpy_module, scene, addon):
    """Scatter Scale k claims to be exact: the profile k times wider.  A sphere under a sun 15 degrees wide
    whose occluder casts a soft shadow edge across the lit skin, at k = 4: the material against the twin at
    scale 1 fed the diffusion LUT and the penumbra LUT generated for ``profile.scaled(d'Eon, 4)`` (the tables
    a 4x wider profile has; nothing of the graph's division), at the material's own curvature and penumbra
    width, <= 1e-3 a pixel.  The twins of a material whose penumbra lookup, or LUT lookup, ignores k (the
    shipped profile's table at the unscaled width, or curvature) must miss by more than 4e-3 and 1e-2."""
    from skin_shading.core import lut as lut_core
    from skin_shading.core import profile as profile_core
    from skin_shading.core import shading

    bpy = bpy_module
    k, curvature, penumbra = 4.0, 0.2, 8.0  # the LUT row at k x 0.2 = 0.8 / mm and a penumbra 8 / 4 = 2 mm,
    # where the red shadow ramp of the two widths differs most (by 0.024 in the shadow value)
    obj, sun = _composition_scene(bpy, scene, 0.0, (0.8, 0.6, 0.5, 1.0), (math.radians(-20), math.radians(55), 0.0), 2.0)
    sun.data.angle = math.radians(15)  # a penumbra several pixels wide
    scene.eevee.shadow_ray_count = 4  # fractional shadows in each sample: the penumbra LUT acts
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.4, 0.0, 1.6))  # its shadow's edge crosses the lit side
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=curvature)
    assert result.plan["shadows"] and result.plan["shadow_scatter"]
    group = result.material.node_tree.nodes["Skin Material"]
    group.inputs["Scatter Scale"].default_value = k
    group.inputs["Penumbra Width"].default_value = penumbra
    skin = _render(scene)
    normal = _geometry(bpy, scene, obj, "Normal")
    view = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)  # orthographic, looking down -Z
    lambert = _lambert(bpy, scene, obj)
    shipped, wider = profile_core.DEON_SKIN, profile_core.scaled(profile_core.DEON_SKIN, k)
    shadow_axes = lut_core.ShadowLutAxes()

    def tables(profile):
        return (lut_core.Lut(lut_core.generate(256, 256, profile=profile).data, lut_core.LutAxes(256, 256, 1.0)),
                (lut_core.generate_shadow_lut(shadow_axes, profile=profile), shadow_axes))

    (wide_lut, wide_shadow), (lut, shadow) = tables(wider), tables(shipped)
    inside = _disc(48, margin=0.97)
    errors = {}
    for name, table, shadow_table in (("intact", wide_lut, wide_shadow), ("penumbra ignores k", wide_lut, shadow),
                                      ("LUT ignores k", lut, wide_shadow)):
        expected = shading.skin_material(
            _lights_at([sun], normal), albedo=(0.8, 0.6, 0.5), normal=normal, smooth_normal=normal, view=view,
            lut=table, curvature_per_mm=curvature, eevee_lighting=lambert, shadows=True, shadow_lut=shadow_table,
            penumbra_mm=penumbra, specular="PAPER")["final"]
        errors[name] = np.abs(skin - expected)[inside].max()
    print("Scatter Scale across a shadow edge, max errors:", errors)
    # 1e-3: the whole material's bound against its twin (half-float film, EEVEE's own geometry); the two
    # tables of the wider profile and of the shipped one read at k x the curvature, width / k differ by
    # 4e-5 at most (bilinear on different grids: the penumbra LUT's rows are 1.16 x apart).
    assert errors["intact"] <= 1e-3, errors
    # Reading the penumbra LUT at 8 mm instead of 2 mm changes the red shadow value by at most 0.024, times
    # the sun's 2 / pi, D and the albedo's 0.8 in the penumbra: under 1e-2 in a frame kept below 0.5 for the
    # half-float film (measured 6.8e-3).  4e-3 is four times the tolerance.
    assert errors["penumbra ignores k"] > 4e-3 and errors["LUT ignores k"] > 1e-2, errors


def _light(bpy, kind, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), energy=1.0, shadow=True):
    bpy.ops.object.light_add(type=kind, location=location, rotation=rotation)
    ob = bpy.context.active_object
    ob.data.energy = energy
    ob.data.use_shadow = shadow
    if kind != "SUN":
        ob.data.shadow_soft_size = 0.0
    else:
        ob.data.angle = math.radians(1)
    return ob


def _influence(lights, entries, scattered):
    """The twin's per-light extras: the lights' diffuse and specular factors, and which scatter."""
    return [(*entry, {"diffuse_factor": ob.data.diffuse_factor, "specular_factor": ob.data.specular_factor,
                      "scatter": ob.name in scattered})
            for ob, entry in zip(lights, entries)]


def test_visibility_holds_every_light_eevee_renders(bpy_module, scene, addon):
    """Three lights: a shadowed sun (Scatter Only: the one that scatters, with Influence factors), an
    unshadowed point light at half diffuse and a shadowed spot, both lit by EEVEE's diffuse only; an
    occluder shadows the sun.  The material matches its numpy twin at <= 1e-3; the twin fails when the
    visibility leaves out the lights that do not scatter (the previous release: S held them, the sum did
    not) or ignores the diffuse factor."""
    from skin_shading.blender import render
    from skin_shading.core import shading

    bpy = bpy_module
    render.configure_eevee(scene, 48, 48, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=(0.8, 0.6, 0.5, 1.0))
    sun = _light(bpy, "SUN", rotation=(math.radians(-20), math.radians(50), 0.0), energy=1.0)
    sun.data.diffuse_factor, sun.data.specular_factor = 0.8, 1.5
    point = _light(bpy, "POINT", location=(-2.0, 1.0, 2.0), energy=40.0, shadow=False)
    point.data.diffuse_factor = 0.5
    spot = _light(bpy, "SPOT", location=(0.5, -2.5, 2.5), energy=60.0)
    spot.rotation_euler = (math.radians(45), 0.0, 0.0)
    spot.data.spot_size = math.radians(120)
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.4, 0.0, 1.6))  # shadows the sun on the sphere
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4,
                                       light=sun)
    assert result.plan["shadows"] and not result.plan["world_light"]
    assert {ob.name for ob in result.lights} == {sun.name, point.name, spot.name}
    skin = _render(scene)
    position, normal, view, lambert, lut = _eevee_inputs(bpy, scene, obj)
    lights = [sun, point, spot]
    entries = _lights_at(lights, position)
    inside = _disc(48, margin=0.97)

    def twin(light_entries):
        return shading.skin_material(light_entries, albedo=(0.8, 0.6, 0.5), normal=normal, smooth_normal=normal,
                                     view=view, lut=lut, curvature_per_mm=0.4, eevee_lighting=lambert, shadows=True,
                                     specular="PAPER")["final"]

    errors = {
        "intact": np.abs(skin - twin(_influence(lights, entries, {sun.name}))).max(where=inside[..., None],
                                                                                 initial=0.0),
        "sum of the scattered lights only": np.abs(skin - twin(_influence(lights[:1], entries[:1], {sun.name})))
        .max(where=inside[..., None], initial=0.0),
        "no diffuse factor": np.abs(skin - twin([(*e[:3], {**e[3], "diffuse_factor": 1.0})
                                                  for e in _influence(lights, entries, {sun.name})]))
        .max(where=inside[..., None], initial=0.0),
    }
    print("three-light visibility errors:", errors)
    assert errors["intact"] <= 1e-3, errors
    assert errors["sum of the scattered lights only"] > 2e-3 and errors["no diffuse factor"] > 2e-3, errors


def test_one_visibility_for_two_lights_stays_within_the_scattering_it_corrects(bpy_module, scene, addon):
    """Two suns, one occluded over part of the sphere and one not.  EEVEE gives no light's own visibility,
    so one estimate serves both; the ideal uses each light's own (from a render with that light alone).
    Measured: the material's error against that ideal, in the occluded sun's shadow, is smaller than what
    the skin's scattering adds there (the ideal against EEVEE's Lambert lighting): S is exact, and only the
    scattering's correction uses the shared estimate."""
    from skin_shading.blender import render
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    bpy = bpy_module
    render.configure_eevee(scene, 48, 48, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=(0.8, 0.6, 0.5, 1.0))
    occluded = _light(bpy, "SUN", rotation=(math.radians(-20), math.radians(50), 0.0), energy=1.0)
    free = _light(bpy, "SUN", rotation=(math.radians(30), math.radians(-40), 0.0), energy=0.8)
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(1.4, 0.0, 1.6))
    bpy.context.active_object.visible_camera = False
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4)
    assert result.plan["shadows"]
    skin = _render(scene)
    normal = _geometry(bpy, scene, obj, "Normal")
    view = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)
    lambert = _lambert(bpy, scene, obj)
    alone = {}
    for ob, other in ((occluded, free), (free, occluded)):
        other.hide_render = True
        alone[ob.name] = _render(scene)
        other.hide_render = False
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    entries = dict(zip((occluded.name, free.name), _lights_at([occluded, free], normal)))
    kwargs = dict(albedo=(0.8, 0.6, 0.5), normal=normal, smooth_normal=normal, view=view, lut=lut,
                  curvature_per_mm=0.4, shadows=True, specular="PAPER")
    shared = shading.skin_material(list(entries.values()), eevee_lighting=lambert, **kwargs)["final"]
    ideal = sum(shading.skin_material([entries[name]], eevee_lighting=alone[name], **kwargs)["final"]
                for name in entries)
    inside = _disc(48, margin=0.97)
    cos_occluded = np.sum(normal * np.asarray(occluded.matrix_world.col[2][:3]), axis=-1)
    lit_fraction = np.mean(alone[occluded.name], axis=-1) / np.maximum(
        np.mean(entries[occluded.name][1], axis=-1) * np.maximum(cos_occluded, 0.0), 1e-9)
    shadow = inside & (cos_occluded > 0.3) & (lit_fraction < 0.05)  # the occluded sun's cast shadow
    assert shadow.sum() > 30
    assert np.abs(skin - shared)[inside].max() <= 1e-3
    albedo = np.asarray((0.8, 0.6, 0.5))
    error = np.abs(skin - ideal)[shadow]
    scattering = np.abs(ideal - lambert * albedo)[shadow]
    print(f"two lights, one occluded: shared visibility vs per-light ideal in its shadow: max {error.max():.4f}, "
          f"mean {error.mean():.4f}; what the scattering adds there: max {scattering.max():.4f}, "
          f"mean {scattering.mean():.4f}")
    assert error.mean() < scattering.mean()


def test_the_lights_are_those_a_render_holds(bpy_module, scene, addon):
    """The material counts the lights a final render shows: one hidden in the viewport (eye or monitor
    icon) still renders and is counted, with a note, and the frame is the same as with it shown; lights
    disabled in renders, in a collection disabled in renders or excluded from the view layer are not;
    a light linked away counts only where EEVEE honours light linking (4.3+)."""
    from skin_shading.blender import lights as lights_module
    from skin_shading.blender import render

    bpy = bpy_module
    render.configure_eevee(scene, 32, 32, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    _camera(bpy, scene)
    obj = _sphere(bpy)
    key = _light(bpy, "SUN", rotation=(0.0, math.radians(35), 0.0), energy=1.0)
    fill = _light(bpy, "SUN", rotation=(0.0, math.radians(-50), 0.0), energy=0.6)
    off = _light(bpy, "POINT", location=(0, 0, 3), energy=50.0)
    off.hide_render = True
    hidden_collection = bpy.data.collections.new("Hidden in renders")
    scene.collection.children.link(hidden_collection)
    hidden_collection.hide_render = True
    in_hidden = _light(bpy, "POINT", location=(0, 2, 3), energy=50.0)
    excluded_collection = bpy.data.collections.new("Excluded")
    scene.collection.children.link(excluded_collection)
    in_excluded = _light(bpy, "POINT", location=(0, -2, 3), energy=50.0)
    for ob, collection in ((in_hidden, hidden_collection), (in_excluded, excluded_collection)):
        for c in list(ob.users_collection):
            c.objects.unlink(ob)
        collection.objects.link(ob)
    bpy.context.view_layer.layer_collection.children[excluded_collection.name].exclude = True
    linked = _light(bpy, "SUN", rotation=(math.radians(40), 0.0, 0.0), energy=0.5)
    receivers = bpy.data.collections.new("Receivers")
    receivers.objects.link(key)  # any object but the sphere: the sphere receives nothing from it
    linked.light_linking.receiver_collection = receivers
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()

    counted = {ob.name for ob in lights_module.lights_reaching(scene, obj)}
    expected = {key.name, fill.name} | (set() if lights_module.eevee_links_lights() else {linked.name})
    assert counted == expected
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4)
    shown = _render(scene)
    fill.hide_set(True)
    key.hide_viewport = True
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4)
    assert {ob.name for ob in result.lights} == expected
    assert any("hidden in the viewport" in note and fill.name in note and key.name in note for note in result.notes)
    assert np.abs(_render(scene) - shown).max() <= 1e-4


def _bump_image(bpy, size=64):
    """A tangent-space normal map of smooth bumps (slopes up to about 0.35 rad), Non-Color."""
    u = (np.arange(size) + 0.5) / size * 2 * np.pi
    uu, vv = np.meshgrid(u, u)
    dx, dy = 0.35 * np.cos(6 * uu) * np.sin(3 * vv), 0.35 * np.sin(6 * uu) * np.cos(3 * vv)
    normal = np.dstack([-dx, -dy, np.ones_like(dx)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    image = bpy.data.images.new("bumps", size, size, float_buffer=True)
    image.colorspace_settings.is_data = True
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = normal * 0.5 + 0.5
    image.pixels.foreach_set(rgba.ravel())
    return image


def _normal_map_node(tree, image):
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    return normal_map.outputs["Normal"]


def test_the_composition_with_a_normal_map_matches_numpy(bpy_module, scene, addon):
    """A bumpy sphere (a normal map, no bakes: each channel's normal blends the detailed towards the smooth
    one) under a shadowed sun: the material against its numpy twin at <= 1e-3, with EEVEE's own detailed
    normal and Lambert lighting (the Lambert normal is the green blend) as inputs.  The twin fails when the
    red channel reads the detailed normal instead of its softened one."""
    from skin_shading.blender import render
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    bpy = bpy_module
    render.configure_eevee(scene, 48, 48, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    _camera(bpy, scene)
    obj = _sphere(bpy, albedo=(0.8, 0.6, 0.5, 1.0))
    image = _bump_image(bpy)
    source = obj.material_slots[0].material
    bsdf = next(n for n in source.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    source.node_tree.links.new(_normal_map_node(source.node_tree, image), bsdf.inputs["Normal"])
    sun = _light(bpy, "SUN", rotation=(math.radians(-20), math.radians(50), 0.0), energy=1.0)
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular="PAPER", curvature_per_mm=0.4)
    assert result.plan["channel_normals"] and not result.plan["curvature_texture"]
    skin = _render(scene)
    smooth = _geometry(bpy, scene, obj, "Normal")
    detailed = _vector(bpy, scene, obj, lambda tree: _normal_map_node(tree, image))

    def green_normal(tree):  # the material's Lambert normal: the detailed one blended 0.22 to the smooth one
        blend = tree.nodes.new("ShaderNodeMix")
        blend.data_type = "VECTOR"
        blend.inputs["Factor"].default_value = 0.22
        tree.links.new(_normal_map_node(tree, image), blend.inputs[4])
        tree.links.new(tree.nodes.new("ShaderNodeNewGeometry").outputs["Normal"], blend.inputs[5])
        unit = tree.nodes.new("ShaderNodeVectorMath")
        unit.operation = "NORMALIZE"
        tree.links.new(blend.outputs[1], unit.inputs[0])
        return unit.outputs["Vector"]

    lambert = _lambert(bpy, scene, obj, green_normal)
    view = np.broadcast_to((0.0, 0.0, 1.0), smooth.shape)
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    inside = _disc(48, margin=0.9)

    def twin(softening):
        return shading.skin_material(_lights_at([sun], smooth), albedo=(0.8, 0.6, 0.5), normal=detailed,
                                     smooth_normal=smooth, view=view, lut=lut, curvature_per_mm=0.4, normals="blend",
                                     softening=softening, eevee_lighting=lambert, shadows=True,
                                     specular="PAPER")["final"]

    errors = {"intact": np.abs(skin - twin((1.0, 0.22, 0.14)))[inside].max(),
              "red reads the detailed normal": np.abs(skin - twin((0.0, 0.22, 0.14)))[inside].max()}
    print("normal-map composition max errors:", errors)
    assert errors["intact"] <= 1e-3, errors
    assert errors["red reads the detailed normal"] > 1e-2, errors  # ten times the tolerance (0.053 measured)


# --- the whole material with a bake's textures --------------------------------------------------------


BAKE_UV = "Skin Bake UV"
#: The bake's LUT scale (its record's min_radius_mm): the curvature texture holds s = curvature x r_min,
#: here with an r_min other than the LUT's 1 mm, so that the material must divide by the bake's.
BAKE_MIN_RADIUS_MM = 2.0
#: Each channel's softened normal in tangent space, as slopes (dh/du, dh/dv) over the UV square
#: a, b in [-1, 1]: three different tilts, so that any two swapped change N.L.
CHANNEL_SLOPES = {"R": lambda a, b: (0.7 * a, 0.2), "G": lambda a, b: (-0.5 * b, 0.4 * a),
                  "B": lambda a, b: (0.3, -0.6 * a * b)}


def _texel_grid(size):
    a = (np.arange(size) + 0.5) / size * 2 - 1
    return np.meshgrid(a, a)  # row 0 first, as the maps are written (row 0 at the bottom)


def _baked_plane(bpy, texels=32):
    """A 2 x 2 plane filling the frame, with two UV maps (UVMap, active, for the normal maps; ``BAKE_UV``, the
    same square turned by 90 degrees, for the curvature) and a bake's record of a curvature map and three
    softened normal maps, stored as the bake stores them (``bake_store``: float EXR, Non-Color, packed; the
    normals as half floats).  Both UV maps span [0.1, 0.9]: no lookup reaches a texture's edge.
    Returns (plane, images, texels): each keyed "curvature", "R", "G", "B"; the texels as written (H, W, C),
    row 0 at v = 0, at the precision the store keeps (``bake_store.HALF_MAPS`` as half floats)."""
    from skin_shading.blender import bake_store, surface
    from skin_shading.core import curvature as curvature_core

    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    material = bpy.data.materials.new("Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.8, 0.6, 0.5, 1.0)
    plane.data.materials.append(material)
    mesh = plane.data
    corners = np.array([tuple(mesh.vertices[loop.vertex_index].co)[:2] for loop in mesh.loops])
    uv = 0.5 + 0.4 * corners  # u along +x, v along +y: the tangent frame is the world's x, y, z
    mesh.uv_layers["UVMap"].data.foreach_set("uv", uv.ravel())
    bake_layer = mesh.uv_layers.new(name=BAKE_UV)
    bake_layer.data.foreach_set("uv", np.column_stack([uv[:, 1], 1.0 - uv[:, 0]]).ravel())
    mesh.uv_layers.active = mesh.uv_layers["UVMap"]
    a, b = _texel_grid(texels)
    s = 0.6 + 0.3 * a + 0.1 * b  # s = curvature x r_min in [0.2, 1]: 0.1 to 0.5 /mm
    maps = {"curvature": s[..., None]}
    for channel, slopes in CHANNEL_SLOPES.items():
        du, dv = slopes(a, b)
        normal = np.dstack(np.broadcast_arrays(-du, -dv, 1.0))
        maps[f"normal_{channel}"] = normal / np.linalg.norm(normal, axis=-1, keepdims=True) * 0.5 + 0.5
    with bake_store.MapStore() as store:
        for key, pixels in maps.items():
            store.put(key, 1001, pixels.astype(np.float32))
        images = {key.removeprefix("normal_"): bake_store.store_image(f"Plane {key}", store, key, tiled=False)
                  for key in maps}
    kept = {key.removeprefix("normal_"): pixels.astype(np.float16 if key in bake_store.HALF_MAPS
                                                        else np.float32) for key, pixels in maps.items()}
    plane[surface.BAKE_KEY] = json.dumps({
        "uv_map": BAKE_UV, "curvature_image": images["curvature"].name, "min_radius_mm": BAKE_MIN_RADIUS_MM,
        "normal_images": [images[c].name for c in "RGB"],
        "curvature_stats": curvature_core.curvature_stats(s / BAKE_MIN_RADIUS_MM)})
    return plane, images, kept


def _bilinear(texels, uv):
    """``texels`` (H, W, C), row 0 at v = 0, looked up at ``uv`` (..., 2) as a GPU's linear filter does
    (texel centres at (i + 0.5) / n; ``uv`` inside the centres): (..., C)."""
    pixels = np.asarray(texels, dtype=np.float64)
    height, width = pixels.shape[:2]
    x, y = uv[..., 0] * width - 0.5, uv[..., 1] * height - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    bottom = pixels[y0, x0] * (1 - fx) + pixels[y0, x0 + 1] * fx
    top = pixels[y0 + 1, x0] * (1 - fx) + pixels[y0 + 1, x0 + 1] * fx
    return bottom * (1 - fy) + top * fy


def _tangent_normal_map(tree, image, uv_map):
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    coordinates = tree.nodes.new("ShaderNodeUVMap")
    coordinates.uv_map = uv_map
    tree.links.new(coordinates.outputs["UV"], texture.inputs["Vector"])
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    normal_map.uv_map = uv_map
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    return normal_map.outputs["Normal"]


def test_the_material_with_a_bakes_textures_matches_numpy(bpy_module, scene, addon):
    """A plane with a bake's record: a curvature texture (through the bake's UV map, not the active one,
    at a min_radius_mm of 2) and three different softened normal textures (through the normal map's UV
    map), stored as the bake stores them; a low, shadow-casting sun.  The material's EEVEE output against
    ``shading.skin_material`` (normals "baked") fed the same textures, looked up in numpy at EEVEE's own
    UV coordinates, with EEVEE's Lambert lighting of the green normal as S: <= 1e-3 per pixel.  The twin
    with the red and green textures swapped, with the constant curvature the material falls back to, or
    with the curvature read through the active UV map misses by more than 1e-2."""
    from skin_shading.blender import render
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    bpy = bpy_module
    size = 48
    render.configure_eevee(scene, size, size, 1)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    # The twin's lookups are bilinear: llvmpipe's anisotropic filtering (Blender's default 2x) reads a
    # Linear texture through an elliptical footprint even magnified, up to 1/8 texel off
    # (tests/test_shading_variants.py).  5.2 takes the level from the scene, earlier versions from the
    # Preferences (reset by the addon fixture).
    owner = scene.render if hasattr(scene.render, "anisotropic_filter") else bpy.context.preferences.system
    owner.anisotropic_filter = "FILTER_0"
    _camera(bpy, scene, scale=2.0)
    plane, images, texels = _baked_plane(bpy)
    # 25 degrees above the horizon: the tilts take N.L from -0.2 to 0.9, across the terminator.
    sun = _light(bpy, "SUN", rotation=(math.radians(-10), math.radians(65), 0.0), energy=1.5)
    bpy.context.view_layer.objects.active = plane
    bpy.context.view_layer.update()
    result = addon.apply_skin_material(plane, "PRE_INTEGRATED", scene=scene, specular="PAPER")
    plan = result.plan
    assert plan["channel_normals"] and plan["curvature_texture"] and plan["shadows"], plan
    group = result.material.node_tree.nodes["Skin Material"]
    fallback_curvature = group.inputs["Curvature"].default_value  # what an unlinked Curvature reads
    penumbra_mm = group.inputs["Penumbra Width"].default_value
    skin = _render(scene)

    # EEVEE's own UV coordinates of each pixel (UVMap; non-negative: one render); the bake's follow.
    _emit(bpy, plane, lambda tree: tree.nodes.new("ShaderNodeUVMap").outputs["UV"])
    uv = _render(scene)[..., :2]
    bake_uv = np.stack([uv[..., 1], 1.0 - uv[..., 0]], axis=-1)
    # The texels the bake wrote, not the images' pixels: a map read as colour (sRGB) must show.  On this
    # plane the tangent frame is x, y, z: a tangent-space normal map gives normalize(2 c - 1).
    channel = {c: 2.0 * _bilinear(texels[c], uv) - 1.0 for c in "RGB"}
    curvature = _bilinear(texels["curvature"], bake_uv)[..., 0] / BAKE_MIN_RADIUS_MM
    lambert = _lambert(bpy, scene, plane, lambda tree: _tangent_normal_map(tree, images["G"], "UVMap"))
    flat = np.broadcast_to((0.0, 0.0, 1.0), uv.shape[:2] + (3,))
    lut = lut_core.Lut(lut_core.generate(256, 256).data, lut_core.LutAxes(256, 256, 1.0))
    shadow_axes = lut_core.ShadowLutAxes()
    shadow_lut = (lut_core.generate_shadow_lut(shadow_axes), shadow_axes) if plan["shadow_scatter"] else None

    def twin(normals, curvature_per_mm):
        return shading.skin_material(_lights_at([sun], flat), albedo=(0.8, 0.6, 0.5), normal=flat,
                                     smooth_normal=flat, view=flat, lut=lut,
                                     curvature_per_mm=curvature_per_mm, normals="baked",
                                     channel_normals=[channel[c] for c in normals], eevee_lighting=lambert,
                                     shadows=True, shadow_lut=shadow_lut, penumbra_mm=penumbra_mm,
                                     specular="PAPER")["final"]

    wrong_uv_curvature = _bilinear(texels["curvature"], uv)[..., 0] / BAKE_MIN_RADIUS_MM
    errors = {name: np.abs(skin - twin(normals, c)).max() for name, normals, c in (
        ("intact", "RGB", curvature), ("red and green swapped", "GRB", curvature),
        ("constant curvature", "RGB", fallback_curvature),
        ("curvature through UVMap", "RGB", wrong_uv_curvature))}
    print("baked-texture composition max errors:", errors)
    # What the film's half floats leave: the frame and S rounded to 2^-12 relative (1e-4 at their 0.3), the UV
    # to 2.4e-4 (1/130 texel: N.L off by up to 4e-4, the radiance by 2e-4); 1e-3, as the tests above, is
    # above twice that.  A break must show beyond ten times it (docs/hard_cases.md).
    assert errors["intact"] <= 1e-3, errors
    for name in ("red and green swapped", "constant curvature", "curvature through UVMap"):
        assert errors[name] > 1e-2, (name, errors)
