"""Accuracy of each look against the ground truth, and what the settings cost: numpy only, no bpy.

Pure numpy and the standard library (Blender's Python has no scipy).

The scene: a sphere of radius r (mm) lit by a sun, albedo 1 and light 1, so every look is a
function of N.L on the sphere and of r.  N.L is swept uniformly over [-1, 1]: by Archimedes'
hat-box theorem equal steps of N.L are equal areas of the sphere, so means over the sweep are
area-weighted means over the whole sphere (lit and unlit halves).

Looks (:data:`LOOKS`, :func:`sphere_looks`):

``lambert``                saturate(N.L): texture only, no scattering.
``wrap``                   Algorithm 1 (Green's wrap lighting) as in ``shading.wrap_lighting``:
                           wrap 0.5, scatter width 0.3, scatter colour (0.15, 0, 0), no specular.
``pre_integrated_ring``    Algorithm 2's diffuse: the shipped kind of LUT (256 x 256, ring model,
                           curvature 1/r, r_min = 1 mm) read bilinearly by ``Lut.sample``.
``pre_integrated_sphere``  the same with the sphere-model LUT.
``ground_truth``           ``groundtruth.sphere_reference``: the profile integrated over the sphere.

On a sphere there is no normal-map detail, so per-channel normals play no part here (the smooth
normal is the normal).

Metrics: :func:`rmse` and :func:`max_abs` in linear RGB, and :func:`ciede2000` (Sharma, Wu &
Dalal 2005) after linear Rec.709/sRGB primaries -> CIE XYZ (D65) -> CIELAB with the reference
white RGB (1, 1, 1) scaled to Y = 1 (the radiance of a fully lit white Lambertian surface here;
``white_y`` changes it).

Sweeps: :func:`radius_sweep`, :func:`lut_settings_sweep`, :func:`normal_blur_sweep`,
:func:`curvature_smoothing_sweep`; each returns a list of dict rows (JSON-ready floats).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from skin_shading.core import lut as lut_mod, shading
from skin_shading.core.profile import DEON_SKIN, Profile

from . import groundtruth

__all__ = [
    "LOOKS",
    "ciede2000",
    "ciede2000_lab",
    "curvature_smoothing_sweep",
    "linear_rgb_to_lab",
    "lut_settings_sweep",
    "max_abs",
    "normal_blur_sweep",
    "radius_sweep",
    "rmse",
    "sphere_looks",
    "sweep_ndotl",
]

LOOKS = ("lambert", "wrap", "pre_integrated_ring", "pre_integrated_sphere", "ground_truth")

#: Linear Rec.709 / sRGB primaries, D65 white -> CIE XYZ (IEC 61966-2-1).
RGB_TO_XYZ = np.array(
    [
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ]
)


# ---------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------

#: Tolerance (degrees) of CIEDE2000's hue-branch tests, for rounding at |h1' - h2'| = 180.
_HUE_EPS = 1e-9


def rmse(a, b) -> float:
    """Root mean square difference over all samples and channels (linear RGB)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return float(np.sqrt(np.mean(d * d)))


def max_abs(a, b) -> float:
    """Largest absolute difference over all samples and channels (linear RGB)."""
    return float(np.max(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))))


