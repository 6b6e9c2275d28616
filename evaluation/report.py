"""``python -m skin_shading bench report``: what accuracy costs in time, as a Markdown table and PNG figures.

Error, rendered: every look rendered by EEVEE on spheres over a radius sweep (each sphere 1 unit
= its radius in mm, side-lit by a radiance-1 sun, white albedo), against the ground-truth frame of
light diffused over the sphere's surface (``evaluation.groundtruth.sphere_reference``);
EEVEE's Principled subsurface and Cycles' Random Walk (Skin) with the profile's radius
(``references``) are rendered the same way; Cycles at N, 2N and 4N samples, its noise-free error
extrapolated from the three.  Error, per N.L: the numpy twins of the node groups (held to EEVEE
within 1e-3 by the tests) over uniformly spaced N.L, per radius.  Time: EEVEE frames on a sphere
that fills the frame, medians of interleaved renders in one process, as ratios to Lambert.  The
scanned head (when ``../shared/assets`` has it): one key light, the head with its normal map against
the texture-space truth (``texture_truth_head``; ``docs/texture_truth.md``).  Light through thin
parts: back-lit slabs against the transmission model and the term's frame time
(``transmission_study.report_section``).  Cheaper shading: each LUT sampling's shading time against
its error (``bench_shading``).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
from dataclasses import replace
from pathlib import Path

import numpy as np

import bpy

from skin_shading.core import lut as lut_core
from skin_shading.blender import render

from . import accuracy, bench_render, bench_shading, groundtruth, references
from .frames import _cycles_convergence, _errors, _heat, _save, _skin_look  # noqa: F401  (re-exported)

#: look -> (model for apply_skin_material, overrides, group input values, LUT model); "DIFFUSE": a plain
#: Diffuse BSDF (Lambert itself, not the skin material at Wrap 0), the baseline of the time ratios.
RENDER_LOOKS = {
    "lambert": ("DIFFUSE", {}, {}, None),
    "wrap": ("WRAP", {}, {}, None),
    "pre_integrated_ring": ("PRE_INTEGRATED", {}, {}, "ring"),
    "pre_integrated_sphere": ("PRE_INTEGRATED", {}, {}, "sphere"),
    "pre_integrated_channel_normals": ("PRE_INTEGRATED", {"channel_normals": True}, {}, "ring"),
    "pre_integrated_no_shadow_scatter": ("PRE_INTEGRATED", {"shadow_scatter": False}, {}, "ring"),
}
ERROR_LOOK = {"lambert": "lambert", "wrap": "wrap", "pre_integrated_ring": "pre_integrated_ring",
              "pre_integrated_sphere": "pre_integrated_sphere", "pre_integrated_channel_normals": "pre_integrated_ring",
              "pre_integrated_no_shadow_scatter": "pre_integrated_ring"}
#: The peers rendered with Blender's own subsurface scattering.
EEVEE_SSS = "eevee_principled_subsurface"
CYCLES = "cycles_random_walk_skin"


def _srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _sphere_scene(size, samples, radius_mm):
    scene, sphere = bench_render.build_scene(size, samples)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    sun = next(ob for ob in scene.objects if ob.type == "LIGHT")
    sun.rotation_euler = (math.radians(90) + 0.0, 0.0, math.radians(60))  # side light: the terminator in view
    sun.data.energy = math.pi  # radiance 1 on a white surface facing it
    sphere.data.materials.clear()
    base = references.new_material("report base")
    bsdf = next(n for n in base.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    sphere.data.materials.append(base)
    camera = scene.camera
    camera.data.ortho_scale = 2.2  # the whole sphere in view for the frames
    bpy.context.view_layer.update()  # the sun's matrix_world, which the ground-truth frames read
    return scene, sphere, sun


def _apply_look(sphere, scene, look, radius_mm, lut_size):
    """A copy of the sphere's skin material in ``look`` (RENDER_LOOKS) at a sphere of ``radius_mm``."""
    model, overrides, inputs, lut_model = RENDER_LOOKS[look]
    if model == "DIFFUSE":
        return references.diffuse_material(f"report {look}")
    material = _skin_look(sphere, scene, bpy.data.materials["report base"], model, overrides, inputs,
                          curvature_per_mm=1.0 / radius_mm, lut_model=lut_model or "ring", lut_size=lut_size)
    copy = material.copy()
    copy.name = f"report {look}"
    return copy


