"""Many characters in one run of ``python -m skin_shading bake`` (inputs, objects, the summary, the record,
Ctrl-C), the .blend it saves rendering without the extension, and the memory check."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ENV = {"PYTHONPATH": str(REPO)}


def _run_cli(args, cwd, **kw):
    return subprocess.run([sys.executable, "-m", "skin_shading", "bake", *map(str, args)], cwd=cwd,
                          env={**os.environ, **ENV}, capture_output=True, text=True, timeout=600, **kw)


def _sphere(bpy, name, location=(0, 0, 0), segments=16, rings=8, skin=False):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, location=location)
    obj = bpy.context.active_object
    obj.name = obj.data.name = name
    if skin:
        from skin_shading.blender.surface import MODEL_KEY

        material = bpy.data.materials.new(f"{name} Skin")
        material[MODEL_KEY] = "PRE_INTEGRATED"  # what is_skin reads: a skin material of the extension's
        obj.data.materials.append(material)
    return obj


def _save(bpy, path, *objects):
    """A .blend holding spheres ``objects`` ((name, skin) pairs)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for i, (name, skin) in enumerate(objects):
        _sphere(bpy, name, location=(3 * i, 0, 0), skin=skin)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _summary_rows(stdout):
    """{(input file name, object): result} of the summary table."""
    lines = stdout.splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("input "))
    rows = {}
    for line in lines[start + 2:]:
        if not line.strip() or line.startswith(("wrote the record", "saved ")):
            break
        cells = line.split()
        rows[(Path(cells[0]).name, cells[1])] = line
    return rows


def test_batch_goes_on_past_failures(bpy_module, tmp_path):
    """Four inputs with --all-skin: a broken .blend and one without skin among good ones.  The good ones
    are baked into OUT/<stem>/ (the LUT once a folder), saved as SAVE/<stem>.blend, the run goes on past
    the failures, the summary lists every row, the record every output and failure; exit status 2."""
    bpy = bpy_module
    inputs = tmp_path / "in"
    inputs.mkdir()
    _save(bpy, inputs / "a.blend", ("Head", True), ("Ear", True), ("Prop", False))
    (inputs / "broken.blend").write_bytes(b"BLENDER-v300 not really")
    _save(bpy, inputs / "b.blend", ("Body", True))
    _save(bpy, inputs / "c.blend", ("Rock", False))
    out, saved = tmp_path / "out", tmp_path / "saved"
    out.mkdir()
    saved.mkdir()
    proc = _run_cli([inputs / "a.blend", inputs / "broken.blend", inputs / "b.blend", inputs / "c.blend",
                     "--all-skin", "--out", out, "--size", "32", "--mm-per-unit", "10", "--maps", "curvature,lut",
                     "--record", tmp_path / "record.json", "--save", saved], tmp_path)
    assert proc.returncode == 2, proc.stderr
    rows = _summary_rows(proc.stdout)
    assert set(rows) == {("a.blend", "Head"), ("a.blend", "Ear"), ("broken.blend", "-"), ("b.blend", "Body"),
                         ("c.blend", "-")}, proc.stdout
    for key in (("a.blend", "Head"), ("a.blend", "Ear"), ("b.blend", "Body")):
        assert rows[key].endswith(" ok") and " 1001 " in rows[key], rows[key]
    assert "cannot open broken.blend" in rows[("broken.blend", "-")]
    assert "no mesh with a skin material" in rows[("c.blend", "-")]
    assert "cannot open broken.blend" in proc.stderr
    assert sorted(p.name for p in (out / "a").iterdir()) == [
        "Ear_curvature.exr", "Head_curvature.exr", "skin_lut_ring_256x256.exr", "skin_lut_ring_256x256.json",
        "skin_lut_ring_256x256.png", "skin_lut_ring_256x256.txt"]
    assert (out / "b" / "Body_curvature.exr").is_file() and (out / "b" / "skin_lut_ring_256x256.exr").is_file()
    assert sorted(p.name for p in out.iterdir()) == ["a", "b"]
    assert sorted(p.name for p in saved.iterdir()) == ["a.blend", "b.blend"]
    record = json.loads((tmp_path / "record.json").read_text())
    assert record["interrupted"] is False
    outputs = {(Path(o["input"]).name, o["object"]): o for o in record["outputs"]}
    assert set(outputs) == {("a.blend", "Head"), ("a.blend", "Ear"), ("b.blend", "Body")}
    for key, entry in outputs.items():
        assert entry["tiles"] == [1001] and entry["size"] == 32 and entry["pose"] == "REST"
        assert entry["files"] and all(Path(f).is_file() for f in entry["files"])
        assert entry["curvature_stats"]["p50"] == pytest.approx(0.1, rel=0.15)  # unit spheres at 10 mm per unit
        assert entry["seconds"]["total"] > 0 and entry["saved"] == str(saved / f"{key[0][:-6]}.blend")
    # The LUT once a folder: with the first object (by name) of each input.
    assert any(f.endswith("skin_lut_ring_256x256.exr") for f in outputs[("a.blend", "Ear")]["files"])
    assert not any("skin_lut" in f for f in outputs[("a.blend", "Head")]["files"])
    failures = {Path(f["input"]).name: f["error"] for f in record["failures"]}
    assert set(failures) == {"broken.blend", "c.blend"} and "cannot open" in failures["broken.blend"]


