"""The extension's property groups.

``material.skin_shading`` (``SkinMaterialSettings``): a skin material's own settings.  Its properties
read and write the material's options record (``blender/options.py``), so scripts that never
register the add-on and the panel see the same values; changing one rebuilds that material (or, for
the profile, rewrites its LUTs in place).  ``scene.skin_shading`` (``SkinShadingSettings``): the
defaults a new skin material starts from, and the bake settings.

A PropertyGroup with methods, or a PointerProperty with a poll callback, crashes the bpy 4.2 module
at exit: everything here is module functions.
"""

import bpy

from ..blender import options as options_module
from ..core.lut import MAX_LUT_SIZE

_FORCE = [("AUTO", "Auto", "As the effects plan decides"), ("ON", "On", "Always"), ("OFF", "Off", "Never")]
FORCEABLE = ("channel_normals", "curvature_texture", "shadows", "shadow_scatter", "transmission", "world_light",
             "specular_map", "bsdf_specular", "dithered")
FORCE_LABELS = {
    "channel_normals": ("Per-Channel Normals", "Red, green and blue normals (needs a normal map to matter)"),
    "curvature_texture": ("Curvature Texture", "Baked curvature instead of a constant"),
    "shadows": ("Shadows", "EEVEE's shadows of the lights (a visibility estimate)"),
    "shadow_scatter": ("Shadow-Edge Scattering", "Penner's penumbra scattering: shadow edges turn softly red"),
    "transmission": ("Transmission", "Light through thin parts (ears, nostrils, eyelids) from lights behind them "
                                     "(needs a baked thickness map)"),
    "world_light": ("World Light", "The world's light through EEVEE's diffuse lighting"),
    "specular_map": ("Specular Map", "Intensity (or, with a meaningful alpha, shininess) from the specular map"),
    "bsdf_specular": ("EEVEE Specular Lobes", "The physical specular as EEVEE's BSDFs (every light, any world's "
                                              "reflections; renders Dithered) instead of computed in the material"),
    "dithered": ("Dithered", "Render Dithered: EEVEE's render passes and ray-traced reflections of the skin "
                             "(Blended without overlap is the same pixels, cheaper)"),
}

#: The skin models, shared by the settings and the Apply operator.
MODEL_ITEMS = [
    ("AUTO", "Automatic", "Pre-integrated, or wrap lighting when the object is small on screen (level of detail)"),
    ("PRE_INTEGRATED", "Pre-Integrated", "Pre-integrated diffusion LUT with per-channel normals (Algorithm 2)"),
    ("WRAP", "Wrap Lighting", "Wrap lighting with a terminator tint (Algorithm 1): cheap, for distant characters"),
]
SPECULAR_ITEMS = [
    ("PHYSICAL", "Physical", "Two GGX lobes with skin's Fresnel (IOR 1.4): EEVEE's shadows and the world's reflections"),
    ("PAPER", "Blinn-Phong (Paper)", "Algorithm 2's Blinn-Phong from the lights only (no world reflections)"),
]
LUT_MODEL_ITEMS = [
    ("ring", "Ring", "Penner's ring integral (a cylinder's cross-section)"),
    ("sphere", "Sphere", "The profile integrated over a sphere's surface (slower to generate)"),
]
#: How the shading group reads the LUT (``skin_shading.core.lut_fit``; the cost and error of each:
#: docs/report.md, "Cheaper shading").
LUT_SAMPLING_ITEMS = [
    ("bilinear4", "Bilinear (4 Taps)", "Four Closest lookups a channel filtered in the shader: exactly the LUT (the default)"),
    ("linear", "EEVEE Linear", "One Linear lookup a channel: EEVEE's mipmapped filter blurs the LUT where N.L "
                               "changes fast on screen (normal maps, small objects)"),
    ("shared_gb", "Shared Green/Blue", "Green and blue read the LUT once at the green normal: blue's error follows "
                                       "how far the two softened normals differ"),
    ("analytic", "Analytic Fit", "No lookup: a closed form fitted to the LUT, math nodes only (within 6e-4 of the "
                                 "d'Eon LUT; another profile or LUT is fitted when applied)"),
]
PROFILE_ITEMS = [
    ("DEON", "d'Eon & Luebke", "Three-layer skin as six Gaussians (GPU Gems 3, ch. 14): the default"),
    ("JENSEN_SKIN1", "Jensen Skin 1", "Jensen et al. 2001's measured skin 1, fitted by six Gaussians"),
    ("JENSEN_SKIN2", "Jensen Skin 2", "Jensen et al. 2001's measured skin 2, fitted by six Gaussians"),
    ("CUSTOM", "Custom Radius", "RGB scatter distances (mm) as the Principled BSDF's Radius, Christensen-Burley "
                                "shape, fitted by Gaussians"),
]


