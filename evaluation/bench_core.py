"""Benchmarks of the numpy core on generated inputs: curvature (a UV sphere), thickness (an icosphere) and
the normal-map softening (a synthetic map).

Used by ``python -m skin_shading bench bake`` (:mod:`evaluation.bench_bake`) and the tests; they time the
product's :func:`skin_shading.core.curvature.vertex_curvature` and :func:`skin_shading.core.thickness.thickness`
on meshes of :mod:`evaluation.meshgen`, whose exact answers are known.  numpy only, no bpy.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from skin_shading.core import normalmap
from skin_shading.core.curvature import vertex_curvature, vertex_curvature_steps
from skin_shading.core.thickness import thickness

from . import meshgen


def bench_curvature(n_triangles: int = 1_000_000, smoothing: int = 0, radius: float = 1.0, *, measure: str = "mean",
                    smoothing_mm: float | None = None, runs: int = 3, pieces: bool = False) -> dict:
    """Time :func:`vertex_curvature` on a UV sphere of about ``n_triangles`` triangles (segments =
    2 x rings; ``radius`` in mm for ``smoothing_mm``): median of ``runs`` runs.  Returns ``triangles``, ``vertices``,
    ``seconds``, ``seconds_per_million`` (triangles) and ``max_rel_error`` (against 1/radius, over all vertices);
    with ``pieces``, runs :func:`vertex_curvature_steps` instead and adds ``longest_piece_s``, the longest
    time between two of its yields (what a bake that redraws its progress between them waits at most)."""
    rings = max(2, round(math.sqrt(n_triangles / 4.0)))
    v, f = meshgen.uv_sphere(radius, 2 * rings, rings)
    times, longest = [], 0.0
    for _ in range(runs):
        t = time.perf_counter()
        if smoothing_mm is None and measure == "mean":
            h = vertex_curvature(v, f, smoothing)
        elif pieces:
            gen = vertex_curvature_steps(v, f, smoothing_mm=smoothing_mm or 0.0, mm_per_unit=1.0, measure=measure)
            last = t
            while True:
                try:
                    next(gen)
                except StopIteration as stop:
                    h = stop.value
                    break
                now = time.perf_counter()
                longest, last = max(longest, now - last), now
            longest = max(longest, time.perf_counter() - last)
        else:
            h = vertex_curvature(v, f, smoothing_mm=smoothing_mm or 0.0, mm_per_unit=1.0, measure=measure)
        times.append(time.perf_counter() - t)
    seconds = float(statistics.median(times))
    out = {
        "triangles": len(f),
        "vertices": len(v),
        "seconds": seconds,
        "max_rel_error": float(np.abs(h * radius - 1.0).max()),
    }
    if pieces:
        out["longest_piece_s"] = longest
    return out


def bench_curvature_scaling(triangle_counts=(100_000, 400_000, 1_000_000, 1_700_000), **kwargs) -> list[dict]:
    """:func:`bench_curvature` at each of ``triangle_counts`` (default the bake's settings: radius 100 mm, the
    largest principal curvature smoothed over 2.5 mm, one run each), each row with ``seconds_per_million``
    (triangles): it should stay level (the heat kernel's multigrid needs no more iterations as sigma / h
    grows; on a sphere the smoothing has nothing to do and costs a residual check)."""
    kwargs = {"radius": 100.0, "measure": "max", "smoothing_mm": 2.5, "runs": 1, **kwargs}
    rows = [bench_curvature(n, **kwargs) for n in triangle_counts]
    for row in rows:
        row["seconds_per_million"] = row["seconds"] / (row["triangles"] / 1e6)
    return rows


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


def synthetic_normal_map(size, seed=0):
    """A synthetic normal map (float32 RGBA, as Blender's Image.pixels), island map and density."""
    rng = np.random.default_rng(seed)
    s = int(size)
    yy, xx = np.mgrid[0:s, 0:s].astype(np.float32) / s
    island = np.full((s, s), -1, dtype=np.int32)
    face = (xx - 0.35) ** 2 + (yy - 0.5) ** 2 < 0.3**2
    island[face] = 0
    right = (xx >= 0.7) & (xx < 0.95)
    island[right & (yy >= 0.1) & (yy < 0.6)] = 1
    island[right & (yy >= 0.6) & (yy < 0.9)] = 2  # touches island 1
    scale = 2048.0 / s
    radius = np.sqrt((xx - 0.35) ** 2 + (yy - 0.5) ** 2) / 0.3
    density = np.where(island == 0, 0.12 + 0.08 * radius, np.where(island == 1, 0.25 + 0.05 * (yy - 0.1) / 0.5, 0.18))
    density = (density * scale).astype(np.float32)
    # Height field: pores (fine noise) and wrinkles; normal = normalize(-dh/dx, -dh/dy, 1).
    noise = rng.standard_normal((s, s)).astype(np.float32)
    fine = 0.5 * noise + 0.25 * (np.roll(noise, 1, 0) + np.roll(noise, 1, 1))
    height = 0.6 * fine + 3.0 * np.sin(xx * 40.0) * np.cos(yy * 25.0)
    gy, gx = np.gradient(height)
    n = np.stack((-gx, -gy, np.ones_like(gx)), axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rgba = np.ones((s, s, 4), dtype=np.float32)
    rgba[..., :3] = n * 0.5 + 0.5
    return rgba, island, density


def bench_soften(size=2048, repeat=2, kernel="profile") -> dict:
    """Time ``normalmap.soften`` on a synthetic size x size map: three islands (two touching), density
    0.12-0.3 mm/texel at 2048^2 (scaled with the size), a pore-and-wrinkle normal map."""
    pixels, island, density = synthetic_normal_map(size)
    times, report = [], None
    for _ in range(max(int(repeat), 1)):
        t0 = time.perf_counter()
        result = normalmap.soften(pixels, island, density, kernel=kernel)
        times.append(time.perf_counter() - t0)
        report = result["report"]
    return {"size": int(size), "seconds": min(times), "islands": report["islands"], "levels": report["levels"],
            "sigma_texels": report["sigma_texels"], "gutter": report["gutter"], "timing_s": report["timing_s"]}
