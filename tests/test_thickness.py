"""Thickness through the mesh (core.thickness, numpy only) and its bake (``maps=("thickness",)``)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import stepping

from evaluation import meshgen
from evaluation.bench_core import bench_thickness
from skin_shading.core import thickness as th

SIZE = 64


# ------------------------------------------------------------------------------ meshes


def _slab(size=40.0, d=5.0, n=8):
    """Closed box size x size x d centred at the origin: an n x n grid on the top (+z) and bottom (-z)
    faces, one quad per boundary edge on the walls; wound outward."""
    s = np.linspace(-size / 2, size / 2, n + 1)
    yy, xx = np.meshgrid(s, s, indexing="ij")
    grid = np.column_stack([xx.ravel(), yy.ravel()])
    m = len(grid)
    vertices = np.vstack([np.column_stack([grid, np.full(m, d / 2)]), np.column_stack([grid, np.full(m, -d / 2)])])
    faces = []
    for r in range(n):
        for c in range(n):
            a, b, cc, dd = r * (n + 1) + c, r * (n + 1) + c + 1, (r + 1) * (n + 1) + c + 1, (r + 1) * (n + 1) + c
            faces += [(a, b, cc), (a, cc, dd)]  # top: counter-clockwise seen from +z
            faces += [(m + a, m + cc, m + b), (m + a, m + dd, m + cc)]  # bottom: reversed
    # The boundary loop of the grid, counter-clockwise seen from +z.
    loop = ([c for c in range(n)] + [r * (n + 1) + n for r in range(n)]
            + [n * (n + 1) + c for c in range(n, 0, -1)] + [r * (n + 1) for r in range(n, 0, -1)])
    for i, a in enumerate(loop):
        b = loop[(i + 1) % len(loop)]
        faces += [(a, m + a, m + b), (a, m + b, b)]
    return vertices, np.array(faces, dtype=np.int64)


def _brute_force(vertices, triangles, origins, directions):
    """Nearest t > 0 of every ray against every triangle (Möller-Trumbore), inf where none."""
    if len(origins) > 100:
        return np.concatenate([_brute_force(vertices, triangles, origins[s:s + 100], directions[s:s + 100])
                               for s in range(0, len(origins), 100)])
    p = vertices[triangles]
    p0, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d = directions[:, None, :]
    pvec = np.cross(d, e2[None])
    det = np.einsum("rtk,tk->rt", pvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = origins[:, None, :] - p0[None]
        u = np.einsum("rtk,rtk->rt", tvec, pvec) * inv
        q = np.cross(tvec, e1[None])
        v = np.einsum("rtk,rtk->rt", np.broadcast_to(d, q.shape), q) * inv
        t = np.einsum("rtk,tk->rt", q, e2) * inv
    ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf).min(axis=1)


def _box(sx, sy, sz, step=1.0, centre=(0.0, 0.0, 0.0)):
    """Closed box sx x sy x sz (mm) centred at ``centre``, each face a grid of about ``step`` mm, welded,
    wound outward."""
    verts, faces = [], []

    def face(origin, u, v, nu, nv):
        base = sum(len(x) for x in verts)
        i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1))
        verts.append((origin + np.outer(i.ravel() / nu, u) + np.outer(j.ravel() / nv, v)))
        for row in range(nv):
            for col in range(nu):
                a = base + row * (nu + 1) + col
                faces.extend([(a, a + 1, a + nu + 2), (a, a + nu + 2, a + nu + 1)])

    o = -np.array([sx, sy, sz], dtype=float) / 2
    ex, ey, ez = np.array([sx, 0.0, 0.0]), np.array([0.0, sy, 0.0]), np.array([0.0, 0.0, sz])
    k = {sx: max(1, round(sx / step)), sy: max(1, round(sy / step)), sz: max(1, round(sz / step))}
    face(o, ey, ex, k[sy], k[sx])  # -z
    face(o + ez, ex, ey, k[sx], k[sy])  # +z
    face(o, ex, ez, k[sx], k[sz])  # -y
    face(o + ey, ez, ex, k[sz], k[sx])  # +y
    face(o, ez, ey, k[sz], k[sy])  # -x
    face(o + ex, ey, ez, k[sy], k[sz])  # +x
    v, f = meshgen.weld(np.vstack(verts), np.array(faces), decimals=9)
    return v + np.asarray(centre, dtype=float), f


def _join(*meshes):
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
    return np.vstack([v for v, _ in meshes]), np.vstack([f + o for (_, f), o in zip(meshes, offsets)])


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _ear(thickness=2.0, gap_mm=5.0):
    """A body (box 30 x 30 x 16 mm, 1 mm grid) and an ear-like fin: a plate ``thickness`` mm thick,
    16 x 16 mm (0.5 mm grid), hinged on the body's +x wall along its lower edge and leaning out to
    ``gap_mm`` at the top, so that near the hinge the fin's outer face and the wall are within a voxel of
    each other with the same normal; all turned by a generic rotation (no normal component is 0).
    Returns (vertices, triangles, fin vertex ids whose rays cross the fin's thickness: its two big
    faces, 1 mm in from their edges)."""
    body = _box(30, 30, 16, 1.0)
    fin, fin_f = _box(thickness, 16, 16, 0.5)
    fin = fin + [thickness / 2, 0.0, 8.0]  # inner face at x = 0, lower edge at z = 0
    local = fin.copy()
    fin = fin @ _rotation([0, 1, 0], math.atan2(gap_mm, 16.0)).T + [15.0, 0.0, -8.0]
    v, f = _join(body, (fin, fin_f))
    faces = len(body[0]) + np.flatnonzero((np.abs(local[:, 1]) < 7.0) & (local[:, 2] > 1.0) & (local[:, 2] < 15.0)
                                          & ((local[:, 0] < 1e-9) | (local[:, 0] > thickness - 1e-9)))
    return v @ _rotation([1, 2, 3], 0.7).T, f, faces


def _shell(outer=12.0, inner=10.0, bump=2.0):
    """A thin closed shell: an icosphere of radius ``outer`` with a smooth bump of ``bump`` mm at +z (a
    Gaussian of 0.3 rad) and, wound inward, one of radius ``inner``; the first len(...) // 2 vertices
    are the outer ones."""
    unit, f = meshgen.icosphere(1.0, 5)
    angle = np.arccos(np.clip(unit[:, 2], -1.0, 1.0))
    radius = outer + bump * np.exp(-angle**2 / (2 * 0.3**2))
    return _join((unit * radius[:, None], f), (unit * inner, f[:, ::-1]))


def _tolerance(mm):
    return th.ADAPTIVE_TOLERANCE_MM + th.ADAPTIVE_TOLERANCE_REL * mm


# ------------------------------------------------------------------------------ numpy core


@pytest.mark.parametrize("mm_per_unit", [1.0, 2.5])
def test_sphere_is_its_diameter(mm_per_unit):
    r = 10.0
    v, f = meshgen.uv_sphere(r, 48, 24)
    result = th.thickness(v, f, mm_per_unit=mm_per_unit)
    assert result.hit.all() and result.no_hit_fraction == 0.0
    assert result.degenerate_vertices == 0 and result.degenerate_triangles == 0
    assert np.allclose(result.mm, 2 * r * mm_per_unit, rtol=0.02)
    # Given normals are used (a sphere's exact ones give the same answer).
    exact = th.thickness(v, f, v / r, mm_per_unit=mm_per_unit)
    assert np.allclose(exact.mm, 2 * r * mm_per_unit, rtol=0.02)


def test_cone_directions_spread_over_the_cap():
    for n_rays, cone in ((12, 45.0), (8, 30.0), (1, 0.0)):
        dirs = th.cone_directions(n_rays, cone)
        assert dirs.shape == (n_rays, 3) and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
        assert dirs[:, 2].min() >= math.cos(math.radians(cone)) - 1e-12
        assert dirs[:, 2].mean() == pytest.approx((1 + math.cos(math.radians(cone))) / 2, abs=1e-12)
    with pytest.raises(ValueError):
        th.cone_directions(0)
    with pytest.raises(ValueError):
        th.cone_directions(8, 90.0)


@pytest.mark.parametrize("n_rays, cone", [(th.LOCAL_RAYS, th.LOCAL_CONE_DEG), (8, 30.0), (16, 60.0)])
def test_local_thickness_of_a_sphere_is_the_mean_chord(n_rays, cone):
    # A ray at angle a from the inward normal crosses a sphere on a chord 2 r cos a; over the cone's
    # solid angle the mean is r (1 + cos cone).
    r = 10.0
    v, f = meshgen.uv_sphere(r, 48, 24)
    result = th.local_thickness(v, f, n_rays=n_rays, cone_deg=cone)
    expected = 2 * r * th.cone_directions(n_rays, cone)[:, 2].mean()
    assert expected == pytest.approx(r * (1 + math.cos(math.radians(cone))))
    assert result.rays == len(v) * n_rays and result.hit.all()
    assert np.allclose(result.mm, expected, rtol=0.02)
    assert np.median(result.mm) < 2 * r * 0.99  # a different quantity from the thickness


def test_slab_reads_its_thickness_in_the_middle():
    d = 5.0
    v, f = _slab(40.0, d, 8)
    result = th.thickness(v, f, mm_per_unit=1.0)
    middle = (np.abs(v[:, 0]) < 10.0) & (np.abs(v[:, 1]) < 10.0)
    assert middle.sum() >= 18
    assert np.allclose(result.mm[middle], d, rtol=1e-6)
    assert result.hit.all()
    assert th.thickness(v, f, mm_per_unit=4.0).mm[middle] == pytest.approx(4.0 * d)


def test_open_meshes_read_no_hit():
    v, f = meshgen.plane(10.0, 6)
    result = th.thickness(v, f)
    assert not result.hit.any() and result.no_hit_fraction == 1.0
    assert np.all(result.mm == th.NO_HIT_MM)
    # The upper half of a sphere: every inward ray heads for the missing lower half.
    v, f = meshgen.uv_sphere(10.0, 32, 16)
    keep = (v[f][:, :, 2] > -1e-9).all(axis=1)
    shell = th.thickness(v, f[keep])
    used = np.unique(f[keep])
    upper = used[v[used, 2] > 1.0]
    assert np.all(shell.mm[upper] == th.NO_HIT_MM) and not shell.hit[upper].any()
    # A ray at angle a from the inward normal at polar angle b ends at polar angle >= 180 - 2a - b: with
    # a <= 30 deg, every ray from within 25 deg of the pole misses too.
    cap = used[v[used, 2] > 10.0 * math.cos(math.radians(25.0))]
    local = th.local_thickness(v, f[keep], cone_deg=30.0)
    assert cap.size and np.all(local.mm[cap] == th.NO_HIT_MM) and not local.hit[cap].any()


def test_inside_out_mesh_reads_no_hit():
    v, f = meshgen.uv_sphere(10.0, 32, 16)
    result = th.thickness(v, f[:, ::-1])
    assert result.no_hit_fraction == 1.0


def test_far_hits_clamp_but_are_hits():
    v, f = meshgen.uv_sphere(60.0, 32, 16)  # 120 mm through
    result = th.thickness(v, f)
    assert np.all(result.mm == th.NO_HIT_MM) and result.hit.all() and result.no_hit_fraction == 0.0


def test_degenerate_mesh_stays_finite_and_is_counted():
    r = 10.0
    v, f = meshgen.uv_sphere(r, 32, 16)
    n = len(v)
    extra = np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 2.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]])
    v2 = np.vstack([v, extra])
    # Zero-area triangles: a repeated corner, three collinear points, and one touching the NaN vertex.
    bad = np.array([[0, 0, 1], [n + 2, n + 3, n + 4], [n + 1, 2, 3]])
    f2 = np.vstack([f, bad])
    result = th.thickness(v2, f2)
    assert np.isfinite(result.mm).all() and (result.mm >= 0).all() and (result.mm <= th.NO_HIT_MM).all()
    assert result.degenerate_triangles == 3
    # The isolated vertex (no faces), the NaN one, and the three collinear ones have no normal.
    assert result.degenerate_vertices == 5
    assert np.all(result.mm[n:] == th.NO_HIT_MM)
    assert np.allclose(result.mm[:n], 2 * r, rtol=0.02)
    # Zero and non-finite normals given by the caller.
    normals = v / r
    normals[:3] = [[0, 0, 0], [np.inf, 0, 0], [np.nan, 0, 0]]
    given = th.thickness(v, f, normals)
    assert given.degenerate_vertices == 3 and np.all(given.mm[:3] == th.NO_HIT_MM)
    # A position that is not finite, with a finite normal given: no ray either.
    v_nan = v.copy()
    v_nan[10] = np.nan
    nan_result = th.thickness(v_nan, f, v / r)
    assert nan_result.degenerate_vertices == 1 and nan_result.mm[10] == th.NO_HIT_MM
    assert np.isfinite(nan_result.mm).all()
    assert np.isfinite(th.local_thickness(v2, f2).mm).all()
    # A mesh of nothing but degenerate triangles.
    flat = th.thickness(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    assert flat.degenerate_triangles == 1 and np.all(flat.mm == th.NO_HIT_MM)
    stats = th.thickness_stats(result)
    assert all(np.isfinite(stats[k]) for k in ("min", "median", "max", "fraction_below_3mm", "no_hit_fraction"))


def test_bad_arguments_raise():
    v, f = meshgen.uv_sphere(1.0, 8, 4)
    with pytest.raises(ValueError, match="mm_per_unit"):
        th.thickness(v, f, mm_per_unit=0.0)
    with pytest.raises(ValueError, match="out of range"):
        th.thickness(v, f + 1000)
    with pytest.raises(ValueError, match="normals"):
        th.thickness(v, f, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="distances"):
        th.thickness(v, f, cast=lambda o, d: np.zeros(3))


def test_a_given_caster_is_used():
    r = 7.0
    v, f = meshgen.uv_sphere(r, 16, 8)
    calls = []

    def sphere_cast(origins, directions):  # exact ray-sphere exit distance
        calls.append(len(origins))
        b = np.einsum("ij,ij->i", origins, directions)
        c = np.einsum("ij,ij->i", origins, origins) - r * r
        return -b + np.sqrt(b * b - c)

    result = th.thickness(v, f, v / r, cast=sphere_cast)
    assert calls == [len(v), len(v)]  # each ray and its turned copy (JITTER_RAD)
    assert np.allclose(result.mm, 2 * r, rtol=1e-6)
    # A caster that lets rays slip through (as Blender's BVH does now and then at a vertex): the turned
    # copies and the retries of the misses find the surface.
    for leaky_calls in (1, 2, 3):
        calls.clear()

        def leaky(origins, directions):
            if len(calls) < leaky_calls:
                calls.append(len(origins))
                return np.full(len(origins), np.inf)
            return sphere_cast(origins, directions)

        result = th.thickness(v, f, v / r, cast=leaky)
        assert result.hit.all() and np.allclose(result.mm, 2 * r, rtol=1e-6)


@pytest.mark.parametrize("cells_per_triangle", [2.0, 0.05, 60.0])
def test_numpy_caster_matches_brute_force(cells_per_triangle):
    # A torus: rays meet several surfaces, so the grid walk must return the nearest (fine grids, where
    # a triangle's box spans many cells, find far hits early).
    v, f = meshgen.torus(3.0, 1.0, 24, 12)
    rng = np.random.default_rng(3)
    origins = rng.uniform(-5, 5, (1500, 3))
    directions = v[rng.integers(0, len(v), 1500)] + rng.normal(0.0, 0.3, (1500, 3)) - origins  # at the tube
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    directions[:5] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [-1, 0, 0]]  # axis-aligned rays
    got = th.numpy_caster(v, f, cells_per_triangle=cells_per_triangle)(origins, directions)
    want = _brute_force(v, f, origins, directions)
    assert np.isfinite(want).sum() > 500
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    assert np.allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-9, atol=1e-9)


def test_numpy_caster_keeps_walking_past_a_far_hit():
    # A long tilted triangle listed in every cell, met far along the ray, and a small one met before it
    # in a later cell: the walk must not stop at the first cell that found a hit.
    v = np.array([[0, -3, -0.9], [0, 3, -0.9], [10, 0, 0.1], [5, -0.5, -0.5], [5, 0.5, -0.5], [5, 0, 0.5]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    cast = th.numpy_caster(v, f)
    assert cast.grid[0] > 2
    t = cast(np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]))
    assert t[0] == pytest.approx(4.5) and t[1] == np.inf
    assert cast(np.array([[0.5, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))[0] == pytest.approx(
        _brute_force(v, f, np.array([[0.5, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))[0])


def test_numpy_caster_reports_the_triangle_hit():
    v, f = meshgen.torus(3.0, 1.0, 24, 12)
    rng = np.random.default_rng(5)
    origins = rng.uniform(-5, 5, (400, 3))
    directions = v[rng.integers(0, len(v), 400)] + rng.normal(0.0, 0.3, (400, 3)) - origins  # near the tube
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    t, tri = th.numpy_caster(v, f, indices=True)(origins, directions)
    assert np.array_equal(t, th.numpy_caster(v, f)(origins, directions))
    hit = np.isfinite(t)
    assert hit.sum() > 200 and np.all(tri[~hit] == -1) and np.all(tri[hit] >= 0)
    # The triangle reported is one the ray meets at that distance.
    for i in np.flatnonzero(hit)[:50]:
        assert _brute_force(v, f[tri[i]:tri[i] + 1], origins[i:i + 1], directions[i:i + 1])[0] == pytest.approx(t[i])


def test_thickness_steps_yield_progress_and_return_the_result(monkeypatch):
    v, f = meshgen.icosphere(10.0, 4)
    monkeypatch.setattr(th, "CAST_CHUNK", 100)  # a step between every 100 rays
    for adaptive in (False, True):
        pieces, result = stepping.drain(th.thickness_steps(v, f, adaptive=adaptive))
        assert all(isinstance(message, str) and message.startswith("thickness") for _, message in pieces)
        fractions = [fraction for fraction, _ in pieces]
        assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] <= 1.0
        assert len(fractions) > result.rays / 100 and fractions[-1] >= 0.99
        assert np.array_equal(result.mm, th.thickness(v, f, adaptive=adaptive).mm)
    with pytest.raises(ValueError, match="spacing_mm"):
        th.thickness(v, f, adaptive=True, spacing_mm=0.0)
    with pytest.raises(ValueError, match="tolerances"):
        th.thickness(v, f, adaptive=True, tolerance_rel=-0.1)


def test_adaptive_on_a_coarse_mesh_casts_every_vertex():
    # Seeds would be most of the vertices: the adaptive path is the exact path.
    v, f = meshgen.uv_sphere(10.0, 16, 8)
    exact, adaptive = th.thickness(v, f), th.thickness(v, f, adaptive=True)
    assert adaptive.rays == len(v) and adaptive.interpolated == 0 and adaptive.cast.all()
    assert np.array_equal(adaptive.mm, exact.mm) and np.array_equal(adaptive.hit, exact.hit)
    # Two spheres 10 km apart: too far apart for the seeds' voxel grid (2^19 voxels across), all cast.
    v, f = meshgen.icosphere(10.0, 2)
    v, f = _join((v, f), (v + [1e7, 0.0, 0.0], f))
    exact, adaptive = th.thickness(v, f), th.thickness(v, f, adaptive=True)
    assert adaptive.rays == len(v) and np.array_equal(adaptive.mm, exact.mm)


@pytest.mark.parametrize("shape", ["sphere", "slab", "shell"])
def test_adaptive_matches_the_exact_path(shape):
    """On a sphere (2r), a slab of thickness d (d) and a thin shell with a bump, the adaptive path
    predicts most vertices and stays within its tolerance of the exact path (mm) everywhere."""
    if shape == "sphere":
        v, f = meshgen.icosphere(10.0, 4)  # 1.2 mm edges
        where, expected = np.arange(len(v)), 20.0
    elif shape == "slab":
        v, f = _box(40.0, 40.0, 5.0, 1.0)
        where, expected = np.flatnonzero((np.abs(v[:, 0]) < 15) & (np.abs(v[:, 1]) < 15)), 5.0
    else:
        v, f = _shell()
        outer = np.arange(len(v) // 2)
        where, expected = outer[v[outer, 2] < 0], 2.0  # far from the bump: 2 mm of shell
    exact, adaptive = th.thickness(v, f), th.thickness(v, f, adaptive=True)
    err = np.abs(adaptive.mm - exact.mm)
    print(f"{shape}: {adaptive.rays} of {len(v)} vertices cast; error max {err.max():.4f} mm, "
          f"p99 {np.percentile(err, 99):.4f} mm")
    assert adaptive.interpolated > 0.5 * len(v) and adaptive.rays + adaptive.interpolated == len(v)
    assert np.all(err <= _tolerance(exact.mm)) and np.array_equal(adaptive.hit, exact.hit)
    assert np.allclose(exact.mm[where], expected, rtol=0.01)
    assert np.allclose(adaptive.mm[where], expected, rtol=0.0, atol=_tolerance(expected))
    # The vertices cast read the exact path's values (a refinement ray whose first hit met its prediction
    # keeps it without the turned copy: the two differ by what turning a ray by JITTER_RAD does).
    cast = adaptive.cast
    assert np.all(np.abs(adaptive.mm[cast] - exact.mm[cast]) <= 1e-3 + 2 * th.JITTER_RAD * exact.mm[cast])


def test_adaptive_keeps_an_ear_its_own_thickness():
    """An ear-like fin 2 mm thick hinged on a thick body: near the hinge the fin's outer face and the
    body's wall fall in the same seed clusters, and the body's value (30 mm through it) is wrong for
    the fin: the refinement must split them, so the fin's faces read 2 mm as on the exact path."""
    v, f, fin = _ear()
    exact, adaptive = th.thickness(v, f), th.thickness(v, f, adaptive=True)
    err = np.abs(adaptive.mm - exact.mm)
    print(f"ear: {adaptive.rays} of {len(v)} cast; error max {err.max():.4f} mm; fin faces "
          f"{adaptive.mm[fin].min():.3f}-{adaptive.mm[fin].max():.3f} mm")
    assert adaptive.interpolated > 0.5 * len(v)
    assert np.allclose(exact.mm[fin], 2.0, atol=1e-6)
    assert np.allclose(adaptive.mm[fin], 2.0, atol=_tolerance(2.0))
    assert np.all(err <= _tolerance(exact.mm))


