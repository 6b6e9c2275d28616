"""The Skin Shading panel in the material properties: the active material's skin."""

import json
import math

import bpy

from ..blender import surface
from ..blender.options import read as read_options
from .props import FORCEABLE, forced_lights

#: The group inputs shown as live controls, by model (values only: changing one never rebuilds).  Each
#: changes that model's render (``tests/test_material.py``): the wrap look keeps the paper's Blinn-Phong, so
#: its Specular Roughness reaches Cycles only, and Lobe Split (the physical lobes) nothing: not shown there.
LIVE = {
    "PRE_INTEGRATED": ("Scatter Scale", "Curvature", "Red Softening", "Green Softening", "Blue Softening",
                       "Penumbra Width", "Specular Intensity", "Specular Roughness", "Lobe Split", "Ambient Color",
                       "Ambient Amount"),
    "WRAP": ("Wrap", "Scatter Width", "Scatter Color", "Specular Intensity", "Specular Roughness",
             "Ambient Color", "Ambient Amount"),
}


class SKIN_SHADING_PT_material(bpy.types.Panel):
    bl_label = "Skin Shading"
    bl_idname = "SKIN_SHADING_PT_material"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "material"

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.active_object.type == "MESH"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        obj = context.active_object
        material = obj.active_material
        if surface.is_skin(material):
            _draw_skin(layout, context, material)
        else:
            _draw_new(layout, context)
        _draw_bake(layout, context, obj, material)


def _draw_new(layout, context):
    """A material that is not skin yet: the scene's defaults, and Apply."""
    settings = context.scene.skin_shading
    layout.label(text="New skin materials start from these defaults:", icon="INFO")
    layout.prop(settings, "model")
    if settings.model == "AUTO":
        layout.prop(settings, "lod_pixels")
    layout.prop(settings, "specular")
    layout.prop(settings, "profile")
    if settings.profile == "CUSTOM":
        layout.prop(settings, "custom_radius_mm")
    layout.prop(settings, "max_scattered_lights")
    if settings.model != "WRAP":
        layout.prop(settings, "lut_size")
        layout.prop(settings, "lut_model")
        layout.prop(settings, "lut_sampling")
    op = layout.operator("skin_shading.apply_material", icon="MATERIAL")
    op.model = settings.model


def _draw_skin(layout, context, material):
    settings = material.skin_shading
    model = material.get(surface.MODEL_KEY, "PRE_INTEGRATED")
    layout.prop(settings, "model")
    if settings.model == "AUTO":
        layout.prop(settings, "lod_pixels")
        layout.prop(settings, "lod_during_animation")
    group = surface.group_node(material)
    if group is None:
        layout.label(text="This skin material is from an older version", icon="ERROR")
        layout.operator("skin_shading.apply_material", text="Update Skin Material", icon="FILE_REFRESH")
        return
    # Live controls: values of the group node (no rebuild, no shader recompile).
    box = layout.box()
    box.label(text="Look", icon="SHADING_RENDERED")
    for name in LIVE["PRE_INTEGRATED" if model == "PRE_INTEGRATED" else "WRAP"]:
        socket = group.inputs[name]
        row = box.row()
        if socket.is_linked:
            row.label(text=f"{name}: from {socket.links[0].from_node.name}")
        else:
            row.prop(socket, "default_value", text=name)
    record = surface.baked_record(context.active_object) or {}
    scale = group.inputs["Scatter Scale"].default_value
    if record.get("normal_images") and abs(record.get("scatter_scale", 1.0) - scale) > 0.05 * scale:
        box.label(text=f"Softened normals were baked at scale {record.get('scatter_scale', 1.0):g}: bake again",
                  icon="ERROR")
    box = layout.box()
    box.label(text="Model", icon="MATERIAL")
    box.prop(settings, "profile")
    if settings.profile == "CUSTOM":
        box.prop(settings, "custom_radius_mm")
    box.prop(settings, "specular")
    uses_lut = settings.model != "WRAP"  # Automatic uses the LUT whenever the object is large on screen
    column = box.column()
    column.enabled = uses_lut
    column.prop(settings, "lut_size")
    column.prop(settings, "lut_model")
    column.prop(settings, "lut_sampling")
    box.prop_search(settings, "light", bpy.data, "objects")
    if settings.light:
        box.label(text="The other lights light the skin without scattering", icon="INFO")
    column = box.column()
    column.enabled = not settings.light
    column.prop(settings, "max_scattered_lights")
    column.prop_search(settings, "light_force_pick", bpy.data, "objects")
    row = column.row()
    row.enabled = bool(settings.light_force_pick)
    row.prop(settings, "light_force")
    for name, on in sorted(forced_lights(material).items()):
        column.label(text=f"{name}: {'always' if on else 'never'} scattered", icon="LIGHT")
    forced = layout.box()
    forced.label(text="Effects", icon="MODIFIER")
    for name in FORCEABLE:
        forced.prop(settings, f"force_{name}")
    from ..blender.sync import ERRORS

    if material.name in ERRORS:
        layout.label(text=ERRORS[material.name], icon="ERROR")
    box = layout.box()
    box.label(text=f"Skin material: {model.replace('_', ' ').title()}, rendered "
                   f"{material.surface_render_method.title()}", icon="CHECKMARK")
    box.label(text="What is simulated and why:")
    for line in json.loads(material.get("skin_shading_plan", "[]")):
        box.label(text=line, icon="CHECKBOX_HLT" if line.startswith("on") else "CHECKBOX_DEHLT")
    _draw_hard_lights(box, context, material)
    row = box.row()
    row.operator("skin_shading.apply_material", text="Apply Again", icon="FILE_REFRESH").model = settings.model
    row.operator("skin_shading.sync_lights", icon="LIGHT")
    box.operator("skin_shading.add_aovs", icon="RENDERLAYERS")
    options = read_options(material)
    if options is not None and options.lut_path:
        box.label(text=f"LUT file: {options.lut_path}", icon="IMAGE_DATA")


