"""What the artist's material costs and how its specular compares with Cycles: ``python -m skin_shading bench material``.

1. Apply on the scanned head (Suzanne when absent): the first apply (LUT made), applying again, a
   live control change (a value: nothing rebuilt), a profile change (LUT rewritten in place), a
   custom scatter radius (Christensen-Burley fitted by Gaussians, then its LUT) against the default
   profile's LUT.  Medians of ``--repeats`` runs.
2. The specular against Cycles' Principled BSDF: the head with a black albedo (only the specular
   shows), under a key light (black world) and under Blender's studio HDRI (no lamp); the skin's
   paper Blinn-Phong and its physical lobes rendered by EEVEE against Cycles' Principled specular
   (black base colour, no subsurface, the same roughness and IOR 1.4, denoised), RMSE over the head,
   with EEVEE's own rendering of that Principled BSDF as the floor (EEVEE against Cycles alone).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import bpy
import numpy as np

from skin_shading.core import lut as lut_core
from skin_shading.core import profile as profile_core
from skin_shading.blender import render
from skin_shading.blender.material import apply_skin_material

from . import demo, references


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times), max(times)


def _subject(size):
    scene, objects, sun = demo.build_scene(["head" if (demo.assets_dir() / "LeePerrySmith.glb").is_file()
                                            else "suzanne"], size, samples=1)
    obj, _ = objects[0]
    if obj.type == "MESH" and (demo.assets_dir() / "LeePerrySmith.glb").is_file():
        obj["skin_mm_per_unit"] = demo.HEAD_MM_PER_UNIT  # the scan is not in mm (see demo.py)
    return scene, obj, sun


def apply_costs(repeats: int) -> list:
    scene, obj, sun = _subject(64)
    rows = []
    start = time.perf_counter()
    result = apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    rows.append(("first apply (the material, its groups and its 256^2 LUT made)", time.perf_counter() - start,
                 None, None))
    rows.append(("apply again (the LUT exists)", *_median_time(
        lambda: apply_skin_material(obj, None, scene=scene), repeats)))
    group = result.material.node_tree.nodes["Skin Material"]
    values = iter([1.5, 0.8] * repeats)
    rows.append(("a live control (Scatter Scale): a value, nothing rebuilt", *_median_time(
        lambda: setattr(group.inputs["Scatter Scale"], "default_value", next(values)), repeats)))
    settings = getattr(result.material, "skin_shading", None)
    if settings is not None:
        names = iter(["JENSEN_SKIN1", "DEON"] * repeats)
        rows.append(("a profile preset (the LUTs rewritten in place)", *_median_time(
            lambda: setattr(settings, "profile", next(names)), repeats)))
    rows.append(("default profile's 256^2 LUT (generate)", *_median_time(lambda: lut_core.generate(256, 256),
                                                                          repeats)))
    radius = (6.0, 1.4, 0.9)
    rows.append(("custom radius: Burley fit by 6 Gaussians", *_median_time(
        lambda: profile_core.burley_profile(radius), repeats)))
    rows.append(("custom radius: fit + its 256^2 LUT", *_median_time(
        lambda: lut_core.generate(256, 256, profile=profile_core.burley_profile(radius)), repeats)))
    return rows


def _studio_world(scene):
    world = bpy.data.worlds.new("Skin Bench Studio")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    tree = world.node_tree
    background = next(n for n in tree.nodes if n.type == "BACKGROUND")
    texture = tree.nodes.new("ShaderNodeTexEnvironment")
    path = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world")) / "studio.exr"
    texture.image = bpy.data.images.load(str(path), check_existing=True)
    tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    scene.world = world
    return path.name


def _cycles_specular(obj, roughness):
    material = references.new_material("Cycles specular reference")
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    bsdf.inputs["Subsurface Weight"].default_value = 0.0
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["IOR"].default_value = 1.4
    bsdf.inputs["Specular IOR Level"].default_value = 0.5
    skin = obj.active_material
    normal = skin.node_tree.nodes.get("Skin Normal Map")
    if normal is not None:  # the same normal map, through a copy of its nodes
        references.connect_normal_map(material, bsdf, normal.inputs["Color"].links[0].from_node.image, normal.uv_map)
    return material


def specular_comparison(size: int, cycles_samples: int, out_dir=None) -> list:
    rows, sheet = [], []
    for lighting in ("key light", "studio HDRI"):
        scene, obj, sun = _subject(size)
        scene.eevee.taa_render_samples = 16  # the physical lobes are sampled: as many as a final frame
        scene.render.film_transparent = True  # alpha: the head's pixels (the world still lights it)
        if lighting == "studio HDRI":
            name = _studio_world(scene)
            bpy.data.objects.remove(sun)
            lighting = f"{lighting} ({name}, no lamp)"
        else:
            render.plain_world(scene, (0.0, 0.0, 0.0))
        frames = {}
        for specular in ("PAPER", "PHYSICAL"):
            result = apply_skin_material(obj, "PRE_INTEGRATED", scene=scene, specular=specular)
            group = result.material.node_tree.nodes["Skin Material"]
            if group.inputs["Albedo"].is_linked:
                result.material.node_tree.links.remove(group.inputs["Albedo"].links[0])
            group.inputs["Albedo"].default_value = (0.0, 0.0, 0.0, 1.0)  # only the specular shows
            pixels = render.render_pixels(scene).astype(np.float64)
            frames[specular] = pixels[..., :3]
            head = pixels[..., 3] > 0.99
            roughness = float(group.inputs["Specular Roughness"].default_value)
        # The same physical specular with Unreal's two lobes (Lobe Split 1) instead of one.
        group.inputs["Lobe Split"].default_value = 1.0
        frames["PHYSICAL, 2 lobes"] = render.render_pixels(scene)[..., :3].astype(np.float64)
        skin = obj.active_material
        obj.active_material = _cycles_specular(obj, roughness)
        # EEVEE's own Principled BSDF, the reference's very BSDF: how far EEVEE itself is from Cycles here.
        frames["EEVEE Principled"] = render.render_pixels(scene)[..., :3].astype(np.float64)
        scene.render.engine = "CYCLES"
        scene.cycles.samples = cycles_samples
        scene.cycles.use_denoising = True
        reference = render.render_pixels(scene)[..., :3].astype(np.float64)
        scene.render.engine = render.eevee_engine_id()
        obj.active_material = skin
        # Display-referred (clipped to [0, 1]): a few pixels of the HDRI's light source reflected at full
        # HDR strength would otherwise be the whole RMSE.
        for specular, frame in frames.items():
            error = np.clip(frame[head], 0, 1) - np.clip(reference[head], 0, 1)
            rows.append((lighting, specular, float(np.sqrt(np.mean(error**2))), float(np.mean(np.abs(error))),
                         float(np.clip(frame[head], 0, 1).mean()), float(np.clip(reference[head], 0, 1).mean())))
        sheet.append((lighting, {**frames, "Cycles (reference)": reference}))
    if out_dir is not None:
        _contact_sheet(sheet, rows, out_dir / "specular_comparison.png")
    return rows


def _contact_sheet(sheet, rows, path):
    """One labelled PNG: a row per lighting, a column per specular (sRGB, exposure x4 to show it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = {(lighting, specular): rmse for lighting, specular, rmse, *_ in rows}
    columns = list(sheet[0][1])
    figure, axes = plt.subplots(len(sheet), len(columns), figsize=(2.2 * len(columns), 2.8 * len(sheet)))
    for r, (lighting, frames) in enumerate(sheet):
        for c, name in enumerate(columns):
            ax = axes[r][c]
            image = np.clip(frames[name][::-1] * 4.0, 0, 1) ** (1 / 2.2)
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            label = name if (lighting, name) not in errors else f"{name}\nRMSE {errors[(lighting, name)]:.4f}"
            ax.set_title(label, fontsize=8)
            if c == 0:
                ax.set_ylabel(lighting, fontsize=8)
    figure.suptitle("specular only (black albedo), x4 exposure; RMSE against Cycles' Principled specular", fontsize=9)
    figure.tight_layout(h_pad=1.5)
    figure.savefig(path, dpi=100)
    plt.close(figure)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skin_shading bench material", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per timing (median; default 5)")
    parser.add_argument("--size", type=int, default=256, help="frame size of the specular comparison (default 256)")
    parser.add_argument("--cycles-samples", type=int, default=128, help="Cycles samples of the reference (default 128)")
    parser.add_argument("--skip-specular", action="store_true", help="only the timings")
    parser.add_argument("--out", type=Path, default=None, help="write the specular frames here as PNGs")
    args = parser.parse_args(argv)
    if not (1 <= args.repeats <= 100 and 16 <= args.size <= 2048 and 1 <= args.cycles_samples <= 4096):
        parser.error("--repeats must be 1-100, --size 16-2048, --cycles-samples 1-4096")
    import skin_shading

    skin_shading.register()  # the panel's properties (profile changes) are part of what is timed
    try:
        print(f"Blender {bpy.app.version_string}; subject: "
              f"{'the scanned head' if (demo.assets_dir() / 'LeePerrySmith.glb').is_file() else 'Suzanne'}")
        print(f"{'step':62s} {'median s':>9s} {'min':>8s} {'max':>8s}")
        for name, median, low, high in apply_costs(args.repeats):
            extra = f" {low:8.4f} {high:8.4f}" if low is not None else ""
            print(f"{name:62s} {median:9.4f}{extra}")
        if not args.skip_specular:
            print()
            print(f"specular only (black albedo), {args.size}^2, EEVEE 16 samples vs Cycles {args.cycles_samples} "
                  "samples denoised (Principled: black base, no subsurface, same roughness, IOR 1.4)")
            print(f"{'lighting':40s} {'specular':17s} {'RMSE':>8s} {'MAE':>8s} {'mean':>8s} {'Cycles mean':>12s}")
            if args.out is not None:
                args.out.mkdir(parents=True, exist_ok=True)
            for lighting, specular, rmse, mae, mean, reference in specular_comparison(
                    args.size, args.cycles_samples, args.out):
                print(f"{lighting:40s} {specular:17s} {rmse:8.4f} {mae:8.4f} {mean:8.4f} {reference:12.4f}")
    finally:
        skin_shading.unregister()
    return 0
