"""``python -m skin_shading bake``: scripted bakes of one or many characters, also from ``blender --background``.

    python -m skin_shading bake INPUT [INPUT ...] --out DIR [--object NAME ... | --all-skin] [--size 2048]
                                [--mm-per-unit X] [--maps curvature,normals,lut,curvature_direction,thickness]
                                [--formats exr,png,tif] [--pose rest|evaluated] [--record FILE.json] ...
    blender --background FILE.blend --python tools/blender_bake.py -- --object NAME --out DIR ...

INPUT is a .blend, .glb/.gltf, .fbx or .obj file, a folder (its files of those kinds, not its
sub-folders) or a quoted glob pattern ("chars/*.blend"); with ``blender --python`` the open file is
baked and INPUT may be left out.  With more than one input (after expanding folders and patterns)
each input's files go to OUT/<input stem>/ (made when needed; two inputs with the same stem are
refused before anything runs) and ``--save`` takes a folder (each input saved as FOLDER/<stem>.blend).
In each input the objects baked are those named by ``--object`` (repeated), every mesh with a skin
material (``--all-skin``), or the only mesh.  The LUT (``--maps lut``) is written once a folder.

A failing input or object (a bad file, a missing object, a bake error, too little memory) is reported
and the run goes on; a summary table ends the run (input, object, maps, tiles, seconds, result) and
``--record`` writes it as JSON (every output's files, tiles, size, statistics, notes and seconds, and
the failures).  Exit status: 0 all baked, 2 a failure or bad arguments, 130 interrupted (Ctrl-C: the
bake in progress stops and nothing of it is written; what was done before is kept and summarised).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..errors import SkinShadingError
from .bake import (DEFAULT_CURVATURE_MEASURE, DEFAULT_SMOOTHING_MM, FORMATS, MAPS, MAX_BAKE_SIZE, _file_stem,
                   bake_settings_for, bake_steps)
from .pose import DEFAULT_POSE, POSES

IMPORTERS = {".glb": "gltf", ".gltf": "gltf", ".fbx": "fbx", ".obj": "obj"}
#: Inputs a folder or a pattern expands to.
SUPPORTED = (".blend", *IMPORTERS)
#: Exit status of an interrupted run (128 + SIGINT, as shells report it).
INTERRUPTED = 130
#: A bake's result until it has ended (and after, when Ctrl-C stopped it).
_INTERRUPTED = "interrupted: nothing written"
#: The LUT's file stems (bake.py writes ``skin_lut_ring_<size>x<size>``).
_LUT_PREFIX = "skin_lut_"


def load_input(path: Path) -> None:
    """Open a .blend, or import a mesh file into an empty scene."""
    if not path.is_file():
        raise SkinShadingError(f"input file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".blend":
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path))
        except RuntimeError as ex:
            raise SkinShadingError(f"cannot open {path.name}: {ex}") from ex
        return
    kind = IMPORTERS.get(suffix)
    if kind is None:
        raise SkinShadingError(f"unsupported input {path.name}: use .blend, .glb, .gltf, .fbx or .obj")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    import addon_utils

    try:
        if kind == "gltf":
            addon_utils.enable("io_scene_gltf2", default_set=False)
            bpy.ops.import_scene.gltf(filepath=str(path))
        elif kind == "fbx":
            addon_utils.enable("io_scene_fbx", default_set=False)
            bpy.ops.import_scene.fbx(filepath=str(path))
        else:
            bpy.ops.wm.obj_import(filepath=str(path))
    except RuntimeError as ex:
        raise SkinShadingError(f"cannot import {path.name}: {ex}") from ex


def _mesh_names():
    return ", ".join(sorted(ob.name for ob in bpy.data.objects if ob.type == "MESH")) or "none"


def find_object(name: str | None):
    meshes = [ob for ob in bpy.data.objects if ob.type == "MESH"]
    if name is None:
        if len(meshes) == 1:
            return meshes[0]
        raise SkinShadingError(f"choose the object to bake with --object or --all-skin (meshes: {_mesh_names()})")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise SkinShadingError(f"no object named '{name}' (meshes: {_mesh_names()})")
    return obj


def skin_meshes():
    """Every mesh with a skin material in one of its slots, by name."""
    from .surface import is_skin

    return sorted((ob for ob in bpy.data.objects
                   if ob.type == "MESH" and any(is_skin(slot.material) for slot in ob.material_slots)),
                  key=lambda ob: ob.name)


# ------------------------------------------------------------------------------------ the run's plan


@dataclass
class Input:
    """One input of the run: a file (``path``), the open file (``path`` None), or an argument that named
    nothing (``error``)."""

    label: str
    path: Path | None = None
    error: str | None = None
    out_dir: Path | None = None
    save_path: Path | None = None

    @property
    def stem(self) -> str:
        if self.path is not None:
            return self.path.stem
        return Path(bpy.data.filepath).stem if bpy.data.filepath else "untitled"


@dataclass
class Row:
    """One line of the summary: an object baked (or not) from an input."""

    input: str
    object: str
    maps: tuple = ()
    tiles: list = field(default_factory=list)
    seconds: float = 0.0
    error: str | None = None
    result: object = None
    out_dir: str | None = None
    saved: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _has_magic(text: str) -> bool:
    return any(c in text for c in "*?[")


def expand_inputs(items) -> list:
    """``Input``s of the command line's INPUT arguments: files as given, folders and glob patterns expanded
    to their .blend/.glb/.gltf/.fbx/.obj files (sorted), each file once."""
    kinds = ", ".join(SUPPORTED)
    found, seen = [], set()

    def add(path: Path):
        key = os.path.normcase(os.path.abspath(path))
        if key not in seen:
            seen.add(key)
            found.append(Input(str(path), path))

    for item in items:
        path = Path(item)
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SUPPORTED)
            if not files:
                found.append(Input(item, error=f"no {kinds} files in the folder {item}"))
            for file in files:
                add(file)
        elif not path.exists() and _has_magic(item):
            files = sorted(Path(p) for p in glob.glob(item)
                           if Path(p).is_file() and Path(p).suffix.lower() in SUPPORTED)
            if not files:
                found.append(Input(item, error=f"no {kinds} files match {item}"))
            for file in files:
                add(file)
        else:
            add(path)
    return found


def plan_outputs(inputs, out: Path, save: Path | None, record: Path | None, overwrite: bool) -> None:
    """Each input's output folder and .blend to save; refuses (SkinShadingError) what would collide or
    overwrite unasked, before anything runs."""
    if not out.is_dir():
        raise SkinShadingError(f"output folder {out} does not exist" if not out.exists()
                               else f"output path {out} is not a folder")
    several = len(inputs) > 1
    files = [inp for inp in inputs if inp.error is None]
    if several:
        by_stem = {}
        for inp in files:
            other = by_stem.setdefault(inp.stem, inp)
            if other is not inp:
                raise SkinShadingError(f"inputs {other.label} and {inp.label} would both write to "
                                       f"{out / inp.stem}: rename one, or bake them in separate runs")
    for inp in files:
        inp.out_dir = out / inp.stem if several else out
    if save is not None:
        if several or save.is_dir():
            if not save.is_dir():
                raise SkinShadingError(f"--save with several inputs takes a folder (each input is saved as "
                                       f"FOLDER/<input stem>.blend): {save} is not one")
            for inp in files:
                inp.save_path = save / f"{inp.stem}.blend"
        else:
            for inp in files:
                inp.save_path = save
        existing = [str(inp.save_path) for inp in files if inp.save_path.exists()]
        if existing and not overwrite:
            raise SkinShadingError(f"would overwrite {', '.join(existing)}: pass --overwrite")
    if record is not None:
        if not record.parent.is_dir():
            raise SkinShadingError(f"cannot write the record {record}: the folder {record.parent} does not exist")
        if record.exists() and not overwrite:
            raise SkinShadingError(f"would overwrite {record}: pass --overwrite")


# ------------------------------------------------------------------------------------ the arguments


def _csv(choices):
    def parse(text):
        items = tuple(x.strip() for x in text.split(",") if x.strip())
        bad = [x for x in items if x not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(choices)} (got {text!r})")
        return items
    return parse


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m skin_shading bake", description=__doc__.splitlines()[0],
                                     epilog="Several inputs: each input's files go to OUT/<input stem>/, and "
                                     "--save takes a folder. Exit status 0 all baked, 2 a failure, 130 "
                                     "interrupted.")
    parser.add_argument("input", nargs="*", help=".blend, .glb/.gltf, .fbx or .obj files, folders of them or "
                        "quoted glob patterns (default: the open file)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--object", action="append", metavar="NAME",
                       help="mesh object to bake, repeated for several (default: the only mesh)")
    which.add_argument("--all-skin", action="store_true", help="bake every mesh with a skin material")
    parser.add_argument("--out", type=Path, required=True,
                        help="folder for the baked files (must exist; OUT/<input stem>/ with several inputs)")
    parser.add_argument("--size", type=int, default=2048, help="curvature texture size in texels (default 2048)")
    parser.add_argument("--mm-per-unit", type=float, help="millimetres per Blender unit (default: the object's "
                        "skin_mm_per_unit, else the scene's units)")
    parser.add_argument("--maps", type=_csv(MAPS), default=("curvature", "normals", "lut"),
                        help="maps to bake, comma-separated (default curvature,normals,lut)")
    parser.add_argument("--formats", type=_csv(FORMATS), default=("exr",), help="exr, png (16-bit), tif")
    parser.add_argument("--pose", choices=[p.lower() for p in POSES], default=DEFAULT_POSE.lower(),
                        help="rest: armatures at rest, shape keys at the basis, modifiers at their render "
                        "settings (default); evaluated: the mesh as the viewport shows it")
    parser.add_argument("--normal-map", help="detailed tangent-space normal map file (default: the material's)")
    parser.add_argument("--convention", choices=("opengl", "directx"), default="opengl",
                        help="normal map green-channel convention (default opengl)")
    parser.add_argument("--smoothing-mm", type=float, default=DEFAULT_SMOOTHING_MM,
                        help=f"curvature smoothing, mm on the surface (default {DEFAULT_SMOOTHING_MM:g})")
    parser.add_argument("--smoothing", type=int, default=None,
                        help="deprecated: curvature smoothing as 1-ring iterations (the old bake; overrides --smoothing-mm)")
    parser.add_argument("--curvature-measure", choices=("mean", "max"), default=DEFAULT_CURVATURE_MEASURE,
                        help="what the curvature map stores: mean |k1 + k2| / 2 or max max(|k1|, |k2|) "
                        f"(default {DEFAULT_CURVATURE_MEASURE})")
    parser.add_argument("--normal-kernel", choices=("profile", "variance"), default="profile",
                        help="what softens each channel's normals: the profile's sum of Gaussians (default) or "
                             "one Gaussian of the channel's variance (bakes before 2026-12)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    parser.add_argument("--save", type=Path, help="also save the .blend with the baked images and material "
                        "(FILE.blend, or a folder: FOLDER/<input stem>.blend; a folder with several inputs)")
    parser.add_argument("--apply", action="store_true", help="apply the pre-integrated skin material after baking")
    parser.add_argument("--record", type=Path, metavar="FILE.json",
                        help="write what was baked (files, tiles, size, statistics, notes, seconds) and the "
                        "failures as JSON")
    return parser


def _settings(obj, args, out_dir: Path, maps):
    return bake_settings_for(obj, size=args.size, mm_per_unit=args.mm_per_unit, maps=maps,
                             smoothing=args.smoothing, smoothing_mm=args.smoothing_mm,
                             curvature_measure=args.curvature_measure, normal_convention=args.convention.upper(),
                             normal_kernel=args.normal_kernel, normal_map_path=args.normal_map,
                             out_dir=str(out_dir), formats=args.formats, overwrite=args.overwrite,
                             pose=args.pose.upper())


# ------------------------------------------------------------------------------------ one bake


def _progress(fraction, message):
    print(f"[{100 * fraction:5.1f} %] {message}", flush=True)


def run_bake(obj, settings):
    """``bake_steps`` to the end, printing its progress; the generator is closed whatever stops it (a
    KeyboardInterrupt between two steps included), so its clean-up runs at once."""
    steps = bake_steps(obj, settings, bpy.context.scene)
    try:
        while True:
            try:
                fraction, message = next(steps)
            except StopIteration as done:
                return done.value
            _progress(fraction, message)
    finally:
        steps.close()


def _snapshot(folder: Path) -> set:
    try:
        return {p.name for p in folder.iterdir()}
    except OSError:
        return set()


def _remove_new_files(folder: Path, before: set, stems) -> list:
    """Remove the files that appeared in ``folder`` since ``before`` and belong to the interrupted bake
    (its stems, the LUT's, the atomic writes' temporaries); returns their names."""
    removed = []
    prefixes = tuple(stems) + (_LUT_PREFIX,)
    for path in folder.iterdir() if folder.is_dir() else ():
        name = path.name
        if name in before or not (name.lstrip(".").startswith(prefixes)):
            continue
        try:
            path.unlink()
            removed.append(name)
        except OSError:
            pass
    return removed


def _print_result(result):
    for note in result.notes:
        print(f"note: {note}")
    for path in result.files:
        print(f"wrote {path}")
    timing = ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items())
    print(f"baked '{result.obj_name}' ({result.mm_per_unit:g} mm per unit, {result.mm_per_unit_source}): {timing}")
    stats = result.curvature_stats
    if stats:
        print(f"curvature (1/mm): 1st percentile {stats['p1']:.3g}, median {stats['p50']:.3g}, "
              f"99th percentile {stats['p99']:.3g}")
    stats = result.thickness_stats
    if stats and stats.get("count"):
        print(f"thickness (mm, over the texels): min {stats['min']:.3g}, median {stats['median']:.3g}, "
              f"max {stats['max']:.3g}; {stats['fraction_below_3mm']:.1%} below 3 mm, "
              f"{stats['no_hit_fraction']:.1%} no hit (read {stats['no_hit_mm']:g} mm)")


def _error(row: Row, message: str) -> Row:
    row.error = message
    where = row.input if row.object == "-" else f"{row.input}, '{row.object}'"
    print(f"error: {where}: {message}", file=sys.stderr, flush=True)
    return row


class _Run:
    """The rows of the run so far, and what the bake in progress may have to take back."""

    def __init__(self, args):
        self.args = args
        self.rows: list[Row] = []
        self.current = None  # (row, folder, files there before, stems) of the bake in progress
        self.lut_folders = set()  # folders the LUT was written to in this run

    def bake_object(self, inp: Input, obj, stems_used: dict) -> Row:
        args = self.args
        # Marked interrupted until the bake has ended: a Ctrl-C at any point before then takes its files back.
        row = Row(inp.label, obj.name, out_dir=str(inp.out_dir), error=_INTERRUPTED)
        stem = _file_stem(obj.name, "")
        self.current = (row, inp.out_dir, _snapshot(inp.out_dir), (stem,))
        self.rows.append(row)
        maps = tuple(args.maps)
        if "lut" in maps and inp.out_dir in self.lut_folders:
            maps = tuple(m for m in maps if m != "lut")  # once a folder: the next bake would refuse to overwrite it
        row.maps = maps or ("lut",)
        if not maps:  # only the LUT asked for, and the folder has it
            self.current, row.error = None, None
            return row
        if stem in stems_used:
            self.current = None
            return _error(row, f"its files would have the names of '{stems_used[stem]}''s ({stem}...): rename one")
        stems_used[stem] = obj.name
        print(f"== {inp.label}: '{obj.name}' ==", flush=True)
        start = time.perf_counter()
        try:
            inp.out_dir.mkdir(exist_ok=True)
            result = run_bake(obj, _settings(obj, args, inp.out_dir, maps))
        except SkinShadingError as ex:
            self.current = None
            return _error(row, str(ex))
        except Exception as ex:  # a bug or the machine (MemoryError): report it, go on with the others
            _, folder, before, stems = self.current
            self.current = None
            traceback.print_exc()
            # Take back what it wrote before failing (a bake's own errors take back their files themselves).
            _remove_new_files(folder, before, stems)
            return _error(row, f"{type(ex).__name__}: {ex}")
        finally:
            row.seconds = time.perf_counter() - start
        self.current = None
        row.error, row.result = None, result
        row.tiles = list(getattr(result, "tiles", None) or [1001])
        if "lut" in maps:
            self.lut_folders.add(inp.out_dir)
        _print_result(result)
        if args.apply:
            from .material import apply_skin_material

            try:
                applied = apply_skin_material(obj, "AUTO", scene=bpy.context.scene)
            except SkinShadingError as ex:
                return _error(row, f"baked, but applying the skin material failed: {ex}")
            print("effects plan (what is simulated and why):")
            for line in applied.plan.lines():
                print(f"  {line}")
        return row

    def objects(self, inp: Input) -> list:
        """[(name, object or None, error or None)] to bake in the loaded input."""
        args = self.args
        if args.all_skin:
            found = skin_meshes()
            if not found:
                return [("-", None, f"no mesh with a skin material (meshes: {_mesh_names()})")]
            return [(ob.name, ob, None) for ob in found]
        out = []
        for name in dict.fromkeys(args.object) if args.object else [None]:
            try:
                obj = find_object(name)
                out.append((obj.name, obj, None))
            except SkinShadingError as ex:
                out.append((name or "-", None, str(ex)))
        return out

    def bake_input(self, inp: Input):
        if inp.error is not None:
            self.rows.append(_error(Row(inp.label, "-"), inp.error))
            return
        if inp.path is not None:
            try:
                load_input(inp.path)
            except SkinShadingError as ex:
                self.rows.append(_error(Row(inp.label, "-"), str(ex)))
                return
        baked, stems_used = [], {}
        for name, obj, error in self.objects(inp):
            if error is not None:
                self.rows.append(_error(Row(inp.label, name), error))
                continue
            row = self.bake_object(inp, obj, stems_used)
            if row.ok:
                baked.append(row)
        if inp.save_path is not None and baked:
            try:
                bpy.ops.wm.save_as_mainfile(filepath=str(inp.save_path), copy=True)
            except RuntimeError as ex:
                self.rows.append(_error(Row(inp.label, "-"), f"cannot save {inp.save_path}: {ex}"))
                return
            print(f"saved {inp.save_path}")
            for row in baked:
                row.saved = str(inp.save_path)

    def interrupted(self) -> str:
        """Take back the files of the bake in progress; the line saying so."""
        if self.current is None:
            return "interrupted (Ctrl-C)"
        row, folder, before, stems = self.current
        self.current = None
        removed = _remove_new_files(folder, before, stems)
        row.error = _INTERRUPTED + (f" (removed {', '.join(sorted(removed))})" if removed else "")
        return f"interrupted (Ctrl-C) while baking '{row.object}' of {row.input}: nothing of it was written"


# ------------------------------------------------------------------------------------ summary, record


def summary(rows) -> str:
    """The table printed at the end of the run."""
    header = ("input", "object", "maps", "tiles", "seconds", "result")
    lines = [(r.input, r.object, ",".join(r.maps) or "-", ",".join(str(t) for t in r.tiles) or "-",
              f"{r.seconds:.1f}" if r.seconds else "-", "ok" if r.ok else r.error) for r in rows]
    widths = [max(len(str(x)) for x in column) for column in zip(header, *lines)]
    widths[-1] = 0  # the result is the last column: not padded
    fmt = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([fmt(header), fmt(["-" * w for w in widths[:-1]] + ["------"])] + [fmt(line) for line in lines])


def _jsonable(value):
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def record(rows, args, interrupted: bool) -> dict:
    """What ``--record`` writes: every output (its files, tiles, size, statistics, notes, seconds) and the
    failures."""
    outputs, failures = [], []
    for r in rows:
        if r.ok and r.result is not None:
            res = r.result
            outputs.append({"input": r.input, "object": r.object, "out_dir": os.path.abspath(r.out_dir),
                            "files": [os.path.abspath(f) for f in res.files],
                            "tiles": list(r.tiles), "size": args.size, "maps": list(r.maps),
                            "pose": getattr(res, "pose", None), "mm_per_unit": res.mm_per_unit,
                            "uv_map": res.uv_map, "curvature_stats": res.curvature_stats or None,
                            "thickness_stats": res.thickness_stats or None, "notes": list(res.notes),
                            "seconds": dict(res.seconds), "wall_seconds": r.seconds, "saved": r.saved})
        elif not r.ok:
            failures.append({"input": r.input, "object": r.object, "error": r.error, "seconds": r.seconds})
    return _jsonable({"command": "python -m skin_shading bake", "interrupted": interrupted,
                      "outputs": outputs, "failures": failures})


def _write_record(path: Path, data: dict) -> None:
    from ..core import imagefile

    imagefile.write_text(path, json.dumps(data, indent=2) + "\n", overwrite=True)  # checked before the run


# ------------------------------------------------------------------------------------ main


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not (16 <= args.size <= MAX_BAKE_SIZE):
        parser.error(f"--size must be between 16 and {MAX_BAKE_SIZE}")
    if args.smoothing is not None and args.smoothing < 0:
        parser.error("--smoothing must be >= 0")
    if not (args.smoothing_mm >= 0 and args.smoothing_mm < float("inf")):
        parser.error("--smoothing-mm must be a length >= 0 (mm)")
    inputs = expand_inputs(args.input) if args.input else [Input(bpy.data.filepath or "(open file)")]
    try:
        plan_outputs(inputs, args.out, args.save, args.record, args.overwrite)
    except SkinShadingError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 2
    run = _Run(args)
    stopped = None
    try:
        for inp in inputs:
            run.bake_input(inp)
    except KeyboardInterrupt:
        stopped = run.interrupted()
    try:
        print()
        print(summary(run.rows), flush=True)
        if stopped:
            print(stopped, file=sys.stderr, flush=True)
        if args.record is not None:
            _write_record(args.record, record(run.rows, args, stopped is not None))
            print(f"wrote the record {args.record}")
    except KeyboardInterrupt:
        return INTERRUPTED
    if stopped:
        return INTERRUPTED
    return 0 if run.rows and all(r.ok for r in run.rows) else 2
