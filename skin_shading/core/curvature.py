"""Per-vertex mean curvature of a triangle mesh, for the curvature (1/r) axis of the pre-integrated LUT.

Pure numpy and the standard library (Blender's Python has numpy but no scipy); never imports bpy.

Public API: :func:`vertex_curvature`, :class:`CurvatureWarning`, :func:`curvature_stats`, and
:func:`bench` (timing and accuracy on a UV sphere).

Estimator
---------
The cotangent-Laplacian mean-curvature normal (Meyer, Desbrun, Schröder & Barr 2003, "Discrete
differential-geometry operators for triangulated 2-manifolds")::

    K_i = sum_j (cot a_ij + cot b_ij) (x_i - x_j)        (= 4 A_i H_i n_i)
    H_i = (K_i . n_i) / (4 A_i)

a_ij, b_ij are the angles opposite edge ij in its two faces, n_i the area-weighted vertex normal
(the sum of the incident faces' cross products, normalised), A_i the vertex's area.  For a sphere of
radius r this gives H = 1/r: the curvature the LUT's 1/r axis expects (1/r of the best-fitting
sphere, |k1 + k2| / 2), in 1/(mesh unit).  It is signed: positive where the surface is convex
with respect to the faces' right-hand-rule normals, negative where it is concave.

A_i is the circumcentric (Voronoi) area sum_j (cot a_ij + cot b_ij) |x_i - x_j|^2 / 8, which makes
the estimate exact (to rounding) at every vertex whose 1-ring lies on a sphere, for any
triangulation, when n_i is the sphere's normal: K_i . x_i = sum_j w_ij |x_i - x_j|^2 / 2 = 4 A_i.
Meyer's mixed area (Voronoi for non-obtuse triangles, half or a quarter of the triangle for obtuse
ones) breaks that identity and is about 10x less accurate on UV spheres (1.2 % against 0.03 % at
16 x 8), so it is used only as the fallback described below.

Known failure modes, and what the code does about each:

- Obtuse (non-Delaunay) triangles: cotangent weights go negative and the Voronoi area of a vertex
  can become tiny or negative.  Where it is not within a factor 2 of Meyer's mixed area (which is
  always positive) the mixed area is used instead, so no division blows up; the numerator K_i
  needs no change (it is the gradient of the 1-ring's area, valid for any angles).
- Boundaries: the formula assumes a closed 1-ring and is meaningless on boundary vertices (it
  measures the rim's in-plane bend).  Boundary vertices, and vertices on non-manifold edges
  (3+ faces), take the mean of their neighbours' estimates, filled inwards-out from interior
  vertices for up to 32 passes; those with none within reach get 0 (a warning says how many).
  A plane with a border gives 0, an open hemisphere about 1/r up to its rim.  Boundaries are
  ordinary in real meshes (neck, eye and mouth holes), so filling them is not reported; only the
  vertices left at 0 are.
- Degenerate triangles: faces of (relative) zero area, with a zero-length edge or a repeated
  index, or touching a NaN/Inf vertex are ignored (a warning counts them); the vertices around the
  hole they leave are boundary vertices.  Near-degenerate (sliver) faces are kept: their weights
  are large but finite.
- Noise: the estimate is a second derivative, so vertex jitter of size e on edges of length h
  adds errors of order e / h^2.  ``smoothing`` averages the signed field over 1-rings (area
  weighted) that many times, which damps it; the mean over the surface is kept.
- Sign: it comes from the normal, so it needs consistently wound faces (inconsistent winding is
  not repaired: it tilts or shrinks the normal, and with it the projection); a vertex whose
  incident faces cancel (zero normal) is treated like a boundary vertex.

Other input repairs (each counted in one :class:`CurvatureWarning`): vertices in no face and
vertices with NaN/Inf coordinates get 0; boundary vertices at exactly the same position as another
boundary vertex (split seams, triangle soups) are merged for the computation and share the result;
when non-manifold edges are found, faces with the same three vertices are kept once.  Quads are
split along their shorter diagonal.  Coordinates are centred and divided by a power of two before
computing, so any scale (1e-6 or 1e6 units) works and the result scales as 1/scale.

Malformed input (wrong shapes, non-integer faces, indices out of range, a negative smoothing
count) raises ValueError.
"""

