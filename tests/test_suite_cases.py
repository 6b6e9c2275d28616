"""``SKIN_TEST_CASES`` (tests/conftest.py): ``distinct`` leaves out the cases marked ``repeat_case``, which
``./run test`` does on 4.2 after 5.2 has run every case; ``all`` (the default) keeps them.  Fails if the
hook deselects nothing, deselects an unmarked case, or accepts a misspelt value."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _collect(value):
    env = {k: v for k, v in os.environ.items() if k != "SKIN_TEST_CASES"}
    if value is not None:
        env["SKIN_TEST_CASES"] = value
    return subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                           "-p", "no:xdist", "tests/test_transmission.py::test_transmission_group_matches_numpy"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_distinct_leaves_out_the_repeat_cases_only():
    every, distinct = _collect(None), _collect("distinct")
    assert every.returncode == 0 and distinct.returncode == 0, every.stdout + every.stderr + distinct.stderr
    marked, unmarked = "test_transmission_group_matches_numpy[wrap 0]", "test_transmission_group_matches_numpy[wrap 0.3]"
    assert marked in every.stdout and unmarked in every.stdout, every.stdout
    assert unmarked in distinct.stdout and marked not in distinct.stdout, distinct.stdout
    assert "1 deselected" in distinct.stdout, distinct.stdout


def test_an_unknown_value_is_refused():
    proc = _collect("first")
    assert proc.returncode != 0 and "SKIN_TEST_CASES='first'" in proc.stdout + proc.stderr, proc.stdout + proc.stderr