def test_inputs_objects_and_refusals(bpy_module, tmp_path, capsys):
    """Folders and patterns expand to their mesh files; --object repeated; what would collide or overwrite
    is refused before anything runs (nothing written)."""
    from skin_shading.blender import bake_cli

    bpy = bpy_module
    chars = tmp_path / "chars"
    chars.mkdir()
    _save(bpy, chars / "one.blend", ("Head", False), ("Hand", False), ("Foot", False))
    _save(bpy, chars / "two.blend", ("Head", False))
    (chars / "notes.txt").write_text("not a mesh")
    assert "OUT/<input stem>/" in " ".join(bake_cli.build_parser().format_help().split())  # said in --help
    found = bake_cli.expand_inputs([str(chars), str(chars / "*.blend"), str(tmp_path / "none*.glb")])
    assert [(Path(i.label).name, i.error) for i in found[:2]] == [("one.blend", None), ("two.blend", None)]
    assert len(found) == 3 and "no .blend" in found[2].error and "match" in found[2].error
    out = tmp_path / "out"
    out.mkdir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "one.blend").write_bytes((chars / "one.blend").read_bytes())
    (tmp_path / "record.json").write_text("{}")
    for args, message in (
            ([chars, "--save", tmp_path / "all.blend"], "takes a folder"),
            ([chars / "one.blend", other / "one.blend"], "would both write to"),
            ([chars / "one.blend", "--record", tmp_path / "record.json"], "would overwrite"),
            ([chars / "one.blend", "--out", tmp_path / "nowhere"], "does not exist")):
        args = [str(a) for a in args]
        if "--out" not in args:
            args += ["--out", str(out)]
        assert bake_cli.main(args) == 2, args
        assert message in capsys.readouterr().err, args
    assert list(out.iterdir()) == []
    # Several objects of one file, one of them missing: the others are baked.
    code = bake_cli.main([str(chars / "one.blend"), "--object", "Head", "--object", "Nobody", "--object", "Foot",
                          "--out", str(out), "--size", "16", "--maps", "curvature", "--mm-per-unit", "10"])
    printed = capsys.readouterr()
    assert code == 2 and "no object named 'Nobody'" in printed.err
    assert sorted(p.name for p in out.iterdir()) == ["Foot_curvature.exr", "Head_curvature.exr"]


def _writes_then(interrupt_on, monkeypatch):
    """Make core.imagefile.write_image raise KeyboardInterrupt (Ctrl-C) before writing ``interrupt_on``."""
    from skin_shading.core import imagefile

    write = imagefile.write_image

    def writing(path, *args, **kw):
        if Path(path).name == interrupt_on:
            raise KeyboardInterrupt
        return write(path, *args, **kw)

    monkeypatch.setattr(imagefile, "write_image", writing)


