"""Pre-integrated skin diffusion (Penner & Borshukov 2011) and its look-up texture.

D(theta, r) is the light a point on a curved surface of radius r (mm) receives
when lit from angle theta (cos theta = N.L), once the skin's diffusion profile
has spread the light of its neighbours over it.  Two geometric models:

``"ring"``
    Penner's ring integral over the full circle (+-pi, not GPU Pro 2's +-pi/2):
    D = int sat(cos(theta + x)) R1(2 r sin(|x|/2)) dx / int R1(2 r sin(|x|/2)) dx,
    with R1 the 2-D profile integrated along the axis of a cylinder, i.e. each
    Gaussian replaced by the 1-D normalised Gaussian of the same variance (no
    x1.414 on the variances).
``"sphere"``
    The exact integral of the 2-D profile over the surface of a sphere of
    radius r; the azimuthal part is done in closed form.

Numerics.  Each Gaussian is integrated separately over the arc where it is not
negligible (chord < 8 sigma), and the integral is split at the two kinks of
sat(cos) (x = |pi/2 - theta| and pi - |pi/2 - theta|), so every piece is smooth
and Gauss-Legendre converges fast, however narrow a Gaussian is relative to r.
That is what keeps large radii right: a uniform grid in x misses the narrow
Gaussians there (and in float32 returns 0/0).  ``generate`` uses a faster,
independent route for the ring model (cumulative integrals of cos and sin
against each Gaussian, read at the kinks by Hermite interpolation).

Inputs: N.L is clamped to [-1, 1]; radius in mm, 0 < r <= inf (r = 0 is taken
as 1e-6 mm, the small-radius limit; r above 1e9 mm is flat to better than 1e-8).
NaN or negative radii raise ``ValueError``.  Outputs are float64 in [0, 1].
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from .profile import DEON_SKIN, Profile

__all__ = ["MODELS", "Lut", "LutAxes", "generate", "pre_integrated"]

MODELS = ("ring", "sphere")

#: A Gaussian contributes below exp(-32) beyond a chord of this many sigmas.
_CUT_SIGMAS = 8.0
#: Radii are clamped to this from below (mm): D is at its r -> 0 limit there.
_TINY_RADIUS_MM = 1e-6
#: Beyond this radius (mm) D equals saturate(N.L) to better than 1e-8.
_FLAT_RADIUS_MM = 1e9
#: Points evaluated at once by ``pre_integrated`` (bounds temporary memory).
_CHUNK = 4096


def _check_inputs(ndotl, radius_mm):
    ndotl = np.asarray(ndotl, dtype=np.float64)
    radius = np.asarray(radius_mm, dtype=np.float64)
    if np.isnan(ndotl).any():
        raise ValueError("N.L contains NaN")
    if np.isnan(radius).any():
        raise ValueError("radius_mm contains NaN")
    if (radius < 0).any():
        raise ValueError("radius_mm must be >= 0 (mm); the LUT models convex curvature only")
    ndotl, radius = np.broadcast_arrays(np.clip(ndotl, -1.0, 1.0), radius)
    return ndotl, radius


def _gauss_legendre(n):
    nodes, weights = np.polynomial.legendre.leggauss(n)
    return nodes, weights


def _segments(theta, x_cut):
    """Edges (..., 4) of the three smooth pieces of [0, x_cut]; theta broadcasts against x_cut."""
    k1 = np.abs(0.5 * np.pi - theta)
    k2 = np.pi - k1
    zero = np.zeros_like(x_cut)
    return np.stack([zero, np.minimum(k1, x_cut), np.minimum(k2, x_cut), x_cut], axis=-1)


def _angular_ring(x, theta):
    return np.maximum(np.cos(theta + x), 0.0) + np.maximum(np.cos(theta - x), 0.0)


def _angular_sphere(alpha, theta):
    """Mean over the azimuth of saturate(N_Q.L) for a point at polar angle alpha."""
    a = np.cos(alpha) * np.cos(theta)
    b = np.sin(alpha) * np.sin(theta)
    b = np.maximum(b, 0.0)
    safe_b = np.where(b > 0, b, 1.0)
    phi0 = np.arccos(np.clip(-a / safe_b, -1.0, 1.0))
    partial = (a * phi0 + np.sqrt(np.maximum(b * b - a * a, 0.0))) / np.pi
    return np.where(a >= b, a, np.where(a <= -b, 0.0, partial))


def _direct(theta, radius, profile, model, order):
    """D for 1-D arrays theta, radius (finite, > 0) by split Gauss-Legendre."""
    variances = profile.variance_array  # (G,)
    sigma = np.sqrt(variances)
    r = radius[:, None]  # (P, 1)
    x_cut = 2.0 * np.arcsin(np.minimum(1.0, _CUT_SIGMAS * sigma / (2.0 * r)))  # (P, G)
    edges = _segments(theta[:, None], x_cut)  # (P, G, 4)
    nodes, weights = _gauss_legendre(order)
    lo, hi = edges[..., :-1, None], edges[..., 1:, None]  # (P, G, 3, 1)
    half = 0.5 * (hi - lo)
    x = lo + half * (nodes + 1.0)  # (P, G, 3, n)
    chord = 2.0 * r[..., None, None] * np.sin(0.5 * x)
    v = variances[None, :, None, None]
    th = theta[:, None, None, None]
    if model == "ring":
        g = np.exp(-(chord * chord) / (2 * v)) / np.sqrt(2 * np.pi * v)
        angular = _angular_ring(x, th)
        total = 2.0 * g
    else:
        g = np.exp(-(chord * chord) / (2 * v)) / (2 * np.pi * v) * np.sin(x)
        angular = _angular_sphere(x, th)
        total = g
    w = weights * half  # (P, G, 3, n)
    numer = np.sum(w * angular * g, axis=(-2, -1))  # (P, G)
    denom = np.sum(w * total, axis=(-2, -1))
    rgb = profile.weight_array  # (G, 3)
    return (numer @ rgb) / (denom @ rgb)


def pre_integrated(ndotl, radius_mm, profile: Profile = DEON_SKIN, model: str = "ring", order: int = 32):
    """Pre-integrated diffuse D(N.L, r) per colour channel, shape ``broadcast + (3,)``.

    ``ndotl`` is the cosine between the (smooth) normal and the light, clamped
    to [-1, 1]; ``radius_mm`` the local radius of curvature in mm (``inf`` for
    flat skin, where D = saturate(N.L) exactly).  ``order`` is the number of
    Gauss-Legendre nodes per smooth piece per Gaussian; with 32 the ring
    model is converged to about 1e-15 and the sphere model to about 2e-8
    (its azimuthal mean is not smooth where the terminator crosses a circle
    of latitude, so convergence there is algebraic, not exponential).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    ndotl, radius = _check_inputs(ndotl, radius_mm)
    shape = ndotl.shape
    ndotl, radius = ndotl.ravel(), radius.ravel()
    out = np.empty(ndotl.shape + (3,), dtype=np.float64)
    flat = radius >= _FLAT_RADIUS_MM
    out[flat] = np.maximum(ndotl[flat], 0.0)[:, None]
    todo = np.flatnonzero(~flat)
    theta_all = np.arccos(ndotl)
    radius_all = np.maximum(radius, _TINY_RADIUS_MM)
    for start in range(0, todo.size, _CHUNK):
        idx = todo[start : start + _CHUNK]
        out[idx] = _direct(theta_all[idx], radius_all[idx], profile, model, order)
    np.clip(out, 0.0, 1.0, out=out)
    return out.reshape(shape + (3,))


