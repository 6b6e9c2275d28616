"""Shared pytest set-up.

Runs before any test module, so before anything imports bpy: Blender's user folders (preferences,
scripts, extensions) are pointed at a fresh temporary directory, removed at exit, so a test run
never touches the home directory.  The repository root goes on sys.path so ``import skin_shading``
uses the source checkout, and ``import evaluation`` (the evaluation package beside it) works.
"""

from __future__ import annotations

import atexit
import importlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
#: Received and diff images: tests/output, or per Blender version when ./run test runs versions side by side.
OUTPUT_ROOT = Path(os.environ.get("SKIN_TEST_OUTPUT") or REPO_ROOT / "tests" / "output")
DEFAULT_ASSETS = REPO_ROOT.parent / "shared" / "assets" / "lee_perry_smith"

# --- Blender user folders: must be set before the first `import bpy` --------------------------
if "bpy" in sys.modules:  # pragma: no cover - only when a plugin imported bpy first
    raise RuntimeError("bpy was imported before tests/conftest.py could isolate Blender's user folders")

BLENDER_USER_DIR = Path(tempfile.mkdtemp(prefix="skin-shading-blender-user-"))
# Registered before bpy is imported, so it runs after bpy's own exit handlers (atexit is LIFO).
atexit.register(shutil.rmtree, BLENDER_USER_DIR, ignore_errors=True)
# BLENDER_USER_RESOURCES alone moves everything; the others are set too so that a value inherited
# from the calling environment cannot point one of them back at a real user folder.
os.environ["BLENDER_USER_RESOURCES"] = str(BLENDER_USER_DIR)
for _var, _sub in (
    ("BLENDER_USER_CONFIG", "config"),
    ("BLENDER_USER_SCRIPTS", "scripts"),
    ("BLENDER_USER_EXTENSIONS", "extensions"),
    ("BLENDER_USER_DATAFILES", "datafiles"),
):
    os.environ[_var] = str(BLENDER_USER_DIR / _sub)
    (BLENDER_USER_DIR / _sub).mkdir()

if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))


# --- what ./run setup installs: under CI a missing one fails, never skips ---------------------------


def under_ci() -> bool:
    """Whether the suite runs under CI (``CI`` set, as .ci/run does), where the set-up installed everything."""
    return bool(os.environ.get("CI"))


def missing(reason: str):
    """A test cannot run here for want of something ``./run setup`` installs (a Python package, node/npm):
    skips locally, fails under CI, where a skip would hide a broken environment."""
    if under_ci():
        pytest.fail(f"{reason} (under CI this is a failure: ./run setup installs it)", pytrace=False)
    pytest.skip(reason)


def require(module: str, reason: str | None = None):
    """``pytest.importorskip(module)`` locally; under CI a missing module fails instead (``missing``).
    For module level (``oiio = require("OpenImageIO")``) and inside tests alike."""
    try:
        return importlib.import_module(module)
    except ImportError as ex:
        missing(reason or f"{module} is not importable in {sys.executable} ({ex}); ./run setup installs it")


# Hypothesis: derandomised under CI (the same examples every run, no example database), so a CI failure
# reproduces and a green CI is not luck; random locally, where new examples are the point.  The project's
# own profile, whatever the installed Hypothesis does by itself under CI (recent ones load a "ci" profile).
HYPOTHESIS_CI_PROFILE = "skin_shading_ci"
try:
    from hypothesis import settings as _hypothesis_settings
except ImportError:  # the hypothesis tests then fail (CI) or skip through require()
    _hypothesis_settings = None
else:
    _hypothesis_settings.register_profile(HYPOTHESIS_CI_PROFILE, derandomize=True, database=None, print_blob=True)
    if under_ci():
        _hypothesis_settings.load_profile(HYPOTHESIS_CI_PROFILE)


#: Test files of the evaluation package (studies, the report, the demo, the Cycles calibration): they
#: check figures, not the add-on, so they run on one Blender version (``./run test``'s first); tests
#: elsewhere that run a benchmark carry ``@pytest.mark.evaluation`` themselves.
EVALUATION_TEST_FILES = {"test_report.py", "test_demo.py", "test_cycles_calibration.py", "test_transmission_study.py",
                         "test_texture_truth.py"}


