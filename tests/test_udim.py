"""UDIM layouts end to end: tiles found from the UVs, each tile baked as its own image, tiled normal
maps read, the tiled images packed, exported with Blender's tile naming, read by the material."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from skin_shading.core import udim

SIZE = 64


# --- the tiles of a layout (numpy only) --------------------------------------------------------------

def _triangle(u0, v0, u1, v1, u2, v2):
    return np.array([[u0, v0], [u1, v1], [u2, v2]], dtype=np.float64)


def test_tile_layout_finds_tiles_crossings_and_faces_outside():
    tris = [
        _triangle(0.1, 0.1, 0.9, 0.1, 0.5, 0.9),    # 1001
        _triangle(1.1, 0.1, 1.9, 0.1, 1.5, 0.9),    # 1002
        _triangle(0.8, 0.5, 1.2, 0.5, 1.0, 0.8),    # crosses into 1001 and 1002
        _triangle(0.0, 0.0, 1.0, 0.0, 1.0, 1.0),    # ends exactly on u = 1 and v = 1: 1001 only
        _triangle(-0.5, 0.2, 0.2, 0.2, 0.1, 0.5),   # reaches negative u: counted, its part in 1001 kept
        _triangle(2.2, 1.2, 2.8, 1.3, 2.5, 1.9),    # 1013 (u in [2, 3), v in [1, 2))
        _triangle(-2.0, -2.0, -1.5, -2.0, -1.8, -1.5),  # outside every tile
        _triangle(0.5, 0.5, np.nan, 0.5, 0.6, 0.6),  # not a number
    ]
    uv = np.concatenate(tris)
    faces = np.arange(len(uv)).reshape(-1, 3)
    layout = udim.tile_layout(uv, faces)
    assert layout.tiles == [1001, 1002, 1013]
    assert layout.faces[1001].tolist() == [0, 2, 3, 4]
    assert layout.faces[1002].tolist() == [1, 2]
    assert layout.faces[1013].tolist() == [5]
    assert layout.crossing_faces == 1
    assert layout.outside_faces == 2
    assert layout.invalid_faces == 1
    assert layout.is_udim


def test_single_image_layout_and_tile_numbers():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    layout = udim.tile_layout(uv, np.array([[0, 1, 2]]))
    assert layout.tiles == [1001] and not layout.is_udim and layout.crossing_faces == 0
    assert udim.tile_number(3, 2) == 1024 and udim.tile_origin(1024) == (3, 2)
    assert udim.tile_path("head_curvature", 1002, "exr") == "head_curvature.1002.exr"
    assert udim.tile_path("head_curvature", None, "exr") == "head_curvature.exr"
    with pytest.raises(ValueError):
        udim.tile_origin(1000)


# --- bakes in Blender ----------------------------------------------------------------------------------

@pytest.fixture
def scene(bpy_module):
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    return bpy_module.context.scene


def _noise_normals(size, seed):
    rng = np.random.default_rng(seed)
    slopes = rng.normal(0.0, 0.4, (size, size, 2))
    normals = np.dstack([slopes, np.ones((size, size))])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    # On the 16-bit grid the tiles' PNG files hold, so the single-image references read the same values.
    return (np.round((normals * 0.5 + 0.5) * 65535) / 65535).astype(np.float32)


def _ellipsoid(bpy, name, location, scale, uv_shift, segments=24):
    """A UV sphere stretched into an ellipsoid (so its curvature varies over the texels), its UVs
    moved by ``uv_shift`` tiles."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=segments, ring_count=segments // 2, location=location)
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = scale
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    bpy.ops.object.shade_smooth()
    uvs = obj.data.uv_layers.active.data
    loop_uv = np.empty(len(uvs) * 2)
    uvs.foreach_get("uv", loop_uv)
    uvs.foreach_set("uv", (loop_uv.reshape(-1, 2) + np.asarray(uv_shift, dtype=np.float64)).ravel())
    obj.data.update()  # so the evaluated mesh the bake reads has the new UVs
    return obj


def _with_normal_map(bpy, obj, image):
    material = bpy.data.materials.new(f"{obj.name} Source")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(texture.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    obj.data.materials.clear()
    obj.data.materials.append(material)


def _single_image(bpy, name, pixels):
    h, w = pixels.shape[:2]
    image = bpy.data.images.new(name, w, h, float_buffer=True)
    image.colorspace_settings.is_data = True
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = pixels
    image.pixels.foreach_set(rgba.ravel())
    return image


def _tiled_image(bpy, folder, name, tiles):
    """A packed UDIM image from ``tiles`` {number: pixels}: files <name>.<tile>.png, loaded as TILED."""
    from skin_shading.blender import images
    from skin_shading.core import imagefile

    images.expose_openimageio()
    for number, pixels in tiles.items():
        imagefile.write_image(folder / f"{name}.{number}.png", pixels)
    image = bpy.data.images.load(str(folder / f"{name}.{min(tiles)}.png"))
    image.source = "TILED"
    image.colorspace_settings.is_data = True
    image.pack()
    return image


def _join(bpy, objects, name):
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]
    bpy.ops.object.join()
    joined = bpy.context.active_object
    joined.name = name
    return joined


