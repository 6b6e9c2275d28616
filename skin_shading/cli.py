"""Command line: ``python -m skin_shading <command> ...``.

Commands
    lut         generate the pre-integrated LUT and write EXR, 16-bit PNG and JSON sidecar
    bench lut   time LUT generation against a naive per-texel loop and check the targets
    demo        build the demo scene (skin_shading/blender/demo.py; needs bpy)

``lut`` and ``bench`` need only numpy (and OpenImageIO to write files); they
never import bpy.  Each command is a small ``cmd_*`` function taking the parsed
arguments and returning the exit status (0 ok, 1 failed check, 2 usage/refused).

Adding a command: write ``cmd_<name>(args) -> int`` and an ``_add_<name>``
that declares its arguments, and list both in ``_COMMANDS`` (see the hook
below).  Commands that need bpy import it inside their function, so that
``--help`` and the numpy-only commands work without it.
"""

from __future__ import annotations

import argparse
import json
import os
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

PROG = "python -m skin_shading"


class CommandError(Exception):
    """A refused or impossible request: printed as ``error: ...``, exit status 2."""


# --------------------------------------------------------------------------------------- lut


def lut_file_names(model: str, width: int, height: int) -> dict:
    stem = f"skin_lut_{model}_{width}x{height}"
    return {"exr": f"{stem}.exr", "png": f"{stem}.png", "json": f"{stem}.json"}


def _parse_size(text: str) -> tuple[int, int]:
    try:
        if "x" in text.lower():
            w, h = text.lower().split("x", 1)
            return int(w), int(h)
        n = int(text)
        return n, n
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be N or WxH in texels, got {text!r}") from None


def _add_lut(sub):
    p = sub.add_parser(
        "lut",
        help="generate the pre-integrated LUT (EXR, 16-bit PNG, JSON sidecar)",
        description="Generate the pre-integrated diffuse LUT and write "
        "skin_lut_<model>_<W>x<H>.exr (float32), .png (16-bit) and .json (sidecar).",
    )
    p.add_argument("--out", type=Path, default=Path("luts"), help="output folder (default: luts; must exist)")
    p.add_argument("--size", type=_parse_size, default=(256, 256), help="N or WxH texels (default 256)")
    p.add_argument(
        "--model", choices=("ring", "sphere"), default="ring", help="geometric model (default ring)"
    )
    p.add_argument(
        "--min-radius-mm",
        type=float,
        default=1.0,
        help="radius of curvature of the top row, mm (default 1.0)",
    )
    p.add_argument("--panels", type=int, default=32, help=argparse.SUPPRESS)
    p.add_argument("--overwrite", action="store_true", help="replace existing files")
    p.set_defaults(func=cmd_lut)


def build_sidecar(lut, names: dict, panels: int) -> dict:
    """The JSON sidecar: ``Lut.sidecar_json()`` plus the file names and the generator's parameters."""
    sidecar = json.loads(lut.sidecar_json())
    axes = lut.axes
    sidecar["files"] = {"exr": names["exr"], "png": names["png"]}
    sidecar["generator"] = {
        "function": "skin_shading.core.lut.generate",
        "width": axes.width,
        "height": axes.height,
        "model": lut.model,
        "min_radius_mm": axes.min_radius_mm,
        "panels": panels,
        "command": f"{PROG} lut --size {axes.width}x{axes.height} --model {lut.model} "
        f"--min-radius-mm {axes.min_radius_mm:g}",
    }
    sidecar["row_order"] = "row 0 of the data is the bottom row (v = 0, flat); files store the top row first"
    return sidecar


