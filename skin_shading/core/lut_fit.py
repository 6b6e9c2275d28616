"""Cheaper reads of the pre-integrated LUT, and what each costs in accuracy (no bpy).

The Skin Pre-Integrated group reads D(N.L, curvature) per colour channel.  ``SAMPLINGS`` are the ways
it can (``node_groups/skin_pre_integrated.py``, the material option ``lut_sampling``):

``bilinear4``
    the default: an explicit bilinear filter over four Closest lookups per channel (12 with
    per-channel normals), exactly ``Lut.sample``;
``linear``
    one EEVEE Linear lookup per channel at the same half-texel-corrected coordinates.  Its ideal is
    the same bilinear, but EEVEE samples Linear image nodes with ``textureGrad`` of the coordinate's
    screen derivatives and a mipmapped, anisotropic sampler: where N.L moves more than about one texel
    per pixel (a normal map, a small object) it reads a blurred mip level
    (``tests/test_shading_variants.py`` measures how far).  The sampler's anisotropy is the
    Preferences' Anisotropic Filtering up to Blender 5.0; 5.2 renders ignore that preference and use
    the scene's ``render.anisotropic_filter`` (default 2x).  On a GPU a magnified read is the bilinear
    at any anisotropy; llvmpipe (software OpenGL) filters anisotropic reads with an elliptical
    footprint even magnified (up to 8e-4 off the bilinear at a texel a pixel), so there the variant
    is exact only with that setting off;
``shared_gb``
    green and blue share one bilinear lookup at the green normal (8 lookups instead of 12): exact for
    green, for blue the error is D_b(N_g.L) - D_b(N_b.L), which depends on how far the two softened
    normals differ (``shared_gb_error``);
``analytic``
    no lookup: a closed form fitted to the LUT (``AnalyticFit``), ALU only.

The closed form.  The ring and sphere integrals obey D(-x) = D(x) - x k(s) exactly (x = N.L, k(s) is
half the kernel's mean of cos): D splits into an odd part x k(s) and an even part E(|x|, s).  At s = 0
(flat skin) D = saturate(x): k = 1/2, E = |x| / 2, a kink that the kernel rounds over an angular width
sigma_i s for each Gaussian of the profile.  So, per channel, with u = |x| and s the LUT's curvature
axis (s = curvature x min_radius):

    D = clamp(x k(s) + sum_p u^p B_p(s) + sum_i A_i(s) m_i^2 / (u + m_i), 0, 1),   m_i = b_i s

with k, B_p, A_i polynomials in s (k(0) = 1/2, B_1(0) = 1/2, every other B_p(0) = 0, so D = saturate(x)
exactly at s = 0), three poles b_i spread geometrically over the profile's Gaussian widths
(sigma / min_radius), fitted in the minimax sense (Lawson's iteratively reweighted least squares)
to the exact D on a grid twice as fine as the LUT's.  Three channels are one set of vector nodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import lut as lut_core
from .profile import DEON_SKIN, Profile

__all__ = ["AnalyticFit", "DEFAULT_SAMPLING", "SAMPLINGS", "channel_lookups", "diffuse", "errors", "evaluate",
           "fit", "fit_table", "pre_integrated_skin", "shared_gb_error"]

SAMPLINGS = ("bilinear4", "linear", "shared_gb", "analytic")
DEFAULT_SAMPLING = "bilinear4"

#: The closed form's size: poles, the even part's degree in u, the degrees in s of the poles'
#: coefficients, of the even polynomial's coefficients (times s: B_p(s) = c_p0 + s (...)), and of k(s).
POLES = 3
U_DEGREE = 4
POLE_S_DEGREE = 3
POLY_S_DEGREE = 5
ODD_S_DEGREE = 8


@dataclass(frozen=True)
class AnalyticFit:
    """Coefficients of the closed form (see the module docstring); every coefficient is an RGB triple.

    ``poles``: b_i (m_i = b_i s); ``pole_coefficients[i][j]``: A_i's coefficient of s^j;
    ``poly_coefficients[p][j]``: B_p's coefficient of s^j; ``odd_coefficients[j]``: k's of s^j.
    ``max_error``: the fit's own max |D_fit - D| per channel on the grid it was fitted on.
    """

    poles: tuple
    pole_coefficients: tuple
    poly_coefficients: tuple
    odd_coefficients: tuple
    max_error: tuple = (math.nan, math.nan, math.nan)

    def to_params(self) -> dict:
        """Plain data for the node group's ``params["analytic_fit"]`` (and the definition's default): every
        coefficient rounded to float32, what a node socket stores, so that the recorded graph is exactly
        what Blender holds."""
        rnd = lambda v: [float(np.float32(x)) for x in v]  # noqa: E731
        return {"poles": rnd(self.poles),
                "pole_coefficients": [[rnd(c) for c in row] for row in self.pole_coefficients],
                "poly_coefficients": [[rnd(c) for c in row] for row in self.poly_coefficients],
                "odd_coefficients": [rnd(c) for c in self.odd_coefficients],
                "max_error": [float(f"{float(x):.9g}") for x in self.max_error]}

    @classmethod
    def from_params(cls, data: dict) -> AnalyticFit:
        as_tuple = lambda v: tuple(float(x) for x in v)  # noqa: E731
        return cls(poles=as_tuple(data["poles"]),
                   pole_coefficients=tuple(tuple(as_tuple(c) for c in row) for row in data["pole_coefficients"]),
                   poly_coefficients=tuple(tuple(as_tuple(c) for c in row) for row in data["poly_coefficients"]),
                   odd_coefficients=tuple(as_tuple(c) for c in data["odd_coefficients"]),
                   max_error=as_tuple(data.get("max_error", (math.nan,) * 3)))


def _horner(coefficients, s):
    """sum_j c_j s^j, c_j RGB, in the order the node group evaluates it (highest power first)."""
    s = np.asarray(s, dtype=np.float64)[..., None]
    result = np.broadcast_to(np.asarray(coefficients[-1], dtype=np.float64), s.shape[:-1] + (3,))
    for c in reversed(coefficients[:-1]):
        result = result * s + np.asarray(c, dtype=np.float64)
    return result


def evaluate(fit_: AnalyticFit, ndotl, s, *, per_channel: bool = False) -> np.ndarray:
    """The closed form at N.L ``ndotl`` (one for every channel, or with ``per_channel`` (..., 3)) and LUT
    axis ``s`` in [0, 1] (clamped): (..., 3).  The numpy twin of the group's analytic variant."""
    x = np.asarray(ndotl, dtype=np.float64)
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    if per_channel:
        s = np.broadcast_to(s, x.shape[:-1])
    else:
        x, s = np.broadcast_arrays(x, s)
        x = np.repeat(x[..., None], 3, axis=-1)
    u = np.abs(x)
    even = _horner(fit_.poly_coefficients[-1], s)
    for coefficients in reversed(fit_.poly_coefficients[:-1]):
        even = even * u + _horner(coefficients, s)
    for b, coefficients in zip(fit_.poles, fit_.pole_coefficients):
        m = (b * s)[..., None]
        denominator = u + m
        phi = np.divide(m * m, denominator, out=np.zeros_like(u), where=denominator != 0)
        even = phi * _horner(coefficients, s) + even
    value = x * _horner(fit_.odd_coefficients, s) + even
    return np.clip(value, 0.0, 1.0)