def test_adaptive_casts_as_the_exact_path():
    # A caster that lets every ray exactly along the (radial) normal slip through, as Blender's BVH tree
    # does now and then at a vertex: the turned copies find the surface, for the seeds and for the rays
    # of the refinement levels alike.
    r = 10.0
    v, f = meshgen.icosphere(r, 4)
    calls = []

    def slippery(origins, directions):
        calls.append(len(origins))
        b = np.einsum("ij,ij->i", origins, directions)
        c = np.einsum("ij,ij->i", origins, origins) - r * r
        t = -b + np.sqrt(b * b - c)
        radial = np.linalg.norm(np.cross(origins, directions), axis=1) < 1e-9 * np.linalg.norm(origins, axis=1)
        return np.where(radial, np.inf, t)

    result = th.thickness(v, f, v / r, cast=slippery, adaptive=True)
    assert result.interpolated > 0 and result.hit.all()
    assert np.allclose(result.mm, 2 * r, rtol=1e-6)


def test_stats():
    stats = th.thickness_stats(np.array([1.0, 2.0, 5.0, th.NO_HIT_MM]))
    assert stats["min"] == 1.0 and stats["median"] == 3.5 and stats["max"] == th.NO_HIT_MM
    assert stats["fraction_below_3mm"] == 0.5 and stats["no_hit_fraction"] == 0.25 and stats["count"] == 4
    stats = th.thickness_stats(np.array([1.0, th.NO_HIT_MM]), np.array([False, False]))
    assert stats["no_hit_fraction"] == 0.0
    empty = th.thickness_stats(np.zeros(0))
    assert empty["median"] is None and empty["count"] == 0