def test_ctrl_c_while_writing_leaves_nothing_of_that_bake(bpy_module, tmp_path, capsys, monkeypatch):
    """Ctrl-C while the second object's files are being written: the run stops at once (exit 130), its
    files written so far are taken back (no temporaries left), the first object's are kept; the summary
    and the record say what was done."""
    from skin_shading.blender import bake_cli

    bpy = bpy_module
    blend = _save(bpy, tmp_path / "pair.blend", ("Alpha", False), ("Beta", False), ("Gamma", False))
    out = tmp_path / "out"
    out.mkdir()
    _writes_then("Beta_curvature.png", monkeypatch)  # Beta_curvature.exr is written first
    code = bake_cli.main([str(blend), "--object", "Alpha", "--object", "Beta", "--object", "Gamma",
                          "--out", str(out), "--size", "16", "--maps", "curvature", "--formats", "exr,png",
                          "--mm-per-unit", "10", "--record", str(tmp_path / "record.json")])
    printed = capsys.readouterr()
    assert code == 130
    assert sorted(p.name for p in out.iterdir()) == ["Alpha_curvature.exr", "Alpha_curvature.png"]
    assert "interrupted (Ctrl-C) while baking 'Beta'" in printed.err
    rows = _summary_rows(printed.out)
    assert rows[("pair.blend", "Alpha")].endswith(" ok") and "interrupted" in rows[("pair.blend", "Beta")]
    assert ("pair.blend", "Gamma") not in rows  # not started
    record = json.loads((tmp_path / "record.json").read_text())
    assert record["interrupted"] is True and [o["object"] for o in record["outputs"]] == ["Alpha"]
    assert [f["object"] for f in record["failures"]] == ["Beta"]


def test_sigint_stops_the_run(bpy_module, tmp_path):
    """A real SIGINT to the command while it bakes: exit status 130, the summary printed, every object
    either all its files (ok in the summary) or none, no temporaries."""
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for i, name in enumerate(("First", "Second", "Third")):
        _sphere(bpy, name, location=(3 * i, 0, 0), segments=96, rings=48)
    blend = tmp_path / "three.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = tmp_path / "out"
    out.mkdir()
    args = [blend, "--object", "First", "--object", "Second", "--object", "Third", "--out", out, "--size", "512",
            "--maps", "curvature,thickness", "--formats", "exr,png", "--mm-per-unit", "10"]
    proc = subprocess.Popen([sys.executable, "-m", "skin_shading", "bake", *map(str, args)], cwd=tmp_path,
                            env={**os.environ, **ENV}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "'Second' ==" in line:
                proc.send_signal(signal.SIGINT)
                break
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        proc.kill() if proc.poll() is None else None
    stdout = "".join(lines) + stdout
    assert proc.returncode == 130, stderr[-3000:]
    assert "interrupted (Ctrl-C)" in stderr and "Traceback" not in stderr
    rows = _summary_rows(stdout)
    assert rows[("three.blend", "First")].endswith(" ok")
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".") or ".tmp" in n], names
    for obj in ("First", "Second", "Third"):
        files = [n for n in names if n.startswith(f"{obj}_")]
        ok = (("three.blend", obj) in rows) and rows[("three.blend", obj)].endswith(" ok")
        assert files == ([f"{obj}_curvature.exr", f"{obj}_curvature.png", f"{obj}_thickness.exr"] if ok else []), \
            (obj, names, stdout[-2000:])


# --- the .blend saved with --apply renders without the extension -----------------------------------

