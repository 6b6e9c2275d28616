"""Files from older versions: a .blend whose skin node groups are stale is upgraded in place.

The scenario is built here: apply the skin materials, turn every stamped group into an "old" one
(stamp ``0:old``, a few nodes removed, an input renamed), add unrelated data (a material, a node
group, a packed image, a text block), save, reopen, apply again.  Then each group has its current
stamp and structure again, under the same name (no ``.001``), and every unrelated data-block is
unchanged, compared through :func:`snapshot`.

``snapshot`` (also used by ``test_hard_input.py``) records the file's data-blocks: names of
objects, meshes, materials, node groups, images, texts, lights, cameras and worlds; a hash of each
mesh's vertex coordinates, faces, UV layers and attributes; each material's and node group's
nodes (name, type, label, image, input defaults), links, interface and custom properties; each
image's size, source, file path, colour space and a hash of its pixels; each text's content.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from skin_shading.core.nodegraph import Graph

STAMP_KEY = "skin_shading_stamp"


# --- snapshots ------------------------------------------------------------------------------------


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _plain(value):
    if isinstance(value, str):
        return value
    if hasattr(value, "to_dict"):
        return repr(value.to_dict())
    if hasattr(value, "to_list"):
        return repr(value.to_list())
    if hasattr(value, "name") and hasattr(value, "bl_rna"):  # an ID pointer
        return f"<{value.bl_rna.identifier} {value.name}>"
    try:
        return tuple(round(float(x), 6) for x in value)
    except (TypeError, ValueError):
        pass
    if isinstance(value, float):
        return round(value, 6) if value == value else "nan"
    return repr(value)


def _props(idblock):
    return tuple(sorted((key, _plain(idblock[key])) for key in idblock.keys()))


def _foreach(collection, attr, width, dtype=np.float64):
    out = np.empty(len(collection) * width, dtype=dtype)
    if len(collection):
        collection.foreach_get(attr, out)
    return out


#: How each attribute type's values are read: (property, values per element).  STRING is read element by
#: element.  A type not listed (a newer Blender's) fails the snapshot: a digest it cannot compute must not
#: compare equal to the next one.
ATTRIBUTE_VALUES = {
    "FLOAT": ("value", 1), "INT": ("value", 1), "BOOLEAN": ("value", 1), "INT8": ("value", 1),
    "INT16_2D": ("value", 2), "INT32_2D": ("value", 2), "QUATERNION": ("value", 4), "FLOAT4X4": ("value", 16),
    "FLOAT2": ("vector", 2), "FLOAT_VECTOR": ("vector", 3), "FLOAT4": ("vector", 4),
    "FLOAT_COLOR": ("color", 4), "BYTE_COLOR": ("color", 4),
}


class UnreadableAttribute(AssertionError):
    """An attribute whose values ``snapshot`` cannot read: an explicit failure, never a shared marker."""


def _attribute_digest(attribute):
    data_type = attribute.data_type
    if data_type == "STRING":
        return _digest(np.frombuffer(b"\0".join(
            v if isinstance(v, bytes) else str(v).encode("utf-8") for v in (d.value for d in attribute.data)),
            dtype=np.uint8))
    if data_type not in ATTRIBUTE_VALUES:
        raise UnreadableAttribute(f"snapshot cannot read the attribute '{attribute.name}' of type {data_type}: "
                                  "add its property and width to ATTRIBUTE_VALUES")
    attr, width = ATTRIBUTE_VALUES[data_type]
    try:
        return _digest(_foreach(attribute.data, attr, width))
    except (AttributeError, TypeError, RuntimeError, ValueError) as ex:
        raise UnreadableAttribute(f"snapshot cannot read the attribute '{attribute.name}' ({data_type}, "
                                  f"{attr} x {width}): {ex}") from ex


def _mesh(mesh):
    return {
        "vertices": _digest(_foreach(mesh.vertices, "co", 3)),
        "faces": _digest(_foreach(mesh.polygons, "loop_total", 1, np.int64), _foreach(mesh.loops, "vertex_index", 1,
                                                                                       np.int64)),
        "uv_layers": tuple((layer.name, _digest(_foreach(layer.data, "uv", 2))) for layer in mesh.uv_layers),
        "active_uv": mesh.uv_layers.active.name if mesh.uv_layers.active else None,
        "attributes": tuple(sorted((a.name, a.domain, a.data_type, _attribute_digest(a)) for a in mesh.attributes
                                   if not a.name.startswith("."))),
        "materials": tuple(m.name if m else None for m in mesh.materials),
        "props": _props(mesh),
    }


_GROUP_IO = ("NodeGroupInput", "NodeGroupOutput")


def _sid(node, socket):
    """A socket's identifier; by name on group input/output nodes and group nodes, whose identifiers a
    rebuilt interface renumbers (Socket_1 -> Socket_18)."""
    return socket.name if node.bl_idname in _GROUP_IO or node.bl_idname == "ShaderNodeGroup" else socket.identifier


def _tree(tree):
    if tree is None:
        return None
    nodes = []
    for node in tree.nodes:
        defaults = tuple((_sid(node, s), _plain(s.default_value)) for s in node.inputs
                         if hasattr(s, "default_value"))
        extra = []
        for prop in ("image", "node_tree", "operation", "blend_type", "data_type", "uv_map", "space",
                     "interpolation", "attribute_name"):
            if hasattr(node, prop):
                extra.append((prop, _plain(getattr(node, prop))))
        outputs = tuple(_plain(s.default_value) for s in node.outputs if hasattr(s, "default_value")
                        and node.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue"))
        nodes.append((node.name, node.bl_idname, node.label, tuple(extra), defaults, outputs))
    links = sorted((l.from_node.name, _sid(l.from_node, l.from_socket), l.to_node.name, _sid(l.to_node, l.to_socket))
                   for l in tree.links)
    interface = ()
    if hasattr(tree, "interface"):
        interface = tuple((i.item_type, getattr(i, "in_out", None), i.name) for i in tree.interface.items_tree)
    drivers = ()
    if tree.animation_data is not None:
        drivers = tuple(sorted((d.data_path, d.array_index, d.driver.expression) for d in tree.animation_data.drivers))
    return {"nodes": tuple(sorted(nodes)), "links": tuple(links), "interface": interface, "drivers": drivers}


def _image(image):
    entry = {"size": tuple(image.size), "source": image.source, "filepath": image.filepath,
             "colorspace": image.colorspace_settings.name, "float": image.is_float,
             "packed": image.packed_file is not None, "props": _props(image)}
    if image.has_data and image.size[0] * image.size[1] <= 1 << 20:
        entry["pixels"] = _digest(_pixels(image))
    return entry


def _pixels(image):
    out = np.empty(len(image.pixels), dtype=np.float32)
    image.pixels.foreach_get(out)
    return out


def snapshot(bpy, names_only=()) -> dict:
    """The file's data-blocks as comparable data (see the module docstring).

    ``names_only``: kinds recorded by name only (e.g. node groups another test changes on purpose).
    """
    snap = {}
    for obj in bpy.data.objects:
        snap[("object", obj.name)] = (obj.type, obj.data.name if obj.data else None,
                                      tuple(round(x, 6) for row in obj.matrix_world for x in row),
                                      tuple(s.material.name if s.material else None for s in obj.material_slots),
                                      _props(obj))
    for mesh in bpy.data.meshes:
        snap[("mesh", mesh.name)] = _mesh(mesh)
    for material in bpy.data.materials:
        snap[("material", material.name)] = (_tree(material.node_tree), _props(material))
    for tree in bpy.data.node_groups:
        snap[("node_group", tree.name)] = None if "node_groups" in names_only else (
            tree.bl_idname, _tree(tree), _props(tree))
    for image in bpy.data.images:
        snap[("image", image.name)] = None if "images" in names_only else _image(image)
    for text in bpy.data.texts:
        snap[("text", text.name)] = text.as_string()
    for kind in ("lights", "cameras", "worlds", "collections", "scenes"):
        for item in getattr(bpy.data, kind):
            snap[(kind, item.name)] = None
    return snap


def diff(before: dict, after: dict) -> list:
    """Human-readable differences between two snapshots."""
    out = []
    for key in sorted(set(before) | set(after), key=str):
        if key not in after:
            out.append(f"removed {key}")
        elif key not in before:
            out.append(f"added {key}")
        elif before[key] != after[key]:
            out.append(f"changed {key}")
    return out


def test_snapshot_sees_a_change_in_every_attribute_type(bpy_module):
    """Each attribute type this Blender has is digested by its values: one value changed, the snapshot
    differs (before, several types got the digest "?", so their changes compared equal); a type
    ``snapshot`` does not know fails it explicitly."""
    bpy = bpy_module
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mesh = bpy.data.meshes.new("Attributes")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    types = [item.identifier for item in bpy.types.Attribute.bl_rna.properties["data_type"].enum_items]
    for data_type in types:
        mesh.attributes.new(f"a_{data_type}", data_type, "POINT")
    before = snapshot(bpy)
    assert {t for t in types if t != "STRING"} <= set(ATTRIBUTE_VALUES), "a type of this Blender is not read"
    for data_type in types:
        attribute = mesh.attributes[f"a_{data_type}"]
        if data_type == "STRING":
            attribute.data[1].value = b"changed"
        else:
            attr, width = ATTRIBUTE_VALUES[data_type]
            values = _foreach(attribute.data, attr, width)
            kind = {"BOOLEAN": bool, "INT": np.int32, "INT8": np.int32, "INT16_2D": np.int32,
                    "INT32_2D": np.int32}.get(data_type, np.float32)
            if kind is bool:
                values[width] = 1.0 - values[width]
            elif kind is np.int32:
                values[width] += 1.0
            else:  # in [0, 1] for the colours (a byte colour clamps)
                values[width] = 0.25 if abs(values[width] - 0.5) < 0.1 else 0.5
            attribute.data.foreach_set(attr, values.astype(kind))
        after = snapshot(bpy)
        assert diff(before, after) == ["changed ('mesh', 'Attributes')"], data_type
        before = after

    class Attribute:
        name, data_type, data = "new", "SOMETHING_NEW", ()

    with pytest.raises(UnreadableAttribute, match="SOMETHING_NEW"):
        _attribute_digest(Attribute())


# --- the scenario -----------------------------------------------------------------------------------


@pytest.fixture
def addon(bpy_module):
    import skin_shading

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    skin_shading.register()
    yield skin_shading
    skin_shading.unregister()
    bpy_module.ops.wm.read_factory_settings(use_empty=True)


def _unrelated_data(bpy):
    material = bpy.data.materials.new("User Material")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    math = material.node_tree.nodes.new("ShaderNodeMath")
    math.name = "user math"
    math.inputs[0].default_value = 0.25
    group = bpy.data.node_groups.new("User Group", "ShaderNodeTree")
    group.nodes.new("ShaderNodeMix").name = "user mix"
    group.interface.new_socket("Amount", in_out="INPUT", socket_type="NodeSocketFloat")
    group["note"] = "mine"
    image = bpy.data.images.new("User Image", 4, 3, float_buffer=True)
    image.pixels.foreach_set(np.linspace(0.0, 1.0, 4 * 3 * 4, dtype=np.float32))
    image.pack()
    text = bpy.data.texts.new("User Notes")
    text.write("keep me\n")
    material.use_fake_user = group.use_fake_user = image.use_fake_user = True


def _make_old(tree):
    """What an older add-on version left: another stamp, fewer nodes, a renamed input."""
    tree[STAMP_KEY] = "0:old"
    removable = [n for n in tree.nodes if n.bl_idname not in ("NodeGroupInput", "NodeGroupOutput")]
    for node in removable[:3]:
        tree.nodes.remove(node)
    inputs = [i for i in tree.interface.items_tree if i.item_type == "SOCKET" and i.in_out == "INPUT"]
    inputs[0].name = inputs[0].name + " (old)"


def _sphere(bpy, name, location):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, location=location)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def test_old_groups_are_upgraded_in_place_and_nothing_else_changes(bpy_module, addon, tmp_path):
    from skin_shading.blender import nodes

    bpy = bpy_module
    bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.2, 0.0))
    wrap_obj = _sphere(bpy, "Wrap Ball", (-2, 0, 0))
    addon.apply_skin_material(wrap_obj, "WRAP")
    pre_obj = _sphere(bpy, "Pre Ball", (2, 0, 0))
    addon.apply_skin_material(pre_obj, "PRE_INTEGRATED", lut_size=32)
    # Groups nothing uses are not saved in the .blend (Blender drops orphans), so only used ones count.
    ours = {tree.name for tree in bpy.data.node_groups if tree.get(STAMP_KEY) and tree.users > 0}
    assert "Skin Wrap Lighting" in ours and any(name.startswith("Skin Pre-Integrated") for name in ours), ours
    current = {name: (bpy.data.node_groups[name][STAMP_KEY], _tree(bpy.data.node_groups[name])) for name in ours}
    materials = {obj.name: obj.active_material.name for obj in (wrap_obj, pre_obj)}

    for name in ours:
        _make_old(bpy.data.node_groups[name])
    _unrelated_data(bpy)
    unrelated_names = sorted(k for k in snapshot(bpy) if k[1].startswith("User "))
    assert len(unrelated_names) == 4
    path = tmp_path / "old.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    saved = path.read_bytes()

    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert all(bpy.data.node_groups[name][STAMP_KEY] == "0:old" for name in ours)
    # Compared after reopening: saving itself re-encodes packed images.
    reopened = snapshot(bpy)
    unrelated_before = {k: v for k, v in reopened.items() if k[1].startswith("User ")}
    assert sorted(unrelated_before) == unrelated_names
    meshes_before = {k: v for k, v in reopened.items() if k[0] == "mesh"}
    groups_before = sorted(bpy.data.node_groups.keys())
    for obj_name, model in (("Wrap Ball", "WRAP"), ("Pre Ball", "PRE_INTEGRATED")):
        obj = bpy.data.objects[obj_name]
        bpy.context.view_layer.objects.active = obj
        addon.apply_skin_material(obj, model, lut_size=32)

    # Every stale group is current again, under its own name: rebuilt in place, no duplicates.
    assert set(groups_before) <= set(bpy.data.node_groups.keys())
    assert not any(name[-4:-3] == "." and name[-3:].isdigit() for name in bpy.data.node_groups.keys())
    new = set(bpy.data.node_groups.keys()) - set(groups_before)
    assert all(bpy.data.node_groups[name].get(STAMP_KEY) for name in new), new  # only the add-on's own
    for name in ours:
        tree = bpy.data.node_groups[name]
        stamp, structure = current[name]
        assert tree[STAMP_KEY] == stamp, name
        rebuilt = _tree(tree)
        assert rebuilt == structure, (name, [k for k in structure if rebuilt[k] != structure[k]],
                                      sorted(set(rebuilt["nodes"]) ^ set(structure["nodes"]))[:4],
                                      sorted(set(rebuilt["links"]) ^ set(structure["links"]))[:4])
    wrap_tree = bpy.data.node_groups["Skin Wrap Lighting"]
    graph = nodes.record("WRAP", {})
    assert Graph.rounded(nodes.dump(wrap_tree, graph)) == Graph.rounded(graph.to_data())
    # The materials are the same ones, and use the upgraded groups.
    for obj_name, material_name in materials.items():
        material = bpy.data.objects[obj_name].active_material
        assert material.name == material_name
        used = {n.node_tree.name for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeGroup"}
        assert used and used <= set(bpy.data.node_groups.keys())
    # Nothing else changed.
    after = snapshot(bpy)
    unrelated_after = {k: v for k, v in after.items() if k[1].startswith("User ")}
    assert unrelated_after == unrelated_before, diff(unrelated_before, unrelated_after)
    assert {k: v for k, v in after.items() if k[0] == "mesh"} == meshes_before
    assert path.read_bytes() == saved  # applying does not save


def test_current_file_is_left_alone(bpy_module, addon, tmp_path):
    """Reopening a file whose groups are current and applying again changes no data-block at all."""
    bpy = bpy_module
    bpy.ops.object.light_add(type="SUN")
    obj = _sphere(bpy, "Ball", (0, 0, 0))
    addon.apply_skin_material(obj, "PRE_INTEGRATED", lut_size=32)
    _unrelated_data(bpy)
    path = tmp_path / "current.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    before = snapshot(bpy)
    addon.apply_skin_material(bpy.data.objects["Ball"], "PRE_INTEGRATED", lut_size=32)
    after = snapshot(bpy)
    assert after == before, diff(before, after)


def test_a_skin_material_of_the_previous_layout_upgrades(bpy_module, addon, tmp_path):
    """The previous release built one flat tree (its own nodes only) and kept its options, the constant
    curvature and "keep render passes" among them, in a JSON property; the scene held the settings.
    Such a file opens, and the next sync rebuilds the material in this layout with what it stored."""
    import json

    from skin_shading.blender import sync

    bpy = bpy_module
    bpy.ops.object.light_add(type="SUN")
    obj = _sphere(bpy, "Old Ball", (0, 0, 0))
    albedo = bpy.data.images.new("old albedo", 4, 4)
    albedo.pixels.foreach_set(np.full(64, 0.6, dtype=np.float32))
    albedo.pack()
    material = bpy.data.materials.new("Old Ball Skin")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    node = tree.nodes.new("ShaderNodeTexImage")
    node.name = "Skin Albedo"
    node.image = albedo
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.name = "Skin Emission"
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.name = "Skin Output"
    tree.links.new(node.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    material["skin_shading_model"] = "PRE_INTEGRATED"
    material["skin_shading_request"] = "PRE_INTEGRATED"
    material["skin_shading_signature"] = "old"
    material["skin_shading_options"] = json.dumps({
        "model": "PRE_INTEGRATED", "lut_size": 64, "lut_model": "ring", "min_radius_mm": 1.0,
        "curvature_per_mm": 0.25, "lod_pixels": None, "overrides": {"shadow_scatter": False}, "light": None,
        "keep_render_passes": True})
    obj.data.materials.append(material)
    scene = bpy.context.scene
    path = tmp_path / "previous.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene = bpy.context.scene
    material = bpy.data.materials["Old Ball Skin"]
    assert material.skin_shading.lut_size == 64 and material.skin_shading.force_dithered == "ON"
    assert sync.sync_scene(scene) == ["Old Ball Skin"]
    group = material.node_tree.nodes["Skin Material"]
    assert group.inputs["Albedo"].links[0].from_node.image.name == "old albedo"  # the texture kept
    assert group.inputs["Curvature"].default_value == pytest.approx(0.25)
    options = json.loads(material["skin_shading_options"])
    assert options["overrides"] == {"shadow_scatter": False, "dithered": True} and options["lut_size"] == 64
    assert material.surface_render_method == "DITHERED"
    assert "Skin Emission" not in material.node_tree.nodes  # the old flat tree is gone
    assert sync.sync_scene(scene) == []  # and it is current now
