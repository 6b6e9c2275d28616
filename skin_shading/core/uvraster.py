"""Rasterising a triangle mesh into its UV layout (numpy only, no bpy).

Conventions (Blender's): an image is an array (H, W, ...) whose row 0 is the
BOTTOM row; UV (0, 0) is the bottom-left corner of the texture and texel
(column i, row j) has its centre at UV ((i + 0.5) / W, (j + 0.5) / H).  Sizes
are given as ``(W, H)``.

UVs are indexed per face corner, as Blender stores them per loop: the caller
passes a deduplicated UV array ``uv`` (k, 2) and per-face indices ``faces``
(m, 3) into it (``numpy.unique(loop_uvs, axis=0, return_inverse=True)`` gives
both).  Two faces that share a UV index are connected in the layout; two faces
that share a 3-D vertex but not its UV index are on different sides of a seam.

Coverage rule.  A texel belongs to a triangle when its centre is inside it.  A
centre exactly on an edge or a vertex is decided by a fixed tie-break (the
centre is treated as moved by an infinitesimal step towards +u, then a
smaller one towards +v: left and bottom edges are inside, Direct3D's "top-left"
rule seen with v pointing up), so a
centre on an edge shared by two triangles, or on a vertex shared by a fan, is
counted exactly once, never twice and never zero times.  Edge functions are
evaluated from the edge's endpoints in a canonical order, so the two
triangles on either side of an edge get exactly opposite values: the rule
holds in floating point, not only on paper.  Mirrored (clockwise) UV
triangles are rasterised like the others.  Triangles with zero or non-finite
UV area cover nothing.  The corners are first rounded to float32 texel
coordinates (at most 2.4e-4 texel at 4096, 4.9e-4 at 8192) and the edge
tests run in float32; the rule above holds exactly for the rounded corners.

Cost.  Triangles are grouped by the size of their texel bounding box (powers
of two per axis) and each group is tested in numpy chunks of about 2^19
candidate texels; large triangles are split into row bands.  The work is
proportional to the sum of the rounded bounding-box areas (about 2-4 times
the covered area), with a few numpy calls per chunk: 20,000 triangles
covering 92 % of the texture take about 0.18 s at 1024^2 and 0.65 s at
2048^2 on a 2-core machine (:func:`bench`); the scanned head subdivided to
1.7M triangles, 2.8 s at 4096^2 (CPU time) with a peak of 612 MiB above
the start.  Memory: the hits are 8 bytes each (texel, face); barycentrics
are computed afterwards for the texels only, and every pass over the hits
goes in pieces (a step each), so no image-sized temporary is made per pass.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .steps import run as _run

__all__ = [
    "Raster",
    "bench",
    "dilate",
    "has_overlaps",
    "island_map",
    "overlap_fraction",
    "rasterize",
    "rasterize_steps",
    "texel_density_mm",
    "uv_islands",
]

#: Candidate texels tested per numpy chunk (bounds temporary memory to ~50 MB).
_CHUNK_TEXELS = 1 << 19
#: E >= 0 is written as E > -_TINY: the smallest subnormal, so -0.0 passes and any negative fails.
_TINY = float(np.nextafter(0.0, 1.0))
_TINY32 = np.nextafter(np.float32(0.0), np.float32(1.0))


@dataclass
class Raster:
    """The result of :func:`rasterize`.

    ``face`` (H, W) int32: index of the face covering the texel centre, -1 where none does (where
    several faces overlap, the highest face index wins, as if faces were drawn in order).
    ``bary`` (H, W, 3) float32: barycentric weights of that face's three corners (``faces[f, 0..2]``),
    zero where uncovered; they sum to 1.  ``mask`` (H, W) bool: covered.  ``count`` (H, W) int32:
    how many faces cover the texel centre (0, 1, or more where the layout overlaps).
    ``values`` (H, W, C) float32 or None: the ``values`` given to :func:`rasterize`, interpolated.
    ``bary`` is None for a raster made with ``barycentrics=False`` (coverage only).
    ``faces`` (m, 3) int64 and ``size`` (W, H) are kept for :meth:`sample`.
    """

    face: np.ndarray
    bary: np.ndarray
    mask: np.ndarray
    count: np.ndarray
    faces: np.ndarray
    size: tuple[int, int]
    values: np.ndarray | None = None

    def sample(self, per_vertex_values, fill=0.0) -> np.ndarray:
        """Interpolate per-UV-vertex values (k,) or (k, C) at every covered texel centre.

        Uses the stored barycentrics, so no second rasterisation.  Returns float32 (H, W) or
        (H, W, C); uncovered texels get ``fill``.
        """
        return self.sample_many([per_vertex_values], fill)[0]

    def sample_many(self, arrays, fill=0.0) -> list:
        """:meth:`sample` of each per-UV-vertex array in ``arrays``, the texels' corners and
        barycentrics gathered once for all of them."""
        return _run(self.sample_many_steps(arrays, fill))

    def sample_many_steps(self, arrays, fill=0.0):
        """:meth:`sample_many` as a generator yielding the fraction of the texels done after each band of
        about ``_CHUNK_TEXELS`` (a 4096^2 tile of several maps takes seconds); returns the list."""
        if self.bary is None:
            raise ValueError("this raster holds no barycentrics (made with barycentrics=False)")
        n_uv = int(self.faces.max()) + 1 if self.faces.size else 0
        columns, scalars = [], []
        for values in arrays:
            vals = np.asarray(values, dtype=np.float64)
            scalars.append(vals.ndim == 1)
            vals = vals[:, None] if vals.ndim == 1 else vals
            if vals.ndim != 2:
                raise ValueError(f"per-vertex values must be (k,) or (k, C), got shape {vals.shape}")
            if vals.shape[0] < n_uv:
                raise ValueError(f"need values for {n_uv} UV vertices, got {vals.shape[0]}")
            columns.append(vals)
        h, w = self.mask.shape
        outs = [np.full((h, w, vals.shape[1]), fill, dtype=np.float32) for vals in columns]
        flat_outs = [out.reshape(-1, out.shape[-1]) for out in outs]
        face, bary_img, mask = self.face.reshape(-1), self.bary.reshape(-1, 3), self.mask.reshape(-1)
        # Row bands of about _CHUNK_TEXELS texels: the temporaries stay small at 8192^2.
        step = max(_CHUNK_TEXELS, w)
        for start in range(0, h * w, step):
            idx = start + np.flatnonzero(mask[start:start + step])
            if idx.size:
                corners = self.faces[face[idx]]
                bary = bary_img[idx].astype(np.float64)
                for vals, flat_out in zip(columns, flat_outs):
                    flat_out[idx] = np.einsum("nk,nkc->nc", bary, vals[corners])
            yield min(start + step, h * w) / (h * w)
        return [out[..., 0] if scalar else out for out, scalar in zip(outs, scalars)]


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"size must be (W, H), got {size!r}") from exc
    if w < 1 or h < 1:
        raise ValueError(f"size must be at least 1 x 1 texels, got {w} x {h}")
    return w, h


def _check_mesh(uv, faces):
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (k, 2), got shape {uv.shape}")
    faces = np.asarray(faces)
    if faces.size == 0:
        faces = faces.reshape(0, 3)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (m, 3) triangle indices, got shape {faces.shape}")
    if faces.size and not np.issubdtype(faces.dtype, np.integer):
        raise ValueError("faces must hold integer indices")
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(uv)):
        raise ValueError(f"face indices must lie in [0, {len(uv)}), got [{faces.min()}, {faces.max()}]")
    return uv, faces


def _next_pow2(n):
    return np.left_shift(1, np.ceil(np.log2(np.maximum(n, 1))).astype(np.int64))


def _hits(uv, faces, w, h):
    """Every (texel, face) pair whose texel centre is inside the face, under the fill rule.

    Returns flat texel indices and face indices (int32, or int64 past 2^31).
    """
    return _run(_hits_steps(uv, faces, w, h))


def _texel_coords(uv, w, h):
    """UV vertices in texel-centre coordinates (texel (i, j) at the integer point (i, j)), rounded to float32
    once per vertex: the edge tests run in float32 (half the memory traffic of float64), and every triangle
    sees the same rounded corners, so shared edges stay exact."""
    px = (uv[:, 0] * w - 0.5).astype(np.float32).astype(np.float64)
    py = (uv[:, 1] * h - 0.5).astype(np.float32).astype(np.float64)
    return px, py




#: Hits per step when they are counted and scattered into the images.
_HITS_PIECE = 1 << 23
#: A rasteriser step ends at the first chunk boundary after this many seconds.
_STEP_SECONDS = 0.3


def _hits_steps(uv, faces, w, h):
    """:func:`_hits` as a generator: yields (fraction of the candidate texels tested, message) at chunk
    boundaries, at most every ``_STEP_SECONDS``; returns what :func:`_hits` returns."""
    m = len(faces)
    # Compact indices: at 4096^2 and 1.7M triangles the hits are 15M rows, kept until the end.
    pix_type = np.int32 if w * h < 2**31 else np.int64
    face_type = np.int32 if m < 2**31 else np.int64
    empty = (np.zeros(0, pix_type), np.zeros(0, face_type))
    if m == 0:
        return empty
    px, py = _texel_coords(uv, w, h)
    x = px[faces]
    y = py[faces]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    ok = np.isfinite(area2) & (area2 != 0)
    # Orient every triangle counter-clockwise: swap corners 1 and 2 of the clockwise ones.
    order = np.tile(np.arange(3), (m, 1))
    order[area2 < 0] = (0, 2, 1)
    x = np.take_along_axis(x, order, 1)
    y = np.take_along_axis(y, order, 1)
    with np.errstate(invalid="ignore"):
        x0 = np.ceil(x.min(1))
        x1 = np.floor(x.max(1))
        y0 = np.ceil(y.min(1))
        y1 = np.floor(y.max(1))
    ok &= (x1 >= 0) & (y1 >= 0) & (x0 <= w - 1) & (y0 <= h - 1)
    tri = np.flatnonzero(ok)
    del ok, area2
    if tri.size == 0:
        return empty
    yield 0.0, "rasterising: the triangles' boxes"
    x0 = np.clip(x0[tri], 0, w - 1).astype(np.int64)
    x1 = np.clip(x1[tri], 0, w - 1).astype(np.int64)
    y0 = np.clip(y0[tri], 0, h - 1).astype(np.int64)
    y1 = np.clip(y1[tri], 0, h - 1).astype(np.int64)
    x, y = x[tri], y[tri]
    del order
    bw = x1 - x0 + 1
    bh = y1 - y0 + 1
    del x1, y1
    keep = (bw > 0) & (bh > 0)
    tri, x0, y0, bw, bh, x, y = (a[keep] for a in (tri, x0, y0, bw, bh, x, y))
    if tri.size == 0:
        return empty

    # Edges k = corner k -> corner k+1, this triangle's direction (dx, dy), and the canonical endpoint
    # (lexicographically smaller in (x, y)) the edge function is measured from.  The two triangles of an
    # edge have exactly opposite directions and the same canonical endpoint, so the same edge function
    # up to its (exact) sign.  Factors kept in float32 (exact for the rounded corners; the products and
    # differences are the same float32 operations in both triangles); the float64 temporaries are
    # dropped as they go (1.7M triangles: 41 MB each).
    bx, by = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    swap = (bx < x) | ((bx == x) & (by < y))
    cax32 = np.where(swap, bx, x).astype(np.float32)
    cay32 = np.where(swap, by, y).astype(np.float32)
    del swap
    dx, dy = bx - x, by - y
    del bx, by, x, y
    owner = (dy < 0) | ((dy == 0) & (dx > 0))
    thresh = np.where(owner, -_TINY32, np.float32(0.0)).astype(np.float32)
    del owner
    row_k = dx.astype(np.float32)
    col_k = dy.astype(np.float32)
    del dx, dy

    yield 0.0, "rasterising: the tasks"
    # Tasks: (triangle, band origin, band size); large boxes are cut into row bands.
    # Boxes grouped by size: exact sizes up to 16 texels (most triangles of a dense mesh: padding a
    # 5-texel box to 8 would test 60 % more texels), powers of two above (fewer groups).
    cw = np.where(bw <= 16, bw, _next_pow2(bw))
    max_rows = np.maximum(_CHUNK_TEXELS // cw, 1)
    n_bands = -(-bh // max_rows)
    t_idx = np.repeat(np.arange(tri.size), n_bands)
    band = np.arange(t_idx.size) - np.repeat(np.cumsum(n_bands) - n_bands, n_bands)
    band_rows = max_rows[t_idx]
    t_y0 = y0[t_idx] + band * band_rows
    t_bh = np.minimum(bh[t_idx] - band * band_rows, band_rows)
    t_cw = cw[t_idx]
    t_ch = np.where(t_bh <= 16, t_bh, _next_pow2(t_bh))
    key = t_cw * (1 << 32) + t_ch
    sort = np.argsort(key, kind="stable")
    t_idx, t_y0, t_bh, t_cw, t_ch, key = (a[sort] for a in (t_idx, t_y0, t_bh, t_cw, t_ch, key))
    del cw, max_rows, n_bands, band, band_rows, sort, bw, bh
    yield 0.0, "rasterising"
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], key.size]

    out_pix, out_face = [], []
    work = np.cumsum(t_cw * t_ch)  # candidate texels tested once a task is done
    last = time.perf_counter()
    for s, e in zip(starts, ends):
        ccw, cch = int(t_cw[s]), int(t_ch[s])
        per = max(_CHUNK_TEXELS // (ccw * cch), 1)
        for c0 in range(s, e, per):
            if time.perf_counter() - last > _STEP_SECONDS:
                yield float(work[c0 - 1] / work[-1]) if c0 else 0.0, "rasterising"
                last = time.perf_counter()
            c1 = min(c0 + per, e)
            ti = t_idx[c0:c1]
            gx = x0[ti][:, None] + np.arange(ccw)[None, :]  # (n, cw) absolute texel columns
            gy = t_y0[c0:c1][:, None] + np.arange(cch)[None, :]  # (n, ch) absolute texel rows
            inside = (gx < w)[:, None, :] & (np.arange(cch)[None, :] < t_bh[c0:c1][:, None])[:, :, None]
            inside &= (gy < h)[:, :, None]
            gxf = gx.astype(np.float32)
            gyf = gy.astype(np.float32)
            for k in range(3):
                # Canonical E = ddx * (py - ay) - ddy * (px - ax), as a difference of a row term and a
                # column term, identical in the two triangles of an edge up to the (exact) sign.
                row_term = row_k[ti, k][:, None] * (gyf - cay32[ti, k][:, None])
                col_term = col_k[ti, k][:, None] * (gxf - cax32[ti, k][:, None])
                ek = row_term[:, :, None] - col_term[:, None, :]
                inside &= ek > thresh[ti, k][:, None, None]
            flat = np.flatnonzero(inside)
            if flat.size == 0:
                continue
            n_i, rem = np.divmod(flat, cch * ccw)
            r_i, c_i = np.divmod(rem, ccw)
            out_pix.append(((t_y0[c0:c1][n_i] + r_i) * w + x0[ti[n_i]] + c_i).astype(pix_type))
            out_face.append(tri[ti[n_i]].astype(face_type))
    # The tasks' arrays (about 200 bytes a triangle) go before the hits are joined.
    del t_idx, t_y0, t_bh, t_cw, t_ch, key, work, x0, y0, tri, row_k, col_k, cay32, cax32, thresh
    if not out_pix:
        return empty
    return _joined(out_pix), _joined(out_face)


def _joined(parts: list) -> np.ndarray:
    """np.concatenate(parts), emptying ``parts`` as it goes (the pieces and the whole are not all held)."""
    out = np.empty((sum(len(p) for p in parts),) + parts[0].shape[1:], dtype=parts[0].dtype)
    at = 0
    parts.reverse()
    while parts:
        piece = parts.pop()
        out[at:at + len(piece)] = piece
        at += len(piece)
    return out


def _barycentrics_steps(uv, faces, face_img, mask, w, h):
    """(w h, 3) float32 barycentrics of every covered texel centre in its face (``face_img``), the corners in
    the face's own order, computed in float64 from :func:`_texel_coords`; row bands of about
    ``_CHUNK_TEXELS`` texels, a step every ``_STEP_SECONDS``."""
    px, py = _texel_coords(uv, w, h)
    bary_img = np.zeros((w * h, 3), dtype=np.float32)
    step = max(_CHUNK_TEXELS, w)
    last = time.perf_counter()
    for start in range(0, w * h, step):
        if time.perf_counter() - last > _STEP_SECONDS:
            yield 1.0, "rasterising: barycentrics"
            last = time.perf_counter()
        idx = start + np.flatnonzero(mask[start:start + step])
        if not idx.size:
            continue
        corners = faces[face_img[idx]]
        ax, ay = px[corners[:, 0]], py[corners[:, 0]]
        ux, uy = px[corners[:, 1]] - ax, py[corners[:, 1]] - ay
        vx, vy = px[corners[:, 2]] - ax, py[corners[:, 2]] - ay
        qx, qy = (idx % w) - ax, (idx // w) - ay
        inv = 1.0 / (ux * vy - uy * vx)  # twice the signed area: never 0 for a covering face
        b1 = (qx * vy - qy * vx) * inv
        b2 = (ux * qy - uy * qx) * inv
        bary_img[idx, 0] = 1.0 - b1 - b2
        bary_img[idx, 1] = b1
        bary_img[idx, 2] = b2
    return bary_img


def rasterize(uv, faces, size, values=None, barycentrics=True) -> Raster:
    """Rasterise triangles ``faces`` (m, 3) of UV coordinates ``uv`` (k, 2) into a ``size`` = (W, H) grid.

    ``values``: optional per-UV-vertex values, (k,) or (k, C) (indexed like ``uv``, i.e. one value
    per deduplicated UV vertex; per-corner data can always be expressed this way by duplicating
    UV vertices), interpolated barycentrically at the texel centres into ``Raster.values``
    (H, W, C) float32, zero where uncovered.  See the module docstring for the fill rule.
    ``barycentrics=False``: coverage only (``face``, ``mask``, ``count``; ``bary`` None), half the
    time and memory, for what needs no interpolation (islands, texel density, overlaps).
    """
    return _run(rasterize_steps(uv, faces, size, values, barycentrics))


def rasterize_steps(uv, faces, size, values=None, barycentrics=True):
    """:func:`rasterize` as a generator of (fraction, message) between steps of about ``_STEP_SECONDS``
    (a bake stays responsive); returns the :class:`Raster` (``raster = yield from rasterize_steps(...)``).
    The arguments are checked at the first ``next``."""
    w, h = _check_size(size)
    uv, faces = _check_mesh(uv, faces)
    if values is not None and not barycentrics:
        raise ValueError("values are interpolated with the barycentrics: pass barycentrics=True")
    pix, face = yield from _hits_steps(uv, faces, w, h)
    # Every pass over the hits goes in pieces of _HITS_PIECE, a step each (at 8192^2 the hits are 60M,
    # scattered over 67M texels), and nothing the size of the image is made per piece.
    yield 1.0, "rasterising: the texels"
    n = pix.size
    if n >= 2**31:
        raise ValueError(f"{n} texel hits: more than this rasteriser indexes (2^31); "
                         "rasterise a smaller size")
    img = np.full(w * h, -1, dtype=np.int32)  # the last hit at each texel; then its face
    for start in range(0, n, _HITS_PIECE):
        img[pix[start:start + _HITS_PIECE]] = np.arange(start, min(start + _HITS_PIECE, n), dtype=img.dtype)
        yield 1.0, "rasterising: the texels"
    # Overlaps: the hits another hit of their texel overwrote; where there are any, the texel keeps the
    # face of highest index among them and the last hit.
    lost = []
    for start in range(0, n, _HITS_PIECE):
        piece = img[pix[start:start + _HITS_PIECE]]
        lost.append(start + np.flatnonzero(piece != np.arange(start, start + len(piece), dtype=img.dtype)))
        yield 1.0, "rasterising: overlaps"
    lost = np.concatenate(lost) if lost else np.zeros(0, np.int64)
    mask = img >= 0
    count = mask.astype(np.int32)
    if lost.size:
        np.add.at(count, pix[lost], 1)
        hits = np.concatenate([lost, img[pix[lost]]])
        hp, hf = pix[hits], face[hits]
        o = np.lexsort((hf, hp))
        hp, hits = hp[o], hits[o]
        last = np.r_[hp[1:] != hp[:-1], True]
        img[hp[last]] = hits[last]
        del hits, hp, hf, o, last
    del lost
    yield 1.0, "rasterising: the faces"
    for start in range(0, w * h, _HITS_PIECE):  # hit index -> face index, in place
        part = img[start:start + _HITS_PIECE]
        idx = np.flatnonzero(mask[start:start + _HITS_PIECE])
        part[idx] = face[part[idx]]
        yield 1.0, "rasterising: the faces"
    face_img = img
    del img, pix, face
    bary_img = None
    if barycentrics:  # of the face each texel kept, from the same rounded corners as the coverage
        bary_img = yield from _barycentrics_steps(uv, faces, face_img, mask, w, h)
    result_values = None
    if values is not None:
        vals = np.asarray(values, dtype=np.float64)
        scalar = vals.ndim == 1
        vals2 = vals[:, None] if scalar else vals
        if vals2.ndim != 2 or vals2.shape[0] != len(uv):
            raise ValueError(f"values must be (k,) or (k, C) with k = {len(uv)} UV vertices, got shape {vals.shape}")
        out = np.zeros((w * h, vals2.shape[1]), dtype=np.float32)
        idx = np.flatnonzero(mask)
        out[idx] = np.einsum("nk,nkc->nc", bary_img[idx].astype(np.float64), vals2[faces[face_img[idx]]])
        result_values = out.reshape(h, w) if scalar else out.reshape(h, w, -1)
    return Raster(
        face=face_img.reshape(h, w),
        bary=None if bary_img is None else bary_img.reshape(h, w, 3),
        mask=mask.reshape(h, w),
        count=count.reshape(h, w),
        faces=faces,
        size=(w, h),
        values=result_values,
    )


def uv_islands(faces, n_uv) -> tuple[np.ndarray, int]:
    """Connected UV islands: faces that share a UV index (directly or through others) are one island.

    Returns ``(face_island (m,) int64, n_islands)``; islands are numbered 0 .. n-1 in the order of
    their smallest UV index.  Union-find in numpy: hook each root onto the smallest root it shares
    a face with, then pointer jumping, until no face spans two roots (a few rounds, each O(m)).
    """
    faces = np.asarray(faces)
    if faces.size == 0:
        return np.zeros(0, dtype=np.int64), 0
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (m, 3), got shape {faces.shape}")
    faces = faces.astype(np.int64)
    n_uv = int(n_uv)
    if faces.min() < 0 or faces.max() >= n_uv:
        raise ValueError(f"face indices must lie in [0, {n_uv})")
    parent = np.arange(n_uv, dtype=np.int64)
    u = np.concatenate((faces[:, 0], faces[:, 0]))
    v = np.concatenate((faces[:, 1], faces[:, 2]))
    while True:
        pu, pv = parent[u], parent[v]
        differ = pu != pv
        if not differ.any():
            break
        u, v, pu, pv = u[differ], v[differ], pu[differ], pv[differ]
        np.minimum.at(parent, np.maximum(pu, pv), np.minimum(pu, pv))
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    roots, face_island = np.unique(parent[faces[:, 0]], return_inverse=True)
    return face_island.astype(np.int64).reshape(-1), int(roots.size)


def island_map(raster: Raster, face_island) -> np.ndarray:
    """(H, W) int32 island index per texel from :func:`uv_islands`' ``face_island``; -1 where uncovered."""
    face_island = np.asarray(face_island, dtype=np.int64)
    out = np.full(raster.face.shape, -1, dtype=np.int32)
    out[raster.mask] = face_island[raster.face[raster.mask]]
    return out


