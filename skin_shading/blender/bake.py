"""Bake curvature and per-channel softened normal maps; the pipeline behind the operator and the CLI.

All the work is numpy on arrays read from the evaluated mesh (modifiers applied, object
scale included).  Nothing in the file changes until every map has been computed: then the
images are created (or updated in place), the maps are written to disk (each file atomically,
after checking that none would be overwritten unasked), and the bake's record is stored on
the object for ``apply_skin_material``.  Cancelling or failing before that leaves the file as
it was.

``bake_steps`` is a generator of ``(fraction, message)`` pairs, so the modal operator can show
a progress bar and be cancelled between steps, and the CLI can print progress lines; it
returns the ``BakeResult``.  ``bake`` runs it to the end.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import bpy

from ..core import curvature as curvature_core
from ..core import lut as lut_core
from ..core.profile import DEON_SKIN
from ..errors import SkinShadingError
from . import images
from .surface import (  # noqa: F401  (re-exported: older scripts import them from here)
    BAKE_KEY,
    MM_PER_UNIT_KEY,
    baked_record,
    find_normal_map,
    mm_per_unit_for,
    scene_mm_per_unit,
    size_note,
)

#: The UV map the bakes create when the mesh has none or its UVs overlap.
BAKE_UV_MAP = "SkinBake"
MAPS = ("curvature", "normals", "lut", "curvature_direction", "thickness")
# The curvature the bakes store, and its smoothing: core.curvature's defaults (docs/curvature.md).
DEFAULT_SMOOTHING_MM = curvature_core.BAKE_SMOOTHING_MM
DEFAULT_CURVATURE_MEASURE = curvature_core.BAKE_MEASURE
FORMATS = ("exr", "png", "tif")
#: Largest bake resolution (a 16384^2 float RGBA image is 4 GiB).
MAX_BAKE_SIZE = 8192
#: Texels of gutter filled around UV islands.
GUTTER_TEXELS = 8


@dataclass
class BakeSettings:
    size: int = 2048
    mm_per_unit: float | None = None
    maps: tuple = ("curvature", "normals")
    # Deprecated: 1-ring averaging iterations (what the bakes used before smoothing_mm; their reach shrinks
    # when the mesh is subdivided).  None: use smoothing_mm.  A whole number keeps old scripts working,
    # with the old result (the mean curvature) and a note.
    smoothing: int | None = None
    smoothing_mm: float = DEFAULT_SMOOTHING_MM  # curvature smoothing, mm on the surface (heat kernel's sigma)
    curvature_measure: str = DEFAULT_CURVATURE_MEASURE  # "mean" |k1 + k2| / 2 or "max" max(|k1|, |k2|)
    normal_convention: str = "OPENGL"
    normal_map_path: str | None = None
    out_dir: str | None = None
    formats: tuple = ("exr",)
    overwrite: bool = False
    lut_size: int = 256
    min_radius_mm: float = 1.0
    profile: object = DEON_SKIN  # the skin's diffusion profile (core.profile.Profile): the normals' blur widths
    scatter_scale: float = 1.0  # the material's Scatter Scale: the profile widened by this factor
    # What softens each channel's normals: the profile's own sum of Gaussians ("profile") or, as bakes
    # before 2026-12 did, one Gaussian of the channel's variance ("variance"); core.normalmap.KERNELS.
    normal_kernel: str = "profile"


@dataclass
class BakeResult:
    obj_name: str
    mm_per_unit: float
    mm_per_unit_source: str
    uv_map: str | None = None
    curvature_image: str | None = None
    curvature_direction_image: str | None = None
    normal_images: tuple = ()
    curvature_stats: dict = field(default_factory=dict)
    thickness_image: str | None = None  # mm through the mesh along the inward normal (core.thickness)
    thickness_stats: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


@dataclass
class MeshArrays:
    """Triangles of the evaluated mesh: positions in mm, per-corner UV indices into a deduplicated UV array."""

    vertices_mm: np.ndarray
    triangles: np.ndarray
    loops: np.ndarray
    uv_names: list
    n_original_vertices: int
    n_original_loops: int
    mesh: object = None  # the evaluated mesh (to_mesh), freed by release()
    owner: object = None

    def uv(self, name):
        """(uv (k, 2), triangle uv indices (m, 3)) for the UV map ``name``: loops deduplicated by vertex and UV."""
        layer = self.mesh.uv_layers[name]
        loop_uv = np.empty(len(self.mesh.loops) * 2, dtype=np.float64)
        layer.data.foreach_get("uv", loop_uv)
        loop_uv = loop_uv.reshape(-1, 2)
        loop_vertex = np.empty(len(self.mesh.loops), dtype=np.int64)
        self.mesh.loops.foreach_get("vertex_index", loop_vertex)
        # Corners are one UV vertex when they share a mesh vertex and the same UV (as Blender's islands).
        key = np.column_stack([loop_vertex.astype(np.float64), np.round(loop_uv, 7)])
        unique, inverse = np.unique(key, axis=0, return_inverse=True)
        return unique[:, 1:], inverse.reshape(-1)[self.loops]

    def release(self):
        if self.owner is not None and self.mesh is not None:
            self.owner.to_mesh_clear()
        self.mesh = self.owner = None


def mesh_arrays(obj, depsgraph, mm_per_unit) -> MeshArrays:
    """Read the evaluated mesh of ``obj`` (modifiers applied) in world-scaled millimetres."""
    if obj is None or obj.type != "MESH":
        raise SkinShadingError("select a mesh object to bake")
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_tris = len(mesh.loop_triangles)
        if n_tris == 0:
            raise SkinShadingError(f"'{obj.name}' has no faces to bake")
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        matrix = np.array(obj.matrix_world, dtype=np.float64)
        world = co @ matrix[:3, :3].T + matrix[:3, 3]
        triangles = np.empty(n_tris * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", triangles)
        loops = np.empty(n_tris * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("loops", loops)
    except Exception:
        evaluated.to_mesh_clear()
        raise
    return MeshArrays(
        vertices_mm=world * mm_per_unit,
        triangles=triangles.reshape(-1, 3),
        loops=loops.reshape(-1, 3),
        uv_names=[layer.name for layer in mesh.uv_layers],
        n_original_vertices=len(obj.data.vertices),
        n_original_loops=len(obj.data.loops),
        mesh=mesh,
        owner=evaluated,
    )


def _xatlas_uvs(arrays: MeshArrays, size: int):
    """A new non-overlapping layout with xatlas: per-loop UVs (n_loops, 2) of the evaluated mesh."""
    try:
        import xatlas
    except ImportError as ex:
        raise SkinShadingError("xatlas is not installed (it ships in the extension's wheels): cannot unwrap") from ex
    atlas = xatlas.Atlas()
    atlas.add_mesh(arrays.vertices_mm.astype(np.float32), arrays.triangles.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(size)
    pack.padding = max(2, GUTTER_TEXELS // 2)
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    vmapping, indices, uvs = atlas[0]
    loop_uv = np.zeros((len(arrays.mesh.loops), 2), dtype=np.float64)
    loop_uv[arrays.loops.reshape(-1)] = uvs[indices.reshape(-1)]
    return loop_uv


def _choose_uv_map(obj, arrays: MeshArrays, size: int, notes: list):
    """The UV map to bake the curvature through, unwrapping with xatlas when needed.

    Returns (name, loop UVs to write into a new map or None)."""
    from ..core import uvraster

    active = obj.data.uv_layers.active
    candidates = [layer.name for layer in obj.data.uv_layers]
    if BAKE_UV_MAP in candidates:
        name = BAKE_UV_MAP
    elif active is not None:
        name = active.name
    else:
        name = None
    if name is not None and name in arrays.uv_names:
        uv, tri_uv = arrays.uv(name)
        overlap = uvraster.overlap_fraction(uv, tri_uv, (min(size, 1024), min(size, 1024)))
        if overlap <= 0.001:
            return name, None
        notes.append(f"UV map '{name}' overlaps on {overlap:.1%} of its texels: unwrapping '{BAKE_UV_MAP}' with xatlas")
    else:
        notes.append(f"'{obj.name}' has no UV map: unwrapping '{BAKE_UV_MAP}' with xatlas")
    if len(arrays.mesh.loops) != arrays.n_original_loops:
        raise SkinShadingError(
            f"'{obj.name}' needs a new UV map, but its modifiers change its topology: apply them "
            "or add a non-overlapping UV map, then bake again")
    return BAKE_UV_MAP, _xatlas_uvs(arrays, size)


#: Custom property marking the images the bakes made (only those are ever replaced).
BAKED_IMAGE_KEY = "skin_shading_baked"


def _store_image(name, pixels, *, alpha=False):
    """Create or update a float, Non-Color, packed image from (H, W, C) pixels, row 0 at the bottom.

    Only an image this extension baked is updated or replaced; a user's image that happens to
    have the name is left alone (the new image gets Blender's ``.001`` suffix)."""
    height, width, channels = pixels.shape
    image = bpy.data.images.get(name)
    if image is not None and not image.get(BAKED_IMAGE_KEY):
        image = None
    if image is not None and (tuple(image.size) != (width, height) or not image.is_float):
        bpy.data.images.remove(image)
        image = None
    if image is None:
        image = bpy.data.images.new(name, width, height, alpha=alpha, float_buffer=True)
        image[BAKED_IMAGE_KEY] = True
    image.colorspace_settings.is_data = True
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., :channels] = pixels
    if channels == 1:
        rgba[..., 1:3] = pixels
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    image.pack()
    return image