# -- material settings: accessors of the material's options record -------------------------------------

def _options(self):
    return options_module.read(self.id_data) or options_module.SkinOptions()


def _store(self, name, value):
    options = _options(self)
    setattr(options, name, value)
    options_module.write(self.id_data, options)


def _enum(name, items):
    keys = [item[0] for item in items]

    def get(self):
        value = getattr(_options(self), name)
        return keys.index(value) if value in keys else 0

    def set_(self, index):
        _store(self, name, keys[index])

    return get, set_


def _plain(name, cast):
    def get(self):
        return cast(getattr(_options(self), name))

    def set_(self, value):
        _store(self, name, cast(value))

    return get, set_


def _light_name():
    def get(self):
        return _options(self).light or ""

    def set_(self, value):
        _store(self, "light", value or None)

    return get, set_


def _radius():
    def get(self):
        return tuple(_options(self).custom_radius_mm)

    def set_(self, value):
        _store(self, "custom_radius_mm", tuple(float(x) for x in value))

    return get, set_


def _force(name):
    def get(self):
        value = _options(self).overrides.get(name)
        return 0 if value is None else (1 if value else 2)

    def set_(self, index):
        options = _options(self)
        if index == 0:
            options.overrides.pop(name, None)
        else:
            options.overrides[name] = index == 1
        options_module.write(self.id_data, options)

    return get, set_


def _light_settings(self):
    from ..blender import material as material_module

    return material_module.stored_light_settings(self.id_data, getattr(bpy.context, "scene", None))


def _store_light_settings(self, settings):
    from ..blender import material as material_module

    material_module.write_light_settings(self.id_data, settings)


def _max_scattered():
    def get(self):
        return int(_light_settings(self)["max_scattered"])

    def set_(self, value):
        settings = _light_settings(self)
        settings["max_scattered"] = max(int(value), 0)
        _store_light_settings(self, settings)

    return get, set_


def _picked_light():
    def get(self):
        return _light_settings(self)["pick"]

    def set_(self, value):
        settings = _light_settings(self)
        settings["pick"] = value or ""
        _store_light_settings(self, settings)

    return get, set_


def _picked_force():
    def get(self):
        settings = _light_settings(self)
        value = settings["force"].get(settings["pick"])
        return 0 if value is None else (1 if value else 2)

    def set_(self, index):
        settings = _light_settings(self)
        if not settings["pick"]:
            return
        if index == 0:
            settings["force"].pop(settings["pick"], None)
        else:
            settings["force"][settings["pick"]] = index == 1
        _store_light_settings(self, settings)

    return get, set_


def forced_lights(material) -> dict:
    """{light name: True (always scattered) / False (never)} of a skin material (the panel lists them)."""
    from ..blender import material as material_module

    return dict(material_module.stored_light_settings(material)["force"])


_SCATTER_FORCE = [("AUTO", "Auto", "Scattered when among the strongest at the object"),
                  ("ON", "Always", "Always scattered, whatever its strength (takes one of the scattered slots)"),
                  ("OFF", "Never", "Never scattered: it lights the skin through EEVEE's own lighting only")]


def _rebuild(self, context):
    """After a setting changed: rebuild the material on an object that uses it."""
    from ..blender import sync

    sync.rebuild_material(self.id_data, getattr(context, "scene", None), getattr(context, "object", None))


def _profile_changed(self, context):
    from ..blender import sync

    sync.profile_changed(self.id_data, getattr(context, "scene", None), getattr(context, "object", None))