#: Opens the saved file in a fresh process where the extension was never imported nor registered, with
#: scripts not trusted (as on a render farm), and reports what the file needs and what it renders.
FARM = textwrap.dedent("""
    import json, os, sys
    import bpy
    blend, frame = sys.argv[1], sys.argv[2]
    bpy.ops.wm.open_mainfile(filepath=blend, use_scripts=False)
    assert not [m for m in sys.modules if "skin_shading" in m]
    report = {"handlers": [f"{name}: {h.__module__}.{h.__name__}" for name in dir(bpy.app.handlers)
                           if not name.startswith("_") and isinstance(getattr(bpy.app.handlers, name), list)
                           for h in getattr(bpy.app.handlers, name)]}
    trees = [m.node_tree for m in bpy.data.materials if m.node_tree] + list(bpy.data.node_groups)
    report["custom_nodes"] = [f"{t.name}: {n.bl_idname}" for t in trees for n in t.nodes
                              if n.type == "CUSTOM" or not hasattr(bpy.types, n.bl_idname)]
    report["python_drivers"] = [f"{t.name}: {d.data_path} {d.driver.expression!r}" for t in trees
                                if t.animation_data for d in t.animation_data.drivers
                                if d.driver.type == "SCRIPTED" and not d.driver.is_simple_expression]
    report["driver_count"] = sum(len(t.animation_data.drivers) for t in trees if t.animation_data)
    used = {n.image for t in trees for n in t.nodes if getattr(n, "image", None) is not None}
    report["images"] = {i.name: {"packed": i.packed_file is not None, "source": i.source,
                                 "file": bool(i.filepath) and os.path.isfile(bpy.path.abspath(i.filepath)),
                                 "size": list(i.size)} for i in used}
    scene = bpy.context.scene
    scene.render.filepath = frame
    bpy.ops.render.render(write_still=True)
    print("REPORT " + json.dumps(report))
    os._exit(0)
""")


# The frame the farm must render: the same bake and material made with the extension, in a fresh
# process as the farm's is: rendered in the test's own process, after other files' tests on the same
# worker, it once differed from the farm's frame by up to 0.77 in 6 % of the pixels on Blender 4.2.23
# in CI, which the file run alone never reproduced (state from earlier tests, not the saved file).
WITH_EXTENSION = textwrap.dedent("""
    import os, sys
    import bpy
    from skin_shading.blender import bake, render
    from skin_shading.blender.material import apply_skin_material
    blend, frame = sys.argv[1], sys.argv[2]
    bpy.ops.wm.open_mainfile(filepath=blend)
    obj = bpy.data.objects["Skin"]
    bake.bake(obj, bake.bake_settings_for(obj, size=64, maps=("curvature", "normals", "thickness"),
                                          mm_per_unit=50.0), bpy.context.scene)
    apply_skin_material(obj, "AUTO", scene=bpy.context.scene)
    bpy.context.scene.render.filepath = frame
    bpy.ops.render.render(write_still=True)
    os._exit(0)
""")


def _render_with_extension(blend, frame, cwd):
    script = cwd / "with_extension.py"
    script.write_text(WITH_EXTENSION)
    proc = subprocess.run([sys.executable, str(script), str(blend), str(frame)], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env={**os.environ, **ENV})
    assert proc.returncode == 0, proc.stderr[-3000:]


def _load_frame(bpy, path):
    image = bpy.data.images.load(str(path), check_existing=False)
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    return pixels.reshape(height, width, 4)


def _farm_render(blend, frame, cwd):
    script = cwd / "farm.py"
    script.write_text(FARM)
    proc = subprocess.run([sys.executable, str(script), str(blend), str(frame)], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("REPORT "))[7:])


