"""The scanned head in Cycles, with the material's shipped "Skin Cycles" set-up and with the one before
MATERIAL version 5, against the EEVEE look of the same material, lit from behind and from the front.

    python -m evaluation.cycles_head ASSETS [--size 128] [--samples 128] [--out DIR]

``ASSETS`` is the folder of ``LeePerrySmith.glb`` (the scanned head, used where it lies).  Prints the mean
red over the head and the ears per lighting and set-up as a Markdown table (docs/cycles.md, "What the
product ships", holds a run).  Apart from ``evaluation.cycles_calibration`` because it builds on
``transmission_study``, which imports the calibration.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from skin_shading.core.profile import DEON_SKIN

from .cycles_calibration import SEEDS, _table

#: Seeds of the head's two Cycles frames a set-up: the calibration's, far apart in their bits (near seeds
#: correlate, ``cycles_calibration.SEEDS``).
HEAD_SEEDS = SEEDS


#: The sheet's back-lit row is shown this many times brighter (+3 stops); the frames and the table are not.
BACK_SHEET_EXPOSURE = 8.0


def _old_cycles_setup(material) -> None:
    """The "Skin Cycles" set-up before MATERIAL version 5, on a current material: Base Color = whatever
    feeds the group's Albedo (unclamped), Subsurface Radius = the profile's mean distance x Scatter Scale /
    mm per unit (unmapped)."""
    from skin_shading.blender.surface import MATERIAL_MM_PER_UNIT_KEY, group_node

    tree = material.node_tree
    group, cycles = group_node(material), tree.nodes["Skin Cycles"]
    albedo = group.inputs["Albedo"]
    for name in ("Base Color", "Subsurface Radius"):
        for link in list(cycles.inputs[name].links):
            tree.links.remove(link)
    if albedo.is_linked:
        tree.links.new(albedo.links[0].from_socket, cycles.inputs["Base Color"])
    else:
        cycles.inputs["Base Color"].default_value = albedo.default_value
    scale = group.inputs["Scatter Scale"].default_value
    mm_per_unit = float(material[MATERIAL_MM_PER_UNIT_KEY])
    cycles.inputs["Subsurface Radius"].default_value = tuple(
        float(r) * scale / mm_per_unit for r in DEON_SKIN.mean_distance_mm())


def _two_seeds(scene, samples: int, masks: dict) -> dict:
    """Cycles' mean red over each mask from two seeds, and its standard error (pixels independent: the
    pixel filter is 0.01 px wide), with the frames' mean; the scene's engine is EEVEE afterwards."""
    from skin_shading.blender import render

    from . import references

    frames = []
    for seed in HEAD_SEEDS:
        references.configure_cycles(scene, samples, seed)
        frames.append(render.render_pixels(scene).astype(np.float64))
    scene.render.engine = render.eevee_engine_id()
    mean = 0.5 * (frames[0] + frames[1])
    out = {"frame": mean}
    for key, mask in masks.items():
        red = mean[..., 0][mask]
        noise = (frames[0] - frames[1])[..., 0][mask]
        out[key] = (float(red.mean()), float(math.sqrt((noise**2).sum() / 4.0) / mask.sum()))
    return out


def _front_camera(scene, head):
    """``texture_truth_head``'s camera: orthographic along +Y, on the top 45 % of the bust."""
    from . import demo_scene

    demo_scene.frame_camera(scene, [head], margin=1.05)
    camera = scene.camera
    z_min, z_max = (min(c[2] for c in head.bound_box), max(c[2] for c in head.bound_box))
    z_low = z_max - 0.45 * (z_max - z_min)
    camera.location.z = (z_low + z_max) / 2
    camera.data.ortho_scale = 1.02 * (z_max - z_low)
    return camera


