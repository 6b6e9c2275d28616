"""``./run``'s own rules, on fake virtual environments (no pip, no network, no Blender; a second or two).

``SKIN_VENV_DIR`` and ``SKIN_REQUIREMENTS_DIR`` point ``./run`` at a temporary folder whose
``bpy-<version>/bin/python`` is a shell script: ``-c`` succeeds (the venv is usable), ``-m pip`` and
``-m pytest`` exit with the codes the test chose.  The glTF validator is marked installed there, so
``./run test`` does not reach for npm.

- A failed install exits non-zero and leaves no requirements stamp, from ``./run setup`` and from
  ``./run test`` (which calls the set-up as ``if (setup_venv ...)``, where bash ignores ``set -e``); a
  stale stamp is removed too.  A good install writes it.
- A version whose pytest selects no test (exit 5) fails, the first version's and a later one's subset
  alike, unless the arguments chose the tests (test paths, ``-k``, ``-m``).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RUN = REPO / "run"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="./run is a bash script")

FAKE_PYTHON = r"""#!/usr/bin/env bash
# A fake venv interpreter for tests/test_run.py: exit codes from files beside it.
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
echo "fake python $*" >>"$here/calls.log"
case "$1 ${2:-}" in
    "-c "*) exit 0 ;;
    "-m pip") echo "fake pip: refused" >&2; exit "$(cat "$here/pip_rc")" ;;
    "-m pytest") echo "fake pytest $*"; exit "$(cat "$here/pytest_rc")" ;;
esac
exit 0
"""


def _validator_version() -> str:
    return re.search(r'^GLTF_VALIDATOR_VERSION="([^"]+)"', RUN.read_text(), re.M).group(1)


@pytest.fixture
def fake_env(tmp_path):
    """make(version, pip_rc, pytest_rc, stamped) -> its venv; env: the environment for ./run."""
    venvs, reqs = tmp_path / "venv", tmp_path / "requirements"
    reqs.mkdir()
    package = venvs / "node" / "node_modules" / "gltf-validator" / "package.json"
    package.parent.mkdir(parents=True)
    package.write_text(f'{{"name": "gltf-validator", "version": "{_validator_version()}"}}\n')

    def make(version, *, pip_rc=0, pytest_rc=0, stamped=True):
        req = reqs / f"bpy-{version}.txt"
        req.write_text(f"bpy=={version}.0\n")
        venv = venvs / f"bpy-{version}"
        (venv / "bin").mkdir(parents=True)
        python = venv / "bin" / "python"
        python.write_text(FAKE_PYTHON)
        python.chmod(0o755)
        (venv / "bin" / "pip_rc").write_text(str(pip_rc))
        (venv / "bin" / "pytest_rc").write_text(str(pytest_rc))
        if stamped:
            (venv / ".requirements.sha256").write_text(hashlib.sha256(req.read_bytes()).hexdigest() + "\n")
        return venv

    env = {k: v for k, v in os.environ.items() if not k.startswith(("SKIN_", "PYTEST_"))}
    env.update(SKIN_VENV_DIR=str(venvs), SKIN_REQUIREMENTS_DIR=str(reqs), SKIN_TEST_WORKERS="1")
    return make, env


def _run(env, *args, blender="5.2"):
    return subprocess.run(["bash", str(RUN), *args], cwd=REPO, env={**env, "SKIN_BLENDER": blender},
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("command", ["setup", "test"])
def test_a_failed_install_fails_and_leaves_no_stamp(fake_env, command):
    make, env = fake_env
    venv = make("5.2", pip_rc=1, stamped=False)
    stamp = venv / ".requirements.sha256"
    stamp.write_text("the hash of an older requirements file\n")  # a reused venv: out of date
    result = _run(env, command)
    assert "-m pip install -r" in (venv / "bin" / "calls.log").read_text()
    assert result.returncode != 0, result.stdout + result.stderr
    assert not stamp.exists(), "a failed install left the venv stamped up to date"
    assert "pip could not install" in result.stderr
    if command == "test":
        assert "-m pytest" not in (venv / "bin" / "calls.log").read_text()
        assert "bpy 5.2: FAILED" in result.stdout


def test_a_good_install_writes_the_stamp(fake_env):
    make, env = fake_env
    venv = make("5.2", pip_rc=0, stamped=False)
    result = _run(env, "setup")
    assert result.returncode == 0, result.stderr
    req = Path(env["SKIN_REQUIREMENTS_DIR"]) / "bpy-5.2.txt"
    assert (venv / ".requirements.sha256").read_text().strip() == hashlib.sha256(req.read_bytes()).hexdigest()
    again = _run(env, "setup")  # stamped: pip is not run again
    assert again.returncode == 0 and "up to date" in again.stderr
    assert (venv / "bin" / "calls.log").read_text().count("-m pip") == 1


def test_no_test_selected_fails(fake_env):
    make, env = fake_env
    make("5.2", pytest_rc=5)
    result = _run(env, "test")
    assert result.returncode != 0
    assert "bpy 5.2: FAILED (no tests collected)" in result.stdout


def test_a_later_versions_empty_subset_fails(fake_env):
    """The first version passes; 4.2's subset selects nothing (its markers gone): the run fails."""
    make, env = fake_env
    make("5.2", pytest_rc=0)
    later = make("4.2", pytest_rc=5)
    result = _run(env, "test", blender="5.2,4.2")
    assert "-m blender and not evaluation" in (later / "bin" / "calls.log").read_text()
    assert result.returncode != 0, result.stdout
    assert "bpy 5.2: passed" in result.stdout
    assert "bpy 4.2: FAILED (no tests collected)" in result.stdout


