"""The suite's own rules under CI (``CI`` set, as .ci/run does): what ``./run setup`` installs (OpenImageIO,
hypothesis, scipy, bpy, node/npm) is never skipped for there, it fails; Hypothesis runs derandomised.
No bpy, no Blender: a second."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import missing, require

TESTS = Path(__file__).resolve().parent


def _outcome(function, *args):
    """The pytest outcome ``function(*args)`` raised (Skipped, Failed) and its message; (None, "") if none.
    Caught here, not by pytest.raises: a skip where a failure belongs must fail this test, not skip it."""
    try:
        function(*args)
    except BaseException as ex:  # pytest's outcomes are BaseExceptions
        return type(ex), str(ex)
    return None, ""


def test_require_skips_locally_and_fails_under_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    assert require("json").dumps([1]) == "[1]"
    assert require("os.path") is os.path
    kind, message = _outcome(require, "no_such_module_xyz")
    assert kind is pytest.skip.Exception and "no_such_module_xyz" in message
    assert _outcome(missing, "node is gone") == (pytest.skip.Exception, "node is gone")
    monkeypatch.setenv("CI", "true")
    kind, message = _outcome(require, "no_such_module_xyz")
    assert kind is pytest.fail.Exception and "no_such_module_xyz" in message
    kind, message = _outcome(missing, "node is gone")
    assert kind is pytest.fail.Exception and "node is gone" in message
    assert require("json").dumps([2]) == "[2]"


def test_no_test_skips_by_itself_for_what_setup_installs():
    """Every skip for a missing package goes through conftest's ``require``/``missing``: a bare
    ``pytest.importorskip`` (or a skip naming one of them) would skip under CI too."""
    found = []
    installed = re.compile(r"OpenImageIO|hypothesis|scipy|node|npm|bpy is not", re.I)
    for path in sorted(TESTS.glob("*.py")):
        if path.name in ("conftest.py", Path(__file__).name):
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "importorskip(" in line or ("pytest.skip(" in line and installed.search(line)):
                found.append(f"{path.name}:{number}: {line.strip()}")
            if "skipif(" in line and "find_spec" in line:
                found.append(f"{path.name}:{number}: {line.strip()}")
    assert not found, "skips that CI would not turn into failures:\n" + "\n".join(found)


def _hypothesis_defaults(ci: bool) -> list[str]:
    """The loaded profile, settings.default.derandomize, a test's own settings(...).derandomize and whether
    the example database is off, in a fresh interpreter that loaded tests/conftest.py with or without CI."""
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci:
        env["CI"] = "true"
    code = ("import sys; sys.path[:0] = [sys.argv[1]]; import conftest; from hypothesis import settings; "
            "own = settings(max_examples=3, deadline=None); "
            "print(settings.get_current_profile_name(), settings.default.derandomize, own.derandomize, "
            "settings.default.database is None)")
    result = subprocess.run([sys.executable, "-c", code, str(TESTS)], env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


def test_hypothesis_is_derandomised_under_ci():
    """The tests' ``@settings(max_examples=..)`` (tests/test_normalmap.py, test_curvature.py,
    test_uvraster.py) inherit the loaded profile: derandomised under CI, random locally."""
    require("hypothesis")
    from conftest import HYPOTHESIS_CI_PROFILE

    assert _hypothesis_defaults(ci=True) == [HYPOTHESIS_CI_PROFILE, "True", "True", "True"]
    assert _hypothesis_defaults(ci=False)[:3] == ["default", "False", "False"]
