"""The extension as users get it: manifest, built zips, install into Blender."""

from __future__ import annotations

import ast
import importlib.util
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import missing

import tools.build as build_tool

REPO = Path(__file__).resolve().parents[1]
EXTENSION_ID = "skin_shading"
ADDON_MODULE = f"bl_ext.user_default.{EXTENSION_ID}"
GROUP_NAME = "Skin Pre-Integrated"

@pytest.fixture
def bpy_wheel():
    """Skips without bpy (fails under CI: ./run setup installs it): blender_ext.py ships inside its wheel."""
    if importlib.util.find_spec("bpy") is None:
        missing("bpy is not installed: blender_ext.py ships inside the bpy wheel (run ./run test)")


needs_bpy_wheel = pytest.mark.usefixtures("bpy_wheel")


def _wheel_platform(wheel_name: str) -> str:
    """Blender platform of a wheel file name, e.g. ``...-win_amd64.whl`` -> ``windows-x64``."""
    tag = wheel_name.removesuffix(".whl").split("-")[-1].split(".")[0]
    if tag.startswith(("manylinux", "musllinux", "linux")):
        system = "linux"
    elif tag.startswith("win"):
        system = "windows"
    elif tag.startswith("macosx"):
        system = "macos"
    else:
        raise AssertionError(f"unexpected wheel platform {tag!r} in {wheel_name}")
    machine = "arm64" if tag.endswith(("arm64", "aarch64")) else "x64"
    return f"{system}-{machine}"


@pytest.fixture(scope="module")
def manifest() -> dict:
    return build_tool.read_manifest()


@pytest.fixture(scope="module")
def built_zips(tmp_path_factory) -> dict[str, Path]:
    """Build the zips once per module into a temporary folder: {platform: zip path}."""
    if importlib.util.find_spec("bpy") is None:
        missing("bpy is not installed: blender_ext.py ships inside the bpy wheel (run ./run test)")
    out = tmp_path_factory.mktemp("dist")
    try:
        # Staged in a folder of its own: ./run test may build beside another Blender version's run.
        zips = build_tool.build(out, sys.executable, stage_dir=tmp_path_factory.mktemp("stage"))
    except build_tool.BuildError as ex:
        error = str(ex)
    else:
        error = None
    if error is not None:
        pytest.fail(f"tools/build.py failed: {error}", pytrace=False)
    result = {}
    for z in zips:
        # blender_ext.py names split zips <id>-<version>-<platform with "_">.zip
        platform = z.stem.rsplit("-", 1)[-1].replace("_", "-")
        result[platform] = z
    return result


# --- (a) manifest ---------------------------------------------------------------------------


def test_manifest_fields(manifest):
    assert manifest["id"] == EXTENSION_ID
    assert manifest["type"] == "add-on"
    assert len(manifest["tagline"]) <= 64 and not manifest["tagline"].endswith(".")
    for reason in manifest.get("permissions", {}).values():
        assert len(reason) <= 64 and not reason.endswith(".")
    # every listed wheel is xatlas and its platform is declared
    for wheel in manifest["wheels"]:
        assert Path(wheel).name.startswith("xatlas-"), wheel
        assert _wheel_platform(Path(wheel).name) in manifest["platforms"], wheel
    # nothing Blender ships may be bundled
    for wheel in manifest["wheels"]:
        assert not Path(wheel).name.lower().startswith(build_tool.FORBIDDEN_IN_ZIP), wheel


@needs_bpy_wheel
def test_manifest_passes_blender_validator_with_tags():
    out = build_tool.validate_manifest(sys.executable)
    assert "Success" in out


@needs_bpy_wheel
def test_validator_rejects_unknown_tag(tmp_path):
    """Guards the check above: tags really are validated (a tag outside Blender's list fails)."""
    text = build_tool.MANIFEST.read_text(encoding="utf-8")
    bad = text.replace('tags = [', 'tags = ["Skin", ', 1)
    assert bad != text
    (tmp_path / "blender_manifest.toml").write_text(bad, encoding="utf-8")
    with pytest.raises(build_tool.BuildError, match="Skin"):
        build_tool.validate_manifest(sys.executable, tmp_path / "blender_manifest.toml")


# --- (b) built zips -------------------------------------------------------------------------


def test_one_zip_per_platform(built_zips, manifest):
    assert sorted(built_zips) == sorted(manifest["platforms"])


@pytest.mark.smoke
def test_zip_contents(built_zips, manifest):
    for platform, zip_path in built_zips.items():
        with zipfile.ZipFile(zip_path) as zf:
            names = zf.namelist()
        assert "__init__.py" in names, zip_path.name
        assert "blender_manifest.toml" in names, zip_path.name
        assert any(n.startswith("node_groups/") for n in names), zip_path.name
        assert any(n.startswith("luts/") for n in names), zip_path.name
        assert not any(n.startswith(("skin_shading/", "tests/", "tools/")) for n in names), zip_path.name

        wheels = {n.removeprefix("wheels/") for n in names if n.startswith("wheels/")}
        expected = {
            Path(w).name for w in manifest["wheels"] if _wheel_platform(Path(w).name) == platform
        }
        assert expected, f"manifest lists no wheel for {platform}"
        assert wheels == expected, zip_path.name
        assert {w.split("-")[2] for w in wheels} == {"cp311", "cp313"}, zip_path.name

        for n in names:
            parts = [p.lower() for p in n.split("/")]
            assert not any(p.startswith(("numpy", "openimageio", "pyopencolorio")) for p in parts), n
            assert "__pycache__" not in parts and not n.endswith(".pyc"), n


