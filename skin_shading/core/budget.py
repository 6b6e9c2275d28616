"""How much memory a bake needs, and how much the machine has: the check that refuses a bake before it starts.

``estimate`` is a pure function of the evaluated mesh's triangle and vertex counts, the bake size, the
number of UDIM tiles, the maps asked for and the detailed normal map's size; it returns the memory the
bake adds to the process (the peak resident memory from its start: what is loaded already is not
counted, and neither is it in ``available_bytes``).  ``refusal`` compares it with ``available_bytes``
(Linux: ``/proc/meminfo``'s MemAvailable; elsewhere the free physical pages from ``os.sysconf``; None
when neither can be read: then nothing is refused) and says what would fit.

The bake's stages run one after the other, so its peak is the largest of three (measured: their sum
overestimates a bake of curvature, normals and thickness by 2.5 times):

- the mesh stage: the arrays read from the mesh, the curvature (sparse Laplacian, heat-kernel smoothing,
  principal curvatures; their direction per corner when asked) or the thickness (the BVH and its rays),
  per triangle and vertex;
- the texture stage: what the mesh stage leaves behind (the arrays, the mesh's copy, the heap the
  allocator keeps) and, per texel of the tile being baked (tiles go one at a time, each map written to
  a temporary file), its raster, the interpolated maps and the gutter's dilation; per texel of every
  tile, what is kept across tiles (the face per texel the normals reuse, the thickness statistics'
  texels);
- the normals stage: what the mesh stage leaves behind and, per texel of the detailed normal map's tile
  being softened (its own size, not the bake's), the map read as float, the pyramid softening's working
  set and the three 16-bit outputs; and what the texture stage kept.

The constants are measured, not derived: ``python -m evaluation.bake_memory --sweep`` bakes the scanned head
(17,684 triangles, 9,279 vertices) and its Subdivision Surface at levels 2 and 3 (424,416 and 1,697,664
triangles) in fresh processes and reads the peak resident memory each bake adds (VmHWM after
``/proc/self/clear_refs``: what ``ru_maxrss`` counts, from the bake's start).  Measured on bpy 5.2 (numpy 2,
Linux x86-64), 2026-12-25, the bake after the raster's and the files' memory work (MiB added; the last
three rows from ``python -m skin_shading bench bake --scale``, their range over three runs):

    triangles   size       maps                              added        estimate
       17,684   1024       curvature                           108          136
       17,684   2048       curvature                           234          289
       17,684   2048       thickness                           238          289
       17,684   2048       curvature, thickness                234          321
       17,684   2048       curvature, curvature_direction      266          353
       17,684    512       normals (normal map 1024^2)         131          145
       17,684    512       normals (normal map 2048^2)         283          325
      424,416   1024       curvature                           240          339 (mesh)
      424,416   2048       curvature, normals, thickness       309          429
      424,416     64       curvature, curvature_direction      384          493 (mesh)
    1,697,664     64       curvature                           973         1117 (mesh)
    1,697,664   2048       curvature                           952         1117 (mesh)
    1,697,664     64       thickness                           742         1117 (mesh)
    1,697,664   4096       curvature, normals, thickness  1280-1380         1573
    1,697,664   4096 x 4   curvature, normals, thickness  1474-1629         1813
    1,697,664   8192       normals (normal map 8192^2)    3922-4053         4373

Each constant is rounded up so that the estimate is above every measured bake (by 10-41 %; 51 % for a
thickness-only bake of a large mesh, whose rays need less than the curvature).  They are to be measured
again when the bake's code changes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

#: Bytes per triangle and per vertex of the mesh stage (1,697,664 triangles and 852,272 vertices: 973 MiB;
#: 424,416 and 213,932: 240 MiB), and per triangle more when the curvature's direction is baked (its
#: per-corner frames: 424,416 triangles 384 MiB).
BYTES_PER_TRIANGLE = 520
BYTES_PER_VERTEX = 240
BYTES_PER_TRIANGLE_DIRECTION = 380
#: Bytes per triangle the mesh stage leaves for the stages after it (the 1.7M-triangle head baked at
#: 4096^2 with curvature, normals and thickness: 1280-1380 MiB, of which the textures' 54 bytes a texel).
RETAINED_BYTES_PER_TRIANGLE = 280
#: Bytes per texel of the tile being baked, for the bake's UV layout when any per-vertex map is baked, and
#: for each such map on top of it (the head at 1024^2 and 2048^2: curvature 108 and 234 MiB, thickness 238,
#: both 234, curvature and its direction 266).
BYTES_PER_LAYOUT_TEXEL = 38
BYTES_PER_MAP_TEXEL = {"curvature": 8, "curvature_direction": 16, "thickness": 8}
#: Bytes per texel of every tile kept until the bake's end: the face per texel the normals reuse and the
#: thickness statistics' texels (four 4096^2 tiles: 1474-1629 MiB against one's 1280-1380).
BYTES_PER_KEPT_TEXEL = 5
#: Bytes per texel of the detailed normal map's tile being softened: the map read (float32 RGB), its island
#: map and texel density, the pyramid softening's working set and its 16-bit outputs (normal maps of 1024^2
#: and 2048^2: 131 and 283 MiB; 8192^2 for the 1.7M-triangle head: 3922-4053 MiB).
BYTES_PER_NORMAL_TEXEL = 60
#: Fixed overheads: the LUT (256^2), imports, OpenImageIO's buffers, the allocator's first arenas.
FIXED_BYTES = 80 * 2**20

#: The per-vertex maps (baked through the bake's UV layout, at the bake size).
LAYOUT_MAPS = tuple(BYTES_PER_MAP_TEXEL)


@dataclass(frozen=True)
class Estimate:
    """A bake's estimated memory (bytes) and what it was estimated for."""

    total: int
    triangles: int
    vertices: int
    size: int
    tiles: int
    maps: tuple
    normal_size: tuple | None
    parts: dict = field(default_factory=dict)  # bytes of each stage ("mesh", "textures", "normals"), "fixed", "peak"

    def describe(self) -> str:
        """e.g. '1.7M triangles, 8192² x 4 tiles, curvature, normals, thickness'."""
        texels = f"{self.size}²" + (f" x {self.tiles} tiles" if self.tiles != 1 else "")
        normal = ""
        if self.normal_size is not None and "normals" in self.maps:
            normal = f" (normal map {self.normal_size[0]}x{self.normal_size[1]})"
        return f"{_count(self.triangles)} triangles, {texels}, {', '.join(self.maps)}{normal}"


