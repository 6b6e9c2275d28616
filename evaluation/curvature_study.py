"""Which curvature should the pre-integrated LUT read?  A study against the surface integrator.

    python -m evaluation.curvature_study [--quick] [--head PATH] [--smoothing-mm S] [--only ...]

For a cylinder (r = 3 and 10 mm), an ellipsoid (semi-axes 30/15/8 mm), a saddle
z = (x^2 - y^2) / (2R) (R = 10 mm) and the scanned head at its true scale (twice Catmull-Clark
subdivided, once with ``--quick``: the integrator needs about 1 mm between vertices), each lit by a
few suns, it compares the ring LUT read at these curvatures (1/mm):

- ``flat``: none, saturate(N.L) (the baseline);
- ``old``: |H| with 8 1-ring smoothing iterations, what the bake stored before;
- ``mean``: |H| = |k1 + k2| / 2, smoothed by ``--smoothing-mm`` (as all below);
- ``max``: the largest principal curvature, max(|k1|, |k2|);
- ``rms``: sqrt((k1^2 + k2^2) / 2), a blend;
- ``dir``: the normal curvature towards the light, k(phi) = k1 cos^2 phi + k2 sin^2 phi, phi the
  angle between d1 and the light's projection on the tangent plane, decoded from the doubled-angle
  encoding as a shader would; clamped at 0 where negative (saddles, concave directions: the LUT
  has no concave rows, so the flat row);
- ``dir|k|``: the same with |k(phi)|;
- ``grad``, ``grad|k|``: an experiment beyond the issue, the ring along the irradiance's gradient
  (:func:`gradient_ring`: s * LUT(N.L / s, k_u)), exact on cylinders lit from any direction;

against the ground truth ``groundtruth.surface_diffusion(vertices_mm, faces, saturate(N.L))``
(the profile convolved over the surface, chord distances, no shadows).  Errors are linear
radiance (albedo 1, light 1), RMS and max over the vertices and the three channels, and RMS of
red alone.  Left out of the statistics: vertices closer than ``BORDER_MM`` (chord) to a mesh
border, where the diffusion is truncated, and on the head those closer than ``OPPOSITE_MM`` to
surface facing the other way (ears, lips, eyelids, nostrils), across which the integrator's
chord distances carry light that no curvature can account for.

The curvatures are those the bake computes (:func:`curvature.principal_curvatures` with the
bake's default smoothing); N.L uses the analytic normals on the synthetic surfaces and the
estimator's on the head.  The LUT is the ring model (the shipped one), 1024 x 1024, min radius
1 mm, sampled bilinearly as a GPU does.  Results and conclusions: docs/curvature.md.

Also here: a numpy reader for the head's .glb (:func:`load_glb`, :func:`load_head`), analytic
principal curvatures of the ellipsoid and the saddle, and the subdivision check of the smoothing
(:func:`subdivision_check`).  Pure numpy; never imports bpy.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import struct
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from skin_shading.core import curvature, lut

from . import groundtruth, meshgen

__all__ = ["BORDER_MM", "HEAD_MM_PER_UNIT", "OPPOSITE_MM", "gradient_ring", "measure_curvatures", "border_distance", "ellipsoid_principal", "head_path", "load_glb",
           "load_head", "main", "opposite_distance", "run_study", "saddle_principal", "subdivision_check", "weighted_percentile"]

#: Vertices closer than this (mm, chord) to a mesh border are left out of the error statistics:
#: red's widest Gaussian (sigma 2.72 mm, weight 0.078) has lost exp(-100 / 14.8) = 0.1 % of its
#: mass there, the others nothing measurable.
BORDER_MM = 10.0
#: On the head, vertices closer than this (mm, chord) to surface facing the other way (normals at
#: more than 90 degrees: the other side of an ear, a lip, an eyelid, a nostril) are left out too:
#: the integrator's chord distances carry light straight across such gaps (a different model from
#: the LUT's, and from skin's: see evaluation.groundtruth), which no curvature can reproduce.  At 8 mm
#: red's widest Gaussian is down to 0.078 exp(-64 / 14.8) = 1e-3.
OPPOSITE_MM = 8.0
#: The shared head is about 195 mm from brow to the back of the skull, 4.28 units in the file.
HEAD_MM_PER_UNIT = 195.0 / 4.28


# ---------------------------------------------------------------------------------------------
# the scanned head
# ---------------------------------------------------------------------------------------------

def head_path() -> Path:
    """``$SKIN_SHADING_ASSETS/LeePerrySmith.glb``, else ``../shared/assets/lee_perry_smith/`` beside the
    repository (the file may not exist)."""
    env = os.environ.get("SKIN_SHADING_ASSETS")
    folder = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "assets" / "lee_perry_smith"
    return folder / "LeePerrySmith.glb"


_GLTF_TYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def load_glb(path) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and triangles (m, 3) of every triangle primitive of a binary glTF's meshes,
    in the file's units and axes (glTF: +Y up), without node transforms."""
    data = Path(path).read_bytes()
    magic, _version, _length = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67:
        raise ValueError(f"{path} is not a binary glTF (.glb)")
    offset, doc, binary = 12, None, b""
    while offset < len(data):
        size, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + size]
        if kind == 0x4E4F534A:
            doc = json.loads(chunk)
        elif kind == 0x004E4942:
            binary = chunk
        offset += 8 + size
    if doc is None:
        raise ValueError(f"{path} has no JSON chunk")

    def accessor(i):
        acc = doc["accessors"][i]
        view = doc["bufferViews"][acc["bufferView"]]
        dtype = np.dtype(_GLTF_TYPES[acc["componentType"]])
        width = _GLTF_WIDTH[acc["type"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride", 0) or dtype.itemsize * width
        raw = np.frombuffer(binary, dtype=np.uint8, count=stride * (acc["count"] - 1) + dtype.itemsize * width,
                            offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, (acc["count"], dtype.itemsize * width), (stride, 1))
        return np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], width)

    verts, faces = [], []
    base = 0
    for mesh in doc.get("meshes", []):
        for prim in mesh["primitives"]:
            if prim.get("mode", 4) != 4:
                continue
            pos = accessor(prim["attributes"]["POSITION"]).astype(np.float64)
            idx = (accessor(prim["indices"]).ravel().astype(np.int64) if "indices" in prim
                   else np.arange(len(pos)))
            verts.append(pos)
            faces.append(idx.reshape(-1, 3) + base)
            base += len(pos)
    if not verts:
        raise ValueError(f"{path} has no triangle meshes")
    return np.concatenate(verts), np.concatenate(faces)


