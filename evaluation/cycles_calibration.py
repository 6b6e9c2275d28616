"""Cycles' Random Walk (Skin) against Lambert and the sphere ground truth: what the gap is made of.

Run ``python -m evaluation.cycles_calibration [--quick]``: it prints markdown tables
(``docs/cycles.md`` holds a full run and its conclusions).

The scene: a UV sphere of radius 1 Blender unit (= ``radius_mm``), shaded smooth, seen by an
orthographic camera along +Y, lit by a sun of angle 0 and strength pi (radiance 1 from a white
Lambertian surface facing it), a black world, Cycles on the CPU with a film filter of 0.01 px (each
sample at the pixel centre), no adaptive sampling, no denoising, no clamping, written as a 32-bit
linear EXR.  Each pixel's normal comes from a second, 1-sample frame of an Emission shader showing
the interpolated shading normal, so N.L and N.V are those Cycles shades with, not those of an
ideal sphere.

What Cycles 5.0 does (the kernel sources ship in the wheel, ``cycles/source/kernel``; 4.2 is the
same except that it renders any channel whose radius is under a quarter of the pixel footprint as
plain diffuse, which at 48 x 48 is every channel of the r = 100 mm sphere):

* ``svm/closure.h``: the Principled BSDF's subsurface closure gets albedo = Base Color (clamped to
  1), radius = Radius x Scale, for "Random Walk (Skin)" the IOR of the *Subsurface IOR* input and a
  fixed GGX roughness 1, for "Random Walk" the IOR after the Specular IOR Level adjustment (1.0 at
  level 0, clamped to 1.01) and roughness^2.  At Specular IOR Level 0 there is no specular lobe and
  no layering weight: nothing but the walk.
* ``closure/bssrdf.h``, radius: "Random Walk" uses mean free path d = R / (4 pi); "Skin" uses
  d = R sqrt(3 (1 - a')), a' from a 12-step bisection of a dipole reflectance formula at the IOR
  (so d / R has a floor of 0.027 and drops to 0.0017 for Base Color >= 0.995).
* ``integrator/subsurface_random_walk.h``: the single-scattering albedo is Chiang et al.'s (2016)
  fit of the Base Color, clamped to 0.999999 (it reaches that at Base Color ~0.915), isotropic for
  anisotropy 0; at most ``BSSRDF_MAX_BOUNCES`` = 256 flights, a walk still inside then is dropped.
* ``integrator/subsurface.h``: the walk starts at the camera ray's hit point; its first direction
  is the *camera* direction refracted through the rough interface (Skin: half of the walks instead
  start cosine-distributed); where it leaves the surface a plain diffuse BSDF takes the light.  No
  Fresnel weight at entry or exit, no internal reflection.

So a pixel is r(N.V) x N.L x irradiance / pi, where r is the walk's directional albedo for the
entry direction the *view* sets, and the light side is exactly Lambertian.  :func:`directional_albedo`
reproduces r with a numpy walk in a half-space (the same entry sampling, albedo fit, 256-flight cap);
without the cap it matches Chandrasekhar's exact plane albedo 1 - H(mu) sqrt(1 - w) of an
index-matched isotropic half-space (:func:`plane_albedo_exact`), which is how the walker is checked.
:func:`mean_exit_distance` gives the same walk's mean exit distance per unit Radius, the radius
mapping (0.52 at base colour 0.3, 0.17 at 0.8, 0.005 at 1).

Public API: :class:`Setup`, :data:`SHIPPED`, :func:`recommended`, the numpy model
(:func:`chiang_albedo`, :func:`mean_free_path_factor`, :func:`diffusion_length_factor`,
:func:`h_function`, :func:`plane_albedo_exact`, :func:`walk_weights`, :func:`walk_exits`,
:func:`entry_cosines`, :func:`directional_albedo`, :func:`spherical_albedo`, :func:`base_color_for`,
:func:`mean_exit_distance`, :func:`radius_factor_for`, :func:`model_ratio`), the shipped radius mapping
(:func:`skin_alpha_root`, :func:`exit_distance_fit`, :func:`radius_knots`: ``--radius-knots`` prints the knots
of node_groups/skin_material.py), the Blender side
(:class:`SphereScene`, :func:`subsurface_material`, :func:`diffuse_material`, :func:`validate_scene`,
:func:`measure`, :func:`frame_stats`) and the studies :func:`setup_sweep`, :func:`angular_study`,
:func:`radius_study`, :func:`per_radius_gap`, :func:`albedo_table`, :func:`walker_check`, :func:`main`.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import platform
import time
from dataclasses import dataclass, replace

import numpy as np

from skin_shading.core.profile import DEON_SKIN, Profile

from . import groundtruth

#: Cycles' ``BSSRDF_MAX_BOUNCES`` (kernel/types.h, 4.2-5.0): flights a walk may take.
MAX_BOUNCES = 256
#: Cycles' clamp of the single-scattering albedo.
ALPHA_MAX = 0.999999
#: Light directions, as the sun's Euler rotation in degrees; its +Z axis points at the sun.
#: The camera looks along +Y, so "front" is a light at the camera (N.L = N.V), "side" the report's
#: light (60 degrees from the view, in the horizontal plane), "top" 60 degrees above the view.
LIGHTS = {"side": (90.0, 0.0, 60.0), "front": (90.0, 0.0, 0.0), "top": (30.0, 0.0, 0.0)}
#: N.V bins of the angular tables (limb to centre).
NV_EDGES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
#: Seed pairs: Cycles' seed is XORed into each pixel's hash, and seeds differing in a few low bits
#: (1 and 2, 5 and 6, 0 and 3, 1 and 17) gave noise correlated by 0.18-0.33, which makes a seed pair
#: under-estimate the noise; these measured |correlation| < 0.04 (the statistical floor).
SEEDS = (1000, 31337)
SEEDS_RADIUS = (4242, 271828)
#: Pixels with N.L above this enter the ratio pixel / (albedo x N.L) (below it the division is noisy).
LIT_NDOTL = 0.2


# ---------------------------------------------------------------------------------------------
# the set-up
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Setup:
    """One Principled BSDF set-up (grey base colour, Subsurface Weight 1).

    ``target``: the albedo the frame is compared with (``albedo x Lambert`` or ``albedo x
    ground truth``); None means the base colour itself.  ``radius_factor`` multiplies the
    profile's mean scattering distance per channel (a number or an RGB triple).
    """

    label: str
    method: str = "RANDOM_WALK_SKIN"
    base_color: float = 1.0
    target: float | None = None
    subsurface_ior: float = 1.4
    anisotropy: float = 0.0
    roughness: float = 1.0
    radius_factor: float | tuple = 1.0
    specular_ior_level: float = 0.0

    @property
    def albedo(self) -> float:
        """The albedo a frame of this set-up is compared with."""
        return self.base_color if self.target is None else self.target

    @property
    def entry_ior(self) -> float:
        """The IOR the walk's refractive entry uses (clamped as Cycles clamps it)."""
        if self.method == "RANDOM_WALK_SKIN":
            ior = self.subsurface_ior
        else:  # the Principled IOR (1.4 here) after the Specular IOR Level adjustment
            f0 = ((1.4 - 1.0) / (1.4 + 1.0)) ** 2 * 2.0 * self.specular_ior_level
            ior = (1.0 + math.sqrt(f0)) / (1.0 - math.sqrt(f0)) if f0 < 1 else 3.8
        return min(max(ior, 1.01), 3.8)

    @property
    def entry_alpha(self) -> float:
        """GGX alpha of the refractive entry: 1 for Skin, roughness^2 for Random Walk."""
        return 1.0 if self.method == "RANDOM_WALK_SKIN" else max(self.roughness**2, 1e-4)

    @property
    def modelled(self) -> bool:
        """Whether the half-space walk model applies (isotropic walk, no specular lobe)."""
        return self.anisotropy == 0.0 and self.specular_ior_level == 0.0