def _truth_frame(size, radius_mm, sun, scale=2.2):
    """Ground-truth radiance of the ortho sphere frame (camera along +Y), white albedo, radiance-1 sun."""
    x = ((np.arange(size) + 0.5) / size * 2 - 1) * scale / 2
    xx, zz = np.meshgrid(x, x)
    r2 = xx**2 + zz**2
    inside = r2 < 1.0
    normal = np.dstack([xx, -np.sqrt(np.clip(1 - r2, 0, 1)), zz])  # facing the camera at -Y
    light = np.array(sun.matrix_world.col[2][:3])
    ndotl = np.clip(normal @ light, -1, 1)
    truth = groundtruth.sphere_reference(ndotl[inside], radius_mm)
    frame = np.zeros((size, size, 3))
    frame[inside] = truth
    return frame, inside


def _cycles_frames(scene, samples_list):
    """{samples: (pixels RGB, seconds)} of Cycles renders, each with its own seed (independent noise);
    the scene goes back to EEVEE afterwards."""
    eevee = (scene.render.engine, scene.eevee.taa_render_samples)
    out = {}
    for samples in samples_list:
        references.configure_cycles(scene, samples, seed=samples)
        pixels, seconds = references.render_seconds(scene)
        out[samples] = (pixels[..., :3].astype(np.float64), seconds)
    scene.render.engine = eevee[0]
    scene.eevee.taa_render_samples = eevee[1]
    return out


def rendered_sweep(radii, size, samples, lut_size, cycles_samples):
    """Every look, EEVEE's subsurface and Cycles rendered on spheres of ``radii`` (mm) against the truth frames.

    Returns {look: [per-radius error dicts]} and {radius: Cycles convergence}."""
    scene, sphere, sun = _sphere_scene(size, samples, radii[0])
    scene.render.resolution_x = scene.render.resolution_y = size
    per_look, convergence = {}, {}
    for radius in radii:
        truth, inside = _truth_frame(size, radius, sun)
        x = ((np.arange(size) + 0.5) / size * 2 - 1) * 1.1
        mask = inside & (x[None, :] ** 2 + x[:, None] ** 2 < 0.95**2)  # away from the silhouette's mixed pixels
        for look in RENDER_LOOKS:
            sphere.material_slots[0].material = _apply_look(sphere, scene, look, radius, lut_size)
            pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
            per_look.setdefault(look, []).append({"radius_mm": radius, **_errors(pixels, truth, mask)})
        sphere.material_slots[0].material = references.subsurface_material(f"report sss {radius:g}", radius)
        pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
        per_look.setdefault(EEVEE_SSS, []).append({"radius_mm": radius, **_errors(pixels, truth, mask)})
        frames = references.cycles_reference_frames(scene, sphere, f"report cycles {radius:g}", radius,
                                                    cycles_samples, _cycles_frames)
        convergence[radius] = _cycles_convergence(frames, truth, mask)
        best = convergence[radius]["errors"][max(cycles_samples)]
        per_look.setdefault(CYCLES, []).append({"radius_mm": radius, **best})
    return per_look, convergence


def _mean(entries, key):
    return float(np.mean([e[key] for e in entries])) if entries else float("nan")


#: The head's looks shown as frames and heat maps (all of them are in the table).
HEAD_FIGURES = ("lambert", "wrap", "pre_integrated_constant_curvature", "pre_integrated_baked_normals",
                "pre_integrated_sphere_lut", "eevee_principled_subsurface", "cycles_random_walk_skin")


def _head_section(head, study) -> list:
    """The scanned head's section: the texture-space study's Markdown (``texture_truth_head.markdown``) and
    its frames with heat maps."""
    lines = ["## Scanned head with its normal map, one key light", "",
             "The head: \"Infinite, 3D Head Scan\" by Lee Perry-Smith (www.ir-ltd.net, based on a work at "
             "www.triplegangers.com), CC BY 3.0; rendered here white with its normal map, without its colour.", "",
             "Ground truth: the detailed normal's irradiance saturate(N.L) x visibility per texel of the head's UV "
             "layout, diffused over the surface in mm across UV seams (`docs/texture_truth.md` gives the method, "
             "its checks and the terms). The floor: EEVEE's Lambert frame against the undiffused irradiance with "
             "the same visibility.", ""]
    lines += study.markdown(head, "python -m skin_shading bench report").splitlines()
    shown = ["truth_eevee", *(k for k in HEAD_FIGURES if k in head["rows"])]
    lines += ["", "| " + " | ".join(k.replace("_", " ") for k in shown) + " |", "|" + " --- |" * len(shown),
              "| " + " | ".join(f"![](head_{k}.png)" for k in shown) + " |",
              "| | " + " | ".join(f"![](head_diff_{k}.png)" for k in shown[1:]) + " |", ""]
    return lines


