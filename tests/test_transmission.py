"""Light through thin parts: the transmittance of the profile (numpy), the Skin Transmission group
rendered by EEVEE against its twin, the effects plan's decisions, and the material with and without it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

SIZE = 32
TOLERANCE = 1e-3


# --- the transmittance (numpy) -----------------------------------------------------------------------


def _profiles():
    from skin_shading.core import profile

    return {"deon": profile.DEON_SKIN, **{k.lower(): v for k, v in profile.PRESETS.items()},
            "burley": profile.burley_profile((2.0, 0.8, 0.4))}


def test_all_light_crosses_zero_thickness():
    from skin_shading.core.transmission import transmittance

    for name, profile in _profiles().items():
        assert transmittance(0.0, profile) == pytest.approx([1.0, 1.0, 1.0], abs=1e-12), name


def test_transmittance_falls_with_thickness_and_red_crosses_most():
    from skin_shading.core.transmission import gaussian_transmittance as transmittance

    d = np.linspace(0.0, 30.0, 3001)
    t = transmittance(d)
    assert t.shape == (d.size, 3)
    assert np.all(np.diff(t, axis=0) <= 0.0)
    assert np.all(np.diff(t[t[:, 0] > 1e-300, 0]) < 0.0)  # strictly, while it is representable
    for thickness in (0.5, 1.0, 3.0, 6.0):
        red, green, blue = transmittance(thickness)
        assert red > green > blue > 0.0, thickness
    # The constant in the exponent (TECHNICAL.md, "Transmission"): exp(-d^2 / 2v), so red at 3 mm is 0.080,
    # not exp(-d^2 / v)'s 0.027 (which is this T at sqrt(2) x 3 mm).
    assert transmittance(1.0) == pytest.approx([0.40630, 0.019680, 0.0029094], rel=1e-4)
    assert transmittance(3.0) == pytest.approx([0.079846, 4.1936e-4, 2.5022e-6], rel=1e-4)
    assert transmittance(10.0)[0] == pytest.approx(9.1545e-5, rel=1e-4)
    assert transmittance(3.0 * math.sqrt(2.0))[0] == pytest.approx(0.027041, rel=1e-4)


@pytest.mark.parametrize("d", [0.25, 1.0, 3.0, 6.0])
def test_transmittance_is_the_slab_integral_of_the_3d_gaussians(d):
    """T(d) against quadrature: (a) the 2-D profile read at the 3-D distance sqrt(r^2 + d^2), integrated
    over the exit plane; (b) each term as a 3-D Gaussian point spread (weights c_i = w_i sqrt(2 pi v_i),
    so that its trace on the entry face is the measured profile), integrated over the plane z = d on a
    Cartesian grid.  The other constant, exp(-d^2 / v), fails both."""
    from scipy.integrate import quad

    from skin_shading.core.profile import DEON_SKIN
    from skin_shading.core.transmission import gaussian_transmittance as transmittance

    v, w = DEON_SKIN.variance_array, DEON_SKIN.weight_array
    expected = transmittance(d)
    wrong = np.exp(-d * d / v) @ w
    radial = np.array([
        sum(quad(lambda r, vi=vi: math.exp(-(r * r + d * d) / (2 * vi)) / (2 * math.pi * vi) * 2 * math.pi * r,
                 0.0, np.inf, limit=200)[0] * w[i, c] for i, vi in enumerate(v))
        for c in range(3)])
    assert radial == pytest.approx(expected, rel=1e-7, abs=1e-15)
    # (b) on a grid fine enough for the narrowest Gaussian (sigma 0.08 mm) and wide enough for the widest.
    x = np.linspace(-20.0, 20.0, 4001)
    step = x[1] - x[0]
    r2 = x[:, None] ** 2 + x[None, :] ** 2
    plane = np.zeros(3)
    for vi, wi in zip(v, w):
        c = wi * math.sqrt(2 * math.pi * vi)
        g3 = np.exp(-(r2 + d * d) / (2 * vi)) / (2 * math.pi * vi) ** 1.5
        plane += c * g3.sum() * step * step
    assert plane == pytest.approx(expected, rel=1e-6, abs=1e-12)
    assert np.abs(wrong - expected).max() > 0.01 * expected[0]


def test_back_irradiance_wraps_past_the_terminator():
    from skin_shading.core.transmission import back_irradiance

    n = np.array([0.0, 0.0, 1.0])
    for cos, want in ((-1.0, 1.0), (0.0, 0.3 / 1.3), (0.3, 0.0), (1.0, 0.0)):
        light = np.array([math.sqrt(max(0.0, 1 - cos * cos)), 0.0, cos])
        assert back_irradiance(n, light) == pytest.approx(want, abs=1e-12), cos
    assert back_irradiance(n, np.array([0.0, 0.0, -1.0]), wrap=0.0) == pytest.approx(1.0)
    assert back_irradiance(np.zeros(3), np.array([0.0, 0.0, -1.0]), wrap=0.0) == 0.0  # a zero normal: N.L = 0


def test_thin_parts_reads_incomplete_statistics():
    from skin_shading.core.transmission import thin_parts, visible_thickness_mm, TAIL_ALBEDO_MAX

    visible = visible_thickness_mm(albedo=TAIL_ALBEDO_MAX)
    assert thin_parts({"min": 1.1, "median": 9.0, "max": 80.0, "fraction_below_3mm": 0.02})[0] is True
    assert thin_parts({"min": 5.0, "fraction_below_3mm": 0.0})[0] is True  # the minimum decides first
    assert thin_parts({"min": visible - 0.1})[0] is True and thin_parts({"min": visible + 0.1})[0] is False
    assert thin_parts({"fraction_below_3mm": 0.0})[0] is False and thin_parts({"fraction_below_3mm": 0.1})[0]
    for unknown in (None, {}, {"min": None}, {"min": "n/a"}, {"min": float("nan")}, "garbage"):
        assert thin_parts(unknown)[0] is None, unknown
    assert "1.1 mm" in thin_parts({"min": 1.1, "fraction_below_3mm": 0.02})[1]


# --- the effects plan --------------------------------------------------------------------------------


def _plan(view_cos=(-0.6,), *, pixels=400.0, stats=None, thickness=True, overrides=None, current=None, hold=False):
    from skin_shading.core.effects import LightDescription, SceneDescription, plan_effects

    lights = tuple(LightDescription(f"Light{i}", "SUN", True, cos) for i, cos in enumerate(view_cos))
    stats = {"min": 1.2, "median": 8.0, "max": 60.0, "fraction_below_3mm": 0.03} if stats is None else stats
    scene = SceneDescription(lights=lights, has_thickness_map=thickness, thickness_stats=stats,
                             projected_pixels=pixels, current_transmission=current, hold_lod=hold)
    plan = plan_effects(scene, overrides)
    return plan["transmission"], plan.effects["transmission"]


def test_plan_turns_transmission_on_only_where_the_scene_calls_for_it():
    on, effect = _plan((0.9, -0.6))  # a key light at the camera and a rim light behind
    assert on and "lit from behind" in effect.reason and "Light1" in effect.reason and "Light0" not in effect.reason
    assert "thin parts" in effect.reason and "light shows through up to 28.2 mm" in effect.reason
    on, effect = _plan((0.9, 0.5))  # front-lit
    assert not on and "camera's side" in effect.reason and "0.90" in effect.reason
    on, effect = _plan((0.29,))  # just past the wrap: a face turned to the camera gets back light
    assert on
    on, effect = _plan((-0.6,), pixels=30.0)  # far away
    assert not on and "30 px" in effect.reason and "too few" in effect.reason
    on, effect = _plan((-0.6,), thickness=False)
    assert not on and "no baked thickness" in effect.reason
    on, effect = _plan((-0.6,), stats={"min": 40.0, "median": 60.0, "fraction_below_3mm": 0.0})
    assert not on and "no thin parts" in effect.reason
    on, effect = _plan((-0.6,), stats={})  # the bake wrote no statistics: assume thin parts
    assert on and "taken as thin" in effect.reason
    on, effect = _plan((None,), pixels=None)  # no camera: the far side is unknown
    assert on and "no camera" in effect.reason
    on, effect = _plan(())
    assert not on and "no light" in effect.reason


def test_plan_transmission_is_forced_either_way_and_keeps_its_size_hysteresis():
    on, effect = _plan((0.9,), overrides={"transmission": True})
    assert on and effect.forced and effect.reason.startswith("forced on (would be off: every light")
    on, effect = _plan((-0.6,), overrides={"transmission": False})
    assert not on and effect.forced and effect.reason.startswith("forced off (would be on: thin parts")
    on, effect = _plan((-0.6,), thickness=False, overrides={"transmission": True})
    assert not on and effect.forced and "needs a baked thickness map" in effect.reason
    # 20 % hysteresis around the level-of-detail size (96 px), as the look itself.
    assert _plan(pixels=90.0, current=True)[0] and not _plan(pixels=90.0, current=False)[0]
    assert not _plan(pixels=110.0, current=False)[0] and _plan(pixels=120.0, current=False)[0]
    assert _plan(pixels=10.0, current=True, hold=True)[0]  # held during playback and animation renders


def test_thin_area_fraction_is_by_area_over_the_interpolated_thickness():
    """``core.thickness.thin_area_fraction``: over a triangle the thickness is its corners' linear
    interpolation, and the area below 3 mm is exact: corners (0, 6, 6) mm are under 3 mm where the first
    corner's barycentric weight is over 1/2, the triangle at that corner halved (1/4 of the area); corners
    (0, 0, 6) everywhere but the triangle at the third corner halved (3/4).  Triangles count by area: a small
    thin one beside a large thick one is its share of the area, not half."""
    from skin_shading.core.thickness import THIN_MM, thin_area_fraction

    assert THIN_MM == 3.0
    v = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    tri = [[0, 1, 2]]
    assert thin_area_fraction([0.0, 6.0, 6.0], v, tri) == pytest.approx(0.25, abs=1e-12)
    assert thin_area_fraction([0.0, 0.0, 6.0], v, tri) == pytest.approx(0.75, abs=1e-12)
    assert thin_area_fraction([6.0, 0.0, 6.0], v * 25.4, tri) == pytest.approx(0.25, abs=1e-12)  # any unit
    assert thin_area_fraction([1.0, 2.0, 2.9], v, tri) == 1.0 and thin_area_fraction([3.0, 5.0, 90.0], v, tri) == 0.0
    assert thin_area_fraction([1.0, 2.0, 3.0], v, tri, thin_mm=2.0) == pytest.approx(0.5, abs=1e-12)
    # A thin triangle of area 1 beside a thick one of area 9 (and a zero-area one, which counts for nothing).
    v2 = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [10, 0, 0], [13, 0, 0], [10, 6, 0], [20, 0, 0]], dtype=float)
    mm = [1.0, 1.0, 1.0, 50.0, 50.0, 50.0, 1.0]
    assert thin_area_fraction(mm, v2, [[0, 1, 2], [3, 4, 5], [0, 1, 6]]) == pytest.approx(0.1, abs=1e-12)
    assert thin_area_fraction(mm, v2, [[0, 1, 6]]) is None  # no area to measure
    assert thin_area_fraction(mm, v2, np.zeros((0, 3), dtype=int)) is None
    with pytest.raises(ValueError):
        thin_area_fraction([1.0, 2.0], v, tri)


#: A 2 mm slab: every texel and all of its area under 3 mm.
SLAB_STATS = {"min": 2.0, "median": 2.0, "max": 2.0, "fraction_below_3mm": 1.0, "thin_area_fraction": 1.0}
#: A head: ears and eyelids a sliver of its surface (0.05 % by area), the rest thick.
HEAD_STATS = {"min": 1.4, "median": 60.0, "max": 100.0, "fraction_below_3mm": 0.004, "thin_area_fraction": 0.0005}


def test_plan_weighs_the_thin_parts_area_on_screen():
    """The thin parts' area on screen decides (the thin share of the surface by area x the object's
    projected area), not the object's diameter: a back-lit all-thin slab 94 px across (under the 96 px
    level-of-detail size) gets the transmission, with the area in the reason; a head 200 px across whose
    thin parts cover some 16 px^2 does not."""
    on, effect = _plan((-0.6,), pixels=94.0, stats=SLAB_STATS)
    area = math.pi / 4.0 * 94.0**2  # 6940 px^2
    assert on and not effect.forced, effect.reason
    assert f"{area:.0f} px^2 on screen" in effect.reason and "94 px across" in effect.reason
    assert "100 % of the surface" in effect.reason and "lit from behind" in effect.reason
    on, effect = _plan((-0.6,), pixels=200.0, stats=HEAD_STATS)
    thin = 0.0005 * math.pi / 4.0 * 200.0**2  # 15.7 px^2
    assert not on and f"about {thin:.0f} px^2 on screen" in effect.reason and "200 px across" in effect.reason
    assert "< 144 px^2" in effect.reason and "too few pixels" in effect.reason
    # The same head bigger on screen: its thin parts cover enough pixels.
    on, effect = _plan((-0.6,), pixels=800.0, stats=HEAD_STATS)
    assert on and f"about {0.0005 * math.pi / 4.0 * 800.0**2:.0f} px^2" in effect.reason
    # The threshold follows the level-of-detail size: (96 / 8)^2 = 144 px^2, with its 20 % hysteresis.
    px = math.sqrt(130.0 / (math.pi / 4.0))  # an all-thin object covering 130 px^2
    assert _plan(pixels=px, stats=SLAB_STATS, current=True)[0]  # on: stays on above 0.8 x 144 = 115
    assert not _plan(pixels=px, stats=SLAB_STATS, current=False)[0]  # off: needs 1.2 x 144 = 173
    assert not _plan(pixels=px, stats=SLAB_STATS)[0]  # new: 144
    assert _plan(pixels=math.sqrt(150.0 / (math.pi / 4.0)), stats=SLAB_STATS)[0]


def test_plan_of_a_bake_without_the_thin_area_falls_back_to_the_objects_size():
    """A bake recorded before the thin area was measured: the old rule (the object's diameter against the
    level-of-detail size), and the reason says why."""
    old = {k: v for k, v in SLAB_STATS.items() if k != "thin_area_fraction"}
    on, effect = _plan((-0.6,), pixels=94.0, stats=old)
    assert not on and "94 px on screen < 96 px" in effect.reason and "too few" in effect.reason
    assert "records no thin area" in effect.reason and "bake the thickness again" in effect.reason
    on, effect = _plan((-0.6,), pixels=200.0, stats={k: v for k, v in HEAD_STATS.items() if k != "thin_area_fraction"})
    assert on and "records no thin area" in effect.reason and "lit from behind" in effect.reason
    for garbage in (None, "n/a", float("nan"), -0.1, 1.5, True):
        on, effect = _plan((-0.6,), pixels=94.0, stats={**SLAB_STATS, "thin_area_fraction": garbage})
        assert not on and "records no thin area" in effect.reason, garbage


def test_a_baked_slab_records_its_thin_area_and_gets_the_transmission_at_94_px(bpy_module, scene, addon):
    """The bake's record carries ``thin_area_fraction`` (all of a 1 mm slab, none of a 10 mm one: every
    vertex under or over 3 mm, the rim's slanted rays included); a back-lit 2 mm slab 94 px across on
    screen gets the transmission from the plan, which reads the record."""
    from evaluation import transmission_study as study
    from skin_shading.blender import bake, surface
    from skin_shading.blender.material import plan_for

    bpy = bpy_module
    fractions = {}
    for thickness_mm in (1.0, 10.0, 2.0):
        for ob in list(bpy.data.objects):
            bpy.data.objects.remove(ob)
        obj = study.slab_object(thickness_mm, width_mm=20.0, grid=4, name=f"Slab {thickness_mm:g}")
        bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=study.SLAB_MM_PER_UNIT, maps=("thickness",)), scene)
        fractions[thickness_mm] = surface.baked_record(obj)["thickness_stats"]["thin_area_fraction"]
    assert fractions[1.0] == 1.0 and fractions[10.0] == 0.0
    # The 2 mm slab, 94 px across: its bounding sphere's diameter on an orthographic camera of 64 px.
    radius = float(np.linalg.norm(np.ptp(np.array([v.co for v in obj.data.vertices]), axis=0))) / 2.0
    study.add_camera(scene, (0.0, 0.0, 0.0), (0.0, -1.0, 0.0), 2.0 * radius / 94.0 * SIZE, distance=2.0)
    study.add_sun(study.direction(0.0, 0.0))  # straight behind the slab as the camera sees it
    bpy.context.view_layer.update()
    plan = plan_for(obj, scene)[0]
    effect = plan.effects["transmission"]
    assert plan["transmission"] and not effect.forced, effect.reason
    assert "94 px across" in effect.reason and "lit from behind" in effect.reason, effect.reason
    assert 0.0 < fractions[2.0] <= 1.0


# --- the group, rendered by EEVEE ---------------------------------------------------------------------


WIRING_THICKNESS_MM = 4.0  # x in [-1, 1] -> 0 ... 8 mm
GROUP_CASES = {"wrap 0.3": {}, "wrap 0": {"Wrap": 0.0}}
#: The sweep's albedo (one channel in the clamped range's top, one inside it, one below it) and scale.
GROUP_ALBEDO = (0.95, 0.7, 0.4, 1.0)
GROUP_SCALE = 1.5


@pytest.mark.parametrize("case", ["wrap 0.3", pytest.param("wrap 0", marks=pytest.mark.repeat_case)])
def test_transmission_group_matches_numpy(bpy_module, case, output_dir):
    """Skin Transmission against ``core.transmission.transmission``: thickness 0-8 mm along x, N.L from
    -1 to 1 along y; both outputs within 1e-3.  The same comparison with the other constant
    (exp(-d^2 / v)) must fail."""
    import sweeps

    from skin_shading.blender import nodes, render
    from skin_shading.core import transmission
    from skin_shading.core.profile import DEON_SKIN

    bpy = bpy_module
    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    params = {"mean_distance_mm": [float(v) for v in DEON_SKIN.mean_distance_mm()],
              "fits": {k: list(v) for k, v in transmission.TAIL_FITS.items()},
              "albedo_range": [transmission.TAIL_ALBEDO_MIN, transmission.TAIL_ALBEDO_MAX],
              "code_mm": transmission.THICKNESS_CODE_MM, "owner": "sweep"}
    graph = nodes.record("TRANSMISSION", params)
    group = nodes.ensure_group(graph)
    from skin_shading.core.nodegraph import Graph

    assert Graph.rounded(nodes.dump(group, graph)) == Graph.rounded(graph.to_data())  # read back as its source
    constants = {"Light Direction": (0.0, 0.0, 1.0), "Radiance": (0.9, 0.8, 0.7, 1.0), "Albedo": GROUP_ALBEDO,
                 "Scatter Scale": GROUP_SCALE, **GROUP_CASES[case]}

    def wiring(b, x, y):  # the code of d = (x + 1) x 4 mm, as the map stores it
        d = b.math("MULTIPLY", b.math("ADD", x, 1.0), WIRING_THICKNESS_MM)
        return {"Thickness Code": b.math("EXPONENT", b.math("MULTIPLY", d, -1.0 / transmission.THICKNESS_CODE_MM)),
                "Normal": sweeps.angle_normal(b, y, math.pi)}

    material, node, emission = sweeps.sweep_material(bpy, plane, group, constants, wiring)
    x, y = sweeps.pixel_centres(SIZE, SIZE)
    thickness = (x + 1.0) * WIRING_THICKNESS_MM
    normal = np.stack([np.sin(np.pi * y), 0 * y, np.cos(np.pi * y)], axis=-1)
    light = np.broadcast_to((0.0, 0.0, 1.0), normal.shape)
    wrap = constants.get("Wrap", transmission.DEFAULT_WRAP)
    want = transmission.transmission(thickness, normal, light, constants["Radiance"][:3], wrap=wrap,
                                     albedo=GROUP_ALBEDO[:3], scale=GROUP_SCALE)
    for output, key in (("Transmission", "transmission"), ("Transmittance", "transmittance")):
        sweeps.emit(material, node, emission, output)
        rendered = render.render_pixels(scene)[..., :3].astype(np.float64)
        error = np.abs(rendered - want[key])
        if error.max() > TOLERANCE:
            np.save(output_dir / f"{output}_received.npy", rendered)
            np.save(output_dir / f"{output}_expected.npy", want[key])
        print(f"{case} {output}: max error {error.max():.2e}")
        assert np.all(np.isfinite(rendered)) and rendered.min() >= 0.0
        assert error.max() <= TOLERANCE, f"{case} {output}: max error {error.max():.2e}"
        if key == "transmittance":
            other = transmission.gaussian_transmittance(thickness / GROUP_SCALE)  # the earlier, Gaussian tail
            assert np.abs(rendered - other).max() > 10 * TOLERANCE


# --- the material ------------------------------------------------------------------------------------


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


THICKNESS_MAX_MM = 8.0
LOD = 10.0  # the material's level-of-detail size, px: the 32-px renders show the plane large enough
ALBEDO = (0.8, 0.6, 0.5, 1.0)


def _thickness_of(u):
    """The test's thickness map: 0 ... 8 mm across u (linear, so bilinear sampling reproduces it)."""
    return THICKNESS_MAX_MM * u