def _material_annotations():
    get, set_ = _enum("model", MODEL_ITEMS)
    out = {"model": bpy.props.EnumProperty(name="Model", items=MODEL_ITEMS, get=get, set=set_, update=_rebuild)}
    get, set_ = _plain("lod_pixels", float)
    out["lod_pixels"] = bpy.props.FloatProperty(
        name="Level of Detail", min=0.0, soft_max=1000.0, subtype="PIXEL", get=get, set=set_, update=_rebuild,
        description="Below this size on screen (diameter in pixels, 20 % hysteresis) Automatic uses wrap lighting")
    get, set_ = _plain("lod_during_animation", bool)
    out["lod_during_animation"] = bpy.props.BoolProperty(
        name="Switch During Animation", get=get, set=set_,
        description="Let the level of detail switch looks during playback and animation renders (off: it holds, "
                    "so a shot never recompiles the shader mid-way)")
    get, set_ = _light_name()
    out["light"] = bpy.props.StringProperty(
        name="Scatter Only", get=get, set=set_, update=_rebuild,
        description="The one light whose scattering the skin computes (empty: every light that reaches the "
                    "object). The other lights still light it, through EEVEE's own diffuse (no scattering, no "
                    "paper specular): EEVEE renders every light, so no option can remove one")
    get, set_ = _max_scattered()
    out["max_scattered_lights"] = bpy.props.IntProperty(
        name="Scattered Lights", min=0, soft_max=16, max=1024, get=get, set=set_, update=_rebuild,
        description="How many lights the skin scatters: the strongest at the object (their irradiance there, "
                    "20 % hysteresis). The others light it through EEVEE's own diffuse (no scattering, "
                    "transmission or paper specular), and still enter the shadows' visibility estimate. Each "
                    "scattered light adds ~115 nodes that EEVEE compiles")
    get, set_ = _picked_light()
    out["light_force_pick"] = bpy.props.StringProperty(
        name="Force Light", get=get, set=set_,
        description="A light to force into or out of the scattering (then set its Scattering)")
    get, set_ = _picked_force()
    out["light_force"] = bpy.props.EnumProperty(
        name="Scattering", items=_SCATTER_FORCE, get=get, set=set_, update=_rebuild,
        description="Whether the picked light scatters: as its strength ranks it, always or never")
    for name in FORCEABLE:
        label, description = FORCE_LABELS[name]
        get, set_ = _force(name)
        out[f"force_{name}"] = bpy.props.EnumProperty(name=label, items=_FORCE, description=description, get=get,
                                                      set=set_, update=_rebuild)
    get, set_ = _plain("lut_size", int)
    out["lut_size"] = bpy.props.IntProperty(name="LUT Size", min=16, max=MAX_LUT_SIZE, soft_max=1024, get=get,
                                            set=set_, update=_rebuild,
                                            description="Width and height of the diffusion LUT in texels")
    get, set_ = _enum("lut_model", LUT_MODEL_ITEMS)
    out["lut_model"] = bpy.props.EnumProperty(name="LUT Geometry", items=LUT_MODEL_ITEMS, get=get, set=set_,
                                              update=_rebuild)
    get, set_ = _enum("lut_sampling", LUT_SAMPLING_ITEMS)
    out["lut_sampling"] = bpy.props.EnumProperty(name="LUT Sampling", items=LUT_SAMPLING_ITEMS, get=get, set=set_,
                                                 update=_rebuild)
    get, set_ = _enum("specular", SPECULAR_ITEMS)
    out["specular"] = bpy.props.EnumProperty(name="Specular", items=SPECULAR_ITEMS, get=get, set=set_,
                                             update=_rebuild)
    get, set_ = _enum("profile", PROFILE_ITEMS)
    out["profile"] = bpy.props.EnumProperty(name="Profile", items=PROFILE_ITEMS, get=get, set=set_,
                                            update=_profile_changed)
    get, set_ = _radius()
    out["custom_radius_mm"] = bpy.props.FloatVectorProperty(
        name="Scatter Radius", size=3, min=1e-4, soft_max=10.0, precision=3,
        get=get, set=set_, update=_profile_changed,
        description="Custom profile: red, green and blue scatter distances in mm (as the Principled BSDF's Radius)")
    return out


SkinMaterialSettings = type("SkinMaterialSettings", (bpy.types.PropertyGroup,),
                            {"__annotations__": _material_annotations(), "__doc__": "A skin material's settings"})


# -- scene settings: defaults for new skin materials, and the bakes ------------------------------------

