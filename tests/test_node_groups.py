"""The node groups, rendered by EEVEE, against numpy versions of the same algorithms.

Each case renders a sweep plane (see sweeps.py) whose pixels cover N.L in [-1, 1], a range of
view directions and (for Algorithm 2) curvatures, and compares every pixel of the group's output
with ``skin_shading.core.shading`` evaluated at the pixel centres: max error <= 1e-3.
"""

from __future__ import annotations

import numpy as np
import pytest
import sweeps

SIZE = 48
TOLERANCE = 1e-3
LUT_SIZE = 64

WRAP_CASES = {
    "defaults": {},
    "wrap 0, width 0": {"Wrap": 0.0, "Scatter Width": 0.0},
    "wrap 1, width 1": {"Wrap": 1.0, "Scatter Width": 1.0},
    "shininess 0": {"Shininess": 0.0},
    "shininess 1e4": {"Shininess": 1.0e4},
    "zero-length normal": {"Normal": (0.0, 0.0, 0.0)},
}

PRE_CASES = {
    "defaults": {},
    "no softening": {"Red Softening": 0.0, "Green Softening": 0.0, "Blue Softening": 0.0},
    "full softening, ambient 1": {"Red Softening": 1.0, "Green Softening": 1.0, "Blue Softening": 1.0,
                                  "Ambient Amount": 1.0},
    "specular alpha 0": {"Specular Alpha": 0.0},
    "specular alpha 1": {"Specular Alpha": 1.0},
    "zero-length normals": {"Normal": (0.0, 0.0, 0.0), "Smooth Normal": (0.0, 0.0, 0.0)},
}
BAKED = "baked normals"
SINGLE = "single normal"
#: The material's own per-light variant (``material_instance``): baked normals that arrive as unit vectors, the
#: LUT's rows as inputs.
BAKED_UNIT = "baked normals, material instance"

LIGHT = (0.0, 0.0, 1.0)
ALBEDO = (0.9, 0.6, 0.5, 1.0)
LIGHT_COLOR = (1.0, 0.9, 0.8, 1.0)


def _check(rendered, expected, label, output_dir):
    rgb = rendered[..., :3].astype(np.float64)
    assert np.all(np.isfinite(rgb)), f"{label}: NaN or Inf pixels"
    assert rgb.min() >= 0.0, f"{label}: negative pixels ({rgb.min()})"
    error = np.abs(rgb - expected)
    worst = np.unravel_index(np.argmax(error), error.shape)
    if error.max() > TOLERANCE:
        np.save(output_dir / f"{label}_received.npy", rgb)
        np.save(output_dir / f"{label}_expected.npy", expected)
    assert error.max() <= TOLERANCE, f"{label}: max error {error.max():.2e} at pixel {worst}"


def _without(wiring, constants):
    """The sweep's per-pixel wiring minus the inputs a case sets to a constant."""
    return lambda b, x, y: {k: v for k, v in wiring(b, x, y).items() if k not in constants}


def _constant_or(params, name, swept):
    if name in params:
        return np.broadcast_to(np.asarray(params[name], dtype=np.float64), swept.shape)
    return swept


@pytest.fixture(scope="module")
def lut():
    from skin_shading.core.lut import generate

    return generate(LUT_SIZE, LUT_SIZE)


def _wrap_inputs(b, x, y):
    return {"Normal": sweeps.angle_normal(b, x, sweeps.NORMAL_SCALE),
            "View Direction": sweeps.angle_normal(b, y, sweeps.VIEW_SCALE)}


def _cases(cases, distinct):
    """The parametrisation of ``cases``: those not in ``distinct`` (the same nodes as another case, other
    numbers) marked ``repeat_case`` (the first Blender version only; tests/conftest.py)."""
    return [case if case in distinct else pytest.param(case, marks=pytest.mark.repeat_case) for case in cases]


