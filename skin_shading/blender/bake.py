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
from ..core import imagefile
from ..core import lut as lut_core
from ..core import steps as steps_core
from ..core import udim
from ..core.profile import DEON_SKIN
from ..errors import SkinShadingError
from . import bake_store, images, memory
from . import pose as pose_module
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
    # What is read: "REST" (armatures at rest, shape keys at the basis, modifiers at their render settings:
    # blender.pose) or "EVALUATED" (the viewport's mesh, as bakes before 2026-12-24 did).
    pose: str = pose_module.DEFAULT_POSE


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
    tiles: list = field(default_factory=list)  # UDIM tiles of the curvature/thickness maps ([1001]: one image)
    normal_tiles: list = field(default_factory=list)  # UDIM tiles of the softened normal maps
    tile_faces: dict = field(default_factory=dict)  # faces across tile borders, outside every tile, invalid UVs
    pose: str = pose_module.DEFAULT_POSE  # the pose read (BakeSettings.pose)


@dataclass
class BakeLayout:
    """The UV layout the per-vertex maps are baked through: its map's name, new loop UVs to store (an
    xatlas layout) or None, the deduplicated UVs (k, 2) and triangle UV indices (m, 3), its tiles."""

    uv_name: str
    new_uv: np.ndarray | None
    uv: np.ndarray
    tri_uv: np.ndarray
    tiles: udim.TileLayout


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
        """(uv (k, 2), triangle uv indices (m, 3)) for the UV map ``name``: loops deduplicated by vertex and UV
        (computed once per map and kept)."""
        return steps_core.run(self.uv_steps(name))

    def uv_steps(self, name):
        """:meth:`uv` as a generator with a step between reading the corners and deduplicating them (at
        1.7M triangles each takes about a second)."""
        cache = self.__dict__.setdefault("_uv_cache", {})
        if name not in cache:
            layer = self.mesh.uv_layers[name]
            # float32 and int32 buffers: what Blender stores, read without a per-item conversion
            loop_uv = np.empty(len(self.mesh.loops) * 2, dtype=np.float32)
            layer.data.foreach_get("uv", loop_uv)
            loop_vertex = np.empty(len(self.mesh.loops), dtype=np.int32)
            self.mesh.loops.foreach_get("vertex_index", loop_vertex)
            yield
            loop_uv = loop_uv.reshape(-1, 2).astype(np.float64)
            unique, inverse = dedupe_corners(loop_vertex.astype(np.int64), loop_uv)
            cache[name] = (unique, inverse[self.loops])
        return cache[name]

    def tiles(self, name):
        """The UDIM tiles (``core.udim.tile_layout``) of the UV map ``name`` (computed once and kept)."""
        cache = self.__dict__.setdefault("_tile_cache", {})
        if name not in cache:
            cache[name] = udim.tile_layout(*self.uv(name))
        return cache[name]

    def release(self):
        if self.owner is not None and self.mesh is not None:
            self.owner.to_mesh_clear()
        self.mesh = self.owner = None


def dedupe_corners(loop_vertex, loop_uv):
    """(uv (k, 2), index (n,) into it) of corners that are one UV vertex: the same mesh vertex and the
    same UV to 7 decimals (as Blender's islands); the UV vertices ordered by (vertex, UV).  One sort of the
    corners by vertex (each packed with its index into one int64), then the corners of the vertices that
    carry more than one UV (seams: a few per cent) sorted by UV too: a 1.7M-triangle mesh's 4.5M corners
    in about 0.7 s (a two-key lexsort of all of them took 1.1-1.9 s, ``np.unique(axis=0)`` several)."""
    loop_vertex = np.asarray(loop_vertex, dtype=np.int64)
    rounded = np.round(loop_uv, 7)
    with np.errstate(invalid="ignore"):
        q = np.clip(np.rint(np.nan_to_num(rounded) * 1e7), -(2**31) + 1, 2**31 - 1).astype(np.int64)
    key = (q[:, 0] << 32) | (q[:, 1] + 2**31)  # one integer per UV (|uv| < 214)
    del q
    n = len(loop_vertex)
    bits = max(int(n - 1).bit_length(), 1)
    if n == 0 or int(loop_vertex.max()) >= 1 << (63 - bits) or int(loop_vertex.min()) < 0:
        order = np.lexsort((key, loop_vertex))  # (vertex indices too large to pack with the corner's)
        sv = loop_vertex[order]
    else:
        packed = np.sort((loop_vertex << bits) | np.arange(n, dtype=np.int64))  # stable: the index breaks ties
        order, sv = packed & ((1 << bits) - 1), packed >> bits
        del packed
    sk = key[order]
    same_vertex = sv[1:] == sv[:-1]
    mixed = same_vertex & (sk[1:] != sk[:-1])
    if mixed.any():
        group = np.cumsum(np.append(True, ~same_vertex)) - 1
        mixed_group = np.zeros(int(group[-1]) + 1, dtype=bool)
        mixed_group[group[1:][mixed]] = True
        sel = np.flatnonzero(mixed_group[group])
        by_uv = sel[np.lexsort((sk[sel], sv[sel]))]
        order[sel], sk[sel] = order[by_uv], sk[by_uv]
    new = np.empty(n, dtype=bool)
    new[:1] = True
    new[1:] = ~same_vertex | (sk[1:] != sk[:-1])
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return rounded[order[new]], inverse