def _normal_source(obj, settings):
    """(pixels float (H, W, 3) in [0,1], UV map name, label) of the detailed normal map."""
    from ..core import imagefile

    if settings.normal_map_path:
        images.expose_openimageio()
        try:
            pixels = imagefile.read_image(settings.normal_map_path)
        except Exception as ex:
            raise SkinShadingError(f"cannot read the normal map {settings.normal_map_path}: {ex}") from ex
        uv_name = obj.data.uv_layers.active.name if obj.data.uv_layers.active else None
        return pixels, uv_name, str(settings.normal_map_path)
    image, uv_name = find_normal_map(obj)
    if image is None:
        raise SkinShadingError(
            f"'{obj.name}' has no normal map to soften: connect an Image Texture through a Normal Map node "
            "to its material (or pass a normal map file), or bake only the curvature")
    if image.source == "TILED":
        raise SkinShadingError(
            f"the normal map '{image.name}' is a UDIM (tiled) image: softened normals are baked from one "
            "image; bake only the curvature, or pass the tile's file as the normal map")
    width, height = image.size
    if width == 0 or height == 0:
        raise SkinShadingError(f"the normal map image '{image.name}' has no pixels (missing file?)")
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(height, width, 4)[..., :3], uv_name, image.name


def _check_outputs(settings, names):
    """Paths the bake will write; refuses existing files (unless overwrite) before anything is written."""
    if settings.out_dir is None:
        return []
    folder = Path(settings.out_dir)
    if not folder.is_dir():
        raise SkinShadingError(f"output folder {folder} does not exist" if not folder.exists()
                               else f"output path {folder} is not a folder")
    if not os.access(folder, os.W_OK):
        raise SkinShadingError(f"output folder {folder} is not writable")
    paths = [folder / (f"{stem}.exr" if stem.endswith(_EXR_ONLY) else f"{stem}.{fmt}")
             for stem in names for fmt in settings.formats]
    paths = list(dict.fromkeys(paths))
    existing = [str(p) for p in paths if p.exists()]
    if existing and not settings.overwrite:
        raise SkinShadingError(f"would overwrite {', '.join(existing)}: pass overwrite to replace them")
    return paths


#: Maps written as float EXR whatever the formats (values outside [0, 1]): their file stems' endings.
_EXR_ONLY = ("_curvature_direction", "_thickness")


