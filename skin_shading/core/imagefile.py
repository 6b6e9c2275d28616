"""Reading and writing data images (LUTs, baked maps) with OpenImageIO, atomically.

No bpy here.  Pixel arrays use Blender's convention: float (H, W, C) with row 0
at the BOTTOM of the image.  Files store the top row first, so rows are flipped
on the way out and back in.

Formats, chosen by the file extension:

``.exr``
    float32 (default, lossless) or ``bit_depth="half"``; zip compression.
``.png``
    16-bit unsigned (default) or ``bit_depth=8``; values clamped to [0, 1] and
    rounded to the nearest code, so the error is at most 0.5/65535.
``.tif`` / ``.tiff``
    16-bit unsigned (default) or ``bit_depth="float"``; zip compression.

Colour space.  These files hold data, not colour: the LUT's values must reach
the shader unchanged.  ``colorspace="Non-Color"`` (Blender's name) is written
as ``oiio:ColorSpace = "Raw"``: the ``data`` role of OpenImageIO's built-in
OCIO config (the ACES studio config OIIO 3.0 and 3.1 ship) and an alias of
``Non-Color``, the ``data`` role of Blender's own config (the default config of
the OIIO bundled with Blender 5.2), so every reader takes it as "no transform".
The name the caller gave is also stored as the ``skin_shading:colorspace``
attribute.  What survives on disk depends on the format and on OIIO:

* PNG, OIIO 3.0 (Blender 4.2 to 5.0): ``oiio:ColorSpace`` goes into a text
  chunk and reads back as ``Raw``.
* PNG, OIIO 3.1 (Blender 5.2): the writer keeps the colour space only as PNG's
  own colour chunks (sRGB, gAMA, cICP; ``oiio:*`` attributes are no longer
  written as text) and the reader takes a PNG without any of them for sRGB.
  PNG has no "data" flag, so "Raw" would come back as ``srgb_rec709_scene``:
  a data image taken for sRGB.  Data is written as ``lin_rec709_scene``
  instead, a gAMA chunk of 1.0 (linear: no transfer function, what data
  needs), and reads back as ``lin_rec709_scene``.
* OpenEXR keeps ``skin_shading:*`` attributes; OIIO 3.0's EXR reader reports
  every EXR as linear (EXR had no "data" flag), OIIO 3.1's stores the colour
  space and reports "Raw" as ``data`` (its colour interop ID for data).
* TIFF keeps no custom attributes, so there they go, as JSON, into
  ``ImageDescription``.

``read_metadata`` gives the attributes back in one dict for every format.

Writing never leaves a half-written file under the final name: the image is
written to a temporary file in the same folder and moved into place with
``os.replace`` (atomic on POSIX and on Windows within one volume); on any
failure, interruption included, the temporary is removed and an existing file
is left untouched.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .steps import run as _run

__all__ = [
    "SUPPORTED_EXTENSIONS",
    "ImageFileError",
    "read_image",
    "read_image_steps",
    "read_metadata",
    "write_image",
    "write_image_steps",
    "write_text",
]

#: extension -> (OIIO format name, default bit depth, allowed bit depths)
_FORMATS = {
    ".exr": ("openexr", "float", ("float", "half")),
    ".png": ("png", 16, (16, 8)),
    ".tif": ("tiff", 16, (16, 8, "float")),
    ".tiff": ("tiff", 16, (16, 8, "float")),
}
SUPPORTED_EXTENSIONS = tuple(_FORMATS)

#: Caller's colour-space name -> the name written as oiio:ColorSpace.
_OIIO_COLORSPACE = {
    "non-color": "Raw",
    "raw": "Raw",
    "data": "Raw",
    "linear": "lin_rec709",
    "linear rec.709": "lin_rec709",
    "srgb": "sRGB",
}
#: What a data PNG declares with OIIO 3.1+, which writes no "Raw" into a PNG (the module docstring):
#: linear (a gAMA chunk of 1.0), never the sRGB a PNG without colour chunks is read as.
_PNG_DATA_COLORSPACE = "lin_rec709_scene"

_COLORSPACE_KEY = "skin_shading:colorspace"
#: Rows written per call to OpenImageIO (a few tenths of a second at 8192 wide).
_BAND_ROWS = 512


class ImageFileError(OSError):
    """An image file that cannot be written or read (the message says which and why)."""


def _oiio():
    """The OpenImageIO module, imported on first use."""
    try:
        import OpenImageIO
    except ImportError as ex:
        raise RuntimeError(
            f"OpenImageIO is not available: {ex}. In Blender 4.4+ call "
            "bpy.utils.expose_bundled_modules() first; outside Blender "
            "pip install openimageio==3.0.*"
        ) from ex
    return OpenImageIO


def _format_for(path: Path):
    ext = path.suffix.lower()
    try:
        return _FORMATS[ext]
    except KeyError:
        raise ValueError(
            f"cannot write {path.name!r}: unknown image extension {path.suffix!r}; "
            f"use one of {', '.join(SUPPORTED_EXTENSIONS)}"
        ) from None


def _oiio_colorspace(oiio, colorspace: str, fmt_name: str) -> str:
    """The ``oiio:ColorSpace`` to write for the caller's ``colorspace`` in a ``fmt_name`` file."""
    name = _OIIO_COLORSPACE.get(colorspace.lower(), colorspace)
    if name == "Raw" and fmt_name == "png" and getattr(oiio, "VERSION", 0) >= 30100:
        return _PNG_DATA_COLORSPACE
    return name