def cmd_lut(args) -> int:
    from .core import imagefile
    from .core.lut import generate

    width, height = args.size
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CommandError(f"output folder {out} is not a folder")
    if not out.is_dir():
        raise CommandError(f"output folder {out} does not exist (create it first)")
    names = lut_file_names(args.model, width, height)
    targets = {kind: out / name for kind, name in names.items()}
    existing = [str(p) for p in targets.values() if p.exists()]
    if existing and not args.overwrite:
        raise CommandError(f"refusing to overwrite {', '.join(existing)}; pass --overwrite to replace")

    try:
        start = time.perf_counter()
        lut = generate(width, height, model=args.model, min_radius_mm=args.min_radius_mm, panels=args.panels)
        elapsed = time.perf_counter() - start
    except ValueError as ex:
        raise CommandError(str(ex)) from ex
    sidecar = build_sidecar(lut, names, args.panels)
    meta = {
        "skin_shading:lut_model": lut.model,
        "skin_shading:lut_axes": json.dumps(lut.axes.to_dict(), sort_keys=True),
        "skin_shading:profile": lut.profile.name,
        "skin_shading:sidecar": names["json"],
    }
    written = []
    try:
        for kind in ("exr", "png"):
            written.append(
                imagefile.write_image(targets[kind], lut.data, overwrite=args.overwrite, metadata=meta)
            )
        written.append(
            imagefile.write_text(
                targets["json"],
                json.dumps(sidecar, indent=2, sort_keys=True) + "\n",
                overwrite=args.overwrite,
            )
        )
    except (OSError, ValueError) as ex:  # unwritable folder, full disk, a file that appeared meanwhile
        # Leave no partial set: remove what this run created (files it replaced cannot come back).
        for path in written:
            if str(path) not in existing:
                path.unlink(missing_ok=True)
        raise CommandError(f"cannot write the LUT files: {ex}") from ex
    print(
        f"generated {lut.model} LUT {width}x{height} (min radius {lut.axes.min_radius_mm:g} mm, "
        f"profile {lut.profile.name}) in {elapsed * 1e3:.0f} ms"
    )
    for path in written:
        print(f"wrote {path} ({path.stat().st_size:,} bytes)")
    return 0


# ------------------------------------------------------------------------------------- bench


def _add_bench(sub):
    p = sub.add_parser("bench", help="benchmarks (bench lut)")
    bsub = p.add_subparsers(dest="bench_what", metavar="WHAT")
    bsub.required = True
    b = bsub.add_parser(
        "lut",
        help="LUT generation: fast routes vs a naive per-texel loop",
        description="Time LUT generation (fast ring, sphere, direct quadrature, naive per-texel "
        "loop) and report the error against a converged reference.",
    )
    b.add_argument("--sizes", default="64,128,256,512", help="LUT edge sizes for the fast ring route")
    b.add_argument(
        "--slow-max-size",
        type=int,
        default=256,
        help="largest size for the sphere and direct routes (default 256)",
    )
    b.add_argument("--repeats", type=int, default=5, help="runs per fast measurement (median; default 5)")
    b.add_argument("--naive-samples", default="201,2000,20000", help="samples over +-pi for the naive loop")
    b.add_argument("--naive-size", type=int, default=256, help="LUT size the naive loop is timed for")
    b.set_defaults(func=cmd_bench_lut)
    b = bsub.add_parser("bake", help="bakes: curvature of 1M triangles, softened normals, the scanned head",
                        description="Time the bake stages against the targets (curvature of a 1M-triangle "
                        "mesh <= 2 s, three softened maps from a 2048^2 normal map <= 3 s, the whole bake of "
                        "the scanned head at 1024^2 <= 10 s; the head needs bpy and ../shared/assets).")
    b.add_argument("--triangles", type=int, default=1_000_000, help="triangles for the curvature benchmark")
    b.add_argument("--normal-size", type=int, default=2048, help="normal map size for the softening benchmark")
    b.add_argument("--repeats", type=int, default=3, help="runs per measurement (median; default 3)")
    b.set_defaults(func=cmd_bench_bake)
    b = bsub.add_parser("render", help="EEVEE frame time of the skin material vs Principled BSDFs (needs bpy)",
                        description="Median EEVEE frame times of the skin material (full plan and level of detail) "
                        "and of Principled BSDFs with and without subsurface, as ratios of frame time and of shading "
                        "time (frame time minus an Emission material's).")
    b.add_argument("--size", type=int, default=1024, help="frame size in pixels (default 1024)")
    b.add_argument("--samples", type=int, default=4, help="EEVEE samples (default 4)")
    b.add_argument("--repeats", type=int, default=5, help="timed renders per material (default 5)")
    b.set_defaults(func=cmd_bench_render)
    b = bsub.add_parser("report", help="error vs time of every look: docs/report.md and PNG figures (needs bpy)",
                        add_help=False, description="Run skin_shading.blender.report.main with the remaining words.")
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=cmd_bench_report)


