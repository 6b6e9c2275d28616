"""The scene's lights for a skin material: which reach an object, and their radiance constants.

The drivers that bring each light into the material (its world matrix, colour, power, cone and
render visibility, as AVERAGE drivers or simple expressions that Blender evaluates without Python)
are recorded with the material itself, in node_groups/skin_material.py.
"""

from __future__ import annotations

from .nodes import definition

#: Per light type, the constant that turns colour x power into the radiance a white Lambertian
#: surface facing the light reflects (measured against EEVEE, see node_groups/skin_light.py); the
#: material's definition holds it, for its drivers.
RADIANCE_CONSTANT = dict(definition("MATERIAL")["RADIANCE_CONSTANT"])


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
