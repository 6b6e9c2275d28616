"""Offline ground truth for light diffusion in skin, independent of the pre-integrated LUT.

Pure numpy and the standard library (Blender's Python has no scipy); never imports bpy.

The model
---------
Light that enters the skin at y leaves it at x with the weight R(|x - y|) of the 2-D diffusion
profile (``profile.DEON_SKIN``, a sum of Gaussians, distances in mm).  The outgoing diffuse
radiance at x is the normalised surface convolution, per colour channel::

    M(x) = integral_S E(y) R(|x - y|) dA(y)  /  integral_S R(|x - y|) dA(y)

with E the irradiance (for a sun: saturate(N(y).L)).  |x - y| is the Euclidean **chord**
distance, as in Penner's ring and in ``lut.pre_integrated(model="sphere")``; for a sphere the
chord is exact geometry (points on the surface, distance through the skin) and it needs no
geodesics.  Dividing by the integral of R over the surface normalises per channel, so a
uniformly lit surface gives exactly E, whatever its shape.  With the profile a sum of Gaussians
R = sum_i w_i G_i this is sum_i w_i N_i / sum_i w_i D_i, N_i = int E G_i dA, D_i = int G_i dA.

Two evaluators:

:func:`sphere_reference`
    A sphere of radius r lit by a distant light: by symmetry the surface integral reduces to one
    dimension.  On a sphere the area at chord distance d from x is dA = d dd dphi (d^2 =
    2 r^2 (1 - cos alpha), so d(d^2)/2 = r^2 sin alpha d alpha): the chord polar coordinates
    carry the flat-plane measure.  Substituting u = d^2 / (2 v_i) for Gaussian i turns
    G_i dA into exp(-u) du dphi / (2 pi), so D_i = 1 - exp(-2 r^2 / v_i) in closed form and
    N_i = int_0^{2 r^2 / v_i} exp(-u) Ebar(u) du, Ebar the azimuthal mean of saturate(N.L) on the
    circle of points at that distance (closed form).  The u-range is split where Ebar is not
    smooth (where the circle touches the terminator) and at fixed points of exp(-u), each piece
    integrated by Gauss-Legendre after a cubic change of variable that flattens the endpoint
    singularities (Ebar behaves like (u - u_k)^(3/2) there).  Accurate to ~1e-10; this is the same
    integral as ``lut.pre_integrated(model="sphere")``, computed another way (that one integrates
    in the polar angle with per-Gaussian angular cut-offs).

:func:`surface_diffusion`
    Any triangle mesh: direct numerical integration over the vertices, each carrying its
    barycentric area (a third of each incident triangle), the irradiance sampled at the vertices.
    Per Gaussian i, vertex pairs closer than ``cutoff_sigmas`` * sigma_i (6 by default: the mass
    beyond is exp(-18) = 1.5e-8) are found with a uniform grid hash (cells of half the cut-off,
    or of ~3.5 vertex spacings if larger; each occupied target cell meets the sources of the
    5 x 5 x 5 cells around it as one dense block, distances and Gaussians by BLAS products), so
    the cost is about (number of vertices) x (vertices within 6 sigma) per Gaussian, not n^2,
    with a Python loop over occupied cells only.

    Wide Gaussians do not need every vertex as a source: when sigma_i / ``samples`` (8 by default)
    is at least twice the typical vertex spacing, the source vertices are merged into grid cells
    of that size (targets stay the vertices).  A cell becomes one source at the vertex nearest its
    area-weighted centroid (on the surface: a centroid of a curved patch lies inside it, which
    shortens the chords and measurably biased the wide Gaussians on small spheres), carrying the
    cell's area and area-weighted irradiance and their first moments about that vertex, which
    enter as the first-order Taylor term of the Gaussian.  What is left is second order, an extra
    blur of about (sigma / samples)^2 / 12 = 0.13 % of v_i at samples = 8; doubling ``samples``
    changes the sphere results by a fraction of the remaining error (see the tests; at r = 1 mm
    and samples = 4 merging was the largest error left, hence 8).  The
    narrow Gaussians keep every vertex but have few neighbours, so the cost stays near-linear.

Accuracy limits, and the self term
----------------------------------
The vertex sum is a quadrature of a Gaussian-weighted integrand; on a regular triangulation with
spacing h it is very accurate for sigma >= h / 2 (the Poisson-summation error of a lattice
sum of a Gaussian falls like exp(-26 sigma^2 / h^2)), and elsewhere second order in h / sigma.
When the mesh does **not** resolve a Gaussian (sigma << h: skin's narrowest is sigma = 0.08 mm,
while a 100k-vertex head has h ~ 0.6 mm) the plain sum breaks in a specific way: the vertex's own
term A_x G_i(0) = A_x / (2 pi v_i) grows without bound while the true mass of G_i over a locally
flat surface is 1, so the unresolved Gaussian's weight in the channel mix is inflated by
A_x / (2 pi v_i) (x40 for sigma = 0.08 mm on a 1 mm^2 cell).  The self term is therefore

    m_i(x) = min( A_x / (2 pi v_i),  max(0, 1 - sum_{y != x} G_i(|x - y|) A_y) ):

the point (cell-centre) rule where the Gaussian is resolved, and otherwise the mass a locally flat
surface must still hold once the neighbours have taken theirs (int G_i dA = 1 over a plane): the
vertex's own cell absorbs the rest of the Gaussian.  An unresolved Gaussian so degrades gracefully
to "no spreading below the mesh's scale" (N_i / D_i -> E(x), D_i -> 1) with its correct weight,
instead of taking over the channel.  What no self term can recover: detail of the irradiance
finer than h (a shadow edge or terminator is smeared over about one edge), and the closure
assumes the surface is flat and unbounded over the Gaussian's footprint (at a mesh boundary an
unresolved Gaussian keeps its full weight where the true one has about half).  Other limits:
the irradiance is point-sampled at vertices (a kink such as the terminator costs O(h^2)); the
chord distance ignores the body's interior geometry (light crossing a thin ear is a different
model); polyhedral vertex areas differ from the smooth surface's by O(h^2 / r^2), which the
normalisation mostly cancels.

Public API: :func:`surface_diffusion`, :func:`sphere_reference`, :func:`sphere_irradiance`,
:func:`vertex_areas`, :func:`convergence`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from skin_shading.core.profile import DEON_SKIN, Profile

__all__ = ["convergence", "sphere_irradiance", "sphere_reference", "surface_diffusion", "vertex_areas"]

#: Default neighbour cut-off in standard deviations of each Gaussian (mass beyond: exp(-c^2/2)).
CUTOFF_SIGMAS = 6.0
#: Default source points per standard deviation for merged (wide-Gaussian) passes.
SAMPLES_PER_SIGMA = 8.0
#: exp(-u) is integrated to this u (exp(-46) = 1e-20).
_U_MAX = 46.0


# ---------------------------------------------------------------------------------------------
# the sphere: exact 1-D reduction
# ---------------------------------------------------------------------------------------------

def _ring_mean_lit(cos_a, sin_a, cos_t, sin_t):
    """Mean over the azimuth phi of saturate(cos_a cos_t + sin_a sin_t cos phi).

    The points at polar angle alpha around x, with x at angle theta from the light.  Where the
    circle straddles the terminator the lit arc is |phi| < phi0, cos phi0 = -a / b, and the mean
    is (a phi0 + b sin phi0) / pi.
    """
    a = cos_a * cos_t
    b = np.maximum(sin_a * sin_t, 0.0)
    ratio = np.divide(-a, b, out=np.zeros_like(a), where=b > 0)
    phi0 = np.arccos(np.clip(ratio, -1.0, 1.0))
    straddle = (a * phi0 + b * np.sin(phi0)) / np.pi
    return np.where(a >= b, a, np.where(a <= -b, 0.0, straddle))


def _nodes_01(order):
    """Gauss-Legendre nodes/weights on [0, 1] after the cubic map t -> 3t^2 - 2t^3."""
    x, w = np.polynomial.legendre.leggauss(order)
    t = 0.5 * (x + 1.0)
    w = 0.5 * w
    return 3 * t * t - 2 * t**3, w * 6 * t * (1 - t)


def sphere_irradiance(ndotl):
    """Irradiance of a sun on a surface with cosine ``ndotl``: saturate(N.L) (albedo and light 1)."""
    return np.maximum(np.asarray(ndotl, dtype=np.float64), 0.0)


def sphere_reference(ndotl, radius_mm, profile: Profile = DEON_SKIN, *, order: int = 32):
    """Exact diffuse radiance on a sphere of radius ``radius_mm`` (mm) lit by a distant light.

    ``ndotl``: cosine between the sphere's normal at the point and the light (clamped to
    [-1, 1]); ``radius_mm`` broadcasts against it (``inf``: flat, saturate(N.L)).  Albedo 1, light
    1.  Returns float64 ``broadcast + (3,)``.  See the module docstring for the method; ``order``
    Gauss-Legendre nodes per piece (6 pieces per Gaussian); 32 is converged to ~1e-9 (r >= 0.3 mm).
    """
    mu = np.asarray(ndotl, dtype=np.float64)
    radius = np.asarray(radius_mm, dtype=np.float64)
    if np.isnan(mu).any() or np.isnan(radius).any():
        raise ValueError("ndotl and radius_mm must not contain NaN")
    if (radius <= 0).any():
        raise ValueError("radius_mm must be > 0")
    mu, radius = np.broadcast_arrays(np.clip(mu, -1.0, 1.0), radius)
    shape = mu.shape
    mu, radius = mu.ravel(), radius.ravel()
    out = np.empty(mu.shape + (3,))
    flat = ~np.isfinite(radius)
    out[flat] = sphere_irradiance(mu[flat])[:, None]
    todo = np.flatnonzero(~flat)
    var = profile.variance_array  # (G,)
    rgb = profile.weight_array  # (G, 3)
    t_nodes, t_weights = _nodes_01(order)
    chunk = max(1, 400_000 // (var.size * 6 * order))
    for start in range(0, todo.size, chunk):
        idx = todo[start : start + chunk]
        m, r = mu[idx][:, None], radius[idx][:, None]  # (P, 1)
        theta = np.arccos(m)
        cos_t, sin_t = m, np.sqrt(np.maximum(1.0 - m * m, 0.0))
        u_total = 2.0 * r * r / var  # (P, G): u at the antipode
        s_end = np.sqrt(np.minimum(u_total, _U_MAX))
        # Kinks of Ebar: the circle of points touches the terminator at alpha = |pi/2 - theta|
        # and pi - |pi/2 - theta|; s = sqrt(u) = d / sqrt(2 v) = sqrt(u_total) sin(alpha / 2).
        k1 = np.abs(0.5 * np.pi - theta)
        k2 = np.pi - k1
        s_total = np.sqrt(u_total)
        fixed = [np.full_like(s_end, c) for c in (1.0, 2.0, 3.5)]
        edges = np.stack([np.zeros_like(s_end), s_total * np.sin(0.5 * k1), s_total * np.sin(0.5 * k2), *fixed,
                          s_end], axis=-1)  # (P, G, 7)
        edges = np.sort(np.minimum(edges, s_end[..., None]), axis=-1)
        lo, hi = edges[..., :-1, None], edges[..., 1:, None]  # (P, G, 6, 1)
        s = lo + (hi - lo) * t_nodes  # (P, G, 6, n)
        w = (hi - lo) * t_weights
        # sin(alpha/2) = d / (2 r) = s / sqrt(u_total): cos/sin alpha without cancellation.
        half = np.minimum(s / s_total[..., None, None], 1.0)
        cos_a = 1.0 - 2.0 * half * half
        sin_a = 2.0 * half * np.sqrt(np.maximum(1.0 - half * half, 0.0))
        ebar = _ring_mean_lit(cos_a, sin_a, cos_t[..., None, None], sin_t[..., None, None])
        numer = np.sum(w * 2.0 * s * np.exp(-s * s) * ebar, axis=(-2, -1))  # (P, G): du = 2 s ds
        denom = -np.expm1(-u_total)  # exact int of exp(-u) over [0, u_total]
        out[idx] = (numer @ rgb) / (denom @ rgb)
    return out.reshape(shape + (3,))


# ---------------------------------------------------------------------------------------------
# meshes: direct integration
# ---------------------------------------------------------------------------------------------

def vertex_areas(vertices, faces) -> np.ndarray:
    """Barycentric vertex areas: a third of the area of each incident triangle, shape (n,).

    Quads (m, 4) are split along the 0-2 diagonal.  Always >= 0; the areas sum to the mesh area.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"faces must have shape (m, 3) or (m, 4), got {f.shape}")
    if f.shape[1] == 4:
        f = np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]])
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    third = np.sqrt((cross * cross).sum(axis=1)) / 6.0
    return np.bincount(f.ravel(), np.repeat(third, 3), len(v))