@pytest.mark.parametrize("args", [["-k", "no_such_test"], ["-kno_such_test"], ["-m", "smoke"],
                                  ["tests/test_lut.py"], ["tests/test_lut.py::test_nothing", "-x"]])
def test_no_test_selected_passes_when_the_arguments_chose_the_tests(fake_env, args):
    make, env = fake_env
    make("5.2", pytest_rc=5)
    make("4.2", pytest_rc=5)
    result = _run(env, "test", *args, blender="5.2,4.2")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "bpy 5.2: no test selected" in result.stdout and "bpy 4.2: no test selected" in result.stdout


def test_other_failures_still_fail(fake_env):
    make, env = fake_env
    make("5.2", pytest_rc=1)
    result = _run(env, "test", "-k", "something")
    assert result.returncode != 0 and "bpy 5.2: FAILED (pytest exit code 1)" in result.stdout


# --- .ci/run: Node.js and npm from Debian's packages ---------------------------------------------------

FAKES = {
    # Every system package of the EGL list is installed.
    "dpkg-query": '#!/bin/sh\ncase "$2" in *Status*) printf installed ;; *) printf 1.0 ;; esac\n',
    "id": '#!/bin/sh\ncat "$(dirname "$0")/uid"\n',
    # Chromium is there (the host's own /usr/bin/chromium must not decide: see ``chromium=False``).
    "chromium": '#!/bin/sh\necho Chromium 0-fake\n',
    # apt-get logs its arguments; installing nodejs gives node and npm.
    "apt-get": ('#!/bin/sh\nbin="$(dirname "$0")"\necho "apt-get $*" >>"$bin/apt.log"\n'
                'case " $* " in *" nodejs "*) printf \'#!/bin/sh\\necho v0-fake\\n\' >"$bin/node"; '
                'cp "$bin/node" "$bin/npm"; chmod +x "$bin/node" "$bin/npm" ;; esac\n'),
}


@pytest.fixture
def ci_tree(tmp_path):
    """A copy of .ci/run beside a fake ./run, and a PATH of fakes only (no real node, npm or apt-get)."""
    (tmp_path / ".ci").mkdir()
    shutil.copy(REPO / ".ci" / "run", tmp_path / ".ci" / "run")
    (tmp_path / "run").write_text('#!/bin/sh\necho "RUN $*"\n')
    (tmp_path / "run").chmod(0o755)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, text in FAKES.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    for tool in ("dirname", "cat", "cp", "chmod", "tr"):
        (bin_dir / tool).symlink_to(shutil.which(tool))

    def run(uid=0, node=False, chromium=True):
        (bin_dir / "uid").write_text(str(uid))
        env = {"PATH": str(bin_dir), "HOME": str(tmp_path)}
        if not chromium:
            (bin_dir / "chromium").unlink(missing_ok=True)
            env["SKIN_CHROMIUM"] = str(tmp_path / "no-chromium")
        if node:
            for name in ("node", "npm"):
                (bin_dir / name).write_text("#!/bin/sh\necho v0-preinstalled\n")
                (bin_dir / name).chmod(0o755)
        result = subprocess.run([shutil.which("bash"), str(tmp_path / ".ci" / "run"), "-x"], cwd=tmp_path,
                                env=env, capture_output=True, text=True,
                                timeout=30)
        log = bin_dir / "apt.log"
        return result, log.read_text().splitlines() if log.exists() else []

    return run


def test_ci_installs_node_and_npm_from_debian_when_missing(ci_tree):
    result, apt = ci_tree(uid=0, node=False)
    assert result.returncode == 0, result.stderr
    assert apt == ["apt-get update", "apt-get install -y --no-install-recommends nodejs npm"]
    assert "RUN test -x" in result.stdout
    assert "==> node: v0-fake, npm: v0-fake" in result.stdout


def test_ci_installs_chromium_from_debian_when_missing(ci_tree):
    """The browser tests need Debian's Chromium: .ci/run installs it with the rest (fails when the check
    looks only on PATH's or the host's own /usr/bin, or the package is left out)."""
    result, apt = ci_tree(uid=0, node=True, chromium=False)
    assert result.returncode == 0, result.stderr
    assert apt == ["apt-get update", "apt-get install -y --no-install-recommends chromium"]
    assert "chromium MISSING" in result.stdout and "RUN test -x" in result.stdout


def test_ci_leaves_an_installed_node_alone(ci_tree):
    result, apt = ci_tree(uid=0, node=True)
    assert result.returncode == 0, result.stderr
    assert apt == []
    assert "node v0-preinstalled, npm v0-preinstalled" in result.stdout and "RUN test -x" in result.stdout


def test_ci_without_root_says_what_to_install(ci_tree):
    result, apt = ci_tree(uid=1000, node=False)
    assert result.returncode != 0 and apt == []
    assert "sudo apt-get install nodejs npm" in result.stderr
    assert "RUN" not in result.stdout
