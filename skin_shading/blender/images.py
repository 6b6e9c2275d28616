"""LUTs as Blender images: float, Non-Color, packed into the .blend.

Each skin material owns its LUT images (``Skin LUT · <material>``, ``Skin Shadow LUT · <material>``):
what they hold is tagged on the image (``skin_shading_lut``), and a new LUT (another profile, size or
file) is written into the same image in place, so the material's nodes do not change.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import lut as lut_core
from ..errors import SkinShadingError

#: Custom property on the image: the LUT's parameters, to find it again and reuse it.
LUT_KEY = "skin_shading_lut"


def image_from_lut(lut: lut_core.Lut) -> bpy.types.Image:
    """An image of its own holding ``lut`` (named by its size and a digest of its pixels, reused when the
    same table is asked for again): for a group used by hand, outside a skin material."""
    import hashlib

    height, width, _ = lut.data.shape
    digest = hashlib.sha256(np.ascontiguousarray(lut.data, dtype=np.float32).tobytes()).hexdigest()[:12]
    return owned_lut_image(f"Skin LUT {lut.model} {width}x{height} {digest[:8]}", lut.data, f"table:{digest}")


def owned_lut_image(name: str, rgb, key: str) -> bpy.types.Image:
    """The image ``name`` holding ``rgb`` (H, W, 3), tagged ``key``: created, or rewritten in place when it
    holds something else.  Refuses an image of the user's with that name."""
    height, width, _ = rgb.shape
    image = bpy.data.images.get(name)
    if image is not None and LUT_KEY not in image:
        raise SkinShadingError(f"an image named '{name}' exists and was not made by Skin Shading: rename it "
                               "and apply again")
    if image is not None and image.get(LUT_KEY) == key and tuple(image.size) == (width, height):
        return image
    created = image is None
    if created:
        image = bpy.data.images.new(name, width, height, alpha=False, float_buffer=True)
    try:
        if tuple(image.size) != (width, height):
            image.scale(width, height)
        if not image.colorspace_settings.is_data:  # set before the pixels: a colour-space change reloads
            image.colorspace_settings.is_data = True
        rgba = np.ones((height, width, 4), dtype=np.float32)
        rgba[..., :3] = rgb
        image.pixels.foreach_set(rgba.ravel())
        image.update()
        image.pack()  # generated float images are packed as EXR: the .blend keeps the LUT
        image[LUT_KEY] = key
    except Exception:
        if created:
            bpy.data.images.remove(image)
        raise
    return image


def owned_shadow_lut_image(name: str, axes, profile, profile_key: str) -> bpy.types.Image:
    """The penumbra scattering LUT of ``profile`` in the image ``name`` (see ``owned_lut_image``)."""
    key = f"shadow:{axes.width}x{axes.height}:{axes.min_width_mm:g}-{axes.max_width_mm:g}:{profile_key}"
    image = bpy.data.images.get(name)
    if image is not None and image.get(LUT_KEY) == key and tuple(image.size) == (axes.width, axes.height):
        return image  # found before the table is computed
    return owned_lut_image(name, lut_core.generate_shadow_lut(axes, profile=profile), key)


def expose_openimageio() -> None:
    """Make Blender's bundled OpenImageIO importable (4.4+); 4.2 needs the PyPI wheel instead."""
    if hasattr(bpy.utils, "expose_bundled_modules"):
        bpy.utils.expose_bundled_modules()


def load_lut_file(path) -> np.ndarray:
    """Read a LUT file (EXR, PNG, TIFF) into float32 (H, W, 3), row 0 at the bottom; clear errors."""
    from ..core import imagefile

    expose_openimageio()
    try:
        pixels = imagefile.read_image(path)
    except FileNotFoundError as ex:
        raise SkinShadingError(f"LUT file not found: {path}") from ex
    except Exception as ex:  # OpenImageIO raises its own types for corrupt files
        raise SkinShadingError(f"cannot read the LUT file {path}: {ex}") from ex
    if pixels.ndim != 3 or pixels.shape[2] < 3 or min(pixels.shape[:2]) < 2:
        raise SkinShadingError(f"{path} is not an RGB LUT (shape {pixels.shape})")
    rgb = pixels[..., :3]
    if not np.all(np.isfinite(rgb)) or rgb.min() < 0 or rgb.max() > 1:
        raise SkinShadingError(f"{path} has values outside [0, 1] or NaN: not a diffusion LUT")
    return np.ascontiguousarray(rgb, dtype=np.float32)