def test_bench_runs():
    result = bench_thickness(2000, repeat=1)
    assert result["max_rel_error"] < 0.02 and result["rays"] > 0


# ------------------------------------------------------------------------------ the bake (bpy)


@pytest.fixture
def scene(bpy_module):
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    return bpy_module.context.scene


def _datablocks(bpy):
    return {kind: sorted(item.name for item in getattr(bpy.data, kind))
            for kind in ("materials", "node_groups", "images", "objects", "meshes")}


def _sphere(bpy, radius=2.0):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, segments=32, ring_count=16)
    return bpy.context.active_object


def _settings(**kw):
    from skin_shading.blender.bake import BakeSettings

    kw.setdefault("size", SIZE)
    kw.setdefault("mm_per_unit", 10.0)
    kw.setdefault("maps", ("thickness",))
    return BakeSettings(**kw)


def _pixels(bpy, name):
    """The baked thickness map's texels, decoded to mm (the map stores exp(-d / 4 mm); texels outside
    every island, code 0, read NO_HIT_MM)."""
    from skin_shading.core.thickness import decode_thickness

    image = bpy.data.images[name]
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return decode_thickness(pixels.reshape(height, width, 4))


def _covered(bpy, obj, uv_name, size):
    """The texels the UV map covers (texel centres inside a triangle)."""
    from skin_shading.blender import bake
    from skin_shading.core import uvraster

    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 1.0)
    try:
        uv, tri_uv = arrays.uv(uv_name)
    finally:
        arrays.release()
    return uvraster.rasterize(uv, tri_uv, (size, size)).mask


