"""A ground truth that contains the normal map's detail: texture-space diffusion (numpy only, no bpy).

The reference that pre-integration with softened normals approximates is the irradiance diffused
over the surface (d'Eon & Luebke 2007, GPU Gems 3 ch. 14): the irradiance of the *detailed*
normal, saturate(N_detail.L) x visibility, convolved with the sum-of-Gaussians profile over the
surface in millimetres.  Here it is evaluated per texel of the mesh's UV layout:

1. :func:`texels_from_mesh` puts one surface point at the centre of every covered texel of a
   ``size`` x ``size`` layout (``uvraster.rasterize``): its position, smooth normal and tangent
   frame interpolated barycentrically from the triangle's corners, as a shader interpolates them,
   and the area it stands for, mm^2 = the triangle's 3-D area over its area in texels (the UV
   Jacobian, so the per-texel stretch comes from the mesh and its UVs).
2. :func:`sample_texture` reads the tangent-space normal map at each texel's UV (bilinear, texel
   centres at (i + 0.5) / W, Blender's Image Texture with Linear interpolation);
   :func:`decode_tangent_normals` turns it into the world-space detailed normal exactly as
   Blender's Normal Map node does: normalize(t.x T + t.y sign (N x T) + t.z N), t = 2 c - 1.
3. The caller multiplies saturate(N_detail.L) by a visibility (ray casts, or a renderer's
   shadows) to get the irradiance per texel.
4. :func:`point_diffusion` convolves it with the profile over the texels taken as a point cloud
   with area weights, the quadrature of ``groundtruth.surface_diffusion`` (same grid hash, same
   merged sources for wide Gaussians, same self term for Gaussians narrower than the texel
   spacing), with any number of irradiance columns in one pass.

Why a point cloud.  Light diffuses across a UV seam as it does across the skin, so the
neighbourhood of a texel must come from the surface, not from its UV island.  Points are
neighbours by their Euclidean (chord) distance in mm, whatever island they belong to, which is
the same chord model as ``groundtruth`` (and Penner's ring): at the profile's reach (6 sigma of
the widest Gaussian is 16 mm, most of the weight within 3 mm) the chord and the geodesic differ
by d^3 / (24 r^2), under 1 % of d for r >= 10 mm at d = 3 mm.  Where two sheets of skin come
closer than the profile's reach (an ear's front and back, closed eyelids, lips), the chord lets
light cross between them, as it does in ``groundtruth``: a different model of those places, not
a quadrature error.

Comparing with a rendered frame: :func:`texture_image` scatters per-texel values into a UV image
(gutters filled), :func:`lookup` reads it bilinearly at each pixel's UV (an Emission render of the
UV coordinates gives those), :func:`box_down` averages supersampled frames, and
:func:`frame_errors` / :func:`convergence_rows` give the figures.

The sphere case (:func:`uv_sphere`, :func:`bump_normals`, :func:`sphere_case`) checks the whole
chain against the existing per-vertex integrator: a lat-long UV sphere (one seam, two poles) with
a synthetic normal map of a known bump pattern, against ``groundtruth.surface_diffusion`` on a
fine icosphere whose vertices carry the same analytic detailed normals.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from skin_shading.core import uvraster
from skin_shading.core.profile import DEON_SKIN, Profile

from . import accuracy, groundtruth

__all__ = [
    "Texels",
    "aggregate",
    "box_down",
    "bump_normals",
    "cone_directions",
    "cone_rim",
    "convergence_rows",
    "decode_tangent_normals",
    "encode_tangent_normals",
    "frame_errors",
    "lookup",
    "point_diffusion",
    "sample_texture",
    "sphere_case",
    "sphere_convergence",
    "sphere_normal_map",
    "sphere_texels",
    "texels_from_mesh",
    "texture_image",
    "uv_sphere",
    "width_10_90",
]

#: Source points per standard deviation when a wide Gaussian's sources are merged (groundtruth uses 8; with
#: the first-moment correction a cell of sigma / 4 blurs the Gaussian by 1 / (12 x 16) = 0.5 % of its variance,
#: and it halves the pairs of the widest passes).
SAMPLES_PER_SIGMA = 4.0
#: A Gaussian's sources are merged into cells of sigma / samples when a cell holds at least this many
#: texel spacings (groundtruth merges at 2 vertex spacings; texels are a regular grid, so one is enough).
MERGE_SPACINGS = 1.0
#: Neighbour cut-off in standard deviations of each Gaussian.
CUTOFF_SIGMAS = groundtruth.CUTOFF_SIGMAS


# ---------------------------------------------------------------------------------------------
# texels of a UV layout
# ---------------------------------------------------------------------------------------------


@dataclass
class Texels:
    """One surface point per covered texel of a ``size`` x ``size`` UV layout.

    ``index`` (n,) flat texel index row * size + column (row 0 at the bottom, Blender's images);
    ``uv`` (n, 2) the texel centres; ``face`` (n,) and ``bary`` (n, 3) the triangle and its corner
    weights; ``position_mm`` (n, 3); ``normal`` (n, 3) the unit smooth normal; ``tangent`` (n, 3)
    the interpolated tangent (not renormalised, as a shader reads it) and ``sign`` (n,) the
    bitangent sign; ``area_mm2`` (n,) the surface area the texel stands for.
    """

    size: int
    index: np.ndarray
    uv: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    position_mm: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    sign: np.ndarray
    area_mm2: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @property
    def spacing_mm(self) -> float:
        """Typical distance between neighbouring texel points: sqrt of the median texel area."""
        return float(math.sqrt(np.median(self.area_mm2))) if len(self.index) else 0.0

    def subset(self, keep) -> Texels:
        """The texels where ``keep`` (bool (n,) or indices) holds."""
        keep = np.asarray(keep)
        return Texels(
            self.size,
            *(
                a[keep]
                for a in (
                    self.index,
                    self.uv,
                    self.face,
                    self.bary,
                    self.position_mm,
                    self.normal,
                    self.tangent,
                    self.sign,
                    self.area_mm2,
                )
            ),
        )


def _unit(v):
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


def texels_from_mesh(
    vertices_mm, triangles, corner_uv, corner_normals, corner_tangents, corner_signs, size: int, keep=None
) -> Texels:
    """Surface points at the covered texel centres of a ``size`` x ``size`` layout (module docstring, step 1).

    ``vertices_mm`` (n, 3); ``triangles`` (m, 3) vertex indices; per triangle corner ``corner_uv``
    (m, 3, 2), ``corner_normals`` (m, 3, 3) (the shading normals), ``corner_tangents`` (m, 3, 3) and
    ``corner_signs`` (m, 3) (MikkTSpace's, as Blender's ``calc_tangents`` gives them).  A texel
    belongs to the triangle that covers its centre (``uvraster``'s fill rule; where the layout
    overlaps itself the later triangle wins and the other sheet has no texel there).  ``keep``: a
    function of the positions (n, 3) returning which texels to keep (bool (n,)), applied before the
    normals and frames are interpolated (memory for large layouts).
    """
    size = int(size)
    v = np.asarray(vertices_mm, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    cuv = np.asarray(corner_uv, dtype=np.float64)
    m = len(tri)
    if cuv.shape != (m, 3, 2):
        raise ValueError(f"corner_uv must be (m, 3, 2) for m = {m} triangles, got {cuv.shape}")
    raster = uvraster.rasterize(cuv.reshape(-1, 2), np.arange(3 * m).reshape(m, 3), (size, size))
    index = np.flatnonzero(raster.mask)
    face = raster.face.reshape(-1)[index].astype(np.int64)
    bary = raster.bary.reshape(-1, 3)[index].astype(np.float64)

    def interpolate(corner):
        return np.einsum("nk,nkc->nc", bary, np.asarray(corner, dtype=np.float64)[face])

    p = v[tri]  # (m, 3, 3)
    position = np.einsum("nk,nkc->nc", bary, p[face])
    if keep is not None:
        kept = np.asarray(keep(position), dtype=bool)
        index, face, bary, position = index[kept], face[kept], bary[kept], position[kept]
    normal = _unit(interpolate(corner_normals))
    tangent = interpolate(corner_tangents)
    sign = np.where(
        np.einsum("nk,nk->n", bary, np.asarray(corner_signs, dtype=np.float64)[face]) < 0, -1.0, 1.0
    )
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    t = cuv * size
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area_uv = 0.5 * np.abs(
        e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    )  # texels^2; > 0 where a texel is covered
    area = area3[face] / area_uv[face]
    rows, cols = np.divmod(index, size)
    uv = np.stack([(cols + 0.5) / size, (rows + 0.5) / size], axis=1)
    return Texels(size, index, uv, face, bary, position, normal, tangent, sign, area)


def aggregate(texels: Texels, values, factor: int):
    """Sub-sampled texels (a layout ``factor`` times finer) merged into the texels of the coarser layout.

    Each coarse texel becomes one source carrying the summed area of its covered sub-texels, the
    area-weighted mean of ``values`` (n,) or (n, k) over them (the irradiance averaged over the texel,
    not sampled at its centre: a shadow edge or a bump inside the texel counts with its share of the
    area) and their area-weighted centroid as its position.  Returns (positions (t, 3), areas (t,),
    values (t, k), flat coarse texel index (t,)).
    """
    vals = np.asarray(values, dtype=np.float64)
    vals = vals[:, None] if vals.ndim == 1 else vals
    fine = texels.size
    if factor == 1:
        return texels.position_mm, texels.area_mm2, vals, texels.index
    if fine % factor:
        raise ValueError(f"layout {fine} is not a multiple of {factor}")
    rows, cols = np.divmod(texels.index, fine)
    coarse = (rows // factor) * (fine // factor) + cols // factor
    keys, inverse = np.unique(coarse, return_inverse=True)
    inverse = inverse.reshape(-1)
    a = texels.area_mm2
    area = np.bincount(inverse, a, len(keys))
    safe = np.where(area > 0, area, 1.0)
    position = np.stack([np.bincount(inverse, a * texels.position_mm[:, j], len(keys)) for j in range(3)], 1)
    mean = np.stack([np.bincount(inverse, a * vals[:, j], len(keys)) for j in range(vals.shape[1])], 1)
    return position / safe[:, None], area, mean / safe[:, None], keys


# ---------------------------------------------------------------------------------------------
# the normal map
# ---------------------------------------------------------------------------------------------


def sample_texture(image, uv, *, repeat: bool = True) -> np.ndarray:
    """Bilinear samples of ``image`` (H, W, C), row 0 at the bottom, at ``uv`` (n, 2): (n, C) float64.

    Texel (i, j) has its centre at ((i + 0.5) / W, (j + 0.5) / H), as Blender's Image Texture node
    with Linear interpolation; ``repeat`` wraps around the edges (its default extension), else
    the edge texels are extended.
    """
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    h, w = img.shape[:2]
    q = np.asarray(uv, dtype=np.float64)
    x = q[:, 0] * w - 0.5
    y = q[:, 1] * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    if repeat:
        xa, xb, ya, yb = x0 % w, (x0 + 1) % w, y0 % h, (y0 + 1) % h
    else:
        xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
        ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    f = img.astype(np.float64, copy=False)
    return (f[ya, xa] * (1 - fx) + f[ya, xb] * fx) * (1 - fy) + (f[yb, xa] * (1 - fx) + f[yb, xb] * fx) * fy


def decode_tangent_normals(encoded, normal, tangent, sign) -> np.ndarray:
    """World-space detailed normals from tangent-space colours ``encoded`` (n, 3) in [0, 1] (OpenGL, +Y up).

    As Blender's Normal Map node (strength 1): t = 2 c - 1 (not renormalised), B = sign (N x T),
    normalize(t.x T + t.y B + t.z N), with N the unit smooth normal and T the interpolated tangent.
    """
    t = 2.0 * np.asarray(encoded, dtype=np.float64)[:, :3] - 1.0
    n = np.asarray(normal, dtype=np.float64)
    tan = np.asarray(tangent, dtype=np.float64)
    b = np.asarray(sign, dtype=np.float64)[:, None] * np.cross(n, tan)
    return _unit(t[:, 0:1] * tan + t[:, 1:2] * b + t[:, 2:3] * n)


def encode_tangent_normals(detailed, normal, tangent, sign) -> np.ndarray:
    """The colours (n, 3) in [0, 1] that :func:`decode_tangent_normals` turns back into ``detailed``.

    Solves t from the (generally non-orthonormal) frame [T, B, N], so the round trip is exact; the
    result is scaled to unit length only where it would leave [-1, 1]."""
    n = np.asarray(normal, dtype=np.float64)
    tan = np.asarray(tangent, dtype=np.float64)
    b = np.asarray(sign, dtype=np.float64)[:, None] * np.cross(n, tan)
    frame = np.stack([tan, b, n], axis=2)  # columns T, B, N
    t = np.linalg.solve(frame, np.asarray(detailed, dtype=np.float64)[..., None])[..., 0]
    t /= np.maximum(np.abs(t).max(axis=1, keepdims=True), 1.0)
    return 0.5 * t + 0.5


# ---------------------------------------------------------------------------------------------
# diffusion over a point cloud
# ---------------------------------------------------------------------------------------------


def point_diffusion(
    points_mm,
    areas_mm2,
    values,
    profile: Profile = DEON_SKIN,
    *,
    targets=None,
    target_points=None,
    target_values=None,
    samples: float = SAMPLES_PER_SIGMA,
    merge_spacings: float = MERGE_SPACINGS,
    cutoff_sigmas: float = CUTOFF_SIGMAS,
    return_stats: bool = False,
):
    """The profile convolution of ``values`` over points with area weights (``groundtruth.surface_diffusion``'s
    quadrature, without faces).

    ``points_mm`` (n, 3); ``areas_mm2`` (n,) the area each point stands for; ``values`` (n,) or
    (n, k): k irradiance columns diffused together (one pass of Gaussians serves them all).
    ``targets``: indices of the points to evaluate at (default all); every point is a source.  Or
    ``target_points`` (t, 3) with their own ``target_values`` (t, k): other points of the surface (a
    rendered pixel's), which are not sources; their self term is then the closure alone,
    max(0, 1 - the sources' mass), carrying the target's own value.
    Per Gaussian i: sources within ``cutoff_sigmas`` sigma_i; when sigma_i / ``samples`` is at least
    ``merge_spacings`` point spacings the sources are merged into cells of that size with their
    first moments (``groundtruth._merge_sources``); otherwise every pair is summed and the point's
    own term is replaced by the flat-surface closure min(A / 2 pi v, max(0, 1 - neighbours' mass)).

    Returns float64 (len(targets), k, 3) = sum_i w_ic N_i / sum_i w_ic D_i (or (len(targets), 3)
    for 1-D ``values``); with ``return_stats`` also a dict (``passes``, ``pairs``, ``seconds``).
    """
    t0 = time.perf_counter()
    x = np.asarray(points_mm, dtype=np.float64)
    area = np.asarray(areas_mm2, dtype=np.float64)
    e = np.asarray(values, dtype=np.float64)
    scalar = e.ndim == 1
    if scalar:
        e = e[:, None]
    n = len(x)
    if x.shape != (n, 3) or area.shape != (n,) or e.shape[0] != n or e.ndim != 2:
        raise ValueError(
            f"points (n, 3), areas (n,) and values (n[, k]) must match: {x.shape}, {area.shape}, {e.shape}"
        )
    if not (np.isfinite(x).all() and np.isfinite(area).all() and (area >= 0).all() and np.isfinite(e).all()):
        raise ValueError("points, areas and values must be finite, areas >= 0")
    external = target_points is not None
    if external:
        xt = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
        et = np.asarray(target_values, dtype=np.float64).reshape(len(xt), -1)
        if et.shape[1] != e.shape[1] or not (np.isfinite(xt).all() and np.isfinite(et).all()):
            raise ValueError(f"target_values must be finite and have the values' {e.shape[1]} columns")
        tgt = np.arange(len(xt))
    else:
        tgt = np.arange(n) if targets is None else np.asarray(targets, dtype=np.int64).reshape(-1)
    k = e.shape[1]
    var = profile.variance_array
    rgb = profile.weight_array
    stats = {"pairs": 0, "passes": []}
    if len(tgt) == 0:
        out = np.zeros((0, k, 3))
        return (out[:, 0] if scalar else out, stats) if return_stats else (out[:, 0] if scalar else out)
    positive = area[area > 0]
    spacing = math.sqrt(float(np.median(positive))) if positive.size else 0.0
    mass = np.concatenate([area[:, None], area[:, None] * e], axis=1)  # (n, 1 + k)
    if not external:
        xt, at, et = x[tgt], area[tgt], e[tgt]
    numer = np.zeros((len(tgt), k, 3))
    denom = np.zeros((len(tgt), 3))
    for gi, v in enumerate(var):
        sigma = math.sqrt(v)
        cutoff = cutoff_sigmas * sigma
        cell = sigma / float(samples)
        merged = spacing > 0 and cell >= merge_spacings * spacing
        if merged:
            src, smass, moments = groundtruth._merge_sources(x, mass, cell)
        else:
            src, smass, moments = x, mass, None
        start = time.perf_counter()
        sums, pairs = groundtruth._gaussian_sums(
            xt, src, smass, cutoff, [v], max(0.5 * cutoff, 3.5 * spacing), moments
        )
        d_i, n_i = sums[0, :, 0], sums[0, :, 1:]
        if not merged and external:
            own = np.maximum(0.0, 1.0 - d_i)
            d_i = d_i + own
            n_i = n_i + own[:, None] * et
        elif not merged:
            point = at / (2.0 * math.pi * v)
            d_i = d_i - point
            n_i = n_i - point[:, None] * et
            own = np.minimum(point, np.maximum(0.0, 1.0 - d_i))
            d_i = d_i + own
            n_i = n_i + own[:, None] * et
        numer += n_i[:, :, None] * rgb[gi][None, None, :]
        denom += d_i[:, None] * rgb[gi][None, :]
        stats["pairs"] += pairs
        stats["passes"].append(
            {
                "sigma_mm": sigma,
                "merged": bool(merged),
                "sources": len(src),
                "pairs": pairs,
                "seconds": time.perf_counter() - start,
            }
        )
    safe = np.where(denom > 0, denom, 1.0)
    out = np.where(denom[:, None, :] > 0, numer / safe[:, None, :], et[:, :, None])
    stats["seconds"] = time.perf_counter() - t0
    if scalar:
        out = out[:, 0]
    return (out, stats) if return_stats else out


# ---------------------------------------------------------------------------------------------
# texture <-> frame
# ---------------------------------------------------------------------------------------------


def texture_image(size: int, index, values, gutter: int = 2) -> np.ndarray:
    """Per-texel ``values`` (n,) or (n, C) at flat texel ``index`` scattered into a (size, size, C) float64
    image, NaN where no texel has a value, ``gutter`` rings around the covered texels filled with the
    mean of their neighbours (``uvraster.dilate``), so bilinear reads at island borders stay finite."""
    vals = np.asarray(values, dtype=np.float64)
    vals = vals[:, None] if vals.ndim == 1 else vals
    img = np.full((size * size, vals.shape[1]), np.nan)
    img[np.asarray(index)] = vals
    img = img.reshape(size, size, -1)
    mask = np.isfinite(img).all(axis=2)
    if gutter > 0 and mask.any():
        filled = uvraster.dilate(np.where(mask[..., None], img, 0.0), mask, gutter, return_mask=True)
        img = np.where(filled[1][..., None], filled[0], np.nan)
    return img


def lookup(image, uv, *, wrap_u: bool = False) -> np.ndarray:
    """Bilinear read of ``image`` (H, W, C) at ``uv`` (n, 2) (Blender's texel centres, edges extended, or
    wrapped around in u with ``wrap_u``), ignoring NaN texels (the weights of the finite ones
    renormalised; NaN where all four are NaN)."""
    img = np.asarray(image, dtype=np.float64)
    if wrap_u:
        w = img.shape[1]
        img = np.concatenate([img[:, -1:], img, img[:, :1]], axis=1)
        q = np.asarray(uv, dtype=np.float64)
        uv = np.stack([(q[:, 0] % 1.0 * w + 1.0) / (w + 2.0), q[:, 1]], axis=1)
    valid = np.isfinite(img).all(axis=2).astype(np.float64)
    zero = np.where(np.isfinite(img), img, 0.0)
    num = sample_texture(zero * valid[..., None], uv, repeat=False)
    den = sample_texture(valid, uv, repeat=False)[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den[:, None] > 1e-9, num / np.where(den > 1e-9, den, 1.0)[:, None], np.nan)


def box_down(frame, factor: int) -> np.ndarray:
    """Average ``factor`` x ``factor`` blocks of ``frame`` (H, W[, C]); H and W must be multiples of factor."""
    f = np.asarray(frame, dtype=np.float64)
    if factor == 1:
        return f
    h, w = f.shape[:2]
    if h % factor or w % factor:
        raise ValueError(f"frame {h}x{w} is not a multiple of {factor}")
    return f.reshape(h // factor, factor, w // factor, factor, *f.shape[2:]).mean(axis=(1, 3))


def frame_errors(pixels, truth, mask) -> dict:
    """RMSE, maximum and mean CIEDE2000 of ``pixels`` against ``truth`` (linear RGB) over ``mask``, and
    the pixel count."""
    a = np.asarray(pixels, dtype=np.float64)[mask][..., :3]
    b = np.asarray(truth, dtype=np.float64)[mask][..., :3]
    if a.size == 0:
        return {"rmse": float("nan"), "max": float("nan"), "de00": float("nan"), "pixels": 0}
    return {
        "rmse": accuracy.rmse(a, b),
        "max": accuracy.max_abs(a, b),
        "de00": float(np.mean(accuracy.ciede2000(a, b))),
        "pixels": int(a.shape[0]),
    }


def convergence_rows(frames: dict, reference, masks) -> list:
    """How the reference moves with its texture resolution.

    ``frames`` {texture size: frame (H, W, 3)}, ``reference`` the size the comparison uses,
    ``masks`` {region name: (H, W) bool}.  One row per other size: ``size``, and per region
    ``rmse`` / ``max`` of that frame against the reference frame; sizes in increasing order.
    """
    ref = frames[reference]
    rows = []
    for size in sorted(frames):
        if size == reference:
            continue
        row = {"size": int(size), "reference": int(reference)}
        for name, mask in masks.items():
            e = frame_errors(frames[size], ref, mask)
            row[name] = {"rmse": e["rmse"], "max": e["max"]}
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
# a soft key light: directions over a sun's disc, the penumbra's width
# ---------------------------------------------------------------------------------------------

#: The golden angle (radians): successive spiral points turn by it, so any N of them spread evenly.
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _frame_around(axis):
    """Two unit vectors perpendicular to the unit ``axis`` and to each other."""
    axis = _unit(np.asarray(axis, dtype=np.float64))
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(axis, helper))
    return axis, u, np.cross(axis, u)


def cone_directions(axis, angle: float, count: int) -> np.ndarray:
    """(count, 3) unit directions spread uniformly in solid angle over a sun's disc: the cone of angular
    *diameter* ``angle`` (radians, Blender's ``SunLight.angle``) around the unit ``axis`` (towards the sun).

    A Vogel spiral in (1 - cos alpha, azimuth): point k sits at 1 - cos alpha = (k + 1/2) / count of the cap's
    1 - cos(angle / 2), turned by k golden angles.  Deterministic and stratified, so the visible fraction of
    the disc converges faster than with random points (a straight edge across the disc: see
    tests/test_texture_truth.py).  ``count`` 1 or ``angle`` 0 gives the axis alone (a hard light)."""
    axis, u, v = _frame_around(axis)
    if count <= 1 or angle <= 0.0:
        return axis[None, :]
    cap = 1.0 - math.cos(0.5 * angle)
    k = np.arange(count)
    cos_alpha = 1.0 - (k + 0.5) / count * cap
    sin_alpha = np.sqrt(np.maximum(0.0, 1.0 - cos_alpha**2))
    phi = k * GOLDEN_ANGLE
    return (cos_alpha[:, None] * axis + sin_alpha[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))


def cone_rim(axis, angle: float, count: int) -> np.ndarray:
    """(count + 1, 3): the cone's axis and ``count`` directions evenly around its rim (half-angle angle / 2).

    Where all of them agree (all blocked or all free), a straight occluder edge can still cut the disc only
    between two neighbouring rim points, hiding at most the circular segment between them: a fraction
    (2 pi / count - sin(2 pi / count)) / (2 pi) of the disc (0.4 % for 12 points)."""
    axis, u, v = _frame_around(axis)
    half = 0.5 * angle
    phi = 2.0 * math.pi * np.arange(count) / count
    rim = math.cos(half) * axis + math.sin(half) * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    return np.vstack([axis[None, :], rim])


def rim_shortcut_error(count: int) -> float:
    """The largest visible fraction :func:`cone_rim`'s test can miss for a straight edge (see there)."""
    step = 2.0 * math.pi / count
    return (step - math.sin(step)) / (2.0 * math.pi)


def width_10_90(distance_mm, visibility) -> dict:
    """The 10-90 % width of a shadow edge sampled along a line: ``distance_mm`` increasing (arc length along
    the surface), ``visibility`` in [0, 1] rising from shadow to light.  The crossings are those nearest the
    profile's 50 % point (linear interpolation between samples), so a second edge further along the line does
    not count.  Returns {"width", "x10", "x50", "x90"} in mm; NaN where the profile does not reach 10 % and
    90 % (a line too short, or no edge)."""
    s = np.asarray(distance_mm, dtype=np.float64)
    v = np.asarray(visibility, dtype=np.float64)

    def crossing(level, start, step):
        i = start
        while 0 <= i + step < len(v) and 0 <= i < len(v):
            a, b = v[i], v[i + step]
            if (a - level) * (b - level) <= 0 and a != b:
                return s[i] + (level - a) / (b - a) * (s[i + step] - s[i])
            i += step
        return float("nan")

    nan = {"width": float("nan"), "x10": float("nan"), "x50": float("nan"), "x90": float("nan")}
    # The edge's middle: the first sample at or above 50 % after the first one below it.
    below = np.flatnonzero(v < 0.5)
    if not below.size:
        return nan
    rising = np.flatnonzero(v[below[0]:] >= 0.5)
    if not rising.size:
        return nan
    middle = int(below[0] + rising[0])
    x50 = crossing(0.5, middle - 1, 1)
    x10 = crossing(0.1, middle, -1)  # from the interval around the middle on: a step gives its spacing
    x90 = crossing(0.9, middle - 1, 1)
    return {"width": x90 - x10, "x10": x10, "x50": x50, "x90": x90}


# ---------------------------------------------------------------------------------------------
# the sphere case: a lat-long UV sphere with a synthetic normal map
# ---------------------------------------------------------------------------------------------


def uv_sphere(radius_mm: float, segments: int = 128, rings: int = 64) -> dict:
    """A lat-long UV sphere as per-corner arrays for :func:`texels_from_mesh`.

    u = azimuth / 2 pi (one seam, at azimuth 0, where the corners of the two sides have u = 0 and
    u = 1), v = 1 - polar angle / pi (v = 1 at +Z).  Shading normals are the exact sphere normals
    at the vertices; tangents the unit d P / d u (at the poles, that of the corner's own u); signs
    +1 (the frame T, B = N x T, N is right-handed with B along +v).
    Returns {"vertices", "triangles", "corner_uv", "corner_normals", "corner_tangents", "corner_signs"}.
    """
    s, r = int(segments), int(rings)
    theta = np.linspace(0.0, math.pi, r + 1)  # polar angle per ring of vertices
    phi_u = np.linspace(0.0, 1.0, s + 1)  # u per column (the last column is the seam's other side)
    # Vertices: the two poles and (r - 1) rings of s vertices.
    ring_theta = theta[1:-1]
    phi = 2 * math.pi * phi_u[:-1]
    ring_pts = np.stack(
        [
            np.sin(ring_theta)[:, None] * np.cos(phi)[None, :],
            np.sin(ring_theta)[:, None] * np.sin(phi)[None, :],
            np.repeat(np.cos(ring_theta)[:, None], s, axis=1),
        ],
        axis=2,
    ).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 0.0, 1.0]], ring_pts, [[0.0, 0.0, -1.0]]])
    vertices = radius_mm * unit
    north, south = 0, len(unit) - 1

    def vid(ring, col):  # ring 0..r, col 0..s (col s is col 0)
        if ring == 0:
            return north
        if ring == r:
            return south
        return 1 + (ring - 1) * s + (col % s)

    tris, cuv = [], []
    for ring in range(r):
        for col in range(s):
            corners = [(ring, col), (ring + 1, col), (ring + 1, col + 1), (ring, col + 1)]
            quads = [(corners[0], corners[1], corners[2]), (corners[0], corners[2], corners[3])]
            for tri in quads:
                ids = [vid(a, b) for a, b in tri]
                if len(set(ids)) < 3:
                    continue  # the degenerate half of a pole quad
                tris.append(ids)
                uvs = []
                for a, b in tri:
                    u = phi_u[b]
                    if a in (0, r):  # a pole: the middle of its column, so the UV triangle is not degenerate
                        u = 0.5 * (phi_u[col] + phi_u[col + 1])
                    uvs.append((u, 1.0 - theta[a] / math.pi))
                cuv.append(uvs)
    tris = np.array(tris, dtype=np.int64)
    cuv = np.array(cuv, dtype=np.float64)
    normals = unit[tris]
    az = 2 * math.pi * cuv[..., 0]
    tangents = np.stack([-np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1)
    # Faces wind so that the UV triangle's orientation matches N (counter-clockwise seen from outside).
    return {
        "vertices": vertices,
        "triangles": tris,
        "corner_uv": cuv,
        "corner_normals": normals,
        "corner_tangents": tangents,
        "corner_signs": np.ones(tris.shape),
    }


def bump_normals(points_mm, normals, amplitude: float = 0.35, wavelength_mm: float = 4.0) -> np.ndarray:
    """A known bump pattern: the detailed normal normalize(N - grad_s h) of the height field
    h = a (lambda / 2 pi) sin(k x) sin(k y) sin(k z), k = 2 pi / lambda, at ``points_mm`` with smooth
    ``normals`` (grad_s the gradient's tangential part); slopes up to ``amplitude``."""
    p = np.asarray(points_mm, dtype=np.float64)
    n = _unit(np.asarray(normals, dtype=np.float64))
    k = 2 * math.pi / wavelength_mm
    s, c = np.sin(k * p), np.cos(k * p)
    grad = amplitude * np.stack(
        [c[:, 0] * s[:, 1] * s[:, 2], s[:, 0] * c[:, 1] * s[:, 2], s[:, 0] * s[:, 1] * c[:, 2]], axis=1
    )
    grad -= np.einsum("ij,ij->i", grad, n)[:, None] * n
    return _unit(n - grad)


def sphere_normal_map(
    radius_mm: float, size: int, amplitude: float = 0.35, wavelength_mm: float = 4.0
) -> np.ndarray:
    """The synthetic tangent-space normal map (size, size, 3) of :func:`bump_normals` on a lat-long sphere:
    the pattern at each texel centre's point of the exact sphere, in the exact frame (T = d P / d u)."""
    centres = (np.arange(size) + 0.5) / size
    cu, cv = np.meshgrid(centres, centres)  # rows: v
    az, pol = 2 * math.pi * cu.ravel(), math.pi * (1.0 - cv.ravel())
    unit = np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], axis=1)
    frame_t = np.stack([-np.sin(az), np.cos(az), np.zeros_like(az)], axis=1)
    detailed = bump_normals(radius_mm * unit, unit, amplitude, wavelength_mm)
    return encode_tangent_normals(detailed, unit, frame_t, np.ones(len(unit))).reshape(size, size, 3)


def sphere_texels(
    radius_mm: float,
    size: int,
    normal_map,
    light,
    segments: int = 192,
    rings: int = 96,
    split_seam: bool = False,
    subsamples: int = 1,
):
    """The texture-space chain on a lat-long UV sphere at a ``size`` layout: (texels (index and areas), their
    positions, their irradiance), the irradiance averaged over ``subsamples`` x ``subsamples`` sub-texels.

    ``split_seam`` (a negative control for the tests) moves the texels with u < 0.5 1 m away (and
    :func:`sphere_case` its targets there with them), as if the diffusion were confined to two UV
    islands cut at the seam (u = 0) and at u = 0.5."""
    mesh = uv_sphere(radius_mm, segments, rings)
    texels = texels_from_mesh(
        mesh["vertices"],
        mesh["triangles"],
        mesh["corner_uv"],
        mesh["corner_normals"],
        mesh["corner_tangents"],
        mesh["corner_signs"],
        size * subsamples,
    )
    encoded = sample_texture(normal_map, texels.uv)
    n_detail = decode_tangent_normals(encoded, texels.normal, texels.tangent, texels.sign)
    if split_seam:
        texels.position_mm = texels.position_mm + np.where(texels.uv[:, :1] < 0.5, 1000.0, 0.0)
    position, area, irradiance, index = aggregate(texels, np.maximum(n_detail @ light, 0.0), subsamples)
    return Texels(size, index, None, None, None, position, None, None, None, area), position, irradiance[:, 0]


def _sphere_points(radius_mm, level):
    """Icosphere vertices (p, 3) and faces, their unit normals, lat-long UVs and tangents."""
    v, f = _icosphere(radius_mm, level)
    n = _unit(v)
    u = (np.arctan2(n[:, 1], n[:, 0]) / (2 * math.pi)) % 1.0
    uv = np.stack([u, 1.0 - np.arccos(np.clip(n[:, 2], -1, 1)) / math.pi], axis=1)
    t = np.stack([-np.sin(2 * math.pi * u), np.cos(2 * math.pi * u), np.zeros_like(u)], axis=1)
    return v, f, n, uv, t


def sphere_case(
    radius_mm: float = 6.0,
    size: int = 128,
    light=(0.8, 0.25, 0.55),
    ico_level: int = 5,
    profile: Profile = DEON_SKIN,
    amplitude: float = 0.35,
    wavelength_mm: float = 4.0,
    normal_map_size: int | None = None,
    texel_targets: bool = True,
    split_seam: bool = False,
    subsamples: int = 1,
) -> dict:
    """The texture-space reference on a UV sphere with a synthetic normal map, against the vertex integrator.

    The normal map (:func:`sphere_normal_map`, ``normal_map_size`` texels, default ``size``) stores
    :func:`bump_normals` in the UV sphere's tangent frames; the texture-space chain samples it at the
    texels of a ``size`` layout, decodes it through the mesh's interpolated frames and diffuses
    saturate(N_detail.L) over the texels.  The reference: ``groundtruth.surface_diffusion`` on an
    icosphere of ``ico_level`` whose vertices carry the analytic detailed normals.  Compared at the
    icosphere's vertices two ways: the texel result read at each vertex's UV (:func:`lookup`, as a
    UV render would read it; ``texel_targets``), and the texels evaluated at the vertices themselves
    (``point_diffusion`` with external targets, each vertex's own irradiance read from the normal map
    at its UV: the head study's per-pixel path).  ``subsamples``: each texel's irradiance is the mean
    over k x k sub-texels (:func:`aggregate`), as in the head study.

    Returns, at the icosphere's vertices: {"uv" (p, 2), "positions" (p, 3), "texture" (p, 3) or None,
    "points" (p, 3), "vertex" (p, 3) (the per-vertex integrator), "irradiance" (p,), "seam" (p,) bool
    (within 2 mm of the UV seam), "compared" (p,) bool (away from the poles, where the lat-long map is
    singular), "texels", "spacing_mm", "seconds"}.
    """
    light = np.asarray(light, dtype=np.float64)
    light = light / np.linalg.norm(light)
    normal_map = sphere_normal_map(radius_mm, int(normal_map_size or size), amplitude, wavelength_mm)
    ico_v, _, ico_n, uv, ico_t = _sphere_points(radius_mm, ico_level)
    start = time.perf_counter()
    texels, position, irradiance = sphere_texels(
        radius_mm, size, normal_map, light, split_seam=split_seam, subsamples=subsamples
    )
    texture = None
    if texel_targets:
        diffused = point_diffusion(position, texels.area_mm2, irradiance, profile)
        # The seam's two sides are neighbours in a bilinear read too.
        texture = lookup(texture_image(size, texels.index, diffused), uv, wrap_u=True)
    own = decode_tangent_normals(sample_texture(normal_map, uv), ico_n, ico_t, np.ones(len(uv)))
    targets = ico_v + np.where(uv[:, :1] < 0.5, 1000.0, 0.0) if split_seam else ico_v
    points = point_diffusion(
        position,
        texels.area_mm2,
        irradiance,
        profile,
        target_points=targets,
        target_values=np.maximum(own @ light, 0.0)[:, None],
    )
    t_texture = time.perf_counter() - start
    start = time.perf_counter()
    ico_e = np.maximum(bump_normals(ico_v, ico_n, amplitude, wavelength_mm) @ light, 0.0)
    vertex = _vertex_reference(radius_mm, ico_level, tuple(light), amplitude, wavelength_mm, profile)
    t_vertex = time.perf_counter() - start
    u = uv[:, 0]
    seam_distance = (
        radius_mm * np.sqrt(np.maximum(1.0 - ico_n[:, 2] ** 2, 0.0)) * np.minimum(u, 1.0 - u) * 2 * math.pi
    )
    return {
        "uv": uv,
        "positions": ico_v,
        "texture": texture,
        "points": points,
        "vertex": vertex,
        "irradiance": ico_e,
        "seam": seam_distance < 2.0,
        "compared": np.abs(ico_n[:, 2]) < 0.9,
        "texels": len(texels),
        "spacing_mm": texels.spacing_mm,
        "seconds": {"texture": t_texture, "vertex": t_vertex},
    }


_VERTEX_CACHE: dict = {}


def _vertex_reference(radius_mm, level, light, amplitude, wavelength_mm, profile):
    """``groundtruth.surface_diffusion`` on the icosphere with the analytic detailed normals (cached)."""
    key = (
        float(radius_mm),
        int(level),
        tuple(float(x) for x in light),
        float(amplitude),
        float(wavelength_mm),
        profile,
    )
    if key not in _VERTEX_CACHE:
        v, f, n, _, _ = _sphere_points(radius_mm, level)
        e = np.maximum(bump_normals(v, n, amplitude, wavelength_mm) @ np.asarray(light), 0.0)
        _VERTEX_CACHE[key] = groundtruth.surface_diffusion(v, f, e, profile)
    return _VERTEX_CACHE[key]


def sphere_convergence(sizes=(64, 128, 256), reference: int = 128, **case) -> dict:
    """The sphere case's texture-space reference (evaluated at the icosphere's vertices) at several layouts.

    Returns {"rows": each other size against ``reference`` ({"size", "reference", "compared": {"rmse",
    "max"}} over the compared vertices, as :func:`convergence_rows`), "against_vertex": {size: {"rmse",
    "max"}} (each against the per-vertex integrator)}."""
    results = {int(s): sphere_case(size=int(s), texel_targets=False, **case) for s in sizes}
    compared = results[reference]["compared"]
    rows = []
    for size in sorted(results):
        if size == reference:
            continue
        d = results[size]["points"][compared] - results[reference]["points"][compared]
        rows.append(
            {
                "size": size,
                "reference": int(reference),
                "compared": {"rmse": float(np.sqrt(np.mean(d * d))), "max": float(np.abs(d).max())},
            }
        )
    against = {}
    for size, r in results.items():
        d = r["points"][compared] - r["vertex"][compared]
        against[size] = {"rmse": float(np.sqrt(np.mean(d * d))), "max": float(np.abs(d).max())}
    return {"rows": rows, "against_vertex": against}


def _icosphere(radius_mm, level):
    """An icosphere (``meshgen.icosphere``) of ``radius_mm`` and subdivision ``level``: (vertices, faces)."""
    from . import meshgen

    return meshgen.icosphere(radius_mm, int(level))
