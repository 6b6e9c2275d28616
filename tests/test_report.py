"""The accuracy report on reduced settings, so that it cannot rot (its figures are not asserted).  Its
section on the scanned head is tested with the texture-space study (tests/test_texture_truth.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_bench_report_quick(bpy_module, tmp_path):
    out = tmp_path / "docs"
    # The head's study has its own quick run (tests/test_texture_truth.py); here it is left out.
    proc = subprocess.run([sys.executable, "-m", "skin_shading", "bench", "report", "--quick", "--no-head",
                           "--out", str(out)],
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = (out / "report.md").read_text()
    assert "| look | frame time / Lambert, median (min-max) |" in report and "pre integrated ring" in report
    for name in ("error_vs_time.png", "frame_ground_truth.png", "frame_wrap.png", "diff_pre_integrated_ring.png",
                 "lut_ring.png", "lut_sphere.png"):
        assert (out / name).stat().st_size > 100, name
    for name in ("frame_eevee_principled_subsurface.png", "frame_cycles_random_walk_skin.png"):
        assert (out / name).stat().st_size > 100, name
    # Every look has a row, with finite numbers: ours, shadow scattering off, EEVEE's and Cycles' subsurface.
    for look in ("pre integrated ring", "pre integrated no shadow scatter", "eevee principled subsurface",
                 "cycles random walk skin"):
        rows = [line for line in report.splitlines() if line.startswith(f"| {look} |") or
                line.startswith(f"| {look} (")]
        assert rows and "nan" not in rows[0], look
    assert "RMSE, noise-free" in report  # the Cycles convergence table
    assert "Scanned head: not measured, left out (--no-head)." in report
    # The transmission section: the slab check within its tolerance, and its frame-time rows.
    section = report[report.index("## Light through thin parts"):]
    check = next(line for line in section.splitlines() if line.startswith("| 3 |")).split("|")
    assert float(check[4]) <= float(check[5]), check  # max error <= tolerance
    assert float(check[6]) < 1e-4, check  # forced off: black
    for look in ("Lambert (Diffuse BSDF)", "skin, transmission forced off", "skin, transmission forced on"):
        row = next(line for line in section.splitlines() if line.startswith(f"| {look} |"))
        assert "nan" not in row, row
    # The LUT samplings' table: a row per sampling with its frame error, and the goal's line.
    section = report[report.index("## Cheaper shading"):]
    for sampling in ("bilinear4", "linear", "shared_gb", "analytic"):
        row = next(line for line in section.splitlines() if line.startswith(f"| skin {sampling} ("))
        assert "nan" not in row and " / " in row, row
    assert "Goal: the default look's shading at most 1.5x" in section


def test_per_light_rows_cancel_each_materials_fixed_cost():
    """``bench_shading.per_light_rows`` on frames built as fixed + lights x per-light cost (each material its own
    fixed cost, drifting round by round): the per-light cost comes back exactly, and the ratios are to the
    Principled BSDF's, the shading ones less the forward floor's per-light cost.  Fails dividing by the light
    count instead of the lights added, or with the conditions swapped."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evaluation.bench_shading import per_light_rows

    fixed = {"floor": 5.0, "Principled": 6.0, "skin": 4.0}
    cost = {"floor": 0.5, "Principled": 1.5, "skin": 2.5}
    drift = (0.0, 0.7, -0.3)
    cpu = {count: {m: [fixed[m] + d + count * cost[m] for d in drift] for m in fixed} for count in (1, 4)}
    rows = {row["material"]: row for row in per_light_rows(cpu, 4, "Principled", "floor")}
    for material, row in rows.items():
        assert all(abs(v - cost[material]) < 1e-12 for v in row["per_light_s"]), row
    assert all(abs(v - 2.5 / 1.5) < 1e-12 for v in rows["skin"]["ratio"])
    assert all(abs(v - 2.0 / 1.0) < 1e-12 for v in rows["skin"]["shading_ratio"])
    assert all(abs(v) < 1e-12 for v in rows["floor"]["shading_ratio"])
    assert rows["skin"]["frame_4_s"] == cpu[4]["skin"]