def _file_stem(obj_name, what):
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in obj_name)
    return f"{safe}_{what}"


#: What the curvature direction map holds (its files' metadata, and the docs).
CURVATURE_DIRECTION_DOC = (
    "curvature direction: R = H = (k1 + k2) / 2, (G, B) = a = (k1 - k2) / 2 (cos 2 psi, sin 2 psi), 1/mm, signed "
    "(positive convex), psi the angle of the first principal direction from the UV map's tangent T towards "
    "B = sign * (N x T); a shader gets the normal curvature towards the light as "
    "k = H + a . (x^2 - y^2, 2 x y) / max(x^2 + y^2, 1e-6), (x, y) = (L.T, L.B); linear in R, G, B, so bilinear "
    "filtering is exact")


def _corner_tangents(arrays: MeshArrays, uv_name, uv, tri_uv, normals, notes):
    """Tangent frames (T, B) per triangle corner, each (m, 3, 3), for the doubled-angle encoding.

    Blender's MikkTSpace tangents of ``uv_name`` (what a shader's Tangent and Normal Map nodes use)
    when the evaluated mesh has that UV map; otherwise (a new xatlas layout, not on the mesh yet) the
    per-UV-vertex average of the triangles' dP/du, made orthogonal to the vertex normal, with the
    bitangent's sign from the UV winding (a MikkTSpace-like frame; shaders read the map through
    the Tangent node once the layout is stored, so the two agree to a few degrees)."""
    mesh = arrays.mesh
    if uv_name in arrays.uv_names:
        try:
            mesh.calc_tangents(uvmap=uv_name)
            n_loops = len(mesh.loops)
            t = np.empty(n_loops * 3)
            mesh.loops.foreach_get("tangent", t)
            sign = np.empty(n_loops)
            mesh.loops.foreach_get("bitangent_sign", sign)
            nrm = np.empty(n_loops * 3)
            if hasattr(mesh, "corner_normals"):
                mesh.corner_normals.foreach_get("vector", nrm)
            else:  # Blender before 4.1
                mesh.loops.foreach_get("normal", nrm)
            t, nrm = t.reshape(-1, 3)[arrays.loops], nrm.reshape(-1, 3)[arrays.loops]
            b = sign[arrays.loops][..., None] * np.cross(nrm, t)
            return t, b
        except RuntimeError as ex:  # e.g. faces with more than four corners
            notes.append(f"MikkTSpace tangents unavailable ({ex}): curvature direction in UV-gradient tangents")
    p = arrays.vertices_mm[arrays.triangles]  # (m, 3, 3)
    q = np.asarray(uv, dtype=np.float64)[tri_uv]  # (m, 3, 2)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    inv = np.where(np.abs(det) > 0, 1.0 / np.where(det != 0, det, 1.0), 0.0)
    area = np.linalg.norm(np.cross(e1, e2), axis=1)
    tf = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * (inv * area)[:, None]
    bf = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * (inv * area)[:, None]
    n_uv = len(uv)
    flat = tri_uv.ravel()
    t_uv = np.stack([np.bincount(flat, np.repeat(tf[:, c], 3), n_uv) for c in range(3)], 1)
    b_uv = np.stack([np.bincount(flat, np.repeat(bf[:, c], 3), n_uv) for c in range(3)], 1)
    nrm = normals[arrays.triangles]  # (m, 3, 3)
    t = t_uv[tri_uv]
    t = t - (t * nrm).sum(-1, keepdims=True) * nrm
    t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
    b = np.cross(nrm, t)
    sign = np.where((b * b_uv[tri_uv]).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    return t, sign * b


def direction_per_uv_vertex(principal, triangles, tri_uv, n_uv, tangent, bitangent) -> np.ndarray:
    """(n_uv, 3): the doubled-angle encoding (H, a_x, a_y) of ``core.curvature.encode_direction`` in each
    corner's tangent frame, averaged over the corners that share a UV vertex (the encoding is linear,
    so averaging is filtering)."""
    vid = np.asarray(triangles).reshape(-1)
    corners = curvature_core.PrincipalCurvatures(principal.k1[vid], principal.k2[vid], principal.d1[vid],
                                                 principal.normal[vid])
    enc = curvature_core.encode_direction(corners, tangent.reshape(-1, 3), bitangent.reshape(-1, 3))
    flat = np.asarray(tri_uv).reshape(-1)
    count = np.maximum(np.bincount(flat, minlength=n_uv), 1)
    return np.stack([np.bincount(flat, enc[:, c], n_uv) / count for c in range(3)], axis=1)


def _bake_layout(obj, arrays: MeshArrays, size, result):
    """(UV map name, new loop UVs or None, uv (k, 2), triangle UV indices (m, 3)): the layout the
    per-vertex maps (curvature, thickness) are baked through; sets ``result.uv_map``."""
    uv_name, new_uv = _choose_uv_map(obj, arrays, size, result.notes)
    if new_uv is not None:
        uv = new_uv[arrays.loops].reshape(-1, 2)  # one UV vertex per corner
        tri_uv = np.arange(uv.shape[0]).reshape(-1, 3)
    else:
        uv, tri_uv = arrays.uv(uv_name)
    result.uv_map = uv_name
    return uv_name, new_uv, uv, tri_uv


def _vertex_texture(values, arrays: MeshArrays, uv, tri_uv, raster):
    """(H, W, 1) float32: per-vertex ``values`` interpolated over the raster of the UV layout, the
    gutter filled (GUTTER_TEXELS).  Each UV vertex belongs to one mesh vertex, so values carry over."""
    from ..core import uvraster

    per_uv = np.zeros(len(uv))
    per_uv[np.asarray(tri_uv).ravel()] = np.asarray(values, dtype=np.float64)[arrays.triangles.ravel()]
    texture = np.where(raster.mask, raster.sample(per_uv).reshape(raster.mask.shape), 0.0)
    return uvraster.dilate(texture[..., None].astype(np.float32), raster.mask, GUTTER_TEXELS)


#: What the thickness map holds (its file's metadata, and the docs).
THICKNESS_DOC = (
    "thickness: mm through the mesh from the surface along the inward vertex normal to the first surface "
    "met (core.thickness.thickness), linear, per vertex interpolated over the texels; 100 = 100 mm or more, "
    "or no hit (the ray left the mesh)")


def vertex_thickness(obj, arrays: MeshArrays, adaptive: bool = True):
    """core.thickness.thickness of the evaluated mesh (positions in mm, as the bake reads them: object
    scale and modifiers included), its rays cast with Blender's BVH tree: a ThicknessResult in mm per
    vertex of ``arrays``.  ``adaptive`` (default) casts seeds and predicts the rest where that holds
    (core.thickness, "Adaptive": within 0.2 mm + 5 % of the exact value where the thickness is smooth),
    else every vertex is cast (the exact path).  :func:`vertex_thickness_steps` run to its end."""
    steps = vertex_thickness_steps(obj, arrays, adaptive)
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value


def vertex_thickness_steps(obj, arrays: MeshArrays, adaptive: bool = True, span=(0.0, 1.0)):
    """:func:`vertex_thickness` as a generator of ``(fraction, message)`` between steps of at most about
    a second (the fractions rise from ``span[0]`` to ``span[1]``: a bake passes its stage's share);
    returns the ThicknessResult (``thick = yield from vertex_thickness_steps(...)``).

    The tree: ``BVHTree.FromObject`` on the object evaluated in the context's depsgraph (object space,
    built in C) when its mesh is the one ``arrays`` was read from (same vertices at the same positions:
    checked), the rays turned into object space and their distances measured back along the world ray
    in mm (non-uniform scale and shear included); else (another depsgraph, a mesh that differs, a tree
    that cannot be built) ``FromPolygons`` on the world-mm arrays, as before (slower: Python lists of
    every vertex and triangle).  A mirroring transform is undone by reversing the winding, so the
    normals point outward.  Non-finite vertices cast no ray (NO_HIT_MM, counted)."""
    from mathutils.bvhtree import BVHTree

    from ..core import thickness as thickness_core

    vertices, triangles = arrays.vertices_mm, arrays.triangles
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    # A mirroring transform turns the winding in world space: reverse it, so the normals point outward.
    wound = triangles[:, ::-1] if np.linalg.det(matrix[:3, :3]) < 0 else triangles
    low, high = float(span[0]), float(span[1])
    yield low, f"thickness: BVH tree of {len(triangles):,} triangles"
    tree = None
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        mesh = obj.evaluated_get(depsgraph).data
        if (arrays.mesh is not None and len(mesh.vertices) == len(vertices)
                and len(mesh.loops) == len(arrays.mesh.loops)):
            co, co_read = np.empty(len(vertices) * 3, np.float32), np.empty(len(vertices) * 3, np.float32)
            mesh.vertices.foreach_get("co", co)
            arrays.mesh.vertices.foreach_get("co", co_read)
            world = co.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
            mm_per_unit = float(np.vdot(world, vertices) / max(np.vdot(world, world), 1e-300))
            scale = max(float(np.abs(vertices).max()), 1.0)
            if (np.array_equal(co, co_read) and mm_per_unit > 0
                    and np.allclose(world * mm_per_unit, vertices, rtol=0.0, atol=1e-9 * scale)):
                poly = np.empty(len(triangles), np.int64)
                arrays.mesh.loop_triangles.foreach_get("polygon_index", poly)
                first = np.full(len(arrays.mesh.polygons) + 1, -1, dtype=np.int64)  # a triangle of each face
                first[poly[::-1]] = np.arange(len(poly))[::-1]
                tree = BVHTree.FromObject(obj, depsgraph), np.linalg.inv(matrix), mm_per_unit, first
    except (RuntimeError, ValueError, TypeError, AttributeError, ReferenceError):
        tree = None
    if tree is not None:
        bvh, inverse, mm_per_unit, first = tree
        ray_cast = bvh.ray_cast

        def cast(origins, directions):  # world mm -> object space; distances back along the world ray
            o = (origins / mm_per_unit) @ inverse[:3, :3].T + inverse[:3, 3]
            d = directions @ inverse[:3, :3].T
            length = np.linalg.norm(d, axis=1)
            hits = list(map(ray_cast, o.tolist(), (d / length[:, None]).tolist()))
            t = np.array([h[3] if h[3] is not None else np.inf for h in hits])
            face = np.array([h[2] if h[2] is not None else -1 for h in hits], dtype=np.int64)
            return t / length * mm_per_unit, first[face]
    else:
        finite = np.isfinite(vertices).all(axis=1)
        ray_cast = BVHTree.FromPolygons(np.where(finite[:, None], vertices, 0.0).tolist(), triangles.tolist(),
                                        all_triangles=True).ray_cast

        def cast(origins, directions):  # no distance limit: a far hit is not a hole (no_hit_fraction)
            hits = list(map(ray_cast, origins.tolist(), directions.tolist()))
            return (np.array([h[3] if h[3] is not None else np.inf for h in hits]),
                    np.array([h[2] if h[2] is not None else -1 for h in hits], dtype=np.int64))

    yield low + 0.1 * (high - low), f"thickness: rays through {len(triangles):,} triangles"
    steps = thickness_core.thickness_steps(vertices, wound, None, 1.0, cast, adaptive=adaptive)
    while True:
        try:
            fraction, message = next(steps)
        except StopIteration as stop:
            return stop.value
        yield low + (0.1 + 0.9 * fraction) * (high - low), message


def _thickness_record(thick, texture, raster, arrays: MeshArrays, uv, tri_uv, notes) -> dict:
    """The record's ``thickness_stats``: core.thickness.thickness_stats over the covered texels (what the
    shader reads; a texel is no-hit where its corners' hit weight is below 1/2), the per-vertex no-hit
    fraction and the degenerate counts; notes for open or inside-out meshes and degenerate geometry."""
    from ..core import thickness as thickness_core

    hit_uv = np.zeros(len(uv))
    hit_uv[np.asarray(tri_uv).ravel()] = thick.hit.astype(np.float64)[arrays.triangles.ravel()]
    texel_hit = raster.sample(hit_uv)[raster.mask] >= 0.5
    stats = thickness_core.thickness_stats(texture[..., 0][raster.mask], ~texel_hit)
    stats.update(vertex_no_hit_fraction=thick.no_hit_fraction, degenerate_vertices=thick.degenerate_vertices,
                 degenerate_triangles=thick.degenerate_triangles)
    if thick.no_hit_fraction > 0.5:
        notes.append(f"thickness: {thick.no_hit_fraction:.0%} of the rays left the mesh (an open mesh, or "
                     f"normals pointing inwards: recalculate them outside); those read {thickness_core.NO_HIT_MM:g} mm")
    if thick.degenerate_vertices or thick.degenerate_triangles:
        notes.append(f"thickness: {thick.degenerate_vertices} vertices without a normal and "
                     f"{thick.degenerate_triangles} zero-area triangles (they read {thickness_core.NO_HIT_MM:g} mm "
                     "or are skipped)")
    return stats


def _check_settings(obj, settings: BakeSettings) -> float:
    """Refuse unknown maps, sizes, formats, a non-mesh object and bad curvature settings; returns the
    curvature smoothing in mm."""
    unknown = set(settings.maps) - set(MAPS)
    if unknown or not settings.maps:
        raise SkinShadingError(f"unknown maps {sorted(unknown)}: choose from {', '.join(MAPS)}")
    if not (16 <= int(settings.size) <= MAX_BAKE_SIZE):
        raise SkinShadingError(f"bake size must be between 16 and {MAX_BAKE_SIZE} texels, got {settings.size}")
    bad_formats = set(settings.formats) - set(FORMATS)
    if bad_formats:
        raise SkinShadingError(f"unknown formats {sorted(bad_formats)}: choose from {', '.join(FORMATS)}")
    if obj is None or obj.type != "MESH":
        raise SkinShadingError("select a mesh object to bake")
    if settings.smoothing is not None and (not isinstance(settings.smoothing, int) or isinstance(settings.smoothing, bool)
                                           or settings.smoothing < 0):
        raise SkinShadingError(f"curvature smoothing must be a whole number >= 0, got {settings.smoothing!r}")
    try:
        smoothing_mm = float(settings.smoothing_mm)
    except (TypeError, ValueError):
        smoothing_mm = float("nan")
    if not (np.isfinite(smoothing_mm) and smoothing_mm >= 0.0):
        raise SkinShadingError(f"curvature smoothing must be a length >= 0 in mm, got {settings.smoothing_mm!r}")
    if settings.curvature_measure not in curvature_core.MEASURES:
        raise SkinShadingError(f"unknown curvature measure {settings.curvature_measure!r}: choose from "
                               f"{', '.join(curvature_core.MEASURES)}")
    return smoothing_mm


def _new_result(obj, scene, settings: BakeSettings) -> BakeResult:
    """The bake's result so far: the object's mm per unit (and where it came from), a note on its size."""
    mm_per_unit, source = mm_per_unit_for(obj, scene, settings.mm_per_unit)
    result = BakeResult(obj.name, mm_per_unit, source)
    note = size_note(obj, mm_per_unit, source)
    if note:
        result.notes.append(note)
    return result


def _blur_profile(settings: BakeSettings):
    """The profile the normals are softened with (widened by the Scatter Scale); refuses a bad scale or a
    bad kernel."""
    from ..core import normalmap
    from ..core.profile import scaled

    if not (np.isfinite(settings.scatter_scale) and settings.scatter_scale > 0):
        raise SkinShadingError(f"scatter scale must be positive and finite, got {settings.scatter_scale}")
    if settings.normal_kernel not in normalmap.KERNELS:
        raise SkinShadingError(f"unknown normal kernel {settings.normal_kernel!r}: choose from "
                               f"{', '.join(normalmap.KERNELS)}")
    return scaled(settings.profile, settings.scatter_scale) if settings.scatter_scale != 1.0 else settings.profile


def _output_stems(obj, settings: BakeSettings):
    """(file stem per map, the LUT's file stem); refuses files that would be overwritten unasked."""
    stems = {"curvature": _file_stem(obj.name, "curvature"),
             "curvature_direction": _file_stem(obj.name, "curvature_direction"),
             "thickness": _file_stem(obj.name, "thickness"),
             **{f"normal_{c}": _file_stem(obj.name, f"normal_{c}") for c in "RGB"}}
    names = [stems["curvature"]] if "curvature" in settings.maps else []
    if "curvature_direction" in settings.maps:
        names.append(stems["curvature_direction"])
    if "normals" in settings.maps:
        names += [stems[f"normal_{c}"] for c in "RGB"]
    if "thickness" in settings.maps:
        names.append(stems["thickness"])
    _check_outputs(settings, names)  # refuses before anything is computed
    lut_stem = f"skin_lut_ring_{settings.lut_size}x{settings.lut_size}"
    if "lut" in settings.maps and settings.out_dir is not None:
        lut_paths = [Path(settings.out_dir) / f"{lut_stem}.{ext}" for ext in ("exr", "png", "json", "txt")]
        existing = [str(p) for p in lut_paths if p.exists()]
        if existing and not settings.overwrite:
            raise SkinShadingError(f"would overwrite {', '.join(existing)}: pass overwrite to replace them")
    return stems, lut_stem


def _vertex_curvature(arrays: MeshArrays, settings: BakeSettings, smoothing_mm, result, computed):
    """(curvature per vertex, principal curvatures or None): the measure the settings ask for; its notes,
    stats and time go to ``result``, the per-vertex attribute to ``computed`` (when the vertex count
    allows)."""
    start = time.perf_counter()
    principal = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", curvature_core.CurvatureWarning)
        if settings.smoothing is not None:  # deprecated iterations: the old bake, unchanged
            kappa = curvature_core.vertex_curvature(arrays.vertices_mm, arrays.triangles,
                                                     smoothing=settings.smoothing)
            result.notes.append(
                f"curvature smoothing given as {settings.smoothing} 1-ring iterations (deprecated: their "
                "reach depends on the mesh's resolution); baked the mean curvature with them. Pass "
                f"smoothing_mm (default {DEFAULT_SMOOTHING_MM:g} mm) instead")
            if "curvature_direction" in settings.maps or settings.curvature_measure != "mean":
                principal = curvature_core.principal_curvatures(arrays.vertices_mm, arrays.triangles,
                                                                smoothing_mm=smoothing_mm)
        elif settings.curvature_measure == "mean" and "curvature_direction" not in settings.maps:
            kappa = curvature_core.vertex_curvature(arrays.vertices_mm, arrays.triangles,
                                                     smoothing_mm=smoothing_mm)
        else:
            principal = curvature_core.principal_curvatures(arrays.vertices_mm, arrays.triangles,
                                                            smoothing_mm=smoothing_mm)
            kappa = (np.abs(principal.mean) if settings.curvature_measure == "mean"
                     else principal.largest())
    notes = dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, curvature_core.CurvatureWarning))
    result.notes.extend(notes)
    result.curvature_stats = curvature_core.curvature_stats(kappa)
    result.seconds["curvature"] = time.perf_counter() - start
    if len(kappa) == arrays.n_original_vertices:
        computed["attribute"] = kappa
    else:
        result.notes.append("modifiers change the vertex count: no curvature attribute, texture only")
    return kappa, principal


