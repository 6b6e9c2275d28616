"""Small test meshes in pure numpy: UV sphere, icosphere, torus and plane.

Every function returns ``(vertices, faces)``: ``vertices`` float64 (n, 3), ``faces`` int64 (m, 3)
triangles wound counter-clockwise seen from outside (right-hand rule), so the face normals
``(v1 - v0) x (v2 - v0)`` point outward for closed surfaces and along +z for the plane.  The meshes
are welded (no duplicate vertices, no seams), built without Python loops over vertices or faces,
and used by the curvature and thickness tests and benchmarks (``evaluation.bench_core``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["icosphere", "plane", "torus", "uv_sphere"]


def _grid_quads(rows: int, cols: int, wrap_cols: bool) -> np.ndarray:
    """Quads (a, b, c, d) of a rows x cols vertex grid (index = row * cols + col), each split into
    two triangles (a, b, c) and (a, c, d); columns wrap around when ``wrap_cols``."""
    r = np.arange(rows - 1)[:, None]
    c = np.arange(cols if wrap_cols else cols - 1)[None, :]
    c1 = (c + 1) % cols
    a = (r * cols + c).ravel()
    b = (r * cols + c1).ravel()
    cc = ((r + 1) * cols + c1).ravel()
    d = ((r + 1) * cols + c).ravel()
    return np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)])


def uv_sphere(radius: float = 1.0, segments: int = 32, rings: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere centred at the origin: ``segments`` vertices around each of the ``rings - 1``
    parallels plus the two poles, so ``2 + segments * (rings - 1)`` vertices and
    ``2 * segments * (rings - 1)`` triangles (triangle fans at the poles, split quads between)."""
    if segments < 3 or rings < 2:
        raise ValueError("uv_sphere needs segments >= 3 and rings >= 2")
    theta = np.pi * np.arange(1, rings) / rings  # polar angle of the parallels, north to south
    phi = 2.0 * np.pi * np.arange(segments) / segments
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring_pts = np.stack(
        [st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], np.broadcast_to(ct, (rings - 1, segments))], -1
    ).reshape(-1, 3)
    verts = np.concatenate([[[0.0, 0.0, 1.0]], ring_pts, [[0.0, 0.0, -1.0]]]) * float(radius)
    n_ring = segments * (rings - 1)
    # Rings run north to south, phi counter-clockwise seen from +z: (a, b, c) of _grid_quads
    # would face inward, so swap b and d (reverse winding).
    grid = _grid_quads(rings - 1, segments, wrap_cols=True)[:, ::-1] + 1
    j = np.arange(segments)
    j1 = (j + 1) % segments
    north = np.stack([np.zeros(segments, dtype=np.int64), 1 + j, 1 + j1], 1)
    south_start = 1 + (rings - 2) * segments
    south = np.stack([np.full(segments, n_ring + 1), south_start + j1, south_start + j], 1)
    faces = np.concatenate([north, grid, south]).astype(np.int64)
    return verts, faces


_ICO_FACES = np.array(
    [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ],
    dtype=np.int64,
)


