"""Per-vertex mean curvature (skin_shading.core.curvature) against analytic surfaces, plus repairs.

Plain Python and numpy, no bpy.  Analytic references: a sphere of radius r has mean curvature
1/r; a torus (R, a) at tube angle v (v = 0 outer equator) has signed mean curvature
(R + 2a cos v) / (2a (R + a cos v)) with the outward normal, i.e. the mean of the tube's 1/a and
the parallel's cos v / (R + a cos v).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaluation import meshgen
from evaluation.bench_core import bench_curvature
from skin_shading.core.curvature import CurvatureWarning, curvature_stats, vertex_curvature


def quiet(vertices, faces, *args, **kwargs):
    """vertex_curvature that fails the test on any warning (clean meshes must not warn)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return vertex_curvature(vertices, faces, *args, **kwargs)


def torus_h(v, R, a):
    tube = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]) - R)
    return (R + 2 * a * np.cos(tube)) / (2 * a * (R + a * np.cos(tube))), tube


def submesh(vertices, faces, keep_vertex):
    """Faces whose three vertices are all kept, re-indexed onto the kept vertices."""
    fk = faces[keep_vertex[faces].all(axis=1)]
    new = np.cumsum(keep_vertex) - 1
    return vertices[keep_vertex], new[fk]


# --- accuracy on analytic surfaces ------------------------------------------------------------


@pytest.mark.parametrize("r", [0.5, 1.0, 37.0])
@pytest.mark.parametrize("segments, rings", [(16, 8), (32, 16), (96, 48)])
def test_uv_sphere_within_1_percent_everywhere_including_poles(r, segments, rings):
    v, f = meshgen.uv_sphere(r, segments, rings)
    h = quiet(v, f)
    assert h.shape == (len(v),) and h.dtype == np.float64
    np.testing.assert_allclose(h * r, 1.0, rtol=0.01, atol=0)
    # The poles' 1-ring is a regular fan on the sphere: exact to rounding (not just 1 %).
    np.testing.assert_allclose(h[[0, -1]] * r, 1.0, rtol=1e-12)


@pytest.mark.parametrize("subdivisions", [2, 3, 4])
def test_icosphere_within_1_percent(subdivisions):
    v, f = meshgen.icosphere(2.5, subdivisions)
    np.testing.assert_allclose(quiet(v, f) * 2.5, 1.0, rtol=0.01, atol=0)


def test_irregular_triangulation_of_a_sphere_within_1_percent():
    # Vertices slid along the sphere: uneven, partly obtuse triangles.  The Voronoi-area form is
    # exact for any 1-ring on a sphere (given the radial normal), so this stays well within 1 %.
    v, f = meshgen.icosphere(3.0, 3)
    v = v + 0.06 * np.random.default_rng(1).standard_normal(v.shape)
    v *= 3.0 / np.linalg.norm(v, axis=1, keepdims=True)
    np.testing.assert_allclose(quiet(v, f) * 3.0, 1.0, rtol=0.01)


def test_torus_within_3_percent_of_analytic_mean_curvature():
    R, a = 1.0, 0.25
    v, f = meshgen.torus(R, a, 64, 32)
    H, _ = torus_h(v, R, a)
    assert H.min() > 0  # R > 2a: convex-ish everywhere
    np.testing.assert_allclose(quiet(v, f), H, rtol=0.03, atol=0)
    np.testing.assert_allclose(quiet(v, f, signed=True), H, rtol=0.03, atol=0)


def test_signed_torus_matches_on_the_saddle_shaped_inner_equator():
    # R < 2a: the mean curvature changes sign; around the inner equator (Gaussian curvature < 0)
    # it is negative.
    R, a = 1.0, 0.7
    v, f = meshgen.torus(R, a, 96, 48)
    H, tube = torus_h(v, R, a)
    hs = quiet(v, f, signed=True)
    np.testing.assert_allclose(hs, H, rtol=0, atol=0.03 * np.abs(H).max())
    inner = np.abs(np.cos(tube) + 1) < 1e-9
    assert inner.sum() == 96 and (H[inner] < 0).all()
    np.testing.assert_allclose(hs[inner], H[inner], rtol=0.03)
    np.testing.assert_allclose(quiet(v, f)[inner], -H[inner], rtol=0.03)


def test_quads_are_split_and_match_the_torus():
    R, a, nM, nm = 1.0, 0.3, 64, 32
    v, _ = meshgen.torus(R, a, nM, nm)
    i, j = np.meshgrid(np.arange(nM), np.arange(nm), indexing="ij")
    i1, j1 = (i + 1) % nM, (j + 1) % nm
    quads = np.stack([i * nm + j, i1 * nm + j, i1 * nm + j1, i * nm + j1], -1).reshape(-1, 4)
    H, _ = torus_h(v, R, a)
    np.testing.assert_allclose(quiet(v, quads, signed=True), H, rtol=0.03)


