"""`python -m skin_shading`: the numpy-only commands work without bpy; the demo hook."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest

from skin_shading import cli

REPO = Path(__file__).resolve().parents[1]

# Runs `python -m skin_shading ARGS` with bpy made unimportable.
NO_BPY = (
    "import runpy, sys; sys.modules['bpy'] = None; sys.argv = ['skin_shading'] + sys.argv[1:]; "
    "runpy.run_module('skin_shading', run_name='__main__', alter_sys=True)"
)


def _run_without_bpy(*args, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-c", NO_BPY, *args],
        check=False,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
    )


def test_lut_without_bpy(tmp_path):
    pytest.importorskip("OpenImageIO")
    result = _run_without_bpy("lut", "--out", str(tmp_path), "--size", "8", "--model", "sphere")
    assert result.returncode == 0, result.stderr
    assert "skin_lut_sphere_8x8.exr" in result.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "skin_lut_sphere_8x8.exr",
        "skin_lut_sphere_8x8.json",
        "skin_lut_sphere_8x8.png",
    ]
    again = _run_without_bpy("lut", "--out", str(tmp_path), "--size", "8", "--model", "sphere")
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr


def test_bench_lut_without_bpy_smoke():
    result = _run_without_bpy(
        "bench", "lut", "--sizes", "16", "--repeats", "1", "--baseline-samples", "21,201", "--baseline-sizes", "16",
        "--slow-repeats", "1",
    )
    assert result.returncode in (0, 1), result.stderr
    out = result.stdout
    for text in ("generate", "baseline, 21 samples", "baseline, 201 samples", "pre_integrated (reference)",
                 "x fair baseline", "vs 201 samples"):
        assert text in out, text
    assert "extrapolated" not in out  # every baseline row is computed


def test_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["lut", "--size", "abc"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2
    assert cli.main(["lut", "--size", "1", "--out", str(REPO)]) == 2  # LutAxes refuses 1x1
    assert "at least 2" in capsys.readouterr().err


def test_demo_hook_without_the_module(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "skin_shading.blender.demo", None)
    assert cli.main(["demo", "--size", "64"]) == 2
    assert "demo" in capsys.readouterr().err


def test_demo_hook_passes_the_words_on(monkeypatch):
    import types

    seen = {}
    fake = types.ModuleType("skin_shading.blender.demo")
    fake.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(sys.modules, "skin_shading.blender", types.ModuleType("skin_shading.blender"))
    monkeypatch.setitem(sys.modules, "skin_shading.blender.demo", fake)
    assert cli.main(["demo", "--subject", "sphere", "--help"]) == 0
    assert seen["argv"] == ["--subject", "sphere", "--help"]
