"""The cheaper LUT samplings of Skin Pre-Integrated (``lut_sampling``): each one's numpy twin, its error
against the exact LUT, and EEVEE's render of each against its twin (max error <= 1e-3, as
tests/test_node_groups.py checks the default).  Also what EEVEE's Linear and Cubic image sampling do to a
LUT (``test_eevee_linear_and_cubic_reads_of_the_lut``) and the option's way through the material.
"""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest
import sweeps

from skin_shading.core import lut as lut_core
from skin_shading.core import lut_fit

SIZE = 48
TOLERANCE = 1e-3
LUT_SIZE = 64
DEFINITION = Path(__file__).resolve().parent.parent / "node_groups" / "skin_pre_integrated.py"
LIGHT = (0.0, 0.0, 1.0)
VIEW = (np.sin(0.3), 0.0, np.cos(0.3))
ALBEDO = (0.9, 0.6, 0.5, 1.0)
LIGHT_COLOR = (1.0, 0.9, 0.8, 1.0)


@pytest.fixture(scope="module")
def stored_fit():
    return lut_fit.AnalyticFit.from_params(runpy.run_path(str(DEFINITION))["ANALYTIC_FIT"])


@pytest.fixture(scope="module")
def lut256():
    return lut_core.generate(256, 256)


@pytest.fixture(scope="module")
def lut():
    return lut_core.generate(LUT_SIZE, LUT_SIZE)


# -- numpy: the variants and their errors ---------------------------------------------------------------

def test_lut_is_odd_plus_even_in_ndotl(lut256):
    """What the closed form is built on: D(x) - D(-x) = 2 x k(s), exactly (to float32), every row."""
    d = lut256.data.astype(np.float64)
    x = lut256.axes.ndotl_at()
    odd = 0.5 * (d - d[:, ::-1])
    k = odd[:, -1, :]
    assert np.abs(odd - x[None, :, None] * k[:, None, :]).max() < 1e-6


def test_analytic_error_over_the_lut_domain(stored_fit, lut256):
    """The stored closed form against the d'Eon ring LUT over N.L in [-1, 1] and s in [0, 1]: within
    1e-3 of the exact D and of the LUT's values at every texel centre; against the LUT read bilinearly,
    within the bilinear LUT's own error (1.96e-3 at the terminator of flat skin, where the LUT's kink falls
    between two texel centres) plus its own.  (``python -m evaluation.bench_shading --fit``
    refits them from the LUT, 1-2 minutes: the suite checks what the stored fit achieves, not its provenance.)"""
    found = lut_fit.errors(stored_fit, lut256)
    print("analytic vs the LUT:", json.dumps(found))
    assert max(found["exact"]) <= 6e-4 and max(found["exact"][1:]) <= 2e-4, found
    assert max(found["texels"]) <= 6e-4, found
    assert max(found["bilinear"]) <= max(found["lut_exact"]) + max(found["exact"]), found
    assert 1.9e-3 < max(found["lut_exact"]) < 2.0e-3  # the bilinear LUT's own error, measured
    assert np.allclose(stored_fit.max_error, found["exact"], atol=5e-5)  # what the definition says it is


def test_analytic_is_saturate_on_flat_skin_and_stays_in_range(stored_fit):
    x = np.linspace(-1.0, 1.0, 2001)
    flat = lut_fit.evaluate(stored_fit, x, 0.0)
    assert np.array_equal(flat, np.repeat(np.clip(x, 0.0, 1.0)[:, None], 3, axis=1))
    t, s = np.meshgrid(np.linspace(-1.2, 1.2, 241), np.linspace(-0.5, 2.0, 126))
    values = lut_fit.evaluate(stored_fit, t, s)
    assert np.all(np.isfinite(values)) and values.min() >= 0.0 and values.max() <= 1.0


