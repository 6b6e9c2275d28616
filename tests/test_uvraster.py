"""UV rasterisation: coverage against a brute-force test, the fill rule, islands, overlaps, density."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
import stepping
from hypothesis import given, settings
from hypothesis import strategies as st

from skin_shading.core.uvraster import (
    dilate,
    has_overlaps,
    island_map,
    overlap_fraction,
    rasterize,
    texel_density_mm,
    uv_islands,
)


def texel_centres(w, h):
    """UV of every texel centre, (H, W, 2), row 0 at the bottom (v small)."""
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    return np.stack(np.meshgrid(u, v), axis=-1)


def brute_inside(tri, w, h):
    """Texel centres strictly inside triangle ``tri`` (3, 2), by the signs of three cross products."""
    p = texel_centres(w, h)
    a, b, c = (np.asarray(x, dtype=np.float64) for x in tri)

    def side(p0, p1):
        return (p1[0] - p0[0]) * (p[..., 1] - p0[1]) - (p1[1] - p0[1]) * (p[..., 0] - p0[0])

    s = np.stack([side(a, b), side(b, c), side(c, a)])
    return (s > 0).all(axis=0) | (s < 0).all(axis=0)


def grid_mesh(n, lo=0.0, hi=1.0, jitter=0.0, seed=0):
    rng = np.random.default_rng(seed)
    g = np.linspace(lo, hi, n + 1)
    uu, vv = np.meshgrid(g, g)
    uv = np.stack((uu.ravel(), vv.ravel()), axis=1)
    if jitter:
        inner = (uu.ravel() > lo) & (uu.ravel() < hi) & (vv.ravel() > lo) & (vv.ravel() < hi)
        uv[inner] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) * (g[1] - g[0])
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return uv, np.concatenate((np.stack((a, b, c), 1), np.stack((a, c, d), 1)))


# --- rasterize -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_single_triangle_covers_exactly_the_centres_inside(seed):
    rng = np.random.default_rng(seed)
    w, h = (37, 23) if seed % 2 else (64, 64)
    tri = rng.uniform(-0.2, 1.2, (3, 2))  # may stick out of the texture; either orientation
    r = rasterize(tri, [[0, 1, 2]], (w, h))
    expected = brute_inside(tri, w, h)
    assert r.mask.shape == (h, w) and r.face.shape == (h, w) and r.bary.shape == (h, w, 3)
    np.testing.assert_array_equal(r.mask, expected)
    np.testing.assert_array_equal(r.face[expected], 0)
    np.testing.assert_array_equal(r.face[~expected], -1)
    assert r.face.dtype == np.int32 and r.bary.dtype == np.float32 and r.mask.dtype == bool


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.3, 1.3, allow_nan=False), min_size=6, max_size=6), st.integers(1, 40), st.integers(1, 40))
def test_random_triangle_matches_brute_force(coords, w, h):
    tri = np.array(coords).reshape(3, 2)
    r = rasterize(tri, [[0, 1, 2]], (w, h))
    expected = brute_inside(tri, w, h)
    # Centres on an edge are decided by the fill rule; the brute force only knows strict insides.
    p = texel_centres(w, h)
    a, b, c = tri
    on_edge = np.zeros((h, w), bool)
    for p0, p1 in ((a, b), (b, c), (c, a)):
        cross = (p1[0] - p0[0]) * (p[..., 1] - p0[1]) - (p1[1] - p0[1]) * (p[..., 0] - p0[0])
        on_edge |= np.abs(cross) < 1e-12
    np.testing.assert_array_equal(r.mask[~on_edge], expected[~on_edge])


def test_texel_centre_convention_and_bottom_row():
    w, h = 8, 5
    # A small triangle around the centre of texel (col 3, row 2).
    cu, cv = 3.5 / w, 2.5 / h
    d = 0.2 / w
    tri = np.array([[cu - d, cv - d], [cu + d, cv - d], [cu, cv + d]])
    r = rasterize(tri, [[0, 1, 2]], (w, h))
    assert np.argwhere(r.mask).tolist() == [[2, 3]]  # (row, col)
    # A sliver along v = 0 covers the bottom row, which is row 0.
    r = rasterize([[0, 0], [1, 0], [1, 0.15]], [[0, 1, 2]], (w, h))
    assert r.mask[0].any() and not r.mask[1:].any()


def test_quad_diagonal_through_centres_is_counted_once():
    # The diagonal u = v passes through the centre of every texel (i, i).
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    for faces in ([[0, 1, 2], [0, 2, 3]], [[0, 2, 1], [0, 3, 2]]):  # both windings
        r = rasterize(uv, faces, (16, 16))
        np.testing.assert_array_equal(r.count, 1)
        assert r.mask.all()


def test_fan_around_a_texel_centre_counts_every_centre_once():
    w = h = 15
    lo, hi, c = 2.0 / 15, 13.0 / 15, 7.5 / 15  # square on texel edges, centre on a texel centre
    uv = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi], [c, c]])
    faces = [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]
    r = rasterize(uv, faces, (w, h))
    p = texel_centres(w, h)
    inside = (p > lo).all(-1) & (p < hi).all(-1)
    np.testing.assert_array_equal(r.count, inside.astype(np.int32))
    assert r.count[7, 7] == 1


def test_shared_edges_of_a_jittered_grid_no_gaps_no_doubles():
    uv, faces = grid_mesh(40, 0.1, 0.9, jitter=0.3, seed=2)
    r = rasterize(uv, faces, (256, 192))
    assert r.count.max() == 1
    p = texel_centres(256, 192)
    interior = (p > 0.1).all(-1) & (p < 0.9).all(-1)
    assert r.mask[interior].all()
    assert not r.mask[~((p >= 0.1).all(-1) & (p <= 0.9).all(-1))].any()


def test_twenty_thousand_triangles_rasterise_and_tile():
    uv, faces = grid_mesh(100, 0.0, 1.0, jitter=0.3, seed=3)
    assert len(faces) == 20000
    r = rasterize(uv, faces, (1024, 1024))
    np.testing.assert_array_equal(r.count, 1)


def test_barycentrics_reproduce_linear_functions():
    rng = np.random.default_rng(5)
    uv, faces = grid_mesh(6, 0.05, 0.95, jitter=0.35, seed=5)
    coef = rng.normal(size=(3, 4))  # 4 channels of a*u + b*v + c
    values = uv @ coef[:2] + coef[2]
    w, h = 50, 70
    r = rasterize(uv, faces, (w, h), values=values)
    p = texel_centres(w, h)
    expected = p @ coef[:2] + coef[2]
    np.testing.assert_allclose(r.values[r.mask], expected[r.mask], atol=1e-5)
    np.testing.assert_array_equal(r.values[~r.mask], 0)
    # sample() gives the same from the stored barycentrics, scalar values too.
    np.testing.assert_allclose(r.sample(values)[r.mask], expected[r.mask], atol=1e-5)
    np.testing.assert_allclose(r.sample(values[:, 0])[r.mask], expected[r.mask][:, 0], atol=1e-5)
    np.testing.assert_allclose(r.bary.sum(-1)[r.mask], 1.0, atol=1e-6)
    assert (r.bary[r.mask] >= -1e-6).all()
    # Barycentrics are in the face's own corner order: they rebuild the texel centre.
    corners = uv[faces[r.face[r.mask]]]
    np.testing.assert_allclose(np.einsum("nk,nkc->nc", r.bary[r.mask], corners), p[r.mask], atol=1e-6)


def test_overlapping_faces_highest_index_wins():
    uv = [[0.1, 0.1], [0.9, 0.1], [0.5, 0.9]]
    r = rasterize(uv, [[0, 1, 2], [0, 2, 1]], (20, 20))
    assert set(np.unique(r.face[r.mask])) == {1}
    assert r.count.max() == 2


def test_degenerate_inputs():
    r = rasterize([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]], [[0, 1, 2]], (10, 10))  # collinear
    assert not r.mask.any()
    r = rasterize(np.zeros((0, 2)), np.zeros((0, 3), int), (4, 3))
    assert r.mask.shape == (3, 4) and not r.mask.any()
    r = rasterize([[np.nan, 0], [1, 0], [0, 1]], [[0, 1, 2]], (4, 4))
    assert not r.mask.any()
    r = rasterize([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], (1, 1))  # 1x1: centre (0.5, 0.5) on the edge
    assert r.mask.shape == (1, 1)
    with pytest.raises(ValueError):
        rasterize([[0, 0], [1, 0]], [[0, 1, 2]], (4, 4))
    with pytest.raises(ValueError):
        rasterize([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], (0, 4))


# --- islands -----------------------------------------------------------------------------------


def test_islands_two_quads_and_one_split_quad():
    uv = np.array([[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4], [0.6, 0.6], [1, 0.6], [1, 1], [0.6, 1]])
    faces = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    face_island, n = uv_islands(faces, len(uv))
    assert n == 2
    assert face_island[0] == face_island[1] != face_island[2] == face_island[3]
    face_island, n = uv_islands(faces[:2], 4)
    assert n == 1 and (face_island == 0).all()


def test_islands_vertex_contact_long_strip_and_seams():
    # Faces touching at a single shared UV vertex are one island.
    assert uv_islands([[0, 1, 2], [2, 3, 4]], 5)[1] == 1
    # A long strip whose indices run backwards still converges to one island.
    n = 2000
    strip = np.stack((np.arange(n), np.arange(1, n + 1), np.arange(2, n + 2)), 1)[::-1]
    island, count = uv_islands(strip, n + 2)
    assert count == 1 and (island == 0).all()
    # Same 3-D vertices, different UV indices (a seam): two islands.
    assert uv_islands([[0, 1, 2], [3, 4, 5]], 6)[1] == 2
    island, count = uv_islands(np.zeros((0, 3), int), 0)
    assert count == 0 and island.size == 0


def test_island_map():
    uv = np.array([[0, 0], [0.4, 0], [0.4, 0.4], [0.6, 0.6], [1, 0.6], [1, 1]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    r = rasterize(uv, faces, (20, 20))
    face_island, _ = uv_islands(faces, len(uv))
    m = island_map(r, face_island)
    assert m.dtype == np.int32
    assert set(np.unique(m)) == {-1, 0, 1}
    np.testing.assert_array_equal(m >= 0, r.mask)


# --- overlaps ----------------------------------------------------------------------------------


def test_overlap_fraction():
    uv, faces = grid_mesh(8, 0.05, 0.45)
    size = (128, 128)
    assert overlap_fraction(uv, faces, size) == 0.0
    assert not has_overlaps(uv, faces, size)
    # A second, coincident copy of the island (own UV indices): half of all coverage is redundant.
    uv2 = np.concatenate((uv, uv))
    faces2 = np.concatenate((faces, faces + len(uv)))
    assert overlap_fraction(uv2, faces2, size) == pytest.approx(0.5, abs=1e-12)
    assert has_overlaps(uv2, faces2, size)
    # Mirrored (u -> 1 - u) but disjoint: no overlap.
    mirrored = uv.copy()
    mirrored[:, 0] = 1.0 - mirrored[:, 0]
    uv3 = np.concatenate((uv, mirrored))
    assert overlap_fraction(uv3, faces2, size) == 0.0
    assert not has_overlaps(uv3, faces2, size)
    # Mirrored onto itself (u -> 0.5 - u maps [0.05, 0.45] to itself): full overlap.
    self_mirror = uv.copy()
    self_mirror[:, 0] = 0.5 - self_mirror[:, 0]
    assert overlap_fraction(np.concatenate((uv, self_mirror)), faces2, size) == pytest.approx(0.5, abs=1e-12)
    # A small overlap is measured and the tolerance decides.
    small = np.concatenate((uv, [[0.1, 0.1], [0.15, 0.1], [0.1, 0.15]]))
    faces_small = np.concatenate((faces, [[len(uv), len(uv) + 1, len(uv) + 2]]))
    frac = overlap_fraction(small, faces_small, size)
    assert 0 < frac < 0.01
    assert has_overlaps(small, faces_small, size, tolerance=frac / 2)
    assert not has_overlaps(small, faces_small, size, tolerance=0.01)
    assert overlap_fraction(np.zeros((0, 2)), np.zeros((0, 3), int), size) == 0.0


# --- texel density -----------------------------------------------------------------------------


def test_texel_density_unit_square_and_scaling():
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)  # 1 mm square
    uv = verts[:, :2].copy()
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    d = texel_density_mm(verts, uv, faces, faces, (100, 100))
    assert d.shape == (100, 100) and d.dtype == np.float32
    np.testing.assert_allclose(d, 0.01, rtol=1e-6)
    d2 = texel_density_mm(verts * 2.0, uv, faces, faces, (100, 100))
    np.testing.assert_allclose(d2, 0.02, rtol=1e-6)
    # Rotated in 3-D: the same.
    rot = np.array([[0.6, 0, -0.8], [0, 1, 0], [0.8, 0, 0.6]])
    np.testing.assert_allclose(texel_density_mm(verts @ rot.T, uv, faces, faces, (100, 100)), 0.01, rtol=1e-5)


def test_texel_density_uncovered_and_degenerate_faces():
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [0.7, 0.7]])
    faces_xyz = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 2]])
    faces_uv = np.array([[0, 1, 2], [0, 2, 3], [4, 4, 4]])  # the last has zero UV area
    d = texel_density_mm(verts, uv, faces_xyz, faces_uv, (40, 40))
    assert np.isfinite(d).all()
    np.testing.assert_allclose(d[:20, :20], 1.0 / 20, rtol=1e-6)
    assert (d[20:, :] == 0).all() and (d[:, 20:] == 0).all()
    # A face collapsed in 3-D but not in UV: density 0, not NaN.
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    d = texel_density_mm(flat, uv[:3], [[0, 1, 2]], [[0, 1, 2]], (10, 10))
    assert np.isfinite(d).all() and (d == 0).all()


# --- dilate --------------------------------------------------------------------------------------


def test_dilate_rings_average_and_keep_covered():
    img = np.zeros((7, 7, 2), np.float32)
    mask = np.zeros((7, 7), bool)
    mask[3, 3] = True
    img[3, 3] = (1.0, 2.0)
    img[0, 0] = 99.0  # uncovered garbage is overwritten once reached
    one = dilate(img, mask, 1)
    np.testing.assert_array_equal(one[2:5, 2:5], np.broadcast_to([1.0, 2.0], (3, 3, 2)))
    assert one[0, 0, 0] == 99.0  # not reached in one step
    full = dilate(img, mask, None)
    np.testing.assert_array_equal(full, np.broadcast_to([1.0, 2.0], (7, 7, 2)))
    assert img[0, 0, 0] == 99.0  # input untouched
    # Average of the covered neighbours only.
    img2 = np.zeros((1, 3))
    img2[0, 0], img2[0, 2] = 1.0, 3.0
    out = dilate(img2, np.array([[True, False, True]]), 1)
    assert out[0, 1] == 2.0 and out[0, 0] == 1.0 and out[0, 2] == 3.0
    # Integer images stay integer; an empty mask changes nothing.
    ints = dilate(np.array([[10, 0, 0]], np.uint8), np.array([[True, False, False]]), 2)
    assert ints.dtype == np.uint8 and ints.tolist() == [[10, 10, 10]]
    np.testing.assert_array_equal(dilate(img, np.zeros((7, 7), bool), 3), img)
    filled, reached = dilate(img, mask, 2, return_mask=True)
    assert reached.sum() == 25


def test_rasterize_steps_yield_between_chunks_and_give_the_same_raster(monkeypatch):
    """The bake's rasterisation yields between chunks (Esc and Ctrl-C wait at most one step): with no
    time allowed a step, every chunk boundary is a step, fractions rise to 1, and the raster is
    rasterize's, texel for texel (a generator that did the work in one go, or skipped a chunk, fails)."""
    from skin_shading.core import uvraster as U

    rng = np.random.default_rng(7)
    uv = rng.random((3000, 2))
    faces = rng.integers(0, len(uv), (4000, 3))
    monkeypatch.setattr(U, "_CHUNK_TEXELS", 1 << 12)
    monkeypatch.setattr(U, "_STEP_SECONDS", 0.0)
    pieces, raster = stepping.drain(U.rasterize_steps(uv, faces, (128, 128)))
    fractions = [fraction for fraction, _ in pieces]
    assert len(fractions) > 10 and fractions == sorted(fractions) and fractions[-1] == 1.0
    reference = U.rasterize(uv, faces, (128, 128))
    assert np.array_equal(raster.face, reference.face) and np.array_equal(raster.bary, reference.bary)
    assert np.array_equal(raster.count, reference.count)


