"""``python -m evaluation.bench_shading``: the skin's shading time and accuracy for each way of
reading the LUT (the material option ``lut_sampling``, ``skin_shading.core.lut_fit``).

The scene is ``bench render``'s: a sphere filling a square frame, a shadow-casting sun, a grey world,
baked curvature (forced on: a sphere's is constant) and softened normal maps from a noise normal map:
the default look (pre-integrated, baked curvature and normals, one sun with shadows, world light).
Every material is rendered in turn, round after round (interleaved, so drift and the other processes
on the machine hit all alike), after two untimed rounds that compile its shaders (and let EEVEE's
background optimisation of them finish).  Each render is timed
by the process's CPU time (user + system, llvmpipe's threads included: far steadier than wall time on a
shared machine) and by wall time; a material's shading time is its time less that of a constant
Emission material in the same round (EEVEE's fixed cost), and its ratio to the Principled BSDF's is
taken round by round.  Every figure is the median with the interquartile range and the min-max over the
rounds.

Two rows bound what any LUT sampling can save: the default material with its LUT lookups replaced by a
constant colour, and with the whole Skin Pre-Integrated group replaced by one; one shows where the rest
goes: EEVEE's Lambert lighting (the Diffuse BSDF through Shader to RGB) replaced by a constant.  The row
"EEVEE's BSDF lobes" is the default with its physical specular as EEVEE's two BSDF lobes (the effect
``bsdf_specular`` forced on; before 2026-12-15 the default), which makes the material render Dithered.

Errors: ``LUT domain`` is the sampling's own max error over N.L in [-1, 1] and s in [0, 1] (against the
LUT's texels and the exact D; the LUT read bilinearly is itself 1.96e-3 off the exact D at the terminator
of flat skin); ``frame`` is the render's difference from the default's (max and 99th percentile over the
frame, in the frame's linear values).

The static counts are what EEVEE compiles per light: nodes after inlining every group (each instance
counted), the material built with two shadowed suns less the one built with one.

``--per-light N`` measures instead what one more light costs each material (``measure_per_light``): the frame
with N shadow-casting suns less the frame with one, over N - 1, round by round.  EEVEE's per-frame fixed cost
cancels there, so shading is most of what is left: the scene where shading dominates.  With one light the
Principled BSDF's "shading" (its frame less the Emission floor's) is 1-3 s of a 13-16 s frame on llvmpipe,
because EEVEE's deferred pipeline spends most of its lighting on every pixel whatever the material (the Emission
floor included); the one-light ratios are that small, noisy difference's.

``--node-costs N`` measures the cost model behind the per-light groups (``measure_node_costs``): what N Math
nodes, N Vector Math nodes, four copies of the same N Math nodes and N / 4 Closest lookups add to a Blended
constant Emission's frame.  EEVEE's compiler does not merge the copies, so what every light shares is computed
once by the material (the groups' ``material_instance`` variants).

``--fit`` prints the closed form's coefficients fitted to the default LUT (``ANALYTIC_FIT`` of
``node_groups/skin_pre_integrated.py``) and its errors, without Blender.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from collections import Counter

import numpy as np

#: Variants benchmarked, in table order.
SAMPLINGS = ("bilinear4", "linear", "shared_gb", "analytic")
#: The per-light table's row of each sampling's skin.
SKIN_ROW = {"bilinear4": "skin, the default", "linear": "skin, EEVEE Linear", "shared_gb": "skin, Shared Green/Blue",
            "analytic": "skin, Analytic Fit"}
#: What the counter reports, by node type (after inlining).
MATH_TYPES = {"MATH": "math", "VECT_MATH": "vector math", "MIX": "mix", "MAP_RANGE": "map range", "CLAMP": "math"}


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


# -- the static count ------------------------------------------------------------------------------------

def count_nodes(tree, counts: Counter | None = None) -> Counter:
    """Nodes of ``tree`` with every group inlined (a group instanced twice counts twice): ``LUT lookups``
    (Image Texture nodes reading an image tagged as a LUT), ``other lookups``, ``math``, ``vector math``,
    ``mix``, ``map range``, ``closures`` (BSDFs, Shader to RGB, emission), ``other``.  Group and
    reroute nodes and the group's input and output nodes are not counted; nor is whether a node is
    used (``compiled_nodes`` counts what EEVEE compiles)."""
    counts = Counter() if counts is None else counts
    for node in tree.nodes:
        if node.type == "GROUP" and node.node_tree is not None:
            count_nodes(node.node_tree, counts)
        category = _category(node)
        if category is not None:
            counts[category] += 1
    return counts


def _category(node):
    """``count_nodes``' key of a node, or None for those it does not count."""
    from skin_shading.blender import images

    if node.type in ("GROUP", "GROUP_INPUT", "GROUP_OUTPUT", "REROUTE", "FRAME", "OUTPUT_MATERIAL", "OUTPUT_AOV"):
        return None
    if node.type == "TEX_IMAGE":
        return "LUT lookups" if node.image is not None and images.LUT_KEY in node.image else "other lookups"
    if node.type in MATH_TYPES:
        return MATH_TYPES[node.type]
    if node.type.startswith("BSDF") or node.type in ("SHADERTORGB", "EMISSION", "ADD_SHADER", "MIX_SHADER"):
        return "closures"
    return "other"