#: The "Skin Cycles" node as shipped before MATERIAL version 5 (base colour = albedo unclamped, radius
#: unmapped), as the report rendered it: Random Walk (Skin), white, Subsurface IOR 1.4 (the socket's
#: default), roughness 1, Specular IOR Level 0 (Specular Intensity 0).  The tables' "shipped" rows are this
#: set-up; the node now ships ``recommended(mapped=True)`` (docs/cycles.md, "What the product ships").  Its
#: base colour is also the default of the model's functions that take one (Skin at IOR 1.4).
SHIPPED = Setup("shipped: Skin, base 1.0")

#: Largest base colour worth giving the walk: above ~0.915 Cycles' albedo fit saturates (w = 0.999999),
#: the walks then outlive the 256-flight cap and Skin's radius remap collapses.
MAX_BASE_COLOR = 0.9


def recommended(mapped: bool = False) -> Setup:
    """The recommended set-up: the shipped one with the base colour clamped to :data:`MAX_BASE_COLOR`
    (compared with that albedo).  At 0.9 Cycles' albedo fit and the 256-flight cap nearly cancel
    (walk albedo 0.902) and the walk's view dependence is at its smallest.  ``mapped``: the radius
    also multiplied by :func:`radius_factor_for` (the walk's mean exit distance = the profile's)."""
    setup = Setup(f"recommended: Skin, base {MAX_BASE_COLOR:g}", base_color=MAX_BASE_COLOR)
    if not mapped:
        return setup
    factor = radius_factor_for(setup)
    return replace(setup, label=f"{setup.label}, radius x {factor:.1f}", radius_factor=round(factor, 2))


# ---------------------------------------------------------------------------------------------
# the numpy model of Cycles' walk
# ---------------------------------------------------------------------------------------------

def chiang_albedo(base_color, anisotropy: float = 0.0):
    """Cycles' single-scattering albedo for a Base Color (``subsurface_random_walk_remap``)."""
    a = np.asarray(base_color, dtype=np.float64)
    g = float(anisotropy)
    g2, g3, g4, g5, g6, g7 = g**2, g**3, g**4, g**5, g**6, g**7
    ca = (1.8260523782 - 1.28451056436 * g - 1.79904629312 * g2 + 9.19393289202 * g3 - 22.8215585862 * g4
          + 32.0234874259 * g5 - 23.6264803333 * g6 + 7.21067002658 * g7)
    cb = 4.98511194385 + 0.127355959438 * math.exp(
        31.1491581433 * g - 201.847017512 * g2 + 841.576016723 * g3 - 2018.09288505 * g4 + 2731.71560286 * g5
        - 1935.41424244 * g6 + 559.009054474 * g7)
    cc = (1.09686102424 - 0.394704063468 * g + 1.05258115941 * g2 - 8.83963712726 * g3 + 28.8643230661 * g4
          - 46.8802913581 * g5 + 38.5402837518 * g6 - 12.7181042538 * g7)
    cd = (0.496310210422 + 0.360146581622 * g - 2.15139309747 * g2 + 17.8896899217 * g3 - 55.2984010333 * g4
          + 82.065982243 * g5 - 58.5106008578 * g6 + 15.8478295021 * g7)
    ce = 4.23190299701 + 0.00310603949088 * math.exp(
        76.7316253952 * g - 594.356773233 * g2 + 2448.8834203 * g3 - 5576.68528998 * g4 + 7116.60171912 * g5
        - 4763.54467887 * g6 + 1303.5318055 * g7)
    cf = (2.40602999408 - 2.51814844609 * g + 9.18494908356 * g2 - 79.2191708682 * g3 + 259.082868209 * g4
          - 403.613804597 * g5 + 302.85712436 * g6 - 87.4370473567 * g7)
    blend = a**0.25
    alpha = (1 - blend) * ca * np.arctan(cb * a) ** cc + blend * cd * np.arctan(ce * a) ** cf
    return np.clip(alpha, 0.0, ALPHA_MAX)


def _skin_alpha_prime(base: float, ior: float) -> float:
    """``bssrdf_dipole_compute_alpha_prime``: 12 bisection steps on Jensen's dipole reflectance."""
    inv = 1.0 / ior
    fdr = inv * (-1.440 * inv + 0.710) + 0.668 + 0.0636 * ior
    fourthird = 4.0 / 3.0 * (1.0 + fdr) / (1.0 - fdr)
    if base < 1e-4:
        return 0.0
    if base >= 0.995:
        return ALPHA_MAX
    lo, hi, mid = 0.0, 1.0, 0.5
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        s = math.sqrt(3.0 * (1.0 - mid))
        if 0.5 * mid * (1.0 + math.exp(-fourthird * s)) * math.exp(-s) < base:
            lo = mid
        else:
            hi = mid
    return mid


def mean_free_path_factor(setup: Setup, base_color: float | None = None) -> float:
    """The walk's mean free path / the Radius input (``bssrdf_setup_radius``), for the set-up's
    method, Subsurface IOR and base colour."""
    base = setup.base_color if base_color is None else base_color
    if setup.method != "RANDOM_WALK_SKIN":
        return 0.25 / math.pi
    ior = min(max(setup.subsurface_ior, 1.01), 3.8)
    return math.sqrt(3.0 * (1.0 - _skin_alpha_prime(min(base, 1.0), ior)))


def diffusion_length_factor(setup: Setup, base_color: float | None = None) -> float:
    """The walk's diffusion length 1 / sigma_tr = d / sqrt(3 (1 - w)) over the Radius input."""
    base = setup.base_color if base_color is None else base_color
    w = float(chiang_albedo(min(base, 1.0), setup.anisotropy))
    return mean_free_path_factor(setup, base) / math.sqrt(3.0 * (1.0 - w))


def h_function(mu, w: float, order: int = 64, iterations: int = 600):
    """Chandrasekhar's H-function of isotropic scattering with single-scattering albedo ``w`` < 1,
    from 1/H(mu) = sqrt(1 - w) + (w / 2) int_0^1 mu' H(mu') / (mu + mu') dmu' (Gauss-Legendre)."""
    x, wt = np.polynomial.legendre.leggauss(order)
    x, wt = 0.5 * (x + 1.0), 0.5 * wt
    root = math.sqrt(1.0 - w)
    h = np.ones(order)
    kernel = wt * x / (x[:, None] + x[None, :])
    for _ in range(iterations):
        h = 1.0 / (root + 0.5 * w * kernel @ h)
    mu = np.atleast_1d(np.asarray(mu, dtype=np.float64))
    return 1.0 / (root + 0.5 * w * (wt * x * h / (mu[:, None] + x[None, :])).sum(axis=1))


def plane_albedo_exact(mu, w: float):
    """Exact directional albedo of an index-matched half-space of isotropic scatterers lit from
    direction cosine ``mu``: 1 - H(mu) sqrt(1 - w) (Chandrasekhar), no bounce limit."""
    return 1.0 - h_function(mu, w) * math.sqrt(1.0 - w)


def _ggx_vndf(wi, alpha, u1, u2):
    """Visible GGX normals for local directions ``wi`` (z = normal), isotropic ``alpha`` (Heitz 2018)."""
    vh = np.stack([alpha * wi[:, 0], alpha * wi[:, 1], wi[:, 2]], axis=1)
    vh /= np.linalg.norm(vh, axis=1, keepdims=True)
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    safe = np.sqrt(np.maximum(lensq, 1e-30))
    tangent = np.stack([-vh[:, 1] / safe, vh[:, 0] / safe, np.zeros_like(lensq)], axis=1)
    t1 = np.where((lensq > 0)[:, None], tangent, np.array([1.0, 0.0, 0.0]))
    t2 = np.cross(vh, t1)
    r, phi = np.sqrt(u1), 2.0 * math.pi * u2
    p1, p2 = r * np.cos(phi), r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    nh = p1[:, None] * t1 + p2[:, None] * t2 + np.sqrt(np.maximum(1.0 - p1 * p1 - p2 * p2, 0.0))[:, None] * vh
    ne = np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 0.0)], axis=1)
    return ne / np.linalg.norm(ne, axis=1, keepdims=True)