def overlap_fraction(uv, faces, size) -> float:
    """How much of the layout overlaps itself, in [0, 1).

    With n_t the number of faces covering texel t (same fill rule as :func:`rasterize`, so shared
    edges and vertices count once), this is sum(n_t - 1 over covered t) / sum(n_t): the share of the
    rasterised face area that lands on texels another face already covers, i.e. the share of a
    bake through these UVs that would be written over.  0 for a layout without overlaps, 1/2 for
    two coincident copies of an island (k copies: (k - 1)/k), small for a few overlapping faces.
    Mirrored faces are fine unless they overlap.  0.0 when nothing is covered.
    """
    w, h = _check_size(size)
    uv, faces = _check_mesh(uv, faces)
    pix, _ = _hits(uv, faces, w, h)
    if pix.size == 0:
        return 0.0
    covered = int(np.count_nonzero(np.bincount(pix)))
    return float((pix.size - covered) / pix.size)


def has_overlaps(uv, faces, size, tolerance=0.001) -> bool:
    """True when :func:`overlap_fraction` exceeds ``tolerance``."""
    return overlap_fraction(uv, faces, size) > tolerance


def texel_density_mm(vertices_mm, uv, faces_xyz, faces_uv, size, raster=None) -> np.ndarray:
    """mm of surface per texel at every covered texel, (H, W) float32.

    Per face sqrt(area_3d (mm^2) / area_uv (texels^2)), with the UV area measured in texels of a
    (W, H) image (for non-square images this is the geometric mean of the two texel sizes), then
    rasterised through ``faces_uv``.  ``faces_xyz`` (m, 3) index ``vertices_mm`` (n, 3) and
    ``faces_uv`` (m, 3) index ``uv`` (k, 2), face by face.  Uncovered texels are 0, never NaN.
    Faces with zero UV area cover no texel (no inf); faces with zero or non-finite 3-D area give 0.
    ``raster``: :func:`rasterize` of the same ``uv``, ``faces_uv`` and size, if the caller has it.
    """
    w, h = _check_size(size)
    uv, faces_uv = _check_mesh(uv, faces_uv)
    verts = np.asarray(vertices_mm, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"vertices_mm must be (n, 3), got shape {verts.shape}")
    faces_xyz = np.asarray(faces_xyz)
    if faces_xyz.size == 0:
        faces_xyz = faces_xyz.reshape(0, 3)
    faces_xyz = faces_xyz.astype(np.int64)
    if faces_xyz.shape != faces_uv.shape:
        raise ValueError(f"faces_xyz {faces_xyz.shape} and faces_uv {faces_uv.shape} must match face by face")
    if faces_xyz.size and (faces_xyz.min() < 0 or faces_xyz.max() >= len(verts)):
        raise ValueError(f"faces_xyz indices must lie in [0, {len(verts)})")
    if raster is None:
        raster = rasterize(uv, faces_uv, (w, h), barycentrics=False)
    if not faces_uv.size:
        return np.zeros((h, w), dtype=np.float32)
    density = _face_density(verts, uv, faces_xyz, faces_uv, w, h)
    out = np.zeros((h, w), dtype=np.float32)
    out[raster.mask] = density[raster.face[raster.mask]]
    return out