def _timed(fn, repeats: int, budget_s: float = 2.0):
    """(result, median ms, runs): up to ``repeats`` runs, fewer if one run exceeds ``budget_s``."""
    times, result = [], None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
        if times[0] > budget_s:
            break
    return result, statistics.median(times) * 1e3, len(times)


def naive_ring_texel(theta, radius, x, variances, weights):
    """One texel the way GPU Pro 2's listing does it, over +-pi: a uniform grid of samples in x,
    divided by the discrete sum of the weights (1-D Gaussians, numpy over the samples)."""
    chord = np.abs(2.0 * radius * np.sin(0.5 * x))
    scatter = (
        np.exp(-(chord * chord)[:, None] / (2.0 * variances)) / np.sqrt(2.0 * np.pi * variances)
    ) @ weights
    diffuse = np.maximum(np.cos(theta + x), 0.0)
    return (diffuse @ scatter) / scatter.sum(axis=0)


def naive_rows(axes, rows, samples, profile):
    """The naive loop over the texels of ``rows`` (finite radii only): array (len(rows), W, 3)."""
    x = np.linspace(-np.pi, np.pi, samples)
    variances, weights = profile.variance_array, profile.weight_array
    ndotl, radius = axes.ndotl_at(), axes.radius_at()
    out = np.empty((len(rows), axes.width, 3))
    for k, i in enumerate(rows):
        for j in range(axes.width):
            theta = np.arccos(ndotl[j])
            out[k, j] = naive_ring_texel(theta, radius[i], x, variances, weights)
    return out


