"""Per-channel softened tangent-space normal maps (numpy only, no bpy).

Pre-integrated skin shades each colour channel with its own normal: red light
scatters past several surface bumps, so red sees a blurrier normal than green
and blue.  :func:`soften` pre-filters a detailed normal map once per channel
with a Gaussian whose width comes from the diffusion profile and the local
texel density, giving three maps ("R", "G", "B") for the node group.

Images follow Blender: arrays (H, W, C), row 0 at the bottom; values encoded
as n * 0.5 + 0.5 in [0, 1], Non-Color data.  "OPENGL" maps (Blender's) have
green = +Y; "DIRECTX" maps store -Y in green.

Blur kernel.  Each channel's map is blurred with the channel's own sum of Gaussians, the profile's
(``kernel="profile"``, the default): normalize(sum_i w_ci G_i * N), each G_i of variance v_i mm^2
converted to texels with the local mm per texel.  For a bump of spatial frequency f this keeps the
share sum_i w_ci exp(-2 pi^2 v_i f^2) of its slope, which is what diffusing the bump's irradiance
keeps (the texture-space truth, ``docs/texture_truth.md``).  ``kernel="variance"`` (the bake before
2026-12) blurs with the single Gaussian of the channel's variance sigma_c^2 = sum_i w_ci v_i
(``Profile.per_axis_sigma_mm``: 1.18 / 0.26 / 0.16 mm for ``DEON_SKIN``), whose response
exp(-2 pi^2 sigma_c^2 f^2) removes the mid frequencies that the sum of Gaussians keeps through its
narrow terms: for red at a 4 mm wavelength it keeps 0.18 of the slope where the profile keeps 0.50.

Blur method (see :func:`soften`).  Normalised convolution per UV island, on
the island's bounding box: each kernel's blur is sum_l w_l(x) G_l * (N m) /
sum_l w_l(x) G_l * m, with m the island's mask and G_l a few fixed Gaussian
levels (the per-texel mixture of two levels is exactly a normalised
convolution with the mixture kernel).  With one kernel per channel the
division is skipped: it is a positive factor per texel, and the result is
renormalised.  The profile's kernels share one ladder of levels, so each level
is blurred once for all of them (twice as fine below 2 texels).  Levels are a geometric
ladder (ratio ``LEVEL_RATIO`` = 2^(1/4)) spanning the island's sigma range
per channel; the two levels around a texel's sigma are mixed with weights that
make the mixture's variance equal sigma^2.  Each level is a separable blur done
as banded matrix products (BLAS; tiles of 64-256 rows), costing about
2 (tile + 2r) flops per texel and axis whatever sigma, with zero padding
outside the bounding box (outside the island, so no darkening at borders or at
the image edge).  Kernels are sampled Gaussians truncated at 4 sigma and
normalised, with their parameter adjusted so that the discrete variance is
exactly sigma^2 (:func:`gaussian_kernel`).
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import numpy as np

from .profile import DEON_SKIN, Profile
from .uvraster import _dilate_inplace

__all__ = [
    "CONVENTIONS",
    "Decoded",
    "LEVEL_RATIO",
    "MAX_SIGMA_TEXELS",
    "KERNELS",
    "MIN_LENGTH",
    "blur_sigma_texels",
    "decode",
    "encode",
    "gaussian_kernel",
    "soften",
]

CONVENTIONS = ("OPENGL", "DIRECTX")
CHANNELS = ("R", "G", "B")
# What each channel's map is blurred with: the profile's own sum of Gaussians, or (the bake before
# 2026-12) one Gaussian of the channel's variance.
KERNELS = ("profile", "variance")

#: Decoded vectors shorter than this (or not finite) are repaired to (0, 0, 1).  1/64 catches an
#: 8-bit mid-grey pixel (128, 128, 128), length 0.0068, which encodes no direction.
MIN_LENGTH = 1.0 / 64.0
#: Ratio between consecutive sigma levels of the blur ladder.
LEVEL_RATIO = 2.0**0.25
#: Sigmas are clamped to this many texels (at that width the map is close to the island's mean).
MAX_SIGMA_TEXELS = 64.0
#: Gutter rings filled by averaging dilation; farther gutter texels get a pull-push fill.
GUTTER_MARGIN = 16
#: Below this sigma (texels) a level is mixed with the unblurred map instead of another level.
_SIGMA_LOW = 0.25
#: A channel whose largest sigma is below this (texels) is not blurred at all.
_SIGMA_NEGLIGIBLE = 0.02
#: An island whose sigmas span less than this ratio is blurred with one level (their geometric mean).
_UNIFORM_RATIO = 1.02
#: Kernels are truncated at this many sigmas.
_TRUNCATE = 4.0
# Below this sigma (texels) the profile kernel's shared ladder of levels is twice as fine.
_FINE_BELOW = 2.0


class Decoded(NamedTuple):
    """:func:`decode`'s result: unit ``normals`` (H, W, 3) float32 and the number of ``repaired`` pixels."""

    normals: np.ndarray
    repaired: int


