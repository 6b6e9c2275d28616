"""The heat kernel's fast solver (skin_shading.core.curvature, HEAT_SOLVER = "multigrid") against the
exact one (the Jacobi-preconditioned conjugate gradients it replaced, run to a relative residual of
1e-10), and what makes it fast: an iteration count that does not grow with sigma / h.

Accuracy is measured against the largest |k| of the exact result (the LUT reads curvature from 0 to
its largest value, so this is the error in the LUT's coordinate); 2e-3 is the bound asserted.  The
measured differences are 5e-6 to 7.2e-4 of it (module docstring of curvature.py lists them per shape),
the solver stopping at a residual of 1e-4 of the field's scale; 2e-3 stays below the 0.3 % by which
the exact smoothing itself moves when the same surface is subdivided (test_curvature_measures.py), so
the fast path changes the bake by less than the mesh's resolution does.  A wrong operator in the fast
path fails: sigma twice too large moves the result by 3 % to 50 % of the largest |k| (all shapes but
the cylinder, whose smoothed field is nearly uniform), the mass matrix dropped from the right-hand
side by orders of magnitude.  A wrong preconditioner (coarse levels for the wrong sigma, no coarse
correction, the direction field's coarse levels without their frames) leaves the result right, as it
should, and fails the iteration-count tests instead.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
import stepping

from evaluation import meshgen
from skin_shading.core import curvature as cv

TOLERANCE = 2e-3  # of the largest |k| (see the module docstring)


def exact(monkeypatch, fn, *args, **kwargs):
    """fn on the exact path: Jacobi-preconditioned CG to a relative residual of 1e-10."""
    with monkeypatch.context() as m:
        m.setattr(cv, "HEAT_SOLVER", "jacobi")
        m.setattr(cv, "_CG_RTOL", 1e-10)
        return fn(*args, **kwargs)


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


def noisy(v, f, amount, seed):
    """Vertices moved along their radius by amount (relative), deterministic."""
    rng = np.random.default_rng(seed)
    return v * (1.0 + amount * rng.standard_normal(len(v)))[:, None], f


def sliver_sphere(radius=20.0, level=4, seed=5):
    """An icosphere whose every face is split at a point near one of its edges (one sliver of relative
    height 0.2-2 % in three triangles), projected back onto the sphere, then made bumpy: slivers,
    valences from 3 to 12 and obtuse angles everywhere."""
    v, f = meshgen.icosphere(1.0, level)
    rng = np.random.default_rng(seed)
    m = len(f)
    eps = rng.uniform(0.002, 0.02, m)
    side = rng.integers(0, 3, m)
    t = rng.uniform(0.3, 0.7, m)
    bary = np.zeros((m, 3))
    rows = np.arange(m)
    bary[rows, side] = t * (1 - eps)
    bary[rows, (side + 1) % 3] = (1 - t) * (1 - eps)
    bary[rows, (side + 2) % 3] = eps
    centre = (v[f] * bary[:, :, None]).sum(1)
    centre /= np.linalg.norm(centre, axis=1, keepdims=True)
    k = len(v) + rows
    faces = np.concatenate([np.stack([f[:, 0], f[:, 1], k], 1), np.stack([f[:, 1], f[:, 2], k], 1),
                            np.stack([f[:, 2], f[:, 0], k], 1)])
    verts = np.concatenate([v, centre])
    bump = 1.0 + 0.05 * np.sin(5.0 * verts[:, 0]) * np.cos(4.0 * verts[:, 1])
    return verts * (radius * bump)[:, None], faces


SHAPES = {
    # name: (mesh, smoothing in mm)
    "noisy icosphere r=10": (lambda: noisy(*meshgen.icosphere(10.0, 5), 0.002, 7), 1.5),
    "cylinder r=3": (lambda: meshgen.cylinder(3.0, 40.0, 64), 5.0),
    "bumpy sphere r=20": (lambda: meshgen.bumpy_sphere(20.0, 5, 0.08, 6.0), 2.5),
    "noisy torus 15/5": (lambda: (lambda v, f: (v + 0.01 * np.random.default_rng(3).standard_normal(v.shape), f))(
        *meshgen.torus(15.0, 5.0, 192, 64)), 2.5),
    "sliver sphere r=20": (sliver_sphere, 2.5),
}


def compare(monkeypatch, v, f, sigma, strict=True):
    """(fast, exact) principal curvatures and signed mean curvatures (``strict``: no warning allowed)."""
    call = quiet if strict else (lambda fn, *a, **k: fn(*a, **k))
    fast = call(cv.principal_curvatures, v, f, smoothing_mm=sigma)
    fast_mean = call(cv.vertex_curvature, v, f, smoothing_mm=sigma, signed=True)
    ref = exact(monkeypatch, cv.principal_curvatures, v, f, smoothing_mm=sigma)
    ref_mean = exact(monkeypatch, cv.vertex_curvature, v, f, smoothing_mm=sigma, signed=True)
    return fast, fast_mean, ref, ref_mean


def assert_close(fast, fast_mean, ref, ref_mean, tolerance=TOLERANCE):
    scale = max(np.abs(ref.k1).max(), np.abs(ref.k2).max())
    err = {
        "k1": np.abs(fast.k1 - ref.k1).max() / scale,
        "k2": np.abs(fast.k2 - ref.k2).max() / scale,
        "mean": np.abs(fast_mean - ref_mean).max() / np.abs(ref_mean).max(),
    }
    assert max(err.values()) < tolerance, err
    # the direction, where it means something (anisotropy above 5 % of the largest |k|)
    sel = ref.anisotropy > 0.05 * scale
    if sel.any():
        cos = np.abs((fast.d1[sel] * ref.d1[sel]).sum(1)).clip(0.0, 1.0)
        assert np.degrees(np.arccos(cos)).max() < 1.0
    return err


@pytest.mark.parametrize("shape", list(SHAPES))
def test_fast_path_matches_the_exact_one(monkeypatch, shape):
    make, sigma = SHAPES[shape]
    v, f = make()
    fast, fast_mean, ref, ref_mean = compare(monkeypatch, v, f, sigma)
    raw = quiet(cv.principal_curvatures, v, f)
    assert np.abs(raw.k1 - ref.k1).max() > 10 * TOLERANCE * np.abs(ref.k1).max()  # the smoothing matters here
    assert_close(fast, fast_mean, ref, ref_mean)


def test_fast_path_matches_the_exact_one_on_the_scanned_head(monkeypatch, shared_assets):
    path = shared_assets / "LeePerrySmith.glb"
    if not path.is_file():
        pytest.skip(f"scanned head not found at {path}; set SKIN_SHADING_ASSETS")
    from evaluation import curvature_study as cs

    v, f = cs.load_head(path)
    v, q = meshgen.catmull_clark(v, f, 1)  # 53,054 vertices, 1.25 mm edges: sigma / h = 2
    assert_close(*compare(monkeypatch, v, q, cv.BAKE_SMOOTHING_MM))


def test_two_components_and_loose_vertices(monkeypatch):
    """The mass correction uses one constant for the whole mesh; per component the mean is kept to the
    solver's tolerance, which is what the comparison sees."""
    v1, f1 = noisy(*meshgen.icosphere(8.0, 4), 0.003, 1)
    v2, f2 = noisy(*meshgen.icosphere(3.0, 4), 0.003, 2)
    v = np.concatenate([v1, v2 + [30.0, 0.0, 0.0], [[100.0, 100.0, 100.0]]])
    f = np.concatenate([f1, f2 + len(v1)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cv.CurvatureWarning)  # the loose vertex
        fast, fast_mean, ref, ref_mean = compare(monkeypatch, v, f, 1.0, strict=False)
    assert_close(fast, fast_mean, ref, ref_mean)
    assert fast.k1[-1] == 0.0 and fast_mean[-1] == 0.0


def heat_iterations(monkeypatch):
    """A list that collects the multigrid's iteration count of every solve."""
    counts = []
    steps = cv._fcg_steps

    def counted(*args, **kwargs):
        it = 0
        gen = steps(*args, **kwargs)
        while True:
            try:
                it = next(gen)
            except StopIteration as stop:
                counts.append(it)
                return stop.value
            yield it

    monkeypatch.setattr(cv, "_fcg_steps", counted)
    return counts


def test_iterations_do_not_grow_with_the_resolution(monkeypatch):
    """What makes the cost linear: at sigma / h = 1.6, 3.2 and 6.4 (the same bumpy sphere at three
    icosphere levels) the multigrid's iterations per solve stay level, while the Jacobi path's
    double with every level (its cost grows as (sigma / h) times the vertex count)."""
    mg_its, jacobi_its = [], []
    for level in (4, 5, 6):
        v, f = meshgen.bumpy_sphere(20.0, level, 0.08, 6.0)
        p = cv._prepare(v, f)
        edges = cv._smoothing_weights(p)
        sigma = math.ldexp(2.5, -p.exponent)
        with monkeypatch.context() as m:
            counts = heat_iterations(m)
            fast = cv._heat(p.density, p, edges, sigma)
        mg_its.append(max(counts))
        # the Jacobi path, counted by its operator products
        calls = []
        make = cv._jacobi_operator

        def counting(*args, **kwargs):
            apply = make(*args, **kwargs)

            def counted(u):
                calls.append(1)
                return apply(u)
            return counted

        with monkeypatch.context() as m:
            m.setattr(cv, "_jacobi_operator", counting)
            ref = cv._heat(p.density, p, edges, sigma, solver="jacobi")
        jacobi_its.append(len(calls) / cv.HEAT_STEPS)
        assert np.abs(fast - ref).max() < 1e-2 * np.abs(ref).max()
    assert max(mg_its) <= 10 and mg_its[-1] <= mg_its[0] + 3, (mg_its, jacobi_its)
    assert jacobi_its[-1] > 3 * jacobi_its[0], (mg_its, jacobi_its)


def test_the_direction_field_solves_as_fast_in_any_frames(monkeypatch):
    """The complex (doubled-angle) field's hierarchy carries each aggregate's frame to its members (the
    prolongation's factors): with the vertices' frames turned at random, the connection's coarse
    levels must still represent a smooth field, so the iterations stay as few (without the factors
    they would be those of no coarse levels at all)."""
    r = 3.0
    v, f = meshgen.cylinder(r, 40.0, 96, 120)
    counts = heat_iterations(monkeypatch)
    base = quiet(cv.principal_curvatures, v, f, smoothing_mm=5.0)
    plain = list(counts)
    rng = np.random.default_rng(11)
    frames = cv._frames

    def turned(normals):
        t, b = frames(normals)
        angle = rng.uniform(0.0, 2.0 * np.pi, len(normals))[:, None]
        return np.cos(angle) * t + np.sin(angle) * b, -np.sin(angle) * t + np.cos(angle) * b

    monkeypatch.setattr(cv, "_frames", turned)
    del counts[:]
    other = quiet(cv.principal_curvatures, v, f, smoothing_mm=5.0)
    assert counts and max(counts) <= max(plain) + 2, (plain, counts)
    np.testing.assert_allclose(other.k1, base.k1, rtol=1e-3)


def test_nothing_to_smooth_builds_no_hierarchy(monkeypatch):
    """A sphere: H is constant (the operator leaves it as it is) and the anisotropy is noise of 1e-5
    beside it (the UV sphere's stretched triangles near the poles); neither solve runs an iteration,
    nor builds a hierarchy (the 1-million-triangle benchmark's case), and the result is the exact
    path's to the solver's tolerance (2.4e-5 at the poles, where the exact smoothing spreads that noise)."""
    v, f = meshgen.uv_sphere(100.0, 400, 200)
    built = []
    build = cv._Multigrid.build_steps.__func__

    def spy(cls, fine):
        built.append(fine.n)
        return (yield from build(cls, fine))

    monkeypatch.setattr(cv._Multigrid, "build_steps", classmethod(spy))
    fast = quiet(cv.vertex_curvature, v, f, measure="max", smoothing_mm=2.5)
    assert built == []
    ref = exact(monkeypatch, cv.vertex_curvature, v, f, measure="max", smoothing_mm=2.5)
    np.testing.assert_allclose(fast, ref, rtol=1e-4)
    np.testing.assert_allclose(fast * 100.0, 1.0, rtol=1e-4)


def test_smoothing_keeps_the_area_integral_exactly():
    v, f = noisy(*meshgen.icosphere(10.0, 5), 0.003, 4)
    p = cv._prepare(v, f)
    edges = cv._smoothing_weights(p)
    out = cv._heat(p.density, p, edges, math.ldexp(2.0, -p.exponent))
    np.testing.assert_allclose((out * p.a_mix).sum(), (p.density * p.a_mix).sum(), rtol=1e-12)


def test_steps_generators_report_progress_and_give_the_same_result():
    v, f = meshgen.bumpy_sphere(20.0, 5, 0.08, 6.0)
    direct = quiet(cv.principal_curvatures, v, f, smoothing_mm=2.5)
    pieces, result = stepping.drain(cv.principal_curvatures_steps(v, f, smoothing_mm=2.5))
    fractions = [p[0] for p in pieces]
    assert all(isinstance(m, str) and m for _, m in pieces)
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] == 1.0
    assert len(pieces) >= 20  # the passes over the faces, the setup's levels, every iteration
    for name in ("k1", "k2", "d1", "normal"):
        np.testing.assert_array_equal(getattr(result, name), getattr(direct, name))
    for kwargs in ({"smoothing_mm": 2.5}, {"smoothing_mm": 2.5, "measure": "max"}, {"smoothing": 3}):
        _, out = stepping.drain(cv.vertex_curvature_steps(v, f, **kwargs))
        np.testing.assert_array_equal(out, quiet(cv.vertex_curvature, v, f, **kwargs))


