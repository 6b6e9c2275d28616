"""The Skin Shading panel in the material properties."""

import json

import bpy

from ..blender.bake import MM_PER_UNIT_KEY, scene_mm_per_unit
from .props import FORCEABLE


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
        settings = context.scene.skin_shading
        layout.use_property_split = True
        layout.prop(settings, "model")
        if settings.model == "AUTO":
            layout.prop(settings, "lod_pixels")
        layout.prop(settings, "light")
        column = layout.column()
        column.enabled = settings.model == "PRE_INTEGRATED"
        column.prop(settings, "curvature_per_mm")
        column.prop(settings, "lut_size")
        column.prop(settings, "lut_model")
        layout.prop(settings, "keep_render_passes")
        op = layout.operator("skin_shading.apply_material", icon="MATERIAL")
        op.model = settings.model
        obj = context.active_object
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
        box.prop(settings, "bake_smoothing")
        box.prop(settings, "normal_convention")
        box.operator("skin_shading.bake", icon="RENDER_STILL")
        material = obj.active_material
        forced = layout.box()
        forced.label(text="Effects", icon="MODIFIER")
        for name in FORCEABLE:
            forced.prop(settings, f"force_{name}")
        if material is not None and material.get("skin_shading_model"):
            box = layout.box()
            box.label(text=f"Skin material: {material['skin_shading_model'].replace('_', ' ').title()}",
                      icon="CHECKMARK")
            box.label(text="What is simulated and why:")
            for line in json.loads(material.get("skin_shading_plan", "[]")):
                box.label(text=line, icon="CHECKBOX_HLT" if line.startswith("on") else "CHECKBOX_DEHLT")
            box.operator("skin_shading.sync_lights", icon="LIGHT")


CLASSES = (SKIN_SHADING_PT_material,)
