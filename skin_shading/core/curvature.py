"""Per-vertex curvature of a triangle mesh, for the curvature (1/r) axis of the pre-integrated LUT.

Pure numpy and the standard library (Blender's Python has numpy but no scipy); never imports bpy.

Public API: :func:`vertex_curvature` (the mean curvature, or with ``measure="max"`` the largest
principal curvature), :func:`principal_curvatures` (k1 >= k2 and the first principal direction),
both also in pieces for a responsive caller (:func:`vertex_curvature_steps`,
:func:`principal_curvatures_steps`: generators of (fraction, message)), the same heat-kernel smoothing
for any per-vertex field (:func:`smooth_field`, :func:`smooth_field_steps`), smoothing as a length in mm
on the surface (``smoothing_mm``, a heat kernel; ``HEAT_SOLVER`` picks its solver), the doubled-angle
direction encoding for a bake and a shader (:func:`encode_direction`, :func:`decode_direction`,
:func:`light_doubled_angle`, :func:`principal_from_encoded`), the LUT's rule for negative
(concave, saddle) directional curvature (:func:`lut_curvature`), :class:`CurvatureWarning` and
:func:`curvature_stats`.  Timing and accuracy on a UV sphere: ``evaluation.bench_core.bench_curvature``
(in the repository, not shipped).  What each measure is worth against the surface integral:
docs/curvature.md.

Units: curvatures in 1/(mesh unit) (1/mm for a mesh in mm); ``smoothing_mm`` in mm, with
``mm_per_unit`` saying how many mm a mesh unit is.

Principal curvatures
--------------------
The mean curvature H is the cotangent estimate below (its repairs and boundary filling included).
The anisotropy a = (k1 - k2) / 2 and the direction d1 come from Rusinkiewicz's per-face shape
operator ("Estimating curvatures and their derivatives on triangle meshes", 2004): per face, the
2x2 second fundamental form fitted by least squares to the vertex normals' differences along the
three edges; per vertex, the faces' forms rotated into its tangent plane (the smallest rotation of
the face normal onto the vertex normal, Max's (1999) weights) and averaged with the corners' mixed
areas.  Only the traceless part is kept, as the doubled-angle value z = a exp(2 i psi) in a
per-vertex tangent frame; k1 = H + |z|, k2 = H - |z|, d1 at angle arg(z) / 2.  Measured
(tests/test_curvature_measures.py): cylinders r = 3, 10 mm at 96 segments, k1 within 0.1 %, |k2|
< 0.1 % of k1, d1 within 0.1 degree of the circumference; icosphere k1 = k2 within 0.01 %;
ellipsoid 30/15/8 mm (relaxed icosphere, 0.65 mm edges) within 0.5 % at the z poles, 2 % at the
y poles and 5 % at the x tips (radius of curvature 2.1 mm, 3 edges), 95 % of vertices within 1 %
of the largest k1, d1 within 5 degrees for 90 % of the anisotropic vertices; saddle
z = (x^2 - y^2) / 2R, R = 10 mm at 0.25 mm: k1 = -k2 = 1/R within 1 % (d1 along y, the convex
way) and within 1 % of 1/R everywhere inside.  The error is largest at valence-5 vertices in
strongly stretched regions (a few per cent of k1 on the ellipsoid's equator).
At umbilics (k1 = k2) d1 is arbitrary and |z| = 0; smoothing or texture filtering drives |z| to 0
wherever directions disagree, which is right (the direction does not matter there).  At boundary
vertices the fit is one-sided (H is filled from the neighbours, as below).

Smoothing
---------
``smoothing_mm`` is the standard deviation, in mm on the surface, of a heat kernel:
``HEAT_STEPS`` implicit steps of (M + tau L) u' = M u with t = sigma^2 / 2 (a point spreads into a
Gaussian of variance sigma^2 per axis), M the mixed vertex areas, L the cotangent Laplacian
(cotangents capped at 10, weights clamped >= 0: an M-matrix, no overshoot).  It follows the surface
(a lip does not leak into the other lip across the mouth) and does not depend on the mesh's
resolution: the same surface after Catmull-Clark subdivision gives the same smoothed curvature
(within 0.3 % on a bumpy sphere; on the scanned head, which subdivision itself rounds, see
docs/curvature.md).  H is smoothed as the integrated curvature K.n / 4 over the mixed area (the
quantity whose area integral is the total mean curvature); the doubled-angle field with a
connection Laplacian (each edge carries the value between the two vertices' tangent frames), so a
direction field that turns with the surface, around a cylinder, is not shrunk.  ``smoothing`` (an
iteration count of 1-ring averages) is kept for old callers; its reach shrinks by two with every
subdivision level.

The linear systems (``HEAT_SOLVER``).  ``"multigrid"`` (the default): flexible conjugate gradients
preconditioned by an aggregation multigrid built from the operator itself (:class:`_Multigrid`:
pairwise aggregation along strong couplings, Galerkin coarse operators, Jacobi smoothing, K-cycles
at every second level, a dense inverse at a few hundred unknowns; the doubled-angle field's levels
from the same aggregates, each member carrying its aggregate's frame; the cycle in single precision,
the conjugate gradients in double: same iterations, results within 3e-10 of the double-precision
cycle's; its matrices in a hybrid column layout, :meth:`_Level.single`: the 1.7M-triangle head's
curvature 13.6 s against 16.4-20.0 s with reduceat over CSR rows).  It converges to the same solution as an exact solve, to its
tolerance: each solve stops at |b - A u| <= 1e-4 |M u|
(``_MG_RTOL``), the anisotropy's at 1e-4 of the smoothed H's scale (it is solved to the
curvature's accuracy, not its own: on a sphere it is rounding noise and takes no iteration), and
the area integral is kept exactly (a constant correction per step).  Its iterations do not grow
with sigma / h (5 to 10 per step from sigma / h = 1.6 to 8), so its cost grows with the mesh's size
only.  ``"jacobi"``: the Jacobi-preconditioned conjugate gradients it replaced, to a relative
residual of 1e-5 per solve (``_CG_RTOL``), kept as the reference: its iterations grow as sigma / h,
its cost as (sigma / h) times the vertex count.

Fast against exact (Jacobi at 1e-10; tests/test_curvature_fast.py asserts 2e-3), the largest
difference of k1, k2 and the mean relative to the largest |k| (the LUT's axis runs from 0 to it):
cylinder r = 3 mm at 5 mm 5e-6; bumpy sphere 4.8e-4; noisy torus 7e-5; noisy icosphere 2.3e-4
(3.2e-3 of its small range of smoothed values); a sphere with a sliver in every face 7e-5; the
scanned head once and twice subdivided 7.2e-4 and 1.6e-4 (3.7e-4 and 8.5e-5 of its range); d1
within 0.1 degree where the anisotropy exceeds 5 % of the largest |k|.  The bake's settings (largest principal curvature, 2.5 mm) on 2 busy
cores: a UV sphere of radius 100 mm at 100k / 400k / 1M / 1.7M triangles in 0.11 / 0.60 / 1.1 / 2.4 s
(before: 2.4 / 14 / 48 / 86 s), 0.31 / 0.46 GB above the input at 1M / 1.7M (before 0.91 / 1.44);
the scanned head subdivided three times (849k vertices, 1.7M triangles) in 16 s, 0.73 GB (the two
fields' 54 iterations take two thirds of it).  Its peak, measured alone in a process on 2026-12-25: 952 MiB above
the input, 1231 MiB before the coarse levels dropped the entries only the building needs.  :func:`principal_curvatures_steps` and
:func:`vertex_curvature_steps` give the same results in pieces (the longest 1.6 s there) for a
caller that must stay responsive.  Failure modes: where the aggregation finds no strong couplings
(sigma far below the edges) the hierarchy is shallow and the solver converges like Jacobi's, cheaply
there; a solve still far from its tolerance after 300 iterations stops and is reported in the
:class:`CurvatureWarning`, as the Jacobi path's after 2000; per connected component the area
integral is kept only to the tolerance (one constant corrects them all).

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
  adds errors of order e / h^2; and on irregular meshes (Catmull-Clark quads split into
  triangles, scans) the cotangent H is noisy vertex by vertex even without jitter (the formula
  converges only on average: 10-90 % range 0.8-1.25 / r on a subdivided icosphere).
  ``smoothing_mm`` (or the deprecated ``smoothing`` iterations) removes both; the mean over the
  surface is kept.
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
import warnings

import numpy as np

from .steps import run as _run

__all__ = [
    "MEASURES", "SADDLE_RULES", "SHARED_RATIO", "CurvatureWarning", "PrincipalCurvatures", "curvature_stats",
    "decode_direction", "encode_direction", "light_doubled_angle", "lut_curvature", "principal_curvatures",
    "principal_curvatures_steps", "principal_from_encoded", "smooth_field", "smooth_field_steps", "vertex_curvature",
    "vertex_curvature_steps",
]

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


def _edges(f: np.ndarray, n: int, p: "_Prepared | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique undirected edge keys (min * n + max) of the faces, and how many faces use each;
    with ``p``, sets ``p.half_edge``: the edge of each face's side k (from corner k to k + 1, faces
    row by row)."""
    b = np.empty_like(f)
    b[:, :-1] = f[:, 1:]
    b[:, -1] = f[:, 0]
    keys = np.minimum(f, b)
    keys *= n
    keys += np.maximum(f, b)
    keys = keys.ravel()
    del b
    if len(keys) == 0:
        if p is not None:
            p.half_edge = np.zeros(0, dtype=np.int64)
        return keys, np.zeros(0, dtype=np.int64)
    if p is None:
        keys = np.sort(keys)
        start = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
        counts = np.diff(np.append(start, len(keys)))
        return keys[start], counts
    uniq, p.half_edge = _unique_inverse(keys, max(2 * int(n - 1).bit_length(), 1))
    return uniq, np.bincount(p.half_edge, minlength=len(uniq))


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


class _Prepared:
    """What every estimator needs from one pass over the input (normalised coordinates)."""

    __slots__ = ("n", "x", "exponent", "finite", "used_any", "f", "e0", "e1", "e2", "l0", "l1", "l2", "cr",
                 "dbl", "c0", "c1", "c2", "mixed", "a_mix", "has_face", "eu", "ev", "h", "good", "remap",
                 "repairs", "density", "half_edge")


def _prepare(vertices, faces) -> _Prepared:
    """Validate, normalise and repair the input, and compute the cotangent mean curvature ``h``
    (normalised units, boundary/non-manifold vertices filled from their neighbours)."""
    return _run(_prepare_steps(*_validate(vertices, faces)))


