"""UDIM tiles of a UV layout (numpy only, no bpy).

Blender numbers the tiles of a tiled image as artists' tools do: tile ``1001 + i + 10 j`` covers
u in [i, i + 1) and v in [j, j + 1), for i in 0..9 and j >= 0; a renderer picks the tile of a
texel from floor(uv).  A layout whose faces all lie in [0, 1]^2 is the ordinary single image
(tile 1001).

:func:`tile_layout` finds the tiles a layout uses and the faces each tile must rasterise: a face
belongs to every tile its UV bounding box reaches (a face that crosses a tile border is clipped
into each tile it covers by the rasteriser, which only writes texels inside the image).  A
bounding box that ends exactly on a tile border (u = 1.0) does not reach the next tile.  Faces
with a corner at negative u or v, or at u >= 10, reach no valid tile there: they are counted
(``outside_faces``) so the caller can say so; the part of such a face inside valid tiles is still
baked.  Faces whose UVs are not finite are counted too and belong to no tile.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FIRST_TILE", "MAX_U_TILES", "TileLayout", "tile_layout", "tile_number", "tile_origin", "tile_path"]

#: The tile covering [0, 1)^2.
FIRST_TILE = 1001
#: Tiles per row of the UDIM grid (u in [0, 10)).
MAX_U_TILES = 10
#: Largest v row considered (Blender allows tiles up to 2000: v < 100).
MAX_V_TILES = 100


def tile_number(i: int, j: int) -> int:
    """The UDIM number of the tile covering u in [i, i + 1), v in [j, j + 1)."""
    return FIRST_TILE + int(i) + MAX_U_TILES * int(j)


def tile_origin(number: int) -> tuple[int, int]:
    """(i, j): the UV of the tile's bottom-left corner."""
    k = int(number) - FIRST_TILE
    if k < 0 or k >= MAX_U_TILES * MAX_V_TILES:
        raise ValueError(f"not a UDIM tile number: {number}")
    return k % MAX_U_TILES, k // MAX_U_TILES


def tile_path(stem: str, number: int | None, ext: str) -> str:
    """A file name in Blender's tile naming: ``<stem>.<UDIM>.<ext>`` (``head_curvature.1001.exr``);
    ``number`` None gives the untiled ``<stem>.<ext>``."""
    return f"{stem}.{ext}" if number is None else f"{stem}.{int(number)}.{ext}"


@dataclass
class TileLayout:
    """What :func:`tile_layout` found.

    ``faces``: tile number -> indices (int64, ascending) of the faces to rasterise into it, the tiles
    ascending.  ``crossing_faces``: faces that reach more than one tile.  ``outside_faces``: faces with
    a corner outside every tile (negative u or v, u >= 10, v >= 100).  ``invalid_faces``: faces with a
    non-finite UV (no tile)."""

    faces: dict = field(default_factory=dict)
    crossing_faces: int = 0
    outside_faces: int = 0
    invalid_faces: int = 0

    @property
    def tiles(self) -> list:
        return list(self.faces)

    @property
    def is_udim(self) -> bool:
        """True unless the layout is the ordinary single image (only tile 1001)."""
        return self.tiles != [FIRST_TILE]


def tile_layout(uv, faces) -> TileLayout:
    """The tiles used by triangles ``faces`` (m, 3) indexing ``uv`` (k, 2); see the module docstring."""
    uv = np.asarray(uv, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    layout = TileLayout()
    if len(faces) == 0:
        return layout
    corners = uv[faces]  # (m, 3, 2)
    finite = np.isfinite(corners).all(axis=(1, 2))
    layout.invalid_faces = int((~finite).sum())
    lo = np.floor(np.where(finite[:, None], corners.min(axis=1), 0.0))
    # A box that ends exactly on a border (u = 1.0) does not reach the next tile, unless the face is
    # degenerate there (zero width: then it lies on the border and belongs to the lower tile).
    hi = np.maximum(np.ceil(np.where(finite[:, None], corners.max(axis=1), 0.0)) - 1.0, lo)
    limit = np.array([MAX_U_TILES - 1, MAX_V_TILES - 1], dtype=np.float64)
    outside = finite & ((lo < 0) | (hi > limit)).any(axis=1)
    layout.outside_faces = int(outside.sum())
    # A face reaches a valid tile when its tile range meets [0, limit] on both axes.
    reaches = finite & ((hi >= 0) & (lo <= limit)).all(axis=1)
    lo = np.clip(lo, 0, limit).astype(np.int64)
    hi = np.clip(hi, 0, limit).astype(np.int64)
    span = (hi - lo + 1) * reaches[:, None]
    layout.crossing_faces = int(((span[:, 0] * span[:, 1]) > 1).sum())
    buckets: dict = {}
    single = reaches & (span[:, 0] == 1) & (span[:, 1] == 1)
    numbers = FIRST_TILE + lo[:, 0] + MAX_U_TILES * lo[:, 1]
    idx = np.flatnonzero(single)
    if idx.size:
        order = np.argsort(numbers[idx], kind="stable")
        idx, keys = idx[order], numbers[idx[order]]
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        for s, e in zip(starts, np.r_[starts[1:], len(idx)]):
            buckets.setdefault(int(keys[s]), []).append(idx[s:e])
    for f in np.flatnonzero(reaches & ~single):
        for j in range(lo[f, 1], hi[f, 1] + 1):
            for i in range(lo[f, 0], hi[f, 0] + 1):
                buckets.setdefault(tile_number(i, j), []).append(np.array([f], dtype=np.int64))
    layout.faces = {t: np.sort(np.concatenate(buckets[t])) for t in sorted(buckets)}
    return layout
