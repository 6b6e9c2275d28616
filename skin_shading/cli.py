"""Command line: ``python -m skin_shading <command> ...``.

Commands
    lut         generate the pre-integrated LUT and write EXR, 16-bit PNG and JSON sidecar
    bake        bake curvature, softened normal maps, thickness and the LUT for an object
                (skin_shading/blender/bake_cli.py; needs bpy)
    bench lut   time LUT generation against the fair baseline (GPU Pro 2 quadrature, per row) and check the targets
    bench bake|render|report|material
                the bake's stages (numpy; the scanned head's bake with bpy), EEVEE frame times, the
                error-vs-time report, the material (these three need bpy)
    demo        the demo: bake, the three looks, close-ups, a contact sheet (evaluation/demo.py; needs bpy)

``bench`` and ``demo`` are evaluation code: they live in the repository's top-level ``evaluation``
package (beside ``skin_shading/``; not shipped in the extension's zip) and run from a clone.  This
module parses their arguments and forwards to ``evaluation.<module>``, imported inside the command;
without that package (an installed extension) they print an ``error:`` line and exit with status 2.

``lut`` and ``bench lut`` need only numpy (and OpenImageIO to write files); they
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
import sys
import time
from pathlib import Path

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
    p = sub.add_parser("bench", help="benchmarks: lut, bake, render, report, material (evaluation/; from a clone)")
    bsub = p.add_subparsers(dest="bench_what", metavar="WHAT")
    bsub.required = True
    b = bsub.add_parser(
        "lut",
        help="LUT generation: generate vs the fair baseline (GPU Pro 2 quadrature, per row)",
        description="Time generate (ring and sphere) and the fair baseline (GPU Pro 2's uniform "
        "quadrature over +-pi in numpy, the profile weights once per row, a row's texels and samples "
        "at once, every row computed, at the sample count that reaches the accuracy asked for) and "
        "report each one's max error against the converged reference pre_integrated on the same grid.",
    )
    b.add_argument("--sizes", default="256,1024", help="LUT edge sizes for generate, ring model (default 256,1024)")
    b.add_argument(
        "--slow-max-size",
        type=int,
        default=256,
        help="largest size for the sphere model and for a reference on every row; larger sizes "
        "are checked on a subset of rows (default 256)",
    )
    b.add_argument("--repeats", type=int, default=7, help="runs per generate measurement (default 7)")
    b.add_argument(
        "--slow-repeats", type=int, default=3, help="runs per baseline measurement (default 3)"
    )
    b.add_argument(
        "--baseline-samples",
        "--naive-samples",
        dest="baseline_samples",
        default="auto",
        help="sample counts of the baseline, uniform midpoints over +-pi, and/or 'auto': the smallest "
        "count reaching --baseline-tol on every row (default auto)",
    )
    b.add_argument(
        "--baseline-tol",
        type=float,
        default=1e-5,
        help="max error the 'auto' baseline must reach and a fair baseline must not exceed (unless "
        "generate's own error is larger); default 1e-5, the targets' tolerance (generate's own error, "
        "3e-8, takes ~41,000 samples, ~35 s a 256x256 run of the ring)",
    )
    b.add_argument(
        "--baseline-sizes",
        "--naive-size",
        dest="baseline_sizes",
        default="256",
        help="LUT edge sizes the baseline is run at, in full (default 256; 1024 takes about a minute "
        "per run at 1000 + 4000 samples)",
    )
    b.set_defaults(func=cmd_bench_lut)
    b = bsub.add_parser("bake", help="bakes: curvature of 1M triangles, softened normals, the scanned head",
                        description="Time the bake stages against the targets (curvature of a 1M-triangle "
                        "mesh <= 2 s, three softened maps from a 2048^2 normal map <= 3 s, the whole bake of "
                        "the scanned head at 1024^2 <= 10 s, its thickness bake <= 5 s; the head needs bpy and "
                        "../shared/assets).")
    b.add_argument("--triangles", type=int, default=1_000_000, help="triangles for the curvature benchmark")
    b.add_argument("--normal-size", type=int, default=2048, help="normal map size for the softening benchmark")
    b.add_argument("--repeats", type=int, default=None,
                   help="runs per measurement (median; default 3, with --scale 1: each run a fresh process, the "
                   "cases' runs interleaved, the median run's stages and the totals' range printed)")
    b.add_argument("--scale", nargs="*", metavar="CASE",
                   help="instead: the whole bake of the scanned head at scale, each case in a fresh process "
                   "(LEVELS@SIZE, LEVELS@SIZEx4 for four UDIM tiles, LEVELS@SIZE:normals; default "
                   "0@1024 1@1024 2@2048 3@4096 3@4096x4 3@8192:normals): stage times, peak memory, growth")
    b.add_argument("--json", type=Path, help="with --scale: write the rows to this file")
    b.add_argument("--plot", type=Path, help="with --scale: draw the growth plot to this PNG")
    b.set_defaults(func=cmd_bench_bake)
    b = bsub.add_parser("render", help="EEVEE frame time of the skin material vs Principled BSDFs (needs bpy)",
                        description="Median EEVEE frame times of the skin material (full plan and level of detail) "
                        "and of Principled BSDFs with and without subsurface, as ratios of frame time and of shading "
                        "time (frame time minus an Emission material's).")
    b.add_argument("--size", type=int, default=1024, help="frame size in pixels (default 1024)")
    b.add_argument("--samples", type=int, default=4, help="EEVEE samples (default 4)")
    b.add_argument("--repeats", type=int, default=5, help="timed renders per material (default 5)")
    b.add_argument("--warm-up", type=int, default=2, help="untimed rounds first, compiling the shaders (default 2)")
    b.set_defaults(func=cmd_bench_render)
    b = bsub.add_parser("report", help="error vs time of every look: docs/report.md and PNG figures (needs bpy)",
                        add_help=False, description="Run evaluation.report.main with the remaining words.")
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=cmd_bench_report)
    b = bsub.add_parser("material", help="the skin material: apply, live controls, profile changes; its specular "
                        "against Cycles (needs bpy)", add_help=False,
                        description="Run evaluation.bench_material.main with the remaining words.")
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=cmd_bench_material)


# ---- commands implemented in the repository's evaluation/ package ----------------------------
# ``bench ...`` and ``demo`` are evaluation code: benchmarks, ground truth, studies, the demo.  It lives in
# the top-level package ``evaluation`` beside ``skin_shading/`` and is not shipped in the extension's zip,
# so these commands run from a clone of the repository.  The arguments are parsed here; the module is
# imported only when the command runs (``_evaluation_module``), and its absence is a clear error.


#: The top-level package of the repository that holds the evaluation code (not part of the add-on).
EVALUATION_PACKAGE = "evaluation"


def _import_command_module(name: str, command: str, missing: tuple, missing_text: str):
    """The module ``name``, or a CommandError: ``command`` needs bpy, or ``name`` is not there."""
    import importlib

    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as ex:
        if ex.name in ("bpy", "mathutils"):
            raise CommandError(f"'{command}' needs Blender's bpy module: run it with the bpy venv (./run setup) "
                               "or inside Blender") from ex
        if ex.name in missing:
            raise CommandError(missing_text) from ex
        raise


def _blender_module(module: str, command: str):
    """``skin_shading.blender.<module>``, or a CommandError saying that ``command`` needs bpy."""
    return _import_command_module(f"{__package__}.blender.{module}", command,
                                  (f"{__package__}.blender.{module}", f"{__package__}.blender"),
                                  f"the {command} command is not available in this version")


def _evaluation_module(module: str, command: str):
    """``evaluation.<module>`` of the repository, or a CommandError: ``command`` needs bpy, or the
    evaluation package is not importable (an installed extension, without the repository)."""
    return _import_command_module(
        f"{EVALUATION_PACKAGE}.{module}", command, (EVALUATION_PACKAGE, f"{EVALUATION_PACKAGE}.{module}"),
        f"'{command}' is evaluation code: it lives in the repository's {EVALUATION_PACKAGE}/ package, which "
        f"the installed add-on does not ship; run it from a clone of the repository ({PROG} {command} in "
        "its root folder)")


def cmd_bench_lut(args) -> int:
    return _evaluation_module("bench_lut", "bench lut").run(args)


def cmd_bench_bake(args) -> int:
    return _evaluation_module("bench_bake", "bench bake").run(args)


def cmd_bench_render(args) -> int:
    return _evaluation_module("bench_render", "bench render").main(
        ["--size", str(args.size), "--samples", str(args.samples), "--repeats", str(args.repeats),
         "--warm-up", str(args.warm_up)])


def cmd_bench_report(args) -> int:
    return _evaluation_module("report", "bench report").main(list(args.rest))


def cmd_bench_material(args) -> int:
    return _evaluation_module("bench_material", "bench material").main(list(args.rest))


# --------------------------------------------------------------------------------- demo, bake
# ``demo`` (evaluation/demo.py, from the repository) and ``bake`` (skin_shading/blender/bake_cli.py)
# import bpy, so they are imported only when they run.  Their ``main(argv)`` parses its own arguments:
# it gets the words after the command's name, so ``demo --help`` shows the demo's own options.  They run
# with Mesa's harmless "EGL Error (0x3009): EGL_BAD_MATCH" lines filtered out of stderr (``stderr_filter``).


def _passthrough(name, qualified, help_text, importer):
    """A command whose own module parses the words after its name: ``<qualified>.main``, imported with
    ``importer(module, command)`` (``_blender_module`` or ``_evaluation_module``)."""
    module = qualified.rsplit(".", 1)[-1]

    def add(sub):
        p = sub.add_parser(name, help=help_text, add_help=False,
                           description=f"Run {qualified}.main(argv) with the words after '{name}'.")
        p.add_argument("rest", nargs=argparse.REMAINDER, help=f"arguments for {name}")
        p.set_defaults(func=run)

    def run(args) -> int:
        from .stderr_filter import quiet_egl

        with quiet_egl():
            return importer(module, name).main(list(args.rest))

    return add, run


_add_demo, cmd_demo = _passthrough("demo", f"{EVALUATION_PACKAGE}.demo",
                                   "render the three looks of the paper in Blender (needs bpy; from a clone)",
                                   _evaluation_module)
_add_bake, cmd_bake = _passthrough("bake", "skin_shading.blender.bake_cli",
                                   "bake curvature and softened normal maps (needs bpy)", _blender_module)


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
    if argv[:2] in (["bench", "report"], ["bench", "material"]):  # parse their own options
        func = cmd_bench_report if argv[1] == "report" else cmd_bench_material
        args = argparse.Namespace(command="bench", rest=argv[2:], func=func)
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
