"""The bake's memory check: ``core.budget``'s estimate for the mesh just read, against what the machine has.

Called by ``bake.bake_steps`` once the evaluated mesh is read (its triangle and vertex counts are known)
and before anything is computed: a bake that would not fit is refused with the estimate and a size that
fits, and the file is left as it was.
"""

from __future__ import annotations

from ..core import budget
from ..errors import SkinShadingError
from .surface import find_normal_map

#: The bake's own UV map (``bake.BAKE_UV_MAP``; not imported: bake imports this module).
_BAKE_UV_MAP = "SkinBake"


def normal_size(obj, settings):
    """(width, height) of the detailed normal map the bake softens, or None (no normals asked for, or no
    map: the bake says so itself)."""
    if "normals" not in settings.maps:
        return None
    if settings.normal_map_path:
        try:
            from ..core import imagefile
            from . import images
            from .bake_store import tile_files

            images.expose_openimageio()
            oiio = imagefile._oiio()
            # A UDIM path (``<UDIM>``): its largest tile (the normals are softened a tile at a time).
            sizes = []
            for path in tile_files(str(settings.normal_map_path)).values():
                source = oiio.ImageInput.open(str(path))
                if source is None:
                    oiio.geterror()  # (taken, so that OpenImageIO does not print it at exit: the bake reports it)
                    continue
                try:
                    spec = source.spec()
                    sizes.append((int(spec.width), int(spec.height)))
                finally:
                    source.close()
            return max(sizes, key=lambda wh: wh[0] * wh[1]) if sizes else None
        except Exception:  # unreadable: the bake reports it
            return None
    image, _ = find_normal_map(obj)
    if image is None or image.size[0] == 0:
        return None
    return (int(image.size[0]), int(image.size[1]))


def uv_tiles(obj, arrays) -> int:
    """UDIM tiles the bake's UV map uses (``core.udim.tile_layout``); 1 when there is no such map yet (a new
    layout fills one tile)."""
    active = obj.data.uv_layers.active
    name = _BAKE_UV_MAP if _BAKE_UV_MAP in arrays.uv_names else (active.name if active is not None else None)
    if name is None or name not in arrays.uv_names or arrays.mesh is None:
        return 1
    return max(1, len(arrays.tiles(name).tiles))  # kept by MeshArrays: the bake reads the same


def bake_estimate(obj, arrays, settings) -> budget.Estimate:
    return budget.estimate(len(arrays.triangles), len(arrays.vertices_mm), int(settings.size),
                           tiles=uv_tiles(obj, arrays), maps=tuple(settings.maps),
                           normal_size=normal_size(obj, settings))


def check_bake(obj, arrays, settings, notes) -> budget.Estimate:
    """Refuse (SkinShadingError) a bake whose estimate exceeds the available memory; a note when that is
    unknown.  Returns the estimate."""
    est = bake_estimate(obj, arrays, settings)
    available = budget.available_bytes()
    if available is None:
        notes.append(f"available memory unknown: not checked against the bake's estimate "
                     f"({budget.format_bytes(est.total)})")
        return est
    message = budget.refusal(est, available)
    if message:
        raise SkinShadingError(f"'{obj.name}': {message}")
    return est