def _settings(**kw):
    from skin_shading.blender.bake import BakeSettings

    kw.setdefault("size", SIZE)
    kw.setdefault("mm_per_unit", 10.0)
    kw.setdefault("maps", ("curvature", "thickness", "normals"))
    return BakeSettings(**kw)


def _files(folder):
    from skin_shading.core import imagefile

    return {p.name: imagefile.read_image(p) for p in sorted(Path(folder).glob("*.exr"))}


def test_udim_tiles_bake_as_the_same_islands_in_single_images(scene, bpy_module, tmp_path):
    """Two ellipsoids, one in tile 1001 and one in 1002, with a two-tile normal map: each tile's maps
    equal a single-image bake of that ellipsoid alone with its UVs in [0, 1] (clipping tile 1002's
    faces, reading the normal map's first tile for both, or softening a tile's normals through another
    tile's raster, fails: the two layouts differ)."""
    from skin_shading.blender import bake

    bpy = bpy_module
    normals = {1001: _noise_normals(SIZE, 1), 1002: _noise_normals(SIZE, 2)}
    tiled = _tiled_image(bpy, tmp_path, "bumps", normals)
    parts = [_ellipsoid(bpy, "A", (0, 0, 0), (1.0, 1.3, 0.8), (0, 0)),
             _ellipsoid(bpy, "B", (10, 0, 0), (2.0, 1.0, 1.5), (1, 0), segments=16)]  # another layout
    head = _join(bpy, parts, "Head")
    _with_normal_map(bpy, head, tiled)
    udim_out = tmp_path / "udim"
    udim_out.mkdir()
    result = bake.bake(head, _settings(out_dir=str(udim_out)), scene)
    assert result.tiles == [1001, 1002] and result.normal_tiles == [1001, 1002]
    # Each stage's seconds lie in [0, the whole bake's] (a stage timer overwritten by a loop variable fails).
    assert {"curvature", "thickness", "textures", "normals", "total"} <= set(result.seconds)
    assert all(0.0 <= v <= result.seconds["total"] for v in result.seconds.values()), result.seconds
    record = json.loads(head[bake.BAKE_KEY])
    assert record["tiles"] == [1001, 1002] and record["normal_tiles"] == [1001, 1002]
    assert record["tile_faces"]["crossing"] == 0
    for name in [result.curvature_image, result.thickness_image, *result.normal_images]:
        image = bpy.data.images[name]
        assert image.source == "TILED" and sorted(t.number for t in image.tiles) == [1001, 1002]
        assert image.packed_file is not None or len(image.packed_files) == 2
    udim_files = _files(udim_out)
    assert "Head_curvature.1002.exr" in udim_files and "Head_normal_R.1001.exr" in udim_files

    for tile, (part, shift, location, scale, segments) in {1001: ("A", (0, 0), (0, 0, 0), (1.0, 1.3, 0.8), 24),
                                                           1002: ("B", (0, 0), (10, 0, 0), (2.0, 1.0, 1.5), 16)}.items():
        alone = _ellipsoid(bpy, f"{part} alone", location, scale, shift, segments)
        alone.name = "Single"
        _with_normal_map(bpy, alone, _single_image(bpy, f"bumps {tile}", normals[tile]))
        out = tmp_path / f"single{tile}"
        out.mkdir()
        single = bake.bake(alone, _settings(out_dir=str(out)), scene)
        assert single.tiles == [1001] and bpy.data.images[single.curvature_image].source == "FILE"
        reference = _files(out)
        for stem in ("curvature", "thickness", "normal_R", "normal_G", "normal_B"):
            got = udim_files[f"Head_{stem}.{tile}.exr"]
            want = reference[f"Single_{stem}.exr"]
            covered = want.max(axis=2) > 0  # the island and its gutter
            assert covered.mean() > 0.3, stem
            # Normals are kept as half floats: two float32 results may round to neighbouring halves (2^-11).
            # Curvature: the smoothing's iterative solve stops at a relative residual of 1e-5 of its whole
            # system, and the joined mesh is another system than one part alone: 1e-3 of the map's largest
            # value (a tile read from the wrong island, or clipped, is off by the whole value).
            # Thickness: the same rays, cast in Blender's single-precision BVH tree of each object (the
            # two objects' coordinates differ): 1e-5 of the largest value.
            tol = {"curvature": 1e-3, "thickness": 1e-5}.get(stem, 2.0**-11) * (1.0 if stem.startswith("normal")
                                                                               else float(want.max()))
            assert np.abs(got - want).max() <= tol, (stem, tile, float(np.abs(got - want).max()))
        bpy.data.objects.remove(alone)