def test_analytic_fits_another_profile(lut256):
    """A LUT of another profile (Jensen's skin 1) gets its own fit within 1e-3 of its exact D."""
    from skin_shading.core.profile import PRESETS

    other = lut_core.generate(64, 64, profile=PRESETS["JENSEN_SKIN1"])
    fitted = lut_fit.fit(other, iterations=25, oversample=2)
    found = lut_fit.errors(fitted, other)
    assert max(found["exact"]) <= 1e-3, found


def test_shared_gb_changes_blue_only_where_the_normals_differ(lut):
    x = np.linspace(-1.0, 1.0, 101)
    curvature = np.full_like(x, 0.4)
    same = lut_fit.diffuse(lut, [x, x, x], curvature, "shared_gb")
    assert np.array_equal(same, lut_fit.diffuse(lut, [x, x, x], curvature, "bilinear4"))
    blue = np.clip(x + 0.1, -1, 1)
    shared = lut_fit.diffuse(lut, [x, x, blue], curvature, "shared_gb")
    exact = lut_fit.diffuse(lut, [x, x, blue], curvature, "bilinear4")
    assert np.array_equal(shared[..., :2], exact[..., :2])
    assert np.allclose(np.abs(shared - exact)[..., 2], lut_fit.shared_gb_error(lut, x, blue, curvature))
    assert np.abs(shared - exact)[..., 2].max() > 0.05  # a tenth in N.L moves blue's D by up to 0.1


def test_unknown_sampling_is_refused(lut):
    with pytest.raises(ValueError, match="unknown LUT sampling"):
        lut_fit.diffuse(lut, [0.0, 0.0, 0.0], 0.1, "nearest")
    with pytest.raises(ValueError, match="unknown LUT sampling"):
        runpy.run_path(str(DEFINITION))["group_name"]({"lut_sampling": "nearest"})


# -- EEVEE: each variant against its twin -----------------------------------------------------------------

def _check(rendered, expected, label, output_dir, tolerance=TOLERANCE):
    rgb = rendered[..., :3].astype(np.float64)
    assert np.all(np.isfinite(rgb)), f"{label}: NaN or Inf pixels"
    error = np.abs(rgb - expected)
    if error.max() > tolerance:
        np.save(output_dir / f"{label}_received.npy", rgb)
        np.save(output_dir / f"{label}_expected.npy", expected)
    worst = np.unravel_index(np.argmax(error), error.shape)
    assert error.max() <= tolerance, f"{label}: max error {error.max():.2e} at pixel {worst}"
    return float(error.max())


class _Anisotropy:
    """EEVEE's anisotropic filtering for the block (restored after): llvmpipe filters every Linear read of a
    sampler with anisotropy on with its elliptical (Gaussian-weighted) footprint, even magnified, so a read
    is the bilinear only with it off (FILTER_0); Blender's default is FILTER_2.

    Where the level lives depends on the version.  Up to 5.0 renders use the Preferences' Anisotropic
    Filtering (``preferences.system.anisotropic_filter``; set it after ``read_factory_settings``, which
    resets the preferences).  5.2 renders ignore that preference (FILTER_0 and FILTER_16 there read as
    FILTER_2 does) and use the scene's own ``scene.render.anisotropic_filter`` (new in 5.2, "Quality of
    anisotropic filtering in materials", default FILTER_2): that one is set where it exists.
    ``value`` None leaves the level as it is."""

    def __init__(self, bpy, scene, value):
        render = scene.render
        self.owner = render if hasattr(render, "anisotropic_filter") else bpy.context.preferences.system
        self.value = value

    def __enter__(self):
        self.saved = self.owner.anisotropic_filter
        if self.value is not None:
            self.owner.anisotropic_filter = self.value

    def __exit__(self, *exc):
        self.owner.anisotropic_filter = self.saved


def _angle(coord, scale):
    return np.stack([np.sin(scale * coord), 0 * coord, np.cos(scale * coord)], axis=-1)


