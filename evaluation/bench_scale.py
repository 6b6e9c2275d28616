"""``python -m skin_shading bench bake --scale``: the bake at the scale artists work at.

The scanned head (../shared/assets) subdivided 0-3 times (Catmull-Clark, applied: 17,684 / 70,736 /
282,944 / 1,131,776 quads ... triangulated 17k / 71k / 424k / 1.7M triangles), its normal map resized
to the bake size (nearest texel: the content does not change the cost), baked through
``skin_shading.blender.bake.bake_steps`` as a pipeline would: curvature, three softened normal maps
and thickness.  A case ``L@S`` is L subdivision levels at S^2; ``L@Sx4`` the same head with its UVs
scaled by two into the four UDIM tiles 1001, 1002, 1011, 1012 (each S^2, the normal map split into
four tiles of S^2 to match); ``L@S:normals`` bakes only the softened normals.

Each case runs in a fresh process (``python -m evaluation.bench_scale --one CASE``), so its memory
is its own: the figure is the bake's peak resident memory above what the process held when the bake
started (Linux: the peak counter reset through /proc/self/clear_refs, read from VmHWM; elsewhere the
process's peak, ru_maxrss, which includes the set-up).  Printed per case: each stage's seconds
(``BakeResult.seconds``), the whole bake, the longest stretch between two progress steps (what
Esc or Ctrl-C waits for at most), and the peak; then a growth table (seconds per million triangles and
per million texels).  ``--repeats N`` runs every case N times in interleaved rounds and keeps its median
run (the whole bake's range printed beside it); ``--json FILE`` keeps the rows; ``--plot FILE.png`` draws
the growth.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_CASES = ("0@1024", "1@1024", "2@2048", "3@4096", "3@4096x4", "3@8192:normals")
_CASE = re.compile(r"^(\d)@(\d+)(x4)?(:normals)?$")
MAPS = ("curvature", "normals", "thickness")


def parse_case(text: str) -> dict:
    match = _CASE.match(text.strip())
    if not match:
        raise ValueError(f"bad case {text!r}: write LEVELS@SIZE, LEVELS@SIZEx4 (four UDIM tiles) or "
                         "LEVELS@SIZE:normals, e.g. 3@4096")
    levels, size = int(match.group(1)), int(match.group(2))
    if levels > 3 or not 16 <= size <= 8192:
        raise ValueError(f"bad case {text!r}: levels 0-3, size 16-8192")
    return {"case": text.strip(), "levels": levels, "size": size, "tiles": 4 if match.group(3) else 1,
            "maps": ("normals",) if match.group(4) else MAPS}


def _subdivided_head(levels: int):
    import bpy

    from . import demo

    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(demo.assets_dir())
    if levels:
        bpy.context.view_layer.objects.active = head
        modifier = head.modifiers.new("Subdivide", "SUBSURF")
        modifier.levels = modifier.render_levels = levels
        bpy.ops.object.modifier_apply(modifier=modifier.name)
    return head


def _normal_files(folder: Path, size: int, tiles: int) -> str:
    """The head's normal map resized to ``size``^2 (nearest texel), one file or four UDIM tiles; the path
    to pass as ``BakeSettings.normal_map_path``."""
    from skin_shading.blender import images
    from skin_shading.core import imagefile

    from . import demo

    images.expose_openimageio()
    source = imagefile.read_image(demo.assets_dir() / "Infinite-Level_02_Tangent_SmoothUV.jpg")[..., :3]
    n = source.shape[0]
    if tiles == 1:
        index = (np.arange(size) * n) // size
        imagefile.write_image(folder / "normal.exr", source[index][:, index], bit_depth="half", compression="piz")
        return str(folder / "normal.exr")
    half = n // 2
    index = (np.arange(size) * half) // size
    for number, (i, j) in {1001: (0, 0), 1002: (1, 0), 1011: (0, 1), 1012: (1, 1)}.items():
        quadrant = source[j * half:(j + 1) * half, i * half:(i + 1) * half]
        imagefile.write_image(folder / f"normal.{number}.exr", quadrant[index][:, index], bit_depth="half",
                              compression="piz")
    return str(folder / "normal.<UDIM>.exr")


def _scale_uvs(obj, factor: float) -> None:
    for layer in obj.data.uv_layers:
        uv = np.empty(len(layer.data) * 2)
        layer.data.foreach_get("uv", uv)
        layer.data.foreach_set("uv", uv * factor)
    obj.data.update()


def run_one(case: dict) -> dict:
    """Bake one case in this process; returns its row."""
    import gc

    import bpy

    from skin_shading.blender import bake

    from . import bake_memory, demo

    head = _subdivided_head(case["levels"])
    if case["tiles"] == 4:
        _scale_uvs(head, 2.0)
    with tempfile.TemporaryDirectory(prefix="skin_bench_scale_") as tmp:
        normal_path = _normal_files(Path(tmp), case["size"], case["tiles"])
        settings = bake.BakeSettings(size=case["size"], mm_per_unit=demo.HEAD_MM_PER_UNIT, maps=case["maps"],
                                     normal_map_path=normal_path)
        triangles = sum(len(p.vertices) - 2 for p in head.data.polygons)
        gc.collect()
        exact_peak = bake_memory._reset_peak()
        before_kb = bake_memory._status_kib("VmRSS") if exact_peak else None
        start = last = time.perf_counter()
        longest, longest_step = 0.0, ""
        steps = bake.bake_steps(head, settings, bpy.context.scene)
        message = "start"
        while True:
            try:
                _, next_message = next(steps)
            except StopIteration as done:
                result = done.value
                break
            now = time.perf_counter()
            if now - last > longest:
                longest, longest_step = now - last, message
            last, message = now, next_message
        total = time.perf_counter() - start
        peak_kb = bake_memory._status_kib("VmHWM") if exact_peak else None
        if peak_kb is None:
            import resource

            peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {**case, "maps": list(case["maps"]), "triangles": triangles, "vertices": len(head.data.vertices),
            "texels": case["size"] ** 2 * case["tiles"], "tiles_baked": getattr(result, "tiles", None) or getattr(result, "normal_tiles", None),
            "seconds": {k: round(v, 3) for k, v in result.seconds.items()}, "total": round(total, 3),
            "longest_step": round(longest, 3), "longest_step_after": longest_step,
            "peak_mb": round((peak_kb - (before_kb or 0)) / 1024.0, 1), "before_mb": round((before_kb or 0) / 1024, 1),
            "peak_exact": exact_peak, "notes": result.notes}


def run_cases(cases, python=sys.executable, repeats: int = 1) -> list:
    """Each case in a fresh process, ``repeats`` times in rounds (every case once a round, so that a
    machine whose speed drifts, as this shared one's does by tens of per cent within an hour, moves every
    case alike); a case's row is its median run by whole-bake time, with ``runs`` (every run's total).  A
    failed run gives the case a row with its error."""
    root = Path(__file__).resolve().parents[1]
    runs = {case["case"]: [] for case in cases}
    for round_number in range(max(1, int(repeats))):
        for case in cases:
            if runs[case["case"]] and "error" in runs[case["case"]][-1]:
                continue  # failed once: not run again
            cmd = [python, "-m", "evaluation.bench_scale", "--one", case["case"]]
            proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
            line = next((l for l in reversed(proc.stdout.splitlines()) if l.startswith("{")), None)
            if proc.returncode != 0 or line is None:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
                row = {**case, "error": " | ".join(tail) or f"exit {proc.returncode}"}
            else:
                row = json.loads(line)
            runs[case["case"]].append(row)
            print(("" if repeats == 1 else f"run {round_number + 1}: ") + _row_text(row), flush=True)
    rows = []
    for case in cases:
        done = runs[case["case"]]
        failed = [r for r in done if "error" in r]
        if failed:
            rows.append(failed[-1])
            continue
        ordered = sorted(done, key=lambda r: r["total"])
        rows.append({**ordered[(len(ordered) - 1) // 2], "runs": [r["total"] for r in done]})
    return rows


_STAGES = ("curvature", "thickness", "textures", "normals")


def _row_text(row) -> str:
    if "error" in row:
        return f"{row['case']:16s} failed: {row['error']}"
    sec = row["seconds"]
    stages = " ".join(f"{k} {sec[k]:6.2f}" for k in _STAGES if k in sec)
    return (f"{row['case']:16s} {row['triangles']:>10,} tri {row['texels'] / 1e6:6.1f} Mtexel  total {row['total']:6.2f} s"
            f"  [{stages}]  longest step {row['longest_step']:.2f} s  peak +{row['peak_mb']:.0f} MB")


def growth_rows(rows) -> list:
    """(case, triangles, Mtexels, total s, s per M triangles, s per M texels) of the rows that ran."""
    out = []
    for row in rows:
        if "error" in row:
            continue
        out.append((row["case"], row["triangles"], row["texels"] / 1e6, row["total"],
                    row["total"] / (row["triangles"] / 1e6), row["total"] / (row["texels"] / 1e6)))
    return out


def print_tables(rows) -> None:
    print()
    print("| case | triangles | texels | curvature s | thickness s | textures s | normals s | whole bake s | "
          "longest step s | peak above start MB |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in rows:
        if "error" in row:
            print(f"| {row['case']} | failed: {row['error']} |")
            continue
        sec = row["seconds"]
        cells = " | ".join(f"{sec[k]:.2f}" if k in sec else "-" for k in _STAGES)
        total = f"{row['total']:.2f}"
        if len(row.get("runs", ())) > 1:
            total += f" ({min(row['runs']):.2f}–{max(row['runs']):.2f})"
        print(f"| {row['case']} | {row['triangles']:,} | {row['size']}² × {row['tiles']} | {cells} | {total} | "
              f"{row['longest_step']:.2f} | {row['peak_mb']:.0f}{'' if row['peak_exact'] else ' (process peak)'} |")
    print()
    print("| case | s per M triangles | s per M texels |")
    print("| --- | ---: | ---: |")
    for case, _, _, _, per_tri, per_texel in growth_rows(rows):
        print(f"| {case} | {per_tri:.2f} | {per_texel:.2f} |")
    repeats = max([len(r.get("runs", ())) for r in rows] + [1])
    print(f"\nthis machine: {os.cpu_count()} cores; " + ("one run a case, each in a fresh process" if repeats == 1 else
          f"{repeats} runs a case, each in a fresh process, in interleaved rounds: the median run's stages, the "
          "whole bake's range in brackets"))


def plot(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if "error" not in r and r["tiles"] == 1 and len(r["maps"]) == 3]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (key, label) in zip(axes, (("triangles", "triangles"), ("texels", "texels"))):
        for stage, colour in zip(_STAGES + ("total",), ("C0", "C1", "C2", "C3", "k")):
            xs = [r[key] for r in good]
            ys = [r["total"] if stage == "total" else r["seconds"].get(stage, 0.0) for r in good]
            order = np.argsort(xs)
            ax.loglog(np.array(xs)[order], np.array(ys)[order], "o-", color=colour, label=stage, ms=4)
        ax.set_xlabel(label)
        ax.set_ylabel("seconds")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("bake time against the head's size (bench bake --scale)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.bench_scale", description=__doc__.splitlines()[0])
    parser.add_argument("--one", help="run one case in this process and print its row as JSON")
    parser.add_argument("cases", nargs="*", default=list(DEFAULT_CASES))
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--plot", type=Path, help="draw the growth plot here (PNG)")
    parser.add_argument("--repeats", type=int, default=1, help="runs a case, in interleaved rounds (the median run)")
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(parse_case(args.one))))
        return 0
    cases = [parse_case(c) for c in args.cases]
    rows = run_cases(cases, repeats=args.repeats)
    print_tables(rows)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.plot:
        plot(rows, args.plot)
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