def mesh_arrays(obj, depsgraph, mm_per_unit, pose="EVALUATED", notes=None) -> MeshArrays:
    """Read the mesh of ``obj`` in world-scaled millimetres: the evaluated mesh (modifiers applied), or with
    ``pose="REST"`` the rest pose (``blender.pose.rest_pose``: everything it changes is restored before
    this returns; what it changed goes to ``notes``)."""
    if obj is None or obj.type != "MESH":
        raise SkinShadingError("select a mesh object to bake")
    if pose == "EVALUATED":
        evaluated = obj.evaluated_get(depsgraph)
        return _read_mesh(obj, evaluated.to_mesh(), evaluated, mm_per_unit)
    with pose_module.rest_pose(obj, depsgraph) as changed:
        evaluated = obj.evaluated_get(depsgraph)
        if not changed:  # nothing re-evaluates the object: its own copy stays valid
            return _read_mesh(obj, evaluated.to_mesh(), evaluated, mm_per_unit)
        # The restore re-evaluates the object, which frees a to_mesh() copy: copy it out.
        owner = pose_module.TemporaryMesh.copy_of(evaluated, depsgraph)
        arrays = _read_mesh(obj, owner.mesh, owner, mm_per_unit)
    if notes is not None:
        notes.append(pose_module.rest_pose_note(changed))
    return arrays


def _read_mesh(obj, mesh, owner, mm_per_unit) -> MeshArrays:
    """``MeshArrays`` of ``mesh`` (an evaluated copy of ``obj``'s, freed with ``owner.to_mesh_clear()``, also
    when reading it fails)."""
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
        return MeshArrays(
            vertices_mm=world * mm_per_unit,
            triangles=triangles.reshape(-1, 3),
            loops=loops.reshape(-1, 3),
            uv_names=[layer.name for layer in mesh.uv_layers],
            n_original_vertices=len(obj.data.vertices),
            n_original_loops=len(obj.data.loops),
            mesh=mesh,
            owner=owner,
        )
    except BaseException:  # a KeyboardInterrupt too: the copy is freed
        owner.to_mesh_clear()
        raise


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

    Returns (name, loop UVs to write into a new map or None).  A UDIM layout (faces outside the first
    tile) is never unwrapped again: each tile's overlap is checked, and reported, on its own."""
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
        tiles = arrays.tiles(name)
        check = (min(size, 1024), min(size, 1024))
        if tiles.is_udim:
            for tile, faces in tiles.faces.items():
                overlap = uvraster.overlap_fraction(uv - udim.tile_origin(tile), tri_uv[faces], check)
                if overlap > 0.001:
                    notes.append(f"UV map '{name}' overlaps on {overlap:.1%} of tile {tile}'s texels: baked as it "
                                 "is (a UDIM layout is not unwrapped again); the overlapping faces share texels")
            return name, None
        overlap = uvraster.overlap_fraction(uv, tri_uv, check)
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
BAKED_IMAGE_KEY = bake_store.BAKED_IMAGE_KEY




def _normal_source_steps(obj, settings):
    """Steps returning ({tile: loader of float (H, W, 3+) pixels in [0, 1]}, UV map name, label, tiled) of
    the detailed normal map: a file (``<UDIM>`` in its path for tiles; a single file is read now, band by
    band), or the material's image (a UDIM image's tiles read from their files or packed data)."""
    if settings.normal_map_path:
        uv_name = obj.data.uv_layers.active.name if obj.data.uv_layers.active else None
        path = str(settings.normal_map_path)
        tiles = bake_store.file_tiles(path)
        if "<UDIM>" not in path:
            # Read now: a missing or corrupt file is refused before anything is computed.
            try:
                pixels = yield from imagefile.read_image_steps(path)
            except Exception as ex:
                raise SkinShadingError(f"cannot read the normal map {path}: {ex}") from ex
            tiles = {udim.FIRST_TILE: lambda: pixels}
        return tiles, uv_name, path, "<UDIM>" in path
    image, uv_name = find_normal_map(obj)
    if image is None:
        raise SkinShadingError(
            f"'{obj.name}' has no normal map to soften: connect an Image Texture through a Normal Map node "
            "to its material (or pass a normal map file), or bake only the curvature")
    if image.source == "TILED":
        return bake_store.image_tiles(image), uv_name, image.name, True
    width, height = image.size
    if width == 0 or height == 0:
        raise SkinShadingError(f"the normal map image '{image.name}' has no pixels (missing file?)")

    def load():
        pixels = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(height, width, 4)[..., :3]

    return {udim.FIRST_TILE: load}, uv_name, image.name, False


def _check_outputs(settings, names):
    """Paths the bake will write (``names``: file names without extension, a tile number in those of
    UDIM maps); refuses existing files (unless overwrite) before anything is written."""
    if settings.out_dir is None:
        return []
    folder = Path(settings.out_dir)
    if not folder.is_dir():
        raise SkinShadingError(f"output folder {folder} does not exist" if not folder.exists()
                               else f"output path {folder} is not a folder")
    if not os.access(folder, os.W_OK):
        raise SkinShadingError(f"output folder {folder} is not writable")
    paths = [folder / f"{name}.{fmt}" for name, formats in names for fmt in formats]
    paths = list(dict.fromkeys(paths))
    existing = [str(p) for p in paths if p.exists()]
    if existing and not settings.overwrite:
        shown = ", ".join(existing[:6]) + (f" and {len(existing) - 6} more" if len(existing) > 6 else "")
        raise SkinShadingError(f"would overwrite {shown}: pass overwrite to replace them")
    return paths


#: Maps written as float EXR whatever the formats (values outside [0, 1]).
_EXR_ONLY_KEYS = ("curvature_direction", "thickness")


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


def _bake_layout(obj, arrays: MeshArrays, size, result) -> BakeLayout:
    """The layout the per-vertex maps (curvature, thickness) are baked through, with its tiles; sets
    ``result.uv_map``, ``result.tiles`` and notes on faces across tiles or outside every tile."""
    uv_name, new_uv = _choose_uv_map(obj, arrays, size, result.notes)
    if new_uv is not None:
        uv = new_uv[arrays.loops].reshape(-1, 2)  # one UV vertex per corner
        tri_uv = np.arange(uv.shape[0]).reshape(-1, 3)
        tiles = udim.tile_layout(uv, tri_uv)
    else:
        uv, tri_uv = arrays.uv(uv_name)
        tiles = arrays.tiles(uv_name)
    _tile_notes(tiles, uv_name, result.notes)
    result.uv_map = uv_name
    result.tiles = tiles.tiles
    result.tile_faces = {"crossing": tiles.crossing_faces, "outside": tiles.outside_faces,
                         "invalid": tiles.invalid_faces}
    return BakeLayout(uv_name, new_uv, uv, tri_uv, tiles)




