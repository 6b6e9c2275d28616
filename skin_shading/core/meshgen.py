"""Small test meshes in pure numpy: UV sphere, icosphere, torus and plane.

Every function returns ``(vertices, faces)``: ``vertices`` float64 (n, 3), ``faces`` int64 (m, 3)
triangles wound counter-clockwise seen from outside (right-hand rule), so the face normals
``(v1 - v0) x (v2 - v0)`` point outward for closed surfaces and along +z for the plane.  The meshes
are welded (no duplicate vertices, no seams), built without Python loops over vertices or faces,
and used by the curvature tests and benchmark (``skin_shading.core.curvature``).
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