def _prepare_steps(v: np.ndarray, f: np.ndarray, curvature: bool = True):
    """:func:`_prepare` of validated input as a generator: yields its progress (0-1) between the
    passes over the faces (none much over a second at 1.7 million triangles), returns the
    :class:`_Prepared`.  ``curvature=False``: only what the smoothing needs (the faces, areas and
    cotangents; no mean curvature, ``p.h`` and ``p.density`` None)."""
    p = _Prepared()
    p.n = len(v)
    p.repairs = []
    p.finite = np.isfinite(v).all(axis=1)
    p.x, p.exponent = _normalise(v, p.finite)  # (clears vertices that overflow from p.finite)
    f = _split_quads(p.x, f)
    p.used_any = np.zeros(p.n, dtype=bool)
    p.used_any[f.ravel()] = True
    # faces and topology: p.f with its edges, lengths and cross products; p.remap
    _keep_usable_faces(p, f)
    yield 0.3
    keys, counts = _weld_seams(p)
    keys, counts = _drop_duplicate_faces(p, keys, counts)
    unreliable = _unreliable_vertices(p, keys, counts) if curvature else None
    p.eu, p.ev = keys // p.n, keys % p.n  # unique undirected edges of the kept faces
    del keys, counts
    yield 0.5
    # the cotangent estimate, then the vertices it does not reach
    p.c0, p.c1, p.c2 = _cotangents(p)
    a_use = _vertex_areas(p)
    yield 0.7
    if not curvature:
        p.h = p.good = p.density = None
        return p
    h, good, zero_normal = _mean_curvature(p, a_use, unreliable)
    p.e1 = None  # (what follows needs e0, e2, cr and the lengths)
    yield 0.9
    _fill_from_neighbours(p, h, good)
    p.h, p.good = h, good & ~zero_normal
    p.density = _curvature_density(p, h, good, a_use)
    return p


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of component-major (3, m) arrays (in the order x, y, z, as sum(1) of rows)."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of component-major (3, m) arrays (np.cross's formulas)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _face_geometry(x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per face: the edges e0, e1, e2 (e_k opposite corner k), their squared lengths l0, l1, l2,
    the cross product cr (twice the area, along the face normal) and its length dbl.  Vectors are
    component-major (3, m): numpy's row reductions and cross products of (m, 3) arrays are several
    times slower than arithmetic on whole component rows."""
    xt = np.ascontiguousarray(x.T)
    p0, p1, p2 = (xt[:, f[:, k]] for k in range(3))
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0  # e_k is the edge opposite corner k
    del p0, p1, p2
    l0, l1, l2 = _dot3(e0, e0), _dot3(e1, e1), _dot3(e2, e2)
    cr = _cross3(e1, e2)  # = (p1 - p0) x (p2 - p0): twice the area, along the face normal
    dbl = np.sqrt(_dot3(cr, cr))
    return e0, e1, e2, l0, l1, l2, cr, dbl


def _drop_face_geometry(p: _Prepared) -> None:
    """Free the per-face arrays (a third of a gigabyte at 1.7 million triangles) once the estimates
    that need them are done: the smoothing needs only the vertices' and edges'."""
    p.e0 = p.e1 = p.e2 = p.cr = p.l0 = p.l1 = p.l2 = p.dbl = p.c0 = p.c1 = p.c2 = p.mixed = None
    p.half_edge = p.f = None


def _keep_faces(p: _Prepared, keep: np.ndarray) -> None:
    """Keep the faces ``keep`` selects (a mask) in ``p.f`` and in the per-face geometry."""
    p.f = p.f[keep]
    p.e0, p.e1, p.e2, p.cr = (a[:, keep] for a in (p.e0, p.e1, p.e2, p.cr))
    p.l0, p.l1, p.l2, p.dbl = (a[keep] for a in (p.l0, p.l1, p.l2, p.dbl))


def _keep_usable_faces(p: _Prepared, f: np.ndarray) -> None:
    """Set ``p.f`` and its geometry (:func:`_face_geometry`) to the faces that can carry a cotangent
    estimate: not touching a NaN/Inf vertex, without a repeated index, not of zero area (each
    count reported, in that order)."""
    finite, repairs = p.finite, p.repairs
    keep = np.ones(len(f), dtype=bool)
    n_nonfinite_faces = 0
    if not finite.all():
        bad = ~finite[f].all(axis=1)
        n_nonfinite_faces = int(bad.sum())
        keep &= ~bad
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    n_repeated = int((repeated & keep).sum())
    keep &= ~repeated
    p.f = f
    p.e0, p.e1, p.e2, p.l0, p.l1, p.l2, p.cr, p.dbl = _face_geometry(p.x, f)
    l0, l1, l2 = p.l0, p.l1, p.l2
    lmax = np.maximum(np.maximum(l0, l1), l2)
    zero_area = keep & ~(p.dbl > _ZERO_AREA * lmax)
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
        _keep_faces(p, keep)


def _weld_seams(p: _Prepared) -> tuple[np.ndarray, np.ndarray]:
    """Merge boundary vertices at the same position (:func:`_weld_boundary`): sets ``p.remap``
    (None when nothing merged) and renumbers ``p.f``; returns :func:`_edges` of the faces."""
    n = p.n
    p.remap = None
    keys, counts = _edges(p.f, n, p)
    if (counts == 1).any():
        bk = keys[counts == 1]
        p.remap = _weld_boundary(p.x, p.f, np.unique(np.concatenate([bk // n, bk % n])))
        if p.remap is not None:
            n_merged = int((p.remap != np.arange(n)).sum())
            p.repairs.append(f"{n_merged} boundary vertices at the same position as another merged")
            p.f = p.remap[p.f]
            keys, counts = _edges(p.f, n, p)
    return keys, counts


def _drop_duplicate_faces(p: _Prepared, keys: np.ndarray, counts: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Where there are non-manifold edges (3+ faces), keep faces with the same three vertices once;
    returns the faces' :func:`_edges` (``keys, counts`` as given when nothing changed)."""
    if not (counts >= 3).any():
        return keys, counts
    s = np.sort(p.f, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]
    dup = np.zeros(len(p.f), dtype=bool)
    dup[order[1:]] = (ss[1:] == ss[:-1]).all(axis=1)
    if dup.any():
        p.repairs.append(f"{int(dup.sum())} duplicate faces (same three vertices) ignored")
        _keep_faces(p, ~dup)
        keys, counts = _edges(p.f, p.n, p)
    return keys, counts