def entry_cosines(mu_v, setup: Setup, rng) -> np.ndarray:
    """Cosine (into the surface) of the first flight of walks started by a view at cosine ``mu_v``
    (``subsurface_entry_bounce``); <= 0 where Cycles gives the path up."""
    mu_v = np.asarray(mu_v, dtype=np.float64)
    n = mu_v.size
    wi = np.stack([np.sqrt(np.maximum(1.0 - mu_v**2, 0.0)), np.zeros(n), mu_v], axis=1)
    h = _ggx_vndf(wi, setup.entry_alpha, rng.random(n), rng.random(n))
    neta = 1.0 / setup.entry_ior
    cos_hi = (h * wi).sum(axis=1)
    nk = neta * cos_hi - np.maximum(np.sqrt(np.maximum(1.0 - neta**2 * (1.0 - cos_hi**2), 0.0)), 1e-7)
    mu0 = -(-neta * wi[:, 2] + nk * h[:, 2])
    if setup.method == "RANDOM_WALK_SKIN":  # half of the walks start cosine-distributed
        diffuse = rng.random(n) < 0.5
        mu0 = np.where(diffuse, np.sqrt(rng.random(n)), mu0)
    return mu0


def walk_weights(mu0, w: float, rng, max_bounces: int = MAX_BOUNCES) -> np.ndarray:
    """Analog walks in the half-space z > 0 (unit mean free path, isotropic scattering, weight w per
    scattering), each starting at z = 0 along inward cosine ``mu0``: the weight each carries out, 0
    for walks still inside after ``max_bounces`` flights (as Cycles drops them) and for walks whose
    weight fell below 1e-6 (Cycles' ``VOLUME_THROUGHPUT_EPSILON``)."""
    mu0 = np.asarray(mu0, dtype=np.float64)
    out = np.zeros(mu0.size)
    alive = np.flatnonzero(mu0 > 0)
    z = np.zeros(alive.size)
    mu = mu0[alive]
    weight = np.ones(alive.size)
    for _ in range(int(max_bounces)):
        if alive.size == 0:
            break
        z = z + mu * -np.log1p(-rng.random(alive.size))
        leaving = z <= 0.0
        out[alive[leaving]] = weight[leaving]
        keep = ~leaving
        alive, z, weight = alive[keep], z[keep], weight[keep] * w
        if weight.size and weight[0] < 1e-6:  # all alive walks carry the same weight w^n
            break
        mu = rng.uniform(-1.0, 1.0, alive.size)
    return out


def walk_exits(mu0, w: float, rng, max_bounces: int = MAX_BOUNCES):
    """As :func:`walk_weights`, also returning each walk's lateral exit distance (mean free paths)
    from its entry point (the first flight's azimuth is random)."""
    mu0 = np.asarray(mu0, dtype=np.float64)
    weights, distance = np.zeros(mu0.size), np.zeros(mu0.size)
    alive = np.flatnonzero(mu0 > 0)

    def directions(cos):
        phi = rng.uniform(0.0, 2.0 * math.pi, cos.size)
        sin = np.sqrt(np.maximum(1.0 - cos * cos, 0.0))
        return np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], axis=1)

    d = directions(mu0[alive])
    p = np.zeros((alive.size, 3))
    weight = np.ones(alive.size)
    for _ in range(int(max_bounces)):
        if alive.size == 0:
            break
        p = p + d * -np.log1p(-rng.random(alive.size))[:, None]
        leaving = p[:, 2] <= 0.0
        exit_point = p[leaving] - d[leaving] * (p[leaving, 2] / d[leaving, 2])[:, None]
        weights[alive[leaving]] = weight[leaving]
        distance[alive[leaving]] = np.hypot(exit_point[:, 0], exit_point[:, 1])
        keep = ~leaving
        alive, p, weight = alive[keep], p[keep], weight[keep] * w
        if weight.size and weight[0] < 1e-6:
            break
        d = directions(rng.uniform(-1.0, 1.0, alive.size))
    return weights, distance


def mean_exit_distance(setup: Setup, *, base_color: float | None = None, walks: int = 100000, seed: int = 2,
                       max_bounces: int = MAX_BOUNCES) -> float:
    """The walk's mean exit distance (energy-weighted, the definition of ``Profile.mean_distance_mm``)
    per unit Radius input, on a flat surface, for cosine-weighted views."""
    rng = np.random.default_rng(seed)
    base = setup.base_color if base_color is None else base_color
    w = float(chiang_albedo(min(base, 1.0), setup.anisotropy))
    mu0 = entry_cosines(np.sqrt(rng.random(walks)), setup, rng)
    weights, distance = walk_exits(mu0, w, rng, max_bounces)
    return float((weights * distance).sum() / weights.sum()) * mean_free_path_factor(setup, base)


@functools.lru_cache(maxsize=None)
def radius_factor_for(setup: Setup, *, walks: int = 100000) -> float:
    """The factor on the Radius input that makes the walk's mean exit distance the Radius (so that
    Radius = ``Profile.mean_distance_mm`` means what the profile means): 1 / :func:`mean_exit_distance`."""
    return 1.0 / mean_exit_distance(setup, walks=walks)


# ---------------------------------------------------------------------------------------------
# the shipped radius mapping (node_groups/skin_material.py, CYCLES_RADIUS_KNOTS)
# ---------------------------------------------------------------------------------------------

#: Below this base colour the knots follow Skin's radius remap unquantised (its 12-step bisection moves
#: the mean free path by < 5 % a step there); above it each of the remap's steps is a knot pair.
STAIRCASE_FROM = 0.7
#: Width of a step's ramp between its knot pair (base colour): under an 8-bit texture's 1/255.
STEP_WIDTH = 1e-4


def skin_alpha_root(base: float, ior: float = 1.4) -> float:
    """The exact root a' of the dipole reflectance equation Skin's remap bisects (60 steps instead of
    Cycles' 12): what the remap would give without its quantisation to 1/2048."""
    inv = 1.0 / ior
    fdr = inv * (-1.440 * inv + 0.710) + 0.668 + 0.0636 * ior
    fourthird = 4.0 / 3.0 * (1.0 + fdr) / (1.0 - fdr)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        s = math.sqrt(3.0 * (1.0 - mid))
        if 0.5 * mid * (1.0 + math.exp(-fourthird * s)) * math.exp(-s) < base:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def exit_distance_fit(bases=tuple(round(0.02 * i, 2) for i in range(1, 46)), *, walks: int = 100000,
                      degree: int = 6):
    """The walk's mean exit distance in mean free paths, e(b) = :func:`mean_exit_distance` / d, as a
    polynomial in the base colour fitted to Monte Carlo values at ``bases``: e is smooth in b (it
    depends on b only through Chiang's albedo), unlike d / R, which Skin's remap quantises.
    Returns (polynomial, relative RMS residual)."""
    e = np.array([mean_exit_distance(SHIPPED, base_color=b, walks=walks) / mean_free_path_factor(SHIPPED, b)
                  for b in bases])
    poly = np.polynomial.Polynomial.fit(bases, e, degree)
    return poly, float(np.sqrt(np.mean((poly(np.asarray(bases)) / e - 1.0) ** 2)))


def _remap_steps(lo: float, hi: float) -> list[float]:
    """Base colours in (lo, hi] where Skin's quantised remap (:func:`mean_free_path_factor`) changes."""
    grid = np.linspace(lo, hi, int(round((hi - lo) / 1e-3)) + 1)
    values = [mean_free_path_factor(SHIPPED, float(b)) for b in grid]
    steps = []
    for a, b, va, vb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if va == vb:
            continue
        a, b = float(a), float(b)
        for _ in range(30):  # the step's base colour, to 1e-12
            mid = 0.5 * (a + b)
            a, b = (mid, b) if mean_free_path_factor(SHIPPED, mid) == va else (a, mid)
        steps.append(b)
    return steps


