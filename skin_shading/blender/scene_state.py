"""What the skin material and its plan read off the scene: whether the world lights it (and whether it is
one constant colour), the object's size on screen, the surfaces that reflect it, the render passes asked
for, whether an animation plays or renders.  The lights that reach the object are ``lights.py``'s, the
far side of thin parts against the camera ``transmission.py``'s.

``plan.describe_scene`` turns these into the effects plan's ``SceneDescription``; the material's builder
(``material.py``) reads the world's Background and adds the AOVs from here.  Nothing here changes the
file but ``add_aovs``.
"""

from __future__ import annotations

import math

import bpy

from .surface import is_skin

#: The AOVs the material writes (View Layer > Shader AOV), for compositing.
AOVS = ("skin_diffuse", "skin_specular")
#: Set by ``sync``'s render handlers while an animation renders (the level of detail then holds).
ANIMATION_RENDER = {"running": False}


def world_lights_the_scene(scene) -> bool:
    """Whether the world adds light: a non-black, non-zero Background (or any texture feeding it)."""
    world = scene.world
    if world is None:
        return False
    tree = world.node_tree if (bpy.app.version >= (5, 0, 0) or world.use_nodes) else None
    if tree is None:
        return max(world.color) > 0
    for node in tree.nodes:
        if node.type == "BACKGROUND":
            color, strength = node.inputs["Color"], node.inputs["Strength"]
            if strength.is_linked or color.is_linked:
                return True
            if strength.default_value > 0 and max(color.default_value[:3]) > 0:
                return True
    return False


def world_background(scene):
    """The name of the world's Background node when the world is one constant colour (its Color and
    Strength unlinked, feeding the World Output), else None (a texture or a node tree, no world, or 4.2's
    world without nodes): the material then reflects the world through its own nodes, driven from it."""
    world = scene.world
    tree = world.node_tree if world is not None and (bpy.app.version >= (5, 0, 0) or world.use_nodes) else None
    if tree is None:
        return None
    outputs = [n for n in tree.nodes if n.type == "OUTPUT_WORLD" and n.inputs["Surface"].is_linked]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None:
        return None
    source = output.inputs["Surface"].links[0].from_node
    if source.type != "BACKGROUND" or source.inputs["Color"].is_linked or source.inputs["Strength"].is_linked:
        return None
    return source.name


def projected_pixels(obj, scene):
    """The object's diameter on screen in pixels from the active camera (None without a camera)."""
    camera = scene.camera
    if camera is None or camera.type != "CAMERA":
        return None
    from mathutils import Vector

    corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
    centre = sum(corners, Vector()) / 8.0
    radius = max((c - centre).length for c in corners)
    render = scene.render
    width = render.resolution_x * render.resolution_percentage / 100.0
    height = render.resolution_y * render.resolution_percentage / 100.0
    data = camera.data
    if data.type == "ORTHO":
        return 2.0 * radius / max(data.ortho_scale, 1e-9) * max(width, height)
    to_object = camera.matrix_world.inverted() @ centre
    depth = -to_object.z  # cameras look along -Z
    if depth <= radius:
        return float(max(width, height))  # the camera is inside or right at the object: full detail
    fov = max(data.angle_x, data.angle_y) if hasattr(data, "angle_y") else data.angle
    return 2.0 * radius / (2.0 * depth * math.tan(fov / 2.0)) * max(width, height)


def _reflects(material) -> bool:
    """Whether a material reflects or refracts sharply enough for EEVEE's ray tracing to show the skin in it."""
    if material is None or material.node_tree is None or is_skin(material):
        return False
    for node in material.node_tree.nodes:
        inputs = node.inputs
        if node.type in ("BSDF_GLASS", "BSDF_REFRACTION"):
            return True
        if node.type in ("BSDF_GLOSSY", "BSDF_ANISOTROPIC") and "Roughness" in inputs:
            if inputs["Roughness"].is_linked or inputs["Roughness"].default_value <= 0.3:
                return True
        if node.type == "BSDF_PRINCIPLED":
            transmission = inputs.get("Transmission Weight") or inputs.get("Transmission")
            if transmission is not None and (transmission.is_linked or transmission.default_value > 0):
                return True
            rough = inputs["Roughness"]
            if rough.is_linked or rough.default_value <= 0.3:
                return True
    return False


def reflective_surfaces(scene, obj) -> tuple:
    """Names of visible objects (other than ``obj``) whose surfaces reflect or refract sharply."""
    found = []
    for other in scene.objects:
        if other is obj or other.type != "MESH" or other.hide_render or not other.visible_get():
            continue
        if any(_reflects(slot.material) for slot in other.material_slots):
            found.append(other.name)
    return tuple(sorted(found))


def requested_passes(scene) -> tuple:
    """The render passes of the view layers that a Blended skin would not write."""
    wanted = []
    for layer in scene.view_layers:
        if not layer.use:
            continue
        wanted += [f"the AOV {aov.name}" for aov in layer.aovs if aov.name in AOVS]
        if getattr(layer, "use_pass_normal", False):
            wanted.append("the Normal pass")
    return tuple(dict.fromkeys(wanted))


def add_aovs(view_layer) -> list[str]:
    """Add the skin's Shader AOVs (``AOVS``) to ``view_layer`` (View Layer > Shader AOV); returns those
    added.  With them, the plan renders the skin Dithered, since Blended surfaces write no passes."""
    added = []
    for name in AOVS:
        if name not in [aov.name for aov in view_layer.aovs]:
            aov = view_layer.aovs.add()
            aov.name = name
            aov.type = "COLOR"
            added.append(name)
    return added


def animation_running() -> bool:
    """Playback in the UI, or an animation render (set by ``sync``'s handlers)."""
    screen = getattr(bpy.context, "screen", None)
    return bool(ANIMATION_RENDER["running"] or (screen is not None and screen.is_animation_playing))