def _check_convention(convention) -> str:
    conv = str(convention).upper()
    if conv not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    return conv


def _unit(v, fallback=None, min_length=MIN_LENGTH):
    """Normalise (..., 3) float32 in place along the last axis; returns (v, bad mask).

    Vectors shorter than ``min_length`` or not finite become ``fallback`` (default (0, 0, 1)).
    """
    length = np.sqrt(np.einsum("...k,...k->...", v, v))
    with np.errstate(invalid="ignore"):
        bad = ~(length >= min_length) | ~np.isfinite(length)
    if bad.any():
        v[bad] = (0.0, 0.0, 1.0) if fallback is None else fallback[bad]
        length[bad] = np.sqrt(np.einsum("...k,...k->...", v[bad], v[bad]))
    v /= length[..., None]
    return v, bad


def decode(pixels, convention="OPENGL") -> Decoded:
    """Decode an encoded tangent-space normal map to unit vectors.

    ``pixels`` (H, W, C) with C = 3 or 4 (alpha ignored) or 2 (X, Y only; Z = sqrt(1 - X^2 - Y^2)).
    Integer dtypes are divided by their maximum (255 for uint8, 65535 for uint16); floats are taken
    as already in [0, 1] (Blender's ``Image.pixels``).  n = 2 v - 1; "DIRECTX" flips green (Y).
    Pixels with a NaN or Inf component, or shorter than ``MIN_LENGTH`` after decoding (zero, mid
    grey), become (0, 0, 1); everything is renormalised.  Returns ``Decoded(normals (H, W, 3)
    float32, repaired: int)``.
    """
    conv = _check_convention(convention)
    px = np.asarray(pixels)
    if px.ndim != 3 or px.shape[2] not in (2, 3, 4):
        raise ValueError(f"a normal map must be (H, W, 2|3|4), got shape {px.shape}")
    if px.dtype == bool or not (np.issubdtype(px.dtype, np.integer) or np.issubdtype(px.dtype, np.floating)):
        raise ValueError(f"unsupported pixel dtype {px.dtype}")
    h, w, c = px.shape
    n = np.empty((h, w, 3), dtype=np.float32)
    if np.issubdtype(px.dtype, np.integer):
        scale = 2.0 / float(np.iinfo(px.dtype).max)
        src = px[..., : min(c, 3)]
        with np.errstate(all="ignore"):
            n[..., : src.shape[2]] = src * np.float32(scale) - np.float32(1.0)
    else:
        with np.errstate(all="ignore"):
            n[..., : min(c, 3)] = px[..., : min(c, 3)].astype(np.float32) * 2.0 - 1.0
    if c == 2:
        with np.errstate(all="ignore"):
            n[..., 2] = np.sqrt(np.maximum(1.0 - n[..., 0] ** 2 - n[..., 1] ** 2, 0.0))
    if conv == "DIRECTX":
        n[..., 1] *= -1.0
    with np.errstate(all="ignore"):
        n, bad = _unit(n)  # a NaN or Inf component makes the length non-finite
    return Decoded(n, int(np.count_nonzero(bad)))


def encode(normals, convention="OPENGL") -> np.ndarray:
    """Encode vectors (H, W, 3) as float32 RGB in [0, 1] (n * 0.5 + 0.5, clipped).

    Vectors are normalised first (NaN, Inf or near-zero ones become (0, 0, 1)); "DIRECTX" stores -Y.
    """
    conv = _check_convention(convention)
    n = np.array(normals, dtype=np.float32, copy=True)
    if n.ndim < 1 or n.shape[-1] != 3:
        raise ValueError(f"normals must be (..., 3), got shape {n.shape}")
    with np.errstate(all="ignore"):
        n[~np.isfinite(n).all(axis=-1)] = (0.0, 0.0, 1.0)
        n, _ = _unit(n)
    if conv == "DIRECTX":
        n[..., 1] *= -1.0
    n *= 0.5
    n += 0.5
    np.clip(n, 0.0, 1.0, out=n)
    return n