def _thin_plane(bpy, scene, stats=None):
    """A 2-unit plane filling an ortho camera's frame (looking down -Z), with a base material and a bake
    record whose thickness map (float, Non-Color, mm) runs from 0 to 8 mm across u."""
    from skin_shading.blender import surface

    bpy.ops.object.camera_add(location=(0, 0, 5))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    scene.camera = camera
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    material = bpy.data.materials.new("base")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = ALBEDO
    plane.data.materials.append(material)
    image = bpy.data.images.new("Plane Thickness", SIZE, SIZE, alpha=False, float_buffer=True)
    image.colorspace_settings.is_data = True
    u = (np.arange(SIZE) + 0.5) / SIZE  # texel centres, which the pixel centres hit exactly
    rgba = np.ones((SIZE, SIZE, 4), dtype=np.float32)
    rgba[..., :3] = _thickness_of(u)[None, :, None]
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    stats = {"min": 0.1, "median": 4.0, "max": 8.0, "fraction_below_3mm": 0.375, "no_hit_fraction": 0.0} \
        if stats is None else stats
    plane[surface.BAKE_KEY] = json.dumps({"uv_map": plane.data.uv_layers[0].name, "thickness_image": image.name,
                                          "thickness_stats": stats, "curvature_image": None, "normal_images": []})
    bpy.context.view_layer.objects.active = plane
    return plane, image