def head_study(folder, *, size: int = 128, samples: int = 64, bake_size: int = 256, out=None) -> list[dict]:
    """The scanned head (its albedo and normal map: the artist's case) with the skin material, lit from
    behind (``transmission_study``'s sun and camera, 20 degrees to the head's left) and from the front
    (``texture_truth_head``'s key light and camera; the head as imported, not subdivided), Specular Intensity
    0 in both engines (EEVEE's paper specular and Cycles' GGX layer are different models; the comparison is
    the diffusion).  Per lighting: the EEVEE frame's mean red over the head (every covered pixel) and the
    ears (``transmission_study.ear_mask`` in that camera), and Cycles' with the shipped "Skin Cycles" set-up
    and with the one before (``_old_cycles_setup``), two seeds each (mean, standard error).  Saves the frames
    as PNGs under ``out`` when given, and a sheet ``cycles_head.png`` (rows: back, shown BACK_SHEET_EXPOSURE x
    brighter, and front; columns: EEVEE, Cycles before, Cycles shipped)."""
    from pathlib import Path

    import bpy
    from mathutils import Vector

    from skin_shading.blender import render
    from skin_shading.blender.material import apply_skin_material
    from skin_shading.blender.surface import group_node

    from . import demo_scene
    from . import transmission_study as study

    scene, head, sun = study.head_scene(Path(folder), size=size, bake_size=bake_size, textured=True)
    back_camera = scene.camera
    rows, sheet = [], []
    for lighting in ("back", "front"):
        if lighting == "back":
            towards, scene.camera = study.direction(*study.HEAD_SUN), back_camera
        else:
            towards, scene.camera = demo_scene.KEY_LIGHT_DIRECTION, _front_camera(scene, head)
        sun.rotation_euler = Vector(towards).normalized().to_track_quat("Z", "Y").to_euler()
        bpy.context.view_layer.update()
        data = study.data_frame(scene, head)
        masks = {"head": data["covered"], "ears": study.ear_mask(data)}
        result = apply_skin_material(head, "PRE_INTEGRATED", scene=scene, specular="PAPER")
        group_node(result.material).inputs["Specular Intensity"].default_value = 0.0
        scene.render.engine = render.eevee_engine_id()
        eevee = render.render_pixels(scene).astype(np.float64)
        row = {"lighting": lighting, "pixels": {k: int(m.sum()) for k, m in masks.items()},
               "transmission": bool(result.plan["transmission"]),
               "eevee": {k: float(eevee[..., 0][m].mean()) for k, m in masks.items()}}
        start = time.perf_counter()
        row["shipped"] = _two_seeds(scene, samples, masks)
        row["seconds"] = (time.perf_counter() - start) / len(HEAD_SEEDS)
        _old_cycles_setup(result.material)
        row["before"] = _two_seeds(scene, samples, masks)
        frames = (("eevee", eevee), ("cycles_before", row["before"]["frame"]), ("cycles_shipped", row["shipped"]["frame"]))
        exposure = BACK_SHEET_EXPOSURE if lighting == "back" else 1.0  # back-lit red is ~0.06 at most
        sheet.append(exposure * np.concatenate([f[..., :3] for _, f in frames], axis=1))
        if out is not None:
            Path(out).mkdir(parents=True, exist_ok=True)
            for name, frame in frames:
                rgba = np.array(frame, dtype=np.float32)
                rgba[..., 3] = 1.0
                render.save_png(rgba, Path(out) / f"head_{lighting}_{name}.png")
        rows.append(row)
    if out is not None:  # rows of the frames run bottom to top: the back-lit row last, so it shows on top
        rgb = np.concatenate(sheet[::-1], axis=0).astype(np.float32)
        render.save_png(np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=2),
                        Path(out) / "cycles_head.png")
    return rows


def head_table(rows) -> str:
    """Markdown: per lighting and set-up, mean red over the head and the ears, EEVEE, Cycles (± standard
    error) and Cycles - EEVEE."""
    lines = []
    for row in rows:
        for setup in ("before", "shipped"):
            cells = [row["lighting"], setup]
            for key in ("head", "ears"):
                red, error = row[setup][key]
                eevee = row["eevee"][key]
                cells += [f"{eevee:.5f}", f"{red:.5f} ± {error:.5f}", f"{red - eevee:+.5f}", f"{red / eevee:.2f}"]
            lines.append(cells)
    return _table(["light", "Cycles set-up", "head EEVEE", "head Cycles ± s.e.", "head Cycles - EEVEE",
                   "head Cycles / EEVEE", "ears EEVEE", "ears Cycles ± s.e.", "ears Cycles - EEVEE",
                   "ears Cycles / EEVEE"], lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.cycles_head", description=__doc__.splitlines()[0])
    parser.add_argument("assets", help="folder of LeePerrySmith.glb")
    parser.add_argument("--size", type=int, default=128, help="frame width and height (pixels)")
    parser.add_argument("--samples", type=int, default=64, help="Cycles samples a frame (two seeds a set-up)")
    parser.add_argument("--out", default=None, help="folder for the frames and the sheet (PNG)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    import bpy

    rows = head_study(args.assets, size=args.size, samples=args.samples, out=args.out)
    print(f"# The scanned head: Cycles against EEVEE (mean red)\n\nBlender {bpy.app.version_string}, "
          f"{platform.machine()}, {os.cpu_count()} cores; {args.size}x{args.size}, Cycles {args.samples} samples x 2 "
          "seeds; pixels (ears / head): " + ", ".join(f"{r['lighting']} {r['pixels']['ears']} / {r['pixels']['head']}"
                                                  for r in rows)
          + "; the plan's transmission " + ", ".join(f"{r['lighting']} {'on' if r['transmission'] else 'off'}" for r in rows)
          + f"; Cycles {rows[0]['seconds']:.0f} s a frame.\n")
    print(head_table(rows))
    print(f"\nTotal {time.perf_counter() - t0:.0f} s.")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