def memory_rows(lut_size):
    """(texture, width, height, count) of what the skin material adds to a scene."""
    shadow = lut_core.ShadowLutAxes()
    return [("diffusion LUT", lut_size, lut_size, 1), ("shadow-edge LUT", shadow.width, shadow.height, 1),
            ("curvature bake (default size)", 2048, 2048, 1),
            ("softened normal maps (for a 2048^2 normal map)", 2048, 2048, 3)]


def _plot_error_vs_time(rows, path):
    """Error against cost, two ways: the measured frame time (median, bars the rounds' range) and the
    nodes EEVEE compiles (a deterministic cost: no machine's noise moves it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (timed, counted) = plt.subplots(1, 2, figsize=(11, 4), dpi=100, sharey=True)
    for row in rows:
        label = row["look"].replace("_", " ")
        low, high = row["time_spread"]
        timed.errorbar(row["time_ratio"], row["rmse"], xerr=[[row["time_ratio"] - low], [high - row["time_ratio"]]],
                       fmt="o", ms=6, capsize=3)
        timed.annotate(label, (row["time_ratio"], row["rmse"]), fontsize=8, xytext=(4, 4), textcoords="offset points")
        counted.scatter(row["nodes"], row["rmse"], s=40)
        counted.annotate(f"{label} ({row['lookups']} lookups)", (row["nodes"], row["rmse"]), fontsize=8,
                         xytext=(4, 4), textcoords="offset points")
    timed.set_xlabel("EEVEE frame time (CPU) / Lambert's (bars: the rounds' range)")
    timed.set_ylabel("RMSE vs ground truth (linear RGB, mean over radii)")
    counted.set_xlabel("nodes EEVEE compiles (groups inlined, one sun)")
    for ax in (timed, counted):
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    fig.suptitle("What accuracy costs")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _parser():
    parser = argparse.ArgumentParser(prog="python -m skin_shading bench report", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"), help="folder for report.md and figures")
    parser.add_argument("--size", type=int, default=512, help="frame size for timing (default 512)")
    parser.add_argument("--frame-size", type=int, default=256, help="size of the side-by-side frames")
    parser.add_argument("--sweep-size", type=int, default=64, help="frame size of the rendered radius sweep")
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=7, help="timed renders per look (median; default 7)")
    parser.add_argument("--radii", default="1,2,3,5,10,20,50,100", help="sphere radii in mm for the error sweep")
    parser.add_argument("--frame-radius-mm", type=float, default=3.0)
    parser.add_argument("--lut-size", type=int, default=256)
    parser.add_argument("--cycles-samples", type=int, default=64,
                        help="Cycles samples N; the reference is rendered at N, 2N and 4N (default 64)")
    parser.add_argument("--head-size", type=int, default=None,
                        help="compared pixels of the scanned-head study (default: texture_truth_head's, 256)")
    parser.add_argument("--no-head", action="store_true", help="leave the scanned-head study out")
    parser.add_argument("--no-transmission", action="store_true", help="leave the back-lit slabs out")
    parser.add_argument("--no-shading", action="store_true", help="leave the LUT samplings' shading table out")
    parser.add_argument("--quick", action="store_true", help="tiny settings (for the test suite)")
    return parser


def _twin_errors(radii) -> dict:
    """Error per N.L of every look's numpy twin over the radius sweep: {look: [per-radius rows]}."""
    twins = {}
    for row in accuracy.radius_sweep(radii):
        if row["look"] != "ground_truth":
            twins.setdefault(row["look"], []).append(row)
    return twins