def test_coverage_only_raster_and_sampling_many_maps_at_once(monkeypatch):
    """``barycentrics=False`` (what the softened normals and the overlap check use) covers the same texels
    with the same faces and counts as the full raster, overlaps included; ``sample_many`` gives each
    array what ``sample`` gives it alone (a sample_many that shared one output, or mixed up the
    arrays' order, fails), and a coverage-only raster refuses to sample."""
    from skin_shading.core import uvraster as U

    rng = np.random.default_rng(11)
    uv = rng.random((400, 2))
    faces = rng.integers(0, len(uv), (600, 3))  # random triangles: many overlap
    full = U.rasterize(uv, faces, (96, 64))
    cover = U.rasterize(uv, faces, (96, 64), barycentrics=False)
    assert full.count.max() > 1
    assert cover.bary is None
    assert np.array_equal(cover.face, full.face) and np.array_equal(cover.count, full.count)
    assert np.array_equal(cover.mask, full.mask)
    scalar, vector = rng.random(len(uv)), rng.random((len(uv), 2))
    many = full.sample_many([scalar, vector, -scalar])
    np.testing.assert_array_equal(many[0], full.sample(scalar))
    np.testing.assert_array_equal(many[1], full.sample(vector))
    np.testing.assert_array_equal(many[2], full.sample(-scalar))
    with pytest.raises(ValueError, match="barycentrics"):
        cover.sample(scalar)
    # In steps (a 4096^2 tile of several maps took 1.4-2.2 s in one piece): a raster of four bands yields
    # four rising fractions and the same maps.
    monkeypatch.setattr(U, "_CHUNK_TEXELS", 96 * 16)
    fractions, stepped = stepping.drain(full.sample_many_steps([scalar, vector]))
    assert fractions == [0.25, 0.5, 0.75, 1.0]
    np.testing.assert_array_equal(stepped[0], many[0])
    np.testing.assert_array_equal(stepped[1], many[1])
    # Two copies of a triangle and, as the highest index, a smaller one inside them (rasterised first: its
    # box is smaller): texels count the faces over them and keep the highest index (a count of the hits
    # a texel kept, or the last hit's face, fails).
    big = np.array([[0.05, 0.05], [0.95, 0.1], [0.4, 0.95]])
    small = np.array([[0.3, 0.3], [0.6, 0.3], [0.45, 0.6]])
    layers = U.rasterize(np.vstack([big, small]), [[0, 1, 2], [0, 1, 2], [3, 4, 5]], (32, 32))
    inner = U.rasterize(small, [[0, 1, 2]], (32, 32)).mask
    outer = U.rasterize(big, [[0, 1, 2]], (32, 32)).mask & ~inner
    assert inner.sum() > 20 and outer.sum() > 100
    assert (layers.count[inner] == 3).all() and (layers.face[inner] == 2).all()
    assert (layers.count[outer] == 2).all() and (layers.face[outer] == 1).all()