def test_steps_generators_check_their_input_at_the_call():
    with pytest.raises(ValueError, match="shape"):
        cv.principal_curvatures_steps(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="smoothing_mm"):
        cv.principal_curvatures_steps(np.zeros((3, 3)), [[0, 1, 2]], smoothing_mm=-1.0)
    with pytest.raises(ValueError, match="measure"):
        cv.vertex_curvature_steps(np.zeros((3, 3)), [[0, 1, 2]], measure="min")


def test_steps_warn_once_at_the_end():
    v, f = meshgen.uv_sphere(1.0, 16, 8)
    f = np.concatenate([f, [[0, 0, 1]]])  # a repeated index: repaired, reported
    gen = cv.principal_curvatures_steps(v, f, smoothing_mm=0.1)
    with pytest.warns(cv.CurvatureWarning, match="principal_curvatures repaired its input: 1 faces with a repeated"):
        while True:
            try:
                next(gen)
            except StopIteration:
                break


def test_the_bakes_curvature_is_fast_on_a_million_triangles():
    """The benchmark's case (evaluation/bench_core.py, ``bench bake``): 998,000 triangles, 2.5 mm.  The
    bound is loose (a shared 2-core machine: 1.4 s measured, 33 s before the multigrid, whose iteration
    count grew with sigma / h)."""
    from evaluation.bench_core import bench_curvature

    t = time.perf_counter()
    result = bench_curvature(1_000_000, radius=100.0, measure="max", smoothing_mm=2.5, runs=1)
    assert time.perf_counter() - t < 30.0
    assert result["seconds"] < 10.0, result
    assert result["max_rel_error"] < 1e-4