def _naive_subset_rows(height: int) -> list[int]:
    """Rows the naive loop is timed on: the largest finite radii (where uniform grids fail), the
    smallest radius, and a spread in between."""
    picks = {1, 2, 3, 5, 8, height // 8, height // 4, height // 2, 3 * height // 4, height - 1}
    return sorted(i for i in picks if 1 <= i < height)


#: Largest sample count of the naive loop in ``bench lut`` (20000 takes minutes at 256^2 already).
MAX_NAIVE_SAMPLES = 200_000
#: Largest mesh of ``bench bake`` (memory grows ~1 KB per triangle).
MAX_BENCH_TRIANGLES = 10_000_000
#: Largest normal map of ``bench bake``: the bakes' own limit, ``skin_shading.blender.bake.MAX_BAKE_SIZE``
#: (not imported: this module must work without bpy).
MAX_BENCH_NORMAL_SIZE = 8192


def _blender_module(module: str, command: str):
    """``skin_shading.blender.<module>``, or a CommandError saying that ``command`` needs bpy."""
    import importlib

    try:
        return importlib.import_module(f"{__package__}.blender.{module}")
    except ModuleNotFoundError as ex:
        if ex.name == "bpy":
            raise CommandError(f"'{command}' needs Blender's bpy module: run it with the bpy venv (./run setup) "
                               "or inside Blender") from ex
        if ex.name in (f"{__package__}.blender.{module}", f"{__package__}.blender"):
            raise CommandError(f"the {command} command is not available in this version") from ex
        raise


def cmd_bench_report(args) -> int:
    return _blender_module("report", "bench report").main(list(args.rest))


def cmd_bench_render(args) -> int:
    if not (16 <= args.size <= 4096) or not (1 <= args.samples <= 1024) or not (1 <= args.repeats <= 100):
        raise CommandError("--size must be 16-4096, --samples 1-1024, --repeats 1-100")
    return _blender_module("bench_render", "bench render").main(
        ["--size", str(args.size), "--samples", str(args.samples), "--repeats", str(args.repeats)])


def cmd_bench_bake(args) -> int:
    from .core import curvature, normalmap

    if not 8 <= args.triangles <= MAX_BENCH_TRIANGLES:
        raise CommandError(f"--triangles must be between 8 and {MAX_BENCH_TRIANGLES:,}")
    if not 16 <= args.normal_size <= MAX_BENCH_NORMAL_SIZE:
        raise CommandError(f"--normal-size must be between 16 and {MAX_BENCH_NORMAL_SIZE}")
    rows = []
    ok = True
    times = []
    for _ in range(max(1, args.repeats)):
        result = curvature.bench(args.triangles)
        times.append(result["seconds"])
    seconds = statistics.median(times)
    ok &= seconds <= 2.0
    rows.append((f"curvature, {result['triangles']:,} triangles", seconds, 2.0,
                 f"max rel. error {result['max_rel_error']:.1e} (UV sphere)"))
    times = []
    for _ in range(max(1, args.repeats)):
        result = normalmap.bench(args.normal_size)
        times.append(result["seconds"])
    seconds = statistics.median(times)
    ok &= seconds <= 3.0
    rows.append((f"3 softened normal maps, {args.normal_size}^2", seconds, 3.0,
                 f"{result.get('islands', '?')} islands"))
    try:
        from .blender import bench_bake
    except ImportError as ex:
        rows.append(("scanned head, whole bake", None, 10.0, f"skipped: {ex}"))
    else:
        head = bench_bake.head_bake(max(1, args.repeats))
        if head is None:
            rows.append(("scanned head, whole bake", None, 10.0, "skipped: ../shared/assets not found"))
        else:
            ok &= head["seconds"] <= 10.0
            rows.append(("scanned head, whole bake at 1024^2", head["seconds"], 10.0, head["detail"]))
    print(f"{'stage':44s} {'seconds':>8s} {'target':>7s}  note")
    for name, sec, target, note in rows:
        shown = f"{sec:8.2f}" if sec is not None else f"{'-':>8s}"
        verdict = "" if sec is None else (" PASS" if sec <= target else " FAIL")
        print(f"{name:44s} {shown} {target:7.1f}{verdict}  {note}")
    print(f"medians of {max(1, args.repeats)} runs, this machine ({os.cpu_count()} cores)")
    return 0 if ok else 1


def cmd_bench_lut(args) -> int:
    from .core.lut import LutAxes, generate, pre_integrated
    from .core.profile import DEON_SKIN

    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
        naive_samples = [int(s) for s in args.naive_samples.split(",") if s.strip()]
    except ValueError:
        raise CommandError("--sizes and --naive-samples take comma-separated integers") from None
    from .core.lut import MAX_LUT_SIZE

    if not sizes or min(sizes) < 2 or max(sizes) > MAX_LUT_SIZE:
        raise CommandError(f"--sizes must list LUT sizes between 2 and {MAX_LUT_SIZE}")
    if not 2 <= args.naive_size <= MAX_LUT_SIZE:
        raise CommandError(f"--naive-size must be between 2 and {MAX_LUT_SIZE}")
    if not naive_samples or min(naive_samples) < 2 or max(naive_samples) > MAX_NAIVE_SAMPLES:
        raise CommandError(f"--naive-samples must list sample counts between 2 and {MAX_NAIVE_SAMPLES}")
    rows_out = []  # (method, size, samples, runs, ms, err, note)
    refs = {}

    def grid(n):
        axes = LutAxes(n, n)
        nl, rr = np.meshgrid(axes.ndotl_at(), axes.radius_at())
        return axes, nl, rr

    def ring_reference(n):
        if n not in refs:
            _, nl, rr = grid(n)
            start = time.perf_counter()
            refs[n] = (pre_integrated(nl, rr, model="ring"), (time.perf_counter() - start) * 1e3)
        return refs[n]

    print(
        f"bench lut: profile {DEON_SKIN.name}, min radius 1 mm; reference = pre_integrated "
        "(split Gauss-Legendre, order 32; ring agrees with scipy quad to ~1e-15, sphere order 64 used)",
        flush=True,
    )
    fast = {}
    for n in sizes:
        lut, ms, runs = _timed(lambda n=n: generate(n, n, model="ring"), args.repeats)
        ref, _ = ring_reference(n)
        err = float(np.abs(lut.data.astype(np.float64) - ref).max())
        fast[n] = (ms, err)
        rows_out.append(("fast ring generate", n, "32 panels/Gaussian", runs, ms, err, ""))
    for n in [s for s in sizes if s <= args.slow_max_size]:
        ring_reference(n)
        _, ms, runs = _timed(lambda n=n: pre_integrated(*grid(n)[1:], model="ring"), args.repeats)
        rows_out.append(
            ("direct pre_integrated ring", n, "3x32 GL nodes/Gaussian", runs, ms, None, "is the reference")
        )
    for n in [s for s in sizes if s <= args.slow_max_size]:
        lut, ms, runs = _timed(lambda n=n: generate(n, n, model="sphere"), args.repeats)
        _, nl, rr = grid(n)
        sref = pre_integrated(nl, rr, model="sphere", order=64)
        err = float(np.abs(lut.data.astype(np.float64) - sref).max())
        rows_out.append(("sphere generate", n, "3x32 GL nodes/Gaussian", runs, ms, err, "ref: order 64"))

    n = args.naive_size
    axes = LutAxes(n, n)
    subset = _naive_subset_rows(n)
    ref, _ = ring_reference(n) if n in sizes else (pre_integrated(*grid(n)[1:], model="ring"), 0)
    texels_total = (n - 1) * n  # row 0 (flat) is saturate(N.L), not integrated
    naive = {}
    for s in naive_samples:
        start = time.perf_counter()
        values = naive_rows(axes, subset, s, DEON_SKIN)
        elapsed = time.perf_counter() - start
        ms = elapsed * 1e3 * texels_total / (len(subset) * n)
        err = float(np.abs(values - ref[subset]).max()) if np.all(np.isfinite(values)) else float("nan")
        naive[s] = (ms, err)
        rows_out.append(
            (
                "naive per-texel loop",
                n,
                f"{s} samples +-pi",
                1,
                ms,
                err,
                f"timed on {len(subset)} of {n} rows, x{texels_total / (len(subset) * n):.1f}",
            )
        )

    header = ("method", "size", "samples/panels", "runs", "ms", "max err", "note")
    table = [header] + [
        (
            m,
            f"{sz}x{sz}",
            smp,
            str(runs),
            f"{ms:.1f}" if ms < 1e3 else f"{ms:.0f}",
            "-" if err is None else ("NaN" if math.isnan(err) else f"{err:.1e}"),
            note,
        )
        for m, sz, smp, runs, ms, err, note in rows_out
    ]
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]
    aligns = ["<", ">", "<", ">", ">", ">", "<"]
    for k, r in enumerate(table):
        print("  ".join(f"{cell:{a}{w}}" for cell, a, w in zip(r, aligns, widths)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print(
        "ms: median of the runs; naive: one pass over a subset of rows, extrapolated to the full LUT "
        "(row 0, flat, excluded: it is saturate(N.L));\nmax err: max |D - reference| over the texels computed, "
        "all channels"
    )

    status = 0
    if n in fast:
        f_ms, f_err = fast[n]
        print()
        print(
            f"speed-up of fast ring generate ({n}x{n}: {f_ms:.1f} ms, err {f_err:.1e}) over the naive loop:"
        )
        best = None
        for s, (ms, err) in naive.items():
            ok = not math.isnan(err) and f_err <= err
            print(
                f"  naive {s:>6} samples: {ms:10.0f} ms, err {err:.1e}: {ms / f_ms:9.0f}x"
                + ("" if ok else "  (naive more accurate: not an equal-accuracy comparison)")
            )
            if ok and (best is None or err < naive[best][1]):
                best = s
        print()
        acc_ok = f_err <= 1e-4 and n == 256
        time_ok = f_ms <= 100.0
        print(
            f"{n}x{n} ring within 1e-4 in {f_ms:.1f} ms (target <= 100 ms): max err {f_err:.1e} "
            f"[{'PASS' if acc_ok and time_ok else 'FAIL'}]"
        )
        if best is not None:
            speedup = naive[best][0] / f_ms
            print(
                f"speed-up vs naive at equal accuracy: {speedup:.0f}x (target >= 100x) "
                f"[{'PASS' if speedup >= 100 else 'FAIL'}]: against the most accurate naive run "
                f"({best} samples, err {naive[best][1]:.1e}), still less accurate than the fast route, "
                "so the equal-accuracy speed-up is at least this"
            )
            status = 0 if (acc_ok and time_ok and speedup >= 100) else 1
        else:
            print("speed-up vs naive at equal accuracy: no naive run was as inaccurate as the fast route")
            status = 0 if (acc_ok and time_ok) else 1
    return status


# -------------------------------------------------------------------------------------- demo
# ---- commands implemented with the Blender side ---------------------------------------------
# ``demo`` (skin_shading/blender/demo.py) and ``bake`` (skin_shading/blender/bake_cli.py) import bpy,
# so they are imported only when they run.  Their ``main(argv)`` parses its own arguments: it gets
# the words after the command's name, so ``demo --help`` shows the demo's own options.


def _passthrough(name, module, help_text):
    """A command whose own module parses the words after its name: ``skin_shading.blender.<module>.main``."""

    def add(sub):
        p = sub.add_parser(name, help=help_text, add_help=False,
                           description=f"Run skin_shading.blender.{module}.main(argv) with the words after '{name}'.")
        p.add_argument("rest", nargs=argparse.REMAINDER, help=f"arguments for {name}")
        p.set_defaults(func=run)

    def run(args) -> int:
        return _blender_module(module, name).main(list(args.rest))

    return add, run


_add_demo, cmd_demo = _passthrough("demo", "demo", "render the three looks of the paper in Blender (needs bpy)")
_add_bake, cmd_bake = _passthrough("bake", "bake_cli", "bake curvature and softened normal maps (needs bpy)")


#: name -> function adding the command's parser.  Add new commands here.
_COMMANDS = {
    "lut": _add_lut,
    "bench": _add_bench,
    "demo": _add_demo,
    "bake": _add_bake,
}

#: Commands that take the rest of the command line unparsed (``main(argv)`` of their own module).
_PASSTHROUGH = {
    "demo": cmd_demo,
    "bake": cmd_bake,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Pre-integrated skin shading: tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in _COMMANDS.values():
        add(sub)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv[:2] == ["bench", "report"]:  # parses its own options (argparse cannot pass them through)
        args = argparse.Namespace(command="bench", rest=argv[2:], func=cmd_bench_report)
    elif argv and argv[0] in _PASSTHROUGH:
        # The command parses its own arguments (argparse cannot hand options on through a subparser).
        args = argparse.Namespace(command=argv[0], rest=argv[1:], func=_PASSTHROUGH[argv[0]])
    else:
        args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CommandError as ex:
        print(f"{PROG} {args.command}: error: {ex}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130
