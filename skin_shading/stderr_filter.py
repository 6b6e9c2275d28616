"""Blender's harmless EGL noise kept off the command line's stderr (no bpy; the standard library only).

On Linux with Mesa, the bpy module prints ``EGL Error (0x3009): EGL_BAD_MATCH: Arguments are
inconsistent ...`` to stderr from its C code when it first creates a GPU context for a render (three
times with bpy 5.2, once with 4.2): it tries a context configuration Mesa refuses, then one it accepts,
and renders normally.  A clean ``python -m skin_shading demo`` or ``bake`` would look broken with them,
so those commands run with the process's stderr (file descriptor 2, which C code writes to as well as
Python) sent through a pipe to a small filter process that drops exactly those lines and passes every
other byte on, in order.  ``SKIN_SHOW_EGL=1`` turns the filter off (to see them while debugging).

A filter process rather than a thread: Blender's C code writes while the Python that called it holds
the GIL, so a thread could not empty a full pipe and the write would block for ever.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

#: The start of each line that is dropped (Mesa refuses one EGL configuration; Blender goes on).
DROPPED_PREFIXES = (b"EGL Error (0x3009): EGL_BAD_MATCH",)
#: Set to 1 to see the lines anyway.
SHOW_ENV = "SKIN_SHOW_EGL"


class LineFilter:
    """Drops whole lines that start with one of ``prefixes``; passes everything else on as soon as it
    can (a partial line that cannot become a dropped one is not held back)."""

    def __init__(self, prefixes=DROPPED_PREFIXES):
        self.prefixes = tuple(prefixes)
        self.held = b""  # the start of a line that may still turn out to be dropped
        self.midline = False  # passed part of the current line on already: the rest passes too

    def _may_drop(self, start: bytes) -> bool:
        return any(p.startswith(start) or start.startswith(p) for p in self.prefixes)

    def feed(self, data: bytes) -> bytes:
        out = []
        data = self.held + data
        self.held = b""
        while data:
            line, newline, rest = data.partition(b"\n")
            if self.midline:
                out.append(line + newline)
                self.midline = not newline
            elif not newline:  # an unfinished line
                if self._may_drop(line):
                    self.held = line
                else:
                    out.append(line)
                    self.midline = True
            elif not any(line.startswith(p) for p in self.prefixes):
                out.append(line + newline)
            data = rest
        return b"".join(out)

    def close(self) -> bytes:
        """What is left at the end (an unfinished line that was not dropped)."""
        held, self.held = self.held, b""
        return b"" if any(held.startswith(p) for p in self.prefixes) else held


def _child() -> None:
    """The filter process (this file run as a script): stdin -> LineFilter -> stdout, unbuffered, until
    stdin closes.  Ctrl-C reaches the whole process group: the filter ignores it and keeps passing the
    parent's last words on."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    line_filter = LineFilter()
    out = sys.stdout.buffer
    while True:
        try:
            chunk = os.read(0, 65536)
        except InterruptedError:
            continue
        if not chunk:
            break
        passed = line_filter.feed(chunk)
        if passed:
            out.write(passed)
            out.flush()
    out.write(line_filter.close())
    out.flush()


def supported() -> bool:
    """Linux (where Blender uses EGL), and not turned off with SKIN_SHOW_EGL=1."""
    return sys.platform.startswith("linux") and os.environ.get(SHOW_ENV, "") in ("", "0")


@contextlib.contextmanager
def quiet_egl():
    """Within the block, file descriptor 2 goes through the filter process; afterwards it is restored and
    the filter has passed everything on.  Does nothing where it is not ``supported`` or cannot start."""
    if not supported():
        yield False
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield False
        return
    try:
        # This file as a script, in an interpreter isolated from the environment (it imports nothing but
        # the standard library).
        proc = subprocess.Popen([sys.executable, "-I", os.path.abspath(__file__)], stdin=subprocess.PIPE,
                                stdout=saved, stderr=saved, close_fds=True)
    except OSError:
        os.close(saved)
        yield False
        return
    try:
        os.dup2(proc.stdin.fileno(), 2)
        yield True
    finally:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(saved, 2)  # C code and Python write to the real stderr again
        os.close(saved)
        with contextlib.suppress(OSError):
            proc.stdin.close()  # the filter reads to the end, passes it on and exits
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


if __name__ == "__main__":
    _child()