def _curvature_textures(kappa, principal, arrays: MeshArrays, layout, settings: BakeSettings, result,
                        computed):
    """The curvature and curvature direction textures (those asked for) through the bake ``layout``, into
    ``computed``; returns the layout's raster (the thickness texture reuses it)."""
    from ..core import uvraster

    uv_name, _, uv, tri_uv = layout
    start = time.perf_counter()
    size = (int(settings.size), int(settings.size))
    raster = uvraster.rasterize(uv, tri_uv, size)
    if "curvature" in settings.maps:
        computed["curvature"] = _vertex_texture(np.clip(kappa * settings.min_radius_mm, 0.0, 1.0),
                                                arrays, uv, tri_uv, raster)
    if "curvature_direction" in settings.maps:
        tangent, bitangent = _corner_tangents(arrays, uv_name, uv, tri_uv, principal.normal, result.notes)
        encoded = direction_per_uv_vertex(principal, arrays.triangles, tri_uv, len(uv), tangent, bitangent)
        texture = raster.sample(encoded)
        texture[~raster.mask] = 0.0
        computed["curvature_direction"] = uvraster.dilate(texture.astype(np.float32), raster.mask,
                                                          GUTTER_TEXELS)
    result.seconds["curvature_texture"] = time.perf_counter() - start
    return raster


