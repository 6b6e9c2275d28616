"""Operators: thin wrappers around the functions scripts call."""

import bpy

from ..errors import SkinShadingError
from .props import MODEL_ITEMS


class SKIN_SHADING_OT_apply_material(bpy.types.Operator):
    """Give the active object a skin material (its albedo and normal textures are kept)"""

    bl_idname = "skin_shading.apply_material"
    bl_label = "Apply Skin Material"
    bl_options = {"REGISTER", "UNDO"}

    model: bpy.props.EnumProperty(
        name="Model",
        items=MODEL_ITEMS,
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
        from ..blender.surface import is_skin

        material = context.active_object.active_material
        self.model = material.skin_shading.model if is_skin(material) else context.scene.skin_shading.model
        return self.execute(context)

    def execute(self, context):
        from ..blender.material import apply_skin_material

        # Every other setting: the material's own (applied again) or the scene's defaults (a new one).
        try:
            result = apply_skin_material(context.active_object, self.model, scene=context.scene)
        except SkinShadingError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        for note in result.notes:
            self.report({"WARNING"}, note)
        names = ", ".join(f"'{m.name}'" for m in result.materials)
        self.report({"INFO"}, f"{names} {'uses' if len(result.materials) == 1 else 'use'} {result.group.name}")
        return {"FINISHED"}




class SKIN_SHADING_OT_bake(bpy.types.Operator):
    """Bake curvature and per-channel softened normal maps for the skin material (Esc cancels)"""

    bl_idname = "skin_shading.bake"
    bl_label = "Bake Skin Maps"
    bl_options = {"REGISTER", "UNDO"}

    _timer = None
    _steps = None

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            cls.poll_message_set("Select a mesh object to bake")
            return False
        return True

    def _settings(self, context):
        from ..blender.bake import bake_settings_for

        settings = context.scene.skin_shading
        maps = tuple(m for m, on in (("curvature", settings.bake_curvature), ("normals", settings.bake_normals),
                                     ("thickness", settings.bake_thickness)) if on)
        return bake_settings_for(context.active_object, size=settings.bake_size, maps=maps or ("curvature",),
                                 smoothing_mm=settings.bake_smoothing_mm,
                                 curvature_measure=settings.bake_curvature_measure,
                                 normal_convention=settings.normal_convention, pose=settings.bake_pose)

    def execute(self, context):
        """Run to the end without a progress bar (scripts, redo)."""
        from ..blender.bake import bake

        try:
            result = bake(context.active_object, self._settings(context), context.scene)
        except SkinShadingError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        return self._finish(context, result)

    def invoke(self, context, event):
        from ..blender.bake import bake_steps

        self._steps = bake_steps(context.active_object, self._settings(context), context.scene)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()

    def modal(self, context, event):
        if event.type == "ESC":
            self._steps.close()  # nothing in the file has changed before the last steps
            self._stop(context)
            self.report({"WARNING"}, "Bake cancelled: nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            fraction, message = next(self._steps)
        except StopIteration as done:
            self._stop(context)
            return self._finish(context, done.value)
        except SkinShadingError as ex:
            self._stop(context)
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        context.window_manager.progress_update(int(100 * fraction))
        context.workspace.status_text_set(f"Skin bake: {message} (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _finish(self, context, result):
        from ..blender.material import apply_skin_material

        if context.workspace is not None:
            context.workspace.status_text_set(None)
        for note in result.notes:
            self.report({"WARNING"}, note)
        obj = context.active_object
        from ..blender.surface import is_skin

        if is_skin(obj.active_material):
            try:  # rewire the new maps, with the material's own settings
                apply_skin_material(obj, None, scene=context.scene)
            except SkinShadingError as ex:
                self.report({"ERROR"}, f"baked, but applying the maps failed: {ex}")
                return {"CANCELLED"}
        self.report({"INFO"}, f"Baked {', '.join(result.seconds)} for '{result.obj_name}' "
                              f"in {result.seconds.get('total', 0):.1f} s")
        return {"FINISHED"}


class SKIN_SHADING_OT_set_mm_per_unit(bpy.types.Operator):
    """Set how many millimetres one Blender unit is for the active object (scanned assets are often unitless)"""

    bl_idname = "skin_shading.set_mm_per_unit"
    bl_label = "Set Millimetres per Unit"
    bl_options = {"REGISTER", "UNDO"}

    mm_per_unit: bpy.props.FloatProperty(name="mm per Unit", default=1000.0, min=1e-6, soft_max=10000.0,
                                         description="Millimetres of skin per Blender unit for this object")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            cls.poll_message_set("Select a mesh object")
            return False
        return True

    def invoke(self, context, event):
        from ..blender.surface import mm_per_unit_for

        self.mm_per_unit = mm_per_unit_for(context.active_object, context.scene)[0]
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        import math

        from ..blender.surface import MM_PER_UNIT_KEY

        value = float(self.mm_per_unit)
        if not (math.isfinite(value) and value > 0):
            self.report({"ERROR"}, f"millimetres per unit must be positive and finite, got {value}")
            return {"CANCELLED"}
        context.active_object[MM_PER_UNIT_KEY] = value
        return {"FINISHED"}


class SKIN_SHADING_OT_sync_lights(bpy.types.Operator):
    """Rebuild the skin materials whose lights or effects plan changed (lights added, removed, hidden, re-linked)"""

    bl_idname = "skin_shading.sync_lights"
    bl_label = "Sync Lights"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..blender.sync import sync_scene

        rebuilt = sync_scene(context.scene)
        self.report({"INFO"}, f"Rebuilt {', '.join(rebuilt)}" if rebuilt else "Skin materials are up to date")
        return {"FINISHED"}


class SKIN_SHADING_OT_add_aovs(bpy.types.Operator):
    """Add the skin's Shader AOVs (skin_diffuse, skin_specular) to the view layer for compositing; skin
    materials then render Dithered, which writes them"""

    bl_idname = "skin_shading.add_aovs"
    bl_label = "Add Skin AOVs"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.view_layer is None:
            cls.poll_message_set("No view layer")
            return False
        return True

    def execute(self, context):
        from ..blender.material import add_aovs
        from ..blender.sync import sync_scene

        added = add_aovs(context.view_layer)
        sync_scene(context.scene)
        self.report({"INFO"}, f"Added {', '.join(added)}" if added else "The skin AOVs are already there")
        return {"FINISHED"}


class SKIN_SHADING_OT_soften_light(bpy.types.Operator):
    """Make the chosen light large enough that its shadow edges on the skin are as wide as red light
    scatters, so they can turn red (the effects plan never changes a light by itself)"""

    bl_idname = "skin_shading.soften_light"
    bl_label = "Soften Light for Skin"
    bl_options = {"REGISTER", "UNDO"}

    light: bpy.props.StringProperty(name="Light",
                                    description="The light to soften (empty: the active object)")
    shadow_rays: bpy.props.BoolProperty(
        name="Shadow Rays", default=False,
        description="Also set the scene's EEVEE shadow rays to at least 3, so that each sample's shadow is "
                    "fractional and the shadow-edge scattering can act")
    # What execute set, for the redo panel (not an input).
    result: bpy.props.StringProperty(options={"HIDDEN", "SKIP_SAVE"})

    @staticmethod
    def _light(context, name):
        ob = bpy.data.objects.get(name) if name else context.active_object
        return ob if ob is not None and ob.type == "LIGHT" else None

    @classmethod
    def poll(cls, context):
        if cls._light(context, "") is not None:
            return True
        # The skin panel names the light (``light``) while the mesh is active.
        obj = context.active_object
        if obj is not None and obj.type == "MESH" and any(ob.type == "LIGHT" for ob in context.scene.objects):
            return True
        cls.poll_message_set("Choose a light: make a light the active object")
        return False

    def execute(self, context):
        from ..blender.lights import set_light_size, soft_size

        light = self._light(context, self.light)
        if light is None:
            self.report({"ERROR"}, f"'{self.light}' is not a light" if self.light
                        else "The active object is not a light")
            return {"CANCELLED"}
        # The skin the penumbra falls on: the active mesh (the panel's), else a selected one.
        meshes = [ob for ob in (context.active_object, *context.selected_objects)
                  if ob is not None and ob.type == "MESH"]
        obj = meshes[0] if meshes else None
        try:
            now, needed = soft_size(light, obj, obj.active_material if obj is not None else None)
        except ValueError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        size = max(now, needed)  # never harden a light that is already soft enough
        set_light_size(light, size)
        unit = "rad" if light.data.type == "SUN" else "units"
        self.result = f"{light.name}: {size:.4g} {unit} (was {now:.4g})"
        if self.shadow_rays:
            eevee = context.scene.eevee
            from ..core.effects import SOFT_SHADOW_RAYS

            eevee.shadow_ray_count = max(eevee.shadow_ray_count, SOFT_SHADOW_RAYS)
            self.result += f", {eevee.shadow_ray_count} shadow rays"
        self.report({"INFO"}, self.result)
        return {"FINISHED"}

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "light")
        layout.prop(self, "shadow_rays")
        if self.result:
            layout.label(text=self.result, icon="LIGHT")


CLASSES = (SKIN_SHADING_OT_apply_material, SKIN_SHADING_OT_add_aovs, SKIN_SHADING_OT_bake, SKIN_SHADING_OT_set_mm_per_unit,
           SKIN_SHADING_OT_sync_lights, SKIN_SHADING_OT_soften_light)