def test_steps_put_their_note_in_a_given_list_instead_of_warning():
    """``notes=`` (what a bake passes: warnings.catch_warnings is process-wide) gets the same text the
    warning would carry, and nothing is warned."""
    v, f = meshgen.uv_sphere(1.0, 16, 8)
    f = np.concatenate([f, [[0, 0, 1]]])  # a repeated index: repaired, reported
    for make in (cv.principal_curvatures_steps, cv.vertex_curvature_steps):
        notes = []
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            list(_drive(make(v, f, smoothing_mm=0.1, notes=notes)))
        assert len(notes) == 1 and "repaired its input: 1 faces with a repeated" in notes[0], notes


def _drive(gen):
    while True:
        try:
            yield next(gen)
        except StopIteration:
            return


def test_the_cycles_hybrid_layout_multiplies_as_the_csr_matrix(monkeypatch):
    """Every level's single-precision product (``_Level.papply``: each row's first ``w`` entries as columns,
    the longer rows' rest in CSR) against the level's double-precision CSR product (its entries as they
    were when the layout was made: the coarse levels drop them after), on a mesh whose rows have from 4 to
    13 entries (valences 3 to 12) and on its coarse levels.  The multigrid only preconditions, so a wrong
    layout would still converge, slowly: this catches it directly.  Fails with the longer rows' tails
    dropped or a short row's padding multiplied by its own value instead of 0.  Tolerance: float32
    rounding of the entries and the sums, 1e-5 of each row's sum of |a_ij x_j|."""
    entries = {}
    single = cv._Level.single

    def keeping_entries(level):
        entries[id(level)] = level.coef.copy()
        single(level)

    monkeypatch.setattr(cv._Level, "single", keeping_entries)
    v, f = sliver_sphere()
    p = cv._prepare(v, f)
    system = cv._HeatSystem(p, cv._smoothing_weights(p), math.ldexp(2.0, -p.exponent))  # sigma 2 mm
    mg = cv._Multigrid(system.level())
    rng = np.random.default_rng(7)
    lengths = set()
    for L in mg.levels:
        if L.ell is None:
            continue
        coef = entries[id(L)]
        lengths.update(np.unique(np.diff(np.append(L.starts, len(L.cols)))).tolist())
        x = rng.standard_normal(L.n)
        exact = L.apply(x, coef)
        scale = L.apply(np.abs(x), np.abs(coef))
        got = L.papply(x.astype(np.float32)).astype(np.float64)
        assert np.all(np.abs(got - exact) <= 1e-5 * scale), float(np.max(np.abs(got - exact) / scale))
    assert len(mg.levels) >= 3 and min(lengths) <= 5 and max(lengths) >= 12, (len(mg.levels), sorted(lengths))