def _sun(bpy, towards):
    """A sun whose +Z axis (the direction towards it) is ``towards``."""
    from mathutils import Vector

    bpy.ops.object.light_add(type="SUN")
    sun = bpy.context.active_object
    sun.data.energy = 3.0
    sun.rotation_euler = Vector(towards).normalized().to_track_quat("Z", "Y").to_euler()
    return sun


def _transmission_nodes(material):
    inner = material.node_tree.nodes["Skin Material"].node_tree
    return {n.name for n in inner.nodes if n.name.startswith("Transmission")}


def _per_light(light):
    return {f"Transmission {light.name}", f"Transmission x Factor {light.name}"}


def _cycles_side(material):
    """The Cycles output's BSDF: its settings, constants and links (what Cycles and glTF read)."""
    tree = material.node_tree
    bsdf = tree.nodes["Skin Cycles"]
    values = {s.identifier: (tuple(s.default_value) if hasattr(s.default_value, "__len__") else s.default_value)
              for s in bsdf.inputs if hasattr(s, "default_value") and not s.is_linked}
    links = sorted((link.from_node.name, link.from_socket.name, link.to_socket.identifier)
                   for link in tree.links if link.to_node == bsdf)
    output = tree.nodes["Skin Output Cycles"]
    return bsdf.subsurface_method, values, links, output.target, output.inputs["Surface"].links[0].from_node.name