def _skin_scene(bpy):
    """A skin-to-be sphere with a bumpy normal map, a camera on it, a sun; tiny EEVEE frames."""
    from skin_shading.blender import render

    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = _sphere(bpy, "Skin", segments=32, rings=16)
    obj.scale = (1.0, 0.6, 1.6)  # an ellipsoid: its curvature varies, so the material reads the curvature map
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("Skin Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.8, 0.5, 0.4, 1.0)
    rng = np.random.default_rng(3)
    slopes = rng.normal(0.0, 0.3, (64, 64, 2))
    normals = np.dstack([slopes, np.ones((64, 64))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    rgba = np.ones((64, 64, 4), dtype=np.float32)
    rgba[..., :3] = normals * 0.5 + 0.5
    image = bpy.data.images.new("bumps", 64, 64, float_buffer=True)
    image.colorspace_settings.is_data = True
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    obj.data.materials.append(material)
    bpy.ops.object.camera_add(location=(0, -4, 0), rotation=(np.pi / 2, 0, 0))
    bpy.context.scene.camera = bpy.context.active_object
    bpy.ops.object.light_add(type="SUN", rotation=(np.pi / 3, 0, -np.pi / 6))
    bpy.context.active_object.data.energy = 3.0
    render.configure_eevee(bpy.context.scene, 128, 128, samples=1)
    return obj


def test_saved_blend_renders_without_the_extension(bpy_module, tmp_path):
    """``--apply --save``: the .blend opened where the extension is not installed (scripts not trusted)
    needs none of it (no handlers, no custom nodes, no Python drivers, every image packed) and renders the
    frame the extension renders: not the missing-texture magenta, not black."""
    bpy = bpy_module
    _skin_scene(bpy)
    source = tmp_path / "source.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(source), copy=True)
    out = tmp_path / "out"
    out.mkdir()
    saved = tmp_path / "farm.blend"
    options = ["--size", "64", "--maps", "curvature,normals,thickness", "--mm-per-unit", "50"]
    proc = _run_cli([source, "--object", "Skin", "--out", out, *options, "--apply", "--save", saved], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for effect in ("pre integrated", "channel normals", "curvature texture"):  # the frame reads the baked maps
        assert f"on  {effect}:" in proc.stdout, proc.stdout
    report = _farm_render(saved, tmp_path / "farm.exr", tmp_path)
    assert report["handlers"] == [] or not any("skin" in h for h in report["handlers"]), report["handlers"]
    assert report["custom_nodes"] == [] and report["python_drivers"] == [], report
    assert report["driver_count"] > 0  # the light's drivers: simple expressions, evaluated without Python
    for name, info in report["images"].items():
        assert info["packed"] or (info["source"] == "FILE" and info["file"]), (name, info)

    assert any("Curvature" in name for name in report["images"]) and any("Normal R" in n for n in report["images"])
    _render_with_extension(source, tmp_path / "expected.exr", tmp_path)
    pixels, expected = (_load_frame(bpy, tmp_path / name) for name in ("farm.exr", "expected.exr"))
    centre = pixels[64, 64, :3]
    assert centre[0] > 0.05, centre  # lit skin, not black
    assert not (centre[0] > 0.8 and centre[1] < 0.2 and centre[2] > 0.8), centre  # not magenta
    np.testing.assert_allclose(pixels[..., :3], expected[..., :3], atol=0.02)


# --- the memory check ----------------------------------------------------------------------------


def test_estimate_grows_with_every_input():
    from skin_shading.core import budget

    base = dict(triangles=100_000, vertices=50_000, size=2048, tiles=1, maps=("curvature", "normals"),
                normal_size=2048)
    reference = budget.estimate(**base).total
    assert reference > 0
    for key, values in (("triangles", [0, 1000, 10**6, 10**7]), ("vertices", [0, 10**5, 10**7]),
                        ("size", [16, 512, 4096, 8192]), ("tiles", [1, 2, 8, 40]),
                        ("normal_size", [None, 256, 4096, (8192, 4096)])):
        totals = [budget.estimate(**{**base, key: v}).total for v in values]
        assert totals == sorted(totals), (key, totals)
    maps = [("curvature",), ("curvature", "thickness"), ("curvature", "thickness", "curvature_direction"),
            ("curvature", "thickness", "curvature_direction", "normals")]
    totals = [budget.estimate(**{**base, "maps": m}).total for m in maps]
    assert totals == sorted(totals)
    # Large enough inputs dominate: 10x the triangles, or 4x the texels, cost more.
    assert budget.estimate(**{**base, "triangles": 10**7, "vertices": 5 * 10**6}).total > 5 * reference
    assert budget.estimate(**{**base, "size": 8192}).total > 3 * reference
    # Tiles are baked one at a time: each adds what is kept across tiles (the normals' raster, the
    # thickness statistics), so many tiles, not a few, double the estimate.
    assert budget.estimate(**{**base, "tiles": 40}).total > 2 * reference
    assert budget.estimate(**{**base, "normal_size": 8192}).total > 3 * reference


def test_refusal_names_the_estimate_and_a_size_that_fits():
    from skin_shading.core import budget

    est = budget.estimate(1_697_664, 852_272, 8192, tiles=4, maps=("curvature", "thickness"))
    message = budget.refusal(est, 4_000_000_000)
    assert message.startswith(f"this bake needs about {budget.format_bytes(est.total)} (1.7M triangles, 8192² x 4 "
                              "tiles, curvature, thickness) but 4.0 GB is available: bake at ")
    size = int(message.split("bake at ")[1].split()[0].rstrip(","))
    assert budget.estimate(1_697_664, 852_272, size, tiles=4, maps=("curvature", "thickness")).total <= 4.0e9
    assert budget.estimate(1_697_664, 852_272, 2 * size, tiles=4, maps=("curvature", "thickness")).total > 4.0e9
    assert budget.refusal(est, None) is None and budget.refusal(est, est.total) is None
    huge = budget.estimate(50_000_000, 25_000_000, 1024, maps=("curvature",))
    assert "the mesh alone needs" in budget.refusal(huge, 8 * 10**9)


def test_available_memory_is_read(monkeypatch):
    from skin_shading.core import budget

    available = budget.available_bytes()
    assert available is None or available > 2**20
    def no_proc(*args, **kw):
        raise OSError("no /proc/meminfo")

    monkeypatch.setattr(budget, "open", no_proc, raising=False)
    fallback = budget.available_bytes()  # os.sysconf's free pages, where there are
    assert fallback is None or fallback > 0


def test_the_estimate_reads_a_udim_normal_maps_largest_tile(bpy_module, tmp_path):
    """A ``<UDIM>`` normal-map path is estimated from its tiles' files (the largest: tiles are softened
    one at a time), not refused by OpenImageIO as a file name and so left out of the estimate (which
    then had no normals at all); a path whose tiles are all missing gives None (the bake reports it)."""
    from skin_shading.blender import bake, images, memory
    from skin_shading.core import imagefile

    images.expose_openimageio()
    for number, size in ((1001, 16), (1002, 48), (1011, 32)):
        imagefile.write_image(tmp_path / f"normal.{number}.exr", np.full((size, size, 3), 0.5, np.float32))
    settings = bake.BakeSettings(size=64, maps=("normals",), normal_map_path=str(tmp_path / "normal.<UDIM>.exr"))
    assert memory.normal_size(None, settings) == (48, 48)
    missing = bake.BakeSettings(size=64, maps=("normals",), normal_map_path=str(tmp_path / "other.<UDIM>.exr"))
    assert memory.normal_size(None, missing) is None


def test_a_bake_too_big_for_the_memory_is_refused(bpy_module, tmp_path, monkeypatch):
    """With little memory available the bake is refused before it starts (the estimate and a size that
    fits in the message), the file and the folder unchanged; with the memory unknown it runs, with a note."""
    from skin_shading.blender import bake
    from skin_shading.core import budget
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = _sphere(bpy, "Ball", segments=32, rings=16)
    settings = bake.BakeSettings(size=4096, maps=("curvature", "thickness"), mm_per_unit=10.0, out_dir=str(tmp_path))
    obj.data.calc_loop_triangles()
    needed = budget.estimate(len(obj.data.loop_triangles), len(obj.data.vertices), 4096, maps=settings.maps).total
    monkeypatch.setattr(budget, "available_bytes", lambda: needed // 3)
    datablocks = sorted(i.name for i in bpy.data.images), sorted(m.name for m in bpy.data.meshes)
    with pytest.raises(SkinShadingError) as info:
        bake.bake(obj, settings, bpy.context.scene)
    message = str(info.value)
    assert "this bake needs about" in message and "4096²" in message and "bake at 2048" in message, message
    assert budget.format_bytes(needed // 3) + " is available" in message
    assert (sorted(i.name for i in bpy.data.images), sorted(m.name for m in bpy.data.meshes)) == datablocks
    assert bake.BAKE_KEY not in obj and "skin_curvature" not in obj.data.attributes
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(budget, "available_bytes", lambda: None)
    result = bake.bake(obj, bake.BakeSettings(size=32, maps=("curvature",), mm_per_unit=10.0), bpy.context.scene)
    assert any("available memory unknown" in note for note in result.notes)