def default_poles(profile: Profile = DEON_SKIN, min_radius_mm: float = 1.0, count: int = POLES) -> tuple:
    """``count`` pole widths spread geometrically (at the centres of equal log steps) from the profile's
    narrowest to its widest Gaussian, in units of the LUT's s axis (sigma / min_radius)."""
    sigma = np.sqrt(np.asarray(profile.variance_array, dtype=np.float64)) / float(min_radius_mm)
    low, high = float(sigma.min()), float(sigma.max())
    return tuple(low * (high / low) ** ((i + 0.5) / count) for i in range(count))


def _lawson(a, y, iterations):
    """Minimax fit of ``a @ c ~ y`` by Lawson's reweighting; the best iterate (max error, c)."""
    weights = np.full(y.shape, 1.0 / y.size)
    best = (math.inf, None)
    for _ in range(iterations):
        root = np.sqrt(weights)
        coefficients, *_ = np.linalg.lstsq(a * root[:, None], y * root, rcond=None)
        residual = np.abs(a @ coefficients - y)
        worst = float(residual.max())
        if worst < best[0]:
            best = (worst, coefficients)
        weights = weights * (residual + 1e-15)
        weights /= weights.sum()
    return best


def fit_table(table, poles, iterations: int = 60, *, u_degree: int = U_DEGREE, pole_s_degree: int = POLE_S_DEGREE,
              poly_s_degree: int = POLY_S_DEGREE, odd_s_degree: int = ODD_S_DEGREE) -> AnalyticFit:
    """Fit the closed form to ``table`` (H, W, 3): D at t = j / (W - 1), s = i / (H - 1), the LUT's grid
    (W odd or even; its columns must mirror about N.L = 0, as every LUT's do)."""
    d = np.asarray(table, dtype=np.float64)
    height, width, _ = d.shape
    x = np.linspace(-1.0, 1.0, width)
    s = np.linspace(0.0, 1.0, height)
    odd = 0.5 * (d - d[:, ::-1])
    even = 0.5 * (d + d[:, ::-1])
    half = width // 2  # the columns with x >= 0 (x = 0 itself when W is odd)
    u = x[half:]
    uu, ss = np.meshgrid(u, s)
    # Odd part: k(s) from every column with x > 0 (odd = x k exactly): fit k - 1/2 = sum_j>=1 c_j s^j.
    lit = x > 1e-12
    k_rows = (odd[:, lit, :] / x[None, lit, None]).mean(axis=1)
    k_basis = np.stack([s ** (j + 1) for j in range(odd_s_degree)], axis=-1)
    # Even part: E - u/2 = sum_p u^p s sum_j c s^j + sum_i phi_i(u, s) sum_j c s^j.
    columns = []
    for p in range(u_degree + 1):
        for j in range(1, poly_s_degree + 1):
            columns.append(uu ** p * ss ** j)
    for b in poles:
        m = b * ss
        phi = np.divide(m * m, uu + m, out=np.zeros_like(uu), where=(uu + m) > 0)
        for j in range(pole_s_degree + 1):
            columns.append(phi * ss ** j)
    e_basis = np.stack(columns, axis=-1).reshape(-1, len(columns))
    odd_c = np.zeros((odd_s_degree + 1, 3))
    poly_c = np.zeros((u_degree + 1, poly_s_degree + 1, 3))
    pole_c = np.zeros((len(poles), pole_s_degree + 1, 3))
    for channel in range(3):
        _, k_c = _lawson(k_basis, k_rows[:, channel] - 0.5, iterations)
        odd_c[0, channel] = 0.5
        odd_c[1:, channel] = k_c
        _, e_c = _lawson(e_basis, (even[:, half:, channel] - 0.5 * uu).ravel(), iterations)
        n_poly = (u_degree + 1) * poly_s_degree
        poly_c[:, 1:, channel] = e_c[:n_poly].reshape(u_degree + 1, poly_s_degree)
        poly_c[1, 0, channel] = 0.5
        pole_c[:, :, channel] = e_c[n_poly:].reshape(len(poles), pole_s_degree + 1)
    result = AnalyticFit(poles=tuple(float(b) for b in poles),
                         pole_coefficients=tuple(tuple(tuple(c) for c in row) for row in pole_c),
                         poly_coefficients=tuple(tuple(tuple(c) for c in row) for row in poly_c),
                         odd_coefficients=tuple(tuple(c) for c in odd_c), max_error=(0.0, 0.0, 0.0))
    grid_error = np.abs(evaluate(result, x[None, :], s[:, None]) - d).max(axis=(0, 1))
    return AnalyticFit(result.poles, result.pole_coefficients, result.poly_coefficients, result.odd_coefficients,
                       max_error=tuple(float(e) for e in grid_error))