def test_back_lit_thin_skin_gets_the_transmission_and_front_lit_none(bpy_module, scene, addon):
    """Lit from behind, the plan turns the transmission on and the material gains one Transmission group
    per light and the thickness map; the render differs from the same material forced off by exactly
    albedo x T(d) x E x radiance.  Front-lit, or forced off, no transmission node, no Thickness input, no
    thickness texture.  The Cycles side is the same throughout."""
    from skin_shading.blender import render
    from skin_shading.core import transmission
    from skin_shading.core.nodegraph import Graph

    bpy = bpy_module
    plane, image = _thin_plane(bpy, scene)
    towards = np.array([0.3, 0.0, -1.0]) / math.hypot(0.3, 1.0)  # behind the plane, as seen from the camera
    sun = _sun(bpy, towards)
    # The Cycles side of the material as it is without the transmission: it must stay so.
    never = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                      overrides={"transmission": False})
    cycles = _cycles_side(never.material)
    on = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                   overrides={"transmission": None})
    effect = on.plan.effects["transmission"]
    assert on.plan["transmission"] and not effect.forced and "lit from behind" in effect.reason, effect.reason
    assert _transmission_nodes(on.material) == _per_light(sun)
    assert on.material.node_tree.nodes["Skin Thickness"].image == image
    assert any(line.startswith("on  transmission") for line in json.loads(on.material["skin_shading_plan"]))
    (inner_graph, inner_bound), (tree_graph, tree_bound) = on.recorded
    from skin_shading.blender import nodes

    assert Graph.rounded(nodes.dump(on.material_group, inner_graph, inner_bound)) == Graph.rounded(
        inner_graph.to_data())
    assert _cycles_side(on.material) == cycles
    lit = render.render_pixels(scene)[..., :3].astype(np.float64)

    off = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                    overrides={"transmission": False})
    assert not off.plan["transmission"] and off.plan.effects["transmission"].forced
    assert _transmission_nodes(off.material) == set()
    assert "Thickness" not in off.material.node_tree.nodes["Skin Material"].inputs
    assert "Skin Thickness" not in off.material.node_tree.nodes
    assert _cycles_side(off.material) == cycles
    dark = render.render_pixels(scene)[..., :3].astype(np.float64)

    import sweeps

    x, _ = sweeps.pixel_centres(SIZE, SIZE)
    radiance = 3.0 / math.pi * np.ones(3)  # a white sun of strength 3
    want = transmission.transmission(_thickness_of((x + 1.0) / 2.0), np.array([0.0, 0.0, 1.0]), towards,
                                     radiance, albedo=ALBEDO[:3])["transmission"] * np.array(ALBEDO[:3])
    # Not the image's first and last columns: EEVEE's texture filtering reads them off (0.178 mm for the
    # first texel's 0.125 with this plane filling the frame; an Emission of the texture alone does the same).
    error = np.abs((lit - dark) - want)[:, 1:-1]
    print(f"material on - off against albedo x T x E x R: max error {error.max():.2e}")
    assert error.max() <= TOLERANCE and want[..., 0].max() > 0.5

    # Front-lit (the sun at the camera's side): the plan leaves it out, nodes and all.
    sun.rotation_euler = (0.0, 0.0, 0.0)  # +Z: towards the camera
    front = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                      overrides={"transmission": None})
    assert not front.plan["transmission"] and "camera's side" in front.plan.effects["transmission"].reason
    assert _transmission_nodes(front.material) == set() and "Skin Thickness" not in front.material.node_tree.nodes
    assert _cycles_side(front.material) == cycles
    # Forced on (the panel's setting), the nodes come back whatever the lights.
    front.material.skin_shading.force_transmission = "ON"
    assert _transmission_nodes(front.material) == _per_light(sun)
    line = next(x for x in json.loads(front.material["skin_shading_plan"]) if " transmission" in x[:16])
    assert line.startswith("on  transmission (forced)"), line
    front.material.skin_shading.force_transmission = "OFF"
    assert _transmission_nodes(front.material) == set()