def test_a_face_across_the_tile_border_is_baked_into_both_tiles(scene, bpy_module):
    """A sphere whose UV island spans u in [0.52, 1.52]: its faces are clipped into tiles 1001 and 1002,
    so the texels of both halves carry the curvature (one tile per face leaves a hole)."""
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _ellipsoid(bpy, "Ball", (0, 0, 0), (2.0, 2.0, 2.0), (0.52, 0.0))
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    assert result.tiles == [1001, 1002]
    assert result.tile_faces["crossing"] > 0
    image = bpy.data.images[result.curvature_image]
    packed = {p.tile_number: p.packed_file for p in image.packed_files}
    assert sorted(packed) == [1001, 1002]
    from skin_shading.core import imagefile

    expected = 1.0 / 20.0  # radius 2 units at 10 mm per unit, LUT axis s = kappa * 1 mm
    for number in (1001, 1002):
        path = Path(bpy.app.tempdir or "/tmp") / f"skin_udim_tile_{os.getpid()}_{number}.exr"
        path.write_bytes(packed[number].data)
        try:
            tile = imagefile.read_image(path)[..., 0]
        finally:
            path.unlink()
        # The island covers u in [0.52, 1) of tile 1001 (columns 33-63) and [0, 0.52) of 1002 (0-33),
        # each with an 8-texel gutter; the rest of each tile stays empty.
        half = tile[8:56, 4:28] if number == 1002 else tile[8:56, 36:60]
        assert np.median(half) == pytest.approx(expected, rel=0.05), number
        assert np.all(half > 0), number
        empty = tile[:, 44:] if number == 1002 else tile[:, :22]
        assert np.all(empty == 0.0), number


