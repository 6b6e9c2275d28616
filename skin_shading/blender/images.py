"""LUTs as Blender images: float, Non-Color, packed into the .blend.

Each skin material owns its LUT images (``Skin LUT · <material>``, ``Skin Shadow LUT · <material>``):
what they hold is tagged on the image (``skin_shading_lut``), and a new LUT (another profile, size or
file) is written into the same image in place, so the material's nodes do not change
(``refresh_profile``: after a profile change).  ``load_lut``: the table a material asks for, from a file
or generated.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import bpy
import numpy as np

from ..core import lut as lut_core
from ..core import profile as profile_core
from ..errors import SkinShadingError
from . import options as options_module
from .surface import MATERIAL_MM_PER_UNIT_KEY, group_node

#: Custom property on the image: the LUT's parameters, to find it again and reuse it.
LUT_KEY = "skin_shading_lut"


def image_from_lut(lut: lut_core.Lut) -> bpy.types.Image:
    """An image of its own holding ``lut`` (named by its size and a digest of its pixels, reused when the
    same table is asked for again): for a group used by hand, outside a skin material."""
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


# -- the LUT a material asks for -----------------------------------------------------------------------

def _digest(data) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def profile_digest(profile) -> str:
    return _digest(json.dumps(profile.to_dict(), sort_keys=True).encode())


def load_lut(lut_path=None, size=256, model="ring", min_radius_mm=1.0, profile=None) -> lut_core.Lut:
    """The LUT from a file (with its JSON sidecar if present) or generated for ``profile``."""
    profile = profile or profile_core.DEON_SKIN
    if lut_path is None:
        try:
            return lut_core.generate(size, size, model=model, min_radius_mm=min_radius_mm, profile=profile)
        except ValueError as ex:
            raise SkinShadingError(str(ex)) from ex
    path = Path(lut_path)
    data = load_lut_file(path)
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        try:
            meta = json.loads(sidecar.read_text())
            min_radius_mm = float(meta["axes"]["min_radius_mm"])
            model = meta.get("model", model)
        except (ValueError, KeyError, TypeError) as ex:
            raise SkinShadingError(f"the LUT sidecar {sidecar} is malformed: {ex}") from ex
    height, width, _ = data.shape
    try:
        axes = lut_core.LutAxes(width, height, min_radius_mm)
    except ValueError as ex:
        raise SkinShadingError(f"{path}: {ex}") from ex
    return lut_core.Lut(data=data, axes=axes, model=model, meta={"source": str(path), "digest": _digest(data.tobytes())})


def lut_key(lut: lut_core.Lut, profile) -> str:
    """What a LUT image holds: a file's pixels (by digest) or a generated table's parameters."""
    axes = lut.axes
    if "source" in lut.meta:
        return f"file:{Path(lut.meta['source']).name}:{lut.meta['digest']}:r{axes.min_radius_mm:g}"
    return f"{lut.model}:{axes.width}x{axes.height}:r{axes.min_radius_mm:g}:{profile_digest(profile)}"


# -- a profile change ---------------------------------------------------------------------------------

def refresh_profile(material) -> bool:
    """After a profile change: the material's LUT images and Cycles radius updated in place (no node
    changes, so EEVEE recompiles nothing).  Returns False when the material must be applied again
    (its LUT comes from a file, or it has no group yet)."""
    options = options_module.read(material)
    group = group_node(material)
    if options is None or group is None or group.node_tree is None:
        return False
    profile = options_module.profile_for(options)
    inner = group.node_tree
    if any(node.type == "GROUP" and node.name.startswith("Transmission ") for node in inner.nodes):
        return False  # the transmission group holds the profile's Gaussians as constants: rebuild
    if options.lut_sampling == "analytic":
        return False  # the closed form's coefficients are fitted to the profile's LUT: rebuild
    for node in _image_nodes(inner):
        image = node.image
        key = image.get(LUT_KEY, "") if image is not None else ""
        if key.startswith("shadow:"):
            owned_shadow_lut_image(image.name, lut_core.ShadowLutAxes(), profile, profile_digest(profile))
        elif image is not None and key and not key.startswith("file:"):
            width, height = image.size
            lut = load_lut(None, width, options.lut_model, options.min_radius_mm, profile)
            if (width, height) == (lut.axes.width, lut.axes.height):
                owned_lut_image(image.name, lut.data, lut_key(lut, profile))
    radius = inner.nodes.get("Profile Radius")
    mm_per_unit = float(material.get(MATERIAL_MM_PER_UNIT_KEY, 1000.0))
    if radius is not None:
        for name, r in zip(("X", "Y", "Z"), profile.mean_distance_mm()):
            radius.inputs[name].default_value = float(r) / mm_per_unit
    return True


def _image_nodes(tree, seen=None):
    """Image Texture nodes in ``tree`` and the groups inside it."""
    seen = seen if seen is not None else set()
    if tree.as_pointer() in seen:
        return []
    seen.add(tree.as_pointer())
    found = []
    for node in tree.nodes:
        if node.type == "TEX_IMAGE":
            found.append(node)
        elif node.type == "GROUP" and node.node_tree is not None:
            found += _image_nodes(node.node_tree, seen)
    return found
