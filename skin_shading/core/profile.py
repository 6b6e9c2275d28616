"""Sum-of-Gaussians diffusion profiles for skin.

A profile is R(d) = sum_i w_i * G(v_i, d) per colour channel, with d the
distance along the surface in millimetres and v_i the variance of Gaussian i
in mm^2 (d'Eon & Luebke, GPU Gems 3, ch. 14).  Weights are stored normalised so
that each channel's weights sum to 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DEON_SKIN", "Profile"]

CHANNELS = ("R", "G", "B")


@dataclass(frozen=True)
class Profile:
    """A diffusion profile: Gaussian variances (mm^2) and their RGB weights.

    ``variances_mm2`` has one entry per Gaussian; ``weights`` has one
    ``(w_R, w_G, w_B)`` row per Gaussian.  Raises ``ValueError`` for a
    non-positive or non-finite variance, a negative or non-finite weight, or a
    channel whose weights sum to 0.  Weights are normalised per channel.
    """

    variances_mm2: tuple[float, ...]
    weights: tuple[tuple[float, float, float], ...]
    name: str = "custom"

    def __post_init__(self):
        variances = np.asarray(self.variances_mm2, dtype=np.float64)
        weights = np.asarray(self.weights, dtype=np.float64)
        if variances.ndim != 1 or variances.size == 0:
            raise ValueError("a profile needs at least one Gaussian variance (mm^2)")
        if weights.shape != (variances.size, 3):
            raise ValueError(
                f"weights must have one (R, G, B) row per Gaussian: expected shape "
                f"({variances.size}, 3), got {weights.shape}"
            )
        bad = [float(v) for v in variances if not (math.isfinite(v) and v > 0)]
        if bad:
            raise ValueError(f"Gaussian variances must be positive and finite (mm^2), got {bad}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("profile weights must be finite and non-negative")
        sums = weights.sum(axis=0)
        for channel, total in zip(CHANNELS, sums):
            if total <= 0:
                raise ValueError(f"the {channel} channel's weights sum to 0: it would scatter no light")
        weights = weights / sums
        object.__setattr__(self, "variances_mm2", tuple(float(v) for v in variances))
        object.__setattr__(self, "weights", tuple(tuple(float(x) for x in row) for row in weights))

    @property
    def variance_array(self) -> np.ndarray:
        """Variances in mm^2, shape (n,)."""
        return np.array(self.variances_mm2, dtype=np.float64)

    @property
    def weight_array(self) -> np.ndarray:
        """Normalised weights, shape (n, 3)."""
        return np.array(self.weights, dtype=np.float64)

    @property
    def sigma_mm(self) -> np.ndarray:
        """Standard deviations in mm, shape (n,)."""
        return np.sqrt(self.variance_array)

    def per_axis_sigma_mm(self) -> np.ndarray:
        """Per-channel spread sqrt(sum_i w_i v_i) in mm, shape (3,)."""
        return np.sqrt(self.weight_array.T @ self.variance_array)

    def mean_distance_mm(self) -> np.ndarray:
        """Per-channel mean distance (mm) at which light leaves the surface, shape (3,).

        The mean of d under the 2-D profile, integral of d R(d) 2 pi d dd; a normalised Gaussian
        of variance v contributes sqrt(pi v / 2).  This is what Blender calls a subsurface
        "Radius" ("average distance that light scatters below the surface"), so it is the radius
        the Principled BSDF references are given (d'Eon skin: 1.12, 0.26, 0.17 mm).
        """
        return self.weight_array.T @ np.sqrt(np.pi * self.variance_array / 2.0)

    def radial(self, d_mm) -> np.ndarray:
        """The 2-D radial profile R(d) in 1/mm^2 at distances ``d_mm``, shape (..., 3)."""
        d = np.asarray(d_mm, dtype=np.float64)[..., None]
        v = self.variance_array
        g = np.exp(-(d * d) / (2 * v)) / (2 * np.pi * v)
        return g @ self.weight_array

    def to_dict(self) -> dict:
        return {"name": self.name, "variances_mm2": list(self.variances_mm2), "weights_rgb": [list(w) for w in self.weights]}

    @classmethod
    def from_dict(cls, data: dict) -> Profile:
        try:
            return cls(
                variances_mm2=tuple(data["variances_mm2"]),
                weights=tuple(tuple(w) for w in data["weights_rgb"]),
                name=str(data.get("name", "custom")),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a profile description: {exc}") from exc


#: d'Eon & Luebke's three-layer skin fit (GPU Gems 3, ch. 14): variances in mm^2.
DEON_SKIN = Profile(
    variances_mm2=(0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41),
    weights=(
        (0.233, 0.455, 0.649),
        (0.100, 0.336, 0.344),
        (0.118, 0.198, 0.000),
        (0.113, 0.007, 0.007),
        (0.358, 0.004, 0.000),
        (0.078, 0.000, 0.000),
    ),
    name="deon_luebke_skin",
)


# ---------------------------------------------------------------------------------------------
# Presets and fitted profiles.
#
# Every fit below works on the *energy per ring* f(r) = 2 pi r R(r) (1/mm), the density of the
# distance r at which light leaves the surface: it is the weight a convolution with the profile
# gives to each distance, and it integrates to 1 for a normalised profile.  A normalised 2-D Gaussian of
# variance v has f(r) = (r / v) exp(-r^2 / 2v) (a Rayleigh density) and mean distance sqrt(pi v/2).
# ---------------------------------------------------------------------------------------------

__all__ += [
    "BurleyFit",
    "BurleyTarget",
    "DipoleTarget",
    "FitError",
    "FIT_ENERGY",
    "JENSEN_SKIN1",
    "JENSEN_SKIN2",
    "JENSEN_MEASURED",
    "MAX_GAUSSIANS",
    "PRESETS",
    "PRESET_INFO",
    "burley_d",
    "burley_fit",
    "burley_profile",
    "burley_ring",
    "burley_scaling",
    "dipole_reflectance",
    "dipole_total_reflectance",
    "fdr_egan",
    "fit_error",
    "fit_gaussians",
    "fit_jensen",
    "fit_log_spaced",
    "jensen_target",
    "nnls",
    "preset_target",
    "preset_table",
    "ring_energy",
    "scaled",
]

#: At most this many Gaussians in a fitted profile (the cost of the default d'Eon profile's LUT).
MAX_GAUSSIANS = 6
#: Fraction of the target's energy enclosed by the fit range [0, r_max] of every fit and error.
FIT_ENERGY = 0.999


def _positive_finite(value, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a number, got {value!r}") from exc
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{what} must be positive and finite, got {x}")
    return x


def scaled(profile: Profile, k: float) -> Profile:
    """``profile`` widened by the factor ``k`` > 0: every variance times k^2, same weights.

    R_k(d) = R(d / k) / k^2, so ``scaled(p, k).radial(k * d) * k**2 == p.radial(d)`` and every
    distance (mean distance, spread) is k times as large.  ``ValueError`` for k <= 0, NaN or inf.
    """
    k = _positive_finite(k, "the scale factor k")
    return Profile(
        variances_mm2=tuple(v * k * k for v in profile.variances_mm2),
        weights=profile.weights,
        name=profile.name if k == 1.0 else f"{profile.name}_x{k:g}",
    )


def ring_energy(profile: Profile, r_mm) -> np.ndarray:
    """The energy per ring f(r) = 2 pi r R(r) in 1/mm, shape (..., 3).

    ``r_mm`` of shape (...) is used for every channel; a 2-D or higher one whose last axis has
    length 3 gives each channel its own distances (column c for channel c).
    """
    r = np.asarray(r_mm, dtype=np.float64)
    v = profile.variance_array
    w = profile.weight_array
    g = (r[..., None] / v) * np.exp(-(r[..., None] ** 2) / (2 * v))
    if r.ndim >= 2 and r.shape[-1] == 3:  # g: (..., 3, n), one set of distances per channel
        return np.einsum("...cn,nc->...c", g, w)
    return g @ w  # g: (..., n)


# --- Lawson-Hanson non-negative least squares ---------------------------------------------------


def nnls(a, b, *, max_iter: int | None = None, tol: float | None = None) -> tuple[np.ndarray, float]:
    """Non-negative least squares: x >= 0 minimising ||A x - b||_2 (Lawson & Hanson 1974, ch. 23).

    The textbook active-set algorithm: move the variable with the largest positive gradient into
    the passive set, solve the unconstrained problem on the passive set, and step back to the
    feasible region (dropping variables that reach 0) until the passive solution is positive.
    Returns ``(x, ||A x - b||)``.  ``tol`` is the gradient threshold (default
    10 eps max(m, n) ||A||_1 ||b||); ``RuntimeError`` after ``max_iter`` (default 3 n) iterations.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.shape != (a.shape[0],):
        raise ValueError(f"nnls needs A of shape (m, n) and b of shape (m,), got {a.shape}, {b.shape}")
    m, n = a.shape
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("nnls: A and b must be finite")
    if max_iter is None:
        max_iter = 3 * n
    if tol is None:
        a_norm = max(float(np.abs(a).sum(axis=0).max(initial=0.0)), 1e-300)
        tol = 10.0 * np.finfo(np.float64).eps * max(m, n) * a_norm * max(float(np.linalg.norm(b)), 1e-300)
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    grad = a.T @ b  # -(1/2) d/dx ||Ax - b||^2 at x = 0
    iterations = 0
    while not passive.all():
        free_grad = np.where(passive, -np.inf, grad)
        j = int(np.argmax(free_grad))
        if free_grad[j] <= tol:
            break
        passive[j] = True
        while True:
            iterations += 1
            if iterations > max_iter:
                raise RuntimeError(f"nnls did not converge in {max_iter} iterations")
            z = np.zeros(n)
            z[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if np.all(z[passive] > 0):
                x = z
                break
            # Step from x toward z until the first passive variable reaches 0.
            blocking = np.flatnonzero(passive & (z <= 0))
            ratios = x[blocking] / (x[blocking] - z[blocking])
            k = int(np.argmin(ratios))
            x = x + ratios[k] * (z - x)
            x[blocking[k]] = 0.0  # exactly, whatever the rounding
            passive &= x > 0
            x[~passive] = 0.0
        grad = a.T @ (b - a @ x)
    return x, float(np.linalg.norm(a @ x - b))


# --- quadrature -------------------------------------------------------------------------------

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _panel_nodes(panels: int = 48, first: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Composite 8-point Gauss-Legendre nodes and weights on [0, 1], geometric panels.

    The panel edges are 0, then ``first`` ... 1 geometrically: dense near 0, where the narrow
    Gaussians (and the 1/r peak of the Burley profile) live.  Scale both by r_max.
    """
    edges = np.concatenate([[0.0], np.geomspace(first, 1.0, panels)])
    lo, hi = edges[:-1, None], edges[1:, None]
    nodes = (0.5 * (lo + hi) + 0.5 * (hi - lo) * _GL_X).ravel()
    weights = (0.5 * (hi - lo) * _GL_W).ravel()
    return nodes, weights


_NODES, _NODE_WEIGHTS = _panel_nodes()


# --- targets ----------------------------------------------------------------------------------


def _rgb(value, what: str, *, allow_zero: bool = False) -> np.ndarray:
    """A length-3 float array from a scalar or 3 values; ValueError otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a number or 3 numbers (R, G, B), got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,):
        raise ValueError(f"{what} must be a number or 3 numbers (R, G, B), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    if np.any(arr < 0) if allow_zero else np.any(arr <= 0):
        sign = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{what} must be {sign} in every channel, got {arr.tolist()}")
    return arr


def fdr_egan(eta) -> np.ndarray:
    """Diffuse Fresnel reflectance, the polynomial fit Jensen et al. 2001 use (after Egan &
    Hilgeman and Groenhuis et al. 1983): F_dr = -1.440 / eta^2 + 0.710 / eta + 0.668 + 0.0636 eta,
    eta the relative index of refraction (1.3 for skin in Jensen's table)."""
    eta = np.asarray(eta, dtype=np.float64)
    return -1.440 / (eta * eta) + 0.710 / eta + 0.668 + 0.0636 * eta


def _dipole_terms(sigma_s_prime, sigma_a, eta):
    ssp = np.asarray(sigma_s_prime, dtype=np.float64)
    sa = np.asarray(sigma_a, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.float64)
    if not (np.all(np.isfinite(ssp)) and np.all(ssp > 0)):
        raise ValueError(f"sigma_s_prime must be positive and finite (1/mm), got {ssp.tolist()}")
    if not (np.all(np.isfinite(sa)) and np.all(sa >= 0)):
        raise ValueError(f"sigma_a must be non-negative and finite (1/mm), got {sa.tolist()}")
    if not (np.all(np.isfinite(eta)) and np.all(eta > 0)):
        raise ValueError(f"eta must be positive and finite, got {eta.tolist()}")
    sigma_t = ssp + sa  # reduced extinction sigma_t'
    alpha = ssp / sigma_t  # reduced albedo alpha'
    sigma_tr = np.sqrt(3.0 * sa * sigma_t)  # effective transport coefficient
    fdr = fdr_egan(eta)
    big_a = (1.0 + fdr) / (1.0 - fdr)
    z_r = 1.0 / sigma_t
    z_v = z_r * (1.0 + 4.0 * big_a / 3.0)
    return alpha, sigma_tr, z_r, z_v


def _dipole_elementwise(r, sigma_s_prime, sigma_a, eta):
    alpha, sigma_tr, z_r, z_v = _dipole_terms(sigma_s_prime, sigma_a, eta)
    r = np.asarray(r, dtype=np.float64)
    d_r = np.sqrt(r * r + z_r * z_r)
    d_v = np.sqrt(r * r + z_v * z_v)
    real = z_r * (1.0 + sigma_tr * d_r) * np.exp(-sigma_tr * d_r) / d_r**3
    virtual = z_v * (1.0 + sigma_tr * d_v) * np.exp(-sigma_tr * d_v) / d_v**3
    return alpha / (4.0 * np.pi) * (real + virtual)


def dipole_reflectance(r_mm, sigma_s_prime, sigma_a, eta=1.3) -> np.ndarray:
    """Jensen, Marschner, Levoy & Hanrahan 2001 dipole diffuse reflectance R_d(r) in 1/mm^2.

    ``sigma_s_prime`` (reduced scattering sigma_s') and ``sigma_a`` (absorption) in 1/mm, per
    channel (a scalar or a sequence of C values), ``eta`` the relative index of refraction.
    With sigma_t' = sigma_s' + sigma_a, alpha' = sigma_s' / sigma_t',
    sigma_tr = sqrt(3 sigma_a sigma_t'), F_dr = -1.440/eta^2 + 0.710/eta + 0.668 + 0.0636 eta
    (:func:`fdr_egan`), A = (1 + F_dr) / (1 - F_dr), z_r = 1 / sigma_t', z_v = z_r (1 + 4A/3),
    d_r = sqrt(r^2 + z_r^2), d_v = sqrt(r^2 + z_v^2):

        R_d(r) = alpha' / (4 pi) * [ z_r (1 + sigma_tr d_r) exp(-sigma_tr d_r) / d_r^3
                                   + z_v (1 + sigma_tr d_v) exp(-sigma_tr d_v) / d_v^3 ]

    (the paper's eq. 5 with the source depth z_r = 1/sigma_t' written out).  Its integral over the
    plane is :func:`dipole_total_reflectance`.  Returns shape ``r_mm.shape + (C,)``.
    """
    ssp = np.atleast_1d(np.asarray(sigma_s_prime, dtype=np.float64))
    sa = np.atleast_1d(np.asarray(sigma_a, dtype=np.float64))
    r = np.asarray(r_mm, dtype=np.float64)
    if np.any(r < 0) or not np.all(np.isfinite(r)):
        raise ValueError("distances r_mm must be finite and non-negative")
    return _dipole_elementwise(r[..., None], ssp, sa, eta)


def dipole_total_reflectance(sigma_s_prime, sigma_a, eta=1.3) -> np.ndarray:
    """Total diffuse reflectance of the dipole, the plane integral of R_d (Jensen 2001):
    R_d = alpha'/2 (1 + exp(-4/3 A sqrt(3 (1 - alpha')))) exp(-sqrt(3 (1 - alpha')))."""
    alpha, sigma_tr, z_r, z_v = _dipole_terms(np.atleast_1d(sigma_s_prime), np.atleast_1d(sigma_a), eta)
    return 0.5 * alpha * (np.exp(-sigma_tr * z_r) + np.exp(-sigma_tr * z_v))


def _bisect_radius(cdf, lo: float, hi: float, energy: float, iterations: int = 200) -> float:
    while cdf(hi) < energy:
        lo, hi = hi, hi * 2.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < energy:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-14 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class DipoleTarget:
    """The normalised shape of Jensen's dipole for one material (coefficients in 1/mm)."""

    sigma_s_prime: tuple[float, float, float]
    sigma_a: tuple[float, float, float]
    eta: float = 1.3
    name: str = "dipole"

    def __post_init__(self):
        ssp = _rgb(self.sigma_s_prime, "sigma_s_prime")
        sa = _rgb(self.sigma_a, "sigma_a")
        if np.any(sa <= 0):
            raise ValueError("a dipole target needs sigma_a > 0 (otherwise its mean distance is infinite)")
        _positive_finite(self.eta, "eta")
        object.__setattr__(self, "sigma_s_prime", tuple(float(x) for x in ssp))
        object.__setattr__(self, "sigma_a", tuple(float(x) for x in sa))
        object.__setattr__(self, "eta", float(self.eta))

    def total_reflectance(self) -> np.ndarray:
        return dipole_total_reflectance(self.sigma_s_prime, self.sigma_a, self.eta)

    def ring(self, r_mm) -> np.ndarray:
        """Normalised energy per ring 2 pi r R_d(r) / R_d_total (1/mm); r of shape (..., 3)."""
        r = np.asarray(r_mm, dtype=np.float64)
        rd = _dipole_elementwise(r, np.array(self.sigma_s_prime), np.array(self.sigma_a), self.eta)
        return 2.0 * np.pi * r * rd / self.total_reflectance()

    def cdf(self, r_mm) -> np.ndarray:
        """Fraction of the energy within distance r (closed form), r of shape (..., 3)."""
        ssp, sa = np.array(self.sigma_s_prime), np.array(self.sigma_a)
        alpha, sigma_tr, z_r, z_v = _dipole_terms(ssp, sa, self.eta)
        r = np.asarray(r_mm, dtype=np.float64)
        d_r = np.sqrt(r * r + z_r * z_r)
        d_v = np.sqrt(r * r + z_v * z_v)
        inner = (np.exp(-sigma_tr * z_r) - z_r * np.exp(-sigma_tr * d_r) / d_r) + (
            np.exp(-sigma_tr * z_v) - z_v * np.exp(-sigma_tr * d_v) / d_v
        )
        return 0.5 * alpha * inner / self.total_reflectance()

    def r_max_mm(self, energy: float = FIT_ENERGY) -> np.ndarray:
        out = []
        for c in range(3):
            def cdf_c(x, c=c):
                r = np.zeros(3)
                r[c] = x
                return float(self.cdf(r)[c])
            out.append(_bisect_radius(cdf_c, 0.0, 1.0 / (self.sigma_s_prime[c] + self.sigma_a[c]), energy))
        return np.array(out)

    def mean_distance_mm(self) -> np.ndarray:
        """Mean distance at which light leaves, integral of r f(r) dr (quadrature to 1 - 1e-13)."""
        r_far = self.r_max_mm(1.0 - 1e-13)
        r = _NODES[:, None] * r_far
        return np.sum(_NODE_WEIGHTS[:, None] * r_far * r * self.ring(r), axis=0)


def burley_scaling(albedo) -> np.ndarray:
    """Christensen & Burley 2015, eq. 6 (diffuse surface transmission): s(A) = 1.9 - A + 3.5 (A - 0.8)^2.

    The same polynomial as Cycles' ``bssrdf_burley_fitting`` and EEVEE's ``burley_setup``.
    """
    a = np.asarray(albedo, dtype=np.float64)
    return 1.9 - a + 3.5 * (a - 0.8) ** 2


def burley_d(radius_mm, albedo=(0.8, 0.8, 0.8), *, convention: str = "blender") -> np.ndarray:
    """The shape parameter d (mm, per channel) of the Burley profile for a subsurface radius.

    ``convention="blender"``: d = radius / (4 pi s(A)), what Blender's code does with the
    Principled BSDF's Subsurface Radius (EEVEE ``SubsurfaceModule::burley_setup``: l = 0.25/pi *
    radius, d = l / s(A), evaluated with A = 1; Cycles 2.8x-2.9x ``bssrdf_burley_setup`` with the
    surface albedo; Cycles 3.0+ keeps only the 0.25/pi factor).  ``convention="mfp"``: the radius is
    Christensen & Burley's mean free path l and d = l / s(A).  ``albedo`` in [0, 1].
    """
    radius = _rgb(radius_mm, "the subsurface radius (mm)")
    a = _rgb(albedo, "the albedo", allow_zero=True)
    if np.any(a > 1):
        raise ValueError(f"the albedo must lie in [0, 1], got {a.tolist()}")
    s = burley_scaling(a)
    if convention == "blender":
        return radius / (4.0 * np.pi * s)
    if convention == "mfp":
        return radius / s
    raise ValueError(f"convention must be 'blender' or 'mfp', got {convention!r}")


def burley_ring(r_mm, d_mm) -> np.ndarray:
    """Normalised energy per ring of the Burley profile (1/mm): f(r) = (e^{-r/d} + e^{-r/3d}) / (4 d).

    R(r) = (e^{-r/d} + e^{-r/3d}) / (8 pi d r) integrates to 1 over the plane; its mean distance
    is (d^2 + 9 d^2) / (4 d) = 2.5 d.  ``r_mm`` and ``d_mm`` broadcast.
    """
    r = np.asarray(r_mm, dtype=np.float64)
    d = np.asarray(d_mm, dtype=np.float64)
    e3 = np.exp(-r / (3.0 * d))
    return (e3 * e3 * e3 + e3) / (4.0 * d)


#: u = r / d at which the Burley profile encloses FIT_ENERGY of its energy (see BurleyTarget).
def _burley_u(energy: float) -> float:
    return _bisect_radius(lambda u: 1.0 - 0.25 * math.exp(-u) - 0.75 * math.exp(-u / 3.0), 0.0, 1.0, energy)


_BURLEY_U_MAX = _burley_u(FIT_ENERGY)


@dataclass(frozen=True)
class BurleyTarget:
    """The normalised Burley shape with per-channel d (mm)."""

    d_mm: tuple[float, float, float]
    name: str = "burley"

    def __post_init__(self):
        object.__setattr__(self, "d_mm", tuple(float(x) for x in _rgb(self.d_mm, "d (mm)")))

    def ring(self, r_mm) -> np.ndarray:
        return burley_ring(r_mm, np.array(self.d_mm))

    def cdf(self, r_mm) -> np.ndarray:
        u = np.asarray(r_mm, dtype=np.float64) / np.array(self.d_mm)
        return 1.0 - 0.25 * np.exp(-u) - 0.75 * np.exp(-u / 3.0)

    def r_max_mm(self, energy: float = FIT_ENERGY) -> np.ndarray:
        u = _BURLEY_U_MAX if energy == FIT_ENERGY else _burley_u(energy)
        return u * np.array(self.d_mm)

    def mean_distance_mm(self) -> np.ndarray:
        return 2.5 * np.array(self.d_mm)


# --- fitting ----------------------------------------------------------------------------------

#: Weight of the row that asks the NNLS for weights summing to 1 (relative to ||b||).
_SUM_ROW = 30.0


#: Weight of the row that asks for the target's mean distance (relative to ||b||).
_MEAN_ROW = 10.0


def _fit_channels(target, variances: np.ndarray, r_max: np.ndarray, means=None, nodes=None):
    """Per-channel NNLS on the shared ``variances``: weights (n, 3) normalised, rel. L2 errors (3,).

    ``means`` (3,), when given, adds a row asking for that mean distance.
    """
    x, q = (_NODES, _NODE_WEIGHTS) if nodes is None else nodes
    r = x[:, None] * r_max  # (m, 3)
    b_all = target.ring(r)
    sq = np.sqrt(q[:, None] * r_max)  # (m, 3)
    weights = np.zeros((variances.size, 3))
    errors = np.zeros(3)
    gauss_means = np.sqrt(np.pi * variances / 2.0)
    for c in range(3):
        rc = r[:, c : c + 1]
        a = (rc / variances) * np.exp(-(rc * rc) / (2.0 * variances)) * sq[:, c : c + 1]
        b = b_all[:, c] * sq[:, c]
        nb = float(np.linalg.norm(b))
        rows = [a, np.full((1, variances.size), _SUM_ROW * nb)]
        rhs = [b, [_SUM_ROW * nb]]
        if means is not None:
            rows.append((_MEAN_ROW * nb / means[c]) * gauss_means[None, :])
            rhs.append([_MEAN_ROW * nb])
        w, _ = nnls(np.vstack(rows), np.concatenate(rhs))
        total = w.sum()
        if not total > 0:  # cannot happen with the sum row, kept as a guard
            w = np.zeros(variances.size)
            w[int(np.argmax(a.T @ b))] = 1.0
            total = 1.0
        w = w / total
        weights[:, c] = w
        errors[c] = np.linalg.norm(a @ w - b) / nb
    return weights, errors


def _profile_from(variances: np.ndarray, weights: np.ndarray, name: str) -> Profile:
    keep = weights.max(axis=1) > 0
    order = np.argsort(variances[keep])
    return Profile(
        variances_mm2=tuple(float(v) for v in variances[keep][order]),
        weights=tuple(tuple(float(x) for x in row) for row in weights[keep][order]),
        name=name,
    )


def fit_gaussians(
    target, variances_mm2, *, name: str = "fitted", energy: float = FIT_ENERGY, match_mean: bool = True
) -> Profile:
    """Non-negative weights on the given shared variances fitting ``target``'s energy per ring.

    Minimises, per channel, the L2 error of f(r) = 2 pi r R(r) over [0, r_max] (r_max encloses
    ``energy`` of the target's energy) by Lawson-Hanson NNLS on composite Gauss-Legendre nodes,
    with one extra row asking for weights that sum to 1 and, with ``match_mean``, one asking for
    the target's mean distance (:meth:`Profile.mean_distance_mm`, what Blender calls the radius);
    the weights are then normalised (the Profile does that anyway).  Gaussians that no channel
    uses are dropped.
    """
    v = np.asarray(variances_mm2, dtype=np.float64).ravel()
    if v.size == 0 or v.size > MAX_GAUSSIANS or not np.all(np.isfinite(v) & (v > 0)):
        raise ValueError(f"need 1 to {MAX_GAUSSIANS} positive finite variances, got {v.tolist()}")
    means = target.mean_distance_mm() if match_mean else None
    weights, _ = _fit_channels(target, v, target.r_max_mm(energy), means)
    return _profile_from(v, weights, name)


def _log_spaced(lo: float, hi: float, n: int) -> np.ndarray:
    return np.exp(np.linspace(math.log(lo), math.log(hi), n))


def fit_log_spaced(
    target,
    *,
    n: int = MAX_GAUSSIANS,
    name: str = "fitted",
    energy: float = FIT_ENERGY,
    match_mean: bool = True,
) -> Profile:
    """Fit ``target`` by ``n`` shared, log-spaced variances with the best end points.

    The end points are v_lo = a m_min^2 and v_hi = b m_max^2 (m the target's per-channel mean
    distances); (log10 a, log10 b) is chosen on a grid with steps of 1/4 decade over [-6, 0] x
    [-1, 1.5], then refined by a compass search down to 1/1000 decade, minimising the sum over
    channels of the squared relative L2 error (weights as in :func:`fit_gaussians`).
    Deterministic; about 0.3 s.
    """
    if not (isinstance(n, int) and 2 <= n <= MAX_GAUSSIANS):
        raise ValueError(f"n must be an integer in [2, {MAX_GAUSSIANS}], got {n!r}")
    means = target.mean_distance_mm()
    r_max = target.r_max_mm(energy)
    rows = means if match_mean else None
    m_lo, m_hi = float(means.min()) ** 2, float(means.max()) ** 2
    cache: dict = {}

    def cost(la: float, lb: float) -> float:
        key = (round(la, 6), round(lb, 6))
        if key not in cache:
            lo, hi = m_lo * 10.0**la, m_hi * 10.0**lb
            if hi <= lo * 1.0001:
                cache[key] = math.inf
            else:
                _, err = _fit_channels(target, _log_spaced(lo, hi, n), r_max, rows)
                cache[key] = float(np.sum(err * err))
        return cache[key]

    grid = [
        (cost(la, lb), la, lb) for la in np.arange(-6.0, 0.001, 0.25) for lb in np.arange(-1.0, 1.501, 0.25)
    ]
    best, la, lb = min(grid)
    step = 0.125
    while step >= 1e-3:
        moved = False
        for dla, dlb in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step)):
            c = cost(la + dla, lb + dlb)
            if c < best:
                best, la, lb, moved = c, la + dla, lb + dlb, True
                break
        if not moved:
            step *= 0.5
    v = _log_spaced(m_lo * 10.0**la, m_hi * 10.0**lb, n)
    weights, _ = _fit_channels(target, v, r_max, rows)
    return _profile_from(v, weights, name)


# --- fit errors -------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitError:
    """How well a profile matches a target shape, per channel (R, G, B).

    All on the normalised energy per ring f(r) = 2 pi r R(r) over r in [0, r_max]:
    ``rel_l2`` = ||f_fit - f_target||_2 / ||f_target||_2; ``max_abs_per_mm`` = max |f_fit - f_target|
    (1/mm) and ``max_abs_rel`` the same over max f_target; ``max_cdf`` the largest difference of
    the enclosed energy fractions; mean distances (mm) of the fit and of the target over [0, inf).
    """

    r_max_mm: tuple[float, float, float]
    rel_l2: tuple[float, float, float]
    max_abs_per_mm: tuple[float, float, float]
    max_abs_rel: tuple[float, float, float]
    max_cdf: tuple[float, float, float]
    mean_distance_mm: tuple[float, float, float]
    target_mean_distance_mm: tuple[float, float, float]
    energy: float = FIT_ENERGY

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _profile_cdf(profile: Profile, r: np.ndarray) -> np.ndarray:
    """Enclosed energy fraction of a profile, r of shape (..., 3)."""
    v = profile.variance_array
    g = 1.0 - np.exp(-(r[..., None] ** 2) / (2.0 * v))
    return np.einsum("...cn,nc->...c", g, profile.weight_array)


def fit_error(profile: Profile, target, *, energy: float = FIT_ENERGY) -> FitError:
    """The error figures (:class:`FitError`) of ``profile`` against ``target``.

    ``target`` is a :class:`DipoleTarget`, a :class:`BurleyTarget`, or any object with ``ring(r)``
    (normalised energy per ring, r of shape (m, 3), column c for channel c), ``r_max_mm(energy)``
    and ``mean_distance_mm()``.  Composite Gauss-Legendre quadrature on 384 nodes per channel.
    """
    r_max = np.asarray(target.r_max_mm(energy), dtype=np.float64)
    r = _NODES[:, None] * r_max
    q = _NODE_WEIGHTS[:, None] * r_max
    fit = ring_energy(profile, r)
    ref = target.ring(r)
    diff = fit - ref
    rel = np.sqrt(np.sum(q * diff * diff, axis=0) / np.sum(q * ref * ref, axis=0))
    # max |diff| on a dense uniform grid too (the nodes could step over a narrow peak)
    dense = np.linspace(0.0, 1.0, 4001)[:, None] * r_max
    both_r = np.concatenate([r, dense])
    both = np.abs(ring_energy(profile, both_r) - target.ring(both_r))
    peak = np.max(target.ring(both_r), axis=0)
    max_abs = both.max(axis=0)
    if hasattr(target, "cdf"):
        cdf_err = np.abs(_profile_cdf(profile, both_r) - target.cdf(both_r)).max(axis=0)
    else:
        cdf_err = np.full(3, np.nan)
    as3 = lambda a: tuple(float(x) for x in a)  # noqa: E731
    return FitError(
        r_max_mm=as3(r_max),
        rel_l2=as3(rel),
        max_abs_per_mm=as3(max_abs),
        max_abs_rel=as3(max_abs / peak),
        max_cdf=as3(cdf_err),
        mean_distance_mm=as3(profile.mean_distance_mm()),
        target_mean_distance_mm=as3(target.mean_distance_mm()),
        energy=float(energy),
    )


# --- Burley profiles from a Blender subsurface radius -------------------------------------------

#: Basis for the interactive Burley fit: for rho = log10(d_max / d_min), the log-spaced variances
#: run from 10**la d_min^2 to 10**lb d_max^2.  Each row is the optimum that :func:`fit_log_spaced`
#: finds for d = (1, 10**(-rho/2), 10**(-rho)) (``tests/test_profile_presets.py`` checks that this
#: basis fits within a few per cent of that full search for other radii); interpolated linearly in
#: rho, clamped beyond 3 decades.
_BURLEY_BASIS = np.array(
    [
        (0.00, -3.628, 1.222),
        (0.25, -3.212, 1.171),
        (0.50, -2.909, 1.165),
        (0.75, -2.565, 1.151),
        (1.00, -2.362, 1.118),
        (1.25, -2.259, 1.058),
        (1.50, -1.731, 1.073),
        (1.75, -1.538, 1.058),
        (2.00, -1.558, 1.005),
        (2.25, -1.067, 1.015),
        (2.50, -0.899, 0.993),
        (2.75, -0.843, 0.958),
        (3.00, -0.810, 0.923),
    ]
)
_BURLEY_NODES = _panel_nodes(panels=24, first=1e-6)


@dataclass(frozen=True)
class BurleyFit:
    """A Burley profile fit: the profile, the target it approximates and its L2 error.

    ``rel_l2`` is the fit's own estimate (192 quadrature nodes per channel); :meth:`error`
    computes every :class:`FitError` figure on the finer nodes of :func:`fit_error`.
    """

    profile: Profile
    target: BurleyTarget
    radius_mm: tuple[float, float, float]
    albedo: tuple[float, float, float]
    convention: str
    rel_l2: tuple[float, float, float]

    @property
    def d_mm(self) -> np.ndarray:
        return np.array(self.target.d_mm)

    def error(self) -> FitError:
        return fit_error(self.profile, self.target)


def burley_fit(
    radius_mm, albedo=(0.8, 0.8, 0.8), *, convention: str = "blender", name: str = "burley"
) -> BurleyFit:
    """Fit the Christensen-Burley shape of a Blender subsurface radius by 6 shared Gaussians.

    ``radius_mm``: the Principled BSDF's Subsurface Radius times its Scale, in mm (a number or
    R, G, B); ``albedo`` in [0, 1]; d per channel from :func:`burley_d`.  The target is
    R(r) = (e^{-r/d} + e^{-r/3d}) / (8 pi d r).  The variances are log-spaced between end points
    read from a precomputed table (:data:`_BURLEY_BASIS`) for the spread of the radii, scaled by
    d; NNLS weights per channel (sum 1, mean distance 2.5 d matched).  About 1 ms; exactly
    scale-equivariant (radius x k gives the profile ``scaled`` by k).  ``ValueError`` for a radius
    <= 0, NaN or inf in any channel, or a wrong shape.
    """
    d = burley_d(radius_mm, albedo, convention=convention)
    d_max = float(d.max())
    d_hat = d / d_max
    rho = math.log10(1.0 / float(d_hat.min()))
    la = float(np.interp(rho, _BURLEY_BASIS[:, 0], _BURLEY_BASIS[:, 1]))
    lb = float(np.interp(rho, _BURLEY_BASIS[:, 0], _BURLEY_BASIS[:, 2]))
    v_hat = _log_spaced(10.0**la * float(d_hat.min()) ** 2, 10.0**lb, MAX_GAUSSIANS)
    unit = BurleyTarget(tuple(d_hat))
    weights, errors = _fit_channels(unit, v_hat, _BURLEY_U_MAX * d_hat, 2.5 * d_hat, nodes=_BURLEY_NODES)
    variances = v_hat * d_max * d_max
    if not np.all(np.isfinite(variances) & (variances > 0)):
        raise ValueError(
            f"radius {np.asarray(radius_mm).tolist()} mm gives variances outside the floating-point range"
        )
    profile = _profile_from(variances, weights, name)
    return BurleyFit(
        profile=profile,
        target=BurleyTarget(tuple(d)),
        radius_mm=tuple(float(x) for x in _rgb(radius_mm, "the subsurface radius (mm)")),
        albedo=tuple(float(x) for x in _rgb(albedo, "the albedo", allow_zero=True)),
        convention=convention,
        rel_l2=tuple(float(e) for e in errors),
    )


def burley_profile(
    radius_mm, albedo=(0.8, 0.8, 0.8), *, convention: str = "blender", name: str = "burley"
) -> Profile:
    """The sum-of-Gaussians profile for a Blender subsurface radius (mm): ``burley_fit(...).profile``.

    See :func:`burley_fit` (and :func:`burley_d` for what the radius means); the fit error is
    ``burley_fit(...).error()`` or ``fit_error(profile, BurleyTarget(burley_d(radius, albedo)))``.
    """
    return burley_fit(radius_mm, albedo, convention=convention, name=name).profile


# --- presets ----------------------------------------------------------------------------------

#: Jensen et al. 2001, "A Practical Model for Subsurface Light Transport", the table of measured
#: scattering coefficients (their Fig. 5): reduced scattering sigma_s' and absorption sigma_a in
#: 1/mm for R, G, B; eta = 1.3 for both skins.
JENSEN_MEASURED = {
    "JENSEN_SKIN1": {"sigma_s_prime": (0.74, 0.88, 1.01), "sigma_a": (0.032, 0.17, 0.48), "eta": 1.3},
    "JENSEN_SKIN2": {"sigma_s_prime": (1.09, 1.59, 1.79), "sigma_a": (0.013, 0.070, 0.145), "eta": 1.3},
}


def jensen_target(key: str) -> DipoleTarget:
    """The dipole shape of one of :data:`JENSEN_MEASURED`'s skins."""
    m = JENSEN_MEASURED[key]
    return DipoleTarget(m["sigma_s_prime"], m["sigma_a"], m["eta"], name=key.lower())


def fit_jensen(key: str) -> Profile:
    """Refit a Jensen preset (:func:`fit_log_spaced` on :func:`jensen_target`); about 0.3 s.

    The stored :data:`JENSEN_SKIN1` / :data:`JENSEN_SKIN2` are this, rounded to 6 digits (the
    tests refit and compare).
    """
    return fit_log_spaced(jensen_target(key), name=key.lower())


#: ``fit_jensen("JENSEN_SKIN1")``, rounded to 6 significant digits.
JENSEN_SKIN1 = Profile(
    variances_mm2=(0.101116, 0.324403, 1.04076, 3.339, 10.7123, 34.3674),
    weights=(
        (0.0, 0.0324449, 0.246906),
        (0.0859656, 0.318547, 0.500325),
        (0.279073, 0.395391, 0.22693),
        (0.26328, 0.210942, 0.0258389),
        (0.238094, 0.042675, 0.0),
        (0.133587, 0.0, 0.0),
    ),
    name="jensen_skin1",
)

#: ``fit_jensen("JENSEN_SKIN2")``, rounded to 6 significant digits.
JENSEN_SKIN2 = Profile(
    variances_mm2=(0.071125, 0.25335, 0.902445, 3.21455, 11.4504, 40.7867),
    weights=(
        (0.005019, 0.0966856, 0.196706),
        (0.138689, 0.315057, 0.370858),
        (0.238105, 0.276479, 0.279829),
        (0.237341, 0.252989, 0.151791),
        (0.250012, 0.0587895, 0.0),
        (0.130834, 0.0, 0.000815515),
    ),
    name="jensen_skin2",
)

PRESETS = {"DEON": DEON_SKIN, "JENSEN_SKIN1": JENSEN_SKIN1, "JENSEN_SKIN2": JENSEN_SKIN2}

#: Label, one-line description with the source, and the fit error figures (``fit_error`` of the
#: stored profile against its target, errors to 3 and distances to 4 significant digits; the tests
#: recompute them, with this module's quadrature and independently with scipy).  Per
#: channel (R, G, B); see :class:`FitError`.  d'Eon's profile is the published fit itself.
PRESET_INFO = {
    "DEON": {
        "label": "d'Eon & Luebke skin",
        "description": (
            "d'Eon & Luebke's six-Gaussian fit of a three-layer skin model "
            "(GPU Gems 3 ch. 14, 2007); the default"
        ),
        "target": None,
        "fit_error": None,
    },
    "JENSEN_SKIN1": {
        "label": "Jensen skin 1",
        "description": (
            "Dipole of Jensen et al. 2001's measured Skin1 (sigma_s' 0.74/0.88/1.01, "
            "sigma_a 0.032/0.17/0.48 per mm, eta 1.3), 6 Gaussians"
        ),
        "target": "dipole",
        "fit_error": {
            "r_max_mm": (20.99, 8.711, 4.505),
            "rel_l2": (0.00556, 0.00469, 0.00706),
            "max_abs_per_mm": (0.00212, 0.00267, 0.00705),
            "max_cdf": (0.00218, 0.00131, 0.00126),
            "mean_distance_mm": (2.979, 1.404, 0.8049),
            "target_mean_distance_mm": (2.979, 1.404, 0.8049),
        },
    },
    "JENSEN_SKIN2": {
        "label": "Jensen skin 2",
        "description": (
            "Dipole of Jensen et al. 2001's measured Skin2 (sigma_s' 1.09/1.59/1.79, "
            "sigma_a 0.013/0.070/0.145 per mm, eta 1.3), 6 Gaussians"
        ),
        "target": "dipole",
        "fit_error": {
            "r_max_mm": (24.21, 9.694, 6.570),
            "rel_l2": (0.00935, 0.00806, 0.00943),
            "max_abs_per_mm": (0.00365, 0.00666, 0.00921),
            "max_cdf": (0.00442, 0.00129, 0.00147),
            "mean_distance_mm": (3.014, 1.378, 0.9805),
            "target_mean_distance_mm": (3.014, 1.378, 0.9805),
        },
    },
}


def preset_target(key: str):
    """The target shape a preset was fitted to (None for d'Eon's published profile)."""
    return jensen_target(key) if key in JENSEN_MEASURED else None


def preset_table() -> list[dict]:
    """One row per preset and channel: the fit error figures recomputed now (a few ms)."""
    rows = []
    for key, profile in PRESETS.items():
        target = preset_target(key)
        err = fit_error(profile, target) if target is not None else None
        means = profile.mean_distance_mm()
        for c, channel in enumerate(CHANNELS):
            row = {
                "preset": key,
                "channel": channel,
                "gaussians": len(profile.variances_mm2),
                "mean_distance_mm": float(means[c]),
            }
            if err is not None:
                row.update(
                    r_max_mm=err.r_max_mm[c],
                    rel_l2=err.rel_l2[c],
                    max_abs_per_mm=err.max_abs_per_mm[c],
                    max_abs_rel=err.max_abs_rel[c],
                    max_cdf=err.max_cdf[c],
                    target_mean_distance_mm=err.target_mean_distance_mm[c],
                )
            rows.append(row)
    return rows


def _format_table(rows: list[dict]) -> str:
    cols = [
        ("preset", "preset", "{}"),
        ("channel", "ch", "{}"),
        ("r_max_mm", "r_max mm", "{:.2f}"),
        ("rel_l2", "rel L2", "{:.4f}"),
        ("max_abs_per_mm", "max abs /mm", "{:.2e}"),
        ("max_abs_rel", "max abs / peak", "{:.4f}"),
        ("max_cdf", "max CDF", "{:.4f}"),
        ("mean_distance_mm", "mean fit mm", "{:.4f}"),
        ("target_mean_distance_mm", "mean target mm", "{:.4f}"),
    ]
    lines = ["| " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[k]) if k in row else "-" for k, _, fmt in cols) + " |")
    return "\n".join(lines)


