"""Normal-map decoding/encoding and the per-channel softening (blur per UV island, variable width)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from evaluation.bench_core import bench_soften
from skin_shading.core.normalmap import (
    MAX_SIGMA_TEXELS,
    blur_sigma_texels,
    decode,
    encode,
    gaussian_kernel,
    soften,
)
from skin_shading.core.profile import DEON_SKIN

# technique.md: per-axis standard deviation sqrt(sum w_i v_i) of the d'Eon table, R / G / B in mm.
SPREAD_MM = np.sqrt(np.array([
    0.233 * 0.0064 + 0.100 * 0.0484 + 0.118 * 0.187 + 0.113 * 0.567 + 0.358 * 1.99 + 0.078 * 7.41,
    0.455 * 0.0064 + 0.336 * 0.0484 + 0.198 * 0.187 + 0.007 * 0.567 + 0.004 * 1.99,
    0.649 * 0.0064 + 0.344 * 0.0484 + 0.007 * 0.567,
]))


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_normals(shape, seed=0, z_min=0.05):
    rng = np.random.default_rng(seed)
    n = unit(rng.normal(size=shape + (3,)))
    n[..., 2] = np.maximum(np.abs(n[..., 2]), z_min)
    return unit(n)


def decoded(encoded):
    return decode(encoded).normals.astype(np.float64)


def lengths(encoded):
    n = np.asarray(encoded, dtype=np.float64) * 2 - 1
    return np.linalg.norm(n, axis=-1)


# --- decode / encode ---------------------------------------------------------------------------


def test_round_trip_float():
    n = random_normals((13, 7), seed=1)
    enc = encode(n)
    assert enc.dtype == np.float32 and enc.shape == (13, 7, 3)
    assert enc.min() >= 0 and enc.max() <= 1
    np.testing.assert_allclose(decode(enc).normals, n, atol=2e-6)
    assert decode(enc).repaired == 0
    np.testing.assert_allclose(encode(decode(enc).normals), enc, atol=2e-6)


def test_integer_and_float_inputs():
    # uint8: (255, 128, 128) is +X, (128, 128, 255) is +Z (to 8-bit precision).
    px8 = np.array([[[255, 128, 128], [128, 128, 255], [128, 0, 128]]], dtype=np.uint8)
    n8 = decode(px8).normals
    np.testing.assert_allclose(n8, [[[1, 0, 0], [0, 0, 1], [0, -1, 0]]], atol=0.01)
    px16 = np.array([[[65535, 32768, 32768, 65535]]], dtype=np.uint16)  # RGBA: alpha ignored
    np.testing.assert_allclose(decode(px16).normals, [[[1, 0, 0]]], atol=1e-4)
    pxf = np.array([[[0.5, 0.5, 1.0, 0.0]]], dtype=np.float32)
    np.testing.assert_allclose(decode(pxf).normals, [[[0, 0, 1]]], atol=1e-7)
    # The same normals from uint8, uint16 and float agree to the 8-bit quantisation.
    n = random_normals((5, 6), seed=2)
    enc = encode(n).astype(np.float64)
    for dtype, scale, tol in ((np.uint8, 255, 0.01), (np.uint16, 65535, 1e-4)):
        got = decode(np.rint(enc * scale).astype(dtype)).normals
        np.testing.assert_allclose(got, n, atol=tol)
        np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-6)
    # Two-channel maps: Z is rebuilt.
    np.testing.assert_allclose(decode(enc[..., :2]).normals, n, atol=1e-5)
    with pytest.raises(ValueError):
        decode(np.zeros((4, 4)))
    with pytest.raises(ValueError):
        decode(np.zeros((4, 4, 3)), convention="VULKAN")


def test_directx_flips_green():
    n = random_normals((4, 9), seed=3)
    enc = encode(n)
    dx = decode(enc, "DIRECTX").normals
    np.testing.assert_allclose(dx[..., 1], -decode(enc).normals[..., 1], atol=1e-7)
    np.testing.assert_allclose(dx[..., [0, 2]], decode(enc).normals[..., [0, 2]], atol=1e-7)
    enc_dx = encode(n, "DIRECTX")
    np.testing.assert_allclose(enc_dx[..., 1], 1.0 - enc[..., 1], atol=1e-6)
    np.testing.assert_allclose(decode(enc_dx, "directx").normals, n, atol=2e-6)


def test_bad_pixels_are_repaired_and_counted():
    px = np.full((3, 4, 3), 0.5, dtype=np.float32)
    px[..., 2] = 1.0
    px[0, 0] = np.nan
    px[0, 1, 1] = np.inf
    px[1, 2] = 0.5  # decodes to the zero vector
    px[2, 3, 0] = -np.inf
    result = decode(px)
    assert result.repaired == 4
    normals, count = result  # a plain tuple too
    assert count == 4
    for j, i in ((0, 0), (0, 1), (1, 2), (2, 3)):
        np.testing.assert_array_equal(normals[j, i], [0, 0, 1])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-6)
    # 8-bit mid grey encodes no direction either.
    assert decode(np.full((1, 1, 3), 128, np.uint8)).repaired == 1
    enc = encode(np.array([[[np.nan, 0, 0], [0, 0, 0], [3, 0, 0]]]))
    np.testing.assert_allclose(enc, [[[0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [1.0, 0.5, 0.5]]], atol=1e-7)


def test_one_by_one_and_non_square():
    for shape in ((1, 1), (1, 9), (9, 1), (5, 11)):
        n = random_normals(shape, seed=sum(shape))
        np.testing.assert_allclose(decode(encode(n)).normals, n, atol=2e-6)
        res = soften(encode(n), np.zeros(shape, int), 0.05)
        for k in "RGB":
            assert res[k].shape == shape + (3,)
            np.testing.assert_allclose(lengths(res[k]), 1.0, atol=1e-3)


# --- sigma and kernels -----------------------------------------------------------------------------


def test_blur_sigma_texels():
    np.testing.assert_allclose(SPREAD_MM, [1.18, 0.26, 0.16], atol=0.005)
    np.testing.assert_allclose(blur_sigma_texels(DEON_SKIN, 0.1), SPREAD_MM / 0.1, rtol=1e-6)
    d = np.array([[0.1, 0.2], [0.0, np.nan]])
    s = blur_sigma_texels(DEON_SKIN, d)
    assert s.shape == (2, 2, 3) and s.dtype == np.float32
    np.testing.assert_allclose(s[0, 0], SPREAD_MM / 0.1, rtol=1e-6)
    np.testing.assert_allclose(s[0, 1], SPREAD_MM / 0.2, rtol=1e-6)
    np.testing.assert_array_equal(s[1], 0.0)


@pytest.mark.parametrize("sigma", [0.1, 0.3, 0.5, 0.8, 1.2, 2.0, 7.5])
def test_gaussian_kernel_has_the_variance(sigma):
    k = gaussian_kernel(sigma)
    x = np.arange(k.size) - (k.size - 1) / 2
    assert k.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.dot(k, x * x) == pytest.approx(sigma**2, rel=1e-4)
    np.testing.assert_allclose(k, k[::-1])
    assert gaussian_kernel(0).tolist() == [1.0]


# --- soften ----------------------------------------------------------------------------------------


def two_islands(h=40, w=60, split=30):
    island = np.full((h, w), -1)
    island[4:36, 3:split] = 0
    island[4:36, split:57] = 1  # touching island 0 along a column
    return island


def test_flat_map_stays_flat():
    px = np.zeros((32, 48, 3), np.float32)
    px[..., :2], px[..., 2] = 0.5, 1.0
    island = two_islands(32, 48, 20)[:32, :48]
    density = np.linspace(0.02, 0.3, 48)[None, :].repeat(32, 0)
    res = soften(px, island, density)
    for k in "RGB":
        np.testing.assert_allclose(decoded(res[k]), np.broadcast_to([0, 0, 1], (32, 48, 3)), atol=1e-6)
    assert res["report"]["repaired"] == 0 and res["report"]["islands"] == 2


def test_constant_island_stays_constant_up_to_its_border():
    h, w = 40, 50
    n0 = unit([0.3, -0.5, 0.8])
    island = np.full((h, w), -1)
    island[5:30, 8:45] = 3
    island[30:35, 8:20] = 3  # an L shape
    px = np.full((h, w, 3), 0.5, np.float32)
    px[island == 3] = encode(n0[None, None])[0, 0]
    density = np.full((h, w), 0.02)  # sigma_R = 59 texels: far wider than the island
    density[:, 25:] = 0.05
    res = soften(px, island, density)
    m = island == 3
    for k in "RGB":
        got = decoded(res[k])
        np.testing.assert_allclose(got[m], np.broadcast_to(n0, got[m].shape), atol=1e-6)
        np.testing.assert_allclose(lengths(res[k]), 1.0, atol=1e-5)  # no darkening anywhere


def test_touching_islands_do_not_bleed_and_gutters_are_filled():
    island = two_islands()
    na, nb = unit([0.6, 0.0, 0.8]), unit([-0.2, 0.7, 0.5])
    px = np.zeros(island.shape + (3,), np.float32)
    px[island == 0] = encode(na[None, None])[0, 0]
    px[island == 1] = encode(nb[None, None])[0, 0]
    px[island < 0] = np.nan  # whatever the gutter holds does not matter
    res = soften(px, island, 0.03)  # sigma_R = 39 texels
    for k in "RGB":
        got = decoded(res[k])
        np.testing.assert_allclose(got[island == 0], np.broadcast_to(na, got[island == 0].shape), atol=1e-5)
        np.testing.assert_allclose(got[island == 1], np.broadcast_to(nb, got[island == 1].shape), atol=1e-5)
        assert np.isfinite(res[k]).all()
        np.testing.assert_allclose(lengths(res[k]), 1.0, atol=1e-3)
        # Gutter texels next to an island take its normal (left of island 0, right of island 1).
        np.testing.assert_allclose(got[20, 0], na, atol=1e-5)
        np.testing.assert_allclose(got[20, 59], nb, atol=1e-5)
    assert res["report"]["gutter"] == int((island < 0).sum())


def test_no_gutter_fill_keeps_the_input_there():
    island = two_islands()
    n = random_normals(island.shape, seed=4)
    res = soften(encode(n), island, 0.1, fill_gutters=False)
    np.testing.assert_allclose(decoded(res["R"])[island < 0], n[island < 0], atol=2e-6)


def high_frequency_energy(n, m):
    """Mean squared discrete Laplacian of the normal field over interior texels of mask m."""
    lap = 4 * n[1:-1, 1:-1] - n[:-2, 1:-1] - n[2:, 1:-1] - n[1:-1, :-2] - n[1:-1, 2:]
    inner = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return float((lap[inner] ** 2).sum(-1).mean())


def test_red_is_blurrier_than_green_than_blue():
    h, w = 64, 64
    n = random_normals((h, w), seed=5, z_min=0.5)
    island = np.zeros((h, w), int)
    res = soften(encode(n), island, 0.08)  # sigmas 14.8 / 3.3 / 2.0 texels
    e = {k: high_frequency_energy(decoded(res[k]), island >= 0) for k in "RGB"}
    e_in = high_frequency_energy(n, island >= 0)
    assert e["R"] < e["G"] < e["B"] < e_in
    assert e["B"] < 0.2 * e_in


def bump_spread(res_map, centre):
    """Standard deviation (texels) of the x-component of a softened single-texel bump along a row."""
    x = decoded(res_map)[centre[0], :, 0]
    pos = np.arange(x.size) - centre[1]
    return float(np.sqrt((x * pos**2).sum() / x.sum()))


def test_blur_width_scales_with_inverse_density():
    h, w = 9, 301
    n = np.zeros((h, w, 3))
    n[..., 2] = 1.0
    n[4, 150, 0] = 0.01  # a tiny bump: the blurred x-component is the kernel itself
    island = np.zeros((h, w), int)
    px = encode(n)
    coarse = soften(px, island, 0.1, kernel="variance")
    fine = soften(px, island, 0.05, kernel="variance")  # twice the texel density
    for c, k in enumerate("RGB"):
        s_coarse, s_fine = bump_spread(coarse[k], (4, 150)), bump_spread(fine[k], (4, 150))
        assert s_fine / s_coarse == pytest.approx(2.0, rel=0.02)
        assert s_coarse == pytest.approx(SPREAD_MM[c] / 0.1, rel=0.02)


def test_variable_density_follows_the_local_sigma():
    h, w = 9, 400
    n = np.zeros((h, w, 3))
    n[..., 2] = 1.0
    n[4, 100, 0] = n[4, 300, 0] = 0.01
    density = np.where(np.arange(w) < 200, 0.1, 0.05)[None, :].repeat(h, 0)
    res = soften(encode(n), np.zeros((h, w), int), density, kernel="variance")
    x = decoded(res["G"])[4, :, 0]
    pos = np.arange(w)

    def spread(lo, hi, c):
        sel = slice(lo, hi)
        return np.sqrt((x[sel] * (pos[sel] - c) ** 2).sum() / x[sel].sum())

    assert spread(60, 140, 100) == pytest.approx(SPREAD_MM[1] / 0.1, rel=0.03)
    assert spread(260, 340, 300) == pytest.approx(SPREAD_MM[1] / 0.05, rel=0.03)


def brute_force_reference(n, island, density):
    """Per texel, normalize(sum over its island of G_sigma(x)(y - x) N(y)), sigma = spread / density(x)."""
    h, w, _ = n.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.zeros((3, h, w, 3))
    for j in range(h):
        for i in range(w):
            if island[j, i] < 0:
                continue
            m = island == island[j, i]
            d2 = (yy - j) ** 2 + (xx - i) ** 2
            for c in range(3):
                s = SPREAD_MM[c] / density[j, i]
                k = np.exp(-d2 / (2 * s * s)) * m
                out[c, j, i] = unit((k[..., None] * n).sum((0, 1)))
    return out


def test_matches_an_exact_gaussian():
    h, w = 30, 34
    island = np.full((h, w), -1)
    island[2:16, 2:32] = 0
    island[16:28, 5:30] = 1
    n = random_normals((h, w), seed=6, z_min=0.6)
    m = island >= 0
    # Uniform density with every sigma above a texel: the exact (untruncated) sampled Gaussian, up to
    # the truncation at 4 sigma.
    density = np.full((h, w), 0.12)
    ref = brute_force_reference(n, island, density)
    res = soften(encode(n), island, density, kernel="variance")
    for c, k in enumerate("RGB"):
        np.testing.assert_allclose(decoded(res[k])[m], ref[c][m], atol=2e-4)
    # Density varying 2x across each island: the two-level mixture stays within a fraction of a degree.
    density = 0.06 + 0.06 * (np.arange(w) / w)[None, :].repeat(h, 0)
    ref = brute_force_reference(n, island, density)
    res = soften(encode(n), island, density, kernel="variance")
    for c, k in enumerate("RGB"):
        cos = np.clip((decoded(res[k])[m] * ref[c][m]).sum(-1), -1, 1)
        angle = np.degrees(np.arccos(cos))
        assert np.sqrt((angle**2).mean()) < 0.2 and angle.max() < 0.6


# d'Eon & Luebke's table (technique.md), written out here rather than read from the code under test:
# variances in mm^2 and per-channel weights.
DEON_VARIANCES = np.array([0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41])
DEON_WEIGHTS = np.array([
    [0.233, 0.455, 0.649], [0.100, 0.336, 0.344], [0.118, 0.198, 0.0],
    [0.113, 0.007, 0.007], [0.358, 0.004, 0.0], [0.078, 0.0, 0.0],
])


def test_profile_kernel_has_the_profile_frequency_response():
    """A shallow sinusoidal bump of 4 mm wavelength: the softened map keeps, per channel, the share
    sum_i w_i exp(-2 pi^2 v_i f^2) of its slope, the response of the diffusion itself.  One Gaussian of
    the channel's variance (the "variance" kernel) keeps exp(-2 pi^2 (sum_i w_i v_i) f^2), for red 0.18
    instead of 0.50: the test tells the two apart."""
    d, wavelength, a = 0.25, 4.0, 0.02  # mm a texel, mm, slope
    h, w = 8, 512
    x_mm = (np.arange(w) + 0.5) * d
    n = np.zeros((h, w, 3))
    n[..., 0] = a * np.sin(2 * np.pi * x_mm / wavelength)
    n[..., 2] = 1.0
    px = encode(unit(n))
    island = np.zeros((h, w), int)
    f = 1.0 / wavelength
    want = (np.exp(-2 * np.pi**2 * DEON_VARIANCES * f * f)[:, None] * DEON_WEIGHTS).sum(0)
    want /= DEON_WEIGHTS.sum(0)
    old = np.exp(-2 * np.pi**2 * (DEON_WEIGHTS * DEON_VARIANCES[:, None]).sum(0) / DEON_WEIGHTS.sum(0) * f * f)
    inner = slice(64, w - 64)  # 4 sigma of the widest Gaussian (10.9 texels) from the ends
    basis = np.sin(2 * np.pi * x_mm[inner] / wavelength)
    for kernel, expected in (("profile", want), ("variance", old)):
        res = soften(px, island, d, kernel=kernel)
        for c, k in enumerate("RGB"):
            nx = decoded(res[k])[h // 2, inner, 0]
            kept = float(nx @ basis / (basis @ basis)) / a
            assert kept == pytest.approx(expected[c], rel=0.02, abs=2e-3), (kernel, k)
    assert want[0] == pytest.approx(0.505, abs=0.01) and old[0] == pytest.approx(0.18, abs=0.01)


def brute_force_profile(n, island, density):
    """Per texel, normalize(sum_i w_ci (G_i * N m) / (G_i * m)) over its island: each of the profile's
    Gaussians a normalised convolution, summed with the channel's weights."""
    h, w, _ = n.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.zeros((3, h, w, 3))
    for j in range(h):
        for i in range(w):
            if island[j, i] < 0:
                continue
            m = island == island[j, i]
            d2 = (yy - j) ** 2 + (xx - i) ** 2
            total = np.zeros((3, 3))
            for v, weights in zip(DEON_VARIANCES, DEON_WEIGHTS):
                s2 = v / density[j, i] ** 2
                k = np.exp(-d2 / (2 * s2)) * m
                mean = (k[..., None] * n).sum((0, 1)) / k.sum()
                total += weights[:, None] * mean[None, :]
            out[:, j, i] = unit(total)
    return out