def test_scatter_scale_widens_the_profile_the_light_crosses(bpy_module, scene, addon):
    """Scatter Scale k claims to be exact for the light through thin parts too: the back-lit plane (0-8 mm)
    at k = 2, rendered with the transmission and forced without, differs by albedo x T_k(d) x E x radiance,
    T_k the transmittance of ``profile.scaled(d'Eon, 2)`` (variances x k^2: nothing of the graph's d / k).
    The twin of a material that leaves the thickness undivided (T of the shipped profile at d) must miss by
    more than 1e-2."""
    import sweeps
    from skin_shading.blender import render
    from skin_shading.core import profile, transmission

    bpy = bpy_module
    k = 2.0
    plane, _ = _thin_plane(bpy, scene)
    towards = np.array([0.3, 0.0, -1.0]) / math.hypot(0.3, 1.0)  # behind the plane, as seen from the camera
    _sun(bpy, towards)
    frames = {}
    for name, on in (("on", None), ("off", False)):
        result = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                           overrides={"transmission": on})
        assert result.plan["transmission"] == (name == "on")
        # Both frames at k: the front's scattering (the LUT at k x the curvature) cancels in the difference.
        result.material.node_tree.nodes["Skin Material"].inputs["Scatter Scale"].default_value = k
        frames[name] = render.render_pixels(scene)[..., :3].astype(np.float64)
    x, _ = sweeps.pixel_centres(SIZE, SIZE)
    thickness = _thickness_of((x + 1.0) / 2.0)
    radiance = 3.0 / math.pi * np.ones(3)  # a white sun of strength 3
    errors = {}
    wider = profile.scaled(profile.DEON_SKIN, k)  # T_k(d) = T(d / k): what the material must render
    for name, through in (("intact", wider), ("thickness not divided", profile.DEON_SKIN)):
        want = transmission.transmission(thickness, np.array([0.0, 0.0, 1.0]), towards, radiance,
                                         profile=through, albedo=ALBEDO[:3])["transmission"] * np.array(ALBEDO[:3])
        # Not the image's first and last columns, which EEVEE's texture filtering reads off (see above).
        errors[name] = np.abs((frames["on"] - frames["off"]) - want)[:, 1:-1].max()
    print("Scatter Scale through thin parts, max errors:", errors)
    assert errors["intact"] <= TOLERANCE, errors  # the Skin Transmission group's bound against its twin
    assert errors["thickness not divided"] > 1e-2, errors


