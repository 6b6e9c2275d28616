"""Operators: thin wrappers around the functions scripts call."""

import bpy

from ..errors import SkinShadingError


class SKIN_SHADING_OT_apply_material(bpy.types.Operator):
    """Give the active object a skin material (its albedo and normal textures are kept)"""

    bl_idname = "skin_shading.apply_material"
    bl_label = "Apply Skin Material"
    bl_options = {"REGISTER", "UNDO"}

    model: bpy.props.EnumProperty(
        name="Model",
        items=[
            ("PRE_INTEGRATED", "Pre-Integrated", "Pre-integrated diffusion LUT (Algorithm 2)"),
            ("WRAP", "Wrap Lighting", "Wrap lighting (Algorithm 1)"),
        ],
        default="PRE_INTEGRATED",
    )

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None:
            cls.poll_message_set("No active object: select a mesh")
            return False
        if obj.type != "MESH":
            cls.poll_message_set(f"'{obj.name}' is not a mesh")
            return False
        return True

    def invoke(self, context, event):
        self.model = context.scene.skin_shading.model
        return self.execute(context)

    def execute(self, context):
        from ..blender.material import apply_skin_material

        settings = context.scene.skin_shading
        try:
            result = apply_skin_material(
                context.active_object,
                self.model,
                scene=context.scene,
                light=settings.light,
                lut_size=settings.lut_size,
                lut_model=settings.lut_model,
                curvature_per_mm=settings.curvature_per_mm,
            )
        except SkinShadingError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        for note in result.notes:
            self.report({"WARNING"}, note)
        self.report({"INFO"}, f"'{result.material.name}' uses {result.group.name}")
        return {"FINISHED"}


CLASSES = (SKIN_SHADING_OT_apply_material,)
