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

The map.  The bakes store the code exp(-d / THICKNESS_CODE_MM) (:func:`encode_thickness`), computed per
vertex and spread over the surface (LATERAL_SPREAD_MM, 2 mm: light crossing a part leaves spread around its
entry; :func:`spread_code_steps`: :func:`spread_code`'s explicit flow, or on large meshes the curvature's
implicit heat solve) before it is interpolated over the texels; one ray per vertex interpolated as it is
draws the lit region's edge along the triangles.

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
ray caster, e.g. Blender's ``mathutils.bvhtree.BVHTree.ray_cast``; it may return ``(distances,
triangles)``, the index into ``triangles`` of the one hit (-1 where none), which the adaptive path
uses (below).  Without it :func:`numpy_caster` is used: Moller-Trumbore on a uniform grid, traversed
by all rays at once (3-D DDA).  On 2 cores (``evaluation.bench_core.bench_thickness``, one ray per
vertex of an icosphere) it takes about 0.2 s for 20,000 triangles, 1.1 s for 80,000 and 8 s for
330,000: enough for tests and small meshes; the bakes use Blender's BVH tree (about 0.1 s for the
scanned head: 9,300 vertices, each ray cast twice).  The rays go to the caster in chunks of
:data:`CAST_CHUNK`, each in Morton order of its vertices (Blender's tree answers rays that start near
each other 1.5 to 2 times faster: on the head subdivided three times, 3.8 us a ray against 5 to 6.6 us
in vertex order and 13 us for rays 4 mm apart).  :func:`thickness_steps` yields between chunks.

Adaptive (``thickness(..., adaptive=True)``, what the bake uses).  Casting every vertex costs a BVH
query per ray, twice (JITTER_RAD); on a mesh much finer than the thickness varies most of them are
predictable from their neighbours.  The adaptive path casts seeds and predicts the rest:

1. Seeds.  The vertices are clustered by voxels of ``spacing_mm`` (4 mm) and by normal (24 bins: the
   axis of the largest component and the three signs, so the two sides of a thin part, an ear, never
   share a cluster); each cluster's seed is its vertex nearest the voxel's centre, cast exactly as the
   exact path casts (same offset, the turned copy, the retries).
2. Prediction.  A vertex takes the distance at which its own ray meets the plane of the triangle its
   seed's ray met (a first-order model of the far side: exact through a slab, off by r a^2 / 2 on a
   sphere of radius r for seeds a radians apart), clamped as the values; the seed's value where that
   plane is within 3 degrees of the ray or the caster gives no triangles; its seed's hit/no-hit.