def icosphere(radius: float = 1.0, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Icosahedron subdivided ``subdivisions`` times (each triangle into four at its edge
    midpoints, new vertices projected onto the sphere): ``20 * 4**subdivisions`` triangles,
    ``10 * 4**subdivisions + 2`` vertices (12 of valence 5, the rest valence 6)."""
    if subdivisions < 0:
        raise ValueError("icosphere needs subdivisions >= 0")
    t = (1.0 + 5.0**0.5) / 2.0
    verts = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=np.float64,
    )
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    faces = _ICO_FACES.copy()
    for _ in range(subdivisions):  # loop over subdivision levels only
        n = len(verts)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3m, 2)
        key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
        uniq, inv = np.unique(key, return_inverse=True)
        mids = verts[uniq // n] + verts[uniq % n]
        mids /= np.linalg.norm(mids, axis=1, keepdims=True)
        verts = np.concatenate([verts, mids])
        m = len(faces)
        m01, m12, m20 = (n + inv[:m], n + inv[m : 2 * m], n + inv[2 * m :])
        a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
        faces = np.concatenate(
            [
                np.stack([a, m01, m20], 1),
                np.stack([b, m12, m01], 1),
                np.stack([c, m20, m12], 1),
                np.stack([m01, m12, m20], 1),
            ]
        )
    return verts * float(radius), faces.astype(np.int64)


def torus(
    R: float = 1.0, a: float = 0.25, n_major: int = 48, n_minor: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Torus around the z axis: major radius ``R``, tube radius ``a``; vertex (i, j) at
    u = 2 pi i / n_major, v = 2 pi j / n_minor is ((R + a cos v) cos u, (R + a cos v) sin u, a sin v),
    so v = 0 is the outer equator and v = pi the inner one.  ``2 * n_major * n_minor`` triangles.
    Its mean curvature with the outward normal is (R + 2a cos v) / (2a (R + a cos v))."""
    if n_major < 3 or n_minor < 3:
        raise ValueError("torus needs n_major >= 3 and n_minor >= 3")
    u = 2.0 * np.pi * np.arange(n_major) / n_major
    v = 2.0 * np.pi * np.arange(n_minor) / n_minor
    uu, vv = np.meshgrid(u, v, indexing="ij")
    rho = R + a * np.cos(vv)
    verts = np.stack([rho * np.cos(uu), rho * np.sin(uu), a * np.sin(vv)], -1).reshape(-1, 3)
    # Grid rows = u (wrapping too), columns = v; build with row wrap by appending row 0's indices.
    r = np.arange(n_major)[:, None]
    c = np.arange(n_minor)[None, :]
    r1, c1 = (r + 1) % n_major, (c + 1) % n_minor
    p00 = (r * n_minor + c).ravel()
    p10 = (r1 * n_minor + c).ravel()
    p11 = (r1 * n_minor + c1).ravel()
    p01 = (r * n_minor + c1).ravel()
    # d/du x d/dv points outward, so (p00, p10, p11) is counter-clockwise seen from outside.
    faces = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    return verts, faces.astype(np.int64)


def plane(size: float = 1.0, n: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Square ``size`` x ``size`` in the z = 0 plane centred at the origin, ``n`` x ``n`` quads each
    split into two triangles (normals +z); its border is a boundary."""
    if n < 1:
        raise ValueError("plane needs n >= 1")
    s = np.linspace(-0.5 * size, 0.5 * size, n + 1)
    yy, xx = np.meshgrid(s, s, indexing="ij")
    verts = np.stack([xx, yy, np.zeros_like(xx)], -1).reshape(-1, 3)
    faces = _grid_quads(n + 1, n + 1, wrap_cols=False)
    return verts, faces.astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Added for the curvature study (evaluation.curvature_study): a cylinder, an ellipsoid,
# a saddle patch on a triangular lattice, and Catmull-Clark subdivision.
# ---------------------------------------------------------------------------------------------

__all__ += ["bumpy_sphere", "catmull_clark", "cylinder", "ellipsoid", "lattice_patch", "saddle", "weld"]


def cylinder(radius: float = 1.0, length: float = 4.0, segments: int = 64,
             rings: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Open tube of ``radius`` around the z axis, z from -length/2 to length/2, on a near-equilateral
    triangular lattice: ``segments`` vertices around each ring, ring k turned by half a step
    more than ring k - 1 (a sheared lattice, so every triangle has one edge along a ring), rings
    spaced sqrt(3)/2 of the chord between neighbours (``rings`` rings when given instead).
    Faces wound outward; the two end rings are boundaries.  k1 = 1/radius around the axis, k2 = 0."""
    if segments < 3:
        raise ValueError("cylinder needs segments >= 3")
    step = 2.0 * np.pi / segments
    if rings is None:
        chord = 2.0 * radius * np.sin(0.5 * step)
        rings = max(2, int(round(length / (chord * np.sqrt(3.0) / 2.0))) + 1)
    if rings < 2:
        raise ValueError("cylinder needs rings >= 2")
    j = np.arange(rings)[:, None]
    i = np.arange(segments)[None, :]
    ang = step * (i + 0.5 * j)
    z = np.broadcast_to(-0.5 * length + length * j / (rings - 1), ang.shape)
    verts = np.stack([radius * np.cos(ang), radius * np.sin(ang), z], -1).reshape(-1, 3)
    jj, ii = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = (jj * segments + ii).ravel()
    b = (jj * segments + (ii + 1) % segments).ravel()
    c = ((jj + 1) * segments + (ii + 1) % segments).ravel()
    d = ((jj + 1) * segments + ii).ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([b, c, d], 1)])
    return verts, faces.astype(np.int64)