def test_no_thickness_map_means_no_transmission(bpy_module, scene, addon):
    from skin_shading.blender import surface

    bpy = bpy_module
    plane, image = _thin_plane(bpy, scene)
    _sun(bpy, (0.0, 0.0, -1.0))
    del plane[surface.BAKE_KEY]
    result = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, overrides={"transmission": True})
    reason = result.plan.effects["transmission"].reason
    assert not result.plan["transmission"] and "needs a baked thickness map" in reason
    assert _transmission_nodes(result.material) == set()
    # A record naming an image that is gone counts as no map.
    plane[surface.BAKE_KEY] = json.dumps({"uv_map": "UVMap", "thickness_image": "gone", "normal_images": []})
    result = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, overrides={"transmission": None})
    assert not result.plan["transmission"] and "no baked thickness" in result.plan.effects["transmission"].reason


def test_an_animated_light_is_sampled_over_the_frame_range_and_sync_follows_a_light(bpy_module, scene, addon):
    """The plan is decided once for the shot: a sun in front at the current frame that swings behind the
    plane later turns the transmission on; without the animation it stays off; the current frame is kept.
    Moving the light behind and syncing turns it on (decided at sync)."""
    from skin_shading.blender import sync

    bpy = bpy_module
    plane, _ = _thin_plane(bpy, scene)
    sun = _sun(bpy, (0.0, 0.0, 1.0))
    scene.frame_start, scene.frame_end = 1, 40
    scene.frame_set(1)
    still = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD)
    assert not still.plan["transmission"] and "over" not in still.plan.effects["transmission"].reason
    sun.keyframe_insert("rotation_euler", frame=1)
    sun.rotation_euler = (math.radians(160), 0.0, 0.0)  # +Z towards (0, -0.34, -0.94): behind
    sun.keyframe_insert("rotation_euler", frame=30)
    scene.frame_set(1)
    moving = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD)
    reason = moving.plan.effects["transmission"].reason
    assert moving.plan["transmission"] and "frames sampled in 1-40" in reason, reason
    assert scene.frame_current == 1 and abs(sun.matrix_world.col[2][2] - 1.0) < 1e-6  # the frame is restored
    # Scrubbing the timeline does not sample the range again (the sync asks on every update).
    from skin_shading.blender import material as material_module

    changes = []

    def count(*_):
        changes.append(1)

    bpy.app.handlers.frame_change_post.append(count)
    try:
        scene.frame_set(12)
        plan, _, _, _ = material_module.plan_for(plane, scene, "PRE_INTEGRATED", None, 0.1, LOD,
                                                 material=moving.material)
        assert plan["transmission"] and len(changes) == 1, len(changes)
    finally:
        bpy.app.handlers.frame_change_post.remove(count)
    scene.frame_set(1)
    # Without the animation, at the frame where it points back, then sync after moving it in front.
    sun.animation_data_clear()
    sun.rotation_euler = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    sync.sync_scene(scene)
    assert _transmission_nodes(moving.material) == set()
    sun.rotation_euler = (math.radians(160), 0.0, 0.0)
    bpy.context.view_layer.update()
    assert sync.sync_scene(scene) == [moving.material.name]
    assert _transmission_nodes(moving.material) == _per_light(sun)