#: The sweep of tests/test_node_groups.py (N.L over [-1, 1], curvature 0 ... 1.2 / mm) and, for the Linear
#: reads, a slow one whose LUT coordinates move less than a texel per pixel (EEVEE would read a mip
#: level otherwise): the light at 90 degrees, normals tilted by 0.6 x (so N.L = sin(0.6 x) over the
#: terminator), curvature 0 ... 0.6 / mm.
SWEEPS = {"full": {"light": LIGHT, "scale": np.pi, "curvature": 0.6},
          "slow": {"light": (1.0, 0.0, 0.0), "scale": 0.6, "curvature": 0.3}}
CASES = [(mode, sampling) for mode in ("blend", "baked", "single") for sampling in ("linear", "shared_gb", "analytic")
         if not (mode == "single" and sampling == "shared_gb")]


#: Every sampling with baked normals (the default), every mode once: the other cases compose the same two parts.
DISTINCT_CASES = {("baked", "linear"), ("baked", "shared_gb"), ("baked", "analytic"), ("blend", "linear"),
                  ("single", "analytic")}


@pytest.mark.parametrize("mode, sampling", [case if case in DISTINCT_CASES else
                                            pytest.param(*case, marks=pytest.mark.repeat_case) for case in CASES])
def test_variant_matches_its_twin(bpy_module, mode, sampling, lut, stored_fit, output_dir):
    bpy = bpy_module
    from skin_shading.blender import images, nodes, render

    sweep = SWEEPS["slow" if sampling == "linear" else "full"]
    scale, curvature_scale = sweep["scale"], sweep["curvature"]
    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    params = {"lut_width": LUT_SIZE, "lut_height": LUT_SIZE, "min_radius_mm": 1.0, "normals": mode,
              "lut_sampling": sampling}
    group = nodes.ensure_group(nodes.record("PRE_INTEGRATED", params), {"lut": images.image_from_lut(lut)})
    assert group.name.startswith("Skin Pre-Integrated (")
    images_in = [n for n in group.nodes if n.type == "TEX_IMAGE"]
    assert len(images_in) == {"linear": 1 if mode == "single" else 3, "shared_gb": 8, "analytic": 0}[sampling]

    def wiring(b, x, y):
        inputs = {"Normal": sweeps.angle_normal(b, x, scale),
                  "Curvature": b.math("MULTIPLY", b.math("ADD", y, 1.0), curvature_scale)}
        if mode == "blend":
            inputs["Smooth Normal"] = sweeps.angle_normal(b, x, 0.5 * scale)
        if mode == "baked":
            for channel, k in (("Red", 0.5), ("Green", 0.75), ("Blue", 1.0)):
                inputs[f"{channel} Normal"] = sweeps.angle_normal(b, x, k * scale)
        return inputs

    constants = {"Light Direction": sweep["light"], "View Direction": VIEW, "Albedo": ALBEDO,
                 "Light Color": LIGHT_COLOR}
    material, node, emission = sweeps.sweep_material(bpy, plane, group, constants, wiring)
    x, y = sweeps.pixel_centres(SIZE, SIZE)
    normal = _angle(x, scale)
    twin = lut_fit.pre_integrated_skin(
        lut, normal, _angle(x, 0.5 * scale), np.broadcast_to(sweep["light"], normal.shape),
        np.broadcast_to(VIEW, normal.shape), (y + 1.0) * curvature_scale, sampling=sampling, fit_=stored_fit,
        single=mode == "single", albedo=ALBEDO[:3], light_color=LIGHT_COLOR[:3],
        channel_normals=[_angle(x, k * scale) for k in (0.5, 0.75, 1.0)] if mode == "baked" else None)
    # Linear reads: N.L is no interpolant, and on the quads that straddle the plane's two triangles (its
    # diagonal) llvmpipe's derivatives of it pick a coarser mip: those pixels are measured, not held to
    # the tolerance; so is Blender's default anisotropy (llvmpipe's elliptical filter is no bilinear).
    diagonal = np.abs(np.subtract.outer(np.arange(SIZE), np.arange(SIZE))) <= 1
    if sampling == "linear":
        sweeps.emit(material, node, emission, "Diffuse")
        with _Anisotropy(bpy, scene, "FILTER_2"):
            off = np.abs(render.render_pixels(scene)[..., :3] - twin["diffuse"]).max(axis=-1)
        print(f"{mode} linear, anisotropic filtering 2x: max |D - twin| {off[~diagonal].max():.2e} "
              f"({off[diagonal].max():.2e} on the diagonal)")
        if _llvmpipe():
            assert off[~diagonal].max() > TOLERANCE
    for output in ("Final Color", "Diffuse"):
        sweeps.emit(material, node, emission, output)
        with _Anisotropy(bpy, scene, "FILTER_0" if sampling == "linear" else None):
            rendered = render.render_pixels(scene)
        want = twin[output.split()[0].lower()]
        if sampling == "linear":
            edge = np.abs(rendered[..., :3] - want).max(axis=-1)[diagonal].max()
            print(f"{mode} linear {output}: max error on the triangles' shared edge {edge:.2e}")
            rendered, want = rendered[~diagonal], want[~diagonal]
        error = _check(rendered, want, f"{mode} {sampling} {output}", output_dir)
        print(f"{mode} {sampling} {output}: max error against the twin {error:.2e}")
        if output == "Diffuse" and sampling != "linear":
            # The twin that reads every channel at its own normal with the default sampling: the
            # analytic variant is within its fit of it; shared_gb, with distinct blue and green normals
            # (blend, baked), must be farther than the tolerance.
            exact = lut_fit.pre_integrated_skin(
                lut, normal, _angle(x, 0.5 * scale), np.broadcast_to(sweep["light"], normal.shape),
                np.broadcast_to(VIEW, normal.shape), (y + 1.0) * curvature_scale, single=mode == "single",
                channel_normals=[_angle(x, k * scale) for k in (0.5, 0.75, 1.0)] if mode == "baked" else None)
            off = np.abs(rendered[..., :3] - exact["diffuse"]).max()
            print(f"{mode} {sampling}: max |D - bilinear4's D| {off:.2e}")
            if sampling == "shared_gb":
                assert off > 2 * TOLERANCE