class SkinShadingSettings(bpy.types.PropertyGroup):
    """Scene-wide defaults for new skin materials, and the bake settings"""

    model: bpy.props.EnumProperty(name="Model", items=MODEL_ITEMS, default="AUTO",
                                  description="Model of new skin materials")
    lod_pixels: bpy.props.FloatProperty(
        name="Level of Detail", default=96.0, min=0.0, soft_max=1000.0, subtype="PIXEL",
        description="New skin materials: below this size on screen Automatic uses wrap lighting",
    )
    lut_size: bpy.props.IntProperty(name="LUT Size", default=256, min=16, max=MAX_LUT_SIZE, soft_max=1024,
                                    description="New skin materials: LUT width and height in texels")
    lut_model: bpy.props.EnumProperty(name="LUT Geometry", items=LUT_MODEL_ITEMS, default="ring")
    lut_sampling: bpy.props.EnumProperty(name="LUT Sampling", items=LUT_SAMPLING_ITEMS, default="bilinear4")
    specular: bpy.props.EnumProperty(name="Specular", items=SPECULAR_ITEMS, default="PHYSICAL")
    profile: bpy.props.EnumProperty(name="Profile", items=PROFILE_ITEMS, default="DEON")
    custom_radius_mm: bpy.props.FloatVectorProperty(name="Scatter Radius", size=3, default=(1.12, 0.26, 0.17),
                                                    min=1e-4, soft_max=10.0, precision=3)
    max_scattered_lights: bpy.props.IntProperty(
        name="Scattered Lights", default=4, min=0, soft_max=16, max=1024,
        description="New skin materials: how many lights scatter (the strongest at the object); the others "
                    "light the skin through EEVEE's own lighting")

    bake_size: bpy.props.IntProperty(
        name="Bake Size", default=2048, min=16, max=8192, soft_max=4096,
        description="Width and height of the baked curvature texture in texels",
    )
    bake_curvature: bpy.props.BoolProperty(name="Curvature", default=True,
                                           description="Bake the curvature (an attribute and a texture)")
    bake_normals: bpy.props.BoolProperty(name="Softened Normals", default=True,
                                         description="Bake red, green and blue softened copies of the normal map")
    bake_thickness: bpy.props.BoolProperty(
        name="Thickness", default=False,
        description="Bake the thickness through the mesh along the inward normal, mm (light through thin parts)")
    bake_smoothing_mm: bpy.props.FloatProperty(
        name="Curvature Smoothing (mm)", default=2.5, min=0.0, max=100.0, soft_max=20.0, precision=2,
        description="Width of the heat-kernel smoothing of the curvature on the surface, mm (its standard "
                    "deviation): the same on a mesh and on its subdivision")
    bake_curvature_measure: bpy.props.EnumProperty(
        name="Curvature Measure",
        items=[("max", "Largest Principal", "The sharpest bend at each point, max(|k1|, |k2|): a cylinder of "
                "radius r reads 1/r (the most accurate on the scanned head, docs/curvature.md)"),
               ("mean", "Mean", "|k1 + k2| / 2: a sphere's 1/r, but a cylinder reads 1/(2r)")],
        default="max")
    bake_pose: bpy.props.EnumProperty(
        name="Bake Pose",
        items=[("REST", "Rest Pose", "Armatures at rest, shape keys at the basis, modifiers at their render "
                "settings (Subdivision at its render levels): the character as modelled, whatever its pose now"),
               ("EVALUATED", "As Shown", "The mesh as the viewport shows it: the current pose, shape keys and "
                "viewport levels")],
        default="REST")
    normal_convention: bpy.props.EnumProperty(
        name="Normal Map Convention",
        items=[("OPENGL", "OpenGL (Y+)", "Blender's and OpenGL's convention: green points up"),
               ("DIRECTX", "DirectX (Y-)", "DirectX's convention: green points down")],
        default="OPENGL",
    )


def overrides_from(settings) -> dict:
    """{effect: True/False} for the effects forced on or off (a material's settings)."""
    out = {}
    for name in FORCEABLE:
        value = getattr(settings, f"force_{name}", "AUTO")
        if value != "AUTO":
            out[name] = value == "ON"
    return out


CLASSES = (SkinMaterialSettings, SkinShadingSettings)
