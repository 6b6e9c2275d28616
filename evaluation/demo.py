"""``python -m skin_shading demo``: the whole pipeline (``demo_pipeline``: bake, the three looks,
close-ups, a contact sheet).

The demo's scene and the paper's three looks (Figures 2-4) are ``demo_scene``'s, re-exported here where
the reference frames, the benches and older scripts import them from.  ``demo_pipeline`` and the studies
import ``demo_scene`` itself, so this entry point can import the pipeline without an import circle.
"""

from __future__ import annotations

from .demo_scene import (  # noqa: F401  (re-exported)
    HEAD_MM_PER_UNIT,
    KEY_LIGHT_DIRECTION,
    LOOK_DEFAULTS,
    LOOKS,
    _image,
    add_head,
    add_key_light,
    add_subject,
    apply_look,
    assets_dir,
    build_scene,
    frame_camera,
    render_looks,
)


def main(argv=None) -> int:
    """``python -m skin_shading demo``: the whole pipeline (``demo_pipeline``)."""
    from . import demo_pipeline

    return demo_pipeline.main(argv)
