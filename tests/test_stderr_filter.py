"""``python -m skin_shading demo`` and ``bake`` keep Mesa's harmless ``EGL Error (0x3009): EGL_BAD_MATCH``
lines off stderr (``skin_shading.stderr_filter``) and pass every other line on.

The filter's line logic on its own (no bpy), then the command line's path for real: a subprocess runs
``cli.main(["bake", ...])`` and ``cli.main(["demo", ...])`` with the command's module replaced by one that
renders a tiny EEVEE frame (where bpy prints the EGL lines on Mesa) and writes lines of its own to stderr,
from Python and straight to file descriptor 2 as C code does, one of them a copy of the EGL line (so the
check does not depend on the machine's driver printing it).  With ``SKIN_SHOW_EGL=1`` the line shows: the
check can fail.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from skin_shading.stderr_filter import LineFilter

REPO = Path(__file__).resolve().parents[1]
EGL = b"EGL Error (0x3009): EGL_BAD_MATCH: Arguments are inconsistent (for example, a valid context requires " \
      b"buffers not supplied by a valid surface).\n"


def _through(chunks) -> bytes:
    line_filter = LineFilter()
    return b"".join(line_filter.feed(c) for c in chunks) + line_filter.close()


def test_the_filter_drops_exactly_the_egl_bad_match_lines():
    text = (b"keep: before\n" + EGL + b"EGL Error (0x3000): EGL_SUCCESS: kept, another code\n"
            b"warning: EGL Error (0x3009): EGL_BAD_MATCH inside a line is kept\n" + EGL + EGL
            + b"Fra:1 Mem:40M | Rendering 1 / 1 samples\n" + b"EGL Error (0x30" + b"\n" + b"last, unfinished")
    want = (b"keep: before\nEGL Error (0x3000): EGL_SUCCESS: kept, another code\n"
            b"warning: EGL Error (0x3009): EGL_BAD_MATCH inside a line is kept\n"
            b"Fra:1 Mem:40M | Rendering 1 / 1 samples\nEGL Error (0x30\nlast, unfinished")
    assert _through([text]) == want
    assert _through([text[i:i + 1] for i in range(len(text))]) == want  # byte by byte: the same
    assert _through([text[:20], text[20:77], text[77:]]) == want
    assert _through([EGL[:30], EGL[30:]]) == b""


def test_a_partial_line_passes_at_once_unless_it_may_be_dropped():
    line_filter = LineFilter()
    assert line_filter.feed(b"Overwrite? [y/N] ") == b"Overwrite? [y/N] "  # a prompt is not held back
    assert line_filter.feed(b"EGL Error (0x3009): EGL_BAD_MATCH at the end\n") == \
        b"EGL Error (0x3009): EGL_BAD_MATCH at the end\n"  # the rest of that line, not a line of its own
    assert line_filter.feed(b"EGL Err") == b""  # may become a dropped line: held
    assert line_filter.feed(b"or (0x3009): EGL_BAD_MATCH: x\nnext\n") == b"next\n"


FAKE_COMMAND = r'''
import os, sys, types
sys.path.insert(0, sys.argv[1])
command = sys.argv[2]

def main(argv):
    import bpy
    sys.stderr.write("python line before the render\n")
    sys.stderr.flush()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    from skin_shading.blender import render
    render.configure_eevee(scene, 8, 8, 1)
    bpy.ops.mesh.primitive_cube_add()
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera.location, camera.rotation_euler = (0.0, -6.0, 0.0), (1.5708, 0.0, 0.0)
    render.render_pixels(scene)
    os.write(2, b"c line after the render\n")
    os.write(2, %(egl)r)
    os.write(2, b"c line at the end, ")
    os.write(2, b"in two writes\n")
    print("stdout line", argv)
    return 0

fake = types.ModuleType("fake")
fake.main = main
sys.modules["skin_shading.blender.bake_cli" if command == "bake" else "evaluation.demo"] = fake
from skin_shading import cli
code = cli.main([command, "--word"])
sys.stdout.flush()
sys.stderr.write("python line after the command\n")
sys.stderr.flush()
os._exit(code)  # past bpy 4.2's teardown
''' % {"egl": EGL}


def _run(command, **env):
    environment = {k: v for k, v in os.environ.items() if k != "SKIN_SHOW_EGL"}
    environment.update(env)
    return subprocess.run([sys.executable, "-c", FAKE_COMMAND, str(REPO), command], capture_output=True,
                          timeout=300, env=environment)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Blender uses EGL on Linux only")
@pytest.mark.parametrize("command", ["bake", "demo"])
def test_the_command_line_keeps_egl_noise_off_stderr(bpy_module, command):
    result = _run(command)
    assert result.returncode == 0, result.stderr.decode(errors="replace")
    err = result.stderr.decode(errors="replace")
    assert "EGL_BAD_MATCH" not in err, err
    lines = err.splitlines()
    for line in ("python line before the render", "c line after the render", "c line at the end, in two writes",
                 "python line after the command"):
        assert line in lines, err
    assert lines.index("python line before the render") < lines.index("c line after the render") \
        < lines.index("python line after the command")  # in order
    assert b"stdout line ['--word']" in result.stdout
    if command == "bake":  # the check can fail: with the filter off (once is enough), the lines are there
        shown = _run(command, SKIN_SHOW_EGL="1")
        assert shown.returncode == 0 and EGL in shown.stderr, shown.stderr.decode(errors="replace")
        assert b"c line at the end, in two writes" in shown.stderr
