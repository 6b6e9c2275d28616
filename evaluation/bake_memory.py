"""What a bake's memory is: the peak resident memory a bake adds, against ``skin_shading.core.budget``'s estimate.

    python -m evaluation.bake_memory --sweep            # the calibration runs, each in its own process
    python -m evaluation.bake_memory --subdiv 1 --size 2048 --maps curvature,normals

One run: the scanned head (``../shared/assets``; ``--subdiv L`` adds a Subdivision Surface modifier at level L,
viewport and render), read, then its peak resident set reset (``/proc/self/clear_refs``, Linux) and the bake
run; the peak it adds is VmHWM after the bake minus VmRSS before (what ``ru_maxrss`` measures, from the bake's
start).  ``--normal-size N`` bakes the normals from a generated N x N normal map file instead of the head's
1024 x 1024 one.  The numbers behind ``core.budget``'s constants come from ``--sweep`` (docs in that module).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path


def _status_kib(field):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def one_run(subdiv: int, size: int, maps, normal_size=None) -> dict:
    import bpy
    import numpy as np

    from skin_shading.blender import bake
    from skin_shading.core import budget, imagefile

    from . import demo

    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(demo.assets_dir())
    if subdiv:
        mod = head.modifiers.new("Subdivision", "SUBSURF")
        mod.levels = mod.render_levels = subdiv
    kw = {}
    with tempfile.TemporaryDirectory() as folder:
        if normal_size and "normals" in maps:
            rng = np.random.default_rng(1)
            slopes = rng.normal(0.0, 0.2, (normal_size, normal_size, 2))
            normals = np.dstack([slopes, np.ones((normal_size, normal_size))])
            normals /= np.linalg.norm(normals, axis=2, keepdims=True)
            path = Path(folder) / "normal.exr"
            imagefile.write_image(path, normals * 0.5 + 0.5)
            kw["normal_map_path"] = str(path)
            del slopes, normals
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arrays = bake.mesh_arrays(head, depsgraph, 1.0, pose="REST")
        triangles, vertices = len(arrays.triangles), len(arrays.vertices_mm)
        arrays.release()
        del arrays
        settings = bake.BakeSettings(size=size, mm_per_unit=demo.HEAD_MM_PER_UNIT, maps=tuple(maps), **kw)
        from skin_shading.blender import memory

        normal_size = memory.normal_size(head, settings)
        before = _status_kib("VmRSS")
        reset = _reset_peak()
        maxrss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        bake.bake(head, settings, bpy.context.scene)
        peak = _status_kib("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    estimate = budget.estimate(triangles, vertices, size, maps=maps, normal_size=normal_size)
    return {"subdiv": subdiv, "size": size, "maps": list(maps), "normal_size": normal_size,
            "triangles": triangles, "vertices": vertices, "rss_before_mib": before / 1024,
            "peak_reset": reset, "maxrss_before_mib": maxrss_before / 1024,
            "added_mib": (peak - before) / 1024, "estimate_mib": estimate.total / 2**20}


#: (subdivision level, bake size, maps, normal map size or None): the calibration runs (core.budget's table;
#: about 5 minutes, 2 GB at most).
SWEEP = (
    (0, 1024, ("curvature",), None),
    (0, 2048, ("curvature",), None),
    (0, 2048, ("thickness",), None),
    (0, 2048, ("curvature", "thickness"), None),
    (0, 2048, ("curvature", "curvature_direction"), None),
    (0, 512, ("normals",), None),
    (0, 512, ("normals",), 2048),
    (2, 1024, ("curvature",), None),
    (2, 2048, ("curvature", "normals", "thickness"), None),
    (2, 64, ("curvature", "curvature_direction"), None),
    (3, 64, ("curvature",), None),
    (3, 2048, ("curvature",), None),
    (3, 64, ("thickness",), None),
)


def sweep() -> list:
    rows = []
    for subdiv, size, maps, normal_size in SWEEP:
        args = [sys.executable, "-m", "evaluation.bake_memory", "--subdiv", str(subdiv), "--size", str(size),
                "--maps", ",".join(maps)] + (["--normal-size", str(normal_size)] if normal_size else [])
        proc = subprocess.run(args, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1],
                              timeout=1800)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['triangles']:>9,} tris {row['vertices']:>9,} verts {size:>5}^2 {','.join(maps):<32} "
              f"normal {row['normal_size']}: added {row['added_mib']:7.0f} MiB, "
              f"estimate {row['estimate_mib']:7.0f} MiB", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.bake_memory", description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", action="store_true", help="the calibration runs, each in its own process")
    parser.add_argument("--subdiv", type=int, default=0)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--maps", default="curvature")
    parser.add_argument("--normal-size", type=int, default=None)
    args = parser.parse_args(argv)
    if args.sweep:
        sweep()
        return 0
    row = one_run(args.subdiv, args.size, tuple(args.maps.split(",")), args.normal_size)
    print(json.dumps(row), flush=True)
    os._exit(0)  # the bpy 4.2 module can crash at teardown after the glTF importer ran


if __name__ == "__main__":
    sys.exit(main())