def test_the_material_reads_every_tile(scene, bpy_module):
    """After a UDIM bake the skin material's curvature texture reads tile 1002 for the faces there:
    rendered through its own texture node, the two ellipsoids show their own curvatures (reading
    tile 1001, or the image's edge, for both shows one value)."""
    from skin_shading.blender import bake, material

    bpy = bpy_module
    small = _ellipsoid(bpy, "Small", (-1.6, 0, 0), (1.0, 1.0, 1.0), (0, 0))
    large = _ellipsoid(bpy, "Large", (1.6, 0, 0), (1.4, 1.4, 1.4), (1, 0))
    obj = _join(bpy, [small, large], "Pair")
    bake.bake(obj, _settings(maps=("curvature",)), scene)
    applied = material.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    mat = applied.material if hasattr(applied, "material") else obj.active_material
    tree = mat.node_tree
    texture = next(n for n in tree.nodes if n.type == "TEX_IMAGE" and n.image is not None
                   and n.image.name == json.loads(obj[bake.BAKE_KEY])["curvature_image"])
    assert texture.image.source == "TILED"
    # A debug view of that node: the emission of its colour into the material's EEVEE output.
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(texture.outputs["Color"], emission.inputs["Color"])
    eevee_output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.target == "EEVEE")
    tree.links.new(emission.outputs["Emission"], eevee_output.inputs["Surface"])
    pixels = _render_front(bpy, scene, obj)
    h, w = pixels.shape[:2]
    left = np.median(pixels[h // 2 - 3:h // 2 + 3, int(w * 0.27):int(w * 0.33), 0])
    right = np.median(pixels[h // 2 - 3:h // 2 + 3, int(w * 0.67):int(w * 0.73), 0])
    # Curvature axis s = kappa * 1 mm: 1/10 for the small sphere, 1/14 for the large (10 mm per unit).
    assert left == pytest.approx(0.1, rel=0.08) and right == pytest.approx(1 / 14, rel=0.08), (left, right)


def _render_front(bpy, scene, obj):
    """A small orthographic EEVEE frame of ``obj`` from -Y, Standard view transform: (H, W, 4) linear."""
    from skin_shading.blender import render

    cam_data = bpy.data.cameras.new("cam")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = 7.0
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (0, -10, 0)
    cam.rotation_euler = (np.pi / 2, 0, 0)
    scene.camera = cam
    render.configure_eevee(scene, 64, 32, samples=1)
    return render.render_pixels(scene)


def test_gltf_export_refuses_udim_maps_with_one_message(scene, bpy_module, tmp_path):
    """A glTF sidecar is one image: a skin material whose baked curvature is tiled gets one clear error
    and no sidecar (writing the first tile alone would give tile 1002's faces tile 1001's texels)."""
    from skin_shading.blender import bake, gltf, material
    from skin_shading.errors import SkinShadingError

    bpy = bpy_module
    small = _ellipsoid(bpy, "Small", (-1.6, 0, 0), (1.0, 1.0, 1.0), (0, 0))
    large = _ellipsoid(bpy, "Large", (1.6, 0, 0), (1.4, 1.4, 1.4), (1, 0))
    obj = _join(bpy, [small, large], "Pair")
    bake.bake(obj, _settings(maps=("curvature",)), scene)
    material.apply_skin_material(obj, "PRE_INTEGRATED", scene=scene)
    with pytest.raises(SkinShadingError, match="'Pair Curvature' is a UDIM image") as caught:
        gltf.export_gltf(tmp_path / "pair.gltf", [obj])
    assert str(caught.value).count("UDIM") == 1
    assert not list(tmp_path.glob("*curvature*"))


def test_a_tile_without_a_normal_map_tile_gets_the_smooth_normal_and_a_note(scene, bpy_module):
    """UVs in tiles 1001 and 1002 over a one-image normal map: tile 1002's softened normals are the
    smooth normal (0, 0, 1), and the bake says so (no silent blur of tile 1001's texels there)."""
    from skin_shading.blender import bake

    bpy = bpy_module
    parts = [_ellipsoid(bpy, "A", (0, 0, 0), (1.0, 1.0, 1.0), (0, 0)),
             _ellipsoid(bpy, "B", (5, 0, 0), (1.0, 1.0, 1.0), (1, 0))]
    obj = _join(bpy, parts, "Pair")
    _with_normal_map(bpy, obj, _single_image(bpy, "bumps", _noise_normals(SIZE, 3)))
    result = bake.bake(obj, _settings(maps=("normals",)), scene)
    assert result.normal_tiles == [1001, 1002]
    assert any("no tile 1002" in note for note in result.notes), result.notes
    image = bpy.data.images[result.normal_images[0]]
    packed = {p.tile_number: p.packed_file for p in image.packed_files}
    from skin_shading.core import imagefile

    path = Path(bpy.app.tempdir or "/tmp") / f"skin_udim_smooth_{os.getpid()}.exr"
    path.write_bytes(packed[1002].data)
    try:
        tile = imagefile.read_image(path)
    finally:
        path.unlink()
    assert np.allclose(tile[..., :3], (0.5, 0.5, 1.0))


def test_uvs_outside_every_tile_are_reported(scene, bpy_module):
    """Faces with negative u are counted and named in a note; the faces inside the tiles still bake."""
    from skin_shading.blender import bake

    bpy = bpy_module
    obj = _ellipsoid(bpy, "Ball", (0, 0, 0), (1.0, 1.0, 1.0), (-0.25, 0.0))
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    assert result.tiles == [1001] and result.tile_faces["outside"] > 0
    assert any("outside every UDIM tile" in note for note in result.notes), result.notes
    record = json.loads(obj[bake.BAKE_KEY])
    assert record["tile_faces"]["outside"] == result.tile_faces["outside"]
    pixels = np.empty(SIZE * SIZE * 4, dtype=np.float32)
    bpy.data.images[result.curvature_image].pixels.foreach_get(pixels)
    covered = pixels.reshape(SIZE, SIZE, 4)[8:56, 4:40, 0]  # u in [0, 0.75): the part inside the tile
    assert np.median(covered) == pytest.approx(0.1, rel=0.05)


def test_a_udim_layout_is_checked_per_tile_and_never_unwrapped_again(scene, bpy_module):
    """Two islands on top of each other in tile 1002: a note names the tile and its overlap, and the
    bake keeps the user's UDIM layout (an xatlas unwrap would throw the tiles away)."""
    from skin_shading.blender import bake

    bpy = bpy_module
    parts = [_ellipsoid(bpy, "A", (0, 0, 0), (1.0, 1.0, 1.0), (0, 0)),
             _ellipsoid(bpy, "B", (5, 0, 0), (1.0, 1.0, 1.0), (1, 0)),
             _ellipsoid(bpy, "C", (10, 0, 0), (1.0, 1.0, 1.0), (1, 0))]
    obj = _join(bpy, parts, "Three")
    result = bake.bake(obj, _settings(maps=("curvature",)), scene)
    assert result.uv_map == "UVMap" and bake.BAKE_UV_MAP not in obj.data.uv_layers
    assert result.tiles == [1001, 1002]
    overlap = [note for note in result.notes if "overlaps" in note]
    assert len(overlap) == 1 and "tile 1002" in overlap[0], result.notes
