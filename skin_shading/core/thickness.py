"""Thickness of a mesh along its inward normals, for light through thin parts (numpy only, no bpy).

Two quantities, both per vertex and in millimetres:

* **thickness** (:func:`thickness`): the distance from the vertex through the mesh along the
  inward normal -N to the first surface the ray meets (normally the other side of the skin).  One
  ray per vertex, started ``offset`` inside the surface so that it cannot hit the faces around its
  own vertex; the offset is added back, so the value is measured from the vertex.  On a sphere of
  radius r it is 2r; through a slab of thickness d it is d.  This is what the bakes store.
* **local thickness** (:func:`local_thickness`): the mean of ``n_rays`` such chords in a cone of
  half-angle ``cone_deg`` (default 45 deg, 12 rays) around -N, the smoother quantity game pipelines
  bake for cheap translucency ("inverted-normal AO").  The rays are spread evenly over the cone's
  solid angle (a Fibonacci spiral over the spherical cap, turned per vertex), so on a sphere, where
  the chord of a ray at angle a from -N is 2r cos a, the mean is exactly
  r (1 + cos cone_deg) = 2r (1 + cos cone_deg) / 2 (0.854 x 2r at 45 deg): a different number from the
  thickness, by design.  Rays that miss count as :data:`NO_HIT_MM` in the mean.

Units.  ``vertices`` are in any length unit (Blender units in the add-on); ``mm_per_unit``
converts the distances to mm.  Results are in mm, clamped to ``[0, NO_HIT_MM]``.

No hit.  A ray that leaves the mesh without meeting a surface (open meshes, holes) gets
:data:`NO_HIT_MM` = 100 mm, which is also the largest value stored: a hit farther away reads
100 mm too (through a whole head, 150-200 mm), since both mean "no light comes through".
Why 100 mm: it reads as "opaque" in a transmission shader and is still larger than any part of a
body that transmits (ears 2-6 mm, nostrils, fingers 15-20 mm).  Skin's transmittance through d mm
(core.transmission: sum of w_i exp(-d^2 / (2 v_i)), d'Eon's widest Gaussian v = 7.41 mm^2, red weight
0.078) is 7e-295 at 100 mm, and 9e-5 even with the profile ten times wider (Scatter
Scale 10: d / 10 = 10 mm); a finite value also keeps textures, filtering and statistics finite.  ``ThicknessResult.hit`` tells a miss from a
far hit (and ``no_hit_fraction`` counts only misses: a sign of an open or inside-out mesh).

Failure modes (none raises on bad geometry; every value stays finite):

* normals must point outwards (Blender's convention for a consistently wound closed mesh); an
  inside-out mesh sends its rays out of the mesh: ``NO_HIT_MM`` almost everywhere (a high
  ``no_hit_fraction`` is the sign; recalculate the normals outside).
* zero-area triangles (and triangles with non-finite corners) are skipped by the numpy caster and
  counted (``degenerate_triangles``); Blender's BVH tree reports no hit on a zero-area triangle
  either (checked with bpy 5.0.1).
* a vertex whose normal is zero-length or not finite (an isolated vertex, cancelling faces) or
  whose position is not finite casts no ray and gets ``NO_HIT_MM``; counted (``degenerate_vertices``).
* a ray exactly through a shared edge or vertex can slip between the triangles (Blender's BVH tree
  does, rarely): each ray is also cast turned by :data:`JITTER_RAD` and the nearer hit counts, and a
  ray that misses is tried twice more (so an open mesh costs up to four casts a ray); the numpy caster
  also widens each triangle by a relative 1e-7.  A real crack (a mesh that is not watertight) lets
  the ray through to the next surface, or out.
* the first surface met is taken whatever it faces: a shell inside the mesh (eyes, teeth in the same
  mesh) ends the chord there.

Ray casting.  Pass ``cast(origins, directions) -> distances`` (float arrays (n, 3), unit
directions; distance to the first hit along the ray, ``inf`` or ``nan`` where none) to use another
ray caster, e.g. Blender's ``mathutils.bvhtree.BVHTree.ray_cast``.  Without it :func:`numpy_caster`
is used: Moller-Trumbore on a uniform grid, traversed by all rays at once (3-D DDA).  On 2 cores
(``evaluation.bench_core.bench_thickness``, one ray per vertex of an icosphere) it takes about 0.2 s
for 20,000 triangles, 1.1 s for 80,000 and 8 s for 330,000: enough for tests and small meshes; the
bakes use Blender's BVH tree (about 0.1 s for the scanned head: 9,300 vertices, each ray cast twice).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LOCAL_CONE_DEG",
    "LOCAL_RAYS",
    "NO_HIT_MM",
    "THIN_MM",
    "ThicknessResult",
    "cone_directions",
    "local_thickness",
    "numpy_caster",
    "thickness",
    "thickness_stats",
    "vertex_normals",
]

#: The value of a ray that leaves the mesh, and the largest value stored (mm; the clamp range is
#: [0, NO_HIT_MM]): see the module docstring.
NO_HIT_MM = 100.0
#: "Thin" in the statistics: below this many mm light visibly comes through skin.
THIN_MM = 3.0
#: Local thickness: half-angle of the cone of rays around the inward normal (degrees), and its ray count.
LOCAL_CONE_DEG = 45.0
LOCAL_RAYS = 12
#: Every ray is cast twice, the second turned by this angle (radians), and one that misses both times is
#: cast twice more, turned to other sides; the nearest hit counts.  A ray exactly through a vertex or an
#: edge can slip between the triangles (Blender's BVH tree lets one through now and then: on a UV sphere
#: every inward ray from a vertex aims at the opposite vertex); turned by 1e-4 it moves 0.01 mm in 100 mm.
JITTER_RAD = 1e-4
#: Ray origins start this fraction of the median edge length inside the surface.
OFFSET_FRACTION = 1e-3
#: Rays per numpy chunk of the numpy caster (bounds its temporary memory to some 100 MB).
_RAY_CHUNK = 1 << 14


@dataclass
class ThicknessResult:
    """Per-vertex values (mm, float64, finite, in [0, NO_HIT_MM]) and what went wrong on the way.

    ``hit``: the vertex's ray met a surface, at any distance (local thickness: at least one of its
    rays did).  ``degenerate_vertices``: vertices that cast no ray (zero or non-finite normal or position).
    ``degenerate_triangles``: zero-area or non-finite triangles (skipped by the numpy caster)."""

    mm: np.ndarray
    hit: np.ndarray
    degenerate_vertices: int = 0
    degenerate_triangles: int = 0
    rays: int = 0
    seconds: float = 0.0

    @property
    def no_hit_fraction(self) -> float:
        return float(1.0 - self.hit.mean()) if self.hit.size else 0.0


def _check(vertices, triangles):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (n, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"triangles must be (m, 3), got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"triangles must hold vertex indices (integers), got {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"triangles index vertices out of range [0, {len(v)})")
    return v, f


def _degenerate_triangles(v, f) -> np.ndarray:
    """(m,) bool: zero-area or non-finite triangles."""
    p = v[f]
    with np.errstate(invalid="ignore", over="ignore"):
        area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return ~(np.isfinite(area2) & (area2 > 0.0))


def vertex_normals(vertices, triangles) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals (the faces' winding gives the side); zero where a
    vertex has no faces with area or its faces cancel.  Non-finite triangles are left out."""
    v, f = _check(vertices, triangles)
    p = v[f]
    with np.errstate(invalid="ignore", over="ignore"):
        fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    fn[~np.isfinite(fn).all(axis=1)] = 0.0
    n = np.stack([np.bincount(f.ravel(), np.repeat(fn[:, c], 3), len(v)) for c in range(3)], axis=1)
    return _unit(n)[0]


