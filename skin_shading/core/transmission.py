"""Light through thin parts: the transmittance of skin through a slab (no bpy).

The reflectance (the LUT, the normal maps) uses the profile's sum of Gaussians, R(r) = sum_i w_i G(v_i, r)
(``core.profile``).  The light that *crosses* a part d mm thick is another function of the same medium:
its far tail is diffusion's exponential one, which a sum of Gaussians does not have (read at the straight
distance through the slab, the profile gives T(d) = sum_i w_i exp(-d^2 / 2 v_i), ``gaussian_transmittance``:
red 0.015 at 5 mm where Cycles' walk, its radius mapped, gives 0.099; TECHNICAL.md, "Transmission").

**The model** (``transmittance``): diffusion across a slab (Ishimaru; Jensen et al. 2001's boundary
condition), per colour channel.  Light entering the far face starts one mean free path deep (z0 = mfp),
the fluence vanishes at the extrapolated boundaries zb = 2/3 mfp outside both faces (index-matched:
Cycles' walk has no Fresnel at its faces), and the 1-D diffusion equation phi'' = phi / l^2 (l the
diffusion length 1 / sigma_tr) between them gives the share leaving through the near face

    T(d) = sinh((z0 + zb) / l) / sinh((d + 2 zb) / l)      (d, z0, zb, l in mm; clamped to <= 1)

which falls as exp(-d / l) once d >> l.  Written with u = exp(-d / l):

    T = C1 u / (1 - C2 u^2),   C1 = exp((z0 - zb) / l) - exp(-(z0 + 3 zb) / l),   C2 = exp(-4 zb / l).

**Its constants** are Cycles' Random Walk (Skin) at the calibrated radius mapping (docs/cycles.md): for a
base colour A the walk's diffusion length l = q(A) x m and its mean free path p(A) x m, m the profile's
mean scattering distance per channel (``Profile.mean_distance_mm``: the radius mapped so that the walk's
mean exit distance is the profile's).  q and p come from ``evaluation.cycles_calibration`` (Chiang's
albedo fit, Skin's radius remap, the mapping's Monte Carlo exit distance); the shipped constants are
quartic fits over A in [0.5, 0.9] (``TAIL_FITS``: 1/q, C1 and C2, within 1.4 % of the walk's values;
``evaluation.transmission_study.fit_tail`` prints them again).  A is the material's albedo per channel,
clamped to that range (Cycles is calibrated at <= 0.9; below 0.5 the tail is under 1e-3 past 3 mm in any
channel, and 0.5's, slightly longer, is used).  So a white (0.9) part transmits far more than a red
(0.8) one: l = 6.9 m against 2.6 m, as the walk says.  Scatter Scale k scales every length, T_k(d) =
T(d / k), so it stays a live control: u = code^(THICKNESS_CODE_MM / (k l)) for the baked code
(``core.thickness.encode_thickness``).

``transmission`` is the numpy twin of ``node_groups/skin_transmission.py``: one light's
T(d) x E_back x radiance, E_back = saturate((-N.L + wrap) / (1 + wrap)).
"""

from __future__ import annotations

import math

import numpy as np

from .profile import DEON_SKIN, Profile
from .thickness import NO_HIT_MM, THICKNESS_CODE_MM, decode_thickness, encode_thickness

#: Wrap of the back-side irradiance: E = saturate((-N.L + w) / (1 + w)), 1 at N.L = -1, 0 from N.L = w.
DEFAULT_WRAP = 0.3
#: The albedo range the tail's constants are fitted over (per channel; outside it clamped).
TAIL_ALBEDO_MIN = 0.5
TAIL_ALBEDO_MAX = 0.9
#: The albedo the functions assume when none is given (docs/cycles.md's skin-like grey).
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
#: Quartic fits in the clamped albedo A (highest power first) of m / l ("inverse_length"), C1 and C2,
#: least squares in relative error over A = 0.5, 0.525, ..., 0.9 of Cycles' walk at the calibrated
#: radius mapping (200,000 walks an albedo; ``evaluation.transmission_study.fit_tail``).  Largest
#: relative error of the fit: 1.34 %, 1.32 %, 0.45 % (all at A = 0.9 but C2's, at 0.5).
TAIL_FITS = {
    "inverse_length": (-39.4881, 102.918, -100.654, 42.7118, -5.88465),
    "c1": (-31.3049, 83.2166, -83.3268, 35.428, -4.36486),
    "c2": (11.8274, -29.9617, 29.3874, -11.9079, 1.87094),
}
#: The plan's thin-part test: transmission is worth simulating where a light of radiance 1 straight
#: behind would send through at least this share of its light in red (T(d) >= 1/255: one step of an
#: 8-bit display at full exposure; the albedo then multiplies it).
VISIBLE_TRANSMITTANCE = 1.0 / 255.0
#: Kept for callers of the earlier plan: the thickness below which the Gaussian tail showed (mm).
THIN_MM = 4.0
THIN_FRACTION_MM = 3.0