def test_profile_kernel_matches_the_sum_of_normalised_gaussians():
    """Against a brute-force sum over the profile's Gaussians on two touching islands, with every
    Gaussian wider than a texel (0.06 mm a texel: sigma 1.3-45 texels) and then with the density
    varying 2x across each island."""
    h, w = 30, 34
    island = np.full((h, w), -1)
    island[2:16, 2:32] = 0
    island[16:28, 5:30] = 1
    n = random_normals((h, w), seed=7, z_min=0.6)
    m = island >= 0
    for density in (np.full((h, w), 0.06), 0.06 + 0.06 * (np.arange(w) / w)[None, :].repeat(h, 0)):
        ref = brute_force_profile(n, island, density)
        res = soften(encode(n), island, density, kernel="profile")
        for c, k in enumerate("RGB"):
            cos = np.clip((decoded(res[k])[m] * ref[c][m]).sum(-1), -1, 1)
            angle = np.degrees(np.arccos(cos))
            assert np.sqrt((angle**2).mean()) < 0.2 and angle.max() < 0.6, (k, angle.max())


def test_mask_makes_texels_gutter():
    island = np.zeros((20, 20), int)
    mask = np.zeros((20, 20), bool)
    mask[:, :10] = True
    n0 = unit([0.2, 0.2, 0.9])
    px = np.zeros((20, 20, 3), np.float32)
    px[:, :10] = encode(n0[None, None])[0, 0]
    px[:, 10:] = np.nan
    res = soften(px, island, 0.05, mask=mask)
    np.testing.assert_allclose(decoded(res["R"]), np.broadcast_to(n0, (20, 20, 3)), atol=1e-5)
    assert res["report"]["gutter"] == 200