def _unique_edges(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    key = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
    return key // n, key % n


def _neighbour_mean(v: np.ndarray, eu: np.ndarray, ev: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    n = len(v)
    s = np.stack([np.bincount(eu, v[ev, c], n) + np.bincount(ev, v[eu, c], n) for c in range(3)], 1)
    return s / cnt[:, None]


def ellipsoid(a: float = 3.0, b: float = 1.5, c: float = 0.8, subdivisions: int = 4,
              relax: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid x^2/a^2 + y^2/b^2 + z^2/c^2 = 1: an icosphere scaled to the semi-axes, then
    ``relax`` steps of tangential Laplacian relaxation (each vertex moves half-way to its
    neighbours' mean, within the tangent plane, and back onto the surface by radial scaling),
    which evens out the edge lengths the scaling stretched.  Vertices lie on the ellipsoid to
    rounding; faces wound outward."""
    v, f = icosphere(1.0, subdivisions)
    axes = np.array([a, b, c], dtype=np.float64)
    v = v * axes

    def onto(p):
        return p / np.sqrt(((p / axes) ** 2).sum(1))[:, None]

    eu, ev = _unique_edges(f, len(v))
    cnt = np.maximum(np.bincount(eu, minlength=len(v)) + np.bincount(ev, minlength=len(v)), 1)
    for _ in range(int(relax)):
        g = v / axes**2
        nrm = g / np.linalg.norm(g, axis=1, keepdims=True)
        d = _neighbour_mean(v, eu, ev, cnt) - v
        d -= (d * nrm).sum(1)[:, None] * nrm
        v = onto(v + 0.5 * d)
    return v, f


def lattice_patch(half_width: float = 1.0, spacing: float = 0.1, height=None) -> tuple[np.ndarray, np.ndarray]:
    """Square patch |x|, |y| <= ~half_width of a triangular lattice (rows sqrt(3)/2 spacing apart,
    odd rows shifted by half a step: equilateral triangles in the plane), lifted to
    z = height(x, y) when given (a callable on arrays).  Faces wound with normals towards +z;
    the border is a boundary."""
    if not spacing > 0 or not half_width > spacing:
        raise ValueError("lattice_patch needs 0 < spacing < half_width")
    dy = spacing * np.sqrt(3.0) / 2.0
    ny = int(np.floor(2 * half_width / dy)) + 1
    nx = int(np.floor(2 * half_width / spacing))  # columns per row (odd rows shifted +1/2)
    j = np.arange(ny)[:, None]
    i = np.arange(nx)[None, :]
    x = -half_width + spacing * (i + 0.5 * (j % 2)) + 0.25 * spacing
    y = np.broadcast_to(-0.5 * (ny - 1) * dy + dy * j, x.shape)
    z = np.zeros_like(x) if height is None else np.asarray(height(x, y), dtype=np.float64)
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    jj, ii = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    idx = lambda r, q: (r * nx + q).ravel()  # noqa: E731
    even = (jj % 2 == 0).ravel()
    a, b = idx(jj, ii), idx(jj, ii + 1)
    d, c = idx(jj + 1, ii), idx(jj + 1, ii + 1)
    # even row: the row above is shifted right: (a, b, d), (b, c, d); odd row: (a, c, d), (a, b, c).
    t1 = np.where(even[:, None], np.stack([a, b, d], 1), np.stack([a, c, d], 1))
    t2 = np.where(even[:, None], np.stack([b, c, d], 1), np.stack([a, b, c], 1))
    return verts, np.concatenate([t1, t2]).astype(np.int64)


def saddle(R: float = 1.0, half_width: float = 2.0, spacing: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The saddle z = (x^2 - y^2) / (2R) over a square lattice patch (:func:`lattice_patch`), normals
    towards +z.  At the origin k = +1/R along y (bending away from the normal: convex) and
    -1/R along x."""
    return lattice_patch(half_width, spacing, lambda x, y: (x * x - y * y) / (2.0 * R))


def weld(vertices, faces, decimals: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at the same position (rounded to ``decimals`` when given): the welded
    (vertices, faces) and keep the faces' shape."""
    v = np.asarray(vertices, dtype=np.float64)
    key = v if decimals is None else np.round(v, decimals)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return v[first], inv.reshape(-1)[np.asarray(faces, dtype=np.int64)]


def catmull_clark(vertices, faces, levels: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Catmull-Clark subdivision, ``levels`` times, of a mesh of triangles (m, 3) or quads (m, 4)
    (one kind per call); returns quads (m', 4) wound as the input.

    New points: a face point per face (its centroid); an edge point per edge, the mean of its two
    ends and its two faces' points (the midpoint on boundary and non-manifold edges); each old
    vertex moves to (Q + 2R + (n - 3) P) / n (Q the mean of its faces' points, R of its edges'
    midpoints, n its valence), a boundary vertex with two boundary edges to (6P + a + b) / 8
    (a, b its boundary neighbours: the boundary is a cubic B-spline), any other vertex on a
    boundary or non-manifold edge stays.  Face i's corner k becomes the quad (vertex k, edge
    point of edge k -> k+1, face point, edge point of edge k-1 -> k).  Plain Catmull-Clark: the
    vertices are not pushed to the limit surface (Blender's modifier does that by default)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"faces must have shape (m, 3) or (m, 4), got {f.shape}")
    for _ in range(int(levels)):
        n = len(v)
        m, k = f.shape
        fp = v[f].mean(axis=1)
        a, b = f, np.roll(f, -1, axis=1)
        key = (np.minimum(a, b) * n + np.maximum(a, b)).ravel()
        uniq, inv = np.unique(key, return_inverse=True)
        inv = inv.reshape(m, k)
        n_e = len(uniq)
        eu, ev = uniq // n, uniq % n
        face_of = np.repeat(np.arange(m), k)
        flat = inv.ravel()
        cnt = np.bincount(flat, minlength=n_e)
        fsum = np.stack([np.bincount(flat, fp[face_of, c], n_e) for c in range(3)], 1)
        mid = 0.5 * (v[eu] + v[ev])
        smooth_edge = cnt == 2
        ep = np.where(smooth_edge[:, None], (v[eu] + v[ev] + fsum) / 4.0, mid)
        # vertex points
        val = np.bincount(eu, minlength=n) + np.bincount(ev, minlength=n)
        nf = np.bincount(f.ravel(), minlength=n)
        q = np.stack([np.bincount(f.ravel(), np.repeat(fp[:, c], k), n) for c in range(3)], 1)
        r = np.stack([np.bincount(eu, mid[:, c], n) + np.bincount(ev, mid[:, c], n) for c in range(3)], 1)
        rough = ~smooth_edge
        n_rough = np.bincount(eu[rough], minlength=n) + np.bincount(ev[rough], minlength=n)
        bnd = cnt == 1
        nb = np.stack([np.bincount(eu[bnd], v[ev[bnd], c], n) + np.bincount(ev[bnd], v[eu[bnd], c], n)
                       for c in range(3)], 1)
        nbnd = np.bincount(eu[bnd], minlength=n) + np.bincount(ev[bnd], minlength=n)
        vp = v.copy()
        interior = (n_rough == 0) & (nf > 0) & (val >= 3)
        vi = np.flatnonzero(interior)
        nv = val[vi].astype(np.float64)[:, None]
        vp[vi] = (q[vi] / nf[vi, None] + 2.0 * r[vi] / nv + (nv - 3.0) * v[vi]) / nv
        crease = (n_rough == 2) & (nbnd == 2)
        vp[crease] = (6.0 * v[crease] + nb[crease]) / 8.0
        v = np.concatenate([vp, ep, fp])
        quads = [np.stack([f[:, i], n + inv[:, i], n + n_e + np.arange(m), n + inv[:, (i - 1) % k]], 1)
                 for i in range(k)]
        f = np.concatenate(quads)
    return v, f


def bumpy_sphere(radius: float = 20.0, subdivisions: int = 4, amplitude: float = 0.04, frequency: float = 5.0,
                 waves: int = 8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere whose radius is modulated by ``waves`` plane waves of random directions and phases:
    r(p) = radius (1 + amplitude / sqrt(waves) sum_i sin(frequency k_i . p + phase_i)), p the unit
    direction (bumps about 2 pi radius / frequency across).  Deterministic for a ``seed``; faces
    wound outward.  A smooth surface with convex, concave and saddle regions, for resolution tests."""
    v, f = icosphere(1.0, subdivisions)
    rng = np.random.default_rng(seed)
    k = rng.standard_normal((waves, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2.0 * np.pi, waves)
    r = 1.0 + amplitude / np.sqrt(waves) * np.sin(frequency * (v @ k.T) + phase).sum(axis=1)
    return v * (radius * r)[:, None], f
