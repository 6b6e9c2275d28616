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


def eevee_links_lights() -> bool:
    """EEVEE honours light linking from Blender 4.3 (4.2's EEVEE lights every object with every light)."""
    import bpy

    return bpy.app.version >= (4, 3, 0)


def _reaches(light_object, obj) -> bool:
    """Light linking: is ``obj`` a receiver of ``light_object``, as EEVEE renders it?"""
    if not eevee_links_lights():
        return True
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


def renders(scene, ob, view_layer=None) -> bool:
    """Does ``ob`` take part in a final render of ``scene``'s view layer?  Its own and its collections'
    Disable in Renders, and collections excluded from the view layer; the viewport's eye and monitor
    icons do not count (a render shows those objects)."""
    view_layer = view_layer or scene.view_layers[0]
    if ob.hide_render or ob.name not in view_layer.objects:
        return False
    return not any(ob.name in c.all_objects for c in scene.collection.children_recursive if c.hide_render)


def lights_reaching(scene, obj, view_layer=None) -> list:
    """The lights a final render of ``scene`` lights ``obj`` with (power > 0, light linking as EEVEE
    honours it), by name: the same set EEVEE's own lighting of the material holds."""
    import bpy

    if view_layer is None:
        view_layer = bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]
    found = []
    for ob in scene.objects:
        if ob.type != "LIGHT" or not renders(scene, ob, view_layer):
            continue
        if ob.data.energy <= 0 or ob.data.type not in RADIANCE_CONSTANT:
            continue
        if _reaches(ob, obj):
            found.append(ob)
    return sorted(found, key=lambda ob: ob.name)


def hidden_in_viewport(scene_lights) -> list[str]:
    """Names of lights that render but are hidden in the viewport (which then lacks their light)."""
    return [ob.name for ob in scene_lights if ob.hide_viewport or ob.hide_get()]


def casts_shadow(light_object) -> bool:
    return bool(getattr(light_object.data, "use_shadow", True))


def bounding_sphere(obj):
    """(centre, radius) of ``obj``'s world-space bounding box, as a sphere through its corners."""
    from mathutils import Vector

    corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
    centre = sum(corners, Vector()) / 8.0
    return centre, max((c - centre).length for c in corners)


def irradiance_at(light_object, obj, sphere=None) -> float:
    """``light_object``'s irradiance at ``obj`` (``core.effects.irradiance_estimate``: on a surface facing
    the light at the object's centre, at least its bounding sphere's radius away, x the colour's luminance
    x Influence > Diffuse): what ranks the lights for the scattering."""
    from ..core.effects import irradiance_estimate

    centre, radius = sphere if sphere is not None else bounding_sphere(obj)
    data = light_object.data
    matrix = light_object.matrix_world
    return irradiance_estimate(
        data.type, data.energy, tuple(data.color), float(getattr(data, "diffuse_factor", 1.0)),
        light_position=tuple(matrix.translation), light_axis=tuple(matrix.col[2][:3]),
        spot_size=float(getattr(data, "spot_size", 0.785398)), spot_blend=float(getattr(data, "spot_blend", 0.15)),
        centre=tuple(centre), radius=radius)


def _light_size(data) -> float:
    """The size ``core.effects.soft_light_size`` speaks of: a sun's angle, a point's or spot's radius, an
    area's side (a rectangle's or ellipse's smaller one, which bounds the penumbra across it)."""
    if data.type == "SUN":
        return float(data.angle)
    if data.type == "AREA":
        return float(min(data.size, data.size_y) if data.shape in ("RECTANGLE", "ELLIPSE") else data.size)
    return float(data.shadow_soft_size)


def soft_size(light_object, obj=None, material=None) -> tuple[float, float]:
    """(its size now, the size whose penumbra on ``obj`` is as wide as the red scattering): the red width of
    ``material``'s profile at its Scatter Scale (d'Eon skin at scale 1 without a skin material), the light's
    distance to ``obj``'s centre (Blender units; a sun needs no object)."""
    from ..core.effects import red_scatter_width_mm, soft_light_size
    from ..core.profile import DEON_SKIN
    from . import options as skin_options
    from .surface import group_node, is_skin

    profile, scale = DEON_SKIN, 1.0
    if is_skin(material):
        stored = skin_options.read(material)
        profile = skin_options.profile_for(stored) if stored is not None else DEON_SKIN
        group = group_node(material)
        if group is not None and "Scatter Scale" in group.inputs:
            scale = float(group.inputs["Scatter Scale"].default_value)
    width = red_scatter_width_mm(profile.per_axis_sigma_mm()[0] * scale)
    data = light_object.data
    distance = 0.0
    if data.type != "SUN":
        if obj is None:
            raise ValueError(f"a {data.type.lower()} light's size depends on its distance: "
                             "give the skin object")
        distance = (light_object.matrix_world.translation - bounding_sphere(obj)[0]).length
    return _light_size(data), soft_light_size(data.type, distance, width)


def set_light_size(light_object, size: float) -> None:
    """Give ``light_object`` the size ``_light_size`` reads (an area rectangle keeps its aspect)."""
    data = light_object.data
    if data.type == "SUN":
        data.angle = size
    elif data.type == "AREA":
        if data.shape in ("RECTANGLE", "ELLIPSE"):
            smaller = min(data.size, data.size_y)
            factor = size / smaller if smaller > 0 else None
            data.size, data.size_y = (data.size * factor, data.size_y * factor) if factor else (size, size)
        else:
            data.size = size
    else:
        data.shadow_soft_size = size
