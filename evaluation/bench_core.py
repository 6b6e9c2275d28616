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


def _peak_rss_reset():
    """Reset the process's peak resident size (Linux: /proc/self/clear_refs); False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
        return True
    except OSError:
        return False


def _peak_rss_mb():
    """The process's peak resident size since the last reset, MB (Linux), else None."""
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def bench_thickness_bpy(levels=(0, 1, 2, 3), folder=None, modes=("exact", "adaptive")) -> list:
    """The bake's thickness stage (``skin_shading.blender.bake.vertex_thickness``: BVH tree and rays, not
    the texture) on the scanned head subdivided ``levels`` times (Catmull-Clark, a SUBSURF modifier: 0 ->
    17,684 triangles, 1 -> 106k, 2 -> 424k, 3 -> 1.7M), each of ``modes``: "exact" (every vertex cast)
    and "adaptive" (the bake's default).  Needs bpy and the head (``folder``, default
    ``evaluation.demo.assets_dir()``); raises SkinShadingError without it.

    One dict per (level, mode): ``triangles``, ``vertices``, ``seconds`` (wall), ``cpu_seconds``,
    ``peak_mb`` (peak resident size during the stage above what the process held before it, Linux;
    None elsewhere), ``rays`` (vertices cast), ``longest_step_s`` (the longest stretch between two
    progress steps of ``vertex_thickness_steps``); adaptive rows also the error against the exact
    values, mm: ``max_error_mm``, ``p99_error_mm``, and where the exact value is below 10 mm (what
    transmission reads) ``thin_max_error_mm``, ``thin_p99_error_mm``, plus ``hit_mismatch``."""
    import bpy

    from skin_shading.blender import bake

    from . import demo

    folder = demo.assets_dir() if folder is None else folder
    rows = []
    for level in levels:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        head = demo.add_head(folder)
        if level:
            modifier = head.modifiers.new("Subdivision", "SUBSURF")
            modifier.levels = modifier.render_levels = int(level)
        arrays = bake.mesh_arrays(head, bpy.context.evaluated_depsgraph_get(), demo.HEAD_MM_PER_UNIT)
        try:
            exact = None
            for mode in modes:
                before = _peak_rss_mb() if _peak_rss_reset() else None
                steps = bake.vertex_thickness_steps(head, arrays, adaptive=mode == "adaptive")
                wall, cpu = time.perf_counter(), time.process_time()
                longest, last = 0.0, wall
                while True:
                    try:
                        next(steps)
                    except StopIteration as stop:
                        result = stop.value
                        break
                    now = time.perf_counter()
                    longest, last = max(longest, now - last), now
                now = time.perf_counter()
                row = {"level": int(level), "mode": mode, "triangles": len(arrays.triangles),
                       "vertices": len(arrays.vertices_mm), "seconds": now - wall,
                       "cpu_seconds": time.process_time() - cpu, "rays": result.rays,
                       "longest_step_s": max(longest, now - last)}
                peak = _peak_rss_mb()
                row["peak_mb"] = None if before is None or peak is None else peak - before
                if mode == "exact":
                    exact = result
                elif exact is not None:
                    err = np.abs(result.mm - exact.mm)
                    thin = exact.mm < 10.0
                    row.update(max_error_mm=float(err.max()), p99_error_mm=float(np.percentile(err, 99)),
                               thin_max_error_mm=float(err[thin].max()) if thin.any() else 0.0,
                               thin_p99_error_mm=float(np.percentile(err[thin], 99)) if thin.any() else 0.0,
                               hit_mismatch=int((result.hit != exact.hit).sum()))
                rows.append(row)
        finally:
            arrays.release()
    return rows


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