@dataclass(frozen=True)
class LutAxes:
    """How a LUT's texels map to (N.L, curvature).

    x: t = N.L * 0.5 + 0.5; column j holds t_j = j / (width - 1).
    y: s = clamp(curvature * min_radius_mm, 0, 1), curvature = 1/r in 1/mm;
       row i holds s_i = i / (height - 1).  Row 0 is flat (r = inf), the last
       row is r = min_radius_mm.
    Sampling with bilinear filtering at ``texcoords`` reproduces the stored
    values exactly at the grid points (the half-texel offset is built in).
    """

    width: int = 256
    height: int = 256
    min_radius_mm: float = 1.0

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"LUT {name} must be a whole number of texels, got {value!r}")
            object.__setattr__(self, name, int(value))  # numpy integers become plain int
        if self.width < 2 or self.height < 2:
            raise ValueError(f"LUT size must be at least 2 x 2 texels, got {self.width} x {self.height}")
        if self.width > MAX_LUT_SIZE or self.height > MAX_LUT_SIZE:
            raise ValueError(f"LUT size is limited to {MAX_LUT_SIZE} per axis, got {self.width} x {self.height}")
        if not (math.isfinite(self.min_radius_mm) and self.min_radius_mm > 0):
            raise ValueError(f"min_radius_mm must be positive and finite, got {self.min_radius_mm}")

    def ndotl_at(self) -> np.ndarray:
        """N.L at each column centre, shape (width,)."""
        return np.linspace(-1.0, 1.0, self.width)

    def curvature_at(self) -> np.ndarray:
        """Curvature (1/mm) at each row centre, shape (height,)."""
        return np.linspace(0.0, 1.0, self.height) / self.min_radius_mm

    def radius_at(self) -> np.ndarray:
        """Radius (mm) at each row centre, ``inf`` for row 0, shape (height,)."""
        with np.errstate(divide="ignore"):
            return 1.0 / self.curvature_at()

    def grid_coords(self, ndotl, curvature_per_mm):
        """Continuous grid coordinates (t, s) in [0, 1] for N.L and curvature (1/mm)."""
        t = np.clip(np.asarray(ndotl, dtype=np.float64), -1.0, 1.0) * 0.5 + 0.5
        s = np.clip(np.asarray(curvature_per_mm, dtype=np.float64) * self.min_radius_mm, 0.0, 1.0)
        return t, s

    def texcoords(self, ndotl, curvature_per_mm):
        """Texture coordinates (u, v) for bilinear sampling, half-texel corrected."""
        t, s = self.grid_coords(ndotl, curvature_per_mm)
        u = (0.5 + t * (self.width - 1)) / self.width
        v = (0.5 + s * (self.height - 1)) / self.height
        return u, v

    def to_dict(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "min_radius_mm": self.min_radius_mm,
            "x": "t = N.L*0.5 + 0.5; column j holds t = j/(width-1)",
            "y": "s = clamp(curvature_per_mm * min_radius_mm, 0, 1); row i (from the bottom) holds s = i/(height-1); row 0 is flat",
            "texcoords": "u = (0.5 + t*(width-1))/width, v = (0.5 + s*(height-1))/height, bilinear, clamp to edge",
        }


