"""Bring a scene light into a material's node tree with drivers.

Drivers read the light object's world matrix (column 2 is its +Z axis, the
direction towards a sun) and its colour and strength.  They are AVERAGE
drivers or simple expressions, which Blender evaluates without Python, so
they work with auto-run scripts disabled.
"""

from __future__ import annotations


def pick_light(scene, preferred=None):
    """The light that drives the skin: ``preferred`` if given, else the first visible sun, else any light."""
    if preferred is not None:
        return preferred
    lights = [ob for ob in scene.objects if ob.type == "LIGHT" and ob.visible_get()]
    suns = [ob for ob in lights if ob.data.type == "SUN"]
    return (suns or lights or [None])[0]


def _single_prop(driver, name, id_type, target, data_path):
    var = driver.variables.new()
    var.name = name
    var.type = "SINGLE_PROP"
    var.targets[0].id_type = id_type
    var.targets[0].id = target
    var.targets[0].data_path = data_path


def drive_direction_inputs(combine_xyz, light_object) -> None:
    """Drive a Combine XYZ node's X, Y, Z with the light's +Z axis in world space (towards a sun)."""
    for i, axis in enumerate("XYZ"):
        socket = combine_xyz.inputs[axis]
        socket.driver_remove("default_value")
        driver = socket.driver_add("default_value").driver
        driver.type = "AVERAGE"
        _single_prop(driver, "axis", "OBJECT", light_object, f"matrix_world[2][{i}]")


def drive_color(socket, light_object) -> None:
    """Drive an RGBA socket with the light's colour times its strength (alpha stays 1)."""
    for i in range(3):
        socket.driver_remove("default_value", i)
        fcurve = socket.driver_add("default_value", i)
        driver = fcurve.driver
        driver.type = "SCRIPTED"
        driver.expression = "color * energy"  # a simple expression: no Python needed
        _single_prop(driver, "color", "LIGHT", light_object.data, f"color[{i}]")
        _single_prop(driver, "energy", "LIGHT", light_object.data, "energy")


def remove_drivers(node_tree) -> None:
    """Remove the drivers of a material's node tree (before its nodes are rebuilt)."""
    anim = node_tree.animation_data
    if anim is None:
        return
    for fcurve in list(anim.drivers):
        anim.drivers.remove(fcurve)