def blur_sigma_texels(profile: Profile = DEON_SKIN, mm_per_texel=1.0) -> np.ndarray:
    """Per-channel blur sigma in texels: ``profile.per_axis_sigma_mm()`` (R, G, B) / mm_per_texel.

    ``mm_per_texel`` scalar or (H, W); returns float32 (..., 3): (3,) for a scalar, (H, W, 3) for a
    map.  The spread is the per-axis standard deviation sqrt(sum_i w_i v_i) of each channel's sum of
    Gaussians.  Texels with a non-positive or non-finite density (no surface there, e.g. outside
    the layout) get sigma 0 (not blurred).  No clamping here (:func:`soften` clamps).
    """
    spread = np.asarray(profile.per_axis_sigma_mm(), dtype=np.float64)
    d = np.asarray(mm_per_texel, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(np.isfinite(d) & (d > 0), 1.0 / d, 0.0)
    inv[~np.isfinite(inv)] = 0.0
    return (inv[..., None] * spread).astype(np.float32)


def _sampled(sigma_param, r):
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_param) ** 2)
    return k / k.sum(), x


def gaussian_kernel(sigma) -> np.ndarray:
    """1-D kernel (2r + 1,) float64, r = max(1, ceil(4 sigma)), summing to 1, of variance sigma^2.

    A sampled Gaussian truncated at 4 sigma, whose parameter is adjusted (bisection) so that the
    discrete variance is exactly sigma^2: truncation alone loses 0.03 % of it, and below a texel
    sampling loses much more (a sampled Gaussian of sigma = 0.5 has variance 0.214, not 0.25).
    sigma <= 0.25 gives three taps [a, 1 - 2a, a], a = sigma^2 / 2; sigma = 0 the identity [1].
    """
    sigma = float(sigma)
    if not math.isfinite(sigma) or sigma < 0:
        raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
    return _kernel_cached(sigma).copy()


@functools.lru_cache(maxsize=256)
def _kernel_cached(sigma):
    if sigma == 0:
        return np.ones(1)
    r = max(1, int(math.ceil(_TRUNCATE * sigma)))
    target = sigma * sigma
    if r == 1:
        # Three taps [a, 1 - 2a, a]: variance 2a.
        a = target / 2.0
        return np.array([a, 1.0 - 2.0 * a, a])
    lo, hi = 0.5 * sigma, max(1.5 * sigma, 0.6)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        k, x = _sampled(mid, r)
        if np.dot(k, x * x) < target:
            lo = mid
        else:
            hi = mid
    return _sampled(0.5 * (lo + hi), r)[0]


_BAND_CACHE: dict = {}


def _band(sigma, tile):
    """Toeplitz block (tile, tile + 2r) float32 with the kernel on each row, and r."""
    key = (float(sigma), tile)
    hit = _BAND_CACHE.get(key)
    if hit is None:
        k = _kernel_cached(float(sigma)).astype(np.float32)
        r = (k.size - 1) // 2
        band = np.zeros((tile, tile + 2 * r), dtype=np.float32)
        rows = np.arange(tile)[:, None]
        band[rows, rows + np.arange(2 * r + 1)[None, :]] = k
        if len(_BAND_CACHE) > 64:
            _BAND_CACHE.clear()
        hit = _BAND_CACHE[key] = (band, r)
    return hit


def _tile_for(r, n):
    tile = 64 if r <= 16 else 128 if r <= 40 else 256
    return max(1, min(tile, n))


def _blur_rows(x, sigma):
    """Blur (n, q) float32 along axis 0 (zero outside): banded matrix products, tile by tile."""
    n = x.shape[0]
    r = max(1, int(math.ceil(_TRUNCATE * sigma)))
    tile = _tile_for(r, n)
    band, r = _band(sigma, tile)
    out = np.empty_like(x)
    for i0 in range(0, n, tile):
        i1 = min(i0 + tile, n)
        lo, hi = max(i0 - r, 0), min(i1 + r, n)
        np.matmul(band[: i1 - i0, lo - (i0 - r) : hi - (i0 - r)], x[lo:hi], out=out[i0:i1])
    return out


def _blur_cols(x, sigma):
    """Blur (q, n) float32 along axis 1 (zero outside)."""
    n = x.shape[1]
    r = max(1, int(math.ceil(_TRUNCATE * sigma)))
    tile = _tile_for(r, n)
    band, r = _band(sigma, tile)
    out = np.empty_like(x)
    for j0 in range(0, n, tile):
        j1 = min(j0 + tile, n)
        lo, hi = max(j0 - r, 0), min(j1 + r, n)
        out[:, j0:j1] = x[:, lo:hi] @ band[: j1 - j0, lo - (j0 - r) : hi - (j0 - r)].T
    return out


