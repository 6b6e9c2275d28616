"""Apply the skin material to an object: the function behind the operator and the scripts.

Everything is checked before anything is created, and anything created is
removed again if building fails, so bad input leaves the file as it was.
Applying again rebuilds the same material in place: no duplicate materials,
groups or images.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..core import lut as lut_core
from ..errors import SkinShadingError
from . import images, lights, nodes

MODELS = ("WRAP", "PRE_INTEGRATED")
#: Custom properties on the skin material.
MODEL_KEY = "skin_shading_model"
ORIGINAL_KEY = "skin_shading_original"
#: Mesh attribute read for the curvature (1/mm) when present (written by the bakes).
CURVATURE_ATTRIBUTE = "skin_curvature"
#: Name prefix of the material's nodes for the baked per-channel normal maps.
SOFTENED_PREFIX = "Skin Softened "
#: Default skin colour when the object has no albedo texture (linear RGB).
DEFAULT_ALBEDO = (0.80, 0.56, 0.47, 1.0)


@dataclass
class ApplyResult:
    material: bpy.types.Material
    group: bpy.types.ShaderNodeTree
    lut_image: bpy.types.Image | None
    light: bpy.types.Object | None
    notes: list[str] = field(default_factory=list)


def _check_object(obj):
    if obj is None:
        raise SkinShadingError("No active object: select a mesh and apply the skin material again")
    if obj.type != "MESH":
        raise SkinShadingError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh: select a mesh object")
    mesh = obj.data
    if len(mesh.polygons) == 0:
        raise SkinShadingError(f"'{obj.name}' has no faces: the skin material needs a surface")
    if len(mesh.uv_layers) == 0:
        raise SkinShadingError(
            f"'{obj.name}' has no UV map: add one (UV Editing > UV > Unwrap or Smart UV Project) "
            "and apply again; the LUT and the skin textures are read through UVs"
        )


def _linked_image(socket, depth=3):
    """The image of an Image Texture node feeding ``socket`` (through a few nodes), or None."""
    if depth == 0 or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    if node.type == "TEX_IMAGE":
        return node.image
    for sub in node.inputs:
        found = _linked_image(sub, depth - 1)
        if found is not None:
            return found
    return None


def find_normal_map(obj):
    """(normal map image, UV map name) used by ``obj``'s active material, or (None, None)."""
    material = obj.active_material
    if material is None or material.node_tree is None:
        return None, None
    # The detailed map first: the skin material's own node, not the softened per-channel ones.
    ordered = sorted(material.node_tree.nodes, key=lambda n: n.name != "Skin Normal Map")
    for node in ordered:
        if node.name.startswith(SOFTENED_PREFIX):
            continue
        if node.type == "NORMAL_MAP" and node.space == "TANGENT":
            image = _linked_image(node.inputs["Color"], depth=1)
            if image is not None:
                uv_name = node.uv_map or (obj.data.uv_layers.active.name if obj.data.uv_layers.active else None)
                return image, uv_name
    return None, None


def find_textures(material):
    """(albedo image, normal map image) already used by ``material``; either may be None."""
    if material is None or material.node_tree is None:
        return None, None
    tree = material.node_tree
    if material.get(MODEL_KEY):
        albedo = tree.nodes.get("Skin Albedo")
        normal = tree.nodes.get("Skin Normal Texture")
        return (albedo.image if albedo is not None and albedo.type == "TEX_IMAGE" else None,
                normal.image if normal is not None else None)
    albedo = normal = None
    for node in tree.nodes:
        if node.type != "BSDF_PRINCIPLED":
            continue
        albedo = albedo or _linked_image(node.inputs["Base Color"], depth=2)
        normal_socket = node.inputs["Normal"]
        if normal is None and normal_socket.is_linked and normal_socket.links[0].from_node.type == "NORMAL_MAP":
            normal = _linked_image(normal_socket.links[0].from_node.inputs["Color"], depth=1)
    return albedo, normal


def load_lut(lut_path=None, size=256, model="ring", min_radius_mm=1.0) -> lut_core.Lut:
    """The LUT from a file (with its JSON sidecar if present) or generated."""
    if lut_path is None:
        try:
            return lut_core.generate(size, size, model=model, min_radius_mm=min_radius_mm)
        except ValueError as ex:
            raise SkinShadingError(str(ex)) from ex
    path = Path(lut_path)
    data = images.load_lut_file(path)
    sidecar = path.with_suffix(".json")
    meta = {}
    if sidecar.is_file():
        try:
            meta = json.loads(sidecar.read_text())
            min_radius_mm = float(meta["axes"]["min_radius_mm"])
            model = meta.get("model", model)
        except (ValueError, KeyError, TypeError) as ex:
            raise SkinShadingError(f"the LUT sidecar {sidecar} is malformed: {ex}") from ex
    height, width, _ = data.shape
    try:
        axes = lut_core.LutAxes(width, height, min_radius_mm)
    except ValueError as ex:
        raise SkinShadingError(f"{path}: {ex}") from ex
    return lut_core.Lut(data=data, axes=axes, model=model, meta={"source": str(path)})


