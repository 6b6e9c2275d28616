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

Blur method (see :func:`soften`).  Per UV island a normalised convolution: for each of the kernel's
Gaussians j (the profile's six, or one per channel) mean_j(x) = G_j,x * (N m) / G_j,x * m, with m the
island's mask and G_j,x of sigma s_j / mm_per_texel(x) texels at the texel x itself; the channel's map
is normalize(sum_j w_cj mean_j).  Other islands and the gutter weigh nothing (m is 0 there), so nothing
bleeds across a border and nothing darkens at borders or at the image edge.

- Levels.  Each Gaussian has a ladder of levels spanning its sigmas on the island (geometric, ratio
  ``LEVEL_RATIO`` = 2^(1/4), twice as fine below 1 texel; a single level at exactly its sigma where the
  island's density is uniform).  A texel mixes the two levels around its sigma with weights that make
  the mixture's variance sigma^2; numerators and masses are mixed alike and divided last, so the
  result is exactly a normalised convolution with the mixture kernel.
- Octaves.  A level is blurred on the coarsest octave o where its sigma is still at least
  ``_OCTAVE_SIGMA`` = 2 texels of that octave: the island's rows (N m, m) are reduced 2x per octave
  (prefiltered with a Gaussian of 1.5 texels against aliasing, 2x2 means), the level blurred with
  sigma_o = sqrt((sigma^2 - E_o) / 4^o), E_o = 3.5 (4^o - 1) / 3 the variance that the prefilters, means
  and upsamplings add (texels^2), and its numerator and mass brought back by 2x quadratic B-spline
  upsamplings and divided only at full resolution.  A level thus costs about the same per texel of its
  octave whatever its sigma, and octave o has 4^-o of the texels: wide sigmas are cheap (Scatter Scale 4
  costs no more than 1) and no sigma is clamped; beyond 512 island diagonals a Gaussian is flat over the
  island to 2e-6 and is taken as that.  On coarse octaves a level's weight follows the cells' mean
  1 / density^2 (and is upsampled with it); at full resolution each texel's own.
- Tiles.  Full resolution goes tile by tile (``_TILE`` = 256 texels, with a halo of its widest kernel),
  each tile blurring only the levels its own texels need, on the bounding box of the texels that weigh
  them, and octaves of more than 512^2 texels the same way on windows around the tile; smaller octaves
  once per island.  Tiles run on a few threads (numpy and BLAS release the GIL) and each is one step of
  :func:`soften_steps`.
- Blurs are separable banded matrix products (BLAS; tiles of 32-256 rows, about (tile + 2r)
  multiply-adds per texel and axis), zero outside the island's arrays.  Kernels are sampled Gaussians
  truncated at 4 sigma and normalised, their parameter adjusted so that the discrete variance is exactly
  sigma^2 (:func:`gaussian_kernel`).

Accuracy against exact blurs (scipy for a uniform density, a texel-by-texel sum otherwise;
``tests/test_normalmap_scale.py``), at Scatter Scale 1 and 4: <= 4e-5 on unit normals at a uniform
density; a sinusoidal bump field keeps sum_i w_ci exp(-2 pi^2 v_i f^2) of its slope to 1.5e-4; a density
falling 4x across an island <= 3.4e-3 (0.19 degree; the coarse octaves' weights follow the density over
a cell and the levels' two-term mixtures differ slightly from one Gaussian).

Memory beyond the inputs and the outputs (3 maps, (H, W, 3) float32, or uint16 / float16 with ``out_dtype``): one
island's octave arrays (1.7 floats per texel of its box), one tile's temporaries per thread, and for the
gutters bool masks and one map's half-size pull-push pyramid: 172 MB at 4096^2, 680 MB at 8192^2.
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import numpy as np

from .profile import DEON_SKIN, Profile
from .steps import run as run_steps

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
    "OUT_DTYPES",
    "soften",
    "soften_steps",
]

CONVENTIONS = ("OPENGL", "DIRECTX")
CHANNELS = ("R", "G", "B")
# What each channel's map is blurred with: the profile's own sum of Gaussians, or (the bake before
# 2026-12) one Gaussian of the channel's variance.
KERNELS = ("profile", "variance")

#: Decoded vectors shorter than this (or not finite) are repaired to (0, 0, 1).  1/64 catches an
#: 8-bit mid-grey pixel (128, 128, 128), length 0.0068, which encodes no direction.
MIN_LENGTH = 1.0 / 64.0
#: Ratio between consecutive sigma levels of a Gaussian's ladder.
LEVEL_RATIO = 2.0**0.25
#: The clamp of the bakes before 2027 (texels): :func:`soften` clamps sigmas only when passed
#: ``max_sigma`` (this, to reproduce them); by default every sigma is blurred exactly.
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
#: Below this sigma (texels) a Gaussian's ladder is twice as fine (sampled kernels change shape fastest).
_FINE_BELOW = 1.0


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
    n = _raw_normals(px)
    if conv == "DIRECTX":
        n[..., 1] *= -1.0
    with np.errstate(all="ignore"):
        n, bad = _unit(n)  # a NaN or Inf component makes the length non-finite
    return Decoded(n, int(np.count_nonzero(bad)))


def _raw_normals(px):
    """n = 2 v - 1 (H, W, 3) float32 of checked pixels (C = 2: Z rebuilt), OpenGL, not normalised."""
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
    return n


def _count_bad(px):
    """How many pixels of checked ``px`` :func:`decode` repairs (the same test, nothing normalised)."""
    n = _raw_normals(px)
    with np.errstate(all="ignore"):
        length = np.sqrt(np.einsum("...k,...k->...", n, n))
        return int(np.count_nonzero(~(length >= MIN_LENGTH) | ~np.isfinite(length)))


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



# --- separable blurs: banded matrix products ------------------------------------------------------

_BAND_CACHE: dict = {}


def _level_kernel(sigma, n):
    """(taps float32 (2r + 1,), r) of a level's 1-D kernel for an axis of ``n`` pixels.

    :func:`gaussian_kernel` (variance exactly sigma^2, truncated at 4 sigma) when its radius fits in
    the axis; otherwise (sigma far wider than the array) the untruncated sampled Gaussian over every
    offset the array holds, divided by sqrt(2 pi) sigma (its sum over all integers), so that levels
    mix with the same total weight either way.
    """
    key = (float(sigma), int(n))
    hit = _BAND_CACHE.get(("k",) + key)
    if hit is not None:
        return hit
    r = max(1, int(math.ceil(_TRUNCATE * sigma)))
    if r <= max(n - 1, 1):
        k = _kernel_cached(float(sigma))
    else:
        r = max(n - 1, 1)
        x = np.arange(-r, r + 1, dtype=np.float64)
        k = np.exp(-0.5 * (x / sigma) ** 2) / (math.sqrt(2.0 * math.pi) * sigma)
    hit = (k.astype(np.float32), (k.size - 1) // 2)
    _cache_room()
    _BAND_CACHE[("k",) + key] = hit
    return hit


_BAND_CACHE_BYTES = [0]


def _cache_room(nbytes=0):
    """Empty the kernel and band cache once it would pass 32 MB or 1024 entries."""
    if _BAND_CACHE_BYTES[0] + nbytes > (32 << 20) or len(_BAND_CACHE) > 1024:
        _BAND_CACHE.clear()
        _BAND_CACHE_BYTES[0] = 0
    _BAND_CACHE_BYTES[0] += nbytes


def _band(k, r, tile):
    """Toeplitz block (tile, tile + 2r) float32 with the kernel ``k`` on each row."""
    key = ("b", k.tobytes(), tile)
    hit = _BAND_CACHE.get(key)
    if hit is None:
        band = np.zeros((tile, tile + 2 * r), dtype=np.float32)
        rows = np.arange(tile)[:, None]
        band[rows, rows + np.arange(2 * r + 1)[None, :]] = k
        _cache_room(band.nbytes)
        hit = _BAND_CACHE[key] = band
    return hit


def _tile_for(r, n):
    tile = 32 if r <= 6 else 64 if r <= 16 else 128 if r <= 40 else 256
    return max(1, min(tile, n))


def _pass_rows(x, k, r, out_lo, n_out):
    """y[i] = sum_d k[d + r] x[out_lo + i + d] (|d| <= r, x (n_in, q) float32 zero outside it): (n_out, q)."""
    n_in = x.shape[0]
    tile = _tile_for(r, n_out)
    band = _band(k, r, tile)
    y = np.empty((n_out, x.shape[1]), dtype=np.float32)
    for i0 in range(0, n_out, tile):
        i1 = min(i0 + tile, n_out)
        g0 = out_lo + i0 - r  # the input row under the band's first column
        lo, hi = max(g0, 0), min(out_lo + i1 + r, n_in)
        if lo >= hi:
            y[i0:i1] = 0.0
        else:
            np.matmul(band[: i1 - i0, lo - g0 : hi - g0], x[lo:hi], out=y[i0:i1])
    return y


def _pass_cols(x, k, r, out_lo, n_out):
    """:func:`_pass_rows` along axis 1 of x (p, n_in): (p, n_out)."""
    n_in = x.shape[1]
    tile = _tile_for(r, n_out)
    band = _band(k, r, tile)
    y = np.empty((x.shape[0], n_out), dtype=np.float32)
    for j0 in range(0, n_out, tile):
        j1 = min(j0 + tile, n_out)
        g0 = out_lo + j0 - r
        lo, hi = max(g0, 0), min(out_lo + j1 + r, n_in)
        if lo >= hi:
            y[:, j0:j1] = 0.0
        else:
            y[:, j0:j1] = x[:, lo:hi] @ band[: j1 - j0, lo - g0 : hi - g0].T
    return y


def _blur_box(src, rows, cols, sigma, channels=4, macs=None):
    """Separable Gaussian blur of ``src[:, :channels, :]`` ((h, c, w) float32, zero outside the array) on
    the output window ``rows`` = (r0, r1), ``cols`` = (c0, c1) in src's pixel coordinates (the window
    may reach outside the array): (r1 - r0, channels, c1 - c0) float32.  sigma 0 is the identity."""
    h, _, w = src.shape
    (r0, r1), (c0, c1) = rows, cols
    if sigma == 0:
        out = np.zeros((r1 - r0, channels, c1 - c0), dtype=np.float32)
        a0, a1, b0, b1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
        if a0 < a1 and b0 < b1:
            out[a0 - r0 : a1 - r0, :, b0 - c0 : b1 - c0] = src[a0:a1, :channels, b0:b1]
        return out
    k_r, rr = _level_kernel(sigma, h)
    k_c, rc = _level_kernel(sigma, w)
    a0, a1 = min(max(r0 - rr, 0), h), max(min(r1 + rr, h), 0)
    b0, b1 = min(max(c0 - rc, 0), w), max(min(c1 + rc, w), 0)
    if a0 >= a1 or b0 >= b1:
        return np.zeros((r1 - r0, channels, c1 - c0), dtype=np.float32)
    x = np.ascontiguousarray(src[a0:a1, :channels, b0:b1])
    y = _pass_rows(x.reshape(a1 - a0, -1), k_r, rr, r0 - a0, r1 - r0)
    z = _pass_cols(y.reshape(-1, b1 - b0), k_c, rc, c0 - b0, c1 - c0)
    if macs is not None:  # multiply-adds of the two banded products (a deterministic cost)
        macs[0] += (r1 - r0) * channels * ((b1 - b0) * min(_tile_for(rr, r1 - r0) + 2 * rr, a1 - a0)
                                           + (c1 - c0) * min(_tile_for(rc, c1 - c0) + 2 * rc, b1 - b0))
    return z.reshape(r1 - r0, channels, c1 - c0)


# --- the ladder of levels and the pyramid of octaves -------------------------------------------------

#: A level is blurred on the coarsest octave where its sigma is still at least this many of that
#: octave's texels (finer octaves blur it on their own texels).
_OCTAVE_SIGMA = 2.0
#: The 2x2 reduction from one octave to the next is prefiltered with a Gaussian of this sigma (texels
#: of the finer octave) against aliasing.
_PREFILTER_SIGMA = 1.5
#: Texels (of the finer octave, even) by which each coarser octave's array reaches past the finer one's
#: on every side: the prefilter's radius (4 sigma), so nothing it spreads is cut off.
_PAD = 6
#: Variance (texels^2 of the finer octave, per axis) of the 2x upsampling (quadratic B-spline, phases
#: +-1/4 of a coarse texel: weights 0.28125, 0.6875, 0.03125).
_UPSAMPLE_VARIANCE = 1.0
#: Variance (texels^2 of the finer octave, per axis) that one octave step adds to a level's kernel: the
#: prefilter, the 2x2 mean (1/4) and the upsampling.
_STEP_VARIANCE = _PREFILTER_SIGMA**2 + 0.25 + _UPSAMPLE_VARIANCE
#: Octave-0 tiles (texels a side): the unit of work, and the extent over which a texel's levels are chosen.
_TILE = 256
#: An octave whose island array has at most this many texels is blurred whole, once per island;
#: finer ones tile by tile.
_WHOLE_TEXELS = 512 * 512
#: Sigmas beyond this many island diagonals (in texels) are taken as that: the Gaussian is then flat
#: over the island to 2e-6 (1 - exp(-1 / (2 * 512^2))), below 16-bit quantisation.
_FLAT_DIAGONALS = 512.0
#: soften_steps yields once this many seconds have passed since its last yield.
_STEP_SECONDS = 0.3


def _extra_variance(octave):
    """Variance (texels^2 of octave 0, per axis) that blurring on ``octave`` adds to a level's own."""
    return _STEP_VARIANCE * (4.0**octave - 1.0) / 3.0


def _place_level(sigma, max_octave):
    """(octave, sigma in that octave's texels) for a level of ``sigma`` octave-0 texels: the coarsest
    octave (at most ``max_octave``) where the remaining sigma is >= ``_OCTAVE_SIGMA``; its variance
    4^o s^2 plus :func:`_extra_variance` is sigma^2."""
    if sigma <= 0:
        return 0, 0.0
    octave = 0
    while octave < max_octave:
        nxt = octave + 1
        if (sigma * sigma - _extra_variance(nxt)) / 4.0**nxt < _OCTAVE_SIGMA**2:
            break
        octave = nxt
    return octave, math.sqrt((sigma * sigma - _extra_variance(octave)) / 4.0**octave)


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


def _component_levels(lo, hi, ratio):
    """A component's levels (texels) for sigmas in [lo, hi]: :func:`_levels`, twice as fine below
    ``_FINE_BELOW`` texels, where sampled kernels change shape fastest (and cost little)."""
    if hi <= _SIGMA_NEGLIGIBLE or hi <= max(lo, _SIGMA_LOW) * _UNIFORM_RATIO or hi <= _FINE_BELOW \
            or lo >= _FINE_BELOW:
        return _levels(lo, hi, math.sqrt(ratio) if hi <= _FINE_BELOW else ratio)
    fine = _levels(lo, _FINE_BELOW, math.sqrt(ratio))
    return fine + [x for x in _levels(_FINE_BELOW, hi, ratio) if x > _FINE_BELOW * (1 + 1e-9)]


class _Ladder(NamedTuple):
    """One component's levels: sigma (octave-0 texels), variance, octave and sigma on that octave."""

    sigma: tuple
    variance: np.ndarray
    octave: tuple
    local_sigma: tuple


def _ladder(lo, hi, ratio, max_octave):
    sig = _component_levels(lo, hi, ratio)
    placed = [_place_level(s, max_octave) for s in sig]
    return _Ladder(tuple(sig), np.array([s * s for s in sig]), tuple(p[0] for p in placed),
                   tuple(p[1] for p in placed))


def _needed(ladder, vmin, vmax):
    """Indices of the levels whose hat weight can be non-zero for target variances in [vmin, vmax]."""
    var = ladder.variance
    n = var.size
    lo = min(max(int(np.searchsorted(var, vmin, side="right")) - 1, 0), n - 1)
    hi = min(max(int(np.searchsorted(var, vmax, side="left")), lo), n - 1)
    return range(lo, hi + 1)


def _hat(var, levels_var, k):
    """Weight float32 of level k for target variances ``var``: piecewise linear in variance, the
    levels' weights summing to 1 (variances outside the ladder go to its end levels)."""
    v = [float(x) for x in levels_var]  # Python floats keep float32 arrays float32
    n = len(v)
    if n == 1:
        return np.ones_like(var, dtype=np.float32)
    if k == 0:
        w = (v[1] - var) * np.float32(1.0 / (v[1] - v[0]))
    elif k == n - 1:
        w = (var - v[k - 1]) * np.float32(1.0 / (v[k] - v[k - 1]))
    else:
        w = np.minimum((var - v[k - 1]) * np.float32(1.0 / (v[k] - v[k - 1])),
                       (v[k + 1] - var) * np.float32(1.0 / (v[k + 1] - v[k])))
    return np.clip(w, 0.0, 1.0, out=w)


def _coarse_extent(n):
    """Length of the next coarser octave's array along an axis of ``n`` texels."""
    return (n + 2 * _PAD + n % 2) // 2


def _coarse_window(lo, hi):
    """The coarser octave's pixels [a, b) that the upsampling of this octave's pixels [lo, hi) reads."""
    return lo // 2 + _PAD // 2 - 1, (hi - 1) // 2 + _PAD // 2 + 2


def _upsample_axis(c, lo, hi, axis):
    """Quadratic B-spline 2x upsampling of ``c`` along ``axis`` (1: rows, 3: columns of (J, h, k, w)):
    the finer octave's pixels [lo, hi), ``c`` holding exactly :func:`_coarse_window` (lo, hi)."""
    n = hi - lo
    i0 = lo // 2
    m = (hi - 1) // 2 - i0 + 1  # coarse centres used
    take = [slice(None)] * c.ndim

    def sl(a):
        take[axis] = slice(a, a + m)
        return c[tuple(take)]

    base = sl(1) * np.float32(0.6875)
    side = sl(0) + sl(2)
    side *= np.float32(0.15625)
    base += side
    delta = sl(0) - sl(2)
    delta *= np.float32(0.125)
    shape = list(c.shape)
    shape[axis] = 2 * m
    out = np.empty(shape, dtype=np.float32)
    take[axis] = slice(0, None, 2)
    np.add(base, delta, out=out[tuple(take)])  # even pixels: nearer the left centre
    take[axis] = slice(1, None, 2)
    np.subtract(base, delta, out=out[tuple(take)])
    take[axis] = slice(lo - 2 * i0, lo - 2 * i0 + n)
    return out[tuple(take)]


def _upsample_into(acc, coarse, rows, cols):
    """acc[j] += the upsampling of coarse[j] (both (h, 4, w) float32 lists, None for absent components)
    onto this octave's pixels ``rows``, ``cols`` = (lo, hi); ``coarse`` covers their coarse windows."""
    for j, c in enumerate(coarse):
        if c is None:
            continue
        u = _upsample_axis(c[None], rows[0], rows[1], 1)
        u = _upsample_axis(u, cols[0], cols[1], 3)[0]
        if acc[j] is None:
            acc[j] = np.ascontiguousarray(u)
        else:
            acc[j] += u


def _reduce(fetch, h, w):
    """Generator (yields 0 between bands) returning the next coarser octave of an octave given by
    ``fetch(a, b)``: its rows [a, b) (0 <= a < b <= h) as
    (normals x mask and mask, (b - a, 4, w); cell mask and cell mask x q^2, (b - a, 2, w)).

    Returns (s (h', 5, w') float32: rows 0-3 the 4 rows prefiltered (``_PREFILTER_SIGMA``) and
    averaged over 2x2 cells, row 4 the cells' mean q^2 over their island texels, NaN in cells without
    any; p (h', 2, w'): the cells' mean mask and mean mask x q^2, unfiltered).  The coarse array is
    padded by ``_PAD`` texels of the fine one in front and ``_PAD`` (+ 1 for odd sizes) behind, so
    that nothing the prefilter spreads is cut off.  Built in bands of rows."""
    hn, wn = _coarse_extent(h), _coarse_extent(w)
    s_out = np.empty((hn, 5, wn), dtype=np.float32)
    p_out = np.empty((hn, 2, wn), dtype=np.float32)
    rp = int(math.ceil(_TRUNCATE * _PREFILTER_SIGMA))
    band = max(4, (1 << 17) // max(w, 1))  # coarse rows: about 2^18 fine texels a band
    for p0 in range(0, hn, band):
        p1 = min(p0 + band, hn)
        f0, f1 = 2 * p0 - _PAD, 2 * p1 - _PAD  # the fine rows the band's 2x2 means read
        a, b = max(f0 - rp, 0), min(f1 + rp, h)
        if a >= b:
            s_out[p0:p1, :4] = 0.0
            s_out[p0:p1, 4] = np.nan
            p_out[p0:p1] = 0.0
            continue
        src, plain = fetch(a, b)
        fine = _blur_box(src, (f0 - a, f1 - a), (-_PAD, 2 * wn - _PAD), _PREFILTER_SIGMA, 4)
        s = fine[0::2, :, 0::2] + fine[1::2, :, 0::2]
        s += fine[0::2, :, 1::2]
        s += fine[1::2, :, 1::2]
        s *= np.float32(0.25)
        s_out[p0:p1, :4] = s
        # Unfiltered cell means of the mask and mask x q^2.
        cells = np.zeros((f1 - f0, 2, 2 * wn), dtype=np.float32)
        g0, g1 = max(f0, a), min(f1, b)
        if g0 < g1:
            cells[g0 - f0 : g1 - f0, :, _PAD : _PAD + w] = plain[g0 - a : g1 - a]
        q = cells[0::2, :, 0::2] + cells[1::2, :, 0::2]
        q += cells[0::2, :, 1::2]
        q += cells[1::2, :, 1::2]
        q *= np.float32(0.25)
        p_out[p0:p1] = q
        with np.errstate(divide="ignore", invalid="ignore"):
            s_out[p0:p1, 4] = np.where(q[:, 0] > 0, q[:, 1] / q[:, 0], np.nan)
        yield 0
    return s_out, p_out


# --- inputs ------------------------------------------------------------------------------------------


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


def _checked_inputs(island, mask, mm_per_texel, shape):
    """:func:`soften`'s island ids (the caller's integer array, not copied), mask (bool (H, W) or None)
    and density (float, scalar or (H, W), not copied), checked against the image's (H, W) ``shape``."""
    h, w = shape
    lab = np.asarray(island)
    if lab.shape != (h, w):
        raise ValueError(f"island must be (H, W) = {(h, w)}, got {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError("island must hold integer island ids (negative: no island)")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (h, w):
            raise ValueError(f"mask must be (H, W) = {(h, w)}, got {mask.shape}")
    density = np.asarray(mm_per_texel)
    if not (np.issubdtype(density.dtype, np.floating) or np.issubdtype(density.dtype, np.integer)):
        density = density.astype(np.float64)
    if density.ndim not in (0, 2) or (density.ndim == 2 and density.shape != (h, w)):
        raise ValueError(f"mm_per_texel must be a scalar or (H, W) = {(h, w)}, got shape {density.shape}")
    return lab, mask, density


def _rows_chunk(w, per_texel=64):
    """Rows per band for O(H W) passes: about 8 MB of ``per_texel`` bytes."""
    return max(1, (1 << 23) // max(w * per_texel, 1))


def _islands_of(lab, mask):
    """Generator (yields between bands) returning the islands, from runs of equal ids along rows (no
    full-size temporaries but a bool map): (ids int64 (n,), boxes int64 (n, 4) inclusive row0, row1,
    col0, col1, texel counts (n,), the (H, W) bool map of island texels)."""
    h, w = lab.shape
    valid = np.empty((h, w), dtype=bool)
    runs = []
    step = _rows_chunk(w, 24)
    for y0 in range(0, h, step):
        y1 = min(y0 + step, h)
        ids = lab[y0:y1]
        ok = ids >= 0
        if mask is not None:
            ok &= mask[y0:y1]
        valid[y0:y1] = ok
        if not ok.any():
            continue
        ids = np.where(ok, ids, -1).astype(np.int64, copy=False)
        start = np.ones(ids.shape, dtype=bool)
        start[:, 1:] = ids[:, 1:] != ids[:, :-1]
        flat = np.flatnonzero(start)
        run_id = ids.reshape(-1)[flat]
        end = np.append(flat[1:], ids.size)
        row, col0 = np.divmod(flat, w)
        length = np.minimum(end, (row + 1) * w) - flat
        keep = run_id >= 0
        runs.append(np.stack((run_id[keep], row[keep] + y0, col0[keep], col0[keep] + length[keep] - 1,
                              length[keep]), axis=1))
        yield
    if not runs:
        empty = np.zeros(0, np.int64)
        return empty, np.zeros((0, 4), np.int64), empty, valid
    runs = np.concatenate(runs)
    order = np.argsort(runs[:, 0], kind="stable")
    runs = runs[order]
    ids, first = np.unique(runs[:, 0], return_index=True)
    boxes = np.stack((np.minimum.reduceat(runs[:, 1], first), np.maximum.reduceat(runs[:, 1], first),
                      np.minimum.reduceat(runs[:, 2], first), np.maximum.reduceat(runs[:, 3], first)), axis=1)
    return ids, boxes, np.add.reduceat(runs[:, 4], first), valid


def _q2(density, rows, cols, cap):
    """Squared inverse density (texels^2 per mm^2, float32, at most ``cap``) on the window; 0 where the
    density is not positive and finite (those texels are not blurred)."""
    if density.ndim == 0:
        d = float(density)
        q = 1.0 / (d * d) if math.isfinite(d) and d > 0 else 0.0
        q = min(q, cap) if math.isfinite(q) else cap
        return np.full((rows[1] - rows[0], cols[1] - cols[0]), q, dtype=np.float32)
    d = density[rows[0]:rows[1], cols[0]:cols[1]].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        q = 1.0 / (d * d)
    q[~((d > 0) & np.isfinite(d))] = 0.0
    np.minimum(q, cap, out=q)
    return q.astype(np.float32)


class _Job(NamedTuple):
    """What every island of one :func:`soften_steps` call shares."""

    pixels: np.ndarray
    conv: str
    lab: np.ndarray
    mask: object
    density: np.ndarray
    spread: np.ndarray  # (J,) mm
    weights: np.ndarray  # (J, 3)
    max_sigma: object  # None: no clamp
    ratio: float
    out: np.ndarray  # (3, H, W, 3) encoded, float32, uint16 or float16
    timing: dict
    report: dict
    pool: object  # a ThreadPoolExecutor, or None: everything in the calling thread


def _tick(timing, key, t0):
    now = time.perf_counter()
    timing[key] = timing.get(key, 0.0) + now - t0
    return now


def _source(job, label, rows, cols, cap, with_q2):
    """Rows (h, 4 or 5, w) float32 of an island window (image coordinates, inside the image):
    the decoded normals times the island's mask, the mask, and (``with_q2``) mask x q^2; and the mask,
    q^2 and the decoded normals."""
    (r0, r1), (c0, c1) = rows, cols
    dec = decode(job.pixels[r0:r1, c0:c1], job.conv).normals  # (h, w, 3)
    m = job.lab[r0:r1, c0:c1] == label
    if job.mask is not None:
        m &= job.mask[r0:r1, c0:c1]
    q2 = _q2(job.density, rows, cols, cap)
    src = np.empty((r1 - r0, 5 if with_q2 else 4, c1 - c0), dtype=np.float32)
    mf = m.astype(np.float32)
    np.multiply(dec.transpose(0, 2, 1), mf[:, None, :], out=src[:, :3, :])
    src[:, 3, :] = mf
    if with_q2:
        np.multiply(mf, q2, out=src[:, 4, :])
    return src, m, q2, dec


class _Island:
    """One island's levels, octave arrays and tiles (:func:`_island_steps`)."""

    def __init__(self, job, label, box):
        self.job, self.label = job, int(label)
        r0, r1, c0, c1 = (int(v) for v in box)
        self.y0, self.x0 = r0, c0
        self.h0, self.w0 = r1 - r0 + 1, c1 - c0 + 1


def _island_range(job, isl, cap):
    """Generator (yields 0 between bands) returning (min, max) of q^2 (capped at ``cap``) over the
    island's texels and the max uncapped (float64, for the report)."""
    lo, hi, n = math.inf, 0.0, 0.0
    step = _rows_chunk(isl.w0, 48)
    cols = (isl.x0, isl.x0 + isl.w0)
    for a in range(isl.y0, isl.y0 + isl.h0, step):
        b = min(a + step, isl.y0 + isl.h0)
        m = job.lab[a:b, cols[0]:cols[1]] == isl.label
        if job.mask is not None:
            m &= job.mask[a:b, cols[0]:cols[1]]
        if not m.any():
            continue
        q2 = _q2(job.density, (a, b), cols, cap)[m]
        lo, hi = min(lo, float(q2.min())), max(hi, float(q2.max()))
        if job.density.ndim == 0:
            d = float(job.density)
        else:
            d = job.density[a:b, cols[0]:cols[1]][m].astype(np.float64)
            d = d[(d > 0) & np.isfinite(d)]
            d = float(d.min()) if d.size else 0.0
        if math.isfinite(d) and d > 0:
            n = max(n, 1.0 / (d * d))
        yield 0
    return lo, hi, n


def _variance_caps(job, isl_sigma_top):
    """Per component, the largest target variance (texels^2): the flat limit and ``max_sigma``."""
    top = isl_sigma_top if job.max_sigma is None else min(isl_sigma_top, float(job.max_sigma))
    return np.full(job.spread.size, top * top)


def _target_variance(q2, s2, cap):
    """s^2 q^2 (float32) capped at ``cap``."""
    v = q2 * np.float32(s2)
    np.minimum(v, np.float32(cap), out=v)
    return v


def _accumulate_levels(acc, src, window, offset, var_of, ladders, octave, select, timing, report, where=None):
    """acc[j] (window-sized (h, 4, w), created if None) += hat x blur for the levels of every component
    j on ``octave`` that ``select(j)`` needs.  ``window`` (rows, cols) in src's coordinates minus
    ``offset``; ``var_of(j)`` the window's target variances; levels blurred only on the bounding box of
    the texels where their weight is non-zero."""
    (wr0, wr1), (wc0, wc1) = window
    oy, ox = offset
    for j, lad in enumerate(ladders):
        wanted = [i for i in select(j) if lad.octave[i] == octave]
        if not wanted:
            continue
        t0 = time.perf_counter()
        v = var_of(j)
        for i in wanted:
            h = _hat(v, lad.variance, i)
            if where is not None:
                h *= where
            nz = h > 0
            rows_any = np.flatnonzero(nz.any(axis=1))
            if rows_any.size == 0:
                continue
            cols_any = np.flatnonzero(nz.any(axis=0))
            a, b = int(rows_any[0]), int(rows_any[-1]) + 1
            c, d = int(cols_any[0]), int(cols_any[-1]) + 1
            t0 = _tick(timing, "mix", t0)
            macs = [0]
            blurred = _blur_box(src, (wr0 + a + oy, wr0 + b + oy), (wc0 + c + ox, wc0 + d + ox),
                                lad.local_sigma[i], macs=macs)
            report["levels"] += 1
            report["blur_macs"] += macs[0]
            t0 = _tick(timing, "blur", t0)
            blurred *= h[a:b, None, c:d]
            if acc[j] is None:
                acc[j] = np.zeros((wr1 - wr0, 4, wc1 - wc0), dtype=np.float32)
            acc[j][a:b, :, c:d] += blurred
            t0 = _tick(timing, "mix", t0)


def _coarse_q2(s, window, fill):
    """q^2 (float32) on a window of an octave array: each cell's mean over its island texels; cells
    without any (beside the island) take the mean of their neighbours that have one (three rings), then
    the window's smallest value (``fill`` if the window holds none)."""
    (a, b), (c, d) = window
    q2 = s[a:b, 4, c:d].copy()
    bad = np.isnan(q2)
    if not bad.any():
        return q2
    if bad.all():
        q2[:] = fill
        return q2
    for _ in range(3):
        good = np.where(bad, 0.0, q2).astype(np.float32)
        pad_v = np.pad(good, 1)
        pad_n = np.pad((~bad).astype(np.float32), 1)
        hh, ww = q2.shape
        tot = np.zeros_like(good)
        cnt = np.zeros_like(good)
        for dy, dx in _NEIGHBOURS:
            tot += pad_v[1 + dy : 1 + dy + hh, 1 + dx : 1 + dx + ww]
            cnt += pad_n[1 + dy : 1 + dy + hh, 1 + dx : 1 + dx + ww]
        grow = bad & (cnt > 0)
        if not grow.any():
            break
        q2[grow] = tot[grow] / cnt[grow]
        bad &= ~grow
        if not bad.any():
            return q2
    q2[bad] = float(np.min(q2[~bad]))
    return q2


def _coarse_select(ladders, q2, caps, spread):
    """Per component, the levels needed for the q^2 values of a coarse window (those with mass)."""
    lo, hi = float(np.min(q2)), float(np.max(q2))
    return [list(_needed(lad, min(lo * s * s, cap), min(hi * s * s, cap)))
            for lad, s, cap in zip(ladders, spread, caps)]


def _octave_window(s, window, ladders, caps, spread, octave, fill, acc, timing, report):
    """The levels of ``octave`` on ``window`` of its array ``s``, added into ``acc``."""
    t0 = time.perf_counter()
    q2 = _coarse_q2(s, window, fill)
    sel = _coarse_select(ladders, q2, caps, spread)
    _tick(timing, "mix", t0)
    _accumulate_levels(acc, s, window, (0, 0),
                       lambda j: _target_variance(q2, spread[j] ** 2, caps[j]),
                       ladders, octave, lambda j: sel[j], timing, report)


def _finish_tile(job, acc, m, dec, rows, cols):
    """Normalise each component's sum (numerator rows over its mass row), mix them per channel,
    normalise, encode and store on the island's texels ``m`` of the tile (image ``rows``, ``cols``)."""
    (r0, r1), (c0, c1) = rows, cols
    th, tw = r1 - r0, c1 - c0
    n = np.empty((len(acc), th, 3, tw), dtype=np.float32)
    for j, a in enumerate(acc):
        inv = np.maximum(a[:, 3:4, :], np.float32(1e-30))
        np.reciprocal(inv, out=inv)
        np.multiply(a[:, :3, :], inv, out=n[j])
    mix = np.tensordot(job.weights.T.astype(np.float32), n.reshape(len(acc), -1), axes=1)
    mix = mix.reshape(3, th, 3, tw)
    del n
    length = np.sqrt(np.einsum("chkw,chkw->chw", mix, mix))
    tiny = ~(length > 1e-20) & m[None]
    np.maximum(length, np.float32(1e-20), out=length)
    scale = np.float32(0.5) / length  # encode: n * 0.5 + 0.5
    mix *= scale[:, :, None, :]
    if tiny.any():  # exact cancellation only (the texel's own weight is > 0): keep the texel's normal
        for c in range(3):
            mix[c].transpose(0, 2, 1)[tiny[c]] = dec[tiny[c]] * np.float32(0.5)
    if job.conv == "DIRECTX":
        mix[:, :, 1, :] *= np.float32(-1.0)
    mix += np.float32(0.5)
    np.clip(mix, 0.0, 1.0, out=mix)
    if job.out.dtype == np.uint16:
        mix *= np.float32(65535.0)
        mix += np.float32(0.5)
        mix = mix.astype(np.uint16)
    full = bool(m.all())
    for c in range(3):
        target = job.out[c, r0:r1, c0:c1]
        if full:
            target[...] = mix[c].transpose(0, 2, 1)
        else:
            np.copyto(target, mix[c].transpose(0, 2, 1), where=m[..., None])


def _island_steps(job, label, box):
    """Generator: soften one island into ``job.out`` (its texels only), yielding the texels done."""
    timing, report = job.timing, job.report
    isl = _Island(job, label, box)
    h, w = job.lab.shape
    diag = math.hypot(isl.h0, isl.w0) + 1.0
    sigma_top = _FLAT_DIAGONALS * diag
    s_min = float(job.spread.min())
    q2_cap = (sigma_top / s_min) ** 2
    t0 = time.perf_counter()
    q2_lo, q2_hi, q2_true = yield from _island_range(job, isl, q2_cap)
    caps = _variance_caps(job, sigma_top)
    t0 = _tick(timing, "prepare", t0)
    longest = max(isl.h0, isl.w0)  # octaves while the island's array keeps >= 16 texels a side
    max_octave = int(math.floor(math.log2(longest / 16.0))) if longest >= 32 else 0
    ladders = []
    used = job.weights > 0
    for j, s in enumerate(job.spread):
        lo = min(s * math.sqrt(q2_lo), math.sqrt(caps[j]))
        hi = min(s * math.sqrt(q2_hi), math.sqrt(caps[j]))
        ladders.append(_ladder(lo, hi, job.ratio, max_octave))
    if job.max_sigma is not None:
        # Texels whose widest sigma exceeds the clamp (counted band by band).
        widest = float(job.spread.max())
        lim = (float(job.max_sigma) / widest) ** 2
        step = _rows_chunk(isl.w0, 48)
        for a in range(isl.y0, isl.y0 + isl.h0, step):
            b = min(a + step, isl.y0 + isl.h0)
            m = job.lab[a:b, isl.x0:isl.x0 + isl.w0] == isl.label
            if job.mask is not None:
                m &= job.mask[a:b, isl.x0:isl.x0 + isl.w0]
            q2 = _q2(job.density, (a, b), (isl.x0, isl.x0 + isl.w0), q2_cap)
            report["clamped"] += int(np.count_nonzero(q2[m] > lim))
    clamp = math.inf if job.max_sigma is None else float(job.max_sigma)
    for c in range(3):  # reported: the true sigmas (only max_sigma clamps them)
        lo_c = [min(s * math.sqrt(q2_lo), clamp) for j, s in enumerate(job.spread) if used[j, c]]
        hi_c = [min(s * math.sqrt(max(q2_true, q2_hi)), clamp) for j, s in enumerate(job.spread)
                if used[j, c]]
        old = report["sigma_texels"][CHANNELS[c]]
        report["sigma_texels"][CHANNELS[c]] = (min(old[0], min(lo_c)), max(old[1], max(hi_c)))
    top = max(max(lad.octave) for lad in ladders)
    # Octave arrays 1..top, (h, 5, w): normals x mask, mask, mask x q^2 (means over each texel's cell).
    octaves = [None]
    dims = [(isl.h0, isl.w0)]
    plain = None
    for o in range(1, top + 1):
        if o == 1:
            def fetch(a, b, _isl=isl):
                src = _source(job, _isl.label, (_isl.y0 + a, _isl.y0 + b), (_isl.x0, _isl.x0 + _isl.w0),
                              q2_cap, True)[0]
                return src[:, :4], src[:, 3:5]
        else:
            def fetch(a, b, _prev=octaves[-1], _plain=plain):
                return _prev[a:b, :4], _plain[a:b]
        s, plain = yield from _reduce(fetch, dims[-1][0], dims[-1][1])
        octaves.append(s)
        dims.append(s.shape[::2])
        t0 = _tick(timing, "pyramid", t0)
        yield 0
    del plain
    # Octaves from ``whole`` up are blurred whole and collapsed onto ``whole``; finer ones tile by tile.
    whole = next((o for o in range(1, top + 1) if dims[o][0] * dims[o][1] <= _WHOLE_TEXELS), top + 1)
    fill = q2_lo
    coarse = None  # per component, the whole ``whole`` octave's sum (h, 4, w), or None
    for o in range(top, whole - 1, -1):
        acc = [None] * len(ladders)
        _octave_window(octaves[o], ((0, dims[o][0]), (0, dims[o][1])), ladders, caps, job.spread, o, fill,
                       acc, timing, report)
        if coarse is not None:
            t0 = time.perf_counter()
            (a, b), (c, d) = _coarse_window(0, dims[o][0]), _coarse_window(0, dims[o][1])
            _upsample_into(acc, [None if x is None else x[a:b, :, c:d] for x in coarse], (0, dims[o][0]),
                           (0, dims[o][1]))
            _tick(timing, "collapse", t0)
        coarse = acc
        yield 0
    for o in range(whole, top + 1):  # only the tiles' octaves and ``coarse`` are read from here on
        octaves[o] = None
    # Octave-0 halo: the widest octave-0 level's radius.
    r_halo = 1
    for lad in ladders:
        for i, o in enumerate(lad.octave):
            if o == 0 and lad.sigma[i] > 0:
                r_halo = max(r_halo, _level_kernel(lad.sigma[i], max(isl.h0, isl.w0))[1])
    def tile(ty, tx):
        """One octave-0 tile: (island texels done, levels blurred, timing)."""
        timing_t, report_t = {}, {"levels": 0, "blur_macs": 0}
        t0 = time.perf_counter()
        rows = (isl.y0 + ty, isl.y0 + min(ty + _TILE, isl.h0))
        cols = (isl.x0 + tx, isl.x0 + min(tx + _TILE, isl.w0))
        m_tile = job.lab[rows[0]:rows[1], cols[0]:cols[1]] == isl.label
        if job.mask is not None:
            m_tile &= job.mask[rows[0]:rows[1], cols[0]:cols[1]]
        if not m_tile.any():
            return 0, report_t, timing_t
        # Windows of octaves 1 .. whole that the upsampling chain reads, finest first.
        windows = [((ty, ty + rows[1] - rows[0]), (tx, tx + cols[1] - cols[0]))]
        for _ in range(1, min(whole, top) + 1):
            (a, b), (c, d) = windows[-1]
            windows.append((_coarse_window(a, b), _coarse_window(c, d)))
        upper = None
        if coarse is not None and whole <= top:
            (a, b), (c, d) = windows[whole]
            upper = [None if x is None else x[a:b, :, c:d] for x in coarse]
        t0 = _tick(timing_t, "prepare", t0)
        for o in range(min(whole - 1, top), 0, -1):
            acc = [None] * len(ladders)
            _octave_window(octaves[o], windows[o], ladders, caps, job.spread, o, fill, acc, timing_t,
                           report_t)
            if upper is not None:
                t0 = time.perf_counter()
                _upsample_into(acc, upper, windows[o][0], windows[o][1])
                _tick(timing_t, "collapse", t0)
            upper = acc
        # Octave 0: the tile and its halo, decoded.
        t0 = time.perf_counter()
        hr = (max(rows[0] - r_halo, 0), min(rows[1] + r_halo, h))
        hc = (max(cols[0] - r_halo, 0), min(cols[1] + r_halo, w))
        src, _, q2_src, dec = _source(job, isl.label, hr, hc, q2_cap, False)
        oy, ox = rows[0] - hr[0], cols[0] - hc[0]
        th, tw = rows[1] - rows[0], cols[1] - cols[0]
        q2_t = q2_src[oy:oy + th, ox:ox + tw]
        q_isl = q2_t[m_tile]
        t_lo, t_hi = float(q_isl.min()), float(q_isl.max())
        q2_t = np.where(m_tile, q2_t, np.float32(t_lo))
        t0 = _tick(timing_t, "decode", t0)
        sel = [list(_needed(lad, min(t_lo * s * s, cap), min(t_hi * s * s, cap)))
               for lad, s, cap in zip(ladders, job.spread, caps)]
        acc = [None] * len(ladders)
        _accumulate_levels(acc, src, ((0, th), (0, tw)), (oy, ox),
                           lambda j: _target_variance(q2_t, job.spread[j] ** 2, caps[j]),
                           ladders, 0, lambda j: sel[j], timing_t, report_t, where=m_tile.astype(np.float32))
        if upper is not None:
            t0 = time.perf_counter()
            _upsample_into(acc, upper, windows[0][0], windows[0][1])
            _tick(timing_t, "collapse", t0)
        t0 = time.perf_counter()
        for j in range(len(acc)):
            if acc[j] is None:  # cannot happen: every texel weighs 1 in each component
                acc[j] = np.zeros((th, 4, tw), np.float32)
                acc[j][:, 3, :] = 1.0
        _finish_tile(job, acc, m_tile, dec[oy:oy + th, ox:ox + tw], rows, cols)
        _tick(timing_t, "store", t0)
        return int(np.count_nonzero(m_tile)), report_t, timing_t

    def merge(result):
        texels, report_t, timing_t = result
        for key, value in report_t.items():
            report[key] += value
        for key, value in timing_t.items():
            timing[key] = timing.get(key, 0.0) + value
        return texels

    origins = [(ty, tx) for ty in range(0, isl.h0, _TILE) for tx in range(0, isl.w0, _TILE)]
    yield from _map_steps(job.pool, tile, origins, merge)


def _map_steps(pool, func, args, merge):
    """Generator: ``merge(func(*a))`` for each ``a`` of ``args``, yielding each merged value; on the
    ``pool`` (a ThreadPoolExecutor, a few tasks ahead) or in this thread (None).  Closing the generator
    cancels what has not started and waits for what has."""
    if pool is None or len(args) <= 1:
        for a in args:
            yield merge(func(*a))
        return
    import concurrent.futures as cf

    ahead = 2 * pool._max_workers
    pending = []
    it = iter(args)
    try:
        for a in it:
            pending.append(pool.submit(func, *a))
            if len(pending) >= ahead:
                break
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for f in [f for f in pending if f in done]:
                pending.remove(f)
                value = merge(f.result())
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(pool.submit(func, *nxt))
                yield value
    finally:
        for f in pending:
            f.cancel()
        cf.wait(pending)


# --- gutters -----------------------------------------------------------------------------------------


def _normalised_encoded(e, dtype):
    """Encoded vectors e (..., 3) float32 in [0, 1] units, renormalised (zero -> (0, 0, 1)) and cast to
    ``dtype`` (uint16: x 65535, rounded)."""
    v = e * np.float32(2.0) - np.float32(1.0)
    length = np.sqrt(np.einsum("...k,...k->...", v, v))
    bad = ~(length > 1e-20)
    if bad.any():
        v[bad] = (0.0, 0.0, 1.0)
        length[bad] = 1.0
    v /= length[..., None]
    v *= np.float32(0.5)
    v += np.float32(0.5)
    np.clip(v, 0.0, 1.0, out=v)
    if dtype == np.uint16:
        v *= np.float32(65535.0)
        v += np.float32(0.5)
    return v.astype(dtype, copy=False)


_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def _dilate_rings(out, valid, margin, pool=None):
    """Generator: fill the first ``margin`` rings of gutter texels around ``valid`` (None: all) in
    ``out`` (3, H, W, 3, encoded) by averaging dilation (each ring the renormalised mean of its
    already-filled 8-neighbours, as ``uvraster.dilate``); returns the filled (H, W) mask.  Works on
    the rings' texels only (flat indices, a padded mask so that neighbours need no bounds checks); the
    three maps of a ring on the ``pool``."""
    h, w = valid.shape
    steps = math.inf if margin is None else int(margin)
    if steps <= 0 or valid.all() or not valid.any():
        return valid.copy()
    wp = w + 2
    filled = np.zeros((h + 2, wp), dtype=bool)
    filled[1:-1, 1:-1] = valid
    blocked = filled.copy()  # filled, or the padding
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    fflat, bflat = filled.reshape(-1), blocked.reshape(-1)
    off_p = np.array([dy * wp + dx for dy, dx in _NEIGHBOURS], dtype=np.int64)
    off_u = np.array([dy * w + dx for dy, dx in _NEIGHBOURS], dtype=np.int64)
    near = np.zeros((h + 2, wp), dtype=bool)
    for o in off_p:  # gutter texels with a filled neighbour
        if o > 0:
            near.reshape(-1)[:-o] |= fflat[o:]
        else:
            near.reshape(-1)[-o:] |= fflat[: fflat.size + o]
    front_p = np.flatnonzero(near & ~blocked)
    del near
    scale = np.float32(1.0 / 65535.0) if out.dtype == np.uint16 else None
    last = h * w - 1
    step = 0
    while front_p.size and step < steps:
        front_u = (front_p // wp - 1) * w + (front_p % wp - 1)
        weights, neighbours = [], []
        for k in range(8):
            wk = fflat[front_p + off_p[k]]
            if wk.any():
                nb = front_u + off_u[k]
                np.clip(nb, 0, last, out=nb)  # a neighbour off the image has weight 0
                weights.append(wk.astype(np.float32))
                neighbours.append(nb)
        count = np.sum(weights, axis=0)

        def one_map(c, _front=front_u, _w=weights, _n=neighbours, _count=count):
            flat = out[c].reshape(h * w, 3)
            total = np.zeros((_front.size, 3), dtype=np.float32)
            for wk, nb in zip(_w, _n):
                vals = np.take(flat, nb, axis=0)
                if vals.dtype != np.float32:
                    vals = vals.astype(np.float32)
                vals *= wk[:, None]
                total += vals
            total /= _count[:, None]
            if scale is not None:
                total *= scale
            flat[_front] = _normalised_encoded(total, out.dtype)
            return c

        yield from _map_steps(pool, one_map, [(0,), (1,), (2,)], lambda c: c)
        fflat[front_p] = True
        bflat[front_p] = True
        cand = (front_p[:, None] + off_p[None, :]).reshape(-1)
        front_p = np.unique(cand[~bflat[cand]])
        step += 1
    return filled[1:-1, 1:-1].copy()


def _down2(a):
    """Sum of 2x2 blocks of (h, w, ...) float32 (odd sizes padded with zeros)."""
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


def _pull_push(out, known, pool=None):
    """Generator (yields between bands): fill the texels of ``out`` (3, H, W, 3 encoded; zero there)
    outside ``known`` by pull-push: a pyramid of 2x2 sums of the known texels, each unknown texel
    taking the renormalised mean of the finest coarser block that holds known texels.  One map at a
    time (about 1.3 x a half-size float32 map of memory), its full-size passes in bands on the
    ``pool``."""
    h, w = known.shape
    band = 2 * max(1, _rows_chunk(w, 12) // 2)
    hc, wc = (h + 1) // 2, (w + 1) // 2
    bands = [(y0,) for y0 in range(0, h, band)]
    weights = [np.empty((hc, wc), dtype=np.float32)]
    rows_rest = np.zeros(h, dtype=bool)
    for y0 in range(0, h, band):
        k = known[y0:y0 + band]
        weights[0][y0 // 2 : (y0 + k.shape[0] + 1) // 2] = _down2(k.astype(np.uint8))
        rows_rest[y0:y0 + band] = ~k.all(axis=1)
    while weights[-1].shape[0] > 1 or weights[-1].shape[1] > 1:
        weights.append(_down2(weights[-1]))
    yield
    scale = np.float32(1.0 / 65535.0) if out.dtype == np.uint16 else np.float32(1.0)
    for c in range(3):
        img = out[c]
        sums = [np.empty((hc, wc, 3), dtype=np.float32)]

        def pull(y0, _img=img, _s=sums[0]):
            e = _img[y0:y0 + band]
            s = _down2(e.astype(np.float32, copy=False))
            if scale != 1.0:
                s *= scale
            _s[y0 // 2 : (y0 + e.shape[0] + 1) // 2] = s

        yield from _map_steps(pool, pull, bands, lambda r: r)
        while len(sums) < len(weights):
            sums.append(_down2(sums[-1]))
        value = sums[-1] / np.maximum(weights[-1], 1e-30)[..., None]
        for k in range(len(sums) - 2, -1, -1):
            have = weights[k] > 0
            fine = sums[k]
            np.divide(fine, weights[k][..., None], out=fine, where=have[..., None])
            _push2(fine, value, ~have)
            value = fine
            sums[k] = None
        yield

        def push(y0, _img=img, _value=value):
            y1 = min(y0 + band, h)
            if rows_rest[y0:y1].any():
                block = _normalised_encoded(_value[y0 // 2 : (y1 + 1) // 2], out.dtype)
                _push2(_img[y0:y1], block, ~known[y0:y1])

        yield from _map_steps(pool, push, bands, lambda r: r)
        del value


def _gutter_steps(out, valid, margin, pool=None):
    """Generator: fill every texel outside ``valid``: rings, then pull-push (on the ``pool``)."""
    known = yield from _dilate_rings(out, valid, margin, pool)
    if not known.all():
        yield from _pull_push(out, known, pool)


def _input_steps(job, where):
    """Generator: ``job.out`` = the decoded (repaired) input, re-encoded, on the texels ``where`` (H, W),
    band by band."""
    h, w = where.shape
    step = _rows_chunk(w, 64)
    for y0 in range(0, h, step):
        y1 = min(y0 + step, h)
        sel = where[y0:y1]
        if not sel.any():
            continue
        enc = encode(decode(job.pixels[y0:y1], job.conv).normals, job.conv)
        if job.out.dtype == np.uint16:
            enc *= np.float32(65535.0)
            enc += np.float32(0.5)
            enc = enc.astype(np.uint16)
        for c in range(3):
            np.copyto(job.out[c, y0:y1], enc, where=sel[..., None])
        yield


def _count_repaired(pixels, conv, pool):
    """Generator: the number of pixels :func:`decode` repairs, counted band by band; returns it."""
    h, w = pixels.shape[:2]
    step = _rows_chunk(w, 64)
    total = [0]

    def merge(n):
        total[0] += n
        return n

    yield from _map_steps(pool, lambda y0: _count_bad(pixels[y0:y0 + step]),
                          [(y0,) for y0 in range(0, h, step)], merge)
    return total[0]


# --- BLAS threads ------------------------------------------------------------------------------------


class _BlasThreads:
    """Best effort: numpy's OpenBLAS (the pip wheels', which Blender bundles) held to one thread while
    :func:`soften_steps` works, restored at every yield and at the end.  The banded products here are
    small (32-256 rows); OpenBLAS threads them anyway, and its threads spin-wait, so on a busy machine two
    threads ran the softening 10x slower than one (25 s instead of 2.2 s at 1024^2, two cores shared
    with other jobs).  A library without the OpenBLAS functions (Accelerate, MKL) is left alone."""

    _functions = None  # (set, get) or () once looked for

    def __init__(self):
        self.saved = None

    @classmethod
    def _lookup(cls):
        if cls._functions is not None:
            return cls._functions
        cls._functions = ()
        try:
            import ctypes
            import glob
            import os

            base = os.path.dirname(np.__file__)
            paths = []
            for folder in (base + ".libs", os.path.join(base, ".libs"), os.path.join(base, ".dylibs")):
                paths += sorted(glob.glob(os.path.join(folder, "*openblas*")))
            for path in paths:
                lib = ctypes.CDLL(path)
                for name in ("scipy_openblas{}64_", "scipy_openblas{}", "openblas{}64_", "openblas{}"):
                    try:
                        setter = getattr(lib, name.format("_set_num_threads"))
                        getter = getattr(lib, name.format("_get_num_threads"))
                    except AttributeError:
                        continue
                    setter.argtypes, setter.restype = [ctypes.c_int], None
                    getter.argtypes, getter.restype = [], ctypes.c_int
                    cls._functions = (setter, getter)
                    return cls._functions
        except Exception:  # noqa: BLE001 - any failure: leave BLAS as it is
            cls._functions = ()
        return cls._functions

    def enter(self):
        f = self._lookup()
        if f and self.saved is None:
            try:
                self.saved = int(f[1]())
                if self.saved != 1:
                    f[0](1)
            except Exception:  # noqa: BLE001
                self.saved = None

    def exit(self):
        f = self._lookup()
        if f and self.saved is not None:
            try:
                if self.saved != 1:
                    f[0](self.saved)
            except Exception:  # noqa: BLE001
                pass
            self.saved = None


# --- soften ------------------------------------------------------------------------------------------

OUT_DTYPES = (np.float32, np.uint16, np.float16)


def soften_steps(normal_pixels, island, mm_per_texel, profile: Profile = DEON_SKIN, convention="OPENGL", mask=None,
                 *, kernel="profile", max_sigma=None, level_ratio=LEVEL_RATIO, fill_gutters=True,
                 gutter_margin=GUTTER_MARGIN, out_dtype=np.float32, threads=None):
    """:func:`soften` as a generator: yields ``(fraction done, message)`` between steps and returns what
    :func:`soften` returns (``maps = yield from soften_steps(...)``).

    The arguments are checked at once (``ValueError``, as :func:`soften`); the work starts at the first
    ``next``.  Steps end at the first tile, octave, island, band or gutter ring after ``_STEP_SECONDS``
    (0.3 s): the longest step is that plus one unit of work, measured 0.4-0.8 s at 4096^2 and 1.1-1.5 s
    at 8192^2 on two shared cores.  Worker threads go on with the next tiles while the generator is
    suspended between steps.  Nothing is written but the arrays it returns, so closing it early (Esc)
    leaves no trace: the threads are joined.  numpy's OpenBLAS is held to one thread from the first step
    to the end or close (``_BlasThreads``: its threads spin on the small banded products).
    """
    conv = _check_convention(convention)
    px = np.asarray(normal_pixels)
    if px.ndim != 3 or px.shape[2] not in (2, 3, 4):
        raise ValueError(f"a normal map must be (H, W, 2|3|4), got shape {px.shape}")
    if px.dtype == bool or not (np.issubdtype(px.dtype, np.integer) or np.issubdtype(px.dtype, np.floating)):
        raise ValueError(f"unsupported pixel dtype {px.dtype}")
    out_dtype = np.dtype(out_dtype)
    if out_dtype not in [np.dtype(d) for d in OUT_DTYPES]:
        raise ValueError(f"out_dtype must be float32, uint16 or float16, got {out_dtype}")
    h, w, _ = px.shape
    lab, mask, density = _checked_inputs(island, mask, mm_per_texel, (h, w))
    spread, weights = _components(profile, kernel)
    if max_sigma is not None:
        max_sigma = float(max_sigma)
        if not max_sigma > 0:
            raise ValueError(f"max_sigma must be > 0 texels or None, got {max_sigma}")
    ratio = float(level_ratio)
    if not ratio > 1.0:
        raise ValueError(f"level_ratio must be > 1, got {level_ratio}")
    threads = _threads(threads)
    return _with_one_blas_thread(_soften_work(px, conv, lab, mask, density, spread, weights, max_sigma, ratio,
                                              bool(fill_gutters), gutter_margin, out_dtype, threads))


def _threads(threads):
    """Worker threads: ``threads``, or (None) the machine's cores, at most 4."""
    if threads is None:
        import os

        return max(1, min(os.cpu_count() or 1, 4))
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return threads


def _with_one_blas_thread(work):
    """Run the generator ``work`` with numpy's BLAS held to one thread, from its first step to its end
    or close (the worker threads keep computing tiles while it is suspended between steps)."""
    blas = _BlasThreads()
    blas.enter()
    try:
        return (yield from work)
    finally:
        work.close()
        blas.exit()


def _soften_work(px, conv, lab, mask, density, spread, weights, max_sigma, ratio, fill_gutters, gutter_margin,
                 out_dtype, threads):
    """:func:`soften_steps`'s generator."""
    t_start = time.perf_counter()
    h, w, _ = px.shape
    timing = {}
    report = {"repaired": 0, "islands": 0, "levels": 0, "blur_macs": 0,
              "sigma_texels": {c: (math.inf, 0.0) for c in CHANNELS},
              "clamped": 0, "gutter": 0, "seconds": 0.0, "timing_s": timing}
    last = [time.perf_counter()]

    def due():
        now = time.perf_counter()
        if now - last[0] >= _STEP_SECONDS:
            last[0] = now
            return True
        return False

    pool = None
    if threads > 1:
        import concurrent.futures as cf

        pool = cf.ThreadPoolExecutor(max_workers=threads, thread_name_prefix="soften")
    try:
        return (yield from _soften_pooled(px, conv, lab, mask, density, spread, weights, max_sigma, ratio,
                                          fill_gutters, gutter_margin, out_dtype, pool, t_start, due, timing,
                                          report))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _soften_pooled(px, conv, lab, mask, density, spread, weights, max_sigma, ratio, fill_gutters, gutter_margin,
                   out_dtype, pool, t_start, due, timing, report):
    """:func:`_soften_work` with its thread pool (or None)."""
    h, w, _ = px.shape
    t0 = time.perf_counter()
    counting = _count_repaired(px, conv, pool)
    while True:
        try:
            next(counting)
        except StopIteration as stop:
            report["repaired"] = int(stop.value)
            break
        if due():
            yield 0.02, "checking the normal map"
    t0 = _tick(timing, "decode", t0)
    scan = _islands_of(lab, mask)
    while True:
        try:
            next(scan)
        except StopIteration as stop:
            ids, boxes, counts, valid = stop.value
            break
        if due():
            yield 0.04, "finding the islands"
    t0 = _tick(timing, "prepare", t0)
    out = np.zeros((3, h, w, 3), dtype=out_dtype)  # the R, G, B maps, encoded
    job = _Job(px, conv, lab, mask, density, spread, weights, max_sigma, ratio, out, timing, report, pool)
    total = max(int(counts.sum()), 1)
    done = 0
    for n_isl, (label, box) in enumerate(zip(ids, boxes)):
        report["islands"] += 1
        for texels in _island_steps(job, label, box):
            done += texels
            if due():
                yield (0.05 + 0.8 * done / total,
                       f"island {n_isl + 1} of {len(ids)}, {done * 100 // total} % of texels")
    t_isl = time.perf_counter()
    timing["islands"] = t_isl - t0
    report["sigma_texels"] = {c: (0.0, 0.0) if lo == math.inf else (float(lo), float(hi))
                              for c, (lo, hi) in report["sigma_texels"].items()}
    gutter = ~valid
    if ids.size and fill_gutters and gutter.any():
        report["gutter"] = int(np.count_nonzero(gutter))
        steps = _gutter_steps(out, valid, gutter_margin, pool)
    elif gutter.any():
        steps = _input_steps(job, gutter)
    else:
        steps = iter(())
    del gutter
    for _ in steps:
        if due():
            yield 0.9, "filling the gutters"
    timing["gutter"] = time.perf_counter() - t_isl
    report["seconds"] = time.perf_counter() - t_start
    maps = {name: out[c] for c, name in enumerate(CHANNELS)}
    maps["report"] = report
    return maps


def soften(normal_pixels, island, mm_per_texel, profile: Profile = DEON_SKIN, convention="OPENGL", mask=None,
           *, kernel="profile", max_sigma=None, level_ratio=LEVEL_RATIO, fill_gutters=True,
           gutter_margin=GUTTER_MARGIN, out_dtype=np.float32, threads=None) -> dict:
    """The three per-channel softened normal maps of a detailed tangent-space normal map.

    Inputs (not copied; nothing full-size is made from them):

    - ``normal_pixels`` (H, W, 2|3|4) encoded (see :func:`decode`: uint8/uint16/float, alpha ignored).
    - ``island`` (H, W) integer: UV island id per texel (``uvraster.island_map``), negative for texels in
      no island; any ids (sparse, huge) and dtype.
    - ``mm_per_texel``: mm of surface per texel, scalar or (H, W) (``uvraster.texel_density_mm``);
      texels whose density is not positive and finite are not blurred.
    - ``mask`` optional (H, W) bool: texels outside it count as in no island.
    - ``profile``: the diffusion profile (widened by the Scatter Scale: ``profile.scaled``), in mm.
    - ``kernel``: "profile" (each channel's sum of the profile's Gaussians) or "variance" (one Gaussian
      of the channel's variance), see the module docstring.
    - ``max_sigma`` (texels): None (default) blurs every sigma exactly, however wide; a number clamps
      sigmas to it as the bakes before 2027 did (``MAX_SIGMA_TEXELS``), counting the texels clamped.
    - ``level_ratio``: ratio between a Gaussian's levels (accuracy against speed).
    - ``fill_gutters``, ``gutter_margin``: see below.
    - ``out_dtype``: np.float32 (default), np.uint16 (round(encoded x 65535), half the memory; on
      island texels within 0.5 / 65535 = 7.6e-6 of the float32 maps, the 16-bit PNG's own
      quantisation; gutters, filled from quantised texels, within 2.3e-5) or np.float16 (half the memory
      too, each value rounded once to what a half-float EXR holds: within 2^-12 = 2.4e-4 of the float32
      maps on island texels; the bake's store keeps half floats, so it asks for these).
    - ``threads``: worker threads for the tiles (None: the machine's cores, at most 4); the maps do not
      depend on it.

    Returns ``{"R", "G", "B"}`` encoded (H, W, 3) maps of ``out_dtype`` in ``convention``, views of one
    (3, H, W, 3) buffer, each C-contiguous, plus ``"report"``: ``repaired`` input pixels, ``islands``,
    ``levels`` blurred (summed over islands and tiles), ``blur_macs`` (the blurs' multiply-adds, a
    deterministic cost), ``sigma_texels`` (min, max) per channel over island texels and the channel's
    Gaussians (clamped only with ``max_sigma``), ``clamped`` island texels whose widest sigma exceeded
    ``max_sigma`` (0 without it), ``gutter`` texels filled, ``seconds`` and ``timing_s`` (decode,
    prepare, pyramid, blur, mix, collapse (upsampling), store, islands, gutter; the per-tile ones summed
    over threads).

    Each island texel x of channel c gets normalize(sum_j w_cj mean_j(x)), mean_j(x) the normalised
    convolution over x's own island only with the kernel's Gaussian j at x's own sigma s_j /
    mm_per_texel(x) texels (module docstring: levels, octaves, tiles), so nothing bleeds across island
    borders and a constant-normal island stays exactly constant up to its border.

    Texels in no island (gutters) are then all filled (``fill_gutters=True``): the first
    ``gutter_margin`` rings (16, a usual bake margin; None: all) by averaging dilation from the island
    edges (as ``uvraster.dilate``), the rest by a pull-push pyramid fill, all renormalised, so bilinear
    and mip-mapped lookups near seams read island-like normals.  With ``fill_gutters=False`` gutters keep
    the decoded input.  With no island texel at all, each map is the decoded (repaired) input re-encoded.

    Raises ``ValueError`` for malformed arrays (shapes, dtypes), a convention, kernel or out_dtype not
    known, ``max_sigma`` <= 0, ``level_ratio`` <= 1 or ``threads`` < 1.

    Cost (``evaluation.bench_core.bench_soften``, head-like layout of 41 islands, two cores shared with
    other jobs, load 2-3): 2048^2 2.9 CPU-s (4.6 s), 4096^2 8.4 CPU-s (8.5 s; 6.5 s when a core is
    free), 8192^2 33 CPU-s (37 s); Scatter Scale 4 costs 0.75-0.9 x Scatter Scale 1.  The time goes to
    full resolution: the finest Gaussians' levels (their count follows the density's spread within a
    tile), the tiles' finishing and the gutters.  Memory beyond inputs and outputs: 63 MB at 2048^2,
    172 MB at 4096^2, 680 MB at 8192^2.  :func:`soften_steps` is the same work in steps.
    """
    steps = soften_steps(normal_pixels, island, mm_per_texel, profile, convention, mask, kernel=kernel,
                         max_sigma=max_sigma, level_ratio=level_ratio, fill_gutters=fill_gutters,
                         gutter_margin=gutter_margin, out_dtype=out_dtype, threads=threads)
    return run_steps(steps)