def radius_knots(e_fit=None, *, digits: int = 5) -> list[tuple[float, float]]:
    """(base colour, radius factor) knots of the shipped mapping: linear interpolation between them gives
    1 / (d(b) / R x e(b)), the Radius factor that makes the walk's mean exit distance the Radius.
    Below :data:`STAIRCASE_FROM` every 0.05 with d / R unquantised (:func:`skin_alpha_root`); above it
    both ends of each flat step of Skin's remap (the ramp between them :data:`STEP_WIDTH` wide), up to
    :data:`MAX_BASE_COLOR`."""
    poly = e_fit if e_fit is not None else exit_distance_fit()[0]

    def factor(b, free_path):
        return round(1.0 / (free_path * float(poly(b))), digits)

    knots = []
    for b in np.round(np.arange(0.0, STAIRCASE_FROM - 1e-9, 0.05), 2):
        knots.append((float(b), factor(float(b), math.sqrt(3.0 * (1.0 - skin_alpha_root(float(b)))))))
    edges = [STAIRCASE_FROM] + _remap_steps(STAIRCASE_FROM, MAX_BASE_COLOR) + [MAX_BASE_COLOR + STEP_WIDTH]
    for start, end in zip(edges[:-1], edges[1:]):
        free_path = mean_free_path_factor(SHIPPED, 0.5 * (start + end))
        first = round(start, 6) if start == STAIRCASE_FROM else round(start + 0.5 * STEP_WIDTH, 6)
        last = MAX_BASE_COLOR if end > MAX_BASE_COLOR else round(end - 0.5 * STEP_WIDTH, 6)
        knots += [(first, factor(first, free_path)), (last, factor(last, free_path))]
    return knots


def directional_albedo(mu_v, setup: Setup, *, walks: int = 4000, seed: int = 0,
                       max_bounces: int = MAX_BOUNCES, base_color: float | None = None) -> np.ndarray:
    """The walk's reflectance r(N.V) of ``setup`` on a flat surface (pixel / (N.L x irradiance / pi)),
    ``walks`` walks per entry of ``mu_v``."""
    mu_v = np.atleast_1d(np.asarray(mu_v, dtype=np.float64))
    rng = np.random.default_rng(seed)
    base = setup.base_color if base_color is None else base_color
    w = float(chiang_albedo(min(base, 1.0), setup.anisotropy))
    mus = np.repeat(mu_v, walks)
    weights = walk_weights(entry_cosines(mus, setup, rng), w, rng, max_bounces)
    return weights.reshape(mu_v.size, walks).mean(axis=1)


def spherical_albedo(setup: Setup, *, walks: int = 60000, seed: int = 1, max_bounces: int = MAX_BOUNCES,
                     base_color: float | None = None) -> float:
    """The walk's reflectance averaged over cosine-weighted view directions: the reflected flux per
    incident flux (Cycles' pixel is r(N.V) N.L / pi, so this is the albedo the set-up renders)."""
    rng = np.random.default_rng(seed)
    base = setup.base_color if base_color is None else base_color
    w = float(chiang_albedo(min(base, 1.0), setup.anisotropy))
    mus = np.sqrt(rng.random(walks))
    return float(walk_weights(entry_cosines(mus, setup, rng), w, rng, max_bounces).mean())


@functools.lru_cache(maxsize=None)
def base_color_for(albedo: float, setup: Setup = SHIPPED, *, walks: int = 20000, seed: int = 1) -> float:
    """The base colour (<= :data:`MAX_BASE_COLOR`) whose :func:`spherical_albedo` is ``albedo``
    (bisection, common random numbers); the cap if ``albedo`` is out of reach."""
    lo, hi = 0.0, MAX_BASE_COLOR
    if spherical_albedo(setup, walks=walks, seed=seed, base_color=hi) <= albedo:
        return hi
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if spherical_albedo(setup, walks=walks, seed=seed, base_color=mid) < albedo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


#: N.V nodes at which :func:`model_ratio` evaluates the walk (interpolated in between).
_MU_NODES = np.linspace(0.025, 0.975, 20)


def model_ratio(setup: Setup, ndotv, *, walks: int = 4000, seed: int = 0) -> np.ndarray:
    """Predicted pixel / (albedo x N.L) at each ``ndotv`` for ``setup`` (flat-surface limit)."""
    r = directional_albedo(_MU_NODES, setup, walks=walks, seed=seed)
    return np.interp(np.clip(ndotv, 0.0, 1.0), _MU_NODES, r) / setup.albedo


def entry_directions(normal, view, setup: Setup, rng) -> np.ndarray:
    """First-flight directions (unit, world space) of walks started where a camera ray along ``-view``
    meets a surface of outward ``normal`` (rows): the view refracted through the rough entry, and for
    Skin half of the walks cosine-distributed instead, as :func:`entry_cosines` (which keeps only the
    cosine); the refracted walks keep the view's azimuth, which matters when the first flight is a
    sizeable part of the spread."""
    normal = np.asarray(normal, dtype=np.float64)
    view = np.broadcast_to(np.asarray(view, dtype=np.float64), normal.shape)
    n = normal.shape[0]
    mu_v = np.clip((normal * view).sum(axis=1), 0.0, 1.0)
    tangent = view - mu_v[:, None] * normal
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    fallback = np.cross(normal, helper)
    tangent = np.where(length > 1e-9, tangent / np.maximum(length, 1e-12),
                       fallback / np.linalg.norm(fallback, axis=1, keepdims=True))
    bitangent = np.cross(normal, tangent)
    wi = np.stack([np.sqrt(np.maximum(1.0 - mu_v**2, 0.0)), np.zeros(n), mu_v], axis=1)
    h = _ggx_vndf(wi, setup.entry_alpha, rng.random(n), rng.random(n))
    neta = 1.0 / setup.entry_ior
    cos_hi = (h * wi).sum(axis=1)
    nk = neta * cos_hi - np.maximum(np.sqrt(np.maximum(1.0 - neta**2 * (1.0 - cos_hi**2), 0.0)), 1e-7)
    local = -neta * wi + nk[:, None] * h  # the refracted direction, z along the outward normal
    if setup.method == "RANDOM_WALK_SKIN":
        diffuse = rng.random(n) < 0.5
        mu0, phi = np.sqrt(rng.random(n)), rng.uniform(0.0, 2.0 * math.pi, n)
        sin = np.sqrt(1.0 - mu0**2)
        cosine = np.stack([sin * np.cos(phi), sin * np.sin(phi), -mu0], axis=1)
        local = np.where(diffuse[:, None], cosine, local)
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    return local[:, :1] * tangent + local[:, 1:2] * bitangent + local[:, 2:] * normal


