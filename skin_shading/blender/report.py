"""``python -m skin_shading bench report``: what accuracy costs in time, as a Markdown table and PNG figures.

Error: each look as the node groups compute it (the numpy twins in ``skin_shading.core``, which
the render tests hold to the EEVEE output within 1e-3) against the ground truth of light diffused
over a sphere's surface (``skin_shading.core.groundtruth.sphere_reference``), over a radius sweep.
Time: EEVEE frames of the same look on a sphere that fills the frame, medians of interleaved
renders in one process, as ratios to Lambert.  Frames: the looks rendered on a sphere of radius
``--frame-radius-mm`` next to the ground truth and a heat map of their difference.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
from pathlib import Path

import numpy as np

import bpy

from ..core import accuracy, groundtruth
from ..core import lut as lut_core
from . import bench_render, render
from .material import apply_skin_material

#: look -> (model for apply_skin_material, overrides, group input values, LUT model)
RENDER_LOOKS = {
    "lambert": ("WRAP", {}, {"Wrap": 0.0, "Scatter Width": 0.0}, None),
    "wrap": ("WRAP", {}, {}, None),
    "pre_integrated_ring": ("PRE_INTEGRATED", {}, {}, "ring"),
    "pre_integrated_sphere": ("PRE_INTEGRATED", {}, {}, "sphere"),
    "pre_integrated_channel_normals": ("PRE_INTEGRATED", {"channel_normals": True}, {}, "ring"),
}
ERROR_LOOK = {"lambert": "lambert", "wrap": "wrap", "pre_integrated_ring": "pre_integrated_ring",
              "pre_integrated_sphere": "pre_integrated_sphere", "pre_integrated_channel_normals": "pre_integrated_ring"}


def _srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _save(pixels, path, srgb=True):
    render.save_png(pixels, path, srgb=srgb)


def _sphere_scene(size, samples, radius_mm):
    scene, sphere = bench_render.build_scene(size, samples)
    render.plain_world(scene, (0.0, 0.0, 0.0))
    sun = next(ob for ob in scene.objects if ob.type == "LIGHT")
    sun.rotation_euler = (math.radians(90) + 0.0, 0.0, math.radians(60))  # side light: the terminator in view
    sun.data.energy = math.pi  # radiance 1 on a white surface facing it
    sphere.data.materials.clear()
    base = bpy.data.materials.new("report base")
    if bpy.app.version < (5, 0, 0):
        base.use_nodes = True
    bsdf = next(n for n in base.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    sphere.data.materials.append(base)
    camera = scene.camera
    camera.data.ortho_scale = 2.2  # the whole sphere in view for the frames
    return scene, sphere, sun


def _apply_look(sphere, scene, look, radius_mm, lut_size):
    model, overrides, inputs, lut_model = RENDER_LOOKS[look]
    sphere.material_slots[0].material = bpy.data.materials["report base"]
    result = apply_skin_material(sphere, model, scene=scene, curvature_per_mm=1.0 / radius_mm,
                                 lut_model=lut_model or "ring", lut_size=lut_size, overrides=overrides)
    for node in result.material.node_tree.nodes:
        if node.type == "GROUP" and node.node_tree == result.group:
            for name, value in {**inputs, "Specular Color": (0.0, 0.0, 0.0, 1.0)}.items():
                if name in node.inputs:
                    node.inputs[name].default_value = value
    copy = result.material.copy()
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


def memory_rows(lut_size):
    """(texture, width, height, count) of what the skin material adds to a scene."""
    shadow = lut_core.ShadowLutAxes()
    return [("diffusion LUT", lut_size, lut_size, 1), ("shadow-edge LUT", shadow.width, shadow.height, 1),
            ("curvature bake (default size)", 2048, 2048, 1),
            ("softened normal maps (for a 2048^2 normal map)", 2048, 2048, 3)]


def _plot_error_vs_time(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for row in rows:
        ax.scatter(row["time_ratio"], row["rmse"], s=40)
        ax.annotate(row["look"].replace("_", " "), (row["time_ratio"], row["rmse"]), fontsize=8,
                    xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("EEVEE frame time / Lambert")
    ax.set_ylabel("RMSE vs ground truth (linear RGB, mean over radii)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.set_title("What accuracy costs in time")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skin_shading bench report", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"), help="folder for report.md and figures")
    parser.add_argument("--size", type=int, default=512, help="frame size for timing (default 512)")
    parser.add_argument("--frame-size", type=int, default=256, help="size of the side-by-side frames")
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--radii", default="1,2,3,5,10,20,50,100", help="sphere radii in mm for the error sweep")
    parser.add_argument("--frame-radius-mm", type=float, default=3.0)
    parser.add_argument("--lut-size", type=int, default=256)
    parser.add_argument("--quick", action="store_true", help="tiny settings (for the test suite)")
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.frame_size, args.samples, args.repeats, args.radii, args.lut_size = 48, 32, 1, 1, "2,10", 64
    radii = tuple(float(r) for r in args.radii.split(","))
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as ex:
        parser.error(f"cannot create {args.out}: {ex}")

    # 1. Error of every look over the radius sweep (numpy twins against the ground truth).
    sweep = accuracy.radius_sweep(radii)
    per_look = {}
    for row in sweep:
        if row["look"] != "ground_truth":
            per_look.setdefault(row["look"], []).append(row)

    # 2. Frame times in EEVEE.
    scene, sphere, sun = _sphere_scene(args.size, args.samples, args.frame_radius_mm)
    scene.camera.data.ortho_scale = 1.6  # fill the frame for timing
    materials = [_apply_look(sphere, scene, look, args.frame_radius_mm, args.lut_size) for look in RENDER_LOOKS]
    subsurface = bench_render._principled(True, bench_render._normal_map(64))
    seconds = bench_render.time_materials(scene, sphere, materials + [subsurface], args.repeats)
    base = seconds[0]
    rows = []
    for look, sec in zip(RENDER_LOOKS, seconds):
        errors = per_look.get(ERROR_LOOK[look], [])
        rows.append({"look": look, "seconds": sec, "time_ratio": sec / base,
                     "rmse": float(np.mean([e["rmse"] for e in errors])) if errors else float("nan"),
                     "max": float(np.max([e["max_abs"] for e in errors])) if errors else float("nan"),
                     "de00": float(np.mean([e["de00_mean"] for e in errors])) if errors else float("nan")})
    sss_ratio = seconds[-1] / base

    # 3. Frames: looks, ground truth and heat maps at the frame radius.
    scene.render.resolution_x = scene.render.resolution_y = args.frame_size
    scene.camera.data.ortho_scale = 2.2
    truth, inside = _truth_frame(args.frame_size, args.frame_radius_mm, sun)
    _save(truth, args.out / "frame_ground_truth.png")
    for look, material in zip(RENDER_LOOKS, materials):
        sphere.material_slots[0].material = material
        pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
        _save(pixels, args.out / f"frame_{look}.png")
        heat = np.zeros_like(pixels)
        diff = np.abs(pixels - truth).max(axis=2) * inside
        heat[..., 0] = np.clip(diff / 0.1, 0, 1)
        heat[..., 1] = np.clip(diff / 0.1 - 1, 0, 1)
        _save(heat, args.out / f"diff_{look}.png", srgb=False)
    # 4. LUT previews.
    for model in ("ring", "sphere"):
        lut = lut_core.generate(args.lut_size, args.lut_size, model=model)
        _save(lut.data.astype(np.float64), args.out / f"lut_{model}.png")
    _plot_error_vs_time(rows, args.out / "error_vs_time.png")

    # 5. The Markdown report.
    lines = [
        "# What accuracy costs in time",
        "",
        f"Generated by `python -m skin_shading bench report` on {datetime.date.today()}, "
        f"{platform.machine()} ({os.cpu_count()} cores, {platform.system()}), Blender {bpy.app.version_string}, "
        f"EEVEE on this machine's OpenGL ({args.size}x{args.size}, {args.samples} samples, median of {args.repeats} "
        "interleaved renders after a warm-up).",
        "",
        "Error: each look as computed by its numpy twin (held to the node groups' EEVEE output within 1e-3 by the "
        "test suite) against the profile diffused over a sphere's surface, sun-lit, white albedo, mean over "
        f"radii {', '.join(f'{r:g}' for r in radii)} mm. Time: EEVEE frame time / Lambert's.",
        "",
        "| look | frame time / Lambert | RMSE | max error | mean CIEDE2000 |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        lines.append(f"| {row['look'].replace('_', ' ')} | {row['time_ratio']:.2f} | {row['rmse']:.4f} | "
                     f"{row['max']:.4f} | {row['de00']:.2f} |")
    lines.append(f"| EEVEE Principled subsurface (weight 1) | {sss_ratio:.2f} | (not measured) | | |")
    lines += ["", "Per radius (RMSE / max / mean CIEDE2000):", "",
              "| r (mm) | " + " | ".join(k.replace("_", " ") for k in per_look) + " |",
              "| --- |" + " --- |" * len(per_look)]
    for r in radii:
        cells = []
        for look, entries in per_look.items():
            e = next(x for x in entries if x["radius_mm"] == r)
            cells.append(f"{e['rmse']:.4f} / {e['max_abs']:.3f} / {e['de00_mean']:.2f}")
        lines.append(f"| {r:g} | " + " | ".join(cells) + " |")
    pre = next(row for row in rows if row["look"] == "pre_integrated_ring")
    wrap = next(row for row in rows if row["look"] == "wrap")
    lines += ["", f"Goal: pre-integrated error at most half of wrap lighting's "
              f"({pre['rmse']:.4f} vs {wrap['rmse']:.4f}: {'met' if pre['rmse'] <= wrap['rmse'] / 2 else 'NOT met'}), "
              f"at no more than 1.15x Lambert's frame time ({pre['time_ratio']:.2f}x: "
              f"{'met' if pre['time_ratio'] <= 1.15 else 'NOT met'}).", "",
              "![error vs time](error_vs_time.png)", "",
              f"Frames (sphere of radius {args.frame_radius_mm:g} mm, side-lit): ground truth, then each look and "
              "its difference (red: 0-0.1, yellow above).", ""]
    lines.append("| ground truth | " + " | ".join(look.replace("_", " ") for look in RENDER_LOOKS) + " |")
    lines.append("| --- |" + " --- |" * len(RENDER_LOOKS))
    lines.append("| ![](frame_ground_truth.png) | " + " | ".join(f"![](frame_{look}.png)" for look in RENDER_LOOKS) + " |")
    lines.append("| | " + " | ".join(f"![](diff_{look}.png)" for look in RENDER_LOOKS) + " |")
    lines += ["", "LUTs (sRGB-encoded for viewing): ring ![](lut_ring.png) sphere ![](lut_sphere.png)", ""]
    lines += ["Memory of the extra textures (Blender keeps float images as 32-bit RGBA: 16 bytes a texel):", "",
              "| texture | size | MiB |", "| --- | --- | --- |"]
    for name, w, h, count in memory_rows(args.lut_size):
        lines.append(f"| {name} | {w}x{h}{f' x {count}' if count > 1 else ''} | {16 * w * h * count / 2**20:.2f} |")
    lines.append("")
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:8 + len(rows) + 1]))
    print(f"wrote {args.out / 'report.md'} and figures")
    return 0