def _curvature_steps(obj, arrays: MeshArrays, settings: BakeSettings, smoothing_mm, result, computed):
    """Steps of the curvature maps (attribute, texture, direction); returns (bake layout, its raster)."""
    yield 0.10, "curvature"
    kappa, principal = _vertex_curvature(arrays, settings, smoothing_mm, result, computed)
    yield 0.30, "UV layout"
    layout = _bake_layout(obj, arrays, settings.size, result)
    yield 0.40, f"curvature texture {settings.size}x{settings.size} through '{layout[0]}'"
    raster = _curvature_textures(kappa, principal, arrays, layout, settings, result, computed)
    return layout, raster


def _thickness_steps(obj, arrays: MeshArrays, settings: BakeSettings, layout, raster, result, computed):
    """Steps of the thickness map, through the curvature's ``layout`` and ``raster`` when there are (None:
    made here); returns the layout."""
    from ..core import thickness as thickness_core
    from ..core import uvraster

    yield 0.45, f"thickness: {len(arrays.vertices_mm):,} rays through '{obj.name}'"
    start = time.perf_counter()
    thick = vertex_thickness(obj, arrays)
    result.seconds["thickness"] = time.perf_counter() - start
    if layout is None:
        yield 0.48, "UV layout"
        layout = _bake_layout(obj, arrays, settings.size, result)
    uv_name, _, uv, tri_uv = layout
    yield 0.50, f"thickness texture {settings.size}x{settings.size} through '{uv_name}'"
    start = time.perf_counter()
    if raster is None:
        raster = uvraster.rasterize(uv, tri_uv, (int(settings.size), int(settings.size)))
    computed["thickness"] = np.clip(_vertex_texture(thick.mm, arrays, uv, tri_uv, raster), 0.0,
                                    thickness_core.NO_HIT_MM)
    result.thickness_stats = _thickness_record(thick, computed["thickness"], raster, arrays, uv, tri_uv,
                                               result.notes)
    result.seconds["thickness_texture"] = time.perf_counter() - start
    return layout