#: Largest LUT edge in texels (a 4096^2 RGB float LUT is 192 MiB in memory).
MAX_LUT_SIZE = 4096


@dataclass(frozen=True)
class Lut:
    """A generated LUT: ``data`` float32 (height, width, 3), row 0 = v = 0 (flat)."""

    data: np.ndarray
    axes: LutAxes
    profile: Profile = DEON_SKIN
    model: str = "ring"
    meta: dict = field(default_factory=dict)

    def sample(self, ndotl, curvature_per_mm) -> np.ndarray:
        """Bilinear lookup as a GPU does it (clamp to edge), shape broadcast + (3,)."""
        t, s = self.axes.grid_coords(ndotl, curvature_per_mm)
        fx = t * (self.axes.width - 1)
        fy = s * (self.axes.height - 1)
        x0 = np.clip(np.floor(fx).astype(np.int64), 0, self.axes.width - 2)
        y0 = np.clip(np.floor(fy).astype(np.int64), 0, self.axes.height - 2)
        ax = (fx - x0)[..., None]
        ay = (fy - y0)[..., None]
        d = self.data.astype(np.float64)
        top = d[y0 + 1, x0] * (1 - ax) + d[y0 + 1, x0 + 1] * ax
        bottom = d[y0, x0] * (1 - ax) + d[y0, x0 + 1] * ax
        return bottom * (1 - ay) + top * ay

    def sidecar(self) -> dict:
        return {
            "format": "skin_shading pre-integrated diffuse LUT",
            "model": self.model,
            "profile": self.profile.to_dict(),
            "axes": self.axes.to_dict(),
            "channels": "RGB: D(N.L, curvature) per colour channel, linear, Non-Color data (no sRGB transfer)",
            "encoding": "linear values in [0, 1]; EXR float32 is lossless, 16-bit PNG quantises to 1/65535",
            **self.meta,
        }

    def sidecar_json(self) -> str:
        return json.dumps(self.sidecar(), indent=2, sort_keys=True) + "\n"