#: ``SKIN_TEST_CASES=distinct`` (``./run test`` sets it for the Blender versions after the first that run the
#: whole suite): the cases marked ``repeat_case`` are deselected.  Such a case renders the same nodes and
#: EEVEE paths as another case of its test with other numbers, which the first version checks; a case that
#: takes another path (a bad input, another group variant) is never marked.
CASES = os.environ.get("SKIN_TEST_CASES", "all")


def pytest_collection_modifyitems(config, items):
    """Tests that use a bpy fixture get the `blender` marker, so `-m "not blender"` deselects them;
    the evaluation package's test files get the `evaluation` marker.  With ``SKIN_TEST_CASES=distinct``
    the cases marked ``repeat_case`` are deselected."""
    bpy_fixtures = {"bpy_module", "fresh_scene", "blender_version"}
    for item in items:
        if bpy_fixtures & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.blender)
        if Path(str(item.fspath)).name in EVALUATION_TEST_FILES:
            item.add_marker(pytest.mark.evaluation)
    if CASES not in ("all", "distinct"):
        raise pytest.UsageError(f"SKIN_TEST_CASES={CASES!r}: use 'all' or 'distinct'")
    if CASES == "distinct":
        dropped = [item for item in items if item.get_closest_marker("repeat_case") is not None]
        if dropped:
            config.hook.pytest_deselected(items=dropped)
            items[:] = [item for item in items if item.get_closest_marker("repeat_case") is None]


def pytest_report_header(config):
    return f"Blender user folders: {BLENDER_USER_DIR} (temporary)"


# --- fixtures -------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def blender_user_dir() -> Path:
    """The temporary folder that replaces Blender's user resources for this test session."""
    return BLENDER_USER_DIR


@pytest.fixture(scope="session")
def bpy_module():
    """The ``bpy`` module, imported on first use; skips the test when bpy is not installed.

    Under CI (``CI`` set) a missing bpy is an error instead: ./run test always installs it, so a
    skip there would hide a broken environment.
    """
    try:
        import bpy
    except ImportError as ex:
        message = (
            f"bpy is not importable in {sys.executable} ({ex}); "
            "run the suite with ./run test, which installs the tested versions (bpy 5.2, 4.2, 4.5, 5.0)"
        )
        missing(message)
    return bpy


@pytest.fixture(scope="session")
def blender_version(bpy_module) -> tuple[int, int, int]:
    """``bpy.app.version``, e.g. (5, 0, 1)."""
    return tuple(bpy_module.app.version)


@pytest.fixture
def fresh_scene(bpy_module):
    """An empty factory-settings file; yields its scene."""
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    yield bpy_module.context.scene


@pytest.fixture(scope="session")
def shared_assets() -> Path:
    """Folder with the scanned head (``../shared/assets/lee_perry_smith`` or ``$SKIN_SHADING_ASSETS``)."""
    path = Path(os.environ.get("SKIN_SHADING_ASSETS") or DEFAULT_ASSETS).expanduser().resolve()
    if not path.is_dir():
        pytest.skip(f"scanned head not found at {path}; set SKIN_SHADING_ASSETS")
    return path


@pytest.fixture
def output_dir(request) -> Path:
    """``tests/output/<test name>`` (``tests/output/bpy-<version>/…`` under ./run test), emptied and created, for
    received and diff images."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name).strip("_")
    path = OUTPUT_ROOT / name
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


# --- bpy 4.2 teardown crash --------------------------------------------------------------------
# The bpy 4.2.23 module can segfault while the interpreter tears down after a test session
# (after add-ons such as the glTF exporter ran; every test has passed or failed by then).  On 4.2
# only, end the process with pytest's own exit status once the report is written, after the
# clean-up atexit would have done.  5.0 exits normally.
_EXIT_STATUS = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    bpy = sys.modules.get("bpy")
    if bpy is None or bpy.app.version >= (4, 3, 0) or "status" not in _EXIT_STATUS:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    shutil.rmtree(BLENDER_USER_DIR, ignore_errors=True)
    os._exit(_EXIT_STATUS["status"])
