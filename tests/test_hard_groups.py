"""Node groups at the corners of their parameter space, rendered by EEVEE: every pixel finite, >= 0.

A NaN in one pixel is not a local defect in EEVEE: temporal accumulation and filtering spread it,
so one bad corner can blacken a whole frame.  Each frame here packs 16 corners into a 4 x 4 grid
of tiles (32 x 32 pixels, 8 x 8 per tile) on the sweep plane of ``sweeps.py``: a group node's
inputs are built per pixel as sum_k mask_k * value_k (the masks select the tile; every value_k is
finite, so the selection itself cannot make a NaN), and inside a tile the local coordinates sweep
the normal's angle (N.L over [-1, 1], exactly -1 at the tile's outer pixel centres) and the view's
angle (front, grazing and behind).

Frames (per Blender version): WRAP 3, PRE_INTEGRATED 3, PRE_INTEGRATED (baked normals) 1, and where the
definitions exist, PRE_INTEGRATED (single normal) 1 and the spot light of LIGHT 1.

Corners: wrap 0 and 1, scatter width 0 and 1, shininess 0 and 1e6, specular alpha 0 and 1,
curvature -1, 0, 0.3, 1 and 1e6 (1/mm), softening 0 / 0.5 / 1, ambient amount 0 and 1, light
colour 1e4, N.L = +1, -1 and 0 exactly, grazing and back-facing views, V = -L (a zero half vector,
with pow(0, 0) at shininess 0), zero-length normal / light / view / smooth normal / per-channel
normals, and normals of length 1e-30 ... 1e30 (whose squared length under- or overflows float32).

Inputs are addressed by name only where the group has them, so the test follows interface
changes of the groups (inputs that disappear are skipped, not failed).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sweeps

SIZE = 32
TILES = 4
LUT_SIZE = 64
#: Local coordinates of the outer pixel centres of a tile (8 pixels: +-0.875): scaled to +-pi.
EDGE = 1.0 - 1.0 / (SIZE // TILES)
FULL_TURN = math.pi / EDGE

UP = (0.0, 0.0, 1.0)
DOWN = (0.0, 0.0, -1.0)
SIDE = (1.0, 0.0, 0.0)
ZERO = (0.0, 0.0, 0.0)

#: 16 (normal, light, view) triples that hit the special points of the shading exactly.
SPECIAL_VECTORS = [
    (UP, UP, UP),                                   # N.L = 1, N.H = 1
    (UP, UP, SIDE),                                 # grazing view
    (DOWN, UP, UP),                                 # N.L = -1
    (SIDE, UP, UP),                                 # N.L = 0: the terminator (saturate's kink)
    (ZERO, UP, UP),                                 # zero-length normal
    (UP, ZERO, UP),                                 # zero-length light direction
    (UP, UP, ZERO),                                 # zero-length view
    (UP, UP, DOWN),                                 # V = -L: zero half vector
    (ZERO, ZERO, ZERO),
    ((1e20, 0.0, 1e20), UP, UP),                    # huge normal
    ((1e-20, 0.0, 1e-20), UP, UP),                  # tiny normal (squared length subnormal)
    ((1e30, 1e30, 1e30), UP, UP),                   # squared length overflows float32
    (UP, (1e-30, 0.0, 0.0), UP),                    # squared length underflows
    ((0.0, 1.0, 0.0), UP, (0.0, -1.0, 0.0)),        # N.V = -1, N.L = 0
    (UP, (0.0, 0.0, 1e6), (1e-6, 0.0, 0.0)),        # unnormalised light and view
    ((0.6, 0.0, 0.8), UP, (-0.6, 0.0, 0.8)),        # mirror direction: N.H = 1
]


# --- building the frame ---------------------------------------------------------------------------


def _math(tree, op, a, b=None, c=None):
    node = tree.nodes.new("ShaderNodeMath")
    node.operation = op
    for socket, value in zip(node.inputs, (a, b, c)):
        if value is None:
            continue
        if isinstance(value, (int, float)):
            socket.default_value = value
        else:
            tree.links.new(value, socket)
    return node.outputs[0]


def _vector_math(tree, op, a, b=None, scale=None):
    node = tree.nodes.new("ShaderNodeVectorMath")
    node.operation = op
    tree.links.new(a, node.inputs[0])
    if b is not None:
        tree.links.new(b, node.inputs[1])
    if scale is not None:
        tree.links.new(scale, node.inputs["Scale"])
    return node.outputs["Vector"]


def _xyz(tree, values):
    node = tree.nodes.new("ShaderNodeCombineXYZ")
    for socket, value in zip(node.inputs, values):
        if isinstance(value, (int, float)):
            socket.default_value = value
        else:
            tree.links.new(value, socket)
    return node.outputs[0]


def _tile_axis(tree, coord):
    """(tile index 0..3, local coordinate in [-1, 1]) of a plane coordinate in [-1, 1]."""
    scaled = _math(tree, "MULTIPLY", _math(tree, "ADD", coord, 1.0), TILES / 2.0)
    index = _math(tree, "FLOOR", scaled)
    local = _math(tree, "MULTIPLY_ADD", _math(tree, "SUBTRACT", scaled, index), 2.0, -1.0)
    return index, local


def _axis_masks(tree, index):
    masks = []
    for i in range(TILES):
        node = tree.nodes.new("ShaderNodeMath")
        node.operation = "COMPARE"
        tree.links.new(index, node.inputs[0])
        node.inputs[1].default_value = float(i)
        node.inputs[2].default_value = 0.25
        masks.append(node.outputs[0])
    return masks


def _select(tree, masks, values):
    """sum_k masks[k] * values[k] (floats or 3-vectors), as nodes."""
    total = None
    if isinstance(values[0], (int, float)):
        for mask, value in zip(masks, values):
            term = _math(tree, "MULTIPLY", mask, float(value))
            total = term if total is None else _math(tree, "ADD", total, term)
        return total
    for mask, value in zip(masks, values):
        term = _vector_math(tree, "SCALE", _xyz(tree, value), scale=mask)
        total = term if total is None else _vector_math(tree, "ADD", total, term)
    return total


def _angle(tree, coord, scale):
    angle = _math(tree, "MULTIPLY", coord, scale)
    return _xyz(tree, (_math(tree, "SINE", angle), 0.0, _math(tree, "COSINE", angle)))


def render_corners(bpy, make_group, tiles, sweep=None, output="Final Color"):
    """Render the Final Color of the group ``make_group()`` builds (in the frame's fresh file) over 16 tiles; ``tiles[k]`` (k = 4 * row + column) maps
    input names to constants, ``sweep(tree, lx, ly)`` gives per-pixel inputs inside every tile.
    Returns (pixels (H, W, 3) float64, the inputs that were skipped because the group lacks them)."""
    from skin_shading.blender import render

    scene, plane = sweeps.make_sweep_scene(bpy, SIZE)
    group = make_group()
    material = bpy.data.materials.new("corners")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    coords = tree.nodes.new("ShaderNodeTexCoord")
    separate = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(coords.outputs["Object"], separate.inputs["Vector"])
    ix, lx = _tile_axis(tree, separate.outputs["X"])
    iy, ly = _tile_axis(tree, separate.outputs["Y"])
    mx, my = _axis_masks(tree, ix), _axis_masks(tree, iy)
    masks = [_math(tree, "MULTIPLY", my[k // TILES], mx[k % TILES]) for k in range(TILES * TILES)]
    node = tree.nodes.new("ShaderNodeGroup")
    node.node_tree = group
    skipped = set()
    names = sorted({name for tile in tiles for name in tile})
    swept = sweep(tree, lx, ly) if sweep else {}
    for name in names:
        if name not in node.inputs:
            skipped.add(name)
            continue
        if name in swept:
            continue
        values = [tile[name] for tile in tiles]
        if all(v == values[0] for v in values):
            value = values[0]
            socket = node.inputs[name]
            if socket.type == "RGBA" and len(value) == 3:
                value = (*value, 1.0)
            socket.default_value = value
        else:
            tree.links.new(_select(tree, masks, values), node.inputs[name])
    for name, socket in swept.items():
        if name in node.inputs:
            tree.links.new(socket, node.inputs[name])
        else:
            skipped.add(name)
    output_name = output if output in node.outputs else node.outputs[0].name
    emission = tree.nodes.new("ShaderNodeEmission")
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(node.outputs[output_name], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    plane.data.materials.clear()
    plane.data.materials.append(material)
    pixels = render.render_pixels(scene)[..., :3].astype(np.float64)
    return pixels, skipped


def check_frame(pixels, label):
    bad = ~np.isfinite(pixels)
    if bad.any():
        rows, cols = np.nonzero(bad.any(axis=-1))
        tiles = sorted({(int(r) // (SIZE // TILES)) * TILES + int(c) // (SIZE // TILES) for r, c in zip(rows, cols)})
        pytest.fail(f"{label}: {int(bad.any(axis=-1).sum())} NaN/Inf pixels, in tiles {tiles}")
    worst = pixels.min()
    if worst < 0.0:
        r, c = np.unravel_index(np.argmin(pixels.min(axis=-1)), pixels.shape[:2])
        tile = (r // (SIZE // TILES)) * TILES + c // (SIZE // TILES)
        pytest.fail(f"{label}: negative colour {worst:.3g} in tile {tile}")


def tile_max(pixels):
    """(4, 4) brightest channel value per tile, [row][column]."""
    n = SIZE // TILES
    return pixels.max(axis=-1).reshape(TILES, n, TILES, n).max(axis=(1, 3))


def _normal_and_view_sweep(tree, lx, ly):
    return {"Normal": _angle(tree, lx, FULL_TURN), "View Direction": _angle(tree, ly, FULL_TURN)}


def _grid(x_values, y_values):
    """16 tiles: tile 4 * row + column gets {**y_values[row], **x_values[column]}."""
    return [{**y_values[k // TILES], **x_values[k % TILES]} for k in range(TILES * TILES)]


def _specials(**scalars):
    return [{"Normal": n, "Light Direction": l, "View Direction": v, **scalars} for n, l, v in SPECIAL_VECTORS]


# --- tests --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lut_image():
    """The LUT (core data; the Blender image is made per frame, each frame starts from an empty file)."""
    from skin_shading.core.lut import generate

    return generate(LUT_SIZE, LUT_SIZE)


def _pre_group(bpy, lut, baked):
    from skin_shading.blender import images, nodes

    image = images.image_from_lut(lut)
    params = {"lut_width": LUT_SIZE, "lut_height": LUT_SIZE, "min_radius_mm": 1.0, "baked_normals": baked}
    return nodes.ensure_group(nodes.record("PRE_INTEGRATED", params), {"lut": image})


def test_wrap_lighting_corners_are_finite(bpy_module):
    from skin_shading.blender import nodes

    bpy = bpy_module
    frames = {
        # columns: (wrap, scatter width); rows: (shininess, light colour); N.L and view swept in each tile.
        "wrap x width / shininess x light": (_grid(
            [{"Wrap": 0.0, "Scatter Width": 0.0}, {"Wrap": 0.0, "Scatter Width": 1.0},
             {"Wrap": 1.0, "Scatter Width": 0.0}, {"Wrap": 1.0, "Scatter Width": 1.0}],
            [{"Shininess": 0.0, "Light Color": (1.0, 1.0, 1.0)}, {"Shininess": 1e6, "Light Color": (1.0, 1.0, 1.0)},
             {"Shininess": 0.0, "Light Color": (1e4, 1e4, 1e4)}, {"Shininess": 1e6, "Light Color": (1e4, 1e4, 1e4)}]),
            _normal_and_view_sweep),
        "special vectors, shininess 0, wrap 0, width 0": (
            _specials(Shininess=0.0, Wrap=0.0, **{"Scatter Width": 0.0}), None),
        "special vectors, shininess 1e6, wrap 1, width 1, light 1e4": (
            _specials(Shininess=1e6, Wrap=1.0, **{"Scatter Width": 1.0, "Light Color": (1e4, 1e4, 1e4)}), None),
    }
    for label, (tiles, sweep) in frames.items():
        pixels, skipped = render_corners(bpy, lambda: nodes.ensure_group(nodes.record("WRAP", {})), tiles, sweep)
        check_frame(pixels, f"wrap: {label}")
        if sweep is not None:  # the tiles really get their own inputs: rows 2 and 3 are lit 1e4 times brighter
            brightest = tile_max(pixels)
            assert brightest[2:].min() > 100 and brightest[:2].max() < 10, brightest
        assert not skipped & {"Normal", "Light Direction", "View Direction"}, skipped


def test_pre_integrated_corners_are_finite(bpy_module, lut_image):
    bpy = bpy_module

    def sweep(tree, lx, ly):
        return {"Normal": _angle(tree, lx, FULL_TURN), "Smooth Normal": _angle(tree, lx, 0.5 * FULL_TURN),
                "View Direction": _angle(tree, ly, FULL_TURN)}

    frames = {
        # columns: curvature; rows: (specular alpha, light colour, softening, ambient amount).
        "curvature / specular x light x softening x ambient": (_grid(
            [{"Curvature": 0.0}, {"Curvature": 0.3}, {"Curvature": 1.0}, {"Curvature": 1e6}],
            [{"Specular Alpha": 0.0, "Light Color": (1.0, 1.0, 1.0), "Red Softening": 0.0, "Green Softening": 0.0,
              "Blue Softening": 0.0, "Ambient Amount": 0.0},
             {"Specular Alpha": 1.0, "Light Color": (1.0, 1.0, 1.0), "Red Softening": 1.0, "Green Softening": 1.0,
              "Blue Softening": 1.0, "Ambient Amount": 0.0},
             {"Specular Alpha": 0.0, "Light Color": (1e4, 1e4, 1e4), "Red Softening": 0.5, "Green Softening": 0.5,
              "Blue Softening": 0.5, "Ambient Amount": 1.0},
             {"Specular Alpha": 1.0, "Light Color": (1e4, 1e4, 1e4), "Red Softening": 1.0, "Green Softening": 0.22,
              "Blue Softening": 0.0, "Ambient Amount": 1.0}]),
            sweep),
        "special vectors, smooth = detailed, specular alpha 0, curvature 0, no softening": (
            [{**tile, "Smooth Normal": tile["Normal"]} for tile in _specials(
                **{"Specular Alpha": 0.0, "Curvature": 0.0, "Red Softening": 0.0, "Green Softening": 0.0,
                   "Blue Softening": 0.0})], None),
        "special vectors, zero smooth normal, specular alpha 1, curvature 1e6, full softening, light 1e4": (
            _specials(**{"Smooth Normal": ZERO, "Specular Alpha": 1.0, "Curvature": 1e6, "Red Softening": 1.0,
                         "Green Softening": 1.0, "Blue Softening": 1.0, "Ambient Amount": 1.0,
                         "Light Color": (1e4, 1e4, 1e4)}), None),
    }
    for label, (tiles, sweep_fn) in frames.items():
        pixels, skipped = render_corners(bpy, lambda: _pre_group(bpy, lut_image, baked=False), tiles, sweep_fn)
        check_frame(pixels, f"pre-integrated: {label}")
        if sweep_fn is not None:  # row 2: light 1e4, shininess 0 (specular everywhere); rows 0, 1: light 1
            brightest = tile_max(pixels)
            assert brightest[2].min() > 100 and brightest[:2].max() < 10, brightest
        assert not skipped & {"Normal", "Light Direction", "View Direction", "Curvature"}, skipped


def test_pre_integrated_baked_normals_corners_are_finite(bpy_module, lut_image):
    bpy = bpy_module
    columns = [{"Curvature": -1.0}, {"Curvature": 0.0}, {"Curvature": 1.0}, {"Curvature": 1e6}]
    rows = [
        {"Red Normal": ZERO, "Green Normal": ZERO, "Blue Normal": ZERO, "Specular Alpha": 0.0},
        {"Red Normal": (1e30, 1e30, 1e30), "Green Normal": (1e-30, 0.0, 0.0), "Blue Normal": DOWN,
         "Specular Alpha": 1.0},
        {"Red Normal": UP, "Green Normal": SIDE, "Blue Normal": DOWN, "Specular Alpha": 0.0,
         "Light Color": (1e4, 1e4, 1e4)},
        {"Red Normal": (0.0, 1.0, 0.0), "Green Normal": UP, "Blue Normal": ZERO, "Specular Alpha": 1.0,
         "Ambient Amount": 1.0},
    ]
    tiles = _grid(columns, rows)
    for tile in tiles:  # every tile names every input (constant where no row or column sets it)
        tile.setdefault("Light Color", (1.0, 1.0, 1.0))
        tile.setdefault("Ambient Amount", 0.0)
    names = []

    def make_group():
        group = _pre_group(bpy, lut_image, baked=True)
        names.append(group.name)
        return group

    pixels, skipped = render_corners(bpy, make_group, tiles, _normal_and_view_sweep)
    assert names == ["Skin Pre-Integrated (Baked Normals)"]
    check_frame(pixels, "pre-integrated (baked normals)")
    assert not skipped & {"Red Normal", "Green Normal", "Blue Normal", "Curvature"}, skipped


def test_pre_integrated_single_normal_corners_are_finite(bpy_module, lut_image):
    from skin_shading.blender import images, nodes

    bpy = bpy_module
    params = {"lut_width": LUT_SIZE, "lut_height": LUT_SIZE, "min_radius_mm": 1.0, "normals": "single"}
    try:
        graph = nodes.record("PRE_INTEGRATED", params)
    except (ValueError, KeyError) as ex:
        pytest.skip(f"no single-normal variant: {ex}")
    if not graph.name.endswith("(Single Normal)"):
        pytest.skip("no single-normal variant")
    tiles = _specials(**{"Specular Alpha": 0.0, "Curvature": 1e6, "Light Color": (1e4, 1e4, 1e4)})
    for k, tile in enumerate(tiles):  # alternate the scalar corners over the tiles
        tile["Specular Alpha"] = float(k % 2)
        tile["Curvature"] = (0.0, 1.0, 1e6, -1.0)[(k // 2) % 4]
    pixels, skipped = render_corners(
        bpy, lambda: nodes.ensure_group(nodes.record("PRE_INTEGRATED", params),
                                        {"lut": images.image_from_lut(lut_image)}), tiles)
    check_frame(pixels, "pre-integrated (single normal)")
    assert not skipped & {"Normal", "Light Direction", "View Direction"}, skipped


def test_spot_light_group_corners_are_finite(bpy_module):
    """Skin Light (Spot): the shading point at the light (distance 0), at 1e30, blend width 0, cone
    half-angles 0 and 180 degrees, zero and huge axes, light colour 1e4: Radiance finite and >= 0."""
    from skin_shading.blender import nodes

    bpy = bpy_module
    if "LIGHT" not in nodes.DEFINITIONS:
        pytest.skip("no per-light group in this version")
    params = {"light_type": "SPOT"}
    at = (0.0, 0.0, 1.0)
    positions = [at, (0.0, 0.0, 0.0), (1e30, 0.0, 0.0), (0.0, 0.0, 1.0 + 1e-7)]
    axes = [UP, ZERO, (0.0, 0.0, 1e30), DOWN]
    tiles = []
    for k in range(TILES * TILES):
        tiles.append({"Position": positions[k % TILES], "Light Location": at, "Light Axis": axes[k // TILES],
                      "Spot Cos Half Angle": (1.0, -1.0, 0.7071, 0.0)[(k // 2) % 4],
                      "Spot Blend Width": (0.0, 2.0)[k % 2], "Light Color": (1e4, 1e4, 1e4)})
    pixels, skipped = render_corners(bpy, lambda: nodes.ensure_group(nodes.record("LIGHT", params)), tiles,
                                     output="Radiance")
    check_frame(pixels, "spot light radiance")
    assert not skipped & {"Position", "Light Location"}, skipped