from __future__ import annotations

import math
import operator
import time
import warnings

import numpy as np

__all__ = ["CurvatureWarning", "bench", "curvature_stats", "vertex_curvature"]

# A face is ignored when |(b - a) x (c - a)| <= _ZERO_AREA * (its longest edge)^2, i.e. when its
# smallest angle is below roughly 1e-12 rad: relative, so the test does not depend on the mesh's scale.
_ZERO_AREA = 1e-12
# Boundary/non-manifold vertices are filled from their neighbours for at most this many passes.
_FILL_PASSES = 32


class CurvatureWarning(UserWarning):
    """:func:`vertex_curvature` repaired its input; the message says what and how many."""


def _validate(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices)
    if v.dtype.kind not in "fiu":
        raise ValueError(f"vertices must be a real numeric array, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    v = v.astype(np.float64, copy=False)
    f = np.asarray(faces)
    if f.size == 0:
        return v, np.zeros((0, 3), dtype=np.int64)
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"faces must have shape (m, 3) (triangles) or (m, 4) (quads), got {f.shape}")
    if f.dtype.kind not in "iu":
        raise ValueError(f"faces must be an integer array of vertex indices, got dtype {f.dtype}")
    n = len(v)
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= n:
        bad = np.flatnonzero(((f < 0) | (f >= n)).any(axis=1))
        raise ValueError(
            f"faces index vertices out of range [0, {n}): {len(bad)} face(s), the first is face "
            f"{int(bad[0])} = {f[bad[0]].tolist()}"
        )
    return v, f.astype(np.int64, copy=False)


def _normalise(v: np.ndarray, finite: np.ndarray) -> tuple[np.ndarray, int]:
    """Centre the finite vertices on their bounding box and divide by 2**e, the power of two just
    above its half-size (exact in binary, so scaling a mesh by 2^k scales the result by exactly
    2^-k); returns the coordinates and e.  Vertices that still are not finite (overflow) are
    cleared from ``finite`` and set to 0."""
    fv = v if finite.all() else v[finite]
    if len(fv) == 0:
        return np.zeros_like(v), 0
    lo, hi = fv.min(axis=0), fv.max(axis=0)
    centre = lo * 0.5 + hi * 0.5
    extent = float((hi * 0.5 - lo * 0.5).max())
    e = math.frexp(extent)[1] if extent > 0.0 and math.isfinite(extent) else 0
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.ldexp(v - centre, -e)
    ok = np.isfinite(x).all(axis=1)
    if not ok.all():
        finite &= ok
        x[~finite] = 0.0
    return x, e


def _split_quads(x: np.ndarray, f: np.ndarray) -> np.ndarray:
    if f.shape[1] == 3:
        return f
    d02 = ((x[f[:, 0]] - x[f[:, 2]]) ** 2).sum(axis=1)
    d13 = ((x[f[:, 1]] - x[f[:, 3]]) ** 2).sum(axis=1)
    use13 = d13 < d02  # NaN compares False: diagonal 0-2
    t1 = np.where(use13[:, None], f[:, [0, 1, 3]], f[:, [0, 1, 2]])
    t2 = np.where(use13[:, None], f[:, [1, 2, 3]], f[:, [0, 2, 3]])
    return np.concatenate([t1, t2])