@pytest.mark.parametrize("size", [1.0, 3.0, 1e-4])
def test_plane_with_boundary_is_zero(size):
    v, f = meshgen.plane(size, 7)
    h = quiet(v, f)
    assert np.abs(h).max() <= 1e-12 / size


def test_open_hemisphere_interior_and_rim():
    r = 2.0
    v, f = meshgen.uv_sphere(r, 48, 24)
    hv, hf = submesh(v, f, v[:, 2] >= -1e-12)
    rim = np.abs(hv[:, 2]) < 1e-9
    assert rim.sum() == 48
    h = quiet(hv, hf)
    assert np.isfinite(h).all()
    np.testing.assert_allclose(h[~rim] * r, 1.0, rtol=0.01)
    np.testing.assert_allclose(h[rim] * r, 1.0, rtol=0.02)  # mean of the ring above


def test_inward_facing_sphere_is_concave():
    r = 1.5
    v, f = meshgen.icosphere(r, 3)
    flipped = f[:, ::-1]
    np.testing.assert_allclose(quiet(v, flipped, signed=True) * r, -1.0, rtol=0.01)
    np.testing.assert_allclose(quiet(v, flipped) * r, 1.0, rtol=0.01)
    np.testing.assert_allclose(quiet(v, f, signed=True) * r, 1.0, rtol=0.01)


@pytest.mark.parametrize("s", [1e-6, 1e6, 3.0])
def test_scale_divides_curvature(s):
    v, f = meshgen.torus(1.0, 0.3, 32, 16)
    v = v + [5.0, -2.0, 1.0]  # off-centre, so the centring matters
    h = quiet(v, f, signed=True)
    np.testing.assert_allclose(quiet(v * s, f, signed=True) * s, h, rtol=1e-9)


def test_input_dtypes():
    v, f = meshgen.icosphere(1.0, 2)
    ref = quiet(v, f)
    np.testing.assert_allclose(quiet(v.astype(np.float32), f.astype(np.int32)), ref, rtol=1e-5)
    np.testing.assert_allclose(quiet(v.tolist(), f.astype(np.uint32).tolist()), ref, rtol=1e-15)
    vi, fi = meshgen.plane(4.0, 4)
    assert (quiet(vi.astype(np.int64), fi) == 0).all()


# --- repairs: finite, no exception, one warning saying what was done -------------------------


def sphere():
    return meshgen.icosphere(1.0, 3)


def check_repaired(v, f, match, **kwargs):
    with pytest.warns(CurvatureWarning, match=match):
        h = vertex_curvature(v, f, **kwargs)
    assert h.shape == (len(v),) and np.isfinite(h).all()
    return h


def test_zero_area_face():
    v, f = sphere()
    a, b = f[0, 0], f[0, 1]
    v2 = np.vstack([v, (v[a] + v[b]) / 2])  # on the edge's midpoint: the face (a, mid, b) is flat
    f2 = np.vstack([f, [a, len(v), b]])
    h = check_repaired(v2, f2, r"1 zero-area faces ignored.*1 vertices only in ignored faces set to 0")
    np.testing.assert_allclose(h[: len(v)], quiet(v, f), rtol=1e-12)
    assert h[-1] == 0


def test_zero_length_edge():
    v, f = sphere()
    v2 = np.vstack([v, v[5]])  # a second vertex at vertex 5's position, in a face with 5
    f2 = np.vstack([f, [5, len(v), f[f[:, 0] == 5][0, 1]]])
    h = check_repaired(v2, f2, r"1 zero-area faces \(1 with a zero-length edge\) ignored")
    np.testing.assert_allclose(h[: len(v)], quiet(v, f), rtol=1e-12)


def test_duplicate_vertices_triangle_soup_is_welded():
    v, f = sphere()
    soup_v, soup_f = v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)
    h = check_repaired(soup_v, soup_f, rf"{3 * len(f) - len(v)} boundary vertices at the same position")
    np.testing.assert_allclose(h, quiet(v, f)[f].ravel(), rtol=1e-12)


