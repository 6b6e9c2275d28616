"""Atomic image writing and reading with OpenImageIO (no bpy)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
from conftest import require

from skin_shading.core import imagefile
from skin_shading.core.imagefile import ImageFileError, read_image, read_metadata, write_image

oiio = require("OpenImageIO")


def _pixels(h=7, w=5, c=3, seed=0):
    return np.random.default_rng(seed).random((h, w, c)).astype(np.float32)


def _leftovers(folder: Path):
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_exr_round_trip_is_exact(tmp_path):
    px = _pixels()
    px[0, 0] = [-3.5, 1e6, 1e-30]  # floats outside [0, 1] survive in EXR
    write_image(tmp_path / "a.exr", px)
    back = read_image(tmp_path / "a.exr")
    assert back.dtype == np.float32 and back.shape == px.shape
    assert np.array_equal(back, px)
    meta = read_metadata(tmp_path / "a.exr")
    assert meta["compression"] == "zip"
    assert meta["format"] == "float"


def test_png_round_trip_is_16_bit(tmp_path):
    px = _pixels(9, 4, 3)
    write_image(tmp_path / "a.png", px)
    back = read_image(tmp_path / "a.png")
    assert back.shape == px.shape
    assert np.abs(back - px).max() <= 1 / 65535  # rounding: <= 0.5/65535 plus float32 noise
    assert read_metadata(tmp_path / "a.png")["format"] == "uint16"
    # The codes are the rounded values.
    inp = oiio.ImageInput.open(str(tmp_path / "a.png"))
    codes = inp.read_image(oiio.UINT16)
    inp.close()
    np.testing.assert_array_equal(codes[::-1], np.rint(px.astype(np.float64) * 65535).astype(np.uint16))


def test_png_clamps(tmp_path):
    px = np.array([[[-0.5, 0.5, 1.5]]], dtype=np.float32)
    write_image(tmp_path / "c.png", px)
    np.testing.assert_allclose(read_image(tmp_path / "c.png"), [[[0.0, 32768 / 65535, 1.0]]], atol=1e-7)


@pytest.mark.parametrize("ext", [".tif", ".tiff"])
def test_tiff_round_trip(tmp_path, ext):
    px = _pixels(6, 8, 4)
    write_image(tmp_path / f"a{ext}", px)
    back = read_image(tmp_path / f"a{ext}")
    assert back.shape == px.shape and np.abs(back - px).max() <= 1 / 65535
    write_image(tmp_path / f"f{ext}", px, bit_depth="float")
    assert np.array_equal(read_image(tmp_path / f"f{ext}"), px)
    meta = read_metadata(tmp_path / f"f{ext}")
    assert meta["skin_shading:colorspace"] == "Non-Color"  # kept in ImageDescription


def test_single_channel_and_2d_input(tmp_path):
    px = _pixels(4, 3, 1)
    write_image(tmp_path / "g.exr", px[..., 0])
    back = read_image(tmp_path / "g.exr")
    assert back.shape == (4, 3, 1) and np.array_equal(back, px)


@pytest.mark.parametrize("ext", [".exr", ".png", ".tif"])
def test_row_zero_is_the_bottom(tmp_path, ext):
    h, w = 6, 4
    ramp = np.repeat(np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None], w, axis=1)
    px = np.repeat(ramp, 3, axis=2)  # row 0 (bottom) = 0, top row = 1
    write_image(tmp_path / f"r{ext}", px)
    back = read_image(tmp_path / f"r{ext}")
    np.testing.assert_allclose(back, px, atol=1 / 65535)
    # The file itself stores the top row first: OIIO's first scanline is the brightest.
    inp = oiio.ImageInput.open(str(tmp_path / f"r{ext}"))
    raw = inp.read_image(oiio.FLOAT)
    inp.close()
    assert raw[0].min() == pytest.approx(1.0, abs=1e-6)
    assert raw[-1].max() == pytest.approx(0.0, abs=1e-6)


#: OIIO 3.1 (Blender 5.2's, and the PyPI wheel of its venv) writes a PNG's colour space only as PNG
#: colour chunks and reads an EXR's back; 3.0 (Blender 4.2 to 5.0) kept it as a PNG text chunk.
OIIO_31 = oiio.VERSION >= 30100


def test_colorspace_and_metadata(tmp_path):
    meta = {"skin_shading:model": "ring", "count": 3, "axes": {"width": 5}}
    write_image(tmp_path / "m.png", _pixels(), metadata=meta)
    got = read_metadata(tmp_path / "m.png")
    if OIIO_31:
        # PNG has no "data" flag and OIIO 3.1 reads a PNG without colour chunks as sRGB
        # (srgb_rec709_scene): data is declared linear, a gAMA chunk of 1.0 (no transfer function).
        assert got["oiio:ColorSpace"] == "lin_rec709_scene"
    else:
        assert got["oiio:ColorSpace"] == "Raw"  # data: OIIO's built-in config's `data` role, in a text chunk
    assert got["skin_shading:colorspace"] == "Non-Color"
    assert got["skin_shading:model"] == "ring"
    assert got["count"] == "3" and got["axes"] == '{"width": 5}'  # written as strings (JSON)
    write_image(tmp_path / "m.exr", _pixels(), metadata=meta)
    got = read_metadata(tmp_path / "m.exr")
    assert got["skin_shading:colorspace"] == "Non-Color" and got["skin_shading:model"] == "ring"
    if OIIO_31:
        assert got["oiio:ColorSpace"] == "data"  # 3.1 keeps it: "Raw" is its colour interop ID `data`
    else:
        # OIIO 3.0's EXR reader reports linear for every EXR: data is linear, untransformed.
        assert got["oiio:ColorSpace"].lower().startswith("lin")


def test_colour_png_is_still_srgb(tmp_path):
    """The data rule changes data only: a PNG written as sRGB colour reads back as sRGB."""
    write_image(tmp_path / "c.png", _pixels(), colorspace="sRGB")
    got = read_metadata(tmp_path / "c.png")["oiio:ColorSpace"]
    assert got == ("srgb_rec709_scene" if OIIO_31 else "sRGB")


def test_oiio_colorspace_name_is_the_data_role():
    """The name written for data is the active colour config's ``data`` role or an alias of it: OIIO's
    built-in config (the PyPI wheel; the OIIO bundled with 4.2 to 5.0) names the role "Raw"; the OIIO
    bundled with Blender 5.2 defaults to Blender's own config, whose data role is "Non-Color", "Raw" an
    alias."""
    config = oiio.ColorConfig()
    data = config.getColorSpaceNameByRole("data")
    assert data in ("Raw", "Non-Color"), data
    assert config.equivalent(imagefile._OIIO_COLORSPACE["non-color"], data)
    assert not config.equivalent(imagefile._OIIO_COLORSPACE["non-color"], "sRGB")


def test_no_overwrite(tmp_path):
    target = tmp_path / "a.exr"
    write_image(target, _pixels(seed=1))
    before = target.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite"):
        write_image(target, _pixels(seed=2))
    assert target.read_bytes() == before
    write_image(target, _pixels(seed=2), overwrite=True)
    assert np.array_equal(read_image(target), _pixels(seed=2))
    assert _leftovers(tmp_path) == []


def test_permissions_follow_umask(tmp_path):
    target = tmp_path / "p.png"
    write_image(target, _pixels())
    mask = os.umask(0)
    os.umask(mask)
    if os.name == "posix":
        assert target.stat().st_mode & 0o777 == 0o666 & ~mask


class _FailingOutput:
    """Wraps an OIIO ImageOutput: writes half the scanlines for real, then fails."""

    def __init__(self, real, exc):
        self.real, self.exc = real, exc

    def __getattr__(self, name):
        return getattr(self.real, name)

    def write_scanlines(self, y0, y1, z, pixels):
        half = pixels.shape[0] // 2
        assert self.real.write_scanlines(y0, y0 + half, z, pixels[:half])
        raise self.exc


class _FakeOIIO:
    def __init__(self, exc):
        self.exc = exc

    def __getattr__(self, name):
        return getattr(oiio, name)

    @property
    def ImageOutput(self):
        exc = self.exc

        class _Factory:
            @staticmethod
            def create(*args):
                return _FailingOutput(oiio.ImageOutput.create(*args), exc)

        return _Factory


@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
@pytest.mark.parametrize("ext", [".exr", ".png"])
def test_interrupted_write_leaves_the_old_file(tmp_path, monkeypatch, exc, ext):
    target = tmp_path / f"lut{ext}"
    write_image(target, _pixels(32, 16, 3, seed=1))
    before = target.read_bytes()
    monkeypatch.setattr(imagefile, "_oiio", lambda: _FakeOIIO(exc))
    with pytest.raises(type(exc)):
        write_image(target, _pixels(32, 16, 3, seed=2), overwrite=True)
    assert target.read_bytes() == before
    assert _leftovers(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


def test_oiio_reported_failure_is_an_error(tmp_path, monkeypatch):
    class _Refusing:
        def __init__(self, real):
            self.real = real

        def __getattr__(self, name):
            return getattr(self.real, name)

        def write_scanlines(self, y0, y1, z, pixels):
            return False

        def geterror(self):
            return "simulated failure"

    class _Fake:
        def __getattr__(self, name):
            return getattr(oiio, name)

        class ImageOutput:
            @staticmethod
            def create(*args):
                return _Refusing(oiio.ImageOutput.create(*args))

    monkeypatch.setattr(imagefile, "_oiio", lambda: _Fake())
    with pytest.raises(ImageFileError, match="simulated failure"):
        write_image(tmp_path / "x.exr", _pixels())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_pixels_are_refused(tmp_path, bad):
    px = _pixels()
    px[3, 2, 1] = bad
    with pytest.raises(ValueError, match="NaN or infinite"):
        write_image(tmp_path / "n.exr", px)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("shape", [(4,), (2, 3, 5), (0, 3, 3), (2, 2, 2, 2)])
def test_bad_shapes_are_refused(tmp_path, shape):
    with pytest.raises(ValueError):
        write_image(tmp_path / "s.exr", np.zeros(shape, dtype=np.float32))


def test_missing_folder_is_not_created(tmp_path):
    target = tmp_path / "missing" / "a.exr"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_image(target, _pixels())
    assert not target.parent.exists()


def test_parent_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        write_image(tmp_path / "file" / "a.exr", _pixels())


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores folder permissions")
def test_unwritable_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(PermissionError, match="not writable"):
            write_image(folder / "a.exr", _pixels())
    finally:
        folder.chmod(0o755)


def test_unwritable_folder_message(tmp_path, monkeypatch):
    """Also where permissions cannot be dropped (root): the check runs before any writing."""
    monkeypatch.setattr(imagefile.os, "access", lambda *a, **k: False)
    with pytest.raises(PermissionError, match="not writable"):
        write_image(tmp_path / "a.exr", _pixels())


@pytest.mark.parametrize("name", ["a.jpg", "a.hdr", "a", "a.exr.bak"])
def test_unknown_extension(tmp_path, name):
    with pytest.raises(ValueError, match="unknown image extension"):
        write_image(tmp_path / name, _pixels())
    assert list(tmp_path.iterdir()) == []


def test_uppercase_extension(tmp_path):
    write_image(tmp_path / "A.EXR", _pixels())
    assert np.array_equal(read_image(tmp_path / "A.EXR"), _pixels())


@pytest.mark.parametrize("ext, depth", [(".png", "float"), (".exr", 16), (".tif", "half")])
def test_bad_bit_depth(tmp_path, ext, depth):
    with pytest.raises(ValueError, match="bit_depth"):
        write_image(tmp_path / f"a{ext}", _pixels(), bit_depth=depth)


def test_read_missing_and_corrupt(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "nope.exr")
    (tmp_path / "garbage.exr").write_bytes(b"not an image at all" * 10)
    with pytest.raises(ImageFileError, match="garbage.exr"):
        read_image(tmp_path / "garbage.exr")
    write_image(tmp_path / "whole.exr", _pixels(64, 64, 3))
    data = (tmp_path / "whole.exr").read_bytes()
    (tmp_path / "half.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageFileError, match="half.exr"):
        read_image(tmp_path / "half.exr")


def test_text_file_is_atomic_too(tmp_path):
    target = tmp_path / "a.json"
    imagefile.write_text(target, "{}\n")
    with pytest.raises(FileExistsError):
        imagefile.write_text(target, "[]\n")
    assert target.read_text() == "{}\n"
    imagefile.write_text(target, "[]\n", overwrite=True)
    assert target.read_text() == "[]\n"
    assert _leftovers(tmp_path) == []


def test_missing_openimageio_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "OpenImageIO", None)  # makes `import OpenImageIO` fail
    with pytest.raises(RuntimeError, match="expose_bundled_modules"):
        imagefile._oiio()
    with pytest.raises(RuntimeError, match="pip install openimageio"):
        read_image(__file__)


def test_writing_in_steps_gives_the_same_file_and_stopping_leaves_none(tmp_path, monkeypatch):
    """write_image_steps yields between bands of rows and writes what write_image writes (half floats
    included, converted band by band); closed before its end it leaves neither the file nor a temporary
    (a generator that wrote the file before its first step, or kept its temporary, fails)."""
    monkeypatch.setattr(imagefile, "_BAND_ROWS", 8)
    rng = np.random.default_rng(3)
    pixels = rng.random((37, 21, 3)).astype(np.float32)
    whole = write_image(tmp_path / "whole.exr", pixels, bit_depth="half")
    steps = imagefile.write_image_steps(tmp_path / "steps.exr", pixels, bit_depth="half")
    fractions = list(_drain(steps))
    assert len(fractions) == 5 and fractions[-1] == 1.0
    np.testing.assert_array_equal(read_image(tmp_path / "steps.exr"), read_image(whole))
    np.testing.assert_array_equal(read_image(whole), pixels.astype(np.float16).astype(np.float32))
    stopped = imagefile.write_image_steps(tmp_path / "stopped.exr", pixels)
    next(stopped)
    next(stopped)
    stopped.close()
    assert not (tmp_path / "stopped.exr").exists() and _leftovers(tmp_path) == []


def _drain(steps):
    while True:
        try:
            yield next(steps)
        except StopIteration:
            return