def _albedo(albedo) -> np.ndarray:
    a = np.asarray(DEFAULT_ALBEDO if albedo is None else albedo, dtype=np.float64)
    if a.ndim == 0:
        a = np.repeat(a, 3)
    return np.clip(a, TAIL_ALBEDO_MIN, TAIL_ALBEDO_MAX)


def tail_constants(albedo=None) -> dict:
    """{"inverse_length": m / l, "c1", "c2"} per channel (shape of ``albedo``, (..., 3)) as the group
    evaluates them: the quartic fits at the albedo clamped to [TAIL_ALBEDO_MIN, TAIL_ALBEDO_MAX]."""
    a = _albedo(albedo)
    return {key: np.polyval(np.asarray(coeffs), a) for key, coeffs in TAIL_FITS.items()}


def tail_geometry(albedo=None, profile: Profile = DEON_SKIN, scale: float = 1.0) -> dict:
    """The slab's diffusion geometry the constants stand for, in mm, per channel: {"length": l, "z0":
    the source's depth, "zb": the extrapolation distance} (from C1 and C2 exactly: 4 zb / l = -ln C2,
    C1 = 2 sqrt(C2) sinh((z0 + zb) / l))."""
    k = tail_constants(albedo)
    length = np.asarray(profile.mean_distance_mm()) * float(scale) / k["inverse_length"]
    zb = -np.log(k["c2"]) / 4.0 * length
    a = np.arcsinh(k["c1"] / (2.0 * np.sqrt(k["c2"]))) * length
    return {"length": length, "z0": a - zb, "zb": zb}


def transmittance(thickness_mm, profile: Profile = DEON_SKIN, albedo=None, scale: float = 1.0) -> np.ndarray:
    """T(d) per channel, shape (..., 3), through a slab ``thickness_mm`` thick (mm, >= 0; NO_HIT_MM or
    more: the ray left the mesh, T = 0), for the material's ``albedo`` (per channel, or one number;
    default DEFAULT_ALBEDO) and Scatter Scale ``scale``.  As the group computes it from the baked code."""
    d = np.asarray(thickness_mm, dtype=np.float64)
    return transmittance_from_code(encode_thickness(d), profile, albedo, scale)


def transmittance_from_code(code, profile: Profile = DEON_SKIN, albedo=None, scale: float = 1.0) -> np.ndarray:
    """T per channel from the thickness map's code c = exp(-d / THICKNESS_CODE_MM) (0: no hit), as the
    group reads it: u = c^(THICKNESS_CODE_MM x (m / l) / (m x k)), T = min(C1 u / (1 - C2 u^2), 1)."""
    c = np.clip(np.asarray(code, dtype=np.float64), 0.0, 1.0)[..., None]
    k = tail_constants(albedo)
    exponent = THICKNESS_CODE_MM * k["inverse_length"] / (np.asarray(profile.mean_distance_mm()) * max(float(scale), 1e-3))
    u = c ** exponent
    return np.minimum(k["c1"] * u / (1.0 - k["c2"] * u * u), 1.0)


def gaussian_transmittance(thickness_mm, profile: Profile = DEON_SKIN) -> np.ndarray:
    """The earlier term: the profile read at the straight distance through the slab, T(d) = sum_i w_i
    exp(-d^2 / (2 v_i)), shape (..., 3) (kept for the study's comparison: its tail is Gaussian)."""
    d = np.asarray(thickness_mm, dtype=np.float64)[..., None]
    v = profile.variance_array
    return np.exp(-(d * d) / (2.0 * v)) @ profile.weight_array


def visible_thickness_mm(profile: Profile = DEON_SKIN, albedo=None, scale: float = 1.0,
                         fraction: float = VISIBLE_TRANSMITTANCE) -> float:
    """The largest thickness (mm) whose red T(d) is at least ``fraction`` (bisection on the model; T
    falls with d): thinner parts send a visible share of a back light through."""
    lo, hi = 0.0, NO_HIT_MM
    if transmittance(hi * (1 - 1e-9), profile, albedo, scale)[..., 0] >= fraction:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if transmittance(mid, profile, albedo, scale)[..., 0] >= fraction:
            lo = mid
        else:
            hi = mid
    return lo