def compiled_nodes(material) -> Counter:
    """What EEVEE compiles of ``material``: the nodes its EEVEE output depends on, every group inlined (an
    instance counted each time, only the outputs it uses), by ``count_nodes``' keys.  EEVEE's code generator
    leaves out the rest (a group's unused outputs, AOV outputs), and its compiler does not merge repeats."""
    counts = Counter()
    outputs = [n for n in material.node_tree.nodes if n.type == "OUTPUT_MATERIAL" and n.target in ("EEVEE", "ALL")]
    active = [n for n in outputs if n.is_active_output] or outputs
    if outputs:
        _walk(material.node_tree, [(active[0], socket) for socket in active[0].inputs], counts)
    return counts


def _walk(tree, sinks, counts) -> set:
    """Count the nodes of ``tree`` that ``sinks`` ((node, input socket) pairs) depend on; returns the names of
    the group inputs they reach."""
    links = {}
    for link in tree.links:
        if not link.is_muted:
            links.setdefault((link.to_node.name, link.to_socket.identifier), []).append(link)
    stack = [(l.from_node, l.from_socket) for node, socket in sinks for l in links.get((node.name, socket.identifier), ())]
    seen, group_inputs = set(), set()
    while stack:
        node, socket = stack.pop()
        per_socket = node.type in ("GROUP", "GROUP_INPUT")  # a group's outputs lead to different inner nodes
        key = (node.name, socket.identifier if per_socket else "")
        if key in seen:
            continue
        seen.add(key)
        if node.type == "GROUP_INPUT":
            group_inputs.add(socket.name)
            continue
        if node.type == "GROUP":
            if node.node_tree is None:
                continue
            inner_outputs = [n for n in node.node_tree.nodes if n.type == "GROUP_OUTPUT" and n.is_active_output]
            inner_sinks = [(n, s) for n in inner_outputs for s in n.inputs if s.name == socket.name]
            used = _walk(node.node_tree, inner_sinks, counts)
            sources = [s for s in node.inputs if s.name in used]
        else:
            category = _category(node)
            if category is not None:
                counts[category] += 1
            sources = list(node.inputs)
        stack += [(l.from_node, l.from_socket) for s in sources for l in links.get((node.name, s.identifier), ())]
    return group_inputs


def skin_tree(material):
    """The material's ``Skin Material`` group tree (what EEVEE's EEVEE output compiles)."""
    return next(n.node_tree for n in material.node_tree.nodes
                if n.type == "GROUP" and n.node_tree is not None and n.node_tree.name.startswith("Skin Material"))


# -- the ablations: what any sampling could save ------------------------------------------------------------

def _deep_copy(material, name, edit):
    """A copy of the skin ``material`` with its own Skin Material and shading groups, ``edit(tree, node)``
    applied to each shading group node."""
    copy = material.copy()
    copy.name = name
    node = next(n for n in copy.node_tree.nodes
                if n.type == "GROUP" and n.node_tree is not None and n.node_tree.name.startswith("Skin Material"))
    inner = node.node_tree.copy()
    node.node_tree = inner
    for shading in [n for n in inner.nodes if n.type == "GROUP" and n.name.startswith("Shading ")]:
        shading.node_tree = shading.node_tree.copy()
        edit(inner, shading)
    return copy


def _constant_instead_of_lookups(inner, shading):
    tree = shading.node_tree
    for image in [n for n in tree.nodes if n.type == "TEX_IMAGE"]:
        rgb = tree.nodes.new("ShaderNodeRGB")
        rgb.outputs[0].default_value = (0.5, 0.4, 0.3, 1.0)
        for link in list(image.outputs["Color"].links):
            tree.links.new(rgb.outputs[0], link.to_socket)
        tree.nodes.remove(image)


def _constant_instead_of_group(inner, shading):
    rgb = inner.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.5, 0.4, 0.3, 1.0)
    for link in list(shading.outputs["Diffuse"].links):
        inner.links.new(rgb.outputs[0], link.to_socket)


def _material_copy(material, name):
    """A copy of the skin ``material`` with its own Skin Material group: (copy, its inner tree)."""
    copy = material.copy()
    copy.name = name
    node = next(n for n in copy.node_tree.nodes
                if n.type == "GROUP" and n.node_tree is not None and n.node_tree.name.startswith("Skin Material"))
    node.node_tree = node.node_tree.copy()
    return copy, node.node_tree


def without_eevee_lighting(material, name):
    """The skin with EEVEE's Lambert lighting S (Diffuse BSDF through Shader to RGB) replaced by a constant."""
    copy, inner = _material_copy(material, name)
    to_rgb = inner.nodes["EEVEE Lighting"]
    rgb = inner.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.3, 0.3, 0.3, 1.0)
    for link in list(to_rgb.outputs["Color"].links):
        inner.links.new(rgb.outputs[0], link.to_socket)
    inner.nodes.remove(to_rgb)
    inner.nodes.remove(inner.nodes["EEVEE Diffuse"])
    return copy


# -- timing ---------------------------------------------------------------------------------------------------

