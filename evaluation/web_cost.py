"""The skin material's cost in the browser against three's MeshStandardMaterial (issue 26, item 5).

    .venv/bpy-5.2/bin/python -m evaluation.web_cost [--size 1024] [--zoom 1.8] [--rounds 10]

Exports the demo's head as evaluation.web_head does (tests/tools/web_scene.py, no EEVEE frame), then in one
page of headless Chromium and one run (web/check.js ``benchCost``) renders it into a --size^2 RGBA8 target
with the exported camera (zoomed by --zoom), one sun casting its shadow and a uniform world: the skin
material, MeshStandardMaterial with the export's albedo and normal maps, and the loader's own material
(MeshPhysicalMaterial: the export has KHR_materials_specular and _ior), alternated in rounds.  Prints the
median frame time of each with its range (min-max) and the ratio to MeshStandardMaterial (goal <= 1.3),
and each fragment shader's texture fetches and arithmetic counted in its translated source
(WEBGL_debug_shaders).  SwiftShader renders on the CPU: the frame times are CPU times of its threads and
say how the materials compare on this machine, not what a GPU takes.  Exit status 1 when the ratio is
above 1.3.

The translated source is, on ANGLE's Vulkan back end, the SPIR-V module the driver compiles; its
instructions are counted (count_operations) statically, a loop's body once however often it runs (three
unrolls its light loops before ANGLE sees them; the skin's own loops stay loops), and inlined: each
function call replaced by the callee's counts (the skin's LUT lookup is one function called three times).
--steps also times the skin material with its cost changes undone one at a time (STEPS), in the same rounds.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

from evaluation import web_compare

GOAL = 1.3
# SPIR-V opcodes (the SPIR-V 1.6 specification, section 3.52): what ANGLE's Vulkan back end hands the driver.
_SPIRV_MAGIC = 0x07230203
_SPIRV_FETCHES = {87, 88, 89, 90, 91, 92, 93, 94, 95, 96, 97}  # OpImageSample*, OpImageFetch, OpImage*Gather
_SPIRV_ARITHMETIC = set(range(127, 149))  # OpFNegate .. OpDot: negation, + - * / mod, vector and matrix products
_SPIRV_EXT_INST = 12  # OpExtInst: GLSL.std.450's normalize, sqrt, mix, clamp, pow, exp, ...
_SPIRV_LOOP_MERGE = 246  # OpLoopMerge: one a loop
_SPIRV_BRANCH_CONDITIONAL = 250


_SPIRV_ENTRY_POINT = 15  # OpEntryPoint: execution model, the entry function's id, ...
_SPIRV_FUNCTION, _SPIRV_FUNCTION_END, _SPIRV_FUNCTION_CALL = 54, 56, 57
_COUNTS = ("fetches", "arithmetic", "math_calls", "loops", "branches", "instructions")


def count_operations(source: str, inlined: bool = False) -> dict:
    """Counts in a shader as WEBGL_debug_shaders gives it: on ANGLE's Vulkan back end (SwiftShader) a SPIR-V
    module written as hex words.  Texture fetches (sample, fetch, gather), arithmetic (negation, + - * /,
    mod, products, dot), GLSL.std.450 calls, loops and conditional branches, and all instructions.

    ``inlined=False``: static counts, each instruction once however often it runs (a function called three
    times counted once).  ``inlined=True``: the entry point's with every function call replaced by the
    callee's own inlined counts (each call once; a loop's body still once, a branch's both sides), the
    nearer measure of the work a pixel does when a function is called more than once.  None for a source
    that is no SPIR-V."""
    words = [int(w, 16) for w in re.findall(r"0x([0-9A-Fa-f]{8})", source)]
    if len(words) < 5 or words[0] != _SPIRV_MAGIC:
        return None
    total = dict.fromkeys(_COUNTS, 0)
    per_function, calls, entry, current = {}, {}, None, None
    at = 5  # the header: magic, version, generator, bound, schema
    while at < len(words):
        length, opcode = words[at] >> 16, words[at] & 0xFFFF
        if length == 0:
            raise ValueError(f"a SPIR-V instruction of no words at word {at}")
        if opcode == _SPIRV_ENTRY_POINT:
            entry = words[at + 2]
        elif opcode == _SPIRV_FUNCTION:  # result type, result id, control, type
            current = words[at + 2]
            per_function[current], calls[current] = dict.fromkeys(_COUNTS, 0), []
        elif opcode == _SPIRV_FUNCTION_CALL and current is not None:  # result type, result id, callee, args
            calls[current].append(words[at + 3])
        counted = [total] + ([per_function[current]] if current is not None else [])
        for counts in counted:
            counts["instructions"] += 1
            if opcode in _SPIRV_FETCHES:
                counts["fetches"] += 1
            elif opcode in _SPIRV_ARITHMETIC:
                counts["arithmetic"] += 1
            elif opcode == _SPIRV_EXT_INST:
                counts["math_calls"] += 1
            elif opcode == _SPIRV_LOOP_MERGE:
                counts["loops"] += 1
            elif opcode == _SPIRV_BRANCH_CONDITIONAL:
                counts["branches"] += 1
        if opcode == _SPIRV_FUNCTION_END:
            current = None
        at += length
    if not inlined:
        return total
    if entry not in per_function:
        raise ValueError("a SPIR-V module without its entry point's function")
    done = {}

    def expand(function, path=()):
        if function in path:
            raise ValueError("a recursive SPIR-V call")
        if function not in done:
            counts = dict(per_function[function])
            for callee in calls[function]:
                for key, value in expand(callee, path + (function,)).items():
                    counts[key] += value
            done[function] = counts
        return done[function]

    return expand(entry)


#: The changes of the cost work one at a time, as variants of the skin material timed in the same rounds
#: (web/check.js benchCost): each row undoes the changes below it.  A Lobe Split of 1e-9 makes the shader
#: evaluate the second lobe, as it did before it skipped a lobe of no weight (a change of ~1e-10 in value).
STEPS = {
    "as before: LUT taps, three half-float maps, both lobes": {
        "defines": {"SKIN_FLOAT_LINEAR": None}, "softened": "separate-half", "uniforms": {"lobeSplit": 1e-9}},
    "+ float32 maps": {"defines": {"SKIN_FLOAT_LINEAR": None}, "softened": "separate",
                       "uniforms": {"lobeSplit": 1e-9}},
    "+ LUTs read by the sampler": {"softened": "separate", "uniforms": {"lobeSplit": 1e-9}},
    "+ the softened normals packed in two maps": {"uniforms": {"lobeSplit": 1e-9}},
}


def run(size=1024, zoom=1.8, rounds=10, frames_per_round=2, assets=None, work=None, bake_size=256, scene=None,
        variants=None) -> dict:
    from evaluation import demo_scene

    reason = web_compare.browser_missing()
    if reason:
        raise RuntimeError(reason)
    assets = Path(assets or demo_scene.assets_dir())
    if scene is None and not (assets / "LeePerrySmith.glb").is_file():
        raise FileNotFoundError(f"the scanned head is not at {assets}: set SKIN_SHADING_ASSETS")
    work = Path(work or tempfile.mkdtemp(prefix="skin_web_cost_"))
    if scene is not None:  # an earlier run's export (its --work folder's scene/): the browser part only
        out = Path(scene)
        scene = json.loads((out / "scene.json").read_text())
    else:
        out = work / "scene"
        scene = web_compare.make_scene(out, "head", size=64, bake_size=bake_size, assets=str(assets), renders=False)
    job = {"call": "benchCost", "args": {"model": "/out/scene.glb", "size": size, "zoom": zoom, "rounds": rounds,
                                         "framesPerRound": frames_per_round, "sun": scene["sun"],
                                         "world": scene["world"], "variants": variants or {}}}
    with web_compare.Server(work / "root", out) as server:
        start = time.perf_counter()
        answer = web_compare.drive(server.url, [job], work / "drive", timeout=600)
        took = time.perf_counter() - start
    result = answer["results"][0]
    for name, source in result["sources"].items():
        if source["translated"]:
            (work / f"{name}.frag").write_text(source["translated"])
    return {"result": result, "renderer": answer["info"]["renderer"], "user_agent": answer["info"]["userAgent"],
            "took_s": took, "work": str(work), "blender": scene["blender"]}


def print_table(run_result) -> float:
    result = run_result["result"]
    times = result["times"]
    base = statistics.median(times["MeshStandardMaterial"])
    n = result["size"]
    print(f"The head at {n}x{n} (RGBA8 target), covering {result['share']:.1%} of it, one sun with its shadow "
          f"(2048^2 map) and a uniform world; {len(times['SkinMaterial'])} frames per material in alternating "
          f"rounds; Chromium {run_result['user_agent'].split('Chrome/')[-1].split(' ')[0]} on "
          f"{run_result['renderer']} (SwiftShader: CPU time)")
    print("| material | fragment shader | median ms | range ms | × MeshStandardMaterial | texture fetches | "
          "arithmetic | GLSL.std.450 calls | loops | SPIR-V instructions |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    ratio = None
    for name, label in (("SkinMaterial", "SkinMaterial (pre-integrated)"),
                        ("MeshStandardMaterial", "MeshStandardMaterial (albedo, normal map)"),
                        ("loader", "the loader's own"),
                        *((name, f"SkinMaterial {name}") for name in times if name not in
                          ("SkinMaterial", "MeshStandardMaterial", "loader"))):
        t = times[name]
        median = statistics.median(t)
        source = result["sources"][name]["translated"] or ""
        static = count_operations(source) or dict.fromkeys(_COUNTS, "?")
        inlined = count_operations(source, inlined=True) or dict.fromkeys(_COUNTS, "?")
        if name == "SkinMaterial":
            ratio = median / base
        both = {key: f"{static[key]} / {inlined[key]}" for key in _COUNTS}
        print(f"| {label} | {result['sources'][name]['type']} | {median:.1f} | {min(t):.1f}–{max(t):.1f} | "
              f"{median / base:.2f} | {both['fetches']} | {both['arithmetic']} | {both['math_calls']} | "
              f"{static['loops']} | {both['instructions']} |")
    print("counts: static / with every function call inlined (a function called three times counted three "
          "times; the instructions inlined are those inside functions)")
    print(f"skin model uniform: {result['model']} (0 = pre-integrated); translated sources in {run_result['work']}; "
          f"browser part {run_result['took_s']:.1f} s")
    return ratio


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.web_cost", description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=1024, help="the canvas (pixels, square), default 1024")
    parser.add_argument("--zoom", type=float, default=1.8, help="the exported camera's zoom, default 1.8")
    parser.add_argument("--rounds", type=int, default=10, help="timed rounds, default 10")
    parser.add_argument("--frames-per-round", type=int, default=2, help="timed frames per material a round")
    parser.add_argument("--assets", type=Path, help="the head's folder (default $SKIN_SHADING_ASSETS)")
    parser.add_argument("--work", type=Path, help="keep the export and the shader sources here")
    parser.add_argument("--scene", type=Path, help="reuse the export an earlier run kept (its --work folder's "
                                                   "scene/) instead of exporting the head again")
    parser.add_argument("--steps", action="store_true",
                        help="also time the skin material with the cost changes undone one at a time (STEPS)")
    args = parser.parse_args(argv)
    try:
        result = run(args.size, args.zoom, args.rounds, args.frames_per_round, args.assets, args.work,
                     scene=args.scene, variants=STEPS if args.steps else None)
    except (RuntimeError, FileNotFoundError) as ex:
        print(f"web_cost: {ex}", file=sys.stderr)
        return 2
    ratio = print_table(result)
    print(f"SkinMaterial / MeshStandardMaterial: {ratio:.2f} (goal <= {GOAL})")
    return 0 if ratio <= GOAL else 1


if __name__ == "__main__":
    sys.exit(main())
