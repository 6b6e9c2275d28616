"""Benchmarks of the numpy core on generated meshes: curvature (a UV sphere) and thickness (an icosphere).

Used by ``python -m skin_shading bench bake`` (:mod:`evaluation.bench_bake`) and the tests; they time the
product's :func:`skin_shading.core.curvature.vertex_curvature` and :func:`skin_shading.core.thickness.thickness`
on meshes of :mod:`evaluation.meshgen`, whose exact answers are known.  numpy only, no bpy.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from skin_shading.core.curvature import vertex_curvature
from skin_shading.core.thickness import thickness

from . import meshgen


def bench_curvature(n_triangles: int = 1_000_000, smoothing: int = 0, radius: float = 1.0, *, measure: str = "mean",
                    smoothing_mm: float | None = None, runs: int = 3) -> dict:
    """Time :func:`vertex_curvature` on a UV sphere of about ``n_triangles`` triangles (segments =
    2 x rings; ``radius`` in mm for ``smoothing_mm``): median of ``runs`` runs.  Returns ``triangles``, ``vertices``, ``seconds`` and
    ``max_rel_error`` (against 1/radius, over all vertices)."""
    rings = max(2, round(math.sqrt(n_triangles / 4.0)))
    v, f = meshgen.uv_sphere(radius, 2 * rings, rings)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        if smoothing_mm is None and measure == "mean":
            h = vertex_curvature(v, f, smoothing)
        else:
            h = vertex_curvature(v, f, smoothing_mm=smoothing_mm or 0.0, mm_per_unit=1.0, measure=measure)
        times.append(time.perf_counter() - t)
    return {
        "triangles": len(f),
        "vertices": len(v),
        "seconds": float(statistics.median(times)),
        "max_rel_error": float(np.abs(h * radius - 1.0).max()),
    }


def bench_thickness(n_triangles: int = 20_000, repeat: int = 3) -> dict:
    """Seconds (median) of :func:`thickness` with the numpy caster on an icosphere with
    about ``n_triangles`` triangles (radius 40 mm), and its largest relative error against 2r."""
    level = max(0, int(round(math.log(max(n_triangles, 20) / 20.0, 4))))
    v, f = meshgen.icosphere(40.0, level)
    times, result = [], None
    for _ in range(max(1, repeat)):
        result = thickness(v, f)
        times.append(result.seconds)
    err = float(np.abs(result.mm / 80.0 - 1.0).max())
    return {"seconds": float(np.median(times)), "triangles": len(f), "rays": result.rays, "max_rel_error": err}
