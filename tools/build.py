"""Build the per-platform extension zips of the Skin Shading add-on.

Usage::

    python tools/build.py [--out dist] [--python PY]

Standard library only.  Steps:

1. Download the wheels listed in ``blender_manifest.toml`` into ``wheels/`` (git-ignored) with the
   pip of ``--python``; files already there are reused.
2. Stage ``build/stage/``: the *contents* of ``skin_shading/`` (so ``__init__.py`` is at the zip
   root), ``node_groups/``, ``luts/``, ``blender_manifest.toml``, the listed wheels and a LICENSE
   if the repository has one; no ``__pycache__`` or ``*.pyc``.
3. Run Blender's own ``blender_ext.py`` (shipped in the ``bpy`` wheel installed for ``--python``):
   ``validate`` with the tag list checked, then ``build --split-platforms``.
4. Check each zip (add-on files at the root, no numpy, no OpenImageIO, no evaluation code: no file
   named like a module of the repository's ``evaluation/`` package and no ``import evaluation``) and
   print its path and size.

``--python`` (default: the interpreter running this script) must have ``bpy`` installed; it runs
``pip download`` and ``blender_ext.py``.
"""

from __future__ import annotations

import argparse
import ast
import fnmatch
import functools
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE_DIR = ROOT / "skin_shading"
MANIFEST = ROOT / "blender_manifest.toml"
WHEELS_DIR = ROOT / "wheels"
STAGE_DIR = ROOT / "build" / "stage"
DATA_DIRS = ("node_groups", "luts")
LICENSE_NAMES = ("LICENSE", "LICENSE.txt", "LICENSE.md", "COPYING")
IGNORE_PATTERNS = ("__pycache__", "*.pyc", "*.pyo", ".*", "*.blend[1-9]")
# Blender ships these; a zip holding either is broken (two copies on sys.path).
FORBIDDEN_IN_ZIP = ("numpy", "openimageio", "pyopencolorio")
# The repository's evaluation code (benchmarks, ground truth, studies, the demo): never shipped.
EVALUATION_DIR = ROOT / "evaluation"


class BuildError(RuntimeError):
    """A build step failed; the message says which and why."""