def _softened_normals(arrays: MeshArrays, normal_source, blur_profile, settings: BakeSettings, result):
    """``normalmap.soften``'s per-channel maps of the detailed normal map ``normal_source`` (pixels, UV
    map name, label), over the islands of its UV map on the evaluated mesh."""
    from ..core import normalmap, uvraster

    normal_pixels, normal_uv_name, _ = normal_source
    start = time.perf_counter()
    if normal_uv_name not in arrays.uv_names:
        raise SkinShadingError(f"the normal map's UV map '{normal_uv_name}' is not on the evaluated mesh")
    nuv, ntri = arrays.uv(normal_uv_name)
    height, width = normal_pixels.shape[:2]
    density = uvraster.texel_density_mm(arrays.vertices_mm, nuv, arrays.triangles, ntri, (width, height))
    islands, _ = uvraster.uv_islands(ntri, len(nuv))
    raster = uvraster.rasterize(nuv, ntri, (width, height))
    island_map = np.where(raster.mask, islands[np.maximum(raster.face, 0)], -1)
    softened = normalmap.soften(normal_pixels, island_map, density, blur_profile,
                                convention=settings.normal_convention, mask=raster.mask,
                                kernel=settings.normal_kernel)
    result.seconds["normals"] = time.perf_counter() - start
    return softened