@pytest.mark.parametrize("case", _cases(WRAP_CASES, ("defaults", "zero-length normal")))
def test_wrap_lighting_matches_numpy(bpy_module, case, output_dir):
    bpy = bpy_module
    from skin_shading.blender import nodes, render
    from skin_shading.core import shading

    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    group = nodes.ensure_group(nodes.record("WRAP", {}))
    params = {"Light Direction": LIGHT, "Albedo": ALBEDO, "Light Color": LIGHT_COLOR, **WRAP_CASES[case]}
    material, node, emission = sweeps.sweep_material(bpy, plane, group, params, _without(_wrap_inputs, params))
    x, y = sweeps.pixel_centres(SIZE, SIZE)
    normal = _constant_or(params, "Normal", np.stack([np.sin(np.pi * x), 0 * x, np.cos(np.pi * x)], axis=-1))
    view = np.stack([np.sin(0.5 * np.pi * y), 0 * y, np.cos(0.5 * np.pi * y)], axis=-1)
    expected = shading.wrap_lighting(
        normal, np.broadcast_to(LIGHT, normal.shape), view, albedo=ALBEDO[:3], light_color=LIGHT_COLOR[:3],
        wrap=params.get("Wrap", 0.5), scatter_width=params.get("Scatter Width", 0.3),
        shininess=params.get("Shininess", 40.0))
    outputs = ["Final Color"] + (["Diffuse", "Scatter", "Specular"] if case == "defaults" else [])
    for output in outputs:
        sweeps.emit(material, node, emission, output)
        rendered = render.render_pixels(scene)
        want = expected["final"] if output == "Final Color" else np.repeat(expected[output.lower()][..., None], 3, -1)
        _check(rendered, want, f"wrap {case} {output}", output_dir)


def _pre_inputs(b, x, y):
    curvature = b.math("MULTIPLY", b.math("ADD", y, 1.0), 0.6)  # 0 ... 1.2 / mm: past the LUT's end
    return {"Normal": sweeps.angle_normal(b, x, sweeps.NORMAL_SCALE),
            "Smooth Normal": sweeps.angle_normal(b, x, 0.5 * sweeps.NORMAL_SCALE),
            "Curvature": curvature}


VIEW = (np.sin(0.3), 0.0, np.cos(0.3))


def _baked_inputs(b, x, y):
    """Three different per-channel normals, tilted by 0.5, 0.75 and 1 times the detailed angle."""
    inputs = _pre_inputs(b, x, y)
    del inputs["Smooth Normal"]
    for channel, scale in (("Red", 0.5), ("Green", 0.75), ("Blue", 1.0)):
        inputs[f"{channel} Normal"] = sweeps.angle_normal(b, x, scale * sweeps.NORMAL_SCALE)
    return inputs


def _baked_instance_inputs(b, x, y):
    """The baked inputs and the LUT's rows of their curvature, which the material_instance variant takes in
    place of the curvature (LutAxes' rows, built here from the axis definition, not from Graph.lut_rows)."""
    inputs = _baked_inputs(b, x, y)
    s = b.math("MINIMUM", b.math("MAXIMUM", inputs["Curvature"], 0.0), 1.0)  # r_min = 1 mm
    position = b.math("MULTIPLY", s, LUT_SIZE - 1.0)
    first = b.math("FLOOR", b.math("MINIMUM", position, LUT_SIZE - 2.0))
    row = b.math("DIVIDE", first, float(LUT_SIZE))
    inputs.update({"LUT Row v0": b.math("ADD", row, 0.5 / LUT_SIZE), "LUT Row v1": b.math("ADD", row, 1.5 / LUT_SIZE),
                   "LUT Row Weight": b.math("SUBTRACT", position, first)})
    return inputs


def _single_inputs(b, x, y):
    inputs = _pre_inputs(b, x, y)
    del inputs["Smooth Normal"]
    return inputs


@pytest.mark.parametrize("case", _cases([*PRE_CASES, BAKED, BAKED_UNIT, SINGLE],
                                        ("defaults", "zero-length normals", BAKED, BAKED_UNIT, SINGLE)))