def linear_rgb_to_lab(rgb, white_y: float = 1.0) -> np.ndarray:
    """CIELAB (..., 3) of linear Rec.709 RGB (..., 3); the reference white is RGB (1, 1, 1) x
    ``white_y`` (D65, Y = ``white_y``).  Negative values are allowed (the cube root is odd)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    # Spelled out, not a BLAS product: BLAS rounds by memory alignment, so equal colours in two arrays
    # could come out a bit apart (and a CIEDE2000 of a frame with itself not exactly 0).
    xyz = sum(rgb[..., k, None] * RGB_TO_XYZ[:, k] for k in range(3))
    white = RGB_TO_XYZ.sum(axis=1) * float(white_y)
    t = xyz / white
    eps = (6.0 / 29.0) ** 3
    f = np.where(t > eps, np.cbrt(t), t / (3.0 * (6.0 / 29.0) ** 2) + 4.0 / 29.0)
    L = 116.0 * f[..., 1] - 16.0
    a = 500.0 * (f[..., 0] - f[..., 1])
    b = 200.0 * (f[..., 1] - f[..., 2])
    return np.stack([L, a, b], axis=-1)


def ciede2000_lab(lab1, lab2, kL: float = 1.0, kC: float = 1.0, kH: float = 1.0) -> np.ndarray:
    """CIEDE2000 colour difference of CIELAB arrays (..., 3), after Sharma, Wu & Dalal (2005),
    "The CIEDE2000 color-difference formula: implementation notes, supplementary test data, and
    mathematical observations", Color Res. Appl. 30(1).  Returns (...)."""
    lab1 = np.asarray(lab1, dtype=np.float64)
    lab2 = np.asarray(lab2, dtype=np.float64)
    L1, a1, b1 = lab1[..., 0], lab1[..., 1], lab1[..., 2]
    L2, a2, b2 = lab2[..., 0], lab2[..., 1], lab2[..., 2]
    c1 = np.hypot(a1, b1)
    c2 = np.hypot(a2, b2)
    cbar7 = ((c1 + c2) * 0.5) ** 7
    g = 0.5 * (1.0 - np.sqrt(cbar7 / (cbar7 + 25.0**7)))
    a1p, a2p = (1.0 + g) * a1, (1.0 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    # Hue angles in degrees in [0, 360), 0 where a' = b = 0 (eq. 4 of the paper).  Pairs 10 and 14
    # of the paper's test data have |h1' - h2'| = 180 exactly, where the formula branches; the
    # paper takes the <= 180 branch, so the comparisons allow for rounding (_HUE_EPS degrees).
    h1p = np.where((a1p == 0) & (b1 == 0), 0.0, np.mod(np.degrees(np.arctan2(b1, a1p)), 360.0))
    h2p = np.where((a2p == 0) & (b2 == 0), 0.0, np.mod(np.degrees(np.arctan2(b2, a2p)), 360.0))
    dLp = L2 - L1
    dCp = c2p - c1p
    prod = c1p * c2p
    dh = h2p - h1p
    dhp = np.where(prod == 0, 0.0, np.where(dh > 180.0 + _HUE_EPS, dh - 360.0, np.where(dh < -180.0 - _HUE_EPS, dh + 360.0, dh)))
    dHp = 2.0 * np.sqrt(prod) * np.sin(np.radians(dhp) * 0.5)
    Lbp = (L1 + L2) * 0.5
    Cbp = (c1p + c2p) * 0.5
    hsum = h1p + h2p
    hbp = np.where(
        prod == 0,
        hsum,
        np.where(np.abs(h1p - h2p) <= 180.0 + _HUE_EPS, hsum * 0.5,
                 np.where(hsum < 360.0, (hsum + 360.0) * 0.5, (hsum - 360.0) * 0.5)),
    )
    hb = np.radians(hbp)
    deg = np.pi / 180.0
    T = (1.0 - 0.17 * np.cos(hb - 30 * deg) + 0.24 * np.cos(2 * hb) + 0.32 * np.cos(3 * hb + 6 * deg)
         - 0.20 * np.cos(4 * hb - 63 * deg))
    dtheta = 30 * deg * np.exp(-((hbp - 275.0) / 25.0) ** 2)
    cbp7 = Cbp**7
    rc = 2.0 * np.sqrt(cbp7 / (cbp7 + 25.0**7))
    lm = (Lbp - 50.0) ** 2
    sl = 1.0 + 0.015 * lm / np.sqrt(20.0 + lm)
    sc = 1.0 + 0.045 * Cbp
    sh = 1.0 + 0.015 * Cbp * T
    rt = -np.sin(2.0 * dtheta) * rc
    tl, tc, th = dLp / (kL * sl), dCp / (kC * sc), dHp / (kH * sh)
    return np.sqrt(np.maximum(tl * tl + tc * tc + th * th + rt * tc * th, 0.0))


def ciede2000(rgb_a, rgb_b, white_y: float = 1.0) -> np.ndarray:
    """CIEDE2000 between two linear-RGB arrays (..., 3) (see :func:`linear_rgb_to_lab`); (...)."""
    return ciede2000_lab(linear_rgb_to_lab(rgb_a, white_y), linear_rgb_to_lab(rgb_b, white_y))


# ---------------------------------------------------------------------------------------------
# looks on a sphere
# ---------------------------------------------------------------------------------------------

def sweep_ndotl(n_samples: int = 513) -> np.ndarray:
    """The lit-to-dark sweep: N.L from 1 to -1, ``n_samples`` equal steps (equal areas)."""
    return np.linspace(1.0, -1.0, int(n_samples))


@functools.lru_cache(maxsize=8)
def _lut(model: str, size: int = 256, panels: int = 32) -> lut_mod.Lut:
    return lut_mod.generate(size, size, model=model, panels=panels)


def _look(name, ndotl, radius_mm, profile):
    mu = np.asarray(ndotl, dtype=np.float64)
    if name == "lambert":
        return np.repeat(np.maximum(mu, 0.0)[:, None], 3, axis=1)
    if name == "wrap":
        normal = np.stack([np.sqrt(np.maximum(1.0 - mu * mu, 0.0)), np.zeros_like(mu), mu], axis=1)
        light = np.array([0.0, 0.0, 1.0])
        r = shading.wrap_lighting(normal, light, light, albedo=(1.0, 1.0, 1.0), wrap=0.5, scatter_width=0.3,
                                  scatter_color=(0.15, 0.0, 0.0), specular_color=(0.0, 0.0, 0.0))
        return r["final"]
    if name in ("pre_integrated_ring", "pre_integrated_sphere"):
        table = _lut(name.rsplit("_", 1)[1])
        return table.sample(mu, np.full_like(mu, 1.0 / radius_mm))
    if name == "ground_truth":
        return groundtruth.sphere_reference(mu, radius_mm, profile)
    raise ValueError(f"unknown look {name!r}; looks are {LOOKS}")


def sphere_looks(radius_mm: float, n_samples: int = 513, looks=LOOKS, profile: Profile = DEON_SKIN) -> dict:
    """Each look's radiance (n_samples, 3) on a sphere of radius ``radius_mm`` lit by a sun,
    over N.L = :func:`sweep_ndotl` (1 to -1), albedo 1 and light 1.  Returns {look: array}.
    The LUT looks use 256 x 256 LUTs (ring / sphere model, r_min 1 mm: radii below 1 mm read the
    1 mm row, as the shader does)."""
    mu = sweep_ndotl(n_samples)
    return {name: _look(name, mu, float(radius_mm), profile) for name in looks}


def radius_sweep(radii_mm=(1, 2, 3, 5, 10, 20, 50, 100), n_samples: int = 513, looks=LOOKS) -> list:
    """Every look against the ground truth on spheres of each radius.

    Rows: ``radius_mm``, ``look``, ``rmse``, ``max_abs`` (linear RGB), ``max_8bit`` (max_abs x
    255), ``de00_mean`` and ``de00_max`` (CIEDE2000 over the sweep)."""
    rows = []
    for r in radii_mm:
        result = sphere_looks(r, n_samples, tuple(dict.fromkeys(tuple(looks) + ("ground_truth",))))
        ref = result["ground_truth"]
        for name in looks:
            got = result[name]
            de = ciede2000(got, ref)
            rows.append({
                "radius_mm": float(r),
                "look": name,
                "rmse": rmse(got, ref),
                "max_abs": max_abs(got, ref),
                "max_8bit": 255.0 * max_abs(got, ref),
                "de00_mean": float(de.mean()),
                "de00_max": float(de.max()),
            })
    return rows


# ---------------------------------------------------------------------------------------------
# LUT settings
# ---------------------------------------------------------------------------------------------

def lut_settings_sweep(resolutions=(32, 64, 128, 256, 512, 1024), panels=(4, 8, 16, 32), model: str = "ring",
                       n_points: int = 20000, repeats: int = 3, seed: int = 0) -> list:
    """LUT resolution x quadrature panels: generation time and error as the shader sees it.

    For each square ``resolution`` and ``panels`` (ring model's panels per Gaussian; the sphere
    model has no such setting and ignores it): ``ms`` (median of ``repeats`` runs of
    ``lut.generate``), ``max_error``/``rms_error`` of ``Lut.sample`` (bilinear, float32 texels)
    against the exact ``lut.pre_integrated`` at ``n_points`` random (N.L, curvature) points,
    N.L uniform in [-1, 1] and curvature uniform in [0, 1/r_min] = [0, 1] 1/mm (so it includes
    interpolation error), ``max_8bit`` (max_error x 255), and ``texel_error``: the largest
    difference of the texels from a 64-panel LUT of the same size (quadrature error alone).
    """
    rng = np.random.default_rng(seed)
    mu = rng.uniform(-1.0, 1.0, n_points)
    curv = rng.uniform(0.0, 1.0, n_points)
    with np.errstate(divide="ignore"):
        radius = np.where(curv > 0, 1.0 / np.where(curv > 0, curv, 1.0), np.inf)
    exact = lut_mod.pre_integrated(mu, radius, model=model)
    rows = []
    for res in resolutions:
        converged = lut_mod.generate(res, res, model=model, panels=64).data
        for p in panels:
            times = []
            for _ in range(max(1, int(repeats))):
                t0 = time.perf_counter()
                table = lut_mod.generate(res, res, model=model, panels=p)
                times.append(time.perf_counter() - t0)
            err = table.sample(mu, curv) - exact
            rows.append({
                "resolution": int(res),
                "panels": int(p),
                "model": model,
                "ms": 1000.0 * float(np.median(times)),
                "max_error": float(np.abs(err).max()),
                "rms_error": float(np.sqrt(np.mean(err * err))),
                "max_8bit": 255.0 * float(np.abs(err).max()),
                "texel_error": float(np.abs(table.data.astype(np.float64) - converged).max()),
            })
    return rows


# ---------------------------------------------------------------------------------------------
# per-channel normal blur: width factor vs diffusion over a bumpy plane
# ---------------------------------------------------------------------------------------------

def _bumpy_normals(size, mm_per_texel, seed):
    """A periodic height field (pores ~0.3 mm and wrinkles ~3 mm, RMS slope ~0.35) and its
    exact (spectral) unit normals, (size, size, 3)."""
    rng = np.random.default_rng(seed)
    k = np.fft.fftfreq(size, d=mm_per_texel)  # cycles per mm
    kx, ky = np.meshgrid(k, k, indexing="xy")
    kk = np.hypot(kx, ky)
    spectrum = np.exp(-((kk - 1.0 / 0.3) ** 2) / (2 * 0.8**2)) + 6.0 * np.exp(-((kk - 1.0 / 3.0) ** 2) / (2 * 0.1**2))
    spectrum[0, 0] = 0.0
    phase = rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))
    hf = spectrum * phase
    dx = np.real(np.fft.ifft2(hf * (2j * np.pi * kx)))
    dy = np.real(np.fft.ifft2(hf * (2j * np.pi * ky)))
    slope = np.sqrt(np.mean(dx * dx + dy * dy))
    dx, dy = dx * (0.35 / slope), dy * (0.35 / slope)
    n = np.stack([-dx, -dy, np.ones_like(dx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True), kx, ky


def normal_blur_sweep(factors=(0.0, 0.5, 1.0, 2.0), size: int = 192, mm_per_texel: float = 0.1,
                      light_elevations_deg=(60.0, 30.0, 10.0, 0.0), profile: Profile = DEON_SKIN,
                      seed: int = 1, repeats: int = 2) -> list:
    """Per-channel softened normals against diffusion over a bumpy flat patch of skin.

    Experiment: a periodic bumpy height field (:func:`_bumpy_normals`, ``size``^2 texels of
    ``mm_per_texel``) lit by a sun at each elevation above the mean plane.  Ground truth: the
    irradiance saturate(N.L) of the detailed normals convolved with the full 2-D profile over the
    plane (per channel, exactly, by FFT: the tile is periodic and each Gaussian's transform is
    closed-form; small-slope surface, distances in the plane).  Approximation: what the
    pre-integrated shader does on a flat surface, saturate(N_c.L) with N_c the
    ``normalmap.soften`` normal of channel c, whose blur sigma is the profile's per-channel spread
    x ``factor`` (0: the detailed normal, no blur; 1: the shipped width).  The tile is wrapped
    by a margin before softening so the blur sees no border.

    Rows per factor and light: ``factor``, ``elevation_deg`` (None: all lights together),
    ``rmse_r/g/b`` and ``max_r/g/b`` (linear radiance over the tile's texels), ``rmse`` (all
    channels), ``ms`` (median ``soften`` time of the padded tile, 0 for factor 0).  At grazing
    light the remaining error is the method's, not the width's: saturate() of a blurred normal is
    not the blur of saturate() (a half-lit bumpy patch is dark in the approximation).
    """
    from skin_shading.core import normalmap

    normals, kx, ky = _bumpy_normals(size, mm_per_texel, seed)
    k2 = (2 * np.pi) ** 2 * (kx * kx + ky * ky)  # |omega|^2 in rad^2 / mm^2
    var, rgb = profile.variance_array, profile.weight_array
    transfer = np.einsum("gyx,gc->cyx", np.exp(-0.5 * var[:, None, None] * k2[None]), rgb)  # (3, H, W)
    lights = []
    for elev in light_elevations_deg:
        e = math.radians(elev)
        lights.append(np.array([math.cos(e), 0.0, math.sin(e)]))
    truth = []
    for L in lights:
        irr = np.maximum(normals @ L, 0.0)
        F = np.fft.fft2(irr)
        truth.append(np.stack([np.real(np.fft.ifft2(F * transfer[c])) for c in range(3)], axis=-1))
    spread_texels = float(profile.per_axis_sigma_mm().max()) / mm_per_texel
    margin = int(math.ceil(4.0 * spread_texels * max(max(factors), 0.0))) + 2
    padded = np.pad(normals, ((margin, margin), (margin, margin), (0, 0)), mode="wrap")
    pixels = (padded * 0.5 + 0.5).astype(np.float32)
    island = np.zeros(padded.shape[:2], dtype=np.int32)
    inner = (slice(margin, margin + size), slice(margin, margin + size))
    rows = []
    for factor in factors:
        times = []
        if factor <= 0:
            soft = [normals] * 3
            times = [0.0]
        else:
            for _ in range(max(1, int(repeats))):
                t0 = time.perf_counter()
                maps = normalmap.soften(pixels, island, mm_per_texel / factor, profile, fill_gutters=False)
                times.append(time.perf_counter() - t0)
            soft = []
            for c in "RGB":
                n = maps[c][inner].astype(np.float64) * 2.0 - 1.0
                soft.append(n / np.linalg.norm(n, axis=-1, keepdims=True))
        errs = []
        for L, ref in zip(lights, truth):
            approx = np.stack([np.maximum(soft[c] @ L, 0.0) for c in range(3)], axis=-1)
            errs.append(approx - ref)
        ms = 1000.0 * float(np.median(times))
        for elev, err in list(zip(light_elevations_deg, errs)) + [(None, np.stack(errs))]:
            row = {"factor": float(factor), "elevation_deg": None if elev is None else float(elev), "ms": ms,
                   "rmse": float(np.sqrt(np.mean(err * err)))}
            for c, name in enumerate("rgb"):
                row[f"rmse_{name}"] = float(np.sqrt(np.mean(err[..., c] ** 2)))
                row[f"max_{name}"] = float(np.abs(err[..., c]).max())
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
# curvature smoothing: noise against bias on a torus
# ---------------------------------------------------------------------------------------------

def curvature_smoothing_sweep(iterations=(0, 1, 2, 4, 8, 16, 32, 64), noise_fraction: float = 0.02,
                              R_mm: float = 20.0, a_mm: float = 6.0, n_major: int = 192, n_minor: int = 96,
                              seed: int = 0, repeats: int = 3) -> list:
    """Curvature smoothing iterations: error of the baked curvature and its cost.

    Experiment: a torus (major radius ``R_mm``, tube ``a_mm``; its mean curvature
    (R + 2a cos v) / (2a (R + a cos v)) varies from 1/9.3 to 1/22 1/mm around the tube, like skin
    from a cheek to a nose wing) whose vertices are displaced along the normal by Gaussian noise of
    ``noise_fraction`` x the mean edge length (scan noise), and the same torus without noise.
    ``curvature.vertex_curvature`` with each number of smoothing iterations is compared with the
    exact curvature of the noiseless torus: smoothing removes the noise but also blurs the real
    variation, so the error has a minimum.  Also reported is the error that reaches the shader:
    the largest change of the pre-integrated diffuse (ring LUT, over N.L) caused by the curvature
    error, in 8-bit levels, at the worst vertex.

    Rows per iteration count: ``iterations``, ``rms_error`` / ``max_error`` (1/mm, noisy mesh),
    ``rms_rel`` (relative), ``clean_rms_error`` (noiseless mesh: the bias alone), ``ms`` (median,
    noisy mesh), ``shading_8bit`` (worst diffuse change, 8-bit levels).
    """
    from skin_shading.core import curvature
    from . import meshgen

    v, f = meshgen.torus(R_mm, a_mm, n_major, n_minor)
    vv = np.tile(2.0 * np.pi * np.arange(n_minor) / n_minor, n_major)
    uu = np.repeat(2.0 * np.pi * np.arange(n_major) / n_major, n_minor)
    exact = (R_mm + 2 * a_mm * np.cos(vv)) / (2 * a_mm * (R_mm + a_mm * np.cos(vv)))
    normal = np.stack([np.cos(vv) * np.cos(uu), np.cos(vv) * np.sin(uu), np.sin(vv)], axis=1)
    edges = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    rng = np.random.default_rng(seed)
    noisy = v + normal * (noise_fraction * edges.mean() * rng.standard_normal(len(v)))[:, None]
    table = _lut("ring")
    mu = np.linspace(-1.0, 1.0, 65)
    rows = []
    for it in iterations:
        times = []
        for _ in range(max(1, int(repeats))):
            t0 = time.perf_counter()
            h = curvature.vertex_curvature(noisy, f, int(it))
            times.append(time.perf_counter() - t0)
        clean = curvature.vertex_curvature(v, f, int(it))
        err = h - exact
        worst = int(np.argmax(np.abs(err)))
        d_true = table.sample(mu, np.full_like(mu, exact[worst]))
        d_est = table.sample(mu, np.full_like(mu, h[worst]))
        rows.append({
            "iterations": int(it),
            "rms_error": float(np.sqrt(np.mean(err * err))),
            "max_error": float(np.abs(err).max()),
            "rms_rel": float(np.sqrt(np.mean((err / exact) ** 2))),
            "clean_rms_error": float(np.sqrt(np.mean((clean - exact) ** 2))),
            "ms": 1000.0 * float(np.median(times)),
            "shading_8bit": 255.0 * float(np.abs(d_est - d_true).max()),
        })
    return rows