def _timed_rows(scene, sphere, materials, rendered, repeats) -> list:
    """Per look: frame time (CPU) as per-round ratios to Lambert's, the static node count, and the rendered
    sweep's errors."""
    # (one timed round is the quick form's smoke run: one warm-up to compile the shaders is enough there)
    times = bench_render.time_rounds(scene, sphere, materials, repeats, cpu=True, warm_up=2 if repeats > 1 else 1)
    rows = []
    for look, rounds, material in zip([*RENDER_LOOKS, EEVEE_SSS], times, materials):
        errors = rendered[look]
        ratio, low, high = bench_render.ratio_spread(rounds, times[0])
        count = bench_shading.count_nodes(material.node_tree)
        rows.append({"look": look, "seconds": float(np.median(rounds)), "time_ratio": ratio, "time_spread": (low, high),
                     "nodes": sum(count.values()),
                     "lookups": count["LUT lookups"] + count["other lookups"],
                     "rmse": _mean(errors, "rmse"), "max": max(e["max"] for e in errors), "de00": _mean(errors, "de00")})
    return rows


def _save_frames(scene, sphere, sun, materials, args, cycles_samples) -> list:
    """Frames of every look, the ground truth and heat maps at the frame radius, into ``args.out``;
    returns the looks shown."""
    scene.render.resolution_x = scene.render.resolution_y = args.frame_size
    scene.camera.data.ortho_scale = 2.2
    truth, inside = _truth_frame(args.frame_size, args.frame_radius_mm, sun)
    _save(truth, args.out / "frame_ground_truth.png")
    frame_looks = [*RENDER_LOOKS, EEVEE_SSS]
    for look, material in zip(frame_looks, materials):
        sphere.material_slots[0].material = material
        pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
        _save(pixels, args.out / f"frame_{look}.png")
        _save(_heat(pixels, truth, inside), args.out / f"diff_{look}.png", srgb=False)
    pixels = references.cycles_reference_frames(scene, sphere, "report cycles frame", args.frame_radius_mm,
                                                cycles_samples[-1:], _cycles_frames)[cycles_samples[-1]][0]
    _save(pixels, args.out / f"frame_{CYCLES}.png")
    _save(_heat(pixels, truth, inside), args.out / f"diff_{CYCLES}.png", srgb=False)
    for model in ("ring", "sphere"):
        lut = lut_core.generate(args.lut_size, args.lut_size, model=model)
        _save(lut.data.astype(np.float64), args.out / f"lut_{model}.png")
    return [*frame_looks, CYCLES]


def _head_study(args):
    """The scanned head with its normal map against the texture-space truth, or None (left out or absent)."""
    from . import texture_truth_head
    from .demo_scene import assets_dir

    if args.no_head:
        return None
    settings = texture_truth_head.Settings.quick() if args.quick else texture_truth_head.Settings()
    if args.head_size:
        settings = replace(settings, frame=args.head_size)
    return texture_truth_head.study(assets_dir(), settings, out=args.out)


def _later_sections(args) -> list:
    """The sections that replace the open scene: light through thin slabs, and the LUT samplings."""
    from . import transmission_study

    lines = [] if args.no_transmission else transmission_study.report_section(
        **({"thicknesses": (3.0,), "size": 8, "timing_size": 32, "samples": 1, "repeats": 1} if args.quick else
           {"timing_size": args.size, "samples": args.samples, "repeats": args.repeats}))
    if not args.no_shading:
        lines += bench_shading.markdown(bench_shading.measure(
            **({"size": 32, "samples": 1, "repeats": 1, "bake_size": 64, "warm_up": 0} if args.quick else {})))
    return lines