def test_bake_thickness_of_a_sphere(scene, bpy_module, tmp_path):
    from skin_shading.blender import bake
    from skin_shading.core import imagefile

    bpy = bpy_module
    obj = _sphere(bpy, 2.0)
    progress = []
    result = bake.bake(obj, _settings(out_dir=str(tmp_path), formats=("png",)), scene,
                       progress=lambda f, m: progress.append((f, m)))
    fractions = [f for f, _ in progress]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert any("thickness" in m for _, m in progress)
    image = bpy.data.images[result.thickness_image]
    assert result.thickness_image == f"{obj.name} Thickness"
    assert image.is_float and image.colorspace_settings.is_data and tuple(image.size) == (SIZE, SIZE)
    # 2 units across at 10 mm per unit: 40 mm on every covered texel.
    mask = _covered(bpy, obj, result.uv_map, SIZE)
    texels = _pixels(bpy, result.thickness_image)[..., 0][mask]
    assert mask.sum() > 0.5 * SIZE * SIZE
    assert np.allclose(texels, 40.0, rtol=0.02)
    record = json.loads(obj[bake.BAKE_KEY])
    assert record["thickness_image"] == result.thickness_image
    # The map holds the code exp(-d / 4 mm), and the record says so (an older record, without it, holds mm).
    assert record["thickness_encoding"] == "exp(-d/4mm)"
    from skin_shading.blender.transmission import THICKNESS_ENCODING_KEY

    assert image.get(THICKNESS_ENCODING_KEY) == "exp(-d/4mm)"  # and the image itself, read without the record
    raw = np.empty(SIZE * SIZE * 4, dtype=np.float32)
    image.pixels.foreach_get(raw)
    assert np.allclose(raw.reshape(SIZE, SIZE, 4)[..., 0][mask], math.exp(-40.0 / 4.0), rtol=0.02 * 10)
    stats = record["thickness_stats"]
    for key in ("min", "median", "max", "fraction_below_3mm", "no_hit_fraction"):
        assert key in stats
    assert stats["median"] == pytest.approx(40.0, rel=0.02) and stats["no_hit_fraction"] == 0.0
    assert stats["fraction_below_3mm"] == 0.0 and stats["min"] <= stats["median"] <= stats["max"]
    # Written as float EXR whatever the formats: the code goes down to exp(-25), below a PNG's steps.
    assert [p.name for p in tmp_path.iterdir()] == ["Sphere_thickness.exr"]
    from skin_shading.core.thickness import decode_thickness

    exported = imagefile.read_image(tmp_path / "Sphere_thickness.exr")
    assert np.allclose(decode_thickness(exported[..., 0][mask]), 40.0, rtol=0.02)
    # Nothing else was baked.
    assert "skin_curvature" not in obj.data.attributes and record["curvature_image"] is None


def test_thickness_with_curvature_shares_the_layout(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy, 1.0)
    obj.data.uv_layers.remove(obj.data.uv_layers[0])  # no UVs: one xatlas layout for both maps
    result = bake.bake(obj, _settings(maps=("curvature", "thickness")), scene)
    assert result.uv_map == bake.BAKE_UV_MAP and [layer.name for layer in obj.data.uv_layers] == [bake.BAKE_UV_MAP]
    assert result.curvature_image and result.thickness_image
    mask = _covered(bpy, obj, bake.BAKE_UV_MAP, SIZE)
    assert np.allclose(_pixels(bpy, result.thickness_image)[..., 0][mask], 20.0, rtol=0.02)


def test_texels_follow_their_vertices(scene, bpy_module):
    """Two spheres in one mesh, 20 and 40 mm through: each texel reads its own sphere's thickness."""
    from skin_shading.blender import bake
    from skin_shading.core import uvraster

    bpy = bpy_module
    v1, f1 = meshgen.uv_sphere(1.0, 24, 12)
    v2, f2 = meshgen.uv_sphere(2.0, 24, 12)
    mesh = bpy.data.meshes.new("two")
    mesh.from_pydata(np.vstack([v1, v2 + [5.0, 0.0, 0.0]]).tolist(), [], np.vstack([f1, f2 + len(v1)]).tolist())
    obj = bpy.data.objects.new("Two", mesh)
    scene.collection.objects.link(obj)
    result = bake.bake(obj, _settings(size=128), scene)  # no UVs: unwrapped
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 1.0)
    try:
        uv, tri_uv = arrays.uv(result.uv_map)
        second = arrays.triangles[:, 0] >= len(v1)
    finally:
        arrays.release()
    raster = uvraster.rasterize(uv, tri_uv, (128, 128))
    expected = np.where(second[raster.face[raster.mask]], 40.0, 20.0)
    texels = _pixels(bpy, result.thickness_image)[..., 0][raster.mask]
    assert (expected == 40.0).mean() > 0.3 and (expected == 20.0).mean() > 0.05
    assert np.allclose(texels, expected, rtol=0.02)


def test_thickness_alone_without_uvs_unwraps(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy, 1.0)
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    result = bake.bake(obj, _settings(), scene)
    assert result.uv_map == bake.BAKE_UV_MAP and any("xatlas" in note for note in result.notes)
    assert json.loads(obj[bake.BAKE_KEY])["uv_map"] == bake.BAKE_UV_MAP
    assert [layer.name for layer in obj.data.uv_layers] == [bake.BAKE_UV_MAP]  # the layout was stored
    mask = _covered(bpy, obj, bake.BAKE_UV_MAP, SIZE)
    assert mask.mean() > 0.3 and np.allclose(_pixels(bpy, result.thickness_image)[..., 0][mask], 20.0, rtol=0.02)