#: Sizes ``fit`` tries in turn (the first whose error is under ``FIT_TARGET``): the default form, then one
#: for profiles wider than d'Eon's (Jensen's skins: red sigma up to 6 mm) with higher degrees in s and u.
FIT_SIZES = ({}, {"u_degree": 6, "pole_s_degree": 5, "poly_s_degree": 7, "odd_s_degree": 12})
FIT_TARGET = 8e-4


def fit(lut: lut_core.Lut, iterations: int = 60, oversample: int = 2) -> AnalyticFit:
    """The closed form for ``lut``: fitted to the exact D (the table regenerated ``oversample`` times finer)
    when ``lut`` was generated, else (a LUT read from a file) to its texel values; the smallest form of
    ``FIT_SIZES`` within ``FIT_TARGET`` (else the best)."""
    axes = lut.axes
    poles = default_poles(lut.profile, axes.min_radius_mm)
    if "source" in lut.meta or oversample <= 1:
        table = lut.data
    else:
        table = lut_core.generate(oversample * (axes.width - 1) + 1, oversample * (axes.height - 1) + 1,
                                  profile=lut.profile, model=lut.model, min_radius_mm=axes.min_radius_mm).data
    best = None
    for sizes in FIT_SIZES:
        found = fit_table(table, poles, iterations, **sizes)
        if best is None or max(found.max_error) < max(best.max_error):
            best = found
        if max(found.max_error) <= FIT_TARGET:
            break
    return best


# -- the variants' numpy twins -------------------------------------------------------------------------