def _radius_tables(radii, rendered, convergence, twins, cycles_samples, label) -> list:
    """Cycles' convergence per radius, the rendered errors per radius and the numpy twins' per radius."""
    lines = []
    lines += ["", "Cycles Random Walk (Skin) as a second reference: its RMSE against the ground truth at N, 2N and 4N "
              "samples, the noise-free part extrapolated from RMSE^2 = bias^2 + noise^2/N, and the RMSE between "
              "the 2N and 4N frames (the noise left). What remains is where the two references disagree: "
              "light through thin spheres, the entry and exit at the surface.", "",
              "| r (mm) | " + " | ".join(f"RMSE {n} spp" for n in cycles_samples) + " | RMSE, noise-free | 2N vs 4N |",
              "| --- |" + " --- |" * (len(cycles_samples) + 2)]
    for r in radii:
        c = convergence[r]
        lines.append(f"| {r:g} | " + " | ".join(f"{c['errors'][n]['rmse']:.4f}" for n in cycles_samples)
                     + f" | {c['rmse_limit']:.4f} | {c['rmse_between']:.4f} |")
    lines += ["", "Rendered error per radius (RMSE / max / mean CIEDE2000):", "",
              "| r (mm) | " + " | ".join(label[k] for k in rendered) + " |", "| --- |" + " --- |" * len(rendered)]
    for index, r in enumerate(radii):
        cells = [f"{e[index]['rmse']:.4f} / {e[index]['max']:.3f} / {e[index]['de00']:.2f}" for e in rendered.values()]
        lines.append(f"| {r:g} | " + " | ".join(cells) + " |")
    lines += ["", "The numpy twins of the node groups over uniformly spaced N.L (no pixels, no EEVEE), per radius "
              "(RMSE / max / mean CIEDE2000):", "",
              "| r (mm) | " + " | ".join(k.replace("_", " ") for k in twins) + " |", "| --- |" + " --- |" * len(twins)]
    for r in radii:
        cells = []
        for look, entries in twins.items():
            e = next(x for x in entries if x["radius_mm"] == r)
            cells.append(f"{e['rmse']:.4f} / {e['max_abs']:.3f} / {e['de00_mean']:.2f}")
        lines.append(f"| {r:g} | " + " | ".join(cells) + " |")
    return lines


