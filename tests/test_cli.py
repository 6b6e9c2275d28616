"""`python -m skin_shading`: the numpy-only commands work without bpy; the demo hook; the commands that
forward to the repository's evaluation/ package, and the product never importing it."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest
from conftest import require

from skin_shading import cli

REPO = Path(__file__).resolve().parents[1]

# Runs `python -m skin_shading ARGS` with bpy made unimportable.
NO_BPY = (
    "import runpy, sys; sys.modules['bpy'] = None; sys.argv = ['skin_shading'] + sys.argv[1:]; "
    "runpy.run_module('skin_shading', run_name='__main__', alter_sys=True)"
)


def _run_without_bpy(*args, cwd=REPO, root=REPO):
    """``python -m skin_shading ARGS`` without bpy, with ``root`` (the folder holding skin_shading/) on
    PYTHONPATH."""
    return subprocess.run(
        [sys.executable, "-c", NO_BPY, *args],
        check=False,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
    )


def test_lut_without_bpy(tmp_path):
    require("OpenImageIO")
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
    monkeypatch.setitem(sys.modules, "evaluation.demo", None)
    assert cli.main(["demo", "--size", "64"]) == 2
    err = capsys.readouterr().err
    assert "demo" in err and "evaluation/ package" in err and "clone" in err


def test_demo_hook_passes_the_words_on(monkeypatch):
    import types

    seen = {}
    fake = types.ModuleType("evaluation.demo")
    fake.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(sys.modules, "evaluation.demo", fake)
    assert cli.main(["demo", "--subject", "sphere", "--help"]) == 0
    assert seen["argv"] == ["--subject", "sphere", "--help"]


# --- the evaluation package: beside skin_shading/, reached only through these commands ----------

#: Every command whose code is in evaluation/ (arguments that parse; none gets as far as running).
EVALUATION_COMMANDS = (
    ["bench", "lut", "--sizes", "8"],
    ["bench", "bake", "--triangles", "1000"],
    ["bench", "render", "--size", "32"],
    ["bench", "report", "--quick"],
    ["bench", "material"],
    ["demo", "--help"],
)


def test_evaluation_commands_without_the_evaluation_package(tmp_path):
    """An installed extension has skin_shading/ but no evaluation/: each evaluation command prints one
    clear ``error:`` line (where the code lives, run it from a clone) and exits with status 2."""
    shutil.copytree(REPO / "skin_shading", tmp_path / "skin_shading", ignore=shutil.ignore_patterns("__pycache__"))
    for args in EVALUATION_COMMANDS:
        result = _run_without_bpy(*args, cwd=tmp_path, root=tmp_path)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2, (args, result.stderr)
        assert len(lines) == 1 and "Traceback" not in result.stderr, (args, result.stderr)
        line = lines[0]
        assert line.startswith(f"python -m skin_shading {args[0]}: error: "), line
        assert "evaluation/ package" in line and "clone of the repository" in line, line
        assert " ".join(args[:2] if args[0] == "bench" else args[:1]) in line, line


def test_evaluation_commands_from_the_repository_need_bpy_where_they_did():
    """From the clone the package is found: ``demo`` says it needs bpy; ``bench lut`` (numpy only) gets as far
    as its own option check."""
    result = _run_without_bpy("demo", "--help")
    assert result.returncode == 2 and "needs Blender's bpy module" in result.stderr, result.stderr
    result = _run_without_bpy("bench", "lut", "--sizes", "100000")
    assert result.returncode == 2 and "between 2 and 4096" in result.stderr, result.stderr


def _imports(path: Path):
    """(line, absolute module name) of every import statement in ``path`` (relative ones left out)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            yield from ((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module


def test_the_product_never_imports_evaluation():
    """Nothing shipped (skin_shading/, node_groups/) imports evaluation: it is not in the zip.  The cli
    reaches it only by name, inside the command (``importlib``, with the clear error when it is absent)."""
    shipped = sorted((REPO / "skin_shading").rglob("*.py")) + sorted((REPO / "node_groups").rglob("*.py"))
    offenders = [f"{path.relative_to(REPO)}:{line}: {name}" for path in shipped for line, name in _imports(path)
                 if name.split(".")[0] == "evaluation"]
    assert shipped and offenders == []


def test_evaluation_imports_the_product_absolutely():
    """evaluation/ modules import the product as ``skin_shading...`` and each other relatively: no
    leftover ``..core`` / ``..blender`` import from their old place."""
    leftovers = []
    for path in sorted((REPO / "evaluation").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level > 1:
                leftovers.append(f"{path.name}:{node.lineno}")
    assert leftovers == []