def test_pre_integrated_matches_numpy(bpy_module, case, lut, output_dir):
    bpy = bpy_module
    from skin_shading.blender import images, nodes, render
    from skin_shading.core import shading

    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    image = images.image_from_lut(lut)
    baked = case in (BAKED, BAKED_UNIT)
    mode = {BAKED: "baked", BAKED_UNIT: "baked", SINGLE: "single"}.get(case, "blend")
    params = {"lut_width": LUT_SIZE, "lut_height": LUT_SIZE, "min_radius_mm": 1.0, "normals": mode}
    if case == BAKED_UNIT:  # the sweep's normals, light and view are unit vectors: the same pixels
        params.update(material_instance=True, owner="sweep")
    group = nodes.ensure_group(nodes.record("PRE_INTEGRATED", params), {"lut": image})
    inputs = {"Light Direction": LIGHT, "View Direction": VIEW, "Albedo": ALBEDO, "Light Color": LIGHT_COLOR,
              **PRE_CASES.get(case, {})}
    wiring = {"baked": _baked_inputs, "single": _single_inputs}.get(mode, _pre_inputs)
    if case == BAKED_UNIT:
        wiring = _baked_instance_inputs
    material, node, emission = sweeps.sweep_material(bpy, plane, group, inputs, _without(wiring, inputs))
    x, y = sweeps.pixel_centres(SIZE, SIZE)
    normal = _constant_or(inputs, "Normal", np.stack([np.sin(np.pi * x), 0 * x, np.cos(np.pi * x)], axis=-1))
    smooth = _constant_or(inputs, "Smooth Normal",
                          np.stack([np.sin(0.5 * np.pi * x), 0 * x, np.cos(0.5 * np.pi * x)], axis=-1))
    expected = shading.pre_integrated_skin(
        lut, normal, smooth, np.broadcast_to(LIGHT, normal.shape), np.broadcast_to(VIEW, normal.shape),
        (y + 1.0) * 0.6, albedo=ALBEDO[:3], light_color=LIGHT_COLOR[:3],
        softening=(0.0, 0.0, 0.0) if mode == "single" else (
            inputs.get("Red Softening", 1.0), inputs.get("Green Softening", 0.22), inputs.get("Blue Softening", 0.14)),
        specular_alpha=inputs.get("Specular Alpha", 1 / 128), ambient_amount=inputs.get("Ambient Amount", 0.0),
        channel_normals=[np.stack([np.sin(k * np.pi * x), 0 * x, np.cos(k * np.pi * x)], axis=-1)
                         for k in (0.5, 0.75, 1.0)] if baked else None)
    outputs = ["Final Color"] + (["Diffuse", "Specular"] if case == "defaults" else [])
    for output in outputs:
        sweeps.emit(material, node, emission, output)
        rendered = render.render_pixels(scene)
        _check(rendered, expected[output.split()[0].lower()], f"pre {case} {output}", output_dir)
        if baked and output == "Final Color":
            # The same comparison with the red channel's normal replaced by the detailed one must fail.
            detailed_red = shading.pre_integrated_skin(
                lut, normal, smooth, np.broadcast_to(LIGHT, normal.shape), np.broadcast_to(VIEW, normal.shape),
                (y + 1.0) * 0.6, albedo=ALBEDO[:3], light_color=LIGHT_COLOR[:3],
                channel_normals=[normal] + [np.stack([np.sin(k * np.pi * x), 0 * x, np.cos(k * np.pi * x)], axis=-1)
                                            for k in (0.75, 1.0)])["final"]
            assert np.abs(rendered[..., :3] - detailed_red).max() > 2 * TOLERANCE


MIX_CASES = {
    "analytic": {},
    "eevee lambert": {"eevee_lambert": True},
    "shadowed": {"shadows": True},
    "shadowed, penumbra scattering": {"shadows": True, "shadow_scatter": True},
    # the material's variant: a unit geometry normal (the sweep's is), the Lambert term and the factors as inputs
    "shadowed, material instance": {"shadows": True, "material_instance": True},
}
MIX_CONSTANTS = {"Diffuse": (1.3, 1.4, 1.5, 1.0), "Specular": (0.3, 0.4, 0.5, 1.0), "Radiance": (0.3, 0.25, 0.2, 1.0),
                 "Light Direction": (0.0, 0.0, 1.0), "Terminator Width": 0.15,
                 "Diffuse Factor": 0.8, "Specular Factor": 0.6}  # (the factors: the material_instance variant's)