def _draw_hard_lights(box, context, material):
    """For shadow-casting lights too hard for shadow edges to scatter: the size that would let them, and
    Soften Light for Skin (the plan only says so; it never changes a light)."""
    from ..blender import lights
    from ..core.effects import SOFT_SHADOW_RAYS

    obj = context.active_object
    rays = int(getattr(context.scene.eevee, "shadow_ray_count", 1))
    hard = []
    for light in lights.lights_reaching(context.scene, obj):
        if not lights.casts_shadow(light):
            continue
        now, needed = lights.soft_size(light, obj, material)
        if now < 0.99 * needed:
            hard.append((light, needed))
    for light, needed in hard[:3]:
        what = "angle" if light.data.type == "SUN" else ("side" if light.data.type == "AREA" else "radius")
        value = f"{math.degrees(needed):.3g}°" if light.data.type == "SUN" else f"{needed:.3g}"
        row = box.row()
        row.label(text=f"{light.name}: {what} {value} would let shadow edges scatter", icon="LIGHT")
        row.operator("skin_shading.soften_light", text="Soften").light = light.name
    if rays < SOFT_SHADOW_RAYS:
        box.label(text=f"The scene traces {rays} shadow ray a sample: {SOFT_SHADOW_RAYS}+ let edges scatter "
                       "(Soften's Shadow Rays, or Render > Shadows > Rays)", icon="INFO")


def _draw_bake(layout, context, obj, material):
    from ..blender.surface import MM_PER_UNIT_KEY, scene_mm_per_unit

    settings = context.scene.skin_shading
    box = layout.box()
    box.label(text="Bake", icon="RENDER_STILL")
    if MM_PER_UNIT_KEY in obj:
        box.prop(obj, f'["{MM_PER_UNIT_KEY}"]', text="mm per Unit (object)")
    else:
        row = box.row()
        row.label(text=f"{scene_mm_per_unit(context.scene):g} mm per unit (scene units)", icon="INFO")
        row.operator("skin_shading.set_mm_per_unit", text="Override")
    box.prop(settings, "bake_size")
    row = box.row()
    row.prop(settings, "bake_curvature")
    row.prop(settings, "bake_normals")
    row.prop(settings, "bake_thickness")
    box.prop(settings, "bake_smoothing_mm")
    box.prop(settings, "bake_curvature_measure")
    box.prop(settings, "bake_pose")
    box.prop(settings, "normal_convention")
    box.operator("skin_shading.bake", icon="RENDER_STILL")


CLASSES = (SKIN_SHADING_PT_material,)