def _blur(x, sigma):
    """Separable Gaussian blur of (h, 3, w) float32 with zero padding; sigma 0 is the identity."""
    if sigma == 0:
        return x
    h, c, w = x.shape
    y = _blur_rows(x.reshape(h, c * w), sigma).reshape(h, c, w)
    return _blur_cols(y.reshape(h * c, w), sigma).reshape(h, c, w)


def _kernel_variance(sigma):
    k = _kernel_cached(float(sigma))
    x = np.arange(k.size) - (k.size - 1) / 2
    return float(np.dot(k, x * x))


def _levels(lo, hi, ratio):
    """Sigma levels (texels, ascending) whose variances bracket every sigma in [lo, hi]."""
    if hi <= _SIGMA_NEGLIGIBLE:
        return [0.0]
    out = []
    if lo < _SIGMA_LOW:
        out.append(0.0)
        lo = min(max(lo, _SIGMA_LOW), hi)
    if hi <= lo * _UNIFORM_RATIO:
        return out + [math.sqrt(lo * hi)]  # within 1 % of every sigma in the range
    n = int(math.ceil(math.log(hi / lo) / math.log(ratio) - 1e-9)) + 1
    return out + [lo * (hi / lo) ** (i / (n - 1)) for i in range(n)]


def _shared_levels(lo, hi, ratio):
    """Per component, the levels of one ladder spanning all of [lo_j, hi_j] that bracket its range."""
    lo_all, hi_all = float(np.min(lo)), float(np.max(hi))
    # Twice as fine below _FINE_BELOW texels, where sampled kernels change shape fastest (and cost little).
    split = min(max(lo_all, _FINE_BELOW), hi_all)
    ladder = _levels(lo_all, split, math.sqrt(ratio))
    if hi_all > split:
        ladder += [x for x in _levels(split, hi_all, ratio) if x > split]
    out = []
    for a, b in zip(lo, hi):
        if b <= _SIGMA_NEGLIGIBLE or len(ladder) == 1:
            out.append([0.0] if b <= _SIGMA_NEGLIGIBLE else ladder)
            continue
        first = max(i for i, x in enumerate(ladder) if x <= max(a, ladder[0]))
        last = min((i for i, x in enumerate(ladder) if x >= b * (1 - 1e-9)), default=len(ladder) - 1)
        out.append(ladder[first:max(last, first) + 1])
    return out


def _hat(var, levels_var, k):
    """Weight (h, w) float32 of level k for target variances ``var``: piecewise linear in variance."""
    v = levels_var
    n = len(v)
    if n == 1:
        return None
    if k == 0:
        w = (v[1] - var) * np.float32(1.0 / (v[1] - v[0]))
    elif k == n - 1:
        w = (var - v[k - 1]) * np.float32(1.0 / (v[k] - v[k - 1]))
    else:
        w = np.minimum((var - v[k - 1]) * np.float32(1.0 / (v[k] - v[k - 1])), (v[k + 1] - var) * np.float32(1.0 / (v[k + 1] - v[k])))
    return np.clip(w, 0.0, 1.0, out=w)


def _island_boxes(lab, n_labels):
    """Per label (row0, row1, col0, col1) inclusive bounding boxes and texel counts (O(HW) bincounts)."""
    h, w = lab.shape
    r_idx, c_idx = np.nonzero(lab >= 0)
    ids = lab[r_idx, c_idx]
    counts = np.bincount(ids, minlength=n_labels)
    rows_any = np.bincount(ids * h + r_idx, minlength=n_labels * h).reshape(n_labels, h) > 0
    cols_any = np.bincount(ids * w + c_idx, minlength=n_labels * w).reshape(n_labels, w) > 0
    r0 = np.argmax(rows_any, axis=1)
    r1 = h - 1 - np.argmax(rows_any[:, ::-1], axis=1)
    c0 = np.argmax(cols_any, axis=1)
    c1 = w - 1 - np.argmax(cols_any[:, ::-1], axis=1)
    return r0, r1, c0, c1, counts


