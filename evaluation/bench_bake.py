"""Benchmark of the whole bake of the scanned head (``python -m skin_shading bench bake``)."""

from __future__ import annotations

import statistics
import time

import bpy

from . import bake, demo


def head_bake(repeats: int = 3, maps=("curvature", "normals", "lut")):
    """Median seconds of the bake of ``maps`` at 1024^2 on the scanned head (by default curvature, three
    softened normal maps and the LUT; ``("thickness",)`` times the thickness bake)."""
    folder = demo.assets_dir()
    if not (folder / "LeePerrySmith.glb").is_file():
        return None
    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(folder)
    settings = bake.BakeSettings(size=1024, mm_per_unit=demo.HEAD_MM_PER_UNIT, maps=tuple(maps))
    times, stages = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = bake.bake(head, settings, bpy.context.scene)
        times.append(time.perf_counter() - start)
        stages = result.seconds
    detail = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "total")
    return {"seconds": statistics.median(times), "detail": f"{len(head.data.polygons):,} faces; last run: {detail}"}