def test_scale_and_mirroring_are_included(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy, 1.0)
    obj.scale = (3.0, 3.0, 3.0)
    result = bake.bake(obj, _settings(mm_per_unit=1.0), scene)
    assert result.thickness_stats["median"] == pytest.approx(6.0, rel=0.02)
    obj.scale = (-3.0, 3.0, 3.0)  # a mirror turns the winding: the normals must still point out
    result = bake.bake(obj, _settings(mm_per_unit=1.0), scene)
    assert result.thickness_stats["median"] == pytest.approx(6.0, rel=0.02)
    assert result.thickness_stats["no_hit_fraction"] == 0.0


class _TreeSpy:
    """Stands in for mathutils.bvhtree.BVHTree: records which constructor the bake used (and can make
    FromObject fail, as it would on a mesh it cannot read)."""

    def __init__(self, tree_type, object_fails=False):
        self.tree_type, self.object_fails, self.used = tree_type, object_fails, []

    def FromObject(self, *args, **kwargs):  # noqa: N802 (Blender's name)
        self.used.append("FromObject")
        if self.object_fails:
            raise ValueError("no tree for you")
        return self.tree_type.FromObject(*args, **kwargs)

    def FromPolygons(self, *args, **kwargs):  # noqa: N802
        self.used.append("FromPolygons")
        return self.tree_type.FromPolygons(*args, **kwargs)


def _tree_spy(monkeypatch, object_fails=False):
    import mathutils.bvhtree

    spy = _TreeSpy(mathutils.bvhtree.BVHTree, object_fails)
    monkeypatch.setattr(mathutils.bvhtree, "BVHTree", spy)
    return spy


def test_vertex_thickness_is_in_world_mm_under_non_uniform_scale(scene, bpy_module, monkeypatch):
    """A UV sphere of radius 1 scaled (1, 1, 3), moved and turned, at 10 mm per unit: an ellipsoid
    through which the inward normal runs 60 mm at the poles and 20 mm at the equator.  The tree is built
    in object space (FromObject): distances measured there would read 20 mm at the poles."""
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=64, ring_count=32)
    obj = bpy.context.active_object
    obj.scale, obj.location, obj.rotation_euler = (1.0, 1.0, 3.0), (2.0, -1.0, 0.5), (0.0, 0.0, 0.3)
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 10.0)
    try:
        z = arrays.vertices_mm[:, 2] - 5.0
        poles, equator = np.abs(z) > 29.99, np.abs(z) < 1e-6
        assert poles.sum() == 2 and equator.sum() == 64
        # The chord along the ellipsoid's own normal at each vertex (x^2 + y^2 + (z / 3)^2 = 10^2 in mm,
        # about its centre, before the turn): p - t n is on the surface again at t = chord.
        turn = np.array(obj.matrix_world.to_3x3().normalized(), dtype=np.float64)
        p = (arrays.vertices_mm - [20.0, -10.0, 5.0]) @ turn  # back to the axes of the ellipsoid
        w = np.array([1.0, 1.0, 1.0 / 9.0])
        n = p * w
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        chord = 2.0 * np.einsum("ij,ij->i", p * w, n) / np.einsum("ij,ij->i", n * w, n)
        middle = np.abs(z) < 30.0 * math.sin(math.radians(60.0))  # off the poles, where the mesh's normals are good
        results = {}
        for adaptive in (False, True):
            spy = _tree_spy(monkeypatch)
            results[adaptive] = bake.vertex_thickness(obj, arrays, adaptive=adaptive)
            assert spy.used == ["FromObject"] and results[adaptive].hit.all()
        exact = results[False].mm
        assert np.allclose(exact[poles], 60.0, rtol=0.01) and np.allclose(exact[equator], 20.0, rtol=0.01)
        assert np.allclose(exact[middle], chord[middle], rtol=0.02)  # along the world normals
        assert np.all(np.abs(results[True].mm - exact) <= _tolerance(exact))
        # The same values as the tree built on the world-mm arrays (FromPolygons, the fallback).
        spy = _tree_spy(monkeypatch, object_fails=True)
        fallback = bake.vertex_thickness(obj, arrays, adaptive=False)
        assert spy.used == ["FromObject", "FromPolygons"]
        assert np.allclose(results[False].mm, fallback.mm, rtol=0.0, atol=1e-4)
    finally:
        arrays.release()


def test_vertex_thickness_builds_from_the_arrays_when_they_are_not_the_object(scene, bpy_module, monkeypatch):
    # Arrays that are not the evaluated object's mesh (here moved 5 mm): the tree is built from them.
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy, 1.0)
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 10.0)
    try:
        arrays.vertices_mm = arrays.vertices_mm + [5.0, 0.0, 0.0]
        spy = _tree_spy(monkeypatch)
        result = bake.vertex_thickness(obj, arrays, adaptive=False)
        assert spy.used == ["FromPolygons"]
        expected = th.thickness(arrays.vertices_mm, arrays.triangles)
        assert np.allclose(result.mm, expected.mm, rtol=0.0, atol=1e-4) and np.allclose(result.mm, 20.0, rtol=0.02)
    finally:
        arrays.release()


def test_vertex_thickness_steps(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy, 1.0)
    arrays = bake.mesh_arrays(obj, bpy.context.evaluated_depsgraph_get(), 10.0)
    try:
        pieces, result = stepping.drain(bake.vertex_thickness_steps(obj, arrays, span=(0.2, 0.4)))
        fractions = [fraction for fraction, _ in pieces]
        assert fractions == sorted(fractions) and 0.2 <= fractions[0] and fractions[-1] <= 0.4 and len(fractions) > 2
        assert np.array_equal(result.mm, bake.vertex_thickness(obj, arrays).mm)
    finally:
        arrays.release()


def test_open_mesh_bake_notes_no_hits(scene, bpy_module):
    from skin_shading.blender import bake

    bpy = bpy_module
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    obj = bpy.context.active_object
    result = bake.bake(obj, _settings(), scene)
    assert result.thickness_stats["no_hit_fraction"] == 1.0
    assert result.thickness_stats["median"] == pytest.approx(100.0)
    assert any("left the mesh" in note for note in result.notes)


def test_rebake_does_not_overwrite_unless_asked(scene, bpy_module, tmp_path):
    from skin_shading.blender import bake
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    obj = _sphere(bpy, 2.0)
    bake.bake(obj, _settings(out_dir=str(tmp_path)), scene)
    path = tmp_path / "Sphere_thickness.exr"
    path.write_bytes(b"precious")
    before = _datablocks(bpy)
    record = obj[bake.BAKE_KEY]
    for formats in (("exr",), ("png", "tif")):  # the map is EXR whatever the formats: refused all the same
        with pytest.raises(SkinShadingError, match="^would overwrite"):  # refused before anything is computed
            bake.bake(obj, _settings(out_dir=str(tmp_path), size=32, formats=formats), scene)
        assert path.read_bytes() == b"precious" and _datablocks(bpy) == before and obj[bake.BAKE_KEY] == record
        assert sorted(p.name for p in tmp_path.iterdir()) == ["Sphere_thickness.exr"]
    assert tuple(bpy.data.images["Sphere Thickness"].size) == (SIZE, SIZE)
    result = bake.bake(obj, _settings(out_dir=str(tmp_path), size=32, overwrite=True), scene)
    assert path.read_bytes() != b"precious" and result.files == [str(path)]
    # The baked image was updated in place, not duplicated.
    assert _datablocks(bpy) == before and tuple(bpy.data.images["Sphere Thickness"].size) == (32, 32)