def _unreliable_vertices(p: _Prepared, keys: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Vertices on boundary edges (1 face) or non-manifold edges (3+ faces, reported): the
    cotangent formula does not hold there."""
    n = p.n
    unreliable = np.zeros(n, dtype=bool)
    bk = keys[counts == 1]
    unreliable[bk // n] = True
    unreliable[bk % n] = True
    nm = keys[counts >= 3]
    if len(nm):
        nmv = np.unique(np.concatenate([nm // n, nm % n]))
        p.repairs.append(
            f"{len(nm)} non-manifold edges (3+ faces): their {len(nmv)} vertices take their neighbours' mean"
        )
        unreliable[nmv] = True
    return unreliable


def _cotangents(p: _Prepared) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cotangent at each face's corners 0, 1, 2: (dot of the two edges leaving it) / |cross|."""
    e0, e1, e2, dbl = p.e0, p.e1, p.e2, p.dbl
    c0 = -_dot3(e2, e1) / dbl
    c1 = -_dot3(e0, e2) / dbl
    c2 = -_dot3(e1, e0) / dbl
    return c0, c1, c2


def _vertex_areas(p: _Prepared) -> np.ndarray:
    """Sets ``p.mixed`` (Meyer's mixed area per corner, corner 0 of every face, then 1, then 2),
    ``p.a_mix`` (its sum per vertex) and ``p.has_face`` (a_mix > 0); returns the area the estimate
    divides by: the Voronoi area where it is within a factor 2 of the mixed area, else the mixed."""
    c0, c1, c2, l0, l1, l2, n = p.c0, p.c1, p.c2, p.l0, p.l1, p.l2, p.n
    idx = p.f.T.ravel()
    vor = np.concatenate([(c1 * l1 + c2 * l2), (c2 * l2 + c0 * l0), (c0 * l0 + c1 * l1)]) * 0.125
    area = 0.5 * p.dbl
    obtuse = np.stack([c0 < 0, c1 < 0, c2 < 0])  # cot < 0 <=> angle > 90 degrees
    p.mixed = np.where(
        obtuse.any(axis=0), np.where(obtuse, 0.5 * area, 0.25 * area), vor.reshape(3, -1)
    ).ravel()
    a_vor = np.bincount(idx, vor, n)
    a_mix = p.a_mix = np.bincount(idx, p.mixed, n)
    p.has_face = a_mix > 0.0
    return np.where((a_vor >= 0.5 * a_mix) & (a_vor <= 2.0 * a_mix), a_vor, a_mix)


def _mean_curvature(p: _Prepared, a_use: np.ndarray, unreliable: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cotangent mean curvature H = K.n / (4 A) per vertex, 0 where it is not ``good`` (no face,
    ``unreliable``, a zero normal, not finite); returns (h, good, zero_normal).  Vertices whose
    faces' normals cancel are reported and added to ``unreliable``."""
    e0, e1, e2, c0, c1, c2, cr, n = p.e0, p.e1, p.e2, p.c0, p.c1, p.c2, p.cr, p.n
    idx = p.f.T.ravel()  # corner 0 of every face, then corner 1, then corner 2
    # K contributions per corner: c_opposite * (x_i - x_j) for its two edges.
    # (p0 - p1 = -e2, p0 - p2 = e1, p1 - p2 = -e0)
    K = np.stack([np.bincount(idx, np.concatenate([c1 * e1[c] - c2 * e2[c], c2 * e2[c] - c0 * e0[c],
                                                   c0 * e0[c] - c1 * e1[c]]), n) for c in range(3)])
    N = np.stack([np.bincount(idx, np.tile(cr[c], 3), n) for c in range(3)])
    n_len = np.sqrt(_dot3(N, N))
    zero_normal = p.has_face & ~(n_len > 1e-9 * p.a_mix)
    if zero_normal.any():
        p.repairs.append(
            f"{int(zero_normal.sum())} vertices whose faces' normals cancel take their neighbours' mean"
        )
        unreliable |= zero_normal
    with np.errstate(divide="ignore", invalid="ignore"):
        h = _dot3(K, N) / (n_len * 4.0 * a_use)
    good = p.has_face & ~unreliable & np.isfinite(h)
    h = np.where(good, h, 0.0)
    return h, good, zero_normal


def _fill_from_neighbours(p: _Prepared, h: np.ndarray, good: np.ndarray) -> None:
    """Give the vertices with a face that are not ``good`` (boundary, non-manifold) the mean of their
    known neighbours' ``h``, in place, inwards-out for up to ``_FILL_PASSES`` passes; those left
    (still 0) are reported."""
    n, eu, ev = p.n, p.eu, p.ev
    todo = p.has_face & ~good
    if not todo.any():
        return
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
        p.repairs.append(
            f"{int(left.sum())} boundary/non-manifold vertices with no interior vertex "
            "within reach set to 0"
        )


def _curvature_density(p: _Prepared, h: np.ndarray, good: np.ndarray, a_use: np.ndarray) -> np.ndarray:
    """What the smoothing averages: the integrated curvature K.n / 4 spread over the mixed area (the
    smoothing's mass), so that the area-weighted mean it preserves is the total mean curvature.

    h itself divides by the Voronoi area where that is sane (exact at vertices on a sphere); where
    the two areas differ systematically by vertex type (Catmull-Clark meshes: 4.7 % on a
    once-subdivided icosphere) averaging h would carry that bias into the smoothed field."""
    has_face, a_mix = p.has_face, p.a_mix
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(good & has_face, a_use / np.where(has_face, a_mix, 1.0), 1.0)
    return h * np.where(np.isfinite(ratio), ratio, 1.0)


def _finish_repairs(p: _Prepared) -> None:
    """The repairs of vertices without a usable face (reported after the estimate's own)."""
    finite, used_any, has_face = p.finite, p.used_any, p.has_face
    n_nonfinite = int((~finite).sum())
    if n_nonfinite:
        p.repairs.append(f"{n_nonfinite} vertices with NaN/Inf coordinates set to 0")
    loose = finite & ~used_any
    if loose.any():
        p.repairs.append(f"{int(loose.sum())} loose vertices (in no face) set to 0")
    orphan = finite & used_any & ~has_face
    if p.remap is not None:
        orphan &= ~(p.remap != np.arange(p.n))
    if orphan.any():
        p.repairs.append(f"{int(orphan.sum())} vertices only in ignored faces set to 0")


def _warn(p: _Prepared, name: str, stacklevel: int = 3) -> None:
    if p.repairs:
        warnings.warn(CurvatureWarning(f"{name} repaired its input: " + "; ".join(p.repairs)),
                      stacklevel=stacklevel)


def _check_smoothing_mm(smoothing_mm, mm_per_unit) -> tuple[float, float]:
    try:
        s = 0.0 if smoothing_mm is None else float(smoothing_mm)
        m = float(mm_per_unit)
    except (TypeError, ValueError):
        raise ValueError(f"smoothing_mm and mm_per_unit must be numbers, got {smoothing_mm!r}, "
                         f"{mm_per_unit!r}") from None
    if not (math.isfinite(s) and s >= 0.0):
        raise ValueError(f"smoothing_mm must be a finite length >= 0 (mm), got {smoothing_mm!r}")
    if not (math.isfinite(m) and m > 0.0):
        raise ValueError(f"mm_per_unit must be a finite number > 0, got {mm_per_unit!r}")
    return s, m


# ---------------------------------------------------------------------------------------------
# smoothing as a length on the surface: the heat kernel
# ---------------------------------------------------------------------------------------------

#: Implicit heat steps per smoothing: the kernel is (1 + t |xi|^2 / m)^-m in frequency, a Gaussian
#: in the limit; m = 3 is within a few per cent of it and has no singularity at the centre (m = 1
#: would be the logarithmically peaked screened-Poisson kernel, which depends on the resolution).
HEAT_STEPS = 3
#: How the heat steps' linear systems are solved (module docstring, "The linear systems"):
#: ``"multigrid"`` (the default: multigrid-preconditioned conjugate gradients, whose iterations do not
#: grow with sigma / h) or ``"jacobi"`` (the Jacobi-preconditioned conjugate gradients it replaced, to
#: ``_CG_RTOL`` per solve: the reference the tests compare with; 33 s at a million triangles for the
#: bake's 2.5 mm, against 1 s).  Both converge to the same solution.
HEAT_SOLVER = "multigrid"
#: The range of (sigma / the system's sigma)^2 over which a real field is smoothed with another field's
#: heat system (``also_smooth`` of :func:`principal_curvatures_steps`): sigma within a factor 2.
SHARED_RATIO = (0.25, 4.0)
#: Jacobi path: relative residual at which each conjugate-gradient solve stops.
_CG_RTOL = 1e-5
#: Cotangents are capped at this (angles below about 5.7 degrees) in the smoothing operator: a sliver's
#: cotangent can reach 1e8, which leaves the linear systems too stiff for conjugate gradients to
#: converge; capping only weakens the coupling across slivers.
_COT_CAP = 10.0
_CG_MAXITER = 2000
#: Multigrid path: each solve stops where |b - A u| <= _MG_RTOL max(|M u|, floor) (2-norms, u the
#: current iterate: relative to the solution, as smoothing shrinks a rough right-hand side), the floor
#: being for the anisotropy the smoothed H's |M h| (it is solved to the curvature's accuracy, not to its
#: own: on a sphere it is rounding noise, solved in 0 iterations).  Measured difference from the Jacobi
#: path at 1e-10 (tests/test_curvature_fast.py): below 1e-3 of the largest |k|.
_MG_RTOL = 1e-4
_MG_MAXITER = 300


def _smoothing_weights(p: _Prepared):
    """Unique edges (i, j) and their cotangent weights (cot a + cot b) / 2, each cotangent capped at
    ``_COT_CAP`` and the sum clamped at >= 0.

    Clamping (obtuse, non-Delaunay pairs get 0 instead of a negative weight) makes the operator
    an M-matrix: the smoothing obeys a maximum principle (no overshoot, never a sign flip that
    was not in the data) and the linear systems stay positive definite."""
    f, n = p.f, p.n
    if len(f) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, np.zeros(0)
    if getattr(p, "half_edge", None) is not None and len(p.half_edge) == 3 * len(f):
        # side k of a face (corner k to k + 1) is opposite corner k + 2
        w = np.stack([p.c2, p.c0, p.c1], axis=1).ravel()
        np.minimum(w, _COT_CAP, out=w)
        w *= 0.5
        return p.eu, p.ev, np.maximum(np.bincount(p.half_edge, w, len(p.eu)), 0.0)
    a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    w = 0.5 * np.minimum(np.concatenate([p.c0, p.c1, p.c2]), _COT_CAP)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    del a, b
    uniq, inv = _unique_inverse(key, max(2 * int(n - 1).bit_length(), 1))
    weight = np.maximum(np.bincount(inv, w, len(uniq)), 0.0)
    return uniq // n, uniq % n, weight


def _sort_with_index(keys: np.ndarray, key_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """(sorted non-negative int64 ``keys`` of at most ``key_bits`` bits, the permutation that sorts them,
    stable).  Each key is packed with its index into one int64 and sorted by value: numpy's sort of
    int64 values is several times faster than its argsort (SIMD); argsort where they do not fit."""
    m = len(keys)
    ib = max(int(m - 1).bit_length(), 1)
    if key_bits + ib <= 63:
        packed = np.left_shift(keys, ib, dtype=np.int64)
        packed |= np.arange(m, dtype=np.int64)
        packed.sort()
        order = packed & ((1 << ib) - 1)
        packed >>= ib
        return packed, order
    order = np.argsort(keys, kind="stable")
    return keys[order], order


def _unique_inverse(keys: np.ndarray, key_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(keys, return_inverse=True) through :func:`_sort_with_index`."""
    if len(keys) == 0:
        return keys[:0].astype(np.int64), np.zeros(0, dtype=np.int64)
    s, order = _sort_with_index(keys, key_bits)
    first = np.empty(len(s), dtype=bool)
    first[0] = True
    np.not_equal(s[1:], s[:-1], out=first[1:])
    group = np.cumsum(first) - 1
    inv = np.empty(len(s), dtype=np.int64)
    inv[order] = group
    return s[first], inv


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Re <a, b> (a conjugated), summed without BLAS: its threaded dot products stall for milliseconds on
    a busy machine (a 2-core laptop running Blender), 20x the arithmetic."""
    if a.dtype.kind == "c":
        if not (a.flags.c_contiguous and b.flags.c_contiguous and b.dtype.kind == "c"):
            return float(np.vdot(a, b).real)
        return float(np.einsum("i,i->", a.view(a.real.dtype), b.view(b.real.dtype)))
    return float(np.einsum("i,i->", a, b))


def _norm(a: np.ndarray) -> float:
    return math.sqrt(_dot(a, a))


#: Relative residuals of the solves that stopped far from converged (read and cleared by the callers).
_UNCONVERGED: list = []


def _pcg(apply, b, diag, x0, rtol=None, maxiter=_CG_MAXITER):
    """Jacobi-preconditioned conjugate gradients for a Hermitian positive definite operator;
    real or complex vectors; stops at |r| <= rtol |b| (``_CG_RTOL`` by default)."""
    rtol = _CG_RTOL if rtol is None else rtol
    x = x0.copy()
    r = b - apply(x)
    bnorm = _norm(b)
    if bnorm == 0.0:
        return np.zeros_like(b)
    inv = 1.0 / diag
    z = inv * r
    d = z.copy()
    rz = _dot(r, z)
    for _ in range(maxiter):
        if _norm(r) <= rtol * bnorm:
            return x
        ad = apply(d)
        den = _dot(d, ad)
        if not den > 0.0:
            break
        alpha = rz / den
        x += alpha * d
        r -= alpha * ad
        z = inv * r
        rz_new = _dot(r, z)
        d = z + (rz_new / rz) * d
        rz = rz_new
    if _norm(r) > 1e3 * rtol * bnorm:
        _UNCONVERGED.append(_norm(r) / bnorm)
    return x


def _note_unconverged(p: _Prepared) -> None:
    if _UNCONVERGED:
        p.repairs.append(f"smoothing stopped short of convergence at a relative residual of "
                         f"{max(_UNCONVERGED):.1e} (a very irregular mesh): the result is smoothed less evenly")
        del _UNCONVERGED[:]


# --- the multigrid preconditioner -------------------------------------------------------------------

#: Strength of connection: i and j may share an aggregate when |A_ij| >= theta sqrt(A_ii A_jj).  Vertices
#: with no strong neighbour (where tau / h^2 is small the mass dominates: Jacobi alone solves there) stay
#: on the fine level only.
_MG_THETA = 0.1
#: Damping of the Jacobi smoother (the spectrum of D^-1 A lies in (0, 2) for these diagonally dominant
#: matrices, coarse ones included: 2/3 damps its upper half by 3 or more).
_MG_OMEGA = 2.0 / 3.0
#: Coarsening stops at this many unknowns (solved there by a dense inverse).
_MG_COARSEST = 300
#: Entries per block of a level's matrix-vector product (:meth:`_Level.apply`).
_APPLY_BLOCK = 1 << 17
#: Matching rounds of the pairwise aggregation.
_MG_ROUNDS = 3
#: The cycle visits every _MG_STRIDE-th level; K-cycles at every _MG_KMOD-th visited one.
_MG_STRIDE = 1
_MG_KMOD = 2


class _Level:
    """A Hermitian positive definite matrix of a multigrid hierarchy: its upper off-diagonal entries
    ``off`` at the edges (``eu`` < ``ev``), its diagonal, and the same in CSR form (``cols``, ``coef``
    sorted by row, each row holding its diagonal, summed with reduceat); ``perm`` gives the CSR
    position of each entry of [off, conj(off), diag].  ``like``: a level of the same graph (the real
    operator's, for the complex one) whose CSR structure is shared."""

    __slots__ = ("n", "eu", "ev", "off", "diag", "cols", "starts", "coef", "perm", "smooth", "dense", "blocks",
                 "pcoef", "psmooth", "ell")

    def __init__(self, n, eu, ev, off, diag, like: "_Level | None" = None):
        self.n, self.eu, self.ev, self.off, self.diag = n, eu, ev, off, diag
        if like is None:
            ar = np.arange(n, dtype=np.int64)
            rows = np.concatenate([eu, ev, ar])
            srows, order = _sort_with_index(rows, max(int(n - 1).bit_length(), 1))
            counts = np.bincount(srows, minlength=n)
            del rows, srows
            # (int32 where it fits: it is kept for the complex field's level, and only scattered with)
            self.perm = np.empty(len(order), dtype=np.int32 if len(order) < 2**31 else np.int64)
            self.perm[order] = np.arange(len(order), dtype=self.perm.dtype)
            del order
            self.starts = np.zeros(n, dtype=np.int64)
            np.cumsum(counts[:-1], out=self.starts[1:])
            self.cols = self._scatter(ev, eu, ar)
            self.blocks = None
            if len(self.cols) > _APPLY_BLOCK:  # (first row, first entry) of each block, and (n, nnz)
                rows = np.unique(np.searchsorted(self.starts, np.arange(0, len(self.cols), _APPLY_BLOCK)))
                self.blocks = [(int(r), int(self.starts[r])) for r in rows] + [(n, len(self.cols))]
        else:
            self.perm, self.starts, self.cols, self.blocks = like.perm, like.starts, like.cols, like.blocks
        self.coef = self._scatter(off, None, diag)
        self.smooth = _MG_OMEGA / diag
        self.dense = None
        self.pcoef = self.psmooth = self.ell = None

    def single(self) -> None:
        """Single-precision copies of the matrix and the smoother for the cycle (``papply``): the
        preconditioner needs no more than float32's 1e-7 for solves to ``_MG_RTOL``, and its products,
        which are most of a solve's time, move a third less memory.  The matrix is kept in a hybrid
        layout: each row's first ``w`` entries (``w`` the median row length: 7 on a triangle mesh, the
        vertex and its six neighbours) as ``w`` full-length columns, padded with zeros, the rest of the
        longer rows in CSR.  A product is then ``w`` gathers and multiply-adds over whole arrays and a small
        reduceat, 2-2.5x faster than reduceat over all of the entries (the 1.7M-triangle head's levels)."""
        self.pcoef = self.coef.astype(np.complex64 if self.coef.dtype.kind == "c" else np.float32)
        self.psmooth = self.smooth.astype(np.float32)
        nnz = len(self.cols)
        if self.n == 0 or nnz == 0:
            return
        counts = np.diff(np.append(self.starts, nnz))
        width = int(np.median(counts))
        # Row j of the layout holds every row's (j+1)-th CSR entry, gathered (a row's entries are contiguous
        # in CSR): 0.06 s at 852k unknowns against 0.16-0.77 s for scattering them by (position, row).  The
        # padding of a shorter row is its own x, times 0.
        entry = self.starts[None, :] + np.arange(width, dtype=np.int64)[:, None]
        short = entry >= (self.starts + counts)[None, :]
        np.minimum(entry, nnz - 1, out=entry)
        cols = self.cols[entry]
        coef = self.pcoef[entry]
        del entry
        np.copyto(cols, np.arange(self.n, dtype=np.int64)[None, :], where=short)
        coef[short] = 0
        del short
        tail_rows = np.nonzero(counts > width)[0]
        lengths = counts[tail_rows] - width
        first = np.zeros(len(tail_rows), dtype=np.int64)  # where each tail row starts in the tail arrays
        np.cumsum(lengths[:-1], out=first[1:])
        tail = np.repeat(self.starts[tail_rows] + width - first, lengths) + np.arange(int(lengths.sum()))
        self.ell = (cols, coef, tail_rows, first, self.cols[tail], self.pcoef[tail])

    def _scatter(self, upper, lower, diag) -> np.ndarray:
        """[upper, lower, diag] put in CSR order (by ``perm``, without concatenating them); ``lower``
        None: the conjugate of ``upper``."""
        m = len(upper)
        out = np.empty(len(self.perm), dtype=np.result_type(upper, diag))
        out[self.perm[:m]] = upper
        if lower is not None:
            out[self.perm[m:2 * m]] = lower
        else:
            for lo in range(0, m, 4 * _APPLY_BLOCK):
                hi = min(lo + 4 * _APPLY_BLOCK, m)
                out[self.perm[m + lo:m + hi]] = np.conj(upper[lo:hi])
        out[self.perm[2 * m:]] = diag
        return out

    def apply(self, x: np.ndarray, coef=None) -> np.ndarray:
        """A x, by blocks of rows of about ``_APPLY_BLOCK`` entries: the products' temporary stays in
        the cache (twice as fast for a complex field at 1.7 million triangles as one pass, and 2 MB
        instead of 100 MB).  ``coef``: other coefficients of the same structure (:meth:`papply`)."""
        coef = self.coef if coef is None else coef
        if self.blocks is None:
            y = x[self.cols]
            y *= coef
            return np.add.reduceat(y, self.starts)
        out = np.empty(self.n, dtype=np.result_type(x, coef))
        for (r0, e0), (r1, e1) in zip(self.blocks[:-1], self.blocks[1:]):
            y = x[self.cols[e0:e1]]
            y *= coef[e0:e1]
            out[r0:r1] = np.add.reduceat(y, self.starts[r0:r1] - e0)
        return out

    def papply(self, x: np.ndarray) -> np.ndarray:
        """A x in single precision (``x`` float32 or complex64), for the cycle (the layout of :meth:`single`)."""
        if self.ell is None:
            return self.apply(x, self.pcoef)
        cols, coef, tail_rows, first, tail_cols, tail_coef = self.ell
        out = coef[0] * x[cols[0]]
        for j in range(1, len(cols)):
            out += coef[j] * x[cols[j]]
        if len(tail_rows):
            out[tail_rows] += np.add.reduceat(x[tail_cols] * tail_coef, first)
        return out

    def rows(self) -> np.ndarray:
        return np.repeat(np.arange(self.n, dtype=np.int64), np.diff(np.append(self.starts, len(self.cols))))


class _Coarsening:
    """How a level maps onto the next: ``agg`` (the aggregate of each unknown, -1 for those left out),
    ``via`` (the CSR entry through which an unknown joined its aggregate, -1 for the representatives),
    ``nc`` aggregates; per edge of the level, ``same`` (both ends in one aggregate), ``cross`` (in two),
    and for those ``flip`` (the aggregates in decreasing order) and ``group`` (the coarse edge)."""

    __slots__ = ("agg", "via", "nc", "same", "cross", "flip", "group", "ceu", "cev")


def _aggregate(L: _Level) -> _Coarsening | None:
    """Pairwise aggregation along the strongest connections (a matching in ``_MG_ROUNDS`` rounds: each
    free unknown picks its strongest free neighbour, mutual picks pair up), the unmatched joining
    their strongest aggregated neighbour; numbered by their smallest member (the fine level's
    locality carries over).  None when it would not reduce the level by a fifth."""
    n, cols = L.n, L.cols
    rows = L.rows()
    s = np.abs(L.coef)
    s /= np.sqrt(L.diag[rows] * L.diag[cols])
    e = np.flatnonzero((s >= _MG_THETA) & (rows != cols))  # the strong entries (CSR order: by row)
    r, c, w = rows[e], cols[e], s[e]
    del rows, s
    has_strong = np.zeros(n, dtype=bool)
    has_strong[r] = True
    rep = np.full(n, -1, dtype=np.int64)
    via = np.full(n, -1, dtype=np.int64)

    def strongest(r, w):
        """Which entries of row-sorted (r, w) hold their row's largest w."""
        heads = np.flatnonzero(np.concatenate([[True], r[1:] != r[:-1]]))
        best = np.maximum.reduceat(w, heads)
        return w >= np.repeat(best, np.diff(np.append(heads, len(r))))

    er, rr, cr, wr = e, r, c, w
    for _ in range(_MG_ROUNDS):
        free = rep < 0
        keep = free[rr] & free[cr]  # the entries between free unknowns, fewer every round
        er, rr, cr, wr = er[keep], rr[keep], cr[keep], wr[keep]
        if len(rr) == 0:
            break
        pick = strongest(rr, wr)
        chosen = np.full(n, -1, dtype=np.int64)
        chosen[rr[pick]] = er[pick]
        i = np.flatnonzero(chosen >= 0)
        j = cols[chosen[i]]
        back = chosen[j]
        mutual = (back >= 0) & (i < j)
        mutual[mutual] = cols[back[mutual]] == i[mutual]
        a, b = i[mutual], j[mutual]
        rep[a] = a
        rep[b] = a
        via[b] = chosen[b]
    del er, rr, cr, wr
    free = rep < 0
    keep = free[r] & ~free[c]
    e, r, c, w = e[keep], r[keep], c[keep], w[keep]
    if len(r):
        pick = strongest(r, w)
        chosen = np.full(n, -1, dtype=np.int64)
        chosen[r[pick]] = e[pick]
        k = np.flatnonzero(free & (chosen >= 0))
        rep[k] = rep[cols[chosen[k]]]
        via[k] = chosen[k]
    # unknowns whose strong neighbours were all taken stay alone; those with none are left out
    alone = np.flatnonzero((rep < 0) & has_strong)
    rep[alone] = alone
    del e, r, c, w, has_strong
    is_rep = np.zeros(n, dtype=bool)
    is_rep[rep[rep >= 0]] = True
    nc = int(is_rep.sum())
    if nc == 0 or nc > 0.8 * n:
        return None
    newid = np.cumsum(is_rep) - 1
    C = _Coarsening()
    C.agg = np.where(rep >= 0, newid[np.maximum(rep, 0)], -1)
    C.via, C.nc = via, nc
    I, J = C.agg[L.eu], C.agg[L.ev]
    valid = (I >= 0) & (J >= 0)
    C.same = valid & (I == J)
    C.cross = valid & (I != J)
    I, J = I[C.cross], J[C.cross]
    C.flip = I > J
    lo, hi = np.minimum(I, J), np.maximum(I, J)
    lo *= nc
    lo += hi
    uniq, C.group = _unique_inverse(lo, max(2 * int(nc - 1).bit_length(), 1))
    C.ceu, C.cev = uniq // nc, uniq % nc
    return C


def _phases(L: _Level, C: _Coarsening) -> np.ndarray | None:
    """Per unknown, the factor carrying its aggregate's value into its own frame (the prolongation's
    entry; 0 where it is left out).  Real fields: 1 (None).  Complex
    (doubled-angle) fields: a representative's frame is the aggregate's; a member joined through the
    entry A_ij takes -A_ij / |A_ij| times its partner's factor (the connection's transport from j to i,
    the off-diagonal entries being -tau w T_ij)."""
    if L.off.dtype.kind != "c":
        return None
    ph = np.where(C.agg >= 0, 1.0 + 0.0j, 0.0j)
    k = np.flatnonzero(C.via >= 0)
    e = C.via[k]
    c = L.coef[e]
    t = -c / np.maximum(np.abs(c), 1e-300)
    partner = L.cols[e]
    for _ in range(2):  # partners that joined themselves (joiners of a pair) are set by the first pass
        ph[k] = ph[partner] * t
    return ph


def _galerkin(L: _Level, C: _Coarsening, ph, like=None) -> _Level:
    """The coarse level P^H A P, P the aggregation with the factors ``ph`` (edges in blocks: the
    temporaries of a complex field stay small)."""
    keep = C.agg >= 0
    diag = np.bincount(C.agg[keep], L.diag[keep], C.nc)
    ne = len(C.ceu)
    complex_field = L.off.dtype.kind == "c"
    coarse = np.zeros(ne, dtype=L.off.dtype)
    done = 0  # cross edges before the block
    step = 4 * _APPLY_BLOCK
    for lo in range(0, len(L.off), step):
        sl = slice(lo, lo + step)
        off, same, cross = L.off[sl], C.same[sl], C.cross[sl]
        if ph is not None and complex_field:
            off = np.conj(ph[L.eu[sl]]) * off * ph[L.ev[sl]]
        diag += 2.0 * np.bincount(C.agg[L.eu[sl][same]], off[same].real, C.nc)
        oc = off[cross]
        k = len(oc)
        group = C.group[done:done + k]
        if complex_field:
            np.conjugate(oc, out=oc, where=C.flip[done:done + k])
            ov = oc.view(np.float64)
            coarse.real += np.bincount(group, ov[0::2], ne)
            coarse.imag += np.bincount(group, ov[1::2], ne)
        else:
            coarse += np.bincount(group, oc, ne)
        done += k
    return _Level(C.nc, C.ceu, C.cev, coarse, diag, like)


class _Multigrid:
    """An aggregation multigrid hierarchy for (M + tau L): levels by pairwise aggregation along strong
    connections, unsmoothed Galerkin coarse operators, Jacobi smoothing, a dense inverse at the
    coarsest.  The cycle visits every ``_MG_STRIDE``-th level (aggregates of about four unknowns:
    the double pairwise aggregation of Notay's AGMG), each coarse one by a K-cycle (two
    Krylov-accelerated visits), inside flexible conjugate gradients.  Built from the real operator;
    a complex (connection) operator with the same weights gets its hierarchy from the same
    aggregates (:meth:`for_operator`), each unknown's prolongation factor transporting the
    aggregate's frame."""

    def __init__(self, fine: _Level):
        _run(self._build(fine))

    @classmethod
    def build_steps(cls, fine: _Level):
        """The hierarchy of ``fine`` as a generator: yields the fraction of the setup done (a level's
        aggregation and Galerkin product take about a third of a second at a million unknowns)
        after each level, returns the :class:`_Multigrid`."""
        mg = object.__new__(cls)
        yield from mg._build(fine)
        return mg

    def _build(self, fine: _Level):
        self.coarsenings, phases, levels = [], [], [fine]
        while levels[-1].n > _MG_COARSEST and len(levels) < 40:
            L = levels[-1]
            C = _aggregate(L)
            if C is None:
                break
            yield 1.0 - (L.n + C.nc) / (2 * fine.n)
            ph = _phases(L, C)
            self.coarsenings.append(C)
            phases.append(ph)
            levels.append(_galerkin(L, C, ph))
            yield 1.0 - levels[-1].n / fine.n
        self.all_levels = levels
        self._visit(levels, phases)

    def _visit(self, levels, phases) -> None:
        """The levels the cycle visits, and the composite aggregation from each to the next:
        (``index``, ``nc``, factors), ``index`` the aggregate of each unknown, ``nc`` (a bin that the
        restriction drops and the prolongation fills with 0) for those left out."""
        last = len(levels) - 1
        visited = list(range(0, last, _MG_STRIDE)) + [last]
        self.levels = [levels[k] for k in visited]
        self.maps = []
        for a, b in zip(visited[:-1], visited[1:]):
            agg, ph = self.coarsenings[a].agg, phases[a]
            for m in range(a + 1, b):
                inner = np.maximum(agg, 0)
                if phases[m] is not None:
                    ph = phases[m][inner] * ph
                agg = np.where(agg >= 0, self.coarsenings[m].agg[inner], -1)
            nc = self.coarsenings[b - 1].nc
            self.maps.append((np.where(agg >= 0, agg, nc), nc, None if ph is None else ph.astype(np.complex64)))
        _dense_coarsest(self.levels[-1])
        for k, L in enumerate(self.levels):
            L.single()
            # What the solve no longer needs: the cycle multiplies through the hybrid layout only, and only
            # the finest level is multiplied in double precision (by the conjugate gradients).  A tenth to a
            # fifth of the smoothing's peak memory on the 1.7M-triangle head.
            if L.ell is not None:
                L.pcoef = None
            if k:
                L.coef = None

    def for_operator(self, fine: _Level, consume: bool = False) -> "_Multigrid":
        """The hierarchy of another operator on the same graph with the same |entries| (the complex
        one).  ``consume``: this hierarchy is not used again; it is taken apart level by level as the
        other is built (the two are never whole at once), and the other keeps only what its cycle
        needs."""
        return _run(self.for_operator_steps(fine, consume))

    def for_operator_steps(self, fine: _Level, consume: bool = False):
        """:meth:`for_operator` as a generator yielding the fraction done after each level."""
        other = object.__new__(_Multigrid)
        other.coarsenings = self.coarsenings
        levels, phases = [fine], []
        for k, C in enumerate(self.coarsenings):
            L = levels[-1]
            ph = _phases(L, C)
            phases.append(ph)
            levels.append(_galerkin(L, C, ph, self.all_levels[k + 1]))
            if consume:
                R = self.all_levels[k]
                R.coef = R.off = R.perm = R.eu = R.ev = R.smooth = R.dense = R.pcoef = R.psmooth = R.ell = None
                L.perm = L.eu = L.ev = L.off = None
                C.via = C.same = C.cross = C.flip = C.group = C.ceu = C.cev = None
            yield 1.0 - levels[-1].n / fine.n
        other.all_levels = levels
        other._visit(levels, phases)
        if consume:
            other.release()
            self.levels = self.all_levels = self.coarsenings = self.maps = None
        return other

    def release(self) -> None:
        """Drop what only building a hierarchy (this one's or one from it by :meth:`for_operator`)
        needs: the edge lists and the CSR permutations; the cycle needs the CSR form only."""
        for L in self.all_levels:
            L.perm = L.eu = L.ev = L.off = None
        self.all_levels = None
        self.coarsenings = None

    def restrict(self, k: int, r: np.ndarray) -> np.ndarray:
        """The aggregates' sums of ``r`` (single precision, as the cycle runs)."""
        index, nc, ph = self.maps[k]
        if ph is not None:
            r = np.conj(ph) * r
        if r.dtype.kind == "c":
            rv = r.view(r.real.dtype)
            out = np.empty(nc, dtype=r.dtype)
            out.real = np.bincount(index, rv[0::2], nc + 1)[:nc]
            out.imag = np.bincount(index, rv[1::2], nc + 1)[:nc]
            return out
        return np.bincount(index, r, nc + 1)[:nc].astype(r.dtype)

    def prolong(self, k: int, xc: np.ndarray) -> np.ndarray:
        index, _, ph = self.maps[k]
        e = np.append(xc, xc.dtype.type(0))[index]
        if ph is not None:
            e *= ph
        return e

    def precondition(self, r: np.ndarray) -> np.ndarray:
        """One cycle from the finest level on ``r`` (float64 or complex128), run in single precision."""
        single = np.complex64 if r.dtype.kind == "c" else np.float32
        return self.cycle(0, r.astype(single)).astype(r.dtype)

    def cycle(self, k: int, b: np.ndarray) -> np.ndarray:
        """Approximately A_k^-1 b: a V-cycle from visited level k (one Jacobi sweep before and after),
        the coarser levels visited by K-cycles."""
        L = self.levels[k]
        if k == len(self.levels) - 1:
            if L.dense is not None:
                return np.einsum("ij,j->i", L.dense, b).astype(b.dtype)
            x = L.psmooth * b
            for _ in range(9):
                x += L.psmooth * (b - L.papply(x))
            return x
        x = L.psmooth * b
        rc = self.restrict(k, b - L.papply(x))
        if k + 2 < len(self.levels) and (k + 1) % _MG_KMOD == 0:
            x += self.prolong(k, self.kcycle(k + 1, rc))
        else:
            x += self.prolong(k, self.cycle(k + 1, rc))
        x += L.psmooth * (b - L.papply(x))
        return x

    def kcycle(self, k: int, b: np.ndarray) -> np.ndarray:
        """Two steps of flexible conjugate gradients on level k preconditioned by :meth:`cycle`."""
        L = self.levels[k]
        c = self.cycle(k, b)
        v = L.papply(c)
        rho1, a1 = _dot(c, v), _dot(c, b)
        if not rho1 > 0.0:
            return c
        r = b - (a1 / rho1) * v
        d = self.cycle(k, r)
        w = L.papply(d)
        gamma, beta, a2 = _dot(d, v), _dot(d, w), _dot(d, r)
        rho2 = beta - gamma * gamma / rho1
        if not rho2 > 0.0:
            return (a1 / rho1) * c
        return (a1 / rho1 - gamma * a2 / (rho1 * rho2)) * c + (a2 / rho2) * d


def _dense_coarsest(L: _Level) -> None:
    if L.n <= 4 * _MG_COARSEST:
        a = np.zeros((L.n, L.n), dtype=L.coef.dtype)
        a[L.rows(), L.cols] = L.coef
        try:
            L.dense = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            L.dense = None


def _fcg_steps(mg: _Multigrid, b, x0, mass, rtol, floor=0.0, maxiter=_MG_MAXITER, apply=None):
    """Flexible conjugate gradients on mg's finest level (or the operator ``apply``, a function of a vector,
    that mg's cycle preconditions), preconditioned by its cycle, from ``x0`` or 0
    (whichever leaves the smaller residual), until |r| <= rtol max(|M x|, floor): relative to the
    solution, not to b (smoothing shrinks a rough right-hand side many times: an impulse's 2-norm by
    the square root of the vertices it spreads over), ``floor`` for a field small beside another it
    is used with.  A generator yielding the iteration count after each iteration, returning the
    solution and its residual b - A x (recurred)."""
    apply = mg.levels[0].apply if apply is None else apply
    x = x0.copy()
    r = b - apply(x)
    rn, bn = _norm(r), _norm(b)
    if bn < rn:
        x[:] = 0.0
        r, rn = b.copy(), bn
    it = 0
    while rn > rtol * max(_norm(mass * x), floor) and it < maxiter:
        z = mg.precondition(r)
        if it:
            z -= (_dot(z, ad) / den) * d  # flexible: A-orthogonal to the last direction
        d = z
        ad = apply(d)
        den = _dot(d, ad)
        if not den > 0.0:
            break
        alpha = _dot(d, r) / den
        x += alpha * d
        r -= alpha * ad
        rn = _norm(r)
        it += 1
        yield it
    if rn > 1e3 * rtol * max(_norm(mass * x), floor):
        _UNCONVERGED.append(rn / max(bn, 1e-300))
    return x, r


def _morton_order(x: np.ndarray) -> np.ndarray:
    """A permutation putting points ``x`` (n, 3) in Morton (Z-curve) order on a 1024^3 grid of their bounding
    box: neighbours on the surface end up near each other in memory, which roughly halves the time of a
    gather over the edges on a mesh numbered as subdivision leaves it (vertex, edge, face points)."""
    if len(x) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = x.min(axis=0)
    ext = float((x.max(axis=0) - lo).max())
    q = ((x - lo) * (1023.999 / ext if ext > 0.0 else 0.0)).astype(np.int64)
    np.clip(q, 0, 1023, out=q)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        q |= q << shift
        q &= mask
    code = q[:, 0] | (q[:, 1] << 1) | (q[:, 2] << 2)
    return _sort_with_index(code, 30)[1]


class _HeatSystem:
    """What the heat steps of one mesh and one sigma share: tau, the mass, the operator's diagonal and
    edges, and for the multigrid the same renumbered in Morton order (:func:`_morton_order`; the fields
    are permuted in and out) with the hierarchy (built on first use)."""

    def __init__(self, p: _Prepared, edges, sigma: float):
        eu, ev, w = edges
        n = p.n
        self.n, self.eu, self.ev, self.w = n, eu, ev, w
        self.n_edges = len(eu)
        # True: the edges in the caller's numbering are freed once renumbered (the caller then gives
        # transports in the multigrid's order, :meth:`multigrid_pairs`; no Jacobi path after that)
        self.drop_after_renumbering = False
        self.tau = 0.5 * sigma * sigma / HEAT_STEPS
        self.mass = np.where(p.has_face, p.a_mix, 1.0)
        deg = np.bincount(eu, w, n) + np.bincount(ev, w, n)
        self.diag = self.mass + self.tau * deg
        self._x = p.x
        self._order = None
        self._fine = None
        self._mg = None
        self._linked_mass = 0.0

    def _renumber(self) -> None:
        """The multigrid's numbering: vertices in Morton order (``perm``: new -> old, ``inv``: old -> new),
        edges sorted by their new ends (``edge_order``, ``flip`` where the ends swapped)."""
        n = self.n
        self.perm = _morton_order(self._x)
        self._x = None
        self.inv = np.empty(n, dtype=np.int64)
        self.inv[self.perm] = np.arange(n, dtype=np.int64)
        a, b = self.inv[self.eu], self.inv[self.ev]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * n + hi
        key, self.edge_order = _sort_with_index(key, max(2 * int(n - 1).bit_length(), 1))
        self.flip = (a > b)[self.edge_order]
        del a, b, lo, hi
        self.meu, self.mev = key // n, key % n
        self.moff = (-self.tau * self.w)[self.edge_order]
        self.mmass = self.mass[self.perm]
        self.mdiag = self.diag[self.perm]
        linked = (np.bincount(self.meu, minlength=n) + np.bincount(self.mev, minlength=n)) > 0
        self.linked = None if linked.all() else linked
        self._linked_mass = float(self.mmass.sum() if linked.all() else self.mmass[linked].sum())
        self._order = True
        if self.drop_after_renumbering:  # (edge_order and flip go with the first transport)
            self.eu = self.ev = self.w = None

    def drop_original(self) -> None:
        """Free the edges in the caller's numbering (renumbered: later transports come in the
        multigrid's order, :meth:`multigrid_pairs`; the Jacobi path is no longer available)."""
        self.eu = self.ev = self.w = self.edge_order = self.flip = None

    @property
    def renumbered(self) -> bool:
        return self._order is not None

    def multigrid_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The edges in the multigrid's order as pairs of the caller's vertex indices (i < j not
        implied): a per-edge quantity computed for them needs no permuting."""
        return self.perm[self.meu], self.perm[self.mev]

    def conserve(self, u: np.ndarray, r: np.ndarray) -> None:
        """Shift ``u`` (a real solution of A u = b, multigrid numbering, with the residual r = b - A u),
        on the vertices with edges, by the constant that zeroes the sum of the residual: the area
        integral (sum M u = sum b, L's rows summing to 0) is then kept to rounding, as by an exact
        solve, not to the solver's tolerance (per connected component only to that tolerance: one
        constant serves them all)."""
        if self._linked_mass > 0.0:
            if self.linked is None:
                u += float(r.sum()) / self._linked_mass
            else:
                u[self.linked] += float(r[self.linked].sum()) / self._linked_mass

    def residual(self, u: np.ndarray, b: np.ndarray, transport=None, numbered: bool = False) -> np.ndarray:
        """b - (M + tau L) u by bincounts (no setup); ``transport`` for the connection operator; in the
        caller's numbering, or with ``numbered`` in the multigrid's (u, b, transport)."""
        n = self.n
        if numbered:
            eus, evs, ws, diag, tau = self.meu, self.mev, self.moff, self.mdiag, -1.0
        else:
            eus, evs, ws, diag, tau = self.eu, self.ev, self.w, self.diag, self.tau
        off = np.zeros(n, dtype=u.dtype if transport is None else np.complex128)
        for lo in range(0, len(eus), _APPLY_BLOCK * 4):  # blocks of edges: small temporaries
            eu, ev = eus[lo:lo + _APPLY_BLOCK * 4], evs[lo:lo + _APPLY_BLOCK * 4]
            w = ws[lo:lo + _APPLY_BLOCK * 4]
            if off.dtype.kind != "c":
                off += np.bincount(eu, w * u[ev], n)
                off += np.bincount(ev, w * u[eu], n)
                continue
            wt = w if transport is None else w * transport[lo:lo + _APPLY_BLOCK * 4]
            for rows, prod in ((eu, wt * u[ev]), (ev, np.conj(wt) * u[eu])):
                pv = prod.view(np.float64)
                off.real += np.bincount(rows, pv[0::2], n)
                off.imag += np.bincount(rows, pv[1::2], n)
        return b - diag * u + tau * off

    def level(self, transport=None, numbered: bool = False) -> _Level:
        """The finest level in the multigrid numbering: M + tau L, or with ``transport`` (per edge, the
        caller's order, or with ``numbered`` the multigrid's) the connection operator."""
        if self._order is None:
            self._renumber()
        if self._fine is None:
            self._fine = _Level(self.n, self.meu, self.mev, self.moff, self.mdiag)
        if transport is None:
            return self._fine
        if numbered:
            t = transport * self.moff
        else:
            t = transport[self.edge_order]
            np.conjugate(t, out=t, where=self.flip)
            t *= self.moff
        if self.drop_after_renumbering:
            self.drop_original()
        return _Level(self.n, self.meu, self.mev, t, self.mdiag, self._fine)

    def multigrid(self, fine: _Level) -> _Multigrid:
        """The hierarchy whose finest level is ``fine`` (from :meth:`level`)."""
        return _run(self.multigrid_steps(fine))

    def multigrid_steps(self, fine: _Level, last: bool = False):
        """:meth:`multigrid` as a generator yielding the fraction of its setup done.  ``last``: no
        other hierarchy will be asked for (what only building another needs is freed)."""
        if self._mg is None:
            self._mg = yield from _Multigrid.build_steps(self.level())
        if fine is self._fine:
            return self._mg
        mg = yield from self._mg.for_operator_steps(fine, consume=last)
        if last:
            self.release()
        return mg

    def shed_real_operator(self) -> None:
        """Drop the real hierarchy's matrices, keeping its structure (what the complex hierarchy is
        built from): for the last field, before its operator is built."""
        if self._mg is not None and self._mg.all_levels is not None:
            for L in self._mg.all_levels:
                L.coef = L.off = L.smooth = L.dense = L.pcoef = L.psmooth = L.ell = None

    def release(self) -> None:
        """Drop the real hierarchy and the edge lists (both numberings): after the last field's
        hierarchy is built, its solve needs only that (and the mass and permutations)."""
        self._mg = self._fine = None
        self.eu = self.ev = self.w = self.meu = self.mev = self.moff = self.edge_order = self.flip = None


def _heat_steps(values, system: _HeatSystem, transport=None, scale=None, solver=None, numbered: bool = False,
                ratio: float = 1.0):
    """:func:`_heat` as a generator: yields a fraction of the work done (0-1) between iterations,
    returns the smoothed field.  ``numbered``: ``transport`` is in the multigrid's edge order
    (:meth:`_HeatSystem.multigrid_pairs`; the system is renumbered).  ``ratio``: a real field smoothed
    over sqrt(ratio) times the system's sigma, tau scaled by ``ratio``: (M + ratio tau L) u = ratio (A u)
    + (1 - ratio) M u from the system's own operator A, the system's hierarchy the preconditioner (for A^-1
    A_ratio the spectrum lies between ratio and 1: a few more iterations, no setup; :data:`SHARED_RATIO`)."""
    solver = HEAT_SOLVER if solver is None else solver
    complex_field = np.iscomplexobj(values) or transport is not None
    # (a relative 1e-12 of slack: a sigma that passed the range check in mm may square a rounding past its end)
    if ratio != 1.0 and (complex_field or not SHARED_RATIO[0] * (1 - 1e-12) <= ratio <= SHARED_RATIO[1] * (1 + 1e-12)):
        raise ValueError(f"a real field at a tau ratio in {SHARED_RATIO}, not {ratio!r}")
    u = np.array(values, dtype=np.complex128 if complex_field else np.float64)
    if system.n_edges == 0:
        return u
    if solver == "jacobi":
        eu, ev, w, n, tau, diag, mass = system.eu, system.ev, system.w, system.n, system.tau, system.diag, system.mass
        if ratio != 1.0:
            tau, diag = ratio * tau, mass + ratio * (diag - mass)
        apply = _jacobi_operator(eu, ev, w, n, tau, diag, transport, complex_field)
        for step in range(HEAT_STEPS):
            u = _pcg(apply, mass * u, diag, u)
            yield (step + 1) / HEAT_STEPS
        return u
    if solver != "multigrid":
        raise ValueError(f"unknown heat solver {solver!r}")
    floor = 0.0 if scale is None else scale
    # Nothing to do (a field the operator leaves as it is, to the tolerance: a constant, or rounding
    # noise beside the curvature's scale) costs one product, before any setup.
    if numbered:
        u = u[system.perm]
        b = system.mmass * u
    else:
        b = system.mass * u
    # (b = M u: the residual of A_ratio is ratio times A's)
    if min(ratio * _norm(system.residual(u, b, transport, numbered)), _norm(b)) <= _MG_RTOL * max(_norm(b), floor):
        return u[system.inv] if numbered else u
    del b
    if complex_field:
        system.shed_real_operator()
    fine = system.level(transport, numbered)
    transport = None
    mass = system.mmass
    if not numbered:
        u = u[system.perm]
    setup = system.multigrid_steps(fine, last=complex_field)
    while True:
        try:
            done = next(setup)
        except StopIteration as stop:
            mg = stop.value
            break
        yield 0.1 * done
    yield 0.1
    apply = None
    if ratio != 1.0:
        def apply(x, fine=mg.levels[0], keep=1.0 - ratio):
            y = fine.apply(x)
            y *= ratio
            y += keep * (mass * x)
            return y
    for step in range(HEAT_STEPS):
        u, r = yield from _fcg_progress(mg, mass * u, u, mass, floor, step, apply)
        if not complex_field:
            system.conserve(u, r)
    return u[system.inv]


def _fcg_progress(mg, b, u, mass, floor, step, apply=None):
    """Runs :func:`_fcg_steps`, yielding the heat steps' progress after 0.1 for the setup (an
    iteration taken for a tenth of a step)."""
    gen = _fcg_steps(mg, b, u, mass, _MG_RTOL, floor, apply=apply)
    while True:
        try:
            it = next(gen)
        except StopIteration as stop:
            yield 0.1 + 0.9 * (step + 1) / HEAT_STEPS
            return stop.value
        yield 0.1 + 0.9 * (step + min(it, 9) / 10.0) / HEAT_STEPS


def _jacobi_operator(eu, ev, w, n, tau, diag, transport, complex_field):
    """The operator (M + tau L) u for the Jacobi path (as before the multigrid)."""
    if complex_field:
        # Rows sorted by vertex (both directions of every edge), summed by reduceat: one pass for
        # the real and imaginary parts together.  Every vertex with an edge has a row; the
        # others (isolated) are left out of the sum.
        rows = np.concatenate([eu, ev])
        cols = np.concatenate([ev, eu])
        wt = w if transport is None else w * transport
        coef = np.concatenate([wt, np.conj(wt)]).astype(np.complex128)
        order = np.argsort(rows, kind="stable")
        rows, cols, coef = rows[order], cols[order], coef[order]
        present = np.flatnonzero(np.bincount(rows, minlength=n) > 0)
        starts = np.searchsorted(rows, present)

        def apply(u):
            off = np.zeros(n, dtype=np.complex128)
            off[present] = np.add.reduceat(coef * u[cols], starts)
            return diag * u - tau * off
    else:
        def apply(u):
            return diag * u - tau * (np.bincount(eu, w * u[ev], n) + np.bincount(ev, w * u[eu], n))
    return apply




def _heat(values, p: _Prepared, edges, sigma, transport=None, *, system=None, scale=None, solver=None):
    """Smooth a per-vertex field with the heat kernel of standard deviation ``sigma`` (normalised
    units): ``HEAT_STEPS`` implicit steps of (M + tau L) u' = M u, t = sigma^2 / 2 (the heat
    equation spreads a point into a Gaussian of variance 2t per axis), tau = t / HEAT_STEPS.

    M is the lumped (mixed) vertex area, L the clamped cotangent Laplacian; both converge to the
    smooth surface's under refinement, so the result depends on sigma in mm, not on the mesh's
    resolution (and boundaries are natural: no flux).  ``transport``, for a complex field of
    doubled angles in per-vertex tangent frames: per edge (i, j), the unit factor that carries
    the value at j into i's frame (the conjugate carries i into j's): the connection Laplacian.

    ``solver``: ``HEAT_SOLVER`` by default ("multigrid" or "jacobi", the same solution to their
    tolerances); ``scale``: the multigrid's residual is stopped at ``_MG_RTOL * scale`` (default
    |M values|); ``system``: a :class:`_HeatSystem` shared with another field of the same mesh and sigma.
    """
    if sigma <= 0.0 or len(edges[0]) == 0:
        return values
    system = _HeatSystem(p, edges, sigma) if system is None else system
    return _run(_heat_steps(values, system, transport, scale, solver))


def smooth_field(vertices, faces, values, *, sigma_mm: float, mm_per_unit: float = 1.0, notes: list | None = None
                 ) -> np.ndarray:
    """:func:`smooth_field_steps` run to its end."""
    return _run(smooth_field_steps(vertices, faces, values, sigma_mm=sigma_mm, mm_per_unit=mm_per_unit,
                                   notes=notes))


def smooth_field_steps(vertices, faces, values, *, sigma_mm: float, mm_per_unit: float = 1.0,
                       notes: list | None = None):
    """A per-vertex scalar field ``values`` (n,) smoothed over the surface by the heat kernel of standard
    deviation ``sigma_mm`` (mm on the surface, ``mm_per_unit`` mm per mesh unit): the curvature's own
    smoothing (module docstring, "Smoothing": HEAT_STEPS implicit steps of (M + tau L), the clamped
    cotangent Laplacian, the multigrid solver), so its cost grows linearly with the mesh, not as
    (sigma / edge)^2 as explicit steps do.  The area integral of the field is kept (to rounding on each
    connected mesh; a part's values do not depend on other parts beyond the solver's 1e-4 tolerance).
    Boundary vertices at the same position (a UV seam) are one vertex, so the smoothing crosses seams;
    they take their mean and give it back to each copy.  Vertices in no usable face (loose, non-finite,
    only in zero-area faces) keep their value.

    A generator of ``(fraction, message)`` between pieces of about a second at most on 1.7 million
    triangles; returns the smoothed field, float64 (n,).  Repairs of the input go to ``notes`` (a list)
    or, without it, a :class:`CurvatureWarning`.  ValueError at the call for bad input: faces as for
    :func:`vertex_curvature`, ``values`` not one finite number per vertex, sigma_mm < 0 or not finite."""
    v, f = _validate(vertices, faces)
    u = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(u) != len(v):
        raise ValueError(f"{len(u)} values for {len(v)} vertices")
    if not np.isfinite(u).all():
        raise ValueError(f"values must be finite: {int((~np.isfinite(u)).sum())} are not")
    s_mm, mpu = _check_smoothing_mm(sigma_mm, mm_per_unit)
    return _warned(_smooth_field_steps(v, f, u.copy(), s_mm, mpu), "smooth_field", notes)


def _smooth_field_steps(v, f, u, s_mm: float, mpu: float):
    message = f"smoothing over {s_mm:g} mm"
    yield 0.0, message
    p = yield from _within(_prepare_steps(v, f, curvature=False), 0.0, 0.3, message)
    if p.remap is not None:  # seam copies: one value, the mean of the copies'
        u = np.bincount(p.remap, u, p.n) / np.maximum(np.bincount(p.remap, minlength=p.n), 1)
    sigma = math.ldexp(s_mm / mpu, -p.exponent)
    edges = _smoothing_weights(p)
    _drop_face_geometry(p)
    yield 0.31, message
    if sigma > 0.0 and len(edges[0]):
        del _UNCONVERGED[:]
        system = _HeatSystem(p, edges, sigma)
        system.drop_after_renumbering = True
        p.eu = p.ev = edges = None
        yield 0.32, message
        u = yield from _within(_heat_steps(u, system), 0.32, 1.0, message)
        del system
        _note_unconverged(p)
    if p.remap is not None:
        u = u[p.remap]
    yield 1.0, message
    return u, p


# ---------------------------------------------------------------------------------------------
# principal curvatures: a per-face shape operator (Rusinkiewicz 2004) averaged to the vertices
# ---------------------------------------------------------------------------------------------


def _max_normals(p: _Prepared) -> np.ndarray:
    """Vertex normals by Max's (1999) weights: each face's cross product over the product of the
    squared lengths of the corner's two edges (exact at vertices whose 1-ring lies on a sphere)."""
    f, cr, n = p.f, p.cr, p.n
    w = np.concatenate([1.0 / (p.l2 * p.l1), 1.0 / (p.l0 * p.l2), 1.0 / (p.l1 * p.l0)])
    idx = f.T.ravel()
    nrm = np.stack([np.bincount(idx, w * np.tile(cr[c], 3), n) for c in range(3)]).astype(np.float64)  # int64 when empty
    length = np.sqrt(_dot3(nrm, nrm))
    ok = length > 0.0
    nrm = np.where(ok, nrm / np.where(ok, length, 1.0), 0.0)
    return np.ascontiguousarray(nrm.T)