def sphere_walk_light(normal, view, light, radius_mm: float, sphere_mm: float, setup: Setup, *,
                      walks: int, seed: int = 0, max_bounces: int = MAX_BOUNCES):
    """Cycles' Random Walk in a sphere of radius ``sphere_mm`` under a sun of unit radiance from a
    white Lambertian surface (strength pi) along ``light``: for walks started at each ``normal`` (the
    camera hit points, seen along ``-view``), the mean of the weight each carries out x max(N.L, 0) at
    its exit (where Cycles' plain diffuse BSDF takes the light).  The same walk as
    :func:`walk_weights` (albedo fit, mean free path for ``radius_mm``, 256-flight cap), in the sphere
    instead of a half-space: it sees the curvature.  Returns (mean per start point, standard error of
    the overall mean)."""
    rng = np.random.default_rng(seed)
    normal = np.repeat(np.asarray(normal, dtype=np.float64), walks, axis=0)
    base = setup.base_color
    w = float(chiang_albedo(min(base, 1.0), setup.anisotropy))
    free_path = mean_free_path_factor(setup, base) * radius_mm
    direction = entry_directions(normal, view, setup, rng)
    out = np.zeros(normal.shape[0])
    alive = np.flatnonzero((direction * normal).sum(axis=1) < 0.0)  # the others Cycles gives up
    position, direction = sphere_mm * normal[alive], direction[alive]
    weight = 1.0
    light = np.asarray(light, dtype=np.float64)
    for _ in range(int(max_bounces)):
        if alive.size == 0 or weight < 1e-6:  # Cycles' VOLUME_THROUGHPUT_EPSILON
            break
        flight = -np.log1p(-rng.random(alive.size)) * free_path
        along = (position * direction).sum(axis=1)
        to_surface = -along + np.sqrt(np.maximum(along**2 - (position**2).sum(axis=1) + sphere_mm**2, 0.0))
        leaving = to_surface <= flight
        exit_normal = (position[leaving] + to_surface[leaving, None] * direction[leaving]) / sphere_mm
        out[alive[leaving]] = weight * np.maximum(exit_normal @ light, 0.0)
        keep = ~leaving
        alive = alive[keep]
        position = position[keep] + flight[keep, None] * direction[keep]
        weight *= w
        isotropic = rng.normal(size=(alive.size, 3))
        direction = isotropic / np.linalg.norm(isotropic, axis=1, keepdims=True)
    return out.reshape(-1, walks).mean(axis=1), float(out.std() / math.sqrt(out.size))


# ---------------------------------------------------------------------------------------------
# Blender: the scene
# ---------------------------------------------------------------------------------------------

