"""The LUT shipped in luts/: it must be what `python -m skin_shading lut` generates today."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
from conftest import require

from skin_shading.core import imagefile
from skin_shading.core.lut import LutAxes, generate
from skin_shading.core.profile import DEON_SKIN, Profile

LUT_DIR = Path(__file__).resolve().parents[1] / "luts"
SIDECAR = LUT_DIR / "skin_lut_ring_256x256.json"

require("OpenImageIO")


@pytest.fixture(scope="module")
def sidecar():
    assert SIDECAR.is_file(), f"missing {SIDECAR}: regenerate with `python -m skin_shading lut --out luts`"
    return json.loads(SIDECAR.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def regenerated(sidecar):
    gen = sidecar["generator"]
    return generate(
        gen["width"],
        gen["height"],
        profile=Profile.from_dict(sidecar["profile"]),
        model=gen["model"],
        min_radius_mm=gen["min_radius_mm"],
        panels=gen["panels"],
    )


def test_sidecar_fields(sidecar):
    assert sidecar["format"] == "skin_shading pre-integrated diffuse LUT"
    assert sidecar["model"] == "ring" == sidecar["generator"]["model"]
    assert Profile.from_dict(sidecar["profile"]) == DEON_SKIN
    assert sidecar["profile"]["name"] == "deon_luebke_skin"
    axes = sidecar["axes"]
    assert (axes["width"], axes["height"], axes["min_radius_mm"]) == (256, 256, 1.0)
    assert axes == LutAxes(256, 256, 1.0).to_dict()
    assert sidecar["files"] == {"exr": "skin_lut_ring_256x256.exr", "png": "skin_lut_ring_256x256.png"}
    for name in sidecar["files"].values():
        assert (LUT_DIR / name).is_file(), name
    assert "Non-Color" in sidecar["channels"]


def test_exr_is_the_generated_lut(sidecar, regenerated):
    data = imagefile.read_image(LUT_DIR / sidecar["files"]["exr"])
    assert data.shape == regenerated.data.shape == (256, 256, 3)
    assert np.abs(data - regenerated.data).max() <= 1e-6
    # Row 0 (the bottom row, v = 0) is flat: saturate(N.L) exactly.
    np.testing.assert_array_equal(data[0, :, 0], np.maximum(np.linspace(-1, 1, 256), 0).astype(np.float32))


def test_png_is_the_generated_lut_in_16_bit(sidecar, regenerated):
    data = imagefile.read_image(LUT_DIR / sidecar["files"]["png"])
    assert data.shape == (256, 256, 3)
    assert np.abs(data - regenerated.data).max() <= 1 / 65535 + 1e-6
    assert imagefile.read_metadata(LUT_DIR / sidecar["files"]["png"])["format"] == "uint16"


def test_files_say_they_hold_data(sidecar):
    exr = imagefile.read_metadata(LUT_DIR / sidecar["files"]["exr"])
    png = imagefile.read_metadata(LUT_DIR / sidecar["files"]["png"])
    for meta in (exr, png):
        assert meta["skin_shading:colorspace"] == "Non-Color"
        assert meta["skin_shading:lut_model"] == "ring"
        assert json.loads(meta["skin_shading:lut_axes"]) == sidecar["axes"]
        assert meta["skin_shading:sidecar"] == SIDECAR.name
    # Data, no transfer function: "Raw" (the `data` role) from a PNG written with OIIO 3.0 (a text chunk,
    # what the shipped file holds), "lin_rec709_scene" (a gAMA chunk of 1.0) from one regenerated with
    # OIIO 3.1, which keeps no colour-space name in a PNG (skin_shading.core.imagefile); never sRGB.
    assert png["oiio:ColorSpace"] in ("Raw", "lin_rec709_scene"), png["oiio:ColorSpace"]
    assert exr["compression"] == "zip" and exr["format"] == "float"


def test_files_are_small(sidecar):
    # float32 RGB 256^2 is 768 KiB raw; zip keeps the EXR below that, the 16-bit PNG far below.
    assert (LUT_DIR / sidecar["files"]["exr"]).stat().st_size < 768 * 1024
    assert (LUT_DIR / sidecar["files"]["png"]).stat().st_size < 256 * 1024


def test_malformed_or_missing_lut_gives_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        imagefile.read_image(tmp_path / "skin_lut_ring_256x256.exr")
    good = (LUT_DIR / "skin_lut_ring_256x256.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(good[: len(good) // 3])
    with pytest.raises(imagefile.ImageFileError, match="cut.exr"):
        imagefile.read_image(tmp_path / "cut.exr")
    (tmp_path / "text.png").write_text("this is not a PNG")
    with pytest.raises(imagefile.ImageFileError, match="text.png"):
        imagefile.read_image(tmp_path / "text.png")


def test_lut_command_refuses_to_overwrite_and_regenerates(tmp_path, capsys):
    from skin_shading.cli import main

    assert main(["lut", "--out", str(tmp_path), "--size", "16x8"]) == 0
    out = capsys.readouterr().out
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["skin_lut_ring_16x8.exr", "skin_lut_ring_16x8.json", "skin_lut_ring_16x8.png"]
    assert all(n in out for n in names)
    before = {n: (tmp_path / n).read_bytes() for n in names}
    assert main(["lut", "--out", str(tmp_path), "--size", "16x8"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert {n: (tmp_path / n).read_bytes() for n in names} == before
    assert main(["lut", "--out", str(tmp_path), "--size", "16x8", "--overwrite"]) == 0
    side = json.loads((tmp_path / "skin_lut_ring_16x8.json").read_text())
    assert side["axes"]["width"] == 16 and side["axes"]["height"] == 8
    np.testing.assert_array_equal(
        imagefile.read_image(tmp_path / "skin_lut_ring_16x8.exr"), generate(16, 8).data
    )
    assert main(["lut", "--out", str(tmp_path / "missing")]) == 2