def _new_node(tree, node_type, name, location, label=None):
    node = tree.nodes.new(node_type)
    node.name = name
    node.label = label or name.removeprefix("Skin ")
    node.location = location
    return node


def _build_material_tree(material, model, group, obj, albedo_image, normal_image, light, curvature_per_mm,
                         baked=None):
    tree = material.node_tree
    lights.remove_drivers(tree)
    tree.nodes.clear()
    link = tree.links.new
    uv_name = obj.data.uv_layers.active.name if obj.data.uv_layers.active else obj.data.uv_layers[0].name

    shading = _new_node(tree, "ShaderNodeGroup", "Skin Shading", (300, 0), label=group.name)
    shading.node_tree = group
    shading.width = 240
    emission = _new_node(tree, "ShaderNodeEmission", "Skin Emission", (620, 0))
    output = _new_node(tree, "ShaderNodeOutputMaterial", "Skin Output", (820, 0))
    link(shading.outputs["Final Color"], emission.inputs["Color"])
    link(emission.outputs["Emission"], output.inputs["Surface"])

    uv = _new_node(tree, "ShaderNodeUVMap", "Skin UV", (-900, 0))
    uv.uv_map = uv_name
    geometry = _new_node(tree, "ShaderNodeNewGeometry", "Skin Geometry", (-300, -250))

    if albedo_image is not None:
        albedo = _new_node(tree, "ShaderNodeTexImage", "Skin Albedo", (-600, 300))
        albedo.image = albedo_image
        link(uv.outputs["UV"], albedo.inputs["Vector"])
        link(albedo.outputs["Color"], shading.inputs["Albedo"])
    else:
        albedo = _new_node(tree, "ShaderNodeRGB", "Skin Albedo", (-300, 300))
        albedo.outputs[0].default_value = DEFAULT_ALBEDO
        link(albedo.outputs[0], shading.inputs["Albedo"])

    if normal_image is not None:
        texture = _new_node(tree, "ShaderNodeTexImage", "Skin Normal Texture", (-600, 0))
        texture.image = normal_image
        normal_image.colorspace_settings.is_data = True
        link(uv.outputs["UV"], texture.inputs["Vector"])
        normal_map = _new_node(tree, "ShaderNodeNormalMap", "Skin Normal Map", (-300, 0))
        normal_map.space = "TANGENT"
        normal_map.uv_map = uv_name
        link(texture.outputs["Color"], normal_map.inputs["Color"])
        link(normal_map.outputs["Normal"], shading.inputs["Normal"])
    else:
        normal_map = None
        link(geometry.outputs["Normal"], shading.inputs["Normal"])
    link(geometry.outputs["Incoming"], shading.inputs["View Direction"])

    direction = _new_node(tree, "ShaderNodeCombineXYZ", "Skin Light Direction", (-300, -500))
    color = _new_node(tree, "ShaderNodeRGB", "Skin Light Color", (-300, -700))
    color.outputs[0].default_value = (1.0, 1.0, 1.0, 1.0)
    direction.inputs["Z"].default_value = 1.0
    if light is not None:
        lights.drive_direction_inputs(direction, light)
        lights.drive_color(color.outputs[0], light)
    link(direction.outputs["Vector"], shading.inputs["Light Direction"])
    link(color.outputs[0], shading.inputs["Light Color"])

    if model != "PRE_INTEGRATED":
        return
    record = baked or {}
    normal_images = [bpy.data.images[name] for name in record.get("normal_images") or []]
    if normal_images:
        normal_uv = normal_map.uv_map if normal_image is not None else uv_name
        for index, (channel, image) in enumerate(zip(("Red", "Green", "Blue"), normal_images)):
            y = -1100 - 250 * index
            texture = _new_node(tree, "ShaderNodeTexImage", f"{SOFTENED_PREFIX}{channel} Texture", (-600, y))
            texture.image = image
            texture_uv = _new_node(tree, "ShaderNodeUVMap", f"{SOFTENED_PREFIX}{channel} UV", (-900, y))
            texture_uv.uv_map = normal_uv
            link(texture_uv.outputs["UV"], texture.inputs["Vector"])
            softened = _new_node(tree, "ShaderNodeNormalMap", f"{SOFTENED_PREFIX}{channel}", (-300, y))
            softened.space = "TANGENT"
            softened.uv_map = normal_uv
            link(texture.outputs["Color"], softened.inputs["Color"])
            link(softened.outputs["Normal"], shading.inputs[f"{channel} Normal"])
    else:
        link(geometry.outputs["Normal"], shading.inputs["Smooth Normal"])
    if record.get("curvature_image"):
        bake_uv = _new_node(tree, "ShaderNodeUVMap", "Skin Curvature UV", (-900, -900))
        bake_uv.uv_map = record["uv_map"]
        texture = _new_node(tree, "ShaderNodeTexImage", "Skin Curvature", (-600, -900))
        texture.image = bpy.data.images[record["curvature_image"]]
        link(bake_uv.outputs["UV"], texture.inputs["Vector"])
        # The texture holds the LUT's axis s = curvature * r_min: back to 1/mm for the group.
        to_per_mm = _new_node(tree, "ShaderNodeMath", "Skin Curvature per mm", (-300, -900))
        to_per_mm.operation = "DIVIDE"
        to_per_mm.inputs[1].default_value = float(record.get("min_radius_mm", 1.0))
        link(texture.outputs["Color"], to_per_mm.inputs[0])
        link(to_per_mm.outputs[0], shading.inputs["Curvature"])
    elif CURVATURE_ATTRIBUTE in obj.data.attributes:
            curvature = _new_node(tree, "ShaderNodeAttribute", "Skin Curvature", (-300, -900))
            curvature.attribute_type = "GEOMETRY"
            curvature.attribute_name = CURVATURE_ATTRIBUTE
            link(curvature.outputs["Fac"], shading.inputs["Curvature"])
    else:
        curvature = _new_node(tree, "ShaderNodeValue", "Skin Curvature", (-300, -900), label="Curvature (1/mm)")
        curvature.outputs[0].default_value = curvature_per_mm
        link(curvature.outputs[0], shading.inputs["Curvature"])