def _count(n: int) -> str:
    if n >= 1_000_000:
        return f"{n / 1e6:.1f}M"
    if n >= 10_000:
        return f"{n / 1e3:.0f}k"
    return f"{n:,}"


def format_bytes(n: float) -> str:
    """Bytes as '9.8 GB' / '640 MB' (decimal units, as the system monitors show them)."""
    if n >= 1e9:
        return f"{n / 1e9:.1f} GB"
    return f"{max(n, 0) / 1e6:.0f} MB"


def _normal_size(normal_size):
    if normal_size is None:
        return None
    if isinstance(normal_size, int):
        return (normal_size, normal_size)
    width, height = normal_size
    return (int(width), int(height))


def estimate(triangles: int, vertices: int, size: int, tiles: int = 1, maps=("curvature", "normals"),
             normal_size=None) -> Estimate:
    """The memory (bytes) a bake of ``maps`` at ``size``² texels on each of ``tiles`` UDIM tiles adds, for an
    evaluated mesh of ``triangles`` and ``vertices``; ``normal_size`` is the detailed normal map's edge or
    (width, height) (None: no normals softened).  More triangles, vertices, texels, tiles or maps never
    give less."""
    triangles, vertices, size, tiles = (max(0, int(x)) for x in (triangles, vertices, size, tiles))
    tiles = max(1, tiles)
    maps = tuple(maps)
    normal = _normal_size(normal_size) if "normals" in maps else None
    retained = RETAINED_BYTES_PER_TRIANGLE * triangles
    layout_maps = [m for m in maps if m in BYTES_PER_MAP_TEXEL]
    per_texel = BYTES_PER_LAYOUT_TEXEL + sum(BYTES_PER_MAP_TEXEL[m] for m in layout_maps) if layout_maps else 0
    kept = BYTES_PER_KEPT_TEXEL * size * size * tiles if layout_maps else 0  # every tile's, to the end
    textures = per_texel * size * size + kept  # one tile at a time
    normals = BYTES_PER_NORMAL_TEXEL * normal[0] * normal[1] if normal is not None else 0  # one tile at a time
    mesh = BYTES_PER_TRIANGLE * triangles + BYTES_PER_VERTEX * vertices
    if "curvature_direction" in maps:
        mesh += BYTES_PER_TRIANGLE_DIRECTION * triangles
    stages = {"mesh": mesh,
              "textures": retained + textures if layout_maps else 0,
              "normals": retained + kept + normals if normal is not None else 0}
    parts = {"fixed": FIXED_BYTES, **stages, "peak": max(stages, key=stages.get)}
    return Estimate(int(FIXED_BYTES + max(stages.values())), triangles, vertices, size, tiles, maps, normal, parts)


