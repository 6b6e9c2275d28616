"""``python -m evaluation.bench_lights``: what the skin material costs as the scene's lights grow.

Each scattered light gives the material its own Skin Light, shading and mix groups, which EEVEE compiles
into the shader; the material scatters only the K strongest lights at the object (``core.effects
.select_lights``, K = 4 by default) and lets the rest reach the skin through EEVEE's own lighting.  For
1, 4, 16 and 64 lights this prints, per material: the node count after inlining
(``material.node_count``), the first render (EEVEE compiles the shader) and the steady frame (median of
the renders after it; wall and CPU seconds), for a Principled BSDF with subsurface, the skin at K = 4 and the skin with every
light scattered; then the error of leaving lights out of the scattering: the K = 4 frame against the
all-scattered one, RMSE and max over the object's pixels, and for scale the frame that scatters no light
(K = 0) against the same.

The scene: a sphere filling a square frame (orthographic camera), a grey world, a sun and N - 1 point,
spot and area lights around it (seeded, powers falling off by 0.8 a light, colours near white, every one
casting shadows); the skin with a normal map (per-channel normals), shadow-edge scattering forced on and
world light: the plan the material takes in a lit shot.  Every material runs in its own process with
Mesa's disk shader cache off, so each first render compiles from nothing.  All-scattered (and K = 0) runs
up to ``--all-max`` lights (default 16), with K = 2 and 8 too (``--error-k``); at 64 lights every light
scattered is a ~10,800-node shader whose uniform block EEVEE cannot link (llvmpipe: 220 KB against a 64 KB
limit), so it renders EEVEE's error material.  A shader that does not link is flagged in the table, and a
material that takes longer than ``--case-timeout`` is reported as such.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KINDS = ("principled", "skin", "skin_all", "skin_none")
TITLES = {"principled": "Principled BSDF (subsurface)", "skin": "skin, K = {k}", "skin_all": "skin, every light scattered",
          "skin_none": "skin, no light scattered (K = 0)"}
#: The longest one material may take (its process is stopped and the row says so).
CASE_TIMEOUT_S = 900


def add_lights(bpy, count: int, seed: int = 14) -> list:
    """A sun and ``count - 1`` point, spot and area lights around the origin, aimed at it (seeded)."""
    from mathutils import Vector

    rng = np.random.default_rng(seed)
    out = []
    for index in range(count):
        kind = "SUN" if index == 0 else ("POINT", "SPOT", "POINT", "AREA")[index % 4]
        theta = rng.uniform(0.0, 2.0 * math.pi)
        elevation = rng.uniform(-0.3, 1.2)
        distance = rng.uniform(3.0, 6.0)
        location = Vector((math.cos(theta) * math.cos(elevation), math.sin(theta) * math.cos(elevation),
                           math.sin(elevation))) * distance
        bpy.ops.object.light_add(type=kind, location=location)
        ob = bpy.context.active_object
        ob.name = f"Light {index:02d} {kind.title()}"
        ob.rotation_euler = location.to_track_quat("Z", "Y").to_euler()  # +Z away from the origin: shines at it
        data = ob.data
        data.color = tuple(float(c) for c in rng.uniform(0.7, 1.0, 3))
        if kind == "SUN":
            data.energy = 0.8
            data.angle = math.radians(2.0)
        else:
            data.energy = 200.0 * 0.8 ** (index - 1)
            data.shadow_soft_size = 0.2
            if kind == "SPOT":
                data.spot_size = math.radians(50.0)
                data.spot_blend = 0.2
            elif kind == "AREA":
                data.size = 0.5
        out.append(ob)
    return out


def build_scene(bpy, count: int, size: int, samples: int):
    from skin_shading.blender import render

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    render.configure_eevee(scene, size, size, samples, fast=True)
    scene.render.film_transparent = True  # the object's pixels: alpha
    render.plain_world(scene, (0.1, 0.1, 0.1))
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=96, ring_count=48)
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    bpy.ops.object.camera_add(location=(0, -10, 0), rotation=(math.pi / 2, 0, 0))
    camera = bpy.context.active_object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.2
    scene.camera = camera
    add_lights(bpy, count)
    bpy.context.view_layer.objects.active = sphere
    return scene, sphere


def _source_material(bpy, normal_image, subsurface: bool):
    from . import references

    material = references.new_material("Principled SSS" if subsurface else "Source")
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.8, 0.56, 0.47, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.5
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = normal_image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    if subsurface:
        bsdf.inputs["Subsurface Weight"].default_value = 1.0
        bsdf.inputs["Subsurface Radius"].default_value = (1.0, 0.2, 0.1)
        bsdf.inputs["Subsurface Scale"].default_value = 0.05
    return material


def run_case(count: int, kind: str, size: int, samples: int, repeats: int, k: int, frame_path=None) -> dict:
    """One material in a fresh scene: its node count, first and steady render times (and its frame)."""
    import bpy

    from skin_shading.blender import render
    from skin_shading.blender.material import apply_skin_material, node_count

    scene, sphere = build_scene(bpy, count, size, samples)
    from . import references

    normal_image = references.noise_normal_map("bench lights normal map", 128, 0.2)
    result = {"lights": count, "kind": kind, "k": k}
    start = time.perf_counter()
    if kind == "principled":
        material = _source_material(bpy, normal_image, True)
        sphere.data.materials.append(material)
    else:
        sphere.data.materials.append(_source_material(bpy, normal_image, False))
        applied = apply_skin_material(sphere, "PRE_INTEGRATED", scene=scene, overrides={"shadow_scatter": True},
                                      max_scattered_lights={"skin": k, "skin_none": 0}.get(kind, count))
        material = applied.material
        result["scattered"] = len(applied.plan.scattered)
        result["plan"] = applied.plan.lines()
    result["build_s"] = time.perf_counter() - start
    result["nodes"] = node_count(material)
    start, cpu = time.perf_counter(), time.process_time()
    pixels = render.render_pixels(scene)
    result["first_s"], result["first_cpu_s"] = time.perf_counter() - start, time.process_time() - cpu
    times, cpu_times = [], []
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        pixels = render.render_pixels(scene)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu)
    result["steady_s"], result["steady_cpu_s"] = statistics.median(times), statistics.median(cpu_times)
    if frame_path is not None:
        np.save(frame_path, pixels)
    return result


def frame_error(reference: np.ndarray, frame: np.ndarray) -> dict:
    """RMSE and max of the RGB difference over the object's pixels (alpha > 0.5 in both)."""
    mask = (reference[..., 3] > 0.5) & (frame[..., 3] > 0.5)
    diff = (frame[..., :3] - reference[..., :3])[mask]
    return {"rmse": float(np.sqrt(np.mean(diff**2))), "max": float(np.abs(diff).max()),
            "mean_value": float(reference[..., :3][mask].mean()), "pixels": int(mask.sum())}


