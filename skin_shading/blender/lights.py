"""The scene's lights in a material's node tree: which reach an object, and the drivers.

Drivers read the light object's world matrix (column 2 is its +Z axis, column 3 its
location), its colour, power, cone and render visibility.  They are AVERAGE drivers or
simple expressions, which Blender evaluates without Python, so they work with auto-run
scripts disabled.
"""

from __future__ import annotations

import math


def _single_prop(driver, name, id_type, target, data_path):
    var = driver.variables.new()
    var.name = name
    var.type = "SINGLE_PROP"
    var.targets[0].id_type = id_type
    var.targets[0].id = target
    var.targets[0].data_path = data_path


def remove_drivers(node_tree) -> None:
    """Remove the drivers of a material's node tree (before its nodes are rebuilt)."""
    anim = node_tree.animation_data
    if anim is None:
        return
    for fcurve in list(anim.drivers):
        anim.drivers.remove(fcurve)


#: Per light type, the constant that turns colour x power into the radiance a white Lambertian
#: surface facing the light reflects (measured against EEVEE, see node_groups/skin_light.py).
RADIANCE_CONSTANT = {
    "SUN": 1.0 / math.pi,
    "POINT": 1.0 / (4.0 * math.pi**2),
    "SPOT": 1.0 / (4.0 * math.pi**2),
    "AREA": 1.0 / math.pi**2,
}


def _reaches(light_object, obj) -> bool:
    """Light linking (Blender 4.3+): is ``obj`` a receiver of ``light_object``?"""
    linking = getattr(light_object, "light_linking", None)
    collection = getattr(linking, "receiver_collection", None) if linking is not None else None
    if collection is None:
        return True
    if obj.name not in collection.all_objects:
        # Objects outside an exclusive receiver collection receive nothing from the light.
        return False
    entry = collection.collection_objects.get(obj.name)
    state = getattr(getattr(entry, "light_linking", None), "link_state", "INCLUDE") if entry is not None else "INCLUDE"
    return state != "EXCLUDE"


def lights_reaching(scene, obj) -> list:
    """Visible lights with power that reach ``obj`` (light linking respected), by name."""
    found = []
    for ob in scene.objects:
        if ob.type != "LIGHT" or ob.hide_render or not ob.visible_get():
            continue
        if ob.data.energy <= 0 or ob.data.type not in RADIANCE_CONSTANT:
            continue
        if _reaches(ob, obj):
            found.append(ob)
    return sorted(found, key=lambda ob: ob.name)


def casts_shadow(light_object) -> bool:
    return bool(getattr(light_object.data, "use_shadow", True))


def _driver(socket, index, expression, variables):
    if index is None:
        socket.driver_remove("default_value")
        driver = socket.driver_add("default_value").driver
    else:
        socket.driver_remove("default_value", index)
        driver = socket.driver_add("default_value", index).driver
    if expression is None:
        driver.type = "AVERAGE"
    else:
        driver.type = "SCRIPTED"
        driver.expression = expression  # simple expressions: evaluated without Python
    for name, id_type, target, path in variables:
        _single_prop(driver, name, id_type, target, path)


def drive_light_group(node, light_object) -> None:
    """Drive a ``Skin Light`` group node's inputs from ``light_object``."""
    data = light_object.data
    k = RADIANCE_CONSTANT[data.type]
    for i in range(3):
        _driver(node.inputs["Light Color"], i, f"color * energy * {k!r} * (1 - hide)",
                [("color", "LIGHT", data, f"color[{i}]"), ("energy", "LIGHT", data, "energy"),
                 ("hide", "OBJECT", light_object, "hide_render")])
        if "Light Axis" in node.inputs:
            _driver(node.inputs["Light Axis"], i, None, [("axis", "OBJECT", light_object, f"matrix_world[2][{i}]")])
        if "Light Location" in node.inputs:
            _driver(node.inputs["Light Location"], i, None,
                    [("location", "OBJECT", light_object, f"matrix_world[3][{i}]")])
    if "Spot Cos Half Angle" in node.inputs:
        _driver(node.inputs["Spot Cos Half Angle"], None, "cos(size / 2)", [("size", "LIGHT", data, "spot_size")])
        _driver(node.inputs["Spot Blend Width"], None, "(1 - cos(size / 2)) * blend",
                [("size", "LIGHT", data, "spot_size"), ("blend", "LIGHT", data, "spot_blend")])