def _hermite(values, slopes, h, q):
    """Cubic Hermite interpolation of tabulated functions at query points.

    values, slopes: lists of arrays (..., K+1): functions and their
    derivatives at the uniform knots k*h; h: (..., 1); q: (Q,) query points
    >= 0, the same for every table.  Past the last knot a function is taken as
    constant (the Gaussians are negligible there), so only the queries inside
    each table are interpolated.  Returns a list of arrays (..., Q).
    """
    n_panels = values[0].shape[-1] - 1
    lead = values[0].shape[:-1]
    n_tables = int(np.prod(lead))
    step = np.broadcast_to(h, lead + (1,)).reshape(n_tables)
    which, query = np.nonzero(q[None, :] < (step * n_panels)[:, None])
    pos = q[query] / step[which]
    k = np.minimum(pos.astype(np.int64), n_panels - 1)
    t = pos - k
    panel = which * n_panels + k
    target = which * q.size + query
    results = []
    for f, d in zip(values, slopes):
        out = np.repeat(f[..., -1].reshape(n_tables, 1), q.size, axis=1).reshape(-1)
        # The cubic c0 + c1 t + c2 t^2 + c3 t^3 of each panel, t in [0, 1].
        f0, f1 = f[..., :-1].reshape(-1), f[..., 1:].reshape(-1)
        d0, d1 = (d[..., :-1] * h).reshape(-1), (d[..., 1:] * h).reshape(-1)
        c2 = 3 * (f1 - f0) - 2 * d0 - d1
        c3 = 2 * (f0 - f1) + d0 + d1
        out[target] = ((c3[panel] * t + c2[panel]) * t + d0[panel]) * t + f0[panel]
        results.append(out.reshape(lead + (q.size,)))
    return results


def _ring_rows(theta, radius, profile, panels):
    """Ring-model D on the grid theta (W,) x radius (R,) -> (R, W, 3), radius finite > 0.

    The folded integrand [sat(cos(theta + x)) + sat(cos(theta - x))] g(x) on
    [0, pi] is a sum of cos(theta -+ x) g(x) over intervals that end at 0, pi,
    k1 = |pi/2 - theta| and k2 = pi - k1.  So for each Gaussian we tabulate
    Fc(t) = int_0^t cos(x) g(x) dx and Fs(t) = int_0^t sin(x) g(x) dx on
    panels (4-point Gauss-Legendre each) and read them at k1 and k2 by Hermite
    interpolation (their derivatives are known in closed form).
    """
    variances = profile.variance_array
    sigma = np.sqrt(variances)
    r = radius[:, None, None]  # (R, 1, 1)
    x_cut = 2.0 * np.arcsin(np.minimum(1.0, _CUT_SIGMAS * sigma[None, :, None] / (2.0 * r)))  # (R, G, 1)
    h = x_cut / panels
    v = variances[None, :, None]

    def density(x):
        extra = (1,) * (x.ndim - 3)  # x is (R, G, K, ...): give r and v its trailing axes
        rr, vv = r.reshape(r.shape + extra), v.reshape(v.shape + extra)
        chord = 2.0 * rr * np.sin(0.5 * x)
        return np.exp(-(chord * chord) / (2 * vv)) / np.sqrt(2 * np.pi * vv)

    nodes, weights = _gauss_legendre(4)
    knots = h * np.arange(panels + 1)  # (R, G, K+1)
    x = knots[..., :-1, None] + 0.5 * h[..., None] * (nodes + 1.0)  # (R, G, K, 4)
    g = density(x)
    w = 0.5 * h[..., None] * weights
    zeros = np.zeros(knots.shape[:-1] + (1,))
    fc = np.concatenate([zeros, np.cumsum(np.sum(w * g * np.cos(x), axis=-1), axis=-1)], axis=-1)
    fs = np.concatenate([zeros, np.cumsum(np.sum(w * g * np.sin(x), axis=-1), axis=-1)], axis=-1)
    total = 2.0 * np.sum(w * g, axis=(-2, -1))  # (R, G): int_-pi^pi g
    g_knots = density(knots)

    k1 = np.abs(0.5 * np.pi - theta)
    k2 = np.pi - k1
    fc_at, fs_at = _hermite([fc, fs], [g_knots * np.cos(knots), g_knots * np.sin(knots)], h, np.concatenate([k1, k2]))
    fc1, fc2 = fc_at[..., : theta.size], fc_at[..., theta.size :]
    fs1, fs2 = fs_at[..., : theta.size], fs_at[..., theta.size :]
    fc_pi = fc[..., -1:]  # F is constant past x_cut
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    # int cos(theta - x) g = cos(theta) dFc + sin(theta) dFs;  int cos(theta + x) g = cos dFc - sin dFs.
    lit_side = cos_t * (fc2 + fc1) + sin_t * (fs2 - fs1)  # theta <= pi/2: [0, k2] and [0, k1]
    dark_side = cos_t * (2 * fc_pi - fc1 - fc2) + sin_t * (fs2 - fs1)  # theta > pi/2: [k1, pi], [k2, pi]
    numer = np.where(theta <= 0.5 * np.pi, lit_side, dark_side)  # (R, G, W)
    rgb = profile.weight_array
    numer_rgb = np.einsum("rgw,gc->rwc", numer, rgb)
    denom_rgb = total @ rgb  # (R, 3)
    return numer_rgb / denom_rgb[:, None, :]


