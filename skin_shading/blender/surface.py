"""What the bakes and the material both read off an object: its scale in millimetres, the record
of its last bake, its textures (albedo, normal map, specular map), whether its size is plausible,
whether it and its materials can take the skin material and which slots get it.

Shared by ``bake.py`` (which writes the bake's record), ``material.py`` and ``plan.py`` (which read it)
and ``transmission.py``, so that none of them imports another for these.
"""

from __future__ import annotations

import json
import math

import numpy as np

import bpy

from ..errors import SkinShadingError

#: Custom property on the object: millimetres per Blender unit (overrides the scene's units).
MM_PER_UNIT_KEY = "skin_mm_per_unit"
#: Custom property on the object: JSON record of the last bake (image names, UV map, settings).
BAKE_KEY = "skin_shading_bake"
#: Custom property on the skin material: the skin model it renders (WRAP or PRE_INTEGRATED).
MODEL_KEY = "skin_shading_model"
#: Custom property on the skin material: JSON list of its plan's lines (what is simulated and why).
PLAN_KEY = "skin_shading_plan"
#: Custom property on the skin material: the object's millimetres per unit when it was applied (for the
#: Cycles radius; ``material.MM_PER_UNIT_KEY``).
MATERIAL_MM_PER_UNIT_KEY = "skin_shading_mm_per_unit"
#: The node of the skin material's group (``node_groups/skin_material.py``).
GROUP_NODE = "Skin Material"
#: Name prefix of the material's nodes for the baked per-channel normal maps.
SOFTENED_PREFIX = "Skin Softened "
#: Largest dimension (mm) of a plausible skin object, from an ear (about 60 mm) to a whole body with
#: its arms spread: outside this range the millimetres per unit are probably wrong.
PLAUSIBLE_SIZE_MM = (20.0, 3000.0)


def scene_mm_per_unit(scene) -> float:
    """Millimetres per Blender unit from the scene's unit settings.

    Blender's unit scale is metres per unit whatever the display system (metric, imperial or
    none), so 1 unit = 1 m = 1000 mm at the default scale.  Scanned assets are often unitless:
    set the object's ``skin_mm_per_unit`` (the shared head is about 45.6).
    """
    return 1000.0 * scene.unit_settings.scale_length


def mm_per_unit_for(obj, scene, override=None) -> tuple[float, str]:
    """(mm per Blender unit, where it came from): an explicit value, the object's, or the scene's."""
    if override is not None:
        value, source = float(override), "given"
    elif obj.get(MM_PER_UNIT_KEY):
        value, source = float(obj[MM_PER_UNIT_KEY]), f"object property '{MM_PER_UNIT_KEY}'"
    else:
        value, source = scene_mm_per_unit(scene), "scene units"
    if not (np.isfinite(value) and value > 0):
        raise SkinShadingError(f"millimetres per unit must be positive, got {value} ({source})")
    return value, source


def size_note(obj, mm_per_unit: float, source: str) -> str | None:
    """A warning when ``obj`` at ``mm_per_unit`` is implausibly small or large for skin, else None."""
    dimensions = [abs(d) for d in obj.dimensions]
    largest_units = max(dimensions) if dimensions else 0.0
    largest_mm = largest_units * mm_per_unit
    low, high = PLAUSIBLE_SIZE_MM
    if not math.isfinite(largest_mm) or largest_mm <= 0 or low <= largest_mm <= high:
        return None
    head = 195.0 / largest_units  # what a head-sized object would need
    return (f"'{obj.name}' is {_length(largest_mm)} across at {mm_per_unit:g} mm per unit ({source}): "
            f"implausible for skin, so scattering, curvature and the bakes will be off by that scale. "
            f"Set millimetres per unit (the panel's Override, or --mm-per-unit): if it is a head about "
            f"195 mm across, {head:.3g} mm per unit")


def _length(mm: float) -> str:
    return f"{mm / 1000:.3g} m" if mm >= 1000 else f"{mm:.3g} mm"


def baked_record(obj) -> dict | None:
    """The last bake's record on ``obj`` if all its images still exist, else None."""
    text = obj.get(BAKE_KEY)
    if not text:
        return None
    try:
        record = json.loads(text)
    except (TypeError, ValueError):
        return None
    names = [record.get("curvature_image")] + list(record.get("normal_images") or [])
    if any(name is not None and name not in bpy.data.images for name in names):
        return None
    return record