def channel_lookups(sampling: str, ndotl_rgb) -> list:
    """The N.L each channel's lookup reads: (red, green, blue) arrays; ``shared_gb`` reads green's for blue."""
    red, green, blue = ndotl_rgb
    if sampling == "shared_gb":
        return [red, green, green]
    return [red, green, blue]


def diffuse(lut: lut_core.Lut, ndotl_rgb, curvature_per_mm, sampling: str = DEFAULT_SAMPLING,
            fit_: AnalyticFit | None = None) -> np.ndarray:
    """What the group's Diffuse output holds for per-channel N.L ``ndotl_rgb`` (three arrays) and the
    curvature (1/mm): (..., 3).  ``linear`` is its ideal, the exact bilinear (EEVEE's mip levels aside)."""
    if sampling not in SAMPLINGS:
        raise ValueError(f"unknown LUT sampling {sampling!r}: use one of {', '.join(SAMPLINGS)}")
    if sampling == "analytic":
        if fit_ is None:
            raise ValueError("the analytic sampling needs its AnalyticFit")
        _, s = lut.axes.grid_coords(0.0, curvature_per_mm)
        return evaluate(fit_, np.stack(np.broadcast_arrays(*ndotl_rgb), axis=-1), s, per_channel=True)
    reads = channel_lookups(sampling, ndotl_rgb)
    return np.stack([lut.sample(n, curvature_per_mm)[..., c] for c, n in enumerate(reads)], axis=-1)


def _normalize(v):
    v = np.asarray(v, dtype=np.float64)
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def pre_integrated_skin(lut, normal, smooth_normal, light, view, curvature_per_mm, *, sampling=DEFAULT_SAMPLING,
                        fit_=None, single=False, softening=(1.0, 0.22, 0.14), channel_normals=None,
                        albedo=(0.8, 0.8, 0.8), light_color=(1.0, 1.0, 1.0), ambient_color=(0.05, 0.05, 0.05),
                        ambient_amount=0.0, **specular):
    """``core.shading.pre_integrated_skin`` with the diffuse read by ``sampling``: the twin of every
    variant of the group.  ``single``: one normal (the detailed) for every channel."""
    from . import shading

    base = shading.pre_integrated_skin(lut, normal, smooth_normal, light, view, curvature_per_mm, albedo=albedo,
                                       light_color=light_color, softening=softening, channel_normals=channel_normals,
                                       ambient_color=ambient_color, ambient_amount=ambient_amount, **specular)
    n_high, l_dir = _normalize(normal), _normalize(light)
    if single:
        normals = [n_high] * 3
    elif channel_normals is not None:
        normals = [_normalize(n) for n in channel_normals]
    else:
        n_low = _normalize(smooth_normal)
        normals = [_normalize(n_high + (n_low - n_high) * k) for k in softening]
    ndotl = [np.sum(n * l_dir, axis=-1) for n in normals]
    d = diffuse(lut, ndotl, curvature_per_mm, sampling, fit_)
    lit = d * np.asarray(light_color)
    amount = np.asarray(ambient_amount, dtype=np.float64)[..., None]
    lit = lit + (np.asarray(ambient_color) - lit) * amount
    final = lit * np.asarray(albedo) + base["specular"] * np.asarray(light_color)
    return {"final": final, "diffuse": d, "specular": base["specular"]}


# -- accuracy -------------------------------------------------------------------------------------------

def bilinear(table, t, s) -> np.ndarray:
    """``table`` read bilinearly at grid coordinates t, s in [0, 1] (as ``Lut.sample``)."""
    d = np.asarray(table, dtype=np.float64)
    height, width, _ = d.shape
    fx, fy = np.clip(t, 0, 1) * (width - 1), np.clip(s, 0, 1) * (height - 1)
    x0 = np.clip(np.floor(fx).astype(np.int64), 0, width - 2)
    y0 = np.clip(np.floor(fy).astype(np.int64), 0, height - 2)
    ax, ay = (fx - x0)[..., None], (fy - y0)[..., None]
    bottom = d[y0, x0] * (1 - ax) + d[y0, x0 + 1] * ax
    top = d[y0 + 1, x0] * (1 - ax) + d[y0 + 1, x0 + 1] * ax
    return bottom * (1 - ay) + top * ay