def available_bytes() -> int | None:
    """Memory the machine can give a process now: MemAvailable (Linux), else the free physical pages
    (``os.sysconf``), else None (unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        pages, page_size = os.sysconf("SC_AVPHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        if pages > 0 and page_size > 0:
            return int(pages) * int(page_size)
    except (AttributeError, ValueError, OSError):
        pass
    return None


#: The smallest bake size ``fitting`` proposes.
MIN_SUGGESTED_SIZE = 256


def fitting(est: Estimate, available: int) -> dict:
    """What would fit in ``available`` bytes: {"size": the largest power-of-two size below the bake's that
    fits (at its tiles), "tiles": the most tiles that fit at its size (when it has more than one)}; when
    neither fits and the normals are asked for, {"without_normals": the largest size (the bake's or below)
    that fits without them}.  Empty when nothing of the kind fits (the mesh alone is too much)."""
    out = {}

    def fits(**changed):
        args = dict(triangles=est.triangles, vertices=est.vertices, size=est.size, tiles=est.tiles, maps=est.maps,
                    normal_size=est.normal_size)
        args.update(changed)
        return estimate(**args).total <= available

    smaller = []
    size = 1 << (max(est.size - 1, 1).bit_length() - 1)  # the power of two below the bake's size
    while size >= MIN_SUGGESTED_SIZE:
        smaller.append(size)
        size //= 2
    for size in smaller:
        if fits(size=size):
            out["size"] = size
            break
    if est.tiles > 1:
        for tiles in range(est.tiles - 1, 0, -1):
            if fits(tiles=tiles):
                out["tiles"] = tiles
                break
    if not out and "normals" in est.maps:
        rest = tuple(m for m in est.maps if m != "normals")
        for size in [est.size] + smaller:
            if rest and fits(size=size, maps=rest):
                out["without_normals"] = size
                break
    return out


def refusal(est: Estimate, available: int | None) -> str | None:
    """The message refusing ``est`` when it needs more than ``available`` bytes, else None (also when the
    available memory is unknown)."""
    if available is None or est.total <= available:
        return None
    fit = fitting(est, available)
    advice = []
    if "size" in fit:
        advice.append(f"bake at {fit['size']}")
    if "tiles" in fit:
        advice.append(f"on at most {fit['tiles']} tiles")
    if "without_normals" in fit:
        at = f" at {fit['without_normals']}" if fit["without_normals"] != est.size else ""
        advice.append(f"bake{at} without the softened normals (or soften a smaller normal map)")
    if not advice:
        mesh = est.parts["mesh"] + est.parts["fixed"]  # what no size or map can lower
        advice.append(f"the mesh alone needs about {format_bytes(mesh)}: bake a lower subdivision level, or free "
                      "memory" if mesh > available else "free memory, or bake fewer maps")
    return (f"this bake needs about {format_bytes(est.total)} ({est.describe()}) but "
            f"{format_bytes(available)} is available: {', or '.join(advice)}")
