"""Reference frames: a sphere and Suzanne in the three looks, against golden PNGs.

The numerical checks of the node groups are in test_node_groups.py; these frames are the second
line of defence, for what the sweeps do not cover (material wiring, drivers, geometry, UVs).
Tolerance as Blender's render tests: a pixel fails when a channel differs by more than 4/255,
and the frame fails when more than 1 % of its pixels fail.  On failure the received frame and a
diff image are written to tests/output/<test>/.

Each Blender version has its own frames in tests/golden/<major.minor>/ (EEVEE's shadows differ
between versions).  Refresh them after an intended change (both versions, then look at them):

    SKIN_UPDATE_GOLDEN=1 ./run test tests/test_reference_frames.py
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

GOLDEN_DIR = Path(__file__).parent / "golden"
SIZE = 96
PIXEL_TOLERANCE = 4
FRACTION_TOLERANCE = 0.01


def _to_srgb8(pixels):
    rgb = np.clip(pixels[..., :3].astype(np.float64), 0.0, 1.0)
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.int16)


def _read_png(bpy, path):
    image = bpy.data.images.load(str(path), check_existing=False)
    try:
        width, height = image.size
        pixels = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    return np.round(pixels.reshape(height, width, 4)[..., :3] * 255).astype(np.int16)


def _golden_path(bpy, look):
    version = f"{bpy.app.version[0]}.{bpy.app.version[1]}"
    specific = GOLDEN_DIR / version / f"sphere_suzanne_{look}.png"
    return specific if specific.exists() else GOLDEN_DIR / f"sphere_suzanne_{look}.png"


@pytest.fixture(scope="module")
def frames(bpy_module):
    from evaluation import demo

    scene, objects, sun = demo.build_scene(["sphere", "suzanne"], SIZE, samples=1)
    return {look: pixels for look, (pixels, _) in demo.render_looks(scene, objects, sun).items()}


@pytest.mark.smoke
@pytest.mark.parametrize("look", ["texture", "wrap", "pre_integrated"])
def test_reference_frame(bpy_module, frames, look, output_dir):
    from skin_shading.blender import render

    bpy = bpy_module
    pixels = frames[look]
    assert np.all(np.isfinite(pixels)) and pixels.min() >= 0.0
    received = _to_srgb8(pixels)
    golden = _golden_path(bpy, look)
    if os.environ.get("SKIN_UPDATE_GOLDEN"):
        # EEVEE's shadows differ between Blender versions: each version keeps its own frames.
        golden = GOLDEN_DIR / f"{bpy.app.version[0]}.{bpy.app.version[1]}" / golden.name
        golden.parent.mkdir(parents=True, exist_ok=True)
        render.save_png(pixels, golden)
        pytest.skip(f"golden frame written: {golden}")
    assert golden.exists(), f"no golden frame {golden}: run with SKIN_UPDATE_GOLDEN=1 to create it"
    expected = _read_png(bpy, golden)
    assert expected.shape == received.shape, f"frame size {received.shape} != golden {expected.shape}"
    diff = np.abs(received - expected).max(axis=2)
    failing = float(np.mean(diff > PIXEL_TOLERANCE))
    if failing > FRACTION_TOLERANCE:
        render.save_png(pixels, output_dir / f"{look}_received.png")
        heat = np.zeros(diff.shape + (3,), dtype=np.float32)
        heat[..., 0] = np.minimum(diff / 32.0, 1.0)
        heat[..., 1] = diff > PIXEL_TOLERANCE
        render.save_png(heat, output_dir / f"{look}_diff.png", srgb=False)
    assert failing <= FRACTION_TOLERANCE, (
        f"{look}: {failing:.2%} of pixels differ by more than {PIXEL_TOLERANCE}/255 from {golden.name} "
        f"(max {diff.max()}); see {output_dir}")


@pytest.mark.smoke
def test_looks_differ_where_skin_scatters(frames):
    """Independent of the golden files: wrap and pre-integrated light past the terminator, red first."""
    texture, wrap, pre = (frames[k][..., :3].astype(np.float64) for k in ("texture", "wrap", "pre_integrated"))
    background = texture[0, 0]
    on_object = np.abs(texture - background).max(axis=2) > 0.005
    assert on_object.mean() > 0.05
    # Wrap lighting reaches past the terminator: more of the objects brighter than the world alone.
    lit = lambda look: ((look - background).sum(axis=2) > 0.02) & on_object  # noqa: E731
    assert lit(wrap).sum() > lit(texture).sum()
    # Pre-integration adds light past Lambert's terminator, mostly red (red scatters farthest).
    added = pre - texture
    scattered = on_object & (added.sum(axis=2) > 0.005) & ((texture - background).sum(axis=2) < 0.05)
    assert scattered.sum() > 20
    red_share = added[scattered, 0] / added[scattered].sum(axis=1)
    assert np.median(red_share) > 0.5


def test_scanned_head_three_looks(bpy_module, shared_assets, output_dir):
    """The scanned head (when present): all three looks render finite, non-negative and distinct."""
    from skin_shading.blender import render
    from evaluation import demo

    scene, objects, sun = demo.build_scene(["head"], 128, samples=1)
    frames = {look: pixels for look, (pixels, _) in demo.render_looks(scene, objects, sun).items()}
    for look, pixels in frames.items():
        assert np.all(np.isfinite(pixels)) and pixels.min() >= 0.0, look
        render.save_png(pixels, output_dir / f"head_{look}.png")
    head = frames["texture"][..., :3].sum(axis=2) > 0.02
    assert head.mean() > 0.1, "the head should fill a good part of the frame"
    assert np.abs(frames["pre_integrated"] - frames["texture"])[head].max() > 0.01
    assert np.abs(frames["wrap"] - frames["texture"])[head].max() > 0.01