def _compute_maps(obj, arrays: MeshArrays, settings: BakeSettings, smoothing_mm, blur_profile, result):
    """Steps computing every map asked for, changing nothing in the file; returns (the maps by name, and
    "attribute" for the curvature per vertex; the new loop UVs to store, or None)."""
    computed = {}
    layout = raster = None  # the UV layout (and its raster) the per-vertex maps share
    if "normals" in settings.maps:
        normal_source = _normal_source(obj, settings)
    if "curvature" in settings.maps or "curvature_direction" in settings.maps:
        layout, raster = yield from _curvature_steps(obj, arrays, settings, smoothing_mm, result, computed)
    if "thickness" in settings.maps:
        layout = yield from _thickness_steps(obj, arrays, settings, layout, raster, result, computed)
    if "normals" in settings.maps:
        yield 0.55, f"softening the normal map {normal_source[2]} per channel"
        computed["normals"] = _softened_normals(arrays, normal_source, blur_profile, settings, result)
    if "lut" in settings.maps:
        yield 0.85, "LUT"
        computed["lut"] = lut_core.generate(settings.lut_size, settings.lut_size,
                                            min_radius_mm=settings.min_radius_mm, profile=settings.profile)
    return computed, (None if layout is None else layout[1])


def _store_uv_map(obj, new_uv, mesh_uv_count, created):
    """Write the new layout's loop UVs into the bake's UV map, made (and listed in ``created``) if missing."""
    layer = obj.data.uv_layers.get(BAKE_UV_MAP)
    if layer is None:
        layer = obj.data.uv_layers.new(name=BAKE_UV_MAP, do_init=False)
        if layer is None:
            raise SkinShadingError(f"'{obj.name}' has the maximum number of UV maps: remove one to bake")
        created.append(("uv", layer.name))
    layer.data.foreach_set("uv", new_uv[:mesh_uv_count].astype(np.float32).ravel())


def _store_maps(obj, computed, result):
    """The curvature attribute and the baked images in the file; the images' names go to ``result``."""
    if "attribute" in computed:
        attribute = obj.data.attributes.get("skin_curvature")
        if attribute is not None and (attribute.domain != "POINT" or attribute.data_type != "FLOAT"):
            obj.data.attributes.remove(attribute)
            attribute = None
        attribute = attribute or obj.data.attributes.new("skin_curvature", "FLOAT", "POINT")
        attribute.data.foreach_set("value", computed["attribute"].astype(np.float32))
    if "curvature" in computed:
        result.curvature_image = _store_image(f"{obj.name} Curvature", computed["curvature"]).name
    if "curvature_direction" in computed:
        result.curvature_direction_image = _store_image(f"{obj.name} Curvature Direction",
                                                        computed["curvature_direction"]).name
    if "thickness" in computed:
        result.thickness_image = _store_image(f"{obj.name} Thickness", computed["thickness"]).name
    if "normals" in computed:
        result.normal_images = tuple(
            _store_image(f"{obj.name} Normal {c}", computed["normals"][c]).name for c in "RGB")


def _bake_record(settings: BakeSettings, result: BakeResult, smoothing_mm) -> dict:
    """The record stored on the object (``BAKE_KEY``, read by ``apply_skin_material``)."""
    return {"uv_map": result.uv_map, "curvature_image": result.curvature_image,
            "profile": settings.profile.name, "scatter_scale": float(settings.scatter_scale),
            "normal_images": list(result.normal_images), "mm_per_unit": result.mm_per_unit,
            "min_radius_mm": settings.min_radius_mm, "normal_convention": settings.normal_convention,
            "curvature_stats": result.curvature_stats or None,
            "curvature_measure": settings.curvature_measure if settings.smoothing is None else "mean",
            "curvature_smoothing_mm": smoothing_mm if settings.smoothing is None else None,
            "curvature_smoothing_iterations": settings.smoothing,
            "curvature_direction_image": result.curvature_direction_image,
            "thickness_image": result.thickness_image, "thickness_stats": result.thickness_stats or None}


def _store_in_file(obj, settings: BakeSettings, computed, new_uv, mesh_uv_count, smoothing_mm, result):
    """Store the computed maps, the new UV map and the bake's record in the .blend; a UV map made here is
    removed again if storing fails."""
    created = []
    try:
        if new_uv is not None:
            _store_uv_map(obj, new_uv, mesh_uv_count, created)
        _store_maps(obj, computed, result)
        obj[BAKE_KEY] = json.dumps(_bake_record(settings, result, smoothing_mm))
    except Exception:
        for kind, name in created:
            if kind == "uv" and obj.data.uv_layers.get(name) is not None:
                obj.data.uv_layers.remove(obj.data.uv_layers[name])
        raise


def bake_steps(obj, settings: BakeSettings, scene=None, depsgraph=None):
    """Generator of (fraction, message); returns a BakeResult (see the module docstring)."""
    scene = scene or bpy.context.scene
    smoothing_mm = _check_settings(obj, settings)
    result = _new_result(obj, scene, settings)
    blur_profile = _blur_profile(settings)
    stems, lut_stem = _output_stems(obj, settings)

    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    clock = time.perf_counter()
    yield 0.02, f"reading '{obj.name}' ({result.mm_per_unit:g} mm per unit, from {result.mm_per_unit_source})"
    arrays = mesh_arrays(obj, depsgraph, result.mm_per_unit)
    try:
        computed, new_uv = yield from _compute_maps(obj, arrays, settings, smoothing_mm, blur_profile, result)
    except ValueError as ex:  # bad data met by the numerical cores reaches the user as a message
        raise SkinShadingError(f"cannot bake '{obj.name}': {ex}") from ex
    finally:
        mesh_uv_count = len(arrays.mesh.loops) if arrays.mesh is not None else 0
        arrays.release()

    # Everything is computed.  Files first: if writing fails, the .blend has not changed.
    if settings.out_dir is not None:
        yield 0.90, f"writing files to {settings.out_dir}"
        result.files = export(computed, stems, settings, lut_stem)
    # Only now does the .blend change.
    yield 0.95, "storing images"
    _store_in_file(obj, settings, computed, new_uv, mesh_uv_count, smoothing_mm, result)

    result.seconds["total"] = time.perf_counter() - clock
    yield 1.0, "done"
    return result