def is_skin(material) -> bool:
    return material is not None and bool(material.get(MODEL_KEY))


def group_node(material):
    """The skin material's group node (this version's layout), or None (not skin, or an older layout)."""
    if material is None or material.node_tree is None:
        return None
    node = material.node_tree.nodes.get(GROUP_NODE)
    return node if node is not None and node.type == "GROUP" else None


def linked_image(socket, depth=3):
    """The image of an Image Texture node feeding ``socket`` (through a few nodes), or None."""
    if depth == 0 or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    if node.type == "TEX_IMAGE":
        return node.image
    for sub in node.inputs:
        found = linked_image(sub, depth - 1)
        if found is not None:
            return found
    return None


def _normal_map_node(socket):
    """The tangent-space Normal Map node feeding ``socket`` directly, or None."""
    if socket is None or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    return node if node.type == "NORMAL_MAP" and node.space == "TANGENT" else None


def find_normal_map(obj):
    """(normal map image, UV map name) used by ``obj``'s active material, or (None, None)."""
    material = obj.active_material
    if material is None or material.node_tree is None:
        return None, None
    group = group_node(material)
    candidates = [_normal_map_node(group.inputs.get("Normal"))] if group is not None else []
    # Older skin layouts and plain materials: the detailed map first, not the softened copies.
    ordered = sorted(material.node_tree.nodes, key=lambda n: n.name != "Skin Normal Map")
    candidates += [n for n in ordered if not n.name.startswith(SOFTENED_PREFIX)
                   and n.type == "NORMAL_MAP" and n.space == "TANGENT"]
    for node in candidates:
        if node is None:
            continue
        image = linked_image(node.inputs["Color"], depth=1)
        if image is not None:
            uv_name = node.uv_map or (obj.data.uv_layers.active.name if obj.data.uv_layers.active else None)
            return image, uv_name
    return None, None


def find_textures(material):
    """(albedo image, normal map image) already used by ``material``; either may be None."""
    if material is None or material.node_tree is None:
        return None, None
    tree = material.node_tree
    group = group_node(material)
    if group is not None:
        normal = _normal_map_node(group.inputs.get("Normal"))
        albedo = group.inputs.get("Albedo")
        return (linked_image(albedo) if albedo is not None else None,
                linked_image(normal.inputs["Color"], depth=1) if normal is not None else None)
    if is_skin(material):  # the layout before the material group
        albedo = tree.nodes.get("Skin Albedo")
        normal = tree.nodes.get("Skin Normal Texture")
        return (albedo.image if albedo is not None and albedo.type == "TEX_IMAGE" else None,
                normal.image if normal is not None else None)
    albedo = normal = None
    for node in tree.nodes:
        if node.type != "BSDF_PRINCIPLED":
            continue
        albedo = albedo or linked_image(node.inputs["Base Color"], depth=2)
        normal_map = _normal_map_node(node.inputs["Normal"])
        if normal is None and normal_map is not None:
            normal = linked_image(normal_map.inputs["Color"], depth=1)
    return albedo, normal


def find_albedo_color(material):
    """The constant base colour of ``material``'s Principled BSDF (or the skin material's), else None."""
    if material is None or material.node_tree is None:
        return None
    group = group_node(material)
    if group is not None:
        albedo = group.inputs.get("Albedo")
        return None if albedo is None or albedo.is_linked else tuple(albedo.default_value)
    if is_skin(material):
        node = material.node_tree.nodes.get("Skin Albedo")
        return tuple(node.outputs[0].default_value) if node is not None and node.type == "RGB" else None
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED" and not node.inputs["Base Color"].is_linked:
            return tuple(node.inputs["Base Color"].default_value)
    return None


def find_specular_map(material):
    """An image feeding the Principled BSDF's specular level (or the skin group's specular inputs)."""
    if material is None or material.node_tree is None:
        return None
    group = group_node(material)
    if group is not None:
        found = [linked_image(group.inputs[name]) for name in ("Shininess Map", "Specular Map") if name in group.inputs]
        return next((image for image in found if image is not None), None)
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            for name in ("Specular IOR Level", "Specular"):
                if name in node.inputs:
                    found = linked_image(node.inputs[name], depth=2)
                    if found is not None:
                        return found
    if is_skin(material):
        node = material.node_tree.nodes.get("Skin Specular Map")
        return node.image if node is not None else None
    return None


