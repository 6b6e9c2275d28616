"""`python -m skin_shading demo --quick`: the whole pipeline end to end (bake, looks, close-ups, sheet).

The demo is what `./run demo` runs, in the bpy 5.0 environment only; on other versions these tests
are not collected for that reason (the pipeline's parts are tested on every version elsewhere).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def demo_pipeline(bpy_module, blender_version):
    if blender_version[:2] != (5, 0):
        pytest.skip("the demo runs in the bpy 5.0 environment (./run demo); its parts are tested on every version")
    from skin_shading.blender import demo_pipeline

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
    assert result["baked"].curvature_image and len(result["baked"].normal_images) == 3
    for look, pixels in result["frames"].items():
        assert np.all(np.isfinite(pixels)) and pixels[..., :3].max() > 0.01, look
    for look, rows in result["differences"].items():
        assert all(np.isfinite(value) for row in rows for value in row), look
    assert result["differences"]["texture"] == [(0.0, 0.0)] * len(result["close_ups"])
    # Fig. 5: the copy farthest from the camera is small on screen: wrap lighting.
    plans = [plan for _, plan in result["fig5"]["plans"]]
    assert not plans[-1]["pre_integrated"]
    assert np.all(np.isfinite(result["fig5"]["pixels"]))


def demo_pipeline_looks():
    from skin_shading.blender.demo_pipeline import LOOKS

    return LOOKS


def test_quick_demo_on_suzanne(demo_pipeline, tmp_path):
    out = tmp_path / "renders"
    result = demo_pipeline.run("suzanne", out, quick=True)
    _check(result, out)


def test_quick_demo_on_the_scanned_head(demo_pipeline, shared_assets, tmp_path, monkeypatch):
    monkeypatch.setenv("SKIN_SHADING_ASSETS", str(shared_assets))
    out = tmp_path / "renders"
    result = demo_pipeline.run("head", out, quick=True)
    _check(result, out)