#: What the thickness map holds (its file's metadata, and the docs).
THICKNESS_DOC = (
    "thickness code exp(-d / 4 mm) (core.thickness.encode_thickness), d the mm through the mesh from the "
    "surface along the inward vertex normal to the first surface met (core.thickness.thickness), encoded per "
    "vertex, spread sideways over 2 mm (core.thickness.spread_code) and interpolated over the texels; 0 = no "
    "hit (the ray left the mesh) or 100 mm or more")


#: True: the thickness map as baked before the lateral spread (the mm interpolated over the texels, then
#: encoded); only for evaluation.transmission_study's before/after frames and the test that tells them apart.
_THICKNESS_TEXELS_FROM_MM = False


def thickness_code_per_vertex(thick, arrays: MeshArrays) -> np.ndarray:
    """:func:`thickness_code_per_vertex_steps` run to its end."""
    return steps_core.run(thickness_code_per_vertex_steps(thick, arrays))


def thickness_code_per_vertex_steps(thick, arrays: MeshArrays):
    """Steps of the thickness map's code per vertex of ``arrays``: :func:`_unspread_code` of ``thick``,
    spread over the surface by core.thickness.spread_code_steps (LATERAL_SPREAD_MM, in the mesh's mm; an
    implicit solve in steps on large meshes)."""
    from ..core import thickness as thickness_core

    return (yield from thickness_core.spread_code_steps(_unspread_code(thick), arrays.vertices_mm,
                                                        arrays.triangles, thickness_core.LATERAL_SPREAD_MM))


def _unspread_code(thick) -> np.ndarray:
    """core.thickness.encode_thickness of ``thick`` per vertex (0 where the ray left the mesh)."""
    from ..core import thickness as thickness_core

    return thickness_core.encode_thickness(thick.mm, ~thick.hit | (thick.mm >= thickness_core.NO_HIT_MM))


#: The thickness code's name among the curvature's ``also_smooth`` fields (:func:`_spread_with_curvature`).
_CODE_FIELD = "the thickness code"


def _spread_with_curvature(arrays: MeshArrays, settings: BakeSettings, smoothing_mm) -> bool:
    """Whether the thickness code is spread by the curvature's own heat solve (``also_smooth`` of
    core.curvature.principal_curvatures_steps): the same implicit solve that core.thickness.spread_code_steps
    runs on a mesh of over SPREAD_EXPLICIT_MAX_TRIANGLES triangles, with the mesh prepared and the multigrid
    built once (the 1.7M-triangle head: 1.5-2.6 s instead of 4.8-4.9 s).  Then the rays are cast before the
    curvature.  Smaller meshes keep the explicit spread (exactly Gaussian); a bake that asks for the mean
    curvature (its own solver) or with the deprecated iterations, or a smoothing too far from the spread's
    2 mm, spreads on its own."""
    from ..core import thickness as thickness_core

    lo, hi = (ratio ** 0.5 for ratio in curvature_core.SHARED_RATIO)
    maps = settings.maps
    principal = settings.curvature_measure != "mean" or "curvature_direction" in maps
    return ("thickness" in maps and ("curvature" in maps or "curvature_direction" in maps) and principal
            and settings.smoothing is None
            and len(arrays.triangles) > thickness_core.SPREAD_EXPLICIT_MAX_TRIANGLES
            and smoothing_mm > 0.0 and lo * smoothing_mm <= thickness_core.LATERAL_SPREAD_MM <= hi * smoothing_mm)


def vertex_thickness(obj, arrays: MeshArrays, adaptive: bool = True):
    """core.thickness.thickness of the evaluated mesh (positions in mm, as the bake reads them: object
    scale and modifiers included), its rays cast with Blender's BVH tree: a ThicknessResult in mm per
    vertex of ``arrays``.  ``adaptive`` (default) casts seeds and predicts the rest where that holds
    (core.thickness, "Adaptive": within 0.2 mm + 5 % of the exact value where the thickness is smooth),
    else every vertex is cast (the exact path).  :func:`vertex_thickness_steps` run to its end."""
    return steps_core.run(vertex_thickness_steps(obj, arrays, adaptive))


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


def _thickness_record(thick, covered_mm, covered_no_hit, notes, vertices_mm=None, triangles=None) -> dict:
    """The record's ``thickness_stats``: core.thickness.thickness_stats over the covered texels of every
    tile (what the shader reads), the per-vertex no-hit fraction and the degenerate counts, and the thin
    share of the surface by area (``thin_area_fraction``, core.thickness.thin_area_fraction over the mesh in
    mm: what the plan weighs against the size on screen); notes for open or inside-out meshes and degenerate
    geometry."""
    from ..core import thickness as thickness_core

    stats = thickness_core.thickness_stats(covered_mm, covered_no_hit)
    if vertices_mm is not None and triangles is not None:
        stats["thin_area_fraction"] = thickness_core.thin_area_fraction(thick.mm, vertices_mm, triangles)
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
    if settings.pose not in pose_module.POSES:
        raise SkinShadingError(f"unknown pose {settings.pose!r}: choose from {', '.join(pose_module.POSES)}")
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
    """(file stem per map key, the LUT's file stem); refuses LUT files that would be overwritten unasked
    (the maps' files are checked once their tiles are known: ``_check_outputs``)."""
    stems = {"curvature": _file_stem(obj.name, "curvature"),
             "curvature_direction": _file_stem(obj.name, "curvature_direction"),
             "thickness": _file_stem(obj.name, "thickness"),
             **{f"normal_{c}": _file_stem(obj.name, f"normal_{c}") for c in "RGB"}}
    if settings.out_dir is not None:
        _check_outputs(settings, [])  # the folder: refused before anything is read
    lut_stem = f"skin_lut_ring_{settings.lut_size}x{settings.lut_size}"
    if "lut" in settings.maps and settings.out_dir is not None:
        lut_paths = [Path(settings.out_dir) / f"{lut_stem}.{ext}" for ext in ("exr", "png", "json", "txt")]
        existing = [str(p) for p in lut_paths if p.exists()]
        if existing and not settings.overwrite:
            raise SkinShadingError(f"would overwrite {', '.join(existing)}: pass overwrite to replace them")
    return stems, lut_stem