def test_uv_seam_split_is_welded():
    r, seg, rings = 1.0, 32, 16
    v, f = meshgen.uv_sphere(r, seg, rings)
    seam = np.flatnonzero((np.abs(v[:, 1]) < 1e-12) & (v[:, 0] > 1e-9))  # meridian phi = 0
    copy = len(v) + np.arange(len(seam))
    v2 = np.vstack([v, v[seam]])
    remap = np.arange(len(v))
    remap[seam] = copy
    side = v[f][:, :, 1].sum(axis=1) < 0  # faces just below phi = 2 pi use the copies
    f2 = np.where(side[:, None], remap[f], f)
    h = check_repaired(v2, f2, rf"{len(seam)} boundary vertices at the same position")
    np.testing.assert_allclose(h * r, 1.0, rtol=0.01)


def test_non_manifold_edge_and_duplicate_face():
    v, f = sphere()
    ref = quiet(v, f)
    a, b = f[0, 0], f[0, 1]
    fin = np.vstack([v, (v[a] + v[b]) * 0.5 * 1.5])  # a fin sticking out of edge (a, b)
    h = check_repaired(
        fin, np.vstack([f, [a, b, len(v)]]), r"1 non-manifold edges \(3\+ faces\): their 2 vertices"
    )
    far = np.linalg.norm(v - v[a], axis=1) > 0.5
    np.testing.assert_allclose(h[: len(v)][far], ref[far], rtol=1e-12)
    assert np.isfinite(h).all() and (h[[a, b]] > 0.9).all()
    h = check_repaired(v, np.vstack([f, f[7][::-1]]), r"1 duplicate faces \(same three vertices\) ignored")
    np.testing.assert_allclose(h, ref, rtol=1e-12)


def test_loose_vertices():
    v, f = sphere()
    v2 = np.vstack([v, [[3.0, 0, 0], [4.0, 0, 0], [5.0, 0, 0]]])
    h = check_repaired(v2, f, r"3 loose vertices \(in no face\) set to 0")
    assert (h[len(v) :] == 0).all()
    np.testing.assert_allclose(h[: len(v)], 1.0, rtol=0.01)


def test_single_triangle():
    h = check_repaired(np.eye(3), [[0, 1, 2]], r"3 boundary/non-manifold vertices with no interior vertex")
    assert (h == 0).all()


def test_nan_and_inf_vertices():
    v, f = sphere()
    v2 = v.copy()
    v2[0] = np.nan
    v2[1] = [np.inf, 0, -np.inf]
    nfaces = int((np.isin(f, [0, 1])).any(axis=1).sum())
    h = check_repaired(v2, f, rf"{nfaces} faces touching a NaN/Inf vertex ignored.*2 vertices with NaN/Inf")
    assert (h[:2] == 0).all()
    np.testing.assert_allclose(h[2:], 1.0, rtol=0.01)  # the hole's rim is filled from inside
    h = check_repaired(np.full((4, 3), np.nan), [[0, 1, 2], [0, 2, 3]], r"4 vertices with NaN/Inf")
    assert (h == 0).all()


def test_repeated_indices():
    v, f = sphere()
    h = check_repaired(
        v, np.vstack([f, [3, 3, 4], [6, 6, 6]]), r"2 faces with a repeated vertex index ignored"
    )
    np.testing.assert_allclose(h, quiet(v, f), rtol=1e-12)


def test_all_vertices_at_one_point_and_empty_inputs():
    h = check_repaired(np.ones((4, 3)), [[0, 1, 2], [1, 2, 3]], r"2 zero-area faces")
    assert (h == 0).all()
    h = check_repaired(np.zeros((5, 3)), np.zeros((0, 3), dtype=np.int64), r"5 loose vertices")
    assert (h == 0).all()
    assert quiet(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32)).shape == (0,)



@pytest.mark.parametrize("vertices, faces", [(np.zeros((5, 3)), np.zeros((0, 3), dtype=np.int64)),
                                             (np.full((4, 3), np.nan), [[0, 1, 2], [0, 2, 3]])])
def test_the_max_measure_of_a_mesh_without_usable_faces_is_zero(vertices, faces):
    """No face survives the repairs: the max measure (principal curvatures) gives 0 too, not a numpy casting
    error (its per-vertex normal sums were integer arrays when empty)."""
    with pytest.warns(CurvatureWarning):
        h = vertex_curvature(vertices, faces, measure="max")
    assert h.shape == (len(vertices),) and (h == 0).all()


