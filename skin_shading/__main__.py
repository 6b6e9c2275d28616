"""``python -m skin_shading ...``: see ``skin_shading.cli``."""

import sys

from .cli import main

sys.exit(main())