def time_materials(scene, obj, materials, repeats: int, warm_up: int = 2):
    """CPU and wall seconds per material and round: ({name: [cpu...]}, {name: [wall...]}).

    ``warm_up`` untimed rounds first: the first render of a material compiles its shader, and EEVEE then
    compiles an optimised variant in the background, swapped in later; with a dozen materials one round
    is not enough for those to finish, and a timed render that pays for one reads up to twice its time."""
    import bpy

    for _ in range(warm_up):
        for material in materials:
            obj.material_slots[0].material = material
            bpy.ops.render.render(write_still=False)
    cpu = {m.name: [] for m in materials}
    wall = {m.name: [] for m in materials}
    for _ in range(repeats):
        for material in materials:
            obj.material_slots[0].material = material
            c0, w0 = _cpu(), time.perf_counter()
            bpy.ops.render.render(write_still=False)
            cpu[material.name].append(_cpu() - c0)
            wall[material.name].append(time.perf_counter() - w0)
    return cpu, wall


def _spread(values, digits=3) -> str:
    """median [interquartile range] (min-max)."""
    values = sorted(values)
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive") if len(values) > 1 else (values[0],) * 3
    f = f"{{:.{digits}f}}".format
    return f"{f(statistics.median(values))} [{f(q1)}-{f(q3)}] ({f(min(values))}-{f(max(values))})"


def _ratio_spread(values) -> str:
    return _spread(values, 2)


# -- the report -----------------------------------------------------------------------------------------------

def _fit_report() -> int:
    from skin_shading.core import lut as lut_core
    from skin_shading.core import lut_fit

    lut = lut_core.generate(256, 256)
    fitted = lut_fit.fit(lut)
    print(json.dumps(fitted.to_params(), indent=1))
    print("errors:", json.dumps(lut_fit.errors(fitted, lut)))
    return 0


def lut_domain_errors() -> dict:
    """Each sampling's own error over the LUT's domain (no bpy): {sampling: text}."""
    import runpy

    from skin_shading.core import lut as lut_core
    from skin_shading.core import lut_fit
    from skin_shading.blender import nodes

    lut = lut_core.generate(256, 256)
    stored = lut_fit.AnalyticFit.from_params(runpy.run_path(str(nodes.definitions_dir() / "skin_pre_integrated.py"))
                                             ["ANALYTIC_FIT"])
    found = lut_fit.errors(stored, lut)
    rgb = lambda v: "/".join(f"{x:.1e}" for x in v)  # noqa: E731
    return {
        "bilinear4": f"0 (the reference; {max(found['lut_exact']):.2e} off the exact D at the flat terminator)",
        "linear": "0 ideally; EEVEE: mips, anisotropy, triangle edges (tests/test_shading_variants.py)",
        "shared_gb": "blue only: |D_b(N_g.L) - D_b(N_b.L)|, set by the normal maps (frame column)",
        "analytic": f"{rgb(found['exact'])} vs exact D and texels; {max(found['bilinear']):.2e} vs bilinear",
    }


def _variants(scene, sphere, principled):
    """The skin material in every LUT sampling, each its own material and groups: ({sampling: material},
    {sampling: plan})."""
    skins, plans = {}, {}
    for sampling in SAMPLINGS:
        skins[sampling], plans[sampling] = _variant(scene, sphere, principled, sampling, f"skin {sampling}")
    return skins, plans


def _variant(scene, sphere, principled, sampling, name, overrides=None):
    """The skin material with the default look's baked curvature (forced on: a sphere's is constant) in one
    LUT sampling, with its own groups: (material, plan)."""
    from skin_shading.blender.material import apply_skin_material

    sphere.material_slots[0].material = principled
    overrides = {"curvature_texture": True, **(overrides or {})}
    result = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides=overrides, lut_sampling=sampling)
    result.material.name = name
    result = apply_skin_material(sphere, None, scene=scene)  # its groups under its own name
    return result.material, result.plan


def _frame_errors(scene, sphere, skins) -> dict:
    """Each variant's render against the default's: {sampling: (max, 99th percentile)} of |difference|."""
    from skin_shading.blender import render

    frames = {}
    for sampling, material in skins.items():
        sphere.material_slots[0].material = material
        frames[sampling] = render.render_pixels(scene)[..., :3].astype(np.float64)
    out = {}
    for sampling in skins:
        diff = np.abs(frames[sampling] - frames["bilinear4"]).max(axis=-1)
        out[sampling] = (float(diff.max()), float(np.percentile(diff, 99)))
    return out


def _static_counts(scene, sphere, skins):
    """Nodes EEVEE compiles per light (the material rebuilt with a second shadowed sun, less with one) and
    the fixed rest: ({sampling: Counter}, {sampling: Counter})."""
    import bpy

    from skin_shading.blender.material import apply_skin_material

    one = {s: compiled_nodes(m) for s, m in skins.items()}
    bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.3, -0.8))
    second = bpy.context.active_object
    second.data.energy = 1.0
    bpy.context.view_layer.objects.active = sphere
    per_light, fixed = {}, {}
    for sampling, material in skins.items():
        sphere.material_slots[0].material = material
        apply_skin_material(sphere, None, scene=scene)
        per_light[sampling] = compiled_nodes(material) - one[sampling]
        fixed[sampling] = one[sampling] - per_light[sampling]
    bpy.data.objects.remove(second)
    for sampling, material in skins.items():  # back to one sun
        sphere.material_slots[0].material = material
        apply_skin_material(sphere, None, scene=scene)
    return per_light, fixed