def _caught_steps(steps, span, notes):
    """Re-yield a core generator's ``(fraction, message)`` with the fraction mapped into ``span`` of the
    bake's progress; its CurvatureWarnings become ``notes`` (caught around each step only, so nothing
    else is filtered while the bake waits between steps).  Returns the generator's value."""
    low, high = span
    caught_all = []
    while True:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", curvature_core.CurvatureWarning)
            try:
                fraction, message = next(steps)
            except StopIteration as done:
                value = done.value
                fraction = None
        caught_all += [str(w.message) for w in caught if issubclass(w.category, curvature_core.CurvatureWarning)]
        if fraction is None:
            notes.extend(m for m in dict.fromkeys(caught_all) if m not in notes)
            return value
        yield low + (high - low) * min(max(float(fraction), 0.0), 1.0), message


def _spanned_steps(steps, span):
    """Re-yield a core generator's ``(fraction, message)`` with the fraction mapped into ``span``; its value.
    (The curvature's core appends its notes to a list it is given: nothing here touches the process-wide
    warnings filters, which ``warnings.catch_warnings`` in :func:`_caught_steps` does.)"""
    low, high = span
    while True:
        try:
            fraction, message = next(steps)
        except StopIteration as done:
            return done.value
        yield low + (high - low) * min(max(float(fraction), 0.0), 1.0), message


def _vertex_curvature(arrays: MeshArrays, settings: BakeSettings, smoothing_mm, result, computed, notes,
                      span=(0.10, 0.30), also_smooth=None):
    """Steps of the curvature per vertex, the measure the settings ask for; returns (curvature, principal
    curvatures or None).  Its notes go to ``notes`` (a list), its stats and time to ``result``, the
    per-vertex attribute to ``computed`` (when the vertex count allows).  ``also_smooth``: fields for
    the principal curvatures' heat solve (:func:`_spread_with_curvature` says when it runs)."""
    start = time.perf_counter()
    principal = None
    v, f = arrays.vertices_mm, arrays.triangles
    found = []
    if settings.smoothing is not None:  # deprecated iterations: the old bake, unchanged
        kappa = yield from _spanned_steps(
            curvature_core.vertex_curvature_steps(v, f, smoothing=settings.smoothing, notes=found), span)
        found.append(
            f"curvature smoothing given as {settings.smoothing} 1-ring iterations (deprecated: their "
            "reach depends on the mesh's resolution); baked the mean curvature with them. Pass "
            f"smoothing_mm (default {DEFAULT_SMOOTHING_MM:g} mm) instead")
        if "curvature_direction" in settings.maps or settings.curvature_measure != "mean":
            principal = yield from _spanned_steps(
                curvature_core.principal_curvatures_steps(v, f, smoothing_mm=smoothing_mm, notes=found), span)
    elif settings.curvature_measure == "mean" and "curvature_direction" not in settings.maps:
        kappa = yield from _spanned_steps(
            curvature_core.vertex_curvature_steps(v, f, smoothing_mm=smoothing_mm, notes=found), span)
    else:
        principal = yield from _spanned_steps(
            curvature_core.principal_curvatures_steps(v, f, smoothing_mm=smoothing_mm, notes=found,
                                                      also_smooth=also_smooth), span)
        kappa = np.abs(principal.mean) if settings.curvature_measure == "mean" else principal.largest()
    notes.extend(m for m in dict.fromkeys(found) if m not in notes)
    result.curvature_stats = curvature_core.curvature_stats(kappa)
    result.seconds["curvature"] = time.perf_counter() - start
    if len(kappa) == arrays.n_original_vertices:
        computed["attribute"] = kappa
    else:
        notes.append("modifiers change the vertex count: no curvature attribute, texture only")
    return kappa, principal


def _file_names(stems, store_keys, tiles, settings):
    """(file name without extension, formats) of every file the export writes: ``store_keys`` the maps,
    ``tiles`` {map key: tile numbers, or None for a single image}."""
    names = []
    for key in store_keys:
        formats = ("exr",) if key in _EXR_ONLY_KEYS else settings.formats
        numbers = tiles.get(key)
        for number in numbers or [None]:
            names.append((Path(udim.tile_path(stems[key], number, "x")).stem, formats))
    return names


def _tile_notes(tiles, uv_name, notes):
    if tiles.is_udim:
        notes.append(f"UV map '{uv_name}' uses the UDIM tiles {', '.join(map(str, tiles.tiles))}: one image "
                     f"tile each; {tiles.crossing_faces} faces cross a tile border (baked into every tile they cover)")
    if tiles.outside_faces:
        notes.append(f"UV map '{uv_name}': {tiles.outside_faces} faces reach outside every UDIM tile (negative u "
                     "or v, or u >= 10): their parts there are not baked")
    if tiles.invalid_faces:
        notes.append(f"UV map '{uv_name}': {tiles.invalid_faces} faces have UVs that are not numbers: not baked")
    if not tiles.tiles:
        raise SkinShadingError(f"UV map '{uv_name}' has no face inside a UDIM tile (u in [0, 10), v >= 0): "
                               "nothing to bake through it")


