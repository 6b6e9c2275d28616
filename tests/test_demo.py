"""`python -m skin_shading demo --quick`: the whole pipeline end to end (bake, looks, close-ups, sheet).

The demo is what `./run demo` runs, in the newest Blender's environment (5.2).  Like the rest of the
evaluation package these tests run wherever they are selected: ``./run test`` selects them on the
newest Blender only (``-m "not evaluation"`` elsewhere; the pipeline's parts are tested on every version).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def demo_pipeline(bpy_module):
    from evaluation import demo_pipeline

    return demo_pipeline


def _check(result, out):
    kind = result["subject"]
    names = {path.name for path in result["written"]}
    for look in demo_pipeline_looks():
        assert f"{kind}_{look}.png" in names
        for close_up in result["close_ups"]:
            assert f"{kind}_{look}_{close_up.name.split()[0]}.png" in names
    assert f"{kind}_sheet.png" in names and f"{kind}_fig5.png" in names
    for path in result["written"]:
        assert path.is_file() and path.stat().st_size > 0 and path.parent == out, path
    assert not list(out.glob("*.partial*"))
    # The pre-integrated look uses the bakes: its plan says so, and the bake made the maps.
    plan = result["plan"]
    assert plan["pre_integrated"] and plan["channel_normals"] and plan["curvature_texture"]
    assert "baked" in plan.effects["channel_normals"].reason and "baked" in plan.effects["curvature_texture"].reason
    # The key light is soft and the scene traces enough shadow rays: the shadow-edge scattering is on, and the
    # plan says why (not that the scene has one shadow ray).
    assert plan["shadow_scatter"] and "4 shadow rays" in plan.effects["shadow_scatter"].reason
    assert result["baked"].curvature_image and len(result["baked"].normal_images) == 3
    for look, pixels in result["frames"].items():
        assert np.all(np.isfinite(pixels)) and pixels[..., :3].max() > 0.01, look
    for look, rows in result["differences"].items():
        assert all(np.isfinite(value) for row in rows for value in row), look
    assert result["differences"]["texture"] == [(0.0, 0.0)] * len(result["close_ups"])
    # The bake made the thickness map, and the back-lit frames: the plan turns the transmission on by itself
    # (lit from behind, thin parts), and forced off it is off; the front-lit looks leave it out.
    assert result["baked"].thickness_image and result["baked"].thickness_stats["fraction_below_3mm"] > 0
    assert not plan["transmission"]
    backlit = result["backlit"]
    on, off = backlit["plan on"], backlit["plan off"]
    assert on["transmission"] and not on.effects["transmission"].forced, on.effects["transmission"].reason
    assert "lit from behind" in on.effects["transmission"].reason
    assert not off["transmission"] and off.effects["transmission"].forced
    for name in (f"{kind}_backlit.png", f"{kind}_backlit_off.png"):
        assert name in names
    for pixels in backlit["on"] + backlit["off"]:
        assert np.all(np.isfinite(pixels))
    # With the transmission the frame is redder than without, and never darker (it only adds light).
    for with_it, without in zip(backlit["on"], backlit["off"]):
        assert with_it[..., 0].sum() > without[..., 0].sum()
        assert (with_it[..., 0] >= without[..., 0] * (1.0 - 2e-3) - 1e-3).all()  # the film's half floats
    # Fig. 5: the copy farthest from the camera is small on screen: wrap lighting.
    plans = [plan for _, plan in result["fig5"]["plans"]]
    assert not plans[-1]["pre_integrated"]
    assert np.all(np.isfinite(result["fig5"]["pixels"]))


def demo_pipeline_looks():
    from evaluation.demo_pipeline import LOOKS

    return LOOKS


def test_quick_demo(demo_pipeline, tmp_path):
    """The whole demo on Suzanne.  The pipeline is the same code for the scanned head (``./run demo`` renders it
    when ``../shared/assets`` has it); the head's parts are tested where they cost less: loading and baking it
    in test_bake.py::test_scanned_head_bake, its looks in test_reference_frames.py::test_scanned_head_three_looks,
    its back-lit ears in test_transmission_study.py::test_back_lit_ear_transmits_red_and_the_forehead_does_not
    (the demo on the head cost this suite three minutes)."""
    out = tmp_path / "renders"
    result = demo_pipeline.run("suzanne", out, quick=True)
    _check(result, out)