def _down2(a):
    """Sum of 2x2 blocks of (h, w, ...) (odd sizes padded with zeros)."""
    if a.shape[0] % 2 or a.shape[1] % 2:
        a = np.pad(a, ((0, a.shape[0] % 2), (0, a.shape[1] % 2)) + ((0, 0),) * (a.ndim - 2))
    out = a[0::2, 0::2] + a[1::2, 0::2]
    out += a[0::2, 1::2]
    out += a[1::2, 1::2]
    return out


def _push2(fine, coarse, where):
    """fine[y, x] = coarse[y // 2, x // 2] where ``where`` (H, W) holds, in place, no temporaries."""
    for dy in (0, 1):
        for dx in (0, 1):
            sub = fine[dy::2, dx::2]
            np.copyto(sub, coarse[: sub.shape[0], : sub.shape[1]], where=where[dy::2, dx::2, None])


def _unit_groups(a):
    """Normalise (..., 3k) float32 in place, each consecutive 3 components a vector; 0 -> (0, 0, 1)."""
    v = a.reshape(a.shape[:-1] + (-1, 3))
    length = np.sqrt(np.einsum("...k,...k->...", v, v))
    bad = ~(length > 1e-20)
    if bad.any():
        v[bad] = (0.0, 0.0, 1.0)
        length[bad] = 1.0
    v /= length[..., None]
    return a


def _fill_gutters(maps, valid, margin):
    """Fill the texels outside ``valid`` of each (H, W, 3) float32 unit-vector map, in place.

    The maps must be zero there.  The first ``margin`` rings by averaging dilation (as
    ``uvraster.dilate``); the rest (``margin=None``: none) by pull-push: a pyramid of 2x2 sums of
    the known texels, each unknown texel taking the mean of the finest coarser block that holds
    known texels (nearest).  Every filled vector is renormalised.
    """
    h, w = valid.shape
    _, known = _dilate_inplace(maps, valid, margin, return_mask=True)
    ring = known & ~valid
    if known.all():
        rest = None
    else:
        rest = ~known
        weights = [_down2(known.astype(np.float32))]
        while weights[-1].shape[0] > 1 or weights[-1].shape[1] > 1:
            weights.append(_down2(weights[-1]))
    for img in maps:
        if ring.any():
            img[ring] = _unit_groups(img[ring])
        if rest is None:
            continue
        # Pull (unknown texels are zero, so the sums need no masking).
        sums = [_down2(img)]
        while len(sums) < len(weights):
            sums.append(_down2(sums[-1]))
        # Push, coarse to fine.
        value = sums[-1] / np.maximum(weights[-1], 1e-30)[..., None]
        for k in range(len(sums) - 2, -1, -1):
            have = weights[k] > 0
            fine = np.empty_like(sums[k])
            np.divide(sums[k], weights[k][..., None], out=fine, where=have[..., None])
            _push2(fine, value, ~have)
            value = fine
        _unit_groups(value)
        _push2(img, value, rest)
    return maps


def _components(profile: Profile, kernel: str):
    """(spreads (n,) mm, weights (n, 3)) of the blur kernels summed per channel: each of the profile's
    Gaussians with its weights ("profile"), or one Gaussian per channel of the channel's variance."""
    if kernel == "profile":
        weights = profile.weight_array
        keep = (weights > 0).any(axis=1)
        return np.sqrt(profile.variance_array[keep]), weights[keep]
    if kernel == "variance":
        return np.asarray(profile.per_axis_sigma_mm(), dtype=np.float64), np.eye(3)
    raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def _island_sum(normals, m, inv2, spread, weights, levels, max_sigma, need_mass, timing, report):
    """Per channel, the (h, 3, w) float32 sum of the kernels' blurs of the island's normals (``m`` its
    mask in the crop), before normalisation.  Component j's blur at a texel mixes the two levels
    around its sigma (``_hat``); with several components per channel each is a normalised
    convolution (divided by the blurred mask) so that the weights hold up to the island's border."""
    src = normals.transpose(0, 2, 1) * m[:, None, :]  # (h, 3, w), zero off the island
    if need_mass:
        src = np.concatenate([src, m[:, None, :].astype(np.float32)], axis=1)  # the mask as a 4th row
    level_var = [[_kernel_variance(x) for x in lv] for lv in levels]
    var = [None if len(lv) == 1 else np.minimum(inv2 * np.float32(spread[j] ** 2), np.float32(max_sigma**2))
           for j, lv in enumerate(levels)]
    sums = [None] * len(levels)
    t_blur = time.perf_counter()
    for sigma in sorted({x for lv in levels for x in lv}):
        t_b = time.perf_counter()
        blurred = _blur(src, sigma)
        timing["blur"] = timing.get("blur", 0.0) + time.perf_counter() - t_b
        report["levels"] += 1
        for j, lv in enumerate(levels):
            if sigma not in lv:
                continue
            if var[j] is None:
                sums[j] = blurred  # the only level: weight 1 (read only from here on)
                continue
            term = blurred * _hat(var[j], level_var[j], lv.index(sigma))[:, None, :]
            if sums[j] is None:
                sums[j] = term
            else:
                sums[j] += term
    timing["levels"] = timing.get("levels", 0.0) + time.perf_counter() - t_blur
    if not need_mass:  # one kernel per channel: its blur, whose direction is all that counts
        return [sums[int(np.flatnonzero(weights[:, c])[0])] for c in range(3)]
    acc = [None, None, None]
    for j, total in enumerate(sums):
        mass = np.maximum(total[:, 3:4, :], np.float32(1e-30))
        mean = total[:, :3, :] / mass
        for c in range(3):
            if weights[j, c] > 0:
                term = mean * np.float32(weights[j, c])
                acc[c] = term if acc[c] is None else acc[c] + term
    return acc