def _per_uv(values, arrays: MeshArrays, layout: BakeLayout) -> np.ndarray:
    """Per-vertex ``values`` carried to the layout's UV vertices (each belongs to one mesh vertex)."""
    per_uv = np.zeros(len(layout.uv))
    per_uv[layout.tri_uv.ravel()] = np.asarray(values, dtype=np.float64)[arrays.triangles.ravel()]
    return per_uv


def _texture(per_uv, raster, sampled=None):
    """(H, W, C) float32: per-UV-vertex values interpolated over ``raster`` (or ``sampled``, that
    interpolation made already), the gutter filled."""
    from ..core import uvraster

    texture = raster.sample(per_uv) if sampled is None else sampled
    if texture.ndim == 2:
        texture = texture[..., None]
    texture[~raster.mask] = 0.0
    return uvraster.dilate(texture, raster.mask, GUTTER_TEXELS)


def _as_steps(steps, fraction, message):
    """Each step of ``steps`` (a generator yielding anything) as the bake's (``fraction``, ``message``);
    returns its value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value
        yield fraction, message


def _keep(store, key, tile, pixels, fraction, message):
    """Steps of ``store.put_steps``: the map written to the store's file band by band."""
    yield fraction, message
    yield from _as_steps(store.put_steps(key, tile, pixels), fraction, message)


def _tile_raster_steps(uv, tri_uv, tile, faces, size):
    """Steps of the raster of the ``faces`` of ``tile``: the layout moved so the tile is [0, 1]^2 (the
    rasteriser writes only texels inside it, so a face across a border is clipped into each tile it
    covers); returns the Raster."""
    from ..core import uvraster

    shifted = uv - np.asarray(udim.tile_origin(tile), dtype=np.float64)
    return (yield from uvraster.rasterize_steps(shifted, tri_uv[faces], size))


def _vertex_texture_steps(obj, arrays: MeshArrays, layout: BakeLayout, settings: BakeSettings, kappa,
                          principal, thick, result, store, coverage=None, code=None):
    """Steps writing the per-vertex maps asked for (curvature, its direction, thickness) tile by tile
    through ``layout`` into ``store``; one raster a tile, dropped after it.  ``coverage``: a dict that
    gets each tile's face-per-texel image ``{tile: Raster without barycentrics}`` for the softened
    normals, when they are baked through the same UV map at the same size (one rasterisation, not two).
    ``code``: the thickness code per vertex, already spread (else it is spread here)."""
    from ..core import thickness as thickness_core
    from ..core import uvraster

    start = time.perf_counter()
    per_uv = {}
    if "curvature" in settings.maps:
        per_uv["curvature"] = _per_uv(np.clip(kappa * settings.min_radius_mm, 0.0, 1.0), arrays, layout)
    if "curvature_direction" in settings.maps:
        tangent, bitangent = _corner_tangents(arrays, layout.uv_name, layout.uv, layout.tri_uv,
                                              principal.normal, result.notes)
        per_uv["curvature_direction"] = direction_per_uv_vertex(principal, arrays.triangles, layout.tri_uv,
                                                                len(layout.uv), tangent, bitangent)
    covered_mm, covered_no_hit = [], []
    if thick is not None:
        per_uv["thickness"] = _per_uv(thick.mm, arrays, layout)  # mm: the statistics
        hit_uv = _per_uv(thick.hit.astype(np.float64), arrays, layout)
        # The map: the code per vertex (0 where the ray left the mesh), spread sideways as the light that
        # crosses spreads, then interpolated over the texels.  Not the mm interpolated and then encoded:
        # T is steep in d, so that put the lit region's edge along the triangles (docs/transmission.md, 3).
        if code is None:
            code = yield from _spanned_steps(thickness_code_per_vertex_steps(thick, arrays), (0.40, 0.42))
        per_uv["thickness_code"] = _per_uv(code, arrays, layout)
        del code
    size = (int(settings.size), int(settings.size))
    n_tiles = len(layout.tiles.faces)
    for k, (tile, faces) in enumerate(layout.tiles.faces.items()):
        where = f" tile {tile}" if layout.tiles.is_udim else ""
        fraction = 0.42 + 0.10 * k / n_tiles
        yield fraction, f"rasterising{where} {size[0]}x{size[1]} through '{layout.uv_name}'"
        raster = yield from _caught_steps(_tile_raster_steps(layout.uv, layout.tri_uv, tile, faces, size),
                                          (fraction, fraction + 0.05 / n_tiles), result.notes)
        fraction += 0.05 / n_tiles
        yield fraction, f"interpolating the textures{where}"
        # Every map at once: the texels' corners and barycentrics are gathered once.
        arrays_uv = {**per_uv, **({"hit": hit_uv} if thick is not None else {})}
        sampled = dict(zip(arrays_uv, (yield from _as_steps(raster.sample_many_steps(list(arrays_uv.values())),
                                                            fraction, f"interpolating the textures{where}"))))
        del arrays_uv
        for key in ("curvature", "curvature_direction"):
            if key in per_uv:
                yield fraction, f"{key.replace('_', ' ')} texture{where}"
                texture = _texture(per_uv[key], raster, sampled.pop(key))
                message = f"keeping the {key.replace('_', ' ')} texture{where}"
                yield from _keep(store, key, tile, texture, fraction, message)
                del texture
        if thick is not None:
            yield fraction, f"thickness texture{where}"
            mm = np.clip(_texture(per_uv["thickness"], raster, sampled.pop("thickness")), 0.0, thickness_core.NO_HIT_MM)
            covered_mm.append(mm[..., 0][raster.mask])
            # The map holds the code (it filters as T does); no hit and the texels outside every island are 0,
            # so that no filter footprint brings light in from them.
            if _THICKNESS_TEXELS_FROM_MM:  # the map before issue 25's item 2 (kept for the study's "before")
                texture = thickness_core.encode_thickness(mm, (mm >= thickness_core.NO_HIT_MM) | (mm <= 0.0))
            else:
                texture = np.clip(_texture(per_uv["thickness_code"], raster, sampled.pop("thickness_code")), 0.0, 1.0)
            del mm
            yield from _keep(store, "thickness", tile, texture, fraction, f"keeping the thickness texture{where}")
            covered_no_hit.append(sampled.pop("hit")[raster.mask] < 0.5)  # no-hit where the hit weight < 1/2
            del texture
        del sampled
        if coverage is not None:
            coverage[tile] = uvraster.Raster(face=raster.face, bary=None, mask=raster.mask, count=None,
                                             faces=raster.faces, size=raster.size)
        del raster
    if thick is not None:
        yield fraction, "thickness statistics"
        covered_mm, covered_no_hit = np.concatenate(covered_mm), np.concatenate(covered_no_hit)
        yield fraction, "thickness statistics"
        result.thickness_stats = _thickness_record(thick, covered_mm, covered_no_hit, result.notes,
                                                   arrays.vertices_mm, arrays.triangles)
        del covered_mm, covered_no_hit
    result.seconds["textures"] = time.perf_counter() - start