class SphereScene:
    """The calibration scene (see the module docstring); ``normal`` (H, W, 3) and ``inside`` (H, W)
    from a normal frame, ``light`` the unit vector to the sun, ``ndotl`` / ``ndotv`` per pixel."""

    def __init__(self, size: int = 48, light: str = "side", *, sun_strength: float = math.pi,
                 view_transform: str = "Standard"):
        import bpy

        from skin_shading.blender import render

        self.size = size
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        self.scene = scene
        scene.render.engine = "CYCLES"
        scene.render.resolution_x = scene.render.resolution_y = size
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        view = scene.view_settings
        view.view_transform = view_transform
        view.look = "None"
        view.exposure = 0.0
        view.gamma = 1.0
        scene.display_settings.display_device = "sRGB"
        settings = scene.render.image_settings
        settings.file_format = "OPEN_EXR"
        settings.color_depth = "32"
        settings.color_mode = "RGBA"
        render.plain_world(scene, (0.0, 0.0, 0.0))
        cycles = scene.cycles
        cycles.device = "CPU"
        cycles.use_adaptive_sampling = False
        cycles.use_denoising = False
        cycles.filter_width = 0.01
        cycles.max_bounces = 4
        cycles.sample_clamp_direct = 0.0
        cycles.sample_clamp_indirect = 0.0
        bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=128, ring_count=64)
        self.sphere = bpy.context.active_object
        bpy.ops.object.shade_smooth()
        bpy.ops.object.camera_add(location=(0.0, -10.0, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
        camera = bpy.context.active_object
        camera.data.type = "ORTHO"
        camera.data.ortho_scale = 2.2
        scene.camera = camera
        bpy.ops.object.light_add(type="SUN")
        self.sun = bpy.context.active_object
        self.sun.data.energy = sun_strength
        self.sun.data.angle = 0.0
        self._normal_frame()
        self.set_light(light)

    def _normal_frame(self):
        from skin_shading.blender import render

        material = _new_material("calibration normal")
        tree = material.node_tree
        tree.nodes.clear()
        geometry = tree.nodes.new("ShaderNodeNewGeometry")
        encode = tree.nodes.new("ShaderNodeVectorMath")
        encode.operation = "MULTIPLY_ADD"
        encode.inputs[1].default_value = (0.5, 0.5, 0.5)
        encode.inputs[2].default_value = (0.5, 0.5, 0.5)
        emission = tree.nodes.new("ShaderNodeEmission")
        output = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(geometry.outputs["Normal"], encode.inputs[0])
        tree.links.new(encode.outputs[0], emission.inputs["Color"])
        tree.links.new(emission.outputs[0], output.inputs["Surface"])
        self.use(material)
        self.scene.cycles.samples = 1
        n = render.render_pixels(self.scene)[..., :3].astype(np.float64) * 2.0 - 1.0
        length = np.linalg.norm(n, axis=-1)
        self.inside = np.abs(length - 1.0) < 0.01
        self.normal = n / np.maximum(length, 1e-12)[..., None]
        self.ndotv = -self.normal[..., 1]

    def set_light(self, light: str):
        import bpy

        self.light_name = light
        self.sun.rotation_euler = tuple(math.radians(a) for a in LIGHTS[light])
        bpy.context.view_layer.update()
        self.light = np.array(self.sun.matrix_world.col[2][:3], dtype=np.float64)
        self.ndotl = np.clip(self.normal @ self.light, -1.0, 1.0)

    def use(self, material):
        self.sphere.data.materials.clear()
        self.sphere.data.materials.append(material)

    def render(self, samples: int, seed: int = 0) -> np.ndarray:
        """Linear RGB (H, W, 3) float64, row 0 at the bottom."""
        from skin_shading.blender import render

        self.scene.cycles.samples = int(samples)
        self.scene.cycles.seed = int(seed)
        return render.render_pixels(self.scene)[..., :3].astype(np.float64)

    def lambert(self, albedo: float = 1.0) -> np.ndarray:
        """albedo x saturate(N.L) per pixel, (H, W, 3)."""
        return np.repeat((albedo * np.maximum(self.ndotl, 0.0))[..., None], 3, axis=2)

    def truth(self, radius_mm: float, albedo: float = 1.0, profile: Profile = DEON_SKIN) -> np.ndarray:
        """albedo x the profile diffused over the sphere (``groundtruth.sphere_reference``), (H, W, 3)."""
        out = np.zeros(self.normal.shape)
        out[self.inside] = albedo * groundtruth.sphere_reference(self.ndotl[self.inside], radius_mm, profile)
        return out


def _new_material(name: str):
    from . import references  # imports bpy: only when a material is made

    return references.new_material(name)


def diffuse_material(albedo: float = 1.0):
    """A Diffuse BSDF (roughness 0: Lambert) of grey ``albedo``."""
    material = _new_material("calibration diffuse")
    tree = material.node_tree
    tree.nodes.clear()
    bsdf = tree.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.0
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(bsdf.outputs[0], output.inputs["Surface"])
    return material


def subsurface_material(setup: Setup, mm_per_unit: float, profile: Profile = DEON_SKIN):
    """A Principled BSDF of ``setup`` on an object of ``mm_per_unit`` mm per Blender unit; the
    radius is the profile's mean scattering distance (mm) x ``radius_factor``."""
    material = _new_material(f"calibration {setup.label}")
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.subsurface_method = "RANDOM_WALK_SKIN"  # the Subsurface IOR socket exists only for Skin
    bsdf.inputs["Subsurface IOR"].default_value = setup.subsurface_ior
    bsdf.subsurface_method = setup.method
    base = setup.base_color
    bsdf.inputs["Base Color"].default_value = (base, base, base, 1.0)
    bsdf.inputs["Roughness"].default_value = setup.roughness
    bsdf.inputs["IOR"].default_value = 1.4
    bsdf.inputs["Specular IOR Level"].default_value = setup.specular_ior_level
    bsdf.inputs["Subsurface Weight"].default_value = 1.0
    bsdf.inputs["Subsurface Anisotropy"].default_value = setup.anisotropy
    factor = np.broadcast_to(np.asarray(setup.radius_factor, dtype=np.float64), (3,))
    radius = profile.mean_distance_mm() * factor
    bsdf.inputs["Subsurface Radius"].default_value = tuple(float(r) for r in radius)
    bsdf.inputs["Subsurface Scale"].default_value = 1.0 / mm_per_unit
    return material


# ---------------------------------------------------------------------------------------------
# statistics of frames
# ---------------------------------------------------------------------------------------------

def _noise_split(frames, reference, mask):
    """RMSE of the seed mean against ``reference``, the per-frame noise, and the noise-free RMSE.

    With two independent frames f1, f2: noise^2 = mean((f1 - f2)^2) / 2 per frame, and
    mean(((f1 + f2) / 2 - ref)^2) = bias^2 + noise^2 / 2.  ``resolution``: twice the standard
    error of bias^2 when there is no bias (noise^2 / sqrt(samples)), as an RMSE: biases below it
    are within the noise.
    """
    stack = np.stack([f[mask] for f in frames])
    ref = reference[mask]
    mean = stack.mean(axis=0)
    err2 = float(np.mean((mean - ref) ** 2))
    if len(frames) < 2:
        nan = float("nan")
        return {"rmse": math.sqrt(err2), "noise": nan, "bias": nan, "bias2": nan, "resolution": nan}
    noise2 = float(np.mean((stack[0] - stack[1]) ** 2)) / 2.0
    bias2 = err2 - noise2 / len(frames)
    resolution = math.sqrt(2.0 * noise2 / math.sqrt(stack[0].size))
    return {"rmse": math.sqrt(float(np.mean((stack[0] - ref) ** 2))), "noise": math.sqrt(noise2),
            "bias": math.sqrt(max(bias2, 0.0)), "bias2": bias2, "resolution": resolution}


def frame_stats(sc: SphereScene, frames, albedo: float, model=None) -> dict:
    """Statistics of Cycles frames (a list, one per seed) of the r = large sphere against albedo x Lambert.

    ``ratio``: mean over lit pixels (N.L > :data:`LIT_NDOTL`) and channels of pixel / (albedo x N.L);
    ``by_nv`` / ``by_nl``: the same per N.V / N.L bin (:data:`NV_EDGES`); ``vs_lambert``: the
    noise split (:func:`_noise_split`) against albedo x Lambert over the sphere; ``vs_scaled``:
    against ratio x albedo x Lambert (what is left once the constant is removed: the shape);
    with ``model`` (the predicted ratio per pixel, :func:`model_ratio`), ``model_ratio`` over the same
    lit pixels and ``vs_model``: against albedo x Lambert x model.
    """
    mean = np.mean(frames, axis=0)
    lam = sc.lambert(albedo)
    lit = sc.inside & (sc.ndotl > LIT_NDOTL)
    q = (mean[lit] / lam[lit]).mean(axis=1)
    ratio = float(q.mean())

    def binned(values):
        idx = np.digitize(values, NV_EDGES[1:-1])
        return [float(q[idx == b].mean()) if np.any(idx == b) else float("nan")
                for b in range(len(NV_EDGES) - 1)]

    out = {"ratio": ratio, "ratio_rgb": (mean[lit] / lam[lit]).mean(axis=0).tolist(),
           "by_nv": binned(sc.ndotv[lit]), "by_nl": binned(sc.ndotl[lit]),
           "vs_lambert": _noise_split(frames, lam, sc.inside),
           "vs_scaled": _noise_split(frames, lam * ratio, sc.inside)}
    if model is not None:
        predicted = lam * model[..., None]
        out["model_ratio"] = float(model[lit].mean())
        out["model_by_nv"] = [float(np.mean(model[lit][np.digitize(sc.ndotv[lit], NV_EDGES[1:-1]) == b]))
                              for b in range(len(NV_EDGES) - 1)]
        out["vs_model"] = _noise_split(frames, predicted, sc.inside)
    return out


def measure(sc: SphereScene, setup: Setup, radius_mm: float = 100.0, *, samples: int = 128, seeds=SEEDS,
            model: bool = True, model_walks: int = 4000) -> dict:
    """Render ``setup`` on the sphere of ``radius_mm`` (one frame per seed) and return
    :func:`frame_stats` against its albedo x Lambert, plus ``seconds`` per frame, the ``frames`` and
    ``red_mfp_units``: the red channel's mean free path in Blender units (the sphere has radius 1)."""
    sc.use(subsurface_material(setup, radius_mm))
    start = time.perf_counter()
    frames = [sc.render(samples, seed) for seed in seeds]
    seconds = (time.perf_counter() - start) / len(seeds)
    predicted = model_ratio(setup, sc.ndotv, walks=model_walks) if (model and setup.modelled) else None
    stats = frame_stats(sc, frames, setup.albedo, predicted)
    factor = np.broadcast_to(np.asarray(setup.radius_factor, dtype=np.float64), (3,))
    red_units = mean_free_path_factor(setup) * DEON_SKIN.mean_distance_mm()[0] * factor[0] / radius_mm
    stats.update(setup=setup, seconds=seconds, frames=frames, red_mfp_units=float(red_units))
    return stats


# ---------------------------------------------------------------------------------------------
# studies
# ---------------------------------------------------------------------------------------------

def validate_scene(size: int = 48, lights=("side",), *, sun_strength: float = math.pi,
                   view_transform: str = "Standard", samples: int = 4) -> list[dict]:
    """A Diffuse BSDF (albedo 1 and 0.5) against the analytic albedo x saturate(N.L), per light:
    RMSE and max over the sphere, and the mean lit ratio.  A wrong sun constant or light
    direction breaks it; the view transform does not reach the linear EXR."""
    sc = SphereScene(size, lights[0], sun_strength=sun_strength, view_transform=view_transform)
    rows = []
    for light in lights:
        sc.set_light(light)
        for albedo in (1.0, 0.5):
            sc.use(diffuse_material(albedo))
            frame = sc.render(samples, 0)
            lam = sc.lambert(albedo)
            diff = (frame - lam)[sc.inside]
            lit = sc.inside & (sc.ndotl > LIT_NDOTL)
            rows.append({"light": light, "albedo": albedo, "rmse": float(np.sqrt(np.mean(diff**2))),
                         "max": float(np.abs(diff).max()), "ratio": float((frame[lit] / lam[lit]).mean()),
                         "pixels": int(sc.inside.sum())})
    return rows


def sweep_setups(quick: bool = False) -> list[Setup]:
    """The one-change-at-a-time set-ups on the r = 100 mm sphere."""
    best = recommended()
    if quick:
        return [SHIPPED, replace(SHIPPED, label="base 0.8", base_color=0.8), best]
    inverted = base_color_for(0.8)
    return [
        SHIPPED,
        replace(SHIPPED, label="+ Specular IOR Level 0.5, roughness 0.5 (Specular Intensity 1)",
                specular_ior_level=0.5, roughness=0.5),
        replace(SHIPPED, label="Subsurface IOR 1.01", subsurface_ior=1.01),
        replace(SHIPPED, label="Subsurface IOR 3.8", subsurface_ior=3.8),
        replace(SHIPPED, label="Random Walk", method="RANDOM_WALK"),
        replace(SHIPPED, label="roughness 0.3", roughness=0.3),
        replace(SHIPPED, label="Subsurface Anisotropy 0.5", anisotropy=0.5),
        replace(SHIPPED, label="radius x 0.001", radius_factor=0.001),
        replace(SHIPPED, label="radius x 1000", radius_factor=1000.0),
        replace(SHIPPED, label="base 0.95", base_color=0.95),
        replace(SHIPPED, label="base 0.8", base_color=0.8),
        replace(SHIPPED, label=f"base {inverted:.3f} (walk albedo 0.8), compared with 0.8",
                base_color=inverted, target=0.8),
        replace(SHIPPED, label="base 0.5", base_color=0.5),
        replace(SHIPPED, label="base 0.8, Random Walk", base_color=0.8, method="RANDOM_WALK"),
        replace(SHIPPED, label="base 0.8, Subsurface IOR 3.8", base_color=0.8, subsurface_ior=3.8),
        replace(best, label="base 0.9, radius x 0.1", radius_factor=0.1),
        replace(best, label="base 0.9, radius x 0.01", radius_factor=0.01),
        replace(best, label="base 0.9, radius x 0.001", radius_factor=0.001),
        recommended(mapped=True),
        best,
    ]


def setup_sweep(sc: SphereScene, setups, *, samples: int = 128, seeds=SEEDS,
                model_walks: int = 4000) -> list[dict]:
    """:func:`measure` each set-up on the r = 100 mm sphere (the scene's current light)."""
    return [measure(sc, s, 100.0, samples=samples, seeds=seeds, model_walks=model_walks) for s in setups]


def angular_study(sc: SphereScene, setup: Setup, *, radii=(50.0, 100.0, 400.0),
                  lights=("side", "front", "top"), samples: int = 128, seed: int = 123457,
                  model_walks: int = 4000) -> dict:
    """Ratio pixel / (albedo x N.L) by N.V and by N.L bin for each light x radius (one frame each).

    If the ratio is a function of N.V the rows of the N.V table agree and those of the N.L table do
    not.  ``spread_nv`` / ``spread_nl``: RMS over frames and bins of each bin mean about the mean
    of that bin over the frames (bins of :data:`NV_EDGES`); ``bin_noise``: the typical standard
    error of a bin mean (what the spread would be if the variable explained everything).
    """
    rows, errors = [], []
    for light in lights:
        sc.set_light(light)
        for radius in radii:
            stats = measure(sc, setup, radius, samples=samples, seeds=(seed,), model=False)
            lit = sc.inside & (sc.ndotl > LIT_NDOTL)
            q = (stats["frames"][0][lit] / sc.lambert(setup.albedo)[lit]).mean(axis=1)
            idx = np.digitize(sc.ndotv[lit], NV_EDGES[1:-1])
            errors += [q[idx == b].std() / math.sqrt(np.sum(idx == b)) for b in range(len(NV_EDGES) - 1)
                       if np.sum(idx == b) > 10]
            rows.append({"light": light, "radius_mm": radius, "by_nv": stats["by_nv"],
                         "by_nl": stats["by_nl"], "ratio": stats["ratio"]})
    sc.set_light(lights[0])

    def spread(key):
        table = np.array([r[key] for r in rows])
        table = table[:, np.isfinite(table).any(axis=0)]  # bins no frame has (N.L < 0.2) out
        dev = table - np.nanmean(table, axis=0)
        return float(np.sqrt(np.nanmean(dev**2)))

    centres = np.array([(a + b) / 2 for a, b in zip(NV_EDGES[:-1], NV_EDGES[1:])])
    model = None
    if setup.modelled:
        model = directional_albedo(centres, setup, walks=model_walks * 4) / setup.albedo
    return {"rows": rows, "spread_nv": spread("by_nv"), "spread_nl": spread("by_nl"),
            "bin_noise": float(np.median(errors)), "model_by_nv": model}


def radius_study(sc: SphereScene, setup: Setup, *, radii=(2.0, 5.0, 10.0), factors=(0.5, 1.0, 2.0, 4.0, 8.0),
                 samples: int = 128, seed: int = 1, bins: int = 15, model_walks: int = 4000) -> list[dict]:
    """The radius mapping: RMSE per channel of the N.L-binned means (bins over [-0.5, 1], which
    averages the noise away) of pixel / (albedo x the walk's view factor) against the ground truth,
    per radius and radius factor (the view factor is divided out so that only the diffusion is
    compared); ``lit``: red at N.L > 0.8 over Lambert - 1 (``lit_truth`` the truth's), ``wrap``: red at
    -0.2 < N.L < 0 (``wrap_truth``)."""
    edges = np.linspace(-0.5, 1.0, bins + 1)
    view = model_ratio(setup, sc.ndotv, walks=model_walks)[sc.inside][:, None] if setup.modelled else 1.0
    idx = np.digitize(sc.ndotl[sc.inside], edges[1:-1])
    present = [b for b in range(bins) if np.sum(idx == b) >= 5]
    rows = []
    for radius in radii:
        truth = sc.truth(radius)[sc.inside]
        t_bins = np.array([truth[idx == b].mean(axis=0) for b in present])
        for factor in factors:
            sc.use(subsurface_material(replace(setup, radius_factor=factor), radius))
            frame = sc.render(samples, seed)[sc.inside] / setup.albedo / view
            c_bins = np.array([frame[idx == b].mean(axis=0) for b in present])
            nl = sc.ndotl[sc.inside]
            top, band = nl > 0.8, (nl > -0.2) & (nl < 0.0)
            lam_top = float(np.maximum(nl[top], 0.0).mean())
            rows.append({"radius_mm": radius, "factor": factor,
                         "binned_rmse": np.sqrt(np.mean((c_bins - t_bins) ** 2, axis=0)).tolist(),
                         "lit": float(frame[top, 0].mean() / lam_top - 1.0),
                         "lit_truth": float(truth[top, 0].mean() / lam_top - 1.0),
                         "wrap": float(frame[band, 0].mean()), "wrap_truth": float(truth[band, 0].mean())})
    return rows


def per_radius_gap(sc: SphereScene, setups, *, radii=(2.0, 5.0, 10.0, 30.0, 100.0), samples: int = 128,
                   seeds=SEEDS_RADIUS, model_walks: int = 4000) -> list[dict]:
    """Each set-up against albedo x ground truth per radius (two seeds: noise split), and against
    albedo x ground truth x the walk's view factor (what is left is not the entry angle)."""
    rows = []
    for setup in setups:
        shape = model_ratio(setup, sc.ndotv, walks=model_walks) if setup.modelled else None
        for radius in radii:
            sc.use(subsurface_material(setup, radius))
            frames = [sc.render(samples, seed) for seed in seeds]
            truth = sc.truth(radius, setup.albedo)
            lambert = float(np.sqrt(np.mean((sc.lambert(setup.albedo) - truth)[sc.inside] ** 2)))
            row = {"setup": setup.label, "radius_mm": radius, "lambert_vs_truth": lambert,
                   "vs_truth": _noise_split(frames, truth, sc.inside)}
            if shape is not None:
                row["vs_truth_view"] = _noise_split(frames, truth * shape[..., None], sc.inside)
            rows.append(row)
    return rows


def albedo_table(bases=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.92, 0.95, 1.0), *,
                 walks: int = 60000) -> list[dict]:
    """Per base colour: Cycles' single-scattering albedo, Skin's mean free path, diffusion length and
    mean exit distance per unit radius, and the walk's spherical albedo (Skin and Random Walk at 256
    flights, Skin at 20000)."""
    skin, walk = SHIPPED, replace(SHIPPED, method="RANDOM_WALK")
    rows = []
    for b in bases:
        rows.append({"base": b, "w": float(chiang_albedo(b)), "mfp": mean_free_path_factor(skin, b),
                     "length": diffusion_length_factor(skin, b),
                     "skin": spherical_albedo(skin, walks=walks, base_color=b),
                     "skin_uncapped": spherical_albedo(skin, walks=walks, base_color=b, max_bounces=20000),
                     "walk": spherical_albedo(walk, walks=walks, base_color=b),
                     "exit": mean_exit_distance(skin, base_color=b, walks=walks)})
    return rows


def walker_check(base: float = 0.8, mus=(0.1, 0.5, 0.9), *, walks: int = 100000, seed: int = 7) -> list[dict]:
    """The numpy walker (first flight at cosine ``mu``) without the cap against Chandrasekhar's exact
    plane albedo, and with the cap; w is Cycles' single-scattering albedo for ``base``."""
    w = float(chiang_albedo(base))
    exact = plane_albedo_exact(mus, w)
    rows = []
    for mu, e in zip(mus, exact):
        free = float(walk_weights(np.full(walks, mu), w, np.random.default_rng(seed), 10**6).mean())
        capped = float(walk_weights(np.full(walks, mu), w, np.random.default_rng(seed)).mean())
        rows.append({"mu": mu, "exact": float(e), "walk": float(free), "capped": float(capped),
                     "stderr": math.sqrt(free * (1 - free) / walks)})
    return rows


# ---------------------------------------------------------------------------------------------
# printing
# ---------------------------------------------------------------------------------------------

def _f(x, digits=4):
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _rgb(values, digits=3):
    return " ".join(_f(x, digits) for x in values)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.cycles_calibration",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="validation, shipped vs recommended (~10 s)")
    parser.add_argument("--radius-knots", action="store_true",
                        help="print the shipped radius mapping's knots (node_groups/skin_material.py) and exit")
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--samples", type=int, default=None, help="Cycles samples (default 128, quick 64)")
    args = parser.parse_args(argv)
    samples = args.samples or (64 if args.quick else 128)
    if args.radius_knots:
        poly, residual = exit_distance_fit()
        print(f"# e(b) fit: relative RMS residual {residual:.4f}")
        print("CYCLES_RADIUS_KNOTS = (" + ", ".join(f"({b!r}, {f!r})" for b, f in radius_knots(poly)) + ")")
        return 0
    walks = 2000 if args.quick else 10000
    t0 = time.perf_counter()
    import bpy

    print(f"# Cycles calibration ({'quick' if args.quick else 'full'})\n")
    print(f"Blender {bpy.app.version_string}, Cycles CPU, {platform.machine()}, {os.cpu_count()} cores; "
          f"{args.size}x{args.size}, {samples} samples a frame, two seeds a set-up unless said.\n")

    lights = ("side",) if args.quick else ("side", "front", "top")
    valid = validate_scene(args.size, lights)
    controls = [("side, sun strength 3.0 (not pi)", validate_scene(args.size, sun_strength=3.0)[0]),
                ("side, view transform AgX", validate_scene(args.size, view_transform="AgX")[0])]
    print("## Scene: Diffuse BSDF against albedo x saturate(N.L)\n")
    print(_table(["light", "albedo", "RMSE", "max", "lit ratio"],
                 [[r["light"], r["albedo"], f"{r['rmse']:.1e}", f"{r['max']:.1e}", _f(r["ratio"], 5)]
                  for r in valid]
                 + [[name, r["albedo"], f"{r['rmse']:.1e}", f"{r['max']:.1e}", _f(r["ratio"], 5)]
                    for name, r in controls]))
    print(f"\n{valid[0]['pixels']} pixels on the sphere.\n")

    best = recommended()
    sc = SphereScene(args.size, "side")
    sweep = setup_sweep(sc, sweep_setups(args.quick), samples=samples, model_walks=walks)
    print("## r = 100 mm, side light: one change at a time\n")
    print("ratio: pixel / (albedo x N.L) over lit pixels (N.L > 0.2); by N.V from the limb (0-0.2) to the "
          "centre (0.8-1); RMSE: one frame against albedo x Lambert; noise: per frame; bias: noise-free "
          "RMSE; shape: noise-free RMSE after the best constant; vs model: noise-free RMSE against albedo x "
          "Lambert x the half-space walk's r(N.V); resolution: the smallest bias the noise lets one see; "
          "red d: the red mean free path in Blender units (the sphere has radius 1).\n")
    rows = []
    for r in sweep:
        s, vm, vl = r["setup"], r.get("vs_model"), r["vs_lambert"]
        rows.append([s.label, _f(s.albedo, 3), _f(r["ratio"]), _rgb(r["by_nv"]), _f(r.get("model_ratio")),
                     _f(vl["rmse"]), _f(vl["noise"]), _f(vl["bias"]), _f(r["vs_scaled"]["bias"]),
                     _f(vm["bias"] if vm else None), _f(vl["resolution"]), f"{r['red_mfp_units']:.1e}",
                     f"{r['seconds']:.1f}"])
    print(_table(["set-up", "albedo", "ratio", "ratio by N.V", "model ratio", "RMSE", "noise", "bias",
                  "shape", "vs model", "resolution", "red d (units)", "s/frame"], rows))
    print()

    half = replace(SHIPPED, label="base 0.5", base_color=0.5)
    if not args.quick:
        print("## The walk model against Chandrasekhar (numpy, first flight at cosine N.V, base 0.8)\n")
        print(_table(["N.V", "1 - H sqrt(1 - w)", "walk, no cap", "walk, 256 flights", "MC stderr"],
                     [[r["mu"], _f(r["exact"]), _f(r["walk"]), _f(r["capped"]), _f(r["stderr"])]
                      for r in walker_check()]))
        print("\n## Albedo inversion and radius mapping (numpy model of the kernel, Skin at IOR 1.4)\n")
        print(_table(["base colour", "w (Chiang)", "d / R", "1/sigma_tr / R", "mean exit distance / R",
                      "radius factor (1 / that)", "albedo (256 flights)", "albedo (20000 flights)",
                      "Random Walk albedo (256)"],
                     [[r["base"], f"{r['w']:.6f}", _f(r["mfp"]), _f(r["length"], 3), _f(r["exit"], 3),
                       _f(1 / r["exit"], 2), _f(r["skin"]), _f(r["skin_uncapped"]), _f(r["walk"])]
                      for r in albedo_table()]))
        print("\nBase colour whose walk albedo (Skin, 256 flights) is 0.8: "
              f"{base_color_for(0.8):.4f}; 0.5: {base_color_for(0.5):.4f}; 0.3: {base_color_for(0.3):.4f}.\n")

        ang = angular_study(sc, half, model_walks=walks)
        print("## Function of N.V, not of N.L or curvature (Skin, base 0.5; one frame each)\n")
        print(_table(["light", "r (mm)", "ratio by N.V", "ratio by N.L"],
                     [[r["light"], f"{r['radius_mm']:g}", _rgb(r["by_nv"]), _rgb(r["by_nl"])]
                      for r in ang["rows"]]
                     + [["model (half-space walk)", "∞", _rgb(ang["model_by_nv"]), ""]]))
        print(f"\nSpread of the bin means over the nine frames: by N.V {ang['spread_nv']:.4f}, by N.L "
              f"{ang['spread_nl']:.4f} (standard error of a bin mean {ang['bin_noise']:.4f}).\n")

        mapped = recommended(mapped=True)
        rad = radius_study(sc, best, factors=(1.0, 4.0, mapped.radius_factor), model_walks=walks)
        print("## Radius mapping (recommended set-up, the walk's view factor divided out)\n")
        print("N.L-binned RMSE (R G B) against the ground truth; red lit: red at N.L > 0.8 over Lambert - 1; "
              "red wrap: red at -0.2 < N.L < 0; one frame each.\n")
        print(_table(["r (mm)", "radius factor", "binned RMSE", "red lit", "truth red lit", "red wrap",
                      "truth red wrap"],
                     [[f"{r['radius_mm']:g}", f"{r['factor']:g}", _rgb(r["binned_rmse"]), f"{r['lit']:+.3f}",
                       f"{r['lit_truth']:+.3f}", _f(r["wrap"], 3), _f(r["wrap_truth"], 3)] for r in rad]))
        print()

    if args.quick:
        radii, setups = (100.0,), [best]
    else:
        factor = radius_factor_for(half)
        half_mapped = replace(half, label=f"base 0.5, radius x {factor:.1f}", radius_factor=round(factor, 2))
        radii = (2.0, 5.0, 10.0, 30.0, 100.0)
        setups = [SHIPPED, best, recommended(mapped=True), half, half_mapped]
    gap = per_radius_gap(sc, setups, radii=radii, samples=samples, model_walks=walks)
    print("## Per radius against albedo x ground truth (sphere_reference)\n")
    print(_table(["set-up", "r (mm)", "RMSE", "noise", "bias", "bias after N.V factor", "resolution",
                  "Lambert vs truth"],
                 [[g["setup"], f"{g['radius_mm']:g}", _f(g["vs_truth"]["rmse"]), _f(g["vs_truth"]["noise"]),
                   _f(g["vs_truth"]["bias"]), _f(g.get("vs_truth_view", {}).get("bias")),
                   _f(g["vs_truth"]["resolution"]), _f(g["lambert_vs_truth"])] for g in gap]))
    print(f"\nTotal {time.perf_counter() - t0:.0f} s.")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