def test_cancelled_thickness_bake_changes_nothing(scene, bpy_module, tmp_path):
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _sphere(bpy)
    before = _datablocks(bpy)
    steps = bake.bake_steps(obj, _settings(out_dir=str(tmp_path)), scene)
    messages = []
    while not messages or not messages[-1].startswith("writing files"):  # everything is computed by then
        messages.append(next(steps)[1])
    assert any("rays" in m for m in messages) and any("thickness texture" in m for m in messages)
    steps.close()
    assert _datablocks(bpy) == before and bake.BAKE_KEY not in obj and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("case", ["camera", "no faces", "bad mm", "topology and no UVs"])
def test_bad_input_changes_nothing(scene, bpy_module, tmp_path, case):
    from skin_shading.blender import bake
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    kw = {"out_dir": str(tmp_path)}
    obj = _sphere(bpy)
    if case == "camera":
        bpy.ops.object.camera_add()
        obj = bpy.context.active_object
    elif case == "no faces":
        mesh = bpy.data.meshes.new("edges")
        mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
        obj = bpy.data.objects.new("Edges", mesh)
        scene.collection.objects.link(obj)
    elif case == "bad mm":
        kw["mm_per_unit"] = float("nan")
    else:  # a new UV map is needed, but the modifiers change the topology
        obj.data.uv_layers.remove(obj.data.uv_layers[0])
        obj.modifiers.new("sub", "SUBSURF").levels = 1
    before = _datablocks(bpy)
    with pytest.raises(SkinShadingError) as info:
        bake.bake(obj, _settings(**kw), scene)
    assert _datablocks(bpy) == before and list(tmp_path.iterdir()) == []
    assert bake.BAKE_KEY not in obj
    expected = {"camera": "mesh", "no faces": "no faces", "bad mm": "millimetres per unit",
                "topology and no UVs": "modifiers change its topology"}[case]
    assert expected in str(info.value)


def test_cli_bakes_thickness(bpy_module, tmp_path, capsys):
    from skin_shading.blender import bake_cli

    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    _sphere(bpy, 1.0)
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = tmp_path / "out"
    out.mkdir()
    args = [str(blend), "--object", "Sphere", "--out", str(out), "--size", "32", "--mm-per-unit", "10",
            "--maps", "thickness"]
    assert bake_cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "thickness (mm" in printed and (out / "Sphere_thickness.exr").is_file()
    assert bake_cli.main(args) == 2 and "overwrite" in capsys.readouterr().err


def test_panel_checkbox_bakes_thickness(scene, bpy_module):
    import skin_shading
    from skin_shading.blender import bake

    bpy = bpy_module
    skin_shading.register()
    try:
        obj = _sphere(bpy)
        settings = scene.skin_shading
        assert settings.bake_thickness is False  # optional, off by default
        settings.bake_size, settings.bake_curvature, settings.bake_normals = 32, False, False
        settings.bake_thickness = True
        assert bpy.ops.skin_shading.bake() == {"FINISHED"}
        record = json.loads(obj[bake.BAKE_KEY])
        assert record["thickness_image"] == "Sphere Thickness" and record["curvature_image"] is None
    finally:
        skin_shading.unregister()


def test_scanned_head_thickness(bpy_module, shared_assets):
    """The scanned head at 1024^2: thin ears and eyelids, closed enough that rays hit; time printed."""
    from skin_shading.blender import bake
    from evaluation import demo

    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(shared_assets)
    start = time.perf_counter()
    result = bake.bake(head, bake.BakeSettings(size=1024, mm_per_unit=demo.HEAD_MM_PER_UNIT, maps=("thickness",)),
                       bpy.context.scene)
    seconds = time.perf_counter() - start
    stats = result.thickness_stats
    print(f"head thickness bake at 1024^2: {seconds:.2f} s", {k: round(v, 3) for k, v in result.seconds.items()},
          stats)
    assert stats["no_hit_fraction"] < 0.05 and stats["vertex_no_hit_fraction"] < 0.05
    assert 0.0 < stats["fraction_below_3mm"] < 0.05  # ears, eyelids, nostrils
    assert stats["min"] < 3.0 and stats["max"] == pytest.approx(100.0)
    texels = np.empty(1024 * 1024 * 4, dtype=np.float32)
    bpy.data.images[result.thickness_image].pixels.foreach_get(texels)
    codes = texels[0::4]
    from skin_shading.core.thickness import decode_thickness

    texels = decode_thickness(codes[codes > 0])  # the covered texels, mm
    assert 0.005 < (texels < 10.0).mean() < 0.1  # 2.5 % measured: ears, nose, lips, eyelids
    assert seconds < 20.0  # the target is 5 s (bench bake); generous here on a shared machine


def test_scanned_head_subdivided_adaptive_against_exact(bpy_module, shared_assets):
    """The scanned head subdivided twice (424k triangles): the bake's adaptive thickness against every
    vertex cast, mm; the errors and times printed (evaluation.bench_core.bench_thickness_bpy times all
    the levels)."""
    from skin_shading.blender import bake
    from evaluation import demo

    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    head = demo.add_head(shared_assets)
    modifier = head.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = modifier.render_levels = 2
    arrays = bake.mesh_arrays(head, bpy.context.evaluated_depsgraph_get(), demo.HEAD_MM_PER_UNIT)
    try:
        start = time.perf_counter()
        exact = bake.vertex_thickness(head, arrays, adaptive=False)
        middle = time.perf_counter()
        adaptive = bake.vertex_thickness(head, arrays)
        end = time.perf_counter()
    finally:
        arrays.release()
    err = np.abs(adaptive.mm - exact.mm)
    thin = exact.mm < 10.0
    print(f"head x2: {len(err):,} vertices, exact {middle - start:.2f} s, adaptive {end - middle:.2f} s "
          f"({adaptive.rays:,} cast); error max {err.max():.2f} mm, p99 {np.percentile(err, 99):.3f} mm; "
          f"below 10 mm: max {err[thin].max():.2f} mm, p99 {np.percentile(err[thin], 99):.3f} mm")
    assert adaptive.rays < 0.6 * len(err)
    assert np.percentile(err, 99) < 0.6 and np.percentile(err[thin], 99) < 0.3
    assert np.percentile(err[thin], 99.9) < 1.0 and (err > 5.0).mean() < 1e-3
    assert (adaptive.hit != exact.hit).mean() < 1e-3


def test_bench_thickness_bpy_runs(bpy_module, shared_assets):
    from evaluation.bench_core import bench_thickness_bpy

    rows = bench_thickness_bpy((0,), shared_assets)
    assert [row["mode"] for row in rows] == ["exact", "adaptive"]
    exact, adaptive = rows
    assert exact["triangles"] == adaptive["triangles"] == 17_684 and exact["rays"] == exact["vertices"]
    # The unsubdivided head is too coarse for the 4 mm seeds: every vertex is cast, as on the exact path.
    assert adaptive["rays"] == adaptive["vertices"] and adaptive["max_error_mm"] == 0.0
    assert adaptive["seconds"] > 0 and adaptive["longest_step_s"] <= adaptive["seconds"] + 1e-9