def _curvature_values(arrays: MeshArrays, settings: BakeSettings, smoothing_mm, result, computed, notes,
                      span=(0.10, 0.30), also_smooth=None):
    """Steps of the curvature per vertex: returns (curvature, principal curvatures or None)."""
    yield span[0], f"curvature of {len(arrays.triangles):,} triangles"
    return (yield from _vertex_curvature(arrays, settings, smoothing_mm, result, computed, notes, span,
                                         also_smooth))


def _thickness_values(obj, arrays: MeshArrays, result, span=(0.30, 0.40)):
    """Steps of the thickness per vertex: returns the ThicknessResult."""
    yield span[0], f"thickness: {len(arrays.vertices_mm):,} rays through '{obj.name}'"
    start = time.perf_counter()
    thick = yield from vertex_thickness_steps(obj, arrays, span=span)
    result.seconds["thickness"] = time.perf_counter() - start
    return thick


def _smooth_tile():
    """A flat normal map tile (0, 0, 1) for a UDIM tile the detailed normal map lacks."""
    return np.broadcast_to(np.array([0.5, 0.5, 1.0], dtype=np.float32), (64, 64, 3))


def _normal_layout(arrays: MeshArrays, normal_source, result):
    """(uv, triangle uv indices, TileLayout, tiled) of the normal map's UV map on the evaluated mesh."""
    _, normal_uv_name, _, tiled_source = normal_source
    if normal_uv_name not in arrays.uv_names:
        raise SkinShadingError(f"the normal map's UV map '{normal_uv_name}' is not on the evaluated mesh")
    nuv, ntri = arrays.uv(normal_uv_name)
    tiles = arrays.tiles(normal_uv_name)
    if normal_uv_name != result.uv_map:
        _tile_notes(tiles, normal_uv_name, result.notes)
    return nuv, ntri, tiles, tiled_source or tiles.is_udim


def _normal_steps(arrays: MeshArrays, normal_source, normal_layout, blur_profile, settings: BakeSettings, result,
                  store, coverage=None):
    """Steps of ``normalmap.soften``'s per-channel maps of the detailed normal map, tile by tile over the
    UDIM tiles of its UV map (``_normal_layout``; each tile at its own size, islands blurred per tile);
    a tile without a normal-map tile gets the smooth normal and a note.  ``coverage``: the per-vertex
    maps' rasters of the same UV map (``_vertex_texture_steps``), used where a tile's size matches."""
    from ..core import normalmap, uvraster

    loaders, _, label, _ = normal_source
    nuv, ntri, tiles, _ = normal_layout
    start = time.perf_counter()
    islands, _ = uvraster.uv_islands(ntri, len(nuv))
    missing = [t for t in tiles.tiles if t not in loaders]
    if missing:
        result.notes.append(f"the normal map {label} has no tile {', '.join(map(str, missing))}: the softened "
                            "normals there are the smooth normal")
    n_tiles = len(tiles.faces)
    for k, (tile, faces) in enumerate(tiles.faces.items()):
        where = f" tile {tile}" if tiles.is_udim else ""
        low, high = 0.55 + 0.3 * k / n_tiles, 0.55 + 0.3 * (k + 1) / n_tiles
        yield low, f"reading the normal map {label}{where}"
        if tile not in loaders:
            for c in "RGB":
                store.put(f"normal_{c}", tile, _smooth_tile())
            continue
        pixels = loaders[tile]()[..., :3]
        height, width = pixels.shape[:2]
        yield low, f"islands and texel density of the normal map{where} ({width}x{height})"
        shifted = nuv - np.asarray(udim.tile_origin(tile), dtype=np.float64)
        raster = (coverage or {}).pop(tile, None)
        if raster is None or raster.size != (width, height):
            raster = yield from _caught_steps(uvraster.rasterize_steps(shifted, ntri[faces], (width, height),
                                                                       barycentrics=False),
                                              (low, low + 0.2 * (high - low)), result.notes)
        mask = raster.mask
        yield low + 0.2 * (high - low), f"texel density of the normal map{where}"
        per_face = uvraster.face_density_mm(arrays.vertices_mm, shifted, arrays.triangles[faces], ntri[faces],
                                            (width, height))
        island_map = np.full(mask.shape, -1, dtype=np.int64)
        density = np.zeros(mask.shape, dtype=np.float32)
        face_islands = islands[faces]
        for first in range(0, mask.size, 1 << 23):  # in pieces, a step each (8192^2: 67M texels)
            piece = slice(first, first + (1 << 23))
            covered = mask.reshape(-1)[piece]
            face = raster.face.reshape(-1)[piece][covered]
            island_map.reshape(-1)[piece][covered] = face_islands[face]
            density.reshape(-1)[piece][covered] = per_face[face]
            yield low + 0.2 * (high - low), f"texel density of the normal map{where}"
        del raster, per_face, face_islands
        # Half-float maps out: half the memory of float32, and what the store keeps (no conversion).
        steps = normalmap.soften_steps(pixels, island_map, density, blur_profile, convention=settings.normal_convention,
                                       mask=mask, kernel=settings.normal_kernel, out_dtype=np.float16)
        softened = yield from _caught_steps(steps, (low + 0.2 * (high - low), low + 0.9 * (high - low)),
                                            result.notes)
        del pixels, island_map, density, mask
        for c in "RGB":
            yield from _keep(store, f"normal_{c}", tile, softened[c], low + 0.9 * (high - low),
                             f"keeping the {c} softened normals{where}")
            softened[c] = None
    result.normal_tiles = tiles.tiles
    result.seconds["normals"] = time.perf_counter() - start