def _run(cmd: list[str], what: str, cwd: Path | None = None) -> str:
    """Run ``cmd``, return its stdout + stderr, raise BuildError on a non-zero exit."""
    shown = [str(c) if "\n" not in str(c) else "'...'" for c in cmd]
    print("+ " + " ".join(shown), flush=True)
    try:
        proc = subprocess.run(
            [str(c) for c in cmd], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
    except OSError as ex:
        raise BuildError(f"{what}: cannot run {cmd[0]}: {ex}") from ex
    if proc.returncode != 0:
        raise BuildError(f"{what} failed (exit code {proc.returncode}):\n{proc.stdout.rstrip()}")
    return proc.stdout


def read_manifest(path: Path = MANIFEST) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as ex:
        raise BuildError(f"manifest not found: {path}") from ex
    except tomllib.TOMLDecodeError as ex:
        raise BuildError(f"manifest {path} is not valid TOML: {ex}") from ex


# --------------------------------------------------------------------------------------------
# Blender's tools, found in the bpy wheel of the given interpreter


def site_packages(python: str) -> list[Path]:
    """The site-packages folders of ``python`` (without importing bpy, which is slow)."""
    code = (
        "import site, sysconfig\n"
        "paths = [sysconfig.get_paths()['purelib'], sysconfig.get_paths()['platlib']]\n"
        "paths += site.getsitepackages()\n"
        "paths += [site.getusersitepackages()]\n"
        "print('\\n'.join(paths))\n"
    )
    out = _run([python, "-c", code], f"locating the site-packages of {python}")
    seen: list[Path] = []
    for line in out.splitlines():
        p = Path(line.strip())
        if line.strip() and p.is_dir() and p not in seen:
            seen.append(p)
    return seen


@functools.cache
def find_blender_tools(python: str) -> tuple[Path, Path | None]:
    """Return (blender_ext.py, tags.py or None) from the bpy wheel installed for ``python``."""
    for sp in site_packages(python):
        for version_dir in sorted((sp / "bpy").glob("[0-9]*.[0-9]*"), reverse=True):
            scripts = version_dir / "scripts"
            ext = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
            if ext.is_file():
                tags = scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py"
                return ext, (tags if tags.is_file() else None)
    raise BuildError(
        f"blender_ext.py not found: is bpy installed for {python}? "
        "(looked for <site-packages>/bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py; "
        "run `./run setup`, or pass --python .venv/bpy-5.2/bin/python)"
    )


def _tags_args(tags: Path | None) -> list[str]:
    if tags is None:
        raise BuildError("tags.py not found next to blender_ext.py: cannot validate the manifest's tags")
    return ["--valid-tags", str(tags)]


# --------------------------------------------------------------------------------------------
# Wheels


def _wheel_download_args(filename: str) -> list[str]:
    """pip download options that select exactly the wheel ``filename`` (PEP 427 name)."""
    stem = filename.removesuffix(".whl")
    parts = stem.split("-")
    if len(parts) not in (5, 6):
        raise BuildError(f"not a wheel file name: {filename}")
    name, version = parts[0], parts[1]
    python_tag, abi_tag, platform_tag = parts[-3], parts[-2], parts[-1]
    args = [f"{name}=={version}", "--no-deps", "--only-binary=:all:"]
    for py in python_tag.split("."):
        if py.startswith("cp") and py[2:].isdigit():
            args += ["--implementation", "cp", "--python-version", f"{py[2]}.{py[3:]}"]
            break
    for abi in abi_tag.split("."):
        args += ["--abi", abi]
    for plat in platform_tag.split("."):
        args += ["--platform", plat]
    return args


def ensure_wheels(manifest: dict, python: str, wheels_dir: Path = WHEELS_DIR) -> list[Path]:
    """Make sure every wheel the manifest lists is in ``wheels_dir``; download the missing ones."""
    result: list[Path] = []
    for entry in manifest.get("wheels", []):
        rel = Path(entry)
        if rel.parent.name != "wheels":
            raise BuildError(f"manifest wheel {entry!r} must be in ./wheels/")
        target = wheels_dir / rel.name
        if target.is_file() and zipfile.is_zipfile(target):
            print(f"wheel present: {target.relative_to(ROOT) if target.is_relative_to(ROOT) else target}")
        else:
            wheels_dir.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(prefix="wheel-", dir=wheels_dir) as tmp:
                _run(
                    [python, "-m", "pip", "download", *_wheel_download_args(rel.name), "--dest", tmp],
                    f"downloading {rel.name}",
                )
                got = Path(tmp) / rel.name
                if not got.is_file():
                    found = ", ".join(sorted(p.name for p in Path(tmp).iterdir())) or "nothing"
                    raise BuildError(f"pip download did not produce {rel.name} (got: {found})")
                os.replace(got, target)
        result.append(target)
    return result


# --------------------------------------------------------------------------------------------
# Staging


def _ignore(directory: str, names: list[str]) -> set[str]:
    return {n for n in names if any(fnmatch.fnmatch(n, pat) for pat in IGNORE_PATTERNS)}


def _has_files(path: Path) -> bool:
    """True when ``path`` holds at least one file that staging keeps."""
    for p in path.rglob("*"):
        rel = p.relative_to(path).parts
        if p.is_file() and not any(_ignore(str(path), [part]) for part in rel):
            return True
    return False


def stage(stage_dir: Path = STAGE_DIR, wheels: list[Path] | None = None, root: Path = ROOT) -> Path:
    """Fill ``stage_dir`` (emptied first) with what goes into the zip; return it."""
    package_dir = root / "skin_shading"
    if not (package_dir / "__init__.py").is_file():
        raise BuildError(f"{package_dir / '__init__.py'} is missing: nothing to build")
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)

    for child in sorted(package_dir.iterdir()):
        if _ignore(str(package_dir), [child.name]):
            continue
        if child.name in DATA_DIRS or child.name in ("blender_manifest.toml", "wheels"):
            raise BuildError(f"skin_shading/{child.name} clashes with a path the build adds at the zip root")
        if child.is_dir():
            shutil.copytree(child, stage_dir / child.name, ignore=_ignore)
        else:
            shutil.copy2(child, stage_dir / child.name)

    for name in DATA_DIRS:
        src = root / name
        if not src.is_dir() or not _has_files(src):
            raise BuildError(f"{src} is missing or empty: the extension needs it")
        shutil.copytree(src, stage_dir / name, ignore=_ignore)

    shutil.copy2(root / "blender_manifest.toml", stage_dir / "blender_manifest.toml")

    if wheels:
        (stage_dir / "wheels").mkdir()
        for whl in wheels:
            shutil.copy2(whl, stage_dir / "wheels" / whl.name)

    for name in LICENSE_NAMES:
        if (root / name).is_file():
            shutil.copy2(root / name, stage_dir / name)
    return stage_dir


# --------------------------------------------------------------------------------------------
# Blender's validator and builder


def validate(source: Path, python: str = sys.executable) -> str:
    """Run ``blender_ext.py validate`` on ``source`` with tags checked; return its output."""
    ext, tags = find_blender_tools(python)
    out = _run([python, ext, "validate", *_tags_args(tags), source], "blender_ext.py validate")
    print(out.rstrip())
    return out


def validate_manifest(python: str = sys.executable, manifest: Path = MANIFEST) -> str:
    """Validate the manifest alone (in a temporary folder with an empty ``__init__.py``)."""
    with tempfile.TemporaryDirectory(prefix="skin-manifest-") as tmp:
        shutil.copy2(manifest, Path(tmp) / "blender_manifest.toml")
        (Path(tmp) / "__init__.py").touch()
        return validate(Path(tmp), python)