@pytest.mark.parametrize("sampling", ["linear", "shared_gb", "analytic"])
def test_variant_reads_back_as_its_source(bpy_module, fresh_scene, sampling, lut):
    """Build -> dump reproduces each variant's recorded graph (the analytic one links float sockets into
    vector inputs and sets RGB constants on vector sockets)."""
    from skin_shading.blender import images, nodes
    from skin_shading.core.nodegraph import Graph

    bound = {"lut": images.image_from_lut(lut)}
    graph = nodes.record("PRE_INTEGRATED", {"lut_width": LUT_SIZE, "lut_height": LUT_SIZE, "min_radius_mm": 1.0,
                                            "normals": "baked", "lut_sampling": sampling})
    tree = nodes.ensure_group(graph, bound)
    assert Graph.rounded(nodes.dump(tree, graph, bound)) == Graph.rounded(graph.to_data())


# -- EEVEE: what Linear and Cubic image sampling do to a LUT ---------------------------------------------------

#: Texels per pixel the lookup's coordinates move (in u and v alike); EEVEE takes the mip level from it.
RATES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
READ_SIZE = 32


def _read_material(bpy, plane, image, interpolation, t0, s0, span):
    """u, v of the LUT's grid coordinates t = t0 + span (x + 1) / 2, s = s0 + span (y + 1) / 2, read by one
    Image Texture node of ``interpolation``, emitted."""
    material = bpy.data.materials.new(f"read {interpolation}")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    coords = tree.nodes.new("ShaderNodeTexCoord")
    separate = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(coords.outputs["Object"], separate.inputs["Vector"])
    b = sweeps._Builder(tree)
    width, height = image.size

    def axis(coord, start, size):  # (0.5 + t (size - 1)) / size with t = start + span (coord + 1) / 2
        node = tree.nodes.new("ShaderNodeMath")
        node.operation = "MULTIPLY_ADD"
        tree.links.new(coord, node.inputs[0])
        node.inputs[1].default_value = 0.5 * span * (size - 1) / size
        node.inputs[2].default_value = (0.5 + (start + 0.5 * span) * (size - 1)) / size
        return node.outputs[0]

    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.interpolation = interpolation
    texture.extension = "EXTEND"
    tree.links.new(b.xyz(axis(separate.outputs["X"], t0, width), axis(separate.outputs["Y"], s0, height), 0.0),
                   texture.inputs["Vector"])
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(texture.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    plane.data.materials.clear()
    plane.data.materials.append(material)
    return material


def _llvmpipe():
    import gpu

    try:
        return "llvmpipe" in gpu.platform.renderer_get().lower()
    except Exception:  # no GPU module in this build
        return False


@pytest.mark.evaluation  # a study of EEVEE's samplers behind the cheaper samplings' figures: the newest Blender only
def test_eevee_linear_and_cubic_reads_of_the_lut(bpy_module, lut256, output_dir):
    """One Image Texture read of the 256 x 256 LUT at the group's half-texel-corrected coordinates (affine in
    the pixel, as a UV map is), over a window at the terminator of flat skin (t = 0.5, s from 0) that
    moves ``rate`` texels per pixel, with EEVEE's anisotropic filtering off and at its default (2x): the
    Preferences' Anisotropic Filtering up to 5.0, the scene's ``render.anisotropic_filter`` on 5.2, whose
    renders ignore the preference (``_Anisotropy``; measured on 5.2.4: with only the preference off, every
    read below is the 2x one to three digits, the 0 / 1 step off by 0.11):

    - Linear is ``textureGrad`` with a mipmapped sampler.  Anisotropy off: the exact bilinear (within the
      half-float LUT texture's rounding, <= 2.4e-4) while the window moves at most a texel a pixel
      (magnified: mip 0: 4e-5 to 9e-5), a blurred mip level beyond (1.0e-3 at 8 texels a pixel here, where
      the LUT is smooth); on llvmpipe the quads that straddle two triangles (the plane's diagonal, measured
      apart) read a coarser mip already at a quarter texel a pixel (6.7e-4; 2.8e-3 at a texel a pixel);
    - Cubic is four bilinear taps at mip level 0 (``texture_bicubic``): the cubic B-spline of the texels
      (``lut_fit.cubic_bspline``, within the half-float rounding) at every rate and on the diagonal too, not
      the bilinear: 1.3e-3 off at the N.L = 1 edge (the clamp to the edge bends it), 7e-4 at the terminator;
    - bilinear weights: a 0 / 1 step (float32 texture) read Linear gives the weight itself: llvmpipe's
      are float (exact); GPUs' texture units keep 8 fractional bits (1/256 of a texel), which on this LUT
      moves D by at most max |D(j+1) - D(j)| / 512 = 1.5e-5;
    - anisotropy on, llvmpipe filters every filtered read (Linear, and Cubic's taps) with its elliptical,
      Gaussian-weighted footprint even when magnified: the step's weights are off by up to 0.11, the LUT's
      reads by 8.3e-4 at a texel a pixel (9e-5 with it off), and on the diagonal from 2 texels a pixel it reads the wrong
      texels altogether (0.96).

    ``./run test`` runs it on the newest Blender only (marked ``evaluation``: it measures EEVEE's samplers for the
    cheaper samplings' figures, and costs about a minute a version); the preference's path (up to 5.0) was last
    checked on 4.2.23 on 2026-12-22 (``SKIN_BLENDER=4.2 ./run test tests/test_shading_variants.py``).
    """
    bpy = bpy_module
    from skin_shading.blender import images, render

    scene, plane = sweeps.make_sweep_scene(bpy, READ_SIZE)
    image = images.image_from_lut(lut256)
    x, y = sweeps.pixel_centres(READ_SIZE, READ_SIZE)
    table = lut256.data
    step = np.zeros((4, 4, 3), dtype=np.float32)
    step[:, 2:] = 1.0
    step_image = images.owned_lut_image("Skin test 0-1 step", step, "step")
    step_image.use_half_precision = False
    found = {}

    diagonal = np.abs(np.subtract.outer(np.arange(READ_SIZE), np.arange(READ_SIZE))) <= 1

    def read(image_, interpolation, t0, s0, span, twin_table, key):
        _read_material(bpy, plane, image_, interpolation, t0, s0, span)
        rendered = render.render_pixels(scene)[..., :3].astype(np.float64)
        t, s = t0 + span * (x + 1) / 2, s0 + span * (y + 1) / 2
        twins = {"bilinear": lut_fit.bilinear(twin_table, t, s)}
        if interpolation == "Cubic":
            twins["bspline"] = lut_fit.cubic_bspline(twin_table, t, s)
        for name, twin in twins.items():
            error = np.abs(rendered - twin).max(axis=-1)
            found[key + (name,)] = float(error[~diagonal].max())
            found[key + (name, "diagonal")] = float(error[diagonal].max())

    for anisotropy in ("FILTER_0", "FILTER_2"):
        with _Anisotropy(bpy, scene, anisotropy):
            for interpolation in ("Linear", "Cubic"):
                for rate in RATES:
                    span = rate * READ_SIZE / (lut256.axes.width - 1)
                    read(image, interpolation, 0.5 - 0.5 * span, 0.0, span, table, (anisotropy, interpolation, rate))
            span = 0.25 * READ_SIZE / (lut256.axes.width - 1)  # the N.L = 1 edge, magnified
            read(image, "Cubic", 1.0 - span, 0.5, span, table, (anisotropy, "Cubic", "edge"))
            # the step: the window covers texel centres 1 to 2 over 32 pixels (1/32 texel a pixel)
            read(step_image, "Linear", 1.0 / 3.0, 0.0, 1.0 / 3.0, step, (anisotropy, "Linear", "0-1 step"))
    table_text = {" ".join(str(k) for k in key): f"{value:.2e}" for key, value in found.items()}
    (output_dir / "reads.json").write_text(json.dumps(table_text, indent=1))
    print("EEVEE reads of the LUT, max error:", json.dumps(table_text, indent=1))
    off = "FILTER_0"
    for rate in RATES:
        if rate <= 1.0:
            assert found[(off, "Linear", rate, "bilinear")] <= 3e-4, (rate, found)
        assert max(found[(off, "Cubic", rate, "bspline")], found[(off, "Cubic", rate, "bspline", "diagonal")]) <= TOLERANCE
    assert found[(off, "Linear", 8.0, "bilinear")] > 5 * found[(off, "Linear", 1.0, "bilinear")], found  # mips
    assert found[(off, "Cubic", "edge", "bilinear")] > TOLERANCE >= found[(off, "Cubic", "edge", "bspline")], found
    assert found[(off, "Linear", "0-1 step", "bilinear")] < 1e-6, found  # float weights
    if _llvmpipe():
        # quads across the plane's two triangles: the derivatives there pick a coarser mip (1 texel a pixel)
        assert found[(off, "Linear", 1.0, "bilinear", "diagonal")] > TOLERANCE, found
        assert found[("FILTER_2", "Linear", "0-1 step", "bilinear")] > 0.05, found  # the elliptical filter
        assert found[("FILTER_2", "Linear", 1.0, "bilinear")] > 5 * found[(off, "Linear", 1.0, "bilinear")], found


# -- the option through the material ----------------------------------------------------------------------

def test_lut_sampling_option_builds_its_variant(bpy_module, fresh_scene):
    bpy = bpy_module
    from skin_shading.blender import options as options_module
    from skin_shading.blender.material import apply_skin_material
    from skin_shading.errors import SkinShadingError

    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.05, segments=16, ring_count=8)
    obj = bpy.context.active_object
    bpy.ops.object.light_add(type="SUN")
    bpy.context.view_layer.objects.active = obj
    default = apply_skin_material(obj, "PRE_INTEGRATED", scene=fresh_scene)
    assert options_module.read(default.material).lut_sampling == "bilinear4"
    assert sum(n.type == "TEX_IMAGE" for n in default.group.nodes) == 4  # one normal: four taps
    for sampling, lookups in (("analytic", 0), ("linear", 1), ("shared_gb", 4)):
        result = apply_skin_material(obj, None, scene=fresh_scene, lut_sampling=sampling)
        assert options_module.read(result.material).lut_sampling == sampling
        assert sum(n.type == "TEX_IMAGE" for n in result.group.nodes) == lookups, sampling
        again = apply_skin_material(obj, None, scene=fresh_scene)  # kept by the next apply
        assert options_module.read(again.material).lut_sampling == sampling
    # another profile's LUT gets its own fit (at apply, cached), not the definition's d'Eon coefficients
    other = apply_skin_material(obj, None, scene=fresh_scene, lut_sampling="analytic", profile="JENSEN_SKIN1",
                                lut_size=64)
    poles = sorted(n.inputs[1].default_value for n in other.group.nodes if n.label.startswith("m") and n.type == "MATH"
                   and n.label[1:].isdigit())
    stored = runpy.run_path(str(DEFINITION))["ANALYTIC_FIT"]["poles"]
    assert len(poles) == 3 and not np.allclose(poles, sorted(stored), rtol=1e-3), poles
    with pytest.raises(SkinShadingError, match="LUT sampling"):
        apply_skin_material(obj, None, scene=fresh_scene, lut_sampling="nearest")
    assert options_module.SkinOptions.from_dict({"model": "AUTO"}).lut_sampling == "bilinear4"  # older records