#: image pointer -> (what the answer was computed from, the answer): every sync plans every skin
#: material, and reading a 4K map's pixels each time would stall the UI.
_ALPHA_CACHE: dict = {}


def has_meaningful_alpha(image) -> bool:
    """Whether ``image`` carries an alpha channel that is not constant 1 (the paper's specular map
    keeps its shininess there; an opaque texture's alpha is 1 and would give exponent 5120)."""
    if image is None or image.channels < 4:
        return False
    width, height = image.size
    if width == 0 or height == 0:
        return False
    state = (image.name, width, height, image.filepath_raw, image.packed_file is not None, image.is_dirty)
    cached = _ALPHA_CACHE.get(image.as_pointer())
    if cached is not None and cached[0] == state and not image.is_dirty:
        return cached[1]
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    answer = bool(np.any(pixels[3::4] < 0.999))
    _ALPHA_CACHE[image.as_pointer()] = (state, answer)
    return answer


# -- whether an object and its materials can take the skin material -------------------------------------------------------------------------------------------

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
    for datablock, what in ((obj, "object"), (mesh, "mesh")):
        if datablock.library is not None:
            raise SkinShadingError(f"the {what} '{datablock.name}' is linked from {datablock.library.filepath}: "
                                   "make it local (Object > Relations > Make Local) to give it a skin material")


def _check_editable(material):
    if material is None:
        return
    if material.library is not None:
        raise SkinShadingError(
            f"the material '{material.name}' is linked from {material.library.filepath}: make it local "
            "(Object > Relations > Make Local > Materials) and apply again; a linked material cannot be changed")
    if getattr(material, "override_library", None) is not None:
        raise SkinShadingError(
            f"the material '{material.name}' is a library override: make it local (Object > Library Override > "
            "Make Local) and apply again; the skin material rebuilds nodes that an override cannot keep")


def _looks_like_skin(material) -> bool:
    """A skin material already, or a Principled BSDF with subsurface scattering (how skin is usually set up)."""
    if material is None or material.node_tree is None:
        return False
    if is_skin(material):
        return True
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            weight = node.inputs.get("Subsurface Weight") or node.inputs.get("Subsurface")
            if weight is not None and (weight.is_linked or weight.default_value > 0):
                return True
    return False


def skin_slots(obj, slots="SKIN") -> list[int]:
    """The material slots to give the skin: "SKIN" (every slot whose material is skin-like, else the
    active one), "ACTIVE", "ALL", or a list of slot indices."""
    count = len(obj.material_slots)
    if count == 0:
        return [0]
    if slots == "ACTIVE":
        return [obj.active_material_index]
    if slots == "ALL":
        return list(range(count))
    if slots == "SKIN":
        found = [i for i, slot in enumerate(obj.material_slots) if _looks_like_skin(slot.material)]
        return found or [obj.active_material_index]
    try:
        chosen = sorted({int(i) for i in slots})
    except (TypeError, ValueError) as ex:
        raise SkinShadingError(f"slots must be 'SKIN', 'ACTIVE', 'ALL' or slot indices, got {slots!r}") from ex
    bad = [i for i in chosen if not 0 <= i < count]
    if bad or not chosen:
        raise SkinShadingError(f"'{obj.name}' has material slots 0-{count - 1}, not {bad or chosen}")
    return chosen


def _normal_map_colour_space(image) -> str | None:
    """A normal map must be read as Non-Color data.  Changing an image's colour space makes Blender
    reload it, which is safe for an unmodified file but would wipe a generated or painted one: those
    are left as they are, with a note."""
    if image.colorspace_settings.is_data:
        return None
    if image.source in ("FILE", "TILED") and not image.is_dirty and image.packed_file is None:
        image.colorspace_settings.is_data = True
        return f"the normal map '{image.name}' was read as colour: its Color Space is now Non-Color"
    return (f"the normal map '{image.name}' is read as colour, not Non-Color data, so its normals are off; "
            "set its Color Space to Non-Color (its pixels are unsaved, so it was not changed here)")