def apply_skin_material(
    obj,
    model: str = "PRE_INTEGRATED",
    *,
    scene=None,
    light=None,
    lut_path=None,
    lut_size: int = 256,
    lut_model: str = "ring",
    min_radius_mm: float = 1.0,
    curvature_per_mm: float = 0.1,
) -> ApplyResult:
    """Give ``obj`` the skin material of ``model`` ('WRAP' or 'PRE_INTEGRATED').

    Reuses the albedo and normal-map textures of the object's current material,
    drives the light direction and colour from ``light`` (default: the first
    visible sun of ``scene``), and uses ``curvature_per_mm`` (1/mm) unless the
    mesh has a ``skin_curvature`` attribute.  Raises ``SkinShadingError`` with
    a message for bad input, having changed nothing.
    """
    if model not in MODELS:
        raise SkinShadingError(f"unknown skin model {model!r}: use one of {', '.join(MODELS)}")
    _check_object(obj)
    if not (curvature_per_mm >= 0 and curvature_per_mm < float("inf")):
        raise SkinShadingError(f"curvature must be a finite value >= 0 (1/mm), got {curvature_per_mm}")
    scene = scene or bpy.context.scene
    if light is not None and light.type != "LIGHT":
        raise SkinShadingError(f"'{light.name}' is not a light")
    lut = load_lut(lut_path, lut_size, lut_model, min_radius_mm) if model == "PRE_INTEGRATED" else None
    current = obj.active_material
    albedo_image, normal_image = find_textures(current)
    from .bake import baked_record

    baked = baked_record(obj) if model == "PRE_INTEGRATED" else None
    key_light = lights.pick_light(scene, light)

    notes = []
    if key_light is None:
        notes.append("No light in the scene: the skin is lit from +Z; add a sun and apply again")
    elif key_light.data.type != "SUN":
        notes.append(f"'{key_light.name}' is a {key_light.data.type.lower()} light: only its direction is used, as a sun")

    created = []
    try:
        lut_image = None
        bound = {}
        if lut is not None:
            known = set(bpy.data.images)
            lut_image = images.image_from_lut(lut)
            if lut_image not in known:
                created.append(lut_image)
            bound["lut"] = lut_image
            params = {"lut_width": lut.axes.width, "lut_height": lut.axes.height,
                      "min_radius_mm": lut.axes.min_radius_mm,
                      "baked_normals": bool(baked and baked.get("normal_images"))}
        else:
            params = {}
        graph = nodes.record(model, params)
        had_group = bpy.data.node_groups.get(graph.name) is not None
        group = nodes.ensure_group(graph, bound)
        if not had_group:
            created.append(group)
        if current is not None and current.get(MODEL_KEY):
            material = current
        else:
            material = bpy.data.materials.new(f"{obj.name} Skin")
            created.append(material)
            if bpy.app.version < (5, 0, 0):  # node trees are always on from 5.0 (use_nodes is deprecated)
                material.use_nodes = True
            material[ORIGINAL_KEY] = current.name if current is not None else ""
        _build_material_tree(material, model, group, obj, albedo_image, normal_image, key_light, curvature_per_mm,
                             baked)
        material[MODEL_KEY] = model
    except Exception:
        for datablock in reversed(created):
            collection = {bpy.types.Image: bpy.data.images, bpy.types.Material: bpy.data.materials}.get(
                type(datablock), bpy.data.node_groups)
            collection.remove(datablock)
        raise
    if material is not current:
        if len(obj.material_slots) == 0:
            obj.data.materials.append(material)
        else:
            obj.material_slots[obj.active_material_index].material = material
    # Evaluate the new drivers now: Blender 4.2's render depsgraph otherwise starts from the stored
    # defaults (the light at +Z) until the next scene update.
    bpy.context.view_layer.update()
    return ApplyResult(material, group, lut_image, key_light, notes)
