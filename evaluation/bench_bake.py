"""``python -m skin_shading bench bake``: the bake's stages against their targets.

Curvature of a 1M-triangle mesh (``evaluation.bench_core``) <= 2 s, three softened maps from a 2048^2
normal map (``bench_core.bench_soften``) <= 3 s, and the whole bake of the scanned head at
1024^2 <= 10 s, its thickness bake <= 5 s (:func:`head_bake`; needs bpy and ../shared/assets, else
skipped).  The arguments are parsed by ``skin_shading.cli`` (``_add_bench``), which forwards the parsed
namespace to :func:`run`.
"""

from __future__ import annotations

import os
import statistics
import time

from skin_shading.cli import CommandError

#: Largest mesh of ``bench bake`` (memory grows ~1 KB per triangle).
MAX_BENCH_TRIANGLES = 10_000_000
#: Largest normal map of ``bench bake``: the bakes' own limit, ``skin_shading.blender.bake.MAX_BAKE_SIZE``
#: (not imported: the numpy stages run without bpy).
MAX_BENCH_NORMAL_SIZE = 8192


def head_bake(repeats: int = 3, maps=("curvature", "normals", "lut")):
    """Median seconds of the bake of ``maps`` at 1024^2 on the scanned head (by default curvature, three
    softened normal maps and the LUT; ``("thickness",)`` times the thickness bake)."""
    import bpy

    from skin_shading.blender import bake

    from . import demo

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


def _check_args(args):
    if not 8 <= args.triangles <= MAX_BENCH_TRIANGLES:
        raise CommandError(f"--triangles must be between 8 and {MAX_BENCH_TRIANGLES:,}")
    if not 16 <= args.normal_size <= MAX_BENCH_NORMAL_SIZE:
        raise CommandError(f"--normal-size must be between 16 and {MAX_BENCH_NORMAL_SIZE}")


def _curvature_rows(triangles: int, repeats: int):
    """(rows, ok): the mean curvature (median of ``repeats`` runs) and the bake's curvature (one run)."""
    from skin_shading.core import curvature

    from .bench_core import bench_curvature

    rows = []
    times = []
    for _ in range(repeats):
        result = bench_curvature(triangles)
        times.append(result["seconds"])
    seconds = statistics.median(times)
    ok = seconds <= 2.0
    rows.append((f"mean curvature, {result['triangles']:,} triangles", seconds, 2.0,
                 f"max rel. error {result['max_rel_error']:.1e} (UV sphere, no smoothing)"))
    # What the bake computes by default: the largest principal curvature, smoothed 2.5 mm on the
    # surface (a head-sized sphere of radius 100 mm, so the smoothing spans many edges).  One run.
    result = bench_curvature(triangles, radius=100.0, measure=curvature.BAKE_MEASURE,
                             smoothing_mm=curvature.BAKE_SMOOTHING_MM, runs=1)
    ok &= result["seconds"] <= 2.0
    rows.append((f"bake's curvature, {result['triangles']:,} triangles", result["seconds"], 2.0,
                 f"{curvature.BAKE_MEASURE} measure, {curvature.BAKE_SMOOTHING_MM:g} mm smoothing; max rel. error "
                 f"{result['max_rel_error']:.1e}; one run"))
    return rows, ok


def _softening_rows(size: int, repeats: int):
    """(rows, ok): three softened normal maps per kernel; only the bake's (profile) kernel has a target."""
    from skin_shading.core import normalmap

    from . import bench_core

    rows, ok = [], True
    for kernel in normalmap.KERNELS:  # the bake's profile kernel, then one Gaussian per channel (bakes before)
        times = []
        for _ in range(repeats):
            result = bench_core.bench_soften(size, kernel=kernel)
            times.append(result["seconds"])
        seconds = statistics.median(times)
        shipped = kernel == "profile"
        ok &= seconds <= 3.0 or not shipped
        rows.append((f"3 softened normal maps, {size}^2, {kernel} kernel", seconds,
                     3.0 if shipped else None, f"{result.get('islands', '?')} islands, {result['levels']} levels"
                     + ("" if shipped else "; the bake's kernel before 2026-12, for comparison")))
    return rows, ok


def _head_rows(repeats: int):
    """(rows, ok): the whole bake and the thickness bake of the scanned head, or a skipped row."""
    try:
        import bpy  # noqa: F401  (the head is baked in Blender)
    except ImportError as ex:
        return [("scanned head, whole bake", None, 10.0, f"skipped: {ex}")], True
    head = head_bake(repeats)
    if head is None:
        return [("scanned head, whole bake", None, 10.0, "skipped: ../shared/assets not found")], True
    rows = [("scanned head, whole bake at 1024^2", head["seconds"], 10.0, head["detail"])]
    ok = head["seconds"] <= 10.0
    head = head_bake(repeats, maps=("thickness",))
    ok &= head["seconds"] <= 5.0
    rows.append(("scanned head, thickness bake at 1024^2", head["seconds"], 5.0, head["detail"]))
    return rows, ok


def _print_rows(rows, repeats: int):
    print(f"{'stage':44s} {'seconds':>8s} {'target':>7s}  note")
    for name, sec, target, note in rows:
        shown = f"{sec:8.2f}" if sec is not None else f"{'-':>8s}"
        verdict = "" if sec is None or target is None else (" PASS" if sec <= target else " FAIL")
        goal = f"{target:7.1f}" if target is not None else f"{'-':>7s}"
        print(f"{name:44s} {shown} {goal}{verdict}  {note}")
    print(f"medians of {repeats} runs, this machine ({os.cpu_count()} cores)")


def run(args) -> int:
    """``bench bake`` with the namespace ``skin_shading.cli`` parsed: 0 when every target passes, else 1."""
    if getattr(args, "scale", None) is not None:
        from . import bench_scale

        argv = list(args.scale or bench_scale.DEFAULT_CASES)
        try:
            [bench_scale.parse_case(c) for c in argv]
        except ValueError as ex:
            raise CommandError(str(ex)) from None
        for flag in ("json", "plot", "repeats"):
            if getattr(args, flag, None) is not None:
                argv += [f"--{flag}", str(getattr(args, flag))]
        return bench_scale.main(argv)
    _check_args(args)
    repeats = max(1, 3 if args.repeats is None else args.repeats)
    rows, ok = [], True
    for part_rows, part_ok in (_curvature_rows(args.triangles, repeats), _softening_rows(args.normal_size, repeats),
                               _head_rows(repeats)):
        rows += part_rows
        ok &= part_ok
    _print_rows(rows, repeats)
    return 0 if ok else 1