def _sphere_lines(args, radii, rows, rendered, convergence, twins, cycles_samples, frame_looks) -> list:
    """The Markdown of the sphere sweep: the look table, Cycles' convergence, per-radius errors, the goal and
    the frames."""
    label = {look: look.replace("_", " ") for look in [*frame_looks, "ground_truth"]}
    cycles_errors = rendered[CYCLES]
    cycles_seconds = float(np.median([c["seconds"][cycles_samples[-1]] for c in convergence.values()]))
    lines = [
        "# What accuracy costs in time",
        "",
        f"Generated by `python -m skin_shading bench report` on {datetime.date.today()}, "
        f"{platform.machine()} ({os.cpu_count()} cores, {platform.system()}), Blender {bpy.app.version_string}, "
        f"EEVEE on this machine's OpenGL ({args.size}x{args.size}, {args.samples} samples, median of {args.repeats} "
        "interleaved renders after a warm-up), Cycles on the CPU.",
        "",
        f"Error: every look rendered on spheres of radius {', '.join(f'{r:g}' for r in radii)} mm "
        f"({args.sweep_size}x{args.sweep_size} frames, side-lit by a radiance-1 sun, white albedo, no specular) "
        "against the profile diffused over the sphere's surface; linear RGB, mean over the radii (max: the "
        "largest). Time: EEVEE frame time (the process's CPU time, llvmpipe's threads included: steadier than wall "
        "time on a shared machine) / Lambert's (a white Diffuse BSDF) on a sphere filling the frame, per "
        "interleaved round: the median and the rounds' range (here EEVEE's fixed per-sample cost is most of a "
        "frame and a Lambert's shading is inside the noise of it: the shading-time comparison, against a "
        "Principled BSDF where it resolves, is the section 'Cheaper shading' below); nodes: the material's "
        "after inlining its groups (one sun), of which image lookups, a cost no machine's noise changes.",
        "",
        "| look | frame time / Lambert, median (min-max) | nodes (image lookups) | RMSE | max error | "
        "mean CIEDE2000 |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        low, high = row["time_spread"]
        lines.append(f"| {label.get(row['look'], row['look'])} | {row['time_ratio']:.2f} ({low:.2f}-{high:.2f}) | "
                     f"{row['nodes']} ({row['lookups']}) | {row['rmse']:.4f} | {row['max']:.4f} | {row['de00']:.2f} |")
    lines.append(f"| {label[CYCLES]} ({cycles_samples[-1]} samples) | {cycles_seconds:.2f} s a "
                 f"{args.sweep_size}x{args.sweep_size} frame (CPU) | | {_mean(cycles_errors, 'rmse'):.4f} | "
                 f"{max(e['max'] for e in cycles_errors):.4f} | {_mean(cycles_errors, 'de00'):.2f} |")
    lines += _radius_tables(radii, rendered, convergence, twins, cycles_samples, label)
    pre = next(row for row in rows if row["look"] == "pre_integrated_ring")
    wrap = next(row for row in rows if row["look"] == "wrap")
    lines += ["", f"Goal: pre-integrated error at most half of wrap lighting's "
              f"({pre['rmse']:.4f} vs {wrap['rmse']:.4f}: {'met' if pre['rmse'] <= wrap['rmse'] / 2 else 'NOT met'}), "
              f"at no more than 1.15x Lambert's frame time ({pre['time_ratio']:.2f}x: "
              f"{'met' if pre['time_ratio'] <= 1.15 else 'NOT met'}).", "",
              "![error vs time](error_vs_time.png)", "",
              f"Frames (sphere of radius {args.frame_radius_mm:g} mm, side-lit): ground truth, then each look and "
              "its difference (red: 0-0.1, yellow above).", ""]
    lines.append("| ground truth | " + " | ".join(label[look] for look in frame_looks) + " |")
    lines.append("| --- |" + " --- |" * len(frame_looks))
    lines.append("| ![](frame_ground_truth.png) | " + " | ".join(f"![](frame_{look}.png)" for look in frame_looks) + " |")
    lines.append("| | " + " | ".join(f"![](diff_{look}.png)" for look in frame_looks) + " |")
    return lines + [""]


def _head_lines(args, head) -> list:
    """The head's section, or a line saying why it is missing."""
    from . import texture_truth_head
    from .demo_scene import assets_dir

    if head is None:
        why = "left out (--no-head)" if args.no_head else f"the asset is not at `{assets_dir()}` (set SKIN_SHADING_ASSETS)"
        print(f"scanned head study skipped: {why}")
        lines = [f"Scanned head: not measured, {why}.", ""]
    else:
        lines = _head_section(head, texture_truth_head)
    return lines


def _memory_lines(lut_size) -> list:
    lines = ["LUTs (sRGB-encoded for viewing): ring ![](lut_ring.png) sphere ![](lut_sphere.png)", "",
             "Memory of the extra textures (Blender keeps float images as 32-bit RGBA: 16 bytes a texel):", "",
             "| texture | size | MiB |", "| --- | --- | --- |"]
    for name, w, h, count in memory_rows(lut_size):
        lines.append(f"| {name} | {w}x{h}{f' x {count}' if count > 1 else ''} | {16 * w * h * count / 2**20:.2f} |")
    return lines + [""]


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.quick:
        (args.size, args.frame_size, args.sweep_size, args.samples, args.repeats, args.radii, args.lut_size,
         args.cycles_samples) = 48, 32, 24, 1, 1, "3", 64, 2
    radii = tuple(float(r) for r in args.radii.split(","))
    cycles_samples = (args.cycles_samples, 2 * args.cycles_samples, 4 * args.cycles_samples)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as ex:
        parser.error(f"cannot create {args.out}: {ex}")

    twins = _twin_errors(radii)
    rendered, convergence = rendered_sweep(radii, args.sweep_size, args.samples, args.lut_size, cycles_samples)
    # Frame times, then frames, on one sphere scene.
    scene, sphere, sun = _sphere_scene(args.size, args.samples, args.frame_radius_mm)
    scene.camera.data.ortho_scale = 1.6  # fill the frame for timing
    materials = [_apply_look(sphere, scene, look, args.frame_radius_mm, args.lut_size) for look in RENDER_LOOKS]
    materials.append(references.subsurface_material("report sss timing", args.frame_radius_mm))
    rows = _timed_rows(scene, sphere, materials, rendered, args.repeats)
    frame_looks = _save_frames(scene, sphere, sun, materials, args, cycles_samples)
    _plot_error_vs_time(rows, args.out / "error_vs_time.png")
    head = _head_study(args)
    later = _later_sections(args)  # these replace the sphere scene

    lines = _sphere_lines(args, radii, rows, rendered, convergence, twins, cycles_samples, frame_looks)
    lines += _head_lines(args, head) + later + _memory_lines(args.lut_size)
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:9 + len(rows) + 1]))
    if head is not None:
        print("scanned head: " + "; ".join(f"{k} RMSE {row['eevee_head']['rmse']:.4f}"
                                           for k, row in head["rows"].items() if row.get("eevee_head")))
    print(f"wrote {args.out / 'report.md'} and figures")
    return 0
