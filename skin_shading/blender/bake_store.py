"""Where a bake keeps its maps: private temporary files until it ends, then packed images in the .blend.

A bake computes every map before it changes anything (``bake.py``).  Holding 4096^2 maps of
several UDIM tiles in memory until then would cost gigabytes, so each map tile goes to an EXR file
in a private temporary folder as soon as it is computed (:class:`MapStore`), and the numpy array
is dropped.  At the end the export reads the files back, and the .blend gets images loaded from them
and packed (:func:`store_image`): Blender keeps a packed file as its compressed bytes until a
render or the UI decodes it, and a UDIM image can only be made from tile files anyway
(``UDIMTile`` has no pixels, ``image.pixels`` reaches the first tile only).  Closing the store
removes the folder, whatever happened.

Precision: curvature, its direction and thickness are kept as float32 (exact); the softened
normal maps as half float (the encoded value n * 0.5 + 0.5 in [0, 1] to within 2.4e-4, about
0.03 degrees, finer than the 8-bit normal maps they are made from).

Reading a tiled normal map (:func:`image_tiles`): each tile from its packed file or from its file
on disk (the ``<UDIM>`` or ``<UVTILE>`` token of the image's path replaced), through OpenImageIO.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..core import imagefile, udim
from ..errors import SkinShadingError
from . import images

#: Custom property marking the images the bakes made (only those are ever replaced).
BAKED_IMAGE_KEY = "skin_shading_baked"
#: Map names (their MapStore keys) kept as half float.
HALF_MAPS = ("normal_R", "normal_G", "normal_B")


class MapStore:
    """Computed map tiles in a private temporary folder: ``put`` writes, ``read`` reads back,
    ``close`` removes everything (also as a context manager)."""

    def __init__(self):
        images.expose_openimageio()
        self.folder = Path(tempfile.mkdtemp(prefix="skin_bake_"))
        self._tiles: dict = {}  # key -> {tile: (path, (W, H))}

    def put(self, key: str, tile: int, pixels) -> None:
        """Keep ``pixels`` (H, W, C): float (the softened normals come as float16, kept as they are), or uint16
        holding [0, 1] x 65535."""
        for _ in self.put_steps(key, tile, pixels):
            pass

    def put_steps(self, key: str, tile: int, pixels):
        """:meth:`put` as a generator yielding the fraction written (an 8192^2 map takes seconds)."""
        pixels = np.asarray(pixels)
        half = key in HALF_MAPS
        if pixels.dtype == np.uint16:  # converted band by band, straight to what the file holds
            encoded = pixels
            pixels = np.empty(encoded.shape, dtype=np.float16 if half else np.float32)
            for y0 in range(0, len(encoded), 512):
                pixels[y0:y0 + 512] = encoded[y0:y0 + 512] * np.float32(1.0 / 65535.0)
            del encoded
        path = self.folder / udim.tile_path(key, tile, "exr")
        yield from imagefile.write_image_steps(path, pixels, overwrite=True,
                                               bit_depth="half" if half else "float",
                                               compression="piz" if half else "rle")
        self._tiles.setdefault(key, {})[int(tile)] = (path, (pixels.shape[1], pixels.shape[0]))

    def __contains__(self, key) -> bool:
        return key in self._tiles

    def tiles(self, key) -> list:
        return sorted(self._tiles.get(key, {}))

    def path(self, key, tile) -> Path:
        return self._tiles[key][int(tile)][0]

    def size(self, key, tile) -> tuple:
        return self._tiles[key][int(tile)][1]

    def read(self, key, tile) -> np.ndarray:
        return imagefile.read_image(self.path(key, tile))

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        self._tiles.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def store_image(name: str, store: MapStore, key: str, tiled: bool):
    """Create or replace the float, Non-Color, packed image ``name`` from the store's tiles of ``key``.

    ``tiled``: a UDIM image (source TILED) even if only one tile is used.  An image this extension
    baked before is replaced everywhere it is used (``user_remap``: materials follow); a user's image
    that happens to have the name is left alone (the new image gets Blender's ``.001`` suffix)."""
    tiles = store.tiles(key)
    image = bpy.data.images.load(str(store.path(key, tiles[0])), check_existing=False)
    try:
        if tiled:
            image.source = "TILED"
            found = sorted(t.number for t in image.tiles)
            if found != tiles:
                raise SkinShadingError(f"Blender found the tiles {found} for '{name}', not {tiles}")
        image.colorspace_settings.is_data = True
        image.pack()
    except Exception:
        bpy.data.images.remove(image)
        raise
    image[BAKED_IMAGE_KEY] = True
    old = bpy.data.images.get(name)
    if old is not None and old.get(BAKED_IMAGE_KEY):
        old.user_remap(image)
        bpy.data.images.remove(old)
    image.name = name
    # Unpacking writes next to the .blend, in Blender's own place for packed images.
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
    image.filepath_raw = f"//textures/{stem}.<UDIM>.exr" if tiled else f"//textures/{stem}.exr"
    return image


def _tile_file(image, number: int) -> Path:
    raw = bpy.path.abspath(image.filepath_raw, library=image.library)
    i, j = udim.tile_origin(number)
    path = raw.replace("<UDIM>", str(number)).replace("<UVTILE>", f"u{i + 1}_v{j + 1}")
    return Path(path)


def image_tiles(image) -> dict:
    """{tile number: loader} for a TILED image: each loader returns the tile's pixels, float32
    (H, W, C), row 0 at the bottom, read from its packed file or its file on disk."""
    images.expose_openimageio()
    packed = {getattr(p, "tile_number", udim.FIRST_TILE): p.packed_file for p in image.packed_files}

    def loader(number):
        def load():
            try:
                if number in packed:
                    fd, tmp = tempfile.mkstemp(suffix=Path(image.filepath_raw).suffix or ".png")
                    try:
                        with os.fdopen(fd, "wb") as handle:
                            handle.write(packed[number].data)
                        return imagefile.read_image(tmp)
                    finally:
                        os.unlink(tmp)
                return imagefile.read_image(_tile_file(image, number))
            except Exception as ex:  # OIIO raises its own types for corrupt files
                raise SkinShadingError(f"cannot read tile {number} of the normal map '{image.name}': {ex}") from ex
        return load

    return {t.number: loader(t.number) for t in image.tiles}


def tile_files(path: str) -> dict:
    """{tile number: Path} of a normal map file: a path with a ``<UDIM>`` token names every
    ``<stem>.<number>.<ext>`` beside it (none found: {}); any other path is tile 1001."""
    if "<UDIM>" not in path:
        return {udim.FIRST_TILE: Path(path)}
    head, tail = path.split("<UDIM>", 1)
    folder = Path(head).parent
    prefix = Path(head).name
    return {int(entry.name[len(prefix):len(prefix) + 4]): entry
            for entry in sorted(folder.glob(f"{prefix}[0-9][0-9][0-9][0-9]{tail}"))}


def file_tiles(path: str) -> dict:
    """{tile number: loader} for a normal map file (:func:`tile_files`)."""
    images.expose_openimageio()

    def loader(p):
        def load():
            try:
                return imagefile.read_image(p)
            except Exception as ex:
                raise SkinShadingError(f"cannot read the normal map {p}: {ex}") from ex
        return load

    found = {number: loader(entry) for number, entry in tile_files(path).items()}
    if not found:
        head, tail = path.split("<UDIM>", 1)
        prefix = Path(head).name
        raise SkinShadingError(f"no tiles of the normal map {path} found (expected {prefix}1001{tail} ...)")
    return found
