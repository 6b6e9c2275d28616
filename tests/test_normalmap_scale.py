"""The softening's fast path (ladders of levels, a pyramid of octaves, tiles, threads) against exact blurs,
at Scatter Scale 1 and 4 (profile widened x4: sigmas far beyond the old 64-texel clamp).

Units: densities in mm per texel, sigmas in texels (profile spreads in mm / density), frequencies in
cycles per mm.  The exact blur of a texel x of channel c is normalize(sum_j w_cj mean_j(x)) with
mean_j(x) = sum_y K_j,x(y) N(y) / sum_y K_j,x(y) over the texels y of x's own island and K_j,x the
profile's Gaussian j at x's own sigma s_j / density(x), sampled as ``gaussian_kernel`` (the module's
documented discrete Gaussian: variance exactly sigma^2, truncated at 4 sigma) in each axis.  References:
``scipy.ndimage.correlate1d`` for a uniform density (an independent implementation), a brute-force sum
texel by texel for a varying one.
"""

from __future__ import annotations

import math
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
import stepping
from scipy import ndimage

from evaluation.bench_core import synthetic_normal_map
from skin_shading.core import normalmap
from skin_shading.core.normalmap import decode, encode, gaussian_kernel, soften, soften_steps
from skin_shading.core.profile import DEON_SKIN, Profile, scaled

# d'Eon & Luebke's table (technique.md), written out rather than read from the code under test.
DEON_VARIANCES = np.array([0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41])  # mm^2
DEON_WEIGHTS = np.array([
    [0.233, 0.455, 0.649], [0.100, 0.336, 0.344], [0.118, 0.198, 0.0],
    [0.113, 0.007, 0.007], [0.358, 0.004, 0.0], [0.078, 0.0, 0.0],
])
DEON_WEIGHTS = DEON_WEIGHTS / DEON_WEIGHTS.sum(0)


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def decoded(encoded):
    return decode(encoded).normals.astype(np.float64)


def maps_of(result):
    return np.stack([decoded(result[c]) for c in "RGB"])  # (3, H, W, 3)


def profile_of(scale):
    return DEON_SKIN if scale == 1 else scaled(DEON_SKIN, scale)


def components(prof):
    """(sigma mm (n,), weights (n, 3)) of a profile, as soften's kernel="profile"."""
    return np.sqrt(prof.variance_array), prof.weight_array


def scipy_reference(n, island, mm_per_texel, prof):
    """Exact per-channel softening (3, H, W, 3) at a uniform density: each Gaussian a normalised
    convolution over each island (scipy.ndimage.correlate1d, zero outside), mixed per channel."""
    spread, weights = components(prof)
    out = np.zeros((3,) + n.shape)
    for label in np.unique(island[island >= 0]):
        m = (island == label).astype(np.float64)
        total = np.zeros((3,) + n.shape)
        for s, w in zip(spread, weights):
            k = gaussian_kernel(s / mm_per_texel)

            def blur(a):
                a = ndimage.correlate1d(a, k, axis=0, mode="constant")
                return ndimage.correlate1d(a, k, axis=1, mode="constant")

            mass = blur(m)
            mean = np.stack([blur(n[..., i] * m) for i in range(3)], -1) / np.maximum(mass, 1e-300)[..., None]
            total += w[:, None, None, None] * mean[None]
        sel = island == label
        out[:, sel] = unit(total[:, sel])
    return out


def brute_reference(n, island, density, prof, points):
    """Exact per-channel softening at ``points`` (k, 2) (row, col) for any density (H, W): (k, 3, 3)."""
    spread, weights = components(prof)
    h, w, _ = n.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.zeros((len(points), 3, 3))
    for p, (y, x) in enumerate(points):
        m = island == island[y, x]
        dy, dx, nm_ = (yy - y)[m], (xx - x)[m], n[m]
        total = np.zeros((3, 3))
        for s, wc in zip(spread, weights):
            g = gaussian_kernel(s / density[y, x])
            r = (g.size - 1) // 2
            inside = (np.abs(dy) <= r) & (np.abs(dx) <= r)
            k = np.zeros(dy.shape)
            k[inside] = g[dy[inside] + r] * g[dx[inside] + r]
            total += wc[:, None] * ((k[:, None] * nm_).sum(0) / k.sum())[None, :]
        out[p] = unit(total)
    return out