def _main() -> None:  # pragma: no cover - exercised by hand: python -m skin_shading.core.profile
    import time

    print("Presets: fit errors of the energy per ring 2 pi r R(r) over [0, r_max]")
    print("(r_max encloses 99.9 % of the target's energy)\n")
    print(_format_table(preset_table()))
    print("\nBurley profiles (convention 'blender', albedo 0.8): fit errors and fit time\n")
    rows = []
    radii = ((1.0, 1.0, 1.0), (1.0, 0.2, 0.1), (1.12, 0.26, 0.17), (3.67, 1.37, 0.68), (1.0, 0.1, 0.01))
    for radius in radii:
        times = []
        for _ in range(200):
            t0 = time.perf_counter()
            fit = burley_fit(radius)
            times.append(time.perf_counter() - t0)
        err = fit.error()
        for c, channel in enumerate(CHANNELS):
            rows.append(
                {
                    "preset": f"radius {radius} mm" if c == 0 else "",
                    "channel": channel,
                    "r_max_mm": err.r_max_mm[c],
                    "rel_l2": err.rel_l2[c],
                    "max_abs_per_mm": err.max_abs_per_mm[c],
                    "max_abs_rel": err.max_abs_rel[c],
                    "max_cdf": err.max_cdf[c],
                    "mean_distance_mm": err.mean_distance_mm[c],
                    "target_mean_distance_mm": err.target_mean_distance_mm[c],
                }
            )
        times.sort()
        median, low, high = (1e3 * times[len(times) // 2], 1e3 * times[0], 1e3 * times[-1])
        print(f"radius {radius}: burley_fit median {median:.2f} ms, min {low:.2f} ms, max {high:.2f} ms")
    print()
    print(_format_table(rows))


if __name__ == "__main__":  # pragma: no cover
    _main()