def _stepped_sheet(bpy):
    """A flat sheet (the front, at y = 0, facing -y; x, z in [-30, 30] mm, 1 unit = 1 mm) in front of two
    back plates: 2 mm behind it for x < 0 and 20 mm behind it for x > 0.  The front's vertex columns sit
    at x = -3 and +3 around the step, so one band of triangles 6 mm wide spans thin to thick; its UVs
    map x and z linearly onto [0.05, 0.95] (the back plates into a corner the test does not read)."""
    import bmesh

    bm = bmesh.new()
    xs = (-30.0, -21.0, -12.0, -3.0, 3.0, 12.0, 21.0, 30.0)
    zs = tuple(-30.0 + 10.0 * k for k in range(7))
    grid = [[bm.verts.new((x, 0.0, z)) for x in xs] for z in zs]
    for i in range(len(zs) - 1):
        for j in range(len(xs) - 1):
            bm.faces.new((grid[i][j], grid[i][j + 1], grid[i + 1][j + 1], grid[i + 1][j]))  # x then z: normal -y
    for x0, x1, depth in ((-40.0, 0.0, 2.0), (0.0, 40.0, 20.0)):
        corners = [bm.verts.new(p) for p in ((x0, depth, -40.0), (x1, depth, -40.0), (x1, depth, 40.0), (x0, depth, 40.0))]
        bm.faces.new(corners)
    uv = bm.loops.layers.uv.new("UVMap")
    for face in bm.faces:
        for loop in face.loops:
            x, y, z = loop.vert.co
            loop[uv].uv = (0.05 + 0.9 * (x + 30.0) / 60.0, 0.05 + 0.9 * (z + 30.0) / 60.0) if y == 0.0 else (
                0.97 + 0.0002 * x, 0.97 + 0.0002 * z)
    mesh = bpy.data.meshes.new("Stepped Sheet")
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("Stepped Sheet", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def test_a_thin_to_thick_step_fades_over_the_triangles_not_within_a_texel(scene, bpy_module):
    """The ear close-up's stair-steps (docs/transmission.md, section 3): the baked code across a thin (2 mm)
    to thick (20 mm) step, along a texel row through the 6 mm band of triangles that spans it.  The light
    that leaves a point is the far side's transmittance averaged over the spot it spreads to, so the code
    (which averages as T does) must fall at most linearly over the band: per texel at most
    (c(2 mm) - c(20 mm)) x texel / 6 mm, texel = 60 mm / (0.9 x 128) = 0.52 mm; the lateral spread
    (core.thickness.spread_code, a heat flow) can only lower the steepest slope.  Slack 5 %: the
    texel centres sit anywhere in the band (the slope is constant in it, so only rounding moves it).
    The bake before the fix interpolated the mm linearly and then encoded: exp(-d / 4 mm) of a linear d
    falls c(2) x 18 / 4 / (c(2) - c(20)) = 4.6 times steeper at the thin end, all of the light gone
    within a third of the band: the step the close-up showed, which fails here.  Also: the code keeps
    both levels away from the step (it reaches 90 % of the thin code and falls below 1.1 x the thick one
    beyond the band): the spread is 2 mm, not the 9 mm to the next vertex."""
    from skin_shading.blender import bake
    from skin_shading.core.thickness import encode_thickness

    bpy = bpy_module
    size = 128
    obj = _stepped_sheet(bpy)
    result = bake.bake(obj, _settings(size=size, mm_per_unit=1.0), scene)
    image = bpy.data.images[result.thickness_image]
    pixels = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    code = pixels.reshape(size, size, 4)[..., 0]
    row = code[size // 2 + 10]  # z = 2.6 mm: inside the sheet, away from its rim and the vertex rows
    u = (np.arange(size) + 0.5) / size
    x = (u - 0.05) / 0.9 * 60.0 - 30.0
    thin, thick = float(encode_thickness(2.0)), float(encode_thickness(20.0))
    band = np.abs(x) <= 3.0
    texel_mm = 60.0 / (0.9 * size)
    drops = -np.diff(row[(x > -9.0) & (x < 9.0)])
    assert drops.max() <= 1.05 * (thin - thick) * texel_mm / 6.0, (drops.max(), (thin - thick) * texel_mm / 6.0)
    assert row[(x > -9.0) & (x < -6.0)].min() >= 0.9 * thin
    assert row[(x > 6.0) & (x < 9.0)].max() <= 1.1 * thick + 0.05 * (thin - thick) and band.sum() >= 10


def _grid_mesh(n=81, h=0.25, split_column=None):
    """A flat n x n vertex grid (spacing ``h`` mm, in the x-z plane), each square cut by a diagonal; with
    ``split_column`` the vertices of that column are doubled and the squares to its right use the copies
    (a UV seam: same positions, separate vertices)."""
    x, z = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    vertices = np.stack([x.ravel(), np.zeros(n * n), z.ravel()], axis=1)
    index = np.arange(n * n).reshape(n, n)
    right = index.copy()
    if split_column is not None:
        copies = np.arange(n * n, n * n + n)
        vertices = np.concatenate([vertices, vertices[index[:, split_column]]])
        right[:, split_column] = copies
    triangles = []
    for i in range(n - 1):
        for j in range(n - 1):
            use = right if split_column is not None and j >= split_column else index
            a, b, c, d = use[i, j], use[i, j + 1], use[i + 1, j], use[i + 1, j + 1]
            triangles += [(a, b, d), (a, d, c)]
    return vertices, np.array(triangles), index


def test_spread_code_is_a_gaussian_of_the_stated_width_and_crosses_seams():
    """core.thickness.spread_code is the heat flow to time sigma^2 / 2, whose kernel has variance sigma^2
    per axis.  A unit code at one vertex of a regular grid (0.25 mm, triangulated) must come out with
    total 1 and a standard deviation of 1.5 mm along x and along z: on this grid the graph Laplacian's
    second moment is exact (4 / 6 x (2 h^2 / h^2 + 2 h^2 / 2 h^2) = 2 per unit time and axis), and
    the grid's edge is 10 mm = 6.7 sigma away (mass beyond it ~1e-11); the sub-steps run in float64
    (some 35 of them, each super step amplifying round-off by up to 1 / nu = 20: ~1e-13), so 1e-6,
    also for the mass, which the clip to [0, 1] would raise if the super steps left negative lobes.  Fails with the time taken as sigma^2 (sigma x 1.41) or with a
    rate that ignores the edge lengths (16 times slower at h = 0.25 mm: sigma 0.43 mm).  The same grid split along a column
    (doubled vertices, as at a UV seam) must give the same codes there: fails if the spread stops at
    the seam (a step in the map along every seam)."""
    from skin_shading.core.thickness import LATERAL_SPREAD_MM, spread_code

    assert LATERAL_SPREAD_MM == 2.0  # the bake default (the spread below is the argument)
    vertices, triangles, index = _grid_mesh()
    code = np.zeros(len(vertices))
    code[index[40, 40]] = 1.0
    out = spread_code(code, vertices, triangles, 1.5)
    for axis in (0, 2):  # about the start, 10 mm (the mean by symmetry, checked after)
        spread = math.sqrt((out * (vertices[:, axis] - 10.0) ** 2).sum() / out.sum())
        assert spread == pytest.approx(1.5, rel=1e-6), axis
        assert (out * vertices[:, axis]).sum() == pytest.approx(10.0, abs=1e-6)
    assert out.sum() == pytest.approx(1.0, abs=1e-6)
    split_vertices, split_triangles, _ = _grid_mesh(split_column=42)
    split_code = np.zeros(len(split_vertices))
    split_code[index[40, 40]] = 1.0
    split = spread_code(split_code, split_vertices, split_triangles, 1.5)
    assert np.allclose(split[: len(vertices)], out, atol=1e-9)
    assert np.allclose(split[len(vertices):], out[index[:, 42]], atol=1e-9)  # the copies read as their twins


def _run_counting(steps):
    """(the generator's value, how many steps it yielded)."""
    pieces, value = stepping.drain(steps)
    return value, len(pieces)


def test_a_large_mesh_is_spread_in_steps_by_a_heat_kernel_of_the_same_width(monkeypatch):
    """Above SPREAD_EXPLICIT_MAX_TRIANGLES, spread_code_steps spreads with the curvature's implicit heat solve
    (core.curvature.smooth_field_steps), in steps (the explicit spread_code is one call: fails when the limit
    is ignored).  Its kernel has the same variance sigma^2 per axis (three implicit steps of t / 3 each add
    2 t / 3; the 5-point stencil this grid's cotangent Laplacian is keeps second moments exactly), so a unit
    code at a vertex comes out with a standard deviation of 1.5 mm and its total kept: 1 % (the solver stops
    at a relative residual of 1e-4; fails with the time taken as sigma^2: sigma x 1.41).  The split grid
    (a UV seam) gives the same codes (fails if the spread stops at seams).  A straight step from 1 to 0
    comes out as the Gaussian's within the gap between the two kernels' step responses in the continuum
    ((1 + sigma^2 xi^2 / 6)^-3 against exp(-sigma^2 xi^2 / 2), computed here: 0.022) plus 0.005 for the
    grid and the solver (fails with one implicit step, whose exponential-tailed kernel is 0.04 off at
    one sigma, or with a wrong width)."""
    from skin_shading.core import thickness as thickness_core

    monkeypatch.setattr(thickness_core, "SPREAD_EXPLICIT_MAX_TRIANGLES", 0)
    vertices, triangles, index = _grid_mesh()
    code = np.zeros(len(vertices))
    code[index[40, 40]] = 1.0
    out, steps = _run_counting(thickness_core.spread_code_steps(code, vertices, triangles, 1.5))
    assert steps > 10
    for axis in (0, 2):
        spread = math.sqrt((out * (vertices[:, axis] - 10.0) ** 2).sum() / out.sum())
        assert spread == pytest.approx(1.5, rel=1e-2), axis
    assert out.sum() == pytest.approx(1.0, rel=1e-2)
    split_vertices, split_triangles, _ = _grid_mesh(split_column=42)
    split_code = np.zeros(len(split_vertices))
    split_code[index[40, 40]] = 1.0
    split, _ = _run_counting(thickness_core.spread_code_steps(split_code, split_vertices, split_triangles, 1.5))
    assert np.allclose(split[: len(vertices)], out, atol=1e-9)
    assert np.allclose(split[len(vertices):], out[index[:, 42]], atol=1e-9)

    sigma = 2.0
    edge = 9.875  # between the columns at 9.75 (code 1) and 10 mm (code 0)
    step, _ = _run_counting(thickness_core.spread_code_steps(np.where(vertices[:, 0] < 10.0, 1.0, 0.0), vertices,
                                                             triangles, sigma))
    gaussian = np.array([0.5 * math.erfc((x - edge) / (sigma * math.sqrt(2.0))) for x in vertices[:, 0]])
    n, length = 1 << 15, 200.0
    x = (np.arange(n) - n // 2) * (length / n)
    xi = 2.0 * np.pi * np.fft.fftfreq(n, length / n)
    heaviside = np.fft.fft((x < 0).astype(np.float64))
    rational = np.fft.ifft(heaviside * (1.0 + sigma**2 * xi**2 / 6.0) ** -3).real
    normal = np.fft.ifft(heaviside * np.exp(-0.5 * sigma**2 * xi**2)).real
    near = np.abs(x) < 8.0 * sigma
    gap = float(np.abs(rational - normal)[near].max())
    assert 0.015 < gap < 0.03  # the continuum kernels differ (a check of the reference itself)
    assert np.abs(step - gaussian).max() <= gap + 0.005, (np.abs(step - gaussian).max(), gap)


def test_the_bake_spreads_a_large_meshs_code_too(bpy_module, monkeypatch):
    """The bake's code per vertex above the explicit spread's limit (issue 25 left meshes of over 300k
    triangles unspread, with a note): spread (the thin-to-thick step softened), by the implicit path
    (fails with the old limit back, or with the code left as encoded)."""
    from types import SimpleNamespace

    from skin_shading.blender import bake
    from skin_shading.core import thickness as thickness_core

    n = 12  # a 12 x 12 grid, 0.5 mm apart, thin (2 mm) on one half and thick (20 mm) on the other
    x, y = np.meshgrid(np.arange(n) * 0.5, np.arange(n) * 0.5)
    vertices = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    quads = np.array([(r * n + c, r * n + c + 1, (r + 1) * n + c + 1, (r + 1) * n + c)
                      for r in range(n - 1) for c in range(n - 1)])
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    mm = np.where(vertices[:, 0] < 2.75, 2.0, 20.0)
    thick = SimpleNamespace(mm=mm, hit=np.ones(n * n, dtype=bool))
    arrays = SimpleNamespace(triangles=triangles, vertices_mm=vertices)
    plain = thickness_core.encode_thickness(mm)
    explicit = thickness_core.spread_code(plain, vertices, triangles, thickness_core.LATERAL_SPREAD_MM)
    monkeypatch.setattr(thickness_core, "SPREAD_EXPLICIT_MAX_TRIANGLES", len(triangles) - 1)
    spread = bake.thickness_code_per_vertex(thick, arrays)
    assert np.abs(spread - plain).max() > 0.05  # spread: the step is softened
    implicit, _ = _run_counting(thickness_core.spread_code_steps(plain, vertices, triangles,
                                                                 thickness_core.LATERAL_SPREAD_MM))
    np.testing.assert_allclose(spread, implicit, atol=1e-12)
    assert np.abs(spread - explicit).max() > 1e-3  # (the implicit path, not the explicit one)


def test_a_large_bake_spreads_the_code_with_the_curvatures_solve(scene, bpy_module, monkeypatch):
    """Above the explicit spread's limit, a bake of curvature and thickness spreads the code with the
    curvature's heat system (``also_smooth``: the mesh prepared and the multigrid built once; the rays
    cast first).  A flattened sphere (6 mm through at the middle, thinning to the rim): the thickness map
    as far from the converged spread (the multigrid to 1e-8) as the spread on its own gives, within a
    factor 2; the curvature map bitwise the same; the progress still rising (fails with the curvature's
    own sigma, 2.5 mm, used for the code: 9.2e-3 from the converged map against 2.2e-5 for the spread on its own,
    3.5e-5 shared; the code spans 0.135 over the disc)."""
    from skin_shading.blender import bake
    from skin_shading.core import curvature as curvature_core

    bpy = bpy_module
    monkeypatch.setattr(th, "SPREAD_EXPLICIT_MAX_TRIANGLES", 0)
    obj = _sphere(bpy, 2.0)
    obj.scale = (1.0, 1.0, 0.15)
    bpy.ops.object.transform_apply(scale=True)

    def baked(name):
        progress = []
        result = bake.bake(obj, _settings(maps=("curvature", "thickness"), mm_per_unit=5.0), scene,
                           progress=lambda f, m: progress.append((f, m)))
        thickness = bpy.data.images[result.thickness_image]
        curvature = bpy.data.images[result.curvature_image]
        out = {}
        for key, image in (("thickness", thickness), ("curvature", curvature)):
            pixels = np.empty(SIZE * SIZE * 4, dtype=np.float32)
            image.pixels.foreach_get(pixels)
            out[key] = pixels.reshape(SIZE, SIZE, 4)[..., 0]
        for image in (thickness, curvature):
            bpy.data.images.remove(image)
        out["uv_map"] = result.uv_map
        return out, progress

    shared, progress = baked("shared")
    fractions = [f for f, _ in progress]
    bad = [(progress[i], progress[i + 1]) for i in range(len(progress) - 1) if fractions[i + 1] < fractions[i]]
    assert not bad, bad[:3]
    assert any(m.startswith("curvature: smoothing the thickness code") for _, m in progress)
    monkeypatch.setattr(bake, "_spread_with_curvature", lambda *a: False)
    own, progress = baked("own")
    assert not any(m.startswith("curvature: smoothing the thickness code") for _, m in progress)
    monkeypatch.setattr(curvature_core, "_MG_RTOL", 1e-8)
    converged, _ = baked("converged")
    mask = _covered(bpy, obj, shared["uv_map"], SIZE)
    np.testing.assert_array_equal(shared["curvature"], own["curvature"])
    assert np.ptp(converged["thickness"][mask]) > 0.1  # (the code varies across the disc)
    own_error = np.abs(own["thickness"] - converged["thickness"])[mask].max()
    shared_error = np.abs(shared["thickness"] - converged["thickness"])[mask].max()
    assert shared_error <= 2.0 * own_error + 1e-6, (shared_error, own_error)