def test_the_cycle_keeps_only_what_the_solve_needs():
    """Once the hierarchy is built, the coarse levels keep no double-precision entries and no level with
    the hybrid layout keeps the single-precision CSR copy (the 1.7M-triangle head's smoothing peaked
    1231 MiB above its input with them, 952 without); the finest keeps its entries for the conjugate
    gradients.  Fails with either kept."""
    v, f = sliver_sphere()
    p = cv._prepare(v, f)
    mg = cv._Multigrid(cv._HeatSystem(p, cv._smoothing_weights(p), math.ldexp(2.0, -p.exponent)).level())
    assert mg.levels[0].coef is not None and len(mg.levels) >= 3
    assert all(L.coef is None for L in mg.levels[1:])
    assert all(L.pcoef is None for L in mg.levels if L.ell is not None)


def test_smooth_field_is_the_heat_kernel_in_mm_on_the_surface():
    """core.curvature.smooth_field (the curvature's smoothing for any per-vertex field; the bake spreads large
    meshes' thickness code with it).  On a sphere of radius R the field z is a first spherical harmonic
    (eigenvalue 2 / R^2 of the Laplacian), so three implicit steps of t / 3 (t = sigma^2 / 2) scale it by
    exactly (1 + sigma^2 / (3 R^2))^-3 in the continuum: an icosphere of radius 10 units at 0.5 mm a unit
    (R = 5 mm), sigma 2 mm: 0.8559, within 0.1 % (the icosphere's 0.16 mm edges; fails with mm_per_unit
    ignored: 0.961, or with the time taken as sigma^2: 0.74).  A constant stays that constant, and bad input
    is refused at the call."""
    v, f = meshgen.icosphere(10.0, 5)
    z = v[:, 2] / 10.0
    out = cv.smooth_field(v, f, z, sigma_mm=2.0, mm_per_unit=0.5)
    expected = (1.0 + 4.0 / (3.0 * 25.0)) ** -3
    ratio = float(out @ z / (z @ z))
    assert ratio == pytest.approx(expected, rel=1e-3), ratio
    assert np.abs(out - ratio * z).max() < 1e-2  # still the same harmonic
    np.testing.assert_allclose(cv.smooth_field(v, f, np.full(len(v), 0.25), sigma_mm=2.0, mm_per_unit=0.5), 0.25,
                               rtol=1e-12)
    np.testing.assert_array_equal(cv.smooth_field(v, f, z, sigma_mm=0.0), z)
    for bad, message in (({"values": z[:-1]}, "values for"), ({"values": np.where(z > 0.9, np.nan, z)}, "finite"),
                         ({"sigma_mm": -1.0}, "smoothing_mm")):
        arguments = {"values": z, "sigma_mm": 2.0, **bad}
        with pytest.raises(ValueError, match=message):
            cv.smooth_field_steps(v, f, arguments.pop("values"), **arguments)