def measure(size: int = 1024, samples: int = 4, repeats: int = 5, bake_size: int = 512, warm_up: int = 2) -> dict:
    """Every material's CPU and wall times per round (after ``warm_up`` untimed rounds), the variants' frame
    errors, the static counts and the LUT-domain errors, in ``bench render``'s scene (replaces the open
    scene)."""
    import bpy

    from skin_shading.blender import bake, render

    from . import bench_render, references

    started = time.perf_counter()
    scene, sphere = bench_render.build_scene(size, samples)
    normal_image = bench_render._normal_map()
    principled = bench_render._principled(False, normal_image)
    sphere.data.materials.append(principled)
    bake.bake(sphere, bake.BakeSettings(size=bake_size, mm_per_unit=20.0, maps=("curvature", "normals")), scene)
    skins, plans = _variants(scene, sphere, principled)
    lobes = _variant(scene, sphere, principled, "bilinear4", "skin, EEVEE's BSDF lobes",
                     {"bsdf_specular": True})[0]
    ablations = [lobes, _deep_copy(skins["bilinear4"], "skin, LUT lookups -> constant", _constant_instead_of_lookups),
                 _deep_copy(skins["bilinear4"], "skin, shading group -> constant", _constant_instead_of_group),
                 without_eevee_lighting(skins["bilinear4"], "skin, Shader to RGB -> constant")]
    floor = bench_render._emission()
    forward_floor = _blended_emission()
    lambert = references.diffuse_material("Diffuse BSDF (Lambert)", normal_image)
    materials = [floor, forward_floor, principled, lambert, *skins.values(), *ablations]
    cpu, wall = time_materials(scene, sphere, materials, repeats, warm_up)
    frame_error = _frame_errors(scene, sphere, skins)
    per_light, fixed = _static_counts(scene, sphere, skins)
    rows = []
    for material in materials:
        name = material.name
        shading = [c - f for c, f in zip(cpu[name], cpu[floor.name])]
        ratio = [a / (p - f) for a, p, f in zip(shading, cpu[principled.name], cpu[floor.name])]
        # A Blended material skips EEVEE's deferred passes, which the Emission floor (Dithered) pays: against
        # the floor of its own pipeline its shading is the forward pass's whole cost.
        own = forward_floor if material.surface_render_method == "BLENDED" else floor
        own_ratio = [(c - o) / (p - f) for c, o, p, f in zip(cpu[name], cpu[own.name], cpu[principled.name],
                                                             cpu[floor.name])]
        frame_ratio = [c / p for c, p in zip(cpu[name], cpu[principled.name])]
        sampling = next((s for s, m in skins.items() if m is material), None)
        rows.append({"material": name, "sampling": sampling, "cpu_s": cpu[name], "wall_s": wall[name],
                     "shading_cpu_s": shading, "ratio_to_principled": ratio, "own_floor_ratio": own_ratio,
                     "frame_ratio": frame_ratio, "method": material.surface_render_method,
                     "frame_error_max_p99": frame_error.get(sampling)})
    return {"size": size, "samples": samples, "repeats": repeats, "engine": render.eevee_engine_id(),
            "blender": bpy.app.version_string, "gpu": _renderer(), "plan": plans["bilinear4"].lines(), "rows": rows,
            "lut_domain": lut_domain_errors(), "per_light": per_light, "fixed": fixed,
            "seconds": time.perf_counter() - started}


# -- the cost of a light: the scene where shading dominates ---------------------------------------------------

def _forward_material(name, through_shader_to_rgb: bool = False):
    """A Blended (forward) white Diffuse BSDF, or with ``through_shader_to_rgb`` the same read through Shader to
    RGB into an Emission (what any material that reads EEVEE's lighting pays)."""
    from . import references

    material = references.new_material(name)
    tree = material.node_tree
    tree.nodes.clear()
    closure = tree.nodes.new("ShaderNodeBsdfDiffuse").outputs["BSDF"]
    if through_shader_to_rgb:
        to_rgb = tree.nodes.new("ShaderNodeShaderToRGB")
        tree.links.new(closure, to_rgb.inputs["Shader"])
        emission = tree.nodes.new("ShaderNodeEmission")
        tree.links.new(to_rgb.outputs["Color"], emission.inputs["Color"])
        closure = emission.outputs["Emission"]
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(closure, output.inputs["Surface"])
    material.surface_render_method = "BLENDED"
    material.use_transparency_overlap = False
    return material


def _blended_emission():
    """The forward pipeline's floor: the constant Emission, Blended."""
    from . import bench_render

    material = bench_render._emission()
    material.name = "Emission, Blended (the forward floor)"
    material.surface_render_method = "BLENDED"
    material.use_transparency_overlap = False
    return material


def _show_extra_lights(extra, shown: bool) -> None:
    import bpy

    for light in extra:
        light.hide_render = not shown
    bpy.context.view_layer.update()