def _checked_inputs(island, mask, mm_per_texel, shape):
    """:func:`soften`'s island map and density, checked against the image's (H, W) ``shape``: (island ids
    int64 (H, W), -1 in no island or outside ``mask``; mm per texel float64, scalar or (H, W))."""
    h, w = shape
    lab = np.asarray(island)
    if lab.shape != (h, w):
        raise ValueError(f"island must be (H, W) = {(h, w)}, got {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError("island must hold integer island ids (negative: no island)")
    lab = lab.astype(np.int64)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (h, w):
            raise ValueError(f"mask must be (H, W) = {(h, w)}, got {mask.shape}")
        lab = np.where(mask, lab, -1)
    density = np.asarray(mm_per_texel, dtype=np.float64)
    if density.ndim not in (0, 2) or (density.ndim == 2 and density.shape != (h, w)):
        raise ValueError(f"mm_per_texel must be a scalar or (H, W) = {(h, w)}, got shape {density.shape}")
    return lab, density


def _inverse_density_squared(density, shape):
    """(H, W) float32 squared inverse density (1/mm^2 per texel^2); 0 where there is no valid density."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv2 = np.where(np.isfinite(density) & (density > 0), 1.0 / (density * density), 0.0)
    return np.broadcast_to(np.where(np.isfinite(inv2), inv2, 0.0).astype(np.float32), shape)


def _compact_labels(lab, valid):
    """(island map, number of labels): sparse ids (far more ids than texels) renumbered 0, 1, ..."""
    ids = lab[valid]
    if ids.max() >= max(4 * ids.size, 1 << 16):  # sparse ids: compact them
        _, inverse = np.unique(ids, return_inverse=True)
        lab = np.full(lab.shape, -1, np.int64)
        lab[valid] = inverse.reshape(-1)
    return lab, int(lab.max()) + 1


def _island_sigmas(inv2_isl, spread, max_sigma):
    """Per kernel component, the (lo, hi) sigma (texels, clamped to ``max_sigma``) over an island's texels
    (their squared inverse densities ``inv2_isl``), and how many of them the widest component clamps."""
    q_lo, q_hi = float(inv2_isl.min()), float(inv2_isl.max())
    lo = np.minimum(spread * math.sqrt(q_lo), max_sigma)
    hi = np.minimum(spread * math.sqrt(q_hi), max_sigma)
    clamped = int(np.count_nonzero(spread.max() * np.sqrt(inv2_isl) > max_sigma))
    return lo, hi, clamped


def _island_levels(lo, hi, kernel, level_ratio):
    """Per kernel component, the blur levels (texels) bracketing its sigma range [lo, hi] on an island."""
    if kernel == "profile":  # one ladder shared by the Gaussians: each level blurred once
        return _shared_levels(lo, hi, level_ratio)
    return [_levels(lo[j], hi[j], level_ratio) for j in range(len(lo))]


def _island_crop(levels, box, shape):
    """The island's inclusive bounding ``box`` (row0, row1, col0, col1) grown by the widest level's
    kernel radius and clipped to the image ``shape``: a pair of slices."""
    h, w = shape
    row0, row1, col0, col1 = box
    r_max = max(1, int(math.ceil(_TRUNCATE * max(max(lv) for lv in levels))))
    y0, y1 = max(int(row0) - r_max, 0), min(int(row1) + 1 + r_max, h)
    x0, x1 = max(int(col0) - r_max, 0), min(int(col1) + 1 + r_max, w)
    return (slice(y0, y1), slice(x0, x1))


def _store_island(out, acc, m, normals, crop):
    """Normalise each channel's blur sum ``acc[c]`` ((h, 3, w), in place; channels may share one) and
    copy it into ``out[c][crop]`` on the island's texels ``m``; ``normals`` is the decoded crop."""
    done = {}
    for c in range(3):
        a = acc[c]
        if id(a) not in done:
            length = np.sqrt(np.einsum("ikj,ikj->ij", a, a))  # (h, w)
            # Only exact cancellation gives 0 on island texels (the texel itself has weight > 0).
            tiny = m & ~(length > 1e-30)
            np.maximum(length, np.float32(1e-30), out=length)
            a /= length[:, None, :]  # acc arrays are ours (src is not needed any more)
            if tiny.any():
                a.transpose(0, 2, 1)[tiny] = normals[tiny]
            done[id(a)] = a
        np.copyto(out[c][crop], a.transpose(0, 2, 1), where=m[..., None])


def _soften_islands(out, normals, lab, valid, inv2, spread, weights, kernel, max_sigma, level_ratio, timing,
                    report):
    """Write every island's per-channel softened unit normals into ``out`` (3, H, W, 3) on its texels;
    counts ``islands``, ``levels``, ``clamped`` and sets ``sigma_texels`` in ``report``."""
    used = weights > 0  # (components, 3)
    need_mass = bool((used.sum(axis=0) > 1).any())
    lab, n_labels = _compact_labels(lab, valid)
    r0, r1, c0, c1, counts = _island_boxes(lab, n_labels)
    sig_lo, sig_hi = np.full(3, np.inf), np.zeros(3)
    for label in np.flatnonzero(counts):
        report["islands"] += 1
        box = (slice(r0[label], r1[label] + 1), slice(c0[label], c1[label] + 1))
        lo, hi, clamped = _island_sigmas(inv2[box][lab[box] == label], spread, max_sigma)
        report["clamped"] += clamped
        for c in range(3):
            sig_lo[c] = min(sig_lo[c], float(lo[used[:, c]].min()))
            sig_hi[c] = max(sig_hi[c], float(hi[used[:, c]].max()))
        levels = _island_levels(lo, hi, kernel, level_ratio)
        crop = _island_crop(levels, (r0[label], r1[label], c0[label], c1[label]), lab.shape)
        m = lab[crop] == label
        acc = _island_sum(normals[crop], m, inv2[crop], spread, weights, levels, max_sigma, need_mass,
                          timing, report)
        _store_island(out, acc, m, normals[crop], crop)
    for c, name in enumerate(CHANNELS):
        report["sigma_texels"][name] = (float(sig_lo[c]), float(sig_hi[c]))


def _outside_islands(out, normals, valid, fill_gutters, gutter_margin, report):
    """The gutters (texels in no island) of ``out``: filled from the islands (``fill_gutters``, counted in
    ``report["gutter"]``) or the decoded input ``normals``."""
    gutter = ~valid
    if fill_gutters and gutter.any():
        report["gutter"] = int(np.count_nonzero(gutter))
        _fill_gutters(list(out), valid, None if gutter_margin is None else int(gutter_margin))
    elif gutter.any():
        for c in range(3):
            out[c][gutter] = normals[gutter]


def _encoded_maps(out, conv):
    """Encode the unit vectors ``out`` (3, H, W, 3) in place in convention ``conv``: {"R", "G", "B"} views."""
    if conv == "DIRECTX":
        out[..., 1] *= -1.0
    out *= np.float32(0.5)
    out += np.float32(0.5)
    np.clip(out, 0.0, 1.0, out=out)
    return {name: out[c] for c, name in enumerate(CHANNELS)}


def soften(normal_pixels, island, mm_per_texel, profile: Profile = DEON_SKIN, convention="OPENGL", mask=None,
           *, kernel="profile", max_sigma=MAX_SIGMA_TEXELS, level_ratio=LEVEL_RATIO, fill_gutters=True,
           gutter_margin=GUTTER_MARGIN) -> dict:
    """The three per-channel softened normal maps of a detailed tangent-space normal map.

    ``normal_pixels`` (H, W, 2|3|4) encoded (see :func:`decode`); ``island`` (H, W) int: UV island
    id per texel (``uvraster.island_map``), negative for texels in no island; ``mm_per_texel``
    scalar or (H, W) (``uvraster.texel_density_mm``); ``mask`` optional (H, W) bool: texels outside
    it count as in no island.

    Returns ``{"R", "G", "B"}`` encoded float32 (H, W, 3) maps in ``convention`` plus ``"report"``
    (a dict: ``repaired`` input pixels, ``islands``, ``levels`` blurred (summed over islands),
    ``sigma_texels`` (min, max) per channel over island texels after clamping (over the channel's
    Gaussians for the profile kernel), ``clamped`` island
    texels whose widest sigma exceeded ``max_sigma`` (a density in the wrong unit, typically),
    ``gutter`` texels filled, ``seconds`` and a ``timing_s`` breakdown).  The three maps are views
    of one (3, H, W, 3) buffer, each C-contiguous.

    Each island texel x of channel c gets normalize(sum over the island of K_c,x(y) N(y)), over
    texels y of x's own island only: with ``kernel="profile"`` K_c,x is the channel's sum of the
    profile's Gaussians, each of sigma_i(x) = sqrt(v_i) / mm_per_texel(x) texels and normalised over
    the island; with ``kernel="variance"`` one Gaussian of sigma_c(x) = spread_c / mm_per_texel(x)
    (see the module docstring), so nothing bleeds across island borders and a constant-normal
    island stays exactly constant up to its border.  Sigmas above ``max_sigma`` texels are clamped;
    texels with no valid density (0, NaN, Inf) are not blurred.  ``level_ratio``: ratio between the
    blur levels (accuracy against speed, see the module docstring).

    Texels in no island (gutters) are then all filled (``fill_gutters=True``): the first
    ``gutter_margin`` rings (16, a usual bake margin; None: all) by averaging dilation from the
    island edges (``uvraster.dilate``), the rest by a pull-push pyramid fill, all renormalised, so
    bilinear and mip-mapped lookups near seams read island-like normals.  With
    ``fill_gutters=False`` gutters keep the decoded input.  With no island texel at all, each map
    is the decoded (repaired) input re-encoded.

    Cost: per island, its bounding box grown by the kernel radius, times the number of levels
    (about 3 per channel for a 1.5x density range, 1 per channel for a uniform density), times
    about 2 x 2 (tile + 2r) flops per texel, plus ~10 elementwise passes; texels of other islands
    inside a box are masked out, never looped over.  Gutter filling costs O(margin x island
    perimeter) for the dilation and O(H W) for the pull-push.  On the 2-core development machine
    (:func:`bench`: three islands, 0.12-0.3 mm/texel at 2048^2, half the image gutter) the variance
    kernel takes about 0.35 s at 1024^2 and 1.5 s at 2048^2, the profile kernel (about 20 levels an
    island, four rows each with the mask) 2.5-3x that; peak memory about 10 x the float32 RGB image
    (14 x for the profile kernel).
    """
    t_start = time.perf_counter()
    conv = _check_convention(convention)
    dec = decode(normal_pixels, conv)
    normals = dec.normals
    timing = {"decode": time.perf_counter() - t_start}
    h, w, _ = normals.shape
    lab, density = _checked_inputs(island, mask, mm_per_texel, (h, w))
    spread, weights = _components(profile, kernel)
    max_sigma = float(max_sigma)
    inv2 = _inverse_density_squared(density, (h, w))
    valid = lab >= 0
    report = {"repaired": dec.repaired, "islands": 0, "levels": 0, "sigma_texels": {c: (0.0, 0.0) for c in CHANNELS},
              "clamped": 0, "gutter": 0, "seconds": 0.0, "timing_s": timing}
    t_mark = time.perf_counter()
    timing["prepare"] = t_mark - t_start - timing["decode"]
    out = np.zeros((3, h, w, 3), dtype=np.float32)  # the R, G, B unit vectors, then encoded in place
    if valid.any():
        _soften_islands(out, normals, lab, valid, inv2, spread, weights, kernel, max_sigma, level_ratio,
                        timing, report)
        timing["islands"] = time.perf_counter() - t_mark
        t_mark = time.perf_counter()
        _outside_islands(out, normals, valid, fill_gutters, gutter_margin, report)
    else:
        out[:] = normals
    timing["gutter"] = time.perf_counter() - t_mark
    t_mark = time.perf_counter()
    maps = _encoded_maps(out, conv)
    timing["encode"] = time.perf_counter() - t_mark
    report["seconds"] = time.perf_counter() - t_start
    maps["report"] = report
    return maps