def _gaussian_sums(targets, sources, src_mass, cutoff, variances, cell, moments=None):
    """Sums over sources within ``cutoff`` of each target, for each Gaussian variance.

    ``src_mass`` (k, c): per-source columns (area, area-weighted irradiance...).  Returns
    (len(variances), n_targets, c): sum_y G_v(|x - y|) src_mass[y] for pairs with
    |x - y| < cutoff, G_v(d) = exp(-d^2 / 2v) / (2 pi v).  ``moments`` (k, c, 3), optional:
    first moments M of each source's mass about the source point p; adds the first-order Taylor
    term grad_p G . M = G (x - p) . M / v.

    Uniform grid hash of cell size ``cell`` >= cutoff / 2: targets are grouped by cell, and each
    occupied target cell meets the sources of the 5 x 5 x 5 cells around it as one dense block
    (squared distances by |a|^2 + |b|^2 - 2 a.b with a BLAS product, coordinates taken relative
    to the cell), then the block of Gaussians times ``src_mass`` (another BLAS product).  The loop
    is over occupied cells, not pairs.  Every pair within ``cutoff`` is in a block; farther pairs
    that share a block are kept too (they only add accuracy: each is below exp(-cutoff^2 / 2v)),
    so ``pairs`` counts the pairs evaluated.
    """
    n, c = len(targets), src_mass.shape[1]
    out = np.zeros((len(variances), n, c))
    if n == 0 or len(sources) == 0:
        return out, 0
    cell = max(float(cell), 0.5 * float(cutoff))
    reach = 2
    lo = np.minimum(targets.min(axis=0), sources.min(axis=0))
    hi = np.maximum(targets.max(axis=0), sources.max(axis=0))
    dims = np.floor((hi - lo) / cell).astype(np.int64) + 1 + 2 * reach  # a margin each side

    def keys_of(p):
        q = np.floor((p - lo) / cell).astype(np.int64) + reach
        return (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]

    skeys = keys_of(sources)
    sorder = np.argsort(skeys, kind="stable")
    skeys_sorted = skeys[sorder]
    spos = sources[sorder]
    smass = src_mass[sorder]
    smom = None if moments is None else moments[sorder]
    tkeys = keys_of(targets)
    torder = np.argsort(tkeys, kind="stable")
    tkeys_sorted = tkeys[torder]
    cell_keys, cell_start = np.unique(tkeys_sorted, return_index=True)
    cell_end = np.append(cell_start[1:], n)
    # The neighbouring cells are (2 reach + 1)^2 runs of cells consecutive in key order (z fastest).
    span = range(-reach, reach + 1)
    runs = np.array([(a * dims[1] + b) * dims[2] for a in span for b in span])
    lo_keys = cell_keys[:, None] + runs[None, :] - reach
    run_lo = np.searchsorted(skeys_sorted, lo_keys, "left")
    run_hi = np.searchsorted(skeys_sorted, lo_keys + 2 * reach, "right")
    inv2v = [0.5 / v for v in variances]
    norm = [1.0 / (2.0 * math.pi * v) for v in variances]
    pairs = 0
    for k in range(len(cell_keys)):
        src = np.concatenate([np.arange(a, b) for a, b in zip(run_lo[k], run_hi[k]) if b > a])
        if src.size == 0:
            continue
        centre = lo + cell * (np.array(np.unravel_index(cell_keys[k], dims)) - reach + 0.5)
        s_pos = spos[src] - centre
        s_sq = np.einsum("ij,ij->i", s_pos, s_pos)
        s_cols = smass[src]
        if smom is not None:
            s_mom = smom[src]  # (s, c, 3)
            s_pm = np.einsum("sk,sck->sc", s_pos, s_mom)  # p . M
            s_cols = np.concatenate([s_cols, s_mom.reshape(len(src), -1), s_pm], axis=1)
        t_all = torder[cell_start[k] : cell_end[k]]
        step = max(1, 1_000_000 // src.size)
        for t0 in range(0, t_all.size, step):
            t_idx = t_all[t0 : t0 + step]
            t_pos = targets[t_idx] - centre
            t_sq = np.einsum("ij,ij->i", t_pos, t_pos)
            pairs += t_idx.size * src.size
            for gi in range(len(variances)):
                g = t_pos @ s_pos.T
                g *= 2.0 * inv2v[gi]
                g -= (t_sq * inv2v[gi])[:, None]
                g -= (s_sq * inv2v[gi])[None, :]
                np.minimum(g, 0.0, out=g)
                np.exp(g, out=g)
                gm = g @ s_cols
                if smom is None:
                    out[gi, t_idx] = gm * norm[gi]
                else:
                    base = gm[:, :c]
                    xm = np.einsum("tk,tck->tc", t_pos, gm[:, c : 4 * c].reshape(-1, c, 3))
                    out[gi, t_idx] = (base + (xm - gm[:, 4 * c :]) * (2.0 * inv2v[gi])) * norm[gi]
    return out, pairs


def _merge_sources(points, mass, cell):
    """Merge points into grid cells of size ``cell``.

    Each cell becomes one source at the vertex nearest its area-weighted centroid (a point on the
    surface: a centroid of a curved patch lies inside the surface, which would shorten the
    chords), carrying the summed ``mass`` columns (area, area x irradiance) and their first
    moments about that vertex, so the merged sum is exact to first order in the cell size.
    Returns (positions (k, 3), mass (k, c), moments (k, c, 3)).
    """
    area = mass[:, 0]
    lo = points.min(axis=0)
    q = np.floor((points - lo) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    keys = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    k = uniq.size
    a = np.bincount(inv, area, k)
    safe = np.where(a > 0, a, 1.0)
    centroid = np.stack([np.bincount(inv, area * points[:, j], k) for j in range(3)], axis=1) / safe[:, None]
    d2 = ((points - centroid[inv]) ** 2).sum(axis=1)
    order = np.lexsort((d2, inv))
    first = np.concatenate([[True], inv[order][1:] != inv[order][:-1]])
    rep = np.empty(k, dtype=np.int64)
    rep[inv[order][first]] = order[first]
    pos = points[rep]
    rel = points - pos[inv]  # (n, 3)
    c = mass.shape[1]
    summed = np.stack([np.bincount(inv, mass[:, j], k) for j in range(c)], axis=1)
    mom = np.stack([np.stack([np.bincount(inv, mass[:, j] * rel[:, d], k) for d in range(3)], axis=1)
                    for j in range(c)], axis=1)  # (k, c, 3)
    keep = a > 0
    return pos[keep], summed[keep], mom[keep]


def surface_diffusion(vertices_mm, faces, irradiance, profile: Profile = DEON_SKIN, *, max_distance_mm=None,
                      samples=None, cutoff_sigmas: float = CUTOFF_SIGMAS, return_stats: bool = False):
    """Diffuse radiance at every vertex: the irradiance convolved with the profile over the surface.

    ``vertices_mm`` (n, 3) in millimetres; ``faces`` (m, 3) triangles or (m, 4) quads (the
    vertex areas come from them; vertices in no face carry no area but still receive light);
    ``irradiance`` (n,) or (n, 3) at the vertices (e.g. saturate(N.L) for a sun).
    ``max_distance_mm``: if given, the neighbour cut-off (chord, mm) for every Gaussian instead
    of ``cutoff_sigmas`` * sigma_i.  ``samples``: source points per standard deviation in merged
    passes (None: 8; ``inf``: never merge, every pair exact).  Distances are Euclidean chords.

    Returns float64 (n, 3) = sum_i w_i N_i / sum_i w_i D_i per channel (module docstring), with
    the self term of unresolved Gaussians handled by flat-surface closure.  A vertex that no
    Gaussian reaches (no area, no neighbour) returns its own irradiance.  With
    ``return_stats=True`` returns ``(radiance, stats)``, stats a dict with ``pairs`` evaluated,
    per-Gaussian ``passes`` (sigma, cut-off, sources, merged) and ``seconds``.
    """
    t0 = time.perf_counter()
    x = np.asarray(vertices_mm, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"vertices_mm must have shape (n, 3), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("vertices_mm must be finite")
    n = len(x)
    e = np.asarray(irradiance, dtype=np.float64)
    if e.shape == (n,):
        e = np.repeat(e[:, None], 3, axis=1)
    if e.shape != (n, 3):
        raise ValueError(f"irradiance must have shape ({n},) or ({n}, 3), got {e.shape}")
    f = np.asarray(faces)
    if f.size and (f.min() < 0 or f.max() >= n):
        raise ValueError("faces index vertices out of range")
    area = vertex_areas(x, f) if f.size else np.zeros(n)
    q = SAMPLES_PER_SIGMA if samples is None else float(samples)
    if not q > 0:
        raise ValueError("samples must be > 0")
    var = profile.variance_array
    rgb = profile.weight_array
    numer = np.zeros((var.size, n, 3))
    denom = np.zeros((var.size, n))
    stats = {"pairs": 0, "passes": []}
    if n == 0:
        out = np.zeros((0, 3))
        return (out, stats) if return_stats else out
    positive = area[area > 0]
    spacing = math.sqrt(float(np.median(positive))) if positive.size else 0.0
    ea = e * area[:, None]
    own_mass = np.concatenate([area[:, None], ea], axis=1)  # (n, 4): area, area * E
    # One pass per Gaussian: its own cut-off, and merged sources where it is wide enough.
    for gi, v in enumerate(var):
        sigma = math.sqrt(v)
        cutoff = float(max_distance_mm) if max_distance_mm is not None else cutoff_sigmas * sigma
        cell = sigma / q
        merged = math.isfinite(cell) and spacing > 0 and cell >= 2.0 * spacing
        if merged:
            src, mass, moments = _merge_sources(x, own_mass, cell)
        else:
            src, mass, moments = x, own_mass, None
        t_pass = time.perf_counter()
        # Grid cells of half the cut-off, but large enough to hold ~10 vertices each, so that the
        # Python loop over cells stays short (about n / 10 iterations at most).
        grid_cell = max(0.5 * cutoff, 3.5 * spacing)
        sums, pairs = _gaussian_sums(x, src, mass, cutoff, [v], grid_cell, moments)
        stats["pairs"] += pairs
        stats["passes"].append({"sigma_mm": sigma, "cutoff_mm": cutoff, "sources": len(src), "merged": merged,
                                "pairs": pairs, "seconds": time.perf_counter() - t_pass})
        d_i, n_i = sums[0, :, 0], sums[0, :, 1:]
        if not merged:
            # Remove the vertex's own (point) term, then add the self term of the docstring.
            point = area / (2.0 * math.pi * v)
            d_i = d_i - point
            n_i = n_i - point[:, None] * e
            m_self = np.minimum(point, np.maximum(0.0, 1.0 - d_i))
            d_i = d_i + m_self
            n_i = n_i + m_self[:, None] * e
        denom[gi] = d_i
        numer[gi] = n_i
    num_rgb = np.einsum("gnc,gc->nc", numer, rgb)
    den_rgb = np.einsum("gn,gc->nc", denom, rgb)
    out = np.where(den_rgb > 0, num_rgb / np.where(den_rgb > 0, den_rgb, 1.0), e)
    stats["seconds"] = time.perf_counter() - t0
    return (out, stats) if return_stats else out


# ---------------------------------------------------------------------------------------------
# convergence on a sphere
# ---------------------------------------------------------------------------------------------

def convergence(radius_mm: float = 2.0, levels=(3, 4, 5, 6), profile: Profile = DEON_SKIN, *, samples=None,
                light=(0.0, 0.0, 1.0)) -> list:
    """:func:`surface_diffusion` on icospheres of radius ``radius_mm`` against :func:`sphere_reference`.

    One row per subdivision level (vertices x4 per level): ``level``, ``vertices``,
    ``spacing_mm`` (median edge length), ``max_error`` and ``rms_error`` (over vertices and
    channels, linear RGB with albedo 1 and light 1), ``seconds`` (surface_diffusion only) and
    ``pairs``.  The light is a sun along ``light``; the irradiance at each vertex uses the exact
    sphere normal (the vertex lies on the sphere), so the error is the integrator's alone.
    """
    from . import meshgen

    direction = np.asarray(light, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    rows = []
    for level in levels:
        v, f = meshgen.icosphere(radius_mm, int(level))
        normal = v / np.linalg.norm(v, axis=1, keepdims=True)
        ndotl = normal @ direction
        t0 = time.perf_counter()
        got, stats = surface_diffusion(v, f, sphere_irradiance(ndotl), profile, samples=samples, return_stats=True)
        seconds = time.perf_counter() - t0
        ref = sphere_reference(ndotl, radius_mm, profile)
        err = got - ref
        edges = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
        rows.append({
            "level": int(level),
            "vertices": len(v),
            "spacing_mm": float(np.median(edges)),
            "max_error": float(np.abs(err).max()),
            "rms_error": float(np.sqrt(np.mean(err * err))),
            "seconds": seconds,
            "pairs": stats["pairs"],
        })
    return rows