def face_density_mm(vertices_mm, uv, faces_xyz, faces_uv, size) -> np.ndarray:
    """:func:`texel_density_mm` per face, (m,) float64 (0 where it is not finite): for a caller that fills
    the texels itself (in pieces, between steps)."""
    w, h = _check_size(size)
    uv, faces_uv = _check_mesh(uv, faces_uv)
    verts = np.asarray(vertices_mm, dtype=np.float64)
    faces_xyz = np.asarray(faces_xyz).reshape(-1, 3).astype(np.int64)
    if faces_xyz.shape != faces_uv.shape:
        raise ValueError(f"faces_xyz {faces_xyz.shape} and faces_uv {faces_uv.shape} must match face by face")
    return _face_density(verts, uv, faces_xyz, faces_uv, w, h)


def _face_density(verts, uv, faces_xyz, faces_uv, w, h) -> np.ndarray:
    p = verts[faces_xyz]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    t = uv[faces_uv] * np.array([w, h], dtype=np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area_uv = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        density = np.sqrt(area3 / area_uv)
    density[~np.isfinite(density)] = 0.0
    return density


_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def dilate(image, mask, iterations=None, *, return_mask=False):
    """Fill uncovered texels from covered ones, ``iterations`` rings at a time (gutters, bake margins).

    Each step gives every uncovered texel that has at least one covered 8-neighbour the average of
    its covered 8-neighbours, then counts it as covered.  ``iterations=None`` repeats until every
    texel is filled.  ``image`` (H, W) or (H, W, C); covered texels are returned unchanged; the
    result has the image's dtype (a float copy for integer images would change the averages, so
    integer images are rounded back).  Work is proportional to the texels filled (the frontier is
    tracked), not to iterations x image size.  A mask with no covered texel returns a copy.
    ``return_mask=True`` returns ``(image, filled)``, ``filled`` (H, W) bool the texels now covered.
    """
    return _dilate_inplace(np.array(image, copy=True), mask, iterations, return_mask)


def _dilate_inplace(images, mask, iterations=None, return_mask=False):
    """:func:`dilate` writing into ``images`` (one array or a list of arrays sharing ``mask``)."""
    imgs = [images] if isinstance(images, np.ndarray) else list(images)
    mask = np.asarray(mask, dtype=bool)
    for img in imgs:
        if img.shape[:2] != mask.shape or img.ndim not in (2, 3):
            raise ValueError(f"image (H, W[, C]) and mask (H, W) must match: {img.shape} vs {mask.shape}")
    h, w = mask.shape
    steps = math.inf if iterations is None else int(iterations)
    if steps <= 0 or mask.all() or not mask.any():
        return (images, mask.copy()) if return_mask else images
    flats = [img.reshape(h * w, -1) for img in imgs]
    filled = mask.reshape(-1).copy()
    # First frontier: uncovered texels with a covered 8-neighbour.
    pad = np.pad(mask, 1)
    near = np.zeros_like(mask)
    for dy, dx in _NEIGHBOURS:
        near |= pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    front = np.flatnonzero(near & ~mask)
    offsets = np.array(_NEIGHBOURS)
    step = 0
    while front.size and step < steps:
        fy, fx = np.divmod(front, w)
        ny = fy[:, None] + offsets[None, :, 0]
        nx = fx[:, None] + offsets[None, :, 1]
        inside = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
        nidx = np.where(inside, ny * w + nx, 0)
        weight = inside & filled[nidx]
        count = weight.sum(axis=1, keepdims=True)
        for flat in flats:
            integer = not np.issubdtype(flat.dtype, np.floating)
            work = np.float64 if integer or flat.dtype == np.float64 else np.float32
            total = np.einsum("fn,fnc->fc", weight.astype(work), flat[nidx].astype(work, copy=False))
            avg = total / count.astype(work)
            flat[front] = np.rint(avg) if integer else avg
        filled[front] = True
        front = np.unique(nidx[inside & ~filled[nidx]])
        step += 1
    return (images, filled.reshape(h, w)) if return_mask else images


def bench(size=1024, n_triangles=20000, repeat=3) -> dict:
    """Time :func:`rasterize` on a jittered grid of about ``n_triangles`` triangles at size x size."""
    import time

    n = max(int(round(math.sqrt(n_triangles / 2))), 1)
    rng = np.random.default_rng(1)
    g = np.linspace(0.02, 0.98, n + 1)
    uu, vv = np.meshgrid(g, g)
    uv = np.stack((uu.ravel(), vv.ravel()), axis=1)
    uv += rng.uniform(-0.3, 0.3, uv.shape) * (g[1] - g[0])
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate((np.stack((a, b, c), 1), np.stack((a, c, d), 1)))
    times = []
    for _ in range(max(int(repeat), 1)):
        t0 = time.perf_counter()
        r = rasterize(uv, faces, (size, size))
        times.append(time.perf_counter() - t0)
    return {"size": size, "triangles": len(faces), "seconds": min(times), "covered": float(r.mask.mean())}