def test_degenerate_layouts():
    n = random_normals((12, 10), seed=7)
    px = encode(n)
    # No island at all: the (repaired) input, re-encoded.
    res = soften(px, np.full((12, 10), -1), 0.1)
    for k in "RGB":
        np.testing.assert_allclose(decoded(res[k]), n, atol=2e-6)
    # Zero / NaN density: not blurred, no NaN.
    density = np.zeros((12, 10))
    density[0, 0] = np.nan
    res = soften(px, np.zeros((12, 10), int), density)
    for k in "RGB":
        np.testing.assert_allclose(decoded(res[k]), n, atol=2e-6)
    # Far too fine a density (mm given as m): sigmas of millions of texels, not clamped (soften no
    # longer clamps unless asked to): each Gaussian is flat over the 12 x 10 island, so every texel of
    # every map is the island's mean normal.  The report gives the true sigma (2.72 mm / 1e-6 mm).
    res = soften(px, np.zeros((12, 10), int), 1e-6)
    assert res["report"]["clamped"] == 0
    widest = np.sqrt(DEON_VARIANCES.max()) / 1e-6
    assert res["report"]["sigma_texels"]["R"][1] == pytest.approx(widest, rel=1e-6)
    mean = unit(n.reshape(-1, 3).mean(0))
    for k in "RGB":
        np.testing.assert_allclose(decoded(res[k]), np.broadcast_to(mean, (12, 10, 3)), atol=2e-6)
    # The clamp of the bakes before 2027 on request: sigmas clamped to MAX_SIGMA_TEXELS and counted.
    res = soften(px, np.zeros((12, 10), int), 1e-6, max_sigma=MAX_SIGMA_TEXELS)
    assert res["report"]["clamped"] == 120
    assert res["report"]["sigma_texels"]["R"][1] == MAX_SIGMA_TEXELS
    for k in "RGB":
        np.testing.assert_allclose(lengths(res[k]), 1.0, atol=1e-3)
    # Sparse, large island ids and single-texel islands.
    island = np.full((12, 10), -1)
    island[3, 3] = 10**9
    island[5:9, 5:9] = 7
    res = soften(px, island, 0.1)
    np.testing.assert_allclose(decoded(res["R"])[3, 3], n[3, 3], atol=2e-6)
    assert res["report"]["islands"] == 2
    with pytest.raises(ValueError):
        soften(px, np.zeros((3, 3), int), 0.1)
    with pytest.raises(ValueError):
        soften(px, np.zeros((12, 10)), 0.1)  # float ids
    with pytest.raises(ValueError):
        soften(px, np.zeros((12, 10), int), np.ones((3, 3)))