def test_panel_lut_sampling_rebuilds_the_material_and_the_scene_default_carries(bpy_module):
    """The panel's LUT Sampling (``material.skin_shading.lut_sampling``) rebuilds the material with its variant
    (the analytic one reads no LUT), and the scene's default is what a new skin material starts from."""
    bpy = bpy_module
    import skin_shading as addon
    from skin_shading.blender import options as options_module

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    try:
        _check_panel_lut_sampling(bpy, addon, options_module, bpy.context.scene)
    finally:
        addon.unregister()


def _check_panel_lut_sampling(bpy, addon, options_module, fresh_scene):

    def lut_lookups(material):
        inner = material.node_tree.nodes["Skin Material"].node_tree
        shading = [n.node_tree for n in inner.nodes if n.type == "GROUP" and n.name.startswith("Shading ")]
        assert shading, [n.name for n in inner.nodes]
        return sum(n.type == "TEX_IMAGE" for tree in shading for n in tree.nodes)

    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.05, segments=16, ring_count=8)
    obj = bpy.context.active_object
    bpy.ops.object.light_add(type="SUN")
    bpy.context.view_layer.objects.active = obj
    material = addon.apply_skin_material(obj, "PRE_INTEGRATED", scene=fresh_scene).material
    assert lut_lookups(material) == 4
    material.skin_shading.lut_sampling = "analytic"
    assert options_module.read(material).lut_sampling == "analytic"
    assert obj.active_material == material and lut_lookups(material) == 0
    fresh_scene.skin_shading.lut_sampling = "shared_gb"
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.05, segments=16, ring_count=8, location=(1, 0, 0))
    other = addon.apply_skin_material(bpy.context.active_object, "PRE_INTEGRATED", scene=fresh_scene).material
    assert options_module.read(other).lut_sampling == "shared_gb"