def evaluation_modules(evaluation_dir: Path = EVALUATION_DIR) -> frozenset[str]:
    """The module names (file stems) of the evaluation package, ``__init__`` left out: a zip holds none."""
    return frozenset(p.stem for p in evaluation_dir.glob("*.py") if p.stem != "__init__")


def _imports_evaluation(source: bytes) -> list[int]:
    """Lines of ``source`` (Python) with an ``import evaluation...`` or ``from evaluation... import``."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []  # not ours to judge here; Blender reports it on enabling
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        if any(name.split(".")[0] == EVALUATION_DIR.name for name in names):
            lines.append(node.lineno)
    return lines


def evaluation_problems(zf: zipfile.ZipFile, modules: frozenset[str] | None = None) -> list[str]:
    """What in the open zip ``zf`` is evaluation code: a ``.py`` named like a module of ``evaluation/``
    (``modules``, default :func:`evaluation_modules`), an ``evaluation/`` folder, an ``import evaluation``."""
    modules = evaluation_modules() if modules is None else modules
    problems = []
    for n in zf.namelist():
        path = Path(n)
        if EVALUATION_DIR.name in path.parts[:-1]:
            problems.append(f"contains {n} (the evaluation package is not shipped)")
        elif path.suffix == ".py" and path.stem in modules:
            problems.append(f"contains {n}: named like evaluation/{path.stem}.py, evaluation code is not shipped "
                            "(move it to evaluation/, or rename a product module that clashes)")
        if path.suffix == ".py":
            for line in _imports_evaluation(zf.read(n)):
                problems.append(f"{n}:{line} imports evaluation (a product module may not depend on it)")
    return problems


def check_zip(zip_path: Path, manifest: dict) -> None:
    """Raise BuildError unless ``zip_path`` looks like an installable Skin Shading zip."""
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
        problems = evaluation_problems(zf)
    for required in ("__init__.py", "blender_manifest.toml"):
        if required not in names:
            problems.append(f"no {required} at the root")
    for folder in DATA_DIRS:
        if not any(n.startswith(folder + "/") for n in names):
            problems.append(f"no {folder}/ at the root")
    for n in names:
        parts = [p.lower() for p in n.split("/")]
        if any(p.startswith(FORBIDDEN_IN_ZIP) for p in parts):
            problems.append(f"bundles {n} (Blender ships it)")
        if "__pycache__" in parts or n.endswith(".pyc"):
            problems.append(f"contains {n}")
    if manifest.get("wheels") and not any(n.startswith("wheels/") and n.endswith(".whl") for n in names):
        problems.append("no wheels/")
    if problems:
        raise BuildError(f"{zip_path.name}: " + "; ".join(problems))


def build(out_dir: Path | str = ROOT / "dist", python: str | None = None, stage_dir: Path = STAGE_DIR) -> list[Path]:
    """Build one zip per platform into ``out_dir`` (staged in ``stage_dir``); return their paths (sorted)."""
    python = python or sys.executable
    out_dir = Path(out_dir).resolve()
    manifest = read_manifest()
    ext, tags = find_blender_tools(python)
    print(f"blender_ext.py: {ext}")

    wheels = ensure_wheels(manifest, python)
    stage_dir = stage(Path(stage_dir), wheels)
    print(f"staged: {stage_dir}")
    validate(stage_dir, python)

    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"{manifest['id']}-{manifest['version']}"
    for old in out_dir.glob(f"{prefix}*.zip"):
        old.unlink()
    out = _run(
        [python, ext, "build", *_tags_args(tags), "--split-platforms",
         "--source-dir", stage_dir, "--output-dir", out_dir],
        "blender_ext.py build",
    )
    print(out.rstrip())

    zips = sorted(out_dir.glob(f"{prefix}*.zip"))
    platforms = manifest.get("platforms") or []
    if not zips:
        raise BuildError(f"blender_ext.py build wrote no {prefix}*.zip into {out_dir}")
    if platforms and len(zips) != len(platforms):
        raise BuildError(
            f"expected {len(platforms)} zips (one per platform {platforms}), got {[z.name for z in zips]}"
        )
    for z in zips:
        check_zip(z, manifest)
    return zips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "dist"), help="output folder (default: dist/)")
    parser.add_argument(
        "--python",
        default=sys.executable,
        help="interpreter with bpy installed, used for pip and blender_ext.py (default: this one)",
    )
    args = parser.parse_args(argv)
    try:
        zips = build(args.out, args.python)
    except BuildError as ex:
        print(f"\nbuild failed: {ex}", file=sys.stderr)
        return 1
    print("\nbuilt:")
    for z in zips:
        size = z.stat().st_size
        print(f"  {z}  ({size:,} bytes, {size / 1024:,.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
