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


def _peak_rss_reset():
    """Reset the process's peak resident size (Linux: /proc/self/clear_refs); False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
        return True
    except OSError:
        return False


def _peak_hwm_mb():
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
                before = _peak_hwm_mb() if _peak_rss_reset() else None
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
                peak = _peak_hwm_mb()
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


def _pore_and_wrinkle_normals(s, seed, channels=4):
    """(s, s, channels) float32 encoded normals of pores (fine noise) and wrinkles, built in bands of rows
    so that an 8192^2 map needs no full-size float64 temporaries; alpha 1 for 4 channels."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((s, s), dtype=np.float32)
    fine = 0.5 * noise
    fine += 0.25 * np.roll(noise, 1, 0)
    fine += 0.25 * np.roll(noise, 1, 1)
    del noise
    out = np.ones((s, s, channels), dtype=np.float32)
    x = np.arange(s, dtype=np.float32) / s
    band = 512
    for y0 in range(0, s, band):
        y1 = min(y0 + band, s)
        lo, hi = max(y0 - 1, 0), min(y1 + 1, s)
        yy = (np.arange(lo, hi, dtype=np.float32) / s)[:, None]
        height = 0.6 * fine[lo:hi] + 3.0 * np.sin(x[None, :] * 40.0) * np.cos(yy * 25.0)
        gy = np.gradient(height, axis=0)[y0 - lo : y0 - lo + (y1 - y0)]
        gx = np.gradient(height[y0 - lo : y0 - lo + (y1 - y0)], axis=1)
        inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        out[y0:y1, :, 0] = -gx * inv * 0.5 + 0.5
        out[y0:y1, :, 1] = -gy * inv * 0.5 + 0.5
        out[y0:y1, :, 2] = inv * 0.5 + 0.5
    return out


def synthetic_normal_map(size, seed=0, layout="three", channels=4):
    """A synthetic normal map (float32, as Blender's Image.pixels: RGBA for ``channels=4``, RGB for 3),
    island map (int32 (H, W), -1 off the islands) and density (float32 (H, W), mm per texel).

    ``layout="three"``: three islands (a disc, two touching rectangles), 0.12-0.3 mm/texel at 2048^2.
    ``layout="head"``: :func:`head_like_layout` (a head-like UV layout: one large island with a 2.5x
    density range and per-triangle noise, and 40 small islands of different densities).  Densities
    scale as 2048 / size (the same surface at any resolution).
    """
    s = int(size)
    if layout == "head":
        island, density = head_like_layout(s, seed)
        return _pore_and_wrinkle_normals(s, seed, channels), island, density
    if layout != "three":
        raise ValueError(f"layout must be 'three' or 'head', got {layout!r}")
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
    del yy, xx, radius, face, right
    return _pore_and_wrinkle_normals(s, seed, channels), island, density


