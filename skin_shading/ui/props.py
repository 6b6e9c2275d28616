"""The extension's one property group, on the scene (``scene.skin_shading``)."""

import bpy

from ..core.lut import MAX_LUT_SIZE


def _is_light(self, obj):
    return obj.type == "LIGHT"


# A PointerProperty poll callback makes the bpy 4.2 module crash at interpreter exit (seen with
# bpy 4.2.23); there the picker lists every object and apply_skin_material rejects non-lights.
_LIGHT_POLL = _is_light if bpy.app.version >= (4, 3, 0) else None


_FORCE = [("AUTO", "Auto", "As the effects plan decides"), ("ON", "On", "Always simulate"),
          ("OFF", "Off", "Never simulate")]
FORCEABLE = ("channel_normals", "curvature_texture", "shadows", "shadow_scatter", "world_light", "specular_map")


#: The skin models, shared by the settings and the Apply operator.
MODEL_ITEMS = [
    ("AUTO", "Automatic", "Pre-integrated, or wrap lighting when the object is small on screen (level of detail)"),
    ("PRE_INTEGRATED", "Pre-Integrated", "Pre-integrated diffusion LUT with per-channel normals (Algorithm 2)"),
    ("WRAP", "Wrap Lighting", "Wrap lighting with a terminator tint (Algorithm 1): cheap, for distant characters"),
]


class SkinShadingSettings(bpy.types.PropertyGroup):
    model: bpy.props.EnumProperty(
        name="Model",
        items=MODEL_ITEMS,
        default="AUTO",
    )
    lod_pixels: bpy.props.FloatProperty(
        name="Level of Detail", default=96.0, min=0.0, soft_max=1000.0, subtype="PIXEL",
        description="Below this size on screen (diameter in pixels) Automatic uses wrap lighting",
    )
    light: bpy.props.PointerProperty(
        name="Only Light", type=bpy.types.Object, poll=_LIGHT_POLL,
        description="Light the skin uses on its own (empty: every light that reaches the object)",
    )
    force_channel_normals: bpy.props.EnumProperty(name="Per-Channel Normals", items=_FORCE, default="AUTO",
                                         description="Red, green and blue normals (needs a normal map to matter)")
    force_curvature_texture: bpy.props.EnumProperty(name="Curvature Texture", items=_FORCE, default="AUTO",
                                         description="Baked curvature instead of a constant")
    force_shadows: bpy.props.EnumProperty(name="Shadows", items=_FORCE, default="AUTO",
                                         description="EEVEE's shadows of the lights (a visibility probe per shadow-casting light)")
    force_shadow_scatter: bpy.props.EnumProperty(name="Shadow-Edge Scattering", items=_FORCE, default="AUTO",
                                                 description="Penner's penumbra scattering: shadow edges turn softly red")
    force_world_light: bpy.props.EnumProperty(name="World Light", items=_FORCE, default="AUTO",
                                         description="The world's light through EEVEE's diffuse lighting")
    force_specular_map: bpy.props.EnumProperty(name="Specular Map", items=_FORCE, default="AUTO",
                                         description="Shininess from the specular map's alpha")
    lut_size: bpy.props.IntProperty(
        name="LUT Size", default=256, min=16, max=MAX_LUT_SIZE, soft_max=1024,
        description="Width and height of the diffusion LUT in texels",
    )
    lut_model: bpy.props.EnumProperty(
        name="LUT Geometry",
        items=[
            ("ring", "Ring", "Penner's ring integral (a cylinder's cross-section)"),
            ("sphere", "Sphere", "The profile integrated over a sphere's surface (slower to generate)"),
        ],
        default="ring",
    )
    curvature_per_mm: bpy.props.FloatProperty(
        name="Curvature", default=0.1, min=0.0, soft_max=1.0, precision=4,
        description="Constant curvature 1/r in 1/mm used when the mesh has no baked curvature (0.1 = 10 mm radius)",
    )
    keep_render_passes: bpy.props.BoolProperty(
        name="Keep Render Passes", default=False,
        description="Render the skin Dithered so that it writes EEVEE's data passes (such as Normal); "
                    "off, it renders Blended without overlap, which is faster in EEVEE's forward pipeline",
    )


    bake_size: bpy.props.IntProperty(
        name="Bake Size", default=2048, min=16, max=8192, soft_max=4096,
        description="Width and height of the baked curvature texture in texels",
    )
    bake_curvature: bpy.props.BoolProperty(name="Curvature", default=True,
                                           description="Bake the curvature (an attribute and a texture)")
    bake_normals: bpy.props.BoolProperty(name="Softened Normals", default=True,
                                         description="Bake red, green and blue softened copies of the normal map")
    bake_smoothing: bpy.props.IntProperty(name="Curvature Smoothing", default=8, min=0, max=50,
                                          description="Iterations of 1-ring averaging of the curvature")
    normal_convention: bpy.props.EnumProperty(
        name="Normal Map Convention",
        items=[("OPENGL", "OpenGL (Y+)", "Blender's and OpenGL's convention: green points up"),
               ("DIRECTX", "DirectX (Y-)", "DirectX's convention: green points down")],
        default="OPENGL",
    )




def overrides_from(settings) -> dict:
    """{effect: True/False} for the effects forced on or off in the panel.

    A function, not a method: a PropertyGroup with methods crashes the bpy 4.2 module at exit."""
    out = {}
    for name in FORCEABLE:
        value = getattr(settings, f"force_{name}")
        if value != "AUTO":
            out[name] = value == "ON"
    return out


CLASSES = (SkinShadingSettings,)