def _normalise_bit_depth(bit_depth):
    if bit_depth in (32, "32", "float32"):
        return "float"
    if bit_depth in ("16", "uint16"):
        return 16
    if bit_depth in ("8", "uint8"):
        return 8
    if bit_depth in ("float16",):
        return "half"
    return bit_depth


def _check_target(path: Path, overwrite: bool) -> None:
    folder = path.parent
    if not folder.exists():
        raise FileNotFoundError(
            f"cannot write {path}: the folder {folder} does not exist (it is not created)"
        )
    if not folder.is_dir():
        raise NotADirectoryError(f"cannot write {path}: {folder} is not a folder")
    if path.is_dir():
        raise IsADirectoryError(f"cannot write {path}: it is a folder")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True (or --overwrite) to replace it")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot write {path}: the folder {folder} is not writable")


def _new_mode(path: Path) -> int:
    """Permissions for the new file: the old file's, else 0o666 less the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _atomic_write(path: Path, overwrite: bool, write_to) -> Path:
    """Call ``write_to(tmp_path)`` on a temporary next to ``path``, then move it into place."""

    def steps(tmp):
        write_to(tmp)
        return
        yield

    return _run(_atomic_write_steps(path, overwrite, steps))




def _atomic_write_steps(path: Path, overwrite: bool, write_steps):
    """:func:`_atomic_write` with ``write_steps(tmp_path)`` a generator, whose steps this yields; the
    temporary is removed when the writing fails or the generator is closed before its end."""
    _check_target(path, overwrite)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix)
    except OSError as ex:
        raise type(ex)(ex.errno, f"cannot write into {path.parent}: {ex.strerror}", str(path.parent)) from ex
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield from write_steps(tmp)
        os.chmod(tmp, _new_mode(path))
        if overwrite:
            os.replace(tmp, path)
        else:
            # Refuse, atomically, a file that appeared while we were writing.
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(
                    f"{path} already exists; pass overwrite=True (or --overwrite) to replace it"
                ) from None
            except OSError:  # no hard links on this file system: best effort
                if path.exists():
                    raise FileExistsError(
                        f"{path} already exists; pass overwrite=True (or --overwrite) to replace it"
                    ) from None
                os.replace(tmp, path)
            else:
                tmp.unlink()
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    return path


def write_text(path, text: str, *, overwrite: bool = False) -> Path:
    """Write a UTF-8 text file atomically, with the same rules as ``write_image``."""
    path = Path(path)

    def write_to(tmp: Path):
        with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())

    return _atomic_write(path, overwrite, write_to)


def write_image(
    path, pixels, *, overwrite=False, colorspace="Non-Color", bit_depth=None, metadata=None, compression="zip"
) -> Path:
    """Write float ``pixels`` (H, W, C), row 0 at the bottom, to ``path``; returns the path.
    :func:`write_image_steps` is the same as a generator.

    The format follows the extension (``.exr`` float32, ``.png`` 16-bit,
    ``.tif``/``.tiff`` 16-bit or ``bit_depth="float"``).  ``metadata`` is a
    dict written as string attributes (its keys as given).  ``compression``: the EXR and TIFF
    compression (OpenImageIO's names: "zip" by default; "rle" and "piz" write several times faster,
    both lossless).  Float pixels are converted without a float64 copy.  Raises
    ``FileExistsError`` if the file exists and ``overwrite`` is false,
    ``FileNotFoundError`` if the folder does not exist, ``ValueError`` for NaN
    or infinite pixels, a bad shape, an unknown extension or bit depth,
    ``ImageFileError`` (an ``OSError``) if OpenImageIO fails.
    """
    return _run(write_image_steps(path, pixels, overwrite=overwrite, colorspace=colorspace,
                                  bit_depth=bit_depth, metadata=metadata, compression=compression))


def write_image_steps(
    path, pixels, *, overwrite=False, colorspace="Non-Color", bit_depth=None, metadata=None, compression="zip"
):
    """:func:`write_image` as a generator: yields the fraction of the rows written after each band of
    ``_BAND_ROWS`` rows (a bake keeps the file in steps: an 8192^2 map takes seconds), returns the path.
    Each band is converted to the file's type on its own: no copy of the whole image is made (float
    and half-float pixels are written as they are).  Closed before its end, it leaves no file."""
    path = Path(path)
    fmt_name, default_depth, allowed = _format_for(path)
    depth = default_depth if bit_depth is None else _normalise_bit_depth(bit_depth)
    if depth not in allowed:
        raise ValueError(f"{path.suffix} files can be written with bit_depth in {allowed}, not {bit_depth!r}")

    data = np.asarray(pixels)
    if data.ndim == 2:
        data = data[..., None]
    if data.ndim != 3 or data.shape[0] < 1 or data.shape[1] < 1 or not 1 <= data.shape[2] <= 4:
        raise ValueError(
            f"pixels must have shape (height, width, channels) with 1-4 channels, got {data.shape}"
        )
    if not np.issubdtype(data.dtype, np.number) or np.issubdtype(data.dtype, np.complexfloating):
        raise ValueError(f"pixels must be real numbers, got dtype {data.dtype}")
    if not np.issubdtype(data.dtype, np.floating):
        data = data.astype(np.float64)
    height, width, channels = data.shape
    bad = sum(int(np.count_nonzero(~np.isfinite(data[y0:y0 + _BAND_ROWS])))
              for y0 in range(0, height, _BAND_ROWS))
    if bad:
        raise ValueError(f"refusing to write {path.name}: {bad} pixel values are NaN or infinite")
    if not isinstance(colorspace, str) or not colorspace:
        raise ValueError("colorspace must be a non-empty string, e.g. 'Non-Color'")

    rows = data[::-1]  # files store the top row first
    if depth == "float":
        typedesc = "float"
    elif depth == "half":
        typedesc = "half"
        with np.errstate(over="ignore"):
            if any(not np.all(np.isfinite(rows[y0:y0 + _BAND_ROWS].astype(np.float16)))
                   for y0 in range(0, height, _BAND_ROWS)):
                raise ValueError(f"refusing to write {path.name}: values overflow half float")
    else:
        top = 2**depth - 1
        typedesc = "uint16" if depth == 16 else "uint8"

    def band(y0, y1):
        if depth == "float":
            return np.ascontiguousarray(rows[y0:y1], dtype=np.float32)
        if depth == "half":
            return np.ascontiguousarray(rows[y0:y1], dtype=np.float16)
        return np.ascontiguousarray(np.rint(np.clip(rows[y0:y1], 0.0, 1.0) * top),
                                    dtype=np.uint16 if depth == 16 else np.uint8)

    attributes = {_COLORSPACE_KEY: colorspace}
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"metadata keys must be non-empty strings, got {key!r}")
        attributes[key] = value if isinstance(value, str) else json.dumps(value)

    oiio = _oiio()

    def write_steps(tmp: Path):
        out = oiio.ImageOutput.create(fmt_name)
        if out is None:
            raise ImageFileError(f"OpenImageIO cannot write {fmt_name} files: {oiio.geterror()}")
        spec = oiio.ImageSpec(width, height, channels, typedesc)
        spec.attribute("oiio:ColorSpace", _oiio_colorspace(oiio, colorspace, fmt_name))
        if fmt_name in ("openexr", "tiff"):
            spec.attribute("compression", compression)
        if fmt_name == "tiff":
            spec.attribute("ImageDescription", json.dumps(attributes, sort_keys=True))
        for key, value in attributes.items():
            spec.attribute(key, value)
        if not out.open(str(tmp), spec):
            raise ImageFileError(f"cannot write {path}: {out.geterror() or oiio.geterror()}")
        try:
            # In bands of rows: a signal (Ctrl-C) is handled between two, not after a whole 8K image.
            for y0 in range(0, height, _BAND_ROWS):
                y1 = min(y0 + _BAND_ROWS, height)
                if not out.write_scanlines(y0, y1, 0, band(y0, y1)):
                    raise ImageFileError(f"cannot write {path}: {out.geterror() or oiio.geterror()}")
                yield y1 / height
        finally:
            closed = out.close()
        if not closed:
            raise ImageFileError(f"cannot finish writing {path}: {out.geterror() or oiio.geterror()}")

    return (yield from _atomic_write_steps(path, overwrite, write_steps))


def _open_input(path: Path):
    if not path.exists():
        raise FileNotFoundError(f"image file not found: {path}")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not an image file")
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ImageFileError(
            f"cannot read {path}: not a readable image ({oiio.geterror() or 'unknown format'})"
        )
    return oiio, inp


def read_image(path) -> np.ndarray:
    """Read an image into float32 (H, W, C), row 0 at the bottom (Blender's convention).

    Integer formats are scaled to [0, 1].  Raises ``FileNotFoundError`` for a
    missing file and ``ImageFileError`` (an ``OSError``) for an unreadable,
    truncated or corrupt one.  :func:`read_image_steps` is the same as a generator.
    """
    return _run(read_image_steps(path))


def read_image_steps(path):
    """:func:`read_image` as a generator: yields the fraction of the rows read after each band of
    ``_BAND_ROWS`` rows (an 8192^2 map takes seconds to decode), returns the pixels."""
    path = Path(path)
    oiio, inp = _open_input(path)
    try:
        spec = inp.spec()
        height, width, channels = spec.height, spec.width, spec.nchannels
        pixels = np.empty((height, width, channels), dtype=np.float32)
        for y0 in range(0, height, _BAND_ROWS):
            y1 = min(y0 + _BAND_ROWS, height)
            band = inp.read_scanlines(spec.y + y0, spec.y + y1, spec.z, 0, channels, oiio.FLOAT)
            error = inp.geterror()
            if band is None or error:
                reason = error or oiio.geterror() or "truncated or corrupt file"
                raise ImageFileError(f"cannot read the pixels of {path}: {reason}")
            # The file's top row first: its rows y0..y1 are rows height-y1..height-y0 here, flipped.
            band = np.asarray(band, dtype=np.float32).reshape(y1 - y0, width, channels)
            pixels[height - y1:height - y0] = band[::-1]
            yield y1 / height
    finally:
        inp.close()
    return pixels


def read_metadata(path) -> dict:
    """The file's attributes as a dict (OIIO names), plus those kept in a TIFF's ``ImageDescription``."""
    path = Path(path)
    _, inp = _open_input(path)
    try:
        spec = inp.spec()
        attrs = {
            "width": spec.width,
            "height": spec.height,
            "nchannels": spec.nchannels,
            "format": str(spec.format),
        }
        for attrib in spec.extra_attribs:
            attrs[attrib.name] = spec.getattribute(attrib.name)
    finally:
        inp.close()
    description = attrs.get("ImageDescription")
    if isinstance(description, str) and description.startswith("{"):
        try:
            extra = json.loads(description)
        except ValueError:
            extra = {}
        if isinstance(extra, dict):
            for key, value in extra.items():
                attrs.setdefault(key, value)
    return attrs