def _compute_maps(obj, arrays: MeshArrays, settings: BakeSettings, smoothing_mm, blur_profile, result, stems,
                  store):
    """Steps computing every map asked for into ``store`` (files in a private folder), changing nothing in
    the file; returns (the LUT or None, "attribute": the curvature per vertex or None, the new loop UVs
    to store or None, {map key: whether its image is tiled})."""
    computed = {}
    per_vertex = [m for m in ("curvature", "curvature_direction", "thickness") if m in settings.maps]
    layout = normal_source = None
    tiled = {}
    if "normals" in settings.maps:
        yield 0.03, "reading the normal map"
        normal_source = yield from _as_steps(_normal_source_steps(obj, settings), 0.03, "reading the normal map")
    if per_vertex:
        yield 0.04, "UV layout: the corners' UVs"
        for name in (BAKE_UV_MAP, getattr(obj.data.uv_layers.active, "name", None)):
            if name in arrays.uv_names:
                for _ in arrays.uv_steps(name):  # kept: the layout below reads it
                    yield 0.04, "UV layout: the corners' UVs"
                yield 0.045, f"UV layout: the tiles of '{name}'"
                arrays.tiles(name)
                break
        yield 0.05, "UV layout: overlaps"
        layout = _bake_layout(obj, arrays, settings.size, result)
        tiled.update(dict.fromkeys(per_vertex, layout.tiles.is_udim))
    # Every file name is known now: refuse to overwrite before the work starts.
    names = {key: (layout.tiles.tiles if layout.tiles.is_udim else None) for key in per_vertex}
    if normal_source is not None:
        if normal_source[1] in arrays.uv_names:  # each a step (about a second each at 1.7M triangles)
            yield 0.05, "UV layout of the normal map: the corners' UVs"
            for _ in arrays.uv_steps(normal_source[1]):
                yield 0.05, "UV layout of the normal map: the corners' UVs"
            yield 0.055, "UV layout of the normal map: the tiles"
        normal_layout = _normal_layout(arrays, normal_source, result)
        for c in "RGB":
            names[f"normal_{c}"] = normal_layout[2].tiles if normal_layout[3] else None
            tiled[f"normal_{c}"] = normal_layout[3]
    _check_outputs(settings, _file_names(stems, list(names), names, settings))
    yield 0.06, "memory check"
    memory.check_bake(obj, arrays, settings, result.notes)  # refuses what cannot fit in memory, before the work
    kappa = principal = thick = code = None
    if _spread_with_curvature(arrays, settings, smoothing_mm):  # the rays first: the curvature spreads their code
        from ..core import thickness as thickness_core

        thick = yield from _thickness_values(obj, arrays, result, span=(0.10, 0.20))
        also = {_CODE_FIELD: (_unspread_code(thick), thickness_core.LATERAL_SPREAD_MM)}
        kappa, principal = yield from _curvature_values(arrays, settings, smoothing_mm, result, computed,
                                                        result.notes, (0.20, 0.40), also)
        code = np.clip(principal.smoothed.pop(_CODE_FIELD), 0.0, 1.0)
    else:
        if "curvature" in settings.maps or "curvature_direction" in settings.maps:
            kappa, principal = yield from _curvature_values(arrays, settings, smoothing_mm, result, computed,
                                                            result.notes)
        if "thickness" in settings.maps:
            thick = yield from _thickness_values(obj, arrays, result)
    # The normals reuse the per-vertex maps' rasters when both go through one UV map (the same arrays).
    coverage = None
    if per_vertex and normal_source is not None and layout.new_uv is None and normal_source[1] == layout.uv_name:
        coverage = {}
    if per_vertex:
        yield from _vertex_texture_steps(obj, arrays, layout, settings, kappa, principal, thick, result, store,
                                         coverage, code)
    if normal_source is not None:
        yield from _normal_steps(arrays, normal_source, normal_layout, blur_profile, settings, result, store,
                                 coverage)
    del coverage
    if "lut" in settings.maps:
        yield 0.85, "LUT"
        computed["lut"] = lut_core.generate(settings.lut_size, settings.lut_size,
                                            min_radius_mm=settings.min_radius_mm, profile=settings.profile)
    return computed, (None if layout is None else layout.new_uv), tiled


def _store_uv_map(obj, new_uv, mesh_uv_count, created):
    """Write the new layout's loop UVs into the bake's UV map, made (and listed in ``created``) if missing."""
    layer = obj.data.uv_layers.get(BAKE_UV_MAP)
    if layer is None:
        layer = obj.data.uv_layers.new(name=BAKE_UV_MAP, do_init=False)
        if layer is None:
            raise SkinShadingError(f"'{obj.name}' has the maximum number of UV maps: remove one to bake")
        created.append(("uv", layer.name))
    layer.data.foreach_set("uv", new_uv[:mesh_uv_count].astype(np.float32).ravel())