def _unit(n):
    """(unit vectors, ok mask): rows that are zero-length or not finite become 0 and not ok."""
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.linalg.norm(n, axis=1)
    ok = np.isfinite(length) & (length > 1e-300) & np.isfinite(n).all(axis=1)
    out = np.zeros_like(n, dtype=np.float64)
    out[ok] = n[ok] / length[ok, None]
    return out, ok


def _median_edge(v, f, valid) -> float:
    if not valid.any():
        return 0.0
    p = v[f[valid]]
    edges = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).ravel()
    edges = edges[np.isfinite(edges) & (edges > 0)]
    return float(np.median(edges)) if edges.size else 0.0


# ------------------------------------------------------------------------------ numpy ray caster


def numpy_caster(vertices, triangles, *, cells_per_triangle: float = 2.0):
    """``cast(origins, directions) -> distances`` on the mesh: nearest hit along each ray (t > 0, in
    the vertices' units; ``inf`` where none), whichever side of a triangle it meets.

    Möller-Trumbore on a uniform grid of about ``cells_per_triangle`` cells per triangle over the
    mesh's bounding box (triangles listed in every cell their bounding box touches); all rays walk the
    grid together, one cell per numpy step (Amanatides-Woo), and stop at the first cell that holds a
    hit nearer than the cell's far side.  Zero-area and non-finite triangles are skipped."""
    v, f = _check(vertices, triangles)
    good = ~_degenerate_triangles(v, f)
    p = v[f[good]]
    p0, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n_tri = len(p0)
    if n_tri == 0:
        return lambda origins, directions: np.full(len(np.asarray(origins)), np.inf)
    lo, hi = p.min(axis=(0, 1)), p.max(axis=(0, 1))
    diag = float(np.linalg.norm(hi - lo))
    pad = 1e-6 * diag + 1e-300
    lo, hi = lo - pad, hi + pad
    extent = hi - lo
    tlo, thi = p.min(axis=1), p.max(axis=1)

    # Grid resolution: ~cells_per_triangle cells per triangle, fewer if the triangle/cell lists get long.
    target = max(1.0, cells_per_triangle * n_tri)
    cell = (float(np.prod(extent)) / target) ** (1.0 / 3.0)
    cell = max(cell, float(extent.max()) / 256.0)  # at most 256 cells per axis
    while True:
        dims = np.clip(np.ceil(extent / cell).astype(np.int64), 1, 256)
        h = extent / dims
        c_lo = np.clip(np.floor((tlo - lo) / h).astype(np.int64), 0, dims - 1)
        c_hi = np.clip(np.floor((thi - lo) / h).astype(np.int64), 0, dims - 1)
        span = c_hi - c_lo + 1
        counts = span.prod(axis=1)
        if counts.sum() <= 8 * n_tri + 4_000_000 or dims.max() == 1:
            break
        cell *= 1.5
    # (triangle, cell) pairs, sorted by cell: compressed rows (start, count) per cell.
    tri_of_pair = np.repeat(np.arange(n_tri), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(counts.sum()) - np.repeat(first, counts)
    sy, sz = np.repeat(span[:, 1], counts), np.repeat(span[:, 2], counts)
    ix = np.repeat(c_lo[:, 0], counts) + k // (sy * sz)
    iy = np.repeat(c_lo[:, 1], counts) + (k // sz) % sy
    iz = np.repeat(c_lo[:, 2], counts) + k % sz
    pair_cell = (ix * dims[1] + iy) * dims[2] + iz
    order = np.argsort(pair_cell, kind="stable")
    cell_tris = tri_of_pair[order]
    n_cells = int(dims.prod())
    cell_count = np.bincount(pair_cell, minlength=n_cells)
    cell_start = np.cumsum(cell_count) - cell_count
    eps_bary = 1e-7

    def intersect(o, d, tri):
        """t of each (ray, triangle) pair, inf where it misses."""
        a, b, base = e1[tri], e2[tri], p0[tri]
        pvec = np.cross(d, b)
        det = np.einsum("ij,ij->i", a, pvec)
        scale = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
        ok = np.abs(det) > 1e-12 * scale
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - base
        u = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, a)
        w = np.einsum("ij,ij->i", d, qvec) * inv
        t = np.einsum("ij,ij->i", b, qvec) * inv
        ok &= (u >= -eps_bary) & (w >= -eps_bary) & (u + w <= 1.0 + eps_bary) & (t > 0.0)
        return np.where(ok, t, np.inf)

    def cast_chunk(o, d):
        n = len(o)
        best = np.full(n, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_d = 1.0 / d
            t_a, t_b = (lo - o) * inv_d, (hi - o) * inv_d
            t_near = np.nanmax(np.minimum(t_a, t_b), axis=1)
            t_far = np.nanmin(np.maximum(t_a, t_b), axis=1)
        t_enter = np.maximum(t_near, 0.0)
        alive = np.flatnonzero(np.isfinite(t_enter) & (t_enter <= t_far))
        if alive.size == 0:
            return best
        o, d, inv_d, t_enter = o[alive], d[alive], inv_d[alive], t_enter[alive]
        start = o + t_enter[:, None] * d
        c = np.clip(np.floor((start - lo) / h).astype(np.int64), 0, dims - 1)
        step = np.where(d > 0, 1, np.where(d < 0, -1, 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            boundary = lo + (c + (step > 0)) * h
            t_max = np.where(step != 0, (boundary - o) * inv_d, np.inf)
            t_delta = np.where(step != 0, h * np.abs(inv_d), np.inf)
        ray = alive
        while ray.size:
            cid = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
            cnt = cell_count[cid]
            has = np.flatnonzero(cnt)
            if has.size:
                reps = cnt[has]
                pair_ray = np.repeat(has, reps)
                offs = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
                tri = cell_tris[cell_start[cid[has]].repeat(reps) + offs]
                t = intersect(o[pair_ray], d[pair_ray], tri)
                np.minimum.at(best, ray[pair_ray], t)
            t_exit = t_max.min(axis=1)
            axis = t_max.argmin(axis=1)
            rows = np.arange(len(ray))
            c[rows, axis] += step[rows, axis]
            t_max[rows, axis] += t_delta[rows, axis]
            inside = ((c >= 0) & (c < dims)).all(axis=1)
            keep = np.flatnonzero(inside & (best[ray] > t_exit) & np.isfinite(t_exit))
            ray, o, d, c, step, t_max, t_delta = (x[keep] for x in (ray, o, d, c, step, t_max, t_delta))
        return best

    def cast(origins, directions):
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(o), np.inf)
        for s in range(0, len(o), _RAY_CHUNK):
            out[s:s + _RAY_CHUNK] = cast_chunk(o[s:s + _RAY_CHUNK], d[s:s + _RAY_CHUNK])
        return out

    cast.grid = tuple(int(x) for x in dims)
    return cast


# ------------------------------------------------------------------------------ thickness


def _prepare(vertices, triangles, normals, mm_per_unit, cast, offset):
    v, f = _check(vertices, triangles)
    mm_per_unit = float(mm_per_unit)
    if not (math.isfinite(mm_per_unit) and mm_per_unit > 0):
        raise ValueError(f"mm_per_unit must be positive and finite, got {mm_per_unit!r}")
    bad_tri = _degenerate_triangles(v, f)
    if normals is None:
        normals = vertex_normals(v, f)
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != v.shape:
        raise ValueError(f"normals must be (n, 3) like the vertices, got shape {normals.shape}")
    n, ok = _unit(normals)
    ok &= np.isfinite(v).all(axis=1)
    if offset is None:
        offset = OFFSET_FRACTION * _median_edge(v, f, ~bad_tri)
        if not offset > 0:
            offset = 1e-9
    if cast is None:
        cast = numpy_caster(v, f)
    return v, f, n, ok, mm_per_unit, cast, float(offset), int(bad_tri.sum())


def _cast(cast, origins, directions):
    t = np.asarray(cast(origins, directions), dtype=np.float64).reshape(-1)
    if t.shape[0] != len(origins):
        raise ValueError(f"the ray caster returned {t.shape[0]} distances for {len(origins)} rays")
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(t) & (t >= 0.0), t, np.inf)


def _turned(directions, azimuth):
    """The unit directions turned by JITTER_RAD towards a side at ``azimuth`` around each."""
    helper = np.where(np.abs(directions[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(directions, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(directions, a)
    d = directions + JITTER_RAD * (math.cos(azimuth) * a + math.sin(azimuth) * b)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _chords(cast, origins, directions, offset, mm_per_unit):
    """(mm clamped to [0, NO_HIT_MM], hit at any distance) for rays started ``offset`` inside: the
    nearest hit of each ray and its turned copy, misses retried (see JITTER_RAD)."""
    if len(origins) == 0:
        return np.zeros(0), np.zeros(0, dtype=bool)
    t = np.minimum(_cast(cast, origins, directions), _cast(cast, origins, _turned(directions, 0.0)))
    for azimuth in (2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0):
        miss = np.flatnonzero(np.isinf(t))
        if miss.size == 0:
            break
        t[miss] = _cast(cast, origins[miss], _turned(directions[miss], azimuth))
    with np.errstate(invalid="ignore", over="ignore"):
        mm = (t + offset) * mm_per_unit
    hit = np.isfinite(mm)
    return np.where(hit, np.clip(mm, 0.0, NO_HIT_MM), NO_HIT_MM), hit


def thickness(vertices, triangles, normals=None, mm_per_unit: float = 1.0, cast=None, *,
              offset: float | None = None) -> ThicknessResult:
    """Per-vertex distance through the mesh along the inward normal, mm (see the module docstring).

    ``vertices`` (n, 3) in Blender units (or any unit: ``mm_per_unit`` converts), ``triangles`` (m, 3)
    vertex indices, ``normals`` (n, 3) outward vertex normals (default: :func:`vertex_normals`),
    ``cast`` a ray caster on the same vertices (default: :func:`numpy_caster`), ``offset`` how far
    inside (vertex units) the rays start (default 1e-3 of the median edge).  Raises ValueError on
    arrays of the wrong shape or a bad ``mm_per_unit``; bad geometry gives NO_HIT_MM and counts."""
    start = time.perf_counter()
    v, f, n, ok, mm_per_unit, cast, offset, bad_tri = _prepare(vertices, triangles, normals, mm_per_unit,
                                                               cast, offset)
    mm = np.full(len(v), NO_HIT_MM)
    hit = np.zeros(len(v), dtype=bool)
    idx = np.flatnonzero(ok)
    mm[idx], hit[idx] = _chords(cast, v[idx] - offset * n[idx], -n[idx], offset, mm_per_unit)
    return ThicknessResult(mm, hit, int((~ok).sum()), bad_tri, len(idx), time.perf_counter() - start)


def cone_directions(n_rays: int = LOCAL_RAYS, cone_deg: float = LOCAL_CONE_DEG) -> np.ndarray:
    """(n_rays, 3) unit directions around +z, evenly spread over the solid angle of a cone of
    half-angle ``cone_deg``: a Fibonacci spiral over the spherical cap, cos a_i = 1 - (1 - cos cone)
    (i + 1/2) / n_rays, so the mean of cos a_i is exactly (1 + cos cone) / 2."""
    n_rays = int(n_rays)
    if n_rays < 1:
        raise ValueError(f"n_rays must be >= 1, got {n_rays}")
    if not (0.0 <= float(cone_deg) < 90.0):
        raise ValueError(f"cone_deg must be in [0, 90), got {cone_deg!r}")
    i = np.arange(n_rays) + 0.5
    cos_a = 1.0 - (1.0 - math.cos(math.radians(cone_deg))) * i / n_rays
    sin_a = np.sqrt(np.maximum(0.0, 1.0 - cos_a**2))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))  # the golden angle
    return np.stack([sin_a * np.cos(phi), sin_a * np.sin(phi), cos_a], axis=1)


def local_thickness(vertices, triangles, normals=None, mm_per_unit: float = 1.0, cast=None, *,
                    n_rays: int = LOCAL_RAYS, cone_deg: float = LOCAL_CONE_DEG,
                    offset: float | None = None) -> ThicknessResult:
    """Per-vertex mean chord (mm) of ``n_rays`` rays in a cone of half-angle ``cone_deg`` around the
    inward normal (see the module docstring: on a sphere r (1 + cos cone_deg), not 2r).  Misses count
    as NO_HIT_MM in the mean; ``hit`` is true where at least one ray met a surface.  The spiral is
    turned by a fixed per-vertex angle, so neighbouring vertices sample different directions."""
    start = time.perf_counter()
    v, f, n, ok, mm_per_unit, cast, offset, bad_tri = _prepare(vertices, triangles, normals, mm_per_unit,
                                                               cast, offset)
    local = cone_directions(n_rays, cone_deg)
    idx = np.flatnonzero(ok)
    axis = -n[idx]
    # An orthonormal frame (t, b, axis) per vertex, turned by a per-vertex angle (golden ratio steps).
    helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, axis)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(axis, t)
    turn = 2.0 * math.pi * ((idx * 0.6180339887498949) % 1.0)
    ct, st = np.cos(turn)[:, None], np.sin(turn)[:, None]
    t, b = ct * t + st * b, ct * b - st * t
    dirs = (local[None, :, 0:1] * t[:, None] + local[None, :, 1:2] * b[:, None]
            + local[None, :, 2:3] * axis[:, None]).reshape(-1, 3)
    origins = np.repeat(v[idx] - offset * n[idx], len(local), axis=0)
    chord, hit_ray = _chords(cast, origins, dirs, offset, mm_per_unit)
    mm = np.full(len(v), NO_HIT_MM)
    hit = np.zeros(len(v), dtype=bool)
    mm[idx] = chord.reshape(len(idx), len(local)).mean(axis=1)
    hit[idx] = hit_ray.reshape(len(idx), len(local)).any(axis=1)
    return ThicknessResult(mm, hit, int((~ok).sum()), bad_tri, len(origins), time.perf_counter() - start)


def thickness_stats(mm, no_hit=None) -> dict:
    """What a bake records about a thickness map (the keys ``core.transmission.thin_parts`` reads).

    ``mm``: thickness values (per vertex, or the covered texels of a baked map), mm; ``no_hit``: bool,
    same shape, where the ray left the mesh (default: ``mm >= NO_HIT_MM``), or a ThicknessResult.
    Returns {"min", "median", "max"} in mm over all values (no-hit ones count as NO_HIT_MM, as in the
    map), "fraction_below_3mm" (values < THIN_MM), "no_hit_fraction", "no_hit_mm" (NO_HIT_MM) and
    "count"; the figures are None when there are no values."""
    if isinstance(mm, ThicknessResult):
        mm, no_hit = mm.mm, ~mm.hit
    mm = np.asarray(mm, dtype=np.float64).reshape(-1)
    no_hit = mm >= NO_HIT_MM if no_hit is None else np.asarray(no_hit, dtype=bool).reshape(-1)
    out = {"min": None, "median": None, "max": None, f"fraction_below_{THIN_MM:g}mm": None,
           "no_hit_fraction": None, "no_hit_mm": NO_HIT_MM, "count": int(mm.size)}
    if mm.size:
        out.update({"min": float(mm.min()), "median": float(np.median(mm)), "max": float(mm.max()),
                    f"fraction_below_{THIN_MM:g}mm": float((mm < THIN_MM).mean()),
                    "no_hit_fraction": float(no_hit.mean())})
    return out


def thin_area_fraction(mm_per_vertex, vertices_mm, triangles, thin_mm: float = THIN_MM) -> float | None:
    """The share of the surface's area where the thickness is below ``thin_mm``, by area, not by texel.

    ``mm_per_vertex``: the thickness at each vertex (mm, e.g. ``ThicknessResult.mm``); ``vertices_mm``
    (n, 3) in mm (any unit gives the same fraction); ``triangles`` (m, 3) vertex indices.  Over each
    triangle the thickness is the linear interpolation of its corners' values (as the baked map holds
    it), and the area where it is below ``thin_mm`` is exact: with the corners sorted a <= b <= c, the
    fraction of the triangle below t is 0 for t <= a, (t - a)^2 / ((b - a)(c - a)) for a < t <= b,
    1 - (c - t)^2 / ((c - a)(c - b)) for b < t < c and 1 for t >= c.  Those fractions are weighted by
    the triangles' areas and divided by the whole area.  Triangles with a non-finite corner (position
    or thickness) or zero area count for nothing.  Returns None when no triangle has an area (nothing
    to measure)."""
    mm = np.asarray(mm_per_vertex, dtype=np.float64).reshape(-1)
    v = np.asarray(vertices_mm, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(mm) != len(v):
        raise ValueError(f"{len(mm)} thickness values for {len(v)} vertices")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("triangle indices out of range")
    if not f.size:
        return None
    corners = v[f]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    values = np.sort(mm[f], axis=1)
    ok = np.isfinite(area) & (area > 0) & np.isfinite(values).all(axis=1)
    area, values = area[ok], values[ok]
    total = float(area.sum())
    if not total > 0:
        return None
    a, b, c = values[:, 0], values[:, 1], values[:, 2]
    t = float(thin_mm)
    below = np.zeros(len(area))
    with np.errstate(divide="ignore", invalid="ignore"):
        low = (a < t) & (t <= b)  # b > a here
        below[low] = ((t - a[low]) ** 2 / ((b[low] - a[low]) * (c[low] - a[low])))
        high = (b < t) & (t < c)  # c > b >= a here
        below[high] = 1.0 - (c[high] - t) ** 2 / ((c[high] - a[high]) * (c[high] - b[high]))
    below[c < t] = 1.0
    below[(c == t) & (a < t)] = 1.0  # all of it below t but the edge or corner at t
    return float(np.clip((area * below).sum() / total, 0.0, 1.0))
