"""Scripted bakes inside Blender: ``blender --background FILE.blend --python tools/blender_bake.py -- ARGS``.

ARGS are those of ``python -m skin_shading bake``: without INPUT the open file is baked (``--object``
repeated or ``--all-skin`` for several characters); with INPUTs they are opened in turn, as from the
command line.  Uses the installed extension if it is enabled, else the source checkout this file lives in.
Exits with the run's status (0 all baked, 2 a failure or bad input, 130 interrupted).
"""

import sys
from pathlib import Path

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
try:
    from bl_ext.user_default.skin_shading.blender.bake_cli import main
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from skin_shading.blender.bake_cli import main

sys.exit(main(argv))