@pytest.mark.parametrize(
    "vertices, faces, smoothing, message",
    [
        (np.zeros((3, 2)), [[0, 1, 2]], 0, r"vertices must have shape \(n, 3\)"),
        (np.zeros(9), [[0, 1, 2]], 0, r"vertices must have shape \(n, 3\)"),
        (np.array([["a", "b", "c"]] * 3), [[0, 1, 2]], 0, "vertices must be a real numeric array"),
        (np.eye(3), [[0, 1, 2, 0, 1]], 0, r"faces must have shape \(m, 3\)"),
        (np.eye(3), [0, 1, 2], 0, r"faces must have shape \(m, 3\)"),
        (np.eye(3), [[0.0, 1.0, 2.0]], 0, "faces must be an integer array"),
        (np.eye(3), [[0, 1, 3]], 0, r"out of range \[0, 3\).*face 0 = \[0, 1, 3\]"),
        (np.eye(3), [[0, 1, 2], [-1, 1, 2]], 0, r"out of range.*face 1"),
        (np.eye(3), [[0, 1, 2]], -1, "smoothing must be a non-negative integer"),
        (np.eye(3), [[0, 1, 2]], 1.5, "smoothing must be a non-negative integer"),
    ],
)
def test_malformed_input_raises_value_error(vertices, faces, smoothing, message):
    with pytest.raises(ValueError, match=message):
        vertex_curvature(vertices, faces, smoothing)


# --- smoothing -------------------------------------------------------------------------------


def test_smoothing_reduces_noise_and_keeps_the_mean():
    v, f = meshgen.icosphere(1.0, 4)
    rng = np.random.default_rng(7)
    noisy = v * (1.0 + 0.001 * rng.standard_normal(len(v)))[:, None]  # 0.1 % radial jitter
    raw = quiet(noisy, f, signed=True)
    assert raw.std() > 0.2  # the jitter is loud in a second derivative (edges ~0.06)
    for iterations, factor in ((1, 0.3), (5, 0.05)):
        smooth = quiet(noisy, f, smoothing=iterations, signed=True)
        assert smooth.std() < factor * raw.std()
        assert abs(smooth.mean() - raw.mean()) < 0.01 and abs(smooth.mean() - 1.0) < 0.02
    # Unsigned output is |smoothed signed field|: same here, as the sphere stays convex.
    np.testing.assert_array_equal(quiet(noisy, f, smoothing=5), np.abs(smooth))
    # Smoothing leaves a constant field alone (up to the estimator's own error).
    vs, fs = meshgen.icosphere(1.0, 3)
    np.testing.assert_allclose(quiet(vs, fs, smoothing=10), 1.0, rtol=0.01)


# --- property test -----------------------------------------------------------------------------

coords = st.sampled_from([0.0, 1.0, -1.0, 0.5, 2.0, 1e-9, 1e9, np.nan, np.inf])


@st.composite
def random_meshes(draw):
    n = draw(st.integers(1, 10))
    if draw(st.booleans()):  # coordinates from a small set: duplicates, collinear points, NaN
        v = np.array(draw(st.lists(coords, min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    else:
        v = np.array(draw(st.lists(st.floats(-10, 10), min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    m = draw(st.integers(0, 16))
    width = draw(st.sampled_from([3, 4]))
    f = np.array(
        draw(st.lists(st.integers(0, n - 1), min_size=width * m, max_size=width * m)), dtype=np.int64
    )
    return v, f.reshape(m, width)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_meshes(), st.integers(0, 2))
def test_random_meshes_give_finite_non_negative_values(mesh, smoothing):
    v, f = mesh
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CurvatureWarning)
        h = vertex_curvature(v, f, smoothing)
        hs = vertex_curvature(v, f, smoothing, signed=True)
    assert h.shape == (len(v),) and h.dtype == np.float64
    assert np.isfinite(h).all() and (h >= 0).all()
    np.testing.assert_array_equal(h, np.abs(hs))


# --- stats and benchmark ----------------------------------------------------------------------


def test_curvature_stats():
    s = curvature_stats(np.full(100, 0.25))
    assert s["nearly_constant"] and s["p50"] == 0.25 and s["min"] == s["max"] == 0.25
    v, f = meshgen.torus(1.0, 0.25, 32, 16)
    s = curvature_stats(quiet(v, f))
    assert not s["nearly_constant"]
    assert s["min"] <= s["p1"] <= s["p50"] <= s["p99"] <= s["max"]
    assert set(s) >= {"min", "max", "p1", "p50", "p99", "nearly_constant"}
    assert curvature_stats(np.zeros(10))["nearly_constant"]
    assert curvature_stats([])["nearly_constant"]
    vs, fs = meshgen.icosphere(1.0, 3)
    assert curvature_stats(quiet(vs, fs))["nearly_constant"]


def test_bench_runs():
    result = bench_curvature(20_000)
    assert set(result) == {"triangles", "vertices", "seconds", "max_rel_error"}
    assert 15_000 < result["triangles"] < 25_000 and result["seconds"] > 0
    assert result["max_rel_error"] < 1e-3