def measure_per_light(size: int = 768, samples: int = 4, repeats: int = 5, lights: int = 4, bake_size: int = 512,
                      warm_up: int = 2, samplings=("bilinear4",), references_only: bool = False) -> dict:
    """What one more light costs each material: the frame with ``lights`` shadow-casting suns less the frame with
    one, over ``lights - 1``, round by round (interleaved; CPU time), in ``bench render``'s scene with the
    default look.  EEVEE's per-frame fixed cost cancels; what is left is what grows with the lights: shadow
    maps, the light loop (EEVEE's deferred one for the Principled BSDF, which its pass runs even for a constant
    Emission; the forward one for the skin) and the skin's own per-light nodes.  "Shading" subtracts the Blended
    Emission's per-light cost (shadow maps and light culling, paid by every material).  The skin is built for each
    light count (its plan scatters up to four lights), once per LUT sampling in ``samplings``; with
    ``references_only`` the rows are the Principled BSDF, the forward floor and EEVEE's forward light loop only
    (a shorter run).  Replaces the open scene."""
    import bpy

    from skin_shading.blender import bake

    from . import bench_render

    if lights < 2:
        raise ValueError("measure_per_light needs at least two lights")
    started = time.perf_counter()
    scene, sphere = bench_render.build_scene(size, samples)
    extra = []
    for index in range(lights - 1):
        bpy.ops.object.light_add(type="SUN", rotation=(0.9, 0.0, 0.6 + 1.2 * (index + 1) / lights))
        extra.append(bpy.context.active_object)
        extra[-1].data.energy = 1.0
    bpy.context.view_layer.objects.active = sphere
    normal_image = bench_render._normal_map()
    principled = bench_render._principled(False, normal_image)
    sphere.data.materials.append(principled)
    bake.bake(sphere, bake.BakeSettings(size=bake_size, mm_per_unit=20.0, maps=("curvature", "normals")), scene)
    skins_many = [_variant(scene, sphere, principled, sampling, f"skin {sampling}, {lights} lights")
                  for sampling in samplings]
    plan = skins_many[0][1]
    _show_extra_lights(extra, False)
    skins_one = [_variant(scene, sphere, principled, sampling, f"skin {sampling}, 1 light")[0] for sampling in samplings]
    forward_floor = _blended_emission()
    shared = [forward_floor, principled, _forward_material("Diffuse BSDF, Blended (forward Lambert)")]
    if not references_only:
        shared = [bench_render._emission()] + shared + [
            _forward_material("Shader to RGB of a Diffuse BSDF (Blended)", through_shader_to_rgb=True)]
    names = [m.name for m in shared] + [SKIN_ROW[sampling] for sampling in samplings]
    conditions = {1: shared + skins_one, lights: shared + [material for material, _ in skins_many]}
    cpu = {count: {name: [] for name in names} for count in conditions}
    for round_index in range(warm_up + repeats):
        for count, materials in conditions.items():
            _show_extra_lights(extra, count > 1)
            sphere.material_slots[0].material = materials[0]
            bpy.ops.render.render(write_still=False)  # untimed: the first frame after the lights change
            for name, material in zip(names, materials):
                sphere.material_slots[0].material = material
                c0 = _cpu()
                bpy.ops.render.render(write_still=False)
                if round_index >= warm_up:
                    cpu[count][name].append(_cpu() - c0)
    _show_extra_lights(extra, True)
    rows = per_light_rows(cpu, lights, principled.name, forward_floor.name)
    return {"size": size, "samples": samples, "repeats": repeats, "lights": lights, "blender": bpy.app.version_string,
            "plan": plan.lines(), "rows": rows, "seconds": time.perf_counter() - started}


def per_light_rows(cpu, lights: int, principled: str, forward_floor: str) -> list[dict]:
    """``cpu[count][material]``: CPU seconds per round with 1 and with ``lights`` lights.  Per material and round:
    the cost of one more light (the difference over ``lights - 1``), its ratio to the Principled BSDF's, and the
    same less the forward floor's per-light cost (shading)."""
    names = list(cpu[1])
    per_light = {name: [(b - a) / (lights - 1) for a, b in zip(cpu[1][name], cpu[lights][name])] for name in names}
    forward, base = per_light[forward_floor], per_light[principled]
    rows = []
    for name in names:
        shading = [m - f for m, f in zip(per_light[name], forward)]
        rows.append({"material": name, "frame_1_s": cpu[1][name], f"frame_{lights}_s": cpu[lights][name],
                     "per_light_s": per_light[name], "ratio": [m / b for m, b in zip(per_light[name], base)],
                     "shading_per_light_s": shading,
                     "shading_ratio": [a / (b - f) for a, b, f in zip(shading, base, forward)]})
    return rows


def print_per_light(result) -> None:
    lights = result["lights"]
    print(f"what one more light costs: {result['lights']} shadowed suns against 1, {result['size']}x{result['size']}, "
          f"{result['samples']} samples, {result['repeats']} interleaved rounds after warm-up, Blender {result['blender']}")
    print("per light = (CPU s with the lights - with one) / (lights - 1), round by round; shading = less the Blended "
          "Emission's per-light cost (shadow maps, culling); ratios to the Principled BSDF's, round by round: "
          "median [interquartile range] (min-max)")
    print(f"{'material':44s} {'frame, 1 light s':>31s} {f'frame, {lights} lights s':>31s} {'per light s':>31s} "
          f"{'x Principled':>27s} {'shading x Principled':>27s}")
    for row in result["rows"]:
        print(f"{row['material']:44s} {_spread(row['frame_1_s']):>31s} {_spread(row[f'frame_{lights}_s']):>31s} "
              f"{_spread(row['per_light_s']):>31s} {_ratio_spread(row['ratio']):>27s} "
              f"{_ratio_spread(row['shading_ratio']):>27s}")
    print(f"\n({result['seconds']:.0f} s in all)")