def _evaluation_module_names() -> set[str]:
    """Stems of the repository's evaluation/*.py (``__init__`` left out: the zip's root has its own)."""
    names = {p.stem for p in (REPO / "evaluation").glob("*.py")} - {"__init__"}
    assert {"bench_lut", "demo", "meshgen", "report"} <= names  # the package is where this test looks
    return names


def _imported_modules(source: bytes) -> set[str]:
    """Top-level names of the absolute imports in ``source``."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


def test_zip_holds_no_evaluation_code(built_zips, record_property):
    """The zip is the product: no .py named like a module of evaluation/ (benchmarks, ground truth,
    studies, the demo, mesh generators), none importing ``evaluation``.  Prints and records the sizes."""
    evaluation = _evaluation_module_names()
    for platform, zip_path in sorted(built_zips.items()):
        with zipfile.ZipFile(zip_path) as zf:
            sources = {n: zf.read(n) for n in zf.namelist() if n.endswith(".py")}
        assert "__init__.py" in sources and "cli.py" in sources, zip_path.name
        named = sorted(n for n in sources if Path(n).stem in evaluation or "evaluation" in Path(n).parts)
        assert named == [], f"{zip_path.name} ships evaluation code: {named}"
        importing = sorted(n for n, source in sources.items() if "evaluation" in _imported_modules(source))
        assert importing == [], f"{zip_path.name}: these import evaluation: {importing}"
        size = zip_path.stat().st_size
        print(f"{zip_path.name}: {size:,} bytes ({size / 1024:,.1f} KiB), {len(sources)} .py files")
        record_property(f"zip_bytes_{platform}", size)


def test_zip_check_refuses_evaluation_code(tmp_path, manifest):
    """build.py's own zip check (which every build runs) fails on a module named like one of evaluation/
    and on an ``import evaluation``, and passes the same zip without them (no second build: a small zip)."""

    def zip_with(extra: dict) -> Path:
        path = tmp_path / f"case{len(list(tmp_path.iterdir()))}.zip"
        files = {"__init__.py": "", "blender_manifest.toml": "", "node_groups/g.py": "", "luts/l.json": "{}",
                 "wheels/xatlas-0.0.11-cp311-cp311-win_amd64.whl": "", "core/lut.py": "import numpy\n", **extra}
        with zipfile.ZipFile(path, "w") as zf:
            for name, text in files.items():
                zf.writestr(name, text)
        return path

    build_tool.check_zip(zip_with({}), manifest)
    with pytest.raises(build_tool.BuildError, match=r"core/meshgen\.py: named like evaluation/meshgen\.py"):
        build_tool.check_zip(zip_with({"core/meshgen.py": ""}), manifest)
    with pytest.raises(build_tool.BuildError, match=r"blender/x\.py:2 imports evaluation"):
        build_tool.check_zip(zip_with({"blender/x.py": "import os\nfrom evaluation import demo\n"}), manifest)
    with pytest.raises(build_tool.BuildError, match="evaluation/__init__.py"):
        build_tool.check_zip(zip_with({"evaluation/__init__.py": ""}), manifest)
    assert build_tool.evaluation_modules() == _evaluation_module_names()


# --- (c) install into Blender ---------------------------------------------------------------


@pytest.mark.blender
@pytest.mark.smoke
def test_install_enable_apply_uninstall(bpy_module, built_zips, blender_user_dir):
    bpy = bpy_module
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    prefs = bpy.context.preferences
    repo_index, repo = next(
        (i, r) for i, r in enumerate(prefs.extensions.repos) if r.module == "user_default"
    )
    repo_dir = Path(repo.directory)
    # the install goes into the session's temporary user folder, never the home directory
    assert repo_dir.resolve().is_relative_to(blender_user_dir.resolve()), repo_dir

    zip_path = built_zips["linux-x64"]
    installed = False
    try:
        result = bpy.ops.extensions.package_install_files(
            filepath=str(zip_path), repo="user_default", enable_on_install=True
        )
        assert result == {"FINISHED"}
        installed = True
        assert (repo_dir / EXTENSION_ID / "__init__.py").is_file()
        assert ADDON_MODULE in prefs.addons

        # hasattr alone is always true: bpy.ops resolves operator names lazily
        assert hasattr(bpy.ops.skin_shading, "apply_material")
        assert "apply_material" in dir(bpy.ops.skin_shading)

        scene = bpy.context.scene
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", type="SUN"))
        scene.collection.objects.link(sun)
        bpy.ops.mesh.primitive_uv_sphere_add()
        obj = bpy.context.active_object
        assert obj is not None and obj.type == "MESH"

        result = bpy.ops.skin_shading.apply_material(model="PRE_INTEGRATED")
        assert result == {"FINISHED"}

        material = obj.active_material
        assert material is not None and material.node_tree is not None
        top = material.node_tree.nodes["Skin Material"].node_tree  # the material's own group
        groups = [
            node
            for node in top.nodes
            if node.type == "GROUP" and node.node_tree is not None and node.node_tree.name.startswith(GROUP_NAME)
        ]
        assert groups, f"no group node using {GROUP_NAME!r} in {material.name!r}"
    finally:
        if ADDON_MODULE in prefs.addons:
            addon_utils.disable(ADDON_MODULE, default_set=True)
        if installed:
            bpy.ops.extensions.package_uninstall(
                repo_directory=str(repo_dir), repo_index=repo_index, pkg_id=EXTENSION_ID
            )
        bpy.ops.wm.read_factory_settings(use_empty=True)

    assert ADDON_MODULE not in bpy.context.preferences.addons
    assert not (repo_dir / EXTENSION_ID).exists()