def test_node_cost_rows_recover_the_cost_of_one_node():
    """``bench_shading.node_cost_rows`` on frames built as the floor's (drifting round by round) plus units x a
    cost per unit: the cost per unit comes back exactly, in ms, and the floor itself has no row.  Fails
    dividing by the wrong count or subtracting the floor of another round."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evaluation.bench_shading import node_cost_rows

    floor = [7.0, 7.9, 6.6]
    per_unit_s = {"400 Math": 0.004, "400 Vector Math": 0.012, "100 Closest lookups": 0.010}
    units = {"400 Math": 400, "400 Vector Math": 400, "100 Closest lookups": 100}
    cpu = {"floor": floor, **{name: [f + units[name] * per_unit_s[name] for f in floor] for name in units}}
    rows = {row["material"]: row for row in node_cost_rows(cpu, "floor", units)}
    assert set(rows) == set(units)
    for name, row in rows.items():
        assert all(abs(v - 1000.0 * per_unit_s[name]) < 1e-9 for v in row["ms_per_unit"]), row
        assert all(abs(v - units[name] * per_unit_s[name]) < 1e-9 for v in row["over_floor_s"]), row


def test_compiled_nodes_count_what_the_eevee_output_depends_on(bpy_module):
    """``bench_shading.compiled_nodes``: a group instanced twice counts twice, only for the output that is used;
    nodes that reach no output (a group's unused output, a dangling node) are not counted, nor is a Cycles-only
    output's tree.  Fails counting every node (``count_nodes``) or each group once."""
    bpy = bpy_module
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evaluation.bench_shading import compiled_nodes, count_nodes

    inner = bpy.data.node_groups.new("compiled count test", "ShaderNodeTree")
    inner.interface.new_socket("Value", in_out="INPUT", socket_type="NodeSocketFloat")
    inner.interface.new_socket("Used", in_out="OUTPUT", socket_type="NodeSocketFloat")
    inner.interface.new_socket("Unused", in_out="OUTPUT", socket_type="NodeSocketVector")
    group_in, group_out = inner.nodes.new("NodeGroupInput"), inner.nodes.new("NodeGroupOutput")
    first, second = inner.nodes.new("ShaderNodeMath"), inner.nodes.new("ShaderNodeMath")
    inner.links.new(group_in.outputs["Value"], first.inputs[0])
    inner.links.new(first.outputs[0], second.inputs[0])
    inner.links.new(second.outputs[0], group_out.inputs["Used"])
    unused = inner.nodes.new("ShaderNodeVectorMath")
    inner.links.new(unused.outputs[0], group_out.inputs["Unused"])

    material = bpy.data.materials.new("compiled count test")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    instances = [tree.nodes.new("ShaderNodeGroup") for _ in range(2)]
    add = tree.nodes.new("ShaderNodeMath")
    for index, node in enumerate(instances):
        node.node_tree = inner
        tree.links.new(node.outputs["Used"], add.inputs[index])
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(add.outputs[0], emission.inputs["Strength"])
    eevee = tree.nodes.new("ShaderNodeOutputMaterial")
    eevee.target = "EEVEE"
    tree.links.new(emission.outputs[0], eevee.inputs["Surface"])
    tree.nodes.new("ShaderNodeVectorMath")  # dangling
    cycles = tree.nodes.new("ShaderNodeOutputMaterial")
    cycles.target = "CYCLES"
    tree.links.new(tree.nodes.new("ShaderNodeBsdfDiffuse").outputs[0], cycles.inputs["Surface"])

    assert dict(compiled_nodes(material)) == {"math": 5, "closures": 1}
    assert count_nodes(tree)["vector math"] == 3  # the counter of every node sees them all