def _edges(f: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique undirected edge keys (min * n + max) of the faces, and how many faces use each."""
    a, b = f, np.roll(f, -1, axis=1)
    keys = np.sort((np.minimum(a, b) * n + np.maximum(a, b)).ravel())
    if len(keys) == 0:
        return keys, np.zeros(0, dtype=np.int64)
    start = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
    counts = np.diff(np.append(start, len(keys)))
    return keys[start], counts


def _weld_boundary(x: np.ndarray, f: np.ndarray, bverts: np.ndarray) -> np.ndarray | None:
    """Map boundary vertices at exactly the same position to the lowest such index, or None."""
    if len(bverts) < 2:
        return None
    p = x[bverts]
    order = np.lexsort((bverts, p[:, 2], p[:, 1], p[:, 0]))  # by position, then by index
    ps = p[order]
    same = (ps[1:] == ps[:-1]).all(axis=1)
    if not same.any():
        return None
    first = np.concatenate([[True], ~same])  # first (lowest index) of each group of equal positions
    bs = bverts[order]
    remap = np.arange(len(x))
    remap[bs] = bs[first][np.cumsum(first) - 1]
    return remap


def vertex_curvature(vertices, faces, smoothing: int = 0, *, signed: bool = False) -> np.ndarray:
    """Mean curvature per vertex in 1/(mesh unit): ``|k1 + k2| / 2``, 1/r for a sphere of radius r.

    vertices: (n, 3) array of any real dtype.  faces: (m, 3) integer triangles, or (m, 4) quads,
    each split into two triangles along its shorter diagonal; faces wound counter-clockwise seen
    from outside (right-hand rule) for ``signed``.
    smoothing: iterations of area-weighted averaging of the (signed) curvature over each vertex
    and its 1-ring; 0 = none.
    signed: return the signed mean curvature, positive where the surface is convex with respect
    to the face normals, negative where concave (a sphere with inward faces gives -1/r).

    Returns float64 (n,), finite everywhere.  The estimator, its failure modes and the repairs
    (reported by one :class:`CurvatureWarning`) are described in the module docstring.
    Raises ValueError for malformed input: shapes, non-integer faces, out-of-range indices.
    """
    try:
        smoothing = operator.index(smoothing)
    except TypeError:
        raise ValueError(f"smoothing must be a non-negative integer, got {smoothing!r}") from None
    if smoothing < 0:
        raise ValueError(f"smoothing must be a non-negative integer, got {smoothing}")
    v, f = _validate(vertices, faces)
    n = len(v)
    out = np.zeros(n, dtype=np.float64)
    if n == 0:
        return out
    repairs: list[str] = []
    finite = np.isfinite(v).all(axis=1)
    x, exponent = _normalise(v, finite)
    f = _split_quads(x, f)

    # --- faces: drop those that cannot carry a cotangent estimate ------------------------------
    used_any = np.zeros(n, dtype=bool)
    used_any[f.ravel()] = True
    keep = np.ones(len(f), dtype=bool)
    n_nonfinite_faces = 0
    if not finite.all():
        bad = ~finite[f].all(axis=1)
        n_nonfinite_faces = int(bad.sum())
        keep &= ~bad
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    n_repeated = int((repeated & keep).sum())
    keep &= ~repeated
    p0, p1, p2 = x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0  # e_k is the edge opposite corner k
    del p0, p1, p2
    l0, l1, l2 = (e0 * e0).sum(1), (e1 * e1).sum(1), (e2 * e2).sum(1)
    cr = np.cross(e1, e2)  # = (p1 - p0) x (p2 - p0): twice the area, along the face normal
    dbl = np.sqrt((cr * cr).sum(1))
    lmax = np.maximum(np.maximum(l0, l1), l2)
    zero_area = keep & ~(dbl > _ZERO_AREA * lmax)
    n_zero_area = int(zero_area.sum())
    n_zero_edge = int((zero_area & (np.minimum(np.minimum(l0, l1), l2) == 0.0)).sum())
    keep &= ~zero_area
    if n_nonfinite_faces:
        repairs.append(f"{n_nonfinite_faces} faces touching a NaN/Inf vertex ignored")
    if n_repeated:
        repairs.append(f"{n_repeated} faces with a repeated vertex index ignored")
    if n_zero_area:
        extra = f" ({n_zero_edge} with a zero-length edge)" if n_zero_edge else ""
        repairs.append(f"{n_zero_area} zero-area faces{extra} ignored")
    if not keep.all():
        f, e0, e1, e2 = (a[keep] for a in (f, e0, e1, e2))
        l0, l1, l2, cr, dbl = (a[keep] for a in (l0, l1, l2, cr, dbl))

    # --- topology: boundary / non-manifold edges, seams ----------------------------------------
    remap = None
    keys, counts = _edges(f, n)
    if (counts == 1).any():
        bk = keys[counts == 1]
        remap = _weld_boundary(x, f, np.unique(np.concatenate([bk // n, bk % n])))
        if remap is not None:
            n_merged = int((remap != np.arange(n)).sum())
            repairs.append(f"{n_merged} boundary vertices at the same position as another merged")
            f = remap[f]
            keys, counts = _edges(f, n)
    if (counts >= 3).any():
        s = np.sort(f, axis=1)
        order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
        ss = s[order]
        dup = np.zeros(len(f), dtype=bool)
        dup[order[1:]] = (ss[1:] == ss[:-1]).all(axis=1)
        if dup.any():
            repairs.append(f"{int(dup.sum())} duplicate faces (same three vertices) ignored")
            k = ~dup
            f, e0, e1, e2 = (a[k] for a in (f, e0, e1, e2))
            l0, l1, l2, cr, dbl = (a[k] for a in (l0, l1, l2, cr, dbl))
            keys, counts = _edges(f, n)
    unreliable = np.zeros(n, dtype=bool)
    bk = keys[counts == 1]
    unreliable[bk // n] = True
    unreliable[bk % n] = True
    nm = keys[counts >= 3]
    if len(nm):
        nmv = np.unique(np.concatenate([nm // n, nm % n]))
        repairs.append(
            f"{len(nm)} non-manifold edges (3+ faces): their {len(nmv)} vertices take their neighbours' mean"
        )
        unreliable[nmv] = True
    eu, ev = keys // n, keys % n  # unique undirected edges of the kept faces

    # --- cotangent Laplacian, areas, normals ---------------------------------------------------
    # cot at corner k = (dot of the two edges leaving k) / |cross|.
    c0 = -(e2 * e1).sum(1) / dbl
    c1 = -(e0 * e2).sum(1) / dbl
    c2 = -(e1 * e0).sum(1) / dbl
    idx = f.T.ravel()  # corner 0 of every face, then corner 1, then corner 2
    # K contributions per corner: c_opposite * (x_i - x_j) for its two edges.
    # (p0 - p1 = -e2, p0 - p2 = e1, p1 - p2 = -e0)
    k0 = c1[:, None] * e1 - c2[:, None] * e2
    k1 = c2[:, None] * e2 - c0[:, None] * e0
    k2 = c0[:, None] * e0 - c1[:, None] * e1
    kk = np.concatenate([k0, k1, k2])
    K = np.stack([np.bincount(idx, kk[:, c], n) for c in range(3)], axis=1)
    N = np.stack([np.bincount(idx, np.tile(cr[:, c], 3), n) for c in range(3)], axis=1)
    vor = np.concatenate([(c1 * l1 + c2 * l2), (c2 * l2 + c0 * l0), (c0 * l0 + c1 * l1)]) * 0.125
    area = 0.5 * dbl
    obtuse = np.stack([c0 < 0, c1 < 0, c2 < 0])  # cot < 0 <=> angle > 90 degrees
    mixed = np.where(
        obtuse.any(axis=0), np.where(obtuse, 0.5 * area, 0.25 * area), vor.reshape(3, -1)
    ).ravel()
    a_vor = np.bincount(idx, vor, n)
    a_mix = np.bincount(idx, mixed, n)
    has_face = a_mix > 0.0
    a_use = np.where((a_vor >= 0.5 * a_mix) & (a_vor <= 2.0 * a_mix), a_vor, a_mix)
    n_len = np.sqrt((N * N).sum(1))
    zero_normal = has_face & ~(n_len > 1e-9 * a_mix)
    if zero_normal.any():
        repairs.append(
            f"{int(zero_normal.sum())} vertices whose faces' normals cancel take their neighbours' mean"
        )
        unreliable |= zero_normal
    with np.errstate(divide="ignore", invalid="ignore"):
        h = (K * N).sum(1) / (n_len * 4.0 * a_use)
    good = has_face & ~unreliable & np.isfinite(h)
    h = np.where(good, h, 0.0)

    # --- fill boundary / non-manifold vertices from their neighbours ---------------------------
    todo = has_face & ~good
    if todo.any():
        sel = todo[eu] | todo[ev]
        su, sv = eu[sel], ev[sel]
        known = good.copy()
        for _ in range(_FILL_PASSES):
            kw = known.astype(np.float64)
            hv = h * kw
            tot = np.bincount(su, hv[sv], n) + np.bincount(sv, hv[su], n)
            cnt = np.bincount(su, kw[sv], n) + np.bincount(sv, kw[su], n)
            new = todo & ~known & (cnt > 0)
            if not new.any():
                break
            h[new] = tot[new] / cnt[new]
            known |= new
        left = todo & ~known
        if left.any():
            repairs.append(
                f"{int(left.sum())} boundary/non-manifold vertices with no interior vertex "
                "within reach set to 0"
            )

    # --- smoothing: area-weighted 1-ring averages of the signed field --------------------------
    if smoothing and len(eu):
        w = np.where(has_face, a_mix, 0.0)
        den = w + np.bincount(eu, w[ev], n) + np.bincount(ev, w[eu], n)
        inv = np.where(den > 0.0, 1.0 / np.where(den > 0.0, den, 1.0), 0.0)
        for _ in range(smoothing):
            wh = w * h
            h = np.where(has_face, (wh + np.bincount(eu, wh[ev], n) + np.bincount(ev, wh[eu], n)) * inv, h)

    # --- vertices without a usable face -----------------------------------------------------------
    n_nonfinite = int((~finite).sum())
    if n_nonfinite:
        repairs.append(f"{n_nonfinite} vertices with NaN/Inf coordinates set to 0")
    loose = finite & ~used_any
    if loose.any():
        repairs.append(f"{int(loose.sum())} loose vertices (in no face) set to 0")
    orphan = finite & used_any & ~has_face
    if remap is not None:
        merged = remap != np.arange(n)
        orphan &= ~merged
    if orphan.any():
        repairs.append(f"{int(orphan.sum())} vertices only in ignored faces set to 0")

    with np.errstate(over="ignore"):
        h = np.ldexp(h, -exponent)
    if remap is not None:
        h = h[remap]
    if not signed:
        h = np.abs(h)
    bad = ~np.isfinite(h)
    if bad.any():  # overflow at extreme scales or slivers: last resort, keep the promise of finiteness
        repairs.append(f"{int(bad.sum())} non-finite results (overflow) set to 0")
        h[bad] = 0.0
    out[:] = h
    if repairs:
        warnings.warn(
            CurvatureWarning("vertex_curvature repaired its input: " + "; ".join(repairs)), stacklevel=2
        )
    return out


def curvature_stats(values) -> dict:
    """Summary of a curvature field: ``min``, ``max``, ``p1``, ``p50``, ``p99`` (percentiles of the
    finite values), ``count`` (finite values) and ``nearly_constant``: (p99 - p1) <= 0.1 * max(|p50|,
    tiny), i.e. a constant curvature would do as well.  All zeros (and nearly constant) when there
    are no finite values."""
    a = np.asarray(values, dtype=np.float64).ravel()
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {
            "min": 0.0,
            "max": 0.0,
            "p1": 0.0,
            "p50": 0.0,
            "p99": 0.0,
            "count": 0,
            "nearly_constant": True,
        }
    p1, p50, p99 = (float(p) for p in np.percentile(a, [1.0, 50.0, 99.0]))
    tiny = np.finfo(np.float64).tiny
    return {
        "min": float(a.min()),
        "max": float(a.max()),
        "p1": p1,
        "p50": p50,
        "p99": p99,
        "count": len(a),
        "nearly_constant": bool((p99 - p1) <= 0.1 * max(abs(p50), tiny)),
    }


def bench(n_triangles: int = 1_000_000, smoothing: int = 0, radius: float = 1.0) -> dict:
    """Time :func:`vertex_curvature` on a UV sphere of about ``n_triangles`` triangles (segments =
    2 x rings): median of 3 runs.  Returns ``triangles``, ``vertices``, ``seconds`` and
    ``max_rel_error`` (against 1/radius, over all vertices)."""
    from . import meshgen

    rings = max(2, round(math.sqrt(n_triangles / 4.0)))
    v, f = meshgen.uv_sphere(radius, 2 * rings, rings)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        h = vertex_curvature(v, f, smoothing)
        times.append(time.perf_counter() - t)
    return {
        "triangles": len(f),
        "vertices": len(v),
        "seconds": float(sorted(times)[1]),
        "max_rel_error": float(np.abs(h * radius - 1.0).max()),
    }