def errors(fit_: AnalyticFit, lut: lut_core.Lut, oversample: int = 4) -> dict:
    """Max |error| per channel of the closed form over the LUT's whole domain (N.L in [-1, 1], s in
    [0, 1]): ``texels`` against the LUT's values at its texel centres, ``bilinear`` against the LUT read
    bilinearly (what bilinear4 renders) on a grid ``oversample`` times finer, ``exact`` against the
    exact D on that grid (generated LUTs only), and ``lut_exact``, the bilinear LUT's own error there."""
    axes = lut.axes
    fine_w, fine_h = oversample * (axes.width - 1) + 1, oversample * (axes.height - 1) + 1
    t, s = np.meshgrid(np.linspace(0, 1, fine_w), np.linspace(0, 1, fine_h))
    approx = evaluate(fit_, 2.0 * t - 1.0, s)
    read = bilinear(lut.data, t, s)
    texel_t, texel_s = np.meshgrid(np.linspace(0, 1, axes.width), np.linspace(0, 1, axes.height))
    out = {"texels": np.abs(evaluate(fit_, 2.0 * texel_t - 1.0, texel_s) - lut.data).max(axis=(0, 1)),
           "bilinear": np.abs(approx - read).max(axis=(0, 1))}
    if "source" not in lut.meta:
        exact = lut_core.generate(fine_w, fine_h, profile=lut.profile, model=lut.model,
                                  min_radius_mm=axes.min_radius_mm).data.astype(np.float64)
        out["exact"] = np.abs(approx - exact).max(axis=(0, 1))
        out["lut_exact"] = np.abs(read - exact).max(axis=(0, 1))
    return {key: tuple(float(v) for v in value) for key, value in out.items()}


def shared_gb_error(lut: lut_core.Lut, ndotl_green, ndotl_blue, curvature_per_mm) -> np.ndarray:
    """|D_b(N_g.L) - D_b(N_b.L)|: what shared_gb changes in blue (green and red are exact)."""
    return np.abs(lut.sample(ndotl_green, curvature_per_mm)[..., 2] - lut.sample(ndotl_blue, curvature_per_mm)[..., 2])


def cubic_bspline(table, t, s) -> np.ndarray:
    """``table`` read as EEVEE reads a Cubic image node (``texture_bicubic``): the cubic B-spline through
    four bilinear taps at mip level 0, clamp to edge, at grid coordinates t, s.  A B-spline smooths: it
    passes through no texel value unless the table is linear around it."""
    d = np.asarray(table, dtype=np.float64)
    height, width, _ = d.shape
    position = np.stack(np.broadcast_arrays(np.asarray(t, dtype=np.float64) * (width - 1),
                                            np.asarray(s, dtype=np.float64) * (height - 1)), axis=-1)
    centre = np.floor(position)
    f = position - centre
    f2, f3 = f * f, f * f * f
    w3 = f3 / 6.0
    w0 = -w3 + f2 * 0.5 - f * 0.5 + 1.0 / 6.0
    w1 = f3 * 0.5 - f2 + 2.0 / 3.0
    w2 = 1.0 - w0 - w1 - w3
    s0, s1 = w0 + w1, w2 + w3
    near, far = centre - 1.0 + w1 / s0, centre + 1.0 + w3 / s1

    def tap(px, py):  # a bilinear tap in texel-centre units, clamped to the edge texels
        return bilinear(d, np.clip(px, 0, width - 1) / (width - 1), np.clip(py, 0, height - 1) / (height - 1))

    return (tap(near[..., 0], near[..., 1]) * (s0[..., 0] * s0[..., 1])[..., None]
            + tap(far[..., 0], near[..., 1]) * (s1[..., 0] * s0[..., 1])[..., None]
            + tap(near[..., 0], far[..., 1]) * (s0[..., 0] * s1[..., 1])[..., None]
            + tap(far[..., 0], far[..., 1]) * (s1[..., 0] * s1[..., 1])[..., None])


_FITS: dict = {}


def is_default_lut(lut: lut_core.Lut) -> bool:
    """Whether the definition's stored fit (``ANALYTIC_FIT``: the generated d'Eon ring LUT, 1 mm) is ``lut``'s:
    it approximates the continuous D, so the LUT's resolution does not matter."""
    return ("source" not in lut.meta and lut.model == "ring" and lut.axes.min_radius_mm == 1.0
            and lut.profile.to_dict() == DEON_SKIN.to_dict())


def fit_params_for(lut: lut_core.Lut | None, sampling: str):
    """``params["analytic_fit"]`` for the group: None (the stored fit) unless the sampling is analytic and
    ``lut`` is another LUT, which is fitted here (a few seconds; cached for the session)."""
    if sampling != "analytic" or lut is None or is_default_lut(lut):
        return None
    key = (lut.model, lut.axes.width, lut.axes.height, lut.axes.min_radius_mm, repr(lut.profile.to_dict()),
           lut.meta.get("digest"))
    if key not in _FITS:
        _FITS[key] = fit(lut, iterations=25, oversample=1).to_params()
    return _FITS[key]