def _split_along_a_meridian(v, f):
    """The mesh cut open where x changes sign at y > 0: the faces on the x > 0 side get their own copies of
    the vertices they share with the others there (a UV seam: two boundaries at the same positions, which
    the smoothing welds)."""
    centre = v[f].mean(axis=1)
    east = (centre[:, 0] > 0.0) & (centre[:, 1] > 0.0)
    shared = np.intersect1d(np.unique(f[east]), np.unique(f[~east]))
    shared = shared[v[shared, 1] > 0.0]
    copy = np.full(len(v), -1)
    copy[shared] = len(v) + np.arange(len(shared))
    g = f.copy()
    moved = east[:, None] & (copy[f] >= 0)
    g[moved] = copy[f][moved]
    return np.concatenate([v, v[shared]]), g, shared, copy[shared]


def test_a_field_smoothed_with_the_curvatures_system_is_smooth_field():
    """``also_smooth`` of principal_curvatures_steps (the bake spreads a large mesh's thickness code with the
    curvature's heat system: its operator M + (sigma/sigma_c)^2 tau L from the system's own A, preconditioned
    by its hierarchy).  On a sphere (R = 5 mm, curvature smoothed over 2.5 mm) the first harmonic z is scaled
    by (1 + sigma^2 / 3R^2)^-3 within 0.1 % at both ends of the shared range (sigma 1.25 and 5 mm) and between
    (fails with the curvature's own sigma used: 0.787 for 0.856 at 2 mm, or with the (1 - ratio) M term left
    out).  On a mesh with a seam, a field that steps (the thickness code's thin-to-thick edges) with other
    values at the seam's copies: as far from the converged solution (the multigrid to 1e-8) as smooth_field's
    own solve, within a factor 2, the copies given their mean; the curvature itself unchanged (bitwise).
    Sigmas outside the range are refused at the call."""
    v, f = meshgen.icosphere(10.0, 5)
    z = v[:, 2] / 10.0
    fields = {f"{s}": (z, s) for s in (1.25, 2.0, 5.0)}
    pc = cv._run(cv.principal_curvatures_steps(v, f, smoothing_mm=2.5, mm_per_unit=0.5, also_smooth=fields))
    for name, (_, sigma) in fields.items():
        ratio = float(pc.smoothed[name] @ z / (z @ z))
        assert ratio == pytest.approx((1.0 + sigma**2 / 75.0) ** -3, rel=1e-3), (sigma, ratio)
    plain = cv.principal_curvatures(v, f, smoothing_mm=2.5, mm_per_unit=0.5)
    np.testing.assert_array_equal(pc.k1, plain.k1)
    np.testing.assert_array_equal(pc.d1, plain.d1)

    vs, fs, originals, copies = _split_along_a_meridian(*noisy(v, f, 0.002, 11))
    assert len(copies) > 10
    step = (vs[:, 0] + 0.3 * vs[:, 1] > 1.0).astype(float)
    step[copies] = 1.0 - step[originals]  # the copies' mean is 1/2
    notes = []
    shared = cv._run(cv.principal_curvatures_steps(vs, fs, smoothing_mm=2.5, mm_per_unit=0.5, notes=notes,
                                                   also_smooth={"step": (step, 2.0)})).smoothed["step"]
    assert any("merged" in n for n in notes), notes  # (the seam was welded)
    own = cv.smooth_field(vs, fs, step, sigma_mm=2.0, mm_per_unit=0.5, notes=[])
    with pytest.MonkeyPatch.context() as m:
        m.setattr(cv, "_MG_RTOL", 1e-8)
        converged = cv.smooth_field(vs, fs, step, sigma_mm=2.0, mm_per_unit=0.5, notes=[])
    np.testing.assert_array_equal(shared[copies], shared[originals])
    own_error, shared_error = np.abs(own - converged).max(), np.abs(shared - converged).max()
    assert shared_error <= 2.0 * own_error + 1e-9, (shared_error, own_error)
    assert np.abs(shared - step).max() > 0.1  # (smoothed: the step is softened)

    for sigma in (1.2, 5.1):
        with pytest.raises(ValueError, match="sigma_mm"):
            cv.principal_curvatures_steps(v, f, smoothing_mm=2.5, also_smooth={"z": (z, sigma)})
    with pytest.raises(ValueError, match="sigma_mm"):
        cv.principal_curvatures_steps(v, f, smoothing_mm=0.0, also_smooth={"z": (z, 2.0)})
    with pytest.raises(ValueError, match="values for"):
        cv.principal_curvatures_steps(v, f, smoothing_mm=2.5, also_smooth={"z": (z[:-1], 2.0)})