def export(computed, stems, settings, lut_stem):
    """Write the computed maps with OpenImageIO (atomic per file); returns the paths written."""
    from ..core import imagefile

    images.expose_openimageio()
    folder = Path(settings.out_dir)
    written = []
    try:
        _write_all(computed, stems, settings, lut_stem, folder, written, imagefile)
    except (OSError, ValueError, RuntimeError) as ex:
        for path in written:
            Path(path).unlink(missing_ok=True)  # files this run created or replaced
        raise SkinShadingError(f"cannot write the baked files to {folder}: {ex}") from ex
    return written


def _write_all(computed, stems, settings, lut_stem, folder, written, imagefile):
    meta = {"skin_shading:map": ""}

    def write(stem, pixels, what):
        for fmt in settings.formats:
            path = folder / f"{stem}.{fmt}"
            imagefile.write_image(path, pixels, overwrite=settings.overwrite, colorspace="Non-Color",
                                  metadata={**meta, "skin_shading:map": what})
            written.append(str(path))

    if "curvature" in computed:
        write(stems["curvature"], np.repeat(computed["curvature"], 3, axis=2),
              f"curvature LUT axis s = clamp(curvature_per_mm * {settings.min_radius_mm:g}, 0, 1)")
    if "curvature_direction" in computed:
        # Signed values: float EXR whatever the formats asked for (an 8/16-bit PNG cannot hold them).
        path = folder / f"{stems['curvature_direction']}.exr"
        imagefile.write_image(path, computed["curvature_direction"], overwrite=settings.overwrite, colorspace="Non-Color",
                              metadata={**meta, "skin_shading:map": CURVATURE_DIRECTION_DOC})
        written.append(str(path))
    if "thickness" in computed:  # mm, up to NO_HIT_MM: float EXR whatever the formats asked for
        path = folder / f"{stems['thickness']}.exr"
        imagefile.write_image(path, np.repeat(computed["thickness"], 3, axis=2), overwrite=settings.overwrite,
                              colorspace="Non-Color", metadata={**meta, "skin_shading:map": THICKNESS_DOC})
        written.append(str(path))
    if "normals" in computed:
        for c in "RGB":
            write(stems[f"normal_{c}"], computed["normals"][c],
                  f"tangent-space normal softened for {c}, {settings.normal_convention} convention")
    if "lut" in computed:
        lut = computed["lut"]
        for ext in ("exr", "png"):
            path = folder / f"{lut_stem}.{ext}"
            imagefile.write_image(path, lut.data, overwrite=settings.overwrite, colorspace="Non-Color",
                                  metadata={"skin_shading:map": "pre-integrated diffuse LUT"})
            written.append(str(path))
        for ext, text in (("json", lut.sidecar_json()), ("txt", lut_readme(lut, lut_stem))):
            path = folder / f"{lut_stem}.{ext}"
            imagefile.write_text(path, text, overwrite=settings.overwrite)
            written.append(str(path))


def lut_readme(lut, stem) -> str:
    """The short text for game engines that travels with an exported LUT."""
    axes = lut.axes
    return f"""{stem}: pre-integrated skin diffusion LUT ({lut.model} model, profile {lut.profile.name})

Size: {axes.width} x {axes.height} texels, RGB, linear values in [0, 1].
Colour space: data (Non-Color / raw / linear). Do not apply an sRGB transfer; import as a linear texture.
Files: {stem}.exr (float32, lossless), {stem}.png (16-bit; row 0 of the data is the BOTTOM row of the image).

Axes:
  t = N.L * 0.5 + 0.5                      (N.L of the per-channel normal and the light)
  s = clamp(curvature_per_mm * {axes.min_radius_mm:g}, 0, 1)   (curvature = 1/radius in 1/mm; s = 0 is flat)
Sampling (bilinear, clamp to edge, no mipmaps):
  u = (0.5 + t * ({axes.width} - 1)) / {axes.width}
  v = (0.5 + s * ({axes.height} - 1)) / {axes.height}       (v = 0 at the bottom row; flip for top-left origins)
Shading: diffuse_c = LUT(u_c, v).c for c in R, G, B, each with its own normal.
At s = 0 the LUT equals saturate(N.L) exactly.
"""


def bake_settings_for(obj, **settings) -> BakeSettings:
    """Bake settings for ``obj``: the softened normals are blurred with the profile and Scatter Scale of
    its skin material, when it has one."""
    from . import options as options_module
    from .surface import group_node, is_skin

    material = obj.active_material if obj is not None else None
    if is_skin(material) and "profile" not in settings:
        options = options_module.read(material)
        if options is not None:
            settings["profile"] = options_module.profile_for(options)
        group = group_node(material)
        if group is not None and "scatter_scale" not in settings:
            settings["scatter_scale"] = float(group.inputs["Scatter Scale"].default_value)
    return BakeSettings(**settings)


def bake(obj, settings: BakeSettings, scene=None, progress=None) -> BakeResult:
    """Run ``bake_steps`` to the end, reporting ``progress(fraction, message)`` if given."""
    steps = bake_steps(obj, settings, scene)
    while True:
        try:
            fraction, message = next(steps)
        except StopIteration as done:
            return done.value
        if progress is not None:
            progress(fraction, message)