# -- what a node costs: the cost model behind the per-light work ------------------------------------------------

def _chain_material(name, build):
    """A Blended material (the skin's pipeline) emitting ``build(tree, x, y)`` of the position's x and y."""
    from . import references

    material = references.new_material(name)
    tree = material.node_tree
    tree.nodes.clear()
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(emission.outputs["Emission"], tree.nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    separate = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(tree.nodes.new("ShaderNodeNewGeometry").outputs["Position"], separate.inputs["Vector"])
    value = build(tree, separate.outputs["X"], separate.outputs["Y"])
    if value is not None:
        tree.links.new(value, emission.inputs["Color"])
    material.surface_render_method = "BLENDED"
    material.use_transparency_overlap = False
    return material


def _math_chain(tree, x, count, vector=False):
    """``count`` dependent Multiply Add nodes (Math, or Vector Math on (x, x, x)), each with its own constants (uniforms
    in EEVEE: nothing folds)."""
    value = x
    for index in range(count):
        node = tree.nodes.new("ShaderNodeVectorMath" if vector else "ShaderNodeMath")
        node.operation = "MULTIPLY_ADD"
        tree.links.new(value, node.inputs[0])
        scale, offset = 0.9 + 0.001 * (index % 7), 0.01 * (index % 5)
        node.inputs[1].default_value = (scale,) * 3 if vector else scale
        node.inputs[2].default_value = (offset,) * 3 if vector else offset
        value = node.outputs[0]
    return value


def _sum(tree, sockets, vector=False):
    total = sockets[0]
    for socket in sockets[1:]:
        node = tree.nodes.new("ShaderNodeVectorMath" if vector else "ShaderNodeMath")
        node.operation = "ADD"
        tree.links.new(total, node.inputs[0])
        tree.links.new(socket, node.inputs[1])
        total = node.outputs[0]
    return total


def _lookups(tree, x, y, count, image):
    """``count`` Closest reads of ``image``, each at its own coordinate (a Multiply Add and a Combine XYZ), summed."""
    reads = []
    for index in range(count):
        u = tree.nodes.new("ShaderNodeMath")
        u.operation = "MULTIPLY_ADD"
        tree.links.new(x, u.inputs[0])
        u.inputs[1].default_value, u.inputs[2].default_value = 0.3 + 0.001 * index, 0.5
        uv = tree.nodes.new("ShaderNodeCombineXYZ")
        tree.links.new(u.outputs[0], uv.inputs["X"])
        tree.links.new(y, uv.inputs["Y"])
        texture = tree.nodes.new("ShaderNodeTexImage")
        texture.image, texture.interpolation, texture.extension = image, "Closest", "EXTEND"
        tree.links.new(uv.outputs[0], texture.inputs["Vector"])
        reads.append(texture.outputs["Color"])
    return _sum(tree, reads, vector=True)


def static_counts_only(bake_size: int = 64) -> dict:
    """The static counts alone (``_static_counts``: what EEVEE compiles per light and the fixed rest, per LUT
    sampling), in ``bench render``'s scene at a tiny size: deterministic, no timing.  Replaces the open scene."""
    from skin_shading.blender import bake

    from . import bench_render

    scene, sphere = bench_render.build_scene(32, 1)
    principled = bench_render._principled(False, bench_render._normal_map())
    sphere.data.materials.append(principled)
    bake.bake(sphere, bake.BakeSettings(size=bake_size, mm_per_unit=20.0, maps=("curvature", "normals")), scene)
    skins = _variants(scene, sphere, principled)[0]
    per_light, fixed = _static_counts(scene, sphere, skins)
    return {"per_light": per_light, "fixed": fixed}


def print_static_counts(result) -> None:
    print("nodes EEVEE compiles (the skin's EEVEE output and what it depends on, groups inlined): per light (two "
          "shadowed suns less one) and the fixed rest, by LUT sampling")
    print(f"{'sampling':10s} " + " ".join(f"{k:>13s}" for k in NODE_KEYS) + f" {'total':>7s} | fixed total")
    for sampling in SAMPLINGS:
        c, fixed = result["per_light"][sampling], result["fixed"][sampling]
        print(f"{sampling:10s} " + " ".join(f"{c[k]:13d}" for k in NODE_KEYS) + f" {sum(c.values()):7d} | "
              f"{sum(fixed.values())} ({fixed['LUT lookups']} LUT lookups)")


def measure_node_costs(size: int = 512, samples: int = 4, repeats: int = 5, count: int = 400, warm_up: int = 2) -> dict:
    """What one node costs a frame in EEVEE's forward (Blended) pipeline, the skin's: ``count`` Math nodes, as many
    Vector Math nodes, four identical copies of the Math chain (does EEVEE's compiler merge repeats?) and
    ``count`` / 4 Closest image lookups, each a Blended Emission on ``bench render``'s sphere, less a constant
    Emission's frame, round by round (CPU time).  Replaces the open scene."""
    import bpy

    from . import bench_render

    started = time.perf_counter()
    scene, sphere = bench_render.build_scene(size, samples)
    image = bpy.data.images.new("node cost texture", 256, 256, float_buffer=True)
    image.pixels.foreach_set(np.random.default_rng(1).random(256 * 256 * 4).astype(np.float32))
    image.colorspace_settings.is_data = True
    lookups = max(count // 4, 1)
    specs = [("constant Emission (floor)", None, lambda t, x, y: None),
             (f"{count} Math", count, lambda t, x, y: _math_chain(t, x, count)),
             (f"{count} Vector Math", count, lambda t, x, y: _math_chain(t, x, count, vector=True)),
             (f"4 copies of the same {count} Math", 4 * count, lambda t, x, y: _sum(t, [_math_chain(t, x, count)
                                                                                       for _ in range(4)])),
             (f"{lookups} Closest lookups (+ 3 nodes each)", lookups, lambda t, x, y: _lookups(t, x, y, lookups, image))]
    materials = [_chain_material(name, build) for name, _, build in specs]
    sphere.data.materials.append(materials[0])
    cpu, _ = time_materials(scene, sphere, materials, repeats, warm_up)
    units = {name: unit for name, unit, _ in specs if unit}
    return {"size": size, "samples": samples, "repeats": repeats, "count": count, "blender": bpy.app.version_string,
            "rows": node_cost_rows(cpu, specs[0][0], units), "seconds": time.perf_counter() - started}


def node_cost_rows(cpu, floor: str, units: dict) -> list[dict]:
    """``cpu[material]``: CPU seconds per round; ``units[material]``: how many nodes (or lookups) it adds to the
    floor's.  Per material and round: the frame less the floor's, and that over its units in ms."""
    rows = []
    for name, unit in units.items():
        extra = [c - f for c, f in zip(cpu[name], cpu[floor])]
        rows.append({"material": name, "units": unit, "frame_s": cpu[name], "over_floor_s": extra,
                     "ms_per_unit": [1000.0 * e / unit for e in extra]})
    return rows


def print_node_costs(result) -> None:
    print(f"what a node costs EEVEE's forward pipeline: a sphere filling {result['size']}x{result['size']}, "
          f"{result['samples']} samples, {result['repeats']} interleaved rounds after warm-up, Blender {result['blender']}; "
          "CPU time less a constant Emission's, round by round: median [interquartile range] (min-max)")
    print(f"{'material':44s} {'frame s':>31s} {'over the floor s':>31s} {'ms per node (lookup)':>31s}")
    for row in result["rows"]:
        print(f"{row['material']:44s} {_spread(row['frame_s']):>31s} {_spread(row['over_floor_s']):>31s} "
              f"{_spread(row['ms_per_unit'], 2):>31s}")
    print(f"\n({result['seconds']:.0f} s in all)")


NODE_KEYS = ("LUT lookups", "other lookups", "math", "vector math", "mix", "map range", "closures", "other")


def print_tables(result) -> None:
    print(f"EEVEE ({result['engine']}), {result['size']}x{result['size']}, {result['samples']} samples, "
          f"{result['repeats']} interleaved rounds after two warm-up rounds, Blender {result['blender']}; GPU: {result['gpu']}")
    print("skin plan: " + "; ".join(result["plan"]))
    print("times: median [interquartile range] (min-max) over the rounds; shading = the material's CPU time less "
          "the Emission floor's in the same round; ratio = shading / the Principled BSDF's shading, round by round; "
          "own floor: less the Emission floor of the material's pipeline (Blended: the forward floor); frame: "
          "CPU time / the Principled BSDF's")
    print(f"{'material':38s} {'CPU s':>31s} {'shading CPU s':>34s} {'x Principled':>27s} "
          f"{'x P, own floor':>27s} {'frame x P':>27s} {'frame max / p99':>18s}")
    for row in result["rows"]:
        error = row["frame_error_max_p99"]
        error = f"{error[0]:.1e} / {error[1]:.1e}" if error else ""
        print(f"{row['material']:38s} {_spread(row['cpu_s']):>31s} {_spread(row['shading_cpu_s']):>34s} "
              f"{_ratio_spread(row['ratio_to_principled']):>27s} {_ratio_spread(row['own_floor_ratio']):>27s} "
              f"{_ratio_spread(row['frame_ratio']):>27s} {error:>18s}")
    print("\nerror over the LUT's domain (N.L in [-1, 1], s in [0, 1]):")
    for sampling in SAMPLINGS:
        print(f"  {sampling:10s} {result['lut_domain'][sampling]}")
    print()
    print_static_counts(result)
    print(f"\n({result['seconds']:.0f} s in all)")


def markdown(result) -> list[str]:
    """``bench report``'s section: shading time against error for each LUT sampling, and the ablations."""
    lines = ["## Cheaper shading: the LUT samplings", "",
             f"`bench render`'s sphere filling a {result['size']}x{result['size']} frame ({result['samples']} samples, "
             "a shadowed sun, world light, baked curvature and softened normals: the default look), "
             f"{result['repeats']} interleaved rounds after two warm-up rounds; shading = the frame's CPU time less a constant "
             "Emission material's in the same round, as a ratio to the Principled BSDF's (no subsurface, the same "
             "normal map), round by round: median [interquartile range] (min-max). A Blended material (the skin where "
             "its specular is computed in the material) also skips EEVEE's deferred passes, which that floor (a "
             "Dithered Emission) pays: \"own floor\" subtracts a Blended Emission's frame for it instead, the "
             "forward pass's whole cost; \"frame\" is the whole frame's CPU time over the Principled BSDF's. "
             "Frame error: the render's "
             "largest and 99th-percentile difference from the default's (linear); LUT domain: the sampling's "
             "own error over N.L in [-1, 1] and curvature in [0, 1]; nodes: what EEVEE compiles per light after "
             "inlining the groups (two suns less one), of which image lookups. "
             f"(`python -m evaluation.bench_shading`, Blender {result['blender']}.)", "",
             "| material | shading / Principled | own floor | frame / Principled | frame error max / p99 | LUT domain "
             "| nodes a light (lookups) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        sampling = row["sampling"]
        if sampling:
            c = result["per_light"][sampling]
            error = row["frame_error_max_p99"]
            cells = [f"{error[0]:.1e} / {error[1]:.1e}", result["lut_domain"][sampling],
                     f"{sum(c.values())} ({c['LUT lookups'] + c['other lookups']})"]
        else:
            cells = ["", "", ""]
        lines.append(f"| {row['material']} ({row['method'].title()}) | {_ratio_spread(row['ratio_to_principled'])} | "
                     f"{_ratio_spread(row['own_floor_ratio'])} | {_ratio_spread(row['frame_ratio'])} | "
                     + " | ".join(cells) + " |")
    default = next(r for r in result["rows"] if r["sampling"] == "bilinear4")
    median = lambda row: statistics.median(row["ratio_to_principled"])  # noqa: E731
    accurate = [r for r in result["rows"] if r["sampling"] and r["frame_error_max_p99"][0] <= 1e-3]
    best = min(accurate, key=median)
    own = lambda row: statistics.median(row["own_floor_ratio"])  # noqa: E731
    lines += ["", f"Goal: the default look's shading at most 1.5x the Principled BSDF's with the frame within 1e-3 of "
              f"the LUT's: the default {median(default):.2f}x; the cheapest sampling within 1e-3 ({best['sampling']}) "
              f"{median(best):.2f}x: {'met' if median(best) <= 1.5 else 'NOT met'}; against the floor of its own "
              f"pipeline the default's forward pass is {own(default):.2f}x "
              f"({'met' if own(default) <= 1.5 else 'NOT met'} by that stricter measure). The ablation rows bound what "
              "any LUT sampling can save.", ""]
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.bench_shading",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=None, dest="size_given",
                        help="frame size in pixels (default 1024; 768 with --per-light, 512 with --node-costs)")
    parser.add_argument("--samples", type=int, default=4, help="EEVEE samples per frame (default 4)")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds (default 5)")
    parser.add_argument("--fit", action="store_true", help="print the closed form fitted to the default LUT and exit")
    parser.add_argument("--per-light", type=int, default=None, metavar="N",
                        help="instead: what one more light costs each material, N shadowed suns against one "
                             "(frame 768 unless --size is given)")
    parser.add_argument("--samplings", default="bilinear4", metavar="LIST",
                        help=f"with --per-light: the skin's LUT samplings to time, comma-separated, of {', '.join(SAMPLINGS)} "
                             "(default bilinear4, the default look)")
    parser.add_argument("--references-only", action="store_true",
                        help="with --per-light: of the reference materials only the Principled BSDF, the forward floor "
                             "and the forward Diffuse BSDF (a shorter run)")
    parser.add_argument("--node-costs", type=int, default=None, metavar="N",
                        help="instead: what a node costs a frame: N Math nodes, N Vector Math nodes, four copies of the "
                             "same N Math nodes and N/4 Closest lookups, each less a constant Emission (frame 512 "
                             "unless --size is given)")
    parser.add_argument("--counts", action="store_true",
                        help="instead: only the static counts (nodes EEVEE compiles per light, per sampling; no timing)")
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.fit:
        return _fit_report()
    if args.counts:
        import bpy

        print(f"Blender {bpy.app.version_string}")
        print_static_counts(static_counts_only())
        return 0
    if args.node_costs is not None:
        if args.node_costs < 4:
            parser.error("--node-costs needs at least 4 nodes")
        result = measure_node_costs(args.size_given or 512, args.samples, args.repeats, args.node_costs)
        print_node_costs(result)
        if args.json:
            with open(args.json, "w") as handle:
                json.dump({"args": vars(args), **result}, handle, indent=1)
        return 0
    if args.per_light is not None:
        if args.per_light < 2:
            parser.error("--per-light needs at least 2 lights")
        samplings = tuple(name.strip() for name in args.samplings.split(",") if name.strip())
        unknown = [name for name in samplings if name not in SAMPLINGS]
        if unknown or not samplings:
            parser.error(f"--samplings: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(SAMPLINGS)}")
        result = measure_per_light(args.size_given or 768, args.samples, args.repeats, args.per_light,
                                   samplings=samplings, references_only=args.references_only)
        print_per_light(result)
        if args.json:
            with open(args.json, "w") as handle:
                json.dump({"args": vars(args), **result}, handle, indent=1)
        return 0
    result = measure(args.size_given or 1024, args.samples, args.repeats)
    print_tables(result)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"args": vars(args), "rows": result["rows"], "lut_domain": result["lut_domain"],
                       "per_light": {s: dict(c) for s, c in result["per_light"].items()},
                       "fixed": {s: dict(c) for s, c in result["fixed"].items()}}, handle, indent=1)
    return 0


def _renderer() -> str:
    try:
        import gpu

        return gpu.platform.renderer_get()
    except Exception:
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())