def back_irradiance(normal, light_direction, wrap=DEFAULT_WRAP) -> np.ndarray:
    """The far face's irradiance factor saturate((-N.L + wrap) / (1 + wrap)), shape (...,), from the
    near face's normal N (normalised here; a zero vector gives N.L = 0)."""
    n = _normalize(normal)
    l_dir = _normalize(light_direction)
    wrap = np.asarray(wrap, dtype=np.float64)
    return np.clip((wrap - np.sum(n * l_dir, axis=-1)) / (1.0 + wrap), 0.0, 1.0)


def transmission(thickness_mm, normal, light_direction, radiance, *, profile: Profile = DEON_SKIN,
                 wrap=DEFAULT_WRAP, albedo=None, scale: float = 1.0, code=None) -> dict:
    """One light's light through the part, as the Skin Transmission group computes it.

    Returns {"transmission": T x E_back x radiance (..., 3), "transmittance": T (..., 3), "irradiance":
    E_back (...,)}.  T is ``transmittance`` at ``thickness_mm`` (mm), or, given ``code`` (the map's
    filtered code, ``core.thickness.encode_thickness``), ``transmittance_from_code``; ``albedo`` the
    material's (per channel), ``scale`` its Scatter Scale.  The material adds ``transmission`` to the
    diffuse light, which is then multiplied by the albedo."""
    if code is None:
        code = encode_thickness(np.asarray(thickness_mm, dtype=np.float64))
    t = transmittance_from_code(code, profile, albedo, scale)
    e = back_irradiance(normal, light_direction, wrap)
    return {"transmission": t * e[..., None] * np.asarray(radiance, dtype=np.float64), "transmittance": t,
            "irradiance": e}


def thin_parts(stats: dict | None, scale: float = 1.0) -> tuple[bool | None, str]:
    """(whether the baked thickness has parts a back light visibly crosses, a description), from the
    bake's ``thickness_stats`` (keys ``min``, ``median``, ``fraction_below_mm``, ..., all optional).

    Thin: the thinnest texel (``min``) is under ``visible_thickness_mm`` at the most transmissive albedo
    (TAIL_ALBEDO_MAX) and ``scale``: there red T(d) >= VISIBLE_TRANSMITTANCE, so a light of radiance 1
    behind it shows.  Without ``min``: some texels below 3 mm (``fraction_below_3mm`` > 0).  None: the
    statistics say nothing (missing or not numbers)."""
    stats = stats if isinstance(stats, dict) else {}
    visible = visible_thickness_mm(albedo=TAIL_ALBEDO_MAX, scale=scale)
    fraction = _number(stats.get(f"fraction_below_{THIN_FRACTION_MM:g}mm"))
    smallest = _number(stats.get("min"))
    described = []
    if smallest is not None:
        described.append(f"min {smallest:.3g} mm")
    median = _number(stats.get("median"))
    if median is not None:
        described.append(f"median {median:.3g} mm")
    if smallest is not None:
        described.append(f"light shows through up to {visible:.3g} mm")
    elif fraction is not None:
        described.append(f"{100.0 * fraction:.3g} % below {THIN_FRACTION_MM:g} mm")
    text = ", ".join(described)
    if smallest is not None:
        return smallest < visible, text
    if fraction is not None:
        return fraction > 0.0, text
    return None, text


def visible_texel_fraction(stats: dict | None, scale: float = 1.0) -> float | None:
    """The share of texels thinner than the visible thickness (``thin_parts``), from the statistics'
    ``fraction_below_mm`` at the largest threshold not above it (so never more than the truth), or None."""
    table = stats.get("fraction_below_mm") if isinstance(stats, dict) else None
    if not isinstance(table, dict):
        return None
    visible = visible_thickness_mm(albedo=TAIL_ALBEDO_MAX, scale=scale)
    best = None
    for key, value in table.items():
        t, f = _number(key), _number(value)
        if t is not None and f is not None and t <= visible and (best is None or t > best[0]):
            best = (t, f)
    return None if best is None else min(max(best[1], 0.0), 1.0)


def _number(value):
    if isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _normalize(v):
    v = np.asarray(v, dtype=np.float64)
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)