def test_a_profile_change_rebuilds_the_transmission_constants(bpy_module, scene, addon):
    from skin_shading.blender import nodes
    from skin_shading.core import profile

    bpy = bpy_module
    plane, _ = _thin_plane(bpy, scene)
    sun = _sun(bpy, (0.0, 0.0, -1.0))
    result = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD)
    group = result.material_group.nodes[f"Transmission {sun.name}"].node_tree
    result.material.skin_shading.profile = "JENSEN_SKIN1"
    jensen = profile.PRESETS["JENSEN_SKIN1"]
    from skin_shading.core import transmission

    graph = nodes.record("TRANSMISSION", {"mean_distance_mm": [float(v) for v in jensen.mean_distance_mm()],
                                          "fits": {k: list(v) for k, v in transmission.TAIL_FITS.items()},
                                          "albedo_range": [transmission.TAIL_ALBEDO_MIN, transmission.TAIL_ALBEDO_MAX],
                                          "code_mm": transmission.THICKNESS_CODE_MM, "owner": result.material.name})
    assert group.get(nodes.STAMP_KEY, "").startswith(graph.stamp())


# --- issue 25: the diffusion tail, the filtered code, the plan for a few millimetres -----------------


def _slab_diffusion(d_mm, length, z0, zb, cells=20000):
    """The share of the light leaving the near face of a slab d thick, by a finite-difference solve of
    the 1-D diffusion equation phi'' = phi / l^2 on [-zb, d + zb] with phi = 0 at both ends and a unit
    source at depth z0 (flux -D phi' out of the near end over the source's strength), independent of the
    closed form."""
    from scipy.linalg import solve_banded

    x = np.linspace(-zb, d_mm + zb, cells + 1)
    h = x[1] - x[0]
    inner = x[1:-1]
    n = inner.size
    ab = np.zeros((3, n))
    ab[0, 1:] = 1.0 / h**2
    ab[1, :] = -2.0 / h**2 - 1.0 / length**2
    ab[2, :-1] = 1.0 / h**2
    source = np.zeros(n)
    # The source between the two nodes around z0, split linearly (second order in h).
    j = int(np.searchsorted(inner, z0)) - 1
    t = (z0 - inner[j]) / h
    source[j], source[j + 1] = -(1.0 - t) / h, -t / h
    phi = solve_banded((1, 1), ab, source)
    return phi[-1] / h  # -phi'(end) with phi(end) = 0, D = 1 (it cancels against the source)


@pytest.mark.parametrize("albedo", [0.8, 0.9])
def test_transmittance_is_diffusion_through_the_slab(albedo):
    """T(d) (the shader's closed form C1 u / (1 - C2 u^2)) against a finite-difference solve of the slab
    diffusion it stands for (``tail_geometry``'s l, z0, zb), d = 1 ... 20 mm, red, green and blue.
    The solve's error is O(h^2) with h = (d + 2 zb) / 20000: < 1e-6 relative; 1e-4 allows the float64
    closed form's rounding with a margin.  The earlier Gaussian tail (sum w_i exp(-d^2 / 2 v_i)) is
    5x too dark at 5 mm in red and fails."""
    from skin_shading.core import transmission

    geometry = transmission.tail_geometry(albedo)
    for d in (1.0, 2.0, 3.0, 5.0, 10.0, 20.0):
        got = transmission.transmittance(d, albedo=albedo)
        want = np.array([_slab_diffusion(d, geometry["length"][c], geometry["z0"][c], geometry["zb"][c])
                         for c in range(3)])
        assert got == pytest.approx(want, rel=1e-4, abs=1e-300), (albedo, d)
        if d >= 3.0:
            gaussian = transmission.gaussian_transmittance(d)
            assert abs(gaussian[0] - want[0]) > 0.5 * want[0], (d, gaussian, want)
    # Exponential, not Gaussian: past a few diffusion lengths each mm divides T by the same exp(1 / l).
    l_red = geometry["length"][0]
    ratio = transmission.transmittance(12.0, albedo=albedo)[0] / transmission.transmittance(10.0, albedo=albedo)[0]
    assert ratio == pytest.approx(math.exp(-2.0 / l_red), rel=0.02 if albedo == 0.8 else 0.06)


