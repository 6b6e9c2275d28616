"""Principal curvatures, the doubled-angle direction encoding, smoothing as a length in mm, Catmull-Clark,
and the curvature study (skin_shading.core.curvature, curvature_study, meshgen); the bake's curvature
settings in bpy at the end.

Analytic references: a cylinder of radius r has k1 = 1/r around the axis, k2 = 0 along it; an
ellipsoid x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 (a > b > c) has k = a/b^2, a/c^2 at (a, 0, 0) (the larger
bending towards z), b/a^2, b/c^2 at (0, b, 0), c/a^2, c/b^2 at (0, 0, c); the saddle
z = (x^2 - y^2) / (2R) has k1 = -k2 = 1/R at the origin, the convex one (bending away from the +z
normal) along y.
"""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest

from evaluation import curvature_study as cs
from evaluation import groundtruth, meshgen
from skin_shading.core import curvature as cv
from skin_shading.core import lut


def quiet(fn, *args, **kwargs):
    """Call fn, failing the test on any warning (clean meshes must not warn)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


def angle_deg(a, b):
    """Angle between unsigned directions (rows), degrees."""
    c = np.abs((a * b).sum(-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, 0.0, 1.0)))


# --- principal curvatures on analytic surfaces --------------------------------------------------


@pytest.mark.parametrize("r", [3.0, 10.0])
def test_cylinder_k1_is_one_over_r_around_the_axis(r):
    v, f = meshgen.cylinder(r, 12.0 * r, 96)
    pc = quiet(cv.principal_curvatures, v, f)
    inner = np.abs(v[:, 2]) < 3.0 * r  # away from the open ends
    np.testing.assert_allclose(pc.k1[inner] * r, 1.0, rtol=1e-3)
    assert np.abs(pc.k2[inner]).max() * r < 1e-3
    around = np.stack([-v[:, 1], v[:, 0], np.zeros(len(v))], axis=1)
    assert angle_deg(pc.d1[inner], around[inner]).max() < 0.1
    assert np.abs((pc.d1 * pc.normal).sum(1)).max() < 1e-9  # tangent to the vertex normal
    np.testing.assert_allclose(np.linalg.norm(pc.d1, axis=1), 1.0, rtol=1e-12)
    # The measures: mean is half, max the full 1/r.
    np.testing.assert_allclose(quiet(cv.vertex_curvature, v, f, measure="max")[inner] * r, 1.0, rtol=1e-3)
    np.testing.assert_allclose(quiet(cv.vertex_curvature, v, f)[inner] * r, 0.5, rtol=1e-3)


def test_sphere_is_umbilic_and_its_sign_follows_the_winding():
    r = 2.0
    v, f = meshgen.icosphere(r, 4)
    pc = quiet(cv.principal_curvatures, v, f)
    np.testing.assert_allclose(pc.k1 * r, 1.0, rtol=1e-4)
    np.testing.assert_allclose(pc.k2 * r, 1.0, rtol=1e-4)
    inward = quiet(cv.principal_curvatures, v, f[:, ::-1])
    np.testing.assert_allclose(inward.k1 * r, -1.0, rtol=1e-4)
    np.testing.assert_allclose(inward.normal, -pc.normal, atol=1e-12)


ELLIPSOID = (30.0, 15.0, 8.0)


@pytest.fixture(scope="module")
def ellipsoid():
    v, f = meshgen.ellipsoid(*ELLIPSOID, subdivisions=5)
    return v, f, quiet(cv.principal_curvatures, v, f)


@pytest.mark.parametrize("pole, k1, k2, d1, rtol", [
    ((0, 0, 8), 8 / 15**2, 8 / 30**2, (0, 1, 0), 0.005),
    ((0, 0, -8), 8 / 15**2, 8 / 30**2, (0, 1, 0), 0.005),
    ((0, 15, 0), 15 / 8**2, 15 / 30**2, (0, 0, 1), 0.02),
    ((0, -15, 0), 15 / 8**2, 15 / 30**2, (0, 0, 1), 0.02),
    # The tips: radius of curvature 2.1 mm on 0.65 mm edges (3 edges), so looser.
    ((30, 0, 0), 30 / 8**2, 30 / 15**2, (0, 0, 1), 0.05),
    ((-30, 0, 0), 30 / 8**2, 30 / 15**2, (0, 0, 1), 0.05),
])
def test_ellipsoid_at_its_poles(ellipsoid, pole, k1, k2, d1, rtol):
    v, f, pc = ellipsoid
    i = int(np.argmin(np.linalg.norm(v - np.array(pole, dtype=float), axis=1)))
    assert np.linalg.norm(v[i] - pole) < 1e-9  # the icosphere has vertices on the axes
    assert pc.k1[i] == pytest.approx(k1, rel=rtol)
    assert pc.k2[i] == pytest.approx(k2, rel=rtol)
    assert angle_deg(pc.d1[i], np.array(d1, dtype=float)) < 3.0


def test_ellipsoid_everywhere_against_the_analytic_field(ellipsoid):
    v, f, pc = ellipsoid
    k1, k2, d1, nrm = cs.ellipsoid_principal(v, ELLIPSOID)
    scale = k1.max()
    assert np.percentile(np.abs(pc.k1 - k1), 95) < 0.01 * scale
    assert np.percentile(np.abs(pc.k2 - k2), 95) < 0.01 * scale
    aniso = (k1 - k2) > 0.05 * scale
    assert np.percentile(angle_deg(pc.d1[aniso], d1[aniso]), 90) < 5.0
    assert np.abs(1.0 - (pc.normal * nrm).sum(1)).max() < 1e-3


def test_saddle_origin_and_field():
    R = 10.0
    v, f = meshgen.saddle(R, 12.0, 0.25)
    pc = quiet(cv.principal_curvatures, v, f)
    i = int(np.argmin(np.linalg.norm(v, axis=1)))
    assert pc.k1[i] * R == pytest.approx(1.0, rel=0.01)
    assert pc.k2[i] * R == pytest.approx(-1.0, rel=0.01)
    assert angle_deg(pc.d1[i], np.array([0.0, 1.0, 0.0])) < 1.0  # the convex direction
    k1, k2, d1, nrm = cs.saddle_principal(v, R)
    assert pc.normal[i] @ nrm[i] > 1.0 - 1e-9
    inner = cs.border_distance(v, f) > 2.0
    assert np.abs(pc.k1 - k1)[inner].max() * R < 0.01
    assert np.abs(pc.k2 - k2)[inner].max() * R < 0.01
    assert angle_deg(pc.d1[inner], d1[inner]).max() < 1.0


def test_principal_curvatures_scale_and_measures():
    v, f = meshgen.torus(10.0, 3.0, 64, 32)
    pc = quiet(cv.principal_curvatures, v, f)
    for s in (1e-3, 2.0**20):
        ps = quiet(cv.principal_curvatures, v * s, f)
        np.testing.assert_allclose(ps.k1 * s, pc.k1, rtol=1e-9, atol=1e-12 * np.abs(pc.k1).max())
        np.testing.assert_allclose(ps.k2 * s, pc.k2, rtol=1e-9, atol=1e-12 * np.abs(pc.k1).max())
        assert angle_deg(ps.d1, pc.d1).max() < 1e-4
    # Torus: k1 = 1/a (tube) everywhere; the inner equator is a saddle (k2 < 0).
    np.testing.assert_allclose(pc.k1 * 3.0, 1.0, rtol=0.01)
    assert pc.k2.min() < 0 < pc.k2.max()
    np.testing.assert_allclose(pc.largest(), np.maximum(np.abs(pc.k1), np.abs(pc.k2)))
    np.testing.assert_allclose(pc.mean, quiet(cv.vertex_curvature, v, f, signed=True), rtol=1e-12)
    with pytest.raises(ValueError, match="measure"):
        cv.vertex_curvature(v, f, measure="gauss")
    with pytest.raises(ValueError, match="not both"):
        cv.vertex_curvature(v, f, 2, smoothing_mm=1.0)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="smoothing_mm"):
            cv.principal_curvatures(v, f, smoothing_mm=bad)
    with pytest.raises(ValueError, match="mm_per_unit"):
        cv.vertex_curvature(v, f, smoothing_mm=1.0, mm_per_unit=0.0)


def test_principal_curvatures_repairs_like_vertex_curvature():
    v, f = meshgen.icosphere(1.0, 3)
    v2 = np.vstack([v, [[5.0, 0, 0]]])
    f2 = np.vstack([f, [0, 0, 1]])
    with pytest.warns(cv.CurvatureWarning, match=r"principal_curvatures repaired.*1 faces with a repeated.*1 loose"):
        pc = cv.principal_curvatures(v2, f2, smoothing_mm=0.5)
    assert np.isfinite(pc.k1).all() and np.isfinite(pc.d1).all()
    assert pc.k1[-1] == pc.k2[-1] == 0.0 and (pc.d1[-1] == 0).all()
    np.testing.assert_allclose(pc.k1[:-1], 1.0, rtol=0.01)
    empty = cv.principal_curvatures(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    assert empty.k1.shape == (0,) and empty.d1.shape == (0, 3)


# --- the doubled-angle encoding ---------------------------------------------------------------


def random_frames(rng, n):
    normal = rng.standard_normal((n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    t, b = cv._frames(normal)
    return t, b, normal


def random_principal(rng, n, normal):
    k = np.sort(rng.uniform(-0.5, 1.0, (n, 2)), axis=1)[:, ::-1]
    t, b = cv._frames(normal)
    psi = rng.uniform(-np.pi, np.pi, n)
    d1 = np.cos(psi)[:, None] * t + np.sin(psi)[:, None] * b
    return cv.PrincipalCurvatures(k[:, 0], k[:, 1], d1, normal)


def rotate_frame(t, b, angle):
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return c * t + s * b, -s * t + c * b


def test_encoding_round_trip_and_sign_invariance():
    rng = np.random.default_rng(3)
    n = 2000
    _, _, normal = random_frames(rng, n)
    pc = random_principal(rng, n, normal)
    t, b = rotate_frame(*cv._frames(normal), rng.uniform(0, 2 * np.pi, n))  # any frame
    enc = cv.encode_direction(pc, t, b)
    k1, k2, psi = cv.principal_from_encoded(enc)
    np.testing.assert_allclose(k1, pc.k1, atol=1e-12)
    np.testing.assert_allclose(k2, pc.k2, atol=1e-12)
    d1 = np.cos(psi)[:, None] * t + np.sin(psi)[:, None] * b
    aniso = pc.k1 - pc.k2 > 1e-6
    assert angle_deg(d1[aniso], pc.d1[aniso]).max() < 1e-4
    flipped = cv.PrincipalCurvatures(pc.k1, pc.k2, -pc.d1, pc.normal)
    np.testing.assert_array_equal(cv.encode_direction(flipped, t, b), enc)


def test_decoding_is_eulers_formula_in_any_frame():
    rng = np.random.default_rng(4)
    n = 2000
    _, _, normal = random_frames(rng, n)
    pc = random_principal(rng, n, normal)
    light = rng.standard_normal((n, 3))
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    # Independently: phi is the angle between d1 and the light's tangent-plane projection.
    lt = light - (light * normal).sum(1)[:, None] * normal
    cos_phi = (lt * pc.d1).sum(1) / np.linalg.norm(lt, axis=1)
    expected = pc.k1 * cos_phi**2 + pc.k2 * (1.0 - cos_phi**2)
    np.testing.assert_allclose(pc.along(light), expected, atol=1e-9)
    for angle in (0.0, 0.7, 2.0):
        t, b = rotate_frame(*cv._frames(normal), np.full(n, angle))
        enc = cv.encode_direction(pc, t, b)
        got = cv.decode_direction(enc, np.stack([(light * t).sum(1), (light * b).sum(1)], axis=1))
        np.testing.assert_allclose(got, expected, atol=1e-9)


def test_encoding_is_linear_so_filtering_is_exact():
    rng = np.random.default_rng(5)
    n = 500
    _, _, normal = random_frames(np.random.default_rng(6), 1)
    normal = np.repeat(normal, n, axis=0)
    t, b = cv._frames(normal)
    pa, pb = random_principal(rng, n, normal), random_principal(rng, n, normal)
    ea, eb = cv.encode_direction(pa, t, b), cv.encode_direction(pb, t, b)
    lt = rng.standard_normal((n, 2))
    w = rng.uniform(0, 1, n)[:, None]
    mixed = cv.decode_direction(w * ea + (1 - w) * eb, lt)
    np.testing.assert_allclose(mixed, w[:, 0] * cv.decode_direction(ea, lt) + (1 - w[:, 0]) * cv.decode_direction(eb, lt),
                               atol=1e-12)
    # Two texels with perpendicular directions and equal curvatures filter to an umbilic: k = H for any light.
    k = np.full(n, 0.3)
    c1 = cv.PrincipalCurvatures(k, np.zeros(n), t, normal)
    c2 = cv.PrincipalCurvatures(k, np.zeros(n), b, normal)
    avg = 0.5 * (cv.encode_direction(c1, t, b) + cv.encode_direction(c2, t, b))
    np.testing.assert_allclose(cv.decode_direction(avg, lt), 0.15, atol=1e-12)
    # A light along the normal reads H; just off it the direction fades in continuously.
    e = cv.encode_direction(pa, t, b)
    np.testing.assert_allclose(cv.decode_direction(e, np.zeros((n, 2))), pa.mean, atol=1e-15)
    tiny = cv.decode_direction(e, np.full((n, 2), 1e-9))
    np.testing.assert_allclose(tiny, pa.mean, atol=1e-9)


def test_saddle_rules():
    k = np.array([-0.2, 0.0, 0.3])
    np.testing.assert_array_equal(cv.lut_curvature(k, "clamp"), [0.0, 0.0, 0.3])
    np.testing.assert_array_equal(cv.lut_curvature(k, "abs"), [0.2, 0.0, 0.3])
    with pytest.raises(ValueError, match="rule"):
        cv.lut_curvature(k, "mirror")


def test_on_a_saddle_abs_is_closer_to_the_ground_truth_than_clamping():
    """Lit towards its concave direction, k(phi) < 0 where the light falls off: clamping reads the
    flat row (no scattering), |k| the convex row of the same radius, which the surface integral
    agrees with (measured: RMS 1.7e-3 against 3.4e-3, docs/curvature.md)."""
    R = 10.0
    v, f = meshgen.saddle(R, 14.0, 0.5)
    nrm = cs.saddle_principal(v, R)[3]
    pc = quiet(cv.principal_curvatures, v, f)
    light = cs._unit([math.sin(math.radians(60)), 0.0, math.cos(math.radians(60))])
    ndotl = nrm @ light
    truth = groundtruth.surface_diffusion(v, f, np.maximum(ndotl, 0.0))
    keep = cs.border_distance(v, f) > cs.BORDER_MM * 0.6
    table = lut.generate(256, 256)
    k = pc.along(light)
    err = {rule: np.sqrt(np.mean((table.sample(ndotl, cv.lut_curvature(k, rule)) - truth)[keep] ** 2))
           for rule in cv.SADDLE_RULES}
    flat = np.sqrt(np.mean((np.maximum(ndotl, 0)[:, None] - truth)[keep] ** 2))
    assert err["abs"] < 0.7 * err["clamp"]
    assert err["clamp"] == pytest.approx(flat, rel=0.05)  # clamped: the flat row nearly everywhere


# --- smoothing as a length on the surface --------------------------------------------------------


@pytest.mark.parametrize("solver", ["jacobi", "multigrid"])
def test_heat_kernel_has_the_asked_standard_deviation_in_mm(solver):
    """An impulse on a flat patch spreads into a bump of variance 2 sigma^2 (sigma per axis), its
    area-weighted integral kept.  The exact operator is an M-matrix: no negative lobes; the Jacobi
    path's Krylov iterates reach only as far as its iterations, so its far field stays >= 0 too, while
    the multigrid's coarse corrections leave an error of its tolerance everywhere (1e-6 of the peak
    here, where the exact value is ~0)."""
    v, f = meshgen.lattice_patch(20.0, 0.5)
    sigma = 2.0
    p = cv._prepare(v, f)
    i = int(np.argmin(np.linalg.norm(v, axis=1)))
    u = np.zeros(len(v))
    u[i] = 1.0 / p.a_mix[i]
    edges = cv._smoothing_weights(p)
    out = cv._heat(u, p, edges, math.ldexp(sigma, -p.exponent), solver=solver)
    mass = p.a_mix  # normalised units, as u
    assert (out * mass).sum() == pytest.approx(1.0, rel=1e-5)
    r2 = ((v[:, :2] - v[i, :2]) ** 2).sum(1)
    assert (out * mass * r2).sum() == pytest.approx(2.0 * sigma**2, rel=0.03)
    if solver == "jacobi":
        assert out.min() >= -1e-12  # an M-matrix: no negative lobes
    else:
        assert out.min() >= -1e-5 * out.max()


def test_smoothing_mm_is_in_mm_whatever_the_mesh_unit():
    v, f = meshgen.bumpy_sphere(20.0, 3, 0.08, 6.0)  # in mm
    for fn in (cv.vertex_curvature, lambda *a, **k: cv.principal_curvatures(*a, **k).k1):
        in_mm = quiet(fn, v, f, smoothing_mm=3.0)
        in_m = quiet(fn, v / 1000.0, f, smoothing_mm=3.0, mm_per_unit=1000.0) / 1000.0  # 1/m -> 1/mm
        # The multigrid's cycle runs in float32: the two solves agree to their convergence, not to the last
        # bit.  1e-6 of the peak is 100x tighter than the solves' tolerance (_MG_RTOL); a unit mistake
        # (mm read as m, or the smoothing's reach off by 1000) changes values by the peak's order.
        np.testing.assert_allclose(in_m, in_mm, rtol=1e-6, atol=1e-6 * np.abs(in_mm).max())
        assert np.abs(in_mm - quiet(fn, v, f, smoothing_mm=1.0)).max() > 0.01 * np.abs(in_mm).max()


def test_smoothing_keeps_a_cylinders_direction_field(monkeypatch):
    """The doubled-angle field is transported between the vertices' tangent frames: around a 3 mm
    cylinder the direction turns with the surface, and a 5 mm smoothing must not shrink k1, whatever
    frames the code picks (here turned at random per vertex: without the transport the field would
    average to nothing)."""
    r = 3.0
    v, f = meshgen.cylinder(r, 40.0, 64)
    inner = np.abs(v[:, 2]) < 5.0
    pc = quiet(cv.principal_curvatures, v, f, smoothing_mm=5.0)
    np.testing.assert_allclose(pc.k1[inner] * r, 1.0, rtol=2e-3)
    assert np.abs(pc.k2[inner]).max() * r < 2e-3
    frames = cv._frames
    rng = np.random.default_rng(11)

    def turned(normals):
        t, b = frames(normals)
        return rotate_frame(t, b, rng.uniform(0.0, 2.0 * np.pi, len(normals)))

    monkeypatch.setattr(cv, "_frames", turned)
    other = quiet(cv.principal_curvatures, v, f, smoothing_mm=5.0)
    np.testing.assert_allclose(other.k1, pc.k1, rtol=1e-4)
    assert angle_deg(other.d1[inner], pc.d1[inner]).max() < 0.1


def test_smoothing_removes_noise_and_keeps_the_mean():
    v, f = meshgen.icosphere(10.0, 5)
    rng = np.random.default_rng(7)
    noisy = v * (1.0 + 0.002 * rng.standard_normal(len(v)))[:, None]
    raw = quiet(cv.vertex_curvature, noisy, f, signed=True)
    smooth = quiet(cv.vertex_curvature, noisy, f, signed=True, smoothing_mm=1.5)
    assert smooth.std() < 0.03 * raw.std()
    assert smooth.mean() * 10.0 == pytest.approx(1.0, abs=0.01)
    pc = quiet(cv.principal_curvatures, noisy, f, smoothing_mm=1.5)
    assert np.median(pc.anisotropy) * 10.0 < 0.01  # noise directions disagree: |a| -> 0


def subdivision_spreads(v, f, smoothing_mm, measure, keys=("p50_area", "p90_area")):
    rows = cs.subdivision_check(v, f, smoothing_mm, (0, 1, 2), measure)
    return {k: cs.spread(rows, k) for k in keys}, rows


@pytest.mark.parametrize("measure", ["mean", "max"])
def test_synthetic_mesh_gives_the_same_curvature_after_catmull_clark(measure):
    v, f = meshgen.bumpy_sphere(20.0, 3, 0.08, 6.0)
    spreads, _ = subdivision_spreads(v, f, 6.0, measure, ("p50", "p90", "p50_area", "p90_area"))
    assert max(spreads.values()) < 0.02, spreads


def test_iterations_do_not_survive_catmull_clark():
    """What the test above guards against: 8 1-ring iterations reach a quarter as far after two levels."""
    v, f = meshgen.bumpy_sphere(20.0, 3, 0.08, 6.0)
    p90 = []
    for level in range(3):
        vv, ff = (v, f) if level == 0 else meshgen.catmull_clark(v, f, level)
        p90.append(np.percentile(quiet(cv.vertex_curvature, vv, ff, 8), 90))
    assert (max(p90) - min(p90)) / min(p90) > 0.05


@pytest.fixture(scope="module")
def head(shared_assets):
    path = shared_assets / "LeePerrySmith.glb"
    if not path.is_file():
        pytest.skip(f"scanned head not found at {path}; set SKIN_SHADING_ASSETS")
    return cs.load_head(path)


@pytest.mark.assets
def test_head_loads_closed_at_its_true_scale(head):
    v, f = head
    assert v.shape == (8844, 3) and f.shape == (17684, 3)
    assert np.isinf(cs.border_distance(v, f)).all()
    n = len(v)
    a, b = f.ravel(), np.roll(f, -1, axis=1).ravel()
    _, counts = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    assert (counts == 2).all()  # welded, closed
    assert np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)) == pytest.approx(2.5, abs=0.1)
    assert 350 < np.ptp(v[:, 0]) < 420  # mm: the bust's shoulder width


@pytest.mark.assets
@pytest.mark.slow
def test_head_gives_the_same_curvature_after_catmull_clark(head):
    """At three median edges (7.5 mm), the head's smoothed curvature agrees within 5 % at its own
    resolution and after one and two Catmull-Clark levels, for both baked measures (the largest
    principal curvature and the mean): medians and 90th percentiles of the surface (area-weighted;
    counted per vertex, the detailed regions dominate, where subdivision rounds the scan the most:
    docs/curvature.md has both).  About 20 s: the twice-subdivided head has 212,210 vertices."""
    v, f = head
    stats = {"max": [], "mean": []}
    for level in range(3):
        vv, ff = (v, f) if level == 0 else meshgen.catmull_clark(v, f, level)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", cv.CurvatureWarning)
            pc = cv.principal_curvatures(vv, ff, smoothing_mm=7.5)
        area = groundtruth.vertex_areas(vv, ff)
        stats["max"].append(cs.weighted_percentile(pc.largest(), area, [50, 90]))
        stats["mean"].append(cs.weighted_percentile(np.abs(pc.mean), area, [50, 90]))
    for measure, rows in stats.items():
        rows = np.array(rows)
        spread = (rows.max(axis=0) - rows.min(axis=0)) / rows.min(axis=0)
        assert spread.max() < 0.05, (measure, rows, spread)


# --- Catmull-Clark --------------------------------------------------------------------------------


def cube():
    v = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    return v, quads


def signed_volume(v, f):
    t = np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]]) if f.shape[1] == 4 else f
    return np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6.0


def test_catmull_clark_of_a_cube():
    v, f = cube()
    assert signed_volume(v, f) == pytest.approx(8.0)  # outward
    v1, f1 = meshgen.catmull_clark(v, f)
    assert v1.shape == (8 + 12 + 6, 3) and f1.shape == (24, 4)
    np.testing.assert_allclose(np.abs(v1[:8]), 5.0 / 9.0)  # (Q + 2R + (n - 3) P) / n, n = 3
    edge_points = v1[8:20]
    np.testing.assert_allclose(np.sort(np.abs(edge_points), axis=1), np.tile([0.0, 0.75, 0.75], (12, 1)))
    np.testing.assert_allclose(np.sort(np.abs(v1[20:]), axis=1), np.tile([0.0, 0.0, 1.0], (6, 1)))
    assert signed_volume(v1, f1) > 0  # winding kept
    v3, f3 = meshgen.catmull_clark(v, f, 3)
    r = np.linalg.norm(v3, axis=1)
    assert r.max() / r.min() < 1.2  # on its way to the rounded limit surface


def test_catmull_clark_keeps_a_flat_border_flat():
    v, f = meshgen.plane(2.0, 4)
    v2, f2 = meshgen.catmull_clark(v, f, 2)
    assert np.abs(v2[:, 2]).max() == 0.0
    assert np.abs(v2[:, :2]).max() == pytest.approx(1.0)  # the border stays on the square (B-spline of a line)
    corners = np.abs(np.abs(v2[:, :2]) - 1.0).max(axis=1) < 1e-12
    assert corners.sum() == 0  # corners are rounded by the cubic B-spline rule, none left at (1, 1)
    with pytest.raises(ValueError):
        meshgen.catmull_clark(v, np.zeros((3, 5), dtype=np.int64))


# --- the study ----------------------------------------------------------------------------------


def test_gradient_ring_is_exact_on_a_cylinder_lit_from_any_direction():
    """On a cylinder the irradiance is s * saturate(cos theta) around the circumference, s the light's
    part across the axis: the gradient ring recovers k = 1/r and s; k(phi) and the others do not."""
    r = 3.0
    v, f = meshgen.cylinder(r, 30.0, 64)
    nrm = np.stack([v[:, 0], v[:, 1], np.zeros(len(v))], axis=1) / r
    pc = quiet(cv.principal_curvatures, v, f)
    inner = np.abs(v[:, 2]) < 5.0
    for alpha in (80.0, 45.0, 20.0):
        light = cs._unit([math.sin(math.radians(alpha)), 0.01, math.cos(math.radians(alpha))])
        ndotl = nrm @ light
        nl_s, k, s = cs.gradient_ring(pc, light, ndotl)
        across = math.sqrt(1.0 - light[2] ** 2)
        np.testing.assert_allclose(s[inner], across, rtol=0.01)  # k2 is 1e-4 k1, not 0
        np.testing.assert_allclose(k[inner] * r, 1.0, rtol=1e-3)
        np.testing.assert_allclose(nl_s * s, ndotl, atol=1e-12)
        kd = pc.along(light)[inner]
        terminator = np.abs(ndotl[inner]) < 0.05
        np.testing.assert_allclose(kd[terminator] * r, across**2, rtol=0.05)  # k(phi) at N.L = 0: sin^2 alpha / r


def test_study_quick_on_the_saddle_runs_and_reports(capsys):
    assert cs.main(["--quick", "--no-head", "--only", "saddle"]) == 0
    out = capsys.readouterr().out
    assert "| saddle R = 10 mm | 60 deg towards x (concave) |" in out
    assert "mean of the surfaces' RMS" in out
    assert "Estimator (unsmoothed)" in out


def test_weighted_percentile():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert cs.weighted_percentile(x, np.ones(4), 50) == pytest.approx(2.5)
    assert cs.weighted_percentile(x, [0.0, 0.0, 1.0, 0.0], [10, 90]).tolist() == [3.0, 3.0]


# --- the bake's curvature settings (bpy) -----------------------------------------------------------


@pytest.fixture
def bake_scene(bpy_module):
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    return bpy_module.context.scene


def _torus(bpy):
    bpy.ops.mesh.primitive_torus_add(major_radius=1.0, minor_radius=0.25, major_segments=96, minor_segments=32)
    return bpy.context.active_object


def test_bake_smoothing_mm_measure_and_direction_map(bake_scene, bpy_module, tmp_path):
    from skin_shading.blender import bake
    from skin_shading.core import imagefile

    bpy = bpy_module
    obj = _torus(bpy)  # at 10 mm per unit: tube radius 2.5 mm, k1 = 0.4 / mm everywhere
    settings = bake.BakeSettings(size=128, mm_per_unit=10.0, maps=("curvature", "curvature_direction"),
                                 out_dir=str(tmp_path), smoothing_mm=1.0)
    assert settings.smoothing is None and settings.curvature_measure == "max"
    result = bake.bake(obj, settings, bake_scene)
    assert result.curvature_stats["p50"] == pytest.approx(0.4, rel=0.02)  # max: the tube's 1/a
    image = bpy.data.images[result.curvature_direction_image]
    px = np.array(image.pixels[:]).reshape(128, 128, 4)
    covered = np.abs(px[..., :3]).sum(-1) > 0
    h, ax, ay = px[..., 0][covered], px[..., 1][covered], px[..., 2][covered]
    k1 = h + np.hypot(ax, ay)
    assert np.median(k1) == pytest.approx(0.4, rel=0.02)
    # The torus' UV tangent runs around the ring (u), d1 around the tube: psi = 90 degrees, so the
    # doubled angle points along -x in tangent space.
    assert np.median(ax) < 0 and np.median(np.abs(ay)) < 0.1 * np.median(np.abs(ax))
    files = {Path(p).name for p in result.files}
    assert "Torus_curvature_direction.exr" in files
    stored = imagefile.read_image(tmp_path / "Torus_curvature_direction.exr")
    assert np.nanmin(stored[..., 1]) < 0  # signed, float
    record = bake.json.loads(obj[bake.BAKE_KEY])
    assert record["curvature_measure"] == "max" and record["curvature_smoothing_mm"] == 1.0
    assert record["curvature_direction_image"] == result.curvature_direction_image
    mean = bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=10.0, maps=("curvature",), smoothing_mm=1.0,
                                            curvature_measure="mean"), bake_scene)
    assert mean.curvature_stats["p50"] < 0.75 * result.curvature_stats["p50"]
    # smoothing_mm is used: the torus' mean curvature varies around the tube (2.5 mm radius).
    raw = bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=10.0, maps=("curvature",), smoothing_mm=0.0,
                                           curvature_measure="mean"), bake_scene)
    wide = bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=10.0, maps=("curvature",), smoothing_mm=5.0,
                                            curvature_measure="mean"), bake_scene)
    assert wide.curvature_stats["p99"] < 0.9 * raw.curvature_stats["p99"]


def test_bake_accepts_the_deprecated_iterations(bake_scene, bpy_module):
    from skin_shading.blender import bake
    from skin_shading.core import curvature as core
    from skin_shading.errors import SkinShadingError

    obj = _torus(bpy_module)
    result = bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=10.0, maps=("curvature",), smoothing=8), bake_scene)
    assert any("deprecated" in note for note in result.notes)
    mesh = obj.data
    v = np.array([vert.co[:] for vert in mesh.vertices]) * 10.0
    mesh.calc_loop_triangles()
    tris = np.array([t.vertices[:] for t in mesh.loop_triangles])
    expected = core.curvature_stats(core.vertex_curvature(v, tris, 8))
    assert result.curvature_stats["p50"] == pytest.approx(expected["p50"], rel=1e-5)
    for bad in ({"smoothing": -1}, {"smoothing": 1.5}, {"smoothing_mm": -2.0}, {"smoothing_mm": float("nan")},
                {"curvature_measure": "gauss"}):
        with pytest.raises(SkinShadingError, match="smoothing|measure"):
            bake.bake(obj, bake.BakeSettings(size=32, mm_per_unit=10.0, maps=("curvature",), **bad), bake_scene)


def test_bake_cli_curvature_options(bpy_module):
    from skin_shading.blender import bake, bake_cli

    parser = bake_cli.build_parser()
    args = parser.parse_args(["in.blend", "--out", "x"])
    assert args.smoothing is None and args.smoothing_mm == bake.DEFAULT_SMOOTHING_MM
    assert args.curvature_measure == bake.DEFAULT_CURVATURE_MEASURE
    args = parser.parse_args(["in.blend", "--out", "x", "--smoothing-mm", "4", "--curvature-measure", "mean",
                              "--smoothing", "3", "--maps", "curvature,curvature_direction"])
    assert (args.smoothing_mm, args.curvature_measure, args.smoothing) == (4.0, "mean", 3)
    assert args.maps == ("curvature", "curvature_direction")