def two_islands_with_a_hole(h=200, w=200):
    """Islands 0 (left, rows 10-189, cols 10-109, a 40 x 40 hole) and 1 (right, touching it)."""
    island = np.full((h, w), -1)
    island[10:190, 10:110] = 0
    island[10:190, 110:190] = 1
    island[60:100, 40:80] = -1
    return island


def test_fields(h=200, w=200, seed=3):
    """(white-noise normals, a smooth bump field with a normal step inside island 0 at col 60)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    noise = unit(np.dstack([rng.normal(0, 0.4, (h, w)), rng.normal(0, 0.4, (h, w)), np.ones((h, w))]))
    smooth = np.dstack([0.3 * np.sin(xx / 9.0) * np.cos(yy / 13.0), 0.3 * np.cos(xx / 17.0 + yy / 7.0),
                        np.ones((h, w))])
    smooth[:, 60:110, 0] += 0.5  # a step in x-slope inside island 0, and across the border at col 110
    return noise, unit(smooth)


test_fields.__test__ = False  # a helper, not a test


# --- frequency response: the analytic truth ------------------------------------------------------


@pytest.mark.parametrize("scale", [1, 4])
def test_sinusoid_keeps_the_profiles_share_of_the_slope(scale):
    """A shallow sinusoidal bump field of wavelength L on one strip island at 0.1 mm/texel: the softened
    map of channel c keeps the share sum_i w_ci exp(-2 pi^2 v_i k^2 f^2) of its slope (f = 1/L, v_i the
    profile's variances, k the Scatter Scale), which is what diffusing the bumps' irradiance keeps.

    At Scatter Scale 4 the widest Gaussian has sigma 4 x 2.72 mm / 0.1 = 109 texels: the old clamp at
    64 texels (``max_sigma=MAX_SIGMA_TEXELS``) keeps 0.60 instead of 0.23 of that Gaussian's share at
    L = 40 mm: red keeps 0.835 of the slope instead of 0.806 (asserted below too).  Tolerance 5e-4 of
    the slope: measured <= 1.5e-4 at both scales and wavelengths (the pyramid's prefilter and
    upsampling, which carry the wide Gaussians, and float32 encoding of a 0.02 slope)."""
    d, a = 0.1, 0.02
    h, w = 8, 2048
    x_mm = (np.arange(w) + 0.5) * d
    island = np.zeros((h, w), int)
    inner = slice(512, w - 512)  # 4 sigma of the widest Gaussian (109 texels at scale 4) from the ends
    for wavelength in (4.0, 40.0):
        f = 1.0 / wavelength
        n = np.zeros((h, w, 3))
        n[..., 0] = a * np.sin(2 * np.pi * x_mm / wavelength)
        n[..., 2] = 1.0
        want = (np.exp(-2 * np.pi**2 * DEON_VARIANCES * scale**2 * f * f)[:, None] * DEON_WEIGHTS).sum(0)
        res = soften(encode(unit(n)), island, d, profile_of(scale))
        basis = np.sin(2 * np.pi * x_mm[inner] / wavelength)
        for c, k in enumerate("RGB"):
            kept = float(decoded(res[k])[h // 2, inner, 0] @ basis / (basis @ basis)) / a
            assert kept == pytest.approx(want[c], abs=5e-4), (wavelength, k, kept, want[c])
        if scale == 4 and wavelength == 40.0:
            old = soften(encode(unit(n)), island, d, profile_of(scale), max_sigma=normalmap.MAX_SIGMA_TEXELS)
            kept_old = float(decoded(old["R"])[h // 2, inner, 0] @ basis / (basis @ basis)) / a
            assert kept_old - want[0] > 0.02  # the clamp keeps visibly more red slope than the truth


def test_a_single_gaussian_on_each_octave_is_exact():
    """One Gaussian (a one-term profile), sigma 3 to 400 texels on a 256 x 256 island with a hole, at a
    uniform density: levels blurred on octaves 0 to 5 (the downsampled level's sigma is halved per
    octave, less the variance the prefilter, the 2x2 means and the upsampling add) against scipy.
    White-noise normals, the hardest case for the pyramid's aliasing.  Tolerance 2e-4 on unit normals:
    measured <= 4.4e-5 (sigma 6, just past the first octave boundary, sigma 2.4 texels there).  A
    level whose sigma is not halved per octave, or whose added variance is not subtracted, is off by
    1e-3 or more."""
    rng = np.random.default_rng(11)
    h = w = 256
    n = unit(np.dstack([rng.normal(0, 0.4, (h, w)), rng.normal(0, 0.4, (h, w)), np.ones((h, w))]))
    island = np.zeros((h, w), int)
    yy, xx = np.mgrid[0:h, 0:w]
    island[(yy - 120) ** 2 + (xx - 140) ** 2 < 30**2] = -1
    d = 0.1
    worst = {}
    for sigma in (3.0, 6.0, 11.0, 23.0, 47.0, 95.0, 400.0):
        prof = Profile(variances_mm2=((sigma * d) ** 2,), weights=((1.0, 1.0, 1.0),))
        got = maps_of(soften(encode(n), island, d, prof))
        ref = scipy_reference(n, island, d, prof)
        m = island >= 0
        worst[sigma] = float(np.abs(got[:, m] - ref[:, m]).max())
    assert max(worst.values()) < 2e-4, worst


@pytest.mark.parametrize("scale", [1, 4])
def test_uniform_density_matches_scipy(scale):
    """The profile kernel (six Gaussians, sigma 0.8-27 texels at Scatter Scale 1, 3.2-109 at 4) at 0.1
    mm/texel on two touching islands with a hole, white noise and a smooth field with a normal step,
    against scipy.  With one density per island each Gaussian's ladder is one level at exactly its sigma,
    so what remains is the pyramid's: tolerance 2e-4, measured <= 4e-5."""
    noise, smooth = test_fields()
    island = two_islands_with_a_hole()
    m = island >= 0
    for n in (noise, smooth):
        got = maps_of(soften(encode(n), island, 0.1, profile_of(scale)))
        ref = scipy_reference(n, island, 0.1, profile_of(scale))
        assert np.abs(got[:, m] - ref[:, m]).max() < 2e-4


def sample_points(island, k=250, seed=5):
    rng = np.random.default_rng(seed)
    pts = np.argwhere(island >= 0)
    pts = pts[rng.choice(len(pts), k, replace=False)]
    edges = np.array([[y, x] for y in range(12, 188, 8) for x in (59, 60, 61, 109, 110)]
                     + [[59, x] for x in range(40, 80, 4)] + [[y, 39] for y in range(60, 100, 4)])
    edges = edges[island[edges[:, 0], edges[:, 1]] >= 0]  # the step's columns cross the hole
    return np.concatenate([pts, edges])


@pytest.mark.parametrize("scale", [1, 4])
def test_density_gradient_matches_the_brute_force_blur(scale):
    """A density gradient 0.05-0.2 mm/texel across x (sigma 0.4-54 texels at Scatter Scale 1, 1.6-218
    at 4, a 4x range in every island) against the texel-by-texel brute force, at 250 random texels and
    along the island border, the normal step and the hole's edge.  The ladders' two-level mixtures and
    the coarse octaves' densities (cell means of 1/density^2, interpolated with the blurred levels)
    leave up to 3.4e-3 on unit normals (0.19 degree: the smooth field with its step; 1.7e-3 for noise),
    rms 3.6e-4: tolerance 6e-3, rms 1e-3.  (The implementation before 2027, exact per texel but clamped
    at 64 texels, passes at Scatter Scale 1 and is off by 1.8e-2 at 4.)"""
    noise, smooth = test_fields()
    island = two_islands_with_a_hole()
    xx = np.mgrid[0:200, 0:200][1]
    density = 0.05 + 0.15 * xx / 200.0
    pts = sample_points(island)
    for n in (noise, smooth):
        res = soften(encode(n), island, density, profile_of(scale))
        got = np.stack([decoded(res[c])[pts[:, 0], pts[:, 1]] for c in "RGB"], 1)
        ref = brute_reference(n, island, density, profile_of(scale), pts)
        err = np.abs(got - ref)
        assert err.max() < 6e-3 and np.sqrt((err**2).mean()) < 1e-3, (err.max(), np.sqrt((err**2).mean()))


def test_nothing_bleeds_across_island_borders_at_any_width():
    """Island 0's maps depend on island 0's normals only, even at Scatter Scale 4 (sigmas of 100s of
    texels, blurred on coarse octaves whose cells straddle the border): changing island 1 and the
    gutter leaves island 0 bit-identical."""
    noise, smooth = test_fields()
    island = two_islands_with_a_hole()
    other = smooth.copy()
    other[island == 1] = unit([-0.6, 0.3, 0.2])
    other[island < 0] = unit([0.9, 0.0, 0.1])
    a = soften(encode(smooth), island, 0.05, profile_of(4))
    b = soften(encode(other), island, 0.05, profile_of(4))
    for c in "RGB":
        np.testing.assert_array_equal(a[c][island == 0], b[c][island == 0])


# --- the fast path's own invariants --------------------------------------------------------------


def test_tiles_and_threads_do_not_show(monkeypatch):
    """Tiles are a partition of the work (each with its halo, its own levels, coarse windows around it):
    a 48-texel tiling gives the 256-texel one's maps to float rounding (1e-6; measured 2.4e-7), and 1
    or 3 worker threads give bit-identical maps.  A halo shorter than the widest octave-0 kernel, or
    levels chosen for less than the tile's range of densities, differ by 1e-3 or more at the seams."""
    px, island, density = synthetic_normal_map(384, layout="head")
    prof = profile_of(4)
    base = soften(px, island, density, prof, threads=1)
    other = soften(px, island, density, prof, threads=3)
    for c in "RGB":
        np.testing.assert_array_equal(base[c], other[c])
    monkeypatch.setattr(normalmap, "_TILE", 48)
    tiled = soften(px, island, density, prof, threads=1)
    for c in "RGB":
        assert np.abs(tiled[c] - base[c]).max() < 1e-6


def test_scatter_scale_4_costs_no_more_than_1():
    """On a head-like layout (41 islands, a 2.5x smooth density range and per-triangle noise) the blur's
    multiply-adds at Scatter Scale 4 are at most 1.2 x those at Scatter Scale 1 (``report["blur_macs"]``,
    deterministic, unlike seconds): wide levels go to coarse octaves, where each costs about the same
    per texel whatever its sigma, on 4x fewer texels per octave.  Without the pyramid (every level on
    the full-resolution tiles) Scatter Scale 4 costs several times Scatter Scale 1."""
    px, island, density = synthetic_normal_map(512, layout="head")
    cost = {s: soften(px, island, density, profile_of(s))["report"]["blur_macs"] for s in (1, 4)}
    assert cost[4] <= 1.2 * cost[1], cost


def test_no_clamp_report_and_the_flat_limit():
    """Sigmas are not clamped (``max_sigma=None``): the report gives the true widest sigma, and a sigma
    far beyond the island (1e-4 mm/texel: 27,200 texels on a 40 x 30 island) gives every texel the
    island's mean normal (the Gaussian is flat over the island to 1e-6)."""
    rng = np.random.default_rng(2)
    n = unit(np.dstack([rng.normal(0, 0.3, (30, 40)), rng.normal(0, 0.3, (30, 40)), np.ones((30, 40))]))
    island = np.zeros((30, 40), int)
    res = soften(encode(n), island, 1e-4)
    assert res["report"]["clamped"] == 0
    assert res["report"]["sigma_texels"]["R"][1] == pytest.approx(math.sqrt(7.41) / 1e-4, rel=1e-6)
    mean = unit(n.reshape(-1, 3).mean(0))
    for c in "RGB":
        np.testing.assert_allclose(decoded(res[c]), np.broadcast_to(mean, n.shape), atol=3e-6)


# --- soften_steps, compact outputs, memory --------------------------------------------------------


def test_soften_steps_returns_what_soften_returns():
    """``soften_steps`` yields (fraction in [0, 1], non-decreasing; message) and returns soften's maps;
    closed early it stops cleanly (its worker threads joined)."""
    px, island, density = synthetic_normal_map(256, layout="head")
    want = soften(px, island, density)
    pieces, got = stepping.drain(soften_steps(px, island, density))
    assert all(isinstance(message, str) and message for _, message in pieces)
    fractions = [fraction for fraction, _ in pieces]
    assert all(0.0 <= f <= 1.0 for f in fractions) and fractions == sorted(fractions)
    for c in "RGB":
        np.testing.assert_array_equal(got[c], want[c])
    assert got["report"]["levels"] == want["report"]["levels"]
    early = soften_steps(px, island, density)
    next(early, None)
    early.close()
    with pytest.raises(ValueError):
        soften_steps(px, island[:10], density)  # arguments are checked at the call, before any step


def test_steps_are_short(monkeypatch):
    """No uninterrupted step of ``soften_steps`` takes more than 2 s (here 1024^2, a head-like layout,
    Scatter Scale 4; 0.3 s plus one unit of work: well under 1 s at 4096^2 on two busy cores).  With
    ``_STEP_SECONDS = 0`` it yields after every unit (tile, octave, band, ring): there are hundreds,
    the longest under 0.5 s, so a pass that forgot to yield shows however fast the machine is."""
    px, island, density = synthetic_normal_map(1024, layout="head")

    def longest_step(steps):
        longest, count, last = 0.0, 0, time.perf_counter()
        for _ in steps:
            now = time.perf_counter()
            longest, count, last = max(longest, now - last), count + 1, now
        return max(longest, time.perf_counter() - last), count

    longest, _ = longest_step(soften_steps(px, island, density, profile_of(4)))
    assert longest < 2.0
    monkeypatch.setattr(normalmap, "_STEP_SECONDS", 0.0)
    longest, count = longest_step(soften_steps(px, island, density, profile_of(4)))
    assert count > 100 and longest < 0.5, (count, longest)


def _softened_as(convention, out_dtype):
    """(the float32 maps, the maps as ``out_dtype``, the island texels, the inputs) of a 192^2 head-like map."""
    px, island, density = synthetic_normal_map(192, layout="head")
    if convention == "DIRECTX":
        px = px.copy()
        px[..., 1] = 1.0 - px[..., 1]
    f = soften(px, island, density, convention=convention)
    as_dtype = soften(px, island, density, convention=convention, out_dtype=out_dtype)
    return f, as_dtype, island >= 0, (px, island, density)


@pytest.mark.parametrize("convention", ["OPENGL", "DIRECTX"])
def test_uint16_output_is_the_float_output_quantised(convention):
    """``out_dtype=np.uint16``: round(encoded x 65535), the 16-bit PNG's own quantisation, so on island
    texels the difference from the float32 maps is at most 0.5 / 65535 = 7.6e-6 (plus float32
    rounding).  Gutter texels are averaged from quantised neighbours (each ring from the last, then
    pull-push): measured up to 1.5 / 65535 = 2.3e-5, asserted <= 3 / 65535."""
    f, q, on, (px, island, density) = _softened_as(convention, np.uint16)
    for c in "RGB":
        assert q[c].dtype == np.uint16 and q[c].shape == f[c].shape
        err = np.abs(q[c] / 65535.0 - f[c])
        assert err[on].max() <= 0.5 / 65535 + 1e-7
        # Gutters are filled from the quantised island texels (rings from rings): a few units more.
        assert err[~on].max() <= 3.0 / 65535
    with pytest.raises(ValueError):
        soften(px, island, density, out_dtype=np.float64)


@pytest.mark.parametrize("convention", ["OPENGL", "DIRECTX"])
def test_float16_output_is_the_float_output_rounded_once(convention):
    """``out_dtype=np.float16`` (what the bake asks for: its store keeps half floats): on island texels
    exactly the float32 maps rounded to half (one rounding, no 16-bit integer step between; fails with the
    maps quantised to uint16 first, or computed in half); gutter texels, filled from rounded neighbours,
    within 4 half-float steps at 1 (2^-9 = 2e-3; measured up to 1.0e-3; one step, 2^-11, is what the store's half
    floats hold)."""
    f, h, on, _ = _softened_as(convention, np.float16)
    for c in "RGB":
        assert h[c].dtype == np.float16 and h[c].shape == f[c].shape
        np.testing.assert_array_equal(h[c][on], f[c][on].astype(np.float16))
        assert np.abs(h[c].astype(np.float32) - f[c])[~on].max() <= 2.0**-9


def test_working_memory_is_a_fraction_of_the_map():
    """At 1024^2 (head-like layout, uint16 outputs, two threads) the memory soften allocates beyond its
    outputs peaks below 64 MB, 5x the float32 RGB map (12 MB): the octave arrays and a tile's
    temporaries per thread, never a full-size float64 or (H, W, 3) float temporary.  The
    implementation before 2027 peaked at 234 MB beyond its (float32) outputs here."""
    px, island, density = synthetic_normal_map(1024, layout="head", channels=3)
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        res = soften(px, island, density, out_dtype=np.uint16, threads=2)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    outputs = sum(res[c].nbytes for c in "RGB") // 3 * 3
    assert peak - outputs < 64 * 2**20, (peak - outputs) / 2**20