def test_no_hit_stays_dark_at_any_scatter_scale():
    """A texel whose ray hit nothing (NO_HIT_MM) encodes as 0 and transmits exactly 0 at Scatter Scale
    10, where a thickness of 100 mm read as a thickness would send 1.4 % of the red through (albedo 0.9)."""
    from skin_shading.core import thickness, transmission

    code = thickness.encode_thickness(np.array([thickness.NO_HIT_MM, 150.0]))
    assert np.all(code == 0.0)
    assert np.all(transmission.transmittance_from_code(code, albedo=0.9, scale=10.0) == 0.0)
    near = transmission.transmittance(thickness.NO_HIT_MM - 1.0, albedo=0.9, scale=10.0)[0]
    assert near > 0.01  # what a plain exponential read would give the no-hit texels


def test_filtered_code_keeps_a_checker_of_thin_texels_their_light():
    """A checker of thin (3 mm) and thick (60 mm) texels, averaged as a mip level or a bilinear footprint
    averages it: the right light is the mean of T over the texels, ~ T(3 mm) / 2.  Read through the
    averaged code c = exp(-d / d0), T_read / T_mean = f^(d0 / l - 1) x (the near-field factor) for a thin
    share f = 1/2 (T = C1 u / (1 - C2 u^2), u = c^(d0 / l)): with l in [2.9, 7.8] mm (red at albedo 0.8 ...
    0.9) and d0 = 4 mm that is 0.5^-0.38 ... 0.5^0.49, i.e. within [0.70, 1.31], padded to [0.65, 1.4]
    for the near-field factor (< 4 % here).  Millimetres averaged linearly read 31.5 mm, which transmits
    under a tenth of it, and fail."""
    from skin_shading.core import thickness, transmission

    texels = np.array([[3.0, 60.0], [60.0, 3.0]])
    for albedo in (0.8, 0.9):
        mean_t = transmission.transmittance(texels, albedo=albedo).mean(axis=(0, 1))[0]
        code = thickness.encode_thickness(texels).mean()
        read = transmission.transmittance_from_code(code, albedo=albedo)[0]
        assert 0.65 <= read / mean_t <= 1.4, (albedo, read, mean_t)
        linear_mm = transmission.transmittance(texels.mean(), albedo=albedo)[0]
        assert linear_mm / mean_t < 0.1, (albedo, linear_mm, mean_t)


def test_plan_turns_transmission_on_for_a_back_lit_5mm_slab():
    """The thin-part test follows the model: a 5 mm slab (every texel 5 mm: no texel or area under 3 mm)
    lit from behind gets the transmission, since red T(5 mm) = 0.08-0.10 is far above the visible 1/255;
    a 60 mm one (T < 1/255 at every albedo up to 0.9) does not.  The earlier test (texels under 3 mm)
    turned the 5 mm slab off."""
    from skin_shading.core.thickness import thickness_stats

    for d, want in ((5.0, True), (60.0, False)):
        stats = thickness_stats(np.full(64, d))
        stats["thin_area_fraction"] = 0.0  # none of it under 3 mm by area either
        on, effect = _plan((-0.9,), stats=stats, pixels=400.0)
        assert on is want, (d, effect.reason)


def test_the_thickness_map_says_its_own_encoding(bpy_module, scene, addon):
    """The map is read by what its image says it holds, so that it is read right without its record (an
    image appended or relinked alone, a record copied from an older bake): an image stamped with the code
    feeds the group's Thickness Code straight from its red channel even when the record names no encoding;
    an unstamped image under a record without one is an older mm map, encoded in the shader ("-d / d0");
    an encoding this version does not know is refused with a message, not read as another.  Wrong
    implementations caught: the record alone deciding (the first case reads the code as mm: d <= 1 mm, a
    back-lit part glowing at T(<1 mm)), or the stamp ignored when unknown (the third)."""
    from skin_shading.blender import surface
    from skin_shading.blender.transmission import THICKNESS_ENCODING_KEY
    from skin_shading.core import thickness
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    plane, image = _thin_plane(bpy, scene)
    _sun(bpy, (0.3, 0.0, -1.0))
    record = json.loads(plane[surface.BAKE_KEY])
    assert "thickness_encoding" not in record  # as a bake from before the code recorded

    def thickness_source():
        result = addon.apply_skin_material(plane, "PRE_INTEGRATED", lod_pixels=LOD, specular="PAPER",
                                           overrides={"transmission": True})
        tree = result.material.node_tree
        link = tree.nodes["Skin Material"].inputs["Thickness Code"].links[0]
        return link.from_node.name, {n.name for n in tree.nodes}

    image[THICKNESS_ENCODING_KEY] = thickness.THICKNESS_ENCODING
    source, names = thickness_source()
    assert source == "Skin Thickness Red" and "-d / d0" not in names, (source, names)
    del image[THICKNESS_ENCODING_KEY]
    source, names = thickness_source()
    assert source == "Skin Thickness Code" and "-d / d0" in names, (source, names)
    image[THICKNESS_ENCODING_KEY] = "exp(-d/9mm)"
    with pytest.raises(SkinShadingError, match="bake the thickness again"):
        thickness_source()