def test_directx_in_directx_out():
    island = two_islands()
    n = random_normals(island.shape, seed=8, z_min=0.4)
    gl = soften(encode(n), island, 0.1)
    dx = soften(encode(n, "DIRECTX"), island, 0.1, convention="DIRECTX")
    for k in "RGB":
        np.testing.assert_allclose(decode(dx[k], "DIRECTX").normals, decoded(gl[k]), atol=1e-5)


def test_bench_smoke():
    result = bench_soften(size=96, repeat=1)
    assert result["size"] == 96 and result["islands"] == 3 and result["seconds"] > 0


@settings(max_examples=30, deadline=None)
@given(
    hnp.arrays(
        np.float32,
        st.tuples(st.integers(1, 9), st.integers(1, 9), st.sampled_from([3, 4])),
        elements=st.one_of(
            st.floats(0, 1, width=32),
            st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 0.5]),
        ),
    ),
    st.integers(0, 2**31 - 1),
    st.sampled_from(["OPENGL", "DIRECTX"]),
)
def test_random_images_give_finite_unit_maps(pixels, seed, convention):
    h, w = pixels.shape[:2]
    rng = np.random.default_rng(seed)
    island = rng.integers(-1, 3, (h, w))
    density = rng.choice([0.0, np.nan, 0.01, 0.05, 0.3, np.inf], (h, w))
    dec = decode(pixels, convention)
    assert np.isfinite(dec.normals).all()
    np.testing.assert_allclose(np.linalg.norm(dec.normals, axis=-1), 1.0, atol=1e-5)
    res = soften(pixels, island, density, convention=convention)
    assert res["report"]["repaired"] == dec.repaired
    for k in "RGB":
        out = res[k]
        assert out.shape == (h, w, 3) and out.dtype == np.float32
        assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
        np.testing.assert_allclose(np.linalg.norm(decode(out, convention).normals, axis=-1), 1.0, atol=1e-5)
        np.testing.assert_allclose(lengths(out), 1.0, atol=1e-3)