def _frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Some orthonormal tangent frame (t, b) per vertex, t x b = normal (any frame will do: the
    doubled-angle values are expressed in it, and the connection carries them between frames)."""
    n = len(normals)
    helper = np.zeros((n, 3))
    ax = np.argmin(np.abs(normals), axis=1)
    helper[np.arange(n), ax] = 1.0
    nt = np.ascontiguousarray(normals.T)
    t = _cross3(np.ascontiguousarray(helper.T), nt)
    length = np.sqrt(_dot3(t, t))
    bad = ~(length > 1e-12)
    t = np.where(bad, np.array([[1.0], [0.0], [0.0]]), t / np.where(bad, 1.0, length))
    b = _cross3(nt, t)
    b[:, bad] = np.array([[0.0], [1.0], [0.0]])
    return np.ascontiguousarray(t.T), np.ascontiguousarray(b.T)


def _rotate_into(vec, src, dst):
    """Rotate vectors ``vec`` by the smallest rotation taking unit ``src`` to unit ``dst``
    (component-major (3, m) arrays)."""
    w = _cross3(src, dst)
    c = _dot3(src, dst)
    wv = _cross3(w, vec)
    scale = np.where(c > -0.999999, 1.0 / (1.0 + np.maximum(c, -0.999999)), 0.0)
    out = _cross3(w, wv)
    out *= scale
    out += vec
    out += wv
    return out


def _anisotropy(p: _Prepared, normals, t, b) -> np.ndarray:
    """:func:`_anisotropy_steps` run to its end."""
    return _run(_anisotropy_steps(p, normals, t, b))


#: Faces per block of :func:`_anisotropy_steps` (its temporaries: some 25 arrays of this length).
_FACE_BLOCK = 1 << 18


def _anisotropy_steps(p: _Prepared, normals, t, b):
    """Per vertex, z = (k1 - k2) / 2 * exp(2 i psi) in the frame (t, b) (psi: the angle of the
    first principal direction from t), from Rusinkiewicz's per-face shape operator.

    Per face: the 2x2 second fundamental form [[A, B], [B, C]] in a face frame (u, v) fitted by
    least squares to the differences of the vertex normals along its three edges
    (II e = dn, two equations per edge, three unknowns).  Per corner: the form rotated from the
    face's plane into the vertex's tangent plane (smallest rotation of the face normal onto the
    vertex normal) and accumulated as a world 3x3 tensor weighted by the corner's mixed area.
    Only the traceless part is used (the trace, i.e. the mean curvature, comes from the more
    accurate cotangent formula).  Faces go in blocks of ``_FACE_BLOCK`` (bounded temporaries); a
    generator yielding its progress (0-1) after each block, returning z."""
    f, n = p.f, p.n
    m = len(f)
    if m == 0:
        return np.zeros(n, dtype=np.complex128)
    nt = np.ascontiguousarray(normals.T)
    tt = np.ascontiguousarray(t.T)
    bt = np.ascontiguousarray(b.T)
    zr = np.zeros(n)
    zi = np.zeros(n)
    wsum = np.zeros(n)
    for lo in range(0, m, _FACE_BLOCK):
        hi = min(lo + _FACE_BLOCK, m)
        mixed = [p.mixed[k * m + lo: k * m + hi] for k in range(3)]
        _anisotropy_block(f[lo:hi], p.e0[:, lo:hi], p.e2[:, lo:hi], p.cr[:, lo:hi], p.dbl[lo:hi], p.l2[lo:hi],
                          mixed, nt, tt, bt, zr, zi, wsum)
        yield hi / m
    return np.where(wsum > 0.0, (zr + 1j * zi) / np.where(wsum > 0.0, wsum, 1.0), 0.0)


def _anisotropy_block(f, e0, e2, cr, dbl, l2, mixed, nt, tt, bt, zr, zi, wsum) -> None:
    """:func:`_anisotropy_steps` for one block of faces: adds each corner's weighted doubled-angle form
    to ``zr``, ``zi`` and its weight to ``wsum`` (per vertex, in place)."""
    n, m = len(zr), len(f)
    nf = cr / dbl
    sl2 = np.sqrt(l2)
    u = e2 / sl2
    v = _cross3(nf, u)
    fk = [np.ascontiguousarray(f[:, k]) for k in range(3)]
    # The edges in the face frame (u along e2): p0->p1 (e2) = (|e2|, 0), p1->p2 (e0) = (a, c),
    # p2->p0 (e1) = -(e0 + e2); the normals' differences along them from the normals' components.
    a, c = _dot3(e0, u), _dot3(e0, v)
    nu, nw = [], []
    for k in range(3):
        nvk = nt[:, fk[k]]
        nu.append(_dot3(nvk, u))
        nw.append(_dot3(nvk, v))
    del v, nvk
    m11 = np.zeros(m)
    m12 = np.zeros(m)
    m22 = np.zeros(m)
    r0, r1, r2 = np.zeros(m), np.zeros(m), np.zeros(m)
    for eu_, ev_, (i, j) in ((sl2, None, (1, 0)), (a, c, (2, 1)), (-(a + sl2), -c, (0, 2))):
        du = nu[i] - nu[j]
        dw = nw[i] - nw[j]
        m11 += eu_ * eu_
        r0 += eu_ * du
        r1 += eu_ * dw
        if ev_ is not None:
            m12 += eu_ * ev_
            m22 += ev_ * ev_
            r1 += ev_ * du
            r2 += ev_ * dw
    del nu, nw, a, c, du, dw
    # Normal equations [[m11, m12, 0], [m12, m11 + m22, m12], [0, m12, m22]] (A, B, C) = r, solved
    # in closed form: det = (m11 + m22)(m11 m22 - m12^2); only B and D = (A - C) / 2 are needed.
    s11 = m11 + m22
    det = s11 * (m11 * m22 - m12 * m12)
    ok = np.isfinite(det) & (np.abs(det) > 1e-300)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        b2 = m12 * m12
        B = (m11 * m22 * r1 - m12 * (m22 * r0 + m11 * r2)) * inv_det
        D = 0.5 * ((s11 * m22 - 2.0 * b2) * r0 + m12 * (m11 - m22) * r1 - (m11 * s11 - 2.0 * b2) * r2) * inv_det
    # Traceless part of the face form: [[D, B], [B, -D]], D = (A - C) / 2.
    B = np.where(ok, B, 0.0)
    D = np.where(ok, D, 0.0)
    del m11, m12, m22, r0, r1, r2, s11, det, inv_det, b2
    for corner in range(3):
        vid = fk[corner]
        ru = _rotate_into(u, nf, nt[:, vid])  # (the rotated v is n x ru: only ru's angle is needed)
        # The rotated face frame in the vertex frame: ru = (cos g, sin g), rv = (-sin g, cos g).
        cg = _dot3(ru, tt[:, vid])
        sg = _dot3(ru, bt[:, vid])
        del ru
        # The traceless form D + iB (doubled angle, face frame) turned by 2g into the vertex frame:
        # (D + iB)(cg + i sg)^2 / (cg^2 + sg^2).
        q = np.maximum(cg * cg + sg * sg, 1e-300)
        c2 = (cg * cg - sg * sg) / q
        s2 = 2.0 * cg * sg / q
        wc = np.maximum(np.where(ok, mixed[corner], 0.0), 0.0)
        zr += np.bincount(vid, wc * (D * c2 - B * s2), n)
        zi += np.bincount(vid, wc * (D * s2 + B * c2), n)
        wsum += np.bincount(vid, wc, n)


def _transport(p: _Prepared, edges, t, b) -> np.ndarray:
    """Per edge (i, j): exp(2i (theta_i - theta_j)), theta the angle of the edge vector in each
    vertex's tangent frame: carries a doubled-angle value from j's frame into i's.  Computed as
    (c_i + i s_i)^2 (c_j - i s_j)^2 / |.|^2 (c, s the edge's components along t and b), without
    trigonometry; 1 for an edge along a vertex normal (no angle)."""
    return _transport_pairs(p.x, t, b, edges[0], edges[1])


def _transport_pairs(x, t, b, eu, ev) -> np.ndarray:
    """:func:`_transport` for the vertex pairs (eu, ev) (any order), in blocks of ``_FACE_BLOCK``
    edges (bounded temporaries)."""
    xt, tt, bt = x.T, t.T, b.T  # (component views: no copies of the whole arrays)
    out = np.empty(len(eu), dtype=np.complex128)
    for lo in range(0, len(eu), _FACE_BLOCK):
        i, j = eu[lo:lo + _FACE_BLOCK], ev[lo:lo + _FACE_BLOCK]
        e = np.stack([xt[c][j] - xt[c][i] for c in range(3)])
        prod = None
        for vid, sign in ((i, 1.0), (j, -1.0)):
            c = _dot3(e, [tt[k][vid] for k in range(3)])
            s_ = _dot3(e, [bt[k][vid] for k in range(3)]) * sign
            q = c * c + s_ * s_
            ok = q > 0.0
            q = np.where(ok, q, 1.0)
            zc = np.where(ok, (c * c - s_ * s_) / q, 1.0) + 1j * np.where(ok, 2.0 * c * s_ / q, 0.0)
            prod = zc if prod is None else prod * zc
        out[lo:lo + _FACE_BLOCK] = prod
    return out


class PrincipalCurvatures:
    """Principal curvatures per vertex, in 1/(mesh unit), signed (positive where the surface bends
    away from its normal, as a sphere with outward normals): ``k1 >= k2``, ``d1`` (n, 3) the unit
    first principal direction (tangent to ``normal``; its sign is arbitrary, and at umbilics,
    k1 == k2, it is arbitrary altogether), ``normal`` (n, 3) the unit vertex normal it is tangent
    to (zero where there is none).  ``mean`` = (k1 + k2) / 2, ``anisotropy`` = (k1 - k2) / 2 >= 0."""

    __slots__ = ("k1", "k2", "d1", "normal", "smoothed")

    def __init__(self, k1, k2, d1, normal, smoothed=None):
        self.k1, self.k2, self.d1, self.normal = k1, k2, d1, normal
        #: {name: field}: the fields ``also_smooth`` of :func:`principal_curvatures_steps` asked for
        self.smoothed = {} if smoothed is None else smoothed

    @property
    def mean(self) -> np.ndarray:
        return 0.5 * (self.k1 + self.k2)

    @property
    def anisotropy(self) -> np.ndarray:
        return 0.5 * (self.k1 - self.k2)

    @property
    def d2(self) -> np.ndarray:
        return np.cross(self.normal, self.d1)

    def largest(self, signed: bool = False) -> np.ndarray:
        """The principal curvature of largest magnitude (with its sign when ``signed``)."""
        k = np.where(np.abs(self.k1) >= np.abs(self.k2), self.k1, self.k2)
        return k if signed else np.abs(k)

    def along(self, direction) -> np.ndarray:
        """Normal curvature in the tangent-plane projection of ``direction`` ((3,) or (n, 3)):
        k1 cos^2 phi + k2 sin^2 phi, phi its angle from d1 (Euler); the mean where the projection
        vanishes (fading in below a projected length of 1e-3, as :func:`light_doubled_angle`)."""
        d = np.broadcast_to(np.asarray(direction, dtype=np.float64), self.d1.shape)
        x = (d * self.d1).sum(1)
        y = (d * self.d2).sum(1)
        cos2 = (x * x - y * y) / np.maximum(x * x + y * y, LIGHT_TANGENT_EPS)
        return self.mean + self.anisotropy * cos2


def principal_curvatures(vertices, faces, *, smoothing_mm: float = 0.0, mm_per_unit: float = 1.0
                         ) -> PrincipalCurvatures:
    """Principal curvatures and directions per vertex (see :class:`PrincipalCurvatures`).

    The mean curvature H is the cotangent formula of :func:`vertex_curvature` (same repairs, same
    boundary filling); the anisotropy (k1 - k2) / 2 and the direction d1 come from Rusinkiewicz's
    per-face shape operator (2004), averaged to the vertex; k1 = H + a, k2 = H - a.

    ``smoothing_mm``: standard deviation (mm on the surface) of a heat-kernel smoothing applied to
    H (a scalar) and to the doubled-angle field a exp(2 i psi) (transported between neighbouring
    tangent frames, so a direction field that turns with the surface, as around a cylinder, is
    not shrunk); k1, k2 and d1 are re-extracted afterwards.  Where directions disagree within the
    kernel (umbilic regions, noise) the smoothed anisotropy goes to 0, which is what filtering
    the doubled-angle encoding does too.  ``mm_per_unit``: millimetres per mesh unit.

    Accuracy (tests/test_curvature_measures.py): exact H on spheres (as vertex_curvature);
    cylinder r = 3 mm at 0.2 mm edges: k1 within 0.5 %, |k2| < 0.5 % of k1, d1 within 1 degree of
    the circumferential direction; ellipsoid 30/15/8 mm (relaxed icosphere, ~0.5 mm edges): k1,
    k2 within 3 % of the analytic values at the poles and the equator; saddle z = (x^2 - y^2) / 2R,
    R = 10 mm at 0.25 mm: k1 = -k2 = 1/R within 1 % at the origin, d1 along y.
    Degenerate faces, boundaries and the other repairs are those of :func:`vertex_curvature`
    (one :class:`CurvatureWarning`); at boundary vertices the anisotropy is one-sided.

    Cost (module docstring, "The linear systems"): linear in the mesh's size; 1.1 s at a million
    triangles on a sphere (the smoothing has nothing to do there), 16 s for the scanned head at 1.7
    million (2 busy cores).  :func:`principal_curvatures_steps` is the same in pieces.
    """
    s_mm, mpu = _check_smoothing_mm(smoothing_mm, mm_per_unit)
    pc, p = _run(_principal_steps(*_validate(vertices, faces), s_mm, mpu))
    _warn(p, "principal_curvatures")
    return pc


def principal_curvatures_steps(vertices, faces, *, smoothing_mm: float = 0.0, mm_per_unit: float = 1.0,
                               notes: list | None = None, also_smooth: dict | None = None):
    """:func:`principal_curvatures` in pieces, for a caller that stays responsive (a bake that
    redraws its progress, checks for a cancel): a generator yielding ``(fraction, message)`` between
    pieces (fraction of the work done, 0-1) and returning the :class:`PrincipalCurvatures`
    (``result = yield from principal_curvatures_steps(...)``, or the ``value`` of its
    StopIteration).  No piece takes much over a second at 1.7 million triangles (the longest:
    a pass over the faces, a level of the multigrid's setup, one of its iterations).  The input is
    checked at the call (ValueError as principal_curvatures); the warning comes at the end, or with
    ``notes`` (a list) its text is appended there instead: no ``warnings.catch_warnings`` is needed to
    collect it, which is process-wide and not safe while the steps run in another thread.

    ``also_smooth``: ``{name: (values, sigma_mm)}``, scalar fields (one finite value per vertex) smoothed
    over the surface as :func:`smooth_field` smooths them (the same system, to the same tolerance), with the
    curvature's heat system and hierarchy instead of their own: the mesh prepared and the multigrid built
    once (at 1.7 million triangles a field then costs 1.5-2.6 s instead of about 5).  Each sigma_mm lies
    within a factor 2 of ``smoothing_mm`` (:data:`SHARED_RATIO`), which must be > 0; the results, float64
    (n,), are ``PrincipalCurvatures.smoothed[name]``."""
    s_mm, mpu = _check_smoothing_mm(smoothing_mm, mm_per_unit)
    v, f = _validate(vertices, faces)
    extra = _check_also_smooth(also_smooth, len(v), s_mm)
    return _warned(_principal_steps(v, f, s_mm, mpu, extra), "principal_curvatures", notes)


def _check_also_smooth(also_smooth, n: int, s_mm: float) -> dict:
    """``also_smooth`` checked (ValueError) and copied: {name: (float64 values, sigma_mm)}."""
    out = {}
    for name, item in (also_smooth or {}).items():
        try:
            values, sigma_mm = item
            sigma_mm = float(sigma_mm)
        except (TypeError, ValueError):
            raise ValueError(f"also_smooth[{name!r}] must be (values, sigma_mm)") from None
        u = np.array(values, dtype=np.float64).reshape(-1)
        if len(u) != n:
            raise ValueError(f"also_smooth[{name!r}]: {len(u)} values for {n} vertices")
        if not np.isfinite(u).all():
            raise ValueError(f"also_smooth[{name!r}]: values must be finite: {int((~np.isfinite(u)).sum())} are not")
        lo, hi = (math.sqrt(r) for r in SHARED_RATIO)
        if not (s_mm > 0.0 and lo * s_mm <= sigma_mm <= hi * s_mm):
            raise ValueError(f"also_smooth[{name!r}]: sigma_mm {sigma_mm!r} must lie in [{lo:g}, {hi:g}] x "
                             f"smoothing_mm ({s_mm:g} mm)")
        out[name] = (u, sigma_mm)
    return out


def _warned(gen, name, notes=None):
    """Run a generator of (result, prepared), re-yielding its pieces; warn (as ``name``), or append the
    warning's text to ``notes`` when it is a list, and return the result."""
    result, p = yield from gen
    if notes is None:
        _warn(p, name, stacklevel=2)
    elif p.repairs:
        notes.append(f"{name} repaired its input: " + "; ".join(p.repairs))
    return result


def _within(gen, lo: float, hi: float, message: str):
    """Re-yield a generator's fractions (0-1) mapped onto [lo, hi], as (fraction, message); its return
    value."""
    while True:
        try:
            done = next(gen)
        except StopIteration as stop:
            return stop.value
        yield lo + (hi - lo) * min(max(float(done), 0.0), 1.0), message


def _principal_steps(v, f, s_mm: float, mpu: float, extra: dict | None = None):
    """The work of :func:`principal_curvatures` on validated input, as (fraction, message) pieces;
    returns (PrincipalCurvatures, the prepared mesh) (the caller warns).  ``extra``: the checked
    ``also_smooth`` fields (:func:`_check_also_smooth`)."""
    extra = extra or {}
    yield 0.0, "curvature: the mesh"
    p = yield from _within(_prepare_steps(v, f), 0.0, 0.15, "curvature: the mesh")
    n = p.n
    if n == 0:
        e = np.zeros(0)
        return PrincipalCurvatures(e, e, np.zeros((0, 3)), np.zeros((0, 3)), {name: e for name in extra}), p
    fields = {}  # the also_smooth fields on the welded mesh: seam copies take their mean (as smooth_field)
    for name, (u, _) in extra.items():
        fields[name] = u if p.remap is None else (
            np.bincount(p.remap, u, p.n) / np.maximum(np.bincount(p.remap, minlength=p.n), 1))
    normals = _max_normals(p)
    t, b = _frames(normals)
    yield 0.17, "curvature: principal directions"
    z = yield from _within(_anisotropy_steps(p, normals, t, b), 0.17, 0.3, "curvature: principal directions")
    zero = ~(np.abs(normals).sum(1) > 0.0)
    z[zero | ~p.has_face] = 0.0
    h = p.h
    sigma = math.ldexp(s_mm / mpu, -p.exponent)
    if sigma > 0.0:
        edges = _smoothing_weights(p)
        _drop_face_geometry(p)
        del _UNCONVERGED[:]
        if len(edges[0]):
            system = _HeatSystem(p, edges, sigma)
            system.drop_after_renumbering = True  # (the transport below comes in the multigrid's order)
            p.eu = p.ev = edges = None
            message = f"curvature: smoothing over {s_mm:g} mm"
            yield 0.32, message
            h = yield from _within(_heat_steps(p.density, system), 0.32, 0.55, message)
            yield 0.55, message
            for k, (name, (_, sigma_mm)) in enumerate(extra.items()):
                label = f"curvature: smoothing {name} over {sigma_mm:g} mm"
                lo, hi = 0.55 + 0.07 * k / len(extra), min(0.62, 0.55 + 0.07 * (k + 1) / len(extra))
                # (renumbered by the first solve, the system has its edges only in the multigrid's order)
                steps = _heat_steps(fields[name], system, numbered=system.renumbered, ratio=(sigma_mm / s_mm) ** 2)
                fields[name] = yield from _within(steps, lo, hi, label)
            yield 0.62, message
            # the anisotropy is solved to the accuracy of the curvature, not of itself (on a sphere it
            # is rounding noise)
            scale = _norm(system.mass * h)
            if system.renumbered:
                steps = _heat_steps(z, system, _transport_pairs(p.x, t, b, *system.multigrid_pairs()),
                                    scale=scale, numbered=True)
            else:
                steps = _heat_steps(z, system, _transport_pairs(p.x, t, b, system.eu, system.ev), scale=scale)
            p.x = None
            z = yield from _within(steps, 0.62, 0.97, message)
            del system, steps
        _note_unconverged(p)
    _finish_repairs(p)
    a = np.abs(z)
    psi = 0.5 * np.angle(z)
    d1 = np.cos(psi)[:, None] * t + np.sin(psi)[:, None] * b
    d1[zero] = 0.0
    with np.errstate(over="ignore"):
        k1 = np.ldexp(h + a, -p.exponent)
        k2 = np.ldexp(h - a, -p.exponent)
    smoothed = {name: np.asarray(u, dtype=np.float64) for name, u in fields.items()}
    if p.remap is not None:
        k1, k2, d1, normals = k1[p.remap], k2[p.remap], d1[p.remap], normals[p.remap]
        smoothed = {name: u[p.remap] for name, u in smoothed.items()}
    bad = ~(np.isfinite(k1) & np.isfinite(k2))
    if bad.any():
        p.repairs.append(f"{int(bad.sum())} non-finite results (overflow) set to 0")
        k1[bad] = k2[bad] = 0.0
    yield 1.0, "curvature"
    return PrincipalCurvatures(k1, k2, d1, normals, smoothed), p


MEASURES = ("mean", "max")
#: What the bakes store (``measure``): the largest principal curvature, the most accurate
#: non-directional measure on the scanned head (docs/curvature.md).
BAKE_MEASURE = "max"
#: The bakes' smoothing, mm on the surface (standard deviation of the heat kernel).  2.5 mm, the scanned
#: head's median edge, is where the pre-integrated diffuse is closest to the surface integral on the
#: head (docs/curvature.md: less smoothing keeps noise, more blurs the features the LUT should see);
#: meshes baked at different resolutions agree within 5 % from about 7.5 mm.
BAKE_SMOOTHING_MM = 2.5


def vertex_curvature(vertices, faces, smoothing: int = 0, *, signed: bool = False, smoothing_mm=None,
                     mm_per_unit: float = 1.0, measure: str = "mean") -> np.ndarray:
    """Curvature per vertex in 1/(mesh unit): the mean curvature ``|k1 + k2| / 2`` (1/r for a
    sphere of radius r, 1/(2r) for a cylinder), or with ``measure="max"`` the principal curvature
    of largest magnitude (1/r for both; see :func:`principal_curvatures`).

    vertices: (n, 3) array of any real dtype.  faces: (m, 3) integer triangles, or (m, 4) quads,
    each split into two triangles along its shorter diagonal; faces wound counter-clockwise seen
    from outside (right-hand rule) for ``signed``.
    smoothing: *deprecated*, iterations of area-weighted averaging of the (signed) curvature over
    each vertex and its 1-ring; 0 = none.  Its reach depends on the mesh's resolution (a subdivided
    mesh is smoothed less), so prefer ``smoothing_mm``.
    smoothing_mm: standard deviation in mm on the surface of a heat-kernel smoothing (see
    :func:`_heat`: resolution-independent, stays on the surface, boundaries without flux);
    ``mm_per_unit`` says how many mm a mesh unit is (1: the mesh is in mm).  Not with ``smoothing``.
    signed: return the signed value, positive where the surface is convex with respect to the
    face normals, negative where concave (a sphere with inward faces gives -1/r).

    Returns float64 (n,), finite everywhere.  The estimator, its failure modes and the repairs
    (reported by one :class:`CurvatureWarning`) are described in the module docstring.
    Raises ValueError for malformed input: shapes, non-integer faces, out-of-range indices.
    """
    smoothing, s_mm, mpu = _curvature_arguments(smoothing, smoothing_mm, mm_per_unit, measure)
    out, p = _run(_vertex_steps(*_validate(vertices, faces), smoothing, s_mm, mpu, signed, measure))
    _warn(p, "vertex_curvature")
    return out


def vertex_curvature_steps(vertices, faces, smoothing: int = 0, *, signed: bool = False, smoothing_mm=None,
                           mm_per_unit: float = 1.0, measure: str = "mean", notes: list | None = None):
    """:func:`vertex_curvature` in pieces, as :func:`principal_curvatures_steps`: a generator yielding
    ``(fraction, message)`` and returning the curvature per vertex; arguments checked at the call;
    ``notes`` as there."""
    smoothing, s_mm, mpu = _curvature_arguments(smoothing, smoothing_mm, mm_per_unit, measure)
    return _warned(_vertex_steps(*_validate(vertices, faces), smoothing, s_mm, mpu, signed, measure),
                   "vertex_curvature", notes)


def _vertex_steps(v, f, smoothing, s_mm, mpu, signed, measure):
    """The work of :func:`vertex_curvature` on validated input as (fraction, message) pieces; returns
    (curvature, the prepared mesh)."""
    if measure == "max":  # the principal curvature of largest magnitude
        pc, p = yield from _principal_steps(v, f, s_mm, mpu)
        out = pc.largest(signed)
        return np.where(np.isfinite(out), out, 0.0), p
    yield 0.0, "curvature: the mesh"
    p = yield from _within(_prepare_steps(v, f), 0.0, 0.4, "curvature: the mesh")
    out = np.zeros(p.n, dtype=np.float64)
    if p.n == 0:
        return out, p
    h = yield from _smoothed_mean_steps(p, smoothing, s_mm, mpu)
    _finish_repairs(p)
    with np.errstate(over="ignore"):
        h = np.ldexp(h, -p.exponent)
    if p.remap is not None:
        h = h[p.remap]
    if not signed:
        h = np.abs(h)
    bad = ~np.isfinite(h)
    if bad.any():  # overflow at extreme scales or slivers: last resort, keep the promise of finiteness
        p.repairs.append(f"{int(bad.sum())} non-finite results (overflow) set to 0")
        h[bad] = 0.0
    out[:] = h
    yield 1.0, "curvature"
    return out, p


def _curvature_arguments(smoothing, smoothing_mm, mm_per_unit, measure):
    """(iterations, smoothing in mm, mm per unit) checked; ValueError for what vertex_curvature refuses."""
    try:
        smoothing = operator.index(smoothing)
    except TypeError:
        raise ValueError(f"smoothing must be a non-negative integer, got {smoothing!r}") from None
    if smoothing < 0:
        raise ValueError(f"smoothing must be a non-negative integer, got {smoothing}")
    s_mm, mpu = _check_smoothing_mm(smoothing_mm, mm_per_unit)
    if smoothing and s_mm:
        raise ValueError("give smoothing (deprecated iterations) or smoothing_mm, not both")
    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
    if measure == "max" and smoothing:
        raise ValueError('measure="max" takes smoothing_mm, not iterations')
    return smoothing, s_mm, mpu


def _smoothed_mean(p, smoothing, s_mm, mpu):
    """The signed mean curvature of the prepared mesh ``p`` (scaled units), smoothed by ``smoothing``
    1-ring iterations (deprecated) or by a heat kernel of ``s_mm`` mm."""
    return _run(_smoothed_mean_steps(p, smoothing, s_mm, mpu))


def _smoothed_mean_steps(p, smoothing, s_mm, mpu):
    """:func:`_smoothed_mean` as (fraction, message) pieces from 0.4 to 1."""
    n, h, has_face, eu, ev = p.n, p.h, p.has_face, p.eu, p.ev
    if smoothing and len(eu):  # area-weighted 1-ring averages of the signed field
        w = np.where(has_face, p.a_mix, 0.0)
        den = w + np.bincount(eu, w[ev], n) + np.bincount(ev, w[eu], n)
        inv = np.where(den > 0.0, 1.0 / np.where(den > 0.0, den, 1.0), 0.0)
        for _ in range(smoothing):
            wh = w * h
            h = np.where(has_face, (wh + np.bincount(eu, wh[ev], n) + np.bincount(ev, wh[eu], n)) * inv, h)
    sigma = math.ldexp(s_mm / mpu, -p.exponent)  # a length on the surface, in the scaled units
    if sigma > 0.0:
        del _UNCONVERGED[:]
        edges = _smoothing_weights(p)
        if len(edges[0]):
            message = f"curvature: smoothing over {s_mm:g} mm"
            yield 0.42, message
            h = yield from _within(_heat_steps(p.density, _HeatSystem(p, edges, sigma)), 0.42, 0.98, message)
        else:
            h = p.density
        _note_unconverged(p)
    return h


# ---------------------------------------------------------------------------------------------
# the doubled-angle encoding (what a bake stores, what a shader decodes)
# ---------------------------------------------------------------------------------------------


def encode_direction(pc: PrincipalCurvatures, tangent, bitangent) -> np.ndarray:
    """(n, 3) float64: (H, a_x, a_y) with H = (k1 + k2) / 2 and a = (k1 - k2) / 2 (cos 2 psi,
    sin 2 psi), psi the angle of d1 from ``tangent`` in the plane of (``tangent``, ``bitangent``)
    (both (n, 3), e.g. a MikkTSpace frame; d1 is projected onto their plane).

    d1 and -d1 give the same value (psi and psi + pi double to the same angle), so the encoding
    has no sign to lose; it is linear in what the shader needs (:func:`decode_direction`), so a
    bilinearly filtered texel is the filtered curvature; where directions disagree (umbilics,
    a texel straddling them) |a| goes to 0 and k(phi) to H, the isotropic value.  Units: those of
    the curvatures (the bake stores 1/mm)."""
    t = np.asarray(tangent, dtype=np.float64)
    b = np.asarray(bitangent, dtype=np.float64)
    c = (pc.d1 * t).sum(1)
    s = (pc.d1 * b).sum(1)
    r2 = c * c + s * s
    ok = r2 > 0.0
    safe = np.where(ok, r2, 1.0)
    cos2 = np.where(ok, (c * c - s * s) / safe, 0.0)
    sin2 = np.where(ok, 2.0 * c * s / safe, 0.0)
    a = pc.anisotropy
    return np.stack([pc.mean, a * cos2, a * sin2], axis=1)


#: Below this squared length of the light's tangent-plane projection (|L_t| < 1e-3, N.L > 0.9999995)
#: its direction fades out (rounding decides it there): k(phi) goes continuously to H.
LIGHT_TANGENT_EPS = 1e-6


def light_doubled_angle(light_tangent, eps: float = LIGHT_TANGENT_EPS) -> np.ndarray:
    """(cos 2 phi_L, sin 2 phi_L) of a light's tangent-space projection (..., 2) = (L.T, L.B):
    (x^2 - y^2, 2 x y) / max(x^2 + y^2, eps), so it fades continuously to (0, 0) as the
    projection vanishes (a light along the normal: k(phi) is then H).  In a shader: two
    multiplies, a subtract, a max and a divide."""
    lt = np.asarray(light_tangent, dtype=np.float64)
    x, y = lt[..., 0], lt[..., 1]
    r2 = np.maximum(x * x + y * y, eps)
    return np.stack([(x * x - y * y) / r2, 2.0 * x * y / r2], axis=-1)


def decode_direction(encoded, light_tangent) -> np.ndarray:
    """Normal curvature towards the light: k = H + a . (cos 2 phi_L, sin 2 phi_L)
    (= k1 cos^2 phi + k2 sin^2 phi, phi = phi_L - psi).  ``encoded`` (..., 3) from
    :func:`encode_direction`, ``light_tangent`` (..., 2) the light's (L.T, L.B).  In a shader:
    one texture read (RGB), the two dot products L.T, L.B, and about 8 math operations."""
    e = np.asarray(encoded, dtype=np.float64)
    d = light_doubled_angle(light_tangent)
    return e[..., 0] + e[..., 1] * d[..., 0] + e[..., 2] * d[..., 1]


def principal_from_encoded(encoded) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k1, k2, psi) back from (H, a_x, a_y): psi in (-pi/2, pi/2], 0 where a = 0."""
    e = np.asarray(encoded, dtype=np.float64)
    a = np.hypot(e[..., 1], e[..., 2])
    return e[..., 0] + a, e[..., 0] - a, 0.5 * np.arctan2(e[..., 2], e[..., 1])


SADDLE_RULES = ("clamp", "abs")


def lut_curvature(k, rule: str = "clamp") -> np.ndarray:
    """The LUT row for a signed (directional) curvature: the LUT has convex rows only.
    ``"clamp"``: max(k, 0), a concave or saddle direction reads the flat row saturate(N.L);
    ``"abs"``: |k|, a concave direction reads the convex row of the same radius (the ring integral
    with chord distances is symmetric in the sign of the curvature)."""
    k = np.asarray(k, dtype=np.float64)
    if rule == "clamp":
        return np.maximum(k, 0.0)
    if rule == "abs":
        return np.abs(k)
    raise ValueError(f"rule must be one of {SADDLE_RULES}, got {rule!r}")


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