def _mix_inputs(b, x, y):
    """Visibility 0 ... 1 along x, the geometric N.L from -0.31 to 1 along y (the terminator band), the
    Lambert normal tilted along x, the penumbra from 0.3 to 330 mm along y (past the LUT's both ends)."""
    return {"Visibility": b.math("MULTIPLY", b.math("ADD", x, 1.0), 0.5),
            "Geometry Normal": sweeps.angle_normal(b, y, 0.6 * np.pi),
            "Lambert Normal": sweeps.angle_normal(b, x, 0.5 * np.pi),
            "Lambert": b.math("COSINE", b.math("MULTIPLY", x, 0.5 * np.pi)),  # that normal's N_s.L, >= 0 here
            "Penumbra Width": b.math("MULTIPLY", b.math("EXPONENT", b.math("MULTIPLY", y, 3.5)), 10.0)}


@pytest.mark.parametrize("case", list(MIX_CASES))
def test_light_mix_matches_numpy(bpy_module, case, output_dir):
    """Skin Light Mix, every variant, against ``shading.light_mix``; in the scattering variant the same
    comparison with the shadow LUT bypassed (S = V) must fail."""
    bpy = bpy_module
    from skin_shading.blender import images, nodes, render
    from skin_shading.core import lut as lut_core
    from skin_shading.core import shading

    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    params = dict(MIX_CASES[case])
    axes = lut_core.ShadowLutAxes()
    bound = {}
    if params.get("shadow_scatter"):
        params.update(shadow_lut_width=axes.width, shadow_lut_height=axes.height, shadow_min_mm=axes.min_width_mm,
                      shadow_max_mm=axes.max_width_mm, owner="sweep")
        bound["shadow_lut"] = images.owned_shadow_lut_image("sweep shadow LUT", axes, lut_core.DEON_SKIN, "sweep")
    group = nodes.ensure_group(nodes.record("LIGHT_MIX", params), bound)
    sockets = {socket.name for socket in group.interface.items_tree if getattr(socket, "in_out", "") == "INPUT"}
    wiring = lambda b, x, y: {k: v for k, v in _mix_inputs(b, x, y).items() if k in sockets}  # noqa: E731
    material, node, emission = sweeps.sweep_material(
        bpy, plane, group, {k: v for k, v in MIX_CONSTANTS.items() if k in sockets}, wiring)
    x, y = sweeps.pixel_centres(SIZE, SIZE)
    angle = lambda coord, scale: np.stack([np.sin(scale * coord), 0 * coord, np.cos(scale * coord)], axis=-1)  # noqa: E731
    shape = x.shape + (3,)
    shadows = bool(params.get("shadows"))
    table = lut_core.generate_shadow_lut(axes) if params.get("shadow_scatter") else None

    def expected(shadow_lut):
        return shading.light_mix(
            np.broadcast_to(MIX_CONSTANTS["Diffuse"][:3], shape), np.broadcast_to(MIX_CONSTANTS["Specular"][:3], shape),
            np.broadcast_to(MIX_CONSTANTS["Radiance"][:3], shape), np.broadcast_to((0.0, 0.0, 1.0), shape),
            lambert_normal=angle(x, 0.5 * np.pi) if (shadows or params.get("eevee_lambert")) else None,
            geometry_normal=angle(y, 0.6 * np.pi), visibility=(x + 1.0) * 0.5 if shadows else None,
            shadow_lut=shadow_lut, penumbra_mm=np.exp(3.5 * y) * 10.0)

    want = dict(zip(("Scatter", "Specular"), expected((table, axes) if table is not None else None)))
    if params.get("material_instance"):  # its outputs come scaled by the light's factors
        want = {"Scatter": want["Scatter"] * MIX_CONSTANTS["Diffuse Factor"],
                "Specular": want["Specular"] * MIX_CONSTANTS["Specular Factor"]}
    for output in ("Scatter", "Specular"):
        sweeps.emit(material, node, emission, output)
        rendered = render.render_pixels(scene)
        _check(rendered, want[output], f"mix {case} {output}", output_dir)
        if output == "Scatter" and table is not None:
            bypassed = expected(None)[0]
            assert np.abs(rendered[..., :3] - bypassed).max() > 2 * TOLERANCE