def generate(
    width: int = 256,
    height: int = 256,
    profile: Profile = DEON_SKIN,
    model: str = "ring",
    min_radius_mm: float = 1.0,
    panels: int = 32,
) -> Lut:
    """Generate the LUT on the grid of ``LutAxes(width, height, min_radius_mm)``.

    The ring model uses tabulated cumulative integrals (``panels`` panels per
    Gaussian; 32 is accurate to about 1e-5, 48 to 2e-6); the sphere model evaluates
    ``pre_integrated`` at every texel.  Returns a ``Lut`` with float32 data.
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if panels < 1:
        raise ValueError("panels must be >= 1")
    axes = LutAxes(width, height, float(min_radius_mm))
    ndotl = axes.ndotl_at()
    radius = axes.radius_at()
    data = np.empty((height, width, 3), dtype=np.float64)
    flat = radius >= _FLAT_RADIUS_MM
    data[flat] = np.maximum(ndotl, 0.0)[None, :, None]
    rows = np.flatnonzero(~flat)
    if model == "ring":
        theta = np.arccos(ndotl)
        data[rows] = _ring_rows(theta, radius[rows], profile, panels)
    else:
        nl, rr = np.meshgrid(ndotl, radius[rows])
        data[rows] = pre_integrated(nl, rr, profile, model)
    np.clip(data, 0.0, 1.0, out=data)
    return Lut(data=data.astype(np.float32), axes=axes, profile=profile, model=model)


@dataclass(frozen=True)
class ShadowLutAxes:
    """Axes of the penumbra (shadow-edge) scattering LUT.

    x: the filtered shadow value s in [0, 1] (0 in full shadow); column j holds s = j / (width - 1).
    y: the penumbra width w in mm on a log scale from ``min_width_mm`` to ``max_width_mm``:
       row i holds w = min * (max / min) ** (i / (height - 1)).
    """

    width: int = 64
    height: int = 32
    min_width_mm: float = 1.0
    max_width_mm: float = 100.0

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 2 <= value <= MAX_LUT_SIZE:
                raise ValueError(f"shadow LUT {name} must be a whole number in [2, {MAX_LUT_SIZE}], got {value!r}")
        if not (0 < self.min_width_mm < self.max_width_mm < math.inf):
            raise ValueError("penumbra widths must satisfy 0 < min < max < inf (mm)")

    def shadow_at(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.width)

    def width_at(self) -> np.ndarray:
        return self.min_width_mm * (self.max_width_mm / self.min_width_mm) ** np.linspace(0.0, 1.0, self.height)

    def row_coord(self, width_mm):
        """Continuous row coordinate in [0, 1] for a penumbra width (mm), clamped to the table."""
        w = np.clip(np.asarray(width_mm, dtype=np.float64), self.min_width_mm, self.max_width_mm)
        return np.log(w / self.min_width_mm) / math.log(self.max_width_mm / self.min_width_mm)


def _inverse_smoothstep(s):
    """t in [0, 1] with 3t^2 - 2t^3 = s (the penumbra's inverse), closed form."""
    s = np.clip(s, 0.0, 1.0)
    return 0.5 - np.sin(np.arcsin(1.0 - 2.0 * s) / 3.0)


_erf = np.frompyfunc(math.erf, 1, 1)


def shadow_scatter(shadow, penumbra_mm, profile: Profile = DEON_SKIN, order: int = 32):
    """Penner's penumbra scattering: the shadow value after the profile has spread light across the edge.

    A shadow edge is modelled as a smoothstep penumbra of width ``penumbra_mm`` (mm): the shadow
    value along a line across the edge is p(u) = smoothstep(-w/2, w/2, u).  A point whose filtered
    shadow is s sits at u0 = p^-1(s); the light it receives after diffusion is
    S(s, w) = int p(u0 + x) R1(x) dx / int R1(x) dx, per channel, with R1 the profile's 1-D
    Gaussians (the profile integrated along the edge).  Past the penumbra p is 0 or 1, which
    integrates in closed form (erf); across it, Gauss-Legendre.  Returns (..., 3) in [0, 1]; S -> s
    for wide penumbras, and red, which scatters farthest, brightens the shadow side most.
    """
    s = np.clip(np.asarray(shadow, dtype=np.float64), 0.0, 1.0)
    w = np.asarray(penumbra_mm, dtype=np.float64)
    if np.isnan(w).any() or (w <= 0).any():
        raise ValueError("penumbra width must be positive (mm)")
    s, w = np.broadcast_arrays(s, w)
    u0 = (_inverse_smoothstep(s) - 0.5) * w  # position across the edge, mm
    sigma = profile.sigma_mm  # (G,)
    lo = (-0.5 * w - u0)[..., None]  # the penumbra in the Gaussian's variable x, (..., 1)
    hi = (0.5 * w - u0)[..., None]
    lit = 0.5 * (1.0 - _erf(hi / (sigma * math.sqrt(2.0))).astype(np.float64))  # x > hi: p = 1
    nodes, weights = np.polynomial.legendre.leggauss(order)
    # Across the penumbra, only where each Gaussian matters (|x| < 8 sigma): narrow ones stay resolved.
    reach = _CUT_SIGMAS * sigma
    a = np.clip(lo, -reach, reach)  # (..., G)
    b = np.clip(hi, -reach, reach)
    half = 0.5 * (b - a)
    x = a[..., None] + half[..., None] * (nodes + 1.0)  # (..., G, n)
    t = np.clip((u0[..., None, None] + x) / w[..., None, None] + 0.5, 0.0, 1.0)
    p = t * t * (3.0 - 2.0 * t)
    g = np.exp(-(x * x) / (2.0 * sigma[:, None] ** 2)) / (np.sqrt(2.0 * np.pi) * sigma[:, None])
    ramp = np.sum(p * g * weights, axis=-1) * half  # (..., G)
    return np.clip((lit + ramp) @ profile.weight_array, 0.0, 1.0)


def generate_shadow_lut(axes: ShadowLutAxes | None = None, profile: Profile = DEON_SKIN) -> np.ndarray:
    """The penumbra scattering LUT on ``axes``: float32 (height, width, 3), row 0 = the narrowest penumbra."""
    axes = axes or ShadowLutAxes()
    s, w = np.meshgrid(axes.shadow_at(), axes.width_at())
    return shadow_scatter(s, w, profile).astype(np.float32)