def _subprocess(count, kind, args, frame_path, k=None) -> dict:
    env = dict(os.environ, MESA_SHADER_CACHE_DISABLE="true")  # every first render compiles from nothing
    command = [sys.executable, "-m", "evaluation.bench_lights", "--case", str(count), kind,
               "--size", str(args.size), "--samples", str(args.samples), "--repeats", str(args.repeats),
               "-k", str(args.k if k is None else k), "--frame", str(frame_path)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=Path(__file__).resolve().parents[1],
                              timeout=args.case_timeout)
    except subprocess.TimeoutExpired:
        return None
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(command)} failed ({done.returncode}):\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    row = json.loads(lines[-1])
    # A shader EEVEE cannot compile or link renders as its error material: the frame means nothing then.
    output = (done.stdout + done.stderr).splitlines()
    failed = [i for i, line in enumerate(output) if "gpu.shader" in line and "ERROR" in line]
    if failed:
        text = " ".join(" ".join(output[failed[0]:failed[0] + 2]).replace("|", " ").split())
        row["shader_error"] = text[text.find("Error:"):] if "Error:" in text else text
    return row


def _progress(row, args):
    title = TITLES[row["kind"]].format(k=row["k"])
    scattered = f", {row['scattered']} scattered" if "scattered" in row else ""
    failed = "  SHADER DOES NOT LINK: " + row["shader_error"] if "shader_error" in row else ""
    print(f"  {row['lights']:3d} lights  {title:30s} {row['nodes']:6d} nodes{scattered:15s} "
          f"first {row['first_s']:7.2f} s ({row['first_cpu_s']:7.2f} s CPU)  "
          f"steady {row['steady_s']:6.2f} s ({row['steady_cpu_s']:6.2f} s CPU){failed}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.bench_lights",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--lights", type=int, nargs="+", default=[1, 4, 16, 64], help="light counts (1 4 16 64)")
    parser.add_argument("--size", type=int, default=256, help="frame size in pixels (default 256)")
    parser.add_argument("--samples", type=int, default=4, help="EEVEE samples per frame (default 4)")
    parser.add_argument("--repeats", type=int, default=2, help="steady renders after the first (median; default 2)")
    parser.add_argument("-k", type=int, default=4, help="the skin's scattered lights (default 4)")
    parser.add_argument("--all-max", type=int, default=16,
                        help="the most lights rendered all scattered (and with none scattered, for the error) too "
                             "(default 16)")
    parser.add_argument("--error-k", type=int, nargs="*", default=[2, 8],
                        help="more values of K rendered where the error is measured (default 2 8)")
    parser.add_argument("--case-timeout", type=float, default=CASE_TIMEOUT_S,
                        help=f"the longest one material may take, s (default {CASE_TIMEOUT_S})")
    parser.add_argument("--case", nargs=2, metavar=("LIGHTS", "KIND"), help=argparse.SUPPRESS)
    parser.add_argument("--frame", help=argparse.SUPPRESS)
    parser.add_argument("--json", help="write the results to this file too")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    if args.case:
        result = run_case(int(args.case[0]), args.case[1], args.size, args.samples, args.repeats, args.k, args.frame)
        print(json.dumps(result))
        return 0

    import bpy

    print(f"EEVEE, Blender {bpy.app.version_string}, {args.size}x{args.size}, {args.samples} samples, a sphere; "
          f"first render = shader compile + one frame (Mesa's shader cache off), steady = median of {args.repeats}; "
          f"wall seconds and, in brackets, the process's CPU seconds (all its threads: steadier than wall time "
          f"on a shared machine), load average {os.getloadavg()[0]:.1f} at the start")
    rows, frames, skipped, timed_out = [], {}, [], []
    with tempfile.TemporaryDirectory(prefix="skin_bench_lights_") as folder:
        for count in args.lights:
            for kind in KINDS:
                if kind in ("skin_all", "skin_none") and count <= args.k:
                    continue  # all: the same material as K = k; none: only for the error
                if kind == "skin_all" and count > args.all_max:
                    skipped.append(count)
                    continue
                if kind == "skin_none" and (count, "skin_all") not in frames:
                    continue
                frame_path = Path(folder) / f"{count}_{kind}.npy"
                row = _subprocess(count, kind, args, frame_path)
                if row is None:
                    timed_out.append((count, kind))
                    print(f"  {count:3d} lights  {TITLES[kind].format(k=args.k):30s} did not finish in "
                          f"{args.case_timeout:g} s", flush=True)
                    continue
                if "shader_error" not in row:
                    frames[count, kind] = np.load(frame_path)
                rows.append(row)
                _progress(row, args)
            if (count, "skin_all") in frames:
                for k in args.error_k:
                    if k == args.k or k >= count:
                        continue
                    frame_path = Path(folder) / f"{count}_skin_{k}.npy"
                    row = _subprocess(count, "skin", args, frame_path, k)
                    if row is not None and "shader_error" not in row:
                        frames[count, f"skin{k}"] = np.load(frame_path)
                        rows.append(row)
                        _progress(row, args)
        errors = {}
        for count in args.lights:
            if (count, "skin_all") not in frames:
                continue
            for k in sorted({args.k, *args.error_k}):
                key = "skin" if k == args.k else f"skin{k}"
                if (count, key) in frames:
                    errors[count, k] = frame_error(frames[count, "skin_all"], frames[count, key])
            if (count, "skin_none") in frames:  # what scattering every light changes, for scale
                errors[count, 0] = frame_error(frames[count, "skin_all"], frames[count, "skin_none"])
    print()
    print("| lights | material | nodes after inlining | first render, s (CPU s) | steady frame, s (CPU s) |")
    print("| ---: | --- | ---: | ---: | ---: |")
    for row in rows:
        title = TITLES[row["kind"]].format(k=row["k"])
        if row["kind"] == "skin" and row["lights"] <= row["k"]:
            title += " (= every light)"
        if "shader_error" in row:
            title += f" — EEVEE cannot link its shader ({row['shader_error']}): it renders the error material"
        print(f"| {row['lights']} | {title} | {row['nodes']} | {row['first_s']:.2f} ({row['first_cpu_s']:.2f}) | "
              f"{row['steady_s']:.2f} ({row['steady_cpu_s']:.2f}) |")
    for count in skipped:
        print(f"| {count} | {TITLES['skin_all']} | skipped (more than --all-max {args.all_max} lights) | | |")
    for count, kind in timed_out:
        print(f"| {count} | {TITLES[kind].format(k=args.k)} | did not finish in {args.case_timeout:g} s | | |")
    print()
    print("leaving lights out of the scattering: the frame at K against the one with every light scattered, over "
          "the object's pixels (K = 0: no light scattered, the whole of what the scattering changes)")
    print("| lights | K | RMSE | max | RMSE / RMSE at K = 0 | frame mean |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for (count, k), error in sorted(errors.items()):
        whole = errors.get((count, 0))
        ratio = f"{error['rmse'] / whole['rmse']:.2f}" if whole and whole["rmse"] > 0 else ""
        print(f"| {count} | {k} | {error['rmse']:.5f} | {error['max']:.5f} | {ratio} | {error['mean_value']:.4f} |")
    for row in rows:
        if row["kind"] == "skin_all" and "shader_error" in row:
            print(f"{row['lights']} lights, every light scattered: no frame to compare (the shader does not link)")
    for row in rows:
        if row["kind"] == "skin" and row["k"] == args.k and row["lights"] == max(args.lights):
            print(f"plan at {row['lights']} lights:")
            for line in row["plan"]:
                if " light " in line[:10]:
                    print(f"  {line}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "errors": {f"{n} lights, K={k}": v for (n, k), v in errors.items()},
                                               "skipped_all_scattered": skipped, "timed_out": timed_out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