def _store_maps(obj, computed, store, tiled, result):
    """The curvature attribute and the baked images in the file; the images' names go to ``result``."""
    if "attribute" in computed:
        attribute = obj.data.attributes.get("skin_curvature")
        if attribute is not None and (attribute.domain != "POINT" or attribute.data_type != "FLOAT"):
            obj.data.attributes.remove(attribute)
            attribute = None
        attribute = attribute or obj.data.attributes.new("skin_curvature", "FLOAT", "POINT")
        attribute.data.foreach_set("value", computed["attribute"].astype(np.float32))

    def stored(key, name):
        return bake_store.store_image(name, store, key, tiled[key]).name

    if "curvature" in store:
        result.curvature_image = stored("curvature", f"{obj.name} Curvature")
    if "curvature_direction" in store:
        result.curvature_direction_image = stored("curvature_direction", f"{obj.name} Curvature Direction")
    if "thickness" in store:
        result.thickness_image = stored("thickness", f"{obj.name} Thickness")
        # The pixels say what they hold, so that the map is read right without its record (appended alone).
        from ..core.thickness import THICKNESS_ENCODING
        from .transmission import THICKNESS_ENCODING_KEY

        bpy.data.images[result.thickness_image][THICKNESS_ENCODING_KEY] = THICKNESS_ENCODING
    if "normal_R" in store:
        result.normal_images = tuple(stored(f"normal_{c}", f"{obj.name} Normal {c}") for c in "RGB")


def _bake_record(settings: BakeSettings, result: BakeResult, smoothing_mm) -> dict:
    """The record stored on the object (``BAKE_KEY``, read by ``apply_skin_material``)."""
    from ..core.thickness import THICKNESS_ENCODING

    return {"uv_map": result.uv_map, "curvature_image": result.curvature_image,
            "profile": settings.profile.name, "scatter_scale": float(settings.scatter_scale),
            "normal_images": list(result.normal_images), "mm_per_unit": result.mm_per_unit,
            "min_radius_mm": settings.min_radius_mm, "normal_convention": settings.normal_convention,
            "curvature_stats": result.curvature_stats or None,
            "curvature_measure": settings.curvature_measure if settings.smoothing is None else "mean",
            "curvature_smoothing_mm": smoothing_mm if settings.smoothing is None else None,
            "curvature_smoothing_iterations": settings.smoothing,
            "curvature_direction_image": result.curvature_direction_image,
            "thickness_image": result.thickness_image, "thickness_stats": result.thickness_stats or None,
            "thickness_encoding": THICKNESS_ENCODING if result.thickness_image else None,
            "tiles": list(result.tiles) or None, "normal_tiles": list(result.normal_tiles) or None,
            "tile_faces": result.tile_faces or None, "pose": result.pose}


def _store_in_file(obj, settings: BakeSettings, computed, store, tiled, new_uv, mesh_uv_count, smoothing_mm,
                   result):
    """Store the computed maps, the new UV map and the bake's record in the .blend; a UV map made here is
    removed again if storing fails."""
    created = []
    try:
        if new_uv is not None:
            _store_uv_map(obj, new_uv, mesh_uv_count, created)
        _store_maps(obj, computed, store, tiled, result)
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
    arrays = mesh_arrays(obj, depsgraph, result.mm_per_unit, pose=settings.pose, notes=result.notes)
    result.pose = settings.pose
    with bake_store.MapStore() as store:
        try:
            computed, new_uv, tiled = yield from _compute_maps(obj, arrays, settings, smoothing_mm, blur_profile,
                                                               result, stems, store)
        except ValueError as ex:  # bad data met by the numerical cores reaches the user as a message
            raise SkinShadingError(f"cannot bake '{obj.name}': {ex}") from ex
        finally:
            mesh_uv_count = len(arrays.mesh.loops) if arrays.mesh is not None else 0
            arrays.release()

        # Everything is computed.  Files first: if writing fails, the .blend has not changed.
        if settings.out_dir is not None:
            yield 0.90, f"writing files to {settings.out_dir}"
            result.files = export(computed, store, tiled, stems, settings, lut_stem)
        # Only now does the .blend change.
        yield 0.95, "storing images"
        _store_in_file(obj, settings, computed, store, tiled, new_uv, mesh_uv_count, smoothing_mm, result)

    result.seconds["total"] = time.perf_counter() - clock
    yield 1.0, "done"
    return result


def export(computed, store, tiled, stems, settings, lut_stem):
    """Write the computed maps with OpenImageIO (atomic per file; UDIM maps as ``<stem>.<tile>.<ext>``);
    returns the paths written."""
    from ..core import imagefile

    images.expose_openimageio()
    folder = Path(settings.out_dir)
    written = []
    try:
        _write_all(computed, store, tiled, stems, settings, lut_stem, folder, written, imagefile)
    except (OSError, ValueError, RuntimeError) as ex:
        for path in written:
            Path(path).unlink(missing_ok=True)  # files this run created or replaced
        raise SkinShadingError(f"cannot write the baked files to {folder}: {ex}") from ex
    return written


def _write_all(computed, store, tiled, stems, settings, lut_stem, folder, written, imagefile):
    docs = {"curvature": f"curvature LUT axis s = clamp(curvature_per_mm * {settings.min_radius_mm:g}, 0, 1)",
            "curvature_direction": CURVATURE_DIRECTION_DOC, "thickness": THICKNESS_DOC,
            **{f"normal_{c}": f"tangent-space normal softened for {c}, {settings.normal_convention} convention"
               for c in "RGB"}}
    for key in ("curvature", "curvature_direction", "thickness", "normal_R", "normal_G", "normal_B"):
        if key not in store:
            continue
        # Signed values and mm up to NO_HIT_MM: float EXR whatever the formats asked for.
        formats = ("exr",) if key in _EXR_ONLY_KEYS else settings.formats
        for tile in store.tiles(key):
            pixels = store.read(key, tile)
            if pixels.shape[2] == 1:
                pixels = np.repeat(pixels, 3, axis=2)
            for fmt in formats:
                path = folder / udim.tile_path(stems[key], tile if tiled[key] else None, fmt)
                imagefile.write_image(path, pixels, overwrite=settings.overwrite, colorspace="Non-Color",
                                      metadata={"skin_shading:map": docs[key]})
                written.append(str(path))
            del pixels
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