def head_like_layout(size, seed=0):
    """A head-like UV layout at ``size``^2: (island int32 (H, W), -1 in gutters; density float32 (H, W)
    mm per texel, 0 in gutters).

    Island 0, the head (an ellipse joined to a rectangle, about 40 % of the texels), has 0.09-0.22
    mm/texel at 2048^2 (a smooth 2.5x range, as a scanned head's unwrap stretches) times per-triangle
    noise (constant on 680 x 680 blocks, about 6 texels at 4096^2; log-normal, sd 0.07) and 43
    stretched triangles (40 at 1/4-4x, 3 at 1/17 or 17x).  That matches the scanned head of the
    tests (Lee Perry-Smith's unwrap at 1024^2: over blocks of 1/16 of the map, max/min density has
    median 1.6, 90th percentile 2.9, 99th 17).  40 further
    islands (rectangles and discs, 1-12 % of the size, some touching, ears, eyes, mouth bag, seams
    chopped into charts) each get their own density, 0.08-0.6 mm/texel at 2048^2, with a gradient.
    Densities scale as 2048 / size.
    """
    s = int(size)
    rng = np.random.default_rng(1000 + seed)
    scale = 2048.0 / s
    island = np.full((s, s), -1, dtype=np.int32)
    density = np.zeros((s, s), dtype=np.float32)
    x = (np.arange(s, dtype=np.float32) + 0.5) / s
    # The head: an ellipse joined to a rectangle below it, in the left 62 % of the map.
    band = 1024
    nb = 680  # per-triangle blocks, the same triangles at any size
    block = s / nb
    noise = np.exp(rng.normal(0.0, 0.07, (nb, nb))).astype(np.float32)
    # Stretched triangles inside the head: 40 at 1/4-4x (log-uniform), 3 at 1/17 or 17x.
    centre = ((np.arange(nb) + 0.5) / nb - 0.31) / 0.25, ((np.arange(nb) + 0.5) / nb - 0.56) / 0.35
    inside_blocks = np.argwhere(centre[0][None, :] ** 2 + centre[1][:, None] ** 2 < 1.0)
    stretched = inside_blocks[rng.choice(len(inside_blocks), 43, replace=False)]
    noise[stretched[:40, 0], stretched[:40, 1]] = np.exp(rng.uniform(-math.log(4.0), math.log(4.0), 40))
    noise[stretched[40:, 0], stretched[40:, 1]] = (1.0 / 17.0, 17.0, 1.0 / 17.0)
    for y0 in range(0, s, band):
        y1 = min(y0 + band, s)
        yy = ((np.arange(y0, y1, dtype=np.float32) + 0.5) / s)[:, None]
        inside = ((x[None, :] - 0.31) / 0.29) ** 2 + ((yy - 0.56) / 0.40) ** 2 < 1.0
        inside |= (np.abs(x[None, :] - 0.31) < 0.17) & (yy > 0.03) & (yy < 0.5)
        smooth = 0.09 + 0.13 * (0.5 + 0.5 * np.sin(6.0 * x[None, :] + 1.0) * np.cos(4.0 * yy))
        tri = noise[(np.arange(y0, y1) // block).astype(np.int64)[:, None],
                    (np.arange(s) // block).astype(np.int64)[None, :]]
        island[y0:y1][inside] = 0
        density[y0:y1][inside] = (smooth * tri * scale)[inside]
    # Small islands in the right 36 %: a grid of cells, each a rectangle or a disc, some touching.
    label = 1
    cols, rows = 5, 8
    for i in range(rows):
        for j in range(cols):
            cx0, cy0 = 0.63 + j * 0.074, 0.01 + i * 0.123
            w_rel = rng.uniform(0.02, 0.07)
            h_rel = rng.uniform(0.02, 0.115)
            if (i + j) % 7 == 3:  # some long thin seams
                w_rel, h_rel = 0.01, 0.115
            x0, y0 = int(cx0 * s), int(cy0 * s)
            x1, y1 = min(x0 + max(int(w_rel * s), 2), s), min(y0 + max(int(h_rel * s), 2), s)
            if j % 2 == 1 and i % 3 == 0:  # touching its left neighbour
                x0 = max(int((cx0 - 0.074 + 0.07) * s) - 1, 0)
            d0 = rng.uniform(0.08, 0.6)
            grad = rng.uniform(-0.4, 0.4)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            cell = np.ones((y1 - y0, x1 - x0), bool)
            if (i * cols + j) % 3 == 1:  # a disc
                ry, rx = (y1 - y0) / 2.0, (x1 - x0) / 2.0
                cell = ((yy - y0 - ry + 0.5) / ry) ** 2 + ((xx - x0 - rx + 0.5) / rx) ** 2 < 1.0
            free = island[y0:y1, x0:x1] < 0
            cell &= free
            ramp = 1.0 + grad * (xx - x0) / max(x1 - x0, 1)
            island[y0:y1, x0:x1][cell] = label
            density[y0:y1, x0:x1][cell] = (d0 * ramp * scale)[cell]
            label += 1
    return island, density


def bench_soften(size=2048, repeat=2, kernel="profile", *, scatter_scale=1.0, layout="three", memory=False,
                 out_dtype=None, threads=None) -> dict:
    """Time ``normalmap.soften_steps`` run to the end on a synthetic size x size map
    (:func:`synthetic_normal_map`: ``layout`` "three" islands, or a "head"-like layout of 41), a
    pore-and-wrinkle normal map, the profile ``DEON_SKIN`` widened by ``scatter_scale`` (the bake's
    Scatter Scale; 1: the shipped width); ``out_dtype`` and ``threads`` as ``soften``'s.

    Returns ``size``, ``scatter_scale``, ``layout``, ``seconds`` (wall, the best of ``repeat``),
    ``cpu_seconds`` (this process's CPU time in that run: BLAS and numpy threads included),
    ``load`` (the 1-minute load average before it: the machine may be shared), ``islands``, ``levels``,
    ``blur_macs``, ``sigma_texels``, ``gutter``, ``timing_s``, ``longest_step_s`` (the longest
    uninterrupted step between two of soften_steps' yields) and, with ``memory=True``, ``peak_mb``
    (tracemalloc's peak of numpy's allocations during the run plus the inputs: the bake's own share),
    ``inputs_mb`` (RGB float32 map, island ids int32, density float32), ``outputs_mb`` and
    ``working_mb`` (peak minus inputs minus outputs).  With ``memory`` the input map is RGB (H, W, 3)
    float32, otherwise RGBA as Blender's pixels.  Run one size per process (``python -m
    evaluation.bench_core soften ...``) so that one benchmark's memory does not hide another's.
    """
    import os

    from skin_shading.core import profile as profile_mod

    pixels, island, density = synthetic_normal_map(size, layout=layout, channels=3 if memory else 4)
    prof = profile_mod.DEON_SKIN
    if scatter_scale != 1.0:
        prof = profile_mod.scaled(prof, scatter_scale)
    kwargs = {"kernel": kernel, "threads": threads}
    if out_dtype is not None:
        kwargs["out_dtype"] = out_dtype
    best = None
    for _ in range(max(int(repeat), 1)):
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        if memory:
            import tracemalloc

            tracemalloc.start()
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
        t0, c0 = time.perf_counter(), time.process_time()
        steps = normalmap.soften_steps(pixels, island, density, prof, **kwargs)
        longest, last = 0.0, time.perf_counter()
        while True:
            try:
                next(steps)
            except StopIteration as stop:
                result = stop.value
                break
            now = time.perf_counter()
            longest, last = max(longest, now - last), now
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        longest = max(longest, time.perf_counter() - last)
        run = {"seconds": seconds, "cpu_seconds": cpu, "load": load, "longest_step_s": longest,
               "report": result["report"], "outputs": sum(result[c].nbytes for c in "RGB")}
        if memory:
            run["peak"] = tracemalloc.get_traced_memory()[1] - base
            tracemalloc.stop()
        del result
        if best is None or run["seconds"] < best["seconds"]:
            best = run
    report = best["report"]
    out = {"size": int(size), "scatter_scale": float(scatter_scale), "layout": layout,
           "seconds": best["seconds"], "cpu_seconds": best["cpu_seconds"], "load": best["load"],
           "islands": report["islands"], "levels": report["levels"], "blur_macs": report.get("blur_macs"),
           "sigma_texels": report["sigma_texels"], "gutter": report["gutter"], "timing_s": report["timing_s"],
           "longest_step_s": best["longest_step_s"]}
    if memory:
        inputs = pixels.nbytes + island.nbytes + density.nbytes
        out.update(peak_mb=(best["peak"] + inputs) / 2**20, inputs_mb=inputs / 2**20,
                   outputs_mb=best["outputs"] / 2**20, working_mb=(best["peak"] - best["outputs"]) / 2**20)
    return out


def main(argv=None):
    """``python -m evaluation.bench_core soften SIZE [SCATTER_SCALE] [LAYOUT] [--memory] [--uint16]
    [--threads N] [--repeat N]``: one softening benchmark in this process (layout "head" by default),
    printed as JSON."""
    import json
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    flags = {"--memory": False, "--uint16": False}
    for f in flags:
        if f in args:
            flags[f] = True
            args.remove(f)
    opts = {"--threads": None, "--repeat": "1"}
    for o in opts:
        if o in args:
            k = args.index(o)
            opts[o] = args[k + 1]
            del args[k : k + 2]
    if not args or args[0] != "soften":
        raise SystemExit(main.__doc__)
    size = int(args[1]) if len(args) > 1 else 2048
    scatter = float(args[2]) if len(args) > 2 else 1.0
    layout = args[3] if len(args) > 3 else "head"
    result = bench_soften(size, repeat=int(opts["--repeat"]), scatter_scale=scatter, layout=layout,
                          memory=flags["--memory"], out_dtype=np.uint16 if flags["--uint16"] else None,
                          threads=None if opts["--threads"] is None else int(opts["--threads"]))
    print(json.dumps(result, default=float))


if __name__ == "__main__":
    main()