def load_head(path=None, mm_per_unit: float = HEAD_MM_PER_UNIT) -> tuple[np.ndarray, np.ndarray]:
    """The scanned head in mm, Blender's axes (+Z up, as its glTF importer makes them), welded
    (the file splits vertices along UV seams; welded, the scan is closed: 8,844 vertices,
    17,684 triangles, median edge 2.5 mm)."""
    v, f = load_glb(path or head_path())
    v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1) * mm_per_unit  # glTF +Y up -> Blender +Z up
    return meshgen.weld(v, f)


# ---------------------------------------------------------------------------------------------
# analytic references
# ---------------------------------------------------------------------------------------------

def _principal_of_shape(S, normal):
    """k1 >= k2 and d1 of symmetric 3x3 shape operators S (n, 3, 3) tangent to ``normal``."""
    t = np.cross(normal, np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(normal, t)
    stt = np.einsum("ni,nij,nj->n", t, S, t)
    sbb = np.einsum("ni,nij,nj->n", b, S, b)
    stb = np.einsum("ni,nij,nj->n", t, S, b)
    h = 0.5 * (stt + sbb)
    a = np.hypot(0.5 * (stt - sbb), stb)
    psi = 0.5 * np.arctan2(stb, 0.5 * (stt - sbb))
    d1 = np.cos(psi)[:, None] * t + np.sin(psi)[:, None] * b
    return h + a, h - a, d1


def ellipsoid_principal(points, axes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(k1, k2, d1, normal) of the ellipsoid sum x_i^2 / a_i^2 = 1 at ``points`` on it (outward
    normal, convex positive): the shape operator P diag(1/a^2) P / |g|, g = x / a^2."""
    x = np.asarray(points, dtype=np.float64)
    ax = np.asarray(axes, dtype=np.float64)
    g = x / ax**2
    gl = np.linalg.norm(g, axis=1)
    nrm = g / gl[:, None]
    proj = np.eye(3)[None] - nrm[:, :, None] * nrm[:, None, :]
    S = proj @ np.diag(1.0 / ax**2)[None] @ proj / gl[:, None, None]
    k1, k2, d1 = _principal_of_shape(S, nrm)
    return k1, k2, d1, nrm


def saddle_principal(points, R) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(k1, k2, d1, normal) of z = (x^2 - y^2) / (2R) with the normal towards +z, positive where the
    surface bends away from it (k1 = 1/R along y at the origin).

    For a graph z = f(x, y), in the parameters (x, y): first fundamental form
    I = [[1 + fx^2, fx fy], [fx fy, 1 + fy^2]], second (this module's sign: away from the normal
    is positive) II = -Hess(f) / w, w = sqrt(1 + fx^2 + fy^2); the principal curvatures are the
    eigenvalues of I^-1 II, d1 the lift (u, fx ux + fy uy) of its first eigenvector."""
    x = np.asarray(points, dtype=np.float64)
    fx, fy = x[:, 0] / R, -x[:, 1] / R
    w = np.sqrt(1.0 + fx * fx + fy * fy)
    nrm = np.stack([-fx, -fy, np.ones_like(fx)], axis=1) / w[:, None]
    first = np.stack([np.stack([1 + fx * fx, fx * fy], -1), np.stack([fx * fy, 1 + fy * fy], -1)], -2)
    second = np.zeros_like(first)
    second[:, 0, 0] = -1.0 / (R * w)
    second[:, 1, 1] = 1.0 / (R * w)
    vals, vecs = np.linalg.eig(np.linalg.solve(first, second))
    vals, vecs = vals.real, vecs.real
    order = np.argsort(-vals, axis=1)
    vals = np.take_along_axis(vals, order, 1)
    u = np.take_along_axis(vecs, order[:, None, :], 2)[:, :, 0]
    d1 = np.stack([u[:, 0], u[:, 1], fx * u[:, 0] + fy * u[:, 1]], axis=1)
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    return vals[:, 0], vals[:, 1], d1, nrm


def border_distance(vertices, faces) -> np.ndarray:
    """Chord distance (mesh units) from each vertex to the nearest vertex on a border edge (inf
    for a closed mesh), by a uniform grid of cells of the median edge, searched outwards."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    a, b = f.ravel(), np.roll(f, -1, axis=1).ravel()
    key = np.minimum(a, b) * n + np.maximum(a, b)
    uniq, cnt = np.unique(key, return_counts=True)
    bk = uniq[cnt == 1]
    border = np.unique(np.concatenate([bk // n, bk % n]))
    if len(border) == 0:
        return np.full(n, np.inf)
    out = np.full(n, np.inf)
    bp = v[border]
    step = max(1, 2_000_000 // max(1, len(bp)))
    for s in range(0, n, step):
        d2 = ((v[s:s + step, None, :] - bp[None, :, :]) ** 2).sum(-1)
        out[s:s + step] = np.sqrt(d2.min(axis=1))
    return out


def opposite_distance(points, normals, sources, source_normals, limit=np.inf) -> np.ndarray:
    """Chord distance from each point to the nearest source whose normal is more than 90 degrees
    from the point's (inf where none); brute force in BLAS blocks (use a coarse mesh as sources)."""
    p = np.asarray(points, dtype=np.float64)
    q = np.asarray(sources, dtype=np.float64)
    centre = q.mean(axis=0)
    p, q = p - centre, q - centre
    qq = (q * q).sum(1)
    out = np.full(len(p), np.inf)
    step = max(1, 4_000_000 // max(1, len(q)))
    for s in range(0, len(p), step):
        a = p[s:s + step]
        d2 = (a * a).sum(1)[:, None] + qq[None, :] - 2.0 * (a @ q.T)
        d2[(normals[s:s + step] @ np.asarray(source_normals).T) >= 0.0] = np.inf
        out[s:s + step] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def weighted_percentile(values, weights, q) -> np.ndarray:
    """Percentiles ``q`` (0-100) of ``values`` where each counts with its ``weight`` (e.g. its area:
    a percentile of the surface, independent of how densely it is sampled)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    x, w = x[w > 0], w[w > 0]
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]
    return np.interp(np.asarray(q, dtype=np.float64) / 100.0, cw, x[order])


# ---------------------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------------------

#: Curvature measures compared, in table order (``flat`` is the no-curvature baseline).
MEASURES = ("flat", "old", "mean", "max", "rms", "dir", "dir|k|", "grad", "grad|k|")
#: The smoothing the study uses unless told otherwise: the bake's default.
DEFAULT_SMOOTHING_MM = 2.5  # as skin_shading.blender.bake.DEFAULT_SMOOTHING_MM (that module needs bpy)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _cylinder_lights():
    # Angle between the light and the axis (z): 90 = across, 0 = along (N.L = 0 everywhere).  The
    # azimuth is 1.3 degrees off the x axis, off the lattice's vertices, so that no vertex faces the
    # light exactly (where its tangent projection vanishes, the directional measures fall back).
    az = math.radians(1.3)
    return [(f"{a} deg to axis", _unit([math.sin(math.radians(a)) * math.cos(az),
                                         math.sin(math.radians(a)) * math.sin(az), math.cos(math.radians(a))]))
            for a in (90, 60, 30, 0)]


def _surfaces(quick: bool, head, head_mm_per_unit: float, head_levels: int):
    """(name, vertices_mm, faces, analytic normals or None, lights, analytic (k1, k2, d1) or None,
    the unsubdivided mesh for the opposite-surface test or None)."""
    seg3, seg10 = (64, 128) if quick else (96, 192)
    for r, seg in ((3.0, seg3), (10.0, seg10)):
        v, f = meshgen.cylinder(r, 30.0, seg)
        nrm = np.stack([v[:, 0], v[:, 1], np.zeros(len(v))], axis=1) / r
        d1 = np.stack([-v[:, 1], v[:, 0], np.zeros(len(v))], axis=1) / r
        yield (f"cylinder r = {r:g} mm", v, f, nrm, _cylinder_lights(),
               (np.full(len(v), 1.0 / r), np.zeros(len(v)), d1), None)
    axes = (30.0, 15.0, 8.0)
    v, f = meshgen.ellipsoid(*axes, subdivisions=5 if quick else 6)
    k1, k2, d1, nrm = ellipsoid_principal(v, axes)
    lights = [("along x (30 mm)", _unit([1, 0, 0])), ("along y (15 mm)", _unit([0, 1, 0])),
              ("along z (8 mm)", _unit([0, 0, 1])), ("diagonal", _unit([1, 1, 1]))]
    yield "ellipsoid 30/15/8 mm", v, f, nrm, lights, (k1, k2, d1), None
    R = 10.0
    v, f = meshgen.saddle(R, 18.0, 0.5 if quick else 0.3)
    k1, k2, d1, nrm = saddle_principal(v, R)
    s60, c60 = math.sin(math.radians(60)), math.cos(math.radians(60))
    lights = [("60 deg towards x (concave)", _unit([s60, 0, c60])), ("60 deg towards y (convex)", _unit([0, s60, c60])),
              ("60 deg diagonal", _unit([s60, s60, 2 * c60])), ("overhead", _unit([0, 0, 1]))]
    yield f"saddle R = {R:g} mm", v, f, nrm, lights, (k1, k2, d1), None
    if head is not None:
        v0, f0 = load_head(head, head_mm_per_unit)
        v, f = meshgen.catmull_clark(v0, f0, head_levels) if head_levels else (v0, f0)
        lights = [("key (front left above)", _unit([-0.55, -0.65, 0.52])), ("side", _unit([-1.0, 0.0, 0.2])),
                  ("top", _unit([0.0, -0.3, 1.0]))]
        yield (f"head ({head_levels} x Catmull-Clark)" if head_levels else "head", v, f, None,
               lights[:2] if quick else lights, None, (v0, f0))


def measure_curvatures(pc: curvature.PrincipalCurvatures, light, normals=None) -> dict:
    """Per vertex, the LUT's curvature (1/mm, >= 0) for each non-``grad`` entry of :data:`MEASURES`;
    ``dir`` goes through the doubled-angle encoding as a bake and a shader would (any tangent
    frame will do)."""
    nrm = pc.normal if normals is None else normals
    t, b = curvature._frames(nrm)
    enc = curvature.encode_direction(pc, t, b)
    lt = np.stack([t @ light, b @ light], axis=1)
    k_dir = curvature.decode_direction(enc, lt)
    return {"flat": np.zeros(len(pc.k1)), "mean": np.abs(pc.mean), "max": pc.largest(),
            "rms": np.sqrt(0.5 * (pc.k1 ** 2 + pc.k2 ** 2)),
            "dir": curvature.lut_curvature(k_dir, "clamp"), "dir|k|": curvature.lut_curvature(k_dir, "abs")}


def gradient_ring(pc: curvature.PrincipalCurvatures, light, ndotl, rule: str = "clamp"):
    """The ring through the irradiance's gradient (an experiment, not one of the issue's measures):
    on the surface N.L changes fastest along g = S L_t (S the shape operator, L_t the light's
    tangent part), so the ring the LUT models is the normal section along u = g / |g|, of
    curvature k_u = u.S.u, and the light's part in that section's plane has length
    s = sqrt((N.L)^2 + (L.u)^2).  Returns (N.L / s, curvature for the LUT, s): the diffuse is
    s * LUT(N.L / s, k_u), exact on a cylinder lit from any direction (its irradiance is
    s * saturate(cos theta) around the circumference), the plain LUT(N.L, k) on a sphere.
    Where g vanishes (light exactly along the normal, a flat point) k_u is the largest principal
    curvature and s = 1."""
    l1 = pc.d1 @ light
    l2 = pc.d2 @ light
    g1, g2 = pc.k1 * l1, pc.k2 * l2
    gl = np.hypot(g1, g2)
    ok = gl > 0.0
    u1 = np.where(ok, g1 / np.where(ok, gl, 1.0), 0.0)
    u2 = np.where(ok, g2 / np.where(ok, gl, 1.0), 0.0)
    # Fade to the largest principal curvature as the light's tangent part vanishes (rounding
    # decides the direction there), as curvature.light_doubled_angle does to H.
    w = np.minimum(1.0, (l1 * l1 + l2 * l2) / curvature.LIGHT_TANGENT_EPS)
    k_u = w * (pc.k1 * u1 * u1 + pc.k2 * u2 * u2) + (1.0 - w) * pc.largest(signed=True)
    lu = l1 * u1 + l2 * u2
    s = np.sqrt(ndotl * ndotl + lu * lu)
    s = np.where(w > 0.0, np.maximum(s, 1e-9), 1.0)
    return np.clip(ndotl / s, -1.0, 1.0), curvature.lut_curvature(k_u, rule), s


def _errors(pred, truth):
    d = pred - truth
    return {"rms": float(np.sqrt(np.mean(d * d))), "max": float(np.abs(d).max()),
            "rms_red": float(np.sqrt(np.mean(d[:, 0] ** 2)))}


def run_study(quick: bool = False, head=None, smoothing_mm: float = DEFAULT_SMOOTHING_MM,
              head_mm_per_unit: float = HEAD_MM_PER_UNIT, head_levels: int | None = None, progress=None,
              only=None) -> dict:
    """Run the comparison (module docstring).  ``head``: path of the scanned head's .glb, or None to
    leave it out.  ``head_levels``: Catmull-Clark levels applied to the head before everything
    (the ground truth needs ~1 mm vertex spacing or finer; default 1 quick, 2 otherwise).
    ``only``: names of surfaces to run (prefixes: "cylinder", "ellipsoid", "saddle", "head").
    Returns {"rows": [...], "estimator": [...], "cost": {...}, "settings": {...}}."""
    say = progress or (lambda *_: None)
    if head_levels is None:
        head_levels = 1 if quick else 2
    table = lut.generate(1024, 1024, model="ring", min_radius_mm=1.0)
    rows, estimator = [], []
    for name, v, f, nrm_exact, lights, exact, coarse in _surfaces(quick, head, head_mm_per_unit, head_levels):
        if only and not any(name.startswith(o) for o in only):
            continue
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", curvature.CurvatureWarning)
            pc = curvature.principal_curvatures(v, f, smoothing_mm=smoothing_mm)
            old = curvature.vertex_curvature(v, f, 8)
            pc_raw = curvature.principal_curvatures(v, f) if smoothing_mm else pc
        t_curv = time.perf_counter() - t0
        keep = border_distance(v, f) > BORDER_MM
        excluded_thin = 0
        if coarse is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", curvature.CurvatureWarning)
                n0 = curvature.principal_curvatures(*coarse).normal
            thin = opposite_distance(v, pc.normal, coarse[0], n0) <= OPPOSITE_MM
            excluded_thin = int((keep & thin).sum())
            keep &= ~thin
        if exact is not None:
            k1, k2, d1 = exact
            scale = np.abs(k1[keep]).max()
            align = np.abs((pc_raw.d1 * d1).sum(1))
            aniso = (k1 - k2) > 0.05 * scale
            estimator.append({
                "surface": name, "vertices": len(v),
                "edge_mm": float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1))),
                "k1_rms": float(np.sqrt(np.mean((pc_raw.k1 - k1)[keep] ** 2)) / scale),
                "k2_rms": float(np.sqrt(np.mean((pc_raw.k2 - k2)[keep] ** 2)) / scale),
                "d1_deg_p90": float(np.degrees(np.arccos(np.clip(np.percentile(align[keep & aniso], 10), 0, 1))))
                if (keep & aniso).any() else float("nan"),
                "seconds": t_curv, "smoothed_k1_rms": float(np.sqrt(np.mean((pc.k1 - k1)[keep] ** 2)) / scale)})
        normals = nrm_exact if nrm_exact is not None else pc.normal
        for label, light in lights:
            ndotl = normals @ light
            t1 = time.perf_counter()
            truth = groundtruth.surface_diffusion(v, f, np.maximum(ndotl, 0.0))
            t_truth = time.perf_counter() - t1
            ks = measure_curvatures(pc, light, normals)
            ks["old"] = old
            row = {"surface": name, "light": label, "vertices": int(keep.sum()), "of": len(v),
                   "thin_excluded": excluded_thin, "truth_seconds": t_truth}
            for m in MEASURES:
                if m.startswith("grad"):
                    nl_s, k_s, scale = gradient_ring(pc, light, ndotl, "abs" if m.endswith("|k|") else "clamp")
                    pred = table.sample(nl_s[keep], k_s[keep]) * scale[keep, None]
                else:
                    pred = table.sample(ndotl[keep], ks[m][keep])
                row[m] = _errors(pred, truth[keep])
            rows.append(row)
            say(f"{name}, {label}: " + ", ".join(f"{m} {row[m]['rms'] * 1e3:.2f}" for m in MEASURES)
                + f" (RMS x 1e-3; truth {t_truth:.1f} s)")
    cost = {}
    if head is not None and (not only or "head" in only):
        v0, f0 = load_head(head, head_mm_per_unit)
        for level in sorted({0, head_levels}):
            v, f = (v0, f0) if level == 0 else meshgen.catmull_clark(v0, f0, level)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", curvature.CurvatureWarning)
                t0 = time.perf_counter()
                curvature.vertex_curvature(v, f, smoothing_mm=smoothing_mm)
                t_mean = time.perf_counter() - t0
                t0 = time.perf_counter()
                curvature.principal_curvatures(v, f, smoothing_mm=smoothing_mm)
                t_pc = time.perf_counter() - t0
                t0 = time.perf_counter()
                curvature.vertex_curvature(v, f, 8)
                t_old = time.perf_counter() - t0
            cost[level] = {"vertices": len(v), "mean_seconds": t_mean, "principal_seconds": t_pc,
                           "old_8_iterations_seconds": t_old}
    return {"rows": rows, "estimator": estimator, "cost": cost,
            "settings": {"quick": quick, "smoothing_mm": smoothing_mm, "head": str(head) if head else None,
                         "head_levels": head_levels, "border_mm": BORDER_MM}}


def subdivision_check(vertices, faces, smoothing_mm: float, levels=(0, 1, 2), measure: str = "max") -> list:
    """Median and 90th percentile of a smoothed curvature measure (``mean``: |H|, ``max``: largest
    |k|) on the mesh and after 1, 2 levels of Catmull-Clark: rows of ``level``, ``vertices``,
    ``p50``, ``p90`` (over vertices, each counted once: Catmull-Clark keeps the vertex density
    proportional to the original faces) and ``p50_area``, ``p90_area`` (area-weighted:
    percentiles of the surface), in 1/(mesh unit)."""
    rows = []
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    done = 0
    for level in sorted(levels):
        if level > done:
            v, f = meshgen.catmull_clark(v, f, level - done)
            done = level
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", curvature.CurvatureWarning)
            k = curvature.vertex_curvature(v, f, smoothing_mm=smoothing_mm, measure=measure)
        area = groundtruth.vertex_areas(v, f)
        p50, p90 = np.percentile(k, [50, 90])
        a50, a90 = weighted_percentile(k, area, [50, 90])
        rows.append({"level": level, "vertices": len(v), "p50": float(p50), "p90": float(p90),
                     "p50_area": float(a50), "p90_area": float(a90)})
    return rows


def spread(rows, key) -> float:
    """(max - min) / min of ``key`` over rows of :func:`subdivision_check`."""
    vals = [r[key] for r in rows]
    return (max(vals) - min(vals)) / min(vals)


def format_report(result: dict) -> str:
    """Markdown tables of :func:`run_study`'s result."""
    out = []
    s = result["settings"]
    out.append(f"Smoothing {s['smoothing_mm']:g} mm; vertices within {s['border_mm']:g} mm of a border left out; "
               "errors in linear radiance (albedo 1, light 1), x 1e-3.")
    out.append("")
    out.append("RMS error per surface and light (all three channels), x 1e-3:")
    out.append("")
    out.append("| surface | light | vertices | " + " | ".join(MEASURES) + " |")
    out.append("|" + " --- |" * (3 + len(MEASURES)))
    for r in result["rows"]:
        best = min((m for m in MEASURES if m != "flat"), key=lambda m: r[m]["rms"])
        cells = [(f"**{r[m]['rms'] * 1e3:.2f}**" if m == best else f"{r[m]['rms'] * 1e3:.2f}") for m in MEASURES]
        used = f"{r['vertices']:,} of {r['of']:,}"
        out.append(f"| {r['surface']} | {r['light']} | {used} | " + " | ".join(cells) + " |")
    out.append("")
    out.append("Per surface, over its lights: RMS (pooled) / max, all channels, x 1e-3; red RMS below:")
    out.append("")
    out.append("| surface | " + " | ".join(MEASURES) + " |")
    out.append("|" + " --- |" * (1 + len(MEASURES)))
    surfaces = list(dict.fromkeys(r["surface"] for r in result["rows"]))
    pooled_all = {m: [] for m in MEASURES}
    for name in surfaces:
        rs = [r for r in result["rows"] if r["surface"] == name]
        cells = []
        for m in MEASURES:
            rms = math.sqrt(sum(r[m]["rms"] ** 2 for r in rs) / len(rs))
            pooled_all[m].append(rms)
            cells.append(f"{rms * 1e3:.2f} / {max(r[m]['max'] for r in rs) * 1e3:.1f}")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    out.append("| mean of the surfaces' RMS | " + " | ".join(
        f"{np.mean(pooled_all[m]) * 1e3:.2f}" for m in MEASURES) + " |")
    out.append("")
    out.append("| surface (red channel RMS, x 1e-3) | " + " | ".join(MEASURES) + " |")
    out.append("|" + " --- |" * (1 + len(MEASURES)))
    for name in surfaces:
        rs = [r for r in result["rows"] if r["surface"] == name]
        out.append(f"| {name} | " + " | ".join(
            f"{math.sqrt(sum(r[m]['rms_red'] ** 2 for r in rs) / len(rs)) * 1e3:.2f}" for m in MEASURES) + " |")
    if result["estimator"]:
        out.append("")
        out.append("Estimator (unsmoothed) against the analytic principal curvatures: RMS error relative to the "
                   "largest k1; d1: 90th percentile of the angle where k1 - k2 > 5 % of that; k1 after the "
                   "smoothing, to show what it costs on the surface's sharpest part:")
        out.append("")
        out.append("| surface | vertices | median edge (mm) | k1 | k2 | d1 (deg) | k1, smoothed | seconds (both) |")
        out.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for e in result["estimator"]:
            out.append(f"| {e['surface']} | {e['vertices']:,} | {e['edge_mm']:.2f} | {e['k1_rms']:.2%} | "
                       f"{e['k2_rms']:.2%} | {e['d1_deg_p90']:.1f} | {e['smoothed_k1_rms']:.2%} | {e['seconds']:.2f} |")
    if result["cost"]:
        out.append("")
        out.append("Bake cost on the head (seconds, this machine):")
        out.append("")
        out.append("| mesh | vertices | mean (vertex_curvature, smoothing_mm) | principal (k1, k2, d1) | "
                   "old: mean, 8 iterations |")
        out.append("| --- | --- | --- | --- | --- |")
        for level, c in sorted(result["cost"].items()):
            label = "head" if level == 0 else f"head, {level} x Catmull-Clark"
            out.append(f"| {label} | {c['vertices']:,} | {c['mean_seconds']:.2f} | {c['principal_seconds']:.2f} | "
                       f"{c['old_8_iterations_seconds']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.curvature_study",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarser meshes, the head once subdivided, 2 lights")
    parser.add_argument("--head", type=Path, default=None, help="the scanned head's .glb (default: the shared assets)")
    parser.add_argument("--no-head", action="store_true", help="leave the head out")
    parser.add_argument("--mm-per-unit", type=float, default=HEAD_MM_PER_UNIT, help="the head's mm per unit")
    parser.add_argument("--smoothing-mm", type=float, default=DEFAULT_SMOOTHING_MM,
                        help=f"curvature smoothing, mm (default {DEFAULT_SMOOTHING_MM:g})")
    parser.add_argument("--head-levels", type=int, default=None, help="Catmull-Clark levels of the head")
    parser.add_argument("--only", nargs="+", default=None, help="surfaces: cylinder ellipsoid saddle head")
    parser.add_argument("--json", type=Path, default=None, help="also write the raw results as JSON")
    args = parser.parse_args(argv)
    head = None
    if not args.no_head:
        head = args.head or head_path()
        if not Path(head).is_file():
            print(f"note: scanned head not found at {head} (set SKIN_SHADING_ASSETS or --head): left out")
            head = None
    start = time.perf_counter()
    result = run_study(args.quick, head, args.smoothing_mm, args.mm_per_unit, args.head_levels,
                       progress=lambda m: print(m, flush=True), only=args.only)
    print()
    print(format_report(result))
    print()
    print(f"{time.perf_counter() - start:.0f} s on {platform.machine()} ({os.cpu_count()} cores), "
          f"numpy {np.__version__}, Python {sys.version.split()[0]}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