3. Check and refinement.  For every pair of clusters that share a mesh edge, each seed's plane must
   predict the other seed's exact value within ``tolerance_mm + tolerance_rel * d`` (0.2 mm + 5 %: 0.45
   mm at 5 mm, 0.7 mm at 10 mm, where transmission is read; 5 mm at 100 mm) and agree on whether it hit.
   A cluster whose seed fails is split into voxels of half the size, with new seeds, next level (a
   settled one next to it is opened again when its own seed fails a new one); down to 4 mm / 2^12,
   or until a level's seeds would be most of its vertices, where every vertex left is cast.  So the
   values are cast where the thickness varies faster than the tolerance at the local spacing (thin
   parts' rims, the edges of what a ray meets inside) and predicted where it is smooth.  On a mesh too
   coarse for the spacing (seeds would be half the vertices) every vertex is cast: the exact path.
   A seed of a refinement level whose first hit meets its prediction (within the tolerance) keeps it
   without the turned copy (a ray that slipped through an edge meets no prediction); it differs from
   the exact path's value by what turning the ray by JITTER_RAD does (about 1e-4 of the distance).

Failure modes of the adaptive path: a feature smaller than the local spacing that no seed's ray sees
(a thin spot between seeds that agree with each other) takes its neighbours' values; a vertex whose
predicted ray meets another surface than its seed's (an occluder between them) is wrong by the
difference until a seed near it disagrees.  Against the exact path (``evaluation.bench_core.
bench_thickness_bpy``, the scanned head subdivided three times, 852,272 vertices): 28 % cast; the
99th percentile of the error 0.38 mm (0.16 mm where the exact value is below 10 mm, 0.32 mm for the
99.9th), some 150 vertices (0.02 %) off by more than 5 mm, the worst 93 mm (a ray that grazes an edge
inside); 30 vertices with another hit/no-hit.  Analytic shapes (tests/test_thickness.py): a sphere
of radius 10 within 0.42 mm of the exact path (2r = 20 mm), a slab within 0.006 mm, a 2 mm shell with a
bump within 0.15 mm, an ear-like fin 2 mm thick next to a 30 mm body exact on its faces.

Cost of the bake's stage (tree and rays, 2 shared cores, 2026-12): the head subdivided three times
(1.7M triangles) 6.0 s adaptive against 10.3 s for every vertex (11.5 s before the tree came from
FromObject and the rays in Morton order); twice, 424k triangles, 1.6 s against 2.4 s; the ray casts
are some 3 s of the 6 (Blender's tree: 8 to 12 us a ray for seeds millimetres apart), the numpy work
the rest.  What the cost follows is the share of vertices cast, 28 % there: the vertices near an edge
of the thickness field (rays grazing what they meet inside) more than the vertex count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .steps import relabelled
from .steps import run as _run

__all__ = [
    "LATERAL_SPREAD_MM",
    "LOCAL_CONE_DEG",
    "LOCAL_RAYS",
    "NO_HIT_MM",
    "THICKNESS_CODE_MM",
    "THICKNESS_ENCODING",
    "THIN_MM",
    "ThicknessResult",
    "cone_directions",
    "decode_thickness",
    "encode_thickness",
    "local_thickness",
    "numpy_caster",
    "spread_code",
    "spread_code_steps",
    "thickness",
    "thickness_stats",
    "thickness_steps",
    "vertex_normals",
]

#: The value of a ray that leaves the mesh, and the largest value stored (mm; the clamp range is
#: [0, NO_HIT_MM]): see the module docstring.
NO_HIT_MM = 100.0
#: "Thin" in the statistics: below this many mm light visibly comes through skin.
THIN_MM = 3.0
#: The thickness map stores the code c = exp(-d / THICKNESS_CODE_MM), not d: texture filtering then
#: averages what a transmittance averages (a thin texel beside thick ones keeps its share of the light
#: instead of reading a mixed, thick d), and a ray that hit nothing (d = NO_HIT_MM) is c = 0, which no
#: power of c (the Scatter Scale, the tail's length) lifts.  4 mm is of the order of skin's red diffusion
#: length (Jensen et al.'s skin 1: 3.7 mm; the calibrated walk at albedo 0.8: 2.9 mm), where the filtered
#: code is the filtered transmittance exactly; float32 holds c down to d = 87 x 4 mm (348 mm).
THICKNESS_CODE_MM = 4.0
#: The bake record's ``thickness_encoding`` (and the image's custom property of that name) for such a
#: map; a record without it is an older bake whose map holds d in mm (read as before, then encoded).
THICKNESS_ENCODING = "exp(-d/4mm)"
#: Texel thresholds (mm) of the statistics' ``fraction_below_mm`` (the plan's thin-part test).
FRACTION_THRESHOLDS_MM = (3.0, 5.0, 10.0, 20.0, 40.0)
#: Standard deviation (mm, per surface axis) of the lateral spread the bake gives the per-vertex code before
#: it is interpolated over the texels (:func:`spread_code`): light that crosses a part leaves the near face
#: spread over a spot around where it entered, so the light out of a point is the far side's transmittance
#: averaged over that spot, never one ray's value.  The calibrated walk in 3-D
#: (``evaluation.transmission_study.walk_lateral_spread``, base 0.9, radius x 12.38, red) spreads it
#: 1.35 / 1.97 / 2.5 / 3.3 mm through 2 / 3 / 4 / 6 mm (green and blue 0.6-1.1 mm).  2 mm: the spread
#: through 3 mm, the thin end of an ear (2.8-5.8 mm on the scanned head), so thicker parts are spread less
#: than the walk spreads them, never more; one value for the three channels (the map has one).
LATERAL_SPREAD_MM = 2.0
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
    ``degenerate_triangles``: zero-area or non-finite triangles (skipped by the numpy caster).
    ``rays``: the vertices cast (local thickness: the rays).  ``interpolated``: the vertices whose value
    the adaptive path predicted instead (0 on the exact path); ``cast`` (bool per vertex, or None for
    local thickness): which were cast."""

    mm: np.ndarray
    hit: np.ndarray
    degenerate_vertices: int = 0
    degenerate_triangles: int = 0
    rays: int = 0
    seconds: float = 0.0
    interpolated: int = 0
    cast: np.ndarray | None = None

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


def _face_cross(v, f) -> np.ndarray:
    """(m, 3) (p1 - p0) x (p2 - p0) per triangle, by components (the same floats as np.cross, faster)."""
    x, y, z = np.ascontiguousarray(v.T)
    i, j, k = f[:, 0], f[:, 1], f[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        ax, ay, az = x[i], y[i], z[i]
        e1x, e1y, e1z = x[j] - ax, y[j] - ay, z[j] - az
        e2x, e2y, e2z = x[k] - ax, y[k] - ay, z[k] - az
        return np.stack([e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x], axis=1)


def _degenerate_triangles(v, f, cross=None) -> np.ndarray:
    """(m,) bool: zero-area or non-finite triangles (``cross``: :func:`_face_cross`, when at hand)."""
    fn = _face_cross(v, f) if cross is None else cross
    with np.errstate(invalid="ignore", over="ignore"):
        area2 = np.sqrt(np.einsum("ij,ij->i", fn, fn))
    return ~(np.isfinite(area2) & (area2 > 0.0))


def _accumulated_normals(f, cross, n_vertices) -> np.ndarray:
    """(n, 3) unit sums of the finite face normals (area-weighted) around each vertex; 0 where none."""
    fn = np.where(np.isfinite(cross).all(axis=1)[:, None], cross, 0.0)
    corners = f.ravel()
    n = np.stack([np.bincount(corners, np.repeat(fn[:, c], 3), n_vertices) for c in range(3)], axis=1)
    return _unit(n)[0]


def vertex_normals(vertices, triangles) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals (the faces' winding gives the side); zero where a
    vertex has no faces with area or its faces cancel.  Non-finite triangles are left out."""
    v, f = _check(vertices, triangles)
    return _accumulated_normals(f, _face_cross(v, f), len(v))


def _unit(n):
    """(unit vectors, ok mask): rows that are zero-length or not finite become 0 and not ok."""
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = np.isfinite(length) & (length > 1e-300)
    out = np.zeros_like(n, dtype=np.float64)
    out[ok] = n[ok] / length[ok, None]
    return out, ok


#: The offset's median edge is taken over at most this many triangles (evenly strided) on big meshes.
_MEDIAN_TRIANGLES = 1 << 17


def _median_edge(v, f, valid) -> float:
    rows = np.flatnonzero(valid)
    if rows.size == 0:
        return 0.0
    if rows.size > _MEDIAN_TRIANGLES:
        rows = rows[::-(-rows.size // _MEDIAN_TRIANGLES)]
    p = v[f[rows]]
    edges = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).ravel()
    edges = edges[np.isfinite(edges) & (edges > 0)]
    return float(np.median(edges)) if edges.size else 0.0


# ------------------------------------------------------------------------------ numpy ray caster


def numpy_caster(vertices, triangles, *, cells_per_triangle: float = 2.0, indices: bool = False):
    """``cast(origins, directions) -> distances`` on the mesh: nearest hit along each ray (t > 0, in
    the vertices' units; ``inf`` where none), whichever side of a triangle it meets.  With
    ``indices=True`` it returns ``(distances, triangle)``: also the index (into ``triangles``) of the
    triangle hit, -1 where none (the form :func:`thickness` with ``adaptive=True`` makes use of).

    Möller-Trumbore on a uniform grid of about ``cells_per_triangle`` cells per triangle over the
    mesh's bounding box (triangles listed in every cell their bounding box touches); all rays walk the
    grid together, one cell per numpy step (Amanatides-Woo), and stop at the first cell that holds a
    hit nearer than the cell's far side.  Zero-area and non-finite triangles are skipped."""
    v, f = _check(vertices, triangles)
    good = ~_degenerate_triangles(v, f)
    original = np.flatnonzero(good)
    p = v[f[good]]
    p0, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n_tri = len(p0)
    if n_tri == 0:
        def cast_nothing(origins, directions):
            t = np.full(len(np.asarray(origins)), np.inf)
            return (t, np.full(len(t), -1)) if indices else t
        return cast_nothing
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
        best_tri = np.full(n, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_d = 1.0 / d
            t_a, t_b = (lo - o) * inv_d, (hi - o) * inv_d
            t_near = np.nanmax(np.minimum(t_a, t_b), axis=1)
            t_far = np.nanmin(np.maximum(t_a, t_b), axis=1)
        t_enter = np.maximum(t_near, 0.0)
        alive = np.flatnonzero(np.isfinite(t_enter) & (t_enter <= t_far))
        if alive.size == 0:
            return best, best_tri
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
                if indices:
                    won = np.isfinite(t) & (t == best[ray[pair_ray]])
                    best_tri[ray[pair_ray][won]] = tri[won]
            t_exit = t_max.min(axis=1)
            axis = t_max.argmin(axis=1)
            rows = np.arange(len(ray))
            c[rows, axis] += step[rows, axis]
            t_max[rows, axis] += t_delta[rows, axis]
            inside = ((c >= 0) & (c < dims)).all(axis=1)
            keep = np.flatnonzero(inside & (best[ray] > t_exit) & np.isfinite(t_exit))
            ray, o, d, c, step, t_max, t_delta = (x[keep] for x in (ray, o, d, c, step, t_max, t_delta))
        return best, best_tri

    def cast(origins, directions):
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(o), np.inf)
        out_tri = np.full(len(o), -1)
        for s in range(0, len(o), _RAY_CHUNK):
            out[s:s + _RAY_CHUNK], out_tri[s:s + _RAY_CHUNK] = cast_chunk(o[s:s + _RAY_CHUNK], d[s:s + _RAY_CHUNK])
        if indices:
            return out, np.where(out_tri >= 0, original[np.maximum(out_tri, 0)], -1)
        return out

    cast.grid = tuple(int(x) for x in dims)
    return cast


# ------------------------------------------------------------------------------ thickness


def _prepare(vertices, triangles, normals, mm_per_unit, cast, offset, *, indices=False):
    """Checked arrays, unit normals, the ok mask, the offset, the caster (default: the numpy one, with
    triangle indices when asked) and the face cross products (:func:`_face_cross`)."""
    v, f = _check(vertices, triangles)
    mm_per_unit = float(mm_per_unit)
    if not (math.isfinite(mm_per_unit) and mm_per_unit > 0):
        raise ValueError(f"mm_per_unit must be positive and finite, got {mm_per_unit!r}")
    cross = _face_cross(v, f)
    bad_tri = _degenerate_triangles(v, f, cross)
    if normals is None:
        normals = _accumulated_normals(f, cross, len(v))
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
        cast = numpy_caster(v, f, indices=indices)
    return v, f, n, ok, mm_per_unit, cast, float(offset), int(bad_tri.sum()), cross


def _cast(cast, origins, directions):
    """(t, triangle) of one call to the caster: t >= 0 or inf; triangle -1 where none or not given."""
    out = cast(origins, directions)
    tri = None
    if isinstance(out, tuple):
        out, tri = out
    t = np.asarray(out, dtype=np.float64).reshape(-1)
    if t.shape[0] != len(origins):
        raise ValueError(f"the ray caster returned {t.shape[0]} distances for {len(origins)} rays")
    with np.errstate(invalid="ignore"):
        t = np.where(np.isfinite(t) & (t >= 0.0), t, np.inf)
    if tri is None:
        return t, np.full(len(t), -1)
    tri = np.asarray(tri).reshape(-1)
    if tri.shape[0] != len(origins):
        raise ValueError(f"the ray caster returned {tri.shape[0]} triangles for {len(origins)} rays")
    return t, np.where(np.isfinite(t), tri.astype(np.int64, copy=False), -1)


def _turned(directions, azimuth):
    """The unit directions turned by JITTER_RAD towards a side at ``azimuth`` around each."""
    helper = np.where(np.abs(directions[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(directions, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(directions, a)
    d = directions + JITTER_RAD * (math.cos(azimuth) * a + math.sin(azimuth) * b)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _nearest_hits(cast, origins, directions, accept=None):
    """(t, triangle, direction) for rays from ``origins``: the nearest hit of each ray and of its copy
    turned by JITTER_RAD, a ray that misses both cast twice more turned to other sides.  t in the
    vertices' units (inf: no hit), triangle the index of the one hit (-1: none, or the caster does not
    tell), direction the unit direction of the cast that counted.  ``accept(t, rows) -> bool mask``, if
    given, marks the rays whose first hit is kept as it is (no turned copy cast)."""
    if len(origins) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    t, tri = _cast(cast, origins, directions)
    used = directions.copy()
    rows = np.arange(len(t)) if accept is None else np.flatnonzero(~accept(t, np.arange(len(t))))
    if rows.size:
        turned = _turned(directions[rows], 0.0)
        t2, tri2 = _cast(cast, origins[rows], turned)
        second = t2 < t[rows]
        t[rows[second]], tri[rows[second]] = t2[second], tri2[second]
        used[rows[second]] = turned[second]
    for azimuth in (2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0):
        miss = rows[np.isinf(t[rows])]
        if miss.size == 0:
            break
        d = _turned(directions[miss], azimuth)
        t[miss], tri[miss] = _cast(cast, origins[miss], d)
        used[miss] = d
    return t, tri, used


def _spatial_order(points) -> np.ndarray:
    """Indices that sort the points along a Morton (Z-order) curve, 2^10 cells an axis: rays cast in
    this order reuse the ray caster's memory (Blender's BVH tree: 1.5 to 2 times faster than in vertex
    order on the subdivided head)."""
    if len(points) < 2:
        return np.arange(len(points))
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) * (1023.0 / max(float((hi - lo).max()), 1e-300))).astype(np.int64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return np.argsort(code, kind="stable")


def _to_mm(t, offset, mm_per_unit):
    """(mm clamped to [0, NO_HIT_MM], hit) of distances t (vertex units from the offset origins)."""
    with np.errstate(invalid="ignore", over="ignore"):
        mm = (t + offset) * mm_per_unit
    hit = np.isfinite(mm)
    return np.where(hit, np.clip(mm, 0.0, NO_HIT_MM), NO_HIT_MM), hit


def _chords(cast, origins, directions, offset, mm_per_unit):
    """(mm clamped to [0, NO_HIT_MM], hit at any distance) for rays started ``offset`` inside: the
    nearest hit of each ray and its turned copy, misses retried (see JITTER_RAD)."""
    return _to_mm(_nearest_hits(cast, origins, directions)[0], offset, mm_per_unit)


#: thickness(adaptive=True): the coarsest seed spacing (mm on the surface, as voxels of this size), and
#: the tolerance a seed's prediction of its neighbouring seeds must meet, |error| <= TOLERANCE_MM +
#: TOLERANCE_REL x thickness (0.2 mm at 0 mm, 0.7 mm at 10 mm: see the module docstring).
ADAPTIVE_SPACING_MM = 4.0
ADAPTIVE_TOLERANCE_MM = 0.2
ADAPTIVE_TOLERANCE_REL = 0.05
#: Rays per call to the caster between two steps of thickness_steps (0.2 to 0.5 s with Blender's BVH tree).
CAST_CHUNK = 1 << 15
#: Refinement levels (the spacing halves each): after the last one every vertex left is cast.
_MAX_LEVELS = 12
#: With no more than this many vertices (nor 5 % of them) left to settle after the first level, they are cast.
_FEW = 2048
#: Where the seeds of a level would be more than this fraction of its vertices, every one of them is cast
#: (the first level: a mesh too coarse for the spacing is cast as on the exact path).
_SEED_FRACTION = 0.9
_FIRST_SEED_FRACTION = 0.5
#: A prediction along a ray within this cosine of the far surface's plane is not trusted (the seed's value is taken).
_GRAZING_COS = 0.05
#: Seeds of the refinement levels keep a first hit that meets their prediction within this fraction of the
#: tolerance, without casting the turned copy (False: every ray cast as on the exact path).
_SKIP_TURNED = True
_ACCEPT = 1.0




def thickness(vertices, triangles, normals=None, mm_per_unit: float = 1.0, cast=None, *,
              offset: float | None = None, adaptive: bool = False, spacing_mm: float = ADAPTIVE_SPACING_MM,
              tolerance_mm: float = ADAPTIVE_TOLERANCE_MM,
              tolerance_rel: float = ADAPTIVE_TOLERANCE_REL) -> ThicknessResult:
    """Per-vertex distance through the mesh along the inward normal, mm (see the module docstring).

    ``vertices`` (n, 3) in Blender units (or any unit: ``mm_per_unit`` converts), ``triangles`` (m, 3)
    vertex indices, ``normals`` (n, 3) outward vertex normals (default: :func:`vertex_normals`),
    ``cast`` a ray caster on the same vertices (default: :func:`numpy_caster`), ``offset`` how far
    inside (vertex units) the rays start (default 1e-3 of the median edge).  Raises ValueError on
    arrays of the wrong shape or a bad ``mm_per_unit``; bad geometry gives NO_HIT_MM and counts.

    ``adaptive=False`` (the exact path) casts every vertex.  ``adaptive=True`` casts seeds and
    predicts the other vertices from them, casting where the predictions fail (the module docstring,
    "Adaptive"); ``spacing_mm``, ``tolerance_mm`` and ``tolerance_rel`` tune it.  The same as running
    :func:`thickness_steps` to its end."""
    return _run(thickness_steps(vertices, triangles, normals, mm_per_unit, cast, offset=offset, adaptive=adaptive,
                                spacing_mm=spacing_mm, tolerance_mm=tolerance_mm, tolerance_rel=tolerance_rel))


def thickness_steps(vertices, triangles, normals=None, mm_per_unit: float = 1.0, cast=None, *,
                    offset: float | None = None, adaptive: bool = False, spacing_mm: float = ADAPTIVE_SPACING_MM,
                    tolerance_mm: float = ADAPTIVE_TOLERANCE_MM, tolerance_rel: float = ADAPTIVE_TOLERANCE_REL):
    """:func:`thickness` as a generator: yields ``(fraction, message)`` (fraction in [0, 1], not
    decreasing) between chunks of at most :data:`CAST_CHUNK` rays, so that a caller can keep a UI
    responsive or stop; returns the ThicknessResult (``StopIteration.value``; ``yield from`` gives it).
    Arguments as :func:`thickness`; the ValueErrors are raised at the first ``next``."""
    start = time.perf_counter()
    spacing_mm, tolerance_mm, tolerance_rel = float(spacing_mm), float(tolerance_mm), float(tolerance_rel)
    if adaptive and not (math.isfinite(spacing_mm) and spacing_mm > 0):
        raise ValueError(f"spacing_mm must be positive and finite, got {spacing_mm!r}")
    if adaptive and not (tolerance_mm >= 0 and tolerance_rel >= 0):
        raise ValueError(f"tolerances must be >= 0, got {tolerance_mm!r} mm and {tolerance_rel!r}")
    v, f, n, ok, mm_per_unit, cast, offset, bad_tri, cross = _prepare(vertices, triangles, normals, mm_per_unit,
                                                                      cast, offset, indices=adaptive)
    state = _Rays(v, n, ok, offset, mm_per_unit, cast, cross)
    yield 0.0, f"thickness: {int(ok.sum()):,} rays"
    if adaptive:
        yield from _adaptive_steps(state, f, spacing_mm, tolerance_mm, tolerance_rel)
    else:
        yield from state.cast_steps(np.flatnonzero(ok), 0.0, 1.0, "rays")
    interpolated = int((ok & ~state.done).sum())
    return ThicknessResult(state.mm, state.hit, int((~ok).sum()), bad_tri, int(state.done.sum()),
                           time.perf_counter() - start, interpolated, state.done)


class _Rays:
    """The rays of the vertices (from ``offset`` inside along -N) and what casting them found."""

    def __init__(self, v, n, ok, offset, mm_per_unit, cast, cross):
        self.ok, self.offset, self.mm_per_unit, self.cast, self.cross = ok, offset, mm_per_unit, cast, cross
        self.vertices = v
        self.origins = v - offset * n
        self.directions = -n
        nv = len(v)
        self.mm = np.full(nv, NO_HIT_MM)
        self.hit = np.zeros(nv, dtype=bool)
        self.done = np.zeros(nv, dtype=bool)  # cast (the exact value)
        # Where the ray that counted met the surface (vertex units) and the unit normal of the triangle
        # there (nan: unknown), for the predictions: float32 will do (1e-7 of the size of the mesh).
        self.point = np.full((nv, 3), np.nan, dtype=np.float32)
        self.plane = np.full((nv, 3), np.nan, dtype=np.float32)
        self.fraction = 0.0

    def cast_steps(self, idx, low, high, what, expected=None, tolerance=None):
        """Cast the vertices ``idx`` (as the exact path: _nearest_hits) in chunks, in spatial order,
        yielding fractions from ``low`` to ``high``.  With ``expected`` (mm, hit) per vertex of idx and a
        ``tolerance(a, b)`` in mm: a first hit that meets the expectation within it is kept without
        casting the turned copy."""
        total = len(idx)
        order = _spatial_order(self.vertices[idx])
        idx = idx[order]
        if expected is not None:
            expected = (expected[0][order], expected[1][order])
        for s in range(0, total, CAST_CHUNK):
            chunk = idx[s:s + CAST_CHUNK]
            accept = None
            if expected is not None:
                want_mm, want_hit = expected[0][s:s + CAST_CHUNK], expected[1][s:s + CAST_CHUNK]

                def accept(t, rows, want_mm=want_mm, want_hit=want_hit):
                    got, hit = _to_mm(t, self.offset, self.mm_per_unit)
                    return hit & want_hit[rows] & (np.abs(got - want_mm[rows]) <= tolerance(got, want_mm[rows]))
            t, tri, used = _nearest_hits(self.cast, self.origins[chunk], self.directions[chunk], accept)
            self.mm[chunk], self.hit[chunk] = _to_mm(t, self.offset, self.mm_per_unit)
            self.done[chunk] = True
            with np.errstate(invalid="ignore", over="ignore"):
                self.point[chunk] = self.origins[chunk] + t[:, None] * used
            known = tri >= 0
            if known.any():
                normal, good = _unit(self.cross[tri[known]])
                self.plane[chunk[known]] = np.where(good[:, None], normal, np.nan)
            self.fraction = max(self.fraction, low + (high - low) * min(s + len(chunk), total) / max(total, 1))
            yield self.fraction, f"thickness: {min(s + len(chunk), total):,} of {total:,} {what}"

    def predict(self, seed, x):
        """(mm, hit) of the vertices ``x`` predicted from the hits of the cast vertices ``seed``: where
        x's ray meets the plane of the triangle seed's ray met (clamped as the values), else seed's value."""
        m = self.plane[seed]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            den = np.einsum("ij,ij->i", self.directions[x], m)
            t = np.einsum("ij,ij->i", self.point[seed] - self.origins[x], m) / den
            mm = (t + self.offset) * self.mm_per_unit
            good = self.hit[seed] & np.isfinite(mm) & (t > 0) & (np.abs(den) > _GRAZING_COS)
        return np.where(good, np.clip(mm, 0.0, NO_HIT_MM), self.mm[seed]), self.hit[seed]


def _normal_bins(n) -> np.ndarray:
    """One of 24 bins per unit normal: the axis of its largest component and the signs of all three
    (opposite normals always fall in different bins)."""
    a = np.abs(n)
    axis = np.where(a[:, 0] >= np.maximum(a[:, 1], a[:, 2]), 0, np.where(a[:, 1] >= a[:, 2], 1, 2))
    return axis * 8 + (n[:, 0] > 0) * 4 + (n[:, 1] > 0) * 2 + (n[:, 2] > 0)


def _spread_bits(x):
    """The low 21 bits of each integer spread to every third bit (for a Morton code)."""
    x = x & 0x1FFFFF
    x = (x | (x << 32)) & 0x1F00000000FFFF
    x = (x | (x << 16)) & 0x1F0000FF0000FF
    x = (x | (x << 8)) & 0x100F00F00F00F00F
    x = (x | (x << 4)) & 0x10C30C30C30C30C3
    return (x | (x << 2)) & 0x1249249249249249


class _Voxels:
    """The vertices sorted once by normal bin and Morton code of a fine voxel grid, so that the clusters
    of every level (voxels of side ``fine * 2^(levels - k)`` and normal bin) are runs of that order."""

    #: Bits per axis of the fine grid (3 x 19 + 5 bits of normal bin fit an int64).
    BITS = 19

    def __init__(self, pm, bins, ok, spacing_mm, max_levels):
        self.lo = pm[ok].min(axis=0)
        extent = float((pm[ok].max(axis=0) - self.lo).max())
        # The number of halvings the fine grid allows (0: only the first level, at spacing_mm).
        room = (2**self.BITS - 1) * spacing_mm / max(extent, 1e-300)
        self.levels = int(min(max_levels, math.floor(math.log2(room)))) if room >= 1.0 else -1
        if self.levels < 0:
            return
        self.fine = spacing_mm / 2.0**self.levels
        idx = np.flatnonzero(ok)
        cells = (pm[idx] - self.lo) / self.fine  # in fine cells
        q = np.minimum(cells.astype(np.int64), 2**self.BITS - 1)
        code = (bins[idx].astype(np.int64) << (3 * self.BITS)) | _spread_bits(q[:, 0]) | (
            _spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
        order = np.argsort(code)
        self.vertex = idx[order]  # the ok vertices in the order
        self.code = code[order]
        self.cells = cells[order].astype(np.float32)  # only to rank a voxel's vertices: float32 will do

    def clusters(self, in_play, level, prefer):
        """For the vertices ``in_play`` (bool per vertex) at ``level``: (their ids, in the order; the
        representative of each; its cluster's size), the representative a ``prefer``-red vertex where
        its cluster has one, else the vertex nearest the voxel's centre."""
        keep = np.flatnonzero(in_play[self.vertex])
        ids = self.vertex[keep]
        key = self.code[keep] >> (3 * (self.levels - level))
        first = np.ones(len(keep), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        cluster = np.cumsum(first) - 1
        starts = np.flatnonzero(first)
        counts = np.diff(np.append(starts, len(keep)))
        cell = self.cells[keep] * np.float32(0.5 ** (self.levels - level))
        cell -= np.floor(cell)
        cell -= np.float32(0.5)
        rank = np.where(prefer[ids], np.float32(-1.0), np.einsum("ij,ij->i", cell, cell))
        best = np.flatnonzero(rank == np.minimum.reduceat(rank, starts)[cluster])
        best = best[np.append(True, cluster[best[1:]] != cluster[best[:-1]])]
        return ids, ids[best][cluster], counts[cluster]


def _adaptive_steps(rays: _Rays, f, spacing_mm, tolerance_mm, tolerance_rel):
    """The adaptive path (module docstring, "Adaptive"): fills ``rays`` (cast vertices exact, the
    others predicted from their seed)."""
    ok = rays.ok
    nv = len(ok)
    total = int(ok.sum())
    if total == 0:
        return
    index = np.int32 if nv < 2**31 else np.int64
    # Each edge once (a < b; on a boundary half of the edges may be left out: their ends stay linked).
    corners = f.astype(index)
    a = np.concatenate([corners[:, 0], corners[:, 1], corners[:, 2]])
    b = np.concatenate([corners[:, 1], corners[:, 2], corners[:, 0]])
    del corners
    keep = (a < b) & ok[a] & ok[b]
    edge_a, edge_b = a[keep], b[keep]
    del a, b, keep
    voxels = _Voxels(rays.vertices * rays.mm_per_unit, _normal_bins(-rays.directions), ok, spacing_mm, _MAX_LEVELS)
    yield 0.0, f"thickness: seeds for {total:,} vertices"
    group = np.arange(nv, dtype=index)  # the cast vertex each vertex takes its value from
    size = np.ones(nv, dtype=np.int64)  # each seed's group size
    active = ok.copy()
    h = spacing_mm
    for level in range(max(voxels.levels, 0) + 1):
        count = int(active.sum())
        if count == 0:
            break
        # The last level, what is left is few, or a mesh so large for the spacing that the grid cannot
        # index it (more than 2^19 voxels across): every vertex left is cast.
        final = level >= voxels.levels or (level > 0 and count <= min(_FEW, 0.05 * total))
        if not final:
            idx, rep, sizes = voxels.clusters(active, level, rays.done)
            if np.count_nonzero(rep == idx) > (_SEED_FRACTION if level else _FIRST_SEED_FRACTION) * len(idx):
                final = True  # seeds would be most of the vertices (a coarse mesh, or the last levels)
        if final:
            idx = np.flatnonzero(active)
            rep, sizes = idx, np.ones(len(idx), dtype=np.int64)
        is_seed = np.zeros(nv, dtype=bool)
        is_seed[rep] = True
        seeds = np.flatnonzero(is_seed & ~rays.done)
        del is_seed
        # Progress: the vertices settled before this level, and half of what is left for its rays.
        low = max(rays.fraction, 1.0 - count / total)
        yield low, f"thickness: {len(seeds):,} seeds at {h:.3g} mm for {count:,} vertices"
        expected = rays.predict(group[seeds], seeds) if level > 0 and _SKIP_TURNED else None
        yield from rays.cast_steps(seeds, low, low + 0.5 * (1.0 - low), f"rays at {h:.3g} mm", expected,
                                   lambda x, y: _ACCEPT * (tolerance_mm + tolerance_rel * np.minimum(x, y)))
        group[idx] = rep
        size[rep] = sizes
        if final:
            break
        # Check every pair of neighbouring groups that touches the active region, both ways: a seed's
        # plane must predict the other seed's exact value (and whether it hit); a group whose seed fails
        # is split at half the spacing next level (a settled one is opened again).
        touch = np.flatnonzero(active[edge_a] | active[edge_b])
        ga, gb = group[edge_a[touch]], group[edge_b[touch]]
        cross = ga != gb
        ga, gb = ga[cross].astype(np.int64), gb[cross].astype(np.int64)
        pair = np.sort(np.minimum(ga, gb) * nv + np.maximum(ga, gb))
        pair = pair[np.append(True, pair[1:] != pair[:-1])] if pair.size else pair
        ga, gb = pair // nv, pair % nv
        del touch, cross, pair
        marked = np.zeros(nv, dtype=bool)
        for seed, other in ((ga, gb), (gb, ga)):  # a group of one vertex is exact: nothing to check
            split = size[seed] > 1
            seed, other = seed[split], other[split]
            predicted, _ = rays.predict(seed, other)
            value = rays.mm[other]
            fail = (rays.hit[seed] != rays.hit[other]) | (
                np.abs(predicted - value) > tolerance_mm + tolerance_rel * np.minimum(predicted, value))
            marked[seed[fail]] = True
        active = ok & marked[group]
        h *= 0.5
    rest = np.flatnonzero(ok & ~rays.done)
    if rest.size:
        rays.mm[rest], rays.hit[rest] = rays.predict(group[rest], rest)
    rays.fraction = 1.0
    yield 1.0, f"thickness: {int(rays.done.sum()):,} of {total:,} vertices cast, the others predicted"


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
    v, f, n, ok, mm_per_unit, cast, offset, bad_tri, _ = _prepare(vertices, triangles, normals, mm_per_unit,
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


def encode_thickness(mm, no_hit=None) -> np.ndarray:
    """The map's code exp(-d / THICKNESS_CODE_MM) of thicknesses ``mm`` (float32 in, float32 out; else
    float64), 0 where ``no_hit`` (bool, same shape) or, without it, where d >= NO_HIT_MM: the ray left the
    mesh, so no light crosses there.  Negative d is taken as 0 (code 1)."""
    d = np.asarray(mm)
    if d.dtype != np.float32:
        d = d.astype(np.float64)
    code = np.exp(-np.maximum(d, 0) / d.dtype.type(THICKNESS_CODE_MM))
    gone = (d >= NO_HIT_MM) if no_hit is None else np.asarray(no_hit, dtype=bool)
    return np.where(gone | np.isnan(d), d.dtype.type(0), code)


#: Super time-stepping of :func:`spread_code` (Alexiades, Amiez and Gremaud 1996): at most this many
#: sub-steps a cycle, and the damping nu (larger: more stable against round-off, fewer time a cycle).
_SPREAD_SUBSTEPS = 12
_SPREAD_DAMPING = 0.05


def _sts_reach(substeps: int, nu: float) -> float:
    """The time (in explicit steps) that one super step of ``substeps`` sub-steps covers."""
    root = math.sqrt(nu)
    a, b = (1.0 + root) ** (2 * substeps), (1.0 - root) ** (2 * substeps)
    return substeps / (2.0 * root) * (a - b) / (a + b)


def _position_nodes(v, finite):
    """One node per position (to 1e-4 mm; non-finite vertices each their own): (node per vertex, count)."""
    q = np.round(np.where(finite[:, None], v, 0.0) / 1e-4).astype(np.int64)
    ranks = [np.unique(q[:, k], return_inverse=True)[1].reshape(-1) for k in range(3)]
    if len(v) < 2**21:  # three ranks of 21 bits in one int64 key
        key = (ranks[0] << 42) | (ranks[1] << 21) | ranks[2]
        key = np.where(finite, key, -1 - np.arange(len(v)))
        _, node = np.unique(key, return_inverse=True)
    else:
        rows = np.stack(ranks, axis=1)
        rows[~finite] = -1 - np.arange(len(v))[~finite, None]
        _, node = np.unique(rows, axis=0, return_inverse=True)
    node = node.reshape(-1)
    return node, int(node.max()) + 1


def spread_code(code, vertices_mm, triangles, sigma_mm: float = LATERAL_SPREAD_MM) -> np.ndarray:
    """Per-vertex thickness codes ``code`` (:func:`encode_thickness`, in [0, 1]) spread over the surface as
    light that crosses a thin part spreads sideways: the heat equation on the mesh to time t = sigma^2 / 2
    (``sigma_mm``: mm, the standard deviation per surface axis of a point's spread), with the graph
    Laplacian (Lf)_i = 4 / deg_i * sum_j (f_j - f_i) / l_ij^2 (l_ij the edge in mm: on a regular 2-D mesh
    of spacing h the Laplacian to O(h^2); its second moment exact on a regular grid, so a point spreads to
    variance sigma^2 there).  ``vertices_mm`` (n, 3) in mm, ``triangles`` (m, 3).  The code is spread, not
    d: it averages as a transmittance does (THICKNESS_CODE_MM).

    Vertices at the same position (split at UV seams or sharp edges) are one node, so the spread crosses
    seams; each connected part is spread on its own, so a part's codes do not depend on the others in
    the object (a UDIM tile bakes as its island alone, tests/test_udim.py).  The time is covered by super
    time-stepping (:data:`_SPREAD_SUBSTEPS` sub-steps a cycle: the cost grows as sigma / h, not
    (sigma / h)^2 as plain explicit steps; a grid of 850k vertices 0.3 mm apart, sigma 2 mm: 3.3 s on
    one core, 2026-12-25), each sub-step within the explicit limit of the nodes' rates (Gershgorin), the
    5 % of nodes with the shortest edges slowed to the others' rate (they spread through their
    neighbours).  Super steps need not keep every value inside its neighbours' range, so the result is
    clipped to [0, 1]; at this damping a spike of 1 among 0s and a step from 1 to 0 come back without
    any value outside it (checked on a 0.25 mm grid, sigma 1.5 and 2 mm).  Triangles with a non-finite
    corner and zero-length edges count for nothing; a vertex with no usable edge keeps its code; a
    mesh whose edges are all much longer than sigma (a slab of 30 mm triangles) is left nearly
    unchanged.  Returns float64 (n,)."""
    c = np.asarray(code, dtype=np.float64).reshape(-1).copy()
    v = np.asarray(vertices_mm, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(c) != len(v):
        raise ValueError(f"{len(c)} codes for {len(v)} vertices")
    sigma = float(sigma_mm)
    if not (sigma > 0.0 and math.isfinite(sigma)) or not f.size or not len(v):
        return c
    finite = np.isfinite(v).all(axis=1)
    node, n_nodes = _position_nodes(v, finite)
    position = np.zeros((n_nodes, 3))
    position[node] = np.where(finite[:, None], v, 0.0)
    value = np.bincount(node, c, n_nodes) / np.bincount(node, minlength=n_nodes)
    fn = node[f[finite[f].all(axis=1)]]
    a = np.concatenate([fn[:, 0], fn[:, 1], fn[:, 2]])
    b = np.concatenate([fn[:, 1], fn[:, 2], fn[:, 0]])
    key = np.sort(np.minimum(a, b) * n_nodes + np.maximum(a, b))  # each edge once (sorted, not hashed: faster)
    key = key[np.append(True, key[1:] != key[:-1])]
    lo, hi = key // n_nodes, key % n_nodes
    keep = lo != hi
    lo, hi = lo[keep], hi[keep]
    length2 = np.einsum("ij,ij->i", position[lo] - position[hi], position[lo] - position[hi])
    keep = length2 > 0
    lo, hi, length2 = lo[keep], hi[keep], length2[keep]
    if not len(lo):
        return c
    # Each connected part on its own (its own time step): a part's map does not depend on what else the
    # object holds (a UDIM tile bakes as its island alone).
    component = _components(lo, hi, n_nodes)
    order = np.argsort(component[lo], kind="stable")
    lo, hi, length2 = lo[order], hi[order], length2[order]
    edge_part = component[lo]
    bounds = np.flatnonzero(np.append(True, edge_part[1:] != edge_part[:-1]))
    out = value.copy()
    for first, last in zip(bounds, np.append(bounds[1:], len(lo))):
        members = np.sort(np.concatenate([lo[first:last], hi[first:last]]))  # sorted, not hashed: faster
        members = members[np.append(True, members[1:] != members[:-1])]
        local = np.searchsorted(members, lo[first:last]), np.searchsorted(members, hi[first:last])
        out[members] = _spread_part(value[members], *local, length2[first:last], 0.5 * sigma * sigma)
    return np.clip(out[node], 0.0, 1.0)


#: :func:`spread_code_steps` spreads meshes of more triangles than this with the implicit heat solve
#: (core.curvature.smooth_field_steps: multigrid, linear in the mesh, in steps of a second at most) instead
#: of :func:`spread_code` (exactly Gaussian, but its cost grows as n sigma / h in one uninterrupted call:
#: 1.7 s at 424k triangles, some 20 s at 1.7M).  Near the switch both take a fraction of a second (the
#: scanned head subdivided once, 106k triangles: 0.11 s explicit, 0.21 s implicit; twice, 424k: 1.68 /
#: 1.18 s; this 2-core machine, 2026-12-25).
SPREAD_EXPLICIT_MAX_TRIANGLES = 200_000


def spread_code_steps(code, vertices_mm, triangles, sigma_mm: float = LATERAL_SPREAD_MM):
    """The thickness code per vertex spread sideways over ``sigma_mm`` (mm): :func:`spread_code` on meshes
    of up to :data:`SPREAD_EXPLICIT_MAX_TRIANGLES` triangles, above it core.curvature.smooth_field_steps
    (the heat kernel of the same variance sigma^2 per axis, the curvature's three implicit steps: a kernel
    (1 + sigma^2 |xi|^2 / 6)^-3 in frequency, more peaked than the Gaussian; a straight step from 1 to 0
    comes out within 0.03 of the Gaussian's, tests/test_thickness.py), clipped to [0, 1].  A generator of
    ``(fraction, message)``; returns float64 (n,).  The implicit path's notes on the mesh (its repairs) are
    dropped: the curvature's smoothing of the same mesh reports the same."""
    f = np.asarray(triangles).reshape(-1, 3)
    if len(f) <= SPREAD_EXPLICIT_MAX_TRIANGLES or not (float(sigma_mm) > 0.0 and math.isfinite(float(sigma_mm))):
        yield 0.0, "thickness: spreading the code sideways"
        return spread_code(code, vertices_mm, triangles, sigma_mm)
    from . import curvature

    c = np.asarray(code, dtype=np.float64).reshape(-1)
    steps = curvature.smooth_field_steps(vertices_mm, f, c, sigma_mm=float(sigma_mm), notes=[])
    out = yield from relabelled(steps, f"thickness: spreading the code sideways over {float(sigma_mm):g} mm")
    return np.clip(out, 0.0, 1.0)


def _components(lo, hi, n_nodes) -> np.ndarray:
    """The connected component (its smallest node) of every node of the graph with edges ``lo``-``hi``:
    hooking each edge's larger root under the smaller, then pointer jumping, until nothing changes."""
    parent = np.arange(n_nodes)
    while True:
        a, b = parent[lo], parent[hi]
        before = parent.copy()
        np.minimum.at(parent, np.maximum(a, b), np.minimum(a, b))
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped
        if np.array_equal(parent, before):
            return parent


def _spread_part(value, lo, hi, length2, total) -> np.ndarray:
    """:func:`spread_code`'s heat flow to time ``total`` (mm^2) on one connected part: node values
    ``value``, edges ``lo``-``hi`` (local indices) of squared lengths ``length2`` (mm^2)."""
    n_nodes = len(value)
    # Both directions, sorted by the receiving node: each sub-step is a gather and a reduceat.
    i, j = np.concatenate([lo, hi]), np.concatenate([hi, lo])
    order = np.argsort(i, kind="stable")
    i, j, length2 = i[order], j[order], np.concatenate([length2, length2])[order]
    degree = np.bincount(i, minlength=n_nodes)
    rate = 4.0 / (degree[i] * length2)  # (L f)_i = sum_j rate (f_j - f_i)
    out_rate = np.bincount(i, rate, n_nodes)
    cap = float(np.percentile(out_rate[out_rate > 0], 95.0))
    rate = rate * np.minimum(1.0, cap / np.maximum(out_rate, 1e-300))[i]
    starts = np.flatnonzero(np.append(True, i[1:] != i[:-1]))
    receiving = i[starts]
    out_rate = np.zeros(n_nodes)
    out_rate[receiving] = np.add.reduceat(rate, starts)
    explicit = 1.0 / cap  # Gershgorin: every eigenvalue of -L within [0, 2 cap]; Euler is stable to 2 / (2 cap)
    cycles = max(1, math.ceil(total / (explicit * _sts_reach(_SPREAD_SUBSTEPS, _SPREAD_DAMPING))))
    substeps = next(n for n in range(1, _SPREAD_SUBSTEPS + 1)
                    if explicit * _sts_reach(n, _SPREAD_DAMPING) >= total / cycles)
    nu = _SPREAD_DAMPING
    taus = np.array([1.0 / ((nu - 1.0) * math.cos(math.pi * (2 * k - 1) / (2 * substeps)) + 1.0 + nu)
                     for k in range(1, substeps + 1)])
    taus *= (total / cycles) / taus.sum()  # exactly t over the cycles (each cycle within its stable reach)
    x = value
    for _ in range(cycles):
        for tau in taus:
            flow = np.zeros(n_nodes)
            flow[receiving] = np.add.reduceat(rate * x[j], starts)
            x = x + tau * (flow - out_rate * x)
    return x


def decode_thickness(code) -> np.ndarray:
    """d = -THICKNESS_CODE_MM ln c (mm) of map codes ``code``; c <= 0 (no hit) reads NO_HIT_MM."""
    c = np.asarray(code, dtype=np.float64)
    with np.errstate(divide="ignore"):
        d = -THICKNESS_CODE_MM * np.log(np.clip(c, 0.0, 1.0))
    return np.where(c > 0, np.minimum(d, NO_HIT_MM), NO_HIT_MM)


def thickness_stats(mm, no_hit=None) -> dict:
    """What a bake records about a thickness map (the keys ``core.transmission.thin_parts`` reads).

    ``mm``: thickness values (per vertex, or the covered texels of a baked map), mm; ``no_hit``: bool,
    same shape, where the ray left the mesh (default: ``mm >= NO_HIT_MM``), or a ThicknessResult.
    Returns {"min", "median", "max"} in mm over all values (no-hit ones count as NO_HIT_MM, as in the
    map), "fraction_below_3mm" (values < THIN_MM), "no_hit_fraction", "no_hit_mm" (NO_HIT_MM) and
    "count"; the figures are None when there are no values."""
    if isinstance(mm, ThicknessResult):
        mm, no_hit = mm.mm, ~mm.hit
    mm = np.asarray(mm).reshape(-1)
    if mm.dtype.kind != "f":
        mm = mm.astype(np.float64)  # float32 texels stay float32 (four 4096^2 tiles: 64M of them)
    no_hit = mm >= NO_HIT_MM if no_hit is None else np.asarray(no_hit, dtype=bool).reshape(-1)
    out = {"min": None, "median": None, "max": None, f"fraction_below_{THIN_MM:g}mm": None,
           "no_hit_fraction": None, "no_hit_mm": NO_HIT_MM, "count": int(mm.size), "fraction_below_mm": None}
    if mm.size:
        out.update({"min": float(mm.min()), "median": float(np.median(mm)), "max": float(mm.max()),
                    f"fraction_below_{THIN_MM:g}mm": float((mm < THIN_MM).mean()),
                    "no_hit_fraction": float(no_hit.mean()),
                    # By texel: the plan's thin-part test reads the share below the visible thickness.
                    "fraction_below_mm": {f"{t:g}": float((mm < t).mean()) for t in FRACTION_THRESHOLDS_MM}})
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
